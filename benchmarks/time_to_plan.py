"""Time to plan: what a user waits for, from ``pronto-jax solve NAME --quiet`` to its files.

Every reference scenario and every mission file in ``missions/`` (the truth files of
``replan`` left out) is solved by the command line in a fresh process twice, with one fresh
cache folder (``PRONTO_JAX_CACHE``): the *first run* compiles every program of the mission,
the *second* loads them.  Each run's wall time is measured from outside the process (Python's
start, the imports, the mission file, the compile or the load, the solves, the figures and
the files); ``compile``, ``solve``, ``solves`` and ``starts`` are the run's own
``summary.json`` figures.  ``pronto-bench --case time-to-plan`` (``.ci/run`` runs it without
assertions); the targets are in :func:`target`.
"""
from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import tempfile
import time

SCENARIOS = ("example1", "example2", "example3", "example4")
#: The targets of issue 27, on the 2-core benchmark machine: a first run within FIRST_S, a second
#: within SECOND_S (Example 4, the square of way-points in formation: SECOND_S_EXAMPLE4).
FIRST_S, SECOND_S, SECOND_S_EXAMPLE4 = 15.0, 3.0, 8.0


def mission_files(root=None) -> list:
    """The mission files of ``missions/`` (not the truths that ``replan`` flies in)."""
    root = root or os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions")
    return sorted(p for p in glob.glob(os.path.join(root, "*.toml")) if not p.endswith("_truth.toml"))


def _run(target, cache, out, timeout):
    env = dict(os.environ, PRONTO_JAX_CACHE=cache)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pronto_jax.app.cli", "solve", target, "--quiet", "--out", out],
                       capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t0
    row = dict(wall_s=wall, exit=p.returncode)
    try:
        with open(os.path.join(out, "summary.json")) as fh:
            s = json.load(fh)
    except (OSError, ValueError):
        row["error"] = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "no summary.json"
        return row
    row.update(compile_s=s.get("compile_seconds"), solve_s=s.get("solve_seconds"), solves=s.get("solves"),
               starts=s.get("starts"), valid=s.get("valid"), T=s.get("T"), energy_wh=s.get("energy_wh"),
               objective=s.get("objective"))
    return row


def measure(targets=None, *, timeout=900, log=print) -> list:
    """One row per target: ``name``, ``first`` and ``second`` (each a run's figures)."""
    targets = list(targets) if targets is not None else [*SCENARIOS, *mission_files()]
    rows = []
    for target in targets:
        name = os.path.basename(target)
        with tempfile.TemporaryDirectory(prefix="pronto-ttp-") as tmp:
            cache = os.path.join(tmp, "cache")
            first = _run(target, cache, os.path.join(tmp, "first"), timeout)
            second = _run(target, cache, os.path.join(tmp, "second"), timeout)
        rows.append(dict(name=name, first=first, second=second))
        log(f"time to plan: {name}: first {first['wall_s']:.1f} s, second {second['wall_s']:.1f} s")
    return rows


def _second_limit(name) -> float:
    return SECOND_S_EXAMPLE4 if name.startswith("example4") else SECOND_S


def target(rows) -> dict:
    """The ``targets`` entry: every first run within FIRST_S, every second within its limit."""
    what = (f"every scenario and mission file: first run <= {FIRST_S:g} s, second <= {SECOND_S:g} s "
            f"(Example 4 <= {SECOND_S_EXAMPLE4:g} s)")
    if not rows:
        return dict(name="time_to_plan", target=what, measured=None, met=None, detail="not measured")
    late = [f"{r['name']} {r['first']['wall_s']:.1f}/{r['second']['wall_s']:.1f} s" for r in rows
            if r["first"]["wall_s"] > FIRST_S or r["second"]["wall_s"] > _second_limit(r["name"])]
    worst = max(r["first"]["wall_s"] for r in rows)
    return dict(name="time_to_plan", target=what, measured=worst, met=not late,
                detail="over: " + ", ".join(late) if late else "all within")


def _cell(v, fmt):
    return "" if v is None else format(v, fmt)


def markdown(rows) -> str:
    """The bench.md section."""
    if not rows:
        return ""
    lines = ["## Time to plan (`pronto-jax solve NAME --quiet`, fresh cache, then again)", "",
             "| mission | first run | second run | compile s (1st / 2nd) | solve s (2nd) | solves | starts | valid |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["first"], r["second"]
        lines.append(f"| {r['name']} | {a['wall_s']:.1f} s | {b['wall_s']:.1f} s | "
                     f"{_cell(a.get('compile_s'), '.1f')} / {_cell(b.get('compile_s'), '.1f')} | "
                     f"{_cell(b.get('solve_s'), '.2f')} | {b.get('solves', '')} | {b.get('starts', '')} | "
                     f"{b.get('valid', b.get('error', ''))} |")
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    """``python -m pronto_bench.time_to_plan [TARGET ...]``: the table, printed."""
    argv = sys.argv[1:] if argv is None else argv
    print(markdown(measure(argv or None, log=lambda m: print(m, file=sys.stderr))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
