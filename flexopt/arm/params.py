"""Physical parameters of the one-link flexible arm."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from flexopt.errors import InvalidInputError
from flexopt.validate import number

__all__ = ["ArmParameters", "IST_ARM", "preset", "PRESETS", "EQ17_NUMERATOR", "EQ17_DENOMINATOR", "EQ17_TEXT"]


@dataclass(frozen=True)
class ArmParameters:
    """Parameters of a one-link flexible arm clamped to a rigid hub (SI units).

    The beam is clamped at the hub radius: a beam point at distance ``x`` in
    ``[0, link_length]`` from the clamp sits at radius ``hub_radius + x``.

    Attributes
    ----------
    hub_inertia : float
        Hub moment of inertia I_H about the joint axis [kg m^2], > 0.
    hub_radius : float
        Hub radius r [m], >= 0.
    link_length : float
        Link length L [m], > 0.
    rho_a : float
        Mass per unit length rho*A [kg/m], > 0.
    ei : float
        Flexural rigidity E*I [N m^2], > 0.
    tip_mass : float
        Point payload at the tip [kg], >= 0 (default 0).
    name : str
        Label used in reports.
    """

    hub_inertia: float
    hub_radius: float
    link_length: float
    rho_a: float
    ei: float
    tip_mass: float = 0.0
    name: str = field(default="custom", compare=False)

    def __post_init__(self):
        for name in _NUMERIC_FIELDS:  # hub radius and tip mass may be 0, the others not
            zero_ok = name in ("hub_radius", "tip_mass")
            object.__setattr__(self, name, number(name, getattr(self, name), positive=not zero_ok, nonnegative=zero_ok))

    def replace(self, **changes) -> "ArmParameters":
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def scaled(self, **factors: float) -> "ArmParameters":
        """Return a copy with fields multiplied by factors, e.g. ``scaled(ei=1.05)``."""
        for key in factors:
            if key not in _NUMERIC_FIELDS:
                raise InvalidInputError(key, f"unknown parameter; allowed: {', '.join(_NUMERIC_FIELDS)}")
        return self.replace(**{k: getattr(self, k) * f for k, f in factors.items()},
                            name=f"{self.name} (scaled)")

    def as_dict(self) -> dict[str, float]:
        """Numeric fields, name -> value in SI units."""
        return {k: getattr(self, k) for k in _NUMERIC_FIELDS}


_NUMERIC_FIELDS = ("hub_inertia", "hub_radius", "link_length", "rho_a", "ei", "tip_mass")

#: The IST flexible arm of Pires, Martins & Sa da Costa, with I_H, rho*A and EI fitted so that
#: the torque-to-tip transfer function rounds to the printed eq. (17) (checked in tests/test_arm_model.py).
IST_ARM = ArmParameters(
    hub_inertia=7.605e-4,
    hub_radius=0.075,
    link_length=0.5,
    rho_a=0.09017,
    ei=0.2005,
    tip_mass=0.0,
    name="ist",
)

PRESETS: dict[str, ArmParameters] = {"ist": IST_ARM}

#: The paper's eq. (17) as printed, the IST arm's torque-to-tip transfer function ``y/tau``: numerator
#: and denominator coefficients in ``s``, highest power first (the one copy in flexopt; the tests keep
#: their own as an independent reference)
EQ17_NUMERATOR = (92.5, 0.0, -4.924e6, 0.0, 1.163e10)
EQ17_DENOMINATOR = (1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0)
#: :data:`EQ17_NUMERATOR` over :data:`EQ17_DENOMINATOR` as the paper prints it, for reports
EQ17_TEXT = "y/tau = (92.5 s^4 - 4.924e6 s^2 + 1.163e10) / (s^2 (s^4 + 56780 s^2 + 1.307e8))"


def preset(name: str) -> ArmParameters:
    """Return a named parameter preset (``"ist"``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidInputError("preset", f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}") from None
