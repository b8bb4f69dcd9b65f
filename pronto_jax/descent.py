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


def descent_direction(A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1):
    """Newton direction where it is a descent direction, otherwise first order.

    ``W (N, n+m, n+m)`` are the second-order weights, ``WN (n, n)`` the terminal
    one.  Returns ``(Direction, used_second_order)``.
    """
    n = A.shape[-1]
    newton = lq_direction(A, B, W[:, :n, :n], W[:, :n, n:], W[:, n:, n:], hlx, hlu, mx, WN)
    use_newton = newton.ok & (newton.slope < 0) & jnp.isfinite(newton.slope)

    def first_order():
        N, m = B.shape[0], B.shape[-1]
        Q = jnp.broadcast_to(hQr, (N, n, n))
        R = jnp.broadcast_to(hRr, (N, m, m))
        S = jnp.zeros((N, n, m), A.dtype)
        return lq_direction(A, B, Q, S, R, hlx, hlu, mx, Pr1)

    direction = jax.lax.cond(use_newton, lambda: newton, first_order)
    return direction, use_newton
