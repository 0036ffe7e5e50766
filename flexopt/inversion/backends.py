"""Solvers for the equality-constrained least-squares program of stable inversion.

The program (built by :class:`~flexopt.inversion.program.InversionProgram`) is::

    minimise ||R c + r||^2   subject to   A c = b

Backends are registered by name: ``analytic`` (exact linear algebra, here) and ``cvxpy`` /
``casadi``, which pose the program as a :class:`~flexopt.engine.conic.ConicProgram` for the design
engine's backends (preconditioning and status mapping live there).

Every backend first checks the conditions ``A`` (:func:`check_conditions`): numerically singular
conditions are one typed outcome whichever backend is asked,
:class:`~flexopt.errors.SingularConditionsError` (a solver failure, CLI exit 4), never
"infeasible". With full-rank conditions the program always has a solution, so a backend that
answers "infeasible" on it has failed: that is reported as ``solver_error`` (its own word kept).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from flexopt import validate
from flexopt.engine import conic
from flexopt.errors import SingularConditionsError, SolverError
from flexopt.status import CVXPY_STATUS, IPOPT_STATUS, SolveResult, Status

__all__ = ["EqualityQP", "BackendResult", "BACKENDS", "solve_qp", "check_conditions", "matrix_condition", "qr_precondition",
           "CVXPY_STATUS", "IPOPT_STATUS", "INACCURATE_CONDITION", "SINGULAR_CONDITION"]


@dataclass(frozen=True)
class EqualityQP:
    """``min ||R c + r||^2  s.t.  A c = b`` (all arrays real)."""

    R: np.ndarray
    r: np.ndarray
    A: np.ndarray
    b: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[1]


@dataclass(frozen=True)
class BackendResult(SolveResult):
    """Solution ``c`` with the project status, the backend's own status and timings (:class:`SolveResult`).

    ``c`` is all NaN when the status is not ok.
    """

    c: np.ndarray


def _analytic(qp: EqualityQP, options: dict) -> BackendResult:
    """Exact linear algebra: the square system when A is square, else the KKT point.

    The KKT point of the equality-constrained least squares is computed by the null-space
    method (QR of A^T), which avoids squaring the condition number of R, in the variable ``y``
    of ``c = P y`` (:func:`qr_precondition`, as the other backends) followed by one step of
    iterative refinement there (``options={"precondition": False}``: the null-space method on
    the raw data, once). ``info["condition_number"]`` is that of the raw data either way. Why
    both steps: measured on 1100 random plants in docs/design-notes.md (section 4).
    """
    t0 = time.perf_counter()
    A, b = qp.A, qp.b
    m, n = A.shape
    cond_a = check_conditions(qp, "analytic")
    try:
        if m == n:
            c = np.linalg.solve(A, b)
            cond = cond_a
        else:
            Q, Rq = np.linalg.qr(A.T, mode="complete")
            Z = Q[:, m:]
            cond = float(cond_a * max(1.0, np.linalg.cond(qp.R @ Z)))
            if options.get("precondition", True):
                P, s, w = qr_precondition(qp)
                Rp, Ap = (qp.R @ P) / s, (A @ P) / w[:, None]
                rp, bp = qp.r / s, b / w
                y = _null_space_solve(Rp, rp, Ap, bp)
                # one step of iterative refinement on the (well-scaled) preconditioned program
                y = y + _null_space_solve(Rp, Rp @ y + rp, Ap, bp - Ap @ y)
                c = P @ y
            else:
                c = _null_space_solve(qp.R, qp.r, A, b, (Q, Rq))
    except np.linalg.LinAlgError as exc:
        raise _singular("analytic", f"linear algebra failed: {exc}") from None
    dt = time.perf_counter() - t0
    if not np.all(np.isfinite(c)):
        raise SolverError("non-finite solution of the linear system", backend="analytic", backend_status="nan",
                          status=Status.SOLVER_ERROR)
    status = Status.OPTIMAL if cond_a <= INACCURATE_CONDITION else Status.INACCURATE
    return BackendResult(c=c, status=status, backend="analytic",
                         backend_status="solved" if status == Status.OPTIMAL else "ill-conditioned",
                         solve_time_s=dt, info={"condition_number": cond})


def _null_space_solve(R, r, A, b, qr=None):
    """``argmin ||R c + r|| s.t. A c = b`` by the null-space method (QR of ``A^T``; ``qr`` reuses it)."""
    m = A.shape[0]
    Q, Rq = np.linalg.qr(A.T, mode="complete") if qr is None else qr
    Y, Z = Q[:, :m], Q[:, m:]
    c0 = Y @ np.linalg.solve(Rq[:m].T, b)
    v, *_ = np.linalg.lstsq(R @ Z, -(R @ c0 + r), rcond=None)
    return c0 + Z @ v


#: condition number of the (row-scaled) equalities above which a solution is flagged inaccurate
INACCURATE_CONDITION = 1e12
#: ... and above which the system is treated as singular (no solution is returned)
SINGULAR_CONDITION = 1e15

_WHAT_TO_CHANGE = ("change tf, the boundary-condition counts (n_initial, n_final) or the number of coefficients, "
                   "or separate clustered zeros of the plant")


def _singular(backend: str, cause: str, cond: float | None = None) -> SingularConditionsError:
    return SingularConditionsError(f"the boundary and cancellation conditions are numerically singular ({cause}); "
                                   f"{_WHAT_TO_CHANGE}", backend=backend, cause=cause, condition_number=cond)


@lru_cache(maxsize=32)
def _condition_of(shape: tuple, data: bytes) -> float:
    return float(np.linalg.cond(np.frombuffer(data).reshape(shape)))


def matrix_condition(A: np.ndarray) -> float:
    """2-norm condition number of ``A`` (1 when empty), computed once per matrix: the same conditions are
    checked by the backend and reported with the result (keyed on the exact float64 bytes)."""
    A = np.ascontiguousarray(A, dtype=float)
    return _condition_of(A.shape, A.tobytes()) if A.size else 1.0


def check_conditions(qp: EqualityQP, backend: str) -> float:
    """Condition number of the conditions ``A`` (rows as built, unit max-norm); raises when singular.

    Raises
    ------
    SingularConditionsError
        When the condition number is not finite or above :data:`SINGULAR_CONDITION` (``cause``
        names it), or when computing it fails (``cause`` is the ``LinAlgError`` text). Above
        1e15 the equalities have lost rank in double precision: a backend's answer on them is
        not determined by the data (on a plant with five unstable zeros within 0.4 %, condition
        number 8e16, CVXPY and CasADi answered "optimal" with peak torques 7.7e9 and 3.7e12).
    """
    try:
        cond = matrix_condition(qp.A)
    except np.linalg.LinAlgError as exc:
        raise _singular(backend, f"linear algebra failed: {exc}") from None
    if not np.isfinite(cond) or cond > SINGULAR_CONDITION:
        raise _singular(backend, f"condition number {cond:.3g} > {SINGULAR_CONDITION:.0e}", cond)
    return cond


def _not_infeasible(status: Status) -> Status:
    """A backend's "infeasible" on full-rank conditions (checked) is a failure of the backend."""
    return Status.SOLVER_ERROR if status == Status.INFEASIBLE else status


#: Clarabel's gap and feasibility tolerances on the preconditioned program (see :func:`_cvxpy`)
CLARABEL_TOL = 1e-15


def qr_precondition(qp: EqualityQP) -> tuple[np.ndarray, float, np.ndarray]:
    """:func:`flexopt.engine.conic.qr_precondition` of the program ``qp``: ``(P, s, w)``."""
    return conic.qr_precondition(qp.R, qp.r, qp.A, qp.b)


def _engine_solve(qp: EqualityQP, backend: str, options: dict) -> BackendResult:
    """Solve ``qp`` as a :class:`~flexopt.engine.conic.ConicProgram` with the engine's ``backend``.

    Preconditioned (``options["precondition"]``, default True) the engine poses it in ``y`` of
    ``c = P y``; raw, the objective is divided by ``max(||r||, max |R|)``. An "infeasible" answer
    on the (checked, full-rank) conditions is ``solver_error``; ``c`` is NaN when not ok.
    """
    precondition = bool(options.get("precondition", True))
    R, r = qp.R, qp.r
    if not precondition:
        scale = max(float(np.linalg.norm(r)), float(np.abs(R).max()), 1e-300)
        R, r = R / scale, r / scale
    prog = conic.ConicProgram(g=np.zeros(qp.n), A=qp.A, lba=qp.b, uba=qp.b, lbx=np.full(qp.n, -np.inf),
                              ubx=np.full(qp.n, np.inf), R=R, r=r)
    res = conic.solve_program(prog, backend, {**options, "precondition": precondition})
    status = _not_infeasible(res.status)
    if res.x is None and status.ok:
        status = Status.SOLVER_ERROR
    c = res.x if status.ok else np.full(qp.n, np.nan)
    return BackendResult(c=c, status=status,
                         backend=res.backend, backend_status=res.backend_status,
                         solve_time_s=res.solve_time_s, info=res.info)


def _cvxpy(qp: EqualityQP, options: dict) -> BackendResult:
    """CVXPY (Clarabel by default) on ``min ||R c + r||^2 s.t. A c = b``, preconditioned by the
    engine (``options={"precondition": False}``: ``c`` itself).

    Why preconditioned: the raw ``R`` has singular values spread over up to ~25 decades for plants
    with slow zeros, on which Clarabel answered "optimal" with the torque up to 312 x its peak off;
    tolerances 1e-15 suffice preconditioned (measurements in docs/design-notes.md, section 4).
    """
    check_conditions(qp, "cvxpy")
    solver = options.get("solver", "CLARABEL")
    precondition = bool(options.get("precondition", True))
    kw = dict(options)
    if solver == "CLARABEL":
        tol = CLARABEL_TOL if precondition else 1e-16  # raw: the gap bounds the error only through its root
        for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            kw.setdefault(key, tol)
        kw.setdefault("tol_ktratio", 1e-8 if precondition else 1e-10)
        kw.setdefault("max_iter", 500)
    elif solver == "OSQP":
        kw.update({k: kw.get(k, v) for k, v in (("eps_abs", 1e-12), ("eps_rel", 1e-12), ("max_iter", 200000),
                                                  ("polishing", True))})
    return _engine_solve(qp, "cvxpy", kw)


def _casadi(qp: EqualityQP, options: dict) -> BackendResult:
    """CasADi/IPOPT on ``min ||R c + r||^2 s.t. A c = b``, preconditioned by the engine as
    :func:`_cvxpy` (raw it answered Solve_Succeeded with the torque up to 51 x its peak off).
    ``options["ipopt"]`` updates the IPOPT options (``tol`` 1e-12, ``constr_viol_tol`` 1e-13,
    ``max_iter`` 200)."""
    check_conditions(qp, "casadi")
    ipopt = {"tol": 1e-12, "constr_viol_tol": 1e-13, "max_iter": 200, **options.get("ipopt", {})}
    return _engine_solve(qp, "ipopt", {**options, "ipopt": ipopt})


#: method name -> solver function (self-registered; third parties may add entries)
BACKENDS = {"analytic": _analytic, "cvxpy": _cvxpy, "casadi": _casadi}


def solve_qp(qp: EqualityQP, method: str = "analytic", options: dict | None = None) -> BackendResult:
    """Solve with a registered backend; unknown names raise ``InvalidInputError``."""
    validate.string("inversion.method", method, BACKENDS)
    if method != "analytic":  # the conic solvers get the n + 1-row objective
        qp = compress(qp)
    return BACKENDS[method](qp, dict(options or {}))


def compress(qp: EqualityQP) -> EqualityQP:
    """The same program with ``||R c + r||`` replaced by an equal norm of only ``n + 1`` rows
    (R factor of the QR decomposition of ``[R r]``): quadrature objectives have thousands of rows,
    which conic solvers otherwise carry as one large second-order cone."""
    if qp.R.shape[0] <= qp.n + 1:
        return qp
    T = np.linalg.qr(np.column_stack([qp.R, qp.r]), mode="r")
    return EqualityQP(R=T[:, :-1], r=T[:, -1], A=qp.A, b=qp.b)
