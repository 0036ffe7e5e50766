"""The evaluation arm: the two-mode design model with the continuum beam's next modes appended,
statically corrected (docs/design-notes.md §1 has the reference numbers)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from flexopt import FlexibleArm, IST_ARM, InvalidInputError
from flexopt.modal import ModalModel
from flexopt.plant import TransferFunctionPlant
from flexopt.simulate import simulate


@pytest.fixture(scope="module")
def ev():
    return FlexibleArm(residual_modes=4)


def _g(arm, s, output=0):
    """Frequency response from the state space (an independent route from tf_coefficients)."""
    return arm.C[output] @ np.linalg.solve(s * np.eye(arm.n_x) - arm.A, arm.B[:, 0]) + arm.D[output, 0]


def test_appended_frequencies_are_the_beams_modes_3_to_6(ev):
    beam = FlexibleArm(elements=16).natural_frequencies()
    design = FlexibleArm().natural_frequencies()
    got = ev.natural_frequencies()
    np.testing.assert_allclose(got[:2], design, rtol=1e-12)
    # eigh round-off on the small eigenvalues of the 16-element pencil: eps * w_max^2 / w^2 ~ 1e-11
    np.testing.assert_allclose(got[2:], beam[2:6], rtol=1e-10)
    # the continuum beam's 16-element values, printed to 0.1 rad/s
    np.testing.assert_allclose(got[2:], [381.0, 731.2, 1201.0, 1789.9], atol=0.05)
    assert ev.n_x == 14 and ev.state_names[3:7] == ("r1_dot", "r2_dot", "r3_dot", "r4_dot")


def test_static_correction_keeps_the_low_frequency_behaviour(ev):
    """Each appended mode adds b c (1/(s^2 + w^2) - 1/w^2) = -b c s^2 / (w^2 (s^2 + w^2)) to every
    output: checked against the 16-element beam's own mode data, so the design model's response is
    kept up to O(s^2) (its own response ~ 1/s^2: the relative change falls as s^4)."""
    design = FlexibleArm()
    beam = FlexibleArm(elements=16)
    from scipy.linalg import eigh

    w2, Phi = eigh(beam.K, beam.M)
    Phi = Phi[:, 3:7]
    b = Phi[0]  # torque participation (hub angle component), sign-free in the product b c
    for o in range(3):
        c = beam.C[o, beam.n_q:] @ Phi
        for w in (0.3, 20.0, 150.0, 500.0, 3000.0):
            s = 1j * w
            extra = np.sum(b * c * (1 / (s * s + w2[3:7]) - 1 / w2[3:7]))
            scale = max(abs(_g(ev, s, o)), abs(extra))
            assert abs(_g(ev, s, o) - _g(design, s, o) - extra) <= 1e-9 * scale
    rel = [abs(_g(ev, 1j * w) / _g(design, 1j * w) - 1) for w in (1.0, 0.1)]
    assert rel[0] < 1e-5 and 0.5e-4 < rel[1] / rel[0] < 2e-4  # the s^4 law (round-off at w = 0.1)
    assert ev.rigid_gain == design.rigid_gain


def test_zeros_with_and_without_the_correction():
    """Corrected, the first NMP zero stays near 49.79 rad/s and the second lands near 209.7;
    appended uncorrected it moves to 49.04 rad/s, onto the first pole (49.034)."""
    ev = FlexibleArm(residual_modes=4)
    z = ev.zeros()
    rhp = np.sort(z[(np.abs(z.imag) < 1e-9 * np.abs(z)) & (z.real > 0)].real)
    np.testing.assert_allclose(rhp, [49.787, 209.70], atol=0.01)
    # uncorrected: the same bank without its feedthrough; the zero from a sign change on the real axis
    uncorrected = lambda s: (ev.C[0] @ np.linalg.solve(s * np.eye(ev.n_x) - ev.A, ev.B[:, 0])).real  # noqa: E731
    z1 = brentq(uncorrected, 49.035, 49.7)
    assert z1 == pytest.approx(49.04, abs=0.005)
    assert abs(_g(ev, 49.787)) < 1e-9 * abs(_g(ev, 1.0))


def test_tf_coefficients_match_the_state_space(ev):
    num, den = ev.tf_coefficients()
    assert num.size == den.size  # biproper: the static correction is a feedthrough
    for w in (3.0, 30.0, 100.0, 400.0, 2000.0):
        s = 1j * w
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(_g(ev, s), rel=1e-10)


def test_nonlinear_bank_is_driven_by_the_torque_alone(ev):
    design = FlexibleArm()
    rng = np.random.default_rng(3)
    x = rng.normal(size=ev.n_x) * np.r_[1.0, 0.1, 0.01, [0.1] * 4, 0.5, 0.01, 0.001, [1e-4] * 4]
    tau = 0.07
    f = ev.nonlinear_rhs(x, tau)
    arm_idx = [0, 1, 2, 7, 8, 9]
    np.testing.assert_allclose(f[arm_idx], design.nonlinear_rhs(x[arm_idx], tau), rtol=1e-13, atol=1e-300)
    om, zeta, b, _ = ev.residual_bank
    np.testing.assert_allclose(f[3:7], -om**2 * x[10:] - 2 * zeta * om * x[3:7] + b * tau, rtol=1e-13)
    np.testing.assert_allclose(f[7:], x[:7], rtol=0)
    # numpy and CasADi right-hand sides agree (the CasADi one is the scalar qdd)
    cas = np.asarray(ev.casadi_rhs("nonlinear")(x, tau)).ravel()
    np.testing.assert_allclose(cas, f, rtol=1e-12, atol=1e-12 * np.max(np.abs(f)))
    # linearisation at rest equals (A, B): central differences, error O(h^2) of the quadratic terms
    h = 1e-7
    J = np.column_stack([(ev.nonlinear_rhs(h * e, 0.0) - ev.nonlinear_rhs(-h * e, 0.0)) / (2 * h)
                         for e in np.eye(ev.n_x)])
    np.testing.assert_allclose(J, ev.A, rtol=1e-6, atol=1e-6 * np.max(np.abs(ev.A)))
    np.testing.assert_allclose((ev.nonlinear_rhs(np.zeros(ev.n_x), h) - ev.nonlinear_rhs(np.zeros(ev.n_x), -h))
                               / (2 * h), ev.B[:, 0], rtol=1e-8)


def test_energy_of_the_evaluation_arm_is_conserved_without_torque(ev):
    x0 = np.zeros(ev.n_x)
    x0[0], x0[8], x0[10:] = 2.0, 0.01, [1e-4, -1e-4, 5e-5, 2e-5]
    sol = solve_ivp(lambda t, x: ev.nonlinear_rhs(x, 0.0), (0, 0.05), x0, method="DOP853", rtol=1e-11, atol=1e-13)
    E = ev.energy(sol.y)
    assert np.max(np.abs(E / E[0] - 1)) < 1e-8  # integrator tolerance 1e-11 over ~15 periods of 1790 rad/s


def test_simulated_outputs_include_the_feedthrough(ev):
    """simulate's tip output against an independent exact discretisation of (A, B, C, D)."""
    from scipy.signal import StateSpace, lsim

    t = np.linspace(0.0, 0.3, 3001)
    torque = lambda tt: 0.01 * np.sin(40 * tt) * np.exp(-10 * tt)  # noqa: E731  (smooth: no jump for lsim)
    res = simulate(ev, t, torque=torque, model="linear", rtol=1e-10, atol=1e-14)
    _, y, _ = lsim(StateSpace(ev.A, ev.B, ev.C[:1], ev.D[:1]), torque(t), t)
    # lsim holds the input linearly between samples: error ~ h^2 max|u''| / 8 = 2e-8 N m, ~2e-6 of the
    # torque, so 1e-5 relative; leaving out the feedthrough D tau (~5e-6 m here) would exceed it 70 times
    assert np.max(np.abs(res.tip - y)) < 1e-5 * np.max(np.abs(y))
    assert np.max(np.abs(ev.D[0, 0] * torque(t))) > 50 * 1e-5 * np.max(np.abs(y))
    assert res.tip.shape == t.shape


def test_designs_refuse_the_evaluation_arm_and_design_model_drops_the_bank(ev):
    for build in (TransferFunctionPlant.from_arm, ModalModel.from_arm):
        with pytest.raises(InvalidInputError) as exc:
            build(ev)
        assert exc.value.field == "arm" and "design_model" in str(exc.value)
    d = ev.design_model()
    assert d.residual_modes == 0 and np.array_equal(d.A, FlexibleArm().A)
    assert ev.scaled(ei=1.1).residual_modes == 4
    assert ev.scaled(ei=1.1).params.ei == pytest.approx(1.1 * IST_ARM.ei, rel=1e-15)


def test_bad_residual_inputs_name_the_field():
    with pytest.raises(InvalidInputError) as exc:
        FlexibleArm(residual_modes=-1)
    assert exc.value.field == "residual_modes"
    with pytest.raises(InvalidInputError) as exc:
        FlexibleArm(residual_modes=5, residual_elements=3)
    assert exc.value.field == "residual_elements"
    with pytest.raises(InvalidInputError) as exc:
        FlexibleArm(residual_modes=2, damping_ratio=[0.01, 0.01, 0.01])  # needs 2 + 2
    assert exc.value.field == "damping_ratio"


def test_damping_applies_to_the_appended_modes():
    ev = FlexibleArm(residual_modes=2, damping_ratio=[0.0, 0.0, 0.02, 0.05])
    p = ev.poles()
    for w, z in zip(ev.natural_frequencies()[2:], (0.02, 0.05)):
        k = np.argmin(np.abs(p - (-z * w + 1j * w * np.sqrt(1 - z * z))))
        assert p[k] == pytest.approx(-z * w + 1j * w * np.sqrt(1 - z * z), rel=1e-10)
