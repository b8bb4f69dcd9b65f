"""Re-planning starts from the solve command's plan (issue 34): the first plan of
pronto_jax.app.replan is pronto_jax.missions.solve_mission's (the multi-start, the mission's N), and
a re-plan made from scratch when an obstacle appears runs a small multi-start of its own.

The pieces run in the default suite; the flown scenarios (Example 2 in its half current, the
two-vehicle crossing with an obstacle that appears) compile the multi-start, the re-plan and the
truth flight, and are marked slow."""
import json
import os

import numpy as np
import pytest

from pronto_jax.app import examples, replan
from pronto_jax.app.cli import main
from pronto_jax.missions import multistart, solve_mission
from pronto_jax.missions.file import load_mission
from pronto_jax.missions.plan import POSITION_TOL_M

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _mission_file(name):
    return os.path.join(ROOT, "missions", name)


# -- pieces (no compiles) ------------------------------------------------------------------------
def test_onto_interpolates_a_plan_onto_fewer_steps():
    """The first plan (the mission's N) seeds the re-plans on ``horizon`` steps of its own span."""
    rng = np.random.default_rng(1)
    M, N = 10, 5
    x, u = rng.normal(size=(M + 1, 3)), rng.normal(size=(M, 2))
    xs, us = replan._onto(x, u, N)
    assert xs.shape == (N + 1, 3) and us.shape == (N, 2)
    np.testing.assert_allclose(xs, x[::2], rtol=0, atol=1e-15)  # grid points of the finer plan
    a, b = np.linspace(0, 1, M + 1), np.linspace(0, 1, N + 1)
    for j in range(2):
        np.testing.assert_allclose(us[:, j], np.interp(b[:-1], a[:-1], u[:, j]), rtol=0, atol=1e-15)
    same = replan._onto(x, u, M)
    assert same[0] is x and same[1] is u


@pytest.mark.parametrize("sign, where", [(+1, "above"), (-1, "below")])
def test_sides_name_the_class_a_plan_takes(sign, where):
    """Example 2's one decision (its obstacle), read off a path as the multi-start reads it."""
    m = examples.example2()
    decs = multistart.decisions(m)
    assert len(decs) == 1
    s = np.linspace(0.0, 1.0, 41)
    x = np.zeros((s.size, 6))
    x[:, 0], x[:, 1], x[:, 2] = 40.0 * (1.0 - s), sign * 4.0 * np.sin(np.pi * s), np.pi
    x0 = x[0]
    sides = replan._sides(m, decs, x, x0)
    assert multistart.class_words(m, decs, list(sides), x0=x0) == f"obstacle 1 {where}"


def test_starts_settings_are_checked(tmp_path, capsys):
    m = examples.example2()
    for kw, name in ((dict(starts=0), "starts"), (dict(starts=2.5), "starts"), (dict(fresh_starts=0), "fresh_starts"),
                     (dict(fresh_starts=True), "fresh_starts")):
        with pytest.raises(ValueError, match=name):
            replan.replan(m, **kw)
    assert replan.ReplanSettings().starts is None and replan.ReplanSettings().fresh_starts == 4
    truth = _mission_file("example2_truth.toml")
    for flag, needle in (("--starts", "--starts"), ("--fresh-starts", "--fresh-starts")):
        rc = main(["replan", "example2", "--truth", truth, flag, "0", "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


# -- Example 2 in its half current ---------------------------------------------------------------
@pytest.fixture(scope="module")
def example2_flown():
    truth = load_mission(_mission_file("example2_truth.toml"))
    return replan.replan(examples.example2(), truth)


@pytest.mark.slow  # the multi-start at N = 500, the re-plan and two truth flights compile (about a minute)
def test_example2_first_plan_is_the_solve_commands(example2_flown):
    """The first plan is the plan ``pronto-jax solve example2`` returns: above the obstacle (the
    cheaper class), the same energy; the flight in the truth reaches the goal."""
    res = example2_flown
    ref = solve_mission(examples.example2())  # the solve command's path (its programs are compiled by now)
    assert ref.valid and multistart.chosen_route(ref) == "obstacle 1 above"
    # the executed flight passes above the obstacle (the class of the solve command's plan) and reaches the goal
    ex = res.executed.x[0]
    near = np.abs(ex[:, 0] - 20.0) < 1.5
    assert np.all(ex[near, 1] > 2.5 + 1.0)  # over the obstacle, at the top of its safety circle
    assert np.min(np.hypot(ex[:, 0] - 20.0, ex[:, 1] - 2.5)) >= 1.5
    first = res.plans[0]
    assert first.kind == "initial" and first.x.shape == ref.x.shape == (1, 501, 6)
    np.testing.assert_allclose(first.x, ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.u, ref.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.t, ref.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(first.solution[2]), np.asarray(ref.solution.K), rtol=0, atol=1e-9)
    s = res.summary()
    assert s["terminal_position_error_m"] <= POSITION_TOL_M and s["reached"] and s["constraints_held"]
    assert s["first_plan_energy_wh"] == pytest.approx(float(np.sum(ref.energy_wh)), rel=0, abs=1e-9)
    assert s["first_plan_class"] == first.route == "obstacle 1 above"
    assert s["first_plan_valid"] and s["first_plan_N"] == 500 and s["first_plan_starts"] == len(ref.candidates)
    # the re-plans: warm-started on the horizon's 100 steps, none from scratch, no class chosen anew
    assert s["replans"] == 66 and s["fresh_replans"] == 0
    assert all(p.kind == "replan" and p.route == "" and p.x.shape == (1, 101, 6) for p in res.plans[1:])
    assert all(p.iterations <= 5 for p in res.plans[1:])


@pytest.mark.slow  # needs the module's Example 2 flight
def test_cli_replan_example2_reports_the_first_plan(example2_flown, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["replan", "example2", "--truth", _mission_file("example2_truth.toml"), "--out", str(out)])
    said = capsys.readouterr().out
    assert rc == 0
    assert "first plan: converged" in said and "(obstacle 1 above)" in said
    s = json.loads((out / "summary.json").read_text())
    want = example2_flown.summary()
    assert s["first_plan_energy_wh"] == want["first_plan_energy_wh"] and s["first_plan_class"] == "obstacle 1 above"
    assert [c["route"] for c in s["first_plan_candidates"] if c["chosen"]] == ["obstacle 1 above"]
    assert s["starts"] is None and s["fresh_starts"] == 4
    rows = (out / "replans.csv").read_text().splitlines()
    assert rows[0] == "t_s,kind,status,iterations,wall_s,cpu_s,accepted,route"
    assert rows[1].startswith("0.0,initial,") and rows[1].endswith(",obstacle 1 above")
    assert len(rows) == 68 and all(r.endswith(",") for r in rows[2:])  # the warm re-plans keep the class


# -- two vehicles, an obstacle that appears ------------------------------------------------------
@pytest.mark.slow  # two vehicles: the multi-start, the re-plans and the truth flights compile (minutes)
def test_crossing_with_an_appearing_obstacle_reaches_both_goals():
    plan = load_mission(_mission_file("crossing_two_vehicles.toml"))
    truth = load_mission(_mission_file("crossing_two_vehicles_truth.toml"))
    res = replan.replan(plan, truth)
    s = res.summary()
    assert s["reached"] and s["constraints_held"], s
    assert all(v["terminal_position_error_m"] <= POSITION_TOL_M for v in s["vehicles"])
    ref = solve_mission(plan)
    assert s["first_plan_energy_wh"] == pytest.approx(float(np.sum(ref.energy_wh)), rel=0, abs=1e-9)
    assert s["first_plan_class"] == (multistart.chosen_route(ref) or None)
    # the obstacle appears at t = 20 s: that re-plan is made from scratch, a multi-start that names its class
    fresh = [p for p in res.plans if p.kind == "fresh"]
    assert [p.t0 for p in fresh] == [20.0] and fresh[0].accepted
    assert "obstacle 1" in fresh[0].route and s["fresh_replan_routes"] == [fresh[0].route]
    ex = res.executed.x
    assert np.min(np.hypot(*(ex[0, :, :2] - ex[1, :, :2]).T)) >= 3.0
    after = res.executed.t >= 20.0
    for i in range(2):
        assert np.min(np.hypot(ex[i, after, 0] - 27.5, ex[i, after, 1] - 9.0)) >= 1.5
