"""Run a controller on an evaluation plant: the sampled loop, and what it measures.

The plant (any :class:`~flexopt.arm.FlexibleArm`, residual modes allowed, linear or nonlinear),
the actuator (saturation, first-order lag, hub friction) and the feedforward torque act
continuously; the feedback law and the observer run at the control rate and their command is
held between samples. The continuous part is integrated by the classical fourth-order
Runge-Kutta method with a fixed step of at most ``0.1 / omega_max`` (the fastest mode of the
arm's own model, of the actuator lag, or of the hub friction), compiled once per run with CasADi
over a whole control interval: over one step its relative error in a mode of frequency ``omega`` is about
``(omega h)^5 / 120 <= 1e-7``. Appended residual modes (linear, driven by the hub torque alone)
take the exact step with the torque linear between the Runge-Kutta steps' ends. The tests check
both against a tight adaptive integration. A measurement at sample ``k`` is taken before the new command acts (the torque of
the previous command).

The loop runs per sample in Python (``controller.command()``), or, for a controller that gives its
law in compiled form (:class:`~flexopt.evaluate.controllers.CompiledLaw`), with the sensors, the
observer and the interval in one CasADi function over blocks of samples; the two routes do the same
floating-point operations in the same order (:func:`evaluate`'s ``route``).

Metrics are computed on the true tip, never the measured one.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate.controllers import CompiledLaw, Controller, Measurement, compiled_law_of
from flexopt.evaluate.metrics import OUTCOME_METRICS, outcome_metrics
from flexopt.evaluate.observer import kalman_observer
from flexopt.evaluate.spec import COULOMB_SMOOTHING_RAD_S, DEFAULT_SETTLE_BAND_M, EvaluationPlant
from flexopt.simulate import DOMAIN_MARGIN
from flexopt.status import Status

__all__ = ["Evaluation", "evaluate", "COLUMNS", "METRICS", "STEP_ACCURACY", "ROUTES", "FUSED_BLOCK"]

#: ``omega_max h`` of the fixed Runge-Kutta step.
STEP_ACCURACY = 0.1
#: :func:`evaluate`'s routes: the per-sample loop calling ``command()``, the law compiled into the
#: control interval, or the compiled one where the controller offers it.
ROUTES = ("auto", "compiled", "python")
#: Samples per CasADi call of the compiled route for a law whose per-sample values do not depend on
#: the state (a diverging run computes at most this many samples past the one it raises at).
FUSED_BLOCK = 500
#: ``evaluation.csv`` columns.
COLUMNS = ("t", "y", "y_ref", "tau_cmd", "tau", "tip_deflection", "theta_meas", "y_meas")
#: keys of the ``evaluation`` object of ``summary.json``.
METRICS = OUTCOME_METRICS + ("window_s", "duration_s", "rate_hz", "observer", "model", "status")


@dataclass(frozen=True)
class Evaluation:
    """One run of a controller on an evaluation plant, sampled at the control rate.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times [s].
    y, y_ref : ndarray
        True tip position and the design's tip reference [m].
    tau_cmd, tau : ndarray
        Command (feedforward + feedback, before saturation) and the torque the actuator applies
        [N m] at the samples.
    tip_deflection : ndarray
        True tip deflection [m].
    theta_meas, y_meas : ndarray
        What the sensors read (encoder, tip sensor).
    x : ndarray, shape (n_x, N)
        The arm's state at the samples.
    yf : float
        Final value the metrics refer to.
    metrics : dict
        The ``evaluation`` object of ``summary.json`` (:data:`METRICS`), see :func:`evaluate`.
    warnings : tuple of str
    status : Status
        ``optimal`` when the run completed (a reporting controller's own status, see :func:`evaluate`).
    wall_time_s : float
        The sampled loop's wall time [s]: on the compiled route with its law's per-sample tables and
        the build of the fused function (~5 ms); the plant interval's build and the feedforward tables
        excluded.
    """

    t: np.ndarray
    y: np.ndarray
    y_ref: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    tip_deflection: np.ndarray
    theta_meas: np.ndarray
    y_meas: np.ndarray
    x: np.ndarray = field(repr=False)
    yf: float = 0.0
    metrics: dict = field(default_factory=dict)
    warnings: tuple = ()
    status: Status = Status.OPTIMAL
    wall_time_s: float = 0.0

    def columns(self) -> dict[str, np.ndarray]:
        """The ``evaluation.csv`` columns (:data:`COLUMNS`)."""
        return {k: getattr(self, k) for k in COLUMNS}

    def to_control(self):
        """The run as a python-control ``TimeResponseData`` (time along the last axis, the control rate).

        Outputs ``y``, ``y_ref``, ``tip_deflection``, ``theta_meas``, ``y_meas``; states ``x[0]``,
        ``x[1]``, ... (the evaluation arm's state, its residual modes included); inputs ``tau_cmd``
        and ``tau``. ``success``: the run did not diverge; ``message`` gives :attr:`status`.
        """
        # deferred: only to_control() needs the python-control bridge
        from flexopt.interop import time_response

        outs = {k: getattr(self, k) for k in ("y", "y_ref", "tip_deflection", "theta_meas", "y_meas")}
        return time_response(self.t, outs, states={f"x[{i}]": row for i, row in enumerate(self.x)},
                             inputs={"tau_cmd": self.tau_cmd, "tau": self.tau}, title="flexopt evaluation run",
                             success=self.status != Status.DIVERGED, message=f"status {self.status}")


def _foh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact step of ``x' = A x + B u`` over ``h`` with ``u`` linear from ``u0`` to ``u1``:
    ``x(h) = Phi x0 + G0 u0 + G1 (u1 - u0)`` (one matrix exponential)."""
    from scipy.linalg import expm

    n = A.shape[0]
    E = np.zeros((n + 2, n + 2))
    E[:n, :n], E[:n, n] = A * h, B * h
    E[n, n + 1] = 1.0  # u(s) = u0 + s (u1 - u0), s in [0, 1]
    F = expm(E)
    return F[:n, :n], F[:n, n], F[:n, n + 1]


def _interval_step(arm: FlexibleArm, model: str, act, dt: float):
    """CasADi functions over one control interval ``(s, u_fb, ff[3 sub]) -> (s, info)`` and at
    a sample ``(s, u_fb, ff) -> info`` (``info`` = outputs, applied torque, domain margin, state, as
    read before a new command acts), and ``sub``.

    The arm's own coordinates (and the actuator lag's state) take ``sub`` classical Runge-Kutta
    steps with ``omega_max h <= STEP_ACCURACY`` (``omega_max`` of the arm's own model, the lag and
    the hub friction),
    the feedback command held and the feedforward given at every stage time. Appended residual
    modes are linear and driven by the hub torque alone: they take the exact step of each
    Runge-Kutta step with the torque linear between its ends (:func:`_foh`)."""
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    own = arm.design_model()
    lag = act.bandwidth_hz is not None
    w_lag = 2.0 * math.pi * act.bandwidth_hz if lag else 0.0
    # the hub friction's own rate: linearised, -c theta_dot on the hub is the eigenvalue -c (M^-1)_00
    # (the smoothed Coulomb friction's slope at rest is coulomb / COULOMB_SMOOTHING_RAD_S)
    c_hub = act.viscous + act.coulomb / COULOMB_SMOOTHING_RAD_S
    w_fric = c_hub * float(np.linalg.inv(own.M)[0, 0])
    w_max = max(float(np.max(own.natural_frequencies(), initial=0.0)), w_lag, w_fric)
    sub = max(1, int(math.ceil(dt * w_max / STEP_ACCURACY)))
    h = dt / sub
    nx, nq, na = arm.n_x, arm.n_q, 1 + arm.n_e
    arm_idx = np.r_[np.arange(na), nq + np.arange(na)]
    bank = arm.residual_modes > 0
    rhs = own.casadi_rhs(model)
    s = ca.SX.sym("s", nx + (1 if lag else 0))
    u_fb = ca.SX.sym("u_fb")
    ffv = ca.SX.sym("ff", 3 * sub)  # per RK4 step: the feedforward at its start, middle and end
    lim = act.torque_limit

    def torque(state, ff):
        """(hub torque on the arm, the lag's derivative or None)"""
        u = _sat(ff + u_fb, lim)
        thd = state[0]
        fr = -act.viscous * thd
        if act.coulomb:
            fr = fr - act.coulomb * ca.tanh(thd / COULOMB_SMOOTHING_RAD_S)
        if lag:
            ta = state[-1]
            return ta + fr, w_lag * (u - ta)
        return u + fr, None

    def deriv(za, ff):  # za = [arm state (own model's layout), lag state]
        tn, dlag = torque(za, ff)
        d = rhs(za[:own.n_x], tn)
        return d if dlag is None else ca.vertcat(d, dlag)

    za = ca.vertcat(*[s[int(i)] for i in arm_idx], *([s[nx]] if lag else []))
    if bank:
        om, zeta, b, _ = arm.residual_bank
        k = arm.residual_modes
        Ab = np.zeros((2 * k, 2 * k))  # [p; pd]
        Ab[:k, k:] = np.eye(k)
        Ab[k:, :k] = -np.diag(om**2)
        Ab[k:, k:] = -np.diag(2.0 * zeta * om)
        Phi, G0, G1 = (ca.DM(m) for m in _foh(Ab, np.r_[np.zeros(k), b], h))
        zb = ca.vertcat(*[s[nq + na + j] for j in range(k)], *[s[na + j] for j in range(k)])
    # one Runge-Kutta step as a function, called (inlined) sub times: the same operations as
    # writing the steps out, built in a fraction of the time
    z1, f3 = ca.SX.sym("za", za.shape[0]), ca.SX.sym("f", 3)
    f0, fm, f1 = f3[0], f3[1], f3[2]
    t0 = torque(z1, f0)[0]
    k1 = deriv(z1, f0)
    k2 = deriv(z1 + 0.5 * h * k1, fm)
    k3 = deriv(z1 + 0.5 * h * k2, fm)
    k4 = deriv(z1 + h * k3, f1)
    z2 = z1 + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    ins, outs = [z1, u_fb, f3], [z2]
    if bank:
        b1 = ca.SX.sym("zb", zb.shape[0])
        t1 = torque(z2, f1)[0]
        ins.append(b1)
        outs.append(ca.mtimes(Phi, b1) + G0 * t0 + G1 * (t1 - t0))
    rk4 = ca.Function("rk4_step", ins, outs)
    for j in range(sub):
        res = rk4.call([za, u_fb, ffv[3 * j:3 * j + 3], *([zb] if bank else [])])
        za, zb = res[0], (res[1] if bank else None)
    out = [None] * s.shape[0]
    for pos, i in enumerate(arm_idx):
        out[int(i)] = za[pos]
    if lag:
        out[nx] = za[own.n_x]
    if bank:
        k = arm.residual_modes
        for j in range(k):
            out[nq + na + j] = zb[j]
            out[na + j] = zb[k + j]
    s_next = ca.vertcat(*out)

    def info(state, ff):
        """[tip, theta, deflection, applied torque, domain margin, state]: what is read at a sample
        (before a new command acts)."""
        ta = state[nx] if lag else _sat(ff + u_fb, lim)
        tn = torque(state, ff)[0]
        y = ca.mtimes(ca.DM(arm.C), state[:nx]) + ca.DM(arm.D[:, 0]) * tn
        if model == "nonlinear":
            e = state[nq + 1:nq + na]
            s0, H = arm.domain_form
            margin = (s0 + ca.dot(e, ca.mtimes(ca.DM(H), e))) / s0
        else:
            margin = ca.DM(1.0)
        return ca.vertcat(y, ta, margin, state)

    first = ca.Function("first", [s, u_fb, ffv[0]], [info(s, ffv[0])])
    step = ca.Function("interval", [s, u_fb, ffv], [s_next, info(s_next, ffv[3 * sub - 1])])
    return step, first, sub


def _feedforward_tables(controller, ts: np.ndarray, sub: int):
    """The feedforward as the runner needs it: ``FF`` (per control period, per RK4 step: start,
    middle, end), the mean over each period, and the value at each sample.

    A smooth feedforward is sampled at the stage times (fourth order; the period's mean by
    Simpson's rule). A piecewise-constant one (a controller with ``feedforward_mean(a, b)``) gives
    each RK4 step its exact mean, so a jump inside a step still delivers the exact impulse.
    """
    n = ts.size - 1
    dt = ts[1] - ts[0] if n else 0.0
    mean_fn = getattr(controller, "feedforward_mean", None)
    ff_samples = np.array([float(controller.feedforward(float(v))) for v in ts])
    if mean_fn is not None:
        edges = (dt / sub) * np.arange(sub * n + 1)
        m = np.asarray(mean_fn(edges[:-1], edges[1:]), float).reshape(n, sub)
        return np.repeat(m, 3, axis=1), m.mean(axis=1), ff_samples
    grid = (dt / (2 * sub)) * np.arange(2 * sub * n + 1)
    many = getattr(controller, "feedforward_array", None)
    g = many(grid) if many is not None else np.array([float(controller.feedforward(float(v))) for v in grid])
    idx = 2 * sub * np.arange(n)[:, None] + np.array([[2 * j + o for j in range(sub) for o in range(3)]])
    FF = g[idx]
    w = np.zeros(2 * sub + 1)  # composite Simpson over the period's stage grid
    w[0::2], w[1::2] = 2.0, 4.0
    w[0] = w[-1] = 1.0
    w /= w.sum()
    ff_mean = np.array([g[2 * sub * k:2 * sub * (k + 1) + 1] @ w for k in range(n)])
    return FF, ff_mean, ff_samples


def _dm(v):
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    return ca.DM(v)


def _sat(u, lim):
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    return u if lim is None else ca.fmin(ca.fmax(u, -lim), lim)


def _diverged(info: np.ndarray, t: float, nx: int):
    """Raise the divergence of a sample whose ``info`` is not finite or left the domain."""
    if not np.all(np.isfinite(info)):
        raise SimulationDivergedError("evaluation diverged: non-finite state",
                                      backend="flexopt.evaluate[rk4]", t=t, state=None)
    raise SimulationDivergedError(
        "evaluation diverged: the nonlinear model left its domain (mass matrix singular); reduce the "
        "speed or the torque", backend="flexopt.evaluate[rk4]", t=t, state=info[5:5 + nx],
        backend_status="left_domain")


def _check_sample(info: np.ndarray, t: float, nx: int) -> None:
    """Raise (:func:`_diverged`) when the sample's ``info`` is not finite or outside the domain."""
    if not (np.all(np.isfinite(info)) and info[4] > DOMAIN_MARGIN):
        _diverged(info, t, nx)


def _read_sample(info, noise_k, xp, observer, state_idx, enc, nx, lag):
    """What a law reads at a sample, in numpy: ``(theta_m, y_m, xh, x, lag_m)``: the encoder and tip
    readings, the filter's whole estimate (None without a filter), the design state (the estimate's
    design part, or the true state for ``full_state``; None for neither) and the lag state
    (:attr:`Measurement.lag`: the ``kalman_lag`` estimate's, or the true applied torque for
    ``full_state`` with a lagged actuator; else None)."""
    theta_m = info[1] if enc is None else enc * np.round(info[1] / enc)
    y_m = info[0] + noise_k
    xh = x = lag_m = None
    if observer is not None:  # the law reads the design model's part (with a lag state, the rest)
        n_d = observer.n_design
        xh = observer.correct(xp, np.array([theta_m, y_m]))
        x = xh if n_d == xh.size else xh[:n_d]
        if xh.size > n_d:
            lag_m = float(xh[n_d])
    elif state_idx is not None:
        x = info[5:5 + nx][state_idx]
        if lag:
            lag_m = float(info[3])
    return theta_m, y_m, xh, x, lag_m


def _python_loop(controller, step_fn, s, info, observer, state_idx, design, act, enc, noise, ts, FF, ff_mean,
                 ff_samples, nx, lag):
    """The per-sample route: ``controller.command()`` at every sample, one CasADi call per interval
    (the fused route's reference, ``route="python"``). Returns ``(INFO, tau_cmd, theta_meas)``."""
    n_samples = ts.size - 1
    u_fb = 0.0
    INFO = np.empty((5 + nx + (1 if lag else 0), n_samples + 1))
    tau_cmd = np.empty(n_samples + 1)
    theta_meas = np.empty(n_samples + 1)
    xp = np.zeros(observer.Ad.shape[0]) if observer is not None else None
    s = _dm(s)
    for k in range(n_samples + 1):
        t = ts[k]
        _check_sample(info, t, nx)
        INFO[:, k] = info
        theta_m, y_m, xh, xm, lag_m = _read_sample(info, noise[k], xp, observer, state_idx, enc, nx, lag)
        u_fb = float(controller.command(Measurement(t=t, theta=theta_m, y=y_m, x=xm, lag=lag_m)))
        tau_cmd[k], theta_meas[k] = ff_samples[k] + u_fb, theta_m
        if k == n_samples:
            break
        if observer is not None:  # the torque the controller knows it applies: the period's mean command, clipped
            # ("kalman_lag": the command its lag model is fed with)
            u_mean = ff_mean[k] + u_fb
            xp = observer.predict(xh, float(act.saturate(u_mean)))
        s, info = step_fn(s, u_fb, FF[k])
        info = info.full().ravel()
    return INFO, tau_cmd, theta_meas


def _round_half_even(v):
    """``numpy.round`` (half to even) on CasADi SX: ``r = floor(v)``, ``d = v - r`` is exact (the
    fraction of ``v``, or ``ceil(|v|) - |v|`` for ``v < 0``, by Sterbenz's lemma when ``|v| >= 1/2``;
    below, ``1 - |v|`` rounds to 1/2 only at ``v = -(1/2 - 2^-54)``, which both give as zero), and
    ``d = 1/2`` goes to the even neighbour."""
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    r = ca.floor(v)
    d = v - r
    return r + ca.if_else(d > 0.5, 1.0, ca.if_else(d < 0.5, 0.0, ca.fabs(ca.fmod(r, 2.0))))


def _fused_step(law: CompiledLaw, step_fn, observer, state_idx, act, enc, n_s: int, n_info: int, n_xp: int):
    """CasADi functions of the compiled route: one sample and its control interval
    ``(acc, p, noise, ff_mean, ff[3 sub]) -> (acc_next, [theta_meas, u])`` with ``acc = [s, xp, w, info]``
    (plant state, the observer's prediction, the law's state, what is read at the sample), the
    operations of :func:`_python_loop` in its order; and the last sample ``(acc, p, noise) ->
    ([theta_meas, u], w_next)``."""
    import casadi as ca  # deferred: CasADi costs ~0.5 s to import

    acc = ca.SX.sym("acc", n_s + n_xp + law.n_w + n_info)
    s, xp = acc[:n_s], acc[n_s:n_s + n_xp]
    w, info = acc[n_s + n_xp:n_s + n_xp + law.n_w], acc[n_s + n_xp + law.n_w:]
    p, nz, ffm = ca.SX.sym("p", law.n_p), ca.SX.sym("noise"), ca.SX.sym("ff_mean")
    ff = ca.SX.sym("ff", step_fn.size1_in(2))
    theta = info[1] if enc is None else enc * _round_half_even(info[1] / enc)
    y = info[0] + nz
    x = xh = None
    if observer is not None:  # the law reads the design model's part (with a lag state, the rest)
        xh = observer.correct_terms([xp[i] for i in range(n_xp)], [theta, y])
        x = ca.vertcat(*xh[:observer.n_design])
    elif state_idx is not None:
        x = ca.vertcat(*[info[5 + int(i)] for i in state_idx])
    u, w_next = law.expr(w, p, theta, y, x)
    u = ca.SX(u)
    w_next = ca.vertcat(*w_next) if len(w_next) else ca.SX(0, 1)
    xp_next = ca.SX(0, 1)
    if observer is not None:  # the torque the controller knows it applies: the period's mean command, clipped
        # ("kalman_lag": the command its lag model is fed with)
        xp_next = ca.vertcat(*observer.predict_terms(xh, _sat(ffm + u, act.torque_limit)))
    s_next, info_next = step_fn(s, u, ff)
    out = ca.vertcat(theta, u)
    step = ca.Function("closed_loop", [acc, p, nz, ffm, ff], [ca.vertcat(s_next, xp_next, w_next, info_next), out])
    last = ca.Function("last_sample", [acc, p, nz], [out, w_next])
    return step, last


def _compiled_loop(law: CompiledLaw, controller, step_fn, s, info, observer, state_idx, design, act, enc, noise, ts,
                   FF, ff_mean, ff_samples, nx, lag):
    """The compiled route: the law, the observer and the control interval in one CasADi function,
    ``mapaccum``-ed over blocks of samples (``law.block``, else :data:`FUSED_BLOCK`); finiteness and
    the domain are checked on each block after the fact, raising at the first bad sample as
    :func:`_python_loop` does. Returns ``(INFO, tau_cmd, theta_meas)``."""
    n_samples = ts.size - 1
    n_xp = observer.Ad.shape[0] if observer is not None else 0
    step, last = _fused_step(law, step_fn, observer, state_idx, act, enc, s.size, info.size, n_xp)
    i_xp, i_info = s.size, s.size + n_xp + law.n_w
    acc = np.concatenate([s, np.zeros(n_xp), np.asarray(law.w0, float), info])
    INFO = np.empty((info.size, n_samples + 1))
    INFO[:, 0] = info
    OUT = np.empty((2, n_samples + 1))
    block = law.block or FUSED_BLOCK
    maps: dict = {}
    k = 0
    while True:
        info = acc[i_info:]
        _check_sample(info, ts[k], nx)
        n = min(block, n_samples - k)
        xm = lag_m = None
        if law.block is not None:  # the design state at sample k as command() reads it
            xm, lag_m = _read_sample(info, noise[k], acc[i_xp:i_xp + n_xp], observer, state_idx, enc, nx, lag)[3:]
        rows = law.rows(k, max(n, 1), xm, lag_m) if law.lag_state else law.rows(k, max(n, 1), xm)
        P = np.asarray(rows, float).reshape(max(n, 1), law.n_p)
        if n == 0:
            break
        fn = maps.get(n)
        if fn is None:
            fn = maps[n] = step.mapaccum(n)
        A, O = fn(acc, P.T, noise[None, k:k + n], ff_mean[None, k:k + n], FF[k:k + n].T)
        A, O = A.full(), O.full()
        blk = A[i_info:]
        bad = ~(np.all(np.isfinite(blk), axis=0) & (blk[4] > DOMAIN_MARGIN))
        if bad.any():
            j = int(np.argmax(bad))
            _diverged(blk[:, j], ts[k + 1 + j], nx)
        INFO[:, k + 1:k + n + 1], OUT[:, k:k + n] = blk, O
        acc = A[:, -1]
        k += n
    o, w = last(acc, P[0], noise[k])
    OUT[:, k] = np.asarray(o).ravel()
    law.finish(np.asarray(w).ravel())
    return INFO, ff_samples + OUT[1], OUT[0]


def evaluate(controller: Controller, plant: EvaluationPlant, duration: float, *, design_arm: FlexibleArm | None = None,
             x0=None, window_s: float | None = None,
             settle_band_m: float = DEFAULT_SETTLE_BAND_M, route: str = "auto") -> Evaluation:
    """Run ``controller`` on ``plant`` for ``duration`` seconds from rest (or ``x0``).

    Parameters
    ----------
    controller : Controller
        E.g. :class:`~flexopt.evaluate.controllers.JointPDTracking` of a plan.
    plant : EvaluationPlant
    duration : float
        Simulated time [s].
    design_arm : FlexibleArm, optional
        The model the observer runs on. Default ``plant.arm.design_model()``: the evaluation arm
        without its appended modes but with its damping, which a designer rarely knows; pass the
        arm the design was made on (``run_design`` and the problem files do).
    x0 : array_like, optional
        Initial state of the evaluation arm (the observer is not told).
    window_s : float, optional
        The last window the final offset and the residual vibration are measured over [s]
        (default 1 s, or the whole run when shorter).
    settle_band_m : float
        ``settle_time_s`` is the first sample after the last one with ``|y - yf| > band``.
    route : {"auto", "compiled", "python"}
        ``"python"``: at every sample the runner reads the sensors, runs the observer and calls
        ``controller.command()`` in Python, then one CasADi call integrates the control interval.
        ``"compiled"``: a controller with a compiled law
        (:class:`~flexopt.evaluate.controllers.CompiledLaw`: the joint PD, state feedback, path
        following, the MPC's inner law between its decisions, open loop) runs with the quantisation,
        the noise, the observer and the interval in one CasADi function over blocks of samples: the
        same operations in the same order, so the same results bit for bit, ~3x faster per sample
        (benchmarks/bench_evaluate.py). ``"auto"`` (default): compiled where the controller offers it.

    Returns
    -------
    Evaluation
        ``metrics``: ``final_offset_m`` (mean of ``y - yf`` over the last window),
        ``residual_vibration_m`` (max ``|y - mean|`` there: the oscillation without the offset),
        ``settle_time_s`` (None when the run ends outside the band), ``peak_torque`` (applied),
        ``peak_command`` (before saturation), ``saturated_time_s`` (time the held command spends
        above the limit), ``max_deflection_m``, ``deflection_ratio`` (over the link length; a warning
        above 5 %), ``max_tracking_error_m`` (max ``|y - y_ref|``) and the run's settings. A
        controller with a ``report()`` method (:class:`~flexopt.mpc.sampled.MPCSampled`) adds its
        figures to the metrics, and its ``"status"`` (e.g. the worst MPC step's) is the run's;
        otherwise the status is ``optimal`` when the run completed.

    Raises
    ------
    InvalidInputError
        Bad durations or windows; a ``full_state`` observer on an arm whose coordinates are not
        the design model's; ``route="compiled"`` for a controller without a compiled law.
    SimulationDivergedError
        When the state stops being finite or leaves the nonlinear model's domain.
    """
    validate.instance("evaluate", plant, EvaluationPlant)
    if not isinstance(controller, Controller):
        raise InvalidInputError("controller", f"must implement flexopt.evaluate.Controller, got {type(controller).__name__}")
    duration = validate.number("evaluate.duration", duration, positive=True)
    window_s = min(1.0, duration) if window_s is None else \
        validate.number("evaluate.window_s", window_s, positive=True, maximum=duration)
    settle_band_m = validate.number("evaluate.settle_band_m", settle_band_m, positive=True)
    route = validate.string("evaluate.route", route, ROUTES)
    arm, act, sen = plant.arm, plant.actuator, plant.sensing
    design = arm.design_model() if design_arm is None else validate.instance("design_arm", design_arm, FlexibleArm)
    dt = sen.dt
    n_samples = int(round(duration / dt))
    if n_samples < 1 or abs(n_samples * dt - duration) > 1e-9 * duration:
        raise InvalidInputError("evaluate.duration", f"must be a whole number of control periods (1/{sen.rate_hz:g} s), "
                                                     f"got {duration!r}")
    nx = arm.n_x
    x = np.zeros(nx) if x0 is None else validate.array("x0", x0, 1).copy()
    if x.shape != (nx,):
        raise InvalidInputError("x0", f"must have shape ({nx},) (the evaluation arm's state), got {x.shape}")

    # where the design model's state sits in the evaluation arm's (full_state observer)
    state_idx = None
    observer = None
    if controller.needs_state:
        n_law = getattr(controller, "state_size", None)
        if n_law is not None and n_law != design.n_x:
            raise InvalidInputError("design_arm", f"the controller's gain reads a state of {n_law} entries, the "
                                    f"observer's model (design_arm) has {design.n_x}: pass the arm the controller "
                                    "was designed on as design_arm")
        if sen.observer in ("kalman", "kalman_lag"):
            observer = kalman_observer(design, sen, act)
        else:
            own = arm.design_model()
            if own.n_x != design.n_x:
                raise InvalidInputError("evaluate.sensing.observer", f"'full_state' reads the design model's "
                                        f"{design.n_x} states, but the evaluation arm has {own.n_x} of its own: use "
                                        "'kalman' or 'kalman_lag' (an observer on the design model)")
            na, nq = 1 + arm.n_e, arm.n_q
            state_idx = np.r_[np.arange(na), nq + np.arange(na)]

    lag = act.bandwidth_hz is not None
    step_fn, first_fn, sub = _interval_step(arm, plant.model, act, dt)
    enc = sen.encoder_step
    noise = sen.tip_noise_m * np.random.default_rng(sen.seed).standard_normal(n_samples + 1) if sen.tip_noise_m \
        else np.zeros(n_samples + 1)
    # the feedforward at every Runge-Kutta stage (it depends on t only): _feedforward_tables
    ts = dt * np.arange(n_samples + 1)
    FF, ff_mean, ff_samples = _feedforward_tables(controller, ts, sub)

    controller.reset(dt)
    start = time.perf_counter()
    law = None if route == "python" else compiled_law_of(controller, ts)
    if law is None and route == "compiled":
        raise InvalidInputError("evaluate.route", f"'compiled' needs a controller with a compiled law "
                                                  f"(compiled_law()), a {type(controller).__name__} has none: use "
                                                  "'auto' or 'python'")
    s = np.concatenate([x, [0.0]]) if lag else x
    info = np.asarray(first_fn(s, 0.0, ff_samples[0])).ravel()
    loop = _python_loop if law is None else functools.partial(_compiled_loop, law)
    INFO, tau_cmd, theta_meas = loop(controller, step_fn, s, info, observer, state_idx, design, act, enc, noise, ts,
                                     FF, ff_mean, ff_samples, nx, lag)
    wall = time.perf_counter() - start
    # the applied torque at each sample once the new command acts (ideal actuator: the clipped command)
    tau = INFO[3].copy() if lag else act.saturate(tau_cmd)
    out = {"y": INFO[0], "theta_meas": theta_meas, "y_meas": INFO[0] + noise, "tau_cmd": tau_cmd, "tau": tau,
           "tip_deflection": INFO[2]}
    X = INFO[5:5 + nx]

    y_ref = controller.reference(ts)
    yf = controller.yf
    metrics, warnings = outcome_metrics(ts, out["y"], yf, tau=out["tau"], tau_cmd=out["tau_cmd"],
                                        tip_deflection=out["tip_deflection"], link_length=arm.params.link_length,
                                        window_s=window_s, settle_band_m=settle_band_m,
                                        torque_limit=act.torque_limit, y_ref=y_ref)
    # a controller with its own outcome (an MPC's step statuses, its path end) reports it
    report = dict(controller.report()) if callable(getattr(controller, "report", None)) else {}
    status = Status(report.pop("status", Status.OPTIMAL))
    metrics.update(window_s=window_s, duration_s=duration, rate_hz=sen.rate_hz,
                   observer=sen.observer if controller.needs_state else None, model=plant.model,
                   status=status.value, **report)
    return Evaluation(t=ts, y_ref=y_ref, x=X, yf=yf, metrics=metrics, warnings=tuple(warnings),
                      status=status, wall_time_s=wall, **out)
