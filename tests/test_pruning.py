"""Early pruning of a solve (``solver.Pruning``, issue 33): a stage that ends above its cost
ceiling, or an iterate that comes to a reference start's, stops the solve ``PRUNED``.

Checked against the same solve without pruning: where it stops, its iterate is the unpruned
solve's at that point (the same iterations up to there), and the distances and costs that
decided it are recomputed here from the arrays."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.core import solver as core
from problems import pendulum

PROB = pendulum(constrained=True)  # the input bound: four barrier stages
OPTS = pj.Options()
REFS = 2
SOLVE = jax.jit(lambda p, g, pr: core.solve(p, g, options=OPTS, pruning=pr))  # one program for every test


def _guess(a):
    return jnp.full((PROB.N, 1), a)


@pytest.fixture(scope="module")
def plain():
    return SOLVE(PROB, _guess(0.1), core.no_pruning(PROB, OPTS, REFS))


def _stage_iterations(sol):
    """Iterations of each barrier stage, from the history's ε."""
    eps = np.asarray(sol.history.eps)[: int(sol.iterations)]
    return [int(np.sum(eps == e)) for e in np.asarray(OPTS.schedules(True)[0])]


def test_no_pruning_is_the_plain_solve_and_records_every_stage(plain):
    ref = pj.solve(PROB, _guess(0.1))
    assert plain.status_name == ref.status_name == "converged"
    np.testing.assert_allclose(np.asarray(plain.u), np.asarray(ref.u), rtol=0, atol=1e-12)
    assert int(plain.iterations) == int(ref.iterations)
    sx, sc = np.asarray(plain.history.stage_x), np.asarray(plain.history.stage_cost)
    assert sx.shape == (4, PROB.N + 1, 2) and np.all(np.isfinite(sx)) and np.all(np.isfinite(sc))
    # the last stage's record is the solution
    np.testing.assert_array_equal(sx[-1], np.asarray(plain.x))
    assert sc[-1] == float(plain.cost)
    # the barrier weight falls stage by stage: so does the cost of the stage-end iterates here
    assert np.all(np.diff(sc) < 0)


def test_a_stage_above_its_ceiling_stops_the_solve_there(plain):
    sc = np.asarray(plain.history.stage_cost)
    nan_x, nan_c = np.full((REFS, 4, PROB.N + 1, 2), np.nan), np.full((REFS, 4), np.nan)
    for s in range(3):  # the last stage is never pruned for its cost
        below = np.full(4, np.inf)
        below[s] = sc[s] - 1e-9 * abs(sc[s])
        cut = SOLVE(PROB, _guess(0.1), core.Pruning(below, nan_x, nan_c, np.ones(2)))
        assert cut.status_name == "pruned" and not bool(cut.converged)
        # the same iterations as the plain solve up to the end of stage s, and its iterate there
        assert int(cut.iterations) == sum(_stage_iterations(plain)[: s + 1])
        np.testing.assert_allclose(np.asarray(cut.x), np.asarray(plain.history.stage_x)[s], rtol=0, atol=1e-10)
        assert float(cut.cost) == pytest.approx(sc[s], rel=1e-10)
        assert float(cut.eps) == float(OPTS.schedules(True)[0][s])
        # just above: not pruned
        above = np.where(np.isfinite(below), sc + 1e-6 * np.abs(sc), np.inf)
        ok = SOLVE(PROB, _guess(0.1), core.Pruning(above, nan_x, nan_c, np.ones(2)))
        assert ok.status_name == "converged" and int(ok.iterations) == int(plain.iterations)
    last = np.full(4, -np.inf)  # every ceiling below every cost: the first stage's end stops it
    cut = SOLVE(PROB, _guess(0.1), core.Pruning(last, nan_x, nan_c, np.ones(2)))
    assert int(cut.iterations) == _stage_iterations(plain)[0]


def test_a_stage_that_ends_at_a_reference_stops(plain):
    """From another guess to the same optimum: its first stage ends at the plain solve's point
    (within the distance, at its cost): stopped there, with that stage's iterations."""
    near = 0.05  # rad and rad/s
    x = np.full((REFS, 4, PROB.N + 1, 2), np.nan)
    cost = np.full((REFS, 4), np.nan)
    x[1] = np.asarray(plain.history.stage_x)  # the second reference slot; the first empty
    cost[1] = np.asarray(plain.history.stage_cost)
    free = SOLVE(PROB, _guess(0.6), core.no_pruning(PROB, OPTS, REFS))
    assert free.status_name == "converged"
    np.testing.assert_allclose(np.asarray(free.x), np.asarray(plain.x), atol=1e-5)  # the same optimum
    # its first stage ends at the plain solve's first stage end: the reference is that point
    fx, fc = np.asarray(free.history.stage_x), np.asarray(free.history.stage_cost)
    assert np.max(np.abs(fx[0] - x[1, 0])) < near and abs(fc[0] - cost[1, 0]) <= 1e-3 * abs(fc[0])
    cut = SOLVE(PROB, _guess(0.6), core.Pruning(np.full(4, np.inf), x, cost, np.full(2, 1.0 / near)))
    assert cut.status_name == "pruned"
    assert int(cut.iterations) == _stage_iterations(free)[0]
    np.testing.assert_allclose(np.asarray(cut.x), fx[0], rtol=0, atol=1e-10)
    # a reference elsewhere (shifted by 1 rad), at another cost, or a scale of zeros (nothing
    # compared): no pruning
    for pr in (core.Pruning(np.full(4, np.inf), x + 1.0, cost, np.full(2, 1.0 / near)),
               core.Pruning(np.full(4, np.inf), x, cost * 1.01, np.full(2, 1.0 / near)),
               core.Pruning(np.full(4, np.inf), x, cost, np.zeros(2))):
        sol = SOLVE(PROB, _guess(0.6), pr)
        assert sol.status_name == "converged" and int(sol.iterations) == int(free.iterations)


def test_bad_pruning_names_the_field():
    x, c = np.full((REFS, 4, PROB.N + 1, 2), np.nan), np.full((REFS, 4), np.nan)
    with pytest.raises(ValueError, match="pruning.ceiling"):
        core.solve(PROB, _guess(0.1), pruning=core.Pruning(np.zeros(3), x, c, np.ones(2)))
    with pytest.raises(ValueError, match="pruning.x:"):
        core.solve(PROB, _guess(0.1), pruning=core.Pruning(np.zeros(4), x[:, :, :-1], c, np.ones(2)))
    with pytest.raises(ValueError, match="pruning.x_cost"):
        core.solve(PROB, _guess(0.1), pruning=core.Pruning(np.zeros(4), x, c[:1], np.ones(2)))
    with pytest.raises(ValueError, match="pruning.scale"):
        core.solve(PROB, _guess(0.1), pruning=core.Pruning(np.zeros(4), x, c, np.ones(3)))
    with pytest.raises(ValueError, match="pruning: expected"):
        core.solve(PROB, _guess(0.1), pruning=(np.zeros(4), x, c, np.ones(2)))


# -- a multi-start's sweep ------------------------------------------------------------------------
def test_sweep_prunes_starts_that_were_not_needed(monkeypatch):
    """Two obstacles, one above and one below Example 1's route in its shear current (four
    classes and their wider swings): the sweep with pruning picks the plan the sweep without it
    picks, and every start it pruned ends, solved to the end, no cheaper than that plan."""
    import math
    from pronto_jax.missions import multistart as ms
    from pronto_jax.missions.spec import Current, Mission, Obstacle, Vehicle
    m = Mission(vehicles=(Vehicle((40.0, 0.0, math.pi), (0.0, 0.0, math.pi)),), objective="energy", T=35.0, N=150,
                current=Current.shear_tanh(-0.8),
                obstacles=(Obstacle((28.0, 2.0), 1.0, 0.5), Obstacle((12.0, -1.0), 1.0, 0.5)), name="two")
    on = ms.solve_energy(m)
    monkeypatch.setattr(ms, "PRUNING", False)
    off = ms.solve_energy(m)
    assert on.valid and off.valid, (on.message, off.message)
    assert ms.chosen_route(on) == ms.chosen_route(off)
    assert on.total_energy_wh == pytest.approx(off.total_energy_wh, rel=1e-9)
    pruned = [c for c in on.candidates if c.status == "pruned"]
    assert pruned and all(c.valid is None for c in pruned)
    unpruned = {c.index: c for c in off.candidates}
    best = next(c for c in off.candidates if c.chosen)
    for c in pruned:
        full = unpruned[c.index]
        assert full.status == "converged"
        assert full.cost >= best.cost * (1 - 1e-6), (c.index, full.route, full.cost, best.cost)
    assert "pruned" not in {c.status for c in off.candidates}
