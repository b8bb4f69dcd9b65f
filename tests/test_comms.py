"""Fleets that keep in touch (issue 30): communication links and pair culling.

Checked against what does not come from the code under test: scipy's minimum spanning tree and
connected components, the constraint formulas evaluated with NumPy, IPOPT (CasADi) on the same
discrete problem, and the unconstrained plan (which must break the range for the test to mean
anything).
"""
import math

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from pronto_jax.missions import build, comms, fleet, solve_mission
from pronto_jax.missions.file import MissionFileError, loads_mission, mission_to_toml
from pronto_jax.missions.spec import Communication, Mission, Tuning, Vehicle, Vessel

RANGE = 24.0
WINDOW = (12.0, 28.0)


def two_groups(communication=True, N=200):
    """Two pairs of vehicles on lanes 28 m apart (y = 0, 6 and 34, 40), 50 m along x in 50 s; from
    t = 12 to 28 s the fleet must stay connected within 24 m: vehicles 2 and 3 must close in."""
    vs = tuple(Vehicle((0.0, y, 0.0), (50.0, y, 0.0), name=f"m{k + 1}") for k, y in enumerate((0.0, 6.0, 34.0, 40.0)))
    comm = Communication(RANGE, during=WINDOW) if communication else None
    return Mission(vehicles=vs, T=50.0, N=N, vehicle_distance=2.0, communication=comm, name="two_groups")


SHIP = Vessel(((0.0, 0.0, 32.0), (25.0, 25.0, 45.0), (50.0, 50.0, 32.0)), name="support")


def with_vessel(communication=True):
    """Three vehicles on lanes y = 10, 20, 30, a support vessel that swings out to y = 45 half-way:
    every vehicle within 25 m of it all the time (the lane y = 10 is 35 m away at t = 25 s)."""
    vs = tuple(Vehicle((0.0, y, 0.0), (50.0, y, 0.0)) for y in (10.0, 20.0, 30.0))
    comm = Communication(25.0, graph="vessels", vessels=(SHIP,)) if communication else None
    return Mission(vehicles=vs, T=50.0, N=200, vehicle_distance=2.0, communication=comm, name="vessel")


# -- the pieces, against scipy and closed forms -------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_spanning_tree_is_scipys_minimum_and_bottleneck(seed):
    rng = np.random.default_rng(seed)
    V = int(rng.integers(3, 9))
    W = rng.uniform(1.0, 50.0, (V, V))
    W = np.triu(W, 1) + np.triu(W, 1).T
    edges = comms.spanning_tree(W)
    assert len(set(edges)) == V - 1
    A = np.zeros((V, V))
    for i, j in edges:
        A[i, j] = A[j, i] = 1
    assert connected_components(A, directed=False)[0] == 1
    ref = minimum_spanning_tree(np.triu(W, 1)).toarray()
    assert sum(W[i, j] for i, j in edges) == pytest.approx(ref.sum(), rel=1e-12)
    assert max(W[i, j] for i, j in edges) == pytest.approx(ref.max(), rel=1e-12)


def test_connected_in_range_is_scipys_components():
    rng = np.random.default_rng(3)
    m = two_groups()
    pos = rng.uniform(0.0, 40.0, (4, 60, 2))
    ok = comms.connected_in_range(m, np.zeros(60), pos)
    for k in range(60):
        d = np.linalg.norm(pos[:, None, k] - pos[None, :, k], axis=-1)
        assert ok[k] == (connected_components(d <= RANGE, directed=False)[0] == 1)
    assert 0 < ok.sum() < 60  # both kinds of sample


def test_link_rows_are_the_formula_inside_their_window_only():
    m = two_groups()
    rows = build.mission_links(m)
    assert [(r.a, r.b) for r in rows] == [(0, 1), (1, 2), (2, 3)]  # the tree of the parallel lanes
    prob = build.build_problem(m)
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=24) * 20.0, np.full(8, 20.0)
    pos = X.reshape(4, 6)[:, :2]
    R = RANGE - m.tuning.plan_margin
    h = m.T / m.N
    for t, inside in ((20.0, True), (WINDOW[0] - 0.5 * h, True), (WINDOW[1] + 0.5 * h, True), (5.0, False),
                      (WINDOW[1] + 2 * h, False)):
        c = np.asarray(prob.constraints(X, U, t, prob.params))[-3:]
        want = [1.0 - np.sum((pos[a] - pos[b]) ** 2) / R ** 2 for a, b in ((0, 1), (1, 2), (2, 3))]
        np.testing.assert_allclose(c, want if inside else [build.INACTIVE_CONSTRAINT] * 3, rtol=1e-12)


def test_vessel_rows_follow_the_track():
    m = with_vessel()
    prob = build.build_problem(m)
    X, U = np.zeros(18), np.full(6, 20.0)
    X[[0, 6, 12]], X[[1, 7, 13]] = 10.0, (10.0, 20.0, 30.0)
    for t in (0.0, 13.0, 25.0, 44.0):
        c = np.asarray(prob.constraints(X, U, t, prob.params))[-3:]
        ship = SHIP.position(t)
        want = [1.0 - ((10.0 - ship[0]) ** 2 + (y - ship[1]) ** 2) / (25.0 - m.tuning.plan_margin) ** 2
                for y in (10.0, 20.0, 30.0)]
        np.testing.assert_allclose(c, want, rtol=1e-9)
    assert SHIP.position(25.0) == pytest.approx([25.0, 45.0])


def row(V, cull=None):
    tun = Tuning() if cull is None else Tuning(cull_distance=cull)
    vs = tuple(Vehicle((40.0, 5.0 * i, math.pi), (0.0, 5.0 * i, math.pi)) for i in range(V))
    return Mission(vehicles=vs, T=33.0, N=100, vehicle_distance=3.0, tuning=tun, name=f"row{V}")


def test_far_pairs_are_culled_and_the_kept_ones_are_the_formula():
    m = row(5)
    assert build.kept_pairs(m) == ((0, 1), (1, 2), (2, 3), (3, 4))  # 5 m apart; the others 10 m or more
    assert build.kept_pairs(row(5, cull=0.0)) is None
    assert build.kept_pairs(row(5, cull=2.1)) == build.kept_pairs(m)
    assert build.kept_pairs(row(5, cull=2.01 * 10 / 3)) is None  # 10 m apart kept too: every pair -> None
    st = build.structure_of(m)
    assert st.pair_rows == 4 and build.structure_of(row(5, cull=0.0)).pair_rows is None
    prob = build.build_problem(m)
    X = np.random.default_rng(1).normal(size=30) * 5.0
    c = np.asarray(prob.constraints(X, np.full(10, 20.0), 0.0, prob.params))
    pos = X.reshape(5, 6)[:, :2]
    D = 3.0 + m.tuning.plan_margin
    np.testing.assert_allclose(c[10:14], [np.sum((pos[i] - pos[i + 1]) ** 2) / D ** 2 - 1 for i in range(4)],
                               rtol=1e-12)
    assert c.shape == (14,)  # 10 propellers + 4 kept pairs (of 10)


def test_after_solve_puts_back_a_culled_pair_the_plan_brings_close():
    m = row(3)
    assert build.kept_pairs(m) == ((0, 1), (1, 2))

    class Plan:  # what after_solve reads of a result
        def __init__(self, gap):
            self.x = np.zeros((3, 5, 6))
            self.x[:, :, 1] = np.array([0.0, 5.0, gap])[:, None]
            self.resim_x, self.t, self.valid, self.message = self.x, np.linspace(0, 33, 5), True, "valid plan"
            self.solves, self.compile_seconds, self.solve_seconds = 1, 1.0, 2.0

    again = []

    def resolve(mission):
        again.append(mission)
        return Plan(10.0)

    assert fleet.after_solve(m, Plan(10.0), resolve).message == "valid plan" and not again  # 1-3 stays 10 m apart
    out = fleet.after_solve(m, Plan(3.5), resolve)  # 1-3 within 1.25 D_v = 3.75 m
    assert len(again) == 1 and again[0].tuning.cull_distance == 0.0
    assert "solved again with every pair" in out.message and "1-3" in out.message and out.solves == 2


def test_communication_refuses_what_it_cannot_hold():
    vs = two_groups().vehicles
    for kwargs, words in ((dict(range_m=-1.0), "range_m"), (dict(range_m=30.0, graph="mesh"), "graph"),
                          (dict(range_m=30.0, graph="pairs"), "pairs"), (dict(range_m=30.0, graph="vessels"), "vessels"),
                          (dict(range_m=30.0, pairs=((0, 1),)), "pairs"), (dict(range_m=30.0, during=(5.0, 1.0)), "during")):
        with pytest.raises(ValueError, match=words):
            Communication(**kwargs)
    with pytest.raises(ValueError, match="not connected within range_m"):
        Mission(vehicles=vs, T=50.0, communication=Communication(20.0))  # 28 m between the lanes at t = 0
    with pytest.raises(ValueError, match="vehicle 5 does not exist"):
        Mission(vehicles=vs, T=50.0, communication=Communication(30.0, graph="pairs", pairs=((1, 5),)))
    with pytest.raises(ValueError, match="beyond the communication range_m"):
        Mission(vehicles=vs, T=50.0, communication=Communication(10.0, graph="vessels", vessels=(SHIP,)))


FILE = """
[mission]
objective = "energy"
T = 50
N = 200

[[vehicles]]
start = [0, 10, 0]
goal = [50, 10, 0]

[[vehicles]]
start = [0, 20, 0]
goal = [50, 20, 0]

[communication]
range_m = 25
during = [5, 45]

[[vessels]]
name = "support"
track = [[0, 0, 32], [25, 25, 45], [50, 50, 32]]
"""


def test_mission_file_reads_and_writes_communication():
    m = loads_mission(FILE)
    c = m.communication
    assert c.graph == "vessels" and c.range_m == 25.0 and c.during == (5.0, 45.0) and c.vessels[0].name == "support"
    assert loads_mission(mission_to_toml(m)) == m
    pairs = loads_mission(FILE.replace("during = [5, 45]", "pairs = [[2, 1]]").split("[[vessels]]")[0])
    assert pairs.communication.graph == "pairs" and pairs.communication.pairs == ((0, 1),)
    assert loads_mission(mission_to_toml(pairs)) == pairs
    for text, key in ((FILE.replace("range_m = 25", "range_m = 0"), "communication.range_m"),
                      (FILE.replace("during = [5, 45]", 'graph = "pairs"\npairs = [[1, 3]]'), "communication.pairs[1]"),
                      (FILE.replace("during = [5, 45]", 'graph = "ring"'), "communication.graph"),
                      (FILE.replace("track = [[0, 0, 32], [25, 25, 45], [50, 50, 32]]", ""), "vessels[1].track"),
                      (FILE.replace("[communication]\nrange_m = 25\nduring = [5, 45]", ""), "vessels")):
        with pytest.raises(MissionFileError) as err:
            loads_mission(text)
        assert err.value.key == key, err.value


# -- plans ---------------------------------------------------------------------------------------------
def _gap(x, a, b):
    return np.linalg.norm(x[a, :, :2] - x[b, :, :2], axis=-1)


@pytest.fixture(scope="module")
def groups_plan():
    return solve_mission(two_groups())


@pytest.mark.slow
def test_the_unconstrained_plan_breaks_the_range():
    res = solve_mission(two_groups(communication=False))
    assert res.valid, res.message
    w = (res.t >= WINDOW[0]) & (res.t <= WINDOW[1])
    gaps = [_gap(res.x, a, b)[w] for a in range(4) for b in range(a + 1, 4)]
    assert min(np.min(g) for g in gaps[1:5]) > RANGE  # every link between the two groups: 28 m or more


def test_connected_plan_holds_every_link_on_the_grid_and_in_the_resimulation(groups_plan):
    res = groups_plan
    assert res.valid, res.message
    for t, x in ((res.t, res.x), (res.resim_t, res.resim_x)):
        w = (t >= WINDOW[0]) & (t <= WINDOW[1])
        assert np.all(comms.connected_in_range(res.mission, t[w], x[:, w, :2]))
        assert np.max(_gap(x, 1, 2)[w]) <= RANGE
    s = res.summary()["communication"]
    assert s["connected"] and [ln["link"] for ln in s["links"]] == ["vehicles 1-2", "vehicles 2-3", "vehicles 3-4"]
    assert 0.0 <= s["min_link_margin_m"] <= 0.1 and 0.0 <= s["min_link_margin_resim_m"]  # the 2-3 link is active
    assert s["min_link_margin_m"] == pytest.approx(RANGE - np.max(_gap(res.x, 1, 2)[(res.t >= 12) & (res.t <= 28)]))


def _energy_wh(mission, u):
    """ZOH energy of propeller speeds ``u (V, N, 2)`` (the Medusa's current polynomials)."""
    total = 0.0
    for v, uv in zip(mission.vehicles, u):
        p = v.params
        for j, coeffs in enumerate((p.I_ps_coeffs, p.I_sb_coeffs)):
            i = np.polyval(coeffs, uv[:, j])
            total += mission.T / uv.shape[0] * float(np.sum((p.R_a * i + p.K_e * 2 * np.pi * uv[:, j]) * i)) / 3600.0
    return total


@pytest.mark.slow
def test_connected_plan_energy_is_ipopts_on_the_same_discrete_problem(groups_plan):
    import casadi as ca
    from pronto_bench import peers
    from pronto_bench.ipopt import IpoptPeer

    m = groups_plan.mission
    prob = build.build_problem(m)
    f, l, mm, c, hockey = peers.casadi_mission_functions(m)
    R = RANGE - m.tuning.plan_margin
    h = m.T / m.N
    rows = [(0, 1), (1, 2), (2, 3)]

    def c_links(X, U, t, p):  # 1 − d²/R² from one grid step before the window to one after it
        inside = ca.logic_and(t >= WINDOW[0] - h, t <= WINDOW[1] + h)
        links = [ca.if_else(inside, 1 - ((X[6 * a] - X[6 * b]) ** 2 + (X[6 * a + 1] - X[6 * b + 1]) ** 2) / R ** 2,
                            1e3) for a, b in rows]
        return ca.vertcat(c(X, U, t, p), *links)

    peer = IpoptPeer(f, l, mm, np.asarray(prob.x0), float(prob.T), prob.N, 8, constraints=c_links,
                     hockey_stick=list(hockey) + [True] * 3, integrator="rk4", mode="hard", tol=1e-9, max_iter=3000)
    gx, gu = build.guess(m, m.T)
    r = peer.solve(x_guess=np.asarray(gx), u_guess=np.asarray(gu))
    assert r.success, r.status
    x = np.asarray(r.x).reshape(-1, 4, 6).transpose(1, 0, 2)
    e_ipopt = _energy_wh(m, np.asarray(r.u).reshape(-1, 4, 2).transpose(1, 0, 2))
    w = (groups_plan.t >= WINDOW[0]) & (groups_plan.t <= WINDOW[1])
    assert np.max(_gap(x, 1, 2)[w]) <= RANGE  # IPOPT's plan keeps the link too
    assert abs(groups_plan.total_energy_wh - _energy_wh(m, groups_plan.u)) < 1e-9
    assert groups_plan.total_energy_wh == pytest.approx(e_ipopt, rel=1e-2)


@pytest.mark.slow
def test_support_vessel_plan_keeps_every_vehicle_in_range():
    m = with_vessel()
    free = solve_mission(with_vessel(communication=False))
    assert np.max(np.linalg.norm(free.x[0, :, :2] - SHIP.position(free.t), axis=-1)) > 30.0  # breaks the range
    res = solve_mission(m)
    assert res.valid, res.message
    for t, x in ((res.t, res.x), (res.resim_t, res.resim_x)):
        d = np.linalg.norm(x[:, :, :2] - SHIP.position(t)[None], axis=-1)
        assert np.max(d) <= 25.0
    s = res.summary()["communication"]
    assert [ln["link"] for ln in s["links"]] == ["vehicle 1-support", "vehicle 2-support", "vehicle 3-support"]
    assert 0.0 <= s["min_link_margin_m"] < 0.1  # the lane y = 10 is pulled to the edge of the range
    assert res.min_vehicle_separation_m >= 2.0 and res.min_vehicle_separation_resim_m >= 2.0


@pytest.mark.slow
def test_culling_finds_the_plan_of_every_pair():
    culled, full = solve_mission(row(4)), solve_mission(row(4, cull=0.0))
    assert culled.valid and full.valid, (culled.message, full.message)
    assert culled.summary()["constrained_pairs"] == ["1-2", "2-3", "3-4"]
    assert culled.total_energy_wh == pytest.approx(full.total_energy_wh, rel=1e-6)
    np.testing.assert_allclose(culled.x[:, :, :2], full.x[:, :, :2], atol=1e-3)


def test_figures_draw_the_links_and_their_ranges(groups_plan):
    from pronto_jax.app import plot

    figs = plot.figures(groups_plan)
    assert "link_ranges" in figs
    ax = figs["map"].axes[0]
    links = [ln for ln in ax.lines if ln.get_gid() == "link"]
    hull_t = [groups_plan.t[k] for k in plot._hull_steps(groups_plan.x.shape[1], 9)]
    assert len(links) == 3 * sum(WINDOW[0] <= t <= WINDOW[1] for t in hull_t) > 0  # the tree, inside the window
    rng = figs["link_ranges"].axes[0]
    lengths = [ln for ln in rng.lines if ln.get_gid() == "link_length"]
    assert len(lengths) == 3
    np.testing.assert_allclose(lengths[1].get_ydata(), _gap(groups_plan.x, 1, 2))
    assert [ln.get_ydata()[0] for ln in rng.lines if ln.get_gid() == "limit"] == [RANGE]


def circle(V=6, radius=15.0):
    """Issue 30's fleet: ``V`` vehicles on a circle swapping to the opposite points (energy, T = 40 s,
    3 m apart), every straight route through the centre."""
    vs = []
    for k in range(V):
        a = 2 * math.pi * k / V
        p = (radius * math.cos(a), radius * math.sin(a))
        vs.append(Vehicle((p[0], p[1], a + math.pi), (-p[0], -p[1], a + math.pi), name=f"m{k + 1}"))
    return Mission(vehicles=tuple(vs), T=40.0, vehicle_distance=3.0, name=f"circle{V}")


def test_a_fleets_sweep_takes_the_coarse_grid_before_its_programs_are_compiled(monkeypatch):
    """The circle's 8 starts on 500 steps of 36 states (work 8 * 500 * 36**3 = 1.9e8) take the coarse
    chain even with nothing compiled (issue 30: 54 s -> 16 s on a second run); Example 2's starts
    (one vehicle) keep the full grid until the chain is compiled.  Nothing is compiled here."""
    from pronto_jax.app import examples
    from pronto_jax.missions import multistart, plan

    monkeypatch.setattr(plan, "start_single", lambda programs: [None] * len(programs))
    monkeypatch.setattr(plan, "coarse_ready", lambda chain: False)
    m = circle()
    sw = multistart._Sweep(m, 8, None, None, "energy", T=m.T)
    work = len(sw.starts) * m.N * (6 * 6) ** 3
    assert work >= multistart.COARSE_SWEEP_WORK and sw.c == build.coarse_factor(m, T=m.T) > 1
    assert len(sw.programs) == 3 and sw.coarse_problem.N == m.N // sw.c
    one = examples.get("example2")
    sw1 = multistart._Sweep(one, 8, None, None, "energy", T=one.T)
    assert len(sw1.starts) * one.N * 6 ** 3 < multistart.COARSE_SWEEP_WORK
    assert build.coarse_factor(one, T=one.T) > 1 and sw1.c == 1 and len(sw1.programs) == 2  # it has a coarse grid


@pytest.mark.slow
def test_six_vehicles_swap_places_on_a_circle():
    res = solve_mission(circle())
    assert res.valid, res.message
    assert res.total_energy_wh <= 12.5503 + 1e-4  # the 12.55 Wh (12.5503 before this change)
    assert res.min_vehicle_separation_m >= 3.0 and res.min_vehicle_separation_resim_m >= 3.0
    pos = res.x[:, :, :2]
    close = sum(np.min(np.linalg.norm(pos[i] - pos[j], axis=-1)) < 1.5 * 3.0 for i in range(6) for j in range(i + 1, 6))
    assert res.message.count("give way") == close  # the pairs that meet named, the others counted
    if close < 15:
        assert f"({15 - close} other pair" in res.message


def test_after_solve_chooses_the_tree_again_on_an_invalid_plan():
    m = two_groups()
    assert [(ln.a, ln.b) for ln in build.mission_links(m)] == [(0, 1), (1, 2), (2, 3)]

    class Plan:  # an invalid plan in which vehicle 1 crossed over to the far group's side
        def __init__(self, valid, energy):
            self.t = np.linspace(0.0, 50.0, 11)
            self.x = np.zeros((4, 11, 6))
            self.x[:, :, 0] = self.t / 50.0 * 50.0
            self.x[:, :, 1] = np.array([37.0, 6.0, 34.0, 40.0])[:, None]
            self.resim_x, self.valid, self.message = self.x, valid, "not valid" if not valid else "valid plan"
            self.solves, self.compile_seconds, self.solve_seconds, self.total_energy_wh = 1, 1.0, 1.0, energy

    seen = []

    def resolve(mission):
        seen.append(mission.communication.tree)
        return Plan(True, 30.0)

    assert fleet.after_solve(m, Plan(True, 29.0), resolve).message == "valid plan" and not seen  # valid: kept
    out = fleet.after_solve(m, Plan(False, 29.0), resolve)
    want = comms.spanning_tree(np.abs(np.subtract.outer([37.0, 6.0, 34.0, 40.0], [37.0, 6.0, 34.0, 40.0])))
    assert seen == [tuple(want)] and set(want) == {(0, 2), (0, 3), (1, 2)}
    assert out.valid and "links re-chosen on the first plan" in out.message and out.solves == 2
