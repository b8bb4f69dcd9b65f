"""Robust plans over a forecast ensemble: one reference whose closed-loop flight holds in every member.

A forecast ensemble is a set of equally likely currents (members, :mod:`pronto_jax.ocean.ensemble`);
a plan made on their mean and flown in one of them misses the goal or cuts into an obstacle.
A *robust plan* is one reference, as it is flown: the inputs ``U_k``, the reference states ``α_k``
and the feedback gains ``K(t)`` of the law

    u_i(t) = U_k + K(t) (α(t) − x_i(t))   on [t_k, t_{k+1})

and it is made against every member at once.  The members are stacked copies of the vehicle
that share the plan's inputs and gains, an augmented state (DESIGN.md, "Uncertain currents"):

    Z = (α, x_1, …, x_M[, e_1, …, e_M]),   α̇ = f(α, U, t; mean current),
    ẋ_i = f(x_i, U + K(t) (α − x_i), t; member i),   ė_i = l(x_i, u_i, t)   ("worst" only)

one :class:`~pronto_jax.core.problem.Problem` of ``n (M + 1)`` states and the plan's ``m``
inputs, solved by the same PRONTO loop (one compiled program; the members' currents are one
stacked pytree evaluated with one ``vmap``).  Its structure is declared (:func:`member_structure`):
member i's rows depend on its own states, the reference's and the inputs, the reference's on its own
and the inputs, and so do the running cost's and the constraints' terms: the members are separable
blocks with the reference and the inputs as their border (``Problem.border``), so the derivatives
take ``2n + m`` coloured directions, block by block, instead of ``n (M + 1) + m`` dense ones.  Within a Runge-Kutta step the members feel the
feedback on the stage values of α and x_i, i.e. continuous feedback on the reference's own
zero-order-hold motion, which is what :func:`fly` integrates (α the cubic Hermite curve of the
grid states, as :func:`pronto_jax.core.verify.resimulate` does with ``reference="hermite"``).

Why stacked copies and not a scenario tree: the members are not revealed along the way (the
vehicle does not learn which member is true and re-plan: that is :mod:`pronto_jax.app.replan`'s
job), so every member flies the same law from the same start and there is no branching to
represent; the tree would be M parallel branches, which is this augmented state.

Objective: ``robust = "mean"``: the mean over members of the mission's cost
``Σ_k h l(x_i, u_i) + m(x_i(T))``; ``"worst"``: a smooth maximum of the members' costs,
``τ log((1/M) Σ_i exp(J_i / τ))`` (between the mean and the maximum, within ``τ log M`` of the
maximum), the J_i carried as the extra states e_i.  Both add the terminal cost of the
reference α (the plan ends at the goal in the mean current too).  Constraints: the mission's
(propeller limits on each member's own commanded input, obstacles, land, separation) for the
reference and every member, and every member's final pose within the goal tolerance (terminal
constraints, :data:`TOLERANCE_MARGIN` inside the tolerances, and each member's commanded propeller
speeds :data:`RPS_MARGIN` inside their limits: margins for the continuous flight between grid
times).  The solve stops at a decrement of :data:`TOL` relative (see there); the flights decide.

The gains ``K`` are the regulator of the plan made on the ensemble mean (the law that plan is
flown with, :class:`~pronto_jax.core.solution.Solution`'s ``K``), linear in t between grid
times, and held in the robust solve: data, like the members' currents.  The mean-field plan,
flown in each member under its own law, is the comparison :func:`solve_robust` reports.

The way round: the robust solve is a local (Newton) method and keeps the route class of its start.
It starts from the mean-field plan of the class whose flights cost the members least
(:func:`route_classes`: the default guess's side of any land its straight routes cross and the other
side, each solved from its own guess; without land, the plan ``pronto-jax solve`` makes).  On
missions/gyre_ensemble.toml the default guess's plan passes west of the island and ahead of the crossing
vessel (19.7 Wh on the members' mean); its robust plan had to pass north of the vessel and came
back to the goal in an S-turn (31.5 Wh).  East of the island (12.9 Wh on the mean-field plan) the
robust plan costs 17.7 Wh and arrives heading north without a detour.

A mission without an ensemble never reaches this module: its program is the one it was.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem
from pronto_jax.vehicles import medusa
from pronto_jax.missions import build, multistart, plan, programs, result
from pronto_jax.missions.plan import HEADING_TOL_DEG, POSITION_TOL_M
from pronto_jax.missions.spec import ROBUST_MODES, Mission

NX, NU = build.NX, build.NU
#: Metres and degrees inside the goal tolerance that the members' terminal constraints keep.
TOLERANCE_MARGIN = (0.15, 3.0)
#: rps inside the propeller limits that every member's commanded input keeps in the robust plan (at
#: the grid times; the continuous law between them overshoots by up to about 1.7 rps on
#: missions/gyre_ensemble.toml).
RPS_MARGIN = 2.0
#: The robust solve's tolerance on the Newton decrement, relative to max(1, |J|): the one the
#: missions use for their intermediate barrier stages (``Options.stage_tol``).  Below it the
#: augmented problem's steps crawl: regularised Newton steps (the Quu of the augmented sweep are
#: indefinite) that take on missions/gyre_ensemble.toml 70 more iterations for 2 % of the cost
#: without reaching the missions' 1e-9.  The flights in the members, not the decrement, decide
#: whether the plan is valid.
TOL = 1e-4
#: The robust solve's tolerance on the decrement at the barrier stages before the last (relative,
#: ``Options.stage_tol``; the missions' 1e-4).  An intermediate stage only has to bring the plan near
#: its barrier's optimum: on missions/gyre_ensemble.toml (22:44-22:54, load 5-8) the ε = 0.1 stage took
#: 41-53 regularised Newton steps to 1e-4 and the robust plan then cost the members 17.61-17.98 Wh in
#: 72-87 iterations; with 1e-2 it takes 7-20 and the plan costs 17.32-17.33 Wh in 72-76 iterations
#: (8 / 8 members hold in all).
STAGE_TOL = 1e-2
#: The smooth worst's temperature τ, as a fraction of the members' mean cost on the mean-field plan.
DEFAULT_TEMPERATURE = 0.02
#: The robust solve's last barrier weight ε (the missions' default ends at 1e-3).  Below it the
#: augmented problem's Newton steps crawl (regularised Newton steps, Quu indefinite: on
#: missions/gyre_ensemble.toml 220 iterations at ε = 1e-3 took the cost from 118 to 107.5 without
#: converging, while ε = 1e-2 converged in about 20), and the larger barrier keeps every member
#: further inside its constraints, which its continuous flight between grid times needs.
EPS_END = 1e-2
#: The barrier stage the robust solve starts at (the first: from the second, ε = 0.1, the plan of
#: missions/gyre_ensemble.toml took the same way round and did not converge in 150 iterations).
FIRST_STAGE = 0


def gain_at(t, p):
    """The plan's feedback gain ``K(t) (m, n)``: linear in t between the grid gains ``p["gain"] (N+1, m, n)``."""
    G = p["gain"]
    N = G.shape[0] - 1
    s = t / p["gain_h"]
    k = jnp.clip(jnp.floor(s), 0, N - 1)
    w = jnp.clip(s - k, 0.0, 1.0)
    k = k.astype(jnp.int32)
    return (1.0 - w) * G[k] + w * G[k + 1]


@functools.lru_cache(maxsize=None)
def robust_functions(structure: build.Structure, M: int, mode: str):
    """``(f, l, m, c, g, hockey)`` of the ensemble problem of a mission structure with ``M`` members.

    State ``Z = (x_ref (n), x_1 … x_M (n each)[, e_1 … e_M])``, input ``U`` (the plan's inputs,
    shared).  The reference flies the ensemble mean current under ``U``; member i flies its
    own current under the plan's feedback law ``U_i = U + K(t) (x_ref − x_i)``."""
    f, l, m, c, hockey = build.functions(structure)
    V = structure.n_vehicles
    n, mu = NX * V, NU * V
    g = build.terminal_constraints(V)
    worst = mode == "worst"

    def split(Z):
        return Z[:n], Z[n:n * (M + 1)].reshape(M, n)

    def inputs(xr, xs, U, t, p):
        K = gain_at(t, p)
        return U[None, :] + (xr[None, :] - xs) @ K.T  # (M, mu)

    def with_current(p, cur):
        q = dict(p)
        q["current"] = cur
        return q

    def F(Z, U, t, p):
        xr, xs = split(Z)
        Us = inputs(xr, xs, U, t, p)
        dr = f(xr, U, t, p)
        dm = jax.vmap(lambda x, u, cur: f(x, u, t, with_current(p, cur)))(xs, Us, p["members"])
        parts = [dr, dm.reshape(-1)]
        if worst:
            parts.append(jax.vmap(lambda x, u: l(x, u, t, p))(xs, Us))
        return jnp.concatenate(parts)

    def L(Z, U, t, p):
        if worst:
            return jnp.zeros(())
        xr, xs = split(Z)
        Us = inputs(xr, xs, U, t, p)
        return jnp.mean(jax.vmap(lambda x, u: l(x, u, t, p))(xs, Us))

    def Mterm(Z, p):
        xr, xs = split(Z)
        mi = jax.vmap(lambda x: m(x, p))(xs)
        if worst:
            tau = p["temperature"]
            ji = (Z[n * (M + 1):] + mi) / tau
            top = jnp.max(ji)
            smooth = tau * (top + jnp.log(jnp.mean(jnp.exp(ji - top))))
        else:
            smooth = jnp.mean(mi)
        return smooth + m(xr, p)

    def C(Z, U, t, p):
        xr, xs = split(Z)
        Us = inputs(xr, xs, U, t, p)
        pc = dict(p, vehicles=p["member_vehicles"])  # the propeller limits less RPS_MARGIN
        cm = jax.vmap(lambda x, u, cur: c(x, u, t, with_current(pc, cur)))(xs, Us, p["members"])
        return jnp.concatenate([c(xr, U, t, p), cm.reshape(-1)])

    def G(Z, p):
        xr, xs = split(Z)
        return jnp.concatenate([g(xr, p), jax.vmap(lambda x: g(x, p))(xs).reshape(-1)])

    try:  # stable names for the executable cache (as build.functions names the mission's)
        from pronto_jax.runtime import exec_cache

        tag = f"pronto_jax.missions.robust.robust_functions[{exec_cache.describe(structure)},{M},{mode}]"
        for fn, name in ((F, "f"), (L, "l"), (Mterm, "m"), (C, "c"), (G, "g")):
            fn.__pronto_key__ = f"{tag}.{name}"
    except Exception:  # exec_cache.Uncacheable (a user's own current): compiled in every process
        pass
    return F, L, Mterm, C, G, tuple(hockey) * (M + 1)


def member_structure(n: int, M: int, mode: str, m: int) -> dict:
    """``Problem``'s ``separable`` and ``border`` of the augmented state: member i's rows (its ``n``
    states, and its cost state ``e_i`` in "worst") depend on its own states, the reference's and
    the plan's inputs; the reference's rows on its own and the inputs (an arrow: the reference and
    the inputs are the border).  Its derivatives then take ``2n + m (+1)`` coloured directions
    instead of ``n (M + 1) + m``, and run block by block (``core.discretize.BorderLayout``)."""
    worst = mode == "worst"
    blocks = tuple((tuple(range(n * (i + 1), n * (i + 2))) + ((n * (M + 1) + i,) if worst else ()), ())
                   for i in range(M))
    return dict(separable=blocks, border=(tuple(range(n)), tuple(range(m))))


def stack_members(currents):
    """The members' current params stacked along a leading axis (one pytree)."""
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *[c.params for c in currents])


def robust_problem(mission, members, ref_x, ref_u, gains, *, mode="mean", temperature=1.0,
                   tol_margin=TOLERANCE_MARGIN):
    """The ensemble problem of ``mission`` (its ``current`` the ensemble mean) for the member
    currents ``members`` and the feedback gains ``gains (N, m, n)`` (held: data), and its guess
    (the reference ``ref_x (N+1, n)``, ``ref_u (N, m)`` for α and every member).  ``temperature``:
    τ of the smooth worst (in the cost's units, kJ for the energy)."""
    if mode not in ROBUST_MODES:
        raise ValueError(f"robust: expected one of {ROBUST_MODES}, got {mode!r}")
    M = len(members)
    st = build.structure_of(mission)
    F, L, Mt, C, G, hockey = robust_functions(st, M, mode)
    base = build.build_problem(mission)
    p = dict(base.params)
    p["members"] = stack_members(members)
    K = jnp.asarray(gains)
    p["gain"] = jnp.concatenate([K, K[-1:]], axis=0)
    p["gain_h"] = jnp.asarray(float(mission.T) / mission.N)
    vp = p["vehicles"]
    p["member_vehicles"] = dataclasses.replace(vp, n_min=vp.n_min + RPS_MARGIN, n_max=vp.n_max - RPS_MARGIN)
    p["tol_pos"] = jnp.asarray(POSITION_TOL_M - tol_margin[0])
    p["tol_head"] = jnp.asarray(math.radians(HEADING_TOL_DEG - tol_margin[1]))
    if mode == "worst":
        p["temperature"] = jnp.asarray(float(temperature))
    x0 = np.tile(np.asarray(base.x0), M + 1)
    if mode == "worst":
        x0 = np.concatenate([x0, np.zeros(M)])
    prob = Problem(F, L, Mt, x0, base.T, base.N, p, constraints=C, n_inputs=base.n_inputs,
                   hockey_stick=hockey, terminal_constraints=G, **member_structure(NX * mission.n_vehicles, M, mode,
                                                                                   base.n_inputs))
    gx = np.tile(np.asarray(ref_x), (1, M + 1))
    if mode == "worst":
        gx = np.concatenate([gx, np.zeros((gx.shape[0], M))], axis=1)
    return prob, (jnp.asarray(gx), jnp.asarray(ref_u))


def robust_options(mission, M, mode, **kw):
    """The mission's solver options for the augmented state (its regulator weights on every copy),
    the barrier continuation stopped at ε = :data:`EPS_END` (with as many stages as the mission's
    schedule takes to get there) unless ``kw`` says otherwise."""
    tun = mission.tuning
    V = mission.n_vehicles
    q = tuple(float(v) for v in tun.Q_r) * (V * (M + 1)) + ((1.0,) * M if mode == "worst" else ())
    eps_end = max(float(tun.eps_end), EPS_END)
    ratio = math.log(tun.eps_start / tun.eps_end) / max(tun.barrier_stages - 1, 1)  # log-step per stage
    stages = max(2, 1 + int(round(math.log(tun.eps_start / eps_end) / ratio))) if ratio > 0 else tun.barrier_stages
    S = max(tun.barrier_stages - 1, 1)  # δ where the mission's own schedule has it at that stage
    delta_end = tun.delta_start * (tun.delta_end / tun.delta_start) ** (min(stages - 1, S) / S)
    opts = dict(Q_r=q, R_r=tun.R_r, P_r1=q, eps_start=tun.eps_start, eps_end=eps_end, delta_start=tun.delta_start,
                delta_end=delta_end, barrier_stages=stages, max_iter=tun.max_iter, tol=max(TOL, 1e-9),
                stage_tol=STAGE_TOL, first_stage=min(FIRST_STAGE, stages - 1))
    opts.update(kw)
    return Options(**opts)


# -- flights --------------------------------------------------------------------------------------
def _hermite(s, h, x0, x1, f0, f1):
    """The cubic Hermite interpolant on one interval at ``s = (t − t_k) / h`` (end values, end slopes)."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * x0 + (s3 - 2 * s2 + s) * h * f0
            + (-2 * s3 + 3 * s2) * x1 + (s3 - s2) * h * f1)


def _fly_one(f, p, cur, T, xr, U, G, lo, hi, samples):
    """Fly one member ``cur`` under the plan's law ``u = sat(U_k + K(t) (α(t) − x))`` from ``xr[0]``:
    α the cubic Hermite curve of the reference states ``xr (N+1, n)`` (end slopes the mean-field
    dynamics under ``U_k``), ``K(t)`` linear between the grid gains; adaptive Tsit5 stopping at the grid."""
    import diffrax

    N = U.shape[0]
    n = xr.shape[1]
    h = T / N
    tg = jnp.linspace(0.0, 1.0, N + 1) * T
    pm = dict(p)
    pm["current"] = cur
    f0 = jax.vmap(f, (0, 0, 0, None))(xr[:-1], U, tg[:-1], p)
    f1 = jax.vmap(f, (0, 0, 0, None))(xr[1:], U, tg[1:], p)
    gp = dict(gain=G, gain_h=h)

    def law(k, t, x):
        a = _hermite((t - tg[k]) / h, h, xr[k], xr[k + 1], f0[k], f1[k])
        return U[k] + gain_at(t, gp) @ (a - x)

    V = n // NX

    def field(t, y, args):
        k = jnp.clip(jnp.searchsorted(tg, t, side="left") - 1, 0, N - 1)
        x = y[:n]
        u = jnp.clip(law(k, t, x), lo, hi)
        power = jnp.sum(jax.vmap(medusa.power)(u.reshape(V, NU), p["vehicles"]))
        return jnp.concatenate([f(x, u, t, pm), (power / 3600.0)[None]])

    ts = jnp.linspace(0.0, 1.0, N * samples + 1) * T
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-8, atol=1e-8), jump_ts=tg[1:-1])
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), diffrax.Tsit5(), t0=0.0, t1=T, dt0=h / samples,
                              y0=jnp.concatenate([xr[0], jnp.zeros(1)]), saveat=diffrax.SaveAt(ts=ts),
                              stepsize_controller=ctrl, max_steps=16 * N * samples + 4096, throw=False)
    ys = sol.ys
    ks = jnp.clip(jnp.searchsorted(tg, ts, side="right") - 1, 0, N - 1)
    u_cmd = jax.vmap(law)(ks, ts, ys[:, :n])
    ok = (sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(ys))
    return ts, ys[:, :n], u_cmd, ys[-1, -1], ok


@functools.partial(jax.jit, static_argnames=("f", "samples"))
def _fly_members(f, p, members, T, xr, U, G, lo, hi, *, samples):
    return jax.vmap(lambda cur: _fly_one(f, p, cur, T, xr, U, G, lo, hi, samples))(members)


def fly(mission, members, xr, U, gains, *, samples=4):
    """Fly the plan (reference states ``xr (N+1, n)``, inputs ``U (N, m)``, gains ``(N, m, n)``) in every
    member current of ``members``; a dict of host arrays (``x (M, S, n)``, commanded ``u (M, S, m)``)."""
    st = build.structure_of(mission)
    f = build.functions(st)[0]
    base = build.build_problem(mission)
    p = base.params
    vp = p["vehicles"]
    lo, hi = jnp.repeat(vp.n_min, NU), jnp.repeat(vp.n_max, NU)
    K = jnp.asarray(gains)
    G = jnp.concatenate([K, K[-1:]], axis=0)
    ts, xs, us, e, ok = _fly_members(f, p, stack_members(members), base.T, jnp.asarray(xr), jnp.asarray(U), G,
                                     lo, hi, samples=samples)
    return dict(t=np.asarray(ts[0]), x=np.asarray(xs), u=np.asarray(us), energy_wh=np.asarray(e), ok=np.asarray(ok))


#: rps by which a commanded propeller speed may pass its limits in a flight and still count as held
#: (the plan holds them at the grid times; between them the continuous law may overshoot a little,
#: and the flight saturates the command at the limits, as the thrusters do).
RPS_TOL = 0.5


def member_outcomes(mission, flight):
    """Per member of a flight (:func:`fly`): energy (Wh), terminal position (m) and heading (deg)
    errors, the smallest obstacle clearance beyond the safety circle and land clearance beyond
    land_safety (m, true distances, no plan margin), the vehicles' separation beyond D_v, the
    commanded propeller speeds' range, and ``valid``: the flight finished, within the goal
    tolerances, every clearance >= 0 and the propeller limits held (within :data:`RPS_TOL`)."""
    V = mission.n_vehicles
    base = build.build_problem(mission)
    p = base.params
    st = build.structure_of(mission)
    t = flight["t"]
    goal = np.array([v.goal for v in mission.vehicles])
    lo = np.repeat([v.params.n_min for v in mission.vehicles], NU)
    hi = np.repeat([v.params.n_max for v in mission.vehicles], NU)
    out = []
    for i in range(flight["x"].shape[0]):
        x = flight["x"][i].reshape(-1, V, NX)
        pos = x[..., :2]
        err = np.hypot(*(x[-1, :, :2] - goal[:, :2]).T)
        d = x[-1, :, medusa.IPSI] - goal[:, 2]
        head = np.abs(np.rad2deg(np.arctan2(np.sin(d), np.cos(d))))
        clear = None
        if mission.obstacles:
            clear = math.inf
            for o in mission.obstacles:
                c = o.position(t)
                dd = np.hypot(pos[..., 0] - c[:, None, 0], pos[..., 1] - c[:, None, 1]) - o.clearance_radius
                clear = min(clear, float(dd.min()))
        land = None
        field = mission.current.field
        if field is not None and field.has_land:
            from pronto_jax.ocean.fields import land_distance
            land = float(np.min(np.asarray(land_distance(pos[..., 0], pos[..., 1], p["current"])))) - mission.land_safety
        sep = None
        if V > 1 and mission.vehicle_distance is not None:
            sep = min(float(np.min(np.hypot(*(pos[:, a] - pos[:, b]).T))) for a, b in build.pairs(V)) \
                - mission.vehicle_distance
        rps = flight["u"][i]  # the commanded (unsaturated) propeller speeds
        props = bool(np.all(rps >= lo - RPS_TOL) and np.all(rps <= hi + RPS_TOL))
        valid = bool(flight["ok"][i] and np.all(err <= POSITION_TOL_M) and np.all(head <= HEADING_TOL_DEG)
                     and (clear is None or clear >= 0) and (land is None or land >= 0) and (sep is None or sep >= 0)
                     and props)
        out.append(dict(member=i, energy_wh=float(flight["energy_wh"][i]), terminal_position_error_m=float(err.max()),
                        terminal_heading_error_deg=float(head.max()), min_obstacle_clearance_m=clear,
                        min_land_clearance_m=land, min_vehicle_separation_margin_m=sep,
                        rps_min=float(rps.min()), rps_max=float(rps.max()), propeller_limits_held=props,
                        valid=valid))
    return out


# -- energy of the members on the grid (differentiable) ----------------------------------------------
def member_energy_wh(problem, x, u):
    """Each member's energy ``(M,)`` Wh on the grid of a robust plan ``x (N+1, n_aug)``, ``u (N, m)``:
    ``Σ_k h P(U_i,k) / 3600`` with ``U_i,k = u_k + K(t_k) (x_ref,k − x_i,k)`` (pure JAX)."""
    p = problem.params
    n = p["gain"].shape[2]
    M = jax.tree.leaves(p["members"])[0].shape[0]
    N = u.shape[0]
    h = problem.T / N
    tk = jnp.arange(N) * h
    xr = x[:-1, :n]
    xs = x[:-1, n:n * (M + 1)].reshape(N, M, n)
    K = jax.vmap(lambda t: gain_at(t, p))(tk)  # (N, m, n)
    U = u[:, None, :] + jnp.einsum("kmn,kin->kim", K, xr[:, None, :] - xs)  # (N, M, m)
    V = n // NX
    P = jax.vmap(jax.vmap(lambda uu: jnp.sum(jax.vmap(medusa.power)(uu.reshape(V, NU), p["vehicles"]))))(U)
    return h * jnp.sum(P, axis=0) / 3600.0


# -- the robust plan -------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("options",))
def _robust_program(problem, guess, *, options):
    """The robust solve (one PRONTO loop on the augmented state)."""
    from pronto_jax.core.solver import solve

    return solve(problem, guess, options=options)


def _program(problem, guess, options):
    """The compiled robust solve for these shapes, from this process, the executable cache on disk
    (:mod:`pronto_jax.runtime.exec_cache`) or compiled now; ``(executable, seconds spent)``."""
    from pronto_jax.runtime import exec_cache

    return exec_cache.compiled(_robust_program, (problem, guess), dict(options=options))


def _outcome_summary(outs):
    clear = [o["min_obstacle_clearance_m"] for o in outs if o["min_obstacle_clearance_m"] is not None]
    land = [o["min_land_clearance_m"] for o in outs if o["min_land_clearance_m"] is not None]
    return dict(members=outs, mean_energy_wh=float(np.mean([o["energy_wh"] for o in outs])),
                worst_energy_wh=float(np.max([o["energy_wh"] for o in outs])),
                worst_terminal_position_error_m=float(np.max([o["terminal_position_error_m"] for o in outs])),
                worst_terminal_heading_error_deg=float(np.max([o["terminal_heading_error_deg"] for o in outs])),
                worst_min_obstacle_clearance_m=float(np.min(clear)) if clear else None,
                worst_min_land_clearance_m=float(np.min(land)) if land else None,
                members_valid=int(sum(o["valid"] for o in outs)))


@dataclasses.dataclass
class RobustResult:
    """A robust plan over a forecast ensemble, and the plan made on the ensemble mean beside it.

    ``reference``: the robust plan as flown in the ensemble mean (a verified
    :class:`~pronto_jax.missions.result.MissionResult`: its states are the plan's reference ``α``,
    its inputs ``U``); ``gains (N, m, n)`` the feedback law's gains (the mean-field plan's
    regulator, held in the robust solve); ``mean_field``: the plan made on the ensemble mean;
    ``flights`` / ``outcomes``: ``{"robust": …, "mean_field": …}`` the closed-loop flights of
    each plan in every member (``t (S,)``, ``x (M, S, n)``, commanded ``u (M, S, m)``,
    ``energy_wh (M,)``) and their per-member outcomes; ``solution``: the robust solve (the
    augmented state)."""

    mission: object
    mode: str
    reference: object
    mean_field: object
    gains: np.ndarray
    solution: object
    flights: dict
    outcomes: dict
    compile_seconds: float
    solve_seconds: float
    mean_field_seconds: float
    problem: object = dataclasses.field(default=None, repr=False)  # the robust Problem (augmented state)
    guess: object = dataclasses.field(default=None, repr=False)  # its guess (the mean-field plan)
    options: object = dataclasses.field(default=None, repr=False)  # its Options
    classes: list = dataclasses.field(default_factory=list)  # the route classes planned on the mean (route_classes)

    @property
    def status(self) -> str:
        return self.solution.status_name

    @property
    def valid(self) -> bool:
        """Converged, and every member's flight holds every constraint and reaches the goal."""
        return bool(self.solution.converged) and all(o["valid"] for o in self.outcomes["robust"])

    @property
    def message(self) -> str:
        if not bool(self.solution.converged):
            return f"not valid: the robust solve did not converge ({self.status})"
        bad = [o["member"] for o in self.outcomes["robust"] if not o["valid"]]
        if bad:
            return f"not valid: the plan fails in member(s) {', '.join(map(str, bad))}"
        return f"valid in all {len(self.outcomes['robust'])} members"

    def summary(self) -> dict:
        s = dict(self.reference.summary())
        rob = _outcome_summary(self.outcomes["robust"])
        mf = _outcome_summary(self.outcomes["mean_field"])
        s.update(rob)
        s.update(robust=self.mode, n_members=len(rob["members"]), valid=self.valid, message=self.message,
                 status=self.status, converged=bool(self.solution.converged),
                 iterations=int(self.solution.iterations), compile_seconds=float(self.compile_seconds),
                 solve_seconds=float(self.solve_seconds), mean_field_solve_seconds=float(self.mean_field_seconds),
                 reference_energy_wh=float(self.reference.total_energy_wh),
                 mean_field=dict(mf, plan_energy_wh=float(self.mean_field.total_energy_wh),
                                 valid_in_every_member=mf["members_valid"] == len(mf["members"])),
                 price_mean_energy_wh=rob["mean_energy_wh"] - mf["mean_energy_wh"], route_classes=self.classes)
        return s


# -- the route classes the robust plan chooses from ---------------------------------------------------
#: At most this many classes (ways round the land the straight routes cross) are planned on the
#: ensemble mean and flown in the members to choose the robust solve's start.
MAX_CLASSES = 4


def route_classes(mission: Mission):
    """The guesses' bumps of the classes the robust plan chooses from: ``[(words, bumps)]``, the
    default guess's first (``bumps`` None), then every vehicle whose straight route crosses land
    taken round its other side (and the combinations, :data:`MAX_CLASSES` in all).

    The default guess (:func:`build.lateral_offsets`) takes a route round land on the side of the
    smaller bump; in an ensemble the sides differ by more than the members' spread
    (missions/gyre_ensemble.toml: 19.7 Wh west of the island, 12.9 Wh east, the members' mean of the
    mean-field plan).  The sides and their bumps are :func:`build.land_crossings`' (the multi-start's
    land decisions, :func:`.multistart.decisions`, too)."""
    import itertools

    default = build.lateral_offsets(mission)
    flips = []  # per vehicle crossing land: (i, its default bumps with the land bump on the other side)
    for c in build.land_crossings(mission):
        if c.default is None or c.bumps[-c.default] is None:
            continue
        own, other = c.default, -c.default
        flips.append((c.i, [bb for bb in default[c.i] if bb != c.bumps[own]] + [c.bumps[other]],
                      "port" if other < 0 else "starboard", "port" if own < 0 else "starboard"))
    if not flips:
        return [("default", None)]
    out = [("; ".join(f"{mission.vehicles[i].name} round the land to its {w}" for i, _, _, w in flips), None)]
    for k in range(1, len(flips) + 1):
        for combo in itertools.combinations(flips, k):
            if len(out) >= MAX_CLASSES:
                return out
            bumps = [list(bb) for bb in default]
            flipped = {i: (bb, w) for i, bb, w, _ in combo}
            for i, (bb, _) in flipped.items():
                bumps[i] = bb
            words = "; ".join(f"{mission.vehicles[i].name} round the land to its "
                              f"{flipped[i][1] if i in flipped else w}" for i, _, _, w in flips)
            out.append((words, bumps))
    return out


def _class_plans(plain, members, starts, samples, log=None):
    """The mean-field plan of every class (:func:`route_classes`), each flown in every member:
    ``[dict(words, plan, flight, outcomes, members_mean_energy_wh)]``, cheapest members' mean first
    among the plans valid in the mean current."""
    out = []
    classes = route_classes(plain)
    for words, bumps in classes:
        # with sides of land to choose each class is one side, solved from its own guess (the
        # multi-start, whose land decisions try both sides, would take every class to the cheaper)
        if bumps is None and len(classes) == 1 and multistart.applies(plain, starts):
            mf = multistart.solve_energy(plain, starts=starts)
        elif bumps is None:
            mf = plan.solve_energy(plain)
        else:
            mf = plan.solve_energy(plain, guess=build.guess(plain, plain.T, bumps=bumps))
        sol = mf.solution
        fl = fly(plain, members, sol.x, sol.u, np.asarray(sol.K), samples=samples)
        outs = member_outcomes(plain, fl)
        out.append(dict(words=words, plan=mf, flight=fl, outcomes=outs,
                        members_mean_energy_wh=float(np.mean([o["energy_wh"] for o in outs]))))
    out.sort(key=lambda c: (not bool(c["plan"].valid), c["members_mean_energy_wh"]))
    return out


def solve_robust(mission: Mission, mode: Optional[str] = None, *, starts: Optional[int] = None,
                 temperature: float = DEFAULT_TEMPERATURE, samples: int = 4) -> RobustResult:
    """The robust plan of ``mission`` over its ``ensemble`` (``mode``: default ``mission.robust``,
    else "mean"), with the plan made on the ensemble mean and both flown in every member.

    1. the plans of the mean current of every route class (:func:`route_classes`: each side of the land a
       straight route crosses, from its own guess; without land, the plan ``pronto-jax solve`` makes, ``starts`` its
       multi-start), each flown in every
       member under its own law (:func:`fly`, :func:`member_outcomes`); the mean-field plan is the class
       valid in the mean current whose flights cost the members least on the mean;
    2. the robust problem (:func:`robust_problem`) with that plan's gains, solved from that plan;
    3. the robust plan flown in every member under its law, measured.

    ``temperature``: the smooth worst's τ as a fraction of the members' mean cost on the mean-field
    plan.  Raises ValueError naming the argument for a mission without an ensemble.
    """
    if not isinstance(mission, Mission):
        raise ValueError(f"mission: expected a Mission, got {type(mission).__name__}")
    mode = mode or mission.robust or "mean"
    if mode not in ROBUST_MODES:
        raise ValueError(f"mode: expected one of {ROBUST_MODES}, got {mode!r}")
    if not mission.ensemble:
        raise ValueError("mission: a robust plan needs a forecast ensemble (Mission.ensemble, or in a mission "
                         "file [current] files = [...] or a file with a member dimension)")
    if mission.objective != "energy" or mission.waypoints:
        raise ValueError("mission: a robust plan is a minimum-energy plan at T without way-points")
    if not (isinstance(temperature, (int, float)) and math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature: expected a number > 0, got {temperature!r}")
    members = tuple(mission.ensemble)
    M = len(members)
    plain = mission.replace(ensemble=(), robust=None)
    build.check_memory(plain, batch=M + 1)
    t0 = time.perf_counter()
    classes = _class_plans(plain, members, starts, samples)
    mf_seconds = time.perf_counter() - t0
    best = classes[0]
    mf = best["plan"]
    sol = mf.solution
    K = np.asarray(sol.K)
    n = NX * plain.n_vehicles
    flights = {"mean_field": best["flight"]}
    outcomes = {"mean_field": best["outcomes"]}
    tau = 1.0
    if mode == "worst":  # τ relative to the members' costs (kJ of energy-weighted power, and the goal)
        w = float(plain.tuning.energy_weight)
        tau = temperature * max(w * 3.6 * float(np.mean([o["energy_wh"] for o in outcomes["mean_field"]])), 1e-6)
    prob, guess = robust_problem(plain, members, sol.x, sol.u, K, mode=mode, temperature=tau)
    opts = robust_options(plain, M, mode)
    exe, compile_s = _program(prob, guess, opts)
    t1 = time.perf_counter()
    rs = exe(prob, guess)
    jax.block_until_ready(rs)
    solve_s = time.perf_counter() - t1
    ref = dataclasses.replace(rs, x=rs.x[:, :n], K=jnp.asarray(K))
    base = build.build_problem(plain)
    structure = build.structure_of(plain)
    resim, metrics = programs.check(structure, base, ref)
    reference = result.mission_result(plain, "energy", float(plain.T), ref, resim, metrics, timing=(compile_s, solve_s))
    flights["robust"] = fly(plain, members, np.asarray(rs.x[:, :n]), np.asarray(rs.u), K, samples=samples)
    outcomes["robust"] = member_outcomes(plain, flights["robust"])
    table = [dict(route=c["words"], plan_energy_wh=float(c["plan"].total_energy_wh), valid=bool(c["plan"].valid),
                  members_mean_energy_wh=c["members_mean_energy_wh"],
                  members_valid=int(sum(o["valid"] for o in c["outcomes"])), chosen=c is best) for c in classes]
    return RobustResult(mission=mission, mode=mode, reference=reference, mean_field=mf, gains=K, solution=rs,
                        flights=flights, outcomes=outcomes, compile_seconds=compile_s, solve_seconds=solve_s,
                        mean_field_seconds=mf_seconds, problem=prob, guess=guess, options=opts, classes=table)
