"""fatrop (the structure-exploiting interior-point solver that ships with CasADi) as a
``pronto-bench`` peer, on the hard-constrained mission problem IPOPT-hard solves.

What a CasADi user who wants speed writes: an ``Opti`` problem declared stage by stage —
the variables ``x_0, u_0, x_1, u_1, …, x_N`` in order, and at each stage ``k`` the gap
constraint ``x_{k+1} == F(x_k, u_k, t_k)`` (one RK4 step of the mission dynamics, the grid
and tableau of :mod:`pronto_jax.core.discretize`), the initial state at ``k = 0``, then the
stage's path constraints ``c(x_k, u_k, t_k) ≥ 0`` (propeller speeds, obstacles, pairs, as
inequalities: no barrier) — solved by ``opti.solver("fatrop", {"structure_detection":
"auto", "expand": True})`` so that fatrop finds the stage structure itself.  The objective
is ``Σ_k h l(x_k, u_k, t_k) + m(x_N)``: the raw cost of the same discrete problem
(:func:`pronto_bench.peers.casadi_mission_functions`).

``jit=True`` has CasADi generate C for the stage functions (the RK4 step, the stage cost
with the propeller power, the path constraints, the terminal cost, and their derivatives) and
compile it with the system's C compiler (``gcc``/``cc``), the NLP calling them (MX);
without a compiler (:func:`jit_available`), or with ``jit=False``, the NLP is expanded into
one graph of CasADi's SX virtual machine.
"""
from __future__ import annotations

import math
import shutil
import time

import numpy as np


def has_fatrop() -> bool:
    """Whether this CasADi has the fatrop plugin."""
    try:
        import casadi as ca

        return bool(ca.has_nlpsol("fatrop"))
    except Exception:
        return False


def jit_available() -> bool:
    """Whether CasADi's jit has a C compiler to call (``gcc`` or ``cc`` on PATH)."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


class FatropPeer:
    """The stage-wise Opti transcription of ``mission`` at its problem's T and N; :meth:`solve`
    it from a guess curve as often as needed (the solver is built once)."""

    def __init__(self, mission, problem, *, x0=None, goals=None, objective=None, tol=1e-10, max_iter=3000,
                 jit=False, integrator="rk4"):
        import casadi as ca

        from .ipopt import casadi_rk_step, get_tableau
        from .peers import casadi_mission_functions

        t_start = time.perf_counter()
        f, l, m, c, _ = casadi_mission_functions(mission, x0=x0, goals=goals, objective=objective)
        self.n, self.m, self.N = int(np.asarray(problem.x0).size), int(problem.n_inputs), int(problem.N)
        n, nu, N = self.n, self.m, self.N
        T = float(problem.T)
        self.T, self.h = T, T / N
        self.tau = np.linspace(0.0, 1.0, N + 1)  # t_k = T τ_k, as pronto_jax.core.discretize.grid
        tab = get_tableau(integrator)
        xs, us, ts = ca.SX.sym("x", n), ca.SX.sym("u", nu), ca.SX.sym("t")
        self.jit = bool(jit) and jit_available()
        fopts = {}
        if self.jit:  # the stage functions (and their derivatives) as compiled C, called from MX
            import tempfile

            import weakref

            self._jit_dir = tempfile.mkdtemp(prefix="pronto-bench-fatrop-jit-")
            weakref.finalize(self, shutil.rmtree, self._jit_dir, ignore_errors=True)  # the C and .so files
            jo = {"flags": ["-O2"], "verbose": False, "directory": self._jit_dir}
            fopts = {"jit": True, "compiler": "shell", "jit_options": jo}
            fopts["der_options"] = dict(fopts, der_options=dict(fopts))
        step = ca.Function("F", [xs, us, ts], [casadi_rk_step(f, xs, us, ts, self.h, None, tab)], fopts)
        stage_cost = ca.Function("L", [xs, us, ts], [self.h * l(xs, us, ts, None)], fopts)
        path = ca.Function("c", [xs, us, ts], [c(xs, us, ts, None)], fopts)
        terminal = ca.Function("m", [xs], [m(xs, None)], fopts)
        self.nc = int(path.size1_out(0))

        opti = ca.Opti()
        X, U = [], []
        for k in range(N):  # stage by stage: x_k, u_k, ..., then x_N
            X.append(opti.variable(n))
            U.append(opti.variable(nu))
        X.append(opti.variable(n))
        x_init = opti.parameter(n)
        J = 0
        for k in range(N):
            tk = T * self.tau[k]
            opti.subject_to(X[k + 1] == step(X[k], U[k], tk))  # the gap-closing constraint
            if k == 0:
                opti.subject_to(X[0] == x_init)
            opti.subject_to(path(X[k], U[k], tk) >= 0)
            J = J + stage_cost(X[k], U[k], tk)
        J = J + terminal(X[N])
        opti.minimize(J)
        # expand: the NLP as one SX graph (CasADi's fastest virtual machine) unless the stage
        # functions are jit-compiled C, which must stay calls (jit of the whole expanded NLP
        # generates ~100 MB of C at N = 500: gcc takes tens of minutes)
        opts = {"expand": not self.jit, "structure_detection": "auto", "print_time": False,
                "fatrop": {"tol": float(tol), "max_iter": int(max_iter), "print_level": 0}}
        opti.solver("fatrop", opts)
        self.opti, self.X, self.U, self.x_init = opti, X, U, x_init
        self._J = J
        self._x0 = np.asarray(problem.x0, dtype=float).ravel()
        opti.set_value(x_init, self._x0)
        self.setup_seconds = time.perf_counter() - t_start
        self._stage_map, self._terminal = stage_cost.map(N), terminal

    def raw_cost(self, x, u) -> float:
        """``Σ_k h l + m(x_N)`` at a trajectory ``x (N+1, n)``, ``u (N, m)``."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        stages = self._stage_map(x[:-1].T, u.T, (self.T * self.tau[:-1])[None, :])
        return float(np.sum(np.asarray(stages))) + float(self._terminal(x[-1]))

    def _w(self, x_guess, u_guess):
        """The decision vector in declaration order ``(x_0, u_0, …, x_{N−1}, u_{N−1}, x_N)``."""
        xg, ug = np.asarray(x_guess, float), np.asarray(u_guess, float)
        return np.concatenate([np.concatenate([xg[:-1], ug], axis=1).ravel(), xg[-1]])

    def _xu(self, w):
        n, nu, N = self.n, self.m, self.N
        w = np.asarray(w, float).ravel()
        head = w[: N * (n + nu)].reshape(N, n + nu)
        return np.vstack([head[:, :n], w[None, N * (n + nu):]]), head[:, n:]

    def solve(self, x_guess, u_guess):
        """Solve from the guess curve; returns a dict (x, u, cost, iterations, status, success, seconds).

        The first call is ``opti.solve()`` (it builds fatrop's solver, and gives the statistics);
        later ones call ``opti.to_function`` 's function of the initial guess, as a CasADi user
        who solves repeatedly would (no Opti bookkeeping: about 0.1 s less at N = 500), from
        the same start, so with the first call's iterations and status.
        """
        t0 = time.perf_counter()
        if getattr(self, "_fn", None) is None:
            opti = self.opti
            opti.set_initial(opti.x, self._w(x_guess, u_guess))
            try:
                sol = opti.solve()
            except RuntimeError:  # not converged: read the last iterate
                sol = opti.debug
            stats = opti.stats()
            w = np.asarray(sol.value(opti.x), float)
            self._stats = dict(iterations=int(stats.get("iter_count", -1)),
                               status=str(stats.get("unified_return_status", stats.get("return_status", ""))),
                               success=bool(stats.get("success", False)))
            self._fn = opti.to_function("fatrop_solve", [opti.x], [opti.x])
        else:
            w = np.asarray(self._fn(self._w(x_guess, u_guess)), float)
        seconds = time.perf_counter() - t0
        x, u = self._xu(w)
        return dict(x=x, u=u, cost=self.raw_cost(x, u), seconds=seconds, **self._stats)


def run_fatrop(mission, problem, guess, *, repeats=3, x0=None, goals=None, objective=None, tol=1e-10,
               max_iter=3000, jit=False, budget_s=math.inf):
    """Build the fatrop peer (timed) and solve ``repeats`` times from the guess curve (fewer
    once the solves have taken ``budget_s``); a :class:`pronto_bench.peers.SolverRun`."""
    from .peers import SolverRun

    t0 = time.perf_counter()
    peer = FatropPeer(mission, problem, x0=x0, goals=goals, objective=objective, tol=tol, max_iter=max_iter, jit=jit)
    setup = time.perf_counter() - t0
    xg, ug = (np.asarray(a) for a in guess)
    times, cpu, res = [], [], None
    first = None
    for i in range(max(1, repeats) + 1):  # the first solve also builds the solver (and jit-compiles)
        if times and sum(times) >= budget_s:
            break
        c0 = time.process_time()
        res = peer.solve(xg, ug)
        if i == 0:
            first = res["seconds"]
            continue
        cpu.append(time.process_time() - c0)
        times.append(res["seconds"])
    name = "fatrop-hard" + ("-jit" if peer.jit else "")
    return SolverRun(
        solver=name, problem="hard", setup_seconds=setup + (first or 0.0), solve_seconds=times,
        iterations=res["iterations"], cost=res["cost"], raw_cost=res["cost"], status=res["status"],
        success=res["success"], cpu_seconds=cpu, x=res["x"], u=res["u"],
        extra=dict(jit=peer.jit, jit_requested=bool(jit), jit_compiler=jit_available(),
                   first_solve_seconds=first)), peer
