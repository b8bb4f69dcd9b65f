"""Gridded, time-varying ocean currents and land, from data files (NetCDF, NPZ) or arrays.

A gridded current ``V_c(x, y, t)`` is given on a rectilinear grid ``x (nx,)``, ``y (ny,)``
(m, local frame: x north, y east) and ``t (nt,)`` (s from the mission's t = 0).  It is
interpolated in JAX with tensor-product C² cubic splines (not-a-knot ends, as
``scipy.interpolate.CubicSpline``, the spline of interpax's ``cubic2``; :class:`CubicGrid`) in
x, y and t, so that PRONTO's exact second derivatives exist; beyond the grid the end cubics extend it (a plan that leaves the grid is
reported not valid, see :mod:`pronto_jax.missions.plan`).  The spline's knot derivatives are
computed once, on loading; the arrays are data (pytree leaves of the current's params), so
missions on grids of one shape share a compiled solve.

Land: grid nodes where the current is missing (NaN, as Copernicus Marine and HYCOM mark
land) in any of the mission's times.  Their current is replaced by the nearest sea node's
(so that the spline sees no artificial drop at the coast and stays finite everywhere), and
a signed distance to land is precomputed on the grid (``scipy.ndimage.distance_transform_edt``;
positive at sea, negative on land, zero half-way between a sea node and a land node) and
interpolated with the same C² spline: :func:`land_distance`.  The mission keeps
``land_distance(p) >= land_safety`` (:mod:`pronto_jax.missions.build`).

Files (:func:`load_field`):

- NetCDF (CF conventions, read with xarray through h5netcdf, netCDF4 or scipy): variables
  ``uo``/``vo`` (Copernicus Marine: eastward and northward sea water velocity) by default, else
  ``water_u``/``water_v`` (HYCOM), or any pair named by the caller; dimensions time, optional
  depth (the level nearest the requested depth, surface by default), latitude, longitude
  (degrees; mapped to the local frame by :meth:`pronto_jax.ocean.geo.Geo.grid_axes`).  Time units come
  from the file (xarray decodes them); ``time_origin`` (an ISO date-time) is the mission's
  t = 0, by default the file's first time.  The eastward component is the local y component,
  the northward one the local x component.
- NPZ (numpy): arrays ``x (nx,)``, ``y (ny,)`` (m), ``t (nt,)`` (s), ``u``, ``v`` of shape
  ``(nx, ny, nt)`` with ``u[i, j, k]`` the x component (north) at ``(x[i], y[j], t[k])`` and
  ``v`` the y component (east): a grid already in the local frame.

Every problem with a file raises :class:`FieldFileError` (a ValueError) whose message names
the file and the problem in one line.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import os
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.ocean import currents as _currents

__all__ = ["FieldFileError", "OceanField", "GridParams", "from_arrays", "load_field", "grid_current",
           "land_distance", "grid_current_casadi", "U_NAMES", "V_NAMES"]

#: Default variable names, tried in order: Copernicus Marine, HYCOM.
U_NAMES = ("uo", "water_u")
V_NAMES = ("vo", "water_v")
_LAT = ("latitude", "lat", "nav_lat")
_LON = ("longitude", "lon", "nav_lon")
_DEPTH = ("depth", "lev", "deptht", "z")
_TIME = ("time", "t")


class FieldFileError(ValueError):
    """A current file that cannot be read or used; ``str(err)`` is ``"file: problem"``."""

    def __init__(self, source: str, detail: str):
        self.source, self.detail = str(source), detail
        super().__init__(f"{self.source}: {detail}")


# --------------------------------------------------------------------------- pytree


# The spline of a gridded field: C² cubic splines (not-a-knot) along each axis, evaluated on each cell
# as the tensor product of 1-D cubic Hermite bases of the knot values and the spline's knot
# derivatives (f, fx, fy, ft, fxy, fxt, fyt, fxyt in 3-D).  That is the same tricubic as interpax's
# Interpolator3D(method="cubic2") (the 64 corner values fix the cell's tricubic), but one small
# contraction per query instead of a 64 × 64 matrix product: its second derivatives, which every
# Newton step of a solve takes through the current, compile in half the time (tests/test_ocean.py
# checks the values and derivatives against interpax's).  Outside the grid: the edge cell's polynomial.
def _knot_slopes(axis_values, f, axis):
    """The not-a-knot C² cubic spline's first derivatives at the knots along ``axis`` (scipy)."""
    from scipy.interpolate import CubicSpline

    return CubicSpline(axis_values, f, axis=axis, bc_type="not-a-knot")(axis_values, 1)


def _hermite_tensor(axes, f):
    """``D (n1, …, nd, 2, …, 2, ...)``: D[..., p1, …, pd, :] the knot values of ∂^p f (each p 0 or 1)."""
    d = len(axes)
    out = np.empty(f.shape[:d] + (2,) * d + f.shape[d:])
    derivs = {(0,) * d: np.asarray(f, dtype=float)}
    for order in range(1, d + 1):  # ∂ along the last axis of each multi-index from the one before
        for p in itertools.product((0, 1), repeat=d):
            if sum(p) != order:
                continue
            last = max(i for i in range(d) if p[i])
            prev = tuple(0 if i == last else p[i] for i in range(d))
            derivs[p] = _knot_slopes(axes[last], derivs[prev], last)
    for p, values in derivs.items():
        out[(slice(None),) * d + p] = values
    return out


def _cell(knots, q, xp=jnp):
    """The cell of each query: ``(index of its lower knot, local coordinate in [0, 1] inside, width)``.

    In JAX the search compares the query with every knot (``method="compare_all"``): a few
    dozen knots per axis, and no loop inside the solve's per-step programs.  JAX's default
    (a binary search as a ``while`` loop, one per axis in every derivative of the current)
    made a gridded-current mission's solve compile about 13 % longer (ocean_gyre, three
    alternating runs each, BENCHMARKS.md) for the same warm solve time."""
    if xp is jnp:
        i = jnp.searchsorted(knots, q, side="right", method="compare_all")
    else:
        i = np.searchsorted(knots, q, side="right")
    i = xp.clip(i, 1, knots.shape[0] - 1)
    lo = knots[i - 1]
    w = knots[i] - lo
    return i - 1, (q - lo) / w, w


def _hermite_basis(t, w, xp=jnp):
    """``(Nq, 2, 2)``: the cubic Hermite basis on a cell of width w, [corner, derivative order]."""
    t2 = t * t
    t3 = t2 * t
    return xp.stack([xp.stack([2 * t3 - 3 * t2 + 1, w * (t3 - 2 * t2 + t)], -1),
                     xp.stack([3 * t2 - 2 * t3, w * (t3 - t2)], -1)], -2)


@jax.tree_util.register_pytree_node_class
class CubicGrid:
    """A C² cubic spline of values on a rectilinear grid (2-D or 3-D), with the call of interpax's
    interpolators: ``spline(xq, yq[, zq])`` → ``(Nq, ...)``; ``x``, ``y``, ``z`` the axes and ``f``
    the knot values."""

    def __init__(self, axes, D):
        self.axes, self.D = tuple(axes), D

    @classmethod
    def fit(cls, axes, f):
        """The spline of ``f (n1, …, nd, ...)`` on the axes (NumPy, on the host)."""
        axes = [np.asarray(a, dtype=float) for a in axes]
        return cls([jnp.asarray(a) for a in axes], jnp.asarray(_hermite_tensor(axes, np.asarray(f, dtype=float))))

    def tree_flatten(self):
        return (self.axes, self.D), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(*children)

    x = property(lambda self: self.axes[0])
    y = property(lambda self: self.axes[1])
    z = property(lambda self: self.axes[2])

    @property
    def f(self):
        d = len(self.axes)
        return self.D[(slice(None),) * d + (0,) * d]

    def __call__(self, *q):
        return self._evaluate(q, jnp, self.axes, self.D)

    def host(self, *q):
        """The spline at the queries (1-D arrays) in NumPy on the host, without JAX dispatch (each eager
        JAX operation compiles a small program in a fresh process): the guess curves and maps."""
        if getattr(self, "_host", None) is None:
            self._host = ([np.asarray(a) for a in self.axes], np.asarray(self.D))
        return self._evaluate(q, np, *self._host)

    @staticmethod
    def _evaluate(q, xp, axes, D):
        d = len(axes)
        cells = [_cell(a, xp.asarray(v, dtype=np.float64), xp) for a, v in zip(axes, q)]
        two = xp.arange(2)
        index = tuple(c[0].reshape((-1,) + (1,) * d) + two.reshape((1,) + (1,) * k + (2,) + (1,) * (d - k - 1))
                      for k, c in enumerate(cells))
        G = D[index]  # (Nq, 2 corners per axis, 2 derivative orders per axis, ...)
        bases = [_hermite_basis(t, w, xp) for _, t, w in cells]
        letters = "abc"[:d], "pqr"[:d]
        spec = "n" + letters[0] + letters[1] + "...," + ",".join(f"n{a}{p}" for a, p in zip(*letters)) + "->n..."
        return xp.einsum(spec, G, *bases)




@jax.tree_util.register_pytree_node_class
class GridParams:
    """The data of a gridded current: ``uv`` (the :class:`CubicGrid` spline of the (x, y, t) grid,
    values ``(..., 2)`` = (V_cx, V_cy) m/s) and ``sdf`` (the 2-D spline of the signed
    distance to land in m, or None without land).

    ``field`` (the host-side :class:`OceanField`) rides along on the host object but is not a
    pytree leaf: copies made by jit / vmap have ``field = None``, and two grids of one shape
    have the same tree structure (one compile).
    """

    def __init__(self, uv, sdf=None, field=None):
        self.uv, self.sdf, self.field = uv, sdf, field

    def tree_flatten(self):
        return (self.uv, self.sdf), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(*children)

    def __repr__(self):
        shape = tuple(int(n) for n in np.shape(self.uv.f)[:3])
        return f"GridParams(grid {shape}, land={'yes' if self.sdf is not None else 'no'})"

    def casadi(self, x, y, t):
        """V_c = (vx, vy) on CasADi symbols (:func:`grid_current_casadi`): what
        :func:`pronto_jax.ocean.currents.current_casadi` calls for kind "grid"."""
        return grid_current_casadi(x, y, t, self)


# --------------------------------------------------------------------------- JAX evaluation


def grid_current(x, y, t, params: GridParams):
    """V_c = (vx, vy) m/s of a gridded current at (x, y) m and t s (arrays broadcast)."""
    x, y, t = jnp.broadcast_arrays(jnp.asarray(x, dtype=jnp.float64), jnp.asarray(y, dtype=jnp.float64),
                                   jnp.asarray(t, dtype=jnp.float64))
    shape = x.shape
    uv = params.uv(x.reshape(-1), y.reshape(-1), t.reshape(-1))
    return uv[:, 0].reshape(shape), uv[:, 1].reshape(shape)


grid_current.__name__ = "grid_current"


def land_distance(x, y, params: GridParams):
    """Signed distance to land (m) at (x, y): > 0 at sea; +inf-free (finite) everywhere."""
    x, y = jnp.broadcast_arrays(jnp.asarray(x, dtype=jnp.float64), jnp.asarray(y, dtype=jnp.float64))
    if params.sdf is None:
        return jnp.full(x.shape, jnp.inf)
    return params.sdf(x.reshape(-1), y.reshape(-1)).reshape(x.shape)


# --------------------------------------------------------------------------- obstacle tracks


def track_interpolator(track):
    """The C² cubic spline (interpax ``cubic2``, not-a-knot) of a track ``(K, 3)`` rows (t, x, y)."""
    import interpax

    track = np.asarray(track, dtype=float)
    return interpax.Interpolator1D(track[:, 0], track[:, 1:], method="cubic2", extrap=True, even_spacing=False)


def track_position(itp, t):
    """Position (2,) on a track at t (JAX): the spline inside its times, its end velocity outside
    (C¹ there; t is never a decision variable)."""
    tc = jnp.clip(t, itp.x[0], itp.x[-1])
    tq = jnp.reshape(tc, (1,))
    return itp(tq)[0] + (t - tc) * itp(tq, dx=1)[0]


def track_position_numpy(track, t):
    """:func:`track_position` on the host (scipy's not-a-knot CubicSpline): ``t.shape + (2,)``."""
    from scipy.interpolate import CubicSpline

    track = np.asarray(track, dtype=float)
    t = np.asarray(t, dtype=float)
    if track.shape[0] == 2:  # not-a-knot through 2 points: the straight line
        slope = (track[1, 1:] - track[0, 1:]) / (track[1, 0] - track[0, 0])
        return track[0, 1:] + (t[..., None] - track[0, 0]) * slope
    cs = CubicSpline(track[:, 0], track[:, 1:], bc_type="not-a-knot")
    tc = np.clip(t, track[0, 0], track[-1, 0])
    return cs(tc) + (t - tc)[..., None] * cs(tc, 1)


# --------------------------------------------------------------------------- CasADi


def grid_current_casadi(x, y, t, params: GridParams):
    """V_c on CasADi symbols: cubic B-spline interpolants (``casadi.interpolant(..., 'bspline')``,
    not-a-knot) of the same grid values that the JAX spline interpolates.  An independent
    implementation of the same C² tensor-product spline, for the IPOPT peer."""
    import casadi

    luts = getattr(params, "_casadi", None)
    if luts is None:
        f = np.asarray(params.uv.f)
        grid = [np.asarray(a, dtype=float).tolist() for a in (params.uv.x, params.uv.y, params.uv.z)]
        # CasADi takes the values with the first grid axis fastest (Fortran order)
        luts = tuple(casadi.interpolant(f"grid_{c}", "bspline", grid, f[..., k].ravel(order="F"))
                     for k, c in enumerate("uv"))
        params._casadi = luts
    q = casadi.vertcat(x, y, t)
    return luts[0](q), luts[1](q)


# --------------------------------------------------------------------------- the field


@dataclasses.dataclass(eq=False)
class OceanField:
    """A gridded current on the host: axes ``x (nx,)``, ``y (ny,)`` m, ``t (nt,)`` s; components
    ``u, v (nx, ny, nt)`` (x and y, m/s; land filled); ``land (nx, ny)`` bool; ``sdf (nx, ny)``
    the signed distance to land (m; None without land); where it came from (``source``), and
    for geographic grids the ``lat``, ``lon`` axes and the ``time_origin`` (ISO, or None)."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    land: np.ndarray
    sdf: Optional[np.ndarray]
    source: str = "<arrays>"
    lat: Optional[np.ndarray] = None
    lon: Optional[np.ndarray] = None
    time_origin: Optional[str] = None
    steady: bool = False
    file_keys: Optional[dict] = None  # the [current] keys it was read with (for writing the mission back)
    _params: Optional[GridParams] = dataclasses.field(default=None, repr=False)

    @property
    def has_land(self) -> bool:
        return bool(self.land.any())

    @property
    def bounds(self):
        """(x0, x1, y0, y1) m."""
        return float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1])

    @property
    def time_span(self):
        """(t0, t1) s of the grid's time axis (a one-time snapshot is steady: (-inf, inf))."""
        if self.steady:
            return -math.inf, math.inf
        return float(self.t[0]), float(self.t[-1])

    def params(self) -> GridParams:
        """The JAX data of the field (built once)."""
        if self._params is None:
            uv = CubicGrid.fit((self.x, self.y, self.t), np.stack([self.u, self.v], axis=-1))
            sdf = None if self.sdf is None else CubicGrid.fit((self.x, self.y), self.sdf)
            self._params = GridParams(uv, sdf, self)
        return self._params

    def current(self):
        """The :class:`pronto_jax.ocean.currents.Current` of this field (kind ``"grid"``)."""
        return _currents.Current("grid", grid_current, self.params())

    def inside(self, x, y) -> bool:
        x0, x1, y0, y1 = self.bounds
        return bool(x0 <= x <= x1 and y0 <= y <= y1)

    def distance_to_land(self, x, y) -> float:
        """The interpolated signed distance to land (m) at one point; +inf without land.

        On the host, the spline of :func:`land_distance` (the constraint's own) evaluated in numpy
        (:meth:`CubicGrid.host`): no JAX compile, and no spline fitted again where the field's
        data are already fitted (:meth:`params`, or a read cache's)."""
        if self.sdf is None:
            return math.inf
        if self._params is not None:
            spline = self._params.sdf
        else:
            if getattr(self, "_sdf_host", None) is None:
                self._sdf_host = CubicGrid.fit((self.x, self.y), self.sdf)
            spline = self._sdf_host
        return float(spline.host(np.array([float(x)]), np.array([float(y)]))[0])

    def speed_range(self):
        s = np.hypot(self.u, self.v)
        return float(s.min()), float(s.max())


def linear_host(x, y, values):
    """The bilinear interpolant of ``values (nx, ny)`` on the axes ``x``, ``y``, extrapolated linearly
    beyond them, in numpy: ``at(points (..., 2)) -> (...)``; scipy's
    ``RegularGridInterpolator((x, y), values, bounds_error=False, fill_value=None)`` without importing
    scipy.interpolate (about a second of a process's start on a loaded machine)."""
    x, y, f = (np.asarray(a, dtype=float) for a in (x, y, values))

    def at(points):
        q = np.asarray(points, dtype=float)
        px, py = q[..., 0], q[..., 1]
        i = np.clip(np.searchsorted(x, px, side="right") - 1, 0, x.size - 2)
        j = np.clip(np.searchsorted(y, py, side="right") - 1, 0, y.size - 2)
        tx = (px - x[i]) / (x[i + 1] - x[i])
        ty = (py - y[j]) / (y[j + 1] - y[j])
        return ((1 - tx) * (1 - ty) * f[i, j] + tx * (1 - ty) * f[i + 1, j]
                + (1 - tx) * ty * f[i, j + 1] + tx * ty * f[i + 1, j + 1])

    return at


def _strictly_increasing(a):
    return a.ndim == 1 and a.shape[0] >= 1 and bool(np.all(np.diff(a) > 0))


def _signed_distance(land, dx, dy):
    """Signed distance (m) from the land nodes: > 0 at sea, < 0 on land, 0 half-way between."""
    from scipy import ndimage

    if not land.any():
        return None
    half = 0.5 * min(dx, dy)
    d_sea = ndimage.distance_transform_edt(~land, sampling=(dx, dy))  # sea node -> nearest land node
    d_land = ndimage.distance_transform_edt(land, sampling=(dx, dy))  # land node -> nearest sea node
    return np.where(land, -(d_land - half), d_sea - half)


def _fill_land(a, land):
    """Land nodes of ``a (nx, ny, nt)`` take the value of the nearest sea node."""
    from scipy import ndimage

    if not land.any():
        return a
    idx = ndimage.distance_transform_edt(land, return_distances=False, return_indices=True)
    return a[idx[0], idx[1], :]


def from_arrays(x, y, t, u, v, *, source: str = "<arrays>", lat=None, lon=None, time_origin=None) -> OceanField:
    """An :class:`OceanField` from arrays: axes ``x (nx,)``, ``y (ny,)`` (m, increasing), ``t (nt,)``
    (s, increasing; one time = a steady field), ``u, v (nx, ny, nt)`` the x (north) and y (east)
    components in m/s, NaN on land.  Raises ValueError naming the argument."""
    x, y, t = (np.asarray(a, dtype=float) for a in (x, y, t))
    for name, a, least in (("x", x, 2), ("y", y, 2), ("t", t, 1)):
        if a.ndim != 1 or a.shape[0] < least:
            raise ValueError(f"{name}: expected a 1-D axis of at least {least} values, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: the axis has non-finite values")
        if not _strictly_increasing(a):
            raise ValueError(f"{name}: the axis must be strictly increasing")
    shape = (x.shape[0], y.shape[0], t.shape[0])
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    for name, a in (("u", u), ("v", v)):
        if a.shape != shape:
            raise ValueError(f"{name}: expected shape (nx, ny, nt) = {shape}, got {a.shape}")
        if np.any(np.isinf(a)):
            raise ValueError(f"{name}: infinite values (land must be NaN)")
    land = np.any(np.isnan(u) | np.isnan(v), axis=2)
    if land.all():
        raise ValueError("u, v: every grid node is land (NaN); no sea to plan in")
    steady = shape[2] == 1
    if steady:  # a snapshot: constant in time (two equal time levels for the spline)
        t = np.array([t[0], t[0] + 1.0])
        u, v = np.repeat(u, 2, axis=2), np.repeat(v, 2, axis=2)
    u, v = _fill_land(u, land), _fill_land(v, land)
    dx, dy = float(np.mean(np.diff(x))), float(np.mean(np.diff(y)))
    field = OceanField(x, y, t, u, v, land, _signed_distance(land, dx, dy), source=source,
                       lat=None if lat is None else np.asarray(lat, dtype=float),
                       lon=None if lon is None else np.asarray(lon, dtype=float), time_origin=time_origin,
                       steady=steady)
    return field


# --------------------------------------------------------------------------- files


def _open_netcdf(path):
    import xarray as xr

    errors = []
    for engine in ("h5netcdf", "netcdf4", "scipy"):
        try:
            return xr.open_dataset(path, engine=engine)
        except ImportError:
            continue
        except (ValueError, OSError, TypeError, KeyError) as err:
            errors.append(f"{engine}: {' '.join(str(err).split())[:120]}")
    raise FieldFileError(path, "cannot read the file as NetCDF (" + ("; ".join(errors) or "no NetCDF engine") + ")")


def load_field(path, *, u: Optional[str] = None, v: Optional[str] = None, depth: Optional[float] = None,
               time_origin: Optional[str] = None, geo=None) -> OceanField:
    """Read a gridded current from ``path`` (NetCDF ``.nc``/``.nc4``/``.cdf``, or ``.npz``).

    ``u``, ``v``: the variable names (default ``uo``/``vo``, else ``water_u``/``water_v``);
    ``depth`` (m, positive down): the nearest level, default the surface (nearest 0);
    ``time_origin``: ISO date-time of the mission's t = 0 (default the first time);
    ``geo``: a :class:`pronto_jax.ocean.geo.Geo` with an origin, needed for latitude-longitude grids.
    Raises :class:`FieldFileError` naming the file and the problem.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FieldFileError(path, "no such file")
    if os.path.isdir(path):
        raise FieldFileError(path, "is a directory, not a current file")
    if not os.access(path, os.R_OK):
        raise FieldFileError(path, "cannot read the file (permission denied)")
    if path.lower().endswith(".npz"):
        return _load_npz(path, u, v, time_origin)
    return _load_netcdf(path, u, v, depth, time_origin, geo)


def _load_npz(path, u, v, time_origin):
    if time_origin is not None:
        raise FieldFileError(path, "time_origin applies to NetCDF time axes; an NPZ grid's t is already in s")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except Exception as err:  # zipfile.BadZipFile, ValueError, OSError, ...
        raise FieldFileError(path, f"cannot read the file as NPZ ({' '.join(str(err).split())[:120]})") from None
    un, vn = u or "u", v or "v"
    for name in ("x", "y", "t", un, vn):
        if name not in arrays:
            what = "no time axis: the NPZ needs an array 't' (s)" if name == "t" else \
                f"missing variable {name!r} (arrays in the file: {', '.join(sorted(arrays)) or 'none'})"
            raise FieldFileError(path, what)
    try:
        return from_arrays(arrays["x"], arrays["y"], arrays["t"], arrays[un], arrays[vn], source=path)
    except ValueError as err:
        raise FieldFileError(path, str(err)) from None


def _load_netcdf(path, u, v, depth, time_origin, geo):
    ds = _open_netcdf(path)
    try:
        return _read_dataset(ds, path, u, v, depth, time_origin, geo)
    finally:
        ds.close()


def _read_dataset(ds, path, u, v, depth, time_origin, geo):
    names = list(ds.data_vars)
    if u is None and v is None:
        for a, b in zip(U_NAMES, V_NAMES):
            if a in ds.variables and b in ds.variables:
                u, v = a, b
                break
        else:
            u, v = U_NAMES[0], V_NAMES[0]
    u = u or U_NAMES[0]
    v = v or V_NAMES[0]
    for n in (u, v):
        if n not in ds.variables:
            raise FieldFileError(path, f"missing variable {n!r} (variables in the file: {', '.join(names) or 'none'})")
    U, Vv = ds[u], ds[v]
    dims = set(U.dims)
    tname = next((d for d in U.dims if d.lower() in _TIME or (d in ds.variables and (
        ds[d].attrs.get("standard_name") == "time" or ds[d].attrs.get("axis") == "T"
        or np.issubdtype(ds[d].dtype, np.datetime64)))), None)
    if tname is None:
        raise FieldFileError(path, f"no time axis: {u!r} has dimensions {tuple(U.dims)} (expected time, "
                                   "[depth,] latitude, longitude)")
    latn = next((d for d in U.dims if d.lower() in _LAT or (d in ds.variables and
                 ds[d].attrs.get("standard_name") == "latitude")), None)
    lonn = next((d for d in U.dims if d.lower() in _LON or (d in ds.variables and
                 ds[d].attrs.get("standard_name") == "longitude")), None)
    if latn is None or lonn is None:
        raise FieldFileError(path, f"{u!r} has dimensions {tuple(U.dims)}: expected latitude and longitude axes")
    extra = dims - {tname, latn, lonn}
    depthn = next((d for d in extra if d.lower() in _DEPTH or (d in ds.variables and
                   ds[d].attrs.get("standard_name") == "depth")), None)
    if depthn is not None:
        levels = np.asarray(ds[depthn].values, dtype=float)
        want = 0.0 if depth is None else float(depth)
        k = int(np.argmin(np.abs(np.abs(levels) - abs(want))))
        U, Vv = U.isel({depthn: k}), Vv.isel({depthn: k})
        extra = extra - {depthn}
    elif depth is not None:
        raise FieldFileError(path, f"depth = {depth:g} given but {u!r} has no depth axis")
    if extra:
        hint = ("; an ensemble's member dimension: read it with [current] ensemble_dim (pronto_jax.ocean.ensemble)"
                if extra & {"member", "realization", "number"} else "")
        raise FieldFileError(path, f"{u!r} has dimensions {tuple(U.dims)}: cannot use {sorted(extra)}{hint}")
    if set(Vv.dims) != set(U.dims):
        raise FieldFileError(path, f"{u!r} and {v!r} have different dimensions ({U.dims} and {Vv.dims})")
    U, Vv = U.transpose(latn, lonn, tname), Vv.transpose(latn, lonn, tname)
    for name, var in ((u, U), (v, Vv)):
        units = str(var.attrs.get("units", "m s-1")).replace(" ", "").lower()
        if units not in ("ms-1", "m/s", "ms^-1", "meter/second", "meters/second", "m.s-1", "ms**-1"):
            raise FieldFileError(path, f"{name!r} has units {var.attrs.get('units')!r}; expected m/s (m s-1)")
    lat = np.asarray(ds[latn].values, dtype=float)
    lon = np.asarray(ds[lonn].values, dtype=float)
    times = ds[tname].values
    if np.issubdtype(times.dtype, np.datetime64):
        if time_origin is None:
            origin = times[0]
        else:
            try:
                origin = np.datetime64(str(time_origin).replace("Z", "").replace("+00:00", ""), "ns")
            except ValueError:
                raise FieldFileError(path, f"time_origin {time_origin!r} is not an ISO date-time") from None
        t = (times.astype("datetime64[ns]") - np.datetime64(origin, "ns")) / np.timedelta64(1, "s")
        t = np.asarray(t, dtype=float)
        origin_text = str(np.datetime64(origin, "s"))
    else:
        raise FieldFileError(path, f"the time axis {tname!r} has no CF time units (e.g. "
                                   "'hours since 2024-01-01 00:00:00'); cannot place the mission in time")
    if geo is None or geo.origin is None:
        raise FieldFileError(path, "a latitude-longitude grid needs the mission's [geo] origin = [lat, lon]")
    uo, vo = np.asarray(U.values, dtype=float), np.asarray(Vv.values, dtype=float)
    lat_order, lon_order, t_order = np.argsort(lat), np.argsort(lon), np.argsort(t)
    lat, lon, t = lat[lat_order], lon[lon_order], t[t_order]
    uo = uo[lat_order][:, lon_order][:, :, t_order]
    vo = vo[lat_order][:, lon_order][:, :, t_order]
    x, y = geo.grid_axes(lat, lon)
    try:  # CF: uo eastward (local y), vo northward (local x)
        return from_arrays(x, y, t, vo, uo, source=path, lat=lat, lon=lon, time_origin=origin_text)
    except ValueError as err:
        raise FieldFileError(path, str(err)) from None


