"""After a fleet's solve: culled pairs put back, and a communication tree chosen again on the plan.

:func:`after_solve` is run by :func:`pronto_jax.missions.dispatch.solve_mission` on every plan:

* **pair culling** (``tuning.cull_distance``, :func:`pronto_jax.missions.build.kept_pairs`): the
  plan's verification measures every pair of vehicles, constrained or not; when the plan brings a
  pair that was left out of the constraints within :data:`comms.CLOSE` · D_v of each other (on
  the grid or in the re-simulation), the mission is solved again with every pair (culling off)
  and that plan is the result, its message saying so;
* **connected fleets** (``communication.graph = "connected"``): the plan keeps the spanning tree
  chosen on the guess (:func:`pronto_jax.missions.comms.links`); when that plan is not valid, the
  tree is chosen again on the plan's paths and, if it differs, the mission solved with it
  (``Communication.tree``); the better of the two plans (valid first) is the result.

Nothing is done (and nothing compiled) for a mission without culled pairs or communication.

:func:`solve_culled` is the same for far obstacles (:func:`kept_obstacles`):
the mission is solved without the obstacles culled on the guess, the plan checked against
each of them (grid and re-simulation), and the mission solved again with every obstacle when the
plan comes within :data:`comms.CLOSE` · D_obs of a culled one; otherwise the plan is the mission's
(its obstacles numbered as the mission's, its clearances over every obstacle).
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np

from pronto_jax.missions import build, comms, multistart


def close_culled_pairs(mission, result, kept) -> list:
    """The pairs (i < j) left out of the constraints that the plan brings within
    :data:`comms.CLOSE` · D_v (grid or re-simulation)."""
    keep = set(kept)
    limit = comms.CLOSE * mission.vehicle_distance
    out = []
    for i, j in build.pairs(mission.n_vehicles):
        if (i, j) in keep:
            continue
        d = min(np.min(np.linalg.norm(x[i, :, :2] - x[j, :, :2], axis=-1)) for x in (result.x, result.resim_x))
        if d < limit:
            out.append((i, j))
    return out


def _merge(again, before, note):
    """``again`` with the PRONTO calls and seconds of ``before`` added, and ``note`` in its message."""
    again.solves += before.solves
    again.compile_seconds += before.compile_seconds
    again.solve_seconds += before.solve_seconds
    again.message += f" ({note})"
    return again


def after_solve(mission, result, resolve):
    """``result`` (a MissionResult of ``mission``), or the plan of the mission solved again by
    ``resolve(mission')`` with every pair or with the tree chosen on the plan (see the module)."""
    kept = build.kept_pairs(mission) if mission.vehicle_distance is not None else None
    if kept is not None:
        close = close_culled_pairs(mission, result, kept)
        if close:
            mission = mission.replace(tuning=dataclasses.replace(mission.tuning, cull_distance=0.0))
            words = ", ".join(f"{i + 1}-{j + 1}" for i, j in close)
            result = _merge(resolve(mission), result,
                            f"solved again with every pair: the plan brought vehicles {words}, culled on the guess, "
                            f"within {comms.CLOSE:g} vehicle distances")
    comm = mission.communication
    if comm is not None and comm.graph == "connected" and not comm.tree and not result.valid:
        used = [(ln.a, ln.b) for ln in build.mission_links(mission)]
        paths = (np.asarray(result.t), np.moveaxis(np.asarray(result.x)[:, :, :2], 0, 1))
        tree = [(ln.a, ln.b) for ln in comms.links(mission, paths)]
        if sorted(tree) != sorted(used):
            again = resolve(mission.replace(communication=dataclasses.replace(comm, tree=tuple(tree))))
            words = ", ".join(f"{i + 1}-{j + 1}" for i, j in tree)
            if again.valid or not np.isfinite(result.total_energy_wh) or \
                    (not result.valid and again.total_energy_wh <= result.total_energy_wh):
                result = _merge(again, result, f"the links re-chosen on the first plan: {words}")
    return result


# -- far obstacles ----------------------------------------------------------------------------------
def kept_obstacles(mission):
    """The obstacles kept as constraints (:func:`comms.kept_obstacles` on the default guess's paths;
    with ``tuning.starts > 1`` the multi-start's obstacle decisions always kept, so that its classes
    are the mission's), or None for every obstacle."""
    def make():
        if not mission.obstacles or float(mission.tuning.cull_distance) <= 0 or mission.waypoints:
            return None
        decided = set()
        if mission.tuning.starts > 1:
            decided = {d.o for d in multistart.decisions(mission) if d.kind == "obstacle"}
        return comms.kept_obstacles(mission, build.guess_paths(mission), decided)
    return build._memo(mission, "_kept_obstacles", make)


def every_obstacle(mission):
    """A copy of ``mission`` whose obstacles are all constraints (no obstacle culled; its pairs
    are culled as before)."""
    m = mission.replace()
    object.__setattr__(m, "_kept_obstacles", (None,))  # kept_obstacles' memo: every obstacle
    return m


def without_far_obstacles(mission):
    """``(the mission without the obstacles culled on its guess, the kept indices)``, or None when
    no obstacle is culled (:func:`kept_obstacles`)."""
    kept = kept_obstacles(mission)
    if kept is None:
        return None
    return every_obstacle(mission.replace(obstacles=tuple(mission.obstacles[j] for j in kept))), kept


def _renumbered(text: str, kept) -> str:
    """``text`` with "obstacle k" of the reduced mission as the mission's own number."""
    return re.sub(r"\bobstacle (\d+)\b", lambda mt: f"obstacle {kept[int(mt.group(1)) - 1] + 1}", text)


def _as_mission(mission, result, kept, culled):
    """The reduced mission's ``result`` as ``mission``'s: its obstacles renumbered in the words,
    the obstacle clearances over every obstacle (m beyond D_obs, grid and re-simulation)."""
    result.mission = mission
    result.message = _renumbered(result.message, kept)
    result.candidates = [dataclasses.replace(c, start=_renumbered(c.start, kept), route=_renumbered(c.route, kept))
                         for c in result.candidates]
    for name, x, t in (("min_obstacle_clearance_m", result.x, result.t),
                       ("min_obstacle_clearance_resim_m", result.resim_x, result.resim_t)):
        far = min(float(np.min(np.linalg.norm(np.asarray(x)[:, :, :2] - mission.obstacles[j].position(np.asarray(t))[None],
                                              axis=-1))) - mission.obstacles[j].clearance_radius for j in culled)
        near = getattr(result, name)
        setattr(result, name, far if near is None else min(float(near), far))
    return result


def solve_culled(mission, resolve):
    """The plan of ``mission`` with its far obstacles culled (see the module), or None when none
    is: ``resolve(mission')`` solves a mission (``pronto_jax.missions.dispatch.solve_mission``)."""
    cut = without_far_obstacles(mission)
    if cut is None:
        return None
    reduced, kept = cut
    result = resolve(reduced)
    culled = [j for j in range(len(mission.obstacles)) if j not in kept]
    gaps = comms.obstacle_gaps(mission, result, culled)
    close = [j for j, g in zip(culled, gaps) if g < comms.CLOSE]
    if close:
        words = ", ".join(str(j + 1) for j in close)
        return _merge(resolve(every_obstacle(mission)), result,
                      f"solved again with every obstacle: the plan came within {comms.CLOSE:g} safety radii of "
                      f"obstacle{'s' if len(close) > 1 else ''} {words}, culled on the guess")
    return _as_mission(mission, result, kept, culled)
