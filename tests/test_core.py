"""The PRONTO core against independent computations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.core import derivatives
from pronto_jax.core import solver as core
from problems import pendulum

# -- linear-quadratic: one Newton step, equal to the KKT solution ------------------------
A_C = np.array([[0.0, 1.0], [-1.0, -0.2]])
B_C = np.array([[0.0], [1.0]])
Q_LQ, R_LQ, P_LQ = np.diag([1.0, 0.5]), np.array([[0.1]]), np.diag([10.0, 10.0])


def lq_f(x, u, t, p):
    return jnp.asarray(A_C) @ x + jnp.asarray(B_C) @ u


def lq_l(x, u, t, p):
    return x @ jnp.asarray(Q_LQ) @ x + u @ jnp.asarray(R_LQ) @ u


def lq_m(x, p):
    return x @ jnp.asarray(P_LQ) @ x


def rk4_linear(A, B, h):
    """One RK4 step of x' = Ax + Bu with u held: closed form Ad, Bd (truncated exponential)."""
    I = np.eye(A.shape[0])
    Ad = I + h * A + h**2 * A @ A / 2 + h**3 * A @ A @ A / 6 + h**4 * A @ A @ A @ A / 24
    Bd = (h * I + h**2 * A / 2 + h**3 * A @ A / 6 + h**4 * A @ A @ A / 24) @ B
    return Ad, Bd


def lq_kkt(x0, T, N):
    """Condensed QP of the discrete LQ problem solved directly with numpy."""
    h = T / N
    Ad, Bd = rk4_linear(A_C, B_C, h)
    n, m = B_C.shape
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for k in range(N):
        Phi[(k + 1) * n:(k + 2) * n] = Ad @ Phi[k * n:(k + 1) * n]
        Gam[(k + 1) * n:(k + 2) * n] = Ad @ Gam[k * n:(k + 1) * n]
        Gam[(k + 1) * n:(k + 2) * n, k * m:(k + 1) * m] = Bd
    W = np.zeros(((N + 1) * n, (N + 1) * n))
    for k in range(N):
        W[k * n:(k + 1) * n, k * n:(k + 1) * n] = h * Q_LQ
    W[N * n:, N * n:] = P_LQ
    Ru = np.kron(np.eye(N), h * R_LQ)
    H = Gam.T @ W @ Gam + Ru
    g = Gam.T @ W @ Phi @ x0
    u = -np.linalg.solve(H, g)
    x = Phi @ x0 + Gam @ u
    return u.reshape(N, m), x.reshape(N + 1, n), x @ W @ x + u @ Ru @ u


def test_linear_quadratic_one_newton_step_matches_kkt():
    x0, T, N = np.array([1.0, -0.5]), 3.0, 30
    sol = pj.solve(pj.Problem(lq_f, lq_l, lq_m, x0, T, N, n_inputs=1))
    u_ref, x_ref, J_ref = lq_kkt(x0, T, N)
    assert sol.status_name == "converged"
    assert bool(sol.history.second_order[0]) and float(sol.history.step[0]) == 1.0
    # after the one Newton step the decrement is zero to round-off
    assert float(sol.history.decrement[1]) < 1e-20 * float(sol.history.decrement[0]) + 1e-24
    assert int(sol.iterations) == 2  # one step, one check
    np.testing.assert_allclose(np.asarray(sol.u), u_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.x), x_ref, rtol=1e-10, atol=1e-12)
    assert abs(float(sol.cost) - J_ref) <= 1e-11 * abs(J_ref)


# -- nonlinear: quadratic convergence --------------------------------------------------
@pytest.fixture(scope="module")
def pendulum_solution():
    return pj.solve(pendulum(), jnp.full((200, 1), 0.1))


def test_pendulum_quadratic_convergence(pendulum_solution):
    sol = pendulum_solution
    assert sol.status_name == "converged"
    it = int(sol.iterations)
    dec = np.asarray(sol.history.decrement[:it])
    second = np.asarray(sol.history.second_order[:it])
    step = np.asarray(sol.history.step[:it])
    # the last iterations are full Newton steps ...
    assert second[-3:].all() and (step[-3:-1] == 1.0).all()
    # ... with quadratic contraction: d_{k+1} <= C d_k^2, and superlinear overall
    d = dec[-3:]
    assert d[2] < 1e-9 * max(1.0, float(sol.cost))
    assert d[1] <= 50.0 * d[0] ** 2 and d[2] <= 50.0 * d[1] ** 2
    assert d[2] / d[1] < d[1] / d[0] < 0.5  # the contraction ratio itself falls


def test_history_counts_the_line_search_trials(pendulum_solution):
    """``History.trials``: an accepted step γ = β^(j−1) took j projections; no step, none."""
    sol = pendulum_solution
    it = int(sol.iterations)
    step, trials = np.asarray(sol.history.step[:it]), np.asarray(sol.history.trials[:it])
    beta = pj.Options().armijo_beta
    took = step > 0
    assert took.sum() >= 3 and np.any(trials[took] > 1)  # some iteration backtracked
    np.testing.assert_allclose(step[took], beta ** (trials[took] - 1.0), rtol=1e-12)
    assert np.all(trials[~took] == 0) and not took[-1]  # the converged iteration took no step
    assert np.all(np.asarray(sol.history.trials[it:]) == 0)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_polish_steps_past_the_tolerance(pendulum_solution):
    """``Options.polish_tol``: converged at a loose ``tol``, it keeps stepping until the
    decrement is below ``polish_tol``; the status stays converged."""
    loose = pj.solve(pendulum(), jnp.full((200, 1), 0.1), options=pj.Options(tol=1e-5))
    sol = pj.solve(pendulum(), jnp.full((200, 1), 0.1), options=pj.Options(tol=1e-5, polish_tol=1e-14))
    assert loose.status_name == sol.status_name == "converged"
    n, it = int(loose.iterations), int(sol.iterations)
    assert n < it <= n + core.POLISH_MAX
    np.testing.assert_array_equal(np.asarray(sol.history.decrement[:n]), np.asarray(loose.history.decrement[:n]))
    dec, step = np.asarray(sol.history.decrement[:it]), np.asarray(sol.history.step[:it])
    scale = max(1.0, abs(float(sol.cost)))
    assert dec[n - 1] < 1e-5 * scale and step[n - 1] > 0  # passed the test at tol, and stepped
    assert dec[-1] < 1e-14 * scale and step[-1] == 0
    # the polished optimum is that of a tight solve
    tight = pj.solve(pendulum(), pendulum_solution, options=pj.Options(tol=1e-13, polish_tol=1e-16))
    err, err_loose = (float(jnp.max(jnp.abs(s.x - tight.x))) for s in (sol, loose))
    assert err < 1e-7 and err_loose > 100 * err, (err, err_loose)


def test_line_search_slope_is_directional_derivative_of_projected_cost():
    from pronto_jax.core.descent import lq_direction
    from pronto_jax.core.projection import rollout

    prob = pendulum(N=100, constrained=True)
    d = core.discretization(prob, "rk4", (False,))
    u = jnp.full((100, 1), 0.3) + 0.2 * jnp.sin(jnp.linspace(0, 6, 100))[:, None]
    eps, delta, g = 0.1, 0.05, 1e-5
    N, n, m = 100, 2, 1
    I2, I1 = jnp.eye(2), jnp.eye(1)

    @jax.jit  # one compiled program (op by op, this took twice the CPU)
    def slopes(u):
        x = rollout(d.step, prob.x0, u, d.t)
        K, dirn, kind, _ = core.newton_step_data(d, x, u, eps, delta, I2, I1, I2)

        def central(z, v):  # central difference of the projected cost along (z, v)
            def phi(g):
                xt, ut = core.project(d.step, prob.x0, x + g * z, u + g * v, K, d.t)
                return d.cost(xt, ut, eps, delta)
            return (phi(g) - phi(-g)) / (2 * g)

        # also for the first-order direction
        A, B, _ = derivatives.linearize(d, x, u)
        lx, lu = jax.vmap(jax.grad(d.running, argnums=(0, 1)), (0, 0, 0, None, None))(x[:-1], u, d.t[:-1], eps, delta)
        h = d.h
        fo = lq_direction(A, B, jnp.broadcast_to(h * I2, (N, n, n)), jnp.zeros((N, n, m)),
                          jnp.broadcast_to(h * I1, (N, m, m)), h * lx, h * lu,
                          jax.grad(d.terminal)(x[-1]), I2)
        return dirn.slope, central(dirn.z, dirn.v), fo.slope, central(fo.z, fo.v)

    slope, fd, slope1, fd1 = (float(a) for a in slopes(u))
    assert slope < 0
    assert abs(fd - slope) <= 1e-6 * abs(slope)
    assert slope1 < 0
    assert abs(fd1 - slope1) <= 1e-6 * abs(slope1)


@pytest.mark.parametrize("max_iter", [3, 100])
def test_gains_are_the_regulator_at_the_returned_trajectory(max_iter):
    """``Solution.K`` is the regulator of the returned plan, also when the iteration
    limit stops the solve right after a step (the loop then takes one more pass)."""
    from pronto_jax.core.regulator import regulator
    prob = pendulum(N=100, constrained=True)
    opts = pj.Options(max_iter=max_iter)
    sol = pj.solve(prob, jnp.full((100, 1), 0.3), options=opts)
    assert (pj.status_name(sol.status) == "max_iterations") == (max_iter == 3)
    d = core.discretization(prob, "rk4", (False,))
    A, B, _ = derivatives.linearize(d, sol.x, sol.u)
    I2, I1 = jnp.eye(2), jnp.eye(1)
    K = regulator(A, B, d.h * I2, d.h * I1, I2)
    np.testing.assert_allclose(np.asarray(sol.K), np.asarray(K), rtol=1e-10, atol=1e-12)
    # and the plan is the closed-loop rollout of itself (a trajectory of the dynamics)
    x, u = core.project(d.step, prob.x0, sol.x, sol.u, sol.K, d.t)
    np.testing.assert_allclose(np.asarray(x), np.asarray(sol.x), atol=1e-12)


# -- batching ----------------------------------------------------------------------------
def test_vmap_over_T_equals_separate_solves():
    base = pendulum(N=100)
    Ts = jnp.array([6.0, 7.0, 8.0])
    guess = jnp.full((100, 1), 0.1)
    batch = jax.vmap(lambda T: pj.solve(base.replace(T=T), guess))(Ts)
    for i, T in enumerate(Ts):
        one = pj.solve(base.replace(T=float(T)), guess)
        assert int(batch.status[i]) == int(one.status)
        # equal to the solver's tolerance (batched kernels sum in another order)
        np.testing.assert_allclose(np.asarray(batch.u[i]), np.asarray(one.u), rtol=1e-6, atol=1e-8)
        assert abs(float(batch.cost[i]) - float(one.cost)) <= 1e-10 * abs(float(one.cost))


# -- grid refinement at the integrator's order ---------------------------------------------
def _exact_cost(prob, sol):
    """The discrete objective of the solution's inputs under the exact flow (scipy DOP853,
    rtol 1e-12) of the same pendulum, written here in numpy."""
    from scipy.integrate import solve_ivp

    p = prob.params
    c, r, q, w = (float(p[k]) for k in ("damping", "r", "q", "w"))
    t, u = np.asarray(sol.t), np.asarray(sol.u)[:, 0]
    x = np.asarray(prob.x0, dtype=float)
    h = t[1] - t[0]
    J = 0.0
    for k in range(prob.N):
        J += h * (r * u[k] ** 2 + q * (x[0] - np.pi) ** 2)
        rhs = lambda tt, y, uk=u[k]: [y[1], -np.sin(y[0]) - c * y[1] + uk]
        x = solve_ivp(rhs, (t[k], t[k + 1]), x, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
    return J + w * ((x[0] - np.pi) ** 2 + x[1] ** 2)


@pytest.mark.parametrize("integrator,order", [  # two compiles each: the default integrator in the default suite
    pytest.param("euler", 1, marks=pytest.mark.slow), pytest.param("heun", 2, marks=pytest.mark.slow), ("rk4", 4)])
def test_grid_refinement_converges_at_integrator_order(integrator, order):
    """|J_N − J_exact(u_N)| — the optimum against the exact flow of the same inputs —
    falls as h^order (the ZOH parameterisation is common to both)."""
    errs = []
    for N in (100, 200):
        prob = pendulum(T=4.0, N=N, w=5.0)
        sol = pj.solve(prob, jnp.full((N, 1), 0.5), options=pj.Options(integrator=integrator, tol=1e-12))
        assert sol.status_name == "converged"
        errs.append(abs(float(sol.cost) - _exact_cost(prob, sol)))
    measured = np.log2(errs[0] / errs[1])
    # At least the integrator's order.  Euler shows order ~2 here: at a ZOH optimum its
    # O(h) cost error cancels to leading order (the cost is stationary in the inputs);
    # Heun and RK4 show their own order.
    assert measured > order - 0.3, (errs, measured)
    if order > 1:
        assert measured < order + 0.5, (errs, measured)


# -- bad input ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,match", [
    (dict(x0=[0.0, 0.0, 0.0]), "dynamics"),
    (dict(x0=[np.nan, 0.0]), "x0"),
    (dict(x0=[np.inf, 0.0]), "x0"),
    (dict(T=0.0), "T"),
    (dict(T=-1.0), "T"),
    (dict(N=1), "N"),
    (dict(N=2.5), "N"),
    (dict(constraints=lambda x, u, t, p: jnp.ones((2, 2))), "constraints"),
])
def test_bad_input_raises_value_error_naming_argument(kwargs, match):
    from problems import PENDULUM_PARAMS, pendulum_f, pendulum_l, pendulum_m
    args = dict(dynamics=pendulum_f, running_cost=pendulum_l, terminal_cost=pendulum_m,
                x0=[0.0, 0.0], T=1.0, N=10, params=PENDULUM_PARAMS, n_inputs=1)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pj.Problem(**args)


def test_bad_guess_and_options():
    prob = pendulum(N=10)
    with pytest.raises(ValueError, match="guess"):
        pj.solve(prob, jnp.zeros((9, 1)))
    with pytest.raises(ValueError, match="guess"):
        pj.solve(prob, jnp.full((10, 1), jnp.nan))
    with pytest.raises(ValueError, match="tol"):
        pj.Options(tol=-1.0)
    with pytest.raises(ValueError, match="integrator"):
        pj.Options(integrator="rk45")
    with pytest.raises(ValueError, match="Q_r"):
        pj.solve(prob, options=pj.Options(Q_r=[1.0, 2.0, 3.0]))


def unstable_f(x, u, t, p):
    return 60.0 * x + u


def test_diverging_problem_reports_diverged_with_finite_trajectory():
    prob = pj.Problem(unstable_f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, [1.0], 10.0, 3, n_inputs=1)
    sol = pj.solve(prob)
    assert sol.status_name == "diverged"
    assert np.all(np.isfinite(np.asarray(sol.x))) and np.all(np.isfinite(np.asarray(sol.u)))
    assert not bool(sol.converged)


def test_stagewise_rk_derivatives_equal_autodiff_of_the_step():
    """A, B and ∇²(qᵀF) by the stage-wise chain rule equal jax's derivatives of the composed step."""
    from pronto_jax.core import discretize as dz

    def f(x, u, t, p):
        return jnp.array([x[1] * jnp.cos(x[2]) + u[0] * t, -jnp.sin(x[0]) * x[2] + u[0] * u[1],
                          x[0] * x[1] + jnp.tanh(u[1] * x[2])])

    x, u, q = jnp.array([0.3, -0.2, 0.5]), jnp.array([0.5, -0.7]), jnp.array([0.3, 1.2, -0.8])
    for name in dz.INTEGRATORS:
        tab = dz.tableau(name)

        @jax.jit  # one compiled program per integrator: half the CPU of evaluating op by op
        def derivatives(x, u, q):
            A, B, st = dz.rk_linearize(f, x, u, 0.3, 0.1, None, tab)
            Ar, Br = jax.jacfwd(lambda a, b: dz.rk_step(f, a, b, 0.3, 0.1, None, tab), (0, 1))(x, u)
            H = dz.rk_weighted_hessian(f, st, u, 0.3, 0.1, None, tab, q)
            Hr = jax.hessian(lambda z: q @ dz.rk_step(f, z[:3], z[3:], 0.3, 0.1, None, tab))(jnp.concatenate([x, u]))
            return A, B, H, Ar, Br, Hr

        A, B, H, Ar, Br, Hr = derivatives(x, u, q)
        np.testing.assert_allclose(A, Ar, atol=1e-14)
        np.testing.assert_allclose(B, Br, atol=1e-14)
        np.testing.assert_allclose(H, Hr, atol=1e-13)


def test_warm_start_at_the_last_barrier_stage_reaches_the_same_optimum():
    prob = pendulum(N=100, constrained=True)
    cold = pj.solve(prob, jnp.full((100, 1), 0.1))
    warm = pj.solve(prob.replace(T=8.05), cold, options=pj.Options(first_stage=-1))
    ref = pj.solve(prob.replace(T=8.05), jnp.full((100, 1), 0.1))
    assert warm.status_name == "converged" and ref.status_name == "converged"
    assert int(warm.iterations) < int(ref.iterations)
    assert abs(float(warm.cost) - float(ref.cost)) <= 1e-8 * abs(float(ref.cost))


# -- coarse-to-fine start (Options.coarse) ----------------------------------------------
@pytest.mark.parametrize("constrained", [False, pytest.param(True, marks=pytest.mark.slow)])  # issue 13
def test_coarse_start_reaches_the_full_grid_optimum(constrained):
    prob = pendulum(constrained=constrained)
    guess = jnp.full((200, 1), 0.1)
    plain = pj.solve(prob, guess)
    fine = pj.solve(prob, guess, options=pj.Options(coarse=5))
    assert plain.status_name == fine.status_name == "converged"
    # the optimum of the same (full-grid) problem: the first-order condition holds there too
    assert abs(float(fine.cost) - float(plain.cost)) <= 1e-8 * abs(float(plain.cost))
    np.testing.assert_allclose(np.asarray(fine.u), np.asarray(plain.u), atol=1e-4)
    # the full grid only polishes the interpolated coarse optimum
    assert int(fine.iterations) < int(plain.iterations)
    if constrained:  # it started at the last barrier stage
        assert np.all(np.asarray(fine.history.eps)[: int(fine.iterations)] == float(plain.eps))
    # the same start as two solves (the coarse one, then solver.refine; a mission's three programs)
    opts = pj.Options(coarse=5)
    pc, gc = core.coarse_problem(prob, guess, 5)
    assert pc.N == 40 and gc.shape == (40, 1)
    split = core.refine(prob, pj.solve(pc, gc, options=core.coarse_options(opts)), options=opts)
    assert int(split.iterations) == int(fine.iterations) and split.status_name == "converged"
    np.testing.assert_allclose(np.asarray(split.u), np.asarray(fine.u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(split.K), np.asarray(fine.K), rtol=0, atol=1e-10)
    assert float(split.cost) == pytest.approx(float(fine.cost), rel=1e-12)
    with pytest.raises(ValueError, match="coarse"):
        core.coarse_problem(prob, guess, 7)
    if not constrained:  # the default suite's compile time (issue 13): the fallback in the slow case
        return
    # a coarse solve that did not converge: the full grid starts from its own guess curve instead
    pair = (jnp.asarray(plain.x), guess)
    pc, gc = core.coarse_problem(prob, pair, 5)
    bad = pj.solve(pc, gc, options=core.coarse_options(opts).replace(max_iter=1))
    assert not bool(bad.converged)
    again = core.refine(prob, bad, pair, options=opts)
    direct = pj.solve(prob, pair, options=opts.replace(coarse=1))
    np.testing.assert_allclose(np.asarray(again.u), np.asarray(direct.u), rtol=0, atol=1e-12)
    assert int(again.iterations) == int(direct.iterations)


@pytest.mark.parametrize("coarse", [3, 200, 0, 2.0, True])
def test_coarse_start_rejects_bad_factors(coarse):
    with pytest.raises(ValueError, match="coarse"):
        pj.solve(pendulum(), jnp.full((200, 1), 0.1), options=pj.Options(coarse=coarse))


# -- barrier continuation: Options.stage_advance ----------------------------------------
def test_stage_advance_saves_the_test_only_iterations_and_keeps_the_optimum():
    prob = pendulum(N=100, constrained=True)
    guess = jnp.full((100, 1), 0.1)
    off = pj.solve(prob, guess, options=pj.Options(stage_advance=0.0))
    on = pj.solve(prob, guess)
    assert off.status_name == on.status_name == "converged"
    assert abs(float(on.cost) - float(off.cost)) <= 1e-8 * abs(float(off.cost))

    def stage_ends(sol):
        n = int(sol.iterations)
        eps = np.asarray(sol.history.eps)[:n]
        return [i for i in range(n - 1) if eps[i + 1] < eps[i]], np.asarray(sol.history.step)[:n]

    ends_off, step_off = stage_ends(off)
    ends_on, step_on = stage_ends(on)
    assert len(ends_off) == len(ends_on) == 3
    assert all(step_off[i] == 0.0 for i in ends_off)  # without it, each stage ends with a test-only iteration
    early = [i for i in ends_on if step_on[i] == 1.0]  # a stage ended by a full Newton step
    assert early and int(on.iterations) <= int(off.iterations) - len(early) + 1
    opts = pj.Options()
    for i in early:  # from a decrement within stage_advance times the stage's tolerance
        J = abs(float(on.history.cost[i]))
        assert float(on.history.decrement[i]) < opts.stage_advance * opts.stage_tol * max(1.0, J)
        assert int(on.history.direction[i]) == 0


@pytest.mark.parametrize("value", [-1.0, float("nan"), True, "10"])
def test_stage_advance_rejects_bad_values(value):
    with pytest.raises(ValueError, match="stage_advance"):
        pj.Options(stage_advance=value)


def test_first_order_direction_is_capped_and_other_tiers_are_not():
    from pronto_jax.core.descent import Direction, DirectionKind
    z, v = jnp.ones((5, 2)), jnp.full((4, 1), 2.0)
    d = Direction(z, v, jnp.array(-4.0e3), jnp.array(True))  # decrement 2000
    J = jnp.array(24.0)
    capped, dth = core._capped(d, jnp.array([3.0]), jnp.array(DirectionKind.FIRST_ORDER), J)
    scale = core.FIRST_ORDER_CAP * 24.0 / 2000.0
    assert float(-0.5 * capped.slope) == pytest.approx(core.FIRST_ORDER_CAP * 24.0, rel=1e-14)
    np.testing.assert_allclose(np.asarray(capped.z), scale * np.asarray(z), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(capped.v), scale * np.asarray(v), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(dth), [3.0 * scale], rtol=1e-14)
    for kind in (DirectionKind.NEWTON, DirectionKind.REGULARIZED, DirectionKind.GAUSS_NEWTON):
        same, _ = core._capped(d, jnp.array([3.0]), jnp.array(kind), J)
        assert float(same.slope) == -4.0e3
    small = Direction(z, v, jnp.array(-2.0), jnp.array(True))  # decrement 1 < cap: untouched
    same, _ = core._capped(small, jnp.array([3.0]), jnp.array(DirectionKind.FIRST_ORDER), J)
    assert float(same.slope) == -2.0


def test_problem_functions_are_jitted_once_each():
    """``problem.traced_once`` (for the dynamics): one ``jax.jit`` per function, whose trace
    every call site shares, with the same values; a callable that cannot be weakly referenced
    is used as it is."""
    from pronto_jax.core import problem as problem_mod

    def f(x, u, t, p):
        return -x + u * jnp.cos(t)

    class NoWeakref:
        __slots__ = ()

        def __call__(self, x, u, t, p):
            return -x + u

    j = problem_mod.traced_once(f)
    assert j is problem_mod.traced_once(f) and j is not f
    x, u = jnp.array([0.3, -1.2]), jnp.array([0.5, 0.25])
    np.testing.assert_array_equal(np.asarray(j(x, u, 0.7, None)), np.asarray(f(x, u, 0.7, None)))
    g = NoWeakref()
    assert problem_mod.traced_once(g) is g
    assert problem_mod.traced_once(None) is None


def test_problem_shapes_are_checked_once_per_functions_and_shapes():
    """Problem.check_shapes traces the same functions on the same shapes once (a mission's
    problem is built, replaced and solved); new shapes are checked again, and their errors raised."""
    traces = []

    def f(x, u, t, p):
        traces.append(x.shape)
        return jnp.stack([x[1], jnp.sum(p["a"]) * u[0] - x[0]])

    def ell(x, u, t, p):
        return u @ u

    def m(x, p):
        return x @ x

    pj.Problem(f, ell, m, [0.0, 0.0], 1.0, 10, {"a": 1.0}, n_inputs=1)
    once = len(traces)
    assert once >= 1
    prob = pj.Problem(f, ell, m, [1.0, 0.0], 2.0, 20, {"a": 3.0}, n_inputs=1)  # other values, same shapes
    prob.replace(T=4.0)
    assert len(traces) == once
    pj.Problem(f, ell, m, [0.0, 0.0], 1.0, 10, {"a": jnp.ones(2)}, n_inputs=1)  # another parameter shape
    assert len(traces) > once
    with pytest.raises(ValueError, match="dynamics"):  # x0 of 3: the dynamics return 2, found again
        pj.Problem(f, ell, m, [0.0, 0.0, 0.0], 1.0, 10, {"a": 1.0}, n_inputs=1)


@pytest.mark.parametrize("start,end,stages", [(1.0, 1e-3, 4), (0.5, 1e-2, 4), (2.0, 1e-6, 7), (1.0, 1e-3, 2)])
def test_barrier_schedule_is_optax_exponential_decay(start, end, stages):
    """The continuation values are optax's exponential decay (an independent implementation)
    at the stage indices, end points exact; one stage is the final value alone."""
    import optax
    from pronto_jax.core.barrier import schedule
    rate = (end / start) ** (1.0 / (stages - 1))
    sched = optax.exponential_decay(init_value=start, transition_steps=1, decay_rate=rate)
    ref = np.array([float(sched(k)) for k in range(stages)])
    got = schedule(start, end, stages)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)
    assert got[0] == start and got[-1] == end and np.all(np.diff(got) < 0)
    assert schedule(start, end, 1).tolist() == [end]


def test_per_step_derivatives_are_traced_once_for_every_grid():
    """The per-step derivatives (``derivatives._per_step``) are jitted functions of the
    problem's functions: a solve on another grid (another N, the same per-step shapes) reuses
    their traces, so the running cost's Python runs fewer times in its trace; a running cost
    that cannot be hashed (``__eq__`` without ``__hash__``) is used without the jits and gives
    the same optimum."""
    from problems import PENDULUM_PARAMS, input_bound, pendulum_f, pendulum_m
    calls = []

    def l(x, u, t, p):
        calls.append(1)
        return p["r"] * u @ u + p["q"] * (x[0] - jnp.pi) ** 2

    class Unhashable:
        def __eq__(self, other):
            return isinstance(other, Unhashable)

        __hash__ = None

        def __call__(self, x, u, t, p):
            return p["r"] * u @ u + p["q"] * (x[0] - jnp.pi) ** 2

    def problem(cost, N):
        return pj.Problem(pendulum_f, cost, pendulum_m, [0.0, 0.0], 8.0, N, dict(PENDULUM_PARAMS),
                          constraints=input_bound, n_inputs=1)

    solve = jax.jit(core.solve)
    counts = []
    for N in (40, 60):
        calls.clear()
        solve.lower(problem(l, N), jnp.zeros((N, 1)))
        counts.append(len(calls))
    # The gradient's and the Hessian's traces of l are not run again (without the jits: 6, 5).
    assert counts[1] <= counts[0] - 2, counts
    a, b = core.solve(problem(l, 40), jnp.zeros((40, 1))), core.solve(problem(Unhashable(), 40), jnp.zeros((40, 1)))
    assert bool(a.converged) and bool(b.converged)
    np.testing.assert_allclose(float(b.cost), float(a.cost), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b.u), np.asarray(a.u), atol=1e-9)


def test_tableau_static_argument_is_keyed_by_value():
    """The RK tableau, a static argument of the per-step jits, is equal by value (the same
    tableau built twice shares their traces) and differs for another tableau."""
    from pronto_jax.core import discretize
    rk4 = discretize.tableau("rk4")
    copy = discretize.Tableau(*(np.array(v, copy=True) if isinstance(v, np.ndarray) else v for v in rk4))
    a, b = derivatives._ByValue(rk4), derivatives._ByValue(copy)
    assert copy.a is not rk4.a
    assert a == b and hash(a) == hash(b)
    assert a != derivatives._ByValue(discretize.tableau("heun"))
    assert a != derivatives._ByValue(discretize.tableau("euler"))
