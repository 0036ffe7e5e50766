"""MPC layer on the path speed around the LQR internal-model law (path following, section 4).

The inner law ``u = K x + L(gamma_dot) omega(gamma)`` comes from :mod:`flexopt.pathfollow`; the MPC
decides ``gamma_ddot`` (held over each sample) so that ``|u| <= umax``, ``0 <= gamma_dot <= vmax``
and ``|gamma_ddot| <= amax`` hold over a receding horizon.

* :mod:`~flexopt.mpc.spec`: :class:`MPCSpec` (limits, horizon, grid, weights, solver options).
* :mod:`~flexopt.mpc.model`: :class:`PredictionModel` (error coordinates ``x - Pi(gamma_dot) omega``,
  exact discretisation, condensed matrices, exact Jacobians).
* :mod:`~flexopt.mpc.design`: :func:`design_mpc`.
* :mod:`~flexopt.mpc.reference`: :class:`ReferenceMPC`, the CasADi NLP solved by IPOPT.
* :mod:`~flexopt.mpc.fast`: :class:`FastMPC`, real-time iteration on one QP per step, solved by
  DAQP (dual active set) or OSQP behind one interface (:mod:`~flexopt.mpc.qp`).
* :mod:`~flexopt.mpc.closedloop`: :func:`run_mpc`, closed loop through the linear or nonlinear plant.
* :mod:`~flexopt.mpc.sampled`: :class:`MPCSampled`, the MPC at its sample time and the inner law at the
  control rate, on an evaluation plant (:func:`flexopt.evaluate.run_design`).
* :mod:`~flexopt.mpc.problem`: the ``[mpc]`` problem kind of ``flexopt solve``.
"""

from flexopt.mpc.closedloop import MPCRun, crossing_time, path_end_gamma, run_mpc, time_over
from flexopt.mpc.design import MPCDesign, design_mpc
from flexopt.mpc.fast import FastMPC, ReplayPlan, StepResult
from flexopt.mpc.model import PredictionModel
from flexopt.mpc.reference import MPC_IPOPT_STATUS, ReferenceMPC
from flexopt.mpc.sampled import MPCSampled
from flexopt.mpc.spec import QP_SOLVER_NAMES, MPCSpec, MPCWeights
from flexopt.status import DAQP_STATUS, OSQP_STATUS

__all__ = ["MPCSpec", "MPCWeights", "PredictionModel", "MPCDesign", "design_mpc", "FastMPC", "ReplayPlan",
           "ReferenceMPC", "MPCSampled", "StepResult", "DAQP_STATUS", "OSQP_STATUS", "MPC_IPOPT_STATUS", "MPCRun", "run_mpc", "path_end_gamma",
           "crossing_time", "time_over", "QP_SOLVER_NAMES"]


def __getattr__(name):
    """``IPOPT_STATUS`` is no longer a name here: it meant the MPC's reading, which differs from
    :data:`flexopt.status.IPOPT_STATUS` (one name, one map); say which one is meant."""
    if name == "IPOPT_STATUS":
        raise AttributeError("flexopt.mpc.IPOPT_STATUS was the MPC's reading of IPOPT's words; it is now "
                             "flexopt.mpc.MPC_IPOPT_STATUS (= flexopt.status.MPC_IPOPT_STATUS, Restoration_Failed "
                             "read as infeasible); the general map is flexopt.status.IPOPT_STATUS")
    raise AttributeError(f"module 'flexopt.mpc' has no attribute {name!r}")
