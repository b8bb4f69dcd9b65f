"""This tree against an earlier commit, side by side in one run (``pronto-bench --against REV``).

The commit's ``pronto_jax`` is exported with ``git archive`` into a temporary folder, and each
side is timed in fresh Python processes, alternated (this tree, REV, this tree, REV, ...), so
that both see the same machine load.  A process solves the fixed-final-time energy missions
of Examples 1-3 at their scenario grids with the API both sides have (``examples``,
``missions.build.build_problem / guess / options``, ``pronto_jax.solve``), each with its own
default coarse-to-fine start (``build.coarse_factor`` where the side has it), and reports, per
mission: tracing and lowering, XLA's compile (persistent caches off: a cold compile), the
warm solve (median of the repeats, wall and CPU time), the iterations, the cost and the
final state.  The table gives both sides and their ratio (REV ÷ this tree: above 1, this tree
is faster), and whether the optima agree (cost to 1e-9 relative, final state to 1e-4: two solves
stopped at the default tolerance by different paths agree that far).

With the start-up measurement on (not ``--no-startup``), each side's own start-up benchmark
(``benchmarks/startup.py``, exported with the commit where it has one) runs alternated too, an
empty cache then a warm one per round: the cold and warm start-up of both, measured under the
same load, and their ratio.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from typing import Optional

#: (label, example function, its keyword arguments): fixed-T energy missions every commit can build.
CASES = (
    ("example1-energy", "example1", dict(objective="energy", T=33.0)),
    ("example2-energy", "example2", dict(objective="energy")),
    ("example3-energy", "example3", dict(objective="energy", T=32.0)),
)

_CHILD = r"""
import json, os, statistics, sys, time
os.environ["PRONTO_JAX_CACHE"] = "off"
import jax
import numpy as np
import pronto_jax as pj
from pronto_jax.app import examples
from pronto_jax.missions import build
cases, repeats = json.loads(sys.argv[1]), int(sys.argv[2])
out = {}
for label, fname, kw in cases:
    mis = getattr(examples, fname)(**kw)
    prob, guess, opts = build.build_problem(mis), build.guess(mis, mis.T), build.options(mis)
    kc = build.coarse_factor(mis) if hasattr(build, "coarse_factor") else 1  # each side's own default
    opts = opts.replace(coarse=kc)
    fn = jax.jit(lambda p, g: pj.solve(p, g, options=opts))
    t0 = time.perf_counter(); low = fn.lower(prob, guess)
    t1 = time.perf_counter(); exe = low.compile(); t2 = time.perf_counter()
    jax.block_until_ready(exe(prob, guess))
    wall, cpu = [], []
    for _ in range(repeats):
        a, b = time.perf_counter(), time.process_time()
        sol = jax.block_until_ready(exe(prob, guess))
        wall.append(time.perf_counter() - a); cpu.append(time.process_time() - b)
    it = int(sol.iterations)
    if kc > 1:  # the coarse solve's iterations too
        from pronto_jax.core import solver
        pc, gc = solver.coarse_problem(prob, guess, kc)
        it += int(pj.solve(pc, gc, options=solver.coarse_options(opts)).iterations)
    out[label] = dict(trace_s=t1 - t0, compile_s=t2 - t1, warm_s=statistics.median(wall), coarse=kc,
                      warm_cpu_s=statistics.median(cpu), iterations=it, cost=float(sol.cost),
                      status=str(sol.status_name), x_end=np.asarray(sol.x[-1]).tolist())
print("RESULT " + json.dumps(out))
"""


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def check(rev: str, repo: str = REPO) -> str:
    """``rev``'s commit id; ValueError naming ``--against`` if it is not a commit of ``repo``'s checkout."""
    try:
        out = subprocess.run(["git", "-C", repo, "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
                             capture_output=True, text=True)
    except OSError as err:
        raise ValueError(f"--against: git is needed to export {rev!r} ({err})") from None
    if out.returncode != 0 or not out.stdout.strip():
        raise ValueError(f"--against: expected a commit of the git checkout at {repo}, got {rev!r}")
    return out.stdout.strip()


#: The start-up benchmark's child script, exported with ``pronto_jax`` where the commit has it.
STARTUP_SCRIPT = "benchmarks/startup.py"


def _export(rev: str, repo: str, dest: str) -> str:
    """``git archive`` of ``rev``'s ``pronto_jax`` (and its :data:`STARTUP_SCRIPT`, if it has one)
    into ``dest``; returns the commit id."""
    sha = check(rev, repo)
    paths = ["pronto_jax"]
    if subprocess.run(["git", "-C", repo, "cat-file", "-e", f"{sha}:{STARTUP_SCRIPT}"],
                      capture_output=True).returncode == 0:
        paths.append(STARTUP_SCRIPT)
    tar = subprocess.run(["git", "-C", repo, "archive", "--format=tar", sha, *paths], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", dest], input=tar, check=True)
    return sha


def _startup_pairs(tmp: str, rounds: int, label: str, log) -> Optional[dict]:
    """Each side's own start-up benchmark (process start to the PNGs of Example 1, an empty
    cache then the cache it filled), alternated ``rounds`` times; None if the commit has no
    start-up benchmark."""
    from . import startup

    if not os.path.exists(os.path.join(tmp, STARTUP_SCRIPT)):
        return None
    runs = {"this": {"cold": [], "warm": []}, "rev": {"cold": [], "warm": []}}
    for r in range(rounds):
        for side, tree in (("this", None), ("rev", tmp)):
            log(f"against {label}: start-up round {r + 1}/{rounds}, {'this tree' if side == 'this' else label}")
            got = startup.measure(("cold", "warm"), tree=tree)
            for kind in ("cold", "warm"):
                e = got.get(kind) or {}
                runs[side][kind].append(e.get("plotted_wall_s") if e.get("rc") == 0 else None)
    return runs


def _run_side(path: str, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH=path + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PRONTO_JAX_CACHE="off", PYTHONWARNINGS="ignore")
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(CASES), str(repeats)], capture_output=True,
                          text=True, env=env, cwd=path, timeout=1800)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"the solve process for {path} failed: {proc.stderr[-1500:]}")
    return json.loads(lines[-1][len("RESULT "):])


def compare(rev: str, *, rounds: int = 2, repeats: int = 5, startup: bool = True, log=print) -> dict:
    """Both sides timed in ``rounds`` alternated pairs of fresh processes; medians over the rounds.
    ``startup``: each side's start-up benchmark too, in ``rounds`` alternated pairs (cold, warm)."""
    repo = REPO
    with tempfile.TemporaryDirectory(prefix="pronto-against-") as tmp:
        sha = _export(rev, repo, tmp)[:7]
        runs = {"this": [], "rev": []}
        for r in range(rounds):
            for side, path in (("this", repo), ("rev", tmp)):
                log(f"against {rev} ({sha}): round {r + 1}/{rounds}, {'this tree' if side == 'this' else rev}")
                runs[side].append(_run_side(path, repeats))
        starts = _startup_pairs(tmp, rounds, f"{rev} ({sha})", log) if startup else None
    rows = []
    for label, _, _ in CASES:
        row = dict(case=label)
        for side in ("this", "rev"):
            rs = [run[label] for run in runs[side]]
            row[side] = {k: statistics.median(r[k] for r in rs) for k in ("trace_s", "compile_s", "warm_s", "warm_cpu_s")}
            row[side].update(iterations=rs[-1]["iterations"], cost=rs[-1]["cost"], status=rs[-1]["status"],
                             x_end=rs[-1]["x_end"])
        a, b = row["this"], row["rev"]
        # Two solves of one problem that stop at the default tolerance (Newton decrement 1e-9) by
        # different paths (e.g. with and without the coarse start) agree to about 1e-9 in the cost
        # and 1e-5 in the trajectory: the same optimum within the solver's tolerance.
        row["x_end_diff"] = max(abs(p - q) for p, q in zip(a["x_end"], b["x_end"]))
        row["same_optimum"] = bool(abs(a["cost"] - b["cost"]) <= 1e-9 * max(1.0, abs(b["cost"]))
                                   and row["x_end_diff"] <= 1e-4)
        rows.append(row)
    return dict(rev=rev, sha=sha, rounds=rounds, repeats=repeats, rows=rows, startup=starts)


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def startup_markdown(res: dict) -> str:
    """The start-up pairs of :func:`compare` as a table ('' without them)."""
    st = res.get("startup")
    if not st:
        return ""
    rows = []
    for kind in ("cold", "warm"):
        a, b = st["this"][kind], st["rev"][kind]
        ma, mb = _median(a), _median(b)

        def cells(xs):
            return ", ".join("failed" if x is None else f"{x:.2f}" for x in xs)

        ratio = f"{mb / ma:.2f}" if ma and mb else "-"
        med = f"{ma:.2f} / {mb:.2f}" if ma and mb else "-"
        rows.append(f"| {kind} | {med} | {ratio} | {cells(a)} | {cells(b)} |")
    return ("\n\n### Start-up, side by side\n\nProcess start to the PNGs of Example 1 energy, each side's own "
            "start-up benchmark, fresh processes alternated (cold: an empty persistent cache; warm: the cache "
            "that cold run filled); ratio = rev ÷ this tree.\n\n"
            "| cache | median s (this / rev) | ratio | this tree, each run s | rev, each run s |\n"
            "|---|---|---|---|---|\n" + "\n".join(rows))


def markdown(res: dict) -> str:
    head = (f"## This tree against {res['rev']} ({res['sha']}), side by side\n\n"
            f"Fresh processes alternated, {res['rounds']} per side, persistent caches off; warm: median of "
            f"{res['repeats']} solves; ratio = {res['rev']} ÷ this tree (above 1: this tree is faster).\n\n"
            "| case | trace + lower s (this / rev) | XLA compile s (this / rev) | warm CPU s (this / rev, ratio) "
            "| warm wall s (this / rev) | iterations (this / rev) | cost (this / rev) | max |Δx_N| | same optimum |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    body = []
    for r in res["rows"]:
        a, b = r["this"], r["rev"]
        body.append(f"| {r['case']} | {a['trace_s']:.2f} / {b['trace_s']:.2f} | {a['compile_s']:.2f} / {b['compile_s']:.2f} "
                    f"| {a['warm_cpu_s']:.3f} / {b['warm_cpu_s']:.3f} ({b['warm_cpu_s'] / a['warm_cpu_s']:.2f}) "
                    f"| {a['warm_s']:.3f} / {b['warm_s']:.3f} | {a['iterations']} / {b['iterations']} "
                    f"| {a['cost']:.10g} / {b['cost']:.10g} | {r.get('x_end_diff', float('nan')):.1e} "
                    f"| {'yes' if r['same_optimum'] else 'NO'} |")
    return head + "\n".join(body) + startup_markdown(res)
