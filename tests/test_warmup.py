"""pronto-jax warmup: what it compiles is what the missions then look up, and bad input is refused."""
import jax
import jax.numpy as jnp
import pytest

from pronto_jax.app import cli, examples, warmup
from pronto_jax.runtime import exec_cache
from pronto_jax.missions import build, plan, programs
from pronto_jax.missions.spec import Obstacle


def _small(x, *, k):
    return jnp.cos(x) * k


_small.__pronto_key__ = "tests.test_warmup._small"  # a stable name: the executable cache takes it
SMALL = jax.jit(_small, static_argnames=("k",))


def _chain_key(chain):
    return tuple(exec_cache.key_of(fn, args, static) for fn, args, static in chain)


def _key(prog):
    if prog.chain is not None:
        return _chain_key(prog.chain)
    return exec_cache.key_of(prog.fn, prog.args, prog.static)


def test_warmup_programs_are_the_missions_programs():
    """The warm-up's program for Example 1's shape has the key of Example 1's own solve, and a
    3-obstacle mission has the key of the warm-up's 4-obstacle bucket (so both are loaded, not
    compiled, after a warm-up)."""
    progs = warmup.programs(vehicles=[1], obstacles=[0, 3], N=500, currents=["shear_tanh"], objectives=["energy"],
                            strategy="bisect")
    assert len(progs) == 2
    ex1 = examples.example1("energy", T=33.0)
    assert _chain_key(plan.single_program(ex1, 33.0, coarse=True)) == _key(progs[0])
    three = ex1.replace(obstacles=(Obstacle((20, 2.5), 1, 0.5), Obstacle((10, 3), 1, 0.5), Obstacle((30, 3), 1, 0.5)))
    assert _chain_key(plan.single_program(three, 33.0, coarse=True)) == _key(progs[1])
    # the minimum-time search's steps are another program (capped iterations)
    t = warmup.programs(vehicles=[1], obstacles=[0], N=500, currents=["shear_tanh"], objectives=["time"],
                        strategy="bisect")[0]
    kt = _chain_key(plan.single_program(examples.example1("time"), 20.0, objective="time", search=True))
    assert kt == _key(t) and kt[0] != _key(progs[0])[0]
    assert len(kt) == 2 and len(_key(progs[0])) == 3  # an energy plan at N = 500: a coarse start first
    assert kt[-1] == _key(progs[0])[-1]  # one verification program for both objectives
    # by default the free-time solve that solve_mission runs (a multi-start's sweep too), with its
    # coarse start: Example 1's minimum time loads it
    from pronto_jax.missions import mintime
    free = warmup.programs(vehicles=[1], obstacles=[0], N=500, currents=["shear_tanh"], objectives=["time"])[0]
    assert _chain_key(mintime.free_time_programs(examples.example1("time"), coarse=True)[1]) == _key(free)
    assert len(_key(free)) == 3 and _key(free)[0] != kt[0]
    # other shapes, other keys
    assert len({_key(p) for p in warmup.programs(vehicles=[1, 2], obstacles=[0, 4], N=100,
                                                 strategy="bisect")}) == 2 * 2 * 2 * 2


def test_one_program_per_bucket():
    progs = warmup.programs(vehicles=[1], obstacles=[1, 2, 3, 4, 5], N=50, currents=["none"], objectives=["energy"])
    assert [p.chain[-1][2]["structure"].n_obstacles for p in progs] == [1, 4, 8]


@pytest.mark.parametrize("kw, name", [
    (dict(vehicles=[0]), "vehicles"), (dict(vehicles=[]), "vehicles"), (dict(obstacles=[-1]), "obstacles"),
    (dict(N=1), "N"), (dict(N=2.5), "N"), (dict(currents=["tidal"]), "currents"),
    (dict(objectives=["speed"]), "objectives"), (dict(batch=1), "batch"), (dict(strategy="fast"), "strategy"),
    (dict(N=10 ** 9), "N"),
])
def test_bad_input(kw, name):
    with pytest.raises(ValueError, match=name):
        warmup.programs(**kw)


@pytest.mark.parametrize("argv", [["--vehicles", "0"], ["--vehicles", "x"], ["--N", "1"], ["--currents", "tidal"],
                                  ["--objectives", "speed"], ["--search", "fast"]])
def test_cli_bad_input_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        rc = cli.main(["warmup", *argv])
        raise SystemExit(rc)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error" in err and "Traceback" not in err


def test_cli_refuses_without_a_cache(monkeypatch, capsys):
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: None)
    assert cli.main(["warmup", "--vehicles", "1", "--obstacles", "0", "--N", "50", "--quiet"]) == 2
    assert "cache is off" in capsys.readouterr().err


def test_warm_compiles_then_finds(tmp_path, monkeypatch):
    """warm() counts a compile, then a disk hit in a process that forgot it (one small program)."""
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    progs = [warmup.Program("small", SMALL, (jnp.ones(5),), dict(k=2))]
    seen = []
    exec_cache.clear_memory()
    c1 = warmup.warm(progs, progress=lambda k, n, p, s: seen.append((k, n, p.label)))
    exec_cache.clear_memory()
    c2 = warmup.warm(progs)
    exec_cache.clear_memory()
    assert (c1["compiled"], c1["cached"], c2["compiled"], c2["cached"]) == (1, 0, 0, 1)
    assert seen == [(1, 1, "small")]


def test_a_plan_takes_the_coarse_start_once_its_coarse_solve_is_compiled(tmp_path, monkeypatch):
    """With an empty cache a plan compiles two programs (the full grid from its guess and the
    verification), not three; once the coarse solve's program is on disk, as `pronto-jax
    warmup` leaves it, or in this process, the same call takes the coarse-to-fine start; and
    ``coarse`` overrides that either way.  Decided from the cache alone (nothing compiled here:
    a file of the coarse program's key stands for its saved executable)."""
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    ex1 = examples.example1("energy", T=33.0)
    names = lambda chain: [fn.__name__ for fn, _, _ in chain]  # noqa: E731
    assert names(plan.single_program(ex1, 33.0)) == ["solve_program", "check_program"]
    full = plan.single_program(ex1, 33.0, coarse=True)
    assert names(full) == ["solve_program", "refine_program", "check_program"]
    assert full[0][1][0].N == 100 and not plan.coarse_ready(full)
    assert names(plan.single_program(ex1, 33.0, coarse=False)) == ["solve_program", "check_program"]
    # the warm-up's program for this shape is that chain, and its coarse solve is what is checked
    warm = warmup.programs(vehicles=[1], obstacles=[0], N=500, currents=["shear_tanh"], objectives=["energy"])[0]
    assert _key(warm) == _chain_key(full)
    fn, args, static = full[0]
    (tmp_path / (exec_cache.key_of(fn, args, static, programs.program_options(full, 0)) + ".exe")).write_bytes(b"")
    assert plan.coarse_ready(full)
    assert _chain_key(plan.single_program(ex1, 33.0)) == _chain_key(full)
    assert names(plan.single_program(ex1, 33.0, coarse=False)) == ["solve_program", "check_program"]
    # a grid too short for a coarse start, or a search's step, solves on the full grid anyway
    assert len(plan.single_program(examples.example1("energy", N=100), 33.0, coarse=True)) == 2
    # in this process: the memory of compiled programs counts as well
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: None)
    assert not plan.coarse_ready(full)
    monkeypatch.setitem(exec_cache._MEMORY, exec_cache.key_of(fn, args, static, {}), object())
    assert plan.coarse_ready(full)
    with pytest.raises(ValueError, match="coarse"):
        plan.single_program(ex1, 33.0, coarse="yes")
