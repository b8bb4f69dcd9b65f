"""The sides of land as multi-start decisions (pronto_jax.missions.multistart, kind "land").

A synthetic gridded current with an island (NaN cells): the straight route runs north across the
island off its centre, so the smaller bump of the default guess (build.lateral_offsets) takes the
route round the island's east side, where the current runs south, against it; on the west side it
runs north, with it.  Fast tests: the decision, its guesses (clear of land, on the side they name,
as the host's distance to the file's land and the geometry say), the class bits of a plan, the
words, and that missions without land keep their decisions.  The slow test solves both sides on
their own (one single plan from each side's guess) and checks that the multi-start returns the
cheaper one, which is not the default guess's.
"""
import numpy as np
import pytest

from pronto_jax.app import examples
from pronto_jax.missions import build, multistart as ms, plan
from pronto_jax.missions.file import load_mission
from pronto_jax.ocean import synthetic

ISLAND = ((100.0, -6.0), 22.0)  # centre (x north, y east) m, radius: the route at y = 4 m crosses it east of its centre
U = 0.3  # m/s: north on the west side, south on the east side

MISSION = """
[mission]
name = "land_sides"
objective = "energy"
T = 220.0
N = 220

[geo]
origin = [38.66, -9.33]
land_safety = 3.0

[current]
kind = "grid"
file = "island.nc"

[[vehicles]]
name = "solo"
start = [10.0, 4.0, 0.0]
goal = [190.0, 4.0, 0.0]

[tuning]
starts = 2
"""


def _flow(x, y, t):
    return -U * np.tanh((y - ISLAND[0][1]) / 12.0) + 0.0 * x, 0.0 * y


def _land(x, y):
    (cx, cy), r = ISLAND
    return (x - cx) ** 2 + (y - cy) ** 2 < r * r


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    folder = tmp_path_factory.mktemp("land_sides")
    synthetic.write_cf_netcdf(folder / "island.nc", _flow, x_range=(-20.0, 220.0), y_range=(-90.0, 70.0),
                              shape=(61, 41), times_s=(0.0, 3600.0), land=_land)
    (folder / "land_sides.toml").write_text(MISSION)
    return load_mission(folder / "land_sides.toml")


def _side_of(path, mark):
    """+1 where the path (n, 2), abreast of the mark (the same x, the route runs north), lies east of it."""
    k = int(np.argmin(np.abs(path[:, 0] - mark[0])))
    return 1 if path[k, 1] > mark[1] else -1


def test_the_straight_route_crossing_land_is_a_decision_with_both_sides(mission):
    decs = ms.decisions(mission)
    assert [d.kind for d in decs] == ["land"]
    (d,) = decs
    field = mission.current.field
    assert field.distance_to_land(*d.mark) < 0  # the mark lies in the land, on the straight route
    assert abs(d.mark[1] - 4.0) < 1e-9
    # the default side is the smaller bump's: east (starboard of a route north), nearer the island's edge
    amps = {side: d.bumps[side][0][1][0] for side in (1, -1)}
    assert d.default == 1 and abs(amps[1]) < abs(amps[-1])
    _, starts = ms.starts_of(mission, 2)
    assert [s.kind for s in starts] == ["default", "class"] and [s.sides for s in starts] == [(1,), (-1,)]
    for st in starts:
        x, _ = ms.start_guess(mission, mission.T, st)
        path = np.asarray(x)[:, :2]
        # clear of land (the host's distance to the file's land: the constraint's own spline), on its side
        assert min(field.distance_to_land(*q) for q in path) >= mission.land_safety
        assert _side_of(path, d.mark) == st.sides[0]
        assert ms.plan_sides(mission, decs, x) == st.sides
    words = [ms.class_words(mission, decs, s.sides) for s in starts]
    assert words[0].startswith("passes east of the land") and words[1].startswith("passes west of the land")
    assert ms.applies(mission)


def test_missions_without_land_have_no_land_decisions():
    for name in ("example2", "example3"):
        m = examples.get(name)
        decs = ms.decisions(m)
        assert decs and all(d.kind in ("obstacle", "pair") for d in decs)
        assert ms.land_marks(m, decs) is None
        st = build.structure_of(m)
        assert ms.n_bits(st) == m.n_vehicles * st.n_obstacles + (len(build.pairs(m.n_vehicles)) if st.collisions else 0)


def test_land_bits_follow_the_path_not_the_guess(mission):
    """A path abreast of the mark on either side reads that side, whatever else it does (traced too)."""
    import jax.numpy as jnp

    decs = ms.decisions(mission)
    st = build.structure_of(mission)
    stbd = ms._routes(mission, None, None)[4]
    land = ms.land_marks(mission, decs)
    s = np.linspace(0.0, 1.0, 101)
    for side in (1, -1):
        y = 4.0 + side * 40.0 * np.sin(np.pi * s)  # round the island, a wide swing
        x = np.zeros((s.size, build.NX))
        x[:, 0], x[:, 1] = 10.0 + 180.0 * s, y
        for xp in (np, jnp):
            bits = ms._class_bits(st, None, xp.asarray(x), stbd, xp=xp, land=land)
            assert bool(np.asarray(bits)[decs[0].slot]) == (side > 0)


@pytest.mark.slow
def test_the_multi_start_takes_the_cheaper_side_of_the_island(mission):
    """Each side solved on its own (a single plan from that side's guess): the west costs less, and
    the multi-start returns that plan, valid, off land, west of the island."""
    (d,) = ms.decisions(mission)
    alone = {}
    for side in (1, -1):
        g = build.guess(mission, mission.T, bumps=[[b for _, b in d.bumps[side]]])
        alone[side] = plan.solve_energy(mission, guess=g)
        assert alone[side].valid, alone[side].message
        assert _side_of(np.asarray(alone[side].x)[0, :, :2], d.mark) == side
    assert alone[-1].energy_wh < 0.9 * alone[1].energy_wh  # the default guess's side (east) is the costlier
    res = ms.solve_energy(mission)
    assert res.valid, res.message
    assert "west of the land" in ms.chosen_route(res)
    assert _side_of(np.asarray(res.x)[0, :, :2], d.mark) == -1
    assert res.energy_wh == pytest.approx(alone[-1].energy_wh, rel=1e-3)
    assert res.min_land_clearance_m >= 0


@pytest.mark.slow
def test_minimum_time_tries_both_sides_each_with_its_own_T(mission):
    """Minimum time through the same multi-start: each side's start solved with its own T free; the
    plan is the faster side's (west, with the current), valid, and its T the smallest of the two."""
    m = mission.replace(objective="time", T=None, T_bounds=(120.0, 240.0), N=400)
    (d,) = ms.decisions(m)
    res = ms.solve_time(m)
    assert res.valid, res.message
    sides = {}
    for c in res.candidates:
        assert c.status == "converged"
        sides[_side_of(np.asarray(c.x)[0, :, :2], d.mark)] = c.T
    assert set(sides) == {1, -1} and sides[-1] < sides[1]
    assert res.T == pytest.approx(sides[-1], rel=1e-3)
    assert "west of the land" in ms.chosen_route(res)
    assert _side_of(np.asarray(res.x)[0, :, :2], d.mark) == -1
