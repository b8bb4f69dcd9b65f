"""The scaling studies of ``pronto-bench``: with the grid size N, with the number of
vehicles, and with the batch size of a vmapped sweep over the final time T.
"""
from __future__ import annotations

import time

from .report import json_float, relative_diff
from .timing import BUDGET_S, log, run_pronto_cached, stats, time_calls


#: Grid sizes of the N scaling (``--Ns``).
DEFAULT_NS = (250, 500, 1000, 2000, 4000)
#: Numbers of vehicles of the vehicle scaling (``--vehicles``).
DEFAULT_VEHICLES = (1, 2, 4, 8, 16)
#: Batch sizes of the batched T sweep (``--batches``).
DEFAULT_BATCHES = (1, 2, 4, 8, 16, 32, 64, 128)


def _pronto_row(pr) -> dict:
    """The PRONTO columns of a scaling row from its :class:`pronto_bench.peers.SolverRun`."""
    w = pr.warm
    return dict(pronto_setup_s=json_float(pr.setup_seconds), pronto_warm_median_s=json_float(w["median"]),
                pronto_warm_cpu_s=json_float(w["cpu_median"]), pronto_warm_min_s=json_float(w["min"]),
                pronto_warm_max_s=json_float(w["max"]), pronto_iterations=pr.iterations,
                pronto_per_iteration_s=json_float(w["median"] / max(1, pr.iterations)),
                pronto_cost=json_float(pr.cost), pronto_status=pr.status)


def _ipopt_row(mis, prob, g, pr, repeats) -> dict:
    """The IPOPT columns of a scaling row: IPOPT on PRONTO's barrier problem at its final ε, δ,
    against the PRONTO run ``pr``."""
    from . import peers
    ib, _ = peers.run_ipopt(mis, prob, g, mode="barrier", eps=pr.extra["eps"], delta=pr.extra["delta"],
                            repeats=repeats, objective="energy", budget_s=BUDGET_S[0])
    return dict(ipopt_setup_s=json_float(ib.setup_seconds), ipopt_warm_median_s=json_float(ib.warm["median"]),
                ipopt_warm_cpu_s=json_float(ib.warm["cpu_median"]), ipopt_iterations=ib.iterations,
                rel_diff=relative_diff(pr.cost, ib.cost),
                ipopt_over_pronto=json_float(ib.warm["median"] / pr.warm["median"]),
                ipopt_over_pronto_cpu=json_float(ib.warm["cpu_median"] / pr.warm["cpu_median"]))


def scaling_N(Ns, *, repeats, cache, ipopt=True) -> list:
    """Example 1 energy at each grid size in ``Ns``: PRONTO, and IPOPT on the same barrier problem."""
    from . import cases
    case = cases.CASES["example1-energy"]
    rows = []
    for N in Ns:
        mis, prob, g, opts, _, _ = case.problem(N)
        log(f"scaling N={N}: PRONTO")
        pr, _ = run_pronto_cached(cache, prob, g, opts, repeats)
        row = dict(N=N, **_pronto_row(pr))
        if ipopt:
            log(f"scaling N={N}: IPOPT barrier")
            row.update(_ipopt_row(mis, prob, g, pr, repeats))
        rows.append(row)
    return rows


def scaling_vehicles(Vs, *, N, repeats, cache, ipopt=True) -> list:
    """A row of ``V`` vehicles transiting in parallel (:func:`pronto_bench.cases.row_mission`)
    for each ``V`` in ``Vs``: PRONTO, and IPOPT on the same barrier problem.  PRONTO with the
    mission's pair culling (``tuning.cull_distance``: only neighbours 5 m apart are constraints)
    and, for ``V >= 3``, again with every pair constrained (``cull_distance = 0``): the
    ``all_pairs_*`` columns and the per-iteration ratio ``all_pairs_over_culled``."""
    import dataclasses

    from pronto_jax.missions import build

    from . import cases, peers
    rows = []
    for V in Vs:
        mis = cases.row_mission(V, N=N)
        prob, g, opts = build.build_problem(mis), build.guess(mis, mis.T), build.options(mis)
        log(f"scaling vehicles V={V} (N={N}): PRONTO")
        pr, _ = run_pronto_cached(cache, prob, g, opts, repeats)
        row = dict(V=V, N=N, n_states=prob.n_states, n_constraints=int(prob.check_shapes(prob.n_inputs)),
                   **_pronto_row(pr), min_constraint=json_float(peers.constraint_min(prob, pr.x, pr.u)))
        if V >= 3:
            every = mis.replace(tuning=dataclasses.replace(mis.tuning, cull_distance=0.0))
            pe = build.build_problem(every)
            log(f"scaling vehicles V={V} (N={N}): PRONTO, every pair a constraint")
            pa, _ = run_pronto_cached(cache, pe, g, opts, repeats)
            a = _pronto_row(pa)
            row.update(all_pairs_constraints=int(pe.check_shapes(pe.n_inputs)),
                       all_pairs_setup_s=a["pronto_setup_s"], all_pairs_warm_median_s=a["pronto_warm_median_s"],
                       all_pairs_warm_cpu_s=a["pronto_warm_cpu_s"],
                       all_pairs_iterations=a["pronto_iterations"],
                       all_pairs_per_iteration_s=a["pronto_per_iteration_s"],
                       all_pairs_rel_cost_diff=relative_diff(pr.cost, pa.cost),
                       all_pairs_over_culled=json_float(a["pronto_per_iteration_s"] / row["pronto_per_iteration_s"]))
        if ipopt:
            log(f"scaling vehicles V={V}: IPOPT barrier")
            row.update(_ipopt_row(mis, prob, g, pr, repeats))
        rows.append(row)
    return rows


def scaling_batch(Bs, *, N, repeats, cache) -> dict:
    """Example 1 energy solved for ``B`` final times at once (``jax.vmap`` of ``pj.solve``) for
    each ``B`` in ``Bs``, against one solve; where ``pj.solve_batch`` would chunk the batch,
    also ``pj.solve_batch`` itself."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import pronto_jax as pj
    from pronto_jax.diff import batch as batch_mod
    from pronto_jax.missions import build

    from . import cases
    case = cases.CASES["example1-energy"]
    mis, prob, g, opts, _, _ = case.problem(N)
    log(f"scaling batch: one solve at N={N} (reference)")
    one, _ = run_pronto_cached(cache, prob, g, opts, repeats)
    t_one = one.warm["median"]
    rows = []
    for B in Bs:
        Ts = jnp.asarray(cases.sweep_Ts(B))
        gx, gu = jax.vmap(lambda T: build.guess(mis, T))(Ts)
        log(f"scaling batch B={B}: compile + {repeats} warm")
        compiled, setup, _ = cache.batch(prob, Ts, gx, gu, opts)
        times, cpu, sols = time_calls(lambda: compiled(prob, Ts, gx, gu), repeats)
        st = stats(times, cpu)
        its = np.asarray(sols.iterations)
        row = dict(B=B, setup_s=json_float(setup), warm_median_s=json_float(st["median"]),
                   warm_min_s=json_float(st["min"]), warm_max_s=json_float(st["max"]),
                   warm_cpu_median_s=json_float(st["cpu_median"]), per_solve_s=json_float(st["median"] / B),
                   ratio_to_one=json_float(st["median"] / t_one),
                   cpu_ratio_to_one=json_float(st["cpu_median"] / one.warm["cpu_median"]),
                   iterations_max=int(its.max()), iterations_mean=float(its.mean()),
                   converged=int(np.sum(np.asarray(sols.converged))))
        c = batch_mod.chunk_size("auto", jax.devices())
        if c is not None and B > c:
            # what pj.solve_batch does by default on a CPU: vmap-ped chunks of c, one after another
            stacked = pj.stack_problems([prob.replace(T=float(T)) for T in np.asarray(Ts)])
            log(f"scaling batch B={B}: pj.solve_batch (chunks of {c}): compile + {repeats} warm")
            t0 = time.perf_counter()
            chunked = pj.solve_batch(stacked, (gx, gu), options=opts)
            jax.block_until_ready(chunked)
            first = time.perf_counter() - t0
            times_c, cpu_c, chunked = time_calls(lambda: pj.solve_batch(stacked, (gx, gu), options=opts), repeats)
            stc = stats(times_c, cpu_c)
            cost = np.asarray(sols.cost)
            same = float(np.max(np.abs(np.asarray(chunked.cost) - cost) / np.abs(cost)))
            row.update(chunk=c, chunked_first_call_s=json_float(first),
                       chunked_warm_median_s=json_float(stc["median"]),
                       chunked_ratio_to_one=json_float(stc["median"] / t_one),
                       chunked_cpu_ratio_to_one=json_float(stc["cpu_median"] / one.warm["cpu_median"]),
                       chunked_rel_cost_diff=json_float(same))
        rows.append(row)
    return dict(N=N, T_range=[float(cases.sweep_Ts(2)[0]), float(cases.sweep_Ts(2)[-1])],
                one_solve_warm_s=json_float(t_one), one_solve_cpu_s=json_float(one.warm["cpu_median"]),
                one_solve_iterations=one.iterations, rows=rows)
