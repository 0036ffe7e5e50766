"""Evaluation plants: judge a design on an arm that is not its design model, through an actuator
and sensors, at a control rate (:func:`evaluate`)."""

from flexopt.evaluate.controllers import (DEFAULT_VELOCITY_FILTER_HZ, CompiledLaw, Controller, JointPDTracking,
                                          Measurement, OpenLoop, PathFollowingSampled, StateFeedback)
from flexopt.evaluate.observer import KalmanObserver, kalman_observer, sampled_loop_spectral_radius, zoh
from flexopt.evaluate.design import default_duration, register_sampled_form, run_design
from flexopt.evaluate.metrics import OUTCOME_METRICS, outcome_metrics
from flexopt.evaluate.runner import COLUMNS, METRICS, ROUTES, Evaluation, evaluate
from flexopt.evaluate.spec import (DEFAULT_PROCESS_NOISE, DEFAULT_SETTLE_BAND_M, Actuator, EvaluationPlant, LabSetup,
                                   Sensing, evaluation_arm)

__all__ = ["Actuator", "Sensing", "EvaluationPlant", "evaluation_arm", "Controller", "Measurement", "OpenLoop",
           "JointPDTracking", "StateFeedback", "PathFollowingSampled", "KalmanObserver", "kalman_observer", "sampled_loop_spectral_radius",
           "zoh", "Evaluation", "evaluate", "run_design", "default_duration", "register_sampled_form", "COLUMNS", "METRICS", "DEFAULT_PROCESS_NOISE", "DEFAULT_SETTLE_BAND_M",
           "DEFAULT_VELOCITY_FILTER_HZ", "LabSetup", "OUTCOME_METRICS", "outcome_metrics", "CompiledLaw", "ROUTES"]
