"""The PRONTO real-time iteration (pronto_jax.core.rti): prepare + feedback against independent
answers.

* A linear-quadratic problem (linear dynamics with an affine term, quadratic costs): its discrete
  problem on the RK4 grid is a QP, solved here in closed form by NumPy (the condensed KKT system),
  and one projected Newton step from any curve is its optimum.  Prepared at one initial state and
  drift, fed back another: the step must land on the QP optimum of the new initial state and the
  new drift (the tangential predictor of a linear problem is exact).
* The pendulum (nonlinear): repeated real-time iterations at a fixed initial state converge to
  the optimum, which satisfies the first-order conditions checked by central finite differences
  of the objective along the projected trajectory manifold.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.core import rti
from pronto_jax.core.solution import Status

from problems import pendulum

N, T = 30, 3.0
A_C = np.array([[0.0, 1.0, 0.0], [-1.0, -0.2, 0.5], [0.0, 0.0, -0.5]])
B_C = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 1.0]])
Q = np.diag([1.0, 0.5, 0.2])
R = np.diag([0.3, 0.1])
S = np.diag([20.0, 5.0, 1.0])
GOAL = np.array([1.0, 0.0, -0.5])


def lin_f(x, u, t, p):
    return jnp.asarray(A_C) @ x + jnp.asarray(B_C) @ u + p["w"]


def lin_l(x, u, t, p):
    return 0.5 * x @ jnp.asarray(Q) @ x + 0.5 * u @ jnp.asarray(R) @ u


def lin_m(x, p):
    e = x - jnp.asarray(GOAL)
    return 0.5 * e @ jnp.asarray(S) @ e


def lin_problem(x0, w):
    return pj.Problem(lin_f, lin_l, lin_m, jnp.asarray(x0, float), T, N, {"w": jnp.asarray(w, float)}, n_inputs=2)


def rk4_affine(w):
    """The RK4 step of ẋ = A x + B u + w with u held: x⁺ = Ad x + Bd u + cd (NumPy, exact)."""
    h = T / N
    n, m = B_C.shape

    def f(x, u):
        return A_C @ x + B_C @ u + w

    def step(x, u):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    cd = step(np.zeros(n), np.zeros(m))
    Ad = np.stack([step(e, np.zeros(m)) - cd for e in np.eye(n)], axis=1)
    Bd = np.stack([step(np.zeros(n), e) - cd for e in np.eye(m)], axis=1)
    return Ad, Bd, cd


def qp_optimum(x0, w):
    """The discrete LQ problem's optimum by the condensed KKT system: x = Φ x0 + Γ u + γ, cost
    Σ h (½xᵀQx + ½uᵀRu) + ½(x_N − g)ᵀS(x_N − g), minimised over u in closed form."""
    Ad, Bd, cd = rk4_affine(np.asarray(w, float))
    n, m = Bd.shape
    h = T / N
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    gam = np.zeros((N + 1) * n)
    Phi[:n] = np.eye(n)
    for k in range(N):
        r, rn = slice(k * n, (k + 1) * n), slice((k + 1) * n, (k + 2) * n)
        Phi[rn] = Ad @ Phi[r]
        Gam[rn] = Ad @ Gam[r]
        Gam[rn, k * m:(k + 1) * m] += Bd
        gam[rn] = Ad @ gam[r] + cd
    Qbig = np.zeros(((N + 1) * n, (N + 1) * n))
    for k in range(N):
        Qbig[k * n:(k + 1) * n, k * n:(k + 1) * n] = h * Q
    Qbig[N * n:, N * n:] = S
    qlin = np.zeros((N + 1) * n)
    qlin[N * n:] = -S @ GOAL
    Rbig = np.kron(np.eye(N), h * R)
    xa = Phi @ np.asarray(x0, float) + gam
    H = Gam.T @ Qbig @ Gam + Rbig
    g = Gam.T @ (Qbig @ xa + qlin)
    u = np.linalg.solve(H, -g)
    x = xa + Gam @ u
    return x.reshape(N + 1, n), u.reshape(N, m)


@functools.partial(jax.jit, static_argnames=("stage", "steps"))
def _prepare(problem, xc, uc, Kc, stage=-1, steps=None):
    return rti.prepare(problem, xc, uc, Kc, stage=stage)


@functools.partial(jax.jit, static_argnames=("stage", "steps"))
def _feedback(problem, prep, stage=-1, steps=rti.DEFAULT_STEPS):
    return rti.feedback(problem, prep, stage=stage, steps=steps)


@pytest.mark.parametrize("steps", [rti.DEFAULT_STEPS, (1.0, 0.5)])
def test_one_step_is_the_lq_optimum_of_the_new_state_and_drift(steps):
    """Prepared at x̂0, w1 from an arbitrary curve; fed back x0, w2: the QP optimum at (x0, w2)."""
    rng = np.random.default_rng(3)
    xhat0, w1 = np.array([0.2, -0.1, 0.3]), np.array([0.0, 0.1, 0.0])
    x0, w2 = np.array([0.5, 0.2, -0.1]), np.array([0.05, -0.2, 0.1])
    xc = xhat0 + 0.3 * rng.normal(size=(N + 1, 3))
    xc[0] = xhat0
    uc = rng.normal(size=(N, 2))
    prep = _prepare(lin_problem(xhat0, w1), jnp.asarray(xc), jnp.asarray(uc), None)
    assert int(prep.kind) == 0 and bool(prep.ok)  # Newton: Q, R positive definite, F linear
    xs, us = qp_optimum(xhat0, w1)
    # the projection of the curve is a trajectory from x̂0, and the prepared step goes to the
    # optimum at x̂0: its decrement is half the cost decrease J(ξ̂) − J*
    step = _feedback(lin_problem(x0, w2), prep, steps=steps)
    x_opt, u_opt = qp_optimum(x0, w2)
    np.testing.assert_allclose(np.asarray(step.u), u_opt, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(step.x), x_opt, rtol=0, atol=1e-9)
    assert float(step.step) == 1.0
    assert int(step.status) == Status.MAX_ITERATIONS  # ξ̂ was not optimal: one step of an iteration
    # from the same state and drift, the prepared step alone is the optimum at x̂0
    same = _feedback(lin_problem(xhat0, w1), prep, steps=steps)
    np.testing.assert_allclose(np.asarray(same.u), us, rtol=0, atol=1e-9)
    # and a second preparation at the optimum finds nothing left to do
    prep2 = _prepare(lin_problem(x0, w2), jnp.asarray(x_opt), jnp.asarray(u_opt), None)
    assert float(prep2.decrement) < 1e-12
    assert int(_feedback(lin_problem(x0, w2), prep2).status) == Status.CONVERGED


def _objective(problem, u):
    """J of the trajectory the inputs ``u`` roll out (no barrier: the pendulum here has none)."""
    from pronto_jax.core import derivatives
    from pronto_jax.core.projection import rollout
    d = derivatives.discretization(problem)
    x = rollout(d.step, problem.x0, u, d.t)
    return float(d.cost(x, u, 0.0, 1.0))


def test_iterations_converge_to_a_stationary_point_of_the_pendulum():
    """Real-time iterations at a fixed initial state (no shift): Newton's convergence to a point
    where the objective's gradient over the inputs (central differences of the rolled-out cost)
    vanishes."""
    prob = pendulum(T=4.0, N=40)
    x = jnp.zeros((41, 2))
    u = jnp.full((40, 1), 0.5)
    K = None
    decs = []
    for _ in range(12):
        prep = _prepare(prob, x, u, K)
        decs.append(float(prep.decrement))
        s = _feedback(prob, prep)
        x, u, K = s.x, s.u, s.K
        if decs[-1] < 1e-14:
            break
    assert decs[-1] < 1e-12, decs
    assert int(s.status) == Status.CONVERGED
    uu = np.asarray(u, float)
    eps = 1e-6
    grad = np.zeros(40)
    for k in range(40):
        up, um = uu.copy(), uu.copy()
        up[k, 0] += eps
        um[k, 0] -= eps
        grad[k] = (_objective(prob, jnp.asarray(up)) - _objective(prob, jnp.asarray(um))) / (2 * eps)
    assert np.max(np.abs(grad)) < 1e-6, np.max(np.abs(grad))
