"""Missions for one or many Medusa vehicles: description, problem building, solving.

:mod:`.spec` describes a mission, :mod:`.file` reads and writes it as TOML, :mod:`.build`
turns it into a :class:`pronto_jax.Problem`, :mod:`.plan` solves and verifies it at a final
time or searches the minimum time, :mod:`.route` solves a way-point route as one problem, :mod:`.waypoints` chains legs, and
:func:`solve_mission` (:mod:`.dispatch`) picks among them as the mission says; :mod:`.robust` plans
one reference for every member of a forecast ensemble.
"""
from pronto_jax.missions.build import build_problem, guess
from pronto_jax.missions.dispatch import solve_mission
from pronto_jax.missions.plan import MissionResult, search_T, solve_energy, tradeoff
from pronto_jax.missions.mintime import solve_time
from pronto_jax.missions.route import solve_route
from pronto_jax.missions.robust import RobustResult, solve_robust
from pronto_jax.missions.spec import Formation, Mission, Obstacle, Tuning, Vehicle, Waypoint, formation_places
from pronto_jax.missions.spec import Communication, Vessel
from pronto_jax.missions.waypoints import solve_waypoints

__all__ = ["build_problem", "guess", "solve_mission", "MissionResult", "search_T", "solve_energy",
           "solve_time", "tradeoff", "Formation", "Mission", "Obstacle", "Tuning", "Vehicle", "Waypoint",
           "formation_places", "solve_route", "solve_waypoints", "RobustResult", "solve_robust",
           "Communication", "Vessel"]
