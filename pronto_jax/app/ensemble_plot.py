"""Figures of a robust plan over a forecast ensemble (:mod:`pronto_jax.missions.robust`).

- :func:`fan`: the member flights (thin, one colour per plan) behind each plan's reference,
  the mean-field plan and the robust plan side by side, on the ensemble-mean current, with the
  land, the obstacles (a moving one where it is when the plan passes closest) and the goal's
  tolerance circle.
- :func:`outcome_table`: a table of the member outcomes, the mean-field plan against the robust one.
"""
from __future__ import annotations

import math
import os

import numpy as np

from pronto_jax.missions.plan import POSITION_TOL_M
from pronto_jax.vehicles import medusa


def _axes_scene(ax, result, title):
    import matplotlib.patches as mpatches

    m = result.mission
    field = m.current.field
    if field is not None:
        X, Y = np.meshgrid(field.x, field.y, indexing="ij")
        k = 0
        sp = np.hypot(field.u[:, :, k], field.v[:, :, k])
        ax.pcolormesh(Y, X, np.where(field.land, np.nan, sp), cmap="Blues", shading="auto", alpha=0.45, zorder=0)
        ax.quiver(Y[::2, ::2], X[::2, ::2], field.v[::2, ::2, k], field.u[::2, ::2, k], color="0.45", width=0.002,
                  zorder=1)
        if field.has_land:
            ax.contourf(Y, X, field.land.astype(float), levels=[0.5, 1.5], colors=["#c8b68e"], zorder=2)
            if field.sdf is not None:
                ax.contour(Y, X, field.sdf, levels=[m.land_safety], colors=["#8a7a50"], linestyles="--",
                           linewidths=0.8, zorder=2)
    for o in m.obstacles:
        tt = result.flights["robust"]["t"]
        c = o.position(tt)
        ref = result.reference.x[0] if result.reference.x.ndim == 3 else result.reference.x
        if o.moving:
            ax.plot(c[:, 1], c[:, 0], color="0.3", lw=0.8, ls=":", zorder=3)
            k = int(np.argmin(np.hypot(*(np.interp(tt, result.reference.t, ref[:, 0]) - c[:, 0],
                                          np.interp(tt, result.reference.t, ref[:, 1]) - c[:, 1]))))
            cc = c[k]
        else:
            cc = o.center
        ax.add_patch(mpatches.Circle((cc[1], cc[0]), o.radius, color="0.25", zorder=4))
        ax.add_patch(mpatches.Circle((cc[1], cc[0]), o.clearance_radius, fill=False, ls="--", color="0.25", zorder=4))
    for v in m.vehicles:
        ax.plot(v.start[1], v.start[0], "ko", ms=4, zorder=6)
        ax.add_patch(mpatches.Circle((v.goal[1], v.goal[0]), POSITION_TOL_M, fill=False, color="k", lw=0.8, zorder=6))
        ax.plot(v.goal[1], v.goal[0], "k+", ms=8, zorder=6)
    ax.set_aspect("equal")
    ax.set_xlabel("y east (m)")
    ax.set_ylabel("x north (m)")
    ax.set_title(title, fontsize=9)


def fan(result, *, pad: float = 15.0):
    """The fan of member flights behind each plan (a matplotlib Figure), framed on the flights,
    the start and the goal with ``pad`` m around them."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), sharex=True, sharey=True, layout="constrained")
    V = result.mission.n_vehicles
    for ax, name, plan, color in ((axes[0], "mean_field", result.mean_field, "tab:red"),
                                  (axes[1], "robust", result.reference, "tab:green")):
        outs = result.outcomes[name]
        fails = sum(not o["valid"] for o in outs)
        label = "plan made on the ensemble mean" if name == "mean_field" else f"robust plan ({result.mode})"
        _axes_scene(ax, result, f"{label}: {len(outs) - fails}/{len(outs)} members hold, mean "
                                f"{np.mean([o['energy_wh'] for o in outs]):.3f} Wh")
        fl = result.flights[name]
        for i in range(fl["x"].shape[0]):
            x = fl["x"][i].reshape(-1, V, medusa.N_STATES)
            ok = outs[i]["valid"]
            for j in range(V):
                ax.plot(x[:, j, 1], x[:, j, 0], color=color if ok else "k", lw=0.7 if ok else 1.0,
                        alpha=0.55 if ok else 0.9, ls="-" if ok else "--", zorder=5)
        for j in range(V):
            ax.plot(plan.x[j, :, 1], plan.x[j, :, 0], color=color, lw=2.2, zorder=5.5)
    pts = [result.flights[k]["x"][..., :2].reshape(-1, 2) for k in ("mean_field", "robust")]
    pts = np.concatenate(pts + [np.array([v.start[:2] for v in result.mission.vehicles]),
                                np.array([v.goal[:2] for v in result.mission.vehicles])])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = np.percentile(pts, 0.5, axis=0) - pad, np.percentile(pts, 99.5, axis=0) + pad  # a diverged flight aside
    axes[0].set_xlim(lo[1], hi[1])
    axes[0].set_ylim(lo[0], hi[0])
    axes[0].plot([], [], color="k", ls="--", label="member flight that fails")
    axes[0].plot([], [], color="tab:red", lw=0.7, label="member flight that holds")
    axes[0].plot([], [], color="tab:red", lw=2.2, label="reference")
    axes[0].legend(loc="lower right", fontsize=7)
    return fig


def outcome_table(result):
    """The member outcomes of both plans as a table figure."""
    import matplotlib.pyplot as plt

    rows = []
    for i, (a, b) in enumerate(zip(result.outcomes["mean_field"], result.outcomes["robust"])):
        def cell(o):
            cl = o["min_obstacle_clearance_m"]
            la = o["min_land_clearance_m"]
            return [f"{o['energy_wh']:.3f}", f"{o['terminal_position_error_m']:.2f}",
                    "-" if cl is None else f"{cl:.2f}", "-" if la is None else f"{la:.2f}",
                    "yes" if o["valid"] else "NO"]
        rows.append([str(i)] + cell(a) + cell(b))
    cols = ["member"] + [f"{p}\n{c}" for p in ("mean-field", "robust")
                         for c in ("energy Wh", "goal err m", "vessel m", "land m", "holds")]
    fig, ax = plt.subplots(figsize=(12, 0.35 * len(rows) + 1.2), layout="constrained")
    ax.axis("off")
    tab = ax.table(cellText=rows, colLabels=cols, loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1, 1.3)
    for (r, c), cellobj in tab.get_celld().items():
        if r > 0 and cellobj.get_text().get_text() == "NO":
            cellobj.set_facecolor("#f4c7c3")
    return fig


def save_all(result, out_dir, *, dpi: int = 100) -> list:
    """Write ``fan.png`` and ``members.png`` into ``out_dir``; returns their paths."""
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for stem, fig in (("fan", fan(result)), ("members", outcome_table(result))):
        path = os.path.join(out_dir, f"{stem}.png")
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        paths.append(path)
    return paths
