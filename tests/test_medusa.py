"""Tests of the Medusa model (pronto_jax/vehicles/medusa.py) and the current fields.

Reference values are recomputed here from the model's published parameters (the provenance in pronto_jax/vehicles/medusa.py), independently of
the module (closed forms, scipy integration and root finding, finite differences, CasADi).
"""

import dataclasses
import math
import re

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from pronto_jax.ocean import currents as cu  # noqa: E402
from pronto_jax.vehicles import medusa as md  # noqa: E402

# ---- the parameter table, typed in again for independent checks
RHO, D, K_T0, K_T1 = 1025.0, 0.07, 0.26, -0.26 / 0.9
M_U, M_V, M_R, L = 50.0, 60.0, 4.64, 0.15
X_U, X_UU = -0.2, -25.0
R_A, K_E = 0.1, 0.03
I_PS = (0.1142e-3, 0.4355e-3, 23.5331e-3, 8.2628e-3)  # n^3, n^2, n, 1
I_SB = (0.1175e-3, 0.5602e-3, 29.4185e-3, 14.3139e-3)

P = md.MedusaParams.create()
PARAMS = md.make_params(P)
F_STILL = md.make_dynamics()
F_UNIFORM = md.make_dynamics(cu.uniform)
F_SHEAR = md.make_dynamics(cu.shear_tanh)

f_still = jax.jit(F_STILL)
f_uniform = jax.jit(F_UNIFORM)
f_shear = jax.jit(F_SHEAR)


def _z_map(z, t, params):
    """dx/dt as a function of z = (x, u), shape (8,)."""
    return F_SHEAR(z[: md.N_STATES], z[md.N_STATES :], t, params)


jac_z = jax.jit(jax.jacfwd(_z_map))
hess_z = jax.jit(jax.hessian(_z_map))
power_jit = jax.jit(md.power)


def hand_power(n_ps, n_sb):
    """P = sum (R_a I + K_e 2 pi n) I with the measured cubic currents (W)."""
    total = 0.0
    for n, c in ((n_ps, I_PS), (n_sb, I_SB)):
        i = c[0] * n**3 + c[1] * n**2 + c[2] * n + c[3]
        total += (R_A * i + K_E * 2.0 * math.pi * n) * i
    return total


def simulate(u_const, t_end, x0=None, params=PARAMS, f=f_still):
    """Integrate dx/dt = f(x, u_const) with scipy (DOP853, tight tolerances)."""
    x0 = np.zeros(md.N_STATES) if x0 is None else np.asarray(x0, float)
    u_const = jnp.asarray(u_const, dtype=jnp.float64)
    sol = solve_ivp(
        lambda t, x: np.asarray(f(jnp.asarray(x), u_const, t, params)),
        (0.0, t_end),
        x0,
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        dense_output=False,
    )
    assert sol.success
    return sol.t, sol.y.T


# --------------------------------------------------------------------------- layout, params


def test_layout_and_derived_masses():
    assert md.STATE == ("x", "y", "psi", "u_r", "v_r", "r")
    assert md.INPUT == ("n_ps", "n_sb")
    assert (md.N_STATES, md.N_INPUTS) == (6, 2)
    assert [md.IX, md.IY, md.IPSI, md.IU, md.IV, md.IR] == list(range(6))
    assert (md.INPS, md.INSB) == (0, 1)
    assert (P.m_u, P.m_v, P.m_r, P.m_uv) == pytest.approx((M_U, M_V, M_R, M_U - M_V))
    # static thrust law of the simulator: T = 6.4e-3 n^2 N, 36 N at 75 rps
    assert float(md.thrust(75.0, 0.0, P)) == pytest.approx(36.0, rel=0.005)


@pytest.mark.parametrize(
    "overrides, name",
    [
        ({"m": 0.0}, "m"),
        ({"m": -3.0}, "m"),
        ({"I_z": 0.0}, "I_z"),
        ({"I_z": -1.0}, "I_z"),
        ({"X_u": float("nan")}, "X_u"),
        ({"D": float("inf")}, "D"),
        ({"I_ps_coeffs": (0.1, float("nan"), 0.0, 0.0)}, "I_ps_coeffs"),
        ({"X_udot": 30.0}, "m_u"),
        ({"Y_vdot": 31.0}, "m_v"),
        ({"N_rdot": 5.0}, "m_r"),
        ({"rho": 0.0}, "rho"),
        ({"D": -0.07}, "D"),
        ({"n_min": 75.0}, "n_min"),
        ({"Y_vv": 10.0}, "Y_vv"),
    ],
)
def test_validation_names_parameter(overrides, name):
    with pytest.raises(ValueError, match=f"'{re.escape(name)}'"):
        md.MedusaParams.create(**overrides)


def test_validation_skipped_under_transformations():
    """JAX rebuilds params with tracers; validate() must not fail on them."""
    assert float(jax.jit(lambda p: p.validate().m_u)(P)) == M_U
    stacked = jax.tree.map(lambda *a: jnp.stack(a), P, P.replace(m=35.0))
    stacked.validate()  # batched concrete leaves are checked entrywise
    with pytest.raises(ValueError, match="'m'"):
        jax.tree.map(lambda *a: jnp.stack(a), P, md.MedusaParams(m=-1.0)).validate()


# --------------------------------------------------------------------------- steady surge, power


def test_full_thrust_steady_surge_and_power():
    n = 75.0
    t, xs = simulate([n, n], 60.0)
    u_end = xs[-1, md.IU]
    assert abs(u_end - 1.42) <= 0.03

    # closed form: 2 (rho D^4 K_T0 n^2 + rho D^3 K_T1 u n) = (-X_u - X_|u|u u) u
    def balance(u):
        thrust_total = 2.0 * (RHO * D**4 * K_T0 * n**2 + RHO * D**3 * K_T1 * u * n)
        return thrust_total - (-X_U - X_UU * abs(u)) * u

    u_star = brentq(balance, 0.1, 3.0, xtol=1e-14)
    assert u_end == pytest.approx(u_star, abs=1e-5)  # smooth |.| shifts it by ~1e-7
    # straight run: no sway, no yaw, y and psi stay zero
    assert np.max(np.abs(xs[:, [md.IY, md.IPSI, md.IV, md.IR]])) < 1e-12
    assert xs[-1, md.IX] > 55.0 * u_star

    p_hand = hand_power(n, n)
    assert float(power_jit(jnp.array([n, n]), P)) == pytest.approx(p_hand, rel=1e-12)
    assert p_hand == pytest.approx(2100.0, rel=0.05)


def test_energy_wh_constant_and_zoh():
    n_steps, t_end = 150, 15.0
    t = jnp.linspace(0.0, t_end, n_steps + 1)
    u = jnp.tile(jnp.array([40.0, 55.0]), (n_steps, 1))
    e_hand = hand_power(40.0, 55.0) * t_end / 3600.0
    assert float(md.energy_wh(t, u, P)) == pytest.approx(e_hand, rel=1e-12)
    assert float(md.energy_wh(t_end / n_steps, u, P)) == pytest.approx(e_hand, rel=1e-12)

    # zero-order hold on a non-uniform grid with varying inputs
    rng = np.random.default_rng(3)
    tk = np.cumsum(np.concatenate([[0.0], rng.uniform(0.05, 0.2, 20)]))
    uk = rng.uniform(1.0, 75.0, (20, 2))
    e_zoh = sum((tk[k + 1] - tk[k]) * hand_power(*uk[k]) for k in range(20)) / 3600.0
    assert float(md.energy_wh(jnp.asarray(tk), jnp.asarray(uk), P)) == pytest.approx(
        e_zoh, rel=1e-12
    )


def test_propeller_constraint_scaling():
    c = lambda a, b: np.asarray(md.propeller_constraint(jnp.array([a, b]), P))  # noqa: E731
    np.testing.assert_allclose(c(38.0, 38.0), [1.0, 1.0], rtol=1e-14)
    np.testing.assert_allclose(c(1.0, 75.0), [0.0, 0.0], atol=1e-14)
    lo, hi = c(0.5, 76.0)
    assert lo < 0 and hi < 0
    assert np.all(c(10.0, 70.0) > 0)
    # independent: -(n - 75)(n - 1) / 37^2
    assert c(20.0, 60.0)[1] == pytest.approx(-(60 - 75) * (60 - 1) / 37.0**2, rel=1e-14)


# --------------------------------------------------------------------------- currents


def test_uniform_current_adds_to_ground_velocity():
    rng = np.random.default_rng(0)
    vc = np.array([0.3, -0.2])
    params = md.make_params(P, cu.Current.uniform(*vc))
    for _ in range(5):
        x = rng.normal(size=6)
        u = rng.uniform(1.0, 75.0, 2)
        dx = np.asarray(f_uniform(jnp.asarray(x), jnp.asarray(u), 0.0, params))
        psi, u_r, v_r = x[md.IPSI], x[md.IU], x[md.IV]
        ground = np.array(
            [
                u_r * math.cos(psi) - v_r * math.sin(psi) + vc[0],
                u_r * math.sin(psi) + v_r * math.cos(psi) + vc[1],
            ]
        )
        np.testing.assert_allclose(dx[[md.IX, md.IY]], ground, rtol=1e-13, atol=1e-14)
        # the relative-velocity dynamics do not see a uniform current
        dx0 = np.asarray(f_still(jnp.asarray(x), jnp.asarray(u), 0.0, PARAMS))
        np.testing.assert_allclose(dx[md.IPSI :], dx0[md.IPSI :], rtol=1e-14)


def test_shear_current_and_custom_field():
    x = jnp.array([3.0, 1.3, 0.4, 0.8, 0.1, -0.2])
    u = jnp.array([40.0, 50.0])
    dx_s = np.asarray(f_shear(x, u, 0.0, md.make_params(P, cu.Current.shear_tanh(-0.8))))
    dx_0 = np.asarray(f_still(x, u, 0.0, PARAMS))
    assert dx_s[md.IX] - dx_0[md.IX] == pytest.approx(-0.8 * math.tanh(1.3), rel=1e-13)
    assert dx_s[md.IY] == pytest.approx(dx_0[md.IY], rel=1e-14)

    def swirl(px, py, t):  # time-varying user field
        return 0.1 * jnp.sin(t) * py, -0.1 * px

    cur = cu.Current.custom(swirl)
    assert cu.from_function(swirl) is cur.fn
    f_custom = md.make_dynamics(cur)
    assert f_custom is md.make_dynamics(cur.fn)
    dx_c = np.asarray(f_custom(x, u, 2.0, md.make_params(P, cur)))
    expected = dx_0[[md.IX, md.IY]] + [0.1 * math.sin(2.0) * 1.3, -0.3]
    np.testing.assert_allclose(dx_c[[md.IX, md.IY]], expected, rtol=1e-13)

    fn, cparams = cu.Current.none()
    assert fn is cu.no_current and cparams is None


def test_make_dynamics_is_cached():
    assert md.make_dynamics() is md.make_dynamics(None) is md.make_dynamics(cu.no_current)
    assert md.make_dynamics(cu.uniform) is F_UNIFORM
    assert md.make_dynamics(cu.Current.shear_tanh(-0.5)) is F_SHEAR


# --------------------------------------------------------------------------- yaw sign


def test_equal_propellers_no_yaw():
    psi0 = 0.7
    x0 = np.zeros(6)
    x0[md.IPSI] = psi0
    _, xs = simulate([50.0, 50.0], 20.0, x0)
    assert np.max(np.abs(xs[:, md.IR])) < 1e-12
    assert np.max(np.abs(xs[:, md.IPSI] - psi0)) < 1e-12
    assert np.max(np.abs(xs[:, md.IV])) < 1e-12
    # it goes straight along its heading
    assert xs[-1, md.IY] / xs[-1, md.IX] == pytest.approx(math.tan(psi0), rel=1e-9)


def test_faster_port_propeller_turns_to_starboard():
    _, xs = simulate([60.0, 40.0], 3.0)
    assert xs[-1, md.IPSI] > 0.05  # psi increases
    assert np.all(np.diff(xs[:, md.IPSI]) >= 0)
    assert xs[-1, md.IY] > 0  # NED: heading +x, a starboard turn drifts to +y
    assert xs[-1, md.IR] > 0
    v_ps, v_sb = md.advance_speeds(jnp.asarray(xs[-1]), P)
    assert float(v_ps) > float(v_sb)  # the outer (port) propeller sees faster water
    u_r, r = xs[-1, md.IU], xs[-1, md.IR]
    assert float(v_ps) == pytest.approx(u_r + L * r, rel=1e-14)
    assert float(v_sb) == pytest.approx(u_r - L * r, rel=1e-14)


# --------------------------------------------------------------------------- derivatives


def _central_fd(fun, z, h):
    cols = []
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = h
        cols.append((np.asarray(fun(z + e)) - np.asarray(fun(z - e))) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("seed", [None, 1, 2])
def test_jacobian_and_hessian_match_finite_differences(seed):
    cparams = jnp.asarray(-0.8)
    params = md.make_params(P, cparams)
    t = 0.3
    if seed is None:  # at rest: the smoothed |.| is at its kink
        z = np.concatenate([np.zeros(6), [30.0, 30.0]])
    else:
        rng = np.random.default_rng(seed)
        z = np.concatenate([rng.normal(size=6), rng.uniform(5.0, 70.0, 2)])
    fz = jax.jit(lambda z: _z_map(z, t, params))
    jz = jax.jit(lambda z: jac_z(z, t, params))

    jac = np.asarray(jac_z(jnp.asarray(z), t, params))
    hess = np.asarray(hess_z(jnp.asarray(z), t, params))
    assert np.all(np.isfinite(jac)) and np.all(np.isfinite(hess))
    assert jac.shape == (6, 8) and hess.shape == (6, 8, 8)

    jac_fd = _central_fd(fz, z, 1e-6)
    np.testing.assert_allclose(jac, jac_fd, rtol=1e-5, atol=1e-5 * (1 + np.abs(jac).max()))
    hess_fd = _central_fd(jz, z, 1e-6)
    np.testing.assert_allclose(hess, hess_fd, rtol=1e-5, atol=1e-5 * (1 + np.abs(hess).max()))
    np.testing.assert_allclose(hess, np.swapaxes(hess, 1, 2), atol=1e-12)


def test_grad_with_respect_to_a_parameter():
    x = jnp.array([0.0, 0.0, 0.1, 0.9, 0.05, 0.1])
    u = jnp.array([50.0, 45.0])

    def surge_accel(diameter):
        p = dataclasses.replace(P, D=diameter)
        return F_STILL(x, u, 0.0, md.make_params(p))[md.IU]

    g = float(jax.grad(surge_accel)(0.07))
    h = 1e-6
    g_fd = (float(surge_accel(0.07 + h)) - float(surge_accel(0.07 - h))) / (2 * h)
    assert g == pytest.approx(g_fd, rel=1e-7)


def test_vmap_over_stacked_heterogeneous_vehicles():
    p2 = P.replace(m=35.0, D=0.075, X_uu=-30.0, l=0.2, n_max=70.0)
    pa = md.make_params(P, jnp.array([0.2, 0.0]))
    pb = md.make_params(p2, jnp.array([-0.1, 0.3]))
    stacked = jax.tree.map(lambda *a: jnp.stack(a), pa, pb)
    xs = jnp.array([[0.0, 1.0, 0.3, 0.8, 0.1, 0.05], [2.0, -1.0, -1.0, 1.1, -0.2, -0.1]])
    us = jnp.array([[40.0, 60.0], [70.0, 20.0]])
    ts = jnp.array([0.0, 1.0])
    batched = jax.vmap(F_UNIFORM)(xs, us, ts, stacked)
    for i, p in enumerate((pa, pb)):
        np.testing.assert_allclose(batched[i], F_UNIFORM(xs[i], us[i], ts[i], p), rtol=1e-14)
    assert not np.allclose(batched[0, md.IU :], F_UNIFORM(xs[0], us[0], 0.0, pb)[md.IU :])
    bp = jax.vmap(md.power)(us, stacked["vehicle"])
    np.testing.assert_allclose(bp, [hand_power(40, 60), hand_power(70, 20)], rtol=1e-12)
    bc = jax.vmap(md.propeller_constraint)(us, stacked["vehicle"])
    assert float(bc[1, 0]) == 0.0  # 70 rps is the second vehicle's n_max


# --------------------------------------------------------------------------- CasADi peer


@pytest.mark.parametrize(
    "current", [cu.Current.none(), cu.Current.uniform(0.25, -0.4), cu.Current.shear_tanh(-0.8)]
)
def test_casadi_matches_jax(current):
    casadi = pytest.importorskip("casadi")
    xs, us = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    ts = casadi.SX.sym("t")
    fc = casadi.Function("f", [xs, us, ts], [md.dynamics_casadi(xs, us, ts, P, current)])
    pc = casadi.Function("p", [us], [md.power_casadi(us, P)])
    f = md.make_dynamics(current)
    params = md.make_params(P, current)
    rng = np.random.default_rng(7)
    for _ in range(10):
        x = rng.normal(size=6) * [5, 5, 2, 1, 0.5, 0.5]
        u = rng.uniform(1.0, 75.0, 2)
        t = float(rng.uniform(0, 30))
        dx_c = np.asarray(fc(x, u, t)).ravel()
        dx_j = np.asarray(f(jnp.asarray(x), jnp.asarray(u), t, params))
        np.testing.assert_allclose(dx_c, dx_j, rtol=1e-12, atol=1e-12)
        assert float(pc(u)) == pytest.approx(float(md.power(jnp.asarray(u), P)), rel=1e-12)
    # MX symbols work too
    xm, um = casadi.MX.sym("x", 6), casadi.MX.sym("u", 2)
    fm = casadi.Function("fm", [xm, um], [md.dynamics_casadi(xm, um, 0.0, P, current)])
    np.testing.assert_allclose(
        np.asarray(fm(x, u)).ravel(), np.asarray(fc(x, u, 0.0)).ravel(), rtol=1e-14
    )


def test_casadi_rejects_custom_current():
    casadi = pytest.importorskip("casadi")
    xs, us = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    with pytest.raises(ValueError, match="CasADi"):
        md.dynamics_casadi(xs, us, 0.0, P, cu.Current.custom(lambda a, b, t: (a, b)))


# --------------------------------------------------------------------------- through the solver


def _core_solver():
    try:
        import pronto_jax

        return pronto_jax if all(
            hasattr(pronto_jax, a) for a in ("solve", "Problem", "Options")
        ) else None
    except Exception:  # the core is written in parallel; it may not import yet
        return None


PJ = _core_solver()


@pytest.mark.slow  # the default suite's cold compile time (issue 13); the mission fixtures solve Medusa plans
@pytest.mark.skipif(PJ is None, reason="pronto_jax.solve is not available yet")
def test_min_energy_short_transit_through_solver():
    goal = jnp.array([10.0, 0.0, 0.0])  # (x, y, psi)
    n_steps = 150

    def running_cost(x, u, t, params):
        return md.power(u, params["vehicle"]) / 1000.0  # kW

    def terminal_cost(x, params):
        pos = jnp.stack([x[md.IX], x[md.IY]]) - goal[:2]
        return 100.0 * jnp.sum(pos**2) + 100.0 * (x[md.IPSI] - goal[2]) ** 2

    def constraints(x, u, t, params):
        return md.propeller_constraint(u, params["vehicle"])

    problem = PJ.Problem(
        F_STILL,
        running_cost,
        terminal_cost,
        jnp.zeros(md.N_STATES),
        15.0,
        n_steps,
        PARAMS,
        constraints=constraints,
        n_inputs=md.N_INPUTS,
    )
    guess = jnp.full((n_steps, md.N_INPUTS), 30.0)
    # input weights small against the state's: inputs are tens of rps
    sol = PJ.solve(problem, guess, options=PJ.Options(R_r=1e-2))
    assert bool(sol.converged)
    u = np.asarray(sol.u)
    assert u.shape == (n_steps, 2)
    assert np.all(u >= 1.0) and np.all(u <= 75.0)
    x_end = np.asarray(sol.x)[-1]
    assert np.hypot(x_end[md.IX] - 10.0, x_end[md.IY]) < 0.5

    # re-simulate the zero-order-hold plan with 10x finer RK4 steps: the grid is the true path
    t_grid = np.asarray(sol.t)
    x = np.zeros(md.N_STATES)
    rhs = lambda y, uk, t: np.asarray(f_still(y, uk, t, PARAMS))  # noqa: E731
    for k in range(n_steps):
        uk, dt = jnp.asarray(u[k]), (t_grid[k + 1] - t_grid[k]) / 10
        for j in range(10):
            t = t_grid[k] + j * dt
            k1 = rhs(x, uk, t)
            k2 = rhs(x + 0.5 * dt * k1, uk, t + 0.5 * dt)
            k3 = rhs(x + 0.5 * dt * k2, uk, t + 0.5 * dt)
            k4 = rhs(x + dt * k3, uk, t + dt)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(x, x_end, atol=1e-4)
