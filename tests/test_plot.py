"""Figures: the artists each plotting function promises, and the files it writes.

One solved plan (Example 2: one vehicle, one obstacle, the shear current; the session
fixture ``ex2_energy`` of conftest.py, which test_missions.py checks too) is shared; the multi-vehicle figures use a hand-made three-vehicle formation
plan whose distances are known in closed form.
"""
import math
import os

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402
from matplotlib.quiver import Quiver  # noqa: E402

from pronto_jax.app import examples, plot  # noqa: E402
from pronto_jax.missions import plan  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# With the session fixtures of Examples 1 and 2 (conftest.py) in one xdist worker: the
# module's solves (and, through the persistent compilation cache, the command's) share
# their compiled programs, and the module fixtures run once.
pytestmark = pytest.mark.xdist_group("example1")


@pytest.fixture
def solved(ex2_energy):
    """Example 2 minimum energy at 35 s (solved once per run)."""
    return ex2_energy


def _formation_place(leader_xy, psi, xb, yb):
    """The formation formula (the thesis's eq. 37): p_w = p_l + d (cos(ψ + atan2(y_b, x_b)), sin(...))."""
    d, a = math.hypot(xb, yb), math.atan2(yb, xb)
    return leader_xy + d * np.stack([np.cos(psi + a), np.sin(psi + a)], axis=-1)


@pytest.fixture(scope="module")
def formation():
    """A hand-made Example 4 plan: the leader drives along y = 2 t / 5 heading 30°; follower 1
    sits 1 m off its place (across x), follower 2 exactly on its place."""
    mission = examples.example4("time", N=40)
    N = 40
    t = np.linspace(0.0, 20.0, N + 1)
    psi = np.full_like(t, math.radians(30.0))
    lead = np.stack([t * math.cos(psi[0]), t * math.sin(psi[0])], axis=1)
    p1 = _formation_place(lead, psi, 12.0, 6.0) + np.array([1.0, 0.0])
    p2 = _formation_place(lead, psi, 0.0, 12.0)
    x = np.zeros((3, N + 1, 6))
    for i, p in enumerate((lead, p1, p2)):
        x[i, :, 0:2] = p
        x[i, :, 2] = psi
        x[i, :, 3] = 1.0
    u = np.full((3, N, 2), 30.0)
    return plan.MissionResult(
        mission=mission, objective="time", T=20.0, t=t, x=x, u=u, resim_t=t, resim_x=x, solution=None,
        valid=True, status="converged", converged=True, iterations=0, energy_wh=np.zeros(3),
        terminal_position_error_m=np.zeros(3), terminal_heading_error_deg=np.zeros(3),
        min_obstacle_clearance_m=None, min_obstacle_clearance_resim_m=None, min_vehicle_separation_m=None,
        min_vehicle_separation_resim_m=None, rps_min=30.0, rps_max=30.0, discretisation_gap=0.0)


def _by_gid(artists, gid):
    return [a for a in artists if a.get_gid() == gid]


def test_mission_map_artists(solved):
    fig = plot.mission_map(solved)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    lines = _by_gid(ax.lines, "trajectory")
    assert [ln.get_label() for ln in lines] == ["medusa"]
    np.testing.assert_allclose(lines[0].get_xydata(), solved.x[0, :, :2])
    (ob,) = solved.mission.obstacles
    bodies = [p for p in _by_gid(ax.patches, "obstacle") if isinstance(p, Circle)]
    safety = [p for p in _by_gid(ax.patches, "safety") if isinstance(p, Circle)]
    assert len(bodies) == 1 and len(safety) == 1
    assert bodies[0].get_radius() == pytest.approx(1.0) and safety[0].get_radius() == pytest.approx(1.5)
    assert tuple(bodies[0].center) == pytest.approx(ob.center)
    assert bodies[0].get_fill() and not safety[0].get_fill() and safety[0].get_linestyle() == "--"
    hulls = [p for p in _by_gid(ax.patches, "hull") if isinstance(p, Polygon)]
    assert len(hulls) >= 5
    assert any(isinstance(c, Quiver) for c in ax.collections), "the current as quiver arrows"
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"


def test_a_geographic_mission_is_drawn_as_a_chart(solved):
    """x north, y east (NED) drawn east across and north up: the same plan, every point of it
    swapped, so that a vehicle heading east (ψ = 90°) points right on the chart and one turning
    clockwise seen from above (ψ growing) turns clockwise on the page."""
    import dataclasses
    from pronto_jax.ocean.geo import Geo
    geo = dataclasses.replace(solved, mission=solved.mission.replace(geo=Geo((38.66, -9.33))))
    assert plot.north_up(geo.mission) and not plot.north_up(solved.mission)
    ax = plot.mission_map(geo).axes[0]
    plain = plot.mission_map(solved).axes[0]
    (line,) = _by_gid(ax.lines, "trajectory")
    np.testing.assert_allclose(line.get_xydata(), solved.x[0, :, [1, 0]].T)  # (east, north)
    (body,) = [p for p in _by_gid(ax.patches, "obstacle") if isinstance(p, Circle)]
    assert tuple(body.center) == pytest.approx(solved.mission.obstacles[0].center[::-1])
    chart_hulls = [p.get_xy() for p in _by_gid(ax.patches, "hull")]
    plain_hulls = [p.get_xy() for p in _by_gid(plain.patches, "hull")]
    assert len(chart_hulls) == len(plain_hulls) >= 5
    for a, b in zip(chart_hulls, plain_hulls):
        np.testing.assert_allclose(a, b[:, ::-1])
    # a bow at ψ = 90° (east) is to the right of the stern on the chart
    hull = plot.hull_outline(0.0, 0.0, math.pi / 2)[:, ::-1]
    assert hull[0, 0] == pytest.approx(0.5) and hull[0, 1] == pytest.approx(0.0, abs=1e-12)
    q = next(c for c in ax.collections if isinstance(c, Quiver))
    from pronto_jax.ocean.values import current_at
    east, north = q.X.ravel(), q.Y.ravel()  # each arrow at (east, north) is the current there, (east, north)
    v = current_at(solved.mission.current, north, east, np.zeros(east.size))
    np.testing.assert_allclose(q.U, v[:, 1], atol=1e-12)
    np.testing.assert_allclose(q.V, v[:, 0], atol=1e-12)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()  # the whole plan on the chart: east across, north up
    east, north = solved.x[0, :, 1], solved.x[0, :, 0]
    assert x0 < east.min() and east.max() < x1 and y0 < north.min() and north.max() < y1
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "y east (m)" and ax.get_ylabel() == "x north (m)"


def test_hull_outline_points_along_heading():
    for psi in (0.0, math.pi / 2, math.pi, -2.0):
        hull = plot.hull_outline(3.0, -1.0, psi)
        bow = hull[np.argmax(hull @ np.array([math.cos(psi), math.sin(psi)]))]
        np.testing.assert_allclose(bow, [3.0 + 0.5 * math.cos(psi), -1.0 + 0.5 * math.sin(psi)], atol=1e-12)
        extent = hull.max(axis=0) - hull.min(axis=0)
        assert max(extent) <= 1.0 + 1e-12


def test_mission_map_multi_vehicle(formation):
    fig = plot.mission_map(formation)
    ax = fig.axes[0]
    lines = _by_gid(ax.lines, "trajectory")
    assert [ln.get_label() for ln in lines] == ["leader", "follower1", "follower2"]
    assert not _by_gid(ax.patches, "obstacle") and not _by_gid(ax.patches, "safety")
    assert not any(isinstance(c, Quiver) for c in ax.collections), "no current in Example 4"


def test_propeller_speeds_limits(solved):
    fig = plot.propeller_speeds(solved)
    ax = fig.axes[0]
    limits = sorted(ln.get_ydata()[0] for ln in _by_gid(ax.lines, "limit"))
    assert limits == [1.0, 75.0]
    speeds = _by_gid(ax.lines, "propeller")
    assert len(speeds) == 2
    # held on each interval: the step line ends with the last interval's inputs
    np.testing.assert_allclose(speeds[0].get_ydata()[:-1], solved.u[0, :, 0])
    assert speeds[0].get_ydata()[-1] == solved.u[0, -1, 0]


def test_tradeoff_figure():
    data = dict(T=np.array([22.0, 30.0, 44.0]), energy_wh=np.array([7.9, 1.8, 0.17]),
                valid=np.array([False, True, True]), status=["max_iterations", "converged", "converged"])
    fig = plot.tradeoff(data, minimum_time=21.0)
    ax = fig.axes[0]
    np.testing.assert_allclose(_by_gid(ax.lines, "tradeoff")[0].get_xydata(), np.c_[data["T"], data["energy_wh"]])
    assert len(_by_gid(ax.lines, "valid")[0].get_xdata()) == 2
    assert len(_by_gid(ax.lines, "invalid")[0].get_xdata()) == 1
    assert ax.get_xlabel().endswith("(s)") and ax.get_ylabel() == "energy (Wh)"


def test_vehicle_distances(formation, solved):
    fig = plot.vehicle_distances(formation)
    ax = fig.axes[0]
    lines = _by_gid(ax.lines, "distance")
    assert len(lines) == 3
    p = formation.x[:, :, :2]
    expected = [np.hypot(*(p[i] - p[j]).T) for i, j in ((0, 1), (0, 2), (1, 2))]
    for ln, d in zip(lines, expected):
        np.testing.assert_allclose(ln.get_ydata(), d)
    assert [ln.get_ydata()[0] for ln in _by_gid(ax.lines, "limit")] == [3.0]
    with pytest.raises(ValueError, match="one vehicle"):
        plot.vehicle_distances(solved)


def test_formation_error(formation, solved):
    fig = plot.formation_error(formation)
    ax = fig.axes[0]
    lines = _by_gid(ax.lines, "formation")
    assert [ln.get_label() for ln in lines] == ["follower1", "follower2"]
    np.testing.assert_allclose(lines[0].get_ydata(), 1.0, atol=1e-12)
    np.testing.assert_allclose(lines[1].get_ydata(), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="formation"):
        plot.formation_error(solved)


def _png_ok(path):
    with open(path, "rb") as fh:
        head = fh.read(8)
    return head == PNG_MAGIC and os.path.getsize(path) > 1000


def test_save_all(solved, formation, tmp_path):
    one = plot.save_all(solved, tmp_path / "one")
    assert [os.path.basename(p) for p in one] == ["map.png", "propeller_speeds.png"]
    assert all(_png_ok(p) for p in one)
    three = plot.save_all(formation, tmp_path / "three", dpi=60)
    assert [os.path.basename(p) for p in three] == ["map.png", "propeller_speeds.png", "vehicle_distances.png",
                                                     "formation_error.png"]
    assert all(_png_ok(p) for p in three)
    assert not [f for f in os.listdir(tmp_path / "three") if f.startswith(".")], "no temporary files left"


def test_animate(formation, tmp_path):
    from PIL import Image

    path = plot.animate(formation, tmp_path / "plan.gif", fps=8, frames=12, dpi=50)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 12
    assert sorted(os.listdir(tmp_path)) == ["plan.gif"]


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    from pronto_jax.runtime.io import atomic_path

    target = tmp_path / "out.png"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []
