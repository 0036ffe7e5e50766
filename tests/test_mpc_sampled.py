"""The MPC on an evaluation plant (flexopt.mpc.MPCSampled): the MPC at its sample time, the inner
law at the control rate; it converges to the continuous-law closed loop as the rate grows."""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.evaluate import Actuator, EvaluationPlant, Sensing, evaluation_arm, run_design
from flexopt.mpc import FastMPC, MPCSampled, MPCSpec, ReferenceMPC, design_mpc, run_mpc
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path
from flexopt.status import Status

YF = math.pi / 8
T = 0.45


@pytest.fixture(scope="module")
def setup():
    arm = FlexibleArm()
    ps = PathSpec(decaying_step_path(YF, 20.0), SmoothTiming(2.0, 10.0), duration=T)
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0), arm)
    plan0 = ReferenceMPC(d).plan_at_rest()
    fast = FastMPC(d)
    cont = run_mpc(d, T, "linear", fast=fast, initial_plan=plan0, y_final=YF)
    return arm, d, fast, plan0, cont


def test_converges_to_the_continuous_law_loop_at_first_order(setup):
    """The sampled inner law (zero-order hold at rate f, true state) differs from the continuous law
    by O(1/f): the hold delays it by half a period. So the difference to run_mpc (the continuous law,
    DOP853 rtol 1e-9: its own error far below these) must halve with each doubling of the rate — in
    the MPC's moves, the applied torque and the path end. A ratio outside [1.6, 2.5] means either a
    delay that is not a hold's (e.g. a sample late) or a clock that drifts."""
    arm, d, fast, plan0, cont = setup
    ctl = MPCSampled(d, fast, plan0, y_final=YF)
    acc_c = np.array([s.accel for s in cont.steps])
    err = []
    for rate in (1000.0, 2000.0, 4000.0):
        ev = run_design(ctl, EvaluationPlant(arm=arm, sensing=Sensing(rate_hz=rate), model="linear"), T,
                        planning_arm=arm)
        # one MPC step per 10 ms, at t = 0 .. T inclusive (the runner measures and commands at the last
        # sample too; that step is never applied)
        assert ev.status == Status.OPTIMAL and ev.metrics["mpc_steps"] == 46
        acc = np.array([s.accel for s in ctl.steps])[:acc_c.size]
        tau_c = np.interp(ev.t, cont.t, cont.tau)
        err.append((np.max(np.abs(acc - acc_c)), np.max(np.abs(ev.tau - tau_c)),
                    abs(ev.metrics["path_end_time_s"] - cont.path_end_time)))
    err = np.array(err)
    assert np.all(err > 0)
    ratios = err[:-1] / err[1:]
    assert np.all((ratios > 1.6) & (ratios < 2.5)), ratios


def test_reports_the_mpc_figures_and_refuses_a_rate_that_does_not_divide(setup):
    arm, d, fast, plan0, _ = setup
    ctl = MPCSampled(d, fast, plan0, y_final=YF)
    p = arm.params
    assert ctl.yf == pytest.approx((p.hub_radius + p.link_length) * YF, rel=1e-15)  # tip angle -> tip position
    plant = EvaluationPlant(arm=arm, sensing=Sensing(rate_hz=1250.0), model="linear")
    with pytest.raises(InvalidInputError) as e:
        run_design(ctl, plant, 0.1, planning_arm=arm)
    assert e.value.field == "mpc.sample_time"
    with pytest.raises(InvalidInputError) as e:
        run_design(object(), EvaluationPlant(arm=arm), 0.1)
    assert "MPCDesign" in str(e.value)


def test_an_mpc_design_runs_as_its_sampled_form(setup):
    """run_design(MPCDesign, plant) is run_design(MPCSampled(design), plant): same moves, same tip
    (its own FastMPC from a zero plan on both sides, so the two runs are the same computation)."""
    arm, d, _, _, _ = setup
    plant = EvaluationPlant(arm=arm, model="linear")
    a = run_design(d, plant, 0.1, planning_arm=arm)
    b = run_design(MPCSampled(d), plant, 0.1, planning_arm=arm)
    assert a.metrics["mpc_steps"] == b.metrics["mpc_steps"] == 11
    np.testing.assert_array_equal(a.y, b.y)


def test_kalman_loop_on_the_residual_mode_arm_completes_and_says_how_far_the_limit_holds(setup):
    """On the evaluation arm (4 appended modes, 1 % damping) with a Kalman observer, a 200 Hz
    amplifier and the 0.2 N m saturation, every MPC step still solves; the command the inner law
    asks for is not held under the limit (the MPC keeps it in its prediction only): the run reports
    the command's peak, the applied torque stays at the saturation."""
    arm, d, fast, plan0, _ = setup
    ctl = MPCSampled(d, fast, plan0, y_final=YF)
    plant = EvaluationPlant(arm=evaluation_arm(arm), actuator=Actuator(torque_limit=0.2, bandwidth_hz=200.0),
                            sensing=Sensing(observer="kalman"), model="nonlinear")
    ev = run_design(ctl, plant, T, planning_arm=arm)
    m = ev.metrics
    assert ev.status == Status.OPTIMAL and m["mpc_step_statuses"] == {"optimal": 46}
    assert m["peak_torque"] <= 0.2 * (1 + 1e-12) and m["peak_command"] > m["peak_torque"]
    assert m["path_end_time_s"] is not None and m["torque_limit_in_mpc"] == d.spec.torque_bound == pytest.approx(0.2 * (1 - 0.02), rel=1e-15)
    assert np.all(np.isfinite(ev.y))
