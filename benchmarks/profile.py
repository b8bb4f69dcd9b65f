"""Where PRONTO's time goes: the pieces of one Newton iteration, each jitted and timed alone.

``pronto-bench`` (full run; or ``python -m pronto_bench.profile [N [V]]``) solves Example 1
(energy, T = 33 s) or a row of V vehicles, then at its solution times, each as its own compiled function
(median of many calls):

* ``linearize``       A, B and the RK stages over the grid (vmap of ``rk_linearize``)
* ``gradients``       ∇ₓl, ∇ᵤl over the grid and ∇m
* ``regulator``       the fused regulator/costate backward scan
* ``hessians``        ∇²(h l) and the costate-weighted ∇²(qᵀF) over the grid
* ``lq``              one descent LQ solve (backward Riccati scan + forward scan)
* ``descent``         ``descent_direction`` (Newton LQ, and the fallbacks only when needed)
* ``step_data``       ``newton_step_data``: everything above in one program
* ``trial``           one line-search trial: the projection (a forward scan) + the cost
* ``trial_unrolled_rk`` the same projection with the RK stages unrolled in Python instead of
  pronto_jax's inner ``lax.scan`` over the stages (what that scan costs at run time)

and compares ``iterations × step_data + fallback LQs × lq + trials × trial`` with the
measured warm solve (``trials``: the line search's projections, ``History.trials``).
Times are CPU seconds of this process (``time.process_time``: other users' load on a
shared machine inflates wall times but much less the CPU time).  Every piece is the
package's own function (``pronto_jax.core.derivatives``, ``regulator``, ``descent``,
``projection``), so the profile times the code the solve runs.
Also reports the compile time split (trace + lower vs XLA compile).
"""
from __future__ import annotations

import statistics
import sys
import time


COMPILE = {}
CLOCK = time.process_time  # CPU time of this process: less sensitive than wall time to other users' load


def _time(fn, *args, repeats=30, min_time=0.3, name=None):
    """Median CPU time of the compiled ``fn(*args)``; its compile time goes to ``COMPILE[name]``."""
    import jax
    t0 = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile()
    if name is not None:
        COMPILE[name] = time.perf_counter() - t0
    jax.block_until_ready(c(*args))
    ts = []
    t_end = time.perf_counter() + min_time
    while len(ts) < repeats or time.perf_counter() < t_end:
        t0 = CLOCK()
        jax.block_until_ready(c(*args))
        ts.append(CLOCK() - t0)
        if len(ts) > 2000:
            break
    return statistics.median(ts)


def profile(N: int = 500, repeats: int = 3, vehicles: int = 0) -> dict:
    """Profile Example 1 energy at ``N`` (``vehicles=0``) or the row of ``vehicles`` Medusas
    (:func:`pronto_bench.cases.row_mission`)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import pronto_jax as pj
    from pronto_jax.core import derivatives, discretize, solver
    from pronto_jax.core.descent import SHIFT_TRIES, descent_direction, lq_direction
    from pronto_jax.core.projection import project
    from pronto_jax.core.regulator import regulator_and_costate

    from . import cases, peers

    if vehicles:
        from pronto_jax.missions import build
        mis = cases.row_mission(vehicles, N=N)
        prob, g, opts = build.build_problem(mis), build.guess(mis, mis.T), build.options(mis)
        label = f"row of {vehicles} vehicles"
    else:
        mis, prob, g, opts, _, _ = cases.CASES["example1-energy"].problem(N)
        label = "example1-energy"
    fn = jax.jit(lambda p, gg: pj.solve(p, gg, options=opts))
    t0 = time.perf_counter()
    low = fn.lower(prob, g)
    t1 = time.perf_counter()
    comp = low.compile()
    t2 = time.perf_counter()
    warm, warm_cpu = [], []
    for _ in range(repeats):
        ts, cs = time.perf_counter(), CLOCK()
        sol = jax.block_until_ready(comp(prob, g))
        warm.append(time.perf_counter() - ts)
        warm_cpu.append(CLOCK() - cs)
    it = int(sol.iterations)
    trials = int(np.sum(np.asarray(sol.history.trials)[:it]))
    d = peers.discretization(prob, opts)
    x, u = sol.x, sol.u
    eps, delta = sol.eps, sol.delta
    n = prob.n_states
    Qr = jnp.asarray(opts.weight("Q_r", n))
    Rr = jnp.asarray(opts.weight("R_r", prob.n_inputs))
    Pr1 = jnp.asarray(opts.weight("P_r1", n))
    t, h = d.t, d.h

    def lin(x, u):
        return derivatives.linearize(d, x, u)

    def grads(x, u):
        return derivatives.gradients(d, x, u, eps, delta)

    A, B, stages = jax.jit(lambda a, b: lin(a, b))(x, u)
    hlx, hlu, mx = jax.jit(lambda a, b: grads(a, b))(x, u)

    def reg(A, B, hlx, hlu, mx):
        return regulator_and_costate(A, B, hlx, hlu, mx, h * Qr, h * Rr, Pr1)

    K, qn = jax.jit(lambda *a: reg(*a))(A, B, hlx, hlu, mx)

    def hess(x, u, stages, qn):
        W, Wl, _ = derivatives.newton_weights(d, x, u, eps, delta, stages, qn)
        return Wl, W

    Wl, W = jax.jit(lambda *a: hess(*a))(x, u, stages, qn)
    WN = derivatives.terminal_hessian(d, x, eps, delta)

    def lq(A, B, W, hlx, hlu, mx):
        return lq_direction(A, B, W[:, :n, :n], W[:, :n, n:], W[:, n:, n:], hlx, hlu, mx, WN)

    def desc(A, B, W, Wl, hlx, hlu, mx):
        return descent_direction(A, B, W, WN, hlx, hlu, mx, h * Qr, h * Rr, Pr1, Wl)

    def step_data(x, u):
        return solver.newton_step_data(d, x, u, eps, delta, Qr, Rr, Pr1)

    def trial(x, u, K, gamma):
        xt, ut = project(d.step, prob.x0, x, u + gamma * u, K, t)
        return xt, ut, d.cost(xt, ut, eps, delta)

    tab = discretize.tableau(opts.integrator)
    f, p = prob.dynamics, prob.params

    def step_unrolled(xk, uk, tk):
        ks = []
        for i in range(len(tab.b)):
            xi = xk
            for j in range(i):
                if tab.a[i, j] != 0.0:
                    xi = xi + (h * float(tab.a[i, j])) * ks[j]
            ks.append(f(xi, uk, tk + float(tab.c[i]) * h, p))
        return xk + h * sum(float(tab.b[i]) * ks[i] for i in range(len(ks)) if tab.b[i] != 0.0)

    def trial_unrolled(x, u, K, gamma):
        xt, ut = project(step_unrolled, prob.x0, x, u + gamma * u, K, t)
        return xt, ut, d.cost(xt, ut, eps, delta)

    g0 = jnp.asarray(0.0)
    jobs = dict(linearize=(lin, x, u), gradients=(grads, x, u), regulator=(reg, A, B, hlx, hlu, mx),
                hessians=(hess, x, u, stages, qn), lq=(lq, A, B, W, hlx, hlu, mx),
                descent=(desc, A, B, W, Wl, hlx, hlu, mx), step_data=(step_data, x, u),
                trial=(trial, x, u, K, g0), trial_unrolled_rk=(trial_unrolled, x, u, K, g0))

    def hess_running(x, u):
        return derivatives.running_hessian(d, x, u, eps, delta)

    def hess_weighted(stages, u, qn):
        return derivatives.weighted_hessian(d, stages, u, qn)

    jobs.update(hessian_running=(hess_running, x, u), hessian_weighted=(hess_weighted, stages, u, qn))
    block = {}
    if vehicles:
        lin_b, whess_b = _blockwise(prob, mis, tab, t, h)
        _, _, stages_b = jax.jit(lin_b)(x, u)
        jobs.update(linearize_blockwise=(lin_b, x, u), hessian_weighted_blockwise=(whess_b, stages_b, u, qn))
        Ab, Bb, _ = jax.jit(lin_b)(x, u)
        Wfb = jax.jit(whess_b)(stages_b, u, qn)
        Wf = jax.jit(hess_weighted)(stages, u, qn)
        block = dict(A_rel_diff=float(jnp.max(jnp.abs(Ab - A)) / jnp.max(jnp.abs(A))),
                     B_rel_diff=float(jnp.max(jnp.abs(Bb - B)) / jnp.max(jnp.abs(B))),
                     W_rel_diff=float(jnp.max(jnp.abs(Wfb - Wf)) / jnp.max(jnp.abs(Wf))))
    COMPILE.clear()
    pieces = {k: _time(*v, name=k) for k, v in jobs.items()}
    warm_med = statistics.median(warm_cpu)
    stages_exp = []
    if not vehicles:  # fewer barrier continuation stages: iterations and the optimum
        for S in (1, 2):
            o = opts.replace(barrier_stages=S)
            cS = jax.jit(lambda p_, g_: pj.solve(p_, g_, options=o)).lower(prob, g).compile()
            tS = []
            for _ in range(repeats):
                c0 = CLOCK()
                sS = jax.block_until_ready(cS(prob, g))
                tS.append(CLOCK() - c0)
            stages_exp.append(dict(barrier_stages=S, iterations=int(sS.iterations), status=sS.status_name,
                                   warm_cpu_s=statistics.median(tS), cost=float(sS.cost),
                                   rel_diff_to_default=abs(float(sS.cost) - float(sol.cost)) / abs(float(sol.cost))))
    dirs = np.asarray(sol.history.direction)[:it]
    kinds = {k: int(np.sum(dirs == k)) for k in pj.DirectionKind}
    # every iteration: step data (the Newton LQ included); a fallback adds LQ solves: a
    # shifted Newton at least one, Gauss-Newton every shift and itself, first order one more
    extra_lq = (kinds[pj.DirectionKind.REGULARIZED] + (SHIFT_TRIES + 1) * kinds[pj.DirectionKind.GAUSS_NEWTON]
                + (SHIFT_TRIES + 2) * kinds[pj.DirectionKind.FIRST_ORDER])
    fallbacks = extra_lq * pieces["lq"]
    model = it * pieces["step_data"] + fallbacks + trials * pieces["trial"]
    return dict(case=label, N=N, n_states=prob.n_states, n_inputs=prob.n_inputs, iterations=it, trials=trials, warm_cpu_s=warm_med, warm_wall_s=warm, warm_cpu_all_s=warm_cpu,
                trace_lower_s=t1 - t0, xla_compile_s=t2 - t1, pieces_s=pieces, pieces_compile_s=dict(COMPILE),
                hlo_ops=_hlo_ops(comp),
                regularized_iterations=kinds[pj.DirectionKind.REGULARIZED],
                gauss_newton_iterations=kinds[pj.DirectionKind.GAUSS_NEWTON],
                first_order_iterations=kinds[pj.DirectionKind.FIRST_ORDER], fallback_s=fallbacks,
                model_s=model, model_fraction=model / warm_med,
                step_data_fraction=it * pieces["step_data"] / warm_med,
                trial_fraction=trials * pieces["trial"] / warm_med, blockwise_check=block,
                barrier_stages_experiment=stages_exp, default_barrier_stages=opts.barrier_stages,
                cost=float(sol.cost))


def _blockwise(prob, mis, tab, t, h):
    """Linearisation and costate-weighted Hessian of the stacked step map computed vehicle by
    vehicle (``vmap`` over the vehicles of the single-vehicle RK derivatives), then placed in
    the block-diagonal stacked matrices: the stacked dynamics are separable, so this is
    exact, and costs O(V) instead of the O(V²) of differentiating the stacked ``f``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pronto_jax.core import discretize
    from pronto_jax.missions import build
    from pronto_jax.vehicles import medusa

    V, nx, nu = mis.n_vehicles, build.NX, build.NU
    f1 = medusa.make_dynamics(build.structure_of(mis).current_fn)
    p = prob.params
    ix = np.arange(V * nx).reshape(V, nx)
    iu = np.arange(V * nu).reshape(V, nu)
    iz = np.concatenate([ix, V * nx + iu], axis=1)  # (V, nx + nu): vehicle i's (x_i, u_i) in z = (X, U)

    def par(vp):
        return {"vehicle": vp, "current": p["current"]}

    def lin(x, u):
        def point(xk, uk, tk):
            Ab, Bb, st = jax.vmap(lambda xi, ui, vp: discretize.rk_linearize(f1, xi, ui, tk, h, par(vp), tab))(
                xk.reshape(V, nx), uk.reshape(V, nu), p["vehicles"])
            A = jnp.zeros((V * nx, V * nx), Ab.dtype).at[ix[:, :, None], ix[:, None, :]].set(Ab)
            B = jnp.zeros((V * nx, V * nu), Bb.dtype).at[ix[:, :, None], iu[:, None, :]].set(Bb)
            return A, B, st
        return jax.vmap(point)(x[:-1], u, t[:-1])

    def whess(stages, u, qn):
        def point(st, uk, tk, qk):
            Wb = jax.vmap(lambda s_, ui, qi, vp: discretize.rk_weighted_hessian(f1, s_, ui, tk, h, par(vp), tab, qi))(
                st, uk.reshape(V, nu), qk.reshape(V, nx), p["vehicles"])
            nz = V * (nx + nu)
            return jnp.zeros((nz, nz), Wb.dtype).at[iz[:, :, None], iz[:, None, :]].set(Wb)
        return jax.vmap(point)(stages, u, t[:-1], qn)

    return lin, whess


def _hlo_ops(compiled):
    """Instruction count of the optimised HLO (a proxy of the program size XLA compiles)."""
    try:
        text = compiled.as_text()
    except Exception:
        return None
    return sum(1 for line in text.splitlines() if " = " in line)


def main(argv=None) -> int:
    import json
    argv = sys.argv[1:] if argv is None else argv
    N = int(argv[0]) if argv else 500
    V = int(argv[1]) if len(argv) > 1 else 0
    import os
    os.environ.setdefault("PRONTO_JAX_CACHE", "off")
    print(json.dumps(profile(N, vehicles=V), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
