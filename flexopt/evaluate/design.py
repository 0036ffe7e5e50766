"""One call that runs a design result on an evaluation plant (:func:`run_design`)."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.evaluate.controllers import (DEFAULT_VELOCITY_FILTER_HZ, Controller, JointPDTracking, OpenLoop,
                                          PathFollowingSampled)
from flexopt.evaluate.runner import Evaluation, evaluate
from flexopt.evaluate.spec import DEFAULT_SETTLE_BAND_M, EvaluationPlant
from flexopt.modal import simulate_pc
from flexopt.simulate import joint_reference

__all__ = ["run_design", "default_duration", "register_sampled_form"]

#: sampled forms of design results defined in packages this one does not import (an MPC design:
#: flexopt.mpc registers its MPCSampled here): type -> factory(design) -> Controller
_SAMPLED_FORMS: dict = {}


def register_sampled_form(kind: type, factory) -> None:
    """Let :func:`run_design` run a ``kind`` design as ``factory(design)``, a
    :class:`~flexopt.evaluate.controllers.Controller` (``flexopt.mpc`` registers
    ``MPCDesign -> MPCSampled``)."""
    if not isinstance(kind, type) or not callable(factory):
        raise InvalidInputError("kind", "register a type and a callable that returns a Controller")
    _SAMPLED_FORMS[kind] = factory


def default_duration(tf: float, rate_hz: float, extra_s: float = 2.0) -> float:
    """``tf + extra_s`` rounded up to a whole number of control periods [s]."""
    n = int(np.ceil((tf + extra_s) * rate_hz - 1e-9))
    return n / rate_hz


def run_design(design, plant: EvaluationPlant, duration: float | None = None, *, planning_arm: FlexibleArm | None = None,
               kp: float = 4.0, kv: float = 0.33, velocity_filter_hz: float = DEFAULT_VELOCITY_FILTER_HZ, x0=None,
               window_s: float | None = None, settle_band_m: float = DEFAULT_SETTLE_BAND_M) -> Evaluation:
    """Run a design on an evaluation plant the way it runs on a real arm.

    A stable-inversion plan (an :class:`~flexopt.inversion.result.InversionResult`, with or
    without limits, polynomial or spline) becomes reference tracking: its torque as the
    feedforward and the joint PD (22) on the encoder around the planned joint trajectory
    (:class:`~flexopt.evaluate.controllers.JointPDTracking`), the joint trajectory computed on
    ``planning_arm`` (default the evaluation arm's design model). A path-following controller
    (:class:`~flexopt.pathfollow.PathController`) becomes its sampled internal-model law
    (:class:`~flexopt.evaluate.controllers.PathFollowingSampled`) on the design model's state, the
    true one or the Kalman filter's (``plant.sensing.observer``); its duration defaults to the
    spec's. A direct torque program (:class:`~flexopt.direct.solve.DirectResult`) runs open loop,
    as designed (each integration step gets the program's exact mean torque), its reference the
    design model's planned tip.

    Parameters
    ----------
    design : InversionResult, PathController, DirectResult, MPCDesign or Controller
        The design result. An MPC design (:class:`~flexopt.mpc.MPCDesign`) runs as
        :class:`~flexopt.mpc.sampled.MPCSampled`: the MPC decides ``gamma_ddot`` at its sample
        time, the inner law and the observer run at the control rate (pass an ``MPCSampled`` to
        choose its QP solver instance and first plan). Any sampled
        :class:`~flexopt.evaluate.controllers.Controller` runs as it is (its ``duration()`` the
        default run length).
    plant : EvaluationPlant
    duration : float, optional
        Default ``tf + 2 s`` in whole control periods.
    planning_arm : FlexibleArm, optional
        The arm the design was made on: the joint reference and the observer use it (default
        ``plant.arm.design_model()``, which keeps the evaluation arm's damping).
    kp, kv, velocity_filter_hz : float
        Joint PD gains and the cutoff of its velocity estimate.
    x0, window_s, settle_band_m
        As :func:`~flexopt.evaluate.evaluate`.

    Raises
    ------
    InvalidInputError
        For a design this call cannot run (naming the supported kinds); a controller without a
        default run length and no ``duration``.
    """
    validate.instance("evaluate", plant, EvaluationPlant)
    planning = plant.arm.design_model() if planning_arm is None else planning_arm
    rate = plant.sensing.rate_hz
    form = next((f for kind, f in _SAMPLED_FORMS.items() if isinstance(design, kind)), None)
    if form is not None:  # e.g. an MPCDesign: its sampled form
        design = form(design)
    if isinstance(design, Controller):  # a sampled controller, ready to run (an MPCSampled, ...)
        if duration is None:
            if not callable(getattr(design, "duration", None)):
                raise InvalidInputError("duration", f"a {type(design).__name__} has no default run length: "
                                                    "pass duration")
            duration = default_duration(design.duration(), rate, extra_s=0.0)
        # small products at every sample (an MPC's QP, the observer): one BLAS thread is faster
        # than OpenBLAS's hand-off between threads (flexopt.mpc.closedloop)
        with threadpool_limits(limits=1, user_api="blas"):
            return evaluate(design, plant, duration, design_arm=planning, x0=x0, window_s=window_s,
                            settle_band_m=settle_band_m)
    if hasattr(design, "law") and hasattr(design, "K") and hasattr(design, "spec"):  # a PathController
        T = design.spec.duration if duration is None else duration
        return evaluate(PathFollowingSampled(design, planning), plant, T, design_arm=planning, x0=x0,
                        window_s=window_s, settle_band_m=settle_band_m)
    if hasattr(design, "torque_signal") and hasattr(design, "edges"):  # a DirectResult: its program, open loop
        sig = design.torque_signal()
        yf = float(design.spec.yf)
        T = default_duration(design.tf, rate) if duration is None else duration

        def planned(t):
            return simulate_pc(design.model, design.edges, design.values, np.asarray(t, float), ("tip",))["tip"]

        return evaluate(OpenLoop.piecewise_constant(sig, yf, planned), plant, T, x0=x0, window_s=window_s,
                        settle_band_m=settle_band_m)
    if not all(hasattr(design, a) for a in ("torque_function", "output", "tf", "yf")):  # an InversionResult
        raise InvalidInputError("design", f"running a {type(design).__name__} on an evaluation plant is not "
                                          "supported; supported: stable-inversion plans (InversionResult), "
                                          "path-following controllers (PathController), direct torque "
                                          "programs (DirectResult), MPC designs (MPCDesign) and sampled "
                                          "controllers (flexopt.evaluate.Controller)")
    T = default_duration(design.tf, rate) if duration is None else duration
    t_ref = np.linspace(0.0, T, int(round(T * 1000.0)) + 1)
    ref, _ = joint_reference(design, planning, t_ref)
    f = design.torque_function()
    ctl = JointPDTracking(f.scalar, design.yf, design.output, ref, kp=kp, kv=kv,
                          velocity_filter_hz=velocity_filter_hz, torque_array=f)
    return evaluate(ctl, plant, T, x0=x0, window_s=window_s, settle_band_m=settle_band_m)
