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
``nlpsol``) and ``dense`` (the solvers called directly, no modelling layer: DAQP on the least-squares
programs in least-distance form, the equalities eliminated; HiGHS through ``highspy`` on LPs). Each maps its own status word onto :class:`flexopt.status.Status` here, with the maps
of :mod:`flexopt.status`; a returned ``x`` that is not finite is ``solver_error``.

``options["precondition"] = True`` poses the program in ``y`` with ``x = P y``
(:func:`qr_precondition` of the objective and the equalities): the same program and solution in
coordinates where the objective and the equalities have jointly orthonormal columns. It is what
makes Clarabel and IPOPT trustworthy on the output-planning programs (measurements in
docs/design-notes.md).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np

from flexopt import validate
from flexopt.errors import InvalidInputError, SolverError
from flexopt.status import (CVXPY_STATUS, DAQP_EXITFLAGS, DAQP_STATUS, HIGHS_STATUS, IPOPT_STATUS, SolveResult,
                             Status, ipopt_status)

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


#: DAQP settings of the ``dense`` backend (the caller's ``options["daqp"]`` updates them): rows in the
#: least-distance coordinates are normalised, so 1e-10 is a tolerance relative to a unit row
DENSE_DAQP = {"primal_tol": 1e-10, "iter_limit": 10000}
#: ... and on LPs (``eps_prox`` > 0: proximal-point iterations, as DAQP solves LPs). On the limited
#: designs' LPs it returned HiGHS's peak to 12 digits in ~0.4 ms against HiGHS's ~20-40 ms
DENSE_DAQP_LP = {**DENSE_DAQP, "eps_prox": 1e-2, "iter_limit": 100000}
#: relative size of a diagonal entry of a triangular factor below which it counts as zero (rank lost)
_RANK_TOL = 1e-13


def _upper_solve(T: np.ndarray, B: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``T^-1 B`` (``T^-T B`` when ``transpose``) for an upper triangular ``T``: LAPACK's ``dtrtrs`` called as
    ``scipy.linalg.solve_triangular`` calls it (the same routine and arguments, so the same result bit for
    bit), without its per-call validation (~50 us, more than the solve on these sizes); the checks it made
    (finite data, a nonsingular ``T``) are made here."""
    from scipy.linalg.lapack import dtrtrs  # deferred: SciPy's linear algebra only for this backend

    T = np.asarray(T, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(B))):
        raise ValueError("array must not contain infs or NaNs")
    if T.flags.f_contiguous:
        x, info = dtrtrs(T, B, lower=0, trans=int(transpose), unitdiag=0)
    else:  # the transposed (lower triangular) system in Fortran order, as solve_triangular does
        x, info = dtrtrs(T.T, B, lower=1, trans=int(not transpose), unitdiag=0)
    if info > 0:
        raise np.linalg.LinAlgError(f"singular matrix: resolution failed at diagonal {info - 1}")
    if info < 0:
        raise ValueError(f"illegal value in {-info}-th argument of internal trtrs")
    return x


def _null_space(prog: ConicProgram):
    """``(x0, Z)``: the minimum-norm point of the equality rows and an orthonormal basis of their null
    space (QR of ``A_eq^T``), so that ``x = x0 + Z v`` meets them for every ``v`` to round-off."""
    eq = prog.equalities
    n = prog.n
    if not np.any(eq):
        return np.zeros(n), np.eye(n)
    Aeq, beq = prog.A[eq], prog.uba[eq]
    m = Aeq.shape[0]
    Q, Rq = np.linalg.qr(Aeq.T, mode="complete")
    d = np.abs(np.diag(Rq[:m, :m])) if m <= n else np.zeros(1)
    if m > n or not (np.all(np.isfinite(d)) and d.min() > _RANK_TOL * d.max()):
        raise SolverError("the equality rows are rank deficient (or more than the variables): the dense backend "
                          "eliminates them and needs them independent; use the cvxpy backend", backend="dense",
                          backend_status="rank-deficient equalities", status=Status.SOLVER_ERROR)
    x0 = Q[:, :m] @ _upper_solve(Rq[:m, :m], beq, transpose=True)
    return x0, Q[:, m:]


#: least-distance maps of recent programs (:func:`_least_distance_map`), least recently used out
_LD_MAPS: OrderedDict = OrderedDict()
_LD_MAPS_MAX = 8


def _least_distance_map(prog: ConicProgram) -> tuple[np.ndarray, np.ndarray]:
    """``(G, xq)`` with ``x = xq + G w`` the points that meet the equalities, in which the objective is
    ``||w||^2`` plus a constant (see :func:`_daqp_least_distance`); for an LP ``G = Z``, ``xq = x0``
    (:func:`_null_space`).

    It depends on the equality rows and the objective's factor only, which stay the same over the
    rounds of a constraint exchange and over a sweep of limits: it is kept for the last
    :data:`_LD_MAPS_MAX` such data, keyed on their exact bytes (never stale: other data, another key).
    """
    eq = prog.equalities
    key = (prog.n, prog.A[eq].tobytes(), prog.uba[eq].tobytes()) + (
        () if prog.R is None else (prog.R.shape, prog.R.tobytes(), prog.r.tobytes()))
    hit = _LD_MAPS.get(key)
    if hit is not None:
        _LD_MAPS.move_to_end(key)
        return hit
    x0, Z = _null_space(prog)
    k = Z.shape[1]
    if k == 0:
        G, xq = np.zeros((prog.n, 0)), x0
    elif prog.R is None:  # an LP: the null-space coordinates themselves
        G, xq = Z, x0
    else:
        Qr, S = np.linalg.qr(prog.R @ Z)
        d = np.abs(np.diag(S)) if S.shape[0] == k else np.zeros(1)
        if not (np.all(np.isfinite(d)) and d.min() > _RANK_TOL * d.max()):
            raise SolverError("the objective is not positive definite on the equalities' null space: the dense "
                              "backend needs a unique minimiser; use the cvxpy backend", backend="dense[daqp]",
                              backend_status="singular objective", status=Status.SOLVER_ERROR)
        q = Qr.T @ (prog.R @ x0 + prog.r)
        G = Z @ _upper_solve(S, np.eye(k))  # x = xq + G w
        xq = x0 - G @ q
    for a in (G, xq):
        a.setflags(write=False)
    _LD_MAPS[key] = (G, xq)
    while len(_LD_MAPS) > _LD_MAPS_MAX:
        _LD_MAPS.popitem(last=False)
    return G, xq


#: a reduced inequality row whose norm is at most this fraction of its original row's is implied by the
#: equalities (what is left is the elimination's round-off, ~1e-16 relative): treated as constant
IMPLIED_ROW_RTOL = 1e-12


def _row_norms(M: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(M, axis=1)`` of a real matrix, bit for bit (the same squares and the same reduction:
    ``sqrt(add.reduce(M * M, axis=1))``, which ``norm`` computes as ``(M.conj() * M).real``), without its copies."""
    return np.sqrt(np.add.reduce(M * M, axis=1))


def _reduced_rows(prog: ConicProgram, G: np.ndarray, xq: np.ndarray):
    """The inequality rows and finite variable bounds of ``prog`` in ``w`` of ``x = xq + G w``, each row
    divided by its 2-norm, with bounds clipped to +-1e30: ``(C, lo, hi)``; None when a row that no
    longer depends on ``w`` is violated (then the program is infeasible)."""
    eq = prog.equalities
    ineq = ~eq
    bounded = np.isfinite(prog.lbx) | np.isfinite(prog.ubx)
    Ai = prog.A[ineq]
    C = np.vstack([Ai @ G, G[bounded]])
    lo = np.concatenate([prog.lba[ineq] - Ai @ xq, prog.lbx[bounded] - xq[bounded]])
    hi = np.concatenate([prog.uba[ineq] - Ai @ xq, prog.ubx[bounded] - xq[bounded]])
    nrm = _row_norms(C)
    # a row the equalities already fix is round-off in w (norm ~1e-16 of the original row's): constant,
    # checked against its bounds to the substitution's rounding instead of normalised into a spurious
    # unit-norm constraint
    orig = np.concatenate([_row_norms(Ai), np.ones(int(np.count_nonzero(bounded)))])
    scale = orig * max(1.0, float(np.linalg.norm(xq)))
    empty = ~(nrm > IMPLIED_ROW_RTOL * orig)
    tol = 1e-9 * scale
    if np.any(empty & ((lo > tol) | (hi < -tol))):
        return None
    keep = ~empty & (np.isfinite(lo) | np.isfinite(hi))
    C, lo, hi, nrm = C[keep], lo[keep], hi[keep], nrm[keep]
    big = 1e30
    return (np.ascontiguousarray(C / nrm[:, None]), np.maximum(lo / nrm, -big), np.minimum(hi / nrm, big))


def _daqp_least_distance(prog: ConicProgram, options: dict) -> ProgramResult:
    """A least-squares program (or an LP) by DAQP (dual active set) in least-distance form.

    The equalities are eliminated (``x = x0 + Z v``, :func:`_null_space`) and the objective's factor
    on the null space is triangularised (``R Z = Q S``, :func:`_least_distance_map`): in ``w = S v + Q^T (R x0 + r)`` the program
    is ``min ||w||^2 + g^T x`` under the inequality rows and finite variable bounds, each row
    normalised to unit 2-norm. Its Hessian is ``2 I``, whatever the spread of ``R``'s singular values:
    the objective is never squared into ``H = 2 R^T R`` (what the module docstring warns against).
    The active-set solution is exact for its active set, to the rounding of the substitution. An LP
    (``R = None``) is posed in the null-space coordinates with ``H = 0`` (:data:`DENSE_DAQP_LP`).
    """
    import daqp  # deferred: DAQP only for this backend

    settings = {**DENSE_DAQP, **options.get("daqp", {})}
    t0 = time.perf_counter()
    G, xq = _least_distance_map(prog)
    k = G.shape[1]
    if k == 0:  # the equalities fix x: feasible or not
        x = xq
        ok = prog.violation(x) <= 1e-9 * max(1.0, float(np.max(np.abs(prog.A @ x), initial=0.0)))
        return ProgramResult(x if ok else None, status=Status.OPTIMAL if ok else Status.INFEASIBLE,
                             backend="dense[daqp]", backend_status="fixed by the equalities",
                             solve_time_s=time.perf_counter() - t0)
    rows = _reduced_rows(prog, G, xq)
    if rows is None:  # a row that no longer depends on w and is violated
        return ProgramResult(None, status=Status.INFEASIBLE, backend="dense[daqp]",
                             backend_status="a row fixed by the equalities is violated",
                             solve_time_s=time.perf_counter() - t0)
    C, lo, hi = rows
    lp = prog.R is None
    if lp:  # an LP: DAQP's proximal-point iterations on H = 0 (each a strictly convex QP; exact at the end)
        settings = {**DENSE_DAQP_LP, **options.get("daqp", {})}
    H = np.zeros((k, k)) if lp else 2.0 * np.eye(k)
    f = G.T @ prog.g
    sense = np.zeros(C.shape[0], dtype=np.int32)
    try:
        w, _, flag, info = daqp.solve(H, f, C, hi, lo, sense, **settings)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError("options.daqp", f"DAQP refused the settings {settings}: {exc}") from None
    dt = time.perf_counter() - t0
    flag = int(flag)
    word = DAQP_EXITFLAGS.get(flag, f"exit flag {flag}")
    status = DAQP_STATUS.get(flag, Status.SOLVER_ERROR)
    x = xq + G @ np.asarray(w, float) if status.ok else None
    return ProgramResult(x, status=status, backend="dense[daqp]", backend_status=word, solve_time_s=dt,
                         info={"iterations": int(info.get("iterations", -1)) if isinstance(info, dict) else -1,
                               "rows": int(C.shape[0]), "variables": int(k)})


def _highspy_lp(prog: ConicProgram, options: dict) -> ProgramResult:
    """An LP by HiGHS through its own Python interface (``highspy``), no modelling layer.

    Posed as the least-squares programs are for DAQP: the equalities eliminated (``x = x0 + Z v``,
    :func:`_null_space`), the other rows and the finite variable bounds as rows in ``v``, each divided
    by its 2-norm. On the limited designs' LPs (21 variables, 14 dense cancellation and boundary rows
    whose entries span many decades) HiGHS took ~100 ms on the rows as given and ~1-3 ms on these.
    ``options["highs"]`` updates HiGHS's options.
    """
    import highspy  # deferred: HiGHS only for this backend

    t0 = time.perf_counter()
    G, xq = _least_distance_map(prog)
    k = G.shape[1]
    if k == 0:
        ok = prog.violation(xq) <= 1e-9 * max(1.0, float(np.max(np.abs(prog.A @ xq), initial=0.0)))
        return ProgramResult(xq if ok else None, status=Status.OPTIMAL if ok else Status.INFEASIBLE,
                             backend="dense[highs]", backend_status="fixed by the equalities",
                             solve_time_s=time.perf_counter() - t0)
    rows = _reduced_rows(prog, G, xq)
    if rows is None:
        return ProgramResult(None, status=Status.INFEASIBLE, backend="dense[highs]",
                             backend_status="a row fixed by the equalities is violated",
                             solve_time_s=time.perf_counter() - t0)
    C, lo, hi = rows
    h = highspy.Highs()
    opts = {"output_flag": False, **options.get("highs", {})}
    for key, value in opts.items():
        if h.setOptionValue(key, value) != highspy.HighsStatus.kOk:
            raise InvalidInputError("options.highs", f"HiGHS refused the option {key} = {value!r}")
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = k, C.shape[0]
    lp.col_cost_ = G.T @ prog.g
    lp.col_lower_ = np.full(k, -inf)
    lp.col_upper_ = np.full(k, inf)
    lp.row_lower_ = np.where(lo > -1e30, lo, -inf)
    lp.row_upper_ = np.where(hi < 1e30, hi, inf)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = (np.arange(k + 1) * C.shape[0]).astype(np.int32)  # dense, column by column
    lp.a_matrix_.index_ = np.tile(np.arange(C.shape[0], dtype=np.int32), k)
    lp.a_matrix_.value_ = np.asfortranarray(C).ravel(order="F")
    h.passModel(lp)
    h.run()
    word = h.modelStatusToString(h.getModelStatus())
    status = HIGHS_STATUS.get(word, Status.SOLVER_ERROR)
    x = xq + G @ np.asarray(h.getSolution().col_value, float) if status.ok else None
    return ProgramResult(x, status=status, backend="dense[highs]", backend_status=word,
                         solve_time_s=time.perf_counter() - t0, info={"rows": int(C.shape[0]), "variables": int(k)})


def _dense(prog: ConicProgram, options: dict) -> ProgramResult:
    """The dense solvers called directly on the standard form, no modelling layer: DAQP on the reduced
    program (:func:`_daqp_least_distance`; least squares in least-distance form, LPs by its proximal
    point iterations), or for LPs HiGHS with ``options["lp_solver"] = "highs"`` (:func:`_highspy_lp`)."""
    lp_solver = options.get("lp_solver", "daqp")
    validate.string("options.lp_solver", lp_solver, ("daqp", "highs"))
    if prog.kind == "lp" and lp_solver == "highs":
        return _highspy_lp(prog, options)
    return _daqp_least_distance(prog, options)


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
BACKENDS = {"cvxpy": _cvxpy, "highs": _highs, "ipopt": _ipopt, "dense": _dense}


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
