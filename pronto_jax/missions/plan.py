"""Solving missions: minimum energy at a given T, minimum time by a T search (bisection or batched),
the energy-time trade-off, and way-point chains; every plan verified.

A plan is *valid* when the solve converged, every vehicle ends within 0.5 m and
10° of its goal, and every constraint (propeller speeds, obstacle safety
circles, inter-vehicle distance) holds on the grid and on a continuous-time
re-simulation of the plan under its feedback law ``u(t) = u_k + K_k (α(t) − x(t))``
on ``[t_k, t_{k+1})``, where ``α`` is the plan's state curve (the cubic Hermite
interpolant of ``x_k, x_{k+1}`` with the slopes ``f``; ``verify.resimulate``'s
``reference="hermite"``), integrated by an adaptive diffrax solver with the
thrusters saturating at their limits.  Execute plans with that law: holding
``α = x_k`` over the interval instead fights the plan's own motion and costs
an O(h) tracking error (centimetres at the scenario grids).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.runtime import exec_cache
from pronto_jax.core import free, solver, verify
from pronto_jax.core.solver import solve
from pronto_jax.core.solution import Solution, Status, status_name
from pronto_jax.vehicles import medusa
from pronto_jax.core.verify import resimulate
from pronto_jax.missions import build, comms
from pronto_jax.missions.spec import Mission, check_number, formation_places

POSITION_TOL_M = 0.5
HEADING_TOL_DEG = 10.0
RESIM_SAMPLES = 4


# -- figures of merit (pure JAX: vmap-able over a batch of plans) ------------------------------
def _positions(X, V):
    return X.reshape(X.shape[0], V, build.NX)[..., :2]


def _obstacle_clearance(pos, p, n_obstacles):
    """min over time, vehicles, real obstacles of ‖p − c‖ − D_obs (m); +inf without obstacles.

    D_obs is the true radius + safety (the plan margin taken off again); the padding rows
    of the obstacle bucket (``obstacle_active`` 0) are left out."""
    if not n_obstacles:
        return jnp.inf
    ob = p["obstacles"]
    D = ob[None, None, :, 2] - p["plan_margin"]
    d = jnp.linalg.norm(pos[:, :, None, :] - ob[None, None, :, :2], axis=-1) - D
    return jnp.min(jnp.where(p["obstacle_active"][None, None, :] > 0.5, d, jnp.inf))


def _moving_obstacle_clearance(pos, t, p, structure):
    """:func:`_obstacle_clearance` with the obstacles where they are at each time ``t (M,)``
    (the padding rows of the obstacle bucket left out)."""
    if not structure.n_obstacles:
        return jnp.inf
    centres = jax.vmap(lambda tk: build.obstacle_centres(tk, p, structure.tracks))(t)  # (M, O, 2)
    D = p["obstacles"][None, None, :, 2] - p["plan_margin"]
    d = jnp.linalg.norm(pos[:, :, None, :] - centres[:, None, :, :], axis=-1) - D
    return jnp.min(jnp.where(p["obstacle_active"][None, None, :] > 0.5, d, jnp.inf))


def _land_clearance(pos, p, structure):
    """min over time and vehicles of d_land(p) − land_safety (m); +inf without land."""
    if not structure.land:
        return jnp.inf
    from pronto_jax.ocean.fields import land_distance
    d = land_distance(pos[..., 0], pos[..., 1], p["current"])
    return jnp.min(d) - (p["land_safety"] - p["plan_margin"])


def _outside_grid(pos, p, structure):
    """How far (m) the positions go beyond a gridded current's grid (0 inside, or no grid)."""
    from pronto_jax.ocean.fields import grid_current
    if structure.current_fn is not grid_current:
        return jnp.zeros(())
    uv = p["current"].uv
    ox = jnp.maximum(uv.x[0] - pos[..., 0], 0.0) + jnp.maximum(pos[..., 0] - uv.x[-1], 0.0)
    oy = jnp.maximum(uv.y[0] - pos[..., 1], 0.0) + jnp.maximum(pos[..., 1] - uv.y[-1], 0.0)
    return jnp.max(jnp.maximum(ox, oy))


def _separation(pos, V):
    """min over time and pairs of ‖p_i − p_j‖ (m); +inf for one vehicle."""
    if V < 2:
        return jnp.inf
    P = build.pairs(V)
    i, j = np.array([a for a, _ in P]), np.array([b for _, b in P])
    return jnp.min(jnp.linalg.norm(pos[:, i] - pos[:, j], axis=-1))


def plan_metrics(structure: build.Structure, problem, sol: Solution, resim):
    """Figures of merit of a plan on the grid and on its re-simulation (arrays)."""
    V, O = structure.n_vehicles, structure.n_obstacles
    p = problem.params
    xN = sol.x[-1].reshape(V, build.NX)
    pos_err = jnp.linalg.norm(xN[:, :2] - p["goal"][:, :2], axis=1)
    dpsi = xN[:, medusa.IPSI] - p["goal"][:, 2]
    head_err = jnp.abs(jnp.rad2deg(jnp.arctan2(jnp.sin(dpsi), jnp.cos(dpsi))))
    pos_g, pos_r = _positions(sol.x, V), _positions(resim.x, V)
    h = sol.t[1] - sol.t[0]
    energy = jax.vmap(lambda uu, vp: h * jnp.sum(jax.vmap(medusa.power, (0, None))(uu, vp)) / 3600.0,
                      (1, 0))(sol.u.reshape(-1, V, build.NU), p["vehicles"])
    n_min, n_max = jnp.min(p["vehicles"].n_min), jnp.max(p["vehicles"].n_max)
    m = dict(
        terminal_position_error_m=pos_err, terminal_heading_error_deg=head_err, energy_wh=energy,
        clearance_grid=_moving_obstacle_clearance(pos_g, sol.t, p, structure),
        clearance_resim=_moving_obstacle_clearance(pos_r, resim.t, p, structure),
        land_grid=_land_clearance(pos_g, p, structure), land_resim=_land_clearance(pos_r, p, structure),
        outside_grid=jnp.maximum(_outside_grid(pos_g, p, structure), _outside_grid(pos_r, p, structure)),
        separation_grid=_separation(pos_g, V), separation_resim=_separation(pos_r, V),
        rps_min=jnp.min(sol.u), rps_max=jnp.max(sol.u),
        gap=jnp.max(jnp.abs(resim.x_at_grid - sol.x)), resim_ok=resim.ok,
    )
    D_v = p["D_v"] - p["plan_margin"] if "D_v" in p else 0.0
    ok = (sol.status == Status.CONVERGED)
    ok &= jnp.all(pos_err <= POSITION_TOL_M) & jnp.all(head_err <= HEADING_TOL_DEG)
    ok &= (m["clearance_grid"] >= 0) & (m["clearance_resim"] >= 0)
    ok &= (m["land_grid"] >= 0) & (m["land_resim"] >= 0) & (m["outside_grid"] <= 0)
    ok &= (m["separation_grid"] >= D_v) & (m["separation_resim"] >= D_v)
    ok &= (m["rps_min"] >= n_min - 1e-9) & (m["rps_max"] <= n_max + 1e-9) & resim.ok
    ok &= jnp.all(jnp.isfinite(sol.x)) & jnp.all(jnp.isfinite(sol.u))
    if structure.link_rows:  # communication: every link within range where it must hold
        m["link_grid"] = comms.link_margin(pos_g, sol.t, p, structure.vessels, p["plan_margin"])
        m["link_resim"] = comms.link_margin(pos_r, resim.t, p, structure.vessels, p["plan_margin"])
        ok &= (m["link_grid"] >= 0) & (m["link_resim"] >= 0)
    m["valid"] = ok
    return m


def _check(structure, problem, sol):
    """Re-simulate a plan under its feedback law with saturating thrusters, and measure it."""
    if problem.free is not None:  # verify the plan of the optimal free parameters (T*)
        problem = free.with_theta(problem, jnp.stack([sol.theta[nm] for nm in free.names(problem)]))
    vp = problem.params["vehicles"]  # per-vehicle limits, both propellers of a vehicle alike
    lo, hi = jnp.repeat(vp.n_min, build.NU), jnp.repeat(vp.n_max, build.NU)
    resim = resimulate(problem, sol, samples_per_step=RESIM_SAMPLES, input_bounds=(lo, hi), reference="hermite")
    return resim, plan_metrics(structure, problem, sol, resim)


def _solve_and_check(structure, problem, guess, options):
    """Solve, re-simulate under the plan's feedback law with saturating thrusters, and measure."""
    sol = solve(problem, guess, options=options)
    return (sol, *_check(structure, problem, sol))


# -- results -------------------------------------------------------------------------------
@dataclasses.dataclass
class MissionResult:
    """A solved (and verified) mission plan, with host-side numbers for reports.

    Trajectories per vehicle: ``x (V, N+1, 6)`` with the state layout of
    :mod:`pronto_jax.vehicles.medusa`, ``u (V, N, 2)`` propeller speeds (rps),
    ``t (N+1,)`` s; ``resim_t, resim_x`` the continuous re-simulation; ``candidates``
    every start of a multi-start (:class:`pronto_jax.missions.multistart.Candidate`,
    empty for a single start).
    """

    mission: Mission
    objective: str
    T: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    resim_t: np.ndarray
    resim_x: np.ndarray
    solution: Solution
    valid: bool
    status: str
    converged: bool
    iterations: int
    energy_wh: np.ndarray
    terminal_position_error_m: np.ndarray
    terminal_heading_error_deg: np.ndarray
    min_obstacle_clearance_m: Optional[float]
    min_obstacle_clearance_resim_m: Optional[float]
    min_vehicle_separation_m: Optional[float]
    min_vehicle_separation_resim_m: Optional[float]
    rps_min: float
    rps_max: float
    discretisation_gap: float
    compile_seconds: float = float("nan")
    solve_seconds: float = float("nan")
    legs: list = dataclasses.field(default_factory=list)
    searched_T: Optional[np.ndarray] = None
    searched_valid: Optional[np.ndarray] = None
    message: str = ""
    min_land_clearance_m: Optional[float] = None  # beyond land_safety, on the grid (gridded current with land)
    min_land_clearance_resim_m: Optional[float] = None  # the same on the re-simulation
    waypoint_error_m: Optional[np.ndarray] = None  # a route's passage distances (m), grid
    waypoint_error_resim_m: Optional[np.ndarray] = None  # … and in the re-simulation
    waypoint_time_s: Optional[np.ndarray] = None  # a route's passage times (s, physical) of those way-points
    candidates: list = dataclasses.field(default_factory=list)  # multistart.Candidate, one per start
    solves: int = 1  # PRONTO calls that produced the plan (a T search: one per T; way-points: all legs; a
    # multi-start's sweep over its starts, through one compiled program, counts one)
    starts: int = 1  # the initial guesses solved (a multi-start's starts, padding left out)

    def export(self, to: str, path=None, **options):
        """Write this plan as a ROS 2 bag, a MAVLink mission, a QGroundControl plan or GPX
        (:func:`pronto_jax.missions.export.export`: ``to`` and the options are its own)."""
        from pronto_jax.missions.export import export

        return export(self, to, path, **options)

    @property
    def total_energy_wh(self) -> float:
        return float(np.sum(self.energy_wh))

    @property
    def terminal_position_error(self) -> float:
        return float(np.max(self.terminal_position_error_m))

    def formation_error(self, resim: bool = False) -> Optional[np.ndarray]:
        """Each vehicle's distance ``(V, K)`` (m) from its formation place at every grid time (or every
        re-simulation sample); None without a formation.  The leader's row is 0."""
        f = self.mission.formation
        if f is None:
            return None
        x = self.resim_x if resim else self.x
        places = formation_places(np.moveaxis(x[f.leader, :, :3], 0, 0), f.offsets)  # (K, V, 2)
        return np.linalg.norm(x[:, :, :2] - np.moveaxis(places, 1, 0), axis=-1)

    @property
    def path_length_m(self) -> np.ndarray:
        """Each vehicle's path length ``(V,)`` (m) along the grid."""
        return np.sum(np.linalg.norm(np.diff(self.x[:, :, :2], axis=1), axis=-1), axis=1)

    @property
    def turning_deg(self) -> np.ndarray:
        """Each vehicle's total turning ``(V,)`` (deg): the sum of |Δψ| over the grid (a loop adds 360)."""
        return np.rad2deg(np.sum(np.abs(np.diff(self.x[:, :, medusa.IPSI], axis=1)), axis=1))

    def summary(self) -> dict:
        """A JSON-ready summary (SI units; propeller speeds in rps)."""
        vehicles = []
        lengths, turning = self.path_length_m, self.turning_deg
        for i, v in enumerate(self.mission.vehicles):
            vehicles.append(dict(name=v.name or f"vehicle{i + 1}", start=list(v.start), goal=list(v.goal),
                                 energy_wh=float(self.energy_wh[i]),
                                 terminal_position_error_m=float(self.terminal_position_error_m[i]),
                                 terminal_heading_error_deg=float(self.terminal_heading_error_deg[i]),
                                 path_length_m=float(lengths[i]), turning_deg=float(turning[i])))
        extra = {}
        if self.mission.formation is not None:
            extra["max_formation_error_m"] = float(np.max(self.formation_error()))
            extra["max_formation_error_resim_m"] = float(np.max(self.formation_error(resim=True)))
        if self.mission.waypoints:
            extra["waypoint_mode"] = self.mission.waypoint_mode
        if self.waypoint_error_m is not None:
            extra["waypoint_error_m"] = [float(v) for v in self.waypoint_error_m]
            extra["waypoint_error_resim_m"] = [float(v) for v in self.waypoint_error_resim_m]
        if self.waypoint_time_s is not None:
            extra["waypoint_time_s"] = [float(v) for v in self.waypoint_time_s]
        if self.mission.communication is not None:
            extra["communication"] = comms.summary(self, build.mission_links(self.mission))
            extra["min_link_margin_m"] = extra["communication"]["min_link_margin_m"]
        kept = build.kept_pairs(self.mission) if self.mission.vehicle_distance is not None else None
        if kept is not None:  # pair culling: the pairs that were constraints of the solve
            extra["constrained_pairs"] = [f"{i + 1}-{j + 1}" for i, j in kept]
        out = dict(
            mission=self.mission.name, objective=self.objective, T=float(self.T),
            energy_wh=self.total_energy_wh, valid=bool(self.valid), converged=bool(self.converged),
            status=self.status, message=self.message, iterations=int(self.iterations),
            terminal_position_error_m=self.terminal_position_error,
            terminal_heading_error_deg=float(np.max(self.terminal_heading_error_deg)),
            min_obstacle_clearance_m=self.min_obstacle_clearance_m,
            min_obstacle_clearance_resim_m=self.min_obstacle_clearance_resim_m,
            min_vehicle_separation_m=self.min_vehicle_separation_m,
            min_vehicle_separation_resim_m=self.min_vehicle_separation_resim_m,
            rps_min=float(self.rps_min), rps_max=float(self.rps_max),
            discretisation_gap=float(self.discretisation_gap),
            compile_seconds=float(self.compile_seconds), solve_seconds=float(self.solve_seconds),
            N=int(self.mission.N), legs=len(self.legs) or 1, solves=int(self.solves), starts=int(self.starts),
            vehicles=vehicles,
            **self._ocean_summary(),
            candidates=[c.as_dict() for c in self.candidates],
        )
        out.update(extra)
        return out

    def _ocean_summary(self) -> dict:
        """Summary keys of a gridded current (land clearance, the file) and a geographic frame."""
        out = {}
        field = self.mission.current.field
        if field is not None:
            out["current_file"] = field.source
            if field.time_origin is not None:
                out["time_origin"] = field.time_origin
        if field is not None and field.has_land:
            out["land_safety_m"] = float(self.mission.land_safety)
            out["min_land_clearance_m"] = self.min_land_clearance_m
            out["min_land_clearance_resim_m"] = self.min_land_clearance_resim_m
        if self.mission.geo is not None and self.mission.geo.origin is not None:
            out["geo_origin"] = list(self.mission.geo.origin)
        return out


def _finite_or_none(v):
    v = float(v)
    return None if not math.isfinite(v) else v


def _result(mission, objective, T, sol, resim, metrics, *, timing=(float("nan"), float("nan")), **extra):
    V = mission.n_vehicles
    x = np.asarray(sol.x).reshape(-1, V, build.NX).transpose(1, 0, 2)
    u = np.asarray(sol.u).reshape(-1, V, build.NU).transpose(1, 0, 2)
    mt = {k: np.asarray(v) for k, v in metrics.items()}
    valid = bool(mt["valid"])
    status = status_name(sol.status)
    message = "valid plan" if valid else _why_invalid(mission, status, mt)
    return MissionResult(
        mission=mission, objective=objective, T=float(T), t=np.asarray(sol.t), x=x, u=u,
        resim_t=np.asarray(resim.t), resim_x=np.asarray(resim.x).reshape(-1, V, build.NX).transpose(1, 0, 2),
        solution=sol, valid=valid, status=status, converged=bool(sol.converged),
        iterations=int(sol.iterations) + int(mt.get("coarse_iterations", 0)), energy_wh=mt["energy_wh"],
        terminal_position_error_m=mt["terminal_position_error_m"],
        terminal_heading_error_deg=mt["terminal_heading_error_deg"],
        min_obstacle_clearance_m=_finite_or_none(mt["clearance_grid"]) if mission.obstacles else None,
        min_obstacle_clearance_resim_m=_finite_or_none(mt["clearance_resim"]) if mission.obstacles else None,
        min_vehicle_separation_m=_finite_or_none(mt["separation_grid"]) if V > 1 else None,
        min_vehicle_separation_resim_m=_finite_or_none(mt["separation_resim"]) if V > 1 else None,
        rps_min=float(mt["rps_min"]), rps_max=float(mt["rps_max"]), discretisation_gap=float(mt["gap"]),
        compile_seconds=timing[0], solve_seconds=timing[1], message=message,
        min_land_clearance_m=_finite_or_none(mt["land_grid"]) if "land_grid" in mt else None,
        min_land_clearance_resim_m=_finite_or_none(mt["land_resim"]) if "land_grid" in mt else None, **extra)


def _why_invalid(mission, status, mt):
    reasons = []
    if status != status_name(Status.CONVERGED):
        reasons.append(f"solver status {status}")
    if np.any(mt["terminal_position_error_m"] > POSITION_TOL_M):
        reasons.append(f"terminal position error {np.max(mt['terminal_position_error_m']):.3g} m > {POSITION_TOL_M} m")
    if np.any(mt["terminal_heading_error_deg"] > HEADING_TOL_DEG):
        reasons.append(f"terminal heading error {np.max(mt['terminal_heading_error_deg']):.3g} deg > {HEADING_TOL_DEG} deg")
    if mission.obstacles and min(mt["clearance_grid"], mt["clearance_resim"]) < 0:
        reasons.append(f"obstacle safety circle entered by {-min(mt['clearance_grid'], mt['clearance_resim']):.3g} m")
    if mission.vehicle_distance and mission.n_vehicles > 1 and \
            min(mt["separation_grid"], mt["separation_resim"]) < mission.vehicle_distance:
        reasons.append(f"vehicles {min(mt['separation_grid'], mt['separation_resim']):.3g} m apart "
                       f"< {mission.vehicle_distance} m")
    if "land_grid" in mt and min(mt["land_grid"], mt["land_resim"]) < 0:
        reasons.append(f"closer to land than land_safety {mission.land_safety:g} m "
                       f"by {-min(mt['land_grid'], mt['land_resim']):.3g} m")
    if "outside_grid" in mt and mt["outside_grid"] > 0:
        reasons.append(f"the route leaves the current's grid by {float(mt['outside_grid']):.3g} m")
    if "link_grid" in mt and min(mt["link_grid"], mt["link_resim"]) < 0:
        reasons.append(f"a communication link out of range by {-min(mt['link_grid'], mt['link_resim']):.3g} m")
    if not bool(mt["resim_ok"]):
        reasons.append("the continuous re-simulation failed")
    return "not valid: " + ("; ".join(reasons) if reasons else "a propeller speed outside its limits")


# -- solving -------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("structure", "options"))
def _single_jit(problem, guess, *, structure, options):
    """One solve + verification (the minimum-energy plan, and each step of a bisection)."""
    TRACE_COUNT["single"] += 1
    return _solve_and_check(structure, problem, guess, options)


@functools.partial(jax.jit, static_argnames=("options",))
def _solve_program(problem, guess, *, options):
    """One solve: the first of the two programs of a single plan (:func:`single_program`)."""
    TRACE_COUNT["single"] += 1
    return solve(problem, guess, options=options)


@functools.partial(jax.jit, static_argnames=("options",))
def _refine_program(problem, coarse, guess, *, options):
    """The full-grid solve from a coarse one (:func:`pronto_jax.core.solver.refine`; from ``guess`` if
    the coarse one failed): the second of the three programs of a single plan with a
    coarse-to-fine start (:func:`single_program`)."""
    TRACE_COUNT["single"] += 1
    return solver.refine(problem, coarse, guess, options=options)


@functools.partial(jax.jit, static_argnames=("structure",))
def _check_program(problem, sol, *, structure):
    """The verification of a solved plan: the second program of a single plan.  Apart from the
    solve so that the two compile at once (in two threads), and so that it is shared by the
    minimum-energy and minimum-time solves of a structure (it takes no solver options)."""
    return _check(structure, problem, sol)


@functools.partial(jax.jit, static_argnames=("structure", "options"))
def _batch(problem, Ts, gx, gu, *, structure, options):
    """vmap over T of solve + verification: one compiled computation for a whole batch."""
    TRACE_COUNT["batch"] += 1

    def one(T, x, u):
        return _solve_and_check(structure, problem.replace(T=T), (x, u), options)

    return jax.vmap(one)(Ts, gx, gu)


#: Times each mission program has been traced (to be compiled), for tests: a search must trace
#: its program once, not once per final time.
TRACE_COUNT = {"single": 0, "batch": 0}


#: This process's compiled programs (:mod:`pronto_jax.runtime.exec_cache`'s; tests count them).
_EXECUTABLES = exec_cache._MEMORY


def _compiled(fn, args, static):
    """An ahead-of-time compiled ``fn`` for these argument shapes: from this process, from the
    executable cache on disk (:mod:`pronto_jax.runtime.exec_cache`: no tracing), or compiled now.

    Returns ``(executable, seconds spent getting it now)`` (0 when already in this process),
    so that results can report compile and solve time separately.
    """
    return exec_cache.compiled(fn, args, static)


def single_program(mission: Mission, T: float, *, x0=None, goals=None, guess=None, objective: str = "energy",
                   search: bool = False, coarse: Optional[bool] = None):
    """The programs of one plan of ``mission`` at ``T``, each ``(program, args, static)``: the
    solve and the verification, and before them, with a coarse-to-fine start, the coarse solve
    (the solve is then :func:`pronto_jax.core.solver.refine` of its solution).  A program after the
    first takes ``(problem, the previous program's output)``; its ``args`` hold ``None`` there
    (:func:`prepare_single` fills in the shapes).  What :func:`solve_energy` (``search=False``)
    and each step of a bisection (``search=True``) compile.

    ``coarse``: the coarse-to-fine start, for a plan that is not a search's on a grid long
    enough for it (:func:`build.coarse_factor`).  ``True``: always (``pronto-jax warmup``
    compiles these programs); ``False``: never, the full grid from the guess; ``None`` (the
    default): once its programs are compiled, in this process or on disk
    (:func:`coarse_ready`), and the full grid from the guess until then.  The coarse start
    makes Example 1's warm solve faster (0.11 against 0.30 s on the 2-core benchmark machine)
    but costs a third program to compile, the coarse solve (a cold start to the plot of 10.3-11.2 s
    against 7.0-7.8 s there): the first plan of a mission's shape in a fresh process,
    with an empty cache, is not kept waiting for a program that only its later solves gain from.
    Both starts reach the full grid's optimum to the solver's tolerance (``Options.tol``:
    Example 1's energy to 2e-7), not to the last digit.
    """
    if coarse is not None and not isinstance(coarse, bool):
        raise ValueError(f"coarse: expected None, True or False, got {coarse!r}")
    st = build.structure_of(mission)
    prob = build.build_problem(mission, T, x0=x0, objective=objective, goals=goals)
    g = build.guess(mission, T, x0=x0, goals=goals) if guess is None else guess
    opts = build.options(mission, search=search)
    c = 1 if search or not isinstance(g, tuple) or coarse is False \
        else build.coarse_factor(mission, T=T, x0=x0, goals=goals)
    check = (_check_program, (prob, None), dict(structure=st))
    direct = [(_solve_program, (prob, g), dict(options=opts)), check]
    if c == 1:
        return direct
    pc, gc = solver.coarse_problem(prob, g, c)
    chain = [(_solve_program, (pc, gc), dict(options=solver.coarse_options(opts))),
             (_refine_program, (prob, None, g), dict(options=opts)), check]
    return chain if coarse or coarse_ready(chain) else direct


def coarse_ready(programs) -> bool:
    """Whether a coarse-to-fine plan's first program, the coarse solve, is compiled: in this
    process or on disk (:func:`pronto_jax.runtime.exec_cache.ready`; its full-grid solve compiled with
    it).  Checked before anything is traced, so a plan decides its start from the cache alone."""
    fn, args, static = programs[0]
    return exec_cache.ready(fn, args, static, options=program_options(programs, 0))


#: XLA options of the verification on the CPU: no LLVM optimisation.  It runs once per plan,
#: its compile once per shape: at level 0 its compile takes 30-50 % less CPU and its run about
#: 4 ms more (Example 1 on the 2-core benchmark machine: 3.3 -> 1.5-2.3 s of compile CPU, 13 ->
#: 17 ms of run).  The solves keep XLA's default (at level 0 they compile in half the time but
#: run 2.7 times slower).
CHECK_CPU_OPTIONS = {"xla_backend_optimization_level": 0}


def program_options(programs, i: int) -> dict:
    """The XLA compiler options :func:`prepare_single` compiles ``programs[i]`` with, on the CPU.

    The verification: :data:`CHECK_CPU_OPTIONS`.  The last solve (the one before the
    verification), which finishes compiling last, alone: its LLVM code generation split
    across the cores (:func:`codegen_parts`; the programs compiled beside it generate theirs
    in one piece, :func:`pronto_jax.runtime.exec_cache.start`), so that the last stretch of the
    compile does not leave a core idle (1-1.7 s of one core on the 2-core benchmark machine).
    """
    if jax.default_backend() != "cpu":
        return {}
    fn = programs[i][0]
    if fn is _check_program:
        return dict(CHECK_CPU_OPTIONS)
    last_solve = max(j for j, p in enumerate(programs) if p[0] is not _check_program)
    if i == last_solve and len(programs) > 1:
        return {"xla_cpu_parallel_codegen_split_count": codegen_parts()}
    return {}


def codegen_parts() -> int:
    """The pieces of the last solve's LLVM code generation (:func:`program_options`): the cores
    this process may use, at least 2 and at most 8 (more pieces cost more than they save)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 2
    return min(max(cores, 2), 8)


def prepare_single(programs):
    """The executables of :func:`single_program`'s programs and the seconds spent getting
    them, ``(*executables, seconds)``: each program is traced while the ones before compile
    in threads, all of them at once (about a third less wall time than one program holding
    the solve and the verification, on two cores)."""
    t0 = time.perf_counter()
    exes = [p.result()[0] for p in start_single(programs)]
    return (*exes, time.perf_counter() - t0)


def start_single(programs) -> list:
    """Start getting :func:`single_program`'s programs (:func:`prepare_single`): one
    :class:`pronto_jax.runtime.exec_cache.Pending` each, traced in turn while the ones before compile."""
    # diffrax (the verification's) imported and primed while the first program compiles alone:
    # its eager operations wait seconds for XLA's compile threads once two programs compile
    prime = verify.diffrax_ready if any(fn is _check_program for fn, _, _ in programs) else None
    pending, prev = [], None
    for i, (fn, args, static) in enumerate(programs):
        if prev is not None:
            args = (args[0], prev.out_info, *args[2:])
        prev = exec_cache.start(fn, args, static, before_trace=prime if len(pending) == 1 else None,
                                options=program_options(programs, i))
        pending.append(prev)
    return pending


def _run_single(programs):
    """Get the programs of :func:`single_program` and run them, each as soon as it is compiled
    (the coarse solve while the others still compile); ``(sol, resim, metrics), (compile
    seconds, run seconds)``: the run seconds are the programs' runs, the compile seconds the
    rest of the wall time until the last program was there."""
    t0 = time.perf_counter()
    pending = start_single(programs)
    (_, args0, _), (_, (prob, _), _) = programs[0], programs[-1]
    run_s = 0.0

    def run(p, *args):
        nonlocal run_s
        exe = p.result()[0]
        t = time.perf_counter()
        out = jax.block_until_ready(exe(*args))
        run_s += time.perf_counter() - t
        return out

    sol = run(pending[0], *args0)
    coarse_it = 0
    for p, (_, args, _) in zip(pending[1:-1], programs[1:-1]):  # the full-grid solve from the coarse one
        coarse_it += sol.iterations
        sol = run(p, prob, sol, *args[2:])
    pending[-1].result()  # the last program there: the rest is running
    compile_s = time.perf_counter() - t0 - run_s
    resim, mt = run(pending[-1], prob, sol)
    if len(pending) > 2:
        mt = dict(mt, coarse_iterations=coarse_it)
    return (sol, resim, mt), (compile_s, run_s)


def batch_program(mission: Mission, Ts, *, x0=None, goals=None, objective: str = "time", search: bool = True):
    """``(program, args, static)`` of the batched solves of ``mission`` at every T in ``Ts``
    (:func:`search_T`)."""
    st = build.structure_of(mission)
    prob = build.build_problem(mission, float(np.max(Ts)), x0=x0, objective=objective, goals=goals)
    gx, gu = jax.vmap(lambda T: build.guess(mission, T, x0=x0, goals=goals))(jnp.asarray(Ts))
    return _batch, (prob, jnp.asarray(Ts), gx, gu), dict(structure=st, options=build.options(mission, search=search))


def solve_energy(mission: Mission, T: Optional[float] = None, *, x0=None, goals=None, guess=None,
                 objective: str = "energy", coarse: Optional[bool] = None) -> MissionResult:
    """Minimum energy at the final time ``T`` (default ``mission.T``), verified.

    ``coarse``: the coarse-to-fine start (:func:`single_program`): ``None`` (default) once
    its programs are compiled (``pronto-jax warmup``, or an earlier plan with ``coarse=True``),
    ``True`` always, ``False`` never."""
    T = check_number("T", mission.T if T is None else T, positive=True)
    out, timing = _run_single(single_program(mission, T, x0=x0, goals=goals, guess=guess, objective=objective,
                                             coarse=coarse))
    return _result(mission, objective, T, *out, timing=timing)


def search_T(mission: Mission, Ts, *, x0=None, goals=None, objective="time", search=True, timing=None):
    """Solve and verify the mission at every final time in ``Ts`` in one batched call.

    Returns ``(solutions, resims, metrics)`` batched along the first axis; when
    ``timing`` (a dict) is given, adds the compile and run seconds to it.
    """
    Ts = np.asarray(Ts, dtype=float)
    if Ts.ndim != 1 or Ts.shape[0] < 1 or not np.all(np.isfinite(Ts) & (Ts > 0)):
        raise ValueError("Ts: expected a 1-D array of final times > 0 s")
    build.check_memory(mission, batch=Ts.shape[0])  # vmap: every T of the batch at once
    # built (and its grid step checked) at the longest T; each member replaces T
    fn, args, static = batch_program(mission, Ts, x0=x0, goals=goals, objective=objective, search=search)
    exe, compile_s = _compiled(fn, args, static)
    t0 = time.perf_counter()
    out = exe(*args)
    jax.block_until_ready(out)
    if timing is not None:
        timing["compile"] = timing.get("compile", 0.0) + compile_s
        timing["solve"] = timing.get("solve", 0.0) + time.perf_counter() - t0
    return out


SEARCH_STRATEGIES = ("free", "auto", "batch", "bisect")
#: Final times per batch of a minimum-time search (and its resolution: range / ((batch − 1) batch)).
DEFAULT_BATCH = 12


def _no_valid_plan(lo, hi, why):
    return f"no valid plan for T in [{lo:g}, {hi:g}] s; showing T = {hi:g} s ({why})"


def _lower_bound_valid(lo):
    return f" (the lower bound {lo:g} s is already valid: the minimum time may be lower)"


def search_strategy(strategy: str = "auto") -> str:
    """The T-search strategy that ``strategy`` stands for on this machine.

    ``"free"`` (no search: T is a decision variable, :mod:`.mintime`) stands for itself;
    ``"auto"`` is ``"bisect"`` when JAX runs on the CPU and ``"batch"`` on an
    accelerator.  On a CPU a ``vmap``-ed batch costs the sum of its members (the
    arithmetic of every member is done, and the batch runs as long as its slowest
    member): the Example 1 search took 13.5 s as two batches of 12 and 4 s as a
    bisection to the same resolution on the 2-core benchmark machine
    (``pronto-bench``, case ``example1-time``).  On a GPU the members run in parallel.
    """
    if strategy not in SEARCH_STRATEGIES:
        raise ValueError(f"strategy: expected one of {', '.join(map(repr, SEARCH_STRATEGIES))}, got {strategy!r}")
    if strategy == "auto":
        return "bisect" if jax.default_backend() == "cpu" else "batch"
    return strategy


def search_time(mission: Mission, *, T_bounds=None, batch: int = DEFAULT_BATCH, strategy: str = "auto", x0=None,
                goals=None) -> MissionResult:
    """Minimum time in ``T_bounds`` (default ``mission.T_bounds``) by a search over fixed T.

    :func:`pronto_jax.missions.mintime.solve_time` (``missions.solve_time``) is the public
    minimum time: one solve with T free, and this search only where that plan is not valid.

    The search finds the smallest T whose fixed-T plan is valid.  Validity is that of the verified plan at a fixed T (:class:`MissionResult`);
    every T is solved from the mission's own guess, so a T gets the same verdict
    whichever strategy visits it.  The search resolution is
    ``(hi − lo) / ((batch − 1) batch)`` either way:

    * ``strategy="batch"``: one batched (``vmap``) solve over ``batch`` values of T
      spanning the bounds, then a second batch refining inside the bracket
      ``(last invalid, first valid]``; both batches share one compiled program.
    * ``strategy="bisect"``: one solve at a time, one compiled single solve: the
      batch strategy's coarse grid of ``batch`` values from ``lo`` upwards, stopping
      at its first valid T (the same coarse answer as the batch), then bisection of
      the bracket ``(last invalid, first valid]`` down to the same resolution.  Like
      the batch refinement it takes validity as monotone inside that bracket.
    * ``"auto"``: :func:`search_strategy` picks ``"bisect"`` or ``"batch"`` by the JAX backend.

    The plan at the smallest valid T found is reported, with every T searched
    (``searched_T``, ``searched_valid``).
    """
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    how = search_strategy(strategy)
    if how == "free":
        raise ValueError("strategy: a search is 'bisect', 'batch' or 'auto'; 'free' is mintime.solve_time's")
    lo, hi = mission.T_bounds if T_bounds is None else T_bounds
    if how == "bisect":
        return _bisect_time(mission, float(lo), float(hi), batch, x0, goals)
    clock = {}
    Ts1 = np.linspace(lo, hi, batch)
    sols, resims, mts = search_T(mission, Ts1, x0=x0, goals=goals, timing=clock)
    valid1 = np.asarray(mts["valid"])
    searched_T, searched_valid = [Ts1], [valid1]
    if not valid1.any():
        i = batch - 1
        pick = jax.tree.map(lambda a: a[i], (sols, resims, mts))
        res = _result(mission, "time", Ts1[i], *pick, timing=(clock["compile"], clock["solve"]),
                      searched_T=Ts1, searched_valid=valid1, solves=len(Ts1))
        res.message = _no_valid_plan(lo, hi, res.message)
        return res
    i = int(np.argmax(valid1))
    if i > 0:
        Ts2 = np.linspace(Ts1[i - 1], Ts1[i], batch + 1)[1:]  # (bracket], same batch size
        sols2, resims2, mts2 = search_T(mission, Ts2, x0=x0, goals=goals, timing=clock)
        valid2 = np.asarray(mts2["valid"])
        searched_T.append(Ts2), searched_valid.append(valid2)
        j = int(np.argmax(valid2)) if valid2.any() else batch - 1
        pick = jax.tree.map(lambda a: a[j], (sols2, resims2, mts2))
        T_best = Ts2[j]
        if not valid2.any():  # the refinement disagrees with the coarse batch: keep the coarse plan
            pick = jax.tree.map(lambda a: a[i], (sols, resims, mts))
            T_best = Ts1[i]
    else:
        pick = jax.tree.map(lambda a: a[0], (sols, resims, mts))
        T_best = Ts1[0]
    res = _result(mission, "time", T_best, *pick, timing=(clock["compile"], clock["solve"]),
                  searched_T=np.concatenate(searched_T), searched_valid=np.concatenate(searched_valid),
                  solves=int(sum(len(a) for a in searched_T)))
    if i == 0:
        res.message += _lower_bound_valid(lo)
    return res


def _bisect_time(mission: Mission, lo: float, hi: float, batch: int, x0, goals) -> MissionResult:
    """The ``strategy="bisect"`` search of :func:`search_time` (:func:`bisect_search`)."""
    clock = {"compile": 0.0, "solve": 0.0}
    searched_T, searched_valid = [], []

    def at(T):
        out, (compile_s, run_s) = _run_single(single_program(mission, T, x0=x0, goals=goals, objective="time",
                                                             search=True))
        clock["compile"] += compile_s
        clock["solve"] += run_s
        valid = bool(out[2]["valid"])
        searched_T.append(T), searched_valid.append(valid)
        return out, valid

    def done(T, out):
        return _result(mission, "time", T, *out, timing=(clock["compile"], clock["solve"]),
                       searched_T=np.asarray(searched_T), searched_valid=np.asarray(searched_valid),
                       solves=len(searched_T))

    return searched_result(bisect_search(at, lo, hi, batch), done, lo, hi)


def bisect_search(at, lo: float, hi: float, batch: int):
    """The smallest ``T`` in ``[lo, hi]`` at which ``at(T) -> (found, ok)`` is ok, as
    ``(T, found at T, outcome)``: ``batch`` values of T from ``lo`` upwards to the first ok one
    (validity need not be monotone over the whole range: a very long T can fail to converge),
    then bisection of the bracket ``(last not ok, first ok]`` down to the resolution
    ``(hi − lo) / ((batch − 1) batch)``, taking validity as monotone inside it.  ``outcome``:
    ``"found"``, ``"at lower bound"`` (``lo`` itself is ok: the minimum may be lower) or
    ``"none"`` (no T is ok: ``hi`` and what ``at(hi)`` found).  The one search of the missions:
    :func:`solve_time`'s bisection, the multi-start's and a route's (:mod:`.multistart`,
    :mod:`.route`)."""
    resolution = (hi - lo) / ((batch - 1) * batch)
    Ts = np.linspace(lo, hi, batch)
    for i, T in enumerate(Ts):
        found, ok = at(float(T))
        if ok:
            break
    else:
        return float(Ts[-1]), found, "none"
    if i == 0:
        return float(lo), found, "at lower bound"
    bad, good = float(Ts[i - 1]), float(Ts[i])
    while good - bad > resolution * (1 + 1e-9):
        mid = 0.5 * (bad + good)
        out, ok = at(mid)
        if ok:
            good, found = mid, out
        else:
            bad = mid
    return good, found, "found"


def searched_result(search, done, lo: float, hi: float):
    """``done(T, found)`` (a MissionResult) of a :func:`bisect_search` outcome, its message saying
    when no T was valid or the lower bound already was."""
    T, found, outcome = search
    res = done(T, found)
    if outcome == "none":
        res.message = _no_valid_plan(lo, hi, res.message)
    elif outcome == "at lower bound":
        res.message += _lower_bound_valid(lo)
    return res


def tradeoff(mission: Mission, Ts) -> dict:
    """Energy-time trade-off: minimum energy at each T in ``Ts`` (one batched call)."""
    sols, resims, mts = search_T(mission, Ts, objective="energy", search=False)
    return dict(T=np.asarray(Ts, dtype=float), energy_wh=np.asarray(jnp.sum(mts["energy_wh"], axis=1)),
                valid=np.asarray(mts["valid"]), status=[status_name(s) for s in np.asarray(sols.status)])
