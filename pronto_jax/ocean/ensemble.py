"""Forecast ensembles: several equally likely gridded currents (members) of one sea.

Ocean centres publish ensemble forecasts as one file with a member dimension (Copernicus
Marine and ECMWF name it ``member``, ``realization`` or ``number``) or as one file per member.
:func:`load_ensemble` reads either into a :class:`Ensemble` of :class:`~pronto_jax.ocean.fields.OceanField`
members on one grid (the same axes and times; a member that differs is refused, naming the
file); :func:`ensemble_mean` is the field a deterministic planner uses (the mean of the
members' velocities at every node, land where any member has land).

The members' JAX data stack along a leading axis (:meth:`Ensemble.stacked`): one pytree of
``M`` interpolators of one shape, so the robust planner (:mod:`pronto_jax.missions.robust`)
evaluates every member's current with one ``vmap``.
"""
from __future__ import annotations

import dataclasses
import functools
import os
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.ocean import fields
from pronto_jax.ocean.fields import FieldFileError, OceanField

__all__ = ["MEMBER_DIMS", "Ensemble", "load_ensemble", "ensemble_mean", "member_dim_of"]

#: Names of an ensemble's member dimension, tried in order (CF / Copernicus, ECMWF GRIB-to-NetCDF).
MEMBER_DIMS = ("member", "realization", "number")


@dataclasses.dataclass(eq=False)
class Ensemble:
    """The members (:class:`OceanField`, one grid) of a forecast ensemble and where they came from;
    ``file_keys`` the ``[current]`` keys they were read with (to write a mission back)."""

    members: tuple
    source: str = "<arrays>"
    file_keys: Optional[dict] = None

    def __post_init__(self):
        members = tuple(self.members)
        if len(members) < 2:
            raise ValueError(f"members: expected at least 2 ensemble members, got {len(members)}")
        if not all(isinstance(m, OceanField) for m in members):
            raise ValueError("members: expected OceanField members (pronto_jax.ocean.fields)")
        first = members[0]
        for i, m in enumerate(members[1:], start=1):
            for axis in ("x", "y", "t"):
                a, b = getattr(first, axis), getattr(m, axis)
                if a.shape != b.shape or not np.allclose(a, b, rtol=0, atol=1e-6 * max(1.0, float(np.abs(a).max()))):
                    raise ValueError(f"members: member {i} ({m.source}) is on another grid than member 0 "
                                     f"({first.source}): its {axis} axis differs")
        self.members = members
        self._mean = None

    def __len__(self):
        return len(self.members)

    @property
    def mean(self) -> OceanField:
        """The ensemble mean field (:func:`ensemble_mean`), built once."""
        if self._mean is None:
            self._mean = ensemble_mean(self.members, source=f"mean of {self.source}")
        self._mean.file_keys = self.file_keys
        return self._mean

    def currents(self):
        """Each member's :class:`~pronto_jax.ocean.currents.Current` (kind ``"grid"``), their splines
        fitted together (:func:`_fit_members`)."""
        _fit_members(self.members)
        return tuple(m.current() for m in self.members)

    def stacked(self):
        """The members' :class:`~pronto_jax.ocean.fields.GridParams` stacked along a leading axis (M, ...)."""
        return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *[m.params() for m in self.members])


def _fit_members(members):
    """Fit the splines of the members not fitted yet (their :meth:`OceanField.params`) in one pass: the
    members share the grid, so their velocities are one array with a trailing member axis (one scipy
    spline per axis and derivative instead of one per member); the land's signed distance once per
    distinct land mask."""
    todo = [m for m in members if m._params is None]
    if len(todo) < 2:
        return
    m0 = todo[0]
    axes = [np.asarray(a, dtype=float) for a in (m0.x, m0.y, m0.t)]
    uv = np.stack([np.stack([m.u, m.v], axis=-1) for m in todo], axis=-1)  # (nx, ny, nt, 2, M)
    D = fields._hermite_tensor(axes, uv)
    jaxes = [jnp.asarray(a) for a in axes]
    sdfs = {}
    for k, m in enumerate(todo):
        sdf = None
        if m.sdf is not None:
            key = m.sdf.tobytes()
            if key not in sdfs:
                sdfs[key] = fields.CubicGrid.fit((m.x, m.y), m.sdf)
            sdf = sdfs[key]
        m._params = fields.GridParams(fields.CubicGrid(jaxes, jnp.asarray(D[..., k])), sdf, m)


def ensemble_mean(members: Sequence[OceanField], *, source: str = "ensemble mean") -> OceanField:
    """The mean of the members' velocities at every grid node and time; land (NaN) where any member
    has land.  The members must share their grid (as :class:`Ensemble` checks)."""
    members = tuple(members)
    u = np.mean([m.u for m in members], axis=0)
    v = np.mean([m.v for m in members], axis=0)
    land = np.any([m.land for m in members], axis=0)
    u = np.where(land[:, :, None], np.nan, u)
    v = np.where(land[:, :, None], np.nan, v)
    m0 = members[0]
    t = m0.t[:1] if m0.steady else m0.t
    if m0.steady:
        u, v = u[:, :, :1], v[:, :, :1]
    return fields.from_arrays(m0.x, m0.y, t, u, v, source=source, lat=m0.lat, lon=m0.lon,
                              time_origin=m0.time_origin)


def member_dim_of(path, ensemble_dim: Optional[str] = None) -> Optional[str]:
    """The member dimension of a NetCDF file (``ensemble_dim`` if given, else the first of
    :data:`MEMBER_DIMS` it has), or None; raises :class:`FieldFileError` if ``ensemble_dim`` is missing."""
    if os.fspath(path).lower().endswith(".npz"):
        if ensemble_dim is not None:
            raise FieldFileError(path, "ensemble_dim applies to NetCDF files; give an NPZ ensemble as files = [...]")
        return None
    return _member_dim(path, _netcdf_dims(os.fspath(path)), ensemble_dim)


@functools.lru_cache(maxsize=32)
def _netcdf_dims_at(path, mtime_ns, size):
    ds = fields._open_netcdf(path)
    try:
        return tuple(ds.dims)
    finally:
        ds.close()


def _netcdf_dims(path):
    """The dimensions of a NetCDF file, read once per version of the file (a mission file's loader asks
    before it reads the ensemble), and kept in the read cache (:func:`_cache_file`)."""
    import json

    st = os.stat(path)
    cached = _cache_file(path, "dims", ())
    if cached is not None and os.path.exists(cached):
        try:
            with open(cached) as fh:
                return tuple(json.load(fh))
        except (OSError, ValueError):
            pass
    dims = _netcdf_dims_at(os.path.abspath(path), st.st_mtime_ns, st.st_size)
    if cached is not None:
        _write_atomic(cached, lambda fh: fh.write(json.dumps(list(dims)).encode()))
    return dims


# -- the read cache: an ensemble file read once, its members, mean and splines kept on disk -----------
#: The read cache's folder, beside the executables' (``PRONTO_JAX_CACHE``): a second process reads
#: an ensemble file's members, their mean and the fitted splines from one ``.npz`` instead of opening
#: the NetCDF (xarray, pandas), filling the land, computing the signed distance and fitting
#: (scipy) again.  An entry is keyed by the file's path, modification time and size, the reading
#: arguments, and the code that reads and fits (this module, :mod:`~pronto_jax.ocean.fields`, the
#: numpy and scipy versions).
CACHE_SUBDIR = "pronto-ensembles"
CACHE_FORMAT = 1


@functools.lru_cache(maxsize=1)
def _code_digest():
    import hashlib

    import scipy

    h = hashlib.sha256(f"{CACHE_FORMAT}|{np.__version__}|{scipy.__version__}".encode())
    for mod in (fields.__file__, __file__):
        with open(mod, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()


def _cache_file(path, kind, args):
    """The read cache's file for ``kind`` ("dims", "ensemble") of ``path`` read with ``args``, or None
    (caching off: no persistent cache folder)."""
    import hashlib

    from pronto_jax.runtime import exec_cache

    root = exec_cache.cache_dir()
    if root is None:
        return None
    st = os.stat(path)
    key = repr((kind, os.path.abspath(path), st.st_mtime_ns, st.st_size, args, _code_digest()))
    ext = ".json" if kind == "dims" else ".npz"
    return os.path.join(os.path.dirname(root), CACHE_SUBDIR, hashlib.sha256(key.encode()).hexdigest() + ext)


def _write_atomic(target, write):
    try:
        os.makedirs(os.path.dirname(target), exist_ok=True)
        tmp = f"{target}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            write(fh)
        os.replace(tmp, target)
    except OSError:  # a read-only or full cache folder: no caching
        pass


_FIELD_ARRAYS = ("x", "y", "t", "u", "v", "land", "sdf", "lat", "lon")


def _save_ensemble(target, e: Ensemble, dim):
    """Write the members, the mean (each with its splines fitted) of ``e`` to ``target`` (.npz)."""
    _fit_members(e.members)
    fields_ = list(e.members) + [e.mean]
    out = dict(dim=np.array(dim), count=np.array(len(e.members)))
    for k, f in enumerate(fields_):
        p = f.params()
        for name in _FIELD_ARRAYS:
            a = getattr(f, name)
            if a is not None:
                out[f"{k}.{name}"] = np.asarray(a)
        out[f"{k}.D"] = np.asarray(p.uv.D)
        if p.sdf is not None:
            out[f"{k}.sdf_D"] = np.asarray(p.sdf.D)
        out[f"{k}.meta"] = np.array([f.source, f.time_origin or "", "1" if f.steady else "0",
                                     "1" if f.time_origin is not None else "0"])

    def write(fh):
        np.savez(fh, **out)

    _write_atomic(target, write)


def _load_cached(target, path):
    """The ensemble kept at ``target``, or None (absent or unreadable)."""
    try:
        with np.load(target, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception:  # absent, truncated, another format: read the file again
        return None
    try:
        count = int(data["count"])
        made = []
        for k in range(count + 1):
            source, origin, steady, has_origin = (str(v) for v in data[f"{k}.meta"])
            arr = {n: data.get(f"{k}.{n}") for n in _FIELD_ARRAYS}
            f = OceanField(arr["x"], arr["y"], arr["t"], arr["u"], arr["v"], arr["land"].astype(bool), arr["sdf"],
                           source=source, lat=arr["lat"], lon=arr["lon"],
                           time_origin=origin if has_origin == "1" else None, steady=steady == "1")
            axes3 = [jnp.asarray(a) for a in (f.x, f.y, f.t)]
            uv = fields.CubicGrid(axes3, jnp.asarray(data[f"{k}.D"]))
            sdf = None
            if f"{k}.sdf_D" in data:
                sdf = fields.CubicGrid([jnp.asarray(f.x), jnp.asarray(f.y)], jnp.asarray(data[f"{k}.sdf_D"]))
            f._params = fields.GridParams(uv, sdf, f)
            made.append(f)
        e = Ensemble(tuple(made[:count]), source=path)
        e._mean = made[count]
        return e
    except (KeyError, ValueError):
        return None


def _member_dim(path, dims, ensemble_dim):
    dims = list(dims)
    if ensemble_dim is not None:
        if ensemble_dim not in dims:
            raise FieldFileError(path, f"no dimension {ensemble_dim!r} (ensemble_dim); its dimensions: "
                                       f"{', '.join(dims)}")
        return ensemble_dim
    return next((d for d in MEMBER_DIMS if d in dims), None)


def load_ensemble(paths, *, ensemble_dim: Optional[str] = None, u: Optional[str] = None, v: Optional[str] = None,
                  depth: Optional[float] = None, time_origin: Optional[str] = None, geo=None) -> Ensemble:
    """Read a forecast ensemble: one NetCDF file with a member dimension (``ensemble_dim``, default
    the first of :data:`MEMBER_DIMS` it has), or a list of files, one member each (NetCDF or NPZ,
    read as :func:`~pronto_jax.ocean.fields.load_field` reads one).  The other arguments are
    :func:`~pronto_jax.ocean.fields.load_field`'s.  Raises :class:`FieldFileError` naming the file."""
    kw = dict(u=u, v=v, depth=depth, time_origin=time_origin, geo=geo)
    if isinstance(paths, (str, os.PathLike)):
        path = os.fspath(paths)
        if not os.path.exists(path):
            raise FieldFileError(path, "no such file")
        cached = None
        if not path.lower().endswith(".npz"):
            args = (ensemble_dim, u, v, depth, time_origin, None if geo is None else geo.origin)
            cached = _cache_file(path, "ensemble", args)
            e = None if cached is None else _load_cached(cached, path)
            if e is not None:
                return e
        if path.lower().endswith(".npz"):
            member_dim_of(path, ensemble_dim)  # refuses ensemble_dim
        ds = fields._open_netcdf(path) if not path.lower().endswith(".npz") else None
        try:
            dim = None if ds is None else _member_dim(path, ds.dims, ensemble_dim)
            if dim is None:
                raise FieldFileError(path, f"no member dimension ({', '.join(MEMBER_DIMS)}): one file of an "
                                           "ensemble needs one, or give the members as files = [...]")
            count = int(ds.sizes[dim])
            members = []
            for i in range(count):
                f = fields._read_dataset(ds.isel({dim: i}), path, u, v, depth, time_origin, geo)
                f.source = f"{path}[{dim}={i}]"
                members.append(f)
        finally:
            if ds is not None:
                ds.close()
        try:
            e = Ensemble(tuple(members), source=path)
        except ValueError as err:
            raise FieldFileError(path, str(err)) from None
        if cached is not None:
            _save_ensemble(cached, e, dim)
        return e
    paths = [os.fspath(p) for p in paths]
    if len(paths) < 2:
        raise FieldFileError(paths[0] if paths else "files", "an ensemble needs at least 2 member files")
    if ensemble_dim is not None:
        raise FieldFileError(paths[0], "ensemble_dim applies to one file with a member dimension, not to files = [...]")
    members = [fields.load_field(p, **kw) for p in paths]
    try:
        return Ensemble(tuple(members), source=", ".join(paths))
    except ValueError as err:
        raise FieldFileError(paths[0], str(err)) from None
