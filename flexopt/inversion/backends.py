"""Solvers for the equality-constrained least-squares program of stable inversion.

The program (built by :class:`~flexopt.inversion.program.InversionProgram`) is::

    minimise ||R c + r||^2   subject to   A c = b

Backends are registered by name and import their libraries lazily. Each maps its own status
codes onto :class:`flexopt.status.Status` at this boundary (the maps :data:`CVXPY_STATUS` and
:data:`IPOPT_STATUS` live in :mod:`flexopt.status` and are re-exported here).

Every backend first checks the conditions ``A`` (:func:`check_conditions`): numerically singular
conditions are one typed outcome whichever backend is asked,
:class:`~flexopt.errors.SingularConditionsError` (a solver failure, CLI exit 4), never
"infeasible". With full-rank conditions the program always has a solution, so a backend that
answers "infeasible" on it has failed: that is reported as ``solver_error`` (its own word kept).
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass

import numpy as np

from flexopt.errors import InvalidInputError, SingularConditionsError, SolverError
from flexopt.status import CVXPY_STATUS, IPOPT_STATUS, SolveResult, Status, ipopt_status

__all__ = ["EqualityQP", "BackendResult", "BACKENDS", "solve_qp", "check_conditions", "qr_precondition",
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
    the raw data, once). ``info["condition_number"]`` is that of the raw data either way. On the
    1100 random plants of :func:`_cvxpy`, the largest torque error relative to the peak against a
    150-digit solution went from 4.8e-4 (raw; beyond the property's agreement tolerance on 5
    plants, > 1e-6 on 6) to 7.4e-7 (0 and 0); the median from 2e-13 ... 9e-13 to 2e-14 ... 6e-14.
    Preconditioned without the refinement step it was 1.7e-5 (8.7e-7 on ``_SLOW_64`` of
    tests/test_inversion_cvxpy_conditioning.py, 5.9e-11 with it).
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
        cond = float(np.linalg.cond(qp.A)) if qp.A.size else 1.0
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
    """Change of variables ``c = P y`` under which the CVXPY program is well scaled.

    ``P = beta T^-1`` with ``T`` the R factor of the QR decomposition of ``[R / ||R||; A / ||A||]``
    (2-norms): the substituted matrices ``R P / (beta ||R||)`` and ``A P / beta`` have jointly
    orthonormal columns, whatever the conditioning of ``R`` (singular values 1e-9 ... 1e18 are
    seen) and of ``A``. ``beta`` makes the data of size one (``||b||`` or ``||r|| / ||R||``).
    Returns ``(P, s, w)``: the objective is divided by ``s = beta ||R||`` and the rows of ``A`` by
    ``w beta`` (``w`` = 2-norms of the rows of ``A T^-1``). When ``[R; A]`` is numerically rank
    deficient (``T`` not invertible: the program has no unique solution) the columns are only
    equilibrated (``T`` = their norms).
    """
    R, r, A, b = qp.R, qp.r, qp.A, qp.b
    sr = float(np.linalg.norm(R, 2)) if R.size else 0.0
    sa = float(np.linalg.norm(A, 2)) if A.size else 0.0
    sr, sa = (sr if sr > 0 else 1.0), (sa if sa > 0 else 1.0)
    M = np.vstack([R / sr, A / sa])
    T = np.linalg.qr(M, mode="r")
    d = np.abs(np.diag(T)) if T.shape[0] == qp.n else np.zeros(qp.n)
    if not (np.all(np.isfinite(T)) and d.min() > 1e-14 * d.max()):
        col = np.linalg.norm(M, axis=0)
        col[~(col > 0)] = 1.0
        T = np.diag(col)
    Ti = np.linalg.solve(T, np.eye(qp.n))
    AT = A @ Ti
    w = np.linalg.norm(AT, axis=1)
    w[~(w > 0)] = 1.0
    beta = max(float(np.linalg.norm(b / w)), float(np.linalg.norm(r)) / sr, 1e-300)
    return beta * Ti, beta * sr, w * beta


def _cvxpy(qp: EqualityQP, options: dict) -> BackendResult:
    """CVXPY (Clarabel by default) on ``min ||R c + r||^2 s.t. A c = b``, posed in the variable
    ``y`` of ``c = P y`` (:func:`qr_precondition`; ``options={"precondition": False}``: ``c`` itself).

    The objective stays ``sum_squares(R c + r)`` (scaled by a constant) and the constraints
    ``A c = b`` (rows scaled), with ``c`` the CVXPY expression ``P y``: the same program and
    solution, only the coordinates the solver works in change. Why: Clarabel (an interior point
    method; CVXPY poses this as an equality-constrained QP with ``t = R c + r``) is unreliable on
    the raw data, whose ``R`` has singular values spread over up to ~25 decades for plants with
    slow zeros; raw, it answered "optimal" with the torque up to 312 x its peak off. Measured on
    1100 random plants as in tests/test_hardening_properties.py (both forms, ``cond(A) <= 1e9``;
    tests/test_inversion_cvxpy_conditioning.py has the table per range), Clarabel's optimal /
    optimal_inaccurate / failed counts and the largest torque error of an "optimal" answer,
    relative to the peak, against a 150-digit solution of the same program:

    =====================================  =====  ===========================  =======================
    plants                                 N      raw (before)                 preconditioned
    =====================================  =====  ===========================  =======================
    a zero in [0.5, 3] |z|                 400    323 / 76 / 1, 312 x off      400 / 0 / 0, 9.2e-8
    zeros in [3, 100] (the property's)     400    315 / 85 / 0, 1.4 x off      400 / 0 / 0, 2.9e-8
    zeros in [0.5, 100]                    300    242 / 58 / 0, 49 x off       300 / 0 / 0, 9.3e-7
    =====================================  =====  ===========================  =======================

    Tried and not kept: column equilibration of ``[R; A]`` alone (89 / 11 on the first 100 of the
    first row, "optimal" still 312 x off), Clarabel settings on the raw data (static regularisation
    off or 1e-12: failures and wrong answers; more iterative refinement; its equilibration off),
    a second-order-cone objective ``square(norm(.))`` (14 / 86). ``compress`` already reduces
    ``R`` to ``n + 1`` rows. Preconditioned, gap and feasibility tolerances 1e-15 suffice (1e-16
    made Clarabel stop optimal_inaccurate on 1-10 % of the plants with answers as accurate as the
    others; 1e-13 lost digits, 2e-8 on some). Same numbers with 1 and 2 BLAS threads.
    """
    import cvxpy as cp

    check_conditions(qp, "cvxpy")
    solver = options.get("solver", "CLARABEL")
    precondition = bool(options.get("precondition", True))
    kw = {k: v for k, v in options.items() if k not in ("solver", "precondition")}
    if solver == "CLARABEL":
        if precondition:
            kw.setdefault("tol_gap_abs", CLARABEL_TOL)
            kw.setdefault("tol_gap_rel", CLARABEL_TOL)
            kw.setdefault("tol_feas", CLARABEL_TOL)
            kw.setdefault("tol_ktratio", 1e-8)
        else:
            # raw data: a least-squares objective's gap tolerance bounds the coefficients' error only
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
    t0 = time.perf_counter()
    if precondition:
        P, s, w = qr_precondition(qp)
        y = cp.Variable(qp.n)
        c = P @ y
        prob = cp.Problem(cp.Minimize(cp.sum_squares((qp.R @ c + qp.r) / s)),
                          [cp.multiply(1.0 / w, qp.A @ c) == qp.b / w])
    else:
        scale = max(float(np.linalg.norm(qp.r)), float(np.abs(qp.R).max()), 1e-300)
        y = c = cp.Variable(qp.n)
        prob = cp.Problem(cp.Minimize(cp.sum_squares((qp.R @ c + qp.r) / scale)), [qp.A @ c == qp.b])
    # Clarabel's own (Ruiz) equilibration is not needed on the preconditioned data and once made it
    # fail at its first iteration (NumericalError) or stop optimal_inaccurate 0.1 x the peak off;
    # without it, it failed once in 1100 plants where with it, it solved: try off, then on
    attempts = [{}]
    if solver == "CLARABEL" and precondition and "equilibrate_enable" not in kw:
        attempts = [{"equilibrate_enable": False}, {"equilibrate_enable": True}]
    best = None  # (rank, status, backend status, y, solver time)
    failure = None
    for extra in attempts:
        try:
            prob.solve(solver=solver, **kw, **extra)
        except cp.error.SolverError as exc:
            failure = exc
            continue
        status = _not_infeasible(CVXPY_STATUS.get(prob.status, Status.SOLVER_ERROR))
        value = None if y.value is None else np.array(y.value, float)
        rank = 2 if status == Status.OPTIMAL and value is not None else (1 if status.ok and value is not None else 0)
        if best is None or rank > best[0]:
            best = (rank, status, str(prob.status), value, prob.solver_stats.solve_time)
        if rank == 2:
            break
    dt = time.perf_counter() - t0
    if best is None:
        raise SolverError(str(failure), backend=f"cvxpy[{solver}]", backend_status="solver_error",
                          status=Status.SOLVER_ERROR) from None
    rank, status, backend_status, value, solver_time = best
    if rank == 0:
        return BackendResult(c=np.full(qp.n, np.nan), status=status if not status.ok else Status.SOLVER_ERROR,
                             backend=f"cvxpy[{solver}]", backend_status=backend_status, solve_time_s=dt)
    return BackendResult(c=P @ value if precondition else value, status=status, backend=f"cvxpy[{solver}]",
                         backend_status=backend_status, solve_time_s=dt, info={"solver_time_s": solver_time})


def _casadi(qp: EqualityQP, options: dict) -> BackendResult:
    """CasADi/IPOPT on ``min ||R c + r||^2 s.t. A c = b``, posed in the variable ``y`` of
    ``c = P y`` (:func:`qr_precondition`, as :func:`_cvxpy`; ``options={"precondition": False}``:
    ``c`` itself, objective scaled by ``max(||r||, max |R|)``). ``options["ipopt"]`` updates the
    IPOPT options.

    The matrices ``R P / s`` and ``A P / w`` are formed in floating point and handed to IPOPT; the
    answer is ``c = P y``. Why: as for Clarabel, IPOPT on the raw data (``R`` with
    singular values over up to ~25 decades for slow zeros) answered Solve_Succeeded with the
    torque up to 51 x its peak off. Measured on the same 1100 random plants as :func:`_cvxpy`
    (tests/test_inversion_cvxpy_conditioning.py), IPOPT's optimal / inaccurate / failed counts,
    how many "optimal" answers were beyond the property's agreement tolerance, and the largest
    torque error of an "optimal" answer, relative to the peak, against a 150-digit solution:

    =====================================  =====  ============================  =======================
    plants                                 N      raw (before)                  preconditioned
    =====================================  =====  ============================  =======================
    a zero in [0.5, 3] |z|                 400    400 / 0 / 0, 8 > tol, 51 x    400 / 0 / 0, 0, 1.1e-7
    zeros in [3, 100] (the property's)     400    399 / 1 / 0, 6 > tol, 1.4 x   400 / 0 / 0, 0, 1.7e-8
    zeros in [0.5, 100]                    300    299 / 1 / 0, 16 > tol, 47 x   300 / 0 / 0, 0, 5.0e-7
    =====================================  =====  ============================  =======================

    The IPOPT tolerances are unchanged (``tol`` 1e-12, ``constr_viol_tol`` 1e-13); the median
    errors per plant set were 2.4e-14 ... 1.3e-13 before and 1.9e-14 ... 7.1e-14 after; the solve
    time did not change measurably.
    """
    import casadi as ca

    check_conditions(qp, "casadi")
    precondition = bool(options.get("precondition", True))
    if precondition:
        P, s, w = qr_precondition(qp)
        Rm, rv = (qp.R @ P) / s, qp.r / s
        Am, bv = (qp.A @ P) / w[:, None], qp.b / w
    else:
        scale = max(float(np.linalg.norm(qp.r)), float(np.abs(qp.R).max()), 1e-300)
        Rm, rv, Am, bv = qp.R / scale, qp.r / scale, qp.A, qp.b
    opti = ca.Opti()
    y = opti.variable(qp.n)
    res = ca.mtimes(ca.DM(Rm), y) + ca.DM(rv)
    opti.minimize(ca.sumsqr(res))
    opti.subject_to(ca.mtimes(ca.DM(Am), y) == ca.DM(bv))
    ipopt = {"tol": 1e-12, "constr_viol_tol": 1e-13, "print_level": 0, "sb": "yes", "max_iter": 200}
    ipopt.update(options.get("ipopt", {}))
    opti.solver("ipopt", {"print_time": False}, ipopt)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        value = np.asarray(sol.value(y), float).ravel()
        backend_status = opti.stats()["return_status"]
    except RuntimeError as exc:
        backend_status = opti.stats().get("return_status", str(exc))
        value = np.asarray(opti.debug.value(y), float).ravel()
    dt = time.perf_counter() - t0
    # the residual check of a stalled search direction: the equalities IPOPT was handed, at its point
    residual = None
    if np.all(np.isfinite(value)) and bv.size:
        residual = float(np.max(np.abs(Am @ value - bv)))
    status, accepted = ipopt_status(str(backend_status), residual, float(ipopt.get("constr_viol_tol", 1e-4)))
    status = _not_infeasible(status)
    info = {"iterations": opti.stats().get("iter_count")}
    if accepted is not None:
        info["accepted_after"] = accepted
    if not status.ok:
        value = np.full(qp.n, np.nan)
    elif precondition:
        value = P @ value
    return BackendResult(c=value, status=status, backend="casadi[ipopt]", backend_status=str(backend_status),
                         solve_time_s=dt, info=info)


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
