"""Reference tracking: the planned torque plus the paper's joint PD loop (22), simulated on the arm."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicHermiteSpline

from flexopt.arm.model import FlexibleArm
from flexopt.inversion.result import InversionResult
from flexopt.simulate import JointPD, SimulationResult, simulate

__all__ = ["ReferenceTracking", "reference_tracking", "joint_reference"]


@dataclass(frozen=True)
class _ArmJointPD(JointPD):
    """:class:`~flexopt.simulate.JointPD` reading the hub angle at its index in the arm's state.

    The state is velocities first, so ``theta`` is entry ``n_q`` (3 for the one-element arm) and
    ``theta_dot`` entry 0, for any number of elastic coordinates.
    """

    theta_index: int = field(default=3, kw_only=True)

    def torque(self, t, x, z):
        th_d, thd_d = self.reference(t) if self.reference is not None else (0.0, 0.0)
        return self.kp * (th_d - x[self.theta_index]) + self.kv * (thd_d - x[0])


def joint_reference(plan: InversionResult, arm: FlexibleArm, t: np.ndarray):
    """The planned joint trajectory: the linear model's joint response to the planned torque.

    Returns a callable ``t -> (theta_d, theta_dot_d)`` (cubic Hermite through the simulated
    samples, held at the last value after ``t[-1]``) and the simulation it came from.
    """
    f = plan.torque_function()
    sim = simulate(arm, t, f.scalar, model="linear", breakpoints=[plan.tf], rtol=1e-10, atol=1e-13)
    spline = CubicHermiteSpline(sim.t, sim.theta, sim.x[0])
    dspline = spline.derivative()
    t_end, th_end = sim.t[-1], sim.theta[-1]

    def ref(tt: float) -> tuple[float, float]:
        if tt >= t_end:
            return th_end, 0.0
        return float(spline(tt)), float(dspline(tt))

    return ref, sim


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
                       planning_arm: FlexibleArm | None = None, x0=None) -> ReferenceTracking:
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
    """
    arm = arm if arm is not None else FlexibleArm()
    planning_arm = planning_arm if planning_arm is not None else FlexibleArm()
    T = plan.tf + 1.0 if duration is None else float(duration)
    t = np.linspace(0.0, T, int(round(T * rate_hz)) + 1)
    ref, _ = joint_reference(plan, planning_arm, t)
    f = plan.torque_function()
    law = _ArmJointPD(kp, kv, ref, theta_index=arm.n_q)
    sim = simulate(arm, t, f.scalar, law, model=model, breakpoints=[plan.tf], rtol=1e-10, atol=1e-13, x0=x0)
    y_d = plan.output(t)
    err = y_d - sim.tip
    after = t >= plan.tf
    return ReferenceTracking(sim=sim, y_d=y_d, theta_d=np.array([ref(x)[0] for x in t]), tracking_error=err,
                             max_tracking_error=float(np.max(np.abs(err))),
                             final_error=float(abs(sim.tip[-1] - plan.yf)),
                             residual_vibration=float(np.max(np.abs(sim.tip[after] - plan.yf))) if after.any()
                             else float("nan"))
