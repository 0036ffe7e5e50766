"""The evaluation runner's compiled route (the law, the quantisation, the noise, the observer and
the control interval in one CasADi function over blocks of samples) against its per-sample Python
route (``route="python"``, the reference), on the evaluation plant with every effect on: appended
modes, damping, amplifier lag and saturation, viscous and Coulomb friction, encoder, tip noise and
the Kalman filter (or the true state).

Equal means bit for bit. Both routes do the same floating-point operations in the same order on
the same samples: the interval is one CasADi function for both, the quantisation's rounding is exact
(``floor`` and an exact fraction), the laws' and the filter's products are summed left to right in
scalar arithmetic on both (:func:`flexopt.evaluate.controllers.ordered_dot`; no BLAS kernel, whose
summation order depends on the CPU), and the per-sample tables (references, path terms) are
computed by the same calls. A tolerance would not do: with a quantised encoder the loop is
discontinuous, a last-bit difference eventually moves a reading by one count, and from there the
runs differ by the quantisation's noise (a whole metric's worth on an unstable loop).
"""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate import (Actuator, EvaluationPlant, JointPDTracking, LabSetup, OpenLoop, PathFollowingSampled,
                              Sensing, StateFeedback, evaluate, evaluation_arm)
from flexopt.evaluate.controllers import compiled_law_of
from flexopt.evaluate.runner import FUSED_BLOCK
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.tracking import joint_reference
from flexopt.mpc import FastMPC, MPCSampled, MPCSpec, design_mpc
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller
from flexopt.plant import TransferFunctionPlant

DESIGN = FlexibleArm()
#: the laboratory plant of the Monte Carlo study (appended modes, 200 Hz amplifier, friction, 2^20-count
#: encoder, 10 um tip noise, Kalman filter)
LAB = LabSetup()
#: the signals compared
SIGNALS = ("y", "y_ref", "tau_cmd", "tau", "tip_deflection", "theta_meas", "y_meas", "x")


def _plant(torque_limit=None, **sensing):
    return LAB.replace(**sensing).plant(DESIGN, torque_limit=torque_limit)


def _both(make, plant, duration):
    a = evaluate(make(), plant, duration, design_arm=DESIGN, route="python")
    b = evaluate(make(), plant, duration, design_arm=DESIGN, route="compiled")
    return a, b


def _equal(a, b):
    for k in SIGNALS:
        np.testing.assert_array_equal(getattr(b, k), getattr(a, k), err_msg=k)
    assert a.metrics == b.metrics and a.status == b.status and a.warnings == b.warnings


@pytest.fixture(scope="module")
def tracking():
    plan = stable_inversion(TransferFunctionPlant.from_arm(DESIGN),
                            OutputPlan(tf=0.8, yf=-0.04, initial_conditions="rest", cancellation="finite"))
    t = np.linspace(0.0, 1.2, 1201)
    ref, _ = joint_reference(plan, DESIGN, t)
    f = plan.torque_function()
    return lambda: JointPDTracking(f.scalar, plan.yf, plan.output, ref, torque_array=f)


@pytest.fixture(scope="module")
def path():
    spec = PathSpec(exosystem=decaying_step_path(-0.04, 20.0), timing=SmoothTiming(speed=1.0, k=10.0), lqr="eq30",
                    duration=1.0, output="tip")
    c = design_path_controller(spec, DESIGN)
    return lambda: PathFollowingSampled(c, DESIGN)


@pytest.fixture(scope="module")
def mpc():
    ps = PathSpec(decaying_step_path(math.pi / 8, 20.0), SmoothTiming(2.0, 10.0), duration=0.4)
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0), DESIGN)
    return d


def test_tracking(tracking):
    """The joint PD on the encoder, across more than one block of the compiled route; "auto" takes
    the compiled route."""
    plant = _plant()
    a, b = _both(tracking, plant, 1.2)
    assert a.t.size > FUSED_BLOCK
    _equal(a, b)
    ctl = tracking()
    ctl.reset(plant.sensing.dt)
    assert compiled_law_of(ctl, a.t) is not None
    c = evaluate(tracking(), plant, 1.2, design_arm=DESIGN)
    _equal(a, c)


def test_tracking_from_an_offset_start(tracking):
    """A hub angle off the reference at the first sample: the PD's rate estimate starts at the second."""
    x0 = np.zeros(LAB.plant(DESIGN).arm.n_x)
    x0[LAB.plant(DESIGN).arm.n_q] = 1e-3
    plant = _plant()
    a = evaluate(tracking(), plant, 0.3, x0=x0, design_arm=DESIGN, route="python")
    b = evaluate(tracking(), plant, 0.3, x0=x0, design_arm=DESIGN, route="compiled")
    _equal(a, b)


@pytest.mark.parametrize("counts", [2.5, 3.5, -2.5, -3.5, 0.5, -0.5, 1024.5])
def test_encoder_ties_round_half_to_even(counts):
    """An arm at rest exactly half a count between two readings (the quotient a half-integer in
    floating point): both routes read the even count, as numpy.round."""
    plant = EvaluationPlant(DESIGN, sensing=Sensing(encoder_counts=4096))
    step = plant.sensing.encoder_step
    x0 = np.zeros(DESIGN.n_x)
    x0[DESIGN.n_q] = counts * step
    assert x0[DESIGN.n_q] / step == counts  # the tie is exact
    ctl = JointPDTracking(lambda t: 0.0, 0.0, None, lambda t: (0.0, 0.0), kp=0.0, kv=0.0)
    a = evaluate(ctl, plant, 0.01, x0=x0, route="python")
    b = evaluate(ctl, plant, 0.01, x0=x0, route="compiled")
    np.testing.assert_array_equal(a.theta_meas, np.full(a.t.size, step * np.round(counts)))
    _equal(a, b)


@pytest.mark.parametrize("observer", ["kalman", "kalman_lag", "full_state"])
def test_path_following(path, observer):
    """Kalman filter (with the amplifier's lag in its model or not) or the true state (an arm without
    appended modes: its coordinates are the design model's), through the 2^20-count encoder; the path
    clock (the reference) too."""
    plant = _plant(observer=observer)
    if observer == "full_state":
        plant = EvaluationPlant(DESIGN, plant.actuator, plant.sensing, plant.model)
    ca_, cb = path(), path()
    a = evaluate(ca_, plant, 1.0, design_arm=DESIGN, route="python")
    b = evaluate(cb, plant, 1.0, design_arm=DESIGN, route="compiled")
    _equal(a, b)
    np.testing.assert_array_equal(ca_.gamma, cb.gamma)


@pytest.mark.parametrize("observer", ["kalman", "kalman_lag"])
@pytest.mark.parametrize("robust", ["none", "disturbance"])
def test_mpc(mpc, robust, observer):
    """The MPC (nominal and robust fast form) deciding every 10 samples on the filter's estimate (its
    design-model part), the inner law compiled between its decisions, saturating amplifier: the same
    moves and statuses."""
    plant = _plant(torque_limit=0.2, observer=observer)

    def make():
        return MPCSampled(mpc, FastMPC(mpc, robust=robust), y_final=math.pi / 8)

    ca_, cb = make(), make()
    a = evaluate(ca_, plant, 0.4, design_arm=DESIGN, route="python")
    b = evaluate(cb, plant, 0.4, design_arm=DESIGN, route="compiled")
    _equal(a, b)
    assert [(s.status, s.accel) for s in ca_.steps] == [(s.status, s.accel) for s in cb.steps]
    np.testing.assert_array_equal(ca_.gamma, cb.gamma)
    assert a.metrics["mpc_steps"] == 41


def test_state_feedback_with_a_reference():
    """StateFeedback on the true state with a reference, from a deflected start."""
    K = design_path_controller(PathSpec(exosystem=decaying_step_path(-0.04, 20.0), timing=SmoothTiming(1.0),
                                        lqr="eq30", duration=1.0, output="tip"), DESIGN).K
    plant = EvaluationPlant(DESIGN, Actuator(bandwidth_hz=200.0, viscous=2e-5, coulomb=5e-5),
                            Sensing(encoder_counts=2**20, tip_noise_m=1e-5, observer="full_state"))
    x0 = np.zeros(DESIGN.n_x)
    x0[DESIGN.n_q + 1] = 1e-3

    def make():
        return StateFeedback(K, 0.0, x_ref=lambda t: np.full(DESIGN.n_x, 1e-4 * math.sin(5 * t)))

    a = evaluate(make(), plant, 0.6, x0=x0, route="python")
    b = evaluate(make(), plant, 0.6, x0=x0, route="compiled")
    _equal(a, b)


@pytest.mark.parametrize("kind", ["non-finite", "left_domain"])
def test_divergence_raises_the_same_error_at_the_same_sample(kind):
    """A torque that turns infinite at 0.7 s (past the first block), or a torque the nonlinear model's
    domain cannot take: the same error, message, time and state on both routes."""
    if kind == "non-finite":
        plant = EvaluationPlant(evaluation_arm(DESIGN), sensing=Sensing(encoder_counts=2**20, tip_noise_m=1e-5))
        ctl = OpenLoop(lambda t: 0.01 if t < 0.7 else math.inf, 0.0)
    else:
        plant = EvaluationPlant(DESIGN, Actuator(bandwidth_hz=200.0), Sensing(encoder_counts=2**20))
        ctl = OpenLoop(lambda t: 50.0, 0.0)
    errs = []
    for route in ("python", "compiled"):
        with pytest.raises(SimulationDivergedError) as exc:
            evaluate(ctl, plant, 1.0, route=route)
        errs.append(exc.value)
    a, b = errs
    assert str(a) == str(b) and a.t == b.t and a.status == b.status
    assert (a.state is None) == (b.state is None)
    if a.state is not None:
        np.testing.assert_array_equal(a.state, b.state)
    if kind == "non-finite":
        assert 0.7 < a.t < 0.72
        assert a.t * 1000 > FUSED_BLOCK


def test_a_subclass_that_changes_command_keeps_the_python_route(tracking):
    class Doubled(JointPDTracking):
        def command(self, m):
            return 2.0 * super().command(m)

    base = tracking()
    ctl = Doubled(base._torque, base.yf, base._reference, base.joint_reference)
    assert compiled_law_of(ctl, np.zeros(3)) is None
    plant = _plant(encoder_counts=None)
    a = evaluate(ctl, plant, 0.3, design_arm=DESIGN)
    b = evaluate(ctl, plant, 0.3, design_arm=DESIGN, route="python")
    np.testing.assert_array_equal(a.tau_cmd, b.tau_cmd)
    with pytest.raises(InvalidInputError, match="evaluate.route"):
        evaluate(ctl, plant, 0.3, route="compiled")
    with pytest.raises(InvalidInputError, match="evaluate.route"):
        evaluate(ctl, plant, 0.3, route="fast")


def test_an_override_the_compiled_law_does_not_see_keeps_the_python_route(path):
    """A ``command`` set on the instance, or a subclass changing the path clock's advance (which
    ``command`` calls and the compiled law reproduces, ``COMPILED_MIRRORS``), keeps the per-sample
    route, so ``"auto"`` runs the law ``command`` runs."""
    ctl = path()
    orig = ctl.command
    ctl.command = lambda m: 2.0 * orig(m)
    assert compiled_law_of(ctl, np.zeros(3)) is None

    base = path()

    class SlowClock(PathFollowingSampled):
        def _advance(self):
            g, v = self._advanced(*self._z)
            self._z = np.array([g, 0.5 * v])

    slow = SlowClock(base._controller, DESIGN)
    assert compiled_law_of(slow, np.zeros(3)) is None
    plant = _plant(encoder_counts=None)
    a = evaluate(SlowClock(base._controller, DESIGN), plant, 0.2, design_arm=DESIGN)
    b = evaluate(SlowClock(base._controller, DESIGN), plant, 0.2, design_arm=DESIGN, route="python")
    _equal(a, b)
    same = path()
    same.reset(1e-3)
    assert compiled_law_of(same, np.zeros(3)) is not None  # the class itself stays compiled


@pytest.mark.parametrize("kind", ["path", "mpc"])
def test_a_gain_for_another_arm_is_refused_with_the_field(path, mpc, kind):
    """A law designed on the 6-state IST arm, its observer on a 10-state model (design_arm): refused
    before the run (field ``design_arm``), on either route, instead of reading the first 6 entries."""
    ctl = path() if kind == "path" else MPCSampled(mpc)
    assert ctl.state_size == DESIGN.n_x
    for route in ("python", "compiled"):
        with pytest.raises(InvalidInputError, match="design_arm"):
            evaluate(ctl, _plant(), 0.1, design_arm=FlexibleArm(elements=2), route=route)


def test_the_filter_summed_left_to_right_is_the_filter():
    """correct/predict in their fixed order against the matrix expressions: equal to a few ulps of
    the terms summed (each entry a sum of <= 6 products: |error| <= 6 eps sum |terms|)."""
    from flexopt.evaluate import kalman_observer

    obs = kalman_observer(DESIGN, LAB.plant(DESIGN).sensing)
    rng = np.random.default_rng(3)
    eps = np.finfo(float).eps
    for _ in range(20):
        xp, z, u = rng.standard_normal(DESIGN.n_x), rng.standard_normal(2), float(rng.standard_normal())
        r = z - obs.Cm @ xp
        bound = 6 * eps * (np.abs(xp) + np.abs(obs.L) @ (np.abs(z) + np.abs(obs.Cm) @ np.abs(xp))) * 2
        assert np.all(np.abs(obs.correct(xp, z) - (xp + obs.L @ r)) <= bound)
        bound = 6 * eps * (np.abs(obs.Ad) @ np.abs(xp) + np.abs(obs.Bd[:, 0] * u)) * 2
        assert np.all(np.abs(obs.predict(xp, u) - (obs.Ad @ xp + obs.Bd[:, 0] * u)) <= bound)
