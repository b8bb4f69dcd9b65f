"""Multi-start over the ways around (pronto_jax.missions.multistart): the best class is found.

Every class's optimum is checked against IPOPT (CasADi, benchmarks/ipopt.py) started in
that class on the same discrete barrier problem (benchmarks/peers.py's transcription);
energies are recomputed here from the propeller speeds (the power polynomials).
"""
import json
import math

import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.ocean.currents import Current
from pronto_jax.missions import build, mintime, multistart as ms, plan, solve_mission
from pronto_jax.missions.file import loads_mission, mission_to_toml
from pronto_jax.missions.spec import Mission, Obstacle, Tuning, Vehicle
from pronto_jax.vehicles import medusa

N = 150


def energy_wh(u, T):
    """ZOH energy of one vehicle's propeller speeds ``u (N, 2)`` (the power polynomials)."""
    p = medusa.MedusaParams()
    h = T / u.shape[0]
    P = 0.0
    for j, coeffs in enumerate((p.I_ps_coeffs, p.I_sb_coeffs)):
        i = np.polyval(coeffs, u[:, j])
        P = P + (p.R_a * i + p.K_e * 2 * np.pi * u[:, j]) * i
    return h * float(np.sum(P)) / 3600.0


def ipopt_from(mission, bumps):
    """IPOPT on PRONTO's final barrier problem, started from the guess with these bumps."""
    from pronto_bench import peers
    prob = build.build_problem(mission)
    peer = peers.ipopt_peer(mission, prob, mode="barrier", eps=mission.tuning.eps_end,
                            delta=mission.tuning.delta_end, objective="energy")
    g = build.guess(mission, mission.T, bumps=bumps)
    r = peer.solve(x_guess=np.asarray(g[0]), u_guess=np.asarray(g[1]))
    assert r.success, r.status
    return r, energy_wh(r.u, mission.T)


def y_at_closest(x, center):
    k = np.argmin(np.hypot(x[:, 0] - center[0], x[:, 1] - center[1]))
    return x[k, 1]


def two_obstacles():
    """Example 1's current; one obstacle just above the route, one just below it."""
    return Mission(vehicles=(Vehicle((40.0, 0.0, math.pi), (0.0, 0.0, math.pi)),), objective="energy", T=35.0, N=N,
                   current=Current.shear_tanh(-0.8),
                   obstacles=(Obstacle((28.0, 2.0), 1.0, 0.5), Obstacle((12.0, -1.0), 1.0, 0.5)), name="two")


# -- candidates ------------------------------------------------------------------------------------
def test_candidates_distinct_classes_first():
    m = two_obstacles()
    decs = ms.decisions(m)
    assert [d.o for d in decs] == [0, 1]
    # the default guess passes below obstacle 1 (centre above the route) and above obstacle 2
    assert ms.class_words(m, decs, [d.default for d in decs]) == "obstacle 1 below / obstacle 2 above"
    _, starts = ms.starts_of(m, 8)
    assert len(starts) == 8
    assert starts[0].kind == "default" and starts[0].bumps is None
    classes = [s.sides for s in starts[:4]]
    assert len(set(classes)) == 4  # all four classes before any variant
    assert [s.kind for s in starts[4:]] == ["wider"] * 4
    # one decision flipped before two
    assert sum(a != b for a, b in zip(classes[1], classes[0])) == 1
    assert sum(a != b for a, b in zip(classes[3], classes[0])) == 2
    # four classes, three starts: the roadmap's cheapest (issue 33; the two below obstacle 2, in the
    # adverse current, cost over roadmap.COST_RATIO times the cheapest and are ranked out)
    _, three = ms.starts_of(m, 3)
    assert [s.kind for s in three] == ["roadmap"] * len(three) and [s.rank for s in three] == [1, 2]
    assert len({s.sides for s in three}) == 2 and {s.sides for s in three} < set(classes)
    _, one = ms.starts_of(m, 1)
    assert [s.kind for s in one] == ["default"]
    # a far obstacle (outside the corridor) is no decision
    far = m.replace(obstacles=(Obstacle((20.0, 30.0), 1.0, 0.5),))
    assert ms.decisions(far) == [] and not ms.applies(far)
    # each class's guess really passes its obstacles on the side it names
    for s in starts[1:4]:
        x, _ = build.guess(m, m.T, bumps=s.bumps)
        x = np.asarray(x)
        for d, side in zip(decs, s.sides):
            c = m.obstacles[d.o].center
            assert (y_at_closest(x, c) < c[1]) == (side > 0)  # starboard of a route to -x is -y


def test_pairs_give_way_both_ways():
    m = examples.example3("time", N=100)
    decs = ms.decisions(m)
    assert [(d.kind, d.i, d.j) for d in decs] == [("pair", 0, 1)]
    assert ms.class_words(m, decs, [+1]) == "vehicles 1-2 give way to starboard"
    assert ms.class_words(m, decs, [-1]) == "vehicles 1-2 give way to port"


def test_starts_validation_and_file_key():
    with pytest.raises(ValueError, match="tuning starts"):
        Tuning(starts=0)
    with pytest.raises(ValueError, match="starts"):
        ms.resolve_starts(examples.example2(), 0)
    with pytest.raises(ValueError, match="starts"):
        solve_mission(examples.example2(), starts=1.5)
    m = examples.example2().replace(tuning=Tuning(starts=3))
    text = mission_to_toml(m)
    assert "starts = 3" in text
    assert loads_mission(text).tuning.starts == 3
    with pytest.raises(ValueError, match="tuning.starts"):
        loads_mission(text.replace("starts = 3", "starts = 0"))
    assert not ms.applies(examples.example2(), 1)  # one start: today's single solve
    assert not ms.applies(examples.example1("energy"))  # no obstacle, one vehicle: nothing to choose


# -- Example 2 -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ex2():
    before = ms.TRACE_COUNT["multistart"]
    res = solve_mission(examples.example2(N=N))
    return res, ms.TRACE_COUNT["multistart"] - before


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_example2_passes_above_at_the_best_ipopt_energy(ex2):
    res, _ = ex2
    m = examples.example2(N=N)
    assert res.valid, res.message
    c = m.obstacles[0].center
    x = res.x[0]
    assert y_at_closest(x, c) > c[1] + m.obstacles[0].clearance_radius - 1e-6  # above the obstacle
    # IPOPT started on either side: the default guess (below) and a broad arc above
    below, e_below = ipopt_from(m, None)
    above, e_above = ipopt_from(m, [[(-6.0, 0.5, 0.3)]])  # starboard is -y on a route to -x
    assert y_at_closest(below.x, c) < c[1] < y_at_closest(above.x, c)
    assert e_above < 0.9 * e_below  # the class matters: passing above saves >10 %
    best = min(e_below, e_above)
    assert res.total_energy_wh <= 1.01 * best
    assert abs(res.total_energy_wh - energy_wh(res.u[0], m.T)) < 1e-9
    # the default start takes the costlier class; every start is reported
    cands = res.candidates
    assert cands[0].kind == "default" and cands[0].route == "obstacle 1 below"
    assert sum(c.chosen for c in cands) == 1
    chosen = next(c for c in cands if c.chosen)
    assert chosen.route == "obstacle 1 above" and chosen.valid and chosen.grid == "full"
    assert chosen.energy_wh == pytest.approx(res.total_energy_wh, rel=1e-12)
    assert {c.route for c in cands} == {"obstacle 1 below", "obstacle 1 above"}
    s = res.summary()
    assert [d["route"] for d in s["candidates"]] == [c.route for c in cands]
    json.dumps(s)  # JSON-ready


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_example2_one_program_for_the_mission_shape(ex2):
    res, traces = ex2
    assert traces <= 1
    before = ms.TRACE_COUNT["multistart"]
    # other numbers, same shape: the obstacle elsewhere, another T
    m = examples.example2(N=N, T=38.0).replace(obstacles=(Obstacle((18.0, 2.0), 1.0, 0.5),))
    other = ms.solve_energy(m)
    assert ms.TRACE_COUNT["multistart"] == before
    assert other.valid, other.message
    assert len(other.candidates) == len(res.candidates)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_map_draws_the_candidates_faint(ex2):
    import matplotlib
    matplotlib.use("Agg")
    from pronto_jax.app import plot
    res, _ = ex2
    fig = plot.mission_map(res)
    lines = [ln for ln in fig.axes[0].lines if ln.get_gid() == "candidate"]
    assert len(lines) == len(res.candidates) - 1
    assert all(ln.get_alpha() < 0.5 for ln in lines)
    fig2 = plot.mission_map(res, candidates=False)
    assert not [ln for ln in fig2.axes[0].lines if ln.get_gid() == "candidate"]


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_cli_starts_and_summary(ex2, tmp_path, capsys):
    from pronto_jax.app import cli
    out = tmp_path / "ex2"
    rc = cli.main(["solve", "example2", "--N", str(N), "--starts", "8", "--out", str(out), "--quiet"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["energy_wh"] == pytest.approx(ex2[0].total_energy_wh, rel=1e-9)
    assert len(s["candidates"]) == len(ex2[0].candidates)
    assert {"start", "route", "cost", "energy_wh", "T", "valid", "status"} <= set(s["candidates"][0])
    assert cli.main(["solve", "example2", "--N", str(N), "--starts", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--starts" in capsys.readouterr().err


# -- two obstacles -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_two_obstacles_best_class_against_ipopt_in_each():
    m = two_obstacles()
    res = ms.solve_energy(m)
    assert res.valid, res.message
    (a, b) = m.obstacles
    runs = []
    for yA in (a.center[1] + 2.5, a.center[1] - 2.5):
        for yB in (b.center[1] + 2.5, b.center[1] - 2.5):
            r, e = ipopt_from(m, [[(-yA, 0.3, 0.2), (-yB, 0.7, 0.2)]])
            runs.append((e, y_at_closest(r.x, a.center) > a.center[1], y_at_closest(r.x, b.center) > b.center[1]))
    best = min(runs)
    assert res.total_energy_wh <= 1.01 * best[0]
    # PRONTO from the default guess alone ends below obstacle 1 and above obstacle 2, >10 % costlier
    single = plan.solve_energy(m)
    assert single.valid, single.message
    assert y_at_closest(single.x[0], a.center) < a.center[1]
    assert y_at_closest(single.x[0], b.center) > b.center[1]
    assert single.total_energy_wh > 1.1 * best[0]
    words = f"obstacle 1 {'above' if best[1] else 'below'} / obstacle 2 {'above' if best[2] else 'below'}"
    assert ms.chosen_route(res) == words
    assert res.candidates[0].route == "obstacle 1 below / obstacle 2 above" != words
    x = res.x[0]
    assert (y_at_closest(x, a.center) > a.center[1]) == best[1]
    assert (y_at_closest(x, b.center) > b.center[1]) == best[2]


# -- Example 3 -------------------------------------------------------------------------------------
@pytest.mark.slow
def test_example3_both_ways_of_giving_way():
    m = examples.example3("energy", T=36.0).replace(N=100)
    res = ms.solve_energy(m, starts=2)
    assert res.valid, res.message
    polished = [c for c in res.candidates if c.grid == "full"]
    assert {c.route for c in polished} == {"vehicles 1-2 give way to starboard", "vehicles 1-2 give way to port"}
    assert all(c.valid for c in polished)
    assert res.total_energy_wh <= min(c.energy_wh for c in polished) * (1 + 1e-12)
    # the two ways mirror each other (no current): the same energy
    e = sorted(c.energy_wh for c in polished)
    assert e[1] - e[0] <= 1e-3 * e[1]
    # the plan really gives way as its class says: vehicle 2 passes on vehicle 1's port (+y here)
    k = np.argmin(np.hypot(*(res.x[0, :, :2] - res.x[1, :, :2]).T))
    d = res.x[1, k, :2] - res.x[0, k, :2]
    # vehicle 1 heads +x, its starboard is +y: vehicle 2 on its port side (-y) = both gave way to starboard
    assert ms.chosen_route(res).endswith("to starboard" if d[1] < 0 else "to port")
    # minimum time: every start with T free (no search), the fastest class polished; no slower
    # than the default start's search over T (whose resolution leaves T above the optimum)
    tm = examples.example3("time").replace(N=200)
    fast = ms.solve_time(tm, starts=2)
    single = mintime.solve_time(tm, strategy="bisect")
    assert fast.valid and single.valid
    assert fast.T <= single.T + 1e-9 and fast.searched_T is None and fast.solves <= 2
    assert {c.route for c in fast.candidates} == {"vehicles 1-2 give way to starboard", "vehicles 1-2 give way to port"}
    assert [c.grid for c in fast.candidates if c.chosen] == ["full"]


# -- pronto-bench's figure -------------------------------------------------------------------------
def test_bench_target_and_table():
    from pronto_bench import multistart as mb
    r = dict(case="example2-energy", N=500, starts=8, coarse=10, coarse_N=50, polish=2, ratio=3.9, cpu_ratio=3.5,
             one_warm_s=0.4, multi_warm_s=1.56, one_warm_cpu_s=0.3, multi_warm_cpu_s=1.05, one_compile_s=30.0,
             multi_compile_s=70.0, traces_first=1, traces_after=0, one_energy_wh=0.756, one_route="obstacle 1 below",
             multi_energy_wh=0.651, multi_route="obstacle 1 above",
             candidates=[dict(index=0, kind="default", start="obstacle 1 below", route="obstacle 1 below",
                              grid="coarse", energy_wh=0.75, valid=None, status="converged", chosen=False),
                         dict(index=2, kind="wider", start="obstacle 1 above", route="obstacle 1 above",
                              grid="full", energy_wh=0.651, valid=True, status="converged", chosen=True)])
    assert mb.target(None) is None
    assert mb.target(r)["met"] is True
    assert mb.target(dict(r, ratio=4.1))["met"] is False
    assert mb.target(dict(r, traces_after=1))["met"] is False  # a recompile for the same shape
    assert mb.target(dict(r, traces_first=3))["met"] is False  # a program of its own beside the single plan's
    md = "\n".join(mb.markdown_lines(r))
    assert "3.90x" in md and "| 2 | wider | obstacle 1 above | obstacle 1 above | full | 0.6510 | yes" in md
    assert "kept" in md and mb.markdown_lines(None) == []


@pytest.mark.slow
def test_every_start_on_the_full_grid_in_chunks():
    """The batched program (mode="vmap"), coarse=1 (no coarse grid): every start solved and verified on
    the full grid; 12 starts run as vmap-ped chunks of 8 on a CPU (jax.lax.map); the same class and
    IPOPT's energy."""
    m = examples.example2(N=100)
    res = ms.solve_energy(m, starts=12, coarse=1, mode="vmap")
    assert res.valid, res.message
    assert all(c.grid == "full" and c.valid is not None for c in res.candidates)
    assert len(res.candidates) == len([s for s in ms.starts_of(m, 12)[1] if s.kind != "padding"])
    valid = [c.energy_wh for c in res.candidates if c.valid]
    assert res.total_energy_wh <= min(valid) * (1 + 1e-9)
    c = m.obstacles[0].center
    assert y_at_closest(res.x[0], c) > c[1]
    _, e_above = ipopt_from(m, [[(-6.0, 0.5, 0.3)]])
    assert res.total_energy_wh <= 1.01 * e_above
