"""A mission's plan and how it is judged: the figures of merit of a solved plan (pure JAX,
vmap-able over a batch), :class:`MissionResult` and its summary, and why a plan is not valid.

A plan is *valid* when the solve converged, every vehicle ends within POSITION_TOL_M and
HEADING_TOL_DEG of its goal, and every constraint (propeller speeds, obstacle safety circles,
land, inter-vehicle distance, communication links) holds on the grid and on the continuous-time
re-simulation of the plan under its feedback law (:func:`pronto_jax.missions.programs.check`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core.solution import Solution, Status, status_name
from pronto_jax.vehicles import medusa
from pronto_jax.missions import build, comms
from pronto_jax.missions.spec import Mission, formation_places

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


def mission_result(mission, objective, T, sol, resim, metrics, *, timing=(float("nan"), float("nan")), **extra):
    V = mission.n_vehicles
    x = np.asarray(sol.x).reshape(-1, V, build.NX).transpose(1, 0, 2)
    u = np.asarray(sol.u).reshape(-1, V, build.NU).transpose(1, 0, 2)
    mt = {k: np.asarray(v) for k, v in metrics.items()}
    valid = bool(mt["valid"])
    status = status_name(sol.status)
    message = "valid plan" if valid else why_invalid(mission, status, mt)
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


def why_invalid(mission, status, mt):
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


