"""Far obstacles culled on the guess, checked on the plan (issue 30: "the same for far obstacles").

An obstacle whose centre stays more than ``tuning.cull_distance`` safety radii from every guess
path and straight route is no constraint (``fleet.kept_obstacles``); the plan is checked against
every obstacle and the mission solved again with all of them when it comes close to a culled one
(``fleet.solve_culled``).  Checked against distances computed here with NumPy from the geometry,
and against the plan of the mission solved with every obstacle from the start.
"""
import dataclasses

import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.missions import build, comms, fleet, solve_mission
from pronto_jax.missions.spec import Obstacle


def _tuned(m, **kw):
    return m.replace(tuning=dataclasses.replace(m.tuning, **kw))


def _route_distance(p, a, b):
    """Distance from the point ``p`` to the segment ``a``-``b`` (NumPy, closed form)."""
    p, a, b = (np.asarray(v, float) for v in (p, a, b))
    s = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + s * (b - a))))


def _field(starts=1):
    """Example 1 (one vehicle, (40, 0) to (0, 0) in 33 s) with obstacles at several distances
    from its straight route: near (kept), in the multi-start's corridor but far, far, and one
    moving across the route long after the vehicle has passed."""
    obstacles = (Obstacle((10.0, 1.0), 0.5, 0.5),  # 1.0 m from the route: D_obs = 1.0, kept
                 Obstacle((20.0, 8.0), 1.0, 0.5),  # 8 m: beyond 3 D_obs = 4.5, inside the corridor (10 m)
                 Obstacle((20.0, -14.0), 1.0, 0.5),  # 14 m: culled
                 Obstacle((30.0, 25.0), 0.5, 0.5, velocity=(0.0, -1.0)))  # crosses y = 0 at t = 25 s, x = 30
    return _tuned(examples.example1("energy", N=200).replace(obstacles=obstacles), starts=starts)


def test_far_obstacles_are_culled_and_near_ones_kept():
    m = _field(starts=1)
    a, b = (40.0, 0.0), (0.0, 0.0)
    D = [o.clearance_radius for o in m.obstacles]
    k = m.tuning.cull_distance
    assert _route_distance(m.obstacles[0].center, a, b) < k * D[0]
    assert _route_distance(m.obstacles[1].center, a, b) > k * D[1]
    assert _route_distance(m.obstacles[2].center, a, b) > k * D[2]
    # the moving one crosses the route (its track meets the segment) but only at t = 25 s, when the
    # vehicle (40 − 40 t / 33, 0) is 20 m from it; at the same times it stays far
    t = np.linspace(0.0, 33.0, 3301)
    veh = np.stack([40.0 - 40.0 * t / 33.0, 0 * t], axis=1)
    assert np.min(np.linalg.norm(veh - m.obstacles[3].position(t), axis=1)) > k * D[3]
    assert np.min(np.abs(m.obstacles[3].position(t)[:, 1])) < 0.01  # it does cross the route
    assert fleet.kept_obstacles(m) == (0,)
    # with a multi-start, the obstacle inside the route's corridor is a decision: kept
    assert fleet.kept_obstacles(_field(starts=8)) == (0, 1)
    # culling off, or nothing far
    assert fleet.kept_obstacles(_tuned(m, cull_distance=0.0)) is None
    assert fleet.kept_obstacles(m.replace(obstacles=m.obstacles[:1])) is None
    assert fleet.kept_obstacles(examples.example2()) is None
    reduced, kept = fleet.without_far_obstacles(m)
    assert kept == (0,) and reduced.obstacles == m.obstacles[:1]
    assert fleet.kept_obstacles(reduced) is None  # nothing culled twice
    # the problem built for the reduced mission has one obstacle row, the full one four
    assert build.structure_of(reduced).n_obstacles == 1 and build.structure_of(m).n_obstacles == 4


def test_obstacle_gaps_are_the_distances_of_the_plan():
    m = _field()
    rng = np.random.default_rng(0)

    class Plan:
        t = np.linspace(0.0, 33.0, 41)
        x = rng.normal(size=(1, 41, 6)) * 5.0
        resim_t = np.linspace(0.0, 33.0, 81)
        resim_x = rng.normal(size=(1, 81, 6)) * 5.0

    gaps = comms.obstacle_gaps(m, Plan, [1, 3])
    for g, j in zip(gaps, (1, 3)):
        o = m.obstacles[j]
        d = [np.hypot(*(Plan.x[0, k, :2] - o.position(tk))) for k, tk in enumerate(Plan.t)]
        d += [np.hypot(*(Plan.resim_x[0, k, :2] - o.position(tk))) for k, tk in enumerate(Plan.resim_t)]
        assert g == pytest.approx(min(d) / o.clearance_radius, rel=1e-12)


def _clearance(result, ob):
    """The plan's smallest distance beyond ``ob``'s safety radius, grid and re-simulation (NumPy)."""
    return min(float(np.min(np.linalg.norm(x[0, :, :2] - ob.center, axis=1))) for x in (result.x, result.resim_x)) \
        - ob.clearance_radius


def test_a_plan_that_comes_close_to_a_culled_obstacle_is_solved_again_with_it():
    """Example 1's energy plan climbs to y = 2.6 m at x = 20 m (the current is weaker there); an
    obstacle at (20, 3) of safety radius 0.75 m is 3 m from the straight route, beyond 3 D_obs =
    2.25 m: culled on the guess.  The plan without it passes through it; the mission is solved
    again with every obstacle, and the final plan keeps its distance from both (NumPy)."""
    B = Obstacle((20.0, 3.0), 0.5, 0.25)
    C = Obstacle((20.0, -14.0), 1.0, 0.5)  # far whatever the plan does
    m = _tuned(examples.example1("energy", N=200).replace(obstacles=(B, C)), starts=1)
    assert fleet.kept_obstacles(m) == ()
    plain = solve_mission(_tuned(m.replace(obstacles=()), starts=1))  # the plan that ignores both
    assert _clearance(plain, B) < (comms.CLOSE - 1.0) * B.clearance_radius  # it does come close to B
    res = solve_mission(m)
    assert "solved again with every obstacle" in res.message and "obstacle 1," in res.message + ","
    assert res.solves >= 2 and res.mission.obstacles == (B, C)
    assert res.valid
    assert _clearance(res, B) >= -1e-6 and _clearance(res, C) > 10.0
    assert res.min_obstacle_clearance_m == pytest.approx(
        min(float(np.min(np.linalg.norm(res.x[0, :, :2] - o.center, axis=1))) - o.clearance_radius for o in (B, C)),
        abs=1e-6)
    # the same plan as the mission solved with every obstacle from the start
    full = solve_mission(_tuned(m, cull_distance=0.0))
    assert res.total_energy_wh == pytest.approx(full.total_energy_wh, rel=1e-6)


@pytest.mark.slow
def test_a_culled_obstacle_the_plan_stays_away_from_changes_nothing():
    """Example 2 with a far obstacle listed first: the multi-start's words name the near one as
    obstacle 2, the clearances are over both, and the plan is the one with both constrained (the
    far one's barrier is all it leaves out: energy within 1e-6)."""
    far = Obstacle((20.0, -14.0), 1.0, 0.5)
    ex2 = examples.example2(N=200)
    m = ex2.replace(obstacles=(far,) + ex2.obstacles)
    assert fleet.kept_obstacles(m) == (1,)
    res = solve_mission(m)
    full = solve_mission(_tuned(m, cull_distance=0.0))
    assert "solved again" not in res.message and res.valid and full.valid
    assert "obstacle 2" in res.message and "obstacle 1" not in res.message, res.message
    assert res.message == full.message
    assert res.mission.obstacles == m.obstacles
    assert res.total_energy_wh == pytest.approx(full.total_energy_wh, rel=1e-6)
    for name, x in (("min_obstacle_clearance_m", res.x), ("min_obstacle_clearance_resim_m", res.resim_x)):
        here = min(float(np.min(np.linalg.norm(x[0, :, :2] - o.center, axis=1))) - o.clearance_radius
                   for o in m.obstacles)
        assert getattr(res, name) == pytest.approx(here, abs=1e-9)
        assert getattr(res, name) == pytest.approx(getattr(full, name), abs=1e-4)
