"""What the design-speed work keeps: caches that are reused and never stale, the dense backend's limited
designs equal to the CVXPY route's, the coefficient-first torque equal to the matrix route, and the
minimum-time searches' solve counts. Nothing here is timed (the times are in benchmarks/)."""

import numpy as np
import pytest

from flexopt import plant as plant_module
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion import limited
from flexopt.inversion.factory import make_program
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.inversion.program import TorqueFunction
from flexopt.inversion.spec import InversionSpec
from flexopt.limits import Limits
from flexopt.plant import TransferFunctionPlant

NUM, DEN = [92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]  # eq. (17) as printed
TAU = 6.139e-3
EPS = np.finfo(float).eps


def _plan(tf=2.2, p=20):
    return OutputPlan(tf=tf, yf=-0.35, coefficients=p, initial_conditions="rest")


def test_zero_refinement_once_per_numerator_and_equal_to_an_uncached_one():
    a, b = TransferFunctionPlant(NUM, DEN), TransferFunctionPlant(NUM, DEN)
    assert b.zeros is a.zeros  # one refinement for both objects
    fresh = plant_module._zeros_of.__wrapped__(a.num.tobytes())  # the same computation, not cached
    np.testing.assert_array_equal(fresh, a.zeros)
    other = TransferFunctionPlant([92.5, 0.0, -4.9e6, 0.0, 1.163e10], DEN)
    assert np.max(np.abs(other.zeros - a.zeros)) > 1e-3  # another numerator, other zeros
    with pytest.raises(ValueError):
        a.zeros[0] = 0.0  # shared, so read-only


def test_exact_inversion_is_the_same_with_a_new_plant_object():
    plan = OutputPlan(tf=2.7, yf=-0.35)
    r1 = stable_inversion(TransferFunctionPlant(NUM, DEN), plan)
    r2 = stable_inversion(TransferFunctionPlant(NUM, DEN), plan)
    np.testing.assert_array_equal(r1.basis_coefficients, r2.basis_coefficients)
    assert (r1.peak_torque, r1.energy) == (r2.peak_torque, r2.energy)


@pytest.mark.parametrize("form", ["laplace", "finite", "printed"])
@pytest.mark.parametrize("derivative", [0, 1])
def test_torque_values_coefficient_first_equal_the_matrix_route(form, derivative):
    """Two summation orders of the same closed form: they agree to the rounding of its terms,
    ``u`` times the sum of the terms' sizes at each time (a few units of it), the terms of either
    route (per basis function for the matrix, per mode amplitude for the coefficient-first one)."""
    prog = make_program(InversionSpec(TransferFunctionPlant(NUM, DEN), OutputPlan(tf=2.7, yf=-0.35, coefficients=20,
                                                                                  cancellation=form)))
    c = stable_inversion(TransferFunctionPlant(NUM, DEN), prog.plan).basis_coefficients
    t = np.linspace(0.0, 3.2, 3001)
    Phi, phi = prog.torque_matrix(t, derivative=derivative)
    scale = np.abs(Phi) @ np.abs(c) + np.abs(phi * prog.yf)
    f = TorqueFunction(prog, c, derivative=derivative)
    inside = t < prog.tf
    scale[inside] += np.sum(np.abs(f.poly))  # the Legendre series' terms (|P_k| <= 1 on the interval)
    for modes, where in ((f.inside, inside), (f.after, ~inside)):
        for z, a, t0 in modes:
            scale[where] += abs(a) * np.exp(z.real * (t[where] - t0))
    got = prog.torque_values(c, t, derivative=derivative)
    assert np.all(np.abs(got - (Phi @ c + phi * prog.yf)) <= 64 * EPS * scale + 1e-300)


@pytest.mark.parametrize("state", [None, 4e-3])
def test_limited_program_is_built_once_per_plan_and_never_stale(state):
    """A sweep over the limit re-solves the plan's prepared program (and, with a tip-deflection limit,
    its simulated state response): the answer equals the one from a program built afresh bit for bit;
    another plant or another tf is another program."""
    pl = TransferFunctionPlant(NUM, DEN)
    lim1, lim2 = Limits(torque=TAU, tip_deflection=state), Limits(torque=1.05 * TAU, tip_deflection=state)
    limited._PREPARED.clear()
    design_with_limits(pl, _plan(), lim1, "energy", "dense")
    reused = design_with_limits(pl, _plan(), lim2, "energy", "dense")
    assert len(limited._PREPARED) == 1
    limited._PREPARED.clear()
    fresh = design_with_limits(pl, _plan(), lim2, "energy", "dense")
    np.testing.assert_array_equal(reused.result.basis_coefficients, fresh.result.basis_coefficients)
    assert reused.result.peak_torque == fresh.result.peak_torque and reused.worst == fresh.worst
    other_plant = design_with_limits(TransferFunctionPlant([92.5, 0.0, -4.9e6, 0.0, 1.163e10], DEN), _plan(), lim2,
                                     "energy", "dense")
    other_tf = design_with_limits(pl, _plan(tf=2.3), lim2, "energy", "dense")
    assert len(limited._PREPARED) == 3
    for d in (other_plant, other_tf):
        assert np.max(np.abs(d.result.basis_coefficients - fresh.result.basis_coefficients)) > 1e-6


@pytest.mark.parametrize("objective", ["energy", "peak"])
def test_dense_limited_design_matches_cvxpy(objective):
    """DAQP (least-distance form / proximal LP) against Clarabel on the same program: the torques
    agree to Clarabel's own accuracy (1e-8 gaps on O(1) data; 1e-6 of the peak leaves a margin)."""
    pl = TransferFunctionPlant(NUM, DEN)
    a = design_with_limits(pl, _plan(), Limits(torque=TAU), objective, "cvxpy")
    b = design_with_limits(pl, _plan(), Limits(torque=TAU), objective, "dense")
    t = np.linspace(0.0, 2.2, 4001)
    assert np.max(np.abs(a.result.torque(t) - b.result.torque(t))) <= 1e-6 * a.result.peak_torque
    assert b.result.backend_status.startswith("dense[daqp]")
    assert b.violations["torque"] <= 1e-3 and b.solves == b.iterations >= 1


def test_minimum_time_search_counts_every_solve_and_stays_within_20(monkeypatch):
    """The paper's task (p = 24, finite form): each solve counted (the feasibility LPs with their
    refinement rounds and the final energy design) -- against a count of the engine's solve calls
    themselves; the regula falsi search needs at most 20. Both methods' answers lie within one
    bracket of rel_tol = 1e-3 of each other."""
    import flexopt.inversion.limited as limited

    calls = []
    real = limited.solve_program
    monkeypatch.setattr(limited, "solve_program", lambda *a, **k: calls.append(1) or real(*a, **k))
    pl = TransferFunctionPlant(NUM, DEN)
    plan = OutputPlan(tf=2.0, yf=-0.35, coefficients=24, initial_conditions="rest", cancellation="finite")
    r = minimum_time(pl, plan, Limits(torque=TAU), method="dense")
    assert r.solves == len(calls) == sum(h["solves"] for h in r.history) + r.iterations
    assert 1 <= r.solves <= 20
    lo, hi = r.bracket
    assert lo < hi == r.tf and hi - lo <= 1e-3 * hi
    assert all(h["ratio"] > 1.0 for h in r.history if h["tf"] <= lo)
    assert r.violations["torque"] <= 1e-3
    ref = minimum_time(pl, plan, Limits(torque=TAU), method="cvxpy")
    assert ref.solves <= 20 and abs(ref.tf - r.tf) <= 2e-3 * r.tf


def test_direct_dense_method_matches_cvxpy():
    """The direct family on the dense backend: the energy QP's torque equal to Clarabel's (1e-10 gaps
    on O(1) data; 1e-6 of the limit leaves a margin), and the minimum-time search (10 LP feasibility
    checks, both certificates) ending on the same bracket within its tolerance."""
    from flexopt.direct import DirectSpec, direct_design

    pl = TransferFunctionPlant(NUM, DEN)
    lim = Limits(torque=TAU)
    energy = DirectSpec(yf=-0.35, samples=200, tf=2.0, limits=lim, objective="energy")
    a, b = direct_design(pl, energy, "cvxpy"), direct_design(pl, energy, "dense")
    assert np.max(np.abs(a.values - b.values)) <= 1e-6 * TAU and b.method == "dense"
    fastest = DirectSpec(yf=-0.35, samples=200, limits=lim, objective="time")
    a, b = direct_design(pl, fastest, "cvxpy"), direct_design(pl, fastest, "dense")
    assert b.n_solves <= 20 and abs(a.tf - b.tf) <= fastest.time_tol * a.tf
    assert b.limit_violations["torque"]["ratio"] <= 1.0 + 1e-3
