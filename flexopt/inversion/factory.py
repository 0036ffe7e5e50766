"""The inversion program for a plan's basis (kept apart from the spec, which the programs import)."""

from __future__ import annotations

from flexopt.inversion.program import InversionProgram
from flexopt.inversion.spec import InversionSpec
from flexopt.inversion.spline import SplineProgram

__all__ = ["make_program"]


def make_program(spec: InversionSpec) -> InversionProgram | SplineProgram:
    """The program for the plan's basis: polynomial (:class:`InversionProgram`) or spline (:class:`SplineProgram`)."""
    return SplineProgram(spec) if spec.plan.basis == "spline" else InversionProgram(spec)
