"""A fresh process's start: lazy imports, the numpy guess, the executable cache (pronto_jax.runtime.exec_cache)."""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.core import discretize
from pronto_jax.runtime import exec_cache
from pronto_jax.missions import build


def test_rk4_tableau_without_diffrax_is_the_diffrax_one():
    a = discretize._tableau_by_name("rk4")
    b = discretize._from_diffrax(discretize.RK4().tableau, 4)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    assert a.order == b.order == 4


def test_plan_path_imports_no_diffrax_optax_or_matplotlib():
    code = ("import sys, pronto_jax; from pronto_jax.app import cli, examples; "
            "from pronto_jax.missions import plan, programs, build, solve_mission; "
            "m = examples.example2(); build.build_problem(m); build.guess(m, 35.0); "
            "print([k for k in ('diffrax', 'optax', 'equinox', 'matplotlib') if k in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PRONTO_JAX_CACHE="off"))
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_numpy_guess_matches_the_traced_one():
    from pronto_jax.app import examples

    for m in (examples.example1("energy", N=60), examples.example3("time", N=60)):
        a = build.guess(m, 30.0)  # numpy
        b = jax.jit(lambda T: build.guess(m, T))(30.0)  # jax.numpy (T traced)
        for p, q in zip(a, b):
            assert p.dtype == q.dtype == jnp.float64
            np.testing.assert_allclose(np.asarray(p), np.asarray(q), rtol=1e-13, atol=1e-12)


def test_describe_is_stable_or_refuses():
    assert exec_cache.describe((1, 2.5, "a", None)) == exec_cache.describe((1, 2.5, "a", None))
    assert exec_cache.describe(2.5) != exec_cache.describe(2.5000000000000004)
    assert exec_cache.describe(discretize.grid) == "pronto_jax.core.discretize.grid"
    with pytest.raises(exec_cache.Uncacheable):
        exec_cache.describe(lambda x: x)
    with pytest.raises(exec_cache.Uncacheable):
        exec_cache.describe(object())

    def local(x):
        return x

    with pytest.raises(exec_cache.Uncacheable):
        exec_cache.describe(local)
    local.__pronto_key__ = "named"
    assert exec_cache.describe(local) == "named"


def test_the_key_covers_every_layer_of_the_package():
    """A program compiled by another version of the solver (or of any layer) is never loaded:
    every source file of the package is in the key, not only the runtime layer's (the layout of
    issue 28 moved this module into ``runtime/`` and its hash covered that folder alone)."""
    import os
    import pronto_jax
    root = os.path.dirname(os.path.abspath(pronto_jax.__file__))
    on_disk = sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs
                     if f.endswith(".py") and "__pycache__" not in d)
    hashed = sorted(os.path.relpath(p, root) for p in exec_cache.source_files())
    assert hashed == on_disk
    assert {"core/solver.py", "missions/multistart.py", "runtime/exec_cache.py", "__init__.py"} <= set(hashed)


def _prog(x, *, k):
    return jnp.sin(x) * k + jnp.cumsum(x)


_prog.__pronto_key__ = "tests.test_startup._prog"
PROG = jax.jit(_prog, static_argnames=("k",))


def test_save_and_load(tmp_path, monkeypatch):
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    x = jnp.linspace(0.0, 1.0, 7)
    before = dict(exec_cache.STATS)
    exe, _ = exec_cache.compiled(PROG, (x,), dict(k=3))
    assert exec_cache.STATS["compiled"] == before["compiled"] + 1
    assert exec_cache.STATS["saved"] == before["saved"] + 1
    files = os.listdir(tmp_path)
    assert len(files) == 1 and files[0].endswith(".exe")
    exec_cache.clear_memory()
    exe2, _ = exec_cache.compiled(PROG, (x,), dict(k=3))
    assert exec_cache.STATS["disk"] == before["disk"] + 1
    expect = np.sin(np.asarray(x)) * 3 + np.cumsum(np.asarray(x))
    np.testing.assert_allclose(np.asarray(exe2(x)), expect, rtol=1e-15)
    # another static value or shape is another program
    k4, _ = exec_cache.compiled(PROG, (x,), dict(k=4))
    np.testing.assert_allclose(np.asarray(k4(x)), expect + np.sin(np.asarray(x)), rtol=1e-15)
    exec_cache.compiled(PROG, (jnp.ones(8),), dict(k=3))
    assert len(os.listdir(tmp_path)) == 3
    # a damaged entry is discarded and compiled again
    path = os.path.join(tmp_path, files[0])
    with open(path, "wb") as fh:
        fh.write(b"not a pickle")
    exec_cache.clear_memory()
    n = exec_cache.STATS["compiled"]
    exe3, _ = exec_cache.compiled(PROG, (x,), dict(k=3))
    assert exec_cache.STATS["compiled"] == n + 1
    np.testing.assert_allclose(np.asarray(exe3(x)), expect, rtol=1e-15)
    exec_cache.clear_memory()


_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from pronto_jax.app import examples
from pronto_jax.runtime import exec_cache
from pronto_jax.missions import plan, programs
from pronto_jax.missions.spec import Obstacle
obs = [Obstacle((20.0, 2.5), 1.0, 0.5), Obstacle((10.0, 3.0), 0.8, 0.5), Obstacle((31.0, -1.0), 0.6, 0.5)]
n = int(sys.argv[1])
r = plan.solve_energy(examples.example2(N=150).replace(obstacles=tuple(obs[:n])))
exec_cache.flush()  # the saves still being written
print(json.dumps(dict(compile=r.compile_seconds, valid=r.valid, energy=r.total_energy_wh,
                      clearance=r.min_obstacle_clearance_m, wall=time.perf_counter() - t0,
                      stats=exec_cache.STATS)))
"""


@pytest.mark.slow
def test_new_process_new_obstacle_count_loads_the_program(tmp_path):
    """With the cache warm from a 2-obstacle mission, a fresh process solving a 3-obstacle one
    loads the compiled program instead of tracing and compiling it."""
    env = dict(os.environ, PRONTO_JAX_CACHE=str(tmp_path))

    def run(n):
        p = subprocess.run([sys.executable, "-c", _CHILD, str(n)], capture_output=True, text=True, env=env,
                           timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        return json.loads(p.stdout.strip().splitlines()[-1])

    two = run(2)
    # two programs: the solve and the verification (plan.single_program)
    assert two["valid"] and two["stats"]["compiled"] == 2 and two["stats"]["saved"] == 2
    three = run(3)
    assert three["valid"] and three["stats"]["disk"] == 2 and three["stats"]["compiled"] == 0
    # loading is a small part of compiling (0.35 s CPU against about 8 s here; its wall time
    # depends on the machine's load, so the ratio is checked, not the 0.5 s)
    assert three["compile"] < two["compile"] / 5
    assert os.listdir(tmp_path / exec_cache.SUBDIR)


def test_tracing_pauses_the_garbage_collector_and_restores_it():
    import gc

    assert gc.isenabled()
    with exec_cache.collector_paused():
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:  # a collector the caller turned off stays off
        with exec_cache.collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()


_JAX_CACHE_CHILD = """
import os, sys
import jax, jax.numpy as jnp
from pronto_jax.runtime import exec_cache
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

def saved_here(x):
    return jnp.cos(x) * 2.0
saved_here.__pronto_key__ = "tests.saved_here"

def jax_only(x):
    return jnp.tan(x) * 3.0

x = jnp.linspace(0.0, 1.0, 9)
exe, _ = exec_cache.compiled(jax.jit(saved_here), (x,), {})
jax.jit(jax_only).lower(x).compile()
print(sorted(os.listdir(sys.argv[1])))
"""


def test_programs_saved_here_are_not_written_to_jax_cache_too(tmp_path):
    """A program this cache saves is kept once, in its own folder; JAX's persistent cache (in the
    same folder) still gets the programs this cache does not save."""
    p = subprocess.run([sys.executable, "-c", _JAX_CACHE_CHILD, str(tmp_path)], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, PRONTO_JAX_CACHE=str(tmp_path)))
    assert p.returncode == 0, p.stderr[-2000:]
    names = " ".join(eval(p.stdout.strip().splitlines()[-1]))
    assert exec_cache.SUBDIR in names
    assert "jax_only" in names  # the control: JAX's cache is on and writes its entries
    assert "saved_here" not in names
    assert len(os.listdir(tmp_path / exec_cache.SUBDIR)) == 1


_PRIME_CHILD = """
import functools, sys
import jax
from jax._src import compiler
from pronto_jax.app import examples
from pronto_jax.core import verify
from pronto_jax.missions import plan, programs
(solve, a0, s0), (check, a1, s1) = plan.single_program(examples.example1("energy", N=60), 33.0)
sol = jax.eval_shape(functools.partial(solve, **s0), *a0)
if sys.argv[1] == "primed":
    verify.diffrax_ready()
count, orig = [0], compiler.backend_compile_and_load
def counted(*a, **k):
    count[0] += 1
    return orig(*a, **k)
compiler.backend_compile_and_load = counted
check.trace(a1[0], sol, **s1)
print(count[0])
"""


def test_verification_traces_without_compiling_once_diffrax_is_primed():
    """Tracing the verification runs diffrax's eager operations (each an XLA compile) unless
    ``verify.diffrax_ready`` ran them first: ``plan.prepare_single`` runs it while at most one
    program compiles, because while two compile those small compiles wait for seconds."""
    def compiles(mode):
        p = subprocess.run([sys.executable, "-c", _PRIME_CHILD, mode], capture_output=True, text=True,
                           timeout=300, env=dict(os.environ, PRONTO_JAX_CACHE="off"))
        assert p.returncode == 0, p.stderr[-2000:]
        return int(p.stdout.strip().splitlines()[-1])

    assert compiles("plain") >= 1
    assert compiles("primed") == 0


def test_compile_options_are_part_of_the_key_and_reach_xla(tmp_path, monkeypatch):
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    x = jnp.linspace(0.0, 2.0, 11)
    low = {"xla_backend_optimization_level": 0}
    plain = exec_cache.key_of(PROG, (x,), dict(k=2))
    assert exec_cache.key_of(PROG, (x,), dict(k=2), low) == exec_cache.key_of(PROG, (x,), dict(k=2), dict(low))
    assert exec_cache.key_of(PROG, (x,), dict(k=2), low) != plain
    assert exec_cache.key_of(PROG, (x,), dict(k=2), {}) == plain
    # the options are handed to XLA: an unknown one is refused by name
    with pytest.raises(Exception, match="xla_no_such_option"):
        exec_cache.start(PROG, (x,), dict(k=2), background=False, options={"xla_no_such_option": 1})
    exe, _ = exec_cache.compiled(PROG, (x,), dict(k=2))
    exe0 = exec_cache.start(PROG, (x,), dict(k=2), options=low).result()[0]
    exec_cache.flush()  # a program compiled in the background is saved after it is handed over
    assert exe0 is not exe and len(os.listdir(tmp_path)) == 2
    expect = np.sin(np.asarray(x)) * 2 + np.cumsum(np.asarray(x))
    np.testing.assert_allclose(np.asarray(exe0(x)), expect, rtol=1e-15)
    exec_cache.clear_memory()


def test_program_options_of_a_plan():
    """The verification compiles without LLVM optimisation; the last solve, which finishes
    compiling alone, with its code generation split across the cores; the rest as XLA does."""
    from pronto_jax.app import examples
    from pronto_jax.missions import plan, programs

    assert jax.default_backend() == "cpu"
    assert 2 <= programs.codegen_parts() <= 8 and programs.codegen_parts() <= max(2, os.cpu_count())
    cores = {"xla_cpu_parallel_codegen_split_count": programs.codegen_parts()}
    three = plan.single_program(examples.example1("energy", T=33.0), 33.0, coarse=True)
    assert [fn for fn, _, _ in three] == [programs.solve_program, programs.refine_program, programs.check_program]
    assert [programs.program_options(three, i) for i in range(3)] == [{}, cores, programs.CHECK_CPU_OPTIONS]
    two = plan.single_program(examples.example1("time"), 20.0, objective="time", search=True)
    assert [programs.program_options(two, i) for i in range(2)] == [cores, programs.CHECK_CPU_OPTIONS]
    assert programs.CHECK_CPU_OPTIONS == {"xla_backend_optimization_level": 0}


def test_when_busy_runs_once_when_the_interpreter_next_waits_for_xla(tmp_path, monkeypatch):
    import concurrent.futures
    import threading

    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    x = jnp.linspace(0.0, 1.0, 13)
    calls = []
    exec_cache.compiled(PROG, (x,), dict(k=5))
    exec_cache.when_busy(lambda: calls.append("a"))
    exec_cache.compiled(PROG, (x,), dict(k=5))  # from this process's memory: XLA does nothing
    assert calls == []
    go = threading.Event()

    class HeldPool:  # compiles in a thread once the test lets it: result() must wait
        def submit(self, fn):
            fut = concurrent.futures.Future()
            threading.Thread(target=lambda: (go.wait(30), fut.set_result(fn()))).start()
            return fut

    monkeypatch.setattr(exec_cache, "_pool", lambda: HeldPool())
    pending = exec_cache.start(PROG, (x,), dict(k=6))  # traced, compiling in the background
    assert calls == []  # the interpreter is not waiting yet
    threading.Timer(0.2, go.set).start()
    pending.result()
    assert calls == ["a"]
    exec_cache.compiled(PROG, (x,), dict(k=7))
    assert calls == ["a"]  # once
    exec_cache.clear_memory()
    exec_cache.when_busy(lambda: calls.append("b"))
    exec_cache.compiled(PROG, (x,), dict(k=5))  # loaded from disk
    assert calls == ["a", "b"] and exec_cache.STATS["disk"] >= 1
    exec_cache.clear_memory()


def test_background_import_waits_for_xla_and_pauses_the_collector(tmp_path, monkeypatch):
    import gc
    import time

    from pronto_jax.app import cli

    (tmp_path / "pj_bg_probe.py").write_text("import gc\nCOLLECTOR_ON = gc.isenabled()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(exec_cache, "_WHEN_BUSY", [])
    imp = cli.import_in_background("pj_bg_probe")
    time.sleep(0.3)
    assert "pj_bg_probe" not in sys.modules  # waiting for XLA
    exec_cache._busy()
    imp.join(60)
    assert sys.modules["pj_bg_probe"].COLLECTOR_ON is False and gc.isenabled()
    # join starts an import nothing else started
    (tmp_path / "pj_bg_probe2.py").write_text("X = 1\n")
    imp2 = cli.import_in_background("pj_bg_probe2")
    imp2.join(60)
    assert sys.modules["pj_bg_probe2"].X == 1
    for name in ("pj_bg_probe", "pj_bg_probe2"):
        sys.modules.pop(name, None)


def test_collector_pauses_overlapping_in_two_threads():
    import gc
    import threading

    inside, leave = threading.Event(), threading.Event()

    def other():
        with exec_cache.collector_paused():
            inside.set()
            leave.wait(30)

    assert gc.isenabled()
    with exec_cache.collector_paused():
        th = threading.Thread(target=other)
        th.start()
        inside.wait(30)
    assert not gc.isenabled()  # the other thread's pause is still on
    leave.set()
    th.join(30)
    assert gc.isenabled()


def test_freeze_imports():
    import gc

    from pronto_jax.app import cli

    try:
        cli.freeze_imports()
        assert gc.get_freeze_count() > 1000  # jax, numpy, pronto_jax: left out of collections
    finally:
        gc.unfreeze()


def test_background_compiles_are_saved_after_they_are_handed_over(tmp_path, monkeypatch):
    """A program compiled in the background is written to disk after ``result()`` has it:
    ``flush()`` waits for the write, and a lookup on disk waits for it too (no second compile)."""
    import threading

    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    release = threading.Event()
    real_save = exec_cache._save

    def slow_save(path, exe, key=None):
        release.wait(30)
        real_save(path, exe, key)

    monkeypatch.setattr(exec_cache, "_save", slow_save)
    x = jnp.linspace(0.0, 1.0, 17)
    exe, _ = exec_cache.start(PROG, (x,), dict(k=8)).result()
    assert os.listdir(tmp_path) == []  # handed over, not yet written
    np.testing.assert_allclose(np.asarray(exe(x)), np.sin(np.asarray(x)) * 8 + np.cumsum(np.asarray(x)), rtol=1e-15)
    threading.Timer(0.2, release.set).start()
    exec_cache.clear_memory()
    n = exec_cache.STATS["compiled"]
    exec_cache.compiled(PROG, (x,), dict(k=8))  # waits for the write, then loads it
    assert exec_cache.STATS["compiled"] == n and len(os.listdir(tmp_path)) == 1
    exec_cache.flush()
    exec_cache.clear_memory()
