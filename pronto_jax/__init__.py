"""pronto_jax: PRONTO trajectory optimisation in JAX for marine vehicles.

Importing this package does three things, all before JAX's first computation
(:mod:`pronto_jax.runtime.setup`): it enables float64 (``jax_enable_x64``; every array
of a solve is double precision); unless ``PRONTO_JAX_FAST_COMPILE=0``, it adds XLA's
shorter-compile CPU flags to ``XLA_FLAGS`` (:data:`FAST_COMPILE_FLAGS`; a flag the user set
wins); and it sets ``OPENBLAS_NUM_THREADS=1`` unless the user set it (JAX's CPU LAPACK calls,
the sweeps' small per-step factorisations, gain nothing from OpenBLAS's threads: a fleet's
sweep ran several times slower with two; SciPy's linear algebra in the same process runs one
thread too, and a user who wants more sets the variable before the import).  The on-disk compilation cache and the rest are :func:`configure`, which the
applications and the mission layer call when they need it.

The layers, lowest first: :mod:`.runtime` (files, the executable cache), :mod:`.core` (the
solver), :mod:`.diff` (derivatives of optima, batches), :mod:`.ocean`, :mod:`.vehicles`,
:mod:`.missions`, :mod:`.app` (command line, figures, re-planning).
"""
from pronto_jax.runtime.setup import FAST_COMPILE_FLAGS, configure, fast_compile as _fast_compile
from pronto_jax.runtime.setup import single_thread_blas as _single_thread_blas

_fast_compile()
_single_thread_blas()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from pronto_jax.core.barrier import barrier, hockey_stick  # noqa: E402
from pronto_jax.core.discretize import INTEGRATORS  # noqa: E402
from pronto_jax.core.options import Options  # noqa: E402
from pronto_jax.core.problem import Problem  # noqa: E402
from pronto_jax.core.descent import DirectionKind  # noqa: E402
from pronto_jax.core.solution import STATUS_NAMES, History, Solution, Status, status_name  # noqa: E402
from pronto_jax.core.solver import solve  # noqa: E402
from pronto_jax.diff.sensitivity import solve_differentiable  # noqa: E402
from pronto_jax.diff.batch import solve_batch, stack_problems  # noqa: E402

__all__ = ["configure", "Problem", "Options", "Solution", "History", "solve", "solve_differentiable",
           "solve_batch", "stack_problems", "barrier", "hockey_stick",
           "RK4", "INTEGRATORS", "Status", "DirectionKind", "STATUS_NAMES", "status_name"]
__version__ = "0.1.0"


def __getattr__(name):
    """``RK4`` (:mod:`pronto_jax.core.discretize`) on first use: it imports diffrax."""
    if name == "RK4":
        from pronto_jax.core.discretize import _rk4_class

        return _rk4_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
