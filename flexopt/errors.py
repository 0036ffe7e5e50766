"""Exception types shared by every part of flexopt.

Failure comes in tiers (docs/reference/exit-codes.md):

* bad input -> :class:`InvalidInputError` (a ``ValueError``), CLI exit code 2;
* a well-posed problem without a solution -> :class:`NoSolutionError`, exit 3
  (offline design raises it; loops report a status instead);
* a solver that crashed or stopped without an answer -> :class:`SolverError`, exit 4 ("the
  solver failed; the problem may have a solution"), carrying the backend's own status code;
  numerically singular conditions (:class:`SingularConditionsError`) and a simulation that
  diverged or left the model's domain (:class:`SimulationDivergedError`) are solver failures too.
"""

from __future__ import annotations

from flexopt.status import Status

__all__ = [
    "FlexoptError",
    "InvalidInputError",
    "NoSolutionError",
    "SolverError",
    "SingularConditionsError",
    "SimulationDivergedError",
]


class FlexoptError(Exception):
    """Base class of every exception raised on purpose by flexopt."""

    #: exit code used by the command-line interface
    exit_code = 1


class InvalidInputError(FlexoptError, ValueError):
    """An input value is out of its allowed range, of the wrong type or inconsistent.

    Parameters
    ----------
    field : str
        Dotted name of the offending field, e.g. ``"inversion.tf"`` or ``"EI"``.
    message : str
        What is wrong and what is allowed.
    """

    exit_code = 2

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class NoSolutionError(FlexoptError):
    """A well-posed problem has no solution: limits no design meets (a move time below the
    rigid-body bound, a torque limit no plan of the given freedom respects), or a search that finds
    no feasible point in its range.

    Numerically singular equations are not this error but :class:`SingularConditionsError` (a
    :class:`SolverError`: the problem may have a solution the numerics cannot reach).

    ``status`` is a :class:`flexopt.status.Status` value; ``bound`` optionally holds a
    number that tells the user what would be feasible (e.g. the rigid-body time bound).
    """

    exit_code = 3

    def __init__(self, message: str, status=None, bound: float | None = None):
        self.status = status
        self.bound = bound
        super().__init__(message)


class SolverError(FlexoptError):
    """A numerical backend failed; ``backend`` and ``backend_status`` keep its own words.

    The problem may still have a solution (exit code 4, never the "no solution" code 3):
    ``status`` is the mapped :class:`flexopt.status.Status` (``solver_error`` or
    ``iteration_limit``, never ``infeasible``).
    """

    exit_code = 4

    def __init__(self, message: str, backend: str, backend_status=None, status=None):
        self.backend = backend
        self.backend_status = backend_status
        self.status = status
        super().__init__(f"{backend}: {message} (backend status: {backend_status!r})")


class SingularConditionsError(SolverError):
    """The boundary and zero-cancellation conditions are numerically singular.

    Neither a proof of infeasibility nor a crash of a solver: the linear system (21) (or the
    equality rows of a program) has lost rank in floating point, so no backend can be trusted
    on it. ``cause`` says why (the condition number, or the linear-algebra error), and the
    message what to change (tf, the boundary-condition counts, the number of coefficients).
    """

    def __init__(self, message: str, backend: str = "analytic", cause: str | None = None,
                 condition_number: float | None = None):
        self.cause = cause
        self.condition_number = condition_number
        super().__init__(message, backend=backend, backend_status="singular", status=Status.SOLVER_ERROR)


class SimulationDivergedError(SolverError):
    """A simulation diverged or left the model's domain (e.g. a singular mass matrix).

    ``t`` is the time [s] at which it happened and ``state`` the last finite state there
    (layout of the model's state vector). Status ``"diverged"``, exit code 4.
    """

    def __init__(self, message: str, backend: str, t: float, state=None, backend_status="diverged"):
        self.t = float(t)
        self.state = None if state is None else [float(v) for v in state]
        where = f" at t = {self.t:.6g} s"
        if self.state is not None:
            where += " (state " + ", ".join(f"{v:.4g}" for v in self.state) + ")"
        super().__init__(message + where, backend=backend, backend_status=backend_status,
                         status=Status.DIVERGED)
