"""The paper-claims study's pieces: the sampled loops' transition matrices (against independent
routes), the after-arrival set-up (hub-angle invariance, the path-following law at the path's end)
and the table writer."""

import csv

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.evaluate import (Actuator, EvaluationPlant, JointPDTracking, OpenLoop, Sensing, StateFeedback, evaluate,
                              sampled_loop_spectral_radius)
from flexopt.evaluate.observer import joint_pd_loop_matrix, least_stable_mode, state_feedback_loop_matrix
from flexopt.evaluate.spec import evaluation_arm
from flexopt.pathfollow import LQRWeights, lqr_gain
from flexopt.studies.tracking_vs_path import tip_deflected

KP, KV, FILTER_HZ = 4.0, 0.33, 200.0


@pytest.fixture(scope="module")
def ev_arm():
    return evaluation_arm(damping_ratio=0.005)


def _continuous_pd_loop(arm, act, kp, kv, f):
    """The joint PD loop in continuous time, built independently: plant, 200 Hz lag, viscous
    friction, the rate filter ``r = wf s/(s + wf) e`` as ``r = wf (e - xi)``, ``xi' = wf (e - xi)``."""
    n, c = arm.n_x, act.viscous
    wl, wf = 2 * np.pi * act.bandwidth_hz, 2 * np.pi * f
    e0 = np.eye(n)[0]
    I = np.eye(n + 2)
    theta = np.concatenate([arm.C[1] - c * arm.D[1, 0] * e0, [arm.D[1, 0], 0.0]])
    e = -theta
    u = (kp + kv * wf) * e - kv * wf * I[n + 1]
    A = np.zeros((n + 2, n + 2))
    A[:n, :n] = arm.A - c * np.outer(arm.B[:, 0], e0)
    A[:n, n] = arm.B[:, 0]
    A[n] = wl * (u - I[n])
    A[n + 1] = wf * (e - I[n + 1])
    return A


def test_pd_loop_radius_converges_to_the_continuous_loop(ev_arm):
    """ln(rho)/dt -> max Re s of the continuous loop, at first order in dt (the hold and the
    one-sample measurement delay are O(dt) delays): each 4x faster rate divides the error by ~4."""
    act = Actuator(None, 200.0, 2e-5)
    s = np.linalg.eigvals(_continuous_pd_loop(ev_arm, act, KP, KV, FILTER_HZ))
    smax = s[np.argmax(s.real)]
    assert smax.real < 0
    errs = []
    for rate in (4e3, 1.6e4, 6.4e4):
        m = least_stable_mode(joint_pd_loop_matrix(ev_arm, Sensing(rate), KP, KV, FILTER_HZ, act), 1.0 / rate)
        errs.append(abs(-m["decay_rate_per_s"] - smax.real))
        assert m["frequency_rad_s"] == pytest.approx(abs(smax), rel=0.05)
    assert 3.0 < errs[0] / errs[1] < 5.0 and 3.0 < errs[1] / errs[2] < 5.0  # first order: ratio 4
    assert errs[2] < 1e-3 * abs(smax.real)


def test_pd_loop_matrix_propagates_the_runners_linear_run(ev_arm):
    """The matrix's powers against the runner (its own integration of the continuous plant and
    the controller's own code) from a deflected tip. Tolerance: the runner's RK4 steps keep a
    relative error <= 1e-7 each, 13 per sample, 500 samples: <= 1e-3 of the response, linearly
    accumulated."""
    act = Actuator(None, 200.0, 2e-5)
    plant = EvaluationPlant(ev_arm, act, Sensing(1000.0), "linear")
    x0 = tip_deflected(ev_arm)
    run = evaluate(JointPDTracking(lambda t: 0.0, 0.0, None, lambda t: (0.0, 0.0), kp=KP, kv=KV), plant, 0.5, x0=x0)
    M = joint_pd_loop_matrix(ev_arm, Sensing(1000.0), KP, KV, FILTER_HZ, act)
    n = ev_arm.n_x
    w0 = np.r_[x0, 0.0]
    theta0 = ev_arm.C[1] @ x0  # the lag's torque is 0 at the start
    z = np.r_[w0, -theta0, 0.0, 0.0]  # e_{-1} = e_0: the first sample's rate estimate is 0
    tip_row = np.r_[ev_arm.C[0] - act.viscous * ev_arm.D[0, 0] * np.eye(n)[0], ev_arm.D[0, 0]]
    y = []
    for _ in run.t:
        y.append(tip_row @ z[:n + 1])
        z = M @ z
    scale = np.max(np.abs(run.y))
    assert scale > 5e-4
    assert np.max(np.abs(np.array(y) - run.y)) < 1e-3 * scale


def test_state_feedback_loop_matrix(ev_arm):
    """With the lag and viscous friction: the matrix's powers are the runner's linear run of
    StateFeedback + Kalman from a deflected tip (tolerance as above); sampled_loop_spectral_radius
    is its spectral radius (tests/test_evaluate_stability.py checks that against the runner's growth)."""
    nom = FlexibleArm()
    K = lqr_gain(nom.A, nom.B, LQRWeights.eq30(nom)).K
    sen = Sensing(1000.0, 2**20, 1e-5, observer="kalman")
    rho = least_stable_mode(state_feedback_loop_matrix(ev_arm, nom, K, sen), sen.dt)["spectral_radius"]
    # the same matrix, its eigenvalues computed once with and once without eigenvectors (LAPACK
    # geev on two paths): the moduli agree to a few ulps of this simple eigenvalue, not bit for bit
    # on every CPU/BLAS build (the two differed in the last bit on one machine)
    assert rho == pytest.approx(sampled_loop_spectral_radius(ev_arm, nom, K, sen), rel=1e-12)
    act = Actuator(None, 200.0, 2e-5)
    sen0 = Sensing(1000.0, None, 0.0, observer="kalman")
    x0 = tip_deflected(ev_arm)
    run = evaluate(StateFeedback(K, 0.0), EvaluationPlant(ev_arm, act, sen0, "linear"), 0.5, design_arm=nom, x0=x0)
    M = state_feedback_loop_matrix(ev_arm, nom, K, sen0, act)
    n = ev_arm.n_x
    z = np.r_[x0, 0.0, np.zeros(nom.n_x), 0.0]  # the filter starts at the origin, as in the runner
    tip_row = np.r_[ev_arm.C[0] - act.viscous * ev_arm.D[0, 0] * np.eye(n)[0], ev_arm.D[0, 0]]
    y = []
    for _ in run.t:
        y.append(tip_row @ z[:n + 1])
        z = M @ z
    scale = np.max(np.abs(run.y))
    assert np.max(np.abs(np.array(y) - run.y)) < 1e-3 * scale


def test_hub_angle_is_cyclic_so_after_arrival_runs_start_at_the_origin():
    """The nonlinear arm from x0 and from x0 with the hub turned by theta_f: the same motion, the
    tip shifted by (r + L) theta_f (to the integrator's round-off)."""
    arm = FlexibleArm()
    plant = EvaluationPlant(arm, Actuator(), Sensing(1000.0), "nonlinear")
    x0 = tip_deflected(arm)
    shift = np.zeros(arm.n_x)
    theta_f = -0.35 / arm.C[0, arm.state_names.index("theta")]
    shift[arm.state_names.index("theta")] = theta_f
    kick = OpenLoop(lambda t: 1e-3 * np.sin(20 * t), 0.0)
    a = evaluate(kick, plant, 0.3, x0=x0)
    b = evaluate(kick, plant, 0.3, x0=x0 + shift)
    assert np.max(np.abs((b.y - a.y) - (-0.35))) < 1e-12


def test_path_following_law_after_the_path_is_state_feedback_about_the_rest_point():
    """u = K x + L(v_d) omega(gamma) at the rest point x_f once omega has decayed (gamma = 2:
    (1 + 40) e^-40 ~ 2e-16 relative) is 0: the after-arrival controller u = K (x - x_f)."""
    from flexopt.studies.paper_claims import path_spec
    from flexopt.pathfollow import design_path_controller

    arm = FlexibleArm()
    c = design_path_controller(path_spec(0.5), arm)
    x_f = np.zeros(arm.n_x)
    x_f[arm.state_names.index("theta")] = -0.35 / arm.C[0, arm.state_names.index("theta")]
    law = c.law()
    u = law.torque(0.0, x_f, np.array([2.0, 0.5]))
    kx = float(c.K[0] @ x_f)
    assert abs(kx) > 1.0  # the two terms are large and cancel
    assert abs(u) < 1e-8 * abs(kx)  # the schedule's fit tolerance 1e-10, with margin


def test_writer_lays_out_every_section(tmp_path):
    from flexopt.studies.paper_claims import COLUMNS, PF, RT, write_paper_claims

    rows = [{"section": "motion", "case": "evaluation plant", "controller": RT, "plant": "evaluation plant",
             "status": "optimal", "motion_time_s": 2.0, "settle_time_s": None, "final_offset_m": 1e-6,
             "residual_vibration_m": 2e-6, "saturated_time_s": 0.0, "peak_torque": 6e-3, "peak_command": 7e-3,
             "note": ""},
            {"section": "motion", "case": "evaluation plant", "controller": PF, "plant": "evaluation plant",
             "status": "diverged", "note": "v_d = 0.5"},
            {"section": "after arrival", "case": "x", "controller": RT, "plant": "evaluation plant",
             "status": "optimal", "decay_time_s": 1.8, "residual_after_1s_m": 7e-5, "peak_torque": 6e-3},
            {"section": "stability", "case": "loop", "controller": PF, "plant": "p", "status": "unstable",
             "spectral_radius": 1.0019, "frequency_rad_s": 385.0, "damping_ratio": -0.005, "decay_time_s": None}]
    csv_path, md = write_paper_claims(rows, tmp_path)
    with open(csv_path) as fh:
        read = list(csv.DictReader(fh))
    assert tuple(read[0]) == COLUMNS and len(read) == 4
    text = md.read_text()
    assert "| evaluation plant | " + RT + " | optimal | 2 | – | 1 | 2 |" in text
    assert "diverged" in text and "1.001900" in text and "v_d = 0.5" in text


def test_fastest_speed_refuses_a_bracket_without_the_limit():
    from flexopt.errors import InvalidInputError
    from flexopt.studies.paper_claims import fastest_speed

    with pytest.raises(InvalidInputError, match="does not bracket") as info:
        fastest_speed(1e-6, lo=0.3, hi=0.31, iterations=1)  # 1 µN m: far below any path's peak
    assert info.value.field == "speed"


@pytest.fixture(scope="module")
def task_mpc_design():
    from flexopt.studies.paper_claims import task_mpc, torque_limit

    limit = torque_limit()
    design, plan = task_mpc(limit)
    return limit, design, plan


def test_mpc_is_posed_on_path_followings_path_gain_and_limit(task_mpc_design):
    """The MPC row's inner law is path following's (the same exosystem and the same LQR gain), its
    umax the task's limit, vmax and v_d inside the clearance band of the first singular speed. That
    speed, independently: the regulator equations (27) are singular when an eigenvalue of v S,
    {0, -omega_d v}, is a transmission zero of the tip output; the zeros are the finite generalised
    eigenvalues of the Rosenbrock pencil (precision ~1e-10 relative, far inside the 1e-6 used)."""
    import scipy.linalg

    from flexopt.pathfollow import design_path_controller
    from flexopt.studies.paper_claims import MPC_SPEED, MPC_VMAX, path_spec

    limit, design, plan = task_mpc_design
    arm = FlexibleArm()
    pf = design_path_controller(path_spec(0.5), arm)
    np.testing.assert_array_equal(design.K, pf.K)
    np.testing.assert_array_equal(design.path_spec.exosystem.S, pf.spec.exosystem.S)
    np.testing.assert_array_equal(design.path_spec.exosystem.Q, pf.spec.exosystem.Q)
    assert design.spec.umax == limit and design.path_spec.output == "tip" and design.speed == MPC_SPEED
    n = arm.n_x
    c_tip = arm.output_matrix("tip").reshape(1, n)
    pencil = np.block([[arm.A, arm.B], [c_tip, np.zeros((1, 1))]])
    e = np.zeros((n + 1, n + 1))
    e[:n, :n] = np.eye(n)
    z = scipy.linalg.eigvals(pencil, e)
    z = z[np.isfinite(z)]
    neg = z[(np.abs(z.imag) < 1e-6 * np.abs(z)) & (z.real < 0)].real
    v1 = float(np.min(np.abs(neg))) / 20.0  # omega_d = 20
    assert design.first_singular_speed == pytest.approx(v1, rel=1e-6)
    assert MPC_SPEED <= MPC_VMAX <= (1.0 - design.spec.singular_margin) * v1
    assert plan.shape == (design.spec.n_steps,)


def test_mpc_law_at_the_path_end_is_path_followings_state_feedback(task_mpc_design):
    """Once omega(gamma) has decayed (gamma = 2.5: (1 + 50) e^-50 ~ 1e-20 relative) the MPC's inner
    law is u = K (x - x_f) whatever its speed: the constant mode's Pi(v) e1 is the rest point at yf,
    for every v (A Pi e1 + B Gamma e1 = v Pi S e1 = 0). So gamma_ddot no longer moves the torque, its
    after-arrival law and its linearised loop are path following's. Tolerance: the schedule's fit
    (1e-10 relative) on terms of |K x_f|, with margin."""
    from flexopt.mpc.closedloop import MPCLaw

    limit, design, plan = task_mpc_design
    arm = design.arm
    x_f = np.zeros(arm.n_x)
    x_f[arm.state_names.index("theta")] = -0.35 / arm.C[0, arm.state_names.index("theta")]
    dx = tip_deflected(arm, 1e-3)
    kx = abs(float(design.K[0] @ x_f))
    assert kx > 1.0
    for v in (0.0, 0.5, 1.0, 2.0, 2.2):
        law = MPCLaw(design, np.array([2.5, v]), 0.0)
        assert abs(law.torque(0.0, x_f, np.array([2.5, v]))) < 1e-8 * kx
        u = law.torque(0.0, x_f + dx, np.array([2.5, v]))
        assert u == pytest.approx(float(design.K[0] @ dx), rel=1e-6, abs=1e-8 * kx)


def test_writer_lays_out_the_mpc_rows(tmp_path):
    from flexopt.studies.paper_claims import COLUMNS, MPC, MPC_CONTINUOUS, write_paper_claims

    rows = [{"section": "motion", "case": "design model, continuous law", "controller": MPC, "plant": MPC_CONTINUOUS,
             "status": "infeasible", "peak_command": 0.0291, "time_over_limit_s": 0.295, "path_end_time_s": 1.348,
             "mpc_softened_steps": 36, "note": "bound"},
            {"section": "motion", "case": "design model", "controller": MPC, "plant": "design", "status": "infeasible",
             "peak_command": 0.0297, "mpc_softened_steps": 36, "note": "v_d = 2, vmax = 2.2"}]
    csv_path, md = write_paper_claims(rows, tmp_path)
    with open(csv_path) as fh:
        read = list(csv.DictReader(fh))
    assert tuple(read[0]) == COLUMNS and read[0]["mpc_softened_steps"] == "36"
    text = md.read_text()
    assert "| design model, continuous law | " + MPC + " | infeasible |" in text
    assert "| – | 0.295 | – | 29.1 | 1.348 | 36 |" in text  # saturated, over, peak torque, command, end, steps
    assert "MPC: v_d = 2, vmax = 2.2." in text
