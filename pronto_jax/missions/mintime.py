"""Minimum time (and the weighted time-energy trade-off) as one PRONTO solve with T free.

The free-time mission problem (:func:`time_problem`) is the mission problem of
:mod:`.build` with

    running cost   w_T + w_E Σ_i P_i / 1000       (Σ_k h w_T = w_T T: the final time)
    terminal       every vehicle within TIME_POSITION_TOL_M of its goal position and
                   TIME_HEADING_TOL_DEG of its goal heading (constraints in the barrier,
                   ``build.terminal_constraints``), no terminal penalty
    free           T in ``mission.T_bounds`` (``Problem(free={"T": …})``)

Minimum time (``objective = "time"``) is ``w_T = 1`` with the small
``tuning.time_energy_weight`` as ``w_E`` (it only regularises); the trade-off
``energy + w·T`` is ``w_T = w`` with ``w_E = tuning.energy_weight``, and its curve
over ``w`` is one batched solve (:func:`weighted_tradeoff`).  The tolerances are
half of the plan checks' (``plan.POSITION_TOL_M``, ``plan.HEADING_TOL_DEG``), so a
plan on the tolerance boundary still passes them.
"""
from __future__ import annotations

import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import free, solver
from pronto_jax.core.options import Options
from pronto_jax.core.solution import Status
from pronto_jax.missions import build, plan, programs, result, search
from pronto_jax.missions.spec import Mission

TIME_POSITION_TOL_M = 0.25
TIME_HEADING_TOL_DEG = 5.0
#: Barrier weights of the free-time solve: from TIME_EPS_START (at ε = 1 the barrier outweighs the
#: time and its stage optimum sits at the upper bound of T, which costs iterations to come back from:
#: Example 1 at N = 500 took 69 iterations from ε = 1, 50 from 0.1) to TIME_EPS_END (the barrier
#: biases T* up by O(ε)) over TIME_BARRIER_STAGES stages.
TIME_EPS_START = 0.1
TIME_EPS_END = 1e-4
#: Final δ of the free-time solve: a saturated propeller's multiplier λ needs δ < ε/λ to stay
#: feasible on the grid (the approximate barrier's slope at δ is −ε/δ).
TIME_DELTA_END = 1e-6
TIME_BARRIER_STAGES = 4
#: Regulator input weight R_r of the free-time solve (the mission's own is 1e-2).  The running cost
#: of minimum time is nearly flat in the inputs (``time_energy_weight`` × power), so the Newton
#: weight ∇²(h L + qᵀF) of its inputs is dominated by the costate term, and q is the costate of the
#: projection's closed loop: a tighter regulator (smaller R_r) leaves a smaller costate term and a
#: positive definite Newton model far more often.  Example 1 (N = 500): 49 iterations, 31 of them
#: shifted, at 1e-2; 32 (11) at 3e-4; 27 (7) at 1e-4, which however fails the line search of a
#: two-vehicle crossing at N = 400 (its first-order fallback direction grows as 1/R_r).
TIME_R_R = 3e-4
#: Decrement tolerance of the free-time solve's barrier stages before the last (relative; the
#: solver's default is 1e-4).  Its last stage (ε = 1e-4, δ = 1e-6) is stiff and starts better from a
#: closer approximation of the previous stage's optimum: at 1e-3 Example 1 did not converge in 150
#: iterations; at 1e-5 Examples 1 (N = 500) and 3 (N = 400) take 30 and 25 iterations against 32 and 27
#: at 1e-4 (mixed at N = 100-200: between 6 fewer and 3 more).
TIME_STAGE_TOL = 1e-5


def initial_T(mission: Mission) -> float:
    """The free-time solve's starting T: the middle of ``mission.T_bounds``."""
    lo, hi = mission.T_bounds
    return 0.5 * (lo + hi)


#: Where in ``T_bounds`` a free-time solve starts again when it did not converge from the middle:
#: wide bounds put the middle far above the minimum time, and a slow guess there can drift off in
#: a current before the first Newton step.  A 12 m turn-around past an obstacle in a 0.5 m/s shear
#: current with T_bounds (10, 60) s: every start diverged at its projection from T = 35 s; from
#: 15 s (0.1) and 17.5 s (0.15) the multi-start found the faster class (12.40 s, as from the middle
#: of (10, 30) s), from 22.5 s (0.25) only the slower one (12.66 s).
RETRY_FRACTION = 0.1


def retry_T(mission: Mission, T_bounds=None) -> float:
    """The second starting T of a free-time solve: :data:`RETRY_FRACTION` of the way up ``T_bounds``."""
    lo, hi = (float(b) for b in (mission.T_bounds if T_bounds is None else T_bounds))
    return lo + RETRY_FRACTION * (hi - lo)


def time_problem(mission: Mission, *, time_weight=1.0, energy_weight=None, T0=None, x0=None, goals=None,
                 T_bounds=None):
    """The mission problem with ``T`` free in ``T_bounds`` (default ``mission.T_bounds``).

    ``time_weight`` w_T (data: ``vmap`` over it gives a trade-off curve) and
    ``energy_weight`` w_E (default: ``tuning.time_energy_weight``).
    """
    bounds = mission.T_bounds if T_bounds is None else tuple(float(b) for b in T_bounds)
    if bounds is None:
        raise ValueError("T_bounds: a free-time problem needs T_bounds = (lo, hi) (s)")
    T0 = 0.5 * (bounds[0] + bounds[1]) if T0 is None else T0
    base = build.build_problem(mission, T0, x0=x0, objective="time", goals=goals)
    p = dict(base.params)
    p["w_pos"] = jnp.zeros_like(p["w_pos"])
    p["w_head"] = jnp.zeros_like(p["w_head"])
    p["time_weight"] = jnp.asarray(time_weight, dtype=jnp.float64)
    if energy_weight is not None:
        p["energy_weight"] = jnp.asarray(energy_weight, dtype=jnp.float64)
    p["tol_pos"] = jnp.asarray(TIME_POSITION_TOL_M, dtype=jnp.float64)
    p["tol_head"] = jnp.asarray(math.radians(TIME_HEADING_TOL_DEG), dtype=jnp.float64)
    return base.replace(params=p, terminal_constraints=build.terminal_constraints(mission.n_vehicles),
                        free={"T": bounds})


def time_options(mission: Mission) -> Options:
    """The mission's options with the free-time solve's barrier schedule (``TIME_EPS_START``,
    ``TIME_EPS_END``, ``TIME_DELTA_END``, ``TIME_BARRIER_STAGES``, ``TIME_STAGE_TOL``) and regulator
    input weight (``TIME_R_R``)."""
    tun = mission.tuning
    base = build.options(mission)
    return base.replace(R_r=min(TIME_R_R, tun.R_r), stage_tol=min(TIME_STAGE_TOL, base.stage_tol),
                        eps_start=min(TIME_EPS_START, tun.eps_start), eps_end=min(TIME_EPS_END, tun.eps_end),
                        delta_end=min(TIME_DELTA_END, tun.delta_end),
                        barrier_stages=max(TIME_BARRIER_STAGES, tun.barrier_stages))


def problem_at_optimum(problem, sol):
    """``problem`` with its free parameters at the solution's optimum (T = T*)."""
    return free.with_theta(problem, jnp.stack([sol.theta[nm] for nm in free.names(problem)]))


def free_time_programs(mission: Mission, *, x0=None, goals=None, guess=None, T_bounds=None, coarse=None, T0=None):
    """``(problem, programs)``: the free-time problem and the programs of its plan, as
    :func:`plan.single_program` gives them for a fixed T: the solve and the verification, and
    before them, once compiled (``coarse=None``; ``True`` always, ``False`` never), the coarse
    solve with its step checked at the longest T (the full-grid solve then starts from its
    optimum, T included).  The multi-start's sweep (:mod:`.multistart`) runs the same programs."""
    prob = time_problem(mission, x0=x0, goals=goals, T_bounds=T_bounds, T0=T0)
    g = build.guess(mission, float(prob.T), x0=x0, goals=goals) if guess is None else guess
    opts = time_options(mission)
    check = (programs.check_program, (prob, None), dict(structure=build.structure_of(mission)))
    direct = [(programs.solve_program, (prob, g, programs.no_pruning(prob, opts)), dict(options=opts)), check]
    hi = float(prob.free[0][2])
    c = 1 if coarse is False or not isinstance(g, tuple) else build.coarse_factor(mission, T=hi, x0=x0, goals=goals)
    if c == 1:
        return prob, direct
    pc, gc = solver.coarse_problem(prob, g, c)
    chain = [(programs.solve_program, (pc, gc, programs.no_pruning(pc, opts)), dict(options=solver.coarse_options(opts))),
             (programs.refine_program, (prob, None, g), dict(options=opts)), check]
    return prob, (chain if coarse or plan.coarse_ready(chain) else direct)


def solve_free_time(mission: Mission, *, x0=None, goals=None, guess=None, T_bounds=None, coarse=None):
    """Minimum time in one PRONTO solve (T free), verified; ``solves = 1`` (2 when the solve from
    the middle of ``T_bounds`` did not converge and was started again from :func:`retry_T`;
    the message says so).  ``coarse``: the
    coarse-to-fine start (:func:`free_time_programs`)."""
    prob, progs = free_time_programs(mission, x0=x0, goals=goals, guess=guess, T_bounds=T_bounds, coarse=coarse)
    (sol, resim, mt), timing = programs.run_single(progs)
    note, solves = "", 1
    if guess is None and not bool(sol.converged) and int(sol.status) != int(Status.INFEASIBLE):
        # not converged from the middle of the bounds: once more from lower down (the same programs)
        T_retry = retry_T(mission, T_bounds)
        prob2, progs2 = free_time_programs(mission, x0=x0, goals=goals, T_bounds=T_bounds, coarse=coarse,
                                           T0=T_retry)
        (sol2, resim2, mt2), timing2 = programs.run_single(progs2)
        timing, solves = (timing[0] + timing2[0], timing[1] + timing2[1]), 2
        if bool(sol2.converged):
            prob, sol, resim, mt = prob2, sol2, resim2, mt2
            note = f" (started again from T = {T_retry:.4g} s: the solve from the middle of T_bounds did not converge)"
    T_star = float(sol.theta["T"])
    res = result.mission_result(mission, "time", T_star, sol, resim, mt, timing=timing, solves=solves)
    res.message += note
    lo, hi = prob.free[0][1:]
    if T_star < lo + BOUND_NOTE * (hi - lo):  # held off the bound by its barrier only
        res.message += search.lower_bound_note(lo)
    return res


#: A free-time optimum this close to the lower bound of T (fraction of the range) is reported as at the bound.
BOUND_NOTE = 1e-2


@functools.partial(jax.jit, static_argnames=("structure", "options"))
def _weighted_batch(problem, weights, gx, gu, *, structure, options):

    def one(w):
        p = dict(problem.params, time_weight=w)
        return programs.solve_and_check(structure, problem.replace(params=p), (gx, gu), options)

    return jax.vmap(one)(weights)


def weighted_tradeoff(mission: Mission, weights, *, x0=None, goals=None) -> dict:
    """The time-energy trade-off ``min energy + w·T`` (T free) for every ``w`` in ``weights``, one batched call.

    ``w`` in kJ per second of the mission's energy units (``tuning.energy_weight`` on kW);
    returns ``T`` (s), ``energy_wh``, ``valid`` and ``status`` per weight.
    """
    from pronto_jax.core.solution import STATUS_NAMES
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size < 1 or not np.all(np.isfinite(w) & (w > 0)):
        raise ValueError("weights: expected a 1-D array of time weights > 0")
    prob = time_problem(mission, time_weight=float(w[0]), energy_weight=mission.tuning.energy_weight,
                        x0=x0, goals=goals)
    gx, gu = build.guess(mission, float(prob.T), x0=x0, goals=goals)
    sols, resims, mts = _weighted_batch(prob, jnp.asarray(w), gx, gu, structure=build.structure_of(mission),
                                        options=time_options(mission))
    return dict(weight=w, T=np.asarray(sols.theta["T"]), energy_wh=np.asarray(jnp.sum(mts["energy_wh"], axis=1)),
                valid=np.asarray(mts["valid"]), status=[STATUS_NAMES[int(s)] for s in np.asarray(sols.status)],
                solutions=sols)


def solve_time(mission: Mission, *, T_bounds=None, batch: int = plan.DEFAULT_BATCH, strategy: str = "free", x0=None,
               goals=None) -> plan.MissionResult:
    """Minimum time in ``T_bounds`` (default ``mission.T_bounds``).

    ``strategy="free"`` (default): one PRONTO solve with T among the decision variables
    (:func:`solve_free_time`: running cost 1, the terminal pose within tolerances as barrier
    constraints); if its plan is not valid, the bisection search of
    :func:`pronto_jax.missions.plan.search_time` runs and its plan is reported (``solves``
    counts both, and the message says why).  ``"bisect"``, ``"batch"`` and ``"auto"`` are that
    search alone (``batch``: its resolution, ``(hi − lo) / ((batch − 1) batch)``).
    """
    if strategy != "free":
        return plan.search_time(mission, T_bounds=T_bounds, batch=batch, strategy=strategy, x0=x0, goals=goals)
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    lo, hi = mission.T_bounds if T_bounds is None else T_bounds
    res = solve_free_time(mission, x0=x0, goals=goals, T_bounds=(lo, hi))
    if res.valid:
        return res
    searched = plan.search_time(mission, T_bounds=(float(lo), float(hi)), batch=batch, strategy="bisect",
                                x0=x0, goals=goals)
    searched.solves += 1
    searched.compile_seconds += res.compile_seconds
    searched.solve_seconds += res.solve_seconds
    searched.message += f" (the free-time solve gave T = {res.T:.4g} s, {res.message}; bisection search used)"
    return searched
