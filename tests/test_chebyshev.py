"""flexopt.chebyshev against closed forms: interpolation of polynomials, T_n and its derivative, the basis.

Tolerances: interpolation and evaluation of a degree-<n polynomial with O(1) coefficients are exact up
to rounding of n-term sums, ``n eps`` times the coefficients' size; the ``k``-th derivative of ``T_n``
on an interval of half-width ``h`` has size ``n^(2k) / h^k`` at the ends, so its rounding is relative
to that.
"""

import math

import numpy as np
import pytest
from numpy.polynomial import chebyshev as npcheb

from flexopt import chebyshev

EPS = np.finfo(float).eps
INTERVAL = (0.5, 3.0)


def _s(v, interval=INTERVAL):
    lo, hi = interval
    return (2.0 * np.asarray(v, float) - lo - hi) / (hi - lo)


def test_nodes_are_the_first_kind_points_mapped_and_ascending():
    n = 9
    x = chebyshev.nodes(n, INTERVAL)
    assert np.all(np.diff(x) > 0) and INTERVAL[0] < x[0] and x[-1] < INTERVAL[1]
    # T_n vanishes at the n first-kind points: cos(n arccos s) = 0 (arccos amplifies rounding ~n near the ends)
    np.testing.assert_allclose(np.cos(n * np.arccos(_s(x))), 0.0, atol=10 * n * n * EPS)
    np.testing.assert_allclose(chebyshev.nodes(n), np.sort(np.cos(np.pi * (np.arange(n) + 0.5) / n)), atol=2 * EPS)


@pytest.mark.parametrize("n", [1, 2, 7, 33])
def test_fit_of_a_polynomial_recovers_its_coefficients(n):
    """A degree n-1 Chebyshev series sampled at n nodes is its own interpolant: exact to rounding."""
    rng = np.random.default_rng(n)
    c = rng.uniform(-1.0, 1.0, (n, 2, 3))
    s = _s(chebyshev.nodes(n, INTERVAL))
    vals = np.array([np.tensordot(np.cos(np.arange(n) * math.acos(si)), c, axes=1) for si in s])
    np.testing.assert_allclose(chebyshev.fit_values(vals), c, rtol=0, atol=10 * n * EPS)
    f = lambda v: np.polynomial.chebyshev.chebval(_s(v), c)  # noqa: E731  (shape (2, 3) for a scalar v)
    np.testing.assert_allclose(chebyshev.fit(f, INTERVAL, n), c, rtol=0, atol=10 * n * EPS)


def test_fit_of_a_monomial_in_v():
    """``v^3`` on [0.5, 3]: v = m + h s, so v^3 = m^3 + 3 m^2 h s + 3 m h^2 s^2 + h^3 s^3 in Chebyshev terms."""
    m, h = 1.75, 1.25
    c = chebyshev.fit(lambda v: v ** 3, INTERVAL, 6)
    expected = npcheb.poly2cheb([m ** 3, 3 * m ** 2 * h, 3 * m * h ** 2, h ** 3])
    np.testing.assert_allclose(c[:4], expected, rtol=0, atol=100 * EPS * m ** 3)
    np.testing.assert_allclose(c[4:], 0.0, atol=100 * EPS * m ** 3)


def test_vander_against_chebval_and_cosines():
    n = 12
    v = np.linspace(-1.0, 4.5, 23)  # inside and outside the interval
    T = chebyshev.vander(v, INTERVAL, n)
    assert T.shape == (v.size, n)
    for k in range(n):
        ek = np.eye(n)[k]
        np.testing.assert_allclose(T[:, k], npcheb.chebval(_s(v), ek), rtol=1e-13, atol=1e-13)
    inside = np.abs(_s(v)) <= 1
    np.testing.assert_allclose(T[inside], np.cos(np.outer(np.arccos(_s(v[inside])), np.arange(n))), atol=n * n * EPS)


def test_evaluate_scalar_and_array_agree_and_clamp():
    rng = np.random.default_rng(1)
    c = rng.uniform(-1.0, 1.0, (15, 2, 2))
    v = np.array([0.5, 1.1, 2.9, 3.0])
    many = chebyshev.evaluate(c, INTERVAL, v)
    assert many.shape == (4, 2, 2)
    for vi, row in zip(v, many):
        one = chebyshev.evaluate(c, INTERVAL, float(vi))
        assert one.shape == (2, 2)
        np.testing.assert_allclose(one, row, rtol=0, atol=100 * EPS)
        np.testing.assert_allclose(one, npcheb.chebval(_s(vi), c), rtol=0, atol=100 * EPS)
    # clamped: outside the interval the value at the nearest end; unclamped: the polynomial continued
    np.testing.assert_array_equal(chebyshev.evaluate(c, INTERVAL, 5.0, clamp=True),
                                  chebyshev.evaluate(c, INTERVAL, 3.0))
    np.testing.assert_allclose(chebyshev.evaluate(c, INTERVAL, np.array([-2.0, 5.0]), clamp=True), many[[0, 3]],
                               rtol=0, atol=100 * EPS)
    np.testing.assert_allclose(chebyshev.evaluate(c, INTERVAL, 5.0), npcheb.chebval(_s(5.0), c), rtol=1e-13)


@pytest.mark.parametrize("n", [1, 4, 9])
def test_derivative_of_T_n(n):
    """d/ds T_n = n U_{n-1}(s) = n sin(n t) / sin(t) at s = cos t; d/dv = (2 / (hi - lo)) d/ds."""
    c = np.zeros(n + 1)
    c[n] = 1.0
    t = np.linspace(0.2, 2.9, 11)
    v = 0.5 * (INTERVAL[0] + INTERVAL[1]) + 0.5 * (INTERVAL[1] - INTERVAL[0]) * np.cos(t)
    scale = 2.0 / (INTERVAL[1] - INTERVAL[0])
    d1 = chebyshev.evaluate(chebyshev.derivative(c, INTERVAL), INTERVAL, v)
    np.testing.assert_allclose(d1, scale * n * np.sin(n * t) / np.sin(t), rtol=0, atol=100 * EPS * scale * n ** 2)
    # second derivative through Chebyshev's equation (1 - s^2) T_n'' - s T_n' + n^2 T_n = 0
    s = np.cos(t)
    d2 = chebyshev.evaluate(chebyshev.derivative(c, INTERVAL, 2), INTERVAL, v) / scale ** 2
    np.testing.assert_allclose((1 - s ** 2) * d2 - s * d1 / scale + n ** 2 * np.cos(n * t), 0.0,
                               atol=100 * EPS * n ** 4)


def test_derivative_beyond_the_degree_is_one_zero_term():
    c = np.arange(6.0).reshape(3, 2)
    d = chebyshev.derivative(c, INTERVAL, 3)
    np.testing.assert_array_equal(d, np.zeros((1, 2)))
    np.testing.assert_array_equal(chebyshev.derivative(c, INTERVAL, 0), c)


def test_truncate():
    c = np.array([[1.0, -2.0], [1e-3, 0.0], [0.0, -3e-12], [1e-13, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(chebyshev.truncate(c, 1e-12), c[:3])  # 3e-12 > 1e-12 * 2 is kept
    np.testing.assert_array_equal(chebyshev.truncate(c, 1e-11), c[:2])
    out = chebyshev.truncate(c, 0.0)
    np.testing.assert_array_equal(out, c[:4])
    out[0, 0] = 7.0  # a copy
    assert c[0, 0] == 1.0
    np.testing.assert_array_equal(chebyshev.truncate(np.zeros((4, 2)), 1e-12), np.zeros((1, 2)))
