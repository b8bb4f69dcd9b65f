"""Re-planning by the real-time iteration (``pronto-jax replan --rti``, ``replan(..., rti=True)``):
its settings, the loop on a small mission (fast), the CLI, the comparison figure, and the
README's two re-planning examples flown with it (slow): the goal within 0.5 m (and 10°) in the
diffrax simulation of the truth, every constraint held (recomputed here from the executed
path), the re-plan made from scratch when an obstacle appears reported."""
import json
import math
import os

import numpy as np
import pytest

from pronto_jax.app import replan
from pronto_jax.app.cli import main
from pronto_jax.missions.file import loads_mission
from pronto_jax.missions.plan import HEADING_TOL_DEG, POSITION_TOL_M

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HORIZON = 20

SMALL_TOML = """
[mission]
name = "small"
objective = "energy"
T = 12.0
N = 20

[current]
kind = "uniform"
velocity = [0.1, 0.05]

[[vehicles]]
start = [0.0, 0.0, 0.0]
goal = [10.0, 1.0, 0.0]
"""
# the truth: another current, and an obstacle on the way that appears at t = 4 s
TRUTH_TOML = SMALL_TOML.replace('name = "small"', 'name = "small_truth"').replace(
    "velocity = [0.1, 0.05]", "velocity = [0.0, -0.1]") + """
[[obstacles]]
center = [7.0, 0.9]
radius = 0.5
safety = 0.3
appear_at = 4.0
"""


@pytest.fixture(scope="module")
def small():
    m, truth = loads_mission(SMALL_TOML), loads_mission(TRUTH_TOML)
    return m, truth, replan.replan(m, truth, horizon=HORIZON, period=1.0, rti=True)


def test_settings_are_checked():
    m = loads_mission(SMALL_TOML)
    with pytest.raises(ValueError, match="rti"):
        replan.ReplanSettings(rti="yes")
    with pytest.raises(ValueError, match="rti_stage"):
        replan.ReplanSettings(rti_stage=1.5)
    with pytest.raises(ValueError, match="rti_stage: expected a barrier stage"):
        replan.replan(m, horizon=HORIZON, period=1.0, rti=True, rti_stage=9)


def test_small_mission_rti_loop(small):
    """Every warm re-plan a real-time iteration, its two phases timed; the obstacle's appearance
    a re-plan from scratch; the goal reached around it in the truth."""
    m, truth, res = small
    s = res.summary()
    kinds = [p.kind for p in res.plans]
    assert kinds[0] == "initial" and kinds.count("fresh") == 1
    assert [p.t0 for p in res.plans if p.kind == "fresh"] == [4.0]
    assert set(kinds[1:]) == {"rti", "fresh"} and s["rejected_replans"] == 0
    assert s["rti"] is True and s["rti_steps"] == kinds.count("rti") == s["replans"] - 1
    for p in res.plans:
        if p.kind == "rti":
            assert p.iterations == 1 and p.prepare_seconds > 0 and p.feedback_seconds > 0
            assert p.seconds == pytest.approx(p.prepare_seconds + p.feedback_seconds)
            assert np.all(np.isfinite(p.x)) and p.accepted
    assert s["reached"] and s["constraints_held"], s
    # the constraints recomputed from the executed flight: the obstacle after it appeared
    ex = res.executed
    after = ex.t >= 4.0
    d = np.hypot(ex.x[0, after, 0] - 7.0, ex.x[0, after, 1] - 0.9)
    assert d.min() >= 0.8
    assert ex.u.min() >= 1.0 - 1e-9 and ex.u.max() <= 75.0 + 1e-9


def test_cli_replan_rti(tmp_path, capsys):
    plan, truth = tmp_path / "small.toml", tmp_path / "truth.toml"
    plan.write_text(SMALL_TOML)
    truth.write_text(TRUTH_TOML)  # the fixture's: its compiled programs shared
    out, js = tmp_path / "out", tmp_path / "s.json"
    rc = main(["replan", str(plan), "--truth", str(truth), "--horizon", str(HORIZON), "--period", "1.0", "--rti",
               "--out", str(out), "--json", str(js)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "one real-time iteration" in text and "real-time iterations: preparation median" in text
    s = json.loads(js.read_text())
    assert s["rti"] is True and s["rti_steps"] == s["replans"] - 1 == 9 and s["fresh_replans"] == 1
    assert s["reached"] is True and s["constraints_held"] is True
    for key in ("replan_prepare_median_s", "replan_feedback_median_s", "replan_feedback_worst_s"):
        assert s[key] > 0
    rows = (out / "replans.csv").read_text().splitlines()
    assert [r.split(",")[1] for r in rows[1:]] == ["initial"] + ["rti"] * 3 + ["fresh"] + ["rti"] * 6


@pytest.mark.slow  # the default suite's cold compile time; CI runs it
def test_compare_figure(small):
    from pronto_jax.app import plot

    m, truth, res = small
    fig = plot.replan_compare({"RTI": res, "again": res})
    assert len(fig.axes) == 3
    times = [c for c in fig.axes[2].collections if c.get_gid() == "times"]
    rti = [p for p in res.plans[1:] if p.kind != "fresh"]
    np.testing.assert_allclose(times[0].get_offsets()[:, 1], [1e3 * p.seconds for p in rti])
    with pytest.raises(ValueError, match="results"):
        plot.replan_compare({})


# -- the README's re-planning examples, flown with the real-time iteration -----------------------
@pytest.mark.slow
def test_example2_half_current_rti():
    from pronto_jax.app import examples
    from pronto_jax.missions.file import load_mission

    truth = load_mission(os.path.join(ROOT, "missions", "example2_truth.toml"))
    res = replan.replan(examples.example2(), truth, rti=True)
    s = res.summary()
    assert s["replans"] == 66 and s["rti_steps"] == 66 and s["rejected_replans"] == 0
    assert s["reached"] and s["constraints_held"]
    assert s["terminal_position_error_m"] <= POSITION_TOL_M and s["terminal_heading_error_deg"] <= HEADING_TOL_DEG
    p = res.executed.x[0, :, :2]
    assert np.min(np.hypot(p[:, 0] - 20.0, p[:, 1] - 2.5)) >= 1.5  # radius 1 + safety 0.5
    assert 1.0 - 1e-9 <= s["rps_min"] and s["rps_max"] <= 75.0 + 1e-9
    assert s["open_loop_terminal_position_error_m"] > 2 * POSITION_TOL_M


@pytest.mark.slow
def test_two_vehicles_obstacle_appears_halfway_rti():
    from pronto_jax.missions.file import load_mission

    plan = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles.toml"))
    truth = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles_truth.toml"))
    res = replan.replan(plan, truth, rti=True)
    s = res.summary()
    assert s["reached"] and s["constraints_held"]
    assert s["terminal_position_error_m"] <= POSITION_TOL_M
    assert s["fresh_replans"] == 1 and [p.t0 for p in res.plans if p.kind == "fresh"] == [20.0]
    assert s["fresh_replan_routes"] and s["fresh_replan_routes"][0]  # the class it chose, reported
    assert s["rti_steps"] >= s["replans"] - 2
    ex = res.executed.x
    assert np.min(np.hypot(*(ex[0, :, :2] - ex[1, :, :2]).T)) >= 3.0
    after = res.executed.t >= 20.0
    for i in range(2):
        assert np.min(np.hypot(ex[i, after, 0] - 27.5, ex[i, after, 1] - 9.0)) >= 1.5


FORMATION_TOML = """
[mission]
name = "formation_two_vehicles"
objective = "energy"
T = 60.0
N = 300

[current]
kind = "uniform"
velocity = [0.1, -0.05]

[[vehicles]]
name = "leader"
start = [0.0, 0.0, 0.0]
goal = [60.0, 20.0, "pi/2"]

[[vehicles]]
name = "wingman"
start = [-5.0, 6.0, 0.0]
goal = [54.0, 15.0, "pi/2"]   # its formation place at the leader's goal

[[obstacles]]
center = [18.0, -5.0]
radius = 1.5
safety = 0.5

[[obstacles]]
center = [48.0, 4.0]
radius = 1.5
safety = 0.5

[safety]
vehicle_distance = 3.0

[formation]
leader = 1
offsets = [[0.0, 0.0], [-5.0, 6.0]]
weight = 0.05

[tuning]
terminal_position = 200.0
"""


@pytest.mark.slow
def test_formation_rti():
    """A formation of two (the wingman's place in the leader's frame a running cost) re-planned by
    the real-time iteration in a truth with another current: both goals reached, the obstacles
    and the vehicle distance held."""
    m = loads_mission(FORMATION_TOML)
    truth = loads_mission(FORMATION_TOML.replace("velocity = [0.1, -0.05]", "velocity = [0.0, -0.15]"))
    res = replan.replan(m, truth, rti=True)
    s = res.summary()
    assert s["rti_steps"] == s["replans"] and s["rejected_replans"] == 0
    assert s["reached"] and s["constraints_held"]
    assert s["open_loop_terminal_position_error_m"] > 2 * POSITION_TOL_M
    ex = res.executed.x
    assert np.min(np.hypot(*(ex[0, :, :2] - ex[1, :, :2]).T)) >= 3.0
    for c in ((18.0, -5.0), (48.0, 4.0)):
        assert np.min(np.hypot(ex[:, :, 0] - c[0], ex[:, :, 1] - c[1])) >= 2.0
