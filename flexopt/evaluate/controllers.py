"""Sampled controllers the evaluation runner drives: what each design becomes on a real loop.

A controller gives a continuous feedforward torque (a planned design reaches the amplifier as the
continuous signal it is, as from a DAC with reconstruction) and, at each control sample, a
feedback command from what it measures; the runner holds that command until the next sample.
Controllers keep per-run state (a velocity estimate, ...): the runner calls :meth:`reset` first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from flexopt import validate
from flexopt.errors import InvalidInputError

__all__ = ["Measurement", "Controller", "CompiledLaw", "compiled_law_of", "ordered_dot", "OpenLoop", "JointPDTracking",
           "StateFeedback", "DEFAULT_VELOCITY_FILTER_HZ"]

#: The joint PD's rate estimate: the backward difference of the encoder's tracking error through
#: a first-order low-pass at this cutoff [Hz] (a sampled loop with only an encoder has no
#: tachometer).
DEFAULT_VELOCITY_FILTER_HZ = 200.0


def ordered_dot(a, x):
    """``sum_j a[j] x[j]`` summed left to right, in scalar arithmetic on any number type (floats,
    CasADi SX): the sampled laws' and the observer's products, so that the runner's per-sample and
    compiled routes round alike and no BLAS kernel (chosen at run time by the CPU, each summing in its
    own order) decides the last bits of a loop that an encoder's quantisation makes sensitive to them.

    Raises ``ValueError`` when ``a`` and ``x`` differ in length (a gain applied to another arm's state;
    :func:`flexopt.evaluate.evaluate` checks a controller's ``state_size`` first, with the field)."""
    if len(a) != len(x):
        raise ValueError(f"a gain of {len(a)} entries applied to a state of {len(x)}")
    acc = a[0] * x[0]
    for j in range(1, len(a)):
        acc = acc + a[j] * x[j]
    return acc


@dataclass(frozen=True)
class Measurement:
    """What a law reads at a control sample.

    Attributes
    ----------
    t : float
        Sample time [s].
    theta : float
        Encoder reading of the hub angle [rad] (quantised; appended modes included).
    y : float
        Tip sensor reading [m] (with its noise).
    x : ndarray or None
        The design model's state: the observer's estimate (``"kalman"``; ``"kalman_lag"``: the
        design-model part of its estimate, without the lag's torque) or the true state
        (``"full_state"``); None for laws that ask for no state.
    lag : float or None
        The amplifier lag's state [N m] (the applied torque before friction): the observer's estimate of
        it (``"kalman_lag"`` with a lagged actuator) or the true one (``"full_state"`` with a lagged
        actuator); None otherwise (``"kalman"``, an ideal actuator, laws that ask for no state).
    """

    t: float
    theta: float
    y: float
    x: np.ndarray | None
    lag: float | None = None


@runtime_checkable
class Controller(Protocol):
    """The interface :func:`flexopt.evaluate.evaluate` drives."""

    yf: float
    needs_state: bool

    def reset(self, dt: float) -> None: ...

    def feedforward(self, t: float) -> float: ...

    def command(self, m: Measurement) -> float: ...

    def reference(self, t: np.ndarray) -> np.ndarray: ...

    # optional: ``state_size`` (int), the length of the design state a state-feedback law reads; the
    # runner refuses an observer model of another size (field ``design_arm``). ``compiled_law(ts)``
    # (-> CompiledLaw) puts the law on the runner's fused route; ``COMPILED_MIRRORS`` names the methods
    # that law reproduces (default ``("command",)``): a subclass overriding one of them keeps the
    # per-sample route.


@dataclass(frozen=True)
class CompiledLaw:
    """A controller's :meth:`~Controller.command` in the form the runner compiles into the plant's
    control interval (its fused route, :func:`flexopt.evaluate.evaluate`): one CasADi call per block
    of samples instead of a Python call per sample.

    At sample ``k`` the law reads its own state ``w_k`` (shape ``(n_w,)``, ``w_0 = w0``), a row
    ``p_k`` of per-sample values it computed in numpy (shape ``(n_p,)``: a reference, a path term),
    the encoder and tip readings and the design state ``x`` (None for a law with ``needs_state``
    False) and gives the held command and ``w_{k+1}``: ``expr(w, p, theta, y, x) -> (u, w_next)`` on
    CasADi SX symbols, the same arithmetic as ``command()`` in the same order.

    Attributes
    ----------
    n_w, n_p : int
    w0 : ndarray, shape (n_w,)
    expr : callable
        ``(w, p, theta, y, x) -> (u, w_next)`` (CasADi SX).
    rows : callable
        ``(k, n, x_k) -> ndarray (n, n_p)``: ``p`` at samples ``k .. k + n - 1``, called in order;
        ``x_k`` the design state at sample ``k`` (the observer's correction, as ``command()`` reads
        it) when ``block`` is set, else None. With ``lag_state`` it is called ``(k, n, x_k, lag_k)``,
        ``lag_k`` as :attr:`Measurement.lag`.
    block : int or None
        Samples per ``rows`` call that need ``x_k`` (an MPC decides every ``block`` samples, ``k`` a
        multiple of it); None: ``rows`` depends on ``k`` alone.
    lag_state : bool
        With ``block``: ``rows`` also reads the lag state of the observer's estimate (default False).
    finish : callable
        ``(w_final) -> None``: leaves the controller as the per-sample route would (its reference,
        its last state).
    """

    n_w: int
    n_p: int
    w0: np.ndarray
    expr: Callable
    rows: Callable
    finish: Callable
    block: int | None = None
    lag_state: bool = False


def compiled_law_of(controller, ts: np.ndarray) -> CompiledLaw | None:
    """``controller.compiled_law(ts)`` when the law it compiles is the one ``command`` runs, else None
    (the per-sample route). That holds when no method the compiled law reproduces
    (``COMPILED_MIRRORS``, default ``("command",)``) is overridden below the class that defines
    ``compiled_law``, nor set on the instance. Call after ``controller.reset(dt)``."""
    cls = type(controller)
    law_owner = next((c for c in cls.__mro__ if "compiled_law" in vars(c)), None)
    if law_owner is None:
        return None
    for name in getattr(controller, "COMPILED_MIRRORS", ("command",)):
        if name in getattr(controller, "__dict__", {}) or next((c for c in cls.__mro__ if name in vars(c)), None) not in law_owner.__mro__:
            return None
    return controller.compiled_law(np.asarray(ts, float))


def _table_rows(table: np.ndarray):
    """``rows`` of a law whose per-sample values are known before the run."""
    return lambda k, n, x: table[k:k + n]


class OpenLoop:
    """A planned torque alone (no feedback).

    Parameters
    ----------
    torque : callable
        ``t -> tau`` [N m] (scalar in, scalar out), 0 after the plan ends.
    yf : float
        Final tip position [m].
    reference : callable, optional
        ``t (array) -> y_ref``; default the final value ``yf`` at all times.
    torque_array : callable, optional
        The same torque vectorised, ``t (array) -> tau (array)`` (faster).
    torque_mean : callable, optional
        ``(a, b) -> mean torque over [a, b]`` (arrays) for a torque with jumps (a zero-order-hold
        program): the runner then gives each integration step its exact mean (the exact impulse
        wherever a jump falls), see :meth:`piecewise_constant`.
    """

    needs_state = False

    def __init__(self, torque: Callable[[float], float], yf: float, reference: Callable | None = None, *,
                 torque_array: Callable | None = None, torque_mean: Callable | None = None):
        if not callable(torque):
            raise InvalidInputError("torque", "must be callable t -> tau")
        self._torque = torque
        self._torque_array = torque_array
        self.yf = validate.number("yf", yf)
        self._reference = reference
        if torque_mean is not None:
            self.feedforward_mean = torque_mean

    @classmethod
    def piecewise_constant(cls, torque, yf: float, reference: Callable | None = None) -> "OpenLoop":
        """An open-loop zero-order-hold program (a :class:`~flexopt.signals.PiecewiseConstantTorque`)."""
        return cls(lambda t: float(torque(t)), yf, reference, torque_array=torque, torque_mean=torque.mean)

    def feedforward_array(self, t: np.ndarray) -> np.ndarray:
        """:meth:`feedforward` at many times."""
        t = np.asarray(t, float)
        if self._torque_array is not None:
            return np.asarray(self._torque_array(t), float).reshape(t.shape)
        return np.array([float(self._torque(v)) for v in t])

    def reset(self, dt: float) -> None:
        pass

    def feedforward(self, t: float) -> float:
        return float(self._torque(t))

    def command(self, m: Measurement) -> float:
        return 0.0

    def compiled_law(self, ts: np.ndarray) -> CompiledLaw:
        """:meth:`command` for the runner's fused route (:class:`CompiledLaw`): no feedback."""
        return CompiledLaw(0, 0, np.zeros(0), lambda w, p, theta, y, x: (0.0, []),
                           _table_rows(np.zeros((ts.size, 0))), lambda w: None)

    def reference(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        return np.full(t.shape, self.yf) if self._reference is None else np.asarray(self._reference(t), float)


class JointPDTracking(OpenLoop):
    """Reference tracking: the planned torque plus the joint PD (22) on the encoder,
    ``kp e + kv de_est`` with ``e = theta_d - theta_meas``.

    ``de_est`` is the backward difference of the error through a first-order low-pass at
    ``velocity_filter_hz`` (exact discrete pole ``exp(-2 pi f dt)``): the derivative of (22)'s
    ``kv (theta_dot_d - theta_dot)`` as a sampled loop with only an encoder gets it. Filtering
    the error rather than the angle keeps an exactly tracked plan exact (``e = 0`` gives no torque).

    Parameters
    ----------
    torque, yf, reference, torque_array
        As :class:`OpenLoop` (the plan's torque, final value and planned tip output).
    joint_reference : callable
        ``t -> (theta_d, theta_dot_d)`` (e.g. :func:`flexopt.inversion.tracking.joint_reference`).
    kp, kv : float
        PD gains [N m/rad], [N m s/rad]; the paper uses 4 and 0.33.
    velocity_filter_hz : float
        Cutoff of the error-rate estimate [Hz].
    """

    def __init__(self, torque, yf, reference, joint_reference: Callable[[float], tuple[float, float]], *,
                 kp: float = 4.0, kv: float = 0.33, velocity_filter_hz: float = DEFAULT_VELOCITY_FILTER_HZ,
                 torque_array: Callable | None = None):
        super().__init__(torque, yf, reference, torque_array=torque_array)
        self.joint_reference = joint_reference
        self.kp = validate.number("kp", kp, nonnegative=True)
        self.kv = validate.number("kv", kv, nonnegative=True)
        self.velocity_filter_hz = validate.number("velocity_filter_hz", velocity_filter_hz, positive=True)

    def reset(self, dt: float) -> None:
        self._dt = dt
        self._alpha = float(np.exp(-2.0 * np.pi * self.velocity_filter_hz * dt))
        self._last = None
        self._rate = 0.0

    def command(self, m: Measurement) -> float:
        e = self.joint_reference(m.t)[0] - m.theta
        if self._last is not None:
            self._rate = self._alpha * self._rate + (1.0 - self._alpha) * (e - self._last) / self._dt
        self._last = e
        return self.kp * e + self.kv * self._rate

    def compiled_law(self, ts: np.ndarray) -> CompiledLaw:
        """:meth:`command` for the runner's fused route (:class:`CompiledLaw`): ``w = [e_{k-1}, rate]``,
        ``p_k = [theta_d(t_k), k > 0]`` (the first sample has no difference), the same operations."""
        import casadi as ca  # deferred: CasADi costs ~0.5 s to import

        table = np.column_stack([[self.joint_reference(float(v))[0] for v in ts], np.arange(ts.size) > 0])
        a, g, dt, kp, kv = self._alpha, 1.0 - self._alpha, self._dt, self.kp, self.kv

        def expr(w, p, theta, y, x):
            e = p[0] - theta
            rate = ca.if_else(p[1], a * w[1] + g * (e - w[0]) / dt, w[1])
            return kp * e + kv * rate, [e, rate]

        def finish(w):
            self._last, self._rate = float(w[0]), float(w[1])

        return CompiledLaw(2, 2, np.zeros(2), expr, _table_rows(table), finish)


class StateFeedback(OpenLoop):
    """``u = u_ff(t) + K (x - x_ref(t))`` on the design model's state (paper's sign, ``u = K x``).

    Parameters
    ----------
    K : array_like, shape (1, n) or (n,)
        Gain on the design model's state (velocities first).
    yf : float
        Final tip position [m].
    torque : callable, optional
        Feedforward ``t -> tau``; default 0.
    x_ref : callable, optional
        ``t -> x_ref`` (shape (n,)); default the origin.
    reference : callable, optional
        Tip reference for the metrics, as :class:`OpenLoop`.
    """

    needs_state = True

    def __init__(self, K, yf: float = 0.0, torque: Callable | None = None, x_ref: Callable | None = None,
                 reference: Callable | None = None):
        super().__init__(torque if torque is not None else (lambda t: 0.0), yf, reference)
        K = validate.array("K", K, (1, 2))
        self.K = K.reshape(-1)
        self._k = self.K.tolist()
        self._x_ref = x_ref

    @property
    def state_size(self) -> int:
        """The length of the design state the gain reads."""
        return self.K.size

    def command(self, m: Measurement) -> float:
        if m.x is None or m.x.shape != self.K.shape:
            raise InvalidInputError("K", f"the gain has {self.K.size} entries, the design state "
                                         f"{None if m.x is None else m.x.size}")
        x = m.x if self._x_ref is None else m.x - self._x_ref(m.t)
        return float(ordered_dot(self._k, x.tolist()))

    def compiled_law(self, ts: np.ndarray) -> CompiledLaw:
        """:meth:`command` for the runner's fused route (:class:`CompiledLaw`): ``p_k = x_ref(t_k)``."""
        n = self.K.size
        table = np.zeros((ts.size, 0)) if self._x_ref is None else \
            np.array([np.asarray(self._x_ref(float(v)), float).reshape(n) for v in ts])

        def expr(w, p, theta, y, x):
            if x.shape[0] != n:
                raise InvalidInputError("K", f"the gain has {n} entries, the design state {x.shape[0]}")
            xs = x if self._x_ref is None else x - p
            return ordered_dot(self._k, [xs[i] for i in range(n)]), []

        return CompiledLaw(0, table.shape[1], np.zeros(0), expr, _table_rows(table), lambda w: None)


class PathFollowingSampled:
    """The internal-model law of path following as a sampled controller:
    ``u_k = K x_k + L(gamma_dot_k) omega(gamma_k)`` on the design model's state (true or observed),
    held until the next sample; the path variable ``[gamma, gamma_dot]`` is the controller's own
    clock, advanced by the timing law ``gamma_ddot = accel(gamma_dot)`` over each period
    (classical RK4 in ``substeps`` steps: the timing laws are smooth).

    Parameters
    ----------
    controller : flexopt.pathfollow.PathController
        The designed law (``K``, ``L`` or its schedule, the exosystem and the timing law).
    arm : FlexibleArm
        The design arm (tip reference: the steered output ``tip_angle`` and ``theta`` are scaled
        by ``r + L`` to the tip position).
    substeps : int
        RK4 steps of the path clock per control period.
    """

    needs_state = True
    #: what :meth:`compiled_law` reproduces (:func:`compiled_law_of`): the law and the clock's advance
    COMPILED_MIRRORS = ("command", "_advance")

    def __init__(self, controller, arm, substeps: int = 4):
        spec = controller.spec
        self._controller = controller
        self._k = np.asarray(controller.K, float)[0].tolist()
        self._exo = spec.exosystem
        self._accel = spec.timing.accel
        self._z0 = np.array(controller.law().z0, float)
        self.substeps = validate.integer("substeps", substeps, minimum=1)
        p = arm.params
        self._scale = 1.0 if spec.output == "tip" else p.hub_radius + p.link_length
        y_final = float(self._exo.y_d(np.array([self._z0[0] + 1e3]))[0, 0])
        self.yf = self._scale * y_final
        self._gamma: list[float] = []

    @property
    def state_size(self) -> int:
        """The length of the design state the gain ``K`` reads."""
        return len(self._k)

    def reset(self, dt: float) -> None:
        self._dt = dt
        self._z = self._z0.copy()
        self._gamma = []

    def feedforward(self, t: float) -> float:
        return 0.0

    def feedforward_array(self, t: np.ndarray) -> np.ndarray:
        """:meth:`feedforward` at many times (none: the law is all feedback)."""
        return np.zeros(np.shape(t))

    def _advanced(self, g, v):
        """``(gamma, gamma_dot)`` one control period on (floats or CasADi SX: the same arithmetic)."""
        h = self._dt / self.substeps
        f = self._accel
        for _ in range(self.substeps):
            a1 = f(v)
            a2 = f(v + 0.5 * h * a1)
            a3 = f(v + 0.5 * h * a2)
            a4 = f(v + h * a3)
            g = g + h * v + h * h / 6.0 * (a1 + a2 + a3)
            v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return g, v

    def _advance(self) -> None:
        self._z = np.array(self._advanced(*self._z))

    def _path_term(self, g: float, v: float) -> float:
        """``L(gamma_dot) omega(gamma)``: the law's torque at ``x = 0``."""
        return float(self._controller.gain_at(v)[0] @ self._exo.omega(g))

    def command(self, m: Measurement) -> float:
        """``u = K x + L(gamma_dot) omega(gamma)`` (:class:`~flexopt.pathfollow.PathController`'s law,
        ``K x`` summed left to right: :func:`ordered_dot`), then the clock's advance."""
        g, v = float(self._z[0]), float(self._z[1])
        self._gamma.append(g)
        u = ordered_dot(self._k, m.x.tolist()) + self._path_term(g, v)
        self._advance()
        return u

    def _clock(self, n: int) -> np.ndarray:
        """The path clock at the next ``n`` samples from the current one, shape (n + 1, 2) (the last
        row after the last sample's advance): :meth:`_advance` ``n`` times, compiled when the timing
        law takes CasADi symbols (its arithmetic, in the same order), else in Python."""
        import casadi as ca  # deferred: CasADi costs ~0.5 s to import

        z = ca.SX.sym("z", 2)
        try:
            adv = ca.Function("advance", [z], [ca.vertcat(*self._advanced(z[0], z[1]))])
        except Exception:  # a timing law in numpy only (np.tanh, math.*): the Python loop
            out = [self._z]
            for _ in range(n):
                self._advance()
                out.append(self._z)
            return np.array(out)
        Z = adv.mapaccum(n)(self._z).full().T if n else np.zeros((0, 2))
        return np.vstack([self._z, Z])

    def compiled_law(self, ts: np.ndarray) -> CompiledLaw:
        """:meth:`command` for the runner's fused route (:class:`CompiledLaw`): the path clock does
        not depend on the state, so ``p_k = L(gamma_dot_k) omega(gamma_k)`` is computed before the
        run, as :meth:`command` computes it, and the law is ``u = K x + p_k``."""
        Z = self._clock(ts.size)
        g = Z[:-1, 0].tolist()
        table = np.array([self._path_term(a, b) for a, b in Z[:-1].tolist()])[:, None]
        n = len(self._k)

        def finish(w):
            self._gamma = g
            self._z = np.array(Z[-1])

        return CompiledLaw(0, 1, np.zeros(0), lambda w, p, theta, y, x: (ordered_dot(self._k, [x[i] for i in range(n)])
                                                                        + p[0], []), _table_rows(table), finish)

    @property
    def gamma(self) -> np.ndarray:
        """The path variable at each control sample of the last run."""
        return np.array(self._gamma)

    def reference(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if len(self._gamma) != t.size:
            raise InvalidInputError("t", "the path reference exists at the last run's samples only")
        return self._scale * self._exo.y_d(np.array(self._gamma))[0]
