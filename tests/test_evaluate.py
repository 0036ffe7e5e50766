"""The evaluation layer (flexopt.evaluate): the sampled runner against tight adaptive integration
and closed forms, the sampled loop's spectral radius against an independent construction and
against the simulated loop, the actuator, the sensing, the metrics and the input errors."""

import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.signal import lsim

from flexopt import FlexibleArm, InvalidInputError
from flexopt.evaluate import (Actuator, EvaluationPlant, JointPDTracking, OpenLoop, Sensing, StateFeedback, evaluate,
                              evaluation_arm, kalman_observer, sampled_loop_spectral_radius)
from flexopt.evaluate.observer import ENCODER_FLOOR_RAD, TIP_FLOOR_M
from flexopt.evaluate.runner import STEP_ACCURACY
from flexopt.evaluate.spec import COULOMB_SMOOTHING_RAD_S
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.tracking import joint_reference, reference_tracking
from flexopt.pathfollow import LQRWeights, lqr_gain
from flexopt.plant import TransferFunctionPlant
from flexopt.simulate import simulate

DESIGN = FlexibleArm()
P = DESIGN.params
#: rigid-body inertia about the hub: hub + uniform link, (r+L)^3 - r^3 over 3 (no tip mass)
J0 = P.hub_inertia + P.rho_a * ((P.hub_radius + P.link_length) ** 3 - P.hub_radius**3) / 3.0
#: tight adaptive reference integration (solve_ivp DOP853)
TIGHT = dict(rtol=1e-10, atol=1e-13)

BUMP_AMPLITUDE, BUMP_WIDTH = 0.05, 0.03  # [N m], [s]: one raised-cosine cycle, rings both design modes


def _bump(t):
    return BUMP_AMPLITUDE * 0.5 * (1.0 - math.cos(2.0 * math.pi * t / BUMP_WIDTH)) if 0.0 <= t < BUMP_WIDTH else 0.0


def _zero(t):
    return 0.0


def _step(rate_hz, arm=DESIGN, w_extra=0.0):
    """The documented fixed step: ``omega_max h <= STEP_ACCURACY`` within each control interval."""
    dt = 1.0 / rate_hz
    w = max(float(np.max(arm.design_model().natural_frequencies())), w_extra)
    return dt / math.ceil(dt * w / STEP_ACCURACY)


def _run(arm, torque=_bump, *, model="linear", rate_hz=1000.0, duration=0.5, actuator=Actuator(), x0=None,
         window_s=0.1, yf=0.0, **sensing):
    return evaluate(OpenLoop(torque, yf), EvaluationPlant(arm, actuator, Sensing(rate_hz=rate_hz, **sensing), model),
                    duration, x0=x0, window_s=window_s)


@pytest.fixture(scope="module")
def short_plan():
    """A rest/finite stable-inversion plan on the design arm, short enough for cheap runs."""
    return stable_inversion(TransferFunctionPlant.from_arm(DESIGN),
                            OutputPlan(tf=0.8, yf=-0.04, initial_conditions="rest", cancellation="finite"))


@pytest.fixture(scope="module")
def eq30():
    return lqr_gain(DESIGN.A, DESIGN.B, LQRWeights.eq30(DESIGN)).K


# ---------------------------------------------------------------------------- 1. integrator accuracy

@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("which", ["design", "evaluation"])
def test_open_loop_bump_matches_adaptive_integration(which, model):
    """A torque bump that rings every mode. At 1 kHz the step is h1 = 1/3000 s, at 2 kHz h2 = 1/4000 s
    (the documented rule). The design arm's error is RK4's, O(h^4): e(h1) = d / (1 - (h2/h1)^4) with
    d = |y(h1) - y(h2)| (Richardson). The appended modes take the torque linear over each step
    (error O(h^2) in the torque): there e(h1) <= d / (1 - (h2/h1)^2). The reference is ~1e-12 m
    accurate (checked against rtol 1e-12: 7e-13 m), far below both."""
    arm = DESIGN if which == "design" else evaluation_arm()
    r1 = _run(arm, model=model, rate_hz=1000.0)
    r2 = _run(arm, model=model, rate_hz=2000.0)
    ref = simulate(arm, r1.t, _bump, model=model, breakpoints=[BUMP_WIDTH], **TIGHT).tip
    e1 = np.max(np.abs(r1.y - ref))
    e2 = np.max(np.abs(r2.y[::2] - ref))
    d = np.max(np.abs(r1.y - r2.y[::2]))
    h1, h2 = _step(1000.0, arm), _step(2000.0, arm)
    assert (h1, h2) == pytest.approx((1 / 3000, 1 / 4000), rel=1e-12)
    order = 4 if which == "design" else 2
    assert e1 <= 1.2 * d / (1.0 - (h2 / h1) ** order), (e1, d)
    if which == "design":  # fourth order: the error ratio is (h1/h2)^4 = 3.16 (leading term, within 20 %)
        assert 0.8 * (h1 / h2) ** 4 <= e1 / e2 <= 1.2 * (h1 / h2) ** 4, e1 / e2
    # a priori: n steps of RK4's per-step phase error (w h)^5 / 120 in the fastest mode, on the
    # largest tip excursion (a loose bound; the Richardson one above is the tight check)
    w = float(np.max(DESIGN.natural_frequencies()))
    assert e1 <= (r1.t[-1] / h1) * (w * h1) ** 5 / 120.0 * np.max(np.abs(ref))


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("which", ["design", "evaluation"])
def test_open_loop_plan_matches_adaptive_integration(short_plan, which, model):
    """A real plan's torque is smooth and leaves (almost) no free vibration: RK4's local error
    h^5 x^(5) / 120 is set by the slow forced response; 1e-9 m is the absolute floor. The appended
    modes take the torque linear over each step, off by h^2 max|tau''| / 12 (~1e-8 N m here), which
    they see through their static tip compliance |D_tip| (they lie far above the plan's
    frequencies): the evaluation arm's error is within 10 x that."""
    arm = DESIGN if which == "design" else evaluation_arm()
    f = short_plan.torque_function()
    r = _run(arm, f.scalar, model=model, duration=1.0, yf=short_plan.yf)
    ref = simulate(arm, r.t, f.scalar, model=model, breakpoints=[short_plan.tf], **TIGHT).tip
    err = np.max(np.abs(r.y - ref))
    assert err <= 1e-9
    if which == "evaluation":
        t = np.linspace(0.0, short_plan.tf, 8001)
        tau2 = np.max(np.abs(np.gradient(np.gradient(short_plan.torque(t), t), t)))
        assert err <= 10.0 * _step(1000.0, arm) ** 2 * tau2 / 12.0 * abs(arm.D[0, 0]), err


# ---------------------------------------------------------------------------- 2. the exact case

def test_exact_plan_open_loop_on_the_design_model_follows_the_plan():
    """Rest/finite stable inversion on the design arm's own transfer function (its monomial error
    against the state space is ~1e-14): the planned output is the arm's exact response. What is
    left is the plan's round-off and RK4's error on a smooth forced response (no free vibration);
    1e-8 m is 3e-8 |yf|."""
    plan = stable_inversion(TransferFunctionPlant.from_arm(DESIGN),
                            OutputPlan(tf=2.7, yf=-0.35, initial_conditions="rest", cancellation="finite"))
    assert DESIGN.tf_accuracy() < 1e-12
    f = plan.torque_function()
    r = _run(DESIGN, f.scalar, duration=3.2, window_s=0.5, yf=plan.yf)
    assert np.max(np.abs(r.y - plan.output(r.t))) <= 1e-8
    assert abs(r.metrics["final_offset_m"]) <= 1e-8 and r.metrics["settle_time_s"] is not None


def test_joint_pd_with_exact_encoder_is_the_continuous_pd_delayed(short_plan):
    """JointPDTracking (exact encoder, raw backward difference of the tracking error) against the
    continuous PD of reference_tracking, from a perturbed hub angle (so the PD acts). Held over a
    sample, the command acts on average dt/2 late: kp e(t - dt/2) + kv e'(t - dt) (the backward
    difference is the error rate half a sample back, then held). To first order that is the
    continuous loop driven by du = -(dt/2) kp e' + kv dt (theta'' - theta_d''); its response
    dy (exact, scipy lsim of the linear closed loop) must be the sampled-minus-continuous difference.
    The neglected terms are second order, ~(w dt)^2 / 8 with w <= w2 = 233 rad/s: <= 0.7 % of dy;
    checked within 5 %."""
    kp, kv, T, dt = 4.0, 0.33, 1.0, 1e-3
    x0 = np.zeros(DESIGN.n_x)
    x0[DESIGN.n_q] = 1e-3  # hub angle [rad]
    cont = reference_tracking(short_plan, DESIGN, kp=kp, kv=kv, model="linear", duration=T, rate_hz=1000.0,
                              planning_arm=DESIGN, x0=x0)
    t = cont.sim.t
    ref, planned = joint_reference(short_plan, DESIGN, t)
    f = short_plan.torque_function()
    # velocity_filter_hz 1e6: the low-pass pole exp(-2 pi f dt) underflows to 0 (the raw difference)
    ctl = JointPDTracking(f.scalar, short_plan.yf, short_plan.output, ref, kp=kp, kv=kv, velocity_filter_hz=1e6)
    run = evaluate(ctl, EvaluationPlant(DESIGN, sensing=Sensing(rate_hz=1000.0), model="linear"), T, x0=x0,
                   window_s=0.5)
    np.testing.assert_allclose(run.t, t, rtol=0, atol=1e-12)

    x, tau = cont.sim.x, cont.sim.tau
    e_dot = np.array([ref(v)[1] for v in t]) - x[0]
    th_dd = DESIGN.A[0] @ x + DESIGN.B[0, 0] * tau
    th_dd_d = DESIGN.A[0] @ planned.x + DESIGN.B[0, 0] * np.array([f.scalar(v) for v in t])
    du = -(dt / 2) * kp * e_dot + kv * dt * (th_dd - th_dd_d)
    F = np.zeros((1, DESIGN.n_x))
    F[0, 0], F[0, DESIGN.n_q] = kv, kp
    _, dy, _ = lsim((DESIGN.A - DESIGN.B @ F, DESIGN.B, DESIGN.C[[0]], np.zeros((1, 1))), du, t)
    diff = run.y - cont.sim.tip
    assert np.max(np.abs(dy)) > 1e-6  # the sampling effect is there (~2e-5 m) ...
    assert np.max(np.abs(diff - dy)) <= 0.05 * np.max(np.abs(dy))  # ... and it is the half-sample delay


# ---------------------------------------------------------------------------- 3. Kalman, spectral radius

def _independent_loop(plant, design, K, sensing):
    """The sampled loop built another way: python-control's ZOH (c2d) and Kalman Riccati (dlqe),
    the current-estimate gain from its a priori covariance, and the loop closed by
    control.feedback of the plant (state [x, u_prev], output z = C x + D u_prev: measured before
    the new command acts) with the filter-and-gain law. States: [x, u_prev, xp]."""
    import control

    dt = sensing.dt
    sel = [1, 0]  # hub angle, tip
    pd = control.c2d(control.ss(plant.A, plant.B, plant.C[sel], plant.D[sel]), dt, "zoh")
    dd = control.c2d(control.ss(design.A, design.B, design.C[sel], np.zeros((2, 1))), dt, "zoh")
    Ad, Bd, Cm = dd.A, dd.B, dd.C
    step = sensing.encoder_step
    R = np.diag([max(step**2 / 12 if step else 0.0, ENCODER_FLOOR_RAD**2), max(sensing.tip_noise_m**2, TIP_FLOOR_M**2)])
    _, Pp, _ = control.dlqe(Ad, np.eye(design.n_x), Cm, sensing.process_noise * np.eye(design.n_x), R)
    L = Pp @ Cm.T @ np.linalg.inv(Cm @ Pp @ Cm.T + R)
    n = plant.n_x
    Aa = np.block([[pd.A, np.zeros((n, 1))], [np.zeros((1, n + 1))]])
    aug = control.ss(Aa, np.vstack([pd.B, [[1.0]]]), np.hstack([pd.C, pd.D]), np.zeros((2, 1)), dt)
    IL = np.eye(design.n_x) - L @ Cm
    law = control.ss((Ad + Bd @ K) @ IL, (Ad + Bd @ K) @ L, K @ IL, K @ L, dt)
    return control.feedback(aug, law, sign=+1).A


@pytest.mark.parametrize("sensing", [Sensing(observer="kalman"),
                                     Sensing(observer="kalman", rate_hz=500.0, encoder_counts=4096, tip_noise_m=1e-5)])
@pytest.mark.parametrize("zeta", [0.01, 0.0])
def test_spectral_radius_matches_an_independent_construction(eq30, zeta, sensing):
    """Both routes solve the same Riccati equation and form the same loop: they agree to the
    solvers' round-off (1e-9 is 1e5 eps; measured ~1e-15)."""
    arm = evaluation_arm(damping_ratio=zeta)
    rho = sampled_loop_spectral_radius(arm, DESIGN, eq30, sensing)
    M = _independent_loop(arm, DESIGN, eq30, sensing)
    assert rho == pytest.approx(np.max(np.abs(np.linalg.eigvals(M))), abs=1e-9)


def test_default_evaluation_arm_default_observer_eq30_is_stable(eq30):
    """The required property: path following's gain (eq30 LQR) with the default Kalman observer
    on the default evaluation arm (4 appended modes, 1 % damping) has a stable sampled loop, with
    the observer on the design model a design is made on and on the evaluation arm's own model
    (the runner's default design_arm, which carries the damping)."""
    sensing = Sensing(observer="kalman")
    arm = evaluation_arm()
    assert (sensing.rate_hz, sensing.encoder_counts, sensing.tip_noise_m) == (1000.0, None, 0.0)
    for design in (DESIGN, arm.design_model()):
        rho = sampled_loop_spectral_radius(arm, design, eq30, sensing)
        assert rho < 1.0, rho


class _Recording(StateFeedback):
    """StateFeedback that keeps the estimates it was given."""

    def reset(self, dt):
        super().reset(dt)
        self.xh = []

    def command(self, m):
        self.xh.append(m.x.copy())
        return super().command(m)


def _identified_radius(run, xh):
    """Spectral radius of the linear map fitted to the simulated loop (least squares, DMD) on the
    loop state [x_k, xh_{k-1}, u_{k-1}] (it determines the runner's [x_k, xp_k, u_{k-1}])."""
    S = np.vstack([run.x[:, 1:], xh[:, :-1], run.tau_cmd[None, :-1]])
    sc = np.max(np.abs(S), axis=1)[:, None]
    X0, X1 = S[:, :-1] / sc, S[:, 1:] / sc
    return float(np.max(np.abs(np.linalg.eigvals(X1 @ np.linalg.pinv(X0, rcond=1e-8)))))


@pytest.mark.parametrize("zeta", [0.01, 0.0])
def test_simulated_kalman_loop_is_the_sampled_loop(eq30, zeta):
    """StateFeedback with the Kalman filter on the evaluation arm (linear), from a perturbation the
    filter is not told of. (i) The simulated states are the independently built loop matrix's
    powers: RK4's local error per interval is <= 3 (w2 h)^5 / 120 ~ 7e-8 of the state and the loop
    keeps it for ~1/(1 - rho) ~ 700 samples, so <= 5e-5 of each state's range. (ii) The spectral
    radius of the map identified from the simulated samples is sampled_loop_spectral_radius (within
    1e-5: ~100 x the per-interval error, and 1 % of |rho - 1|). (iii) Without damping the loop is
    unstable and the simulated response grows."""
    arm = evaluation_arm(damping_ratio=zeta)
    sensing = Sensing(observer="kalman")
    rho = sampled_loop_spectral_radius(arm, DESIGN, eq30, sensing)
    x0 = np.zeros(arm.n_x)
    q = arm.n_q
    x0[0], x0[3], x0[q], x0[q + 1], x0[q + 3] = 1e-2, 1e-3, 2e-3, 1e-4, 1e-5  # theta', r1', theta, eta1, r1
    ctl = _Recording(eq30)
    run = evaluate(ctl, EvaluationPlant(arm, sensing=sensing, model="linear"), 1.0, design_arm=DESIGN, x0=x0,
                   window_s=0.5)
    M = _independent_loop(arm, DESIGN, eq30, sensing)
    s = np.concatenate([x0, np.zeros(M.shape[0] - arm.n_x)])
    X = np.empty((arm.n_x, run.t.size))
    for k in range(run.t.size):
        X[:, k] = s[:arm.n_x]
        s = M @ s
    err = np.max(np.abs(run.x - X), axis=1) / np.max(np.abs(X), axis=1)
    assert np.all(err <= 5e-5), err
    assert _identified_radius(run, np.array(ctl.xh).T) == pytest.approx(rho, abs=1e-5)
    if zeta == 0.0:
        assert rho > 1.0 + 1e-4
        norm = np.linalg.norm(run.x, axis=0)
        assert np.max(norm[-100:]) > np.max(norm[300:400])  # the last 0.1 s against 0.3-0.4 s
    else:
        assert rho < 1.0


# ---------------------------------------------------------------------------- 4. actuator

def test_saturation_clips_and_counts_the_saturated_samples():
    """2e-3 sin(2 pi t) against a 1e-3 limit at 1 kHz: |command| > limit exactly where
    |sin| > 1/2, i.e. k/1000 in (1/12, 5/12) or (7/12, 11/12): 333 + 333 samples. The arm sees the
    clipped torque: against the tight integration of clip(u) (breakpoints at the clip times; the
    kinks inside a step cost RK4 its order there, 1e-6 of the excursion allows for it)."""
    lim = 1e-3

    def u(t):
        return 2e-3 * math.sin(2.0 * math.pi * t)

    r = _run(DESIGN, u, duration=1.0, actuator=Actuator(torque_limit=lim))
    count = sum(1 for k in range(1001) if 1000 / 12 < k < 5000 / 12 or 7000 / 12 < k < 11000 / 12)
    assert count == 666
    assert r.metrics["saturated_time_s"] == pytest.approx(count * 1e-3, rel=1e-12)
    assert np.all(np.abs(r.tau) <= lim) and r.metrics["peak_torque"] == pytest.approx(lim, rel=1e-15)
    assert r.metrics["peak_command"] == pytest.approx(2e-3, rel=1e-12)  # k = 250: sin(pi/2) = 1
    np.testing.assert_array_equal(r.tau, np.clip(r.tau_cmd, -lim, lim))
    ref = simulate(DESIGN, r.t, lambda t: min(max(u(t), -lim), lim), breakpoints=[1 / 12, 5 / 12, 7 / 12, 11 / 12],
                   **TIGHT).tip
    assert np.max(np.abs(r.y - ref)) <= 1e-6 * np.max(np.abs(ref))


def test_first_order_lag_step_response():
    """tau' = 2 pi f (u - tau) from tau(0) = 0: tau = u (1 - exp(-2 pi f t)). RK4 on y' = -l y
    multiplies by its stability polynomial R(-l h) = sum_{j<=4} (-l h)^j / j! per step, exactly
    (a linear ODE): tau_k = u (1 - R^(k dt / h)), to round-off. Its error against the exponential,
    n (l h)^5 / 120 exp(-l t) to leading order, peaks at l t = 1 at (l h)^4 / (120 e), times
    exp(l h) <= 1.11 from the next order; l h <= 0.1 by the step rule."""
    u0, f = 1e-3, 100.0
    lam = 2.0 * math.pi * f
    r = _run(DESIGN, lambda t: u0, duration=0.1, window_s=0.05, actuator=Actuator(bandwidth_hz=f))
    h = _step(1000.0, DESIGN, lam)
    lh = lam * h
    assert lh <= STEP_ACCURACY
    R = sum((-lh) ** j / math.factorial(j) for j in range(5))
    np.testing.assert_allclose(r.tau, u0 * (1.0 - R ** np.round(r.t / h)), rtol=0, atol=1e-13 * u0)
    err = np.max(np.abs(r.tau - u0 * (1.0 - np.exp(-lam * r.t))))
    assert err <= math.exp(lh) * u0 * lh**4 / (120.0 * math.e), err / u0
    assert r.tau[0] == 0.0 and np.all(r.tau_cmd == u0)


def test_viscous_friction_on_a_spinning_arm():
    """A rigidly spinning arm (theta' = 0.5 rad/s) with viscous hub friction c = 2 J0 and no torque.
    (i) The same ODE by solve_ivp with the friction as a feedback law: RK4's n (w2 h)^5 / 120 phase
    error on the state's size. (ii) Angular momentum H = (M q')_0 obeys H' = -c theta' exactly:
    H + c theta is constant (RK4 error). (iii) On average the rigid inertia sets the decay:
    J0 theta'' = -c theta', so log H falls at c / J0 = 2 /s (the elastic modes' share of the hub
    velocity, ~ (c / J0) / w1 = 4 % at the start, averages out: within 2 %)."""
    c, w0, T = 2.0 * J0, 0.5, 1.0
    x0 = np.zeros(DESIGN.n_x)
    x0[0] = w0
    r = _run(DESIGN, _zero, duration=T, x0=x0, actuator=Actuator(viscous=c))
    ref = simulate(DESIGN, r.t, None, lambda t, x: -c * x[0], x0=x0, **TIGHT)
    h = _step(1000.0)
    bound = (T / h) * (float(np.max(DESIGN.natural_frequencies())) * h) ** 5 / 120.0 * w0
    assert np.max(np.abs(r.x - ref.x)) <= bound
    n = DESIGN.n_q
    H = (DESIGN.M @ r.x[:n])[0]
    assert DESIGN.M[0, 0] == pytest.approx(J0, rel=1e-12)
    assert np.max(np.abs(H + c * r.x[n] - J0 * w0)) <= bound * J0
    rate = -np.polyfit(r.t, np.log(H), 1)[0]
    assert rate == pytest.approx(c / J0, rel=0.02)


def test_coulomb_friction_stops_a_spinning_arm():
    """Coulomb friction 0.02 N m (smoothed by tanh(theta' / 1e-3 rad/s)) on the arm spinning at
    0.5 rad/s. While theta' >> 1e-3 rad/s the friction is the constant -0.02 N m: H = H0 - f t
    exactly; the rigid body would stop at t* = J0 w0 / f = 0.16 s (the hub, lighter than the link,
    sticks a little earlier and the link rings on it). Stuck, the smoothed friction is a hub damper
    f / 1e-3 = 20 N m s/rad whose rate 20 (M^-1)_00 ~ 2e4 /s the fixed step must resolve (it did
    not: the step rule only knew the modes and the hub chattered, 2e-3 rad/s off). Against
    solve_ivp of the same ODE: the a priori RK4 bound of the viscous case."""
    fc, w0, T = 0.02, 0.5, 0.3
    x0 = np.zeros(DESIGN.n_x)
    x0[0] = w0
    r = _run(DESIGN, _zero, duration=T, x0=x0, actuator=Actuator(coulomb=fc))
    ref = simulate(DESIGN, r.t, None, lambda t, x: -fc * np.tanh(x[0] / COULOMB_SMOOTHING_RAD_S), x0=x0, **TIGHT)
    h = _step(1000.0)
    bound = (T / h) * (float(np.max(DESIGN.natural_frequencies())) * h) ** 5 / 120.0 * w0
    assert np.max(np.abs(r.x - ref.x)) <= bound
    H = (DESIGN.M @ r.x[:DESIGN.n_q])[0]
    sliding = r.t < r.t[np.argmax(r.x[0] < 0.05)]  # tanh(50) = 1 - 7e-44: the friction is fc there
    assert r.t[sliding][-1] > 0.1
    assert np.max(np.abs(H[sliding] - (J0 * w0 - fc * r.t[sliding]))) <= 1e-9 * J0 * w0
    # stopped: the hub creeps within the smoothing band only (the link still rings on a held hub)
    assert np.max(np.abs(r.x[0][r.t > J0 * w0 / fc + 0.05])) < 2.65e-3


def test_coulomb_smoothing_documented_value():
    """coulomb * tanh(theta' / 1e-3): within 1 % of coulomb * sign(theta') from 2.65e-3 rad/s on
    (tanh(2.6467) = 0.99)."""
    assert COULOMB_SMOOTHING_RAD_S == 1e-3
    act = Actuator(coulomb=2.0)
    for v in (2.65e-3, 1e-2, 1.0):
        assert abs(act.friction(v) + 2.0) <= 0.01 * 2.0 and abs(act.friction(-v) - 2.0) <= 0.01 * 2.0
    assert abs(act.friction(2.6e-3) + 2.0) > 0.01 * 2.0
    assert Actuator(viscous=0.3).friction(2.0) == pytest.approx(-0.6, rel=1e-15)


# ---------------------------------------------------------------------------- 5. sensing

def test_encoder_quantises_the_hub_angle_appended_modes_included():
    counts = 1000
    arm = evaluation_arm()
    r = _run(arm, encoder_counts=counts)
    step = 2.0 * math.pi / counts
    true = arm.C[1] @ r.x + arm.D[1, 0] * r.tau  # the hub angle the encoder reads (with the bank)
    n = r.theta_meas / step
    np.testing.assert_allclose(n, np.round(n), rtol=0, atol=1e-9)
    assert np.all(np.abs(r.theta_meas - true) <= step / 2 * (1 + 1e-9))
    assert np.ptp(np.round(n)) >= 5  # the bump turns the hub several counts
    plain = _run(arm)
    np.testing.assert_array_equal(r.y, plain.y)  # open loop: the reading changes nothing


def test_tip_noise_is_seeded_white_with_the_stated_std_and_metrics_use_the_true_tip():
    """N = 1001 samples: the sample std is within 5 sigma of the stated one (its std is
    sigma / sqrt(2 N)), the mean within 5 sigma / sqrt(N), the lag-1 correlation within 5 / sqrt(N)."""
    sigma = 1e-4
    a = _run(DESIGN, duration=1.0, tip_noise_m=sigma, seed=3)
    b = _run(DESIGN, duration=1.0, tip_noise_m=sigma, seed=3)
    c = _run(DESIGN, duration=1.0, tip_noise_m=sigma, seed=4)
    clean = _run(DESIGN, duration=1.0)
    np.testing.assert_array_equal(a.y_meas, b.y_meas)
    assert np.max(np.abs(a.y_meas - c.y_meas)) > sigma
    noise = a.y_meas - a.y
    N = noise.size
    assert abs(np.std(noise) / sigma - 1.0) <= 5.0 / math.sqrt(2 * N)
    assert abs(np.mean(noise)) <= 5.0 * sigma / math.sqrt(N)
    assert abs(np.corrcoef(noise[:-1], noise[1:])[0, 1]) <= 5.0 / math.sqrt(N)
    np.testing.assert_array_equal(a.y, clean.y)
    assert a.metrics == clean.metrics


# ---------------------------------------------------------------------------- 6. metrics

def _mode1_start(arm, tip_amplitude, rigid_tip):
    """Rest at the first elastic mode's shape (tip excursion tip_amplitude) on a rigid offset
    (tip rigid_tip): the free response is that one mode alone, in closed form."""
    w2, Phi = eigh(arm.K, arm.M)
    phi, w = Phi[:, 1], math.sqrt(w2[1])
    n = arm.n_q
    ct = arm.C[0, n:]
    phi = phi * tip_amplitude / (ct @ phi)
    q0 = phi.copy()
    q0[0] += rigid_tip / (P.hub_radius + P.link_length)
    x0 = np.concatenate([np.zeros(n), q0])
    return x0, phi, w


def _closed_form(t, zeta, w, amplitude):
    wd = w * math.sqrt(1.0 - zeta**2)
    return amplitude * np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))


def test_metrics_of_a_decaying_mode():
    """One damped mode (5 %) ringing on a rigid offset: y = y_s + a exp(-z w t)(cos wd t + ...).
    The metrics from the runner equal those of the closed form at the samples; mode 1 at
    h = 1/3000 s errs by n (w1 h)^5 / 120 ~ 5e-8 of a = 5e-11 m: 1e-9 m."""
    zeta, a, ys, band = 0.05, 1e-3, 0.02, 1e-4
    arm = FlexibleArm(damping_ratio=zeta)
    x0, phi, w = _mode1_start(arm, a, ys)
    f = 2 * zeta * w * arm.M @ phi  # the mode is a mode of the damped arm (modal damping)
    np.testing.assert_allclose(arm.Cd @ phi, f, rtol=0, atol=1e-10 * np.max(np.abs(f)))
    ctl = OpenLoop(_zero, ys, reference=lambda t: np.full(np.shape(t), ys))
    r = evaluate(ctl, EvaluationPlant(arm, model="linear"), 1.5, x0=x0, window_s=0.5, settle_band_m=band)
    y = ys + _closed_form(r.t, zeta, w, a)
    np.testing.assert_allclose(r.y, y, rtol=0, atol=1e-9)
    last = r.t >= 1.0 - 1e-12
    out = np.nonzero(np.abs(y - ys) > band)[0]
    assert np.min(np.abs(np.abs(y - ys) - band)) > 1e-8  # no sample near the band's edge
    m = r.metrics
    assert m["final_offset_m"] == pytest.approx(np.mean(y[last]) - ys, abs=1e-9)
    assert m["residual_vibration_m"] == pytest.approx(np.max(np.abs(y[last] - np.mean(y[last]))), abs=1e-9)
    assert m["settle_time_s"] == pytest.approx(r.t[out[-1] + 1], abs=1e-12)
    assert 0.8 < m["settle_time_s"] < 1.0  # exp(-z w t) a = band at t = ln(10) / (z w) = 0.94 s
    assert m["max_tracking_error_m"] == pytest.approx(a, abs=1e-9)  # at t = 0
    eta1 = phi[1] * _closed_form(r.t, zeta, w, 1.0)
    assert m["max_deflection_m"] == pytest.approx(np.max(np.abs(eta1)), abs=1e-9)
    assert m["deflection_ratio"] == pytest.approx(m["max_deflection_m"] / P.link_length, rel=1e-12)
    assert m["peak_torque"] == m["peak_command"] == 0.0 and m["saturated_time_s"] == 0.0
    assert r.warnings == ()
    assert (m["window_s"], m["duration_s"], m["rate_hz"], m["observer"], m["model"]) == (0.5, 1.5, 1000.0, None,
                                                                                          "linear")


def test_settle_time_none_outside_the_band_zero_inside_and_the_deflection_warning():
    x0, phi, _ = _mode1_start(DESIGN, 1e-3, 0.0)
    ringing = _run(DESIGN, _zero, duration=0.3, x0=x0)  # undamped: never settles
    assert ringing.metrics["settle_time_s"] is None
    quiet = _run(DESIGN, _zero, duration=0.3, x0=x0 * 0.05)  # 5e-5 m < the 1e-4 m band throughout
    assert quiet.metrics["settle_time_s"] == 0.0
    # a tip deflection of 6 % of the 0.5 m link (linear model: no domain limit)
    eta1_per_tip = abs(phi[1]) / 1e-3  # the mode's tip deflection per metre of tip excursion
    x0, phi, _ = _mode1_start(DESIGN, 0.06 * P.link_length / eta1_per_tip, 0.0)
    r = _run(DESIGN, _zero, duration=0.3, x0=x0)
    assert r.metrics["deflection_ratio"] == pytest.approx(0.06, rel=1e-6)
    assert len(r.warnings) == 1 and "link length" in r.warnings[0]
    assert ringing.warnings == ()


# ---------------------------------------------------------------------------- 7. input errors

def _field(exc_info):
    return exc_info.value.field


@pytest.mark.parametrize("kwargs, field", [
    (dict(torque_limit=-1.0), "actuator.torque_limit"),
    (dict(torque_limit=float("nan")), "actuator.torque_limit"),
    (dict(bandwidth_hz=0.0), "actuator.bandwidth_hz"),
    (dict(viscous=-0.1), "actuator.viscous"),
    (dict(coulomb=float("inf")), "actuator.coulomb"),
])
def test_bad_actuator(kwargs, field):
    with pytest.raises(InvalidInputError) as e:
        Actuator(**kwargs)
    assert _field(e) == field


@pytest.mark.parametrize("kwargs, field", [
    (dict(rate_hz=0.0), "sensing.rate_hz"),
    (dict(encoder_counts=1), "sensing.encoder_counts"),
    (dict(encoder_counts=100.5), "sensing.encoder_counts"),
    (dict(tip_noise_m=-1e-3), "sensing.tip_noise_m"),
    (dict(seed=-1), "sensing.seed"),
    (dict(observer="luenberger"), "sensing.observer"),
    (dict(process_noise=0.0), "sensing.process_noise"),
])
def test_bad_sensing(kwargs, field):
    with pytest.raises(InvalidInputError) as e:
        Sensing(**kwargs)
    assert _field(e) == field


def test_bad_plant_and_run_inputs(eq30):
    with pytest.raises(InvalidInputError) as e:
        EvaluationPlant(DESIGN, model="quadratic")
    assert _field(e) == "evaluate.model"
    with pytest.raises(InvalidInputError) as e:
        EvaluationPlant("arm")
    assert _field(e) == "evaluate.arm"
    plant = EvaluationPlant(DESIGN, model="linear")
    ol = OpenLoop(_zero, 0.0)
    with pytest.raises(InvalidInputError) as e:
        evaluate(ol, plant, 0.0105, window_s=0.01)  # 10.5 control periods at 1 kHz
    assert _field(e) == "evaluate.duration" and "1/1000" in str(e.value)
    with pytest.raises(InvalidInputError) as e:
        evaluate(ol, plant, 0.5, window_s=0.6)
    assert _field(e) == "evaluate.window_s"
    with pytest.raises(InvalidInputError) as e:
        evaluate(ol, plant, 0.5, window_s=0.1, x0=np.zeros(5))
    assert _field(e) == "x0"
    with pytest.raises(InvalidInputError) as e:
        evaluate(lambda t: 0.0, plant, 0.5, window_s=0.1)
    assert _field(e) == "controller"
    # full state on an arm whose own coordinates are not the design model's (2 elements: 4 elastic)
    two = EvaluationPlant(evaluation_arm(FlexibleArm(elements=2)), model="linear")
    with pytest.raises(InvalidInputError) as e:
        evaluate(StateFeedback(eq30), two, 0.5, design_arm=DESIGN, window_s=0.1)
    assert _field(e) == "evaluate.sensing.observer" and "kalman" in str(e.value)
    # the observer runs on a design model, never one with appended modes
    with pytest.raises(InvalidInputError) as e:
        kalman_observer(evaluation_arm(), Sensing(observer="kalman"))
    assert _field(e) == "evaluate.design_arm"
    with pytest.raises(InvalidInputError) as e:
        sampled_loop_spectral_radius(evaluation_arm(), DESIGN, np.zeros((1, 5)), Sensing(observer="kalman"))
    assert _field(e) == "K"
    with pytest.raises(InvalidInputError) as e:
        evaluation_arm(evaluation_arm())
    assert _field(e) == "design"
