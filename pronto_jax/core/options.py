"""Solver options: regulator weights, tolerances, line search, barrier continuation."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import numpy as np

from pronto_jax.core import discretize


@dataclasses.dataclass(frozen=True)
class Options:
    """Options of :func:`pronto_jax.solve` (keyword arguments with defaults).

    Regulator (projection operator) weights, each a scalar, a vector (diagonal)
    or a matrix; ``None`` is the identity:
        Q_r (n, n), R_r (m, m), P_r1 (n, n).
    Newton loop:
        tol: convergence when the Newton decrement ``−Dh·ζ/2 < tol`` at the last
            barrier stage; stage_tol for the earlier stages.
        max_iter: iterations in all (every stage together; the history length).
        polish_tol: ``None`` (default: off) or a tolerance below ``tol``: once the
            last stage has converged, keep taking Newton steps (at most
            ``solver.POLISH_MAX`` more) while the decrement is above
            ``polish_tol·max(1, |J|)``.  A solve stopped at ``tol`` is an optimum
            up to ``|ξ − ξ*| ~ √(2 λ)``; derivatives of the optimum taken there
            carry that error (relative errors of 1e-4 and more at ``tol = 1e-9``),
            so :func:`pronto_jax.solve_differentiable` polishes by default
            (``sensitivity.POLISH_TOL``).  A polish step that finds no decrease
            ends the solve, still converged.  Setting it compiles the loop with
            the polish test in it (another program than the unpolished solve's,
            whose iterates it leaves untouched).
        stage_advance: a barrier stage before the last also ends after a full Newton
            step (γ = 1) taken from a decrement below ``stage_advance`` times the
            stage's tolerance (10, the default; 0: off): from there Newton's quadratic
            convergence puts the next decrement below the tolerance, and the iteration
            that would only have found that out is saved (one per stage).
    Armijo line search: armijo_c (0.4), armijo_beta (0.7), max_backtracks (40).
    Barrier continuation (only for problems with constraints): ``eps`` and
    ``delta`` shrink geometrically from ``*_start`` to ``*_end`` over
    ``barrier_stages`` stages (a geometric sequence, :func:`barrier.schedule`), each stage
    warm-started from the last. The optimum is that of the final ``eps_end``,
    ``delta_end`` barrier problem.
        first_stage: the continuation stage to start from (0, the default: the
            first; −1: the last — for a warm start from a converged solution of a
            nearby problem, e.g. in an outer optimisation loop or a re-plan).
        coarse: coarse-to-fine start (1, the default: off).  With ``coarse = k``
            (a factor of ``N`` leaving at least 2 steps) the problem is first solved
            on the grid of ``N / k`` steps (the guess averaged onto it, the whole
            barrier continuation), and its solution, interpolated back (states
            linearly, inputs held), starts the solve on the full grid at the last
            barrier stage; a coarse solve that did not converge starts the full
            continuation instead.  The optimum is the full grid's, as without it;
            most of the iterations run on the cheaper grid.  Whether it pays depends
            on the problem: it saves the iterations the full grid would spend far
            from the optimum, and costs the coarse solve and one more compiled
            program; when the full grid still needs many iterations after the
            interpolated start, or a grid too coarse to resolve the mission sends
            the full solve back through the continuation, it costs more than it
            saves (``pronto-bench`` compares both on the reference cases,
            BENCHMARKS.md).  ``iterations`` and the history are those of the full grid.
        divergence_threshold: an iterate with ``|x| >`` this is treated as diverged.
        integrator: "rk4" (default), "tsit5", "heun", "euler" or a diffrax.AbstractERK.
    """

    Q_r: Any = None
    R_r: Any = None
    P_r1: Any = None
    tol: float = 1e-9
    stage_tol: float = 1e-4
    max_iter: int = 100
    polish_tol: Optional[float] = None
    stage_advance: float = 10.0
    armijo_c: float = 0.4
    armijo_beta: float = 0.7
    max_backtracks: int = 40
    eps_start: float = 1.0
    eps_end: float = 1e-3
    delta_start: float = 0.5
    delta_end: float = 1e-2
    barrier_stages: int = 4
    first_stage: int = 0
    coarse: int = 1
    divergence_threshold: float = 1e10
    integrator: Any = "rk4"

    def __post_init__(self):
        def positive(name, lo=0.0, hi=math.inf, open_hi=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
            ok = ok and math.isfinite(float(v)) and lo < float(v) and (float(v) < hi if open_hi else float(v) <= hi)
            if not ok:
                raise ValueError(f"Options.{name}: expected a finite number in ({lo}, {hi}{')' if open_hi else ']'}, got {v!r}")

        for name in ("tol", "stage_tol", "eps_start", "eps_end", "delta_start", "delta_end", "divergence_threshold"):
            positive(name)
        positive("armijo_c", 0.0, 1.0, open_hi=True)
        positive("armijo_beta", 0.0, 1.0, open_hi=True)
        if self.polish_tol is not None:
            positive("polish_tol")
        v = self.stage_advance
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(v)) or float(v) < 0:
            raise ValueError(f"Options.stage_advance: expected a finite number >= 0, got {v!r}")
        for name in ("max_iter", "max_backtracks", "barrier_stages", "coarse"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"Options.{name}: expected a positive integer, got {v!r}")
        if isinstance(self.first_stage, bool) or not isinstance(self.first_stage, (int, np.integer)) \
                or not -self.barrier_stages <= self.first_stage < self.barrier_stages:
            raise ValueError(f"Options.first_stage: expected an integer in [-{self.barrier_stages}, "
                             f"{self.barrier_stages - 1}], got {self.first_stage!r}")
        discretize.tableau(self.integrator)  # validates the integrator

    def replace(self, **changes) -> "Options":
        return dataclasses.replace(self, **changes)

    def weight(self, name: str, size: int) -> np.ndarray:
        """The weight ``name`` as a symmetric positive definite ``(size, size)`` matrix."""
        w = getattr(self, name)
        if w is None:
            return np.eye(size)
        a = np.asarray(w, dtype=float)
        if a.ndim == 0:
            a = a * np.eye(size)
        elif a.ndim == 1:
            if a.shape[0] != size:
                raise ValueError(f"Options.{name}: expected {size} diagonal entries, got {a.shape[0]}")
            a = np.diag(a)
        elif a.shape != (size, size):
            raise ValueError(f"Options.{name}: expected shape ({size}, {size}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Options.{name}: expected finite entries")
        a = 0.5 * (a + a.T)
        if np.linalg.eigvalsh(a).min() <= 0:
            raise ValueError(f"Options.{name}: expected a positive definite weight")
        return a

    def schedules(self, has_constraints: bool):
        """Barrier ``(eps (S,), delta (S,))`` for each continuation stage."""
        from pronto_jax.core.barrier import schedule

        stages = self.barrier_stages if has_constraints else 1
        return (schedule(self.eps_start, self.eps_end, stages),
                schedule(self.delta_start, self.delta_end, stages))
