"""What ``pronto-bench`` reports: the fields of bench.json, the JSON form of each solver
run, and bench.md (the table it prints).
"""
from __future__ import annotations

import datetime
import math
import os
import platform
import subprocess

#: Fields of every solver entry in bench.json (tests check them).
SOLVER_FIELDS = ("solver", "problem", "setup_s", "warm_median_s", "warm_min_s", "warm_max_s", "warm_cpu_median_s",
                 "repeats",
                 "iterations", "cost", "raw_cost", "rel_diff_best", "min_constraint", "status", "success")
#: Fields of every energy case in bench.json.
CASE_FIELDS = ("name", "kind", "description", "N", "T", "n_states", "n_inputs", "n_constraints", "eps", "delta",
               "solvers", "best_cost", "pronto_vs_ipopt_rel_diff", "objective_check_rel_diff",
               "ipopt_over_pronto_warm", "ipopt_over_pronto_cpu", "ipopt_from_pronto", "pronto_from_ipopt",
               "pronto_profile")
#: Top-level keys of bench.json.
TOP_FIELDS = ("meta", "cases", "scaling", "targets")
#: Fields of every speed target (:func:`pronto_bench.targets.targets`).
TARGET_FIELDS = ("name", "target", "measured", "met", "detail")


def json_float(v):
    """A float for JSON (None for non-finite)."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def relative_diff(a, b):
    """``|a - b| / |b|`` (None when either is missing or not finite)."""
    a, b = json_float(a), json_float(b)
    if a is None or b is None:
        return None
    return abs(a - b) / max(abs(b), 1e-300)


def machine() -> dict:
    """The machine and library versions behind the numbers (``meta.machine``), with the load."""
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    try:
        up = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception:
        up = ""
    import casadi
    import jax
    import numpy
    import optax
    return dict(nproc=os.cpu_count(), cpu_model=cpu, loadavg=load, uptime=up, platform=platform.platform(),
                python=platform.python_version(), jax=jax.__version__, jax_backend=jax.default_backend(),
                casadi=casadi.__version__, optax=optax.__version__, numpy=numpy.__version__,
                date=datetime.datetime.now().isoformat(timespec="seconds"))


def solver_entry(run, problem) -> dict:
    """The bench.json entry (:data:`SOLVER_FIELDS` and ``extra``) of a
    :class:`pronto_bench.peers.SolverRun` on ``problem``; ``rel_diff_best`` is filled in later."""
    from . import peers
    w = run.warm
    return dict(solver=run.solver, problem=run.problem, setup_s=json_float(run.setup_seconds),
                warm_median_s=json_float(w["median"]), warm_min_s=json_float(w["min"]),
                warm_max_s=json_float(w["max"]),
                warm_cpu_median_s=json_float(w["cpu_median"]), repeats=w["n"], iterations=int(run.iterations),
                cost=json_float(run.cost), raw_cost=json_float(run.raw_cost),
                rel_diff_best=None, min_constraint=json_float(peers.constraint_min(problem, run.x, run.u)),
                status=run.status, success=bool(run.success),
                extra={k: v for k, v in run.extra.items() if k not in ("directions", "steps")})


def cell(v, fmt=".3g"):
    """A value as a table cell: — for missing, yes/no for booleans, integers as they are."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    try:
        return format(v, fmt)
    except (TypeError, ValueError):
        return str(v)


def table(header, rows):
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def markdown(res) -> str:
    """bench.md (also printed) from the results dict that bench.json holds."""
    m = res["meta"]
    out = ["# pronto-bench results", "",
           f"- command: `{m['command']}`",
           f"- machine: {m['machine']['nproc']} CPUs, {m['machine']['cpu_model']}; JAX {m['machine']['jax']} "
           f"({m['machine']['jax_backend']}), CasADi {m['machine']['casadi']}, optax {m['machine']['optax']}",
           f"- load at start: `{m['machine']['uptime']}`; at end: `{m.get('uptime_end', '')}`",
           f"- date: {m['machine']['date']}; total {m.get('total_seconds', 0):.0f} s; repeats {m['repeats']}"
           f"{'; persistent compilation cache ON' if m.get('persistent_cache') else '; persistent compilation cache off (cold compiles)'}",
           ""]
    out += ["## Cases", "",
            "setup = compile (PRONTO, optax) or NLP build (IPOPT); warm = wall time of solving again, median "
            "(min–max), and its process CPU time (less inflated by other users' load); "
            "rel. diff = |J − J_best| / |J_best| among the solvers of the same barrier problem (IPOPT hard solves "
            "a different problem: its cost is the plain cost with the constraints as inequalities); "
            "min c = smallest raw constraint on the grid (≥ 0 feasible).", ""]
    rows = []
    for name, c in res["cases"].items():
        for s in c["solvers"].values():
            if "error" in s:
                rows.append([name, s["solver"], s.get("problem", ""), "", "", "", "", "", "", "",
                             "error: " + s["error"][:80]])
                continue
            warm = f"{cell(s['warm_median_s'])} ({cell(s['warm_min_s'])}–{cell(s['warm_max_s'])})"
            cost = cell(s["cost"], ".10g") if c["kind"] == "energy" else f"T = {cell(s['cost'], '.6g')} s"
            rows.append([name, s["solver"], s["problem"], cell(s["setup_s"]), warm, cell(s.get("warm_cpu_median_s")),
                         s["iterations"], cost, cell(s["rel_diff_best"], ".2e"), cell(s["min_constraint"], ".3g"),
                         s["status"]])
    out.append(table(["case", "solver", "problem", "setup s", "warm s median (min–max)", "warm CPU s", "iter",
                       "cost", "rel. diff", "min c", "status"], rows))
    out.append("")
    rows = []
    for name, c in res["cases"].items():
        if c["kind"] != "energy":
            continue
        rows.append([name, c["N"], f"{c['T']:.3f}", f"{c['n_states']}/{c['n_inputs']}/{c['n_constraints']}",
                     f"{c['eps']:g}/{c['delta']:g}", cell(c["pronto_vs_ipopt_rel_diff"], ".2e"),
                     cell(c["objective_check_rel_diff"], ".1e"),
                     f"{cell(c['ipopt_over_pronto_warm'], '.3g')} / {cell(c['ipopt_over_pronto_cpu'], '.3g')}",
                     cell(c["pronto_profile"]["per_iteration_s"] * 1e3, ".3g"), c["pronto_profile"]["trials"],
                     cell((c.get("ipopt_from_pronto") or {}).get("rel_diff_to_pronto"), ".1e"),
                     cell((c.get("pronto_from_ipopt") or {}).get("rel_diff_to_ipopt"), ".1e")])
    if rows:
        out += ["PRONTO against IPOPT on the same discrete barrier problem.  Objective check: the CasADi "
                "objective at PRONTO's solution against PRONTO's cost.  Cross-checks: IPOPT warm-started at "
                "PRONTO's optimum (relative change of the cost), and, where the two optima differ, PRONTO "
                "(one barrier stage at the final ε, δ) warm-started at IPOPT's: both near 0 means two "
                "distinct local optima, each confirmed by the other solver.", "",
                table(["case", "N", "T s", "n/m/k", "ε/δ", "|ΔJ|/|J| PRONTO–IPOPT", "objective check",
                        "IPOPT/PRONTO warm (wall / CPU)", "PRONTO ms/iter", "line-search trials",
                        "IPOPT from PRONTO's optimum", "PRONTO from IPOPT's optimum"], rows), ""]
    rows = []
    for name, c in res["cases"].items():
        pr = c.get("solvers", {}).get("pronto") or {}
        for solver, h in (c.get("hard_peers") or {}).items():
            rows.append([name, solver, cell(pr.get("warm_median_s")), cell(h["warm_median_s"]),
                         f"{cell(h['over_pronto_warm'], '.3g')} / {cell(h['over_pronto_cpu'], '.3g')}",
                         f"{pr.get('iterations', '')} / {h['iterations']}",
                         cell(h["rel_diff_to_ipopt_hard"], ".1e")])
    if rows:
        out += ["What a CasADi user would write, side by side: the hard-constrained problem (constraints as "
                "inequalities, no barrier) solved by IPOPT and by fatrop (stage-wise Opti, structure detection), "
                "against PRONTO's warm solve of the barrier problem; the last column compares each optimum's "
                "plain cost with IPOPT-hard's.", "",
                table(["case", "solver", "PRONTO warm s", "warm s", "÷ PRONTO (wall / CPU)", "iter PRONTO / peer",
                       "|ΔJ|/|J| to IPOPT-hard"], rows), ""]
    sc = res["scaling"]
    if sc.get("N"):
        rows = [[r["N"], cell(r["pronto_setup_s"]),
                 f"{cell(r['pronto_warm_median_s'])} ({cell(r['pronto_warm_min_s'])}–{cell(r['pronto_warm_max_s'])})",
                 cell(r["pronto_warm_cpu_s"]), r["pronto_iterations"], cell(r["pronto_per_iteration_s"] * 1e3),
                 cell(r.get("ipopt_warm_median_s")), cell(r.get("ipopt_warm_cpu_s")),
                 cell(r.get("ipopt_iterations")),
                 f"{cell(r.get('ipopt_over_pronto'))} / {cell(r.get('ipopt_over_pronto_cpu'))}",
                 cell(r.get("rel_diff"), ".1e")] for r in sc["N"]]
        out += ["## Scaling with N (Example 1 energy, T = 33 s)", "",
                table(["N", "PRONTO compile s", "PRONTO warm s", "PRONTO CPU s", "iter", "ms/iter", "IPOPT warm s",
                        "IPOPT CPU s", "IPOPT iter", "IPOPT/PRONTO (wall / CPU)", "rel. diff"], rows), ""]
    if sc.get("vehicles"):
        rows = [[r["V"], r["N"], f"{r['n_states']}/{r['n_constraints']}", cell(r["pronto_setup_s"]),
                 f"{cell(r['pronto_warm_median_s'])} ({cell(r['pronto_warm_min_s'])}–{cell(r['pronto_warm_max_s'])})",
                 cell(r["pronto_warm_cpu_s"]), r["pronto_iterations"], cell(r["pronto_per_iteration_s"] * 1e3),
                 cell(r.get("ipopt_warm_median_s")), cell(r.get("ipopt_warm_cpu_s")), cell(r.get("ipopt_iterations")),
                 f"{cell(r.get('ipopt_over_pronto'))} / {cell(r.get('ipopt_over_pronto_cpu'))}",
                 cell(r.get("rel_diff"), ".1e"), cell(r["min_constraint"]),
                 f"{r['all_pairs_constraints']} / {cell(r['all_pairs_per_iteration_s'] * 1e3)} / "
                 f"{cell(r['all_pairs_over_culled'])}" if r.get("all_pairs_per_iteration_s") else ""]
                for r in sc["vehicles"]]
        out += ["## Scaling with the number of vehicles (a row transiting in parallel, D_v = 3 m, "
                "Example 1's current, T = 33 s)", "",
                "The PRONTO columns cull the pairs whose guess paths stay 3 D_v apart (only neighbours "
                "are constraints, `tuning.cull_distance`); the last column solves the same row with every "
                "pair a constraint: its k, ms per iteration, and that over the culled row's.", "",
                table(["V", "N", "n/k", "PRONTO compile s", "PRONTO warm s", "PRONTO CPU s", "iter", "ms/iter",
                        "IPOPT warm s", "IPOPT CPU s", "IPOPT iter", "IPOPT/PRONTO (wall / CPU)", "rel. diff", "min c",
                        "every pair: k / ms/iter / ratio"],
                       rows), ""]
    if sc.get("batch"):
        b = sc["batch"]
        chunk = next((r["chunk"] for r in b["rows"] if r.get("chunk")), "c")
        rows = [[r["B"], cell(r["setup_s"]),
                 f"{cell(r['warm_median_s'])} ({cell(r['warm_min_s'])}–{cell(r['warm_max_s'])})",
                 cell(r["warm_cpu_median_s"]), cell(r["per_solve_s"]),
                 f"{cell(r['ratio_to_one'])} / {cell(r['cpu_ratio_to_one'])}",
                 f"{r['iterations_max']} / {r['iterations_mean']:.1f}", f"{r['converged']}/{r['B']}",
                 (f"{cell(r['chunked_warm_median_s'])} ({cell(r['chunked_ratio_to_one'])} / "
                  f"{cell(r['chunked_cpu_ratio_to_one'])}), cost diff {cell(r['chunked_rel_cost_diff'], '.1e')}"
                  if r.get("chunk") else "")] for r in b["rows"]]
        out += [f"## Batched T sweep (jax.vmap of pj.solve over T in [{b['T_range'][0]:g}, {b['T_range'][1]:g}] s, "
                f"Example 1 energy, N = {b['N']}); one solve: {cell(b['one_solve_warm_s'])} s wall, "
                f"{cell(b['one_solve_cpu_s'])} s CPU, {b['one_solve_iterations']} iterations", "",
                table(["B", "compile s", "warm s (batch)", "CPU s (batch)", "wall s per solve",
                        "ratio to one solve (wall / CPU)", "iter max / mean", "converged",
                        f"pj.solve_batch, chunks of {chunk}: warm s (ratio wall / CPU)"], rows),
                "", "The last column is one `pj.solve_batch` call, whose default on a CPU solves the batch as "
                    f"`vmap`-ped chunks of {chunk} one after another (`jax.lax.map`); cost diff: the largest relative "
                    "difference of its costs from the plain `vmap`'s.", ""]
    from .multistart import markdown_lines as multistart_lines
    out += multistart_lines(res.get("multistart"))
    if res.get("startup"):
        rows = []
        for label, e in res["startup"].items():
            rows.append([label, cell(e.get("plotted_wall_s")), cell(e.get("wall_s")), cell(e.get("import_s")),
                         cell(e.get("compile_s")), cell(e.get("solve_s")), cell(e.get("plotted_s")), e.get("rc")])
        out += ["## Process start to plotted Example 1 (fresh process: import, plan.solve_energy at T = 33 s "
                "with verification, two PNGs)", "",
                table(["persistent cache", "to the PNGs s", "to exit s", "import s", "compile s", "solve s",
                       "plotted at s (in the process)", "rc"], rows),
                "", "To the PNGs: from starting the process to its report, printed once the PNGs are written; to "
                    "exit: the interpreter's shutdown included. Each cold run has a new empty cache; the warm runs "
                    "use the last cold run's.", ""]
    for p in res.get("profile") or []:
        ms = {k: v * 1e3 for k, v in p["pieces_s"].items()}
        cs = p.get("pieces_compile_s", {})
        rows = [[k, cell(ms[k]), cell(cs.get(k))] for k in ms]
        out += [f"## Profile of one PRONTO solve ({p['case']}, N = {p['N']}, n = {p['n_states']}, "
                f"m = {p['n_inputs']}; CPU time; each piece compiled and timed alone at the solution)", "",
                f"- solve: {p['iterations']} iterations ({p['gauss_newton_iterations']} Gauss-Newton, "
                f"{p['first_order_iterations']} first-order fallbacks), {p['trials']} line-search trials; "
                f"warm {p['warm_cpu_s']:.3g} s CPU; compile: trace + lower {p['trace_lower_s']:.3g} s, "
                f"XLA {p['xla_compile_s']:.3g} s; optimised HLO {p['hlo_ops']} instructions",
                f"- model: iterations × step_data + fallback LQs + trials × trial = {p['model_s']:.3g} s = "
                f"{100 * p['model_fraction']:.0f} % of the warm solve (step data {100 * p['step_data_fraction']:.0f} %, "
                f"line search {100 * p['trial_fraction']:.0f} %)", "",
                table(["piece", "ms per call", "compile s (alone)"], rows), ""]
        if p.get("blockwise_check"):
            b = p["blockwise_check"]
            out += [f"Block-wise derivatives (per-vehicle RK linearisation and costate-weighted Hessian, vmap over "
                    f"vehicles, placed block-diagonally) equal the stacked ones to {max(b.values()):.1e} (relative).",
                    ""]
        for e in p.get("barrier_stages_experiment") or []:
            out.append(f"- barrier_stages = {e['barrier_stages']} (default {p['default_barrier_stages']}): "
                       f"{e['iterations']} iterations, {e['warm_cpu_s']:.3g} s CPU, {e['status']}, cost differs from "
                       f"the default's by {e['rel_diff_to_default']:.1e} (relative)")
        if p.get("barrier_stages_experiment"):
            out.append("")
    if res.get("errors"):
        out += ["## Errors", ""] + [f"- {e['part']}: `{e['error'][:300]}`" for e in res["errors"]] + [""]
    if res.get("targets"):
        rows = [[t["name"], t["target"], cell(t["measured"]), {True: "met", False: "missed", None: "—"}[t["met"]],
                 t["detail"]] for t in res["targets"]]
        out += ["## Targets", "", table(["target", "goal", "measured", "verdict", "detail"], rows), ""]
    return "\n".join(out)


def json_default(o):
    """``json.dump``'s fallback: NumPy scalars and arrays as numbers and lists, the rest as text."""
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)
