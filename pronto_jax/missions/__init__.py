"""Missions for one or many Medusa vehicles: description, problem building, solving."""
from .build import build_problem, guess  # noqa: F401
from .plan import MissionResult, search_T, solve_energy, solve_mission, solve_time, tradeoff  # noqa: F401
from .spec import Formation, Mission, Obstacle, Tuning, Vehicle, Waypoint  # noqa: F401
from .waypoints import solve_waypoints  # noqa: F401
