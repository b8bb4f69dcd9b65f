"""Free static parameters θ (the final time first of all) as decision variables of the Newton step.

A problem may name some of its data as free (``Problem(free={"T": (lo, hi)})``, or
scalar leaves of a dict ``params``: ``free={"T": (10, 40), "speed": (0.1, 1)}``).  The
discrete problem is then

    min_{x, u, θ}  Σ_k h(θ) L(x_k, u_k, t_k(θ); θ) + m̃(x_N, θ)
    s.t.           x_{k+1} = F(x_k, u_k, t_k(θ); θ),   x_0 = x0

with ``h = T/N``, ``t_k = k h`` (a time-varying current or obstacle sees the scaled
times), ``L`` the running cost with the path-constraint barrier, and
``m̃ = m + ε Σ β_δ(g) + b(θ)`` the terminal cost with the barrier of the terminal
constraints and the log barrier of the bounds of θ: ``b(θ) = −ε Σ_i log((θ_i − lo_i)/(hi_i − lo_i))
+ log((hi_i − θ_i)/(hi_i − lo_i))`` at the solver's ε.

Newton step.  θ is a constant extra state: ``z̃ = (z, δθ)``,
``z̃_{k+1} = Ã_k z̃_k + B̃_k v_k`` with ``Ã_k = [[A_k, C_k], [0, I]]``, ``C_k = ∂F_k/∂θ``,
``B̃_k = [B_k; 0]``.  The second-order weights of the
PRONTO model ``∇²(h L_k + q_{k+1}ᵀ F_k)`` gain the cross terms ``∂_θ∇_{(x,u)}`` and
``∂²_θ`` (the (x, u) block is the solver's own, block-wise for separable dynamics); the
linear terms gain ``∂_θ(h L_k)`` and ``∂_θ m̃``.  The step's θ terms are taken stage by
stage, θ an input held over the step (:func:`theta_terms`): the θ columns of the stage
Jacobians, the stage adjoints, and one Hessian-vector product per θ dimension at each stage;
the running cost's by forward over reverse.  The costate
``q`` is the regulator's: the θ-row of the augmented system is ``θ_{k+1} = θ_k``,
whose Hessian vanishes, and the augmented regulator's state gain equals the
plain one (the θ column is never used: θ is the same on both sides of the
projection).  One Riccati sweep on the augmented system leaves the value
``V_0(z̃) = ½ z̃ᵀP̃_0 z̃ + r̃_0ᵀ z̃`` at ``k = 0``, where ``z̃_0 = (0, δθ)`` with δθ free:
``δθ = −P̃_0[θθ]⁻¹ r̃_0[θ]`` (the Schur complement of the KKT system in δθ), and
the forward rollout from ``z̃_0``.  The descent tiers are those of
:func:`pronto_jax.core.descent.descent_direction`; a ``P̃_0[θθ]`` that is not positive
definite fails a tier like a ``Quu``.  The line search tries ``θ + γ δθ`` with the
projection of ``(x + γ z, u + γ v)`` at the trial θ; a trial outside the bounds is
rejected (the log barrier of the bounds is ``+inf`` there).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import discretize
from pronto_jax.core.descent import (SHIFT_MAX, SHIFT_MIN, DirectionKind, first_usable, lq_backward, lq_forward, tier)
from pronto_jax.core.linalg import cho_solve, cholesky, mv, sym

#: Relative distance from a bound where the initial θ is moved to (if given on or past it).
INTERIOR = 1e-3


# -- θ in and out of a Problem -------------------------------------------------------------------
def check_free(free, params):
    """``Problem.free`` validated: a tuple of ``(name, lo, hi)`` (static, hashable)."""
    if free is None:
        return None
    if isinstance(free, tuple) and all(isinstance(f, tuple) and len(f) == 3 for f in free):
        free = {f[0]: (f[1], f[2]) for f in free}  # the validated form (Problem.replace)
    if not isinstance(free, dict) or not free:
        raise ValueError(f"free: expected None or a non-empty dict name -> (lo, hi), got {free!r}")
    out = []
    for name, b in free.items():
        if not isinstance(name, str):
            raise ValueError(f"free: expected names as strings ('T' or a key of params), got {name!r}")
        if name != "T":
            if not isinstance(params, dict) or name not in params:
                raise ValueError(f"free: {name!r} is neither 'T' nor a key of params (a dict)")
            leaf = params[name]
            if not hasattr(leaf, "shape") or tuple(leaf.shape) != ():
                raise ValueError(f"free: params[{name!r}] must be a scalar to be free, got shape "
                                 f"{getattr(leaf, 'shape', None)}")
        try:
            lo, hi = (float(v) for v in b)
        except (TypeError, ValueError) as err:
            raise ValueError(f"free: expected bounds (lo, hi) for {name!r}, got {b!r}") from err
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"free: expected finite bounds lo < hi for {name!r}, got ({lo}, {hi})")
        if name == "T" and lo <= 0.0:
            raise ValueError(f"free: expected a lower bound > 0 for 'T', got {lo}")
        out.append((name, lo, hi))
    return tuple(out)


def names(problem) -> tuple:
    return tuple(f[0] for f in problem.free)


def bounds(problem):
    """``(lo (p,), hi (p,))`` numpy arrays."""
    return (np.array([f[1] for f in problem.free]), np.array([f[2] for f in problem.free]))


def theta_of(problem):
    """The free parameters' current values ``θ (p,)`` (T and/or params leaves)."""
    return jnp.stack([jnp.asarray(problem.T if nm == "T" else problem.params[nm], jnp.float64)
                      for nm in names(problem)])


def initial_theta(problem):
    """:func:`theta_of`, moved strictly inside the bounds (``INTERIOR`` of the range)."""
    lo, hi = bounds(problem)
    pad = INTERIOR * (hi - lo)
    return jnp.clip(theta_of(problem), lo + pad, hi - pad)


def with_theta(problem, theta):
    """``problem`` with its free parameters set to ``theta`` (no validation: θ may be traced)."""
    children, aux = problem.tree_flatten()
    x0, T, params = children
    params = dict(params) if isinstance(params, dict) else params
    for i, nm in enumerate(names(problem)):
        if nm == "T":
            T = theta[i]
        else:
            params[nm] = theta[i].astype(jnp.asarray(params[nm]).dtype)
    return type(problem).tree_unflatten(aux, (x0, T, params))


def as_dict(problem, theta) -> dict:
    return {nm: theta[i] for i, nm in enumerate(names(problem))}


def bound_barrier(problem, theta, eps, delta):
    """``b(θ) = −ε Σ_i [log s_lo,i + log s_hi,i]``, ``s`` the normalised distances of θ to its bounds.

    A true log barrier (``+inf`` on and outside a bound), not the approximate one of
    the path constraints: a bound of θ (``T > 0``) must never be crossed, and a trial
    outside is rejected by its cost.  (``delta`` is unused: same signature as the others.)
    """
    del delta
    lo, hi = bounds(problem)
    span = hi - lo
    s = jnp.concatenate([(theta - lo) / span, (hi - theta) / span])
    safe = jnp.where(s > 0, s, 1.0)
    return jnp.where(jnp.all(s > 0), -eps * jnp.sum(jnp.log(safe)), jnp.inf)


# -- derivatives in θ ------------------------------------------------------------------------
class ThetaTerms(NamedTuple):
    """The θ parts of the Newton model at ``(x, u, θ)``.

    ``C (N, n, p)`` = ∂F_k/∂θ; ``Wzt (N, n+m, p)`` = ∂_θ∇_{(x,u)}(h L_k + q_{k+1}ᵀF_k);
    ``Wtt (N, p, p)`` = ∂²_θ of the same; ``hlt (N, p)`` = ∂_θ(h L_k);
    ``mx (n,)``, ``mt (p,)``, ``WN (n+p, n+p)``: gradient and Hessian of the terminal
    cost ``m̃(x_N, θ)`` (terminal barrier and bound barrier included).
    """

    C: jax.Array
    Wzt: jax.Array
    Wtt: jax.Array
    hlt: jax.Array
    mx: jax.Array
    mt: jax.Array
    WN: jax.Array


def step_functions(problem, disc: Callable, eps, delta):
    """``(phi, F, mtil)``: the per-step Lagrangian term, step map and terminal cost as functions of θ.

    ``disc(θ) -> Discretization`` of the problem at θ (the solver's).  ``tau = k/N``
    fixes the grid point: ``t_k = τ T(θ)``.
    """

    def d_at(theta):
        return with_theta(problem, theta), disc(theta)

    def F(x, u, theta, tau):
        pt, d = d_at(theta)
        return d.step(x, u, tau * pt.T)

    def phi(x, u, theta, tau, q):
        pt, d = d_at(theta)
        tk = tau * pt.T
        return d.h * d.running(x, u, tk, eps, delta) + q @ d.step(x, u, tk)

    def mtil(xN, theta):
        pt, d = d_at(theta)
        return d.terminal_cost(xN, eps, delta)  # the bound barrier of θ included

    return phi, F, mtil


def theta_terms(problem, disc, x, u, theta, q_next, eps, delta, hessian=True, stages=None) -> ThetaTerms:
    """:class:`ThetaTerms` at ``(x, u, θ)`` with the regulator's costates ``q_{k+1}`` (N, n).

    ``hessian=False``: only ``C``, ``hlt``, ``mx``, ``mt`` (``Wzt``, ``Wtt``, ``WN`` None).
    ``stages``: the solver's linearization at ``(x, u, θ)`` (:class:`pronto_jax.core.discretize.Stages`
    for every step, block-form where ``problem.separable``): its stage states and ``f_z`` are
    used, so that only the θ columns of the stage Jacobians are computed here; without it they
    are computed too.

    The step's θ derivatives are taken stage by stage, as :func:`pronto_jax.core.discretize.rk_linearize`
    and ``rk_weighted_hessian`` take its (x, u) ones, never through the composed step: with
    ``g_i(y) = h(θ) f(X, u, t_k(θ) + c_i h(θ); θ)`` at ``y_i = (X_i, u, θ)`` (``θ`` an input held
    over the step, like ``u``), ``X_i = x + Σ_j a_ij g_j``, ``F = x + Σ_i b_i g_i``:

    - ``D_i = ∂X_i/∂w`` (``w = (x, u, θ)``) by the chain rule over the stages from the Jacobians
      ``G_i = ∂g_i/∂y`` (one ``vmap`` over the stages: one copy of the Jacobian of ``f`` in the
      program), and ``C = ∂F/∂θ`` from them;
    - ``∇²_w(qᵀF)[:, θ] = Σ_i Y_iᵀ ∇²(μ_iᵀ g_i)(y_i) Y_i E_θ`` (``Y_i = ∂y_i/∂w``), with the stage
      adjoints ``μ_i = b_i q + Σ_{j>i} a_ji ∂_X g_jᵀ μ_j``: ``p`` Hessian-vector products of
      ``μ_iᵀ g_i`` at every stage, one ``vmap``;
    - the running cost's ``∂_θ∇_{(x,u,θ)}(h L)`` by forward over reverse, as before.

    Differentiating the composed step instead (its θ-JVP, and the JVP of its gradient) put
    ``s`` chained copies of ``f``'s derivatives in the program: Example 1's free-time solve
    compiled in twice the time.
    """
    N, n, m = u.shape[0], x.shape[-1], u.shape[-1]
    p = theta.shape[0]
    dt = x.dtype
    tau = jnp.arange(N, dtype=dt) / N
    _, _, mtil = step_functions(problem, disc, eps, delta)
    tab = disc(theta).tableau
    if tab is None:  # a discretization without its tableau (not the solver's): RK4
        tab = discretize.tableau("rk4")
    s = len(tab.b)
    a, b, c = (np.asarray(v, dtype=float) for v in (tab.a, tab.b, tab.c))
    f = problem.dynamics
    W_ = n + m + p
    eye = jnp.eye(W_, dtype=dt)
    Ex, Eu, Et = eye[:n], eye[n:n + m], eye[n + m:]

    def stage_fn(y, tk_tau, ci):
        """``g(y) = h f(X, u, t_k + c_i h)`` at θ = y's last p entries."""
        X, uu, th = y[:n], y[n:n + m], y[n + m:]
        pt = with_theta(problem, th)
        T = jnp.asarray(pt.T, dt)
        h = T / N
        return h * f(X, uu, tk_tau * T + ci * h, pt.params)

    def running_fn(xk, uk, th, tk_tau):
        pt, d = with_theta(problem, th), disc(th)
        return d.h * d.running(xk, uk, tk_tau * pt.T, eps, delta)

    cs = jnp.asarray(c, dt)
    lay = None if stages is None else discretize._layout_for(discretize.structure(problem), n, m)

    def theta_jacobian(yi, tk_tau, ci):  # ∂g/∂θ (n, p) at one stage
        return jax.jacfwd(lambda th: stage_fn(jnp.concatenate([yi[:n + m], th]), tk_tau, ci))(yi[n + m:])

    def per_step(xk, uk, tk_tau, qk, st):
        if st is None:  # the stage states (values only), then the Jacobians of g at all of them: one vmap
            pt = with_theta(problem, theta)
            T = jnp.asarray(pt.T, dt)
            Xs, _ = discretize._stages(f, xk, uk, tk_tau * T, T / N, pt.params, tab)
            ys = jnp.concatenate([jnp.stack(Xs), jnp.broadcast_to(uk, (s, m)), jnp.broadcast_to(theta, (s, p))],
                                 axis=1)
            G = jax.vmap(jax.jacfwd(stage_fn), (0, None, 0))(ys, tk_tau, cs)  # (s, n, W)
        else:  # the solver's stage states and f_z (h f_z = ∂g/∂(x, u)); only the θ columns here
            ys = jnp.concatenate([st.X, jnp.broadcast_to(uk, (s, m)), jnp.broadcast_to(theta, (s, p))], axis=1)
            fz = st.fz if lay is None else jax.vmap(lambda fb: discretize._to_dense(fb, lay.dense_fz))(st.fz)
            h = jnp.asarray(with_theta(problem, theta).T, dt) / N
            G = jnp.concatenate([h * fz, jax.vmap(theta_jacobian, (0, None, 0))(ys, tk_tau, cs)], axis=2)
        Y, GY = [], []
        for i in range(s):
            Di = Ex + sum(a[i, j] * GY[j] for j in range(i) if a[i, j] != 0.0)  # ∂X_i/∂w
            Yi = jnp.concatenate([Di, Eu, Et], axis=0)  # (W, W) = ∂y_i/∂w
            Y.append(Yi), GY.append(G[i] @ Yi)
        dF = Ex + sum(b[i] * GY[i] for i in range(s) if b[i] != 0.0)
        C = dF[:, n + m:]
        if not hessian:
            return C, None, None, jax.grad(running_fn, argnums=2)(xk, uk, theta, tk_tau)
        mus = [None] * s
        for i in reversed(range(s)):
            mu = b[i] * qk
            for j in range(i + 1, s):
                if a[j, i] != 0.0:
                    mu = mu + a[j, i] * (G[j][:, :n].T @ mus[j])
            mus[i] = mu
        mu = jnp.stack(mus)
        Ys = jnp.stack(Y)  # (s, W, W)
        V = Ys[:, :, n + m:]  # (s, W, p): Y_i E_θ

        def hvps(yi, ci, mui, Vi):
            grad = jax.grad(lambda yy: mui @ stage_fn(yy, tk_tau, ci))
            return jax.vmap(lambda v: jax.jvp(grad, (yi,), (v,))[1], in_axes=1, out_axes=1)(Vi)  # (W, p)

        R = jax.vmap(hvps)(ys, cs, mu, V)  # (s, W, p)
        HF = jnp.einsum("sab,sac->bc", Ys, R)  # (W, p): ∇²_w(qᵀF)[:, θ]
        g = jax.grad(running_fn, argnums=(0, 1, 2))

        def col(e):
            (_, _, gt), (hx, hu, ht) = jax.jvp(lambda th: g(xk, uk, th, tk_tau), (theta,), (e,))
            return gt, jnp.concatenate([hx, hu]), ht

        gth_run, Hz, Ht = jax.vmap(col, out_axes=(None, 1, 1))(jnp.eye(p, dtype=dt))
        return C, Hz + HF[:n + m], Ht + HF[n + m:], gth_run

    if stages is None:
        C, Wzt, Wtt, hlt = jax.vmap(lambda *args: per_step(*args, None))(x[:-1], u, tau, q_next)
    else:
        C, Wzt, Wtt, hlt = jax.vmap(per_step)(x[:-1], u, tau, q_next, stages)
    mx, mt = jax.grad(mtil, argnums=(0, 1))(x[-1], theta)
    WN = None
    if hessian:
        WN = jax.hessian(lambda w: mtil(w[:n], w[n:]))(jnp.concatenate([x[-1], theta]))
    return ThetaTerms(C, Wzt, Wtt, hlt, mx, mt, WN)


# -- the augmented LQ -----------------------------------------------------------------------
class FreeDirection(NamedTuple):
    z: jax.Array  # (N+1, n)
    v: jax.Array  # (N, m)
    dtheta: jax.Array  # (p,)
    slope: jax.Array  # Dh·ζ, θ terms included
    ok: jax.Array  # every Quu and P̃_0[θθ] positive definite


def augmented_lq(A, B, C, W, Wzt, Wtt, WN, hlx, hlu, hlt, mx, mt, z0=None, dtheta=None, c=None,
                 costate=False):
    """The descent LQ of the augmented system ``z̃ = (z, δθ)`` with ``z̃_0 = (z0, δθ)``, δθ free.

    ``W (N, n+m, n+m)``, ``Wzt (N, n+m, p)``, ``Wtt (N, p, p)``, ``WN (n+p, n+p)``;
    linear terms ``hlx (N, n)``, ``hlu (N, m)``, ``hlt (N, p)``, ``mx (n,)``, ``mt (p,)``;
    optional affine dynamics ``c (N, n)`` (``z_{k+1} = A z + B v + C δθ + c``) and initial
    ``z0 (n,)`` (default 0): the sensitivity LQ of implicit differentiation.
    ``dtheta``: a fixed δθ instead of the minimiser.  Returns :class:`FreeDirection`
    and ``(P̃_0, r̃_0)``, plus with ``costate`` the x-part of ``p_k = P̃_k z̃_k + r̃_k``
    ``(N+1, n)`` (the multipliers of the dynamics rows, as ``sensitivity.lq_affine``).
    """
    N, n = A.shape[0], A.shape[-1]
    p = C.shape[-1]
    m = B.shape[-1]
    dt = A.dtype
    At = jnp.concatenate([jnp.concatenate([A, C], axis=2),
                          jnp.broadcast_to(jnp.concatenate([jnp.zeros((p, n), dt), jnp.eye(p, dtype=dt)], axis=1),
                                           (N, p, n + p))], axis=1)
    Bt = jnp.concatenate([B, jnp.zeros((N, p, m), dt)], axis=1)
    Wxx, Wxu, Wuu = W[:, :n, :n], W[:, :n, n:], W[:, n:, n:]
    Wxt, Wut = Wzt[:, :n], Wzt[:, n:]
    Qt = jnp.concatenate([jnp.concatenate([Wxx, Wxt], axis=2),
                          jnp.concatenate([jnp.swapaxes(Wxt, 1, 2), Wtt], axis=2)], axis=1)
    St = jnp.concatenate([Wxu, jnp.swapaxes(Wut, 1, 2)], axis=1)
    gx = jnp.concatenate([hlx, hlt], axis=1)

    PN = sym(WN)
    rN = jnp.concatenate([mx, mt])
    ct = None if c is None else jnp.concatenate([c, jnp.zeros((N, p), dt)], axis=1)
    sweep = lq_backward(At, Bt, Qt, St, Wuu, gx, hlu, rN, PN, ct, costate=costate)
    P0, r0, ok = sweep.P0, sweep.r0, sweep.ok
    z0 = jnp.zeros((n,), dt) if z0 is None else z0
    if dtheta is None:
        Ltt = cholesky(sym(P0[n:, n:]))
        ok = ok & jnp.all(jnp.isfinite(Ltt))
        dtheta = -cho_solve(Ltt, r0[n:] + mv(P0[n:, :n], z0))
    zall, v = lq_forward(At, Bt, sweep.K, sweep.k, jnp.concatenate([z0, dtheta]), ct)
    z = zall[:, :n]
    slope = jnp.sum(hlx * z[:-1]) + jnp.sum(hlu * v) + (jnp.sum(hlt, axis=0) + mt) @ dtheta + mx @ z[-1]
    out = (FreeDirection(z, v, dtheta, slope, ok), (P0, r0))
    if costate:
        pk = jnp.einsum("kij,kj->ki", sweep.P, zall) + sweep.r
        out = out + (pk[:, :n],)
    return out


def theta_regularizer(problem):
    """The θθ weight of the regularised and first-order tiers: ``diag(1/(hi − lo)²)``."""
    lo, hi = bounds(problem)
    return jnp.diag(jnp.asarray(1.0 / (hi - lo) ** 2))


def descent_direction(problem, A, B, W, Wl, terms: ThetaTerms, hlx, hlu, hQr, hRr, Pr1, mu):
    """The four tiers of :func:`pronto_jax.core.descent.descent_direction` on the augmented system.

    ``W``/``Wl``: the (x, u) Newton / Gauss-Newton weights of the solver (the augmented
    terminal Hessian ``terms.WN`` holds the terminal one).  The Gauss-Newton
    tier keeps the terminal Hessian (barriers of θ and of the terminal constraints)
    and drops the θ cross terms of the steps; the regularisers are ``diag(hQ_r, hR_r)``, ``P_r1`` and :func:`theta_regularizer`.
    Returns ``(FreeDirection, kind, mu_used)``.
    """
    n = A.shape[-1]
    Rt = theta_regularizer(problem)
    first = jnp.zeros_like(W).at[:, :n, :n].set(hQr).at[:, n:, n:].set(hRr)
    firstN = jnp.zeros_like(terms.WN).at[:n, :n].set(Pr1).at[n:, n:].set(Rt)
    zero_zt, zero_tt = jnp.zeros_like(terms.Wzt), jnp.zeros_like(terms.Wtt)
    mu = jnp.clip(jnp.asarray(mu, W.dtype), SHIFT_MIN, SHIFT_MAX)
    NEWTON, REGULARIZED = int(DirectionKind.NEWTON), int(DirectionKind.REGULARIZED)
    GAUSS_NEWTON, FIRST_ORDER = int(DirectionKind.GAUSS_NEWTON), int(DirectionKind.FIRST_ORDER)

    def solve_lq(attempt):
        kind, shift = tier(attempt, mu)
        newton = (kind == NEWTON) | (kind == REGULARIZED)
        s = jnp.where(kind == REGULARIZED, shift, jnp.where(kind == NEWTON, 0.0, 1.0))
        Wt = jnp.where(newton, W, jnp.where(kind == GAUSS_NEWTON, Wl, 0.0)) + s * first
        Wzt = jnp.where(newton, terms.Wzt, zero_zt)
        Wtt = jnp.where(newton, terms.Wtt, zero_tt)
        WNt = jnp.where(kind == FIRST_ORDER, 0.0, terms.WN) + s * firstN
        dirn, _ = augmented_lq(A, B, terms.C, Wt, Wzt, Wtt, WNt, hlx, hlu, terms.hlt, terms.mx, terms.mt)
        return dirn

    return first_usable(solve_lq, mu)


def direction(problem, disc, d, x, u, theta, eps, delta, first, *, W, Wl, Q_r, R_r, P_r1, mu):
    """The solver's descent direction with free θ: ``((Direction, δθ), kind, mu_used)``.

    ``disc(θ) -> Discretization`` at θ; ``d = disc(θ)``; ``first`` the solver's first-order
    data at ``(x, u)`` (:class:`pronto_jax.core.solver.FirstOrder`: regulator gains, costates,
    linearisation, gradients); ``W``, ``Wl`` the (x, u) Newton and Gauss-Newton weights;
    ``Q_r``, ``R_r``, ``P_r1`` the regulator's weights; ``mu`` the Levenberg-Marquardt shift.
    """
    from pronto_jax.core.descent import Direction
    terms = theta_terms(problem, disc, x, u, theta, first.q_next, eps, delta, stages=first.stages)
    fd, kind, mu_used = descent_direction(problem, first.A, first.B, W, Wl, terms, first.hlx, first.hlu,
                                          d.h * Q_r, d.h * R_r, P_r1, mu)
    return (Direction(fd.z, fd.v, fd.slope, fd.ok), fd.dtheta), kind, mu_used

