"""The minimum-time cases of ``pronto-bench``: PRONTO's free-final-time solve (one solve, T a
decision variable: ``missions.mintime``) and its search over T (``mintime.solve_time``) against
IPOPT with free final time, on PRONTO's free-time problem (``ipopt-free-time``: the same discrete
problem) and on the thesis's ``min T`` with exact terminal pose (``ipopt-hard-free-time``).
"""
from __future__ import annotations

import time

from .report import json_float
from .timing import enough, log, stats


def bench_time_case(case, *, repeats, N=None, ipopt=True, search=True) -> dict:
    """The minimum-time case (a :class:`pronto_bench.cases.TimeCase`): ``mintime.solve_time``
    with each search strategy (first call, then warm calls; ``search=False`` skips them), the
    free-T solve, and IPOPT with free final time as a reference."""
    import numpy as np

    from pronto_jax.missions import build, mintime, plan

    from . import peers
    mis = case.mission(N)
    out = dict(name=case.name, kind="time", description=case.description, N=mis.N, solvers={})
    out["solvers"]["pronto-free-time"] = _pronto_free_time(mis, case.name, repeats)
    if ipopt:
        log(f"{case.name}: IPOPT free final time on PRONTO's free-time problem (the same discrete problem)")
        try:
            out["solvers"]["ipopt-free-time"] = _ipopt_free_time(mis, repeats)
        except Exception as err:  # a reference only: never fail the benchmark on it
            out["solvers"]["ipopt-free-time"] = dict(solver="ipopt-free-time", error=repr(err))
        a, b = out["solvers"]["pronto-free-time"], out["solvers"]["ipopt-free-time"]
        if a.get("warm_median_s") and b.get("warm_median_s"):
            out["ipopt_free_time_over_pronto"] = json_float(b["warm_median_s"] / a["warm_median_s"])
            out["free_time_rel_diff"] = json_float((a["cost"] - b["cost"]) / b["cost"])
    # both search strategies (plan.search_strategy: "auto" picks bisection on a CPU)
    searches = (("pronto-search-bisect", "bisect"), ("pronto-search-batch", "batch")) if search else ()
    for key, strategy in searches:
        log(f"{case.name}: mintime.solve_time(strategy={strategy!r}) (first call compiles), then {repeats} warm calls")
        t0 = time.perf_counter()
        res = mintime.solve_time(mis, strategy=strategy)
        first = time.perf_counter() - t0
        times, cpu = [], []
        for _ in range(max(1, repeats)):
            if times and enough(times + [first]):
                break
            t0, c0 = time.perf_counter(), time.process_time()
            res = mintime.solve_time(mis, strategy=strategy)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        st = stats(times, cpu)
        prob_T = build.build_problem(mis, res.T, objective="time")
        cmin = peers.constraint_min(prob_T, np.asarray(res.solution.x), np.asarray(res.solution.u))
        solves = len(res.searched_T) if res.searched_T is not None else 0
        out["solvers"][key] = dict(
            solver=key, problem=f"min-time search ({strategy}, {solves} solves)",
            setup_s=json_float(first - st["median"]),
            first_call_s=json_float(first), warm_median_s=json_float(st["median"]), warm_min_s=json_float(st["min"]),
            warm_max_s=json_float(st["max"]), warm_cpu_median_s=json_float(st["cpu_median"]), repeats=st["n"],
            iterations=int(res.iterations),
            cost=json_float(res.T), raw_cost=json_float(res.total_energy_wh), rel_diff_best=None,
            min_constraint=json_float(cmin), status=res.status, success=bool(res.valid),
            extra=dict(T_min=float(res.T), valid=bool(res.valid), message=res.message, strategy=strategy,
                       solves=solves, energy_wh=float(res.total_energy_wh)))
        out.setdefault("T", float(res.T))
    if ipopt:
        log(f"{case.name}: IPOPT free final time, hard constraints, terminal equalities (reference)")
        try:
            out["solvers"]["ipopt-hard-free-time"] = _ipopt_min_time(mis, repeats)
        except Exception as err:  # a reference only: never fail the benchmark on it
            out["solvers"]["ipopt-hard-free-time"] = dict(solver="ipopt-hard-free-time", error=repr(err))
    return out


def _ipopt_min_time(mis, repeats, T_guess=25.0):
    """IPOPT on ``min T`` with the propeller constraints as inequalities and the terminal
    pose as equalities (the thesis's IPOPT formulation; a different problem from PRONTO's
    search, which fixes T and asks for a verified plan)."""
    import casadi as ca
    import numpy as np

    from pronto_jax.missions import build

    from . import peers
    from .ipopt import IpoptPeer
    f, _, _, c, _ = peers.casadi_mission_functions(mis, objective="time")
    goal = np.array([v.goal for v in mis.vehicles], dtype=float)
    V = mis.n_vehicles

    def tc(X, p):
        return ca.vertcat(*[X[6 * i + j] - goal[i, j] for i in range(V) for j in range(3)])

    t0 = time.perf_counter()
    peer = IpoptPeer(f, lambda x, u, t, p: 1.0, lambda x, p: 0.0, build.initial_state(mis), T_guess, mis.N,
                     2 * V, constraints=c, mode="hard", terminal_constraint=tc, free_time=True,
                     T_bounds=(5.0, 100.0), tol=1e-8)
    setup = time.perf_counter() - t0
    gx, gu = (np.asarray(a) for a in build.guess(mis, T_guess))
    times, cpu, res = [], [], None
    for _ in range(max(1, repeats)):
        if times and enough(times):
            break
        c0 = time.process_time()
        res = peer.solve(T=T_guess, x_guess=gx, u_guess=gu)
        times.append(res.solve_seconds)
        cpu.append(time.process_time() - c0)
    st = stats(times, cpu)
    prob = build.build_problem(mis, res.T, objective="time")
    return dict(solver="ipopt-hard-free-time", problem="min T, hard terminal pose", setup_s=json_float(setup),
                warm_median_s=json_float(st["median"]), warm_min_s=json_float(st["min"]),
                warm_max_s=json_float(st["max"]),
                warm_cpu_median_s=json_float(st["cpu_median"]), repeats=st["n"], iterations=int(res.iterations),
                cost=json_float(res.T), raw_cost=None, rel_diff_best=None,
                min_constraint=json_float(peers.constraint_min(prob, res.x, res.u)), status=res.status,
                success=bool(res.success), extra=dict(T_min=float(res.T)))


def _pronto_free_time(mis, name, repeats) -> dict:
    """PRONTO's minimum time in one solve (T free): the bare solve timed like IPOPT's (warm calls
    of the compiled solve from the mission's guess), and the verified plan (``mintime.solve_time``)."""
    import jax

    import pronto_jax as pj
    from pronto_jax.missions import build, mintime, plan

    log(f"{name}: PRONTO free final time (one solve; first call compiles), then {repeats} warm calls")
    prob = mintime.time_problem(mis)
    g = build.guess(mis, float(prob.T))
    opts = mintime.time_options(mis)
    fn = jax.jit(lambda p, gg: pj.solve(p, gg, options=opts))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(fn(prob, g))
    first = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(max(1, repeats)):
        if times and enough(times + [first]):
            break
        t0, c0 = time.perf_counter(), time.process_time()
        sol = jax.block_until_ready(fn(prob, g))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    st = stats(times, cpu)
    res = mintime.solve_time(mis)  # the verified plan (compiles its own program once)
    t0 = time.perf_counter()
    res = mintime.solve_time(mis)
    plan_s = time.perf_counter() - t0
    hist = sol.history
    trials = int(jax.numpy.sum(hist.trials[: int(sol.iterations)]))
    return dict(solver="pronto-free-time", problem="min T (T free, one solve), terminal pose within tolerances",
                setup_s=json_float(first - st["median"]), first_call_s=json_float(first),
                warm_median_s=json_float(st["median"]), warm_min_s=json_float(st["min"]),
                warm_max_s=json_float(st["max"]), warm_cpu_median_s=json_float(st["cpu_median"]), repeats=st["n"],
                iterations=int(sol.iterations), cost=json_float(sol.theta["T"]), raw_cost=json_float(sol.raw_cost),
                rel_diff_best=None, min_constraint=None, status=sol.status_name, success=bool(res.valid),
                extra=dict(T_min=float(sol.theta["T"]), valid=bool(res.valid), message=res.message, solves=res.solves,
                           plan_warm_s=json_float(plan_s), trials=trials, energy_wh=float(res.total_energy_wh)))


def _ipopt_free_time(mis, repeats) -> dict:
    """IPOPT on PRONTO's free-time mission problem (``peers.ipopt_free_time_peer``: hard constraints,
    the terminal tolerances as inequalities), from the same guess and starting T."""
    import numpy as np

    from pronto_jax.missions import build, mintime

    from . import peers
    t0 = time.perf_counter()
    peer = peers.ipopt_free_time_peer(mis, tol=1e-8)
    setup = time.perf_counter() - t0
    T0 = mintime.initial_T(mis)
    gx, gu = (np.asarray(a) for a in build.guess(mis, T0))
    times, cpu, res = [], [], None
    for _ in range(max(1, repeats)):
        if times and enough(times):
            break
        c0 = time.process_time()
        res = peer.solve(T=T0, x_guess=gx, u_guess=gu)
        times.append(res.solve_seconds)
        cpu.append(time.process_time() - c0)
    st = stats(times, cpu)
    return dict(solver="ipopt-free-time", problem="min T (T free), terminal pose within tolerances, hard",
                setup_s=json_float(setup), warm_median_s=json_float(st["median"]), warm_min_s=json_float(st["min"]),
                warm_max_s=json_float(st["max"]), warm_cpu_median_s=json_float(st["cpu_median"]), repeats=st["n"],
                iterations=int(res.iterations), cost=json_float(res.T), raw_cost=None, rel_diff_best=None,
                min_constraint=None, status=res.status, success=bool(res.success), extra=dict(T_min=float(res.T)))
