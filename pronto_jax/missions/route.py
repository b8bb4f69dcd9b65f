"""Way-point routes: the whole route as one problem, each way-point passed within its radius.

The leader (or the single vehicle) flies from its start through the way-points
``w_1 … w_J``; the followers keep their formation places all the way.  Unlike the
leg-by-leg chain (:mod:`pronto_jax.missions.waypoints`), nothing is imposed at an
intermediate way-point but its passage: no heading (unless the way-point has one),
no speed, no pose of the followers, so the fleet turns through a corner instead of
stopping at it.  On the grid ``t_k = k h``, ``h = T/N``:

* passage: way-point ``j < J`` is reached at the grid index ``k_j = round(s_j N)`` (at the
  physical time the solver chooses with free legs, below),
  ``s_j`` the fraction of the leader's polyline (start, w_1, …, w_J) covered at w_j:
  ``1 − ‖p_l(t_{k_j}) − w_j‖² / r_j² ≥ 0`` (and ``(1 − cos(ψ_l − ψ_j)) / (1 − cos 10°) ≤ 1``
  where a heading is given), a constraint active only at that grid time (a mask on
  ``t``, constant in ``x, u``: the constraint is 1 elsewhere);
* formation: for every follower at every grid time ``1 − ‖p_i − p_w,i‖² / tol² ≥ 0``,
  ``p_w,i`` its place around the leader (:func:`formation_places`), besides the
  formation cost of :mod:`.build`; so the leader's speed is planned for the follower
  on the outside of a turn;
* end: the last way-point is the route's goal, ``w_pos ‖p_i(T) − p_w,i‖²`` for every
  vehicle about the pose (w_J, ψ_J) and ``w_ψ · 2(1 − cos(ψ_i(T) − ψ_J))`` where
  ``ψ_J`` is given (without it the final heading is free and the followers' places
  are taken about the leader's own final heading).

A minimum-time plan, whose running cost only regularises, is re-solved at the T found
with ``w_r Σ_i r_i²`` and ``w_a Σ_{i≠leader} 2(1 − cos(ψ_i − ψ_l))`` added to it (the
tuning's ``time_yaw_rate_weight`` and ``time_alignment_weight``): without them the plan
at the shortest T swings and wiggles the followers' headings at every corner (a rigid
formation turns each member by the leader's heading).  Minimum-energy routes leave them
out.

Free leg durations (``Mission.waypoint_legs = "free"``, the default).  The grid and the
passage indices stay as above, in *nominal* time; a time warp maps nominal time ``t``
to physical time ``φ(t)``, ``φ' = σ(t) > 0``, with ``σ`` piecewise linear: ``a_j`` on
leg ``j`` (nominal ``[t_{k_j}, t_{k_{j+1}}]``, ``k_0 = 0``) but in the leg's first grid step,
where it ramps from ``a_{j−1}`` to ``a_j``, normalised so that ``φ(T) = T``
(:func:`warp`).  ``a_0 = 1`` is fixed (the normalisation makes the common scale of the
``a`` a null direction) and ``log a_1 … log a_{J−1}`` are free parameters of the Newton step
(:mod:`pronto_jax.core.free`, ``Problem(free=…)``, bounds :data:`LOG_RATE_BOUNDS`, symmetric
about 0 so that the log barrier of the bounds is smallest at the fixed split and cannot
make the free optimum costlier than it).  With ``σ`` constant inside each leg but its
ramp, the ``J − 1`` rates set the ``J`` leg durations (which add up to T) one to one,
and no direction of ``a`` only reshapes time inside a leg (which the cost would see
only through the discretisation error: a near-null direction of the θ Hessian, as
node values of ``σ`` at the passages alone would leave).  The kinks of ``σ`` are
at grid times, so it is smooth inside every RK step.  The problem in nominal time is

    dx/dt = σ(t) f(x, u, φ(t)),   h-step cost (φ(t_k + h) − φ(t_k)) l(x_k, u_k, φ(t_k)),
    path constraints c(x, u, φ(t)) (the passage masks on the nominal t), terminal cost as above,

the physical problem on the non-uniform grid ``φ(t_k)`` with the inputs held on each
physical step.  All rates 1 is the fixed split (to rounding).  Results report physical
times: ``MissionResult.t`` and ``resim_t`` are ``φ`` of the solver's grid and samples
(``result.solution.t`` stays nominal), ``waypoint_time_s`` the passage times, energies
are over the physical steps.  ``waypoint_legs = "fixed"`` leaves the warp out: the
passage times are then fixed fractions of T (from the leg lengths).  ``T`` itself is
not free: the minimum time is a search over ``T`` (:func:`solve_route`), each T's
solve choosing its leg durations.  Radii and tolerances are
shrunk by the tuning's ``plan_margin`` in the optimisation, so that the continuous
re-simulation keeps them too.  The dynamics, running cost and the other constraints
are those of :mod:`.build`.

A plan is valid when :mod:`.plan`'s conditions hold (converged, end within 0.5 m (or
the last radius) and 10°, obstacles, separations, propeller limits, on the grid and in
the re-simulation) and every way-point is passed within its radius and every follower
stays within the formation tolerance, on the grid and in the re-simulation.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.problem import Problem
from pronto_jax.runtime import exec_cache, memory
from pronto_jax.core import free
from pronto_jax.core.solver import solve
from pronto_jax.core.solution import Status
from pronto_jax.core.verify import resimulate
from pronto_jax.ocean.values import current_at
from pronto_jax.vehicles import medusa
from pronto_jax.missions import build, plan, programs, result, search
from pronto_jax.missions.spec import Mission, check_number, formation_places
from pronto_jax.missions.waypoints import leg_goals, leg_heading

NX, NU = build.NX, build.NU
#: Heading tolerance (deg) at an intermediate way-point that gives a heading.
HEADING_TOL_DEG = plan.HEADING_TOL_DEG


class RouteStructure(NamedTuple):
    """The static shape of a route problem (the jit cache key)."""

    base: build.Structure
    n_passages: int  # intermediate way-points (the last is the goal)
    formation: bool  # formation tolerance constraints (several vehicles in formation)
    warp: bool = False  # the time warp of free leg durations (a route with passages, legs "free")
    time_free: bool = False  # minimum time in one solve: the physical time scale free (TIME_SCALE)


def structure_of(mission: Mission, *, time_free: bool = False) -> RouteStructure:
    st = build.structure_of(mission)
    J = len(mission.waypoints) - 1
    return RouteStructure(st, J, st.leader is not None and mission.n_vehicles > 1,
                          J > 0 and mission.waypoint_legs == "free", bool(time_free))


# -- the time warp: free leg durations on a fixed grid ---------------------------------------
#: Bounds of each leg's log rate ``log a_j`` (``j ≥ 1``), the first leg's ``a_0 = 1``: a leg at
#: most 4 times as long or as short per unit of nominal time as the first.  Symmetric about 0
#: (the fixed split), where the log barrier of the bounds is smallest.
LOG_RATE_BOUNDS = (-math.log(4.0), math.log(4.0))


def leg_rate_names(n_passages: int) -> tuple:
    """The params keys of the free log leg rates ``log a_1 … log a_J`` (``a_0 = 1`` is fixed)."""
    return tuple(f"leg_log_rate_{j}" for j in range(1, n_passages + 1))


def leg_rates(values) -> np.ndarray:
    """The leg rates ``a_1 … a_J`` of a solution's ``theta`` (or params): ``exp`` of the log rates."""
    names = sorted((k for k in values if k.startswith("leg_log_rate_")), key=lambda k: int(k.rsplit("_", 1)[1]))
    return np.exp(np.array([float(values[k]) for k in names]))


def _rate_nodes(p, n_passages):
    """The rate's nodes ``(τ (2L,), v (2L,))``, ``L = n_passages + 1`` legs (unnormalised)."""
    a = jnp.exp(jnp.stack([jnp.zeros((), jnp.float64)] + [jnp.asarray(p[nm], jnp.float64)
                                                            for nm in leg_rate_names(n_passages)]))
    return p["warp_t"], jnp.repeat(a, 2)


def _raw_warp(t, tau, v):
    """``∫_0^t`` of the piecewise-linear rate with nodes ``(τ, v)`` (closed form, segment by segment;
    past ``T`` the last leg's rate goes on)."""
    lo, L = tau[:-1], tau[1:] - tau[:-1]
    s = jnp.clip(t - lo, 0.0, L.at[-1].set(jnp.inf))
    slope = (v[1:] - v[:-1]) / jnp.where(L > 0, L, 1.0)
    return jnp.sum(s * (v[:-1] + 0.5 * slope * s))


#: The share of the smoothing weights (``tuning.time_yaw_rate_weight``, ``time_alignment_weight``)
#: in a route's one-solve minimum time.  There they trade against T itself (a search re-solved at its
#: T without changing it): Example 4 took 119.4 s without them, its followers turning up to 1.5 times
#: the leader's 286 deg (heading wiggles at the corners); 121.1 s with the full weights (341 deg);
#: 120.2 s with 0.3 of them (371 deg, the formation within 0.53 m of its 1 m).  The search found
#: 117.7 s (to its 0.9 s resolution) in eight solves.
FREE_TIME_SMOOTHING = 0.3

#: The params key of a minimum-time route's free log time scale ``s``: physical time ``e^s φ(t)``,
#: so the route takes ``e^s T`` (``T`` the problem's nominal final time).
TIME_SCALE = "route_log_time_scale"


def warp(t, p, n_passages):
    """``(φ(t), σ(t))``: the physical time at nominal time ``t`` and its rate ``σ = dφ/dt``.

    ``σ`` is piecewise linear in ``t``: ``a_j`` on leg ``j`` (nominal ``[t_{k_j}, t_{k_{j+1}}]``)
    except in the leg's first grid step, where it ramps from ``a_{j−1}`` to ``a_j``;
    normalised so that ``φ(T) = T``.  Its kinks sit at grid times only, so it is smooth
    inside every RK step.  All ``a = 1`` gives ``φ(t) = t``, ``σ = 1``.
    """
    tau, v = _rate_nodes(p, n_passages)
    # ∫_0^T of the rate: every segment whole (the trapezoid rule is exact on a linear rate)
    whole = 0.5 * jnp.sum((tau[1:] - tau[:-1]) * (v[1:] + v[:-1]))
    scale = tau[-1] / whole * _time_scale(p)
    return scale * _raw_warp(t, tau, v), scale * _rate(t, tau, v)


def _rate(t, tau, v):
    """The piecewise-linear rate with nodes ``(τ, v)`` at ``t``, held at its end values outside
    ``[τ_0, τ_-1]``: ``jnp.interp(t, τ, v)`` as a sum over the segments, without interp's search
    (a smaller program in every derivative of the route's functions)."""
    lo, L = tau[:-1], tau[1:] - tau[:-1]
    dv = v[1:] - v[:-1]
    ramp = jnp.clip(t - lo, 0.0, L) * dv / jnp.where(L > 0, L, 1.0)
    return v[0] + jnp.sum(jnp.where(L > 0, ramp, jnp.where(t >= lo, dv, 0.0)))


def _time_scale(p):
    """``e^s`` of a minimum-time route's free time scale (:data:`TIME_SCALE`), else 1."""
    return jnp.exp(p[TIME_SCALE]) if TIME_SCALE in p else 1.0


def phys(t, p, st: RouteStructure):
    """``(φ(t), σ(t))``: the physical time at nominal time ``t`` and its rate, with the warp of
    free legs and a minimum-time route's time scale; ``(t, 1)`` without either."""
    if st.warp:
        return warp(t, p, st.n_passages)
    k = _time_scale(p)
    return k * t, k * jnp.ones_like(t)


def physical_times(t, p, n_passages, st: Optional[RouteStructure] = None):
    """``φ(t)`` for an array of nominal times ``t`` (the grid, the re-simulation's samples):
    :func:`warp`, or :func:`phys` of the structure ``st`` when given."""
    one = (lambda tk: warp(tk, p, n_passages)[0]) if st is None else (lambda tk: phys(tk, p, st)[0])
    return jax.vmap(one)(jnp.ravel(t)).reshape(jnp.shape(t))


def _leader(st: RouteStructure) -> int:
    return 0 if st.base.leader is None else st.base.leader


@functools.lru_cache(maxsize=None)
def functions(st: RouteStructure):
    """``(f, l, m, c, hockey_mask)`` of a route structure (cached: shared compiles)."""
    f, l, _, c_base, hockey_base = build.functions(st.base)
    V = st.base.n_vehicles
    lead = _leader(st)
    followers = np.array([i for i in range(V) if i != lead], dtype=int)
    J = st.n_passages

    def end_places(x, p):
        return _end_places(x, p, st)

    def at(t, p):
        """``(φ(t), σ(t))`` (:func:`phys`)."""
        return phys(t, p, st)

    def m(X, p):
        x = X.reshape(V, NX)
        dp = x[:, :2] - end_places(x, p)
        dpsi = x[:, medusa.IPSI] - p["end_heading"]
        head = (1.0 - p["head_free"]) * p["w_head"] * jnp.sum(2.0 * (1.0 - jnp.cos(dpsi)))
        return p["w_pos"] * jnp.sum(dp * dp) + head

    def l_plain(X, U, t, p):
        x = X.reshape(V, NX)
        val = l(X, U, t, p) + p["yaw_rate_weight"] * jnp.sum(x[:, medusa.IR] ** 2)
        if st.formation:
            dpsi = x[followers, medusa.IPSI] - x[lead, medusa.IPSI]
            val = val + p["alignment_weight"] * jnp.sum(2.0 * (1.0 - jnp.cos(dpsi)))
        return val

    if st.warp or st.time_free:
        def f_route(X, U, t, p):  # dx/dt = σ(t) f(x, u, φ(t))
            tp, rate = at(t, p)
            return rate * f(X, U, tp, p)

        def l_route(X, U, t, p):  # h l_route = (φ(t + h) − φ(t)) l: the physical step's cost
            tp = at(t, p)[0]
            return (at(t + p["h"], p)[0] - tp) / p["h"] * l_plain(X, U, tp, p)
    else:
        f_route, l_route = f, l_plain

    def c(X, U, t, p):
        x = X.reshape(V, NX)
        parts = [c_base(X, U, at(t, p)[0], p)]  # obstacles at physical time; passages at nominal t
        if st.formation:
            target = formation_places(x[lead, :3], p["offsets"])
            e = x[followers, :2] - target[followers]
            parts.append(1.0 - jnp.sum(e * e, axis=1) / p["tol"] ** 2)
        if J:
            active = jnp.abs(t - p["wp_t"]) < 0.5 * p["h"]  # (J,): this grid time is w_j's
            d = x[lead, None, :2] - p["wp"]
            z_pos = 1.0 - jnp.sum(d * d, axis=1) / p["wp_r"] ** 2
            dpsi = x[lead, medusa.IPSI] - p["wp_heading"]
            z_head = 1.0 - p["wp_head_on"] * (1.0 - jnp.cos(dpsi)) / (1.0 - math.cos(math.radians(HEADING_TOL_DEG)))
            parts.append(jnp.where(active, z_pos, 1.0))
            parts.append(jnp.where(active, z_head, 1.0))
        return jnp.concatenate(parts)

    hockey = tuple(hockey_base) + (False,) * ((V - 1) * st.formation + 2 * J)
    try:  # stable names for the executable cache, as build.functions gives its own
        tag = f"pronto_jax.missions.route.functions[{exec_cache.describe(st)}]"
        for fn, name in ((f_route, "f"), (l_route, "l"), (m, "m"), (c, "c")):
            fn.__pronto_key__ = f"{tag}.{name}"
    except exec_cache.Uncacheable:  # a user's own current field: traced in every process
        pass
    return f_route, l_route, m, c, hockey


def _end_places(x, p, st: RouteStructure):
    """Every vehicle's place ``(V, 2)`` at the end, for states ``x (V, 6)``: about (w_J, ψ_J), or
    the leader's own ψ(T) if ψ_J is free."""
    V = st.base.n_vehicles
    psi = jnp.where(p["head_free"] > 0, x[_leader(st), medusa.IPSI], p["end_heading"])
    pose = jnp.concatenate([p["end"], psi[None]])
    if st.formation:
        return formation_places(pose, p["offsets"])
    return jnp.broadcast_to(p["end"], (V, 2))


@functools.lru_cache(maxsize=None)
def terminal_constraints(st: RouteStructure):
    """``g(X, p) -> (2V,)`` of a minimum-time route: every vehicle within ``p["tol_pos"]`` of its
    end place and, where the last way-point has a heading, within ``p["tol_head"]`` of it
    (feasible where ``>= 0``; the heading rows are 1 when it is free)."""
    V = st.base.n_vehicles

    def g(X, p):
        x = X.reshape(V, NX)
        dp = x[:, :2] - _end_places(x, p, st)
        pos = 1.0 - jnp.sum(dp * dp, axis=1) / p["tol_pos"] ** 2
        ct = jnp.cos(p["tol_head"])
        head = (jnp.cos(x[:, medusa.IPSI] - p["end_heading"]) - ct) / (1.0 - ct)
        return jnp.concatenate([pos, jnp.where(p["head_free"] > 0, 1.0, head)])

    try:
        g.__pronto_key__ = f"pronto_jax.missions.route.terminal_constraints[{exec_cache.describe(st)}]"
    except exec_cache.Uncacheable:
        pass
    return g


# -- the route's numbers ---------------------------------------------------------------------
def _leader_index(mission: Mission) -> int:
    return mission.formation.leader if mission.formation is not None else 0


def polyline(mission: Mission) -> np.ndarray:
    """The leader's polyline ``(J+1, 2)``: its start, then the way-points."""
    lead = mission.vehicles[_leader_index(mission)]
    return np.array([lead.start[:2]] + [w.position for w in mission.waypoints], dtype=float)


def passage_fractions(mission: Mission) -> np.ndarray:
    """``s_j (J,)``: the fraction of the polyline's length covered at each way-point (the last is 1)."""
    seg = np.linalg.norm(np.diff(polyline(mission), axis=0), axis=1)
    total = float(seg.sum())
    if total <= 1e-9:
        raise ValueError("waypoints: the route has no length (every way-point is at the leader's start)")
    return np.cumsum(seg) / total


def passage_indices(mission: Mission) -> np.ndarray:
    """``k_j (J,)``: the grid index at which each way-point is passed (the last: ``N``).

    Rounded fractions of ``N`` (:func:`passage_fractions`), kept strictly increasing
    inside ``[1, N − 1]`` for the intermediate way-points.
    """
    N, J = mission.N, len(mission.waypoints)
    if J > N - 1:
        raise ValueError(f"N: a route through {J} way-points needs N > {J} grid steps, got {N}")
    k = np.rint(passage_fractions(mission) * N).astype(int)
    k[-1] = N
    for j in range(J - 1):  # strictly increasing, each in [1, N − (J − 1 − j)]
        lo = 1 if j == 0 else k[j - 1] + 1
        k[j] = min(max(k[j], lo), N - (J - 1 - j))
    return k


def route_params(mission: Mission, T: float, *, objective: Optional[str] = None,
                 smooth: Optional[bool] = None, rates=None) -> dict:
    """The data of the route problem at final time ``T`` (a pytree of float64 arrays).

    ``smooth``: whether the running cost has the yaw-rate and heading-alignment terms
    (the tuning's ``time_yaw_rate_weight``, ``time_alignment_weight``; their weights are
    0 otherwise); default: for the ``"time"`` objective.  ``rates``: the leg rates
    ``a_1 … a_J > 0`` of the time warp (free legs; default all 1, the fixed split; the
    params hold their logarithms).
    """
    T = check_number("T", T, positive=True)
    tun = mission.tuning
    wps = mission.waypoints
    end = wps[-1]
    p = build.mission_params(mission, objective=objective, goals=route_goals(mission))
    f64 = functools.partial(jnp.asarray, dtype=jnp.float64)
    p["end"] = f64(end.position)
    p["end_heading"] = f64(0.0 if end.heading is None else end.heading)
    p["head_free"] = f64(1.0 if end.heading is None else 0.0)
    h = T / mission.N
    p["h"] = f64(h)
    smooth = (objective or mission.objective) == "time" if smooth is None else bool(smooth)
    p["yaw_rate_weight"] = f64(tun.time_yaw_rate_weight if smooth else 0.0)
    p["alignment_weight"] = f64(tun.time_alignment_weight if smooth else 0.0)
    k = passage_indices(mission)
    inner = wps[:-1]
    if mission.formation is not None and mission.n_vehicles > 1:
        p["tol"] = f64(_shrunk(mission.formation.tolerance, tun.plan_margin))
    if inner:
        p["wp"] = f64([w.position for w in inner])
        p["wp_r"] = f64([_shrunk(w.radius, tun.plan_margin) for w in inner])
        p["wp_t"] = f64(k[:-1] * h)
        p["wp_heading"] = f64([0.0 if w.heading is None else w.heading for w in inner])
        p["wp_head_on"] = f64([0.0 if w.heading is None else 1.0 for w in inner])
    if structure_of(mission).warp:
        J = len(inner)
        tk = k[:-1] * h
        p["warp_t"] = f64(np.concatenate([[0.0], np.stack([tk, tk + h], axis=1).reshape(-1), [T]]))
        rates = np.ones(J) if rates is None else np.asarray(rates, dtype=float).reshape(-1)
        if rates.shape != (J,) or not np.all(np.isfinite(rates) & (rates > 0)):
            raise ValueError(f"rates: expected {J} leg rates > 0, got {rates.tolist()}")
        for nm, a in zip(leg_rate_names(J), rates):
            p[nm] = f64(math.log(a))
    return p


def _shrunk(r, margin):
    """A radius or tolerance less the plan margin (at most halved)."""
    return max(r - margin, 0.5 * r)


def route_goals(mission: Mission) -> np.ndarray:
    """The vehicles' poses ``(V, 3)`` at the end of the route (the last way-point's places).

    Without a final heading, the direction of the last leg stands in for the report
    (the solve leaves the heading free).
    """
    return leg_goals(mission, mission.waypoints[-1])


def build_route(mission: Mission, T: float, *, objective: Optional[str] = None,
                smooth: Optional[bool] = None, rates=None, T_bounds=None) -> Problem:
    """The PRONTO problem of the whole route at final time ``T`` (``smooth``, ``rates``:
    :func:`route_params`); with free legs (``mission.waypoint_legs``) the log leg rates are
    free parameters in :data:`LOG_RATE_BOUNDS` (``rates`` their start).

    ``T_bounds = (lo, hi)``: minimum time in one solve.  The route's physical time is scaled
    by ``e^s`` (:data:`TIME_SCALE`, free in ``[log(lo/T), log(hi/T)]``, from 0), its running cost
    is 1 per physical second plus ``tuning.time_energy_weight`` × power (:mod:`.mintime`'s),
    and its end is a constraint instead of a cost: every vehicle within
    ``mintime.TIME_POSITION_TOL_M`` (or the last radius less the plan margin) of its place and
    ``mintime.TIME_HEADING_TOL_DEG`` of the last heading if it has one
    (:func:`terminal_constraints`).  The route then takes ``e^{s*} T``."""
    if not mission.waypoints:
        raise ValueError("waypoints: a route needs at least one way-point")
    st = structure_of(mission, time_free=T_bounds is not None)
    f, l, m, c, hockey = functions(st)
    V = mission.n_vehicles
    params = route_params(mission, T, objective="time" if T_bounds is not None else objective, smooth=smooth,
                          rates=rates)
    free_params = {nm: LOG_RATE_BOUNDS for nm in leg_rate_names(st.n_passages)} if st.warp else {}
    terminal = None
    if T_bounds is not None:
        from pronto_jax.missions.mintime import TIME_HEADING_TOL_DEG, TIME_POSITION_TOL_M
        lo_T, hi_T = (float(b) for b in T_bounds)
        if not 0 < lo_T < hi_T or not lo_T < float(T) < hi_T:
            raise ValueError(f"T_bounds: expected 0 < lo < T = {float(T):g} < hi, got {T_bounds!r}")
        free_params[TIME_SCALE] = (math.log(lo_T / float(T)), math.log(hi_T / float(T)))
        params[TIME_SCALE] = jnp.asarray(0.0, dtype=jnp.float64)
        params["time_weight"] = jnp.asarray(1.0, dtype=jnp.float64)
        for nm in ("yaw_rate_weight", "alignment_weight"):  # smoothing trades against T here
            params[nm] = FREE_TIME_SMOOTHING * params[nm]
        params["w_pos"] = jnp.zeros_like(params["w_pos"])
        params["w_head"] = jnp.zeros_like(params["w_head"])
        end_r = _shrunk(mission.waypoints[-1].radius, mission.tuning.plan_margin)
        params["tol_pos"] = jnp.asarray(min(TIME_POSITION_TOL_M, end_r), dtype=jnp.float64)
        params["tol_head"] = jnp.asarray(math.radians(TIME_HEADING_TOL_DEG), dtype=jnp.float64)
        terminal = terminal_constraints(st)
    for nm in leg_rate_names(st.n_passages) if st.warp else ():  # a start on or past a bound moved inside
        lo, hi = LOG_RATE_BOUNDS
        params[nm] = jnp.clip(params[nm], lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo))
    return Problem(f, l, m, build.initial_state(mission), T, mission.N, params,
                   constraints=c, n_inputs=NU * V, hockey_stick=hockey,
                   separable=build.vehicle_blocks(V) if V > 1 else None, free=free_params or None,
                   terminal_constraints=terminal)


def check_memory(mission: Mission, *, batch: int = 1) -> int:
    """As :func:`pronto_jax.missions.build.check_memory`, for the route problem's constraints."""
    st = structure_of(mission)
    V = mission.n_vehicles
    return memory.check_fits(mission.N, NX * V, NU * V, len(functions(st)[4]), batch=batch)


# -- the initial guess -------------------------------------------------------------------------
def turn_radius(mission: Mission) -> float:
    """The radius (m) of the guess's turns: 1.5 times the largest lateral offset of a follower, at
    least 3 m.  A rigid formation turning with radius R about a point on the leader's side
    axis sends a follower at lateral offset y_b at speed (R − y_b)/R of the leader's, backwards
    for R < y_b, and turns a follower at (x_b, y_b) away from the leader's heading by
    atan(x_b / (R − y_b)) while it lasts: wide turns keep both small."""
    if mission.formation is None:
        return 3.0
    return max(3.0, 1.5 * max(abs(o[1]) for o in mission.formation.offsets))


def _hermite(p0, d0, p1, d1, spacing):
    """Points of the cubic Hermite curve from ``p0`` (unit tangent ``d0``) to ``p1`` (``d1``),
    tangent magnitudes the chord length, without the first point."""
    L = float(np.linalg.norm(p1 - p0))
    if L < 1e-9:
        return np.empty((0, 2))
    n = max(2, int(1.3 * L / spacing) + 1)
    tau = np.linspace(0.0, 1.0, n)[1:, None]
    h00, h10 = 2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau
    h01, h11 = -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
    return h00 * p0 + h10 * L * d0 + h01 * p1 + h11 * L * d1


def _unit(a):
    return np.array([math.cos(a), math.sin(a)])


def leader_path(mission: Mission, spacing: float = 0.05):
    """A smooth leader path through the way-points: ``(points (M, 2), heading (M,), marks (J,))``.

    Each corner is a circular arc through the way-point itself (its heading there halfway
    between the legs'), of :func:`turn_radius` or less where the legs are short; the arcs,
    the start (with the leader's start heading) and the last way-point (with its heading,
    else the last leg's direction) are joined by cubic Hermite curves, so the heading is
    continuous.  ``marks`` are the arc lengths (m) at which the path is at each way-point.
    """
    P = polyline(mission)
    R0 = turn_radius(mission)
    lead = mission.vehicles[_leader_index(mission)]
    pts = [P[0]]
    cur_dir = _unit(lead.start[2])
    mark_idx = []
    for j in range(1, len(P)):
        cpt = P[j]
        theta = 0.0
        if j < len(P) - 1:
            e_in, e_out = cpt - P[j - 1], P[j + 1] - cpt
            L_in, L_out = np.linalg.norm(e_in), np.linalg.norm(e_out)
            if L_in > 1e-9 and L_out > 1e-9:
                psi_in = math.atan2(e_in[1], e_in[0])
                theta = (math.atan2(e_out[1], e_out[0]) - psi_in + math.pi) % (2 * math.pi) - math.pi
        if j == len(P) - 1 or abs(theta) < math.radians(3.0):
            psi_here = leg_heading(mission, mission.waypoints[j - 1]) if j == len(P) - 1 else psi_in
            if np.linalg.norm(cpt - pts[-1]) > 1e-9:
                pts.extend(_hermite(pts[-1], cur_dir, cpt, _unit(psi_here), spacing))
            cur_dir = _unit(psi_here)
            mark_idx.append(len(pts) - 1)
            continue
        R = min(R0, 0.4 * min(L_in, L_out) / math.sin(abs(theta) / 2))
        sgn = 1.0 if theta > 0 else -1.0
        mid = psi_in + theta / 2
        centre = cpt + sgn * R * np.array([-math.sin(mid), math.cos(mid)])
        n_arc = 2 * max(4, int(abs(theta) * R / spacing / 2)) + 1  # odd: the middle point is the way-point
        phi = np.linspace(psi_in, psi_in + theta, n_arc)
        arc = centre - sgn * R * np.stack([-np.sin(phi), np.cos(phi)], axis=1)
        pts.extend(_hermite(pts[-1], cur_dir, arc[0], _unit(psi_in), spacing))
        start = len(pts) - 1
        pts.extend(arc[1:])
        mark_idx.append(start + n_arc // 2)
        cur_dir = _unit(psi_in + theta)
    pts = np.asarray(pts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
    mark_idx = (np.cumsum(keep) - 1)[np.asarray(mark_idx)]
    pts = pts[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    d = np.gradient(pts, s, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return pts, heading, s[np.asarray(mark_idx)]


def guess(mission: Mission, T: float):
    """A guess ``(x (N+1, 6V), u (N, 2V))`` of the route at final time ``T`` (jnp arrays).

    The leader follows :func:`leader_path`, at each way-point at its passage time
    ``k_j h`` (uniform speed in between); the followers sit at their places about the
    leader (a follower starting off its place closes the gap over the first fifth of the
    route), heading along their own paths; surge speeds from the ground speeds less the
    current along the heading, propellers at the speed holding that surge.
    """
    V, N = mission.n_vehicles, mission.N
    lead = _leader_index(mission)
    pts, hdg, marks = leader_path(mission)
    s_path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    h = T / N
    t = np.arange(N + 1) * h
    knots_t = np.concatenate([[0.0], passage_indices(mission) * h])
    knots_s = np.concatenate([[0.0], marks])
    s_t = np.interp(t, knots_t, knots_s)
    lx, ly = np.interp(s_t, s_path, pts[:, 0]), np.interp(s_t, s_path, pts[:, 1])
    lpsi = np.interp(s_t, s_path, hdg)
    start_psi = mission.vehicles[lead].start[2]
    lpsi = lpsi + 2 * math.pi * round((start_psi - lpsi[0]) / (2 * math.pi))
    pos = np.empty((V, N + 1, 2))
    pos[lead] = np.stack([lx, ly], axis=1)
    if mission.formation is not None and V > 1:
        places = formation_places(np.stack([lx, ly, lpsi], axis=1), mission.formation.offsets)  # (N+1, V, 2)
        blend = np.clip(t / (0.2 * T), 0.0, 1.0)
        blend = blend * blend * (3 - 2 * blend)
        for i, v in enumerate(mission.vehicles):
            if i != lead:
                gap = np.asarray(v.start[:2]) - places[0, i]
                pos[i] = places[:, i] + (1.0 - blend)[:, None] * gap[None, :]
    xs, us = [], []
    for i, v in enumerate(mission.vehicles):
        vel = np.gradient(pos[i], t, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        if i == lead:
            psi = lpsi
        else:
            raw = np.arctan2(vel[:, 1], vel[:, 0])
            raw = np.where(speed > 1e-6, raw, lpsi)
            psi = np.unwrap(raw)
            psi = psi + 2 * math.pi * round((v.start[2] - psi[0]) / (2 * math.pi))
        vc = current_at(mission.current, pos[i, :, 0], pos[i, :, 1], t)  # on the host where it can be
        u_r = np.maximum(speed - np.sum(vc * np.stack([np.cos(psi), np.sin(psi)], axis=1), axis=1), 0.05)
        xi = np.zeros((N + 1, NX))
        xi[:, medusa.IX], xi[:, medusa.IY], xi[:, medusa.IPSI] = pos[i, :, 0], pos[i, :, 1], psi
        xi[:, medusa.IU] = u_r
        xi[0, :3] = v.start
        xi[0, 3:] = 0.0
        xs.append(xi)
        n = build.steady_propeller_speed(u_r[:-1], jax.tree.map(np.asarray, v.params), xp=np)
        us.append(np.repeat(n[:, None], 2, axis=1))
    x = np.stack(xs, axis=1).reshape(N + 1, V * NX)
    u = np.stack(us, axis=1).reshape(N, V * NU)
    return jnp.asarray(x), jnp.asarray(u)


# -- verification -------------------------------------------------------------------------------
def formation_error_of(x, leader: int, offsets):
    """Each vehicle's distance ``(…, V)`` (m) from its place about the leader, for states ``(…, V, 6)``
    (NumPy or JAX; the leader's own is 0)."""
    xp = jnp if isinstance(x, jax.Array) else np
    places = formation_places(x[..., leader, :3], offsets)
    return xp.linalg.norm(x[..., :2] - places, axis=-1)


def route_metrics(st: RouteStructure, problem: Problem, sol, resim):
    """:func:`result.plan_metrics` with the route's end, passages and formation (arrays)."""
    V, lead = st.base.n_vehicles, _leader(st)
    p = problem.params
    if st.warp or st.time_free:  # the grid's and the re-simulation's physical times φ(t)
        t_g, t_r = physical_times(sol.t, p, st.n_passages, st), physical_times(resim.t, p, st.n_passages, st)
    else:
        t_g, t_r = sol.t, resim.t
    m = result.plan_metrics(st.base, problem, dataclasses.replace(sol, t=t_g), dataclasses.replace(resim, t=t_r))
    if st.warp or st.time_free:  # energy over the physical steps φ(t_{k+1}) − φ(t_k), inputs held on each
        dt = jnp.diff(t_g)
        m["energy_wh"] = jax.vmap(
            lambda uu, vp: jnp.sum(dt * jax.vmap(medusa.power, (0, None))(uu, vp)) / 3600.0,
            (1, 0))(sol.u.reshape(-1, V, NU), p["vehicles"])
    m["t_phys"], m["resim_t_phys"] = t_g, t_r
    xN = sol.x[-1].reshape(V, NX)
    psi = jnp.where(p["head_free"] > 0, xN[lead, medusa.IPSI], p["end_heading"])
    pose = jnp.concatenate([p["end"], psi[None]])
    places = formation_places(pose, p["offsets"]) if st.formation else jnp.broadcast_to(p["end"], (V, 2))
    pos_err = jnp.linalg.norm(xN[:, :2] - places, axis=1)
    dpsi = xN[:, medusa.IPSI] - p["end_heading"]
    head_err = (1.0 - p["head_free"]) * jnp.abs(jnp.rad2deg(jnp.arctan2(jnp.sin(dpsi), jnp.cos(dpsi))))
    m["terminal_position_error_m"], m["terminal_heading_error_deg"] = pos_err, head_err
    ok = (sol.status == Status.CONVERGED) & resim.ok
    ok &= jnp.all(jnp.isfinite(sol.x)) & jnp.all(jnp.isfinite(sol.u))
    ok &= jnp.all(pos_err <= jnp.minimum(plan.POSITION_TOL_M, p["end_radius"]))
    ok &= jnp.all(head_err <= plan.HEADING_TOL_DEG)
    ok &= (m["clearance_grid"] >= 0) & (m["clearance_resim"] >= 0)
    D_v = p["D_v"] - p["plan_margin"] if "D_v" in p else 0.0
    ok &= (m["separation_grid"] >= D_v) & (m["separation_resim"] >= D_v)
    vp = p["vehicles"]
    ok &= (m["rps_min"] >= jnp.min(vp.n_min) - 1e-9) & (m["rps_max"] <= jnp.max(vp.n_max) + 1e-9)
    if st.n_passages:
        k = p["wp_k"]
        m["waypoint_time"] = t_g[k]
        xg = sol.x[k].reshape(-1, V, NX)[:, lead]
        xr = resim.x_at_grid[k].reshape(-1, V, NX)[:, lead]
        for name, xs in (("waypoint_grid", xg), ("waypoint_resim", xr)):
            m[name] = jnp.linalg.norm(xs[:, :2] - p["wp"], axis=1)
            ok &= jnp.all(m[name] <= p["wp_r_true"])
            d = jnp.abs(jnp.rad2deg(jnp.arctan2(jnp.sin(xs[:, medusa.IPSI] - p["wp_heading"]),
                                                jnp.cos(xs[:, medusa.IPSI] - p["wp_heading"]))))
            ok &= jnp.all((p["wp_head_on"] == 0) | (d <= HEADING_TOL_DEG))
    if st.formation:
        for name, X in (("formation_grid", sol.x), ("formation_resim", resim.x)):
            m[name] = jnp.max(formation_error_of(X.reshape(-1, V, NX), lead, p["offsets"]))
            ok &= m[name] <= p["tol_true"]
    m["valid"] = ok
    return m


def _check(st, problem, guess_xu, options):
    sol = solve(problem, guess_xu, options=options)
    return (sol, *_verify(st, problem, sol))


def _verify(st, problem, sol):
    """The re-simulation and the route's metrics of a solved route plan."""
    if problem.free is not None:  # verify the plan at the leg rates (and time scale) found
        problem = free.with_theta(problem, jnp.stack([sol.theta[nm] for nm in free.names(problem)]))
    vp = problem.params["vehicles"]
    lo, hi = jnp.repeat(vp.n_min, NU), jnp.repeat(vp.n_max, NU)
    resim = resimulate(problem, sol, samples_per_step=result.RESIM_SAMPLES, input_bounds=(lo, hi),
                       reference="hermite")
    return resim, route_metrics(st, problem, sol, resim)


#: Times the batched route program has been traced, for tests (a T search traces it once; a single
#: route plan's solve is plan's, counted in ``programs.TRACE_COUNT``).
TRACE_COUNT = {"batch": 0}


@functools.partial(jax.jit, static_argnames=("structure",))
def _verify_program(problem, sol, *, structure):
    """The verification of a solved route: the second program of a route plan, compiled beside the
    solve (:func:`pronto_jax.missions.programs.start_single`).  Unlike a plain plan's it keeps XLA's
    optimisation (``programs.CHECK_CPU_OPTIONS`` made Example 4's 3-vehicle re-simulation run 1.3 s
    longer for no shorter wait)."""
    return _verify(structure, problem, sol)


@functools.partial(jax.jit, static_argnames=("structure", "options"))
def _batch(problems, gx, gu, *, structure, options):
    """vmap over stacked route problems (one per T: the passage times move with T)."""
    TRACE_COUNT["batch"] += 1
    return jax.vmap(lambda pr, x, u: _check(structure, pr, (x, u), options))(problems, gx, gu)


def _problem(mission, T, objective, smooth=False, rates=None, T_bounds=None):
    prob = build_route(mission, T, objective=objective, smooth=smooth, rates=rates, T_bounds=T_bounds)
    p = dict(prob.params)
    p["end_radius"] = jnp.asarray(mission.waypoints[-1].radius, dtype=jnp.float64)
    if len(mission.waypoints) > 1:
        p["wp_k"] = jnp.asarray(passage_indices(mission)[:-1], dtype=jnp.int32)
        p["wp_r_true"] = jnp.asarray([w.radius for w in mission.waypoints[:-1]], dtype=jnp.float64)
    if "tol" in p:
        p["tol_true"] = jnp.asarray(mission.formation.tolerance, dtype=jnp.float64)
    return prob.replace(params=p)


def _result(mission, objective, T, out, timing, **extra):
    sol, resim, mt = out
    extra.setdefault("legs", [])
    if extra.get("searched_T") is not None:  # a route's T search: one solve per T tried
        extra.setdefault("solves", len(extra["searched_T"]))
    res = result.mission_result(mission, objective, T, sol, resim, mt, timing=timing, **extra)
    res.t, res.resim_t = np.asarray(mt["t_phys"]), np.asarray(mt["resim_t_phys"])  # physical times
    if mission.waypoints[:-1]:
        res.waypoint_error_m = np.asarray(mt["waypoint_grid"])
        res.waypoint_error_resim_m = np.asarray(mt["waypoint_resim"])
        res.waypoint_time_s = np.asarray(mt["waypoint_time"])
    if res.valid:
        return res
    reasons = [] if res.message.endswith("a propeller speed outside its limits") else [res.message]
    reasons = [r.removeprefix("not valid: ") for r in reasons]
    end_r = mission.waypoints[-1].radius
    if end_r < plan.POSITION_TOL_M and np.max(res.terminal_position_error_m) > end_r:
        reasons.append(f"the end is {np.max(res.terminal_position_error_m):.3g} m from the last way-point "
                       f"(radius {end_r:g} m)")
    if res.waypoint_error_m is not None:
        r = np.array([w.radius for w in mission.waypoints[:-1]])
        worst = np.maximum(res.waypoint_error_m, res.waypoint_error_resim_m) - r
        if np.any(worst > 0):
            j = int(np.argmax(worst))
            reasons.append(f"way-point {j + 1} missed by {worst[j]:.3g} m (radius {r[j]:g} m)")
    if "formation_grid" in mt:
        e = max(float(mt["formation_grid"]), float(mt["formation_resim"]))
        if e > mission.formation.tolerance:
            reasons.append(f"formation error {e:.3g} m > tolerance {mission.formation.tolerance:g} m")
    if not reasons:
        reasons.append("a propeller speed outside its limits or a way-point heading off by more than "
                       f"{HEADING_TOL_DEG:g} deg")
    res.message = "not valid: " + "; ".join(reasons)
    return res


def _run_one(mission, T, objective, *, search, clock, smooth=False, start=None, rates=None, T_bounds=None):
    st = structure_of(mission, time_free=T_bounds is not None)
    prob = _problem(mission, T, objective, smooth, rates, T_bounds)
    g = guess(mission, T) if start is None else start
    if T_bounds is not None:  # mintime's schedule, the mission's regulator (see route_time_options)
        opts = route_time_options(mission)
    else:
        opts = build.options(mission, search=search)
    # the solve and the verification, compiled at once in two threads (plan.start_single)
    out, (compile_s, run_s) = programs.run_single([(programs.solve_program, (prob, g, programs.no_pruning(prob, opts)),
                                                  dict(options=opts)),
                                                (_verify_program, (prob, None), dict(structure=st))])
    clock["compile"] = clock.get("compile", 0.0) + compile_s
    clock["solve"] = clock.get("solve", 0.0) + run_s
    return out


def _run_batch(mission, Ts, objective, *, clock):
    st = structure_of(mission)
    probs = [_problem(mission, float(T), objective) for T in Ts]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *probs)
    gs = [guess(mission, float(T)) for T in Ts]
    gx, gu = jnp.stack([g[0] for g in gs]), jnp.stack([g[1] for g in gs])
    opts = build.options(mission, search=True)
    args = (stacked, gx, gu)
    exe, compile_s = programs.compiled(_batch, args, dict(structure=st, options=opts))
    t0 = time.perf_counter()
    out = exe(*args)
    jax.block_until_ready(out)
    clock["compile"] = clock.get("compile", 0.0) + compile_s
    clock["solve"] = clock.get("solve", 0.0) + time.perf_counter() - t0
    return out


def solve_route_energy(mission: Mission, T: Optional[float] = None) -> plan.MissionResult:
    """Minimum energy over the whole route at the final time ``T`` (default ``mission.T``), verified."""
    T = check_number("T", mission.T if T is None else T, positive=True)
    check_memory(mission)
    clock = {}
    out = _run_one(mission, T, "energy", search=False, clock=clock)
    return _result(mission, "energy", T, out, (clock["compile"], clock["solve"]))


def _smooth(mission, T, out, clock):
    """The found minimum-time plan re-solved with the smoothing terms: ``(out, solves, note)``.

    The search itself runs without them (:func:`route_params` ``smooth=False``): they
    slow each solve down (more iterations), and inside the search's capped iterations
    that can turn a T that fits into one that fails, raising the minimum time (13 % on
    a V formation round a triangle).  So the search finds the shortest T as before,
    then one solve at that T (the full ``max_iter``, from the search's plan) swaps the
    heading wiggles for a smooth turn; its plan is kept if valid, else the search's is
    (with a note).  Nothing is re-solved for an invalid plan or zero weights.
    """
    tun = mission.tuning
    if not bool(out[2]["valid"]) or (tun.time_yaw_rate_weight == 0.0 and tun.time_alignment_weight == 0.0):
        return out, 0, ""
    sol = out[0]
    rates = leg_rates(sol.theta) if sol.theta else None
    new = _run_one(mission, T, "time", search=False, clock=clock, smooth=True, start=(sol.x, sol.u), rates=rates)
    if bool(new[2]["valid"]):
        return new, 1, ""
    return out, 1, " (the smoothing re-solve at this T was not valid: the search's plan)"


def route_time_options(mission: Mission):
    """The options of a route's one-solve minimum time: :func:`.mintime.time_options` (its barrier
    schedule and tolerances) with the mission's own regulator input weight ``R_r``.  Its tighter
    ``R_r = 3e-4`` made the projection of Example 4's guess diverge at once; with the mission's
    1e-2 the solve converges in 75 iterations."""
    from pronto_jax.missions.mintime import time_options

    return time_options(mission).replace(R_r=build.options(mission).R_r)


def solve_route_free_time(mission: Mission, *, T_bounds=None) -> plan.MissionResult:
    """Minimum time of the whole route in one solve: its time scale free (:func:`build_route`
    with ``T_bounds``, default the mission's), from the route's guess at the middle of the
    bounds, with the smoothing terms of :func:`route_params`; verified, ``solves = 1``."""
    lo, hi = (float(v) for v in (mission.T_bounds if T_bounds is None else T_bounds))
    check_memory(mission)
    T0 = 0.5 * (lo + hi)
    clock = {}
    out = _run_one(mission, T0, "time", search=False, clock=clock, smooth=True, T_bounds=(lo, hi))
    T_star = T0 * math.exp(float(out[0].theta[TIME_SCALE]))
    res = _result(mission, "time", T_star, out, (clock["compile"], clock["solve"]), solves=1)
    from pronto_jax.missions.mintime import BOUND_NOTE
    if T_star < lo + BOUND_NOTE * (hi - lo):
        res.message += search.lower_bound_note(lo)
    return res


def solve_route_time(mission: Mission, *, T_bounds=None, batch: int = plan.DEFAULT_BATCH,
                     strategy: str = "free") -> plan.MissionResult:
    """Minimum time of the whole route in ``T_bounds`` (default the mission's).

    ``strategy="free"`` (the default): one solve with the route's time scale free
    (:func:`solve_route_free_time`); if its plan is not valid, the bisection search below runs
    and its plan is reported (``solves`` counts both, the message says so).  ``"bisect"``,
    ``"batch"``, ``"auto"``: the smallest valid T by a search.  The search of :func:`plan.search_time` (the same coarse grid of ``batch`` values and
    resolution ``(hi − lo) / ((batch − 1) batch)``), each T solved from the route's own
    guess: ``"bisect"`` one solve at a time, ``"batch"`` ``vmap``-ed batches of problems
    (the passage times are data of each T's problem).  The search's running cost is
    the plain one; the plan at the T found is then re-solved with the smoothing terms
    (:func:`_smooth`).
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    how = plan.search_strategy(strategy)
    if how == "free":
        res = solve_route_free_time(mission, T_bounds=T_bounds)
        if res.valid:
            return res
        searched = solve_route_time(mission, T_bounds=T_bounds, batch=batch, strategy="auto")
        searched.solves += 1
        searched.compile_seconds += res.compile_seconds
        searched.solve_seconds += res.solve_seconds
        searched.message += f" (the free-time solve gave T = {res.T:.4g} s, {res.message}; bisection search used)"
        return searched
    lo, hi = mission.T_bounds if T_bounds is None else T_bounds
    lo, hi = float(lo), float(hi)
    check_memory(mission, batch=batch if how == "batch" else 1)
    clock = {"compile": 0.0, "solve": 0.0}
    searched = []  # (T, valid)

    def pick(out, i):
        return jax.tree.map(lambda a: a[i], out)

    def done(T, out, note=""):
        Ts, ok = zip(*searched)
        out, extra, note2 = _smooth(mission, T, out, clock)
        res = _result(mission, "time", T, out, (clock["compile"], clock["solve"]),
                      searched_T=np.asarray(Ts), searched_valid=np.asarray(ok), solves=len(Ts) + extra)
        res.message += note + note2
        return res

    Ts1 = np.linspace(lo, hi, batch)
    best, i = None, None
    if how == "batch":
        out1 = _run_batch(mission, Ts1, "time", clock=clock)
        ok1 = np.asarray(out1[2]["valid"])
        searched.extend(zip(Ts1.tolist(), ok1.tolist()))
        if not ok1.any():
            res = done(float(Ts1[-1]), pick(out1, batch - 1))
            res.message = search.no_valid_plan(lo, hi, res.message)
            return res
        i = int(np.argmax(ok1))
        best, T_best = pick(out1, i), float(Ts1[i])
        if i > 0:
            Ts2 = np.linspace(Ts1[i - 1], Ts1[i], batch + 1)[1:]
            out2 = _run_batch(mission, Ts2, "time", clock=clock)
            ok2 = np.asarray(out2[2]["valid"])
            searched.extend(zip(Ts2.tolist(), ok2.tolist()))
            if ok2.any():
                j = int(np.argmax(ok2))
                best, T_best = pick(out2, j), float(Ts2[j])
        return done(T_best, best, search.lower_bound_note(lo) if i == 0 else "")

    def at(T):
        out = _run_one(mission, T, "time", search=True, clock=clock)
        ok = bool(out[2]["valid"])
        searched.append((T, ok))
        return out, ok

    return plan.searched_result(plan.bisect_search(at, lo, hi, batch), done, lo, hi)


def solve_route(mission: Mission, *, strategy: str = "free", batch: int = plan.DEFAULT_BATCH) -> plan.MissionResult:
    """The route of ``mission`` as its objective says: minimum time in ``T_bounds`` or minimum
    energy at ``T`` (both the whole route's)."""
    if not mission.waypoints:
        raise ValueError("waypoints: a route needs at least one way-point")
    if mission.objective == "time":
        return solve_route_time(mission, strategy=strategy, batch=batch)
    return solve_route_energy(mission)
