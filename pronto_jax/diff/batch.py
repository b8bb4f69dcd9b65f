"""Batches of missions: ``vmap`` of the solve, split over every device JAX sees.

    problems = stack_problems([prob_a, prob_b, ...])     # one structure, stacked data
    sols = solve_batch(problems, guesses, options=opts)  # Solution with a leading batch axis

Problems in a batch share their *static* part (the functions, ``N``,
``n_inputs``, the hockey-stick mask and the structure of ``params``); their
*data* (``x0``, ``T``, every array in ``params``) is stacked along a new leading
axis.  The batch is padded to a multiple of the device count (by repeating the
last problem, so every padded solve is a real, well-posed one), laid out over a
1-D :class:`jax.sharding.Mesh` of the devices with a
``NamedSharding(mesh, PartitionSpec("batch"))``, solved by ``vmap(solve)`` on
each device's slice (``jax.shard_map``: no communication between devices, each
device's Newton loop stops when its own slice is done), and trimmed.

The same call runs on one CPU, one GPU, several GPUs, and several hosts: after
``jax.distributed.initialize(coordinator_address, num_processes, process_id)``
``jax.devices()`` lists the devices of every process, each process builds the
same batch, feeds only its own devices' slices
(``jax.make_array_from_callback``) and receives the whole result
(``multihost_utils.process_allgather``).  See docs/differentiable.md.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pronto_jax.core.options import Options
from pronto_jax.core.problem import Problem
from pronto_jax.core.solution import Solution
from pronto_jax.core.solver import solve

__all__ = ["stack_problems", "stack_guesses", "solve_batch", "batch_size", "pad_batch", "chunk_size", "AXIS",
           "CPU_CHUNK"]

#: The name of the batch axis of the device mesh.
AXIS = "batch"


def _shapes(tree):
    return [(np.shape(a), jnp.result_type(a)) for a in jax.tree.leaves(tree)]


def stack_problems(problems: Sequence[Problem]) -> Problem:
    """One Problem whose data leaves carry a leading batch axis.

    Every problem must have the same static part (functions, ``N``,
    ``n_inputs``, hockey-stick mask, the structure of ``params``) and leaves of
    the same shapes; a ``ValueError`` names the first one that differs.
    """
    problems = list(problems)
    if not problems:
        raise ValueError("problems: expected a non-empty sequence of pronto_jax.Problem")
    for i, p in enumerate(problems):
        if not isinstance(p, Problem):
            raise ValueError(f"problems[{i}]: expected a pronto_jax.Problem, got {type(p).__name__}")
    ref_def = jax.tree.structure(problems[0])
    ref_shapes = _shapes(problems[0])
    for i, p in enumerate(problems[1:], start=1):
        if jax.tree.structure(p) != ref_def:
            raise ValueError(
                f"problems[{i}]: its static part (dynamics/cost/constraint functions, N, n_inputs, "
                f"hockey_stick or the structure of params) differs from problems[0]; a batch shares one "
                f"compiled solve")
        shapes = _shapes(p)
        for j, (a, b) in enumerate(zip(shapes, ref_shapes)):
            if a[0] != b[0]:
                raise ValueError(f"problems[{i}]: data leaf {j} has shape {a[0]}, problems[0] has {b[0]}")
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *problems)


def _as_curve(g):
    if isinstance(g, Solution):
        return (g.x, g.u)
    if isinstance(g, list):
        return tuple(g)
    return g


def stack_guesses(guesses: Sequence):
    """Stack per-problem guesses (all inputs, all ``(x, u)`` pairs, or all Solutions)."""
    guesses = [_as_curve(g) for g in guesses]
    ref = jax.tree.structure(guesses[0])
    for i, g in enumerate(guesses):
        if jax.tree.structure(g) != ref:
            raise ValueError(f"guesses[{i}]: every guess of a batch must be of the same kind as guesses[0]")
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in a]), *guesses)


def batch_size(problems: Problem) -> int:
    """The leading (batch) dimension of a stacked Problem."""
    x0 = problems.x0
    if np.ndim(x0) != 2:
        raise ValueError(f"problems: expected a stacked Problem (x0 of shape (B, n)), got x0 of shape "
                         f"{np.shape(x0)}; use stack_problems")
    return int(np.shape(x0)[0])


def pad_batch(tree, size: int):
    """Pad every leaf's leading axis to ``size`` by repeating its last entry."""
    def pad(a):
        b = a.shape[0]
        if b == size:
            return a
        reps = jnp.repeat(a[-1:], size - b, axis=0)
        return jnp.concatenate([a, reps], axis=0)

    return jax.tree.map(pad, tree)


def _hashable(v):
    if v is None or isinstance(v, (str, int, float, bool)):
        return v
    a = np.asarray(v, dtype=float)
    return a.tolist() if a.ndim == 0 else tuple(map(tuple, a)) if a.ndim == 2 else tuple(a.tolist())


def _hashable_options(options: Options) -> Options:
    """Options with its weights as tuples (so that it can key a compile cache)."""
    try:
        hash(options)
        return options
    except TypeError:
        return dataclasses.replace(options, Q_r=_hashable(options.Q_r), R_r=_hashable(options.R_r),
                                   P_r1=_hashable(options.P_r1))


def _solve_one(problem, guess, options, differentiable):
    if differentiable:
        from pronto_jax.diff.sensitivity import solve_differentiable
        return solve_differentiable(problem, guess, options=options)
    return solve(problem, guess, options=options)


@functools.partial(jax.jit, static_argnames=("options", "mesh", "differentiable", "chunk"))
def _sharded(problems, guesses, *, options, mesh, differentiable, chunk=None):
    spec = PartitionSpec(AXIS)

    def local(p, g):  # one device's slice of the batch: vmap, or vmap-ped chunks one after another
        if chunk is None:
            return jax.vmap(lambda pi, gi: _solve_one(pi, gi, options, differentiable))(p, g)
        return jax.lax.map(lambda pg: _solve_one(pg[0], pg[1], options, differentiable), (p, g),
                           batch_size=chunk)

    return jax.shard_map(local, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)(
        problems, guesses)


def _is_traced(tree) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(tree))


def _place(tree, sharding):
    """Global arrays laid out by ``sharding``; each process supplies only its devices' slices."""
    def put(a):
        if isinstance(a, jax.core.Tracer):
            return jax.lax.with_sharding_constraint(a, sharding)
        host = np.asarray(a)
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    return jax.tree.map(put, tree)


def _gather(tree):
    """The whole of every global array on every process (a no-op with one process)."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils
    return multihost_utils.process_allgather(tree, tiled=True)


#: ``solve_batch(chunk="auto")``: members solved together on a CPU device (``None``: all).
CPU_CHUNK = 8


def chunk_size(chunk, devices) -> Optional[int]:
    """The chunk that ``solve_batch(chunk=...)`` uses on ``devices`` (``None``: no chunking)."""
    if chunk == "auto":
        return CPU_CHUNK if all(d.platform == "cpu" for d in devices) else None
    if chunk is None:
        return None
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk: expected 'auto', None or a positive integer, got {chunk!r}")
    return int(chunk)


def solve_batch(problems, guesses=None, *, options: Optional[Options] = None, devices=None,
                differentiable: bool = False, chunk="auto") -> Solution:
    """Solve a batch of problems that share one structure; the batch split over ``devices``.

    Args:
        problems: a stacked Problem (leading batch axis on ``x0``, ``T`` and every
            ``params`` leaf; see :func:`stack_problems`) or a list of Problems.
        guesses: ``None``, batched inputs ``u (B, N, m)``, a batched pair
            ``(x (B, N+1, n), u (B, N, m))``, a batched Solution, or a *list* of
            per-problem guesses (stacked here).
        options: one :class:`Options` for the whole batch.
        devices: the devices to split over (default ``jax.devices()``: every device
            of every process).  The batch is padded to a multiple of their number.
        differentiable: solve with :func:`pronto_jax.diff.sensitivity.solve_differentiable`
            (implicit gradients through the batch).
        chunk: how many members each device solves together (one ``vmap``); the
            chunks of a device run one after another (``jax.lax.map``) in the same
            compiled call.  ``"auto"`` (default): :data:`CPU_CHUNK` (8) on CPU devices,
            the whole slice on accelerators; ``None``: the whole slice; or an integer.
            On a CPU a ``vmap``-ped batch does every member's arithmetic and runs as
            long as its slowest member, and past a dozen or so members its arrays
            leave the caches, so the time per member grows with the batch; chunks
            keep each ``vmap`` small (``pronto-bench`` measures the chunk sizes,
            BENCHMARKS.md).  Each device's slice is padded to a multiple of the chunk.

    Returns a :class:`Solution` with a leading batch axis of size B (padding trimmed);
    ``sols[i]`` is the solution of problem ``i``.  With several processes every
    process receives the whole batch.
    """
    if isinstance(problems, (list, tuple)):
        problems = stack_problems(problems)
    if not isinstance(problems, Problem):
        raise ValueError(f"problems: expected a stacked pronto_jax.Problem or a list of them, got "
                         f"{type(problems).__name__}")
    B = batch_size(problems)
    if isinstance(guesses, list):
        if len(guesses) != B:
            raise ValueError(f"guesses: expected {B} guesses (one per problem), got {len(guesses)}")
        guesses = stack_guesses(guesses)
    guesses = _as_curve(guesses)
    for a in jax.tree.leaves(guesses):
        if np.ndim(a) < 1 or np.shape(a)[0] != B:
            raise ValueError(f"guesses: expected a leading batch axis of size {B}, got shape {np.shape(a)}")
    options = _hashable_options(Options() if options is None else options)
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices: expected at least one device")
    D = len(devices)
    per_device = math.ceil(B / D)
    c = chunk_size(chunk, devices)
    if c is not None and c >= per_device:  # one chunk: a plain vmap
        c = None
    if c is not None:
        per_device = c * math.ceil(per_device / c)  # whole chunks: one compiled vmap of c members
    size = D * per_device
    mesh = Mesh(np.array(devices), (AXIS,))
    sharding = NamedSharding(mesh, PartitionSpec(AXIS))
    problems_p, guesses_p = pad_batch((problems, guesses), size)
    problems_p, guesses_p = _place((problems_p, guesses_p), sharding)
    out = _sharded(problems_p, guesses_p, options=options, mesh=mesh, differentiable=bool(differentiable),
                   chunk=c)
    if not _is_traced(out):
        out = _gather(out)
    return jax.tree.map(lambda a: a[:B], out)
