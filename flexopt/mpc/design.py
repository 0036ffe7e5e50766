"""Design of the MPC layer: the inner law of path following plus the prediction model on ``[0, vmax]``."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.mpc.model import PredictionModel
from flexopt.mpc.spec import MPCSpec
from flexopt.pathfollow.schedule import GainSchedule, RationalSchedule, ScheduledGain
from flexopt.pathfollow.simulation import PathController, PathSpec, design_path_controller

__all__ = ["MPCDesign", "design_mpc", "robust_target"]


@dataclass(frozen=True)
class MPCDesign:
    """Everything the MPC forms share.

    Attributes
    ----------
    path_spec : PathSpec
        The path-following spec; its timing law is the *baseline* (not used by the MPC), its
        ``speed`` is the requested ``v_d``.
    spec : MPCSpec
    arm : FlexibleArm
        The design model.
    baseline : PathController
        Path-following controller of ``path_spec`` (gives ``K``, the plant output and singular speeds).
    schedule : GainSchedule
        ``Pi, Gamma`` fitted on ``[0, vmax]`` (Chebyshev; gives the inner law's ``L``). The prediction
        model uses the exact rational form of the same functions (``model.rational``).
    gain : ScheduledGain
        ``v -> L(v)`` on ``[0, vmax]``.
    model : PredictionModel
    first_singular_speed : float
    mode_period : float
        Period of the slowest flexible mode [s].
    """

    path_spec: PathSpec
    spec: MPCSpec
    arm: FlexibleArm
    baseline: PathController
    schedule: GainSchedule
    gain: ScheduledGain
    model: PredictionModel
    first_singular_speed: float
    mode_period: float

    @property
    def speed(self) -> float:
        """The path's requested speed ``v_d`` (its smooth law's)."""
        return self.path_spec.speed

    @property
    def speed_target(self) -> float:
        """The speed the MPC's cost pulls ``gamma_dot`` towards: ``spec.speed_target``, or ``v_d``
        (:attr:`speed`) when that is None."""
        return self.path_spec.speed if self.spec.speed_target is None else self.spec.speed_target

    @property
    def K(self) -> np.ndarray:
        return self.baseline.K

    @property
    def robust_speed_target(self) -> float | None:
        """The speed target of the robust option's runs: :func:`robust_target` of this design's."""
        return robust_target(self.speed_target, self.speed)

    def with_speed_target(self, speed_target: float | None) -> "MPCDesign":
        """The same design with another speed target (``spec.speed_target``; None: ``v_d``).

        The target enters only the MPC's cost, not the prediction model or the gain schedule, so
        nothing is rebuilt (the model keeps the spec it was built with, which differs in that field only).

        Raises
        ------
        InvalidInputError
            ``speed_target`` not finite or outside ``(0, vmax]`` (field ``speed_target``).
        """
        return dataclasses.replace(self, spec=dataclasses.replace(self.spec, speed_target=speed_target))


def robust_target(speed_target: float, v_d: float) -> float | None:
    """The speed target of the robust option for a nominal target ``speed_target`` and the path's ``v_d``:
    ``min(speed_target, v_d)``, as None (the spec's default, ``v_d``) when that is ``v_d``.

    The robust option's defaults (:data:`~flexopt.mpc.spec.ROBUST_MARGIN` and the others) are measured
    at the path's ``v_d``; above it they do not hold the command on the sampled evaluation plant (on the
    showcase's +-10 % draws, 1 % damping, noise-free: 0.98 umax at most at target 2.0, 1.014 umax on 2 of
    64 draws at 2.1 and 1.017 at 2.2, for 0.8 % earlier path ends; docs/guide/mpc.md). The problem
    files' ``compare_robust`` and the Monte Carlo both use this rule.
    """
    return None if speed_target >= v_d else float(speed_target)


def design_mpc(path_spec: PathSpec, spec: MPCSpec, arm: FlexibleArm) -> MPCDesign:
    """Check the MPC limits against the path and build the prediction model (once).

    Raises
    ------
    InvalidInputError
        ``vmax`` at or beyond ``(1 - singular_margin)`` times the first singular speed, or below
        ``v_d`` (field ``vmax``); a horizon shorter than one period of the slowest flexible mode
        (``horizon``); anything :func:`~flexopt.pathfollow.design_path_controller` refuses.
    """
    base = design_path_controller(path_spec, arm)
    sing = sorted(s.speed for s in base.singular_speeds if s.speed > 0)
    v1 = sing[0] if sing else math.inf
    limit = (1.0 - spec.singular_margin) * v1
    if spec.vmax > limit:
        raise InvalidInputError("vmax", f"must stay below the first singular speed {v1:.6g} of the regulator equations "
                                        f"(27) with the clearance band singular_margin = {spec.singular_margin:g}, "
                                        f"i.e. vmax <= {limit:.6g}; got {spec.vmax!r}")
    if spec.vmax < path_spec.speed:
        raise InvalidInputError("vmax", f"must be >= the requested speed v_d = {path_spec.speed:g}, got {spec.vmax!r}")
    w1 = float(np.min(arm.natural_frequencies()))
    period = 2.0 * math.pi / w1
    if spec.n_steps * spec.sample_time < period * (1.0 - 1e-9):
        raise InvalidInputError("horizon", f"must cover one period of the slowest flexible mode ({w1:.4g} rad/s, "
                                           f"{period * 1e3:.1f} ms), got {spec.horizon!r} s")
    schedule = GainSchedule.fit(base.plant, path_spec.exosystem, 0.0, spec.vmax, tol=path_spec.schedule_tol,
                                singular_tol=path_spec.singular_tol, field_name="vmax")
    gain = schedule.feedforward(base.K)
    # the prediction uses the exact rational form of the same Pi, Gamma (11 + 9 terms instead of ~40)
    rational = RationalSchedule.fit(base.plant, path_spec.exosystem, 0.0, spec.vmax,
                                    singular_tol=path_spec.singular_tol, field_name="vmax")
    model = PredictionModel(arm.A, arm.B, base.K, base.plant.C, path_spec.exosystem, rational, spec, D=base.plant.D)
    return MPCDesign(path_spec=path_spec, spec=spec, arm=arm, baseline=base, schedule=schedule, gain=gain,
                     model=model, first_singular_speed=v1, mode_period=period)
