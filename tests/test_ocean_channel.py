"""A mission in the synthetic tidal channel (coasts and an island as NaN cells of a CF NetCDF file,
the flood tide from a time_origin inside the file) solved from its mission file: valid, and off
land by land_safety, measured against the file's land cells themselves (not the spline)."""
import numpy as np
import pytest

from pronto_jax.ocean import synthetic
from pronto_jax.missions import solve_mission
from pronto_jax.missions.file import load_mission

# one land mission solve: about 1.5 min of compiling and solving on a quiet 2-core machine, 6 min on a busy one
pytestmark = pytest.mark.slow

MISSION = """
[mission]
name = "channel"
objective = "energy"
T = 200.0
N = 400

[geo]
origin = [38.66, -9.33]
land_safety = 5.0

[current]
kind = "grid"
file = "channel.nc"
time_origin = "2024-06-01T00:50:00"   # 50 min into the file: the flood tide runs at ~0.16 m/s

[[vehicles]]
name = "solo"
start = [120.0, -12.0, 0.0]
goal = [280.0, 12.0, 0.0]
"""


@pytest.fixture(scope="module")
def channel(tmp_path_factory):
    folder = tmp_path_factory.mktemp("channel")
    synthetic.make_ocean("tidal-channel", folder / "channel.nc")
    (folder / "channel.toml").write_text(MISSION)
    mission = load_mission(folder / "channel.toml")
    return mission, solve_mission(mission)


def _land_nodes(field):
    X, Y = np.meshgrid(field.x, field.y, indexing="ij")
    return np.stack([X[field.land], Y[field.land]], axis=1)


def _distance_to_land(points, land):
    return np.min(np.linalg.norm(points[:, None, :] - land[None, :, :], axis=-1), axis=1)


def test_the_straight_route_runs_through_the_island(channel):
    mission, _ = channel
    land = _land_nodes(mission.current.field)
    s = np.linspace(0.0, 1.0, 200)[:, None]
    straight = np.array([120.0, -12.0]) + s * np.array([160.0, 24.0])
    assert _distance_to_land(straight, land).min() < 1.0


def test_channel_plan_is_valid_and_keeps_off_land(channel):
    mission, res = channel
    assert res.valid, res.message
    field = mission.current.field
    assert field.time_origin == "2024-06-01T00:50:00" and field.t[0] == pytest.approx(-3000.0)
    land = _land_nodes(field)
    # every land node is at least land_safety away from every planned and re-simulated position
    # (the coast lies half a cell beyond the last sea node, so this is a little stricter)
    for pos in (res.x[0, :, :2], res.resim_x[0, :, :2]):
        assert _distance_to_land(pos, land).min() >= mission.land_safety
    assert res.min_land_clearance_m >= 0 and res.min_land_clearance_resim_m >= 0
    # it goes round the island on one side, without a loop: x (along the channel) only increases
    assert np.all(np.diff(res.x[0, :, 0]) > 0)
