"""Moving obstacles (constant velocity or a track) crossing the straight route: the plan keeps the
safety distance at every grid time and in the continuous re-simulation."""
import numpy as np
import pytest

from pronto_jax.missions import plan
from pronto_jax.missions.file import loads_mission
from pronto_jax.missions.spec import Mission, Obstacle, Vehicle

VEHICLES = (Vehicle((0.0, 0.0, 0.0), (40.0, 0.0, 0.0)),)
# at 0.5 m/s across the route, it reaches the route's middle (20, 0) at t = 20 s, when a vehicle
# flying the straight route at constant speed would be there too
CROSSING = Obstacle((20.0, -10.0), 2.0, 1.0, velocity=(0.0, 0.5))


def _clearance(obstacle, t, pos):
    return np.min(np.linalg.norm(pos - obstacle.position(t), axis=1)) - obstacle.clearance_radius


@pytest.fixture(scope="module")
def crossing():
    return plan.solve_energy(Mission(vehicles=VEHICLES, T=40.0, N=100, obstacles=(CROSSING,)))


def test_straight_route_would_collide():
    t = np.linspace(0, 40, 401)
    straight = np.stack([t, 0 * t], axis=1)
    assert _clearance(CROSSING, t, straight) < -2.0


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_plan_keeps_clear_of_a_moving_obstacle(crossing):
    res = crossing
    assert res.valid, res.message
    assert _clearance(CROSSING, res.t, res.x[0, :, :2]) >= 0
    assert _clearance(CROSSING, res.resim_t, res.resim_x[0, :, :2]) >= 0
    assert res.min_obstacle_clearance_m == pytest.approx(_clearance(CROSSING, res.t, res.x[0, :, :2]), abs=1e-9)


def test_obstacle_position_track_and_velocity():
    o = Obstacle(None, 1.0, track=((0.0, 0.0, 0.0), (10.0, 10.0, 0.0), (20.0, 10.0, 10.0), (30.0, 0.0, 10.0)))
    assert o.center == (0.0, 0.0)
    np.testing.assert_allclose(o.position(np.array([10.0, 20.0])), [[10, 0], [10, 10]], atol=1e-12)
    # beyond the track: its end velocity
    p1, p2 = o.position(30.0), o.position(31.0)
    v_end = (o.position(30.0) - o.position(29.999)) / 1e-3
    np.testing.assert_allclose(p2 - p1, v_end, atol=1e-2)
    # the JAX spline of the constraint is the same curve
    import jax.numpy as jnp
    from pronto_jax.ocean.fields import track_interpolator, track_position
    itp = track_interpolator(o.track)
    for t in (3.0, 17.5, 29.0, 35.0, -2.0):
        np.testing.assert_allclose(np.asarray(track_position(itp, jnp.asarray(t))), o.position(t), atol=1e-10)
    with pytest.raises(ValueError, match="times must increase"):
        Obstacle(None, 1.0, track=((0.0, 0.0, 0.0), (0.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="velocity or a track"):
        Obstacle(None, 1.0, velocity=(1.0, 0.0), track=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))


def test_mission_file_moving_obstacles():
    m = loads_mission("""
[mission]
objective = "energy"
T = 40
[[vehicles]]
start = [0, 0, 0]
goal = [40, 0, 0]
[[obstacles]]
center = [20, -10]
radius = 2
safety = 1
velocity = [0, 0.5]
[[obstacles]]
radius = 1
track = [[0, 30, 20], [40, 30, -20]]
""")
    assert m.obstacles[0].velocity == (0.0, 0.5) and m.obstacles[1].center == (30.0, 20.0)
    with pytest.raises(ValueError, match="inside moving obstacle"):
        loads_mission('[mission]\nobjective = "energy"\nT = 40\n[[vehicles]]\nstart = [0, 0, 0]\n'
                      'goal = [40, 0, 0]\n[[obstacles]]\ncenter = [40, -20]\nradius = 2\nvelocity = [0, 0.5]\n')


@pytest.mark.slow
def test_track_obstacle_gives_the_constant_velocity_plan(crossing):
    """A track through three points of the same straight, uniform motion is that motion."""
    tracked = Obstacle(None, 2.0, 1.0, track=((0.0, 20.0, -10.0), (20.0, 20.0, 0.0), (40.0, 20.0, 10.0)))
    res = plan.solve_energy(Mission(vehicles=VEHICLES, T=40.0, N=100, obstacles=(tracked,)))
    assert res.valid
    assert float(res.solution.cost) == pytest.approx(float(crossing.solution.cost), rel=1e-8)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_map_and_animation_show_the_moving_obstacle(crossing, tmp_path):
    from pronto_jax.app import plot

    fig = plot.mission_map(crossing)
    assert [ln for ln in fig.axes[0].lines if ln.get_gid() == "obstacle_path"]
    path = plot.animate(crossing, tmp_path / "a.gif", frames=5)
    from PIL import Image

    with Image.open(path) as im:
        assert im.n_frames == 5
