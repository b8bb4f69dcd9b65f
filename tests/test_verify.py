"""Plan verification: the continuous-time re-simulation under the feedback law (verify.py).

The plans are small (N = 50, 100) and every compiled function is shared between the
tests (module-level problem functions, module-scoped fixtures).
"""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import pronto_jax as pj
from pronto_jax.core import verify

# -- a linear plant: double integrator with linear drag (not nilpotent, so RK4 is not exact)

DRAG = 1.0
H50 = 4.0 / 50
# t_bump, w_bump: data of the constraint used below (same params pytree everywhere, so
# every problem here shares one compiled solve and one compiled re-simulation per N).
PARAMS = {"c": DRAG, "r": 0.1, "w": 100.0, "t_bump": 20.5 * H50, "w_bump": H50 / 20}
T = 4.0


def drag_f(x, u, t, p):
    return jnp.array([x[1], -p["c"] * x[1] + u[0]])


def drag_l(x, u, t, p):
    return p["r"] * u @ u


def drag_m(x, p):
    return p["w"] * ((x[0] - 1.0) ** 2 + x[1] ** 2)


def drag_problem(N, T=T):
    return pj.Problem(drag_f, drag_l, drag_m, [0.0, 0.0], T, N, PARAMS, n_inputs=1)


@pytest.fixture(scope="module")
def plans():
    out = {}
    for N in (50, 100):
        prob = drag_problem(N)
        sol = pj.solve(prob)
        assert bool(sol.converged)
        out[N] = (prob, sol)
    return out


def _gap(resim, sol):
    return float(jnp.max(jnp.abs(resim.x_at_grid - sol.x)))


def _open_loop(sol):
    return dataclasses.replace(sol, K=jnp.zeros_like(sol.K))


# -- the re-simulation integrates the same zero-order-hold system -----------------------


def test_shapes_and_sample_grid(plans):
    prob, sol = plans[50]
    r = verify.resimulate(prob, sol)
    M = 50 * 4 + 1
    assert r.t.shape == (M,) and r.x.shape == (M, 2) and r.u.shape == (M, 1)
    assert r.x_at_grid.shape == (51, 2)
    assert bool(r.ok)
    np.testing.assert_array_equal(np.asarray(r.t[::4]), np.asarray(sol.t))  # bit-exact grid times
    np.testing.assert_array_equal(np.asarray(r.x[0]), np.asarray(prob.x0))
    # u at the samples is the feedback law of the interval that starts at or before them
    k = np.minimum(np.arange(M) // 4, 49)
    x_ref = np.asarray(sol.x)[k]
    law = np.asarray(sol.u)[k] + np.einsum("kmn,kn->km", np.asarray(sol.K)[k], x_ref - np.asarray(r.x))
    np.testing.assert_allclose(np.asarray(r.u), law, rtol=0, atol=1e-13)


def test_open_loop_zoh_matches_rk4_plan_at_fourth_order(plans):
    """With the plan's own inputs held (K = 0) the continuous re-simulation is the exact
    ZOH flow; the plan is its RK4 discretisation, so the gap is the RK4 global error,
    ~1e-7 at N = 50, and shrinks 16x per halving of h."""
    gaps = {}
    for N in (50, 100):
        prob, sol = plans[N]
        gaps[N] = _gap(verify.resimulate(prob, _open_loop(sol), rtol=1e-12, atol=1e-12), sol)
    assert gaps[50] < 1e-6
    assert 12.0 < gaps[50] / gaps[100] < 20.0, gaps


def test_hermite_reference_keeps_fourth_order_with_feedback(plans):
    """With K != 0 the Hermite-reference law is a no-op on a perfect plan (to O(h^4)),
    so the gap stays at the RK4 error; the default hold law reacts to the plan's own
    motion inside each interval and is only first order (the documented caveat)."""
    herm, hold = {}, {}
    for N in (50, 100):
        prob, sol = plans[N]
        assert float(jnp.max(jnp.abs(sol.K))) > 0.1
        herm[N] = _gap(verify.resimulate(prob, sol, rtol=1e-12, atol=1e-12, reference="hermite"), sol)
        hold[N] = _gap(verify.resimulate(prob, sol, rtol=1e-12, atol=1e-12), sol)
    assert herm[50] < 1e-6 and 12.0 < herm[50] / herm[100] < 20.0, herm
    assert hold[50] > 100 * herm[50]
    assert 1.6 < hold[50] / hold[100] < 2.5, hold


def test_matches_scipy_interval_by_interval(plans):
    """An independent integrator (scipy DOP853), one interval at a time, same law."""
    prob, sol = plans[50]
    r = verify.resimulate(prob, sol, rtol=1e-11, atol=1e-11)
    t, xp, up, K = (np.asarray(a) for a in (sol.t, sol.x, sol.u, sol.K))
    x = np.asarray(prob.x0, dtype=float)
    xs = [x]
    for k in range(50):
        def rhs(tt, y, k=k):
            u = up[k] + K[k] @ (xp[k] - y)
            return [y[1], -DRAG * y[1] + u[0]]

        x = solve_ivp(rhs, (t[k], t[k + 1]), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        xs.append(x)
    np.testing.assert_allclose(np.asarray(r.x_at_grid), np.array(xs), rtol=0, atol=1e-9)
    # and the dense samples in the middle of the intervals
    k = 17
    y = solve_ivp(lambda tt, y: [y[1], -DRAG * y[1] + up[k, 0] + K[k, 0] @ (xp[k] - y)],
                  (t[k], t[k + 1]), xs[k], method="DOP853", rtol=1e-12, atol=1e-12,
                  t_eval=np.asarray(r.t[4 * k:4 * k + 4])).y.T
    np.testing.assert_allclose(np.asarray(r.x[4 * k:4 * k + 4]), y, rtol=0, atol=1e-9)


# -- the feedback law is applied ----------------------------------------------------------


def test_feedback_pulls_perturbed_start_back(plans):
    prob, sol = plans[50]
    delta = jnp.array([0.1, 0.1])
    pert = prob.replace(x0=prob.x0 + delta)
    for ref in ("hold", "hermite"):
        closed = verify.check_plan(pert, sol, reference=ref)
        opened = verify.check_plan(pert, _open_loop(sol), reference=ref)
        assert float(closed.discretisation_gap) >= 0.1  # the start itself is off by δ
        assert float(closed.terminal_gap) < 0.3 * 0.1, ref
        # without feedback the perturbation drifts: δp + δv (1 − e^{−cT})/c ≈ 0.198
        assert float(opened.terminal_gap) > 0.15
        assert float(opened.terminal_gap) > 5 * float(closed.terminal_gap)


def test_input_bounds_saturate_the_law(plans):
    prob, sol = plans[50]
    umax = 0.5 * float(jnp.max(jnp.abs(sol.u)))
    r = verify.resimulate(prob, sol, input_bounds=(-umax, umax))
    free = verify.resimulate(prob, sol)
    assert bool(r.ok)
    assert float(jnp.max(jnp.abs(r.u))) <= umax + 1e-15
    assert float(jnp.max(jnp.abs(free.u))) > umax
    assert _gap(r, sol) > 10 * _gap(free, sol)  # half the thrust cannot follow the plan
    with pytest.raises(ValueError, match="input_bounds"):
        verify.resimulate(prob, sol, input_bounds=(1.0, -1.0))


# -- constraints between grid points ------------------------------------------------------


def bump_constraint(x, u, t, p):
    """A ceiling on the position that dips for a short time (width h/20) half-way
    between two grid points: the grid never sees it, the dense samples do."""
    ceiling = 1.5 - 1.5 * jnp.exp(-(((t - p["t_bump"]) / p["w_bump"]) ** 2))
    return jnp.array([ceiling - x[0], 1.0 - (u[0] / 10.0) ** 2])


def test_violation_between_grid_points_is_caught(plans):
    prob, sol = plans[50]
    cprob = prob.replace(constraints=bump_constraint)
    assert float(jnp.interp(20.5 * H50, sol.t, sol.x[:, 0])) > 0.05  # the vehicle is above the dip
    chk = verify.check_plan(cprob, sol)
    s = verify.summarize(chk)
    assert s["grid_constraint_min"] >= 0.0
    assert s["resim_constraint_min"] < 0.0
    assert s["grid_constraint_mins"][0] >= 0 and s["resim_constraint_mins"][0] < 0
    assert s["resim_constraint_mins"][1] > 0  # the input constraint holds everywhere
    assert s["resim_ok"] and s["finite"]
    assert not bool(verify.is_valid(chk)) and bool(verify.is_valid(verify.check_plan(prob, sol)))
    json.dumps(s)
    # the same re-simulation sampled at the grid times only misses it; the violation
    # is at the interior sample half-way through interval 20
    r = verify.resimulate(cprob, sol)
    at_samples = jax.vmap(bump_constraint, (0, 0, 0, None))(r.x, r.u, r.t, cprob.params)[:, 0]
    assert float(jnp.min(at_samples[::4])) >= 0.0
    assert int(jnp.argmin(at_samples)) == 4 * 20 + 2


def test_no_constraints_gives_inf(plans):
    prob, sol = plans[50]
    chk = verify.check_plan(prob, sol, resim=verify.resimulate(prob, sol))
    assert chk.grid_constraint_mins.shape == (0,) and chk.resim_constraint_mins.shape == (0,)
    assert float(chk.grid_constraint_min) == np.inf and float(chk.resim_constraint_min) == np.inf
    assert bool(chk.resim_ok) and bool(chk.finite)


# -- batches ------------------------------------------------------------------------------


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_vmap_solve_and_check_equals_unbatched(plans):
    base = drag_problem(50)
    Ts = jnp.array([3.0, 4.0, 5.0])

    def solve_and_check(Tv):
        p = base.replace(T=Tv)
        s = pj.solve(p)
        return s, verify.check_plan(p.replace(constraints=bump_constraint), s)

    sols, checks = jax.vmap(solve_and_check)(Ts)
    assert checks.terminal_gap.shape == (3,) and checks.resim_constraint_mins.shape == (3, 2)
    batch = verify.summarize(checks)
    assert isinstance(batch["resim_ok"], list) and len(batch["terminal_gap"]) == 3
    for i, Tv in enumerate(Ts):
        p = base.replace(T=float(Tv))
        s = pj.solve(p)
        one = verify.check_plan(p.replace(constraints=bump_constraint), s)
        np.testing.assert_allclose(np.asarray(sols.u[i]), np.asarray(s.u), rtol=1e-9, atol=1e-10)
        for field in dataclasses.fields(one):
            a, b = np.asarray(getattr(checks, field.name)[i]), np.asarray(getattr(one, field.name))
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10, err_msg=field.name)


# -- failure is reported, not raised -------------------------------------------------------


def blowup_f(x, u, t, p):
    return x ** 2 + 0.0 * u


def test_blowup_reports_not_ok_with_finite_arrays():
    N = 8
    prob = pj.Problem(blowup_f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, [10.0], 1.0, N,
                      constraints=lambda x, u, t, p: 1.0 - x, n_inputs=1)
    sol = pj.Solution(t=jnp.linspace(0.0, 1.0, N + 1), x=jnp.full((N + 1, 1), 10.0),
                      u=jnp.zeros((N, 1)), K=jnp.zeros((N, 1, 1)), cost=jnp.array(0.0),
                      raw_cost=jnp.array(0.0), status=jnp.array(0), converged=jnp.array(True),
                      iterations=jnp.array(0), eps=jnp.array(0.0), delta=jnp.array(0.0),
                      history=None)
    r = jax.jit(lambda p, s: verify.resimulate(p, s, max_steps=2000))(prob, sol)  # traceable
    assert not bool(r.ok)
    assert bool(jnp.all(jnp.isfinite(r.x))) and bool(jnp.all(jnp.isfinite(r.u)))
    assert float(r.x[0, 0]) == 10.0
    chk = verify.check_plan(prob, sol, resim=r)
    s = verify.summarize(chk)
    assert s["resim_ok"] is False and s["finite"] is True
    assert not bool(verify.is_valid(chk))
    # a well-posed start on the same dynamics is fine
    good = verify.resimulate(prob.replace(x0=[0.1]), sol, max_steps=2000)
    assert bool(good.ok)
    np.testing.assert_allclose(float(good.x[-1, 0]), 0.1 / (1 - 0.1), rtol=1e-7)


def test_bad_arguments_raise(plans):
    prob, sol = plans[50]
    with pytest.raises(ValueError, match="samples_per_step"):
        verify.resimulate(prob, sol, samples_per_step=0)
    with pytest.raises(ValueError, match="rtol"):
        verify.resimulate(prob, sol, rtol=-1.0)
    with pytest.raises(ValueError, match="reference"):
        verify.resimulate(prob, sol, reference="linear")
    with pytest.raises(ValueError, match="solution.x"):
        verify.resimulate(drag_problem(100), sol)
    with pytest.raises(ValueError, match="ignored"):
        verify.check_plan(prob, sol, resim=verify.resimulate(prob, sol), samples_per_step=2)
