"""Programs loaded from the executable cache never crash the process (issue 35).

A fleet of three vehicles or more factorises its input Hessian with LAPACK (more than
``linalg.CHOLESKY_FUSE_MAX`` inputs), and jaxlib sets LAPACK's kernels up only when a program
calling them is lowered: a second process that loaded such a program from disk, without
lowering one, died in its first call (SIGSEGV).  Each check runs in fresh processes that
share one fresh cache folder, so that the second really loads what the first saved.
"""
import hashlib
import json
import os
import pickle
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.runtime import exec_cache

_ENV_KEEP = {k: v for k, v in os.environ.items() if k != "PRONTO_JAX_CACHE"}

# A program that calls LAPACK's potrf and trsm (the kernels of a fleet's solve), saved by one
# process and loaded by the next: the smallest copy of the crash.
_LAPACK_CHILD = """
import json, sys
import jax, jax.numpy as jnp
import numpy as np
from pronto_jax.runtime import exec_cache

def _chol_solve(G, b):
    L = jnp.linalg.cholesky(G)
    return jax.scipy.linalg.cho_solve((L, True), b)

_chol_solve.__pronto_key__ = "tests.test_fleet_cache._chol_solve"
prog = jax.jit(_chol_solve)
rng = np.random.default_rng(0)
A = rng.standard_normal((8, 8))
G, b = jnp.asarray(A @ A.T + 8 * np.eye(8)), jnp.asarray(rng.standard_normal(8))
exe, _ = exec_cache.compiled(prog, (G, b), {})
x = np.asarray(exe(G, b))
exec_cache.flush()
print(json.dumps(dict(x=x.tolist(), residual=float(np.max(np.abs(np.asarray(G) @ x - np.asarray(b)))),
                      stats=exec_cache.STATS)))
"""


def _child(code, cache, *args, timeout=600):
    env = dict(_ENV_KEEP, PRONTO_JAX_CACHE=str(cache))
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=timeout)


def test_a_loaded_lapack_program_runs_in_a_new_process(tmp_path):
    first = _child(_LAPACK_CHILD, tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    one = json.loads(first.stdout.strip().splitlines()[-1])
    assert one["stats"]["compiled"] == 1 and one["stats"]["saved"] == 1
    second = _child(_LAPACK_CHILD, tmp_path)
    assert second.returncode == 0, f"exit {second.returncode}: {second.stderr[-2000:]}"
    two = json.loads(second.stdout.strip().splitlines()[-1])
    assert two["stats"]["disk"] == 1 and two["stats"]["compiled"] == 0  # loaded, not compiled
    assert two["residual"] < 1e-12 and two["x"] == one["x"]  # G x = b, the same bits
    assert second.stderr.strip() == ""


# -- damaged and foreign entries --------------------------------------------------------------
def _prog(x, *, k):
    return jnp.cos(x) * k - jnp.cumsum(x)


_prog.__pronto_key__ = "tests.test_fleet_cache._prog"
PROG = jax.jit(_prog, static_argnames=("k",))


def _rewrite(path, change):
    """Rewrite the entry at ``path`` with ``change(entry)`` applied and a valid checksum."""
    with open(path, "rb") as fh:
        blob = fh.read()
    entry = pickle.loads(blob[len(exec_cache.MAGIC) + 32:])
    change(entry)
    body = pickle.dumps(entry)
    with open(path, "wb") as fh:
        fh.write(exec_cache.MAGIC + hashlib.sha256(body).digest() + body)


def _other_jaxlib(entry):
    entry["environment"] = entry["environment"].replace(f"jaxlib={jax.lib.__version__}", "jaxlib=0.0.1")


DAMAGES = {
    "bytes flipped": lambda p: _flip(p),
    "truncated": lambda p: _truncate(p),
    "another jaxlib": lambda p: _rewrite(p, _other_jaxlib),
    "another program's key": lambda p: _rewrite(p, lambda e: e.update(key="0" * 64)),
    "an old format": lambda p: open(p, "wb").write(pickle.dumps(dict(format=1, payload=b"x"))),
}


def _flip(path):
    with open(path, "r+b") as fh:
        data = bytearray(fh.read())
        for i in range(len(data) // 3, len(data) // 3 + 16):
            data[i] ^= 0xA5
        fh.seek(0)
        fh.write(data)


def _truncate(path):
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_or_foreign_entry_is_compiled_again_with_one_line(damage, tmp_path, monkeypatch, capsys):
    assert f"jaxlib={jax.lib.__version__}" in exec_cache._environment()  # what "another jaxlib" edits
    monkeypatch.setattr(exec_cache, "cache_dir", lambda: str(tmp_path))
    exec_cache.clear_memory()
    x = jnp.linspace(0.0, 2.0, 9)
    expect = np.cos(np.asarray(x)) * 5 - np.cumsum(np.asarray(x))
    exec_cache.compiled(PROG, (x,), dict(k=5))
    (name,) = os.listdir(tmp_path)
    DAMAGES[damage](os.path.join(tmp_path, name))
    exec_cache.clear_memory()
    capsys.readouterr()
    n = exec_cache.STATS["compiled"]
    exe, _ = exec_cache.compiled(PROG, (x,), dict(k=5))
    assert exec_cache.STATS["compiled"] == n + 1  # compiled again, not loaded
    np.testing.assert_allclose(np.asarray(exe(x)), expect, rtol=1e-15)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name[:12] in err[0] and "compiling it again" in err[0], err
    # the entry written again is a good one: the next process-like lookup loads it
    exec_cache.clear_memory()
    d = exec_cache.STATS["disk"]
    exec_cache.compiled(PROG, (x,), dict(k=5))
    assert exec_cache.STATS["disk"] == d + 1 and capsys.readouterr().err == ""
    exec_cache.clear_memory()


# -- fleets through the command line, twice with one cache ----------------------------------------
def _circle_swap(n, radius=15.0):
    """``n`` vehicles on a circle, each going to the opposite point (they all meet in the middle)."""
    lines = []
    for i in range(n):
        a = 2 * np.pi * i / n
        sx, sy, psi = radius * np.cos(a), radius * np.sin(a), float(np.arctan2(-np.sin(a), -np.cos(a)))
        lines += ["[[vehicles]]", f"start = [{sx:.6f}, {sy:.6f}, {psi:.12f}]", f"goal = [{-sx:.6f}, {-sy:.6f}, {psi:.12f}]"]
    return "\n".join(lines)


def _fleet_toml(n, *, objective="energy", N=100, T=40.0, formation=False):
    text = f'[mission]\nobjective = "{objective}"\nT = {T}\nN = {N}\n'
    if objective == "time":
        text += "T_bounds = [20.0, 60.0]\n"
    if formation:  # side by side, 4 m apart, crossing 40 m together
        for i in range(n):
            y = 4.0 * (i - (n - 1) / 2)
            text += f"[[vehicles]]\nstart = [0.0, {y}, 0.0]\ngoal = [40.0, {y}, 0.0]\n"
        offsets = ", ".join(f"[0.0, {4.0 * i}]" for i in range(n))
        text += f"[formation]\nleader = 1\noffsets = [{offsets}]\n"
    else:
        text += _circle_swap(n) + "\n"
    return text + "[safety]\nvehicle_distance = 3.0\n"


def _solve_twice(tmp_path, toml, *extra, then=None):
    """The mission solved by ``pronto-jax solve`` in two processes with one fresh cache: the
    two plans, and the second process's stderr."""
    path = tmp_path / "fleet.toml"
    path.write_text(toml)
    cache = tmp_path / "cache"
    env = dict(_ENV_KEEP, PRONTO_JAX_CACHE=str(cache))
    plans, errs = [], []
    for run in range(2):
        out = tmp_path / f"out{run}"
        p = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", "solve", str(path), "--quiet", "--out", str(out),
                            *extra], capture_output=True, text=True, env=env, timeout=900)
        assert p.returncode in (0, 1), f"run {run + 1}: exit {p.returncode}: {p.stderr[-2000:]}"
        with np.load(out / "trajectory.npz") as z:
            plans.append({k: z[k] for k in ("x", "u", "t")})
        errs.append(p.stderr)
        plans[-1]["summary"] = json.loads((out / "summary.json").read_text())
        if run == 0 and then is not None:
            then(cache)
    return plans, errs


def _same_plan(a, b):
    for k in ("t", "x", "u"):
        np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-12)
    assert a["summary"]["valid"] == b["summary"]["valid"]


def test_four_vehicles_twice_and_after_a_damaged_entry(tmp_path):
    """Issue 35's mission (small N), solved twice with one cache, then again after an entry's
    bytes were flipped: every run exits 0 with the same plan, the damaged one with one line."""
    plans, errs = _solve_twice(tmp_path, _fleet_toml(4, N=60), "--starts", "1")
    _same_plan(*plans)
    assert plans[0]["summary"]["valid"] and "compiling it again" not in errs[1]
    assert plans[1]["summary"]["compile_seconds"] < plans[0]["summary"]["compile_seconds"]
    folder = tmp_path / "cache" / exec_cache.SUBDIR
    victim = sorted(folder.iterdir(), key=lambda p: p.stat().st_size)[-1]
    _flip(victim)
    env = dict(_ENV_KEEP, PRONTO_JAX_CACHE=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", "solve", str(tmp_path / "fleet.toml"), "--quiet",
                        "--out", str(tmp_path / "out2"), "--starts", "1"], capture_output=True, text=True, env=env,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if "compiling it again" in ln]
    assert len(lines) == 1 and victim.name[:12] in lines[0]
    with np.load(tmp_path / "out2" / "trajectory.npz") as z:
        np.testing.assert_allclose(z["x"], plans[0]["x"], rtol=0, atol=1e-12)


FLEETS = {
    "3 energy multi-start": (dict(n=3), ()),
    "4 time": (dict(n=4, objective="time"), ("--starts", "1")),
    "4 time multi-start": (dict(n=4, objective="time"), ()),
    "6 energy": (dict(n=6), ("--starts", "1")),
    "6 energy multi-start": (dict(n=6), ()),
    "8 energy": (dict(n=8, T=50.0), ("--starts", "1")),
    "3 formation": (dict(n=3, formation=True), ()),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(FLEETS))
def test_fleets_solved_twice_with_one_cache(case, tmp_path):
    kw, extra = FLEETS[case]
    plans, errs = _solve_twice(tmp_path, _fleet_toml(**kw), *extra)
    _same_plan(*plans)
    assert "compiling it again" not in errs[1]


@pytest.mark.slow
def test_a_fleet_after_warmup(tmp_path):
    """``pronto-jax warmup --vehicles 4`` and then a four-vehicle mission, twice."""
    cache = tmp_path / "cache"
    env = dict(_ENV_KEEP, PRONTO_JAX_CACHE=str(cache))
    w = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", "warmup", "--vehicles", "4", "--obstacles", "0",
                        "--currents", "none", "--objectives", "energy", "--N", "100", "--quiet"],
                       capture_output=True, text=True, env=env, timeout=900)
    assert w.returncode == 0, w.stderr[-2000:]
    plans, errs = _solve_twice(tmp_path, _fleet_toml(4), "--starts", "1")
    _same_plan(*plans)
    assert all("compiling it again" not in e for e in errs)
