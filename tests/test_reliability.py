"""Reliability: bad input, solver faults, interrupted runs, unreachable goals, determinism
(docs/reliability.md).

Bad input is rejected before anything is compiled: through the Python API with a
``ValueError`` naming the argument or key, through the command line with exit code 2
and ONE line on stderr (no traceback), and nothing may be written for them.  The CLI
cases call ``pronto_jax.app.cli.main`` in this process (the ``cli_main`` fixture of
conftest.py); as subprocesses of the installed command, all started at once, they are the
slow ``test_bad_input_cli_subprocess`` (test_too_large_a_grid_is_refused_at_once and
test_cli.py run the command itself for exit code 2 in the default suite).

The solver's faults are reported as statuses, never raised: a divergent problem ends
"diverged" with finite arrays, a line search that cannot make progress ends
"line_search_failed" on the last good iterate.  A goal out of reach in the given T is
"not valid" with its terminal error (CLI exit code 1).  An interrupted sweep leaves no
partial files.  The same inputs give bit-identical outputs, in one process and across
processes.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.app import examples
from pronto_jax.missions.file import MissionFileError, load_mission, loads_mission, save_mission
from pronto_jax.runtime import memory
from pronto_jax.missions import solve_mission
from pronto_jax.missions.plan import POSITION_TOL_M, search_T, solve_energy
from pronto_jax.missions.spec import Formation, Mission, Obstacle, Vehicle

ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def _command():
    """The console script of this environment (next to its python), else ``python -m``."""
    exe = os.path.join(os.path.dirname(sys.executable), "pronto-jax")
    if os.path.exists(exe):
        return [exe]
    found = shutil.which("pronto-jax")
    return [found] if found else [sys.executable, "-m", "pronto_jax.app.cli"]


def run_cli(*args, cwd=None, timeout=600):
    return subprocess.run(_command() + [str(a) for a in args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, env=ENV)


# A small mission (one vehicle, one obstacle, still water, N = 120: the structure of the
# property tests, so the compiled solve is shared with them through the XLA cache).
SMALL_TOML = """\
[mission]
name = "small"
objective = "energy"
T = 30.0
N = 120

[[vehicles]]
start = [0.0, 0.0, 0.3]
goal = [20.0, 0.0, 0.0]

[[obstacles]]
center = [10.0, 1.0]
radius = 1.5
safety = 0.5
"""


def small_mission(T=30.0) -> Mission:
    return Mission(vehicles=(Vehicle((0.0, 0.0, 0.3), (20.0, 0.0, 0.0)),), objective="energy", T=T, N=120,
                   obstacles=(Obstacle((10.0, 1.0), 1.5, 0.5),), name="small")


def test_small_toml_is_the_small_mission():
    m = loads_mission(SMALL_TOML)
    assert m.vehicles == small_mission().vehicles and m.obstacles == small_mission().obstacles
    assert (m.T, m.N) == (30.0, 120)


# -- bad input through the API ----------------------------------------------------------------
V0 = Vehicle((0.0, 0.0, 0.0), (20.0, 0.0, 0.0))
NAN, INF = float("nan"), float("inf")


def _f(x, u, t, p):
    return p["a"] * x + u


def _l(x, u, t, p):
    return u @ u


def _m(x, p):
    return x @ x


def _core(**kw):
    args = dict(x0=[1.0], T=1.0, N=10)
    args.update(kw)
    return pj.Problem(_f, _l, _m, args["x0"], args["T"], args["N"], {"a": 1.0}, n_inputs=1)


def _toml(**replace):
    """SMALL_TOML with whole lines replaced: {"old line": "new line(s)"}."""
    text = SMALL_TOML
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


TWO_VEHICLES = SMALL_TOML + '\n[[vehicles]]\nstart = [0.0, 0.0, 0.0]\ngoal = [20.0, 8.0, 0.0]\n' \
                            '\n[safety]\nvehicle_distance = 3.0\n'
FORMATION = SMALL_TOML + '\n[formation]\nleader = 1\noffsets = [[0, 0], [5, 0]]\n'

API_CASES = {
    "nan start": (lambda: Vehicle((NAN, 0.0, 0.0), (20.0, 0.0, 0.0)), "start"),
    "infinite start": (lambda: Vehicle((0.0, INF, 0.0), (20.0, 0.0, 0.0)), "start"),
    "nan x0 (core)": (lambda: _core(x0=[NAN]), "x0"),
    "infinite x0 (solve_energy)": (lambda: solve_energy(small_mission(), x0=np.full(6, INF)), "x0"),
    "T = 0": (lambda: Mission(vehicles=(V0,), T=0.0), "T"),
    "T < 0": (lambda: Mission(vehicles=(V0,), T=-3.0), "T"),
    "T = 0 (solve_energy)": (lambda: solve_energy(small_mission(), T=0.0), "T"),
    "T nan (solve_energy)": (lambda: solve_energy(small_mission(), T=NAN), "T"),
    "T < 0 (core)": (lambda: _core(T=-1.0), "T"),
    "N = 1": (lambda: Mission(vehicles=(V0,), T=30.0, N=1), "N"),
    "N = 1 (core)": (lambda: _core(N=1), "N"),
    "N not an integer": (lambda: Mission(vehicles=(V0,), T=30.0, N=100.0), "N"),
    "start inside an obstacle": (lambda: Mission(vehicles=(Vehicle((10.0, 0.0, 0.0), (20.0, 0.0, 0.0)),), T=30.0,
                                                 obstacles=(Obstacle((10.0, 0.5), 1.0, 0.5),)), "vehicle 0 start"),
    "goal inside an obstacle": (lambda: Mission(vehicles=(V0,), T=30.0, obstacles=(Obstacle((19.0, 0.0), 1.0, 0.5),)),
                                "vehicle 0 goal"),
    "overlapping starts": (lambda: Mission(vehicles=(V0, Vehicle((0.0, 0.0, 0.0), (20.0, 8.0, 0.0))), T=30.0,
                                           vehicle_distance=3.0), "starts"),
    "negative radius": (lambda: Obstacle((5.0, 5.0), -1.0), "obstacle radius"),
    "negative safety": (lambda: Obstacle((5.0, 5.0), 1.0, -0.5), "obstacle safety"),
    "formation offsets for missing vehicles": (
        lambda: Mission(vehicles=(V0,), T=30.0, formation=Formation(0, ((0.0, 0.0), (5.0, 0.0)))), "formation offsets"),
    "formation leader missing": (
        lambda: Mission(vehicles=(V0,), T=30.0, formation=Formation(3, ((0.0, 0.0),))), "formation leader"),
    "malformed TOML": (lambda: loads_mission("[mission\nname = = 'x'\n"), "invalid TOML"),
    "unknown key": (lambda: loads_mission(_toml(**{"N = 120": "N = 120\nspeed = 3"})), "mission.speed"),
    "unknown table": (lambda: loads_mission(SMALL_TOML + "\n[wind]\nspeed = 3\n"), "wind"),
    "wrong type: T a string": (lambda: loads_mission(_toml(**{"T = 30.0": 'T = "soon"'})), "mission.T"),
    "wrong type: N a float": (lambda: loads_mission(_toml(**{"N = 120": "N = 120.5"})), "mission.N"),
    "wrong type: start a string": (lambda: loads_mission(_toml(**{"start = [0.0, 0.0, 0.3]": 'start = "here"'})),
                                   "vehicles[1].start"),
    "wrong type: T (Python)": (lambda: Mission(vehicles=(V0,), T="30"), "T"),
    "wrong type: vehicles": (lambda: Mission(vehicles=("boat",), T=30.0), "vehicles"),
    "wrong type: one Vehicle, not a tuple": (lambda: Mission(vehicles=V0, T=30.0), "vehicles"),
    "wrong type: one Obstacle, not a tuple": (lambda: Mission(vehicles=(V0,), T=30.0, obstacles=Obstacle((5, 5), 1.0)),
                                              "obstacles"),
    "wrong type: formation offsets None": (lambda: Formation(0, None), "formation offsets"),
    "nan start (TOML)": (lambda: loads_mission(_toml(**{"start = [0.0, 0.0, 0.3]": "start = [nan, 0.0, 0.3]"})),
                         "vehicles[1].start"),
    "T = 0 (TOML)": (lambda: loads_mission(_toml(**{"T = 30.0": "T = 0"})), "mission.T"),
    "N = 1 (TOML)": (lambda: loads_mission(_toml(**{"N = 120": "N = 1"})), "mission.N"),
    "negative radius (TOML)": (lambda: loads_mission(_toml(**{"radius = 1.5": "radius = -1.5"})), "obstacles[1].radius"),
    "start inside an obstacle (TOML)": (lambda: loads_mission(_toml(**{"center = [10.0, 1.0]": "center = [0.0, 1.0]"})),
                                        "vehicles[1].start"),
    "overlapping starts (TOML)": (lambda: loads_mission(TWO_VEHICLES), "vehicles[2].start"),
    "formation offsets for missing vehicles (TOML)": (lambda: loads_mission(FORMATION), "formation.offsets"),
    "unknown scenario": (lambda: examples.get("example9"), "example9"),
    # a grid no machine holds (about 1.2 TB and 0.8 TB): refused before anything is built
    "N too large (core)": (lambda: _core(N=10**9), "N = 1000000000: a solve needs about"),
    "N too large (solve_energy)": (lambda: solve_energy(small_mission().replace(N=50_000_000)), "N = 50000000"),
    "N too large (solve_mission)": (lambda: solve_mission(small_mission().replace(N=50_000_000)), "N = 50000000"),
    "batch too large (search_T)": (lambda: search_T(small_mission().replace(N=2_000_000), np.linspace(20, 40, 64)),
                                   "a batch of 64 simultaneous solves"),
}


@pytest.mark.parametrize("case", list(API_CASES))
def test_bad_input_api(case):
    make, names = API_CASES[case]
    with pytest.raises(ValueError) as info:
        make()
    msg = str(info.value)
    assert names in msg, msg
    assert "\n" not in msg.strip(), msg


@pytest.mark.parametrize("T", ["abc", [30.0, 40.0], True], ids=["str", "list", "bool"])
def test_solve_energy_rejects_a_T_of_the_wrong_type(T):
    with pytest.raises(ValueError, match=r"^T: "):
        solve_energy(small_mission(), T=T)


def test_memory_limit_refuses_and_admits(monkeypatch):
    """The estimate against a set limit: a grid over it is refused naming N and both sizes, one
    under it is built; ``off`` turns the check off (a Problem holds no grid-sized array)."""
    need = memory.solve_bytes(10**7, 1, 1)  # _core: n = m = 1, no constraints
    assert need == pytest.approx(memory.XLA_FACTOR * 8 * memory.step_floats(1, 1) * (10**7 + 1))
    monkeypatch.setenv(memory.ENV, str(need // 2))
    with pytest.raises(ValueError, match=r"^N = 10000000: a solve needs about .* of memory, this machine has "
                                         r".* available; lower N"):
        _core(N=10**7)
    assert _core(N=10).N == 10  # a normal grid passes under the same limit
    monkeypatch.setenv(memory.ENV, str(2 * need))
    assert _core(N=10**7).N == 10**7
    monkeypatch.setenv(memory.ENV, "off")
    assert _core(N=10**9).N == 10**9
    monkeypatch.setenv(memory.ENV, "lots")
    with pytest.raises(ValueError, match=memory.ENV):
        _core(N=10)


def test_memory_estimate_grows_with_the_grid_the_batch_and_the_stages():
    one = memory.solve_bytes(1000, 6, 2, 2)
    assert memory.solve_bytes(2001, 6, 2, 2) == pytest.approx(2 * one, rel=1e-12)  # (N + 1) grid points
    assert memory.solve_bytes(1000, 6, 2, 2, batch=12) == pytest.approx(12 * one, rel=1e-12)
    assert memory.solve_bytes(1000, 6, 2, 2, stages=6) > one
    assert memory._parse_size("64G") == 64 * 10**9 and memory._parse_size("1.5 GiB") == int(1.5 * 2**30)
    assert memory._parse_size("512MB") == 512 * 10**6 and memory._parse_size("off") is None
    assert memory.available_bytes() is None or memory.available_bytes() > 0


_PEAK_RSS = """
import sys
from pronto_jax.app import examples
from pronto_jax.missions import build, plan, spec
N = int(sys.argv[1])
mission = examples.example1("energy", T=33.0, N=N).replace(tuning=spec.Tuning(max_iter=3, barrier_stages=1))
plan.solve_energy(mission)
# VmHWM, the peak of this process's own memory map; not getrusage's ru_maxrss, which Linux
# carries over exec from the forking parent (a pytest worker of a GB or more: the same peak for both N)
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(hwm * 1024, build.check_memory(mission))
"""


@pytest.mark.slow
def test_memory_estimate_matches_a_measured_peak():
    """The estimate of the grid-dependent memory against the measured one: the peak resident set
    of a fresh process solving Example 1 (3 iterations: the loop's arrays do not grow with them)
    at N = 40000 less that at N = 500 (JAX and the compiled program), within a factor 2."""
    env = dict(ENV, PRONTO_JAX_CACHE="off")  # both processes compile: the same constant in both

    def peak(N):
        out = subprocess.run([sys.executable, "-c", _PEAK_RSS, str(N)], capture_output=True, text=True,
                             timeout=600, env=env)
        assert out.returncode == 0, out.stderr
        rss, est = out.stdout.split()[-2:]
        return int(rss), int(est)

    (rss0, est0), (rss1, est1) = peak(500), peak(40000)
    assert rss1 > rss0, f"peak resident set {rss1} B at N = 40000 not above {rss0} B at N = 500"
    ratio = (est1 - est0) / (rss1 - rss0)
    assert 1 / 2 <= ratio <= 2, (ratio, rss1 - rss0, est1 - est0)


def test_mission_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text(_toml(**{"radius = 1.5": "radius = -1.5"}))
    with pytest.raises(MissionFileError) as info:
        load_mission(p)
    assert str(info.value).startswith(f"{p}: obstacles[1].radius: ")
    assert info.value.key == "obstacles[1].radius"


def test_unwritable_output_api(tmp_path):
    """Writing below a regular file fails with an OSError naming the path (the API's
    writers raise OSError for the file system, ValueError for bad values)."""
    from pronto_jax.app import cli

    plain = tmp_path / "plain_file"
    plain.write_text("not a directory")
    with pytest.raises(OSError, match="plain_file"):
        save_mission(small_mission(), plain / "m.toml")
    with pytest.raises(OSError, match="plain_file"):
        cli._prepare_dir(str(plain / "out"))


# -- bad input through the command line --------------------------------------------------------
def _cli_cases(tmp):
    files = {
        "nan start": _toml(**{"start = [0.0, 0.0, 0.3]": "start = [nan, 0.0, 0.3]"}),
        "infinite start": _toml(**{"start = [0.0, 0.0, 0.3]": "start = [0.0, inf, 0.3]"}),
        "T = 0": _toml(**{"T = 30.0": "T = 0"}),
        "N = 1": _toml(**{"N = 120": "N = 1"}),
        "start inside an obstacle": _toml(**{"center = [10.0, 1.0]": "center = [0.0, 1.0]"}),
        "overlapping starts": TWO_VEHICLES,
        "negative radius": _toml(**{"radius = 1.5": "radius = -1.5"}),
        "formation offsets for missing vehicles": FORMATION,
        "malformed TOML": "[mission\nname = = 'x'\n",
        "unknown key": _toml(**{"N = 120": "N = 120\nspeed = 3"}),
        "wrong type": _toml(**{"T = 30.0": 'T = "soon"'}),
    }
    mentions = {
        "nan start": "vehicles[1].start", "infinite start": "vehicles[1].start", "T = 0": "mission.T",
        "N = 1": "mission.N", "start inside an obstacle": "vehicles[1].start", "overlapping starts": "vehicles[2].start",
        "negative radius": "obstacles[1].radius", "formation offsets for missing vehicles": "formation.offsets",
        "malformed TOML": "invalid TOML", "unknown key": "mission.speed", "wrong type": "mission.T",
    }
    cases = {}
    for name, text in files.items():
        path = tmp / (re.sub(r"\W+", "_", name) + ".toml")
        path.write_text(text)
        cases[name] = (["solve", path], mentions[name])
    good = tmp / "good.toml"
    good.write_text(SMALL_TOML)
    plain = tmp / "plain_file"
    plain.write_text("not a directory")
    cases.update({
        "T = 0 (--T)": (["solve", good, "--T", "0"], "T"),
        "unknown scenario": (["solve", "example9"], "example9"),
        "unwritable output directory": (["solve", good, "--out", plain / "sub"], "plain_file"),
        "unwritable sweep directory": (["sweep", good, "--T-range", "20", "30", "--count", "2", "--out",
                                        plain / "sub"], "plain_file"),
    })
    return cases


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory):
    """Every bad-input CLI case, run as concurrent subprocesses: {case: (proc, mentions, out)}."""
    tmp = tmp_path_factory.mktemp("bad_input")
    cases = _cli_cases(tmp)
    procs = {}
    for name, (args, mentions) in cases.items():
        out = tmp / ("out_" + re.sub(r"\W+", "_", name))
        if "--out" not in args:
            args = args + ["--out", out]
        p = subprocess.Popen(_command() + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, cwd=tmp, env=ENV)
        procs[name] = (p, mentions, out)
    results = {}
    try:
        for name, (p, mentions, out) in procs.items():
            stdout, stderr = p.communicate(timeout=600)
            results[name] = (p.returncode, stdout, stderr, mentions, out)
    finally:
        for p, _, _ in procs.values():
            if p.poll() is None:
                p.kill()
    return results


CLI_CASES = ["nan start", "infinite start", "T = 0", "N = 1", "start inside an obstacle", "overlapping starts",
             "negative radius", "formation offsets for missing vehicles", "malformed TOML", "unknown key",
             "wrong type", "T = 0 (--T)", "unknown scenario", "unwritable output directory",
             "unwritable sweep directory"]


def _check_bad_input_cli(rc, stdout, stderr, mentions, out):
    assert rc == 2, (stdout, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("pronto-jax") and "error" in lines[0], lines[0]
    assert mentions in lines[0], lines[0]
    assert "Traceback" not in stderr + stdout
    assert not (out.exists() and os.listdir(out)), "nothing is written on bad input"


@pytest.mark.parametrize("case", CLI_CASES)
def test_bad_input_cli(case, tmp_path, cli_main):
    args, mentions = _cli_cases(tmp_path)[case]
    out = tmp_path / "out"
    if "--out" not in args:
        args = args + ["--out", out]
    _check_bad_input_cli(*cli_main(*args), mentions, out)


@pytest.mark.slow
@pytest.mark.parametrize("case", CLI_CASES)
def test_bad_input_cli_subprocess(case, cli_results):
    _check_bad_input_cli(*cli_results[case])


def test_too_large_a_grid_is_refused_at_once(tmp_path):
    """N = 50000000 (a solve ran 45 s, took 7.7 GB and failed inside XLA): exit 2 with one line
    naming N and the memory, from the sizes alone: a few seconds of CPU (the import), no solve."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = run_cli("solve", "example1", "--N", "50000000", "--quiet", "--out", tmp_path / "out")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert re.fullmatch(r"pronto-jax: error: N = 50000000: a solve needs about \d+ GB of memory, this machine "
                        r"has [\d.]+ [GM]B available; lower N \(or set PRONTO_JAX_MEMORY_LIMIT\)", line), line
    assert cpu < 20, f"{cpu:.1f} s of CPU: more than importing takes"
    assert not (tmp_path / "out").exists()


def test_every_cli_case_is_checked(tmp_path):
    assert sorted(CLI_CASES) == sorted(_cli_cases(tmp_path))


# -- faults inside the solver ------------------------------------------------------------------
def _finite(*arrays):
    return all(bool(np.all(np.isfinite(np.asarray(a)))) for a in arrays)


def test_divergence_is_reported_with_finite_arrays():
    """x' = 60 x + u over T = 10 s with N = 3: one RK4 step multiplies x by ~7e7, so the
    first rollout is beyond the divergence threshold."""
    prob = pj.Problem(_f, _l, _m, [1.0], 10.0, 3, {"a": 60.0}, n_inputs=1)
    sol = pj.solve(prob)
    assert sol.status_name == "diverged"
    assert sol.message.startswith("diverged: ")
    assert not bool(sol.converged)
    assert _finite(sol.t, sol.x, sol.u, sol.K)
    assert np.max(np.abs(np.asarray(sol.x))) <= pj.Options().divergence_threshold
    assert float(sol.cost) == math.inf  # no finite iterate: the cost says so
    np.testing.assert_array_equal(np.asarray(sol.x[0]), [1.0])


def _nan_away_l(x, u, t, p):
    """(u − 1)², NaN as soon as u leaves the start u = 0: every trial step is non-finite."""
    return (u[0] - 1.0) ** 2 + jnp.where(u[0] != 0.0, jnp.nan, 0.0)


def _wall_l(x, u, t, p):
    """(u − 1)², NaN beyond u = 0.5: the line search creeps up to the wall and stalls."""
    return (u[0] - 1.0) ** 2 + jnp.where(u[0] > 0.5, jnp.nan, 0.0)


def _int_f(x, u, t, p):
    return u


def _zero_m(x, p):
    return 0.0 * x[0]


def _numpy_cost(sol, T, N):
    u = np.asarray(sol.u)[:, 0]
    return T / N * np.sum((u - 1.0) ** 2)


def test_line_search_fails_at_once_and_keeps_the_start():
    T, N = 2.0, 10
    prob = pj.Problem(_int_f, _nan_away_l, _zero_m, [0.0], T, N, n_inputs=1)
    sol = pj.solve(prob)
    assert sol.status_name == "line_search_failed"
    assert sol.message.startswith("line_search_failed: ")
    assert int(sol.iterations) == 1
    np.testing.assert_array_equal(np.asarray(sol.u), 0.0)  # the start, the last good iterate
    np.testing.assert_array_equal(np.asarray(sol.x), 0.0)
    assert float(sol.cost) == pytest.approx(T)  # J = Σ h (0 − 1)²
    assert _finite(sol.x, sol.u, sol.K, sol.cost, sol.raw_cost)
    assert float(sol.history.step[0]) == 0.0


def test_line_search_stalls_at_a_wall_and_keeps_the_last_good_iterate():
    T, N = 2.0, 10
    prob = pj.Problem(_int_f, _wall_l, _zero_m, [0.0], T, N, n_inputs=1)
    sol = pj.solve(prob)
    assert sol.status_name == "line_search_failed"
    it = int(sol.iterations)
    assert 1 < it < pj.Options().max_iter
    u = np.asarray(sol.u)
    assert np.all(u <= 0.5) and np.all(u > 0.45)  # crept up to the wall, never past it
    assert _finite(sol.x, sol.u, sol.K, sol.cost)
    assert float(sol.cost) == pytest.approx(_numpy_cost(sol, T, N), rel=1e-12)
    costs = np.asarray(sol.history.cost)[:it]
    assert np.all(np.isfinite(costs)) and np.all(np.diff(costs) <= 0)
    assert float(sol.history.step[it - 1]) == 0.0  # the failed iteration took no step
    assert float(sol.cost) == pytest.approx(costs[-1], rel=0, abs=0)  # nothing moved after it


def test_line_search_fails_with_one_backtrack_and_a_strict_armijo():
    """A nonlinear problem (the pendulum) with max_backtracks=1 and armijo_c near 1."""
    sys.path.insert(0, os.path.dirname(__file__))
    from problems import pendulum

    prob = pendulum(T=4.0, N=40)
    sol = pj.solve(prob, options=pj.Options(max_backtracks=1, armijo_c=0.999))
    assert sol.status_name == "line_search_failed"
    assert _finite(sol.x, sol.u, sol.K, sol.cost)
    it = int(sol.iterations)
    costs = np.asarray(sol.history.cost)[:it]
    assert np.all(np.isfinite(costs))
    assert float(sol.cost) == costs[-1]  # the iterate the failed line search started from
    assert float(sol.history.step[it - 1]) == 0.0


# -- interrupted runs --------------------------------------------------------------------------
def _no_partial_files(out):
    """Nothing, or only complete files: no temporary names, a complete CSV, a whole PNG."""
    if not out.exists():
        return
    names = sorted(os.listdir(out))
    assert not [n for n in names if n.startswith(".") or ".tmp" in n], names
    assert set(names) <= {"tradeoff.csv", "tradeoff.png"}, names
    if "tradeoff.csv" in names:
        rows = (out / "tradeoff.csv").read_text().splitlines()
        assert rows[0] == "T_s,energy_wh,valid,status" and len(rows) == 9, rows
    if "tradeoff.png" in names:
        data = (out / "tradeoff.png").read_bytes()
        assert data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82")


SWEEP = ["sweep", "example1", "--T-range", "25", "40", "--count", "8"]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_interrupted_sweep_leaves_no_partial_files(tmp_path):
    """SIGINT a couple of seconds into the batched solve: exit 130, one line, no partial file."""
    out = tmp_path / "sweep"
    # an empty cache of its own: with the executables cached the sweep is over before the signal
    env = dict(ENV, PRONTO_JAX_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(_command() + SWEEP + ["--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    try:
        for line in proc.stdout:  # the imports are done and the solve has begun
            seen.append(line)
            if "one batched solve" in line:
                break
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (err, "".join(seen) + rest)
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err, err
    assert "Traceback" not in err
    _no_partial_files(out)


@pytest.mark.slow  # the lost SIGINT lets the whole sweep run (15 s of CPU) for an expected failure
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.xfail(strict=False, reason="reported (issue 7): a SIGINT while `import pronto_jax` imports jax (the "
                   "first seconds of every command, before cli.main's try block) is lost or garbled: raised inside "
                   "jax's gc callback it is printed as 'Exception ignored ... KeyboardInterrupt' and swallowed (the "
                   "command runs on to the end, exit 0); during jaxlib's extension init it becomes an ImportError "
                   "traceback (exit 1); sometimes it vanishes silently")
def test_sigint_during_start_up_is_honoured(tmp_path):
    """SIGINT half a second after the start (while jax is imported): exit 130 promptly, one line."""
    out = tmp_path / "sweep"
    # an empty cache of its own: with the executables cached the sweep is over before the signal
    env = dict(ENV, PRONTO_JAX_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(_command() + SWEEP + ["--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            pytest.fail(f"still running 30 s after SIGINT: the interrupt was lost; stderr: {err[-400:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    _no_partial_files(out)


# -- a goal out of reach -----------------------------------------------------------------------
UNREACHABLE_T = 5.0  # 20 m in 5 s needs 4 m/s; the top speed is ≈ 1.42 m/s


def _terminal_error_in(message):
    m = re.search(r"terminal position error ([0-9.eE+-]+) m > ([0-9.]+) m", message)
    assert m, message
    return float(m.group(1)), float(m.group(2))


@pytest.mark.xdist_group("small_mission")  # the compiled solve of test_properties.py
def test_unreachable_goal_api():
    res = solve_energy(small_mission(T=UNREACHABLE_T))
    assert not res.valid
    assert res.message.startswith("not valid: ")
    err, tol = _terminal_error_in(res.message)
    assert tol == POSITION_TOL_M
    assert err == pytest.approx(res.terminal_position_error, rel=5e-3)
    assert err > 20.0 - 1.42 * UNREACHABLE_T - 0.5  # farther than any vehicle could have come
    s = res.summary()
    assert s["valid"] is False and s["message"] == res.message
    assert _finite(res.x, res.u)


def _unreachable_goal_file(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text(_toml(**{"T = 30.0": f"T = {UNREACHABLE_T}"}))
    return path


def _check_unreachable_goal_cli(rc, stdout, stderr, out):
    assert rc == 1, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "not valid" in lines[0], stderr
    err, _ = _terminal_error_in(lines[0])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["valid"] is False
    assert err == pytest.approx(summary["terminal_position_error_m"], rel=5e-3)
    assert "terminal position error" in summary["message"]


@pytest.mark.xdist_group("small_mission")  # the compiled solve of test_properties.py
def test_unreachable_goal_cli(tmp_path, cli_main):
    """In this process, one start (the compiled single solve of test_unreachable_goal_api
    serves it; the multi-start's programs are the slow test below); the console script's
    exit code 1 is test_cli.py's test_invalid_plan_exits_1."""
    out = tmp_path / "out"
    rc, stdout, stderr = cli_main("solve", _unreachable_goal_file(tmp_path), "--starts", "1", "--out", out, "--quiet")
    _check_unreachable_goal_cli(rc, stdout, stderr, out)


@pytest.mark.slow
def test_unreachable_goal_cli_subprocess(tmp_path):
    """The console script with the default multi-start."""
    out = tmp_path / "out"
    proc = run_cli("solve", _unreachable_goal_file(tmp_path), "--out", out, "--quiet")
    _check_unreachable_goal_cli(proc.returncode, proc.stdout, proc.stderr, out)


# -- determinism -------------------------------------------------------------------------------
def _digest(res) -> dict:
    sol = res.solution
    out = {name: hashlib.sha256(np.asarray(getattr(sol, name)).tobytes()).hexdigest()
           for name in ("x", "u", "K", "cost", "iterations")}
    out["resim_x"] = hashlib.sha256(np.ascontiguousarray(res.resim_x).tobytes()).hexdigest()
    return out


DIGEST_SCRIPT = textwrap.dedent("""
    import hashlib, json, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    import test_reliability as tr
    res = tr.solve_energy(tr.small_mission())
    print("DIGEST " + json.dumps(tr._digest(res)))
""")


def _digests_of_other_processes(n):
    """``_digest`` of the small mission solved in ``n`` fresh processes, started at once; and
    a function that waits for them."""
    script = DIGEST_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)))
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=ENV) for _ in range(n)]

    def wait():
        try:
            others = []
            for p in procs:
                stdout, stderr = p.communicate(timeout=600)
                assert p.returncode == 0, stderr
                line = [ln for ln in stdout.splitlines() if ln.startswith("DIGEST ")][-1]
                others.append(json.loads(line[len("DIGEST "):]))
            return others
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()

    return wait


@pytest.mark.xdist_group("small_mission")  # the compiled solve of test_properties.py
def test_same_inputs_give_bit_identical_outputs():
    """Two solves in this process, and one in a fresh process (the slow test below: two)."""
    wait = _digests_of_other_processes(1)  # started now, solving while this process does
    a = _digest(solve_energy(small_mission()))
    b = _digest(solve_energy(small_mission()))
    (other,) = wait()
    assert a == b, "two solves in one process differ"
    assert other == a, "a separate process differs from this one"


@pytest.mark.slow
def test_same_inputs_give_bit_identical_outputs_in_two_fresh_processes():
    wait = _digests_of_other_processes(2)
    a = _digest(solve_energy(small_mission()))
    others = wait()
    assert others[0] == others[1], "two processes differ"
    assert others[0] == a, "a separate process differs from this one"
