"""One call shape for every design family (flexopt.design): the same task through output planning,
direct torque and flatness gives the same kind of result, and every torque brings the plant to rest
at the target."""

import math

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.design import Design, DirectTorque, Flatness, MotionTask, OutputPlanning, design
from flexopt.errors import InvalidInputError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.limited import design_with_limits
from flexopt.limits import LIMIT_TOLERANCE, Limits, rigid_time_bound
from flexopt.modal import modal_model
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import residual

PLANT = FlexibleArm()  # the IST arm: its transfer function is eq. (17)
TF = TransferFunctionPlant.from_arm(PLANT)
YF = -0.35
TAU = 6.13883e-3  # the paper's exact case's peak torque
#: "at rest at the target": what a rest-to-rest design promises, judged at the limits' own tolerance
REST_TOL = LIMIT_TOLERANCE * abs(YF)


def _at_rest(d: Design):
    r = residual(d.torque, float(d.torque.t_stop), PLANT, YF)
    assert r.vibration <= REST_TOL and abs(r.offset) <= REST_TOL, (d.family, r)


def test_output_planning_is_stable_inversion():
    d = design(PLANT, MotionTask(yf=YF, tf=2.7), OutputPlanning(coefficients=16))
    ref = stable_inversion(TF, OutputPlan(tf=2.7, yf=YF, coefficients=16))
    assert d.family == "output_planning" and d.status.ok and d.limit_report == {} and d.bracket is None
    np.testing.assert_array_equal(d.detail.coefficients, ref.coefficients)
    t = np.linspace(0.0, 2.7, 1001, endpoint=False)
    # the signal evaluates the same closed form in another order: round-off of its terms' sum
    atol = 64 * np.finfo(float).eps * ref.torque_amplification * ref.peak_torque
    np.testing.assert_allclose(d.torque(t), ref.torque(t), rtol=0, atol=atol)
    assert d.peak_torque == ref.peak_torque
    _at_rest(d)


def test_limited_output_planning_reports_like_the_family():
    plan = OutputPlanning(coefficients=20, initial_conditions="rest", cancellation="finite")
    d = design(PLANT, MotionTask(yf=YF, tf=2.2, limits=Limits(torque=7.5e-3)), plan)
    ref = design_with_limits(TF, plan.plan(2.2, YF), Limits(torque=7.5e-3))
    assert d.limit_report == ref.limit_report
    assert set(d.limit_report["torque"]) == {"worst", "limit", "ratio", "at_s"}
    assert d.limit_report["torque"]["ratio"] <= 1.0 + LIMIT_TOLERANCE
    _at_rest(d)


@pytest.mark.parametrize("method", [OutputPlanning(coefficients=20, initial_conditions="rest", cancellation="finite"),
                                    DirectTorque(samples=60), Flatness()],
                         ids=["output_planning", "direct", "flatness"])
def test_minimum_time_same_task_every_family(method):
    task = MotionTask(yf=YF, limits=Limits(torque=TAU), objective="time")
    d = design(PLANT, task, method)
    bound = rigid_time_bound(modal_model(PLANT).rigid_gain, YF, TAU)
    assert d.status.ok
    assert d.tf >= bound * (1 - 1e-12)
    lo, hi = d.bracket
    assert lo <= hi == pytest.approx(d.tf, rel=1e-15)
    assert d.limit_report["torque"]["limit"] == TAU
    assert d.limit_report["torque"]["ratio"] <= 1.0 + LIMIT_TOLERANCE
    assert math.isfinite(d.solve_time_s) and d.solve_time_s > 0
    _at_rest(d)


@pytest.mark.parametrize("kwargs,field", [
    (dict(yf=0.0, tf=2.0), "task.yf"),
    (dict(yf=float("nan"), tf=2.0), "task.yf"),
    (dict(yf=YF), "task.tf"),
    (dict(yf=YF, tf=-1.0), "task.tf"),
    (dict(yf=YF, tf=2.0, objective="fast"), "task.objective"),
    (dict(yf=YF, objective="time"), "task.limits"),
    (dict(yf=YF, tf=2.0, limits={"torque": 1.0}), "task.limits"),
])
def test_bad_task_names_its_field(kwargs, field):
    with pytest.raises(InvalidInputError) as info:
        MotionTask(**kwargs)
    assert info.value.field == field


def test_flatness_refuses_what_it_cannot_design():
    with pytest.raises(InvalidInputError, match="Flatness designs only the minimum time") as info:
        design(PLANT, MotionTask(yf=YF, tf=2.7), Flatness())
    assert info.value.field == "method"
    with pytest.raises(InvalidInputError) as info:
        design(PLANT, MotionTask(yf=YF, tf=2.7), "polynomial")
    assert info.value.field == "method"
