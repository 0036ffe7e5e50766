"""The model quadratic in the deformation (flexopt/arm/model.py; checks listed in docs/design-notes.md §1):
linearisation, scaling, energy."""

import numpy as np
import pytest

from flexopt import FlexibleArm, simulate


def test_linearisation_at_rest_equals_linear_model(arm):
    import casadi as ca

    f = arm.casadi_rhs("nonlinear")
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u")
    jac = ca.Function("linearised", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    A, B = (np.array(m) for m in jac(np.zeros(6), 0.0))
    assert np.max(np.abs(A - arm.A)) <= 1e-9 * np.max(np.abs(arm.A))
    assert np.max(np.abs(B - arm.B)) <= 1e-9 * np.max(np.abs(arm.B))


def test_linearisation_by_finite_differences_of_numpy_rhs(arm):
    """Independent of CasADi: central differences of the numpy right-hand side at rest."""
    h = 1e-7
    A = np.column_stack([(arm.nonlinear_rhs(h * e, 0.0) - arm.nonlinear_rhs(-h * e, 0.0)) / (2 * h)
                         for e in np.eye(6)])
    np.testing.assert_allclose(A, arm.A, rtol=1e-6, atol=1e-6 * np.abs(arm.A).max())


def test_numpy_and_casadi_rhs_agree_away_from_rest(arm):
    f = arm.casadi_rhs("nonlinear")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=6) * np.array([5, 0.5, 0.5, 1, 0.05, 0.05])
        u = rng.normal()
        np.testing.assert_allclose(np.array(f(x, u)).ravel(), arm.nonlinear_rhs(x, u), rtol=1e-12, atol=1e-9)
    fl = arm.casadi_rhs("linear")
    np.testing.assert_allclose(np.array(fl(x, u)).ravel(), arm.linear_rhs(x, u), rtol=1e-12)


def test_nonlinear_terms_are_present_away_from_rest(arm):
    x = np.array([10.0, 0.0, 0.0, 0.0, 0.02, 0.0])  # spinning with a deflection
    assert not np.allclose(arm.nonlinear_rhs(x, 0.0), arm.linear_rhs(x, 0.0), rtol=1e-3)


def _bang_bang(a):
    return lambda t: a if t < 0.2 else (-a if t < 0.4 else 0.0)


def _relative_difference(arm, a):
    kw = dict(breakpoints=[0.2, 0.4], rtol=1e-12, atol=1e-15)
    lin = simulate(arm, 0.6, _bang_bang(a), model="linear", **kw)
    nl = simulate(arm, 0.6, _bang_bang(a), model="nonlinear", **kw)
    return np.max(np.abs(nl.tip - lin.tip)) / np.max(np.abs(lin.tip))


def test_nonlinear_difference_grows_as_torque_squared(arm):
    d1, d2, d3 = (_relative_difference(arm, a) for a in (1e-2, 2e-2, 4e-2))
    assert d2 / d1 == pytest.approx(4.0, rel=0.03)
    assert d3 / d2 == pytest.approx(4.0, rel=0.03)
    # over two decades of torque the relative difference spans four
    assert _relative_difference(arm, 0.1) / _relative_difference(arm, 1e-3) == pytest.approx(1e4, rel=0.05)
    assert 1e-5 < d1 < 1e-3  # small but far above the integrator's 1e-12


class _WorkMeter:
    """A 'feedback law' that applies a bang-bang torque and integrates its power tau * theta_dot."""

    n_states = 1
    z0 = np.zeros(1)

    def __init__(self, a):
        self.u = _bang_bang(a)

    def torque(self, t, x, z):
        return self.u(t)

    def dz(self, t, x, z):
        return np.array([self.u(t) * x[0]])


def test_energy_balances_work_of_the_torque(arm):
    """dE/dt = tau * theta_dot for the nonlinear model: energy gained equals the work done."""
    res = simulate(arm, np.linspace(0, 0.6, 601), None, _WorkMeter(0.05), model="nonlinear",
                   breakpoints=[0.2, 0.4], rtol=1e-12, atol=1e-15)
    e = arm.energy(res.x)
    assert np.max(e) > 1e-3
    assert np.max(np.abs(e - res.z[0])) < 1e-9 * np.max(e)
