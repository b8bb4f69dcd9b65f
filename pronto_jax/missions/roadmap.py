"""A roadmap of route classes: the cheapest ways round the obstacles, one per homotopy class.

The multi-start (:mod:`.multistart`) starts PRONTO once per class of routes (which side of each
obstacle near the route; for fleets, which way each pair of vehicles gives way).  With more
than a few obstacles the classes outnumber the starts (2^k for k obstacles), so they are ranked
here, before any solve, by the cost of a cheap path in each:

* a **visibility graph** per vehicle: its start and goal and the corners of a polygon drawn
  round every obstacle's safety circle (:data:`CORNERS` corners, at :data:`VERTEX_MARGIN` of the
  safety radius; the polygon's sides stay outside it), joined where the straight segment keeps
  :data:`CLEAR_MARGIN` safety radii from every centre;
* the **class** of a path: for every obstacle that is a multi-start decision, the signed number of
  times the path crosses a ray from the obstacle's centre to the starboard of the vehicle's
  straight route (the h-signature of Bhattacharya, Kumar and Likhachev, "Search-based path
  planning with homotopy class constraints", AAAI 2010): 1 when the path passes the centre to
  starboard (the side +1 of :class:`.multistart.Decision`), 0 to port; other counts wind round an
  obstacle and are no class of a plan worth flying;
* a **best-first search** over (corner, class so far) pairs gives the cheapest path of every
  class in order of cost (each state settled once), so the first ``k`` classes reached at the goal
  are the ``k`` best;
* the **quick cost** knows the current: the energy (Wh) of flying the path at one constant ground
  speed in the mission's T, each segment at the surge that holds it against the current
  (``|v e - c|``, the vehicle pointing into the water velocity), the propellers at their steady
  speed for that surge (:func:`.build.steady_propeller_speed`, :func:`pronto_jax.vehicles.medusa.power`);
  for minimum time, the time of the path at :data:`TIME_SURGE` of the vehicle's top surge;
* for fleets, the vehicles' classes combined with both ways of giving way at every meeting (a
  bump of 1.5 vehicle distances on both paths, as :func:`.multistart.decisions` makes it), their
  quick costs added.

NumPy only (no JAX program); a mission of six obstacles and two vehicles ranks its classes in a
few tens of milliseconds.  :func:`classes` returns the ranked classes, :func:`guess` a guess curve
along a class's paths (constant ground speed, as :func:`.build.guess` for straight ones).
"""
from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
from typing import Optional

import jax
import numpy as np

from pronto_jax.missions import build
from pronto_jax.ocean.values import current_at
from pronto_jax.vehicles import medusa

#: Corners of the polygon round each safety circle.
CORNERS = 10
#: The polygon's sides keep this many safety radii from the centre (the guess clears the circle),
#: and a segment of the graph this many from every centre.  At 1.2 and 1.12 the solve from a
#: guess hugging two obstacles slid to another class where IPOPT from the same guess did not
#: (random mission 41 of BENCHMARKS.md: 8 % lost); at 1.5 and 1.4 every start kept its class.
VERTEX_MARGIN = 1.5
CLEAR_MARGIN = 1.4
#: Minimum time's quick cost flies at this fraction of the vehicle's top steady surge.
TIME_SURGE = 0.8
#: Points per segment where the current is sampled for the quick cost.
SAMPLES = 5
#: The lattice of free points: along the route (inner points) x across it.
LATTICE = (9, 7)
#: The lattice spans this fraction of the route's length to either side.
LATTICE_HALF_WIDTH = 0.3
#: Classes found per vehicle at most (the search stops there).
MAX_CLASSES = 64
#: The search drops every path costing more than this many times the cheapest class's, and
#: stops after :data:`MAX_POPS` states (a search for classes that do not exist would otherwise
#: visit every (node, class) pair: seconds where six obstacles make 64 classes so far).
COST_RATIO = 5.0
MAX_POPS = 20000
#: The paces tried for the vehicles that meet (:func:`positions`' warp), and how many combinations
#: of them at most (more vehicles that meet: the bumps alone).
WARPS = (0.0, 0.12, -0.12, 0.24, -0.24)
MAX_WARP_SETS = 125


@dataclasses.dataclass(frozen=True)
class RoadClass:
    """One class of the roadmap: ``sides`` (+1 / −1 for every decision, as
    :class:`.multistart.Decision` counts them), ``paths`` (one ``(n, 2)`` polyline per vehicle),
    ``bumps`` (per vehicle, the pair decisions' lateral bumps ``(amplitude, s0, width)`` along
    the path), ``cost`` (quick cost: Wh for energy, s for time, all vehicles) and ``rank``
    (1: the cheapest); ``clear``: False where the pair decisions' bumps carry a path into a
    safety circle (such classes are ranked after every clear one); ``across``: per vehicle, the direction the
    bumps move its path in (its straight route's starboard); ``warps``: per vehicle, the pace
    along its path (:func:`positions`; a pair's way of giving way is made by who passes the
    meeting first where that keeps them apart, by bumps only where it does not)."""

    sides: tuple
    paths: tuple
    bumps: tuple
    cost: float
    rank: int
    clear: bool = True
    across: tuple = ()
    warps: tuple = ()


# -- geometry ---------------------------------------------------------------------------------
def _circles(mission):
    c = np.array([o.center for o in mission.obstacles], float).reshape(-1, 2)
    r = np.array([o.clearance_radius for o in mission.obstacles], float)
    return c, r


def _seg_dist(P, Q, c):
    """Distances ``(E, O)`` from the centres ``c (O, 2)`` to the segments ``P -> Q (E, 2)``."""
    d = Q - P
    dd = np.maximum(np.sum(d * d, axis=1), 1e-18)
    t = np.clip(np.einsum("eoi,ei->eo", c[None, :, :] - P[:, None, :], d) / dd[:, None], 0.0, 1.0)
    foot = P[:, None, :] + t[..., None] * d[:, None, :]
    return np.linalg.norm(foot - c[None, :, :], axis=-1)


#: The rays leave the centres this far (rad) off the route's starboard, so that no node of the
#: graph (the lattice is aligned with the route) lies on one.
RAY_TILT = 0.0123


def _ray(stbd):
    a = RAY_TILT
    x, y = float(stbd[0]), float(stbd[1])
    return np.array([math.cos(a) * x - math.sin(a) * y, math.sin(a) * x + math.cos(a) * y])


def _crossings(P, Q, c, ray):
    """Signed crossings ``(E, O)`` of the segments ``P -> Q`` with the rays ``c + s ray`` (s >= 0):
    +1 where the segment crosses with ``d x ray > 0`` (forward along the route when the ray
    points to its starboard), −1 the other way."""
    d = Q - P  # solve P + t d = c + s ray
    det = d[:, None, 0] * (-ray[1]) - d[:, None, 1] * (-ray[0])  # (E, 1)
    rel = c[None, :, :] - P[:, None, :]  # (E, O, 2)
    ok = np.abs(det) > 1e-14
    safe = np.where(ok, det, 1.0)
    t = (rel[..., 0] * (-ray[1]) - rel[..., 1] * (-ray[0])) / safe
    s = (d[:, None, 0] * rel[..., 1] - d[:, None, 1] * rel[..., 0]) / safe
    hit = ok & (t >= 0.0) & (t < 1.0) & (s >= 0.0)
    sense = np.sign(d[:, 0] * ray[1] - d[:, 1] * ray[0])[:, None]
    return np.where(hit, sense, 0.0).astype(np.int8)


def _nodes(p0, p1, c, r, lattice=True):
    """The graph's points: start, goal, the corners of every obstacle's polygon, and (``lattice``)
    a lattice of :data:`LATTICE` points over the route's corridor (through which a path can go
    where the current helps); those inside a safety circle dropped."""
    ends = np.stack([p0, p1])
    parts = [ends]
    if len(r):
        a = 2 * np.pi * np.arange(CORNERS) / CORNERS
        rho = VERTEX_MARGIN * r / math.cos(math.pi / CORNERS)
        parts.append((c[:, None, :] + rho[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)[None]).reshape(-1, 2))
    d = p1 - p0
    L = float(np.linalg.norm(d))
    if lattice and L > 1e-9:
        e = d / L
        n = np.array([-e[1], e[0]])
        na, nl = LATTICE
        s = np.linspace(0.0, 1.0, na + 2)[1:-1] * L
        q = np.linspace(-LATTICE_HALF_WIDTH, LATTICE_HALF_WIDTH, nl) * L
        parts.append((p0[None, None, :] + s[:, None, None] * e + q[None, :, None] * n).reshape(-1, 2))
    pts = np.concatenate(parts)
    if len(r):
        inside = (np.linalg.norm(pts[:, None, :] - c[None], axis=-1) < CLEAR_MARGIN * r[None]).any(axis=1)
        inside[:2] = False
        pts = pts[~inside]
    return pts


# -- quick cost -------------------------------------------------------------------------------
def _surge_power(params):
    """Power (W) of both propellers holding a steady surge ``u`` (m/s), on NumPy arrays."""
    p = jax.tree.map(np.asarray, params)

    def P(u):
        n = build.steady_propeller_speed(np.asarray(u, float), p, xp=np)
        return medusa.power(np.stack([n, n]), p)
    return P


def top_surge(params) -> float:
    """The vehicle's top steady surge (m/s): both propellers 2 rps under n_max (bisection)."""
    p = jax.tree.map(np.asarray, params)
    lo, hi = 0.0, 10.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        n = build.steady_propeller_speed(np.array([mid]), p, xp=np)[0]
        lo, hi = (mid, hi) if n < float(p.n_max) - 2.0 - 1e-9 else (lo, mid)
    return lo


class _Cost:
    """The quick cost of segments for one vehicle: energy at a ground speed, or time at a surge."""

    def __init__(self, mission, i, objective, T):
        self.current, self.objective, self.T = mission.current, objective, T
        params = mission.vehicles[i].params
        self.power = _surge_power(params)
        self.u_top = top_surge(params)

    def _water(self, P, Q):
        """Current at SAMPLES points along each segment ``(E, S, 2)``, and the unit directions."""
        s = (np.arange(SAMPLES) + 0.5) / SAMPLES
        pts = P[:, None, :] + s[None, :, None] * (Q - P)[:, None, :]
        flat = pts.reshape(-1, 2)
        vc = current_at(self.current, flat[:, 0], flat[:, 1], np.zeros(flat.shape[0]), np).reshape(pts.shape)
        L = np.linalg.norm(Q - P, axis=1)
        e = (Q - P) / np.maximum(L, 1e-12)[:, None]
        return vc, e, L

    def segments(self, P, Q, v=None):
        """Cost of each segment ``P -> Q`` (Wh flown at ground speed ``v``, or s)."""
        vc, e, L = self._water(P, Q)
        if self.objective == "time":
            u = TIME_SURGE * self.u_top
            along = np.sum(vc * e[:, None, :], axis=-1)
            cross = vc[..., 0] * e[:, None, 1] - vc[..., 1] * e[:, None, 0]
            vg = along + np.sqrt(np.maximum(u * u - cross * cross, 0.0))
            return L * np.mean(1.0 / np.maximum(vg, 0.05 * u), axis=1)
        w = v * e[:, None, :] - vc
        u = np.linalg.norm(w, axis=-1)
        return (L / v) * np.mean(self.power(u.reshape(-1)).reshape(u.shape), axis=1) / 3600.0

    def timed(self, pos, T):
        """The energy (Wh) of flying through the positions ``pos (n + 1, 2)`` at the times
        ``k T / n`` (each step at the surge that holds its ground velocity against the current)."""
        n = pos.shape[0] - 1
        dt = T / n
        mid = 0.5 * (pos[1:] + pos[:-1])
        t = (np.arange(n) + 0.5) * dt
        vc = current_at(self.current, mid[:, 0], mid[:, 1], t, np)
        u = np.linalg.norm((pos[1:] - pos[:-1]) / dt - vc, axis=1)
        return float(np.sum(self.power(u)) * dt / 3600.0)

    def path(self, pts):
        """The quick cost of a polyline: energy at the constant ground speed that flies it in T."""
        P, Q = pts[:-1], pts[1:]
        S = float(np.sum(np.linalg.norm(Q - P, axis=1)))
        if S < 1e-9:
            return 0.0
        return float(np.sum(self.segments(P, Q, S / self.T if self.objective != "time" else None)))


# -- the search -------------------------------------------------------------------------------
def vehicle_classes(mission, i, slots, p0, p1, stbd, *, objective, T, k=MAX_CLASSES):
    """The cheapest path of vehicle ``i`` in each class, cheapest first (at most ``k``):
    ``[(sides (one per obstacle of slots), polyline (n, 2), quick cost)]``.  ``slots``: the
    obstacle indices whose side counts (the vehicle's decisions)."""
    c, r = _circles(mission)
    nodes = _nodes(np.asarray(p0, float), np.asarray(p1, float), c, r)
    n = nodes.shape[0]
    I, J = np.triu_indices(n, 1)
    P, Q = nodes[I], nodes[J]
    free = np.ones(I.size, bool) if len(r) == 0 else (_seg_dist(P, Q, c) >= CLEAR_MARGIN * r[None]).all(axis=1)
    I, J = I[free], J[free]
    I, J = np.concatenate([I, J]), np.concatenate([J, I])  # both directions
    P, Q = nodes[I], nodes[J]
    cost = _Cost(mission, i, objective, T)
    L0 = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
    if objective == "time":
        return _search(nodes, I, J, cost.segments(P, Q), P, Q, c, slots, stbd, cost, k)
    # energy: the segments costed at one ground speed; that of the first search's cheapest path next
    found = _search(nodes, I, J, cost.segments(P, Q, max(L0, 1e-6) / T), P, Q, c, slots, stbd, cost, 1)
    S = _length(found[0][1]) if found else L0
    return _search(nodes, I, J, cost.segments(P, Q, max(S, 1e-6) / T), P, Q, c, slots, stbd, cost, k)


def _length(pts):
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def _search(nodes, I, J, w, P, Q, c, slots, stbd, cost, k):
    """Best-first search of (node, class so far) from node 0 to node 1 over the edges ``I -> J``
    of costs ``w``: the cheapest path of each of the first ``k`` classes, cheapest first.  A class
    so far is a bit mask (bit o: the path has crossed obstacle o's ray once); an edge crossing a
    ray forward sets its bit, backward clears it, and one that would count 2 or −1 is not taken."""
    n = nodes.shape[0]
    m = len(slots)
    if m:
        cross = _crossings(P, Q, c[list(slots)], _ray(stbd)).astype(np.int64)
        weights = (1 << np.arange(m, dtype=np.int64))[None, :]
        plus = np.sum(np.where(cross > 0, weights, 0), axis=1)
        minus = np.sum(np.where(cross < 0, weights, 0), axis=1)
    else:
        plus = minus = np.zeros(I.size, np.int64)
    # a lower bound of the cost to go: the straight distance at the cheapest cost per metre
    seg_len = np.linalg.norm(Q - P, axis=1)
    rate = float(np.min(w / np.maximum(seg_len, 1e-12))) if w.size else 0.0
    h = (rate * np.linalg.norm(nodes - nodes[1], axis=1)).tolist()
    order = np.argsort(I, kind="stable")
    I, J, w, plus, minus = I[order], J[order], w[order], plus[order], minus[order]
    first = np.searchsorted(I, np.arange(n + 1))
    adj = [list(zip(J[first[a]:first[a + 1]].tolist(), w[first[a]:first[a + 1]].tolist(),
                    plus[first[a]:first[a + 1]].tolist(), minus[first[a]:first[a + 1]].tolist()))
           for a in range(n)]
    best = {(0, 0): 0.0}
    parent = {}
    heap = [(h[0], 0.0, 0, 0)]
    done, found = set(), []
    bound = math.inf
    pops = 0
    while heap and len(found) < k and pops < MAX_POPS:
        f, g, a, sig = heapq.heappop(heap)
        pops += 1
        if f > bound:
            break  # every path left costs more than COST_RATIO times the cheapest class's
        if (a, sig) in done:
            continue
        done.add((a, sig))
        if a == 1:
            if not found:
                bound = COST_RATIO * g
            found.append(sig)
            continue  # the goal ends a path
        for b, wb, pl, mi in adj[a]:
            if sig & pl or (sig & mi) != mi:
                continue
            nsig = (sig | pl) & ~mi
            key = (b, nsig)
            ng = g + wb
            if ng >= best.get(key, math.inf) or ng + h[b] > bound or key in done:
                continue
            best[key] = ng
            parent[key] = (a, sig)
            heapq.heappush(heap, (ng + h[b], ng, b, nsig))
    out = []
    for sig in found:
        key, pts = (1, sig), []
        while key is not None:
            pts.append(nodes[key[0]])
            key = parent.get(key)
        pts = np.array(pts[::-1])
        sides = tuple(1 if sig >> o & 1 else -1 for o in range(m))
        out.append((sides, pts, cost.path(pts)))
    out.sort(key=lambda t: t[2])
    return out


# -- paths, bumps, guesses ----------------------------------------------------------------------
def resample(pts, n: int, bumps=(), across=None):
    """``n`` points evenly spaced in arc length along the polyline ``pts``, moved by the
    ``bumps`` ``[(amplitude, s0, width)]`` along ``across`` (a unit vector: the straight route's
    starboard, as :func:`.build.guess` moves its guesses, so that a bump at a corner of the path
    makes no loop) in the Gaussian-times-sine shape of :func:`.build.guess`; with their unit
    tangents."""
    pts = np.asarray(pts, float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    S = arc[-1]
    s = np.linspace(0.0, 1.0, n)
    if S < 1e-12:
        return np.repeat(pts[:1], n, axis=0), np.tile([1.0, 0.0], (n, 1))
    pos = np.stack([np.interp(s * S, arc, pts[:, 0]), np.interp(s * S, arc, pts[:, 1])], axis=1)
    tan = np.gradient(pos, axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1), 1e-12)[:, None]
    if bumps:
        lat = np.zeros(n)
        for amp, s0, wd in bumps:
            lat += amp * np.exp(-0.5 * ((s - s0) / wd) ** 2) * np.sin(np.pi * s)
        pos = pos + lat[:, None] * np.asarray(across, float)[None, :]
        tan = np.gradient(pos, axis=0)
        tan /= np.maximum(np.linalg.norm(tan, axis=1), 1e-12)[:, None]
    return pos, tan


def _smooth(pos, passes: int):
    """Corners rounded by moving averages (the ends kept)."""
    for _ in range(passes):
        pos = np.concatenate([pos[:1], 0.25 * pos[:-2] + 0.5 * pos[1:-1] + 0.25 * pos[2:], pos[-1:]])
    return pos


def positions(path, N: int, bumps=(), across=None, warp: float = 0.0):
    """The guess's ``N + 1`` positions along a polyline at the times ``k T / N``: moved by
    ``bumps``, the corners rounded (:func:`resample` on a grid four times finer, smoothed), even
    in arc length, or with ``warp`` (``|warp| < 1/π``) at the fraction ``τ + warp sin(πτ)`` of
    the way at the time fraction τ (ahead of the even pace for warp > 0, behind it for warp < 0:
    the same path, another time to reach each point of it)."""
    pos = _smooth(resample(path, 4 * N + 1, bumps, across)[0], 12)
    if warp == 0.0:
        return pos[::4]
    tau = np.linspace(0.0, 1.0, N + 1)
    frac = tau + warp * np.sin(np.pi * tau)
    grid = np.linspace(0.0, 1.0, pos.shape[0])
    return np.stack([np.interp(frac, grid, pos[:, 0]), np.interp(frac, grid, pos[:, 1])], axis=1)


def guess(mission, T, rc: RoadClass, *, x0=None, goals=None):
    """A guess curve ``(x (N+1, 6V), u (N, 2V))`` along the class's paths (as jnp arrays): each
    vehicle at a constant ground speed, heading along its path (corners rounded), surge holding
    that speed against the current, propellers at their steady speed; as :func:`.build.guess`."""
    import jax.numpy as jnp
    V, N = mission.n_vehicles, mission.N
    x0 = (build.initial_state(mission) if x0 is None else np.asarray(x0)).reshape(V, build.NX)
    T = float(T)
    t = np.linspace(0.0, T, N + 1)
    xs, us = [], []
    for i, veh in enumerate(mission.vehicles):
        pos = positions(rc.paths[i], N, rc.bumps[i], rc.across[i], rc.warps[i] if rc.warps else 0.0)
        d = np.gradient(pos, t, axis=0)
        speed = np.linalg.norm(d, axis=1)
        heading = np.arctan2(d[:, 1], d[:, 0])
        heading = x0[i, 2] + np.unwrap(np.concatenate([[0.0], build._wrap(heading - x0[i, 2])]))[1:]
        vc = current_at(mission.current, pos[:, 0], pos[:, 1], t, np)
        hdir = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        u_r = np.maximum(speed - np.sum(vc * hdir, axis=1), 0.05)
        xi = np.stack([pos[:, 0], pos[:, 1], heading, u_r, np.zeros(N + 1), np.zeros(N + 1)], axis=1)
        xs.append(xi)
        p = jax.tree.map(np.asarray, veh.params)
        us.append(np.repeat(build.steady_propeller_speed(u_r[:-1], p, xp=np)[:, None], 2, axis=1))
    x = np.stack(xs, axis=1).reshape(N + 1, V * build.NX)
    u = np.stack(us, axis=1).reshape(N, V * build.NU)
    return jnp.asarray(x, dtype=jnp.float64), jnp.asarray(u, dtype=jnp.float64)


# -- the classes of a mission ---------------------------------------------------------------------
def routes(mission, x0=None, goals=None):
    """Every vehicle's straight route: ``(starts (V, 3), goals (V, 3), lengths (V,), directions
    (V, 2), starboards (V, 2))``, as :mod:`.multistart` reads them (the direction ``(cos ψ, sin ψ)``
    of the start's heading where start and goal coincide)."""
    V = mission.n_vehicles
    s = (build.initial_state(mission) if x0 is None else np.asarray(x0, float)).reshape(V, build.NX)[:, :3]
    g = np.array([v.goal for v in mission.vehicles], float) if goals is None else np.asarray(goals, float)
    d = g[:, :2] - s[:, :2]
    L = np.linalg.norm(d, axis=1)
    e = np.where(L[:, None] > 1e-9, d / np.maximum(L, 1e-9)[:, None], np.stack([np.cos(s[:, 2]), np.sin(s[:, 2])], 1))
    return s, g, L, e, np.stack([-e[:, 1], e[:, 0]], axis=1)


def applies(mission) -> bool:
    """Whether the roadmap can rank the mission's classes: static obstacles, no gridded field
    with land (its paths would need the land in the graph)."""
    if any(o.moving for o in mission.obstacles):
        return False
    field = getattr(mission.current, "field", None)
    return not (field is not None and getattr(field, "has_land", False))


#: The most pair decisions (vehicles that meet) the roadmap combines: its fleets' combinations grow
#: as 2^pairs (a circle of 4 vehicles swapping places, 6 pairs: 0.4 s; 5 vehicles, 10 pairs: 4.5 s;
#: 6 vehicles, 15 pairs: over 15 minutes).  Beyond it the multi-start's own starts are used.
MAX_PAIR_DECISIONS = 6


def wanted(mission, decs, starts: int) -> bool:
    """Whether a multi-start of ``starts`` (more than one) takes its starts from the roadmap
    (:func:`applies`): where the decisions make more classes than there are starts
    (2^decisions > starts), or where vehicles that meet have obstacles to pass too (the
    multi-start's own bumps for giving way carried paths through obstacles; random mission 52
    of BENCHMARKS.md lost 7.5 % with them).  Otherwise, and where more than
    :data:`MAX_PAIR_DECISIONS` pairs of vehicles meet, the multi-start's own starts
    (:func:`.multistart.starts_of`)."""
    if starts < 2 or not decs or not applies(mission):
        return False
    if sum(d.kind == "pair" for d in decs) > MAX_PAIR_DECISIONS:
        return False  # the combinations of ways of giving way outgrow the search (the fleet's own starts)
    kinds = {d.kind for d in decs}
    return 2 ** len(decs) > starts or kinds == {"obstacle", "pair"}


def classes(mission, decs, *, x0=None, goals=None, objective=None, T=None, k: Optional[int] = None) -> list:
    """The mission's route classes, ranked by quick cost (cheapest first, ``rank`` from 1), at most
    ``k`` (default all found, up to :data:`MAX_CLASSES` per vehicle): one :class:`RoadClass` per
    combination of the vehicles' cheapest path classes and the pair decisions' sides.  ``decs``:
    :func:`.multistart.decisions` of the mission; ``objective`` (default the mission's):
    "energy" or "time"; ``T``: the time the energy is costed at (default the mission's T, else
    the middle of its T_bounds; minimum time's cost is the time itself)."""
    if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1):
        raise ValueError(f"k: expected a positive integer or None, got {k!r}")
    objective = objective or mission.objective
    if objective not in ("energy", "time"):
        objective = "energy"
    if T is None:
        T = mission.T if mission.T is not None else 0.5 * sum(mission.T_bounds)
    T = float(T)
    starts, goals_, L, e, stbd = routes(mission, x0, goals)
    V = mission.n_vehicles
    per = []  # per vehicle: [(sides of its obstacle decisions, polyline, cost)]
    own = []  # per vehicle: indices into decs of its obstacle decisions
    for i in range(V):
        idx = [n for n, d in enumerate(decs) if d.kind == "obstacle" and d.i == i]
        own.append(idx)
        if L[i] < 1e-9:
            per.append([((), np.stack([starts[i, :2], goals_[i, :2]]), 0.0)])
            continue
        found = vehicle_classes(mission, i, [decs[n].o for n in idx], starts[i, :2], goals_[i, :2], stbd[i],
                                objective=objective, T=T, k=MAX_CLASSES if k is None else max(k, 1))
        if not found:  # no free way in the graph: the straight route stands for every class
            found = [(tuple(decs[n].default for n in idx), np.stack([starts[i, :2], goals_[i, :2]]), math.inf)]
        per.append(found)
    pair_idx = [n for n, d in enumerate(decs) if d.kind == "pair"]
    costs = [_Cost(mission, i, objective, T) for i in range(V)]
    limit = MAX_CLASSES if k is None else max(k, 1)
    # the vehicles' classes in order of their summed cost (the first `limit` of the product)
    prods = sorted(itertools.product(*[range(len(p)) for p in per]),
                   key=lambda ix: sum(per[i][j][2] for i, j in enumerate(ix)))[:4 * limit]  # some merge, below
    c_all, r_all = _circles(mission)
    Dv = float(mission.vehicle_distance or 0.0)
    in_pairs = sorted({v for n in pair_idx for v in (decs[n].i, decs[n].j)})
    warp_sets = []
    if pair_idx and objective != "time" and len(WARPS) ** len(in_pairs) <= MAX_WARP_SETS:
        warp_sets = [tuple(dict(zip(in_pairs, ws)).get(i, 0.0) for i in range(V))
                     for ws in itertools.product(WARPS, repeat=len(in_pairs))]

    def cost_of(i, pos):
        return costs[i].timed(pos, T) if objective != "time" else costs[i].path(pos)

    seen = {}

    def keep(blocked, total, sides, paths, bumps, warps):
        key = tuple(sides)
        item = (blocked, total, key, paths, tuple(tuple(b) for b in bumps), tuple(warps))
        if key not in seen or item[:2] < seen[key][:2]:
            seen[key] = item

    def meet(pos):
        """Each pair's side where the two come closest in time; None where they come closer than D_v."""
        out = []
        for n in pair_idx:
            i, j = decs[n].i, decs[n].j
            gap = pos[j] - pos[i]
            d2 = np.sum(gap * gap, axis=1)
            k = int(np.argmin(d2))
            if math.sqrt(float(d2[k])) < Dv:
                return None
            out.append(1 if float(gap[k] @ stbd[i]) < 0 else -1)
        return tuple(out)

    cache = {}  # (vehicle, its class, warp) -> (positions, cost)
    for ix in prods:
        paths = tuple(per[i][j][1] for i, j in enumerate(ix))
        finite = all(np.isfinite(per[i][j][2]) for i, j in enumerate(ix))
        base = [0] * len(decs)
        for i, j in enumerate(ix):
            for n, s in zip(own[i], per[i][j][0]):
                base[n] = s
        if not pair_idx:
            keep(False, sum(per[i][j][2] for i, j in enumerate(ix)), base, paths, [()] * V, [0.0] * V)
            continue
        # the ways of giving way by pace alone (who reaches the meeting first), the paths kept
        reached = set()
        for warps in warp_sets:
            pos = []
            for i in range(V):
                key = (i, ix[i], warps[i])
                if key not in cache:
                    q = positions(paths[i], mission.N, (), stbd[i], warps[i])
                    cache[key] = (q, cost_of(i, q) if np.isfinite(per[i][ix[i]][2]) else math.inf)
                pos.append(cache[key][0])
            ps = meet(pos)
            if ps is None:
                continue
            sides = list(base)
            for n, side in zip(pair_idx, ps):
                sides[n] = side
            reached.add(ps)
            keep(False, sum(cache[i, ix[i], warps[i]][1] for i in range(V)), sides, paths, [()] * V, warps)
        for psides in itertools.product((+1, -1), repeat=len(pair_idx)):
            if psides in reached:
                continue
            # else the pair decisions' bumps; the bumped guess's own sides (a bump can carry a path
            # across an obstacle)
            bumps = [[] for _ in range(V)]
            for n, side in zip(pair_idx, psides):
                for v, b in decs[n].bumps[side]:
                    bumps[v].append(b)
            pos = [positions(p, mission.N, b, stbd[i]) for i, (p, b) in enumerate(zip(paths, bumps))]
            sides = list(base)
            for n in pair_idx:  # who passes whom where the two come closest in time
                i, j = decs[n].i, decs[n].j
                gap = pos[j] - pos[i]
                near = gap[int(np.argmin(np.sum(gap * gap, axis=1)))]
                sides[n] = 1 if float(near @ stbd[i]) < 0 else -1
            winds = False
            for i in range(V):  # the obstacles' sides of the bumped path: its rays' crossings again
                if own[i]:
                    cnt = _crossings(pos[i][:-1], pos[i][1:], c_all[[decs[n].o for n in own[i]]],
                                     _ray(stbd[i])).astype(int).sum(axis=0)
                    winds |= not np.all((cnt == 0) | (cnt == 1))
                    for n, cn in zip(own[i], cnt):
                        sides[n] = 1 if cn == 1 else -1
            if winds:
                continue  # the bumps wind a path round an obstacle: no class to fly
            clear = not len(r_all) or all(
                (np.linalg.norm(q[:, None, :] - c_all[None], axis=-1) >= r_all[None]).all() for q in pos)
            total = sum(cost_of(i, pos[i]) for i in range(V)) if finite else math.inf
            keep(not clear, total, sides, paths, bumps, [0.0] * V)
    combos = sorted(seen.values(), key=lambda c: c[:2])
    if k is not None:
        combos = combos[:k]
    across = tuple(np.asarray(a, float) for a in stbd)
    return [RoadClass(s, p, b, float(cst), r + 1, not blocked, across, w)
            for r, (blocked, cst, s, p, b, w) in enumerate(combos)]


def drawn(rc: RoadClass, n: int = 200) -> tuple:
    """The class's paths as a map draws them: ``n`` points per vehicle along each polyline, moved
    by its bumps (one ``(n, 2)`` array per vehicle)."""
    return tuple(resample(p, n, b, a)[0] for p, b, a in zip(rc.paths, rc.bumps, rc.across))
