"""pronto-bench case ``robust-ensemble``: a robust plan over a forecast ensemble against one member's solve.

The mission is ``missions/gyre_ensemble.toml`` (a Medusa across the double gyre, past the island
and a crossing vessel, an ensemble of 8 members).  Timed warm, in the same process and after both
programs are compiled:

- one member's solve: the same mission with the current of member 0 alone (the plain problem of
  one vehicle, the program a deterministic plan runs), from the mission's guess;
- the robust solve: the members as one batched program (the augmented state of
  :mod:`pronto_jax.missions.robust`), from the mean-field plan as :func:`~pronto_jax.missions.robust.solve_robust`
  starts it.

The target the issue sets: the robust solve in at most 4 times one member's wall time.  On a
CPU a batch costs at least the sum of its members (DESIGN.md, "Local optima": a ``vmap`` buys
no parallel speed-up there) and the augmented Riccati sweep is dense in ``n (M + 1)`` states,
so the ratio this machine measures is reported as it is.
"""
from __future__ import annotations

import os
import statistics
import time

import jax
import numpy as np

ROBUST_CASE = "robust-ensemble"
MISSION = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions",
                       "gyre_ensemble.toml")
TARGET_RATIO = 4.0


def measure(*, repeats: int = 3, log=print, mission_path: str = MISSION) -> dict:
    """Time one member's solve and the robust solve (warm); a dict for bench.json."""
    from pronto_jax.core.solver import solve
    from pronto_jax.missions import build, robust
    from pronto_jax.missions.file import load_mission

    mission = load_mission(mission_path)
    plain = mission.replace(ensemble=(), robust=None)
    M = len(mission.ensemble)
    log(f"{ROBUST_CASE}: {mission.name}, {M} members, N = {mission.N}")
    one = plain.replace(current=mission.ensemble[0])
    prob1 = build.build_problem(one)
    g1 = build.guess(one, one.T)
    opts1 = build.options(one)
    t0 = time.perf_counter()
    exe1 = jax.jit(lambda p, g: solve(p, g, options=opts1)).lower(prob1, g1).compile()
    c1 = time.perf_counter() - t0
    res = robust.solve_robust(mission)  # compiles the robust program (and the mean-field plan's)
    prob, guess = res.problem, res.guess
    exe, _ = robust._program(prob, guess, res.options)  # the program solve_robust compiled

    def timed(fn, *args):
        out = []
        for _ in range(repeats):
            t = time.perf_counter()
            r = fn(*args)
            jax.block_until_ready(r)
            out.append(time.perf_counter() - t)
        return statistics.median(out), r

    t_one, s1 = timed(exe1, prob1, g1)
    t_rob, sr = timed(exe, prob, guess)
    ratio = t_rob / t_one
    s = res.summary()
    log(f"{ROBUST_CASE}: one member {t_one:.3f} s ({int(s1.iterations)} it), robust {t_rob:.3f} s "
        f"({int(sr.iterations)} it, {sr.status_name}): {ratio:.1f}x")
    return dict(mission=mission.name, members=M, N=mission.N, mode=res.mode, one_member_s=t_one,
                one_member_iterations=int(s1.iterations), one_member_compile_s=c1, robust_s=t_rob,
                robust_iterations=int(sr.iterations), robust_status=sr.status_name,
                robust_compile_s=float(res.compile_seconds), ratio=ratio,
                per_iteration_ratio=(t_rob / max(int(sr.iterations), 1)) / (t_one / max(int(s1.iterations), 1)),
                valid=bool(res.valid), members_valid=s["members_valid"],
                mean_field_members_valid=s["mean_field"]["members_valid"],
                mean_energy_wh=s["mean_energy_wh"], mean_field_mean_energy_wh=s["mean_field"]["mean_energy_wh"],
                price_mean_energy_wh=s["price_mean_energy_wh"])


def target(r) -> dict:
    """The ``targets`` entry: the robust solve within 4x one member's (the issue's target)."""
    name = "robust_ensemble"
    what = f"robust plan over 8 ensemble members: warm solve <= {TARGET_RATIO:g}x one member's"
    if not r:
        return dict(name=name, target=what, measured=None, met=None, detail="not measured")
    return dict(name=name, target=what, measured=round(r["ratio"], 1), met=bool(r["ratio"] <= TARGET_RATIO),
                detail=f"{r['robust_s']:.2f} s ({r['robust_iterations']} iterations) against {r['one_member_s']:.2f} s "
                       f"({r['one_member_iterations']}); {r['per_iteration_ratio']:.0f}x per iteration")


def markdown(r) -> str:
    if not r:
        return ""
    return "\n".join([
        f"## Robust plan over a forecast ensemble ({r['mission']}, {r['members']} members, N = {r['N']})", "",
        "| solve | warm s | iterations | compile s |", "|---|---|---|---|",
        f"| one member (plain problem) | {r['one_member_s']:.3f} | {r['one_member_iterations']} | "
        f"{r['one_member_compile_s']:.1f} |",
        f"| robust, {r['mode']} ({r['members']} members batched) | {r['robust_s']:.3f} | {r['robust_iterations']} "
        f"| {r['robust_compile_s']:.1f} |", "",
        f"Ratio {r['ratio']:.1f}x (target <= {TARGET_RATIO:g}x); per iteration {r['per_iteration_ratio']:.1f}x.  "
        f"Members that hold: robust {r['members_valid']}/{r['members']}, mean-field plan "
        f"{r['mean_field_members_valid']}/{r['members']}; mean energy {r['mean_energy_wh']:.3f} Wh against "
        f"{r['mean_field_mean_energy_wh']:.3f} Wh (price {r['price_mean_energy_wh']:+.3f} Wh)."])
