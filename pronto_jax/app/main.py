"""The reference mission (``make run``): Example 1 at minimum energy for T = 33 s, plotted.

One Medusa crosses a shear current V_c = (−0.8 tanh y, 0) m/s from (40, 0, π) to
(0, 0, π); the plan climbs to positive y to ride the current.  Prints a short
summary and writes the figures, the trajectory (CSV) and ``summary.json`` to ``--out``.
For every other mission use the ``pronto-jax`` command.
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def run(out: str) -> int:
    from pronto_jax.app import examples
    from pronto_jax.app.cli import freeze_imports, full_summary, import_in_background, write_trajectory_csv
    from pronto_jax.runtime.io import write_json
    from pronto_jax.missions import solve_mission

    freeze_imports()  # a process of its own, that plans once

    os.makedirs(out, exist_ok=True)
    mission = examples.example1("energy", T=33.0)
    print("Example 1: one Medusa in the shear current V_c = (-0.8 tanh y, 0) m/s,")
    print(f"  (40, 0, pi) -> (0, 0, pi), minimum energy at T = {mission.T:g} s, N = {mission.N} steps")
    print("  compiling and solving (7-15 s the first time on a 2-core CPU; the cache on disk makes repeats fast) ...", flush=True)
    t0 = time.perf_counter()
    plotting = import_in_background("pronto_jax.app.plot")
    res = solve_mission(mission)
    wall = time.perf_counter() - t0
    plotting.join()
    from pronto_jax.app import plot
    print(f"  {res.status} in {res.iterations} iterations (compile {res.compile_seconds:.1f} s, "
          f"solve {res.solve_seconds:.2f} s, {wall:.1f} s in all)")
    print(f"  energy {res.total_energy_wh:.4f} Wh, terminal position error {res.terminal_position_error:.3g} m, "
          f"highest point y = {res.x[0, :, 1].max():.2f} m")
    print(f"  propeller speeds within [{res.rps_min:.1f}, {res.rps_max:.1f}] rps (limits 1 and 75 rps)")
    print(f"  {res.message}")
    files = plot.save_all(res, out)
    files.append(write_trajectory_csv(os.path.join(out, "trajectory.csv"), res))
    summary = os.path.join(out, "summary.json")
    files.append(write_json(summary, full_summary(res, target="example1", files=files + [summary])))
    print("wrote:")
    for f in files:
        print(f"  {f}")
    return 0 if res.valid else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pronto_jax.app.main", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out", help="output directory (default: out)")
    args = ap.parse_args(argv)
    from pronto_jax.runtime import setup

    setup.configure()
    try:
        return run(args.out)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
