"""The ``[evaluate]`` table of a problem file, and the ``evaluation`` summary it produces."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from flexopt.arm.model import FlexibleArm
from flexopt.evaluate.controllers import DEFAULT_VELOCITY_FILTER_HZ
from flexopt.evaluate.design import run_design
from flexopt.evaluate.observer import sampled_loop_spectral_radius
from flexopt.evaluate.runner import Evaluation
from flexopt.evaluate.spec import (DEFAULT_PROCESS_NOISE, DEFAULT_SETTLE_BAND_M, MODELS, OBSERVERS, Actuator,
                                   EvaluationPlant, Sensing)
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.io.problem import TableReader, read_arm_model
from flexopt.validity import add_warning

__all__ = ["EvaluateRequest", "read_evaluate", "evaluation_summary", "run_evaluation"]

@dataclass(frozen=True)
class EvaluateRequest:
    """What ``[evaluate]`` asks for: the plant, the run's length (None: the design's default) and
    the metrics' window and band."""

    plant: EvaluationPlant
    duration: float | None
    window_s: float | None
    settle_band_m: float
    velocity_filter_hz: float


#: sensing keys that have no effect on a problem kind's controller, and why
_NOT_APPLICABLE = {
    "plan": {"observer": "reference tracking's joint PD reads the encoder, not a state",
             "process_noise": "reference tracking has no observer"},
    "direct": {"observer": "a direct program runs open loop", "process_noise": "a direct program runs open loop",
               "velocity_filter_hz": "a direct program runs open loop"},
    "path": {"velocity_filter_hz": "the path-following law reads the state (observer), not an encoder rate"},
}


def read_evaluate(table: TableReader | None, design_arm: FlexibleArm, kind: str = "plan") -> EvaluateRequest | None:
    """Read ``[evaluate]`` (None when absent). ``[evaluate.arm]`` takes the keys of ``[arm]`` and
    changes the design arm (its parameters and discretisation are the defaults; ``preset`` starts
    from a preset instead); ``[evaluate.actuator]``: ``torque_limit``, ``bandwidth_hz``,
    ``viscous``, ``coulomb``; ``[evaluate.sensing]``: ``rate_hz`` (1000), ``encoder_counts``,
    ``tip_noise_m`` (0), ``seed`` (0), ``observer`` (``"full_state"``, ``"kalman"`` or
    ``"kalman_lag"``), ``process_noise``,
    ``velocity_filter_hz``; and ``duration``, ``model`` (``"nonlinear"``), ``window_s`` (1),
    ``settle_band_m`` (1e-4). ``kind`` (``"plan"``, ``"direct"``, ``"path"``): sensing keys the
    kind's controller would ignore are refused, naming the key and why."""
    if table is None:
        return None
    arm_t = table.table("arm", None)
    arm = read_arm_model(arm_t, base=design_arm)
    a = table.table("actuator", None)
    actuator = Actuator()
    if a is not None:
        actuator = Actuator(torque_limit=a.number("torque_limit", None, positive=True),
                            bandwidth_hz=a.number("bandwidth_hz", None, positive=True),
                            viscous=a.number("viscous", 0.0, nonnegative=True),
                            coulomb=a.number("coulomb", 0.0, nonnegative=True))
        a.finish()
    s = table.table("sensing", None)
    sensing, vf = Sensing(), DEFAULT_VELOCITY_FILTER_HZ
    if s is not None:
        for key, why in _NOT_APPLICABLE.get(kind, {}).items():
            if s.has(key):
                raise InvalidInputError(s.key(key), f"does not apply here: {why}")
        sensing = Sensing(rate_hz=s.number("rate_hz", 1000.0, positive=True),
                          encoder_counts=s.integer("encoder_counts", None, minimum=2),
                          tip_noise_m=s.number("tip_noise_m", 0.0, nonnegative=True),
                          seed=s.integer("seed", 0, minimum=0),
                          observer=s.string("observer", "full_state", choices=OBSERVERS),
                          process_noise=s.number("process_noise", DEFAULT_PROCESS_NOISE, positive=True))
        vf = s.number("velocity_filter_hz", DEFAULT_VELOCITY_FILTER_HZ, positive=True)
        s.finish()
    duration = table.number("duration", None, positive=True)
    model = table.string("model", "nonlinear", choices=MODELS)
    window = table.number("window_s", None, positive=True)
    band = table.number("settle_band_m", DEFAULT_SETTLE_BAND_M, positive=True)
    table.finish()
    return EvaluateRequest(plant=EvaluationPlant(arm=arm, actuator=actuator, sensing=sensing, model=model),
                           duration=duration, window_s=window, settle_band_m=band, velocity_filter_hz=vf)


def evaluation_summary(ev: Evaluation, plant: EvaluationPlant, controller: dict | None = None) -> dict:
    """The ``evaluation`` object of ``summary.json``: the metrics, the plant it ran on, the
    controller's settings and the run's warnings."""
    arm = plant.arm
    return {**ev.metrics, "controller": controller or {},
            "arm": {"parameters": arm.params.as_dict(), **arm.discretisation},
            "actuator": dataclasses.asdict(plant.actuator), "sensing": dataclasses.asdict(plant.sensing),
            "wall_time_s": ev.wall_time_s, "warnings": list(ev.warnings)}


def run_evaluation(req: EvaluateRequest | None, design, summary: dict, controller: dict, *, loop_gain=None,
                   **kwargs) -> dict:
    """Run a problem's design on its ``[evaluate]`` plant (nothing without a request).

    Adds ``summary["evaluation"]`` (:func:`evaluation_summary`, or the divergence: ``status``,
    ``message``, ``diverged_at_s``) and the run's warnings; returns the extra tables
    (``{"evaluation": columns}``, empty when there is none). ``loop_gain``: the state-feedback gain
    of a law on the Kalman filter's estimate; then ``evaluation.loop_spectral_radius`` is the linear
    sampled loop's (:func:`~flexopt.evaluate.observer.sampled_loop_spectral_radius`, the actuator's
    lag included), with a warning when it is >= 1: a run can look settled over its duration and
    still be unstable. ``kwargs`` go to :func:`~flexopt.evaluate.design.run_design`
    (``planning_arm``, gains).
    """
    if req is None:
        return {}
    rho = None
    plant = req.plant
    if plant.sensing.observer == "kalman_lag" and plant.actuator.bandwidth_hz is None:
        add_warning(summary, "observer 'kalman_lag' on an actuator without a lag ([evaluate.actuator] bandwidth_hz "
                             "unset): the filter is the 'kalman' one")
    if loop_gain is not None and plant.sensing.observer in ("kalman", "kalman_lag"):
        design_arm = kwargs.get("planning_arm") or plant.arm.design_model()
        rho = sampled_loop_spectral_radius(plant.arm, design_arm, loop_gain, plant.sensing, plant.actuator)
        if rho >= 1.0:
            add_warning(summary, f"the sampled loop with its Kalman filter is unstable on the evaluation plant "
                                 f"(spectral radius {rho:.6g} >= 1, linearised, without saturation): spillover "
                                 "through the modes the design model leaves out")
    try:
        ev = run_design(design, plant, req.duration, window_s=req.window_s, settle_band_m=req.settle_band_m,
                        **kwargs)
    except SimulationDivergedError as exc:
        summary["evaluation"] = {"status": exc.status, "message": str(exc), "diverged_at_s": exc.t,
                                 "loop_spectral_radius": rho}
        add_warning(summary, f"the evaluation run diverged: {exc}")
        return {}
    summary["evaluation"] = evaluation_summary(ev, plant, controller)
    summary["evaluation"]["loop_spectral_radius"] = rho
    add_warning(summary, *ev.warnings)
    return {"evaluation": ev.columns()}
