"""Output planning under limits: dense verification, backends agree, minimum time, infeasibility."""

import json
from math import factorial

import numpy as np
import pytest

from flexopt import NoSolutionError
from flexopt.cli import main
from flexopt.inversion import OutputPlan
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.inversion.problem import simulate_plant
from flexopt.limits import LIMIT_TOLERANCE, Limits, rigid_time_bound
from flexopt.plant import TransferFunctionPlant

from _problem_texts import PLANT_EQ17

PLANT = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])
TAU_MAX = 6.139e-3  # the exact case's peak torque


def _check_plan_independently(res, limit=None):
    """From the returned monomial coefficients alone: boundary conditions, Form I cancellation
    (eq. (10)-(11) corrected, docs/design-notes.md §1; evaluated here in plain numpy), and the plan
    simulated through the plant."""
    a = res.coefficients
    tf, yf = res.tf, res.yf
    plan = res.spec.plan
    P = np.polynomial.Polynomial(a)
    # monomial coefficients in seconds carry the rounding of each a_j: the bound on P(tf) is
    # ~eps * sum |a_j| tf^j (large for p = 20-30: one reason flexopt solves in a Legendre basis)
    spread = np.sum(np.abs(a) * tf ** np.arange(a.size))
    for i in range(plan.n_initial):
        assert abs(a[i]) <= 1e-12 * spread
    assert P(tf) == pytest.approx(yf, abs=1e-13 * spread)
    a = a.copy()
    a[: plan.n_initial] = 0.0  # zero by the initial conditions (checked above); their round-off would
    d = PLANT.den[::-1]        # otherwise be multiplied by D(z)/z ~ 1e10 below
    rest = plan.initial_conditions == "rest"
    for z in PLANT.cancelled_zeros.real:
        # Laplace transform of D(d/dt) y: D_{<=j}(z) per term with the torque-IC convention, D(z) at rest
        terms = [a[j] * factorial(j) / z ** (j + 1)
                 * sum(d[k] * z**k for k in range((d.size - 1 if rest else min(j, d.size - 1)) + 1))
                 for j in range(a.size)]
        assert abs(sum(terms)) <= 1e-9 * max(abs(t) for t in terms)
    t = np.linspace(0.0, tf, int(tf * 20000) + 1)
    y = simulate_plant(PLANT, res, t)
    tol = 1e-8 if plan.initial_conditions == "rest" else 1e-5
    assert np.max(np.abs(y - res.output(t))[t < tf - 2e-4]) <= tol * abs(yf)
    if limit is not None:
        dense = np.linspace(0.0, np.nextafter(tf, 0), 200_001)
        assert np.max(np.abs(res.torque(dense))) <= limit * (1 + LIMIT_TOLERANCE)


@pytest.fixture(scope="module")
def limited():
    plan = OutputPlan(tf=2.2, yf=-0.35, coefficients=20, initial_conditions="rest")
    return {m: design_with_limits(PLANT, plan, Limits(torque=TAU_MAX), "energy", m) for m in ("cvxpy", "casadi")}


def test_limited_design_meets_limit_and_conditions(limited):
    for m, d in limited.items():
        assert d.result.status.ok
        _check_plan_independently(d.result, TAU_MAX)
        assert d.violations["torque"] <= LIMIT_TOLERANCE
        # the limit is active: the free minimum-energy plan at this tf exceeds it
        assert d.worst["torque"] > 0.99 * TAU_MAX


def test_cvxpy_and_casadi_agree_on_limited_problem(limited):
    a, b = limited["cvxpy"].result, limited["casadi"].result
    assert a.energy == pytest.approx(b.energy, rel=1e-6)
    t = np.linspace(0, 2.2, 2001, endpoint=False)
    np.testing.assert_allclose(a.torque(t), b.torque(t), atol=2e-3 * TAU_MAX)


def test_peak_objective_lowers_the_peak():
    plan = OutputPlan(tf=2.7, yf=-0.35, coefficients=16)
    d = design_with_limits(PLANT, plan, Limits(), "peak", "cvxpy")
    assert d.result.peak_torque < 0.8 * TAU_MAX  # the exact (p = 12) plan peaks at TAU_MAX
    _check_plan_independently(d.result)


@pytest.mark.parametrize("method", ["cvxpy", "dense"])
def test_rate_and_deflection_limits_hold_on_dense_verification(method):
    """The limits on the design's own verification grid, and the tip deflection of its torque simulated
    through the arm (both solvers: DAQP on the reduced program as well as Clarabel)."""
    from flexopt import FlexibleArm, simulate

    plan = OutputPlan(tf=2.7, yf=-0.35, coefficients=18)
    lim = Limits(torque_rate=0.02, tip_deflection=0.9e-3)
    d = design_with_limits(PLANT, plan, lim, "energy", method)
    assert all(v <= LIMIT_TOLERANCE for v in d.violations.values())
    res = d.result
    t = np.linspace(0.0, np.nextafter(2.7, 0), 100_001)
    Phi, phi = res.program.torque_matrix(t, derivative=1)
    rate = Phi @ res.basis_coefficients + phi * res.yf
    assert np.max(np.abs(rate)) <= 0.02 * (1 + LIMIT_TOLERANCE)
    # eta1 independently: the arm's nonlinear-free linear model simulated by the ODE integrator
    sim = simulate(FlexibleArm(), np.linspace(0, 2.7, 5401), res.torque_function().scalar, model="linear",
                   rtol=1e-10, atol=1e-13)
    assert np.max(np.abs(sim.eta1)) <= 0.9e-3 * (1 + 2 * LIMIT_TOLERANCE)
    assert np.max(np.abs(sim.eta1)) > 0.99 * 0.9e-3  # active (the free plan reaches 1.03e-3)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["cvxpy", "dense"])
def test_minimum_time_polynomial_24(method):
    """A well-conditioned 24-coefficient polynomial design reaches ~1.83 s (docs/design-notes.md §1),
    on both conic routes; each minimum-time plan checked from its coefficients alone and simulated
    through the plant (``_check_plan_independently``)."""
    d = minimum_time(PLANT, OutputPlan(tf=1.0, yf=-0.35, coefficients=24, initial_conditions="rest"),
                     Limits(torque=TAU_MAX), method=method)
    lo, hi = d.bracket
    assert lo < hi <= lo * 1.001 + 1e-12
    assert d.tf == pytest.approx(1.83, abs=0.01)
    assert d.violations["torque"] <= LIMIT_TOLERANCE
    _check_plan_independently(d.result, TAU_MAX)
    with pytest.raises(NoSolutionError):
        design_with_limits(PLANT, OutputPlan(tf=0.98 * d.tf, yf=-0.35, coefficients=24, initial_conditions="rest"),
                           Limits(torque=TAU_MAX))


def test_torque_convention_leaves_output_error_at_short_tf():
    """Why constrained problem files default to initial_conditions = "rest": at 1.83 s with p = 24
    (the minimum time, constrained defaults otherwise: finite form, |tau| <= TAU_MAX) the paper's
    torque convention's plan, applied from rest, misses the plan by 0.65 mm; the "rest" plan at
    the same tf meets it to the simulation's precision.

    Tolerance: the miss is the plant's response to the initial-condition terms of the plan, fixed
    by the design. The design is the energy optimum with the torque limit active, and the limit
    holds only to LIMIT_TOLERANCE (0.1 %); measured, a 0.1 % change of the limit changes the miss
    by 1.07 % (6.417e-4 / 6.487e-4 / 6.556e-4 m at 0.999 / 1 / 1.001 TAU_MAX), CVXPY and CasADi
    agree to 5e-5 and the first-order-hold simulation at 20 kHz to 3e-5 (against 80 kHz): 1.5 %."""
    tf = 1.83
    t = np.linspace(0.0, tf, int(round(tf * 20000)) + 1)
    errs = {}
    for ic in ("torque", "rest"):
        plan = OutputPlan(tf=tf, yf=-0.35, coefficients=24, cancellation="finite", initial_conditions=ic)
        d = design_with_limits(PLANT, plan, Limits(torque=TAU_MAX), "energy", "cvxpy")
        assert d.result.status.value == "optimal" and d.violations["torque"] <= LIMIT_TOLERANCE
        errs[ic] = float(np.max(np.abs(simulate_plant(PLANT, d.result, t) - d.result.output(t))[t < tf - 2e-4]))
    assert errs["torque"] == pytest.approx(6.49e-4, rel=0.015)
    assert errs["rest"] <= 1e-8 * 0.35  # as in _check_plan_independently (1.4e-10 m measured)


def test_below_rigid_bound_is_infeasible_with_the_bound():
    bound = rigid_time_bound(1.163e10 / 1.307e8, -0.35, TAU_MAX)
    assert bound == pytest.approx(1.601, abs=1e-3)  # docs/design-notes.md §1
    with pytest.raises(NoSolutionError, match="1.60") as info:
        design_with_limits(PLANT, OutputPlan(tf=1.5, yf=-0.35, coefficients=20), Limits(torque=TAU_MAX))
    assert info.value.bound == pytest.approx(bound)
    assert info.value.status.value == "infeasible"


GOOD = PLANT_EQ17 + """[inversion]
yf = -0.35
coefficients = 20
"""


def test_cli_dense_method_solves_the_limited_design(tmp_path):
    """``method = "dense"`` in a problem file: the same limited design as the default CVXPY route
    (peak within Clarabel's accuracy, 1e-6 relative with margin), its backend named."""
    f = tmp_path / "p.toml"
    for method in ("cvxpy", "dense"):
        f.write_text(GOOD + f'tf = 2.2\nmethod = "{method}"\n[limits]\ntorque = 6.139e-3\n')
        assert main(["solve", str(f), "--out", str(tmp_path / method)]) == 0
    a, b = (json.loads((tmp_path / m / "summary.json").read_text()) for m in ("cvxpy", "dense"))
    assert b["method"] == "dense" and b["backend_status"].startswith("dense[daqp]")
    assert b["peak_torque"] == pytest.approx(a["peak_torque"], rel=1e-6)
    assert b["limit_violations"]["torque"] <= LIMIT_TOLERANCE


def test_cli_limits_and_infeasible_exit_3(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text(GOOD + "tf = 2.2\n[limits]\ntorque = 6.139e-3\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["limit_violations"]["torque"] <= LIMIT_TOLERANCE and s["achieved"]["torque"] <= TAU_MAX * 1.001
    assert s["method"] == "cvxpy" and len(s["coefficients"]) == 20
    f.write_text(GOOD + "tf = 1.5\n[limits]\ntorque = 6.139e-3\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o2")]) == 3
    err = capsys.readouterr().err
    assert "rigid-body bound 1.60" in err and not (tmp_path / "o2").exists()


@pytest.mark.parametrize("extra,key", [
    ("tf = 2.2\n[limits]\ntorque = -1.0\n", "limits.torque"),
    ("tf = 2.2\n[limits]\ntorq = 1.0\n", "limits.torq"),
    ("tf = 2.2\n[objective]\nkind = \"fastest\"\n", "objective.kind"),
    ("[objective]\nkind = \"time\"\n", "objective.kind"),
    ("tf = 2.2\nmethod = \"analytic\"\n[limits]\ntorque = 1.0\n", "inversion.method"),
    ("tf = 2.2\nmethod = \"dense\"\n", "inversion.method"),  # the dense method solves limited designs only
    ("tf = 2.2\nbasis = \"wavelet\"\n", "inversion.basis"),
    ("[limits]\ntorque = 1.0\n", "inversion.tf"),
])
def test_cli_bad_limit_inputs(tmp_path, capsys, extra, key):
    f = tmp_path / "p.toml"
    f.write_text(GOOD + extra)
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    assert key in capsys.readouterr().err
