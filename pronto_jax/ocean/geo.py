"""Geographic coordinates: the mission's local frame on the WGS-84 ellipsoid, and GeoJSON.

A mission with ``[geo] origin = [lat, lon]`` plans in a local tangent frame at the origin:
x north, y east, in metres (NED without the down axis, as the Medusa model's x, y and
heading ψ: ψ = 0 points north, ψ = π/2 east).  Points are mapped with pymap3d's
``geodetic2ned`` at height 0 (exact on the ellipsoid); the way back, :meth:`Geo.to_latlon`,
finds the surface point whose north and east coordinates are the given ones (Newton
iterations on ``geodetic2ned``, sub-millimetre).

A gridded current on a latitude-longitude grid becomes a rectilinear grid in the local frame
through its axes (:meth:`Geo.grid_axes`): the x of each latitude on the origin's meridian
and the y of each longitude on the origin's parallel.  Elsewhere a grid node is then off its
true place by about ``x y tan(lat0) / R`` (R ≈ 6371 km): 0.16 m at 1 km north and 1 km east
of an origin at 45°, 4 m at 5 km × 5 km, against forecast grids of 1/12° (~9 km) or 1/36°.
Missions of a Medusa (tens of metres to a few km) stay well inside that.

:class:`Geo` also holds ``land_safety``, the distance (m) the plan keeps off land (cells where
a gridded current is missing; :mod:`pronto_jax.ocean.fields`).
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Optional

import numpy as np

__all__ = ["Geo", "DEFAULT_LAND_SAFETY", "trajectory_geojson"]

#: Metres kept off land when a mission gives no ``land_safety``.
DEFAULT_LAND_SAFETY = 5.0


def _latlon(name, value):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected [lat, lon] in degrees, got {value!r}") from None
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected [lat, lon] in degrees, got {value!r}")
    lat, lon = float(a[0]), float(a[1])
    if not -89.0 <= lat <= 89.0:
        raise ValueError(f"{name}: latitude {lat:g} deg outside [-89, 89] (a local frame needs a defined north)")
    if not -180.0 <= lon <= 360.0:
        raise ValueError(f"{name}: longitude {lon:g} deg outside [-180, 360]")
    return lat, lon


@dataclasses.dataclass(frozen=True)
class Geo:
    """The geographic frame of a mission: ``origin = (lat, lon)`` (degrees; None for a mission
    in plain metres) and ``land_safety`` (m, >= 0) kept off land."""

    origin: Optional[tuple] = None
    land_safety: float = DEFAULT_LAND_SAFETY

    def __post_init__(self):
        if self.origin is not None:
            object.__setattr__(self, "origin", _latlon("geo origin", self.origin))
        v = self.land_safety
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(v)) or float(v) < 0:
            raise ValueError(f"geo land_safety: expected a number >= 0 (m), got {v!r}")
        object.__setattr__(self, "land_safety", float(v))

    def _need_origin(self):
        if self.origin is None:
            raise ValueError("geo origin: needed to convert latitude and longitude (give [geo] origin = [lat, lon])")
        return self.origin

    def to_local(self, lat, lon):
        """(x north, y east) in m of the points (lat, lon) in degrees (arrays broadcast)."""
        import pymap3d

        lat0, lon0 = self._need_origin()
        n, e, _ = pymap3d.geodetic2ned(np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), 0.0,
                                       lat0, lon0, 0.0)
        return np.asarray(n, dtype=float), np.asarray(e, dtype=float)

    def to_latlon(self, x, y):
        """(lat, lon) in degrees of the surface points with local coordinates (x north, y east) m."""
        import pymap3d

        lat0, lon0 = self._need_origin()
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        lat, lon, _ = pymap3d.ned2geodetic(x, y, 0.0, lat0, lon0, 0.0)
        lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
        a, f = 6378137.0, 1.0 / 298.257223563
        e2 = f * (2 - f)
        for _ in range(4):  # Newton on geodetic2ned(lat, lon, 0) = (x, y), metric Jacobian
            n, e = self.to_local(lat, lon)
            s = np.sin(np.radians(lat))
            w = np.sqrt(1 - e2 * s * s)
            M, Nr = a * (1 - e2) / w**3, a / w
            lat = lat + np.degrees((x - n) / M)
            lon = lon + np.degrees((y - e) / (Nr * np.cos(np.radians(lat))))
        return lat, lon

    def grid_axes(self, lat_axis, lon_axis):
        """Local axes (x (nlat,), y (nlon,)) in m of a latitude-longitude grid (see the module)."""
        lat0, lon0 = self._need_origin()
        lat_axis, lon_axis = np.asarray(lat_axis, dtype=float), np.asarray(lon_axis, dtype=float)
        x, _ = self.to_local(lat_axis, np.full_like(lat_axis, lon0))
        _, y = self.to_local(np.full_like(lon_axis, lat0), lon_axis)
        return x, y


def trajectory_geojson(result, geo: Geo) -> dict:
    """A GeoJSON FeatureCollection of a plan: one LineString per vehicle ([lon, lat] order, as
    GeoJSON requires), properties ``name`` and ``energy_wh``."""
    features = []
    names = [v.name or f"vehicle {i + 1}" for i, v in enumerate(result.mission.vehicles)]  # as on the map
    for i, name in enumerate(names):
        lat, lon = geo.to_latlon(result.x[i, :, 0], result.x[i, :, 1])
        coords = [[round(float(b), 9), round(float(a), 9)] for a, b in zip(lat, lon)]
        features.append({"type": "Feature",
                         "properties": {"name": name, "energy_wh": float(result.energy_wh[i])},
                         "geometry": {"type": "LineString", "coordinates": coords}})
    return {"type": "FeatureCollection", "features": features}


def geojson_text(result, geo: Geo) -> str:
    """:func:`trajectory_geojson` as JSON text."""
    return json.dumps(trajectory_geojson(result, geo), indent=1) + "\n"
