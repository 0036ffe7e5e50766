"""The one minimum-time search: bracket the shortest feasible time, then close the bracket (bisection,
or regula falsi on a feasibility margin when the family has one).

Every family that has a minimum-time objective (output planning under limits, direct torque,
the flatness baseline) asks one question per candidate time ``t`` -- is there a design of length
``t`` that meets the limits? -- and hands it to :func:`search_minimum_time` as
``evaluate(t) -> (feasible, payload)``. The search keeps the bracket ``lo < hi`` with ``lo``
infeasible (or a proven lower bound) and ``hi`` feasible, and reports it as :class:`Bracket`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

__all__ = ["Bracket", "SearchFailed", "search_minimum_time"]


@dataclass(frozen=True)
class Bracket:
    """The final bracket of a minimum-time search.

    Attributes
    ----------
    lo, hi : float
        ``lo`` infeasible (or the proven lower bound when that is feasible itself, then
        ``lo == hi``), ``hi`` feasible: the answer [s].
    lo_value, hi_value : object
        The payloads ``evaluate`` returned at the two ends (``lo_value`` None when ``lo`` was a
        bound that was never evaluated).
    evaluations : int
        Calls of ``evaluate``.
    expansions : int
        Moves of a bracket end before the bisection.
    history : tuple of (t, feasible)
        Every evaluation in order.
    """

    lo: float
    hi: float
    lo_value: Any
    hi_value: Any
    evaluations: int
    expansions: int
    history: tuple


class SearchFailed(Exception):
    """No bracket was found: ``direction`` is ``"up"`` (no feasible time up to ``last``) or ``"down"``
    (feasible at every time tried down to ``last``); ``lo``, ``hi`` are the ends when it stopped.
    The families turn it into their typed error."""

    def __init__(self, direction: str, last: float, lo: float, hi: float | None):
        super().__init__(f"no bracket ({direction}), last time {last:.6g} s")
        self.direction, self.last, self.lo, self.hi = direction, last, lo, hi


def search_minimum_time(evaluate: Callable[[float], tuple[bool, Any]], lo: float, *, rel_tol: float,
                        hi: float | None = None, check_lo: bool = True, lo_is_bound: bool = False,
                        grow: float = 2.0, shrink: float = 2.0, max_expansions: int = 30,
                        hi_max: float = math.inf, lo_min: float = 0.0,
                        margin: Callable[[Any], float] | None = None) -> Bracket:
    """Shortest feasible time to ``rel_tol`` (relative width of the final bracket).

    Parameters
    ----------
    evaluate : callable
        ``t -> (feasible, payload)``; it may raise (a solver failure ends the search).
    lo : float
        Start of the bracket: a lower bound or a guess [s].
    rel_tol : float
        The bisection stops when ``hi - lo <= rel_tol * hi``.
    hi : float, optional
        First upper end tried (default ``grow * lo``).
    check_lo : bool
        Evaluate ``lo`` first. When it is feasible: if ``lo_is_bound`` (a proven lower bound) it
        is the answer (``lo == hi``); else the bracket moves down (``hi = lo``, ``lo /= shrink``)
        while ``lo`` stays feasible and above ``lo_min``. Without the check ``lo`` is taken as
        infeasible.
    grow : float
        While ``hi`` is infeasible: ``lo = hi``, ``hi *= grow``, while ``hi <= hi_max``.
    max_expansions : int
        Moves of either end before the bisection, in all.
    margin : callable, optional
        ``payload -> m``, a signed feasibility margin continuous in ``t`` (``m <= 0`` exactly when
        feasible, e.g. the log of a verified limit ratio). With it the search steps where the margin's
        secant through the bracket's ends crosses 0 (regula falsi with the Illinois correction), each
        step kept at least ``rel_tol * hi / 2`` inside the bracket, so that the bracket still closes to
        ``rel_tol`` and always contains the answer; while no feasible time is known, the secant through
        the last two infeasible times extrapolates the next one (at most ``grow`` times the last).
        Without it: growth by ``grow`` and bisection.

    Raises
    ------
    SearchFailed
        No bracket within ``max_expansions`` moves, ``hi_max`` or ``lo_min``.
    """
    history: list = []
    expansions = 0

    def ev(t):
        ok, value = evaluate(t)
        history.append((float(t), bool(ok)))
        return bool(ok), value

    lo_val = hi_val = None
    found_hi = False
    if check_lo:
        ok, value = ev(lo)
        if ok and lo_is_bound:
            return Bracket(float(lo), float(lo), value, value, 1, 0, tuple(history))
        while ok:
            if expansions >= max_expansions or lo / shrink < lo_min:
                raise SearchFailed("down", lo, lo, hi)
            expansions += 1
            hi, hi_val, found_hi = lo, value, True
            lo = lo / shrink
            ok, value = ev(lo)
        lo_val = value
    if not found_hi:
        hi = grow * lo if hi is None else hi
        ok, value = ev(hi)
        while not ok:
            if expansions >= max_expansions or hi * grow > hi_max:
                raise SearchFailed("up", hi, lo, hi)
            expansions += 1
            nxt = hi * grow
            if margin is not None and lo_val is not None:  # secant through the last two infeasible times
                m0, m1 = margin(lo_val), margin(value)
                if m1 < m0:
                    root = hi + (hi - lo) * m1 / (m0 - m1)
                    nxt = min(nxt, max(hi * (1.0 + 2.0 * rel_tol), root + 0.5 * rel_tol * root))
            lo, lo_val = hi, value
            hi = nxt
            ok, value = ev(hi)
        hi_val = value
    weights = [1.0, 1.0]  # Illinois: the margin at an end kept twice in a row counts half
    last_side = None
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if margin is not None and lo_val is not None and hi_val is not None:
            ml, mh = margin(lo_val) * weights[0], margin(hi_val) * weights[1]
            if math.isfinite(ml) and math.isfinite(mh) and ml > 0.0 >= mh and ml > mh:  # else: bisection
                mid = hi - mh * (hi - lo) / (mh - ml)
            guard = 0.5 * rel_tol * hi
            mid = min(max(mid, lo + guard), hi - guard)
        if not lo < mid < hi:  # the bracket is as narrow as floating point allows
            break
        ok, value = ev(mid)
        side = 1 if ok else 0
        if ok:
            hi, hi_val = mid, value
        else:
            lo, lo_val = mid, value
        weights[side] = 1.0
        if side == last_side:
            weights[1 - side] *= 0.5
        last_side = side
    return Bracket(float(lo), float(hi), lo_val, hi_val, len(history), expansions, tuple(history))
