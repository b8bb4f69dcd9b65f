"""Separable (block-structured) dynamics: compressed derivatives equal the dense ones."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.core import discretize as dz
from pronto_jax.ocean.currents import Current
from pronto_jax.missions import build
from pronto_jax.missions.spec import Mission, Vehicle
from pronto_jax.core.problem import check_separable
from pronto_jax.vehicles.medusa import MedusaParams

# heterogeneous, non-contiguous blocks: 3 states + 1 input, 2 states + 0 inputs, 4 states + 2 inputs
BLOCKS = (((0, 5, 2), (1,)), ((3, 7), ()), ((1, 4, 6, 8), (0, 2)))
N_X, N_U = 9, 3
_W = [np.random.default_rng(b).normal(size=(len(xs), len(xs) + len(us))) for b, (xs, us) in enumerate(BLOCKS)]


def block_f(x, u, t, p):
    """A nonlinear f whose rows ``xs`` of each block depend only on that block's states, inputs and t."""
    out = jnp.zeros(N_X)
    for (xs, us), w in zip(BLOCKS, _W):
        z = jnp.concatenate([x[np.array(xs)], u[np.array(us, dtype=int)]])
        wz = w @ z
        out = out.at[np.array(xs)].set(jnp.sin(wz + p * t) * (0.3 * (z @ z)) + jnp.tanh(z[0] * z[-1] * wz)
                                       + jnp.exp(0.1 * wz))
    return out


@pytest.mark.parametrize("integrator", ["rk4", pytest.param("tsit5", marks=pytest.mark.slow),
                                        pytest.param("heun", marks=pytest.mark.slow)])
def test_compressed_rk_derivatives_equal_dense(integrator):
    """Linearisation, costate-weighted Hessian, and the linearisation vmapped over a grid (as
    in the solver), with the blocks and without: one compiled program computes all of them
    (each compile costs seconds; the default suite checks the solver's default integrator)."""
    rng = np.random.default_rng(1)
    x, u, q = (jnp.asarray(rng.normal(size=k)) for k in (N_X, N_U, N_X))
    xs, us = jnp.asarray(rng.normal(size=(4, N_X))), jnp.asarray(rng.normal(size=(4, N_U)))
    tab = dz.tableau(integrator)

    @jax.jit
    def derivatives(x, u, q, xs, us):
        out = {}
        for name, blocks in (("dense", None), ("blocks", BLOCKS)):
            A, B, st = dz.rk_linearize(block_f, x, u, 0.3, 0.1, 0.7, tab, blocks)
            H = dz.rk_weighted_hessian(block_f, st, u, 0.3, 0.1, 0.7, tab, q, blocks)
            Av, Bv, _ = jax.vmap(lambda a, b: dz.rk_linearize(block_f, a, b, 0.3, 0.1, 0.7, tab, blocks))(xs, us)
            out[name] = dict(A=A, B=B, H=H, A_grid=Av, B_grid=Bv)
        return out

    got = derivatives(x, u, q, xs, us)
    assert np.abs(got["dense"]["H"]).max() > 1e-3  # a non-trivial test
    for name, dense in got["dense"].items():
        np.testing.assert_allclose(got["blocks"][name], dense, rtol=1e-12, atol=1e-15, err_msg=name)


def test_a_wrong_declaration_changes_the_derivatives_and_check_separable_catches_it():
    rng = np.random.default_rng(2)
    x, u = jnp.asarray(rng.normal(size=N_X)), jnp.asarray(rng.normal(size=N_U))
    wrong = (((0, 5, 2), (1, 0)), ((3, 7), ()), ((1, 4, 6, 8), (2,)))
    tab = dz.tableau("euler")
    B, Bw = (jax.jit(lambda x, u: dz.rk_linearize(block_f, x, u, 0.3, 0.1, 0.7, tab, blk)[1])(x, u)
             for blk in (None, wrong))
    assert np.abs(B - Bw).max() > 1e-3
    ok = pj.Problem(block_f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, x, 1.0, 5, 0.7,
                    n_inputs=N_U, separable=BLOCKS)
    assert check_separable(ok, x, u) == 0.0
    with pytest.raises(ValueError, match="separable"):
        check_separable(ok.replace(separable=wrong), x, u)


def _problem(**kw):
    f = lambda x, u, t, p: -x + jnp.repeat(u[:2], 2)  # noqa: E731  (n = 4, m >= 2; blocks (0, 1 | u0), (2, 3 | u1))
    return pj.Problem(f, lambda x, u, t, p: u @ u, lambda x, p: x @ x, np.zeros(4), 1.0, 5, **kw)


@pytest.mark.parametrize("bad, message", [
    ((((0, 1), (0,)), ((1, 2, 3), (1,))), "partition range\\(4\\)"),  # overlap
    ((((0, 1), (0,)), ((2,), (1,))), "partition range\\(4\\)"),  # state 3 missing
    ((((0, 1), (0,)), ((2, 3, 4), (1,))), "partition range\\(4\\)"),  # out of range
    ((((0, 1), (0,)), ((2, 3), (0,))), "partition range\\(2\\)"),  # input in two blocks
    ((((0, 1), (0,)), ((2, 3), ())), "partition range\\(2\\)"),  # input 1 missing
    ((((0, 1), (-1,)), ((2, 3), (1,))), "partition range\\(2\\)"),  # negative index
    ("abc", "sequence of \\(state_indices, input_indices\\)"),
    (3, "sequence of \\(state_indices, input_indices\\)"),
    ((((0, 1), (0,), ()), ((2, 3), (1,))), "pair"),
    ((((0, 1.0), (0,)), ((2, 3), (1,))), "integers"),
    ((((0, True), (0,)), ((2, 3), (1,))), "integers"),
    ((((), ()), ((0, 1, 2, 3), (0, 1))), "at least one state or input"),
    ((), "at least one block"),
])
def test_bad_separable_raises_value_error_naming_it(bad, message):
    with pytest.raises(ValueError, match="separable") as err:
        _problem(n_inputs=2, separable=bad)
    assert err.match(message)


def test_separable_is_static_hashable_and_survives_replace_and_pytrees():
    prob = _problem(n_inputs=2, separable=[([0, 1], [0]), (np.array([2, 3]), [1])])
    assert prob.separable == (((0, 1), (0,)), ((2, 3), (1,)))
    hash(prob.separable)
    assert prob.replace(T=2.0).separable == prob.separable
    assert prob.replace(separable=None).separable is None
    leaves, treedef = jax.tree.flatten(prob)
    assert jax.tree.unflatten(treedef, leaves).separable == prob.separable
    assert jax.tree.structure(prob) != jax.tree.structure(prob.replace(separable=None))
    # a block of inputs only (here: an input that f ignores) is allowed
    inert = _problem(n_inputs=3, separable=(((0, 1), (0,)), ((2, 3), (1,)), ((), (2,))))
    x, u, tab = jnp.linspace(0.1, 0.4, 4), jnp.array([0.3, -0.2, 0.5]), dz.tableau("heun")
    lin = jax.jit(lambda x, u, blocks=None: dz.rk_linearize(inert.dynamics, x, u, 0.0, 0.1, None, tab, blocks)[:2],
                  static_argnums=2)
    for a, b in zip(lin(x, u), lin(x, u, inert.separable)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15)
    # without n_inputs the inputs must still partition range(#inputs named); the solve re-checks m
    loose = _problem(separable=(((0, 1), (0,)), ((2, 3), (1,))))
    with pytest.raises(ValueError, match="separable"):
        pj.solve(loose, jnp.zeros((5, 3)))


# -- a two-vehicle mission: same solve with and without the declaration -----------------------
@pytest.fixture(scope="module")
def two_vehicles():
    heavy = MedusaParams.create(m=36.0)
    mission = Mission(vehicles=(Vehicle((-30.0, 0.0, 0.0), (0.0, 0.0, 0.0), name="a"),
                                Vehicle((0.0, 0.5, np.pi), (-30.0, 0.5, np.pi), params=heavy, name="b")),
                      objective="energy", T=40.0, N=50, vehicle_distance=3.0,
                      current=Current.shear_tanh(-0.4), name="swap")
    prob = build.build_problem(mission)
    return mission, prob, build.guess(mission, mission.T), build.options(mission)


def test_mission_declares_the_vehicle_blocks(two_vehicles):
    mission, prob, (x, u), _ = two_vehicles
    assert prob.separable == (((0, 1, 2, 3, 4, 5), (0, 1)), ((6, 7, 8, 9, 10, 11), (2, 3)))
    rng = np.random.default_rng(3)
    check_separable(prob, x[:-1] + 0.1 * rng.normal(size=x[:-1].shape), u, np.linspace(0.0, 40.0, 50))


@pytest.mark.slow  # two compiles of a two-vehicle solve; the derivatives above are the default check
def test_mission_solve_is_the_same_with_and_without_blocks(two_vehicles):
    mission, prob, g, opts = two_vehicles
    a = pj.solve(prob, g, options=opts)
    b = pj.solve(prob.replace(separable=None), g, options=opts)
    assert a.status_name == b.status_name == "converged"
    assert int(a.iterations) == int(b.iterations)
    assert abs(float(a.cost) - float(b.cost)) <= 1e-10 * abs(float(b.cost))
    np.testing.assert_allclose(a.u, b.u, rtol=1e-6, atol=1e-8)


# -- the regulator's sweep block by block ----------------------------------------------------------
def _block_regulator_data(seed=0, V=3, nx=4, nu=2, N=7):
    """Random block-diagonal ``A``, ``B`` and regulator weights on permuted blocks (issue 30)."""
    rng = np.random.default_rng(seed)
    n, m = V * nx, V * nu
    px, pu = rng.permutation(n), rng.permutation(m)
    blocks = tuple((tuple(int(i) for i in px[b * nx:(b + 1) * nx]), tuple(int(j) for j in pu[b * nu:(b + 1) * nu]))
                   for b in range(V))
    A, B = np.zeros((N, n, n)), np.zeros((N, n, m))
    Q, R, P1 = np.zeros((n, n)), np.zeros((m, m)), np.zeros((n, n))
    for xs, us in blocks:
        ix = np.ix_(xs, xs)
        A[(slice(None),) + ix] = np.eye(nx) + 0.3 * rng.normal(size=(N, nx, nx))
        B[(slice(None),) + np.ix_(xs, us)] = rng.normal(size=(N, nx, nu))
        for W, idx, k in ((Q, ix, nx), (P1, ix, nx), (R, np.ix_(us, us), nu)):
            M = rng.normal(size=(k, k))
            W[idx] = M @ M.T + np.eye(k)
    return blocks, A, B, Q, R, P1, rng.normal(size=(N, n)), rng.normal(size=(N, m)), rng.normal(size=n)


def test_block_regulator_equals_the_dense_sweep():
    from pronto_jax.core import regulator as reg
    blocks, A, B, Q, R, P1, hlx, hlu, mx = _block_regulator_data()
    assert reg.weight_blocks(blocks, Q, R, P1) == blocks
    K0, q0 = reg.regulator_and_costate(A, B, hlx, hlu, mx, Q, R, P1)
    K1, q1 = reg.regulator_and_costate(A, B, hlx, hlu, mx, Q, R, P1, blocks=blocks)
    np.testing.assert_allclose(K1, K0, rtol=0, atol=1e-12 * np.max(np.abs(K0)))
    np.testing.assert_allclose(q1, q0, rtol=0, atol=1e-12 * np.max(np.abs(q0)))
    # a weight coupling two blocks, blocks of unequal sizes, or one block: the dense sweep
    Q2 = Q.copy()
    a, b = blocks[0][0][0], blocks[1][0][0]
    Q2[a, b] = Q2[b, a] = 0.1
    assert reg.weight_blocks(blocks, Q2, R, P1) is None
    uneven = (blocks[0][0] + blocks[1][0][:1], blocks[0][1]), (blocks[1][0][1:], blocks[1][1]), blocks[2]
    assert reg.weight_blocks(uneven, Q, R, P1) is None
    assert reg.weight_blocks(blocks[:1], Q, R, P1) is None and reg.weight_blocks(None, Q, R, P1) is None


def test_a_fleet_solve_takes_the_block_regulator(two_vehicles):
    from pronto_jax.core import solver
    _, prob, g, opts = two_vehicles
    cfg = solver._prepare(prob, g, opts)[3]
    assert cfg.reg_blocks == prob.separable
    assert solver._prepare(prob.replace(separable=None), g, opts)[3].reg_blocks is None
