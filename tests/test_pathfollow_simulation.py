"""Path following simulated through the plant: both timing laws, both models, model mismatch.

References: docs/design-notes.md §1 (torque step, peak torques and errors with the printed gain (30));
closed forms of the timing laws; the law recomputed from direct solves of (27).
"""

import dataclasses
import math

import numpy as np
import pytest

from flexopt import FlexibleArm, InvalidInputError
from flexopt.arm import IST_ARM
from flexopt.pathfollow import (
    PathSpec,
    SingularRegulatorError,
    SmoothTiming,
    SpeedAssigned,
    decaying_step_path,
    design_path_controller,
    simulate_path_following,
    solve_regulator,
)
from flexopt.simulate import FeedbackLaw

YF, WD = math.pi / 8, 20.0
FINAL_TOL = 1e-3 * YF  # the required bound on the final tracking error


def _spec(law, **kw):
    return PathSpec(decaying_step_path(YF, WD), law, **kw)


LAWS = {"speed_assigned": SpeedAssigned(2.0), "smooth": SmoothTiming(2.0, 10.0)}


@pytest.fixture(scope="module")
def runs(arm):
    """The paper's §5.2 case (5 s from rest, LQR preset gain), both laws on both models."""
    out = {}
    for name, law in LAWS.items():
        spec = _spec(law)
        ctrl = design_path_controller(spec, arm)
        for model in ("linear", "nonlinear"):
            out[name, model] = simulate_path_following(spec, arm, model, controller=ctrl)
    return out


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("law", list(LAWS))
def test_error_and_deformation_converge(runs, law, model):
    r = runs[law, model]
    assert r.t[-1] == 5.0 and r.x.shape == (6, r.t.size)
    assert r.final_tracking_error <= FINAL_TOL
    assert r.final_tracking_error <= 1e-10  # exponential convergence: far below the required bound
    assert r.final_deformation <= 1e-10 and r.residual_vibration <= 1e-9
    assert r.max_tracking_error > 1e-3  # there was a transient to remove
    np.testing.assert_allclose(r.error, r.y - r.y_d, atol=0)
    assert abs(r.theta[-1] - YF) <= 1e-9  # at rest at the end of the path
    assert np.max(np.abs(np.diff(r.t))) <= 1 / 2000 + 1e-12  # >= 2 kHz samples


@pytest.mark.parametrize("law", list(LAWS))
def test_timing_law_states_follow_their_closed_forms(runs, law):
    r = runs[law, "linear"]
    v = LAWS[law].speed
    if law == "speed_assigned":
        np.testing.assert_allclose(r.gamma_dot, v, rtol=0, atol=0)
        np.testing.assert_allclose(r.gamma, v * r.t, rtol=1e-9, atol=1e-12)
    else:
        k = LAWS[law].k
        np.testing.assert_allclose(r.gamma_dot, v * (1 - np.exp(-k * r.t)), rtol=0, atol=1e-8)
        np.testing.assert_allclose(r.gamma, v * (r.t - (1 - np.exp(-k * r.t)) / k), rtol=0, atol=1e-8)


@pytest.mark.parametrize("law", list(LAWS))
def test_applied_torque_is_the_law_from_direct_solves(runs, law):
    """tau = K x + L(gamma_dot) omega(gamma), with L from a direct solve of (27) at the sample's speed."""
    r = runs[law, "nonlinear"]
    ctrl = r.controller
    exo = r.spec.exosystem
    for i in np.linspace(0, r.t.size - 1, 25).astype(int):
        L = solve_regulator(ctrl.plant, exo, r.gamma_dot[i]).feedforward_gain(ctrl.K)
        tau = float(ctrl.K[0] @ r.x[:, i] + L[0] @ exo.omega(r.gamma[i]))
        assert r.tau[i] == pytest.approx(tau, rel=1e-7, abs=1e-9 * r.peak_torque)


def test_speed_assigned_torque_step_and_initial_error(runs):
    """From rest, x(0) - Pi omega(0) = -Pi omega(0) and tau(0) = L(v_d) omega(0) (eq. (26))."""
    r = runs["speed_assigned", "linear"]
    ctrl = r.controller
    omega0 = r.spec.exosystem.omega0
    assert r.tau[0] == pytest.approx(float(ctrl.L[0] @ omega0), rel=1e-12)
    assert r.peak_torque == pytest.approx(abs(r.tau[0]), rel=1e-12)  # the step is the peak
    assert abs(r.tau[np.searchsorted(r.t, 0.05)]) < 0.2 * abs(r.tau[0])  # decays within a few ms
    smooth = runs["smooth", "linear"]
    assert abs(smooth.tau[0]) <= 1e-9 and smooth.peak_torque < 0.02 * r.peak_torque


# the anchors of docs/design-notes.md §1
@pytest.mark.parametrize("law,torque,tol,max_err", [
    (SpeedAssigned(1.0), 19.5, 0.01 * 19.5, 0.09),  # step 19.5 N m, max tip-angle error 0.09 rad
    (SpeedAssigned(2.0), 27.0, 0.02 * 27.0, None),  # "27 N m" (two digits)
    (SmoothTiming(1.0, 10.0), 0.12, 0.005, None),   # two printed digits: half a unit of the last
    (SmoothTiming(2.0, 10.0), 0.30, 0.005, None),
    (SmoothTiming(2.0, 20.0), 0.59, 0.005, None),
])
def test_facts_anchors_with_printed_gain(arm, law, torque, tol, max_err):
    r = simulate_path_following(_spec(law, gain="eq30", duration=0.6), arm, "linear")
    assert abs(r.peak_torque - torque) <= tol, r.peak_torque
    if max_err is not None:
        assert r.max_tracking_error == pytest.approx(max_err, rel=0.02)
    if law.kind == "smooth":
        assert 0.02 <= r.max_tracking_error <= 0.08  # 0.02-0.08 rad (docs/design-notes.md §1)
        assert 0.0 < r.metrics()["peak_torque_time"] < 0.2  # the peak comes during the acceleration


@pytest.mark.parametrize("factors", [dict(ei=1.1), dict(ei=0.9), dict(rho_a=1.1), dict(rho_a=0.9)])
def test_model_mismatch_nonlinear(arm, factors):
    """Controller designed on the nominal arm, simulated on a mismatched nonlinear arm (EI, rho*A +-10 %)."""
    spec = _spec(SmoothTiming(2.0, 10.0), duration=3.0)
    ctrl = design_path_controller(spec, arm)
    plant = FlexibleArm(IST_ARM.scaled(**factors))
    r = simulate_path_following(spec, plant, "nonlinear", controller=ctrl)
    assert r.final_tracking_error <= FINAL_TOL and r.final_tracking_error <= 1e-8
    assert r.residual_vibration <= 1e-8


def test_law_is_a_feedback_law(arm):
    ctrl = design_path_controller(_spec(SmoothTiming(1.0, 5.0)), arm)
    law = ctrl.law()
    assert isinstance(law, FeedbackLaw) and law.n_states == 2
    np.testing.assert_array_equal(law.z0, [0.0, 0.0])
    np.testing.assert_allclose(law.dz(0.0, np.zeros(6), np.array([0.1, 0.4])), [0.4, 5.0 * 0.6])
    assert ctrl.schedule.interval == (0.0, 1.0) and ctrl.schedule.accuracy <= 1e-9


def test_speed_beyond_singular_cannot_be_reached_from_rest(arm):
    for law in (SmoothTiming(3.0, 10.0), SpeedAssigned(3.0)):
        with pytest.raises(SingularRegulatorError, match="cannot be reached continuously from rest") as info:
            design_path_controller(_spec(law), arm)
        assert info.value.field == "speed" and "2.48862" in str(info.value)
    with pytest.raises(SingularRegulatorError, match="singular"):
        design_path_controller(_spec(SpeedAssigned(2.4886229340962673)), arm)
    # the speed-assigned law may jump past it on request (gamma_dot never passes v*)
    spec = _spec(SpeedAssigned(3.0), allow_beyond_singular=True, duration=1.0)
    r = simulate_path_following(spec, arm, "linear")
    assert r.final_tracking_error <= FINAL_TOL
    with pytest.raises(InvalidInputError, match="allow_beyond_singular"):
        _spec(SmoothTiming(3.0, 10.0), allow_beyond_singular=True)


@pytest.mark.parametrize("kwargs,field", [
    (dict(duration=-1.0), "duration"), (dict(sample_rate=500.0), "sample_rate"), (dict(gain="pd"), "gain"),
    (dict(output="eta2"), "output"), (dict(lqr="matlab"), "lqr"),
])
def test_bad_specs(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        _spec(SpeedAssigned(1.0), **kwargs)
    with pytest.raises(InvalidInputError, match="speed"):
        SpeedAssigned(-1.0)
    with pytest.raises(InvalidInputError, match="timing.k"):
        SmoothTiming(1.0, 0.0)


def test_unknown_model_refused(arm):
    with pytest.raises(InvalidInputError, match="model"):
        simulate_path_following(_spec(SpeedAssigned(1.0)), arm, "quadratic")


def test_dataclass_specs_are_frozen():
    spec = _spec(SpeedAssigned(1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.duration = 3.0
