"""The optimal control problem: dynamics, costs, constraints and data.

    minimise   Σ_{k<N} h·l(x_k, u_k, t_k, p) + m(x_N, p)
    subject to x_{k+1} = F(x_k, u_k, t_k)   (one Runge-Kutta step of f, see discretize)
               c(x_k, u_k, t_k, p) ≥ 0      (through the approximate barrier)
               x_0 = x0

The functions and the grid size ``N`` define the *shape* of the problem (they
are static under ``jit``); ``x0``, ``T`` and ``params`` are *data* (pytree
leaves), so a solve can be ``vmap``-ped or differentiated over them without
recompiling.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np


def _is_concrete(a) -> bool:
    return not isinstance(a, jax.core.Tracer)


def _as_data(v):
    """Python and numpy numbers become jax arrays (float64 under x64), so that they
    are traced data under ``jit`` rather than constants baked into the trace."""
    if isinstance(v, (int, float, np.ndarray, np.generic)) and not isinstance(v, (bool, np.bool_)):
        return jnp.asarray(v)
    return v


@jax.tree_util.register_pytree_node_class
class Problem:
    """A discrete-time optimal control problem for :func:`pronto_jax.solve`.

    Args:
        dynamics: ``f(x, u, t, params) -> dx/dt``, ``x: (n,)``, ``u: (m,)``.
        running_cost: ``l(x, u, t, params) -> scalar`` (integrated: ``Σ h l``).
        terminal_cost: ``m(x, params) -> scalar``.
        x0: initial state ``(n,)``.
        T: final time (s), ``> 0``.
        N: number of grid steps (``>= 2``), ``h = T/N``.
        params: any pytree of arrays passed to every function.
        constraints: optional ``c(x, u, t, params) -> (k,)``, feasible where
            every entry is ``>= 0``; scale each entry to order one.
        n_inputs: the input dimension ``m`` (needed when no guess is given).
        hockey_stick: ``bool`` or a sequence of ``k`` bools: which constraints
            pass through the hockey stick ``σ`` before the barrier (use it for
            constraints that grow without bound, e.g. obstacle distances).

    All checks that can be made on concrete data are made here and raise
    ``ValueError`` naming the argument.
    """

    def __init__(
        self,
        dynamics: Callable,
        running_cost: Callable,
        terminal_cost: Callable,
        x0,
        T,
        N: int,
        params: Any = None,
        *,
        constraints: Optional[Callable] = None,
        n_inputs: Optional[int] = None,
        hockey_stick=False,
    ):
        for name, fn in (("dynamics", dynamics), ("running_cost", running_cost), ("terminal_cost", terminal_cost)):
            if not callable(fn):
                raise ValueError(f"{name}: expected a callable, got {type(fn).__name__}")
        if constraints is not None and not callable(constraints):
            raise ValueError(f"constraints: expected a callable or None, got {type(constraints).__name__}")
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)):
            raise ValueError(f"N: expected an integer >= 2 (a static grid size), got {N!r}")
        if N < 2:
            raise ValueError(f"N: expected an integer >= 2, got {N}")
        if n_inputs is not None:
            if isinstance(n_inputs, bool) or not isinstance(n_inputs, (int, np.integer)) or n_inputs < 1:
                raise ValueError(f"n_inputs: expected a positive integer, got {n_inputs!r}")
            n_inputs = int(n_inputs)

        try:
            x0 = jnp.asarray(x0, dtype=jnp.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"x0: expected a 1-D array of floats, got {x0!r}") from err
        if x0.ndim != 1 or x0.shape[0] < 1:
            raise ValueError(f"x0: expected a 1-D array (n,), got shape {x0.shape}")
        if _is_concrete(x0) and not np.all(np.isfinite(np.asarray(x0))):
            raise ValueError(f"x0: expected finite values, got {np.asarray(x0)}")
        try:
            T = jnp.asarray(T, dtype=jnp.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"T: expected a positive number of seconds, got {T!r}") from err
        if T.ndim != 0:
            raise ValueError(f"T: expected a scalar, got shape {T.shape}")
        if _is_concrete(T) and not (np.isfinite(np.asarray(T)) and float(np.asarray(T)) > 0.0):
            raise ValueError(f"T: expected a finite final time > 0, got {float(T)}")

        self.dynamics = dynamics
        self.running_cost = running_cost
        self.terminal_cost = terminal_cost
        self.constraints = constraints
        self.x0 = x0
        self.T = T
        self.N = int(N)
        self.params = jax.tree.map(_as_data, params)
        self.n_inputs = n_inputs
        self.hockey_stick = hockey_stick if isinstance(hockey_stick, bool) else tuple(bool(b) for b in hockey_stick)
        if n_inputs is not None:
            self.check_shapes(n_inputs)

    # -- shapes -----------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return int(self.x0.shape[0])

    def check_shapes(self, n_inputs: int) -> int:
        """Evaluate every function abstractly and check its output shape.

        Returns the number of constraints ``k`` (0 without constraints).
        """
        n = self.n_states
        x = jax.ShapeDtypeStruct((n,), jnp.float64)
        u = jax.ShapeDtypeStruct((n_inputs,), jnp.float64)
        t = jax.ShapeDtypeStruct((), jnp.float64)

        def shape_of(name, fn, *args):
            try:
                out = jax.eval_shape(fn, *args)
            except Exception as err:  # the user's function failed on the declared shapes
                raise ValueError(
                    f"{name}: failed on x of shape ({n},) and u of shape ({n_inputs},): {err}"
                ) from err
            if not hasattr(out, "shape"):
                raise ValueError(f"{name}: expected an array, got {type(out).__name__}")
            return tuple(out.shape)

        fshape = shape_of("dynamics", self.dynamics, x, u, t, self.params)
        if fshape != (n,):
            raise ValueError(
                f"dynamics: returns shape {fshape}, expected ({n},) to match x0 of shape ({n},)"
            )
        lshape = shape_of("running_cost", self.running_cost, x, u, t, self.params)
        if lshape != ():
            raise ValueError(f"running_cost: expected a scalar, got shape {lshape}")
        mshape = shape_of("terminal_cost", self.terminal_cost, x, self.params)
        if mshape != ():
            raise ValueError(f"terminal_cost: expected a scalar, got shape {mshape}")
        if self.constraints is None:
            return 0
        cshape = shape_of("constraints", self.constraints, x, u, t, self.params)
        if len(cshape) != 1:
            raise ValueError(f"constraints: expected a 1-D array (k,), got shape {cshape}")
        k = cshape[0]
        if not isinstance(self.hockey_stick, bool) and len(self.hockey_stick) != k:
            raise ValueError(
                f"hockey_stick: expected one bool per constraint ({k}), got {len(self.hockey_stick)}"
            )
        return k

    def hockey_mask(self, k: int) -> np.ndarray:
        if isinstance(self.hockey_stick, bool):
            return np.full((k,), self.hockey_stick)
        return np.asarray(self.hockey_stick, dtype=bool)

    # -- pytree -----------------------------------------------------------------------
    def tree_flatten(self):
        children = (self.x0, self.T, self.params)
        aux = (self.dynamics, self.running_cost, self.terminal_cost, self.constraints,
               self.N, self.n_inputs, self.hockey_stick)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)  # no validation: leaves may be tracers or placeholders
        obj.x0, obj.T, obj.params = children
        (obj.dynamics, obj.running_cost, obj.terminal_cost, obj.constraints,
         obj.N, obj.n_inputs, obj.hockey_stick) = aux
        return obj

    def replace(self, **changes) -> "Problem":
        """A copy with some fields changed (validated like the constructor)."""
        kwargs = dict(
            dynamics=self.dynamics, running_cost=self.running_cost, terminal_cost=self.terminal_cost,
            x0=self.x0, T=self.T, N=self.N, params=self.params, constraints=self.constraints,
            n_inputs=self.n_inputs, hockey_stick=self.hockey_stick,
        )
        unknown = set(changes) - set(kwargs)
        if unknown:
            raise ValueError(f"replace: unknown field(s) {sorted(unknown)}")
        kwargs.update(changes)
        return Problem(**kwargs)

    def __repr__(self) -> str:
        return (f"Problem(n={self.n_states}, m={self.n_inputs}, N={self.N}, T={self.T}, "
                f"constraints={'yes' if self.constraints else 'no'})")
