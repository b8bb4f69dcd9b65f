"""Process start to a plotted Example 1: ``python -m pronto_bench.startup OUT_DIR``.

Imports pronto_jax, solves Example 1 (minimum energy at T = 33 s, verified:
``plan.solve_energy``), draws its map and propeller speeds and writes the PNGs; the plots'
matplotlib is imported in a thread while XLA compiles and the imports' objects are left out
of later garbage collections, as ``make run`` does.  Prints
one JSON line with the phases (seconds since this script started).  ``pronto-bench`` runs
it in a fresh process, with an empty persistent compilation cache (cold) and then again
with the cache it filled (warm), and times the whole process from outside
(:func:`measure`).
"""
from __future__ import annotations

import json
import os
import sys
import time

T0 = time.perf_counter()


def main(argv=None) -> int:
    """The child process: solve and plot Example 1 into ``argv[0]``, print the phases."""
    argv = sys.argv[1:] if argv is None else argv
    out = argv[0] if argv else "."
    objective = argv[1] if len(argv) > 1 else "energy"
    import pronto_jax  # noqa: F401
    from pronto_jax.app import examples
    from pronto_jax.app.cli import freeze_imports, import_in_background
    from pronto_jax.missions import mintime, plan
    t_import = time.perf_counter() - T0
    freeze_imports()  # as `make run` does
    plotting = import_in_background("pronto_jax.app.plot")  # as `make run` does: while XLA compiles
    if objective == "time":
        res = mintime.solve_time(examples.example1("time"))
    else:
        res = plan.solve_energy(examples.example1("energy", T=33.0))
    t_solve = time.perf_counter() - T0
    plotting.join()
    from pronto_jax.app import plot
    os.makedirs(out, exist_ok=True)
    paths = plot.save_all(res, out)
    t_plot = time.perf_counter() - T0
    print(json.dumps(dict(import_s=t_import, solved_s=t_solve, plotted_s=t_plot,
                          compile_s=res.compile_seconds, solve_s=res.solve_seconds, valid=bool(res.valid),
                          T=float(res.T), status=res.status, files=paths)), flush=True)
    return 0


def measure(runs=("cold", "cold", "warm", "warm"), *, tree=None) -> dict:
    """Wall time of a fresh process that solves and plots Example 1 (``pronto_bench.startup``):
    with an empty persistent compilation cache (``"cold"``, a new one each time) or with the
    cache the last cold run filled (``"warm"``).

    Each entry has ``plotted_wall_s``, from starting the process to its report, which it prints
    once the PNGs are written (what the user waits for), and ``wall_s``, to the process's exit
    (the interpreter's shutdown after the plot, about 0.4 s, included).  Repeated labels are
    numbered (``cold``, ``cold 2``, …): this machine's timings vary by 20-30 % from run to run.
    ``pronto-bench`` calls this; the child process runs :func:`main`.  ``tree``: a folder holding
    another ``pronto_jax`` and its ``benchmarks/startup.py`` (an earlier commit's,
    ``pronto-bench --against``), run instead of this tree's."""
    import subprocess
    import tempfile

    from .timing import log
    out = {}
    with tempfile.TemporaryDirectory(prefix="pronto-bench-plot-") as plot_dir:
        cache_dir = None
        seen = {}
        try:
            for label in runs:
                seen[label] = seen.get(label, 0) + 1
                name = label if seen[label] == 1 else f"{label} {seen[label]}"
                if label == "cold" or cache_dir is None:
                    if cache_dir is not None:
                        cache_dir.cleanup()
                    cache_dir = tempfile.TemporaryDirectory(prefix="pronto-bench-cache-")
                env = dict(os.environ, PRONTO_JAX_CACHE=cache_dir.name)
                cmd = [sys.executable, "-m", "pronto_bench.startup", plot_dir]
                if tree is not None:
                    env["PYTHONPATH"] = tree + os.pathsep + os.environ.get("PYTHONPATH", "")
                    cmd = [sys.executable, os.path.join(tree, "benchmarks", "startup.py"), plot_dir]
                log(f"start-up{'' if tree is None else ' of ' + tree}: fresh process, {name} persistent cache")
                # stderr to a file: a pipe left unread while waiting for the report could fill with
                # warnings and stall the child
                errf = tempfile.TemporaryFile(mode="w+")
                t0 = time.perf_counter()
                p = subprocess.Popen(cmd, env=env, cwd=tree, stdout=subprocess.PIPE, stderr=errf, text=True)
                lines = []  # up to the report, printed (and flushed) once the PNGs are written
                while not (lines and lines[-1].startswith("{")):
                    line = p.stdout.readline()
                    if not line:
                        break
                    lines.append(line)
                plotted = time.perf_counter() - t0
                p.communicate()
                wall = time.perf_counter() - t0
                errf.seek(0)
                err = errf.read()
                errf.close()
                report = lines[-1] if lines and lines[-1].startswith("{") else None
                entry = dict(wall_s=wall, plotted_wall_s=plotted if report else None, rc=p.returncode)
                try:
                    entry.update(json.loads(report))
                except Exception:
                    entry["stderr_tail"] = err[-2000:]
                out[name] = entry
        finally:
            if cache_dir is not None:
                cache_dir.cleanup()
    return out


if __name__ == "__main__":
    sys.exit(main())
