"""What the design-speed work keeps: caches that are reused and never stale, the dense backend's limited
designs equal to the CVXPY route's, the coefficient-first torque equal to the matrix route, and the
minimum-time searches' solve counts. Nothing here is timed (the times are in benchmarks/)."""

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from flexopt import plant as plant_module
from flexopt.engine import conic
from flexopt.inversion import program as program_module
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion import limited
from flexopt.inversion.factory import make_program
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.inversion.program import TorqueFunction
from flexopt.inversion.spec import InversionSpec
from flexopt.limits import LIMIT_TOLERANCE, Limits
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


# --- the tf-independent factors of the limited design (normalised time) -----------------------------------

#: a plant with a complex pair of stable zeros (-3 +- 40j) besides a real one on each side: the energy
#: factor's real and imaginary mode columns
COMPLEX_NUM = np.polymul(np.polymul([1.0, 6.0, 1609.0], [1.0, 30.0]), [-1.0, 60.0]) * 1e-3
COMPLEX_DEN = [1.0, 0.0, 20000.0, 0.0, 4e7, 0.0, 0.0]


def _clear_design_caches():
    limited._PREPARED.clear()
    conic._LD_MAPS.clear()
    program_module._unit_grid.cache_clear()
    program_module._unit_energy_basis.cache_clear()
    program_module._legendre_derivative_powers.cache_clear()


def test_derivative_powers_in_p_steps_equal_legder_of_the_identity():
    """One derivative step on the previous order's result is the arithmetic legder(I, r) makes: bit for bit."""
    for p in (1, 2, 12, 20, 24):
        new = program_module._legendre_derivative_powers.__wrapped__(p)
        for r in range(p):
            d = np.zeros((p, p))
            dr = npleg.legder(np.eye(p), r, scl=2.0, axis=0) if r else np.eye(p)
            d[: dr.shape[0]] = dr
            np.testing.assert_array_equal(new[r], d)


@pytest.mark.parametrize("num,den", [(NUM, DEN), (COMPLEX_NUM, COMPLEX_DEN)])
@pytest.mark.parametrize("form", ["laplace", "printed"])
@pytest.mark.parametrize("tf,p", [(1.9, 14), (2.2, 20), (3.0, 24)])
def test_energy_factor_has_the_quadrature_operators_norm(num, den, form, tf, p):
    """``energy_factor`` (p + k rows from the tf-independent Legendre factors) against the quadrature's
    ``energy_operator`` (thousands of rows): the same norm for every c to the rounding of the two
    factorisations, both backward stable (Householder QR / orthonormal projection: O(N p u) in the worst case
    on N nodes, seen ~u); 1e-13 of ||R|| ||c|| (~450 u) leaves a margin. The node sets differ (a ladder of
    node counts) but both quadratures are converged below rounding (>= 1 piece per 2 / |z| seconds)."""
    pl = TransferFunctionPlant(num, den)
    prog = make_program(InversionSpec(pl, OutputPlan(tf=tf, yf=-0.35, coefficients=p, cancellation=form,
                                                     initial_conditions="rest")))
    R, r = prog.energy_operator
    Rf, rf = prog.energy_factor
    assert not Rf.flags.writeable and not rf.flags.writeable  # cached on a program designs share
    assert Rf.shape == (p + sum(1 if zd.z.imag == 0 else 2 for zd in prog.stable), p) and not rf.any()
    scale = np.linalg.norm(R, 2)
    rng = np.random.default_rng(1)
    for c in rng.standard_normal((25, p)):
        got, want = np.linalg.norm(Rf @ c + rf), np.linalg.norm(R @ c + r)
        assert abs(got - want) <= 1e-13 * scale * np.linalg.norm(c)


def test_energy_factor_is_none_for_the_finite_form():
    prog = make_program(InversionSpec(TransferFunctionPlant(NUM, DEN), OutputPlan(tf=2.2, yf=-0.35, coefficients=20,
                                                                                  cancellation="finite")))
    assert prog.energy_factor is None


def test_energy_node_counts_form_a_ladder_at_least_as_fine_as_the_quadrature():
    counts = [program_module.energy_intervals(n) for n in range(1, 4100)]
    assert all(c >= min(n, 4000) for n, c in zip(range(1, 4100), counts)) and max(counts) == 4000
    assert np.all(np.diff(counts) >= 0) and len(set(counts)) <= 40  # a few node sets for any sweep
    # two tfs of a sweep share one node set (and its cached factors); p is part of the key
    progs = [make_program(InversionSpec(TransferFunctionPlant(NUM, DEN), _plan(tf=tf))) for tf in (2.21, 2.22)]
    assert len({program_module.energy_intervals(pr.quadrature_intervals) for pr in progs}) == 1
    a = program_module._unit_energy_basis(256, 20)
    assert program_module._unit_energy_basis(256, 20) is a
    assert program_module._unit_energy_basis(256, 24)[2].shape[1] == 24
    fresh = program_module._unit_energy_basis.__wrapped__(256, 20)  # the same computation, not cached
    for x, y in zip(a, fresh):
        np.testing.assert_array_equal(x, y)
    u, sw, Q, Rv = a
    assert np.max(np.abs(Q.T @ Q - np.eye(20))) <= 64 * 20 * EPS  # the analytic orthonormal factor, checked
    with pytest.raises(ValueError):
        Q[0, 0] = 0.0  # shared, so read-only


def test_dense_grid_in_normalised_time_is_shared_over_tf_and_within_an_ulp_of_linspace():
    pl = TransferFunctionPlant(NUM, DEN)
    limited._PREPARED.clear()
    a = limited._prepare(pl, _plan(tf=2.2), "dense", 300)
    b = limited._prepare(pl, _plan(tf=2.3), "dense", 300)
    assert a.vander.base is b.vander.base  # one Vandermonde matrix for every tf (same grid size)
    c = limited._prepare(pl, _plan(tf=2.2, p=24), "dense", 300)
    assert c.vander.shape == (a.t_dense.size, 24)
    for prep in (a, b):
        tf = prep.prog.tf
        ref = np.linspace(0.0, np.nextafter(tf, 0), prep.t_dense.size)
        assert prep.t_dense[0] == 0.0 and prep.t_dense[-1] == ref[-1]
        assert np.max(np.abs(prep.t_dense - ref)) <= 2 * np.spacing(tf)
        np.testing.assert_array_equal(prep.vander, npleg.legvander(np.linspace(-1.0, 1.0, ref.size), 19))


def test_finite_form_keeps_only_the_rows_before_tf_with_the_same_values():
    """The finite form's grid runs past tf: its matrix keeps the rows before tf (what on_grid's ``V[t < tf]``
    copied per call), bit for bit; the values equal the whole matrix's bit for bit given C-ordered, and to the
    rounding of the products (a few u of the largest value; 64 u with margin) as kept, Fortran-ordered."""
    prog = make_program(InversionSpec(TransferFunctionPlant(NUM, DEN), OutputPlan(tf=2.2, yf=-0.35, coefficients=20,
                                                                                  cancellation="finite")))
    prep = limited._Prepared(prog, 300)
    t = prep.t_dense
    full = npleg.legvander(2.0 * t / prog.tf - 1.0, prog.p - 1)
    assert prep.vander.shape == (int(np.sum(t < prog.tf)), prog.p)
    np.testing.assert_array_equal(prep.vander, full[t < prog.tf])
    c = np.random.default_rng(2).standard_normal(prog.p)
    for k in (0, 1):
        f = TorqueFunction(prog, c, derivative=k)
        np.testing.assert_array_equal(f.on_grid(t, np.ascontiguousarray(prep.vander)), f.on_grid(t, full))
        # Fortran-ordered (as kept): the products summed in another order, within their rounding
        got, want = f.on_grid(t, prep.vander), f.on_grid(t, full)
        assert np.max(np.abs(got - want)) <= 64 * EPS * np.max(np.abs(want))
    with pytest.raises(ValueError):
        f.on_grid(t, full[:10])


@pytest.mark.parametrize("form", ["laplace", "finite"])
def test_cached_limited_design_is_bit_identical_to_one_with_every_cache_cleared(form):
    """The caches (dense grid, energy factors, prepared programs, least-distance maps, derivative powers)
    give the answer an empty cache gives, bit for bit: never stale for a new tf, a new limit, a new plant
    object with equal coefficients, another p."""
    pl = TransferFunctionPlant(NUM, DEN)

    def plan(tf, p=20):
        return OutputPlan(tf=tf, yf=-0.35, coefficients=p, initial_conditions="rest", cancellation=form)

    # at tf = 2.35 the free design peaks at ~0.934 TAU (both forms): 0.92 and 0.90 TAU are active limits
    cases = [(pl, plan(2.2), Limits(torque=TAU)), (pl, plan(2.35), Limits(torque=0.92 * TAU)),
             (pl, plan(2.35), Limits(torque=0.90 * TAU)),
             (TransferFunctionPlant(NUM, DEN), plan(2.35), Limits(torque=0.92 * TAU)),
             (pl, plan(2.35, p=22), Limits(torque=0.92 * TAU))]
    warm = [design_with_limits(*case, "energy", "dense") for case in cases]
    for case, w in zip(cases, warm):
        _clear_design_caches()
        cold = design_with_limits(*case, "energy", "dense")
        np.testing.assert_array_equal(w.result.basis_coefficients, cold.result.basis_coefficients)
        assert (w.worst, w.violations, w.result.energy, w.result.peak_torque) == \
            (cold.worst, cold.violations, cold.result.energy, cold.result.peak_torque)
    coeffs = [w.result.basis_coefficients for w in warm]
    assert np.max(np.abs(coeffs[1] - coeffs[0])) > 1e-6  # a new tf
    assert np.max(np.abs(coeffs[2] - coeffs[1])) > 1e-6 * np.max(np.abs(coeffs[1]))  # a new (active) limit
    tol = 1.0 + LIMIT_TOLERANCE  # the verification's own acceptance of a met limit
    assert warm[1].result.peak_torque <= 0.92 * TAU * tol and warm[2].result.peak_torque <= 0.90 * TAU * tol
    np.testing.assert_array_equal(coeffs[3], coeffs[1])  # a new plant object with equal coefficients
    assert coeffs[4].size == 22


def test_energy_factor_route_equals_the_quadrature_route_to_the_conditioning():
    """The limited design with the p + k-row energy factor against the same design on the quadrature's
    operator (the route before): the coefficients agree to ~(cond(A_eq) + cond(R Z)^2) u relative, cond(A_eq)
    ~ 8e3 and cond(R Z) ~ 10 on these plans (Z the equalities' null space), i.e. ~2e-12; 2e-11 with margin
    (seen <= 6e-14). Same status and number of rounds, violations and peak to the same relative digits."""
    pl = TransferFunctionPlant(NUM, DEN)
    for tf in (1.9, 2.2, 2.6, 3.0):
        limited._PREPARED.clear()
        new = design_with_limits(pl, _plan(tf=tf), Limits(torque=TAU), "energy", "dense")
        prep = limited._prepare(pl, _plan(tf=tf), "dense", 300)
        R, r = prep.prog.energy_operator
        small = limited.compress(limited.EqualityQP(R=R, r=r, A=prep.prog.A_eq, b=prep.prog.b_eq))
        c = limited.solve_qp(small, "analytic", {"precondition": False}).c
        s = np.linalg.norm(small.R @ c + small.r)
        prep._energy, prep._energy_rows = (small.R / s, small.r / s), (small.R, small.r)  # the quadrature route
        old = design_with_limits(pl, _plan(tf=tf), Limits(torque=TAU), "energy", "dense")
        ca, cb = new.result.basis_coefficients, old.result.basis_coefficients
        assert np.max(np.abs(ca - cb)) <= 2e-11 * np.max(np.abs(cb))
        assert (new.result.status, new.iterations) == (old.result.status, old.iterations)
        assert new.violations["torque"] == pytest.approx(old.violations["torque"], abs=1e-9)
        assert new.result.energy == pytest.approx(old.result.energy, rel=1e-10)


@pytest.mark.parametrize("num,den", [(NUM, DEN), (COMPLEX_NUM, COMPLEX_DEN)])
@pytest.mark.parametrize("form", ["laplace", "finite"])
def test_torque_and_rate_together_equal_each_on_its_own(num, den, form):
    """The verification evaluates the torque and its rate sharing each mode's exponential: the same values
    as each function's own on_grid, bit for bit (real and complex modes, a grid past tf)."""
    prog = make_program(InversionSpec(TransferFunctionPlant(num, den), OutputPlan(tf=2.2, yf=-0.35, coefficients=20,
                                                                                  cancellation=form)))
    prep = limited._Prepared(prog, 300)
    c = np.random.default_rng(3).standard_normal(prog.p)
    tau, rate = prep.values_together(c)
    np.testing.assert_array_equal(tau, prep.values(c))
    np.testing.assert_array_equal(rate, prep.values(c, derivative=1))


def test_unit_grid_serves_every_p_from_one_matrix_with_legvanders_values():
    """The exact inversion's peak search (p = 12) and a limited design (p = 20) share one grid matrix: its
    first p columns, equal to legvander(x, p - 1) bit for bit (a column of the recurrence does not depend on
    the degree), Fortran-ordered as legvander's; a size beyond the cap builds only p columns."""
    program_module._unit_grid.cache_clear()
    x, V12 = program_module.unit_grid(20001, 12)
    _, V20 = program_module.unit_grid(20001, 20)
    assert V12.base is V20.base and program_module._unit_grid.cache_info().currsize == 1
    for V in (V12, V20):
        np.testing.assert_array_equal(V, npleg.legvander(x, V.shape[1] - 1))
        assert V.flags.f_contiguous and not V.flags.writeable
    big = program_module.UNIT_GRID_MAX // 12
    assert program_module.unit_grid(big, 12)[1].base.shape == (12, big)  # p columns only: within the cap
    program_module._unit_grid.cache_clear()


def test_limited_result_reads_the_verification_grid_to_the_rounding_of_the_closed_form():
    """The limited design's result takes its peak search's values, tau(tf-) and the torque's term sizes from
    what the design computed already: tau(tf-) equal to the closed form's own evaluation to its rounding
    (u times the terms' sizes, a few units; 64 with margin), the amplification the program's bit for bit."""
    d = design_with_limits(TransferFunctionPlant(NUM, DEN), _plan(), Limits(torque=TAU), "energy", "dense")
    res, prog = d.result, d.result.program
    direct = float(prog.torque(res.basis_coefficients, np.array([np.nextafter(res.tf, 0)]))[0])
    assert abs(res.torque_at_tf - direct) <= 64 * EPS * prog.term_size(res.basis_coefficients)
    assert res.torque_amplification == prog.term_size(res.basis_coefficients) / res.peak_torque
