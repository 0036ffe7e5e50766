"""What a direct torque design asks for (immutable specs; the method and solver are chosen apart)."""

from __future__ import annotations

from dataclasses import dataclass, field

from flexopt.errors import InvalidInputError
from flexopt.limits import OBJECTIVES, Limits
from flexopt.validate import instance, integer, number, string

__all__ = ["RobustSet", "DirectSpec"]


@dataclass(frozen=True)
class RobustSet:
    """Plant models the design must also bring to rest (multi-model robustness).

    Attributes
    ----------
    models : tuple of (ei_factor, rho_a_factor)
        Off-nominal arms ``base.scaled(ei=..., rho_a=...)``; the nominal model is always included.
    max_residual : float or None
        ``None``: every listed model must end exactly at rest (elastic terminal equalities).
        A number [m]: each listed model's elastic tip vibration after ``tf`` must stay below it
        (box constraints on the modal terminal state, sufficient for the bound: sum over modes of
        ``sqrt(2)`` times the box); this is the "fastest design whose residual stays small" option.
    """

    models: tuple = ((0.95, 1.0), (1.05, 1.0))
    max_residual: float | None = None

    def __post_init__(self):
        ms = []
        for i, m in enumerate(self.models):
            if not isinstance(m, (tuple, list)) or len(m) != 2:
                raise InvalidInputError(f"robust.models[{i}]", f"must be a pair (ei_factor, rho_a_factor), got {m!r}")
            pair = tuple(number(f"robust.models[{i}]", f, positive=True) for f in m)
            if pair != (1.0, 1.0) and pair not in ms:
                ms.append(pair)
        if not ms:
            raise InvalidInputError("robust.models", "needs at least one off-nominal model")
        object.__setattr__(self, "models", tuple(ms))
        if self.max_residual is not None:
            object.__setattr__(self, "max_residual", number("robust.max_residual", self.max_residual, positive=True))

    @classmethod
    def from_factors(cls, ei=(), rho_a=(), max_residual=None) -> "RobustSet":
        """One-at-a-time variations: ``ei`` factors (rho*A nominal) and ``rho_a`` factors (EI nominal)."""
        return cls(tuple((float(e), 1.0) for e in ei) + tuple((1.0, float(r)) for r in rho_a), max_residual)

    def case_names(self) -> dict:
        """Readable names -> ``scaled()`` factors, e.g. ``{"EI-5%": {"ei": 0.95}}``."""
        out = {}
        for e, r in self.models:
            parts, fac = [], {}
            if e != 1.0:
                parts.append(f"EI{(e - 1) * 100:+.3g}%")
                fac["ei"] = e
            if r != 1.0:
                parts.append(f"rhoA{(r - 1) * 100:+.3g}%")
                fac["rho_a"] = r
            out[",".join(parts)] = fac
        return out


@dataclass(frozen=True)
class DirectSpec:
    """A rest-to-rest direct torque design.

    Attributes
    ----------
    yf : float
        Final tip position [m] (start at rest at 0), nonzero.
    samples : int
        Number of piecewise-constant torque intervals on ``[0, tf]`` (>= 4).
    tf : float or None
        Move time [s]; ``None`` when ``objective == "time"`` (minimum time).
    limits : Limits
    objective : {"energy", "peak", "time"}
    robust : RobustSet or None
    time_tol : float
        Minimum time: stop bisection when the bracket width is below ``time_tol * tf`` (relative).
    verify_factor : int
        Dense verification uses this many points per sample interval (>= 10).
    max_refinements : int
        Rounds of adding violated times as constraints before giving up.
    """

    yf: float
    samples: int = 200
    tf: float | None = None
    limits: Limits = field(default_factory=Limits)
    objective: str = "energy"
    robust: RobustSet | None = None
    time_tol: float = 1e-4
    verify_factor: int = 10
    max_refinements: int = 8

    def __post_init__(self):
        object.__setattr__(self, "yf", number("direct.yf", self.yf, nonzero=True))
        object.__setattr__(self, "samples", integer("direct.samples", self.samples, minimum=4, maximum=20000))
        string("objective.kind", self.objective, OBJECTIVES)
        instance("limits", self.limits, Limits)
        if self.objective == "time":
            if self.tf is not None:
                raise InvalidInputError("direct.tf", "is found by the search when objective.kind = 'time'; remove it")
            if self.limits.torque is None:
                raise InvalidInputError("limits.torque", "minimum time needs a torque limit")
        else:
            if self.tf is None:
                raise InvalidInputError("direct.tf", f"is required for objective.kind = {self.objective!r}")
            object.__setattr__(self, "tf", number("direct.tf", self.tf, positive=True))
        if self.robust is not None:
            instance("robust", self.robust, RobustSet)
        object.__setattr__(self, "time_tol", number("direct.time_tol", self.time_tol, minimum=1e-9, maximum=0.1))
        object.__setattr__(self, "verify_factor", integer("direct.verify_factor", self.verify_factor, minimum=10))
