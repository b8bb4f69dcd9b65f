"""The projection operator P(α, μ): a curve onto the trajectory manifold.

    x_0 = x0,   u_k = μ_k + K_k (α_k − x_k),   x_{k+1} = F(x_k, u_k, t_k)

A forward ``lax.scan``; with ``K = 0`` it is the open-loop rollout of ``μ``.
"""
from __future__ import annotations

import jax

from pronto_jax.core.linalg import mv


def project(step_map, x0, alpha, mu, K, t):
    """``x (N+1, n)``, ``u (N, m)`` of the closed-loop rollout.

    ``step_map(x, u, t) -> x_next``; ``alpha (N+1, n)``, ``mu (N, m)``,
    ``K (N, m, n)``, ``t (N+1,)``.
    """

    def step(x, inp):
        a_k, mu_k, K_k, t_k = inp
        u_k = mu_k + mv(K_k, a_k - x)
        x_next = step_map(x, u_k, t_k)
        return x_next, (x_next, u_k)

    _, (xs, us) = jax.lax.scan(step, x0, (alpha[:-1], mu, K, t[:-1]))
    return jax.numpy.concatenate([x0[None], xs]), us


def rollout(step_map, x0, u, t):
    """Open-loop rollout ``x (N+1, n)`` of the inputs ``u (N, m)``."""

    def step(x, inp):
        u_k, t_k = inp
        x_next = step_map(x, u_k, t_k)
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, (u, t[:-1]))
    return jax.numpy.concatenate([x0[None], xs])
