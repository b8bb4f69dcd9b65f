"""Ocean current fields V_c(x, y, t) in the inertial frame (m/s).

A current is a pure function ``current(x, y, t, cparams) -> (vx, vy)`` of the inertial
position (m) and time (s); its numbers ``cparams`` are data (a pytree), so a jitted solve can
change them without recompiling. Every built-in field is smooth (C^inf), as PRONTO needs.

Built-in kinds (also evaluable by CasADi, for the IPOPT peer solver):

- ``no_current``: V_c = (0, 0), cparams = None.
- ``uniform``:    V_c = (c_x, c_y), cparams = velocity (2,) m/s.
- ``shear_tanh``: V_c = (a tanh(y), 0), cparams = amplitude a (m/s), scalar.
  Example 1 (the thesis of Gonçalves, Pascoal, Aguiar) uses a = -0.8, i.e. V_c = (-0.8 tanh y, 0).

Any other field: ``from_function(fn)`` wraps ``fn(x, y, t) -> (vx, vy)`` (time-varying allowed).

The built-in formulas are written once against a tiny operations namespace ``Ops``
(sin, cos, tanh, sqrt, stack) so that the same code runs on jax.numpy arrays and on CasADi
symbols. ``Ops`` lives here, in the lowest-level module, and the vehicle models reuse it.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "Ops",
    "jnp_ops",
    "casadi_ops",
    "no_current",
    "uniform",
    "shear_tanh",
    "from_function",
    "BUILTIN_KINDS",
    "current_casadi",
    "Current",
]


class Ops(NamedTuple):
    """The elementary functions a model formula may use beyond + - * / and **.

    ``stack(list_of_scalars)`` builds a column vector: ``jnp.stack`` or ``casadi.vertcat``.
    """

    sin: Callable
    cos: Callable
    tanh: Callable
    sqrt: Callable
    stack: Callable


jnp_ops = Ops(sin=jnp.sin, cos=jnp.cos, tanh=jnp.tanh, sqrt=jnp.sqrt, stack=jnp.stack)


@functools.lru_cache(maxsize=None)
def casadi_ops() -> Ops:
    """The CasADi operations (``import casadi`` happens here, lazily); stack = vertcat."""
    import casadi

    return Ops(
        sin=casadi.sin,
        cos=casadi.cos,
        tanh=casadi.tanh,
        sqrt=casadi.sqrt,
        stack=lambda items: casadi.vertcat(*items),
    )


# --------------------------------------------------------------------------- built-in fields


def no_current(x, y, t, cparams=None, *, ops: Ops = jnp_ops):
    """Still water: V_c = (0, 0) m/s. ``cparams`` is ignored (None)."""
    del t, cparams, ops
    return 0.0 * x, 0.0 * y


def uniform(x, y, t, cparams, *, ops: Ops = jnp_ops):
    """Uniform current: V_c = (c_x, c_y) m/s, cparams = (c_x, c_y) of shape (2,)."""
    del t, ops
    return cparams[0] + 0.0 * x, cparams[1] + 0.0 * y


def shear_tanh(x, y, t, cparams, *, ops: Ops = jnp_ops):
    """Shear current across y: V_c = (a tanh(y / 1 m), 0) m/s, cparams = a (m/s), scalar."""
    del t
    return cparams * ops.tanh(y), 0.0 * x


BUILTIN_KINDS: dict[str, Callable] = {
    "none": no_current,
    "uniform": uniform,
    "shear_tanh": shear_tanh,
}


@functools.lru_cache(maxsize=None)
def from_function(fn: Callable) -> Callable:
    """Wrap a user field ``fn(x, y, t) -> (vx, vy)`` (m/s) as a current ``(x, y, t, cparams)``.

    The wrapper ignores cparams. It is cached: the same ``fn`` gives the same wrapper object,
    so solvers that key their compile cache on the dynamics function do not recompile.
    ``fn`` must be written with jax.numpy and be twice differentiable for PRONTO.
    """

    def current(x, y, t, cparams=None):
        del cparams
        vx, vy = fn(x, y, t)
        return vx, vy

    current.__name__ = f"from_function({getattr(fn, '__name__', repr(fn))})"
    current.__wrapped__ = fn
    return current


def _as_floats(tree):
    """Numeric leaves to Python floats / nested lists, so CasADi arithmetic never meets numpy."""
    return jax.tree.map(lambda a: jnp.asarray(a).tolist(), tree)


def current_casadi(kind: str, x, y, t, cparams):
    """Evaluate a built-in field on CasADi symbols (or numbers): returns (vx, vy).

    kind: "none", "uniform" or "shear_tanh"; cparams as for the jax version.  Kind "grid"
    (a gridded current, :mod:`pronto_jax.ocean.fields`) is evaluated by CasADi B-spline interpolants.
    """
    if kind == "grid":  # the field's parameters (pronto_jax.ocean.fields.GridParams) evaluate themselves
        return cparams.casadi(x, y, t)
    if kind not in BUILTIN_KINDS:
        raise ValueError(
            f"current kind {kind!r} has no CasADi form; built-in kinds: {sorted(BUILTIN_KINDS)}"
        )
    return BUILTIN_KINDS[kind](x, y, t, _as_floats(cparams), ops=casadi_ops())


# --------------------------------------------------------------------------- description


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=["params"], meta_fields=["kind", "fn"]
)
@dataclasses.dataclass(frozen=True)
class Current:
    """A current field for the mission layer: a kind, its function and its params (data).

    Unpacks as ``fn, params = Current.uniform(0.2, 0.0)``. A pytree whose only leaves are the
    params, so it can pass through jit / vmap (kind and fn are static).
    """

    kind: str
    fn: Callable
    params: Any

    @classmethod
    def none(cls) -> "Current":
        """Still water."""
        return cls("none", no_current, None)

    @classmethod
    def uniform(cls, vx: float, vy: float) -> "Current":
        """V_c = (vx, vy) m/s everywhere."""
        return cls("uniform", uniform, jnp.array([vx, vy], dtype=jnp.float64))

    @classmethod
    def shear_tanh(cls, amplitude: float) -> "Current":
        """V_c = (amplitude tanh(y), 0) m/s; Example 1 uses amplitude = -0.8."""
        return cls("shear_tanh", shear_tanh, jnp.asarray(amplitude, dtype=jnp.float64))

    @classmethod
    def custom(cls, fn: Callable) -> "Current":
        """Any field ``fn(x, y, t) -> (vx, vy)`` in m/s (jax.numpy, twice differentiable)."""
        return cls("custom", from_function(fn), None)

    def __iter__(self):
        return iter((self.fn, self.params))

    def __call__(self, x, y, t):
        """V_c(x, y, t) = (vx, vy) in m/s."""
        return self.fn(x, y, t, self.params)

    @property
    def field(self):
        """The ``ocean.OceanField`` of a gridded current (None for the other kinds)."""
        return getattr(self.params, "field", None) if self.kind == "grid" else None

    @property
    def has_casadi(self) -> bool:
        """Whether ``casadi`` below works (built-in kinds and gridded currents)."""
        return self.kind in BUILTIN_KINDS or self.kind == "grid"

    def casadi(self, x, y, t):
        """V_c on CasADi symbols; built-in kinds and gridded currents."""
        return current_casadi(self.kind, x, y, t, self.params)
