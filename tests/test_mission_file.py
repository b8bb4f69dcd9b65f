"""Mission files (TOML): the example files, round-trips, and the errors naming the key."""
from __future__ import annotations

import dataclasses
import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.ocean.currents import Current
from pronto_jax.missions.file import (MissionFileError, load_mission, loads_mission, mission_to_toml, save_mission)
from pronto_jax.missions.spec import Formation, Mission, Obstacle, Tuning, Vehicle, Waypoint, formation_places
from pronto_jax.missions.waypoints import leg_goals
from pronto_jax.vehicles.medusa import MedusaParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


def _floats(v):
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else tuple(float(x) for x in a.reshape(-1))


def _params(p: MedusaParams) -> dict:
    return {f.name: _floats(getattr(p, f.name)) for f in dataclasses.fields(p)}


def assert_same_mission(a: Mission, b: Mission):
    """Every field the file format covers, exactly."""
    assert a.name == b.name
    assert a.objective == b.objective
    assert a.T == b.T and a.T_bounds == b.T_bounds and a.N == b.N
    assert a.current.kind == b.current.kind
    assert a.current.fn is b.current.fn
    if a.current.params is None:
        assert b.current.params is None
    else:
        assert _floats(a.current.params) == _floats(b.current.params)
    assert len(a.vehicles) == len(b.vehicles)
    for va, vb in zip(a.vehicles, b.vehicles):
        assert (va.start, va.goal, va.name) == (vb.start, vb.goal, vb.name)
        assert _params(va.params) == _params(vb.params)
    assert a.obstacles == b.obstacles
    assert a.vehicle_distance == b.vehicle_distance
    assert a.formation == b.formation
    assert a.waypoints == b.waypoints and a.waypoint_mode == b.waypoint_mode and a.waypoint_legs == b.waypoint_legs
    assert a.tuning == b.tuning


EXAMPLES = {
    "example1": examples.example1,
    "example2": examples.example2,
    "example3": examples.example3,  # default: minimum time, no solve needed
    "example4": examples.example4,
}


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_file_equals_examples_py(name):
    m = load_mission(MISSIONS / f"{name}.toml")
    assert_same_mission(m, EXAMPLES[name]())


def test_feature_file_loads():
    m = load_mission(MISSIONS / "obstacles_two_vehicles.toml")
    assert m.n_vehicles == 2 and len(m.obstacles) == 2 and len(m.waypoints) == 2
    assert m.current.kind == "uniform" and _floats(m.current.params) == (0.1, -0.05)
    assert m.formation == Formation(0, ((0.0, 0.0), (-5.0, 6.0)), 0.05)
    assert m.vehicles[1].params.m == 35.0 and m.vehicles[0].params == MedusaParams()
    assert m.tuning.max_iter == 200 and m.tuning.terminal_position == 200.0
    # the wingman's goal defaults to its formation place at the last way-point (60, 20, pi/2)
    x, y, psi = m.vehicles[1].goal
    assert psi == math.pi / 2 and x == pytest.approx(54.0) and y == pytest.approx(15.0)
    assert_same_mission(loads_mission(mission_to_toml(m)), m)


def test_formation_places_are_eq37_in_numpy_and_jax():
    """The one formation placement, against thesis eq. 37 written as d (cos(ψ + atan2), sin(…))."""
    rng = np.random.default_rng(7)
    offsets = np.concatenate([[[0.0, 0.0]], rng.uniform(-15, 15, (4, 2))])
    poses = np.column_stack([rng.uniform(-50, 50, (6, 2)), rng.uniform(-4, 4, 6)])
    d, a = np.hypot(offsets[:, 0], offsets[:, 1]), np.arctan2(offsets[:, 1], offsets[:, 0])
    for x, y, psi in poses:
        eq37 = np.column_stack([x + d * np.cos(psi + a), y + d * np.sin(psi + a)])
        np.testing.assert_allclose(formation_places((x, y, psi), offsets), eq37, rtol=0, atol=1e-12)
    batched = formation_places(poses, offsets)  # (6, 5, 2): one set of places per pose
    assert batched.shape == (6, 5, 2) and isinstance(batched, np.ndarray)
    traced = jax.jit(formation_places)(jnp.asarray(poses), jnp.asarray(offsets))
    np.testing.assert_allclose(np.asarray(traced), batched, rtol=0, atol=1e-12)


def test_default_goals_are_the_formation_places_at_the_last_waypoint():
    """The goals a file leaves out and the way-point legs' goals are the same places."""
    m = load_mission(MISSIONS / "obstacles_two_vehicles.toml")
    np.testing.assert_array_equal(leg_goals(m, m.waypoints[-1])[1], m.vehicles[1].goal)


def _rich_mission():
    return Mission(
        vehicles=(Vehicle((0.0, 0.0, 0.1), (50.0, 1.0, -2.5), MedusaParams.create(m=33.5, K_T1=-0.3,
                                                                                 I_sb_coeffs=(1e-4, 5e-4, 0.03, 0.01)),
                          name='a "quoted" näme'),
                  Vehicle((0.0, 10.0, math.pi / 3), (50.0, 12.0, 0.0))),
        objective="energy", T=47.25, T_bounds=(20.0, 80.5), N=123, current=Current.uniform(0.05, -0.125),
        obstacles=(Obstacle((25.0, 5.0), 1.0, 0.0), Obstacle((40.0, -3.0), 2.5, 0.75)),
        vehicle_distance=2.5, tuning=Tuning(Q_r=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0), R_r=0.5, max_iter=77,
                                            delta_end=3e-5, plan_margin=0.0),
        name="rich")


def _single_waypoints():
    return examples.example2().replace(
        waypoints=(Waypoint((20.0, -4.0), -0.3), Waypoint((0.0, 0.0), math.pi)), objective="time")


@pytest.mark.parametrize("make", [
    examples.example1, examples.example2, examples.example3, examples.example4,
    lambda: examples.example1("energy", T=43.0),
    lambda: examples.example3("energy", T=60.0),
    lambda: examples.example4("energy", formation_weight=0.2),
    _rich_mission, _single_waypoints,
], ids=["example1", "example2", "example3", "example4", "example1-energy", "example3-energy",
        "example4-energy", "rich", "single-waypoints"])
def test_round_trip(make):
    m = make()
    text = mission_to_toml(m)
    back = loads_mission(text)
    assert_same_mission(back, m)
    assert mission_to_toml(back) == text


def test_every_tuning_field_round_trips():
    changed = {}
    for f in dataclasses.fields(Tuning):
        d = getattr(Tuning(), f.name)
        if isinstance(d, tuple):
            changed[f.name] = tuple(2.0 * x + 0.5 for x in d)
        elif f.type in ("int", int):
            changed[f.name] = d + 3
        else:
            changed[f.name] = 2.0 * d + 0.125
    m = examples.example2().replace(tuning=Tuning(**changed))
    text = mission_to_toml(m)
    assert all(f"\n{name} = " in text for name in changed)
    assert loads_mission(text).tuning == m.tuning


def test_save_and_load(tmp_path):
    m = examples.example4()
    save_mission(m, tmp_path / "four.toml")
    assert_same_mission(load_mission(tmp_path / "four.toml"), m)
    assert_same_mission(load_mission(str(tmp_path / "four.toml")), m)


def test_angles_and_defaults():
    m = loads_mission("""
[mission]
objective = "energy"
T = 10
[[vehicles]]
start = [0, 0, "-pi/2"]
goal = [10, 0, "3*pi/4"]
""")
    assert m.name == "mission" and m.N == 500 and m.T == 10.0 and m.T_bounds is None
    assert m.current.kind == "none" and m.obstacles == () and m.vehicle_distance is None
    assert m.vehicles[0].start == (0.0, 0.0, -math.pi / 2)
    assert m.vehicles[0].goal == (10.0, 0.0, 3 * math.pi / 4)
    assert m.tuning == Tuning() and m.vehicles[0].params == MedusaParams()
    assert '"3*pi/4"' in mission_to_toml(m)


def test_name_defaults_to_file_stem(tmp_path):
    p = tmp_path / "harbour_run.toml"
    p.write_text('[mission]\nobjective = "time"\nT_bounds = [10, 20]\n[[vehicles]]\nstart = [0, 0, 0]\n'
                 'goal = [1, 0, 0]\n')
    assert load_mission(p).name == "harbour_run"


def test_loading_is_fast_and_compiles_nothing():
    events = []
    listening = [True]
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: events.append(event) if listening[0] else None)
    try:
        t0 = time.perf_counter()
        for name in ("example3", "example4"):  # no current: no jax arrays at all
            load_mission(MISSIONS / f"{name}.toml")
        assert not [e for e in events if "backend_compile" in e]
        for p in sorted(MISSIONS.glob("*.toml")):
            if 'kind = "grid"' not in p.read_text():  # a gridded current reads its data file (xarray)
                load_mission(p)
        assert time.perf_counter() - t0 < 2.0
    finally:
        listening[0] = False


# --------------------------------------------------------------------------- errors

BASE = {
    "mission": '[mission]\nobjective = "energy"\nT = 30.0\n',
    "vehicle1": '[[vehicles]]\nstart = [0.0, 0.0, 0.0]\ngoal = [40.0, 0.0, 0.0]\n',
    "vehicle2": '[[vehicles]]\nstart = [0.0, 10.0, 0.0]\ngoal = [40.0, 10.0, 0.0]\n',
}
ONE = BASE["mission"] + BASE["vehicle1"]
TWO = ONE + BASE["vehicle2"]
FORM = TWO + "[formation]\nleader = 1\noffsets = [[0.0, 0.0], [0.0, 10.0]]\n"
WP = "[[waypoints]]\nposition = [20.0, 0.0]\nheading = 0.0\n"

BAD = [
    # (id, text, substrings the message must contain)
    ("malformed-toml", ONE + "radius = = 1\n", ["line 7, column 10: invalid TOML"]),
    ("duplicate-key", '[mission]\nobjective = "energy"\nobjective = "time"\n', ["invalid TOML"]),
    ("unknown-top-table", ONE + "[obstacle]\ncenter = [1, 2]\n", ["obstacle:", "unknown top-level table",
                                                                 "did you mean 'obstacles'"]),
    ("unknown-top-key", "N = 5\n" + ONE, ["N:", "unknown top-level key"]),
    ("unknown-mission-key", ONE.replace("T = 30.0", "T = 30.0\nhorizon = 3"),
     ["mission.horizon:", "unknown key", "objective, T, T_bounds, N"]),
    ("unknown-vehicle-key", ONE + "strat = [1, 1, 1]\n", ["vehicles[1].strat:", "did you mean 'start'"]),
    ("unknown-obstacle-key", ONE + "[[obstacles]]\ncenter = [20, 5]\nradius = 1\nsafty = 1\n",
     ["obstacles[1].safty:", "center, radius, safety"]),
    ("unknown-safety-key", ONE + "[safety]\ndistance = 3\n", ["safety.distance:", "vehicle_distance"]),
    ("unknown-formation-key", FORM + "offset = 1\n", ["formation.offset:", "leader, offsets, weight"]),
    ("unknown-waypoint-key", ONE + WP + "speed = 1\n", ["waypoints[1].speed:", "position, heading"]),
    ("unknown-tuning-key", ONE + "[tuning]\nterminal_pos = 1\n", ["tuning.terminal_pos:",
                                                                 "did you mean 'terminal_position'"]),
    ("missing-mission", BASE["vehicle1"], ["mission: missing"]),
    ("missing-objective", "[mission]\nT = 3\n" + BASE["vehicle1"], ["mission.objective: missing"]),
    ("missing-T", '[mission]\nobjective = "energy"\n' + BASE["vehicle1"], ["mission.T: missing", "energy"]),
    ("missing-T_bounds", '[mission]\nobjective = "time"\nT = 3\n' + BASE["vehicle1"],
     ["mission.T_bounds: missing", "time"]),
    ("missing-start", BASE["mission"] + "[[vehicles]]\ngoal = [1, 2, 3]\n", ["vehicles[1].start: missing"]),
    ("missing-goal", BASE["mission"] + "[[vehicles]]\nstart = [1, 2, 3]\n", ["vehicles[1].goal: missing"]),
    ("missing-radius", ONE + "[[obstacles]]\ncenter = [20, 5]\n", ["obstacles[1].radius: missing"]),
    ("missing-position", ONE + "[[waypoints]]\nheading = 0.0\n", ["waypoints[1].position: missing"]),
    ("waypoint-radius-zero", ONE + WP + "radius = 0\n", ["waypoints[1].radius: expected a number > 0, got 0"]),
    ("waypoint-radius-negative", ONE + WP + "radius = -1.5\n",
     ["waypoints[1].radius: expected a number > 0, got -1.5"]),
    ("formation-tolerance-zero", FORM + "tolerance = 0\n", ["formation.tolerance: expected a number > 0, got 0"]),
    ("waypoint-mode", ONE.replace("T = 30.0", 'T = 30.0\nwaypoint_mode = "stops"'),
     ["mission.waypoint_mode:", '"route" or "legs"']),
    ("waypoint-legs", ONE.replace("T = 30.0", 'T = 30.0\nwaypoint_legs = "even"'),
     ["mission.waypoint_legs:", '"free" or "fixed"']),
    ("route-follower-off-its-place", FORM.replace("[[0.0, 0.0], [0.0, 10.0]]", "[[0.0, 0.0], [0.0, 12.0]]") + WP,
     ["vehicles[2].start:", "2 m from its formation place", "formation.tolerance = 1 m"]),
    ("missing-current-kind", ONE + "[current]\namplitude = 1\n", ["current.kind: missing"]),
    ("missing-formation-offsets", TWO + "[formation]\nleader = 1\n", ["formation.offsets: missing"]),
    ("bad-objective", ONE.replace('"energy"', '"fast"'), ["mission.objective:", '"energy" or "time"', '"fast"']),
    ("string-number", ONE.replace("T = 30.0", 'T = "30"'), ["mission.T: expected a number", '"30"']),
    ("bool-number", ONE.replace("T = 30.0", "T = true"), ["mission.T: expected a number, got true"]),
    ("date-number", ONE.replace("T = 30.0", "T = 1979-05-27"), ["mission.T: expected a number"]),
    ("start-length", BASE["mission"] + BASE["vehicle1"] + "[[vehicles]]\nstart = [1, 2]\ngoal = [5, 5, 0]\n",
     ["vehicles[2].start: expected 3 numbers [x, y, psi], got [1, 2]"]),
    ("start-not-list", ONE.replace("start = [0.0, 0.0, 0.0]", "start = 5"), ["vehicles[1].start: expected 3"]),
    ("start-string-x", ONE.replace("start = [0.0, 0.0, 0.0]", 'start = ["pi", 0.0, 0.0]'),
     ["vehicles[1].start: expected 3 numbers"]),
    ("bad-angle-string", ONE.replace("start = [0.0, 0.0, 0.0]", 'start = [0.0, 0.0, "90deg"]'),
     ["vehicles[1].start[3]:", "multiple of pi", '"90deg"']),
    ("angle-div-zero", ONE.replace("start = [0.0, 0.0, 0.0]", 'start = [0.0, 0.0, "pi/0"]'),
     ["vehicles[1].start[3]:", "division by zero"]),
    ("center-length", ONE + "[[obstacles]]\ncenter = [20, 5, 1]\nradius = 1\n",
     ["obstacles[1].center: expected 2 numbers [x, y]"]),
    ("T_bounds-length", ONE.replace("T = 30.0", "T = 30.0\nT_bounds = [10]"), ["mission.T_bounds: expected 2"]),
    ("N-float", ONE.replace("T = 30.0", "T = 30.0\nN = 500.0"), ["mission.N: expected an integer"]),
    ("inf", ONE.replace("T = 30.0", "T = inf"), ["mission.T: expected a finite number, got inf"]),
    ("nan-in-vector", ONE.replace("goal = [40.0, 0.0, 0.0]", "goal = [nan, 0.0, 0.0]"),
     ["vehicles[1].goal[1]: expected a finite number, got nan"]),
    ("nan-angle", ONE.replace("goal = [40.0, 0.0, 0.0]", "goal = [40.0, 0.0, -inf]"),
     ["vehicles[1].goal[3]: expected a finite number"]),
    ("negative-radius", ONE + "[[obstacles]]\ncenter = [20, 5]\nradius = -1\n",
     ["obstacles[1].radius: expected a number > 0, got -1"]),
    ("zero-radius", ONE + "[[obstacles]]\ncenter = [20, 5]\nradius = 0\n", ["obstacles[1].radius:"]),
    ("negative-safety", ONE + "[[obstacles]]\ncenter = [20, 5]\nradius = 1\nsafety = -0.5\n",
     ["obstacles[1].safety: expected a number >= 0"]),
    ("negative-vehicle-distance", TWO + "[safety]\nvehicle_distance = -3\n", ["safety.vehicle_distance:"]),
    ("N-small", ONE.replace("T = 30.0", "T = 30.0\nN = 1"), ["mission.N: expected an integer >= 2, got 1"]),
    ("T-zero", ONE.replace("T = 30.0", "T = 0"), ["mission.T: expected a number > 0"]),
    ("T-negative", ONE.replace("T = 30.0", "T = -5.0"), ["mission.T: expected a number > 0"]),
    ("T_bounds-order", ONE.replace("T = 30.0", "T = 30.0\nT_bounds = [20, 20]"),
     ["mission.T_bounds: expected 0 < lo < hi"]),
    ("T_bounds-negative", ONE.replace("T = 30.0", "T = 30.0\nT_bounds = [-1, 20]"), ["mission.T_bounds:"]),
    ("current-kind", ONE + '[current]\nkind = "vortex"\n', ["current.kind: unknown current kind", '"vortex"',
                                                            "shear_tanh"]),
    ("current-custom", ONE + '[current]\nkind = "custom"\n', ["current.kind:", "Current.custom"]),
    ("current-velocity-for-shear", ONE + '[current]\nkind = "shear_tanh"\namplitude = 1\nvelocity = [1, 0]\n',
     ["current.velocity: not a key of a \"shear_tanh\" current", "kind, amplitude"]),
    ("current-amplitude-for-none", ONE + '[current]\nkind = "none"\namplitude = 1\n', ["current.amplitude:"]),
    ("current-missing-velocity", ONE + '[current]\nkind = "uniform"\n', ["current.velocity: missing"]),
    ("current-velocity-length", ONE + '[current]\nkind = "uniform"\nvelocity = [1]\n',
     ["current.velocity: expected 2 numbers [vx, vy]"]),
    ("current-not-table", 'current = "none"\n' + ONE, ["current: expected a table"]),
    ("unknown-model", ONE + 'model = "remus"\n', ["vehicles[1].model: unknown model", '"remus"', "medusa"]),
    ("unknown-param", ONE + "[vehicles.params]\nmass = 3\n", ["vehicles[1].params.mass: unknown key", "I_z"]),
    ("param-value", TWO + "[vehicles.params]\nm = -1.0\n", ["vehicles[2].params.m:", "'m' must be positive"]),
    ("param-derived", ONE + "[vehicles.params]\nX_udot = 40.0\n", ["vehicles[1].params.X_udot:", "m_u"]),
    ("param-type", ONE + '[vehicles.params]\nm = "heavy"\n', ["vehicles[1].params.m: expected a number"]),
    ("param-coeffs", ONE + "[vehicles.params]\nI_ps_coeffs = [1, 2]\n",
     ["vehicles[1].params.I_ps_coeffs: expected 4 numbers"]),
    ("param-n-range", ONE + "[vehicles.params]\nn_max = 0.5\n", ["vehicles[1].params.n_max:", "'n_min' must be < "]),
    ("params-not-table", ONE + "params = 3\n", ["vehicles[1].params: expected a table"]),
    ("start-in-obstacle", ONE + "[[obstacles]]\ncenter = [0.5, 0.0]\nradius = 1\n",
     ["vehicles[1].start:", "inside obstacles[1]"]),
    ("goal-in-obstacle", TWO + "[[obstacles]]\ncenter = [40.0, 9.0]\nradius = 1\nsafety = 0.5\n",
     ["vehicles[2].goal:", "inside obstacles[1]", "radius + safety 1.5 m"]),
    ("waypoint-in-obstacle", ONE + WP + "[[obstacles]]\ncenter = [20.0, 1.0]\nradius = 1\nsafety = 0.5\n",
     ["waypoints[1].position:", "inside obstacles[1]"]),
    ("starts-too-close", TWO.replace("start = [0.0, 10.0, 0.0]", "start = [0.0, 2.0, 0.0]")
     + "[safety]\nvehicle_distance = 3\n", ["vehicles[2].start: 2 m from vehicles[1].start",
                                            "safety.vehicle_distance = 3 m"]),
    ("goals-too-close", TWO.replace("goal = [40.0, 10.0, 0.0]", "goal = [40.0, 1.0, 0.0]")
     + "[safety]\nvehicle_distance = 3\n", ["vehicles[2].goal: 1 m from vehicles[1].goal"]),
    ("leader-missing", TWO + "[formation]\nleader = 3\noffsets = [[0, 0], [0, 10]]\n",
     ["formation.leader: vehicle 3 does not exist", "2 [[vehicles]]"]),
    ("leader-zero", TWO + "[formation]\nleader = 0\noffsets = [[0, 0], [0, 10]]\n",
     ["formation.leader: expected an integer >= 1"]),
    ("too-many-offsets", TWO + "[formation]\nleader = 1\noffsets = [[0, 0], [0, 10], [5, 5]]\n",
     ["formation.offsets: 3 offsets but only 2 [[vehicles]]"]),
    ("too-few-offsets", TWO + "[formation]\nleader = 1\noffsets = [[0, 0]]\n",
     ["formation.offsets: 1 offsets for 2 [[vehicles]]", "vehicles[2] is missing"]),
    ("offset-length", TWO + "[formation]\nleader = 1\noffsets = [[0, 0], [10]]\n",
     ["formation.offsets[2]: expected 2 numbers [xb, yb]"]),
    ("leader-offset-nonzero", TWO + "[formation]\nleader = 2\noffsets = [[0, 0], [0, 10]]\n",
     ["formation.offsets[2]: the leader's (vehicles[2]) offset must be [0, 0]"]),
    ("formation-places-too-close", TWO + "[safety]\nvehicle_distance = 3\n"
     "[formation]\nleader = 1\noffsets = [[0, 0], [1, 1]]\n", ["formation.offsets[2]:", "closer than"]),
    ("formation-negative-weight", FORM + "weight = -1\n", ["formation.weight: expected a number >= 0"]),
    ("waypoints-without-formation", TWO + WP, ["waypoints:", "2 vehicles but no [formation]"]),
    ("no-vehicles", BASE["mission"], ["vehicles:", "no [[vehicles]]"]),
    ("empty-vehicles", BASE["mission"] + "vehicles = []\n", ["mission.vehicles: unknown key"]),
    ("empty-vehicles-top", "vehicles = []\n" + BASE["mission"], ["vehicles:", "no [[vehicles]]"]),
    ("vehicles-table", BASE["mission"] + "[vehicles]\nstart = [0, 0, 0]\n",
     ["vehicles: expected an array of tables [[vehicles]]"]),
    ("mission-array", '[[mission]]\nobjective = "energy"\n' + BASE["vehicle1"], ["mission: expected a table"]),
    ("tuning-int", ONE + "[tuning]\nmax_iter = 1.5\n", ["tuning.max_iter: expected an integer >= 1"]),
    ("tuning-negative", ONE + "[tuning]\nterminal_position = -1\n", ["tuning.terminal_position: expected a number >= 0"]),
    ("tuning-eps", ONE + "[tuning]\neps_end = 0\n", ["tuning.eps_end: expected a number > 0"]),
    ("tuning-Q_r", ONE + "[tuning]\nQ_r = [1, 1, 1]\n", ["tuning.Q_r: expected 6 numbers"]),
    ("tuning-Q_r-zero", ONE + "[tuning]\nQ_r = [1, 1, 0, 1, 1, 1]\n", ["tuning.Q_r[3]: expected a number > 0"]),
    ("name-type", ONE + "name = 5\n", ["vehicles[1].name: expected a string, got 5"]),
]


@pytest.mark.parametrize("text, expected", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input(text, expected):
    with pytest.raises(MissionFileError) as info:
        loads_mission(text, "example.toml")
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert msg.startswith("example.toml: "), msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_good_base_texts_load():
    for text in (ONE, TWO, FORM, FORM + WP, ONE + WP):
        loads_mission(text, "example.toml")
    # a follower off its place may fly legs (they end at exact poses), not a route
    off = FORM.replace("[[0.0, 0.0], [0.0, 10.0]]", "[[0.0, 0.0], [0.0, 12.0]]") + WP
    assert loads_mission(off.replace("T = 30.0", 'T = 30.0\nwaypoint_mode = "legs"')).waypoint_mode == "legs"


def test_waypoint_defaults_and_round_trip():
    """radius 1 m and no heading unless the file says; tolerance 1 m; all written back."""
    m = loads_mission(FORM + "[[waypoints]]\nposition = [20.0, 0.0]\n", "example.toml")
    (w,) = m.waypoints
    assert (w.heading, w.radius, m.formation.tolerance, m.waypoint_mode) == (None, 1.0, 1.0, "route")
    assert m.waypoint_legs == "free"
    fixed = loads_mission(FORM.replace("T = 30.0", 'T = 30.0\nwaypoint_legs = "fixed"') + WP, "example.toml")
    assert fixed.waypoint_legs == "fixed" and loads_mission(mission_to_toml(fixed)).waypoint_legs == "fixed"
    text = FORM + "tolerance = 0.5\n" + "[[waypoints]]\nposition = [20.0, 0.0]\nradius = 2.5\n" + WP
    m = loads_mission(text.replace("T = 30.0", 'T = 30.0\nwaypoint_mode = "legs"'), "example.toml")
    assert m.waypoints == (Waypoint((20.0, 0.0), None, 2.5), Waypoint((20.0, 0.0), 0.0, 1.0))
    assert m.formation.tolerance == 0.5 and m.waypoint_mode == "legs"
    assert_same_mission(loads_mission(mission_to_toml(m)), m)
    assert loads_mission(mission_to_toml(m)).waypoint_mode == "legs"


def test_error_attributes():
    with pytest.raises(MissionFileError) as info:
        loads_mission(ONE.replace("T = 30.0", "T = -1"), "x.toml")
    err = info.value
    assert (err.source, err.key) == ("x.toml", "mission.T")
    assert str(err) == f"x.toml: mission.T: {err.detail}"


def test_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(MissionFileError, match=r"nope\.toml: no such file"):
        load_mission(p)


def test_directory(tmp_path):
    with pytest.raises(MissionFileError, match="is a directory") as info:
        load_mission(tmp_path)
    assert str(tmp_path) in str(info.value)


def test_unreadable(tmp_path, monkeypatch):
    p = tmp_path / "secret.toml"
    p.write_text(ONE)
    import builtins
    real_open = builtins.open

    def deny(file, *args, **kwargs):
        if str(file) == str(p):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", deny)
    with pytest.raises(MissionFileError, match=r"secret\.toml: cannot read the file \(permission denied\)"):
        load_mission(p)


def test_not_utf8(tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes(ONE.encode() + b'# caf\xe9\n')
    with pytest.raises(MissionFileError, match=r"latin\.toml: not UTF-8"):
        load_mission(p)


def test_malformed_file_names_path_and_line(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text(ONE + "[[obstacles]\n")
    with pytest.raises(MissionFileError, match=r"broken\.toml: line 7, column \d+: invalid TOML"):
        load_mission(p)


def test_writer_rejects_what_files_cannot_hold():
    custom = examples.example1().replace(current=Current.custom(lambda x, y, t: (0.0 * x, 0.0 * y)))
    with pytest.raises(MissionFileError, match="current"):
        mission_to_toml(custom)
    m = examples.example4()
    bad_leader = m.replace(formation=Formation(0, ((1.0, 0.0), (12.0, 6.0), (0.0, 12.0)), 0.05))
    with pytest.raises(MissionFileError, match=r"formation\.offsets\[1\]"):
        mission_to_toml(bad_leader)
