"""The benchmark cases: the reference scenarios as fixed-T minimum-energy problems, the
Example 1 minimum-time search, and the missions of the scaling studies.

Each energy case gives a :class:`pronto_jax.missions.Mission` with its final time ``T``
fixed (no time search), the initial state and goals (way-point legs change them), so
that :func:`pronto_jax.missions.build.build_problem` / ``guess`` / ``options`` make the
PRONTO problem and :func:`pronto_bench.peers.casadi_mission_functions` the same problem
in CasADi.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from pronto_jax.app import examples
from pronto_jax.ocean.currents import Current
from pronto_jax.missions import build
from pronto_jax.missions.spec import Mission, Vehicle
from pronto_jax.missions.waypoints import leg_goals

#: Example 3 minimum-energy horizon: the thesis's ratio 65.5/56 times its minimum time 29.33 s.
EXAMPLE3_T = examples.EXAMPLE3_ENERGY_RATIO * 29.33


@dataclasses.dataclass(frozen=True)
class EnergyCase:
    """A minimum-energy problem at a fixed final time."""

    name: str
    description: str
    make: Callable[[Optional[int]], Mission]  # N (None: the scenario's) -> Mission
    T: float
    leg: Optional[int] = None  # way-point leg (0-based) for way-point missions

    def mission(self, N: Optional[int] = None) -> Mission:
        return self.make(N)

    def data(self, N: Optional[int] = None):
        """``(mission, x0, goals)`` of the case (x0, goals None: the mission's own)."""
        mis = self.mission(N)
        if self.leg is None:
            return mis, None, None
        x0 = build.initial_state(mis)
        return mis, x0, leg_goals(mis, mis.waypoints[self.leg])

    def problem(self, N: Optional[int] = None):
        """``(mission, problem, guess, options, x0, goals)``."""
        mis, x0, goals = self.data(N)
        prob = build.build_problem(mis, self.T, x0=x0, objective="energy", goals=goals)
        g = build.guess(mis, self.T, x0=x0, goals=goals)
        # the mission's own options: a coarse-to-fine start where the grid allows (build.coarse_factor)
        return mis, prob, g, build.options(mis).replace(coarse=build.coarse_factor(mis)), x0, goals


@dataclasses.dataclass(frozen=True)
class TimeCase:
    """A minimum-time search (``pronto_jax.missions.mintime.solve_time``)."""

    name: str
    description: str
    make: Callable[[Optional[int]], Mission]

    def mission(self, N: Optional[int] = None) -> Mission:
        return self.make(N)


def _n(kwargs, N):
    return kwargs if N is None else dict(kwargs, N=int(N))


CASES = {
    "example1-energy": EnergyCase(
        "example1-energy", "Example 1: one vehicle, shear current, minimum energy at T = 33 s (N = 500)",
        lambda N: examples.example1("energy", **_n(dict(T=33.0), N)), 33.0),
    "example2-energy": EnergyCase(
        "example2-energy", "Example 2: Example 1 with an obstacle, minimum energy at T = 35 s (N = 500)",
        lambda N: examples.example2("energy", **_n(dict(T=35.0), N)), 35.0),
    "example3-energy": EnergyCase(
        "example3-energy",
        f"Example 3: two vehicles swapping places, D_v = 3 m, minimum energy at T = 65.5/56 x 29.33 = "
        f"{EXAMPLE3_T:.2f} s (N = 400)",
        lambda N: examples.example3("energy", **_n(dict(T=EXAMPLE3_T), N)), EXAMPLE3_T),
    "example4-leg1-energy": EnergyCase(
        "example4-leg1-energy",
        "Example 4, leg 1: three vehicles in formation to the first way-point, minimum energy at T = 40 s (N = 300)",
        lambda N: examples.example4("energy", **_n(dict(T=40.0), N)), 40.0, leg=0),
    "example1-time": TimeCase(
        "example1-time", "Example 1 minimum time: one free-T solve, the search over T (bisection, batched), "
        "IPOPT free final time (N = 500)",
        lambda N: examples.example1("time", **_n({}, N))),
    "example3-time": TimeCase(
        "example3-time", "Example 3 minimum time: one free-T solve, the search over T (bisection, batched), "
        "IPOPT free final time (N = 400)",
        lambda N: examples.example3("time", **_n({}, N))),
}

ENERGY_CASES = [k for k, v in CASES.items() if isinstance(v, EnergyCase)]


def row_mission(n_vehicles: int, *, N: int = 250, T: float = 33.0, spacing: float = 5.0,
                vehicle_distance: float = 3.0) -> Mission:
    """``n_vehicles`` Medusas in a row (``spacing`` m apart in y) transiting in parallel
    from x = 40 m to x = 0 m (heading π), in Example 1's shear current, with collision
    constraints between every pair (D_v = ``vehicle_distance``), minimum energy at ``T``."""
    vehicles = tuple(Vehicle((40.0, spacing * i, math.pi), (0.0, spacing * i, math.pi), name=f"medusa{i + 1}")
                     for i in range(n_vehicles))
    return Mission(vehicles=vehicles, objective="energy", T=T, N=N, current=Current.shear_tanh(-0.8),
                   vehicle_distance=vehicle_distance if n_vehicles > 1 else None, name=f"row{n_vehicles}")


def sweep_Ts(B: int, lo: float = 30.0, hi: float = 36.0) -> np.ndarray:
    """The final times of a batch of ``B`` (evenly in [lo, hi]; one: the midpoint)."""
    if B == 1:
        return np.array([0.5 * (lo + hi)])
    return np.linspace(lo, hi, B)
