"""Backends for the direct program, one standard form, registered by name, imported lazily.

Standard form (dense numpy, already scaled to O(1))::

    minimise   0.5 x^T H x + g^T x
    subject to lba <= A x <= uba,   lbx <= x <= ubx

``H = None`` makes it an LP. Each backend maps its own status onto :class:`flexopt.status.Status`
here: ``cvxpy`` (HiGHS for LPs, Clarabel for QPs; :data:`CVXPY_STATUS`), ``casadi`` (CasADi's
``conic`` interface to HiGHS; :data:`HIGHS_STATUS`) and ``ipopt`` (CasADi ``nlpsol``;
:data:`IPOPT_STATUS`). The maps live in :mod:`flexopt.status` and are re-exported here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flexopt.errors import InvalidInputError, SolverError
from flexopt.status import CVXPY_STATUS, HIGHS_STATUS, IPOPT_STATUS, SolveResult, Status, ipopt_status

__all__ = ["ConicProgram", "ProgramResult", "BACKENDS", "solve_program", "CVXPY_STATUS", "HIGHS_STATUS",
           "IPOPT_STATUS"]


@dataclass(frozen=True)
class ConicProgram:
    """An LP/QP in the standard form above. Shapes: H (n, n) or None, g (n,), A (m, n), lba/uba (m,), lbx/ubx (n,)."""

    g: np.ndarray
    A: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    H: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.g.size)

    @property
    def kind(self) -> str:
        return "lp" if self.H is None else "qp"

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of ``x`` (in the scaled units)."""
        ax = self.A @ x
        v = [np.max(np.maximum(self.lba - ax, 0.0), initial=0.0), np.max(np.maximum(ax - self.uba, 0.0), initial=0.0),
             np.max(np.maximum(self.lbx - x, 0.0), initial=0.0), np.max(np.maximum(x - self.ubx, 0.0), initial=0.0)]
        return float(max(v))


@dataclass(frozen=True)
class ProgramResult(SolveResult):
    """Solution of one program: ``x`` (None unless the status is ok), statuses and timing (:class:`SolveResult`)."""

    x: np.ndarray | None


def _cvxpy(prog: ConicProgram, options: dict) -> ProgramResult:
    import cvxpy as cp

    solver = options.get("solver", "HIGHS" if prog.kind == "lp" else "CLARABEL")
    kw = {k: v for k, v in options.items() if k != "solver"}
    x = cp.Variable(prog.n)
    eq = prog.lba == prog.uba
    cons = []
    if np.any(eq):
        cons.append(prog.A[eq] @ x == prog.uba[eq])
    ineq = ~eq
    up = ineq & np.isfinite(prog.uba)
    lo = ineq & np.isfinite(prog.lba)
    if np.any(up):
        cons.append(prog.A[up] @ x <= prog.uba[up])
    if np.any(lo):
        cons.append(prog.A[lo] @ x >= prog.lba[lo])
    fu, fl = np.isfinite(prog.ubx), np.isfinite(prog.lbx)
    if np.any(fu):
        cons.append(x[np.flatnonzero(fu)] <= prog.ubx[fu])
    if np.any(fl):
        cons.append(x[np.flatnonzero(fl)] >= prog.lbx[fl])
    obj = prog.g @ x
    if prog.H is not None:
        L = np.linalg.cholesky(prog.H + 1e-14 * np.eye(prog.n))
        obj = obj + 0.5 * cp.sum_squares(L.T @ x)
    problem = cp.Problem(cp.Minimize(obj), cons)
    if solver == "CLARABEL":
        kw.setdefault("tol_gap_abs", 1e-10)
        kw.setdefault("tol_gap_rel", 1e-10)
        kw.setdefault("tol_feas", 1e-10)
    t0 = time.perf_counter()
    try:
        problem.solve(solver=solver, **kw)
    except cp.error.SolverError as exc:
        raise SolverError(str(exc), backend=f"cvxpy[{solver}]", backend_status="solver_error",
                          status=Status.SOLVER_ERROR) from None
    dt = time.perf_counter() - t0
    status = CVXPY_STATUS.get(problem.status, Status.SOLVER_ERROR)
    value = None if (not status.ok or x.value is None) else np.asarray(x.value, float)
    return ProgramResult(value, status=status, backend=f"cvxpy[{solver}]", backend_status=str(problem.status),
                         solve_time_s=dt)


def _casadi(prog: ConicProgram, options: dict) -> ProgramResult:
    import casadi as ca

    H = ca.DM.zeros(prog.n, prog.n) if prog.H is None else ca.DM(prog.H)
    A = ca.DM(prog.A)
    highs = {"output_flag": False}
    highs.update(options.get("highs", {}))
    solver = ca.conic("direct", "highs", {"h": H.sparsity(), "a": A.sparsity()},
                      {"error_on_fail": False, "highs": highs})
    big = 1e20
    t0 = time.perf_counter()
    try:
        sol = solver(h=H, g=prog.g, a=A, lba=np.maximum(prog.lba, -big), uba=np.minimum(prog.uba, big),
                     lbx=np.maximum(prog.lbx, -big), ubx=np.minimum(prog.ubx, big))
    except RuntimeError as exc:
        raise SolverError(str(exc), backend="casadi[highs]", backend_status="exception",
                          status=Status.SOLVER_ERROR) from None
    dt = time.perf_counter() - t0
    st = solver.stats()
    word = str(st.get("return_status", "Unknown"))
    status = HIGHS_STATUS.get(word, Status.SOLVER_ERROR)
    if status is Status.OPTIMAL and not st.get("success", False):
        status = Status.INACCURATE
    value = np.asarray(sol["x"], float).ravel() if status.ok else None
    return ProgramResult(value, status=status, backend="casadi[highs]", backend_status=word, solve_time_s=dt)


def _ipopt(prog: ConicProgram, options: dict) -> ProgramResult:
    import casadi as ca

    x = ca.SX.sym("x", prog.n)
    f = ca.dot(ca.DM(prog.g), x)
    if prog.H is not None:
        f = f + 0.5 * ca.dot(x, ca.mtimes(ca.DM(prog.H), x))
    gcon = ca.mtimes(ca.DM(prog.A), x)
    ipopt = {"tol": 1e-10, "constr_viol_tol": 1e-10, "print_level": 0, "sb": "yes", "max_iter": 500}
    ipopt.update(options.get("ipopt", {}))
    solver = ca.nlpsol("direct", "ipopt", {"x": x, "f": f, "g": gcon},
                       {"print_time": False, "error_on_fail": False, "ipopt": ipopt})
    t0 = time.perf_counter()
    sol = solver(x0=np.clip(np.zeros(prog.n), prog.lbx, prog.ubx), lbg=prog.lba, ubg=prog.uba,
                 lbx=prog.lbx, ubx=prog.ubx)
    dt = time.perf_counter() - t0
    word = str(solver.stats().get("return_status", "unknown"))
    x_ = np.asarray(sol["x"], float).ravel()
    g_ = prog.A @ x_  # the constraints recomputed from the point, not IPOPT's own report
    residual = float(max(np.max(prog.lba - g_, initial=0.0), np.max(g_ - prog.uba, initial=0.0),
                         np.max(prog.lbx - x_, initial=0.0), np.max(x_ - prog.ubx, initial=0.0)))
    status, accepted = ipopt_status(word, residual, ipopt["constr_viol_tol"])
    value = x_ if status.ok else None
    info = {"iterations": solver.stats().get("iter_count"), "constraint_residual": residual}
    if accepted:
        info["accepted_after"] = accepted
    return ProgramResult(value, status=status, backend="casadi[ipopt]",
                         backend_status=word if not accepted else f"{word}; accepted: {accepted}",
                         solve_time_s=dt, info=info)


#: method name -> backend function
BACKENDS = {"cvxpy": _cvxpy, "casadi": _casadi, "ipopt": _ipopt}


def solve_program(prog: ConicProgram, method: str = "cvxpy", options: dict | None = None) -> ProgramResult:
    """Solve with a registered backend; unknown names raise ``InvalidInputError``.

    A returned ``x`` that is non-finite is turned into ``Status.SOLVER_ERROR`` (never NaNs downstream).
    """
    if method not in BACKENDS:
        raise InvalidInputError("direct.method", f"must be one of {', '.join(BACKENDS)}, got {method!r}")
    res = BACKENDS[method](prog, dict(options or {}))
    if res.x is not None and not np.all(np.isfinite(res.x)):
        return ProgramResult(None, status=Status.SOLVER_ERROR, backend=res.backend,
                             backend_status=res.backend_status + " (non-finite x)", solve_time_s=res.solve_time_s)
    return res
