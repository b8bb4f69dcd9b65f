"""Time grid and the discrete step map.

Convention (the discrete problem every solver in this project must agree on):

* uniform grid ``t_k = k h``, ``h = T / N``, ``k = 0 … N``;
* zero-order-hold inputs: ``u_k`` is held on ``[t_k, t_{k+1})``;
* the step map ``x_{k+1} = F(x_k, u_k, t_k)`` is **one** step of an explicit
  Runge-Kutta method whose Butcher tableau is taken from diffrax
  (classic 4th-order Runge-Kutta by default, ``"tsit5"``, ``"heun"``,
  ``"euler"`` selectable, or any ``diffrax.AbstractERK`` instance);
* the objective is ``J = Σ_k h·l(x_k, u_k, t_k) + m(x_N)``.

An independent solver given the same grid, integrator and cost must find the
same optimum (the tests check this against IPOPT through CasADi).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np


class RK4(diffrax.AbstractERK):
    """The classic 4th-order Runge-Kutta method as a diffrax solver.

    diffrax ships no classic RK4; this is its tableau (c = 0, ½, ½, 1;
    b = 1/6, 1/3, 1/3, 1/6) on diffrax's explicit Runge-Kutta machinery, so it
    can also be passed to ``diffrax.diffeqsolve``.  The embedded error estimate
    (RK4 against Euler) is only there to satisfy the interface.
    """

    tableau = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.array([1 / 6 - 1.0, 1 / 3, 1 / 3, 1 / 6]),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):  # noqa: D102
        return 4


class Tableau(NamedTuple):
    """An explicit Runge-Kutta tableau: ``a (s, s)`` strictly lower, ``b (s,)``, ``c (s,)``."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    order: int


INTEGRATORS = ("rk4", "tsit5", "heun", "euler")
_ORDERS = {"rk4": 4, "tsit5": 5, "heun": 2, "euler": 1}


def _solver_for(name):
    return {"rk4": RK4(), "tsit5": diffrax.Tsit5(), "heun": diffrax.Heun()}[name]


@functools.lru_cache(maxsize=None)
def _tableau_by_name(name: str) -> Tableau:
    if name == "euler":
        return Tableau(np.zeros((1, 1)), np.ones(1), np.zeros(1), 1)
    return _from_diffrax(_solver_for(name).tableau, _ORDERS[name])


def _from_diffrax(tab: diffrax.ButcherTableau, order: int) -> Tableau:
    s = len(tab.b_sol)
    a = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        a[i + 1, : len(row)] = row
    c = np.concatenate([[tab.c1], np.asarray(tab.c)])
    b = np.asarray(tab.b_sol, dtype=float)
    # Drop trailing stages that carry no weight (FSAL stages such as Tsit5's 7th):
    # they do not change x_{k+1}.
    while s > 1 and b[s - 1] == 0.0:
        s -= 1
    return Tableau(a[:s, :s], b[:s], c[:s], order)


def tableau(integrator) -> Tableau:
    """The Butcher tableau of ``integrator`` (a name in ``INTEGRATORS`` or a diffrax ERK)."""
    if isinstance(integrator, str):
        key = integrator.lower()
        if key not in INTEGRATORS:
            raise ValueError(
                f"integrator: expected one of {INTEGRATORS} or a diffrax.AbstractERK, got {integrator!r}"
            )
        return _tableau_by_name(key)
    if isinstance(integrator, diffrax.AbstractERK):
        try:
            order = int(integrator.order(None))
        except Exception:  # pragma: no cover - solvers whose order needs terms
            order = 0
        return _from_diffrax(integrator.tableau, order)
    raise ValueError(
        f"integrator: expected one of {INTEGRATORS} or a diffrax.AbstractERK, got {integrator!r}"
    )


def rk_step(f, x, u, t, h, params, tab: Tableau):
    """One explicit Runge-Kutta step with the input held: ``x + h Σ_i b_i k_i``.

    ``k_i = f(x + h Σ_j a_ij k_j, u, t + c_i h, params)``.  ``x: (n,)``, ``u: (m,)``.
    Zero tableau entries are skipped.  (Derivatives of the step are taken stage
    by stage in :func:`rk_linearize` and :func:`rk_weighted_hessian`, never by
    differentiating this composition.)
    """
    ks = []
    for i in range(len(tab.b)):
        xi = x
        for j in range(i):
            if tab.a[i, j] != 0.0:
                xi = xi + (h * tab.a[i, j]) * ks[j]
        ks.append(f(xi, u, t + tab.c[i] * h, params))
    incr = sum(float(tab.b[i]) * ks[i] for i in range(len(ks)) if tab.b[i] != 0.0)
    return x + h * incr


def grid(T, N: int):
    """Uniform time grid ``t (N+1,)`` on ``[0, T]`` and the step ``h = T/N``.

    Built from normalised time ``τ_k = k/N`` so that every array shape depends on
    ``N`` only and ``T`` may be traced (``vmap`` over ``T``).
    """
    tau = jnp.linspace(0.0, 1.0, N + 1)
    return T * tau, T / N


class Stages(NamedTuple):
    """What one RK step's derivatives need from its stages (for one grid point).

    ``X (s, n)`` the stage states, ``fz (s, n, n+m)`` the Jacobians of ``f`` there,
    ``J (s, n+m, n+m)`` the Jacobian of ``(X_i, u)`` with respect to ``z = (x, u)``.
    """

    X: jax.Array
    fz: jax.Array
    J: jax.Array


def rk_linearize(f, x, u, t, h, params, tab: Tableau):
    """``A = ∂F/∂x``, ``B = ∂F/∂u`` of one RK step, by the chain rule over the stages.

    ``G_i = ∂k_i/∂z = f_z(X_i, u) J_i``, ``J_i = [[I + h Σ_{j<i} a_ij G_j], [0 I]]``,
    ``[A B] = [I 0] + h Σ_i b_i G_i``.  Only the Jacobian of the continuous ``f``
    is differentiated, never the composed step (a much smaller program).
    Returns ``(A (n, n), B (n, m), Stages)``.
    """
    n, m = x.shape[0], u.shape[0]
    s = len(tab.b)
    jac = jax.jacfwd(lambda xx, uu, tt: f(xx, uu, tt, params), argnums=(0, 1))
    top0 = jnp.concatenate([jnp.eye(n), jnp.zeros((n, m))], axis=1)
    bottom = jnp.concatenate([jnp.zeros((m, n)), jnp.eye(m)], axis=1)
    Xs, fzs, Js, ks, Gs = [], [], [], [], []
    for i in range(s):
        Xi, top = x, top0
        for j in range(i):
            if tab.a[i, j] != 0.0:
                Xi = Xi + (h * tab.a[i, j]) * ks[j]
                top = top + (h * tab.a[i, j]) * Gs[j]
        ti = t + tab.c[i] * h
        ki = f(Xi, u, ti, params)
        fx, fu = jac(Xi, u, ti)
        fz = jnp.concatenate([fx, fu], axis=1)
        Ji = jnp.concatenate([top, bottom], axis=0)
        Xs.append(Xi), fzs.append(fz), Js.append(Ji), ks.append(ki), Gs.append(fz @ Ji)
    AB = top0 + h * sum(float(tab.b[i]) * Gs[i] for i in range(s) if tab.b[i] != 0.0)
    return AB[:, :n], AB[:, n:], Stages(jnp.stack(Xs), jnp.stack(fzs), jnp.stack(Js))


def rk_weighted_hessian(f, stages: Stages, u, t, h, params, tab: Tableau, q):
    """``∇²_z (qᵀ F(z))`` of one RK step from its stages (the second-order adjoint).

    Stage adjoints ``μ_i = h b_i q + h Σ_{j>i} a_ji f_x(X_j)ᵀ μ_j``; then
    ``∇²(qᵀF) = Σ_i J_iᵀ ∇²_{(x,u)}(μ_iᵀ f)(X_i, u) J_i``.
    """
    n = stages.X.shape[-1]
    s = len(tab.b)
    mus = [None] * s
    for i in reversed(range(s)):
        mu = h * float(tab.b[i]) * q
        for j in range(i + 1, s):
            if tab.a[j, i] != 0.0:
                mu = mu + (h * tab.a[j, i]) * (stages.fz[j][:, :n].T @ mus[j])
        mus[i] = mu
    mu = jnp.stack(mus)

    def weighted_f(z, ti, mu_i):
        return mu_i @ f(z[:n], z[n:], ti, params)

    z = jnp.concatenate([stages.X, jnp.broadcast_to(u, (s,) + u.shape)], axis=1)
    H = jax.vmap(jax.hessian(weighted_f))(z, t + jnp.asarray(tab.c) * h, mu)
    return jnp.einsum("sai,sab,sbj->ij", stages.J, H, stages.J)
