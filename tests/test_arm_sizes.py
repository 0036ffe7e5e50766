"""Design layers on arms with more elastic coordinates than the paper's one-element model.

``FlexibleArm(elements=2)`` (4 elastic coordinates, 10 states) and ``FlexibleArm(elements=3, modes=3,
damping_ratio=0.01)`` (a damped 3-mode Ritz reduction, 8 states, whose tip deflection is the sum of
its modal coordinates): path following (LQR and regulator equations), the MPC's prediction model,
stable inversion on the arm's own transfer function with reference tracking, limited inversion,
direct designs; the printed gain (30) is refused for them. Every check is against an independent
route (scipy's Riccati solver, the equations themselves, an ODE or ZOH simulation of ``(A, B, C)``).
"""

import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as sig

from flexopt import FlexibleArm, InvalidInputError, simulate
from flexopt.direct import DirectSpec, RobustSet, direct_design
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.limited import design_with_limits
from flexopt.inversion.tracking import reference_tracking
from flexopt.limits import LIMIT_TOLERANCE, Limits
from flexopt.modal import ModalModel
from flexopt.mpc import MPCSpec, ReferenceMPC, ReplayPlan, design_mpc, run_mpc
from flexopt.mpc.kernels import KERNEL_AVAILABLE
from flexopt.pathfollow import (EQ30_GAIN, LQRWeights, PathSpec, SmoothTiming, decaying_step_path,
                                design_path_controller, eq30_gain, simulate_path_following)
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import mismatch_residuals
from flexopt.status import Status

YF_ANGLE = math.pi / 8  # path (29) in tip angle [rad]
YF = -0.35  # inversion and direct tasks [m]
UMAX = 0.2
EPS = np.finfo(float).eps
#: terminal tolerance of an exact discretisation solved by a QP [m] (as tests/test_direct_program.py)
TERMINAL_TOL = 1e-9
#: torque prediction of the error-coordinate model against the simulated linear closed loop: the cubic
#: hold of the forcing, as tests/test_mpc_closed_loop.py (relative to umax)
PREDICTION_TOL = 2e-3
#: compiled kernel against the numpy reference, relative to the largest entry (tests/test_mpc_kernels.py)
KERNEL_TOL = 1e-10

SIZES = {"elements=2": dict(elements=2), "elements=3,modes=3,damped": dict(elements=3, modes=3, damping_ratio=0.01)}


@pytest.fixture(scope="module", params=list(SIZES))
def arm(request):
    return FlexibleArm(**SIZES[request.param])


def _path_spec(duration, **kw):
    return PathSpec(decaying_step_path(YF_ANGLE, 20.0), SmoothTiming(2.0, 10.0), duration=duration, **kw)


@pytest.fixture(scope="module")
def one_element_run():
    return simulate_path_following(_path_spec(1.0), FlexibleArm(), "linear")


# ------------------------------------------------------------------------------------------ path following
def test_path_following_lqr_and_regulator_on_any_arm(arm, one_element_run):
    spec = _path_spec(1.0)
    ctrl = design_path_controller(spec, arm)
    n = arm.n_x
    assert arm.n_x != 6 and ctrl.K.shape == (1, n)
    # the preset's weights on any arm: q_tip on the tip position, 0.085 on theta_dot (the first state)
    c = arm.C[0]
    W = ctrl.lqr.weights
    np.testing.assert_array_equal(W.Q, 1e5 * np.outer(c, c) + np.diag(np.eye(n)[0] * 0.085))
    # the LQR gain against scipy's Riccati solver (an ARE solve is accurate to ~cond * eps; 1e-8 is far above)
    P = sla.solve_continuous_are(arm.A, arm.B, W.Q, W.R)
    K_ref = -np.linalg.solve(W.R, arm.B.T @ P)
    assert np.max(np.abs(ctrl.K - K_ref)) <= 1e-8 * np.max(np.abs(K_ref))
    assert np.max(np.linalg.eigvals(arm.A + arm.B @ ctrl.K).real) < 0  # Hurwitz, computed here
    # regulator equations (27) at v_d, from their definition: a backward-stable solve leaves a residual of a
    # few eps times |M| |X| (~33 unknowns; 1e-12 allows a growth factor of ~100 over n eps)
    exo, v = spec.exosystem, spec.speed
    Pi, Gam = ctrl.regulator.Pi, ctrl.regulator.Gamma
    assert Pi.shape == (n, exo.S.shape[0])
    r1 = v * Pi @ exo.S - arm.A @ Pi - arm.B @ Gam
    s1 = v * sla.norm(Pi) * sla.norm(exo.S) + sla.norm(arm.A) * sla.norm(Pi) + sla.norm(arm.B) * sla.norm(Gam)
    r2 = ctrl.plant.C @ Pi + ctrl.plant.D @ Gam - exo.Q
    assert sla.norm(r1) <= 1e-12 * s1
    assert sla.norm(r2) <= 1e-12 * (sla.norm(ctrl.plant.C) * sla.norm(Pi) + sla.norm(exo.Q))
    # the closed loop on the same arm follows the path to its end
    run = simulate_path_following(spec, arm, "linear", controller=ctrl)
    judged = run.assess(YF_ANGLE)
    assert judged["status"] == Status.OPTIMAL and judged["path_end_time_s"] is not None
    assert run.final_tracking_error <= 1e-3 * YF_ANGLE
    # ... like the one-element arm: gamma(t) does not depend on the arm (same path end), and the tip
    # deflection is dominated by the first mode (48.9 against 49.0 rad/s): the same within 5 %
    ref = one_element_run
    assert judged["path_end_time_s"] == pytest.approx(ref.assess(YF_ANGLE)["path_end_time_s"], rel=1e-9)
    assert run.max_deflection == pytest.approx(ref.max_deflection, rel=0.05)
    assert 0.5 < run.max_tracking_error / ref.max_tracking_error < 2.0
    # the eta1 output is the tip deflection: one state (finite elements) or the sum of the modal coordinates
    np.testing.assert_allclose(run.eta1, arm.C[2] @ run.x, rtol=0, atol=1e-15)
    # CSV columns named after the arm's states (theta and the tip-deflection state appear once)
    cols = run.columns()
    states = {k[2:] for k in cols if k.startswith("x_")}
    same_eta1 = arm.modes == 2 * arm.elements
    assert states == set(arm.state_names) - {"theta"} - ({"eta1"} if same_eta1 else set())
    for name in states:
        np.testing.assert_array_equal(cols[f"x_{name}"], run.x[arm.state_names.index(name)])


def test_printed_gain_refuses_other_arms(arm):
    np.testing.assert_array_equal(eq30_gain(FlexibleArm()), EQ30_GAIN)
    with pytest.raises(InvalidInputError) as info:
        design_path_controller(_path_spec(1.0, gain="eq30"), arm)
    assert info.value.field == "gain"
    assert "one-element" in str(info.value) and "gain = 'lqr'" in str(info.value)
    with pytest.raises(InvalidInputError) as info:
        eq30_gain(arm)
    assert info.value.field == "gain"


def test_controller_of_another_size_is_refused(arm):
    one = design_path_controller(_path_spec(1.0), FlexibleArm())
    with pytest.raises(InvalidInputError) as info:
        simulate_path_following(_path_spec(1.0), arm, "linear", controller=one)
    assert info.value.field == "controller" and f"{arm.n_x} states" in str(info.value)
    with pytest.raises(InvalidInputError, match="must have 8 entries|must have 10 entries"):
        LQRWeights.from_terms(arm, q_diag=np.ones(6))


# ------------------------------------------------------------------------------------------------- MPC
@pytest.fixture(scope="module")
def mpc(arm):
    d = design_mpc(_path_spec(0.45), MPCSpec(umax=UMAX, vmax=2.2, amax=50.0), arm)
    return d, ReferenceMPC(d).plan_at_rest()


def test_mpc_prediction_model_sizes_and_prediction(arm, mpc):
    d, plan0 = mpc
    m, n = d.model, arm.n_x
    q = d.path_spec.exosystem.S.shape[0]
    assert m.n == n and m.Phi.shape == (n, n) and m.K.shape == (1, n) and m.H00.shape == (n, n)
    assert m.W.shape == (2 * m.nf, m.nf * n) and m.rational.num.shape[1:] == (n + 1, q)
    np.testing.assert_allclose(m.Phi, sla.expm((arm.A + arm.B @ d.K) * m.dt), rtol=0, atol=1e-12)
    omega0 = d.path_spec.exosystem.omega(0.0)
    lin = m.linearise_numpy(np.zeros(n), 0.0, 0.0, omega0, plan0)
    assert lin.xt0.shape == (n,) and lin.du_da.shape == (m.nf, m.N)
    if KERNEL_AVAILABLE:
        rng = np.random.default_rng(5)
        x = 1e-3 * rng.standard_normal(n)
        k, r = m.linearise(x, 0.05, 0.8, d.path_spec.exosystem.omega(0.05), plan0), \
            m.linearise_numpy(x, 0.05, 0.8, d.path_spec.exosystem.omega(0.05), plan0)
        for name in ("u", "du_da", "e", "de_da", "xt0"):
            a, b = getattr(k, name), getattr(r, name)
            assert np.max(np.abs(a - b)) <= KERNEL_TOL * np.max(np.abs(b)), name
    # the prediction against the linear closed loop on the same arm, over one horizon
    run = run_mpc(d, m.N * m.Ts, "linear", fast=ReplayPlan(d, plan0), y_final=YF_ANGLE)
    pred = m.predict(np.zeros(n), 0.0, 0.0, omega0, plan0)
    assert np.max(np.abs(np.interp(pred.t, run.t, run.tau) - pred.u)) <= PREDICTION_TOL * UMAX
    np.testing.assert_allclose(np.interp(pred.t, run.t, run.y), pred.y, atol=1e-6)
    assert set(run.columns()) >= {f"x_{s}" for s in arm.state_names}
    np.testing.assert_allclose(run.eta1, arm.C[2] @ run.x, rtol=0, atol=1e-15)  # the tip deflection
    with pytest.raises(InvalidInputError) as info:
        run_mpc(d, 0.01, "linear", arm=FlexibleArm())
    assert info.value.field == "arm"


def test_mpc_closed_loop_holds_the_limit(mpc):
    d, plan0 = mpc
    run = run_mpc(d, 0.45, "linear", initial_plan=plan0, y_final=YF_ANGLE)
    assert run.max_torque <= UMAX and run.path_end_time is not None
    assert abs(run.error[-1]) <= 1e-3 * YF_ANGLE
    assert not any(s.fallback for s in run.steps)
    base = simulate_path_following(d.path_spec, d.arm, "linear", controller=d.baseline)
    assert base.peak_torque >= 1.1 * UMAX  # the limit is active: without the MPC it is broken


# ------------------------------------------------------------------------------------------- inversion
def test_exact_inversion_on_the_arms_transfer_function_two_elements():
    arm = FlexibleArm(elements=2)
    plant = TransferFunctionPlant.from_arm(arm)
    assert plant.den.size - 1 == arm.n_x
    res = stable_inversion(plant, OutputPlan(tf=2.7, yf=YF, cancellation="finite", initial_conditions="rest"))
    # the plan from rest through the state-space model (ODE, rtol 1e-10): exact up to the integrator and the
    # transfer function's own accuracy (arm.tf_accuracy() ~ 4e-13): 1e-8 |yf| is far above both
    t = np.linspace(0.0, 3.7, 7401)
    sim = simulate(arm, t, res.torque_function().scalar, model="linear", breakpoints=[2.7], rtol=1e-10, atol=1e-13)
    assert np.max(np.abs(sim.tip - res.output(t))) <= 1e-8 * abs(YF)
    assert abs(sim.tip[-1] - YF) <= 1e-8 * abs(YF) and np.max(np.abs(sim.eta1[t >= 2.9])) <= 1e-8 * abs(YF)
    # reference tracking on the same linear arm: the joint reference is the arm's own joint motion, so the PD
    # acts on round-off only and the tip follows the plan as exactly as open loop
    rt = reference_tracking(res, arm, model="linear", planning_arm=arm, duration=1.0)
    assert rt.sim.x.shape[0] == 10
    assert rt.max_tracking_error <= 1e-8 * abs(YF)
    np.testing.assert_allclose(rt.theta_d, rt.sim.theta, rtol=0, atol=1e-8 * abs(YF))


def test_limited_inversion_bounds_the_tip_deflection_of_a_reduced_arm():
    """The deflection limit on the arm given as plant: its tip deflection is the sum of the modal coordinates."""
    arm = FlexibleArm(elements=3, modes=3, damping_ratio=0.01)
    lim = Limits(tip_deflection=1.1e-3)  # the unlimited plan (p = 18) reaches ~1.23 mm
    d = design_with_limits(arm, OutputPlan(tf=2.7, yf=YF, coefficients=18), lim, "energy", "cvxpy")
    t = np.linspace(0.0, 2.7, 5401)
    sim = simulate(arm, t, d.result.torque_function().scalar, model="linear", rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sim.eta1, sim.x[arm.n_q + 1:].sum(axis=0), rtol=0, atol=1e-15)
    # the limit is active at the energy optimum, so the true tip deflection peaks at the bound, to the exchange's
    # LIMIT_TOLERANCE (twice, for this grid 2.5x coarser than its own: a sampled peak of the 49 rad/s mode is
    # low by <= (w dt)^2 / 8 ~ 8e-5). Bounding the first modal coordinate instead would leave it 0.5 % below.
    peak = np.max(np.abs(sim.eta1))
    assert abs(peak - lim.tip_deflection) <= 2 * LIMIT_TOLERANCE * lim.tip_deflection
    assert d.worst["tip_deflection"] == pytest.approx(peak, rel=2e-4)


# ---------------------------------------------------------------------------------------------- direct
def _zoh_outputs(res, arm, t_after=0.5, sub=10):
    """The ZOH torque through ``(A, B, C)`` of the arm (scipy cont2discrete per sub-sample), outputs (3, n_t)."""
    h = res.edges[1] - res.edges[0]
    Ad, Bd, *_ = sig.cont2discrete((arm.A, arm.B, arm.C, arm.D), h / sub, method="zoh")
    x, ys = np.zeros(arm.n_x), [np.zeros(3)]
    for uk in np.concatenate([np.repeat(res.values, sub), np.zeros(int(round(t_after / h)) * sub)]):
        x = Ad @ x + Bd[:, 0] * uk
        ys.append(arm.C @ x)
    return h / sub * np.arange(len(ys)), np.array(ys).T


def test_direct_designs_on_the_modal_model_of_two_elements():
    arm = FlexibleArm(elements=2)
    lim = Limits(torque=6.139e-3, tip_deflection=1.8e-3)
    r = direct_design(ModalModel.from_arm(arm), DirectSpec(yf=YF, samples=120, tf=2.0, limits=lim), "cvxpy")
    assert r.status is Status.OPTIMAL and r.model.n_modes == 1 + arm.n_e
    t, y = _zoh_outputs(r, arm)
    after = t > r.tf + 1e-12
    assert np.max(np.abs(y[0, after] - YF)) < TERMINAL_TOL
    assert np.max(np.abs(y[2, ~after])) <= lim.tip_deflection * (1 + LIMIT_TOLERANCE)
    assert np.max(np.abs(r.values)) <= lim.torque * (1 + 1e-9)
    # robust models keep the plant arm's discretisation: the off-nominal two-element arms end at rest
    rob = RobustSet.from_factors(ei=(0.95, 1.05))
    rr = direct_design(arm, DirectSpec(yf=YF, samples=120, tf=2.0, robust=rob), "cvxpy")
    res = mismatch_residuals(rr, rr.tf, YF, base=arm, cases=rob.case_names())
    assert max(res.values()) <= TERMINAL_TOL
    for name, factors in rob.case_names().items():
        off = FlexibleArm(arm.params.scaled(**factors), elements=2)
        t, y = _zoh_outputs(rr, off)
        assert np.max(np.abs(y[2, t > rr.tf + 1e-12])) < TERMINAL_TOL, name
