"""The PRONTO real-time iteration: one projected Newton step, split into two programs.

A receding-horizon planner that re-plans every period from a measured state can take a
single Newton step per period from the previous plan shifted onto the new grid: Diehl's
real-time iteration (M. Diehl, H. G. Bock, J. P. Schlöder, "A real-time iteration scheme
for nonlinear optimization in optimal feedback control", SIAM J. Control Optim. 43(5), 2005),
here on PRONTO's trajectory manifold instead of a multiple-shooting NLP.  Everything that does
not need the new state is done before it arrives, so that the time from the measurement to
the new plan is one forward sweep and one projection.

:func:`prepare` (the curve ``(x̃, ũ)``: the previous plan on the new grid; ``x̂_0 = x̃_0`` the
  state it predicts): project it from ``x̂_0`` with its regulator (a trajectory ξ̂ = (x̂, û) of
  the problem); at ξ̂ the linearisation ``A_k, B_k``, the gradients, the regulator ``K_k`` and
  the closed-loop costate (one backward sweep, :mod:`.regulator`), the Newton weights ``W_k``
  (the Hessians, :func:`.derivatives.newton_weights`) and the backward Riccati sweep of the
  Newton LQ problem (:func:`.descent.lq_backward`: gains ``K̃_k``, ``k̃_k`` and ``P_k``), with
  the solver's tiers where Newton is not a descent direction (a Levenberg-Marquardt shift,
  Gauss-Newton, first order scaled as the solver scales it); the Newton decrement at ξ̂.

:func:`feedback` (the problem with the measured state ``x_0``, and possibly new parameters
  data: a learnt current, a moved obstacle): the gaps ``c_k = F(x̂_k, û_k) − x̂_{k+1}`` of ξ̂ in
  the problem's dynamics (zero when the parameters did not change), their share of the LQ's
  affine gains through the stored sweep (``ρ_k = δr_{k+1} + P_{k+1} c_k``,
  ``δk_k = Quu_k⁻¹ B_kᵀ ρ_k``, ``δr_k = (A_k − B_k K̃_k)ᵀ ρ_k``: vector recursions, the
  factorisation is reused), the LQ's forward sweep from ``z_0 = x_0 − x̂_0``
  (``v_k = −K̃_k z_k − γ k̃_k − δk_k``, ``z_{k+1} = A_k z_k + B_k v_k + c_k``) and, in the same
  ``lax.scan``, the projection ``ξ = P(ξ̂ + ζ)`` from ``x_0`` with the regulator ``K``: a
  trajectory of the problem that starts at the measured state.  ``ζ`` is the Newton step of
  the problem whose initial state and parameters moved (to first order in the move: the
  tangential predictor of the parametric optimum, plus the Newton step at ξ̂).

The step is full (``γ = 1``), without a line search (the real-time iteration's contract:
one step per period, the iterate tracking the moving optimum); ``steps`` gives several step
lengths instead, projected together (one vmapped sweep) and the cheapest kept.  The barrier
weight and knee are those of one of the solver's continuation stages (``stage``).  Two
programs of fixed shapes (jit each; :mod:`pronto_jax.app.replan` does); no Python loop per
time step.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from pronto_jax.core import derivatives, solver
from pronto_jax.core.descent import DirectionKind, first_usable, lq_backward, tier, tier_weights
from pronto_jax.core.linalg import cho_solve, cholesky, mm, mv, sym, tmm, tmv
from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem
from pronto_jax.core.projection import project
from pronto_jax.core.regulator import regulator
from pronto_jax.core.solution import Status

__all__ = ["Prepared", "Step", "prepare", "feedback", "DEFAULT_STEPS"]

#: The feedback's step lengths: the full Newton step alone.
DEFAULT_STEPS = (1.0,)


class Prepared(NamedTuple):
    """What :func:`prepare` leaves for :func:`feedback` (arrays on the problem's grid)."""

    x: jax.Array  # (N+1, n) the predicted trajectory ξ̂, from x̂_0
    u: jax.Array  # (N, m)
    K: jax.Array  # (N, m, n) the projection's regulator at ξ̂
    A: jax.Array  # (N, n, n) F_x at ξ̂
    B: jax.Array  # (N, n, m) F_u
    Kl: jax.Array  # (N, m, n) the Newton LQ's feedback gains K̃
    kl: jax.Array  # (N, m) and affine gains k̃ (the step at ξ̂)
    P: jax.Array  # (N, n, n) the LQ value's Hessian P_{k+1}
    Acl: jax.Array  # (N, n, n) A_k − B_k K̃_k
    G: jax.Array  # (N, m, n) Quu_k⁻¹ B_kᵀ
    cost: jax.Array  # J(ξ̂) at the stage's barrier
    decrement: jax.Array  # the Newton decrement at ξ̂ (−Dh·ζ/2 of the step from z_0 = 0)
    kind: jax.Array  # the tier of the LQ (descent.DirectionKind)
    shift: jax.Array  # its Levenberg-Marquardt shift
    ok: jax.Array  # a finite descent direction was found


class Step(NamedTuple):
    """The outcome of :func:`feedback`."""

    x: jax.Array  # (N+1, n) the new plan, from the measured x_0
    u: jax.Array  # (N, m)
    K: jax.Array  # (N, m, n) its regulator (the one taken at ξ̂)
    status: jax.Array  # a Status: CONVERGED, MAX_ITERATIONS (one step taken) or DIVERGED
    step: jax.Array  # the step length taken
    cost: jax.Array  # J of the new plan at the stage's barrier (inf when not finite; NaN: one step, not evaluated)


class _LQ(NamedTuple):
    Kl: jax.Array
    kl: jax.Array
    P: jax.Array
    slope: jax.Array
    ok: jax.Array


def _stage_data(problem: Problem, x, u, options, stage):
    _, _, data, cfg = solver._prepare(problem, (x, u), Options() if options is None else options)
    d = derivatives.discretization(problem, cfg.integrator, cfg.hockey)
    return d, data, data.eps[stage], data.delta[stage]


def _newton_lq(A, B, W, WN, Wl, hlx, hlu, mx, hQr, hRr, Pr1, mu):
    """The backward sweep of the first usable tier of :func:`.descent.descent_direction`
    (its ``P_k`` kept), the slope of its step from ``z_0 = 0``, its tier, shift and
    ``Quu_k⁻¹ B_kᵀ``."""
    n = A.shape[-1]
    first = jnp.zeros_like(W).at[:, :n, :n].set(hQr).at[:, n:, n:].set(hRr)

    def solve_lq(attempt):
        Wt, WNt = tier_weights(*tier(attempt, mu), W, WN, Wl, first, Pr1)
        b = lq_backward(A, B, Wt[:, :n, :n], Wt[:, :n, n:], Wt[:, n:, n:], hlx, hlu, mx, WNt, costate=True)

        def fwd(z, inp):  # the step from z_0 = 0, for its slope
            A_k, B_k, K_k, k_k = inp
            v = -mv(K_k, z) - k_k
            return mv(A_k, z) + mv(B_k, v), (z, v)

        zN, (z, v) = jax.lax.scan(fwd, jnp.zeros(n, A.dtype), (A, B, b.K, b.k))
        slope = jnp.sum(hlx * z) + jnp.sum(hlu * v) + mx @ zN
        return _LQ(b.K, b.k, b.P[1:], slope, b.ok)

    N, m = B.shape[0], B.shape[-1]
    none = _LQ(jnp.zeros((N, m, n), W.dtype), jnp.zeros((N, m), W.dtype), jnp.zeros((N, n, n), W.dtype),
               jnp.zeros((), W.dtype), jnp.array(False))
    lq, kind, shift = first_usable(solve_lq, mu, none)
    Wt, _ = tier_weights(kind, shift, W, WN, Wl, first, Pr1)

    def gain(B_k, P_k, R_k):
        return cho_solve(cholesky(sym(R_k + tmm(B_k, mm(P_k, B_k)))), B_k.T)

    return lq, kind, shift, jax.vmap(gain)(B, lq.P, Wt[:, n:, n:])


def prepare(problem: Problem, x_curve, u_curve, K_curve=None, *, options: Optional[Options] = None,
            stage: int = -1, mu=1e-2) -> Prepared:
    """The preparation phase at the curve ``x_curve (N+1, n)``, ``u_curve (N, m)`` (the previous
    plan on ``problem``'s grid; ``x_curve[0]`` the predicted initial state; ``problem.x0`` is not
    used), projected with the regulator ``K_curve (N, m, n)`` (None: the regulator at the curve).

    ``options``: the solve's :class:`Options` (regulator weights, barrier schedule, tolerance);
    ``stage``: the barrier stage (index into the schedule, default the last); ``mu``: the first
    Levenberg-Marquardt shift tried where Newton is not a descent.  Traceable: jit it (the
    options and the stage static)."""
    d, data, eps, delta = _stage_data(problem, x_curve, u_curve, options, stage)
    if K_curve is None:
        A0, B0, _ = derivatives.linearize(d, x_curve, u_curve)
        K_curve = regulator(A0, B0, d.h * data.Q_r, d.h * data.R_r, data.P_r1)
    x, u = project(d.step, x_curve[0], x_curve, u_curve, K_curve, d.t)
    K, q_next, A, B, stages, hlx, hlu, mx = solver.first_order_data(d, x, u, eps, delta, data.Q_r, data.R_r,
                                                                     data.P_r1)
    W, Wl, WN = derivatives.newton_weights(d, x, u, eps, delta, stages, q_next)
    h = d.h
    lq, kind, shift, G = _newton_lq(A, B, W, WN, Wl, hlx, hlu, mx, h * data.Q_r, h * data.R_r, data.P_r1,
                                    jnp.asarray(mu, W.dtype))
    J = d.cost(x, u, eps, delta)
    # a first-order step scaled as the solver scales it (solver._capped): its decrement at most
    # FIRST_ORDER_CAP·max(1, |J|); from z_0 = 0 the step is linear in k̃
    decrement = -0.5 * lq.slope
    limit = solver.FIRST_ORDER_CAP * jnp.maximum(1.0, jnp.abs(J))
    big = (kind == DirectionKind.FIRST_ORDER) & jnp.isfinite(decrement) & (decrement > limit)
    scale = jnp.where(big, limit / jnp.where(big, decrement, 1.0), 1.0)
    return Prepared(x=x, u=u, K=K, A=A, B=B, Kl=lq.Kl, kl=lq.kl * scale, P=lq.P,
                    Acl=A - jax.vmap(mm)(B, lq.Kl), G=G, cost=J, decrement=decrement * scale, kind=kind,
                    shift=shift, ok=lq.ok & jnp.isfinite(lq.slope))


def feedback(problem: Problem, prep: Prepared, *, options: Optional[Options] = None, stage: int = -1,
             steps=DEFAULT_STEPS) -> Step:
    """The feedback phase from ``problem.x0`` (the measured state) with ``problem``'s data (the
    grid of :func:`prepare`'s problem; its parameters may have moved): the prepared sweep's
    forward pass and one projection from ``x0`` (module notes).  ``steps``: the step lengths
    of ``k̃`` tried (static; one vmapped sweep; the cheapest at the stage's barrier kept).

    The status is ``DIVERGED`` when the new plan is not finite (or no descent direction was
    prepared), ``CONVERGED`` when the prepared decrement was below ``options.tol·max(1, |J|)``
    (ξ̂ was optimal, the step only follows the moved state), else ``MAX_ITERATIONS`` (one
    step of an iteration that has not converged).  Traceable: jit it."""
    d, data, eps, delta = _stage_data(problem, prep.x, prep.u, options, stage)
    x0 = problem.x0
    c = jax.vmap(d.step)(prep.x[:-1], prep.u, d.t[:-1]) - prep.x[1:]

    def back(dr, inp):
        P_k, Acl_k, G_k, c_k = inp
        rho = dr + mv(P_k, c_k)
        return tmv(Acl_k, rho), mv(G_k, rho)

    _, dk = jax.lax.scan(back, jnp.zeros_like(x0), (prep.P, prep.Acl, prep.G, c), reverse=True)

    def trial(gamma):
        def fwd(carry, inp):
            z, x = carry
            A_k, B_k, Kl_k, kl_k, dk_k, c_k, K_k, xh_k, uh_k, t_k = inp
            v = -mv(Kl_k, z) - gamma * kl_k - dk_k
            u = uh_k + v + mv(K_k, xh_k + z - x)  # the projection of ξ̂ + ζ
            return (mv(A_k, z) + mv(B_k, v) + c_k, d.step(x, u, t_k)), (x, u)

        inp = (prep.A, prep.B, prep.Kl, prep.kl, dk, c, prep.K, prep.x[:-1], prep.u, d.t[:-1])
        (_, xN), (xs, us) = jax.lax.scan(fwd, (x0 - prep.x[0], x0), inp)
        return jnp.concatenate([xs, xN[None]]), us

    gammas = jnp.asarray(tuple(float(g) for g in steps))
    if gammas.shape[0] == 1:  # the cost is not needed (not evaluated: it is a third of the latency)
        x, u = trial(gammas[0])
        gamma, J = gammas[0], jnp.array(jnp.nan)
    else:
        xs, us = jax.vmap(trial)(gammas)
        Js = jax.vmap(lambda a, b: d.cost(a, b, eps, delta))(xs, us)
        best = jnp.argmin(jnp.where(jnp.isfinite(Js), Js, jnp.inf))
        x, u, gamma, J = xs[best], us[best], gammas[best], Js[best]
    finite = (jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u)) & prep.ok
              & ~solver._diverged(x, data.divergence_threshold))
    small = prep.decrement < data.tol * jnp.maximum(1.0, jnp.abs(prep.cost))
    status = jnp.where(~finite, Status.DIVERGED, jnp.where(small, Status.CONVERGED, Status.MAX_ITERATIONS))
    cost = J if gammas.shape[0] == 1 else jnp.where(jnp.isfinite(J), J, jnp.inf)
    return Step(x=x, u=u, K=prep.K, status=status, step=gamma, cost=cost)
