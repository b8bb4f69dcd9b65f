"""Current velocities at many points, in numpy where the field allows it.

The built-in fields (:data:`pronto_jax.ocean.currents.BUILTIN_KINDS`) are written against an
operations namespace, so they evaluate on numpy arrays directly: the guess curve of a
mission and the arrows of its map need no JAX dispatch (each eager JAX operation compiles a
small program in a fresh process); a gridded current's spline is evaluated in numpy too
(:meth:`~pronto_jax.ocean.fields.CubicGrid.host`).  Other fields are evaluated with JAX.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.ocean import currents

_NUMPY_OPS = currents.Ops(sin=np.sin, cos=np.cos, tanh=np.tanh, sqrt=np.sqrt, stack=np.stack)


def current_at(current, x, y, t, xp=np):
    """``(n, 2)`` current velocities at the points ``(x, y, t)`` (1-D arrays): in numpy for a
    built-in field when ``xp`` is numpy (the formulas take an operations namespace), else in
    JAX (returned as numpy when ``xp`` is numpy)."""
    if xp is np and current.kind in currents.BUILTIN_KINDS and current.fn is currents.BUILTIN_KINDS[current.kind]:
        cp = None if current.params is None else np.asarray(current.params)
        vx, vy = current.fn(x, y, t, cp, ops=_NUMPY_OPS)
        return np.stack([np.broadcast_to(vx, x.shape), np.broadcast_to(vy, x.shape)], axis=1).astype(float)
    if xp is np and current.kind == "grid":
        from pronto_jax.ocean.fields import grid_current

        if current.fn is grid_current:  # the gridded spline in numpy (CubicGrid.host)
            x, y, t = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, t)))
            return np.asarray(current.params.uv.host(x.reshape(-1), y.reshape(-1), t.reshape(-1)), dtype=float)
    fn, cp = current.fn, current.params
    vc = jax.vmap(lambda a, b, tt: jnp.stack(fn(a, b, tt, cp)))(jnp.asarray(x), jnp.asarray(y), jnp.asarray(t))
    return vc if xp is jnp else np.asarray(vc)
