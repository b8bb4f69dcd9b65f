"""acados' SQP on Example 1 energy (N = 500) from several starts and with several settings,
against IPOPT's optimum of the same problem (:func:`pronto_bench.acados_peer.ipopt_terminal_peer`).

From the mission's guess acados' default settings converge to a point 1.6e-5 above IPOPT's
energy.  Is it another local optimum or a solver that stops short?  Started at IPOPT's optimum
(primal; multipliers zero) with enough QP iterations acados stays there (1-2 iterations, 4e-12):
another optimum.  ``python -m pronto_bench.acados_starts`` prints one row per start and setting
(BENCHMARKS.md has a run).  Not part of ``pronto-bench`` (about five minutes: a code generation
and build per setting, two 500-iteration runs).
"""
from __future__ import annotations

import numpy as np

#: (label, AcadosPeer keywords, starts) of the runs
RUNS = (
    ("default (exact, PROJECT, merit; 200 QP it, 50 stages)", {}, ("guess", "IPOPT", "PRONTO")),
    ("1000 QP iterations, 100 stages", dict(qp_iter_max=1000, cond_N=100), ("guess", "IPOPT")),
    ("full condensing, 1000 QP iterations", dict(qp_iter_max=1000, cond_N=500), ("IPOPT",)),
    ("MIRROR", dict(solver_options=dict(regularize_method="MIRROR")), ("guess", "PRONTO")),
    ("CONVEXIFY", dict(solver_options=dict(regularize_method="CONVEXIFY")), ("guess", "PRONTO")),
    ("FIXED_STEP", dict(solver_options=dict(globalization="FIXED_STEP")), ("guess", "IPOPT")),
    ("Levenberg-Marquardt 1e-3", dict(solver_options=dict(levenberg_marquardt=1e-3)), ("guess",)),
)


def run(N=500, runs=RUNS, log=print):
    """The rows: dicts of label, start, status, iterations, cost (J), rel_to_ipopt, terminal error."""
    import pronto_jax as pj

    from . import acados_peer, cases

    mis, prob, g, opts, _, _ = cases.CASES["example1-energy"].problem(N)
    ip = acados_peer.ipopt_terminal_peer(mis, prob).solve(x_guess=np.asarray(g[0]), u_guess=np.asarray(g[1]))
    J_ip = float(ip.cost)
    log(f"IPOPT from the guess: {ip.status}, {ip.iterations} iterations, J = {J_ip:.10f} J")
    sol = pj.solve(prob, g, options=opts)
    starts = {"guess": (np.asarray(g[0]), np.asarray(g[1])), "IPOPT": (np.asarray(ip.x), np.asarray(ip.u)),
              "PRONTO": (np.asarray(sol.x), np.asarray(sol.u))}
    rows = []
    for j, (label, kw, which) in enumerate(runs):
        peer = acados_peer.AcadosPeer(mis, prob, name=f"starts{j}", **kw)
        for s in which:
            r = peer.solve(*starts[s])
            rel = (r["cost"] - J_ip) / J_ip
            term = float(np.max(np.abs(r["x"][-1][peer.terminal_index] - peer.goal_values)))
            rows.append(dict(label=label, start=s, status=r["status"], iterations=r["iterations"], cost=r["cost"],
                             rel_to_ipopt=rel, terminal_error=term, seconds=r["seconds"]))
            log(f"{label:52s} from {s:6s}: {r['status']:15s} {r['iterations']:4d} it, J {r['cost']:.10f}, "
                f"ΔJ/J {rel:+.2e}, terminal {term:.1e}")
    return rows


if __name__ == "__main__":
    run()
