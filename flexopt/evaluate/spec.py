"""What the evaluation plant is: the arm, the actuator and the sensing (frozen, validated specs)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm

__all__ = ["Actuator", "Sensing", "EvaluationPlant", "OBSERVERS", "MODELS", "DEFAULT_PROCESS_NOISE",
           "DEFAULT_SETTLE_BAND_M", "COULOMB_SMOOTHING_RAD_S", "LabSetup", "evaluation_arm"]

OBSERVERS = ("full_state", "kalman", "kalman_lag")
MODELS = ("linear", "nonlinear")

#: Kalman filter process noise: covariance q I on every state of the design model per sample
#: (docs/design-notes.md §7 has the sampled closed loop's spectral radius against q).
DEFAULT_PROCESS_NOISE = 1e-4
#: The band of ``|y - yf|`` a run must stay within to count as settled [m].
DEFAULT_SETTLE_BAND_M = 1e-4
#: Coulomb friction is ``coulomb * tanh(theta_dot / COULOMB_SMOOTHING_RAD_S)``: a smooth
#: regularisation of ``coulomb * sign(theta_dot)``, within 1 % of it above 2.65e-3 rad/s.
COULOMB_SMOOTHING_RAD_S = 1e-3


@dataclass(frozen=True)
class Actuator:
    """The torque amplifier and the hub friction.

    Attributes
    ----------
    torque_limit : float or None
        Saturation of the commanded torque [N m]; None for none.
    bandwidth_hz : float or None
        First-order lag ``tau' = 2 pi f (sat(u) - tau)`` [Hz]; None for an ideal amplifier.
    viscous : float
        Viscous hub friction [N m s/rad], >= 0.
    coulomb : float
        Coulomb hub friction [N m], >= 0 (smoothed, see :data:`COULOMB_SMOOTHING_RAD_S`).
    """

    torque_limit: float | None = None
    bandwidth_hz: float | None = None
    viscous: float = 0.0
    coulomb: float = 0.0

    def __post_init__(self):
        for name in ("torque_limit", "bandwidth_hz"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, validate.number(f"actuator.{name}", v, positive=True))
        for name in ("viscous", "coulomb"):
            object.__setattr__(self, name, validate.number(f"actuator.{name}", getattr(self, name), nonnegative=True))

    def saturate(self, u):
        """The command the amplifier can give: ``clip(u, -limit, limit)``."""
        return u if self.torque_limit is None else np.clip(u, -self.torque_limit, self.torque_limit)

    def friction(self, theta_dot):
        """Hub friction torque (acting on the hub, opposing the motion) [N m]."""
        f = -self.viscous * theta_dot
        if self.coulomb:
            f = f - self.coulomb * np.tanh(theta_dot / COULOMB_SMOOTHING_RAD_S)
        return f

    @property
    def ideal(self) -> bool:
        return self.torque_limit is None and self.bandwidth_hz is None and not self.viscous and not self.coulomb


@dataclass(frozen=True)
class Sensing:
    """What the feedback laws read, and how often.

    Attributes
    ----------
    rate_hz : float
        Control rate: laws and the observer run every ``1/rate_hz`` s, zero-order hold between.
    encoder_counts : int or None
        Hub encoder counts per revolution (quantised hub angle, appended modes included); None
        for an exact angle.
    tip_noise_m : float
        Standard deviation of the white noise on the tip position sensor [m], >= 0.
    seed : int
        Seed of the tip noise.
    observer : {"full_state", "kalman", "kalman_lag"}
        Where state feedback gets the design model's state: the true state (today's assumption,
        for comparison), a steady-state discrete Kalman filter on the design model fed by the
        encoder, the tip sensor and the torque the controller knows is applied (``"kalman"``: its
        command, clipped, as if the amplifier had no lag), or the same filter on the design model
        augmented with the amplifier's first-order lag (``"kalman_lag"``: the state ``[x; tau_a]``,
        the bandwidth the plant's :class:`Actuator`'s, fed with the command held; the laws read its
        design-model part; with an ideal amplifier it is ``"kalman"``), see
        :func:`~flexopt.evaluate.observer.kalman_observer`.
    process_noise : float
        The Kalman filter's process noise ``q`` (covariance ``q I`` per sample), > 0.
    """

    rate_hz: float = 1000.0
    encoder_counts: int | None = None
    tip_noise_m: float = 0.0
    seed: int = 0
    observer: str = "full_state"
    process_noise: float = DEFAULT_PROCESS_NOISE

    def __post_init__(self):
        object.__setattr__(self, "rate_hz", validate.number("sensing.rate_hz", self.rate_hz, positive=True))
        if self.encoder_counts is not None:
            object.__setattr__(self, "encoder_counts",
                               validate.integer("sensing.encoder_counts", self.encoder_counts, minimum=2))
        object.__setattr__(self, "tip_noise_m", validate.number("sensing.tip_noise_m", self.tip_noise_m,
                                                                nonnegative=True))
        object.__setattr__(self, "seed", validate.integer("sensing.seed", self.seed, minimum=0))
        validate.string("sensing.observer", self.observer, OBSERVERS)
        object.__setattr__(self, "process_noise", validate.number("sensing.process_noise", self.process_noise,
                                                                  positive=True))

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def encoder_step(self) -> float | None:
        """One encoder count [rad]."""
        return None if self.encoder_counts is None else 2.0 * np.pi / self.encoder_counts


@dataclass(frozen=True)
class EvaluationPlant:
    """The plant a design is judged on: arm (any size, residual modes allowed), actuator, sensing
    and which model of the arm is integrated."""

    arm: FlexibleArm
    actuator: Actuator = Actuator()
    sensing: Sensing = Sensing()
    model: str = "nonlinear"

    def __post_init__(self):
        validate.instance("evaluate.arm", self.arm, FlexibleArm)
        validate.instance("evaluate.actuator", self.actuator, Actuator)
        validate.instance("evaluate.sensing", self.sensing, Sensing)
        validate.string("evaluate.model", self.model, MODELS)


#: The standard evaluation arm's appended modes and damping (docs/design-notes.md §7).
EVALUATION_RESIDUAL_MODES = 4
EVALUATION_DAMPING_RATIO = 0.01


def evaluation_arm(design: FlexibleArm | None = None, *, residual_modes: int = EVALUATION_RESIDUAL_MODES,
                   damping_ratio=EVALUATION_DAMPING_RATIO) -> FlexibleArm:
    """The standard evaluation arm of a design model: its own dynamics, the next
    ``residual_modes`` modes of the 16-element beam appended (statically corrected), and modal
    damping ``damping_ratio`` on every mode (1 %: structural damping of a metal link; without any,
    a sampled loop with an observer on the design model excites the appended modes, see
    docs/design-notes.md §7)."""
    design = FlexibleArm() if design is None else validate.instance("design", design, FlexibleArm)
    design.require_design_model("design")
    return FlexibleArm(design.params, elements=design.elements, modes=design.modes, damping_ratio=damping_ratio,
                       residual_modes=residual_modes)


@dataclass(frozen=True)
class LabSetup:
    """A plausible laboratory set-up, the studies' default evaluation plant around a design arm:
    the arm with ``residual_modes`` appended modes of a ``residual_elements``-element beam and
    damping ``damping_ratio`` on every mode; an amplifier of ``bandwidth_hz`` with viscous and
    Coulomb hub friction; sensing at ``rate_hz`` with an ``encoder_counts`` encoder, a tip sensor
    of noise ``tip_noise_m`` (seeded) and the ``observer`` for state-feedback laws.

    :meth:`plant` builds the :class:`EvaluationPlant` for a design arm and a torque limit (the
    task's: the same saturation for every controller compared); :meth:`replace` varies one setting
    (a sensitivity row).
    """

    residual_modes: int = 4
    residual_elements: int = 16
    damping_ratio: float = 0.005
    bandwidth_hz: float | None = 200.0
    viscous: float = 2e-5
    coulomb: float = 5e-5
    rate_hz: float = 1000.0
    encoder_counts: int | None = 2 ** 20
    tip_noise_m: float = 1e-5
    seed: int = 0
    observer: str = "kalman"
    process_noise: float = DEFAULT_PROCESS_NOISE

    def __post_init__(self):
        validate.integer("residual_modes", self.residual_modes, minimum=0)
        validate.integer("residual_elements", self.residual_elements, minimum=2)
        validate.number("damping_ratio", self.damping_ratio, nonnegative=True, below=1)

    def plant(self, design: FlexibleArm | None = None, torque_limit: float | None = None,
              model: str = "nonlinear") -> EvaluationPlant:
        """The evaluation plant of ``design`` (default the IST arm) with saturation ``torque_limit``."""
        design = FlexibleArm() if design is None else validate.instance("design", design, FlexibleArm)
        design.require_design_model("design")
        arm = FlexibleArm(design.params, elements=design.elements, modes=design.modes,
                          damping_ratio=self.damping_ratio, residual_modes=self.residual_modes,
                          residual_elements=self.residual_elements)
        return EvaluationPlant(
            arm=arm,
            actuator=Actuator(torque_limit=torque_limit, bandwidth_hz=self.bandwidth_hz, viscous=self.viscous,
                              coulomb=self.coulomb),
            sensing=Sensing(rate_hz=self.rate_hz, encoder_counts=self.encoder_counts, tip_noise_m=self.tip_noise_m,
                            seed=self.seed, observer=self.observer, process_noise=self.process_noise),
            model=model)

    def replace(self, **changes) -> "LabSetup":
        """A copy with ``changes`` (e.g. ``coulomb=0``)."""
        return dataclasses.replace(self, **changes)
