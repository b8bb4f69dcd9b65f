"""Free static parameters (the final time) as decision variables: pronto_jax.core.free.

Checked against independent references: the closed-form inner LQ of a double
integrator minimised over T by scipy, finite differences of the discrete cost and
step map, a dense solve of the augmented Newton model, IPOPT's free-final-time
solve of the same discrete mission problem, the fixed-T sweep, and finite
differences of re-solved minimum times.
"""
import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.optimize import minimize_scalar

import pronto_jax as pj
from pronto_jax.core.barrier import barrier as _beta
from pronto_jax.core import free
from pronto_jax.core import derivatives
from pronto_jax.core.solver import first_order_data, discretization

# -- a double integrator with J(T) in closed form ------------------------------------------
W_TIME, RHO, GOAL = 0.5, 50.0, np.array([1.0, 0.0])
T_LO, T_HI = 0.5, 10.0
N_DI = 40


def _di_f(x, u, t, p):
    return jnp.array([x[1], u[0]])


def _di_l(x, u, t, p):
    return p["w"] + 0.5 * u[0] ** 2


def _di_m(x, p):
    e = x - jnp.asarray(GOAL)
    return 0.5 * RHO * (e @ e)


def _di_problem(T=3.0, w=W_TIME):
    return pj.Problem(_di_f, _di_l, _di_m, jnp.zeros(2), T, N_DI, {"w": w}, n_inputs=1,
                      free={"T": (T_LO, T_HI)})


def _di_closed_form(T, eps, delta, w=W_TIME):
    """The discrete problem's optimal cost at fixed T (exact ZOH = RK4 for this system), plus b(T)."""
    N, h = N_DI, T / N_DI
    Ad = np.array([[1.0, h], [0.0, 1.0]])
    Bd = np.array([h * h / 2, h])
    G = np.stack([np.linalg.matrix_power(Ad, N - 1 - k) @ Bd for k in range(N)], axis=1)  # x_N = G U
    U = np.linalg.solve(h * np.eye(N) + RHO * G.T @ G, RHO * G.T @ GOAL)
    e = G @ U - GOAL
    J = w * T + 0.5 * h * U @ U + 0.5 * RHO * e @ e
    span = T_HI - T_LO
    b = -eps * (np.log((T - T_LO) / span) + np.log((T_HI - T) / span))
    return J + b


OPTS_DI = pj.Options(max_iter=100, tol=1e-12)


@pytest.fixture(scope="module")
def di_solution():
    prob = _di_problem()
    return prob, pj.solve(prob, options=OPTS_DI)


def test_double_integrator_optimal_T_matches_closed_form(di_solution):
    prob, sol = di_solution
    assert sol.status_name == "converged"
    eps, delta = float(sol.eps), float(sol.delta)
    ref = minimize_scalar(lambda T: _di_closed_form(T, eps, delta), bounds=(1.0, 6.0), method="bounded",
                          options=dict(xatol=1e-10))
    T_star = float(sol.theta["T"])
    assert abs(T_star - ref.x) < 1e-6 * ref.x
    assert abs(float(sol.cost) - ref.fun) < 1e-8 * abs(ref.fun)
    assert float(sol.t[-1]) == pytest.approx(T_star, rel=1e-14)
    # Newton on the augmented system: quadratic convergence at the end (few iterations)
    assert int(sol.iterations) < 20


def _point(prob, seed=0):
    """A trajectory of the problem at some T (projected random inputs) and its θ."""
    rng = np.random.default_rng(seed)
    u = jnp.asarray(0.3 * rng.standard_normal((prob.N, 1)))
    d = discretization(prob)
    from pronto_jax.core.projection import rollout
    x = rollout(d.step, prob.x0, u, d.t)
    return x, u, free.theta_of(prob)


def _time_varying_problem():
    """θ in the time grid, the step map, the running cost and a params leaf: every path of ∂/∂θ."""
    def f(x, u, t, p):
        return jnp.array([x[1], u[0] + p["a"] * jnp.sin(t) - 0.1 * x[1] ** 2])

    def l(x, u, t, p):
        return 1.0 + 0.5 * u[0] ** 2 + 0.1 * p["a"] * x[0] * jnp.cos(t)

    def m(x, p):
        return 2.0 * (x[0] - 1.0) ** 2 + x[1] ** 2 + p["a"] ** 2

    def g(x, p):
        return jnp.array([1.0 - (x[0] - 1.0) ** 2 / 0.25])

    return pj.Problem(f, l, m, jnp.array([0.1, 0.0]), 2.5, 12, {"a": 0.3}, n_inputs=1,
                      terminal_constraints=g, free={"T": (1.0, 5.0), "a": (-1.0, 1.0)})


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_theta_gradient_and_step_derivatives_match_finite_differences():
    prob = _time_varying_problem()
    x, u, theta = _point(prob, 1)
    eps, delta = 1e-2, 1e-2
    disc = lambda th: discretization(free.with_theta(prob, th))  # noqa: E731
    d = disc(theta)
    first = first_order_data(d, x, u, eps, delta, jnp.eye(2), jnp.eye(1), jnp.eye(2))
    q_next = first.q_next
    terms = free.theta_terms(prob, disc, x, u, theta, q_next, eps, delta)

    def J(th):  # the discrete cost at fixed (x, u), bound barrier included
        return disc(th).cost(x, u, eps, delta)

    def Fs(th):
        dd = disc(th)
        return jax.vmap(dd.step)(x[:-1], u, dd.t[:-1])

    def grad_phi(th):  # ∇_{(x,u,θ)} Σ_k (h L_k + q_{k+1}ᵀF_k) + m̃, the θ part and the (x,u) part per step
        dd = disc(th)

        def phi(xx, uu):
            run = jax.vmap(dd.running, (0, 0, 0, None, None))(xx[:-1], uu, dd.t[:-1], eps, delta)
            F = jax.vmap(dd.step)(xx[:-1], uu, dd.t[:-1])
            return dd.h * jnp.sum(run) + jnp.sum(q_next * F) + dd.terminal_cost(xx[-1], eps, delta)
        gx, gu = jax.grad(phi, argnums=(0, 1))(x, u)
        return jnp.concatenate([gx[:-1], gu], axis=1), gx[-1]

    hstep = 1e-6
    for i in range(2):
        e = jnp.zeros(2).at[i].set(hstep)
        fd_J = (J(theta + e) - J(theta - e)) / (2 * hstep)
        assert float(jnp.sum(terms.hlt[:, i]) + terms.mt[i]) == pytest.approx(float(fd_J), rel=1e-7, abs=1e-9)
        fd_C = (Fs(theta + e) - Fs(theta - e)) / (2 * hstep)
        np.testing.assert_allclose(terms.C[:, :, i], fd_C, rtol=1e-6, atol=1e-9)
        (gp, gNp), (gm, gNm) = grad_phi(theta + e), grad_phi(theta - e)
        np.testing.assert_allclose(terms.Wzt[:, :, i], (gp - gm) / (2 * hstep), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(terms.WN[:2, 2 + i], (gNp - gNm) / (2 * hstep), rtol=1e-6, atol=1e-8)
    # θθ: the Hessian of the total cost in θ at fixed (x, u) plus the costate-weighted step terms
    Htot = jax.hessian(lambda th: J(th) + jnp.sum(q_next * Fs(th)))(theta)
    np.testing.assert_allclose(jnp.sum(terms.Wtt, axis=0) + terms.WN[2:, 2:], Htot, rtol=1e-8, atol=1e-10)


def _composed_theta_terms(prob, disc, x, u, theta, q_next, eps, delta):
    """The θ terms by differentiating the composed RK step and running cost (JVPs of the
    gradient of ``φ_k = h L_k + q_{k+1}ᵀ F_k``): the reference for the stage-wise derivatives."""
    N, p = u.shape[0], theta.shape[0]
    tau = jnp.arange(N) / N

    def phi(xk, uk, th, tk, qk):
        pt, d = free.with_theta(prob, th), disc(th)
        t = tk * pt.T
        return d.h * d.running(xk, uk, t, eps, delta) + qk @ d.step(xk, uk, t)

    def F(xk, uk, th, tk):
        pt, d = free.with_theta(prob, th), disc(th)
        return d.step(xk, uk, tk * pt.T)

    def per_step(xk, uk, tk, qk):
        C = jax.jacfwd(lambda th: F(xk, uk, th, tk))(theta)
        g = jax.grad(phi, argnums=(0, 1, 2))
        Hz, Ht = [], []
        for e in jnp.eye(p):
            (_, _, gt), (hx, hu, ht) = jax.jvp(lambda th: g(xk, uk, th, tk, qk), (theta,), (e,))
            Hz.append(jnp.concatenate([hx, hu])), Ht.append(ht)
        gt = jax.grad(phi, argnums=2)(xk, uk, theta, tk, qk)
        return C, jnp.stack(Hz, 1), jnp.stack(Ht, 1), gt - C.T @ qk

    return jax.vmap(per_step)(x[:-1], u, tau, q_next)


@pytest.mark.parametrize("integrator", ["rk4", "heun", "euler", "tsit5"])
def test_stage_wise_theta_terms_equal_the_composed_step_derivatives(integrator):
    """C = ∂F/∂θ, ∂_θ∇_{(x,u)}φ, ∂²_θ φ and ∂_θ(hL), taken stage by stage, equal JAX's
    derivatives of the composed step (θ in the time grid, the step and a params leaf)."""
    prob = _time_varying_problem()
    x, u, theta = _point(prob, 3)
    eps, delta = 1e-2, 1e-2
    disc = lambda th: discretization(free.with_theta(prob, th), integrator)  # noqa: E731
    q_next = jax.random.normal(jax.random.PRNGKey(7), (u.shape[0], x.shape[1]))
    terms = jax.jit(lambda x, u, th, q: free.theta_terms(prob, disc, x, u, th, q, eps, delta))(x, u, theta, q_next)
    C, Wzt, Wtt, hlt = jax.jit(lambda x, u, th, q: _composed_theta_terms(prob, disc, x, u, th, q, eps, delta))(
        x, u, theta, q_next)
    for got, want in ((terms.C, C), (terms.Wzt, Wzt), (terms.Wtt, Wtt), (terms.hlt, hlt)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10, atol=1e-12)
    first = free.theta_terms(prob, disc, x, u, theta, q_next, eps, delta, hessian=False)
    np.testing.assert_allclose(np.asarray(first.C), np.asarray(C), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(first.hlt), np.asarray(hlt), rtol=1e-10, atol=1e-12)
    # with the solver's own stages (its stage states and f_z): the same terms
    stages = derivatives.linearize(disc(theta), x, u).stages
    given = jax.jit(lambda x, u, th, q, st: free.theta_terms(prob, disc, x, u, th, q, eps, delta, stages=st))(
        x, u, theta, q_next, stages)
    for got, want in ((given.C, C), (given.Wzt, Wzt), (given.Wtt, Wtt), (given.hlt, hlt)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10, atol=1e-12)


def test_stage_wise_theta_terms_from_block_form_stages():
    """Two stacked copies of the time-varying system declared separable: the solver's
    linearization holds its stages block by block, and the θ terms from them equal the composed
    step's derivatives."""
    base = _time_varying_problem()

    def f(x, u, t, p):
        return jnp.concatenate([base.dynamics(x[:2], u[:1], t, p), 1.5 * base.dynamics(x[2:], u[1:], t, p)])

    def l(x, u, t, p):
        return base.running_cost(x[:2], u[:1], t, p) + base.running_cost(x[2:], u[1:], t, p) + 0.05 * x[0] * x[2]

    def m(x, p):
        return base.terminal_cost(x[:2], p) + base.terminal_cost(x[2:], p)

    prob = pj.Problem(f, l, m, jnp.array([0.1, 0.0, -0.1, 0.2]), 2.5, 12, {"a": 0.3}, n_inputs=2,
                      free={"T": (1.0, 5.0), "a": (-1.0, 1.0)}, separable=(((0, 1), (0,)), ((2, 3), (1,))))
    rng = np.random.default_rng(4)
    u = jnp.asarray(0.3 * rng.standard_normal((prob.N, 2)))
    from pronto_jax.core.projection import rollout
    d0 = discretization(prob)
    x = rollout(d0.step, prob.x0, u, d0.t)
    theta = free.theta_of(prob)
    eps, delta = 1e-2, 1e-2
    disc = lambda th: discretization(free.with_theta(prob, th))  # noqa: E731
    q_next = jax.random.normal(jax.random.PRNGKey(8), (prob.N, 4))
    stages = derivatives.linearize(disc(theta), x, u).stages
    assert stages.fz.ndim == 5  # (N, s, blocks, NX, W): the block form
    given = jax.jit(lambda x, u, th, q, st: free.theta_terms(prob, disc, x, u, th, q, eps, delta, stages=st))(
        x, u, theta, q_next, stages)
    C, Wzt, Wtt, hlt = jax.jit(lambda x, u, th, q: _composed_theta_terms(prob, disc, x, u, th, q, eps, delta))(
        x, u, theta, q_next)
    for got, want in ((given.C, C), (given.Wzt, Wzt), (given.Wtt, Wtt), (given.hlt, hlt)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10, atol=1e-12)


def test_augmented_lq_matches_dense_kkt_solve():
    """δθ and (z, v) of the augmented sweep = the minimiser of the same quadratic model, solved densely."""
    prob = _time_varying_problem()
    x, u, theta = _point(prob, 2)
    eps, delta = 1e-2, 1e-2
    disc = lambda th: discretization(free.with_theta(prob, th))  # noqa: E731

    @jax.jit  # one compiled program: op by op, these pieces take about a minute of small compiles
    def model(x, u, theta):
        d = disc(theta)
        first = first_order_data(d, x, u, eps, delta, jnp.eye(2), jnp.eye(1), jnp.eye(2))
        K, q_next, A, B, stages, hlx, hlu, mx = first
        W, Wl, _ = derivatives.newton_weights(d, x, u, eps, delta, stages, q_next)
        terms = free.theta_terms(prob, disc, x, u, theta, q_next, eps, delta)
        # a convexified model (so that a minimiser exists for the random point)
        W = W + 5.0 * jnp.eye(3)
        WN = terms.WN + 5.0 * jnp.eye(4)
        dirn, _ = free.augmented_lq(A, B, terms.C, W, terms.Wzt, terms.Wtt, WN, hlx, hlu, terms.hlt, terms.mx,
                                    terms.mt)
        return dirn, A, B, W, WN, hlx, hlu, terms

    dirn, A, B, W, WN, hlx, hlu, terms = model(x, u, theta)
    assert bool(dirn.ok)
    N, n, m, p = 12, 2, 1, 2
    A, B, C, W, Wzt, Wtt = (np.asarray(a) for a in (A, B, terms.C, W, terms.Wzt, terms.Wtt))
    # the decision vector (v_0..v_{N-1}, δθ); z_k is linear in it: z = M w
    nw = N * m + p
    Z = np.zeros((N + 1, n, nw))
    for k in range(N):
        Z[k + 1] = A[k] @ Z[k]
        Z[k + 1][:, k * m:(k + 1) * m] += B[k]
        Z[k + 1][:, N * m:] += C[k]
    H = np.zeros((nw, nw))
    gvec = np.zeros(nw)
    for k in range(N):
        Vk = np.zeros((m, nw))
        Vk[:, k * m:(k + 1) * m] = np.eye(m)
        Tk = np.zeros((p, nw))
        Tk[:, N * m:] = np.eye(p)
        Yk = np.concatenate([Z[k], Vk], axis=0)
        H += Yk.T @ W[k] @ Yk + Yk.T @ Wzt[k] @ Tk + Tk.T @ Wzt[k].T @ Yk + Tk.T @ Wtt[k] @ Tk
        gvec += np.concatenate([np.asarray(hlx[k]), np.asarray(hlu[k])]) @ Yk + np.asarray(terms.hlt[k]) @ Tk
    TN = np.zeros((p, nw))
    TN[:, N * m:] = np.eye(p)
    YN = np.concatenate([Z[N], TN], axis=0)
    H += YN.T @ np.asarray(WN) @ YN
    gvec += np.concatenate([np.asarray(terms.mx), np.asarray(terms.mt)]) @ YN
    w = np.linalg.solve(H, -gvec)
    np.testing.assert_allclose(dirn.dtheta, w[N * m:], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(dirn.v.reshape(-1), w[:N * m], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(dirn.z, np.einsum("kiw,w->ki", Z, w), rtol=1e-8, atol=1e-10)
    assert float(dirn.slope) == pytest.approx(float(gvec @ w), rel=1e-10)


def test_free_parameter_bad_input():
    with pytest.raises(ValueError, match="free"):
        _di_problem().replace(free={"nope": (0.0, 1.0)})
    with pytest.raises(ValueError, match="free"):
        _di_problem().replace(free={"T": (2.0, 1.0)})
    with pytest.raises(ValueError, match="free"):
        _di_problem().replace(free={"T": (0.0, 1.0)})
    with pytest.raises(ValueError, match="outside its bounds"):
        _di_problem(T=20.0)
    with pytest.raises(ValueError, match="terminal_constraints"):
        _di_problem().replace(terminal_constraints=3.0)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_dT_star_dweight_matches_finite_differences_of_resolves():
    """Implicit differentiation with θ among the decision variables (the KKT θ row), both modes."""
    prob = _di_problem()

    def T_star(w, mode="reverse"):
        p = prob.replace(params={"w": w})
        return pj.solve_differentiable(p, options=OPTS_DI, mode=mode).theta["T"]

    w0 = W_TIME
    g_rev = float(jax.grad(T_star)(w0))
    g_fwd = float(jax.jvp(lambda w: T_star(w, "forward"), (w0,), (1.0,))[1])
    hstep = 1e-4
    solve = jax.jit(lambda w: pj.solve(prob.replace(params={"w": w}), options=OPTS_DI).theta["T"])
    fd = (float(solve(w0 + hstep)) - float(solve(w0 - hstep))) / (2 * hstep)
    # closed form of the continuous limit for orientation: T* ∝ w^(-1/4)
    assert g_rev < 0
    assert g_rev == pytest.approx(fd, rel=1e-5)
    assert g_fwd == pytest.approx(g_rev, rel=1e-8)
    # the cost by the envelope theorem: dJ*/dw = T* (Σ h = T)
    c_rev = float(jax.grad(lambda w: pj.solve_differentiable(prob.replace(params={"w": w}),
                                                             options=OPTS_DI).cost)(w0))
    assert c_rev == pytest.approx(float(solve(w0)), rel=1e-8)


# -- missions: minimum time in one solve against IPOPT on the same discrete problem ---------------
def _crossing(N):
    import math
    from pronto_jax.missions.spec import Mission, Vehicle
    vs = (Vehicle((-30.0, 0.0, 0.0), (0.0, 0.0, 0.0), name="a"),
          Vehicle((-15.0, -15.0, math.pi / 2), (-15.0, 15.0, math.pi / 2), name="b"))
    return Mission(vehicles=vs, objective="time", T_bounds=(15.0, 45.0), N=N, vehicle_distance=3.0, name="crossing")


def _ipopt_T(mis):
    """IPOPT's free-final-time optimum of PRONTO's free-time mission problem (hard constraints)."""
    from pronto_bench import peers
    from pronto_jax.missions import build, mintime
    peer = peers.ipopt_free_time_peer(mis)
    T0 = mintime.initial_T(mis)
    gx, gu = (np.asarray(a) for a in build.guess(mis, T0))
    res = peer.solve(T=T0, x_guess=gx, u_guess=gu)
    assert res.success, res.status
    return res.T


def _check_min_time(mis):
    from pronto_jax.missions import mintime
    res = mintime.solve_time(mis)  # objective "time": the free-T solve by default
    assert res.valid, res.message
    assert res.solves == 1 and res.summary()["solves"] == 1
    assert res.searched_T is None
    T_ref = _ipopt_T(mis)
    assert abs(res.T - T_ref) < 3e-3 * T_ref, (res.T, T_ref)
    assert float(res.solution.t[-1]) == pytest.approx(res.T, rel=1e-12)
    return res, T_ref


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_example1_min_time_in_one_solve_matches_ipopt():
    from pronto_jax.app import examples
    _check_min_time(examples.example1("time", N=100))


@pytest.mark.slow
def test_example3_min_time_in_one_solve_matches_ipopt():
    from pronto_jax.app import examples
    _check_min_time(examples.example3("time", N=200))


@pytest.mark.slow
def test_obstacle_mission_min_time_matches_ipopt():
    from pronto_jax.app import examples
    _check_min_time(examples.example2("time", N=100))


@pytest.mark.slow
def test_two_vehicle_crossing_min_time_matches_ipopt():
    _check_min_time(_crossing(100))


@pytest.mark.slow
def test_min_time_cross_checked_by_the_bisection_search():
    """The search over T (smallest T whose fixed-T plan is valid, a different problem: soft terminal
    penalty, 0.5 m / 10° validity) lands near the one-solve minimum time and counts its solves."""
    from pronto_jax.app import examples
    from pronto_jax.missions import mintime
    mis = examples.example1("time", N=100)
    free_res = mintime.solve_time(mis)
    search = mintime.solve_time(mis, strategy="bisect")
    assert search.valid and free_res.valid
    assert search.solves == len(search.searched_T) > 1
    assert search.summary()["solves"] == search.solves
    assert abs(search.T - free_res.T) < 0.03 * free_res.T


# -- the weighted time-energy trade-off -------------------------------------------------------------
@pytest.mark.slow
def test_weighted_tradeoff_matches_the_fixed_T_sweep():
    """energy + w·T with T free, one batched call over w; at each T*(w) the fixed-T problem's minimum
    energy is the same (0.5 %), and its slope dE*/dT there is −w (the optimality condition in T)."""
    from pronto_jax.app import examples
    from pronto_jax.missions import build, mintime, plan, programs
    from pronto_jax.diff.sensitivity import replace_data
    mis = examples.example1("time", N=100)
    weights = np.array([2.0, 4.0, 8.0])
    out = mintime.weighted_tradeoff(mis, weights)
    T = out["T"]
    lo, hi = mis.T_bounds
    assert np.all(out["valid"]), out["status"]
    assert np.all(np.diff(T) < 0) and np.all((T > lo + 0.5) & (T < hi - 0.5))  # interior optima, shorter for larger w
    fixed = mintime.time_problem(mis, time_weight=0.0, energy_weight=mis.tuning.energy_weight).replace(free=None)
    opts = mintime.time_options(mis)
    gx, gu = build.guess(mis, 23.0)
    st = build.structure_of(mis)
    sweep = jax.jit(jax.vmap(lambda TT: programs.solve_and_check(st, replace_data(fixed, T=TT), (gx, gu), opts)))
    sols, _, mts = sweep(jnp.asarray(T))
    E = np.asarray(jnp.sum(mts["energy_wh"], axis=1))
    assert np.all(np.asarray(sols.status) == 0)
    np.testing.assert_allclose(out["energy_wh"], E, rtol=5e-3)
    dT = 1e-3
    up, _, _ = sweep(jnp.asarray(T + dT))
    dn, _, _ = sweep(jnp.asarray(T - dT))
    slope = (np.asarray(up.cost) - np.asarray(dn.cost)) / (2 * dT)
    np.testing.assert_allclose(slope, -weights, rtol=2e-3)


# -- derivatives of the minimum time -------------------------------------------------------------
@pytest.mark.slow
def test_dT_star_d_obstacle_centre_matches_resolved_minimum_times():
    from pronto_jax.app import examples
    from pronto_jax.missions import build, mintime
    from pronto_jax.diff.sensitivity import POLISH_TOL, replace_data
    mis = examples.example2("time", N=100)
    prob = mintime.time_problem(mis)
    g = build.guess(mis, float(prob.T))
    opts = mintime.time_options(mis)

    def with_cy(c):
        return replace_data(prob, params=dict(prob.params, obstacles=prob.params["obstacles"].at[0, 1].set(c)))

    c0 = float(prob.params["obstacles"][0, 1])
    T0, dT = jax.jit(jax.value_and_grad(
        lambda c: pj.solve_differentiable(with_cy(c), g, options=opts).theta["T"]))(c0)
    resolve = jax.jit(lambda c: pj.solve(with_cy(c), g, options=opts.replace(polish_tol=POLISH_TOL)))
    hstep = 1e-4
    sp, sm = resolve(c0 + hstep), resolve(c0 - hstep)
    assert sp.status_name == sm.status_name == "converged"
    fd = (float(sp.theta["T"]) - float(sm.theta["T"])) / (2 * hstep)
    assert abs(float(dT)) > 0.1  # the obstacle is in the way: moving it changes T*
    assert float(dT) == pytest.approx(fd, rel=1e-4)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_free_T_under_vmap_and_solve_batch(di_solution):
    """A batch over the time weight: vmap, solve_batch (chunked) and separate solves agree."""
    prob, _ = di_solution
    ws = jnp.array([0.25, 0.5, 1.0])
    one = jax.jit(lambda w: pj.solve(prob.replace(params={"w": w}), options=OPTS_DI).theta["T"])
    sep = np.array([float(one(w)) for w in ws])
    vm = jax.jit(jax.vmap(lambda w: pj.solve(prob.replace(params={"w": w}), options=OPTS_DI).theta["T"]))(ws)
    np.testing.assert_allclose(vm, sep, rtol=1e-10)
    probs = [prob.replace(params={"w": float(w)}) for w in ws]
    sols = pj.solve_batch(probs, options=OPTS_DI, chunk=2)
    np.testing.assert_allclose(sols.theta["T"], sep, rtol=1e-10)
    assert np.all(np.asarray(sols.converged))
    # T* falls as the time weight grows (continuous limit T* ∝ w^(-1/4))
    assert np.all(np.diff(sep) < 0)


@pytest.mark.slow
def test_dT_star_d_current_strength_matches_resolved_minimum_times():
    """d T*/d (Example 1's current strength, 0.8 m/s) against central differences of re-solved
    minimum times."""
    from pronto_jax.app import examples
    from pronto_jax.missions import build, mintime
    from pronto_jax.diff.sensitivity import POLISH_TOL, replace_data
    mis = examples.example1("time", N=100)
    prob = mintime.time_problem(mis)
    g = build.guess(mis, float(prob.T))
    opts = mintime.time_options(mis)
    a0 = prob.params["current"]
    assert np.ndim(a0) == 0  # the built-in current's strength (m/s)

    def with_strength(a):
        return replace_data(prob, params=dict(prob.params, current=a))

    T0, dT = jax.jit(jax.value_and_grad(
        lambda a: pj.solve_differentiable(with_strength(a), g, options=opts).theta["T"]))(float(a0))
    resolve = jax.jit(lambda a: pj.solve(with_strength(a), g, options=opts.replace(polish_tol=POLISH_TOL)))
    hstep = 1e-4
    sp, sm = resolve(float(a0) + hstep), resolve(float(a0) - hstep)
    assert sp.status_name == sm.status_name == "converged"
    fd = (float(sp.theta["T"]) - float(sm.theta["T"])) / (2 * hstep)
    assert abs(float(dT)) > 0.1, (float(dT), fd)  # the current matters to T*
    assert float(dT) == pytest.approx(fd, rel=1e-4), (float(dT), fd)
