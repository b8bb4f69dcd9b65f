"""The solvers compared by ``pronto-bench``, each on the same discrete mission problem.

* PRONTO itself — ``pronto_jax.solve``, compiled once and called again (warm) — is run by
  :func:`pronto_bench.timing.run_pronto_cached` (it shares compiles between the cases and the
  scaling studies);
* :func:`run_ipopt`    — CasADi + IPOPT (:class:`pronto_bench.ipopt.IpoptPeer`) on a CasADi
  transcription of the mission functions (:func:`casadi_mission_functions`), in
  ``mode="barrier"`` (the barrier problem PRONTO solves, at PRONTO's final ε, δ) or
  ``mode="hard"`` (the constraints as NLP inequalities: a different problem);
* :func:`run_first_order` — a first-order baseline: optax L-BFGS (zoom line search) or Adam
  on single shooting (the inputs are the decision variables, ``J(rollout(u), u)`` with
  the same barrier terms), through the same ε, δ continuation as PRONTO.

Every runner returns a :class:`SolverRun`: set-up/compile seconds, warm solve seconds
over repeats, iterations, cost, and the solution (for the constraint check).
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import time

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np

import pronto_jax as pj
from pronto_jax.core import solver as pj_solver
from pronto_jax.missions import build
from pronto_jax.core.projection import rollout
from pronto_jax.vehicles import medusa

from .ipopt import IpoptPeer

NX, NU = build.NX, build.NU


# --------------------------------------------------------------------------- results


@dataclasses.dataclass
class SolverRun:
    """One solver on one case."""

    solver: str
    problem: str  # "barrier" (PRONTO's problem) or "hard" (constraints as inequalities)
    setup_seconds: float  # compile (PRONTO, first order) or NLP + solver build (IPOPT)
    solve_seconds: list  # warm solve times, one per repeat
    iterations: int
    cost: float  # the objective of `problem` at the solution (barrier terms included for "barrier")
    raw_cost: float  # Σ h l + m (no barrier terms)
    status: str
    success: bool
    cpu_seconds: list = dataclasses.field(default_factory=list)  # process CPU time of each warm solve
    x: np.ndarray = dataclasses.field(repr=False, default=None)
    u: np.ndarray = dataclasses.field(repr=False, default=None)
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def warm(self) -> dict:
        s = [float(v) for v in self.solve_seconds]
        if not s:
            return dict(median=math.nan, min=math.nan, max=math.nan, n=0, cpu_median=math.nan)
        c = [float(v) for v in self.cpu_seconds]
        return dict(median=statistics.median(s), min=min(s), max=max(s), n=len(s),
                    cpu_median=statistics.median(c) if c else math.nan)


# --------------------------------------------------------------------------- CasADi transcription


def _cvec(items):
    return ca.vertcat(*items)


def casadi_mission_functions(mission, *, x0=None, goals=None, objective=None):
    """CasADi ``(f, l, m, c, hockey_mask)`` of ``mission``: the functions of
    :func:`pronto_jax.missions.build.functions` with the numbers of
    :func:`pronto_jax.missions.build.mission_params` baked in.

    Written independently of the JAX code, from the same formulas: stacked vehicles
    ``X = (x_1..x_V)``, ``U = (n_ps,1, n_sb,1, ...)``; Medusa dynamics
    (``medusa.dynamics_casadi``) in the mission's current (``Current.casadi``);
    running cost ``w_E Σ P_i / 1000 + w_F Σ_followers ‖p_i − p_w,i‖²``; terminal cost
    ``Σ w_p ‖p_i − goal_i‖² + w_ψ 2(1 − cos(ψ_i − ψ_goal,i))``; constraints
    ``[propellers (2V), obstacles (V·O, hockey stick), pairs (hockey stick)]``.
    """
    V = mission.n_vehicles
    tun = mission.tuning
    objective = objective or mission.objective
    w_E = float(tun.energy_weight if objective == "energy" else tun.time_energy_weight)
    w_p, w_psi = float(tun.terminal_position), float(tun.terminal_heading)
    goal = np.array([v.goal for v in mission.vehicles], dtype=float) if goals is None else np.asarray(goals, float)
    vps = [v.params for v in mission.vehicles]
    current = mission.current
    if not current.has_casadi:
        raise ValueError(f"current kind {current.kind!r} has no CasADi form")
    margin = float(tun.plan_margin)
    obstacles = [(float(o.center[0]), float(o.center[1]), float(o.clearance_radius + margin))
                 for o in mission.obstacles]
    collide = mission.vehicle_distance is not None and V > 1
    D_v = float(mission.vehicle_distance + margin) if collide else None
    P = build.pairs(V) if collide else []
    form = mission.formation
    leader = form.leader if form is not None else None
    offsets = np.asarray(form.offsets, dtype=float) if form is not None else None
    w_F = float(form.weight) if form is not None else 0.0

    def split(X, U):
        return [X[NX * i: NX * (i + 1)] for i in range(V)], [U[NU * i: NU * (i + 1)] for i in range(V)]

    def f(X, U, t, p):
        xs, us = split(X, U)
        return _cvec([medusa.dynamics_casadi(xs[i], us[i], t, vps[i], current) for i in range(V)])

    def l(X, U, t, p):
        xs, us = split(X, U)
        val = w_E * sum(medusa.power_casadi(us[i], vps[i]) for i in range(V)) / 1000.0
        if leader is not None:
            xl = xs[leader]
            c, s = ca.cos(xl[medusa.IPSI]), ca.sin(xl[medusa.IPSI])
            for i in range(V):
                if i == leader:
                    continue
                tx = xl[medusa.IX] + c * offsets[i, 0] - s * offsets[i, 1]
                ty = xl[medusa.IY] + s * offsets[i, 0] + c * offsets[i, 1]
                val = val + w_F * ((xs[i][medusa.IX] - tx) ** 2 + (xs[i][medusa.IY] - ty) ** 2)
        return val

    def m(X, p):
        xs, _ = split(X, ca.SX.zeros(NU * V))
        val = 0
        for i in range(V):
            dx, dy = xs[i][medusa.IX] - goal[i, 0], xs[i][medusa.IY] - goal[i, 1]
            val = val + w_p * (dx * dx + dy * dy) + w_psi * 2.0 * (1.0 - ca.cos(xs[i][medusa.IPSI] - goal[i, 2]))
        return val

    def c(X, U, t, p):
        xs, us = split(X, U)
        parts = []
        for i in range(V):
            lo, hi = float(vps[i].n_min), float(vps[i].n_max)
            half = 0.5 * (hi - lo)
            for j in (medusa.INPS, medusa.INSB):
                n = us[i][j]
                parts.append(-(n - hi) * (n - lo) / (half * half))
        for i in range(V):
            for cx, cy, D in obstacles:
                dx, dy = xs[i][medusa.IX] - cx, xs[i][medusa.IY] - cy
                parts.append((dx * dx + dy * dy) / D ** 2 - 1.0)
        for i, j in P:
            dx, dy = xs[i][medusa.IX] - xs[j][medusa.IX], xs[i][medusa.IY] - xs[j][medusa.IY]
            parts.append((dx * dx + dy * dy) / D_v ** 2 - 1.0)
        return _cvec(parts)

    hockey = (False,) * (2 * V) + (True,) * (V * len(obstacles) + len(P))
    return f, l, m, c, hockey


# --------------------------------------------------------------------------- helpers


def _block(tree):
    return jax.block_until_ready(tree)


def constraint_min(problem, x, u) -> float:
    """min over k < N and j of the raw constraint c_j(x_k, u_k, t_k) (≥ 0 is feasible)."""
    if problem.constraints is None:
        return math.inf
    t = np.asarray(problem.T) * np.linspace(0.0, 1.0, problem.N + 1)
    cv = jax.vmap(problem.constraints, (0, 0, 0, None))(jnp.asarray(x[:-1]), jnp.asarray(u), jnp.asarray(t[:-1]),
                                                       problem.params)
    return float(jnp.min(cv))


def discretization(problem, options: pj.Options):
    """PRONTO's discrete problem (step map, barrier-augmented cost) of ``problem``."""
    k = problem.check_shapes(problem.n_inputs)
    hockey = tuple(bool(b) for b in problem.hockey_mask(k)) if k else ()
    return pj_solver.discretization(problem, options.integrator, hockey)


# --------------------------------------------------------------------------- IPOPT


def ipopt_peer(mission, problem, *, mode="barrier", eps=None, delta=None, x0=None, goals=None,
               objective=None, tol=1e-10, max_iter=3000, integrator="rk4", ipopt_options=None):
    f, l, m, c, hockey = casadi_mission_functions(mission, x0=x0, goals=goals, objective=objective)
    return IpoptPeer(f, l, m, np.asarray(problem.x0), float(problem.T), problem.N, NU * mission.n_vehicles,
                     constraints=c, hockey_stick=list(hockey), eps=eps, delta=delta, integrator=integrator,
                     mode=mode, tol=tol, max_iter=max_iter, ipopt_options=ipopt_options)


def timed_solves(peer, guess, repeats: int, budget_s: float = math.inf):
    """``peer.solve`` from the guess curve ``repeats`` times (fewer once the solves have taken
    ``budget_s``): ``(the last result, wall seconds of each, CPU seconds of each)``."""
    xg, ug = (np.asarray(a) for a in guess)
    times, cpu, res = [], [], None
    for _ in range(max(1, repeats)):
        if times and sum(times) >= budget_s:
            break
        c0 = time.process_time()
        res = peer.solve(x_guess=xg, u_guess=ug)
        cpu.append(time.process_time() - c0)
        times.append(res.solve_seconds)
    return res, times, cpu


def run_ipopt(mission, problem, guess, *, mode="barrier", eps=None, delta=None, repeats: int = 3,
              x0=None, goals=None, objective=None, tol=1e-10, max_iter=3000, integrator="rk4",
              ipopt_options=None, budget_s: float = math.inf) -> tuple[SolverRun, IpoptPeer]:
    """Build the IPOPT peer (timed) and solve ``repeats`` times from the guess curve (fewer
    once the solves have taken ``budget_s``)."""
    t0 = time.perf_counter()
    peer = ipopt_peer(mission, problem, mode=mode, eps=eps, delta=delta, x0=x0, goals=goals,
                      objective=objective, tol=tol, max_iter=max_iter, integrator=integrator,
                      ipopt_options=ipopt_options)
    setup = time.perf_counter() - t0
    res, times, cpu = timed_solves(peer, guess, repeats, budget_s)
    run = SolverRun(
        solver=f"ipopt-{mode}", problem=mode, setup_seconds=setup, solve_seconds=times,
        iterations=int(res.iterations), cost=float(res.cost), raw_cost=float(res.cost - res.barrier_cost),
        status=res.status, success=bool(res.success), cpu_seconds=cpu, x=np.asarray(res.x), u=np.asarray(res.u),
        extra=dict(ipopt_wall_seconds=res.ipopt_seconds, n_variables=int(peer.nw)))
    return run, peer


# --------------------------------------------------------------------------- first order (optax)


def run_first_order(problem, guess_u, options: pj.Options, *, method="lbfgs", max_iter: int = 2000,
                    gtol: float = 1e-6, learning_rate: float = 1e-2, repeats: int = 1) -> SolverRun:
    """Single shooting with optax: minimise ``J(rollout(u), u)`` over the inputs ``u``.

    ``method="lbfgs"``: ``optax.lbfgs()`` (zoom line search, the value reused from the
    line search through ``optax.value_and_grad_from_state``); ``"adam"``: ``optax.adam``.
    The barrier continuation follows PRONTO's schedule (``options.schedules``), the
    iteration budget ``max_iter`` split evenly over the stages; each stage stops early
    when ``‖∇J‖ < gtol · max(1, |J|)``.  One jitted ``lax.while_loop`` per stage (ε, δ
    are traced: compiled once).
    """
    import optax

    eps_s, delta_s = options.schedules(True)
    stages = len(eps_s)
    per_stage = max(1, int(max_iter) // stages)
    d = discretization(problem, options)

    def J(u, eps, delta):
        x = rollout(d.step, problem.x0, u, d.t)
        return d.cost(x, u, eps, delta)

    if method == "lbfgs":
        opt = optax.lbfgs()
    elif method == "adam":
        opt = optax.adam(learning_rate)
    else:
        raise ValueError(f"method: expected 'lbfgs' or 'adam', got {method!r}")

    @jax.jit
    def stage(u0, eps, delta):
        fun = lambda u: J(u, eps, delta)
        vg = optax.value_and_grad_from_state(fun) if method == "lbfgs" else jax.value_and_grad(fun)

        def cond(s):
            u, st, it, val, gn = s
            return (it < per_stage) & (gn >= gtol * jnp.maximum(1.0, jnp.abs(val))) & jnp.isfinite(val)

        def body(s):
            u, st, it, _, _ = s
            if method == "lbfgs":
                val, g = vg(u, state=st)
                upd, st = opt.update(g, st, u, value=val, grad=g, value_fn=fun)
            else:
                val, g = vg(u)
                upd, st = opt.update(g, st, u)
            u = optax.apply_updates(u, upd)
            return u, st, it + 1, val, jnp.linalg.norm(g)

        st0 = opt.init(u0)
        val0, g0 = jax.value_and_grad(fun)(u0)
        u, st, it, _, _ = jax.lax.while_loop(cond, body, (u0, st0, jnp.array(0), val0, jnp.linalg.norm(g0)))
        val, g = jax.value_and_grad(fun)(u)
        return u, it, val, jnp.linalg.norm(g)

    u0 = jnp.asarray(guess_u)
    t0 = time.perf_counter()
    compiled = stage.lower(u0, float(eps_s[0]), float(delta_s[0])).compile()
    setup = time.perf_counter() - t0

    def solve_all():
        u, total, val, gn = u0, 0, None, None
        for s in range(stages):
            u, it, val, gn = _block(compiled(u, float(eps_s[s]), float(delta_s[s])))
            total += int(it)
        return u, total, float(val), float(gn)

    times, cpu = [], []
    for _ in range(max(1, repeats)):
        ts, cs = time.perf_counter(), time.process_time()
        u, total, val, gn = solve_all()
        times.append(time.perf_counter() - ts)
        cpu.append(time.process_time() - cs)
    x = rollout(d.step, problem.x0, u, d.t)
    raw = float(d.cost(x, u, 0.0, 1.0))
    ok = math.isfinite(val) and gn < gtol * max(1.0, abs(val))
    return SolverRun(
        solver=f"optax-{method}", problem="barrier", setup_seconds=setup, solve_seconds=times,
        iterations=total, cost=val, raw_cost=raw,
        status="converged" if ok else ("max_iterations" if math.isfinite(val) else "diverged"),
        success=ok, cpu_seconds=cpu, x=np.asarray(x), u=np.asarray(u),
        extra=dict(grad_norm=gn, max_iter=int(max_iter), gtol=gtol, stages=stages))


def ipopt_free_time_peer(mission, *, time_weight=1.0, energy_weight=None, x0=None, goals=None, tol=1e-10,
                         T_bounds=None):
    """IPOPT on PRONTO's free-final-time mission problem (:mod:`pronto_jax.missions.mintime`), hard.

    The same discrete problem: running cost ``w_T + w_E Σ P_i/1000`` (w_E default
    ``tuning.time_energy_weight``), no terminal cost, the propeller, obstacle and
    vehicle-distance constraints and the terminal pose tolerances
    (``mintime.TIME_POSITION_TOL_M``, ``TIME_HEADING_TOL_DEG``) as hard inequalities,
    ``T`` a decision variable in ``T_bounds`` (default ``mission.T_bounds``).
    Returns the :class:`IpoptPeer` (solve it with ``T=`` the initial T and a guess).
    """
    from pronto_jax.missions import mintime
    V = mission.n_vehicles
    f, l, _, c, _ = casadi_mission_functions(mission, x0=x0, goals=goals, objective="time")
    if energy_weight is not None:
        w0 = float(mission.tuning.time_energy_weight)
        scale = float(energy_weight) / w0 if w0 > 0 else None
        if scale is None:
            raise ValueError("energy_weight: needs tuning.time_energy_weight > 0 to rescale the power term")
        l_e = l
        l = lambda X, U, t, p: scale * l_e(X, U, t, p)  # noqa: E731
    goal = np.array([v.goal for v in mission.vehicles], dtype=float) if goals is None else np.asarray(goals, float)
    r = float(mintime.TIME_POSITION_TOL_M)
    ct = math.cos(math.radians(mintime.TIME_HEADING_TOL_DEG))
    w_T = float(time_weight)

    def g(X, p):
        parts = []
        for i in range(V):
            dx, dy = X[NX * i + medusa.IX] - goal[i, 0], X[NX * i + medusa.IY] - goal[i, 1]
            parts.append(1.0 - (dx * dx + dy * dy) / r ** 2)
        for i in range(V):
            parts.append((ca.cos(X[NX * i + medusa.IPSI] - goal[i, 2]) - ct) / (1.0 - ct))
        return _cvec(parts)

    x0 = build.initial_state(mission) if x0 is None else np.asarray(x0, float)
    bounds = mission.T_bounds if T_bounds is None else T_bounds
    return IpoptPeer(f, lambda X, U, t, p: w_T + l(X, U, t, p), lambda X, p: 0.0, x0, 0.5 * sum(bounds), mission.N,
                     NU * V, constraints=c, mode="hard", free_time=True, T_bounds=tuple(bounds),
                     terminal_inequality=g, tol=tol)
