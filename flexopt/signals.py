"""Torque signals accepted by every analysis (residual vibration, motion time, simulation).

Two forms (:func:`as_torque` converts other objects):

* :class:`PiecewiseConstantTorque` ``(edges, values)``: ``tau = values[j]`` on
  ``[edges[j], edges[j+1])`` and 0 outside; simulated exactly (closed-form zero-order hold).
  Direct designs and input shapers are of this form.
* :class:`SmoothTorque` ``(fun, t_stop, breakpoints)``: a vectorised callable ``fun(t) -> tau``
  [N m], taken as 0 after ``t_stop``; it is sampled at interval midpoints on a fine grid
  (default 20 us, breakpoints kept as edges) and then simulated exactly, an O(dt^2) error.
  Stable-inversion results (anything with ``torque_function()`` and ``tf``) and plain callables
  become this form.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flexopt.errors import InvalidInputError

__all__ = ["PiecewiseConstantTorque", "SmoothTorque", "as_torque"]


@dataclass(frozen=True)
class PiecewiseConstantTorque:
    """Zero-order-hold torque.

    Attributes
    ----------
    edges : ndarray, shape (N + 1,)
        Strictly increasing interval edges [s].
    values : ndarray, shape (N,)
        Torque on each interval [N m]; zero before ``edges[0]`` and from ``edges[-1]`` on.
    """

    edges: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        e = np.asarray(self.edges, float)
        v = np.asarray(self.values, float)
        if e.ndim != 1 or e.size < 2 or v.shape != (e.size - 1,):
            raise InvalidInputError("torque", f"need edges of shape (N+1,) and values of shape (N,), got {e.shape}, {v.shape}")
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(v))) or np.any(np.diff(e) <= 0):
            raise InvalidInputError("torque", "edges must be finite and strictly increasing, values finite")
        e.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "edges", e)
        object.__setattr__(self, "values", v)

    @property
    def t_stop(self) -> float:
        """Time from which the torque is zero [s]."""
        return float(self.edges[-1])

    def __call__(self, t) -> np.ndarray:
        """Torque at times ``t`` [s] (vectorised), shape like ``t``."""
        t = np.asarray(t, float)
        k = np.searchsorted(self.edges, t, side="right") - 1
        inside = (k >= 0) & (k < self.values.size)
        return np.where(inside, self.values[np.clip(k, 0, self.values.size - 1)], 0.0)

    def integral(self, t) -> np.ndarray:
        """``int_0^t tau`` [N m s] (exact, vectorised)."""
        t = np.asarray(t, float)
        e, v = self.edges, self.values
        cum = np.concatenate([[0.0], np.cumsum(v * np.diff(e))])
        tc = np.clip(t, e[0], e[-1])
        k = np.clip(np.searchsorted(e, tc, side="right") - 1, 0, v.size - 1)
        return cum[k] + v[k] * (tc - e[k])

    def mean(self, a, b) -> np.ndarray:
        """Mean torque over ``[a, b]`` (exact, vectorised; ``b > a``)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        return (self.integral(b) - self.integral(a)) / (b - a)

    @property
    def peak(self) -> float:
        """``max |tau|`` [N m] (exact for a zero-order hold)."""
        return float(np.max(np.abs(self.values)))

    @property
    def energy(self) -> float:
        """int tau^2 dt [N^2 m^2 s] (exact)."""
        return float(np.sum(np.diff(self.edges) * self.values**2))

    def max_rate(self) -> float:
        """Largest jump divided by the shortest adjacent interval [N m/s], jumps from and to 0 included.

        For a zero-order hold this is how flexopt defines the torque rate (the jump per sample
        divided by the sample period).
        """
        jumps = np.abs(np.diff(np.concatenate([[0.0], self.values, [0.0]])))
        h = np.diff(self.edges)
        hl = np.concatenate([[h[0]], np.minimum(h[:-1], h[1:]), [h[-1]]])
        return float(np.max(jumps / hl))


@dataclass(frozen=True)
class SmoothTorque:
    """A torque given by a vectorised callable, zero after ``t_stop``.

    Attributes
    ----------
    fun : callable
        ``fun(t: ndarray) -> ndarray`` [N m], same shape.
    t_stop : float
        The torque is taken as 0 from this time on [s].
    breakpoints : tuple of float
        Times where ``fun`` jumps (kept as edges when sampling).
    """

    fun: Callable
    t_stop: float
    breakpoints: tuple = field(default=())

    def __post_init__(self):
        if not callable(self.fun):
            raise InvalidInputError("torque", "fun must be callable")
        if not (np.isfinite(self.t_stop) and self.t_stop > 0):
            raise InvalidInputError("torque.t_stop", f"must be finite and > 0, got {self.t_stop!r}")

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        out = np.zeros(t.shape)
        m = (t >= 0) & (t < self.t_stop)
        out[m] = np.asarray(self.fun(t[m]), float)
        return out

    def to_piecewise_constant(self, dt: float = 2e-5, rule: str = "midpoint") -> PiecewiseConstantTorque:
        """Samples on a grid of step <= ``dt`` [s] that contains every breakpoint.

        ``rule="midpoint"``: the value at each interval's midpoint. ``rule="average"``: the
        interval mean by 2-point Gauss-Legendre (error O(dt^4) instead of O(dt^2)), so that the
        zero-order hold carries the same impulse ``int tau dt`` as the smooth torque to
        round-off and the rigid mode does not drift after the move.
        """
        if rule not in ("midpoint", "average"):
            raise InvalidInputError("rule", f"must be 'midpoint' or 'average', got {rule!r}")
        knots = np.unique(np.concatenate([[0.0, self.t_stop],
                                          [b for b in self.breakpoints if 0.0 < b < self.t_stop]]))
        parts = [np.linspace(a, b, max(int(np.ceil((b - a) / dt)), 1) + 1)[:-1] for a, b in zip(knots[:-1], knots[1:])]
        edges = np.concatenate(parts + [[self.t_stop]])
        mid = 0.5 * (edges[:-1] + edges[1:])
        if rule == "midpoint":
            vals = np.asarray(self.fun(mid), float)
        else:
            off = 0.5 * np.diff(edges) / np.sqrt(3.0)
            vals = 0.5 * (np.asarray(self.fun(mid - off), float) + np.asarray(self.fun(mid + off), float))
        if not np.all(np.isfinite(vals)):
            raise InvalidInputError("torque", "the torque function returned non-finite values")
        return PiecewiseConstantTorque(edges, vals)


def as_torque(obj, t_stop: float | None = None):
    """Convert a design result or callable to :class:`PiecewiseConstantTorque` / :class:`SmoothTorque`.

    Accepts the two torque forms, objects with a ``torque_signal()`` method (direct designs,
    baselines), stable-inversion results (``torque_function()`` and ``tf``; the finite form's tails
    are followed for 2 s), and plain vectorised callables (``t_stop`` required).
    """
    if isinstance(obj, (PiecewiseConstantTorque, SmoothTorque)):
        return obj
    if hasattr(obj, "torque_signal"):
        return obj.torque_signal()
    if hasattr(obj, "torque_function") and hasattr(obj, "tf"):
        stop = float(obj.tf) + (2.0 if getattr(obj, "has_tails", False) else 0.0)
        return SmoothTorque(obj.torque_function(), stop, (float(obj.tf),))
    if callable(obj):
        if t_stop is None:
            raise InvalidInputError("torque", "a plain callable needs t_stop (the time from which tau = 0)")
        return SmoothTorque(obj, float(t_stop))
    raise InvalidInputError("torque", f"cannot use {type(obj).__name__} as a torque signal")
