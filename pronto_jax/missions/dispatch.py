"""Solving a mission as it says: the one entry point of the CLI, ``make run`` and the notebooks.

:func:`solve_mission` picks the solve from the mission: its way-points (one
problem over the whole route, :mod:`.route`, or with ``waypoint_mode = "legs"`` a
chain of legs, :mod:`.waypoints`), else its objective (minimum time by a search over
T, or minimum energy at T, :mod:`.plan`).  It lives apart from both so that
neither imports the other's caller: ``waypoints`` builds on ``plan``, and this
module on both.  Before anything is built it checks that the solve fits in
memory (:func:`pronto_jax.missions.build.check_memory`).
"""
from __future__ import annotations

import functools
from typing import Callable, Optional

from pronto_jax.missions import build, fleet, mintime, multistart, plan, route, waypoints
from pronto_jax.missions.spec import Mission


def solve_mission(mission: Mission, *, strategy: str = "free", batch: int = plan.DEFAULT_BATCH,
                  progress: Optional[Callable] = None, starts: Optional[int] = None) -> plan.MissionResult:
    """Solve ``mission`` as its way-points and objective say, verified (a :class:`MissionResult`).

    ``strategy`` and ``batch`` are those of :func:`mintime.solve_time` (minimum-time
    missions, routes and legs; the default ``"free"``: one solve with T free); ``progress(k, n, leg)`` is called after each way-point leg
    (legs only).  ``starts`` (default ``mission.tuning.starts``): the multi-start's number of
    guesses (:mod:`.multistart`: the ways around the obstacles near the route and of giving
    way, one batched solve, the best valid plan; a minimum-time search then bisects T with a
    multi-start at every T, whatever ``strategy`` says); 1, or a mission with nothing to
    choose, solves from the default guess alone, as do way-point missions.
    Raises ``ValueError`` for a grid too large for this machine's memory.
    """
    if not isinstance(mission, Mission):
        raise ValueError(f"mission: expected a Mission, got {type(mission).__name__}")
    if mission.robust is not None:  # a robust plan over a forecast ensemble: a RobustResult
        from pronto_jax.missions import robust
        return robust.solve_robust(mission, starts=starts)
    how = plan.search_strategy(strategy)
    again = functools.partial(solve_mission, strategy=strategy, batch=batch, progress=progress, starts=starts)
    culled = None if mission.waypoints else fleet.solve_culled(mission, again)  # far obstacles (fleet.py)
    if culled is not None:
        return culled
    several = not mission.waypoints and multistart.applies(mission, starts)
    at_once = batch if mission.objective == "time" and how == "batch" else 1
    if mission.waypoints and mission.waypoint_mode == "route":
        route.check_memory(mission, batch=at_once)
        return route.solve_route(mission, strategy=how, batch=batch)
    build.check_memory(mission, batch=multistart.resolve_starts(mission, starts) if several else at_once)
    if mission.waypoints:
        return waypoints.solve_waypoints(mission, progress=progress, strategy=how, batch=batch)
    if several:
        if mission.objective == "time":
            res = multistart.solve_time(mission, starts=starts, batch=batch)
        else:
            res = multistart.solve_energy(mission, starts=starts)
    elif mission.objective == "time":
        res = mintime.solve_time(mission, strategy=how, batch=batch)
    else:
        res = plan.solve_energy(mission)
    # a fleet's culled pairs checked on the plan, a connected fleet's tree chosen again (fleet.py)
    return fleet.after_solve(mission, res, again)
