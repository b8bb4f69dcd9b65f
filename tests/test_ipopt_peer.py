"""The CasADi + IPOPT peer solver (benchmarks/ipopt.py) solves the same discrete problem."""
from __future__ import annotations

import importlib
import importlib.util
import pathlib
import sys

import casadi as ca
import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _load(modname, relpath):
    """Import ``modname``; if that fails (package mid-edit, not installed) load the file."""
    try:
        return importlib.import_module(modname)
    except Exception:
        spec = importlib.util.spec_from_file_location("_t_" + modname.replace(".", "_"), ROOT / relpath)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
        return mod


def _load_peer():
    for name in ("pronto_bench.ipopt", "benchmarks.ipopt"):
        try:
            return importlib.import_module(name)
        except Exception:
            pass
    return _load("benchmarks.ipopt", "benchmarks/ipopt.py")


peer_mod = _load_peer()
jbarrier = _load("pronto_jax.core.barrier", "pronto_jax/barrier.py")
discretize = _load("pronto_jax.core.discretize", "pronto_jax/discretize.py")

IpoptPeer = peer_mod.IpoptPeer
solve_ipopt = peer_mod.solve_ipopt


# --------------------------------------------------------------------------- double integrator


def di_f(x, u, t, p):
    return ca.vertcat(x[1], u[0])


A_DI = np.array([[0.0, 1.0], [0.0, 0.0]])
B_DI = np.array([[0.0], [1.0]])


def rk4_linear(A, B, h):
    """One RK4 step of x' = Ax + Bu with u held: Ad, Bd by hand."""
    n = A.shape[0]
    I = np.eye(n)
    A2, A3, A4 = A @ A, A @ A @ A, A @ A @ A @ A
    Ad = I + h * A + h**2 * A2 / 2 + h**3 * A3 / 6 + h**4 * A4 / 24
    Bd = (h * I + h**2 * A / 2 + h**3 * A2 / 6 + h**4 * A3 / 24) @ B
    return Ad, Bd


def lq_kkt(Ad, Bd, x0, N, h, Q, xr, R, Pf, xf):
    """min Σ_{k<N} h[(x_k−r_k)ᵀQ(x_k−r_k) + u_kᵀRu_k] + (x_N−xf)ᵀPf(x_N−xf), x_{k+1} = Ad x_k + Bd u_k.

    ``xr (N, n)``: the reference r_k at t_k.  Direct solve of the KKT system over
    z = (x_1..x_N, u_0..u_{N-1}).
    """
    n, m = Bd.shape
    nz = n * N + m * N
    H = np.zeros((nz, nz))
    g = np.zeros(nz)
    const = h * (x0 - xr[0]) @ Q @ (x0 - xr[0])

    def xi(k):  # x_k, k = 1..N
        return slice((k - 1) * n, k * n)

    def ui(k):  # u_k, k = 0..N-1
        return slice(n * N + k * m, n * N + (k + 1) * m)

    for k in range(1, N):
        H[xi(k), xi(k)] += 2 * h * Q
        g[xi(k)] += -2 * h * Q @ xr[k]
        const += h * xr[k] @ Q @ xr[k]
    H[xi(N), xi(N)] += 2 * Pf
    g[xi(N)] += -2 * Pf @ xf
    const += xf @ Pf @ xf
    for k in range(N):
        H[ui(k), ui(k)] += 2 * h * R
    E = np.zeros((n * N, nz))
    e = np.zeros(n * N)
    for k in range(N):
        rows = slice(k * n, (k + 1) * n)
        E[rows, xi(k + 1)] = np.eye(n)
        E[rows, ui(k)] = -Bd
        if k == 0:
            e[rows] = Ad @ x0
        else:
            E[rows, xi(k)] = -Ad
    K = np.block([[H, E.T], [E, np.zeros((n * N, n * N))]])
    sol = np.linalg.solve(K, np.concatenate([-g, e]))
    z = sol[:nz]
    cost = 0.5 * z @ H @ z + g @ z + const
    return cost, z[n * N:].reshape(N, m), z[: n * N].reshape(N, n)


def test_lq_matches_discrete_kkt():
    N, T = 20, 2.0
    h = T / N

    def l(x, u, t, p):  # a time-varying reference: checks t_k = k h
        dx = x - p["xr"] * ca.vertcat(ca.cos(t), -ca.sin(t))
        return p["q"][0] * dx[0] ** 2 + p["q"][1] * dx[1] ** 2 + p["r"] * u[0] ** 2

    def m(x, p):
        dx = x - p["xf"]
        return ca.mtimes([dx.T, p["Pf"], dx])

    params = {"q": [1.0, 0.5], "r": 0.1, "xr": np.array([0.5, 0.0]),
              "xf": np.array([0.0, 0.0]), "Pf": np.array([[10.0, 1.0], [1.0, 5.0]])}
    x0 = np.array([1.0, -0.5])
    peer = IpoptPeer(di_f, l, m, x0, T, N, 1, params=params, integrator="rk4")
    Ad, Bd = rk4_linear(A_DI, B_DI, h)

    def ref(T):
        t = np.arange(N) * (T / N)
        return np.array([0.5, 0.0])[None, :] * np.stack([np.cos(t), -np.sin(t)], axis=1)

    res = peer.solve()
    assert res.success, res.status
    cost, u_ref, x_ref = lq_kkt(Ad, Bd, x0, N, h, np.diag([1.0, 0.5]), ref(T),
                                np.array([[0.1]]), params["Pf"], params["xf"])
    np.testing.assert_allclose(res.cost, cost, rtol=1e-8)
    np.testing.assert_allclose(res.u, u_ref, rtol=1e-8, atol=1e-8 * np.abs(u_ref).max())
    np.testing.assert_allclose(res.x[1:], x_ref, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(res.t, np.linspace(0, T, N + 1), rtol=0, atol=1e-15)
    assert res.x.shape == (N + 1, 2) and res.u.shape == (N, 1)
    assert res.setup_seconds > 0 and res.solve_seconds > 0 and res.iterations >= 1
    np.testing.assert_allclose(peer.cost(res.x, res.u)[0], res.cost, rtol=1e-12)

    # Reuse without rebuilding: new x0, T and numeric params are NLP parameters.
    x0b, Tb = np.array([-0.3, 0.8]), 3.0
    Pfb = np.array([[20.0, 0.0], [0.0, 2.0]])
    res2 = peer.solve(x0=x0b, T=Tb, params={"r": 0.3, "Pf": Pfb}, x_guess=res.x, u_guess=res.u)
    assert res2.success, res2.status
    Ad, Bd = rk4_linear(A_DI, B_DI, Tb / N)
    cost2, u_ref2, _ = lq_kkt(Ad, Bd, x0b, N, Tb / N, np.diag([1.0, 0.5]), ref(Tb),
                              np.array([[0.3]]), Pfb, params["xf"])
    np.testing.assert_allclose(res2.cost, cost2, rtol=1e-8)
    np.testing.assert_allclose(res2.u, u_ref2, rtol=1e-8, atol=1e-8 * np.abs(u_ref2).max())


# --------------------------------------------------------------------------- barrier


@pytest.mark.parametrize("delta", [1e-3, 1e-2, 0.1, 0.5])
def test_barrier_and_hockey_stick_match_pronto_jax(delta):
    z = np.concatenate([np.linspace(-3.0, 3.0, 601), delta * np.linspace(-2.0, 3.0, 501),
                        [delta, delta * (1 + 1e-9), delta * (1 - 1e-9), 0.0, 1e-300]])
    assert (z > delta).sum() > 100 and (z <= delta).sum() > 100  # both branches
    zs = ca.SX.sym("z", z.size)
    ds = ca.SX.sym("d")
    fn = ca.Function("b", [zs, ds], [peer_mod.casadi_barrier(zs, ds),
                                     peer_mod.casadi_hockey_stick(zs),
                                     peer_mod.casadi_barrier(peer_mod.casadi_hockey_stick(zs), ds)])
    b_ca, s_ca, bs_ca = (np.asarray(v).ravel() for v in fn(z, delta))
    b_j = np.asarray(jbarrier.barrier(jnp.asarray(z), delta))
    s_j = np.asarray(jbarrier.hockey_stick(jnp.asarray(z)))
    bs_j = np.asarray(jbarrier.barrier(jbarrier.hockey_stick(jnp.asarray(z)), delta))
    assert np.all(np.isfinite(b_ca))
    np.testing.assert_allclose(b_ca, b_j, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(s_ca, s_j, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(bs_ca, bs_j, rtol=1e-13, atol=1e-13)
    # a float delta (not a symbol) gives the same
    b_float = np.asarray(ca.Function("bf", [zs], [peer_mod.casadi_barrier(zs, delta)])(z)).ravel()
    np.testing.assert_allclose(b_float, b_j, rtol=1e-13, atol=1e-13)


# --------------------------------------------------------------------------- step map


@pytest.mark.parametrize("name", ["rk4", "tsit5", "heun", "euler"])
@pytest.mark.parametrize("forced", [False, True])
def test_step_map_matches_rk_step(name, forced):
    a = 0.7 if forced else 0.0  # a time-dependent forcing exercises the stage times c_i

    def f_ca(x, u, t, p):
        return ca.vertcat(x[1], -ca.sin(x[0]) + u[0] + a * ca.cos(3 * t))

    def f_jax(x, u, t, p):
        return jnp.array([x[1], -jnp.sin(x[0]) + u[0] + a * jnp.cos(3 * t)])

    peer = IpoptPeer(f_ca, lambda x, u, t, p: u[0] ** 2, lambda x, p: 0, [0.0, 0.0], 1.0, 2, 1,
                     integrator=name)
    tab = discretize.tableau(name)
    rng = np.random.default_rng(0)
    euler_gap = 0.0
    for _ in range(20):
        x = rng.normal(size=2) * 2
        u = rng.normal(size=1)
        t, h = rng.uniform(0, 5), rng.uniform(0.01, 0.5)
        got = np.asarray(peer.step_function(x, u, t, h, ca.DM.zeros(0, 1))).ravel()
        ref = np.asarray(discretize.rk_step(f_jax, jnp.asarray(x), jnp.asarray(u), t, h, None, tab))
        np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13)
        euler_gap = max(euler_gap, np.abs(ref - (x + h * np.asarray(f_jax(x, u, t, None)))).max())
    if name != "euler":
        assert euler_gap > 1e-6  # the tableau is really used


# --------------------------------------------------------------------------- constraints


def _box_problem():
    def l(x, u, t, p):
        return 0.01 * u[0] ** 2

    def m(x, p):
        return 50.0 * ((x[0] - 1.0) ** 2 + x[1] ** 2)

    def c(x, u, t, p):
        return ca.vertcat(1.0 - u[0] ** 2)

    return l, m, c


def test_hard_mode_active_and_below_barrier():
    l, m, c = _box_problem()
    kw = dict(x0=[0.0, 0.0], T=1.5, N=30, n_inputs=1, constraints=c)
    hard = solve_ipopt(di_f, l, m, mode="hard", **kw)
    bar = solve_ipopt(di_f, l, m, mode="barrier", eps=1e-2, delta=1e-3, **kw)
    assert hard.success, hard.status
    assert bar.success, bar.status
    # hard: the bound is active (bang-bang-like), and never violated beyond the tolerance
    assert abs(np.abs(hard.u).max() - 1.0) < 1e-6
    assert np.all(1.0 - hard.u**2 >= -1e-7)
    assert hard.barrier_cost == 0.0
    # barrier: strictly interior, and its barrier part is positive
    assert np.abs(bar.u).max() < 1.0 - 1e-4
    assert bar.barrier_cost > 0.0
    plain_at_bar = bar.cost - bar.barrier_cost
    assert hard.cost <= plain_at_bar + 1e-10 <= bar.cost + 1e-10
    # the unconstrained problem would violate the bound (the constraint really matters)
    free = solve_ipopt(di_f, l, m, **kw | {"constraints": None})
    assert np.abs(free.u).max() > 1.5


def test_hard_constraints_on_grid_k_below_N():
    """Hard constraints hold at k = 0..N-1 (where the barrier acts), not at x_N."""
    l, m, _ = _box_problem()
    N = 20
    res = solve_ipopt(di_f, l, m, [0.0, 0.0], 1.5, N, 1, mode="hard",
                      constraints=lambda x, u, t, p: ca.vertcat(0.8 - x[0]))
    assert res.success, res.status
    assert res.x[:N, 0].max() <= 0.8 + 1e-8
    assert abs(res.x[:N, 0].max() - 0.8) < 1e-6  # active
    assert res.x[N, 0] > 0.8 + 1e-3  # x_N is free


def test_barrier_objective_assembly():
    """peer.cost = Σ_{k<N} h[l + ε Σ_j β_δ(σ_j(c_j))](x_k, u_k, t_k) + m(x_N), from pronto_jax.core.barrier."""
    N, T, eps, delta = 15, 2.5, 0.03, 0.2

    def l(x, u, t, p):
        return x[0] ** 2 + ca.sin(t) * x[1] + p["r"] * u[0] ** 2

    def m(x, p):
        return 3.0 * x[0] ** 2 + x[1] ** 4

    def c(x, u, t, p):
        return ca.vertcat(1.0 - u[0] ** 2, x[0] + 0.5 + 0.2 * t, 2.0 * (x[1] - ca.cos(t)))

    mask = [False, True, True]
    peer = IpoptPeer(di_f, l, m, [0.3, -0.2], T, N, 1, params={"r": 0.5}, constraints=c,
                     hockey_stick=mask, eps=eps, delta=delta)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(N + 1, 2))
    u = rng.normal(size=(N, 1))
    h = T / N
    t = np.arange(N + 1) * h
    cv = np.stack([1.0 - u[:, 0] ** 2, x[:N, 0] + 0.5 + 0.2 * t[:N], 2.0 * (x[:N, 1] - np.cos(t[:N]))], 1)
    sig = np.where(mask, np.asarray(jbarrier.hockey_stick(jnp.asarray(cv))), cv)
    bar = eps * np.asarray(jbarrier.barrier(jnp.asarray(sig), delta)).sum(axis=1)
    assert (sig <= delta).any() and (sig > delta).any()
    run = x[:N, 0] ** 2 + np.sin(t[:N]) * x[:N, 1] + 0.5 * u[:, 0] ** 2
    expect = h * (run + bar).sum() + 3.0 * x[N, 0] ** 2 + x[N, 1] ** 4
    J, Jb = peer.cost(x, u)
    np.testing.assert_allclose(J, expect, rtol=1e-12)
    np.testing.assert_allclose(Jb, h * bar.sum(), rtol=1e-12)
    # parameters change without a rebuild
    J2, _ = peer.cost(x, u, eps=2 * eps, params={"r": 1.0})
    np.testing.assert_allclose(J2, expect + h * bar.sum() + h * 0.5 * (u[:, 0] ** 2).sum(), rtol=1e-12)


def test_free_time_minimum_time_double_integrator():
    N = 25  # odd: u = +1 (12 steps), 0, −1 (12 steps); x_N = h² j(j+1) = 1 gives T = N/sqrt(j(j+1))
    j = N // 2
    T_discrete = N / np.sqrt(j * (j + 1))

    res = solve_ipopt(di_f, lambda x, u, t, p: 1.0, lambda x, p: 0.0, [0.0, 0.0], 4.0, N, 1,
                      constraints=lambda x, u, t, p: 1.0 - u[0] ** 2, mode="hard",
                      terminal_constraint=lambda x, p: ca.vertcat(x[0] - 1.0, x[1]),
                      free_time=True, T_bounds=(0.5, 10.0))
    assert res.success, res.status
    assert abs(res.T - 2.0) < 1e-2
    np.testing.assert_allclose(res.T, T_discrete, rtol=1e-7)
    np.testing.assert_allclose(res.cost, res.T, rtol=1e-10)  # Σ h·1 = T
    np.testing.assert_allclose(res.x[-1], [1.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(res.t[-1], res.T, rtol=1e-14)
    assert np.all(np.abs(res.u) <= 1.0 + 1e-8)
