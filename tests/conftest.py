"""Shared test set-up: float64, one thread per XLA computation, and the mission solves
that several test modules check (each solved once per test process).

The default suite runs as ``pytest -n 2 --dist loadgroup -m "not slow"`` (``make test``).
A session fixture runs once in each xdist worker that needs it, so the tests that
share one are put in one ``xdist_group`` (see :func:`pytest_collection_modifyitems`):
the solve, and the compile of its program, then happen once per run, not once per
worker.  Compiled programs are also shared between the workers and the subprocesses
the CLI tests start through the persistent compilation cache (``PRONTO_JAX_CACHE``).

What the default suite leaves out for time (each a compile of its own, or a subprocess
per case) is marked slow and run by CI after it (.ci/run).
"""
import inspect
import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pronto_jax  # noqa: E402

pronto_jax.configure()  # the persistent compilation cache, as the applications have it

#: Session fixtures that solve a mission, by the xdist group of the tests that use them.  A
#: test that uses any of them runs in that group (one worker), unless it names its own group.
SHARED_SOLVES = {
    "ex1_energy": "example1", "ex1_time": "example1", "ex2_energy": "example1",
}


_TESTS = os.path.dirname(os.path.abspath(__file__))


def _shared_fixtures(item):
    """The module- and session-scoped fixtures of this folder that ``item`` uses (each set up
    once per worker that runs a test using it: usually a solve and its compile)."""
    names = []
    for name, defs in getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {}).items():
        fd = defs[-1]
        try:
            where = os.path.abspath(inspect.getfile(fd.func))
        except TypeError:
            continue
        if getattr(fd, "_autouse", False):  # every test uses it: it shares no solve
            continue
        if fd.scope in ("module", "session") and where.startswith(_TESTS + os.sep):
            names.append(SHARED_SOLVES.get(name, f"{os.path.basename(where)}::{name}"))
    return names


def pytest_collection_modifyitems(config, items):
    """One xdist group for the tests that share a module or session fixture (joined through
    every fixture they use), so that its solve is set up in one worker only; a test that
    names its own group keeps it."""
    parent = {}

    def find(a):
        while parent.setdefault(a, a) != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    uses = {}
    for item in items:
        names = _shared_fixtures(item)
        uses[item.nodeid] = names
        for a, b in zip(names, names[1:]):
            parent[find(a)] = find(b)
    for item in items:
        if item.get_closest_marker("xdist_group") or not uses[item.nodeid]:
            continue
        roots = sorted({find(n) for n in uses[item.nodeid]})
        item.add_marker(pytest.mark.xdist_group(roots[0]))


# -- the reference scenarios at their default grids (pronto_jax.app.examples) -----------------------
@pytest.fixture(scope="session")
def ex1_time():
    """Example 1, minimum time (the CPU's bisection search); with the number of traces of the
    mission programs during the search."""
    from pronto_jax.app import examples
    from pronto_jax.missions import mintime, plan

    before = sum(plan.TRACE_COUNT.values())
    res = mintime.solve_time(examples.example1("time"), strategy="bisect")  # the search (free T: test_free_time)
    return res, sum(plan.TRACE_COUNT.values()) - before


@pytest.fixture(scope="session")
def ex1_energy():
    """Example 1, minimum energy at T = 33 s (N = 500)."""
    from pronto_jax.app import examples
    from pronto_jax.missions import plan

    return plan.solve_energy(examples.example1("energy", T=33.0))


@pytest.fixture(scope="session")
def ex2_energy():
    """Example 2 (the obstacle), minimum energy at T = 35 s (N = 500)."""
    from pronto_jax.app import examples
    from pronto_jax.missions import plan

    return plan.solve_energy(examples.example2("energy", T=35.0))


# -- the command line, in this process --------------------------------------------------------
@pytest.fixture
def cli_main(capsys, monkeypatch, tmp_path):
    """``pronto_jax.app.cli.main`` called in this process (no start-up of a new Python and JAX):
    ``cli_main(*args) -> (exit code, stdout, stderr)``, run in ``tmp_path``.  argparse's
    exits (``--help``, usage errors) come back as their codes.  The console script itself
    is exercised by the subprocess tests of test_cli.py and test_reliability.py."""
    from pronto_jax.app import cli

    monkeypatch.chdir(tmp_path)

    def call(*args):
        capsys.readouterr()
        try:
            rc = cli.main([str(a) for a in args])
        except SystemExit as exit_:
            rc = exit_.code
        out, err = capsys.readouterr()
        return rc, out, err

    return call


# -- a worker's memory, bounded between test modules --------------------------------------------
#: Resident memory (MiB) above which a worker forgets its compiled programs after a module.
WORKER_MEMORY_MIB = 2048


def _resident_mib() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):  # not Linux: no bound
        return 0.0


@pytest.fixture(scope="module", autouse=True)
def _bounded_worker_memory():
    """After a module, a worker above ``WORKER_MEMORY_MIB`` drops its compiled programs (JAX's
    and pronto_jax's executables: the next module loads what it needs from the disk caches)
    and hands the freed heap back to the system.  Without it a slow-suite worker grows past
    5 GiB (each mission's programs hold about 100 MiB, and glibc keeps what they freed), and
    two such workers beside notebook kernels and CLI subprocesses come near the machine's
    memory."""
    yield
    if _resident_mib() <= WORKER_MEMORY_MIB:
        return
    import ctypes
    import gc

    from pronto_jax.runtime import exec_cache

    exec_cache.clear_memory()
    jax.clear_caches()
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass
