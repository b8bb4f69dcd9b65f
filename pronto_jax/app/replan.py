"""Re-planning in the loop: a receding-horizon PRONTO planner flown in a simulated truth.

A plan is made for a forecast (the mission: its current, vehicle parameters and the
obstacles it knows); the vehicles then sail in a *truth* (a second mission of the same
vehicles and goals, with its own current, parameters and obstacles, some of which may
appear later: ``Obstacle.appear_at``).  :func:`replan` closes the loop:

1. at t = 0 the planner makes the plan ``pronto-jax solve`` makes of the forecast
   (:func:`pronto_jax.missions.solve_mission`: the mission's own ``N`` steps over ``[0, T]``,
   the multi-start over the ways around the obstacles and of giving way with ``starts``
   guesses, default the mission's ``tuning.starts``, the best valid plan verified), so the two
   commands start from the same plan (Example 2: above its obstacle, 0.651 Wh);
2. between re-plans the vehicles follow the plan's feedback law
   ``u = u_k + K_k (α(t) − x)`` on ``[t_k, t_{k+1})`` (α the cubic Hermite curve of the
   plan, the inputs saturated at the truth's propeller limits; ``verify.resimulate``'s
   ``reference="hermite"``) in an adaptive diffrax simulation of the truth's dynamics;
3. every ``period`` s of mission time the planner re-solves from the measured state (the
   simulated truth state, measured exactly) to the goal over the *remaining* time
   ``[t, T]`` with the same ``horizon`` steps, so ``h = (T − t) / horizon`` shrinks as the
   mission goes on (the first plan is first interpolated onto ``horizon`` steps of its own span);
   warm-started from the previous plan interpolated onto the new grid
   (states linearly, inputs linearly between the left ends of the intervals), at the last
   barrier stage (``Options(first_stage=-1)``) with at most ``max_iter`` Newton iterations;
4. re-planning stops once less than ``min_remaining`` s are left (default 2 s: ``h`` never
   falls below ``min_remaining / horizon``, 0.02 s by default); the last plan is flown to T.

The planner also learns the sea (``learn_current``, on by default): after every period it
corrects its forecast current by one uniform offset per vehicle, the mean over the period of
the truth's position rates minus the forecast model's at the same states and inputs (on a
vehicle: the GPS velocity minus the water-relative velocity minus the forecast current).  The
Medusa current enters the position rates only, so the offset is exact for a uniform current
error; for Example 2 in the half current (a sheared error) re-planning with it ends 0.37 m from
the goal, without it 0.97 m.

When an obstacle appears (the planner learns of it at ``appear_at``), that re-plan is a
solve from scratch instead (the full continuation and iteration limit, on ``horizon`` steps):
a warm start through the new obstacle cannot be repaired in a few last-stage iterations.  It
is a small multi-start where the known obstacles and the other vehicles leave classes to
choose (:func:`pronto_jax.missions.multistart.applies` from the measured state): at most
``fresh_starts`` guesses (default 4; :func:`~pronto_jax.missions.multistart.starts_of`, the
default guess around every known obstacle first), each solved by the same compiled program
one after another, a wider swing only for a class no start has reached, the cheapest
converged plan kept (the cost without barrier terms); its class is recorded
(``PlanRecord.route``, the multi-start's words).  For the two-vehicle crossing
(``missions/crossing_two_vehicles*.toml``) that re-plan takes about 0.3 s with 4 starts against
0.07 s for the default guess alone.  The warm re-plans keep the class of the plan they start
from and run no multi-start, so the re-plan rate is that of one bounded solve.  A re-plan whose
solve diverged is rejected and the previous plan kept.  The solve is assumed to take no mission time (the
plan is used from the state it was computed from): the solve times are measured and
reported instead (``replan_rate_hz``, ``replan_worst_s``).

Every shape is fixed, so the loop runs on a few compiled programs (the first plan's, shared
with ``pronto-jax solve`` and its executable cache; the from-scratch solve, the warm-started
re-plan and the truth flight on ``horizon`` steps; the truth flight on the first plan's grid),
compiled once per mission structure; an obstacle the planner does not know yet is in the
problem from the start, parked far away
(its hockey-stick barrier is then exactly zero) until it appears.  The mission's functions
take the mission time: the re-plan problem's own grid starts at 0, so they are called with
``t + t0`` (``params["t0"]``, data), which keeps time-varying currents right.

With ``rti`` (``pronto-jax replan --rti``) a warm re-plan is one real-time iteration
(:mod:`pronto_jax.core.rti`) instead of the bounded solve, as two compiled programs: the
*preparation*, made before the state at ``t`` is measured (with the current correction known
then, the previous period's), shifts the previous plan and its regulator onto ``[t, T]``,
projects it from the state it predicts and factorises the Newton step there; the *feedback*,
given the measured state and the correction just learnt, runs the prepared sweep from the
state's deviation (the correction's change enters as the gaps of the predicted trajectory in the
new dynamics) and one projection.  The barrier is the one of stage ``rti_stage`` (default -2,
the stage before the last: ε = 0.01, δ ≈ 1.7e-3 for the missions' default schedule).  At the
last stage (δ = 1e-4) Example 2's plans hug the safety circle, where a full step from the
shifted plan lands in the barrier's stiff polynomial region, and the preparation keeps falling
back on shifted Newton steps (the flight still ends 0.40 m off, 3.26 Wh, with preparations two to
three times as long); one stage earlier the step is a plain Newton step after the first periods
(0.40 m, 3.23 Wh, against the bounded re-plan's 0.37 m, 3.30 Wh).  A step whose plan is not finite is rejected and the bounded re-plan made in
the same period.  ``PlanRecord.prepare_seconds`` and ``feedback_seconds`` time the two phases.

The open-loop reference is the first plan flown under its own feedback law in the same
truth, without re-planning (``open_loop_terminal_position_error_m``).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Callable, NamedTuple, Optional

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.core import discretize, rti
from pronto_jax.missions import build, dispatch, multistart
from pronto_jax.missions.plan import HEADING_TOL_DEG, POSITION_TOL_M
from pronto_jax.missions.spec import Mission, check_number
from pronto_jax.core.descent import SHIFT_MAX, SHIFT_MIN, SHIFT_TRIES, DirectionKind
from pronto_jax.core.problem import Problem
from pronto_jax.core.solution import STATUS_NAMES, Status
from pronto_jax.core.solver import solve
from pronto_jax.vehicles import medusa
from pronto_jax.core.verify import _law

DEFAULT_PERIOD = 0.5
DEFAULT_HORIZON = 100
DEFAULT_MAX_ITER = 5
DEFAULT_MIN_REMAINING = 2.0
DEFAULT_SAMPLES = 20
#: Guesses of the multi-start of a re-plan made from scratch (an obstacle appeared).
DEFAULT_FRESH_STARTS = 4
#: The barrier stage the real-time iteration tracks: the one before the last (module notes).
DEFAULT_RTI_STAGE = -2
#: Where an obstacle the planner does not know yet waits (m): its hockey-stick barrier
#: ``−log tanh(‖p − c‖²/D² − 1)`` is exactly 0 there in float64.
PARKED = 1.0e6

NX, NU = build.NX, build.NU


# -- settings ----------------------------------------------------------------------------------
def _positive_int(name, v, minimum):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {v!r}")
    return int(v)


@dataclasses.dataclass(frozen=True)
class ReplanSettings:
    """The receding-horizon loop's settings (see the module notes).

    period: s of mission time between re-plans (> 0); horizon: grid steps of every plan
    (>= 2); max_iter: Newton iterations of a warm-started re-plan (>= 1); min_remaining: no
    re-plan with less than this many seconds left (> 0); samples: truth samples per flown
    segment (>= 2; a segment is at most ``period`` long); learn_current: correct the
    forecast current by the mean current error met over the last period (see the module
    notes); starts: guesses of the first plan's multi-start (None: the mission's
    ``tuning.starts``, as ``pronto-jax solve``; 1: the default guess alone); fresh_starts:
    guesses of a re-plan made from scratch when an obstacle appears (>= 1; 1: the default
    guess alone); rti: re-plan by the real-time iteration (one projected Newton step per
    period in two phases, :mod:`pronto_jax.core.rti`) instead of the bounded solve; rti_stage:
    the barrier stage it tracks (an index into the mission's schedule; default -2, the one
    before the last; see the module notes).
    """

    period: float = DEFAULT_PERIOD
    horizon: int = DEFAULT_HORIZON
    max_iter: int = DEFAULT_MAX_ITER
    min_remaining: float = DEFAULT_MIN_REMAINING
    samples: int = DEFAULT_SAMPLES
    learn_current: bool = True
    starts: Optional[int] = None
    fresh_starts: int = DEFAULT_FRESH_STARTS
    rti: bool = False
    rti_stage: int = DEFAULT_RTI_STAGE

    def __post_init__(self):
        if not isinstance(self.rti, (bool, np.bool_)):
            raise ValueError(f"rti: expected True or False, got {self.rti!r}")
        if isinstance(self.rti_stage, bool) or not isinstance(self.rti_stage, (int, np.integer)):
            raise ValueError(f"rti_stage: expected an integer (a barrier stage, -1 the last), got {self.rti_stage!r}")
        if not isinstance(self.learn_current, (bool, np.bool_)):
            raise ValueError(f"learn_current: expected True or False, got {self.learn_current!r}")
        object.__setattr__(self, "period", check_number("period", self.period, positive=True))
        object.__setattr__(self, "min_remaining", check_number("min_remaining", self.min_remaining, positive=True))
        object.__setattr__(self, "horizon", _positive_int("horizon", self.horizon, 2))
        object.__setattr__(self, "max_iter", _positive_int("max_iter", self.max_iter, 1))
        object.__setattr__(self, "samples", _positive_int("samples", self.samples, 2))
        if self.starts is not None:
            object.__setattr__(self, "starts", _positive_int("starts", self.starts, 1))
        object.__setattr__(self, "fresh_starts", _positive_int("fresh_starts", self.fresh_starts, 1))


# -- results -----------------------------------------------------------------------------------
@dataclasses.dataclass
class PlanRecord:
    """One plan of the loop: made at mission time ``t0`` (s), ``kind`` "initial" (the solve
    command's plan, on the mission's ``N`` steps), "replan" (warm-started, bounded), "rti" (a
    real-time iteration: one Newton step, ``settings.rti``) or "fresh" (from scratch: an
    obstacle appeared); ``t (N+1,)`` mission times, ``x (V, N+1, 6)``,
    ``u (V, N, 2)``; ``status`` of its solve, ``iterations``; ``seconds`` wall time and
    ``cpu_seconds`` process CPU time of the re-plan (data preparation, the compiled solves,
    the results to the host; compiles excluded; for the first plan ``seconds`` is the time in
    its compiled programs, ``cpu_seconds`` the whole call's, compiles included); ``accepted``:
    flown (a diverged solve is not); ``known_obstacles``: indices into
    :attr:`ReplanResult.planner_obstacles`; ``current_bias (V, 2)`` m/s: the correction of the
    forecast current it was made with; ``route``: the class the plan's multi-start chose, in
    the multi-start's words (``"obstacle 1 above"``), on the first plan and on the re-plans
    made from scratch where there were classes to choose; "" where the plan keeps the class it
    was warm-started from (or had none to choose)."""

    t0: float
    kind: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: str
    iterations: int
    seconds: float
    cpu_seconds: float
    accepted: bool
    known_obstacles: tuple
    current_bias: np.ndarray = None
    solution: tuple = dataclasses.field(default=None, repr=False)  # stacked (x, u, K) for the next step
    route: str = ""
    #: (x, u) stacked on ``horizon`` steps of the plan's span: what the next re-plan is warm-started from
    seed: tuple = dataclasses.field(default=None, repr=False)
    #: the regulator (horizon, m, n) on the same steps: the real-time iteration projects the shifted seed with it
    #: (None unless ``settings.rti``)
    seed_K: object = dataclasses.field(default=None, repr=False)
    #: a real-time iteration (kind "rti"): wall seconds of its preparation and of its feedback
    #: (``seconds`` is their sum); 0 for the other kinds
    prepare_seconds: float = 0.0
    feedback_seconds: float = 0.0


@dataclasses.dataclass
class Flight:
    """A truth simulation: ``t (M,)`` s, ``x (V, M, 6)``, ``u (V, M, 2)`` the (saturated)
    feedback inputs at the samples, ``energy_wh (V,)`` (integrated with the states),
    ``ok`` every adaptive solve finished with finite states."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    energy_wh: np.ndarray
    ok: bool


@dataclasses.dataclass
class ReplanResult:
    """The outcome of :func:`replan`: the executed flight, every plan, the open-loop flight;
    ``first_result``: the first plan as :func:`pronto_jax.missions.solve_mission` returned it
    (a :class:`~pronto_jax.missions.MissionResult`, with the multi-start's ``candidates``)."""

    mission: Mission
    truth: Mission
    settings: ReplanSettings
    executed: Flight
    open_loop: Flight
    plans: list
    planner_obstacles: tuple
    compile_seconds: float
    wall_seconds: float
    first_result: Optional[object] = dataclasses.field(default=None, repr=False)

    # -- figures of merit ------------------------------------------------------------------
    def _errors(self, flight: Flight):
        goal = np.array([v.goal for v in self.truth.vehicles])
        xT = flight.x[:, -1]
        pos = np.hypot(xT[:, 0] - goal[:, 0], xT[:, 1] - goal[:, 1])
        d = xT[:, medusa.IPSI] - goal[:, 2]
        head = np.abs(np.rad2deg(np.arctan2(np.sin(d), np.cos(d))))
        return pos, head

    def _clearance(self, flight: Flight):
        """min over samples, vehicles and truth obstacles present (t >= appear_at) of
        ‖p − c‖ − (radius + safety), m; None without obstacles."""
        best = math.inf
        for o in self.truth.obstacles:
            on = flight.t >= (o.appear_at or 0.0)
            if not np.any(on):
                continue
            p = flight.x[:, on, :2]
            d = np.hypot(p[..., 0] - o.center[0], p[..., 1] - o.center[1]) - o.clearance_radius
            best = min(best, float(d.min()))
        return best if math.isfinite(best) else None

    def _separation(self, flight: Flight):
        V = flight.x.shape[0]
        if V < 2:
            return None
        return float(min(np.hypot(*(flight.x[i, :, :2] - flight.x[j, :, :2]).T).min()
                         for i, j in build.pairs(V)))

    @property
    def vehicle_distance(self) -> Optional[float]:
        """The separation the vehicles must keep (m): the larger of the two missions' D_v."""
        ds = [m.vehicle_distance for m in (self.mission, self.truth) if m.vehicle_distance is not None]
        return max(ds) if ds and self.mission.n_vehicles > 1 else None

    def replan_times(self) -> np.ndarray:
        """Wall seconds of every re-plan after the first plan."""
        return np.array([p.seconds for p in self.plans[1:]])

    def summary(self) -> dict:
        """A JSON-ready summary (SI units; see the module notes)."""
        pos, head = self._errors(self.executed)
        pos_ol, head_ol = self._errors(self.open_loop)
        clear, sep = self._clearance(self.executed), self._separation(self.executed)
        Dv = self.vehicle_distance
        held = (clear is None or clear >= 0.0) and (sep is None or Dv is None or sep >= Dv) and self.executed.ok
        reached = bool(np.all(pos <= POSITION_TOL_M) and np.all(head <= HEADING_TOL_DEG))
        reached_ol = bool(np.all(pos_ol <= POSITION_TOL_M) and np.all(head_ol <= HEADING_TOL_DEG))
        re = self.plans[1:]
        wall = np.array([p.seconds for p in re]) if re else np.array([np.nan])
        cpu = np.array([p.cpu_seconds for p in re]) if re else np.array([np.nan])
        warm = np.array([p.seconds for p in re if p.kind in ("replan", "rti")]) if re else np.array([])
        rti = [p for p in re if p.kind == "rti"]
        rti_numbers = {}
        if rti:
            prep, fb = np.array([p.prepare_seconds for p in rti]), np.array([p.feedback_seconds for p in rti])
            rti_numbers = dict(rti_steps=len(rti), replan_prepare_median_s=float(np.median(prep)),
                               replan_prepare_worst_s=float(np.max(prep)),
                               replan_feedback_median_s=float(np.median(fb)), replan_feedback_worst_s=float(np.max(fb)))
        statuses = {}
        for p in re:
            statuses[p.status] = statuses.get(p.status, 0) + 1
        med = float(np.median(wall))
        u = self.executed.u
        vehicles = []
        for i, v in enumerate(self.truth.vehicles):
            vehicles.append(dict(name=v.name or f"vehicle{i + 1}", goal=list(v.goal),
                                 terminal_position_error_m=float(pos[i]), terminal_heading_error_deg=float(head[i]),
                                 energy_wh=float(self.executed.energy_wh[i]),
                                 open_loop_terminal_position_error_m=float(pos_ol[i])))
        s = self.settings
        fr = self.first_result
        first = {}
        if fr is not None:
            cands = getattr(fr, "candidates", None) or []
            first = dict(first_plan_energy_wh=float(np.sum(fr.energy_wh)),
                         first_plan_class=multistart.chosen_route(fr) or None, first_plan_valid=bool(fr.valid),
                         first_plan_message=fr.message, first_plan_N=int(fr.u.shape[1]),
                         first_plan_starts=len(cands) if cands else 1,
                         first_plan_candidates=[c.as_dict() for c in cands])
        return dict(
            mission=self.mission.name, truth=self.truth.name, T=float(self.mission.T),
            period_s=s.period, horizon=s.horizon, max_iter=s.max_iter, min_remaining_s=s.min_remaining,
            starts=s.starts, fresh_starts=s.fresh_starts, rti=bool(s.rti),
            rti_stage=int(s.rti_stage) if s.rti else None, **rti_numbers, **first,
            replans=len(re), fresh_replans=sum(p.kind == "fresh" for p in re),
            rejected_replans=sum(not p.accepted for p in re), replan_status=statuses,
            replan_rate_hz=(1.0 / med) if med > 0 else None,
            replan_median_s=med, replan_worst_s=float(np.max(wall)),
            replan_worst_warm_s=float(np.max(warm)) if warm.size else None,
            replan_cpu_median_s=float(np.median(cpu)), replan_cpu_worst_s=float(np.max(cpu)),
            fresh_replan_routes=[p.route for p in re if p.kind == "fresh"],
            initial_solve_s=float(self.plans[0].seconds), compile_s=float(self.compile_seconds),
            wall_s=float(self.wall_seconds),
            reached=reached, constraints_held=bool(held),
            terminal_position_error_m=float(np.max(pos)), terminal_heading_error_deg=float(np.max(head)),
            min_obstacle_clearance_m=clear, min_vehicle_separation_m=sep, vehicle_distance_m=Dv,
            energy_wh=float(np.sum(self.executed.energy_wh)),
            rps_min=float(u.min()), rps_max=float(u.max()),
            open_loop_terminal_position_error_m=float(np.max(pos_ol)),
            open_loop_terminal_heading_error_deg=float(np.max(head_ol)), open_loop_reached=reached_ol,
            open_loop_min_obstacle_clearance_m=self._clearance(self.open_loop),
            open_loop_min_vehicle_separation_m=self._separation(self.open_loop),
            open_loop_energy_wh=float(np.sum(self.open_loop.energy_wh)),
            simulation_ok=bool(self.executed.ok and self.open_loop.ok),
            position_tol_m=POSITION_TOL_M, heading_tol_deg=HEADING_TOL_DEG, vehicles=vehicles,
        )

    @property
    def ok(self) -> bool:
        """Reached every goal within the tolerances with every constraint held."""
        s = self.summary()
        return bool(s["reached"] and s["constraints_held"])


# -- the time-shifted mission functions ----------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _shifted(f, l, m, c, V):
    """The mission's functions seen from a grid that starts at mission time ``params["t0"]``;
    the dynamics with the learnt current correction ``params["current_bias"] (V, 2)`` m/s
    added to each vehicle's position rates (the current enters the Medusa model there only)."""
    rows = (np.arange(V)[:, None] * NX + np.array([medusa.IX, medusa.IY])[None, :]).reshape(-1)

    def fs(x, u, t, p):
        return f(x, u, t + p["t0"], p).at[rows].add(p["current_bias"].reshape(-1))

    def ls(x, u, t, p):
        return l(x, u, t + p["t0"], p)

    def cs(x, u, t, p):
        return c(x, u, t + p["t0"], p)

    return fs, ls, m, cs


def _with(problem: Problem, x0, T, params) -> Problem:
    """``problem`` with new data, without re-validating (no abstract trace per re-plan)."""
    _, aux = problem.tree_flatten()
    return Problem.tree_unflatten(aux, (x0, T, params))


# -- compiled programs -----------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("options",))
def _fresh_program(problem, gx, gu, *, options):
    """A solve from a guess curve (the first plan, and a re-plan after an obstacle appeared)."""
    return solve(problem, (gx, gu), options=options)


def shift_plan(x, u, t0_old, T_old, t0_new, T_new):
    """A plan ``x (N+1, n)``, ``u (N, m)`` on ``t0_old + T_old·τ`` interpolated onto
    ``t0_new + T_new·τ`` (``τ = k/N``): states linearly, inputs linearly between the
    interval starts, both held beyond the old plan's ends.  Pure JAX."""
    N = u.shape[0]
    tau = jnp.linspace(0.0, 1.0, N + 1)
    t_old, t_new = t0_old + T_old * tau, t0_new + T_new * tau
    xs = jax.vmap(lambda col: jnp.interp(t_new, t_old, col), in_axes=1, out_axes=1)(x)
    us = jax.vmap(lambda col: jnp.interp(t_new[:-1], t_old[:-1], col), in_axes=1, out_axes=1)(u)
    return xs, us


@functools.partial(jax.jit, static_argnames=("options",))
def _replan_program(problem, prev_x, prev_u, prev_t0, prev_T, *, options):
    """The warm-started, bounded re-plan: shift the previous plan, solve at the last stage."""
    gx, gu = shift_plan(prev_x, prev_u, prev_t0, prev_T, problem.params["t0"], problem.T)
    return solve(problem, (gx, gu), options=options)


def shift_gains(K, t0_old, T_old, t0_new, T_new):
    """A plan's regulator ``K (N, m, n)`` on ``t0_old + T_old·τ`` onto ``t0_new + T_new·τ`` as
    :func:`shift_plan` shifts the inputs (linearly between the interval starts).  Pure JAX."""
    N = K.shape[0]
    tau = jnp.linspace(0.0, 1.0, N + 1)[:-1]
    t_old, t_new = t0_old + T_old * tau, t0_new + T_new * tau
    flat = jax.vmap(lambda col: jnp.interp(t_new, t_old, col), in_axes=1, out_axes=1)(K.reshape(N, -1))
    return flat.reshape(K.shape)


@functools.partial(jax.jit, static_argnames=("options", "stage"))
def _rti_prepare_program(problem, prev_x, prev_u, prev_K, prev_t0, prev_T, mu, *, options, stage):
    """The real-time iteration's preparation: the previous plan and its regulator shifted onto
    the problem's grid, projected from the state it predicts there, the Newton LQ factorised
    (:func:`pronto_jax.core.rti.prepare`)."""
    t0, T = problem.params["t0"], problem.T
    gx, gu = shift_plan(prev_x, prev_u, prev_t0, prev_T, t0, T)
    return rti.prepare(problem, gx, gu, shift_gains(prev_K, prev_t0, prev_T, t0, T), options=options, stage=stage,
                       mu=mu)


@functools.partial(jax.jit, static_argnames=("options", "stage"))
def _rti_feedback_program(problem, prep, *, options, stage):
    """The real-time iteration's feedback from the measured state (:func:`pronto_jax.core.rti.feedback`)."""
    return rti.feedback(problem, prep, options=options, stage=stage)


@functools.partial(jax.jit, static_argnames=("f_plan", "f_forecast", "f_truth", "V", "samples", "max_steps"))
def _fly_program(p_plan, T_plan, xp, up, K, p_truth, y0, t_a, t_b, lo, hi, *, f_plan, f_forecast, f_truth, V,
                 samples, max_steps):
    """Integrate the truth under a plan's feedback law from mission time ``t_a`` to ``t_b``.

    The state ``y = (x (6V), energy (V) Wh, drift (2V) m)`` is augmented with each
    vehicle's energy and with the integral of its position rates in the truth minus those
    of the forecast model (``f_forecast``, no correction) at the same state and input: the
    current error met along the way.  Integrated in the plan's own time ``s = t − t0``
    (its grid exactly; ``jump_ts`` at the grid times) with an adaptive Tsit5; the truth's
    dynamics see the mission time.
    """
    N = up.shape[0]
    n = xp.shape[1]
    t0 = p_plan["t0"]
    tg, _ = discretize.grid(T_plan, N)
    f0 = jax.vmap(f_plan, (0, 0, 0, None))(xp[:-1], up, tg[:-1], p_plan)
    f1 = jax.vmap(f_plan, (0, 0, 0, None))(xp[1:], up, tg[1:], p_plan)
    u_of, interval = _law(tg, xp, up, K, f0, f1, lo, hi, jnp.asarray(True))
    rows = (np.arange(V)[:, None] * NX + np.array([medusa.IX, medusa.IY])[None, :]).reshape(-1)

    def field(s, y, args):
        x = y[:n]
        u = u_of(interval(s, "left"), s, x)
        dx = f_truth(x, u, s + t0, p_truth)
        drift = dx[rows] - f_forecast(x, u, s + t0, p_plan)[rows]
        power = jax.vmap(medusa.power)(u.reshape(V, NU), p_truth["vehicles"])
        return jnp.concatenate([dx, power / 3600.0, drift])

    sa, sb = t_a - t0, t_b - t0
    ss = sa + (sb - sa) * jnp.linspace(0.0, 1.0, samples + 1)
    ss = ss.at[0].set(sa).at[-1].set(sb)
    controller = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-8, atol=1e-8), jump_ts=tg[1:-1])
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), diffrax.Tsit5(), t0=sa, t1=sb,
                              dt0=(sb - sa) / samples, y0=y0, saveat=diffrax.SaveAt(ts=ss),
                              stepsize_controller=controller, max_steps=max_steps, throw=False)
    ys = sol.ys
    ok = (sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(ys))
    us = jax.vmap(lambda s, x: u_of(interval(s, "right"), s, x))(ss, ys[:, :n])
    return ss + t0, ys, us, ok


_EXECUTABLES: dict = {}


def _compiled(fn, args, static):
    """``fn`` compiled ahead of time for these argument shapes (cached); ``(exe, seconds)``."""
    leaves, tree = jax.tree.flatten(args)
    key = (fn, tree, tuple((jnp.shape(a), jnp.result_type(a)) for a in leaves), tuple(sorted(static.items())))
    if key in _EXECUTABLES:
        return _EXECUTABLES[key], 0.0
    t0 = time.perf_counter()
    exe = fn.lower(*args, **static).compile()
    _EXECUTABLES[key] = exe
    return exe, time.perf_counter() - t0


# -- the loop ----------------------------------------------------------------------------------
def _check_missions(mission, truth):
    if not isinstance(mission, Mission):
        raise ValueError(f"mission: expected a pronto_jax.missions.Mission, got {type(mission).__name__}")
    if not isinstance(truth, Mission):
        raise ValueError(f"truth: expected a pronto_jax.missions.Mission, got {type(truth).__name__}")
    if mission.objective != "energy" or mission.T is None:
        raise ValueError(f"mission: re-planning needs a fixed final time (objective 'energy' with T), "
                         f"got objective {mission.objective!r}; give T")
    for what, m in (("mission", mission), ("truth", truth)):
        if m.waypoints:
            raise ValueError(f"{what}: re-planning takes missions without way-points")
    if truth.n_vehicles != mission.n_vehicles:
        raise ValueError(f"truth: expected the mission's {mission.n_vehicles} vehicle(s), got {truth.n_vehicles}")
    for i, (a, b) in enumerate(zip(mission.vehicles, truth.vehicles)):
        for what in ("start", "goal"):
            if not np.allclose(getattr(a, what), getattr(b, what), rtol=0.0, atol=1e-9):
                raise ValueError(f"truth: vehicle {i + 1} {what} {getattr(b, what)} differs from the mission's "
                                 f"{getattr(a, what)} (the truth has the same vehicles and goals)")
    if (mission.formation is None) != (truth.formation is None):
        raise ValueError("truth: expected a formation exactly when the mission has one")


def _bounds(p_vehicles, V):
    lo = jnp.stack([p_vehicles.n_min] * NU, axis=1).reshape(-1)
    hi = jnp.stack([p_vehicles.n_max] * NU, axis=1).reshape(-1)
    return lo, hi


class _Loop:
    """The compiled pieces of one re-planned mission and the flights they make."""

    def __init__(self, mission: Mission, truth: Mission, settings: ReplanSettings):
        self.mission, self.truth, self.s = mission, truth, settings
        self.V = mission.n_vehicles
        late = [o for o in truth.obstacles if o.appear_at is not None and o not in mission.obstacles]
        self.obstacles = tuple(mission.obstacles) + tuple(late)
        self.appear = np.array([o.appear_at if o.appear_at is not None else -math.inf for o in self.obstacles])
        self.plan_mission = mission.replace(N=settings.horizon, obstacles=self.obstacles)
        T = float(mission.T)
        self.T = T
        base = build.build_problem(self.plan_mission, T)
        fs, ls, ms, cs = _shifted(base.dynamics, base.running_cost, base.terminal_cost, base.constraints, self.V)
        params = dict(base.params, t0=jnp.asarray(0.0), current_bias=jnp.zeros((self.V, 2)))
        self.base = base.replace(dynamics=fs, running_cost=ls, terminal_cost=ms, constraints=cs, params=params)
        self.f_plan, self.f_forecast = fs, base.dynamics
        self.bias = np.zeros((self.V, 2))
        self.f_truth = build.functions(build.structure_of(truth))[0]
        self.p_truth = build.mission_params(truth)
        self.lo, self.hi = _bounds(self.p_truth["vehicles"], self.V)
        self.opts_fresh = build.options(self.plan_mission)
        self.opts_replan = self.opts_fresh.replace(first_stage=-1, max_iter=settings.max_iter)
        if settings.rti:
            S = len(self.opts_fresh.schedules(True)[0])
            if not -S <= settings.rti_stage < S:
                raise ValueError(f"rti_stage: expected a barrier stage of the mission's {S} "
                                 f"(-{S} ... {S - 1}), got {settings.rti_stage}")
        self.compile_seconds = 0.0
        self.rti_mu = 1e-2  # the real-time iteration's first Levenberg-Marquardt shift (rti_prepare)

    # -- planning --------------------------------------------------------------------------
    def known(self, t):
        return self.appear <= t + 1e-12

    def params(self, t, bias=None):
        bias = self.bias if bias is None else bias
        # host arrays to the device by device_put: jnp.asarray compiles a conversion per new shape
        # (tens of ms on the first re-plan)
        p = dict(self.base.params, t0=jnp.asarray(float(t)), current_bias=jax.device_put(np.asarray(bias, float)))
        if self.obstacles:
            ob = np.asarray(self.base.params["obstacles"]).copy()
            unknown = np.zeros(ob.shape[0], bool)  # rows past the real obstacles: the bucket's padding
            unknown[:len(self.obstacles)] = ~self.known(t)
            ob[unknown, :2] = PARKED
            p["obstacles"] = jax.device_put(ob)
        return p

    def _exe(self, fn, args, static):
        """The compiled ``fn``; returns ``(exe, wall s, CPU s)`` spent compiling now."""
        c0 = time.process_time()
        exe, w = _compiled(fn, args, static)
        self.compile_seconds += w
        return exe, w, (time.process_time() - c0) if w else 0.0

    def initial(self):
        """The first plan: the plan ``pronto-jax solve`` makes of the forecast at t = 0
        (:func:`pronto_jax.missions.solve_mission` with ``settings.starts``, on the mission's
        own grid), as ``(PlanRecord, MissionResult)``."""
        known = self.known(0.0)
        mission = self.mission
        if not np.all(known[:len(mission.obstacles)]):  # an obstacle of the forecast that appears later
            mission = mission.replace(obstacles=tuple(o for o, k in zip(mission.obstacles, known) if k))
        w0, c0 = time.perf_counter(), time.process_time()
        res = dispatch.solve_mission(mission, starts=self.s.starts)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        comp = float(res.compile_seconds) if math.isfinite(res.compile_seconds) else 0.0
        self.compile_seconds += comp
        run = float(res.solve_seconds) if math.isfinite(res.solve_seconds) else max(wall - comp, 0.0)
        sol = res.solution
        x, u, K = np.asarray(sol.x), np.asarray(sol.u), np.asarray(sol.K)
        ok = res.status != STATUS_NAMES[Status.DIVERGED] and np.all(np.isfinite(x)) and np.all(np.isfinite(u))
        rec = PlanRecord(t0=0.0, kind="initial", t=np.asarray(res.t, dtype=float), x=np.asarray(res.x),
                         u=np.asarray(res.u), status=res.status, iterations=int(res.iterations), seconds=run,
                         cpu_seconds=cpu, accepted=bool(ok),
                         known_obstacles=tuple(int(j) for j in np.flatnonzero(known)),
                         current_bias=self.bias.copy(), solution=(jnp.asarray(x), jnp.asarray(u), jnp.asarray(K)),
                         route=multistart.chosen_route(res),
                         seed=tuple(jnp.asarray(a) for a in _onto(x, u, self.s.horizon)),
                         seed_K=jax.device_put(_onto_gains(K, self.s.horizon)) if self.s.rti else None)
        return rec, res

    def fresh(self, t, x0, kind):
        """A solve from scratch at the measured state ``x0`` (time ``t``): the mission's guess
        around every known obstacle, and where the known obstacles and the other vehicles leave
        classes to choose, up to ``settings.fresh_starts`` guesses of a multi-start, each solved
        by the same compiled program; the cheapest converged plan is kept (see the module notes)."""
        w0, c0 = time.perf_counter(), time.process_time()
        known = self.known(t)
        gm = self.plan_mission.replace(obstacles=tuple(o for o, k in zip(self.obstacles, known) if k))
        prob = _with(self.base, jnp.asarray(x0), jnp.asarray(self.T - t), self.params(t))
        S = self.s.fresh_starts
        decs, starts = [], [None]
        if S > 1 and multistart.applies(gm, S, x0=x0):
            decs, starts = multistart.starts_of(gm, S, x0=x0)
            starts = [st for st in starts if st.kind != "padding"]  # repeats of the default: not solved again
        cw = cc = 0.0
        best, reached = None, set()
        for st in starts:
            if st is not None and st.kind == "wider" and st.sides in reached:
                continue  # wider swings only for a class not reached yet
            gx, gu = multistart.start_guess(gm, self.T - t, st, x0=x0)
            exe, w, c = self._exe(_fresh_program, (prob, gx, gu), dict(options=self.opts_fresh))
            cw, cc = cw + w, cc + c
            sol = exe(prob, gx, gu)
            if not decs:
                best = (sol, ())
                break
            sides = _sides(gm, decs, np.asarray(sol.x), x0)
            raw = float(sol.raw_cost)
            score = raw if bool(sol.converged) and np.isfinite(raw) else math.inf
            if math.isfinite(score):
                reached.add(sides)
            if best is None or score < best[2]:
                best = (sol, sides, score)
        sol, sides = best[0], best[1]
        route = multistart.class_words(gm, decs, list(sides), x0=x0) if decs else ""
        return self._record(kind, t, known, sol, (w0 + cw, c0 + cc), route=route)

    def warm(self, t, x0, prev):
        """The bounded re-plan from ``x0`` at ``t``, warm-started from the plan ``prev``."""
        w0, c0 = time.perf_counter(), time.process_time()
        known = self.known(t)
        prob = _with(self.base, jnp.asarray(x0), jnp.asarray(self.T - t), self.params(t))
        px, pu = prev.seed
        args = (prob, px, pu, jnp.asarray(prev.t0), jnp.asarray(self.T - prev.t0))
        exe, cw, cc = self._exe(_replan_program, args, dict(options=self.opts_replan))
        return self._record("replan", t, known, exe(*args), (w0 + cw, c0 + cc))

    def rti_prepare(self, t, prev, bias):
        """The real-time iteration's preparation for the re-plan at ``t``, made before the state
        there is measured: the plan ``prev`` and its regulator shifted onto ``[t, T]``, projected
        from the state it predicts at ``t``, with the current correction ``bias`` known before
        that state; ``(Prepared, wall s, CPU s)`` (compiles excluded)."""
        w0, c0 = time.perf_counter(), time.process_time()
        prob = _with(self.base, jax.device_put(np.zeros(self.V * NX)), jnp.asarray(self.T - t), self.params(t, bias))
        px, pu = prev.seed
        args = (prob, px, pu, prev.seed_K, jnp.asarray(prev.t0), jnp.asarray(self.T - prev.t0),
                jnp.asarray(self.rti_mu))
        exe, cw, cc = self._exe(_rti_prepare_program, args, dict(options=self.opts_fresh, stage=self.s.rti_stage))
        if cw:  # compiled now: its first run (XLA's one-time set-up of the program) counted with the compile
            w, c = self._first_run(exe, args)
            cw, cc = cw + w, cc + c
        prep = jax.block_until_ready(exe(*args))
        self._rti_problem = prob  # its data, for the feedback (which changes x0 and the current only)
        wall, cpu = time.perf_counter() - w0 - cw, time.process_time() - c0 - cc
        # the next preparation's first shift, as the solver carries it between iterations
        # (solver._next_shift): smaller after a success, the largest tried after a failure
        kind, shift = int(prep.kind), float(prep.shift)
        self.rti_mu = (max(self.rti_mu / 10.0, SHIFT_MIN) if kind == DirectionKind.NEWTON else shift / 10.0
                       if kind == DirectionKind.REGULARIZED else min(self.rti_mu * 10.0 ** (SHIFT_TRIES - 1), SHIFT_MAX))
        return prep, wall, cpu

    def _first_run(self, exe, args):
        """Run a program compiled just now once (XLA's one-time set-up of it), counted with its
        compile and not with the re-plan; ``(wall s, CPU s)``."""
        w0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(exe(*args))
        w = time.perf_counter() - w0
        self.compile_seconds += w
        return w, time.process_time() - c0

    def rti_feedback(self, t, x0, prepared):
        """The real-time iteration's feedback from the measured ``x0`` at ``t`` with the current
        correction learnt up to ``t`` (its change since the preparation enters through the gaps,
        :func:`pronto_jax.core.rti.feedback`); ``prepared``: :meth:`rti_prepare`'s triple.  A
        :class:`PlanRecord` of kind "rti" whose times are both phases'."""
        prep, prep_wall, prep_cpu = prepared
        w0, c0 = time.perf_counter(), time.process_time()
        prob = self._rti_problem  # the preparation's data, with the state and the current learnt since
        prob = _with(prob, jax.device_put(np.asarray(x0, float)), prob.T,
                     dict(prob.params, current_bias=jax.device_put(np.asarray(self.bias, float))))
        exe, cw, cc = self._exe(_rti_feedback_program, (prob, prep), dict(options=self.opts_fresh,
                                                                        stage=self.s.rti_stage))
        if cw:
            w, c = self._first_run(exe, (prob, prep))
            cw, cc = cw + w, cc + c
        step = exe(prob, prep)
        rec = self._record("rti", t, self.known(t), _Step(step.x, step.u, step.K, step.status, 1), (w0 + cw, c0 + cc))
        rec.prepare_seconds, rec.feedback_seconds = prep_wall, rec.seconds
        rec.seconds, rec.cpu_seconds = rec.seconds + prep_wall, rec.cpu_seconds + prep_cpu
        return rec

    def _record(self, kind, t, known, sol, started, route=""):
        x, u, K = np.asarray(sol.x), np.asarray(sol.u), np.asarray(sol.K)
        status, iters = int(sol.status), int(sol.iterations)
        wall, cpu = time.perf_counter() - started[0], time.process_time() - started[1]
        ok = status != Status.DIVERGED and np.all(np.isfinite(x)) and np.all(np.isfinite(u))
        N = self.s.horizon
        xs, us = jnp.asarray(x), jnp.asarray(u)
        return PlanRecord(t0=float(t), kind=kind, t=float(t) + (self.T - float(t)) * np.linspace(0.0, 1.0, N + 1),
                          x=x.reshape(N + 1, self.V, NX).transpose(1, 0, 2),
                          u=u.reshape(N, self.V, NU).transpose(1, 0, 2), status=STATUS_NAMES[status],
                          iterations=iters, seconds=wall, cpu_seconds=cpu, accepted=bool(ok),
                          known_obstacles=tuple(int(j) for j in np.flatnonzero(known)),
                          current_bias=self.bias.copy(), solution=(xs, us, jnp.asarray(K)), route=route,
                          seed=(xs, us), seed_K=jax.device_put(K) if self.s.rti else None)

    # -- flying ----------------------------------------------------------------------------
    def fly(self, plan: PlanRecord, y0, t_a, t_b):
        """Fly ``plan`` in the truth from ``t_a`` to ``t_b`` in pieces of at most ``period``."""
        pieces = max(1, int(math.ceil((t_b - t_a) / self.s.period - 1e-9)))
        edges = np.linspace(t_a, t_b, pieces + 1)
        p_plan = self.params(plan.t0, plan.current_bias)
        T_plan = jnp.asarray(self.T - plan.t0)
        out = []
        for a, b in zip(edges[:-1], edges[1:]):
            args = (p_plan, T_plan, *plan.solution, self.p_truth, jnp.asarray(y0),
                    jnp.asarray(a), jnp.asarray(b), self.lo, self.hi)
            static = dict(f_plan=self.f_plan, f_forecast=self.f_forecast, f_truth=self.f_truth, V=self.V,
                          samples=self.s.samples, max_steps=4096)
            exe = self._exe(_fly_program, args, static)[0]
            ts, ys, us, ok = exe(*args)
            ts, ys, us = np.asarray(ts), np.asarray(ys), np.asarray(us)
            out.append((ts, ys, us, bool(ok)))
            y0 = ys[-1]
        return out, y0


class _Step(NamedTuple):
    """A real-time iteration's step as :meth:`_Loop._record` reads a solution."""

    x: object
    u: object
    K: object
    status: object
    iterations: int


def _onto_gains(K, N):
    """A regulator ``K (M, m, n)`` onto ``N`` steps of its plan's span, as :func:`_onto`
    interpolates the inputs; NumPy."""
    M = K.shape[0]
    if M == N:
        return K
    a, b = np.linspace(0.0, 1.0, M + 1)[:-1], np.linspace(0.0, 1.0, N + 1)[:-1]
    flat = K.reshape(M, -1)
    return np.stack([np.interp(b, a, col) for col in flat.T], axis=1).reshape((N,) + K.shape[1:])


def _onto(x, u, N):
    """A plan ``x (M+1, n)``, ``u (M, m)`` interpolated onto ``N`` steps of its own span, as
    :func:`shift_plan` interpolates (states linearly, inputs linearly between the interval
    starts); NumPy, host data.  The first plan (the mission's grid) seeds the re-plans so."""
    M = u.shape[0]
    if M == N:
        return x, u
    a, b = np.linspace(0.0, 1.0, M + 1), np.linspace(0.0, 1.0, N + 1)
    xs = np.stack([np.interp(b, a, col) for col in x.T], axis=1)
    us = np.stack([np.interp(b[:-1], a[:-1], col) for col in u.T], axis=1)
    return xs, us


def _sides(mission, decs, x, x0):
    """The side of every decision that the plan ``x (N+1, 6V)`` takes
    (:func:`pronto_jax.missions.multistart.plan_sides`)."""
    return multistart.plan_sides(mission, decs, x, x0=x0)


def _join(segments, V):
    ts = [segments[0][0][:1]] + [s[0][1:] for s in segments]
    ys = [segments[0][1][:1]] + [s[1][1:] for s in segments]
    us = [segments[0][2][:1]] + [s[2][1:] for s in segments]
    t, y, u = np.concatenate(ts), np.concatenate(ys), np.concatenate(us)
    n = V * NX
    return Flight(t=t, x=y[:, :n].reshape(-1, V, NX).transpose(1, 0, 2),
                  u=u.reshape(-1, V, NU).transpose(1, 0, 2), energy_wh=y[-1, n:n + V].copy(),
                  ok=all(s[3] for s in segments))


def replan(mission: Mission, truth: Optional[Mission] = None, *, period: float = DEFAULT_PERIOD,
           horizon: int = DEFAULT_HORIZON, max_iter: int = DEFAULT_MAX_ITER,
           min_remaining: float = DEFAULT_MIN_REMAINING, samples: int = DEFAULT_SAMPLES,
           learn_current: bool = True, starts: Optional[int] = None, fresh_starts: int = DEFAULT_FRESH_STARTS,
           rti: bool = False, rti_stage: int = DEFAULT_RTI_STAGE, progress: Optional[Callable] = None) -> ReplanResult:
    """Fly ``mission`` in ``truth`` (default: the mission itself) re-planning every ``period`` s.

    The first plan is the one ``pronto-jax solve`` returns for the mission
    (:func:`pronto_jax.missions.solve_mission`: its ``N`` steps, the multi-start with
    ``starts`` guesses); the re-plans have ``horizon`` steps, warm-started from the plan before
    them, or made from scratch (a multi-start of ``fresh_starts`` guesses where there are
    classes to choose) when an obstacle appears.  With ``rti`` a warm re-plan is one real-time
    iteration instead (:mod:`pronto_jax.core.rti`: prepared before the state is measured, then
    fed back; the bounded solve in its stead where its step diverges).

    Args:
        mission: what the planner believes (an energy mission with a final time ``T``, no
            way-points); its obstacles are known from the start.
        truth: the same vehicles (starts) and goals, with its own current, vehicle
            parameters and obstacles; an obstacle with ``appear_at`` is there from that
            time, and the planner learns of it then.  Its T, N, tuning are not used.
        period, horizon, max_iter, min_remaining, samples, learn_current, starts, fresh_starts, rti,
            rti_stage: :class:`ReplanSettings` (``starts`` None: the mission's ``tuning.starts``).
        progress: called as ``progress(plan_record)`` after every plan.

    Returns a :class:`ReplanResult` (``summary()`` for the numbers; ``first_result`` the first
    plan's :class:`~pronto_jax.missions.MissionResult`).  Bad input raises ``ValueError``
    naming the argument.
    """
    settings = ReplanSettings(period=period, horizon=horizon, max_iter=max_iter, min_remaining=min_remaining,
                              samples=samples, learn_current=learn_current, starts=starts,
                              fresh_starts=fresh_starts, rti=rti, rti_stage=rti_stage)
    truth = mission if truth is None else truth
    _check_missions(mission, truth)
    if settings.min_remaining >= mission.T:
        raise ValueError(f"min_remaining: expected less than the mission's T = {mission.T:g} s, "
                         f"got {settings.min_remaining:g}")
    wall0 = time.perf_counter()
    loop = _Loop(mission, truth, settings)
    V, T = loop.V, loop.T
    x0 = build.initial_state(mission)
    y = np.concatenate([x0, np.zeros(3 * V)])

    plan, first_result = loop.initial()
    plans = [plan]
    if progress is not None:
        progress(plan)
    first = plan
    segments = []
    t = 0.0
    k = 0
    while True:
        t_next = (k + 1) * settings.period
        if T - t_next < settings.min_remaining - 1e-9:
            seg, y = loop.fly(plan, y, t, T)
            segments += seg
            break
        drift0 = y[-2 * V:].copy()
        bias_before = loop.bias.copy()  # what a real-time iteration's preparation knows
        seg, y = loop.fly(plan, y, t, t_next)
        segments += seg
        if settings.learn_current:  # the mean current error met over the period
            loop.bias = ((y[-2 * V:] - drift0) / (t_next - t)).reshape(V, 2)
        t, k = t_next, k + 1
        xm = y[:V * NX]
        newly = loop.known(t) & ~loop.known(plans[-1].t0)
        if np.any(newly):
            rec = loop.fresh(t, xm, "fresh")
        elif settings.rti:
            rec = loop.rti_feedback(t, xm, loop.rti_prepare(t, plan, bias_before))
            if not rec.accepted:  # the step diverged: the bounded re-plan in its stead, in the same period
                plans.append(rec)
                if progress is not None:
                    progress(rec)
                rec = loop.warm(t, xm, plan)
        else:
            rec = loop.warm(t, xm, plan)
        plans.append(rec)
        if rec.accepted:
            plan = rec
        if progress is not None:
            progress(rec)
    executed = _join(segments, V)

    ol_segments, _ = loop.fly(first, np.concatenate([x0, np.zeros(3 * V)]), 0.0, T)
    open_loop = _join(ol_segments, V)
    return ReplanResult(mission=mission, truth=truth, settings=settings, executed=executed, open_loop=open_loop,
                        plans=plans, planner_obstacles=loop.obstacles, compile_seconds=loop.compile_seconds,
                        wall_seconds=time.perf_counter() - wall0, first_result=first_result)
