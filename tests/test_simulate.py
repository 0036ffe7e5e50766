"""simulate(): against the exact matrix-exponential response, input types, laws, bad inputs."""

import numpy as np
import pytest
from scipy.linalg import expm

from flexopt import InvalidInputError, JointPD, SampledTorque, simulate


def _exact_step_response(arm, u, t):
    """Exact response of the linear model to a constant torque from rest (augmented expm)."""
    n = arm.n_x
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = arm.A
    aug[:n, n] = arm.B[:, 0] * u
    return np.array([expm(aug * ti)[:n, n] for ti in t]).T


def test_linear_step_matches_matrix_exponential(arm):
    t = np.linspace(0, 0.5, 51)
    res = simulate(arm, t, 0.01, model="linear", rtol=1e-11, atol=1e-14)
    x_exact = _exact_step_response(arm, 0.01, t)
    np.testing.assert_allclose(res.x, x_exact, rtol=1e-7, atol=1e-10 * np.abs(x_exact).max())
    np.testing.assert_allclose(res.tip, arm.C[0] @ x_exact, atol=1e-9 * np.abs(res.tip).max())
    assert res.tau.shape == t.shape and np.all(res.tau == 0.01)


def test_zoh_samples_match_piecewise_exact_response(arm):
    ts = np.array([0.0, 0.1, 0.2, 0.3])
    vals = np.array([0.02, -0.01, 0.005, 0.0])
    res = simulate(arm, np.linspace(0, 0.3, 31), SampledTorque(ts, vals, hold="zoh"), rtol=1e-11, atol=1e-14)
    # piecewise exact: propagate with expm of the augmented system
    n = arm.n_x
    x = np.zeros(n)
    for k in range(3):
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = arm.A
        aug[:n, n] = arm.B[:, 0] * vals[k]
        x = (expm(aug * 0.1) @ np.concatenate([x, [1.0]]))[:n]
    np.testing.assert_allclose(res.x[:, -1], x, rtol=1e-7, atol=1e-10 * np.abs(x).max())


def test_linear_hold_interpolates_and_after_value(arm):
    sig = SampledTorque([0.0, 1.0], [0.0, 2.0], hold="linear", after=0.5)
    assert sig(0.25) == pytest.approx(0.5)
    assert sig(1.5) == 0.5
    res = simulate(arm, 0.01, ([0.0, 0.01], [0.0, 1e-3]))
    np.testing.assert_allclose(res.tau, np.linspace(0, 1e-3, res.t.size), atol=1e-15)


def test_joint_pd_regulates_joint_and_is_stable(arm):
    pd = JointPD(4.0, 0.33, reference=lambda t: (0.2, 0.0))
    for model in ("linear", "nonlinear"):
        res = simulate(arm, 8.0, None, pd, model=model)
        assert res.theta[-1] == pytest.approx(0.2, abs=1e-4)
        assert abs(res.eta1[-1]) < 1e-4
        np.testing.assert_allclose(res.tau, 4.0 * (0.2 - res.theta) + 0.33 * (0.0 - res.x[0]), atol=1e-12)


def test_callable_feedback_equals_pd(arm):
    pd = JointPD(4.0, 0.33)
    x0 = np.array([0, 0, 0, 0.1, 0, 0])
    a = simulate(arm, 0.5, None, pd, x0=x0)
    b = simulate(arm, 0.5, None, lambda t, x: -4.0 * x[3] - 0.33 * x[0], x0=x0)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kwargs,field", [
    (dict(model="quadratic"), "model"),
    (dict(x0=np.zeros(5)), "x0"),
    (dict(x0=np.full(6, np.nan)), "x0"),
    (dict(torque="big"), "torque"),
    (dict(torque=float("nan")), "torque"),
    (dict(feedback=3.0), "feedback"),
    (dict(t_eval=-1.0), "t_eval"),
    (dict(t_eval=np.array([0.0, 0.2, 0.1])), "t_eval"),
])
def test_bad_simulation_inputs(arm, kwargs, field):
    kwargs.setdefault("t_eval", 0.1)
    t_eval = kwargs.pop("t_eval")
    with pytest.raises(InvalidInputError, match=field):
        simulate(arm, t_eval, **kwargs)


@pytest.mark.parametrize("t,v,hold", [([0.0], [1.0], "zoh"), ([0.0, 0.0], [1.0, 2.0], "zoh"),
                                       ([0.0, 1.0], [1.0, np.inf], "zoh"), ([0.0, 1.0], [1.0, 2.0], "cubic")])
def test_bad_samples(t, v, hold):
    with pytest.raises(InvalidInputError, match="torque"):
        SampledTorque(t, v, hold=hold)


def test_pd_gains_validated():
    with pytest.raises(InvalidInputError, match="kp"):
        JointPD(-1.0, 0.3)


# ------------------------------------------------------------------ divergence and the model's domain
def _user_arm():
    """A 0.8 m link with a 0.05 kg payload: H = M_ee - G is negative definite, so the nonlinear
    mass matrix loses definiteness at a finite deflection."""
    from flexopt import FlexibleArm
    from flexopt.arm.params import IST_ARM

    return FlexibleArm(IST_ARM.replace(link_length=0.8, tip_mass=0.05))


def _no_runtime_warning(fn):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fn()
        finally:
            bad = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
            assert not bad, bad


def test_nonlinear_model_leaving_its_domain_is_diverged():
    """A 1 N m step on the user's arm: the deflection grows until the mass matrix is singular; the
    simulation stops there with the time and the state (no numpy warning, no integrator grind)."""
    from flexopt.errors import SimulationDivergedError
    from flexopt.simulate import DOMAIN_MARGIN
    from flexopt.status import Status

    arm = _user_arm()
    with pytest.raises(SimulationDivergedError) as info:
        _no_runtime_warning(lambda: simulate(arm, 0.3, 1.0, model="nonlinear"))
    exc = info.value
    assert exc.status is Status.DIVERGED and exc.exit_code == 4 and exc.backend_status == "left_domain"
    assert 0.0 < exc.t < 0.3 and len(exc.state) == 6
    assert f"t = {exc.t:.6g} s" in str(exc) and "mass matrix is singular" in str(exc)
    # independent check: det of the nonlinear mass matrix [[J0 + e'He, m'], [m, M_ee]] over the undeformed one
    e = np.array(exc.state[4:6])
    Me = arm.M.copy()
    Me[0, 0] += e @ (arm.M[1:, 1:] - arm.G) @ e
    assert np.linalg.det(Me) / np.linalg.det(arm.M) == pytest.approx(DOMAIN_MARGIN, rel=1e-3)
    # the linear model has no such boundary: the same step runs to the end
    assert simulate(arm, 0.05, 1.0, model="linear").t[-1] == pytest.approx(0.05)


def test_overflowing_simulation_is_diverged_not_a_warning(arm):
    """Positive feedback on the hub angle: the state grows like exp(1300 t) and overflows near 0.2 s."""
    from flexopt.errors import SimulationDivergedError

    with pytest.raises(SimulationDivergedError) as info:
        _no_runtime_warning(lambda: simulate(arm, 1.0, feedback=lambda t, x: 1e4 * x[3] + 1e-3))
    exc = info.value
    assert str(exc.status) == "diverged" and 0.0 < exc.t < 1.0
    assert "floating-point error" in str(exc) and all(np.isfinite(exc.state))


def test_initial_state_outside_the_nonlinear_domain_is_refused():
    arm = _user_arm()
    x0 = np.array([0, 0, 0, 0, 0.4, 0.0])
    assert arm.mass_matrix_margin(x0) < 0
    with pytest.raises(InvalidInputError, match="x0"):
        simulate(arm, 0.1, model="nonlinear", x0=x0)
    simulate(arm, 0.01, model="linear", x0=x0)  # the linear model has no such domain


def test_joint_reference_is_the_cubic_hermite_spline_to_the_bit(arm):
    """The reference evaluates the spline through the linear run's samples in plain floats; it must
    give scipy's CubicHermiteSpline values exactly (same algorithm), at the knots, just after them
    and between them, and hold the last sample after the end."""
    from scipy.interpolate import CubicHermiteSpline

    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.plant import TransferFunctionPlant
    from flexopt.simulate import joint_reference

    plan = stable_inversion(TransferFunctionPlant.from_arm(arm), OutputPlan(tf=2.7, yf=-0.35))
    t = np.linspace(0.0, 3.2, 3201)
    ref, sim = joint_reference(plan, arm, t)
    spline = CubicHermiteSpline(sim.t, sim.theta, sim.x[0])
    dspline = spline.derivative()
    pts = np.concatenate([t[:-1], np.nextafter(t[:-1], np.inf), np.random.default_rng(0).uniform(0.0, 3.2, 2000)])
    got = np.array([ref(float(p)) for p in pts])
    assert np.array_equal(got[:, 0], spline(pts)) and np.array_equal(got[:, 1], dspline(pts))
    assert ref(3.2) == (sim.theta[-1], 0.0) and ref(4.0) == (sim.theta[-1], 0.0)


def test_joint_reference_is_kept_per_plan_arm_and_grid(arm):
    """A repeated call (same plan object, same linear model, same grid) returns the first call's
    objects; the values are those of the linear run itself (bit for bit); another arm or another
    grid is simulated anew."""
    from flexopt import FlexibleArm
    from flexopt.arm import IST_ARM
    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.plant import TransferFunctionPlant
    from flexopt.simulate import joint_reference

    plan = stable_inversion(TransferFunctionPlant.from_arm(arm), OutputPlan(tf=2.7, yf=-0.35))
    t = np.linspace(0.0, 3.0, 3001)
    ref, sim = joint_reference(plan, arm, t)
    again = joint_reference(plan, FlexibleArm(), t.copy())  # an equal arm and an equal grid
    assert again[0] is ref and again[1] is sim
    with pytest.raises(ValueError):  # shared by every hit: a caller cannot change what the next one gets
        sim.theta[:] = 0.0
    assert not (sim.x.flags.writeable or ref.t.flags.writeable)
    f = plan.torque_function()
    direct = simulate(arm, t, f.scalar, model="linear", breakpoints=[plan.tf], rtol=1e-10, atol=1e-13)
    assert np.array_equal(sim.theta, direct.theta) and np.array_equal(sim.x, direct.x)
    other_arm = joint_reference(plan, FlexibleArm(IST_ARM.scaled(ei=1.1)), t)
    other_grid = joint_reference(plan, arm, t[:2001])
    assert other_arm[0] is not ref and not np.array_equal(other_arm[1].theta, sim.theta)
    assert other_grid[1].t.size == 2001
