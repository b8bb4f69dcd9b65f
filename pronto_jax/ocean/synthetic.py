"""Synthetic ocean current files (CF NetCDF, as Copernicus Marine writes them), for tests and demos.

These machines have no network, and a real forecast file is large: :func:`write_cf_netcdf`
writes any field given as a function of the local coordinates, on a latitude-longitude grid
around an origin, and :func:`double_gyre` / :func:`tidal_channel` are two classic flows:

- ``double-gyre``: the time-periodic double gyre (Shadden, Lekien and Marsden 2005) scaled to
  ``length`` m (north) by ``length / 2`` m (east), with an island (NaN cells) in the eastern
  gyre (:func:`double_gyre`).
- ``tidal-channel``: a channel along x between two coasts (NaN bands), a tidal current
  U0 sin(2π t / period) along it, fastest mid-channel (a cos² profile), with an island.

Variables ``uo`` (eastward) and ``vo`` (northward) in m s-1 with CF ``standard_name``s, dimensions
(time, depth, latitude, longitude), one depth level (0.494 m, Copernicus' surface level),
``time`` in hours since the first time.  ``pronto-jax make-ocean`` writes them from the shell.
"""
from __future__ import annotations

import math
import os
from typing import Callable, Optional

import numpy as np

from pronto_jax.ocean.geo import Geo

__all__ = ["write_cf_netcdf", "double_gyre", "tidal_channel", "KINDS", "make_ocean", "ensemble", "SPREAD"]

#: Default origin of the synthetic files: off Lisbon (the Medusa's home waters), degrees.
ORIGIN = (38.66, -9.33)


def write_cf_netcdf(path, fn: Callable, *, origin=ORIGIN, x_range=(-100.0, 300.0), y_range=(-100.0, 100.0),
                    shape=(41, 21), times_s=(0.0, 3600.0), start="2024-06-01T00:00:00",
                    land: Optional[Callable] = None, title="pronto_jax synthetic current") -> str:
    """Write a CF NetCDF file of the current ``fn(x, y, t) -> (vx north, vy east)`` (m/s, numpy).

    ``fn`` may also be a sequence of such functions, the members of a forecast ensemble: the
    variables then have a leading ``member`` dimension (member 0, 1, ...), as ensemble products
    write them (:func:`pronto_jax.ocean.ensemble.load_ensemble` reads it).

    The grid is ``shape = (n_lat, n_lon)`` nodes whose local coordinates (``Geo(origin).grid_axes``)
    span ``x_range`` (north) and ``y_range`` (east) in m; ``times_s`` the times in s after
    ``start``; ``land(x, y) -> bool array`` marks land nodes (NaN).  Written atomically.
    Returns ``path``.
    """
    import xarray as xr

    from pronto_jax.runtime.io import atomic_path

    geo = Geo(origin)
    nlat, nlon = shape
    lat0, lon0 = geo.origin
    # the latitudes / longitudes whose local axes are evenly spaced over the ranges
    lat_axis, _ = geo.to_latlon(np.linspace(*x_range, nlat), np.zeros(nlat))
    _, lon_axis = geo.to_latlon(np.zeros(nlon), np.linspace(*y_range, nlon))
    x, y = geo.grid_axes(lat_axis, lon_axis)  # what a reader of the file computes
    X, Y = np.meshgrid(x, y, indexing="ij")
    times_s = np.asarray(times_s, dtype=float)
    ensemble = not callable(fn)
    fns = tuple(fn) if ensemble else (fn,)
    uo = np.empty((len(fns), times_s.size, 1, nlat, nlon))
    vo = np.empty_like(uo)
    mask = np.zeros((nlat, nlon), dtype=bool) if land is None else np.asarray(land(X, Y), dtype=bool)
    for i, fi in enumerate(fns):
        for k, tk in enumerate(times_s):
            vx, vy = fi(X, Y, tk)
            vx = np.broadcast_to(np.asarray(vx, dtype=float), X.shape)
            vy = np.broadcast_to(np.asarray(vy, dtype=float), X.shape)
            uo[i, k, 0] = np.where(mask, np.nan, vy)  # eastward = local y
            vo[i, k, 0] = np.where(mask, np.nan, vx)  # northward = local x
    dims = ("time", "depth", "latitude", "longitude")
    if ensemble:
        dims = ("member",) + dims
    else:
        uo, vo = uo[0], vo[0]
    t0 = np.datetime64(start, "ns")
    time = t0 + (times_s * 1e9).astype("timedelta64[ns]")
    ds = xr.Dataset(
        {"uo": (dims, uo,
                {"standard_name": "eastward_sea_water_velocity", "long_name": "Eastward velocity",
                 "units": "m s-1"}),
         "vo": (dims, vo,
                {"standard_name": "northward_sea_water_velocity", "long_name": "Northward velocity",
                 "units": "m s-1"})},
        coords={"time": ("time", time, {"standard_name": "time", "axis": "T"}),
                "depth": ("depth", [0.494], {"standard_name": "depth", "units": "m", "positive": "down"}),
                "latitude": ("latitude", lat_axis, {"standard_name": "latitude", "units": "degrees_north"}),
                "longitude": ("longitude", lon_axis, {"standard_name": "longitude", "units": "degrees_east"}),
                **({"member": ("member", np.arange(len(fns)), {"long_name": "ensemble member"})} if ensemble else {})},
        attrs={"Conventions": "CF-1.8", "title": title, "source": "pronto_jax.ocean.synthetic",
               "origin_lat_lon": f"{lat0} {lon0}"})
    enc = {"time": {"units": f"hours since {str(t0)[:19].replace('T', ' ')}", "calendar": "standard",
                    "dtype": "float64"},
           "uo": {"_FillValue": np.nan}, "vo": {"_FillValue": np.nan}}
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=enc)
    return os.fspath(path)


def double_gyre(amplitude=0.25, length=400.0, epsilon=0.25, period=3600.0, island=((250.0, 50.0), 30.0),
                phase=0.0, shift=(0.0, 0.0)):
    """The double gyre on [0, length] (x, north) × [0, length/2] (y, east) m, with an island.

    Stream function ψ = (A L / 2π) sin(π f(s, t)) sin(π r), s = 2x / L ∈ [0, 2], r = 2y / L ∈ [0, 1],
    f = ε sin(ω t) s² + (1 − 2ε sin(ω t)) s, ω = 2π / period; V_c = (∂ψ/∂y, −∂ψ/∂x) =
    (A sin(πf) cos(πr), −A cos(πf) sin(πr) ∂f/∂s), A = ``amplitude`` m/s.  ``island`` is a disc
    ``((cx, cy), radius)`` of land.  ``phase`` (rad) is added to ω t and ``shift = (dx, dy)`` (m) moves
    the gyres (``s = 2 (x − dx) / L``, ``r = 2 (y − dy) / L``; the island stays): the perturbations
    of an ensemble (:func:`ensemble`).  Returns ``(fn, land, x_range, y_range)`` for
    :func:`write_cf_netcdf`.
    """
    L = float(length)
    w = 2.0 * math.pi / period

    def fn(x, y, t):
        s, r = 2.0 * (x - shift[0]) / L, 2.0 * (y - shift[1]) / L
        a = epsilon * math.sin(w * t + phase)
        f = a * s * s + (1.0 - 2.0 * a) * s
        dfds = 2.0 * a * s + 1.0 - 2.0 * a
        # ψ = (A L / (2π)) sin(π f) sin(π r): velocities of order A
        vx = amplitude * np.sin(np.pi * f) * np.cos(np.pi * r)          # ∂ψ/∂y
        vy = -amplitude * np.cos(np.pi * f) * np.sin(np.pi * r) * dfds   # −∂ψ/∂x
        return vx, vy

    (cx, cy), rad = island

    def land(x, y):
        return (x - cx) ** 2 + (y - cy) ** 2 <= rad ** 2

    return fn, land, (0.0, L), (0.0, L / 2.0)


def tidal_channel(amplitude=0.4, width=160.0, length=400.0, period=12.42 * 3600.0, island=((200.0, 0.0), 20.0)):
    """A tidal channel along x (north), |y| < width/2 water, coasts beyond, and an island.

    V_c = (U0 sin(2π t / period) cos²(π y / (1.2 width)), 0) m/s.  Returns
    ``(fn, land, x_range, y_range)``.
    """
    half = 0.5 * width

    def fn(x, y, t):
        prof = np.cos(np.pi * y / (1.2 * width)) ** 2
        return amplitude * math.sin(2 * math.pi * t / period) * prof + 0.0 * x, 0.0 * y

    (cx, cy), rad = island

    def land(x, y):
        return (np.abs(y) > half) | ((x - cx) ** 2 + (y - cy) ** 2 <= rad ** 2)

    return fn, land, (0.0, length), (-half - 30.0, half + 30.0)


KINDS = {"double-gyre": double_gyre, "tidal-channel": tidal_channel}

#: Default spread of a synthetic ensemble (:func:`ensemble`): the relative standard deviation of the
#: strength, and for the double gyre the phase's (rad) and the gyres' position's (m, each axis).
SPREAD = {"amplitude": 0.1, "phase": 0.25, "shift": 10.0}


def ensemble(kind: str, members: int, *, seed: int = 0, spread: Optional[dict] = None):
    """``members`` perturbed copies of the synthetic ``kind``: ``(fns, land, x_range, y_range)``.

    The double gyre's strength ``A (1 + σ_A z)``, phase ``σ_φ z`` (rad) and position ``σ_s z``
    (m, north and east), the tidal channel's amplitude ``U0 (1 + σ_A z)``, with ``z`` independent
    standard normal draws (``numpy.random.default_rng(seed)``) and the σ of ``spread``
    (default :data:`SPREAD`); the land is the unperturbed flow's (the same in every member)."""
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    if isinstance(members, bool) or not isinstance(members, int) or members < 2:
        raise ValueError(f"members: expected an integer >= 2 (ensemble members), got {members!r}")
    sp = dict(SPREAD, **(spread or {}))
    rng = np.random.default_rng(seed)
    fns = []
    _, land, xr_, yr_ = KINDS[kind]()
    for _ in range(members):
        z = rng.standard_normal(4)
        if kind == "double-gyre":
            fn = double_gyre(amplitude=0.25 * (1.0 + sp["amplitude"] * z[0]), phase=sp["phase"] * z[1],
                             shift=(sp["shift"] * z[2], sp["shift"] * z[3]))[0]
        else:
            fn = tidal_channel(amplitude=0.4 * (1.0 + sp["amplitude"] * z[0]))[0]
        fns.append(fn)
    return fns, land, xr_, yr_


def make_ocean(kind: str, path, *, origin=ORIGIN, shape=None, hours: float = 1.0, count: int = 13,
               start="2024-06-01T00:00:00", members: Optional[int] = None, seed: int = 0,
               spread: Optional[dict] = None) -> str:
    """Write the synthetic ``kind`` ("double-gyre" or "tidal-channel") to ``path`` (CF NetCDF):
    ``count`` times over ``hours`` h; with ``members``, an ensemble of that many perturbed copies
    (:func:`ensemble`, drawn with ``seed``, ``spread`` as there) along a ``member`` dimension.
    Returns ``path``."""
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    if members is not None:
        fns, land, xr_, yr_ = ensemble(kind, members, seed=seed, spread=spread)
        if shape is None:
            shape = (41, 21) if kind == "double-gyre" else (41, 23)
        _check_times(count, hours)
        return write_cf_netcdf(path, fns, origin=origin, x_range=xr_, y_range=yr_, shape=shape,
                               times_s=np.linspace(0.0, hours * 3600.0, count), start=start, land=land,
                               title=f"pronto_jax synthetic {kind} ensemble of {members} (seed {seed})")
    _check_times(count, hours)
    fn, land, xr_, yr_ = KINDS[kind]()
    if shape is None:
        shape = (41, 21) if kind == "double-gyre" else (41, 23)
    return write_cf_netcdf(path, fn, origin=origin, x_range=xr_, y_range=yr_, shape=shape,
                           times_s=np.linspace(0.0, hours * 3600.0, count), start=start, land=land,
                           title=f"pronto_jax synthetic {kind}")


def _check_times(count, hours):
    if isinstance(count, bool) or not isinstance(count, int) or count < 2:
        raise ValueError(f"count: expected an integer >= 2 (times in the file), got {count!r}")
    if not (isinstance(hours, (int, float)) and math.isfinite(hours) and hours > 0):
        raise ValueError(f"hours: expected a number > 0, got {hours!r}")
