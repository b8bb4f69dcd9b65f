"""Multi-start: the best plan over the ways around obstacles and other vehicles.

PRONTO, like any Newton method, finds the local optimum nearest its start.  The
obstacles near a route and the vehicles whose routes meet split the plans into
*classes* (pass an obstacle on one side or the other, give way to port or to
starboard), and the default guess (:func:`build.guess`) picks one class, not
necessarily the best: Example 2 passes below its obstacle at 0.756 Wh when passing
above, into the stronger favourable current, costs 0.65 Wh.

:func:`candidates` makes one guess per class — one *decision* per (vehicle,
obstacle) whose safety circle comes within a corridor of the vehicle's straight
route, two sides each; one per pair of vehicles whose straight routes meet, two
ways of giving way each; one per vehicle whose straight route crosses land (a gridded current's
NaN cells, :func:`build.land_crossings`), the two sides of the land, whose other side is tried
alone (:data:`LAND_FLIPS_ALONE`) — with the default guess first, then the classes one
decision away from it, then two, …, then wider swings of the same classes; capped
at ``starts`` and padded to it (repeats of the default guess), so that a mission
shape and ``starts`` make one compiled program whatever its geometry.

:func:`solve_energy` and :func:`solve_time` run them, on a CPU, as a sweep through the compiled
programs of a single plan (:class:`_Sweep`; :func:`starts_mode`): each start solved on the
plan's coarse grid (:func:`pronto_jax.missions.build.coarse_factor`), the wider swings only
for classes no start has reached; the cheapest class interpolated onto the full grid, polished
there from the last barrier stage and verified like any plan; a minimum-energy class within
:data:`POLISH_MARGIN` of it polished too.  A class whose polish fails is retried from its next
start, then from its coarse plan with the barrier restarted, before a costlier class is taken
(the message says so).  Minimum time solves every start with its own T free
(:func:`.mintime.time_problem`): no search over T unless no start gives a valid plan.  On an
accelerator :func:`_multistart` solves all starts in ONE compiled, ``vmap``-ped call (in chunks
of ``pronto_jax.diff.batch.CPU_CHUNK`` on a CPU): on a coarse grid of about :data:`COARSE_STEPS`
steps, the best :data:`POLISH` candidates of distinct solved classes polished and verified on
the full grid.  The best *valid* polished plan is the result; every start solved is reported
(:class:`Candidate`).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.diff.batch import chunk_size
from pronto_jax.core.solution import Status, status_name
from pronto_jax.core import solver
from pronto_jax.core.solver import coarsen_guess
from pronto_jax.vehicles import medusa
from pronto_jax.missions import build, mintime, plan, programs, result, search
from pronto_jax.missions.spec import Mission, check_number

#: The coarse grid has at least this many steps (the largest factor of N that leaves them).
COARSE_STEPS = 50
#: Candidates polished on the full grid (the best of distinct classes on the coarse grid).
POLISH = 2
#: Half-width of the corridor around a straight route, as a fraction of its length (and
#: at least the obstacle's radius + safety): obstacles in it are passed on either side.
CORRIDOR = 0.25
#: Swing of the guess round an obstacle, in safety radii from its centre.
SWING = 1.3
#: The narrowest bump of a guess round an obstacle (a fraction of the route's length).
BUMP_WIDTH = 0.15
#: The wider variants of each class swing this much further (one start per factor, while
#: ``starts`` leaves room).
WIDER = (1.7, 2.5, 3.5)

#: The other side of land is tried alone: a start flips one land decision (:class:`Decision`) and
#: nothing else.  Every combination would multiply the starts by 2 per vehicle crossing land
#: (missions/ocean_gyre.toml: 8 starts instead of 4, its plan the same 40.8489 Wh) and no quick cost
#: ranks the sides: the roadmap's and the guesses' own energies put the costlier side of
#: missions/gyre_ensemble.toml's island first (BENCHMARKS.md, the sides of land).
LAND_FLIPS_ALONE = True

#: Times the multi-start program has been traced (compiled), for tests.
TRACE_COUNT = {"multistart": 0}


# -- classes and guesses -----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Decision:
    """A binary choice of route class.

    ``kind`` "obstacle" (vehicle ``i`` passes obstacle ``o`` with the obstacle to its
    port, side −1, or starboard, side +1 — relative to its straight route), "pair"
    (vehicles ``i < j`` give way to starboard, +1, or to port, −1) or "land" (vehicle ``i``,
    whose straight route crosses land, passes it on its route's starboard, +1, or port, −1:
    :func:`build.land_crossings`); ``default``: the side of the default guess; ``bumps``:
    side -> [(vehicle, (amplitude, s0, width))].  ``slot``: the decision's place in the class
    bits of the mission structure (``i * O + o`` for obstacles, ``V * O + pair index`` for
    pairs, ``V * O + pairs + i`` for land, :func:`n_bits`).  ``mark``: a land decision's point
    of the straight route deepest in the land (the class bits' reference).
    """

    kind: str
    i: int
    j: Optional[int]
    o: Optional[int]
    default: int
    bumps: dict
    slot: int
    mark: Optional[tuple] = None


def n_bits(structure) -> int:
    """The length of the class bits (:func:`_class_bits`) of a mission structure: one per
    (vehicle, padded obstacle), one per pair of vehicles where collisions count, one per vehicle
    where the current has land."""
    V = structure.n_vehicles
    return (V * structure.n_obstacles + (len(build.pairs(V)) if structure.collisions else 0)
            + (V if structure.land else 0))


def land_marks(mission: Mission, decs) -> Optional[np.ndarray]:
    """``(V, 3)`` rows ``(x, y, active)``: the land decisions' marks (:class:`Decision`) per
    vehicle, for :func:`_class_bits`; None where the mission's current has no land."""
    if not build.structure_of(mission).land:
        return None
    rows = np.zeros((mission.n_vehicles, 3))
    for d in decs:
        if d.kind == "land":
            rows[d.i] = (d.mark[0], d.mark[1], 1.0)
    return rows


def _routes(mission, x0, goals):
    V = mission.n_vehicles
    starts = build.initial_state(mission).reshape(V, build.NX)[:, :3] if x0 is None else \
        np.asarray(x0).reshape(V, build.NX)[:, :3]
    goals = np.array([v.goal for v in mission.vehicles], dtype=float) if goals is None else np.asarray(goals)
    d = goals[:, :2] - starts[:, :2]
    L = np.linalg.norm(d, axis=1)
    e = np.where(L[:, None] > 1e-9, d / np.maximum(L, 1e-9)[:, None],
                 np.stack([np.cos(starts[:, 2]), np.sin(starts[:, 2])], axis=1))
    stbd = np.stack([-e[:, 1], e[:, 0]], axis=1)  # heading (cos ψ, sin ψ) -> starboard (−sin ψ, cos ψ)
    return starts, goals, L, e, stbd


def decisions(mission: Mission, *, x0=None, goals=None) -> list:
    """The route decisions of ``mission`` (see :class:`Decision`), obstacles first."""
    V = mission.n_vehicles
    O = build.structure_of(mission).n_obstacles  # the slots follow the padded obstacle bucket
    starts, goals, L, e, stbd = _routes(mission, x0, goals)
    out = []
    for i in range(V):
        if L[i] < 1e-9:
            continue
        for o, ob in enumerate(mission.obstacles):
            D = ob.clearance_radius
            rel = np.asarray(ob.center) - starts[i, :2]
            along, lat = float(rel @ e[i]), float(rel @ stbd[i])
            if not (-D < along < L[i] + D and abs(lat) - D < max(CORRIDOR * L[i], D)):
                continue
            s0 = min(max(along / L[i], 0.05), 0.95)
            width = max(2.0 * D / L[i], BUMP_WIDTH)
            bumps = {}
            for side in (+1, -1):
                # the path at s0 passes SWING·D from the centre on this side; no bump where the
                # straight route already does
                target = lat + side * SWING * D
                amp = 0.0 if side * (0.0 - target) >= 0 else target / max(math.sin(math.pi * s0), 0.3)
                bumps[side] = [(i, (amp, s0, width))]
            out.append(Decision("obstacle", i, None, o, -1 if lat > 0 else +1, bumps, i * O + o))
    if mission.vehicle_distance is not None and V > 1:
        Dv = mission.vehicle_distance
        s = np.linspace(0.0, 1.0, 201)
        paths = starts[:, None, :2] + s[None, :, None] * (goals[:, None, :2] - starts[:, None, :2])
        for k, (i, j) in enumerate(build.pairs(V)):
            gap = np.linalg.norm(paths[i] - paths[j], axis=1)
            if gap.min() < 1.5 * Dv:
                sk = float(s[int(np.argmin(gap))])
                bumps = {side: [(i, (side * 1.5 * Dv, sk, 0.35)), (j, (side * 1.5 * Dv, sk, 0.35))]
                         for side in (+1, -1)}
                out.append(Decision("pair", i, j, None, +1, bumps, V * O + k))
    st = build.structure_of(mission)
    base = V * O + (len(build.pairs(V)) if st.collisions else 0)
    for c in build.land_crossings(mission, starts, goals):
        if c.default is None or c.bumps[-c.default] is None:
            continue  # no bump finds the land's other side: nothing to choose
        out.append(Decision("land", c.i, None, None, c.default, {side: [(c.i, b)] for side, b in c.bumps.items()},
                            base + c.i, mark=c.mark))
    return out


def _side_words(mission, dec: Decision, side: int, stbd) -> str:
    if dec.kind == "pair":
        return f"vehicles {dec.i + 1}-{dec.j + 1} give way to {'starboard' if side > 0 else 'port'}"
    if dec.kind == "land":
        who = f"vehicle {dec.i + 1} passes" if mission.n_vehicles > 1 else "passes"
        # the land on the route's port when the path passes to its starboard
        rel = f"the land on its {'port' if side > 0 else 'starboard'} side"
        if getattr(mission, "geo", None) is None:
            return f"{who} with {rel}"
        off = side * stbd[dec.i]  # geo: local x north, y east
        where = ("east" if off[1] > 0 else "west") if abs(off[1]) >= abs(off[0]) else \
            ("north" if off[0] > 0 else "south")
        return f"{who} {where} of the land ({rel})"
    off = side * stbd[dec.i]  # the path's side of the obstacle, in the plane of the map
    if abs(off[1]) >= abs(off[0]):
        where = "above" if off[1] > 0 else "below"
    else:
        where = "right of it" if off[0] > 0 else "left of it"
    who = f"vehicle {dec.i + 1}: " if mission.n_vehicles > 1 else ""
    return f"{who}obstacle {dec.o + 1} {where}"


def plan_sides(mission: Mission, decs, x, *, x0=None, goals=None) -> tuple:
    """The side (+1 / −1, as :class:`Decision` counts them) of every decision in ``decs`` that the
    plan ``x (N+1, 6V)`` takes: :func:`_class_bits` on the host, the obstacles where ``mission``
    has them (for :func:`class_words`)."""
    st = build.structure_of(mission)
    rows = np.zeros((st.n_obstacles, 3))  # only the centres and the active rows matter (not the current's data)
    rows[:, 2] = 1.0
    for o, ob in enumerate(mission.obstacles):
        rows[o] = (ob.center[0], ob.center[1], ob.clearance_radius)
    params = dict(obstacles=rows, obstacle_active=(np.arange(st.n_obstacles) < len(mission.obstacles)).astype(float))
    stbd = _routes(mission, x0, goals)[4]
    bits = _class_bits(st, _HostParams(params), np.asarray(x), stbd, xp=np, land=land_marks(mission, decs))
    return tuple(1 if bits[d.slot] else -1 for d in decs)


@dataclasses.dataclass(frozen=True)
class _HostParams:
    """What :func:`_class_bits` reads of a problem: its ``params``."""
    params: dict


#: In the words of a plan's class (:func:`class_words` with ``x``), a pair of vehicles is named only
#: when the plan brings them within this many D_v of each other; the others are counted.
MEET = 1.5


def class_words(mission: Mission, decs, sides, *, x0=None, goals=None, x=None) -> str:
    """A route class in words: ``"obstacle 1 above / vehicles 1-2 give way to port"``.  With a
    plan ``x (N+1, 6V)`` of a fleet of 3 or more, the ways of giving way only of the pairs that meet
    in it (within :data:`MEET` · D_v), and a count of the others: a fleet's message stays readable."""
    stbd = _routes(mission, x0, goals)[4]
    named = list(zip(decs, sides))
    if x is not None and mission.vehicle_distance is not None and mission.n_vehicles >= 3:
        pos = np.asarray(x).reshape(np.shape(x)[0], mission.n_vehicles, build.NX)[..., :2]
        near = lambda d: np.min(np.linalg.norm(pos[:, d.i] - pos[:, d.j], axis=-1)) < MEET * mission.vehicle_distance
        named = [(d, s) for d, s in named if d.kind != "pair" or near(d)]
    words = " / ".join(_side_words(mission, d, s, stbd) for d, s in named) or "the only way"
    rest = len(decs) - len(named)
    if rest:
        words += f" ({rest} other pair{'s' if rest > 1 else ''} of vehicles never within {MEET:g} D_v)"
    return words


@dataclasses.dataclass(frozen=True)
class Start:
    """One initial guess of the multi-start: its class (``sides``, one per decision), the
    bumps that make it, and whether it is the default guess, a wider variant, padding or a class
    of the roadmap (``rank``: its place in the roadmap's ranking, ``road``: the
    :class:`.roadmap.RoadClass` whose paths make its guess, :func:`start_guess`)."""

    sides: tuple
    bumps: Optional[list]  # None: the default guess (build.lateral_offsets)
    kind: str  # "default", "class", "wider", "padding", "roadmap"
    rank: Optional[int] = None
    road: Optional[object] = dataclasses.field(default=None, repr=False, compare=False)


def start_guess(mission: Mission, T, start: Optional[Start], *, x0=None, goals=None):
    """The guess curve of a start (:func:`.roadmap.guess` along a roadmap class's paths, else
    :func:`build.guess` with the start's bumps; the default guess for None)."""
    if start is not None and start.road is not None:
        from pronto_jax.missions import roadmap
        return roadmap.guess(mission, T, start.road, x0=x0, goals=goals)
    return build.guess(mission, T, x0=x0, goals=goals, bumps=None if start is None else start.bumps)


def starts_of(mission: Mission, starts: int, *, x0=None, goals=None, objective=None, T=None, spare: int = 0):
    """``(decisions, [Start] * starts)``: the default guess, the other classes by the
    number of decisions they flip (fewest first), the wider swings, then padding.  Where the
    decisions make more classes than ``starts`` (:func:`.roadmap.wanted`), the ``starts``
    cheapest classes of the roadmap instead, in its order (:func:`.roadmap.classes`, its quick
    cost for ``objective`` at ``T``, default the mission's; no padding: fewer where it finds
    fewer), the rest ranked out before any solve; with ``spare``, up to that many more of the
    roadmap's classes after them (the sweep solves them with the iterations its pruning freed,
    :meth:`_Sweep.sweep`)."""
    decs = decisions(mission, x0=x0, goals=goals)
    if starts > 1 and (2 ** len(decs) > starts or {d.kind for d in decs} == {"obstacle", "pair"}):  # only where wanted
        from pronto_jax.missions import roadmap
        road = roadmap.classes(mission, decs, x0=x0, goals=goals, objective=objective, T=T, k=starts + spare) \
            if roadmap.wanted(mission, decs, starts) else []
        if road:
            return decs, [Start(c.sides, None, "roadmap", rank=c.rank, road=c) for c in road]
    V = mission.n_vehicles
    default = tuple(d.default for d in decs)

    def bumps_of(sides, scale=1.0):
        b = [[] for _ in range(V)]
        # the land's bumps where a start takes the other side of some land (a start that keeps every
        # land side the default's is the one it was without land decisions)
        flipped = any(s != d.default for d, s in zip(decs, sides) if d.kind == "land")
        for d, s in zip(decs, sides):
            if d.kind == "land" and not flipped:
                continue
            k = 1.0 if d.kind == "land" else scale  # a land bump is sized to clear the land already
            for v, (amp, s0, w) in d.bumps[s]:
                b[v].append((amp * k, s0, w * (k if d.kind == "obstacle" else 1.0)))
        return b

    out = [Start(default, None, "default")]
    classes = [default]
    land = {n for n, d in enumerate(decs) if d.kind == "land"}
    for k in range(1, len(decs) + 1):
        for flip in itertools.combinations(range(len(decs)), k):
            if len(out) >= starts:
                break
            if LAND_FLIPS_ALONE and k > 1 and land & set(flip):
                continue  # the other side of land alone (LAND_FLIPS_ALONE)
            sides = tuple(-s if n in flip else s for n, s in enumerate(default))
            out.append(Start(sides, bumps_of(sides), "class"))
            classes.append(sides)
    for scale in WIDER:
        for sides in classes:
            if len(out) >= starts:
                break
            if any(s != d.default for d, s in zip(decs, sides) if d.kind == "land"):
                continue  # no wider swings of the other side of land
            wider = bumps_of(sides, scale)
            if any(amp != 0.0 for b in wider for amp, _, _ in b):
                out.append(Start(sides, wider, "wider"))
    while len(out) < starts:
        out.append(Start(default, None, "padding"))
    return decs, out[:starts]


def distinct_classes(mission: Mission, *, x0=None, goals=None) -> int:
    """How many route classes the mission's decisions make (1: nothing to choose)."""
    return 2 ** len(decisions(mission, x0=x0, goals=goals))


def coarse_factor(N: int, min_steps: int = COARSE_STEPS, max_factor: Optional[int] = None) -> int:
    """The largest factor k of N (2 or more) leaving ``N / k >= min_steps`` (and ``k <= max_factor``
    when given); 1 when none."""
    ks = [k for k in range(2, N + 1) if N % k == 0 and N // k >= min_steps
          and (max_factor is None or k <= max_factor)]
    return max(ks) if ks else 1


# -- the batched program -------------------------------------------------------------------------
def _class_bits(structure, problem, x, stbd, xp=jnp, land=None):
    """Which side of each (vehicle, obstacle), of each pair and of land the plan ``x (N+1, nV)`` takes.

    Returns bools ``(n_bits(structure),)``: obstacle (i, o) True when the path's closest point to
    the centre lies to the centre's starboard (of vehicle i's straight route, ``stbd (V, 2)``);
    pair (i, j) True when j passes i on i's port side (both gave way to starboard); land (i), where
    the structure has land, True when vehicle i's path, where it comes abreast of its land mark
    (``land (V, 3)``: :func:`land_marks`; inactive rows, or ``land`` None, no side), lies to the
    mark's starboard.  ``xp``: ``jnp`` (traced) or ``np`` (host arrays, no JAX dispatch)."""
    V, O = structure.n_vehicles, structure.n_obstacles
    x, stbd = (np.asarray(x), np.asarray(stbd)) if xp is np else (x, stbd)
    pos = x.reshape(x.shape[0], V, build.NX)[..., :2]
    bits = []
    if O:
        c = xp.asarray(problem.params["obstacles"])[:, :2]
        rel = pos[:, :, None, :] - c[None, None, :, :]  # (N+1, V, O, 2)
        k = xp.argmin(xp.sum(rel * rel, axis=-1), axis=0)  # (V, O)
        closest = xp.take_along_axis(rel, k[None, :, :, None], axis=0)[0]  # (V, O, 2)
        side = xp.sum(closest * stbd[:, None, :], axis=-1) > 0
        active = xp.asarray(problem.params["obstacle_active"])[None, :] > 0.5
        bits.append((side & active).reshape(-1))  # padding: no side
    P = build.pairs(V) if structure.collisions else []
    if P:
        pi, pj = np.array([a for a, _ in P]), np.array([b for _, b in P])
        d = pos[:, pj] - pos[:, pi]  # (N+1, pairs, 2)
        k = xp.argmin(xp.sum(d * d, axis=-1), axis=0)
        closest = xp.take_along_axis(d, k[None, :, None], axis=0)[0]
        bits.append(xp.sum(closest * stbd[pi], axis=-1) < 0)
    if structure.land:
        if land is None:
            bits.append(xp.zeros((V,), bool))
        else:
            land = xp.asarray(land)
            ahead = xp.stack([stbd[:, 1], -stbd[:, 0]], axis=-1)  # the route's direction from its starboard
            rel = pos - land[None, :, :2]  # (N+1, V, 2)
            along = xp.abs(xp.sum(rel * ahead[None], axis=-1))
            k = xp.argmin(along, axis=0)  # (V,): where the path comes abreast of the mark
            abreast = xp.take_along_axis(rel, k[None, :, None], axis=0)[0]
            bits.append((xp.sum(abreast * stbd, axis=-1) > 0) & (land[:, 2] > 0.5))
    return xp.concatenate(bits) if bits else xp.zeros((0,), bool)


def _energy_wh(problem, sol, V):
    h = sol.t[1] - sol.t[0]
    per = jax.vmap(lambda uu, vp: h * jnp.sum(jax.vmap(medusa.power, (0, None))(uu, vp)) / 3600.0,
                   (1, 0))(sol.u.reshape(-1, V, build.NU), problem.params["vehicles"])
    return jnp.sum(per)


def _map(fn, xs, chunk):
    """``vmap(fn)`` over the leading axis of ``xs``, in chunks of ``chunk`` one after another."""
    if chunk is None or chunk >= jax.tree.leaves(xs)[0].shape[0]:
        return jax.vmap(fn)(xs)
    return jax.lax.map(fn, xs, batch_size=chunk)


def _pick(score, bits, mask, P):
    """``P`` indices: the best scores of distinct classes, then the best others, then by index."""
    S = score.shape[0]
    idx = jnp.arange(S)
    taken = jnp.zeros(S, bool)
    chosen = []
    for _ in range(P):
        same = jnp.zeros(S, bool)
        for c in chosen:
            same |= jnp.all((bits == bits[c]) | ~mask, axis=1)
        fresh = jnp.where(taken | same, jnp.inf, score)  # a class not yet chosen
        other = jnp.where(taken, jnp.inf, score)  # any other solved start
        first = jnp.where(taken, S, idx)  # else the first start not yet chosen
        c = jnp.where(jnp.isfinite(jnp.min(fresh)), jnp.argmin(fresh),
                      jnp.where(jnp.isfinite(jnp.min(other)), jnp.argmin(other), jnp.argmin(first)))
        chosen.append(c)
        taken = taken.at[c].set(True)
    return jnp.stack(chosen)


@functools.partial(jax.jit, static_argnames=("structure", "options", "coarse", "polish", "chunk"))
def _multistart(problem, gx, gu, stbd, mask, land, *, structure, options, coarse, polish, chunk):
    """Every guess solved on the coarse grid, the best ``polish`` polished and verified; one program."""
    TRACE_COUNT["multistart"] += 1
    from pronto_jax.core.solver import solve
    V = structure.n_vehicles
    full_check = lambda g: programs.solve_and_check(structure, problem, g, options)  # noqa: E731
    if coarse == 1:
        sols, resims, mts = _map(full_check, (gx, gu), chunk)
        bits = jax.vmap(lambda x: _class_bits(structure, problem, x, stbd, land=land))(sols.x)
        return dict(sols=sols, resims=resims, metrics=mts, bits=bits,
                    energy=jnp.sum(mts["energy_wh"], axis=-1), picks=jnp.arange(gx.shape[0]))
    N = problem.N
    pc = problem.replace(N=N // coarse)
    cx, cu = jax.vmap(lambda x, u: coarsen_guess(x, u, coarse))(gx, gu)
    coarse_sols = _map(lambda g: solve(pc, g, options=options), (cx, cu), chunk)
    bits = jax.vmap(lambda x: _class_bits(structure, problem, x, stbd, land=land))(coarse_sols.x)
    energy = jax.vmap(lambda s: _energy_wh(pc, s, V))(coarse_sols)
    score = jnp.where(coarse_sols.converged, coarse_sols.raw_cost, jnp.inf)
    picks = _pick(score, bits, mask, polish)
    sub = jax.tree.map(lambda a: a[picks], coarse_sols)
    s = (jnp.arange(coarse) / coarse)[None, :, None]

    def fine(xc, uc):  # the coarse solution on the full grid: states linear, inputs held
        xf = (xc[:-1, None, :] * (1.0 - s) + xc[1:, None, :] * s).reshape(N, -1)
        return jnp.concatenate([xf, xc[-1:]], axis=0), jnp.repeat(uc, coarse, axis=0)

    px, pu = jax.vmap(fine)(sub.x, sub.u)
    last = options.replace(first_stage=-1)
    sols, resims, mts = jax.vmap(lambda x, u: programs.solve_and_check(structure, problem, (x, u), last))(px, pu)
    pbits = jax.vmap(lambda x: _class_bits(structure, problem, x, stbd, land=land))(sols.x)
    return dict(sols=sols, resims=resims, metrics=mts, bits=pbits, energy=jnp.sum(mts["energy_wh"], axis=-1),
                picks=picks, coarse=dict(status=coarse_sols.status, raw_cost=coarse_sols.raw_cost,
                                         converged=coarse_sols.converged, bits=bits, energy=energy,
                                         x=coarse_sols.x))


# -- the multi-start as a sweep of one compiled single-start program (CPU) ---------------------------
#: Minimum-energy classes whose coarse cost is within this fraction of the cheapest class's are
#: polished too (the coarse grid can mis-rank classes that close).  Minimum time polishes the
#: fastest class alone: the coarse grid's T is within 0.02 % of the full grid's (Example 3:
#: 29.106 s against 29.102 s), far closer than any two classes that matter.
POLISH_MARGIN = 0.01
#: Starts of one class polished before the class is given up (then once more with the barrier
#: restarted from the coarse plan).
POLISH_TRIES = 2
#: A sweep whose starts' work on the full grid, ``starts · N · n³`` (n states), reaches this takes
#: the coarse grid on a first run too (:meth:`_Sweep._coarse_pays`), not only once the coarse
#: chain is compiled: issue 30's six vehicles swapping on a circle (8 starts, N = 500, n = 36:
#: 1.9e8) planned in 57 s on a first run and 45 s on the second with the full grid, 32 s and
#: 11 s with the coarse chain (BENCHMARKS.md, fleets that keep in touch); a single vehicle's
#: (n = 6: 8.6e5 at 8 starts) or two vehicles' (n = 12) multi-starts keep the full grid.
COARSE_SWEEP_WORK = 2e7


#: Early pruning of the sweep's starts (:meth:`_Sweep.pruning`, issue 33).  A start whose cost at
#: the end of a barrier stage (before the last) is above the cheapest start's at the same stage by
#: more than ``PRUNE_MARGIN · sqrt(ε_s / ε_0)`` of it is stopped there: the barrier terms' share of
#: the cost, and with it how far the stages' costs can mis-rank two classes, falls with ε
#: (measured: ocean_gyre's four starts, stage costs over their final costs spread 25 %, 4 % and
#: 0.2 % at ε = 1, 0.1, 0.01; the margins are 60 %, 19 % and 6 %).
PRUNE_MARGIN = 0.6
#: A start whose stage ends within this (m) of a solved start's at the end of the same stage, in
#: every vehicle's position at every grid point, and at its cost (solver.SAME_COST), is stopped:
#: it is headed for that start's plan.
PRUNE_NEAR = 0.25
#: Early pruning on (False: every start solved to the end, as before issue 33).
PRUNING = True


#: Spare classes of the roadmap a sweep may solve, per start (:func:`starts_of`'s ``spare``): with
#: the iterations that its starts pruned for their cost did not take (a whole solve's, the first
#: converged start's, less theirs).  Starts pruned as duplicates of a solved one free none: the
#: classes of such a mission fall together, and the time is the user's.
SPARE = 1


def _cost_pruned(sol, pruning) -> bool:
    """Whether a pruned solve stopped for its cost, not as a duplicate: both are decided where a
    stage ends (solver._pruned), so the stage it stopped at ended above its ceiling."""
    sc = np.asarray(sol.history.stage_cost)
    ceiling = np.asarray(pruning.ceiling)[len(pruning.ceiling) - len(sc):]
    stage = int(np.flatnonzero(np.isfinite(sc))[-1])
    return bool(sc[stage] > ceiling[stage])


def prune_margins(options) -> np.ndarray:
    """The relative margins of :data:`PRUNE_MARGIN` at each barrier stage of ``options``."""
    eps, _ = options.schedules(True)
    return PRUNE_MARGIN * np.sqrt(np.asarray(eps) / float(eps[0]))


class _Sweep:
    """The multi-start of one mission as single-start programs run start after start.

    The programs are a single plan's (:func:`plan.single_program`), so a multi-start compiles
    what a single plan of its shape compiles and shares it: its coarse-to-fine chain (the
    coarse solve, the full-grid solve from it, the verification) once that is compiled, in this
    process or on disk (``pronto-jax warmup``; ``coarse=True`` always, ``False`` never), and
    until then the full-grid solve from each guess and the verification: a first run compiles
    two programs instead of three (Example 3's time to plan: 15 s with the chain); a sweep whose
    starts' full-grid work reaches :data:`COARSE_SWEEP_WORK` (a fleet's) takes the chain at once.  Every start
    is solved by the one first executable; the cheapest class is polished on the full grid (with
    the chain) and verified (:meth:`polish`); another class only when its cost is within
    :data:`POLISH_MARGIN` of the best, or when the best class's polishes all fail.  ``objective = "time"``: every start with its own T free
    (:func:`.mintime.time_problem`), no search over T.
    """

    def __init__(self, mission, starts, x0, goals, objective, T=None, T_bounds=None, coarse=None, T0=None):
        self.mission, self.x0, self.goals, self.objective = mission, x0, goals, objective
        self.decs, all_starts = starts_of(mission, starts, x0=x0, goals=goals, objective=objective, T=T,
                                          spare=SPARE * starts if PRUNING else 0)
        self.starts = [s for s in all_starts if s.kind != "padding"]  # repeats of the default: not solved again
        self.n_main = min(len(self.starts), starts)  # the rest: spare roadmap classes (sweep)
        self.structure = st = build.structure_of(mission)
        if objective == "time":
            bounds = mission.T_bounds if T_bounds is None else tuple(float(b) for b in T_bounds)
            self.problem = mintime.time_problem(mission, x0=x0, goals=goals, T_bounds=bounds, T0=T0)
            self.options = mintime.time_options(mission)
            T_guess, T_step = float(self.problem.T), float(bounds[1])
        else:
            self.problem = build.build_problem(mission, T, x0=x0, objective=objective, goals=goals)
            self.options = build.options(mission)
            T_guess = T_step = float(T)
        self.T_guess = T_guess
        self.guesses = [start_guess(mission, T_guess, s, x0=x0, goals=goals) for s in self.starts[:self.n_main]]
        self.c = build.coarse_factor(mission, T=T_step, x0=x0, goals=goals)
        V, O = mission.n_vehicles, st.n_obstacles
        mask = np.zeros(n_bits(st), bool)
        for d in self.decs:
            mask[d.slot] = True
        self.mask = mask
        # the bits a wider swing aims at: not the land's (a wider start keeps the default sides of land,
        # without their bumps, as the start it widens; starts_of)
        self.aimed = mask.copy()
        for d in self.decs:
            if d.kind == "land":
                self.aimed[d.slot] = False
        self.stbd = jnp.asarray(_routes(mission, x0, goals)[4])
        self.land = land_marks(mission, self.decs)
        check = (programs.check_program, (self.problem, None), dict(structure=st))
        g0 = self.guesses[0]
        chain = None
        if self.c > 1:
            pc, gc0 = solver.coarse_problem(self.problem, g0, self.c)
            chain = [(programs.solve_program, (pc, gc0, programs.no_pruning(pc, self.options)),
                      dict(options=solver.coarse_options(self.options))),
                     (programs.refine_program, (self.problem, None, g0), dict(options=self.options)), check]
            if not (coarse or (coarse is None and (plan.coarse_ready(chain) or self._coarse_pays()))):
                chain, self.c = None, 1  # the full grid until the coarse chain is compiled (as a single plan)
        if chain is not None:
            self.coarse_problem = pc
            self.programs = chain
        else:
            self.coarse_problem = self.problem
            self.programs = [(programs.solve_program, (self.problem, g0, programs.no_pruning(self.problem, self.options)),
                              dict(options=self.options)), check]
        self.calls = 0  # PRONTO calls: the sweep over the starts is one, each polish another
        self.t0 = time.perf_counter()
        self.run_s = 0.0
        self.pending = plan.start_single(self.programs)

    def _coarse_pays(self) -> bool:
        """Whether the starts' full-grid solves would cost more than the coarse chain's extra
        compile (the coarse solve's program), even on a first run: their work ``starts · N · n³``
        (the Riccati sweeps') of at least :data:`COARSE_SWEEP_WORK`."""
        n = int(self.problem.n_states)
        return len(self.starts) * int(self.problem.N) * n ** 3 >= COARSE_SWEEP_WORK

    def _run(self, pending, *args):
        exe = pending.result()[0]
        t = time.perf_counter()
        out = jax.block_until_ready(exe(*args))
        self.run_s += time.perf_counter() - t
        return out

    def sweep(self):
        """The starts solved on the coarse grid (the full grid when it has none), in their order;
        a wider variant only while its class has not been reached by a start solved before it
        (wider swings are there for classes that the narrow guess misses).  Returns the indices
        solved and their solutions, class bits, coarse energies (Wh) and scores (the cost without
        barrier terms; inf where the solve did not converge)."""
        pc = self.coarse_problem
        reached, done, sols, bits = set(), [], [], []
        refs = []  # (raw cost, class bits, stage iterates, stage costs) of the converged starts
        freed, full = 0, None  # iterations freed by starts pruned for their cost; a whole solve's
        for k, st in enumerate(self.starts):
            if k >= self.n_main:  # a spare class of the roadmap: while freed iterations remain
                if freed <= 0:
                    break
                self.guesses.append(start_guess(self.mission, self.T_guess, st, x0=self.x0, goals=self.goals))
            if st.kind == "wider" and (self.start_bits(st) & self.aimed).tobytes() in reached:
                continue
            g = self.guesses[k]
            guess = solver.coarsen_guess(*g, self.c) if self.c > 1 else g
            pruning = self.pruning(refs)
            sol = self._run(self.pending[0], pc, guess, pruning)
            b = _class_bits(self.structure, pc, np.asarray(sol.x), self.stbd, xp=np, land=self.land) & self.mask
            it = int(sol.iterations)
            if bool(sol.converged) or int(sol.status) == Status.PRUNED:
                reached.add((b & self.aimed).tobytes())
            if bool(sol.converged) and np.isfinite(float(sol.raw_cost)):
                h = sol.history
                refs.append((float(sol.raw_cost), b.tobytes(), np.asarray(h.stage_x), np.asarray(h.stage_cost)))
                full = it if full is None else full
            if k >= self.n_main:
                freed -= it
            elif int(sol.status) == Status.PRUNED and full is not None and _cost_pruned(sol, pruning):
                freed += full - it
            done.append(k), sols.append(sol), bits.append(b)
        self.calls += 1
        h = [float(np.asarray(s.t)[1] - np.asarray(s.t)[0]) for s in sols]
        energy = np.array([_energy_host(pc, np.asarray(s.u), hk, self.mission.n_vehicles) for s, hk in zip(sols, h)])
        score = np.array([float(s.raw_cost) if bool(s.converged) and np.isfinite(float(s.raw_cost)) else np.inf
                          for s in sols])
        return done, sols, np.stack(bits), energy, score

    def pruning(self, refs) -> solver.Pruning:
        """The early pruning of the next start from the starts solved before it (``refs``, see
        :meth:`sweep`; :class:`pronto_jax.core.solver.Pruning`): the cheapest converged start's
        stage costs with :func:`prune_margins` as the ceiling, and the stage iterates of the
        :data:`programs.PRUNE_REFS` cheapest converged starts of distinct classes as references,
        compared in the vehicles' positions to :data:`PRUNE_NEAR`."""
        pr = programs.no_pruning(self.coarse_problem, self.options)
        if not refs or not PRUNING:
            return pr
        ranked, seen = [], set()
        for r in sorted(refs, key=lambda r: r[0]):
            if r[1] not in seen:
                seen.add(r[1])
                ranked.append(r)
        S = pr.ceiling.shape[0]
        raw, _, _, best = ranked[0]
        best = np.concatenate([np.full(S - best.shape[0], np.nan), best])  # a schedule of fewer stages: its last
        margin = prune_margins(self.options)
        ceiling = best + margin * np.maximum(np.abs(best), abs(raw))
        ceiling = np.where(np.isfinite(ceiling), ceiling, np.inf)
        ceiling[-1] = np.inf  # the last stage ends converged: nothing is pruned for its cost
        x, x_cost = np.array(pr.x), np.array(pr.x_cost)
        for i, r in enumerate(ranked[:x.shape[0]]):
            x[i, S - r[2].shape[0]:] = r[2]
            x_cost[i, S - r[3].shape[0]:] = r[3]
        scale = np.zeros(pr.scale.shape)
        pos = np.arange(self.mission.n_vehicles)[:, None] * build.NX + np.arange(2)[None]
        scale[pos.ravel()] = 1.0 / PRUNE_NEAR
        return solver.Pruning(ceiling, x, x_cost, scale)

    def start_bits(self, start) -> np.ndarray:
        """The class bits (:func:`_class_bits`' layout) of the class a start was built in."""
        b = np.zeros_like(self.mask)
        for d, side in zip(self.decs, start.sides):
            b[d.slot] = side > 0
        return b

    def polish(self, sol_c, guess, restart=False):
        """The full-grid plan from a coarse solution, verified: ``(sol, resim, metrics)``.
        ``restart``: the whole barrier schedule again, from the coarse plan (not its last stage)."""
        if self.c > 1:
            if restart:
                guess = solver._interpolate(sol_c, self.c)
                sol_c = dataclasses.replace(sol_c, converged=jnp.zeros_like(sol_c.converged))
            sol = self._run(self.pending[1], self.problem, sol_c, guess)
            self.calls += 1
        else:
            sol = sol_c
        resim, mt = self._run(self.pending[-1], self.problem, sol)
        return sol, resim, mt

    def timing(self):
        return time.perf_counter() - self.t0 - self.run_s, self.run_s

    def words_of_bits(self, bits, x=None):
        sides = [1 if bits[d.slot] else -1 for d in self.decs]
        return class_words(self.mission, self.decs, sides, x0=self.x0, goals=self.goals, x=x)


def _energy_host(problem, u, h, V):
    """Energy (Wh) of a zero-order-hold input sequence ``u (n, 2V)`` with step ``h``:
    :func:`medusa.power` evaluated on NumPy arrays (its formula is plain arithmetic), so that
    no eager JAX operation compiles a program of its own."""
    vp = problem.params["vehicles"]
    total = 0.0
    for i in range(V):
        p = jax.tree.map(lambda a: np.asarray(a)[i], vp)
        uu = u[:, i * build.NU:(i + 1) * build.NU]
        total += float(np.sum(medusa.power(uu.T, p)))
    return h * total / 3600.0


def _valid(out) -> bool:
    return bool(np.asarray(out[2]["valid"]))


def _why(mission, out) -> str:
    sol, _, mt = out
    return result.why_invalid(mission, status_name(sol.status), {k: np.asarray(v) for k, v in mt.items()})


def _plan_T(sw, sol) -> float:
    return float(sol.theta["T"]) if sw.objective == "time" else float(sw.problem.T)


def _sweep_plan(mission: Mission, starts: int, *, x0=None, goals=None, objective="energy", T=None, T_bounds=None,
                coarse=None, T0=None):
    """The multi-start as a :class:`_Sweep`: ``(MissionResult or None when no plan is valid, the
    cheapest invalid plan's result, notes)``."""
    sw = _Sweep(mission, starts, x0, goals, objective, T=T, T_bounds=T_bounds, coarse=coarse, T0=T0)
    solved, sols, bits, energy, score = sw.sweep()
    margin = POLISH_MARGIN if objective != "time" else 0.0
    classes = {}  # class bits -> its starts (indices into solved), cheapest first; classes by their cheapest
    for k in np.argsort(score, kind="stable"):
        if np.isfinite(score[k]):
            classes.setdefault(tuple(bits[k]), []).append(int(k))
    polished, notes, best = {}, [], None
    top = None
    for key, ks in classes.items():
        if top is None:
            top = score[ks[0]]
        elif best is not None and score[ks[0]] > top + margin * max(abs(top), 1e-12):
            break  # clearly costlier than a class already polished to a valid plan
        got, tries = None, []
        for k in ks[:POLISH_TRIES]:
            out = sw.polish(sols[k], sw.guesses[solved[k]])
            polished[k] = out
            tries.append(f"start {solved[k] + 1}: {_why(mission, out)}")
            if _valid(out):
                got = k
                break
        if got is None and sw.c > 1:  # the barrier restarted, from the cheapest start's coarse plan
            k = ks[0]
            out = sw.polish(sols[k], sw.guesses[solved[k]], restart=True)
            if _valid(out) or k not in polished:
                polished[k] = out
            if _valid(out):
                got = k
                notes.append(f"{sw.words_of_bits(np.array(key))}: polished with the barrier restarted "
                             f"({'; '.join(tries)})")
        if got is None:
            notes.append(f"the class {sw.words_of_bits(np.array(key))} (coarse cost {score[ks[0]]:.6g}) was not "
                         f"polished to a valid plan ({'; '.join(tries)})")
            continue
        cost = float(polished[got][0].raw_cost)
        if best is None or cost < best[1] - 1e-9 * max(1.0, abs(cost)):
            best = (got, cost)
    V = mission.n_vehicles
    recs = []
    grid = "coarse" if sw.c > 1 else "full"
    for k, i in enumerate(solved):
        st = sw.starts[i]
        start_words = class_words(mission, sw.decs, st.sides, x0=x0, goals=goals)
        if k in polished:
            sol, _, mt = polished[k]
            x = np.asarray(sol.x)
            route = sw.words_of_bits(_class_bits(sw.structure, sw.problem, x, sw.stbd, xp=np, land=sw.land) & sw.mask, x=x)
            recs.append(Candidate(i, start_words, route, st.kind, "full", float(sol.raw_cost),
                                  float(np.sum(np.asarray(mt["energy_wh"]))), _plan_T(sw, sol), _valid(polished[k]),
                                  status_name(sol.status), x=x.reshape(-1, V, build.NX).transpose(1, 0, 2),
                                  **_road_fields(st)))
        else:
            s = sols[k]
            recs.append(Candidate(i, start_words, sw.words_of_bits(bits[k]), st.kind, grid, float(s.raw_cost),
                                  float(energy[k]), _plan_T(sw, s), None, status_name(s.status),
                                  x=np.asarray(s.x).reshape(-1, V, build.NX).transpose(1, 0, 2), **_road_fields(st)))
    n_starts = len(recs)

    def result_of(k):
        sol, resim, mt = polished[k]
        rs = [dataclasses.replace(r, chosen=r.index == solved[k]) for r in recs]
        res = result.mission_result(mission, objective, _plan_T(sw, sol), sol, resim, mt, timing=sw.timing(),
                           candidates=rs, solves=sw.calls, starts=n_starts)
        return res

    if best is not None:
        res = result_of(best[0])
        res.message = f"valid plan (the best of {n_starts} starts: {chosen_route(res)})"
        if notes:
            res.message += "; " + "; ".join(notes)
        return res, None, notes
    if polished:
        k = min(polished, key=lambda k: float(polished[k][0].raw_cost) if np.isfinite(float(polished[k][0].raw_cost))
                else np.inf)
        return None, result_of(k), notes
    return None, None, notes


# -- host side -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Candidate:
    """One start of a multi-start, as solved.

    ``start``: the class its guess was built in (words); ``route``: the class its solved
    plan takes (the solve can switch); ``grid``: "full" (polished and verified: ``valid``
    says whether it passed) or "coarse" (solved on the coarse grid only: ``valid`` None);
    ``cost``: the objective without barrier terms on that grid; ``energy_wh`` and ``T``
    of that plan; ``status`` of that solve; ``chosen``: the mission's result.
    ``x (V, n+1, 6)``: its trajectory (for the map).  ``rank``: for a start from the roadmap,
    its class's place in the roadmap's ranking (1: the cheapest by its quick cost), ``road``
    the roadmap's paths of that class (one ``(n, 2)`` array per vehicle, for the map).
    """

    index: int
    start: str
    route: str
    kind: str
    grid: str
    cost: float
    energy_wh: float
    T: float
    valid: Optional[bool]
    status: str
    chosen: bool = False
    x: Optional[np.ndarray] = dataclasses.field(default=None, repr=False, compare=False)
    rank: Optional[int] = None
    road: Optional[tuple] = dataclasses.field(default=None, repr=False, compare=False)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("index", "start", "route", "kind", "grid", "cost", "energy_wh", "T",
                                           "valid", "status", "chosen", "rank")}
        d["cost"] = None if not math.isfinite(d["cost"]) else d["cost"]
        d["energy_wh"] = None if not math.isfinite(d["energy_wh"]) else d["energy_wh"]
        return d


def _road_fields(start: Start) -> dict:
    """A candidate's ``rank`` and ``road`` (the roadmap's paths as drawn) from its start."""
    if start.road is None:
        return {}
    from pronto_jax.missions import roadmap
    return dict(rank=start.rank, road=roadmap.drawn(start.road))


def resolve_starts(mission: Mission, starts=None) -> int:
    """``starts`` (default the mission's ``tuning.starts``), checked."""
    s = mission.tuning.starts if starts is None else starts
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1:
        raise ValueError(f"starts: expected a positive integer, got {s!r}")
    return int(s)


def applies(mission: Mission, starts=None, *, x0=None, goals=None) -> bool:
    """Whether a multi-start has anything to try: more than one start and more than one class."""
    return resolve_starts(mission, starts) > 1 and distinct_classes(mission, x0=x0, goals=goals) > 1


def _coarse_limit(mission, T_longest, x0, goals) -> Optional[int]:
    """The largest coarse factor whose step stays within 0.9 of the RK4 stability limit of the
    vehicles' modes along the guess at the longest T (:func:`build.check_step`; beyond the
    limit the coarse solves blow up at their first projection: a 4-minute mission on 600
    steps would otherwise be coarsened to 4.8 s steps).  The coarse solve only starts the
    full grid's, so it may come closer to the limit than the full grid should (Example 2:
    0.7 s coarse steps against a 1.1 s limit); None without a T."""
    T = mission.T_max if T_longest is None else float(T_longest)
    if T is None:
        return None
    h_max = build.check_step(mission, T, x0=x0, goals=goals)
    return max(1, int(0.9 * h_max / (T / mission.N)))


class _Setup:
    """What a multi-start of one mission needs at every T: problem data, decisions, starts."""

    def __init__(self, mission, starts, x0, goals, objective, search, coarse, polish, T_longest=None):
        self.mission, self.x0, self.goals, self.objective = mission, x0, goals, objective
        self.decs, self.starts = starts_of(mission, starts, x0=x0, goals=goals)
        self.structure = build.structure_of(mission)
        self.options = build.options(mission, search=search)
        N = mission.N
        if coarse is None:
            self.coarse = coarse_factor(N, max_factor=_coarse_limit(mission, T_longest, x0, goals))
        else:
            self.coarse = int(coarse)
        if self.coarse < 1 or N % self.coarse or N // self.coarse < 2:
            raise ValueError(f"coarse: expected a factor of N = {N} leaving at least 2 steps, got {coarse!r}")
        S = len(self.starts)
        self.polish = S if self.coarse == 1 else min(int(polish), S)
        if self.polish < 1:
            raise ValueError(f"polish: expected a positive integer, got {polish!r}")
        mask = np.zeros(n_bits(self.structure), bool)
        for d in self.decs:
            mask[d.slot] = True
        self.mask = jnp.asarray(mask)
        self.stbd = jnp.asarray(_routes(mission, x0, goals)[4])
        land = land_marks(mission, self.decs)
        self.land = jnp.zeros((mission.n_vehicles, 3)) if land is None else jnp.asarray(land)
        self.chunk = chunk_size("auto", jax.devices())
        self.clock = {"compile": 0.0, "solve": 0.0}

    def words_of_bits(self, bits):
        sides = [1 if bits[d.slot] else -1 for d in self.decs]
        return class_words(self.mission, self.decs, sides, x0=self.x0, goals=self.goals)

    def at(self, T):
        """The multi-start at final time T: ``(program output (host), candidates, best index or None)``."""
        m = self.mission
        prob = build.build_problem(m, T, x0=self.x0, objective=self.objective, goals=self.goals)
        gs = [start_guess(m, T, s, x0=self.x0, goals=self.goals) for s in self.starts]
        gx = jnp.stack([g[0] for g in gs])
        gu = jnp.stack([g[1] for g in gs])
        args = (prob, gx, gu, self.stbd, self.mask, self.land)
        static = dict(structure=self.structure, options=self.options, coarse=self.coarse, polish=self.polish,
                      chunk=self.chunk)
        exe, compile_s = programs.compiled(_multistart, args, static)
        t0 = time.perf_counter()
        out = jax.block_until_ready(exe(*args))
        self.clock["compile"] += compile_s
        self.clock["solve"] += time.perf_counter() - t0
        return out, self._records(out, T)

    def _records(self, out, T):
        V = self.mission.n_vehicles
        picks = [int(p) for p in np.asarray(out["picks"])]
        valid = np.asarray(out["metrics"]["valid"])
        raw = np.asarray(out["sols"].raw_cost)
        status = np.asarray(out["sols"].status)
        energy = np.asarray(out["energy"])
        bits = np.asarray(out["bits"])
        xs = np.asarray(out["sols"].x)
        recs = []
        for k, st in enumerate(self.starts):
            if st.kind == "padding":
                continue
            start_words = class_words(self.mission, self.decs, st.sides, x0=self.x0, goals=self.goals)
            if k in picks:
                p = picks.index(k)
                recs.append(Candidate(k, start_words, self.words_of_bits(bits[p]), st.kind, "full", float(raw[p]),
                                      float(energy[p]), float(T), bool(valid[p]), status_name(status[p]),
                                      x=xs[p].reshape(-1, V, build.NX).transpose(1, 0, 2), **_road_fields(st)))
            else:
                c = out["coarse"]
                recs.append(Candidate(k, start_words, self.words_of_bits(np.asarray(c["bits"])[k]), st.kind,
                                      "coarse", float(np.asarray(c["raw_cost"])[k]), float(np.asarray(c["energy"])[k]),
                                      float(T), None, status_name(np.asarray(c["status"])[k]),
                                      x=np.asarray(c["x"])[k].reshape(-1, V, build.NX).transpose(1, 0, 2),
                                      **_road_fields(st)))
        return recs

    @staticmethod
    def cheapest(out):
        """Index (into the polished plans) of the lowest finite cost, valid or not (0 if none is finite)."""
        raw = np.asarray(out["sols"].raw_cost)
        return int(np.argmin(np.where(np.isfinite(raw), raw, np.inf)))

    @staticmethod
    def best(out):
        """Index (into the polished plans) of the cheapest valid one, ties to the earlier start; None if none."""
        valid = np.asarray(out["metrics"]["valid"])
        if not valid.any():
            return None
        raw = np.asarray(out["sols"].raw_cost)
        picks = np.asarray(out["picks"])
        ok = np.flatnonzero(valid)
        lo = raw[ok].min()
        tie = ok[raw[ok] <= lo + 1e-9 * max(1.0, abs(lo))]
        return int(tie[np.argmin(picks[tie])])

    def result(self, out, T, p, recs, **extra):
        """The MissionResult of polished plan ``p`` with every candidate listed."""
        pick = jax.tree.map(lambda a: a[p], (out["sols"], out["resims"], out["metrics"]))
        k = int(np.asarray(out["picks"])[p])
        if self.starts[k].kind == "padding":  # a repeat of the default guess
            k = 0
        recs = [dataclasses.replace(r, chosen=r.index == k) for r in recs]
        # PRONTO solves behind the plan: every start (coarse grid) and every polish, at every T tried
        n_T = len(extra["searched_T"]) if extra.get("searched_T") is not None else 1
        solves = (len(recs) + int(np.shape(out["picks"])[0])) * n_T
        return result.mission_result(self.mission, self.objective, T, *pick,
                            timing=(self.clock["compile"], self.clock["solve"]), candidates=recs, solves=solves,
                            **extra)


def chosen_route(result) -> str:
    """The class (in words) of the multi-start's chosen plan; "" without candidates."""
    return next((c.route for c in getattr(result, "candidates", []) if c.chosen), "")


STARTS_MODES = ("auto", "loop", "vmap")


def _sweep_coarse(coarse):
    """The sweep's coarse start for a ``coarse`` argument: None (once compiled), else whether a
    coarse grid is wanted (``True`` or a factor above 1; ``1`` or ``False``: the full grid)."""
    if coarse is None or isinstance(coarse, bool):
        return coarse
    if not isinstance(coarse, (int, np.integer)) or coarse < 1:
        raise ValueError(f"coarse: expected None, True, False or a factor >= 1, got {coarse!r}")
    return coarse > 1


def starts_mode(mode: str = "auto") -> str:
    """How the starts of a minimum-energy multi-start run: ``"loop"`` (one after another through
    the single plan's compiled programs, :class:`_Sweep`) or ``"vmap"`` (one batched program,
    :func:`_multistart`).  ``"auto"``: ``"loop"`` on a CPU, ``"vmap"`` on an accelerator.

    On a CPU a ``vmap`` of the sequential sweeps buys no parallel speed-up (the batch does the
    arithmetic of every member), and its program compiles several times as long as one solve;
    the loop compiles nothing a single plan of the mission's shape does not (BENCHMARKS.md,
    time to plan).  On a GPU the members run in parallel.
    """
    if mode not in STARTS_MODES:
        raise ValueError(f"mode: expected one of {', '.join(map(repr, STARTS_MODES))}, got {mode!r}")
    if mode == "auto":
        return "loop" if jax.default_backend() == "cpu" else "vmap"
    return mode


def solve_energy(mission: Mission, T: Optional[float] = None, *, starts=None, x0=None, goals=None,
                 objective: str = "energy", mode: str = "auto", coarse=None,
                 polish: int = POLISH) -> plan.MissionResult:
    """Minimum energy at ``T`` (default ``mission.T``): the best valid plan of a multi-start.

    ``starts`` (default ``mission.tuning.starts``) guesses (see the module docstring), run as
    ``mode`` says (:func:`starts_mode`).  ``"loop"``: every start solved on the single plan's
    coarse grid by one compiled program, the cheapest class polished on the full grid and
    verified; when its polish fails, the class's next start, then its coarse plan with the
    barrier restarted, before a costlier class (the message says so).  ``"vmap"``: one batched
    program (``coarse``, ``polish``: its coarse factor and how many it polishes).  In ``"loop"``
    mode ``coarse`` None takes the coarse grid once its programs are compiled or where the starts'
    work reaches :data:`COARSE_SWEEP_WORK`, ``True`` or a
    factor above 1 always, ``1`` or ``False`` never.  With one
    start, or nothing to choose, this is :func:`plan.solve_energy`.  When no plan is valid the
    default guess is solved on its own as :func:`plan.solve_energy` would, and the better kept.
    """
    T = check_number("T", mission.T if T is None else T, positive=True)
    if not applies(mission, starts, x0=x0, goals=goals):
        return plan.solve_energy(mission, T, x0=x0, goals=goals, objective=objective)
    if starts_mode(mode) == "vmap":
        return _batched_energy(mission, T, starts=starts, x0=x0, goals=goals, objective=objective, coarse=coarse,
                               polish=polish)
    res, invalid, notes = _sweep_plan(mission, resolve_starts(mission, starts), x0=x0, goals=goals,
                                      objective=objective, T=T, coarse=_sweep_coarse(coarse))
    if res is not None:
        return res
    single = plan.solve_energy(mission, T, x0=x0, goals=goals, objective=objective)
    if single.valid or invalid is None:
        if invalid is not None:
            single.candidates = invalid.candidates
            single.solves += invalid.solves
            single.starts = invalid.starts
            single.compile_seconds += invalid.compile_seconds
            single.solve_seconds += invalid.solve_seconds
        if single.valid:
            single.message = "valid plan (the default start alone: no multi-start plan was valid)"
        return single
    return invalid


def solve_time(mission: Mission, *, starts=None, T_bounds=None, batch: int = 12, x0=None, goals=None,
               coarse=None, polish: int = POLISH) -> plan.MissionResult:
    """Minimum time with a multi-start: every start with its own final time free, no search.

    Each start is solved as a free-time problem (:func:`.mintime.time_problem`: running cost 1,
    the goal poses as terminal constraints, T in ``T_bounds``) by one compiled program (on the
    coarse grid once the coarse chain is compiled, :class:`_Sweep`; ``coarse``: as for
    :func:`solve_energy`); the class of the smallest T is polished on the full grid (T free there
    too) and verified, another class only when the fastest class's polishes fail: one or two
    PRONTO calls in all (``solves``; the sweep over the starts counts one).  Only when no start
    gives a valid plan does the search of :func:`search_time` run (a multi-start at every T of a
    bisection; the message says so).  ``batch``, ``polish``: that search's.  With one start, or
    nothing to choose, this is :func:`mintime.solve_time` (one free-time solve).
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    if not applies(mission, starts, x0=x0, goals=goals):
        return mintime.solve_time(mission, T_bounds=T_bounds, batch=batch, x0=x0, goals=goals)
    sweep = functools.partial(_sweep_plan, mission, resolve_starts(mission, starts), x0=x0, goals=goals,
                              objective="time", T_bounds=T_bounds, coarse=_sweep_coarse(coarse))
    res, invalid, notes = sweep()
    if res is None and invalid is None:  # no start converged from the middle of the bounds: once more, lower
        from pronto_jax.missions.mintime import retry_T
        T_retry = retry_T(mission, T_bounds)
        res, invalid, notes = sweep(T0=T_retry)
        if res is not None:
            res.message += f" (started again from T = {T_retry:.4g} s: no start converged from the middle of T_bounds)"
    if res is not None:
        lo = (mission.T_bounds if T_bounds is None else T_bounds)[0]
        from pronto_jax.missions.mintime import BOUND_NOTE
        hi = (mission.T_bounds if T_bounds is None else T_bounds)[1]
        if res.T < lo + BOUND_NOTE * (hi - lo):
            res.message += search.lower_bound_note(lo)
        return res
    searched = search_time(mission, starts=starts, T_bounds=T_bounds, batch=batch, x0=x0, goals=goals,
                           coarse=coarse, polish=polish)
    if invalid is not None:
        searched.solves += invalid.solves
        searched.compile_seconds += invalid.compile_seconds
        searched.solve_seconds += invalid.solve_seconds
        searched.message += (f" (no start's free-time plan was valid, the best T = {invalid.T:.4g} s: "
                             f"{invalid.message}; a search over T used)")
    return searched


def _batched_energy(mission: Mission, T: Optional[float] = None, *, starts=None, x0=None, goals=None,
                    objective: str = "energy", coarse=None, polish: int = POLISH) -> plan.MissionResult:
    """Minimum energy at ``T`` (default ``mission.T``): the best valid plan of a multi-start.

    ``starts`` (default ``mission.tuning.starts``) guesses, one compiled batched call
    (see the module docstring); ``coarse`` the coarse grid's factor of N (default
    :func:`coarse_factor`; 1: every start on the full grid), ``polish`` how many are
    polished on the full grid.  With one start, or nothing to choose, this is
    :func:`plan.solve_energy`.  When no polished plan is valid the default guess is
    solved on its own as :func:`plan.solve_energy` would, and the better of the two kept.
    """
    T = check_number("T", mission.T if T is None else T, positive=True)
    if not applies(mission, starts, x0=x0, goals=goals):
        return plan.solve_energy(mission, T, x0=x0, goals=goals, objective=objective)
    setup = _Setup(mission, resolve_starts(mission, starts), x0, goals, objective, False, coarse, polish,
                   T_longest=T)
    out, recs = setup.at(T)
    p = setup.best(out)
    if p is not None:
        res = setup.result(out, T, p, recs)
        res.message = f"valid plan (the best of {len(recs)} starts: {chosen_route(res)})"
        return res
    single = plan.solve_energy(mission, T, x0=x0, goals=goals, objective=objective)
    if single.valid:
        single.candidates = recs
        single.solves += len(recs) + int(np.shape(out["picks"])[0])
        single.compile_seconds += setup.clock["compile"]
        single.solve_seconds += setup.clock["solve"]
        single.message = f"valid plan (the default start alone: none of {len(recs)} multi-start plans was valid)"
        return single
    return setup.result(out, T, setup.cheapest(out), recs)


def search_time(mission: Mission, *, starts=None, T_bounds=None, batch: int = 12, x0=None, goals=None,
                coarse=None, polish: int = POLISH) -> plan.MissionResult:
    """Minimum time with a multi-start at every T: the smallest T in ``T_bounds`` at which any
    start gives a valid plan (the best of those plans is the result).

    The search is :func:`plan.search_time`'s bisection (its coarse grid of ``batch`` values
    from the bottom up, to the first valid T, then bisection of the bracket to the
    resolution ``(hi − lo) / ((batch − 1) batch)``), each T one compiled multi-start
    call; the minimum time is that of the fastest class found.  With one start, or
    nothing to choose, this is :func:`mintime.solve_time`.
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    if not applies(mission, starts, x0=x0, goals=goals):
        return mintime.solve_time(mission, T_bounds=T_bounds, batch=batch, x0=x0, goals=goals)
    lo, hi = (float(v) for v in (mission.T_bounds if T_bounds is None else T_bounds))
    setup = _Setup(mission, resolve_starts(mission, starts), x0, goals, "time", True, coarse, polish,
                   T_longest=hi)
    searched_T, searched_valid = [], []

    def at(T):
        out, recs = setup.at(T)
        p = setup.best(out)
        searched_T.append(T), searched_valid.append(p is not None)
        return (out, recs, p), p is not None

    def done(T, found):
        out, recs, p = found
        if p is None:  # nothing valid: show the cheapest polished plan
            p = setup.cheapest(out)
        res = setup.result(out, T, p, recs, searched_T=np.asarray(searched_T),
                           searched_valid=np.asarray(searched_valid))
        if res.valid:
            res.message = f"valid plan (the best of {len(recs)} starts at this T: {chosen_route(res)})"
        return res

    return plan.searched_result(plan.bisect_search(at, lo, hi, batch), done, lo, hi)


def solve(mission: Mission, *, starts=None) -> plan.MissionResult:
    """A mission without way-points, as its objective says, with the multi-start."""
    if mission.objective == "time":
        return solve_time(mission, starts=starts)
    return solve_energy(mission, starts=starts)
