"""What a process of pronto_jax sets up: float64, XLA's compile flags, the on-disk caches.

``import pronto_jax`` does two things, both because they must come before JAX's first
computation:

* ``jax_enable_x64`` (every array of a solve is float64);
* :data:`FAST_COMPILE_FLAGS` added to ``XLA_FLAGS`` (:func:`fast_compile`): XLA reads its
  flags once, when its CPU client starts, and they only change how long a compile takes;
* one OpenBLAS thread for JAX's CPU LAPACK calls (:func:`single_thread_blas`) unless the user
  set ``OPENBLAS_NUM_THREADS``.

Everything else is :func:`configure`, which the applications call (``pronto-jax``,
``python -m pronto_jax.app.main``, ``pronto-bench``) and the mission layer calls before it
compiles its first program (:func:`pronto_jax.runtime.exec_cache.start`): the persistent
compilation cache (``PRONTO_JAX_CACHE``), ``EQX_ON_ERROR=nan`` (equinox, under diffrax, reads
it when it is imported; executables with its host callbacks are never cached) and the
listener that counts JAX's cache hits.  A user of the bare core (``pronto_jax.solve``) calls
``pronto_jax.configure()`` for a disk cache of its compiles.
"""
from __future__ import annotations

import os
import sys

__all__ = ["FAST_COMPILE_FLAGS", "BLAS_THREADS", "fast_compile", "single_thread_blas", "enable_cache", "configure"]

#: XLA flags for a shorter CPU compile, each with the same warm solve time (pronto-bench).
FAST_COMPILE_FLAGS = (
    # LLVM's expensive optimisation passes: most of the compile of a solve's many small loops
    "--xla_llvm_disable_expensive_passes=true",
    # XLA's classic loop emitters instead of the newer fusion emitters: a shorter compile still
    "--xla_cpu_use_fusion_emitters=false",
)

_CONFIGURED = {"done": False, "cache": None}

#: Threads of the OpenBLAS under JAX's CPU LAPACK calls (SciPy's, loaded at JAX's start): the
#: solves call it for each step's small Cholesky factorisations and triangular solves (``linalg``:
#: above a few inputs), where more threads only wait for each other: with OpenBLAS's default (one
#: per core) the descent's LQ sweep of ten vehicles (n = 60, N = 250) took 153 ms of CPU, one
#: thread 28 ms; sixteen vehicles 1851 ms and 115 ms (BENCHMARKS.md, issue 30).
BLAS_THREADS = "1"


def single_thread_blas() -> None:
    """``OPENBLAS_NUM_THREADS`` = :data:`BLAS_THREADS` unless the user set it: OpenBLAS reads it
    when it is loaded, so this takes effect only before SciPy's linear algebra is first imported
    (``import pronto_jax`` calls it before it imports JAX); NumPy's own BLAS, if loaded before,
    keeps its threads."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", BLAS_THREADS)


def _off(value: str) -> bool:
    return value.lower() in ("0", "off", "false", "no", "none", "")


def fast_compile() -> None:
    """Add :data:`FAST_COMPILE_FLAGS` to ``XLA_FLAGS`` for XLA's CPU compiler.

    A solve is one large program of many small loops; on the CPU, XLA spends most of its
    compile time in LLVM, in optimisations that do not speed up loops of small matrix steps.
    With these flags the compile takes a fraction of the default's and the warm solve is as fast
    (``pronto-bench`` measures both).  Takes effect only before JAX's first computation (XLA
    reads its flags once); ``PRONTO_JAX_FAST_COMPILE=0`` turns them off, and a flag the user
    set in ``XLA_FLAGS`` (either value) wins over ours.
    """
    if _off(os.environ.get("PRONTO_JAX_FAST_COMPILE", "1")):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in FAST_COMPILE_FLAGS:
        if flag.split("=")[0] not in flags:
            flags = (flags + " " + flag).strip()
    os.environ["XLA_FLAGS"] = flags


def enable_cache(where=None):
    """Keep compiled programs on disk so that a new process skips the XLA compile.

    ``where`` (default ``PRONTO_JAX_CACHE``, else ``~/.cache/pronto_jax/xla``; ``off`` disables).
    A user who configured JAX's cache keeps theirs.  Returns the folder in use, or None.
    """
    import jax

    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    if where is None:
        where = os.environ.get("PRONTO_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "pronto_jax", "xla"))
    if _off(str(where)):
        return None
    try:
        os.makedirs(where, exist_ok=True)
    except OSError as err:  # an unwritable home: compile every time, and say so once
        print(f"pronto_jax: no compilation cache ({where}: {err.strerror}); every process compiles",
              file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", str(where))
    if jax.config.jax_persistent_cache_min_compile_time_secs == 1.0:  # JAX's default: not the user's
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return str(where)


def configure(*, cache=True) -> dict:
    """Set up this process for pronto_jax's applications (once; later calls return the same).

    ``cache``: the on-disk compilation cache (:func:`enable_cache`; a folder, True for the
    default, False for none).  Also sets ``EQX_ON_ERROR=nan`` unless set (before diffrax is
    imported) and registers the executable cache's hit counter.  Returns
    ``{"cache": folder or None}``.  (:func:`pronto_jax.runtime.exec_cache.start` calls it, then
    registers its counter of JAX's cache hits.)
    """
    if not (isinstance(cache, bool) or isinstance(cache, (str, os.PathLike))):
        raise ValueError(f"cache: expected True, False or a folder, got {cache!r}")
    if _CONFIGURED["done"]:
        return {"cache": _CONFIGURED["cache"]}
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    folder = enable_cache(None if cache is True else cache) if cache is not False else None
    _CONFIGURED.update(done=True, cache=folder)
    return {"cache": folder}
