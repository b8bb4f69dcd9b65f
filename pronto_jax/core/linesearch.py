"""Armijo backtracking along the projected direction.

γ = 1, β, β², …: accept the first γ with

    J(P(ξ + γζ)) ≤ J(ξ) + c γ Dh·ζ        (c = 0.4, β = 0.7 by default)

where P is the projection with the regulator of the current iterate.  A
non-finite trial cost (or a trial state beyond the divergence threshold) is a
rejection, never an accepted step.  A ``lax.while_loop``: at most
``max_backtracks`` projections.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class LineSearchResult(NamedTuple):
    x: jax.Array
    u: jax.Array
    cost: jax.Array
    step: jax.Array  # the accepted γ (0 when none was)
    accepted: jax.Array
    trials: jax.Array  # projections run (1 … max_backtracks; 0 when no search ran)


def armijo(trial, cost0, slope, *, c, beta, max_backtracks, x_init, u_init, accept_first=False):
    """Backtrack ``trial(γ) -> (x, u, cost, finite_ok)`` from γ = 1.

    ``x_init``/``u_init`` are returned (with ``accepted=False``) when no step is
    accepted within ``max_backtracks`` tries.  ``accept_first``: take the first
    trial whatever its cost (the projection of a guess).
    """

    def cond(state):
        j, _, accepted = state[0], state[1], state[-1]
        return (~accepted) & (j < max_backtracks)

    def body(state):
        j, gamma, x, u, J, _ = state
        xt, ut, Jt, ok = trial(gamma)
        accept = (ok & jnp.isfinite(Jt) & (Jt <= cost0 + c * gamma * slope)) | accept_first
        x = jnp.where(accept, xt, x)
        u = jnp.where(accept, ut, u)
        J = jnp.where(accept, Jt, J)
        gamma_next = jnp.where(accept, gamma, gamma * beta)
        return j + 1, gamma_next, x, u, J, accept

    init = (jnp.array(0), jnp.array(1.0, cost0.dtype), x_init, u_init, cost0, jnp.array(False))
    trials, gamma, x, u, J, accepted = jax.lax.while_loop(cond, body, init)
    return LineSearchResult(x, u, J, jnp.where(accepted, gamma, 0.0), accepted, trials)
