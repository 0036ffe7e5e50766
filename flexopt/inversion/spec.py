"""Specification of an output plan for stable inversion (what, not how)."""

from __future__ import annotations

from dataclasses import dataclass

from flexopt.errors import InvalidInputError
from flexopt.plant import TransferFunctionPlant
from flexopt.validate import instance, integer, number, string

__all__ = ["OutputPlan", "CANCELLATION_FORMS", "INITIAL_CONDITIONS", "BASES", "InversionSpec"]

#: cancellation forms (:mod:`flexopt.inversion.program`): "laplace" = corrected eq. (11) (Form I, infinite
#: polynomial), "finite" = Form II (output held at yf after tf, exact tails), "printed" = eq. (11) as printed.
CANCELLATION_FORMS = ("laplace", "finite", "printed")


#: output bases
BASES = ("polynomial", "spline")

#: initial-condition conventions, see :class:`OutputPlan`
INITIAL_CONDITIONS = ("torque", "rest")


@dataclass(frozen=True)
class OutputPlan:
    """A rest-to-rest output plan ``y_d(t)`` on ``[0, tf]``, polynomial in time.

    Attributes
    ----------
    tf : float
        Final time [s], > 0.
    yf : float
        Final output value (units of the plant output).
    n_initial : int
        ``y^(i)(0) = 0`` for ``i < n_initial`` (default 4, the paper's).
    n_final : int
        ``y(tf) = yf`` and ``y^(i)(tf) = 0`` for ``1 <= i < n_final`` (default 6), >= 1.
    coefficients : int or None
        Number of polynomial coefficients ``p``; ``None`` = the minimum,
        ``n_initial + n_final + (number of cancelled zeros)``.
    cancellation : {"laplace", "finite", "printed"}
        Form of the zero-cancellation conditions (see :data:`CANCELLATION_FORMS`).
    initial_conditions : {"torque", "rest"}
        ``"torque"`` (default, the paper's (20)): the torque starts with
        ``tau^(i)(0) = 0`` for ``i < deg N``. This matches a plant at rest only when
        ``n_initial >= deg D``; otherwise the output from rest differs from the plan by the
        response to the initial-condition terms (tiny for eq. (17), ~5e-7 ``|yf|``; not in general).
        ``"rest"``: the plant starts at rest and the torque's initial values follow from the plan
        (``N T = D Y`` exactly, conditions ``Y(z) = 0``); the output from rest is the plan exactly.
        Needs ``n_initial >=`` the relative degree (else the torque would contain impulses).
    basis : {"polynomial", "spline"}
        ``polynomial``: one polynomial of degree ``p - 1`` (Legendre basis in normalised time);
        ``spline``: a clamped B-spline of degree ``spline_degree`` on ``p - spline_degree`` equal pieces.
    spline_degree : int
        Degree of the spline pieces (default 7), >= relative degree + 1.
    """

    tf: float
    yf: float
    n_initial: int = 4
    n_final: int = 6
    coefficients: int | None = None
    cancellation: str = "laplace"
    initial_conditions: str = "torque"
    basis: str = "polynomial"
    spline_degree: int = 7

    def __post_init__(self):
        object.__setattr__(self, "tf", number("inversion.tf", self.tf, positive=True))
        object.__setattr__(self, "yf", number("inversion.yf", self.yf))
        for name, least in (("n_initial", 0), ("n_final", 1), ("coefficients", 1), ("spline_degree", 1)):
            if getattr(self, name) is not None or name != "coefficients":
                object.__setattr__(self, name, integer(f"inversion.{name}", getattr(self, name), minimum=least))
        string("inversion.cancellation", self.cancellation, CANCELLATION_FORMS)
        string("inversion.basis", self.basis, BASES)
        string("inversion.initial_conditions", self.initial_conditions, INITIAL_CONDITIONS)


@dataclass(frozen=True)
class InversionSpec:
    """A plant and an output plan; ``p`` is resolved and checked against the plant."""

    plant: TransferFunctionPlant
    plan: OutputPlan

    def __post_init__(self):
        instance("plant", self.plant, TransferFunctionPlant)
        r = self.plant.relative_degree
        if self.plan.initial_conditions == "rest" and self.plan.n_initial < r:
            raise InvalidInputError("inversion.n_initial",
                                    f"initial_conditions = 'rest' needs n_initial >= the relative degree {r}, "
                                    f"got {self.plan.n_initial} (a lower order would need an impulsive torque)")
        if self.plan.cancellation == "finite" and self.plan.n_final < r:
            raise InvalidInputError("inversion.n_final",
                                    f"cancellation = 'finite' holds y at yf after tf, which needs n_final >= the relative "
                                    f"degree {r}, got {self.plan.n_final} (a lower order would need an impulsive torque)")
        p = self.plan.coefficients
        if p is not None and p < self.minimum_coefficients:
            raise InvalidInputError(
                "inversion.coefficients",
                f"p = {p} is below the minimum {self.minimum_coefficients} = n_initial ({self.plan.n_initial}) + "
                f"n_final ({self.plan.n_final}) + cancelled zeros ({self.plant.n_cancelled})")

    @property
    def minimum_coefficients(self) -> int:
        return self.plan.n_initial + self.plan.n_final + self.plant.n_cancelled

    @property
    def p(self) -> int:
        return self.plan.coefficients if self.plan.coefficients is not None else self.minimum_coefficients
