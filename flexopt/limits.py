"""Limits on a planned motion, objectives, and the rigid-body time bound (shared by all design families)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexopt.validate import number

__all__ = ["Limits", "OBJECTIVES", "rigid_time_bound", "read_limits", "read_objective", "LIMIT_TOLERANCE"]

#: kinds of objective: energy = int tau^2 dt, peak = ``max |tau|``, time = minimum tf under the limits
OBJECTIVES = ("energy", "peak", "time")

#: a limit counts as met when the verified worst value is within this fraction above it (0.1%)
LIMIT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Limits:
    """Bounds that hold on the whole interval (verified densely after solving).

    Attributes
    ----------
    torque : float or None
        ``|tau(t)| <= torque`` [N m] on ``[0, tf]`` and on any post-tf tail.
    torque_rate : float or None
        ``|d tau/dt| <= torque_rate`` [N m/s].
    tip_deflection : float or None
        ``|eta1(t)| <= tip_deflection`` [m], eta1 from the arm's linear model.
    joint_speed : float or None
        ``|theta_dot(t)| <= joint_speed`` [rad/s], from the arm's linear model.
    """

    torque: float | None = None
    torque_rate: float | None = None
    tip_deflection: float | None = None
    joint_speed: float | None = None

    def __post_init__(self):
        for name, v in self.as_dict().items():
            object.__setattr__(self, name, None if v is None else number(f"limits.{name}", v, positive=True))

    @property
    def any(self) -> bool:
        return any(v is not None for v in self.as_dict().values())

    def as_dict(self) -> dict:
        return {"torque": self.torque, "torque_rate": self.torque_rate,
                "tip_deflection": self.tip_deflection, "joint_speed": self.joint_speed}


def rigid_time_bound(rigid_gain: float, yf: float, torque_limit: float) -> float:
    """Shortest rest-to-rest time of the rigid mode under ``|tau| <= torque_limit``.

    Bang-bang on the double integrator ``y'' = g tau``: ``t_min = 2 sqrt(|yf| / (g tau_max))``
    (1.601 s at the exact case's peak torque, tests/test_inversion_limits.py). No flexible design can be faster.
    """
    g, tau = number("rigid_gain", rigid_gain, positive=True), number("limits.torque", torque_limit, positive=True)
    return 2.0 * math.sqrt(abs(yf) / (g * tau))


def read_limits(table) -> Limits:
    """``[limits]`` table: ``torque``, ``torque_rate``, ``tip_deflection``, ``joint_speed`` (all optional)."""
    if table is None:
        return Limits()
    kw = {k: table.number(k, None, positive=True) for k in ("torque", "torque_rate", "tip_deflection", "joint_speed")}
    table.finish()
    return Limits(**kw)


def read_objective(table) -> str:
    """``[objective]`` table: ``kind`` in :data:`OBJECTIVES` (default ``"energy"``)."""
    if table is None:
        return "energy"
    kind = table.string("kind", "energy", choices=OBJECTIVES)
    table.finish()
    return kind
