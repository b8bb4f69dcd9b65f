"""The four reference scenarios (the simulation examples of the thesis of Gonçalves, Pascoal, Aguiar).

Each function returns a :class:`pronto_jax.missions.Mission`; solve it with
:func:`pronto_jax.missions.solve_mission`; :func:`get` returns one by name.  Numbers the
thesis does not give are ours and fixed here so that results compare across versions.
"""
from __future__ import annotations

import functools
import math

from pronto_jax.ocean.currents import Current
from pronto_jax.missions.spec import Formation, Mission, Obstacle, Vehicle, Waypoint

PI = math.pi
#: Ratio of the thesis's Example 3 energy and time horizons (65.5 s / 56 s).
EXAMPLE3_ENERGY_RATIO = 65.5 / 56.0


def _objective(objective):
    if objective not in ("energy", "time"):
        raise ValueError(f"objective: expected 'energy' or 'time', got {objective!r}")
    return objective


def example1(objective: str = "time", T: float = 33.0, N: int = 500) -> Mission:
    """One vehicle in the shear current V_c = (−0.8 tanh y, 0): (40, 0, π) to (0, 0, π).

    Minimum time expected in [20.5, 21.7] s (IPOPT, hard terminal constraints: 21.0 s);
    minimum energy at T = 33 s (and 43 s); the paths climb to positive y.
    """
    return Mission(vehicles=(Vehicle((40.0, 0.0, PI), (0.0, 0.0, PI), name="medusa"),),
                   objective=_objective(objective), T=T, T_bounds=(16.0, 30.0), N=N,
                   current=Current.shear_tanh(-0.8), name="example1")


def example2(objective: str = "energy", T: float = 35.0, N: int = 500) -> Mission:
    """Example 1 with an obstacle at (20, 2.5), radius 1 m, safety 0.5 m; minimum energy at 35 s."""
    return Mission(vehicles=(Vehicle((40.0, 0.0, PI), (0.0, 0.0, PI), name="medusa"),),
                   objective=_objective(objective), T=T, T_bounds=(16.0, 30.0), N=N,
                   current=Current.shear_tanh(-0.8),
                   obstacles=(Obstacle((20.0, 2.5), 1.0, 0.5),), name="example2")


def example3(objective: str = "time", T: float | None = None, N: int = 400) -> Mission:
    """Two vehicles swapping places head-on, D_v = 3 m, no current.

    Minimum time in ``T_bounds``; minimum energy at ``T`` (default: the thesis's ratio
    65.5/56 times the minimum time, found by a minimum-time solve).
    """
    objective = _objective(objective)
    vehicles = (Vehicle((-40.0, 0.0, 0.0), (0.0, 0.0, 0.0), name="medusa1"),
                Vehicle((0.0, 0.0, PI), (-40.0, 0.0, PI), name="medusa2"))
    base = Mission(vehicles=vehicles, objective="time", T_bounds=(24.0, 44.0), N=N,
                   vehicle_distance=3.0, name="example3")
    if objective == "time":
        return base
    if T is None:
        T = EXAMPLE3_ENERGY_RATIO * example3_minimum_time(N)
    return base.replace(objective="energy", T=T)


@functools.lru_cache(maxsize=None)
def example3_minimum_time(N: int = 400) -> float:
    """Minimum time of Example 3 (s), computed once per process (the bisection search's smallest
    valid T, the definition the energy scenario's horizon has used)."""
    from pronto_jax.missions.mintime import solve_time
    res = solve_time(example3("time", N=N), strategy="bisect")
    if not res.valid:
        raise RuntimeError(f"example3: the minimum-time search found no valid plan ({res.message})")
    return res.T


def example4(objective: str = "time", T: float | None = None, N: int | None = None,
             formation_weight: float = 0.05, mode: str = "route") -> Mission:
    """Three vehicles in formation around the square (0,0)→(40,0)→(40,40)→(0,40)→(0,0).

    Leader (vehicle 1) way-points, the last with the heading of the last leg; followers at
    (x_b, y_b) = (12, 6) and (0, 12) m in the leader's body frame (thesis eq. 37), each
    within 1 m of its place all the way (``Formation.tolerance``); D_v = 3 m.

    ``mode="route"`` (default): the whole square as one problem, every corner passed
    within 1 m at a time the solver chooses (free leg durations; ``waypoint_legs="fixed"``
    for fractions of T from the leg lengths), no heading imposed there; minimum time
    in ``T_bounds`` = (100, 220) s, or minimum energy at ``T`` (default 200 s), both for the
    whole route, on N = 400 steps.  ``mode="legs"``: the thesis's chain, each leg ending at
    its corner with the leg's heading, minimum time per leg in (24, 70) s or minimum energy
    at ``T`` (default 40 s) per leg, N = 300 steps per leg.
    """
    route = mode == "route"
    if mode not in ("route", "legs"):
        raise ValueError(f"mode: expected 'route' or 'legs', got {mode!r}")
    offsets = ((0.0, 0.0), (12.0, 6.0), (0.0, 12.0))
    vehicles = (Vehicle((0.0, 0.0, 0.0), (0.0, 0.0, -PI / 2), name="leader"),
                Vehicle((12.0, 6.0, 0.0), (0.0, 0.0, -PI / 2), name="follower1"),
                Vehicle((0.0, 12.0, 0.0), (0.0, 0.0, -PI / 2), name="follower2"))
    waypoints = (Waypoint((40.0, 0.0)), Waypoint((40.0, 40.0)), Waypoint((0.0, 40.0)),
                 Waypoint((0.0, 0.0), 3 * PI / 2))
    T = (200.0 if route else 40.0) if T is None else T
    N = (400 if route else 300) if N is None else N
    return Mission(vehicles=vehicles, objective=_objective(objective), T=T,
                   T_bounds=(100.0, 220.0) if route else (24.0, 70.0), N=N,
                   vehicle_distance=3.0, formation=Formation(0, offsets, formation_weight),
                   waypoints=waypoints, name="example4", waypoint_mode=mode)


SCENARIOS = {
    "example1": (example1, "one vehicle, shear current V_c = (-0.8 tanh y, 0): minimum time and energy"),
    "example2": (example2, "Example 1 with an obstacle at (20, 2.5), D_obs = 1.5 m: minimum energy at 35 s"),
    "example3": (example3, "two vehicles swapping places head-on, D_v = 3 m: minimum time and energy"),
    "example4": (example4, "three vehicles in formation around a 40 m square: one route through the corners, minimum time"),
}


def get(name: str, **kwargs) -> Mission:
    """The scenario ``name`` (``example1`` … ``example4``) as a Mission."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario: unknown name {name!r}; expected one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name][0](**kwargs)
