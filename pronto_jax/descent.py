"""The descent direction: the LQ problem of the Newton step, with a first-order fallback.

At a trajectory ξ, with ``z = δx`` and ``v = δu`` on the tangent space
(``z_{k+1} = A_k z_k + B_k v_k``, ``z_0 = 0``), minimise

    Σ_k [h ∇l_k·(z_k, v_k) + ½ (z_k, v_k)ᵀ W_k (z_k, v_k)] + ∇m·z_N + ½ z_Nᵀ W_N z_N.

Second-order weights (Newton): ``W_k = ∇²_{(x,u)} [h l(x, u) + q_{k+1}ᵀ F(x, u)]``
(the costate-weighted term is the second derivative of the projection
operator), ``W_N = ∇²m(x_N)``.  First-order weights: ``W_k = diag(h Q_r, h R_r)``,
``W_N = P_r1``, a guaranteed descent direction.

Backward Riccati (Cholesky solves, P symmetrised), forward rollout:

    Quu = R + BᵀPB,  Qux = Sᵀ + BᵀPA,  Qxx = Q + AᵀPA,  qu = h∇ᵤl + Bᵀr,  qx = h∇ₓl + Aᵀr
    K = Quu⁻¹Qux,  k = Quu⁻¹qu,  P ← Qxx − QuxᵀK,  r ← qx − Quxᵀk
    v_k = −K z_k − k,  z_{k+1} = A z_k + B v_k

The Newton direction is used when every ``Quu`` is positive definite (every
Cholesky succeeds) and the slope ``Dh·ζ`` is negative.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve


class Direction(NamedTuple):
    z: jax.Array  # (N+1, n)
    v: jax.Array  # (N, m)
    slope: jax.Array  # Dh·ζ
    ok: jax.Array  # every Quu positive definite


def lq_direction(A, B, Q, S, R, hlx, hlu, mx, PN) -> Direction:
    """Solve the descent LQ problem for weights ``Q (N,n,n)``, ``S (N,n,m)``, ``R (N,m,m)``."""
    n = A.shape[-1]

    def back(carry, inp):
        P, r, ok = carry
        A_k, B_k, Q_k, S_k, R_k, lx_k, lu_k = inp
        PA = P @ A_k
        PB = P @ B_k
        Quu = R_k + B_k.T @ PB
        Qux = S_k.T + B_k.T @ PA
        Qxx = Q_k + A_k.T @ PA
        qu = lu_k + B_k.T @ r
        qx = lx_k + A_k.T @ r
        L = jnp.linalg.cholesky(0.5 * (Quu + Quu.T))
        ok_k = jnp.all(jnp.isfinite(L))
        Kk = cho_solve((L, True), Qux)
        kk = cho_solve((L, True), qu)
        P_new = Qxx - Qux.T @ Kk
        r_new = qx - Qux.T @ kk
        return (0.5 * (P_new + P_new.T), r_new, ok & ok_k), (Kk, kk)

    (_, _, ok), (K, k) = jax.lax.scan(
        back, (PN, mx, jnp.array(True)), (A, B, Q, S, R, hlx, hlu), reverse=True
    )

    def fwd(z, inp):
        A_k, B_k, K_k, k_k = inp
        v = -K_k @ z - k_k
        return A_k @ z + B_k @ v, (z, v)

    zN, (z, v) = jax.lax.scan(fwd, jnp.zeros(n, A.dtype), (A, B, K, k))
    z = jnp.concatenate([z, zN[None]])
    slope = jnp.sum(hlx * z[:-1]) + jnp.sum(hlu * v) + mx @ zN
    return Direction(z, v, slope, ok)


NEWTON, GAUSS_NEWTON, FIRST_ORDER = 0, 1, 2
DIRECTION_NAMES = ("newton", "gauss_newton", "first_order")


def descent_direction(A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1, Wl=None):
    """The best available descent direction, in three tiers.

    1. Newton: the second-order weights ``W (N, n+m, n+m)``, ``WN (n, n)``.
    2. Where some ``Quu`` is not positive definite: Gauss-Newton weights, the
       Hessian ``Wl`` of ``h l`` alone (no costate term, barrier curvature kept)
       plus the regulator weights ``h Q_r, h R_r`` (a Levenberg-Marquardt shift);
       it keeps the scaling of the cost, where the plain first-order metric can
       crawl with tiny steps.
    3. First order: ``diag(h Q_r, h R_r)``, ``P_r1``; always a descent direction.

    Returns ``(Direction, kind)`` with ``kind`` one of NEWTON, GAUSS_NEWTON, FIRST_ORDER.
    """
    n = A.shape[-1]
    N, m = B.shape[0], B.shape[-1]
    Wl = jnp.zeros_like(W) if Wl is None else Wl
    first = jnp.zeros_like(W).at[:, :n, :n].set(hQr).at[:, n:, n:].set(hRr)

    def weights(tier):
        # one LQ solver in the compiled program, its weights picked by the tier
        Wt = jnp.where(tier == NEWTON, W, jnp.where(tier == GAUSS_NEWTON, Wl + first, first))
        WNt = jnp.where(tier == NEWTON, WN, jnp.where(tier == GAUSS_NEWTON, WN + Pr1, Pr1))
        return Wt[:, :n, :n], Wt[:, :n, n:], Wt[:, n:, n:], WNt

    def attempt(tier):
        Q, S, R, PN = weights(tier)
        return lq_direction(A, B, Q, S, R, hlx, hlu, mx, PN)

    def usable(d):
        return d.ok & (d.slope < 0) & jnp.isfinite(d.slope)

    def cond(state):
        tier, d = state
        return (~usable(d)) & (tier < FIRST_ORDER)

    def body(state):
        tier, _ = state
        return tier + 1, attempt(tier + 1)

    tier, direction = jax.lax.while_loop(cond, body, (jnp.array(NEWTON), attempt(jnp.array(NEWTON))))
    return direction, tier
