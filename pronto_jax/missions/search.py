"""The one search over the final time that is left: :func:`bisect_search` over a function
``at(T)`` (a plain plan's, a multi-start's and a route's), and the choice of strategy."""
from __future__ import annotations

import jax
import numpy as np

SEARCH_STRATEGIES = ("free", "auto", "batch", "bisect")
#: Final times per batch of a minimum-time search (and its resolution: range / ((batch − 1) batch)).
DEFAULT_BATCH = 12


def no_valid_plan(lo, hi, why):
    return f"no valid plan for T in [{lo:g}, {hi:g}] s; showing T = {hi:g} s ({why})"


def lower_bound_note(lo):
    return f" (the lower bound {lo:g} s is already valid: the minimum time may be lower)"


def search_strategy(strategy: str = "auto") -> str:
    """The T-search strategy that ``strategy`` stands for on this machine.

    ``"free"`` (no search: T is a decision variable, :mod:`.mintime`) stands for itself;
    ``"auto"`` is ``"bisect"`` when JAX runs on the CPU and ``"batch"`` on an
    accelerator.  On a CPU a ``vmap``-ed batch costs the sum of its members (the
    arithmetic of every member is done, and the batch runs as long as its slowest
    member): a bisection to the same resolution is about three times faster there
    (``pronto-bench``, case ``example1-time``).  On a GPU the members run in parallel.
    """
    if strategy not in SEARCH_STRATEGIES:
        raise ValueError(f"strategy: expected one of {', '.join(map(repr, SEARCH_STRATEGIES))}, got {strategy!r}")
    if strategy == "auto":
        return "bisect" if jax.default_backend() == "cpu" else "batch"
    return strategy


def bisect_search(at, lo: float, hi: float, batch: int):
    """The smallest ``T`` in ``[lo, hi]`` at which ``at(T) -> (found, ok)`` is ok, as
    ``(T, found at T, outcome)``: ``batch`` values of T from ``lo`` upwards to the first ok one
    (validity need not be monotone over the whole range: a very long T can fail to converge),
    then bisection of the bracket ``(last not ok, first ok]`` down to the resolution
    ``(hi − lo) / ((batch − 1) batch)``, taking validity as monotone inside it.  ``outcome``:
    ``"found"``, ``"at lower bound"`` (``lo`` itself is ok: the minimum may be lower) or
    ``"none"`` (no T is ok: ``hi`` and what ``at(hi)`` found).  The one search of the missions:
    :func:`solve_time`'s bisection, the multi-start's and a route's (:mod:`.multistart`,
    :mod:`.route`)."""
    resolution = (hi - lo) / ((batch - 1) * batch)
    Ts = np.linspace(lo, hi, batch)
    for i, T in enumerate(Ts):
        found, ok = at(float(T))
        if ok:
            break
    else:
        return float(Ts[-1]), found, "none"
    if i == 0:
        return float(lo), found, "at lower bound"
    bad, good = float(Ts[i - 1]), float(Ts[i])
    while good - bad > resolution * (1 + 1e-9):
        mid = 0.5 * (bad + good)
        out, ok = at(mid)
        if ok:
            good, found = mid, out
        else:
            bad = mid
    return good, found, "found"


def searched_result(search, done, lo: float, hi: float):
    """``done(T, found)`` (a MissionResult) of a :func:`bisect_search` outcome, its message saying
    when no T was valid or the lower bound already was."""
    T, found, outcome = search
    res = done(T, found)
    if outcome == "none":
        res.message = no_valid_plan(lo, hi, res.message)
    elif outcome == "at lower bound":
        res.message += lower_bound_note(lo)
    return res


