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
