"""``pronto-jax``: plan Medusa missions from a shell.

    pronto-jax examples                                   the reference scenarios
    pronto-jax solve example1 --objective energy --T 33   solve, write CSV/NPZ/JSON/PNGs
    pronto-jax solve my_mission.toml --out out/mine      a mission file (docs/mission-files.md)
    pronto-jax sweep example1 --T-range 22 44 --count 8   the energy-time trade-off
    pronto-jax warmup --vehicles 1 2 --obstacles 0 4      compile common programs ahead of time
    pronto-jax make-ocean double-gyre --out gyre.nc      a synthetic CF NetCDF current file
    pronto-jax replan example2 --truth missions/example2_truth.toml   re-plan while flying a truth
    pronto-jax export out/ocean_gyre --to ros2-bag        a plan as a ROS 2 bag, MAVLink mission, QGC plan, GPX

Exit codes: 0 a valid plan, 1 solved but not valid, 2 bad input, 130 interrupted.
Every output file is written to a temporary name in its folder and then renamed,
so an interrupted run leaves no half-written files.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import os
import signal
import sys
import threading
import time

from pronto_jax.runtime import setup
from pronto_jax.runtime.io import atomic_path, write_json, write_text

PROG = "pronto-jax"
#: ``pronto-jax export --to`` and ``solve --export`` (:data:`pronto_jax.missions.export.FORMATS`, not imported here)
EXPORT_FORMATS = ("ros2-bag", "mavlink", "qgc-plan", "gpx")


class UsageError(ValueError):
    """Bad input found by the command line itself (exit code 2)."""


# -- output ------------------------------------------------------------------------------------
#: Set by the SIGINT handler of :func:`main`.  A KeyboardInterrupt raised while the interpreter
#: runs a garbage-collector callback (JAX registers some) is printed as "Exception ignored" and
#: lost; the flag keeps the Ctrl-C, and the next progress message (:class:`Reporter`) raises it again.
_INTERRUPTED = threading.Event()


def _on_sigint(signum, frame):
    _INTERRUPTED.set()
    raise KeyboardInterrupt


def check_interrupted():
    """Raise KeyboardInterrupt if a Ctrl-C came and was swallowed where it was first raised."""
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt


class Reporter:
    """Progress messages on stdout, unless quiet; warnings on stderr always.  Each message is
    also a point where a swallowed Ctrl-C is raised again (:func:`check_interrupted`)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def __call__(self, *args, **kw):
        check_interrupted()
        if not self.quiet:
            print(*args, **kw, flush=True)

    @staticmethod
    def warn(msg):
        print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def _unit_tag(unit):
    return unit.replace("/", "p")


def trajectory_columns(mission):
    """CSV column names: ``t_s``, then per vehicle ``v{i}_{state}_{unit}``, ``v{i}_{input}_{unit}``."""
    from pronto_jax.vehicles import medusa

    cols = ["t_s"]
    for i in range(mission.n_vehicles):
        cols += [f"v{i + 1}_{n}_{_unit_tag(u)}" for n, u in zip(medusa.STATE, medusa.STATE_UNITS)]
        cols += [f"v{i + 1}_{n}_{_unit_tag(u)}" for n, u in zip(medusa.INPUT, medusa.INPUT_UNITS)]
    if _has_origin(mission):  # geographic missions: every vehicle's latitude and longitude too
        for i in range(mission.n_vehicles):
            cols += [f"v{i + 1}_lat_deg", f"v{i + 1}_lon_deg"]
    return cols


def _has_origin(mission):
    geo = getattr(mission, "geo", None)
    return geo is not None and geo.origin is not None


def trajectory_table(result):
    """``(N+1, 1 + V·8)`` array matching :func:`trajectory_columns`; the inputs are held on
    ``[t_k, t_{k+1})``, so the last row repeats the last interval's inputs."""
    import numpy as np

    V = result.x.shape[0]
    u = np.concatenate([result.u, result.u[:, -1:]], axis=1)  # (V, N+1, 2)
    parts = [np.asarray(result.t)[:, None]]
    for i in range(V):
        parts += [result.x[i], u[i]]
    if _has_origin(result.mission):
        for i in range(V):
            lat, lon = result.mission.geo.to_latlon(result.x[i, :, 0], result.x[i, :, 1])
            parts += [lat[:, None], lon[:, None]]
    return np.concatenate(parts, axis=1)


def write_trajectory_csv(path, result):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(trajectory_columns(result.mission))
    for row in trajectory_table(result):
        w.writerow([repr(float(v)) for v in row])
    return write_text(path, buf.getvalue())


def write_npz(path, result):
    import numpy as np

    from pronto_jax.app.plot import vehicle_names

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:  # a file object: numpy appends no ".npz" to the name
            np.savez(fh, t=result.t, x=result.x, u=result.u, resim_t=result.resim_t, resim_x=result.resim_x,
                     vehicles=np.array(vehicle_names(result.mission)))
    return os.fspath(path)


def full_summary(result, *, target, files=()):
    """:meth:`MissionResult.summary` plus the search, the legs and what was written."""
    s = dict(result.summary())
    s.setdefault("T", float(result.T))
    s["target"] = target
    if result.searched_T is not None:
        s["searched_T"] = [float(v) for v in result.searched_T]
        s["searched_valid"] = [bool(v) for v in result.searched_valid]
    if result.legs:
        s["legs_detail"] = [dict(leg=k + 1, T=float(leg.T), energy_wh=leg.total_energy_wh, valid=bool(leg.valid),
                                 status=leg.status, iterations=int(leg.iterations), message=leg.message)
                            for k, leg in enumerate(result.legs)]
    if files:
        s["files"] = [os.path.basename(f) for f in files]
    return s


# -- progress ----------------------------------------------------------------------------------
def iteration_table(sol) -> str:
    """The solver's per-iteration history: iteration, cost, Newton decrement, step, ε."""
    import numpy as np

    it = int(np.asarray(sol.iterations))
    h = sol.history
    cols = [np.asarray(a)[:it] for a in (h.cost, h.decrement, h.step, h.eps)]
    lines = [f"{'iter':>5} {'cost':>15} {'decrement':>11} {'step':>8} {'eps':>9}"]
    for k in range(it):
        c, d, g, e = (float(a[k]) for a in cols)
        lines.append(f"{k + 1:>5} {c:>15.8g} {d:>11.3e} {g:>8.3g} {e:>9.2e}")
    return "\n".join(lines)


def _print_search(say, result):
    if result.searched_T is None:
        return
    marks = ", ".join(f"{T:.3f}{'*' if ok else ''}" for T, ok in zip(result.searched_T, result.searched_valid))
    say(f"searched T (s), * = valid plan: {marks}")


# -- targets -----------------------------------------------------------------------------------
def _print_candidates(say, result):
    if not result.candidates:
        return
    say(f"multi-start, {len(result.candidates)} starts (* = the plan kept):")
    for c in result.candidates:
        what = "not polished" if c.valid is None else "valid" if c.valid else "not valid"
        cost = f"{c.cost:.5g}" if math.isfinite(c.cost) else "-"
        say(f" {'*' if c.chosen else ' '}{c.index:2d} {c.start} -> {c.route}: cost {cost}, "
            f"{c.energy_wh:.4f} Wh, T = {c.T:.3f} s, {c.status} on the {c.grid} grid, {what}")


def load_target(target, *, objective=None, T=None, N=None, T_bounds=None, say=None):
    """``(name, Mission)`` for a scenario name or a mission TOML file, with overrides applied."""
    from pronto_jax.app import examples

    overrides = {k: v for k, v in dict(objective=objective, T=T, N=N, T_bounds=T_bounds).items() if v is not None}
    if target in examples.SCENARIOS:
        kw = {k: overrides[k] for k in ("objective", "T", "N") if k in overrides}
        if target == "example3" and overrides.get("objective") == "energy" and T is None and say is not None:
            say("example3: minimum energy at 65.5/56 × the minimum time; solving the minimum time first ...")
        mission = examples.get(target, **kw)
        name = target
    else:
        if not os.path.exists(target):
            raise UsageError(f"{target!r} is neither a scenario ({', '.join(examples.SCENARIOS)}) "
                             f"nor an existing mission file")
        if os.path.isdir(target):
            raise UsageError(f"{target!r} is a directory, not a mission file")
        try:
            from pronto_jax.missions.file import load_mission
        except ImportError as err:
            raise UsageError(f"cannot read mission files: pronto_jax.missions.file is not available ({err})") from None
        mission = load_mission(target)
        name = os.path.splitext(os.path.basename(target))[0]
    if overrides:
        mission = mission.replace(**overrides)
    return name, mission


def _prepare_dir(path):
    """Create ``path`` and check that it is writable (before any long solve)."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise OSError(f"cannot create the output directory {path!r}: {err.strerror or err}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OSError(f"cannot write to the output directory {path!r}: permission denied")
    return path


def _prepare_file(path):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        why = "is not a directory" if os.path.exists(folder) else "does not exist"
        raise OSError(f"cannot write {path!r}: {folder!r} {why}")
    if os.path.isdir(path):
        raise OSError(f"cannot write {path!r}: it is a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OSError(f"cannot write {path!r}: permission denied")
    return path


def _describe(mission):
    V = mission.n_vehicles
    what = f"{V} vehicle{'s' if V > 1 else ''}, N = {mission.N}"
    if mission.obstacles:
        what += f", {len(mission.obstacles)} obstacle{'s' if len(mission.obstacles) > 1 else ''}"
    if mission.current.kind != "none":
        what += f", current {mission.current.kind}"
    if mission.waypoints and mission.waypoint_mode == "legs":
        legs = len(mission.waypoints)
        obj = "minimum time" if mission.objective == "time" else f"minimum energy at T = {mission.T:g} s"
        return f"{legs} way-point legs, {obj} per leg ({what})"
    if mission.waypoints:
        what = f"a route through {len(mission.waypoints)} way-points, " + what
    if mission.objective == "time":
        lo, hi = mission.T_bounds
        return f"minimum time, T in [{lo:g}, {hi:g}] s ({what})"
    return f"minimum energy at T = {mission.T:g} s ({what})"


def _at_once(mission, args) -> int:
    """How many solves of ``mission`` run at once: the multi-start's starts, a batched minimum-time
    search's batch, else 1."""
    from pronto_jax.missions import multistart, plan

    if not mission.waypoints and multistart.applies(mission):
        return mission.tuning.starts
    if mission.objective == "time" and plan.search_strategy(args.search) == "batch":
        return plan.DEFAULT_BATCH if args.batch is None else args.batch
    return 1


def _solve(mission, args, say):
    """:func:`pronto_jax.missions.solve_mission` with the command's options, a progress bar over
    way-point legs and a line saying what is compiled and solved."""
    from pronto_jax.missions import multistart, plan, solve_mission

    kw = dict(strategy=args.search, batch=plan.DEFAULT_BATCH if args.batch is None else args.batch)
    bar = None
    if mission.waypoints and mission.waypoint_mode == "legs":
        if not say.quiet:
            from tqdm import tqdm

            bar = tqdm(total=len(mission.waypoints), desc="legs", unit="leg", file=sys.stderr, leave=True)

        def progress(k, n, leg):
            if bar is not None:
                bar.set_postfix_str(f"leg {k}: T = {leg.T:.2f} s, {'valid' if leg.valid else 'NOT valid'}")
                bar.update(1)

        kw["progress"] = progress
    elif mission.waypoints:  # a route (missions.route): one problem, no multi-start
        legs = "the leg durations free" if mission.waypoint_legs == "free" else "the leg durations fixed"
        say(f"compiling and solving the whole route ({legs})"
            + (", searching the final time (one solve per T) ..." if mission.objective == "time" else " ..."))
    elif multistart.applies(mission):
        say(f"compiling and solving up to {mission.tuning.starts} starts (the ways around the obstacles and the land "
            f"and of giving way) through one program" + (", each with its final time free" if mission.objective == "time"
                                                         else "") + ", the clearly costlier ones stopped early ...")
    elif mission.objective == "time":
        how = plan.search_strategy(args.search)
        if how == "free":
            say("compiling and solving once with the final time free (minimum time in one solve) ...")
        elif how == "batch":
            say(f"compiling and solving a batch of {kw['batch']} final times "
                f"(one vmap-ed solve per batch, then a refining batch) ...")
        else:
            say("compiling one solve, then bisecting the final time (one solve per T) ...")
    else:
        say("compiling and solving (a first compile takes ~10-20 s; `pronto-jax warmup` or a first run "
            "keeps it on disk for the next) ...")
    try:
        return solve_mission(mission, **kw)
    finally:
        if bar is not None:
            bar.close()


def _report(say, result):
    if result.legs:
        for k, leg in enumerate(result.legs):
            say(f"-- leg {k + 1}: T = {leg.T:.3f} s, {leg.status}, {int(leg.iterations)} iterations, "
                f"{leg.total_energy_wh:.4f} Wh, {'valid' if leg.valid else leg.message}")
            _print_search(say, leg)
            say(iteration_table(leg.solution))
    else:
        _print_search(say, result)
        say(iteration_table(result.solution))
    _print_candidates(say, result)
    timing = []
    if math.isfinite(result.compile_seconds):
        timing.append(f"compile {result.compile_seconds:.1f} s")
    if math.isfinite(result.solve_seconds):
        timing.append(f"solve {result.solve_seconds:.2f} s")
    say(f"{result.status} after {result.iterations} iterations" + (f" ({', '.join(timing)})" if timing else ""))
    say(f"T = {result.T:.3f} s, energy {result.total_energy_wh:.4f} Wh, terminal position error "
        f"{result.terminal_position_error:.3g} m, propeller speeds [{result.rps_min:.2f}, {result.rps_max:.2f}] rps")
    if result.min_obstacle_clearance_m is not None:
        say(f"obstacle clearance (beyond the safety circle) {result.min_obstacle_clearance_m:.3f} m")
    if result.min_vehicle_separation_m is not None:
        say(f"closest approach between vehicles {result.min_vehicle_separation_m:.3f} m")
    if getattr(result.mission, "communication", None) is not None:
        cs = result.summary()["communication"]
        worst = min(cs["links"], key=lambda ln: ln["min_link_margin_m"] if ln["min_link_margin_m"] is not None
                    else float("inf"), default=None)
        if worst is not None and worst["min_link_margin_m"] is not None:
            say(f"communication ({cs['graph']}, range {cs['range_m']:g} m): {len(cs['links'])} links, the tightest "
                f"{worst['link']} with {worst['min_link_margin_m']:.3f} m to spare (re-simulated "
                f"{worst['min_link_margin_resim_m']:.3f} m)")
    if result.mission.formation is not None:
        say(f"largest formation error {float(result.formation_error().max()):.3f} m "
            f"(re-simulated {float(result.formation_error(resim=True).max()):.3f} m; "
            f"tolerance {result.mission.formation.tolerance:g} m)")
    if result.waypoint_error_m is not None:
        say("way-points passed at " + ", ".join(f"{d:.2f}" for d in result.waypoint_error_m) + " m"
            + ("" if result.waypoint_time_s is None else
               ", at t = " + ", ".join(f"{t:.2f}" for t in result.waypoint_time_s) + " s"))
    say(result.message)


# -- commands ----------------------------------------------------------------------------------
def cmd_examples(args) -> int:
    from pronto_jax.app import examples

    width = max(len(n) for n in examples.SCENARIOS)
    for name, (_, text) in examples.SCENARIOS.items():
        print(f"{name:<{width}}  {text}")
    return 0


def freeze_imports() -> None:
    """``gc.freeze()``: every object alive now (the modules of JAX, NumPy, pronto_jax…) is left
    out of later collections, for a process that plans once and exits (``make run``): each
    generation-2 collection would otherwise walk them all again (0.1-0.3 s of a cold start).
    Not for a long-lived process: what is frozen is never collected."""
    import gc

    gc.freeze()


class BackgroundImport:
    """A module imported in a thread (:func:`import_in_background`); :meth:`join` before use."""

    def __init__(self, name: str):
        import importlib

        self.name = name
        self._go = threading.Event()

        def work():
            from pronto_jax.runtime.exec_cache import collector_paused

            self._go.wait()
            try:
                with collector_paused():  # an import's collections walk all of JAX's objects
                    importlib.import_module(name)
            except Exception:  # reported by the import where the module is used
                pass

        self._thread = threading.Thread(target=work, name=f"import {name}", daemon=True)
        self._thread.start()

    def start_now(self) -> None:
        """Stop waiting for XLA: import now."""
        self._go.set()

    def join(self, timeout=None) -> None:
        """Wait for the import (starting it now if it has not started)."""
        self._go.set()
        self._thread.join(timeout)


def import_in_background(name: str) -> BackgroundImport:
    """Import module ``name`` in a thread while the interpreter waits for XLA (join it before use).

    The plots' matplotlib takes 0.4-1 s to import.  Started before the solve, it waits until
    the interpreter waits for XLA (:func:`pronto_jax.runtime.exec_cache.when_busy`): once a plan's
    programs are all traced and compiling, or loaded from disk.  An import during the traces
    would take turns with them, and they decide when the last compile starts.
    :meth:`BackgroundImport.join` starts it at once if nothing has.  An import that fails here
    fails again, with its message, where the module is used.
    """
    from pronto_jax.runtime import exec_cache

    imp = BackgroundImport(name)
    exec_cache.when_busy(imp.start_now)
    return imp


def cmd_solve(args) -> int:
    from pronto_jax.missions.build import check_memory, check_step

    say = Reporter(args.quiet)
    say(f"pronto-jax solve {args.target}")
    objective = args.objective
    if objective is None and (args.T is None) != (args.T_bounds is None):
        # a fixed final time asks for minimum energy, a search interval for minimum time
        objective = "energy" if args.T is not None else "time"
    name, mission = load_target(args.target, objective=objective, T=args.T, N=args.N,
                                T_bounds=tuple(args.T_bounds) if args.T_bounds else None, say=say)
    if args.starts is not None:
        if args.starts < 1:
            raise UsageError(f"--starts: expected an integer >= 1, got {args.starts}")
        mission = mission.replace(tuning=dataclasses.replace(mission.tuning, starts=args.starts))
    if getattr(args, "robust", None) is not None:
        if not mission.ensemble:
            raise UsageError(f"--robust: {args.target} has no forecast ensemble ([current] kind = \"grid\" with "
                             "files = [...] or a file with a member dimension)")
        mission = mission.replace(robust=args.robust)
    if mission.robust is not None:
        return _solve_robust(mission, args, say, name)
    check_memory(mission, batch=_at_once(mission, args))  # before any folder or array is made
    T_longest = mission.T_bounds[1] if mission.objective == "time" and mission.T_bounds else mission.T
    if not mission.waypoints and T_longest is not None:
        check_step(mission, T_longest)  # a grid step at which the discrete dynamics are stable
    if args.json:
        _prepare_file(args.json)
    _check_exports(args.export, mission)
    out = _prepare_dir(args.out or os.path.join("out", name))
    say(f"{name}: {_describe(mission)}")
    t0 = time.perf_counter()
    plotting = import_in_background("pronto_jax.app.plot")
    result = _solve(mission, args, say)
    say(f"solved in {time.perf_counter() - t0:.1f} s wall time")
    _report(say, result)
    plotting.join()
    from pronto_jax.app import plot

    files = [write_trajectory_csv(os.path.join(out, "trajectory.csv"), result),
             write_npz(os.path.join(out, "trajectory.npz"), result)]
    if _has_origin(mission):
        from pronto_jax.ocean.geo import geojson_text

        files.append(write_text(os.path.join(out, "trajectory.geojson"), geojson_text(result, mission.geo)))
    files += plot.save_all(result, out, dpi=args.dpi)
    if args.animate:
        files.append(plot.animate(result, os.path.join(out, "animation.gif")))
    if args.export:
        from pronto_jax.missions.export import default_path, export

        for to in dict.fromkeys(args.export):  # each format once, in the order given
            files += export(result, to, default_path(out, to))
    summary_path = os.path.join(out, "summary.json")
    summary = full_summary(result, target=args.target, files=files + [summary_path])
    return _finish(args, say, files, summary_path, summary, result, "plan")


def _solve_robust(mission, args, say, name) -> int:
    """``solve`` of a robust mission: the plan made on the ensemble mean and the robust plan, both
    flown in every member (:func:`pronto_jax.missions.robust.solve_robust`); writes the reference's
    trajectory and figures, fan.png, members.png, members.csv and summary.json."""
    from pronto_jax.missions import robust
    from pronto_jax.missions.build import check_step

    if mission.T is not None:
        check_step(mission.replace(ensemble=(), robust=None), mission.T)
    if args.json:
        _prepare_file(args.json)
    _check_exports(args.export, mission)
    out = _prepare_dir(args.out or os.path.join("out", name))
    M = len(mission.ensemble)
    say(f"{name}: {_describe(mission)}; a robust plan ({mission.robust}) over {M} ensemble members")
    say("planning on the ensemble mean, then the robust plan (the members as one batched program) ...")
    t0 = time.perf_counter()
    result = robust.solve_robust(mission, starts=args.starts)
    say(f"solved in {time.perf_counter() - t0:.1f} s wall time (robust solve {result.solve_seconds:.2f} s, "
        f"compile {result.compile_seconds:.1f} s)")
    say(iteration_table(result.solution))
    say(f"{'member':>6}  {'mean-field plan':^34}  {'robust plan':^34}")
    for a, b in zip(result.outcomes["mean_field"], result.outcomes["robust"]):
        def cell(o):
            cl = o["min_obstacle_clearance_m"]
            la = o["min_land_clearance_m"]
            return (f"{o['energy_wh']:7.3f} Wh {o['terminal_position_error_m']:5.2f} m "
                    f"{'-' if cl is None else f'{cl:6.2f}'} {'-' if la is None else f'{la:6.2f}'} "
                    f"{'ok ' if o['valid'] else 'NO '}")
        say(f"{a['member']:>6}  {cell(a)}  {cell(b)}")
    s = result.summary()
    say(f"mean energy over the members: mean-field plan {s['mean_field']['mean_energy_wh']:.3f} Wh "
        f"({s['mean_field']['members_valid']}/{M} members hold), robust plan {s['mean_energy_wh']:.3f} Wh "
        f"({s['members_valid']}/{M} hold): price {s['price_mean_energy_wh']:+.3f} Wh")
    say(result.message)
    from pronto_jax.app import ensemble_plot, plot

    ref = result.reference
    files = [write_trajectory_csv(os.path.join(out, "trajectory.csv"), ref),
             write_npz(os.path.join(out, "trajectory.npz"), ref)]
    files += plot.save_all(ref, out, dpi=args.dpi)
    files += ensemble_plot.save_all(result, out, dpi=args.dpi)
    files.append(_write_members_csv(os.path.join(out, "members.csv"), result))
    if args.export:
        from pronto_jax.missions.export import default_path, export

        for to in dict.fromkeys(args.export):
            files += export(ref, to, default_path(out, to))
    summary_path = os.path.join(out, "summary.json")
    s["target"] = args.target
    s["files"] = [os.path.basename(f) for f in files + [summary_path]]
    return _finish(args, say, files, summary_path, s, result, "robust plan")


def _finish(args, say, files, summary_path, summary, result, what) -> int:
    """Write ``summary.json`` (and ``--json``), list the files written, and the exit status: 1
    with a warning when the ``what`` (plan) is not valid, else 0."""
    files.append(write_json(summary_path, summary))
    if args.json:
        files.append(write_json(args.json, summary))
    say("wrote:")
    for f in files:
        say(f"  {f}")
    if not result.valid:
        Reporter.warn(f"solved, but the {what} is not valid: {result.message.removeprefix('not valid: ')}")
        return 1
    return 0


def _write_members_csv(path, result):
    """``members.csv``: one row per member and plan (mean_field, robust) with the member outcomes."""
    keys = ["energy_wh", "terminal_position_error_m", "terminal_heading_error_deg", "min_obstacle_clearance_m",
            "min_land_clearance_m", "min_vehicle_separation_margin_m", "rps_min", "rps_max", "valid"]
    lines = ["plan,member," + ",".join(keys)]
    for planname in ("mean_field", "robust"):
        for o in result.outcomes[planname]:
            lines.append(f"{planname},{o['member']}," + ",".join("" if o[k] is None else str(o[k]) for k in keys))
    return write_text(path, "\n".join(lines) + "\n")


def _check_exports(formats, mission):
    """Refuse, before a solve, an export that needs latitude and longitude of a mission without them."""
    from pronto_jax.missions.export import NEEDS_GEO

    for to in formats or ():
        if to in NEEDS_GEO and not _has_origin(mission):
            raise UsageError(f"--export {to}: needs latitude and longitude, and the mission has no [geo] origin "
                             f"(give [geo] origin = [lat, lon] in the mission file)")


def cmd_export(args) -> int:
    from pronto_jax.missions.export import default_path, export, load_plan

    say = Reporter(args.quiet)
    plan = load_plan(args.plan)
    path = args.out or default_path(args.plan, args.to)
    files = export(plan, args.to, path, start_time=args.start_time, frame_id=args.frame_id, storage=args.storage,
                   tolerance=args.tolerance, max_spacing=args.max_spacing, max_turn_deg=args.max_turn)
    say("wrote:")
    for f in files:
        say(f"  {f}")
    return 0


def cmd_sweep(args) -> int:
    import numpy as np

    from pronto_jax.app import plot
    from pronto_jax.missions import plan
    from pronto_jax.missions.build import check_memory

    say = Reporter(args.quiet)
    lo, hi = args.T_range
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise UsageError(f"--T-range: expected 0 < LO < HI (s), got {lo:g} {hi:g}")
    if args.count < 2:
        raise UsageError(f"--count: expected an integer >= 2, got {args.count}")
    say(f"pronto-jax sweep {args.target}")
    name, mission = load_target(args.target, N=args.N)
    if mission.waypoints:
        raise UsageError(f"{name}: the trade-off sweep takes missions without way-points")
    check_memory(mission, batch=args.count)  # the sweep solves every T at once
    out = _prepare_dir(args.out or os.path.join("out", name))
    Ts = np.linspace(lo, hi, args.count)
    say(f"{name}: minimum energy at {args.count} final times in [{lo:g}, {hi:g}] s, one batched solve "
        f"({mission.n_vehicles} vehicle{'s' if mission.n_vehicles > 1 else ''}, N = {mission.N}) ...")
    t0 = time.perf_counter()
    data = plan.tradeoff(mission, Ts)
    say(f"solved in {time.perf_counter() - t0:.1f} s wall time")
    say(f"{'T (s)':>9} {'energy (Wh)':>12}  valid  status")
    for T, E, ok, st in zip(data["T"], data["energy_wh"], data["valid"], data["status"]):
        say(f"{T:>9.3f} {E:>12.5f}  {'yes' if ok else 'no ':<5}  {st}")

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["T_s", "energy_wh", "valid", "status"])
    for T, E, ok, st in zip(data["T"], data["energy_wh"], data["valid"], data["status"]):
        w.writerow([repr(float(T)), repr(float(E)), "true" if ok else "false", st])
    files = [write_text(os.path.join(out, "tradeoff.csv"), buf.getvalue())]
    fig = plot.tradeoff(data, title=f"{name}: energy-time trade-off")
    files.append(plot.save_figure(fig, os.path.join(out, "tradeoff.png"), dpi=args.dpi))
    say("wrote:")
    for f in files:
        say(f"  {f}")
    if not np.any(data["valid"]):
        Reporter.warn("no valid plan at any T of the sweep")
        return 1
    return 0


def cmd_warmup(args) -> int:
    from pronto_jax.runtime import exec_cache
    from pronto_jax.app import warmup

    say = Reporter(args.quiet)
    progs = warmup.programs(vehicles=args.vehicles, obstacles=args.obstacles, N=args.N, currents=args.currents,
                            objectives=args.objectives, strategy=args.search, batch=args.batch)
    folder = exec_cache.cache_dir()
    if folder is None:
        raise UsageError("the compilation cache is off (PRONTO_JAX_CACHE=off): there is nowhere to keep the "
                         "compiled programs")
    say(f"pronto-jax warmup: {len(progs)} program{'s' if len(progs) > 1 else ''} into {folder}")
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=len(progs), desc="compiling", unit="program", file=sys.stderr, leave=True)

    def progress(k, n, prog, seconds):
        if bar is not None:
            bar.set_postfix_str(f"{prog.label}: {seconds:.1f} s")
            bar.update(1)

    try:
        counts = warmup.warm(progs, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    say(f"compiled {counts['compiled']}, already cached {counts['cached']}, in {counts['seconds']:.1f} s")
    return 0


def cmd_make_ocean(args) -> int:
    from pronto_jax.ocean import synthetic

    say = Reporter(args.quiet)
    if not (math.isfinite(args.hours) and args.hours > 0):
        raise UsageError(f"--hours: expected a number > 0, got {args.hours:g}")
    if args.count < 2:
        raise UsageError(f"--count: expected an integer >= 2, got {args.count}")
    lat, lon = args.origin
    if not (-89 <= lat <= 89 and -180 <= lon <= 360):
        raise UsageError(f"--origin: expected LAT in [-89, 89] and LON in [-180, 360] (deg), got {lat:g} {lon:g}")
    if args.members is not None and args.members < 2:
        raise UsageError(f"--members: expected an integer >= 2, got {args.members}")
    _prepare_file(args.out)
    path = synthetic.make_ocean(args.kind, args.out, origin=(lat, lon), hours=args.hours, count=args.count,
                                members=args.members, seed=args.seed)
    if args.members is not None:
        say(f"an ensemble of {args.members} members (seed {args.seed}) along the member dimension")
    say(f"wrote {path}: synthetic {args.kind}, {args.count} times over {args.hours:g} h, origin "
        f"({lat:g}, {lon:g}); use it with [geo] origin = [{lat:g}, {lon:g}] and "
        f'[current] kind = "grid", file = "{os.path.basename(path)}"')
    return 0


def write_replan_csvs(out, result):
    """``executed.csv`` (the flight in the truth: t_s, per vehicle states and saturated inputs)
    and ``replans.csv`` (one row per plan: when, kind, status, iterations, times, and ``route``:
    the class a multi-start chose, on the first plan's row and on the rows of re-plans made from
    scratch with classes to choose; empty where the plan keeps the class it was warm-started from)."""
    import numpy as np

    from pronto_jax.vehicles import medusa

    ex = result.executed
    cols = ["t_s"]
    for i in range(result.mission.n_vehicles):
        cols += [f"v{i + 1}_{n}_{_unit_tag(u)}" for n, u in zip(medusa.STATE, medusa.STATE_UNITS)]
        cols += [f"v{i + 1}_{n}_{_unit_tag(u)}" for n, u in zip(medusa.INPUT, medusa.INPUT_UNITS)]
    parts = [ex.t[:, None]]
    for i in range(ex.x.shape[0]):
        parts += [ex.x[i], ex.u[i]]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in np.concatenate(parts, axis=1):
        w.writerow([repr(float(v)) for v in row])
    files = [write_text(os.path.join(out, "executed.csv"), buf.getvalue())]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_s", "kind", "status", "iterations", "wall_s", "cpu_s", "accepted", "route"])
    for p in result.plans:
        w.writerow([repr(p.t0), p.kind, p.status, p.iterations, repr(p.seconds), repr(p.cpu_seconds),
                    "true" if p.accepted else "false", p.route])
    files.append(write_text(os.path.join(out, "replans.csv"), buf.getvalue()))
    return files


def cmd_replan(args) -> int:
    from pronto_jax.app import plot, replan
    from pronto_jax.missions import multistart

    say = Reporter(args.quiet)
    say(f"pronto-jax replan {args.target} --truth {args.truth}")
    if not os.path.exists(args.truth) or os.path.isdir(args.truth):
        raise UsageError(f"--truth: {args.truth!r} is not an existing mission file")
    name, mission = load_target(args.target, T=args.T, objective="energy" if args.T is not None else None)
    from pronto_jax.missions.file import load_mission

    truth = load_mission(args.truth)
    if args.starts is not None and args.starts < 1:
        raise UsageError(f"--starts: expected an integer >= 1, got {args.starts}")
    if args.fresh_starts < 1:
        raise UsageError(f"--fresh-starts: expected an integer >= 1, got {args.fresh_starts}")
    settings = replan.ReplanSettings(period=args.period, horizon=args.horizon, max_iter=args.max_iter,
                                     min_remaining=args.min_remaining, learn_current=not args.no_learn_current,
                                     starts=args.starts, fresh_starts=args.fresh_starts, rti=args.rti)
    if args.json:
        _prepare_file(args.json)
    out = _prepare_dir(args.out or os.path.join("out", f"{name}-replan"))
    how_re = ("one real-time iteration: prepared, then fed the measured state" if settings.rti
              else f"at most {settings.max_iter} Newton iterations")
    say(f"{name}: {_describe(mission)}; truth {truth.name}; a re-plan every {settings.period:g} s "
        f"({settings.horizon} steps, {how_re})")
    starts = mission.tuning.starts if settings.starts is None else settings.starts
    how = f"a multi-start of {starts} starts" if multistart.applies(mission, starts) else "nothing to choose"
    say(f"the first plan as pronto-jax solve makes it ({mission.N} steps, {how}), then compiling the re-plans "
        f"and the truth simulation and flying the mission ...")

    def progress(rec):
        route = f" ({rec.route})" if rec.route else ""
        if rec.kind == "initial":
            say(f"first plan: {rec.status} after {rec.iterations} iterations{route} ({rec.seconds:.2f} s)")
        elif rec.kind == "fresh":
            say(f"t = {rec.t0:.2f} s: an obstacle appeared; solve from scratch {rec.status} after "
                f"{rec.iterations} iterations{route} ({rec.seconds * 1e3:.0f} ms)")

    t0 = time.perf_counter()
    result = replan.replan(mission, truth, period=settings.period, horizon=settings.horizon,
                           max_iter=settings.max_iter, min_remaining=settings.min_remaining,
                           learn_current=settings.learn_current, starts=settings.starts,
                           fresh_starts=settings.fresh_starts, rti=settings.rti, progress=progress)
    say(f"flown in {time.perf_counter() - t0:.1f} s wall time")
    s = result.summary()
    if s.get("first_plan_energy_wh") is not None:
        say(f"first plan: {s['first_plan_energy_wh']:.4f} Wh in the forecast, {result.first_result.message}")
    say(f"{s['replans']} re-plans: median {s['replan_median_s'] * 1e3:.1f} ms ({s['replan_rate_hz']:.0f} per s), "
        f"worst {s['replan_worst_s'] * 1e3:.1f} ms; CPU median {s['replan_cpu_median_s'] * 1e3:.1f} ms")
    if s.get("rti_steps"):
        say(f"real-time iterations: preparation median {s['replan_prepare_median_s'] * 1e3:.2f} ms, feedback "
            f"(measured state to new plan) median {s['replan_feedback_median_s'] * 1e3:.2f} ms, worst "
            f"{s['replan_feedback_worst_s'] * 1e3:.2f} ms")
    say(f"terminal position error {s['terminal_position_error_m']:.3f} m (without re-planning "
        f"{s['open_loop_terminal_position_error_m']:.3f} m), heading {s['terminal_heading_error_deg']:.2f} deg, "
        f"energy {s['energy_wh']:.4f} Wh")
    if s["min_obstacle_clearance_m"] is not None:
        say(f"obstacle clearance (beyond the safety circle) {s['min_obstacle_clearance_m']:.3f} m")
    if s["min_vehicle_separation_m"] is not None:
        say(f"closest approach between vehicles {s['min_vehicle_separation_m']:.3f} m")
    files = write_replan_csvs(out, result)
    files.append(plot.save_figure(plot.replan_paths(result), os.path.join(out, "paths.png"), dpi=args.dpi))
    files.append(plot.save_figure(plot.replan_times(result), os.path.join(out, "replan_times.png"), dpi=args.dpi))
    summary_path = os.path.join(out, "summary.json")
    s = dict(s, target=args.target, truth_file=args.truth,
             files=[os.path.basename(f) for f in files + [summary_path]])
    files.append(write_json(summary_path, s))
    if args.json:
        files.append(write_json(args.json, s))
    say("wrote:")
    for f in files:
        say(f"  {f}")
    if not (s["reached"] and s["constraints_held"]):
        why = []
        if not s["reached"]:
            why.append(f"a goal missed by {s['terminal_position_error_m']:.3g} m / "
                       f"{s['terminal_heading_error_deg']:.3g} deg")
        if not s["constraints_held"]:
            why.append("a constraint violated in the truth")
        Reporter.warn("flown, but " + "; ".join(why))
        return 1
    return 0


# -- parser ------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints the usage first otherwise)
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _integer(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    ap = _Parser(prog=PROG, formatter_class=fmt,
                 description="Plan minimum-time and minimum-energy missions for Medusa marine vehicles (PRONTO in JAX).",
                 epilog="examples:\n  pronto-jax examples\n  pronto-jax solve example1 --objective energy --T 33\n"
                        "  pronto-jax sweep example1 --T-range 22 44 --count 8\n\n"
                        "exit codes: 0 valid plan, 1 solved but not valid, 2 bad input, 130 interrupted")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("examples", help="list the reference scenarios", formatter_class=fmt,
                       description="List the reference scenarios, one a line.",
                       epilog="example:\n  pronto-jax examples")
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("solve", help="solve a scenario or a mission file", formatter_class=fmt,
                       description="Solve a mission and write trajectory.csv, trajectory.npz, summary.json "
                                   "and the figures (PNG) to --out.",
                       epilog="examples:\n  pronto-jax solve example1 --objective energy --T 33\n"
                              "  pronto-jax solve example2 --N 200 --out out/ex2 --json ex2.json\n"
                              "  pronto-jax solve my_mission.toml --objective time\n\n"
                              "exit codes: 0 valid plan, 1 solved but not valid, 2 bad input, 130 interrupted")
    p.add_argument("target", metavar="TARGET", help="a scenario name (pronto-jax examples) or a mission TOML file")
    p.add_argument("--objective", choices=("time", "energy"), help="override the mission's objective")
    p.add_argument("--T", type=float, metavar="SECONDS",
                   help="final time of a minimum-energy plan (s); implies --objective energy unless given")
    p.add_argument("--T-bounds", type=float, nargs=2, metavar=("LO", "HI"), dest="T_bounds",
                   help="search interval of a minimum-time plan (s); implies --objective time unless given")
    p.add_argument("--N", type=_integer, metavar="STEPS", help="grid steps (per leg for way-point missions)")
    p.add_argument("--batch", type=_integer, metavar="K",
                   help="final times per batched solve of a minimum-time search, and the search "
                        "resolution (T range / ((K-1) K)) of either strategy (default: the library's)")
    p.add_argument("--search", choices=("free", "auto", "batch", "bisect"), default="free",
                   help="minimum time: free (T a decision variable, one solve; default), or a search over "
                        "T: batched solves (vmap; fast on a GPU), bisection (one solve at a time; fast on a "
                        "CPU) or auto (a search picked by the JAX backend)")
    p.add_argument("--starts", type=_integer, metavar="K",
                   help="initial guesses of the multi-start: the ways around the obstacles near the route and "
                        "of giving way, solved through one program, the best valid plan kept (default: the mission's "
                        "tuning.starts, 8; 1: the default guess alone)")
    p.add_argument("--robust", choices=("mean", "worst"),
                   help="plan one reference that holds in every member of the mission's forecast ensemble "
                        "([current] files = [...] or a file with a member dimension): the mean or a smooth "
                        "worst of the members' energy (overrides the file's [mission] robust); writes fan.png, "
                        "members.png and members.csv too")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<name>)")
    p.add_argument("--json", metavar="FILE", help="also write the summary alone to FILE")
    p.add_argument("--animate", action="store_true", help="also write animation.gif")
    p.add_argument("--export", action="append", choices=EXPORT_FORMATS, metavar="FORMAT",
                   help="also export the plan (as `pronto-jax export` with its defaults, into --out): "
                        "ros2-bag, mavlink, qgc-plan or gpx; repeatable")
    p.add_argument("--dpi", type=_integer, default=100, help="figure resolution (default 100)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("export", help="write a solved plan as a ROS 2 bag, MAVLink mission, QGC plan or GPX",
                       formatter_class=fmt,
                       description="Export PLAN, a folder written by `pronto-jax solve`, for the vehicles: "
                                   "ros2-bag (a rosbag2 folder: per vehicle nav_msgs/Path, PoseStamped, "
                                   "TwistStamped, the propeller speeds and, with [geo], NavSatFix, on "
                                   "/<vehicle>/plan/...; ENU, REP 103), mavlink (per vehicle a QGC WPL 110 "
                                   "<vehicle>.waypoints with DO_CHANGE_SPEED items), qgc-plan (per vehicle a "
                                   "QGroundControl <vehicle>.plan) or gpx (one track per vehicle).  mavlink, "
                                   "qgc-plan and gpx need the mission's [geo] origin.  Way-points are grid "
                                   "points of the plan whose polyline stays within --tolerance of it.",
                       epilog="examples:\n  pronto-jax export out/ocean_gyre --to ros2-bag --start-time "
                              "2024-06-01T08:00:00Z\n  pronto-jax export out/ocean_gyre --to mavlink "
                              "--tolerance 1 --max-spacing 50\n  pronto-jax solve missions/ocean_gyre.toml "
                              "--export gpx --export qgc-plan\n\nexit codes: 0 written, 2 bad input, 130 interrupted")
    p.add_argument("plan", metavar="PLAN", help="a plan folder written by pronto-jax solve")
    p.add_argument("--to", required=True, choices=EXPORT_FORMATS, metavar="FORMAT",
                   help="ros2-bag, mavlink, qgc-plan or gpx")
    p.add_argument("--out", metavar="PATH", help="the bag folder (ros2-bag), the folder of the per-vehicle files "
                                                 "(mavlink, qgc-plan) or the file (gpx); default PLAN/bag, "
                                                 "PLAN/mavlink, PLAN/qgc, PLAN/trajectory.gpx")
    p.add_argument("--start-time", dest="start_time", metavar="TIME",
                   help="the plan's t = 0 as epoch seconds or an ISO 8601 date-time (UTC unless it has an offset); "
                        "default the mission's time origin (a gridded current's), else 0 (ros2-bag, gpx)")
    p.add_argument("--frame-id", dest="frame_id", default="map", metavar="ID",
                   help="frame_id of the local (ENU) frame (ros2-bag; default map)")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="bag storage (default sqlite3)")
    p.add_argument("--tolerance", type=float, default=0.5, metavar="M",
                   help="largest cross-track distance (m) between the way-points' polyline and the plan "
                        "(mavlink, qgc-plan; default 0.5)")
    p.add_argument("--max-spacing", dest="max_spacing", type=float, metavar="M",
                   help="longest plan arc (m) between consecutive way-points (default none)")
    p.add_argument("--max-turn", dest="max_turn", type=float, metavar="DEG",
                   help="most the plan's course may turn (deg) between consecutive way-points (default none)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("sweep", help="energy-time trade-off over a range of final times", formatter_class=fmt,
                       description="Minimum energy at COUNT final times spanning --T-range, in one batched "
                                   "solve; writes tradeoff.csv (T_s, energy_wh, valid, status) and tradeoff.png.",
                       epilog="example:\n  pronto-jax sweep example1 --T-range 22 44 --count 8 --out out/sweep")
    p.add_argument("target", metavar="TARGET", help="a scenario name or a mission TOML file (no way-points)")
    p.add_argument("--T-range", type=float, nargs=2, required=True, metavar=("LO", "HI"), dest="T_range",
                   help="final times from LO to HI (s)")
    p.add_argument("--count", type=_integer, required=True, metavar="K", help="number of final times")
    p.add_argument("--N", type=_integer, metavar="STEPS", help="grid steps")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<name>)")
    p.add_argument("--dpi", type=_integer, default=100, help="figure resolution (default 100)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("warmup", help="compile the common mission programs ahead of time", formatter_class=fmt,
                       description="Compile the programs that missions of the given shapes solve, into the "
                                   "cache on disk (PRONTO_JAX_CACHE, default ~/.cache/pronto_jax/xla), so that "
                                   "their first solve in a new process loads them (well under a second) instead "
                                   "of compiling (10-20 s each on a small CPU).  Nothing is solved.  A shape is "
                                   "the number of vehicles, the obstacle bucket (2-4 obstacles share one "
                                   "program, 5-8 the next, ...), the current's kind, N and the objective, with "
                                   "the default tuning; a mission with its own [tuning] compiles its own.  A "
                                   "minimum-energy plan's programs include its coarse-to-fine start, which plans "
                                   "take once it is compiled: faster warm solves.",
                       epilog="examples:\n  pronto-jax warmup\n  pronto-jax warmup --vehicles 1 --obstacles 0 "
                              "--currents shear_tanh --objectives energy   (Example 1)\n"
                              "  pronto-jax warmup --vehicles 2 3 --obstacles 4 8 --N 300\n\n"
                              "exit codes: 0 done, 2 bad input, 130 interrupted")
    p.add_argument("--vehicles", type=_integer, nargs="+", default=[1, 2, 3], metavar="V",
                   help="numbers of vehicles (default 1 2 3)")
    p.add_argument("--obstacles", type=_integer, nargs="+", default=[0, 1, 4], metavar="O",
                   help="obstacle counts; each stands for its bucket (default 0 1 4: none, one, and 2-4)")
    p.add_argument("--N", type=_integer, default=500, metavar="STEPS", help="grid steps (default 500)")
    p.add_argument("--currents", nargs="+", default=["none", "shear_tanh"], metavar="KIND",
                   help="current kinds: none, uniform, shear_tanh (default none shear_tanh)")
    p.add_argument("--objectives", nargs="+", default=["energy", "time"], metavar="OBJ",
                   help="energy (a minimum-energy plan), time (a minimum-time plan); default both")
    p.add_argument("--search", choices=("auto", "batch", "bisect"), default="auto",
                   help="the minimum-time programs: auto (the one-solve free final time that solve runs, "
                        "multi-starts included; default), or the steps of a search over T (batch, bisect)")
    p.add_argument("--batch", type=_integer, metavar="K", help="final times per batch of a batched search")
    p.add_argument("--quiet", action="store_true", help="no progress bar, nothing but errors")
    p.set_defaults(func=cmd_warmup)

    from pronto_jax.ocean.synthetic import KINDS, ORIGIN

    p = sub.add_parser("make-ocean", help="write a synthetic CF NetCDF current file", formatter_class=fmt,
                       description="Write a synthetic gridded current (uo, vo on time, depth, latitude, "
                                   "longitude, CF conventions, NaN on land) for [current] kind = \"grid\".",
                       epilog="example:\n  pronto-jax make-ocean double-gyre --out missions/gyre.nc")
    p.add_argument("kind", choices=tuple(KINDS), help="the flow: a double gyre with an island, or a tidal channel")
    p.add_argument("--out", required=True, metavar="FILE", help="the NetCDF file to write")
    p.add_argument("--origin", type=float, nargs=2, default=ORIGIN, metavar=("LAT", "LON"),
                   help=f"the grid's local origin in degrees (default {ORIGIN[0]} {ORIGIN[1]})")
    p.add_argument("--hours", type=float, default=1.0, help="time span of the file (h, default 1)")
    p.add_argument("--count", type=_integer, default=13, help="number of times in the file (default 13)")
    p.add_argument("--members", type=_integer, metavar="M",
                   help="write a forecast ensemble of M perturbed copies along a member dimension (the double "
                        "gyre's strength, phase and position; the tidal channel's amplitude)")
    p.add_argument("--seed", type=_integer, default=0, help="random seed of the ensemble's perturbations (default 0)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.set_defaults(func=cmd_make_ocean)

    p = sub.add_parser("replan", help="fly a mission in a truth, re-planning as it goes", formatter_class=fmt,
                       description="Plan MISSION as `pronto-jax solve` does (its N steps, the multi-start: "
                                   "--starts), fly it in the truth (a second mission file: the same vehicles "
                                   "and goals, its own current, vehicle parameters and obstacles, some with "
                                   "appear_at), re-planning every --period s from the measured state over the "
                                   "remaining time (--horizon steps, warm-started, bounded Newton iterations; "
                                   "from scratch, a multi-start of --fresh-starts guesses, when an obstacle "
                                   "appears).  Writes summary.json, executed.csv, replans.csv, paths.png and "
                                   "replan_times.png.",
                       epilog="examples:\n  pronto-jax replan example2 --truth missions/example2_truth.toml\n"
                              "  pronto-jax replan missions/crossing_two_vehicles.toml "
                              "--truth missions/crossing_two_vehicles_truth.toml --out out/crossing\n\n"
                              "exit codes: 0 every goal reached with every constraint held, 1 flown but not, "
                              "2 bad input, 130 interrupted")
    p.add_argument("target", metavar="MISSION", help="a scenario name or a mission TOML file (the forecast)")
    p.add_argument("--truth", required=True, metavar="TRUTH", help="the truth's mission TOML file")
    p.add_argument("--period", type=float, default=0.5, metavar="S", help="mission seconds between re-plans (default 0.5)")
    p.add_argument("--horizon", type=_integer, default=100, metavar="N",
                   help="grid steps of every re-plan (default 100; the first plan has the mission's N, as solve)")
    p.add_argument("--max-iter", type=_integer, default=5, dest="max_iter", metavar="K",
                   help="Newton iterations of a warm-started re-plan (default 5)")
    p.add_argument("--rti", action="store_true",
                   help="re-plan by the real-time iteration: one projected Newton step per period, prepared "
                        "(linearisation, Hessians, Riccati factorisation) before the state is measured, then "
                        "fed the measured state (one sweep and one projection); --max-iter is then the bounded "
                        "re-plan's, taken only where a step diverges")
    p.add_argument("--min-remaining", type=float, default=2.0, dest="min_remaining", metavar="S",
                   help="no re-plan with less than S seconds left (default 2)")
    p.add_argument("--no-learn-current", action="store_true", dest="no_learn_current",
                   help="keep the forecast current (do not correct it by the current error met)")
    p.add_argument("--starts", type=_integer, metavar="K",
                   help="initial guesses of the first plan's multi-start, as for solve: the ways around the "
                        "obstacles near the route and of giving way, the best valid plan kept (default: the "
                        "mission's tuning.starts, 8; 1: the default guess alone)")
    p.add_argument("--fresh-starts", type=_integer, default=4, dest="fresh_starts", metavar="K",
                   help="initial guesses of a re-plan made from scratch when an obstacle appears, where there "
                        "are ways around to choose (default 4; 1: the default guess alone)")
    p.add_argument("--T", type=float, metavar="SECONDS", help="final time (s), for a minimum-time mission file")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<name>-replan)")
    p.add_argument("--json", metavar="FILE", help="also write the summary alone to FILE")
    p.add_argument("--dpi", type=_integer, default=100, help="figure resolution (default 100)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")
    p.set_defaults(func=cmd_replan)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    setup.configure()  # the compilation cache (PRONTO_JAX_CACHE) and the rest, before any compile
    _INTERRUPTED.clear()
    own = threading.current_thread() is threading.main_thread() and \
        signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if own:  # not where SIGINT is ignored, or handled by the caller (a notebook, a test)
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        rc = args.func(args)
        check_interrupted()  # a Ctrl-C swallowed after the last message
        return rc
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; no partial files were left", file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:  # bad input: MissionFileError is a ValueError
        msg = " ".join(str(err).split()) or type(err).__name__
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    finally:
        if own:
            signal.signal(signal.SIGINT, signal.default_int_handler)


if __name__ == "__main__":
    sys.exit(main())
