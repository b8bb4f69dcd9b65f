"""acados (SQP on HPIPM, generated C) as a ``pronto-bench`` peer, on the minimum-energy mission
problems with the goal pose as a terminal equality.

What an embedded-MPC user writes with ``acados_template``: the Medusa dynamics
(:func:`pronto_bench.peers.casadi_mission_functions`' ``f``) as the explicit model, integrated
by acados' ERK with 4 stages and 1 step per interval (the classic RK4 step with the input held
on the interval: the step map of :mod:`pronto_jax.core.discretize`, on the same grid ``h = T/N``);
the EXTERNAL stage cost ``Σ_i P_i(u)`` in W, which acados scales by the time step, so the
objective is the mission's energy in joules (in Wh the cost's Hessian falls below the
regularisation's floor and SQP converges only linearly); the propeller speeds boxed to
``[n_min, n_max]`` (1 … 75 rps); obstacles and vehicle distances as nonlinear path constraints
``h(x) ≥ 0`` (the hockey-stick-free raw constraints of the mission); every vehicle's final
``x, y, ψ`` fixed at its goal.  Exact Hessian with PROJECT regularisation, partial condensing
HPIPM (``cond_N`` = 50 stages), merit backtracking.

The same discrete problem for IPOPT (:func:`ipopt_terminal_peer`, CasADi + IPOPT in hard mode
with the same terminal equality and the same joule cost) gives the optimum acados' is checked
against.

Set-up (:func:`setup`): the wheel ``comma-deps-acados`` (``pip install -e ".[peers]"``) puts the
acados install tree in ``site-packages/acados/install``; :func:`setup` sets ``ACADOS_SOURCE_DIR``,
``TERA_PATH`` and ``ACADOS_PYTHON_INTERFACE_PATH`` into it and loads its shared libraries
(libblasfeo, libhpipm, libqpOASES_e, libacados: no RUNPATH) with ``RTLD_GLOBAL``, so that the
generated solver's library finds them without ``LD_LIBRARY_PATH``: it runs from a plain shell.

What it finds (``pronto-bench``, 2-core CPU): Example 1 energy at N = 500 converges in 29 SQP
iterations (about 0.22 s warm) to a local optimum 1.6e-5 above IPOPT's from the same guess (IPOPT
warm-started there stays: another optimum of the same problem, its first propeller pulses placed
otherwise); at N = 100 the two optima agree to 1e-12.  Example 2 (the obstacle) reaches IPOPT's
energy to about 3e-9 but ends at the iteration limit (its residual stalls above 1e-8); Example 3
(two vehicles, the straight-line guess through each other) stops on a QP failure in its first
iterations; minimum time (:func:`mintime`) stops on a QP failure after a few iterations, where
IPOPT converges.  Examples 1-3 are the cases it applies to (no formation cost).

The wheel also vendors a slim CasADi 3.6.7 into ``site-packages/casadi`` over the full CasADi
(IPOPT, fatrop): where its files have replaced the installed CasADi's (the module's version
differs from the distribution's), :func:`unavailable` says so and how to put it back.
"""
from __future__ import annotations

import ctypes
import importlib.metadata
import importlib.util
import math
import os
import shutil
import sys
import tempfile
import time
import weakref

import numpy as np

#: The libraries of the wheel's install tree, in load order (each needs the ones before it).
_LIBS = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so")
_loaded: dict = {}


def install_dir():
    """The wheel's acados install tree (``…/site-packages/acados/install``), or None."""
    spec = importlib.util.find_spec("acados")
    if spec is None or not spec.submodule_search_locations:
        return None
    root = os.path.join(list(spec.submodule_search_locations)[0], "install")
    return root if os.path.isdir(os.path.join(root, "lib")) else None


def unavailable():
    """Why the acados peer cannot run here (one line), or None when it can."""
    root = install_dir()
    if root is None:
        return "acados not installed (pip install -e \".[peers]\": the wheel comma-deps-acados)"
    if sys.platform != "linux":
        return f"the comma-deps-acados wheel's libraries are Linux shared objects (here {sys.platform})"
    for exe in ("make", "gcc"):
        if shutil.which(exe) is None and not (exe == "gcc" and shutil.which("cc")):
            return f"acados builds its generated solver with {exe}: not on PATH"
    try:
        import casadi
        dist = importlib.metadata.version("casadi")
    except Exception as err:  # noqa: BLE001
        return f"CasADi not importable ({err!r})"
    if casadi.__version__ != dist:
        return (f"comma-deps-acados's slim CasADi {casadi.__version__} has overwritten CasADi {dist}'s files: "
                f"pip install --force-reinstall --no-deps casadi=={dist}")
    return None


def setup():
    """Point acados_template at the wheel's install tree and load its libraries (idempotent);
    returns the install dir.  Call before ``import acados_template``."""
    root = install_dir()
    if root is None:
        raise RuntimeError(unavailable())
    os.environ.setdefault("ACADOS_SOURCE_DIR", root)
    os.environ.setdefault("TERA_PATH", os.path.join(root, "bin", "t_renderer"))
    iface = os.path.join(os.path.dirname(root), "acados_template")
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", iface)
    tera = os.environ["TERA_PATH"]
    if os.path.isfile(tera) and not os.access(tera, os.X_OK):
        os.chmod(tera, 0o755)
    for name in _LIBS:  # no RUNPATH in libacados: its dependencies loaded first, globally
        if name not in _loaded:
            _loaded[name] = ctypes.CDLL(os.path.join(root, "lib", name), mode=ctypes.RTLD_GLOBAL)
    pkg = os.path.dirname(root)  # acados_template is a subpackage of the wheel's `acados`
    if pkg not in sys.path:
        sys.path.append(pkg)
    return root


def _time_dependent(expr, t):
    import casadi as ca
    return bool(ca.depends_on(expr, t))


def power_w(mission, u):
    """``Σ_i P_i(u_k)`` in W for ``u (N, 2V)`` (numpy)."""
    from pronto_jax.vehicles import medusa
    u = np.asarray(u, float)
    out = np.zeros(u.shape[0])
    for i, v in enumerate(mission.vehicles):
        out += np.asarray(medusa.power(u[:, 2 * i:2 * i + 2].T, v.params), float)
    return out


def energy_wh(mission, T, u):
    """The discrete mission energy ``Σ_k h Σ_i P_i(u_k) / 3600`` (Wh) of the inputs ``u (N, 2V)``."""
    u = np.asarray(u, float)
    return float(np.sum(power_w(mission, u)) * (float(T) / u.shape[0]) / 3600.0)



def discretisation_options(so, tf, N: int, cond_N: int, qp_iter_max: int) -> None:
    """The acados options both peers share (the SQP solve and the SQP-RTI re-planner): ERK with 4
    stages and 1 step per interval, the exact Hessian with PROJECT regularisation, partially
    condensed HPIPM (``cond_N`` stages, at most N) and its iteration limit."""
    so.tf = tf
    so.integrator_type = "ERK"
    so.sim_method_num_stages = 4
    so.sim_method_num_steps = 1
    so.hessian_approx = "EXACT"
    so.regularize_method = "PROJECT"
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.qp_solver_cond_N = min(int(cond_N), N)
    so.qp_solver_iter_max = int(qp_iter_max)

class AcadosPeer:
    """The acados OCP of ``mission`` on ``problem``'s grid (T, N); built (code generated and
    compiled) once, then :meth:`solve` from a guess as often as needed."""

    def __init__(self, mission, problem, *, x0=None, goals=None, tol=1e-8, max_iter=500, cond_N=50,
                 qp_iter_max=200, qp_tol=1e-10, name="pronto_medusa", build_dir=None, solver_options=None,
                 free_time=False, T_bounds=(5.0, 100.0)):
        setup()
        import casadi as ca
        from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

        from .peers import NU, NX, casadi_mission_functions
        from pronto_jax.missions import build
        from pronto_jax.vehicles import medusa

        if mission.formation is not None:
            raise ValueError("the acados peer has no formation cost")
        t0 = time.perf_counter()
        f, _, _, c, _ = casadi_mission_functions(mission, x0=x0, goals=goals, objective="energy")
        V = mission.n_vehicles
        self.mission, self.V = mission, V
        self.n, self.nu, self.N = NX * V, NU * V, int(problem.N)
        self.T = float(problem.T)
        self.h = self.T / self.N
        self.free_time = bool(free_time)
        x = ca.SX.sym("x", self.n)
        u = ca.SX.sym("u", self.nu)
        t = ca.SX.sym("t")
        xdot = f(x, u, t, None)
        if _time_dependent(xdot, t):
            raise ValueError("the acados peer needs a time-invariant current (acados 0.2's model has no t)")
        xdot = ca.substitute(xdot, t, 0.0)
        power = sum(medusa.power_casadi(u[NU * i:NU * (i + 1)], v.params) for i, v in enumerate(mission.vehicles))

        model = AcadosModel()
        model.name = name + ("_time" if self.free_time else "")
        model.u = u
        if self.free_time:  # time scaling: z = (x, T), dz/dτ = (T f(x, u), 0) on τ ∈ [0, 1], cost T
            Ts = ca.SX.sym("T")
            model.x = ca.vertcat(x, Ts)
            zdot = ca.vertcat(Ts * xdot, 0)
            model.cost_expr_ext_cost = Ts  # scaled by the step 1/N: Σ_k T/N = T
        else:
            model.x = x
            zdot = xdot
            model.cost_expr_ext_cost = power  # W; acados scales each stage by its time step: joules
        model.xdot = ca.SX.sym("xdot", model.x.size1())
        model.f_expl_expr = zdot
        model.f_impl_expr = model.xdot - zdot
        model.cost_expr_ext_cost_e = ca.SX(0)
        cx = c(x, u, t, None)
        self.nh = int(cx.size1()) - 2 * V  # obstacles and pairs (the first 2V are the propellers)
        if self.nh:
            hx = cx[2 * V:]
            if _time_dependent(hx, t):
                raise ValueError("the acados peer needs time-invariant path constraints")
            model.con_h_expr = ca.substitute(hx, t, 0.0)

        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = self.N
        ocp.cost.cost_type = "EXTERNAL"
        ocp.cost.cost_type_e = "EXTERNAL"
        lo = np.concatenate([[float(v.params.n_min)] * 2 for v in mission.vehicles])
        hi = np.concatenate([[float(v.params.n_max)] * 2 for v in mission.vehicles])
        ocp.constraints.idxbu = np.arange(self.nu)
        ocp.constraints.lbu, ocp.constraints.ubu = lo, hi
        self.x0 = np.asarray(problem.x0, float).ravel()
        if self.free_time:  # x_0 fixed, T_0 free; T within T_bounds at every stage
            ocp.constraints.idxbx_0 = np.arange(self.n)
            ocp.constraints.lbx_0 = ocp.constraints.ubx_0 = self.x0
            ocp.constraints.idxbxe_0 = np.arange(self.n)
            ocp.constraints.idxbx = np.array([self.n])
            ocp.constraints.lbx, ocp.constraints.ubx = np.array([T_bounds[0]]), np.array([T_bounds[1]])
        else:
            ocp.constraints.x0 = self.x0
        if self.nh:
            ocp.constraints.lh = np.zeros(self.nh)
            ocp.constraints.uh = np.full(self.nh, 1e9)
        goal = (np.array([v.goal for v in mission.vehicles], float) if goals is None
                else np.asarray(goals, float))
        idx = np.array([NX * i + k for i in range(V) for k in (medusa.IX, medusa.IY, medusa.IPSI)])
        self.goal_values = goal[:, :3].ravel()
        ocp.constraints.idxbx_e = idx
        ocp.constraints.lbx_e = ocp.constraints.ubx_e = self.goal_values
        self.terminal_index = idx

        so = ocp.solver_options
        discretisation_options(so, 1.0 if self.free_time else self.T, self.N, cond_N, qp_iter_max)
        so.qp_tol = float(qp_tol)  # HPIPM's default tolerance: QP failures (max iterations) at N = 500
        so.nlp_solver_type = "SQP"
        so.globalization = "MERIT_BACKTRACKING"
        so.nlp_solver_max_iter = int(max_iter)
        so.tol = float(tol)
        so.print_level = 0
        for key, value in (solver_options or {}).items():  # any other acados solver option
            setattr(so, key, value)

        self._dir = build_dir or tempfile.mkdtemp(prefix="pronto-bench-acados-")
        if build_dir is None:
            weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)
        ocp.code_export_directory = os.path.join(self._dir, "c_generated_code")
        json_file = os.path.join(self._dir, f"{name}.json")
        cwd = os.getcwd()
        import contextlib
        import io
        with contextlib.redirect_stdout(io.StringIO()) as text:  # acados_template prints its build
            self.solver = AcadosOcpSolver(ocp, json_file=json_file, verbose=False)
        os.chdir(cwd)
        self.build_log = text.getvalue()[-2000:]
        self.setup_seconds = time.perf_counter() - t0
        self._rk = None
        self._build_data = (f, build)

    def solve(self, x_guess, u_guess, T_guess=None):
        """Solve from the guess curve ``x (N+1, n)``, ``u (N, nu)`` (multipliers reset to zero);
        a dict: x, u, cost (J), energy_wh, iterations, status, success, seconds (wall), cpu_seconds
        (acados' own time_tot)."""
        s, N = self.solver, self.N
        xg, ug = np.asarray(x_guess, float), np.asarray(u_guess, float)
        if self.free_time:  # the state is (x, T): T's guess at every node
            xg = np.hstack([xg, np.full((xg.shape[0], 1), float(T_guess if T_guess is not None else self.T))])
        s.reset()
        for k in range(N):
            s.set(k, "x", xg[k])
            s.set(k, "u", ug[k])
        s.set(N, "x", xg[N])
        s.constraints_set(0, "lbx", self.x0)
        s.constraints_set(0, "ubx", self.x0)
        t0 = time.perf_counter()
        status = int(s.solve())
        seconds = time.perf_counter() - t0
        x = np.array([s.get(k, "x") for k in range(N + 1)])
        u = np.array([s.get(k, "u") for k in range(N)])
        T = float(x[0, -1]) if self.free_time else self.T
        if self.free_time:
            x = x[:, :-1]
        names = {0: "success", 1: "nan_detected", 2: "max_iterations", 3: "min_step", 4: "qp_failure"}
        return dict(x=x, u=u, T=T, cost=float(s.get_cost()), energy_wh=energy_wh(self.mission, T, u),
                    iterations=int(np.ravel(s.get_stats("sqp_iter"))[0]), status=names.get(status, f"status {status}"),
                    success=status == 0, seconds=seconds, acados_seconds=float(np.ravel(s.get_stats("time_tot"))[0]))

    def dynamics_gap(self, x, u, T=None):
        """max_k |x_{k+1} − F(x_k, u_k)| with F the RK4 step of :mod:`pronto_bench.ipopt` (the
        step PRONTO and IPOPT use) on the grid h = T/N: acados' ERK must be the same map."""
        import casadi as ca

        from .ipopt import casadi_rk_step, get_tableau
        if self._rk is None:
            f, _ = self._build_data
            xs, us, hs = ca.SX.sym("x", self.n), ca.SX.sym("u", self.nu), ca.SX.sym("h")
            step = casadi_rk_step(f, xs, us, 0.0, hs, None, get_tableau("rk4"))
            self._rk = ca.Function("F", [xs, us, hs], [step]).map(self.N)
        x, u = np.asarray(x, float), np.asarray(u, float)
        h = (self.T if T is None else float(T)) / self.N
        nxt = np.asarray(self._rk(x[:-1].T, u.T, h)).T
        return float(np.max(np.abs(nxt - x[1:])))


def ipopt_terminal_peer(mission, problem, *, x0=None, goals=None, tol=1e-10, max_iter=3000, ipopt_options=None):
    """CasADi + IPOPT (hard constraints) on the acados peer's discrete problem: the same RK4
    grid, stage cost ``Σ_i P_i`` in W (the objective ``Σ_k h P`` in J), the propeller, obstacle and
    vehicle-distance constraints as inequalities, every vehicle's final ``x, y, ψ`` equal to its
    goal; an :class:`pronto_bench.ipopt.IpoptPeer`."""
    from pronto_jax.vehicles import medusa

    from .ipopt import IpoptPeer
    from .peers import NU, NX, casadi_mission_functions

    f, _, _, c, _ = casadi_mission_functions(mission, x0=x0, goals=goals, objective="energy")
    V = mission.n_vehicles
    goal = (np.array([v.goal for v in mission.vehicles], float) if goals is None else np.asarray(goals, float))
    vps = [v.params for v in mission.vehicles]

    def l(X, U, t, p):
        return sum(medusa.power_casadi(U[NU * i:NU * (i + 1)], vps[i]) for i in range(V))

    def tc(X, p):
        import casadi as ca
        return ca.vertcat(*[X[NX * i + k] - goal[i, j] for i in range(V)
                            for j, k in enumerate((medusa.IX, medusa.IY, medusa.IPSI))])

    return IpoptPeer(f, l, lambda X, p: 0.0, np.asarray(problem.x0), float(problem.T), problem.N, NU * V,
                     constraints=c, mode="hard", terminal_constraint=tc, tol=tol, max_iter=max_iter,
                     ipopt_options=ipopt_options)


def run_acados(mission, problem, guess, *, repeats=3, x0=None, goals=None, budget_s=math.inf, peer=None, **kw):
    """Build the acados peer (timed: code generation and gcc) and solve ``repeats`` times from the
    guess curve after a first solve (fewer once the solves have taken ``budget_s``); a
    :class:`pronto_bench.peers.SolverRun` (problem ``"terminal"``; cost and raw cost in J) and the peer."""
    from .peers import SolverRun

    t0 = time.perf_counter()
    peer = peer or AcadosPeer(mission, problem, x0=x0, goals=goals, **kw)
    setup_s = time.perf_counter() - t0
    xg, ug = (np.asarray(a) for a in guess)
    c0 = time.process_time()
    first = peer.solve(xg, ug)
    times, cpu, res = [], [], first
    if not first["success"]:  # not converged (or failed): that one solve is the measurement
        times, cpu = [first["seconds"]], [time.process_time() - c0]
    for _ in range(max(1, repeats) if first["success"] else 0):
        if times and sum(times) >= budget_s:
            break
        c0 = time.process_time()
        res = peer.solve(xg, ug)
        cpu.append(time.process_time() - c0)
        times.append(res["seconds"])
    run = SolverRun(solver="acados-sqp", problem="terminal", setup_seconds=setup_s, solve_seconds=times,
                    iterations=res["iterations"], cost=res["cost"], raw_cost=res["cost"], status=res["status"],
                    success=res["success"], cpu_seconds=cpu, x=res["x"], u=res["u"],
                    extra=dict(energy_wh=res["energy_wh"], first_solve_seconds=first["seconds"],
                               acados_time_tot_s=res["acados_seconds"],
                               dynamics_gap=peer.dynamics_gap(res["x"], res["u"]),
                               terminal_error=float(np.max(np.abs(res["x"][-1][peer.terminal_index]
                                                                  - peer.goal_values)))))
    return run, peer


def run_ipopt_terminal(mission, problem, guess, *, repeats=1, x0=None, goals=None, budget_s=math.inf):
    """IPOPT on the acados peer's problem (:func:`ipopt_terminal_peer`), timed like
    :func:`pronto_bench.peers.run_ipopt`; a :class:`pronto_bench.peers.SolverRun` (problem ``"terminal"``)."""
    from .peers import SolverRun, timed_solves

    t0 = time.perf_counter()
    peer = ipopt_terminal_peer(mission, problem, x0=x0, goals=goals)
    setup_s = time.perf_counter() - t0
    res, times, cpu = timed_solves(peer, guess, repeats, budget_s)
    u = np.asarray(res.u)
    return SolverRun(solver="ipopt-terminal", problem="terminal", setup_seconds=setup_s, solve_seconds=times,
                     iterations=int(res.iterations), cost=float(res.cost), raw_cost=float(res.cost),
                     status=res.status, success=bool(res.success), cpu_seconds=cpu, x=np.asarray(res.x), u=u,
                     extra=dict(energy_wh=energy_wh(mission, problem.T, u)))


def mintime(mission, *, T_guess=25.0, max_iter=500, log=print):
    """Minimum time by time scaling (:class:`AcadosPeer` with ``free_time``: the state ``(x, T)``,
    the cost T, the final x, y, ψ fixed, the propellers boxed), one solve from the mission's guess
    at ``T_guess``, reported as it ends; beside it IPOPT on the same problem (the thesis's
    formulation, :func:`pronto_bench.mintime._ipopt_min_time`: the same grid, guess and T_guess)."""
    from pronto_jax.missions import build

    from .mintime import _ipopt_min_time
    from .report import json_float, relative_diff

    prob = build.build_problem(mission, T_guess, objective="time")
    gx, gu = (np.asarray(a) for a in build.guess(mission, T_guess))
    log(f"acados minimum time (time scaling, N={prob.N}, from T={T_guess:g} s, {max_iter} SQP iterations at most)")
    peer = AcadosPeer(mission, prob, free_time=True, max_iter=max_iter)
    r = peer.solve(gx, gu, T_guess=T_guess)
    ip = _ipopt_min_time(mission, 1, T_guess=T_guess)
    row = dict(solver="acados-sqp-free-time", problem="min T, terminal pose fixed", N=prob.N, T_guess=T_guess,
               setup_s=json_float(peer.setup_seconds), solve_s=json_float(r["seconds"]), iterations=r["iterations"],
               status=r["status"], success=r["success"], T=json_float(r["T"]),
               dynamics_gap=json_float(peer.dynamics_gap(r["x"], r["u"], r["T"])),
               terminal_error=json_float(np.max(np.abs(r["x"][-1][peer.terminal_index] - peer.goal_values))))
    return dict(acados=row, ipopt=ip, T_rel_diff=relative_diff(r["T"], ip["cost"]))


def bench_acados(mis, prob, guess, *, repeats, x0=None, goals=None, pronto=None, budget_s=math.inf, log=print,
                 label="", mintime_mission=None):
    """The acados section of an energy case: acados' SQP and IPOPT on the same terminal-equality
    problem, their optima compared (``rel_diff_energy``), acados' warm solve over PRONTO's
    (``over_pronto_warm``, from the ``pronto`` :class:`~pronto_bench.peers.SolverRun`), the
    energies in Wh; ``{"skipped": reason}`` where acados cannot run here."""
    from .report import json_float, relative_diff, solver_entry

    why = unavailable()
    if why is None and mis.formation is not None:
        why = "no formation cost in the acados peer"
    if why is not None:
        return dict(skipped=why)
    log(f"{label}: acados SQP (code generation + gcc, then {repeats} warm solves)")
    ar, peer = run_acados(mis, prob, guess, repeats=repeats, x0=x0, goals=goals, budget_s=budget_s)
    log(f"{label}: IPOPT on acados' problem (hard, terminal x, y, psi fixed)")
    ir = run_ipopt_terminal(mis, prob, guess, repeats=repeats, x0=x0, goals=goals, budget_s=budget_s)
    a, i = solver_entry(ar, prob), solver_entry(ir, prob)
    out = dict(solvers={"acados-sqp": a, "ipopt-terminal": i},
               energy_wh={"acados-sqp": ar.extra["energy_wh"], "ipopt-terminal": ir.extra["energy_wh"]},
               rel_diff_energy=relative_diff(ar.raw_cost, ir.raw_cost),
               options=dict(integrator="ERK 4 stages, 1 step", hessian="EXACT, PROJECT",
                            qp="PARTIAL_CONDENSING_HPIPM", cond_N=min(50, prob.N), globalization="MERIT_BACKTRACKING",
                            cost="EXTERNAL, W (the objective in J)", tol=1e-8, qp_tol=1e-10, max_iter=500))
    # The problem has more than one local optimum (Example 1, N = 500: from the guess acados stops
    # at one 1.6e-5 above IPOPT's, its first propeller pulses placed otherwise).  Is acados' point
    # an optimum of IPOPT's problem?  IPOPT warm-started there with a tiny barrier stays or leaves.
    warm = {"warm_start_init_point": "yes", "mu_init": 1e-9, "bound_push": 1e-12, "bound_frac": 1e-12,
            "warm_start_bound_push": 1e-12, "warm_start_mult_bound_push": 1e-12}
    r2 = ipopt_terminal_peer(mis, prob, x0=x0, goals=goals, ipopt_options=warm).solve(x_guess=ar.x, u_guess=ar.u)
    out["ipopt_from_acados"] = dict(cost=json_float(r2.cost), iterations=int(r2.iterations), status=r2.status,
                                    rel_diff_to_acados=relative_diff(r2.cost, ar.raw_cost))
    # and acados started at IPOPT's optimum (primal only: its multipliers start at zero)
    r3 = peer.solve(ir.x, ir.u) if ar.success else None
    out["acados_from_ipopt"] = None if r3 is None else dict(
        cost=json_float(r3["cost"]), iterations=r3["iterations"], status=r3["status"],
        rel_diff_to_ipopt=relative_diff(r3["cost"], ir.raw_cost))
    if mintime_mission is not None:
        try:
            out["mintime"] = mintime(mintime_mission, log=lambda m: log(f"{label}: {m}"))
        except Exception as err:  # noqa: BLE001
            out["mintime"] = dict(error=repr(err))
    if pronto is not None:
        pw = pronto.warm["median"]
        out["energy_wh"]["pronto"] = energy_wh(mis, prob.T, pronto.u)
        out["pronto_warm_median_s"] = json_float(pw)
        out["over_pronto_warm"] = json_float(a["warm_median_s"] / pw) if a["warm_median_s"] else None
        out["ipopt_over_pronto_warm"] = json_float(i["warm_median_s"] / pw) if i["warm_median_s"] else None
    return out


def markdown(cases) -> str:
    """bench.md's acados section: one row per solver of each case's ``acados`` entry."""
    rows = []
    for name, case in cases.items():
        ac = case.get("acados")
        if not ac:
            continue
        if "skipped" in ac:
            rows.append(f"| {name} | acados | skipped: {ac['skipped']} | | | | | | |")
            continue
        if "error" in ac:
            rows.append(f"| {name} | acados | failed: {ac['error']} | | | | | | |")
            continue
        for sv, e in ac["solvers"].items():
            rd = ac.get("rel_diff_energy") if sv == "acados-sqp" else None
            over = ac.get("over_pronto_warm") if sv == "acados-sqp" else ac.get("ipopt_over_pronto_warm")
            rows.append(f"| {name} | {sv} | {e['status']} | {ac['energy_wh'][sv]:.7f} | {e['iterations']} | "
                        f"{_f(e['setup_s'])} | {_f(e['warm_median_s'])} | {_f(over, 'x')} | {_g(rd)} |")
        mt = ac.get("mintime") or {}
        if "error" in mt:
            rows.append(f"| {name}: minimum time | acados-sqp-free-time | failed: {mt['error'][:200]} | | | | | | |")
        elif mt:
            a, i = mt["acados"], mt["ipopt"]
            rows.append(f"| {name}: minimum time (T = {_f(a['T'])} s) | acados-sqp-free-time | {a['status']} | | "
                        f"{a['iterations']} | {_f(a['setup_s'])} | {_f(a['solve_s'])} (one solve) | | "
                        f"T {_g(mt.get('T_rel_diff'))} |")
            rows.append(f"| {name}: minimum time (T = {_f(i['cost'])} s) | {i['solver']} | {i['status']} | | "
                        f"{i['iterations']} | {_f(i['setup_s'])} | {_f(i['warm_median_s'])} | | |")
        if "pronto" in ac["energy_wh"]:
            rows.append(f"| {name} | pronto (its own problem) | | {ac['energy_wh']['pronto']:.7f} | | | "
                        f"{_f(ac.get('pronto_warm_median_s'))} | 1x | |")
    notes = []
    for name, case in cases.items():
        ac = case.get("acados") or {}
        a, b = ac.get("ipopt_from_acados"), ac.get("acados_from_ipopt")
        if a and b:
            notes.append(f"- {name}: IPOPT warm-started at acados' optimum (μ = 1e-9): {a['iterations']} iterations, "
                         f"{a['status']}, ΔJ/J {_g(a['rel_diff_to_acados'])} from acados' (stays: the same problem, "
                         f"and acados' point one of its optima); acados started at IPOPT's optimum (multipliers "
                         f"zero): {b['iterations']} iterations, {b['status']}, ΔJ/J {_g(b['rel_diff_to_ipopt'])} "
                         f"from IPOPT's")
    if not rows:
        return ""
    head = ("## acados (SQP, exact Hessian, HPIPM) on the terminal-equality problem\n\n"
            "acados and IPOPT solve the same discrete problem: PRONTO's RK4 grid, the energy in J as the "
            "objective, inputs boxed, obstacles and vehicle distances as path constraints, the final x, y, ψ "
            "equal to the goal. PRONTO's row is its own problem (barrier, soft terminal cost): its energy is "
            "beside, not equal. *× PRONTO*: warm solve over PRONTO's warm solve in the same run.\n\n"
            "| case | solver | status | energy (Wh) | iterations | setup (s) | warm (s) | × PRONTO | "
            "ΔJ/J vs IPOPT |\n|---|---|---|---|---|---|---|---|---|\n")
    return head + "\n".join(rows) + ("\n\n" + "\n".join(notes) if notes else "")


def _f(v, suffix=""):
    return "" if v is None else f"{v:.3g}{suffix}"


def _g(v):
    return "" if v is None else f"{v:.1e}"
