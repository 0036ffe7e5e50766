"""The one status vocabulary of flexopt; backends map their own codes onto it.

Also the home of the solver status maps shared by the backends (:data:`CVXPY_STATUS`,
:data:`IPOPT_STATUS`, :data:`HIGHS_STATUS`; re-exported under the same names from
:mod:`flexopt.inversion.backends` and :mod:`flexopt.direct.backends`) and of :class:`SolveResult`,
the common part of what a backend returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

__all__ = ["Status", "SolveResult", "CVXPY_STATUS", "IPOPT_STATUS", "HIGHS_STATUS"]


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
    :class:`flexopt.direct.backends.ProgramResult` (``x``).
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
    "infeasible_inaccurate": Status.INFEASIBLE,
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
#: singular set is caught by the analytic backend as ``infeasible``), so when IPOPT's
#: feasibility-restoration phase cannot find a feasible point that is IPOPT failing, not the problem
#: having no solution. The same map also serves programs with inequalities, which can be truly
#: infeasible: the torque-limited inversion (``casadi`` in ``flexopt/inversion/limited.py``) and the
#: direct ``ipopt`` backend (refused for the minimum-time bisection because IPOPT does not certify
#: infeasibility reliably); there too a failed restoration is reported as a solver error.
#: The MPC overrides this entry to ``infeasible`` in ``flexopt/mpc/reference.py`` (its own
#: ``IPOPT_STATUS``, built on this one): there the torque and path limits are inequality constraints
#: that may really be impossible to meet from the current state, and a failed restoration is read as
#: that.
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
    "Search_Direction_Becomes_Too_Small": Status.INACCURATE,
}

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
