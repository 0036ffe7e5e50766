"""QP solvers of the fast MPC form behind one interface, :class:`QPBackend`.

``"daqp"`` (DAQP, dual active set: exact for its active set where many nearly parallel torque rows
are active at once) or ``"osqp"`` (OSQP, ADMM). Built once on the first QP of
:class:`~flexopt.mpc.fast.FastMPC`, re-solved each step with new data, warm-started from the
previous solution moved by one MPC sample (``row_next[i]``: the row old row ``i`` becomes, ``-1``
when it leaves the horizon). Measurements: ``benchmarks/README.md`` (Design notes: MPC).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from flexopt.errors import SolverError
from flexopt.mpc.kernels import warm_start_sense
from flexopt.status import DAQP_EXITFLAGS, DAQP_STATUS, OSQP_STATUS, Status

__all__ = ["QPBackend", "DAQPBackend", "OSQPBackend", "QP_SOLVERS", "DAQP_DEFAULTS", "OSQP_DEFAULTS"]

#: DAQP settings (merged under ``spec.daqp``; the rest are DAQP's): the cap bounds a bad step (it then falls back)
DAQP_DEFAULTS = {"iter_limit": 1000}

#: OSQP settings for the fast form's scaled QP (variables in ``amax`` and ``umax``, torque rows in
#: ``umax``, cost normalised to a unit largest diagonal of its constant part; ``benchmarks/README.md``):
#:
#: * ``eps_abs = eps_rel = 1e-7``: a torque-row residual of 1e-7 umax is 5 orders below the torque
#:   margin; the tight tolerance is for polishing, which must read the active set off the ADMM iterate:
#:   on the saturated arc ~10 nearly parallel torque rows (2 ms apart) are active together, and at 1e-5
#:   the guess was wrong on two of the showcase's steps;
#: * ``polishing``: the active-set KKT solve of the guessed set, so where it succeeds the move is the
#:   active-set solution itself (the tests compare it with DAQP's); ``polish_refine_iter = 10``: polish
#:   solves the KKT system regularised by ``delta = 1e-6`` and each refinement shrinks that error by about
#:   ``delta ||K^-1||`` (~0.16 unscaled here, the inverse large on the nearly parallel rows); after 3 a
#:   step of the linear showcase run still differed from DAQP's solution by 5e-11 (more than rounding);
#: * ``adaptive_rho``: the curvature spans 0.4 (the path accelerations) to 1.6e5 (the slacks' exact
#:   penalty), no fixed ``rho`` suits both (fixed 0.1/1/10 measured slower or not converging);
#: * ``max_iter = 10000``: a cold solve on the saturated arc takes 1e3-3e3 iterations (ADMM on the
#:   nearly parallel active rows), warm-started steps 1-25; the cap bounds a failed step (~0.1 s);
#: * ``check_termination = 1``: a warm-started step is often done after one iteration.
OSQP_DEFAULTS = {"eps_abs": 1e-7, "eps_rel": 1e-7, "eps_prim_inf": 1e-6, "eps_dual_inf": 1e-6, "max_iter": 10000,
                 "polishing": True, "polish_refine_iter": 10, "adaptive_rho": True, "verbose": False,
                 "warm_starting": True, "check_termination": 1}


@runtime_checkable
class QPBackend(Protocol):
    """What :class:`~flexopt.mpc.fast.FastMPC` needs of a QP solver ``min x'Px/2 + q'x, l <= A x <= u``.

    Built as ``cls(P, q, A, l, u, settings, row_next, pattern=None)`` (``settings`` merged over its defaults;
    ``pattern``: optional boolean masks ``(P_mask, A_mask)`` of the entries that may ever be nonzero, the
    others structurally zero, which a sparse backend need not store);
    ``needs_x0``: :meth:`solve` uses the primal start ``x0`` (else None is passed);
    ``resumes_after_failure``: the warm start is kept after a failed solve (else the caller drops it).
    """

    name: str
    settings: dict
    needs_x0: bool
    resumes_after_failure: bool

    def solve(self, P, q, A, l, u, x0, shifted: bool) -> tuple[np.ndarray | None, Status, str, int]:
        """``(x or None, status, backend's words, iterations)``; ``shifted``: move the warm start by one sample."""

    def drop_warm_start(self) -> None:
        """Forget the previous solution: the next solve starts cold."""


class _WarmStarted:
    """The warm start shared by the backends: the last successful multipliers, or None."""

    _warm = None

    def drop_warm_start(self) -> None:
        self._warm = None


def _setup_failed(backend: str, exc: Exception) -> SolverError:
    return SolverError(f"setup failed: {exc}", backend=backend, backend_status=type(exc).__name__,
                       status=Status.SOLVER_ERROR)


def _daqp_words(flag: int) -> str:
    return f"{DAQP_EXITFLAGS.get(flag, 'unknown exit flag')} (exit flag {flag})"


class DAQPBackend(_WarmStarted):
    """DAQP: one :class:`daqp.Model` (memory allocated once), ``update`` + ``solve`` each step.

    The first ``n`` rows of the QP are the variables' simple bounds, passed as DAQP's simple bounds
    (only ``A[n:]`` is passed, a view). Warm start: the last working set (signs of the multipliers)
    as ``sense`` (``1`` active, ``| 2`` at the lower bound).
    """

    name = "daqp"
    needs_x0 = False  # an active-set method: the working set is its warm start, not a primal point
    resumes_after_failure = False  # a failed working set is no start

    def __init__(self, P, q, A, l, u, settings: dict, row_next: np.ndarray, pattern=None):
        import daqp

        self._n = n = P.shape[0]
        if not np.array_equal(A[:n], np.eye(n)):
            raise SolverError("the first rows of the QP must be the variables' simple bounds", backend="daqp",
                              backend_status="layout", status=Status.SOLVER_ERROR)
        self._next = row_next
        self.settings = {**DAQP_DEFAULTS, **settings}
        self._model = daqp.Model()
        try:
            self._model.settings = self.settings
            flag, _ = self._model.setup(P, q, A[n:], u, l, np.zeros(A.shape[0], dtype=np.int32))
        except Exception as exc:  # noqa: BLE001 - keep DAQP's words
            raise _setup_failed("daqp", exc) from exc
        if flag < 0:
            raise SolverError(f"setup failed: {_daqp_words(flag)}", backend="daqp", backend_status=str(flag),
                              status=DAQP_STATUS.get(flag, Status.SOLVER_ERROR))
        self._sense = np.zeros(A.shape[0], dtype=np.int32)
        self._A_src = self._A_gen = None
        if warm_start_sense is not None:
            # load the compiled kernel now: its first call reads it from Numba's disk cache, which would
            # otherwise land on the first warm-started step (a p99 outlier)
            warm_start_sense(np.zeros(A.shape[0]), row_next, True, np.zeros(A.shape[0], dtype=np.int32))

    def solve(self, P, q, A, l, u, x0, shifted: bool):
        sense = self._sense  # DAQP copies it
        if self._warm is None:
            sense[:] = 0
        elif warm_start_sense is not None:
            warm_start_sense(self._warm, self._next, shifted, sense)
        else:  # pragma: no cover - numpy fallback of the kernel
            sense[:] = 0
            act = np.flatnonzero(self._warm)
            rows = self._next[act] if shifted else act
            keep = rows >= 0
            sense[rows[keep]] = np.where(self._warm[act[keep]] < 0, 3, 1)
        if A is not self._A_src:  # the general rows (a view of FastMPC's buffer, made once)
            self._A_src, self._A_gen = A, A[self._n:]
        flag = int(self._model.update(H=P, f=q, A=self._A_gen, bupper=u, blower=l, sense=sense))
        if flag < 0:  # e.g. H not positive definite: the model keeps its old data, so do not solve
            return None, DAQP_STATUS.get(flag, Status.SOLVER_ERROR), _daqp_words(flag), 0
        x, _, flag, info = self._model.solve()
        flag = int(flag)
        status = DAQP_STATUS.get(flag, Status.SOLVER_ERROR)
        if status.ok:
            self._warm = np.array(info["lam"], dtype=float)
        return (np.asarray(x, dtype=float) if status.ok else None), status, _daqp_words(flag), \
            int(info["iterations"])


class OSQPBackend(_WarmStarted):
    """OSQP: a fixed sparsity pattern (``pattern``, else every entry of ``P`` and ``A``), ``update`` each step
    (a KKT refactorisation: its cost grows with the stored entries, ``benchmarks/README.md``); warm-started
    in the primal (the shifted plan, from the caller) and the dual (the last multipliers moved by one sample).

    Cold start (first step, after :meth:`drop_warm_start`): the dual starts at the multipliers of the simple
    bounds on which ``x0`` sits, from the cost gradient there. For the fast form these are the slack
    bounds ``s >= 0``, whose multiplier is the exact penalty (~1.6e3 in the scaled cost, ~100 times any
    torque multiplier, on a curvature of 1.6e5): from zero, ADMM moves it by a factor ``rho / (P_ss + rho)``
    per iteration and does not reach it in any useful number of iterations. After an iteration limit the
    last ADMM dual iterate is kept as the next start (``resumes_after_failure``): dropping it made every
    following step cold again, so one failed cold step became a run of fallbacks. ``last_polish`` is
    OSQP's ``status_polish`` of the last solve (1: the returned point is the polished active-set solution).
    """

    name = "osqp"
    needs_x0 = True  # ADMM: warm-started in the primal (and the dual)
    resumes_after_failure = True  # after the iteration limit: the last ADMM dual iterate (see solve)

    def __init__(self, P, q, A, l, u, settings: dict, row_next: np.ndarray, pattern=None):
        import osqp
        import scipy.sparse as sp

        nv = P.shape[0]
        if pattern is None:  # every entry (of P's upper triangle)
            pattern = (np.triu(np.ones((nv, nv), dtype=bool)), np.ones(A.shape, dtype=bool))
        pat_P, pat_A = np.triu(np.asarray(pattern[0], dtype=bool)), np.asarray(pattern[1], dtype=bool)
        # flat (row-major) positions of the stored entries, in CSC order (column by column)
        cP, rP = np.nonzero(pat_P.T)
        cA, rA = np.nonzero(pat_A.T)
        self._flat_P, self._flat_A = rP * nv + cP, rA * A.shape[1] + cA
        ones_P = sp.csc_matrix(pat_P.astype(float))
        ones_A = sp.csc_matrix(pat_A.astype(float))
        ones_P.data[:] = P.take(self._flat_P)
        ones_A.data[:] = A.take(self._flat_A)
        self.settings = {**OSQP_DEFAULTS, **settings}
        self._solver = osqp.OSQP()
        try:
            self._solver.setup(ones_P, q, ones_A, l, u, **self.settings)
        except Exception as exc:  # noqa: BLE001 - keep OSQP's words
            raise _setup_failed("osqp", exc) from exc
        self._next = row_next
        old = np.full(A.shape[0], -1)
        ok = row_next >= 0
        old[row_next[ok]] = np.nonzero(ok)[0]
        self._row_prev = old  # new row -> old row (-1: none)
        self._bounds_first = bool(np.array_equal(A[:nv], np.eye(nv)))
        self.last_polish = 0

    def _bound_multipliers(self, P, q, l, u, x0):
        """Cold dual start: the multipliers of the simple bounds (the first ``n`` rows) on which ``x0`` sits,
        from the cost gradient there (``P x0 + q + y = 0`` on those rows), zero elsewhere."""
        n = P.shape[0]
        y = np.zeros(l.shape[0])
        if x0 is None or not self._bounds_first:
            return y
        grad = P @ x0 + q
        at_lo = (x0 <= l[:n]) & (grad > 0.0)
        at_hi = (x0 >= u[:n]) & (grad < 0.0)
        y[:n] = np.where(at_lo | at_hi, -grad, 0.0)
        return y

    def solve(self, P, q, A, l, u, x0, shifted: bool):
        s = self._solver
        s.update(Px=P.take(self._flat_P), q=q, Ax=A.take(self._flat_A), l=l, u=u)
        y = self._warm
        if y is not None and shifted:
            y = np.where(self._row_prev >= 0, y[np.maximum(self._row_prev, 0)], 0.0)
        if y is None:
            y = self._bound_multipliers(P, q, l, u, x0)
        s.warm_start(x=x0, y=y)
        res = s.solve(raise_error=False)
        status = str(res.info.status)
        self.last_polish = int(res.info.status_polish)
        ok = status in ("solved", "solved inaccurate") and res.x is not None and np.all(np.isfinite(res.x))
        if ok or (status == "maximum iterations reached" and res.y is not None and np.all(np.isfinite(res.y))):
            self._warm = np.array(res.y)  # an unfinished ADMM iterate is still the best dual start
        return (np.array(res.x) if ok else None), OSQP_STATUS.get(status, Status.SOLVER_ERROR), status, \
            int(res.info.iter)


#: QP solvers of the fast form, by name (each a :class:`QPBackend`)
QP_SOLVERS = {"daqp": DAQPBackend, "osqp": OSQPBackend}
