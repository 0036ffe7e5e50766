"""The one standard program of every design family, its preconditioning and its backends.

Standard form (dense numpy)::

    minimise   ||R x + r||^2 + g^T x
    subject to lba <= A x <= uba,   lbx <= x <= ubx

A quadratic objective is carried as its least-squares factor ``(R, r)``, never as ``H = 2 R^T R``:
the output-planning programs have ``R`` with singular values spread over ~25 decades, and forming
``H`` squares that spread and undoes the preconditioning below. Rows with ``lba == uba`` are
equalities. ``R = None`` makes it an LP.

Backends (registered by name in :data:`BACKENDS`, libraries imported on first use): ``cvxpy``
(Clarabel for least squares, HiGHS for LPs), ``highs`` (CasADi's ``conic`` interface to HiGHS;
the only place ``H`` is formed, for the direct family's diagonal ``R``) and ``ipopt`` (CasADi
``nlpsol``). Each maps its own status word onto :class:`flexopt.status.Status` here, with the maps
of :mod:`flexopt.status`; a returned ``x`` that is not finite is ``solver_error``.

``options["precondition"] = True`` poses the program in ``y`` with ``x = P y``
(:func:`qr_precondition` of the objective and the equalities): the same program and solution in
coordinates where the objective and the equalities have jointly orthonormal columns. It is what
makes Clarabel and IPOPT trustworthy on the output-planning programs (measurements in
docs/design-notes.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from flexopt import validate
from flexopt.errors import InvalidInputError, SolverError
from flexopt.status import CVXPY_STATUS, HIGHS_STATUS, IPOPT_STATUS, SolveResult, Status, ipopt_status

__all__ = ["ConicProgram", "ProgramResult", "BACKENDS", "solve_program", "qr_precondition", "merge_options",
           "CVXPY_STATUS", "HIGHS_STATUS", "IPOPT_STATUS"]

@dataclass(frozen=True)
class ConicProgram:
    """An LP or least-squares QP in the standard form above.

    Shapes: g (n,), A (m, n), lba/uba (m,), lbx/ubx (n,), R (k, n) and r (k,) or both None.
    """

    g: np.ndarray
    A: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    R: np.ndarray | None = None
    r: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.g.size)

    @property
    def kind(self) -> str:
        return "lp" if self.R is None else "qp"

    @property
    def equalities(self) -> np.ndarray:
        """Boolean mask of the rows with ``lba == uba``."""
        return np.isfinite(self.uba) & (self.lba == self.uba)

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of ``x`` (in the program's units)."""
        ax = self.A @ x
        v = [np.max(np.maximum(self.lba - ax, 0.0), initial=0.0), np.max(np.maximum(ax - self.uba, 0.0), initial=0.0),
             np.max(np.maximum(self.lbx - x, 0.0), initial=0.0), np.max(np.maximum(x - self.ubx, 0.0), initial=0.0)]
        return float(max(v))


@dataclass(frozen=True)
class ProgramResult(SolveResult):
    """Solution of one program: ``x`` (None unless the status is ok), statuses and timing (:class:`SolveResult`)."""

    x: np.ndarray | None


def qr_precondition(R: np.ndarray, r: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Change of variables ``x = P y`` under which ``min ||R x + r||^2 s.t. A x = b`` is well scaled.

    ``P = beta T^-1`` with ``T`` the R factor of the QR decomposition of ``[R / ||R||; A / ||A||]``
    (2-norms): the substituted matrices ``R P / (beta ||R||)`` and ``A P / beta`` have jointly
    orthonormal columns, whatever the conditioning of ``R`` (singular values 1e-9 ... 1e18 are
    seen) and of ``A``. ``beta`` makes the data of size one (``||b||`` or ``||r|| / ||R||``).
    Returns ``(P, s, w)``: the objective's residual is divided by ``s = beta ||R||`` and the rows
    of ``A`` by ``w beta`` (``w`` = 2-norms of the rows of ``A T^-1``). When ``[R; A]`` is
    numerically rank deficient (``T`` not invertible: the program has no unique solution) the
    columns are only equilibrated (``T`` = their norms).
    """
    n = A.shape[1] if A.ndim == 2 else R.shape[1]
    sr = float(np.linalg.norm(R, 2)) if R.size else 0.0
    sa = float(np.linalg.norm(A, 2)) if A.size else 0.0
    sr, sa = (sr if sr > 0 else 1.0), (sa if sa > 0 else 1.0)
    M = np.vstack([R / sr, A / sa])
    T = np.linalg.qr(M, mode="r")
    d = np.abs(np.diag(T)) if T.shape[0] == n else np.zeros(n)
    if not (np.all(np.isfinite(T)) and d.min() > 1e-14 * d.max()):
        col = np.linalg.norm(M, axis=0)
        col[~(col > 0)] = 1.0
        T = np.diag(col)
    Ti = np.linalg.solve(T, np.eye(n))
    AT = A @ Ti
    w = np.linalg.norm(AT, axis=1)
    w[~(w > 0)] = 1.0
    beta = max(float(np.linalg.norm(b / w)), float(np.linalg.norm(r)) / sr, 1e-300)
    return beta * Ti, beta * sr, w * beta


def _precondition(prog: ConicProgram) -> tuple[ConicProgram, np.ndarray]:
    """``prog`` in the coordinates of :func:`qr_precondition` over the columns that the objective or
    an equality touches (the others, e.g. a peak variable, keep ``x_j = y_j``), and ``P``.

    The objective is divided by ``s^2`` (a constant), the equality rows by ``w``; bounds on the
    transformed columns become rows of ``A``.
    """
    eq = prog.equalities
    R = prog.R if prog.R is not None else np.zeros((0, prog.n))
    r = prog.r if prog.r is not None else np.zeros(0)
    Aeq, beq = prog.A[eq], prog.uba[eq]
    J = np.flatnonzero(np.any(R != 0, axis=0) | np.any(Aeq != 0, axis=0))
    if J.size == 0:  # nothing to precondition (an LP of inequalities only)
        return prog, None
    Pj, s, w = qr_precondition(R[:, J], r, Aeq[:, J], beq)
    P = np.eye(prog.n)
    P[np.ix_(J, J)] = Pj
    scale = np.ones(prog.A.shape[0])
    scale[eq] = w
    A = (prog.A @ P) / scale[:, None]
    lba, uba = prog.lba / scale, prog.uba / scale
    moved = np.zeros(prog.n, bool)
    moved[J] = True
    bounded = moved & (np.isfinite(prog.lbx) | np.isfinite(prog.ubx))
    lbx, ubx = prog.lbx.copy(), prog.ubx.copy()
    if bounded.any():
        A = np.vstack([A, P[bounded]])
        lba, uba = np.concatenate([lba, prog.lbx[bounded]]), np.concatenate([uba, prog.ubx[bounded]])
        lbx[bounded], ubx[bounded] = -np.inf, np.inf
    new = ConicProgram(g=(P.T @ prog.g) / s**2, A=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
                       R=None if prog.R is None else (prog.R @ P) / s, r=None if prog.r is None else prog.r / s)
    return new, P


def _cvxpy(prog: ConicProgram, options: dict) -> ProgramResult:
    """CVXPY; ``options["solver"]`` (default Clarabel, HiGHS for LPs), the rest passed to ``solve``.

    Clarabel's own (Ruiz) equilibration is not needed on preconditioned data and once made it fail
    at its first iteration or stop inaccurate: with ``precondition`` it is tried off, then on.
    """
    import cvxpy as cp  # deferred: CVXPY costs ~1 s to import

    solver = options.get("solver", "HIGHS" if prog.kind == "lp" else "CLARABEL")
    kw = {k: v for k, v in options.items() if k not in ("solver", "precondition")}
    x = cp.Variable(prog.n)
    eq = prog.equalities
    cons = []
    if np.any(eq):
        cons.append(prog.A[eq] @ x == prog.uba[eq])
    up, lo = ~eq & np.isfinite(prog.uba), ~eq & np.isfinite(prog.lba)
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
    if prog.R is not None:
        obj = obj + cp.sum_squares(prog.R @ x + prog.r)
    problem = cp.Problem(cp.Minimize(obj), cons)
    attempts = [{}]
    if solver == "CLARABEL" and options.get("precondition") and "equilibrate_enable" not in kw:
        attempts = [{"equilibrate_enable": False}, {"equilibrate_enable": True}]
    best, failure = None, None  # best: (rank, status, word, x, solver time)
    t0 = time.perf_counter()
    for extra in attempts:
        try:
            problem.solve(solver=solver, **kw, **extra)
        except cp.error.SolverError as exc:
            failure = exc
            continue
        except np.linalg.LinAlgError as exc:
            raise SolverError(f"linear algebra failed in the solver: {exc}", backend=f"cvxpy[{solver}]",
                              backend_status="LinAlgError", status=Status.SOLVER_ERROR) from None
        status = CVXPY_STATUS.get(problem.status, Status.SOLVER_ERROR)
        value = None if x.value is None else np.array(x.value, float)
        rank = 2 if status == Status.OPTIMAL and value is not None else (1 if status.ok and value is not None else 0)
        if best is None or rank > best[0]:
            best = (rank, status, str(problem.status), value, problem.solver_stats.solve_time)
        if rank == 2:
            break
    dt = time.perf_counter() - t0
    if best is None:
        raise SolverError(str(failure), backend=f"cvxpy[{solver}]", backend_status="solver_error",
                          status=Status.SOLVER_ERROR) from None
    rank, status, word, value, solver_time = best
    return ProgramResult(value if rank else None, status=status, backend=f"cvxpy[{solver}]", backend_status=word,
                         solve_time_s=dt, info={"solver_time_s": solver_time})


def _highs(prog: ConicProgram, options: dict) -> ProgramResult:
    """CasADi's ``conic`` interface to HiGHS; ``options["highs"]`` updates HiGHS's options."""
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    H = ca.DM.zeros(prog.n, prog.n) if prog.R is None else ca.DM(2.0 * prog.R.T @ prog.R)
    g = prog.g if prog.R is None else prog.g + 2.0 * prog.R.T @ prog.r
    A = ca.DM(prog.A)
    highs = {"output_flag": False}
    highs.update(options.get("highs", {}))
    big = 1e20
    solver, sol, dt = _casadi_solve(
        lambda: ca.conic("program", "highs", {"h": H.sparsity(), "a": A.sparsity()},
                         {"error_on_fail": False, "highs": highs}), "highs",
        h=H, g=g, a=A, lba=np.maximum(prog.lba, -big), uba=np.minimum(prog.uba, big),
        lbx=np.maximum(prog.lbx, -big), ubx=np.minimum(prog.ubx, big))
    st = solver.stats()
    word = str(st.get("return_status", "Unknown"))
    status = HIGHS_STATUS.get(word, Status.SOLVER_ERROR)
    if status is Status.OPTIMAL and not st.get("success", False):
        status = Status.INACCURATE
    value = np.asarray(sol["x"], float).ravel() if status.ok else None
    return ProgramResult(value, status=status, backend="casadi[highs]", backend_status=word, solve_time_s=dt)


def _ipopt(prog: ConicProgram, options: dict) -> ProgramResult:
    """CasADi ``nlpsol`` with IPOPT; ``options["ipopt"]`` updates IPOPT's options.

    A stalled search direction is accepted (``inaccurate``) only when the constraints recomputed
    from the point hold to ``constr_viol_tol`` (default 1e-10, as ``tol``).
    """
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    x = ca.SX.sym("x", prog.n)
    f = ca.dot(ca.DM(prog.g), x)
    if prog.R is not None:
        f = f + ca.sumsqr(ca.mtimes(ca.DM(prog.R), x) + ca.DM(prog.r))
    ipopt = {"print_level": 0, "sb": "yes", "max_iter": 500, "tol": 1e-10, "constr_viol_tol": 1e-10}
    ipopt.update(options.get("ipopt", {}))
    solver, sol, dt = _casadi_solve(
        lambda: ca.nlpsol("program", "ipopt", {"x": x, "f": f, "g": ca.mtimes(ca.DM(prog.A), x)},
                          {"print_time": False, "error_on_fail": False, "ipopt": ipopt}), "ipopt",
        x0=np.clip(np.zeros(prog.n), prog.lbx, prog.ubx), lbg=prog.lba, ubg=prog.uba, lbx=prog.lbx, ubx=prog.ubx)
    stats = solver.stats()
    word = str(stats.get("return_status", "unknown"))
    x_ = np.asarray(sol["x"], float).ravel()
    residual = prog.violation(x_) if np.all(np.isfinite(x_)) else None
    status, accepted = ipopt_status(word, residual, float(ipopt["constr_viol_tol"]))
    info = {"iterations": stats.get("iter_count"), "constraint_residual": residual}
    if accepted:
        info["accepted_after"] = accepted
    return ProgramResult(x_ if status.ok else None, status=status, backend="casadi[ipopt]",
                         backend_status=word if not accepted else f"{word}; accepted: {accepted}",
                         solve_time_s=dt, info=info)


def _casadi_solve(build, name: str, **args):
    """``(solver, solution, solve time)``: the CasADi solver from ``build()``, called on ``args``.

    CasADi's refusal of an option while building is the caller's input error; an exception while
    solving is a solver failure.
    """
    try:
        solver = build()
    except RuntimeError as exc:
        raise InvalidInputError(f"options.{name}", f"CasADi refused the {name} options: "
                                                   f"{str(exc).strip().splitlines()[-1]}") from None
    t0 = time.perf_counter()
    try:
        sol = solver(**args)
    except RuntimeError as exc:
        raise SolverError(str(exc), backend=f"casadi[{name}]", backend_status="exception",
                          status=Status.SOLVER_ERROR) from None
    return solver, sol, time.perf_counter() - t0


#: backend name -> solver function
BACKENDS = {"cvxpy": _cvxpy, "highs": _highs, "ipopt": _ipopt}


def solve_program(prog: ConicProgram, backend: str = "cvxpy", options: dict | None = None) -> ProgramResult:
    """Solve with a registered backend (the families check their own method names first).

    ``options["precondition"]`` (default False) solves in the coordinates of :func:`qr_precondition`
    and maps the answer back. A returned ``x`` that is non-finite becomes ``solver_error`` (never
    NaNs downstream).
    """
    validate.string("backend", backend, BACKENDS)
    options = dict(options or {})
    prog, P = _precondition(prog) if options.get("precondition") else (prog, None)
    res = BACKENDS[backend](prog, options)
    if res.x is None:
        return res
    x = res.x if P is None else P @ res.x
    if not np.all(np.isfinite(x)):
        return replace(res, x=None, status=Status.SOLVER_ERROR, backend_status=res.backend_status + " (non-finite x)")
    return replace(res, x=x)


def merge_options(defaults: dict, options: dict | None) -> dict:
    """A family's default backend options updated by the caller's (nested dicts, e.g. ``ipopt``, merged)."""
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in defaults.items()}
    for k, v in (options or {}).items():
        merged[k] = {**merged[k], **v} if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
    return merged
