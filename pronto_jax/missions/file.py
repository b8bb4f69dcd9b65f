"""Mission files in TOML: load, validate, write (docs/mission-files.md).

``load_mission(path)`` and ``loads_mission(text)`` turn a mission file into a
:class:`pronto_jax.missions.Mission`; ``mission_to_toml(mission)`` writes one
back (``save_mission`` to a file).  Nothing is solved or compiled on loading.

Every problem with a file raises :class:`MissionFileError` (a ``ValueError``)
whose message names the file and the key path, e.g.
``example.toml: vehicles[2].start: expected 3 numbers [x, y, psi], got [1, 2]``.
Indices in key paths count from 1, like the ``[[vehicles]]`` blocks of the file
and the formation ``leader``; in Python (``Formation.leader``) they count from 0.

Units: m, s, rad, m/s.  Angles are numbers in radians or strings that are
multiples of π: ``"pi"``, ``"-pi/2"``, ``"3*pi/2"``, ``"0.25*pi"`` (TOML has no π).
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import tomllib
from typing import Any, Optional

import numpy as np

from pronto_jax.ocean.currents import Current
from pronto_jax.vehicles.medusa import MedusaParams
from pronto_jax.missions.spec import (OBJECTIVES, WAYPOINT_LEGS, WAYPOINT_MODES, Formation, Mission, Obstacle, Tuning, Vehicle, Waypoint, check_number, formation_places)
from pronto_jax.missions.spec import COMM_GRAPHS, Communication, Vessel

__all__ = ["MissionFileError", "load_mission", "loads_mission", "mission_to_toml", "save_mission",
           "TABLES", "CURRENT_KINDS", "MODELS"]

#: Top-level tables of a mission file, in the order the writer emits them.
TABLES = ("mission", "geo", "current", "vehicles", "obstacles", "safety", "formation", "communication", "vessels",
          "waypoints", "tuning")
#: Current kinds a file may name, with their keys besides ``kind``.
CURRENT_KINDS = {"none": (), "uniform": ("velocity",), "shear_tanh": ("amplitude",),
                 "grid": ("file", "files", "ensemble_dim", "u", "v", "depth", "time_origin")}
#: Vehicle models a file may name.
MODELS = ("medusa",)

_MISSION_KEYS = ("name", "objective", "T", "T_bounds", "N", "waypoint_mode", "waypoint_legs", "robust")
_VEHICLE_KEYS = ("name", "model", "start", "goal", "start_latlon", "goal_latlon", "params")
_OBSTACLE_KEYS = ("center", "radius", "safety", "velocity", "track", "appear_at")
_GEO_KEYS = ("origin", "land_safety")
_SAFETY_KEYS = ("vehicle_distance",)
_FORMATION_KEYS = ("leader", "offsets", "weight", "tolerance")
_COMMUNICATION_KEYS = ("range_m", "graph", "pairs", "during")
_VESSEL_KEYS = ("name", "track")
_WAYPOINT_KEYS = ("position", "heading", "radius")
_PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(MedusaParams))
_PARAM_VECTORS = {"I_ps_coeffs": 4, "I_sb_coeffs": 4}
_TUNING_FIELDS = tuple(f.name for f in dataclasses.fields(Tuning))
# A tuning field's type in a file follows its default: an int (>= 1), a list of
# positive numbers of the default's length (Q_r), or a number (> 0 for these, else >= 0).
_TUNING_DEFAULTS = {name: getattr(Tuning(), name) for name in _TUNING_FIELDS}
_TUNING_INTS = tuple(f.name for f in dataclasses.fields(Tuning) if f.type in ("int", int))
_TUNING_VECTORS = {n: len(d) for n, d in _TUNING_DEFAULTS.items() if isinstance(d, (tuple, list))}
_TUNING_POSITIVE = ("R_r", "eps_start", "eps_end", "delta_start", "delta_end")


class MissionFileError(ValueError):
    """A mission file that cannot be read or is not a valid mission.

    ``source`` is the file (or ``"<string>"``), ``key`` the key path in the file
    (``"vehicles[2].start"``, 1-based indices; ``""`` when the whole file is at
    fault) and ``detail`` what is wrong.  ``str(err)`` is ``"source: key: detail"``.
    """

    def __init__(self, source: str, key: str, detail: str):
        self.source, self.key, self.detail = str(source), key, detail
        super().__init__(f"{self.source}: {key}: {detail}" if key else f"{self.source}: {detail}")

    def __reduce__(self):
        return type(self), (self.source, self.key, self.detail)


class _Invalid(Exception):
    """Raised inside the reader; turned into MissionFileError with the source."""

    def __init__(self, key: str, detail: str):
        super().__init__(key, detail)
        self.key, self.detail = key, detail


# --------------------------------------------------------------------------- value helpers


def _show(v: Any, limit: int = 60) -> str:
    """A value as it looks in TOML (short), for messages."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = json.dumps(v, ensure_ascii=False)
    elif isinstance(v, float):
        s = repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    elif isinstance(v, int):
        s = str(v)
    elif isinstance(v, list):
        s = "[" + ", ".join(_show(x, limit) for x in v) + "]"
    elif isinstance(v, dict):
        s = "a table {" + ", ".join(v) + "}"
    elif hasattr(v, "isoformat"):
        s = f"the date/time {v.isoformat()}"
    else:
        s = repr(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _idx(key: str, i: int) -> str:
    """Key path of the i-th (0-based) element, written 1-based."""
    return f"{key}[{i + 1}]"


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(v, key, *, positive=False, nonnegative=False) -> float:
    """The number ``v`` at key path ``key``: :func:`pronto_jax.missions.spec.check_number`, the
    package's one number check, with the file's messages (TOML-style values, the key path).

    Like every reader here it takes the file's value first, then its key path."""
    return check_number(key, v, positive=positive, nonnegative=nonnegative, show=_show, error=_Invalid)


def _integer(v, key, minimum) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Invalid(key, f"expected an integer >= {minimum}, got {_show(v)}")
    if v < minimum:
        raise _Invalid(key, f"expected an integer >= {minimum}, got {v}")
    return v


def _string(v, key) -> str:
    if not isinstance(v, str):
        raise _Invalid(key, f"expected a string, got {_show(v)}")
    return v


_PI_RE = re.compile(r"^\s*([+-]?)\s*(?:(\d+(?:\.\d*)?|\.\d+)\s*\*\s*)?pi\s*(?:/\s*(\d+(?:\.\d*)?|\.\d+))?\s*$")
_PI_DENOMINATORS = (1, 2, 3, 4, 6, 8, 12)


def _angle(v, key) -> float:
    """An angle in rad: a number, or a string "[-][k*]pi[/m]"."""
    if isinstance(v, str):
        m = _PI_RE.match(v)
        if m is None:
            raise _Invalid(key, f'expected an angle in rad: a number or a multiple of pi such as "pi/2" '
                                f'or "-3*pi/4", got {_show(v)}')
        k = float(m.group(2)) if m.group(2) else 1.0
        if m.group(1) == "-":
            k = -k
        den = float(m.group(3)) if m.group(3) else 1.0
        if den == 0:
            raise _Invalid(key, f"division by zero in {_show(v)}")
        return (k * math.pi) / den
    if not _is_number(v):
        raise _Invalid(key, f'expected an angle in rad: a number or a multiple of pi such as "pi/2", got {_show(v)}')
    return _number(v, key)


def _vector(v, key, labels, *, angle_at=None) -> tuple:
    """A list of len(labels) numbers (element ``angle_at`` may be a pi string)."""
    form = f"{len(labels)} numbers [{', '.join(labels)}]"
    if not isinstance(v, list) or len(v) != len(labels):
        raise _Invalid(key, f"expected {form}, got {_show(v)}")
    out = []
    for i, x in enumerate(v):
        if i == angle_at:
            out.append(_angle(x, _idx(key, i)))
        elif not _is_number(x):
            raise _Invalid(key, f"expected {form}, got {_show(v)}")
        else:
            out.append(_number(x, _idx(key, i)))
    return tuple(out)


def _table(v, key, allowed, *, what=None) -> dict:
    """Check ``v`` is a table whose keys are all in ``allowed``."""
    what = what or f"[{key}]"
    if not isinstance(v, dict):
        raise _Invalid(key, f"expected a table {what}, got {_show(v)}")
    for k in v:
        if k not in allowed:
            near = difflib.get_close_matches(k, allowed, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise _Invalid(f"{key}.{k}", f"unknown key (allowed in {what}: {', '.join(allowed)}){hint}")
    return v


def _required(t: dict, key: str, name: str, why: str):
    if name not in t:
        raise _Invalid(f"{key}.{name}", f"missing: {why}")
    return t[name]


def _array_of_tables(doc, name) -> list:
    v = doc.get(name, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise _Invalid(name, f"expected an array of tables [[{name}]], got {_show(v)}")
    return v


# --------------------------------------------------------------------------- reading


def _read_mission(doc: dict, default_name: str, base_dir: Optional[str] = None) -> Mission:
    for k, v in doc.items():
        if k not in TABLES:
            near = difflib.get_close_matches(k, TABLES, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            kind = "table" if isinstance(v, (dict, list)) else "key"
            raise _Invalid(k, f"unknown top-level {kind} (allowed tables: {', '.join(TABLES)}){hint}")

    # [mission]
    if "mission" not in doc:
        raise _Invalid("mission", "missing: the file needs a [mission] table with objective (and T or T_bounds)")
    mt = _table(doc["mission"], "mission", _MISSION_KEYS)
    name = _string(mt["name"], "mission.name") if "name" in mt else default_name
    objective = _string(_required(mt, "mission", "objective", 'objective = "energy" or "time"'), "mission.objective")
    if objective not in OBJECTIVES:
        raise _Invalid("mission.objective", f"expected {' or '.join(json.dumps(o) for o in OBJECTIVES)}, "
                                            f"got {_show(objective)}")
    T = _number(mt["T"], "mission.T", positive=True) if "T" in mt else None
    T_bounds = None
    if "T_bounds" in mt:
        T_bounds = _vector(mt["T_bounds"], "mission.T_bounds", ("lo", "hi"))
        if not 0 < T_bounds[0] < T_bounds[1]:
            raise _Invalid("mission.T_bounds", f"expected 0 < lo < hi (s), got {_show(mt['T_bounds'])}")
    if objective == "energy" and T is None:
        raise _Invalid("mission.T", "missing: an energy mission needs the final time T (s)")
    if objective == "time" and T_bounds is None:
        raise _Invalid("mission.T_bounds", "missing: a time mission needs T_bounds = [lo, hi] (s)")
    N = _integer(mt["N"], "mission.N", 2) if "N" in mt else 500
    waypoint_mode = _string(mt.get("waypoint_mode", "route"), "mission.waypoint_mode")
    if waypoint_mode not in WAYPOINT_MODES:
        raise _Invalid("mission.waypoint_mode", f"expected {' or '.join(json.dumps(o) for o in WAYPOINT_MODES)}, "
                                                f"got {_show(waypoint_mode)}")
    waypoint_legs = _string(mt.get("waypoint_legs", "free"), "mission.waypoint_legs")
    if waypoint_legs not in WAYPOINT_LEGS:
        raise _Invalid("mission.waypoint_legs", f"expected {' or '.join(json.dumps(o) for o in WAYPOINT_LEGS)}, "
                                                f"got {_show(waypoint_legs)}")

    geo = _read_geo(doc.get("geo"))
    current = _read_current(doc.get("current"), base_dir=base_dir, geo=geo)

    # [[vehicles]]
    vt = _array_of_tables(doc, "vehicles")
    if not vt:
        raise _Invalid("vehicles", "the file has no [[vehicles]]; a mission needs at least one vehicle")

    # [[waypoints]] (read before the vehicles: goals may default to the last way-point)
    waypoints = []
    for j, w in enumerate(_array_of_tables(doc, "waypoints")):
        key = _idx("waypoints", j)
        _table(w, key, _WAYPOINT_KEYS, what="[[waypoints]]")
        pos = _vector(_required(w, key, "position", "position = [x, y] (m)"), f"{key}.position", ("x", "y"))
        heading = _angle(w["heading"], f"{key}.heading") if "heading" in w else None
        radius = _number(w.get("radius", 1.0), f"{key}.radius", positive=True)
        waypoints.append(Waypoint(pos, heading, radius))

    formation = _read_formation(doc.get("formation"), len(vt))

    vehicles, goal_given = [], []
    for i, v in enumerate(vt):
        key = _idx("vehicles", i)
        _table(v, key, _VEHICLE_KEYS, what="[[vehicles]]")
        model = _string(v.get("model", "medusa"), f"{key}.model")
        if model not in MODELS:
            raise _Invalid(f"{key}.model", f"unknown model {_show(model)} (known: {', '.join(MODELS)})")
        vname = _string(v["name"], f"{key}.name") if "name" in v else ""
        start = _pose(v, key, "start", geo)
        if start is None:
            start = _vector(_required(v, key, "start", "start = [x, y, psi] (m, m, rad)"),
                            f"{key}.start", ("x", "y", "psi"), angle_at=2)
        goal = _pose(v, key, "goal", geo)
        if goal is not None:
            pass
        elif "goal" in v:
            goal = _vector(v["goal"], f"{key}.goal", ("x", "y", "psi"), angle_at=2)
        elif waypoints:
            goal = None  # filled in below: the vehicle's place at the last way-point
        else:
            raise _Invalid(f"{key}.goal", "missing: goal = [x, y, psi] (m, m, rad)")
        params = _read_params(v.get("params", {}), f"{key}.params")
        vehicles.append([start, goal, params, vname])
        goal_given.append(goal is not None)

    if waypoints and len(vehicles) > 1 and formation is None:
        raise _Invalid("waypoints", f"{len(vehicles)} vehicles but no [formation]: way-points are for the leader "
                                    "(or a single vehicle); a [formation] places the others")
    if waypoints:
        lead = formation.leader if formation is not None else 0
        prev = waypoints[-2].position if len(waypoints) > 1 else vehicles[lead][0][:2]
        last = _places(waypoints[-1], formation, len(vehicles), prev)
        for i, v in enumerate(vehicles):
            if v[1] is None:
                v[1] = last[i]

    obstacles = []
    for j, o in enumerate(_array_of_tables(doc, "obstacles")):
        key = _idx("obstacles", j)
        _table(o, key, _OBSTACLE_KEYS, what="[[obstacles]]")
        track = _read_track(o, key)
        center = None if track is not None and "center" not in o else \
            _vector(_required(o, key, "center", "center = [x, y] (m)"), f"{key}.center", ("x", "y"))
        radius = _number(_required(o, key, "radius", "radius (m)"), f"{key}.radius", positive=True)
        safety = _number(o.get("safety", 0.0), f"{key}.safety", nonnegative=True)
        velocity = _vector(o["velocity"], f"{key}.velocity", ("vx", "vy")) if "velocity" in o else (0.0, 0.0)
        if track is not None and "velocity" in o:
            raise _Invalid(f"{key}.velocity", "give a velocity or a track, not both")
        if track is not None and center is not None:
            raise _Invalid(f"{key}.center", "a tracked obstacle takes its centre from the track; drop center")
        appear_at = _number(o["appear_at"], f"{key}.appear_at", nonnegative=True) if "appear_at" in o else None
        obstacles.append(Obstacle(center, radius, safety, velocity=velocity, track=track,
                                  appear_at=appear_at))

    vehicle_distance = None
    if "safety" in doc:
        st = _table(doc["safety"], "safety", _SAFETY_KEYS)
        if "vehicle_distance" in st:
            vehicle_distance = _number(st["vehicle_distance"], "safety.vehicle_distance", positive=True)

    tuning = _read_tuning(doc.get("tuning", {}))
    communication = _read_communication(doc, len(vehicles))

    _check_geometry(vehicles, goal_given, obstacles, waypoints, vehicle_distance, formation)
    if waypoints and formation is not None and waypoint_mode == "route":
        _check_route_start(vehicles, formation)

    ensemble = getattr(current.field, "ensemble", None) if current.kind == "grid" else None
    robust = None
    if "robust" in mt:
        from pronto_jax.missions.spec import ROBUST_MODES
        robust = _string(mt["robust"], "mission.robust")
        if robust not in ROBUST_MODES:
            raise _Invalid("mission.robust", f"expected {' or '.join(json.dumps(o) for o in ROBUST_MODES)}, "
                                             f"got {_show(robust)}")
        if ensemble is None:
            raise _Invalid("mission.robust", "a robust plan needs a forecast ensemble: [current] kind = \"grid\" "
                                             "with files = [...] (one member each) or a file with a member dimension")
        if objective != "energy":
            raise _Invalid("mission.robust", f"a robust plan is a minimum-energy plan at T, not {_show(objective)}")
    return Mission(vehicles=tuple(Vehicle(s, g, p, name=n) for s, g, p, n in vehicles),
                   objective=objective, T=T, T_bounds=T_bounds, N=N, current=current,
                   obstacles=tuple(obstacles), vehicle_distance=vehicle_distance, formation=formation,
                   waypoints=tuple(waypoints), tuning=tuning, name=name, geo=geo,
                   waypoint_mode=waypoint_mode, waypoint_legs=waypoint_legs, communication=communication,
                   ensemble=ensemble.currents() if ensemble is not None else (), robust=robust)


def _read_geo(gt):
    """``[geo]``: origin = [lat, lon] (deg), land_safety (m, default 5)."""
    if gt is None:
        return None
    from pronto_jax.ocean.geo import DEFAULT_LAND_SAFETY, Geo

    _table(gt, "geo", _GEO_KEYS)
    origin = None
    if "origin" in gt:
        origin = _vector(gt["origin"], "geo.origin", ("lat", "lon"))
        if not -89.0 <= origin[0] <= 89.0:
            raise _Invalid("geo.origin[1]", f"latitude {origin[0]:g} deg outside [-89, 89]")
        if not -180.0 <= origin[1] <= 360.0:
            raise _Invalid("geo.origin[2]", f"longitude {origin[1]:g} deg outside [-180, 360]")
    land_safety = _number(gt.get("land_safety", DEFAULT_LAND_SAFETY), "geo.land_safety", nonnegative=True)
    return Geo(origin, land_safety)


def _pose(v, key, what, geo):
    """``start_latlon`` / ``goal_latlon = [lat, lon, psi]`` as (x, y, psi) in the local frame, or None."""
    name = f"{what}_latlon"
    if name not in v:
        return None
    if what in v:
        raise _Invalid(f"{key}.{name}", f"give {what} or {name}, not both")
    if geo is None or geo.origin is None:
        raise _Invalid(f"{key}.{name}", "needs [geo] origin = [lat, lon] (the local frame's origin)")
    lat, lon, psi = _vector(v[name], f"{key}.{name}", ("lat", "lon", "psi"), angle_at=2)
    if not -90.0 <= lat <= 90.0 or not -180.0 <= lon <= 360.0:
        raise _Invalid(f"{key}.{name}", f"({lat:g}, {lon:g}) is not a latitude-longitude in degrees")
    x, y = geo.to_local(lat, lon)
    return float(x), float(y), psi


def _read_track(o, key):
    """``track = [[t, x, y], ...]`` of a moving obstacle (times increasing), or None."""
    if "track" not in o:
        return None
    raw = o["track"]
    if not isinstance(raw, list) or len(raw) < 2:
        raise _Invalid(f"{key}.track", f"expected at least 2 points [[t, x, y], ...], got {_show(raw)}")
    pts = tuple(_vector(q, _idx(f"{key}.track", k), ("t", "x", "y")) for k, q in enumerate(raw))
    for k in range(1, len(pts)):
        if pts[k][0] <= pts[k - 1][0]:
            raise _Invalid(_idx(f"{key}.track", k), f"the times must increase (t = {pts[k][0]:g} s after "
                                                    f"{pts[k - 1][0]:g} s)")
    return pts


def _read_grid_current(ct, base_dir, geo) -> Current:
    """``[current] kind = "grid"``: a gridded current from a NetCDF or NPZ file, or a forecast
    ensemble (``files = [...]``, one member each, or one file with a member dimension): then the
    ensemble mean, its field carrying the :class:`~pronto_jax.ocean.ensemble.Ensemble`."""
    from pronto_jax.ocean import fields as ocean

    def where(name):
        return name if os.path.isabs(name) or base_dir is None else os.path.join(base_dir, name)

    kw = {k: _string(ct[k], f"current.{k}") for k in ("u", "v", "time_origin") if k in ct}
    if "depth" in ct:
        kw["depth"] = _number(ct["depth"], "current.depth", nonnegative=True)
    if "files" in ct or "ensemble_dim" in ct:
        return _read_ensemble(ct, where, kw, geo)
    name = _string(_required(ct, "current", "file", 'file = "currents.nc" (NetCDF or NPZ, relative to the '
                                                    'mission file), or files = [...] (an ensemble)'), "current.file")
    path = where(name)
    from pronto_jax.ocean import ensemble as ens
    try:
        if os.path.isfile(path) and ens.member_dim_of(path) is not None:  # one file of an ensemble
            return _read_ensemble(ct, where, kw, geo)
    except ocean.FieldFileError as err:
        raise _Invalid("current.file", str(err)) from None
    try:
        field = ocean.load_field(path, geo=geo, **kw)
    except ocean.FieldFileError as err:
        raise _Invalid("current.file", str(err)) from None
    field.file_keys = dict(file=os.path.abspath(path), **kw)
    return field.current()


def _read_ensemble(ct, where, kw, geo) -> Current:
    """A forecast ensemble of ``[current]``: ``files = [...]`` or ``file`` with a member dimension
    (``ensemble_dim``, default the first of ``member``, ``realization``, ``number``)."""
    from pronto_jax.ocean import ensemble as ens
    from pronto_jax.ocean import fields as ocean

    if "files" in ct and "file" in ct:
        raise _Invalid("current.files", "give file (one file, with a member dimension) or files (one member "
                                        "each), not both")
    if "files" in ct:
        raw = ct["files"]
        if not isinstance(raw, list) or len(raw) < 2:
            raise _Invalid("current.files", f"expected a list of at least 2 member files, got {_show(raw)}")
        names = [_string(f, _idx("current.files", i)) for i, f in enumerate(raw)]
        src, key = [where(n) for n in names], "current.files"
    else:
        name = _string(_required(ct, "current", "file", 'file = "ensemble.nc" (with a member dimension)'),
                       "current.file")
        src, key = where(name), "current.file"
    dim = _string(ct["ensemble_dim"], "current.ensemble_dim") if "ensemble_dim" in ct else None
    try:
        e = ens.load_ensemble(src, ensemble_dim=dim, geo=geo, **kw)
    except ocean.FieldFileError as err:
        raise _Invalid(key, str(err)) from None
    keys = dict(files=[os.path.abspath(p) for p in src]) if isinstance(src, list) else dict(file=os.path.abspath(src))
    if dim is not None:
        keys["ensemble_dim"] = dim
    e.file_keys = dict(keys, **kw)
    field = e.mean
    field.ensemble = e
    return field.current()


def _read_current(ct, *, base_dir=None, geo=None) -> Current:
    if ct is None:
        return Current.none()
    _table(ct, "current", ("kind", "velocity", "amplitude") + CURRENT_KINDS["grid"])
    kind = _string(_required(ct, "current", "kind", f"kind = one of {', '.join(map(json.dumps, CURRENT_KINDS))}"),
                   "current.kind")
    if kind not in CURRENT_KINDS:
        extra = " (a custom current field needs Python: Current.custom)" if kind == "custom" else ""
        raise _Invalid("current.kind", f"unknown current kind {_show(kind)} "
                                       f"(expected one of {', '.join(map(json.dumps, CURRENT_KINDS))}){extra}")
    allowed = ("kind",) + CURRENT_KINDS[kind]
    for k in ct:
        if k not in allowed:
            raise _Invalid(f"current.{k}", f"not a key of a {_show(kind)} current (allowed: {', '.join(allowed)})")
    if kind == "grid":
        return _read_grid_current(ct, base_dir, geo)
    if kind == "uniform":
        vx, vy = _vector(_required(ct, "current", "velocity", "velocity = [vx, vy] (m/s) of a uniform current"),
                         "current.velocity", ("vx", "vy"))
        return Current.uniform(vx, vy)
    if kind == "shear_tanh":
        a = _number(_required(ct, "current", "amplitude", "amplitude (m/s) of V_c = (a tanh y, 0)"),
                    "current.amplitude")
        return Current.shear_tanh(a)
    return Current.none()


def _read_params(pt, key) -> MedusaParams:
    _table(pt, key, _PARAM_FIELDS, what="[vehicles.params] (MedusaParams fields)")
    overrides = {}
    for name, v in pt.items():
        if name in _PARAM_VECTORS:
            labels = ("n^3", "n^2", "n", "1")
            overrides[name] = _vector(v, f"{key}.{name}", labels)
        else:
            overrides[name] = _number(v, f"{key}.{name}")
    try:
        return MedusaParams.create(**overrides)
    except (ValueError, TypeError) as err:
        msg = str(err).removeprefix("MedusaParams: ")
        named = [n for n in re.findall(r"'(\w+)'", msg) + re.findall(r"\b\w+\b", msg) if n in overrides]
        raise _Invalid(f"{key}.{named[0]}" if named else key, msg) from None


def _read_communication(doc, n_vehicles) -> Optional[Communication]:
    """``[communication]`` (range_m; graph "connected", "pairs" or "vessels", by default "pairs"
    with ``pairs``, "vessels" with ``[[vessels]]``, else "connected"; ``pairs = [[1, 2], ...]``,
    vehicles numbered from 1; ``during = [t0, t1]``) and ``[[vessels]]`` (name, track)."""
    vessels = []
    for j, v in enumerate(_array_of_tables(doc, "vessels")):
        key = _idx("vessels", j)
        _table(v, key, _VESSEL_KEYS, what="[[vessels]]")
        track = _read_track(v, key)
        if track is None:
            raise _Invalid(f"{key}.track", "missing: track = [[t, x, y], ...] (s, m, m), at least 2 points")
        vessels.append(Vessel(track, _string(v["name"], f"{key}.name") if "name" in v else ""))
    if "communication" not in doc:
        if vessels:
            raise _Invalid("vessels", "[[vessels]] without a [communication] table (range_m, graph = \"vessels\")")
        return None
    ct = _table(doc["communication"], "communication", _COMMUNICATION_KEYS)
    R = _number(_required(ct, "communication", "range_m", "range_m = the communication range (m)"),
                "communication.range_m", positive=True)
    default = "pairs" if "pairs" in ct else "vessels" if vessels else "connected"
    graph = _string(ct.get("graph", default), "communication.graph")
    if graph not in COMM_GRAPHS:
        raise _Invalid("communication.graph", f"expected {' or '.join(json.dumps(g) for g in COMM_GRAPHS)}, "
                                              f"got {_show(graph)}")
    pairs = []
    if "pairs" in ct:
        raw = ct["pairs"]
        if graph != "pairs":
            raise _Invalid("communication.pairs", f'only graph = "pairs" takes pairs (graph is {json.dumps(graph)})')
        if not isinstance(raw, list) or not raw:
            raise _Invalid("communication.pairs", f"expected a list of [i, j] vehicle numbers, got {_show(raw)}")
        for k, q in enumerate(raw):
            key = _idx("communication.pairs", k)
            if not isinstance(q, list) or len(q) != 2:
                raise _Invalid(key, f"expected [i, j], two vehicle numbers (1 = the first), got {_show(q)}")
            i, j = (_integer(v, key, 1) for v in q)
            if max(i, j) > n_vehicles:
                raise _Invalid(key, f"vehicle {max(i, j)} does not exist: the file has {n_vehicles} [[vehicles]]")
            if i == j:
                raise _Invalid(key, f"a vehicle is not linked to itself, got {_show(q)}")
            pairs.append((i - 1, j - 1))
    elif graph == "pairs":
        raise _Invalid("communication.pairs", 'missing: graph = "pairs" needs pairs = [[i, j], ...]')
    if graph == "vessels" and not vessels:
        raise _Invalid("vessels", 'graph = "vessels" needs at least one [[vessels]] with a track')
    if vessels and graph != "vessels":
        raise _Invalid("vessels", f'[[vessels]] are for graph = "vessels" (graph is {json.dumps(graph)})')
    during = None
    if "during" in ct:
        during = _vector(ct["during"], "communication.during", ("t0", "t1"))
        if not 0 <= during[0] < during[1]:
            raise _Invalid("communication.during", f"expected 0 <= t0 < t1 (s), got {_show(ct['during'])}")
    return Communication(R, graph, pairs=tuple(pairs), vessels=tuple(vessels), during=during)


def _read_formation(ft, n_vehicles) -> Optional[Formation]:
    if ft is None:
        return None
    _table(ft, "formation", _FORMATION_KEYS)
    leader = _integer(_required(ft, "formation", "leader", "leader = the leader's vehicle number (1 = first)"),
                      "formation.leader", 1)
    if leader > n_vehicles:
        raise _Invalid("formation.leader", f"vehicle {leader} does not exist: the file has {n_vehicles} "
                                           f"[[vehicles]] (numbered from 1)")
    raw = _required(ft, "formation", "offsets", "offsets = [[xb, yb], ...], one per vehicle (m, leader body frame)")
    if not isinstance(raw, list):
        raise _Invalid("formation.offsets", f"expected a list of [xb, yb], one per vehicle, got {_show(raw)}")
    if len(raw) > n_vehicles:
        raise _Invalid("formation.offsets", f"{len(raw)} offsets but only {n_vehicles} [[vehicles]]: "
                                            f"offsets[{n_vehicles + 1}] and on are for vehicles that do not exist")
    if len(raw) < n_vehicles:
        raise _Invalid("formation.offsets", f"{len(raw)} offsets for {n_vehicles} [[vehicles]]: the offset of "
                                            f"vehicles[{len(raw) + 1}] is missing (one [xb, yb] per vehicle, "
                                            "the leader's [0, 0])")
    offsets = tuple(_vector(o, _idx("formation.offsets", i), ("xb", "yb")) for i, o in enumerate(raw))
    if offsets[leader - 1] != (0.0, 0.0):
        raise _Invalid(_idx("formation.offsets", leader - 1),
                       f"the leader's (vehicles[{leader}]) offset must be [0, 0], got {_show(raw[leader - 1])}")
    weight = _number(ft.get("weight", 1.0), "formation.weight", nonnegative=True)
    tolerance = _number(ft.get("tolerance", 1.0), "formation.tolerance", positive=True)
    return Formation(leader - 1, offsets, weight, tolerance)


def _read_tuning(tt) -> Tuning:
    _table(tt, "tuning", _TUNING_FIELDS)
    values = {}
    for name, v in tt.items():
        key = f"tuning.{name}"
        if name in _TUNING_INTS:
            values[name] = _integer(v, key, 1)
        elif name in _TUNING_VECTORS:
            vec = _vector(v, key, tuple(f"q{i + 1}" for i in range(_TUNING_VECTORS[name])))
            for i, q in enumerate(vec):
                if q <= 0:
                    raise _Invalid(_idx(key, i), f"expected a number > 0, got {_show(v[i])}")
            values[name] = vec
        else:
            values[name] = _number(v, key, positive=name in _TUNING_POSITIVE,
                                   nonnegative=name not in _TUNING_POSITIVE)
    return Tuning(**values)


def _places(wp: Waypoint, formation: Optional[Formation], n_vehicles, prev) -> list:
    """Every vehicle's pose when the leader is at way-point ``wp`` (as ``waypoints.leg_goals``; without
    a heading, the direction from ``prev``, the point before it)."""
    xw, yw = wp.position
    psi = wp.heading
    if psi is None:
        psi = math.atan2(yw - prev[1], xw - prev[0]) if math.hypot(xw - prev[0], yw - prev[1]) > 1e-9 else 0.0
    if formation is None:
        return [(xw, yw, psi)] * n_vehicles
    return [(float(x), float(y), psi) for x, y in formation_places((xw, yw, psi), formation.offsets)]


def _check_geometry(vehicles, goal_given, obstacles, waypoints, vehicle_distance, formation):
    """The Mission constructor's geometry checks, with 1-based key paths, and a few more."""
    for i, (start, goal, _, _) in enumerate(vehicles):
        for what, pose in (("start", start), ("goal", goal)):
            key = f"{_idx('vehicles', i)}.{what}"
            if what == "goal" and not goal_given[i]:
                key += " (default: its place at the last way-point)"
            for j, o in enumerate(obstacles):
                if o.moving:  # checked where it is at the time (Mission)
                    continue
                d = math.hypot(pose[0] - o.center[0], pose[1] - o.center[1])
                if d < o.clearance_radius:
                    raise _Invalid(key, f"({pose[0]:g}, {pose[1]:g}) is inside {_idx('obstacles', j)} "
                                        f"(center ({o.center[0]:g}, {o.center[1]:g}), radius + safety "
                                        f"{o.clearance_radius:g} m; distance {d:g} m)")
    for k, w in enumerate(waypoints):
        for j, o in enumerate(obstacles):
            if o.moving:
                continue
            d = math.hypot(w.position[0] - o.center[0], w.position[1] - o.center[1])
            if d < o.clearance_radius:
                raise _Invalid(f"{_idx('waypoints', k)}.position",
                               f"({w.position[0]:g}, {w.position[1]:g}) is inside {_idx('obstacles', j)} "
                               f"(center ({o.center[0]:g}, {o.center[1]:g}), radius + safety "
                               f"{o.clearance_radius:g} m; distance {d:g} m)")
    if vehicle_distance is None:
        return
    whats = ("start",) if waypoints else ("start", "goal")  # with way-points the goals are replaced
    for what in whats:
        col = 0 if what == "start" else 1
        for i in range(len(vehicles)):
            for j in range(i):
                a, b = vehicles[i][col], vehicles[j][col]
                d = math.hypot(a[0] - b[0], a[1] - b[1])
                if d < vehicle_distance:
                    raise _Invalid(f"{_idx('vehicles', i)}.{what}",
                                   f"{d:g} m from {_idx('vehicles', j)}.{what}, closer than "
                                   f"safety.vehicle_distance = {vehicle_distance:g} m")
    if formation is not None:
        offs = formation.offsets
        for i in range(len(offs)):
            for j in range(i):
                d = math.hypot(offs[i][0] - offs[j][0], offs[i][1] - offs[j][1])
                if d < vehicle_distance:
                    raise _Invalid(_idx("formation.offsets", i),
                                   f"the places of vehicles[{j + 1}] and vehicles[{i + 1}] are {d:g} m apart, "
                                   f"closer than safety.vehicle_distance = {vehicle_distance:g} m")


def _check_route_start(vehicles, formation):
    """A route holds the formation from t = 0: every follower starts within tolerance of its place."""
    lead = vehicles[formation.leader][0]
    places = formation_places(lead, formation.offsets)
    for i, v in enumerate(vehicles):
        d = math.hypot(v[0][0] - places[i, 0], v[0][1] - places[i, 1])
        if i != formation.leader and d > formation.tolerance:
            raise _Invalid(f"{_idx('vehicles', i)}.start",
                           f"({v[0][0]:g}, {v[0][1]:g}) is {d:.3g} m from its formation place "
                           f"({places[i, 0]:g}, {places[i, 1]:g}), more than formation.tolerance = "
                           f"{formation.tolerance:g} m: a way-point route holds the formation from the start "
                           '(or set mission.waypoint_mode = "legs")')


_TOML_POS = re.compile(r"^(.*?)\s*\(at line (\d+), column (\d+)\)\s*$", re.S)


def loads_mission(text: str, source: str = "<string>", *, default_name: str = "mission",
                  base_dir: Optional[str] = None) -> Mission:
    """The Mission described by the TOML ``text``; errors name ``source``.

    ``default_name`` is the mission's name when ``[mission]`` has no ``name``.
    Raises :class:`MissionFileError`.
    """
    source = str(source)
    if not isinstance(text, str):
        raise MissionFileError(source, "", f"expected TOML text (a str), got {type(text).__name__}")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        m = _TOML_POS.match(str(err))
        if m:
            raise MissionFileError(source, "", f"line {m.group(2)}, column {m.group(3)}: invalid TOML: "
                                               f"{m.group(1)}") from None
        raise MissionFileError(source, "", f"invalid TOML: {err}") from None
    try:
        if base_dir is None and source != "<string>":
            base_dir = os.path.dirname(os.path.abspath(source))  # data files are relative to the mission file
        return _read_mission(doc, default_name, base_dir)
    except _Invalid as err:
        raise MissionFileError(source, err.key, err.detail) from None
    except ValueError as err:  # a check of missions.spec that the reader does not repeat
        raise MissionFileError(source, "", str(err)) from None


def load_mission(path) -> Mission:
    """The Mission of the TOML file ``path`` (str or os.PathLike).

    Without ``[mission] name`` the mission is named after the file (its stem).
    Raises :class:`MissionFileError` naming ``path`` for a file that is missing,
    a directory, unreadable, not UTF-8, or not a valid mission.
    """
    try:
        source = os.fspath(path)
    except TypeError:
        raise MissionFileError(repr(path), "", f"expected a file path, got {type(path).__name__}") from None
    if isinstance(source, bytes):
        source = os.fsdecode(source)
    try:
        with open(source, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise MissionFileError(source, "", "no such file") from None
    except IsADirectoryError:
        raise MissionFileError(source, "", "is a directory, not a mission file") from None
    except PermissionError:
        raise MissionFileError(source, "", "cannot read the file (permission denied)") from None
    except OSError as err:
        raise MissionFileError(source, "", f"cannot read the file ({err.strerror or err})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MissionFileError(source, "", f"not UTF-8 text (byte {err.start}); TOML files are UTF-8") from None
    stem = os.path.splitext(os.path.basename(source))[0] or "mission"
    return loads_mission(text, source, default_name=stem)


# --------------------------------------------------------------------------- writing


def _fmt_float(x) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"not finite: {x}")
    return repr(x)


def _fmt_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _fmt_angle(x) -> str:
    """An angle: an exact multiple k π / m (small m) as a string "k*pi/m", else the float."""
    x = float(x)
    if x != 0.0 and math.isfinite(x):
        for den in _PI_DENOMINATORS:
            for num in range(-8 * den, 8 * den + 1):
                if num == 0 or math.gcd(num, den) != 1:
                    continue
                if (float(num) * math.pi) / float(den) == x:
                    head = {1: "pi", -1: "-pi"}.get(num, f"{num}*pi")
                    return _fmt_str(head if den == 1 else f"{head}/{den}")
    return _fmt_float(x)


def _fmt_vec(v, angle_at=None) -> str:
    return "[" + ", ".join(_fmt_angle(x) if i == angle_at else _fmt_float(x) for i, x in enumerate(v)) + "]"


def _floats(v):
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else tuple(float(x) for x in a.reshape(-1))


def mission_to_toml(mission: Mission) -> str:
    """The mission as TOML text that :func:`loads_mission` reads back into an equal Mission.

    Vehicle params and tuning are written only where they differ from the
    defaults.  Raises :class:`MissionFileError` (source ``"mission_to_toml"``)
    for what the format cannot hold: a custom current, batched parameters, or
    anything the loader would reject (such as a non-zero leader offset).
    """
    src = "mission_to_toml"
    if not isinstance(mission, Mission):
        raise MissionFileError(src, "", f"expected a Mission, got {type(mission).__name__}")
    L = ["# pronto_jax mission file (docs/mission-files.md): m, s, rad, m/s", "", "[mission]",
         f"name = {_fmt_str(mission.name)}", f"objective = {_fmt_str(mission.objective)}"]
    if mission.T is not None:
        L.append(f"T = {_fmt_float(mission.T)}")
    if mission.T_bounds is not None:
        L.append(f"T_bounds = {_fmt_vec(mission.T_bounds)}")
    L.append(f"N = {int(mission.N)}")
    if mission.waypoint_mode != "route":
        L.append(f"waypoint_mode = {_fmt_str(mission.waypoint_mode)}")
    if mission.waypoint_legs != "free":
        L.append(f"waypoint_legs = {_fmt_str(mission.waypoint_legs)}")
    if mission.robust is not None:
        L.append(f"robust = {_fmt_str(mission.robust)}")

    geo = mission.geo
    if geo is not None:
        L += ["", "[geo]"]
        if geo.origin is not None:
            L.append(f"origin = {_fmt_vec(geo.origin)}")
        L.append(f"land_safety = {_fmt_float(geo.land_safety)}")

    cur = mission.current
    if cur.kind not in CURRENT_KINDS:
        raise MissionFileError(src, "current", f"a {cur.kind!r} current cannot be written to a mission file "
                                               f"(kinds: {', '.join(CURRENT_KINDS)})")
    if cur.kind == "grid":
        keys = getattr(cur.field, "file_keys", None) or dict(file=os.path.abspath(cur.field.source))
        L += ["", "[current]", 'kind = "grid"']
        L += [f"{k} = " + (_fmt_float(v) if k == 'depth' else "[" + ", ".join(map(_fmt_str, v)) + "]"
                           if isinstance(v, (list, tuple)) else _fmt_str(v)) for k, v in keys.items()]
    elif cur.kind != "none":
        L += ["", "[current]", f"kind = {_fmt_str(cur.kind)}"]
        if cur.kind == "uniform":
            L.append(f"velocity = {_fmt_vec(_floats(cur.params))}")
        else:
            L.append(f"amplitude = {_fmt_float(_floats(cur.params))}")

    defaults = MedusaParams()
    for i, v in enumerate(mission.vehicles):
        L += ["", "[[vehicles]]"]
        if v.name:
            L.append(f"name = {_fmt_str(v.name)}")
        L += ['model = "medusa"', f"start = {_fmt_vec(v.start, 2)}", f"goal = {_fmt_vec(v.goal, 2)}"]
        changed = []
        for name in _PARAM_FIELDS:
            try:
                val = _floats(getattr(v.params, name))
            except (TypeError, ValueError):
                raise MissionFileError(src, f"{_idx('vehicles', i)}.params.{name}", "not numeric") from None
            if isinstance(val, tuple) != (name in _PARAM_VECTORS):
                raise MissionFileError(src, f"{_idx('vehicles', i)}.params.{name}",
                                       "batched (array) parameters cannot be written to a mission file")
            if val != _floats(getattr(defaults, name)):
                changed.append(f"{name} = {_fmt_vec(val) if isinstance(val, tuple) else _fmt_float(val)}")
        if changed:
            L += ["", "[vehicles.params]"] + changed

    for o in mission.obstacles:
        L += ["", "[[obstacles]]"]
        if o.track is not None:
            L.append("track = [" + ", ".join(_fmt_vec(q) for q in o.track) + "]")
        else:
            L.append(f"center = {_fmt_vec(o.center)}")
        L += [f"radius = {_fmt_float(o.radius)}", f"safety = {_fmt_float(o.safety)}"]
        if o.velocity != (0.0, 0.0):
            L.append(f"velocity = {_fmt_vec(o.velocity)}")
        if o.appear_at is not None:
            L.append(f"appear_at = {_fmt_float(o.appear_at)}")

    if mission.vehicle_distance is not None:
        L += ["", "[safety]", f"vehicle_distance = {_fmt_float(mission.vehicle_distance)}"]

    f = mission.formation
    if f is not None:
        L += ["", "[formation]", f"leader = {int(f.leader) + 1}  # 1 = the first [[vehicles]]",
              "offsets = [" + ", ".join(_fmt_vec(o) for o in f.offsets) + "]",
              f"weight = {_fmt_float(f.weight)}"]
        if f.tolerance != 1.0:
            L.append(f"tolerance = {_fmt_float(f.tolerance)}  # m")

    comm = mission.communication
    if comm is not None:
        if comm.tree:
            raise MissionFileError(src, "communication", "a chosen tree (Communication.tree) has no place in a "
                                                         "mission file: the file's connected fleet chooses its own")
        L += ["", "[communication]", f"range_m = {_fmt_float(comm.range_m)}", f"graph = {_fmt_str(comm.graph)}"]
        if comm.pairs:
            L.append("pairs = [" + ", ".join(f"[{i + 1}, {j + 1}]" for i, j in comm.pairs) + "]  # 1 = the first [[vehicles]]")
        if comm.during is not None:
            L.append(f"during = {_fmt_vec(comm.during)}")
        for vs in comm.vessels:
            L += ["", "[[vessels]]"] + ([f"name = {_fmt_str(vs.name)}"] if vs.name else [])
            L.append("track = [" + ", ".join(_fmt_vec(q) for q in vs.track) + "]")

    for w in mission.waypoints:
        L += ["", "[[waypoints]]", f"position = {_fmt_vec(w.position)}"]
        if w.heading is not None:
            L.append(f"heading = {_fmt_angle(w.heading)}")
        if w.radius != 1.0:
            L.append(f"radius = {_fmt_float(w.radius)}")

    tun, tdef = mission.tuning, Tuning()
    changed = []
    for name in _TUNING_FIELDS:
        val, ref = getattr(tun, name), getattr(tdef, name)
        if name in _TUNING_INTS:
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
                raise MissionFileError(src, f"tuning.{name}", f"expected an integer, got {val!r}")
            if int(val) != ref:
                changed.append(f"{name} = {int(val)}")
            continue
        try:
            val = _floats(val)
        except (TypeError, ValueError):
            raise MissionFileError(src, f"tuning.{name}", f"not numeric: {val!r}") from None
        if isinstance(val, tuple) != (name in _TUNING_VECTORS):
            raise MissionFileError(src, f"tuning.{name}", f"the file format takes "
                                   f"{'a list of numbers' if name in _TUNING_VECTORS else 'a number'}, got {val!r}")
        if val != _floats(ref):
            changed.append(f"{name} = {_fmt_vec(val) if isinstance(val, tuple) else _fmt_float(val)}")
    if changed:
        L += ["", "[tuning]"] + changed

    text = "\n".join(L) + "\n"
    try:  # the writer never produces a file the loader rejects
        loads_mission(text, src)
    except MissionFileError as err:
        raise MissionFileError(src, err.key, f"{err.detail} (the mission cannot be written as a valid file)") from None
    return text


def save_mission(mission: Mission, path) -> None:
    """Write ``mission_to_toml(mission)`` to the file ``path`` (UTF-8)."""
    text = mission_to_toml(mission)
    with open(os.fspath(path), "w", encoding="utf-8") as fh:
        fh.write(text)
