"""pronto-bench: the re-planning rate (pronto_jax.app.replan) on Example 2 flown in the half current.

One vehicle, horizon 100 steps, a re-plan every 0.5 s of mission time with at most 5
Newton iterations (the defaults of ``pronto-jax replan``), the truth
``missions/example2_truth.toml``.  Measured: the wall and process CPU time of every re-plan
(data preparation, the compiled solve, results to the host; compiles excluded), the
re-plans per second from the median wall time, the worst re-plan, and the outcome of the
flight (reached, terminal errors with and without re-planning).  ``replan_times.png`` is
:func:`pronto_jax.app.plot.replan_times` of the run.
"""
from __future__ import annotations

import os
import time

TARGET_HZ = 20.0


def truth_file() -> str:
    """``missions/example2_truth.toml`` of the source tree (pronto_bench sits beside missions/)."""
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions",
                        "example2_truth.toml")


def bench_replan(out=None, *, horizon: int = 100, max_iter: int = 5, period: float = 0.5, log=print) -> dict:
    """Fly Example 2 in its half-current truth twice (the first run compiles; the second is
    measured) and return the numbers; writes ``out/replan_times.png`` when ``out`` is given."""
    from pronto_jax.app import examples, plot, replan
    from pronto_jax.ocean.currents import Current
    from pronto_jax.missions.file import load_mission

    mission = examples.example2()
    if os.path.exists(truth_file()):
        truth = load_mission(truth_file())
    else:  # an installed pronto_bench without the source tree: the same truth, built here
        truth = mission.replace(current=Current.shear_tanh(-0.4), name="example2_truth")
    kw = dict(horizon=horizon, max_iter=max_iter, period=period)
    log(f"replan: Example 2 in {truth.name}, horizon {horizon}, period {period} s, max_iter {max_iter} (compile run)")
    t0 = time.perf_counter()
    replan.replan(mission, truth, **kw)
    first_s = time.perf_counter() - t0
    res = replan.replan(mission, truth, **kw)
    s = res.summary()
    wall = res.replan_times()
    cpu = [p.cpu_seconds for p in res.plans[1:]]
    r = dict(case="example2 in example2_truth", horizon=horizon, max_iter=max_iter, period_s=period,
             replans=s["replans"], rate_hz=s["replan_rate_hz"], median_s=s["replan_median_s"],
             worst_s=s["replan_worst_s"], p90_s=float(sorted(wall)[int(0.9 * (len(wall) - 1))]),
             cpu_median_s=s["replan_cpu_median_s"], cpu_worst_s=s["replan_cpu_worst_s"],
             cpu_rate_hz=1.0 / s["replan_cpu_median_s"], initial_solve_s=s["initial_solve_s"],
             first_run_s=first_s, reached=s["reached"], constraints_held=s["constraints_held"],
             terminal_position_error_m=s["terminal_position_error_m"],
             open_loop_terminal_position_error_m=s["open_loop_terminal_position_error_m"],
             wall_s=[float(v) for v in wall], cpu_s=[float(v) for v in cpu])
    if out:
        os.makedirs(out, exist_ok=True)
        r["figure"] = plot.save_figure(plot.replan_times(res, budget_hz=TARGET_HZ),
                                       os.path.join(out, "replan_times.png"))
    log(f"replan: {r['rate_hz']:.1f} re-plans/s (median {1e3 * r['median_s']:.1f} ms, worst "
        f"{1e3 * r['worst_s']:.1f} ms; CPU median {1e3 * r['cpu_median_s']:.1f} ms, worst {1e3 * r['cpu_worst_s']:.1f} ms)")
    return r


def target(r) -> dict:
    """The ``targets`` entry: at least 20 re-plans per second (median wall time), worst beside it."""
    name, what = "replan_rate", f"at least {TARGET_HZ:g} re-plans/s for one vehicle, horizon 100 (Example 2)"
    if not r:
        return dict(name=name, target=what, measured=None, met=None, detail="not measured")
    return dict(name=name, target=what, measured=r["rate_hz"], met=r["rate_hz"] >= TARGET_HZ,
                detail=f"median {1e3 * r['median_s']:.1f} ms, worst {1e3 * r['worst_s']:.1f} ms wall; CPU median "
                       f"{1e3 * r['cpu_median_s']:.1f} ms ({r['cpu_rate_hz']:.0f}/s), worst "
                       f"{1e3 * r['cpu_worst_s']:.1f} ms; {r['replans']} re-plans, at most {r['max_iter']} "
                       f"iterations each")


def markdown(r) -> str:
    """The bench.md section."""
    if not r:
        return ""
    return "\n".join([
        "## Re-planning (pronto_jax.app.replan)", "",
        f"{r['case']}: horizon {r['horizon']} steps, a re-plan every {r['period_s']:g} s, at most "
        f"{r['max_iter']} Newton iterations; {r['replans']} re-plans.", "",
        "| | median | p90 | worst | re-plans/s (median) |", "|---|---|---|---|---|",
        f"| wall | {1e3 * r['median_s']:.1f} ms | {1e3 * r['p90_s']:.1f} ms | {1e3 * r['worst_s']:.1f} ms | "
        f"{r['rate_hz']:.1f} |",
        f"| CPU (process) | {1e3 * r['cpu_median_s']:.1f} ms | | {1e3 * r['cpu_worst_s']:.1f} ms | "
        f"{r['cpu_rate_hz']:.1f} |", "",
        f"Reached: {r['reached']} (terminal error {r['terminal_position_error_m']:.3f} m; the first plan flown "
        f"without re-planning misses by {r['open_loop_terminal_position_error_m']:.3f} m); constraints held: "
        f"{r['constraints_held']}.", ""])
