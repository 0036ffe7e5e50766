"""The sampled loop's spectral radius with the amplifier's lag, against the runner's own growth."""

import numpy as np

from flexopt import FlexibleArm
from flexopt.evaluate import Actuator, EvaluationPlant, Sensing, StateFeedback, evaluate, evaluation_arm
from flexopt.evaluate import sampled_loop_spectral_radius
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller


def _gain30():
    spec = PathSpec(exosystem=decaying_step_path(-0.35, 20.0), timing=SmoothTiming(speed=0.2, k=10.0), lqr="eq30",
                    duration=1.0, output="tip")
    return design_path_controller(spec, FlexibleArm()).K


def test_lagged_loop_growth_matches_the_runner():
    """Gain (30) with a Kalman filter on the evaluation arm (4 appended modes, damping 0.005) behind a
    200 Hz amplifier: the linear sampled loop's spectral radius rho predicts the runner's growth per
    second, rho^1000, from a small initial deflection (no noise, exact encoder, linear model: the
    runner integrates exactly the loop the matrix describes). The envelope is read as the peak over
    0.5 s windows 2.5 s apart: the dominant pair's growth, the decaying others below 1e-3 of it by
    then and the window's peak within one period of the dominant mode's true envelope, ~2 % over the
    2.5 s span — so 5 % on the rate. Without the lag the same loop is stable: the lag is what tips it."""
    nom, K = FlexibleArm(), _gain30()
    arm = evaluation_arm(nom, damping_ratio=0.005)
    sen, act = Sensing(observer="kalman"), Actuator(bandwidth_hz=200.0)
    rho = sampled_loop_spectral_radius(arm, nom, K, sen, act)
    assert rho > 1.0 > sampled_loop_spectral_radius(arm, nom, K, sen)
    x0 = np.zeros(arm.n_x)
    x0[arm.n_q + 1] = 1e-6
    ev = evaluate(StateFeedback(K), EvaluationPlant(arm=arm, actuator=act, sensing=sen, model="linear"), 4.0,
                  design_arm=nom, x0=x0)
    y = np.abs(ev.y)
    a1, a2 = y[(ev.t > 1.0) & (ev.t < 1.5)].max(), y[(ev.t > 3.5) & (ev.t < 4.0)].max()
    measured = (a2 / a1) ** (1 / 2.5)
    assert abs(measured / rho ** 1000 - 1) < 0.05, (measured, rho ** 1000)


def test_an_ideal_actuator_changes_nothing():
    nom, K = FlexibleArm(), _gain30()
    arm = evaluation_arm(nom)
    sen = Sensing(observer="kalman")
    assert sampled_loop_spectral_radius(arm, nom, K, sen, Actuator(torque_limit=1.0)) == \
        sampled_loop_spectral_radius(arm, nom, K, sen)
