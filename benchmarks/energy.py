"""The minimum-energy cases of ``pronto-bench``: every solver on one fixed-T mission problem,
and the checks that PRONTO and IPOPT solve the same problem and reach the same optimum.
"""
from __future__ import annotations

from .report import json_float, relative_diff, solver_entry
from .timing import BUDGET_S, coarse_factor, log, run_pronto_cached


def bench_energy_case(case, *, N, repeats, cache, hard=True, first_order="lbfgs", first_order_iters=1000,
                      ipopt=True, coarse=True, fatrop=False, fatrop_jit=True, acados=False) -> dict:
    """One minimum-energy case (a :class:`pronto_bench.cases.EnergyCase`): PRONTO (and with
    ``coarse``, PRONTO with ``Options.coarse``), IPOPT on the same barrier problem (and with
    ``hard``, on the hard-constrained one), and a first-order baseline; the cross-checks
    between PRONTO's and IPOPT's optima; with ``fatrop`` (and ``hard``), fatrop on the
    hard-constrained problem (:mod:`pronto_bench.fatrop`; ``fatrop_jit``: CasADi's jit) and its
    optimum against IPOPT-hard's; with ``acados``, acados' SQP and IPOPT on the terminal-equality
    problem (:mod:`pronto_bench.acados_peer`, ``out["acados"]``: skipped with a reason where the
    wheel is missing); the bench.json case entry (:data:`pronto_bench.report.CASE_FIELDS`)."""
    import numpy as np

    from . import peers
    mis, prob, g, opts, x0, goals = case.problem(N)
    log(f"{case.name}: N={prob.N}, T={float(prob.T):.3f}: PRONTO (compile + {repeats} warm solves)")
    pr, sol = run_pronto_cached(cache, prob, g, opts, repeats)
    if opts.coarse > 1:  # the mission's default: a coarse-to-fine start (build.coarse_factor)
        _count_coarse(pr, prob, g, opts)
    runs, failed = [pr], []
    kc = coarse_factor(prob.N)
    if coarse and opts.coarse > 1:
        # the same problem without the coarse start: the full grid from the guess
        log(f"{case.name}: PRONTO on the full grid alone (Options(coarse=1))")
        prf, _ = run_pronto_cached(cache, prob, g, opts.replace(coarse=1), repeats)
        prf.solver = "pronto-full-grid"
        runs.append(prf)
    elif coarse and kc > 1:
        # PRONTO with the coarse-to-fine start (Options.coarse): the same full-grid problem
        log(f"{case.name}: PRONTO with Options(coarse={kc}) (a first solve on N/{kc} = {prob.N // kc} steps)")
        prc, _ = run_pronto_cached(cache, prob, g, opts.replace(coarse=kc), repeats)
        _count_coarse(prc, prob, g, opts.replace(coarse=kc))
        prc.solver = f"pronto-coarse{kc}"
        runs.append(prc)
    eps, delta = pr.extra["eps"], pr.extra["delta"]
    ie_run = None
    out = dict(name=case.name, kind="energy", description=case.description, N=prob.N, T=float(prob.T),
               n_states=prob.n_states, n_inputs=prob.n_inputs, n_constraints=int(prob.check_shapes(prob.n_inputs)),
               eps=eps, delta=delta)
    peer = None
    if ipopt:
        log(f"{case.name}: IPOPT barrier (eps={eps:g}, delta={delta:g})")
        ib, peer = peers.run_ipopt(mis, prob, g, mode="barrier", eps=eps, delta=delta, repeats=repeats,
                                   x0=x0, goals=goals, objective="energy", budget_s=BUDGET_S[0])
        runs.append(ib)
        ie_run = ib
        if hard:
            log(f"{case.name}: IPOPT hard constraints")
            try:
                ih, _ = peers.run_ipopt(mis, prob, g, mode="hard", repeats=repeats, x0=x0, goals=goals,
                                        objective="energy", budget_s=BUDGET_S[0])
                runs.append(ih)
            except Exception as err:  # report, never abort the whole benchmark
                failed.append(dict(solver="ipopt-hard", problem="hard", error=repr(err)))
    if hard and fatrop:
        from . import fatrop as fatrop_mod
        if not fatrop_mod.has_fatrop():
            failed.append(dict(solver="fatrop-hard", problem="hard", error="this CasADi has no fatrop plugin"))
        else:
            jit = fatrop_jit and fatrop_mod.jit_available()
            log(f"{case.name}: fatrop hard constraints ({'CasADi jit' if jit else 'no jit: no C compiler' if fatrop_jit else 'no jit'})")
            try:
                fr, _ = fatrop_mod.run_fatrop(mis, prob, g, repeats=repeats, x0=x0, goals=goals, objective="energy",
                                              jit=jit, budget_s=BUDGET_S[0])
                runs.append(fr)
            except Exception as err:
                failed.append(dict(solver="fatrop-hard", problem="hard", error=repr(err)))
    if acados:
        from . import acados_peer
        try:
            out["acados"] = acados_peer.bench_acados(mis, prob, g, repeats=repeats, x0=x0, goals=goals, pronto=pr,
                                                     budget_s=BUDGET_S[0], log=log, label=case.name,
                                                     mintime_mission=_mintime_mission(case, N))
        except Exception as err:  # report, never abort the whole benchmark
            out["acados"] = dict(error=repr(err))
        if "skipped" in out["acados"]:
            log(f"{case.name}: acados skipped: {out['acados']['skipped']}")
    if first_order and first_order != "none":
        log(f"{case.name}: optax {first_order} single shooting ({first_order_iters} iterations at most)")
        try:
            runs.append(peers.run_first_order(prob, g[1], opts, method=first_order, max_iter=first_order_iters,
                                              repeats=1))
        except Exception as err:
            failed.append(dict(solver=f"optax-{first_order}", problem="barrier", error=repr(err)))
    entries = [solver_entry(r, prob) for r in runs]
    bar = [e["cost"] for e in entries if e["problem"] == "barrier" and e["cost"] is not None]
    best = min(bar) if bar else None
    for e in entries:
        if e["problem"] == "barrier":
            e["rel_diff_best"] = relative_diff(e["cost"], best)
    out["solvers"] = {e["solver"]: e for e in entries + failed}
    out["best_cost"] = best
    out["pronto_vs_ipopt_rel_diff"] = None
    out["objective_check_rel_diff"] = None
    out["ipopt_over_pronto_warm"] = None
    out["ipopt_over_pronto_cpu"] = None
    out["ipopt_from_pronto"] = None
    out["pronto_from_ipopt"] = None
    if peer is not None:
        ie = out["solvers"]["ipopt-barrier"]
        out["pronto_vs_ipopt_rel_diff"] = relative_diff(pr.cost, ie["cost"])
        # the two codes' objectives agree at the same trajectory (PRONTO's solution)
        J_ca, _ = peer.cost(pr.x, pr.u, eps=eps, delta=delta)
        out["objective_check_rel_diff"] = relative_diff(pr.cost, J_ca)
        out["ipopt_over_pronto_warm"] = json_float(ie["warm_median_s"] / out["solvers"]["pronto"]["warm_median_s"])
        out["ipopt_over_pronto_cpu"] = json_float(ie["warm_cpu_median_s"]
                                                  / out["solvers"]["pronto"]["warm_cpu_median_s"])
        # Cross-checks: is each solver's optimum a local optimum of the other's problem?
        # IPOPT warm-started at PRONTO's solution; PRONTO (one barrier stage at the final ε, δ)
        # warm-started at IPOPT's, the latter only when the two optima differ.
        r2 = peer.solve(x_guess=pr.x, u_guess=pr.u)
        out["ipopt_from_pronto"] = dict(cost=json_float(r2.cost), iterations=int(r2.iterations), status=r2.status,
                                        rel_diff_to_pronto=relative_diff(r2.cost, pr.cost))
        out["pronto_from_ipopt"] = None
        if (out["pronto_vs_ipopt_rel_diff"] or 0.0) > 1e-6:
            import jax.numpy as jnp
            o1 = opts.replace(eps_start=eps, delta_start=delta, barrier_stages=1, coarse=1)
            gi = (jnp.asarray(ie_run.x), jnp.asarray(ie_run.u))
            log(f"{case.name}: the optima differ; PRONTO from IPOPT's solution (one barrier stage)")
            pi, _ = run_pronto_cached(cache, prob, gi, o1, 1)
            out["pronto_from_ipopt"] = dict(cost=json_float(pi.cost), iterations=pi.iterations, status=pi.status,
                                            rel_diff_to_ipopt=relative_diff(pi.cost, ie["cost"]))
        out["paths"] = {r.solver: _path_summary(mis, r.x) for r in runs}
        ih = out["solvers"].get("ipopt-hard")
        if ih is not None:
            ih["extra"]["raw_cost_vs_pronto_raw"] = relative_diff(ih["raw_cost"], pr.raw_cost)
    _hard_peers(out)
    out["pronto_profile"] = dict(
        directions=pr.extra["directions"], backtracks=pr.extra["backtracks"],
        trials=int(np.sum(pr.extra["backtracks"])),
        per_iteration_s=json_float(out["solvers"]["pronto"]["warm_median_s"] / max(1, pr.iterations)))
    return out


def _mintime_mission(case, N):
    """Example 1's minimum-time mission for the acados section of Example 1 energy (None elsewhere)."""
    if case.name != "example1-energy":
        return None
    from pronto_jax.app import examples
    return examples.example1("time", **({} if N is None else dict(N=int(N))))


def _count_coarse(run, prob, g, opts):
    """A coarse-to-fine run's iterations: the coarse solve's and the full grid's (``run.extra``)."""
    import pronto_jax as pj
    from pronto_jax.core import solver

    kc = int(opts.coarse)
    pc, gc = solver.coarse_problem(prob, g, kc)
    coarse_sol = pj.solve(pc, gc, options=solver.coarse_options(opts))
    run.extra.update(coarse=kc, coarse_iterations=int(coarse_sol.iterations), fine_iterations=run.iterations)
    run.iterations = int(coarse_sol.iterations) + run.iterations  # coarse + full grid


def _hard_peers(out):
    """The hard-constrained peers side by side with PRONTO: warm time ratios (wall and CPU) and
    fatrop's optimum against IPOPT-hard's (``out["hard_peers"]``)."""
    sv = out["solvers"]
    pr = sv.get("pronto") or {}
    ih = sv.get("ipopt-hard")
    rows = {}
    for name, e in sv.items():
        if e.get("problem") != "hard" or "error" in e:
            continue
        rows[name] = dict(
            warm_median_s=e["warm_median_s"], warm_cpu_median_s=e["warm_cpu_median_s"], iterations=e["iterations"],
            raw_cost=e["raw_cost"],
            over_pronto_warm=json_float(e["warm_median_s"] / pr["warm_median_s"]) if pr.get("warm_median_s") else None,
            over_pronto_cpu=json_float(e["warm_cpu_median_s"] / pr["warm_cpu_median_s"])
            if pr.get("warm_cpu_median_s") else None,
            rel_diff_to_ipopt_hard=relative_diff(e["raw_cost"], ih["raw_cost"]) if ih and "error" not in ih else None)
    out["hard_peers"] = rows


def _path_summary(mis, x):
    """Where each vehicle's path goes: its y range, and its y at the obstacles' x (which side)."""
    import numpy as np
    V = mis.n_vehicles
    X = np.asarray(x).reshape(-1, V, 6)
    out = []
    for i in range(V):
        e = dict(y_min=float(X[:, i, 1].min()), y_max=float(X[:, i, 1].max()))
        if mis.obstacles:
            e["y_at_obstacles"] = [float(X[np.argmin(np.abs(X[:, i, 0] - o.center[0])), i, 1]) for o in mis.obstacles]
        out.append(e)
    return out

