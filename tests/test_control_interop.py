"""python-control interoperability, both ways.

Plants in: a ``control.TransferFunction`` or SISO ``control.StateSpace`` wherever a SISO
transfer-function plant is accepted, converted once (``flexopt.plant.as_plant``). A ``ct.tf`` of the
same coefficients is the same plant, so every design is the same computation on the same floats:
exactly equal. A ``ct.ss`` realisation goes through an eigenvalue and a zero solver, so its
coefficients carry their rounding: the plans are compared to the first-order perturbation bound of
a linear solve, ``relative change <= cond(conditions) * relative data error``, the data error being
measured against the state space itself (``C (sI - A)^-1 B``), not against either conversion.

Results out: ``to_control()`` gives a ``control.TimeResponseData`` whose arrays are the result's
own, that python-control's analysis (``step_info``) and plotting accept.
"""

import math

import control as ct
import matplotlib
import numpy as np
import pytest

from flexopt import FlexibleArm, InvalidInputError
from flexopt.baselines.flatness import tip_system
from flexopt.design import MotionTask, OutputPlanning, design
from flexopt.direct import DirectSpec, direct_design
from flexopt.evaluate import EvaluationPlant, OpenLoop, Sensing, evaluate
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.limits import Limits
from flexopt.modal import modal_model
from flexopt.plant import ORIGIN_TOL, TransferFunctionPlant, as_plant
from flexopt.robustness import residual
from flexopt.simulate import simulate

matplotlib.use("Agg")

EPS = np.finfo(float).eps
PLAN = OutputPlan(tf=2.7, yf=-0.35)  # the paper's exact case
ARMS = {"undamped": dict(), "damped": dict(damping_ratio=0.01), "two_elements": dict(elements=2)}


def _ss_error(plant: TransferFunctionPlant, arm: FlexibleArm) -> float:
    """Largest relative error of ``plant`` against the arm's tip state space, across its poles and zeros."""
    w_all = np.abs(np.concatenate([arm.poles(), arm.zeros("tip")]))
    s = 1j * np.geomspace(0.3 * w_all[w_all > 0].min(), 3.0 * w_all.max(), 40)
    c = arm.output_matrix("tip")
    ref = np.array([c @ np.linalg.solve(si * np.eye(arm.n_x) - arm.A, arm.B[:, 0]) for si in s])
    return float(np.max(np.abs(plant.N(s) / plant.D(s) - ref) / np.abs(ref)))


def _torque_gap(a, b, t_end):
    t = np.linspace(0.0, t_end, 4001)
    ta, tb = a.torque(t), b.torque(t)
    return float(np.max(np.abs(ta - tb)) / np.max(np.abs(ta)))


# ----------------------------------------------------------------- plants in
def test_tf_is_the_same_plant():
    arm = FlexibleArm()
    num, den = arm.tf_coefficients("tip")
    own = TransferFunctionPlant(num, den)
    for sys in (ct.tf(num, den), arm.transfer_function("tip"), ct.tf(2.0 * num, 2.0 * den)):
        p = as_plant(sys)
        np.testing.assert_array_equal(p.num, own.num)  # 2.0 * c / 2.0 == c exactly (powers of two)
        np.testing.assert_array_equal(p.den, own.den)
    assert as_plant(own) is own and as_plant(arm) is arm  # everything else passes through unchanged


def test_stable_inversion_tf_gives_the_same_plan():
    arm = FlexibleArm()
    ref = stable_inversion(TransferFunctionPlant.from_arm(arm), PLAN)
    got = stable_inversion(arm.transfer_function("tip"), PLAN)
    np.testing.assert_array_equal(got.coefficients, ref.coefficients)  # same floats in, same solve
    assert got.peak_torque == ref.peak_torque


@pytest.mark.parametrize("kind", list(ARMS))
def test_stable_inversion_ss_tip_output_gives_the_same_plan(kind):
    arm = FlexibleArm(**ARMS[kind])
    own = TransferFunctionPlant.from_arm(arm)
    conv = as_plant(ct.ss(arm.statespace())[0, 0])  # the tip row of the 3-output state space
    assert conv.n == own.n and conv.m == own.m
    np.testing.assert_allclose(conv.zeros, own.zeros, rtol=1e-9)  # both from generalised eigenproblems
    ref = stable_inversion(own, PLAN)
    got = stable_inversion(conv, PLAN)
    # data error of both plants against the state space, at least one rounding
    delta = max(_ss_error(conv, arm) + arm.tf_accuracy("tip"), EPS)
    bound = 10.0 * ref.condition_number * delta  # first-order bound; x10 for the torque's own evaluation
    gap = _torque_gap(ref, got, PLAN.tf)
    assert gap <= bound, (gap, bound)
    # the bound says something: 1e-7 for one element; two elements' conditions (cond ~5e9) loosen it to ~6 %,
    # still far below a wrong pole or zero (an O(1) change of the torque)
    assert bound < 0.1


def test_ss_rigid_double_pole_is_put_at_the_origin():
    """A similarity transform moves the double pole at 0 off the origin by ~sqrt(eps ||A||)."""
    arm = FlexibleArm()
    rng = np.random.default_rng(7)
    T = np.linalg.qr(rng.standard_normal((arm.n_x, arm.n_x)))[0] @ np.diag(rng.uniform(0.5, 2.0, arm.n_x))
    Ti = np.linalg.inv(T)
    sys = ct.ss(Ti @ arm.A @ T, Ti @ arm.B, arm.C[:1] @ T, arm.D[:1])
    p = np.linalg.eigvals(sys.A)
    assert 0 < np.sort(np.abs(p))[0] <= ORIGIN_TOL * np.abs(p).max()  # the eigen solver leaves it off 0
    conv = as_plant(sys)
    assert conv.den[-1] == 0.0 and conv.den[-2] == 0.0  # a rigid body again: rest-to-rest plans exist
    own = TransferFunctionPlant.from_arm(arm)
    ref, got = stable_inversion(own, PLAN), stable_inversion(conv, PLAN)
    delta = max(_ss_error(conv, arm) + arm.tf_accuracy("tip"), EPS)
    assert _torque_gap(ref, got, PLAN.tf) <= 10.0 * ref.condition_number * delta


def test_limited_and_minimum_time_designs_take_a_tf():
    arm = FlexibleArm()
    own = TransferFunctionPlant.from_arm(arm)
    sys = arm.transfer_function("tip")
    plan, lim = OutputPlan(tf=3.0, yf=-0.35, cancellation="laplace"), Limits(torque=0.02)
    a = design_with_limits(own, plan, lim, "peak", n_points=120)
    b = design_with_limits(sys, plan, lim, "peak", n_points=120)
    np.testing.assert_array_equal(b.result.coefficients, a.result.coefficients)  # same program, same floats
    lim_t = Limits(torque=6.1388e-3)
    a = minimum_time(own, OutputPlan(tf=1.0, yf=-0.35), lim_t, n_points=120, rel_tol=1e-2)
    b = minimum_time(sys, OutputPlan(tf=1.0, yf=-0.35), lim_t, n_points=120, rel_tol=1e-2)
    assert b.result.tf == a.result.tf
    np.testing.assert_array_equal(b.result.coefficients, a.result.coefficients)


def test_design_api_takes_a_tf():
    arm = FlexibleArm()
    task = MotionTask(yf=-0.35, tf=2.7)
    a = design(TransferFunctionPlant.from_arm(arm), task, OutputPlanning())
    b = design(arm.transfer_function("tip"), task, OutputPlanning())
    t = np.linspace(0.0, 2.7, 501)
    np.testing.assert_array_equal(b.torque(t), a.torque(t))


def test_direct_design_takes_tf_and_ss():
    arm = FlexibleArm()
    spec = DirectSpec(yf=-0.35, samples=40, tf=2.0)
    ref = direct_design(TransferFunctionPlant.from_arm(arm), spec)
    tf_run = direct_design(arm.transfer_function("tip"), spec)
    np.testing.assert_array_equal(tf_run.values, ref.values)
    ss_run = direct_design(ct.ss(arm.statespace())[0, 0], spec)
    # both solves stop at the solver's relative tolerance (Clarabel's default 1e-8; x10 here); the
    # conversion's own data error is far below it
    conv = as_plant(ct.ss(arm.statespace())[0, 0])
    assert _ss_error(conv, arm) + arm.tf_accuracy("tip") < 1e-10
    assert np.max(np.abs(ss_run.values - ref.values)) <= 1e-7 * np.max(np.abs(ref.values))


def test_residual_vibration_check_takes_ss():
    arm = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm), PLAN)
    a = residual(plan, PLAN.tf, TransferFunctionPlant.from_arm(arm), yf=PLAN.yf)
    b = residual(plan, PLAN.tf, ct.ss(arm.statespace())[0, 0], yf=PLAN.yf)
    c = residual(plan, PLAN.tf, arm.transfer_function("tip"), yf=PLAN.yf)
    assert c == a
    # the same motion on two realisations of one plant: its size (~0.35 m) times the data error, at least
    # the modal simulation's own rounding (~1e3 eps of the 0.35 m scale)
    conv = as_plant(ct.ss(arm.statespace())[0, 0])
    tol = 0.35 * (1e3 * EPS + 1e3 * (_ss_error(conv, arm) + arm.tf_accuracy("tip")))
    assert abs(b.vibration - a.vibration) <= tol and abs(b.offset - a.offset) <= tol
    own_gain = modal_model(TransferFunctionPlant.from_arm(arm)).rigid_gain
    assert modal_model(arm.transfer_function("tip")).rigid_gain == own_gain


def test_flatness_tip_system_takes_a_tf():
    arm = FlexibleArm()
    A1, B1, C1 = tip_system(TransferFunctionPlant.from_arm(arm))
    A2, B2, C2 = tip_system(arm.transfer_function("tip"))
    np.testing.assert_array_equal(A1, A2)
    np.testing.assert_array_equal(C1, C2)


def test_mimo_and_discrete_systems_are_refused():
    arm = FlexibleArm()
    mimo = arm.statespace()  # 3 outputs
    with pytest.raises(InvalidInputError, match=r"^plant: .*1 inputs and 3 outputs is not SISO.*sys\[i, j\]"):
        stable_inversion(mimo, PLAN)
    with pytest.raises(InvalidInputError, match=r"^plant: .*not SISO"):
        direct_design(mimo, DirectSpec(yf=-0.35, samples=40, tf=2.0))
    with pytest.raises(InvalidInputError, match=r"^model: .*not SISO"):
        residual(np.zeros(4), 1.0, mimo)
    disc = ct.sample_system(arm.transfer_function("tip"), 1e-3)
    with pytest.raises(InvalidInputError, match=r"^plant: a discrete-time system \(dt = 0.001\).*continuous"):
        stable_inversion(disc, PLAN)
    with pytest.raises(InvalidInputError, match=r"^plant\.num: N\(0\) = 0"):  # the plant's own checks still apply
        stable_inversion(ct.tf([1.0, 0.0], [1.0, 2.0, 1.0]), PLAN)
    # a non-minimal realisation: an uncontrollable mode at -3 is a pole and an invariant zero
    tip = arm.statespace()[0, 0]
    A2 = np.block([[tip.A, np.zeros((arm.n_x, 1))], [np.zeros((1, arm.n_x)), -3.0 * np.ones((1, 1))]])
    extra = ct.ss(A2, np.vstack([tip.B, [[0.0]]]), np.hstack([tip.C, [[1.0]]]), tip.D)
    with pytest.raises(InvalidInputError, match=r"^plant\.num: N and D share the root -3"):
        stable_inversion(extra, PLAN)
    with pytest.raises(InvalidInputError, match=r"^plant: must be a control.TransferFunction"):
        TransferFunctionPlant.from_control(object())


def test_path_following_and_mpc_keep_taking_the_arm():
    from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, simulate_path_following

    spec = PathSpec(decaying_step_path(math.pi / 8, 20.0), SmoothTiming(2.0, 10.0), duration=0.1)
    with pytest.raises(InvalidInputError, match=r"^arm: must be a FlexibleArm"):
        simulate_path_following(spec, FlexibleArm().transfer_function("tip"), "linear")


# ----------------------------------------------------------------- results out
def _check_response(data, t, outputs: dict, states: dict, inputs: dict):
    np.testing.assert_array_equal(data.time, t)
    assert list(data.output_labels) == list(outputs)
    assert list(data.state_labels) == list(states)
    assert list(data.input_labels) == list(inputs)
    np.testing.assert_array_equal(data.outputs, np.vstack(list(outputs.values())))
    np.testing.assert_array_equal(data.states, np.vstack(list(states.values())))
    np.testing.assert_array_equal(data.inputs, np.vstack(list(inputs.values())))
    assert data.outputs.shape == (len(outputs), t.size)  # time along the last axis


def _plots(data):
    import matplotlib.pyplot as plt

    cplt = data.plot()
    n_axes = sum(1 for ax in np.ravel(cplt.axes) if ax.lines)
    plt.close("all")
    return n_axes


def test_simulation_result_to_control():
    arm = FlexibleArm()
    period = 0.2  # one sine period of torque: accelerate, then brake; the tip moves and rings

    def torque(t):
        return 0.05 * math.sin(2.0 * math.pi * t / period) if t < period else 0.0

    res = simulate(arm, np.linspace(0.0, 0.6, 601), torque, breakpoints=(period,))
    data = res.to_control()
    _check_response(data, res.t, {"tip": res.tip, "theta": res.theta, "eta1": res.eta1},
                    dict(zip(arm.state_names, res.x)), {"tau": res.tau})
    assert data.success
    # python-control's own analysis on the tip, read off the same samples
    info = ct.step_info(data.outputs[0], data.time)
    assert info["SteadyStateValue"] == res.tip[-1]
    assert info["Peak"] == np.max(np.abs(res.tip))
    assert _plots(data) == 4  # three outputs and the input
    # python-control's simulation of the same linear system from the result's own input, linearly
    # interpolated between the 1 ms samples: a relative error ~(2 pi dt / period)^2 / 8 = 1.2e-4 of the
    # torque, the same share of the motion
    fr = ct.forced_response(arm.statespace(), data.time, data.inputs[0])
    assert np.max(np.abs(fr.outputs - data.outputs)) <= 1e-3 * np.ptp(res.tip)


def test_path_following_result_to_control():
    from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, simulate_path_following

    arm = FlexibleArm()
    spec = PathSpec(decaying_step_path(math.pi / 8, 20.0), SmoothTiming(2.0, 10.0), duration=0.3)
    r = simulate_path_following(spec, arm, "linear")
    data = r.to_control()
    names = ("y", "y_d", "error", "gamma", "gamma_dot", "tip", "theta", "eta1")
    _check_response(data, r.t, {k: getattr(r, k) for k in names}, dict(zip(arm.state_names, r.x)),
                    {"tau": r.tau})
    assert data.success
    assert _plots(data) == len(names) + 1


def test_mpc_run_to_control():
    """The mapping on a run of known arrays (a closed-loop MPC run needs its compiled kernels: ~40 s)."""
    from flexopt.mpc.closedloop import MPCRun

    arm, rng = FlexibleArm(), np.random.default_rng(3)
    t = np.linspace(0.0, 0.1, 201)
    names = ("tau", "y", "y_d", "error", "gamma", "gamma_dot", "accel", "eta1")
    series = {k: rng.standard_normal(t.size) for k in names}
    run = MPCRun(design=None, model="linear", t=t, x=rng.standard_normal((arm.n_x, t.size)), **series, steps=[],
                 reference_steps=[], gamma_end=1.0, wall_time_s=0.0, arm=arm)
    data = run.to_control()
    _check_response(data, t, {k: series[k] for k in names[1:]}, dict(zip(arm.state_names, run.x)),
                    {"tau": series["tau"]})
    assert "status optimal" in data.message  # no steps: nothing failed
    assert _plots(data) == len(names)


def test_evaluation_to_control():
    arm = FlexibleArm()
    run = evaluate(OpenLoop(lambda t: 0.01 if t < 0.05 else 0.0, 0.0),
                   EvaluationPlant(arm, sensing=Sensing(rate_hz=1000.0), model="linear"), 0.2, window_s=0.05)
    data = run.to_control()
    names = ("y", "y_ref", "tip_deflection", "theta_meas", "y_meas")
    _check_response(data, run.t, {k: getattr(run, k) for k in names},
                    {f"x[{i}]": row for i, row in enumerate(run.x)}, {"tau_cmd": run.tau_cmd, "tau": run.tau})
    assert data.success


def test_unnamed_control_system_gets_the_plain_label_and_a_named_one_keeps_its_name():
    """python-control labels an unnamed system "sys[<counter>]" (a per-process counter): the plant
    is then called "plant"; a name the user gave is kept."""
    num, den = [1.0, 2.0], [1.0, 3.0, 0.0, 0.0]
    assert TransferFunctionPlant.from_control(ct.tf(num, den)).name == "plant"
    assert TransferFunctionPlant.from_control(ct.tf(num, den, name="hub")).name == "hub"
