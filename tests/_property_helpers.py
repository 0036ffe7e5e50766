"""Helpers of tests/test_hardening_properties.py: a well-conditioned simulation of a plant given
by its factors, and the round-off scales of a stable-inversion result.

Why not ``plant.statespace()`` (python-control ``tf2ss``, the controller canonical form of the
expanded ``N/D``): for the generated plants (order up to ~17, poles up to 300) its coefficients
reach 300^17 ~ 1e42 and the simulated output is garbage (errors of 1e6 |yf| were seen on plans
that are right). The cascade below realises the same ``N/D`` as a chain of first- and
second-order sections built from the factors the generator drew (entries of size |pole|, |zero|).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
from scipy.linalg import expm

EPS = np.finfo(float).eps


# --------------------------------------------------------------------------- cascade realisation
def _section_ss(num, den):
    """Controller-form realisation of one proper section ``num/den`` (den monic, degree 1 or 2),
    states scaled so that the entries are of the size of the roots, not of their squares."""
    den = np.asarray(den, float)
    k = den.size - 1
    num = np.concatenate([np.zeros(k + 1 - len(num)), np.asarray(num, float)])
    d = num[0]
    rem = num[1:] - d * den[1:]  # strictly proper part, coefficients of s^(k-1) .. s^0
    if k == 1:
        return np.array([[-den[1]]]), np.array([[1.0]]), np.array([[rem[0]]]), d
    w = max(np.sqrt(abs(den[2])), 1.0)  # state x2 scaled by w (if > 1): x = (q', w q)
    A = np.array([[-den[1], -den[2] / w], [w, 0.0]])
    B = np.array([[1.0], [0.0]])
    C = np.array([[rem[0], rem[1] / w]])
    return A, B, C, d


def cascade(zero_factors, pole_factors, gain):
    """State space ``(A, B, C, D)`` of ``gain * prod(zero_factors) / prod(pole_factors)`` in series
    form; factors are monic polynomials (highest power first) of degree 1 or 2."""
    poles2 = [np.asarray(f, float) for f in pole_factors if len(f) == 3]
    poles1 = [np.asarray(f, float) for f in pole_factors if len(f) == 2]
    while len(poles1) >= 2:  # pair real poles into quadratics (s + a)(s + b)
        poles2.append(np.polymul(poles1.pop(), poles1.pop()))
    sections = [[f, [1.0]] for f in poles2 + poles1]  # [den, num]
    zeros2 = [np.asarray(f, float) for f in zero_factors if len(f) == 3]
    zeros1 = [np.asarray(f, float) for f in zero_factors if len(f) == 2]
    for zf in zeros2:  # each quadratic zero factor into an empty quadratic section
        sec = next(s for s in sections if len(s[0]) == 3 and len(s[1]) == 1)
        sec[1] = zf
    for zf in zeros1:
        sec = next(s for s in sections if len(s[1]) < len(s[0]))
        sec[1] = np.polymul(sec[1], zf)
    sections[0][1] = np.asarray(sections[0][1], float) * gain
    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = 1.0
    for den, num in sections:
        a, b, c, d = _section_ss(num, den)
        n0, k = A.shape[0], a.shape[0]
        An = np.zeros((n0 + k, n0 + k))
        An[:n0, :n0] = A
        An[n0:, :n0] = b @ C
        An[n0:, n0:] = a
        B = np.vstack([B, b * D])
        C = np.hstack([d * C, c])
        D = d * D
        A = An
    return A, B, C, D


class FOHSimulator:
    """Exact first-order-hold discretisation of ``(A, B, C, D)`` for one step ``dt``."""

    def __init__(self, ss, dt):
        A, B, C, D = ss
        n = A.shape[0]
        M = np.zeros((n + 2, n + 2))
        M[:n, :n] = A * dt
        M[:n, n:n + 1] = B * dt
        M[n, n + 1] = 1.0
        E = expm(M)
        self.Phi = E[:n, :n]
        g1, g2 = E[:n, n], E[:n, n + 1]
        self.G0, self.G1 = g1 - g2, g2
        self.C, self.D = C[0], D

    def run(self, u, x0):
        """States and outputs at the samples of ``u`` (uniform step dt) from ``x0``."""
        x = np.array(x0, float)
        X = np.empty((u.size, x.size))
        X[0] = x
        Phi, G0, G1 = self.Phi, self.G0, self.G1
        for k in range(u.size - 1):
            x = Phi @ x + G0 * u[k] + G1 * u[k + 1]
            X[k + 1] = x
        return X @ self.C + self.D * u, X


def factors(case):
    """Monic zero and pole factors (degree 1 or 2) of a generated case."""
    zf = [[1.0, -z] for z in case["rhp_real"] + case["lhp_real"]]
    zf += [[1.0, -2.0 * a, a * a + b * b] for a, b in case["rhp_complex"] + case["lhp_complex"]]
    zf += [[1.0, 0.0, w * w] for w in case["imag"]]
    pf = [[1.0, 0.0, 0.0]] + [[1.0, 2.0 * zeta * w, w * w] for w, zeta in case["modes"]]
    pf += [[1.0, p] for p in case["real_poles"]]
    return zf, pf


def simulate(ss, res, n):
    """Output under the result's torque from rest on ``[0, tf]`` and ``[tf, 1.25 tf]`` (two pieces,
    the torque may jump at tf), ``n`` steps on ``[0, tf]``; returns ``[(t, y), (t, y)]``."""
    tf = res.spec.plan.tf
    dt = tf / n
    sim = FOHSimulator(ss, dt)
    t1 = np.linspace(0.0, tf, n + 1)
    u1 = res.torque(t1)
    u1[-1] = res.torque(np.array([np.nextafter(tf, 0.0)]))[0]  # left limit at tf
    y1, X = sim.run(u1, np.zeros(ss[0].shape[0]))
    t2 = tf + dt * np.arange(n // 4 + 1)
    y2, _ = sim.run(res.torque(t2), X[-1])
    return [(t1, y1), (t2, y2)], sim


def simulate_extrapolated(ss, res, n):
    """Simulation on n, 2n and 4n steps, twice Richardson-extrapolated (the hold's error is a
    series in dt^2): ``(pieces [(t, y)], error estimate, L1 norm of the impulse response)``.

    ``y`` is the O(dt^6) value; the error estimate is |R1 - R0| / 15 with R0, R1 the O(dt^4)
    values from (n, 2n) and (2n, 4n): the error of R1, an upper estimate of that of ``y``.
    """
    runs = [simulate(ss, res, k * n) for k in (1, 2, 4)]
    out, disc = [], 0.0
    for i in range(2):
        t, y0 = runs[0][0][i]
        y1 = runs[1][0][i][1][::2]
        y2 = runs[2][0][i][1][::4]
        r0, r1 = (4.0 * y1 - y0) / 3.0, (4.0 * y2 - y1) / 3.0
        out.append((t, (16.0 * r1 - r0) / 15.0))
        disc = max(disc, float(np.max(np.abs(r1 - r0))) / 15.0)
    sim = runs[0][1]
    g, _ = sim.run(np.zeros(int(1.25 * n) + 1), ss[1][:, 0])  # impulse response C e^{At} B
    g1 = float(np.sum(np.abs(g)) * res.spec.plan.tf / n + abs(ss[3]))
    return out, disc, g1


def torque_amplification(res):
    """Sum of the sizes of the terms of the torque's closed form (Legendre coefficients of the
    polynomial part and the amplitudes of the exponential modes) relative to the peak torque:
    evaluating the torque in double precision loses log10 of this many digits."""
    tfun = res.torque_function()
    terms = sum(abs(a) for _, a, _ in tfun.inside) + float(np.sum(np.abs(tfun.poly)))
    return terms / res.peak_torque


def zero_sensitivity(plant, res):
    """Torque error, relative to the peak, from the zeros' own round-off: each zero of ``N`` is
    known to ``dz = eps sum_j |n_j| |z|^j / |N'(z)|`` (np.roots is backward stable, and the
    coefficients themselves are rounded); a mode ``a e^{z t}`` then carries ``|a| dz tf``."""
    tfun = res.torque_function()
    powers = np.arange(plant.num.size)[::-1]
    total = 0.0
    for z, a, _ in tfun.inside:
        dz = EPS * float(np.sum(np.abs(plant.num) * abs(z) ** powers)) / abs(plant.dN(z))
        total += abs(a) * dz * res.spec.plan.tf
    return total / res.peak_torque


# --------------------------------------------------------------------------- example generation
@contextmanager
def library_constants_ignored():
    """Hypothesis (6.173 here) draws ~5 % of its primitive values from the numeric literals of the
    *local* modules imported (here: flexopt), so a derandomized property's examples change whenever
    any literal anywhere in the package changes (seen: adding ``1e-15`` to the CVXPY backend
    re-rolled both properties' examples). Within this context that pool is empty: the examples
    depend on the test code only. Uses a private hook of Hypothesis; without it, does nothing."""
    try:
        from hypothesis.internal.conjecture import providers
        get, cache, empty = providers._get_local_constants, providers.CONSTANTS_CACHE, providers.Constants()
    except (ImportError, AttributeError):  # pragma: no cover - another Hypothesis
        yield
        return
    cache.cache.clear()
    providers._get_local_constants = lambda: empty
    try:
        yield
    finally:
        providers._get_local_constants = get
        cache.cache.clear()
