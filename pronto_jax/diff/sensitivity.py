"""Differentiable solves: derivatives of the optimum with respect to the problem's data.

``solve_differentiable(problem, guess, options=...)`` returns exactly what
:func:`pronto_jax.solve` returns, but ``jax.grad`` (``mode="reverse"``, the
default) or ``jax.jvp`` / ``jax.jacfwd`` (``mode="forward"``) of its outputs with
respect to the data of the problem — ``x0``, ``T`` and every array in
``params`` (obstacle centres, goals, current strength, vehicle parameters,
formation offsets, weights) — are computed by *implicit differentiation at the
optimum*, never by differentiating through the Newton iterations.

Derivation (see docs/differentiable.md).  With θ the problem's data, the
discrete problem is

    min Σ_k h L(x_k, u_k, t_k; θ) + m(x_N; θ)   s.t.  x_{k+1} = F(x_k, u_k, t_k; θ),  x_0 = x0(θ)

(L with the barrier at the solution's final ε, δ; h = T/N, t_k = k h).  Its
Lagrangian, with the costate λ (λ_N = ∇m, λ_k = h∇ₓL_k + A_kᵀλ_{k+1}), is

    ℒ = Σ_k [h L_k + λ_{k+1}ᵀ (F_k − x_{k+1})] + m(x_N) + λ_0ᵀ (x0(θ) − x_0).

Differentiating the optimality conditions ∇_ξ ℒ = 0 and the constraints in a
direction dθ gives the sensitivity dξ = (z, v) as the solution of an LQ problem

    min Σ_k ½ (z_k, v_k)ᵀ W_k (z_k, v_k) + g_kᵀ (z_k, v_k) + ½ z_Nᵀ W_N z_N + g_Nᵀ z_N
    s.t. z_{k+1} = A_k z_k + B_k v_k + c_k,   z_0 = dx0

with the Newton weights at the optimum ``W_k = ∇²(h L_k + λ_{k+1}ᵀ F_k)``,
``W_N = ∇²m``, the mixed derivatives ``g = ∂_θ ∇_ξ ℒ · dθ``, and the
θ-dependence of the constraints ``c_k = ∂_θ F_k · dθ``, ``dx0``.  It is solved by
one backward Riccati sweep and one forward rollout (:func:`lq_affine`).

Reverse mode uses the symmetry of the KKT matrix: for cotangents w̄ = (x̄, ū),
solve the same LQ once with linear term −w̄ and no affine terms, giving (ζ, ν)
and its costate p, then

    θ̄ = −∇_θ [ ⟨∇_ξ ℒ(ξ*; θ), (ζ, ν)⟩ + ⟨x0(θ), p_0⟩ + Σ_k ⟨F_k(θ), p_{k+1}⟩ ]

(one ``jax.grad`` over θ of a ``jax.jvp`` over ξ of the Lagrangian).  The
optimal cost needs no LQ at all (envelope theorem): ``dJ*/dθ = ∂_θ ℒ(ξ*, λ; θ)``;
the reverse rule sees which outputs carry cotangents (``symbolic_zeros``) and
compiles a backward pass without Hessians or sweep when only the cost does.

Other outputs: ``raw_cost`` (the cost without the barrier), the gains ``K``
and the grid ``t`` are smooth functions of (ξ*, θ) and are differentiated by
the chain rule through ξ*.  ``status``, ``converged``, ``iterations``,
``history``, ``eps`` and ``delta`` carry no derivative (zero cotangents).

Accuracy: the derivatives are those of the exact optimum, evaluated at the
returned one, so ``solve_differentiable`` polishes the optimum (``Options.polish_tol``,
default :data:`POLISH_TOL` here): a solve stopped at ``tol`` is off by ``√(2 λ)``.
``solution_jvp`` / ``solution_vjp`` take the solution they are given: pass one
solved with ``polish_tol`` set (or from ``solve_differentiable``).

Assumptions: the solve converged (status converged, or infeasible — both mean
the last-stage Newton decrement fell below ``tol``); strict second-order
sufficiency at the optimum (every ``Quu`` of the sensitivity Riccati sweep
positive definite, equivalently the reduced Hessian positive definite); the
optimum is a smooth function of θ near θ (no active-set change: the barrier
keeps this true at fixed ε, δ).  With ``strict=True`` (default) derivatives are
NaN where an assumption visibly fails (not converged, or a Cholesky fails).
``T`` is data like the rest (through h = T/N and the grid t_k = k T/N).
The guess carries no derivative: the optimum does not depend on it.

Free parameters θ (``Problem.free``, :mod:`pronto_jax.core.free`) are a mode of the same rules:
the optimum ``(x*, u*, θ*)`` depends on the rest of the data φ (``x0``, the other ``params``; ``T``
and the free entries are only initial guesses and carry no derivative).  The KKT system gains the
θ row: a direction dφ gives ``(z, v, δθ)`` from the augmented LQ
(:func:`pronto_jax.core.free.augmented_lq`) with the Newton weights at the optimum (the
regulator's closed-loop costate as the dynamics multiplier), the mixed derivatives
``∂_φ∇_{(x,u,θ)}ℒ·dφ`` as linear terms, the affine dynamics ``∂_φF·dφ``, ``z_0 = dx0`` and δθ
free (its Schur complement at k = 0).  Reverse mode solves the same LQ with the output cotangents
as linear terms and contracts with the x-part of its costate.  The optimal ``theta`` (e.g.
``dT*/dφ``) is differentiable; ``K`` is not (NaN derivatives where it carries a cotangent).
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import CustomVJPPrimal, SymbolicZero

from pronto_jax.core import derivatives, discretize, free
from pronto_jax.core.descent import LQSolution, lq_solve
from pronto_jax.core.linalg import sym
from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem, _as_data
from pronto_jax.core.regulator import regulator, regulator_and_costate
from pronto_jax.core.solution import Solution, Status
from pronto_jax.core.derivatives import discretization
from pronto_jax.core.solver import solve

__all__ = ["POLISH_TOL", "solve_differentiable", "solution_jvp", "solution_vjp", "replace_data", "lq_affine", "LQSolution",
           "kkt_data", "KKTData"]


#: ``Options.polish_tol`` of :func:`solve_differentiable` when the options set none.
POLISH_TOL = 1e-15


# -- the LQ problem with an affine dynamics term and a nonzero initial state ---------------------
def lq_affine(A, B, Q, S, R, gx, gu, gN, PN, c=None, z0=None) -> LQSolution:
    """Solve ``min Σ_k ½(z,v)ᵀ[[Q,S],[Sᵀ,R]](z,v) + gxᵀz + guᵀv + ½z_NᵀP_N z_N + g_Nᵀz_N``
    subject to ``z_{k+1} = A_k z_k + B_k v_k + c_k``, ``z_0 = z0``, with the costate
    ``p_k = ∂V_k/∂z_k`` (needed by the reverse-mode contraction).

    The one Riccati sweep of the package, :func:`pronto_jax.core.descent.lq_solve`
    (``descent.lq_direction`` is its case ``c = 0, z0 = 0``), with ``P_N``
    symmetrised and the costate returned.
    """
    return lq_solve(A, B, Q, S, R, gx, gu, gN, sym(PN), c, z0, costate=True)


# -- KKT data at the optimum ---------------------------------------------------------------
class KKTData(NamedTuple):
    A: jax.Array  # (N, n, n)
    B: jax.Array  # (N, n, m)
    W: jax.Array  # (N, n+m, n+m)  ∇²(h L_k + λ_{k+1}ᵀ F_k)
    WN: jax.Array  # (n, n)  ∇²m(x_N)
    lam: jax.Array  # (N+1, n) costate λ_0 … λ_N
    stationarity: jax.Array  # max |h∇ᵤL_k + B_kᵀλ_{k+1}| (zero at an exact optimum)


def kkt_data(problem: Problem, x, u, eps, delta, integrator="rk4", hockey=(), hessian: bool = True) -> KKTData:
    """Linearisation, costate and Newton weights of the discrete problem at ``(x, u)``.

    The costate is the open-loop multiplier ``λ_N = ∇m(x_N)``,
    ``λ_k = h∇ₓL_k + A_kᵀλ_{k+1}`` (``derivatives.costate``); at an optimum it equals
    the closed-loop costate of the regulator sweep (``h∇ᵤL_k + B_kᵀλ_{k+1} = 0``).
    ``hessian=False``: no weights (``W``, ``WN`` are None; the envelope theorem needs only λ).
    """
    d = discretization(problem, integrator, hockey)
    A, B, stages = derivatives.linearize(d, x, u)
    hlx, hlu, mx = derivatives.gradients(d, x, u, eps, delta)
    lam = derivatives.costate(A, hlx, mx)
    stat = jnp.max(jnp.abs(hlu + jnp.einsum("kij,ki->kj", B, lam[1:])))
    if not hessian:
        return KKTData(A, B, None, None, lam, stat)
    W, _, WN = derivatives.newton_weights(d, x, u, eps, delta, stages, lam[1:])
    return KKTData(A, B, W, WN, lam, stat)


def _lagrangian(problem: Problem, x, u, lam, eps, delta, integrator, hockey):
    """``(ℒ, F)``: the Lagrangian at ``(x, u)`` with the multipliers ``lam`` fixed, and the steps.

    ``ℒ = Σ_k [h L_k + λ_{k+1}ᵀ (F_k − x_{k+1})] + m(x_N) + λ_0ᵀ (x0 − x_0)``; at a feasible
    trajectory its value is the cost J, and its θ-gradient at the optimum is dJ*/dθ.
    """
    d = discretization(problem, integrator, hockey)
    F = jax.vmap(d.step)(x[:-1], u, d.t[:-1])
    cons = jnp.sum(lam[1:] * (F - x[1:])) + lam[0] @ (problem.x0 - x[0])
    return d.cost(x, u, eps, delta) + cons, F


def _gains(problem: Problem, x, u, Qr, Rr, Pr1, integrator, hockey):
    """The plan's regulator gains ``K (N, m, n)`` at ``(x, u)`` (as in ``solve``)."""
    d = discretization(problem, integrator, hockey)
    A, B, _ = derivatives.linearize(d, x, u)
    return regulator(A, B, d.h * Qr, d.h * Rr, Pr1)


def _raw_cost(problem: Problem, x, u, integrator, hockey):
    """The cost without the barrier terms (``Solution.raw_cost``)."""
    return discretization(problem, integrator, hockey).raw_cost(x, u)


def _grid(problem: Problem):
    return discretize.grid(problem.T, problem.N)[0]


def replace_data(problem: Problem, *, x0=None, T=None, params=None) -> Problem:
    """A copy of ``problem`` with some of its data (``x0``, ``T``, ``params``) replaced.

    It rebuilds the pytree without the constructor's checks (``Problem.replace``
    also works on traced values, but re-validates the functions and shapes):
    the cheap form for a function of the data under ``jit``, ``grad`` or ``vmap``.
    """
    return Problem.tree_unflatten(problem.tree_flatten()[1], (
        problem.x0 if x0 is None else jnp.asarray(x0, dtype=jnp.float64),
        problem.T if T is None else jnp.asarray(T, dtype=jnp.float64),
        problem.params if params is None else jax.tree.map(_as_data, params)))


# -- float / non-float leaves ---------------------------------------------------------------
def _is_float(a) -> bool:
    return bool(np.issubdtype(jnp.result_type(a), np.inexact))


def _split(problem: Problem):
    """``(float_leaves, rebuild)``: differentiate only the inexact leaves."""
    leaves, treedef = jax.tree.flatten(problem)
    mask = [_is_float(a) for a in leaves]
    floats = [a for a, f in zip(leaves, mask) if f]

    def rebuild(fl):
        it = iter(fl)
        return jax.tree.unflatten(treedef, [next(it) if f else a for a, f in zip(leaves, mask)])

    return floats, rebuild, mask, treedef, leaves


def _float0_like(a):
    return np.zeros(np.shape(a), dtype=jax.dtypes.float0)


def _zero_cotangent(a):
    return jnp.zeros_like(a) if _is_float(a) else _float0_like(a)


def _problem_cotangent(problem: Problem, float_grads):
    _, _, mask, treedef, leaves = _split(problem)
    it = iter(float_grads)
    out = [next(it) if f else _float0_like(a) for a, f in zip(leaves, mask)]
    return jax.tree.unflatten(treedef, out)


def _tangent_floats(problem: Problem, dproblem: Problem):
    """The float leaves of a tangent Problem (float0 / None tangents become zeros)."""
    leaves, _ = jax.tree.flatten(problem)
    dleaves = jax.tree.flatten(dproblem, is_leaf=lambda a: a is None)[0]
    if len(dleaves) != len(leaves):
        raise ValueError("dproblem: expected a tangent of the same structure as the problem "
                         "(e.g. jax.tree.map(jnp.zeros_like, problem) with some entries set)")
    out = []
    for a, da in zip(leaves, dleaves):
        if not _is_float(a):
            continue
        if da is None or getattr(da, "dtype", None) == jax.dtypes.float0:
            da = jnp.zeros_like(a)
        out.append(jnp.asarray(da, dtype=jnp.result_type(a)))
    return out


# -- the rules -----------------------------------------------------------------------------
class _Static(NamedTuple):
    options: Options
    integrator: object
    hockey: tuple
    strict: bool
    gains: bool


def _static_for(problem: Problem, guess, options: Optional[Options], strict: bool, gains: bool = True):
    options = Options() if options is None else options
    if not isinstance(options, Options):
        raise ValueError(f"options: expected a pronto_jax.Options, got {type(options).__name__}")
    if not isinstance(problem, Problem):
        raise ValueError(f"problem: expected a pronto_jax.Problem, got {type(problem).__name__}")
    k = problem.check_shapes(_input_dim(problem, guess))
    hockey = tuple(bool(b) for b in problem.hockey_mask(k)) if k else ()
    return _Static(options, options.integrator, hockey, bool(strict), bool(gains))


def _input_dim(problem: Problem, guess) -> int:
    """``m`` from the guess (or the problem's ``n_inputs``); shapes only, so it is trace-safe."""
    if guess is None:
        if problem.n_inputs is None:
            raise ValueError("guess: no guess given and the problem has no n_inputs; pass one of them")
        return problem.n_inputs
    u = guess[1] if isinstance(guess, tuple) and len(guess) == 2 else guess
    shape = np.shape(u)
    if len(shape) != 2:
        raise ValueError(f"guess: expected inputs u (N, m), a pair (x, u) or a Solution; got inputs of shape {shape}")
    return int(shape[-1])


def _weights(options: Options, n: int, m: int):
    return (jnp.asarray(options.weight("Q_r", n)), jnp.asarray(options.weight("R_r", m)),
            jnp.asarray(options.weight("P_r1", n)))


def _lq_from_kkt(kd: KKTData, gx, gu, gN, c=None, z0=None):
    n = kd.A.shape[-1]
    W = kd.W
    return lq_affine(kd.A, kd.B, W[:, :n, :n], W[:, :n, n:], W[:, n:, n:], gx, gu, gN, kd.WN, c, z0)


def _valid_factor(status, ok, strict):
    if not strict:
        return jnp.array(1.0)
    good = ((status == Status.CONVERGED) | (status == Status.INFEASIBLE)) & ok
    return jnp.where(good, 1.0, jnp.nan)


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict", "gains"))
def _jvp_core(problem, x, u, eps, delta, status, dfloats, Qr, Rr, Pr1, *, integrator, hockey, strict, gains):
    """Tangents ``(dx, du, dcost, draw, dK, dt)`` along the float-leaf tangent ``dfloats``."""
    floats, rebuild, *_ = _split(problem)
    kd = kkt_data(problem, x, u, eps, delta, integrator, hockey)
    lam = kd.lam

    def theta_derivative(xx, uu):
        """∂_θ(ℒ, F, x0)·dθ at (xx, uu); ∇_ξ of its first entry is the mixed term M dθ."""
        def terms(fl):
            p = rebuild(fl)
            L, F = _lagrangian(p, xx, uu, lam, eps, delta, integrator, hockey)
            return L, F, p.x0

        _, (dL, dF, dx0) = jax.jvp(terms, (floats,), (dfloats,))
        return dL, (dL, dF, dx0)

    (gx, gu), (dL, dF, dx0) = jax.grad(theta_derivative, argnums=(0, 1), has_aux=True)(x, u)
    sol = _lq_from_kkt(kd, gx[:-1], gu, gx[-1], dF, dx0)
    good = _valid_factor(status, sol.ok, strict)
    dx, du = sol.z * good, sol.v * good
    # the chain rule through ξ* for the outputs that are smooth functions of (ξ*, θ)
    _, draw = jax.jvp(lambda fl, xx, uu: _raw_cost(rebuild(fl), xx, uu, integrator, hockey),
                      (floats, x, u), (dfloats, dx, du))
    _, dt = jax.jvp(lambda fl: _grid(rebuild(fl)), (floats,), (dfloats,))
    if gains:
        _, dK = jax.jvp(lambda fl, xx, uu: _gains(rebuild(fl), xx, uu, Qr, Rr, Pr1, integrator, hockey),
                        (floats, x, u), (dfloats, dx, du))
    else:  # not asked for: a loud NaN rather than a silent zero
        dK = jnp.full((u.shape[0], u.shape[1], x.shape[1]), jnp.nan)
    return dx, du, dL * good, draw, dK, dt


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict"))
def _vjp_core(problem, x, u, eps, delta, status, xbar, ubar, cbar, rawbar, Kbar, tbar, Qr, Rr, Pr1,
              *, integrator, hockey, strict):
    """Float-leaf cotangents of the problem from output cotangents (``None``: a zero).

    Which cotangents are ``None`` is static (part of the jit key): the adjoint LQ
    runs only when x, u, raw_cost or K carry one; the cost alone is the envelope term.
    """
    floats, rebuild, *_ = _split(problem)
    through_xi = any(a is not None for a in (xbar, ubar, rawbar, Kbar))
    kd = kkt_data(problem, x, u, eps, delta, integrator, hockey, hessian=through_xi)
    lam = kd.lam
    grads = [jnp.zeros_like(a) for a in floats]
    add = lambda gs: [a + b for a, b in zip(grads, gs)]

    # direct θ-dependence of the outputs that are functions of (ξ*, θ), and their ξ-gradients
    wx = jnp.zeros_like(x) if xbar is None else xbar
    wu = jnp.zeros_like(u) if ubar is None else ubar
    if rawbar is not None:
        _, pull = jax.vjp(lambda fl, xx, uu: _raw_cost(rebuild(fl), xx, uu, integrator, hockey), floats, x, u)
        gf, gx_, gu_ = pull(rawbar)
        grads, wx, wu = add(gf), wx + gx_, wu + gu_
    if Kbar is not None:
        _, pull = jax.vjp(lambda fl, xx, uu: _gains(rebuild(fl), xx, uu, Qr, Rr, Pr1, integrator, hockey),
                          floats, x, u)
        gf, gx_, gu_ = pull(Kbar)
        grads, wx, wu = add(gf), wx + gx_, wu + gu_
    if tbar is not None:
        _, pull = jax.vjp(lambda fl: _grid(rebuild(fl)), floats)
        grads = add(pull(tbar)[0])

    ok = jnp.array(True)
    if through_xi:
        # the adjoint LQ: linear term −w̄, no affine terms; (ζ, ν) and its costate p
        s = _lq_from_kkt(kd, -wx[:-1], -wu, -wx[-1])
        zeta, nu, p, ok = s.z, s.v, s.p, s.ok
    c = jnp.zeros((), x.dtype) if cbar is None else cbar

    if through_xi or cbar is not None:
        def phi(fl):
            pr = rebuild(fl)
            if not through_xi:
                return c * _lagrangian(pr, x, u, lam, eps, delta, integrator, hockey)[0]
            f = lambda xx, uu: _lagrangian(pr, xx, uu, lam, eps, delta, integrator, hockey)
            (L, F), (dL, _) = jax.jvp(f, (x, u), (zeta, nu))
            # θ̄ = c̄ ∂_θℒ − Mᵀ(ζ, ν) + Eᵀμ,  μ = −p
            return c * L - dL - pr.x0 @ p[0] - jnp.sum(F * p[1:])

        grads = add(jax.grad(phi)(floats))
    good = _valid_factor(status, ok, strict)
    return [g * good for g in grads]


def _cot(a):
    """An output cotangent, or None where it is a (symbolic or float0) zero."""
    if a is None or isinstance(a, SymbolicZero) or getattr(a, "dtype", None) == jax.dtypes.float0:
        return None
    return a


def solution_jvp(problem: Problem, solution: Solution, dproblem: Problem, *, options: Optional[Options] = None,
                 strict: bool = True, gains: bool = False):
    """Directional derivatives of the optimum ``solution`` of ``problem`` along ``dproblem``.

    ``dproblem`` is a Problem of the same structure whose leaves are the tangent
    ``(dx0, dT, dparams)`` (e.g. ``jax.tree.map(jnp.zeros_like, problem)`` with
    one entry set).  One backward Riccati sweep and one forward rollout at the
    given solution (no re-solve).  ``gains``: also differentiate ``K`` (a larger
    program); without it the ``K`` entry is NaN.

    Returns a dict with ``x (N+1, n)``, ``u (N, m)``, ``cost`` (by the envelope
    theorem), ``raw_cost``, ``K``, ``t``; with free parameters also ``theta`` ``{name: dθ}``
    (and ``K`` is left out).
    """
    if problem.free is not None:
        return _free_solution_jvp(problem, solution, dproblem, options=options, strict=strict)
    st = _static_for(problem, (solution.x, solution.u), options, strict, gains)
    n, m = solution.x.shape[-1], solution.u.shape[-1]
    Qr, Rr, Pr1 = _weights(st.options, n, m)
    dfl = _tangent_floats(problem, dproblem)
    dx, du, dc, draw, dK, dt = _jvp_core(problem, solution.x, solution.u, solution.eps, solution.delta,
                                         solution.status, dfl, Qr, Rr, Pr1, integrator=st.integrator,
                                         hockey=st.hockey, strict=st.strict, gains=st.gains)
    return dict(x=dx, u=du, cost=dc, raw_cost=draw, K=dK, t=dt)


def solution_vjp(problem: Problem, solution: Solution, *, x=None, u=None, cost=None, raw_cost=None, K=None,
                 t=None, options: Optional[Options] = None, strict: bool = True) -> Problem:
    """Pull cotangents of a solution's outputs back to the problem's data.

    Each keyword is a cotangent of the same shape as the output (``None``: zero).
    One adjoint Riccati sweep (none when only ``cost`` is given: the envelope
    theorem) and one ``jax.vjp`` of the Lagrangian's gradient, at the given
    solution (no re-solve).  Returns a Problem of cotangents (integer leaves get
    ``float0`` zeros).
    """
    st = _static_for(problem, (solution.x, solution.u), options, strict)
    n, m = solution.x.shape[-1], solution.u.shape[-1]
    Qr, Rr, Pr1 = _weights(st.options, n, m)
    arr = lambda a, like: None if a is None else jnp.asarray(a, like.dtype)
    g = _vjp_core(problem, solution.x, solution.u, solution.eps, solution.delta, solution.status,
                  arr(x, solution.x), arr(u, solution.u), arr(cost, solution.cost),
                  arr(raw_cost, solution.raw_cost), arr(K, solution.K), arr(t, solution.t), Qr, Rr, Pr1,
                  integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    return _problem_cotangent(problem, g)


# reverse mode ----------------------------------------------------------------------------------
@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _solve_rev(st: _Static, problem, guess):
    return solve(problem, guess, options=st.options)


def _unwrap(tree):
    return jax.tree.map(lambda a: a.value if isinstance(a, CustomVJPPrimal) else a, tree,
                        is_leaf=lambda a: isinstance(a, CustomVJPPrimal))


def _solve_rev_fwd(st, problem, guess):
    problem, guess = _unwrap((problem, guess))
    sol = solve(problem, guess, options=st.options)
    theta = _theta_vec(problem, sol.theta) if problem.free is not None else None
    return sol, (problem, sol.x, sol.u, theta, sol.eps, sol.delta, sol.status)


def _solve_rev_bwd(st, res, sbar):
    """The cotangents of the problem's data; free parameters θ (``theta`` not None): their mode."""
    problem, x, u, theta, eps, delta, status = res
    if theta is not None:
        return _free_rev_bwd(st, res, sbar)
    n, m = x.shape[-1], u.shape[-1]
    Qr, Rr, Pr1 = _weights(st.options, n, m)
    g = _vjp_core(problem, x, u, eps, delta, status, _cot(sbar.x), _cot(sbar.u), _cot(sbar.cost),
                  _cot(sbar.raw_cost), _cot(sbar.K), _cot(sbar.t), Qr, Rr, Pr1,
                  integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    return _problem_cotangent(problem, g), None  # the optimum does not depend on the guess


_solve_rev.defvjp(_solve_rev_fwd, _solve_rev_bwd, symbolic_zeros=True)


# forward mode ----------------------------------------------------------------------------------
@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve_fwd(st: _Static, problem, guess):
    return solve(problem, guess, options=st.options)


@_solve_fwd.defjvp
def _solve_fwd_jvp(st, primals, tangents):
    problem, guess = primals
    dproblem, _ = tangents
    sol = solve(problem, guess, options=st.options)
    if problem.free is not None:  # free parameters θ: their mode
        return sol, _free_tangents(st, problem, dproblem, sol)
    n, m = sol.x.shape[-1], sol.u.shape[-1]
    Qr, Rr, Pr1 = _weights(st.options, n, m)
    dfl = _tangent_floats(problem, dproblem)
    dx, du, dc, draw, dK, dt = _jvp_core(problem, sol.x, sol.u, sol.eps, sol.delta, sol.status, dfl,
                                         Qr, Rr, Pr1, integrator=st.integrator, hockey=st.hockey,
                                         strict=st.strict, gains=st.gains)
    tan = jax.tree.map(_zero_cotangent, sol)
    tan = _replace_solution(tan, x=dx, u=du, cost=dc, raw_cost=draw, K=dK, t=dt)
    return sol, tan


def _replace_solution(sol: Solution, **changes) -> Solution:
    import dataclasses
    return dataclasses.replace(sol, **changes)


def _normalise_guess(guess):
    """A guess as arrays only (a Solution becomes its (x, u) curve).

    ``g + 0``: under a trace (``jit``, ``make_jaxpr``) a guess closed over as a
    constant becomes a traced value, so that ``solve``'s eager finiteness check
    (``bool(jnp.all(...))`` on a concrete array, which fails while tracing) is
    skipped there; outside a trace it is the same concrete array, still checked.
    """
    if isinstance(guess, Solution):
        guess = (guess.x, guess.u)
    if isinstance(guess, list):
        guess = tuple(guess)
    return jax.tree.map(lambda a: jnp.asarray(a, dtype=jnp.float64) + 0.0, guess)


def solve_differentiable(problem: Problem, guess=None, *, options: Optional[Options] = None,
                         mode: str = "reverse", strict: bool = True, gains: bool = False) -> Solution:
    """:func:`pronto_jax.solve`, differentiable with respect to the problem's data.

    The forward pass is ``solve(problem, guess, options=options)`` with the
    optimum polished: unless ``options.polish_tol`` is set, it is
    :data:`POLISH_TOL`, so that after converging at ``tol`` the solve takes the
    Newton step or two that bring the optimum to rounding error (``iterations``
    counts them).  Derivatives taken at an optimum stopped at ``tol`` carry its
    error, ``|ξ − ξ*| ~ √(2 λ)`` for a last decrement λ (relative errors of 1e-4
    at the default ``tol``); at the polished optimum they agree with
    differences of re-solved optima to 1e-6 and better (tests/test_gradient_defaults.py).
    Derivatives with respect to ``problem.x0``, ``problem.T`` and every float
    array in ``problem.params`` come from implicit differentiation at the
    optimum (one LQ sweep at the solution; see the module docstring):

    * ``mode="reverse"`` (default): a ``jax.custom_vjp`` — ``jax.grad``,
      ``jax.vjp``, ``jax.jacrev``.  The gradient of ``.cost`` alone uses the
      envelope theorem (no sweep).
    * ``mode="forward"``: a ``jax.custom_jvp`` — ``jax.jvp``, ``jax.jacfwd``
      (one sweep per tangent direction).

    Differentiable outputs: ``x``, ``u``, ``cost``, ``raw_cost``, ``K``, ``t``;
    the rest (status, iterations, history, eps, delta) carry zero derivatives.
    ``strict``: NaN derivatives when the solve did not converge or the optimum is
    not a strict local minimum (some ``Quu`` not positive definite).
    ``gains`` (forward mode only): also propagate tangents to ``K`` (a larger
    program to compile); without it the tangent of ``K`` is NaN.  Reverse mode
    differentiates ``K`` whenever its cotangent is not a symbolic zero.
    Works under ``jit`` and ``vmap``.

    With free parameters (``Problem.free``) the optimal ``theta`` is differentiable
    too (e.g. ``dT*/d params``); ``T`` and the free entries carry no derivative (they
    are initial guesses), nor does ``K`` (NaN); see the section on free parameters below.
    """
    guess = _normalise_guess(guess)
    st = _static_for(problem, guess, options, strict, gains)
    if st.options.polish_tol is None:
        st = st._replace(options=st.options.replace(polish_tol=POLISH_TOL))
    if isinstance(problem, Problem) and problem.free is not None:  # θ among the decision variables
        if mode not in ("reverse", "forward"):
            raise ValueError(f"mode: expected 'reverse' or 'forward', got {mode!r}")
        return (_solve_rev if mode == "reverse" else _solve_fwd)(st, problem, guess)
    if mode == "reverse":
        return _solve_rev(st, problem, guess)
    if mode == "forward":
        return _solve_fwd(st, problem, guess)
    raise ValueError(f"mode: expected 'reverse' or 'forward', got {mode!r}")


# free parameters ------------------------------------------------------------------------------
# With ``Problem.free`` the parameters θ are unknowns beside (x, u): the same implicit derivatives,
# through the augmented LQ sweep of :func:`pronto_jax.core.free.augmented_lq` (δθ from the Schur
# complement at k = 0).  The optimal ``theta`` is differentiable; ``K`` is not (NaN).

def _free_w(st, sol):
    return _weights(st.options, sol.x.shape[-1], sol.u.shape[-1])


def _theta_vec(problem, theta_dict):
    return jnp.stack([theta_dict[nm] for nm in free.names(problem)])


class _FreeModel(NamedTuple):
    A: jax.Array
    B: jax.Array
    W: Optional[jax.Array]  # (N, n+m, n+m) the (x, u) Newton weights with the costate below
    lam: jax.Array  # (N+1, n) the multipliers: λ_0 and the regulator's closed-loop costates q_1 … q_N


def _free_model(problem, x, u, theta, eps, delta, integrator, hockey, weights, hessian=True):
    """The augmented Newton model at the optimum: ``(_FreeModel, ThetaTerms)``.

    The multipliers are the regulator's closed-loop costates ``q_{k+1}`` (the solver's
    own), not the open-loop recursion ``λ_k = h∇ₓL_k + A_kᵀλ_{k+1}``: both are the
    multipliers at an exact optimum, but a minimum-time optimum rides its constraints at
    a small δ, and there the open-loop recursion amplifies the residual stationarity of
    a converged iterate (Example 2 at N = 100: λ and q apart by 20 of 21, and the
    sensitivity sweep indefinite with λ, positive definite with q).
    """
    Qr, Rr, Pr1 = weights
    pt = free.with_theta(problem, theta)
    d = discretization(pt, integrator, hockey)
    A, B, stages = derivatives.linearize(d, x, u)
    hlx, hlu, mx = derivatives.gradients(d, x, u, eps, delta)
    _, q_next = regulator_and_costate(A, B, hlx, hlu, mx, d.h * Qr, d.h * Rr, Pr1)
    lam = jnp.concatenate([(hlx[0] + A[0].T @ q_next[0])[None], q_next])
    W = derivatives.newton_weights(d, x, u, eps, delta, stages, q_next)[0] if hessian else None
    disc = lambda th: discretization(free.with_theta(problem, th), integrator, hockey)  # noqa: E731
    terms = free.theta_terms(problem, disc, x, u, theta, q_next, eps, delta, hessian=hessian, stages=stages)
    return _FreeModel(A, B, W, lam), terms


def _free_lq(kd, terms, gx, gu, gN, gt, c=None, z0=None, costate=False):
    N, p = gu.shape[0], gt.shape[0]
    return free.augmented_lq(kd.A, kd.B, terms.C, kd.W, terms.Wzt, terms.Wtt, terms.WN, gx, gu,
                             jnp.zeros((N, p), gx.dtype), gN, gt, z0=z0, c=c, costate=costate)


def _free_raw(problem, x, u, theta, integrator, hockey):
    return discretization(free.with_theta(problem, theta), integrator, hockey).raw_cost(x, u)


def _free_L(problem, x, u, theta, lam, eps, delta, integrator, hockey):
    return _lagrangian(free.with_theta(problem, theta), x, u, lam, eps, delta, integrator, hockey)


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict"))
def _free_jvp_core(problem, x, u, theta, eps, delta, status, dfloats, weights, *, integrator, hockey, strict):
    floats, rebuild, *_ = _split(problem)
    kd, terms = _free_model(problem, x, u, theta, eps, delta, integrator, hockey, weights)
    lam = kd.lam

    def mixed(xx, uu, th):
        def parts(fl):
            pr = rebuild(fl)
            L, F = _free_L(pr, xx, uu, th, lam, eps, delta, integrator, hockey)
            return L, F, pr.x0

        _, (dL, dF, dx0) = jax.jvp(parts, (floats,), (dfloats,))
        return dL, (dL, dF, dx0)

    (gx, gu, gt), (dL, dF, dx0) = jax.grad(mixed, argnums=(0, 1, 2), has_aux=True)(x, u, theta)
    dirn, _ = _free_lq(kd, terms, gx[:-1], gu, gx[-1], gt, c=dF, z0=dx0)
    good = _valid_factor(status, dirn.ok, strict)
    dx, du, dth = dirn.z * good, dirn.v * good, dirn.dtheta * good
    _, draw = jax.jvp(lambda fl, xx, uu, th: _free_raw(rebuild(fl), xx, uu, th, integrator, hockey),
                      (floats, x, u, theta), (dfloats, dx, du, dth))
    tau = jnp.linspace(0.0, 1.0, x.shape[0])
    names = free.names(problem)
    dT = dth[names.index("T")] if "T" in names else jnp.zeros((), x.dtype)
    return dx, du, dth, dL * good, draw, tau * dT


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict", "Kbar_given"))
def _free_vjp_core(problem, x, u, theta, eps, delta, status, xbar, ubar, thbar, cbar, rawbar, tbar, Kbar_given,
              weights, *, integrator, hockey, strict):
    floats, rebuild, *_ = _split(problem)
    through = any(a is not None for a in (xbar, ubar, thbar, rawbar, tbar))
    kd, terms = _free_model(problem, x, u, theta, eps, delta, integrator, hockey, weights, hessian=through)
    lam = kd.lam
    grads = [jnp.zeros_like(a) for a in floats]
    add = lambda gs: [a + b for a, b in zip(grads, gs)]  # noqa: E731
    wx = jnp.zeros_like(x) if xbar is None else xbar
    wu = jnp.zeros_like(u) if ubar is None else ubar
    wt = jnp.zeros_like(theta) if thbar is None else thbar
    names = free.names(problem)
    if tbar is not None and "T" in names:
        wt = wt.at[names.index("T")].add(jnp.sum(jnp.linspace(0.0, 1.0, x.shape[0]) * tbar))
    if rawbar is not None:
        _, pull = jax.vjp(lambda fl, xx, uu, th: _free_raw(rebuild(fl), xx, uu, th, integrator, hockey),
                          floats, x, u, theta)
        gf, gx_, gu_, gt_ = pull(rawbar)
        grads, wx, wu, wt = add(gf), wx + gx_, wu + gu_, wt + gt_
    ok = jnp.array(True)
    c = jnp.zeros((), x.dtype) if cbar is None else cbar
    if through:
        dirn, _, p = _free_lq(kd, terms, -wx[:-1], -wu, -wx[-1], -wt, costate=True)
        zeta, nu, dth, ok = dirn.z, dirn.v, dirn.dtheta, dirn.ok
    if through or cbar is not None:
        def phi(fl):
            pr = rebuild(fl)
            if not through:
                return c * _free_L(pr, x, u, theta, lam, eps, delta, integrator, hockey)[0]
            f = lambda xx, uu, th: _free_L(pr, xx, uu, th, lam, eps, delta, integrator, hockey)  # noqa: E731
            (L, F), (dL, _) = jax.jvp(f, (x, u, theta), (zeta, nu, dth))
            return c * L - dL - pr.x0 @ p[0] - jnp.sum(F * p[1:])

        grads = add(jax.grad(phi)(floats))
    good = _valid_factor(status, ok, strict)
    if Kbar_given:  # the gains of a free problem are not differentiated: say so loudly
        good = good * jnp.nan
    return [g * good for g in grads]


def _free_solution_jvp(problem, solution, dproblem, *, options=None, strict=True):
    """Directional derivatives of a free problem's optimum along the data tangent ``dproblem``.

    Returns a dict with ``theta`` ``{name: dθ}``, ``x``, ``u``, ``cost``, ``raw_cost``, ``t``.
    """
    st = _static_for(problem, (solution.x, solution.u), options, strict, False)
    dfl = _tangent_floats(problem, dproblem)
    th = _theta_vec(problem, solution.theta)
    dx, du, dth, dc, draw, dt = _free_jvp_core(problem, solution.x, solution.u, th, solution.eps, solution.delta,
                                          solution.status, dfl, _free_w(st, solution), integrator=st.integrator,
                                          hockey=st.hockey, strict=st.strict)
    return dict(theta=free.as_dict(problem, dth), x=dx, u=du, cost=dc, raw_cost=draw, t=dt)


# -- the free mode of the custom rules (:func:`_solve_rev_bwd`, :func:`_solve_fwd_jvp`) ----------
def _free_rev_bwd(st, res, sbar):
    problem, x, u, theta, eps, delta, status = res
    thbar = None
    if sbar.theta is not None:
        cts = [_cot(sbar.theta[nm]) for nm in free.names(problem)]
        if any(c is not None for c in cts):
            thbar = jnp.stack([jnp.zeros((), x.dtype) if c is None else c for c in cts])
    g = _free_vjp_core(problem, x, u, theta, eps, delta, status, _cot(sbar.x), _cot(sbar.u), thbar, _cot(sbar.cost),
                  _cot(sbar.raw_cost), _cot(sbar.t), _cot(sbar.K) is not None,
                  _weights(st.options, x.shape[-1], u.shape[-1]), integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    return _problem_cotangent(problem, g), None


def _free_tangents(st, problem, dproblem, sol):
    """The tangent of a free problem's solution along ``dproblem`` (``K``'s is NaN)."""
    dfl = _tangent_floats(problem, dproblem)
    th = _theta_vec(problem, sol.theta)
    dx, du, dth, dc, draw, dt = _free_jvp_core(problem, sol.x, sol.u, th, sol.eps, sol.delta, sol.status, dfl,
                                          _free_w(st, sol), integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    tan = jax.tree.map(_zero_cotangent, sol)
    nanK = jnp.full(sol.K.shape, jnp.nan)
    return _replace_solution(tan, x=dx, u=du, cost=dc, raw_cost=draw, t=dt, K=nanK,
                             theta=free.as_dict(problem, dth))
