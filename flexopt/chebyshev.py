"""Chebyshev series ``f(v) = sum_k c_k T_k(s(v))`` on an interval, ``s(v) = (2 v - lo - hi) / (hi - lo)``.

Coefficient arrays carry the degree along their first axis (shape ``(n, ...)``, e.g. ``(n, a, b)``
for a matrix-valued series). Thin wrappers on :mod:`numpy.polynomial.chebyshev` adding the interval
and that convention; the node-to-coefficient step is a DCT (:func:`scipy.fft.dct`). The MPC step's
compiled twin of :func:`vander` is in :mod:`flexopt.mpc.kernels`.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import scipy.fft
from numpy.polynomial import chebyshev as npcheb

__all__ = ["nodes", "fit_values", "fit", "vander", "evaluate", "derivative", "truncate"]


def nodes(n: int, interval=(-1.0, 1.0)) -> np.ndarray:
    """The ``n`` first-kind points (:func:`numpy.polynomial.chebyshev.chebpts1`, ascending) on ``interval``."""
    lo, hi = interval
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * npcheb.chebpts1(n)


def fit_values(vals) -> np.ndarray:
    """Coefficients (shape like ``vals``) of the degree ``n - 1`` interpolant of ``vals`` at :func:`nodes` ``(n)``.

    ``c_k = (2 - [k = 0]) / n sum_j f(x_j) T_k(x_j)`` (discrete orthogonality on the nodes) as a DCT-II,
    not as the ``chebvander`` sum of :func:`numpy.polynomial.chebyshev.chebinterpolate`: the
    recurrence's rounding grows with the degree, the DCT's does not (the exosystem fit of
    :mod:`flexopt.mpc.model` is validated at 1e-14, near it).
    """
    vals = np.asarray(vals, float)
    c = scipy.fft.dct(vals[::-1], type=2, axis=0) / vals.shape[0]  # the DCT's nodes descend
    c[0] *= 0.5
    return c


def fit(f, interval, n: int) -> np.ndarray:
    """Coefficients of the degree ``n - 1`` interpolant of ``f`` (float -> array) at :func:`nodes` ``(n, interval)``."""
    return fit_values(np.array([f(v) for v in nodes(n, interval)]))


def vander(v, interval, n: int) -> np.ndarray:
    """``T_k(s(v_j))``, ``k < n``, shape (v.size, n): :func:`numpy.polynomial.chebyshev.chebvander` (exact outside)."""
    lo, hi = interval
    return npcheb.chebvander((2.0 * np.ravel(np.asarray(v, float)) - lo - hi) / (hi - lo), n - 1)


def evaluate(coeffs, interval, v, *, clamp: bool = False) -> np.ndarray:
    """The series at ``v`` (clamped to the interval if ``clamp``), shape ``np.shape(v) + coeffs.shape[1:]``.

    A scalar inside the interval uses ``T_k(cos t) = cos(k t)``: one vectorised cosine instead of a
    Python loop over the degree (it is on the right-hand side of the path-following simulation).
    """
    coeffs = np.asarray(coeffs)
    n, lo, hi = coeffs.shape[0], *interval
    if isinstance(v, numbers.Real) or getattr(v, "ndim", 1) == 0:  # (np.ndim costs a conversion of a float)
        s = (2.0 * (min(max(float(v), lo), hi) if clamp else float(v)) - lo - hi) / (hi - lo)
        s = min(max(s, -1.0), 1.0) if clamp else s
        t = np.cos(np.arange(n) * math.acos(s)) if -1.0 <= s <= 1.0 else npcheb.chebvander(s, n - 1)[0]
        return (t @ coeffs.reshape(n, -1)).reshape(coeffs.shape[1:])
    v = np.asarray(v, float)
    T = vander(np.clip(v, lo, hi) if clamp else v, interval, n)
    return (T @ coeffs.reshape(n, -1)).reshape(v.shape + coeffs.shape[1:])


def derivative(coeffs, interval, k: int = 1) -> np.ndarray:
    """Coefficients of the ``k``-th derivative in ``v`` (:func:`numpy.polynomial.chebyshev.chebder`, scale
    ``2 / (hi - lo)``); below degree ``k``: one zero term."""
    return npcheb.chebder(np.asarray(coeffs, float), m=k, scl=2.0 / (interval[1] - interval[0]), axis=0)


def truncate(coeffs, tol: float) -> np.ndarray:
    """``coeffs`` without the trailing terms whose largest entry is ``<= tol`` times the largest of all (a copy)."""
    coeffs = np.asarray(coeffs)
    mag = np.abs(coeffs).reshape(coeffs.shape[0], -1).max(axis=1)
    keep = np.nonzero(mag > tol * mag.max())[0]
    return np.array(coeffs[:keep[-1] + 1 if keep.size else 1])
