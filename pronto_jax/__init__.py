"""pronto_jax: PRONTO trajectory optimisation in JAX for marine vehicles.

Importing this package enables float64 in JAX (``jax_enable_x64``): every
array in a solve is double precision.  It also keeps compiled programs in a
persistent cache (``PRONTO_JAX_CACHE``), sets ``EQX_ON_ERROR=nan`` unless
already set (so that the cached programs carry no host callbacks) and, unless
``PRONTO_JAX_FAST_COMPILE=0``, adds ``--xla_llvm_disable_expensive_passes=true``
to ``XLA_FLAGS`` (see :func:`_fast_compile`).
"""
import os as _os


#: XLA flags for a shorter CPU compile, each with the same warm solve time (pronto-bench).
FAST_COMPILE_FLAGS = (
    # LLVM's expensive optimisation passes: most of the compile of a solve's many small loops
    "--xla_llvm_disable_expensive_passes=true",
    # XLA's classic loop emitters instead of the newer fusion emitters: a shorter compile still
    "--xla_cpu_use_fusion_emitters=false",
)


def _fast_compile():
    """Set :data:`FAST_COMPILE_FLAGS` in ``XLA_FLAGS`` for XLA's CPU compiler.

    A solve is one large program of many small loops; on the CPU, XLA spends most
    of its compile time in LLVM, in optimisations that do not speed up loops of
    small matrix steps.  With these flags the compile takes a fraction of the
    default's and the warm solve is as fast (``pronto-bench`` measures both,
    BENCHMARKS.md).  Takes effect only when the
    package is imported before JAX's first computation (XLA reads its flags once);
    ``PRONTO_JAX_FAST_COMPILE=0`` turns them off, and a flag the user set in
    ``XLA_FLAGS`` (either value) wins over ours.
    """
    if _os.environ.get("PRONTO_JAX_FAST_COMPILE", "1").lower() in ("0", "off", "false", "no"):
        return
    flags = _os.environ.get("XLA_FLAGS", "")
    for flag in FAST_COMPILE_FLAGS:
        if flag.split("=")[0] not in flags:
            flags = (flags + " " + flag).strip()
    _os.environ["XLA_FLAGS"] = flags


_fast_compile()

# equinox (under diffrax) reports run-time errors through host callbacks unless told
# otherwise; executables with host callbacks are never written to the persistent
# compilation cache.  Errors inside a solve are reported as statuses here instead.
_os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _enable_compilation_cache():
    """Keep compiled solves on disk so that a new process skips the XLA compile.

    ``PRONTO_JAX_CACHE`` names the folder (default ``~/.cache/pronto_jax/xla``);
    set it to ``off`` to disable.  A user who configured JAX's cache keeps theirs.
    """
    where = _os.environ.get("PRONTO_JAX_CACHE", _os.path.join(_os.path.expanduser("~"), ".cache", "pronto_jax", "xla"))
    if where.lower() in ("off", "0", "none", "") or jax.config.jax_compilation_cache_dir:
        return
    try:
        _os.makedirs(where, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", where)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except OSError:  # an unwritable home: compile every time
        pass


_enable_compilation_cache()

from pronto_jax.core.barrier import barrier, hockey_stick  # noqa: E402
from pronto_jax.core.discretize import INTEGRATORS  # noqa: E402
from pronto_jax.core.options import Options  # noqa: E402
from pronto_jax.core.problem import Problem  # noqa: E402
from pronto_jax.core.descent import DirectionKind  # noqa: E402
from pronto_jax.core.solution import STATUS_NAMES, History, Solution, Status, status_name  # noqa: E402
from pronto_jax.core.solver import solve  # noqa: E402
from pronto_jax.diff.sensitivity import solve_differentiable  # noqa: E402
from pronto_jax.diff import free_sensitivity as _free_rules  # noqa: E402,F401  (registers the free-parameter rules)
from pronto_jax.diff.batch import solve_batch, stack_problems  # noqa: E402

__all__ = ["Problem", "Options", "Solution", "History", "solve", "solve_differentiable",
           "solve_batch", "stack_problems", "barrier", "hockey_stick",
           "RK4", "INTEGRATORS", "Status", "DirectionKind", "STATUS_NAMES", "status_name"]
__version__ = "0.1.0"


def __getattr__(name):
    """``RK4`` (:mod:`pronto_jax.core.discretize`) on first use: it imports diffrax."""
    if name == "RK4":
        from pronto_jax.core.discretize import _rk4_class

        return _rk4_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
