"""The ``pronto-jax`` command.

Run as a user would run it (the installed console script, a subprocess) for one case of
each exit code: a valid plan (Example 1, minimum energy at T = 33 s, shared by the module
and compared with the Python API's solve, the session fixture ``ex1_energy``), a plan that
is not valid (1), bad input (2) and Ctrl-C (130).  The other bad-input cases, ``--help``
and ``examples`` call ``pronto_jax.app.cli.main`` in this process (the ``cli_main`` fixture of
conftest.py), which spares each the start-up of Python and JAX; all of them as
subprocesses are the slow ``test_bad_input_exits_2_with_one_line_subprocess``.
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))

# With the session fixtures of Examples 1 and 2 (conftest.py) in one xdist worker: the
# module's solves (and, through the persistent compilation cache, the command's) share
# their compiled programs, and the module fixtures run once.
pytestmark = pytest.mark.xdist_group("example1")


def _command():
    """The console script of this environment (next to its python), else ``python -m``."""
    exe = os.path.join(os.path.dirname(sys.executable), "pronto-jax")
    if os.path.exists(exe):
        return [exe]
    found = shutil.which("pronto-jax")
    return [found] if found else [sys.executable, "-m", "pronto_jax.app.cli"]


def run(*args, cwd=None, timeout=900):
    return subprocess.run(_command() + [str(a) for a in args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, env=dict(os.environ, PYTHONWARNINGS="ignore"))


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "ex1"
    js = out.parent / "alone.json"
    proc = run("solve", "example1", "--objective", "energy", "--T", "33", "--out", out, "--json", js)
    return proc, out, js


def test_solve_writes_every_file(solved):
    proc, out, js = solved
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    names = sorted(os.listdir(out))
    assert names == ["map.png", "propeller_speeds.png", "summary.json", "trajectory.csv", "trajectory.npz"]
    for n in names:
        assert os.path.getsize(out / n) > 0
    # progress: the scenario, the iteration table and where the files went
    assert "example1" in proc.stdout and "iter" in proc.stdout and "decrement" in proc.stdout
    assert str(out / "summary.json") in proc.stdout


def test_summary_matches_the_api(solved, ex1_energy):
    proc, out, js = solved
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(js.read_text()) == summary
    for key in ("objective", "T", "energy_wh", "valid", "converged", "status", "iterations",
                "terminal_position_error_m", "min_obstacle_clearance_m", "min_vehicle_separation_m",
                "rps_min", "rps_max", "compile_seconds", "solve_seconds", "vehicles"):
        assert key in summary, key
    assert summary["min_obstacle_clearance_m"] is None and summary["min_vehicle_separation_m"] is None
    (veh,) = summary["vehicles"]
    assert veh["start"] == pytest.approx([40.0, 0.0, np.pi]) and veh["goal"] == pytest.approx([0.0, 0.0, np.pi])

    res = ex1_energy  # the same mission solved through the API
    assert summary["objective"] == "energy" and summary["T"] == 33.0
    assert summary["valid"] is bool(res.valid) is True
    assert summary["energy_wh"] == pytest.approx(res.total_energy_wh, rel=1e-9)
    assert veh["energy_wh"] == pytest.approx(float(res.energy_wh[0]), rel=1e-9)
    assert summary["iterations"] == res.iterations
    assert summary["rps_max"] == pytest.approx(res.rps_max, rel=1e-9)
    # propeller speeds in revolutions per second, named so (within the 1 and 75 rps limits)
    assert "rpm_min" not in summary and "rpm_max" not in summary
    assert 1.0 - 1e-9 <= summary["rps_min"] < summary["rps_max"] <= 75.0 + 1e-9

    data = np.load(out / "trajectory.npz")
    for key in ("t", "x", "u", "resim_t", "resim_x"):
        assert key in data
    np.testing.assert_allclose(data["x"], res.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(data["u"], res.u, rtol=1e-9, atol=1e-9)


def test_trajectory_csv(solved):
    proc, out, js = solved
    with open(out / "trajectory.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header == ["t_s", "v1_x_m", "v1_y_m", "v1_psi_rad", "v1_u_r_mps", "v1_v_r_mps", "v1_r_radps",
                      "v1_n_ps_rps", "v1_n_sb_rps"]
    table = np.array(rows[1:], dtype=float)
    data = np.load(out / "trajectory.npz")
    N = data["u"].shape[1]
    assert table.shape == (N + 1, 9)
    np.testing.assert_allclose(table[:, 0], data["t"])
    np.testing.assert_allclose(table[:, 1:7], data["x"][0])
    np.testing.assert_allclose(table[:-1, 7:9], data["u"][0])
    np.testing.assert_allclose(table[-1, 7:9], data["u"][0, -1])  # held: the last interval's inputs
    assert table[-1, 0] == pytest.approx(33.0)
    assert np.max(table[:, 2]) > 1.0, "Example 1 climbs to positive y to ride the current"


def test_examples_lists_every_scenario(cli_main):
    rc, stdout, stderr = cli_main("examples")
    assert rc == 0, stderr
    lines = stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == ["example1", "example2", "example3", "example4"]


@pytest.mark.parametrize("command", [[], ["examples"], ["solve"], ["sweep"]])
def test_help_has_an_example(command, cli_main):
    rc, stdout, _ = cli_main(*command, "--help")
    assert rc == 0
    assert "example" in stdout.split("usage:")[-1].lower()
    assert "pronto-jax" in stdout


def _bad_input_cases(tmp):
    bad_toml = tmp / "broken.toml"
    bad_toml.write_text("[mission\nname = = 'x'\n")
    a_file = tmp / "plain_file"
    a_file.write_text("not a directory")
    return {
        "unknown scenario": (["solve", "example9"], "example9"),
        "missing file": (["solve", tmp / "nowhere.toml"], "nowhere.toml"),
        "malformed file": (["solve", bad_toml], "broken.toml"),
        "negative T": (["solve", "example1", "--objective", "energy", "--T", "-1"], "-1"),
        "N too small": (["solve", "example1", "--N", "1"], "N"),
        "sweep too large": (["sweep", "example1", "--T-range", "20", "30", "--count", "500", "--N", "200000"],
                            "a batch of 500 simultaneous solves"),
        "unwritable out": (["solve", "example1", "--out", a_file / "sub"], "plain_file"),
        "unwritable json": (["solve", "example1", "--json", a_file / "x.json"], "plain_file"),
        "sweep range": (["sweep", "example1", "--T-range", "30", "20", "--count", "4"], "T-range"),
        "sweep count": (["sweep", "example1", "--T-range", "20", "30", "--count", "1"], "count"),
        "not a number": (["solve", "example1", "--T", "soon"], "--T"),
        "unknown objective": (["solve", "example1", "--objective", "fast"], "objective"),
    }


CASES = [
    "unknown scenario", "missing file", "malformed file", "negative T", "N too small", "sweep too large",
    "unwritable out", "unwritable json", "sweep range", "sweep count", "not a number", "unknown objective"]


def _bad_input_args(case, tmp_path):
    args, mentions = _bad_input_cases(tmp_path)[case]
    out_dir = tmp_path / "out"
    if "--out" not in args and args[0] == "solve":
        args = args + ["--out", out_dir]
    return args, mentions, out_dir


def _check_bad_input(rc, stdout, stderr, mentions, out_dir):
    assert rc == 2, (stdout, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("pronto-jax") and "error" in lines[0]
    assert mentions in lines[0]
    assert "Traceback" not in stderr + stdout
    assert not (out_dir.exists() and os.listdir(out_dir)), "nothing written on bad input"


@pytest.mark.parametrize("case", CASES)
def test_bad_input_exits_2_with_one_line(case, tmp_path, cli_main):
    args, mentions, out_dir = _bad_input_args(case, tmp_path)
    _check_bad_input(*cli_main(*args), mentions, out_dir)


def test_bad_input_exits_2_through_the_console_script(tmp_path):
    """One bad-input case through the installed command (the others in-process above)."""
    args, mentions, out_dir = _bad_input_args("malformed file", tmp_path)
    proc = run(*args, cwd=tmp_path, timeout=300)
    _check_bad_input(proc.returncode, proc.stdout, proc.stderr, mentions, out_dir)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_bad_input_exits_2_with_one_line_subprocess(case, tmp_path):
    args, mentions, out_dir = _bad_input_args(case, tmp_path)
    proc = run(*args, cwd=tmp_path, timeout=300)
    _check_bad_input(proc.returncode, proc.stdout, proc.stderr, mentions, out_dir)


def test_invalid_plan_exits_1(tmp_path):
    """Solved but not valid (T = 8 s is far below the minimum time): exit 1, said on stderr."""
    proc = run("solve", "example1", "--objective", "energy", "--T", "8", "--out", tmp_path / "o", "--quiet")
    assert proc.returncode == 1, proc.stderr
    assert "not valid" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["valid"] is False


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_exits_130_and_leaves_no_partial_files(tmp_path):
    out = tmp_path / "o"
    # an empty cache of its own: with the executables cached the solve is over before the signal
    env = dict(os.environ, PRONTO_JAX_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(_command() + ["solve", "example1", "--objective", "energy", "--T", "33", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    try:
        for line in proc.stdout:  # wait until the solve has begun
            seen.append(line)
            if "compiling" in line:
                break
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (err, "".join(seen) + rest)
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err
    assert not out.exists() or not [f for f in os.listdir(out) if f.startswith(".") or f.endswith(".tmp")]


@pytest.mark.slow
def test_sweep(tmp_path):
    proc = run("sweep", "example1", "--T-range", "22", "44", "--count", "8", "--N", "200", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "tradeoff.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["T_s", "energy_wh", "valid", "status"]
    T = np.array([float(r["T_s"]) for r in rows])
    E = np.array([float(r["energy_wh"]) for r in rows])
    np.testing.assert_allclose(T, np.linspace(22, 44, 8))
    assert all(r["valid"] == "true" for r in rows)
    assert np.all(np.diff(E) < 0), "energy falls as T grows (the thesis's Fig. 4c)"
    assert os.path.getsize(tmp_path / "tradeoff.png") > 1000


def test_a_swallowed_ctrl_c_still_stops_the_command(monkeypatch, capsys):
    """A KeyboardInterrupt raised inside a garbage-collector callback is printed and dropped by
    the interpreter; the flag the CLI's handler sets makes the next progress message (or the
    end of the command) exit 130 all the same."""
    from pronto_jax.app import cli

    def swallowed(args):  # what a lost Ctrl-C looks like from here: the handler ran, nothing raised
        cli._INTERRUPTED.set()
        cli.Reporter(False)("after the interrupt")
        pytest.fail("the progress message did not raise the interrupt")

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(cli, "cmd_examples", swallowed)
    assert cli.main(["examples"]) == 130
    out, err = capsys.readouterr()
    assert "after the interrupt" not in out and err.strip().endswith("interrupted; no partial files were left")

    def finished_then_swallowed(args):
        cli._INTERRUPTED.set()
        return 0

    monkeypatch.setattr(cli, "cmd_examples", finished_then_swallowed)
    assert cli.main(["examples"]) == 130
    monkeypatch.undo()
    assert cli.main(["examples"]) == 0  # the flag does not outlive its command
    assert signal.getsignal(signal.SIGINT) is before  # the CLI's own handler is taken down again
