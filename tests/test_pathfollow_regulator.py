"""Exosystem (29), regulator equations (27), singular speeds and the gain schedule.

References: the printed path (29) and its derivatives; an independent transfer-function solution
of (27) for the path (29); the eigenvector solution ``Gamma u_k = G(v lambda_k)^-1 Q u_k`` for a
general plant with ``D != 0``; docs/design-notes.md §1 (zeros, singular speeds, |L| values).
"""

import math

import numpy as np
import pytest

from flexopt import InvalidInputError, simulate
from flexopt.pathfollow import (
    EQ30_GAIN,
    Exosystem,
    GainSchedule,
    LinearPlant,
    SingularRegulatorError,
    conditioning_report,
    decaying_step_path,
    singular_speeds,
    solve_regulator,
)

YF, WD = math.pi / 8, 20.0
RESIDUAL_TOL = 1e-9  # the required bound on the relative residual of (27)


@pytest.fixture(scope="module")
def exo():
    return decaying_step_path(YF, WD)


@pytest.fixture(scope="module")
def plant(arm):
    return LinearPlant.from_arm(arm, "tip_angle")


@pytest.fixture(scope="module")
def v_star(arm):
    z = arm.zeros("tip")
    return float(np.min(np.abs(z.real))) / WD  # 49.77 / 20


def _residual(plant, exo, v, Pi, Gam):
    r1 = np.linalg.norm(v * Pi @ exo.S - plant.A @ Pi - plant.B @ Gam)
    d1 = np.linalg.norm(v * Pi @ exo.S) + np.linalg.norm(plant.A @ Pi) + np.linalg.norm(plant.B @ Gam)
    r2 = np.linalg.norm(plant.C @ Pi + plant.D @ Gam - exo.Q)
    return max(r1 / d1 if d1 else r1, r2 / np.linalg.norm(exo.Q))


# ------------------------------------------------------------------ exosystem
def test_path_29_closed_form_and_printed_derivatives(exo):
    g = np.linspace(0.0, 0.6, 61)
    e = np.exp(-WD * g)
    y = (1 - e * (1 + WD * g)) * YF
    dy = (WD * e * (1 + WD * g) - WD * e) * YF  # as printed in (29)
    d2y = (-WD**2 * e * (1 + WD * g) + 2 * WD**2 * e) * YF
    np.testing.assert_allclose(exo.y_d(g)[0], y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(exo.dy_d(g, 1)[0], dy, rtol=0, atol=1e-13 * WD)
    np.testing.assert_allclose(exo.dy_d(g, 2)[0], d2y, rtol=0, atol=1e-12 * WD**2)
    for gi in (0.0, 0.03, 0.2, 1.5):  # closed form == matrix exponential of the realisation
        np.testing.assert_allclose(exo.omega(gi), exo.omega_expm(gi), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(exo.eigenvalues, [-WD, -WD, 0.0], atol=1e-6)
    assert not exo.skew_symmetric and exo.bounded
    assert exo.y_d([0.0])[0, 0] == 0.0 and exo.y_d([50.0])[0, 0] == pytest.approx(YF, rel=1e-15)


def test_general_exosystems_flow_and_boundedness():
    w = 3.0
    harmonic = Exosystem([[0.0, w], [-w, 0.0]], [1.0, 0.0], [1.0, 0.0])
    assert harmonic.skew_symmetric and harmonic.bounded
    for g in (0.0, 0.4, 2.0):
        np.testing.assert_allclose(harmonic.omega(g), [np.cos(w * g), -np.sin(w * g)], atol=1e-13)
    ramp = Exosystem([[0.0, 1.0], [0.0, 0.0]], [[0.0, 1.0]], [0.0, 1.0], gamma0=1.0)
    assert not ramp.bounded
    np.testing.assert_allclose(ramp.y_d([3.0]), [[1.0]])  # omega(3) = [2, 1] -> Q omega = 1
    assert not Exosystem([[0.5]], [[1.0]], [1.0]).bounded


@pytest.mark.parametrize("kwargs,field", [
    (dict(S=[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], Q=[[1.0, 0.0, 0.0]], omega0=[1.0, 0.0, 0.0]), "exosystem.S"),
    (dict(S=np.eye(3), Q=[[1.0, 0.0]], omega0=[1.0, 0.0, 0.0]), "exosystem.Q"),
    (dict(S=np.eye(3), Q=[[1.0, 0.0, 0.0]], omega0=[1.0, 0.0]), "exosystem.omega0"),
    (dict(S=[[np.nan]], Q=[[1.0]], omega0=[1.0]), "exosystem.S"),
    (dict(S=[[0.0]], Q=[[1.0]], omega0=[1.0], gamma0=math.inf), "exosystem.gamma0"),
    (dict(S=[["a"]], Q=[[1.0]], omega0=[1.0]), "exosystem.S"),
])
def test_bad_exosystems(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        Exosystem(**kwargs)


@pytest.mark.parametrize("yf,wd,field", [(0.0, 20.0, "yf"), (0.3, -1.0, "omega_d"), (math.nan, 20.0, "yf")])
def test_bad_path_29(yf, wd, field):
    with pytest.raises(InvalidInputError, match=field):
        decaying_step_path(yf, wd)


def test_exosystem_with_too_many_outputs_is_refused(plant):
    two_rows = Exosystem(np.zeros((2, 2)), np.eye(2), [1.0, 0.0])
    with pytest.raises(InvalidInputError, match="exosystem.Q"):
        solve_regulator(plant, two_rows, 1.0)


# ---------------------------------------------------------- regulator (27)
def test_plant_zeros_and_singular_speeds(plant, exo):
    np.testing.assert_allclose(np.sort(plant.zeros.real), [-225.31, -49.772, 49.772, 225.31], rtol=1e-4)
    speeds = singular_speeds(plant, exo)
    # singular speeds v* = zero / omega_d (docs/design-notes.md §1)
    np.testing.assert_allclose([s.speed for s in speeds], [49.772 / 20, 225.31 / 20], rtol=1e-4)
    assert all(s.eigenvalue == pytest.approx(-WD) for s in speeds)
    assert [s.speed for s in singular_speeds(plant, exo, v_max=5.0)] == [speeds[0].speed]


@pytest.mark.parametrize("v", [0.0, 0.5, 1.0, 2.0, 2.4, 3.0, 5.0])
def test_regulator_residuals(plant, exo, v):
    sol = solve_regulator(plant, exo, v)
    assert _residual(plant, exo, v, sol.Pi, sol.Gamma) <= RESIDUAL_TOL
    assert sol.residual <= RESIDUAL_TOL
    # the lambda = 0 column is the rest state theta = yf, eta = 0, reached with zero torque
    np.testing.assert_allclose(sol.Pi[:, 0], [0, 0, 0, YF, 0, 0], atol=1e-12)
    assert abs(sol.Gamma[0, 0]) <= 1e-12


@pytest.mark.parametrize("v", [0.5, 1.0, 2.0, 3.0])
def test_regulator_matches_transfer_function_solution(arm, exo, plant, v):
    """Independent solution: u = (a1 + a2 t) e^{s0 t}, s0 = -v omega_d, must give y_d along gamma = v t."""
    num, den = arm.tf_coefficients("tip")
    scale = arm.params.hub_radius + arm.params.link_length
    s0 = -v * WD
    P = np.polyval(num, s0) / np.polyval(den, s0) / scale
    dP = (np.polyval(np.polyder(num), s0) * np.polyval(den, s0)
          - np.polyval(num, s0) * np.polyval(np.polyder(den), s0)) / np.polyval(den, s0) ** 2 / scale
    c1, c2 = -YF, -YF * WD * v
    a2 = c2 / P
    a1 = (c1 - a2 * dP) / P
    sol = solve_regulator(plant, exo, v)
    np.testing.assert_allclose([sol.Gamma[0, 1], sol.Gamma[0, 2] * v], [a1, a2], rtol=1e-8)


def test_regulator_for_general_plant_with_feedthrough():
    """Random square plant with D != 0 and a harmonic exosystem: Gamma u_k = G(v lambda_k)^-1 Q u_k."""
    rng = np.random.default_rng(5)
    n = 4
    A = rng.normal(size=(n, n)) - 3 * np.eye(n)
    B, C, D = rng.normal(size=(n, 1)), rng.normal(size=(1, n)), np.array([[0.7]])
    plant = LinearPlant(A, B, C, D)
    exo = Exosystem([[0.0, 2.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0.5, -0.2]], [1.0, 0.0, 1.0])
    v = 1.3
    sol = solve_regulator(plant, exo, v)
    assert _residual(plant, exo, v, sol.Pi, sol.Gamma) <= RESIDUAL_TOL
    lam, U = np.linalg.eig(exo.S)
    for k in range(3):
        s = v * lam[k]
        G = (C @ np.linalg.solve(s * np.eye(n) - A, B) + D)[0, 0]
        np.testing.assert_allclose(sol.Gamma @ U[:, k], (exo.Q @ U[:, k]) / G, rtol=1e-9, atol=1e-12)
    with pytest.raises(InvalidInputError, match="plant"):
        LinearPlant(A, np.hstack([B, B]), C, np.zeros((1, 2)))


def test_invariant_manifold_through_the_plant(arm, plant, exo):
    """Open loop from x(0) = Pi omega(0) with u = Gamma omega(v t): the tip angle follows y_d(v t)."""
    v = 1.0
    sol = solve_regulator(plant, exo, v)
    t = np.linspace(0.0, 0.4, 81)
    res = simulate(arm, t, lambda ti: float(sol.Gamma[0] @ exo.omega(v * ti)), x0=sol.Pi @ exo.omega0,
                   rtol=1e-11, atol=1e-13)
    y = plant.output_of(res.x)[0]
    np.testing.assert_allclose(y, exo.y_d(v * t)[0], rtol=0, atol=1e-7 * YF)
    # starting on the manifold is not physical (eta1 = -0.42 m at v_d = 1, docs/design-notes.md §1)
    assert (sol.Pi @ exo.omega0)[4] == pytest.approx(-0.42, abs=0.005)


def test_speed_assigned_torque_step_and_norm_L_match_facts(plant, exo):
    """Printed gain (30): |L| = 430 (v=1), 4.1e3 (v=2.4), 7e7 (v=2.488); step 19.5 N m at v=1
    (docs/design-notes.md §1)."""
    K = EQ30_GAIN
    for v, norm in ((1.0, 430.0), (2.4, 4.1e3), (2.488, 7e7)):
        # 2.488 is 2.5e-4 (relative) from v*: inside the default refusal tolerance 1e-3, so lower it
        L = solve_regulator(plant, exo, v, singular_tol=1e-5).feedforward_gain(K)
        assert np.linalg.norm(L) == pytest.approx(norm, rel=0.05), v
    L1 = solve_regulator(plant, exo, 1.0).feedforward_gain(K)
    assert (L1 @ exo.omega0)[0] == pytest.approx(19.5, rel=0.01)


# -------------------------------------------------------------- singular
def test_singular_speed_is_refused_with_speed_and_zero(plant, exo, v_star):
    with pytest.raises(SingularRegulatorError, match="singular") as info:
        solve_regulator(plant, exo, v_star)
    msg = str(info.value)
    assert f"{v_star:.6g}" in msg and "-49.7725" in msg and info.value.field == "speed"
    assert info.value.zero.real == pytest.approx(-49.7725, rel=1e-5)
    # within the tolerance (relative 1e-3 by default): refused too; just outside: solved, badly conditioned
    with pytest.raises(SingularRegulatorError, match="within the tolerance"):
        solve_regulator(plant, exo, v_star * (1 + 5e-4))
    near = solve_regulator(plant, exo, v_star * (1 - 2e-3))
    far = solve_regulator(plant, exo, 1.0)
    assert near.condition > 1e3 * far.condition
    assert near.residual <= RESIDUAL_TOL
    with pytest.raises(InvalidInputError, match="speed"):
        solve_regulator(plant, exo, -1.0)


def test_every_speed_singular_when_zero_meets_constant_mode():
    # plant with a zero at the origin (derivative output) and a constant path mode
    plant = LinearPlant([[0.0, 1.0], [0.0, -1.0]], [[0.0], [1.0]], [[0.0, 1.0]], [[0.0]])
    exo = Exosystem([[0.0]], [[1.0]], [1.0])
    with pytest.raises(SingularRegulatorError, match="every speed"):
        solve_regulator(plant, exo, 1.0)


def test_conditioning_report_near_singular_speed(plant, exo, v_star):
    rep = conditioning_report(plant, exo, EQ30_GAIN, (0.0, 5.0), n_grid=26)
    assert [s["speed"] for s in rep["singular_speeds"]] == [pytest.approx(v_star)]
    near = rep["near_singular"][0]
    below = sorted((r for r in near["samples"] if r["relative_offset"] < 0), key=lambda r: -abs(r["relative_offset"]))
    assert all(b["norm_L"] > a["norm_L"] and b["condition"] > a["condition"] for a, b in zip(below, below[1:]))
    assert near["growth_exponent"] == pytest.approx(-2.0, abs=0.02)  # |L| ~ (v - v*)^-2 (docs/design-notes.md §1)
    assert max(rep["grid"]["residual"]) <= RESIDUAL_TOL


# ------------------------------------------------------------ schedule
@pytest.mark.parametrize("v_hi", [1.5, 2.0, 2.4])
def test_gain_schedule_matches_direct_solve(plant, exo, v_hi):
    sched = GainSchedule.fit(plant, exo, 0.0, v_hi, tol=1e-10)
    assert sched.accuracy <= 1e-9
    L_fit = sched.feedforward(EQ30_GAIN)
    rng = np.random.default_rng(1)
    for v in np.concatenate([[0.0, v_hi], rng.uniform(0.0, v_hi, 40)]):
        sol = solve_regulator(plant, exo, v)
        X = np.vstack([sol.Pi, sol.Gamma])
        Pi, Gam = sched.evaluate(v)
        assert np.linalg.norm(np.vstack([Pi, Gam]) - X) <= 2 * sched.accuracy * np.linalg.norm(X)
        L = sol.feedforward_gain(EQ30_GAIN)
        # L = Gamma - K Pi amplifies the relative error by at most |[-K, 1]| |X| / |L|
        amp = np.linalg.norm(np.hstack([-EQ30_GAIN, [[1.0]]])) * np.linalg.norm(X) / np.linalg.norm(L)
        assert np.linalg.norm(L_fit(v) - L) <= 2 * sched.accuracy * amp * np.linalg.norm(L)


def test_gain_schedule_cannot_cross_a_singular_speed(plant, exo, v_star):
    with pytest.raises(SingularRegulatorError, match="cannot be reached continuously from rest"):
        GainSchedule.fit(plant, exo, 0.0, 3.0)
    with pytest.raises(InvalidInputError, match="v_hi > v_lo"):
        GainSchedule.fit(plant, exo, 1.0, 1.0)


def test_scheduled_gain_derivative_matches_finite_differences(plant, exo):
    L = GainSchedule.fit(plant, exo, 0.0, 2.0).feedforward(EQ30_GAIN)
    h = 1e-5
    for v in (0.3, 1.0, 1.7):
        fd = (solve_regulator(plant, exo, v + h).feedforward_gain(EQ30_GAIN)
              - solve_regulator(plant, exo, v - h).feedforward_gain(EQ30_GAIN)) / (2 * h)
        np.testing.assert_allclose(L.derivative(v), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


# ------------------------------------------------------------------ rational schedule
EPS = np.finfo(float).eps


def _markov(N: int, j: int, half_width: float) -> float:
    """Markov brothers' inequality: ``max |p^(j)| <= T_N^(j)(1) / h^j max |p|`` on an interval of
    half-width ``h`` for every polynomial ``p`` of degree ``N``; ``T_N^(j)(1) = prod_{i<j} (N^2 - i^2)/(2i + 1)``."""
    out = 1.0
    for i in range(j):
        out *= (N * N - i * i) / (2 * i + 1)
    return out / half_width**j


def _general_plant():
    rng = np.random.default_rng(5)
    n = 4
    A = rng.normal(size=(n, n)) - 3 * np.eye(n)
    plant = LinearPlant(A, rng.normal(size=(n, 1)), rng.normal(size=(1, n)), np.array([[0.7]]))
    exo = Exosystem([[0.0, 2.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0.5, -0.2]], [1.0, 0.0, 1.0])
    return plant, exo


def _reference_x(plant, exo, v, order=3):
    from _reference import regulator_derivatives

    return [np.array(R.tolist(), dtype=float)
            for R in regulator_derivatives(plant.A, plant.B, plant.C, plant.D, exo.S, exo.Q, v, order=order, dps=40)]


@pytest.mark.parametrize("case", ["arm", "general"])
def test_rational_schedule_is_exact_with_its_derivatives(plant, exo, case):
    """d(v) [Pi; Gamma](v) is a polynomial: the fit terminates, and X to X''' match a 40-digit reference.

    Reference: the Kronecker system of (27) solved in mpmath, ``M x^(k) = -k M1 x^(k-1)``
    (tests/_reference.py, independent of flexopt). Tolerance, from the method's error: the fit is
    ``X_fit = P_fit / d`` with ``P_fit - P = dP`` a polynomial of degree ``N`` (the numerator's) and
    ``max |dP| <= eps_fit max |P|``; ``eps_fit`` is twice the larger of the fit's validated accuracy
    and its value error measured here (the validation samples 257 points of a degree-N polynomial)
    plus the evaluation round-off ``(N + 1) eps``. By Leibniz and Markov's inequality
    ``|X_fit^(k) - X^(k)| <= eps_fit max|P| sum_j C(k, j) Markov_j |(1/d)^(k-j)(v)|``, the derivatives
    of ``1/d`` taken from its roots ``z_i / lambda_j`` (30 digits). Markov's factor is attained at the
    ends of the interval, and ``X^(k)`` can be small there against ``X`` (the arm's second derivative
    at v = 0 is 7e-3 of ``2 |M^-1 M1|^2 |X|``), so a fixed relative bound per derivative (a digit per
    order, 1e-10 for the second) is machine luck: 1.41e-10 was seen on another CPU, 7.7e-11 here.
    Measured here: error / bound <= 0.16 (arm) and 0.09 (general).
    """
    import mpmath as mp

    from flexopt.pathfollow import RationalSchedule

    if case == "general":
        plant, exo = _general_plant()
        v_hi = 1.5
    else:
        v_hi = 2.2
    rs = RationalSchedule.fit(plant, exo, 0.0, v_hi)
    lam = np.linalg.eigvals(exo.S)
    lam = lam[np.abs(lam) > 1e-12]
    assert rs.degree[1] == lam.size * plant.zeros.size  # d = prod over nonzero eigenvalues and plant zeros
    # Cramer: deg adj <= (n + m) q - 1; the arm's terminates at 10 (the plain Chebyshev fit needs ~40 terms)
    assert rs.degree[0] <= (plant.n + plant.m) * exo.n_states - 1
    if case == "arm":
        assert rs.degree[0] <= 12
    assert rs.accuracy <= 1e-12
    v = np.concatenate([[0.0, v_hi], np.random.default_rng(2).uniform(0.0, v_hi, 12)])
    D = rs.derivatives(v)
    refs = [_reference_x(plant, exo, vi) for vi in v]
    nf = np.linalg.norm
    roots = [mp.mpc(complex(z / lj)) for z in plant.zeros for lj in lam]

    def d(x):
        return mp.fprod([x - r for r in roots]).real

    grid = np.linspace(0.0, v_hi, 257)
    p_max = max(abs(float(d(g))) * nf(X) for g, X in zip(grid, rs.derivatives(grid, order=0)[0]))
    N, half = rs.degree[0], 0.5 * v_hi
    value_err = max(nf(D[0, i] - refs[i][0]) / nf(refs[i][0]) for i in range(v.size))
    eps_fit = 2.0 * max(rs.accuracy, value_err) + (N + 1) * EPS
    for i, vi in enumerate(v):
        with mp.workdps(30):
            inv_d = [abs(float(mp.diff(lambda x: 1 / d(x), mp.mpf(vi), j))) for j in range(4)]
        for k in range(4):
            bound = eps_fit * p_max * sum(math.comb(k, j) * _markov(N, j, half) * inv_d[k - j] for j in range(k + 1))
            err = nf(D[k, i] - refs[i][k])
            assert err <= bound, (vi, k, err, bound)
            # the bound is a claim worth testing: at most 2e-8 relative, even for X''' at an end
            assert bound <= 2e-8 * nf(refs[i][k]), (vi, k, bound / nf(refs[i][k]))
    Pi, Gam = rs.evaluate(1.0)
    ref1 = _reference_x(plant, exo, 1.0, order=0)[0]
    assert nf(np.vstack([Pi, Gam]) - ref1) <= eps_fit * p_max / abs(float(d(mp.mpf(1.0))))


def test_rational_schedule_refuses_a_singular_speed_and_bad_input(plant, exo):
    from flexopt.pathfollow import RationalSchedule

    with pytest.raises(SingularRegulatorError, match="cannot be reached continuously from rest"):
        RationalSchedule.fit(plant, exo, 0.0, 3.0, field_name="vmax")
    with pytest.raises(InvalidInputError, match="v_hi > v_lo"):
        RationalSchedule.fit(plant, exo, 1.0, 1.0)
    rs = RationalSchedule.fit(plant, exo, 0.0, 2.0)
    with pytest.raises(InvalidInputError, match="order"):
        rs.derivatives([1.0], order=4)
