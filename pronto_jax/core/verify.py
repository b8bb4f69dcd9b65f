"""Verification of a plan: continuous-time re-simulation under its feedback law.

A :class:`~pronto_jax.Solution` is the optimum of the *discrete* problem (zero-order
hold inputs, one explicit Runge-Kutta step per grid interval, constraints checked at
the grid times only).  :func:`resimulate` integrates the *continuous-time* dynamics

    dx/dt = f(x, u(t), t, p),   x(0) = problem.x0,   t in [0, T],

with an adaptive solver (diffrax ``Tsit5`` + ``PIDController``), applying the plan's
feedback law on each interval ``[t_k, t_{k+1})``

    u(t) = u_k + K_k (x_ref(t) − x(t)),   optionally saturated to ``input_bounds``,

where by default (``reference="hold"``) ``x_ref(t) = x_k`` (the law exactly as the
Solution states it).  The law is discontinuous at the grid times, so the step-size
controller is wrapped in ``diffrax.ClipStepSizeController(..., jump_ts=grid)``: every
step ends just before a grid time and the next starts just after it (and the FSAL
stage is re-evaluated), so no step straddles a discontinuity.  The interval used by
the vector field is found by ``searchsorted`` on the same grid array that is given as
``jump_ts``, so the two agree to the last bit.

:func:`check_plan` evaluates the raw constraints on the grid and on the dense
re-simulation samples, and the gap between the plan's states and the re-simulated
ones.  Everything is pure JAX (no host callbacks, no Python loop over time), ``jit``-ed
once per shape and ``jax.vmap``-able over a batch of problems and solutions that share
shapes, e.g. a minimum-time sweep over ``T``::

    checks = jax.vmap(lambda p, s: check_plan(p, s))(problems, solutions)

where ``problems`` is a :class:`~pronto_jax.Problem` whose leaves ``(x0, T, params)``
carry a batch axis (e.g. ``jax.vmap(lambda T: base.replace(T=T))``-built inside the
same vmap, or ``jax.tree.map(lambda *a: jnp.stack(a), *problem_list)``) and
``solutions`` the batched :class:`~pronto_jax.Solution` of that vmap.  The common
pattern is one vmap over solve and check together::

    def solve_and_check(T):
        p = base.replace(T=T)
        s = pronto_jax.solve(p, guess)
        return s, check_plan(p, s)

    sols, checks = jax.vmap(solve_and_check)(Ts)
    summarize(checks)          # host side: dict of lists of floats / bools
    is_valid(checks)           # (B,) bool, pure JAX

(``Problem.replace`` works on traced values too, under ``jit``, ``vmap`` and
``grad``: it validates what is concrete and skips the checks of traced data.)

Failures are reported, never raised: a re-simulation that does not finish (step
budget exhausted, step size collapsed, non-finite states) has ``ok = False`` and
finite arrays (non-finite samples are replaced by the last finite one).

Caveat of the default law: inside an interval the state moves away from ``x_k`` by the
plan's own motion, ``x(t) − x_k ≈ (t − t_k) f``, and the law ``u_k + K_k (x_k − x(t))``
reacts to that motion as if it were an error.  The re-simulation therefore differs
from the plan by ``O(h)`` (first order in the grid step) whenever ``K ≠ 0``, even for
a perfect plan.  ``reference="hermite"`` instead tracks the cubic Hermite interpolant
of the plan inside each interval (end values ``x_k, x_{k+1}``, end slopes
``f(x_k, u_k, t_k)``, ``f(x_{k+1}, u_k, t_{k+1})``, i.e. the zero-order-hold motion),
so that on a perfect plan the feedback term is ``O(h^4)`` and the re-simulation agrees
with the plan to the order of its Runge-Kutta step, feedback or not.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import discretize
from pronto_jax.core.problem import Problem

REFERENCES = ("hold", "hermite")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Resimulation:
    """A continuous-time re-simulation of a plan (see :func:`resimulate`).

    t (M,) sample times, ``M = N·samples_per_step + 1``: every grid time and
    ``samples_per_step − 1`` equally spaced interior points per interval
    (``t[k·samples_per_step] == t_k`` exactly);
    x (M, n) the re-simulated states; u (M, m) the (saturated) feedback input at the
    samples (at a grid time the interval that starts there, at T the last one);
    x_at_grid (N+1, n) the states at the grid times (``x[::samples_per_step]``);
    ok (bool) the adaptive solve finished successfully with finite states;
    num_steps (int) accepted steps taken by the adaptive solver.
    """

    t: jax.Array
    x: jax.Array
    u: jax.Array
    x_at_grid: jax.Array
    ok: jax.Array
    num_steps: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanCheck:
    """The checks of a plan (see :func:`check_plan`); every field is an array.

    grid_constraint_min: min over k < N and j of c_j(x_k, u_k, t_k) (+inf without
        constraints); grid_constraint_mins (k,) per constraint;
    resim_constraint_min, resim_constraint_mins (k,): the same on the dense
        re-simulation samples (re-simulated x(t), feedback u(t); u_{N−1}'s interval at T);
        a non-finite constraint value counts as −inf (violated);
    discretisation_gap: max over the grid times of ``|x_resim(t_k) − x_k|_∞``
        (k = 0 … N, so a perturbed x0 shows up at k = 0);
    terminal_gap: ``|x_resim(T) − x_N|_∞``;
    resim_ok: the re-simulation finished with finite states;
    finite: the plan's x and u are finite.
    """

    grid_constraint_min: jax.Array
    grid_constraint_mins: jax.Array
    resim_constraint_min: jax.Array
    resim_constraint_mins: jax.Array
    discretisation_gap: jax.Array
    terminal_gap: jax.Array
    resim_ok: jax.Array
    finite: jax.Array


# -- helpers ----------------------------------------------------------------------------


def _forward_fill(a):
    """Rows of ``a (M, ...)`` that are not all finite become the last finite row (zeros
    before the first one).  Gather-based, no scan."""
    rows = a.reshape(a.shape[0], -1)
    good = jnp.all(jnp.isfinite(rows), axis=1)
    idx = jnp.arange(a.shape[0])
    last = jax.lax.cummax(jnp.where(good, idx, -1), axis=0)
    filled = a[jnp.maximum(last, 0)]
    keep = (last >= 0).reshape((-1,) + (1,) * (a.ndim - 1))
    return jnp.where(keep, filled, jnp.zeros_like(a))


def _sample_times(t_grid, S: int):
    """Grid times plus ``S − 1`` interior points per interval; ``(N·S + 1,)``."""
    frac = jnp.arange(S) / S  # (S,)
    inner = t_grid[:-1, None] + frac[None, :] * (t_grid[1:] - t_grid[:-1])[:, None]
    inner = inner.at[:, 0].set(t_grid[:-1])  # bit-exact grid times
    return jnp.concatenate([inner.reshape(-1), t_grid[-1:]])


def _hermite(s, h, x0, x1, f0, f1):
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * x0 + (s3 - 2 * s2 + s) * h * f0
            + (-2 * s3 + 3 * s2) * x1 + (s3 - s2) * h * f1)


def _law(t_grid, xp, up, K, f0, f1, lo, hi, hermite):
    """``u_of(k, t, x)``: the feedback law of interval ``k`` (saturated), and
    ``interval(t, side)``: the interval of ``t`` on the grid."""
    N = up.shape[0]

    def u_of(k, t, x):
        hk = t_grid[k + 1] - t_grid[k]
        s = (t - t_grid[k]) / hk
        xr = jnp.where(hermite, _hermite(s, hk, xp[k], xp[k + 1], f0[k], f1[k]), xp[k])
        return jnp.clip(up[k] + K[k] @ (xr - x), lo, hi)

    def interval(t, side):
        return jnp.clip(jnp.searchsorted(t_grid, t, side=side) - 1, 0, N - 1)

    return u_of, interval


def diffrax_ready():
    """diffrax, imported, with the eager operations of its tracing already compiled.

    Imported here, not at the top: a process that loads its compiled plans never needs it
    (about 1 s of a fresh process's start).  Its Runge-Kutta step checks its constant
    result with ``diffrax.is_okay`` while being traced, which runs (and so compiles) two
    tiny computations.  Run while at most one of a plan's programs compiles in the background
    (:func:`pronto_jax.missions.programs.prepare_single`), they take milliseconds; while two
    compile, they wait seconds for XLA's busy compile threads.
    """
    import diffrax

    diffrax.is_okay(diffrax.RESULTS.successful)
    return diffrax


@functools.partial(jax.jit, static_argnames=("f", "N", "samples_per_step", "max_steps"))
def _resimulate(f, N, x0, T, p, x_plan, u_plan, K, lo, hi, rtol, atol, hermite, *,
                samples_per_step, max_steps):
    # Keyed on the dynamics and the shapes only (not on costs or constraints), so
    # problems that differ in those share one compilation.
    t_grid, h = discretize.grid(T, N)
    f0 = jax.vmap(f, (0, 0, 0, None))(x_plan[:-1], u_plan, t_grid[:-1], p)
    f1 = jax.vmap(f, (0, 0, 0, None))(x_plan[1:], u_plan, t_grid[1:], p)
    u_of, interval = _law(t_grid, x_plan, u_plan, K, f0, f1, lo, hi, hermite)

    def vector_field(t, x, args):
        # side="left": a stage landing exactly on t_k (k >= 1) can only come from the
        # step that ends there, i.e. from interval k − 1 (steps start at nextafter(t_k)).
        k = interval(t, "left")
        return f(x, u_of(k, t, x), t, p)

    ts = _sample_times(t_grid, samples_per_step)
    diffrax = diffrax_ready()

    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=rtol, atol=atol), jump_ts=t_grid[1:-1])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax.Tsit5(), t0=t_grid[0], t1=t_grid[-1],
        dt0=h / samples_per_step, y0=x0, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller, max_steps=max_steps, throw=False)
    xs_raw = sol.ys
    finite = jnp.all(jnp.isfinite(xs_raw))
    ok = (sol.result == diffrax.RESULTS.successful) & finite
    xs = _forward_fill(xs_raw)
    ks = interval(ts, "right")  # at t_k the interval that starts there; at T the last one
    us = _forward_fill(jax.vmap(u_of)(ks, ts, xs))
    return Resimulation(t=ts, x=xs, u=us, x_at_grid=xs[::samples_per_step], ok=ok,
                        num_steps=sol.stats["num_accepted_steps"])


def _concrete(a) -> bool:
    return not isinstance(a, jax.core.Tracer)


def _bounds(input_bounds, m):
    if input_bounds is None:  # clip to ±inf is the identity: one compilation either way
        return jnp.full((m,), -jnp.inf, jnp.float64), jnp.full((m,), jnp.inf, jnp.float64)
    try:
        lo, hi = input_bounds
    except (TypeError, ValueError) as err:
        raise ValueError("input_bounds: expected a pair (lo (m,), hi (m,)) or None") from err
    lo = jnp.broadcast_to(jnp.asarray(lo, dtype=jnp.float64), (m,))
    hi = jnp.broadcast_to(jnp.asarray(hi, dtype=jnp.float64), (m,))
    if _concrete(lo) and _concrete(hi) and not np.all(np.asarray(lo) <= np.asarray(hi)):
        raise ValueError(f"input_bounds: expected lo <= hi, got lo={np.asarray(lo)}, hi={np.asarray(hi)}")
    return lo, hi


def resimulate(problem: Problem, solution, *, samples_per_step: int = 4, rtol: float = 1e-8,
               atol: float = 1e-8, max_steps: Optional[int] = None, input_bounds=None,
               reference: str = "hold") -> Resimulation:
    """Integrate the continuous-time dynamics under the plan's feedback law.

    Args:
        problem: the :class:`Problem` (its ``x0`` is the initial state: pass
            ``problem.replace(x0=...)`` to re-simulate from a perturbed start).
        solution: a :class:`Solution` (or any pytree with ``x (N+1, n)``,
            ``u (N, m)``, ``K (N, m, n)``).
        samples_per_step: samples per grid interval (``>= 1``); the output has
            ``N·samples_per_step + 1`` samples.
        rtol, atol: tolerances of the adaptive Tsit5 solve (PIDController).
        max_steps: step budget of the adaptive solve (default ``16·N + 4096``); when
            it runs out the result has ``ok = False``.
        input_bounds: ``None`` or ``(lo (m,), hi (m,))``: the feedback input is
            saturated (``clip``) before it enters the dynamics.
        reference: ``"hold"`` (default): ``u = u_k + K_k (x_k − x(t))``;
            ``"hermite"``: ``u = u_k + K_k (x̂_k(t) − x(t))`` with ``x̂_k`` the cubic
            Hermite interpolant of the plan on the interval (see the module notes).

    Returns a :class:`Resimulation`.  Pure JAX: ``jit``/``vmap``-able over the
    problem's data and the solution.  Compiled once per (dynamics, N, n, m,
    samples_per_step, max_steps); tolerances, bounds and ``reference`` are data.
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"problem: expected a pronto_jax.Problem, got {type(problem).__name__}")
    if isinstance(samples_per_step, bool) or not isinstance(samples_per_step, (int, np.integer)) \
            or samples_per_step < 1:
        raise ValueError(f"samples_per_step: expected a positive integer, got {samples_per_step!r}")
    for name, v in (("rtol", rtol), ("atol", atol)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not (math.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
    N, n = problem.N, problem.n_states
    if max_steps is None:
        max_steps = 16 * N + 4096
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < N:
        raise ValueError(f"max_steps: expected an integer >= N = {N}, got {max_steps!r}")
    if reference not in REFERENCES:
        raise ValueError(f"reference: expected one of {REFERENCES}, got {reference!r}")
    x, u, K = (jnp.asarray(solution.x, jnp.float64), jnp.asarray(solution.u, jnp.float64),
               jnp.asarray(solution.K, jnp.float64))
    if x.ndim != 2 or x.shape != (N + 1, n):
        raise ValueError(f"solution.x: expected shape ({N + 1}, {n}), got {x.shape}")
    if u.ndim != 2 or u.shape[0] != N:
        raise ValueError(f"solution.u: expected shape ({N}, m), got {u.shape}")
    m = u.shape[1]
    if K.shape != (N, m, n):
        raise ValueError(f"solution.K: expected shape ({N}, {m}, {n}), got {K.shape}")
    # rtol, atol are data (no recompilation per tolerance); the rest is static.
    lo, hi = _bounds(input_bounds, m)
    return _resimulate(problem.dynamics, N, problem.x0, problem.T, problem.params, x, u, K, lo, hi,
                       jnp.asarray(float(rtol), jnp.float64), jnp.asarray(float(atol), jnp.float64),
                       jnp.asarray(reference == "hermite"),
                       samples_per_step=int(samples_per_step), max_steps=int(max_steps))


# -- checks -----------------------------------------------------------------------------


def _constraint_mins(c, xs, us, ts, p):
    if c is None:
        return jnp.full((0,), jnp.inf), jnp.array(jnp.inf)
    vals = jax.vmap(c, (0, 0, 0, None))(xs, us, ts, p)  # (M, k)
    vals = jnp.where(jnp.isnan(vals), -jnp.inf, vals)
    mins = jnp.min(vals, axis=0)
    return mins, jnp.min(mins, initial=jnp.inf)


@jax.jit
def _check(problem: Problem, x, u, resim: Resimulation) -> PlanCheck:
    N = problem.N
    t_grid, _ = discretize.grid(problem.T, N)
    c, p = problem.constraints, problem.params
    gmins, gmin = _constraint_mins(c, x[:-1], u, t_grid[:-1], p)
    rmins, rmin = _constraint_mins(c, resim.x, resim.u, resim.t, p)
    gaps = jnp.max(jnp.abs(resim.x_at_grid - x), axis=1)
    gaps = jnp.where(jnp.isnan(gaps), jnp.inf, gaps)
    return PlanCheck(
        grid_constraint_min=gmin, grid_constraint_mins=gmins,
        resim_constraint_min=rmin, resim_constraint_mins=rmins,
        discretisation_gap=jnp.max(gaps), terminal_gap=gaps[-1],
        resim_ok=resim.ok, finite=jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u)),
    )


def check_plan(problem: Problem, solution, resim: Optional[Resimulation] = None,
               **resim_kwargs) -> PlanCheck:
    """Check a plan on its grid and on its continuous-time re-simulation.

    ``resim``: a :class:`Resimulation` of this plan, or ``None`` to make one with
    :func:`resimulate` (``resim_kwargs`` are passed to it).  Returns a
    :class:`PlanCheck` (a pytree of arrays); pure JAX, ``vmap``-able (see the module
    notes for the batch pattern).  The constraint checks use the raw constraints
    (no barrier, no hockey stick).
    """
    if resim is None:
        resim = resimulate(problem, solution, **resim_kwargs)
    elif resim_kwargs:
        raise ValueError(f"check_plan: resim given, so {sorted(resim_kwargs)} would be ignored")
    return _check(problem, jnp.asarray(solution.x, jnp.float64), jnp.asarray(solution.u, jnp.float64),
                  resim)


def is_valid(check: PlanCheck, *, constraint_tol: float = 0.0, gap_tol: float = math.inf):
    """``bool`` array: finite plan, re-simulation ok, every constraint ``>= −constraint_tol``
    on the grid and on the re-simulation, ``discretisation_gap <= gap_tol``.  Pure JAX."""
    return (check.finite & check.resim_ok
            & (check.grid_constraint_min >= -constraint_tol)
            & (check.resim_constraint_min >= -constraint_tol)
            & (check.discretisation_gap <= gap_tol))


def summarize(check: PlanCheck) -> dict:
    """Host side: the check as a dict of Python floats / bools (lists for a batch, and
    lists for the per-constraint minima).  ``+inf`` stays ``float('inf')`` (no
    constraints); ``json.dumps`` writes it as ``Infinity``."""
    out = {}
    for field in dataclasses.fields(check):
        a = np.asarray(getattr(check, field.name))
        if a.dtype == bool:
            out[field.name] = a.tolist()
        else:
            out[field.name] = a.astype(float).tolist()
    return out
