"""Direct torque design: exact ZOH of the modal plant, piecewise-constant torque, LP/QP programs.

A second design family beside output planning (stable inversion): the torque itself is the
decision variable, on ``samples`` equal intervals of ``[0, tf]``, with rest-to-rest terminal
equalities, the limits of :class:`flexopt.limits.Limits`, the objectives energy / peak / time
(minimum time by bisection over LP feasibility problems) and an optional multi-model robust set.
The modal model and its exact responses live in :mod:`flexopt.modal` (re-exported here).
"""

from flexopt.direct.solve import DirectResult, direct_design, verify_limits
from flexopt.direct.spec import DirectSpec, RobustSet
from flexopt.modal import ModalModel, free_response, response_matrix, simulate_pc, terminal_state

__all__ = ["ModalModel", "response_matrix", "simulate_pc", "terminal_state", "free_response",
           "DirectSpec", "RobustSet", "DirectResult", "direct_design", "verify_limits"]
