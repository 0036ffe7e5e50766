"""Residual-vibration utilities: exact modal simulation checked against scipy, torque forms, anchors."""

import numpy as np
import pytest
import scipy.signal as sig

from flexopt.arm import IST_ARM, FlexibleArm
from flexopt.modal import ModalModel, response_matrix, simulate_pc, terminal_state
from flexopt.errors import InvalidInputError
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import (PiecewiseConstantTorque, SmoothTorque, as_torque, mismatch_residuals, residual,
                                residual_vibration)

from _direct_cases import PRINTED, YF


def _random_pc(seed=0, n=30, T=1.0):
    rng = np.random.default_rng(seed)
    e = np.unique(np.round(np.concatenate([[0.0, T], rng.uniform(0, T, n)]), 3))
    return e, rng.normal(size=e.size - 1) * 1e-3


def _lsim_zoh(A, B, C, edges, values, t_end, dt=1e-5):
    """Independent reference: scipy's exact ZOH on a fine grid that contains every edge."""
    t = np.arange(0.0, t_end + dt / 2, dt)
    k = np.searchsorted(edges, t + dt / 2, side="right") - 1
    u = np.where((k >= 0) & (k < values.size), values[np.clip(k, 0, values.size - 1)], 0.0)
    _, y, _ = sig.lsim(sig.StateSpace(A, B, C, np.zeros((C.shape[0], 1))), u, t, interp=False)
    return t, np.atleast_2d(y.T)


@pytest.mark.parametrize("name,row", [("tip", 0), ("eta1", 2)])
def test_modal_simulation_matches_scipy_on_the_arm(arm, name, row):
    e, u = _random_pc()
    m = ModalModel.from_arm(arm)
    t, y = _lsim_zoh(arm.A, arm.B, arm.C[row:row + 1], e, u, 1.5)
    ym = simulate_pc(m, e, u, t[::50], names=(name,))[name]
    assert np.max(np.abs(ym - y[0, ::50])) <= 1e-9 * np.max(np.abs(y))
    G = response_matrix(m, name, e, t[::500])
    assert np.allclose(G @ u, ym[::10], rtol=0, atol=1e-12 * np.max(np.abs(ym)))


def test_modal_from_plant_matches_arm_model(arm):
    ma = ModalModel.from_arm(arm)
    mp = ModalModel.from_plant(TransferFunctionPlant.from_arm(arm))
    assert np.allclose(ma.omega, mp.omega, rtol=1e-10)
    assert ma.rigid_gain == pytest.approx(mp.rigid_gain, rel=1e-10)
    e, u = _random_pc(1)
    t = np.linspace(0, 2, 3001)
    ya = simulate_pc(ma, e, u, t)["tip"]
    yp = simulate_pc(mp, e, u, t)["tip"]
    assert np.max(np.abs(ya - yp)) <= 1e-9 * np.max(np.abs(ya))
    assert np.allclose(ModalModel.from_plant(PRINTED).omega[1:], [49.03, 233.17], atol=0.03)


def test_terminal_state_is_rest_after_zero_net_torque_pair(arm):
    m = ModalModel.from_arm(arm)
    e, u = _random_pc(2)
    z = terminal_state(m, e, u)
    t = np.array([e[-1]])
    assert simulate_pc(m, e, u, t, names=("theta_dot",))["theta_dot"][0] == pytest.approx(m.outputs["theta_dot"][1] @ z[1::2])


def test_smooth_torque_with_breakpoints_reproduces_piecewise_constant(arm):
    e, u = _random_pc(3)
    pc = PiecewiseConstantTorque(e, u)
    sm = SmoothTorque(pc, float(e[-1]), tuple(e[1:-1]))
    r1 = residual(pc, 1.0, arm, 0.0)
    r2 = residual(sm, 1.0, arm, 0.0)
    assert r2.vibration == pytest.approx(r1.vibration, rel=1e-9)


def test_exact_stable_inversion_case_floor(arm):
    """The printed (17)'s 4-digit rounding leaves a few um on the fitted arm; the arm's own TF is exact."""
    from flexopt.inversion import OutputPlan, stable_inversion

    plan = OutputPlan(tf=2.7, yf=YF)
    printed = stable_inversion(PRINTED, plan)
    own = stable_inversion(TransferFunctionPlant.from_arm(arm), plan)
    r_printed = residual(printed, 2.7, arm, YF)
    r_own = residual(own, 2.7, arm, YF)
    assert 5e-7 < r_printed.max_error < 2e-5
    assert r_own.vibration < 1e-6 * abs(YF)
    assert residual(printed, 2.7, PRINTED, YF).vibration < 1e-6 * abs(YF)  # nominal on its own plant


def test_mismatch_cases_and_offsets(arm):
    from flexopt.baselines import shaped_bang_bang

    r = shaped_bang_bang(arm, YF, 6.139e-3, "zv")
    res = mismatch_residuals(r, r.tf, YF, detail=True)
    assert set(res) == {"nominal", "EI-5%", "EI+5%", "rhoA-5%", "rhoA+5%"}
    assert res["nominal"].vibration < 1e-12
    assert abs(res["EI+5%"].offset) < 1e-12  # EI does not change the rigid mode
    assert abs(res["rhoA+5%"].offset) > 1e-3  # rho*A does: reported apart from the vibration
    for v in res.values():
        assert v.vibration <= v.bound * (1 + 1e-9) + 1e-15
    assert residual_vibration(r, r.tf, arm, YF, reference="target") >= residual_vibration(r, r.tf, arm, YF)


def test_bad_torque_inputs():
    with pytest.raises(InvalidInputError, match="torque"):
        PiecewiseConstantTorque([0.0, 1.0, 0.5], [1.0, 2.0])
    with pytest.raises(InvalidInputError, match="t_stop"):
        as_torque(lambda t: t)
    with pytest.raises(InvalidInputError, match="window"):
        residual(PiecewiseConstantTorque([0, 1], [1.0]), 1.0, IST_ARM, 0.0, window=0.0)
    with pytest.raises(InvalidInputError, match="reference"):
        residual_vibration(PiecewiseConstantTorque([0, 1], [1.0]), 1.0, FlexibleArm(), 0.0, reference="x")


# ------------------------------------------------------------------ torque end and motion time
def test_torque_end_of_a_zero_order_hold_is_its_last_interval_above_the_threshold():
    from flexopt.robustness import torque_end

    pc = PiecewiseConstantTorque([0.0, 0.5, 1.0, 1.5, 2.0], [1.0, -1.0, 2e-6, 0.2e-6])
    assert torque_end(pc) == 1.5  # 2e-6 reaches 1e-6 of the peak, 0.2e-6 does not
    assert torque_end(pc, rel=3e-6) == 1.0
    assert torque_end(pc, rel=0.1e-6) == 2.0
    assert torque_end(PiecewiseConstantTorque([0.0, 1.0], [0.0])) == 0.0
    with pytest.raises(InvalidInputError, match="rel"):
        torque_end(pc, rel=0.0)


def test_torque_end_follows_the_finite_forms_tail_after_tf():
    """The finite cancellation form keeps tails e^{-z (t - tf)} after tf: the torque ends later."""
    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.robustness import TORQUE_END_REL, torque_end

    res = stable_inversion(PRINTED, OutputPlan(tf=2.0, yf=YF, coefficients=16, initial_conditions="rest",
                                               cancellation="finite"))
    assert res.has_tails
    sig_ = SmoothTorque(res.torque_function(), res.tf + res.program.tail_length, (res.tf,))
    end = torque_end(sig_)
    assert end > res.tf + 0.05
    peak = np.max(np.abs(sig_(np.linspace(0, sig_.t_stop, 200001))))
    after = np.linspace(end + 1e-9, sig_.t_stop, 20001, endpoint=False)
    assert np.max(np.abs(sig_(after))) < TORQUE_END_REL * peak * (1 + 1e-3)
    assert abs(sig_(np.array([end - 1e-6]))[0]) >= TORQUE_END_REL * peak * (1 - 1e-3)
    # the laplace form is cut at tf
    lap = stable_inversion(PRINTED, OutputPlan(tf=2.7, yf=YF))
    assert torque_end(lap) == pytest.approx(2.7, abs=1e-9)


def test_motion_time_of_a_shaped_move_and_of_one_that_vibrates(arm):
    """ZV-shaped bang-bang on the arm: the tip enters the 1 µm band before tf and stays (checked
    on an independent fine grid); the plain bang-bang leaves the modes ringing: never."""
    from flexopt.baselines import shaped_bang_bang
    from flexopt.robustness import MOTION_TOL_M, modal_model, motion_time

    tau = 6.139e-3
    r = shaped_bang_bang(arm, YF, tau, "zv")
    tm = motion_time(r, arm, YF)
    assert 0.0 < tm <= r.tf
    m = modal_model(arm)
    t = np.linspace(tm + 1e-9, r.tf + 2.0, 400001)
    y = simulate_pc(m, r.torque.edges, r.torque.values, t)["tip"]
    assert np.max(np.abs(y - YF)) <= MOTION_TOL_M * (1 + 1e-9)
    before = simulate_pc(m, r.torque.edges, r.torque.values, np.array([tm - 1e-7]))["tip"]
    assert abs(before[0] - YF) > MOTION_TOL_M * (1 - 1e-3)
    tb = 2 * np.sqrt(abs(YF) / (m.rigid_gain * tau))
    bang = PiecewiseConstantTorque([0.0, tb / 2, tb], [-tau, tau])  # yf < 0
    assert motion_time(bang, arm, YF) == float("inf")
    with pytest.raises(InvalidInputError, match="tol"):
        motion_time(r, arm, YF, tol=-1.0)
