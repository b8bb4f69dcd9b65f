"""PRONTO and IPOPT (CasADi, exact Hessian) reach the same optimum of the same discrete problem."""
import casadi as ca
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from problems import PENDULUM_PARAMS, pendulum
from pronto_bench.ipopt import solve_ipopt


def f_ca(x, u, t, p):
    return ca.vertcat(x[1], -ca.sin(x[0]) - p["damping"] * x[1] + u[0])


def l_ca(x, u, t, p):
    return p["r"] * u[0] ** 2 + p["q"] * (x[0] - np.pi) ** 2


def m_ca(x, p):
    return p["w"] * ((x[0] - np.pi) ** 2 + x[1] ** 2)


def c_ca(x, u, t, p):
    return 1.0 - (u[0] / p["u_max"]) ** 2


@pytest.mark.parametrize("integrator", ["rk4", "tsit5"])
def test_constrained_pendulum_matches_ipopt(integrator):
    N, T = 120, 8.0
    opts = pj.Options(integrator=integrator, tol=1e-12)
    sol = pj.solve(pendulum(T=T, N=N, constrained=True, u_max=1.0), jnp.full((N, 1), 0.1), options=opts)
    assert sol.status_name == "converged"
    # the input bound matters: the barrier optimum comes close to |u| = 1
    assert float(jnp.max(jnp.abs(sol.u))) > 0.9
    ref = solve_ipopt(f_ca, l_ca, m_ca, np.zeros(2), T, N, 1, params=dict(PENDULUM_PARAMS, u_max=1.0),
                      constraints=c_ca, eps=float(sol.eps), delta=float(sol.delta),
                      integrator=integrator, x_guess=np.asarray(sol.x) * 0.9,
                      u_guess=np.asarray(sol.u) * 0.9, tol=1e-12)
    assert ref.success
    assert abs(float(sol.cost) - ref.cost) <= 1e-6 * abs(ref.cost)
    np.testing.assert_allclose(np.asarray(sol.u), ref.u, atol=1e-4)
