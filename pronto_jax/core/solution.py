"""The result of a solve: trajectory, status and per-iteration history (pytrees)."""
from __future__ import annotations

import dataclasses
import enum
from typing import Optional

import jax
import numpy as np


class Status(enum.IntEnum):
    """How a solve ended (``Solution.status``); ``Status.CONVERGED.message`` says it in words."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    LINE_SEARCH_FAILED = 2
    DIVERGED = 3
    INFEASIBLE = 4
    PRUNED = 5

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.CONVERGED: "converged: the Newton decrement fell below the tolerance",
    Status.MAX_ITERATIONS: "max_iterations: the iteration limit was reached before convergence",
    Status.LINE_SEARCH_FAILED: "line_search_failed: no step length gave sufficient decrease; the last good iterate is kept",
    Status.DIVERGED: "diverged: the trajectory became non-finite or left the divergence threshold; the last finite iterate is kept",
    Status.INFEASIBLE: "infeasible: converged, but a constraint is violated on the grid",
    Status.PRUNED: "pruned: stopped early (solver.Pruning): a barrier stage ended above its cost ceiling, or the iterate came to one of a start already solved; the iterate where it stopped is kept",
}

#: ``Status`` names in lower case, indexed by code.
STATUS_NAMES = tuple(s.name.lower() for s in Status)
STATUS_MESSAGES = tuple(s.message for s in Status)


def status_name(code) -> str:
    """Readable name of a status code (an int or a 0-d array)."""
    return STATUS_NAMES[int(code)]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class History:
    """Per-iteration records, arrays of length ``max_iter``; entries past
    ``Solution.iterations`` are NaN (step, cost, decrement, eps), False, -1 (direction)
    or 0 (trials).  ``stage_x`` and ``stage_cost``: per barrier stage, its last iterate and
    cost."""

    cost: jax.Array
    decrement: jax.Array  # −Dh·ζ/2
    step: jax.Array  # accepted γ (0 when the iteration changed the barrier stage or failed)
    second_order: jax.Array  # bool: Newton direction used
    direction: jax.Array  # 0 Newton, 1 regularised Newton, 2 Gauss-Newton, 3 first order (descent.DIRECTION_NAMES); -1 unused
    eps: jax.Array  # barrier weight in force
    trials: jax.Array  # int: projections the Armijo line search ran (0 when it did not run)
    # per barrier stage (S of the schedule), not per iteration: the stage's last iterate (N+1, n) and
    # its cost there, NaN for a stage not reached (a multi-start's references, solver.Pruning)
    stage_x: Optional[jax.Array] = None
    stage_cost: Optional[jax.Array] = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Solution:
    """A solved problem.

    t (N+1,) s; x (N+1, n); u (N, m); K (N, m, n) the regulator gains at the
    solution (the plan's feedback law ``u = u_k + K_k (α(t) − x)`` on
    ``[t_k, t_{k+1})``, α the plan's state curve; see ``verify.resimulate``);
    cost: the objective (with the final barrier terms); raw_cost: without them;
    status: an int code (``status_name``), converged: bool; iterations; history;
    theta: the optimal free parameters ``{name: value}`` of a problem with ``free``
    (``theta["T"]`` the final time: ``t`` is its grid), None otherwise.
    """

    t: jax.Array
    x: jax.Array
    u: jax.Array
    K: jax.Array
    cost: jax.Array
    raw_cost: jax.Array
    status: jax.Array
    converged: jax.Array
    iterations: jax.Array
    eps: jax.Array
    delta: jax.Array
    history: History
    theta: Optional[dict] = None  # the optimal free parameters {name: value} (Problem.free), else None

    @property
    def status_name(self):
        """Readable status (a string, or an array of strings for a batch)."""
        s = np.asarray(self.status)
        if s.ndim == 0:
            return STATUS_NAMES[int(s)]
        return np.vectorize(lambda c: STATUS_NAMES[int(c)])(s)

    @property
    def message(self) -> str:
        s = np.asarray(self.status)
        if s.ndim:
            raise ValueError("message: a batched Solution; index one element first")
        return STATUS_MESSAGES[int(s)]

    def __getitem__(self, i) -> "Solution":
        """Element ``i`` of a batched solution (from ``vmap``)."""
        return jax.tree.map(lambda a: a[i], self)
