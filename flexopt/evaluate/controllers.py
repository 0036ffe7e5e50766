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

__all__ = ["Measurement", "Controller", "OpenLoop", "JointPDTracking", "StateFeedback",
           "DEFAULT_VELOCITY_FILTER_HZ"]

#: The joint PD's rate estimate: the backward difference of the encoder's tracking error through
#: a first-order low-pass at this cutoff [Hz] (a sampled loop with only an encoder has no
#: tachometer).
DEFAULT_VELOCITY_FILTER_HZ = 200.0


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
        The design model's state: the observer's estimate (``"kalman"``) or the true state
        (``"full_state"``); None for laws that ask for no state.
    """

    t: float
    theta: float
    y: float
    x: np.ndarray | None


@runtime_checkable
class Controller(Protocol):
    """The interface :func:`flexopt.evaluate.evaluate` drives."""

    yf: float
    needs_state: bool

    def reset(self, dt: float) -> None: ...

    def feedforward(self, t: float) -> float: ...

    def command(self, m: Measurement) -> float: ...

    def reference(self, t: np.ndarray) -> np.ndarray: ...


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
        self._x_ref = x_ref

    def command(self, m: Measurement) -> float:
        if m.x is None or m.x.shape != self.K.shape:
            raise InvalidInputError("K", f"the gain has {self.K.size} entries, the design state "
                                         f"{None if m.x is None else m.x.size}")
        x = m.x if self._x_ref is None else m.x - self._x_ref(m.t)
        return float(self.K @ x)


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

    def __init__(self, controller, arm, substeps: int = 4):
        spec = controller.spec
        self._law = controller.law()
        self._exo = spec.exosystem
        self._accel = spec.timing.accel
        self._z0 = np.array(self._law.z0, float)
        self.substeps = validate.integer("substeps", substeps, minimum=1)
        p = arm.params
        self._scale = 1.0 if spec.output == "tip" else p.hub_radius + p.link_length
        y_final = float(self._exo.y_d(np.array([self._z0[0] + 1e3]))[0, 0])
        self.yf = self._scale * y_final
        self._gamma: list[float] = []

    def reset(self, dt: float) -> None:
        self._dt = dt
        self._z = self._z0.copy()
        self._gamma = []

    def feedforward(self, t: float) -> float:
        return 0.0

    def _advance(self) -> None:
        h = self._dt / self.substeps
        g, v = self._z
        f = self._accel
        for _ in range(self.substeps):
            a1 = f(v)
            a2 = f(v + 0.5 * h * a1)
            a3 = f(v + 0.5 * h * a2)
            a4 = f(v + h * a3)
            g = g + h * v + h * h / 6.0 * (a1 + a2 + a3)
            v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self._z = np.array([g, v])

    def command(self, m: Measurement) -> float:
        self._gamma.append(float(self._z[0]))
        u = self._law.torque(m.t, m.x, self._z)
        self._advance()
        return u

    @property
    def gamma(self) -> np.ndarray:
        """The path variable at each control sample of the last run."""
        return np.array(self._gamma)

    def reference(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if len(self._gamma) != t.size:
            raise InvalidInputError("t", "the path reference exists at the last run's samples only")
        return self._scale * self._exo.y_d(np.array(self._gamma))[0]
