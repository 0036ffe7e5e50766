"""The summary's ``plan`` rebuilds y_d without flexopt's own evaluation code.

``numpy.polynomial.Legendre(coefficients, domain=domain)`` (polynomial plans) and
``scipy.interpolate.BSpline(knots, coefficients, degree)`` (splines) must *be* the planned output:
they reproduce ``y_d`` of ``trajectory.csv``, and evaluated in exact arithmetic (mpmath, 60 digits,
from the written doubles) they meet the boundary conditions and cancel the unstable modes to the
round-off of the coefficients themselves.

How the tolerances are derived. The written coefficients are the design's, with its conditions
re-imposed in exact arithmetic before the final rounding to double (``program.polish``; splines: the
boundary conditions, which on a clamped B-spline fix the end coefficients exactly). A linear
condition ``sum_j w_j c_j = target`` then holds to ``u sum_j |w_j c_j|`` (``u = 2^-53``: each
``c_j`` is within ``u |c_j|`` of its polished value), ``w_j`` being the condition applied to basis
function ``j`` alone: ``d^k/dt^k`` of it at 0 or tf (times ``tf^k``) for the boundary conditions,
the Laplace integral below for the cancellation. Each condition is checked against that bound,
computed in exact arithmetic from the basis (the coefficients' round-off times the basis'
amplification), and the bounds against the levels the README promises: ``1e-8 |yf|`` for the scaled
derivatives, ``1e-11`` of the peak torque for the modes (the rounding bound itself reaches 6.6e-12
for z = 225 at p = 20: a tighter promise could not hold in general). The spline's cancellation is
not re-imposed: it is held to the normwise bound of a backward-stable solve, ``p u max_j |w_j|
sum_j |c_j|``.

Cancellation integral. For a zero ``z`` of ``N`` with ``Re z >= 0`` the torque's mode ``e^{z t}``
has amplitude ``I(z) / N'(z)`` with ``I(z) = int_0^inf e^{-z t} (D(d/dt) y_d)(t) dt``: ``y_d`` held
at ``yf`` after tf (``finite``) or continued as its last polynomial (``laplace``), the derivatives
taken classically on ``(0, inf)`` under the torque convention (``initial_conditions = "torque"``)
and with ``y_d = 0`` before 0 (the plant at rest) under ``"rest"``. Integrating by parts piece by
piece, ``int_a^b y e^{-zt} dt = sum_m [y^(m)(a+) e^{-za} - y^(m)(b-) e^{-zb}] z^(-m-1)``, so
``I(z) = D(z) Y(z)`` minus, for the torque convention, ``sum_m y^(m)(0) z^(-m-1) D_{>m}(z)``
(``D_{>m}``: the terms of ``D`` of degree above ``m``). Relative to the summary's
``peak_torque``.
"""

from __future__ import annotations

import json

import mpmath as mp
import numpy as np
import pytest
from numpy.polynomial import Legendre
from scipy.interpolate import BSpline

from flexopt.cli import main

pytestmark = pytest.mark.slow  # four CLI solves and exact (mpmath) rebuilds: ~100 s

from _problem_texts import PLANT_EQ17

U = 2.0**-53  # unit round-off of a double
DPS = 60  # digits of the exact evaluation (coefficients up to ~1e12 x the result cancel: 60 is ample)
BC_LEVEL = 1e-8  # scaled boundary-condition error promised, relative to |yf|
CANCEL_LEVEL = 1e-11  # uncancelled mode amplitude promised (Legendre plans), relative to the peak torque

EXACT = PLANT_EQ17 + "[inversion]\ntf = 2.7\nyf = -0.35\n"
SPLINE = PLANT_EQ17 + ("[inversion]\ntf = 2.7\nyf = -0.35\nbasis = \"spline\"\ncoefficients = 40\n"
                       "cancellation = \"finite\"\ninitial_conditions = \"rest\"\n")


def _limited(form: str, torque: float) -> str:
    """tf = 2.2 s, p = 20, |tau| <= 0.8 x the exact case's peak (a plan p ~ 14+ monomials cannot carry)."""
    return PLANT_EQ17 + (f"[inversion]\ntf = 2.2\nyf = -0.35\ncoefficients = 20\ncancellation = \"{form}\"\n"
                         f"[limits]\ntorque = {torque!r}\n")


def _solve(tmp_path_factory, name: str, text: str):
    d = tmp_path_factory.mktemp(name)
    f = d / "p.toml"
    f.write_text(text)
    assert main(["solve", str(f), "--out", str(d / "o")]) == 0
    summary = json.loads((d / "o" / "summary.json").read_text())
    traj = np.genfromtxt(d / "o" / "trajectory.csv", delimiter=",", names=True)
    return summary, traj


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    return _solve(tmp_path_factory, "exact", EXACT)


CASES = ["exact", "limited_finite", "limited_laplace", "spline"]


@pytest.fixture(scope="module", params=CASES)
def case(request, exact, tmp_path_factory):
    if request.param == "exact":
        return request.param, *exact
    if request.param == "spline":
        return request.param, *_solve(tmp_path_factory, "spline", SPLINE)
    form = request.param.split("_")[1]
    return request.param, *_solve(tmp_path_factory, request.param, _limited(form, 0.8 * exact[0]["peak_torque"]))


# ------------------------------------------------------------------ exact rebuild (mpmath only)
def _de_boor(t, c, k, ell, x):
    """Value at ``x`` of the degree-``k`` polynomial of a B-spline on ``[t[ell], t[ell+1]]``."""
    d = [c[j + ell - k] for j in range(k + 1)]
    for r in range(1, k + 1):
        for j in range(k, r - 1, -1):
            left, right = t[j + ell - k], t[j + 1 + ell - r]
            a = (x - left) / (right - left)
            d[j] = (1 - a) * d[j - 1] + a * d[j]
    return d[k]


class _Spline:
    """Exact B-spline (mpmath): ``deriv(m, piece, x)``, the m-th derivative of one piece's polynomial."""

    def __init__(self, knots, coef, degree):
        self.t, self.k = [mp.mpf(v) for v in knots], degree
        self.c = [[mp.mpf(v) for v in coef]]
        t, c = self.t, self.c[0]
        for m in range(1, degree + 1):  # derivative coefficients: degree k - m on the knots t[m:-m]
            kk, tt = degree - m + 1, t[m - 1:len(t) - m + 1]
            c = [kk * (c[i + 1] - c[i]) / (tt[i + kk + 1] - tt[i + 1]) for i in range(len(c) - 1)]
            self.c.append(c)
        self.breaks = sorted(set(self.t))

    def deriv(self, m, piece, x):
        if m > self.k:
            return mp.mpf(0)
        ell = self.k + piece  # clamped: piece i spans t[k + i] .. t[k + i + 1]
        return _de_boor(self.t[m:len(self.t) - m], self.c[m], self.k - m, ell - m, x)


def _pieces(plan):
    """``[(a, b, deriv(m, x), degree)]``: the plan's polynomial pieces, exact."""
    if plan["basis"] == "legendre":
        L = Legendre(np.array([mp.mpf(v) for v in plan["coefficients"]], dtype=object),
                     domain=[mp.mpf(v) for v in plan["domain"]])
        ders = [L]
        for _ in range(len(plan["coefficients"]) - 1):
            ders.append(ders[-1].deriv())
        t0, t1 = (mp.mpf(v) for v in plan["domain"])
        return [(t0, t1, lambda m, x: ders[m](x) if m < len(ders) else mp.mpf(0), len(ders) - 1)]
    s = _Spline(plan["knots"], plan["coefficients"], plan["degree"])
    zero = lambda i: all(v == 0 for v in plan["coefficients"][i:i + s.k + 1])  # noqa: E731 (piece i: c_i..c_i+k)
    return [(a, b, (lambda i: (lambda m, x: mp.mpf(0)) if zero(i) else (lambda m, x: s.deriv(m, i, x)))(i), s.k)
            for i, (a, b) in enumerate(zip(s.breaks[:-1], s.breaks[1:]))]


def _with_coefficients(plan, coef):
    return {**plan, "coefficients": list(coef)}


def _boundary_values(plan, summary):
    """``[(k, at, y^(k)(at) * tf^k, target)]`` for every boundary condition, exact."""
    pcs = _pieces(plan)
    tf = mp.mpf(summary["tf"])
    out = []
    for k in range(summary["n_initial"]):
        a, _, der, _ = pcs[0]
        out.append((k, "0", der(k, a) * tf**k, mp.mpf(0)))
    for k in range(summary["n_final"]):
        _, b, der, _ = pcs[-1]
        out.append((k, "tf", der(k, b) * tf**k, mp.mpf(summary["yf"]) if k == 0 else mp.mpf(0)))
    return out


def _transform(plan, summary, z, yf):
    """``I(z)`` of the module docstring for the plan (with final value ``yf``), exact."""
    pcs = _pieces(plan)
    den = [mp.mpf(v) for v in summary["plant"]["den"]][::-1]  # d_0, d_1, ...
    D = sum(d * z**i for i, d in enumerate(den))
    finite = summary["cancellation"] == "finite"
    Y = mp.mpc(0)
    for n, (a, b, der, deg) in enumerate(pcs):
        last = n == len(pcs) - 1
        for m in range(deg + 1):
            Y += der(m, a) * mp.exp(-z * a) / z ** (m + 1)
            if finite or not last:
                Y -= der(m, b) * mp.exp(-z * b) / z ** (m + 1)
    if finite:
        Y += yf * mp.exp(-z * mp.mpf(summary["tf"])) / z
    out = D * Y
    if summary["initial_conditions"] == "torque":
        a, _, der, deg = pcs[0]
        for m in range(deg + 1):
            d_above = sum(d * z**i for i, d in enumerate(den) if i > m)
            out -= der(m, a) / z ** (m + 1) * d_above
    return out


def _cancelled_zeros(summary):
    num = [mp.mpf(v) for v in summary["plant"]["num"]]
    while num and num[0] == 0:
        num.pop(0)
    low = num[::-1]  # ascending powers
    zs = mp.polyroots(low, maxsteps=200, extraprec=200, asc=True)
    dlow = [i * c for i, c in enumerate(low)][1:]
    return [(mp.mpc(z), mp.polyval(dlow, z, asc=True)) for z in zs if mp.re(z) >= 0 and mp.im(z) >= 0]


# ------------------------------------------------------------------ tests
def test_plan_object_is_complete(case):
    name, s, _ = case
    plan = s["plan"]
    assert plan["domain"] == [0.0, s["tf"]]
    assert len(plan["coefficients"]) == s["p"]
    if name == "spline":
        assert plan["basis"] == "bspline" and plan["degree"] == s["spline_degree"]
        assert len(plan["knots"]) == s["p"] + plan["degree"] + 1  # the clamped knot vector, not breakpoints
        assert "monomial_error" not in s
    else:
        assert plan["basis"] == "legendre" and set(plan) == {"basis", "domain", "coefficients"}
        assert s["monomial_error"] >= 0.0
    assert s["coefficients"] and s["status"] == "optimal"  # the README's keys stay


def test_plan_in_double_is_the_written_trajectory(case):
    """numpy / scipy in double reproduce y_d of trajectory.csv (written with 12 significant digits)."""
    _, s, traj = case
    plan, tf = s["plan"], s["tf"]
    t = traj["t"]
    inside = t <= tf
    if plan["basis"] == "legendre":
        y = Legendre(plan["coefficients"], domain=plan["domain"])(t[inside])
    else:
        y = BSpline(np.array(plan["knots"]), np.array(plan["coefficients"]), plan["degree"])(t[inside])
    assert np.max(np.abs(y - traj["y_d"][inside])) <= 1e-11 * abs(s["yf"])
    assert np.all(traj["y_d"][~inside] == s["yf"])


def test_exact_spline_evaluator_is_scipy_bspline():
    """The mpmath B-spline of this file is scipy's BSpline (so the exact checks test the written data)."""
    rng = np.random.default_rng(3)
    knots = np.concatenate([np.zeros(7), np.sort(rng.uniform(0, 2.0, 9)), np.full(7, 2.0)])
    knots = np.concatenate([[0.0], knots, [2.0]])
    coef = rng.normal(size=knots.size - 8)
    ref = BSpline(knots, coef, 7)
    mine = _Spline(knots, coef, 7)
    breaks = np.array([float(b) for b in mine.breaks])
    x = rng.uniform(0.0, 2.0, 40)
    for m in range(4):
        got = [float(mine.deriv(m, int(np.searchsorted(breaks, v, side="right") - 1), mp.mpf(v))) for v in x]
        scale = np.max(np.abs(ref.derivative(m).c)) if m else np.max(np.abs(coef))
        assert np.max(np.abs(np.array(got) - ref(x, nu=m))) <= 1e-12 * scale


def test_plan_meets_its_boundary_conditions_in_exact_arithmetic(case):
    _, s, _ = case
    plan = s["plan"]
    p, yf = s["p"], abs(s["yf"])
    coef = [mp.mpf(c) for c in plan["coefficients"]]
    with mp.workdps(DPS):
        values = _boundary_values(plan, s)
        basis = [_boundary_values(_with_coefficients(plan, np.eye(p)[j]), s) for j in range(p)]
        for i, (k, at, v, target) in enumerate(values):
            err = float(abs(v - target)) / yf
            if plan["basis"] == "bspline":  # end coefficients written exactly 0 / yf: exact in any arithmetic
                assert err == 0.0, f"y^({k})({at}) tf^{k}: {err:.3g} of |yf|"
                continue
            # the final rounding of each c_j, times the condition on basis function j (+ the
            # polishing residual, ~(cond(A) u)^2 of the solver's: below 1e-20)
            bound = float(U * sum(abs(c * basis[j][i][2]) for j, c in enumerate(coef))) / yf + 1e-20
            assert err <= bound, f"y^({k})({at}) tf^{k}: {err:.3g} of |yf| > bound {bound:.3g}"
            assert bound <= BC_LEVEL, f"y^({k})({at}): the coefficients' round-off alone gives {bound:.3g}"


def test_plan_cancels_the_unstable_modes_in_exact_arithmetic(case):
    name, s, _ = case
    plan = s["plan"]
    p, peak = s["p"], s["peak_torque"]
    coef = [mp.mpf(c) for c in plan["coefficients"]]
    with mp.workdps(DPS):
        yf = mp.mpf(s["yf"])
        zeros = _cancelled_zeros(s)
        assert len(zeros) == 2  # eq. (17): z = 49.8 and 225.3 (their mirror images are stable)
        for z, dN in zeros:
            rel = float(abs(_transform(plan, s, z, yf) / dN)) / peak
            w = [abs(_transform(_with_coefficients(plan, np.eye(p)[j]), s, z, 0)) for j in range(p)]
            if name == "spline":
                # spline plans re-impose only their boundary conditions exactly; the cancellation
                # holds to what a backward-stable solve of the row-scaled system guarantees
                bound = float(p * U * max(w) * sum(abs(c) for c in coef) / abs(dN)) / peak
            else:  # polished: the final rounding of each c_j only (as above)
                bound = float(U * sum(abs(c) * w[j] for j, c in enumerate(coef)) / abs(dN)) / peak + 1e-20
                assert bound <= CANCEL_LEVEL, f"z = {mp.nstr(z, 6)}: the coefficients' round-off alone gives {bound:.3g}"
            assert rel <= bound, f"z = {mp.nstr(z, 6)}: mode {rel:.3g} of the peak > bound {bound:.3g}"


def test_monomial_error_is_what_the_monomials_give_in_double(case):
    """``monomial_error``: the written monomials, evaluated in double, against the boundary conditions."""
    name, s, _ = case
    if name == "spline":  # no monomial form: no error to report, no warning about it
        assert "monomial_error" not in s and not any("monomial" in w for w in s.get("warnings", []))
        return
    from numpy.polynomial import Polynomial

    P, tf, yf = Polynomial(s["coefficients"]), s["tf"], s["yf"]
    errs = [abs(P.deriv(k)(0.0)) * tf**k / abs(yf) for k in range(s["n_initial"])]
    errs += [abs(P.deriv(k)(tf) - (yf if k == 0 else 0.0)) * tf**k / abs(yf) for k in range(s["n_final"])]
    # the same doubles through a different summation order: equal to a few units of the terms' round-off
    assert s["monomial_error"] == pytest.approx(max(errs), rel=0.5, abs=1e-12)
    warned = any("monomial coefficients" in w for w in s.get("warnings", []))
    assert warned == (s["monomial_error"] > 1e-9)
    if name.startswith("limited"):  # p = 20: the monomials cannot carry the plan, the plan object can
        assert s["monomial_error"] > 1e-4 and warned
