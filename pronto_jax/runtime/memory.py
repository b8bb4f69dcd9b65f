"""Will a solve fit in memory?  An estimate made before anything is built or compiled.

A solve keeps every array of its loop on the whole grid at once: the iterate and
the trial iterate, the linearisation, the Hessians, the Runge-Kutta stages and
the Riccati sweeps' outputs are all ``(N, …)``.  Its memory therefore grows
linearly in ``N``; the constant (JAX, the compiled program: a few hundred MB)
does not depend on the grid.  A grid too large for the machine would otherwise
run for tens of seconds and then fail inside XLA with an allocation error.

:func:`solve_bytes` counts the float64 values a solve holds per grid step
(:func:`step_floats`) and multiplies by :data:`XLA_FACTOR` for the copies and
temporaries XLA makes around them.  :func:`check_fits` compares the estimate with
the memory available now (:func:`available_bytes`) and raises ``ValueError``
naming ``N`` and both figures.  ``PRONTO_JAX_MEMORY_LIMIT`` overrides the
available memory (bytes, or with a unit: ``"64G"``, ``"512M"``) or turns the
check off (``"off"``).
"""
from __future__ import annotations

import math
import os
import re
from typing import Optional

__all__ = ["step_floats", "solve_bytes", "available_bytes", "check_fits", "format_bytes", "XLA_FACTOR"]

#: Peak memory over the float64 values counted by :func:`step_floats`.
#:
#: Calibrated by measuring: the peak resident set (``resource.getrusage(...).ru_maxrss``) of
#: a fresh process that solves and verifies a mission (``plan.solve_energy``, capped at 3
#: iterations: the loop's arrays do not grow with iterations) at N = 500 and at a large N
#: (20000 to 80000), on the CPU; the difference of the peaks over the difference of N is
#: the memory per step.  Example 1 (n = 6, m = 2, k = 2): 13.0 kB per step (12.7 kB for
#: ``pronto_jax.solve`` alone); Example 2 (k = 3): 13.8 kB; three vehicles of Example 4
#: flying abreast (n = 18, m = 6, k = 9, separable): 57.7 kB.  :func:`step_floats` counts
#: 5.5, 5.6 and 43.8 kB, so the peak is 2.4, 2.5 and 1.3 times the count; this factor
#: takes the largest, rounded up: the estimate is 1.1 to 2.1 times the measured peaks.
#: ``tests/test_reliability.py`` re-measures Example 1 (a slow test).
XLA_FACTOR = 2.75

_UNITS = {"": 1, "B": 1, "K": 10**3, "M": 10**6, "G": 10**9, "T": 10**12,
          "KI": 2**10, "MI": 2**20, "GI": 2**30, "TI": 2**40}
ENV = "PRONTO_JAX_MEMORY_LIMIT"


def step_floats(n: int, m: int, k: int = 0, stages: int = 4) -> int:
    """float64 values a solve holds per grid step: ``n`` states, ``m`` inputs, ``k`` constraints,
    ``stages`` Runge-Kutta stages (``z = n + m``).

    * trajectories: the iterate, the trial iterate of the line search, the projected
      curve, the direction, the guess and the costate: ``8 z``
    * linearisation ``A, B``: ``n z``; the RK stages and their Jacobians: ``stages (n + n z)``
    * running-cost, barrier and costate-weighted Hessians and their sum ``W``: ``3 z²``
    * constraint values and gradients: ``k (1 + z)``
    * the two Riccati sweeps (regulator and descent): ``P (n²)``, gain ``(m n)``, affine
      terms ``(z)``, each: ``2 (n² + m n + z)``
    * the verification's re-simulation (4 samples per step) and the plan's gains: ``4 n + m n``
    """
    z = n + m
    return (8 * z + n * z + stages * (n + n * z) + 3 * z * z + k * (1 + z)
            + 2 * (n * n + m * n + z) + 4 * n + m * n)


def solve_bytes(N: int, n: int, m: int, k: int = 0, *, stages: int = 4, batch: int = 1) -> int:
    """Estimated peak memory (bytes) of ``batch`` simultaneous solves on a grid of ``N`` steps,
    beyond the constant of JAX and the compiled program."""
    return int(math.ceil(XLA_FACTOR * 8 * step_floats(n, m, k, stages) * (N + 1) * batch))


def _parse_size(text: str) -> Optional[int]:
    """Bytes from ``"123"``, ``"64G"``, ``"1.5 GiB"``, ``"512MB"``; None for ``"off"``."""
    t = text.strip().upper()
    if t in ("OFF", "0", "NONE", "NO", "FALSE"):
        return None
    mt = re.fullmatch(r"([0-9]*\.?[0-9]+(?:E[+-]?[0-9]+)?)\s*([KMGT]I?)?B?", t)
    if mt is None:
        raise ValueError(f"{ENV}: expected a size such as 64G, 512M or 8000000000 (bytes), or off; got {text!r}")
    return int(float(mt.group(1)) * _UNITS[mt.group(2) or ""])


def _meminfo_available() -> Optional[int]:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _device_available() -> Optional[int]:
    """Free memory of the default accelerator (None on the CPU or when JAX cannot say)."""
    try:
        import jax

        if jax.default_backend() == "cpu":
            return None
        stats = jax.devices()[0].memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    except Exception:  # a backend without memory statistics: fall back to the host's
        pass
    return None


def available_bytes() -> Optional[int]:
    """Memory a solve may use now: ``PRONTO_JAX_MEMORY_LIMIT`` if set, else the free memory of
    the accelerator JAX computes on, else the host's ``MemAvailable``; None: do not check."""
    env = os.environ.get(ENV)
    if env is not None and env.strip():
        return _parse_size(env)
    dev = _device_available()
    return dev if dev is not None else _meminfo_available()


def format_bytes(b: float) -> str:
    """``61 GB``, ``2.3 GB``, ``350 MB`` (decimal units)."""
    if b >= 10e9:
        return f"{b / 1e9:.0f} GB"
    if b >= 1e9:
        return f"{b / 1e9:.1f} GB"
    return f"{max(b / 1e6, 1):.0f} MB"


def check_fits(N: int, n: int, m: int, k: int = 0, *, stages: int = 4, batch: int = 1) -> int:
    """Raise ``ValueError`` naming ``N`` when :func:`solve_bytes` exceeds :func:`available_bytes`.

    Returns the estimate (bytes).  Cheap: no array is made, nothing is compiled.
    """
    need = solve_bytes(N, n, m, k, stages=stages, batch=batch)
    have = available_bytes()
    if have is not None and need > have:
        what = "a solve" if batch == 1 else f"a batch of {batch} simultaneous solves"
        lower = "lower N" if batch == 1 else "lower N or the batch"
        raise ValueError(f"N = {N}: {what} needs about {format_bytes(need)} of memory, this machine has "
                         f"{format_bytes(have)} available; {lower} (or set {ENV})")
    return need
