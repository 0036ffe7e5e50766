"""Solvers for the equality-constrained least-squares program of stable inversion.

The program (built by :class:`~flexopt.inversion.program.InversionProgram`) is::

    minimise ||R c + r||^2   subject to   A c = b

Backends are registered by name and import their libraries lazily. Each maps its own status
codes onto :class:`flexopt.status.Status` at this boundary (the maps :data:`CVXPY_STATUS` and
:data:`IPOPT_STATUS` live in :mod:`flexopt.status` and are re-exported here).
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass

import numpy as np

from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.status import CVXPY_STATUS, IPOPT_STATUS, SolveResult, Status

__all__ = ["EqualityQP", "BackendResult", "BACKENDS", "solve_qp", "CVXPY_STATUS", "IPOPT_STATUS"]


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
    method (QR of A^T), which avoids squaring the condition number of R.
    """
    t0 = time.perf_counter()
    A, b = qp.A, qp.b
    m, n = A.shape
    cond_a = float(np.linalg.cond(A))
    if not np.isfinite(cond_a) or cond_a > SINGULAR_CONDITION:
        raise NoSolutionError(f"the boundary and cancellation conditions are (numerically) singular, condition "
                              f"number {cond_a:.3g}; change tf, the boundary-condition counts or the number of "
                              "coefficients", status=Status.INFEASIBLE)
    try:
        if m == n:
            c = np.linalg.solve(A, b)
            cond = cond_a
        else:
            Q, Rq = np.linalg.qr(A.T, mode="complete")
            Y, Z = Q[:, :m], Q[:, m:]
            c0 = Y @ np.linalg.solve(Rq[:m].T, b)
            w, *_ = np.linalg.lstsq(qp.R @ Z, -(qp.R @ c0 + qp.r), rcond=None)
            c = c0 + Z @ w
            cond = float(cond_a * max(1.0, np.linalg.cond(qp.R @ Z)))
    except np.linalg.LinAlgError as exc:
        raise NoSolutionError(f"the conditions are singular ({exc}); change tf, the boundary-condition counts or "
                              "the number of coefficients", status=Status.INFEASIBLE) from None
    dt = time.perf_counter() - t0
    if not np.all(np.isfinite(c)):
        raise SolverError("non-finite solution of the linear system", backend="analytic", backend_status="nan",
                          status=Status.SOLVER_ERROR)
    status = Status.OPTIMAL if cond_a <= INACCURATE_CONDITION else Status.INACCURATE
    return BackendResult(c=c, status=status, backend="analytic",
                         backend_status="solved" if status == Status.OPTIMAL else "ill-conditioned",
                         solve_time_s=dt, info={"condition_number": cond})


#: condition number of the (row-scaled) equalities above which a solution is flagged inaccurate
INACCURATE_CONDITION = 1e12
#: ... and above which the system is treated as singular (no solution is returned)
SINGULAR_CONDITION = 1e15


def _cvxpy(qp: EqualityQP, options: dict) -> BackendResult:
    import cvxpy as cp

    solver = options.get("solver", "CLARABEL")
    kw = {k: v for k, v in options.items() if k != "solver"}
    if solver == "CLARABEL":
        # tight: a least-squares objective's gap tolerance bounds the coefficients' error only
        # through its square root; with 1e-14 the torque was seen 2e-5 off on flat directions
        kw.setdefault("tol_gap_abs", 1e-16)
        kw.setdefault("tol_gap_rel", 1e-16)
        kw.setdefault("tol_feas", 1e-16)
        kw.setdefault("tol_ktratio", 1e-10)
        kw.setdefault("max_iter", 500)
    elif solver == "OSQP":
        kw.setdefault("eps_abs", 1e-12)
        kw.setdefault("eps_rel", 1e-12)
        kw.setdefault("max_iter", 200000)
        kw.setdefault("polishing", True)
    scale = max(float(np.linalg.norm(qp.r)), float(np.abs(qp.R).max()), 1e-300)
    c = cp.Variable(qp.n)
    prob = cp.Problem(cp.Minimize(cp.sum_squares((qp.R @ c + qp.r) / scale)), [qp.A @ c == qp.b])
    t0 = time.perf_counter()
    try:
        prob.solve(solver=solver, **kw)
    except cp.error.SolverError as exc:
        raise SolverError(str(exc), backend=f"cvxpy[{solver}]", backend_status="solver_error",
                          status=Status.SOLVER_ERROR) from None
    dt = time.perf_counter() - t0
    status = CVXPY_STATUS.get(prob.status, Status.SOLVER_ERROR)
    if not status.ok or c.value is None:
        return BackendResult(c=np.full(qp.n, np.nan), status=status, backend=f"cvxpy[{solver}]",
                             backend_status=str(prob.status), solve_time_s=dt)
    return BackendResult(c=np.asarray(c.value, float), status=status, backend=f"cvxpy[{solver}]",
                         backend_status=str(prob.status), solve_time_s=dt,
                         info={"solver_time_s": prob.solver_stats.solve_time})


def _casadi(qp: EqualityQP, options: dict) -> BackendResult:
    import casadi as ca

    scale = max(float(np.linalg.norm(qp.r)), float(np.abs(qp.R).max()), 1e-300)
    opti = ca.Opti()
    c = opti.variable(qp.n)
    res = ca.mtimes(ca.DM(qp.R / scale), c) + ca.DM(qp.r / scale)
    opti.minimize(ca.sumsqr(res))
    opti.subject_to(ca.mtimes(ca.DM(qp.A), c) == ca.DM(qp.b))
    ipopt = {"tol": 1e-12, "constr_viol_tol": 1e-13, "print_level": 0, "sb": "yes", "max_iter": 200}
    ipopt.update(options.get("ipopt", {}))
    opti.solver("ipopt", {"print_time": False}, ipopt)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        value = np.asarray(sol.value(c), float).ravel()
        backend_status = opti.stats()["return_status"]
    except RuntimeError as exc:
        backend_status = opti.stats().get("return_status", str(exc))
        value = np.asarray(opti.debug.value(c), float).ravel()
    dt = time.perf_counter() - t0
    status = IPOPT_STATUS.get(backend_status, Status.SOLVER_ERROR)
    if not status.ok:
        value = np.full(qp.n, np.nan)
    return BackendResult(c=value, status=status, backend="casadi[ipopt]", backend_status=str(backend_status),
                         solve_time_s=dt, info={"iterations": opti.stats().get("iter_count")})


#: method name -> solver function (self-registered; third parties may add entries)
BACKENDS = {"analytic": _analytic, "cvxpy": _cvxpy, "casadi": _casadi}
_REQUIRED = {"cvxpy": "cvxpy", "casadi": "casadi"}


def solve_qp(qp: EqualityQP, method: str = "analytic", options: dict | None = None) -> BackendResult:
    """Solve with a registered backend; unknown names raise ``InvalidInputError``."""
    if method not in BACKENDS:
        raise InvalidInputError("inversion.method", f"must be one of {', '.join(BACKENDS)}, got {method!r}")
    mod = _REQUIRED.get(method)
    if mod is not None:
        try:
            importlib.import_module(mod)
        except ImportError as exc:  # pragma: no cover - dependencies are required
            raise SolverError(f"backend library missing: {exc}", backend=method, backend_status="import_error") from None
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
