"""Fast form of the MPC: real-time iteration on the condensed QP.

Each step linearises the torque ``u`` and the path error ``e`` of the error-coordinate prediction
(:meth:`PredictionModel.linearise`, exact Jacobians) around the previous plan shifted by one sample,
``u ~ u_bar + J_u (a - a_bar)``, ``e ~ e_bar + J_e (a - a_bar)`` (Gauss-Newton on the error cost),
and solves one QP in the ``N`` path accelerations ``a`` (the plant state eliminated by the constant
matrices of :class:`~flexopt.mpc.model.PredictionModel`; scaled: ``a / amax``, torques in ``umax``,
speeds in ``vmax``, cost normalised once) with a :class:`~flexopt.mpc.qp.QPBackend` of
:data:`QP_SOLVERS`, built once and warm-started from the previous step.

Soft torque bound: ``|u_j| <= ub + s_1`` for the first ``subdivisions`` prediction points and
``|u_j| <= ub + s_2`` for the others, with an exact (L1) penalty :data:`SLACK_PENALTY` on
``s_1, s_2 >= 0``: the measured state may already sit just past the tightened bound
``ub = (1 - torque_margin) umax``, or a linearisation far from the solution may admit no move that
keeps it, and the hard QP would then be infeasible. So every QP is feasible, and the slacks are
zero whenever the hard problem is. A step whose slack stays within the margin (``ub + s <= umax``)
is ``optimal`` with ``info["softened"]``; beyond the margin it is ``infeasible`` and the
least-violating move is applied. A step the QP solver does not solve reports the solver's status
and applies the shifted previous plan.

Robust option (``spec.robust = "disturbance"``): an offset-free estimate of the model mismatch as a
constant forcing ``f`` of the error state, ``xt' = (A + B K) xt - Pi' omega gamma_ddot + f``. Each step
keeps the error state it predicts one sample ahead for the move it applies (with the current ``f``);
at the next step the measured state gives the innovation ``delta = xt_k - xt_pred`` and ``f`` is
updated so that it explains it (``f += Psi_M^-1 delta``, ``Psi_M = int_0^Ts expm((A + B K) s) ds``).
Its torque over the horizon, ``du_j = K Psi_j f`` (plan-independent, :attr:`PredictionModel.Uf`),
and a margin ``m_j`` growing linearly over the horizon (``robust_margin`` at the first point to
``robust_margin + robust_growth`` at the last, fractions of ``umax``) shift the torque rows:
``-(ub - m_j) <= u_j + du_j <= ub - m_j``; and the first move may change by at most ``robust_rate``
from the last one applied (the coming sample's prediction error grows with that change). Only the
bounds change (the QP is built once). A
step is ``infeasible`` when its plan, predicted with ``du``, breaks ``umax`` somewhere in the horizon
(the slack rule of the nominal form would call the tightening itself a failure). Why a state
forcing and not a torque offset: on the +-10 % mismatch draws the nominal prediction misses the
torque by up to ~0.4 umax within 2-4 ms of each sample (the loop's fast poles move the measured
error state towards the nominal model's equilibrium, which the real arm does not have), so a
torque offset from the last sample lags behind it; the measurements are in docs/guide/mpc.md ("The robust option").
With the default ``robust_gain = 1`` the update is unfiltered: it amounts to
``f = Psi_M^-1 (xt_k - xt_nominal)``, the one-sample innovation scaled by ``Psi_M^-1`` (about
``1 / Ts``), so a noisy state estimate (a Kalman filter's on a noisy tip sensor) goes into ``f`` with
that gain; ``robust_gain < 1`` filters it (``f += gain Psi_M^-1 delta``, pole ``1 - gain`` per sample).
A non-finite estimate is reported as non-finite QP data and dropped.

The move weight ``robust_move_weight`` adds ``sum_i Ts w (a_i - a_{i-1})^2`` to the cost (``a_{-1}``
the last move applied, 0 after :meth:`FastMPC.reset`; the constant part in the Hessian, the last
move's term per step). Why: on a sampled loop (the inner law at 1 kHz, a 200 Hz amplifier, a Kalman
filter, residual modes: :class:`~flexopt.mpc.sampled.MPCSampled`) the prediction misses the command
within each sample by up to ~0.2-0.4 umax after a change of the move (the lag and the hold make the
loop's fastest poles ring at ~160 Hz, which the continuous prediction does not have), the estimate
reads that as a forcing, and without the weight the moves alternate by ~5 1/s^2 from sample to
sample; the command then overshoots umax by up to 30 %. The measurements are in docs/guide/mpc.md
("On the evaluation plant").

Amplifier lag and hold (``spec.actuator_lag_hz``, ``spec.inner_rate_hz``; off by default): the torque
rows bound the *command* of the inner law sampled at ``inner_rate_hz``, held over each period and
passed through the first-order lag to the (linear design) arm, started from the lag state given to
:meth:`FastMPC.step` (``lag_torque``; without it, the command now: the lag at rest). The command is
affine in the continuous prediction's torque (:class:`~flexopt.mpc.model.LagCorrection`), so the
linearisation's torque and Jacobian are corrected in place, ``c = u + T [u0; u] + t_tau tau0``,
``dc/da = (I + T_1) du/da``, before the QP data are built (the two-call route: linearisation kernel,
then the QP data kernel); the robust option's ``du`` goes through ``I + T_1`` too, and its one-sample
prediction of the error state adds the lag's ``d = x - x_c``. What is bounded is the command, not the
applied torque: the amplifier saturates its input, and a first-order lag of a command within
``+-umax`` stays within it. The reference (IPOPT) form stays lag-free.

BLAS threads: :func:`~flexopt.mpc.closedloop.run_mpc` holds one BLAS thread around its whole loop
(the thread hand-off and the limit's entry each cost more than a step: ``benchmarks/README.md``);
:meth:`FastMPC.step` does not, so a caller running its own loop should hold it the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexopt.errors import InvalidInputError
from flexopt.mpc.design import MPCDesign
from flexopt.mpc.kernels import post_solve_kernel, qp_data_kernel, step_data_kernel
from flexopt.mpc.qp import QP_SOLVERS
from flexopt.mpc.spec import ROBUST_NAMES
from flexopt.status import Status
from flexopt.validate import string

__all__ = ["FastMPC", "ReplayPlan", "StepResult", "SLACK_PENALTY", "SLACK_SCALE", "SLACK_REPORT", "QP_SOLVERS", "slack_quadratic"]

#: exact (L1) penalty on the torque slack ``s`` [cost per N m]: well above the torque multipliers met
#: (~1e1 here), so the slack is zero whenever the hard problem is feasible
SLACK_PENALTY = 1e3
#: the slack cost is ``SLACK_PENALTY (s + s^2 / (2 SLACK_SCALE umax))``: the quadratic term keeps the QP
#: strictly convex and puts the unconstrained minimiser at ``s = -SLACK_SCALE umax`` (a tiny quadratic
#: would put it at ~1e6 umax and ruin the conditioning); it does not change exactness (slope at 0)
SLACK_SCALE = 0.01


def slack_quadratic(umax: float) -> float:
    """Coefficient of ``s^2`` in the slack cost [cost / (N m)^2]."""
    return SLACK_PENALTY / (2.0 * SLACK_SCALE * umax)


#: a slack above this fraction of umax is reported (``info["softened"]``)
SLACK_REPORT = 1e-7


@dataclass(frozen=True)
class StepResult:
    """One MPC step.

    Attributes
    ----------
    accel : float
        The path acceleration applied over the next sample [1/s^2] (after the fallback and the
        projection that keeps ``gamma_dot`` in ``[0, vmax]``).
    plan : ndarray, shape (N,)
        The plan the next step starts from.
    status : Status
        Mapped from the backend's status.
    backend_status : str
        The backend's own words.
    fallback : bool
        True when the shifted previous plan was applied because the solve failed.
    time_s : float
        Wall time of the whole step (linearisation, condensing, updates, solve, bookkeeping) [s].
    solver_time_s : float
        Time inside the QP/NLP solver call [s].
    iterations : int
        Solver iterations.
    predicted_max_torque : float
        ``max |u|`` over the prediction of the returned plan (linearised model) [N m].
    info : dict
        ``torque_slack`` (largest slack used [N m]) and ``softened`` (a slack above
        :data:`SLACK_REPORT` ``* umax``), ``linearise_time_s`` (time in the prediction's linearisation
        [s]; with ``one_call``, the default, the one compiled call that also builds the QP data); with
        ``sqp_iterations > 1`` also ``sqp_converged``; with ``spec.robust = "disturbance"``
        also ``disturbance`` (smallest and largest ``du_j`` [N m], the disturbance's torque the bounds were
        shifted by) and ``predicted_max_torque_with_disturbance`` (``max |u_j + du_j|`` of the plan [N m]).
    """

    accel: float
    plan: np.ndarray
    status: Status
    backend_status: str
    fallback: bool
    time_s: float
    solver_time_s: float
    iterations: int
    predicted_max_torque: float = float("nan")
    info: dict = field(default_factory=dict, repr=False)


def _project(a: float, gamma_dot: float, spec) -> float:
    """Clip ``a`` so that ``gamma_dot`` stays in ``[0, vmax]`` over one sample and ``|a| <= amax``."""
    Ts = spec.sample_time
    lo = max(-spec.amax, -gamma_dot / Ts)
    hi = min(spec.amax, (spec.vmax - gamma_dot) / Ts)
    return float(min(max(a, lo), hi)) if lo <= hi else 0.0


def judge_slack(spec, slack: float, status: Status, backend_status: str, info: dict) -> tuple[Status, str]:
    """Record the torque slack of a solved step in ``info``; a slack beyond the margin makes it ``infeasible``."""
    info.update(torque_slack=slack, softened=slack > SLACK_REPORT * spec.umax)
    if spec.torque_bound + slack > spec.umax * (1.0 + 1e-9):
        return Status.INFEASIBLE, backend_status + " (torque limit relaxed beyond the margin)"
    return status, backend_status


def finish_step(spec, plan, gamma_dot: float, status: Status, backend_status: str, fallback: bool, t_start: float,
                solver_time: float, iterations: int, predicted_max_torque: float, info: dict) -> StepResult:
    """The step's result (both forms): the first move projected so ``gamma_dot`` stays in ``[0, vmax]``."""
    accel = _project(plan[0], gamma_dot, spec)
    plan = plan.copy()
    plan[0] = accel
    return StepResult(accel=accel, plan=plan, status=status, backend_status=backend_status, fallback=fallback,
                      time_s=time.perf_counter() - t_start, solver_time_s=solver_time, iterations=iterations,
                      predicted_max_torque=predicted_max_torque, info=info)


class FastMPC:
    """RTI/SQP form, built once; :meth:`step` re-solves by updating the QP data in place.

    Parameters
    ----------
    design : MPCDesign
    sqp_iterations : int
        QPs per step. 1 (the default): real-time iteration. More: full-step SQP (no line search)
        until the plan moves by at most ``1e-10 amax`` or the cap is reached (``info["sqp_converged"]``
        says which); for checks from given states (converged, it agrees with the reference form).
        A capped, unconverged SQP in closed loop is *not* safer than RTI: it may oscillate between
        steps, and its final linearisation no longer describes the plan it applies.
    qp_solver : str
        A key of :data:`QP_SOLVERS` (default ``design.spec.qp_solver``); its settings come from
        ``spec.osqp`` for ``"osqp"`` and ``spec.daqp`` for ``"daqp"``.
    robust : str, optional
        One of :data:`~flexopt.mpc.spec.ROBUST_NAMES` (default ``design.spec.robust``; the margins and
        the rate bound always come from the spec): the same design run with or without the robust
        option.
    """

    def __init__(self, design: MPCDesign, sqp_iterations: int = 1, qp_solver: str | None = None,
                 robust: str | None = None):
        self.design = design
        self.spec = spec = design.spec
        m = self.model = design.model
        self.sqp_iterations = int(sqp_iterations)
        name = spec.qp_solver if qp_solver is None else qp_solver
        if name not in QP_SOLVERS:
            raise InvalidInputError("qp_solver", f"must be one of {', '.join(QP_SOLVERS)}, got {name!r}")
        N, nf, M = m.N, m.nf, m.M
        w = spec.weights
        self._am, self._um, self._vm = spec.amax, spec.umax, spec.vmax  # variable / row scales
        Ms = M  # torque rows of the first MPC sample (slack s1; the others: s2)
        nv = N + 2
        Gv = m.Gv[1:]
        self._Gv_colsum = Gv.sum(axis=0)
        am = self._am
        Pc = np.zeros((nv, nv))
        Pc[:N, :N] = 2.0 * am**2 * (w.speed * m.dt * Gv.T @ Gv + w.accel * m.Ts * np.eye(N))
        Pc[N, N] = Pc[N + 1, N + 1] = 2.0 * slack_quadratic(self._um) * self._um**2
        self.robust = spec.robust if robust is None else string("robust", robust, ROBUST_NAMES)
        # robust option: a weight on the moves' changes, sum_i Ts w (a_i - a_{i-1})^2 (a_{-1} the last move
        # applied: its term is added per step, in step())
        self._wd = spec.robust_move_weight * m.Ts if self.robust != "none" else 0.0
        if self._wd:
            Dm = np.eye(N)[1:] - np.eye(N)[:-1]  # rows a_{i+1} - a_i
            Pc[:N, :N] += 2.0 * self._wd * am**2 * Dm.T @ Dm
        # cost normalisation, fixed once: the largest diagonal of the constant part
        self._cs = 1.0 / float(np.max(np.diag(Pc)[:N]))
        self._P_const = Pc * self._cs
        self._we = w.error * m.dt
        self._wv = w.speed * m.dt
        # rows: the simple bounds first, one per variable (|a_i| <= 1, s1 >= 0, s2 >= 0: nv rows), then
        # from g = nv: torque upper (nf), torque lower (nf), speed at the samples (N)
        g = self._g = nv
        self._n_con = nv + 2 * nf + N
        A = np.zeros((self._n_con, nv))
        A[:nv, :] = np.eye(nv)
        A[g:g + Ms, N] = -1.0  # u_j / umax - s1 <= ub
        A[g + Ms:g + nf, N + 1] = -1.0
        A[g + nf:g + nf + Ms, N] = 1.0  # u_j / umax + s1 >= -ub
        A[g + nf + Ms:g + 2 * nf, N + 1] = 1.0
        r = self._r = g + 2 * nf
        A[r:r + N, :N] = m.Gk * am / self._vm
        self._A = A
        self._l = np.zeros(self._n_con)
        self._u = np.zeros(self._n_con)
        self._l[:N], self._u[:N] = -1.0, 1.0
        self._l[N:nv], self._u[N:nv] = 0.0, np.inf
        self._l[g:g + nf] = -np.inf
        self._u[g + nf:g + 2 * nf] = np.inf
        self._q = np.zeros(nv)
        self._q[N:] = SLACK_PENALTY * self._um * self._cs
        # rows move by one MPC sample between steps: old row -> new row (-1: leaves the horizon)
        nxt = np.full(self._n_con, -1)
        nxt[1:N] = np.arange(0, N - 1)
        nxt[N:nv] = [N, N + 1]
        nxt[g + M:g + nf] = np.arange(g, g + nf - M)
        nxt[g + nf + M:g + 2 * nf] = np.arange(g + nf, g + 2 * nf - M)
        nxt[r + 1:r + N] = np.arange(r, r + N - 1)
        self._plan = np.zeros(N)
        self._slack = np.zeros(2)
        self._fresh = True
        self._P = np.empty((nv, nv))
        self._linbuf = m.new_linearisation()
        self._t_lin = 0.0
        self._kpar = np.array([am, self._um, self._cs, self._we, self._wv, 0.0, spec.torque_bound / self._um, 0.0,
                               spec.vmax, self._vm, float(g), float(r)])
        #: the linearisation and the QP data in one compiled call (kernels.step_data_kernel; False: the
        #: linearisation kernel and the QP data kernel in two calls, the reference it is tested against)
        self.one_call = m.kernel == "numba" and step_data_kernel is not None and m.lag is None
        self._tau0 = None  # the lag state of the current step (spec.actuator_lag_hz; None: the command now)
        self._uc1 = None  # the continuous torques of the first sample before the lag correction (robust option)
        lb = self._linbuf
        self._step_args = m.fused_constants + (lb.u, lb.du_da, lb.e, lb.de_da, lb.gamma, lb.gamma_dot, lb.xt0,
                                               self._kpar, self._P_const, self._Gv_colsum, self._P, self._q, self._A,
                                               self._l, self._u)
        exo = design.path_spec.exosystem
        P, q, Ad, l, u, _ = self._qp(np.zeros(design.arm.n_x), exo.gamma0, 0.0, exo.omega(exo.gamma0), self._plan)
        settings = spec.osqp if name == "osqp" else spec.daqp
        self._backend = QP_SOLVERS[name](P, q, Ad, l, u, dict(settings), nxt, pattern=self._pattern())
        #: the step's bookkeeping after each solve in one compiled call (False: the numpy lines, the reference)
        self.fused = m.kernel == "numba" and post_solve_kernel is not None
        if self.fused:  # load it now (from Numba's disk cache), not on the first step
            post_solve_kernel(np.zeros(N + 2), am, np.zeros(N), np.zeros(nf), np.zeros((nf, N)), np.zeros(N),
                              np.empty(N))
        self.backend = name
        self.settings = self._backend.settings
        self.n_setups = 1
        #: the robust option's state: the forcing estimate and the error state predicted for the next step
        self._f = np.zeros(m.n)
        self._xt_next = None
        self._a_prev = None  # the last move applied (the first move's change is bounded by robust_rate)
        self._rate = spec.robust_rate
        self._Psi_inv = np.linalg.inv(m.Psi[M])
        self._rm = spec.robust_margin  # [umax]
        # [N m] per torque row: robust_margin, growing linearly to robust_margin + robust_growth at the horizon's end
        self._mvec = spec.umax * (spec.robust_margin + spec.robust_growth * m.t[1:] / m.t[-1])

    def _pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Boolean masks of the QP entries that can be nonzero (:class:`~flexopt.mpc.qp.QPBackend`): the
        Hessian's acceleration block and slack diagonal; in ``A`` the bound rows' identity, the torque rows'
        causal part (point ``j`` depends on the samples up to its own, ``i <= j // M``) and their slack, the
        constant speed rows' nonzeros."""
        m = self.model
        N, nf, M, g, r, nv = m.N, m.nf, m.M, self._g, self._r, self.model.N + 2
        pP = np.zeros((nv, nv), dtype=bool)
        pP[:N, :N] = True
        pP[N, N] = pP[N + 1, N + 1] = True
        pA = np.zeros(self._A.shape, dtype=bool)
        pA[:nv] = np.eye(nv, dtype=bool)
        causal = np.arange(N)[None, :] <= (np.arange(nf) // M)[:, None]
        for top in (g, g + nf):
            pA[top:top + nf, :N] = causal
            pA[top:top + M, N] = True
            pA[top + M:top + nf, N + 1] = True
        pA[r:] = self._A[r:] != 0.0
        return pP, pA

    def reset(self, plan=None) -> None:
        """Start again: the next step linearises around ``plan`` (not shifted; default zeros)."""
        self._plan = np.zeros(self.model.N) if plan is None else np.asarray(plan, float).copy()
        self._backend.drop_warm_start()
        self._slack = np.zeros(2)
        self._fresh = True
        self._f = np.zeros(self.model.n)
        self._xt_next = None
        self._a_prev = None

    @property
    def plan(self) -> np.ndarray:
        return self._plan.copy()

    # ------------------------------------------------------------------ QP data
    def _qp(self, x, gamma, gamma_dot, omega, a_bar):
        """The scaled QP data ``(P, q, A, l, u, finite)`` linearised around ``a_bar`` (buffers reused)."""
        m = self.model
        t0 = time.perf_counter()
        # the lag correction needs the two-call route (it corrects the linearisation before the QP data)
        one = self.one_call and m.kernel == "numba" and m.lag is None
        if one:  # linearised below, with the QP data
            lin = self._linbuf
        elif m.kernel == "numba":
            lin = m.linearise(x, gamma, gamma_dot, omega, a_bar, out=self._linbuf)
        else:
            lin = m.linearise(x, gamma, gamma_dot, omega, a_bar)
        if m.lag is not None:  # the command through the hold and the amplifier lag (module docstring)
            self._lag_correct(lin)
        if not one:
            self._t_lin += time.perf_counter() - t0
        self._lin, self._abar_lin = lin, a_bar  # a_bar is never modified in place (plans are replaced)
        if m.kernel != "numba":
            return self._qp_numpy(lin, gamma_dot, a_bar)
        par = self._kpar
        par[5] = gamma_dot - self.design.speed_target
        par[7] = gamma_dot
        if one:  # a_bar: a contiguous float array (plans are)
            u0, ok = step_data_kernel(np.ascontiguousarray(x, dtype=float), float(gamma), float(gamma_dot),
                                      np.ascontiguousarray(omega, dtype=float), a_bar, *self._step_args)
            self._t_lin += time.perf_counter() - t0  # the QP data included (one call)
            object.__setattr__(lin, "u0", u0)  # the step's own buffer (frozen for everyone else)
            return self._P, self._q, self._A, self._l, self._u, ok
        ok = qp_data_kernel(lin.u, lin.du_da, lin.e, lin.de_da, self._abar_lin, par, self._P_const, self._Gv_colsum,
                            self._P, self._q, self._A, self._l, self._u)
        return self._P, self._q, self._A, self._l, self._u, bool(ok)

    @property
    def lag_aware(self) -> bool:
        """True when the prediction has the amplifier lag and the hold (``spec.actuator_lag_hz``)."""
        return self.model.lag is not None

    def _lag_correct(self, lin) -> None:
        """Turn the linearisation's continuous torque and its Jacobian into the held, lagged law's command, in place."""
        L, M = self.model.lag, self.model.M
        self._uc1 = (float(lin.u0), lin.u[:M].copy(), lin.du_da[:M].copy())
        tau0 = float(lin.u0) if self._tau0 is None else self._tau0
        corr = L.T[:, 0] * lin.u0 + L.T1 @ lin.u + L.t_tau * tau0
        lin.du_da[:] += L.T1 @ lin.du_da
        lin.u[:] += corr

    def _qp_numpy(self, lin, gamma_dot, a_bar):
        """:meth:`_qp` in numpy (the reference for the kernel)."""
        m, spec = self.model, self.spec
        am, um, cs = self._am, self._um, self._cs
        N, nf, g, r = m.N, m.nf, self._g, self._r
        Ju = lin.du_da * (am / um)  # scaled rows
        uc = (lin.u - lin.du_da @ a_bar) / um  # offset of the linearised torque [umax]
        Je = lin.de_da * am
        ec = lin.e - lin.de_da @ a_bar
        P = self._P
        P[:] = self._P_const
        P[:N, :N] += (2.0 * self._we * cs) * (Je.T @ Je)
        q = self._q
        q[:N] = (2.0 * cs) * (self._we * (Je.T @ ec)
                              + self._wv * am * (gamma_dot - self.design.speed_target) * self._Gv_colsum)
        A = self._A
        A[g:g + nf, :N] = Ju
        A[g + nf:g + 2 * nf, :N] = Ju
        ub = spec.torque_bound / um
        l, u = self._l, self._u
        u[g:g + nf] = ub - uc
        l[g + nf:g + 2 * nf] = -ub - uc
        l[r:r + N] = -gamma_dot / self._vm
        u[r:r + N] = (spec.vmax - gamma_dot) / self._vm
        finite = bool(np.all(np.isfinite(P)) and np.all(np.isfinite(q)) and np.all(np.isfinite(A))
                      and not np.any(np.isnan(l)) and not np.any(np.isnan(u)))
        return P, q, A, l, u, finite

    def _fallback_plan(self) -> np.ndarray:
        if self._fresh:
            return self._plan.copy()
        out = np.empty_like(self._plan)
        out[:-1] = self._plan[1:]
        out[-1] = 0.0
        return out

    def _disturbance(self, x, gamma_dot: float, omega) -> np.ndarray:
        """Update the forcing estimate ``f`` (shape (n,)) from the measured state (module docstring) and return it."""
        m = self.model
        if self._xt_next is None:
            return self._f
        xt = m.error_state(x, gamma_dot, omega)
        f = self._f + self.spec.robust_gain * (self._Psi_inv @ (xt - self._xt_next))
        # a non-finite measurement must not stick in the estimate: drop it (the step then reports the
        # non-finite QP data through its torque rows and falls back)
        self._f = f if np.all(np.isfinite(f)) else np.zeros(m.n)
        return f

    def _robust_bounds(self, l, u, du) -> None:
        """Shift the torque rows' bounds by the disturbance's torque ``du`` (shape (nf,), [N m]) and the margin;
        bound the first move's change from the last one applied (``robust_rate``)."""
        g, nf, um = self._g, self.model.nf, self._um
        u[g:g + nf] -= (du + self._mvec) / um
        l[g + nf:g + 2 * nf] += (self._mvec - du) / um
        if self._a_prev is not None:
            l[0] = max(-1.0, (self._a_prev - self._rate) / self._am)
            u[0] = min(1.0, (self._a_prev + self._rate) / self._am)
        else:  # the first step after reset(): the first move's own bounds (they persist in the QP data)
            l[0], u[0] = -1.0, 1.0

    def step(self, x, gamma: float, gamma_dot: float, omega=None, lag_torque: float | None = None) -> StepResult:
        """Solve the MPC at state ``x`` (shape (n,)), path variable ``gamma`` and speed ``gamma_dot``.

        ``omega`` (shape (q,)) defaults to ``exosystem.omega(gamma)``. ``lag_torque``: the amplifier lag's
        state (the applied torque's estimate, e.g. a ``"kalman_lag"`` filter's) with ``spec.actuator_lag_hz``
        (None: the command now, the lag at rest); ignored without it. Never raises on a failed
        solve: the status is reported and the shifted previous plan applied.
        """
        t_start = time.perf_counter()
        if omega is None:
            omega = self.design.path_spec.exosystem.omega(gamma)
        a_bar = shifted = self._fallback_plan()
        shift_rows = not self._fresh
        self._fresh = False
        solver_time = 0.0
        self._t_lin = 0.0
        iters = 0
        status, backend_status, sol = Status.SOLVER_ERROR, "not run", None
        x = np.asarray(x, float)
        am = self._am
        slack = 0.0
        backend = self._backend
        n_it = max(1, self.sqp_iterations)
        done = False
        robust = self.robust != "none"
        lag = self.model.lag
        self._tau0 = None if lag is None or lag_torque is None else float(lag_torque)
        if robust:
            du = du_c = self.model.Uf @ self._disturbance(x, gamma_dot, omega)
            if lag is not None:  # the forcing's torque reaches the command through the hold and the lag as well
                du = du_c + lag.T1 @ du_c
        for it in range(n_it):
            P, q, A, l, u, finite = self._qp(x, gamma, gamma_dot, omega, a_bar)
            if robust:
                self._robust_bounds(l, u, du)
                if self._wd:  # the first move's change from the last applied (from rest after reset(): 0)
                    c = 2.0 * self._cs * self._wd * am
                    P[0, 0] += c * am
                    q[0] -= c * (0.0 if self._a_prev is None else self._a_prev)
                finite = finite and bool(np.all(np.isfinite(du)))
            if not finite:
                status, backend_status = Status.SOLVER_ERROR, "non-finite QP data"
                break
            x0 = np.concatenate([a_bar / am, self._slack]) if backend.needs_x0 else None
            t0 = time.perf_counter()
            xs, status, backend_status, k = backend.solve(P, q, A, l, u, x0, shift_rows and it == 0)
            solver_time += time.perf_counter() - t0
            iters += k
            if self.fused and status.ok and xs is not None:
                # one compiled call for the bookkeeping (same moves to the bit as the numpy lines below)
                a_new = np.empty(xs.shape[0] - 2)
                lin = self._lin
                finite_x, dmax, s1, s2, pred = post_solve_kernel(xs, am, a_bar, lin.u, lin.du_da,
                                                                 self._abar_lin, a_new)
            else:
                finite_x = xs is not None and bool(np.isfinite(xs).all())
            if not status.ok or not finite_x:  # x checked even on success
                if status.ok:
                    status, backend_status = Status.SOLVER_ERROR, backend_status + " (non-finite x)"
                sol = None
                break
            if not self.fused:
                a_new = xs[:-2] * am
                np.minimum(np.maximum(a_new, -am, out=a_new), am, out=a_new)
                dmax = float(np.abs(a_new - a_bar).max())
                s1, s2 = max(float(xs[-2]), 0.0), max(float(xs[-1]), 0.0)
            done = n_it == 1 or dmax <= 1e-10 * am
            a_bar, sol = a_new, xs
            self._slack = np.array([s1, s2])
            slack = max(s1, s2) * self._um
            if done:
                break
        fallback = sol is None or not status.ok
        info = {"torque_slack": 0.0, "softened": False, "linearise_time_s": self._t_lin}
        if n_it > 1:  # full-step SQP (no globalisation): it may stop before converging (or oscillate)
            info["sqp_converged"] = bool(sol is not None and done)
        if robust:  # the disturbance's torque over the horizon [N m]
            info["disturbance"] = (float(du.min()), float(du.max()))
        if fallback:
            plan = shifted  # the shifted previous plan
            if not getattr(self._backend, "resumes_after_failure", False):
                self._backend.drop_warm_start()
            self._slack = np.zeros(2)
            pred = float("nan")
        else:
            plan = a_bar
            if not self.fused:
                lin = self._lin
                pred = float(np.abs(lin.u + lin.du_da @ (plan - self._abar_lin)).max())
            if robust:  # the limit against the prediction corrected by the disturbance, at every point
                lin = self._lin
                peak = float(np.abs(lin.u + lin.du_da @ (plan - self._abar_lin) + du).max())
                info.update(torque_slack=slack, softened=slack > SLACK_REPORT * self._um,
                            predicted_max_torque_with_disturbance=peak)
                if peak > self._um * (1.0 + 1e-9):
                    status, backend_status = (Status.INFEASIBLE, backend_status + " (the prediction with the "
                                              "disturbance estimate breaks the torque limit)")
            else:
                status, backend_status = judge_slack(self.spec, slack, status, backend_status, info)
        res = finish_step(self.spec, plan, gamma_dot, status, backend_status, fallback, t_start, solver_time, iters,
                          pred, info)
        self._plan = res.plan
        if robust:  # the error state predicted one sample ahead for the move applied, with the disturbance
            m = self.model
            xn = m.error_state_after_sample(x, gamma, gamma_dot, omega, res.accel) + m.Psi[m.M] @ self._f
            if lag is not None and self._uc1 is not None:  # + d = x - x_c of the held, lagged law over the sample
                u0, u1, J1 = self._uc1
                uc = u1 + J1 @ (res.plan - self._abar_lin) + du_c[:m.M]
                xn = xn + lag.state_after_sample(u0, uc, u0 if self._tau0 is None else self._tau0)
            self._xt_next = xn if np.all(np.isfinite(xn)) else None
            self._a_prev = res.accel
        return res


class ReplayPlan(FastMPC):
    """A fixed plan of path accelerations applied in place of the MPC's solves: entry ``k`` over the
    ``k``-th MPC sample, the last one held. Run by :func:`~flexopt.mpc.closedloop.run_mpc` like the
    MPC itself, it gives the closed loop of a timing law decided in advance (e.g. the MPC's own
    first plan, to measure its prediction error)."""

    def __init__(self, design: MPCDesign, plan):
        super().__init__(design)
        self._fixed = np.asarray(plan, float)
        self._k = 0

    def reset(self, plan=None) -> None:
        self._k = 0

    def step(self, x, gamma: float, gamma_dot: float, omega=None, lag_torque: float | None = None) -> StepResult:
        a = float(self._fixed[min(self._k, self._fixed.size - 1)])
        self._k += 1
        return StepResult(a, self._fixed, Status.OPTIMAL, "replay", False, 0.0, 0.0, 0)
