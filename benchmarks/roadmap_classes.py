"""The multi-start's classes from the roadmap against IPOPT started in every class (issue 33).

Random seeded minimum-energy missions (:func:`random_mission`: a 25-45 m route, 0-6 obstacles of
radius 0.6-1.6 m near it, a uniform or a shear current, three in ten with a second vehicle
crossing the first's route): the multi-start (:func:`pronto_jax.missions.multistart.solve_energy`,
its default ``starts``) against IPOPT (CasADi, :func:`pronto_bench.peers.ipopt_peer`, hard
constraints, the same discrete problem) started from the roadmap's guess of every class the
roadmap lists (:data:`LISTED`, more than the multi-start solves), its best valid plan kept (an
IPOPT solution that ends off the goal or enters a safety circle is none: :func:`ipopt_plan_fault`).
Energies of both recomputed from the propeller speeds (the power polynomials of MedusaParams).

    python -m pronto_bench.roadmap_classes --missions 32 --seed 33 --out bench/roadmap.json

(``PRONTO_JAX_CACHE`` as for any run: the first mission of each shape compiles its programs.)
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

#: Classes of the roadmap IPOPT is started in, per mission (the multi-start solves ``starts``):
#: one vehicle, two vehicles (an IPOPT solve of a fleet takes about ten times as long).
LISTED = (16, 8)
#: The grid of the random missions.
N = 150


def random_mission(seed: int, N: int = N):
    """One random minimum-energy mission (see the module docstring); obstacles whose safety
    circle comes within 3 m of a start or goal are left out."""
    from pronto_jax.missions.spec import Mission, Obstacle, Vehicle
    from pronto_jax.ocean.currents import Current
    rng = np.random.default_rng(seed)
    L = float(rng.uniform(25.0, 45.0))
    k = int(rng.integers(0, 7))
    obstacles = [Obstacle((float(s * L), float(rng.uniform(-3.0, 3.0))), float(rng.uniform(0.6, 1.6)), 0.5)
                 for s in rng.uniform(0.15, 0.85, k)]
    current = Current.shear_tanh(float(rng.uniform(-0.6, 0.6))) if rng.random() < 0.5 else \
        Current.uniform(float(rng.uniform(-0.12, 0.12)), float(rng.uniform(-0.12, 0.12)))
    vehicles = [Vehicle((0.0, 0.0, 0.0), (L, 0.0, 0.0))]
    two = rng.random() < 0.3
    if two:  # a second vehicle crossing the first's route
        a = float(rng.uniform(0.6, 2.5))
        cx = float(rng.uniform(0.35, 0.65)) * L
        h = 0.5 * L * float(rng.uniform(0.7, 1.0))
        vehicles.append(Vehicle((cx - h * math.cos(a), -h * math.sin(a), a), (cx + h * math.cos(a), h * math.sin(a), a)))
    obstacles = [o for o in obstacles
                 if all(math.hypot(o.center[0] - p[0], o.center[1] - p[1]) > o.clearance_radius + 3.0
                        for v in vehicles for p in (v.start, v.goal))]
    speed = float(rng.uniform(0.9, 1.2))
    return Mission(vehicles=tuple(vehicles), objective="energy", T=L / speed, N=N, current=current,
                   obstacles=tuple(obstacles), vehicle_distance=3.0 if two else None, name=f"random{seed}")


def energy_wh(mission, u) -> float:
    """ZOH energy (Wh) of every vehicle's propeller speeds ``u (V, N, 2)`` at the mission's T."""
    total = 0.0
    for v, uv in zip(mission.vehicles, u):
        p = v.params
        P = 0.0
        for j, coeffs in enumerate((p.I_ps_coeffs, p.I_sb_coeffs)):
            i = np.polyval(coeffs, uv[:, j])
            P = P + (p.R_a * i + p.K_e * 2 * np.pi * uv[:, j]) * i
        total += mission.T / uv.shape[0] * float(np.sum(P)) / 3600.0
    return total


def ipopt_plan_fault(mission, x, u) -> str:
    """Why IPOPT's grid solution ``x (N+1, 6V)``, ``u (N, 2V)`` is no valid plan by the tests a
    PRONTO plan passes on its grid (pronto_jax.missions.plan: the goal within POSITION_TOL_M and
    HEADING_TOL_DEG, every safety circle and D_v kept, propeller speeds within their bounds), to
    1 mm; "" when it is one."""
    from pronto_jax.missions import plan
    V = mission.n_vehicles
    X = np.asarray(x).reshape(-1, V, 6)
    U = np.asarray(u).reshape(-1, V, 2)
    for i, v in enumerate(mission.vehicles):
        g = np.asarray(v.goal, float)
        if math.hypot(*(X[-1, i, :2] - g[:2])) > plan.POSITION_TOL_M:
            return f"vehicle {i + 1} ends {math.hypot(*(X[-1, i, :2] - g[:2])):.2f} m from its goal"
        dpsi = abs((X[-1, i, 2] - g[2] + math.pi) % (2 * math.pi) - math.pi)
        if math.degrees(dpsi) > plan.HEADING_TOL_DEG:
            return f"vehicle {i + 1} ends {math.degrees(dpsi):.1f} deg off its goal heading"
        p = v.params
        if U[:, i].min() < float(p.n_min) - 1e-3 or U[:, i].max() > float(p.n_max) + 1e-3:
            return f"vehicle {i + 1}'s propeller speeds outside their bounds"
        for o in mission.obstacles:
            d = np.hypot(X[:, i, 0] - o.center[0], X[:, i, 1] - o.center[1]).min() - o.clearance_radius
            if d < -1e-3:
                return f"vehicle {i + 1} enters a safety circle by {-d:.3f} m"
    if V > 1 and mission.vehicle_distance:
        for i in range(V):
            for j in range(i + 1, V):
                d = np.hypot(*(X[:, i, :2] - X[:, j, :2]).T).min()
                if d < mission.vehicle_distance - 1e-3:
                    return f"vehicles {i + 1}-{j + 1} {d:.2f} m apart"
    return ""


def ipopt_in_classes(mission, classes, faults=None):
    """IPOPT (hard constraints) from the roadmap's guess of each class: ``[(rank, Wh or inf)]``,
    inf where IPOPT failed or its solution is no valid plan (:func:`ipopt_plan_fault`; the reason
    appended to ``faults`` when given)."""
    from pronto_bench import peers
    from pronto_jax.missions import build, roadmap
    prob = build.build_problem(mission)
    peer = peers.ipopt_peer(mission, prob, mode="hard", objective="energy")
    V = mission.n_vehicles
    out = []
    for c in classes:
        gx, gu = (np.asarray(a) for a in roadmap.guess(mission, mission.T, c))
        r = peer.solve(x_guess=gx, u_guess=gu)
        why = ipopt_plan_fault(mission, r.x, r.u) if r.success else f"IPOPT: {r.status}"
        e = energy_wh(mission, np.asarray(r.u).reshape(-1, V, 2).transpose(1, 0, 2)) if not why else math.inf
        if why and faults is not None:
            faults.append(f"rank {c.rank}: {why}")
        out.append((c.rank, e))
    return out


def evaluate(seed: int) -> dict:
    """One mission: the multi-start's plan and IPOPT's best over the listed classes."""
    from pronto_jax.missions import multistart as ms, roadmap
    m = random_mission(seed)
    decs = ms.decisions(m)
    t = time.perf_counter()
    listed = roadmap.classes(m, decs, k=LISTED[m.n_vehicles > 1])
    t_road = time.perf_counter() - t
    t = time.perf_counter()
    res = ms.solve_energy(m)
    t_plan = time.perf_counter() - t
    faults = []
    ip = ipopt_in_classes(m, listed, faults)
    finite = [(e, r) for r, e in ip if math.isfinite(e)]
    best, best_rank = min(finite) if finite else (math.inf, None)
    e = float(res.total_energy_wh) if res.valid else math.inf
    chosen = next((c for c in res.candidates if c.chosen), None)
    return dict(seed=seed, vehicles=m.n_vehicles, obstacles=len(m.obstacles), decisions=len(decs),
                classes=len(listed), roadmap_ms=1e3 * t_road, valid=bool(res.valid), energy_wh=e,
                ipopt_wh=best, ipopt_rank=best_rank, ratio=(e / best if math.isfinite(best) else None),
                chosen_rank=None if chosen is None else chosen.rank, starts=len(res.candidates),
                plan_s=t_plan, feasible=bool(res.valid or finite), ipopt=[[r, e] for r, e in ip],
                ipopt_faults=faults)


def summary(rows) -> dict:
    feas = [r for r in rows if r["feasible"]]
    ratios = [r["ratio"] if r["valid"] and r["ratio"] is not None else math.inf for r in feas]
    return dict(missions=len(rows), feasible=len(feas), within_1pct=sum(x <= 1.01 for x in ratios),
                worst=max(ratios) if ratios else None, median=float(np.median(ratios)) if ratios else None,
                two_vehicles=sum(r["vehicles"] == 2 for r in rows))


def best_rank(row, tol: float = 1e-3):
    """The roadmap rank of the first listed class whose IPOPT energy is within ``tol`` of the best
    (None where IPOPT converged in none)."""
    ok = [r for r, e in row["ipopt"] if math.isfinite(e) and e <= (1 + tol) * row["ipopt_wh"]]
    return min(ok) if ok else None


def markdown(rows) -> str:
    s = summary(rows)
    lines = ["| seed | vehicles | obstacles | decisions | classes listed | roadmap (ms) | plan (Wh) | IPOPT best (Wh) "
             "| best class's rank | plan / IPOPT | chosen rank | plan time (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        f = (lambda v, d: "–" if v is None or not math.isfinite(v) else f"{v:.{d}f}")
        lines.append(f"| {r['seed']} | {r['vehicles']} | {r['obstacles']} | {r['decisions']} | {r['classes']} | "
                     f"{r['roadmap_ms']:.0f} | {f(r['energy_wh'], 4)} | {f(r['ipopt_wh'], 4)} | "
                     f"{best_rank(r) or '–'} | {f(r['ratio'], 5)} | {r['chosen_rank'] or '–'} | {r['plan_s']:.1f} |")
    lines.append("")
    lines.append(f"{s['feasible']} of {s['missions']} missions feasible ({s['two_vehicles']} with two vehicles); "
                 f"within 1 % of IPOPT's best class: {s['within_1pct']} of {s['feasible']}; "
                 f"median ratio {s['median']:.5f}, worst {s['worst']:.5f}.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pronto_bench.roadmap_classes", description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=32)
    ap.add_argument("--seed", type=int, default=33, help="the first seed (then seed+1, ...)")
    ap.add_argument("--out", default=None, help="a JSON file for the rows")
    ap.add_argument("--table", default=None, help="print the table of the rows in this JSON file, solve nothing")
    a = ap.parse_args(argv)
    if a.table:
        with open(a.table) as fh:
            print(markdown(json.load(fh)))
        return 0
    rows = []
    for sd in range(a.seed, a.seed + a.missions):
        rows.append(evaluate(sd))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(rows, fh, indent=1)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
