"""CasADi + IPOPT peer solver for *the same discrete problem* PRONTO solves.

The point of this module is independence: it shares with ``pronto_jax`` only the
Butcher tableau (``pronto_jax.core.discretize.tableau``) and the problem functions the
caller writes, and builds everything else (step map, barrier, objective,
derivatives) in CasADi, so that agreement between the two solvers checks
PRONTO's discretisation, barrier and Newton method.

The discrete problem (``pronto_jax``'s convention, see ``pronto_jax/discretize.py``):

* grid ``t_k = k h``, ``h = T/N``, ``k = 0..N`` (computed as ``T * (k/N)`` like
  ``pronto_jax.core.discretize.grid``); zero-order-hold inputs ``u_k`` on ``[t_k, t_{k+1})``;
* step map ``x_{k+1} = F(x_k, u_k, t_k)``: one explicit Runge-Kutta step,
  ``k_i = f(x + h Σ_j a_ij k_j, u, t + c_i h)``, ``x_{k+1} = x + h Σ_i b_i k_i``
  (zero tableau entries are skipped, as in ``pronto_jax.core.discretize.rk_step``);
* objective ``J = Σ_{k<N} h·L(x_k, u_k, t_k) + m(x_N)``; with ``mode="barrier"``
  ``L = l + ε Σ_j β_δ(σ_j(c_j))`` (approximate log barrier, optional hockey
  stick), with ``mode="hard"`` ``L = l`` and ``c(x_k, u_k, t_k) ≥ 0`` are NLP
  inequalities at ``k = 0..N-1``.

NLP: multiple shooting, decision variables ``w = [x_1..x_N, u_0..u_{N-1}, (T)]``
(``x_0`` is substituted by the parameter ``x0``), equality constraints
``x_{k+1} = F(x_k, u_k, t_k)``, IPOPT with its exact Hessian (built by CasADi's
SX automatic differentiation).  Built once (:class:`IpoptPeer`) and solved many
times with new ``x0``, ``T``, ``ε``, ``δ``, numeric ``params``, bounds and
initial guesses, without rebuilding: benchmarks time only the solve.

Problem functions (written by the caller with CasADi operations; build vectors
with ``casadi.vertcat``; returning a Python list/tuple of expressions is also
accepted):

* ``f(x, u, t, params) -> (n,)``       dynamics, ``x (n,)``, ``u (m,)`` SX columns
* ``l(x, u, t, params) -> scalar``     running cost
* ``m(x, params) -> scalar``           terminal cost
* ``c(x, u, t, params) -> (k,)``       constraints, feasible where every entry ≥ 0
* ``terminal_constraint(x, params) -> (r,)``  equalities ``== 0`` on ``x_N``
* ``terminal_inequality(x, params) -> (r,)``  inequalities ``>= 0`` on ``x_N``

``t`` is a CasADi SX expression (``T`` is an NLP parameter, or a decision
variable with ``free_time=True``), so use CasADi operations on it.

How ``params`` are passed
-------------------------
``params`` is handed to ``f, l, m, c, terminal_constraint`` with the same
structure the caller gave, except that *numbers become CasADi symbols*:

* ``params`` a dict (nested dicts allowed): every numeric leaf (a Python/numpy
  float or int, a list/tuple of numbers, a 1-D or 2-D numeric array) becomes an
  ``SX`` symbol of the same shape (scalar -> 1x1, ``(n,)`` -> ``n x 1`` column,
  ``(r, c)`` -> ``r x c``); these are NLP parameters and may be changed at each
  :meth:`IpoptPeer.solve` with ``params={"name": value, ...}`` (a subset of keys
  is fine).  Other leaves (bools, strings, callables, None, ...) are passed
  through unchanged and are baked into the NLP (changing them needs a rebuild).
* ``params`` a number or a numeric array: becomes one symbol of that shape.
* ``params`` anything else (None, a tuple of mixed objects, an object): passed
  through unchanged as a constant.

Example::

    def f(x, u, t, p):
        return ca.vertcat(x[1], -p["k"] * ca.sin(x[0]) + u[0])

    peer = IpoptPeer(f, l, m, x0=[1.0, 0.0], T=5.0, N=100, n_inputs=1, params={"k": 1.0})
    r1 = peer.solve()
    r2 = peer.solve(params={"k": 2.0}, x_guess=r1.x, u_guess=r1.u)
"""
from __future__ import annotations

import dataclasses
import importlib.util
import numbers
import pathlib
import time

import casadi as ca
import numpy as np

__all__ = [
    "IpoptPeer",
    "IpoptResult",
    "solve_ipopt",
    "casadi_barrier",
    "casadi_hockey_stick",
    "casadi_rk_step",
    "get_tableau",
]

K_POLY = 2  # the polynomial order of the approximate barrier (pronto_jax.core.barrier.K_POLY)


# --------------------------------------------------------------------------- tableau


def _load_discretize():
    try:
        from pronto_jax.core import discretize  # noqa: PLC0415

        return discretize
    except Exception:  # pronto_jax/__init__ mid-edit or not importable: load the file itself
        path = pathlib.Path(__file__).resolve().parent.parent / "pronto_jax" / "discretize.py"
        spec = importlib.util.spec_from_file_location("_pronto_discretize_for_ipopt", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod


def get_tableau(integrator):
    """``pronto_jax.core.discretize.tableau(integrator)`` (a name or a diffrax ERK instance)."""
    return _load_discretize().tableau(integrator)


# --------------------------------------------------------------------------- barrier


def casadi_barrier(z, delta):
    """Approximate log barrier β_δ(z) in CasADi, elementwise (exactly pronto_jax.core.barrier.barrier).

    ``−log z`` for ``z > δ``; ``((k−1)/k)[((z − kδ)/((k−1)δ))^k − 1] − log δ`` for ``z ≤ δ``, k = 2.
    """
    k = K_POLY
    z_safe = ca.if_else(z > delta, z, delta)  # keeps the unused branch finite
    log_branch = -ca.log(z_safe)
    poly = ((k - 1) / k) * (((z - k * delta) / ((k - 1) * delta)) ** k - 1.0) - ca.log(delta)
    return ca.if_else(z > delta, log_branch, poly)


def casadi_hockey_stick(z):
    """σ(z) = tanh(z) for z ≥ 0, z for z < 0, elementwise (pronto_jax.core.barrier.hockey_stick)."""
    return ca.if_else(z >= 0, ca.tanh(z), z)


# --------------------------------------------------------------------------- step map


def _col(e):
    """A CasADi column from what a problem function returned."""
    if isinstance(e, (list, tuple)):
        e = ca.vertcat(*e)
    if isinstance(e, (numbers.Number, np.ndarray, ca.DM)):
        e = ca.SX(ca.DM(np.atleast_1d(np.asarray(e, dtype=float))))
    if e.size2() != 1:
        e = ca.vec(e)
    return e


def casadi_rk_step(f, x, u, t, h, params, tab):
    """One explicit RK step with the input held, on CasADi expressions.

    Mirrors ``pronto_jax.core.discretize.rk_step`` operation by operation:
    ``k_i = f(x + h Σ_j a_ij k_j, u, t + c_i h, params)``, ``x + h Σ_i b_i k_i``.
    """
    ks = []
    for i in range(len(tab.b)):
        xi = x
        for j in range(i):
            if tab.a[i, j] != 0.0:
                xi = xi + (h * float(tab.a[i, j])) * ks[j]
        ks.append(_col(f(xi, u, t + float(tab.c[i]) * h, params)))
    incr = 0
    for i in range(len(ks)):
        if tab.b[i] != 0.0:
            incr = incr + float(tab.b[i]) * ks[i]
    return x + h * incr


# --------------------------------------------------------------------------- params


def _is_numeric_leaf(v) -> bool:
    if isinstance(v, (bool, np.bool_)):
        return False
    if isinstance(v, numbers.Number):
        return True
    if isinstance(v, np.ndarray):
        return v.dtype.kind in "fiu" and v.ndim <= 2
    if isinstance(v, (list, tuple)) and len(v) > 0:
        try:
            a = np.asarray(v)
        except Exception:
            return False
        return a.dtype.kind in "fiu" and a.ndim <= 2
    return False


class _Params:
    """Numeric leaves of ``params`` as SX symbols; the flat NLP parameter vector."""

    def __init__(self, params):
        self.leaves: list[tuple[tuple, ca.SX, tuple]] = []  # (path, symbol, numpy shape)
        self.values: dict[tuple, np.ndarray] = {}
        self.symbolic = self._build(params, ())
        syms = [ca.vec(s) for _, s, _ in self.leaves]
        self.flat_sym = ca.vertcat(*syms) if syms else ca.SX(0, 1)

    def _build(self, v, path):
        if isinstance(v, dict):
            return {k: self._build(val, path + (k,)) for k, val in v.items()}
        if _is_numeric_leaf(v):
            a = np.asarray(v, dtype=float)
            name = "p_" + "_".join(str(p) for p in path) if path else "params"
            if a.ndim == 0:
                s = ca.SX.sym(name)
            elif a.ndim == 1:
                s = ca.SX.sym(name, a.shape[0])
            else:
                s = ca.SX.sym(name, a.shape[0], a.shape[1])
            self.leaves.append((path, s, a.shape))
            self.values[path] = a.copy()
            return s
        return v

    def flat(self, overrides=None) -> np.ndarray:
        vals = dict(self.values)
        if overrides is not None:
            for path, val in self._walk(overrides, ()):
                if path not in vals:
                    raise ValueError(
                        f"params: {'/'.join(map(str, path)) or 'params'} is not a numeric parameter "
                        "of this NLP (non-numeric params are baked in at build time; rebuild to change them)"
                    )
                a = np.asarray(val, dtype=float)
                if a.shape != vals[path].shape:
                    raise ValueError(f"params: {path} has shape {a.shape}, expected {vals[path].shape}")
                vals[path] = a
        parts = [np.ravel(vals[path], order="F") for path, _, _ in self.leaves]
        return np.concatenate(parts) if parts else np.zeros(0)

    def _walk(self, v, path):
        if isinstance(v, dict) and not (path in self.values):
            for k, val in v.items():
                yield from self._walk(val, path + (k,))
        else:
            yield path, v


# --------------------------------------------------------------------------- result


@dataclasses.dataclass
class IpoptResult:
    """The IPOPT solution of the discrete problem.

    ``cost`` is the NLP objective at the solution (barrier terms included in
    ``mode="barrier"``); ``barrier_cost`` is the barrier part ``Σ h ε Σ_j β_δ``
    (0 in ``mode="hard"``), so ``cost - barrier_cost`` is ``Σ h l + m``.
    ``setup_seconds`` is the time to build the NLP and the solver (once per
    :class:`IpoptPeer`); ``solve_seconds`` the wall time of this IPOPT call.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    cost: float
    T: float
    success: bool
    status: str
    iterations: int
    setup_seconds: float
    solve_seconds: float
    barrier_cost: float = 0.0
    ipopt_seconds: float | None = None  # IPOPT's own t_wall_total when recorded
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    stats: dict = dataclasses.field(default_factory=dict, repr=False)


# --------------------------------------------------------------------------- the NLP


def _bounds_vec(b, size, name):
    a = np.asarray(b, dtype=float)
    if a.ndim == 0:
        return np.full(size, float(a))
    if a.shape != (size,):
        raise ValueError(f"{name}: expected a scalar or shape ({size},), got {a.shape}")
    return a


class IpoptPeer:
    """Builds the multiple-shooting NLP once; :meth:`solve` it many times.

    NLP parameters (changeable per solve without rebuilding): ``x0``, ``T``
    (unless ``free_time``), ``eps`` and ``delta`` (barrier mode with
    constraints), the numeric leaves of ``params``.  Box bounds (``u_bounds``,
    ``T_bounds``) and initial guesses are also per-solve.  What is fixed at
    build time: ``f, l, m, c``, ``N``, ``n_inputs``, the integrator, ``mode``,
    ``hockey_stick``, ``terminal_constraint``, ``free_time``, IPOPT options.
    """

    def __init__(self, f, l, m, x0, T, N, n_inputs, *, params=None, constraints=None,
                 hockey_stick=False, eps=None, delta=None, integrator="rk4", mode="barrier",
                 terminal_constraint=None, free_time=False, T_bounds=None, u_bounds=None,
                 tol=1e-10, max_iter=3000, print_level=0, ipopt_options=None, terminal_inequality=None):
        tab = get_tableau(integrator)  # (first call imports jax/diffrax: not NLP setup time)
        t_start = time.perf_counter()
        if mode not in ("barrier", "hard"):
            raise ValueError(f"mode: expected 'barrier' or 'hard', got {mode!r}")
        x0 = np.asarray(x0, dtype=float).ravel()
        self.n, self.m, self.N = int(x0.size), int(n_inputs), int(N)
        if self.N < 1:
            raise ValueError("N must be >= 1")
        n, nu, N = self.n, self.m, self.N
        self.mode, self.free_time = mode, bool(free_time)
        self.tab = tab
        self._params = _Params(params)
        pv = self._params.symbolic
        self.tau = np.linspace(0.0, 1.0, N + 1)  # t_k = T * tau_k, as pronto_jax.core.discretize.grid

        # ---- symbolic primitives
        xs, us = ca.SX.sym("x", n), ca.SX.sym("u", nu)
        ts, hs = ca.SX.sym("t"), ca.SX.sym("h")
        eps_s, delta_s = ca.SX.sym("eps"), ca.SX.sym("delta")
        ps = self._params.flat_sym

        step = casadi_rk_step(f, xs, us, ts, hs, pv, self.tab)
        if step.size1() != n:
            raise ValueError(f"f returned {step.size1()} entries, expected n = {n}")
        self.step_function = ca.Function("F", [xs, us, ts, hs, ps], [step], ["x", "u", "t", "h", "p"], ["x_next"])

        l_expr = _col(l(xs, us, ts, pv))
        if l_expr.numel() != 1:
            raise ValueError("l must return a scalar")
        self.nc = 0
        bar_expr = ca.SX(0)
        c_expr = None
        if constraints is not None:
            c_expr = _col(constraints(xs, us, ts, pv))
            self.nc = int(c_expr.numel())
            hs_mask = np.broadcast_to(np.asarray(hockey_stick, dtype=bool), (self.nc,))
            if mode == "barrier":
                if eps is None or delta is None:
                    raise ValueError("mode='barrier' with constraints needs eps and delta")
                sig = ca.vertcat(*[casadi_hockey_stick(c_expr[j]) if hs_mask[j] else c_expr[j]
                                   for j in range(self.nc)])
                bar_expr = eps_s * ca.sum1(casadi_barrier(sig, delta_s))
        self.uses_barrier = mode == "barrier" and self.nc > 0
        self.hockey_stick_mask = None if constraints is None else hs_mask
        stage = ca.Function("L", [xs, us, ts, hs, eps_s, delta_s, ps],
                            [hs * l_expr, hs * bar_expr])
        if c_expr is not None:
            self.constraint_function = ca.Function("c", [xs, us, ts, ps], [c_expr])
            cfun = self.constraint_function
        m_expr = _col(m(xs, pv))
        if m_expr.numel() != 1:
            raise ValueError("m must return a scalar")
        mfun = ca.Function("m", [xs, ps], [m_expr])
        tcfun = None
        if terminal_constraint is not None:
            tcfun = ca.Function("tc", [xs, ps], [_col(terminal_constraint(xs, pv))])

        # ---- decision variables and parameters
        Xw = ca.SX.sym("X", n, N)        # x_1 .. x_N (columns)
        Uw = ca.SX.sym("U", nu, N)       # u_0 .. u_{N-1}
        x0_s = ca.SX.sym("x0", n)
        T_s = ca.SX.sym("T")
        wlist = [ca.vec(Xw), ca.vec(Uw)] + ([T_s] if self.free_time else [])
        w = ca.vertcat(*wlist)
        plist = [x0_s] + ([] if self.free_time else [T_s]) + [eps_s, delta_s, ps]
        p = ca.vertcat(*plist)
        self.nw, self.np_ = int(w.numel()), int(p.numel())

        X = ca.horzcat(x0_s, Xw)         # n x (N+1)
        h = T_s / N
        t_row = T_s * ca.DM(self.tau[:N]).T
        h_row = ca.repmat(h, 1, N)
        Xnext = self.step_function.map(N)(X[:, :N], Uw, t_row, h_row, ps)
        Lh, Bh = stage.map(N)(X[:, :N], Uw, t_row, h_row, eps_s, delta_s, ps)
        J_bar = ca.sum2(Bh)
        J = ca.sum2(Lh) + J_bar + mfun(X[:, N], ps)

        g = [ca.vec(Xw - Xnext)]
        lbg = [np.zeros(n * N)]
        ubg = [np.zeros(n * N)]
        if mode == "hard" and self.nc > 0:
            Cm = cfun.map(N)(X[:, :N], Uw, t_row, ps)
            g.append(ca.vec(Cm))
            lbg.append(np.zeros(self.nc * N))
            ubg.append(np.full(self.nc * N, np.inf))
        if tcfun is not None:
            tc = tcfun(X[:, N], ps)
            g.append(tc)
            lbg.append(np.zeros(tc.numel()))
            ubg.append(np.zeros(tc.numel()))
        if terminal_inequality is not None:  # g(x_N) >= 0, always hard
            ti = _col(terminal_inequality(X[:, N], pv))
            g.append(ti)
            lbg.append(np.zeros(ti.numel()))
            ubg.append(np.full(ti.numel(), np.inf))
        g = ca.vertcat(*g)
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)

        opts = {
            "ipopt.tol": float(tol),
            "ipopt.max_iter": int(max_iter),
            "ipopt.print_level": int(print_level),
            "ipopt.sb": "yes",
            "ipopt.hessian_approximation": "exact",
            "print_time": False,
            "record_time": True,
        }
        for k, v in (ipopt_options or {}).items():
            opts[k if ("." in k or k in ("print_time", "record_time")) else "ipopt." + k] = v
        self.solver = ca.nlpsol("ipopt_peer", "ipopt", {"x": w, "p": p, "f": J, "g": g}, opts)
        self._cost_fn = ca.Function("J", [w, p], [J, J_bar])

        # ---- defaults for solve()
        self._x0, self._T = x0, float(T)
        self._eps = 0.0 if eps is None else float(eps)
        self._delta = 1.0 if delta is None else float(delta)
        self._u_bounds = u_bounds
        self._T_bounds = T_bounds
        self.setup_seconds = time.perf_counter() - t_start

    # ------------------------------------------------------------------ helpers

    def _pvec(self, x0, T, eps, delta, params):
        parts = [np.asarray(x0, dtype=float).ravel()]
        if not self.free_time:
            parts.append([float(T)])
        parts += [[float(eps)], [float(delta)], self._params.flat(params)]
        return np.concatenate([np.asarray(q, dtype=float).ravel() for q in parts])

    def _wvec(self, x, u, T):
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float).reshape(self.N, self.m)
        if x.shape == (self.N + 1, self.n):
            x = x[1:]
        x = x.reshape(self.N, self.n)
        parts = [x.ravel(), u.ravel()] + ([[float(T)]] if self.free_time else [])
        return np.concatenate([np.asarray(q, dtype=float).ravel() for q in parts])

    def cost(self, x, u, *, T=None, eps=None, delta=None, params=None):
        """The NLP objective (and its barrier part) at a trajectory ``x (N+1, n)``, ``u (N, m)``.

        ``x[0]`` is used as ``x0``.  Useful to evaluate this solver's objective at
        PRONTO's solution.  Returns ``(cost, barrier_cost)``.
        """
        x = np.asarray(x, dtype=float)
        T = self._T if T is None else T
        eps = self._eps if eps is None else eps
        delta = self._delta if delta is None else delta
        J, Jb = self._cost_fn(self._wvec(x, u, T), self._pvec(x[0], T, eps, delta, params))
        return float(J), float(Jb)

    # ------------------------------------------------------------------ solve

    def solve(self, x0=None, T=None, *, params=None, eps=None, delta=None, x_guess=None,
              u_guess=None, u_bounds=None, T_bounds=None, lam_x0=None, lam_g0=None) -> IpoptResult:
        """Solve with new data (``None`` keeps the build-time value) from the given initial point.

        ``T`` is the horizon (or, with ``free_time``, the initial guess of T).
        ``x_guess (N+1, n)`` (row 0 ignored: ``x0`` is fixed) and ``u_guess (N, m)``
        default to ``x0`` repeated and zeros.  ``lam_x0``/``lam_g0`` are passed
        to IPOPT as initial multipliers (used only with
        ``ipopt_options={"warm_start_init_point": "yes"}``).
        """
        x0 = self._x0 if x0 is None else np.asarray(x0, dtype=float).ravel()
        T = self._T if T is None else float(T)
        eps = self._eps if eps is None else float(eps)
        delta = self._delta if delta is None else float(delta)
        u_bounds = self._u_bounds if u_bounds is None else u_bounds
        T_bounds = self._T_bounds if T_bounds is None else T_bounds
        n, nu, N = self.n, self.m, self.N
        if x_guess is None:
            x_guess = np.tile(x0, (N + 1, 1))
        if u_guess is None:
            u_guess = np.zeros((N, nu))
        w0 = self._wvec(x_guess, u_guess, T)

        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        if u_bounds is not None:
            lo, hi = u_bounds
            sl = slice(n * N, n * N + nu * N)
            lbx[sl] = np.tile(_bounds_vec(-np.inf if lo is None else lo, nu, "u_bounds"), N)
            ubx[sl] = np.tile(_bounds_vec(np.inf if hi is None else hi, nu, "u_bounds"), N)
        if self.free_time:
            lo, hi = (1e-9, np.inf) if T_bounds is None else T_bounds
            lbx[-1], ubx[-1] = lo, hi
            w0[-1] = min(max(w0[-1], lo), hi)

        args = dict(x0=w0, p=self._pvec(x0, T, eps, delta, params), lbx=lbx, ubx=ubx,
                    lbg=self._lbg, ubg=self._ubg)
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        t0 = time.perf_counter()
        sol = self.solver(**args)
        solve_seconds = time.perf_counter() - t0
        stats = self.solver.stats()

        wopt = np.asarray(sol["x"]).ravel()
        Xs = wopt[: n * N].reshape(N, n)
        Us = wopt[n * N: n * N + nu * N].reshape(N, nu)
        Topt = float(wopt[-1]) if self.free_time else T
        pvec = self._pvec(x0, T, eps, delta, params)
        _, Jb = self._cost_fn(wopt, pvec)
        return IpoptResult(
            t=Topt * self.tau,
            x=np.vstack([x0[None, :], Xs]),
            u=Us,
            cost=float(sol["f"]),
            T=Topt,
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)),
            setup_seconds=self.setup_seconds,
            solve_seconds=solve_seconds,
            barrier_cost=float(Jb),
            ipopt_seconds=stats.get("t_wall_total"),
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            stats=stats,
        )


def solve_ipopt(f, l, m, x0, T, N, n_inputs, *, params=None, constraints=None, hockey_stick=False,
                eps=None, delta=None, integrator="rk4", mode="barrier",
                x_guess=None, u_guess=None, terminal_constraint=None,
                free_time=False, T_bounds=None, u_bounds=None, tol=1e-10, max_iter=3000,
                print_level=0, ipopt_options=None) -> IpoptResult:
    """Build an :class:`IpoptPeer` and solve once (see the module docstring)."""
    peer = IpoptPeer(f, l, m, x0, T, N, n_inputs, params=params, constraints=constraints,
                     hockey_stick=hockey_stick, eps=eps, delta=delta, integrator=integrator,
                     mode=mode, terminal_constraint=terminal_constraint, free_time=free_time,
                     T_bounds=T_bounds, u_bounds=u_bounds, tol=tol, max_iter=max_iter,
                     print_level=print_level, ipopt_options=ipopt_options)
    return peer.solve(x_guess=x_guess, u_guess=u_guess)
