"""The PRONTO Newton loop: one compiled solve (``lax.while_loop`` over iterations).

The discrete problem (``derivatives.discretization``): minimise
``J(ξ) = Σ_k h L(x_k, u_k, t_k) + m(x_N)`` over trajectories ξ = (x, u) of the step
map ``x_{k+1} = F(x_k, u_k, t_k)``, ``x_0 = x0``; the constraints ``c(x, u, t) ≥ 0``
enter the running cost as ``L = l + ε Σ_j β_δ(σ_j(c_j))`` (``barrier``).

The solve projects the guess onto the trajectories (``projection``, with the
regulator at the guess curve, or an open-loop rollout of an inputs guess), then
iterates, at the trajectory ξ:

1. derivatives over the grid (``derivatives``): ``A_k = F_x``, ``B_k = F_u`` and
   the gradients ``h∇L_k``, ``∇m``;
2. the regulator ``K_k`` (it defines the projection ``P``) and the closed-loop
   costate ``q_{k+1}``: one backward sweep (``regulator``);
3. the Newton weights ``W_k = ∇²[h L_k + q_{k+1}ᵀ F_k]``, ``W_N = ∇²m``, and the
   descent direction ζ = (z, v) of the LQ model (``descent``): Newton, or a
   Levenberg-Marquardt shifted Newton, Gauss-Newton or first order where Newton
   is not a descent;
4. the Newton decrement ``λ = −Dh·ζ / 2``: a stage is done when
   ``λ < tol·max(1, |J|)`` (``stage_tol`` before the last barrier stage);
5. the Armijo line search on ``γ ↦ J(P(ξ + γζ))`` (``linesearch``); ξ ← P(ξ + γζ).

When a stage is done the next barrier stage (smaller ε, δ) starts from the same
trajectory (a stage before the last is also done after a full Newton step from a
decrement below ``Options.stage_advance`` times its tolerance); the solve converges
when the last stage is done.  With
``Options.polish_tol`` it then keeps taking steps (at most ``POLISH_MAX``) while the
decrement is above ``polish_tol·max(1, |J|)``: Newton's quadratic convergence makes
one or two of them bring the optimum to rounding error, which the derivatives of the
optimum need (``sensitivity``).  It stops on a non-finite direction (diverged), a
failed line search or the iteration limit, and reports which in
``Solution.status``; the regulator of the returned trajectory is its ``K``.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import derivatives, free
from pronto_jax.core.derivatives import Discretization, discretization
from pronto_jax.core.descent import (SHIFT_MAX, SHIFT_MIN, SHIFT_TRIES, Direction, DirectionKind, descent_direction)
from pronto_jax.core.linesearch import LineSearchResult, armijo
from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem
from pronto_jax.core.projection import project
from pronto_jax.core import regulator
from pronto_jax.core.regulator import regulator_and_costate
from pronto_jax.core.solution import History, Solution, Status

__all__ = ["solve", "coarsen_guess", "coarse_problem", "coarse_options", "refine", "newton_step_data", "first_order_data", "FirstOrder", "discretization", "Discretization", "TRACE_COUNT"]

#: Number of times the solve has been traced (compiled) in this process.
TRACE_COUNT = {"solve": 0}


class Pruning(NamedTuple):
    """Early pruning of a multi-start's start (:func:`solve`'s ``pruning``): traced data, so that
    new values compile nothing.  ``S`` is ``Options.barrier_stages``.

    - ``ceiling (S,)``: a stage before the last that ends with its cost (barrier terms included)
      above its ceiling stops the solve there (the start is clearly costlier than a start solved
      before it at the same barrier parameters).
    - ``x (R, S, N+1, n)``: the stage-end iterates (``History.stage_x``) of up to ``R`` starts
      already solved, NaN where none, and ``x_cost (R, S)`` their costs there
      (``History.stage_cost``); ``scale (n,)``: per state, the reciprocal of a distance (0: the
      state is not compared).  A stage before the last that ends within 1 of ``x[r, s]`` in
      ``max_k,i |scale_i (x_ki − x[r, s, k, i])|`` and at its cost (to :data:`SAME_COST`) stops
      the solve: it has come to the stationary point of the same barrier problem that a start
      already reached, and the continuation from there is the one that start took.  Only at
      the stage's end: an iterate on its way can pass that close to another start's point and
      still go on to a better one (a fleet of ten crossing a circle).

    A stopped solve ends ``Status.PRUNED`` with the iterate and cost where it stopped.
    :func:`no_pruning` prunes nothing.
    """

    ceiling: jax.Array
    x: jax.Array
    x_cost: jax.Array
    scale: jax.Array


#: A stage end at a reference's point costs what the reference did there to this (relative to
#: ``max(1, |cost|)``): both are stationary points of the same barrier problem (:class:`Pruning`).
SAME_COST = 1e-3


def no_pruning(problem: Problem, options: Options, refs: int) -> Pruning:
    """The :class:`Pruning` that prunes nothing, with room for ``refs`` reference starts (the
    shapes of a multi-start's pruning: a plan's own solve then runs the multi-start's program)."""
    S, N, n = int(options.barrier_stages), int(problem.N), int(problem.n_states)
    return Pruning(np.full(S, np.inf), np.full((refs, S, N + 1, n), np.nan), np.full((refs, S), np.nan),
                   np.zeros(n))


class _Config(NamedTuple):
    """The static part of a solve (part of the jit cache key)."""

    max_iter: int
    max_backtracks: int
    stages: int  # barrier continuation stages
    integrator: object
    from_curve: bool  # the guess is a curve (x, u) to project, not inputs to roll out
    hockey: tuple  # per constraint: through the hockey stick
    polish: bool  # Options.polish_tol is set (off: the loop holds no polish test at all)
    reg_blocks: Optional[tuple] = None  # the regulator's blocks (regulator.weight_blocks), None: dense


class _Data(NamedTuple):
    """The traced numbers of a solve (from :class:`Options`)."""

    Q_r: jax.Array  # regulator weights
    R_r: jax.Array
    P_r1: jax.Array
    eps: jax.Array  # (S,) barrier weight per stage
    delta: jax.Array  # (S,) barrier knee per stage
    tol: jax.Array  # decrement tolerance at the last stage
    stage_tol: jax.Array  # and before it
    armijo_c: jax.Array
    armijo_beta: jax.Array
    divergence_threshold: jax.Array
    first_stage: jax.Array  # the stage the continuation starts at
    polish_tol: jax.Array  # with cfg.polish: keep stepping while the decrement is above this
    stage_advance: jax.Array  # a full Newton step from a decrement below this times the stage's tolerance ends the stage
    theta0: jax.Array  # (p,) the free parameters' start (Problem.free; (0,) without)
    prune_cost: jax.Array  # (S,) a stage (not the last) that ends with its cost above this stops the solve
    prune_x: jax.Array  # (R, S, N+1, n) stage-end iterates of starts already solved (NaN: none)
    prune_x_cost: jax.Array  # (R, S) their costs there
    prune_scale: jax.Array  # (n,) an iterate within 1 of prune_x[r, stage] in max |scale (x − prune_x)| stops


#: Phases of the solve loop: project the guess, Newton iterations, the regulator at the end.
_PROJECT, _ITERATE, _FINAL = 0, 1, 2
#: Largest decrement of a first-order direction, relative to max(1, |J|) (:func:`_capped`).
FIRST_ORDER_CAP = 10.0
#: Most iterations a polish (``Options.polish_tol``) adds after convergence.
POLISH_MAX = 4
#: A last barrier stage done at a point that violates a constraint on the grid goes on with its
#: knee δ this much smaller, at most TIGHTEN_MAX times (then it ends ``INFEASIBLE``).  The
#: approximate barrier's optimum keeps ``c ≥ δ`` only while the constraint's multiplier stays below
#: ``ε/δ``; a class pressed hard against an obstacle (a current pushing the vehicle onto it) needs
#: more, and its optimum at the schedule's last δ lies inside the constraint.
TIGHTEN = 1e-2
TIGHTEN_MAX = 2


class _LoopState(NamedTuple):
    """The carry of the solve's ``lax.while_loop``."""

    # the iterate: a trajectory, its cost at the stage in force, the regulator taken there
    x: jax.Array  # (N+1, n)
    u: jax.Array  # (N, m)
    J: jax.Array  # J(x, u) at the current stage's ε, δ (inf before the projection)
    K: jax.Array  # (N, m, n) the regulator of the last pass
    # barrier continuation, polish and Levenberg-Marquardt shift
    stage: jax.Array  # index into the ε, δ schedules
    polished: Optional[jax.Array]  # polish iterations taken after convergence (None: no polish)
    mu: jax.Array  # the shift the next iteration's regularised Newton tries first
    # loop control
    it: jax.Array  # Newton iterations done
    phase: jax.Array  # _PROJECT, _ITERATE or _FINAL
    status: jax.Array  # a Status (MAX_ITERATIONS until something else happens)
    done: jax.Array  # bool: leave the loop
    # per-iteration records
    history: History
    # the free parameters θ (Problem.free): decision variables with the trajectory; (0,) without
    theta: jax.Array
    # times the last stage's δ was made TIGHTEN smaller (its optimum violated a constraint)
    tighten: jax.Array
    # each barrier stage's last iterate and its cost there (NaN: not reached; History.stage_x)
    stage_x: jax.Array  # (S, N+1, n)
    stage_cost: jax.Array  # (S,)


class _Solve(NamedTuple):
    """What every step of the loop reads: the discrete problem and the solve's settings."""

    d: Discretization  # at the iterate's θ when the problem has free parameters
    data: _Data
    cfg: _Config
    x0: jax.Array
    problem: Problem
    disc: Callable  # θ -> the Discretization of the problem at θ (free parameters), else None


def _diverged(x, threshold):
    return (~jnp.all(jnp.isfinite(x))) | (jnp.max(jnp.abs(x)) > threshold)


def _forward_fill(x, threshold):
    """Replace rows after the first non-finite (or over-threshold) one by the last good row."""

    def step(last, row):
        good = jnp.all(jnp.isfinite(row)) & (jnp.max(jnp.abs(row)) <= threshold)
        row = jnp.where(good, row, last)
        return row, row

    _, out = jax.lax.scan(step, x[0], x)
    return out


class FirstOrder(NamedTuple):
    """The first-order data of an iterate ``(x, u)`` (:func:`first_order_data`)."""
    K: jax.Array  # (N, m, n) the regulator's gains
    q_next: jax.Array  # (N, n) its closed-loop costates q_1 … q_N
    A: jax.Array  # (N, n, n) ∂f/∂x of the step map
    B: jax.Array  # (N, n, m) ∂f/∂u
    stages: object  # the integrator's stages (for the second derivatives)
    hlx: jax.Array  # (N+1, n) the gradient of the cost in x (terminal row last)
    hlu: jax.Array  # (N, m) in u
    mx: jax.Array  # the barrier's first-order terms (:func:`pronto_jax.core.derivatives.gradients`)


def first_order_data(d: Discretization, x, u, eps, delta, Qr, Rr, Pr1, blocks=None) -> FirstOrder:
    """Linearisation, gradients, regulator and costate at ``(x, u)`` (any curve); ``blocks``
    (static): the regulator's sweep block by block (:func:`regulator.weight_blocks`)."""
    h = d.h
    A, B, stages = derivatives.linearize(d, x, u)
    hlx, hlu, mx = derivatives.gradients(d, x, u, eps, delta)
    K, q_next = regulator_and_costate(A, B, hlx, hlu, mx, h * Qr, h * Rr, Pr1, blocks=blocks)
    return FirstOrder(K, q_next, A, B, stages, hlx, hlu, mx)


def _direction(d: Discretization, x, u, eps, delta, Qr, Rr, Pr1, mu, first: FirstOrder):
    """Second-order weights and the descent direction, from :func:`first_order_data`."""
    h = d.h
    W, Wl, WN = derivatives.newton_weights(d, x, u, eps, delta, first.stages, first.q_next)
    return descent_direction(first.A, first.B, W, WN, first.hlx, first.hlu, first.mx, h * Qr, h * Rr, Pr1, Wl, mu)


def newton_step_data(d: Discretization, x, u, eps, delta, Qr, Rr, Pr1, mu=1e-2):
    """Everything one iteration needs at the trajectory ``(x, u)``.

    Returns ``(K, direction, kind, mu_used)`` (see :func:`descent.descent_direction`).
    """
    first = first_order_data(d, x, u, eps, delta, Qr, Rr, Pr1)
    direction, kind, mu_used = _direction(d, x, u, eps, delta, Qr, Rr, Pr1, mu, first)
    return first.K, direction, kind, mu_used


# -- the steps of one pass of the loop ---------------------------------------------------------
def _regulator_pass(c: _Solve, s: _LoopState, eps, delta, projecting):
    """Steps 1-2 at the iterate: derivatives, regulator ``K`` and costate.

    Projecting an inputs guess, ``K`` is 0: its open-loop rollout.
    """
    data = c.data
    first = first_order_data(c.d, s.x, s.u, eps, delta, data.Q_r, data.R_r, data.P_r1, blocks=c.cfg.reg_blocks)
    K = first.K
    if not c.cfg.from_curve:
        K = jnp.where(projecting, 0.0, K)
    return first, K


def _newton_direction(c: _Solve, s: _LoopState, eps, delta, first, iterate):
    """Step 3: ``((Direction, δθ), kind, shift used)``; a zero direction outside the iterations
    (δθ the step of the free parameters, empty without)."""
    data = c.data

    def newton():
        if c.disc is not None:  # free parameters: the augmented Newton step (pronto_jax.core.free)
            W, Wl, _ = derivatives.newton_weights(c.d, s.x, s.u, eps, delta, first.stages, first.q_next)
            return free.direction(c.problem, c.disc, c.d, s.x, s.u, s.theta, eps, delta, first, W=W, Wl=Wl,
                                  Q_r=data.Q_r, R_r=data.R_r, P_r1=data.P_r1, mu=s.mu)
        dirn, kind, mu_used = _direction(c.d, s.x, s.u, eps, delta, data.Q_r, data.R_r, data.P_r1, s.mu, first)
        return (dirn, jnp.zeros_like(s.theta)), kind, mu_used

    def none():
        zero = Direction(jnp.zeros_like(s.x), jnp.zeros_like(s.u), jnp.array(0.0), jnp.array(True))
        return (zero, jnp.zeros_like(s.theta)), jnp.array(DirectionKind.NEWTON), s.mu

    (dirn, dtheta), kind, mu_used = jax.lax.cond(iterate, newton, none)
    return _capped(dirn, dtheta, kind, s.J), kind, mu_used


def _capped(dirn: Direction, dtheta, kind, J):
    """A first-order direction scaled so that its decrement is at most ``FIRST_ORDER_CAP·max(1, |J|)``.

    The first-order tier (every shifted Newton model and the Gauss-Newton one failed) has the
    regulator weights ``diag(h Q_r, h R_r)`` as its model, whose scale is arbitrary: near a stiff
    barrier (δ small) its step and its predicted decrease can be thousands of times the cost
    itself, and the Armijo search's ``max_backtracks`` then run out before a step that small.
    Scaling a first-order direction is the same as scaling its weights (the model is quadratic
    with them), so it stays a descent direction; the other tiers are left as they are.
    """
    decrement = -0.5 * dirn.slope
    limit = FIRST_ORDER_CAP * jnp.maximum(1.0, jnp.abs(J))
    big = (kind == DirectionKind.FIRST_ORDER) & jnp.isfinite(decrement) & (decrement > limit)
    scale = jnp.where(big, limit / jnp.where(big, decrement, 1.0), 1.0)
    return Direction(dirn.z * scale, dirn.v * scale, dirn.slope * scale, dirn.ok), dtheta * scale


def _next_shift(mu, kind, mu_used, iterate):
    """The Levenberg-Marquardt shift for the next iteration.

    Shrink after a success (Newton; or a shifted Newton: a tenth of the shift that
    worked); after every shift failed (Gauss-Newton or first order), start the next
    iteration from the largest shift tried.
    """
    mu_next = jnp.where(kind == DirectionKind.NEWTON, jnp.maximum(mu / 10.0, SHIFT_MIN),
                        jnp.where(kind == DirectionKind.REGULARIZED, mu_used / 10.0,
                                  jnp.minimum(mu * 10.0 ** (SHIFT_TRIES - 1), SHIFT_MAX)))
    return jnp.where(iterate, mu_next, mu)


class _Test(NamedTuple):
    """Step 4: the decrement test of an iteration."""

    decrement: jax.Array  # −Dh·ζ / 2
    finite: jax.Array  # the direction is finite
    small: jax.Array  # the decrement is below the stage's tolerance: the stage is done
    is_last: jax.Array  # at the last barrier stage
    tol: jax.Array  # the stage's decrement tolerance (absolute)
    polish: Optional[jax.Array]  # converged, but the decrement is above polish_tol: one more step


def _decrement_test(c: _Solve, s: _LoopState, dirn: Direction, iterate) -> _Test:
    data = c.data
    decrement = -0.5 * dirn.slope
    finite = jnp.isfinite(dirn.slope) & jnp.all(jnp.isfinite(dirn.z)) & jnp.all(jnp.isfinite(dirn.v))
    is_last = s.stage == c.cfg.stages - 1
    scale = jnp.maximum(1.0, jnp.abs(s.J))
    tol = jnp.where(is_last, data.tol, data.stage_tol) * scale
    small = iterate & finite & (decrement < tol)
    polish = None
    if c.cfg.polish:
        polish = small & is_last & (decrement >= data.polish_tol * scale) & (s.polished < POLISH_MAX)
    return _Test(decrement, finite, small, is_last, tol, polish)


def _step(c: _Solve, s: _LoopState, dirn: Direction, dtheta, K, eps, delta, need_step,
          projecting) -> LineSearchResult:
    """Step 5: the Armijo search along ``P(ξ + γζ)``; projecting the guess, its first
    trial (γ = 1 and no direction) is the projection, taken whatever its cost.  With
    free parameters the trial is at ``θ + γδθ``: its grid, step map and cost."""
    data, d = c.data, c.d
    x, u, J = s.x, s.u, s.J

    def do_step():
        def trial(gamma):
            dt = d if c.disc is None else c.disc(s.theta + gamma * dtheta)
            xt, ut = project(dt.step, c.x0, x + gamma * dirn.z, u + gamma * dirn.v, K, dt.t)
            Jt = dt.cost(xt, ut, eps, delta)
            return xt, ut, Jt, ~_diverged(xt, data.divergence_threshold) & jnp.all(jnp.isfinite(ut))

        return armijo(trial, J, dirn.slope, c=data.armijo_c, beta=data.armijo_beta,
                      max_backtracks=c.cfg.max_backtracks, x_init=x, u_init=u, accept_first=projecting)

    def no_step():
        return LineSearchResult(x, u, J, jnp.array(0.0, J.dtype), jnp.array(False), jnp.array(0))

    return jax.lax.cond(need_step, do_step, no_step)


def _continuation(c: _Solve, s: _LoopState, test: _Test, ls: LineSearchResult, kind, theta_next, iterate):
    """The next barrier stage and the cost there: a done stage (not the last) moves on,
    its cost re-evaluated at the new ε, δ.

    A stage is done when its decrement is below the stage tolerance (the trajectory
    unchanged), or after a full Newton step (γ = 1) from a decrement below
    ``Options.stage_advance`` times it: Newton converges quadratically there, so the
    stepped trajectory would pass the test at the next iteration, whose only work
    would be to find that out; the stage ends at once instead (the last stage is
    always ended by the test itself).
    """
    data = c.data
    stepped = (iterate & ls.accepted & (ls.step == 1.0) & (kind == DirectionKind.NEWTON)
               & (test.decrement < data.stage_advance * test.tol) & ~test.small)
    advance = (test.small | stepped) & ~test.is_last
    stage = jnp.where(advance, s.stage + 1, s.stage)
    d = c.d if c.disc is None else c.disc(theta_next)
    J = jnp.where(advance, d.cost(ls.x, ls.u, data.eps[stage], data.delta[stage]), ls.cost)
    return stage, J, advance


def _control(c: _Solve, s: _LoopState, test: _Test, ls: LineSearchResult, need_step, iterate, projecting,
             tightening, pruned):
    """Status and loop control after a pass: ``(x, status, it, done, phase)``.

    The projected guess diverged when non-finite or beyond the threshold (its last
    good rows are kept, and the regulator is taken there).  A polish step that finds
    no decrease ends the solve, converged (its iterate already passed the test).
    When the trajectory moved since ``K`` was taken, one more pass (phase
    ``_FINAL``) takes it at the end.
    """
    thresh = c.data.divergence_threshold
    bad0 = projecting & (_diverged(ls.x, thresh) | ~jnp.isfinite(ls.cost))
    x = jnp.where(bad0, _forward_fill(ls.x, thresh), ls.x)
    failed = need_step & ~ls.accepted
    converged = test.small & test.is_last & ~tightening
    status = s.status
    status = jnp.where(iterate & ~test.finite, Status.DIVERGED, status)
    status = jnp.where(converged, Status.CONVERGED, status)
    if test.polish is not None:
        failed_search, finished = failed & ~test.polish, converged & ~test.polish
    else:
        failed_search, finished = failed, converged
    status = jnp.where(iterate & failed_search, Status.LINE_SEARCH_FAILED, status)
    status = jnp.where(bad0, Status.DIVERGED, status)
    status = jnp.where(pruned, Status.PRUNED, status)
    it = jnp.where(iterate, s.it + 1, s.it)
    stop = (iterate & ((~test.finite) | finished | failed | (it >= c.cfg.max_iter))) | bad0 | pruned
    moved = (iterate & ls.accepted) | bad0
    done = (s.phase == _FINAL) | (stop & ~moved)
    phase = jnp.where(stop, _FINAL, jnp.where(projecting, _ITERATE, s.phase))
    return x, status, it, done, phase


def _record(c: _Solve, s: _LoopState, iterate, eps, test: _Test, ls: LineSearchResult, kind) -> History:
    """The iteration's entry in the history (none outside the iterations)."""
    i = jnp.where(iterate, s.it, c.cfg.max_iter)  # out of range: the write is dropped
    h = s.history

    def at(a, v):
        return a.at[i].set(v, mode="drop")

    return History(cost=at(h.cost, s.J), decrement=at(h.decrement, test.decrement), step=at(h.step, ls.step),
                   second_order=at(h.second_order, kind == DirectionKind.NEWTON), direction=at(h.direction, kind),
                   eps=at(h.eps, eps), trials=at(h.trials, ls.trials))


def _feasible(c: _Solve, x, u, theta):
    """Whether the trajectory satisfies every constraint on the grid (path and terminal); True
    without constraints.  A converged solve that fails it ends ``INFEASIBLE`` (:func:`_solution`)."""
    ok = jnp.array(True)
    d = c.d
    if d.raw_constraints is not None:
        ok &= jnp.min(jax.vmap(d.raw_constraints)(x[:-1], u, d.t[:-1])) >= 0
    if c.problem.terminal_constraints is not None:
        pf = c.problem if c.disc is None else free.with_theta(c.problem, theta)
        ok &= jnp.min(c.problem.terminal_constraints(x[-1], pf.params)) >= 0
    return ok


def _delta(c: _Solve, s: _LoopState):
    """The barrier knee in force: the stage's, made smaller by tightening (:data:`TIGHTEN`)."""
    return c.data.delta[s.stage] * TIGHTEN ** s.tighten.astype(c.data.delta.dtype)


def _pass(c: _Solve, s: _LoopState) -> _LoopState:
    """One pass of the loop: the projection of the guess, a Newton iteration, or the final regulator."""
    if c.disc is not None:  # free parameters: the discrete problem at the iterate's θ
        c = c._replace(d=c.disc(s.theta))
    iterate, projecting = s.phase == _ITERATE, s.phase == _PROJECT
    eps, delta = c.data.eps[s.stage], _delta(c, s)
    first, K = _regulator_pass(c, s, eps, delta, projecting)
    (dirn, dtheta), kind, mu_used = _newton_direction(c, s, eps, delta, first, iterate)
    mu = _next_shift(s.mu, kind, mu_used, iterate)
    test = _decrement_test(c, s, dirn, iterate)
    # the last stage done outside a constraint: it goes on at a smaller δ (no step at this one)
    done_last = test.small & test.is_last & (s.tighten < TIGHTEN_MAX)
    tightening = jax.lax.cond(done_last, lambda: ~_feasible(c, s.x, s.u, s.theta),  # only when it is needed
                              lambda: jnp.array(False))
    if test.polish is not None:
        test = test._replace(polish=test.polish & ~tightening)
    more = ~test.small if test.polish is None else ~test.small | test.polish  # take a step
    need_step = (iterate & test.finite & more) | projecting
    ls = _step(c, s, dirn, dtheta, K, eps, delta, need_step, projecting)
    theta = s.theta + ls.step * dtheta
    stage, J, advance = _continuation(c, s, test, ls, kind, theta, iterate)
    pruned = _pruned(c, s, ls, advance, iterate)
    stage, J = jnp.where(pruned, s.stage, stage), jnp.where(pruned, ls.cost, J)
    ended = advance | pruned  # the stage's last iterate: recorded
    stage_x = s.stage_x.at[s.stage].set(jnp.where(ended, ls.x, s.stage_x[s.stage]))  # one row, not a select
    stage_cost = s.stage_cost.at[s.stage].set(jnp.where(ended, ls.cost, s.stage_cost[s.stage]))  # of the whole
    tighten = s.tighten + tightening
    J = jnp.where(tightening, c.d.cost(ls.x, ls.u, eps, delta * TIGHTEN), J)
    x, status, it, done, phase = _control(c, s, test, ls, need_step, iterate, projecting, tightening, pruned)
    history = _record(c, s, iterate, eps, test, ls, kind)
    polished = None if test.polish is None else s.polished + (iterate & test.polish)
    return _LoopState(x=x, u=ls.u, J=J, K=K, stage=stage, polished=polished, mu=mu, it=it, phase=phase,
                      status=status, done=done, history=history, theta=theta, tighten=tighten,
                      stage_x=stage_x, stage_cost=stage_cost)


def _pruned(c: _Solve, s: _LoopState, ls: LineSearchResult, advance, iterate):
    """Early pruning (:class:`Pruning`): the stage ended above its ceiling, or at a reference
    start's point at the end of this stage (within reach of it, at its cost)."""
    data = c.data
    above = advance & (ls.cost > data.prune_cost[s.stage])
    ref = data.prune_x[:, s.stage]  # (R, N+1, n)
    ref_cost = data.prune_x_cost[:, s.stage]  # (R,)
    there = jnp.all(jnp.isfinite(ref), axis=(1, 2)) & jnp.isfinite(ref_cost)  # NaN: no reference (NaN
    ref = jnp.where(there[:, None, None], ref, 0.0)  # is not compared: XLA's max need not propagate it)
    dist = jnp.max(jnp.abs(data.prune_scale * (ls.x[None] - ref)), axis=(1, 2))
    same = jnp.abs(ls.cost - jnp.where(there, ref_cost, 0.0)) <= SAME_COST * jnp.maximum(1.0, jnp.abs(ls.cost))
    return above | (advance & jnp.any(there & (dist < 1.0) & same) & jnp.any(data.prune_scale > 0))


def _empty_history(max_iter: int) -> History:
    nan = jnp.full((max_iter,), jnp.nan)
    return History(cost=nan, decrement=nan, step=nan, second_order=jnp.zeros((max_iter,), bool),
                   direction=jnp.full((max_iter,), -1), eps=nan, trials=jnp.zeros((max_iter,), int))


@functools.partial(jax.jit, static_argnames=("cfg",))
def _pronto(problem: Problem, alpha, mu, data: _Data, cfg: _Config) -> Solution:
    """The solve: one ``lax.while_loop`` whose body (:func:`_pass`) holds the only copy of each piece.

    Its first pass (phase ``_PROJECT``) projects the guess curve ``(alpha, mu)``
    with the regulator at the curve (an open-loop rollout of ``mu`` for an inputs
    guess: gains 0); then the Newton iterations (``_ITERATE``); and, when the last
    iteration moved the trajectory, one more pass (``_FINAL``) for the regulator
    at the final trajectory.  Each of the linearisation, the regulator and the
    projection is thus compiled once instead of three times (a shorter XLA
    compile), at the run time of the separate pieces.
    """
    TRACE_COUNT["solve"] += 1
    disc = None
    if problem.free is not None:  # static: free parameters θ among the decision variables
        def disc(theta):
            return discretization(free.with_theta(problem, theta), cfg.integrator, cfg.hockey)
    d = discretization(problem, cfg.integrator, cfg.hockey) if disc is None else disc(data.theta0)
    c = _Solve(d, data, cfg, problem.x0, problem, disc)
    N, n, m = alpha.shape[0] - 1, alpha.shape[1], mu.shape[1]
    init = _LoopState(x=alpha, u=mu, J=jnp.array(jnp.inf), K=jnp.zeros((N, m, n)), stage=data.first_stage,
                      polished=jnp.array(0) if cfg.polish else None, mu=jnp.array(1e-2), it=jnp.array(0),
                      phase=jnp.array(_PROJECT),
                      status=jnp.array(Status.MAX_ITERATIONS), done=jnp.array(False),
                      history=_empty_history(cfg.max_iter), theta=data.theta0, tighten=jnp.array(0),
                      stage_x=jnp.full((cfg.stages, N + 1, n), jnp.nan), stage_cost=jnp.full((cfg.stages,), jnp.nan))
    # ``s.it >= 0`` always holds; it makes the condition read two carry entries.  On ``~s.done``
    # alone XLA takes ``done`` for an induction variable and, at each of its while-loop passes,
    # copies out and simplifies everything the next ``done`` depends on (the whole body) to look
    # for a trip count: a quarter of the solve's compile (BENCHMARKS.md).
    s = jax.lax.while_loop(lambda s: ~s.done & (s.it >= 0), functools.partial(_pass, c), init)
    if disc is not None:
        c = c._replace(d=disc(s.theta))
    return _solution(c, problem, s)


def _solution(c: _Solve, problem: Problem, s: _LoopState) -> Solution:
    """The :class:`Solution` of the loop's last state."""
    d = c.d
    x, u, status = s.x, s.u, s.status
    never_finite = (s.it == 0) & (status == Status.DIVERGED)  # the projected guess itself diverged
    u = jnp.where(jnp.isfinite(u), u, 0.0)
    eps, delta = c.data.eps[s.stage], _delta(c, s)
    K = jnp.where(jnp.isfinite(s.K), s.K, 0.0)
    status = jnp.where((status == Status.CONVERGED) & ~_feasible(c, x, u, s.theta), Status.INFEASIBLE, status)
    cost = jnp.where(never_finite, jnp.inf, s.J)
    raw = jnp.where(never_finite, jnp.inf, d.raw_cost(x, u))
    return Solution(t=d.t, x=x, u=u, K=K, cost=cost, raw_cost=raw, status=status,
                    converged=status == Status.CONVERGED, iterations=s.it, eps=eps, delta=delta,
                    history=_stages_recorded(s), theta=None if c.disc is None else free.as_dict(problem, s.theta))


def _stages_recorded(s: _LoopState) -> History:
    """The history with each stage's last iterate and cost, the last stage's where the loop ended
    there (any status but a pruned one: those stages were recorded where they stopped)."""
    last = (s.status != Status.PRUNED) & (s.it > 0)
    stage_x = jnp.where(last, s.stage_x.at[s.stage].set(s.x), s.stage_x)
    stage_cost = jnp.where(last, s.stage_cost.at[s.stage].set(s.J), s.stage_cost)
    return dataclasses.replace(s.history, stage_x=stage_x, stage_cost=stage_cost)


def _check_array(name, a, shape):
    try:
        a = jnp.asarray(a, dtype=jnp.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected an array of floats of shape {shape}, got {a!r}") from err
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not isinstance(a, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a))):
        raise ValueError(f"{name}: expected finite values")
    return a


def _parse_guess(problem: Problem, guess):
    """``(alpha, mu, from_curve, m)`` from the guess (see :func:`solve`)."""
    N, n = problem.N, problem.n_states
    if guess is None:
        if problem.n_inputs is None:
            raise ValueError("guess: no guess given and the problem has no n_inputs; pass one of them")
        m = problem.n_inputs
        return jnp.zeros((N + 1, n)), jnp.zeros((N, m)), False, m
    if isinstance(guess, Solution):
        guess = (guess.x, guess.u)
    if isinstance(guess, (tuple, list)):
        if len(guess) != 2:
            raise ValueError("guess: expected inputs u (N, m), a pair (x (N+1, n), u (N, m)) or a Solution")
        xg, ug = guess
        ug = jnp.asarray(ug, dtype=jnp.float64)
        m = ug.shape[-1] if ug.ndim == 2 else -1
        ug = _check_array("guess inputs", ug, (N, m))
        xg = _check_array("guess states", xg, (N + 1, n))
        return xg, ug, True, m
    ug = jnp.asarray(guess, dtype=jnp.float64)
    m = ug.shape[-1] if ug.ndim == 2 else -1
    ug = _check_array("guess", ug, (N, m if m > 0 else (problem.n_inputs or 1)))
    return jnp.zeros((N + 1, n)), ug, False, m


def solve(problem: Problem, guess=None, *, options: Optional[Options] = None, pruning: Optional[Pruning] = None) -> Solution:
    """Solve ``problem`` with PRONTO; one compiled ``lax.while_loop``.

    Args:
        problem: a :class:`Problem`.
        guess: ``None`` (zero inputs, or the problem's ``n_inputs``), inputs
            ``u (N, m)`` (their open-loop rollout is the first iterate), a pair
            ``(x (N+1, n), u (N, m))`` (a curve, projected onto the trajectories
            with the regulator), or a previous :class:`Solution` (a warm start).
        options: :class:`Options`.
        pruning: ``None``, or a :class:`Pruning` (a multi-start's early pruning: the starts
            already solved; :mod:`pronto_jax.missions.multistart`).

    Returns a :class:`Solution`; failures are reported in its ``status``, never
    raised, and the last good iterate is kept.  ``solve`` can be ``jax.vmap``-ped
    over the data of the problem (``x0``, ``T``, ``params``) and the guess.
    """
    alpha, mu, data, cfg = _prepare(problem, guess, options, pruning)
    c = 1 if options is None else int(options.coarse)
    if c > 1:
        _check_factor(problem.N, c, "options.coarse")
        alpha, mu, data = _coarse_start(problem, alpha, mu, data, cfg, c)
        cfg = cfg._replace(from_curve=True)
    return _pronto(problem, alpha, mu, data, cfg)


def _prepare(problem: Problem, guess, options: Optional[Options], pruning: Optional[Pruning] = None):
    """``(alpha, mu, data, cfg)`` of a solve: the guess parsed and the options as data and config."""
    if not isinstance(problem, Problem):
        raise ValueError(f"problem: expected a pronto_jax.Problem, got {type(problem).__name__}")
    options = Options() if options is None else options
    if not isinstance(options, Options):
        raise ValueError(f"options: expected a pronto_jax.Options, got {type(options).__name__}")
    alpha, mu, from_curve, m = _parse_guess(problem, guess)
    if problem.n_inputs is not None and m != problem.n_inputs:
        raise ValueError(f"guess: inputs have {m} columns but the problem has n_inputs={problem.n_inputs}")
    k = problem.check_shapes(m)
    problem.check_memory(m, integrator=options.integrator)
    n = problem.n_states
    eps, delta = options.schedules(k > 0 or problem.terminal_constraints is not None or problem.free is not None)
    data = _Data(
        Q_r=jnp.asarray(options.weight("Q_r", n)), R_r=jnp.asarray(options.weight("R_r", m)),
        P_r1=jnp.asarray(options.weight("P_r1", n)),
        eps=jnp.asarray(eps), delta=jnp.asarray(delta),
        tol=jnp.asarray(float(options.tol)), stage_tol=jnp.asarray(float(options.stage_tol)),
        armijo_c=jnp.asarray(float(options.armijo_c)), armijo_beta=jnp.asarray(float(options.armijo_beta)),
        divergence_threshold=jnp.asarray(float(options.divergence_threshold)),
        first_stage=jnp.asarray(int(options.first_stage) % len(eps)),
        polish_tol=jnp.asarray(float(options.tol if options.polish_tol is None else options.polish_tol)),
        stage_advance=jnp.asarray(float(options.stage_advance)),
        theta0=free.initial_theta(problem) if problem.free is not None else jnp.zeros((0,)),
        **_pruning_data(problem, pruning, len(eps), int(options.barrier_stages)),
    )
    hockey = tuple(bool(b) for b in problem.hockey_mask(k)) if k else ()
    blocks = regulator.weight_blocks(problem.separable, options.weight("Q_r", n), options.weight("R_r", m),
                                     options.weight("P_r1", n))
    cfg = _Config(int(options.max_iter), int(options.max_backtracks), len(eps),
                  options.integrator, bool(from_curve), hockey, options.polish_tol is not None, blocks)
    return alpha, mu, data, cfg


def _pruning_data(problem: Problem, pruning: Optional[Pruning], S: int, stages: int) -> dict:
    """``_Data``'s pruning fields for a schedule of ``S`` stages from a :class:`Pruning` of
    ``Options.barrier_stages`` (``stages``) ones (none: no reference, no ceiling); a problem
    without constraints has one stage, the last."""
    N, n = int(problem.N), int(problem.n_states)
    if pruning is None:
        return dict(prune_cost=jnp.full((S,), jnp.inf), prune_x=jnp.full((0, S, N + 1, n), jnp.nan),
                    prune_x_cost=jnp.full((0, S), jnp.nan), prune_scale=jnp.zeros((n,)))
    if not isinstance(pruning, Pruning):
        raise ValueError(f"pruning: expected a solver.Pruning, got {type(pruning).__name__}")
    ceiling, x, x_cost, scale = (jnp.asarray(a, dtype=float) for a in pruning)
    if ceiling.shape != (stages,):
        raise ValueError(f"pruning.ceiling: expected one number per barrier stage (Options.barrier_stages), "
                         f"shape ({stages},), got shape {ceiling.shape}")
    if x.ndim != 4 or x.shape[1:] != (stages, N + 1, n):
        raise ValueError(f"pruning.x: expected shape (R, {stages}, {N + 1}, {n}), got shape {x.shape}")
    if x_cost.shape != x.shape[:2]:
        raise ValueError(f"pruning.x_cost: expected shape {x.shape[:2]} (one cost per iterate of pruning.x), "
                         f"got shape {x_cost.shape}")
    if scale.shape != (n,):
        raise ValueError(f"pruning.scale: expected shape ({n},), got shape {scale.shape}")
    return dict(prune_cost=ceiling[stages - S:], prune_x=x[:, stages - S:], prune_x_cost=x_cost[:, stages - S:],
                prune_scale=scale)


def coarse_problem(problem: Problem, guess, c: int):
    """The first half of ``Options.coarse = c`` as a solve of its own: ``(problem on every c-th
    grid point, the guess there)``.  Solved with the options less ``coarse`` and ``polish_tol``
    and handed to :func:`refine`, it gives what ``solve(problem, guess, options)`` gives with
    ``options.coarse = c``, as two programs (which compile at once, in two threads)."""
    _check_factor(problem.N, c, "coarse", low=2)
    alpha, mu, from_curve, _ = _parse_guess(problem, guess)
    alpha_c, mu_c = coarsen_guess(alpha, mu, c)
    return problem.replace(N=problem.N // c), ((alpha_c, mu_c) if from_curve else mu_c)


def _check_factor(N: int, c: int, what: str, low: int = 1):
    """Refuse a coarse factor ``c`` that does not divide ``N`` into at least 2 coarse steps."""
    if c < low or N % c or N // c < 2:
        raise ValueError(f"{what}: expected a factor of N = {N} leaving at least 2 coarse steps, got {c}")


def coarse_options(options: Options) -> Options:
    """The options of the coarse solve of :func:`coarse_problem` (no coarse start, no polish)."""
    return options.replace(coarse=1, polish_tol=None)


def refine(problem: Problem, coarse: Solution, guess=None, *, options: Optional[Options] = None) -> Solution:
    """The full-grid solve of ``Options.coarse`` from a coarse solution of :func:`coarse_problem`:
    its states interpolated, its inputs held, starting at the last barrier stage if it
    converged (and from its θ for free parameters).  ``guess``: the full grid's own guess, a
    pair ``(x, u)`` or a Solution, started from instead (at the first stage) when the coarse
    solve did not converge.  ``options.coarse`` is ignored."""
    options = Options() if options is None else options
    c = problem.N // coarse.u.shape[0]
    if c * coarse.u.shape[0] != problem.N:
        raise ValueError(f"coarse: expected a solution on a grid that divides N = {problem.N}, got "
                         f"{coarse.u.shape[0]} steps")
    start = _interpolate(coarse, c)
    if guess is not None:
        gx, gu, from_curve, _ = _parse_guess(problem, guess)
        if not from_curve:
            raise ValueError("guess: expected a pair (x (N+1, n), u (N, m)) or a Solution for refine")
        start = _fallback(coarse, start, (gx, gu))
    alpha, mu, data, cfg = _prepare(problem, start, options.replace(coarse=1))
    return _pronto(problem, alpha, mu, _from_coarse(problem, data, cfg, coarse), cfg)


def _fallback(coarse: Solution, start, guess):
    """``start`` where the coarse solve converged, else ``guess`` (both ``(x, u)`` on the full grid)."""
    ok = coarse.converged
    return tuple(jnp.where(ok, a, jnp.asarray(b, dtype=a.dtype)) for a, b in zip(start, guess))


def coarsen_guess(x, u, c: int):
    """A guess ``x (N+1, n)``, ``u (N, m)`` on every ``c``-th grid point: ``x[::c]`` and
    ``u`` averaged over each coarse step (``Options.coarse``; ``c`` divides ``N``).  Concrete
    arrays are coarsened with NumPy (before a plan's programs are traced, where three eager
    JAX operations would be three XLA compiles)."""
    if not isinstance(x, jax.core.Tracer) and not isinstance(u, jax.core.Tracer):
        x, u = np.asarray(x), np.asarray(u)
        return x[::c], u.reshape(u.shape[0] // c, c, -1).mean(axis=1)
    return x[::c], jnp.mean(u.reshape(u.shape[0] // c, c, -1), axis=1)


def _interpolate(coarse: Solution, c: int):
    """The full grid's start from a coarse solution: states linear between, inputs held.  Concrete
    arrays are interpolated with NumPy (host data between programs: no eager XLA compiles)."""
    xp = jnp if isinstance(coarse.x, jax.core.Tracer) or isinstance(coarse.u, jax.core.Tracer) else np
    x, u = xp.asarray(coarse.x), xp.asarray(coarse.u)
    N = u.shape[0] * c
    s = (xp.arange(c) / c)[None, :, None]
    x_fine = (x[:-1, None, :] * (1.0 - s) + x[1:, None, :] * s).reshape(N, -1)
    return xp.concatenate([x_fine, x[-1:]], axis=0), xp.repeat(u, c, axis=0)


def _from_coarse(problem: Problem, data, cfg: _Config, coarse: Solution):
    """``data`` with the first barrier stage the last one if the coarse solve converged, and θ
    from the coarse optimum for free parameters."""
    data = data._replace(first_stage=jnp.where(coarse.converged, cfg.stages - 1, data.first_stage))
    if problem.free is not None:  # the fine solve starts from the coarse optimum of θ
        data = data._replace(theta0=jnp.stack([coarse.theta[nm] for nm in free.names(problem)]))
    return data


def _coarse_start(problem: Problem, alpha, mu, data, cfg: _Config, c: int):
    """``Options.coarse``: solve on every ``c``-th grid point, interpolate back.

    Returns the full grid's start ``(alpha, mu, data)``: the coarse solution's
    states interpolated linearly, its inputs held over each coarse step, and the
    first barrier stage set to the last one if the coarse solve converged; if it did
    not, a guess curve ``(x, u)`` is kept as the start (an inputs guess is not: its
    rollout is not known here, so the coarse iterate is interpolated).
    """
    alpha_c, mu_c = coarsen_guess(alpha, mu, c)
    pc = problem.replace(N=problem.N // c)
    unpruned = data._replace(**_pruning_data(pc, None, cfg.stages, cfg.stages))  # references are the full grid's
    coarse = _pronto(pc, alpha_c, mu_c, unpruned, cfg._replace(polish=False))
    start = _interpolate(coarse, c)
    if cfg.from_curve:  # a coarse solve that did not converge: the full grid from the guess curve
        start = _fallback(coarse, start, (alpha, mu))
    return (*start, _from_coarse(problem, data, cfg, coarse))
