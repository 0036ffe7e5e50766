"""The compiled closed loop (flexopt.simcore) against today's solve_ivp route as the oracle.

Bound on the tip difference: each route controls its local error per step to ``rtol |x| + atol``
(CVODES to a hundredth of that, so that its global error is within the multiple DOP853's is:
flexopt.cvodes, *Method and tolerances*); over a stable closed loop the global error of a
tolerance-controlled integrator stays within a small multiple of that (taken as 100, the usual
1-100x of global over local tolerance), and the two routes' errors add: ``2 * 100 * (rtol * max|tip| + atol)``. Tracking (rtol 1e-10, atol 1e-13,
|tip| <= 0.35 m): 7e-9 m; path following (rtol 1e-9, atol 1e-12): 7e-8 m. The compiled route's
joint reference is the planning model's response itself, the scipy route's its cubic Hermite
interpolant at 1 ms (error h^4/384 max|theta''''|, ~1e-15 rad here), far below both.
The bound sees a wrong law: kp off by 1% moves the tracking tip by ~6e-7 m, the reference planned
on a 1% softer arm by ~1e-5 m (perturbed arm, nonlinear).
"""

import dataclasses

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.pathfollow import (PathSpec, SmoothTiming, decaying_step_path, design_path_controller,
                                simulate_path_following)
from flexopt.plant import TransferFunctionPlant
from flexopt.simulate import JointPD, joint_reference, simulate
from flexopt import simcore
from flexopt.studies import montecarlo as mc

GLOBAL_OVER_LOCAL = 100.0


def bound(rtol, atol, scale):
    return 2 * GLOBAL_OVER_LOCAL * (rtol * scale + atol)


@pytest.fixture(scope="module")
def designs():
    # short runs: tracking still crosses the plan's tf = 2.7 s (the breakpoint)
    return mc.design_controllers(mc.StudyConfig(controllers=("tracking", "path"), tracking_duration=3.0,
                                                path_duration=1.5, window=0.5))


ARMS = {"nominal": (1.0, 1.0, 1.0), "perturbed": (0.92, 1.07, 1.05)}


def test_feedforward_expression_matches_the_plan(designs):
    import casadi as ca

    f = designs.plan.torque_function()
    t = ca.SX.sym("t")
    fn = ca.Function("ff", [t], [simcore.casadi_torque(f, t)])
    ts = np.r_[np.linspace(0.0, 4.0, 801), f.tf, np.nextafter(f.tf, 0.0)]
    got = np.array([float(fn(v)) for v in ts])
    want = np.array([f.scalar(v) for v in ts])
    # the same arithmetic in another evaluation order: round-off of a sum of ~20 terms of |tau| size
    assert np.max(np.abs(got - want)) <= 1e-13 * np.max(np.abs(want))


@pytest.mark.parametrize("arm_name", list(ARMS))
@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_tracking_matches_scipy(designs, arm_name, model):
    arm = mc._arm(ARMS[arm_name])
    d = designs
    tol = mc.TRACKING_TOLERANCES
    ref = d.joint_reference
    a = simulate(arm, ref.t, d.plan.torque_function().scalar, JointPD(4.0, 0.33, ref), model=model,
                 breakpoints=[d.plan.tf], **tol)
    b = simcore.simulate_tracking(arm, d.plan, ref.t, kp=4.0, kv=0.33, model=model, **tol)
    assert b.backend == simcore.BACKEND and a.backend.startswith("scipy")
    assert b.status == a.status and b.model == model
    np.testing.assert_array_equal(b.t, a.t)
    assert np.max(np.abs(b.tip - a.tip)) <= bound(tol["rtol"], tol["atol"], np.max(np.abs(a.tip)))
    assert np.max(np.abs(b.theta - a.theta)) <= bound(tol["rtol"], tol["atol"], np.max(np.abs(a.theta)))


def test_tracking_matches_scipy_on_a_larger_arm(designs):
    arm = FlexibleArm(elements=2)
    d, tol = designs, mc.TRACKING_TOLERANCES
    ref = d.joint_reference
    a = simulate(arm, ref.t, d.plan.torque_function().scalar, JointPD(4.0, 0.33, ref), model="nonlinear",
                 breakpoints=[d.plan.tf], **tol)
    b = simcore.simulate_tracking(arm, d.plan, ref.t, model="nonlinear", **tol)
    assert b.x.shape == (arm.n_x, ref.t.size)
    assert np.max(np.abs(b.tip - a.tip)) <= bound(tol["rtol"], tol["atol"], np.max(np.abs(a.tip)))


@pytest.mark.parametrize("arm_name", list(ARMS))
@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_path_following_matches_scipy(designs, arm_name, model):
    arm = mc._arm(ARMS[arm_name])
    d = designs
    a = simulate_path_following(d.path_spec, arm, model, controller=d.path_controller)
    b = simcore.simulate_path_following(d.path_spec, arm, model, controller=d.path_controller)
    assert b.backend == simcore.BACKEND and b.status == a.status
    np.testing.assert_array_equal(b.t, a.t)
    rtol, atol = 1e-9, 1e-12  # both routes' defaults
    assert np.max(np.abs(b.tip - a.tip)) <= bound(rtol, atol, np.max(np.abs(a.tip)))
    assert np.max(np.abs(b.gamma - a.gamma)) <= bound(rtol, atol, np.max(np.abs(a.gamma)))
    assert b.assess(d.config.yf)["status"] == a.assess(d.config.yf)["status"]


def test_path_following_speed_assigned_law_on_a_larger_arm():
    from flexopt.pathfollow import PathSpec, SpeedAssigned, decaying_step_path

    arm = FlexibleArm(elements=2)
    spec = PathSpec(exosystem=decaying_step_path(-0.35, 20.0), timing=SpeedAssigned(speed=0.2), lqr="eq30",
                    duration=1.0, output="tip")
    ctrl = design_path_controller(spec, arm)
    a = simulate_path_following(spec, arm, "nonlinear", controller=ctrl)
    b = simcore.simulate_path_following(spec, arm, "nonlinear", controller=ctrl)
    assert np.max(np.abs(b.tip - a.tip)) <= bound(1e-9, 1e-12, np.max(np.abs(a.tip)))
    # every state, the lightly damped high mode's velocities too (flexopt.cvodes, *Method and tolerances*:
    # CVODES' BDF at the requested tolerance was 3 times over this on eta2_dot)
    bx = bound(1e-9, 1e-12, np.max(np.abs(a.x), axis=1))
    assert np.all(np.abs(b.x - a.x) <= bx[:, None]), np.max(np.abs(b.x - a.x), axis=1) / bx


@pytest.fixture(scope="module")
def violent_plan():
    # 20 m in 0.3 s: the nonlinear arm's deflection runs past its domain (~0.38 m) within 50 ms
    return stable_inversion(TransferFunctionPlant.from_arm(FlexibleArm()),
                            OutputPlan(tf=0.3, yf=-20.0, cancellation="finite", initial_conditions="rest"))


def test_leaving_the_domain_raises(violent_plan):
    arm, t = FlexibleArm(), np.linspace(0.0, 1.0, 1001)
    ref, _ = joint_reference(violent_plan, arm, t)
    with pytest.raises(SimulationDivergedError) as oracle:
        simulate(arm, t, violent_plan.torque_function().scalar, JointPD(4.0, 0.33, ref), model="nonlinear",
                 breakpoints=[violent_plan.tf], rtol=1e-10, atol=1e-13)
    with pytest.raises(SimulationDivergedError) as compiled:
        simcore.simulate_tracking(arm, violent_plan, t, model="nonlinear", fallback=False)
    e, o = compiled.value, oracle.value
    assert e.backend == simcore.BACKEND and e.backend_status == "left_domain"
    # seen on the output grid: the first output time at or after the event (1 ms grid)
    assert o.t <= e.t <= o.t + 1e-3 + 1e-12
    with pytest.raises(SimulationDivergedError) as fallback:  # the scipy route's exact event
        simcore.simulate_tracking(arm, violent_plan, t, model="nonlinear")
    assert fallback.value.t == o.t and fallback.value.backend == o.backend


def test_counts_evaluations_and_refuses_a_plan_without_a_closed_form(designs):
    from flexopt.errors import InvalidInputError

    arm = FlexibleArm()
    b = simcore.simulate_tracking(arm, designs.plan, np.linspace(0.0, 0.5, 501), model="linear")
    assert b.nfev > 0 and b.wall_time_s > 0

    class NoClosedForm:
        tf = 2.7

        def torque_function(self):
            return lambda t: 0.0

    with pytest.raises(InvalidInputError) as err:
        simcore.simulate_tracking(arm, NoClosedForm(), 1.0)
    assert err.value.field == "plan"


def test_path_following_leaving_the_domain_raises():
    from flexopt.pathfollow import PathSpec, SpeedAssigned, decaying_step_path
    from flexopt.pathfollow.simulation import sample_times

    arm = FlexibleArm()
    # an 8 m step at once: the deflection leaves the nonlinear model's domain within ~6 ms
    spec = PathSpec(exosystem=decaying_step_path(-8.0, 20.0), timing=SpeedAssigned(speed=0.5), lqr="eq30",
                    duration=0.5, output="tip")
    ctrl = design_path_controller(spec, arm)
    with pytest.raises(SimulationDivergedError) as oracle:
        simulate_path_following(spec, arm, "nonlinear", controller=ctrl)
    with pytest.raises(SimulationDivergedError) as compiled:
        simcore.simulate_path_following(spec, arm, "nonlinear", controller=ctrl, fallback=False)
    e, o = compiled.value, oracle.value
    assert e.backend == simcore.BACKEND and e.backend_status == o.backend_status == "left_domain"
    t = sample_times(spec.duration, spec.sample_rate)
    # the first output time after the event (the two integrators locate the crossing to their tolerances)
    assert o.t - 1e-6 <= e.t <= t[t > o.t][0] + 1e-12
    with pytest.raises(SimulationDivergedError) as fallback:
        simcore.simulate_path_following(spec, arm, "nonlinear", controller=ctrl)
    assert fallback.value.t == o.t and fallback.value.backend == o.backend


def test_compiled_path_following_runs_the_controllers_own_timing_law():
    """As on the scipy route, the law's exosystem and timing law are the controller's: a spec that
    differs only in its timing law (speed, gain) changes neither route's run."""
    arm = FlexibleArm()
    spec = PathSpec(exosystem=decaying_step_path(-0.35, 20.0), timing=SmoothTiming(speed=0.2, k=10.0), lqr="eq30",
                    duration=1.0, output="tip")
    ctrl = design_path_controller(spec, arm)
    other = dataclasses.replace(spec, timing=SmoothTiming(speed=0.3, k=5.0))
    a = simcore.simulate_path_following(other, arm, "linear", controller=ctrl)
    b = simcore.simulate_path_following(spec, arm, "linear", controller=ctrl)
    np.testing.assert_array_equal(a.x, b.x)


def test_a_plan_without_a_torque_function_is_refused_naming_the_field():
    with pytest.raises(InvalidInputError, match="plan"):
        simcore.simulate_tracking(FlexibleArm(), object(), np.linspace(0.0, 1.0, 11))
