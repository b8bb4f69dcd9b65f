"""Property tests of the mission layer: random one- and two-vehicle missions in still water.

For every generated mission ``solve_energy`` must

* never raise, and never return a NaN in the trajectory, the re-simulation, the gains
  or the JSON summary;
* when it says ``valid``: an *independent* re-simulation confirms every constraint.  The
  Medusa equations are written again here in numpy (from the model's equations, not imported
  from pronto_jax; ``test_numpy_model_matches_the_library_model`` checks they agree),
  integrated with scipy's DOP853 at tight tolerances one grid interval at a time under
  the plan's feedback law with ``Solution.K``, the propeller speeds saturated at
  [n_min, n_max]; obstacle clearance, vehicle separation, propeller speeds and the
  terminal errors are checked with numpy on a dense time grid (``pronto_jax.core.verify``
  is not used).  The law is ``u(t) = u_k + K_k (x̂_k(t) − x(t))`` with ``x̂_k`` the
  plan's cubic Hermite interpolant on the interval, the law ``missions.plan``
  certifies and documents.  (Holding ``x_k`` over the interval instead costs an
  O(h) tracking error: a valid plan found by this property entered a safety circle
  by 5 cm under that law, which is why it is not the plan's law.);
* when ``T`` is physically too short (the goal is farther than the top speed,
  ≈ 1.42 m/s, can carry the vehicle from rest): ``valid`` is False and the message
  gives the terminal position error.

A small grid (N = 120) and three mission structures (1 vehicle + 1 obstacle, 1 vehicle
+ 2 obstacles, 2 vehicles + 1 obstacle) keep the compiles few: the mission layer caches
its compiled solve by structure, so every example of one structure reuses it.  The
default suite runs the first structure (8 examples); the others, and 60 examples of each,
are slow tests.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, event, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from pronto_jax.missions.plan import HEADING_TOL_DEG, POSITION_TOL_M, solve_energy
from pronto_jax.missions.spec import Mission, Obstacle, Vehicle
from pronto_jax.vehicles.medusa import MedusaParams

N = 120
BOX = 30.0  # starts, goals and obstacle centres lie in [0, BOX]²
VEHICLE_DISTANCE = 3.0
MIN_APART = 4.0  # two vehicles' starts (and goals) at least this far apart
START_CLEAR = 1.0  # starts and goals at least this far outside every safety circle
MIN_TRAVEL = 6.0  # each vehicle's goal at least this far from its start
TOP_SPEED = 1.42  # m/s: steady surge at 75 rps, 2 T(75, u) = d_u(u) u  →  u ≈ 1.416 m/s
# Constraint tolerance of the independent check (m).  The plan keeps a 2 cm margin
# (Tuning.plan_margin); this is the slack allowed to the independent integrator on
# top of the plan's own verification.
GEOMETRY_TOL = 1e-6
SAMPLES = 16  # dense samples per grid interval


# -- the Medusa model, written again in numpy -------------------------------------------------
def _p(params: MedusaParams) -> dict:
    return {f: np.asarray(getattr(params, f), dtype=float) for f in params.__dataclass_fields__}


def medusa_rhs(x, n, p):
    """dx/dt for stacked vehicles: x (V, 6) = (x, y, ψ, u_r, v_r, r), n (V, 2) rps; still water."""
    X, Y, psi, u, v, r = x.T
    m_u, m_v, m_r = p["m"] - p["X_udot"], p["m"] - p["Y_vdot"], p["I_z"] - p["N_rdot"]
    m_uv = m_u - m_v
    e = p["eps_abs"]
    sabs = lambda z: np.sqrt(z * z + e * e)  # noqa: E731  (the model's smooth |z|)
    d_u = -p["X_u"] - p["X_uu"] * sabs(u)
    d_v = -p["Y_v"] - p["Y_vv"] * sabs(v)
    d_r = -p["N_r"] - p["N_rr"] * sabs(r)
    va_ps, va_sb = u + p["l"] * r, u - p["l"] * r  # port propeller at body y = −l

    def thrust(nn, va):
        return p["rho"] * p["D"] ** 4 * p["K_T0"] * nn * nn + p["rho"] * p["D"] ** 3 * p["K_T1"] * va * nn

    T_ps, T_sb = thrust(n[:, 0], va_ps), thrust(n[:, 1], va_sb)
    tau_u, tau_r = T_ps + T_sb, p["l"] * (T_ps - T_sb)
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([
        u * c - v * s,
        u * s + v * c,
        r,
        (tau_u + m_v * v * r - d_u * u) / m_u,
        (-m_u * u * r - d_v * v) / m_v,
        (tau_r + m_uv * u * v - d_r * r) / m_r,
    ], axis=1)


def _hermite(s, h, x0, x1, f0, f1):
    """Cubic Hermite interpolant on [t_k, t_k + h] at s = (t − t_k) / h."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * x0 + (s3 - 2 * s2 + s) * h * f0
            + (-2 * s3 + 3 * s2) * x1 + (s3 - s2) * h * f1)


def resimulate_scipy(res, law="hold", samples=SAMPLES, rtol=1e-10, atol=1e-10):
    """Integrate the plan of ``res`` (a MissionResult) interval by interval under its
    feedback law with scipy DOP853, the propeller speeds saturated at [n_min, n_max].

    law "hold": ``u(t) = u_k + K_k (x_k − x(t))`` (the law as ``Solution.K`` states it);
    "hermite": ``u(t) = u_k + K_k (x̂_k(t) − x(t))`` with ``x̂_k`` the cubic Hermite
    interpolant of the plan on the interval (end values x_k, x_{k+1}, end slopes
    f(x_k, u_k), f(x_{k+1}, u_k)), the law ``missions.plan`` verifies.

    Returns ``(t (N·samples+1,), x (V, M, 6), u (V, M, 2))``."""
    assert law in ("hold", "hermite")
    sol = res.solution
    V = res.mission.n_vehicles
    t = np.asarray(sol.t, dtype=float)
    xp = np.asarray(sol.x, dtype=float)  # (N+1, 6V)
    up = np.asarray(sol.u, dtype=float)  # (N, 2V)
    K = np.asarray(sol.K, dtype=float)  # (N, 2V, 6V)
    ps = [_p(v.params) for v in res.mission.vehicles]
    p = {k: np.array([q[k] for q in ps]) for k in ps[0]}
    lo = np.repeat([q["n_min"] for q in ps], 2)
    hi = np.repeat([q["n_max"] for q in ps], 2)

    def f(y, n):
        return medusa_rhs(y.reshape(V, 6), n.reshape(V, 2), p).reshape(-1)

    f0 = [f(xp[k], up[k]) for k in range(len(up))]  # the plan's slopes at the interval ends
    f1 = [f(xp[k + 1], up[k]) for k in range(len(up))]

    def law_k(k, tt, y):
        if law == "hold":
            ref = xp[k]
        else:
            h = t[k + 1] - t[k]
            ref = _hermite((tt - t[k]) / h, h, xp[k], xp[k + 1], f0[k], f1[k])
        return np.clip(up[k] + K[k] @ (ref - y), lo, hi)

    x = np.zeros((V, 6))
    for i, veh in enumerate(res.mission.vehicles):
        x[i, :3] = veh.start
    x = x.reshape(-1)
    ts, xs, us = [], [], []
    for k in range(len(up)):
        te = t[k] + (t[k + 1] - t[k]) * np.arange(samples + 1) / samples
        te[0], te[-1] = t[k], t[k + 1]
        out = solve_ivp(lambda tt, y, k=k: f(y, law_k(k, tt, y)), (t[k], t[k + 1]), x,
                        method="DOP853", rtol=rtol, atol=atol, t_eval=te)
        assert out.status == 0, out.message
        ys = out.y.T  # (samples+1, 6V)
        ts.append(te[:-1]), xs.append(ys[:-1])
        us.append(np.array([law_k(k, tt, y) for tt, y in zip(te[:-1], ys[:-1])]))
        x = ys[-1]
    k = len(up) - 1
    ts.append(t[-1:]), xs.append(x[None]), us.append(law_k(k, t[-1], x)[None])
    t_all, x_all, u_all = np.concatenate(ts), np.concatenate(xs), np.concatenate(us)
    return t_all, x_all.reshape(-1, V, 6).transpose(1, 0, 2), u_all.reshape(-1, V, 2).transpose(1, 0, 2)


def geometry(mission: Mission, x):
    """``(clearance, separation)`` (m) of trajectories ``x (V, M, 6)``: min over time,
    vehicles and obstacles of ‖p − c‖ − (radius + safety) (+inf without obstacles); min
    over time and pairs of ‖p_i − p_j‖ (+inf for one vehicle)."""
    pos = x[:, :, :2]
    clear = math.inf
    for o in mission.obstacles:
        d = np.linalg.norm(pos - np.asarray(o.center), axis=-1) - (o.radius + o.safety)
        clear = min(clear, float(d.min()))
    sep = math.inf
    V = x.shape[0]
    for i in range(V):
        for j in range(i + 1, V):
            sep = min(sep, float(np.linalg.norm(pos[i] - pos[j], axis=-1).min()))
    return clear, sep


def terminal_errors(mission: Mission, xT):
    """Position (m) and heading (deg) errors of the final states ``xT (V, 6)``."""
    goal = np.array([v.goal for v in mission.vehicles])
    pos = np.linalg.norm(xT[:, :2] - goal[:, :2], axis=1)
    dpsi = xT[:, 2] - goal[:, 2]
    head = np.abs(np.rad2deg(np.arctan2(np.sin(dpsi), np.cos(dpsi))))
    return pos, head


def _no_nan(obj, where="summary"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _no_nan(v, f"{where}.{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _no_nan(v, f"{where}[{i}]")
    elif isinstance(obj, float):
        assert not math.isnan(obj), f"NaN at {where}"


# -- random missions -----------------------------------------------------------------------------
coord = st.floats(0.0, BOX, allow_nan=False, allow_infinity=False)
heading = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
pose = st.tuples(coord, coord, heading)


@st.composite
def obstacle_near(draw, start, goal):
    """An obstacle across (or beside) the straight path start → goal."""
    s = draw(st.floats(0.2, 0.8))
    lateral = draw(st.floats(-4.0, 4.0))
    radius = draw(st.floats(0.5, 2.5))
    safety = draw(st.floats(0.0, 0.5))
    a, b = np.asarray(start[:2]), np.asarray(goal[:2])
    d = b - a
    L = float(np.linalg.norm(d))
    e = d / L
    c = a + s * d + lateral * np.array([-e[1], e[0]])
    return Obstacle((float(c[0]), float(c[1])), radius, safety)


@st.composite
def missions(draw, n_vehicles, n_obstacles):
    """``(mission, distance)``: a still-water mission of the given structure, its T drawn
    between too short (distance / 3 m/s) and generous (distance / 0.6 m/s + 10 s), where
    distance is the longest start-goal distance of its vehicles."""
    vehicles = []
    for i in range(n_vehicles):
        a, b = draw(pose), draw(pose)
        assume(math.dist(a[:2], b[:2]) >= MIN_TRAVEL)
        vehicles.append(Vehicle(a, b, name=f"v{i + 1}"))
    for i in range(n_vehicles):
        for j in range(i):
            assume(math.dist(vehicles[i].start[:2], vehicles[j].start[:2]) >= MIN_APART)
            assume(math.dist(vehicles[i].goal[:2], vehicles[j].goal[:2]) >= MIN_APART)
    obstacles = []
    for k in range(n_obstacles):
        v = vehicles[k % n_vehicles]
        o = draw(obstacle_near(v.start, v.goal))
        for w in vehicles:
            for q in (w.start, w.goal):
                assume(math.dist(q[:2], o.center) >= o.clearance_radius + START_CLEAR)
        obstacles.append(o)
    distance = max(math.dist(v.start[:2], v.goal[:2]) for v in vehicles)
    short, generous = distance / 3.0, distance / 0.6 + 10.0
    # the two ends, anywhere between, and (so that most plans are valid) the generous half
    frac = draw(st.one_of(st.sampled_from([1.0, 0.0]), st.floats(0.0, 1.0), st.floats(0.6, 1.0)))
    T = short + frac * (generous - short)
    mission = Mission(vehicles=tuple(vehicles), objective="energy", T=T, N=N, obstacles=tuple(obstacles),
                      vehicle_distance=VEHICLE_DISTANCE if n_vehicles > 1 else None, name="random")
    return mission, distance


STRUCTURES = {"1v1o": (1, 1), "1v2o": (1, 2), "2v1o": (2, 1)}


def check_mission(mission: Mission, distance: float, law: str = "hermite", note=lambda what: None):
    """The properties of one solve (see the module docstring); returns the MissionResult.
    ``note``: ``hypothesis.event`` inside a property (statistics), else nothing."""
    res = solve_energy(mission)  # must not raise
    sol = res.solution
    for name in ("t", "x", "u", "resim_t", "resim_x"):
        assert not np.isnan(getattr(res, name)).any(), f"NaN in MissionResult.{name}"
    for name in ("x", "u", "K", "cost", "raw_cost"):
        assert not np.isnan(np.asarray(getattr(sol, name))).any(), f"NaN in Solution.{name}"
    assert np.isfinite(res.x).all() and np.isfinite(res.u).all() and np.isfinite(np.asarray(sol.K)).all()
    summary = res.summary()
    _no_nan(summary)
    assert summary["valid"] is res.valid and summary["status"] == res.status
    assert isinstance(res.message, str) and res.message

    # physically impossible: from rest at top speed the vehicle cannot come within the
    # position tolerance of its goal
    if TOP_SPEED * mission.T < distance - POSITION_TOL_M - 0.05:
        note("T too short")
        assert not res.valid, f"valid at T = {mission.T:g} s for a {distance:g} m trip: {res.message}"
        m = re.search(r"terminal position error ([0-9.eE+-]+) m > ", res.message)
        assert m, res.message
        assert float(m.group(1)) == pytest.approx(float(np.max(res.terminal_position_error_m)), rel=5e-3)
        assert float(m.group(1)) > POSITION_TOL_M
    if not res.valid:
        note("not valid")
        assert res.message.startswith("not valid: "), res.message
        return res
    note("valid")
    assert res.message == "valid plan" and res.status == "converged"

    # the plan itself, on its grid
    lo = min(float(v.params.n_min) for v in mission.vehicles)
    hi = max(float(v.params.n_max) for v in mission.vehicles)
    assert res.u.min() >= lo and res.u.max() <= hi, (res.u.min(), res.u.max())
    clear_g, sep_g = geometry(mission, res.x)
    assert clear_g >= 0.0, clear_g
    assert sep_g >= VEHICLE_DISTANCE, sep_g
    pos_g, head_g = terminal_errors(mission, res.x[:, -1])
    assert (pos_g <= POSITION_TOL_M).all() and (head_g <= HEADING_TOL_DEG).all(), (pos_g, head_g)

    # the independent continuous-time re-simulation
    t, x, u = resimulate_scipy(res, law)
    assert np.isfinite(x).all()
    assert u.min() >= lo and u.max() <= hi
    clear, sep = geometry(mission, x)
    assert clear >= -GEOMETRY_TOL, f"{law} law: safety circle entered by {-clear:.3g} m in the re-simulation"
    assert sep >= VEHICLE_DISTANCE - GEOMETRY_TOL, f"{law} law: vehicles {sep:.4g} m apart in the re-simulation"
    pos, head = terminal_errors(mission, x[:, -1])
    assert (pos <= POSITION_TOL_M).all(), f"{law} law: terminal position error {pos} m"
    assert (head <= HEADING_TOL_DEG).all(), f"{law} law: terminal heading error {head} deg"
    return res


def _property(n_vehicles, n_obstacles, max_examples, record):
    @settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
              phases=(Phase.explicit, Phase.generate),  # no shrinking: each example is a solve
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(missions(n_vehicles, n_obstacles))
    def prop(case):
        mission, distance = case
        record.append(check_mission(mission, distance, note=event).valid)

    return prop


# The 1v1o structure is that of test_reliability.py's small mission: one compiled solve for both
# (the xdist group keeps them in one process).  Each other structure costs a compile of its
# own (about 20 s of CPU on the 2-core machine), so they run with the slow tests.
SMALL_MISSION = pytest.mark.xdist_group("small_mission")


@SMALL_MISSION
# all slow: the default suite's cold compile time (issue 13); CI runs them
@pytest.mark.parametrize("structure", [pytest.param(s, marks=pytest.mark.slow) for s in STRUCTURES])
def test_random_missions(structure):
    """solve_energy on random missions: no exception, no NaN; valid plans hold up in an
    independent re-simulation; physically impossible T are not valid (terminal error)."""
    record = []
    _property(*STRUCTURES[structure], max_examples=8, record=record)()
    assert any(record), f"no valid plan among {len(record)} random missions: the property was vacuous"


@pytest.mark.slow
@pytest.mark.parametrize("structure", list(STRUCTURES))
def test_random_missions_many(structure):
    record = []
    _property(*STRUCTURES[structure], max_examples=60, record=record)()
    assert sum(record) >= len(record) // 3, f"{sum(record)} valid plans of {len(record)}"


# -- the law as Solution.K states it -------------------------------------------------------------
# Found by the property above with law="hold" (derandomized, example ~37 of 60 of 1v1o):
# a plan reported valid whose re-simulation under u = u_k + K_k (x_k − x(t)) enters the
# obstacle's safety circle by 5.0 cm (the Hermite-reference law that missions.plan
# actually verifies keeps 6 mm clear).  verify.resimulate(reference="hold") agrees with
# the scipy re-simulation to 2e-9 m.
HOLD_LAW_CASE = Mission(vehicles=(Vehicle((0.0, 28.255, 0.8494), (13.682, 0.0, -2.7936)),), T=54.51, N=N,
                        obstacles=(Obstacle((3.2457, 22.8507), 0.5659, 0.0169),), name="hold-law")


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
@SMALL_MISSION
def test_hold_law_case_is_valid_under_the_verified_law():
    res = check_mission(HOLD_LAW_CASE, math.dist(HOLD_LAW_CASE.vehicles[0].start[:2],
                                                 HOLD_LAW_CASE.vehicles[0].goal[:2]), law="hermite")
    assert res.valid, res.message


# -- the test's own model ---------------------------------------------------------------------------
def test_numpy_model_matches_the_library_model():
    """The numpy Medusa equations of this file equal pronto_jax's (so the re-simulation
    above is independent code for the same model, not a different model)."""
    import jax.numpy as jnp

    from pronto_jax.vehicles import medusa

    rng = np.random.default_rng(0)
    params = MedusaParams()
    f = medusa.make_dynamics(None)
    p = _p(params)
    for _ in range(20):
        x = rng.normal(size=6) * np.array([10, 10, 3, 1, 0.3, 0.5])
        n = rng.uniform(1, 75, size=2)
        ref = np.asarray(f(jnp.asarray(x), jnp.asarray(n), 0.0, medusa.make_params(params)))
        np.testing.assert_allclose(medusa_rhs(x[None], n[None], p)[0], ref, rtol=1e-12, atol=1e-12)
