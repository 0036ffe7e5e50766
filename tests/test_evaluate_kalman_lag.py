"""The ``"kalman_lag"`` observer: the Kalman filter on the design model augmented with the amplifier's
first-order lag (state ``[x; tau_a]``, the lag's bandwidth the plant's actuator's, the exact ZOH over a
sample with the command held).

Checked: the problem reader takes the value and refuses bad ones with the field; without a lag it is
``"kalman"`` bit for bit; the augmented model is the exact discretisation (the runner's two routes
agree bit for bit: tests/test_evaluate_routes.py, parametrized over the observer); the loop matrix
propagates the runner's linear run (tests/test_paper_claims.py's check); the estimate the law reads
on a noise-free linear plant that is the augmented model itself is exact to the runner's
integration error with ``"kalman_lag"`` and visibly wrong with ``"kalman"``; and the loop radii of
docs/design-notes.md (section "The Kalman filter that knows the amplifier's lag").
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexopt import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.evaluate import (Actuator, EvaluationPlant, LabSetup, PathFollowingSampled, Sensing, evaluate,
                              evaluation_arm, kalman_observer, sampled_loop_spectral_radius)
from flexopt.evaluate.observer import least_stable_mode, state_feedback_loop_matrix, zoh
from flexopt.evaluate.problem import read_evaluate
from flexopt.io.problem import TableReader
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller
from flexopt.studies.tracking_vs_path import tip_deflected

DESIGN = FlexibleArm()
LAB = LabSetup(observer="kalman_lag")
SIGNALS = ("y", "y_ref", "tau_cmd", "tau", "tip_deflection", "theta_meas", "y_meas", "x")
LAG = Actuator(bandwidth_hz=200.0)


@pytest.fixture(scope="module")
def law():
    """Path following's law on the design arm: path (29) to -0.04 m at the tip, the LQR gain (30) (the
    showcase's gain and the MPC's inner law's: the LQR does not depend on the path)."""
    return design_path_controller(PathSpec(exosystem=decaying_step_path(-0.04, 20.0),
                                           timing=SmoothTiming(speed=1.0, k=10.0), lqr="eq30", duration=1.0,
                                           output="tip"), DESIGN)


# ------------------------------------------------------------------------------ the value
def test_the_problem_reader_takes_the_value_and_refuses_bad_ones():
    req = read_evaluate(TableReader({"actuator": {"bandwidth_hz": 200.0}, "sensing": {"observer": "kalman_lag"}},
                                    "evaluate"), DESIGN, "path")
    assert req.plant.sensing.observer == "kalman_lag" and req.plant.actuator.bandwidth_hz == 200.0
    with pytest.raises(InvalidInputError) as exc:
        read_evaluate(TableReader({"sensing": {"observer": "kalman-lag"}}, "evaluate"), DESIGN, "path")
    assert exc.value.field == "evaluate.sensing.observer" and "kalman_lag" in str(exc.value)
    with pytest.raises(InvalidInputError) as exc:
        Sensing(observer="lag")
    assert exc.value.field == "sensing.observer"


def test_without_a_lag_it_is_kalman(law):
    """An amplifier without a lag (saturation and friction only), or none: the same filter, the same run
    bit for bit (the metrics differ by the observer's name only)."""
    for act in (None, Actuator(torque_limit=0.2, viscous=2e-5, coulomb=5e-5)):
        a = kalman_observer(DESIGN, Sensing(observer="kalman"), act)
        b = kalman_observer(DESIGN, Sensing(observer="kalman_lag"), act)
        assert b.lag_bandwidth_hz is None and b.n_design == DESIGN.n_x
        for f in ("Ad", "Bd", "Cm", "L", "Q", "R"):
            np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)
    plant = LAB.replace(bandwidth_hz=None).plant(DESIGN)
    a = evaluate(PathFollowingSampled(law, DESIGN), LabSetup(bandwidth_hz=None).plant(DESIGN), 0.3, design_arm=DESIGN)
    b = evaluate(PathFollowingSampled(law, DESIGN), plant, 0.3, design_arm=DESIGN)
    for k in SIGNALS:
        np.testing.assert_array_equal(getattr(b, k), getattr(a, k), err_msg=k)
    assert b.metrics["observer"] == "kalman_lag"
    K = law.K
    assert sampled_loop_spectral_radius(plant.arm, DESIGN, K, plant.sensing, plant.actuator) == \
        sampled_loop_spectral_radius(plant.arm, DESIGN, K, dataclasses.replace(plant.sensing, observer="kalman"),
                                     plant.actuator)


def test_the_augmented_model_is_the_exact_hold_discretisation():
    """``[x; tau_a]`` one sample on under a held command, against a tight adaptive integration of
    ``x' = A x + B tau_a``, ``tau_a' = w (u - tau_a)`` (rtol 1e-12: agreement to ~1e-10 of the state,
    asserted at 1e-8). The lag is no disturbance in the filter (process noise 0): its gain row is 0."""
    obs = kalman_observer(DESIGN, Sensing(observer="kalman_lag"), LAG)
    n, w, dt = DESIGN.n_x, 2 * math.pi * 200.0, 1e-3
    assert obs.lag_bandwidth_hz == 200.0 and obs.n_design == n and obs.Ad.shape == (n + 1, n + 1)
    assert np.all(obs.L[-1] == 0.0) and obs.Q[-1, -1] == 0.0
    rng = np.random.default_rng(1)
    for _ in range(3):
        x0, u = rng.standard_normal(n + 1), float(rng.standard_normal())

        def rhs(t, z):
            return np.r_[DESIGN.A @ z[:n] + DESIGN.B[:, 0] * z[n], w * (u - z[n])]

        ref = solve_ivp(rhs, (0.0, dt), x0, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        assert np.max(np.abs(obs.predict(x0, u) - ref)) < 1e-8 * np.max(np.abs(ref))
    # its design block is the design model's own discretisation (the lag adds an input path only)
    np.testing.assert_allclose(obs.Ad[:n, :n], zoh(DESIGN.A, DESIGN.B, dt)[0], rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------ the runner
# Both routes agree bit for bit with "kalman_lag": tests/test_evaluate_routes.py (test_path_following,
# test_mpc, parametrized over the observer).


def test_the_estimate_is_exact_on_its_own_model_and_kalman_s_is_not(law):
    """The plant is the filter's model: the linear design arm behind the 200 Hz lag, exact encoder,
    no noise, no saturation or friction, the filter started at the plant's rest state. The estimate
    the law reads (recorded in ``command``) then differs from the true state by the runner's
    integration alone: RK4 at ``omega_max h <= 0.1`` (the lag's w = 1257 rad/s the fastest), relative
    error <= 0.1^5/120 ~ 1e-7 per step, 13 steps a sample: <= ~1e-6 of the state per sample, which the
    correction does not let accumulate (asserted: 1e-6 of each state's peak; measured 4e-9). ``"kalman"``
    predicts with the command, as if the torque had no lag (time constant 0.8 ms, most of the 1 ms
    sample): its velocity estimates miss by a few percent of their peak (measured 5e-2, asserted > 1e-2)."""
    class Recorded(PathFollowingSampled):
        def command(self, m):
            self.xs.append(m.x.copy())
            return super().command(m)

    err = {}
    for obs in ("kalman", "kalman_lag"):
        ctl = Recorded(law, DESIGN)
        ctl.xs = []
        ev = evaluate(ctl, EvaluationPlant(DESIGN, LAG, Sensing(observer=obs), "linear"), 0.5, design_arm=DESIGN)
        X = np.array(ctl.xs).T
        assert X.shape == ev.x.shape
        err[obs] = np.max(np.abs(X - ev.x), axis=1) / np.max(np.abs(ev.x), axis=1)
    assert np.all(err["kalman_lag"] < 1e-6), err
    assert np.max(err["kalman"][:3]) > 1e-2, err  # the velocities (the first three states)


# ------------------------------------------------------------------------------ the loop
def test_loop_matrix_propagates_the_runners_linear_run(law):
    """StateFeedback + "kalman_lag" on the evaluation arm (4 appended modes, damping 0.005) behind the
    200 Hz amplifier with viscous friction, from a deflected tip: the matrix's powers are the runner's
    linear run's tip. Tolerance as tests/test_paper_claims.py: the runner's RK4 steps keep a relative
    error <= 1e-7 each, 13 per sample, 500 samples: <= 1e-3 of the response, linearly accumulated. (The
    appended modes take the exact step with the torque linear over each RK4 step, a second-order error
    in the lag's exponential torque: up to 3.4e-3 of their own peaks here, 16x less at a 4x finer
    step; they carry a small share of the tip, whose error is 8e-5 of its peak.) The filter's loop
    state has the lag's entry (``n + 1``), starting at 0 as in the runner."""
    from flexopt.evaluate import StateFeedback

    arm, K = evaluation_arm(damping_ratio=0.005), law.K
    act = Actuator(None, 200.0, 2e-5)
    sen = Sensing(1000.0, None, 0.0, observer="kalman_lag")
    x0 = tip_deflected(arm)
    run = evaluate(StateFeedback(K, 0.0), EvaluationPlant(arm, act, sen, "linear"), 0.5, design_arm=DESIGN, x0=x0)
    M = state_feedback_loop_matrix(arm, DESIGN, K, sen, act)
    n, m = arm.n_x, DESIGN.n_x + 1
    assert M.shape == (n + 1 + m + 1,) * 2
    Z = np.empty((M.shape[0], run.t.size))
    Z[:, 0] = np.r_[x0, 0.0, np.zeros(m), 0.0]
    for k in range(1, run.t.size):
        Z[:, k] = M @ Z[:, k - 1]
    # the tip (with the amplifier's torque through the appended modes' feedthrough) over the run
    tip = (arm.C[0] - act.viscous * arm.D[0, 0] * np.eye(n)[0]) @ Z[:n] + arm.D[0, 0] * Z[n]
    assert np.max(np.abs(tip - run.y)) < 1e-3 * np.max(np.abs(run.y))
    # the kalman filter's loop is another one (its matrix has no lag entry in the filter)
    sk = Sensing(1000.0, None, 0.0, observer="kalman")
    assert state_feedback_loop_matrix(arm, DESIGN, K, sk, act).shape == (M.shape[0] - 1,) * 2


def test_knowing_the_lag_stabilises_the_one_percent_arm_not_the_half_percent_one(law):
    """docs/design-notes.md's radii (lab sensing: 2^20 counts, 10 um tip noise, q = 1e-4, the 200 Hz
    amplifier with viscous friction; gain (30)): at damping 0.01 "kalman" is marginally unstable and
    "kalman_lag" stable; at 0.005 both unstable, "kalman_lag" less so, its least stable mode the second
    appended one (731 rad/s) instead of the first (381 rad/s)."""
    K = law.K
    rho = {}
    for zeta in (0.005, 0.01):
        for obs in ("kalman", "kalman_lag"):
            p = LabSetup(damping_ratio=zeta, observer=obs).plant(DESIGN, torque_limit=0.2)
            rho[zeta, obs] = least_stable_mode(state_feedback_loop_matrix(p.arm, DESIGN, K, p.sensing, p.actuator),
                                               p.sensing.dt)
    assert rho[0.01, "kalman_lag"]["spectral_radius"] < 1.0 < rho[0.01, "kalman"]["spectral_radius"]
    assert 1.0 < rho[0.005, "kalman_lag"]["spectral_radius"] < rho[0.005, "kalman"]["spectral_radius"]
    assert rho[0.005, "kalman"]["frequency_rad_s"] == pytest.approx(385.4, rel=0.01)
    assert rho[0.005, "kalman_lag"]["frequency_rad_s"] == pytest.approx(745.3, rel=0.01)


def test_kalman_lag_without_a_lag_says_so_in_the_summary(law):
    """The option on an ideal amplifier (no ``bandwidth_hz``) is the ``"kalman"`` filter
    (test_without_a_lag_it_is_kalman): the problem's summary warns instead of reporting a filter the run
    did not have."""
    from flexopt.evaluate.problem import run_evaluation

    for table, warned in (({"sensing": {"observer": "kalman_lag"}}, True),
                          ({"sensing": {"observer": "kalman_lag"}, "actuator": {"bandwidth_hz": 200.0}}, False)):
        req = read_evaluate(TableReader({**table, "duration": 0.02}, "evaluate"), DESIGN, "path")
        summary = {"warnings": []}
        run_evaluation(req, law, summary, {})
        assert summary["evaluation"]["observer"] == "kalman_lag"
        assert any("'kalman_lag' on an actuator without a lag" in w for w in summary["warnings"]) == warned
