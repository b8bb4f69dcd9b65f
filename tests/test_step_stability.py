"""The grid-step check: RK4's stability limit for the Medusa's hull modes.

A mission whose step T/N is beyond it has discrete dynamics that blow up (the double-gyre
mission at N = 200, T = 240 s "diverged at iteration 0"); missions refuse it with a ValueError
naming N.  Checked against closed forms, jax autodiff and an RK4 rollout of the linear mode."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.core import discretize
from pronto_jax.missions import build
from pronto_jax.missions.spec import Mission, Vehicle
from pronto_jax.vehicles import medusa


def test_stability_polynomials_are_the_textbook_ones():
    np.testing.assert_allclose(discretize.stability_polynomial(discretize.tableau("rk4")),
                               [1, 1, 1 / 2, 1 / 6, 1 / 24], rtol=1e-15)
    np.testing.assert_allclose(discretize.stability_polynomial(discretize.tableau("heun")), [1, 1, 1 / 2])
    np.testing.assert_allclose(discretize.stability_polynomial(discretize.tableau("euler")), [1, 1])
    # any p-th order method with p stages: R(z) = the Taylor polynomial of e^z (Tsit5 has 6 stages, order 5)
    tsit = discretize.stability_polynomial(discretize.tableau("tsit5"))
    np.testing.assert_allclose(tsit[:6], [1, 1, 1 / 2, 1 / 6, 1 / 24, 1 / 120], rtol=1e-12)


def test_stable_step_against_closed_forms():
    # RK4 on the real axis: R(-s) = 1 - s + s²/2 - s³/6 + s⁴/24 comes back up to 1 at the real
    # root of s³/24 - s²/6 + s/2 - 1 (numpy roots)
    roots = np.roots([1 / 24, -1 / 6, 1 / 2, -1])
    s_star = min(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
    assert s_star == pytest.approx(2.7853, abs=1e-4)
    assert discretize.stable_step([-2.0]) == pytest.approx(s_star / 2.0, abs=1e-8)
    assert discretize.stable_step([-2.0]) <= s_star / 2.0  # never beyond the limit
    # explicit Euler: the disc |1 + z| <= 1; for λ = -1 ± i, (1 - h)² + h² <= 1 gives h <= 1
    assert discretize.stable_step([-4.0], "euler") == pytest.approx(0.5, abs=1e-8)
    assert discretize.stable_step([-1 + 1j, -1 - 1j], "euler") == pytest.approx(1.0, abs=1e-8)
    # the fastest decaying mode decides; growing modes are the regulator's business
    assert discretize.stable_step([-0.5, -3.0, 0.8, 0.0]) == pytest.approx(s_star / 3.0, abs=1e-8)
    assert discretize.stable_step([0.3, 1.0]) == np.inf
    # many modes (a path's worth, repeated and distinct): the same limit as the fastest alone
    many = np.concatenate([np.repeat([-0.5, -1.0 + 0.5j, -1.0 - 0.5j], 400), -np.linspace(0.1, 3.0, 500)])
    assert discretize.stable_step(many) == pytest.approx(s_star / 3.0, abs=1e-8)


def test_velocity_modes_are_the_jacobian_eigenvalues():
    p = medusa.MedusaParams.create(m=36.0)
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(size=(5, 3)) * 10, rng.uniform(0, 1.5, 5), rng.uniform(-0.3, 0.3, 5),
                         rng.uniform(-0.5, 0.5, 5)])
    u = rng.uniform(1.0, 75.0, size=(5, 2))

    def f(xx, uu):
        return medusa.dynamics(xx, uu, 0.0, p, lambda a, b, t, c: (0.1 + 0.0 * a, -0.2 + 0.0 * b), None)

    J = np.asarray(jax.vmap(jax.jacfwd(f))(jnp.asarray(x), jnp.asarray(u)))
    want = np.linalg.eigvals(J)  # the whole 6x6: three zero (kinematic) modes besides the hull's
    got = medusa.velocity_modes(x, u, p)
    for k in range(5):
        w = sorted(want[k], key=lambda z: (round(z.real, 9), z.imag))[:]
        nonzero = [z for z in w if abs(z) > 1e-9]
        np.testing.assert_allclose(sorted(got[k], key=lambda z: (z.real, z.imag)),
                                   sorted(nonzero + [0.0] * (3 - len(nonzero)), key=lambda z: (z.real, z.imag)),
                                   atol=1e-10)


ROUTE = Mission(vehicles=(Vehicle((200.0, 20.0, 0.5), (300.0, 80.0, 0.5)),), T=160.0, N=100, name="coarse")


def test_a_step_beyond_the_limit_is_refused_naming_N():
    with pytest.raises(ValueError, match=r"^N: the grid step T/N = 160 s / 100 = 1\.6 s is too long.*use N >= \d+"):
        build.build_problem(ROUTE)
    h_max = build.check_step(dataclasses.replace(ROUTE, N=400), 160.0)
    assert 1.0 < h_max < 1.6


def test_the_limit_is_where_the_rk4_rollout_of_the_fastest_mode_turns():
    """Independent of stable_step's scan: step the linearised hull dynamics (the 3x3 velocity
    Jacobian by jax, at the guess's fastest point) with RK4 for 200 steps, from its fastest mode."""
    h_max = build.check_step(dataclasses.replace(ROUTE, N=400), 160.0)
    gx, gu = (np.asarray(a) for a in build.guess(ROUTE, 160.0))
    lam = medusa.velocity_modes(gx[:-1], gu, ROUTE.vehicles[0].params)
    k = int(np.argmax(-lam.real.min(axis=1)))
    p = ROUTE.vehicles[0].params

    def vel(z):
        full = jnp.concatenate([jnp.asarray(gx[k, :3]), z])
        return medusa.dynamics(full, jnp.asarray(gu[k]), 0.0, p, lambda a, b, t, c: (0.0 * a, 0.0 * b), None)[3:]

    A = np.asarray(jax.jacfwd(vel)(jnp.asarray(gx[k, 3:])))
    w, V = np.linalg.eig(A)
    j = int(np.argmin(w.real))  # the fastest decaying mode (the straight-running hull also has a
    assert abs(w[j].imag) < 1e-12  # slowly growing Munk mode, which is left out by starting on this one)
    z0 = np.real(V[:, j]) / np.linalg.norm(np.real(V[:, j]))

    def grows(h):
        z = z0
        for _ in range(200):
            k1 = A @ z
            k2 = A @ (z + 0.5 * h * k1)
            k3 = A @ (z + 0.5 * h * k2)
            k4 = A @ (z + h * k3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return np.linalg.norm(z) > 1.0

    assert not grows(0.98 * h_max)
    assert grows(1.05 * h_max)


def test_the_multistart_coarse_grid_keeps_a_stable_step():
    from pronto_jax.app import examples
    from pronto_jax.missions import multistart as ms

    fine = dataclasses.replace(ROUTE, N=400)  # 0.4 s steps; the largest factor leaving 50 steps is 8: 3.2 s
    assert ms.coarse_factor(400) == 8
    h_max = build.check_step(fine, 160.0)
    k = ms._coarse_limit(fine, 160.0, None, None)
    assert k * 0.4 <= 0.9 * h_max < (k + 1) * 0.4
    assert ms.coarse_factor(400, max_factor=k) <= k
    # short missions keep their coarse grid: Example 2 (T = 35 s on 500 steps) still coarsens by 10
    ex2 = examples.example2("energy")
    assert ms.coarse_factor(ex2.N, max_factor=ms._coarse_limit(ex2, ex2.T, None, None)) == ms.coarse_factor(ex2.N) == 10
