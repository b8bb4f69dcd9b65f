"""The four reference scenarios: what a user expects to see.

Examples 1 and 2 are solved once per run by the session fixtures ``ex1_time``, ``ex1_energy``
and ``ex2_energy`` (conftest.py), which other modules check too.
"""
import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.missions import formation_places, plan, solve_energy, solve_mission, solve_time, tradeoff
from pronto_jax.vehicles import medusa


def assert_rps_within_limits(res):
    assert res.rps_min >= 1.0 - 1e-9 and res.rps_max <= 75.0 + 1e-9


def test_example1_minimum_time(ex1_time):
    res, traces = ex1_time
    assert res.valid, res.message
    # IPOPT with hard terminal constraints: 21.0 s; a plan may stop 0.5 m short
    assert 20.5 <= res.T <= 21.7
    assert res.x[0, :, medusa.IY].max() > 0.5  # climbs to ride the favourable current
    assert_rps_within_limits(res)
    # the T just below the answer was searched and found not valid (a real bracket)
    Ts, ok = res.searched_T, res.searched_valid
    assert not ok[(Ts < res.T - 1e-9) & (Ts > res.T - 0.3)].any()
    # every T of the search (bisection on a CPU, batches on an accelerator) ran in ONE compiled
    # program: at most one trace (none when an earlier test compiled it), not one per solve
    assert len(Ts) >= 3
    assert traces <= 1


def test_example1_minimum_energy(ex1_energy, ex1_time):
    res = ex1_energy
    assert res.valid, res.message
    assert res.x[0, :, medusa.IY].max() > 0.5
    assert_rps_within_limits(res)
    # the energy-optimal path makes a wider, gentler curve than the time-optimal one
    assert res.x[0, :, medusa.IY].max() > ex1_time[0].x[0, :, medusa.IY].max()
    # energy from the summary equals the trapezoid-free ZOH sum of the power polynomials
    h = res.t[1] - res.t[0]
    p = medusa.MedusaParams()
    n = res.u[0]
    i_ps = np.polyval(p.I_ps_coeffs, n[:, 0])
    i_sb = np.polyval(p.I_sb_coeffs, n[:, 1])
    P = (p.R_a * i_ps + p.K_e * 2 * np.pi * n[:, 0]) * i_ps + (p.R_a * i_sb + p.K_e * 2 * np.pi * n[:, 1]) * i_sb
    assert abs(h * P.sum() / 3600 - res.total_energy_wh) <= 1e-9 * res.total_energy_wh


@pytest.mark.slow  # a batched program of its own (compile and five solves at N = 500)
def test_example1_tradeoff(ex1_energy):
    res = ex1_energy
    curve = tradeoff(examples.example1("energy"), np.array([23.0, 28.0, 33.0, 38.0, 43.0]))
    assert curve["valid"].all(), curve
    assert np.all(np.diff(curve["energy_wh"]) < 0), curve  # energy falls as T grows
    assert abs(curve["energy_wh"][2] - res.total_energy_wh) <= 1e-6 * res.total_energy_wh


def test_example2_goes_round_the_obstacle(ex2_energy):
    res = ex2_energy
    assert res.valid, res.message
    assert res.min_obstacle_clearance_m >= 0 and res.min_obstacle_clearance_resim_m >= 0
    # it passes close to the obstacle (it stands across the Example 1 path)
    assert res.min_obstacle_clearance_m < 0.5
    ex1_35 = solve_energy(examples.example1("energy", T=35.0))
    assert ex1_35.valid
    assert res.total_energy_wh > ex1_35.total_energy_wh
    assert_rps_within_limits(res)


@pytest.mark.slow  # two compiles of the two-vehicle programs and a search at N = 400
def test_example3_vehicles_give_way():
    res = solve_time(examples.example3("time"))
    assert res.valid, res.message
    assert res.min_vehicle_separation_m >= 3.0 and res.min_vehicle_separation_resim_m >= 3.0
    assert np.all(res.terminal_position_error_m <= 0.5)
    # the symmetric guess was broken: each vehicle bent off to its own starboard side
    assert res.x[0, :, medusa.IY].max() > 1.0 and res.x[1, :, medusa.IY].min() < -1.0
    energy = solve_energy(examples.example3("energy", T=examples.EXAMPLE3_ENERGY_RATIO * res.T))
    assert energy.valid, energy.message
    assert energy.min_vehicle_separation_m >= 3.0 and energy.min_vehicle_separation_resim_m >= 3.0
    assert energy.total_energy_wh < res.total_energy_wh
    assert_rps_within_limits(energy)


@pytest.mark.slow
@pytest.mark.xdist_group("example4-legs")  # the chain's programs, also compiled by test_route's minimum time
def test_example4_formation_square():
    """The thesis's leg-by-leg chain (the route, the default, is tests/test_route.py's)."""
    res = solve_mission(examples.example4(mode="legs"))
    assert len(res.legs) == 4
    assert res.valid, res.message
    assert res.min_vehicle_separation_m >= 3.0 and res.min_vehicle_separation_resim_m >= 3.0
    assert abs(res.T - sum(leg.T for leg in res.legs)) < 1e-9
    # the formation holds on the straight first leg (followers start at their places)
    m = examples.example4(mode="legs")
    leg = res.legs[0]
    for k in range(0, leg.x.shape[1], 10):
        target = formation_places(leg.x[0, k, :3], m.formation.offsets)
        assert np.linalg.norm(leg.x[1:, k, :2] - target[1:], axis=1).max() < 0.1
    # every leg ends with the followers at their places (valid: within 0.5 m)
    assert all(np.all(leg.terminal_position_error_m <= 0.5) for leg in res.legs)


@pytest.mark.slow  # a batched program of its own: its compile and eight solves at N = 500
@pytest.mark.xdist_group("example1")  # the bisection reuses the compiled search of ex1_time
def test_minimum_time_strategies_agree(tmp_path, monkeypatch):
    """Bisection (one solve at a time) and the batched search reach the same bracket."""
    import jax
    from pronto_jax.runtime import exec_cache
    mis = examples.example1("time")
    batch = 4
    lo, hi = mis.T_bounds
    # nothing compiled yet: an empty executable cache, and JAX's own caches of traces cleared
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    jax.clear_caches()
    before = dict(plan.TRACE_COUNT)
    res_b = solve_time(mis, batch=batch, strategy="batch")
    res_s = solve_time(mis, batch=batch, strategy="bisect")
    assert res_b.valid and res_s.valid
    # one compiled program per strategy, traced exactly once, whatever the number of T solved:
    # two batches (coarse and refinement) in one, every bisection step in the other
    assert len(res_b.searched_T) == 2 * batch and len(res_s.searched_T) >= 3
    assert plan.TRACE_COUNT["batch"] - before["batch"] == 1
    assert plan.TRACE_COUNT["single"] - before["single"] == 1
    exec_cache.clear_memory()
    resolution = (hi - lo) / ((batch - 1) * batch)
    # each answer is valid and the other strategy found a T within one resolution below it invalid
    assert abs(res_b.T - res_s.T) <= resolution + 1e-9
    for res in (res_b, res_s):
        Ts, ok = np.asarray(res.searched_T), np.asarray(res.searched_valid)
        assert ok[np.isclose(Ts, res.T)].all()
        assert not ok[Ts < res.T - 1e-9].any()  # nothing valid below the answer (validity monotone here)
        assert (~ok & (Ts >= res.T - resolution - 1e-9)).any()  # a real bracket
    assert len(res_s.searched_T) <= batch + int(np.ceil(np.log2(batch)))


@pytest.mark.parametrize("strategy", ["fast", "", None, 3])
def test_minimum_time_rejects_an_unknown_strategy(strategy):
    with pytest.raises(ValueError, match="strategy"):
        solve_time(examples.example1("time", N=100), strategy=strategy)


def test_coarse_factor_is_the_largest_that_leaves_80_steps():
    import dataclasses

    from pronto_jax.missions import build

    def with_coarse(N, k):
        m = examples.example1("energy", T=33.0, N=N)
        return dataclasses.replace(m, tuning=dataclasses.replace(m.tuning, coarse=k))

    assert build.coarse_factor(examples.example1("energy", T=33.0)) == 5  # the default tuning: up to 5
    assert build.coarse_factor(with_coarse(500, 1)) == 1  # off
    assert [build.coarse_factor(with_coarse(N, 5)) for N in (500, 400, 240, 160, 150, 97)] == [5, 5, 3, 2, 1, 1]
    assert build.coarse_factor(with_coarse(500, 4)) == 4
    # given T, the coarse step stays within half the RK4 limit of build.check_step (about 1.4 s here)
    assert build.coarse_factor(with_coarse(500, 5), T=33.0) == 5
    assert build.coarse_factor(with_coarse(200, 5)) == 2 and build.coarse_factor(with_coarse(200, 5), T=200.0) == 1
    with pytest.raises(ValueError, match="tuning coarse"):
        with_coarse(500, 0)


@pytest.mark.slow  # the coarse start's two programs of their own
def test_example1_energy_with_and_without_the_coarse_start_is_the_same_plan(ex1_energy):
    m = ex1_energy.mission  # the default tuning: a coarse start at N/5 once it is compiled
    fine = solve_energy(m, 33.0, coarse=True)
    direct = solve_energy(m, 33.0, coarse=False)
    assert fine.valid and fine.converged and direct.valid and direct.converged
    assert fine.iterations > int(fine.solution.iterations)  # the coarse solve's are counted
    assert direct.iterations == int(direct.solution.iterations)
    # the same optimum of the same full-grid problem, to the solver's tolerance
    assert float(direct.solution.cost) == pytest.approx(float(fine.solution.cost), rel=1e-8)
    # inputs within 0.05 rps (of 75): the last seconds' inputs barely change the cost
    np.testing.assert_allclose(direct.u, fine.u, atol=0.05)
    np.testing.assert_allclose(direct.energy_wh, fine.energy_wh, rtol=1e-6)
    # from the coarse optimum the full grid only polishes
    assert int(direct.solution.iterations) > int(fine.solution.iterations)
    # the default plan is one of the two, to the last digit (which one: this run's cache)
    assert any(np.array_equal(ex1_energy.x, r.x) for r in (fine, direct))


def test_bisect_search_brackets_the_smallest_valid_T():
    """plan.bisect_search on a validity known in closed form (T >= 17.3 valid, and a very long T
    failing): the answer is valid, within the resolution above 17.3; the outcomes at the bounds."""
    calls = []

    def at(T):
        calls.append(T)
        return f"plan at {T}", 17.3 <= T <= 40.0

    lo, hi, batch = 10.0, 50.0, 5
    T, found, outcome = plan.bisect_search(at, lo, hi, batch)
    resolution = (hi - lo) / ((batch - 1) * batch)
    assert outcome == "found" and found == f"plan at {T}"
    assert 17.3 <= T < 17.3 + resolution * (1 + 1e-9)
    assert calls[:2] == [10.0, 20.0] and len(calls) == 2 + 3  # the coarse grid to 20, then 3 halvings of 10 s
    assert plan.bisect_search(lambda T: (T, True), lo, hi, batch) == (lo, lo, "at lower bound")
    assert plan.bisect_search(lambda T: (T, False), lo, hi, batch) == (hi, hi, "none")
