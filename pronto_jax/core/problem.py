"""The optimal control problem: dynamics, costs, constraints and data.

    minimise   Σ_{k<N} h·l(x_k, u_k, t_k, p) + m(x_N, p)
    subject to x_{k+1} = F(x_k, u_k, t_k)   (one Runge-Kutta step of f, see discretize)
               c(x_k, u_k, t_k, p) ≥ 0      (through the approximate barrier)
               g(x_N, p) ≥ 0                (terminal constraints, through the barrier)
               x_0 = x0

``free`` names data that are decision variables too (the final time ``T``, scalar
entries of ``params``), each within bounds (see :mod:`pronto_jax.core.free`).

The functions and the grid size ``N`` define the *shape* of the problem (they
are static under ``jit``); ``x0``, ``T`` and ``params`` are *data* (pytree
leaves), so a solve can be ``vmap``-ped or differentiated over them without
recompiling.
"""
from __future__ import annotations

import weakref
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import discretize
from pronto_jax.runtime import memory


def _is_concrete(a) -> bool:
    return not isinstance(a, jax.core.Tracer)


def _as_data(v):
    """Python and numpy numbers become jax arrays (float64 under x64), so that they
    are traced data under ``jit`` rather than constants baked into the trace."""
    if isinstance(v, (int, float, np.ndarray, np.generic)) and not isinstance(v, (bool, np.bool_)):
        return jnp.asarray(v)
    return v


def _index_list(v, what, arg="separable"):
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__iter__"):
        raise ValueError(f"{arg}: expected {what} as a sequence of integers, got {v!r}")
    out = []
    for i in v:
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"{arg}: expected {what} as a sequence of integers, got {v!r}")
        out.append(int(i))
    return tuple(out)


def _check_border_arg(border, separable):
    """``border`` validated and made hashable: ``(states, inputs)`` int tuples (None: no border)."""
    if border is None:
        return None
    if separable is None:
        raise ValueError("border: expected separable blocks beside it (a border borders blocks), got separable=None")
    if isinstance(border, (str, bytes, dict)) or not hasattr(border, "__len__") or len(border) != 2:
        raise ValueError(f"border: expected a pair (state_indices, input_indices), got {border!r}")
    return (_index_list(border[0], "the border's state indices", "border"),
            _index_list(border[1], "the border's input indices", "border"))


def _check_separable_arg(separable, n: int, m: Optional[int], border=None):
    """``separable`` validated and made hashable: a tuple of ``(states, inputs)`` int tuples.

    Hashable because it is static: part of the pytree's aux data (the jit cache key).
    Without ``n_inputs`` the input indices must still partition ``range(M)`` for the
    ``M`` inputs they name; the discretization re-checks against the actual ``m``.
    """
    if separable is None:
        return None
    if isinstance(separable, (str, bytes, dict)) or not hasattr(separable, "__iter__"):
        raise ValueError(f"separable: expected None or a sequence of (state_indices, input_indices) "
                         f"pairs, got {type(separable).__name__}")
    blocks = []
    for b, blk in enumerate(separable):
        if isinstance(blk, (str, bytes, dict)) or not hasattr(blk, "__len__") or len(blk) != 2:
            raise ValueError(f"separable: expected block {b} as a pair (state_indices, input_indices), got {blk!r}")
        xs = _index_list(blk[0], f"the state indices of block {b}")
        us = _index_list(blk[1], f"the input indices of block {b}")
        if not xs and not us:
            raise ValueError(f"separable: expected block {b} to have at least one state or input, got neither")
        blocks.append((xs, us))
    if not blocks:
        raise ValueError("separable: expected at least one block, got an empty sequence")
    xs = sorted([i for blk in blocks for i in blk[0]] + list(border[0] if border else ()))
    us = sorted([j for blk in blocks for j in blk[1]] + list(border[1] if border else ()))
    with_border = " or the border" if border else ""
    if xs != list(range(n)):
        raise ValueError(f"separable: expected the state indices to partition range({n}) (every state of "
                         f"x0 in exactly one block{with_border}), got {xs}")
    mm = len(us) if m is None else m
    if us != list(range(mm)):
        raise ValueError(f"separable: expected the input indices to partition range({mm}) (every input in "
                         f"exactly one block{with_border}), got {us}")
    return tuple(blocks)


#: ``jax.jit`` of each problem's dynamics seen (:func:`traced_once`), dropped with the function.
_JITTED = weakref.WeakKeyDictionary()


def traced_once(fn):
    """``fn`` (a problem's dynamics) as a ``jax.jit`` function, one per ``fn``.

    A solve calls ``f`` at every RK stage and differentiates it several ways, and a plan's coarse
    and full-grid solves and its verification call it again.  Called as a jitted function,
    ``f`` is traced once for its per-step shapes, and JAX keeps each derivative of that trace
    (jvp, vmap, transpose) for the next call site instead of running the Python again: the
    second solve program of a plan traces in two thirds of the time, and XLA inlines the calls.
    Only the dynamics: the costs and constraints wrapped alike made Examples 2 and 3 solve 5-7 %
    slower warm (more of their intermediate values kept for the derivatives), for little
    tracing saved; their per-step derivatives are jitted whole instead
    (``derivatives._per_step``).  :meth:`Problem.check_shapes` evaluates the dynamics through it too, so
    that check's trace is the solve's.  A function that cannot be weakly referenced is left as
    it is.
    """
    if fn is None:
        return None
    try:
        jitted = _JITTED.get(fn)
        if jitted is None:
            jitted = _JITTED[fn] = jax.jit(fn)
        return jitted
    except TypeError:  # not weakly referenceable, or unhashable
        return fn


#: Functions and shapes :meth:`Problem.check_shapes` has checked, with their number of
#: constraints (the oldest dropped past :data:`_SHAPES_MAX`).
_SHAPES_CHECKED: dict = {}
_SHAPES_MAX = 64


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
        separable: optional block structure of ``dynamics``: a sequence of pairs
            ``(state_indices, input_indices)`` declaring that the rows
            ``state_indices`` of ``f`` depend only on those states and inputs (and
            on ``t`` and ``params``), e.g. one pair per vehicle of a stacked fleet.
            The blocks must partition ``range(n)`` and ``range(m)`` (a block may have
            no inputs).  The derivatives of ``f`` and of the RK step are then
            computed block by block: ``W`` (the widest block's states + inputs)
            coloured directional derivatives instead of ``n + m``, and small
            per-block matrix products instead of dense ones (O(V) instead of
            O(V²) or worse for V stacked vehicles).  The declaration is trusted: if
            ``f`` is *not* separable so, the derivatives (and hence the solve) are
            wrong; :func:`check_separable` tests it at given points.
        border: optional ``(state_indices, input_indices)`` beside ``separable``: states and
            inputs that every block's rows may depend on too, whose own rows depend only on
            them (an arrow structure: e.g. a reference and the copies of a vehicle that track it,
            :mod:`pronto_jax.missions.robust`).  Blocks and border then partition the states and
            inputs; the derivatives take ``W`` = own + border states and inputs coloured
            directions, block by block, the border's part summed over the blocks.  The
            declaration covers the running cost and the constraints too: each of their terms
            depends on one block's and the border's variables (no term couples two blocks), so
            the running cost's Hessian is coloured the same way.
        terminal_constraints: optional ``g(x, params) -> (r,)`` on the final state,
            feasible where every entry is ``>= 0`` (scaled to order one); they enter
            the terminal cost as ``ε Σ_j β_δ(g_j)`` at the solver's barrier ``ε, δ``
            (e.g. ``r² − ‖p − p_goal‖²`` normalised: arrive within ``r`` of a goal).
        free: optional ``{name: (lo, hi)}``: free static parameters, solved for with
            the trajectory in the same Newton iterations (:mod:`pronto_jax.core.free`):
            ``"T"`` (the final time: minimum time with a running cost of 1) or a key
            of a dict ``params`` holding a scalar.  Their values in the problem are
            the initial guess (moved inside the bounds); the bounds enter the cost as
            the barrier of the normalised distances to them.  The solution's
            ``theta`` holds the optimum.

    All checks that can be made on concrete data are made here and raise
    ``ValueError`` naming the argument; with ``n_inputs`` given, so is a grid too
    large for the memory available (:meth:`check_memory`, :mod:`pronto_jax.runtime.memory`).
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
        separable=None,
        terminal_constraints: Optional[Callable] = None,
        free=None,
        border=None,
    ):
        for name, fn in (("dynamics", dynamics), ("running_cost", running_cost), ("terminal_cost", terminal_cost)):
            if not callable(fn):
                raise ValueError(f"{name}: expected a callable, got {type(fn).__name__}")
        if constraints is not None and not callable(constraints):
            raise ValueError(f"constraints: expected a callable or None, got {type(constraints).__name__}")
        if terminal_constraints is not None and not callable(terminal_constraints):
            raise ValueError(f"terminal_constraints: expected a callable or None, "
                             f"got {type(terminal_constraints).__name__}")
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
        self.border = _check_border_arg(border, separable)
        self.separable = _check_separable_arg(separable, self.n_states, n_inputs, self.border)
        self.terminal_constraints = terminal_constraints
        from pronto_jax.core.free import check_free  # (free imports descent, which imports nothing of ours)
        self.free = check_free(free, self.params)
        if self.free is not None:
            for name, lo, hi in self.free:
                v = self.T if name == "T" else self.params[name]
                if _is_concrete(v) and not (lo <= float(v) <= hi):
                    raise ValueError(f"free: the initial value of {name!r} ({float(v)}) is outside its bounds "
                                     f"[{lo}, {hi}]")
        if n_inputs is not None:
            memory.check_fits(self.N, self.n_states, n_inputs, self.check_shapes(n_inputs))

    # -- shapes -----------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return int(self.x0.shape[0])

    def check_shapes(self, n_inputs: int) -> int:
        """Evaluate every function abstractly and check its output shape.

        Returns the number of constraints ``k`` (0 without constraints).  The same functions
        (the same objects) on the same shapes of ``x``, ``u`` and the parameters are checked
        once (:data:`_SHAPES_CHECKED`): a mission's problem is built, replaced and solved with
        the same functions, and tracing a large mission's functions takes a tenth of a second.
        """
        leaves, tree = jax.tree.flatten(self.params)
        key = (self.dynamics, self.running_cost, self.terminal_cost, self.terminal_constraints, self.constraints,
               self.n_states, int(n_inputs), tree,
               tuple((tuple(np.shape(a)), str(getattr(a, "dtype", type(a).__name__))) for a in leaves))
        try:
            k = _SHAPES_CHECKED.get(key)
        except TypeError:  # an unhashable function or parameter tree: checked every time
            key, k = None, None
        if k is None:
            k = self._check_shapes(n_inputs)
            if key is not None:
                if len(_SHAPES_CHECKED) >= _SHAPES_MAX:
                    _SHAPES_CHECKED.pop(next(iter(_SHAPES_CHECKED)))
                _SHAPES_CHECKED[key] = k
        if not isinstance(self.hockey_stick, bool) and len(self.hockey_stick) != k:
            raise ValueError(
                f"hockey_stick: expected one bool per constraint ({k}), got {len(self.hockey_stick)}"
            )
        return k

    def _check_shapes(self, n_inputs: int) -> int:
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

        fshape = shape_of("dynamics", traced_once(self.dynamics), x, u, t, self.params)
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
        if self.terminal_constraints is not None:
            gshape = shape_of("terminal_constraints", self.terminal_constraints, x, self.params)
            if len(gshape) != 1:
                raise ValueError(f"terminal_constraints: expected a 1-D array (r,), got shape {gshape}")
        if self.constraints is None:
            return 0
        cshape = shape_of("constraints", self.constraints, x, u, t, self.params)
        if len(cshape) != 1:
            raise ValueError(f"constraints: expected a 1-D array (k,), got shape {cshape}")
        return cshape[0]

    def check_memory(self, n_inputs: Optional[int] = None, *, integrator="rk4", batch: int = 1) -> int:
        """Raise ``ValueError`` naming ``N`` if ``batch`` solves of this problem cannot fit in the
        memory available now (:func:`pronto_jax.runtime.memory.check_fits`); returns the estimate (bytes).

        ``n_inputs`` defaults to the problem's; ``integrator`` as in :class:`Options`.  The
        constructor makes this check (with RK4) when ``n_inputs`` is given.
        """
        m = self.n_inputs if n_inputs is None else n_inputs
        if m is None:
            raise ValueError("n_inputs: needed to estimate the memory of a solve")
        stages = len(discretize.tableau(integrator).b)
        return memory.check_fits(self.N, self.n_states, m, self.check_shapes(m), stages=stages, batch=batch)

    def hockey_mask(self, k: int) -> np.ndarray:
        if isinstance(self.hockey_stick, bool):
            return np.full((k,), self.hockey_stick)
        return np.asarray(self.hockey_stick, dtype=bool)

    # -- pytree -----------------------------------------------------------------------
    def tree_flatten(self):
        children = (self.x0, self.T, self.params)
        aux = (self.dynamics, self.running_cost, self.terminal_cost, self.constraints,
               self.N, self.n_inputs, self.hockey_stick, self.separable, self.terminal_constraints, self.free,
               self.border)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)  # no validation: leaves may be tracers or placeholders
        obj.x0, obj.T, obj.params = children
        (obj.dynamics, obj.running_cost, obj.terminal_cost, obj.constraints,
         obj.N, obj.n_inputs, obj.hockey_stick, obj.separable, obj.terminal_constraints, obj.free, obj.border) = aux
        return obj

    def replace(self, **changes) -> "Problem":
        """A copy with some fields changed (validated like the constructor)."""
        kwargs = dict(
            dynamics=self.dynamics, running_cost=self.running_cost, terminal_cost=self.terminal_cost,
            x0=self.x0, T=self.T, N=self.N, params=self.params, constraints=self.constraints,
            n_inputs=self.n_inputs, hockey_stick=self.hockey_stick, separable=self.separable,
            terminal_constraints=self.terminal_constraints, free=self.free, border=self.border,
        )
        unknown = set(changes) - set(kwargs)
        if unknown:
            raise ValueError(f"replace: unknown field(s) {sorted(unknown)}")
        kwargs.update(changes)
        return Problem(**kwargs)

    def __repr__(self) -> str:
        return (f"Problem(n={self.n_states}, m={self.n_inputs}, N={self.N}, T={self.T}, "
                f"constraints={'yes' if self.constraints else 'no'}"
                + (", terminal constraints" if self.terminal_constraints else "")
                + (f", free={[f[0] for f in self.free]}" if self.free else "")
                + (f", separable={len(self.separable)} blocks" if self.separable else "")
                + (f", border={len(self.border[0])} states" if self.border else "") + ")")


def check_separable(problem: Problem, x, u, t=0.0, *, rtol: float = 1e-12):
    """Check ``problem.separable`` against the dense Jacobian of ``dynamics`` at given points.

    ``x (n,)`` or ``(K, n)``, ``u (m,)`` or ``(K, m)``: the points (e.g. a guess or a
    solution's trajectory); ``t`` a scalar or ``(K,)``.  Raises ``ValueError`` naming
    ``separable`` if ``f_z`` has an entry above ``rtol · max|f_z|`` outside the declared
    blocks at any point; returns that largest off-block entry otherwise.  A point check
    cannot prove separability (a cross term may vanish there), but it catches a wrong
    declaration cheaply; use points with moving vehicles, not a fleet at rest.
    """
    if problem.separable is None:
        return 0.0
    x = jnp.atleast_2d(jnp.asarray(x, dtype=jnp.float64))
    u = jnp.atleast_2d(jnp.asarray(u, dtype=jnp.float64))
    if x.shape[0] != u.shape[0]:
        raise ValueError(f"u: expected as many points as x ({x.shape[0]}), got {u.shape[0]}")
    n, m = x.shape[1], u.shape[1]
    t = jnp.broadcast_to(jnp.asarray(t, dtype=jnp.float64), (x.shape[0],))
    lay = discretize._layout_for(discretize.structure(problem), n, m)
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda z, tt, p: problem.dynamics(z[:n], z[n:], tt, p)), (0, 0, None)))
    fz = np.asarray(jac(jnp.concatenate([x, u], axis=1), t, problem.params))
    pad = (lay.row_index.size * lay.z_index.shape[1] if isinstance(lay, discretize.BorderLayout)
           else lay.x_index.size * (lay.nx + lay.nu))  # the index of the zero appended off the blocks
    off = lay.dense_fz == pad
    worst = float(np.max(np.abs(fz[:, off]), initial=0.0))
    scale = float(np.max(np.abs(fz), initial=0.0))
    if not np.isfinite(worst) or worst > rtol * max(scale, 1e-300):
        k, i, j = np.unravel_index(np.argmax(np.where(off, np.abs(fz), -1.0)), fz.shape)
        zname = f"x[{j}]" if j < n else f"u[{j - n}]"
        raise ValueError(f"separable: the declared blocks do not match the dynamics: row {i} of f depends "
                         f"on {zname} (|df/dz| = {abs(fz[k, i, j]):.3g} at point {k}), outside its block")
    return worst
