"""Compile the common mission programs ahead of time (``pronto-jax warmup``).

A mission's first solve in a fresh process compiles its program, which takes far longer than
solving it (BENCHMARKS.md, time to plan).  The compiled program is kept on disk
(:mod:`pronto_jax.runtime.exec_cache`, inside ``PRONTO_JAX_CACHE``), so only the first mission of
each *shape* pays.  The shape is the number of vehicles, the obstacle bucket (0, 1, 4,
8, 16, 32: :func:`pronto_jax.missions.build.obstacle_bucket`), whether vehicles keep apart,
a formation leader, the current's kind, the grid ``N``, the objective's solver options
(minimum energy, or the capped iterations of a minimum-time search) and the tuning.
:func:`programs` lists those of the requested shapes with the default tuning; compiling
them is all :func:`warm` does (nothing is solved).
"""
from __future__ import annotations

import itertools
import time
from typing import Callable, Iterable, NamedTuple, Optional

CURRENTS = ("none", "uniform", "shear_tanh")
OBJECTIVES = ("energy", "time")


class Program(NamedTuple):
    """What one mission shape compiles: a label and either a ``(jitted function, args,
    static args)`` triple or, for a single plan, :func:`pronto_jax.missions.programs.single_program`'s
    list (solve and verification, after a coarse solve for a minimum-energy plan: the warm
    plans of a shape warmed up take the coarse-to-fine start)."""

    label: str
    fn: Callable  # None for a single plan's pair (in ``chain``)
    args: tuple
    static: dict
    chain: Optional[list] = None


def _current(kind: str):
    from pronto_jax.ocean.currents import Current

    return {"none": Current.none, "uniform": lambda: Current.uniform(0.1, 0.0),
            "shear_tanh": lambda: Current.shear_tanh(-0.8)}[kind]()


def _positive_ints(name, values, *, low):
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{name}: expected integers >= {low}, got {v!r}")
        out.append(v)
    if not out:
        raise ValueError(f"{name}: expected at least one value")
    return tuple(dict.fromkeys(out))


def mission_of(n_vehicles: int, n_obstacles: int, *, N: int, current: str = "none", objective: str = "energy"):
    """A mission of that shape, default tuning: vehicles side by side 10 m apart crossing
    40 m, keeping 3 m apart, obstacles far from their paths (only their number matters)."""
    import math

    from pronto_jax.missions.spec import Mission, Obstacle, Vehicle

    vehicles = tuple(Vehicle((40.0, 10.0 * i, math.pi), (0.0, 10.0 * i, math.pi)) for i in range(n_vehicles))
    obstacles = tuple(Obstacle((20.0 + 3.0 * k, -50.0), 1.0, 0.5) for k in range(n_obstacles))
    return Mission(vehicles=vehicles, objective=objective, T=33.0, T_bounds=(16.0, 30.0), N=N,
                   current=_current(current), obstacles=obstacles,
                   vehicle_distance=3.0 if n_vehicles > 1 else None, name="warmup")


def programs(vehicles: Iterable[int] = (1, 2, 3), obstacles: Iterable[int] = (0, 1, 4), N: int = 500,
             currents: Iterable[str] = ("none", "shear_tanh"), objectives: Iterable[str] = OBJECTIVES,
             strategy: str = "auto", batch: Optional[int] = None) -> list:
    """The :class:`Program` s that missions of these shapes compile on this machine: for each
    number of vehicles, obstacle count (one per bucket), current kind and objective, the
    verified solve of a minimum-energy plan with its coarse-to-fine start, and for a minimum-time
    one the free-time solve with its coarse start (``strategy`` ``"auto"`` or ``"free"``: what
    :func:`pronto_jax.missions.solve_mission` runs, a multi-start's sweep included) or the
    steps of a search over T (``"bisect"``, ``"batch"`` with ``batch``: those of
    :func:`pronto_jax.missions.mintime.solve_time`).

    Raises ``ValueError`` naming the argument for bad input, or for a grid too large for
    this machine's memory.
    """
    from pronto_jax.missions import build, mintime, plan

    vehicles = _positive_ints("vehicles", list(vehicles), low=1)
    obstacles = _positive_ints("obstacles", list(obstacles), low=0)
    if isinstance(N, bool) or not isinstance(N, int) or N < 2:
        raise ValueError(f"N: expected an integer >= 2, got {N!r}")
    currents, objectives = tuple(dict.fromkeys(currents)), tuple(dict.fromkeys(objectives))
    for name, got, allowed in (("currents", currents, CURRENTS), ("objectives", objectives, OBJECTIVES)):
        bad = [c for c in got if c not in allowed]
        if bad or not got:
            raise ValueError(f"{name}: expected some of {', '.join(allowed)}, got {', '.join(map(str, got)) or 'none'}")
    how = "free" if strategy in ("auto", "free") else plan.search_strategy(strategy)
    batch = plan.DEFAULT_BATCH if batch is None else batch
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 2:
        raise ValueError(f"batch: expected an integer >= 2, got {batch!r}")
    buckets = list(dict.fromkeys(build.obstacle_bucket(n) for n in obstacles))
    out = []
    for V, O, cur, obj in itertools.product(vehicles, buckets, currents, objectives):
        m = mission_of(V, O, N=N, current=cur, objective=obj)
        label = f"{V} vehicle{'s' if V > 1 else ''}, {O} obstacles, current {cur}, {obj}"
        if obj == "time" and how == "batch":
            build.check_memory(m, batch=batch)
            import numpy as np

            fn, args, static = plan.batch_program(m, np.linspace(*m.T_bounds, batch))
            label += f" (batch of {batch})"
        elif obj == "time" and how == "free":
            build.check_memory(m)
            out.append(Program(label, None, (), {}, mintime.free_time_programs(m, coarse=True)[1]))
            continue
        else:
            build.check_memory(m)
            out.append(Program(label, None, (), {}, plan.single_program(m, m.T, objective=obj, search=obj == "time",
                                                                        coarse=True if obj == "energy" else None)))
            continue
        out.append(Program(label, fn, args, static))
    return out


def warm(progs, progress: Optional[Callable] = None) -> dict:
    """Compile (or find already compiled) every program; ``progress(k, n, program, seconds)``
    after each.  Returns counts and seconds: ``compiled``, ``cached``, ``seconds``."""
    from pronto_jax.runtime import exec_cache

    counts = dict(compiled=0, cached=0, seconds=0.0, folder=exec_cache.cache_dir())
    t0 = time.perf_counter()
    from pronto_jax.missions import plan

    for k, p in enumerate(progs):
        before = exec_cache.STATS["compiled"]
        if p.chain is not None:
            *_, seconds = plan.prepare_single(p.chain)
        else:
            _, seconds = exec_cache.compiled(p.fn, p.args, p.static)
        counts["compiled" if exec_cache.STATS["compiled"] > before else "cached"] += 1
        if progress is not None:
            progress(k + 1, len(progs), p, seconds)
    counts["seconds"] = time.perf_counter() - t0
    return counts
