"""The exact linear tracking route (flexopt.simcore.simulate_tracking, method="expm") against the scipy route.

The oracle: the scipy route (DOP853, Python right-hand side) at rtol 1e-12, atol 1e-15, its joint reference
the linear model's response at the same tolerances sampled at 10 kHz (cubic Hermite: the rate's
interpolation error ~h^3 max|d^4 theta/dt^4|, large on the 2-element arm's ~1300 rad/s mode excited by
the laplace torque's jump at tf: at 5 kHz it alone puts ~8e-10 into a deflection rate) and past the
horizon (the reference is held, its rate 0, from its last sample on).

Its error is estimated by a better oracle: rtol 1e-13, atol 1e-16, the reference at 20 kHz. DOP853's
global error scales with the tolerance and the interpolant's with h^3, so ``|o12 - o13|`` is the 1e-12
run's error to within ~15%. The exact route's own error is the rounding of N steps of a recurrence
``s_(k+1) = Phi s_k + w_k`` through the reference's rigid-body mode (a velocity error integrated into
the angle): taken as ``64 sqrt(N) eps max|q|`` (2.6e-13 m on a 0.35 m tip over 2000 steps). Each quantity
q (the tip, every plant state, the torque) is held to ``|exact - o12| <= 2 |o12 - o13| + 64 sqrt(N) eps
max|q|``. Measured: the exact route approaches the oracle as the oracle improves (2-element arm, laplace,
a deflection rate: 8e-10, 7e-11, 5e-11 at a 5, 10, 20 kHz reference); on the 5 s runs of the tf = 2.7 s
plan (the benchmark's) exact vs the better oracle <= 2.6e-14 m in the tip on both arms and forms, the
two oracles 5e-15..1e-14 m apart.

The perturbations that must fail: a tail left out (the finite form's slower stable tail, amplitude ~5e-7 N m
after tf), the breakpoint moved by 0.2 ms (the laplace torque's jump at tf, ~4e-6 N m, 0.2 ms late).
"""

import types

import numpy as np
import pytest

from flexopt import simcore
from flexopt.arm import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.plant import TransferFunctionPlant
from flexopt.simulate import JointPD, JointReference, simulate

TF, HORIZON = 1.5, 2.0
T = np.linspace(0.0, HORIZON, 2001)
EPS = np.finfo(float).eps


def oracle(arm, torque, rtol, atol, rate_hz):
    tr = np.linspace(0.0, HORIZON + 0.5, int(round((HORIZON + 0.5) * rate_hz)) + 1)
    sim = simulate(arm, tr, torque.scalar, model="linear", breakpoints=[torque.tf], rtol=rtol, atol=atol)
    ref = JointReference(sim.t, sim.theta, sim.x[0])
    return simulate(arm, T, torque.scalar, JointPD(4.0, 0.33, ref), model="linear", breakpoints=[torque.tf],
                    rtol=rtol, atol=atol)


@pytest.fixture(scope="module", params=[("ist", "finite"), ("ist", "laplace"), ("2-element", "finite"),
                                        ("2-element", "laplace")], ids="-".join)
def case(request):
    arm = FlexibleArm() if request.param[0] == "ist" else FlexibleArm(elements=2)
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=TF, yf=-0.35, cancellation=request.param[1], initial_conditions="rest"))
    f = plan.torque_function()
    return arm, plan, oracle(arm, f, 1e-12, 1e-15, 10_000), oracle(arm, f, 1e-13, 1e-16, 20_000)


def tolerance(q12, q13, axis=None):
    return 2 * np.max(np.abs(q12 - q13), axis=axis) + 64 * np.sqrt(T.size) * EPS * np.max(np.abs(q12), axis=axis)


def check(res, o12, o13):
    assert np.max(np.abs(res.tip - o12.tip)) <= tolerance(o12.tip, o13.tip)
    tol_x = tolerance(o12.x, o13.x, axis=1)
    assert np.all(np.max(np.abs(res.x - o12.x), axis=1) <= tol_x)
    assert np.max(np.abs(res.tau - o12.tau)) <= tolerance(o12.tau, o13.tau)


def test_exact_route_matches_the_oracle(case):
    arm, plan, o12, o13 = case
    res = simcore.simulate_tracking(arm, plan, T, model="linear", reference_arm=arm, method="expm")
    assert res.backend == simcore.EXACT_BACKEND and res.model == "linear" and res.nfev >= 2
    np.testing.assert_array_equal(res.t, T)
    assert res.x.shape == o12.x.shape and res.z.shape == (0, T.size)
    check(res, o12, o13)


def plan_with(plan, **changes):
    """A plan-like object whose torque function is the plan's with some fields replaced."""
    f = plan.torque_function()
    g = types.SimpleNamespace(**{k: getattr(f, k) for k in ("tf", "poly", "inside", "after", "finite",
                                                             "const_after", "scalar")})
    for k, v in changes.items():
        setattr(g, k, v)
    return types.SimpleNamespace(tf=g.tf, torque_function=lambda: g)


def test_a_missing_tail_or_a_moved_breakpoint_fails(case):
    arm, plan, o12, o13 = case
    if plan.spec.plan.cancellation == "finite":
        f = plan.torque_function()
        slow = max(range(len(f.after)), key=lambda i: f.after[i][0].real)  # the slowest tail
        bad = plan_with(plan, after=[m for i, m in enumerate(f.after) if i != slow])
    else:
        bad = plan_with(plan, tf=TF + 2e-4)
    res = simcore.simulate_tracking(arm, bad, T, model="linear", reference_arm=arm, method="expm")
    assert res.backend == simcore.EXACT_BACKEND
    with pytest.raises(AssertionError):
        check(res, o12, o13)


def test_grid_independence_and_a_non_uniform_grid():
    """The exact route's value at a time does not depend on the grid: a 10x coarser grid and a grid with
    extra irregular times (stepped one interval at a time) agree at the shared times to the rounding."""
    arm = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=TF, yf=-0.35, cancellation="finite", initial_conditions="rest"))
    a = simcore.simulate_tracking(arm, plan, T, model="linear", method="expm")
    b = simcore.simulate_tracking(arm, plan, T[::10], model="linear", method="expm")
    extra = np.sort(np.r_[T, np.linspace(0.0003, HORIZON - 0.0007, 17)])
    c = simcore.simulate_tracking(arm, plan, extra, model="linear", method="expm")
    floor = 64 * np.sqrt(T.size) * EPS * np.max(np.abs(a.tip))
    assert np.max(np.abs(b.tip - a.tip[::10])) <= floor
    assert np.max(np.abs(c.tip[np.isin(extra, T)] - a.tip)) <= floor


def test_exact_route_refuses_the_nonlinear_model_and_falls_back_for_other_torques():
    arm = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=TF, yf=-0.35, cancellation="finite", initial_conditions="rest"))
    with pytest.raises(InvalidInputError) as err:
        simcore.simulate_tracking(arm, plan, T, model="nonlinear", method="expm")
    assert err.value.field == "method"
    with pytest.raises(InvalidInputError) as err:
        simcore.simulate_tracking(arm, plan, T, model="linear", method="exact")
    assert err.value.field == "method"
    # a spline plan's torque has no Legendre-plus-modes form, nor has the compiled route: refused alike
    spline = stable_inversion(TransferFunctionPlant.from_arm(arm),
                              OutputPlan(tf=TF, yf=-0.35, cancellation="finite", initial_conditions="rest",
                                         basis="spline"))
    assert simcore._torque_pieces(spline.torque_function()) is None
    for method in simcore.TRACKING_METHODS:
        with pytest.raises(InvalidInputError) as err:
            simcore.simulate_tracking(arm, spline, T, model="linear", method=method)
        assert err.value.field == "plan"


def test_a_non_finite_closed_form_is_no_generator():
    """A closed form with a non-finite term is not taken as a generator (the run goes to the compiled route)."""
    arm = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=TF, yf=-0.35, cancellation="finite", initial_conditions="rest"))
    f = plan.torque_function()
    bad = plan_with(plan, inside=[(f.inside[0][0], complex(np.nan), 0.0), *f.inside[1:]])
    assert simcore._torque_pieces(bad.torque_function()) is None


def test_initial_state_and_a_mismatched_plant_against_the_compiled_route():
    """``x0`` and ``reference_arm`` enter as on the compiled route: a perturbed arm started deflected, its
    reference planned on the nominal arm, against CVODES at rtol 1e-10, atol 1e-13 (tests/test_simcore.py's
    bound for that route, ``2 * 100 * (rtol max|tip| + atol)``: the exact route's error is far below it)."""
    from flexopt.arm import IST_ARM

    nominal = FlexibleArm()
    arm = FlexibleArm(IST_ARM.scaled(link_length=0.95))
    plan = stable_inversion(TransferFunctionPlant.from_arm(nominal),
                            OutputPlan(tf=TF, yf=-0.35, cancellation="finite", initial_conditions="rest"))
    x0 = np.zeros(arm.n_x)
    x0[0], x0[arm.n_q + 1] = 0.1, 0.002
    kw = dict(model="linear", reference_arm=nominal, x0=x0)
    a = simcore.simulate_tracking(arm, plan, T, rtol=1e-10, atol=1e-13, **kw)
    b = simcore.simulate_tracking(arm, plan, T, method="expm", **kw)
    assert a.backend == simcore.BACKEND and b.backend == simcore.EXACT_BACKEND
    assert np.max(np.abs(b.tip - a.tip)) <= 2 * 100 * (1e-10 * np.max(np.abs(a.tip)) + 1e-13)
    assert np.max(np.abs(b.tau - a.tau)) <= 2 * 100 * (1e-10 * np.max(np.abs(a.tau)) + 1e-13)
    # the perturbation matters at that bound: without x0 the tips differ by far more
    c = simcore.simulate_tracking(arm, plan, T, method="expm", model="linear", reference_arm=nominal)
    assert np.max(np.abs(c.tip - a.tip)) > 1e3 * 2 * 100 * (1e-10 * np.max(np.abs(a.tip)) + 1e-13)
