"""One call shape for every design family: ``design(plant, task, method, solver=..., options=...)``.

The problem, the method and the solver are kept apart:

* the problem is a :class:`MotionTask` -- where the tip goes (``yf``), in what time (``tf``, or
  ``objective="time"`` for the shortest), under which :class:`~flexopt.limits.Limits`, judged by
  which objective (``energy``, ``peak``, ``time``);
* the method is how the torque is parametrised: :class:`OutputPlanning` (stable inversion of a
  planned output, polynomial or spline, the paper's section 3), :class:`DirectTorque`
  (piecewise-constant torque samples) or :class:`Flatness` (python-control's flat trajectory,
  a baseline);
* the solver is a backend name and its options, passed through to the family.

Every family returns a :class:`Design` with the same fields -- status, move time, torque signal,
peak, the per-limit report ``{"worst", "limit", "ratio", "at_s"}``
(:func:`flexopt.engine.verify.limit_entry`), the minimum-time bracket -- and its own result in
``detail``. The family entry points (:func:`~flexopt.inversion.stable_inversion`,
:func:`~flexopt.inversion.limited.design_with_limits`, :func:`~flexopt.direct.direct_design`,
:func:`~flexopt.baselines.flatness.flatness_min_time`) stay as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexopt import validate
from flexopt.arm import FlexibleArm
from flexopt.baselines.flatness import flatness_min_time
from flexopt.direct import DirectSpec, RobustSet, direct_design
from flexopt.engine.verify import limit_entry
from flexopt.errors import InvalidInputError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.limits import OBJECTIVES, Limits
from flexopt.plant import TransferFunctionPlant
from flexopt.signals import as_torque
from flexopt.status import Status

__all__ = ["MotionTask", "OutputPlanning", "DirectTorque", "Flatness", "Design", "design"]


@dataclass(frozen=True)
class MotionTask:
    """A rest-to-rest tip motion: the problem, whatever the method.

    Attributes
    ----------
    yf : float
        Target tip position [m], finite and nonzero.
    tf : float or None
        Move time [s], > 0; required unless ``objective == "time"`` (then ignored).
    limits : Limits
    objective : {"energy", "peak", "time"}
    """

    yf: float
    tf: float | None = None
    limits: Limits = field(default_factory=Limits)
    objective: str = "energy"

    def __post_init__(self):
        object.__setattr__(self, "yf", validate.number("task.yf", self.yf, nonzero=True))
        validate.string("task.objective", self.objective, OBJECTIVES)
        validate.instance("task.limits", self.limits, Limits)
        if self.objective == "time":
            if not self.limits.any:
                raise InvalidInputError("task.limits", "objective 'time' needs at least one limit")
        elif self.tf is None:
            raise InvalidInputError("task.tf", f"a move time [s] is needed for objective {self.objective!r} "
                                               "(or use objective 'time')")
        else:
            object.__setattr__(self, "tf", validate.number("task.tf", self.tf, positive=True))


@dataclass(frozen=True)
class OutputPlanning:
    """Stable inversion of a planned output (the paper's section 3): the discretisation of the plan.

    The fields are those of :class:`~flexopt.inversion.OutputPlan` other than the task's ``tf`` and
    ``yf`` (their meaning is documented there), plus the limit verification's ``n_points``
    (constraint points of the first exchange round) and ``max_rounds``.
    """

    coefficients: int | None = None
    basis: str = "polynomial"
    spline_degree: int = 7
    n_initial: int = 4
    n_final: int = 6
    cancellation: str = "laplace"
    initial_conditions: str = "torque"
    n_points: int = 300
    max_rounds: int = 12

    def plan(self, tf: float, yf: float) -> OutputPlan:
        return OutputPlan(tf=tf, yf=yf, n_initial=self.n_initial, n_final=self.n_final,
                          coefficients=self.coefficients, cancellation=self.cancellation,
                          initial_conditions=self.initial_conditions, basis=self.basis,
                          spline_degree=self.spline_degree)


@dataclass(frozen=True)
class DirectTorque:
    """A piecewise-constant torque on ``samples`` equal intervals (fields as in :class:`~flexopt.direct.DirectSpec`)."""

    samples: int = 200
    robust: RobustSet | None = None
    time_tol: float = 1e-4
    verify_factor: int = 10
    max_refinements: int = 8


@dataclass(frozen=True)
class Flatness:
    """python-control's flat trajectory in its minimal basis (no design freedom but ``tf``): minimum
    time at a torque limit only (``rtol``: relative width of the final bracket)."""

    rtol: float = 1e-4


@dataclass(frozen=True)
class Design:
    """What every design family returns.

    Attributes
    ----------
    family : {"output_planning", "direct", "flatness"}
    status : Status
    tf : float
        Move time [s] (minimum time: the feasible end of the bracket).
    torque : PiecewiseConstantTorque or SmoothTorque
        The torque signal (0 after it stops; the finite form's tails included).
    peak_torque : float
        ``max |tau|`` [N m].
    limit_report : dict
        Per limit of the task ``{"worst", "limit", "ratio", "at_s"}``, verified densely.
    bracket : tuple (lo, hi) or None
        Minimum time: ``lo`` infeasible (or the rigid-body bound), ``hi = tf`` [s].
    solve_time_s : float
    backend_status : str
        The solver's own word for the final solve.
    detail : object
        The family's own result (``InversionResult``, ``LimitedDesign``, ``DirectResult``,
        ``BaselineResult``).
    """

    family: str
    status: Status
    tf: float
    torque: object = field(repr=False)
    peak_torque: float
    limit_report: dict
    bracket: tuple | None
    solve_time_s: float
    backend_status: str
    detail: object = field(repr=False)


def design(plant, task: MotionTask, method=None, solver: str | None = None, options: dict | None = None) -> Design:
    """Design a torque for ``task`` on ``plant`` with ``method`` (default :class:`OutputPlanning`).

    Parameters
    ----------
    plant : FlexibleArm or TransferFunctionPlant
        The design model (a FlexibleArm also serves the tip-deflection and joint-speed limits); a
        SISO python-control ``TransferFunction`` or ``StateSpace`` is taken as its TransferFunctionPlant.
    task : MotionTask
    method : OutputPlanning, DirectTorque or Flatness
    solver : str, optional
        The family's backend (default: ``analytic`` for an unconstrained energy plan, else ``cvxpy``).
    options : dict, optional
        Passed to the backend.

    Raises
    ------
    InvalidInputError, NoSolutionError, SolverError
        As the family's entry point does.
    """
    if not isinstance(task, MotionTask):
        raise InvalidInputError("task", f"must be a MotionTask, got {type(task).__name__}")
    method = OutputPlanning() if method is None else method
    if isinstance(method, OutputPlanning):
        return _output_planning(plant, task, method, solver, options)
    if isinstance(method, DirectTorque):
        spec = DirectSpec(yf=task.yf, samples=method.samples, tf=task.tf if task.objective != "time" else None,
                          limits=task.limits, objective=task.objective, robust=method.robust,
                          time_tol=method.time_tol, verify_factor=method.verify_factor,
                          max_refinements=method.max_refinements)
        r = direct_design(plant, spec, solver or "cvxpy", options=options)
        return Design("direct", r.status, r.tf, r.torque_signal(), r.peak_torque, r.limit_violations, r.bracket,
                      r.solve_time_s, r.backend_status, r)
    if isinstance(method, Flatness):
        lim = task.limits
        others = [k for k, v in lim.as_dict().items() if v is not None and k != "torque"]
        if task.objective != "time" or lim.torque is None or others:
            raise InvalidInputError("method", "Flatness designs only the minimum time at a torque limit (objective "
                                              "'time', limits.torque and no other limit); use OutputPlanning or "
                                              "DirectTorque for other tasks")
        r = flatness_min_time(plant, task.yf, lim.torque, rtol=method.rtol)
        t = np.linspace(0.0, r.tf, 4001)
        report = {"torque": limit_entry(r.torque(t), t, lim.torque)}
        return Design("flatness", r.status, r.tf, r.torque, r.peak_torque, report, tuple(r.info["bracket"]),
                      r.solve_time_s, "control.flatsys", r)
    raise InvalidInputError("method", f"must be OutputPlanning, DirectTorque or Flatness, got {type(method).__name__}")


def _output_planning(plant, task: MotionTask, method: OutputPlanning, solver, options) -> Design:
    arm = plant if isinstance(plant, FlexibleArm) else None
    tfp = TransferFunctionPlant.from_arm(plant) if arm is not None else plant
    limited = task.limits.any or task.objective != "energy"
    if not limited:
        r = stable_inversion(tfp, method.plan(task.tf, task.yf), solver or "analytic", options)
        return Design("output_planning", r.status, r.tf, as_torque(r), r.peak_torque, {}, None, r.solve_time_s,
                      r.backend_status, r)
    if task.objective == "time":
        d = minimum_time(tfp, method.plan(task.tf or 1.0, task.yf), task.limits, solver or "cvxpy", arm, options,
                         method.n_points)
    else:
        d = design_with_limits(tfp, method.plan(task.tf, task.yf), task.limits, task.objective, solver or "cvxpy",
                               arm, options, method.n_points, method.max_rounds)
    r = d.result
    return Design("output_planning", r.status, r.tf, as_torque(r), r.peak_torque, d.limit_report, d.bracket,
                  d.solve_time_s, r.backend_status, d)
