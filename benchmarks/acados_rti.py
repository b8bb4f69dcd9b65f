"""acados SQP-RTI in the re-planning loop of ``pronto-jax replan``, beside PRONTO's real-time
iteration and its bounded re-plan (``pronto-bench``'s re-planning case).

The OCP is the acados peer's (:mod:`pronto_bench.acados_peer`: the Medusa dynamics of
:func:`pronto_bench.peers.casadi_mission_functions`, ERK with 4 stages and 1 step per interval =
PRONTO's RK4 step, the energy in joules as an EXTERNAL cost, the propellers boxed, obstacles as
nonlinear path constraints, every vehicle's final x, y, ψ fixed at its goal, exact Hessian with
PROJECT regularisation, partial condensing HPIPM) over the *remaining* time: time scaled to
``τ ∈ [0, 1]`` with the remaining time ``T − t`` a parameter, so that one generated solver of
``horizon`` stages re-plans with ``h = (T − t)/horizon`` as PRONTO's re-plans do; the learnt
current correction (one offset per vehicle on its position rates) is a parameter too.

Every period (:meth:`AcadosRti.replan`): the previous solution, primal and both multiplier sets
(``pi`` of the dynamics, ``lam`` of the inequalities), interpolated onto the new grid as
:func:`pronto_jax.app.replan.shift_plan` shifts PRONTO's plan; the parameters set; the
*preparation* phase (``rti_phase = 1``: linearisation, condensing); the measured state set as
the initial bound; the *feedback* phase (``rti_phase = 2``: one QP).  Timed: the two ``solve()``
calls (the solver's time, ``prepare_s`` + ``feedback_s``) and the whole re-plan with the Python
interface's per-stage ``set``/``get`` calls (``loop_s``).

The loop flies in the same truth, with the same period, the same current learning and the same
diffrax simulation as PRONTO's (:class:`pronto_jax.app.replan._Loop`'s ``fly``), acados' plan
flown as it is meant (the inputs held on each interval, no feedback gains).  Its first plan is
acados' own on the horizon grid, iterated from PRONTO's first plan to convergence at t = 0.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import tempfile
import time
import weakref

import numpy as np


def _interp_rows(a, t_old, t_new):
    """Rows of ``a (K, d)`` at ``t_old`` interpolated at ``t_new`` (held beyond the ends)."""
    a = np.asarray(a, float)
    return np.stack([np.interp(t_new, t_old, col) for col in a.T], axis=1)


class AcadosRti:
    """acados SQP-RTI on the re-planning problem of ``mission`` with ``horizon`` stages."""

    def __init__(self, mission, horizon, *, cond_N=None, qp_iter_max=100, build_dir=None, name="pronto_rti"):
        from .acados_peer import discretisation_options, setup
        setup()
        import casadi as ca
        from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

        from pronto_jax.vehicles import medusa

        from .peers import NU, NX, casadi_mission_functions

        if mission.formation is not None:
            raise ValueError("the acados re-planner has no formation cost")
        t0 = time.perf_counter()
        V = mission.n_vehicles
        self.mission, self.V, self.N = mission, V, int(horizon)
        self.n, self.nu = NX * V, NU * V
        f, _, _, c, _ = casadi_mission_functions(mission, objective="energy")
        x = ca.SX.sym("x", self.n)
        u = ca.SX.sym("u", self.nu)
        t = ca.SX.sym("t")
        p = ca.SX.sym("p", 1 + 2 * V)  # (T − t, the current correction per vehicle)
        xdot = f(x, u, t, None)
        if ca.depends_on(xdot, t):
            raise ValueError("the acados re-planner needs a time-invariant current")
        xdot = ca.substitute(xdot, t, 0.0)
        rows = [NX * i + k for i in range(V) for k in (medusa.IX, medusa.IY)]
        bias = ca.SX.zeros(self.n)
        for j, r in enumerate(rows):
            bias[r] = p[1 + j]
        power = sum(medusa.power_casadi(u[NU * i:NU * (i + 1)], v.params) for i, v in enumerate(mission.vehicles))
        model = AcadosModel()
        model.name = name
        model.x, model.u, model.p = x, u, p
        model.xdot = ca.SX.sym("xdot", self.n)
        model.f_expl_expr = p[0] * (xdot + bias)
        model.f_impl_expr = model.xdot - model.f_expl_expr
        model.cost_expr_ext_cost = p[0] * power  # scaled by the step 1/N: Σ h P, J
        model.cost_expr_ext_cost_e = ca.SX(0)
        cx = c(x, u, t, None)
        self.nh = int(cx.size1()) - 2 * V
        if self.nh:
            model.con_h_expr = ca.substitute(cx[2 * V:], t, 0.0)
        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = self.N
        ocp.parameter_values = np.concatenate([[float(mission.T)], np.zeros(2 * V)])
        ocp.cost.cost_type = ocp.cost.cost_type_e = "EXTERNAL"
        ocp.constraints.idxbu = np.arange(self.nu)
        ocp.constraints.lbu = np.concatenate([[float(v.params.n_min)] * 2 for v in mission.vehicles])
        ocp.constraints.ubu = np.concatenate([[float(v.params.n_max)] * 2 for v in mission.vehicles])
        from pronto_jax.missions import build
        self.x0 = np.asarray(build.initial_state(mission), float)
        ocp.constraints.x0 = self.x0
        if self.nh:
            ocp.constraints.lh = np.zeros(self.nh)
            ocp.constraints.uh = np.full(self.nh, 1e9)
        goal = np.array([v.goal for v in mission.vehicles], float)
        self.terminal_index = np.array([NX * i + k for i in range(V) for k in (medusa.IX, medusa.IY, medusa.IPSI)])
        self.goal_values = goal[:, :3].ravel()
        ocp.constraints.idxbx_e = self.terminal_index
        ocp.constraints.lbx_e = ocp.constraints.ubx_e = self.goal_values
        so = ocp.solver_options
        # cond_N: N // 4 by default (N // 10 gave QP failures at t = 0)
        discretisation_options(so, 1.0, self.N, cond_N or max(1, self.N // 4), qp_iter_max)
        so.nlp_solver_type = "SQP_RTI"
        so.print_level = 0
        self._dir = build_dir or tempfile.mkdtemp(prefix="pronto-bench-acados-rti-")
        if build_dir is None:
            weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)
        ocp.code_export_directory = os.path.join(self._dir, "c_generated_code")
        cwd = os.getcwd()
        with contextlib.redirect_stdout(io.StringIO()):
            self.solver = AcadosOcpSolver(ocp, json_file=os.path.join(self._dir, f"{name}.json"), verbose=False)
        os.chdir(cwd)
        self.setup_seconds = time.perf_counter() - t0
        self.nlam = None

    # -- the iterate ------------------------------------------------------------------------
    def _params(self, T_rem, bias):
        return np.concatenate([[float(T_rem)], np.asarray(bias, float).ravel()])

    def _set_all(self, x, u, pi=None, lam=None, params=None):
        s, N = self.solver, self.N
        for k in range(N):
            s.set(k, "x", x[k])
            s.set(k, "u", u[k])
        s.set(N, "x", x[N])
        if pi is not None:
            for k in range(N):
                s.set(k, "pi", pi[k])
        if lam is not None:
            for k in range(N + 1):
                s.set(k, "lam", lam[k])
        if params is not None:
            for k in range(N + 1):
                s.set(k, "p", params)

    def _get_all(self):
        s, N = self.solver, self.N
        x = np.array([s.get(k, "x") for k in range(N + 1)])
        u = np.array([s.get(k, "u") for k in range(N)])
        pi = np.array([s.get(k, "pi") for k in range(N)])
        lam = [s.get(k, "lam") for k in range(N + 1)]
        return x, u, pi, lam

    def _phase(self, phase):
        self.solver.options_set("rti_phase", int(phase))
        t0, c0 = time.perf_counter(), time.process_time()
        status = int(self.solver.solve())
        self.last_cpu = time.process_time() - c0
        return status, time.perf_counter() - t0

    def _x0(self, x0):
        self.solver.constraints_set(0, "lbx", np.asarray(x0, float))
        self.solver.constraints_set(0, "ubx", np.asarray(x0, float))

    def first_plan(self, x, u, T, bias=None, *, iterations=200, tol=1e-8):
        """acados' plan at t = 0 from the curve ``x (N+1, n)``, ``u (N, nu)`` on its grid: real-time
        iterations (both phases) repeated at the same state until the step is below ``tol``;
        a dict (x, u, iterations, converged, status)."""
        bias = np.zeros(2 * self.V) if bias is None else bias
        self.solver.reset()
        self._set_all(np.asarray(x, float), np.asarray(u, float), params=self._params(T, bias))
        self._x0(self.x0)
        prev = np.asarray(u, float)
        status, k = 0, 0
        for k in range(1, iterations + 1):
            status, _ = self._phase(0)
            cur = np.array([self.solver.get(j, "u") for j in range(self.N)])
            if status not in (0, 2) or np.max(np.abs(cur - prev)) < tol:
                break
            prev = cur
        xs, us, pi, lam = self._get_all()
        self._iterate = (0.0, float(T), xs, us, pi, lam)
        return dict(x=xs, u=us, iterations=k, converged=bool(np.max(np.abs(us - prev)) < tol), status=status)

    def replan(self, t, x0, T, bias_before):
        """One SQP-RTI re-plan at mission time ``t``: shift the last iterate (primal and
        multipliers) onto ``[t, T]``, set the parameters (the current correction known before
        the state: ``bias_before``; the QP is built in the preparation, so a correction learnt
        with the state waits for the next one), prepare; then the measured ``x0`` and feedback.  A
        dict: x, u, status, prepare_s, feedback_s (the solve() calls), cpu_s (their process CPU
        time), loop_s (the whole re-plan with the interface's set/get calls)."""
        w0 = time.perf_counter()
        t_old, T_old, x, u, pi, lam = self._iterate
        N = self.N
        tau = np.linspace(0.0, 1.0, N + 1)
        g_old, g_new = t_old + (T_old - t_old) * tau, t + (T - t) * tau
        xs = _interp_rows(x, g_old, g_new)
        us = _interp_rows(u, g_old[:-1], g_new[:-1])
        pis = _interp_rows(pi, g_old[1:], g_new[1:])
        lam_mid = _interp_rows(np.array(lam[1:N]), g_old[1:N], g_new[1:N]) if N > 2 else None
        lams = [lam[0]] + ([row for row in lam_mid] if lam_mid is not None else []) + [lam[N]]
        self._set_all(xs, us, pis, lams, params=self._params(T - t, bias_before))
        st1, prep_s = self._phase(1)
        prep_cpu = self.last_cpu
        self._x0(x0)
        st2, fb_s = self._phase(2)
        xn, un, pin, lamn = self._get_all()
        loop_s = time.perf_counter() - w0
        self._iterate = (float(t), float(T), xn, un, pin, lamn)
        return dict(x=xn, u=un, status=max(st1, st2), prepare_s=prep_s, feedback_s=fb_s, loop_s=loop_s,
                    cpu_s=prep_cpu + self.last_cpu)


def closed_loop(mission, truth, *, horizon=100, period=0.5, min_remaining=2.0, log=print):
    """Fly ``mission`` in ``truth`` re-planning by acados SQP-RTI every ``period`` s (module notes).
    Returns a dict: the re-plan times (``prepare_s``, ``feedback_s``, ``solver_s`` their sums,
    ``loop_s``), statuses, and the flight's outcome (terminal errors, clearance, energy) as
    :meth:`pronto_jax.app.replan.ReplanResult.summary` counts them."""
    import jax.numpy as jnp

    from pronto_jax.app import replan as R
    from pronto_jax.missions import build

    settings = R.ReplanSettings(period=period, horizon=horizon, min_remaining=min_remaining)
    loop = R._Loop(mission, truth, settings)
    V, T = loop.V, loop.T
    planner = AcadosRti(mission, horizon)
    log(f"acados SQP-RTI: generated and built in {planner.setup_seconds:.1f} s")
    rec0, first = loop.initial()
    x0 = build.initial_state(mission)
    xs, us = (np.asarray(a) for a in rec0.seed)
    fp = planner.first_plan(xs, us, T)
    log(f"acados' first plan: {fp['iterations']} real-time iterations at t = 0 (converged: {fp['converged']})")

    def record(t, x, u, status):
        N = horizon
        return R.PlanRecord(t0=float(t), kind="acados-rti", t=t + (T - t) * np.linspace(0.0, 1.0, N + 1),
                            x=x.reshape(N + 1, V, R.NX).transpose(1, 0, 2), u=u.reshape(N, V, R.NU).transpose(1, 0, 2),
                            status=str(status), iterations=1, seconds=0.0, cpu_seconds=0.0, accepted=True,
                            known_obstacles=(), current_bias=loop.bias.copy(),
                            solution=(jnp.asarray(x), jnp.asarray(u), jnp.zeros((N, planner.nu, planner.n))))

    plan = record(0.0, fp["x"], fp["u"], fp["status"])
    plans = [plan]
    y = np.concatenate([x0, np.zeros(3 * V)])
    segments, rows = [], []
    t, k = 0.0, 0
    while True:
        t_next = (k + 1) * period
        if T - t_next < min_remaining - 1e-9:
            seg, y = loop.fly(plan, y, t, T)
            segments += seg
            break
        drift0 = y[-2 * V:].copy()
        bias_before = loop.bias.copy()
        seg, y = loop.fly(plan, y, t, t_next)
        segments += seg
        loop.bias = ((y[-2 * V:] - drift0) / (t_next - t)).reshape(V, 2)
        t, k = t_next, k + 1
        r = planner.replan(t, y[:V * R.NX], T, bias_before)
        rows.append(dict(t=t, status=r["status"], prepare_s=r["prepare_s"], feedback_s=r["feedback_s"],
                         loop_s=r["loop_s"]))
        ok = np.all(np.isfinite(r["x"])) and np.all(np.isfinite(r["u"])) and r["status"] in (0, 2)
        rec = record(t, r["x"], r["u"], r["status"])
        rec.current_bias = bias_before.copy()
        rec.accepted = bool(ok)
        rec.seconds = r["prepare_s"] + r["feedback_s"]
        plans.append(rec)
        if ok:
            plan = rec
    executed = R._join(segments, V)
    ol, _ = loop.fly(rec0, np.concatenate([x0, np.zeros(3 * V)]), 0.0, T)
    res = R.ReplanResult(mission=mission, truth=truth, settings=settings, executed=executed, open_loop=R._join(ol, V),
                         plans=plans, planner_obstacles=loop.obstacles, compile_seconds=planner.setup_seconds,
                         wall_seconds=math.nan, first_result=None)
    return res, rows
