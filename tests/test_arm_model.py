"""The IST arm model against the paper's eq. (17)/(18)/(30) and the independent closed forms of
docs/design-notes.md §1."""

import math

import control
import numpy as np
import pytest

from flexopt import ArmParameters, FlexibleArm, IST_ARM, InvalidInputError, preset
from flexopt.arm.model import STATE_NAMES

# eq. (17): y/tau = (92.5 s^4 - 4.924e6 s^2 + 1.163e10) / (s^2 (s^4 + 56780 s^2 + 1.307e8))
PRINTED_NUM = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]
PRINTED_DEN = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]
PAPER_K30 = np.array([[-10.25, -16.85, -2.32, -181.83, -126.24, 8.12]])


def test_transfer_function_matches_eq17(arm):
    num, den = arm.tf_coefficients("tip")
    assert num.shape == (5,) and den.shape == (7,)
    assert den[0] == 1.0
    for got, printed in zip(np.concatenate([num, den]), PRINTED_NUM + PRINTED_DEN):
        if printed == 0.0:
            assert got == 0.0
        else:
            assert got == pytest.approx(printed, rel=1e-3)
    # Every coefficient is within one unit of its last printed digit. (They do not all round to the
    # printed value: -4.9247e6 rounds to -4.925e6, not -4.924e6. Parameters exist that round
    # all five, e.g. I_H = 7.61e-4, rho_a = 0.09012, EI = 0.20045, but they put the zero at 49.78
    # against the printed 49.77 of eq. (18): the paper's digits are not mutually consistent at the
    # last place, and the preset keeps the zeros and frequencies.)
    printed_digits = [(num[0], 92.5, 3), (num[2], -4.924e6, 4), (num[4], 1.163e10, 4),
                      (den[2], 56780.0, 4), (den[4], 1.307e8, 4)]
    for got, printed, sig in printed_digits:
        ulp = 10.0 ** (np.floor(np.log10(abs(printed))) - sig + 1)
        assert abs(got - printed) <= ulp


def test_zeros_and_natural_frequencies_match_eq18(arm):
    z = arm.zeros("tip")
    assert np.all(np.abs(z.imag) < 1e-9 * np.abs(z.real))
    np.testing.assert_allclose(np.sort(z.real), [-225.29, -49.77, 49.77, 225.29], rtol=1e-3)
    np.testing.assert_allclose(arm.natural_frequencies(), [49.03, 233.17], rtol=2e-4)
    np.testing.assert_allclose(arm.poles().real, 0.0, atol=1e-6)
    assert np.sum(np.abs(arm.poles()) < 1e-6) == 2  # rigid double integrator


def test_transfer_function_agrees_with_state_space_route(arm):
    """Independent route: python-control's ss2tf of the state space, compared as frequency responses."""
    g_ss = control.ss2tf(control.ss(arm.A, arm.B, arm.C[:1], arm.D[:1]))
    g_tf = arm.transfer_function("tip")
    w = np.array([3.0, 30.0, 100.0, 400.0, 2000.0])
    np.testing.assert_allclose(g_ss(1j * w), g_tf(1j * w), rtol=1e-8)
    s = 1j * w
    direct = arm.C[0] @ np.linalg.solve(s[:, None, None] * np.eye(6) - arm.A, arm.B)[..., 0].T
    np.testing.assert_allclose(direct, g_tf(1j * w), rtol=1e-8)


def test_mass_stiffness_and_geometric_matrices_match_closed_forms(arm):
    p = IST_ARM
    r, L, ra, ei = p.hub_radius, p.link_length, p.rho_a, p.ei
    M11 = p.hub_inertia + ra * L * (L**2 + 3 * L * r + 3 * r**2) / 3
    M12 = ra * L * (7 * L + 10 * r) / 20
    M13 = ra * L * (3 * L + 5 * r) / 60
    Mee = ra * L * np.array([[13 / 35, 11 / 210], [11 / 210, 1 / 105]])
    Kee = ei / L**3 * np.array([[12, 6], [6, 4]])
    G = ra * np.array([[3 * (5 * L + 7 * r) / 35, (9 * L + 14 * r) / 140],
                       [(9 * L + 14 * r) / 140, (5 * L + 7 * r) / 210]])
    np.testing.assert_allclose(arm.M, [[M11, M12, M13], [M12, *Mee[0]], [M13, *Mee[1]]], rtol=1e-13)
    np.testing.assert_allclose(arm.K[1:, 1:], Kee, rtol=1e-13)
    assert np.all(arm.K[0] == 0) and np.all(arm.K[:, 0] == 0)
    np.testing.assert_allclose(arm.G, G, rtol=1e-13)
    assert arm.rigid_inertia == pytest.approx(6.462e-3, rel=1e-4)


def test_rigid_gain_is_ratio_of_printed_coefficients(arm):
    assert arm.rigid_gain == pytest.approx(1.163e10 / 1.307e8, rel=1e-3)
    assert arm.rigid_gain == pytest.approx((IST_ARM.hub_radius + IST_ARM.link_length) / arm.rigid_inertia, rel=1e-12)


def test_tip_output_needs_hub_radius():
    """Ignoring r does not reproduce eq. (17) -- the model's r matters (docs/design-notes.md §1)."""
    num, den = FlexibleArm(IST_ARM.replace(hub_radius=0.0)).tf_coefficients()
    assert abs(num[-1] / 1.163e10 - 1) > 0.05 or abs(num[0] / 92.5 - 1) > 0.05


def test_clamped_frequencies_and_centrifugal_stiffening(arm):
    np.testing.assert_allclose(arm.clamped_frequencies(), [21.07, 207.6], rtol=1e-3)
    assert arm.clamped_frequencies(20.0)[0] == pytest.approx(24.93, rel=1e-3)


def test_paper_lqr_gain_stabilises_velocities_first():
    arm = FlexibleArm()
    assert STATE_NAMES[:3] == ("theta_dot", "eta1_dot", "eta2_dot")
    eig = np.linalg.eigvals(arm.A + arm.B @ PAPER_K30)
    assert np.all(eig.real < 0)
    expected = [-35.3, -55.2 + 40.8j, -55.2 - 40.8j, -59.4 + 222.6j, -59.4 - 222.6j, -415.7]
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(expected), rtol=2e-3)
    # the same gain read with positions first does not stabilise (docs/design-notes.md §1)
    perm = [3, 4, 5, 0, 1, 2]
    eig_wrong = np.linalg.eigvals(arm.A + arm.B @ PAPER_K30[:, perm])
    assert np.any(eig_wrong.real > 0)


def test_lqr_weights_reproduce_eq30():
    """Q = 1e5 Cy'Cy + 0.085 on theta_dot^2, R = 1 gives (30) within ~1% (u = +K x; docs/design-notes.md §1)."""
    arm = FlexibleArm()
    cy = arm.output_matrix("tip")[None, :]
    Q = 1e5 * cy.T @ cy
    Q[0, 0] += 0.085
    K, _, _ = control.lqr(arm.A, arm.B, Q, np.eye(1))
    np.testing.assert_allclose(-K, PAPER_K30, rtol=0.02)


@pytest.mark.parametrize("field,value", [
    ("hub_inertia", 0.0), ("hub_inertia", -1.0), ("link_length", 0.0), ("link_length", -0.5),
    ("rho_a", 0.0), ("ei", -0.2), ("ei", math.nan), ("rho_a", math.inf), ("hub_radius", -0.01),
    ("tip_mass", -1.0), ("ei", "0.2"), ("link_length", True),
])
def test_bad_parameters_raise_typed_error_naming_field(field, value):
    with pytest.raises(InvalidInputError, match=field) as info:
        IST_ARM.replace(**{field: value})
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_parameters_are_frozen_and_presets_known():
    with pytest.raises(AttributeError):
        IST_ARM.ei = 1.0  # type: ignore[misc]
    assert preset("ist") is IST_ARM
    with pytest.raises(InvalidInputError, match="preset"):
        preset("nope")
    with pytest.raises(InvalidInputError, match="bogus"):
        IST_ARM.scaled(bogus=1.1)
    assert IST_ARM.scaled(ei=1.05).ei == pytest.approx(1.05 * IST_ARM.ei)


def test_tip_mass_adds_inertia_and_lowers_frequencies():
    heavy = FlexibleArm(IST_ARM.replace(tip_mass=0.05))
    base = FlexibleArm()
    L, r = IST_ARM.link_length, IST_ARM.hub_radius
    assert heavy.rigid_inertia == pytest.approx(base.rigid_inertia + 0.05 * (r + L) ** 2, rel=1e-12)
    assert np.all(heavy.natural_frequencies() < base.natural_frequencies())


def test_statespace_has_named_signals(arm):
    sys = arm.statespace()
    assert sys.ninputs == 1 and sys.noutputs == 3 and sys.nstates == 6
    assert list(sys.output_labels) == ["tip", "theta", "eta1"]
    assert list(sys.state_labels) == list(STATE_NAMES)
    with pytest.raises(InvalidInputError, match="output"):
        arm.output_matrix("elbow")
