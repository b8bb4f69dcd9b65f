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

from pronto_jax.core.linalg import cho_solve, cholesky, mm, sym, tmm, tmv


def regulator_gain(A, B, P_next, hQ, hR):
    """One regulator step: returns ``(K_k, P_k)`` from ``P_{k+1}``."""
    BtP = tmm(B, P_next)
    G = hR + mm(BtP, B)
    K = cho_solve(cholesky(sym(G)), mm(BtP, A))
    P = hQ + tmm(A, mm(P_next, A - mm(B, K)))
    return K, sym(P)


def regulator_and_costate(A, B, hlx, hlu, mx, hQ, hR, P1):
    """Regulator gains ``K (N, m, n)`` and costates ``q_{k+1}`` for ``k < N``: ``(N, n)``.

    ``hlx (N, n)`` and ``hlu (N, m)`` are ``h ∇l`` on the grid, ``mx (n,)`` is
    ``∇m(x_N)``; ``hQ, hR`` are the regulator weights times the step.
    """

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
