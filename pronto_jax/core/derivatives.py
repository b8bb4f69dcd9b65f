"""The discrete problem of a :class:`Problem` and its derivatives over the grid.

Every derivative the solver, the sensitivities (``sensitivity``) and the
profiler (``pronto-bench``) need is computed here, once:

* :func:`discretization`: the grid ``t_k = k h``, the step map ``F`` (one RK step,
  ``discretize``), the running cost ``L = l + ε Σ_j β_δ(c_j)`` (barrier included),
  the terminal cost ``m``, the objective ``J`` and the raw objective (no barrier);
* :func:`linearize`: ``A_k = ∂F/∂x``, ``B_k = ∂F/∂u`` and the RK stages, stage by
  stage (``discretize.rk_linearize``);
* :func:`gradients`: ``h∇ₓL_k``, ``h∇ᵤL_k`` and ``∇m(x_N)``;
* :func:`running_hessian`: ``∇²_{(x,u)}(h L_k)``;
* :func:`weighted_hessian`: ``∇²_{(x,u)}(q_{k+1}ᵀ F_k)`` for given costates, from
  the stages (the second-order adjoint, ``discretize.rk_weighted_hessian``);
* :func:`terminal_hessian`: ``∇²m̃(x_N)`` (``m̃`` the terminal cost with the barrier of the
  terminal constraints and of free parameters' bounds, ``Discretization.terminal_cost``);
* :func:`newton_weights`: ``W_k = ∇²(h L_k + q_{k+1}ᵀ F_k)``, ``∇²(h L_k)`` and ``∇²m``;
* :func:`costate`: the open-loop multipliers ``λ_N = ∇m``, ``λ_k = h∇ₓL_k + A_kᵀλ_{k+1}``.

All are ``vmap``-s over the grid points (no Python loop per step).
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import discretize, free
from pronto_jax.core.barrier import barrier, hockey_stick
from pronto_jax.core.linalg import tmv
from pronto_jax.core.problem import Problem, traced_once


class Discretization(NamedTuple):
    """The discrete problem's pieces built from a Problem (traced inside jit)."""

    t: jax.Array  # (N+1,)
    h: jax.Array
    step: Callable  # F(x, u, t_k)
    running: Callable  # L(x, u, t_k, eps, delta), barrier included
    terminal: Callable  # m(x)
    cost: Callable  # J(x, u, eps, delta)
    raw_constraints: Optional[Callable]  # c(x, u, t_k), or None
    linearize: Callable  # (x, u, t_k) -> (A, B, Stages)
    weighted_hessian: Callable  # (Stages, u, t_k, q) -> ∇²(qᵀF)
    raw_cost: Callable  # J without the barrier: (x, u) -> Σ h l + m
    terminal_cost: Callable  # m̃(x, eps, delta): m + ε Σ β_δ(g) (terminal constraints) + b(θ) (free θ bounds)
    running_grad: Callable  # (x, u, t_k, eps, delta) -> (∇ₓL, ∇ᵤL)
    running_hessian: Callable  # (xu, t_k, eps, delta) -> ∇²_{(x,u)}(h L)
    tableau: Optional[discretize.Tableau] = None  # the RK step's (for the θ derivatives, stage by stage)


class _ByValue:
    """A static argument of a ``jax.jit`` that holds arrays (an RK tableau), hashed by value."""

    def __init__(self, value):
        self.value = value
        self._key = tuple((v.shape, v.dtype.str, v.tobytes()) if isinstance(v, np.ndarray) else v for v in value)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _ByValue) and self._key == other._key


def _running_value(x, u, tk, eps, delta, p, l, c, mask):
    """``L = l + ε Σ_j β_δ(c_j)`` at one grid point (``mask``: hockey stick first)."""
    val = l(x, u, tk, p)
    if c is not None:
        z = c(x, u, tk, p)
        if any(mask):
            z = jnp.where(np.asarray(mask, dtype=bool), hockey_stick(z), z)
        val = val + eps * jnp.sum(barrier(z, delta))
    return val


# The per-step derivatives as jitted functions of the problem's functions (static) and of the
# step's values: JAX keeps the trace of each for its per-step shapes, so that the solves of a
# plan (the coarse and the full grid: other N, the same per-step shapes), its verification and
# the next plan of the same problem reuse it, and only its vmap over the grid is traced again.
# The derivatives are taken inside (never through a jit boundary), so the batched program is
# the one the same code without the jits makes (XLA inlines the calls).
@functools.partial(jax.jit, static_argnames=("f", "tab", "blocks"))
def _linearize_step(x, u, tk, h, p, *, f, tab, blocks):
    return discretize.rk_linearize(f, x, u, tk, h, p, tab.value, blocks)


@functools.partial(jax.jit, static_argnames=("f", "tab", "blocks"))
def _weighted_hessian_step(stages, u, tk, q, h, p, *, f, tab, blocks):
    return discretize.rk_weighted_hessian(f, stages, u, tk, h, p, tab.value, q, blocks)


@functools.partial(jax.jit, static_argnames=("l", "c", "mask"))
def _running_grad_step(x, u, tk, eps, delta, p, *, l, c, mask):
    return jax.grad(_running_value, argnums=(0, 1))(x, u, tk, eps, delta, p, l, c, mask)


@functools.partial(jax.jit, static_argnames=("l", "c", "mask", "n", "blocks"))
def _running_hessian_step(xu, tk, h, eps, delta, p, *, l, c, mask, n, blocks=None):
    def hl(z):
        return h * _running_value(z[:n], z[n:], tk, eps, delta, p, l, c, mask)

    if isinstance(blocks, discretize.Border):  # the running cost shares the border structure (Problem.border)
        return discretize.border_hessian(hl, xu, blocks, n)
    return jax.hessian(hl)(xu)


def _per_step(jitted, **static):
    """The per-step functions ``jitted`` with their static arguments bound; not jitted (their
    plain Python, ``__wrapped__``) when a static argument cannot be hashed (a user's callable
    object that defines ``__eq__`` but no ``__hash__``)."""
    try:
        hash(tuple(static.values()))
    except TypeError:
        return tuple(functools.partial(fn.__wrapped__, **static) for fn in jitted)
    return tuple(functools.partial(fn, **static) for fn in jitted)


def discretization(problem: Problem, integrator="rk4", hockey=()) -> Discretization:
    """The step map, barrier-augmented running cost and objective of ``problem``.

    ``hockey``: one bool per constraint, True where the constraint goes through the
    hockey stick before the barrier (``Problem.hockey_mask``).
    """
    p = problem.params
    t, h = discretize.grid(problem.T, problem.N)
    tab = discretize.tableau(integrator)
    f, l, m, c = traced_once(problem.dynamics), problem.running_cost, problem.terminal_cost, problem.constraints
    mask = tuple(bool(v) for v in np.asarray(hockey, dtype=bool).ravel())

    def step(x, u, tk):
        return discretize.rk_step(f, x, u, tk, h, p, tab)

    def running(x, u, tk, eps, delta):
        return _running_value(x, u, tk, eps, delta, p, l, c, mask)

    def terminal(x):
        return m(x, p)

    g = problem.terminal_constraints

    def terminal_cost(x, eps, delta):
        val = m(x, p)
        if g is not None:
            val = val + eps * jnp.sum(barrier(g(x, p), delta))
        if problem.free is not None:
            val = val + free.bound_barrier(problem, free.theta_of(problem), eps, delta)
        return val

    def cost(x, u, eps, delta):
        run = jax.vmap(running, (0, 0, 0, None, None))(x[:-1], u, t[:-1], eps, delta)
        return h * jnp.sum(run) + terminal_cost(x[-1], eps, delta)

    def raw_cost(x, u):
        return h * jnp.sum(jax.vmap(l, (0, 0, 0, None))(x[:-1], u, t[:-1], p)) + terminal(x[-1])

    blocks = discretize.structure(problem)  # static: the separable structure of f (None: dense derivatives)
    lin, whess = _per_step((_linearize_step, _weighted_hessian_step), f=f, tab=_ByValue(tab), blocks=blocks)
    rgrad, rhess = _per_step((_running_grad_step, _running_hessian_step), l=l, c=c, mask=mask)
    n = int(problem.n_states)

    def linearize_at(x, u, tk):
        return lin(x, u, tk, h, p)

    def weighted_hessian_at(stages, u, tk, q):
        return whess(stages, u, tk, q, h, p)

    def running_grad(x, u, tk, eps, delta):
        return rgrad(x, u, tk, eps, delta, p)

    border = blocks if isinstance(blocks, discretize.Border) else None

    def running_hessian_at(xu, tk, eps, delta):
        if border is None:
            return rhess(xu, tk, h, eps, delta, p, n=n)
        return rhess(xu, tk, h, eps, delta, p, n=n, blocks=border)

    raw = None if c is None else (lambda x, u, tk: c(x, u, tk, p))
    return Discretization(t, h, step, running, terminal, cost, raw, linearize_at, weighted_hessian_at, raw_cost,
                          terminal_cost, running_grad, running_hessian_at, tab)


class Linearization(NamedTuple):
    A: jax.Array  # (N, n, n)  ∂F/∂x
    B: jax.Array  # (N, n, m)  ∂F/∂u
    stages: discretize.Stages  # the RK stages (for weighted_hessian)


class Gradients(NamedTuple):
    hlx: jax.Array  # (N, n)  h ∇ₓL
    hlu: jax.Array  # (N, m)  h ∇ᵤL
    mx: jax.Array  # (n,)  ∇m(x_N)


def linearize(d: Discretization, x, u) -> Linearization:
    """``A_k``, ``B_k`` and the RK stages at every grid point ``k < N``."""
    return Linearization(*jax.vmap(d.linearize)(x[:-1], u, d.t[:-1]))


def gradients(d: Discretization, x, u, eps, delta) -> Gradients:
    """``h∇ₓL_k``, ``h∇ᵤL_k`` (``k < N``) and ``∇m(x_N)`` at barrier ``eps``, ``delta``."""
    lx, lu = jax.vmap(d.running_grad, (0, 0, 0, None, None))(x[:-1], u, d.t[:-1], eps, delta)
    return Gradients(d.h * lx, d.h * lu, jax.grad(d.terminal_cost)(x[-1], eps, delta))


def running_hessian(d: Discretization, x, u, eps, delta):
    """``∇²_{(x,u)}(h L_k)`` at every ``k < N``: ``(N, n+m, n+m)``, states first."""
    xu = jnp.concatenate([x[:-1], u], axis=1)
    return jax.vmap(d.running_hessian, (0, 0, None, None))(xu, d.t[:-1], eps, delta)


def weighted_hessian(d: Discretization, stages, u, q_next):
    """``∇²_{(x,u)}(q_{k+1}ᵀ F_k)`` at every ``k < N`` from the stages of :func:`linearize`."""
    return jax.vmap(d.weighted_hessian)(stages, u, d.t[:-1], q_next)


def terminal_hessian(d: Discretization, x, eps, delta):
    """``∇²m(x_N)``: ``(n, n)``."""
    return jax.hessian(d.terminal_cost)(x[-1], eps, delta)


def newton_weights(d: Discretization, x, u, eps, delta, stages, q_next):
    """The second-order weights of the Newton LQ model at ``(x, u)`` with costates ``q_{k+1}``.

    Returns ``(W, Wl, WN)``: ``W_k = ∇²(h L_k + q_{k+1}ᵀ F_k)`` ``(N, n+m, n+m)``,
    ``Wl_k = ∇²(h L_k)`` alone (the Gauss-Newton weights) and ``WN = ∇²m(x_N)``.
    """
    Wl = running_hessian(d, x, u, eps, delta)
    W = Wl + weighted_hessian(d, stages, u, q_next)
    return W, Wl, terminal_hessian(d, x, eps, delta)


def costate(A, hlx, mx):
    """The open-loop multipliers ``λ (N+1, n)``: ``λ_N = ∇m``, ``λ_k = h∇ₓL_k + A_kᵀλ_{k+1}``.

    At an optimum they equal the regulator's closed-loop costates (there
    ``h∇ᵤL_k + B_kᵀλ_{k+1} = 0``); they are the Lagrange multipliers of the dynamics.
    """

    def back(lam_next, inp):
        A_k, hlx_k = inp
        lam = hlx_k + tmv(A_k, lam_next)
        return lam, lam

    _, lam = jax.lax.scan(back, mx, (A, hlx), reverse=True)
    return jnp.concatenate([lam, mx[None]])
