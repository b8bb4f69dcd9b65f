"""The speed targets that ``pronto-bench`` checks its measurements against: a 32-value T
sweep at most 4x one solve, warm time linear in N, 10x IPOPT's warm time (on the same barrier
problem, and with hard constraints), 3x fatrop's, 2.5x acados' SQP (its optimum IPOPT's to
1e-6), compile under 5 s, process start to a plotted Example 1 within 8 s from an empty cache
and 3 s from a warm one.
"""
from __future__ import annotations

import statistics

from .report import cell


def loglog_slope(xs, ys):
    """The slope of the least-squares line through ``(log x, log y)``."""
    import numpy as np
    x, y = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    return float(np.polyfit(x, y, 1)[0])


def targets(res) -> list:
    """The speed targets, each met, missed or not measured (``None``), from the results dict
    (entries with :data:`pronto_bench.report.TARGET_FIELDS`)."""
    out = []
    ex1 = res["cases"].get("example1-energy")

    def add(name, target, measured, met, detail):
        out.append(dict(name=name, target=target, measured=measured, met=met, detail=detail))

    b = res["scaling"].get("batch")
    row32 = next((r for r in (b or {}).get("rows", []) if r["B"] == 32), None)
    if row32:
        add("sweep32", "a 32-value vmapped T sweep takes at most 4x one solve", row32["ratio_to_one"],
            row32["ratio_to_one"] <= 4.0,
            f"B=32: {row32['warm_median_s']:.3g} s vs one solve {b['one_solve_warm_s']:.3g} s (N={b['N']}); "
            f"CPU-time ratio {row32['cpu_ratio_to_one']:.3g}; "
            f"while loop runs {row32['iterations_max']} iterations (max over the batch) vs "
            f"{b['one_solve_iterations']} for one solve"
            + (f"; pj.solve_batch's default on a CPU (chunks of {row32['chunk']}, one call): "
               f"{cell(row32.get('chunked_ratio_to_one'))}x" if row32.get("chunk") else ""))
    else:
        add("sweep32", "a 32-value vmapped T sweep takes at most 4x one solve", None, None, "not measured")
    rows = res["scaling"].get("N") or []
    if len(rows) >= 2:
        s = loglog_slope([r["N"] for r in rows], [r["pronto_warm_median_s"] for r in rows])
        si = loglog_slope([r["N"] for r in rows], [r["pronto_per_iteration_s"] for r in rows])
        sc_ = loglog_slope([r["N"] for r in rows], [r["pronto_warm_cpu_s"] for r in rows])
        add("linear_in_N", "warm solve time linear in N (log-log slope <= 1.15)", s, s <= 1.15,
            f"slope of warm time {s:.2f}, of CPU time {sc_:.2f}, of time per iteration {si:.2f}, "
            f"N = {[r['N'] for r in rows]}; "
            f"iterations {[r['pronto_iterations'] for r in rows]}")
    else:
        add("linear_in_N", "warm solve time linear in N", None, None, "not measured")
    if ex1 and ex1.get("ipopt_over_pronto_warm") is not None:
        r = ex1["ipopt_over_pronto_warm"]
        add("speedup_vs_ipopt", "PRONTO warm >= 10x faster than IPOPT warm on Example 1 energy", r, r >= 10.0,
            f"N={ex1['N']}: IPOPT {ex1['solvers']['ipopt-barrier']['warm_median_s']:.3g} s "
            f"({ex1['solvers']['ipopt-barrier']['iterations']} it) vs PRONTO "
            f"{ex1['solvers']['pronto']['warm_median_s']:.3g} s ({ex1['solvers']['pronto']['iterations']} it); "
            f"CPU-time ratio {cell(ex1.get('ipopt_over_pronto_cpu'))}")
    else:
        add("speedup_vs_ipopt", "PRONTO warm >= 10x faster than IPOPT warm on Example 1 energy", None, None,
            "not measured")
    hp = (ex1 or {}).get("hard_peers") or {}
    for peer, goal in (("ipopt-hard", 10.0), ("fatrop-hard-jit", 3.0), ("fatrop-hard", 3.0)):
        e = hp.get(peer)
        if e is None or e.get("over_pronto_warm") is None:
            continue
        r = e["over_pronto_warm"]
        add(f"speedup_vs_{peer}", f"PRONTO warm >= {goal:g}x faster than {peer} (what a CasADi user writes) "
            f"on Example 1 energy", r, r >= goal,
            f"{peer} {e['warm_median_s']:.3g} s ({e['iterations']} it) vs PRONTO "
            f"{ex1['solvers']['pronto']['warm_median_s']:.3g} s ({ex1['solvers']['pronto']['iterations']} it); "
            f"CPU-time ratio {cell(e.get('over_pronto_cpu'))}; plain cost {cell(e.get('rel_diff_to_ipopt_hard'))} "
            f"from IPOPT-hard's")
    ac = (ex1 or {}).get("acados") or {}
    name, text = "speedup_vs_acados", ("PRONTO warm >= 2.5x faster than acados' SQP on Example 1 energy, "
                                       "acados' optimum IPOPT's to 1e-6")
    if ac.get("over_pronto_warm") is not None:
        r, rd = ac["over_pronto_warm"], ac.get("rel_diff_energy")
        back = (ac.get("ipopt_from_acados") or {})
        a = ac["solvers"]["acados-sqp"]
        add(name, text, r, r >= 2.5 and rd is not None and rd <= 1e-6,
            f"acados {a['warm_median_s']:.3g} s ({a['iterations']} SQP it, {a['status']}) vs PRONTO "
            f"{ac['pronto_warm_median_s']:.3g} s; energy {ac['energy_wh']['acados-sqp']:.7f} Wh vs IPOPT "
            f"{ac['energy_wh']['ipopt-terminal']:.7f} Wh (ΔJ/J {cell(rd, '.1e')}); "
            f"IPOPT warm-started at acados' optimum: {back.get('iterations')} it, "
            f"ΔJ/J {cell(back.get('rel_diff_to_acados'), '.1e')}")
    elif ac:  # skipped (the wheel missing) or failed: the reason (no row where acados was not asked for)
        add(name, text, None, None, ac.get("skipped") or ac.get("error") or "not measured")
    if ex1:
        c = ex1["solvers"]["pronto"]["setup_s"]
        add("compile", "compile < 5 s (Example 1 energy, cold cache)", c, c < 5.0,
            f"jit(pj.solve).lower().compile() at N={ex1['N']}; "
            + (f"Options(coarse={ex1['solvers']['pronto']['extra']['coarse']}): the coarse and the full-grid solve in "
               f"one program (a mission compiles them as two once warmed up; its first plan compiles the full-grid "
               f"solve alone, the pronto-full-grid row); "
               if ex1['solvers']['pronto']['extra'].get('coarse') else "")
            + f"{'shared with an earlier compile' if ex1['solvers']['pronto']['extra'].get('compile_shared') else 'cold'}")
    else:
        add("compile", "compile < 5 s", None, None, "not measured")
    from .multistart import target as multistart_target
    ms = multistart_target(res.get("multistart"))
    if ms is not None:
        out.append(ms)
    su = res.get("startup") or {}
    colds = [e for k, e in su.items() if k.split()[0] == "cold"]
    warms = [e for k, e in su.items() if k.split()[0] == "warm"]
    for what, runs, goal in (("cold", colds, 8.0), ("warm", warms, 3.0)):
        name = f"startup_{what}"
        text = (f"process start to plotted Example 1 energy <= {goal:g} s "
                f"({'empty' if what == 'cold' else 'warm'} persistent cache)")
        times = [e.get("plotted_wall_s") for e in runs if e.get("rc") == 0 and e.get("plotted_wall_s") is not None]
        if not runs:
            add(name, text, None, None, "not measured")
            continue
        if len(times) < len(runs):
            add(name, text, None, False, f"{len(runs) - len(times)} of {len(runs)} runs failed")
            continue
        med = statistics.median(times)
        add(name, text, med, med <= goal,
            f"median of {len(times)} fresh processes: {', '.join(f'{t:.2f}' for t in times)} s to the PNGs; "
            "to the process's exit " + ", ".join(f"{e['wall_s']:.2f}" for e in runs) + " s")
    return out
