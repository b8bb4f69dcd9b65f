"""Mission descriptions: vehicles, goals, obstacles, current, safety, formation, way-points.

Plain frozen dataclasses, validated on construction (``ValueError`` naming the
field).  Positions in m, headings in rad, times in s.  A :class:`Mission` is
turned into a PRONTO problem by :mod:`pronto_jax.missions.build`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.ocean.currents import Current
from pronto_jax.ocean.geo import DEFAULT_LAND_SAFETY, Geo
from pronto_jax.vehicles.medusa import MedusaParams

OBJECTIVES = ("energy", "time")
#: How a way-point mission is flown: "route" (one problem over the whole route, each way-point
#: passed within its radius, :mod:`pronto_jax.missions.route`) or "legs" (a chain of legs, each
#: ending at the way-point's exact pose, :mod:`pronto_jax.missions.waypoints`).
WAYPOINT_MODES = ("route", "legs")
#: How a route's leg durations are set: "free" (decision variables of the solve, the time warp of
#: :mod:`pronto_jax.missions.route`) or "fixed" (fractions of T from the leg lengths).
WAYPOINT_LEGS = ("free", "fixed")
#: A robust plan's objective over the members of a forecast ensemble (:mod:`pronto_jax.missions.robust`):
#: the mean over the members, or a smooth worst (log-sum-exp).
ROBUST_MODES = ("mean", "worst")


def _vec(name, value, size):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}") from err
    if a.shape != (size,):
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers, got {value!r}")
    return tuple(float(v) for v in a)


def _items(name, value, what):
    """``value`` as a tuple; a single object or a non-iterable is a ValueError naming ``name``."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
        raise ValueError(f"{name}: expected a sequence of {what}, got {type(value).__name__}")
    return tuple(value)


class FieldError(ValueError):
    """A value that fails validation: ``name`` names the field, ``detail`` says what was
    expected and what came; ``str(err)`` is ``"name: detail"``."""

    def __init__(self, name: str, detail: str):
        self.name, self.detail = name, detail
        super().__init__(f"{name}: {detail}")

    def __reduce__(self):
        return type(self), (self.name, self.detail)


def check_number(name, value, *, positive=False, nonnegative=False, show=repr, error=FieldError) -> float:
    """``value`` as a finite float, else ``error(name, detail)`` (a :class:`FieldError` by default).

    The one number check of the mission descriptions and the mission files
    (:mod:`pronto_jax.missions.file` passes its TOML-style ``show`` and its own error
    type, to name the key path in the file).  Booleans are not numbers.
    """
    if not isinstance(name, str):
        raise TypeError(f"check_number: expected the field's name first, then its value; got name {name!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(name, f"expected a number, got {show(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise error(name, f"expected a finite number, got {show(value)}")
    if positive and v <= 0:
        raise error(name, f"expected a number > 0, got {show(value)}")
    if nonnegative and v < 0:
        raise error(name, f"expected a number >= 0, got {show(value)}")
    return v


def formation_places(leader_pose, offsets):
    """Positions ``(..., V, 2)`` of the formation places when the leader is at ``(..., 3)`` = (x, y, ψ).

    ``offsets (V, 2)`` are the places ``(x_b, y_b)`` in the leader's body frame
    (the leader's own is ``(0, 0)``): ``p_w,i = p_l + R(ψ) (x_b,i, y_b,i)``, which equals
    thesis eq. 37's ``p_l + d (cos(ψ + atan2(y_b, x_b)), sin(…))``, ``d = ‖(x_b, y_b)‖``.
    The one placement of the package: the running cost of a formation (traced, with
    ``jax.numpy``), the way-point goals, the goals a mission file leaves out and the
    formation-error plot (NumPy).
    """
    xp = jnp if isinstance(leader_pose, jax.Array) or isinstance(offsets, jax.Array) else np
    pose = xp.asarray(leader_pose, dtype=xp.float64)
    offsets = xp.asarray(offsets, dtype=xp.float64)
    x, y, psi = pose[..., 0, None], pose[..., 1, None], pose[..., 2, None]
    c, s = xp.cos(psi), xp.sin(psi)
    return xp.stack([x + c * offsets[:, 0] - s * offsets[:, 1],
                     y + s * offsets[:, 0] + c * offsets[:, 1]], axis=-1)


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """One Medusa: ``start`` and ``goal`` are (x, y, ψ) in m, m, rad; it starts at rest."""

    start: tuple
    goal: tuple
    params: MedusaParams = dataclasses.field(default_factory=MedusaParams)
    name: str = ""

    def __post_init__(self):
        label = f"vehicle {self.name!r}" if self.name else "vehicle"
        object.__setattr__(self, "start", _vec(f"{label} start", self.start, 3))
        object.__setattr__(self, "goal", _vec(f"{label} goal", self.goal, 3))
        if not isinstance(self.params, MedusaParams):
            raise ValueError(f"{label} params: expected a MedusaParams, got {type(self.params).__name__}")
        self.params.validate()


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A circle: ``center`` (x, y) m, ``radius`` m, ``safety`` distance m (thesis eq. 29).

    The vehicle must keep ``‖p − center(t)‖ ≥ radius + safety``.  A fixed obstacle has
    ``center(t) = center``; a moving one has either ``velocity = (vx, vy)`` m/s (constant;
    ``center`` is its position at t = 0) or ``track = ((t, x, y), ...)`` (s, m, m; times
    increasing, at least 2 points): a C² cubic spline through the points (not-a-knot ends), held
    to its end velocity before the first and after the last time; ``center`` may then be None
    (it is set to the track's position at t = 0).
    ``appear_at`` (s, or None): in the truth of a re-planned mission (:mod:`pronto_jax.app.replan`)
    the obstacle is there, and the planner learns of it, from that mission time on; a plain
    solve ignores it (the obstacle is there all along).
    """

    center: Optional[tuple]
    radius: float
    safety: float = 0.0
    velocity: tuple = (0.0, 0.0)
    track: Optional[tuple] = None
    appear_at: Optional[float] = None

    def __post_init__(self):
        object.__setattr__(self, "velocity", _vec("obstacle velocity", self.velocity, 2))
        if self.track is not None:
            pts = _items("obstacle track", self.track, "[t, x, y] points")
            if len(pts) < 2:
                raise ValueError(f"obstacle track: expected at least 2 points [t, x, y], got {len(pts)}")
            pts = tuple(_vec(f"obstacle track[{k}]", q, 3) for k, q in enumerate(pts))
            if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
                raise ValueError("obstacle track: the times must increase")
            if self.velocity != (0.0, 0.0):
                raise ValueError("obstacle: give a velocity or a track, not both")
            object.__setattr__(self, "track", pts)
            if self.center is None:
                object.__setattr__(self, "center", tuple(float(c) for c in self.position(0.0)))
        object.__setattr__(self, "center", _vec("obstacle center", self.center, 2))
        object.__setattr__(self, "radius", check_number("obstacle radius", self.radius, positive=True))
        object.__setattr__(self, "safety", check_number("obstacle safety", self.safety, nonnegative=True))
        if self.appear_at is not None:
            object.__setattr__(self, "appear_at", check_number("obstacle appear_at", self.appear_at,
                                                               nonnegative=True))

    @property
    def clearance_radius(self) -> float:
        """D_obs = radius + safety (m)."""
        return self.radius + self.safety

    @property
    def moving(self) -> bool:
        return self.track is not None or self.velocity != (0.0, 0.0)

    def position(self, t):
        """The centre (x, y) m at time(s) t s: shape ``t.shape + (2,)`` (numpy)."""
        t = np.asarray(t, dtype=float)
        if self.track is None:
            return np.asarray(self.center) + t[..., None] * np.asarray(self.velocity)
        from pronto_jax.ocean.fields import track_position_numpy

        return track_position_numpy(np.asarray(self.track, dtype=float), t)


@dataclasses.dataclass(frozen=True)
class Formation:
    """Leader-follower formation (thesis eqs. 32-35, 37).

    ``offsets[i]`` is vehicle i's place (x_b, y_b) in the leader's body frame
    (``None`` or (0, 0) for the leader); desired inertial position
    ``p_w,i = p_l + d (cos(ψ_l + atan2(y_b, x_b)), sin(ψ_l + atan2(y_b, x_b)))``,
    ``d = ‖(x_b, y_b)‖`` (:func:`formation_places`).  Penalty ``weight · Σ_i ‖p_i − p_w,i‖²``
    in the running cost.  ``tolerance`` (m, > 0): in a way-point route
    (:mod:`pronto_jax.missions.route`) each follower stays within this distance of its place
    at every time, a constraint of the plan and a condition of its validity.
    """

    leader: int
    offsets: tuple
    weight: float = 1.0
    tolerance: float = 1.0

    def __post_init__(self):
        if isinstance(self.leader, bool) or not isinstance(self.leader, (int, np.integer)) or self.leader < 0:
            raise ValueError(f"formation leader: expected a vehicle index >= 0, got {self.leader!r}")
        offs = []
        for i, o in enumerate(_items("formation offsets", self.offsets, "(x_b, y_b) pairs")):
            offs.append((0.0, 0.0) if o is None else _vec(f"formation offsets[{i}]", o, 2))
        object.__setattr__(self, "offsets", tuple(offs))
        object.__setattr__(self, "weight", check_number("formation weight", self.weight, nonnegative=True))
        object.__setattr__(self, "tolerance", check_number("formation tolerance", self.tolerance, positive=True))


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """A way-point for the leader (or the single vehicle): position (x, y) m, optional heading rad,
    ``radius`` m (> 0).

    In a route (``Mission.waypoint_mode = "route"``) the leader passes within ``radius`` of
    ``position``, with the heading imposed (within 10°) only where one is given; the last
    way-point is the route's end (reached within 0.5 m, or ``radius`` if smaller).  Flown as
    legs, each leg ends at ``position`` with ``heading``, by default the leg's direction
    (:func:`pronto_jax.missions.waypoints.leg_heading`).
    """

    position: tuple
    heading: Optional[float] = None
    radius: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "position", _vec("waypoint position", self.position, 2))
        if self.heading is not None:
            object.__setattr__(self, "heading", check_number("waypoint heading", self.heading))
        object.__setattr__(self, "radius", check_number("waypoint radius", self.radius, positive=True))


#: Which links a mission's communication keeps (:class:`Communication`).
COMM_GRAPHS = ("connected", "pairs", "vessels")


@dataclasses.dataclass(frozen=True)
class Vessel:
    """A support vessel that vehicles keep in range of (:class:`Communication`): ``track =
    ((t, x, y), ...)`` (s, m, m; times increasing, at least 2 points), a C² cubic spline through
    the points held to its end velocity outside them, as a moving obstacle's track."""

    track: tuple
    name: str = ""

    def __post_init__(self):
        pts = _items("vessel track", self.track, "[t, x, y] points")
        if len(pts) < 2:
            raise ValueError(f"vessel track: expected at least 2 points [t, x, y], got {len(pts)}")
        pts = tuple(_vec(f"vessel track[{k}]", q, 3) for k, q in enumerate(pts))
        if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
            raise ValueError("vessel track: the times must increase")
        object.__setattr__(self, "track", pts)
        if not isinstance(self.name, str):
            raise ValueError(f"vessel name: expected a string, got {self.name!r}")

    def position(self, t):
        """The vessel's position (x, y) m at time(s) t s: shape ``t.shape + (2,)`` (numpy)."""
        from pronto_jax.ocean.fields import track_position_numpy

        return track_position_numpy(np.asarray(self.track, dtype=float), np.asarray(t, dtype=float))


@dataclasses.dataclass(frozen=True)
class Communication:
    """Links the plan keeps within ``range_m`` (m) (:mod:`pronto_jax.missions.comms`).

    ``graph``: "connected" (the fleet stays connected: a spanning tree of links chosen on the
    guess), "pairs" (the vehicle pairs ``pairs``, 0-based indices ``(i, j)``) or "vessels" (each
    vehicle in range of one of the support ``vessels``, :class:`Vessel`).  ``during = (t0, t1)``
    (s): the links hold only then (None: all the time).
    """

    range_m: float
    graph: str = "connected"
    pairs: tuple = ()
    vessels: tuple = ()
    during: Optional[tuple] = None
    tree: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "range_m", check_number("communication range_m", self.range_m, positive=True))
        if self.graph not in COMM_GRAPHS:
            raise ValueError(f"communication graph: expected one of {COMM_GRAPHS}, got {self.graph!r}")
        pairs = []
        for k, q in enumerate(_items("communication pairs", self.pairs, "(i, j) vehicle index pairs")):
            q = _items(f"communication pairs[{k}]", q, "two vehicle indices")
            if len(q) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in q) \
                    or q[0] == q[1]:
                raise ValueError(f"communication pairs[{k}]: expected two different vehicle indices >= 0, got {q!r}")
            pairs.append((min(int(q[0]), int(q[1])), max(int(q[0]), int(q[1]))))
        object.__setattr__(self, "pairs", tuple(pairs))
        tree = []
        for k, q in enumerate(_items("communication tree", self.tree, "(i, j) vehicle index pairs")):
            q = tuple(int(v) for v in _items(f"communication tree[{k}]", q, "two vehicle indices"))
            if len(q) != 2 or q[0] == q[1] or min(q) < 0:
                raise ValueError(f"communication tree[{k}]: expected two different vehicle indices >= 0, got {q!r}")
            tree.append((min(q), max(q)))
        if tree and self.graph != "connected":
            raise ValueError(f'communication tree: only graph "connected" takes a tree (graph is {self.graph!r})')
        object.__setattr__(self, "tree", tuple(tree))
        vessels = _items("communication vessels", self.vessels, "Vessel objects")
        if not all(isinstance(v, Vessel) for v in vessels):
            raise ValueError("communication vessels: expected Vessel objects")
        object.__setattr__(self, "vessels", vessels)
        if self.graph == "pairs" and not pairs:
            raise ValueError('communication pairs: graph "pairs" needs at least one pair')
        if self.graph != "pairs" and pairs:
            raise ValueError(f'communication pairs: only graph "pairs" takes pairs (graph is {self.graph!r})')
        if self.graph == "vessels" and not vessels:
            raise ValueError('communication vessels: graph "vessels" needs at least one Vessel')
        if self.graph != "vessels" and vessels:
            raise ValueError(f'communication vessels: only graph "vessels" takes vessels (graph is {self.graph!r})')
        if self.during is not None:
            lo, hi = _vec("communication during", self.during, 2)
            if not 0 <= lo < hi:
                raise ValueError(f"communication during: expected 0 <= t0 < t1 (s), got {self.during!r}")
            object.__setattr__(self, "during", (lo, hi))

    def holds_at(self, t: float) -> bool:
        """Whether the links must hold at time ``t`` (s)."""
        return self.during is None or self.during[0] <= t <= self.during[1]


@dataclasses.dataclass(frozen=True)
class Tuning:
    """Cost weights of the mission problem (defaults suit the Medusa scenarios).

    terminal_position: weight on ‖p(T) − p_goal‖² (per m²); terminal_heading: on
    2(1 − cos(ψ(T) − ψ_goal)); energy_weight: on the electrical power in kW (the
    running cost is then in kJ); time_energy_weight: the same weight during a
    minimum-time search (small: it only regularises); regulator weights of the
    projection: Q_r per state (x, y, ψ, u_r, v_r, r), R_r per input;
    plan_margin: metres added to every obstacle circle and to the vehicle
    distance in the *optimisation* (the checks use the true distances), so that
    a plan hugging an active constraint on the grid also clears it between grid
    points and under the feedback law.  Barrier continuation: ε and δ from
    ``*_start`` to ``*_end`` over ``barrier_stages`` stages (δ small enough at
    the end that the barrier's quadratic extension cannot buy a shortcut through
    an obstacle).  search_max_iter caps the iterations of each solve inside a
    batched minimum-time search (a T too short never converges; under ``vmap``
    the batch runs as long as its slowest member).  starts: how many initial guesses
    the multi-start tries (:mod:`pronto_jax.missions.multistart`: one per way around the
    obstacles near the route and per way of giving way, solved through one program, the
    best valid plan kept); 1 solves from the one default guess.  time_yaw_rate_weight and
    time_alignment_weight: a way-point *route*'s minimum-time plan
    (:mod:`pronto_jax.missions.route`) is re-solved at the T found with ``w_r Σ_i r_i²``
    (yaw rates in rad/s) and, in formation, ``w_a Σ_{i≠leader} 2(1 − cos(ψ_i − ψ_leader))``
    added to its running cost.  That running cost only regularises (the time decides the
    plan), and with the energy term alone the plan at the shortest T wiggles its
    followers' headings through the corners (Example 4: the followers turned 1.6-1.7
    times as much as the leader); these two pick the plan that turns smoothly with the
    formation.  Their defaults are of the size of the energy
    regulariser (0.1 rad/s of yaw costs 0.01 per s, a follower 20° off the leader's
    heading 0.036 per s, the 0.02-weighted power of a vehicle at full speed about 0.03
    per s); minimum-energy plans do not use them.  coarse: the largest coarse-to-fine
    factor of a single fixed-T plan (``Options.coarse``,
    :func:`pronto_jax.missions.build.coarse_factor`; 1 turns it off): the plan is first
    solved on every k-th grid point, k the largest factor of N up to ``coarse`` that leaves
    at least 80 coarse steps with a step within half the RK4 stability limit, and the full
    grid starts from that optimum at the last barrier stage (from its own guess if the
    coarse solve did not converge).  Each solve is faster once compiled, for one more program to compile
    and load (BENCHMARKS.md, "Coarse-to-fine plans"), so a plan takes it once that program is
    compiled (``pronto-jax warmup``, ``plan.solve_energy(coarse=True)``) and solves on the full
    grid from its guess until then (:func:`pronto_jax.missions.programs.single_program`); the
    optimum is the full grid's, to the solver's tolerance.  Grids too short for it (N < 160),
    minimum-time searches and multi-starts (which have their own coarse grid) solve on the
    full grid from the start.  cull_distance: in a fleet, a pair of vehicles whose default
    guess paths never come within this many ``vehicle_distance`` of each other (at the same
    times) is no constraint of the solve; the plan is checked with every pair, and solved again
    with every pair when it brings a culled pair close (:mod:`pronto_jax.missions.fleet`); the
    same for an obstacle whose centre stays more than this many of its safety radii from every
    guess path and straight route (and that the multi-start makes no decision of): no
    constraint, the plan checked against it and solved again with every obstacle when it comes
    close (:func:`pronto_jax.missions.fleet.solve_culled`); 0 constrains every pair and obstacle.
    """

    terminal_position: float = 100.0
    terminal_heading: float = 100.0
    energy_weight: float = 1.0
    time_energy_weight: float = 0.02
    Q_r: tuple = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    R_r: float = 1e-2
    eps_start: float = 1.0
    eps_end: float = 1e-3
    delta_start: float = 0.5
    delta_end: float = 1e-4
    barrier_stages: int = 4
    max_iter: int = 150
    search_max_iter: int = 80
    plan_margin: float = 0.02
    starts: int = 8
    time_yaw_rate_weight: float = 1.0
    time_alignment_weight: float = 0.3
    coarse: int = 5
    cull_distance: float = 3.0  # pairs this many D_v apart, obstacles this many safety radii off: no constraint (0: off)

    def __post_init__(self):
        for name in ("terminal_position", "terminal_heading", "energy_weight", "time_energy_weight",
                     "time_yaw_rate_weight", "time_alignment_weight", "cull_distance"):
            check_number(f"tuning {name}", getattr(self, name), nonnegative=True)
        for name in ("R_r", "eps_start", "eps_end", "delta_start", "delta_end"):
            check_number(f"tuning {name}", getattr(self, name), positive=True)
        check_number("tuning plan_margin", self.plan_margin, nonnegative=True)
        q = _vec("tuning Q_r", self.Q_r, 6)
        if min(q) <= 0:
            raise ValueError(f"tuning Q_r: expected 6 positive weights, got {self.Q_r!r}")
        object.__setattr__(self, "Q_r", q)
        for name in ("barrier_stages", "max_iter", "search_max_iter", "starts", "coarse"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"tuning {name}: expected a positive integer, got {v!r}")


@dataclasses.dataclass(frozen=True)
class Mission:
    """A mission for one or many Medusa vehicles.

    objective: "energy" (minimum energy at the final time ``T``) or "time"
    (the smallest valid ``T`` in ``T_bounds``); ``N`` grid steps (per leg for
    way-point missions); ``current`` a :class:`pronto_jax.ocean.currents.Current`;
    ``vehicle_distance`` the minimum separation D_v between any two vehicles
    (thesis eq. 31), None for no collision constraints.  ``waypoint_mode`` (one of
    :data:`WAYPOINT_MODES`): how way-points are flown; in a "route" ``T``, ``T_bounds``
    and ``N`` are the whole route's, in "legs" each leg's.  ``waypoint_legs`` (one of
    :data:`WAYPOINT_LEGS`): in a route, whether the solver chooses the leg durations
    ("free", default) or they are fixed fractions of T from the leg lengths ("fixed").
    ``communication``: a :class:`Communication` (links kept within a range), or None.
    ``ensemble``: the members of a forecast ensemble (Currents of one kind; ``current`` is then
    their mean, the field a deterministic plan uses), or ``()``; ``robust`` (one of
    :data:`ROBUST_MODES`, or None): plan one reference whose closed-loop flight holds in every
    member, the mean or a smooth worst of their costs (:mod:`pronto_jax.missions.robust`).
    """

    vehicles: tuple
    objective: str = "energy"
    T: Optional[float] = None
    T_bounds: Optional[tuple] = None
    N: int = 500
    current: Current = dataclasses.field(default_factory=Current.none)
    obstacles: tuple = ()
    vehicle_distance: Optional[float] = None
    formation: Optional[Formation] = None
    waypoints: tuple = ()
    tuning: Tuning = dataclasses.field(default_factory=Tuning)
    name: str = "mission"
    geo: Optional[Geo] = None
    waypoint_mode: str = "route"
    waypoint_legs: str = "free"
    communication: Optional[Communication] = None
    ensemble: tuple = ()
    robust: Optional[str] = None

    def __post_init__(self):
        vehicles = _items("vehicles", self.vehicles, "Vehicle objects")
        if not vehicles or not all(isinstance(v, Vehicle) for v in vehicles):
            raise ValueError("vehicles: expected at least one Vehicle")
        object.__setattr__(self, "vehicles", vehicles)
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective: expected one of {OBJECTIVES}, got {self.objective!r}")
        if isinstance(self.N, bool) or not isinstance(self.N, (int, np.integer)) or self.N < 2:
            raise ValueError(f"N: expected an integer >= 2, got {self.N!r}")
        if self.T is not None:
            object.__setattr__(self, "T", check_number("T", self.T, positive=True))
        if self.T_bounds is not None:
            lo, hi = _vec("T_bounds", self.T_bounds, 2)
            if not 0 < lo < hi:
                raise ValueError(f"T_bounds: expected 0 < lo < hi, got {self.T_bounds!r}")
            object.__setattr__(self, "T_bounds", (lo, hi))
        if self.objective == "energy" and self.T is None:
            raise ValueError("T: an energy mission needs the final time T (s)")
        if self.objective == "time" and self.T_bounds is None:
            raise ValueError("T_bounds: a time mission needs T_bounds = [lo, hi] (s)")
        if not isinstance(self.current, Current):
            raise ValueError(f"current: expected a pronto_jax.ocean.currents.Current, got {type(self.current).__name__}")
        obstacles = _items("obstacles", self.obstacles, "Obstacle objects")
        if not all(isinstance(o, Obstacle) for o in obstacles):
            raise ValueError("obstacles: expected Obstacle objects")
        object.__setattr__(self, "obstacles", obstacles)
        waypoints = _items("waypoints", self.waypoints, "Waypoint objects")
        if not all(isinstance(w, Waypoint) for w in waypoints):
            raise ValueError("waypoints: expected Waypoint objects")
        object.__setattr__(self, "waypoints", waypoints)
        if self.vehicle_distance is not None:
            object.__setattr__(self, "vehicle_distance",
                               check_number("vehicle_distance", self.vehicle_distance, positive=True))
        if self.formation is not None:
            if not isinstance(self.formation, Formation):
                raise ValueError("formation: expected a Formation")
            if self.formation.leader >= len(vehicles):
                raise ValueError(f"formation leader: vehicle {self.formation.leader} does not exist "
                                 f"({len(vehicles)} vehicles)")
            if len(self.formation.offsets) != len(vehicles):
                raise ValueError(f"formation offsets: expected one per vehicle ({len(vehicles)}), "
                                 f"got {len(self.formation.offsets)}")
        if self.waypoints and len(vehicles) > 1 and self.formation is None:
            raise ValueError("waypoints: a mission of several vehicles needs a formation to place the followers")
        if not isinstance(self.tuning, Tuning):
            raise ValueError(f"tuning: expected a Tuning, got {type(self.tuning).__name__}")
        if self.waypoint_mode not in WAYPOINT_MODES:
            raise ValueError(f"waypoint_mode: expected one of {WAYPOINT_MODES}, got {self.waypoint_mode!r}")
        if self.waypoint_legs not in WAYPOINT_LEGS:
            raise ValueError(f"waypoint_legs: expected one of {WAYPOINT_LEGS}, got {self.waypoint_legs!r}")
        self._check_geometry()
        self._check_ocean()
        self._check_communication()
        self._check_ensemble()

    def _check_ensemble(self):
        """``ensemble``: the members of a forecast ensemble (Currents of one kind, ``current`` their
        mean); ``robust``: plan for every member (:data:`ROBUST_MODES`), which needs an ensemble."""
        members = _items("ensemble", self.ensemble, "Current objects (the members of a forecast ensemble)")
        if members and (len(members) < 2 or not all(isinstance(c, Current) for c in members)):
            raise ValueError(f"ensemble: expected at least 2 Current members, got {len(members)} "
                             f"({', '.join(sorted({type(c).__name__ for c in members}))})")
        if members and len({(c.kind, c.fn) for c in members}) != 1:
            raise ValueError("ensemble: expected members of one current kind (one field function), got "
                             + ", ".join(sorted({c.kind for c in members})))
        object.__setattr__(self, "ensemble", members)
        if self.robust is None:
            return
        if self.robust not in ROBUST_MODES:
            raise ValueError(f"robust: expected one of {ROBUST_MODES} or None, got {self.robust!r}")
        if not members:
            raise ValueError(f"robust: a robust plan ({self.robust!r}) needs a forecast ensemble (ensemble = the "
                             "member currents; in a mission file [current] files = [...] or a file with a "
                             "member dimension)")
        if self.objective != "energy":
            raise ValueError(f"robust: a robust plan is a minimum-energy plan at T; got objective {self.objective!r}")
        if self.waypoints:
            raise ValueError("robust: a robust plan of a way-point mission is not supported; plan it without "
                             "way-points")

    def _check_communication(self):
        """Links of vehicles that exist, and already in range where they must hold at t = 0 and T."""
        comm = self.communication
        if comm is None:
            return
        if not isinstance(comm, Communication):
            raise ValueError(f"communication: expected a Communication, got {type(comm).__name__}")
        V = len(self.vehicles)
        if self.waypoints:
            raise ValueError("communication: way-point missions keep no communication links (yet)")
        if comm.graph in ("connected", "pairs") and V < 2:
            raise ValueError(f"communication graph: {comm.graph!r} links vehicles; the mission has one")
        for what, links in (("pairs", comm.pairs), ("tree", comm.tree)):
            for k, (i, j) in enumerate(links):
                if j >= V:
                    raise ValueError(f"communication {what}[{k}]: vehicle {j} does not exist ({V} vehicles, from 0)")
        if comm.tree and len(set(comm.tree)) != V - 1:
            raise ValueError(f"communication tree: expected {V - 1} different links for {V} vehicles, "
                             f"got {len(set(comm.tree))}")
        R = comm.range_m
        for what, t in (("start", 0.0), ("goal", self.T)):
            if t is None or not comm.holds_at(t):
                continue
            pts = np.array([getattr(v, what)[:2] for v in self.vehicles])
            if comm.graph == "pairs":
                for i, j in comm.pairs:
                    d = float(np.hypot(*(pts[i] - pts[j])))
                    if d > R:
                        raise ValueError(f"vehicles {i} and {j}: {what}s are {d:.4g} m apart, beyond the "
                                         f"communication range_m {R:g} m")
            elif comm.graph == "connected":
                d = np.linalg.norm(pts[:, None] - pts[None, :], axis=-1)
                seen, todo = {0}, [0]
                while todo:
                    i = todo.pop()
                    for j in np.flatnonzero(d[i] <= R):
                        if int(j) not in seen:
                            seen.add(int(j)), todo.append(int(j))
                if len(seen) < V:
                    raise ValueError(f"communication: the vehicles' {what}s are not connected within range_m "
                                     f"{R:g} m (vehicle {min(set(range(V)) - seen)} is out of reach at t = {t:g} s)")
            else:
                for i in range(V):
                    d = min(float(np.hypot(*(pts[i] - vs.position(t)))) for vs in comm.vessels)
                    if d > R:
                        raise ValueError(f"vehicle {i} {what}: {d:.4g} m from the nearest support vessel at "
                                         f"t = {t:g} s, beyond the communication range_m {R:g} m")

    @property
    def land_safety(self) -> float:
        """Metres kept off land (``geo.land_safety``, default 5 m)."""
        return self.geo.land_safety if self.geo is not None else DEFAULT_LAND_SAFETY

    @property
    def T_max(self) -> Optional[float]:
        """The longest final time the mission may take (T, or the upper search bound)."""
        return self.T_bounds[1] if self.objective == "time" and self.T_bounds is not None else self.T

    def _check_ocean(self):
        """Geographic frame, gridded current (grid, time span, land) and moving obstacles."""
        if self.geo is not None and not isinstance(self.geo, Geo):
            raise ValueError(f"geo: expected a pronto_jax.ocean.geo.Geo, got {type(self.geo).__name__}")
        moving = [j for j, o in enumerate(self.obstacles) if o.moving]
        field = self.current.field
        if self.waypoints and (moving or (field is not None and not field.steady)):
            raise ValueError("waypoints: each leg is solved from t = 0; moving obstacles and time-varying "
                             "currents need a mission without way-points")
        for i, v in enumerate(self.vehicles):
            for j in moving:
                o = self.obstacles[j]
                for what, pose, t in (("start", v.start, 0.0), ("goal", v.goal, self.T)):
                    if t is None:
                        continue
                    c = o.position(t)
                    d = math.hypot(pose[0] - c[0], pose[1] - c[1])
                    if d < o.clearance_radius:
                        raise ValueError(f"vehicle {i} {what}: ({pose[0]:g}, {pose[1]:g}) is inside moving "
                                         f"obstacle {j} at t = {t:g} s (radius + safety {o.clearance_radius:g} m)")
        if field is None:
            return
        t0, t1 = field.time_span
        T = self.T_max
        if t0 > 0 or (T is not None and T > t1 + 1e-9):
            raise ValueError(f"current: the mission's times [0, {T:g}] s leave the field's time axis "
                             f"[{t0:g}, {t1:g}] s ({field.source})")
        points = [(f"vehicle {i} {w}", p) for i, v in enumerate(self.vehicles) for w, p in
                  (("start", v.start), ("goal", v.goal))]
        points += [(f"waypoint {j}", w.position) for j, w in enumerate(self.waypoints)]
        x0, x1, y0, y1 = field.bounds
        for what, p in points:
            if not field.inside(p[0], p[1]):
                raise ValueError(f"{what}: ({p[0]:g}, {p[1]:g}) is outside the current's grid "
                                 f"x [{x0:g}, {x1:g}], y [{y0:g}, {y1:g}] m ({field.source})")
            d = field.distance_to_land(p[0], p[1])
            if d < 0:
                raise ValueError(f"{what}: ({p[0]:g}, {p[1]:g}) is on land ({field.source})")
            if d < self.land_safety:
                raise ValueError(f"{what}: ({p[0]:g}, {p[1]:g}) is {d:.3g} m from land, closer than "
                                 f"land_safety {self.land_safety:g} m ({field.source})")

    def _check_geometry(self):
        for i, v in enumerate(self.vehicles):
            for j, o in enumerate(self.obstacles):
                if o.moving:  # checked at its position at the time (_check_ocean)
                    continue
                for what, pose in (("start", v.start), ("goal", v.goal)):
                    d = math.hypot(pose[0] - o.center[0], pose[1] - o.center[1])
                    if d < o.clearance_radius:
                        raise ValueError(
                            f"vehicle {i} {what}: ({pose[0]:g}, {pose[1]:g}) is inside obstacle {j} "
                            f"(centre {o.center}, radius + safety {o.clearance_radius:g} m)")
        for j, w in enumerate(self.waypoints):
            for k, o in enumerate(self.obstacles):
                if o.moving:
                    continue
                if math.hypot(w.position[0] - o.center[0], w.position[1] - o.center[1]) < o.clearance_radius:
                    raise ValueError(f"waypoint {j}: {w.position} is inside obstacle {k}")
        f = self.formation
        if self.waypoints and f is not None and self.waypoint_mode == "route":
            # the route holds the formation from t = 0: a follower must start within tolerance
            lead = self.vehicles[f.leader].start
            places = formation_places(lead, f.offsets)
            for i, v in enumerate(self.vehicles):
                d = math.hypot(v.start[0] - places[i, 0], v.start[1] - places[i, 1])
                if i != f.leader and d > f.tolerance:
                    raise ValueError(
                        f"vehicle {i} start: ({v.start[0]:g}, {v.start[1]:g}) is {d:.3g} m from its formation "
                        f"place ({places[i, 0]:g}, {places[i, 1]:g}), more than the formation tolerance "
                        f"{f.tolerance:g} m: a route holds the formation from the start (or fly it as legs)")
        if self.vehicle_distance is not None:
            for i in range(len(self.vehicles)):
                for j in range(i + 1, len(self.vehicles)):
                    for what in ("start", "goal"):
                        a, b = getattr(self.vehicles[i], what), getattr(self.vehicles[j], what)
                        d = math.hypot(a[0] - b[0], a[1] - b[1])
                        if d < self.vehicle_distance and not (what == "goal" and self.waypoints):
                            raise ValueError(
                                f"vehicles {i} and {j}: {what}s are {d:g} m apart, closer than "
                                f"vehicle_distance {self.vehicle_distance:g} m")

    @property
    def n_vehicles(self) -> int:
        return len(self.vehicles)

    def replace(self, **changes) -> "Mission":
        return dataclasses.replace(self, **changes)
