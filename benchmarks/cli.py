"""``pronto-bench``: PRONTO against CasADi + IPOPT and an optax first-order baseline on the
same discrete mission problems, with scaling studies and the issue's speed targets.

    pronto-bench                       # the full run (many minutes)
    pronto-bench --quick               # a smoke run (Example 1 energy, N = 250; CI)
    pronto-bench --case example1-energy --repeats 5 --no-scaling --out bench/

``--out DIR`` writes ``bench.md`` and ``bench.json``; the table is printed either way.

Timings: *setup* is the compile (PRONTO, optax: ``jit(...).lower().compile()``) or the
NLP and solver build (IPOPT); *warm* is calling the compiled solve again (PRONTO) or
``IpoptPeer.solve`` again from the same initial point (IPOPT), median over ``--repeats``
with min and max.  The persistent XLA compilation cache is off unless
``--persistent-cache``, so compile times are cold.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time

from . import startup
from .energy import bench_energy_case
from .mintime import bench_time_case
from .report import json_default, machine, markdown
from .scaling import DEFAULT_BATCHES, DEFAULT_NS, DEFAULT_VEHICLES, scaling_batch, scaling_N, scaling_vehicles
from .targets import targets
from .timing import BUDGET_S, ProntoCache, log


#: The ``--case`` of :mod:`pronto_bench.time_to_plan` (every scenario and mission file, from the shell).
TIME_TO_PLAN = "time-to-plan"
#: The ``--case`` of :mod:`pronto_bench.robust`: a robust plan over 8 ensemble members against one member's solve.
ROBUST_CASE = "robust-ensemble"


#: The energy cases with an acados peer (:mod:`pronto_bench.acados_peer`: no formation cost).
ACADOS_CASES = ("example1-energy", "example2-energy", "example3-energy")


def _ints(text):
    """A comma-separated list of integers (``--Ns 250,500``)."""
    return tuple(int(v) for v in text.split(",") if v.strip())


def parse_args(argv):
    """The command line of ``pronto-bench``."""
    from_cases = ("example1-energy", "example2-energy", "example3-energy", "example4-leg1-energy", "example1-time",
                  "example3-time", TIME_TO_PLAN, ROBUST_CASE)
    ap = argparse.ArgumentParser(prog="pronto-bench", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: Example 1 energy at N=250, PRONTO vs IPOPT barrier, 2 repeats, tiny scaling")
    ap.add_argument("--out", metavar="DIR", help="write DIR/bench.md and DIR/bench.json")
    ap.add_argument("--case", action="append", choices=from_cases, help="run only these cases (repeatable)")
    ap.add_argument("--repeats", type=int, default=None, help="warm solves per solver (default 3; quick 2)")
    ap.add_argument("--N", type=int, default=None, help="grid size for every energy case (default: the scenario's)")
    ap.add_argument("--no-hard", action="store_true", help="skip IPOPT (and fatrop) with hard constraints")
    ap.add_argument("--no-fatrop", action="store_true",
                    help="skip fatrop (CasADi's structure-exploiting solver) on Example 1 energy's hard problem")
    ap.add_argument("--no-acados", action="store_true",
                    help="skip acados (SQP, HPIPM; the wheel comma-deps-acados, extra 'peers') in the energy cases")
    ap.add_argument("--no-fatrop-jit", action="store_true",
                    help="fatrop's functions in CasADi's virtual machine instead of jit-compiled C")
    ap.add_argument("--first-order", choices=("lbfgs", "adam", "none"), default=None,
                    help="first-order baseline (default lbfgs; quick none)")
    ap.add_argument("--first-order-iters", type=int, default=1000, help="iteration budget of the baseline")
    ap.add_argument("--no-scaling", action="store_true", help="skip every scaling study")
    ap.add_argument("--Ns", type=_ints, default=None, help=f"N values (default {','.join(map(str, DEFAULT_NS))})")
    ap.add_argument("--vehicles", type=_ints, default=None,
                    help=f"numbers of vehicles (default {','.join(map(str, DEFAULT_VEHICLES))})")
    ap.add_argument("--vehicles-N", type=int, default=250, help="N of the vehicle scaling (default 250)")
    ap.add_argument("--batches", type=_ints, default=None,
                    help=f"batch sizes (default {','.join(map(str, DEFAULT_BATCHES))})")
    ap.add_argument("--batch-N", type=int, default=500, help="N of the batched T sweep (default 500)")
    ap.add_argument("--no-scaling-ipopt", action="store_true", help="PRONTO only in the scaling studies")
    ap.add_argument("--no-startup", action="store_true", help="skip the process start-up measurement")
    ap.add_argument("--no-search", action="store_true",
                    help="minimum-time cases: skip the searches over T (only the free-T solve and IPOPT)")
    ap.add_argument("--no-replan", action="store_true", help="skip the re-planning rate (benchmarks/replan.py)")
    ap.add_argument("--budget", type=float, default=120.0,
                    help="stop repeating a measurement after this many seconds of warm calls (default 120)")
    ap.add_argument("--no-profile", action="store_true",
                    help="skip timing the pieces of a PRONTO iteration (pronto_bench.profile)")
    ap.add_argument("--profile-N", type=int, default=500, help="N of the Example 1 profile (default 500)")
    ap.add_argument("--profile-vehicles", type=int, default=8,
                    help="also profile the row of this many vehicles at --vehicles-N (0: no; default 8)")
    ap.add_argument("--no-multistart", action="store_true",
                    help="skip the multi-start of 8 beside one solve (pronto_bench.multistart)")
    ap.add_argument("--against", metavar="REV", default=None,
                    help="also time this tree against git commit REV, side by side (fresh processes, alternated)")
    ap.add_argument("--against-rounds", type=int, default=2, metavar="K",
                    help="process pairs per side for --against (default 2)")
    ap.add_argument("--persistent-cache", action="store_true",
                    help="keep pronto_jax's persistent compilation cache on (compile times then not cold)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    """Run the parts the flags select, print the table, write ``--out``; 0 on success."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    if args.against:
        from . import against as against_mod
        try:
            if args.against_rounds < 1:
                raise ValueError(f"--against-rounds: expected an integer >= 1, got {args.against_rounds}")
            against_mod.check(args.against)
        except ValueError as err:
            print(f"pronto-bench: error: {err}", file=sys.stderr)
            return 2
    BUDGET_S[0] = float(args.budget)
    t_start = time.perf_counter()
    import jax
    import pronto_jax

    if not args.persistent_cache:
        os.environ["PRONTO_JAX_CACHE"] = "off"  # for this process and the ones it starts
        if jax.config.jax_compilation_cache_dir:  # a cache set up before main()
            jax.config.update("jax_compilation_cache_dir", None)
    pronto_jax.configure()
    from . import cases as cases_mod

    q = args.quick
    repeats = args.repeats if args.repeats is not None else (2 if q else 3)
    names = args.case or (["example1-energy"] if q else [*cases_mod.CASES, TIME_TO_PLAN])
    N_case = args.N if args.N is not None else (250 if q else None)
    first_order = args.first_order or ("none" if q else "lbfgs")
    hard = not args.no_hard and not q
    scaling = not args.no_scaling
    Ns = args.Ns or ((125, 250) if q else DEFAULT_NS)
    Vs = args.vehicles or ((1, 2) if q else DEFAULT_VEHICLES)
    V_N = 125 if q and args.vehicles_N == 250 else args.vehicles_N
    Bs = args.batches or ((2,) if q else DEFAULT_BATCHES)
    B_N = 250 if q and args.batch_N == 500 else args.batch_N
    do_startup = not args.no_startup and not q
    scaling_ipopt = not args.no_scaling_ipopt and not q

    res = dict(meta=dict(command="pronto-bench " + " ".join(shlex.quote(a) for a in argv), quick=q, repeats=repeats,
                         persistent_cache=bool(args.persistent_cache), machine=machine()),
               cases={}, scaling={}, targets=[])
    log(f"load: {res['meta']['machine']['uptime']}")
    cache = ProntoCache()
    errors = res["errors"] = []

    def guarded(label, fn):
        try:
            return fn()
        except Exception as err:  # one broken part must not lose the rest of a long run
            import traceback
            log(f"{label}: FAILED {err!r}")
            errors.append(dict(part=label, error=repr(err), traceback=traceback.format_exc()[-3000:]))
            return None

    if TIME_TO_PLAN in names:
        from . import time_to_plan as ttp_mod
        names = [n for n in names if n != TIME_TO_PLAN]
        res["time_to_plan"] = guarded(TIME_TO_PLAN, lambda: ttp_mod.measure(log=log))
    if ROBUST_CASE in names:
        from . import robust as robust_mod
        names = [n for n in names if n != ROBUST_CASE]
        res["robust"] = guarded(ROBUST_CASE, lambda: robust_mod.measure(repeats=repeats, log=log))
    for name in names:
        case = cases_mod.CASES[name]
        if isinstance(case, cases_mod.EnergyCase):
            r = guarded(name, lambda: bench_energy_case(
                case, N=N_case, repeats=repeats, cache=cache, hard=hard, first_order=first_order,
                first_order_iters=args.first_order_iters, coarse=not q,
                fatrop=not args.no_fatrop and name == "example1-energy", fatrop_jit=not args.no_fatrop_jit,
                acados=not args.no_acados and not q and name in ACADOS_CASES))
        else:
            r = guarded(name, lambda: bench_time_case(case, repeats=repeats, N=N_case, search=not args.no_search))
        if r is not None:
            res["cases"][name] = r
    if scaling:
        for key, fn in (("N", lambda: scaling_N(Ns, repeats=repeats, cache=cache, ipopt=scaling_ipopt)),
                        ("vehicles", lambda: scaling_vehicles(Vs, N=V_N, repeats=repeats, cache=cache,
                                                              ipopt=scaling_ipopt)),
                        ("batch", lambda: scaling_batch(Bs, N=B_N, repeats=repeats, cache=cache))):
            r = guarded(f"scaling {key}", fn)
            if r is not None:
                res["scaling"][key] = r
    if not args.no_profile and not q:
        from . import profile as profile_mod
        log(f"profile: the pieces of a PRONTO iteration (Example 1 energy, N={args.profile_N})")
        res["profile"] = [p for p in [guarded("profile", lambda: profile_mod.profile(args.profile_N, repeats=repeats))]
                          if p is not None]
        if args.profile_vehicles:
            log(f"profile: row of {args.profile_vehicles} vehicles, N={V_N}")
            p = guarded("profile vehicles", lambda: profile_mod.profile(V_N, repeats=repeats,
                                                                          vehicles=args.profile_vehicles))
            if p is not None:
                res["profile"].append(p)
    if not args.no_multistart and not q:
        from . import multistart as multistart_mod
        res["multistart"] = guarded("multistart", lambda: multistart_mod.bench_multistart(repeats=repeats, log=log))
    if do_startup:
        res["startup"] = guarded("startup", startup.measure)
    if not args.no_replan and not q:
        from . import replan as replan_mod
        res["replan"] = guarded("replan", lambda: replan_mod.bench_replan(args.out, log=log))
        from . import replan_rti as replan_rti_mod  # PRONTO RTI, the bounded re-plan and acados SQP-RTI
        res["replan_rti"] = guarded("replan_rti", lambda: replan_rti_mod.bench(args.out, acados=not args.no_acados,
                                                                               log=log))
    if args.against:
        res["against"] = guarded("against", lambda: against_mod.compare(
            args.against, rounds=args.against_rounds, repeats=max(repeats, 3), startup=do_startup, log=log))
    res["targets"] = targets(res)
    if "time_to_plan" in res:
        res["targets"].append(ttp_mod.target(res["time_to_plan"]))
    if "replan" in res:
        res["targets"].append(replan_mod.target(res["replan"]))
    if "replan_rti" in res:
        res["targets"].append(replan_rti_mod.target(res["replan_rti"]))
    if "robust" in res:
        res["targets"].append(robust_mod.target(res["robust"]))
    res["meta"]["total_seconds"] = time.perf_counter() - t_start
    res["meta"]["uptime_end"] = machine()["uptime"]
    md = markdown(res)
    from .acados_peer import markdown as acados_markdown  # here, not in report: acados_peer imports report
    ac = acados_markdown(res.get("cases") or {})
    if ac:
        md += "\n\n" + ac
    if res.get("time_to_plan"):
        md += "\n\n" + ttp_mod.markdown(res["time_to_plan"])
    if res.get("replan"):
        md += "\n\n" + replan_mod.markdown(res["replan"])
    if res.get("replan_rti"):
        md += "\n\n" + replan_rti_mod.markdown(res["replan_rti"])
    if res.get("robust"):
        md += "\n\n" + robust_mod.markdown(res["robust"])
    if res.get("against"):
        md += "\n\n" + against_mod.markdown(res["against"])
    print(md)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bench.json"), "w") as fh:
            json.dump(res, fh, indent=1, default=json_default)
        with open(os.path.join(args.out, "bench.md"), "w") as fh:
            fh.write(md + "\n")
        log(f"wrote {os.path.join(args.out, 'bench.md')} and bench.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
