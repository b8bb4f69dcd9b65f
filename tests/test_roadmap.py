"""The roadmap of route classes (pronto_jax.missions.roadmap, issue 33).

Fast tests check the roadmap on its own (NumPy, no solve): its classes against the side each
path takes by plain geometry (the closest point to each centre), its paths against the safety
circles and the tangent-arc-tangent length of the shortest way round a disc, its quick cost
against closed forms (the steady surge's power from the thrust balance, solved here with
scipy), its ranking against what a current obviously favours.  The slow tests solve: random
missions against IPOPT started in every class the roadmap lists (pronto_bench.roadmap_classes),
and the summary's and the map's record of the classes.
"""
import math

import jax
import numpy as np
import pytest
from scipy.optimize import brentq

from pronto_jax.missions import build, multistart as ms, roadmap
from pronto_jax.missions.spec import Mission, Obstacle, Tuning, Vehicle
from pronto_jax.ocean.currents import Current
from pronto_jax.vehicles import medusa

PI = math.pi


def line_mission(obstacles, current=None, T=30.0, N=150, L=30.0):
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (L, 0.0, 0.0)),), objective="energy", T=T, N=N,
                   current=current or Current.none(), obstacles=tuple(obstacles), name="line")


def four_small():
    """Issue 33's kind of mission: four small obstacles along a 38 m route, a shear current."""
    obs = [Obstacle((7.0, 0.8), 0.7, 0.5), Obstacle((15.0, -1.0), 0.9, 0.5), Obstacle((23.0, 0.5), 0.6, 0.5),
           Obstacle((31.0, -0.6), 0.8, 0.5)]
    return line_mission(obs, Current.shear_tanh(0.4), T=34.5, L=38.0)


def crossing_pair():
    """Two vehicles crossing near an obstacle (a pair decision and obstacle decisions)."""
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (30.0, 0.0, 0.0)),
                             Vehicle((15.0, -15.0, PI / 2), (15.0, 15.0, PI / 2))),
                   objective="energy", T=32.0, N=150, vehicle_distance=3.0, current=Current.uniform(0.05, 0.05),
                   obstacles=(Obstacle((20.0, 3.0), 1.0, 0.5), Obstacle((9.0, -1.0), 0.8, 0.5)), name="crossing")


MISSIONS = {"four-small": four_small, "crossing": crossing_pair,
            "shear-two": lambda: line_mission([Obstacle((10.0, 1.0), 1.0, 0.5), Obstacle((20.0, -1.0), 1.2, 0.5)],
                                              Current.shear_tanh(-0.5))}


def side_of(pts, centre, e, stbd):
    """The side of ``centre`` a dense path ``pts (n, 2)`` takes, from where it crosses the line
    through the centre across the route (``e``: the route's direction): the crossings to the
    centre's starboard, forward minus backward, are 1 (side +1) or 0 (side −1)."""
    a = (pts - centre) @ e
    lat = (pts - centre) @ stbd
    k = np.flatnonzero((a[:-1] >= 0) != (a[1:] >= 0))
    t = a[k] / (a[k] - a[k + 1])
    at = lat[k] + t * (lat[k + 1] - lat[k])
    n = int(np.sum(np.sign(a[k + 1] - a[k])[at > 0]))
    assert n in (0, 1)
    return 1 if n == 1 else -1


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_each_class_passes_every_obstacle_on_the_side_it_names(name):
    m = MISSIONS[name]()
    decs = ms.decisions(m)
    _, _, _, e, stbd = ms._routes(m, None, None)
    cls = roadmap.classes(m, decs)
    assert len({c.sides for c in cls}) == len(cls) > 1  # distinct classes
    assert [c.rank for c in cls] == list(range(1, len(cls) + 1))
    assert all((not a.clear, a.cost) <= (not b.clear, b.cost) for a, b in zip(cls, cls[1:]))  # cheapest first
    for c in cls[:8]:
        x, u = roadmap.guess(m, m.T, c)
        assert x.shape == (m.N + 1, 6 * m.n_vehicles) and u.shape == (m.N, 2 * m.n_vehicles)
        pos = np.asarray(x).reshape(m.N + 1, m.n_vehicles, 6)[:, :, :2]
        for d, side in zip(decs, c.sides):
            if d.kind == "obstacle":  # the path and the guess along it
                centre = np.asarray(m.obstacles[d.o].center)
                assert side_of(roadmap.resample(c.paths[d.i], 4001, c.bumps[d.i], c.across[d.i])[0], centre, e[d.i], stbd[d.i]) == side
                assert side_of(pos[:, d.i], centre, e[d.i], stbd[d.i]) == side
            else:  # who passes whom at the closest approach in time (the multi-start's own classifier)
                assert ms.plan_sides(m, [d], np.asarray(x)) == (side,)


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_paths_and_guesses_clear_every_safety_circle(name):
    m = MISSIONS[name]()
    decs = ms.decisions(m)
    for c in roadmap.classes(m, decs, k=8):
        x = np.asarray(roadmap.guess(m, m.T, c)[0]).reshape(m.N + 1, m.n_vehicles, 6)
        for i, path in enumerate(c.paths):
            pts = roadmap.resample(path, 4001)[0]
            for o in m.obstacles:
                D = o.clearance_radius
                assert np.linalg.norm(pts - o.center, axis=1).min() >= roadmap.CLEAR_MARGIN * D - 1e-9
                if c.clear:  # the rounded corners (and the bumps of a class ranked clear) keep the safety distance
                    assert np.linalg.norm(x[:, i, :2] - o.center, axis=1).min() >= D
            assert np.allclose(pts[0], m.vehicles[i].start[:2]) and np.allclose(pts[-1], m.vehicles[i].goal[:2])


def tangent_arc_length(d, R):
    """Shortest way from a point to the point opposite it, both ``d`` from a disc of radius R's centre."""
    a = math.acos(R / d)
    return 2.0 * math.sqrt(d * d - R * R) + R * (PI - 2.0 * a)


def test_the_way_round_one_disc_is_tangent_arc_tangent():
    D = 2.0
    m = line_mission([Obstacle((15.0, 0.0), 1.5, 0.5)])
    decs = ms.decisions(m)
    cls = roadmap.classes(m, decs)
    assert len(cls) == 2
    lengths = [float(np.sum(np.linalg.norm(np.diff(c.paths[0], axis=0), axis=1))) for c in cls]
    assert lengths[0] == pytest.approx(lengths[1], rel=1e-9)  # mirror images, no current
    assert cls[0].cost == pytest.approx(cls[1].cost, rel=1e-9)
    lo = tangent_arc_length(15.0, roadmap.CLEAR_MARGIN * D)
    hi = tangent_arc_length(15.0, roadmap.VERTEX_MARGIN * D / math.cos(PI / roadmap.CORNERS))
    assert lo - 1e-9 <= lengths[0] <= hi
    assert lengths[0] <= 1.02 * tangent_arc_length(15.0, D)


def steady_power(u, p):
    """Both propellers' power (W) holding surge u: 2 T(n, u) = (−X_u − X_|u|u u) u solved for n."""
    n = brentq(lambda n: 2.0 * medusa.thrust(n, u, p) - (-p.X_u - p.X_uu * abs(u)) * u, 1e-6, 500.0)
    P = 0.0
    for coeffs in (p.I_ps_coeffs, p.I_sb_coeffs):
        i = np.polyval(coeffs, n)
        P += (p.R_a * i + p.K_e * 2 * PI * n) * i
    return P


def test_quick_cost_closed_forms():
    p = jax.tree.map(float, medusa.MedusaParams())
    # no current, nothing in the way: the straight route at L / T
    m = line_mission([], T=30.0, L=30.0)
    (c,) = roadmap.classes(m, [])
    assert c.paths[0].shape == (2, 2)
    assert c.cost == pytest.approx(30.0 * steady_power(1.0, p) / 3600.0, rel=1e-9)
    # a uniform current: the surge holds the ground velocity against it (|v e − c|)
    m = line_mission([], Current.uniform(0.2, 0.15), T=30.0, L=30.0)
    (c,) = roadmap.classes(m, [])
    assert c.cost == pytest.approx(30.0 * steady_power(math.hypot(1.0 - 0.2, 0.15), p) / 3600.0, rel=1e-9)
    # minimum time: the route at the fraction of the top surge, the current across it crabbed against
    u_top = brentq(lambda u: 2.0 * medusa.thrust(p.n_max - 2.0, u, p) - (-p.X_u - p.X_uu * u) * u, 0.01, 10.0)
    assert roadmap.top_surge(medusa.MedusaParams()) == pytest.approx(u_top, rel=1e-9)
    u = roadmap.TIME_SURGE * u_top
    tm = m.replace(objective="time", T=None, T_bounds=(10.0, 90.0))
    (c,) = roadmap.classes(tm, [])
    assert c.cost == pytest.approx(30.0 / (0.2 + math.sqrt(u * u - 0.15 ** 2)), rel=1e-9)


@pytest.mark.parametrize("a", [0.3, -0.3])
def test_the_ranking_takes_the_side_the_current_favours(a):
    """An obstacle straight on the route in a shear current V = (a tanh y, 0): with a > 0 the
    current helps above the route (y > 0) and hinders below, so above is ranked first."""
    m = line_mission([Obstacle((15.0, 0.0), 1.0, 0.5)], Current.shear_tanh(a))
    decs = ms.decisions(m)
    first, second = roadmap.classes(m, decs)
    # a route to +x has its starboard at +y here (multistart._routes): side +1 passes above
    assert first.sides == ((1,) if a > 0 else (-1,)) and second.sides == (-first.sides[0],)
    assert first.cost < 0.95 * second.cost


def test_separated_obstacles_give_every_class():
    obs = [Obstacle((8.0, 0.3), 1.0, 0.5), Obstacle((15.0, -0.3), 1.0, 0.5), Obstacle((22.0, 0.2), 1.0, 0.5)]
    m = line_mission(obs)
    decs = ms.decisions(m)
    assert len(decs) == 3
    cls = roadmap.classes(m, decs)
    assert {c.sides for c in cls} == {(a, b, c) for a in (1, -1) for b in (1, -1) for c in (1, -1)}
    assert len(roadmap.classes(m, decs, k=3)) == 3
    with pytest.raises(ValueError, match="k"):
        roadmap.classes(m, decs, k=0)


def test_fleet_classes_give_way_both_ways():
    m = crossing_pair()
    decs = ms.decisions(m)
    pair = [n for n, d in enumerate(decs) if d.kind == "pair"]
    assert len(pair) == 1
    cls = roadmap.classes(m, decs)
    assert {c.sides[pair[0]] for c in cls} == {1, -1}
    assert len({c.sides for c in cls}) == len(cls)
    for c in cls[:4]:  # the guess gives way as its class says: vehicle 2 off vehicle 1's port or starboard
        x = np.asarray(roadmap.guess(m, m.T, c)[0]).reshape(m.N + 1, 2, 6)
        k = int(np.argmin(np.linalg.norm(x[:, 1, :2] - x[:, 0, :2], axis=1)))
        stbd1 = ms._routes(m, None, None)[4][0]
        assert (float((x[k, 1, :2] - x[k, 0, :2]) @ stbd1) < 0) == (c.sides[pair[0]] > 0)


def test_starts_from_the_roadmap_when_the_classes_outnumber_the_starts():
    m = four_small()
    decs, starts = ms.starts_of(m, 8)
    assert len(decs) == 4  # 16 classes, 8 starts
    cls = roadmap.classes(m, decs, k=8)
    assert [s.rank for s in starts] == list(range(1, 9))
    assert [s.sides for s in starts] == [c.sides for c in cls]
    assert all(s.road is not None for s in starts)
    for s, c in zip(starts, cls):
        assert np.array_equal(np.asarray(ms.start_guess(m, m.T, s)[0]), np.asarray(roadmap.guess(m, m.T, c)[0]))
    # fewer classes than starts: the multi-start's own classes (default, one flip, ... wider), no roadmap
    two = MISSIONS["shear-two"]()
    _, own = ms.starts_of(two, 8)
    assert own[0].kind == "default" and all(s.road is None and s.rank is None for s in own)


# -- slow: solves ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_random_missions_within_one_percent_of_ipopt_in_every_listed_class():
    """Issue 33's check (the table of BENCHMARKS.md, pronto_bench.roadmap_classes): 32 random
    missions of a fixed seed, 0-6 obstacles, uniform and shear currents, some with two vehicles;
    the multi-start's energy within 1 % of IPOPT's best over every class the roadmap lists on at
    least 95 % of the feasible missions, none worse than 3 %."""
    from pronto_bench import roadmap_classes as rc
    rows = [rc.evaluate(seed) for seed in range(33, 33 + 32)]
    s = rc.summary(rows)
    assert s["two_vehicles"] >= 5 and {r["obstacles"] for r in rows} >= {0, 6}
    assert any(r["decisions"] >= 4 for r in rows)  # more classes than starts: the roadmap's starts
    assert s["feasible"] >= 30
    assert s["within_1pct"] >= 0.95 * s["feasible"], rc.markdown(rows)
    assert s["worst"] <= 1.03, rc.markdown(rows)


@pytest.fixture(scope="module")
def four_small_plan():
    return ms.solve_energy(four_small())


@pytest.mark.slow
def test_summary_and_map_keep_the_roadmap_classes(four_small_plan, tmp_path):
    import json

    import matplotlib
    matplotlib.use("Agg")
    from pronto_jax.app import cli, plot
    from pronto_jax.missions.file import mission_to_toml
    res = four_small_plan
    assert res.valid, res.message
    cands = res.summary()["candidates"]
    # the eight cheapest classes, then spare ones in the ranking's order (issue 33: the iterations the
    # pruning freed), at most as many again
    assert 8 <= len(cands) <= 16
    assert [c["rank"] for c in cands] == list(range(1, len(cands) + 1)) and {c["kind"] for c in cands} == {"roadmap"}
    decs = ms.decisions(four_small())
    road = roadmap.classes(four_small(), decs, k=len(cands))
    assert [c["start"] for c in cands] == [ms.class_words(four_small(), decs, r.sides) for r in road]
    fig = plot.mission_map(res)
    ax = fig.axes[0]
    lines = [ln for ln in ax.lines if ln.get_gid() == "roadmap"]
    plan_z = min(ln.get_zorder() for ln in ax.lines if ln.get_gid() == "trajectory")
    assert len(lines) == len(cands) and all(ln.get_alpha() <= 0.3 and ln.get_zorder() < plan_z for ln in lines)
    assert not [ln for ln in plot.mission_map(res, candidates=False).axes[0].lines if ln.get_gid() == "roadmap"]
    # the CLI's summary.json, from a mission file
    path = tmp_path / "four.toml"
    path.write_text(mission_to_toml(four_small()))
    assert cli.main(["solve", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [c["rank"] for c in s["candidates"]] == list(range(1, len(cands) + 1))
    assert [c["route"] for c in s["candidates"]] == [c["route"] for c in cands]


@pytest.mark.slow
def test_four_small_obstacles_against_ipopt_in_every_listed_class(four_small_plan):
    """The classes of the four obstacles the roadmap lists (all but the costliest); the plan from
    the eight cheapest within 1 % of IPOPT's best over all of them."""
    from pronto_bench import roadmap_classes as rc
    m = four_small()
    listed = roadmap.classes(m, ms.decisions(m))
    assert len(listed) >= 12  # of 16: those within roadmap.COST_RATIO of the cheapest
    ip = rc.ipopt_in_classes(m, listed)
    best = min(e for _, e in ip)
    assert math.isfinite(best)
    assert four_small_plan.total_energy_wh <= 1.01 * best, ip


def test_minimum_time_ranks_by_time():
    """For minimum time the quick cost is the time of each path at TIME_SURGE of the top surge:
    no current, so the ranking is by length, and the cheapest class's time is its length / speed."""
    m = line_mission([Obstacle((10.0, 0.4), 1.0, 0.5), Obstacle((20.0, -0.4), 1.0, 0.5)]).replace(
        objective="time", T=None, T_bounds=(15.0, 60.0))
    decs = ms.decisions(m)
    cls = roadmap.classes(m, decs)
    u = roadmap.TIME_SURGE * roadmap.top_surge(m.vehicles[0].params)
    lengths = [float(np.sum(np.linalg.norm(np.diff(c.paths[0], axis=0), axis=1))) for c in cls]
    assert [c.cost for c in cls] == pytest.approx([s / u for s in lengths], rel=1e-9)
    assert lengths == sorted(lengths) and len(cls) == 4
    _, starts = ms.starts_of(m, 3)
    assert [s.rank for s in starts] == [1, 2, 3] and starts[0].sides == cls[0].sides


def test_a_large_fleet_keeps_the_multistarts_own_starts():
    """Six vehicles swapping places on a circle (15 pairs that meet): the roadmap's combinations
    of ways of giving way would take minutes (2^15), so the multi-start's own starts are used,
    at once; four vehicles (6 pairs) still take the roadmap's."""
    import math
    import time

    from pronto_jax.missions import multistart as ms, roadmap
    from pronto_jax.missions.spec import Mission, Vehicle

    def circle(V):
        vs = [Vehicle(start=(15 * math.cos(a), 15 * math.sin(a), a + math.pi),
                      goal=(-15 * math.cos(a), -15 * math.sin(a), a + math.pi))
              for a in (2 * math.pi * i / V for i in range(V))]
        return Mission(vehicles=vs, T=40.0, N=200, vehicle_distance=3.0)

    t0 = time.perf_counter()
    decs, starts = ms.starts_of(circle(6), 8)
    assert time.perf_counter() - t0 < 30.0  # minutes without the bound (it is a hang, not a timing)
    assert sum(d.kind == "pair" for d in decs) == 15 > roadmap.MAX_PAIR_DECISIONS
    assert "roadmap" not in {s.kind for s in starts}
    _, four = ms.starts_of(circle(4), 8)
    assert {s.kind for s in four} == {"roadmap"}
