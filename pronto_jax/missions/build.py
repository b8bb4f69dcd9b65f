"""From a :class:`Mission` to a PRONTO :class:`pronto_jax.Problem` (stacked vehicles).

State ``X = (x_1, …, x_V)`` with each ``x_i = (x, y, ψ, u_r, v_r, r)``, inputs
``U = (n_ps,1, n_sb,1, …)``.  The per-vehicle Medusa dynamics are evaluated with
``vmap`` over the vehicles (one parameter set each: heterogeneous fleets), so the
stacked dynamics are separable by vehicle (``Problem.separable``, :func:`vehicle_blocks`).

    l = w_E Σ_i P_i(u_i) / 1000  +  w_F Σ_{i≠leader} ‖p_i − p_w,i‖²     (kW; formation eqs. 32-35)
    m = Σ_i w_p ‖p_i(T) − p_goal,i‖² + w_ψ · 2 (1 − cos(ψ_i(T) − ψ_goal,i))
    c = [propeller speeds (2V), obstacles (V·O, hockey stick), pairs (V(V−1)/2, hockey stick)]

obstacle:  ‖p_i − c_o‖² / D_obs² − 1 ≥ 0   (thesis eq. 29), D_obs = radius + safety
pairs:     ‖p_i − p_j‖² / D_v² − 1 ≥ 0     (thesis eq. 31)
links:     1 − ‖p_a − p_b‖² / R² ≥ 0       (communication range R, :mod:`.comms`; after the land rows)

Pair culling (``tuning.cull_distance``, :func:`kept_pairs`): a fleet whose guess paths keep some
pairs far apart constrains only the others, as rows ``S p`` (``params["pair_S"]``, the kept
pairs padded to :data:`comms.PAIR_BUCKETS`); the structure then holds their row count.

The functions depend only on the mission's *structure* (number of vehicles and
obstacles, collision constraints, the formation leader, the current function):
they are cached, so every mission of one structure shares one compiled solve;
all numbers (goals, obstacle positions, weights, vehicle parameters, current
strength, x0, T) are data.

Obstacle buckets: the obstacle list is padded to the next of :data:`OBSTACLE_BUCKETS`
(2-4 obstacles to 4, 5-8 to 8, ...; none and one stay as they are) with inactive rows, so that
missions that differ only in their number of obstacles share one compiled program.
An inactive row's constraint is the constant :data:`INACTIVE_CONSTRAINT` whatever the
plan: through the hockey stick it is ``tanh(1e3) = 1`` exactly and its barrier term
``−log 1 = 0`` exactly, with zero derivatives, so the optimum is that of the real
obstacles alone (to rounding).  ``params["obstacle_active"]`` (1.0 / 0.0 per row) marks
the real ones; the mission keeps the real list, and results, metrics and plots see only
it.  ``PRONTO_JAX_PAD_OBSTACLES=0`` (or ``pad=False``) turns the padding off.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem
from pronto_jax.runtime import exec_cache, memory
from pronto_jax.ocean.values import current_at
from pronto_jax.vehicles import medusa
from pronto_jax.missions import comms
from pronto_jax.missions.spec import Mission, formation_places

NX, NU = medusa.N_STATES, medusa.N_INPUTS


#: Obstacle counts are padded up to the first of these (then to multiples of the last).  One
#: obstacle stays one: padding it to 4 made Example 2's warm solve about 8 % slower (three
#: inactive rows per step), and single-obstacle missions are the common case.
OBSTACLE_BUCKETS = (1, 4, 8, 16, 32)
#: The constraint value of an inactive (padding) obstacle row: σ(1e3) = tanh(1e3) is 1.0 in
#: float64, and the barrier of 1 is −log 1 = 0 (for δ < 1), so the row costs exactly nothing.
INACTIVE_CONSTRAINT = 1e3


def padding_enabled(pad=None) -> bool:
    """Whether obstacle lists are padded: ``pad`` if given, else ``PRONTO_JAX_PAD_OBSTACLES`` (default on)."""
    if pad is not None:
        return bool(pad)
    return os.environ.get("PRONTO_JAX_PAD_OBSTACLES", "1").strip().lower() not in ("0", "off", "false", "no")


def obstacle_bucket(n: int, pad=None) -> int:
    """The padded obstacle count of a mission with ``n`` obstacles (``n`` itself without padding)."""
    if n == 0 or not padding_enabled(pad):
        return n
    for b in OBSTACLE_BUCKETS:
        if n <= b:
            return b
    last = OBSTACLE_BUCKETS[-1]
    return last * math.ceil(n / last)


class Structure(NamedTuple):
    """The static shape of a mission problem (the jit cache key).

    ``n_obstacles`` is the padded count (:func:`obstacle_bucket`); the real count is
    ``len(mission.obstacles)``."""

    n_vehicles: int
    n_obstacles: int
    collisions: bool
    leader: Optional[int]  # formation leader, None without a formation
    current_fn: object
    land: bool = False  # a gridded current with land: keep land_safety off it
    tracks: tuple = ()  # indices of the obstacles that follow a track (the others move at constant velocity)
    pair_rows: Optional[int] = None  # culled pairs (comms.kept_pairs): separation rows as data; None: every pair
    link_rows: int = 0  # communication links (comms.links), after the land rows
    vessels: int = 0  # support vessels the links reach


def pairs(V: int):
    """Index pairs (i, j), i < j."""
    return [(i, j) for i in range(V) for j in range(i + 1, V)]


def _split(X, U, V):
    return X.reshape(V, NX), U.reshape(V, NU)


@functools.lru_cache(maxsize=None)
def functions(structure: Structure):
    """``(f, l, m, c, hockey_mask)`` for a mission structure (cached: shared compiles)."""
    V, O, collide, leader, current_fn = structure[:5]
    land, tracks = structure.land, structure.tracks
    dyn = medusa.make_dynamics(current_fn)
    culled = collide and structure.pair_rows is not None  # the kept pairs' rows, selected by data
    P = pairs(V) if collide and not culled else []
    n_pairs = structure.pair_rows if culled else len(P)
    L, K = structure.link_rows, structure.vessels
    pi, pj = np.array([p[0] for p in P], dtype=int), np.array([p[1] for p in P], dtype=int)
    followers = np.array([i for i in range(V) if i != leader], dtype=int)

    def f(X, U, t, p):
        x, u = _split(X, U, V)
        single = lambda xi, ui, vp: dyn(xi, ui, t, {"vehicle": vp, "current": p["current"]})
        return jax.vmap(single)(x, u, p["vehicles"]).reshape(-1)

    def l(X, U, t, p):
        x, u = _split(X, U, V)
        power_kw = jnp.sum(jax.vmap(medusa.power)(u, p["vehicles"])) / 1000.0
        val = p["energy_weight"] * power_kw
        if "time_weight" in p:  # a free-T problem (missions.mintime): w_T per second, Σ h w_T = w_T T
            val = val + p["time_weight"]
        if leader is not None:
            target = formation_places(x[leader, :3], p["offsets"])  # pose (x, y, ψ): the first 3 states
            err = x[followers][:, :2] - target[followers]
            val = val + p["formation_weight"] * jnp.sum(err * err)
        return val

    def m(X, p):
        x = X.reshape(V, NX)
        dp = x[:, :2] - p["goal"][:, :2]
        dpsi = x[:, medusa.IPSI] - p["goal"][:, 2]
        return jnp.sum(p["w_pos"] * jnp.sum(dp * dp, axis=1) + p["w_head"] * 2.0 * (1.0 - jnp.cos(dpsi)))

    def c(X, U, t, p):
        x, u = _split(X, U, V)
        parts = [jax.vmap(medusa.propeller_constraint)(u, p["vehicles"]).reshape(-1)]
        if O:
            ob = p["obstacles"]  # (O, 3): cx, cy, D_obs; rows past the real obstacles are padding
            d = x[:, None, :2] - obstacle_centres(t, p, tracks)[None, :, :]
            dist = jnp.sum(d * d, axis=-1) / ob[None, :, 2] ** 2 - 1.0
            parts.append(jnp.where(p["obstacle_active"][None, :] > 0.5, dist, INACTIVE_CONSTRAINT).reshape(-1))
        if P:
            d = x[pi, :2] - x[pj, :2]
            parts.append(jnp.sum(d * d, axis=-1) / p["D_v"] ** 2 - 1.0)
        elif n_pairs:
            parts.append(comms.pair_values(x[:, :2], p, INACTIVE_CONSTRAINT))
        if land:
            parts.append(land_constraint(x[:, :2], p))
        if L:
            parts.append(comms.link_values(x[:, :2], t, p, K, INACTIVE_CONSTRAINT))
        return jnp.concatenate(parts)

    hockey = (False,) * (2 * V) + (True,) * (V * O + n_pairs + (V if land else 0) + L)
    try:  # stable names for the executable cache: these closures are fixed by the structure
        tag = f"pronto_jax.missions.build.functions[{exec_cache.describe(structure)}]"
        for fn, name in ((f, "f"), (l, "l"), (m, "m"), (c, "c")):
            fn.__pronto_key__ = f"{tag}.{name}"
    except exec_cache.Uncacheable:  # e.g. a user's own current field: traced in every process
        pass
    return f, l, m, c, hockey


@functools.lru_cache(maxsize=None)
def terminal_constraints(n_vehicles: int):
    """``g(X, p) -> (2V,)``: every vehicle's final pose within the tolerances, feasible where ``>= 0``.

    ``1 − ‖p_i − p_goal,i‖² / r²`` (``r = p["tol_pos"]`` m) and
    ``(cos(ψ_i − ψ_goal,i) − cos ψ_tol) / (1 − cos ψ_tol)`` (``ψ_tol = p["tol_head"]`` rad):
    both 1 on the goal and 0 on the tolerance.
    """
    V = n_vehicles

    def g(X, p):
        x = X.reshape(V, NX)
        dp = x[:, :2] - p["goal"][:, :2]
        pos = 1.0 - jnp.sum(dp * dp, axis=1) / p["tol_pos"] ** 2
        ct = jnp.cos(p["tol_head"])
        head = (jnp.cos(x[:, medusa.IPSI] - p["goal"][:, 2]) - ct) / (1.0 - ct)
        return jnp.concatenate([pos, head])

    g.__pronto_key__ = f"pronto_jax.missions.build.terminal_constraints[{V}]"  # the executable cache's name
    return g


def obstacle_centres(t, p, tracks=()):
    """Obstacle centres ``(O, 2)`` at time ``t``: ``center + t velocity``, or the track's position."""
    ob = p["obstacles"]
    centres = ob[:, :2] + t * p["obstacle_velocity"] if "obstacle_velocity" in p else ob[:, :2]
    for k, j in enumerate(tracks):
        from pronto_jax.ocean.fields import track_position
        centres = centres.at[j].set(track_position(p["tracks"][k], t))
    return centres


def land_constraint(pos, p):
    """``(d_land(p_i) − land_safety) / scale`` per vehicle ``(V,)``: ≥ 0 keeps land_safety off land.

    ``d_land`` is the signed distance to land of the gridded current (:func:`pronto_jax.ocean.fields.land_distance`);
    ``scale`` (the grid spacing) makes one grid cell of clearance order one, as the hockey stick expects."""
    from pronto_jax.ocean.fields import land_distance
    d = land_distance(pos[:, 0], pos[:, 1], p["current"])
    return (d - p["land_safety"]) / p["land_scale"]


def check_memory(mission: Mission, *, batch: int = 1) -> int:
    """Raise ``ValueError`` naming ``N`` if ``batch`` simultaneous solves of ``mission`` (a batched
    T search solves ``batch`` at once) cannot fit in the memory available now
    (:func:`pronto_jax.runtime.memory.check_fits`); returns the estimate (bytes).

    Made from the mission's sizes alone, before any array is built or anything compiled.
    """
    st = structure_of(mission)
    V = st.n_vehicles
    k = len(functions(st)[4])  # one hockey-stick flag per constraint
    return memory.check_fits(mission.N, NX * V, NU * V, k, batch=batch)


def structure_of(mission: Mission, *, pad=None) -> Structure:
    """The structure of ``mission``, its obstacles padded to their bucket (``pad``: see
    :func:`padding_enabled`)."""
    leader = mission.formation.leader if mission.formation is not None else None
    collide = mission.vehicle_distance is not None and mission.n_vehicles > 1
    field = mission.current.field
    tracks = tuple(j for j, o in enumerate(mission.obstacles) if o.track is not None)
    kept = kept_pairs(mission) if collide else None
    comm = mission.communication
    return Structure(mission.n_vehicles, obstacle_bucket(len(mission.obstacles), pad), collide, leader,
                     mission.current.fn, land=field is not None and field.has_land, tracks=tracks,
                     pair_rows=None if kept is None else comms.pair_bucket(len(kept)),
                     link_rows=comms.n_links(mission), vessels=len(comm.vessels) if comm is not None else 0)


def _memo(mission: Mission, name: str, make):
    """``make()`` once per mission object (kept on it: a Mission is frozen, and these depend only on
    its fields; ``Mission.replace`` makes a new object)."""
    got = mission.__dict__.get(name)
    if got is None:
        got = (make(),)
        object.__setattr__(mission, name, got)
    return got[0]


def guess_paths(mission: Mission):
    """``(t (K,), positions (K, V, 2))``: the default guess's paths (:func:`comms.guess_paths`,
    with :func:`lateral_offsets`' bumps, timed with ``mission.T`` or the middle of its bounds)."""
    def make():
        starts = np.array([v.start for v in mission.vehicles], dtype=float)
        goals = np.array([v.goal for v in mission.vehicles], dtype=float)
        bumps = lateral_offsets(mission, starts, goals, T_ref=comms.reference_T(mission))
        return comms.guess_paths(mission, bumps)
    return _memo(mission, "_guess_paths", make)


def kept_pairs(mission: Mission):
    """The vehicle pairs kept as separation constraints (:func:`comms.kept_pairs` on the default
    guess's paths), or None for every pair."""
    return _memo(mission, "_kept_pairs", lambda: comms.kept_pairs(mission, guess_paths(mission)))


def mission_links(mission: Mission) -> tuple:
    """The communication links (:class:`comms.Link`) the plan keeps: :func:`comms.links` on the
    default guess's paths (empty without communication)."""
    if mission.communication is None:
        return ()
    return _memo(mission, "_links", lambda: comms.links(mission, guess_paths(mission)))


def stack_params(params_list):
    """Stack per-vehicle parameter pytrees along a leading vehicle axis."""
    return jax.tree.map(lambda *a: jnp.asarray(np.stack([np.asarray(v, dtype=np.float64) for v in a])), *params_list)


def mission_params(mission: Mission, *, objective: Optional[str] = None, goals=None, pad=None) -> dict:
    """The data of the mission problem (a pytree of float64 arrays), the obstacles padded to
    their bucket with inactive rows (centre 0, D_obs 1, ``obstacle_active`` 0)."""
    tun = mission.tuning
    objective = objective or mission.objective
    goal = np.array([v.goal for v in mission.vehicles], dtype=float) if goals is None else goals
    p = {
        "vehicles": stack_params([v.params for v in mission.vehicles]),
        "current": mission.current.params,
        "goal": jnp.asarray(goal, dtype=jnp.float64),
        "w_pos": jnp.asarray(tun.terminal_position, dtype=jnp.float64),
        "plan_margin": jnp.asarray(tun.plan_margin, dtype=jnp.float64),
        "w_head": jnp.asarray(tun.terminal_heading, dtype=jnp.float64),
        "energy_weight": jnp.asarray(tun.energy_weight if objective == "energy" else tun.time_energy_weight,
                                     dtype=jnp.float64),
    }
    if mission.obstacles:
        n = len(mission.obstacles)
        rows = np.zeros((obstacle_bucket(n, pad), 3))
        rows[:, 2] = 1.0
        rows[:n] = [[*o.center, o.clearance_radius + tun.plan_margin] for o in mission.obstacles]
        p["obstacles"] = jnp.asarray(rows, dtype=jnp.float64)
        p["obstacle_active"] = jnp.asarray(np.arange(rows.shape[0]) < n, dtype=jnp.float64)
        if any(o.moving for o in mission.obstacles):
            vel = np.zeros((rows.shape[0], 2))  # padding rows stand still
            vel[:n] = [o.velocity for o in mission.obstacles]
            p["obstacle_velocity"] = jnp.asarray(vel, dtype=jnp.float64)
            tracks = [o.track for o in mission.obstacles if o.track is not None]
            if tracks:
                from pronto_jax.ocean.fields import track_interpolator
                p["tracks"] = tuple(track_interpolator(tr) for tr in tracks)
    field = mission.current.field
    if field is not None and field.has_land:
        p["land_safety"] = jnp.asarray(mission.land_safety + tun.plan_margin, dtype=jnp.float64)
        p["land_scale"] = jnp.asarray(max(np.mean(np.diff(field.x)), np.mean(np.diff(field.y))), dtype=jnp.float64)
    if mission.vehicle_distance is not None and mission.n_vehicles > 1:
        p["D_v"] = jnp.asarray(mission.vehicle_distance + tun.plan_margin, dtype=jnp.float64)
        kept = kept_pairs(mission)
        if kept is not None:
            p.update(comms.pair_params(mission.n_vehicles, kept, comms.pair_bucket(len(kept))))
    if mission.communication is not None:
        p.update(comms.link_params(mission, mission_links(mission), tun.plan_margin))
    if mission.formation is not None:
        p["offsets"] = jnp.asarray(mission.formation.offsets, dtype=jnp.float64)
        p["formation_weight"] = jnp.asarray(mission.formation.weight, dtype=jnp.float64)
    return p


def initial_state(mission: Mission) -> np.ndarray:
    """Stacked x0: every vehicle at its start pose, at rest."""
    x0 = np.zeros((mission.n_vehicles, NX))
    for i, v in enumerate(mission.vehicles):
        x0[i, :3] = v.start
    return x0.reshape(-1)


def build_problem(mission: Mission, T=None, *, x0=None, objective=None, goals=None, pad=None) -> Problem:
    """The PRONTO problem of ``mission`` at final time ``T`` (default ``mission.T``); ``pad``:
    obstacle padding (:func:`padding_enabled`)."""
    st = structure_of(mission, pad=pad)
    f, l, m, c, hockey = functions(st)
    T = mission.T if T is None else T
    if T is None:
        raise ValueError("T: the final time is needed to build a mission problem")
    if not isinstance(T, jax.core.Tracer):
        check_step(mission, float(T), x0=x0, goals=goals)
    x0 = initial_state(mission) if x0 is None else x0
    return Problem(f, l, m, x0, T, mission.N, mission_params(mission, objective=objective, goals=goals, pad=pad),
                   constraints=c, n_inputs=NU * mission.n_vehicles, hockey_stick=hockey,
                   separable=vehicle_blocks(mission.n_vehicles) if mission.n_vehicles > 1 else None)


def check_step(mission: Mission, T: float, *, x0=None, goals=None) -> float:
    """Refuse a grid step ``T / N`` at which the RK4 step map is unstable for the vehicles.

    The Medusa's hull modes (surge, sway and yaw damping, thrust, Munk coupling) decay at
    up to a few 1/s (:func:`pronto_jax.vehicles.medusa.velocity_modes`); one RK4 step of
    ``h`` multiplies a mode ``λ`` by ``R(hλ)``, which exceeds 1 in size once ``h |λ|`` passes
    about 2.8 (:func:`pronto_jax.core.discretize.stable_step`).  Beyond that the discrete
    dynamics, which PRONTO optimises exactly, blow up where the vehicle does not: the
    projected guess diverges at iteration 0 and no plan is found.  The modes are taken
    along the initial guess at this ``T`` (the speeds and propeller rates the plan needs).
    Returns the longest stable step (s); raises ValueError naming ``N``.
    """
    from pronto_jax.core import discretize

    N = mission.N
    h = T / N
    check_memory(mission)  # before the guess over the grid is built: a grid too large is refused first
    if x0 is not None and not np.all(np.isfinite(np.asarray(x0, dtype=float))):
        raise ValueError("x0: expected finite values (an initial state for every vehicle)")
    gx, gu = guess(mission, T, x0=x0, goals=goals)
    every = max(1, N // 1000)  # the modes vary along the path, not from step to step
    gx, gu = np.asarray(gx)[:-1:every], np.asarray(gu)[::every]
    lam = [medusa.velocity_modes(gx[:, NX * i:NX * (i + 1)], gu[:, NU * i:NU * (i + 1)], v.params)
           for i, v in enumerate(mission.vehicles)]
    lam = np.concatenate([a.ravel() for a in lam])
    h_max = discretize.stable_step(lam, "rk4")
    if h > h_max:
        rate = float(np.max(-lam.real))
        raise ValueError(
            f"N: the grid step T/N = {T:g} s / {N} = {h:.3g} s is too long: the vehicles' fastest "
            f"mode along the route decays at {rate:.3g} 1/s, and RK4 steps longer than {h_max:.3g} s "
            f"make it grow (the discrete dynamics blow up); use N >= {math.ceil(2.0 * T / h_max)} "
            f"(a step of at most half the limit: the plan may move faster than its guess)")
    return h_max


@functools.lru_cache(maxsize=None)
def vehicle_blocks(V: int):
    """``Problem.separable`` of a stacked fleet: vehicle i owns states 6i…6i+5 and inputs 2i, 2i+1.

    Exact because the stacked ``f`` (see :func:`functions`) is a ``vmap`` of one
    vehicle's dynamics over its own ``(x_i, u_i)``; the current is evaluated at the
    vehicle's own position.  Vehicles interact only through the costs (formation) and
    constraints (collisions), never through ``f``.  (A single vehicle is one dense
    block: :func:`build_problem` declares nothing then, as it would gain nothing.)
    """
    return tuple((tuple(range(NX * i, NX * (i + 1))), tuple(range(NU * i, NU * (i + 1)))) for i in range(V))


def options(mission: Mission, *, search: bool = False) -> Options:
    """Solver options of the mission (``search``: the capped iterations of a T search)."""
    tun = mission.tuning
    V = mission.n_vehicles
    q = tuple(float(v) for v in tun.Q_r) * V  # tuples: Options stays hashable (a jit static argument)
    return Options(Q_r=q, R_r=tun.R_r, P_r1=q,
                   eps_start=tun.eps_start, eps_end=tun.eps_end, delta_start=tun.delta_start,
                   delta_end=tun.delta_end, barrier_stages=tun.barrier_stages,
                   max_iter=tun.search_max_iter if search else tun.max_iter)


#: A coarse-to-fine start needs at least this many coarse steps (:func:`coarse_factor`).
COARSE_MIN_STEPS = 80


def coarse_factor(mission: Mission, N: Optional[int] = None, *, T: Optional[float] = None, x0=None,
                  goals=None) -> int:
    """The coarse-to-fine factor of a fixed-T plan of ``mission`` (``N``: default the mission's):
    the largest ``k <= tuning.coarse`` dividing ``N`` with ``N / k >= COARSE_MIN_STEPS`` and,
    given ``T`` (and the plan's ``x0``, ``goals``), a coarse step ``k T / N`` within half the
    RK4 stability limit of :func:`check_step` (as the full grid's advice asks); else 1.

    The coarse solve (N/k steps) and a few full-grid iterations at the last barrier stage
    reach the full grid's optimum (to the solver's tolerance) in less time once compiled; a
    grid shorter than that cannot resolve the mission.  ``tuning.coarse = 1`` gives 1.
    """
    N = mission.N if N is None else int(N)
    top = int(mission.tuning.coarse)
    ks = [k for k in range(2, top + 1) if N % k == 0 and N // k >= COARSE_MIN_STEPS]
    if ks and T is not None:
        h_max = check_step(mission, float(T), x0=x0, goals=goals)
        ks = [k for k in ks if k * float(T) / N <= 0.5 * h_max]
    return max(ks or [1])


# -- initial guesses ---------------------------------------------------------------------------
def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def lateral_offsets(mission: Mission, starts=None, goals=None, T_ref=None):
    """Per-vehicle lateral bump ``(amplitude m, centre s0, width)`` of the guess path.

    Positive amplitude is to the vehicle's own starboard side.  A vehicle whose
    straight path would meet another's head-on (closer than 1.5 D_v) is offset
    to starboard; one whose path crosses an obstacle's safety circle goes round
    the side away from the obstacle's centre.  A moving obstacle is taken where it
    is when the vehicle, flying its straight path in ``T_ref`` s, comes closest to
    it, and is passed behind (on the side it moves away from).
    """
    V = mission.n_vehicles
    starts = np.array([v.start for v in mission.vehicles]) if starts is None else np.asarray(starts)
    goals = np.array([v.goal for v in mission.vehicles]) if goals is None else np.asarray(goals)
    bumps = [[] for _ in range(V)]
    s = np.linspace(0.0, 1.0, 201)
    paths = starts[:, None, :2] + s[None, :, None] * (goals[:, None, :2] - starts[:, None, :2])
    if mission.vehicle_distance is not None:
        Dv = mission.vehicle_distance
        for i, j in pairs(V):
            gap = np.linalg.norm(paths[i] - paths[j], axis=1)
            if gap.min() < 1.5 * Dv:
                k = int(np.argmin(gap))
                bumps[i].append((1.5 * Dv, s[k], 0.35))
                bumps[j].append((1.5 * Dv, s[k], 0.35))
    for i in range(V):
        d = goals[i, :2] - starts[i, :2]
        L = float(np.linalg.norm(d))
        if L < 1e-9:
            continue
        e = d / L
        stbd = np.array([-e[1], e[0]])  # heading (cos ψ, sin ψ) -> starboard (−sin ψ, cos ψ)
        for o in mission.obstacles:
            centre = np.asarray(o.center)
            if o.moving and T_ref is not None:
                oc = o.position(s * T_ref)
                k = int(np.argmin(np.linalg.norm(paths[i] - oc, axis=1)))
                centre = oc[k]
            rel = centre - starts[i, :2]
            along = float(rel @ e)
            lat = float(rel @ stbd)  # obstacle centre to starboard when > 0
            if -o.clearance_radius < along < L + o.clearance_radius and abs(lat) < 1.3 * o.clearance_radius:
                side = -1.0 if lat > 0 else 1.0
                if o.moving and T_ref is not None:
                    vel = (o.position(s[min(k + 1, s.size - 1)] * T_ref) - o.position(s[max(k - 1, 0)] * T_ref))
                    if abs(float(vel @ stbd)) > 1e-9:
                        side = -1.0 if float(vel @ stbd) > 0 else 1.0  # behind it
                        lat = 0.0
                amp = side * (1.3 * o.clearance_radius + abs(lat))
                width = max(2.0 * o.clearance_radius / L, 0.08)
                bumps[i].append((amp, min(max(along / L, 0.05), 0.95), width))
    _land_offsets(mission, starts, goals, paths, s, bumps)
    return bumps


def _land_offsets(mission: Mission, starts, goals, paths, s, bumps):
    """Bumps that take a straight path crossing land (a gridded current's NaN cells) round it:
    the smallest bump, to either side, whose path keeps land_safety + 2 m off land (on a linear
    interpolation of the signed distance; a guess needs no more).  Of :func:`land_crossings`,
    the side of the smaller bump (ties: the narrower, then starboard)."""
    for c in land_crossings(mission, starts, goals, paths=paths, s=s):
        if c.default is not None:
            bumps[c.i].append(c.bumps[c.default])


@dataclasses.dataclass(frozen=True)
class LandCrossing:
    """Vehicle ``i``'s straight route crosses land: ``mark`` the point of the route deepest in it
    (the class bits' reference, :func:`pronto_jax.missions.multistart._class_bits`), ``bumps``
    side (+1 starboard, −1 port of the route) -> the smallest lateral bump ``(amplitude, s0, width)``
    that takes the route round the land on that side, or None where none does (as far as a bump of
    the route's length); ``default`` the side the default guess takes (the smaller bump), or None."""

    i: int
    mark: tuple
    bumps: dict
    default: Optional[int]


#: The lateral bumps tried round land, as fractions of the route's length (smallest first), and widths.
LAND_AMPLITUDES = tuple(np.linspace(0.05, 1.0, 40))
LAND_WIDTHS = (0.2, 0.3)


def land_side_bump(sdf, path, s, stbd, L, need, side):
    """The smallest bump ``(amplitude, s0, width)`` (amplitudes :data:`LAND_AMPLITUDES` · L, then
    widths :data:`LAND_WIDTHS`) that keeps ``path (n, 2)`` (a straight route at ``s``) ``need`` off
    land on ``side`` (+1: to starboard ``stbd``), or None; with its search rank ``(amplitude index,
    width index)`` as a second value."""
    d = sdf(path)
    s0 = float(np.clip(s[int(np.argmin(d))], 0.1, 0.9))
    for a, amp in enumerate(LAND_AMPLITUDES):
        for w, width in enumerate(LAND_WIDTHS):
            g = np.exp(-0.5 * ((s - s0) / width) ** 2) * np.sin(np.pi * s)
            if sdf(path + side * amp * L * g[:, None] * stbd[None, :]).min() >= need:
                return (float(side * amp * L), s0, width), (a, w)
    return None, None


def land_crossings(mission: Mission, starts=None, goals=None, *, paths=None, s=None) -> list:
    """The vehicles whose straight routes (``starts``, ``goals``: default the mission's) cross
    land, with the bumps round it on each side (:class:`LandCrossing`); [] without land."""
    field = mission.current.field
    if field is None or not field.has_land:
        return []
    from pronto_jax.ocean.fields import linear_host

    starts = np.array([v.start for v in mission.vehicles], dtype=float) if starts is None else np.asarray(starts)
    goals = np.array([v.goal for v in mission.vehicles], dtype=float) if goals is None else np.asarray(goals)
    if s is None:
        s = np.linspace(0.0, 1.0, 201)
    if paths is None:
        paths = starts[:, None, :2] + s[None, :, None] * (goals[:, None, :2] - starts[:, None, :2])
    sdf = linear_host(field.x, field.y, field.sdf)  # scipy's RegularGridInterpolator, linear, extrapolating
    need = mission.land_safety + 2.0
    out = []
    for i in range(len(paths)):
        d = goals[i, :2] - starts[i, :2]
        L = float(np.linalg.norm(d))
        dist = sdf(paths[i])
        if L < 1e-9 or dist.min() >= need:
            continue
        e = d / L
        stbd = np.array([-e[1], e[0]])
        found = {side: land_side_bump(sdf, paths[i], s, stbd, L, need, side) for side in (1, -1)}
        ranked = sorted((rank + (n,), side) for n, (side, (_, rank)) in enumerate(found.items()) if rank is not None)
        mark = tuple(float(v) for v in paths[i][int(np.argmin(dist))])
        out.append(LandCrossing(i, mark, {side: b for side, (b, _) in found.items()},
                                ranked[0][1] if ranked else None))
    return out


def guess(mission: Mission, T, *, x0=None, goals=None, bumps=None):
    """A guess curve ``(x (N+1, nV), u (N, 2V))`` — straight lines, with bumps — as jnp arrays.

    ``T`` may be traced (the guess is built inside ``vmap`` over T); a concrete ``T`` is
    computed in numpy (no JAX dispatch: each eager JAX operation would compile a small
    program, about 1 s in all of a fresh process's start for Example 1).  ``bumps``: the
    per-vehicle lateral bumps (as :func:`lateral_offsets` returns them) to use instead
    of the default ones (the multi-start's other ways around, :mod:`.multistart`).
    """
    V, N = mission.n_vehicles, mission.N
    xp = jnp if isinstance(T, jax.core.Tracer) else np
    x0 = (initial_state(mission) if x0 is None else np.asarray(x0)).reshape(V, NX)
    goals = np.array([v.goal for v in mission.vehicles]) if goals is None else np.asarray(goals)
    if bumps is None:
        try:  # a concrete T; inside a vmap over T, the mission's own (T or the middle of T_bounds)
            T_ref = float(T)
        except (TypeError, jax.errors.ConcretizationTypeError):
            T_ref = mission.T if mission.T is not None else (
                0.5 * sum(mission.T_bounds) if mission.T_bounds else None)
        bumps = lateral_offsets(mission, x0[:, :3], goals, T_ref=T_ref)
    s = np.linspace(0.0, 1.0, N + 1)
    xs, us = [], []
    for i, veh in enumerate(mission.vehicles):
        d = goals[i, :2] - x0[i, :2]
        L = float(np.linalg.norm(d))
        e = d / L if L > 1e-9 else np.array([math.cos(x0[i, 2]), math.sin(x0[i, 2])])
        stbd = np.array([-e[1], e[0]])
        lat = np.zeros_like(s)
        dlat = np.zeros_like(s)
        for amp, s0, w in bumps[i]:
            g = np.exp(-0.5 * ((s - s0) / w) ** 2) * np.sin(np.pi * s)
            dg = np.gradient(g, s)
            lat += amp * g
            dlat += amp * dg
        pos = x0[i, None, :2] + s[:, None] * d[None, :] + lat[:, None] * stbd[None, :]
        dpos_ds = d[None, :] + dlat[:, None] * stbd[None, :]
        heading = np.arctan2(dpos_ds[:, 1], dpos_ds[:, 0])
        heading = x0[i, 2] + np.unwrap(np.concatenate([[0.0], _wrap(heading - x0[i, 2])]))[1:]
        speed_ground = np.linalg.norm(dpos_ds, axis=1) / T  # m/s along the path
        vc = current_at(mission.current, pos[:, 0], pos[:, 1], s * T, xp)
        hdir = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        u_r = xp.maximum(speed_ground - xp.sum(vc * hdir, axis=1), 0.05)
        xi = xp.stack([xp.asarray(pos[:, 0]), xp.asarray(pos[:, 1]), xp.asarray(heading), u_r,
                       xp.zeros(N + 1), xp.zeros(N + 1)], axis=1)
        xs.append(xi)
        params = veh.params if xp is jnp else jax.tree.map(np.asarray, veh.params)
        us.append(xp.repeat(steady_propeller_speed(u_r[:-1], params, xp=xp)[:, None], 2, axis=1))
    x = xp.stack(xs, axis=1).reshape(N + 1, V * NX)
    u = xp.stack(us, axis=1).reshape(N, V * NU)
    return jnp.asarray(x, dtype=jnp.float64), jnp.asarray(u, dtype=jnp.float64)


def steady_propeller_speed(u_r, params, *, xp=jnp):
    """Propeller speed (rps, both) holding a steady surge ``u_r``: 2 T(n, u_r) = d_u(u_r) u_r
    (``xp``: ``jax.numpy``, or ``numpy`` for numpy arrays and parameters)."""
    p = params
    drag = (-p.X_u - p.X_uu * xp.abs(u_r)) * u_r
    a = p.rho * p.D**4 * p.K_T0
    b = p.rho * p.D**3 * p.K_T1 * u_r
    n = (-b + xp.sqrt(b * b + 2.0 * a * drag)) / (2.0 * a)
    return xp.clip(n, p.n_min + 2.0, p.n_max - 2.0)
