"""Derivatives of the optimum at the default options agree with re-solved optima to 1e-6.

A solve stopped at the default tolerance (Newton decrement below 1e-9) is an optimum
up to |ξ − ξ*| ~ 1e-5, and derivatives taken there carried relative errors of 1e-4
and more; ``solve_differentiable`` therefore polishes the optimum (``Options.polish_tol``,
``sensitivity.POLISH_TOL``).  The references are central differences of optima
re-solved to a tight tolerance, warm-started from the optimum.

(a) a unicycle with quadratic drag (4 states, T = 6 s, N = 120), parameters the drag
    coefficient and the goal; (b) a Medusa mission with an obstacle (Example 2, N = 100),
    parameters the obstacle centre and the current amplitude.  Both the cost (envelope
    theorem) and a weighted sum of the trajectory (the adjoint LQ) are checked.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.app import examples
from pronto_jax.missions import build
from pronto_jax.diff.sensitivity import replace_data, solve_differentiable

RTOL = 1e-6


def _fd(value, theta, e, h, order):
    """Central difference of ``value`` at ``theta`` along ``e``, of order 2 or 4.

    The re-solved optima are exact only to rounding (amplified by the problem's
    conditioning), so ``h`` cannot be small; a smooth problem takes the fourth-order
    stencil at a larger ``h``.  With constraints the second: the barrier β_δ is only C²
    (at z = δ), and a wide stencil straddling that knee is worse, not better.
    """
    if order == 2:
        return (value(theta + h * e) - value(theta - h * e)) / (2 * h)
    f = {k: value(theta + k * h * e) for k in (-2, -1, 1, 2)}
    return (8 * (f[1] - f[-1]) - (f[2] - f[-2])) / (12 * h)


def _check(grad, fd, what):
    grad, fd = np.asarray(grad), np.asarray(fd)
    err = np.max(np.abs(grad - fd)) / np.max(np.abs(fd))
    assert err <= RTOL, (what, err, grad, fd)


def _run(prob, guess, opts, tight, theta0, make, h, order, ref, outputs):
    """``(jacobian of outputs(solution) by solve_differentiable, the same by differences)``;
    the re-solves are warm-started from ``ref``, the optimum at ``theta0``."""
    jac = jax.jacrev(lambda th: outputs(solve_differentiable(make(th), guess, options=opts)))(theta0)

    def resolved(th):
        s = pj.solve(make(th), ref, options=tight)
        assert s.status_name == "converged"
        return outputs(s)

    fd = jnp.stack([_fd(resolved, theta0, jnp.zeros_like(theta0).at[i].set(1.0), h, order)
                    for i in range(theta0.shape[0])], axis=1)
    return np.asarray(jac), np.asarray(fd)


# -- (a) a unicycle with quadratic drag ---------------------------------------------------------
def uni_f(x, u, t, p):
    return jnp.array([x[3] * jnp.cos(x[2]), x[3] * jnp.sin(x[2]), u[1], u[0] - p["drag"] * x[3] * jnp.abs(x[3])])


def uni_l(x, u, t, p):
    return 0.5 * u @ u + 0.1 * x[3] ** 2


def uni_m(x, p):
    e = x[:2] - p["goal"]
    return 10.0 * e @ e + 5.0 * x[3] ** 2


@pytest.mark.slow  # 40 s of compiles (issue 13's default-suite time); CI runs it with the Medusa case
def test_unicycle_gradients_at_default_options():
    params = {"drag": jnp.asarray(0.1), "goal": jnp.array([3.0, 3.0])}
    prob = pj.Problem(uni_f, uni_l, uni_m, jnp.zeros(4), 6.0, 120, params, n_inputs=2)
    opts = pj.Options()
    plain = pj.solve(prob, options=opts)
    # the case of the defect: the default solve stops one Newton step short of rounding error
    it = int(plain.iterations)
    assert plain.status_name == "converged" and np.asarray(plain.history.decrement)[it - 1] > 1e-11

    def make(th):
        return replace_data(prob, params={"drag": th[0], "goal": th[1:]})

    theta0 = jnp.array([0.1, 3.0, 3.0])
    tight = pj.Options(tol=1e-13, polish_tol=1e-16)
    ref = pj.solve(prob, plain, options=tight)
    rng = np.random.default_rng(0)
    wx, wu = (jnp.asarray(rng.normal(size=a.shape)) for a in (ref.x, ref.u))

    def outputs(sol):  # the cost (envelope theorem) and a weighted trajectory (the adjoint LQ)
        return jnp.stack([sol.cost, jnp.sum(wx * sol.x) + jnp.sum(wu * sol.u)])

    jac, fd = _run(prob, None, opts, tight, theta0, make, 1e-3, 4, ref, outputs)
    _check(jac[0], fd[0], "cost")
    _check(jac[1], fd[1], "trajectory")
    # solve_differentiable's primal is the polished optimum: one more step than solve
    sd = solve_differentiable(prob, options=opts)
    assert sd.status_name == "converged" and int(sd.iterations) > it
    assert float(jnp.max(jnp.abs(sd.x - ref.x))) < 1e-9 < float(jnp.max(jnp.abs(plain.x - ref.x)))


# -- (b) a Medusa mission with an obstacle --------------------------------------------------------
@pytest.mark.slow  # 40 s of CPU; CI runs it
def test_medusa_obstacle_gradients_at_default_options():
    mission = examples.example2(N=100)
    prob = build.build_problem(mission)
    guess = build.guess(mission, mission.T)
    opts = build.options(mission)
    c0, a0 = prob.params["obstacles"][0, :2], prob.params["current"]
    assert np.ndim(a0) == 0

    def make(th):
        p = dict(prob.params, obstacles=prob.params["obstacles"].at[0, :2].set(th[:2]), current=th[2])
        return replace_data(prob, params=p)

    theta0 = jnp.concatenate([c0, a0[None]])
    tight = opts.replace(tol=1e-13, polish_tol=1e-16, first_stage=-1)
    plain = pj.solve(prob, guess, options=opts)
    assert plain.status_name == "converged"
    ref = pj.solve(prob, plain, options=tight)
    # the obstacle matters: the path passes within a metre of its safety circle
    ob = np.asarray(prob.params["obstacles"][0])
    gap = np.linalg.norm(np.asarray(ref.x[:, :2]) - ob[:2], axis=1) - (ob[2] - float(prob.params["plan_margin"]))
    assert 0 < gap.min() < 1.0
    rng = np.random.default_rng(0)
    wx, wu, w_end = (jnp.asarray(rng.normal(size=a.shape)) for a in (ref.x, ref.u, ref.x[-1]))

    def outputs(sol):  # the cost (envelope theorem), the trajectory and the final state (adjoint LQ)
        return jnp.stack([sol.cost, jnp.sum(wx * sol.x) + jnp.sum(wu * sol.u), w_end @ sol.x[-1]])

    jac, fd = _run(prob, guess, opts, tight, theta0, make, 1e-4, 2, ref, outputs)
    assert np.min(np.abs(fd[0])) > 1e-2  # every parameter moves the optimal cost
    _check(jac[0], fd[0], "cost")
    _check(jac[1], fd[1], "trajectory")
    _check(jac[2], fd[2], "final state")
