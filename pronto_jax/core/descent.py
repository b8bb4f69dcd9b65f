"""The descent direction: the LQ problem of the Newton step, with a first-order fallback.

At a trajectory ξ, with ``z = δx`` and ``v = δu`` on the tangent space
(``z_{k+1} = A_k z_k + B_k v_k``, ``z_0 = 0``), minimise

    Σ_k [h ∇l_k·(z_k, v_k) + ½ (z_k, v_k)ᵀ W_k (z_k, v_k)] + ∇m·z_N + ½ z_Nᵀ W_N z_N.

Second-order weights (Newton): ``W_k = ∇²_{(x,u)} [h l(x, u) + q_{k+1}ᵀ F(x, u)]``
(the costate-weighted term is the second derivative of the projection
operator), ``W_N = ∇²m(x_N)``.  First-order weights: ``W_k = diag(h Q_r, h R_r)``,
``W_N = P_r1``, a guaranteed descent direction.

Both this LQ problem and the sensitivity LQ (``sensitivity``: an affine term ``c_k`` in
the dynamics, ``z_0 = dx0``) are solved by :func:`lq_solve`, one backward Riccati
sweep (Cholesky solves, P symmetrised) and one forward rollout:

    r' = r + P c,  Quu = R + BᵀPB,  Qux = Sᵀ + BᵀPA,  Qxx = Q + AᵀPA,  qu = gu + Bᵀr',  qx = gx + Aᵀr'
    K = Quu⁻¹Qux,  k = Quu⁻¹qu,  P ← Qxx − QuxᵀK,  r ← qx − Quxᵀk
    v_k = −K z_k − k,  z_{k+1} = A z_k + B v_k + c_k

(``gx = h∇ₓl``, ``gu = h∇ᵤl``, ``c = 0`` and ``z_0 = 0`` for the descent direction).  The
small matrix products and the Cholesky factorisation are ``linalg``'s fused forms.

The Newton direction is used when every ``Quu`` is positive definite (every
Cholesky succeeds) and the slope ``Dh·ζ`` is negative.
"""
from __future__ import annotations

import enum
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from pronto_jax.core.linalg import cho_solve, cholesky, mm, mv, sym, tmm, tmv


class Direction(NamedTuple):
    z: jax.Array  # (N+1, n)
    v: jax.Array  # (N, m)
    slope: jax.Array  # Dh·ζ
    ok: jax.Array  # every Quu positive definite


class LQSolution(NamedTuple):
    z: jax.Array  # (N+1, n)
    v: jax.Array  # (N, m)
    p: Optional[jax.Array]  # (N+1, n) costate p_k = P_k z_k + r_k (None unless asked for)
    ok: jax.Array  # every Quu positive definite


class LQBackward(NamedTuple):
    """The backward Riccati sweep of :func:`lq_backward`."""

    K: jax.Array  # (N, m, n) feedback gains, v_k = −K_k z_k − k_k
    k: jax.Array  # (N, m)
    P0: jax.Array  # (n, n) the value's Hessian at stage 0: V_0(z) = ½zᵀP_0 z + r_0ᵀz
    r0: jax.Array  # (n,)
    ok: jax.Array  # every Quu positive definite
    P: Optional[jax.Array]  # (N+1, n, n) every stage's P_k (with P_N), None unless asked for
    r: Optional[jax.Array]  # (N+1, n)


def lq_backward(A, B, Q, S, R, gx, gu, gN, PN, c=None, *, costate: bool = False,
                stop: bool = False) -> LQBackward:
    """The backward sweep of :func:`lq_solve` (its arguments): the gains and the value at stage 0,
    with ``costate`` (static) every stage's ``P_k``, ``r_k`` too.  The free-parameter LQ
    (:func:`pronto_jax.core.free.augmented_lq`) runs it on the augmented state ``(z, δθ)`` and takes
    its ``δθ`` from ``P_0``, ``r_0`` before the forward sweep.  ``stop`` (static): the stages
    before the first ``Quu`` that is not positive definite (going backward) are not computed (their
    gains 0, ``ok`` False): a sweep that fails costs only the stages it took to fail."""
    affine = c is not None

    def back(carry, inp):
        if not stop:
            return _back(carry, inp)
        P, r, ok = carry
        N_out = jax.eval_shape(_back, carry, inp)[1]
        failed = lambda: ((P, r, ok), jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), N_out))  # noqa: E731
        return jax.lax.cond(ok, lambda: _back(carry, inp), failed)

    def _back(carry, inp):
        P, r, ok = carry
        A_k, B_k, Q_k, S_k, R_k, gx_k, gu_k = inp[:7]
        rc = r + mv(P, inp[7]) if affine else r
        PA = mm(P, A_k)
        PB = mm(P, B_k)
        Quu = R_k + tmm(B_k, PB)
        Qux = S_k.T + tmm(B_k, PA)
        Qxx = Q_k + tmm(A_k, PA)
        qu = gu_k + tmv(B_k, rc)
        qx = gx_k + tmv(A_k, rc)
        L = cholesky(sym(Quu))
        ok_k = jnp.all(jnp.isfinite(L))
        Kk = cho_solve(L, Qux)
        kk = cho_solve(L, qu)
        P_new = sym(Qxx - tmm(Qux, Kk))
        r_new = qx - tmv(Qux, kk)
        return (P_new, r_new, ok & ok_k), ((Kk, kk, P_new, r_new) if costate else (Kk, kk))

    xs = (A, B, Q, S, R, gx, gu) + ((c,) if affine else ())
    (P0, r0, ok), out = jax.lax.scan(back, (PN, gN, jnp.array(True)), xs, reverse=True)
    P = r = None
    if costate:
        P = jnp.concatenate([out[2], PN[None]])
        r = jnp.concatenate([out[3], gN[None]])
    return LQBackward(out[0], out[1], P0, r0, ok, P, r)


def lq_forward(A, B, K, k, z0=None, c=None):
    """The forward sweep: ``v_k = −K_k z_k − k_k``, ``z_{k+1} = A_k z_k + B_k v_k (+ c_k)`` from
    ``z0`` (default 0); returns ``(z (N+1, n), v (N, m))``."""
    affine = c is not None

    def fwd(z, inp):
        A_k, B_k, K_k, k_k = inp[:4]
        v = -mv(K_k, z) - k_k
        z_next = mv(A_k, z) + mv(B_k, v)
        return (z_next + inp[4] if affine else z_next), (z, v)

    z_init = jnp.zeros(A.shape[-1], A.dtype) if z0 is None else z0
    zN, (z, v) = jax.lax.scan(fwd, z_init, (A, B, K, k) + ((c,) if affine else ()))
    return jnp.concatenate([z, zN[None]]), v


def lq_solve(A, B, Q, S, R, gx, gu, gN, PN, c=None, z0=None, *, costate: bool = False,
             stop: bool = False) -> LQSolution:
    """The LQ problem of the Newton step and of the sensitivities: one Riccati sweep.

    Minimise ``Σ_k ½(z,v)ᵀ[[Q,S],[Sᵀ,R]](z,v) + gxᵀz + guᵀv + ½z_NᵀP_N z_N + g_Nᵀz_N``
    subject to ``z_{k+1} = A_k z_k + B_k v_k + c_k``, ``z_0 = z0``, for weights
    ``Q (N,n,n)``, ``S (N,n,m)``, ``R (N,m,m)``.  ``c = None`` and ``z0 = None`` are zero
    (the descent direction) and then cost nothing.  Backward sweep with the value
    ``V_{k+1}(z) = ½zᵀPz + rᵀz``: ``r' = r + P c`` (module docstring), forward
    ``v = −Kz − k`` (:func:`lq_backward`, :func:`lq_forward`).  ``costate`` (static): also
    return ``p_k = ∂V_k/∂z_k = P_k z_k + r_k`` (the reverse-mode sensitivity needs it; the
    solve loop does not, and its program keeps no ``P_k``, ``r_k`` then).
    """
    b = lq_backward(A, B, Q, S, R, gx, gu, gN, PN, c, costate=costate, stop=stop)
    z, v = lq_forward(A, B, b.K, b.k, z0, c)
    p = jax.vmap(mv)(b.P, z) + b.r if costate else None
    return LQSolution(z, v, p, b.ok)


def lq_direction(A, B, Q, S, R, hlx, hlu, mx, PN, *, stop: bool = False) -> Direction:
    """The descent LQ problem (:func:`lq_solve` with ``c = 0``, ``z0 = 0``) and its slope ``Dh·ζ``
    (``stop``: :func:`lq_backward`'s)."""
    s = lq_solve(A, B, Q, S, R, hlx, hlu, mx, PN, stop=stop)
    slope = jnp.sum(hlx * s.z[:-1]) + jnp.sum(hlu * s.v) + mx @ s.z[-1]
    return Direction(s.z, s.v, slope, s.ok)


class DirectionKind(enum.IntEnum):
    """Which tier of :func:`descent_direction` gave an iteration's step (``History.direction``)."""

    NEWTON = 0
    REGULARIZED = 1  # Newton with a Levenberg-Marquardt shift
    GAUSS_NEWTON = 2
    FIRST_ORDER = 3


#: ``DirectionKind`` names in lower case, indexed by kind (``History.direction``).
DIRECTION_NAMES = ("newton", "regularized_newton", "gauss_newton", "first_order")
#: Levenberg-Marquardt shifts tried per iteration: mu, 10 mu, 100 mu, 1000 mu.
SHIFT_TRIES = 4
SHIFT_MIN, SHIFT_MAX = 1e-6, 1e6
#: Problems of at least this many states (fleets of four Medusas or more) stop a descent tier's
#: backward sweep at its first ``Quu`` that is not positive definite (:func:`lq_backward`'s
#: ``stop``): there the sweep (n³ a stage) is a large part of an iteration and most iterations try
#: tiers that fail (ten vehicles crossing on a circle, n = 60: 2.85 sweeps an iteration, plain
#: Newton failing in 100 of 114).  The tiers, their order and every direction taken are the same;
#: a single vehicle keeps the plain scan (nothing to gain: its sweep is cheap).
STOP_SWEEP_STATES = 24


def descent_direction(A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1, Wl=None, mu=1e-2):
    """The best available descent direction, in four tiers.

    1. Newton: the second-order weights ``W (N, n+m, n+m)``, ``WN (n, n)``.
    2. Where some ``Quu`` is not positive definite: regularised Newton
       ``W + μ diag(h Q_r, h R_r)``, ``WN + μ P_r1`` (Levenberg-Marquardt), with
       ``μ`` tried at ``mu, 10 mu, 100 mu, 1000 mu``; ``mu`` is carried between
       iterations by the solver (shrunk after a success, grown to the largest
       shift tried after they all failed), so the shift adapts.
    3. Gauss-Newton: the Hessian ``Wl`` of ``h l`` alone (no costate term,
       barrier curvature kept) plus the regulator weights.
    4. First order: ``diag(h Q_r, h R_r)``, ``P_r1``; always a descent direction.

    Returns ``(Direction, kind, mu_used)``, ``kind`` a :class:`DirectionKind`.
    """
    n = A.shape[-1]
    Wl = jnp.zeros_like(W) if Wl is None else Wl
    first = jnp.zeros_like(W).at[:, :n, :n].set(hQr).at[:, n:, n:].set(hRr)
    mu = jnp.clip(jnp.asarray(mu, W.dtype), SHIFT_MIN, SHIFT_MAX)

    def solve_lq(attempt):
        # one LQ solver in the compiled program, its weights picked by the attempt
        Wt, WNt = tier_weights(*tier(attempt, mu), W, WN, Wl, first, Pr1)
        return lq_direction(A, B, Wt[:, :n, :n], Wt[:, :n, n:], Wt[:, n:, n:], hlx, hlu, mx, WNt,
                            stop=n >= STOP_SWEEP_STATES)

    N, m = A.shape[0], B.shape[-1]
    none = Direction(jnp.zeros((N + 1, n), W.dtype), jnp.zeros((N, m), W.dtype), jnp.zeros((), W.dtype),
                     jnp.array(False))
    return first_usable(solve_lq, mu, none)


def tier_weights(kind, shift, W, WN, Wl, first, Pr1):
    """The stage and terminal weights ``(W_t, WN_t)`` of a descent tier (:func:`tier`): Newton's
    ``W``, ``WN``; shifted by ``shift·first``, ``shift·P_r1``; Gauss-Newton's ``Wl + first``,
    ``WN + P_r1``; first order's ``first = diag(h Q_r, h R_r)``, ``P_r1``."""
    Wt = jnp.where(kind == DirectionKind.NEWTON, W,
                   jnp.where(kind == DirectionKind.REGULARIZED, W + shift * first,
                             jnp.where(kind == DirectionKind.GAUSS_NEWTON, Wl + first, first)))
    WNt = jnp.where(kind == DirectionKind.NEWTON, WN,
                    jnp.where(kind == DirectionKind.REGULARIZED, WN + shift * Pr1,
                              jnp.where(kind == DirectionKind.GAUSS_NEWTON, WN + Pr1, Pr1)))
    return Wt, WNt


def tier(attempt, mu):
    """``(kind, shift)`` of attempt 0 … ``SHIFT_TRIES + 2`` of the descent tiers: Newton, then
    Newton shifted by ``mu, 10 mu, …``, then Gauss-Newton, then first order."""
    kind = jnp.where(attempt == 0, DirectionKind.NEWTON,
                     jnp.where(attempt <= SHIFT_TRIES, DirectionKind.REGULARIZED,
                               jnp.where(attempt == SHIFT_TRIES + 1, DirectionKind.GAUSS_NEWTON,
                                         DirectionKind.FIRST_ORDER)))
    shift = mu * 10.0 ** jnp.clip(attempt - 1, 0, SHIFT_TRIES - 1)
    return kind, shift


def first_usable(solve_lq, mu, none=None):
    """The first tier whose direction ``solve_lq(attempt)`` is a descent direction (every
    ``Quu`` positive definite, a finite negative slope); ``(direction, kind, shift)``.
    ``none``: a direction of ``solve_lq``'s shapes to start the loop with (its values are never
    used); by default zeros of the shapes ``jax.eval_shape`` finds, which traces the LQ solve
    once more."""

    def usable(d):
        return d.ok & (d.slope < 0) & jnp.isfinite(d.slope)

    last = SHIFT_TRIES + 2

    def cond(state):
        attempt, d = state
        return (attempt < 0) | ((~usable(d)) & (attempt < last))

    def body(state):
        attempt, _ = state
        return attempt + 1, solve_lq(attempt + 1)

    # attempt −1 holds no direction: the loop's body is the one LQ solve of the program
    if none is None:
        shapes = jax.eval_shape(solve_lq, jnp.array(0))
        none = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    attempt, direction = jax.lax.while_loop(cond, body, (jnp.array(-1), none))
    kind, shift = tier(attempt, mu)
    return direction, kind, shift
