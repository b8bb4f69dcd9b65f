"""Gridded currents from files (pronto_jax.ocean.fields): interpolation, same plans as the analytic
fields, land, geographic frame, and bad files refused with one line.

The solves share compiles: every mission on the 9 x 7 x 5 grid has one structure (one vehicle,
no obstacle, no land), so the uniform and the time-varying file share one compiled solve.
"""
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.app import cli
from pronto_jax.ocean import fields as ocean, synthetic
from pronto_jax.ocean.currents import Current
from pronto_jax.ocean.geo import Geo
from pronto_jax.missions import plan
from pronto_jax.runtime import exec_cache
from pronto_jax.missions.file import MissionFileError, load_mission
from pronto_jax.missions.spec import Mission, Vehicle

ORIGIN = (38.66, -9.33)
GEO = Geo(ORIGIN)
GRID = dict(x_range=(-20.0, 60.0), y_range=(-20.0, 40.0), shape=(9, 7), times_s=np.linspace(0.0, 120.0, 5))
VEHICLES = (Vehicle((0.0, 0.0, 0.0), (30.0, 10.0, 0.0)),)


def uniform_fn(x, y, t):
    return 0.2 + 0.0 * x, -0.1 + 0.0 * y


def poly_fn(x, y, t):
    """Cubic at most in each of x, y, t: a tensor-product cubic spline reproduces it exactly."""
    vx = 0.15 + 2e-3 * x - 1e-3 * y + 1e-3 * t - 2e-6 * x * t
    vy = -0.05 + 1e-5 * y * y + 3e-6 * t * t - 1e-5 * x * y
    return vx, vy


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ocean")
    return dict(uniform=synthetic.write_cf_netcdf(d / "uniform.nc", uniform_fn, origin=ORIGIN, **GRID),
                poly=synthetic.write_cf_netcdf(d / "poly.nc", poly_fn, origin=ORIGIN, **GRID), dir=d)


# -- the field ---------------------------------------------------------------------------------
def test_cf_file_gives_the_field_it_was_written_from(files):
    field = ocean.load_field(files["poly"], geo=GEO)
    assert field.t.tolist() == GRID["times_s"].tolist()  # CF time units decoded ("hours since")
    assert not field.has_land
    rng = np.random.default_rng(0)
    x, y, t = rng.uniform(-20, 60, 50), rng.uniform(-20, 40, 50), rng.uniform(0, 120, 50)
    vx, vy = field.current()(jnp.asarray(x), jnp.asarray(y), jnp.asarray(t))
    ex, ey = poly_fn(x, y, t)
    np.testing.assert_allclose(np.asarray(vx), ex, atol=1e-12)  # northward vo -> x
    np.testing.assert_allclose(np.asarray(vy), ey, atol=1e-12)  # eastward uo -> y


def test_time_origin_shifts_the_mission_clock(files):
    field = ocean.load_field(files["poly"], geo=GEO, time_origin="2024-06-01T00:00:30")
    assert field.t[0] == -30.0 and field.time_origin == "2024-06-01T00:00:30"
    vx, vy = field.current()(10.0, 5.0, 20.0)
    np.testing.assert_allclose([float(vx), float(vy)], poly_fn(10.0, 5.0, 50.0), atol=1e-12)


def test_grid_current_has_exact_second_derivatives(files):
    """The spline of a cubic reproduces the cubic's Hessian (PRONTO uses second derivatives)."""
    import jax

    cur = ocean.load_field(files["poly"], geo=GEO).current()
    H = jax.hessian(lambda q: cur(q[0], q[1], q[2])[1])(jnp.array([12.0, 7.0, 33.0]))
    # vy = ... + 1e-5 y² + 3e-6 t² − 1e-5 x y
    np.testing.assert_allclose(np.asarray(H), [[0, -1e-5, 0], [-1e-5, 2e-5, 0], [0, 0, 6e-6]], atol=1e-12)


def test_npz_grid_in_the_local_frame(tmp_path):
    x, y, t = np.linspace(0, 50, 6), np.linspace(-10, 10, 5), np.array([0.0, 60.0, 120.0])
    X, Y, T = np.meshgrid(x, y, t, indexing="ij")
    u, v = poly_fn(X, Y, T)
    np.savez(tmp_path / "g.npz", x=x, y=y, t=t, u=u, v=v)
    field = ocean.load_field(tmp_path / "g.npz")
    vx, vy = field.current()(20.0, 3.0, 70.0)
    np.testing.assert_allclose([float(vx), float(vy)], poly_fn(20.0, 3.0, 70.0), atol=1e-12)


def test_land_cells_are_nan_and_the_signed_distance_is_zero_between_sea_and_land():
    x, y, t = np.arange(0.0, 101.0, 10.0), np.arange(0.0, 61.0, 10.0), np.array([0.0, 100.0])
    u = np.full((x.size, y.size, 2), 0.1)
    u[6:, :, :] = np.nan  # land north of x = 55
    field = ocean.from_arrays(x, y, t, u, np.zeros_like(u))
    assert field.has_land and field.land[6:].all() and not field.land[:6].any()
    # the coast lies half-way between the last sea row (x = 50) and the first land row (x = 60)
    assert abs(field.distance_to_land(55.0, 30.0)) < 1e-9
    np.testing.assert_allclose(field.distance_to_land(40.0, 30.0), 15.0, atol=1e-9)
    # the current is finite everywhere (land filled from the nearest sea node)
    vx, _ = field.current()(80.0, 30.0, 50.0)
    assert np.isfinite(float(vx))


# -- same plans as the analytic fields -------------------------------------------------------------
@pytest.fixture(scope="module")
def uniform_pair(files):
    grid = plan.solve_energy(Mission(vehicles=VEHICLES, T=30.0, N=100, geo=GEO,
                                     current=ocean.load_field(files["uniform"], geo=GEO).current()))
    ref = plan.solve_energy(Mission(vehicles=VEHICLES, T=30.0, N=100, current=Current.uniform(0.2, -0.1)))
    return grid, ref


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_uniform_file_gives_the_uniform_plan(uniform_pair):
    grid, ref = uniform_pair
    assert grid.valid and ref.valid
    c1, c2 = float(grid.solution.cost), float(ref.solution.cost)
    assert abs(c1 - c2) <= 1e-6 * abs(c2)
    np.testing.assert_allclose(grid.x, ref.x, atol=1e-6)


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_time_varying_file_gives_the_analytic_plan(files, uniform_pair):
    before = exec_cache.loaded()
    mission = Mission(vehicles=VEHICLES, T=30.0, N=100, geo=GEO,
                      current=ocean.load_field(files["poly"], geo=GEO).current())
    grid = plan.solve_energy(mission)
    assert exec_cache.loaded() == before  # same grid shape: the uniform file's compiled solve
    ref = plan.solve_energy(mission.replace(current=Current.custom(poly_fn)))
    assert grid.valid and ref.valid
    c1, c2 = float(grid.solution.cost), float(ref.solution.cost)
    assert abs(c1 - c2) <= 1e-6 * abs(c2)
    np.testing.assert_allclose(grid.x, ref.x, atol=1e-6)


# -- mission files and the command line ------------------------------------------------------------
MISSION = """
[mission]
objective = "energy"
T = 30
N = 100
[geo]
origin = [38.66, -9.33]
[current]
kind = "grid"
file = "{file}"
{extra}
[[vehicles]]
name = "{name}"
{start}
goal = [30, 10, 0]
"""


def _write(d, file="uniform.nc", extra="", start="start = [0, 0, 0]", name="medusa"):
    p = d / f"m_{abs(hash((file, extra, start)))}.toml"
    p.write_text(MISSION.format(file=file, extra=extra, start=start, name=name))
    return p


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_mission_file_with_latlon_start_solves_and_writes_geojson(files, uniform_pair, tmp_path, capsys):
    lat, lon = GEO.to_latlon(0.0, 0.0)
    p = _write(files["dir"], start=f"start_latlon = [{float(lat)!r}, {float(lon)!r}, 0]")
    m = load_mission(p)
    np.testing.assert_allclose(m.vehicles[0].start, (0, 0, 0), atol=1e-6)
    out = tmp_path / "out"
    assert cli.main(["solve", str(p), "--out", str(out), "--quiet"]) == 0
    gj = json.loads((out / "trajectory.geojson").read_text())
    (feat,) = gj["features"]
    assert feat["properties"]["name"] == "medusa" and feat["properties"]["energy_wh"] > 0
    coords = np.array(feat["geometry"]["coordinates"])  # [lon, lat]
    end_lat, end_lon = GEO.to_latlon(30.0, 10.0)
    np.testing.assert_allclose(coords[-1], [end_lon, end_lat], atol=1e-5)
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["v1_lat_deg", "v1_lon_deg"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["geo_origin"] == list(ORIGIN) and summary["current_file"].endswith("uniform.nc")


def test_geo_round_trip_and_pymap3d():
    import pymap3d

    lat, lon = 38.6632, -9.3217
    x, y = GEO.to_local(lat, lon)
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, *ORIGIN, 0.0)
    assert (float(x), float(y)) == pytest.approx((n, e), abs=1e-9)
    la, lo = GEO.to_latlon(x, y)
    assert (float(la), float(lo)) == pytest.approx((lat, lon), abs=1e-10)
    # x is north: a point due north of the origin has y = 0 and x > 0
    x, y = GEO.to_local(ORIGIN[0] + 0.001, ORIGIN[1])
    assert x == pytest.approx(111.0, abs=1.0) and abs(y) < 1e-6


def _bad(capsys, path, *extra):
    code = cli.main(["solve", str(path), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_missing_variable_refused(files, capsys):
    p = _write(files["dir"], extra='u = "water_u"')
    err = _bad(capsys, p)
    assert "uniform.nc" in err and "missing variable 'water_u'" in err


def test_no_time_axis_refused(files, capsys):
    import xarray as xr

    ds = xr.open_dataset(files["uniform"]).isel(time=0, drop=True)
    ds.to_netcdf(files["dir"] / "notime.nc", engine="h5netcdf")
    err = _bad(capsys, _write(files["dir"], file="notime.nc"))
    assert "notime.nc" in err and "no time axis" in err


def test_route_leaving_the_grid_refused(files, capsys):
    err = _bad(capsys, _write(files["dir"], start="start = [-50, 0, 0]"))
    assert "outside the current's grid" in err and "uniform.nc" in err


def test_mission_longer_than_the_file_refused(files, capsys):
    p = files["dir"] / "long.toml"
    p.write_text(MISSION.format(file="uniform.nc", extra="", start="start = [0, 0, 0]", name="m")
                 .replace("T = 30", "T = 500"))
    err = _bad(capsys, p)
    assert "time axis" in err and "uniform.nc" in err


def test_start_on_land_refused(files, capsys):
    land = synthetic.write_cf_netcdf(files["dir"] / "land.nc", uniform_fn, origin=ORIGIN,
                                     land=lambda x, y: (x > 15) & (x < 45) & (y < 0), **GRID)
    err = _bad(capsys, _write(files["dir"], file=os.path.basename(land), start="start = [30, -15, 0]"))
    assert "on land" in err and "land.nc" in err


def test_unreadable_file_refused(files, capsys):
    (files["dir"] / "junk.nc").write_bytes(b"this is not a NetCDF file\n" * 10)
    err = _bad(capsys, _write(files["dir"], file="junk.nc"))
    assert "junk.nc" in err and "cannot read" in err
    err = _bad(capsys, _write(files["dir"], file="absent.nc"))
    assert "absent.nc" in err and "no such file" in err


def test_latlon_grid_needs_an_origin(files):
    with pytest.raises(ocean.FieldFileError, match="origin"):
        ocean.load_field(files["uniform"])
    with pytest.raises(MissionFileError, match="start_latlon: needs"):
        from pronto_jax.missions.file import loads_mission
        loads_mission('[mission]\nobjective = "energy"\nT = 10\n[[vehicles]]\nstart_latlon = [38, -9, 0]\n'
                      'goal = [1, 1, 0]\n')


def test_make_ocean_command_writes_a_cf_file(tmp_path, capsys):
    import xarray as xr

    out = tmp_path / "gyre.nc"
    assert cli.main(["make-ocean", "double-gyre", "--out", str(out), "--quiet"]) == 0
    ds = xr.open_dataset(out)
    assert ds["uo"].attrs["standard_name"] == "eastward_sea_water_velocity"
    assert ds["vo"].attrs["units"] == "m s-1"
    assert ds.sizes["time"] == 13 and np.isnan(ds["uo"].values).any()  # the island
    field = ocean.load_field(out, geo=Geo(synthetic.ORIGIN))
    assert field.has_land and field.distance_to_land(250.0, 50.0) < 0 < field.distance_to_land(100.0, 50.0)
    ds.close()
    assert cli.main(["make-ocean", "double-gyre", "--out", str(out), "--count", "1"]) == 2


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_map_of_a_gridded_current(uniform_pair, tmp_path):
    from pronto_jax.app import plot

    grid, _ = uniform_pair
    fig = plot.mission_map(grid)
    gids = {a.get_gid() for a in fig.axes[0].collections}
    assert {"speed", "current"} <= gids
    fig = plot.current_map(grid.mission.current, t=60.0)
    assert fig.axes[0].get_title().endswith("t = 60 s")
    path = plot.animate(grid, tmp_path / "a.gif", frames=4)
    assert os.path.getsize(path) > 0


def test_host_land_distance_is_the_jax_spline():
    """The host check (OceanField.distance_to_land: the spline in numpy) and the constraint's JAX spline agree."""
    from pronto_jax.missions.file import load_mission

    field = load_mission(os.path.join(os.path.dirname(__file__), "..", "missions", "ocean_gyre.toml")).current.field
    rng = np.random.default_rng(1)
    pts = np.stack([rng.uniform(0, 400, 30), rng.uniform(0, 200, 30)], axis=1)
    jx = np.asarray(ocean.land_distance(jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1]), field.params()))
    host = np.array([field.distance_to_land(a, b) for a, b in pts])
    np.testing.assert_allclose(host, jx, atol=1e-8)


@pytest.mark.parametrize("steady", [False, True])
def test_cubic_grid_is_interpaxs_spline(steady):
    """fields.CubicGrid (scipy's knot slopes, a Hermite tensor product per cell) against interpax's
    Interpolator3D / 2D with method "cubic2" (its own knot slopes and 64 × 64 cell matrix), inside
    the grid and beyond it (the edge cells' polynomials): values, gradients and Hessians."""
    import interpax
    import jax

    rng = np.random.default_rng(3)
    x = np.cumsum(rng.uniform(5.0, 15.0, 9))
    y = np.cumsum(rng.uniform(4.0, 12.0, 7))
    t = np.array([0.0, 100.0]) if steady else np.cumsum(rng.uniform(50.0, 90.0, 6))  # steady: two equal levels
    f = rng.normal(size=(9, 7, len(t), 2))
    if steady:
        f[:, :, 1] = f[:, :, 0]
    mine = ocean.CubicGrid.fit((x, y, t), f)
    ref = interpax.Interpolator3D(x, y, t, f, method="cubic2", extrap=True, even_spacing=False)
    q = np.stack([rng.uniform(x[0] - 8, x[-1] + 8, 64), rng.uniform(y[0] - 8, y[-1] + 8, 64),
                  rng.uniform(t[0] - 30, t[-1] + 30, 64)], 1)
    np.testing.assert_allclose(mine(q[:, 0], q[:, 1], q[:, 2]), ref(q[:, 0], q[:, 1], q[:, 2]), rtol=0, atol=1e-12)
    one = lambda itp: lambda z: itp(z[0:1], z[1:2], z[2:3])[0]  # noqa: E731
    for z in q[:6]:
        z = jnp.asarray(z)
        np.testing.assert_allclose(jax.jacfwd(one(mine))(z), jax.jacfwd(one(ref))(z), rtol=0, atol=1e-12)
        np.testing.assert_allclose(jax.hessian(one(mine))(z), jax.hessian(one(ref))(z), rtol=0, atol=1e-12)
    g = rng.normal(size=(9, 7))
    mine2, ref2 = ocean.CubicGrid.fit((x, y), g), interpax.Interpolator2D(x, y, g, method="cubic2", extrap=True,
                                                                          even_spacing=False)
    np.testing.assert_allclose(mine2(q[:, 0], q[:, 1]), ref2(q[:, 0], q[:, 1]), rtol=0, atol=1e-12)
    # the host evaluation (numpy, no JAX dispatch: guesses and maps) is interpax's spline too
    np.testing.assert_allclose(mine.host(q[:, 0], q[:, 1], q[:, 2]), ref(q[:, 0], q[:, 1], q[:, 2]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(mine2.host(q[:, 0], q[:, 1]), ref2(q[:, 0], q[:, 1]), rtol=0, atol=1e-12)
    assert isinstance(mine.host(q[:, 0], q[:, 1], q[:, 2]), np.ndarray)


def test_linear_host_is_scipys_regular_grid_interpolator():
    from scipy.interpolate import RegularGridInterpolator

    rng = np.random.default_rng(4)
    x, y = np.cumsum(rng.uniform(1.0, 5.0, 8)), np.cumsum(rng.uniform(1.0, 5.0, 6))
    f = rng.normal(size=(8, 6))
    q = np.stack([rng.uniform(x[0] - 6, x[-1] + 6, 200), rng.uniform(y[0] - 6, y[-1] + 6, 200)], axis=1)
    q[:8] = np.stack([x, np.resize(y, 8)], axis=1)  # on the knots too
    want = RegularGridInterpolator((x, y), f, bounds_error=False, fill_value=None)(q)
    np.testing.assert_allclose(ocean.linear_host(x, y, f)(q), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ocean.linear_host(x, y, f)(q.reshape(20, 10, 2)), want.reshape(20, 10), atol=1e-12)


def test_current_at_evaluates_a_gridded_current_on_the_host_as_jax_does():
    from pronto_jax.ocean.values import current_at

    field = load_mission(os.path.join(os.path.dirname(__file__), "..", "missions", "ocean_gyre.toml")).current
    rng = np.random.default_rng(2)
    x, y, t = rng.uniform(-50, 450, 40), rng.uniform(-50, 250, 40), rng.uniform(0, 2000, 40)
    host = current_at(field, x, y, t)
    want = np.stack(ocean.grid_current(jnp.asarray(x), jnp.asarray(y), jnp.asarray(t), field.params), axis=1)
    assert isinstance(host, np.ndarray) and host.shape == (40, 2)
    np.testing.assert_allclose(host, want, rtol=0, atol=1e-12)
