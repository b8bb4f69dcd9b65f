"""pronto-bench: the re-planning loop three ways in one run, in lock step.

Example 2 planned for its current and flown in ``missions/example2_truth.toml`` (the half
current), horizon 100 steps over the remaining time, a re-plan every 0.5 s, the current learnt
as ``pronto-jax replan`` learns it, by

* **PRONTO RTI**: ``pronto-jax replan --rti`` (:mod:`pronto_jax.core.rti`: one projected Newton
  step, prepared before the state is measured, then fed back);
* **PRONTO re-plan**: ``pronto-jax replan`` (the bounded solve, at most 5 Newton iterations);
* **acados SQP-RTI** (:mod:`pronto_bench.acados_rti`: the same horizon, truth and period).

The three closed loops advance together (lock step): every period each flies its own plan to
the next re-plan time, then each re-plans, in an order that rotates from period to period, so
that the load of a shared machine falls on the three alike.  Each loop's flight, plans and
times are a :class:`pronto_jax.app.replan.ReplanResult` (``summary()``), the same numbers as
``pronto-jax replan`` reports.  Times: wall and process CPU of every re-plan; for the two
real-time iterations also their preparation and feedback phases (acados: its two ``solve()``
calls; the re-plan with the Python interface's per-stage ``set``/``get`` calls beside).  A
first lock-step run compiles (and builds acados' solver); the second is measured.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

LABELS = ("PRONTO RTI", "PRONTO re-plan", "acados SQP-RTI")


class _Flight:
    """One closed loop of :mod:`pronto_jax.app.replan`'s pieces, advanced period by period."""

    def __init__(self, kind, mission, truth, settings, log):
        from pronto_jax.app import replan as R
        from pronto_jax.missions import build

        self.R, self.kind, self.s = R, kind, settings
        self.loop = R._Loop(mission, truth, settings)
        self.V, self.T = self.loop.V, self.loop.T
        self.x0 = build.initial_state(mission)
        self.y = np.concatenate([self.x0, np.zeros(3 * self.V)])
        self.segments, self.rows = [], []
        self.acados = None
        rec0, self.first_result = self.loop.initial()
        self.first = rec0
        if kind == "acados":
            from . import acados_rti
            self.acados = acados_rti.AcadosRti(mission, settings.horizon)
            log(f"acados SQP-RTI: generated and built in {self.acados.setup_seconds:.1f} s")
            fp = self.acados.first_plan(*(np.asarray(a) for a in rec0.seed), self.T)
            log(f"acados' first plan: {fp['iterations']} real-time iterations at t = 0 "
                f"(converged: {fp['converged']}, status {fp['status']})")
            self.plan = self._acados_record(0.0, fp["x"], fp["u"], fp["status"], self.loop.bias)
        else:
            self.plan = rec0
        self.plans = [self.plan]

    def _acados_record(self, t, x, u, status, bias):
        import jax.numpy as jnp
        R, N, V, T = self.R, self.s.horizon, self.V, self.T
        return R.PlanRecord(t0=float(t), kind="acados-rti", t=t + (T - t) * np.linspace(0.0, 1.0, N + 1),
                            x=x.reshape(N + 1, V, R.NX).transpose(1, 0, 2), u=u.reshape(N, V, R.NU).transpose(1, 0, 2),
                            status="success" if status == 0 else f"acados status {status}", iterations=1,
                            seconds=0.0, cpu_seconds=0.0, accepted=True, known_obstacles=(),
                            current_bias=np.array(bias, float),
                            solution=(jnp.asarray(x), jnp.asarray(u), jnp.zeros((N, R.NU * V, R.NX * V))))

    def fly(self, t, t_next):
        V = self.V
        drift0 = self.y[-2 * V:].copy()
        self.bias_before = self.loop.bias.copy()
        seg, self.y = self.loop.fly(self.plan, self.y, t, t_next)
        self.segments += seg
        if self.s.learn_current:
            self.loop.bias = ((self.y[-2 * V:] - drift0) / (t_next - t)).reshape(V, 2)

    def replan(self, t):
        loop, V = self.loop, self.V
        xm = self.y[:V * self.R.NX]
        newly = loop.known(t) & ~loop.known(self.plans[-1].t0)
        if self.kind != "acados" and np.any(newly):
            rec = loop.fresh(t, xm, "fresh")
        elif self.kind == "rti":
            rec = loop.rti_feedback(t, xm, loop.rti_prepare(t, self.plan, self.bias_before))
            if not rec.accepted:
                self.plans.append(rec)
                rec = loop.warm(t, xm, self.plan)
        elif self.kind == "full":
            rec = loop.warm(t, xm, self.plan)
        else:
            r = self.acados.replan(t, xm, self.T, self.bias_before)
            rec = self._acados_record(t, r["x"], r["u"], r["status"], self.bias_before)
            rec.accepted = bool(np.all(np.isfinite(r["x"])) and np.all(np.isfinite(r["u"])) and r["status"] == 0)
            rec.seconds, rec.cpu_seconds = r["prepare_s"] + r["feedback_s"], r["cpu_s"]
            rec.prepare_seconds, rec.feedback_seconds = r["prepare_s"], r["feedback_s"]
            self.rows.append(r["loop_s"])
        self.plans.append(rec)
        if rec.accepted:
            self.plan = rec

    def finish(self, t):
        seg, self.y = self.loop.fly(self.plan, self.y, t, self.T)
        self.segments += seg
        R = self.R
        ol, _ = self.loop.fly(self.first, np.concatenate([self.x0, np.zeros(3 * self.V)]), 0.0, self.T)
        return R.ReplanResult(mission=self.loop.mission, truth=self.loop.truth, settings=self.s,
                              executed=R._join(self.segments, self.V), open_loop=R._join(ol, self.V),
                              plans=self.plans, planner_obstacles=self.loop.obstacles,
                              compile_seconds=self.loop.compile_seconds, wall_seconds=math.nan,
                              first_result=self.first_result)


def lockstep(mission, truth, *, kinds=("rti", "full", "acados"), horizon=100, period=0.5, max_iter=5,
             min_remaining=2.0, log=print):
    """The closed loops of ``kinds`` ("rti", "full", "acados") flown together (module notes);
    ``{kind: (ReplanResult, acados' loop seconds per re-plan or None)}``."""
    from pronto_jax.app import replan as R

    flights = {}
    for kind in kinds:
        s = R.ReplanSettings(period=period, horizon=horizon, max_iter=max_iter, min_remaining=min_remaining,
                             rti=kind == "rti")
        flights[kind] = _Flight(kind, mission, truth, s, log)
    T = float(mission.T)
    order = list(kinds)
    t, k = 0.0, 0
    while True:
        t_next = (k + 1) * period
        if T - t_next < min_remaining - 1e-9:
            break
        for kind in order:
            flights[kind].fly(t, t_next)
        t, k = t_next, k + 1
        for kind in order:
            flights[kind].replan(t)
        order = order[1:] + order[:1]
    return {kind: (f.finish(t), f.rows if kind == "acados" else None) for kind, f in flights.items()}


def truth_file() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions",
                        "example2_truth.toml")


def _numbers(res, loop_s=None):
    s = res.summary()
    re = [p for p in res.plans[1:] if p.kind != "fresh"]
    wall = np.array([p.seconds for p in re])
    cpu = np.array([p.cpu_seconds for p in re])
    out = dict(replans=s["replans"], rejected=s["rejected_replans"], median_s=float(np.median(wall)),
               p90_s=float(np.quantile(wall, 0.9)), worst_s=float(np.max(wall)),
               worst_over_median=float(np.max(wall) / np.median(wall)), rate_hz=float(1.0 / np.median(wall)),
               cpu_median_s=float(np.median(cpu)), cpu_worst_s=float(np.max(cpu)),
               reached=s["reached"], constraints_held=s["constraints_held"],
               terminal_position_error_m=s["terminal_position_error_m"],
               terminal_heading_error_deg=s["terminal_heading_error_deg"],
               min_obstacle_clearance_m=s["min_obstacle_clearance_m"], energy_wh=s["energy_wh"],
               statuses=s["replan_status"], wall_s=[float(v) for v in wall])
    phased = [p for p in re if p.prepare_seconds or p.feedback_seconds]
    if phased:
        pr, fb = np.array([p.prepare_seconds for p in phased]), np.array([p.feedback_seconds for p in phased])
        out.update(prepare_median_s=float(np.median(pr)), prepare_worst_s=float(pr.max()),
                   feedback_median_s=float(np.median(fb)), feedback_worst_s=float(fb.max()))
    if loop_s:
        out.update(interface_median_s=float(np.median(loop_s)), interface_worst_s=float(np.max(loop_s)))
    return out


def bench(out=None, *, horizon=100, period=0.5, max_iter=5, acados=True, crossing=True, log=print) -> dict:
    """Two lock-step runs (the first compiles), the second's numbers; ``out/replan_rti_vs_full.png``
    (:func:`pronto_jax.app.plot.replan_compare`) when ``out`` is given.  With ``crossing`` also the
    two-vehicle crossing whose obstacle appears at t = 20 s (``missions/crossing_two_vehicles*.toml``),
    PRONTO's two loops in lock step, one run (compiles excluded from the re-plan times), the re-plan
    made from scratch reported (``crossing``; figure ``replan_rti_vs_full_crossing.png``)."""
    from pronto_jax.app import examples, plot
    from pronto_jax.missions.file import load_mission

    from .acados_peer import unavailable

    mission = examples.example2()
    truth = load_mission(truth_file())
    why = unavailable() if acados else "not asked for (--no-acados)"
    kinds = ("rti", "full") + (("acados",) if why is None else ())
    kw = dict(kinds=kinds, horizon=horizon, period=period, max_iter=max_iter, log=log)
    log(f"replan loops ({', '.join(kinds)}): Example 2 in {truth.name}, horizon {horizon}, period {period} s "
        f"(compile run)")
    t0 = time.perf_counter()
    lockstep(mission, truth, **kw)
    first_s = time.perf_counter() - t0
    log("replan loops: measured run")
    runs = lockstep(mission, truth, **kw)
    names = dict(rti="PRONTO RTI", full="PRONTO re-plan", acados="acados SQP-RTI")
    r = dict(case=f"example2 in {truth.name}", horizon=horizon, period_s=period, max_iter=max_iter,
             first_run_s=first_s, acados_skipped=why,
             loops={names[k]: _numbers(res, rows) for k, (res, rows) in runs.items()})
    rti, ac = r["loops"]["PRONTO RTI"], r["loops"].get("acados SQP-RTI")
    if ac:
        r["rti_over_acados_median"] = rti["median_s"] / ac["median_s"]
    if out:
        os.makedirs(out, exist_ok=True)
        fig = plot.replan_compare({names[k]: res for k, (res, _) in runs.items()},
                                  title=f"Example 2 flown in {truth.name}: horizon {horizon}, a re-plan every {period:g} s")
        r["figure"] = plot.save_figure(fig, os.path.join(out, "replan_rti_vs_full.png"))
    for name, v in r["loops"].items():
        log(f"{name}: median {1e3 * v['median_s']:.2f} ms, worst {1e3 * v['worst_s']:.2f} ms "
            f"({v['worst_over_median']:.1f}x), {v['rate_hz']:.0f} re-plans/s; reached {v['reached']} "
            f"({v['terminal_position_error_m']:.3f} m), constraints held {v['constraints_held']}, "
            f"{v['energy_wh']:.4f} Wh")
    if crossing:
        root = os.path.dirname(truth_file())
        cm = load_mission(os.path.join(root, "crossing_two_vehicles.toml"))
        ct = load_mission(os.path.join(root, "crossing_two_vehicles_truth.toml"))
        log("replan loops (rti, full): the two-vehicle crossing, an obstacle appearing at t = 20 s")
        cruns = lockstep(cm, ct, kinds=("rti", "full"), horizon=horizon, period=period, max_iter=max_iter, log=log)
        c = {}
        for k, (res, _) in cruns.items():
            v = _numbers(res)
            s = res.summary()
            fresh = [p for p in res.plans if p.kind == "fresh"]
            v.update(fresh=[dict(t=p.t0, seconds=p.seconds, status=p.status, route=p.route) for p in fresh],
                     min_vehicle_separation_m=s["min_vehicle_separation_m"])
            c[names[k]] = v
        r["crossing"] = c
        if out:
            fig = plot.replan_compare({names[k]: res for k, (res, _) in cruns.items()},
                                      title="two vehicles crossing, an obstacle appearing at t = 20 s")
            r["figure_crossing"] = plot.save_figure(fig, os.path.join(out, "replan_rti_vs_full_crossing.png"))
        for name, v in c.items():
            fr = "; ".join(f"t = {f['t']:g} s: {1e3 * f['seconds']:.0f} ms, {f['status']}, {f['route']}" for f in v["fresh"])
            log(f"crossing, {name}: median {1e3 * v['median_s']:.2f} ms, worst {1e3 * v['worst_s']:.2f} ms; reached "
                f"{v['reached']} ({v['terminal_position_error_m']:.3f} m), constraints held {v['constraints_held']}; "
                f"from scratch: {fr}")
    return r


def target(r) -> dict:
    """RTI median re-plan at most acados SQP-RTI's (same run), >= 200 re-plans/s, worst <= 2x median."""
    name = "replan_rti"
    what = ("PRONTO RTI median re-plan <= acados SQP-RTI's median (same run), >= 200 re-plans/s, "
            "worst <= 2x median (Example 2, horizon 100)")
    if not r:
        return dict(name=name, target=what, measured=None, met=None, detail="not measured")
    rti, ac = r["loops"]["PRONTO RTI"], r["loops"].get("acados SQP-RTI")
    met = rti["rate_hz"] >= 200.0 and rti["worst_over_median"] <= 2.0 and bool(rti["reached"]) and bool(
        rti["constraints_held"])
    detail = (f"RTI median {1e3 * rti['median_s']:.2f} ms ({rti['rate_hz']:.0f}/s), worst "
              f"{1e3 * rti['worst_s']:.2f} ms ({rti['worst_over_median']:.1f}x); reached {rti['reached']}")
    if ac:
        met = met and rti["median_s"] <= ac["median_s"]
        detail += (f"; acados SQP-RTI median {1e3 * ac['median_s']:.2f} ms (solver calls; "
                   f"{1e3 * ac.get('interface_median_s', math.nan):.2f} ms with the Python interface)")
    else:
        detail += f"; acados not run ({r.get('acados_skipped')})"
    return dict(name=name, target=what, measured=rti["rate_hz"], met=bool(met), detail=detail)


def markdown(r) -> str:
    if not r:
        return ""
    lines = ["## Re-planning loop: PRONTO RTI, PRONTO re-plan, acados SQP-RTI", "",
             f"{r['case']}: horizon {r['horizon']} steps over the remaining time, a re-plan every "
             f"{r['period_s']:g} s, the three loops flown in lock step in one run (module "
             f"benchmarks/replan_rti.py).  Wall times of the re-plans (PRONTO: data to the compiled "
             f"programs and back; acados: its two solve() calls, the re-plan with the Python "
             f"interface's per-stage set/get in the last column).", "",
             "| loop | re-plans | median (ms) | p90 | worst | worst/median | re-plans/s | preparation | "
             "feedback | CPU median | reached (m) | constraints | energy (Wh) | with interface |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in r["loops"].items():
        def ms(key):
            return f"{1e3 * v[key]:.2f}" if v.get(key) is not None else ""
        lines.append(f"| {name} | {v['replans']} | {ms('median_s')} | {ms('p90_s')} | {ms('worst_s')} | "
                     f"{v['worst_over_median']:.1f} | {v['rate_hz']:.0f} | {ms('prepare_median_s')} | "
                     f"{ms('feedback_median_s')} | {ms('cpu_median_s')} | {v['reached']} "
                     f"({v['terminal_position_error_m']:.3f}) | {v['constraints_held']} | {v['energy_wh']:.4f} | "
                     f"{ms('interface_median_s')} |")
    if r.get("acados_skipped"):
        lines += ["", f"acados: {r['acados_skipped']}"]
    if r.get("crossing"):
        lines += ["", "Two vehicles crossing, an obstacle appearing at t = 20 s (PRONTO's loops in lock step; "
                  "warm re-plans' times, the re-plan from scratch apart):", "",
                  "| loop | re-plans | median (ms) | worst | reached (m) | constraints | closest (m) | "
                  "from scratch at t = 20 s |", "|---|---|---|---|---|---|---|---|"]
        for name, v in r["crossing"].items():
            fr = "; ".join(f"{1e3 * f['seconds']:.0f} ms, {f['status']}, {f['route']}" for f in v["fresh"])
            lines.append(f"| {name} | {v['replans']} | {1e3 * v['median_s']:.2f} | {1e3 * v['worst_s']:.2f} | "
                         f"{v['reached']} ({v['terminal_position_error_m']:.3f}) | {v['constraints_held']} | "
                         f"{v['min_vehicle_separation_m']:.2f} | {fr} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-acados", action="store_true")
    a = ap.parse_args()
    res = bench(a.out, acados=not a.no_acados)
    print(markdown(res))
    print(json.dumps(target(res), indent=1))
    if a.out:
        with open(os.path.join(a.out, "replan_rti.json"), "w") as fh:
            json.dump(res, fh, indent=1)
