"""The multi-start as a sweep of one compiled program (issues 27 and 36).

Minimum time with a multi-start is one free-final-time solve per start (no search over T), and
its T is checked against IPOPT's free-final-time optimum of the same discrete problem started
in every class (benchmarks/peers.py's transcription, hard constraints and the same terminal
tolerances); minimum energy keeps the cheapest class even where its first polish lands outside
a constraint, checked against IPOPT with hard constraints started in that class.
"""
import math

import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.ocean.currents import Current
from pronto_jax.missions import build, mintime, multistart as ms
from pronto_jax.missions.file import loads_mission
from pronto_jax.missions.spec import Mission, Obstacle, Vehicle

PI = math.pi


def ipopt_best_T(mission):
    """IPOPT's smallest free-final-time optimum over starts in every class (the multi-start's
    default and class guesses, or the roadmap's classes where the multi-start takes those), and
    the T of each start that converged."""
    from pronto_bench import peers
    peer = peers.ipopt_free_time_peer(mission)
    T0 = mintime.initial_T(mission)
    _, starts = ms.starts_of(mission, mission.tuning.starts)
    Ts = []
    for st in starts:
        if st.kind not in ("default", "class", "roadmap"):
            continue
        gx, gu = (np.asarray(a) for a in ms.start_guess(mission, T0, st))
        r = peer.solve(T=T0, x_guess=gx, u_guess=gu)
        if r.success:
            Ts.append(float(r.T))
    assert Ts, "IPOPT converged from no start"
    return min(Ts), Ts


def turn_around():
    """One vehicle turning back in a shear current, an obstacle inside the turn's way.  (With
    T_bounds = (10, 60) the free-time solves start at T = 35 s and diverge, every start alike, and
    the search over T runs instead: mintime's start at the middle of the bounds.)"""
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (0.0, 12.0, PI)),), objective="time", T_bounds=(10.0, 30.0),
                   N=200, current=Current.shear_tanh(-0.5), obstacles=(Obstacle((2.0, 6.0), 1.0, 0.5),),
                   name="turn-around")


def crossing_with_obstacle():
    """Two vehicles crossing at right angles, an obstacle near the crossing."""
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (30.0, 0.0, 0.0)),
                             Vehicle((15.0, -15.0, PI / 2), (15.0, 15.0, PI / 2))),
                   objective="time", T_bounds=(15.0, 60.0), N=200, vehicle_distance=3.0,
                   obstacles=(Obstacle((20.0, 3.0), 1.0, 0.5),), name="crossing-obstacle")


def two_obstacles_uniform():
    """One vehicle past two obstacles either side of its route, in a uniform current."""
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (30.0, 0.0, 0.0)),), objective="time", T_bounds=(15.0, 60.0),
                   N=200, current=Current.uniform(0.1, 0.05),
                   obstacles=(Obstacle((10.0, 1.0), 1.0, 0.5), Obstacle((20.0, -1.0), 1.0, 0.5)), name="two-obstacles")


def head_on_swap():
    """Two vehicles swapping ends of one line in a shear current: who gives way to which side."""
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (30.0, 0.0, 0.0)), Vehicle((30.0, 1.0, PI), (0.0, 1.0, PI))),
                   objective="time", T_bounds=(15.0, 60.0), N=200, vehicle_distance=3.0,
                   current=Current.shear_tanh(-0.4), name="head-on")


TIME_MISSIONS = {
    "example3": lambda: examples.example3("time", N=200),
    "turn-around": turn_around,
    "crossing-obstacle": crossing_with_obstacle,
    "two-obstacles": two_obstacles_uniform,
    "head-on": head_on_swap,
}


@pytest.mark.slow
def test_wide_T_bounds_start_again_lower_instead_of_searching():
    """The turn-around with T_bounds (10, 60) s: from T = 35 s every free-time start diverges at
    its projection; the sweep starts again from a tenth of the way up (15 s) instead of bisecting T
    (42 solves) and finds the faster class, and one free-time solve of the default guess starts
    again the same way."""
    m = turn_around().replace(T_bounds=(10.0, 60.0))
    res = ms.solve_time(m)
    assert res.valid, res.message
    assert res.searched_T is None and res.solves <= 3 and "started again from T = 15 s" in res.message
    tight = ms.solve_time(turn_around())  # T_bounds (10, 30): converges from its middle
    assert abs(res.T - tight.T) <= 1e-3 * tight.T
    single = mintime.solve_free_time(m)
    assert single.valid and single.solves == 2 and "started again" in single.message
    assert single.T >= res.T - 1e-6 * res.T  # the multi-start's class is no slower


def test_minimum_time_multistart_is_two_calls_and_no_search():
    """Example 3 at N = 200: one sweep over the starts (T free in each) and one polish.  (At N = 100
    its free-time plans pass 2.99 m apart in the re-simulation, under the 3 m kept: not valid.)"""
    m = examples.example3("time", N=200)
    assert ms.applies(m)
    res = ms.solve_time(m)
    assert res.valid, res.message
    assert res.searched_T is None  # no search over T
    assert res.solves <= 2 and res.summary()["solves"] == res.solves
    assert res.starts == len(res.candidates) >= 2 and res.summary()["starts"] == res.starts
    lo, hi = m.T_bounds
    assert lo < res.T < hi
    assert float(res.solution.t[-1]) == pytest.approx(res.T, rel=1e-12)
    chosen = [c for c in res.candidates if c.chosen]
    assert len(chosen) == 1 and chosen[0].grid == "full" and chosen[0].T == pytest.approx(res.T, rel=1e-12)
    # the plan is the fastest of the classes the sweep solved (their coarse T, to the grid's accuracy)
    assert res.T <= min(c.T for c in res.candidates) * (1 + 2e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TIME_MISSIONS))
def test_minimum_time_multistart_matches_ipopt_best_class(name):
    m = TIME_MISSIONS[name]()
    assert ms.applies(m), "a mission with a class to choose"
    res = ms.solve_time(m)
    assert res.valid, res.message
    assert res.solves <= 2 and res.searched_T is None
    best, Ts = ipopt_best_T(m)
    assert abs(res.T - best) <= 3e-3 * best, (res.T, Ts)


# -- issue 36: the cheapest class kept ------------------------------------------------------------
ISSUE36 = """
[mission]
objective = "energy"
T = 24.83
N = 500
[current]
kind = "shear_tanh"
amplitude = -0.563
[[vehicles]]
start = [0.0, 0.0, -0.004537324106032248]
goal = [27.571, -0.125, -0.004537324106032248]
[[obstacles]]
center = [6.671, -1.881]
radius = 1.55
safety = 0.5
[[obstacles]]
center = [15.799, -0.727]
radius = 1.11
safety = 0.5
"""


def energy_wh(mission, u):
    """ZOH energy of every vehicle's propeller speeds ``u (V, N, 2)`` (the power polynomials)."""
    total = 0.0
    for v, uv in zip(mission.vehicles, u):
        p = v.params
        P = 0.0
        for j, coeffs in enumerate((p.I_ps_coeffs, p.I_sb_coeffs)):
            i = np.polyval(coeffs, uv[:, j])
            P = P + (p.R_a * i + p.K_e * 2 * np.pi * uv[:, j]) * i
        total += mission.T / uv.shape[0] * float(np.sum(P)) / 3600.0
    return total


def ipopt_energy_in_class(mission, words):
    """IPOPT (hard constraints) started from the multi-start's guess of the class ``words``."""
    from pronto_bench import peers
    decs, starts = ms.starts_of(mission, 2 ** 6)
    st = next(s for s in starts if s.kind in ("default", "class") and ms.class_words(mission, decs, s.sides) == words)
    prob = build.build_problem(mission)
    peer = peers.ipopt_peer(mission, prob, mode="hard", objective="energy")
    g = build.guess(mission, mission.T, bumps=st.bumps)
    r = peer.solve(x_guess=np.asarray(g[0]), u_guess=np.asarray(g[1]))
    assert r.success, r.status
    V = mission.n_vehicles
    return energy_wh(mission, np.asarray(r.u).reshape(-1, V, 2).transpose(1, 0, 2))


@pytest.mark.slow
def test_issue36_the_cheapest_class_is_polished_and_kept():
    m = loads_mission(ISSUE36)
    res = ms.solve_energy(m)
    assert res.valid, res.message
    cheapest = min(res.candidates, key=lambda c: c.cost)
    assert ms.chosen_route(res) == cheapest.route == "obstacle 1 below / obstacle 2 below"
    e_ipopt = ipopt_energy_in_class(m, cheapest.route)
    assert e_ipopt == pytest.approx(1.702, rel=1e-2)  # the issue's figure (IPOPT here: 1.7062 Wh)
    assert res.total_energy_wh <= 1.01 * e_ipopt
    assert abs(res.total_energy_wh - energy_wh(m, res.u)) < 1e-9


def random_mission(seed):
    """One vehicle on a 25-40 m route, one to four obstacles of 0.6-1.6 m near it, a shear or
    uniform current; the guess of every class on the grid's stable step."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(25.0, 40.0)
    k = int(rng.integers(1, 5))
    obstacles = []
    for s in np.sort(rng.uniform(0.2, 0.8, k)):
        obstacles.append(Obstacle((float(s * L), float(rng.uniform(-2.5, 2.5))), float(rng.uniform(0.6, 1.6)), 0.5))
    current = Current.shear_tanh(float(rng.uniform(-0.6, 0.6))) if rng.random() < 0.5 else \
        Current.uniform(float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.1, 0.1)))
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.0), (L, 0.0, 0.0)),), objective="energy", T=float(L / 1.1), N=400,
                   current=current, obstacles=tuple(obstacles), name=f"random{seed}")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 11, 19, 27])
def test_random_missions_keep_the_cheapest_coarse_class(seed):
    """The plan is in the class of the cheapest coarse candidate whenever that class polishes to a
    valid plan, and within 1 % of IPOPT's energy in the plan's class."""
    m = random_mission(seed)
    if not ms.applies(m):
        pytest.skip("nothing to choose")
    res = ms.solve_energy(m)
    if not res.valid:
        pytest.skip(f"no valid plan: {res.message}")
    coarse = [c for c in res.candidates if c.status == "converged" or c.grid == "full"]
    cheapest = min(coarse, key=lambda c: c.cost)
    polished_cheapest = [c for c in res.candidates if c.grid == "full" and c.route == cheapest.route]
    if not any(c.valid for c in polished_cheapest) and "was not polished to a valid plan" in res.message:
        pytest.skip("the cheapest class has no valid plan on the full grid")
    assert ms.chosen_route(res) == cheapest.route, res.message
    assert res.total_energy_wh <= 1.01 * ipopt_energy_in_class(m, ms.chosen_route(res))
