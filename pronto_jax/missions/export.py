"""Plans that a vehicle can fly: ROS 2 bags, MAVLink missions, QGroundControl plans and GPX.

A plan (a :class:`~pronto_jax.missions.MissionResult`, or a folder written by ``pronto-jax
solve``: :func:`load_plan`) is written in the formats of the ecosystems that fly it, each by
that ecosystem's own Python library, none of which needs the rest of its ecosystem installed:

``ros2-bag`` (:func:`write_ros2_bag`, `rosbags`_)
    A rosbag2 folder (sqlite3 or MCAP storage, bag format version 8 as ROS 2 Jazzy writes it,
    Jazzy's message definitions) with, per vehicle ``<v>`` (the vehicle's name made a ROS name:
    other characters than letters, digits and ``_`` become ``_``):

    ======================== ============================== =========================================
    topic                    type                           what
    ======================== ============================== =========================================
    ``/<v>/plan/path``       ``nav_msgs/msg/Path``          the whole plan, one message at the start
                                                            time (every pose stamped with its time)
    ``/<v>/plan/pose``       ``geometry_msgs/msg/PoseStamped`` the pose at every grid time
    ``/<v>/plan/twist``      ``geometry_msgs/msg/TwistStamped`` the body velocities at every grid time
    ``/<v>/plan/propellers`` ``std_msgs/msg/Float64MultiArray`` ``[n_ps, n_sb]`` (rps) at each ``t_k``,
                                                            k < N (held on ``[t_k, t_{k+1})``)
    ``/<v>/plan/fix``        ``sensor_msgs/msg/NavSatFix``  latitude, longitude at every grid time
                                                            (with ``[geo]`` only)
    ======================== ============================== =========================================

    Every message is logged at its own stamp: ``start_time + t_k`` in integer nanoseconds.

``mavlink`` (:func:`write_mavlink`, `pymavlink`_)
    Per vehicle a QGC WPL 110 mission file ``<v>.waypoints`` (the plain-text format of
    Mission Planner, MAVProxy and QGroundControl): item 0 the home position (the plan's start),
    then for each way-point of :func:`sample_waypoints` a ``MAV_CMD_DO_CHANGE_SPEED`` (ground
    speed, the plan's mean speed over ground on that leg: arc length over time) where the
    speed changes, and a ``MAV_CMD_NAV_WAYPOINT`` (frame ``GLOBAL_RELATIVE_ALT``, altitude 0).
    For an ArduPilot Rover in boat mode.

``qgc-plan`` (:func:`write_qgc_plan`)
    Per vehicle the same mission as a QGroundControl ``<v>.plan`` (JSON: ``fileType`` "Plan",
    ``version`` 1, the mission's ``version`` 2, ``SimpleItem`` items, ``plannedHomePosition``,
    firmware ArduPilot, vehicle type surface boat, empty geofence and rally points), the
    structure QGroundControl writes.

``gpx`` (:func:`write_gpx`, `gpxpy`_)
    One GPX 1.1 file, one track per vehicle named after it, a point at every grid time with
    its time (UTC, to the microsecond).

The last three need latitude and longitude: the mission's ``[geo] origin``; without it they
are refused with a ValueError naming ``[geo]`` (exit code 2 on the command line).

**Frames.**  The plan's local frame is x north, y east, heading ψ from north towards east
(:mod:`pronto_jax.ocean.geo`; NED without the down axis), and the body frame is x forward, y to
starboard (u_r, v_r, r: surge, sway, yaw rate, clockwise seen from above).  ROS (REP 103,
REP 105) takes ENU and a forward-left-up body, so the bag holds

- position ``(x_ENU, y_ENU, z) = (y, x, 0)`` in ``frame_id`` (default ``"map"``);
- orientation the rotation by the yaw ``ψ_ENU = π/2 − ψ`` about the up axis:
  ``q = (x, y, z, w) = (0, 0, sin(ψ_ENU / 2), cos(ψ_ENU / 2))`` (ψ = 0, north, is a yaw of
  +90° from east; ψ = π/2, east, is a yaw of 0);
- twist in the body frame ``<v>/base_link`` (forward-left-up): ``linear = (u_r, −v_r, 0)``,
  ``angular = (0, 0, −r)``.  These are the plan's velocities *relative to the water* (the
  state's u_r, v_r); the velocity over ground adds the current.

**Way-points.**  :func:`sample_waypoints` chooses grid points of the plan such that the
polyline through them stays within a cross-track distance (default 0.5 m) of the plan's
polyline, both ways (see there).  The WPL file keeps 6 decimals of a degree (pymavlink's
writer), up to 0.08 m on the ground; the way-points of ``mavlink`` and ``qgc-plan`` are
therefore sampled with the tolerance less that rounding bound (:data:`WPL_ROUNDING_M`), so
that the way-points read back from either file keep the requested distance.

.. _rosbags: https://gitlab.com/ternaris/rosbags
.. _pymavlink: https://github.com/ArduPilot/pymavlink
.. _gpxpy: https://github.com/tkrajina/gpxpy
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import json
import math
import os
import re
import shutil
import tempfile
from typing import Optional

import numpy as np

from pronto_jax.runtime.io import atomic_path, write_json

__all__ = ["FORMATS", "NEEDS_GEO", "Plan", "load_plan", "sample_waypoints", "cross_track_distance",
           "leg_speeds", "export", "default_path", "parse_start_time", "write_ros2_bag", "write_mavlink",
           "write_qgc_plan", "write_gpx", "WPL_ROUNDING_M"]

#: The export formats, as ``--to`` names them.
FORMATS = ("ros2-bag", "mavlink", "qgc-plan", "gpx")
#: The formats that need latitude and longitude (the mission's ``[geo] origin``).
NEEDS_GEO = frozenset({"mavlink", "qgc-plan", "gpx"})
#: Where each format goes in a plan folder when no path is given.
DEFAULT_NAMES = {"ros2-bag": "bag", "mavlink": "mavlink", "qgc-plan": "qgc", "gpx": "trajectory.gpx"}

#: The largest ground distance (m) by which the WPL file's 6-decimal degrees move a point: half
#: a unit in the 6th decimal of latitude and of longitude, on the largest radius of curvature
#: of the WGS-84 ellipsoid (6399.6 km), with 1 mm to spare.
WPL_ROUNDING_M = math.hypot(1.0, 1.0) * 6.3996e6 * math.radians(0.5e-6) + 1e-3

#: Speed changes (m/s) smaller than this make no new DO_CHANGE_SPEED item.
SPEED_STEP = 0.05

_MAV_CMD_NAV_WAYPOINT = 16
_MAV_CMD_DO_CHANGE_SPEED = 178
_MAV_FRAME_GLOBAL = 0
_MAV_FRAME_MISSION = 2
_MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_TYPE_SURFACE_BOAT = 11


# -- the plan ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Plan:
    """What the exports need of a plan: the grid ``t (N+1,)`` s, states ``x (V, N+1, 6)`` (x north,
    y east, ψ, u_r, v_r, r), inputs ``u (V, N, 2)`` rps, the vehicles' ``names``, the geographic
    ``origin`` ((lat, lon) degrees or None), the mission's ``name`` and ``time_origin`` (an ISO
    date-time of t = 0, a gridded current's, or None)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    names: tuple
    origin: Optional[tuple] = None
    name: str = "plan"
    time_origin: Optional[str] = None

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        x = np.asarray(self.x, dtype=float)
        u = np.asarray(self.u, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
            raise ValueError(f"t: expected increasing grid times (N+1,), got shape {t.shape}")
        if x.ndim != 3 or x.shape[1:] != (t.size, 6):
            raise ValueError(f"x: expected shape (V, {t.size}, 6), got {x.shape}")
        if u.shape != (x.shape[0], t.size - 1, 2):
            raise ValueError(f"u: expected shape ({x.shape[0]}, {t.size - 1}, 2), got {u.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            raise ValueError("plan: t, x and u must be finite")
        names = tuple(str(n) for n in self.names)
        if len(names) != x.shape[0]:
            raise ValueError(f"names: expected {x.shape[0]} vehicle names, got {len(names)}")
        origin = None
        if self.origin is not None:
            from pronto_jax.ocean.geo import Geo

            origin = Geo(origin=tuple(self.origin)).origin  # checked there
        for k, v in dict(t=t, x=x, u=u, names=names, origin=origin).items():
            object.__setattr__(self, k, v)

    @property
    def n_vehicles(self) -> int:
        return int(self.x.shape[0])

    @classmethod
    def from_result(cls, result) -> "Plan":
        """The plan of a :class:`~pronto_jax.missions.MissionResult` (names as in its summary)."""
        m = result.mission
        geo = getattr(m, "geo", None)
        field = getattr(m.current, "field", None)
        return cls(t=result.t, x=result.x, u=result.u,
                   names=tuple(v.name or f"vehicle{i + 1}" for i, v in enumerate(m.vehicles)),
                   origin=None if geo is None else geo.origin, name=m.name or "plan",
                   time_origin=None if field is None else field.time_origin)

    def latlon(self, i):
        """Vehicle ``i``'s latitude and longitude (degrees) at the grid times."""
        from pronto_jax.ocean.geo import Geo

        return Geo(origin=self.origin).to_latlon(self.x[i, :, 0], self.x[i, :, 1])


def load_plan(folder) -> Plan:
    """The plan in a folder written by ``pronto-jax solve``: ``trajectory.npz`` (t, x, u, the
    vehicles' names) and ``summary.json`` (the mission's name, ``geo_origin``, ``time_origin``,
    the vehicles' names)."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        why = "is not a folder" if os.path.exists(folder) else "does not exist"
        raise ValueError(f"PLAN: {folder!r} {why} (expected a plan folder written by pronto-jax solve)")
    npz = os.path.join(folder, "trajectory.npz")
    if not os.path.isfile(npz):
        raise ValueError(f"PLAN: no trajectory.npz in {folder!r} (expected a plan folder written by pronto-jax solve)")
    try:
        with np.load(npz, allow_pickle=False) as data:
            t, x, u = (np.asarray(data[k]) for k in ("t", "x", "u"))
            names = [str(n) for n in data["vehicles"]] if "vehicles" in data else None
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"PLAN: cannot read {npz!r}: {err}") from None
    summary = {}
    path = os.path.join(folder, "summary.json")
    if os.path.isfile(path):
        try:
            with open(path, encoding="utf-8") as fh:
                summary = json.load(fh)
        except (OSError, ValueError) as err:
            raise ValueError(f"PLAN: cannot read {path!r}: {err}") from None
    vehicles = summary.get("vehicles") or []
    if len(vehicles) == x.shape[0] and all(isinstance(v, dict) and v.get("name") for v in vehicles):
        names = [str(v["name"]) for v in vehicles]
    if names is None or len(names) != x.shape[0]:
        names = [f"vehicle{i + 1}" for i in range(x.shape[0])]
    origin = summary.get("geo_origin")
    return Plan(t=t, x=x, u=u, names=tuple(names), origin=None if origin is None else tuple(origin),
                name=str(summary.get("mission") or os.path.basename(os.path.abspath(folder))),
                time_origin=summary.get("time_origin"))


def _as_plan(plan) -> Plan:
    if isinstance(plan, Plan):
        return plan
    if isinstance(plan, (str, os.PathLike)):
        return load_plan(plan)
    if hasattr(plan, "mission") and hasattr(plan, "x"):
        return Plan.from_result(plan)
    raise ValueError(f"plan: expected a MissionResult, a Plan or a plan folder, got {type(plan).__name__}")


def _slugs(names):
    """ROS-name and file-name safe, unique versions of the vehicles' names."""
    out = []
    for i, n in enumerate(names):
        s = re.sub(r"[^A-Za-z0-9_]", "_", n).strip("_") or f"vehicle{i + 1}"
        if s[0].isdigit():
            s = "v" + s
        base, k = s, 2
        while s in out:
            s, k = f"{base}_{k}", k + 1
        out.append(s)
    return out


# -- way-points --------------------------------------------------------------------------------
def _segment_distance(p, a, b):
    """Distances ``(M,)`` of the points ``p (M, 2)`` from the segment ``[a, b]``."""
    d = b - a
    L2 = float(d @ d)
    if L2 == 0.0:
        return np.linalg.norm(p - a, axis=1)
    s = np.clip((p - a) @ d / L2, 0.0, 1.0)
    return np.linalg.norm(p - a - s[:, None] * d, axis=1)


def sample_waypoints(xy, tolerance: float = 0.5, *, max_spacing: Optional[float] = None,
                     max_turn_deg: Optional[float] = None) -> np.ndarray:
    """Indices (increasing, the first and the last point included) of way-points along a plan.

    ``xy (K, 2)`` is one vehicle's path on the grid (m), read as the polyline through its
    points.  The way-points are grid points, chosen by a Ramer-Douglas-Peucker split: a leg
    between two way-points is split at its plan point farthest from the leg's segment while
    that distance exceeds ``tolerance`` (m).  So every plan point between way-points i and
    i+1 lies within ``tolerance`` of the segment between them (the cross-track distance,
    :func:`cross_track_distance`), and then so does the plan's polyline between them (the
    distance to a segment is convex along each grid edge); conversely every point of the
    segment is within ``tolerance`` of the plan (the plan joins the segment's ends, so its
    projection onto the segment's line covers the segment).  A route that doubles back is
    handled: distances are to the segment, not to its line.

    Optional thresholds split legs further (each at a grid point, so a single grid edge is
    never split): ``max_spacing`` (m), the longest plan arc length between consecutive
    way-points; ``max_turn_deg``, the most the plan's course over ground (the direction of
    its grid edges) may turn, in total, between consecutive way-points, so that turns get
    way-points of their own.  Each test is one vectorised NumPy pass over the leg's points;
    the loop runs once per way-point.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1 or not np.all(np.isfinite(xy)):
        raise ValueError(f"xy: expected finite points of shape (K, 2), got {xy.shape}")
    tolerance = _positive("tolerance", tolerance)
    max_spacing = None if max_spacing is None else _positive("max_spacing", max_spacing)
    max_turn = None if max_turn_deg is None else math.radians(_positive("max_turn_deg", max_turn_deg))
    K = xy.shape[0]
    if K == 1:
        return np.zeros(1, dtype=int)
    edges = np.diff(xy, axis=0)
    lengths = np.linalg.norm(edges, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    # turn at each inner vertex k = 1 .. K-2 (0 where an edge is too short to have a direction)
    turn = np.abs(np.arctan2(edges[:-1, 0] * edges[1:, 1] - edges[:-1, 1] * edges[1:, 0],
                             np.sum(edges[:-1] * edges[1:], axis=1)))
    turn[(lengths[:-1] < 1e-6) | (lengths[1:] < 1e-6)] = 0.0
    turned = np.concatenate([[0.0], np.cumsum(turn), [0.0]])  # turned[k]: vertices 1 .. k
    turned[-1] = turned[-2]
    keep = np.zeros(K, dtype=bool)
    keep[[0, K - 1]] = True
    stack = [(0, K - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = _segment_distance(xy[i + 1:j], xy[i], xy[j])
        k = int(np.argmax(d))
        if d[k] > tolerance:
            split = i + 1 + k
        elif max_spacing is not None and arc[j] - arc[i] > max_spacing:
            split = int(np.searchsorted(arc, 0.5 * (arc[i] + arc[j])))
        elif max_turn is not None and turned[j - 1] - turned[i] > max_turn:
            split = int(np.searchsorted(turned, 0.5 * (turned[i] + turned[j - 1])))
        else:
            continue
        split = min(max(split, i + 1), j - 1)
        keep[split] = True
        stack += [(split, j), (i, split)]
    return np.flatnonzero(keep)


def _positive(name, v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {v!r}") from None
    if isinstance(v, bool) or not math.isfinite(f) or f <= 0:
        raise ValueError(f"{name}: expected a positive number, got {v!r}")
    return f


def cross_track_distance(xy, indices, waypoints=None) -> np.ndarray:
    """Each plan point's distance ``(K,)`` (m) from the segment of the way-points around it.

    ``indices`` are the way-points' grid indices (:func:`sample_waypoints`); the way-points'
    positions are ``xy[indices]``, or ``waypoints (W, 2)`` if given (e.g. read back from a file,
    rounded).  Plan point k with ``indices[m] <= k <= indices[m+1]`` is measured from the segment
    between way-points m and m+1 (a way-point's own point from either, the smaller)."""
    xy = np.asarray(xy, dtype=float)
    idx = np.asarray(indices, dtype=int)
    wp = xy[idx] if waypoints is None else np.asarray(waypoints, dtype=float)
    if idx.ndim != 1 or idx.size < 1 or idx[0] != 0 or idx[-1] != xy.shape[0] - 1 or np.any(np.diff(idx) <= 0):
        raise ValueError("indices: expected increasing grid indices from 0 to the last point")
    if wp.shape != (idx.size, 2):
        raise ValueError(f"waypoints: expected shape ({idx.size}, 2), got {wp.shape}")
    if idx.size == 1:
        return np.linalg.norm(xy - wp[0], axis=1)
    k = np.arange(xy.shape[0])
    leg = np.clip(np.searchsorted(idx, k, side="right") - 1, 0, idx.size - 2)  # leg m: idx[m] <= k < idx[m+1]
    a, b = wp[leg], wp[leg + 1]
    d = b - a
    L2 = np.sum(d * d, axis=1)
    s = np.clip(np.sum((xy - a) * d, axis=1) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    dist = np.linalg.norm(xy - a - s[:, None] * d, axis=1)
    # a way-point's own grid point belongs to both legs: keep the smaller distance
    inner = idx[1:-1]
    if inner.size:
        m = np.arange(inner.size)
        a2, b2 = wp[m], wp[m + 1]
        d2 = b2 - a2
        L2b = np.sum(d2 * d2, axis=1)
        s2 = np.clip(np.sum((xy[inner] - a2) * d2, axis=1) / np.where(L2b > 0, L2b, 1.0), 0.0, 1.0)
        dist[inner] = np.minimum(dist[inner], np.linalg.norm(xy[inner] - a2 - s2[:, None] * d2, axis=1))
    return dist


def leg_speeds(t, xy, indices) -> np.ndarray:
    """The plan's mean speed over ground ``(W-1,)`` (m/s) on each leg between way-points: its
    arc length along the grid over the time it takes."""
    t = np.asarray(t, dtype=float)
    xy = np.asarray(xy, dtype=float)
    idx = np.asarray(indices, dtype=int)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.diff(arc[idx]) / np.diff(t[idx])


# -- time --------------------------------------------------------------------------------------
def parse_start_time(value) -> float:
    """Seconds since the Unix epoch of ``value``: a number (epoch seconds), or an ISO 8601
    date-time (UTC unless it carries an offset), e.g. ``2024-06-01T08:30:00Z``."""
    if isinstance(value, _dt.datetime):
        d = value if value.tzinfo is not None else value.replace(tzinfo=_dt.timezone.utc)
        return d.timestamp()
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        f = float(value)
    else:
        text = str(value).strip()
        try:
            f = float(text)
        except ValueError:
            try:
                d = _dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
            except ValueError:
                raise ValueError(f"start_time: expected epoch seconds or an ISO 8601 date-time, "
                                 f"got {value!r}") from None
            return parse_start_time(d)
    if not math.isfinite(f):
        raise ValueError(f"start_time: expected epoch seconds or an ISO 8601 date-time, got {value!r}")
    return f


def _start(plan, start_time):
    """Epoch seconds of t = 0: ``start_time``, else the plan's time origin, else 0."""
    if start_time is None:
        return parse_start_time(plan.time_origin) if plan.time_origin else 0.0
    return parse_start_time(start_time)


def _stamps_ns(t, start):
    """Integer nanoseconds since the epoch of ``start + t`` (exact in the integer start second)."""
    sec = math.floor(start)
    base = sec * 1_000_000_000 + round((start - sec) * 1e9)
    return base + np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


# -- ROS 2 -------------------------------------------------------------------------------------
def enu_pose(x, y, psi):
    """ENU position ``(x_e, y_n)`` and quaternion ``(qx, qy, qz, qw)`` of poses given as x north,
    y east, ψ from north towards east (see the module: ``yaw = π/2 − ψ`` about up)."""
    yaw = 0.5 * np.pi - np.asarray(psi, dtype=float)
    zeros = np.zeros_like(yaw)
    return (np.asarray(y, dtype=float), np.asarray(x, dtype=float)), \
        (zeros, zeros, np.sin(0.5 * yaw), np.cos(0.5 * yaw))


@contextlib.contextmanager
def _new_folder(path, marker):
    """A fresh temporary path beside ``path`` with ``path``'s base name, moved onto ``path`` on
    success.  An existing ``path`` is replaced only if it holds ``marker`` (an earlier export);
    otherwise it is refused before anything is written."""
    path = os.path.abspath(os.fspath(path))
    parent, base = os.path.split(path)
    if os.path.exists(path) and not (os.path.isdir(path) and os.path.exists(os.path.join(path, marker))):
        raise ValueError(f"out: {path!r} exists and is not an earlier export ({marker} missing); "
                         f"remove it or give another path")
    if not os.path.isdir(parent):
        raise ValueError(f"out: cannot write {path!r}: {parent!r} does not exist")
    work = tempfile.mkdtemp(prefix=f".{base}.", suffix=".tmp", dir=parent)
    try:
        yield os.path.join(work, base)
        old = None
        if os.path.exists(path):
            old = os.path.join(work, ".old")
            os.replace(path, old)
        os.replace(os.path.join(work, base), path)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def write_ros2_bag(plan, path, *, start_time=None, frame_id: str = "map", storage: str = "sqlite3") -> str:
    """Write the plan as a ROS 2 bag folder at ``path`` (topics and frames: the module).

    ``start_time``: epoch seconds (or ISO date-time) of t = 0 (default the plan's time origin,
    else 0); ``frame_id``: the local frame's name; ``storage``: ``"sqlite3"`` or ``"mcap"``.
    An existing bag at ``path`` is replaced.  Returns ``path``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    plan = _as_plan(plan)
    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise ValueError(f"storage: expected one of {', '.join(plugins)}, got {storage!r}")
    if not isinstance(frame_id, str) or not frame_id.strip():
        raise ValueError(f"frame_id: expected a frame name, got {frame_id!r}")
    start = _start(plan, start_time)
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quat, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Pose"]
    PoseStamped, Path = T["geometry_msgs/msg/PoseStamped"], T["nav_msgs/msg/Path"]
    Vector3, Twist, TwistStamped = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"], \
        T["geometry_msgs/msg/TwistStamped"]
    F64Array, Layout, Dim = T["std_msgs/msg/Float64MultiArray"], T["std_msgs/msg/MultiArrayLayout"], \
        T["std_msgs/msg/MultiArrayDimension"]
    NavSatFix, NavSatStatus = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/NavSatStatus"]

    stamps = _stamps_ns(plan.t, start)

    def header(ns, frame):
        return Header(stamp=Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=frame)

    layout = Layout(dim=[Dim(label="n_ps,n_sb (rps)", size=2, stride=2)], data_offset=0)
    with _new_folder(path, "metadata.yaml") as tmp:
        with Writer(tmp, version=8, storage_plugin=plugins[storage]) as bag:
            for i, v in enumerate(_slugs(plan.names)):
                x = plan.x[i]
                (pe, pn), (qx, qy, qz, qw) = enu_pose(x[:, 0], x[:, 1], x[:, 2])
                body = f"{v}/base_link"
                poses = [PoseStamped(header=header(ns, frame_id),
                                     pose=Pose(position=Point(x=float(pe[k]), y=float(pn[k]), z=0.0),
                                               orientation=Quat(x=float(qx[k]), y=float(qy[k]), z=float(qz[k]),
                                                                w=float(qw[k]))))
                         for k, ns in enumerate(stamps)]
                c = bag.add_connection(f"/{v}/plan/path", Path.__msgtype__, typestore=ts)
                bag.write(c, int(stamps[0]), ts.serialize_cdr(Path(header=header(stamps[0], frame_id), poses=poses),
                                                              Path.__msgtype__))
                c = bag.add_connection(f"/{v}/plan/pose", PoseStamped.__msgtype__, typestore=ts)
                for ns, msg in zip(stamps, poses):
                    bag.write(c, int(ns), ts.serialize_cdr(msg, PoseStamped.__msgtype__))
                c = bag.add_connection(f"/{v}/plan/twist", TwistStamped.__msgtype__, typestore=ts)
                for k, ns in enumerate(stamps):
                    msg = TwistStamped(header=header(ns, body), twist=Twist(
                        linear=Vector3(x=float(x[k, 3]), y=-float(x[k, 4]), z=0.0),
                        angular=Vector3(x=0.0, y=0.0, z=-float(x[k, 5]))))
                    bag.write(c, int(ns), ts.serialize_cdr(msg, TwistStamped.__msgtype__))
                c = bag.add_connection(f"/{v}/plan/propellers", F64Array.__msgtype__, typestore=ts)
                for k, ns in enumerate(stamps[:-1]):
                    msg = F64Array(layout=layout, data=np.array(plan.u[i, k], dtype=np.float64))
                    bag.write(c, int(ns), ts.serialize_cdr(msg, F64Array.__msgtype__))
                if plan.origin is not None:
                    lat, lon = plan.latlon(i)
                    c = bag.add_connection(f"/{v}/plan/fix", NavSatFix.__msgtype__, typestore=ts)
                    status = NavSatStatus(status=NavSatStatus.STATUS_FIX, service=NavSatStatus.SERVICE_GPS)
                    for k, ns in enumerate(stamps):
                        msg = NavSatFix(header=header(ns, body), status=status, latitude=float(lat[k]),
                                        longitude=float(lon[k]), altitude=0.0, position_covariance=np.zeros(9),
                                        position_covariance_type=NavSatFix.COVARIANCE_TYPE_UNKNOWN)
                        bag.write(c, int(ns), ts.serialize_cdr(msg, NavSatFix.__msgtype__))
    return os.fspath(path)


# -- MAVLink and QGroundControl ----------------------------------------------------------------
def _need_geo(plan, to):
    if plan.origin is None:
        raise ValueError(f"to={to!r}: needs latitude and longitude, and the plan's mission has no [geo] origin "
                         f"(give [geo] origin = [lat, lon] in the mission file)")


def _missions(plan, tolerance, max_spacing, max_turn_deg):
    """Per vehicle: (slug, way-point indices, lat, lon of the way-points, leg speeds m/s)."""
    tol = _positive("tolerance", tolerance)
    if tol <= WPL_ROUNDING_M:
        raise ValueError(f"tolerance: expected more than {WPL_ROUNDING_M:.3f} m (the way-point files' rounding "
                         f"of degrees), got {tolerance!r}")
    out = []
    for i, v in enumerate(_slugs(plan.names)):
        xy = plan.x[i, :, :2]
        idx = sample_waypoints(xy, tol - WPL_ROUNDING_M, max_spacing=max_spacing, max_turn_deg=max_turn_deg)
        lat, lon = plan.latlon(i)
        out.append((v, idx, lat[idx], lon[idx], leg_speeds(plan.t, xy, idx)))
    return out


def _items(lat, lon, speeds):
    """The mission after home: ``("speed", v)`` and ``("wp", lat, lon)`` in order."""
    items, last = [], None
    for m in range(1, len(lat)):
        v = float(speeds[m - 1])
        if last is None or abs(v - last) >= SPEED_STEP:
            items.append(("speed", v))
            last = v
        items.append(("wp", float(lat[m]), float(lon[m])))
    return items


def write_mavlink(plan, folder, *, tolerance: float = 0.5, max_spacing=None, max_turn_deg=None) -> list:
    """Write one QGC WPL 110 mission file ``<vehicle>.waypoints`` per vehicle into ``folder``
    (made if missing), by pymavlink's :class:`~pymavlink.mavwp.MAVWPLoader`; needs ``[geo]``.

    Way-points: :func:`sample_waypoints` of each vehicle's path with ``tolerance`` less
    :data:`WPL_ROUNDING_M`, ``max_spacing``, ``max_turn_deg``.  Items: 0 home (the start,
    ``MAV_FRAME_GLOBAL``), then a ``DO_CHANGE_SPEED`` (param1 1: ground speed, param2 the leg's
    speed in m/s, param3 −1: throttle unchanged) before each leg whose speed differs by
    :data:`SPEED_STEP` or more from the last one set, and a ``NAV_WAYPOINT`` at each way-point
    (hold 0, acceptance radius 0: the autopilot's default).  Returns the files' paths."""
    from pymavlink import mavutil, mavwp

    plan = _as_plan(plan)
    _need_geo(plan, "mavlink")
    missions = _missions(plan, tolerance, max_spacing, max_turn_deg)
    folder = os.fspath(folder)
    _make_folder(folder)
    mav = mavutil.mavlink
    files = []
    for v, idx, lat, lon, speeds in missions:
        loader = mavwp.MAVWPLoader(target_system=1, target_component=1)

        def item(frame, command, p, x, y, current=0):
            loader.add(mav.MAVLink_mission_item_message(1, 1, loader.count(), frame, command, current, 1,
                                                        p[0], p[1], p[2], p[3], x, y, 0.0))

        item(_MAV_FRAME_GLOBAL, _MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), float(lat[0]), float(lon[0]), current=1)
        for it in _items(lat, lon, speeds):
            if it[0] == "speed":
                item(_MAV_FRAME_MISSION, _MAV_CMD_DO_CHANGE_SPEED, (1, it[1], -1, 0), 0.0, 0.0)
            else:
                item(_MAV_FRAME_GLOBAL_RELATIVE_ALT, _MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), it[1], it[2])
        path = os.path.join(folder, f"{v}.waypoints")
        with atomic_path(path) as tmp:
            loader.save(tmp)
        files.append(path)
    return files


def qgc_plan(lat, lon, speeds) -> dict:
    """A QGroundControl plan (the dict of a ``.plan`` file) of one vehicle's way-points:
    home ``(lat[0], lon[0])``, then the items of :func:`write_mavlink`."""
    items = []
    for it in _items(lat, lon, speeds):
        jump = len(items) + 1
        if it[0] == "speed":
            items.append({"autoContinue": True, "command": _MAV_CMD_DO_CHANGE_SPEED, "doJumpId": jump,
                          "frame": _MAV_FRAME_MISSION, "params": [1, it[1], -1, 0, 0, 0, 0], "type": "SimpleItem"})
        else:
            items.append({"AMSLAltAboveTerrain": None, "Altitude": 0, "AltitudeMode": 1, "autoContinue": True,
                          "command": _MAV_CMD_NAV_WAYPOINT, "doJumpId": jump, "frame": _MAV_FRAME_GLOBAL_RELATIVE_ALT,
                          "params": [0, 0, 0, None, it[1], it[2], 0], "type": "SimpleItem"})
    cruise = float(np.mean(speeds)) if len(speeds) else 0.0
    return {"fileType": "Plan", "geoFence": {"circles": [], "polygons": [], "version": 2},
            "groundStation": "QGroundControl",
            "mission": {"cruiseSpeed": cruise, "firmwareType": _MAV_AUTOPILOT_ARDUPILOTMEGA,
                        "globalPlanAltitudeMode": 1, "hoverSpeed": cruise, "items": items,
                        "plannedHomePosition": [float(lat[0]), float(lon[0]), 0],
                        "vehicleType": _MAV_TYPE_SURFACE_BOAT, "version": 2},
            "rallyPoints": {"points": [], "version": 2}, "version": 1}


def write_qgc_plan(plan, folder, *, tolerance: float = 0.5, max_spacing=None, max_turn_deg=None) -> list:
    """Write one QGroundControl ``<vehicle>.plan`` per vehicle into ``folder`` (made if missing):
    the way-points and speeds of :func:`write_mavlink` (:func:`qgc_plan`); needs ``[geo]``.
    ``cruiseSpeed`` (and ``hoverSpeed``) is the mean of the legs' speeds.  Returns the paths."""
    plan = _as_plan(plan)
    _need_geo(plan, "qgc-plan")
    missions = _missions(plan, tolerance, max_spacing, max_turn_deg)
    folder = os.fspath(folder)
    _make_folder(folder)
    files = []
    for v, idx, lat, lon, speeds in missions:
        files.append(write_json(os.path.join(folder, f"{v}.plan"), qgc_plan(lat, lon, speeds)))
    return files


def _make_folder(folder):
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as err:
        raise OSError(f"cannot create the folder {folder!r}: {err.strerror or err}") from None


# -- GPX ---------------------------------------------------------------------------------------
def write_gpx(plan, path, *, start_time=None) -> str:
    """Write a GPX 1.1 file (gpxpy): one track per vehicle (its name), one segment, a point at
    every grid time with latitude, longitude and time (``start_time`` + t, UTC; default start
    the plan's time origin, else the epoch); needs ``[geo]``.  Returns ``path``."""
    import gpxpy.gpx

    plan = _as_plan(plan)
    _need_geo(plan, "gpx")
    start = _dt.datetime.fromtimestamp(0, _dt.timezone.utc) + _dt.timedelta(seconds=_start(plan, start_time))
    gpx = gpxpy.gpx.GPX()
    gpx.creator = "pronto_jax"
    gpx.name = plan.name
    for i, name in enumerate(plan.names):
        lat, lon = plan.latlon(i)
        track = gpxpy.gpx.GPXTrack(name=name)
        seg = gpxpy.gpx.GPXTrackSegment()
        seg.points = [gpxpy.gpx.GPXTrackPoint(float(a), float(b), time=start + _dt.timedelta(seconds=float(t)))
                      for a, b, t in zip(lat, lon, plan.t)]
        track.segments.append(seg)
        gpx.tracks.append(track)
    text = gpx.to_xml(version="1.1")
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    return os.fspath(path)


# -- one entry point ---------------------------------------------------------------------------
def default_path(folder, to) -> str:
    """Where ``to`` goes in plan folder ``folder`` by default (:data:`DEFAULT_NAMES`)."""
    return os.path.join(os.fspath(folder), DEFAULT_NAMES[_format(to)])


def _format(to):
    if to not in FORMATS:
        raise ValueError(f"to: expected one of {', '.join(FORMATS)}, got {to!r}")
    return to


def export(plan, to: str, path=None, *, start_time=None, frame_id: str = "map", storage: str = "sqlite3",
           tolerance: float = 0.5, max_spacing: Optional[float] = None,
           max_turn_deg: Optional[float] = None) -> list:
    """Write ``plan`` (a MissionResult, a :class:`Plan` or a plan folder) in format ``to``
    (:data:`FORMATS`) at ``path``: the bag folder (``ros2-bag``), the folder of the per-vehicle
    files (``mavlink``, ``qgc-plan``) or the file (``gpx``).  ``path`` may be left out for a
    plan folder (then :func:`default_path`).  Returns the paths written.

    ``start_time`` (ros2-bag, gpx): epoch seconds or ISO date-time of t = 0; ``frame_id``,
    ``storage`` (ros2-bag); ``tolerance``, ``max_spacing``, ``max_turn_deg`` (mavlink, qgc-plan):
    :func:`sample_waypoints`.  ``mavlink``, ``qgc-plan`` and ``gpx`` need the mission's
    ``[geo]`` origin: a ValueError naming ``[geo]`` otherwise."""
    to = _format(to)
    if path is None:
        if not isinstance(plan, (str, os.PathLike)):
            raise ValueError("path: needed unless the plan is a plan folder")
        path = default_path(plan, to)
    plan = _as_plan(plan)
    if to in NEEDS_GEO:
        _need_geo(plan, to)
    if to == "ros2-bag":
        return [write_ros2_bag(plan, path, start_time=start_time, frame_id=frame_id, storage=storage)]
    if to == "gpx":
        return [write_gpx(plan, path, start_time=start_time)]
    writer = write_mavlink if to == "mavlink" else write_qgc_plan
    return writer(plan, path, tolerance=tolerance, max_spacing=max_spacing, max_turn_deg=max_turn_deg)
