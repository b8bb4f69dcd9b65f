"""Figures of a mission plan (matplotlib, no pyplot: safe under Agg, in scripts and notebooks).

Every function takes a :class:`pronto_jax.missions.MissionResult` (or, for
:func:`tradeoff`, the dict of :func:`pronto_jax.missions.tradeoff`), draws on
``ax`` when given (else on a new figure) and returns the Figure.

- :func:`mission_map`        paths in the (x across, y up) plane, hulls, obstacles, current; a
                             mission in geographic coordinates (``[geo]``: x north, y east) as a
                             chart, east across and north up
- :func:`propeller_speeds`   n_ps, n_sb (rps) against t, with the limits 1 and 75 rps
- :func:`tradeoff`           minimum energy (Wh) against the final time T (s)
- :func:`vehicle_distances`  distance between every pair of vehicles against t, with D_v
- :func:`formation_error`    followers' distance from their formation places against t
- :func:`animate`            a GIF of the vehicles moving along their paths (with a time-varying
                             current and moving obstacles changing with time)
- :func:`current_map`        a gridded current at one time: speed (cmocean), arrows, land
- :func:`save_all`           the PNGs that apply to a result, written atomically

Artists carry a ``gid`` so that they are easy to find: ``"trajectory"`` (one Line2D per
vehicle, labelled by the vehicle's name), ``"hull"``, ``"obstacle"`` (the body) and
``"safety"`` (the dashed safety circle), ``"current"`` (quiver), ``"limit"`` (limit lines),
``"leg"`` (way-point leg boundaries); for gridded currents ``"speed"`` (the speed colour map),
``"land"`` (land shaded) and ``"obstacle_path"`` (a moving obstacle's path).
"""
from __future__ import annotations

import functools
import os
from typing import Optional

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from pronto_jax.runtime.io import atomic_path
from pronto_jax.vehicles import medusa

#: Hull outline in the body frame (m): a pointed hull 1 m long, 0.3 m wide, bow at +x.
HULL = np.array([[0.5, 0.0], [0.25, 0.15], [-0.5, 0.15], [-0.5, -0.15], [0.25, -0.15]])


# -- helpers -----------------------------------------------------------------------------------
class _NorthUp:
    """An Axes that draws the local frame of a geographic mission (x north, y east: NED) as a
    chart, east across and north up: every drawing call gets its two coordinates swapped (and
    vectors their two components), limits and labels the other axis's.  Drawn directly, x across
    and y up, such a map is the mirror image of the sea (headings turning the wrong way round).
    The artists are the Axes' own (``fig.axes[0]``); anything else is passed through."""

    def __init__(self, ax):
        self._ax = ax

    def __getattr__(self, name):
        return getattr(self._ax, name)

    @property
    def axes(self):
        return self._ax

    def plot(self, x, y, *args, **kw):
        return self._ax.plot(y, x, *args, **kw)

    def scatter(self, x, y, *args, **kw):
        return self._ax.scatter(y, x, *args, **kw)

    def quiver(self, X, Y, U, V, *args, **kw):
        return self._ax.quiver(Y, X, V, U, *args, **kw)

    def pcolormesh(self, X, Y, C, *args, **kw):
        return self._ax.pcolormesh(Y, X, C, *args, **kw)

    def contourf(self, X, Y, Z, *args, **kw):
        return self._ax.contourf(Y, X, Z, *args, **kw)

    def add_patch(self, patch):
        if isinstance(patch, Circle):
            patch.center = tuple(patch.center)[::-1]
        elif isinstance(patch, Polygon):
            patch.set_xy(np.asarray(patch.get_xy())[:, ::-1])
        return self._ax.add_patch(patch)

    def set_xlim(self, *lim):
        return self._ax.set_ylim(*lim)

    def set_ylim(self, *lim):
        return self._ax.set_xlim(*lim)

    def set_xlabel(self, label, **kw):
        return self._ax.set_ylabel("x north (m)" if label == "x (m)" else label, **kw)

    def set_ylabel(self, label, **kw):
        return self._ax.set_xlabel("y east (m)" if label == "y (m)" else label, **kw)


def _view(ax, north_up: bool):
    """``ax`` as drawn in (:class:`_NorthUp` for a geographic frame)."""
    return _NorthUp(ax) if north_up else ax


def _real(ax):
    """The matplotlib Axes behind a :func:`_view`."""
    return ax._ax if isinstance(ax, _NorthUp) else ax


def north_up(mission) -> bool:
    """Whether the maps of ``mission`` are drawn as a chart (east across, north up): its frame is
    geographic (``[geo]``: x north, y east)."""
    return getattr(mission, "geo", None) is not None


def _figure(ax, size=(7.0, 4.5)):
    """(fig, ax): ``ax``'s figure, or a new Agg figure with one axes."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def vehicle_names(mission):
    """The vehicles' display names: their ``name`` or ``vehicle i`` (1-based)."""
    return [v.name or f"vehicle {i + 1}" for i, v in enumerate(mission.vehicles)]


def _color(i):
    return f"C{i % 10}"


def hull_outline(x, y, psi, scale=1.0):
    """The hull polygon ``(5, 2)`` at position (x, y) m, heading ψ rad (bow along (cos ψ, sin ψ))."""
    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s], [s, c]])
    return np.array([x, y]) + (scale * HULL) @ R.T


def _hull_steps(n_points, count):
    return np.unique(np.linspace(0, n_points - 1, count).round().astype(int))


def _leg_ends(result):
    """Times (s) at which way-point legs end, the last excepted."""
    if not getattr(result, "legs", None) or len(result.legs) < 2:
        return []
    return list(np.cumsum([leg.T for leg in result.legs])[:-1])


def _mark_legs(ax, result):
    for k, t in enumerate(_leg_ends(result)):
        ax.axvline(t, color="0.6", lw=0.8, ls=":", gid="leg", label="leg ends" if k == 0 else "_leg")


def _title(result):
    kind = "minimum time" if result.objective == "time" else "minimum energy"
    tail = "" if result.valid else "  (NOT VALID)"
    return (f"{result.mission.name}: {kind}, T = {result.T:.2f} s, "
            f"E = {float(np.sum(result.energy_wh)):.3f} Wh{tail}")


def _current_field(ax, current, bounds, n=(17, 11), t=0.0):
    """Quiver arrows of the current at time ``t`` over ``bounds = (x0, x1, y0, y1)``."""
    if current is None or current.kind == "none":
        return None
    if current.kind == "grid":
        return grid_field(ax, current, bounds, t=t)
    from pronto_jax.ocean.values import current_at

    X, Y = np.meshgrid(np.linspace(bounds[0], bounds[1], n[0]), np.linspace(bounds[2], bounds[3], n[1]))
    v = current_at(current, X.ravel(), Y.ravel(), np.full(X.size, float(t)))
    vx, vy = v[:, 0].reshape(X.shape), v[:, 1].reshape(X.shape)
    if not np.any(np.hypot(vx, vy) > 1e-12):
        return None
    return ax.quiver(X, Y, vx, vy, color="tab:blue", alpha=0.25, width=0.0025, gid="current",
                     label="current", zorder=0)


@functools.lru_cache(maxsize=None)
def _grid_sampler():
    import jax

    from pronto_jax.ocean.fields import grid_current, land_distance

    return jax.jit(lambda X, Y, t, p: (*grid_current(X, Y, t, p), land_distance(X, Y, p)))


def _grid_samples(current, bounds, t, n, *, mask=True):
    """(X, Y, vx, vy, d) of a gridded current on an n = (nx, ny) sample grid at time t: the current
    (NaN on land when ``mask``) and the signed distance to land d (m, < 0 on land; +inf without land)."""
    X, Y = np.meshgrid(np.linspace(bounds[0], bounds[1], n[0]), np.linspace(bounds[2], bounds[3], n[1]))
    p = current.params
    from pronto_jax.ocean.fields import grid_current

    if current.fn is grid_current:  # the splines in numpy on the host: no program to compile
        q = (X.ravel(), Y.ravel())
        uv = p.uv.host(*q, np.full(X.size, float(t)))
        vx, vy = uv[:, 0].reshape(X.shape), uv[:, 1].reshape(X.shape)
        d = np.full(X.shape, np.inf) if p.sdf is None else p.sdf.host(*q).reshape(X.shape)
    else:
        vx, vy, d = _grid_sampler()(X, Y, float(t), p)
    d = np.asarray(d)
    land = d < 0 if mask else np.zeros(d.shape, bool)
    vx, vy = np.where(land, np.nan, np.asarray(vx)), np.where(land, np.nan, np.asarray(vy))
    return X, Y, vx, vy, d


def grid_field(ax, current, bounds, *, t=0.0, n=(120, 80), arrows=(21, 13), vmax=None, colorbar=True):
    """Draw a gridded current at time ``t`` on ``ax``: its speed as a colour map (cmocean's
    ``speed``, ``gid="speed"``), arrows (``gid="current"``) and land shaded (``gid="land"``).
    Returns the artists ``(mesh, quiver, land)`` (for animations)."""
    import cmocean

    # the speed unmasked (land is painted over it: no blank staircase along the coast)
    X, Y, vx, vy, d = _grid_samples(current, bounds, t, n, mask=False)
    speed = np.hypot(vx, vy)
    if vmax is None:
        f = current.field
        vmax = f.speed_range()[1] if f is not None else float(np.nanmax(speed))
    mesh = ax.pcolormesh(X, Y, speed, cmap=cmocean.cm.speed, vmin=0.0, vmax=max(vmax, 1e-6), shading="gouraud",
                         gid="speed", zorder=0, alpha=0.85)
    if colorbar:
        ax.figure.colorbar(mesh, ax=_real(ax), shrink=0.8, pad=0.02, label="current speed (m/s)")
    # the coast is the zero level of the (smooth) signed distance, not the staircase of samples
    lm = ax.contourf(X, Y, np.minimum(d, 1e9), levels=[min(float(d.min()), -1.0) - 1.0, 0.0], colors=["#c8b88a"],
                     zorder=1)
    lm.set_gid("land")
    ax.plot([], [], color="#c8b88a", lw=6, label="land", gid="land")
    Xa, Ya, ua, va, _ = _grid_samples(current, bounds, t, arrows)
    q = ax.quiver(Xa, Ya, ua, va, color="0.15", alpha=0.6, width=0.0025, gid="current", label="current",
                  zorder=1.5)
    return mesh, q, lm


def current_map(current, ax=None, *, t=0.0, bounds=None, title=None):
    """A gridded current (a ``Current`` of kind "grid") at time ``t`` s on its whole grid (or
    ``bounds = (x0, x1, y0, y1)``): speed, arrows and land, x across, y up; a geographic grid
    (latitude and longitude) as a chart, east across and north up."""
    if current.kind != "grid":
        raise ValueError(f"current: current_map draws gridded currents, got kind {current.kind!r}")
    f = current.field
    bounds = f.bounds if bounds is None else bounds
    chart = f is not None and f.lat is not None  # a geographic grid: x north, y east
    aspect = (bounds[3] - bounds[2]) / (bounds[1] - bounds[0])
    fig, ax = _figure(ax, (7.5, float(np.clip(6.0 * (1.0 / aspect if chart else aspect), 2.5, 7.0)) + 0.8))
    ax = _view(ax, chart)
    grid_field(ax, current, bounds, t=t)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(bounds[0], bounds[1])
    ax.set_ylim(bounds[2], bounds[3])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    name = os.path.basename(f.source) if f is not None else "current"
    ax.set_title(title or f"{name} at t = {t:g} s", fontsize=10)
    return fig


def _bounds(result, pad=3.0, min_aspect=0.35, chart=False):
    pts = [result.x[:, :, :2].reshape(-1, 2)]
    for v in result.mission.vehicles:
        pts.append(np.array([v.start[:2], v.goal[:2]]))
    for o in result.mission.obstacles:
        r = o.clearance_radius
        pts.append(np.array(o.center) + np.array([[-r, -r], [r, r]]))
    for w in result.mission.waypoints:
        pts.append(np.array([w.position]))
    comm = getattr(result.mission, "communication", None)
    for vs in comm.vessels if comm is not None else ():  # a support vessel's track over the mission
        pts.append(vs.position(np.linspace(0.0, float(result.T), 80)))
    p = np.concatenate(pts)
    lo, hi = p.min(axis=0) - pad, p.max(axis=0) + pad
    a, b = (1, 0) if chart else (0, 1)  # across, up as drawn (a chart draws y across)
    w, h = hi[a] - lo[a], hi[b] - lo[b]
    if h < min_aspect * w:  # a thin strip: show more of the water (and the current) around it
        mid = 0.5 * (lo[b] + hi[b])
        lo[b], hi[b] = mid - 0.5 * min_aspect * w, mid + 0.5 * min_aspect * w
    elif w < TALL * h:  # a tall one too (a route to the north on a chart): not a sliver beside its legend
        mid = 0.5 * (lo[a] + hi[a])
        lo[a], hi[a] = mid - 0.5 * TALL * h, mid + 0.5 * TALL * h
    return lo[0], hi[0], lo[1], hi[1]


#: A map is at least this wide for its height (:func:`_bounds`).
TALL = 0.6


# -- figures -----------------------------------------------------------------------------------
def mission_map(result, ax=None, *, hulls: int = 9, hull_scale: float = 1.0, current: bool = True,
                legend: bool = True, title: Optional[str] = None, trajectory_alpha: float = 1.0,
                candidates: bool = True):
    """The plan in the horizontal plane: x across, y up (m), equal aspect.

    One Line2D per vehicle (``gid="trajectory"``, labelled by its name), start (○) and
    goal (★) markers, ``hulls`` hull outlines per vehicle at equal time intervals
    (start and end included) showing the heading, way-points (◇), every obstacle as a
    filled Circle (the body, ``gid="obstacle"``) and a dashed Circle (radius + safety,
    ``gid="safety"``), and the current at t = 0 as quiver arrows in the background.
    With ``candidates``, the other plans of a multi-start (``result.candidates``) are
    drawn faint behind the chosen one (``gid="candidate"``, one line per vehicle), and the
    roadmap's path of each class a start came from fainter still, dashed (``gid="roadmap"``).
    """
    m = result.mission
    names = vehicle_names(m)
    chart = north_up(m)
    bounds = _bounds(result, chart=chart)
    aspect = (bounds[3] - bounds[2]) / (bounds[1] - bounds[0])
    if chart:  # drawn across is y
        aspect = 1.0 / aspect
    own = ax is None
    w = 6.2  # axes size (in) at equal aspect; the figure adds room for the labels and the legend
    h = float(np.clip(w * aspect, 2.0, 6.2))
    w = h / aspect
    fig, ax = _figure(ax, (w + 2.1, h + 0.9))
    ax = _view(ax, chart)
    if current:
        _current_field(ax, m.current, bounds)
    for j, o in enumerate(m.obstacles):
        if o.moving:  # its path over the mission, and where it is at t = 0
            tt = np.linspace(0.0, float(result.T), 60)
            path = o.position(tt)
            ax.plot(path[:, 0], path[:, 1], color="0.35", ls=":", lw=1.0, gid="obstacle_path",
                    label="obstacle path" if j == 0 else "_obstacle_path", zorder=2)
        ax.add_patch(Circle(o.center, o.radius, facecolor="0.45", edgecolor="0.2", gid="obstacle",
                            label="obstacle" if j == 0 else "_obstacle", zorder=2))
        ax.add_patch(Circle(o.center, o.clearance_radius, fill=False, edgecolor="tab:red", ls="--", lw=1.0,
                            gid="safety", label="safety distance" if j == 0 else "_safety", zorder=2))
    if m.waypoints:
        wp = np.array([way.position for way in m.waypoints])
        ax.scatter(wp[:, 0], wp[:, 1], marker="D", s=40, facecolor="none", edgecolor="k", zorder=6,
                   label="way-points", gid="waypoint")
        if m.waypoint_mode == "route":  # the radius each is passed within
            for j, way in enumerate(m.waypoints):
                ax.add_patch(Circle(way.position, way.radius, fill=False, edgecolor="k", ls=":", lw=0.8,
                                    gid="waypoint_radius", label="_waypoint_radius", zorder=6))
    N1 = result.x.shape[1]
    if candidates:
        drawn = False
        for c in getattr(result, "candidates", None) or []:  # the roadmap's classes, fainter still
            for path in getattr(c, "road", None) or ():
                ax.plot(path[:, 0], path[:, 1], color="0.45", lw=0.7, alpha=0.3, ls="--", gid="roadmap",
                        zorder=2.2, label="roadmap's classes" if not drawn else "_roadmap")
                drawn = True
        drawn = False
        for c in getattr(result, "candidates", None) or []:
            if c.chosen or c.x is None:
                continue
            for i in range(m.n_vehicles):
                ax.plot(c.x[i][:, medusa.IX], c.x[i][:, medusa.IY], color=_color(i), lw=0.8, alpha=0.3, ls="-",
                        gid="candidate", zorder=2.5, label="other starts" if not drawn else "_candidate")
                drawn = True
    for i, name in enumerate(names):
        xi = result.x[i]
        col = _color(i)
        ax.plot(xi[:, medusa.IX], xi[:, medusa.IY], color=col, lw=1.6, label=name, gid="trajectory",
                alpha=trajectory_alpha, zorder=3)
        ax.scatter([m.vehicles[i].start[0]], [m.vehicles[i].start[1]], marker="o", s=36, facecolor="white",
                   edgecolor=col, linewidth=1.5, zorder=5, gid="start", label="start" if i == 0 else "_start")
        g = m.vehicles[i].goal if not m.waypoints else xi[-1, :3]
        ax.scatter([g[0]], [g[1]], marker="*", s=110, color=col, edgecolor="k", linewidth=0.5, zorder=5,
                   gid="goal", label="goal" if i == 0 else "_goal")
        if hulls > 0:
            for k in _hull_steps(N1, hulls):
                ax.add_patch(Polygon(hull_outline(xi[k, medusa.IX], xi[k, medusa.IY], xi[k, medusa.IPSI],
                                                  hull_scale), closed=True, facecolor=col, edgecolor="k",
                                     lw=0.6, alpha=0.9, gid="hull", zorder=4))
    if m.communication is not None:
        _draw_links(ax, result, hulls)
    if m.formation is not None and hulls > 0:  # the formation's shape at the hull times
        lead = m.formation.leader
        for k in _hull_steps(N1, hulls):
            for i in range(m.n_vehicles):
                if i != lead:
                    ax.plot(result.x[[lead, i], k, medusa.IX], result.x[[lead, i], k, medusa.IY], color="0.5",
                            lw=0.7, ls=":", gid="formation_link", label="_formation", zorder=2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(bounds[0], bounds[1])
    ax.set_ylim(bounds[2], bounds[3])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(_title(result) if title is None else title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax = _real(ax)
    if legend:
        handles, labels = ax.get_legend_handles_labels()
        order = sorted(range(len(labels)), key=lambda k: labels[k] not in names)  # vehicles first
        handles, labels = [handles[k] for k in order], [labels[k] for k in order]
        if own:  # beside the map, where it hides nothing
            ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
        else:
            ax.legend(handles, labels, loc="best", fontsize=8, framealpha=0.8)
    return fig


def propeller_speeds(result, ax=None):
    """Port and starboard propeller speeds (rps) against t (s), held on each interval,
    with horizontal limit lines (``gid="limit"``) at n_min and n_max (1 and 75 rps).

    On a new figure each vehicle gets its own axes (stacked, sharing t); on ``ax``
    every vehicle is drawn on that one axes."""
    m = result.mission
    V = m.n_vehicles
    if ax is None:
        fig = Figure(figsize=(7.0, 4.5 if V == 1 else 1.0 + 2.2 * V), layout="constrained")
        FigureCanvasAgg(fig)
        axes = list(np.atleast_1d(fig.subplots(V, 1, sharex=True, squeeze=False)[:, 0]))
    else:
        fig, axes = ax.figure, [ax] * V
    t = np.asarray(result.t)
    names = vehicle_names(m)
    for i, name in enumerate(names):
        a = axes[i]
        u = np.asarray(result.u[i])
        ue = np.concatenate([u, u[-1:]], axis=0)
        a.step(t, ue[:, medusa.INPS], where="post", color=_color(i), lw=1.2, label=f"{name} n_ps (port)",
               gid="propeller")
        a.step(t, ue[:, medusa.INSB], where="post", color=_color(i), lw=1.2, ls="--",
               label=f"{name} n_sb (starboard)", gid="propeller")
    for a in dict.fromkeys(axes):  # each distinct axes once
        limits = sorted({float(np.asarray(getattr(v.params, k))) for v in m.vehicles for k in ("n_min", "n_max")})
        for k, n in enumerate(limits):
            a.axhline(n, color="tab:red", lw=1.0, ls=":", gid="limit", label="limits" if k == 0 else "_limit")
        _mark_legs(a, result)
        a.set_ylabel("propeller speed (rps)")
        a.set_xlim(t[0], t[-1])
        a.grid(True, lw=0.3, alpha=0.5)
        a.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"{m.name}: propeller speeds", fontsize=10)
    return fig


def tradeoff(data: dict, ax=None, *, minimum_time: Optional[float] = None, title: str = "energy-time trade-off"):
    """Minimum energy (Wh) against the final time T (s), from :func:`pronto_jax.missions.tradeoff`'s
    dict (``T``, ``energy_wh``, ``valid``); valid plans ●, invalid ones ×."""
    fig, ax = _figure(ax)
    T = np.asarray(data["T"], dtype=float)
    E = np.asarray(data["energy_wh"], dtype=float)
    valid = np.asarray(data.get("valid", np.ones_like(T, dtype=bool)), dtype=bool)
    order = np.argsort(T)
    ax.plot(T[order], E[order], color="C0", lw=1.2, gid="tradeoff", label="minimum energy")
    if valid.any():
        ax.plot(T[valid], E[valid], "o", color="C0", label="valid plan", gid="valid")
    if (~valid).any():
        ax.plot(T[~valid], E[~valid], "x", color="tab:red", ms=8, label="not valid", gid="invalid")
    if minimum_time is not None:
        ax.axvline(minimum_time, color="0.4", ls="--", lw=1.0, gid="limit", label=f"minimum time {minimum_time:.2f} s")
    ax.set_xlabel("final time T (s)")
    ax.set_ylabel("energy (Wh)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    return fig


def pairwise_distances(result):
    """``(pairs, d)``: the index pairs (i, j), i < j, and their distances ``d (P, N+1)`` in m."""
    V = result.x.shape[0]
    P = [(i, j) for i in range(V) for j in range(i + 1, V)]
    p = np.asarray(result.x[:, :, :2])
    d = np.array([np.linalg.norm(p[i] - p[j], axis=1) for i, j in P]).reshape(len(P), -1)
    return P, d


def vehicle_distances(result, ax=None):
    """Distance (m) between every pair of vehicles against t (s), with the minimum safety
    distance D_v as a horizontal line (``gid="limit"``).  Needs two vehicles or more."""
    m = result.mission
    if m.n_vehicles < 2:
        raise ValueError("vehicle_distances: the mission has one vehicle; distances need two or more")
    fig, ax = _figure(ax)
    names = vehicle_names(m)
    P, d = pairwise_distances(result)
    for k, (i, j) in enumerate(P):
        ax.plot(result.t, d[k], color=_color(k), lw=1.4, label=f"{names[i]} – {names[j]}", gid="distance")
    if m.vehicle_distance is not None:
        ax.axhline(m.vehicle_distance, color="tab:red", ls="--", lw=1.0, gid="limit",
                   label=f"safety distance D_v = {m.vehicle_distance:g} m")
    _mark_legs(ax, result)
    ax.set_ylim(bottom=0.0)
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title(f"{m.name}: distances between vehicles", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    return fig


def formation_errors(result):
    """``(followers, e)``: follower indices and their distance ``e (F, N+1)`` (m) from their
    formation places ``p_w,i`` (thesis eq. 37, :func:`pronto_jax.missions.spec.formation_places`)."""
    from pronto_jax.missions.spec import formation_places

    f = result.mission.formation
    if f is None:
        raise ValueError("formation_error: the mission has no formation")
    targets = formation_places(result.x[f.leader, :, :3], f.offsets)  # (N+1, V, 2)
    followers = [i for i in range(result.mission.n_vehicles) if i != f.leader]
    e = np.array([np.linalg.norm(result.x[i, :, :2] - targets[:, i], axis=1) for i in followers])
    return followers, e


def formation_error(result, ax=None):
    """Each follower's distance (m) from its formation place against t (s), with the formation's
    tolerance (a dashed line, ``gid="limit"``)."""
    followers, e = formation_errors(result)
    fig, ax = _figure(ax)
    names = vehicle_names(result.mission)
    for k, i in enumerate(followers):
        ax.plot(result.t, e[k], color=_color(i), lw=1.4, label=names[i], gid="formation")
    tol = result.mission.formation.tolerance
    ax.axhline(tol, color="tab:red", ls="--", lw=1.0, gid="limit", label=f"tolerance {tol:g} m")
    _mark_legs(ax, result)
    ax.set_ylim(bottom=0.0)
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance from formation place (m)")
    ax.set_title(f"{result.mission.name}: formation error", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    return fig


# -- files -------------------------------------------------------------------------------------
def save_figure(fig, path, dpi: int = 100):
    """Write ``fig`` as a PNG to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return os.fspath(path)


def _link_rows(result):
    from pronto_jax.missions import build

    return build.mission_links(result.mission)


def _draw_links(ax, result, hulls):
    """A mission's communication on the map: each support vessel's track (dash-dot, its position at
    the hull times as squares) and the links that must hold, drawn at the hull times inside their
    windows (thin green lines, ``gid="link"``)."""
    m = result.mission
    comm = m.communication
    tt = np.linspace(0.0, float(result.T), 80)
    for k, vs in enumerate(comm.vessels):
        path = vs.position(tt)
        ax.plot(path[:, 0], path[:, 1], color="navy", ls="-.", lw=1.0, gid="vessel_track", zorder=2,
                label=(vs.name or "support vessel") if k == 0 else "_vessel_track")
    steps = _hull_steps(result.x.shape[1], max(hulls, 2))
    drawn = False
    for k in steps:
        t = float(result.t[k])
        for vs in comm.vessels:
            p = vs.position(t)
            ax.scatter([p[0]], [p[1]], marker="s", s=28, color="navy", zorder=4, gid="vessel")
        for ln in _link_rows(result):
            if not ln.t0 <= t <= ln.t1:
                continue
            a = result.x[ln.a, k, :2]
            b = result.x[ln.b, k, :2] if ln.b is not None else comm.vessels[ln.vessel].position(t)
            ax.plot([a[0], b[0]], [a[1], b[1]], color="tab:green", lw=0.8, alpha=0.8, gid="link", zorder=2.6,
                    label=f"links ({comm.range_m:g} m)" if not drawn else "_link")
            drawn = True


def link_ranges(result, ax=None):
    """Each communication link's length (m) against t (s), the range as a dashed line
    (``gid="limit"``) and the window the links must hold in shaded."""
    m = result.mission
    comm = m.communication
    if comm is None:
        raise ValueError("link_ranges: the mission has no communication")
    fig, ax = _figure(ax)
    rows = _link_rows(result)
    for r, ln in enumerate(rows):
        other = result.x[ln.b, :, :2] if ln.b is not None else comm.vessels[ln.vessel].position(result.t)
        d = np.linalg.norm(result.x[ln.a, :, :2] - other, axis=-1)
        ax.plot(result.t, d, color=_color(r), lw=1.4, label=ln.words(m), gid="link_length")
    ax.axhline(comm.range_m, color="tab:red", ls="--", lw=1.0, gid="limit", label=f"range {comm.range_m:g} m")
    if comm.during is not None:
        ax.axvspan(comm.during[0], comm.during[1], color="tab:green", alpha=0.08, gid="window",
                   label="links must hold")
    ax.set_ylim(bottom=0.0)
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("link length (m)")
    ax.set_title(f"{m.name}: communication links ({comm.graph})", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    return fig


def figures(result) -> dict:
    """The figures that apply to ``result``: ``{file stem: Figure}``."""
    figs = {"map": mission_map(result), "propeller_speeds": propeller_speeds(result)}
    if result.mission.n_vehicles > 1:
        figs["vehicle_distances"] = vehicle_distances(result)
    if result.mission.formation is not None:
        figs["formation_error"] = formation_error(result)
    if getattr(result.mission, "communication", None) is not None:
        figs["link_ranges"] = link_ranges(result)
    return figs


def save_all(result, out_dir, *, dpi: int = 100) -> list:
    """Write the PNGs that apply to ``result`` into ``out_dir`` (created if needed):
    ``map.png``, ``propeller_speeds.png``, and ``vehicle_distances.png`` (two vehicles or
    more), ``formation_error.png`` (a formation).  Returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    return [save_figure(fig, os.path.join(out_dir, f"{stem}.png"), dpi=dpi) for stem, fig in figures(result).items()]


def animate(result, path, fps: int = 10, *, frames: int = 60, dpi: int = 80, hull_scale: float = 2.0):
    """Write a GIF of the vehicles moving along their plans (matplotlib's PillowWriter).

    ``frames`` (≤ 60 keeps the file small) equally spaced grid times; hulls drawn
    ``hull_scale`` × life size so they show at the map's scale.  Returns ``path``.
    """
    from matplotlib.animation import PillowWriter

    fig = mission_map(result, hulls=0, trajectory_alpha=0.25, legend=False)
    ax = fig.axes[0]
    m = result.mission
    chart = north_up(m)
    sw = (lambda p: tuple(p)[::-1]) if chart else tuple  # the local frame's point as drawn
    movers = [(o, [p for p in ax.patches if getattr(p, "get_gid", lambda: None)() in ("obstacle", "safety")
                   and tuple(np.round(p.center, 12)) == tuple(np.round(sw(o.center), 12))]) for o in m.obstacles if o.moving]
    field_art = None
    if m.current.kind == "grid" and m.current.field is not None and not m.current.field.steady:
        field_art = [a for a in ax.collections if a.get_gid() in ("speed", "current")]
        lim = (*ax.get_xlim(), *ax.get_ylim())
        bounds = (*lim[2:], *lim[:2]) if chart else lim
    V, N1 = result.x.shape[0], result.x.shape[1]
    idx = np.unique(np.linspace(0, N1 - 1, max(2, int(frames))).round().astype(int))
    trails = [ax.plot([], [], color=_color(i), lw=2.0, gid="trail")[0] for i in range(V)]
    boats = [ax.add_patch(Polygon(HULL, closed=True, facecolor=_color(i), edgecolor="k", lw=0.6, zorder=6))
             for i in range(V)]
    clock = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=9, va="top")
    fig.set_dpi(dpi)
    fig.canvas.draw()
    fig.set_layout_engine("none")  # lay out once, not on every frame

    def draw(k):
        for i in range(V):
            xi = result.x[i]
            path = (xi[:k + 1, medusa.IX], xi[:k + 1, medusa.IY])
            trails[i].set_data(*(path[::-1] if chart else path))
            hull = hull_outline(xi[k, medusa.IX], xi[k, medusa.IY], xi[k, medusa.IPSI], hull_scale)
            boats[i].set_xy(hull[:, ::-1] if chart else hull)
        clock.set_text(f"t = {result.t[k]:5.1f} s")
        for o, patches in movers:
            for patch in patches:
                patch.center = sw(o.position(float(result.t[k])))
        if field_art:
            _, _, vx, vy, _ = _grid_samples(m.current, bounds, float(result.t[k]), (120, 80), mask=False)
            _, _, ua, va, _ = _grid_samples(m.current, bounds, float(result.t[k]), (21, 13))
            for a in field_art:
                if a.get_gid() == "speed":
                    a.set_array(np.hypot(vx, vy))
                else:
                    a.set_UVC(ua, va)

    writer = PillowWriter(fps=fps)
    with atomic_path(path, suffix=".gif") as tmp:
        with writer.saving(fig, tmp, dpi):  # one draw per frame (FuncAnimation would draw three)
            for k in idx:
                draw(int(k))
                writer.grab_frame()
    return os.fspath(path)


# -- re-planning (pronto_jax.app.replan) -----------------------------------------------------------
def replan_paths(result, ax=None, *, replans: bool = True, open_loop: bool = True, title: Optional[str] = None):
    """A :class:`pronto_jax.app.replan.ReplanResult` in the horizontal plane (x across, y up, m).

    Per vehicle: the first plan (dashed, ``gid="first_plan"``), every later plan (thin and
    faint, ``gid="replan"``), the executed path in the truth (solid, ``gid="executed"``) and
    the first plan flown without re-planning (dotted, ``gid="open_loop"``); start (○) and
    goal (★).  The truth's obstacles (``gid="obstacle"``, dashed safety circle
    ``gid="safety"``); one that appears later is hatched and labelled with its time.
    """
    m = result.truth
    names = vehicle_names(result.mission)
    ex, ol = result.executed, result.open_loop
    pts = [ex.x[:, :, :2].reshape(-1, 2), ol.x[:, :, :2].reshape(-1, 2)]
    pts += [p.x[:, :, :2].reshape(-1, 2) for p in result.plans]
    for o in m.obstacles:
        r = o.clearance_radius
        pts.append(np.array(o.center) + np.array([[-r, -r], [r, r]]))
    p = np.concatenate(pts)
    lo, hi = p.min(axis=0) - 2.0, p.max(axis=0) + 2.0
    aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])
    w = 6.2
    h = float(np.clip(w * aspect, 2.2, 6.2))
    own = ax is None
    fig, ax = _figure(ax, (h / aspect + 2.3, h + 0.9))
    for j, o in enumerate(m.obstacles):
        late = o.appear_at is not None and o.appear_at > 0
        label = f"obstacle (appears at t = {o.appear_at:g} s)" if late else "obstacle"
        ax.add_patch(Circle(o.center, o.radius, facecolor="0.75" if late else "0.45", edgecolor="0.2",
                            hatch="//" if late else None, gid="obstacle", label=label, zorder=2))
        ax.add_patch(Circle(o.center, o.clearance_radius, fill=False, edgecolor="tab:red", ls="--", lw=1.0,
                            gid="safety", label="safety distance" if j == 0 else "_safety", zorder=2))
    for i, name in enumerate(names):
        col = _color(i)
        first = result.plans[0].x[i]
        ax.plot(first[:, medusa.IX], first[:, medusa.IY], color=col, ls="--", lw=1.1, alpha=0.9,
                gid="first_plan", label="first plan" if i == 0 else "_first_plan", zorder=3)
        if replans:
            for k, pl in enumerate(result.plans[1:]):
                ax.plot(pl.x[i, :, medusa.IX], pl.x[i, :, medusa.IY], color=col, lw=0.5, alpha=0.25,
                        gid="replan", label="re-plans" if i == 0 and k == 0 else "_replan", zorder=3)
        if open_loop:
            ax.plot(ol.x[i, :, medusa.IX], ol.x[i, :, medusa.IY], color=col, ls=":", lw=1.4,
                    gid="open_loop", label="first plan flown, no re-planning" if i == 0 else "_open_loop", zorder=3)
        ax.plot(ex.x[i, :, medusa.IX], ex.x[i, :, medusa.IY], color=col, lw=1.8, gid="executed",
                label=f"{name}: executed", zorder=4)
        v = m.vehicles[i]
        ax.scatter([v.start[0]], [v.start[1]], marker="o", s=36, facecolor="white", edgecolor=col, linewidth=1.5,
                   zorder=5, gid="start", label="start" if i == 0 else "_start")
        ax.scatter([v.goal[0]], [v.goal[1]], marker="*", s=110, color=col, edgecolor="k", linewidth=0.5, zorder=5,
                   gid="goal", label="goal" if i == 0 else "_goal")
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    s = result.summary()
    ax.set_title(title if title is not None else
                 f"{result.mission.name} in {result.truth.name}: {s['replans']} re-plans, terminal error "
                 f"{s['terminal_position_error_m']:.2f} m (no re-planning: {s['open_loop_terminal_position_error_m']:.2f} m)",
                 fontsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
    if own:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    else:
        ax.legend(loc="best", fontsize=8, framealpha=0.8)
    return fig


def replan_times(result, ax=None, *, budget_hz: float = 20.0, title: Optional[str] = None):
    """Wall time (filled, ``gid="wall"``) and process CPU time (hollow, ``gid="cpu"``) of every
    re-plan (ms) against the mission time it was made at (s), a fresh solve after an obstacle
    appeared marked ◆; the median wall time (``gid="median"``) and the ``budget_hz`` line
    (``gid="budget"``, 1000 / budget_hz ms)."""
    fig, ax = _figure(ax, (7.0, 3.8))
    re = result.plans[1:]
    if re:
        t = np.array([p.t0 for p in re])
        wall = 1e3 * np.array([p.seconds for p in re])
        cpu = 1e3 * np.array([p.cpu_seconds for p in re])
        fresh = np.array([p.kind == "fresh" for p in re])
        ax.scatter(t[~fresh], wall[~fresh], s=14, color="C0", gid="wall", label="wall time", zorder=3)
        ax.scatter(t[~fresh], cpu[~fresh], s=14, facecolor="none", edgecolor="C1", gid="cpu",
                   label="CPU time (process)", zorder=3)
        if np.any(fresh):
            ax.scatter(t[fresh], wall[fresh], s=40, marker="D", color="C3", gid="wall",
                       label="fresh solve (obstacle appeared)", zorder=4)
        med = float(np.median(wall))
        ax.axhline(med, color="C0", lw=1.0, ls="--", gid="median",
                   label=f"median {med:.1f} ms ({1e3 / med:.0f} re-plans/s)")
        ax.set_ylim(0.0, max(wall.max(), cpu.max(), 1e3 / budget_hz) * 1.15)
    ax.axhline(1e3 / budget_hz, color="tab:red", lw=1.0, gid="budget", label=f"{budget_hz:g} re-plans/s")
    ax.set_xlabel("mission time of the re-plan (s)")
    ax.set_ylabel("re-plan time (ms)")
    how = ("one real-time iteration each" if getattr(result.settings, "rti", False)
           else f"at most {result.settings.max_iter} Newton iterations")
    ax.set_title(title if title is not None else
                 f"re-plan solve times: horizon {result.settings.horizon} steps, {how}", fontsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    return fig


def replan_compare(results: dict, *, title: Optional[str] = None):
    """Re-planned flights side by side: ``results`` maps a label (``"PRONTO RTI"``,
    ``"PRONTO re-plan"``, ...) to a :class:`pronto_jax.app.replan.ReplanResult` of the same
    mission and truth.  Top row: each flight's :func:`replan_paths` (one axes per label, the same
    limits); bottom: the wall time of every re-plan (ms, log scale) against the mission time,
    one colour per label (``gid="times"``), its median dashed (``gid="median"``); a fresh solve
    (an obstacle appeared) marked ◆."""
    labels = list(results)
    if not labels:
        raise ValueError("results: expected at least one labelled ReplanResult")
    k = len(labels)
    fig = Figure(figsize=(5.2 * k, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, k, height_ratios=(1.25, 1.0))
    tops = [fig.add_subplot(grid[0, j]) for j in range(k)]
    for ax, lab in zip(tops, labels):
        r = results[lab]
        s = r.summary()
        replan_paths(r, ax=ax, title=f"{lab}: {s['replans']} re-plans, {s['terminal_position_error_m']:.2f} m off, "
                                     f"{s['energy_wh']:.3f} Wh")
    lims = np.array([[*ax.get_xlim(), *ax.get_ylim()] for ax in tops])
    handles, names = tops[0].get_legend_handles_labels()
    for ax in tops:
        ax.set_xlim(lims[:, 0].min(), lims[:, 1].max())
        ax.set_ylim(lims[:, 2].min(), lims[:, 3].max())
        if ax.get_legend() is not None:
            ax.get_legend().remove()
    fig.legend(handles, names, loc="outside lower center", ncol=min(len(names), 5), fontsize=8)
    ax = fig.add_subplot(grid[1, :])
    for j, lab in enumerate(labels):
        re = results[lab].plans[1:]
        if not re:
            continue
        t = np.array([p.t0 for p in re])
        wall = 1e3 * np.array([p.seconds for p in re])
        fresh = np.array([p.kind == "fresh" for p in re])
        col = _color(j)
        ax.scatter(t[~fresh], wall[~fresh], s=14, color=col, gid="times", label=lab, zorder=3)
        if np.any(fresh):
            ax.scatter(t[fresh], wall[fresh], s=40, marker="D", color=col, edgecolor="k", gid="times",
                       label=f"{lab}: fresh solve (obstacle appeared)", zorder=4)
        med = float(np.median(wall[~fresh])) if np.any(~fresh) else float(np.median(wall))
        ax.axhline(med, color=col, lw=1.0, ls="--", gid="median", label=f"{lab}: median {med:.2f} ms")
    ax.set_yscale("log")
    ax.set_xlabel("mission time of the re-plan (s)")
    ax.set_ylabel("re-plan time, wall (ms)")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)
    if title is not None:
        fig.suptitle(title, fontsize=10)
    return fig
