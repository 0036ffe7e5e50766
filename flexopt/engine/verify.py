"""Dense verification of limits, one violation report, and the one refinement loop.

A constraint imposed at points is not a constraint on the interval. Every family therefore
evaluates each limited quantity on a grid denser than its constraint points, reports the worst
value per limit in one shape (:func:`limit_entry`), adds the local maxima that exceed a limit
(:func:`local_maxima`) to its constraint set, and solves again (:func:`refine`) until the check
passes, nothing new can be added, or the rounds run out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["local_maxima", "limit_entry", "Refined", "refine"]


def local_maxima(v: np.ndarray, threshold: float, max_points: int | None = None) -> np.ndarray:
    """Indices of the local maxima of ``v`` above ``threshold``, largest first (at most ``max_points``).

    Both ends count as candidates (a maximum may sit on the boundary of the interval).
    """
    v = np.asarray(v)
    interior = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:])) + 1
    cand = np.concatenate([[0, v.size - 1], interior]) if v.size > 1 else np.arange(v.size)
    cand = np.unique(cand)
    cand = cand[v[cand] > threshold]
    order = cand[np.argsort(-v[cand], kind="stable")]
    return order if max_points is None else order[:max_points]


def limit_entry(values: np.ndarray, times: np.ndarray, limit: float) -> dict:
    """The report of one limit: ``{"worst", "limit", "ratio", "at_s"}`` from ``|values|`` on ``times``."""
    a = np.abs(np.asarray(values, float))
    i = int(np.argmax(a))
    worst = float(a[i])
    return {"worst": worst, "limit": float(limit), "ratio": worst / float(limit), "at_s": float(times[i])}


@dataclass(frozen=True)
class Refined:
    """Outcome of :func:`refine`.

    Attributes
    ----------
    solution : object or None
        The last solve's answer (None when that solve left no usable point).
    report : object or None
        The last check's report (None when the last solve failed).
    rounds : int
        Solves made.
    refinements : int
        Checks that added constraints.
    converged : bool
        The last check passed.
    exhausted : bool
        The rounds ran out while the checks were still adding constraints.
    history : tuple of dict
        Per checked round: ``round`` and whatever the check put in its ``summary``.
    """

    solution: Any
    report: Any
    rounds: int
    refinements: int
    converged: bool
    exhausted: bool
    history: tuple


def refine(solve: Callable[[], Any], check: Callable[[Any], tuple[Any, bool, bool, dict]],
           max_rounds: int) -> Refined:
    """Solve, check densely, add what the check found, solve again.

    ``solve()`` returns an answer or None (no usable point: the loop stops). ``check(answer)``
    returns ``(report, passed, added, summary)``: whether every limit holds to its tolerance,
    whether it added constraints for the next solve, and a dict for the history. The loop ends
    when a check passes, when it adds nothing, or after ``max_rounds`` solves.
    """
    history, refinements = [], 0
    solution, report = None, None
    for rnd in range(1, max_rounds + 1):
        solution = solve()
        if solution is None:
            return Refined(None, None, rnd, refinements, False, False, tuple(history))
        report, passed, added, summary = check(solution)
        history.append({"round": rnd, **summary})
        refinements += bool(added)
        if passed or not added:
            return Refined(solution, report, rnd, refinements, passed, False, tuple(history))
    return Refined(solution, report, max_rounds, refinements, False, True, tuple(history))
