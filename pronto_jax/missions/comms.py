"""Fleets that keep in touch, and pairs constrained only where they meet.

Communication (``Mission.communication``, :class:`pronto_jax.missions.spec.Communication`):
every *link* that must hold is a state constraint of the plan, in the log barrier like the
obstacles and the vehicle separation (:mod:`pronto_jax.missions.build`)::

    link (a, b):   1 − ‖p_a − p_b‖² / R² ≥ 0      R = range_m − plan_margin

where ``b`` is another vehicle or a support vessel at its position on its track at the time
(a C² cubic spline, as a moving obstacle's).  A link with a window (``during = [t0, t1]``) is
that constraint for ``t0 ≤ t ≤ t1`` and the constant :data:`build.INACTIVE_CONSTRAINT` (no cost,
no derivatives) outside it.  Which links:

* ``graph = "pairs"``: the listed pairs of vehicles;
* ``graph = "vessels"``: each vehicle to one support vessel, the one its guess path stays
  closest to (the smallest largest distance in the window); with one vessel, that one;
* ``graph = "connected"``: the fleet stays connected.  Connectivity itself is not smooth (which
  links are in range changes discretely), so the plan keeps a *spanning tree* of links: V − 1
  links chosen on the guess paths as the minimum spanning tree of the pairs' largest distance
  over the window (:func:`spanning_tree`; it is also the tree whose longest link is shortest, a
  minimum bottleneck spanning tree).  Each link is a quadratic in the positions: exact first and
  second derivatives, and a tree of links in range keeps every vehicle within reach of every other
  (through the others).  When the plan with that tree is not valid, the tree is chosen again on
  the plan's paths and the mission solved once more (:func:`pronto_jax.missions.fleet.after_solve`).

Pair culling (``tuning.cull_distance``, in vehicle distances D_v, 0 turns it off): a pair of
vehicles whose guess paths (the default guess's, at the same times) never come within
``cull_distance · D_v`` of each other is left out of the constraints (:func:`kept_pairs`); the
plan's verification measures every pair all the same, and a culled pair that the plan brings
within :data:`CLOSE` · D_v is put back: the mission is solved again with every pair
(:func:`pronto_jax.missions.fleet.after_solve`; the message says so).

Obstacle culling, the same for far obstacles (the same ``tuning.cull_distance``, here in the
obstacle's own safety radius ``D_obs = radius + safety``): an obstacle whose centre (where it is
at the time, for a moving one) stays more than ``cull_distance · D_obs`` from every vehicle's
guess path and straight route, and that is no multi-start decision (with ``tuning.starts > 1``:
outside every route's corridor, :func:`pronto_jax.missions.multistart.decisions`), is no constraint
(:func:`kept_obstacles`): the mission is solved without it, the plan checked against every
obstacle on the grid and in the re-simulation, and solved again with every obstacle when it comes
within :data:`CLOSE` · D_obs of a culled one (:func:`pronto_jax.missions.fleet.solve_culled`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

#: A culled pair that the plan brings within this many D_v of each other (grid or re-simulation)
#: is put back and the mission solved again with every pair.
CLOSE = 1.25
#: Guess path samples (per unit of path parameter s = t / T) for the culling and the tree.
SAMPLES = 201
#: The window of a link held all the time.
ALWAYS = (-1e30, 1e30)


class Link(NamedTuple):
    """One link that must hold: vehicle ``a`` to vehicle ``b`` or to support vessel ``vessel``,
    from ``t0`` to ``t1`` s."""

    a: int
    b: Optional[int]
    vessel: Optional[int]
    t0: float
    t1: float

    def words(self, mission) -> str:
        if self.vessel is not None:
            vs = mission.communication.vessels[self.vessel]
            return f"vehicle {self.a + 1}-{vs.name or f'vessel {self.vessel + 1}'}"
        return f"vehicles {self.a + 1}-{self.b + 1}"


def reference_T(mission) -> float:
    """The final time the guess paths are timed with: T, or the middle of T_bounds."""
    if mission.T is not None:
        return float(mission.T)
    return 0.5 * float(sum(mission.T_bounds))


def guess_paths(mission, bumps, samples: int = SAMPLES):
    """``(t (K,), positions (K, V, 2))`` of the default guess (straight lines with the lateral
    ``bumps`` of :func:`pronto_jax.missions.build.lateral_offsets`), at the same path parameter
    for every vehicle: the positions of :func:`pronto_jax.missions.build.guess` at ``s = t / T``
    without building its states."""
    T = reference_T(mission)
    V = mission.n_vehicles
    starts = np.array([v.start for v in mission.vehicles], dtype=float)
    goals = np.array([v.goal for v in mission.vehicles], dtype=float)
    s = np.linspace(0.0, 1.0, samples)
    pos = np.empty((samples, V, 2))
    for i in range(V):
        d = goals[i, :2] - starts[i, :2]
        L = float(np.linalg.norm(d))
        e = d / L if L > 1e-9 else np.array([math.cos(starts[i, 2]), math.sin(starts[i, 2])])
        stbd = np.array([-e[1], e[0]])
        lat = np.zeros_like(s)
        for amp, s0, w in bumps[i]:
            lat += amp * np.exp(-0.5 * ((s - s0) / w) ** 2) * np.sin(np.pi * s)
        pos[:, i] = starts[i, None, :2] + s[:, None] * d[None, :] + lat[:, None] * stbd[None, :]
    return s * T, pos


# -- pair culling -----------------------------------------------------------------------------------
def kept_pairs(mission, paths) -> Optional[tuple]:
    """The pairs of vehicles (i < j) kept as separation constraints, or None for every pair (no
    culling: one vehicle, no vehicle distance, ``tuning.cull_distance = 0``, a way-point mission,
    or every pair comes close).  A pair is kept when its guess paths ``paths = (t, positions (K, V, 2))``
    (:func:`guess_paths`), at the same times, come within ``cull_distance · D_v``, or its
    straight routes do."""
    V, Dv = mission.n_vehicles, mission.vehicle_distance
    k = float(getattr(mission.tuning, "cull_distance", 0.0))
    if V < 2 or Dv is None or k <= 0 or mission.waypoints:  # way-points: the legs' and routes' own guesses
        return None
    _, pos = paths
    starts = np.array([v.start for v in mission.vehicles], dtype=float)[:, :2]
    goals = np.array([v.goal for v in mission.vehicles], dtype=float)[:, :2]
    s = np.linspace(0.0, 1.0, SAMPLES)[:, None, None]
    straight = starts[None] + s * (goals - starts)[None]
    every = [(i, j) for i in range(V) for j in range(i + 1, V)]
    kept = []
    for i, j in every:
        near = min(np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1)),
                   np.min(np.linalg.norm(straight[:, i] - straight[:, j], axis=1)))
        if near < k * Dv:
            kept.append((i, j))
    return None if len(kept) == len(every) else tuple(kept)


def kept_obstacles(mission, paths, decided=()) -> Optional[tuple]:
    """The obstacles (indices into ``mission.obstacles``) kept as constraints, or None for every
    obstacle (none culled: no obstacles, ``tuning.cull_distance = 0``, a way-point mission, or
    every obstacle is near).  An obstacle is kept when a vehicle's guess path ``paths = (t,
    positions (K, V, 2))`` (:func:`guess_paths`) or straight route comes within ``cull_distance ·
    D_obs`` of its centre at the same times, or when it is in ``decided`` (the multi-start's
    obstacle decisions)."""
    k = float(getattr(mission.tuning, "cull_distance", 0.0))
    if not mission.obstacles or k <= 0 or mission.waypoints:
        return None
    t, pos = paths
    starts = np.array([v.start for v in mission.vehicles], dtype=float)[:, :2]
    goals = np.array([v.goal for v in mission.vehicles], dtype=float)[:, :2]
    s = (np.asarray(t) / reference_T(mission))[:, None, None]
    straight = starts[None] + s * (goals - starts)[None]
    kept = []
    for j, ob in enumerate(mission.obstacles):
        c = ob.position(np.asarray(t))[:, None, :]  # (K, 1, 2)
        near = min(np.min(np.linalg.norm(pos - c, axis=-1)), np.min(np.linalg.norm(straight - c, axis=-1)))
        if j in decided or near < k * ob.clearance_radius:
            kept.append(j)
    return None if len(kept) == len(mission.obstacles) else tuple(kept)


def obstacle_gaps(mission, result, which) -> np.ndarray:
    """Per obstacle in ``which``: the plan's smallest distance from its centre (where it is at the
    time) over the vehicles, the grid and the re-simulation, in units of its ``D_obs``."""
    out = []
    for j in which:
        ob = mission.obstacles[j]
        d = min(np.min(np.linalg.norm(np.asarray(x)[:, :, :2] - ob.position(np.asarray(tt))[None], axis=-1))
                for x, tt in ((result.x, result.t), (result.resim_x, result.resim_t)))
        out.append(d / ob.clearance_radius)
    return np.asarray(out, dtype=float)


#: Kept pair counts are padded up to the first of these (then to multiples of the last): fleets
#: that differ only in how many pairs meet share one compiled program.
PAIR_BUCKETS = (0, 1, 2, 4, 8, 16, 32, 64)


def pair_bucket(n: int) -> int:
    for b in PAIR_BUCKETS:
        if n <= b:
            return b
    last = PAIR_BUCKETS[-1]
    return last * math.ceil(n / last)


def pair_params(V: int, kept, rows: int) -> dict:
    """``pair_S (rows, V)``: +1 at i, −1 at j of each kept pair (``S @ p = p_i − p_j``), zero rows
    past them; ``pair_active (rows,)``: 1 for a kept pair, 0 for padding."""
    S = np.zeros((rows, V))
    for r, (i, j) in enumerate(kept):
        S[r, i], S[r, j] = 1.0, -1.0
    return dict(pair_S=jnp.asarray(S), pair_active=jnp.asarray(np.arange(rows) < len(kept), dtype=jnp.float64))


def pair_values(pos, p, inactive):
    """The culled separation constraints ``‖p_i − p_j‖² / D_v² − 1`` of the kept pairs, for
    positions ``pos (V, 2)`` (padding rows ``inactive``: the constant of an inactive row)."""
    d = p["pair_S"] @ pos
    val = jnp.sum(d * d, axis=-1) / p["D_v"] ** 2 - 1.0
    return jnp.where(p["pair_active"] > 0.5, val, inactive)


# -- links ------------------------------------------------------------------------------------------
def spanning_tree(weights) -> tuple:
    """The minimum spanning tree (Prim) of the complete graph with ``weights (V, V)``: its edges
    (i < j), in the order they were added; ties go to the lower indices.  With weights the
    largest distance of each pair over the window, it is also a minimum *bottleneck* spanning
    tree: no spanning tree has a shorter longest link."""
    W = np.asarray(weights, dtype=float)
    V = W.shape[0]
    inside = np.zeros(V, bool)
    inside[0] = True
    best = W[0].copy()
    parent = np.zeros(V, int)
    edges = []
    for _ in range(V - 1):
        cand = np.where(inside, np.inf, best)
        j = int(np.argmin(cand))
        i = int(parent[j])
        edges.append((min(i, j), max(i, j)))
        inside[j] = True
        closer = (W[j] < best) & ~inside
        best = np.where(closer, W[j], best)
        parent = np.where(closer, j, parent)
    return tuple(edges)


def _window(comm, t):
    lo, hi = comm.during if comm.during is not None else ALWAYS
    w = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    return w if w.any() else np.ones_like(w)


def links(mission, paths) -> tuple:
    """The :class:`Link` rows of ``mission.communication`` (empty without one).  ``paths``:
    ``(t, positions (K, V, 2))`` to choose the tree or the vessels on (the guess's,
    :func:`guess_paths`, or a plan's)."""
    comm = mission.communication
    if comm is None:
        return ()
    t0, t1 = comm.during if comm.during is not None else ALWAYS
    if comm.graph == "pairs" or comm.tree:
        return tuple(Link(i, j, None, t0, t1) for i, j in (comm.pairs or comm.tree))
    t, pos = paths
    w = _window(comm, np.asarray(t))
    if comm.graph == "vessels":
        out = []
        for i in range(mission.n_vehicles):
            far = [np.max(np.linalg.norm(pos[w, i] - vs.position(np.asarray(t)[w]), axis=1)) for vs in comm.vessels]
            out.append(Link(i, None, int(np.argmin(far)), t0, t1))
        return tuple(out)
    d = np.linalg.norm(pos[w][:, :, None, :] - pos[w][:, None, :, :], axis=-1)  # (K, V, V)
    return tuple(Link(i, j, None, t0, t1) for i, j in spanning_tree(np.max(d, axis=0)))


def link_params(mission, rows, plan_margin: float) -> dict:
    """The data of the link rows: ``link_S (L, V)`` (+1 at a, −1 at b), ``link_W (L, K)`` (+1 at
    the vessel), ``link_hold (L, 2)`` (the windows, checked by the verification),
    ``link_window (L, 2)`` (the windows of the constraints: widened by one grid step of the
    longest T on each side, so that the grid points bracketing a window's ends hold the link and
    the re-simulation between them with it), ``link_R`` (range − plan margin), ``vessel_tracks``."""
    h = float(mission.T_max) / mission.N
    from pronto_jax.ocean.fields import track_interpolator

    comm = mission.communication
    V, K = mission.n_vehicles, len(comm.vessels)
    S, W = np.zeros((len(rows), V)), np.zeros((len(rows), max(K, 1)))
    for r, ln in enumerate(rows):
        S[r, ln.a] = 1.0
        if ln.b is not None:
            S[r, ln.b] = -1.0
        else:
            W[r, ln.vessel] = 1.0
    p = dict(link_S=jnp.asarray(S), link_W=jnp.asarray(W),
             link_hold=jnp.asarray([[ln.t0, ln.t1] for ln in rows], dtype=jnp.float64),
             link_window=jnp.asarray([[ln.t0 - h, ln.t1 + h] for ln in rows], dtype=jnp.float64),
             link_R=jnp.asarray(comm.range_m - plan_margin, dtype=jnp.float64))
    if K:
        p["vessel_tracks"] = tuple(track_interpolator(vs.track) for vs in comm.vessels)
    return p


def vessel_positions(t, p, K: int):
    """Every support vessel's position ``(max(K, 1), 2)`` at ``t`` (zeros without vessels)."""
    from pronto_jax.ocean.fields import track_position

    if not K:
        return jnp.zeros((1, 2))
    return jnp.stack([track_position(itp, t) for itp in p["vessel_tracks"]])


def link_distances(pos, t, p, K: int):
    """Each link's length ``(L,)`` (m) at ``t`` for positions ``pos (V, 2)``."""
    d = p["link_S"] @ pos - p["link_W"] @ vessel_positions(t, p, K)
    return d


def n_links(mission) -> int:
    """How many link rows the mission's communication makes (0 without one)."""
    comm = mission.communication
    if comm is None:
        return 0
    if comm.graph == "pairs":
        return len(comm.pairs)
    return mission.n_vehicles if comm.graph == "vessels" else mission.n_vehicles - 1


def link_values(pos, t, p, K: int, inactive):
    """The link constraints ``1 − ‖d‖² / R²`` ``(L,)`` at ``t`` for positions ``pos (V, 2)``,
    ``inactive`` (the constant of an inactive row) outside their windows."""
    d = link_distances(pos, t, p, K)
    val = 1.0 - jnp.sum(d * d, axis=-1) / p["link_R"] ** 2
    w = p["link_window"]
    return jnp.where((t >= w[:, 0]) & (t <= w[:, 1]), val, inactive)


def link_margin(pos, t, p, K: int, plan_margin):
    """min over times ``t (M,)`` and active links of range − length (m), for positions
    ``pos (M, V, 2)`` (the plan margin taken off again: the true range); +inf when none is active."""
    import jax

    d = jax.vmap(lambda q, tk: jnp.linalg.norm(link_distances(q, tk, p, K), axis=-1))(pos, t)  # (M, L)
    w = p["link_hold"]
    active = (t[:, None] >= w[None, :, 0]) & (t[:, None] <= w[None, :, 1])
    return jnp.min(jnp.where(active, p["link_R"] + plan_margin - d, jnp.inf))


# -- host side: margins, summary, re-solves ------------------------------------------------------
def host_link_lengths(mission, rows, t, pos):
    """Each link's length ``(L, M)`` (m) at times ``t (M,)`` for positions ``pos (V, M, 2)`` (NumPy),
    and whether it must hold then ``(L, M)``."""
    comm = mission.communication
    t = np.asarray(t, dtype=float)
    out, active = [], []
    for ln in rows:
        other = pos[ln.b] if ln.b is not None else comm.vessels[ln.vessel].position(t)
        out.append(np.linalg.norm(pos[ln.a] - other, axis=-1))
        active.append((t >= ln.t0) & (t <= ln.t1))
    return np.array(out).reshape(len(rows), -1), np.array(active).reshape(len(rows), -1)


def connected_in_range(mission, t, pos) -> np.ndarray:
    """Whether the vehicles in range of each other (``‖p_i − p_j‖ ≤ range_m``) form one connected
    graph at each time ``t (M,)`` (positions ``pos (V, M, 2)``), by a breadth-first search."""
    R = mission.communication.range_m
    V = pos.shape[0]
    d = np.linalg.norm(pos[:, None] - pos[None, :], axis=-1)  # (V, V, M)
    ok = np.zeros(pos.shape[1], bool)
    for k in range(pos.shape[1]):
        seen, todo = {0}, [0]
        while todo:
            i = todo.pop()
            for j in np.flatnonzero(d[i, :, k] <= R):
                if int(j) not in seen:
                    seen.add(int(j))
                    todo.append(int(j))
        ok[k] = len(seen) == V
    return ok


def summary(result, rows) -> dict:
    """``communication`` of a result's summary: the range, the graph, and every link's smallest
    margin (range − length, m) on the grid and in the re-simulation (``min_link_margin_m``,
    ``min_link_margin_resim_m``); for ``connected``, whether the in-range graph is connected at
    every grid time and re-simulation sample.  ``rows``: the links the plan was solved with."""
    m = result.mission
    comm = m.communication
    out = dict(range_m=float(comm.range_m), graph=comm.graph,
               during=list(comm.during) if comm.during is not None else None, links=[])
    margins = []
    for what, t, x in (("grid", result.t, result.x), ("resim", result.resim_t, result.resim_x)):
        L, act = host_link_lengths(m, rows, t, x[:, :, :2])
        margins.append(np.where(act, comm.range_m - L, np.inf).min(axis=1) if len(rows) else np.zeros(0))
    for r, ln in enumerate(rows):
        out["links"].append(dict(link=ln.words(m), min_link_margin_m=_finite(margins[0][r]),
                                 min_link_margin_resim_m=_finite(margins[1][r])))
    out["min_link_margin_m"] = _finite(np.min(margins[0])) if len(rows) else None
    out["min_link_margin_resim_m"] = _finite(np.min(margins[1])) if len(rows) else None
    if comm.graph == "connected":
        lo, hi = comm.during if comm.during is not None else ALWAYS
        ok = True
        for t, x in ((result.t, result.x), (result.resim_t, result.resim_x)):
            t = np.asarray(t)
            w = (t >= lo) & (t <= hi)
            ok &= bool(np.all(connected_in_range(m, t[w], x[:, w, :2])))
        out["connected"] = ok
    return out


def _finite(v):
    v = float(v)
    return v if math.isfinite(v) else None
