"""Way-point missions: a chain of sub-problems, each warm-started from the end of the last.

The leader (or the single vehicle) flies to each way-point in turn; with a
formation, the followers' goals at the end of a leg are their places around the
leader's way-point pose (thesis eq. 37).  Each leg starts from the full final
state of the previous one (velocities included) and is solved as the mission's
objective says: minimum time within ``T_bounds`` per leg, or minimum energy at
``T`` per leg.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pronto_jax.missions import build, mintime, plan
from pronto_jax.missions.spec import Mission, formation_places


def leg_heading(mission: Mission, waypoint) -> float:
    """The leader's heading (rad) at the end of the leg to ``waypoint``: the way-point's own, else
    the direction of the leg (from the way-point before it, or the leader's start for the first)."""
    if waypoint.heading is not None:
        return float(waypoint.heading)
    j = next((k for k, w in enumerate(mission.waypoints) if w is waypoint), None)
    if j is None:
        j = mission.waypoints.index(waypoint)
    lead = mission.formation.leader if mission.formation is not None else 0
    prev = mission.waypoints[j - 1].position if j > 0 else mission.vehicles[lead].start[:2]
    d = np.subtract(waypoint.position, prev)
    if np.hypot(*d) < 1e-9:
        raise ValueError(f"waypoints[{j}]: at the same place as the point before it, so a leg to it has no "
                         "direction: give it a heading")
    return float(np.arctan2(d[1], d[0]))


def leg_goals(mission: Mission, waypoint) -> np.ndarray:
    """Goals ``(V, 3)`` at a way-point of ``mission``: the leader's pose, the followers' formation
    places (the heading: :func:`leg_heading`)."""
    pose = (*waypoint.position, leg_heading(mission, waypoint))
    if mission.formation is None:
        if mission.n_vehicles > 1:
            raise ValueError("waypoints: a mission of several vehicles needs a formation to place the followers")
        return np.array([pose], dtype=float)
    goals = np.empty((mission.n_vehicles, 3))
    goals[:, :2] = formation_places(pose, mission.formation.offsets)
    goals[:, 2] = pose[2]
    goals[mission.formation.leader] = pose  # its place is (0, 0): exactly the way-point
    return goals


def solve_waypoints(mission: Mission, progress=None, *, strategy: str = "free",
                    batch: int = plan.DEFAULT_BATCH) -> plan.MissionResult:
    """Fly the way-points leg by leg; returns the whole mission with ``legs`` filled in.

    ``progress(k, n, leg)`` is called after leg ``k`` of ``n``; ``strategy`` and ``batch``
    are those of :func:`mintime.solve_time` (minimum-time legs).
    """
    if not mission.waypoints:
        raise ValueError("waypoints: the mission has none")
    x0 = build.initial_state(mission)
    legs = []
    for k, wp in enumerate(mission.waypoints):
        goals = leg_goals(mission, wp)
        if mission.objective == "time":
            res = mintime.solve_time(mission, x0=x0, goals=goals, strategy=strategy, batch=batch)
        else:
            res = plan.solve_energy(mission, x0=x0, goals=goals)
        legs.append(res)
        if progress is not None:
            progress(k + 1, len(mission.waypoints), res)
        x0 = np.asarray(res.solution.x[-1])
    return combine_legs(mission, legs)


def combine_legs(mission: Mission, legs) -> plan.MissionResult:
    """One result for the whole chain: times offset, trajectories joined, figures summed."""
    offsets = np.concatenate([[0.0], np.cumsum([leg.T for leg in legs])[:-1]])
    t = np.concatenate([legs[0].t] + [leg.t[1:] + off for leg, off in zip(legs[1:], offsets[1:])])
    x = np.concatenate([legs[0].x] + [leg.x[:, 1:] for leg in legs[1:]], axis=1)
    u = np.concatenate([leg.u for leg in legs], axis=1)
    rt = np.concatenate([legs[0].resim_t] + [leg.resim_t[1:] + off for leg, off in zip(legs[1:], offsets[1:])])
    rx = np.concatenate([legs[0].resim_x] + [leg.resim_x[:, 1:] for leg in legs[1:]], axis=1)

    def worst(name):
        vals = [getattr(leg, name) for leg in legs if getattr(leg, name) is not None]
        return min(vals) if vals else None

    last = legs[-1]
    valid = all(leg.valid for leg in legs)
    bad = [f"leg {i + 1}: {leg.message}" for i, leg in enumerate(legs) if not leg.valid]
    return dataclasses.replace(
        last, mission=mission, T=float(sum(leg.T for leg in legs)), t=t, x=x, u=u, resim_t=rt, resim_x=rx,
        valid=valid, converged=all(leg.converged for leg in legs),
        status=last.status if valid else next(leg.status for leg in legs if not leg.valid),
        iterations=int(sum(leg.iterations for leg in legs)),
        energy_wh=np.sum([leg.energy_wh for leg in legs], axis=0),
        min_obstacle_clearance_m=worst("min_obstacle_clearance_m"),
        min_obstacle_clearance_resim_m=worst("min_obstacle_clearance_resim_m"),
        min_vehicle_separation_m=worst("min_vehicle_separation_m"),
        min_vehicle_separation_resim_m=worst("min_vehicle_separation_resim_m"),
        rps_min=min(leg.rps_min for leg in legs), rps_max=max(leg.rps_max for leg in legs),
        discretisation_gap=max(leg.discretisation_gap for leg in legs),
        compile_seconds=sum(leg.compile_seconds for leg in legs if np.isfinite(leg.compile_seconds)),
        solve_seconds=sum(leg.solve_seconds for leg in legs if np.isfinite(leg.solve_seconds)),
        legs=list(legs), searched_T=None, searched_valid=None, solves=int(sum(leg.solves for leg in legs)),
        message="valid plan" if valid else "not valid: " + "; ".join(bad))
