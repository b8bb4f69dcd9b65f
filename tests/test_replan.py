"""Re-planning in the loop (pronto_jax.app.replan): the shifted warm start, the truth flight, the
loop on a small mission, appear_at in mission files, the CLI; the issue's two scenarios (slow)."""
import json
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.app import examples, replan
from pronto_jax.core.barrier import barrier, hockey_stick
from pronto_jax.app.cli import main
from pronto_jax.ocean.currents import Current
from pronto_jax.missions import build
from pronto_jax.missions.file import MissionFileError, loads_mission, mission_to_toml
from pronto_jax.missions.plan import HEADING_TOL_DEG, POSITION_TOL_M
from pronto_jax.missions.spec import Mission, Obstacle, Vehicle
from pronto_jax.core.verify import resimulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HORIZON = 20

SMALL_TOML = """
[mission]
name = "small"
objective = "energy"
T = 12.0
N = 50

[current]
kind = "uniform"
velocity = [0.1, 0.05]

[[vehicles]]
start = [0.0, 0.0, 0.0]
goal = [10.0, 1.0, 0.0]
"""


def small_mission(**changes):
    return loads_mission(SMALL_TOML).replace(**changes)


@pytest.fixture(scope="module")
def same_truth():
    """The small mission flown in itself (truth = forecast); on HORIZON steps, so that the first
    plan (the solve command's, on the mission's N) has the re-plans' grid."""
    return replan.replan(small_mission(N=HORIZON), horizon=HORIZON, period=1.0, min_remaining=2.0)


# -- pieces ----------------------------------------------------------------------------------------
def test_shift_plan_matches_numpy_interp():
    rng = np.random.default_rng(0)
    N, n, m = 10, 3, 2
    x, u = rng.normal(size=(N + 1, n)), rng.normal(size=(N, m))
    t0_old, T_old, t0_new, T_new = 1.0, 8.0, 2.5, 6.5
    xs, us = replan.shift_plan(jnp.asarray(x), jnp.asarray(u), t0_old, T_old, t0_new, T_new)
    t_old = t0_old + T_old * np.arange(N + 1) / N
    t_new = t0_new + T_new * np.arange(N + 1) / N
    for j in range(n):
        np.testing.assert_allclose(xs[:, j], np.interp(t_new, t_old, x[:, j]), rtol=0, atol=1e-14)
    for j in range(m):
        np.testing.assert_allclose(us[:, j], np.interp(t_new[:-1], t_old[:-1], u[:, j]), rtol=0, atol=1e-14)
    # the same grid gives the plan back
    xs, us = replan.shift_plan(jnp.asarray(x), jnp.asarray(u), 1.0, 8.0, 1.0, 8.0)
    np.testing.assert_allclose(xs, x, atol=1e-14)
    np.testing.assert_allclose(us, u, atol=1e-14)


def test_parked_obstacle_costs_nothing():
    """An obstacle the planner does not know yet sits at PARKED: its hockey-stick barrier is 0."""
    m = small_mission(obstacles=(Obstacle((5.0, 3.0), 1.0, 0.5),))
    p = build.mission_params(m)
    ob = np.asarray(p["obstacles"]).copy()
    ob[:, :2] = replan.PARKED
    p["obstacles"] = jnp.asarray(ob)
    c = build.functions(build.structure_of(m))[3]
    x = jnp.asarray(build.initial_state(m))
    z = c(x, jnp.array([30.0, 30.0]), 0.0, p)[-1]  # the obstacle row comes after the two propellers
    assert float(z) > 1e10
    for delta in (0.5, 1e-4):
        assert float(barrier(hockey_stick(z), delta)) == 0.0


def test_settings_and_inputs_are_checked():
    m = small_mission()
    for kw, name in ((dict(period=0.0), "period"), (dict(period=math.nan), "period"),
                     (dict(horizon=1), "horizon"), (dict(horizon=2.5), "horizon"), (dict(max_iter=0), "max_iter"),
                     (dict(min_remaining=-1.0), "min_remaining"), (dict(min_remaining=12.0), "min_remaining"),
                     (dict(samples=1), "samples"), (dict(learn_current="yes"), "learn_current")):
        with pytest.raises(ValueError, match=name):
            replan.replan(m, **kw)
    with pytest.raises(ValueError, match="truth"):
        replan.replan(m, "truth.toml")
    with pytest.raises(ValueError, match="truth: vehicle 1 goal"):
        replan.replan(m, m.replace(vehicles=(Vehicle((0.0, 0.0, 0.0), (10.0, 2.0, 0.0)),)))
    with pytest.raises(ValueError, match="truth: expected the mission's 1 vehicle"):
        two = m.replace(vehicles=m.vehicles + (Vehicle((0.0, 5.0, 0.0), (10.0, 6.0, 0.0)),))
        replan.replan(m, two)
    with pytest.raises(ValueError, match="fixed final time"):
        replan.replan(m.replace(objective="time", T_bounds=(8.0, 20.0)))


def test_appear_at_in_mission_files():
    text = SMALL_TOML + "\n[[obstacles]]\ncenter = [5.0, 3.0]\nradius = 1.0\nappear_at = 4.5\n"
    m = loads_mission(text)
    assert m.obstacles[0].appear_at == 4.5
    again = loads_mission(mission_to_toml(m))
    assert again.obstacles == m.obstacles
    assert loads_mission(SMALL_TOML + "\n[[obstacles]]\ncenter = [5.0, 3.0]\nradius = 1.0\n"
                         ).obstacles[0].appear_at is None
    for bad in ("-1.0", '"soon"', "nan", "true"):
        with pytest.raises(MissionFileError, match=r"obstacles\[1\]\.appear_at"):
            loads_mission(text.replace("appear_at = 4.5", f"appear_at = {bad}"))
    with pytest.raises(ValueError, match="obstacle appear_at"):
        Obstacle((5.0, 3.0), 1.0, appear_at=-2.0)


def test_truth_files_match_their_missions():
    from pronto_jax.missions.file import load_mission

    ex2, truth = examples.example2(), load_mission(os.path.join(ROOT, "missions", "example2_truth.toml"))
    assert truth.current.kind == "shear_tanh" and float(truth.current.params) == 0.5 * float(ex2.current.params)
    assert truth.obstacles == ex2.obstacles and truth.vehicles[0].goal == ex2.vehicles[0].goal
    plan = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles.toml"))
    truth = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles_truth.toml"))
    assert [v.goal for v in plan.vehicles] == [v.goal for v in truth.vehicles] and not plan.obstacles
    assert [o.appear_at for o in truth.obstacles] == [0.5 * plan.T]


# -- the loop on a small mission -----------------------------------------------------------------
@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_truth_flight_matches_resimulate(same_truth):
    """The open-loop flight (the first plan under its law, in pieces, with the energy integrated)
    agrees with verify.resimulate of the same plan, an independent integration."""
    res = same_truth
    m = small_mission(N=HORIZON)
    first = res.plans[0]
    prob = build.build_problem(m, m.T)
    sol = type("Plan", (), {})()
    sol.x, sol.u, sol.K = first.solution
    lo = jnp.full((2,), m.vehicles[0].params.n_min)
    hi = jnp.full((2,), m.vehicles[0].params.n_max)
    rs = resimulate(prob, sol, samples_per_step=1, input_bounds=(lo, hi), reference="hermite", rtol=1e-10,
                    atol=1e-10)
    assert bool(rs.ok) and res.open_loop.ok
    np.testing.assert_allclose(res.open_loop.x[0, -1], np.asarray(rs.x[-1]), atol=1e-6)
    # energy: the integral of the power of the law's inputs (trapezoid on the resimulation's grid)
    from pronto_jax.vehicles import medusa
    rs4 = resimulate(prob, sol, samples_per_step=40, input_bounds=(lo, hi), reference="hermite")
    P = np.array([float(medusa.power(u, m.vehicles[0].params)) for u in np.asarray(rs4.u)])
    E = np.trapezoid(P, np.asarray(rs4.t)) / 3600.0
    assert res.open_loop.energy_wh[0] == pytest.approx(E, rel=2e-3)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_flown_in_itself(same_truth):
    """Truth = forecast: nothing to correct; re-planning keeps the plan, reaches the goal, and
    learns no current error."""
    res, s = same_truth, same_truth.summary()
    assert s["replans"] == 10  # t = 1 … 10 s; none with less than 2 s left (T = 12 s)
    assert [p.t0 for p in res.plans] == [float(k) for k in range(11)]
    assert s["reached"] and s["constraints_held"] and s["simulation_ok"]
    assert s["terminal_position_error_m"] < 0.05 and s["open_loop_terminal_position_error_m"] < 0.05
    np.testing.assert_allclose(res.executed.x[:, -1], res.open_loop.x[:, -1], atol=0.05)
    assert max(np.abs(p.current_bias).max() for p in res.plans) < 1e-6
    assert s["energy_wh"] == pytest.approx(s["open_loop_energy_wh"], rel=0.02)
    # every plan ends at T, on a grid of HORIZON steps over the remaining time
    for p in res.plans:
        assert p.t[0] == pytest.approx(p.t0) and p.t[-1] == pytest.approx(12.0) and p.x.shape == (1, HORIZON + 1, 6)
        np.testing.assert_allclose(p.x[:, 0], res.executed.x[:, np.argmin(np.abs(res.executed.t - p.t0))], atol=1e-9)
    assert res.executed.t[0] == 0.0 and res.executed.t[-1] == pytest.approx(12.0)
    assert np.all(np.diff(res.executed.t) > 0)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_learns_a_current_error():
    """The truth's uniform current differs by (−0.15, 0.1) m/s: the learnt correction is that
    difference (it is exact for a uniform current), and the goal is reached."""
    m = small_mission()
    truth = m.replace(current=Current.uniform(-0.05, 0.15))
    res = replan.replan(m, truth, horizon=HORIZON, period=1.0)
    np.testing.assert_allclose(res.plans[-1].current_bias, [[-0.15, 0.1]], atol=1e-6)
    s = res.summary()
    assert s["reached"], s
    assert s["open_loop_terminal_position_error_m"] > 3 * s["terminal_position_error_m"]


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_cli_replan(tmp_path, capsys):
    plan = tmp_path / "small.toml"
    plan.write_text(SMALL_TOML)
    out, js = tmp_path / "out", tmp_path / "s.json"
    rc = main(["replan", str(plan), "--truth", str(plan), "--horizon", str(HORIZON), "--period", "1.0",
               "--out", str(out), "--json", str(js), "--quiet"])
    assert rc == 0
    assert capsys.readouterr().out == ""
    s = json.loads(js.read_text())
    for key in ("replans", "replan_rate_hz", "replan_worst_s", "reached", "terminal_position_error_m",
                "min_obstacle_clearance_m", "min_vehicle_separation_m", "energy_wh",
                "open_loop_terminal_position_error_m"):
        assert key in s
    assert s["replans"] == 10 and s["reached"] is True
    assert sorted(os.listdir(out)) == ["executed.csv", "paths.png", "replan_times.png", "replans.csv", "summary.json"]
    rows = (out / "replans.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,kind,status") and len(rows) == 12


@pytest.mark.parametrize("argv, needle", [
    (["--truth", "missing.toml"], "--truth"),
    (["--truth", "{plan}", "--period", "0"], "period"),
    (["--truth", "{plan}", "--horizon", "1"], "horizon"),
])
def test_cli_replan_bad_input(tmp_path, capsys, argv, needle):
    plan = tmp_path / "small.toml"
    plan.write_text(SMALL_TOML)
    argv = [a.replace("{plan}", str(plan)) for a in argv]
    rc = main(["replan", str(plan), *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1


# -- the scenarios ----------------------------------------------------------------------
@pytest.mark.slow
def test_example2_half_current():
    """Example 2 planned for V_c = −0.8 tanh y, flown in −0.4 tanh y: re-planning reaches the goal
    within the tolerances with every constraint held; the first plan alone misses."""
    from pronto_jax.missions.file import load_mission

    truth = load_mission(os.path.join(ROOT, "missions", "example2_truth.toml"))
    res = replan.replan(examples.example2(), truth)
    s = res.summary()
    assert s["replans"] == 66
    assert s["reached"] and s["constraints_held"]
    assert s["terminal_position_error_m"] <= POSITION_TOL_M and s["terminal_heading_error_deg"] <= HEADING_TOL_DEG
    assert s["min_obstacle_clearance_m"] >= 0.0 and 1.0 - 1e-9 <= s["rps_min"] and s["rps_max"] <= 75.0 + 1e-9
    # the truth's obstacle clearance recomputed here from the executed path
    p = res.executed.x[0, :, :2]
    assert np.min(np.hypot(p[:, 0] - 20.0, p[:, 1] - 2.5)) >= 1.5
    assert s["open_loop_terminal_position_error_m"] > 2 * POSITION_TOL_M and not s["open_loop_reached"]


@pytest.mark.slow
def test_two_vehicles_obstacle_appears_halfway():
    from pronto_jax.missions.file import load_mission

    plan = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles.toml"))
    truth = load_mission(os.path.join(ROOT, "missions", "crossing_two_vehicles_truth.toml"))
    res = replan.replan(plan, truth)
    s = res.summary()
    assert s["reached"] and s["constraints_held"]
    assert s["fresh_replans"] == 1 and [p.t0 for p in res.plans if p.kind == "fresh"] == [20.0]
    assert all(0 not in p.known_obstacles for p in res.plans if p.t0 < 20.0)
    ex = res.executed.x
    assert np.min(np.hypot(*(ex[0, :, :2] - ex[1, :, :2]).T)) >= 3.0
    after = res.executed.t >= 20.0
    for i in range(2):
        assert np.min(np.hypot(ex[i, after, 0] - 27.5, ex[i, after, 1] - 9.0)) >= 1.5
    # without re-planning the first vehicle sails through the obstacle
    assert s["open_loop_min_obstacle_clearance_m"] < -1.0


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_replan_figures(same_truth):
    from pronto_jax.app import plot

    res = same_truth
    ax = plot.replan_paths(res).axes[0]
    gids = [ln.get_gid() for ln in ax.lines]
    assert gids.count("executed") == 1 and gids.count("first_plan") == 1 and gids.count("open_loop") == 1
    assert gids.count("replan") == len(res.plans) - 1
    ex = next(ln for ln in ax.lines if ln.get_gid() == "executed")
    np.testing.assert_array_equal(ex.get_xdata(), res.executed.x[0, :, 0])
    ax = plot.replan_times(res).axes[0]
    wall = next(c for c in ax.collections if c.get_gid() == "wall")
    np.testing.assert_allclose(wall.get_offsets()[:, 1], 1e3 * res.replan_times())
    budget = next(ln for ln in ax.lines if ln.get_gid() == "budget")
    assert budget.get_ydata()[0] == pytest.approx(50.0)
