"""The regulator of the projection operator and the closed-loop costate.

Both are backward sweeps along the current trajectory ξ = (x, u) with the
linearisation ``A_k = F_x``, ``B_k = F_u`` (computed over the grid with vmap
before the sweep). They are fused into one ``lax.scan``:

    P_N = P_r1,   q_N = ∇m(x_N)
    K_k = (h R_r + B_kᵀ P_{k+1} B_k)⁻¹ B_kᵀ P_{k+1} A_k            (Cholesky)
    P_k = h Q_r + A_kᵀ P_{k+1} (A_k − B_k K_k)                      (symmetrised)
    q_k = (A_k − B_k K_k)ᵀ q_{k+1} + h (∇ₓl_k − K_kᵀ ∇ᵤl_k)

``K`` defines the projection ``u = μ + K (α − x)``; ``q_{k+1}`` weights the
second derivative of the step map in the Newton model (see ``descent``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.linalg import cho_solve, cholesky, mm, sym, tmm, tmv


def regulator_gain(A, B, P_next, hQ, hR):
    """One regulator step: returns ``(K_k, P_k)`` from ``P_{k+1}``."""
    BtP = tmm(B, P_next)
    G = hR + mm(BtP, B)
    K = cho_solve(cholesky(sym(G)), mm(BtP, A))
    P = hQ + tmm(A, mm(P_next, A - mm(B, K)))
    return K, sym(P)


def regulator_and_costate(A, B, hlx, hlu, mx, hQ, hR, P1, blocks=None):
    """Regulator gains ``K (N, m, n)`` and costates ``q_{k+1}`` for ``k < N``: ``(N, n)``.

    ``hlx (N, n)`` and ``hlu (N, m)`` are ``h ∇l`` on the grid, ``mx (n,)`` is
    ``∇m(x_N)``; ``hQ, hR`` are the regulator weights times the step.

    ``blocks`` (static; :func:`weight_blocks`): a separable step map's blocks of equal sizes whose
    ``A``, ``B`` and weights are block-diagonal; the sweep is then one per block (``vmap``), its
    gains block-diagonal: the same ``K`` and ``q`` as the dense sweep, in ``V`` sweeps of the
    block's size instead of one of ``V`` times its size (a fleet of ``V`` vehicles: ``V²`` fewer
    flops).
    """
    if blocks is not None:
        return _blockwise(A, B, hlx, hlu, mx, hQ, hR, P1, blocks)

    def step(carry, inp):
        P, q = carry
        A_k, B_k, lx_k, lu_k = inp
        K, P_k = regulator_gain(A_k, B_k, P, hQ, hR)
        q_k = tmv(A_k - mm(B_k, K), q) + (lx_k - tmv(K, lu_k))
        return (P_k, q_k), (K, q)

    _, (K, q_next) = jax.lax.scan(step, (P1, mx), (A, B, hlx, hlu), reverse=True)
    return K, q_next


def regulator(A, B, hQ, hR, P1):
    """Regulator gains ``K (N, m, n)`` alone (for projecting an initial curve)."""

    def step(P, inp):
        K, P_k = regulator_gain(*inp, P, hQ, hR)
        return P_k, K

    _, K = jax.lax.scan(step, P1, (A, B), reverse=True)
    return K


def _blockwise(A, B, hlx, hlu, mx, hQ, hR, P1, blocks):
    """:func:`regulator_and_costate` as one sweep per block (``blocks``: ``((states, inputs), …)``)."""
    xs = np.array([b[0] for b in blocks], dtype=np.int32)  # (V, nx)
    us = np.array([b[1] for b in blocks], dtype=np.int32)  # (V, nu)
    xx, xu = (xs[:, :, None], xs[:, None, :]), (xs[:, :, None], us[:, None, :])
    Kb, qb = jax.vmap(lambda *a: regulator_and_costate(*a), in_axes=(1, 1, 1, 1, 0, 0, 0, 0), out_axes=(1, 1))(
        A[:, xx[0], xx[1]], B[:, xu[0], xu[1]], hlx[:, xs], hlu[:, us], mx[xs], hQ[xx], hR[us[:, :, None], us[:, None, :]],
        P1[xx])  # Kb (N, V, nu, nx), qb (N, V, nx)
    N, n, m = A.shape[0], A.shape[-1], B.shape[-1]
    K = jnp.zeros((N, m, n), Kb.dtype).at[:, us[:, :, None], xs[:, None, :]].set(Kb)
    q = jnp.zeros((N, n), qb.dtype).at[:, xs].set(qb)
    return K, q


def weight_blocks(separable, Q, R, P1):
    """The ``blocks`` of :func:`regulator_and_costate` for a problem's ``separable`` structure and
    its regulator weights (NumPy ``(n, n)``, ``(m, m)``, ``(n, n)``): ``separable`` when its blocks
    have equal sizes, partition the states and inputs, and every weight is zero off them; else
    None (the dense sweep)."""
    if not separable or len(separable) < 2:
        return None
    n, m = Q.shape[0], R.shape[0]
    sizes = {(len(x), len(u)) for x, u in separable}
    if len(sizes) != 1 or 0 in next(iter(sizes)):
        return None
    xs = sorted(i for x, _ in separable for i in x)
    us = sorted(j for _, u in separable for j in u)
    if xs != list(range(n)) or us != list(range(m)):
        return None
    ox, ou = np.zeros(n, int), np.zeros(m, int)
    for b, (x, u) in enumerate(separable):
        ox[list(x)], ou[list(u)] = b, b
    off_x, off_u = ox[:, None] != ox[None, :], ou[:, None] != ou[None, :]
    if np.any(Q[off_x] != 0) or np.any(P1[off_x] != 0) or np.any(R[off_u] != 0):
        return None
    return tuple((tuple(int(i) for i in x), tuple(int(j) for j in u)) for x, u in separable)
