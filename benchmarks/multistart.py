"""pronto-bench: the multi-start's cost beside one solve, in one process, warm.

Example 2 (minimum energy at T = 35 s, one obstacle in the shear current) at the
scenario's N: ``plan.solve_energy`` (one solve from the default guess, with the
verification) against ``multistart.solve_energy`` with ``starts`` guesses (on a CPU
a sweep of the single plan's compiled programs: every start on the coarse grid, the
cheapest class polished and verified on the full grid).  Both are compiled first, then
called alternately, so that the machine's load falls on both alike.  The compile count
is that of the mission programs traced by the multi-start (the coarse solve and the
full-grid solve from it, which the single plan's first call had not needed): the warm
calls and a second geometry of the same mission shape (the obstacle moved, another T)
must add none.
"""
from __future__ import annotations

import statistics
import time


def bench_multistart(*, N: int = 500, starts: int = 8, repeats: int = 3, log=print) -> dict:
    from pronto_jax.app import examples
    from pronto_jax.missions import multistart as ms, plan
    from pronto_jax.missions.spec import Obstacle

    m = examples.example2(N=N)
    log(f"multi-start: Example 2, N={N}: one solve (compile + warm)")
    t0 = time.perf_counter()
    one = plan.solve_energy(m)
    one_first = time.perf_counter() - t0
    log(f"multi-start: {starts} starts (compile + warm)")
    def traces():
        return ms.TRACE_COUNT["multistart"] + plan.TRACE_COUNT["single"]

    traces0 = traces()
    t0 = time.perf_counter()
    multi = ms.solve_energy(m, starts=starts)
    multi_first = time.perf_counter() - t0
    traces_first = traces() - traces0
    ts1, ts8, cpu1, cpu8 = [], [], [], []
    for _ in range(max(3, repeats)):
        for fn, wall, cpu in ((lambda: plan.solve_energy(m), ts1, cpu1),
                              (lambda: ms.solve_energy(m, starts=starts), ts8, cpu8)):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    other = ms.solve_energy(m.replace(T=38.0, obstacles=(Obstacle((18.0, 2.0), 1.0, 0.5),)), starts=starts)
    traces_after = traces() - traces0 - traces_first
    w1, w8 = statistics.median(ts1), statistics.median(ts8)
    c1, c8 = statistics.median(cpu1), statistics.median(cpu8)
    from pronto_jax.missions import build
    coarse = build.coarse_factor(m, T=m.T)
    return dict(
        case="example2-energy", N=N, T=float(m.T), starts=starts, coarse=coarse, coarse_N=N // coarse,
        polish=sum(c.grid == "full" for c in multi.candidates), distinct_starts=len(multi.candidates),
        one_first_call_s=one_first, one_compile_s=one.compile_seconds, multi_first_call_s=multi_first,
        multi_compile_s=multi.compile_seconds,
        one_warm_s=w1, multi_warm_s=w8, one_warm_cpu_s=c1, multi_warm_cpu_s=c8,
        one_warm_all_s=ts1, multi_warm_all_s=ts8,
        ratio=w8 / w1, cpu_ratio=c8 / c1,
        traces_first=traces_first, traces_after=traces_after, other_geometry_valid=bool(other.valid),
        one_energy_wh=one.total_energy_wh, one_valid=bool(one.valid),
        one_route=next((c.route for c in multi.candidates if c.index == 0), ""),
        multi_energy_wh=multi.total_energy_wh, multi_valid=bool(multi.valid), multi_route=ms.chosen_route(multi),
        candidates=[c.as_dict() for c in multi.candidates])


def target(r):
    """The pronto-bench target row, or None when not measured."""
    if not r:
        return None
    return dict(name="multistart8", target=f"a multi-start of {r['starts']} costs at most 4x one solve (warm), "
                                            f"no program a single plan of the shape does not compile",
                measured=r["ratio"], met=bool(r["ratio"] <= 4.0 and r["traces_first"] <= 2 and r["traces_after"] == 0),
                detail=f"Example 2, N={r['N']}: {r['multi_warm_s']:.3g} s vs one solve {r['one_warm_s']:.3g} s "
                       f"(CPU-time ratio {r['cpu_ratio']:.3g}); coarse grid N/{r['coarse']}, {r['polish']} polished; "
                       f"traces: {r['traces_first']} then {r['traces_after']}; "
                       f"{r['one_energy_wh']:.4f} Wh ({r['one_route']}) -> {r['multi_energy_wh']:.4f} Wh "
                       f"({r['multi_route']})")


def markdown_lines(r) -> list:
    if not r:
        return []
    rows = [f"| {c['index']} | {c['kind']} | {c['start']} | {c['route']} | {c['grid']} | "
            f"{'—' if c['energy_wh'] is None else format(c['energy_wh'], '.4f')} | "
            f"{'—' if c['valid'] is None else ('yes' if c['valid'] else 'no')} | {c['status']} |"
            + (" kept |" if c["chosen"] else " |") for c in r["candidates"]]
    return [f"## Multi-start ({r['case']}, N = {r['N']}, {r['starts']} starts; coarse grid N/{r['coarse']} = "
            f"{r['coarse_N']} steps, the best {r['polish']} of distinct classes polished on the full grid)", "",
            f"- warm, alternating in one process: one solve {r['one_warm_s']:.3g} s, the multi-start "
            f"{r['multi_warm_s']:.3g} s: **{r['ratio']:.2f}x** (CPU time {r['one_warm_cpu_s']:.3g} s and "
            f"{r['multi_warm_cpu_s']:.3g} s: {r['cpu_ratio']:.2f}x)",
            f"- compile: one solve {r['one_compile_s']:.3g} s, the multi-start {r['multi_compile_s']:.3g} s; "
            f"traces of the multi-start program: {r['traces_first']} at the first call, {r['traces_after']} after "
            f"(warm calls and another geometry of the same shape)",
            f"- energy: one solve {r['one_energy_wh']:.4f} Wh ({r['one_route']}), the multi-start "
            f"{r['multi_energy_wh']:.4f} Wh ({r['multi_route']})", "",
            "| start | kind | guess class | plan class | grid | energy Wh | valid | status | |",
            "|---|---|---|---|---|---|---|---|---|", *rows, ""]
