"""The one status vocabulary of flexopt; backends map their own codes onto it.

Also the one home of every solver status map (:data:`CVXPY_STATUS`, :data:`IPOPT_STATUS`,
:data:`HIGHS_STATUS`, :data:`OSQP_STATUS`, :data:`DAQP_STATUS` with :data:`DAQP_EXITFLAGS`, and the
MPC's reading of IPOPT, :data:`MPC_IPOPT_STATUS`), re-exported as the same objects under the same
names from :mod:`flexopt.inversion.backends`, :mod:`flexopt.engine.conic` and
:mod:`flexopt.mpc`: one name, one map. Also :func:`ipopt_status` (IPOPT's word with the residual
check of a stalled search direction) and :class:`SolveResult`, the common part of what a backend
returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

__all__ = ["Status", "SolveResult", "CVXPY_STATUS", "IPOPT_STATUS", "MPC_IPOPT_STATUS", "IPOPT_STALLED",
           "ipopt_status", "HIGHS_STATUS", "OSQP_STATUS", "DAQP_EXITFLAGS", "DAQP_STATUS"]


class Status(str, Enum):
    """Outcome of a solve, a simulation or an MPC step.

    The string values are what ``summary.json`` files carry under ``status``.
    """

    OPTIMAL = "optimal"
    """Solved to the requested accuracy (for exact methods: solved)."""
    INACCURATE = "inaccurate"
    """A solution was returned but the backend flags reduced accuracy."""
    INFEASIBLE = "infeasible"
    """The problem is well posed but has no solution."""
    ITERATION_LIMIT = "iteration_limit"
    """The backend stopped at its iteration or time limit without converging."""
    SOLVER_ERROR = "solver_error"
    """The backend crashed or returned something unusable."""
    DIVERGED = "diverged"
    """A simulation diverged or left the model's domain (e.g. a singular mass matrix)."""

    @property
    def ok(self) -> bool:
        """True when a usable solution exists (optimal or inaccurate)."""
        return self in (Status.OPTIMAL, Status.INACCURATE)

    def __str__(self) -> str:  # json/CSV friendly
        return self.value


@dataclass(frozen=True, kw_only=True)
class SolveResult:
    """What every backend returns besides its solution (keyword-only fields).

    Subclasses add the solution as their one positional field:
    :class:`flexopt.inversion.backends.BackendResult` (``c``) and
    :class:`flexopt.engine.conic.ProgramResult` (``x``).
    """

    status: Status
    """The project status the backend's own word maps onto."""
    backend: str
    """Which backend solved, e.g. ``"analytic"``, ``"cvxpy[CLARABEL]"``, ``"casadi[ipopt]"``."""
    backend_status: str
    """The backend's own status word, verbatim (what ``summary.json`` carries as ``backend_status``)."""
    solve_time_s: float
    """Wall-clock time of the solve call, seconds."""
    info: dict = field(default_factory=dict)
    """Backend-specific extras (e.g. ``iterations``, ``condition_number``, ``solver_time_s``)."""


#: CVXPY status -> project status
CVXPY_STATUS = {
    "optimal": Status.OPTIMAL,
    "optimal_inaccurate": Status.INACCURATE,
    "infeasible": Status.INFEASIBLE,
    "infeasible_inaccurate": Status.SOLVER_ERROR,  # a certificate at reduced accuracy proves nothing
    "infeasible_or_unbounded": Status.INFEASIBLE,
    "unbounded": Status.SOLVER_ERROR,
    "unbounded_inaccurate": Status.SOLVER_ERROR,
    "user_limit": Status.ITERATION_LIMIT,
    "solver_error": Status.SOLVER_ERROR,
}

#: IPOPT return_status -> project status (words not listed fall back to solver_error at the call sites)
#:
#: ``Restoration_Failed`` is a solver error, not infeasibility: the inversion program (an
#: equality-constrained least-squares QP) is feasible by construction (full-rank conditions; a
#: numerically singular set is refused before any backend runs, with
#: :class:`flexopt.errors.SingularConditionsError`), so when IPOPT's feasibility-restoration phase
#: cannot find a feasible point that is IPOPT failing, not the problem having no solution. The same
#: map also serves programs with inequalities, which can be truly infeasible: the torque-limited
#: inversion (``casadi`` in ``flexopt/inversion/limited.py``) and the direct ``ipopt`` backend
#: (refused for the minimum-time bisection because IPOPT does not certify infeasibility reliably);
#: there too a failed restoration is reported as a solver error. Only ``Infeasible_Problem_Detected``
#: (IPOPT's converged infeasibility) reads as ``infeasible``. The MPC reads one entry differently:
#: :data:`MPC_IPOPT_STATUS`.
#:
#: ``Search_Direction_Becomes_Too_Small`` is a failure exit (IPOPT stopped without meeting its
#: tolerances): ``solver_error`` here. :func:`ipopt_status` accepts the returned point as
#: ``inaccurate`` only when it passes the residual check (its constraint residual within the
#: backend's ``constr_viol_tol``), and says so.
IPOPT_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": Status.ITERATION_LIMIT,
    "Restoration_Failed": Status.SOLVER_ERROR,
    "Error_In_Step_Computation": Status.SOLVER_ERROR,
    "Not_Enough_Degrees_Of_Freedom": Status.SOLVER_ERROR,
    "Invalid_Number_Detected": Status.SOLVER_ERROR,
    "Search_Direction_Becomes_Too_Small": Status.SOLVER_ERROR,
    "Diverging_Iterates": Status.SOLVER_ERROR,
    "User_Requested_Stop": Status.SOLVER_ERROR,
    "Insufficient_Memory": Status.SOLVER_ERROR,
    "Internal_Error": Status.SOLVER_ERROR,
}

MPC_IPOPT_STATUS = {**IPOPT_STATUS, "Restoration_Failed": Status.INFEASIBLE}
"""IPOPT return_status -> project status as the reference MPC (:mod:`flexopt.mpc.reference`) reads it.

:data:`IPOPT_STATUS` with one documented override: ``Restoration_Failed`` is ``infeasible``. In the
MPC the torque and path limits are inequality constraints that may really be impossible to meet
from the current state, and IPOPT's restoration phase failing to find a feasible point is read as
that (the loop then applies the shifted previous plan and reports the step ``infeasible``). Every
other entry is the very same as in :data:`IPOPT_STATUS`.
"""

#: IPOPT's word for a search direction that became too small (a failure exit; see :func:`ipopt_status`)
IPOPT_STALLED = "Search_Direction_Becomes_Too_Small"


def ipopt_status(word: str, residual: float | None = None, tol: float | None = None,
                 table: dict | None = None) -> tuple[Status, str | None]:
    """Project status of an IPOPT return word, with the residual check of a stalled search direction.

    Parameters
    ----------
    word : str
        IPOPT's ``return_status``.
    residual : float, optional
        Largest constraint violation of the returned point (same units and scaling as the
        program handed to IPOPT).
    tol : float, optional
        The backend's accuracy tolerance on it (its ``constr_viol_tol``).
    table : dict, optional
        The map to read (default :data:`IPOPT_STATUS`; the MPC passes :data:`MPC_IPOPT_STATUS`).

    Returns
    -------
    (Status, str or None)
        The status, and for an accepted stalled point the note to keep as
        ``info["accepted_after"]`` (``None`` otherwise). ``Search_Direction_Becomes_Too_Small`` is
        ``solver_error`` unless ``residual <= tol`` (both finite), then ``inaccurate``: IPOPT could
        not improve the point further, but the point meets the constraints to the backend's own
        tolerance, so it is a usable, if not certified optimal, solution.
    """
    table = IPOPT_STATUS if table is None else table
    status = table.get(word, Status.SOLVER_ERROR)
    if word == IPOPT_STALLED and residual is not None and tol is not None and math.isfinite(residual) \
            and residual <= tol:
        return Status.INACCURATE, (f"{IPOPT_STALLED}: residual check passed (constraint residual "
                                   f"{residual:.3g} <= {tol:.3g})")
    return status, None

#: HiGHS model status (as CasADi's conic interface reports it) -> project status
HIGHS_STATUS = {
    "Optimal": Status.OPTIMAL,
    "Infeasible": Status.INFEASIBLE,
    "Primal infeasible or unbounded": Status.INFEASIBLE,
    "Unbounded": Status.SOLVER_ERROR,
    "Time limit reached": Status.ITERATION_LIMIT,
    "Iteration limit reached": Status.ITERATION_LIMIT,
    "Objective bound": Status.INACCURATE,
    "Objective target": Status.INACCURATE,
    "Solution limit reached": Status.ITERATION_LIMIT,
    "Unknown": Status.SOLVER_ERROR,
}

#: OSQP ``info.status`` -> project status (the fast MPC's QP solver)
OSQP_STATUS = {
    "solved": Status.OPTIMAL,
    "solved inaccurate": Status.INACCURATE,
    "primal infeasible": Status.INFEASIBLE,
    "primal infeasible inaccurate": Status.INFEASIBLE,
    "dual infeasible": Status.SOLVER_ERROR,  # the QP is strictly convex: cannot happen unless the data is broken
    "dual infeasible inaccurate": Status.SOLVER_ERROR,
    "maximum iterations reached": Status.ITERATION_LIMIT,
    "run time limit reached": Status.ITERATION_LIMIT,
    "problem non convex": Status.SOLVER_ERROR,
    "interrupted": Status.SOLVER_ERROR,
    "unsolved": Status.SOLVER_ERROR,
}

#: DAQP exit flags (its ``DAQP_EXIT_*`` constants) -> their meaning
DAQP_EXITFLAGS = {
    2: "soft optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling detected",
    -3: "unbounded",
    -4: "iteration limit reached",
    -5: "nonconvex problem",
    -6: "initial working set overdetermined",
    -7: "time limit reached",
}

#: DAQP exit flag -> project status (a flag not listed maps to ``solver_error``; the fast MPC's QP solver)
DAQP_STATUS = {
    1: Status.OPTIMAL,
    # a solution with *soft* rows violated; the fast MPC's QP marks none soft (its slacks are
    # explicit), so it would mean the hard rows admit no solution
    2: Status.INFEASIBLE,
    -1: Status.INFEASIBLE,
    -2: Status.SOLVER_ERROR,  # no progress for cycle_tol iterations: a numerical stall, no usable x
    -3: Status.SOLVER_ERROR,  # the QP is strictly convex: cannot happen unless the data is broken
    -4: Status.ITERATION_LIMIT,
    -5: Status.SOLVER_ERROR,  # H not positive definite (broken data; reported by update or solve)
    -6: Status.SOLVER_ERROR,  # the warm-start working set has more equalities than variables
    -7: Status.ITERATION_LIMIT,
}
