"""Process start to a plotted Example 1: ``python -m pronto_bench.startup OUT_DIR``.

Imports pronto_jax, solves Example 1 (minimum energy at T = 33 s, verified:
``plan.solve_energy``), draws its map and propeller speeds and writes the PNGs.  Prints
one JSON line with the phases (seconds since this script started).  ``pronto-bench`` runs
it in a fresh process, with an empty persistent compilation cache (cold) and then again
with the cache it filled (warm), and times the whole process from outside.
"""
from __future__ import annotations

import json
import os
import sys
import time

T0 = time.perf_counter()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = argv[0] if argv else "."
    objective = argv[1] if len(argv) > 1 else "energy"
    import pronto_jax  # noqa: F401
    from pronto_jax import examples, plot
    from pronto_jax.missions import plan
    t_import = time.perf_counter() - T0
    if objective == "time":
        res = plan.solve_time(examples.example1("time"))
    else:
        res = plan.solve_energy(examples.example1("energy", T=33.0))
    t_solve = time.perf_counter() - T0
    os.makedirs(out, exist_ok=True)
    paths = plot.save_all(res, out)
    t_plot = time.perf_counter() - T0
    print(json.dumps(dict(import_s=t_import, solved_s=t_solve, plotted_s=t_plot,
                          compile_s=res.compile_seconds, solve_s=res.solve_seconds, valid=bool(res.valid),
                          T=float(res.T), status=res.status, files=paths)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
