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
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pronto_jax.missions import build, comms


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
