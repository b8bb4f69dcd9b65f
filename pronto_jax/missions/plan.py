"""The public solves of a mission at fixed T: minimum energy at a given T, the minimum time by
a search over T (where the one-solve minimum time of :mod:`.mintime` is not valid), and the
energy-time trade-off over a set of T; every plan verified.

What a plan is and when it is valid: :mod:`.result`; its compiled programs: :mod:`.programs`;
the search over T: :mod:`.search`.  The names most used from those are importable from here
too (``plan.MissionResult``, ``plan.single_program``, ``plan.DEFAULT_BATCH``, ...).

Execute plans with their feedback law ``u(t) = u_k + K_k (α(t) − x(t))`` on ``[t_k, t_{k+1})``,
``α`` the plan's state curve (the cubic Hermite interpolant of ``x_k, x_{k+1}`` with the
slopes ``f``): holding ``α = x_k`` over the interval instead fights the plan's own motion and
costs an O(h) tracking error (centimetres at the scenario grids).
"""
from __future__ import annotations

import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.solution import status_name
from pronto_jax.missions import build
from pronto_jax.missions.programs import (TRACE_COUNT, batch_program, coarse_ready, compiled, prepare_single,  # noqa: F401
                                          run_single, single_program, start_single)
from pronto_jax.missions.result import (HEADING_TOL_DEG, POSITION_TOL_M, RESIM_SAMPLES, MissionResult,  # noqa: F401
                                        mission_result, plan_metrics)
from pronto_jax.missions.search import (DEFAULT_BATCH, SEARCH_STRATEGIES, bisect_search, lower_bound_note,  # noqa: F401
                                        no_valid_plan, search_strategy, searched_result)
from pronto_jax.missions.spec import Mission, check_number

def solve_energy(mission: Mission, T: Optional[float] = None, *, x0=None, goals=None, guess=None,
                 objective: str = "energy", coarse: Optional[bool] = None) -> MissionResult:
    """Minimum energy at the final time ``T`` (default ``mission.T``), verified.

    ``coarse``: the coarse-to-fine start (:func:`single_program`): ``None`` (default) once
    its programs are compiled (``pronto-jax warmup``, or an earlier plan with ``coarse=True``),
    ``True`` always, ``False`` never."""
    T = check_number("T", mission.T if T is None else T, positive=True)
    out, timing = run_single(single_program(mission, T, x0=x0, goals=goals, guess=guess, objective=objective,
                                             coarse=coarse))
    return mission_result(mission, objective, T, *out, timing=timing)


def search_T(mission: Mission, Ts, *, x0=None, goals=None, objective="time", search=True, timing=None):
    """Solve and verify the mission at every final time in ``Ts`` in one batched call.

    Returns ``(solutions, resims, metrics)`` batched along the first axis; when
    ``timing`` (a dict) is given, adds the compile and run seconds to it.
    """
    Ts = np.asarray(Ts, dtype=float)
    if Ts.ndim != 1 or Ts.shape[0] < 1 or not np.all(np.isfinite(Ts) & (Ts > 0)):
        raise ValueError("Ts: expected a 1-D array of final times > 0 s")
    build.check_memory(mission, batch=Ts.shape[0])  # vmap: every T of the batch at once
    # built (and its grid step checked) at the longest T; each member replaces T
    fn, args, static = batch_program(mission, Ts, x0=x0, goals=goals, objective=objective, search=search)
    exe, compile_s = compiled(fn, args, static)
    t0 = time.perf_counter()
    out = exe(*args)
    jax.block_until_ready(out)
    if timing is not None:
        timing["compile"] = timing.get("compile", 0.0) + compile_s
        timing["solve"] = timing.get("solve", 0.0) + time.perf_counter() - t0
    return out


def search_time(mission: Mission, *, T_bounds=None, batch: int = DEFAULT_BATCH, strategy: str = "auto", x0=None,
                goals=None) -> MissionResult:
    """Minimum time in ``T_bounds`` (default ``mission.T_bounds``) by a search over fixed T.

    :func:`pronto_jax.missions.mintime.solve_time` (``missions.solve_time``) is the public
    minimum time: one solve with T free, and this search only where that plan is not valid.

    The search finds the smallest T whose fixed-T plan is valid.  Validity is that of the verified plan at a fixed T (:class:`MissionResult`);
    every T is solved from the mission's own guess, so a T gets the same verdict
    whichever strategy visits it.  The search resolution is
    ``(hi − lo) / ((batch − 1) batch)`` either way:

    * ``strategy="batch"``: one batched (``vmap``) solve over ``batch`` values of T
      spanning the bounds, then a second batch refining inside the bracket
      ``(last invalid, first valid]``; both batches share one compiled program.
    * ``strategy="bisect"``: one solve at a time, one compiled single solve: the
      batch strategy's coarse grid of ``batch`` values from ``lo`` upwards, stopping
      at its first valid T (the same coarse answer as the batch), then bisection of
      the bracket ``(last invalid, first valid]`` down to the same resolution.  Like
      the batch refinement it takes validity as monotone inside that bracket.
    * ``"auto"``: :func:`search_strategy` picks ``"bisect"`` or ``"batch"`` by the JAX backend.

    The plan at the smallest valid T found is reported, with every T searched
    (``searched_T``, ``searched_valid``).
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    how = search_strategy(strategy)
    if how == "free":
        raise ValueError("strategy: a search is 'bisect', 'batch' or 'auto'; 'free' is mintime.solve_time's")
    lo, hi = mission.T_bounds if T_bounds is None else T_bounds
    if how == "bisect":
        return _bisect_time(mission, float(lo), float(hi), batch, x0, goals)
    clock = {}
    Ts1 = np.linspace(lo, hi, batch)
    sols, resims, mts = search_T(mission, Ts1, x0=x0, goals=goals, timing=clock)
    valid1 = np.asarray(mts["valid"])
    searched_T, searched_valid = [Ts1], [valid1]
    if not valid1.any():
        i = batch - 1
        pick = jax.tree.map(lambda a: a[i], (sols, resims, mts))
        res = mission_result(mission, "time", Ts1[i], *pick, timing=(clock["compile"], clock["solve"]),
                      searched_T=Ts1, searched_valid=valid1, solves=len(Ts1))
        res.message = no_valid_plan(lo, hi, res.message)
        return res
    i = int(np.argmax(valid1))
    if i > 0:
        Ts2 = np.linspace(Ts1[i - 1], Ts1[i], batch + 1)[1:]  # (bracket], same batch size
        sols2, resims2, mts2 = search_T(mission, Ts2, x0=x0, goals=goals, timing=clock)
        valid2 = np.asarray(mts2["valid"])
        searched_T.append(Ts2), searched_valid.append(valid2)
        j = int(np.argmax(valid2)) if valid2.any() else batch - 1
        pick = jax.tree.map(lambda a: a[j], (sols2, resims2, mts2))
        T_best = Ts2[j]
        if not valid2.any():  # the refinement disagrees with the coarse batch: keep the coarse plan
            pick = jax.tree.map(lambda a: a[i], (sols, resims, mts))
            T_best = Ts1[i]
    else:
        pick = jax.tree.map(lambda a: a[0], (sols, resims, mts))
        T_best = Ts1[0]
    res = mission_result(mission, "time", T_best, *pick, timing=(clock["compile"], clock["solve"]),
                  searched_T=np.concatenate(searched_T), searched_valid=np.concatenate(searched_valid),
                  solves=int(sum(len(a) for a in searched_T)))
    if i == 0:
        res.message += lower_bound_note(lo)
    return res


def _bisect_time(mission: Mission, lo: float, hi: float, batch: int, x0, goals) -> MissionResult:
    """The ``strategy="bisect"`` search of :func:`search_time` (:func:`bisect_search`)."""
    clock = {"compile": 0.0, "solve": 0.0}
    searched_T, searched_valid = [], []

    def at(T):
        out, (compile_s, run_s) = run_single(single_program(mission, T, x0=x0, goals=goals, objective="time",
                                                             search=True))
        clock["compile"] += compile_s
        clock["solve"] += run_s
        valid = bool(out[2]["valid"])
        searched_T.append(T), searched_valid.append(valid)
        return out, valid

    def done(T, out):
        return mission_result(mission, "time", T, *out, timing=(clock["compile"], clock["solve"]),
                       searched_T=np.asarray(searched_T), searched_valid=np.asarray(searched_valid),
                       solves=len(searched_T))

    return searched_result(bisect_search(at, lo, hi, batch), done, lo, hi)


def tradeoff(mission: Mission, Ts) -> dict:
    """Energy-time trade-off: minimum energy at each T in ``Ts`` (one batched call)."""
    sols, resims, mts = search_T(mission, Ts, objective="energy", search=False)
    return dict(T=np.asarray(Ts, dtype=float), energy_wh=np.asarray(jnp.sum(mts["energy_wh"], axis=1)),
                valid=np.asarray(mts["valid"]), status=[status_name(s) for s in np.asarray(sols.status)])
