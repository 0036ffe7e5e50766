"""The design engine's pieces on their own: the minimum-time search, the refinement loop, the dense
verification helpers and the standard program's preconditioning and backends."""

import math

import numpy as np
import pytest

from flexopt.engine.conic import ConicProgram, solve_program
from flexopt.engine.search import SearchFailed, search_minimum_time
from flexopt.engine.verify import limit_entry, local_maxima, refine
from flexopt.errors import InvalidInputError
from flexopt.status import Status

T_STAR = 1.2345  # the shortest feasible time of the synthetic question below


def _question(t_star=T_STAR):
    calls = []

    def feasible(t):
        calls.append(t)
        return t >= t_star, {"t": t}

    return feasible, calls


def test_bisection_keeps_infeasible_lo_and_feasible_hi():
    feasible, calls = _question()
    br = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-6)
    assert br.lo < T_STAR <= br.hi and br.hi - br.lo <= 1e-6 * br.hi
    assert calls[:2] == [1.0, 2.0] and br.evaluations == len(calls) and br.expansions == 0
    assert br.hi_value == {"t": br.hi} and br.lo_value == {"t": br.lo}
    assert [ok for _, ok in br.history] == [t >= T_STAR for t in calls]


def test_a_feasible_bound_is_the_answer():
    feasible, calls = _question(t_star=0.5)
    br = search_minimum_time(feasible, 1.0, rel_tol=1e-6, lo_is_bound=True)
    assert (br.lo, br.hi, br.evaluations, calls) == (1.0, 1.0, 1, [1.0])


def test_feasible_lo_moves_down_and_infeasible_hi_moves_up():
    feasible, _ = _question()
    down = search_minimum_time(feasible, 2.0, rel_tol=1e-4, shrink=2.0)  # 2 feasible -> lo = 1
    assert down.expansions == 1 and down.lo < T_STAR <= down.hi
    feasible, calls = _question()
    up = search_minimum_time(feasible, 0.1, hi=0.2, rel_tol=1e-4, grow=2.0)  # 0.2, 0.4, 0.8, 1.6
    assert up.expansions == 3 and calls[:5] == [0.1, 0.2, 0.4, 0.8, 1.6] and up.lo < T_STAR <= up.hi
    feasible, calls = _question()
    unchecked = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-4, check_lo=False)
    assert calls[0] == 2.0 and 1.0 not in calls and unchecked.lo < T_STAR <= unchecked.hi


@pytest.mark.parametrize("kwargs,direction", [
    (dict(lo=0.1, hi=0.2, hi_max=1.0), "up"),          # T* beyond hi_max
    (dict(lo=0.1, hi=0.2, max_expansions=2), "up"),    # 0.2, 0.4, 0.8: two moves are not enough
    (dict(lo=5.0, lo_min=2.0), "down"),               # feasible down to lo_min
])
def test_no_bracket_is_search_failed(kwargs, direction):
    feasible, _ = _question()
    with pytest.raises(SearchFailed) as info:
        search_minimum_time(feasible, rel_tol=1e-4, **kwargs)
    assert info.value.direction == direction and info.value.lo <= (info.value.hi or math.inf)


def test_a_tolerance_below_floating_point_still_ends():
    feasible, _ = _question()
    br = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-300)
    assert br.lo < br.hi and np.nextafter(br.lo, np.inf) == br.hi


def test_refine_counts_rounds_and_refinements():
    answers = iter(range(10))

    def check_after(k):  # the check passes on round k, adding constraints before
        return lambda n: (n, n + 1 >= k, n + 1 < k, {"n": n})

    out = refine(lambda: next(answers), check_after(3), max_rounds=5)
    assert (out.rounds, out.refinements, out.converged, out.exhausted) == (3, 2, True, False)
    assert [h["round"] for h in out.history] == [1, 2, 3] and out.solution == 2
    answers = iter(range(10))
    out = refine(lambda: next(answers), check_after(9), max_rounds=4)
    assert (out.rounds, out.refinements, out.converged, out.exhausted) == (4, 4, False, True)
    out = refine(lambda: None, check_after(1), max_rounds=4)  # no usable point: stop at once
    assert (out.solution, out.rounds, out.converged) == (None, 1, False)
    stalled = refine(lambda: 0, lambda n: (n, False, False, {}), max_rounds=4)  # nothing to add
    assert (stalled.rounds, stalled.converged, stalled.exhausted) == (1, False, False)


def test_local_maxima_and_limit_entry():
    v = np.array([3.0, 1.0, 2.0, 1.0, 5.0, 4.0, 4.5])
    np.testing.assert_array_equal(local_maxima(v, 1.5), [4, 6, 0, 2])  # ends count, largest first
    np.testing.assert_array_equal(local_maxima(v, 2.5, max_points=2), [4, 6])
    assert local_maxima(v, 10.0).size == 0
    t = np.linspace(0.0, 0.6, 7)
    assert limit_entry(-v, t, 4.0) == {"worst": 5.0, "limit": 4.0, "ratio": 1.25, "at_s": pytest.approx(0.4)}


def _peak_program():
    """min s  s.t. x1 + x2 = 1, |x1 - 2 x2| <= s, 0 <= x <= 0.9 (solution x = (2/3, 1/3), s = 0)."""
    A = np.array([[1.0, 1.0, 0.0], [1.0, -2.0, -1.0], [1.0, -2.0, 1.0]])
    return ConicProgram(g=np.array([0.0, 0.0, 1.0]), A=A, lba=np.array([1.0, -np.inf, 0.0]),
                        uba=np.array([1.0, 0.0, np.inf]), lbx=np.array([0.0, 0.0, -np.inf]),
                        ubx=np.array([0.9, 0.9, np.inf]))


@pytest.mark.parametrize("backend", ["cvxpy", "highs", "ipopt", "dense"])
def test_preconditioning_keeps_the_solution_with_bounds_and_a_free_variable(backend):
    """Preconditioned over the columns the equalities touch; the peak variable and the bounds carried
    through. The answer is the exact vertex; tolerance: the backends' own (1e-8 on O(1) data)."""
    for pre in (False, True):
        res = solve_program(_peak_program(), backend, {"precondition": pre})
        assert res.status.ok
        np.testing.assert_allclose(res.x, [2 / 3, 1 / 3, 0.0], atol=1e-7)


@pytest.mark.parametrize("backend", ["cvxpy", "highs", "ipopt", "dense"])
def test_preconditioning_an_lp_without_equalities_is_a_no_op(backend):
    """Nothing for the QR to act on: min x1 + x2 s.t. x1 + x2 >= 1, x >= 0 (optimum 1)."""
    prog = ConicProgram(g=np.ones(2), A=np.array([[1.0, 1.0]]), lba=np.array([1.0]), uba=np.array([np.inf]),
                        lbx=np.zeros(2), ubx=np.full(2, np.inf))
    res = solve_program(prog, backend, {"precondition": True})
    assert res.status.ok and float(np.sum(res.x)) == pytest.approx(1.0, abs=1e-7)


def test_least_squares_objective_without_forming_h():
    """min ||x - (1, 2)||^2 s.t. x1 + x2 = 1: x = (0, 1) on every backend (H formed only for HiGHS)."""
    prog = ConicProgram(g=np.zeros(2), A=np.array([[1.0, 1.0]]), lba=np.ones(1), uba=np.ones(1),
                        lbx=np.full(2, -np.inf), ubx=np.full(2, np.inf), R=np.eye(2), r=-np.array([1.0, 2.0]))
    for backend in ("cvxpy", "highs", "ipopt", "dense"):
        res = solve_program(prog, backend)
        np.testing.assert_allclose(res.x, [0.0, 1.0], atol=1e-7)


def test_bad_casadi_option_is_an_input_error():
    with pytest.raises(InvalidInputError) as info:
        solve_program(_peak_program(), "ipopt", {"ipopt": {"no_such_option": 1}})
    assert info.value.field == "options.ipopt"
    with pytest.raises(InvalidInputError) as info:
        solve_program(_peak_program(), "gurobi")
    assert info.value.field == "backend"


@pytest.mark.parametrize("backend", ["cvxpy", "dense"])
def test_infeasible_program_has_no_x(backend):
    prog = ConicProgram(g=np.ones(1), A=np.array([[1.0]]), lba=np.array([2.0]), uba=np.array([np.inf]),
                        lbx=np.zeros(1), ubx=np.ones(1))
    res = solve_program(prog, backend)
    assert res.status is Status.INFEASIBLE and res.x is None
    lsq = ConicProgram(g=np.zeros(1), A=prog.A, lba=prog.lba, uba=prog.uba, lbx=prog.lbx, ubx=prog.ubx,
                       R=np.eye(1), r=np.zeros(1))
    res = solve_program(lsq, backend)
    assert res.status is Status.INFEASIBLE and res.x is None


def _random_program(seed, lp=False):
    """A well-scaled random program: 8 variables, 2 equalities, 30 two-sided rows, a box on 3 variables
    (feasible: every row holds at x = 0 with margin, and so do the equalities, b = A_eq x_feasible)."""
    rng = np.random.default_rng(seed)
    n = 8
    Aeq = rng.normal(size=(2, n))
    xf = 0.1 * rng.normal(size=n)
    Ai = rng.normal(size=(30, n))
    A = np.vstack([Aeq, Ai])
    lba = np.concatenate([Aeq @ xf, Ai @ xf - rng.uniform(0.05, 0.5, 30)])
    uba = np.concatenate([Aeq @ xf, Ai @ xf + rng.uniform(0.05, 0.5, 30)])
    lbx, ubx = np.full(n, -np.inf), np.full(n, np.inf)
    lbx[:3], ubx[:3] = xf[:3] - 0.2, xf[:3] + 0.2
    if lp:
        return ConicProgram(g=rng.normal(size=n), A=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    return ConicProgram(g=0.1 * rng.normal(size=n), A=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
                        R=rng.normal(size=(n + 1, n)), r=3.0 * rng.normal(size=n + 1))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_dense_backend_matches_cvxpy_on_least_squares_and_highs_on_lps(seed):
    """DAQP on the reduced least-distance form (equalities eliminated) against CVXPY/Clarabel, and on
    the LP against CasADi's HiGHS and HiGHS called directly. Tolerance: the interior-point and simplex
    answers' own accuracy on O(1) data (Clarabel's 1e-8 default gaps; the optimum is a vertex or a
    unique minimiser, so x itself is determined)."""
    qp = _random_program(seed)
    a, b = solve_program(qp, "cvxpy"), solve_program(qp, "dense")
    assert a.status is Status.OPTIMAL and b.status is Status.OPTIMAL and b.backend == "dense[daqp]"
    np.testing.assert_allclose(b.x, a.x, atol=1e-6)
    assert qp.violation(b.x) <= 1e-9
    lp = _random_program(seed, lp=True)
    ref = solve_program(lp, "highs")
    for opts in ({}, {"lp_solver": "highs"}):
        res = solve_program(lp, "dense", opts)
        assert res.status is Status.OPTIMAL, res.backend_status
        assert float(lp.g @ res.x) == pytest.approx(float(lp.g @ ref.x), abs=1e-8)
        assert lp.violation(res.x) <= 1e-8


def test_dense_least_distance_map_is_reused_but_never_stale():
    """The map (equalities eliminated, objective triangularised) is kept per exact data: a program with
    other rows but the same equalities and objective reuses it and equals a solve without the cache
    bit for bit; another objective gets another map and another answer."""
    from flexopt.engine import conic

    qp = _random_program(4)
    wider = np.r_[0.0, 0.0, np.full(30, 0.01)]  # the inequality rows only (the first two are the equalities)
    other_rows = ConicProgram(g=qp.g, A=qp.A, lba=qp.lba - wider, uba=qp.uba + wider, lbx=qp.lbx, ubx=qp.ubx,
                              R=qp.R, r=qp.r)
    conic._LD_MAPS.clear()
    solve_program(qp, "dense")
    cached = solve_program(other_rows, "dense")
    assert len(conic._LD_MAPS) == 1
    conic._LD_MAPS.clear()
    fresh = solve_program(other_rows, "dense")
    np.testing.assert_array_equal(cached.x, fresh.x)
    shifted = ConicProgram(g=qp.g, A=qp.A, lba=qp.lba, uba=qp.uba, lbx=qp.lbx, ubx=qp.ubx, R=qp.R, r=qp.r + 1.0)
    moved = solve_program(shifted, "dense")
    assert len(conic._LD_MAPS) == 2 and np.max(np.abs(moved.x - fresh.x)) > 1e-6


def test_margin_search_closes_the_bracket_in_fewer_evaluations():
    """With a feasibility margin (here log(t* / t), feasible when <= 0) the regula falsi steps keep an
    infeasible lo and a feasible hi, close to rel_tol, and need fewer evaluations than bisection."""
    feasible, calls = _question()
    plain = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-6, check_lo=False)
    n_plain = len(calls)
    calls.clear()
    br = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-6, check_lo=False,
                             margin=lambda v: math.log(T_STAR / v["t"]))
    assert br.lo < T_STAR <= br.hi and br.hi - br.lo <= 1e-6 * br.hi
    assert plain.lo < T_STAR <= plain.hi
    assert br.evaluations == len(calls) < n_plain
    # growing from below: the secant through two infeasible times jumps toward the answer
    calls.clear()
    br = search_minimum_time(feasible, 0.2, hi=0.25, rel_tol=1e-6, check_lo=False, grow=1.6, max_expansions=100,
                             margin=lambda v: math.log(T_STAR / v["t"]))
    assert br.lo < T_STAR <= br.hi and br.hi - br.lo <= 1e-6 * br.hi


@pytest.mark.parametrize("bad", [-math.inf, math.nan])
def test_margin_search_falls_back_to_bisection_on_a_non_finite_margin(bad):
    """A margin that is -inf or NaN at the feasible end (log of a ratio 0, or of a round-off negative
    one) must not stop the search with the bracket open: the step falls back to bisection."""
    feasible, calls = _question()
    br = search_minimum_time(feasible, 1.0, hi=2.0, rel_tol=1e-6, check_lo=False,
                             margin=lambda v: bad if v["t"] >= T_STAR else math.log(T_STAR / v["t"]))
    assert br.lo < T_STAR <= br.hi and br.hi - br.lo <= 1e-6 * br.hi


@pytest.mark.parametrize("seed", range(8))
def test_dense_backend_with_an_inequality_the_equalities_imply(seed):
    """An inequality that is a combination of the equality rows (tight at their value) leaves a
    round-off row after the elimination: it must be read as the constant it is, not normalised into
    a spurious unit-norm constraint (which returned a feasible but non-optimal point as optimal).
    Against CVXPY/Clarabel on the same program; tolerance as in the random-program test above."""
    qp = _random_program(seed)
    eq = np.flatnonzero(qp.equalities)
    assert eq.size >= 2
    rng = np.random.default_rng(100 + seed)
    w = rng.normal(size=eq.size)
    row, val = w @ qp.A[eq], float(w @ qp.lba[eq])
    implied = ConicProgram(g=qp.g, A=np.vstack([qp.A, row]), lba=np.append(qp.lba, -np.inf),
                           uba=np.append(qp.uba, val), lbx=qp.lbx, ubx=qp.ubx, R=qp.R, r=qp.r)
    a, b = solve_program(implied, "cvxpy"), solve_program(implied, "dense")
    assert a.status is Status.OPTIMAL and b.status is Status.OPTIMAL
    np.testing.assert_allclose(b.x, a.x, atol=1e-6)


def test_dense_backend_linear_algebra_shortcuts_are_bit_identical_to_the_library_calls():
    """The dense backend's triangular solves (LAPACK dtrtrs as scipy's solve_triangular calls it) and row norms
    (the reduction np.linalg.norm makes) give the library calls' results bit for bit, and refuse what they
    refuse (non-finite data, a singular factor)."""
    from scipy.linalg import solve_triangular

    from flexopt.engine import conic

    rng = np.random.default_rng(0)
    for n in (1, 3, 6, 14):
        T = np.linalg.qr(rng.standard_normal((n + 5, n)), mode="r")[:n, :n]
        for B in (rng.standard_normal(n), np.eye(n), rng.standard_normal((n, 3))):
            for trans in (False, True):
                for M in (T, np.asfortranarray(T)):
                    np.testing.assert_array_equal(conic._upper_solve(M, B, transpose=trans),
                                                  solve_triangular(M, B, trans="T" if trans else 0))
        A = rng.standard_normal((40, n))
        np.testing.assert_array_equal(conic._row_norms(A), np.linalg.norm(A, axis=1))
    with pytest.raises(np.linalg.LinAlgError):
        conic._upper_solve(np.diag([1.0, 0.0]), np.ones(2))
    with pytest.raises(ValueError):
        conic._upper_solve(np.diag([1.0, np.nan]), np.ones(2))
