"""Timing laws ``gamma(t)`` for speed-assigned path following.

The paper asks only for ``gamma_dot -> v_d``. Two laws are provided; both keep ``gamma`` and
``gamma_dot`` as states of the controller (``z = [gamma, gamma_dot]``):

* :class:`SpeedAssigned`: ``gamma_dot = v_d`` from ``t = 0``. From rest (``x(0) = 0``) the state
  starts off the invariant manifold ``x = Pi omega``: the initial error is ``x(0) - Pi omega(0)`` and
  the torque jumps to ``L(v_d) omega(0)`` at ``t = 0`` (19.5 N m at ``v_d = 1``, tests/test_pathfollow_regulator.py).
* :class:`SmoothTiming`: ``gamma_ddot = -k (gamma_dot - v_d)`` with ``gamma_dot(0) = 0``, a first-order
  speed filter, used with the gain schedule ``L(gamma_dot)``. At ``gamma_dot = 0`` the path does not
  move and ``L(0) omega(0)`` is the torque that holds the start of the path (zero from rest at
  ``y_d(0) = 0``), so the torque starts continuous. Source: the simplest law meeting the paper's
  ``lim gamma_dot = v_d`` (section 4.1), as used for the peaks in tests/test_pathfollow_simulation.py; it is *not* one
  of the optimised timing laws of Aguiar et al. [3-7], which were not reproduced. Note that it
  violates the forward-motion condition ``gamma_dot > c > 0`` at ``t = 0`` only.
"""

from __future__ import annotations

from dataclasses import dataclass

from flexopt.validate import number

__all__ = ["TimingLaw", "SpeedAssigned", "SmoothTiming", "TIMING_LAWS"]


@dataclass(frozen=True)
class TimingLaw:
    """Base of the timing laws: ``gamma_ddot = accel(gamma_dot)``, ``gamma_dot(0) = gamma_dot0``.

    Attributes
    ----------
    speed : float
        Assigned path speed ``v_d > 0``.
    """

    speed: float

    kind = "base"
    scheduled = False  #: whether the law needs ``L(gamma_dot)`` at varying speeds

    def __post_init__(self):
        object.__setattr__(self, "speed", number("speed", self.speed, positive=True))

    @property
    def gamma_dot0(self) -> float:
        raise NotImplementedError

    def accel(self, gamma_dot: float) -> float:
        raise NotImplementedError

    def speed_range(self) -> tuple[float, float]:
        """Interval of speeds ``gamma_dot`` visited."""
        return (min(self.gamma_dot0, self.speed), max(self.gamma_dot0, self.speed))

    def params(self) -> dict:
        return {"law": self.kind, "speed": self.speed}


@dataclass(frozen=True)
class SpeedAssigned(TimingLaw):
    """``gamma_dot = v_d`` for all ``t >= 0`` (the paper's speed assignment taken literally)."""

    kind = "speed_assigned"

    @property
    def gamma_dot0(self) -> float:
        return self.speed

    def accel(self, gamma_dot: float) -> float:
        return 0.0


@dataclass(frozen=True)
class SmoothTiming(TimingLaw):
    """``gamma_ddot = -k (gamma_dot - v_d)``, ``gamma_dot(0) = 0`` (first-order speed filter).

    Attributes
    ----------
    k : float
        Rate of the filter [1/s], > 0; ``gamma_dot(t) = v_d (1 - exp(-k t))``.
    """

    k: float = 10.0
    kind = "smooth"
    scheduled = True

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "k", number("timing.k", self.k, positive=True))

    @property
    def gamma_dot0(self) -> float:
        return 0.0

    def accel(self, gamma_dot: float) -> float:
        return -self.k * (gamma_dot - self.speed)

    def params(self) -> dict:
        return {"law": self.kind, "speed": self.speed, "k": self.k}


TIMING_LAWS = {"speed_assigned": SpeedAssigned, "smooth": SmoothTiming}
