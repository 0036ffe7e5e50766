"""Only a proven infeasibility says "infeasible": solver failures of the inversion backends and of
the limited design are :class:`SolverError` (exit 4) with the mapped status, numerically singular
conditions are one typed outcome (:class:`SingularConditionsError`) whichever backend meets them,
and IPOPT's ``Search_Direction_Becomes_Too_Small`` is a failure unless its point passes the
residual check."""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.cli import main
from flexopt.errors import NoSolutionError, SingularConditionsError, SolverError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion import backends as inv_backends
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.inversion.factory import make_program
from flexopt.inversion.spec import InversionSpec
from flexopt.limits import Limits
from flexopt.plant import TransferFunctionPlant
from flexopt.status import IPOPT_STALLED, IPOPT_STATUS, MPC_IPOPT_STATUS, Status, ipopt_status

from _problem_texts import PLANT_EQ17

PLANT = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])
TAU_MAX = 6.139e-3
LIMITED_PLAN = OutputPlan(tf=2.2, yf=-0.35, coefficients=20, initial_conditions="rest")

#: (s - 1)/s^2 from rest, laplace form, n_initial = n_final = 1, p = 3: the conditions a1 = 0,
#: 2 a2 + 4 a3 = 1, a2 + 2 a3 = 0 (Legendre-free hand calculation: a2 = -2 a3 and
#: a3 (tf^2 - 2 tf) = yf) are exactly singular at tf = 2/z = 2 s
SINGULAR_PLANT = TransferFunctionPlant([1.0, -1.0], [1.0, 0.0, 0.0])
SINGULAR_PLAN = OutputPlan(tf=2.0, yf=1.0, n_initial=1, n_final=1, cancellation="laplace",
                           initial_conditions="rest")

#: five unstable zeros within 0.4 % (10, 10.01, ..., 10.04, with their mirror images), the
#: paper's plan: condition number 8e16. Before, CVXPY and CasADi answered "optimal" there with
#: peak torques 7.7e9 and 3.7e12 while the analytic backend refused
_Z = [10.0 * (1 + 1e-3 * j) for j in range(5)]
CLUSTERED_PLANT = TransferFunctionPlant(list(np.poly(_Z + [-z for z in _Z]).real),
                                        list(np.polymul([1.0, 0.0, 0.0],
                                                        np.poly([30j * (i + 1) for i in range(5)]
                                                                + [-30j * (i + 1) for i in range(5)]).real)))


# --------------------------------------------------------------------------- singular conditions
@pytest.mark.parametrize("method", ["analytic", "cvxpy", "casadi"])
@pytest.mark.parametrize("plant,plan", [(SINGULAR_PLANT, SINGULAR_PLAN),
                                        (CLUSTERED_PLANT, OutputPlan(tf=2.0, yf=1.0))],
                         ids=["exactly-singular-tf", "clustered-zeros"])
def test_singular_conditions_are_one_typed_outcome_for_every_backend(plant, plan, method):
    with pytest.raises(SingularConditionsError) as info:
        stable_inversion(plant, plan, method)
    err = info.value
    assert err.status is Status.SOLVER_ERROR and err.exit_code == 4
    assert err.condition_number is not None and err.condition_number > inv_backends.SINGULAR_CONDITION
    assert "condition number" in err.cause and "change tf" in str(err)
    assert not isinstance(err, NoSolutionError)


#: four unstable zeros within 0.3 % (10, 10.01, 10.02, 10.03 and mirrors): condition number ~1e14,
#: between INACCURATE_CONDITION (1e12) and SINGULAR_CONDITION (1e15)
_Z4 = [10.0 * (1 + 1e-3 * j) for j in range(4)]
ILL_PLANT = TransferFunctionPlant(list(np.poly(_Z4 + [-z for z in _Z4]).real),
                                  list(np.polymul([1.0, 0.0, 0.0],
                                                  np.poly([30j * (i + 1) for i in range(4)]
                                                          + [-30j * (i + 1) for i in range(4)]).real)))
ILL_PLAN = OutputPlan(tf=2.0, yf=1.0, initial_conditions="rest")


@pytest.mark.parametrize("method", ["analytic", "cvxpy", "casadi"])
def test_ill_conditioned_conditions_are_inaccurate_whichever_backend(method):
    """The same data, the same status: IPOPT converged there and said "optimal" (Solve_Succeeded)."""
    cond = float(np.linalg.cond(make_program(InversionSpec(ILL_PLANT, ILL_PLAN)).A_eq))
    assert inv_backends.INACCURATE_CONDITION < cond < inv_backends.SINGULAR_CONDITION
    res = stable_inversion(ILL_PLANT, ILL_PLAN, method)
    assert res.status is Status.INACCURATE
    assert res.reason is not None


def test_linalg_error_of_the_analytic_backend_is_singular_conditions(monkeypatch):
    """A LinAlgError in the solve is the same situation as singular conditions, with its text as the cause."""
    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(inv_backends, "_null_space_solve", broken)
    with pytest.raises(SingularConditionsError) as info:
        stable_inversion(PLANT, OutputPlan(tf=2.7, yf=-0.35, coefficients=16))
    assert "Singular matrix" in info.value.cause and info.value.status is Status.SOLVER_ERROR


@pytest.mark.parametrize("method", ["cvxpy", "casadi"])
def test_singular_conditions_under_limits_are_not_infeasible(method):
    with pytest.raises(SingularConditionsError) as info:
        design_with_limits(SINGULAR_PLANT, SINGULAR_PLAN, Limits(torque=10.0), "energy", method)
    assert info.value.backend == method and info.value.condition_number > 1e15


@pytest.mark.parametrize("limits", ["", "[limits]\ntorque = 10.0\n"], ids=["unconstrained", "limited"])
def test_singular_conditions_through_cli_exit_4_with_the_cause(tmp_path, capsys, limits):
    f = tmp_path / "p.toml"
    f.write_text('[plant]\nnum = [1.0, -1.0]\nden = [1.0, 0.0, 0.0]\n[inversion]\ntf = 2.0\nyf = 1.0\n'
                 'n_initial = 1\nn_final = 1\ncancellation = "laplace"\ninitial_conditions = "rest"\n' + limits)
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 4
    err = capsys.readouterr().err
    assert err.startswith("flexopt: solver failed") and len(err.strip().splitlines()) == 1
    assert "singular" in err and "condition number" in err and "change tf" in err
    assert "Traceback" not in err and not out.exists()


def test_a_backend_infeasible_answer_on_full_rank_conditions_is_a_solver_error():
    """c1 + c2 = 1, c1 + (1 + 1e-10) c2 = -1 has a solution (c2 = -2e10); CVXPY (Clarabel) and
    IPOPT answer "infeasible" (Infeasible_Problem_Detected): their failure, not the program's."""
    A = np.array([[1.0, 1.0, 0.0], [1.0, 1.0 + 1e-10, 0.0]])
    qp = inv_backends.EqualityQP(R=np.eye(3), r=np.zeros(3), A=A, b=np.array([1.0, -1.0]))
    c = inv_backends.solve_qp(qp, "analytic").c
    np.testing.assert_allclose(A @ c, qp.b, atol=1e-5)  # the program has a solution
    for method, word in (("cvxpy", "infeasible"), ("casadi", "Infeasible_Problem_Detected")):
        res = inv_backends.solve_qp(qp, method)
        assert res.backend_status == word
        assert res.status is Status.SOLVER_ERROR and np.all(np.isnan(res.c))


# --------------------------------------------------------------------------- IPOPT's stalled search direction
def test_stalled_search_direction_is_a_failure_unless_the_residual_check_passes():
    assert IPOPT_STATUS[IPOPT_STALLED] is Status.SOLVER_ERROR
    assert MPC_IPOPT_STATUS[IPOPT_STALLED] is Status.SOLVER_ERROR
    assert ipopt_status(IPOPT_STALLED) == (Status.SOLVER_ERROR, None)
    assert ipopt_status(IPOPT_STALLED, 2e-13, 1e-13) == (Status.SOLVER_ERROR, None)
    assert ipopt_status(IPOPT_STALLED, float("nan"), 1e-13) == (Status.SOLVER_ERROR, None)
    status, note = ipopt_status(IPOPT_STALLED, 5e-14, 1e-13)
    assert status is Status.INACCURATE and note.startswith(f"{IPOPT_STALLED}: residual check passed")
    assert ipopt_status("Solve_Succeeded", 1.0, 1e-13) == (Status.OPTIMAL, None)  # only the stall is judged
    assert ipopt_status("Restoration_Failed", table=MPC_IPOPT_STATUS) == (Status.INFEASIBLE, None)


def _stalled_stats(monkeypatch):
    """IPOPT's word replaced by Search_Direction_Becomes_Too_Small (the point is IPOPT's real one) in the
    design engine's IPOPT backend (a CasADi ``nlpsol`` Function)."""
    import casadi as ca

    real = ca.Function.stats

    def stats(self, *args):
        return {**real(self, *args), "return_status": IPOPT_STALLED}

    monkeypatch.setattr(ca.Function, "stats", stats)


def test_casadi_stalled_point_that_meets_the_equalities_is_accepted_and_says_so(monkeypatch):
    _stalled_stats(monkeypatch)
    plan = OutputPlan(tf=2.7, yf=-0.35, coefficients=16)
    qp_res = inv_backends.BACKENDS["casadi"]
    prog_res = stable_inversion(PLANT, plan, "casadi")
    assert prog_res.status is Status.INACCURATE
    assert "accepted" in prog_res.backend_status and "residual check passed" in prog_res.backend_status
    from flexopt.inversion.factory import make_program
    from flexopt.inversion.spec import InversionSpec

    prog = make_program(InversionSpec(PLANT, plan))
    R, r = prog.energy_operator
    res = qp_res(inv_backends.compress(inv_backends.EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq)), {})
    assert res.info["accepted_after"].startswith(f"{IPOPT_STALLED}: residual check passed")
    ref = stable_inversion(PLANT, plan, "analytic")
    t = np.linspace(0.0, 2.7, 2001, endpoint=False)
    np.testing.assert_allclose(prog_res.torque(t), ref.torque(t), atol=1e-6 * ref.peak_torque)


def test_casadi_stalled_point_that_misses_the_equalities_is_a_solver_error(monkeypatch):
    """Stopped at its first point (max_iter = 0), IPOPT's point does not meet the equalities."""
    _stalled_stats(monkeypatch)
    with pytest.raises(SolverError) as info:
        stable_inversion(PLANT, OutputPlan(tf=2.7, yf=-0.35, coefficients=16), "casadi", {"ipopt": {"max_iter": 0}})
    assert info.value.status is Status.SOLVER_ERROR and info.value.backend_status == IPOPT_STALLED


def test_limited_casadi_stalled_point_that_misses_the_constraints_is_a_solver_error(monkeypatch):
    _stalled_stats(monkeypatch)
    with pytest.raises(SolverError) as info:
        design_with_limits(PLANT, LIMITED_PLAN, Limits(torque=TAU_MAX), "energy", "casadi",
                           options={"ipopt": {"max_iter": 0}})
    assert not isinstance(info.value, NoSolutionError)
    assert info.value.status is Status.SOLVER_ERROR and IPOPT_STALLED in info.value.backend_status


# --------------------------------------------------------------------------- the limited design
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
@pytest.mark.parametrize("method,options,status,word", [
    ("casadi", {"ipopt": {"max_iter": 0}}, Status.ITERATION_LIMIT, "Maximum_Iterations_Exceeded"),
    ("cvxpy", {"max_iter": 1}, Status.ITERATION_LIMIT, "user_limit"),
], ids=["ipopt-max-iter", "clarabel-max-iter"])
def test_limited_design_solver_stop_is_a_solver_error_not_infeasible(method, options, status, word):
    """A real stop without an answer (before: NoSolutionError "limits cannot be met", exit 3)."""
    with pytest.raises(SolverError) as info:
        design_with_limits(PLANT, LIMITED_PLAN, Limits(torque=TAU_MAX), "energy", method, options=options)
    err = info.value
    assert not isinstance(err, NoSolutionError) and err.exit_code == 4
    assert err.status is status and word in err.backend_status


def test_limited_design_linalg_error_in_the_solver_is_a_solver_error(monkeypatch):
    import cvxpy as cp

    def broken(self, *args, **kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(cp.Problem, "solve", broken)
    with pytest.raises(SolverError) as info:
        design_with_limits(PLANT, LIMITED_PLAN, Limits(torque=TAU_MAX), "energy", "cvxpy")
    assert info.value.status is Status.SOLVER_ERROR and "SVD did not converge" in str(info.value)


def test_limited_design_solver_stop_through_cli_exits_4(tmp_path, capsys, monkeypatch):
    """IPOPT stopped at max_iter = 0 under a torque limit: before, "no solution: the limits cannot be met", exit 3."""
    from flexopt.inversion import limited

    backend, defaults = limited.METHODS["casadi"]
    monkeypatch.setitem(limited.METHODS, "casadi", (backend, {**defaults, "ipopt": {"max_iter": 0}}))
    f = tmp_path / "p.toml"
    f.write_text(PLANT_EQ17 + '[inversion]\ntf = 2.2\nyf = -0.35\ncoefficients = 20\nmethod = "casadi"\n'
                              "[limits]\ntorque = 6.139e-3\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 4
    err = capsys.readouterr().err
    assert err.startswith("flexopt: solver failed") and "iteration_limit" in err
    assert "Maximum_Iterations_Exceeded" in err and "cannot be met" not in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_proven_infeasibility_is_still_no_solution():
    """Clarabel's certificate of infeasibility above the rigid-body bound (1.60 s) stays exit 3."""
    with pytest.raises(NoSolutionError) as info:
        design_with_limits(PLANT, OutputPlan(tf=1.7, yf=-0.35, coefficients=20, initial_conditions="rest"),
                           Limits(torque=TAU_MAX), "energy", "cvxpy")
    assert info.value.status is Status.INFEASIBLE and "cvxpy[CLARABEL]:infeasible" in str(info.value)


# --------------------------------------------------------------------------- the minimum-time search
def test_minimum_time_feasibility_failure_is_a_solver_error(monkeypatch):
    """The feasibility program always has a solution: a backend answering "infeasible" on it is a
    solver failure, never "infeasible at this tf" (nor a status 'infeasible' on the SolverError)."""
    from flexopt.inversion import limited

    from flexopt.engine.conic import ProgramResult

    def says_infeasible(program, backend, options):
        return ProgramResult(None, status=Status.INFEASIBLE, backend="cvxpy[CLARABEL]", backend_status="infeasible",
                             solve_time_s=0.0)

    monkeypatch.setattr(limited, "solve_program", says_infeasible)
    with pytest.raises(SolverError) as info:
        minimum_time(PLANT, OutputPlan(tf=1.0, yf=-0.35, coefficients=16, initial_conditions="rest"),
                     Limits(torque=TAU_MAX))
    assert not isinstance(info.value, NoSolutionError)
    assert info.value.status is Status.SOLVER_ERROR and "always has a solution" in str(info.value)


def test_minimum_time_without_a_rigid_bound_checks_its_lower_end():
    """Without a torque limit the search's first lower end (0.05 plan.tf) was never checked: with
    plan.tf = 100 s it bisected in [5, 6.25] s and answered ~5 s for limits met at 2.27 s."""
    d = minimum_time(PLANT, OutputPlan(tf=100.0, yf=-0.35, coefficients=16, initial_conditions="rest"),
                     Limits(torque_rate=0.02), rel_tol=1e-2)
    lo, hi = d.bracket
    ratios = {h["tf"]: h["ratio"] for h in d.history}
    assert ratios[lo] > 1.0 and ratios[hi] <= 1.0  # both ends of the bracket were solved
    assert hi - lo <= 1e-2 * hi and 2.0 < d.tf < 2.5
    assert d.violations["torque_rate"] <= 1e-3
