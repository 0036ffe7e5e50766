"""Exact stable inversion (§3): high-precision reference, three methods, simulation through the plant."""

import numpy as np
import pytest

from _reference import monomial_condition, monomial_solution
from flexopt import InvalidInputError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.problem import simulate_plant
from flexopt.plant import TransferFunctionPlant

PRINTED_NUM = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]
PRINTED_DEN = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]
PAPER = TransferFunctionPlant(PRINTED_NUM, PRINTED_DEN)
EXACT = OutputPlan(tf=2.7, yf=-0.35, n_initial=4, n_final=6)


def _quartet():
    """Complex right-half-plane zero quartet +-30 +-40j and a double integrator with two modes."""
    a, b = 30.0, 40.0
    num = np.polymul([1, -2 * a, a * a + b * b], [1, 2 * a, a * a + b * b]) * 2.0
    den = np.polymul([1, 0, 0], np.polymul([1, 0, 25.0**2], [1, 0, 90.0**2]))
    return TransferFunctionPlant(num, den)


def _imaginary():
    """Zeros +-60j on the imaginary axis, +-50 real; double integrator and one mode."""
    num = np.polymul([1, 0, 60.0**2], [1, 0, -50.0**2]) * -1e-3
    den = np.polymul([1, 0, 0], [1, 0, 35.0**2])
    return TransferFunctionPlant(num, den)


CASES = {
    "paper": (PAPER, EXACT),
    "quartet": (_quartet(), OutputPlan(tf=1.5, yf=0.2, n_initial=4, n_final=5)),
    "imaginary": (_imaginary(), OutputPlan(tf=2.0, yf=1.0, n_initial=3, n_final=4)),
}


def test_zero_classification():
    np.testing.assert_allclose(PAPER.cancelled_zeros.real, [49.77, 225.29], rtol=1e-4)
    assert _quartet().n_cancelled == 2 and np.all(_quartet().cancelled_zeros.real > 0)
    im = _imaginary().cancelled_zeros
    assert im.size == 3 and np.sum(im.real == 0) == 2


def test_exact_case_matches_high_precision_reference():
    res = stable_inversion(PAPER, EXACT)
    ref = np.array(monomial_solution(PRINTED_NUM, PRINTED_DEN, 2.7, -0.35))
    assert res.spec.p == 12 and res.coefficients.shape == (12,)
    scale = np.abs(ref).max()
    err = np.abs(res.coefficients - ref)
    nz = ref != 0
    assert np.all(err[nz] <= 1e-8 * np.abs(ref[nz])), err[nz] / np.abs(ref[nz])
    assert np.all(err[~nz] <= 1e-12 * scale)
    # peak |tau| ~ 6.139e-3 N m near t ~ 0.915 s (docs/design-notes.md §1)
    assert res.peak_torque == pytest.approx(6.139e-3, rel=2e-4)
    assert res.peak_time == pytest.approx(0.915, abs=2e-3)
    assert res.cancellation_residual < 1e-13


def test_condition_number_is_small_against_printed_monomial_system():
    res = stable_inversion(PAPER, EXACT)
    printed = monomial_condition(PRINTED_NUM, PRINTED_DEN, 2.7, -0.35, form="printed")
    corrected = monomial_condition(PRINTED_NUM, PRINTED_DEN, 2.7, -0.35)
    assert printed > 1e21  # the brief: condition ~1e22 in monomials
    assert corrected > 1e10
    assert res.condition_number < 1e7


@pytest.mark.parametrize("case", list(CASES))
def test_other_plants_match_reference(case):
    plant, plan = CASES[case]
    res = stable_inversion(plant, plan)
    ref = np.array(monomial_solution(plant.num, plant.den, plan.tf, plan.yf, n_initial=plan.n_initial,
                                     n_final=plan.n_final))
    np.testing.assert_allclose(res.coefficients, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    assert res.cancellation_residual < 1e-12


@pytest.mark.parametrize("form", ["laplace", "finite"])
@pytest.mark.parametrize("case", list(CASES))
def test_three_methods_agree_at_minimum_p(case, form):
    plant, plan = CASES[case]
    plan = OutputPlan(**{**plan.__dict__, "cancellation": form})
    ref = stable_inversion(plant, plan, "analytic")
    for method in ("casadi", "cvxpy"):
        res = stable_inversion(plant, plan, method)
        assert res.status.ok
        np.testing.assert_allclose(res.coefficients, ref.coefficients, rtol=1e-6,
                                   atol=1e-9 * np.abs(ref.coefficients).max())
        assert res.peak_torque == pytest.approx(ref.peak_torque, rel=1e-6)


@pytest.mark.parametrize("case", list(CASES))
def test_more_coefficients_minimum_energy_agree(case):
    plant, plan = CASES[case]
    base = stable_inversion(plant, plan)
    bigger = OutputPlan(**{**plan.__dict__, "coefficients": base.spec.p + 4})
    results = {m: stable_inversion(plant, bigger, m) for m in ("analytic", "casadi", "cvxpy")}
    ref = results["analytic"]
    assert ref.energy < base.energy  # more freedom, less energy
    for m, res in results.items():
        assert res.energy == pytest.approx(ref.energy, rel=1e-6), m
        t = np.linspace(0, plan.tf, 2001)
        np.testing.assert_allclose(res.torque(t), ref.torque(t), atol=1e-5 * ref.peak_torque)
    # boundary conditions hold on the returned plan, checked from the output itself, each
    # derivative relative to its own size on [0, tf]
    assert ref.output(np.array([plan.tf]))[0] == pytest.approx(plan.yf, rel=1e-12)
    grid = np.linspace(0, plan.tf, 4001)
    for i in range(max(plan.n_initial, plan.n_final)):
        size = np.max(np.abs(ref.output(grid, i)))
        if i < plan.n_initial:
            assert abs(ref.output(np.array([0.0]), i)[0]) <= 1e-10 * size
        if 1 <= i < plan.n_final:
            assert abs(ref.output(np.array([plan.tf]), i)[0]) <= 1e-10 * size


def _on_plan(t, plan):
    """Where the simulated output must equal the plan: everywhere for "finite" (exact tails);
    up to tf for "laplace", whose torque is cut there (the first-order hold of the simulation
    smears that cut over the last sample interval, which is left out)."""
    return t >= 0 if plan.cancellation == "finite" else t < plan.tf - 2e-4


def _rest(plan):
    return OutputPlan(**{**plan.__dict__, "initial_conditions": "rest"})


@pytest.mark.parametrize("form", ["laplace", "finite"])
@pytest.mark.parametrize("case", list(CASES))
def test_rest_convention_matches_reference_and_tracks_exactly(case, form):
    plant, plan = CASES[case]
    plan = _rest(OutputPlan(**{**plan.__dict__, "cancellation": form}))
    res = stable_inversion(plant, plan)
    if form == "laplace":  # the reference is the infinite-polynomial (Form I) system
        ref = np.array(monomial_solution(plant.num, plant.den, plan.tf, plan.yf, n_initial=plan.n_initial,
                                         n_final=plan.n_final, rest=True))
        np.testing.assert_allclose(res.coefficients, ref, rtol=1e-7, atol=1e-10 * np.abs(ref).max())
    # at rest the transform's m < n_initial terms carry D(z)/z (~1e10 for eq. (17)) times the
    # round-off of the zero initial derivatives: a residual of ~1e-11 is round-off here
    assert res.cancellation_residual < 1e-10
    t = np.linspace(0.0, plan.tf + 1.0, int((plan.tf + 1.0) * 10000) + 1)
    y = simulate_plant(plant, res, t)
    on_plan = _on_plan(t, plan)
    err = np.max(np.abs(y - res.output(t))[on_plan])
    assert err <= 1e-7 * abs(plan.yf), err / abs(plan.yf)


def _ic_response(plant, res, t):
    """Output left by the torque-IC convention: the response of IC_y(s)/D(s), computed here
    from the plan's initial derivatives (IC_y = sum_k d_k sum_{i<k} s^(k-1-i) y^(i)(0))."""
    import scipy.signal as sig

    d = plant.den[::-1]
    n = d.size - 1
    y0 = [res.output(np.array([0.0]), i)[0] for i in range(n)]
    ic = np.zeros(n)  # coefficients, lowest power first
    for k in range(1, n + 1):
        for i in range(k):
            ic[k - 1 - i] += d[k] * y0[i]
    _, h = sig.impulse((np.trim_zeros(ic[::-1], "f"), plant.den), T=t)
    return h


@pytest.mark.parametrize("form", ["laplace", "finite"])
@pytest.mark.parametrize("case", list(CASES))
def test_planned_torque_through_plant_follows_plan(case, form):
    """Torque-IC convention: the output from rest is the plan minus the predicted IC response;
    for the paper's plant that response is negligible (within 1e-5 |yf| as required)."""
    plant, plan = CASES[case]
    plan = OutputPlan(**{**plan.__dict__, "cancellation": form})
    res = stable_inversion(plant, plan)
    t = np.linspace(0.0, plan.tf + 1.0, int((plan.tf + 1.0) * 10000) + 1)
    y = simulate_plant(plant, res, t)
    predicted = res.output(t) - _ic_response(plant, res, t)
    on_plan = _on_plan(t, plan)
    assert np.max(np.abs(y - predicted)[on_plan]) <= 1e-7 * abs(plan.yf)
    if case == "paper":
        assert np.max(np.abs(y - res.output(t))) <= 1e-5 * abs(plan.yf)


def test_consistent_initial_conditions_make_tracking_exact():
    """With y^(i)(0) = 0 for i < 6 = deg D the torque ICs tau^(i)(0) = 0 are consistent with rest:
    the residual left by (21)'s n_initial = 4 (~5e-7 |yf|, docs/design-notes.md §1) disappears."""
    plan4 = stable_inversion(PAPER, EXACT)
    plan6 = stable_inversion(PAPER, OutputPlan(tf=2.7, yf=-0.35, n_initial=6, n_final=6, cancellation="finite"))
    t = np.linspace(0.0, 3.7, 37001)
    e4 = np.max(np.abs(simulate_plant(PAPER, plan4, t) - plan4.output(t)))
    e6 = np.max(np.abs(simulate_plant(PAPER, plan6, t) - plan6.output(t)))
    assert e4 > 1e-7 * 0.35
    assert e6 < 1e-8 * 0.35


def test_finite_form_has_continuous_torque_and_decaying_tails():
    res = stable_inversion(PAPER, OutputPlan(tf=2.7, yf=-0.35, cancellation="finite"))
    tf = 2.7
    before, after = res.torque(np.array([tf - 1e-9, tf + 1e-9]))
    assert abs(before - after) < 1e-9 * res.peak_torque
    assert res.has_tails
    tail = res.torque(np.linspace(tf, tf + 0.5, 1001))
    assert abs(tail[-1]) < 1e-8 * res.peak_torque
    # the fast closed-form evaluator agrees with the matrix form
    t = np.linspace(0, tf + 0.3, 3001)
    np.testing.assert_allclose(res.torque_function()(t), res.torque(t), atol=1e-10 * res.peak_torque)


def test_printed_form_leaves_divergent_modes():
    printed = stable_inversion(PAPER, OutputPlan(tf=2.7, yf=-0.35, cancellation="printed"))
    corrected = stable_inversion(PAPER, EXACT)
    ref = np.array(monomial_solution(PRINTED_NUM, PRINTED_DEN, 2.7, -0.35, form="printed"))
    np.testing.assert_allclose(printed.coefficients, ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())
    assert printed.cancellation_residual > 1e-6
    assert corrected.cancellation_residual < 1e-13
    assert printed.peak_torque > 1e100 * corrected.peak_torque  # e^{225 t} grows to ~1e255 by tf
    assert not np.isfinite(printed.energy)


@pytest.mark.parametrize("num,den,match", [
    ([1.0, 2.0, 3.0], [1.0, 1.0], "improper"),
    ([1.0, 0.0], [1.0, 2.0, 3.0], "N\\(0\\) = 0"),
    ([0.0, 0.0], [1.0, 2.0], "zero"),
    ([1.0, -2.0, 1.0], [1.0, 0.0, 0.0, 1.0], "repeated"),
    ([1.0, float("nan")], [1.0, 2.0], "finite"),
])
def test_bad_plants(num, den, match):
    with pytest.raises(InvalidInputError, match=match):
        TransferFunctionPlant(num, den)


@pytest.mark.parametrize("kwargs,field", [
    (dict(tf=0.0, yf=1.0), "inversion.tf"), (dict(tf=-1.0, yf=1.0), "inversion.tf"),
    (dict(tf=float("inf"), yf=1.0), "inversion.tf"), (dict(tf=1.0, yf=float("nan")), "inversion.yf"),
    (dict(tf=1.0, yf=1.0, n_final=0), "inversion.n_final"),
    (dict(tf=1.0, yf=1.0, cancellation="exact"), "inversion.cancellation"),
    (dict(tf=1.0, yf=1.0, coefficients=2.5), "inversion.coefficients"),
])
def test_bad_plans(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        OutputPlan(**kwargs)


def test_p_below_minimum_and_bad_method():
    with pytest.raises(InvalidInputError, match="inversion.coefficients.*minimum 12"):
        stable_inversion(PAPER, OutputPlan(tf=2.7, yf=-0.35, coefficients=11))
    with pytest.raises(InvalidInputError, match="inversion.method"):
        stable_inversion(PAPER, EXACT, "gurobi")


def test_arm_model_plant_is_accepted():
    from flexopt import FlexibleArm

    res = stable_inversion(FlexibleArm(), EXACT)
    assert res.peak_torque == pytest.approx(6.139e-3, rel=2e-3)
