"""Exports of a plan (pronto_jax.missions.export): ROS 2 bags, MAVLink missions, QGroundControl plans and
GPX, each read back by its own library's reader, and the way-point sampling's cross-track bound.

The sampler is checked against an independent measure: the two-way (Hausdorff) distance between
the plan's polyline and the way-points' polyline, both densely subdivided, each point measured
from every segment of the other.  tests/data/export_plans.npz holds the paths (t, x, y) of two
valid plans, made by ``pronto-jax solve example4 --objective energy --N 200`` and
``pronto-jax solve missions/ocean_gyre.toml --N 300`` (the slow test at the end solves both
again); one solve of Example 1 (the session's shared fixture) is exported from a MissionResult.
"""
import datetime as dt
import json
import math
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from pronto_jax.app import cli
from pronto_jax.missions import export as ex
from pronto_jax.ocean.geo import Geo

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ORIGIN = (38.66, -9.33)
START = 1717228800.25  # 2024-06-01T08:00:00.25Z
START_NS = 1717228800_250000000


# -- an independent distance between polylines ---------------------------------------------------
def _densify(p, per_edge=8):
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    a, b = p[:-1], p[1:]
    pts = (a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]).reshape(-1, 2)
    return np.concatenate([pts, p[-1:]])


def _point_to_polyline(q, p):
    """Distance of every point q (M, 2) from the polyline p (K, 2): the minimum over all segments."""
    a, b = p[:-1], p[1:]
    d = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    out = np.empty(len(q))
    for lo in range(0, len(q), 512):
        w = q[lo:lo + 512, None, :] - a[None]  # (m, K-1, 2)
        s = np.clip(np.einsum("mkj,kj->mk", w, d) / L2, 0.0, 1.0)
        out[lo:lo + 512] = np.sqrt(np.min(np.sum((w - s[..., None] * d) ** 2, axis=-1), axis=1))
    return out


def hausdorff(plan_xy, wp_xy):
    """The largest distance from the plan's polyline to the way-points' and back (dense)."""
    if len(wp_xy) == 1:
        wp_xy = np.concatenate([wp_xy, wp_xy])
    return max(_point_to_polyline(_densify(plan_xy), wp_xy).max(), _point_to_polyline(_densify(wp_xy), plan_xy).max())


# -- plans ---------------------------------------------------------------------------------------
def _curves():
    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 1.0, 801)
    walk = np.cumsum(rng.normal(size=(600, 2)), axis=0)
    hairpin = np.stack([np.concatenate([np.linspace(0, 30, 200), np.linspace(30, 0, 200)]),
                        np.concatenate([np.zeros(200), np.full(200, 0.3)])], axis=1)  # doubles back 0.3 m apart
    still = np.concatenate([np.zeros((50, 2)), np.stack([np.linspace(0, 20, 200), np.sin(np.linspace(0, 6, 200))], 1)])
    return {
        "spiral": np.stack([(5 + 20 * s) * np.cos(12 * s), (5 + 20 * s) * np.sin(12 * s)], axis=1),
        "zigzag": np.stack([40 * s, 3 * np.abs((8 * s) % 2 - 1)], axis=1),
        "random walk": walk,
        "hairpin": hairpin,
        "at rest first": still,
        "loops": np.stack([30 * s + 3 * np.cos(20 * np.pi * s), 3 * np.sin(20 * np.pi * s)], axis=1),
    }


CURVES = _curves()


@pytest.fixture(scope="module")
def stored():
    """The two stored plans (module doc): {name: (t, xy (V, K, 2))}."""
    with np.load(os.path.join(HERE, "data", "export_plans.npz")) as d:
        return {k: (d[f"{k}_t"], d[f"{k}_xy"]) for k in ("example4", "ocean_gyre")}


def _gyre_origin():
    with open(os.path.join(ROOT, "missions", "ocean_gyre.toml"), "rb") as fh:
        return tuple(tomllib.load(fh)["geo"]["origin"])


def _plan_from_xy(t, xy, names, origin):
    x = np.zeros(xy.shape[:2] + (6,))
    x[..., :2] = xy
    return ex.Plan(t=t, x=x, u=np.zeros((xy.shape[0], len(t) - 1, 2)), names=names, origin=origin)


@pytest.fixture(scope="module")
def synthetic():
    """Two vehicles with every state moving (an arc turning through all headings, a wavy line),
    a geographic origin and a name that is no ROS name."""
    N = 240
    t = np.linspace(0.0, 120.0, N + 1)
    x = np.zeros((2, N + 1, 6))
    a = t / 120.0 * 2.2 * np.pi  # the first heads every way: psi from 0 past 2 pi
    x[0, :, 0], x[0, :, 1], x[0, :, 2] = 30 * np.sin(a), 30 * (1 - np.cos(a)), a
    x[1, :, 0], x[1, :, 1] = 0.5 * t, 10 + 2 * np.sin(t / 7)
    x[1, :, 2] = np.arctan2(2 / 7 * np.cos(t / 7), 0.5)
    x[:, :, 3] = 0.8 + 0.1 * np.sin(t / 9)
    x[:, :, 4] = 0.05 * np.cos(t / 5)
    x[:, :, 5] = 0.02 * np.sin(t / 11)
    u = np.stack([20 + 10 * np.sin(t[:-1] / 13), 25 + 5 * np.cos(t[:-1] / 17)], axis=-1)
    return ex.Plan(t=t, x=x, u=np.stack([u, u[:, ::-1]]), names=("medusa 1", "bravo"), origin=ORIGIN,
                   name="synthetic")


# -- the sampler -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CURVES))
@pytest.mark.parametrize("tol", [0.05, 0.5, 2.0])
def test_sampled_waypoints_stay_within_the_cross_track_bound(name, tol):
    xy = CURVES[name]
    idx = ex.sample_waypoints(xy, tol)
    assert idx[0] == 0 and idx[-1] == len(xy) - 1 and np.all(np.diff(idx) > 0)
    assert hausdorff(xy, xy[idx]) <= tol + 1e-9
    assert ex.cross_track_distance(xy, idx).max() <= tol + 1e-9
    if name != "random walk":  # a walk of 1 m steps keeps most points at 5 cm
        assert len(idx) < len(xy) // 2


def test_a_loose_bound_keeps_fewer_waypoints_and_a_straight_line_two():
    xy = CURVES["spiral"]
    counts = [len(ex.sample_waypoints(xy, tol)) for tol in (0.05, 0.5, 2.0)]
    assert counts[0] > counts[1] > counts[2]
    line = np.stack([np.linspace(0, 50, 300), np.linspace(0, -20, 300)], axis=1)
    assert list(ex.sample_waypoints(line, 0.01)) == [0, 299]


def test_spacing_and_turn_thresholds():
    xy = CURVES["spiral"]
    idx = ex.sample_waypoints(xy, 2.0, max_spacing=5.0, max_turn_deg=20.0)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    assert np.all(np.diff(arc[idx]) <= 5.0 + 1e-9)
    course = np.unwrap(np.arctan2(*np.diff(xy, axis=0).T[::-1]))
    for i, j in zip(idx[:-1], idx[1:]):  # the course over the edges i .. j-1
        assert np.sum(np.abs(np.diff(course[i:j]))) <= math.radians(20.0) + 1e-9
    assert hausdorff(xy, xy[idx]) <= 2.0 + 1e-9
    assert len(idx) > len(ex.sample_waypoints(xy, 2.0))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "x", True])
def test_bad_tolerance_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match="tolerance"):
        ex.sample_waypoints(CURVES["spiral"], bad)


@pytest.mark.parametrize("key", ["example4", "ocean_gyre"])
@pytest.mark.parametrize("tol", [0.5, 0.1])
def test_cross_track_bound_on_example4_and_the_gridded_current_mission(stored, key, tol):
    t, xy = stored[key]
    for i in range(xy.shape[0]):
        idx = ex.sample_waypoints(xy[i], tol)
        assert hausdorff(xy[i], xy[i][idx]) <= tol + 1e-9
        assert 2 <= len(idx) < xy.shape[1] // 2
        idx = ex.sample_waypoints(xy[i], tol, max_spacing=15.0, max_turn_deg=30.0)
        assert hausdorff(xy[i], xy[i][idx]) <= tol + 1e-9


# -- ROS 2 -------------------------------------------------------------------------------------
def _read_bag(path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    out = {}
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c, stamp, raw in reader.messages():
            out.setdefault(c.topic, []).append((stamp, ts.deserialize_cdr(raw, c.msgtype)))
    return types, out


def _ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _forward_enu(q):
    """The body's forward axis (1, 0, 0) rotated by the quaternion, in ENU (east, north)."""
    x, y, z, w = q.x, q.y, q.z, q.w
    return 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_read_back_by_rosbags(synthetic, tmp_path, storage):
    from pymap3d import geodetic2ned

    path = tmp_path / "bag"
    assert ex.export(synthetic, "ros2-bag", path, start_time=START, frame_id="world", storage=storage) == [str(path)]
    types, msgs = _read_bag(path)
    t = synthetic.t
    for i, v in enumerate(["medusa_1", "bravo"]):
        assert types[f"/{v}/plan/path"] == "nav_msgs/msg/Path"
        assert types[f"/{v}/plan/pose"] == "geometry_msgs/msg/PoseStamped"
        assert types[f"/{v}/plan/twist"] == "geometry_msgs/msg/TwistStamped"
        assert types[f"/{v}/plan/propellers"] == "std_msgs/msg/Float64MultiArray"
        assert types[f"/{v}/plan/fix"] == "sensor_msgs/msg/NavSatFix"
        x = synthetic.x[i]
        poses = msgs[f"/{v}/plan/pose"]
        assert len(poses) == len(t)
        stamps = np.array([s for s, _ in poses])
        assert np.array_equal(stamps, [_ns(m.header) for _, m in poses])
        assert np.max(np.abs((stamps - START_NS) * 1e-9 - t)) <= 1e-9
        assert all(m.header.frame_id == "world" for _, m in poses)
        pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
        np.testing.assert_allclose(pos, np.stack([x[:, 1], x[:, 0], 0 * t], axis=1), atol=1e-9)  # ENU: east, north
        fwd = np.array([_forward_enu(m.pose.orientation) for _, m in poses])
        np.testing.assert_allclose(fwd, np.stack([np.sin(x[:, 2]), np.cos(x[:, 2])], axis=1), atol=1e-9)
        q = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w]
                      for _, m in poses])
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
        (stamp, path_msg), = msgs[f"/{v}/plan/path"]
        assert stamp == START_NS and path_msg.header.frame_id == "world"
        assert [_ns(p.header) for p in path_msg.poses] == list(stamps)
        np.testing.assert_allclose([[p.pose.position.x, p.pose.position.y] for p in path_msg.poses], pos[:, :2], atol=0)
        tw = msgs[f"/{v}/plan/twist"]
        assert [s for s, _ in tw] == list(stamps) and tw[0][1].header.frame_id == f"{v}/base_link"
        lin = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.angular.z] for _, m in tw])
        np.testing.assert_allclose(lin, np.stack([x[:, 3], -x[:, 4], -x[:, 5]], axis=1), atol=1e-12)  # FLU body
        props = msgs[f"/{v}/plan/propellers"]
        assert [s for s, _ in props] == list(stamps[:-1])
        np.testing.assert_array_equal(np.array([m.data for _, m in props]), synthetic.u[i])
        fix = msgs[f"/{v}/plan/fix"]
        assert [s for s, _ in fix] == list(stamps)
        lat = np.array([m.latitude for _, m in fix])
        lon = np.array([m.longitude for _, m in fix])
        n, e, _ = geodetic2ned(lat, lon, 0.0, *ORIGIN, 0.0)
        np.testing.assert_allclose(np.stack([n, e], axis=1), x[:, :2], atol=1e-6)


def test_bag_replaces_an_earlier_bag_but_not_another_folder(synthetic, tmp_path):
    path = tmp_path / "bag"
    ex.write_ros2_bag(synthetic, path, start_time=0)
    ex.write_ros2_bag(synthetic, path, start_time=100)
    _, msgs = _read_bag(path)
    assert msgs["/bravo/plan/pose"][0][0] == 100 * 10**9
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an earlier export"):
        ex.write_ros2_bag(synthetic, other)
    assert (other / "keep.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["bag", "notes"]  # no temporary folder left


def test_export_of_a_mission_result(ex1_energy, tmp_path):
    res = ex1_energy
    name = res.mission.vehicles[0].name or "vehicle1"
    (path,) = ex.export(res, "ros2-bag", tmp_path / "bag", start_time="2024-06-01T08:00:00.25Z")
    _, msgs = _read_bag(path)
    poses = msgs[f"/{name}/plan/pose"]
    assert np.max(np.abs((np.array([s for s, _ in poses]) - START_NS) * 1e-9 - res.t)) <= 1e-9
    np.testing.assert_allclose([[m.pose.position.y, m.pose.position.x] for _, m in poses], res.x[0, :, :2], atol=1e-9)
    assert not any(k.endswith("/fix") for k in msgs)  # no [geo]: no NavSatFix
    with pytest.raises(ValueError, match=r"\[geo\]"):
        ex.export(res, "gpx", tmp_path / "p.gpx")
    import dataclasses

    placed = dataclasses.replace(res, mission=res.mission.replace(geo=Geo(origin=ORIGIN)))
    (gpx_path,) = ex.export(placed, "gpx", tmp_path / "p.gpx", start_time=START)
    import gpxpy

    with open(gpx_path) as fh:
        (track,) = gpxpy.parse(fh).tracks
    assert track.name == name and len(track.segments[0].points) == len(res.t)


# -- MAVLink, QGroundControl -------------------------------------------------------------------
def _local(lat, lon):
    from pymap3d import geodetic2ned

    n, e, _ = geodetic2ned(np.asarray(lat), np.asarray(lon), 0.0, *ORIGIN, 0.0)
    return np.stack([n, e], axis=1)


def _leg_speeds(t, xy, idx):  # written out again: the arc length of the grid between way-points over the time
    seg = np.hypot(*np.diff(xy, axis=0).T)
    return np.array([seg[i:j].sum() / (t[j] - t[i]) for i, j in zip(idx[:-1], idx[1:])])


@pytest.mark.parametrize("tol", [0.5, 0.2])
def test_mavlink_mission_read_back_by_pymavlink(synthetic, tmp_path, tol):
    from pymavlink import mavutil, mavwp

    mav = mavutil.mavlink
    files = ex.export(synthetic, "mavlink", tmp_path / "mav", tolerance=tol, max_spacing=40.0)
    assert [os.path.basename(f) for f in files] == ["medusa_1.waypoints", "bravo.waypoints"]
    for i, f in enumerate(files):
        with open(f) as fh:
            assert fh.readline() == "QGC WPL 110\n"
        loader = mavwp.MAVWPLoader()
        n = loader.load(f)
        items = [loader.wp(k) for k in range(n)]
        assert [w.seq for w in items] == list(range(n))
        home, rest = items[0], items[1:]
        assert home.command == mav.MAV_CMD_NAV_WAYPOINT and home.frame == mav.MAV_FRAME_GLOBAL and home.current == 1
        navs = [w for w in rest if w.command == mav.MAV_CMD_NAV_WAYPOINT]
        assert all(w.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT and w.z == 0 and w.autocontinue == 1 for w in navs)
        assert {w.command for w in rest} == {mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_DO_CHANGE_SPEED}
        # the way-points: the sampled ones, to the file's 6 decimals
        xy = synthetic.x[i, :, :2]
        idx = ex.sample_waypoints(xy, tol - ex.WPL_ROUNDING_M, max_spacing=40.0)
        lat, lon = Geo(origin=ORIGIN).to_latlon(xy[idx, 0], xy[idx, 1])
        got = np.array([[home.x, home.y]] + [[w.x, w.y] for w in navs])
        np.testing.assert_allclose(got, np.stack([lat, lon], axis=1), atol=5.1e-7, rtol=0)
        # read back and on the ground, they keep the bound (rounding included)
        assert hausdorff(xy, _local(got[:, 0], got[:, 1])) <= tol
        # each leg's speed set before it: the plan's speed over ground there
        speeds, speed, k = _leg_speeds(synthetic.t, xy, idx), None, 0
        for w in rest:
            if w.command == mav.MAV_CMD_DO_CHANGE_SPEED:
                assert (w.param1, w.param3) == (1, -1)
                speed = w.param2
            else:
                assert speed == pytest.approx(speeds[k], abs=max(ex.SPEED_STEP, 1e-6))
                k += 1
        assert k == len(idx) - 1


def test_qgc_plan_has_the_structure_qgroundcontrol_writes(synthetic, tmp_path):
    files = ex.export(synthetic, "qgc-plan", tmp_path / "qgc")
    wpl = ex.export(synthetic, "mavlink", tmp_path / "mav")
    assert [os.path.basename(f) for f in files] == ["medusa_1.plan", "bravo.plan"]
    from pymavlink import mavwp

    for f, w in zip(files, wpl):
        with open(f) as fh:
            plan = json.load(fh)
        assert set(plan) == {"fileType", "geoFence", "groundStation", "mission", "rallyPoints", "version"}
        assert plan["fileType"] == "Plan" and plan["version"] == 1 and plan["groundStation"] == "QGroundControl"
        assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
        assert plan["rallyPoints"] == {"points": [], "version": 2}
        m = plan["mission"]
        assert {"version", "items", "plannedHomePosition", "cruiseSpeed", "hoverSpeed", "firmwareType",
                "vehicleType", "globalPlanAltitudeMode"} <= set(m)
        assert m["version"] == 2 and m["firmwareType"] == 3 and m["vehicleType"] == 11  # ArduPilot, surface boat
        assert len(m["plannedHomePosition"]) == 3 and all(isinstance(v, (int, float)) for v in m["plannedHomePosition"])
        assert m["cruiseSpeed"] > 0
        items = m["items"]
        assert items and [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
        for it in items:
            assert it["type"] == "SimpleItem" and it["autoContinue"] is True
            assert isinstance(it["command"], int) and isinstance(it["frame"], int) and len(it["params"]) == 7
            if it["command"] == 16:
                assert it["frame"] == 3 and {"AMSLAltAboveTerrain", "Altitude", "AltitudeMode"} <= set(it)
        # the same mission as the WPL file
        loader = mavwp.MAVWPLoader()
        loader.load(w)
        wps = [loader.wp(k) for k in range(loader.count())]
        np.testing.assert_allclose(m["plannedHomePosition"][:2], [wps[0].x, wps[0].y], atol=5.1e-7)
        assert [it["command"] for it in items] == [p.command for p in wps[1:]]
        nav = np.array([it["params"][4:6] for it in items if it["command"] == 16])
        np.testing.assert_allclose(nav, [[p.x, p.y] for p in wps[1:] if p.command == 16], atol=5.1e-7)


def test_gpx_read_back_by_gpxpy(synthetic, tmp_path):
    import gpxpy

    (path,) = ex.export(synthetic, "gpx", tmp_path / "plan.gpx", start_time=START)
    with open(path) as fh:
        gpx = gpxpy.parse(fh)
    assert [tr.name for tr in gpx.tracks] == ["medusa 1", "bravo"]
    t0 = dt.datetime(2024, 6, 1, 8, 0, 0, 250000, tzinfo=dt.timezone.utc)
    for i, tr in enumerate(gpx.tracks):
        (seg,) = tr.segments
        assert len(seg.points) == len(synthetic.t)
        got = np.array([[p.latitude, p.longitude] for p in seg.points])
        np.testing.assert_allclose(_local(got[:, 0], got[:, 1]), synthetic.x[i, :, :2], atol=1e-6)
        times = np.array([(p.time - t0).total_seconds() for p in seg.points])
        assert np.max(np.abs(times - synthetic.t)) <= 1e-6  # GPX times to the microsecond


def test_mavlink_export_of_the_gridded_current_plan(stored, tmp_path):
    from pymavlink import mavwp

    t, xy = stored["ocean_gyre"]
    assert _gyre_origin() == ORIGIN  # the plan's own [geo] origin
    files = ex.export(_plan_from_xy(t, xy, ("alpha", "bravo"), ORIGIN), "mavlink", tmp_path)
    for i, f in enumerate(files):
        loader = mavwp.MAVWPLoader()
        loader.load(f)
        got = np.array([[w.x, w.y] for w in (loader.wp(k) for k in range(loader.count())) if w.command == 16])
        assert hausdorff(xy[i], _local(got[:, 0], got[:, 1])) <= 0.5


# -- plan folders and the command line ---------------------------------------------------------
def _plan_folder(folder, plan, *, geo):
    folder.mkdir()
    np.savez(folder / "trajectory.npz", t=plan.t, x=plan.x, u=plan.u, vehicles=np.array(plan.names))
    summary = {"mission": plan.name, "vehicles": [{"name": n} for n in plan.names]}
    if geo:
        summary["geo_origin"] = list(plan.origin)
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_load_plan_reads_a_plan_folder(synthetic, tmp_path):
    p = ex.load_plan(_plan_folder(tmp_path / "p", synthetic, geo=True))
    assert p.names == synthetic.names and p.origin == ORIGIN and p.name == "synthetic"
    np.testing.assert_array_equal(p.x, synthetic.x)
    with pytest.raises(ValueError, match="trajectory.npz"):
        ex.load_plan(tmp_path)


def test_cli_export_writes_the_default_paths(synthetic, tmp_path, cli_main):
    folder = _plan_folder(tmp_path / "p", synthetic, geo=True)
    for to, where in (("ros2-bag", "bag"), ("mavlink", "mavlink"), ("qgc-plan", "qgc"), ("gpx", "trajectory.gpx")):
        rc, out, err = cli_main("export", folder, "--to", to, "--start-time", "1717228800.25")
        assert rc == 0, err
        assert os.path.exists(folder / where) and str(folder / where) in out
    _, msgs = _read_bag(folder / "bag")
    assert msgs["/bravo/plan/pose"][0][0] == START_NS
    rc, out, err = cli_main("export", folder, "--to", "gpx", "--out", tmp_path / "x.gpx", "--quiet")
    assert rc == 0 and out == "" and (tmp_path / "x.gpx").exists()
    assert cli.EXPORT_FORMATS == ex.FORMATS


def _one_line_error(args, cwd):
    r = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", *map(str, args)], cwd=cwd, capture_output=True,
                       text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    return r.returncode, lines


@pytest.mark.parametrize("to", ["mavlink", "gpx", "qgc-plan"])
def test_export_without_geo_exits_2_naming_geo(synthetic, tmp_path, to):
    folder = _plan_folder(tmp_path / "p", synthetic, geo=False)
    rc, lines = _one_line_error(["export", folder, "--to", to], tmp_path)
    assert rc == 2 and len(lines) == 1 and "[geo]" in lines[0], lines
    assert sorted(os.listdir(folder)) == ["summary.json", "trajectory.npz"]  # nothing written


def test_solve_export_without_geo_is_refused_before_solving(tmp_path):
    rc, lines = _one_line_error(["solve", "example1", "--export", "gpx", "--out", tmp_path / "o"], tmp_path)
    assert rc == 2 and len(lines) == 1 and "[geo]" in lines[0] and "--export gpx" in lines[0], lines
    assert not (tmp_path / "o").exists()


def test_solve_export_writes_the_bag_beside_the_plan(ex1_energy, tmp_path, cli_main):
    """``solve --export`` end to end, in this process (ex1_energy: the same programs, compiled once)."""
    rc, out, err = cli_main("solve", "example1", "--objective", "energy", "--T", "33", "--export", "ros2-bag",
                            "--out", tmp_path / "o", "--quiet", "--dpi", "40")
    assert rc == 0, err
    with open(tmp_path / "o" / "summary.json") as fh:
        assert "bag" in json.load(fh)["files"]
    plan = ex.load_plan(tmp_path / "o")
    _, msgs = _read_bag(tmp_path / "o" / "bag")
    (topic,) = [k for k in msgs if k.endswith("/plan/pose")]
    np.testing.assert_allclose([[m.pose.position.y, m.pose.position.x] for _, m in msgs[topic]],
                               plan.x[0, :, :2], atol=1e-9)
    assert np.max(np.abs(np.array([s for s, _ in msgs[topic]]) * 1e-9 - plan.t)) <= 1e-9


@pytest.mark.slow
def test_fresh_plans_of_example4_and_the_gridded_current_mission_keep_the_bound(tmp_path):
    """Solve both missions again (as the stored plans were made) and export their way-points."""
    from pymavlink import mavwp

    for args, name in ((["example4", "--objective", "energy", "--N", "200"], "ex4"),
                       ([os.path.join(ROOT, "missions", "ocean_gyre.toml"), "--N", "300", "--export", "mavlink"],
                        "gyre")):
        r = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", "solve", *args, "--out", tmp_path / name,
                            "--quiet", "--dpi", "40"], capture_output=True, text=True, timeout=900)
        assert r.returncode in (0, 1), r.stderr
        plan = ex.load_plan(tmp_path / name)
        for i in range(plan.n_vehicles):
            xy = plan.x[i, :, :2]
            assert hausdorff(xy, xy[ex.sample_waypoints(xy, 0.5)]) <= 0.5 + 1e-9
            if name == "gyre":
                loader = mavwp.MAVWPLoader()
                loader.load(os.path.join(tmp_path, name, "mavlink", f"{plan.names[i]}.waypoints"))
                got = np.array([[w.x, w.y] for w in (loader.wp(k) for k in range(loader.count()))
                                if w.command == 16])
                assert hausdorff(xy, _local(got[:, 0], got[:, 1])) <= 0.5
