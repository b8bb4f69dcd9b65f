"""Implicit differentiation of the optimum (pronto_jax.diff.sensitivity).

(a) an LQ problem: d(u*)/d(x0) against the closed form of a direct KKT solve (numpy),
    and d(u*)/d(data in the dynamics, T) against differences of that closed form;
(b) a Medusa mission with an obstacle (Example 2, N = 150): d(optimal cost)/d(obstacle
    centre), d(optimal cost)/d(current amplitude) and d(optimal trajectory)/d(obstacle
    centre) against central differences of re-solved optima;
(c) the backward pass is one Riccati sweep, not an unrolled loop (structure of its jaxpr).
"""
import jax
import jax.extend.core as jex
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.app import examples
from pronto_jax.missions import build
from pronto_jax.diff.sensitivity import (lq_affine, replace_data, solution_jvp, solution_vjp, solve_differentiable)

# -- (a) an LQ problem ------------------------------------------------------------------------
LQ_N, LQ_T = 30, 3.0
LQ_PARAMS = {"a": 0.4, "k": 1.0, "q": 0.5, "r": 0.2, "w": 20.0,
             "target": np.array([0.3, 0.0]), "goal": np.array([1.0, 0.0])}


def lq_f(x, u, t, p):
    return jnp.array([x[1], -p["k"] * x[0] - p["a"] * x[1] + u[0]])


def lq_l(x, u, t, p):
    e = x - p["target"]
    return p["q"] * e @ e + p["r"] * u @ u


def lq_m(x, p):
    e = x - p["goal"]
    return p["w"] * e @ e


def lq_problem(x0=(0.2, -0.1), T=LQ_T, **over):
    return pj.Problem(lq_f, lq_l, lq_m, jnp.asarray(x0), T, LQ_N, dict(LQ_PARAMS, **over), n_inputs=1)


def kkt_closed_form(x0, a=LQ_PARAMS["a"], T=LQ_T):
    """The discrete LQ optimum by one direct KKT solve (numpy); RK4 of a linear system is
    ``A_d = Σ_{j<=4} (hA)^j/j!``, ``B_d = h Σ_{j<4} (hA)^j/(j+1)! B``.

    Returns ``(u (N,), du/dx0 (N, 2))``."""
    p, N, n, m = LQ_PARAMS, LQ_N, 2, 1
    h = T / N
    Ac = np.array([[0.0, 1.0], [-p["k"], -a]])
    Bc = np.array([[0.0], [1.0]])
    M = h * Ac
    Ad = np.eye(2) + M + M @ M / 2 + M @ M @ M / 6 + M @ M @ M @ M / 24
    Bd = h * (np.eye(2) + M / 2 + M @ M / 6 + M @ M @ M / 24) @ Bc
    nx, nw = (N + 1) * n, (N + 1) * n + N * m
    H = np.zeros((nw, nw))
    g = np.zeros(nw)
    for k in range(N):
        H[k * n:(k + 1) * n, k * n:(k + 1) * n] = 2 * h * p["q"] * np.eye(n)
        g[k * n:(k + 1) * n] = -2 * h * p["q"] * p["target"]
        H[nx + k, nx + k] = 2 * h * p["r"]
    H[N * n:, N * n:][:n, :n] = 2 * p["w"] * np.eye(n)
    g[N * n:(N + 1) * n] = -2 * p["w"] * p["goal"]
    G = np.zeros(((N + 1) * n, nw))
    G[:n, :n] = np.eye(n)
    for k in range(N):
        r = (k + 1) * n
        G[r:r + n, (k + 1) * n:(k + 2) * n] = np.eye(n)
        G[r:r + n, k * n:(k + 1) * n] = -Ad
        G[r:r + n, nx + k:nx + k + 1] = -Bd
    KKT = np.block([[H, G.T], [G, np.zeros((G.shape[0], G.shape[0]))]])
    rhs = np.concatenate([-g, np.zeros(G.shape[0])])
    rhs[nw:nw + n] = x0
    sol = np.linalg.solve(KKT, rhs)
    E = np.zeros((KKT.shape[0], n))
    E[nw:nw + n] = np.eye(n)
    dsol = np.linalg.solve(KKT, E)
    return sol[nx:nw], dsol[nx:nw]


@pytest.fixture(scope="module")
def lq():
    prob = lq_problem()
    sol = pj.solve(prob)
    assert sol.status_name == "converged"
    return prob, sol


def test_lq_dudx0_matches_direct_kkt_solve(lq):
    prob, sol = lq
    x0 = prob.x0
    u_ref, du_ref = kkt_closed_form(np.asarray(x0))
    assert np.max(np.abs(np.asarray(sol.u[:, 0]) - u_ref)) < 1e-9
    rev = jax.jacrev(lambda z: solve_differentiable(prob.replace(x0=z), sol).u[:, 0])(x0)
    fwd = jax.jacfwd(lambda z: solve_differentiable(prob.replace(x0=z), sol, mode="forward").u[:, 0])(x0)
    scale = np.max(np.abs(du_ref))
    assert np.max(np.abs(np.asarray(rev) - du_ref)) < 1e-9 * scale
    assert np.max(np.abs(np.asarray(fwd) - du_ref)) < 1e-9 * scale
    # the optimal cost's gradient in x0 is the costate λ_0 (envelope theorem)
    gJ = jax.grad(lambda z: solve_differentiable(prob.replace(x0=z), sol).cost)(x0)
    hh = 1e-5
    fd = [(float(pj.solve(prob.replace(x0=x0.at[i].add(hh))).cost)
           - float(pj.solve(prob.replace(x0=x0.at[i].add(-hh))).cost)) / (2 * hh) for i in range(2)]
    np.testing.assert_allclose(np.asarray(gJ), fd, rtol=1e-6)


def test_lq_derivatives_through_dynamics_and_T(lq):
    """∂F/∂θ (the damping a in the dynamics) and T (through h = T/N and the grid)."""
    prob, sol = lq
    x0 = np.asarray(prob.x0)

    def u_of(a, T):
        p = prob.replace(T=T, params=dict(prob.params, a=a))
        return solve_differentiable(p, sol).u[:, 0]

    a0, T0 = LQ_PARAMS["a"], LQ_T
    da, dT = jax.jacrev(u_of, argnums=(0, 1))(jnp.asarray(a0), jnp.asarray(T0))
    hh = 1e-5
    fd_a = (kkt_closed_form(x0, a=a0 + hh)[0] - kkt_closed_form(x0, a=a0 - hh)[0]) / (2 * hh)
    fd_T = (kkt_closed_form(x0, T=T0 + hh)[0] - kkt_closed_form(x0, T=T0 - hh)[0]) / (2 * hh)
    np.testing.assert_allclose(np.asarray(da), fd_a, atol=1e-7 * np.max(np.abs(fd_a)))
    np.testing.assert_allclose(np.asarray(dT), fd_T, atol=1e-7 * np.max(np.abs(fd_T)))


def test_forward_and_reverse_modes_are_adjoint(lq):
    """⟨w̄, J dθ⟩ = ⟨Jᵀ w̄, dθ⟩ over every differentiable output (x, u, cost, raw_cost, K, t)."""
    prob, sol = lq
    rng = np.random.default_rng(1)
    w = {k: jnp.asarray(rng.normal(size=np.shape(getattr(sol, k)))) for k in ("x", "u", "cost", "raw_cost", "K", "t")}
    dprob = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=np.shape(a))), prob)
    tan = solution_jvp(prob, sol, dprob, gains=True)
    lhs = sum(float(jnp.sum(w[k] * tan[k])) for k in w)
    cot = solution_vjp(prob, sol, **w)
    rhs = sum(float(jnp.sum(a * b)) for a, b in zip(jax.tree.leaves(cot), jax.tree.leaves(dprob)))
    assert abs(lhs - rhs) <= 1e-10 * max(1.0, abs(lhs))


def test_lq_affine_costate_and_constraints():
    """The affine LQ solver: dynamics rows hold, p is its costate, p_0 = ∂(optimal value)/∂z_0."""
    rng = np.random.default_rng(2)
    N, n, m = 12, 3, 2
    A = jnp.asarray(np.eye(n) + 0.1 * rng.normal(size=(N, n, n)))
    B = jnp.asarray(0.3 * rng.normal(size=(N, n, m)))
    Q = jnp.asarray(np.broadcast_to(np.eye(n), (N, n, n)) * 0.5)
    S = jnp.asarray(0.05 * rng.normal(size=(N, n, m)))
    R = jnp.asarray(np.broadcast_to(np.eye(m), (N, m, m)))
    gx, gu = jnp.asarray(rng.normal(size=(N, n))), jnp.asarray(rng.normal(size=(N, m)))
    gN, PN = jnp.asarray(rng.normal(size=n)), jnp.eye(n) * 2.0
    c, z0 = jnp.asarray(rng.normal(size=(N, n))), jnp.asarray(rng.normal(size=n))
    s = lq_affine(A, B, Q, S, R, gx, gu, gN, PN, c, z0)
    assert bool(s.ok)
    np.testing.assert_allclose(s.z[1:], jnp.einsum("kij,kj->ki", A, s.z[:-1]) + jnp.einsum("kij,kj->ki", B, s.v) + c,
                               atol=1e-12)
    np.testing.assert_allclose(s.z[0], z0, atol=0)
    p_next = s.p[1:]
    np.testing.assert_allclose(s.p[:-1], jnp.einsum("kij,kj->ki", Q, s.z[:-1]) + jnp.einsum("kij,kj->ki", S, s.v)
                               + gx + jnp.einsum("kji,kj->ki", A, p_next), atol=1e-10)
    # stationarity in v: Sᵀz + R v + gu + Bᵀ p_{k+1} = 0
    np.testing.assert_allclose(jnp.einsum("kji,kj->ki", S, s.z[:-1]) + jnp.einsum("kij,kj->ki", R, s.v) + gu
                               + jnp.einsum("kji,kj->ki", B, p_next), 0.0, atol=1e-10)

    def value(z0):
        t = lq_affine(A, B, Q, S, R, gx, gu, gN, PN, c, z0)
        run = 0.5 * jnp.einsum("ki,kij,kj->", t.z[:-1], Q, t.z[:-1]) + jnp.einsum("ki,kij,kj->", t.z[:-1], S, t.v) \
            + 0.5 * jnp.einsum("ki,kij,kj->", t.v, R, t.v) + jnp.sum(gx * t.z[:-1]) + jnp.sum(gu * t.v)
        return run + 0.5 * t.z[-1] @ PN @ t.z[-1] + gN @ t.z[-1]

    np.testing.assert_allclose(jax.grad(value)(z0), s.p[0], rtol=1e-9, atol=1e-10)


# -- (c) the backward pass is one sweep ---------------------------------------------------------
def _primitives(jaxpr, out=None):
    """Names of every primitive in a jaxpr, nested jaxprs (jit, cond, scan, while) included."""
    out = [] if out is None else out
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    for eqn in jaxpr.eqns:
        out.append(eqn.primitive.name)
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                if isinstance(sub, (jex.ClosedJaxpr, jex.Jaxpr)):
                    _primitives(sub, out)
    return out


def _factorising_scans(jaxpr, out=None):
    """The scans whose own body factorises a matrix: a ``cholesky`` primitive, or the ``sqrt``
    of the column-by-column Cholesky of ``pronto_jax.core.linalg`` (small matrices)."""
    out = [0] if out is None else out
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    for eqn in jaxpr.eqns:
        subs = [sub for v in eqn.params.values() for sub in (v if isinstance(v, (tuple, list)) else (v,))
                if isinstance(sub, (jex.ClosedJaxpr, jex.Jaxpr))]
        if eqn.primitive.name == "scan":
            body = getattr(subs[0], "jaxpr", subs[0])
            names = {e.primitive.name for e in body.eqns}
            out[0] += bool(names & {"cholesky", "sqrt"})
        for sub in subs:
            _factorising_scans(sub, out)
    return out[0]


def test_backward_pass_is_one_riccati_sweep_not_an_unrolled_loop(lq):
    prob, sol = lq
    x0 = prob.x0
    guess = (sol.x, sol.u)
    f = lambda z, g=guess: solve_differentiable(replace_data(prob, x0=z), g)  # traceable (no validation)
    fwd_prims = _primitives(jax.make_jaxpr(f)(x0, guess))
    assert fwd_prims.count("while") >= 1  # the forward solve is the Newton while loop

    # d(trajectory): the pullback holds no while loop and exactly one Cholesky-factorising scan
    _, pull_x = jax.vjp(lambda z: f(z).x, x0)
    prims = _primitives(jax.make_jaxpr(pull_x)(jnp.ones_like(sol.x)))
    assert "while" not in prims
    assert _factorising_scans(jax.make_jaxpr(pull_x)(jnp.ones_like(sol.x))) == 1  # the one Riccati sweep

    # d(cost): the envelope theorem, no LQ sweep at all
    _, pull_c = jax.vjp(lambda z: f(z).cost, x0)
    prims = _primitives(jax.make_jaxpr(pull_c)(jnp.ones(())))
    assert "while" not in prims and "cholesky" not in prims
    assert _factorising_scans(jax.make_jaxpr(pull_c)(jnp.ones(()))) == 0


# -- (b) a Medusa mission with an obstacle -----------------------------------------------------
def _with(prob, centre=None, current=None):
    p = dict(prob.params)
    if centre is not None:
        p["obstacles"] = p["obstacles"].at[0, :2].set(centre)
    if current is not None:
        p["current"] = current
    return replace_data(prob, params=p)  # no re-validation: the cheap form under grad


@pytest.fixture(scope="module")
def medusa_obstacle():
    mission = examples.example2(N=150)
    prob = build.build_problem(mission)
    opts = build.options(mission).replace(tol=1e-14)
    sol = pj.solve(prob, build.guess(mission, mission.T), options=opts)
    sol = pj.solve(prob, sol, options=opts)  # tighter: a warm re-solve at tol 1e-14
    assert sol.status_name == "converged"
    # still a valid plan on the grid at N = 150: at the goal, outside the safety circle
    xN = np.asarray(sol.x[-1])
    assert np.linalg.norm(xN[:2] - np.asarray(prob.params["goal"][0, :2])) < 0.5
    ob = np.asarray(prob.params["obstacles"][0])
    clearance = np.linalg.norm(np.asarray(sol.x[:, :2]) - ob[:2], axis=1) - (ob[2] - float(prob.params["plan_margin"]))
    assert clearance.min() > 0
    assert clearance.min() < 1.0  # the obstacle matters: the path passes close to it
    return prob, sol, opts


def _fd(prob, sol, opts, make, theta, h):
    """Central differences of re-solved optima (warm-started from the optimum)."""
    plus = pj.solve(make(theta + h), sol, options=opts)
    minus = pj.solve(make(theta - h), sol, options=opts)
    assert plus.status_name == "converged" and minus.status_name == "converged"
    return plus, minus


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_medusa_cost_sensitivity_to_obstacle_and_current(medusa_obstacle):
    prob, sol, opts = medusa_obstacle
    c0 = prob.params["obstacles"][0, :2]
    a0 = prob.params["current"]
    g_c = jax.grad(lambda c: solve_differentiable(_with(prob, centre=c), sol, options=opts).cost)(c0)
    g_a = jax.grad(lambda a: solve_differentiable(_with(prob, current=a), sol, options=opts).cost)(a0)
    h = 1e-3
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        plus, minus = _fd(prob, sol, opts, lambda c: _with(prob, centre=c), c0, e)
        fd = (float(plus.cost) - float(minus.cost)) / (2 * h)
        assert abs(float(g_c[i]) - fd) <= 1e-4 * abs(fd), (i, float(g_c[i]), fd)
    plus, minus = _fd(prob, sol, opts, lambda a: _with(prob, current=a), a0, h)
    fd = (float(plus.cost) - float(minus.cost)) / (2 * h)
    assert abs(float(g_a) - fd) <= 1e-4 * abs(fd), (float(g_a), fd)
    assert abs(float(g_c[1])) > 0.1 and abs(fd) > 0.1  # both are real effects


@pytest.mark.slow  # forward and reverse programs of a Medusa solve: over a minute of CPU on 2 cores
def test_medusa_trajectory_sensitivity_to_obstacle(medusa_obstacle):
    prob, sol, opts = medusa_obstacle
    c0 = prob.params["obstacles"][0, :2]
    h = 1e-3
    e = jnp.array([0.0, 1.0])  # move the obstacle across the path
    _, tan = jax.jvp(lambda c: solve_differentiable(_with(prob, centre=c), sol, options=opts, mode="forward"),
                     (c0,), (e,))
    plus, minus = _fd(prob, sol, opts, lambda c: _with(prob, centre=c), c0, h * e)
    for name in ("x", "u"):
        fd = (getattr(plus, name) - getattr(minus, name)) / (2 * h)
        err = float(jnp.linalg.norm(getattr(tan, name) - fd) / jnp.linalg.norm(fd))
        assert err <= 1e-4, (name, err)
    # a VJP row (reverse mode) of a weighted trajectory agrees with the JVP and the differences
    w = jnp.asarray(np.random.default_rng(0).normal(size=sol.x.shape))
    g = jax.grad(lambda c: jnp.sum(w * solve_differentiable(_with(prob, centre=c), sol, options=opts).x))(c0)
    fd_row = float(jnp.sum(w * (plus.x - minus.x)) / (2 * h))
    assert abs(float(g[1]) - float(jnp.sum(w * tan.x))) <= 1e-9 * abs(fd_row)
    assert abs(float(g[1]) - fd_row) <= 1e-4 * abs(fd_row)
