"""Time simulation of the flexible arm, linear or nonlinear, open or closed loop.

Layout convention (as python-control's ``TimeResponseData``): time along the last axis.

A simulation that diverges or leaves the model's domain raises
:class:`~flexopt.errors.SimulationDivergedError` (status ``"diverged"``) with the time and the
state where it happened; numpy's floating-point warnings never reach the caller:

* the nonlinear model ends where its mass matrix turns singular (see
  :meth:`FlexibleArm.mass_matrix_margin`): a terminal event stops the integration when the margin
  falls to :data:`DOMAIN_MARGIN`;
* an overflow, a division by zero or an invalid operation while the right-hand side or the
  integrator runs (numpy's floating-point errors are raised, not warned, during the integration);
* the integrator's step size collapsing (the solution blows up or is too stiff for the method);
* a non-finite state.
"""

from __future__ import annotations

import dataclasses
import time
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.interop import time_response
from flexopt.status import Status

__all__ = [
    "simulate",
    "SimulationResult",
    "joint_reference",
    "JointReference",
    "JOINT_REFERENCE_CACHE",
    "output_times",
    "SampledTorque",
    "FeedbackLaw",
    "JointPD",
    "MODELS",
    "DOMAIN_MARGIN",
]

MODELS = ("linear", "nonlinear")

#: the nonlinear simulation stops (diverged) when ``FlexibleArm.mass_matrix_margin`` falls to this:
#: the Schur complement of the mass matrix at 1e-6 of its undeformed value, i.e. the accelerations
#: amplified a million-fold over the undeformed arm's for the same forces. The margin reaches 0 (the
#: mass matrix singular) microseconds later (docs/design-notes.md), so the reported time and state
#: are those of the edge of the domain.
DOMAIN_MARGIN = 1e-6


@dataclass(frozen=True)
class SampledTorque:
    """A torque given by samples.

    Parameters
    ----------
    t, values : array_like, shape (N,)
        Strictly increasing sample times [s] and torques [N m].
    hold : {"linear", "zoh"}
        Linear interpolation between samples, or zero-order hold (value kept until the next
        sample; simulation breaks its steps at the sample times).
    after : float
        Torque after the last sample time (and before the first) [N m]; default 0.
    """

    t: np.ndarray
    values: np.ndarray
    hold: str = "linear"
    after: float = 0.0

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        v = np.asarray(self.values, dtype=float)
        if t.ndim != 1 or t.shape != v.shape or t.size < 2:
            raise InvalidInputError("torque", f"samples need matching 1-D t and values with >= 2 points, "
                                              f"got shapes {t.shape} and {v.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise InvalidInputError("torque", "sample times and values must be finite")
        if np.any(np.diff(t) <= 0):
            raise InvalidInputError("torque", "sample times must be strictly increasing")
        if self.hold not in ("linear", "zoh"):
            raise InvalidInputError("torque.hold", f"must be 'linear' or 'zoh', got {self.hold!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "values", v)

    def __call__(self, t: float) -> float:
        if t < self.t[0] or t > self.t[-1]:
            return self.after
        if self.hold == "linear":
            return float(np.interp(t, self.t, self.values))
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        return float(self.values[min(k, self.t.size - 1)])

    def breakpoints(self) -> np.ndarray:
        """Times where the signal (or its slope) jumps."""
        return self.t if self.hold == "zoh" else self.t[[0, -1]]


@runtime_checkable
class FeedbackLaw(Protocol):
    """A feedback law, optionally with its own states ``z`` (e.g. a path variable).

    ``torque(t, x, z)`` returns the feedback torque [N m]; ``dz(t, x, z)`` the derivative of
    the law's states (shape ``(n_states,)``); ``z0`` their initial value.
    """

    n_states: int
    z0: np.ndarray

    def torque(self, t: float, x: np.ndarray, z: np.ndarray) -> float: ...

    def dz(self, t: float, x: np.ndarray, z: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class _StaticLaw:
    fn: Callable[[float, np.ndarray], float]
    n_states: int = 0
    z0: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def torque(self, t, x, z):
        return self.fn(t, x)

    def dz(self, t, x, z):
        return self.z0


@dataclass(frozen=True)
class JointPD:
    """Joint PD around a planned joint trajectory, the paper's eq. (22).

    ``tau_fb = kp (theta_d - theta) + kv (theta_dot_d - theta_dot)``.

    Parameters
    ----------
    kp, kv : float
        Gains [N m/rad], [N m s/rad]; the paper uses 4 and 0.33.
    reference : callable, optional
        ``t -> (theta_d, theta_dot_d)``; default: hold at zero.
    """

    kp: float
    kv: float
    reference: Callable[[float], tuple[float, float]] | None = None
    n_states: int = 0
    z0: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        for name in ("kp", "kv"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise InvalidInputError(name, f"must be finite and >= 0, got {v!r}")

    def torque(self, t, x, z):
        th_d, thd_d = self.reference(t) if self.reference is not None else (0.0, 0.0)
        return self.kp * (th_d - x[x.size // 2]) + self.kv * (thd_d - x[0])  # theta: the first position

    def dz(self, t, x, z):
        return self.z0


@dataclass(frozen=True)
class SimulationResult:
    """Time response of the arm.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time points [s].
    x : ndarray, shape (n_x, N)
        States, ordered as the arm's ``state_names`` (velocities first).
    tau : ndarray, shape (N,)
        Total torque applied (feedforward + feedback) [N m].
    tip, theta, eta1 : ndarray, shape (N,)
        Tip position ``(r+L) theta + eta1`` [m], joint angle [rad], tip deflection [m].
    z : ndarray, shape (n_z, N)
        States of the feedback law (empty when it has none).
    model : str
        ``"linear"`` or ``"nonlinear"``.
    status : Status
        ``optimal`` when the integrator reached the end.
    nfev : int
        Right-hand-side evaluations.
    wall_time_s : float
        Wall time of the integration.
    backend : str
        The integrator: ``"scipy.solve_ivp[<method>]"``, or ``"casadi.cvodes"`` for the compiled
        route of :mod:`flexopt.simcore`.
    """

    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    tip: np.ndarray
    theta: np.ndarray
    eta1: np.ndarray
    z: np.ndarray
    model: str
    status: Status
    nfev: int
    wall_time_s: float
    arm: FlexibleArm = field(repr=False)
    backend: str = "scipy.solve_ivp[DOP853]"

    @property
    def y(self) -> np.ndarray:
        """The tip position (the main output), shape (N,)."""
        return self.tip

    def columns(self) -> dict[str, np.ndarray]:
        """Named 1-D columns (``t``, states, ``tau``, outputs) for CSV export."""
        cols = {"t": self.t}
        cols.update({name: self.x[i] for i, name in enumerate(self.arm.state_names)})
        cols.update(tau=self.tau, tip=self.tip)
        return cols

    def to_control(self):
        """The run as a python-control ``TimeResponseData`` (time along the last axis).

        Outputs ``tip``, ``theta``, ``eta1``; states ``x`` named by the arm's ``state_names``; input
        ``tau`` (the total torque). ``success`` is whether the integration reached the end.
        """
        return time_response(self.t, {"tip": self.tip, "theta": self.theta, "eta1": self.eta1},
                             states=dict(zip(self.arm.state_names, self.x)), inputs={"tau": self.tau},
                             title=f"flexopt simulation ({self.model} model)", success=self.status == Status.OPTIMAL,
                             message=f"status {self.status}")


def _as_torque(torque) -> Callable[[float], float]:
    if torque is None:
        return lambda t: 0.0
    if isinstance(torque, (int, float)) and not isinstance(torque, bool):
        if not np.isfinite(torque):
            raise InvalidInputError("torque", f"must be finite, got {torque!r}")
        value = float(torque)
        return lambda t: value
    if isinstance(torque, tuple) and len(torque) == 2:
        return SampledTorque(*torque)
    if callable(torque):
        return torque
    raise InvalidInputError("torque", "must be None, a number, a callable t -> tau, "
                                      f"a (t, values) pair or SampledTorque; got {type(torque).__name__}")


def _as_law(feedback) -> FeedbackLaw | None:
    if feedback is None:
        return None
    if isinstance(feedback, FeedbackLaw):
        return feedback
    if callable(feedback):
        return _StaticLaw(feedback)
    raise InvalidInputError("feedback", f"must be a callable (t, x) -> tau or a FeedbackLaw, "
                                        f"got {type(feedback).__name__}")


def output_times(t_eval) -> np.ndarray:
    """The output times of a simulation: a final time ``T`` [s] gives a 1 kHz grid on ``[0, T]``;
    an array must be finite, strictly increasing, 1-D, with at least 2 times.

    Raises
    ------
    InvalidInputError
        Field ``t_eval``.
    """
    if np.ndim(t_eval) == 0:
        T = float(t_eval)
        if not np.isfinite(T) or T <= 0:
            raise InvalidInputError("t_eval", f"final time must be finite and > 0, got {t_eval!r}")
        t_eval = np.linspace(0.0, T, int(round(1000 * T)) + 1)
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or t_eval.size < 2 or np.any(np.diff(t_eval) <= 0) or not np.all(np.isfinite(t_eval)):
        raise InvalidInputError("t_eval", "must be a finite, strictly increasing 1-D array of >= 2 times")
    return t_eval


def simulate(
    arm: FlexibleArm,
    t_eval,
    torque=None,
    feedback=None,
    *,
    model: str = "linear",
    x0=None,
    breakpoints=(),
    method: str = "DOP853",
    rtol: float = 1e-9,
    atol: float = 1e-12,
    max_step: float = np.inf,
) -> SimulationResult:
    """Simulate the arm under a feedforward torque and/or a feedback law.

    Parameters
    ----------
    arm : FlexibleArm
        The plant.
    t_eval : array_like, shape (N,), or float
        Output times (increasing, starting at the initial time); a float ``T`` means
        ``numpy.linspace(0, T, round(1000 T) + 1)`` (1 kHz).
    torque : None, float, callable, (t, values) or SampledTorque
        Feedforward torque [N m] as a function of time.
    feedback : None, callable ``(t, x) -> tau`` or FeedbackLaw
        Feedback torque added to the feedforward.
    model : {"linear", "nonlinear"}
        Plant model: the linear assumed-modes model or the one quadratic in the deformation.
    x0 : array_like, shape (arm.n_x,), optional
        Initial state (velocities first); default rest at the origin.
    breakpoints : sequence of float
        Times where the input is discontinuous; integration restarts there (sample times of a
        zero-order-hold :class:`SampledTorque` are added automatically).
    method, rtol, atol, max_step
        Passed to :func:`scipy.integrate.solve_ivp`.

    Returns
    -------
    SimulationResult

    Raises
    ------
    InvalidInputError
        For an unknown model, a badly shaped ``x0`` (or, on the nonlinear model, one outside its
        domain) or a bad ``t_eval``.
    SimulationDivergedError
        When the simulation diverges or leaves the model's domain (see the module docstring);
        ``t`` and ``state`` (the plant state, then the feedback law's states) say where.
    """
    if not isinstance(arm, FlexibleArm):
        raise InvalidInputError("arm", f"must be a FlexibleArm, got {type(arm).__name__}")
    validate.string("model", model, MODELS)
    t_eval = output_times(t_eval)
    x0 = np.zeros(arm.n_x) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (arm.n_x,) or not np.all(np.isfinite(x0)):
        raise InvalidInputError("x0", f"must be a finite array of shape ({arm.n_x},), got shape {x0.shape}")
    if model == "nonlinear" and not arm.mass_matrix_margin(x0) > DOMAIN_MARGIN:
        raise InvalidInputError("x0", f"deformation (eta1, eta2, ...) = {np.round(x0[arm.n_q + 1:], 6).tolist()} m is outside the "
                                      f"nonlinear model's domain (mass matrix singular, margin "
                                      f"{arm.mass_matrix_margin(x0):.3g}); start from a smaller deformation")

    ff = _as_torque(torque)
    law = _as_law(feedback)
    nz = law.n_states if law is not None else 0
    z0 = np.asarray(law.z0, dtype=float) if nz else np.zeros(0)
    plant = arm.nonlinear_rhs if model == "nonlinear" else arm.linear_rhs
    nx = arm.n_x

    def total_torque(t, x, z):
        u = ff(t)
        if law is not None:
            u = u + law.torque(t, x, z)
        return u

    probe = [float(t_eval[0]), np.concatenate([x0, z0])]  # where the right-hand side was last evaluated

    if nz:
        def rhs(t, s):
            probe[0], probe[1] = t, s
            x, z = s[:nx], s[nx:]
            u = total_torque(t, x, z)
            return np.concatenate([plant(x, u), law.dz(t, x, z)])
    else:
        def rhs(t, s):
            probe[0], probe[1] = t, s
            return plant(s, total_torque(t, s, z0))

    events = None
    if model == "nonlinear":
        def leaves_domain(t, s):
            return arm.mass_matrix_margin(s[:nx]) - DOMAIN_MARGIN

        leaves_domain.terminal = True
        leaves_domain.direction = -1
        events = leaves_domain
    backend = f"scipy.solve_ivp[{method}]"

    bps = [float(b) for b in breakpoints]
    if isinstance(ff, SampledTorque):
        bps.extend(ff.breakpoints().tolist())
    t0, t1 = t_eval[0], t_eval[-1]
    edges = np.unique(np.clip([t0, *bps, t1], t0, t1))

    start = time.perf_counter()
    s = np.concatenate([x0, z0])
    states = np.empty((nx + nz, t_eval.size))
    nfev = 0
    filled = 0
    for a, b in zip(edges[:-1], edges[1:]):
        last = b == t1
        mask = (t_eval >= a) & ((t_eval <= b) if last else (t_eval < b))
        try:
            with np.errstate(over="raise", divide="raise", invalid="raise"):
                sol = solve_ivp(rhs, (a, b), s, method=method, t_eval=np.union1d(t_eval[mask], [b]),
                                rtol=rtol, atol=atol, max_step=max_step, events=events)
        except (FloatingPointError, ZeroDivisionError, OverflowError) as exc:
            raise SimulationDivergedError(f"{model} simulation diverged: floating-point error ({exc}) while "
                                          "evaluating the model", backend=backend, t=probe[0],
                                          state=np.array(probe[1], dtype=float)) from None
        if sol.status == 1:
            te, se = sol.t_events[0][0], sol.y_events[0][0]
            raise SimulationDivergedError(
                f"nonlinear simulation diverged: it left the model's domain, its mass matrix is singular (margin "
                f"{DOMAIN_MARGIN:g} of the undeformed arm's reached at the tip deflection eta1 = {se[arm.n_q + 1]:.4g} m; "
                "the model quadratic in the deformation does not hold there: reduce the speed or the torque, "
                "or use a stiffer arm)", backend=backend, t=te, state=se, backend_status="left_domain")
        if sol.status != 0:
            raise SimulationDivergedError(
                f"{model} simulation diverged: the integrator stopped ({sol.message.rstrip('.')}; the solution "
                "blows up or is too stiff for the method)", backend=backend, t=probe[0],
                state=np.array(probe[1], dtype=float), backend_status=sol.status)
        nfev += sol.nfev
        k = int(mask.sum())
        states[:, filled:filled + k] = sol.y[:, :k]
        filled += k
        s = sol.y[:, -1]
    wall = time.perf_counter() - start
    bad = np.nonzero(~np.all(np.isfinite(states), axis=0))[0]
    if bad.size:
        k = int(bad[0])
        raise SimulationDivergedError(f"{model} simulation diverged: non-finite state", backend=backend,
                                      t=t_eval[max(k - 1, 0)], state=states[:, max(k - 1, 0)], backend_status="nan")

    x, z = states[:nx], states[nx:]
    tau = np.array([total_torque(t, x[:, i], z[:, i]) for i, t in enumerate(t_eval)])
    outputs = arm.C @ x + arm.D @ tau[None, :]  # the feedthrough of appended (residual) modes
    return SimulationResult(t=t_eval, x=x, tau=tau, tip=outputs[0], theta=outputs[1], eta1=outputs[2], z=z,
                            model=model, status=Status.OPTIMAL, nfev=nfev, wall_time_s=wall, arm=arm,
                            backend=backend)


class JointReference:
    """``t -> (theta_d, theta_dot_d)``: the joint reference of :func:`joint_reference`.

    The cubic Hermite spline through the linear model's joint response (``t``, ``theta``,
    ``theta_dot``), held at the last value from ``t[-1]`` on, evaluated in scalar arithmetic in the
    order of scipy's piecewise-polynomial evaluation (power sum, the interval ``[t_i, t_i+1)`` by
    bisection, the last one closed): the same values bit for bit as ``CubicHermiteSpline``, at
    about a twentieth of the cost of the two ``PPoly`` calls per evaluation (it is called at every
    right-hand side of a tracking run). Picklable (it carries the three sample arrays only).

    Parameters
    ----------
    t, theta, theta_dot : array_like, shape (N,)
        The planning simulation's times, joint angle and joint rate.
    """

    def __init__(self, t, theta, theta_dot):
        self._data = tuple(np.asarray(a, dtype=float) for a in (t, theta, theta_dot))
        t, theta, theta_dot = self._data
        spline = CubicHermiteSpline(t, theta, theta_dot)
        self._knots = spline.x.tolist()
        self._c = spline.c.T.tolist()  # per interval: [c3, c2, c1, c0] (highest power first)
        self._dc = spline.derivative().c.T.tolist()
        self._t_end, self._th_end = float(t[-1]), float(theta[-1])
        self._last = len(self._knots) - 2

    def __reduce__(self):
        return (type(self), self._data)

    @property
    def t(self) -> np.ndarray:
        """The sample times [s]."""
        return self._data[0]

    def __call__(self, tt: float) -> tuple[float, float]:
        if tt >= self._t_end:
            return self._th_end, 0.0
        i = min(max(bisect_right(self._knots, tt) - 1, 0), self._last)
        s = tt - self._knots[i]
        a, b = self._c[i], self._dc[i]
        s2 = s * s
        # scipy's sum c_k z_k with z_0 = 1, z_k = z_(k-1) s, from the constant term up
        return (((0.0 + a[3]) + a[2] * s) + a[1] * s2) + a[0] * (s2 * s), ((0.0 + b[2]) + b[1] * s) + b[0] * s2


def joint_reference(plan, arm: FlexibleArm, t: np.ndarray):
    """The planned joint trajectory: the linear model's joint response to the planned torque.

    ``plan`` is any design with a ``torque_function()`` (vectorised, with ``.scalar``) and a
    final time ``tf`` (a stable-inversion plan).

    Returns a :class:`JointReference` ``t -> (theta_d, theta_dot_d)`` (cubic Hermite through the
    simulated samples, held at the last value after ``t[-1]``) and the simulation it came from.

    The reference depends on the plan, the arm's linear model and the grid only: for a plan that is a
    frozen dataclass (a stable-inversion plan) the last :data:`JOINT_REFERENCE_CACHE` results are kept,
    keyed on the plan object, the arm's ``A, B, C, D`` and the grid, and a repeated call returns the
    same objects, their arrays read-only, so studies that evaluate one plan on many plants
    simulate its reference once.
    """
    t_arr = np.asarray(t, dtype=float)
    cacheable = dataclasses.is_dataclass(plan) and plan.__dataclass_params__.frozen
    if cacheable:
        key = (id(plan), *(np.ascontiguousarray(m, dtype=float).tobytes() for m in (arm.A, arm.B, arm.C, arm.D)),
               t_arr.shape, t_arr.tobytes())
        hit = _JOINT_REFERENCES.get(key)
        if hit is not None and hit[0] is plan:  # the plan is held by the entry: its id is not reused
            return hit[1]
    f = plan.torque_function()
    sim = simulate(arm, t, f.scalar, model="linear", breakpoints=[plan.tf], rtol=1e-10, atol=1e-13)
    out = JointReference(sim.t, sim.theta, sim.x[0]), sim
    if cacheable:  # shared by every later hit: its arrays are made read-only
        for obj in out:
            for v in vars(obj).values():
                if isinstance(v, np.ndarray):
                    v.setflags(write=False)
        if len(_JOINT_REFERENCES) >= JOINT_REFERENCE_CACHE:
            _JOINT_REFERENCES.pop(next(iter(_JOINT_REFERENCES)))
        _JOINT_REFERENCES[key] = (plan, out)
    return out


#: how many joint references :func:`joint_reference` keeps (oldest dropped first)
JOINT_REFERENCE_CACHE = 16
_JOINT_REFERENCES: dict = {}
