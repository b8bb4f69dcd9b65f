"""Way-point routes (missions/route.py): one problem over the whole route, way-points passed within
their radius, the formation held within its tolerance (issue 16; the thesis's Example 4).

Fast by default: small grids, minimum energy at a fixed T.  The minimum-time searches of
Example 4 (the route and the leg-by-leg chain it is compared with) are marked slow.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.missions import plan, route, solve_mission
from pronto_jax.missions.spec import Formation, Mission, Vehicle, Waypoint
from pronto_jax.vehicles import medusa


def eq37_places(leader_xy, psi, offsets):
    """The formation formula (the thesis's eq. 37): p_w = p_l + d (cos(ψ + atan2(y_b, x_b)), sin(...)), d = |(x_b, y_b)|."""
    out = []
    for xb, yb in offsets:
        d, a = math.hypot(xb, yb), math.atan2(yb, xb)
        out.append(leader_xy + d * np.stack([np.cos(psi + a), np.sin(psi + a)], axis=-1))
    return np.stack(out, axis=0)  # (V, …, 2)


def formation_error_eq37(x, leader, offsets):
    """Max over time of each vehicle's distance from its eq. 37 place, x (V, K, 6)."""
    places = eq37_places(x[leader, :, :2], x[leader, :, 2], offsets)
    return np.linalg.norm(x[:, :, :2] - places, axis=-1).max(axis=1)


def turning_deg(x):
    """Each vehicle's total turning (deg): Σ |Δψ| over the grid."""
    return np.rad2deg(np.abs(np.diff(x[:, :, medusa.IPSI], axis=1)).sum(axis=1))


# -- the route's numbers ------------------------------------------------------------------------
def test_passage_indices_follow_the_leg_lengths():
    m = examples.example4("energy", N=200)
    np.testing.assert_allclose(route.passage_fractions(m), [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(route.passage_indices(m), [50, 100, 150, 200])
    # legs of 10, 30 and 60 m from the start (0, 0): fractions 0.1, 0.4, 1
    one = Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),), T=50.0, N=50,
                  waypoints=(Waypoint((10.0, 0.0)), Waypoint((10.0, 30.0)), Waypoint((70.0, 30.0))))
    np.testing.assert_allclose(route.passage_fractions(one), [0.1, 0.4, 1.0])
    np.testing.assert_array_equal(route.passage_indices(one), [5, 20, 50])
    with pytest.raises(ValueError, match="N"):
        route.passage_indices(one.replace(N=3))


def test_leader_path_passes_every_waypoint_with_a_continuous_heading():
    m = examples.example4("energy", N=200)
    pts, heading, marks = route.leader_path(m)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    for w, sm in zip(m.waypoints, marks):
        p = np.array([np.interp(sm, s, pts[:, 0]), np.interp(sm, s, pts[:, 1])])
        assert np.linalg.norm(p - w.position) < 1e-6
    assert np.abs(np.diff(heading)).max() < math.radians(1.0)  # no kink: ≤ 1° per 5 cm
    assert abs(heading[0] - 0.0) < 1e-2  # leaves along the leader's start heading (a one-sided difference)
    # the route ends heading along the last way-point's heading (3π/2 ≡ −π/2)
    assert abs(math.remainder(heading[-1] - 3 * math.pi / 2, 2 * math.pi)) < 1e-2


def test_guess_is_in_formation_and_at_the_waypoints():
    m = examples.example4("energy", N=200)
    x, u = route.guess(m, 200.0)
    x = np.asarray(x).reshape(201, 3, 6).transpose(1, 0, 2)
    assert formation_error_eq37(x, 0, m.formation.offsets).max() < 0.1
    k = route.passage_indices(m)
    for w, kj in zip(m.waypoints, k):
        assert np.linalg.norm(x[0, kj, :2] - w.position) < 1.0
    np.testing.assert_array_equal(x[:, 0, :3], [v.start for v in m.vehicles])
    assert np.all((np.asarray(u) > 1.0) & (np.asarray(u) < 75.0))


def test_constraints_are_the_passage_and_formation_formulas():
    """The route's extra constraints against the formulas written out here (eq. 37 places)."""
    m = examples.example4("energy", N=40, T=80.0)
    prob = route.build_route(m, 80.0)
    p = prob.params
    margin = m.tuning.plan_margin
    rng = np.random.default_rng(3)
    X = rng.normal(size=(3, 6)) * 5.0
    U = np.full(6, 30.0)
    h = 80.0 / 40
    k = route.passage_indices(m)
    base = len(route.build.functions(route.build.structure_of(m))[4])
    places = eq37_places(X[0, :2], X[0, 2], m.formation.offsets)
    tol = m.formation.tolerance - margin
    for step in (0, k[0], k[1], k[2], 7):
        c = np.asarray(prob.constraints(jnp.asarray(X.reshape(-1)), jnp.asarray(U), step * h, p))
        e = np.linalg.norm(X[1:, :2] - places[1:], axis=1)
        np.testing.assert_allclose(c[base:base + 2], 1.0 - e**2 / tol**2, rtol=1e-12)
        pas = c[base + 2:base + 5]
        for j in range(3):
            if step == k[j]:
                d = np.linalg.norm(X[0, :2] - m.waypoints[j].position)
                assert pas[j] == pytest.approx(1.0 - d**2 / (m.waypoints[j].radius - margin) ** 2, rel=1e-12)
            else:
                assert pas[j] == 1.0
        np.testing.assert_array_equal(c[base + 5:], 1.0)  # no heading asked at the corners
        # the passage rows do not depend on the state at the other grid times
        if step == 7:
            g = jax.jacfwd(lambda xx: prob.constraints(xx, jnp.asarray(U), step * h, p))(jnp.asarray(X.reshape(-1)))
            assert np.all(np.asarray(g)[base + 2:] == 0.0)


def test_smoothing_terms_are_the_yaw_rate_and_alignment_formulas():
    """The minimum-time re-solve's running cost less the plain one, against the formulas written out
    here; minimum-energy routes carry neither term."""
    m = examples.example4("time", N=40, T=80.0)
    m = m.replace(tuning=dataclasses.replace(m.tuning, time_yaw_rate_weight=0.7, time_alignment_weight=0.2))
    plain, smooth = route.build_route(m, 80.0, smooth=False), route.build_route(m, 80.0, smooth=True)
    rng = np.random.default_rng(5)
    X = rng.normal(size=(3, 6)) * 2.0
    U = jnp.full(6, 30.0)
    diff = float(smooth.running_cost(jnp.asarray(X.reshape(-1)), U, 3.0, smooth.params)
                 - plain.running_cost(jnp.asarray(X.reshape(-1)), U, 3.0, plain.params))
    want = 0.7 * np.sum(X[:, 5] ** 2) + 0.2 * sum(2.0 * (1.0 - math.cos(X[i, 2] - X[0, 2])) for i in (1, 2))
    assert diff == pytest.approx(want, rel=1e-12)
    assert want > 0.1  # both terms are really there
    # the default: on for the time objective, off for energy
    assert float(route.build_route(m, 80.0).params["yaw_rate_weight"]) == 0.7
    energy = route.build_route(m.replace(objective="energy"), 80.0).params
    assert float(energy["yaw_rate_weight"]) == 0.0 and float(energy["alignment_weight"]) == 0.0


def test_bad_route_input_is_refused():
    with pytest.raises(ValueError, match="waypoint radius"):
        Waypoint((1.0, 2.0), radius=0.0)
    with pytest.raises(ValueError, match="waypoint radius"):
        Waypoint((1.0, 2.0), radius=-1.0)
    with pytest.raises(ValueError, match="formation tolerance"):
        Formation(0, ((0.0, 0.0), (0.0, 5.0)), tolerance=0.0)
    for name in ("time_yaw_rate_weight", "time_alignment_weight"):
        with pytest.raises(ValueError, match=f"tuning {name}"):
            dataclasses.replace(examples.example4().tuning, **{name: -1.0})
    with pytest.raises(ValueError, match="waypoint_mode"):
        examples.example4().replace(waypoint_mode="stops")
    with pytest.raises(ValueError, match="vehicle 2 start.*formation tolerance"):
        m = examples.example4()
        m.replace(vehicles=m.vehicles[:2] + (Vehicle((0.0, 14.0, 0.0), (0.0, 0.0, 0.0)),))


BAD_FILES = {
    "radius-zero": ('[[waypoints]]\nposition = [20.0, 0.0]\nradius = 0\n', "waypoints[1].radius"),
    "radius-negative": ('[[waypoints]]\nposition = [20.0, 0.0]\nradius = -2\n', "waypoints[1].radius"),
    "in-obstacle": ('[[waypoints]]\nposition = [20.0, 0.0]\n[[obstacles]]\ncenter = [20.5, 0.0]\nradius = 1\n',
                    "waypoints[1].position"),
    "tolerance-zero": ('[formation]\nleader = 1\noffsets = [[0.0, 0.0], [0.0, 10.0]]\ntolerance = 0\n'
                       '[[waypoints]]\nposition = [20.0, 0.0]\n', "formation.tolerance"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_route_file_exits_2_with_one_line(case, tmp_path, capsys):
    tail, key = BAD_FILES[case]
    two = case == "tolerance-zero"
    text = ('[mission]\nobjective = "energy"\nT = 30.0\nN = 20\n'
            '[[vehicles]]\nstart = [0.0, 0.0, 0.0]\ngoal = [40.0, 0.0, 0.0]\n'
            + ('[[vehicles]]\nstart = [0.0, 10.0, 0.0]\ngoal = [40.0, 10.0, 0.0]\n' if two else "") + tail)
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    argv = ["solve", str(path), "--out", str(tmp_path / "o")]
    if case == "radius-zero":  # one through the installed entry point, the others in-process
        proc = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", *argv], capture_output=True, text=True,
                              timeout=120)
        rc, err = proc.returncode, proc.stderr
    else:
        from pronto_jax.app import cli
        rc, err = cli.main(argv), capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


# -- solved routes -------------------------------------------------------------------------------
def _one_vehicle_waypoints(mode, N):
    """Example 1's vehicle and current through (20, 3): a route of 2 N steps over 35 s, or two legs of
    N steps and 17.5 s each (the same grid spacing), ending at (0, 0, π)."""
    base = examples.example1("energy", N=N)
    wps = (Waypoint((20.0, 3.0)), Waypoint((0.0, 0.0), math.pi))
    if mode == "route":
        return base.replace(waypoints=wps, T=35.0, N=2 * N, waypoint_mode="route")
    return base.replace(waypoints=wps, T=17.5, N=N, waypoint_mode="legs")


@pytest.fixture(scope="module")
def one_vehicle():
    return (solve_mission(_one_vehicle_waypoints("route", 60)), solve_mission(_one_vehicle_waypoints("legs", 60)))


@pytest.mark.slow
def test_one_vehicle_route_passes_the_waypoints_and_beats_the_legs(one_vehicle):
    res, legs = one_vehicle
    assert res.valid, res.message
    assert legs.valid, legs.message
    assert len(legs.legs) == 2 and not res.legs
    # the way-point (20, 3) within its 1 m radius at its passage time, on the grid and re-simulated
    m = res.mission
    k = route.passage_indices(m)[0]
    assert np.linalg.norm(res.x[0, k, :2] - (20.0, 3.0)) <= 1.0
    np.testing.assert_allclose(res.waypoint_error_m, [np.linalg.norm(res.x[0, k, :2] - (20.0, 3.0))], rtol=1e-12)
    assert res.waypoint_error_resim_m[0] <= 1.0
    # the re-simulated path comes within the radius too (samples within one step of t_k)
    near = np.abs(res.resim_t - res.t[k]) <= res.t[1] - res.t[0]
    assert np.linalg.norm(res.resim_x[0, near, :2] - (20.0, 3.0), axis=1).min() <= 1.0
    # and ends at the goal
    assert np.linalg.norm(res.x[0, -1, :2]) <= 0.5
    assert abs(math.remainder(res.x[0, -1, 2] - math.pi, 2 * math.pi)) <= math.radians(10)
    # same final time, same (nominal) grid spacing: nothing imposed at the way-point but its passage is
    # cheaper (the free legs then move the passage time: res.t is physical, res.solution.t nominal)
    t_nom = np.asarray(res.solution.t)
    assert abs(res.T - legs.T) < 1e-9 and abs((t_nom[1] - t_nom[0]) - (legs.legs[0].t[1] - legs.legs[0].t[0])) < 1e-12
    assert res.total_energy_wh < legs.total_energy_wh
    s = res.summary()
    assert s["waypoint_mode"] == "route" and s["waypoint_error_m"] == pytest.approx(list(res.waypoint_error_m))
    lengths = np.linalg.norm(np.diff(res.x[0, :, :2], axis=0), axis=1).sum()
    assert s["vehicles"][0]["path_length_m"] == pytest.approx(lengths, rel=1e-12)


@pytest.fixture(scope="module")
def example4_energy():
    return solve_mission(examples.example4("energy", T=200.0, N=200))


@pytest.mark.slow
def test_example4_route_holds_the_formation_without_loops(example4_energy):
    res = example4_energy
    m = res.mission
    assert res.valid, res.message
    # formation within 1 m at every grid time and in the re-simulation (eq. 37 written out here)
    assert formation_error_eq37(res.x, 0, m.formation.offsets).max() <= 1.0
    assert formation_error_eq37(res.resim_x, 0, m.formation.offsets).max() <= 1.0
    s = res.summary()
    assert s["max_formation_error_m"] == pytest.approx(formation_error_eq37(res.x, 0, m.formation.offsets).max())
    assert s["max_formation_error_resim_m"] <= 1.0
    # every corner within 1 m of the leader at its passage time, on the grid and re-simulated
    k = route.passage_indices(m)
    for j, w in enumerate(m.waypoints[:-1]):
        assert np.linalg.norm(res.x[0, k[j], :2] - w.position) <= w.radius
    assert np.all(res.waypoint_error_resim_m <= 1.0)
    assert res.min_vehicle_separation_m >= 3.0 and res.min_vehicle_separation_resim_m >= 3.0
    # no loops: each follower turns at most 1.5 times as much as the leader
    turn = turning_deg(res.x)
    assert turn[1] <= 1.5 * turn[0] and turn[2] <= 1.5 * turn[0], turn
    assert 270.0 - 1.0 <= turn[0] < 400.0  # three corners and the last leg's heading, no more


@pytest.mark.slow
@pytest.mark.xdist_group("example4-legs")  # one worker compiles the chain's programs, not two at once
def test_example4_minimum_time_route_against_the_legs():
    """Slow (the chain on 4 × 300 steps, a search over T): the route's minimum time in one solve
    beside the leg-by-leg chain's and the route's own search."""
    res = solve_mission(examples.example4("time"))
    legs = solve_mission(examples.example4("time", mode="legs"))
    assert res.valid, res.message
    assert legs.valid and len(legs.legs) == 4
    m = res.mission
    assert formation_error_eq37(res.x, 0, m.formation.offsets).max() <= 1.0
    assert formation_error_eq37(res.resim_x, 0, m.formation.offsets).max() <= 1.0
    assert res.summary()["max_formation_error_resim_m"] <= 1.0
    # no loops, unlike the chain (whose second follower loops at the corners): each follower turns
    # at most 1.5 times as much as the leader (a rigid formation turns all by the same heading)
    turn, turn_legs = turning_deg(res.x), turning_deg(legs.x)
    assert turn[1:].max() < turn_legs[1:].max()
    assert turn[1] <= 1.5 * turn[0] and turn[2] <= 1.5 * turn[0], turn
    assert 270.0 - 1.0 <= turn[0] < 400.0  # three corners and the last leg's heading, no more
    assert res.solves == 1 and res.searched_T is None and res.message == "valid plan"  # one free-time solve
    assert res.T < legs.T  # no stop-and-turn at the corners
    # the search over T (fixed-T plans, smoothed at the T found) against the one solve: its smallest
    # valid T is a bracket's top; the one solve trades 0.3 of the smoothing weights against T
    search = route.solve_route_time(examples.example4("time"), strategy="bisect")
    assert search.valid, search.message
    Ts, ok = np.asarray(search.searched_T), np.asarray(search.searched_valid)
    assert not ok[Ts < search.T - 1e-9].any() and (~ok & (Ts >= search.T - 1.0)).any()  # a real bracket
    assert search.T - 1.0 < res.T < 1.03 * search.T, (res.T, search.T)


# -- free leg durations: the time warp -----------------------------------------------------------
def test_time_warp_is_the_integral_of_its_rate_and_ends_at_T():
    """φ and σ against the leg durations written out here: σ = a_j on leg j but its first step
    (a ramp from a_{j−1}), normalised to φ(T) = T; φ against a numerical quadrature of σ."""
    from scipy.integrate import quad
    m = examples.example4("energy", N=40, T=80.0)
    a = np.array([1.0, 2.0, 0.5, 1.5])  # a_0 = 1 fixed, a_1..a_3 the free leg rates
    p = route.route_params(m, 80.0, rates=a[1:])
    h, k = 2.0, route.passage_indices(m)  # k = (10, 20, 30, 40)
    starts = np.concatenate([[0], k[:-1]])
    raw = [(a[j - 1] + a[j]) / 2 * h + a[j] * (k[j] - starts[j] - 1) * h if j else a[0] * k[0] * h
           for j in range(4)]  # each leg's duration before the normalisation
    scale = 80.0 / sum(raw)
    phi = lambda t: float(route.warp(t, p, 3)[0])
    sigma = lambda t: float(route.warp(t, p, 3)[1])
    assert phi(0.0) == 0.0 and phi(80.0) == pytest.approx(80.0, rel=1e-14)
    np.testing.assert_allclose([phi(kj * h) for kj in k], scale * np.cumsum(raw), rtol=1e-13)
    for j in range(4):  # inside leg j (past its ramp) σ is a_j, scaled
        assert sigma((starts[j] + 1.5) * h) == pytest.approx(scale * a[j], rel=1e-13)
    assert sigma((k[0] + 0.5) * h) == pytest.approx(scale * (a[0] + a[1]) / 2, rel=1e-13)  # mid-ramp
    nodes = sorted({float(v) for v in np.asarray(p["warp_t"])})
    for t in (3.3, 20.7, 41.0, 61.9, 79.0):
        want = quad(sigma, 0.0, t, points=[n for n in nodes if n < t], limit=200)[0]
        assert phi(t) == pytest.approx(want, rel=1e-10)
    grid = np.asarray(route.physical_times(jnp.linspace(0.0, 80.0, 41), p, 3))
    assert np.all(np.diff(grid) > 0)


def test_unit_leg_rates_give_the_fixed_split_functions():
    """With every leg rate 1 the warped problem's dynamics, running cost and constraints are the
    fixed split's (at grid and RK stage times); at other rates they are σ f(x, u, φ(t)), the
    physical step's cost (φ(t + h) − φ(t)) l and the fixed split's constraints."""
    m = examples.example4("energy", N=40, T=80.0)
    fixed = route.build_route(m.replace(waypoint_legs="fixed"), 80.0)
    one = route.build_route(m, 80.0).replace(free=None)
    warped = route.build_route(m, 80.0, rates=[2.0, 0.5, 1.5])
    assert fixed.free is None and "leg_log_rate_1" not in fixed.params
    assert [f[0] for f in warped.free] == ["leg_log_rate_1", "leg_log_rate_2", "leg_log_rate_3"]
    np.testing.assert_allclose(route.leg_rates(warped.params), [2.0, 0.5, 1.5], rtol=1e-15)
    rng = np.random.default_rng(7)
    for t in (0.0, 1.0, 20.0, 21.0, 41.3, 79.0):
        X = jnp.asarray(rng.normal(size=18) * 3.0)
        U = jnp.asarray(rng.uniform(10.0, 40.0, size=6))
        for fn in ("dynamics", "running_cost", "constraints"):
            a = np.asarray(getattr(one, fn)(X, U, t, one.params))
            b = np.asarray(getattr(fixed, fn)(X, U, t, fixed.params))
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
        tp, rate = (float(v) for v in route.warp(t, warped.params, 3))
        tp_next = float(route.warp(t + 2.0, warped.params, 3)[0])
        np.testing.assert_allclose(warped.dynamics(X, U, t, warped.params),
                                   rate * np.asarray(fixed.dynamics(X, U, tp, fixed.params)), rtol=1e-13)
        assert float(warped.running_cost(X, U, t, warped.params)) == pytest.approx(
            (tp_next - tp) / 2.0 * float(fixed.running_cost(X, U, tp, fixed.params)), rel=1e-13)
        np.testing.assert_allclose(warped.constraints(X, U, t, warped.params),
                                   fixed.constraints(X, U, t, fixed.params), rtol=1e-14)


@pytest.fixture(scope="module")
def leg_solves():
    """The one-vehicle way-point mission (two legs of 30 steps): the fixed split, the warped problem
    with its rate held at 1, the free-leg optimum, and the log rate held at the optimum's ± d and ± d."""
    from pronto_jax import solve
    m = _one_vehicle_waypoints("route", 30)
    T, d = 35.0, 3e-3
    opts = route.build.options(m)
    g = route.guess(m, T)
    fixed = solve(route.build_route(m.replace(waypoint_legs="fixed"), T), g, options=opts)
    held = lambda th, start: solve(route.build_route(m, T, rates=[math.exp(th)]).replace(free=None), start,
                                   options=opts)
    free = solve(route.build_route(m, T), g, options=opts)
    th = float(free.theta["leg_log_rate_1"])
    return dict(m=m, d=d, fixed=fixed, one=held(0.0, g), free=free, th=th,
                around=[held(th + e, (free.x, free.u)) for e in (-d, d)],
                around_one=[held(e, g) for e in (-d, d)])


@pytest.mark.slow
def test_unit_leg_rates_reproduce_the_fixed_split_optimum(leg_solves):
    s = leg_solves
    a, b = s["one"], s["fixed"]
    assert bool(a.converged) and bool(b.converged)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(b.x))))
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(b.u))))
    assert float(a.cost) == pytest.approx(float(b.cost), rel=1e-12)


@pytest.mark.slow
def test_free_leg_optimum_is_stationary_in_the_leg_rate(leg_solves):
    """The free-leg optimum against re-solves at fixed rates: the barrier objective V(θ) of the
    fixed-rate problem (θ = log a, central differences at θ* ± d) has the slope that cancels the
    bound barrier's, −b'(θ*) = ε (1/(θ* − lo) − 1/(hi − θ*)), where at θ = 0 (the fixed split) it
    is tens of times steeper; and the free optimum is no costlier than the fixed split."""
    s = leg_solves
    free, a, d = s["free"], s["th"], s["d"]
    assert bool(free.converged) and all(bool(r.converged) for r in s["around"] + s["around_one"])
    lo, hi = route.LOG_RATE_BOUNDS
    eps = float(free.eps)
    minus_b_slope = eps * (1.0 / (a - lo) - 1.0 / (hi - a))
    fd = (float(s["around"][1].cost) - float(s["around"][0].cost)) / (2 * d)
    fd_one = (float(s["around_one"][1].cost) - float(s["around_one"][0].cost)) / (2 * d)
    assert abs(fd - minus_b_slope) <= 1e-2 * abs(fd_one), (fd, minus_b_slope, fd_one)
    assert abs(fd_one) > 20 * abs(minus_b_slope), fd_one
    bound_barrier = -eps * (math.log((a - lo) / (hi - lo)) + math.log((hi - a) / (hi - lo)))
    assert float(free.cost) - bound_barrier <= float(s["fixed"].cost) + 1e-12  # V(θ*) ≤ V(0)
    # the cost without the barriers may trade a little for a passage further inside the radius
    # (the barrier of the passage constraint): no more than O(ε) of it
    assert float(free.raw_cost) <= float(s["fixed"].raw_cost) + eps * 1e-2
    assert abs(a) > 10 * d  # the split moved


def physical_resimulation(res, rtol=1e-9):
    """Re-simulate a one-vehicle route in physical time with the un-warped Medusa dynamics (scipy):
    the plan's inputs and gains on each physical interval [t_k, t_{k+1}) of ``res.t``, about the
    plan's states linearly interpolated in physical time.  Returns the states at ``res.t``."""
    from scipy.integrate import solve_ivp
    m = res.mission
    st = route.build.structure_of(m)
    f = jax.jit(route.build.functions(st)[0])
    p = route.build.mission_params(m)
    t, x, u = res.t, res.x[0], res.u[0]
    K = np.asarray(res.solution.K)
    lo, hi = m.vehicles[0].params.n_min, m.vehicles[0].params.n_max
    out = [x[0]]
    xk = x[0]
    for k in range(len(t) - 1):
        def rhs(tt, y, k=k):
            s = (tt - t[k]) / (t[k + 1] - t[k])
            ref = (1 - s) * x[k] + s * x[k + 1]
            uu = np.clip(u[k] + K[k] @ (ref - y), lo, hi)
            return np.asarray(f(jnp.asarray(y), jnp.asarray(uu), tt, p))
        xk = solve_ivp(rhs, (t[k], t[k + 1]), xk, rtol=rtol, atol=1e-9).y[:, -1]
        out.append(xk)
    return np.asarray(out)


@pytest.mark.slow
def test_free_leg_route_passes_the_waypoint_in_physical_time(one_vehicle):
    """The free-leg plan's grid and re-simulation report physical times (the passage moved off the
    fixed split's 17.5 s), and a re-simulation written here in physical time with the un-warped
    dynamics passes the way-point within its radius at the reported passage time."""
    res = one_vehicle[0]
    assert res.valid, res.message and res.mission.waypoint_legs == "free"
    k = route.passage_indices(res.mission)[0]
    assert res.waypoint_time_s[0] == pytest.approx(res.t[k], rel=1e-14)
    assert abs(res.waypoint_time_s[0] - 17.5) > 0.05 and res.t[0] == 0.0 and res.t[-1] == pytest.approx(35.0)
    np.testing.assert_allclose(res.resim_t[::4], res.t, rtol=1e-12)
    assert res.summary()["waypoint_time_s"] == pytest.approx(list(res.waypoint_time_s))
    xr = physical_resimulation(res)
    assert np.linalg.norm(xr[k, :2] - (20.0, 3.0)) <= 1.0
    assert np.abs(xr - res.x[0]).max() < 0.05  # tracks the plan (linear, not Hermite, reference)
    assert np.linalg.norm(xr[-1, :2]) <= 0.5
