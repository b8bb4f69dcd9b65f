"""The compiled programs of a mission plan, and running them.

A single plan is two or three programs (:func:`single_program`): the solve (or a coarse solve
and the full-grid solve from it) and the verification (:func:`check`: the re-simulation under
the plan's feedback law, with saturating thrusters, and the figures of merit of
:mod:`pronto_jax.missions.result`).  They are compiled (or loaded from the executable cache,
:mod:`pronto_jax.runtime.exec_cache`) together, each traced while the one before compiles
(:func:`prepare_single`, :func:`start_single`), and run one after the other (:func:`run_single`).
"""
from __future__ import annotations

import functools
import os
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.runtime import exec_cache
from pronto_jax.core import free, solver, verify
from pronto_jax.core.solver import solve
from pronto_jax.core.verify import resimulate
from pronto_jax.missions import build
from pronto_jax.missions.result import RESIM_SAMPLES, plan_metrics
from pronto_jax.missions.spec import Mission

def check(structure, problem, sol):
    """Re-simulate a plan under its feedback law with saturating thrusters, and measure it."""
    if problem.free is not None:  # verify the plan of the optimal free parameters (T*)
        problem = free.with_theta(problem, jnp.stack([sol.theta[nm] for nm in free.names(problem)]))
    vp = problem.params["vehicles"]  # per-vehicle limits, both propellers of a vehicle alike
    lo, hi = jnp.repeat(vp.n_min, build.NU), jnp.repeat(vp.n_max, build.NU)
    resim = resimulate(problem, sol, samples_per_step=RESIM_SAMPLES, input_bounds=(lo, hi), reference="hermite")
    return resim, plan_metrics(structure, problem, sol, resim)


def solve_and_check(structure, problem, guess, options):
    """Solve, re-simulate under the plan's feedback law with saturating thrusters, and measure."""
    sol = solve(problem, guess, options=options)
    return (sol, *check(structure, problem, sol))




# -- solving -------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("structure", "options"))
def single_jit(problem, guess, *, structure, options):
    """One solve + verification (the minimum-energy plan, and each step of a bisection)."""
    TRACE_COUNT["single"] += 1
    return solve_and_check(structure, problem, guess, options)


@functools.partial(jax.jit, static_argnames=("options",))
def solve_program(problem, guess, pruning, *, options):
    """One solve: the first of the two programs of a single plan (:func:`single_program`).
    ``pruning``: a :class:`pronto_jax.core.solver.Pruning` with room for :data:`PRUNE_REFS`
    starts (traced; :func:`no_pruning` for a plan's own solve), so that a multi-start's early
    pruning runs the single plan's executable."""
    TRACE_COUNT["single"] += 1
    return solve(problem, guess, options=options, pruning=pruning)


#: Reference starts a multi-start's early pruning compares a start with (solver.Pruning).
PRUNE_REFS = 2


def no_pruning(problem, options) -> solver.Pruning:
    """The pruning of :func:`solve_program` that prunes nothing."""
    return solver.no_pruning(problem, options, PRUNE_REFS)


@functools.partial(jax.jit, static_argnames=("options",))
def refine_program(problem, coarse, guess, *, options):
    """The full-grid solve from a coarse one (:func:`pronto_jax.core.solver.refine`; from ``guess`` if
    the coarse one failed): the second of the three programs of a single plan with a
    coarse-to-fine start (:func:`single_program`)."""
    TRACE_COUNT["single"] += 1
    return solver.refine(problem, coarse, guess, options=options)


@functools.partial(jax.jit, static_argnames=("structure",))
def check_program(problem, sol, *, structure):
    """The verification of a solved plan: the second program of a single plan.  Apart from the
    solve so that the two compile at once (in two threads), and so that it is shared by the
    minimum-energy and minimum-time solves of a structure (it takes no solver options)."""
    return check(structure, problem, sol)


@functools.partial(jax.jit, static_argnames=("structure", "options"))
def batch_jit(problem, Ts, gx, gu, *, structure, options):
    """vmap over T of solve + verification: one compiled computation for a whole batch."""
    TRACE_COUNT["batch"] += 1

    def one(T, x, u):
        return solve_and_check(structure, problem.replace(T=T), (x, u), options)

    return jax.vmap(one)(Ts, gx, gu)


#: Times each mission program has been traced (to be compiled), for tests: a search must trace
#: its program once, not once per final time.
TRACE_COUNT = {"single": 0, "batch": 0}


def compiled(fn, args, static):
    """An ahead-of-time compiled ``fn`` for these argument shapes: from this process, from the
    executable cache on disk (:mod:`pronto_jax.runtime.exec_cache`: no tracing), or compiled now.

    Returns ``(executable, seconds spent getting it now)`` (0 when already in this process),
    so that results can report compile and solve time separately.
    """
    return exec_cache.compiled(fn, args, static)


def single_program(mission: Mission, T: float, *, x0=None, goals=None, guess=None, objective: str = "energy",
                   search: bool = False, coarse: Optional[bool] = None):
    """The programs of one plan of ``mission`` at ``T``, each ``(program, args, static)``: the
    solve and the verification, and before them, with a coarse-to-fine start, the coarse solve
    (the solve is then :func:`pronto_jax.core.solver.refine` of its solution).  A program after the
    first takes ``(problem, the previous program's output)``; its ``args`` hold ``None`` there
    (:func:`prepare_single` fills in the shapes).  What :func:`solve_energy` (``search=False``)
    and each step of a bisection (``search=True``) compile.

    ``coarse``: the coarse-to-fine start, for a plan that is not a search's on a grid long
    enough for it (:func:`build.coarse_factor`).  ``True``: always (``pronto-jax warmup``
    compiles these programs); ``False``: never, the full grid from the guess; ``None`` (the
    default): once its programs are compiled, in this process or on disk
    (:func:`coarse_ready`), and the full grid from the guess until then.  The coarse start
    makes a warm solve faster but costs a third program to compile, the coarse solve
    (BENCHMARKS.md, coarse-to-fine plans): the first plan of a mission's shape in a fresh process,
    with an empty cache, is not kept waiting for a program that only its later solves gain from.
    Both starts reach the full grid's optimum to the solver's tolerance (``Options.tol``:
    Example 1's energy to 2e-7), not to the last digit.
    """
    if coarse is not None and not isinstance(coarse, bool):
        raise ValueError(f"coarse: expected None, True or False, got {coarse!r}")
    st = build.structure_of(mission)
    prob = build.build_problem(mission, T, x0=x0, objective=objective, goals=goals)
    g = build.guess(mission, T, x0=x0, goals=goals) if guess is None else guess
    opts = build.options(mission, search=search)
    c = 1 if search or not isinstance(g, tuple) or coarse is False \
        else build.coarse_factor(mission, T=T, x0=x0, goals=goals)
    check = (check_program, (prob, None), dict(structure=st))
    direct = [(solve_program, (prob, g, no_pruning(prob, opts)), dict(options=opts)), check]
    if c == 1:
        return direct
    pc, gc = solver.coarse_problem(prob, g, c)
    chain = [(solve_program, (pc, gc, no_pruning(pc, opts)), dict(options=solver.coarse_options(opts))),
             (refine_program, (prob, None, g), dict(options=opts)), check]
    return chain if coarse or coarse_ready(chain) else direct


def coarse_ready(programs) -> bool:
    """Whether a coarse-to-fine plan's first program, the coarse solve, is compiled: in this
    process or on disk (:func:`pronto_jax.runtime.exec_cache.ready`; its full-grid solve compiled with
    it).  Checked before anything is traced, so a plan decides its start from the cache alone."""
    fn, args, static = programs[0]
    return exec_cache.ready(fn, args, static, options=program_options(programs, 0))


#: XLA options of the verification on the CPU: no LLVM optimisation.  It runs once per plan,
#: its compile once per shape: at level 0 its compile takes a third to a half less CPU and its
#: run a few milliseconds more (BENCHMARKS.md, start-up).  The solves keep XLA's default (at
#: level 0 they compile in half the time but run several times slower).
CHECK_CPU_OPTIONS = {"xla_backend_optimization_level": 0}


def program_options(programs, i: int) -> dict:
    """The XLA compiler options :func:`prepare_single` compiles ``programs[i]`` with, on the CPU.

    The verification: :data:`CHECK_CPU_OPTIONS`.  The last solve (the one before the
    verification), which finishes compiling last, alone: its LLVM code generation split
    across the cores (:func:`codegen_parts`; the programs compiled beside it generate theirs
    in one piece, :func:`pronto_jax.runtime.exec_cache.start`), so that the last stretch of the
    compile does not leave a core idle.
    """
    if jax.default_backend() != "cpu":
        return {}
    fn = programs[i][0]
    if fn is check_program:
        return dict(CHECK_CPU_OPTIONS)
    last_solve = max(j for j, p in enumerate(programs) if p[0] is not check_program)
    if i == last_solve and len(programs) > 1:
        return {"xla_cpu_parallel_codegen_split_count": codegen_parts()}
    return {}


def codegen_parts() -> int:
    """The pieces of the last solve's LLVM code generation (:func:`program_options`): the cores
    this process may use, at least 2 and at most 8 (more pieces cost more than they save)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 2
    return min(max(cores, 2), 8)


def prepare_single(programs):
    """The executables of :func:`single_program`'s programs and the seconds spent getting
    them, ``(*executables, seconds)``: each program is traced while the ones before compile
    in threads, all of them at once (about a third less wall time than one program holding
    the solve and the verification, on two cores)."""
    t0 = time.perf_counter()
    exes = [p.result()[0] for p in start_single(programs)]
    return (*exes, time.perf_counter() - t0)


def start_single(programs) -> list:
    """Start getting :func:`single_program`'s programs (:func:`prepare_single`): one
    :class:`pronto_jax.runtime.exec_cache.Pending` each, traced in turn while the ones before compile."""
    # diffrax (the verification's) imported and primed while the first program compiles alone:
    # its eager operations wait seconds for XLA's compile threads once two programs compile
    prime = verify.diffrax_ready if any(fn is check_program for fn, _, _ in programs) else None
    pending, prev = [], None
    for i, (fn, args, static) in enumerate(programs):
        if prev is not None:
            args = (args[0], prev.out_info, *args[2:])
        prev = exec_cache.start(fn, args, static, before_trace=prime if len(pending) == 1 else None,
                                options=program_options(programs, i))
        pending.append(prev)
    return pending


def run_single(programs):
    """Get the programs of :func:`single_program` and run them, each as soon as it is compiled
    (the coarse solve while the others still compile); ``(sol, resim, metrics), (compile
    seconds, run seconds)``: the run seconds are the programs' runs, the compile seconds the
    rest of the wall time until the last program was there."""
    t0 = time.perf_counter()
    pending = start_single(programs)
    (_, args0, _), (_, (prob, _), _) = programs[0], programs[-1]
    run_s = 0.0

    def run(p, *args):
        nonlocal run_s
        exe = p.result()[0]
        t = time.perf_counter()
        out = jax.block_until_ready(exe(*args))
        run_s += time.perf_counter() - t
        return out

    sol = run(pending[0], *args0)
    coarse_it = 0
    for p, (_, args, _) in zip(pending[1:-1], programs[1:-1]):  # the full-grid solve from the coarse one
        coarse_it += sol.iterations
        sol = run(p, prob, sol, *args[2:])
    pending[-1].result()  # the last program there: the rest is running
    compile_s = time.perf_counter() - t0 - run_s
    resim, mt = run(pending[-1], prob, sol)
    if len(pending) > 2:
        mt = dict(mt, coarse_iterations=coarse_it)
    return (sol, resim, mt), (compile_s, run_s)


def batch_program(mission: Mission, Ts, *, x0=None, goals=None, objective: str = "time", search: bool = True):
    """``(program, args, static)`` of the batched solves of ``mission`` at every T in ``Ts``
    (:func:`search_T`)."""
    st = build.structure_of(mission)
    prob = build.build_problem(mission, float(np.max(Ts)), x0=x0, objective=objective, goals=goals)
    gx, gu = jax.vmap(lambda T: build.guess(mission, T, x0=x0, goals=goals))(jnp.asarray(Ts))
    return batch_jit, (prob, jnp.asarray(Ts), gx, gu), dict(structure=st, options=build.options(mission, search=search))


