"""Reference tracking: the planned torque plus the paper's joint PD loop (22), simulated on the arm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexopt import simcore, validate
from flexopt.arm.model import FlexibleArm
from flexopt.inversion.result import InversionResult
from flexopt.pathfollow.compiled import SIMULATORS
from flexopt.simulate import JointPD, SimulationResult, joint_reference, simulate

__all__ = ["ReferenceTracking", "reference_tracking", "joint_reference"]


@dataclass(frozen=True)
class ReferenceTracking:
    """Closed-loop reference tracking of a plan (torque feedforward + joint PD).

    Attributes
    ----------
    sim : SimulationResult
        The closed-loop simulation (``sim.tau`` is the total torque applied).
    y_d : ndarray, shape (N,)
        Planned tip output at ``sim.t``.
    theta_d : ndarray, shape (N,)
        Planned joint angle at ``sim.t``.
    tracking_error : ndarray, shape (N,)
        ``y_d - y`` [m].
    max_tracking_error, final_error, residual_vibration : float
        ``max |y_d - y|``; ``|y(T) - yf|``; ``max |y - yf|`` over ``t >= tf`` [m] (NaN for a run
        that ends before ``tf``).
    """

    sim: SimulationResult
    y_d: np.ndarray
    theta_d: np.ndarray
    tracking_error: np.ndarray
    max_tracking_error: float
    final_error: float
    residual_vibration: float


def reference_tracking(plan: InversionResult, arm: FlexibleArm | None = None, *, kp: float = 4.0, kv: float = 0.33,
                       model: str = "nonlinear", duration: float | None = None, rate_hz: float = 1000.0,
                       planning_arm: FlexibleArm | None = None, x0=None,
                       simulator: str = "scipy") -> ReferenceTracking:
    """Simulate the plan's torque with the joint PD (22) around the planned joint trajectory.

    Parameters
    ----------
    plan : InversionResult
        The stable-inversion plan (its output is the tip position).
    arm : FlexibleArm, optional
        The plant simulated (default IST); use a mismatched arm for robustness studies.
    kp, kv : float
        PD gains (the paper: 4 and 0.33).
    model : {"nonlinear", "linear"}
    duration : float, optional
        Simulated time [s]; default ``tf + 1``.
    planning_arm : FlexibleArm, optional
        The model the joint reference is computed on (default: ``arm``'s nominal, IST).
    x0 : array_like, shape (n_x,), optional
        Initial state of the simulated arm (a perturbation; its ``state_names``); default rest.
    simulator : {"scipy", "compiled"}
        The closed loop's route (``SIMULATORS``): ``solve_ivp`` (default) or
        :func:`flexopt.simcore.simulate_tracking` (CVODES at the same tolerances, the tip within
        ``100 (rtol |yf| + atol)``; a diverging compiled run is rerun on the scipy route).
    """
    arm = arm if arm is not None else FlexibleArm()
    planning_arm = planning_arm if planning_arm is not None else FlexibleArm()
    T = plan.tf + 1.0 if duration is None else float(duration)
    t = np.linspace(0.0, T, int(round(T * rate_hz)) + 1)
    ref, _ = joint_reference(plan, planning_arm, t)
    if validate.string("simulator", simulator, SIMULATORS) == "compiled":
        sim = simcore.simulate_tracking(arm, plan, t, kp=kp, kv=kv, model=model, reference_arm=planning_arm, x0=x0,
                                        rtol=1e-10, atol=1e-13)
    else:
        law = JointPD(kp, kv, ref)
        sim = simulate(arm, t, plan.torque_function().scalar, law, model=model, breakpoints=[plan.tf], rtol=1e-10,
                       atol=1e-13, x0=x0)
    y_d = plan.output(t)
    err = y_d - sim.tip
    after = t >= plan.tf
    return ReferenceTracking(sim=sim, y_d=y_d, theta_d=np.array([ref(x)[0] for x in t]), tracking_error=err,
                             max_tracking_error=float(np.max(np.abs(err))),
                             final_error=float(abs(sim.tip[-1] - plan.yf)),
                             residual_vibration=float(np.max(np.abs(sim.tip[after] - plan.yf))) if after.any()
                             else float("nan"))
