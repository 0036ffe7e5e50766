"""Path following with internal-model control (the paper's section 4).

* :mod:`~flexopt.pathfollow.exosystem`: ``d omega/d gamma = S omega``, ``y_d = Q omega``; the path (29).
* :mod:`~flexopt.pathfollow.plant`: the square linear plant ``(A, B, C, D)`` and its zeros.
* :mod:`~flexopt.pathfollow.regulator`: regulator equations (27) at one speed, singular speeds, conditioning.
* :mod:`~flexopt.pathfollow.schedule`: gain schedules ``Pi(v), Gamma(v), L(v)`` over a speed interval.
* :mod:`~flexopt.pathfollow.lqr`: the LQR (28), ``u = K x``; the preset within 1 % of each entry of eq. (30)
  (not of its closed-loop poles).
* :mod:`~flexopt.pathfollow.timing`: speed-assigned and smooth timing laws.
* :mod:`~flexopt.pathfollow.simulation`: :class:`PathSpec`, controller design, the feedback law and
  :func:`simulate_path_following`.
* :mod:`~flexopt.pathfollow.problem`: the ``[path]`` problem kind of ``flexopt solve``.
"""

from flexopt.pathfollow.exosystem import Exosystem, decaying_step_path
from flexopt.pathfollow.lqr import EQ30_GAIN, LQRDesign, LQRWeights, eq30_gain, lqr_gain
from flexopt.pathfollow.plant import LinearPlant
from flexopt.pathfollow.regulator import (RegulatorSolution, SingularRegulatorError, SingularSpeed,
                                          conditioning_report, singular_speeds, solve_regulator)
from flexopt.pathfollow.schedule import GainSchedule, RationalSchedule
from flexopt.pathfollow.simulation import (
    PathController,
    PathFollowingLaw,
    PathFollowingResult,
    PathSpec,
    design_path_controller,
    simulate_path_following,
)
from flexopt.pathfollow.timing import SmoothTiming, SpeedAssigned, TimingLaw

__all__ = [
    "Exosystem", "decaying_step_path",
    "LQRWeights", "LQRDesign", "lqr_gain", "eq30_gain", "EQ30_GAIN",
    "LinearPlant", "RegulatorSolution", "SingularSpeed", "SingularRegulatorError", "solve_regulator",
    "singular_speeds", "GainSchedule", "RationalSchedule", "conditioning_report",
    "TimingLaw", "SpeedAssigned", "SmoothTiming",
    "PathSpec", "PathController", "PathFollowingLaw", "PathFollowingResult", "design_path_controller",
    "simulate_path_following",
]
