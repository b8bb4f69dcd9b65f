"""Forecast ensembles (pronto_jax.ocean.ensemble, synthetic ensembles, mission files) and robust plans
(pronto_jax.missions.robust): one reference flown in every member.

Fast tests check the files, the ensemble mean against the synthetic flows evaluated independently,
bad input, and that a mission without an ensemble builds the problem it built before.  The gradient
of the members' mean energy through a robust plan is checked against central differences of
re-solved plans on a small ensemble (analytic shear currents, so that it compiles quickly); the
double-gyre demonstration (8 members, an island, a crossing vessel) is slow.
"""
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.app import cli
from pronto_jax.missions import build, plan, robust
from pronto_jax.missions.file import MissionFileError, load_mission, loads_mission, mission_to_toml
from pronto_jax.missions.spec import Mission, Obstacle, Vehicle
from pronto_jax.ocean import ensemble as ens, synthetic
from pronto_jax.ocean.currents import Current
from pronto_jax.ocean.geo import Geo

ORIGIN = (38.66, -9.33)
GEO = Geo(ORIGIN)
SMALL = dict(shape=(21, 11), hours=0.5, count=4)

MISSION = """
[mission]
name = "ens"
objective = "energy"
T = 150.0
N = 200
{robust}

[geo]
origin = [38.66, -9.33]

[current]
kind = "grid"
{current}

[[vehicles]]
start = [200.0, 15.0, 0.0]
goal = [300.0, 85.0, 0.0]
"""


@pytest.fixture(scope="module")
def ensemble_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("ensemble")
    path = synthetic.make_ocean("double-gyre", d / "ens.nc", members=3, seed=7, **SMALL)
    return d, path


def _grid_nodes(field):
    X, Y = np.meshgrid(field.x, field.y, indexing="ij")
    return X, Y


def test_member_dimension_file_gives_each_perturbed_gyre_and_their_mean(ensemble_file):
    d, path = ensemble_file
    e = ens.load_ensemble(path, geo=GEO)
    assert len(e) == 3
    fns, land, _, _ = synthetic.ensemble("double-gyre", 3, seed=7)  # the same draws, evaluated here
    m0 = e.members[0]
    X, Y = _grid_nodes(m0)
    sea = ~m0.land
    for k, tk in enumerate(m0.t):
        truth = [f(X, Y, tk) for f in fns]
        for i, member in enumerate(e.members):
            np.testing.assert_allclose(member.u[sea, k], truth[i][0][sea], atol=1e-9)  # north -> x
            np.testing.assert_allclose(member.v[sea, k], truth[i][1][sea], atol=1e-9)
        mean_u = np.mean([tr[0] for tr in truth], axis=0)
        np.testing.assert_allclose(e.mean.u[sea, k], mean_u[sea], atol=1e-9)
    assert np.array_equal(e.mean.land, land(X, Y))  # the island, as in every member
    # the members differ (the spread is real) and the mean is none of them
    assert np.abs(e.members[0].u - e.members[1].u)[sea].max() > 0.02


def test_members_fitted_together_are_each_members_own_spline(ensemble_file, tmp_path):
    """Ensemble.currents() fits the members' splines in one pass (a trailing member axis); each is the
    spline CubicGrid.fit makes of that member alone.  A file read twice opens once for its dimensions,
    and again once it has changed."""
    from pronto_jax.ocean.fields import CubicGrid

    d, path = ensemble_file
    e = ens.load_ensemble(path, geo=GEO)
    for m, c in zip(e.members, e.currents()):
        alone = CubicGrid.fit((m.x, m.y, m.t), np.stack([m.u, m.v], axis=-1))
        np.testing.assert_allclose(np.asarray(c.params.uv.D), np.asarray(alone.D), rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.asarray(c.params.sdf.D), np.asarray(CubicGrid.fit((m.x, m.y), m.sdf).D),
                                   rtol=0, atol=1e-13)
    copy = tmp_path / "copy.nc"
    copy.write_bytes(open(path, "rb").read())
    assert ens.member_dim_of(copy) == "member"
    single = synthetic.make_ocean("double-gyre", tmp_path / "single.nc", **SMALL)
    copy.write_bytes(open(single, "rb").read())  # the same name, now without a member dimension
    assert ens.member_dim_of(copy) is None


def test_an_ensemble_read_again_comes_from_the_read_cache(ensemble_file, tmp_path, monkeypatch):
    """A second read of one ensemble file takes its members, mean and splines from the read cache (no
    NetCDF opened), equal to the first read's; a changed file is read again."""
    from pronto_jax.ocean import fields

    d, path = ensemble_file
    copy = tmp_path / "again.nc"
    copy.write_bytes(open(path, "rb").read())
    first = ens.load_ensemble(copy, geo=GEO)
    first.currents(), first.mean.params()
    target = ens._cache_file(os.fspath(copy), "ensemble", (None, None, None, None, None, GEO.origin))
    assert target is not None and os.path.exists(target)
    real_open = fields._open_netcdf

    def refuse(p):
        raise AssertionError(f"opened {p}")

    monkeypatch.setattr(fields, "_open_netcdf", refuse)
    again = ens.load_ensemble(copy, geo=GEO)
    assert len(again) == len(first) and again.source == first.source
    for a, b in list(zip(first.members, again.members)) + [(first.mean, again.mean)]:
        for name in ("x", "y", "t", "u", "v", "land", "sdf", "lat", "lon"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.source, a.time_origin, a.steady) == (b.source, b.time_origin, b.steady)
        np.testing.assert_array_equal(np.asarray(a.params().uv.D), np.asarray(b.params().uv.D))
        np.testing.assert_array_equal(np.asarray(a.params().sdf.D), np.asarray(b.params().sdf.D))
    monkeypatch.setattr(fields, "_open_netcdf", real_open)
    other = synthetic.make_ocean("double-gyre", tmp_path / "other.nc", members=3, seed=8, **SMALL)
    before = os.stat(copy).st_mtime_ns
    copy.write_bytes(open(other, "rb").read())
    os.utime(copy, ns=(before + 10**9, before + 10**9))  # a coarse file-system clock still sees the change
    changed = ens.load_ensemble(copy, geo=GEO)
    assert np.abs(changed.members[0].u - first.members[0].u).max() > 1e-6


def test_mission_file_reads_an_ensemble_either_way_and_writes_it_back(ensemble_file, tmp_path):
    d, path = ensemble_file
    m1 = loads_mission(MISSION.format(robust='robust = "mean"', current=f'file = "{path}"'))
    assert len(m1.ensemble) == 3 and m1.robust == "mean"
    assert m1.current.kind == "grid" and m1.current.field.source.startswith("mean of")
    # one file per member (the writer's single-field form): files = [...]
    fns, land, xr_, yr_ = synthetic.ensemble("double-gyre", 2, seed=3)
    paths = [synthetic.write_cf_netcdf(tmp_path / f"m{i}.nc", f, x_range=xr_, y_range=yr_, shape=SMALL["shape"],
                                       times_s=np.linspace(0.0, 1800.0, 4), land=land) for i, f in enumerate(fns)]
    files = "files = [" + ", ".join(f'"{p}"' for p in paths) + "]"
    m2 = loads_mission(MISSION.format(robust="", current=files))
    assert len(m2.ensemble) == 2 and m2.robust is None
    again = loads_mission(mission_to_toml(m1.replace(robust="worst")))
    assert len(again.ensemble) == 3 and again.robust == "worst"
    np.testing.assert_array_equal(again.current.field.u, m1.current.field.u)
    again2 = loads_mission(mission_to_toml(m2))
    assert len(again2.ensemble) == 2


def test_bad_ensembles_are_refused_naming_the_key(ensemble_file, tmp_path):
    d, path = ensemble_file
    single = synthetic.make_ocean("double-gyre", tmp_path / "one.nc", **SMALL)
    with pytest.raises(MissionFileError, match=r"mission\.robust: a robust plan needs a forecast ensemble"):
        loads_mission(MISSION.format(robust='robust = "mean"', current=f'file = "{single}"'))
    with pytest.raises(MissionFileError, match=r"mission\.robust: expected \"mean\" or \"worst\""):
        loads_mission(MISSION.format(robust='robust = "best"', current=f'file = "{path}"'))
    with pytest.raises(MissionFileError, match=r"current\.files: expected a list of at least 2"):
        loads_mission(MISSION.format(robust="", current=f'files = ["{single}"]'))
    with pytest.raises(MissionFileError, match=r"no dimension 'ensemble'"):
        loads_mission(MISSION.format(robust="", current=f'file = "{path}"\nensemble_dim = "ensemble"'))
    with pytest.raises(ens.FieldFileError, match=r"no member dimension"):
        ens.load_ensemble(single, geo=GEO)
    # another grid in one member
    other = synthetic.make_ocean("double-gyre", tmp_path / "coarse.nc", shape=(11, 6), hours=0.5, count=4)
    with pytest.raises(MissionFileError, match=r"on another grid"):
        loads_mission(MISSION.format(robust="", current=f'files = ["{single}", "{other}"]'))
    v = (Vehicle((0.0, 0.0, 0.0), (10.0, 0.0, 0.0)),)
    with pytest.raises(ValueError, match=r"^robust: a robust plan \('mean'\) needs a forecast ensemble"):
        Mission(vehicles=v, T=20.0, robust="mean")
    with pytest.raises(ValueError, match=r"^ensemble: expected members of one current kind"):
        Mission(vehicles=v, T=20.0, ensemble=(Current.uniform(0.1, 0.0), Current.shear_tanh(0.2)))
    with pytest.raises(ValueError, match=r"^robust: a robust plan is a minimum-energy plan"):
        Mission(vehicles=v, objective="time", T_bounds=(5.0, 30.0), robust="worst",
                ensemble=(Current.uniform(0.1, 0.0), Current.uniform(0.0, 0.1)))


def test_cli_refuses_robust_without_an_ensemble_in_one_line(tmp_path, capsys):
    rc = cli.main(["solve", "example1", "--T", "33", "--robust", "mean", "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--robust" in err[0] and "no forecast ensemble" in err[0]
    rc = cli.main(["make-ocean", "double-gyre", "--out", str(tmp_path / "e.nc"), "--members", "1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "--members" in err[-1]


def test_a_mission_without_an_ensemble_builds_the_problem_it_built_before(ensemble_file):
    d, path = ensemble_file
    m = loads_mission(MISSION.format(robust="", current=f'file = "{path}"'))
    plain = m.replace(ensemble=())
    a, b = build.build_problem(m), build.build_problem(plain)
    fa, la, ma, ca, _ = build.functions(build.structure_of(plain))
    assert (a.dynamics, a.running_cost, a.constraints) == (b.dynamics, b.running_cost, b.constraints) == (fa, la, ca)
    assert jax.tree.structure(a.params) == jax.tree.structure(b.params)
    assert "members" not in b.params and "gain" not in b.params


# -- the gradient through a robust plan --------------------------------------------------------------
@pytest.mark.slow  # a robust solve and its reverse-mode sensitivity compile: minutes of CPU on 2 cores
def test_gradient_of_the_members_mean_energy_matches_central_differences():
    """d(mean member energy)/d(obstacle centre y) through the robust plan (implicit differentiation at
    the optimum, pronto_jax.diff.sensitivity) against central differences of re-solved robust plans."""
    import pronto_jax as pj
    from pronto_jax.app import examples
    from pronto_jax.diff.sensitivity import replace_data, solve_differentiable

    mission = examples.example2(N=70)
    members = (Current.shear_tanh(-0.8 * 1.15), Current.shear_tanh(-0.8 * 0.85))  # mean: Example 2's -0.8
    base = build.build_problem(mission)
    mf = pj.solve(base, build.guess(mission, mission.T), options=build.options(mission))
    assert mf.status_name == "converged"
    prob, guess = robust.robust_problem(mission, members, mf.x, mf.u, mf.K, mode="mean")
    opts = robust.robust_options(mission, len(members), "mean").replace(tol=1e-14)
    sol = pj.solve(prob, guess, options=opts)
    assert sol.status_name == "converged"

    def with_centre(c):
        p = dict(prob.params)
        p["obstacles"] = p["obstacles"].at[0, 1].set(c)
        return replace_data(prob, params=p)

    warm = opts.replace(first_stage=-1)  # every re-solve at the optimum's own barrier (ε, δ), from it

    def mean_energy(c):
        pr = with_centre(c)
        s = solve_differentiable(pr, sol, options=warm)
        return jnp.mean(robust.member_energy_wh(pr, s.x, s.u))

    c0 = prob.params["obstacles"][0, 1]
    g = float(jax.grad(mean_energy)(c0))
    h = 1e-4
    vals = []
    for c in (c0 + h, c0 - h):
        pr = with_centre(c)
        s = pj.solve(pr, sol, options=warm)
        assert s.status_name == "converged"
        vals.append(float(jnp.mean(robust.member_energy_wh(pr, s.x, s.u))))
    fd = (vals[0] - vals[1]) / (2 * h)
    assert abs(g - fd) <= 1e-5 * abs(fd), (g, fd)
    assert abs(fd) > 0.1  # a real effect: the obstacle is on the members' way (Wh per m)


# -- the augmented problem, term by term (no solve) ------------------------------------------------
@pytest.fixture(scope="module")
def small_robust():
    from pronto_jax.app import examples

    mission = examples.example2(N=70)
    members = (Current.shear_tanh(-0.9), Current.shear_tanh(-0.7), Current.shear_tanh(-0.8))
    rng = np.random.default_rng(1)
    gx, gu = build.guess(mission, mission.T)
    K = rng.normal(size=(70, 2, 6))
    return mission, members, np.asarray(gx), np.asarray(gu), K, rng


def test_members_fly_the_plan_s_law_in_their_own_current(small_robust):
    """Each member's rows of the augmented dynamics are one Medusa in its current under
    u = U + K(t) (x_ref − x_i), K linear in t between the grid gains."""
    from pronto_jax.vehicles import medusa

    mission, members, gx, gu, K, rng = small_robust
    prob, _ = robust.robust_problem(mission, members, gx, gu, K, mode="mean")
    Z = jnp.asarray(np.concatenate([gx[5]] + [gx[5] + 0.1 * rng.normal(size=6) for _ in members]))
    U, h = jnp.asarray(gu[5]), mission.T / mission.N
    t = 5.3 * h  # between grid times 5 and 6
    Kt = 0.7 * K[5] + 0.3 * K[6]
    dz = np.asarray(prob.dynamics(Z, U, t, prob.params))
    vp = mission.vehicles[0].params
    for i, c in enumerate((mission.current,) + members):
        x = Z[6 * i:6 * (i + 1)]
        u = U if i == 0 else U + jnp.asarray(Kt) @ (Z[:6] - x)
        want = medusa.dynamics(x, u, t, vp, c.fn, c.params)
        np.testing.assert_allclose(dz[6 * i:6 * (i + 1)], np.asarray(want), rtol=1e-12, atol=1e-12)


def test_the_smooth_worst_is_a_log_sum_exp_of_the_member_costs(small_robust):
    mission, members, gx, gu, K, rng = small_robust
    prob, _ = robust.robust_problem(mission, members, gx, gu, K, mode="worst", temperature=0.3)
    p = prob.params
    xs = [gx[-1] + 0.3 * rng.normal(size=6) for _ in range(4)]
    e = rng.uniform(1.0, 3.0, size=3)
    Z = jnp.asarray(np.concatenate(xs + [e]))
    goal = np.asarray(mission.vehicles[0].goal)

    def m(x):  # the mission's terminal cost, written out
        d = x[:2] - goal[:2]
        return 100.0 * d @ d + 100.0 * 2.0 * (1.0 - np.cos(x[2] - goal[2]))

    J = np.array([e[i] + m(xs[i + 1]) for i in range(3)])
    want = 0.3 * np.log(np.mean(np.exp(J / 0.3))) + m(xs[0])
    np.testing.assert_allclose(float(prob.terminal_cost(Z, p)), want, rtol=1e-12)
    assert J.max() + m(xs[0]) >= want >= J.mean() + m(xs[0])


# -- the demonstration: the double-gyre ensemble with an island and a crossing vessel ---------------
MISSION_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions",
                            "gyre_ensemble.toml")


def test_route_classes_take_the_island_on_either_side():
    """The straight route of missions/gyre_ensemble.toml crosses the island: the classes are the default
    guess (build.guess's own side) and the other side, each guess clear of land by land_safety (the
    host's FITPACK distance) and abreast of the island's centre on opposite sides of the route."""
    mission = load_mission(MISSION_FILE).replace(ensemble=(), robust=None)
    field = mission.current.field
    classes = robust.route_classes(mission)
    assert len(classes) == 2 and classes[0][1] is None
    v = mission.vehicles[0]
    a, b = np.asarray(v.start[:2]), np.asarray(v.goal[:2])
    e = (b - a) / np.linalg.norm(b - a)
    stbd = np.array([-e[1], e[0]])
    X, Y = _grid_nodes(field)
    centre = np.array([X[field.land].mean(), Y[field.land].mean()])
    assert field.distance_to_land(*(a + e * ((centre - a) @ e))) < 0  # the straight route crosses the island
    sides = []
    for words, bumps in classes:
        gx, _ = build.guess(mission, mission.T, bumps=bumps)
        pos = np.asarray(gx)[:, :2]
        assert min(field.distance_to_land(*q) for q in pos) >= mission.land_safety
        k = int(np.argmin(np.abs((pos - centre) @ e)))
        sides.append(float(np.sign((pos[k] - centre) @ stbd)))
        assert ("starboard" if sides[-1] > 0 else "port") in words
    assert sides[0] == -sides[1]
    np.testing.assert_array_equal(np.asarray(build.guess(mission, mission.T)[0]),
                                  np.asarray(build.guess(mission, mission.T, bumps=classes[0][1])[0]))


@pytest.mark.slow  # two 8-member robust solves: a 54-state problem, minutes of CPU on 2 cores
def test_the_robust_plan_takes_the_cheaper_way_round_the_island():
    """The robust plan starts from the class whose mean-field plan costs the members least; solved from
    the other class's mean-field plan (with its own gains) the robust plan costs the members more, in
    their flights (adaptive Tsit5 under the law, not the solver's grid)."""
    mission = load_mission(MISSION_FILE)
    res = robust.solve_robust(mission, "mean")
    assert res.valid and sum(c["chosen"] for c in res.classes) == 1 and len(res.classes) == 2
    plain = mission.replace(ensemble=(), robust=None)
    members = tuple(mission.ensemble)
    other = next(c for c in res.classes if not c["chosen"])
    bumps = dict(robust.route_classes(plain))[other["route"]]
    mf = plan.solve_energy(plain, guess=build.guess(plain, plain.T, bumps=bumps))
    prob, guess = robust.robust_problem(plain, members, mf.solution.x, mf.solution.u, mf.solution.K, mode="mean")
    exe, _ = robust._program(prob, guess, res.options)
    rs = exe(prob, guess)
    n = build.NX
    fl = robust.fly(plain, members, np.asarray(rs.x[:, :n]), np.asarray(rs.u), np.asarray(mf.solution.K))
    there = np.mean([o["energy_wh"] for o in robust.member_outcomes(plain, fl)])
    here = res.summary()["mean_energy_wh"]
    assert here < there, (here, there)
    # and the class was chosen by the members' mean energy of the mean-field plans
    chosen = next(c for c in res.classes if c["chosen"])
    assert chosen["members_mean_energy_wh"] < other["members_mean_energy_wh"]


@pytest.mark.slow  # the 8-member robust solve: a 54-state problem, minutes of CPU on 2 cores
def test_the_mean_field_plan_fails_in_a_member_and_the_robust_plan_holds_in_all(tmp_path):
    mission = load_mission(MISSION_FILE)
    assert len(mission.ensemble) >= 8 and mission.obstacles and mission.obstacles[0].moving
    assert mission.current.field.has_land  # the island
    out = tmp_path / "gyre_ensemble"
    rc = cli.main(["solve", MISSION_FILE, "--robust", "mean", "--out", str(out), "--quiet"])
    s = json.loads((out / "summary.json").read_text())
    assert rc == 0 and s["valid"] and s["robust"] == "mean"
    M = s["n_members"]
    assert len(s["members"]) == M >= 8
    # the plan made on the mean, flown in each member under its own law, fails somewhere ...
    mf = s["mean_field"]
    assert mf["members_valid"] < M
    # ... and the robust plan holds every constraint and the tolerance in every member
    assert all(o["valid"] for o in s["members"])
    assert s["worst_terminal_position_error_m"] <= plan.POSITION_TOL_M
    assert s["worst_min_obstacle_clearance_m"] >= 0 and s["worst_min_land_clearance_m"] >= 0
    assert all(o["propeller_limits_held"] for o in s["members"])
    # the price, in mean energy over the members
    assert math.isfinite(s["price_mean_energy_wh"])
    assert s["mean_energy_wh"] == pytest.approx(np.mean([o["energy_wh"] for o in s["members"]]))
    for name in ("fan.png", "members.png", "members.csv", "map.png", "trajectory.csv"):
        assert (out / name).exists()


# -- the augmented problem's structure: members as blocks, the reference and the inputs their border ---
# an arrow: border states (2, 6) and input 1; blocks own (0, 4, 7) + input 0, (3, 5), (8, 1) + input 2
ARROW = (((0, 4, 7), (0,)), ((3, 5), ()), ((8, 1), (2,)))
ARROW_BORDER = ((2, 6), (1,))


def _arrow_f():
    rng = np.random.default_rng(0)
    bx, bu = np.array(ARROW_BORDER[0]), np.array(ARROW_BORDER[1])
    ws = [rng.normal(size=(len(xs), len(xs) + len(bx) + len(us) + len(bu))) for xs, us in ARROW]
    wb = rng.normal(size=(len(bx), len(bx) + len(bu)))

    def f(x, u, t, p):
        zb = jnp.concatenate([x[bx], u[bu]])
        out = jnp.zeros(9).at[bx].set(jnp.sin(wb @ zb + p * t) * (zb @ zb) + jnp.tanh(zb[0] * zb[-1]))
        for (xs, us), w in zip(ARROW, ws):
            z = jnp.concatenate([x[np.array(xs)], x[bx], u[np.array(us, dtype=int)], u[bu]])
            wz = w @ z
            out = out.at[np.array(xs)].set(jnp.sin(wz + p * t) * (0.3 * (z @ z)) + jnp.tanh(z[0] * z[-1] * wz)
                                           + jnp.exp(0.1 * wz))
        return out

    def scalar(z):  # a sum of terms, each in one block's and the border's variables
        x, u = z[:9], z[9:]
        val = jnp.sum(jnp.cos(x[bx] * u[bu][0])) + u[bu][0] ** 4
        for xs, us in ARROW:
            loc = jnp.concatenate([x[np.array(xs)], x[bx], u[np.array(us, dtype=int)], u[bu]])
            val = val + jnp.exp(0.2 * jnp.sum(loc)) * jnp.sin(loc @ loc)
        return val

    return f, scalar


def test_derivatives_with_a_border_equal_the_dense_ones():
    """core.discretize's border layout (coloured JVPs and HVPs, the chain rule and the costate-weighted
    Hessian block by block, the border's part summed): the same A, B, ∇²(qᵀF) and the Hessian of a
    block-and-border sum as the dense derivatives, for RK4 and Heun."""
    from pronto_jax.core import discretize as dz

    f, scalar = _arrow_f()
    border = dz.Border(ARROW, *ARROW_BORDER)
    rng = np.random.default_rng(3)
    x, u, q = (jnp.asarray(rng.normal(size=k)) for k in (9, 3, 9))

    @jax.jit
    def both(x, u, q):
        out = {}
        for name in ("rk4", "heun"):
            tab = dz.tableau(name)
            for key, blk in (("dense", None), ("border", border)):
                A, B, st = dz.rk_linearize(f, x, u, 0.3, 0.1, 0.7, tab, blk)
                out[name, key] = (A, B, dz.rk_weighted_hessian(f, st, u, 0.3, 0.1, 0.7, tab, q, blk))
        z = jnp.concatenate([x, u])
        return out, jax.hessian(scalar)(z), dz.border_hessian(scalar, z, border, 9)

    out, H, Hb = both(x, u, q)
    for name in ("rk4", "heun"):
        assert np.abs(out[name, "dense"][2]).max() > 1e-2  # a non-trivial test
        for a, b in zip(out[name, "dense"], out[name, "border"]):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Hb, H, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("mode", ["mean", "worst"])
def test_the_robust_problem_s_structure_gives_its_dense_derivatives(small_robust, mode):
    """The members are blocks and the reference and inputs their border (robust.member_structure): the
    declaration holds (check_separable) and the solver's derivatives with it (the step's Jacobians,
    its costate-weighted Hessian, the running cost's Hessian with its barriers) equal the dense ones."""
    from pronto_jax.core import derivatives
    from pronto_jax.core.problem import check_separable

    mission, members, gx, gu, K, rng = small_robust
    prob, (x, u) = robust.robust_problem(mission, members, gx, gu, K, mode=mode, temperature=0.3)
    x = x + 0.05 * rng.normal(size=x.shape)
    assert prob.border is not None and len(prob.separable) == len(members)
    assert check_separable(prob, x[:-1:10], u[::10]) == 0.0
    k = int(jax.eval_shape(lambda: prob.constraints(x[0], u[0], 0.0, prob.params)).shape[0])
    mask = tuple(bool(b) for b in prob.hockey_mask(k))
    q = jnp.asarray(rng.normal(size=(u.shape[0], x.shape[1])))

    @jax.jit
    def terms(x, u, q):
        out = []
        for pr in (prob.replace(separable=None, border=None), prob):
            d = derivatives.discretization(pr, "rk4", mask)
            A, B, st = derivatives.linearize(d, x, u)
            out.append((A, B, derivatives.weighted_hessian(d, st, u, q), derivatives.running_hessian(d, x, u, 0.1, 0.05)))
        return out

    dense, blocks = terms(x, u, q)
    for a, b in zip(dense, blocks):
        assert np.abs(a).max() > 1e-3
        np.testing.assert_allclose(b, a, rtol=1e-11, atol=1e-11 * float(np.abs(a).max()))
    # the reference as one more block without a border is a wrong declaration: the members read it
    n = 6
    wrong = prob.replace(separable=((tuple(range(n)), (0, 1)),) + prob.separable, border=None)
    with pytest.raises(ValueError, match="separable"):
        check_separable(wrong, x[:-1:10], u[::10])


@pytest.mark.parametrize("border, message", [
    (((0, 1), (5,)), "partition"),  # an input out of range
    ("ab", "border"), (((0, 1),), "border"),
])
def test_a_bad_border_raises_value_error_naming_it(border, message):
    import pronto_jax as pj

    f = lambda x, u, t, p: -x  # noqa: E731
    with pytest.raises(ValueError, match=message):
        pj.Problem(f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, np.zeros(4), 1.0, 5, n_inputs=2,
                   separable=(((2, 3), (1,)),), border=border)
    with pytest.raises(ValueError, match="border"):
        pj.Problem(f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, np.zeros(4), 1.0, 5, n_inputs=2, border=((0,), ()))
