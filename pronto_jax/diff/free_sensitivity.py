"""Implicit differentiation of a solve with free parameters θ (``Problem.free``).

The optimum ``(x*, u*, θ*)`` of the free problem (:mod:`pronto_jax.core.free`) depends on
the rest of the problem's data φ (``x0``, the other ``params``; ``T`` and the free
``params`` entries are only initial guesses there and carry no derivative).  The
KKT system of :mod:`pronto_jax.diff.sensitivity` gains the θ row: differentiating the
optimality conditions in a direction dφ gives ``(z, v, δθ)`` as the solution of the
augmented LQ (:func:`pronto_jax.core.free.augmented_lq`) with the Newton weights at the
optimum (the regulator's closed-loop costate as the dynamics multiplier), the mixed derivatives
``∂_φ∇_{(x,u,θ)}ℒ·dφ`` as linear terms, the affine dynamics ``∂_φF·dφ``, ``z_0 = dx0``
and δθ free (its Schur complement at k = 0).  Reverse mode solves the same LQ
with the output cotangents as linear terms and contracts, as
:mod:`pronto_jax.diff.sensitivity` does, with the x-part of its costate (the θ rows
``θ_{k+1} = θ_k`` and the free θ_0 do not depend on φ).  ``dJ*/dφ = ∂_φℒ``
(envelope theorem).

Differentiable outputs: ``theta`` (e.g. ``dT*/dφ``), ``x``, ``u``, ``cost``,
``raw_cost`` and ``t`` (``τ T*``); ``K`` is not (NaN derivatives where it carries a
cotangent).
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from pronto_jax.core import derivatives, free
from pronto_jax.core.derivatives import discretization
from pronto_jax.core.regulator import regulator_and_costate
from pronto_jax.diff.sensitivity import (_cot, _lagrangian, _problem_cotangent, _replace_solution, _split, _tangent_floats, _valid_factor, _weights, _zero_cotangent)
from pronto_jax.diff import sensitivity
from pronto_jax.core.solver import solve


def _w(st, sol):
    return _weights(st.options, sol.x.shape[-1], sol.u.shape[-1])


def _theta_vec(problem, theta_dict):
    return jnp.stack([theta_dict[nm] for nm in free.names(problem)])


class _Model(NamedTuple):
    A: jax.Array
    B: jax.Array
    W: Optional[jax.Array]  # (N, n+m, n+m) the (x, u) Newton weights with the costate below
    lam: jax.Array  # (N+1, n) the multipliers: λ_0 and the regulator's closed-loop costates q_1 … q_N


def _model(problem, x, u, theta, eps, delta, integrator, hockey, weights, hessian=True):
    """The augmented Newton model at the optimum: ``(_Model, ThetaTerms)``.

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
    terms = free.theta_terms(problem, disc, x, u, theta, q_next, eps, delta, hessian=hessian)
    return _Model(A, B, W, lam), terms


def _lq(kd, terms, gx, gu, gN, gt, c=None, z0=None, costate=False):
    N, p = gu.shape[0], gt.shape[0]
    return free.augmented_lq(kd.A, kd.B, terms.C, kd.W, terms.Wzt, terms.Wtt, terms.WN, gx, gu,
                             jnp.zeros((N, p), gx.dtype), gN, gt, z0=z0, c=c, costate=costate)


def _raw(problem, x, u, theta, integrator, hockey):
    return discretization(free.with_theta(problem, theta), integrator, hockey).raw_cost(x, u)


def _L(problem, x, u, theta, lam, eps, delta, integrator, hockey):
    return _lagrangian(free.with_theta(problem, theta), x, u, lam, eps, delta, integrator, hockey)


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict"))
def _jvp_core(problem, x, u, theta, eps, delta, status, dfloats, weights, *, integrator, hockey, strict):
    floats, rebuild, *_ = _split(problem)
    kd, terms = _model(problem, x, u, theta, eps, delta, integrator, hockey, weights)
    lam = kd.lam

    def mixed(xx, uu, th):
        def parts(fl):
            pr = rebuild(fl)
            L, F = _L(pr, xx, uu, th, lam, eps, delta, integrator, hockey)
            return L, F, pr.x0

        _, (dL, dF, dx0) = jax.jvp(parts, (floats,), (dfloats,))
        return dL, (dL, dF, dx0)

    (gx, gu, gt), (dL, dF, dx0) = jax.grad(mixed, argnums=(0, 1, 2), has_aux=True)(x, u, theta)
    dirn, _ = _lq(kd, terms, gx[:-1], gu, gx[-1], gt, c=dF, z0=dx0)
    good = _valid_factor(status, dirn.ok, strict)
    dx, du, dth = dirn.z * good, dirn.v * good, dirn.dtheta * good
    _, draw = jax.jvp(lambda fl, xx, uu, th: _raw(rebuild(fl), xx, uu, th, integrator, hockey),
                      (floats, x, u, theta), (dfloats, dx, du, dth))
    tau = jnp.linspace(0.0, 1.0, x.shape[0])
    names = free.names(problem)
    dT = dth[names.index("T")] if "T" in names else jnp.zeros((), x.dtype)
    return dx, du, dth, dL * good, draw, tau * dT


@functools.partial(jax.jit, static_argnames=("integrator", "hockey", "strict", "Kbar_given"))
def _vjp_core(problem, x, u, theta, eps, delta, status, xbar, ubar, thbar, cbar, rawbar, tbar, Kbar_given,
              weights, *, integrator, hockey, strict):
    floats, rebuild, *_ = _split(problem)
    through = any(a is not None for a in (xbar, ubar, thbar, rawbar, tbar))
    kd, terms = _model(problem, x, u, theta, eps, delta, integrator, hockey, weights, hessian=through)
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
        _, pull = jax.vjp(lambda fl, xx, uu, th: _raw(rebuild(fl), xx, uu, th, integrator, hockey),
                          floats, x, u, theta)
        gf, gx_, gu_, gt_ = pull(rawbar)
        grads, wx, wu, wt = add(gf), wx + gx_, wu + gu_, wt + gt_
    ok = jnp.array(True)
    c = jnp.zeros((), x.dtype) if cbar is None else cbar
    if through:
        dirn, _, p = _lq(kd, terms, -wx[:-1], -wu, -wx[-1], -wt, costate=True)
        zeta, nu, dth, ok = dirn.z, dirn.v, dirn.dtheta, dirn.ok
    if through or cbar is not None:
        def phi(fl):
            pr = rebuild(fl)
            if not through:
                return c * _L(pr, x, u, theta, lam, eps, delta, integrator, hockey)[0]
            f = lambda xx, uu, th: _L(pr, xx, uu, th, lam, eps, delta, integrator, hockey)  # noqa: E731
            (L, F), (dL, _) = jax.jvp(f, (x, u, theta), (zeta, nu, dth))
            return c * L - dL - pr.x0 @ p[0] - jnp.sum(F * p[1:])

        grads = add(jax.grad(phi)(floats))
    good = _valid_factor(status, ok, strict)
    if Kbar_given:  # the gains of a free problem are not differentiated: say so loudly
        good = good * jnp.nan
    return [g * good for g in grads]


def solution_jvp(problem, solution, dproblem, *, options=None, strict=True):
    """Directional derivatives of a free problem's optimum along the data tangent ``dproblem``.

    Returns a dict with ``theta`` ``{name: dθ}``, ``x``, ``u``, ``cost``, ``raw_cost``, ``t``.
    """
    from pronto_jax.diff.sensitivity import _static_for
    st = _static_for(problem, (solution.x, solution.u), options, strict, False)
    dfl = _tangent_floats(problem, dproblem)
    th = _theta_vec(problem, solution.theta)
    dx, du, dth, dc, draw, dt = _jvp_core(problem, solution.x, solution.u, th, solution.eps, solution.delta,
                                          solution.status, dfl, _w(st, solution), integrator=st.integrator,
                                          hockey=st.hockey, strict=st.strict)
    return dict(theta=free.as_dict(problem, dth), x=dx, u=du, cost=dc, raw_cost=draw, t=dt)


# -- the custom rules -------------------------------------------------------------------------
@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def solve_rev(st, problem, guess):
    return solve(problem, guess, options=st.options)


def _unwrap(tree):
    from jax.custom_derivatives import CustomVJPPrimal
    return jax.tree.map(lambda a: a.value if isinstance(a, CustomVJPPrimal) else a, tree,
                        is_leaf=lambda a: isinstance(a, CustomVJPPrimal))


def _rev_fwd(st, problem, guess):
    problem, guess = _unwrap((problem, guess))
    sol = solve(problem, guess, options=st.options)
    return sol, (problem, sol.x, sol.u, _theta_vec(problem, sol.theta), sol.eps, sol.delta, sol.status)


def _rev_bwd(st, res, sbar):
    problem, x, u, theta, eps, delta, status = res
    thbar = None
    if sbar.theta is not None:
        cts = [_cot(sbar.theta[nm]) for nm in free.names(problem)]
        if any(c is not None for c in cts):
            thbar = jnp.stack([jnp.zeros((), x.dtype) if c is None else c for c in cts])
    g = _vjp_core(problem, x, u, theta, eps, delta, status, _cot(sbar.x), _cot(sbar.u), thbar, _cot(sbar.cost),
                  _cot(sbar.raw_cost), _cot(sbar.t), _cot(sbar.K) is not None,
                  _weights(st.options, x.shape[-1], u.shape[-1]), integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    return _problem_cotangent(problem, g), None


solve_rev.defvjp(_rev_fwd, _rev_bwd, symbolic_zeros=True)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def solve_fwd(st, problem, guess):
    return solve(problem, guess, options=st.options)


@solve_fwd.defjvp
def _fwd_jvp(st, primals, tangents):
    problem, guess = primals
    dproblem, _ = tangents
    sol = solve(problem, guess, options=st.options)
    dfl = _tangent_floats(problem, dproblem)
    th = _theta_vec(problem, sol.theta)
    dx, du, dth, dc, draw, dt = _jvp_core(problem, sol.x, sol.u, th, sol.eps, sol.delta, sol.status, dfl,
                                          _w(st, sol), integrator=st.integrator, hockey=st.hockey, strict=st.strict)
    tan = jax.tree.map(_zero_cotangent, sol)
    nanK = jnp.full(sol.K.shape, jnp.nan)
    tan = _replace_solution(tan, x=dx, u=du, cost=dc, raw_cost=draw, t=dt, K=nanK,
                            theta=free.as_dict(problem, dth))
    return sol, tan


sensitivity.FREE_RULES.update(reverse=solve_rev, forward=solve_fwd)
