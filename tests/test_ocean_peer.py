"""The plan on the synthetic double gyre (island, time-varying current) cross-checked by IPOPT on
the same discrete problem, with the current and the distance to land as CasADi B-spline
interpolants of the same grids (an independent implementation of the same C² splines)."""
import casadi as ca
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.ocean import fields as ocean, synthetic
from pronto_jax.ocean.geo import Geo
from pronto_jax.missions import build, plan
from pronto_jax.missions.spec import Mission, Vehicle

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def gyre(tmp_path_factory):
    path = synthetic.make_ocean("double-gyre", tmp_path_factory.mktemp("gyre") / "gyre.nc")
    geo = Geo(synthetic.ORIGIN, land_safety=5.0)
    field = ocean.load_field(path, geo=geo)
    # the straight route from (200, 20) to (300, 80) runs through the island (centre (250, 50), radius 30 m);
    # a grid step of 0.4 s (the Medusa's RK4 step map is unstable beyond about 1.4 s on this route)
    mission = Mission(vehicles=(Vehicle((200.0, 20.0, 0.5), (300.0, 80.0, 0.5)),), T=160.0, N=400,
                      current=field.current(), geo=geo, name="gyre")
    return mission, plan.solve_energy(mission)


def test_gyre_plan_keeps_off_land(gyre):
    mission, res = gyre
    assert res.valid, res.message
    field = mission.current.field
    # independent of the spline: the distance from every planned and re-simulated position to the
    # nearest land node (NaN cell of the file) is beyond land_safety
    X, Y = np.meshgrid(field.x, field.y, indexing="ij")
    land = np.stack([X[field.land], Y[field.land]], axis=1)
    for pos in (res.x[0, :, :2], res.resim_x[0, :, :2]):
        d = np.min(np.linalg.norm(pos[:, None, :] - land[None, :, :], axis=-1))
        assert d >= mission.land_safety
    assert res.min_land_clearance_m >= 0 and res.min_land_clearance_resim_m >= 0
    # and the straight route would have crossed the island
    s = np.linspace(0, 1, 200)[:, None]
    straight = np.array([200.0, 20.0]) + s * np.array([100.0, 60.0])
    assert np.min(np.linalg.norm(straight[:, None, :] - land[None, :, :], axis=-1)) < 1.0


def test_gyre_plan_matches_ipopt_on_the_same_spline(gyre):
    from pronto_bench import peers
    from pronto_bench.ipopt import IpoptPeer

    mission, res = gyre
    prob = build.build_problem(mission)
    opts = build.options(mission)
    eps, delta = opts.eps_end, opts.delta_end
    f, l, m, c, hockey = peers.casadi_mission_functions(mission)
    field = mission.current.field
    sdf = ca.interpolant("sdf", "bspline", [field.x.tolist(), field.y.tolist()], field.sdf.ravel(order="F"))
    safety = mission.land_safety + mission.tuning.plan_margin
    scale = max(np.mean(np.diff(field.x)), np.mean(np.diff(field.y)))
    V = mission.n_vehicles

    def c_land(X, U, t, p):
        land = [(sdf(ca.vertcat(X[6 * i], X[6 * i + 1])) - safety) / scale for i in range(V)]
        return ca.vertcat(c(X, U, t, p), *land)

    peer = IpoptPeer(f, l, m, np.asarray(prob.x0), float(prob.T), prob.N, 2 * V, constraints=c_land,
                     hockey_stick=list(hockey) + [True] * V, eps=eps, delta=delta, integrator="rk4",
                     mode="barrier", tol=1e-10, max_iter=3000)
    gx, gu = build.guess(mission, float(prob.T))
    r = peer.solve(x_guess=np.asarray(gx), u_guess=np.asarray(gu))
    assert r.success, r.status
    # both solutions on PRONTO's discrete barrier problem
    cost = peers.discretization(prob, opts).cost
    j_pronto = float(cost(res.solution.x, res.solution.u, eps, delta))
    j_ipopt = float(cost(jnp.asarray(r.x), jnp.asarray(r.u), eps, delta))
    assert abs(j_ipopt - float(r.cost)) <= 1e-6 * abs(j_ipopt)  # IPOPT solved this very problem
    assert abs(j_pronto - j_ipopt) <= 0.01 * abs(j_ipopt)
    np.testing.assert_allclose(res.solution.x[:, :2], r.x[:, :2], atol=1.0)
