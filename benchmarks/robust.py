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
no parallel speed-up there): the derivatives are taken block by block (the members as blocks, the
reference and the inputs their border, ``Problem.border``), but their work is still about M times
one member's with twice its directions, and the Riccati sweeps are dense in ``n (M + 1)`` states,
so the ratio this machine measures is reported as it is, with where an iteration's time goes
(:func:`iteration_profile`: each piece of an iteration jitted alone at the optimum, the robust
problem beside one member's).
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
    prof = {}
    try:
        prof = dict(robust=iteration_profile(prob, sr, res.options), one_member=iteration_profile(prob1, s1, opts1))
        log(f"{ROBUST_CASE}: an iteration's pieces, ms (robust / one member): " + ", ".join(
            f"{k} {prof['robust'][k]:.1f} / {prof['one_member'][k]:.2f}" for k in prof["robust"]))
    except Exception as err:  # the profile is an aside: never lose the measurement for it
        log(f"{ROBUST_CASE}: no iteration profile ({type(err).__name__}: {err})")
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
                price_mean_energy_wh=s["price_mean_energy_wh"], iteration_profile_ms=prof,
                robust_directions=_directions(sr), one_member_directions=_directions(s1))


def _directions(sol) -> dict:
    """How many iterations took each tier of the descent direction (Newton, regularised, ...)."""
    from pronto_jax.core.descent import DIRECTION_NAMES

    it = int(sol.iterations)
    d = np.asarray(sol.history.direction[:it])
    return {name: int(np.sum(d == k)) for k, name in enumerate(DIRECTION_NAMES)}


def iteration_profile(problem, sol, options, repeats: int = 5) -> dict:
    """Milliseconds (median of ``repeats``) of the pieces of one iteration at the solution ``sol``,
    each jitted alone: the step's Jacobians (``linearize``), its costate-weighted Hessian, the running
    cost's Hessian, the regulator sweep with the costate, one LQ (Riccati) sweep of the direction,
    and one projection with its cost (a line-search trial)."""
    import jax.numpy as jnp

    from pronto_jax.core import derivatives, regulator
    from pronto_jax.core.descent import lq_direction
    from pronto_jax.core.projection import project

    x, u = sol.x, sol.u
    n, m = x.shape[1], u.shape[1]
    k = int(jax.eval_shape(lambda: problem.constraints(x[0], u[0], 0.0, problem.params)).shape[0]) \
        if problem.constraints is not None else 0
    d = derivatives.discretization(problem, options.integrator, tuple(bool(b) for b in problem.hockey_mask(k)))
    eps, delta = options.schedules(k > 0)
    eps, delta = float(eps[-1]), float(delta[-1])
    Qr, Rr, P1 = (jnp.asarray(options.weight(w, sz)) for w, sz in (("Q_r", n), ("R_r", m), ("P_r1", n)))
    h = d.h

    def ms(fn, *args):
        f = jax.jit(fn)
        jax.block_until_ready(f(*args))
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            ts.append(time.perf_counter() - t)
        return 1e3 * statistics.median(ts)

    A, B, st = jax.jit(lambda x, u: derivatives.linearize(d, x, u))(x, u)
    g = jax.jit(lambda x, u: derivatives.gradients(d, x, u, eps, delta))(x, u)
    K, q = jax.jit(lambda A, B, g: regulator.regulator_and_costate(A, B, g.hlx, g.hlu, g.mx, h * Qr, h * Rr, P1))(A, B, g)
    W = jax.jit(lambda st, u, q: derivatives.weighted_hessian(d, st, u, q) + derivatives.running_hessian(d, x, u, eps, delta))(st, u, q)
    return dict(
        linearize=ms(lambda x, u: derivatives.linearize(d, x, u), x, u),
        weighted_hessian=ms(lambda st, u, q: derivatives.weighted_hessian(d, st, u, q), st, u, q),
        running_hessian=ms(lambda x, u: derivatives.running_hessian(d, x, u, eps, delta), x, u),
        regulator=ms(lambda A, B, g: regulator.regulator_and_costate(A, B, g.hlx, g.hlu, g.mx, h * Qr, h * Rr, P1), A, B, g),
        lq_sweep=ms(lambda A, B, W, g: lq_direction(A, B, W[:, :n, :n], W[:, :n, n:], W[:, n:, n:], g.hlx, g.hlu, g.mx, P1),
                    A, B, W, g),
        projection=ms(lambda x, u, K: d.cost(*project(d.step, problem.x0, x, u, K, d.t), eps, delta), x, u, K))


def target(r) -> dict:
    """The ``targets`` entry: the robust solve within 4x one member's (the issue's target)."""
    name = "robust_ensemble"
    what = f"robust plan over 8 ensemble members: warm solve <= {TARGET_RATIO:g}x one member's"
    if not r:
        return dict(name=name, target=what, measured=None, met=None, detail="not measured")
    return dict(name=name, target=what, measured=round(r["ratio"], 1), met=bool(r["ratio"] <= TARGET_RATIO),
                detail=f"{r['robust_s']:.2f} s ({r['robust_iterations']} iterations) against {r['one_member_s']:.2f} s "
                       f"({r['one_member_iterations']}); {r['per_iteration_ratio']:.0f}x per iteration; on a CPU a "
                       f"batch costs about the sum of its members")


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
        f"{r['mean_field_mean_energy_wh']:.3f} Wh (price {r['price_mean_energy_wh']:+.3f} Wh).  Directions: robust "
        f"{r.get('robust_directions')}, one member {r.get('one_member_directions')}."]
        + ([] if not r.get("iteration_profile_ms") else [
            "", "| piece of an iteration (jitted alone at the optimum) | robust ms | one member ms | ratio |",
            "|---|---|---|---|"] + [
            f"| {k} | {v:.1f} | {r['iteration_profile_ms']['one_member'][k]:.2f} | "
            f"{v / max(r['iteration_profile_ms']['one_member'][k], 1e-9):.0f}x |"
            for k, v in r["iteration_profile_ms"]["robust"].items()]))
