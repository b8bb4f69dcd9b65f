"""Obstacle buckets (missions.build): padding changes nothing but the compiled shape.

* the padded rows' barrier terms are exactly zero with zero derivatives (checked on the
  barrier itself, independently of the mission code);
* a 2-obstacle mission solved padded (bucket 4) and unpadded reaches the same optimum
  (cost and trajectory to 1e-12);
* results report only the real obstacles (clearance recomputed here with numpy);
* a 3-obstacle mission after a 2-obstacle one reuses the compiled program.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.app import examples
from pronto_jax.core.barrier import barrier, hockey_stick
from pronto_jax.missions import build, plan
from pronto_jax.missions.spec import Obstacle

N = 150


def _mission(n_obstacles):
    obs = [Obstacle((20.0, 2.5), 1.0, 0.5), Obstacle((10.0, 3.0), 0.8, 0.5), Obstacle((31.0, -1.0), 0.6, 0.5)]
    return examples.example2(N=N).replace(obstacles=tuple(obs[:n_obstacles]))


def test_buckets():
    assert [build.obstacle_bucket(n, pad=True) for n in (0, 1, 2, 4, 5, 8, 9, 17, 32, 33, 70)] == \
        [0, 1, 4, 4, 8, 8, 16, 32, 32, 64, 96]
    assert [build.obstacle_bucket(n, pad=False) for n in (0, 1, 2, 5)] == [0, 1, 2, 5]


def test_padding_env(monkeypatch):
    monkeypatch.setenv("PRONTO_JAX_PAD_OBSTACLES", "0")
    assert build.structure_of(_mission(2)).n_obstacles == 2
    monkeypatch.setenv("PRONTO_JAX_PAD_OBSTACLES", "1")
    assert build.structure_of(_mission(2)).n_obstacles == 4
    assert build.structure_of(_mission(2), pad=False).n_obstacles == 2


@pytest.mark.parametrize("delta", [0.5, 1e-2, 1e-4])
def test_inactive_row_costs_exactly_nothing(delta):
    """β_δ(σ(INACTIVE)) is exactly 0, and so are its first and second derivatives."""
    f = lambda z: barrier(hockey_stick(z), delta)
    z = jnp.float64(build.INACTIVE_CONSTRAINT)
    assert float(f(z)) == 0.0
    assert float(jax.grad(f)(z)) == 0.0
    assert float(jax.hessian(f)(z)) == 0.0


def test_constraint_rows():
    """Padded constraints: the real rows equal the unpadded ones bit for bit, the rest are INACTIVE."""
    mis = _mission(2)
    pp, pu = build.build_problem(mis, pad=True), build.build_problem(mis, pad=False)
    assert pp.params["obstacles"].shape == (4, 3) and pu.params["obstacles"].shape == (2, 3)
    np.testing.assert_array_equal(np.asarray(pp.params["obstacle_active"]), [1, 1, 0, 0])
    x, u = build.guess(mis, mis.T)
    cp = np.asarray(jax.vmap(pp.constraints, (0, 0, None, None))(x[:-1], u, 0.0, pp.params))
    cu = np.asarray(jax.vmap(pu.constraints, (0, 0, None, None))(x[:-1], u, 0.0, pu.params))
    assert cp.shape == (N, 2 + 4) and cu.shape == (N, 2 + 2)
    np.testing.assert_array_equal(cp[:, :4], cu)
    assert np.all(cp[:, 4:] == build.INACTIVE_CONSTRAINT)


@pytest.fixture(scope="module")
def padded_and_not():
    mis = _mission(2)
    opts = build.options(mis)
    g = build.guess(mis, mis.T)
    return [pj.solve(build.build_problem(mis, pad=pad), g, options=opts) for pad in (True, False)]


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_same_optimum_padded_or_not(padded_and_not):
    sp, su = padded_and_not
    assert sp.status_name == su.status_name == "converged"
    assert int(sp.iterations) == int(su.iterations)
    for name in ("cost", "raw_cost"):
        a, b = float(getattr(sp, name)), float(getattr(su, name))
        assert abs(a - b) <= 1e-12 * abs(b), (name, a, b)
    for name in ("x", "u", "K"):
        a, b = np.asarray(getattr(sp, name)), np.asarray(getattr(su, name))
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b))), name
    # the obstacles matter: without the second one the plan differs
    one = pj.solve(build.build_problem(_mission(1), pad=True), build.guess(_mission(1), 35.0),
                   options=build.options(_mission(1)))
    assert np.max(np.abs(np.asarray(one.x) - np.asarray(sp.x))) > 1e-3


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_results_see_real_obstacles_and_share_a_compile():
    r2 = plan.solve_energy(_mission(2))
    r3 = plan.solve_energy(_mission(3))
    assert r3.compile_seconds < 0.5  # same bucket (4): the 2-obstacle program is reused
    for res, n in ((r2, 2), (r3, 3)):
        assert res.valid, res.message
        obs = res.mission.obstacles
        assert len(obs) == n
        pos = res.x[0, :, :2]
        clear = min(np.min(np.linalg.norm(pos - np.asarray(o.center), axis=1) - o.clearance_radius) for o in obs)
        assert abs(res.min_obstacle_clearance_m - clear) <= 1e-12
        assert res.summary()["min_obstacle_clearance_m"] == res.min_obstacle_clearance_m
