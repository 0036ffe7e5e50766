"""``[inversion]`` problem files: parse, solve, simulate, report.

Keys (docs/guide/inversion.md; the generated table in docs/reference/problem-files.md)::

    [plant]       preset = "ist"            # or num = [...], den = [...] (highest power first)
    [arm]         (optional) arm for the closed-loop simulation, see flexopt.io.problem.read_arm
    [inversion]   tf, yf, n_initial = 4, n_final = 6, coefficients (p, optional),
                  method = "analytic" | "casadi" | "cvxpy" | "dense" (limits only), cancellation = "laplace" | "finite" | "printed",
                  initial_conditions = "torque" | "rest",
                  precondition = true | false (unconstrained designs: solve in the QR-preconditioned
                  variable, default, or on the raw conditions)
    [closed_loop] (optional) kp = 4.0, kv = 0.33, duration (s, default tf + 1),
                  models = ["nonlinear", "linear"]
                  basis = "polynomial" | "spline", spline_degree = 7 (spline: p = pieces + degree)
    [limits]      (optional) torque, torque_rate, tip_deflection, joint_speed
    [objective]   (optional) kind = "energy" | "peak" | "time" (with "time", inversion.tf may be omitted)
    [evaluate]    (optional) run the plan as reference tracking on an evaluation plant, see
                  flexopt.evaluate.problem.read_evaluate; summary "evaluation", evaluation.csv
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexopt.arm import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate.problem import read_evaluate, run_evaluation
from flexopt.inversion.backends import BACKENDS
from flexopt.inversion.plots import plot_inversion, plot_torque_only
from flexopt.inversion.solve import stable_inversion
from flexopt.inversion.spec import BASES, CANCELLATION_FORMS, INITIAL_CONDITIONS, OutputPlan
from flexopt.inversion.limited import LIMITED_METHODS, design_with_limits
from flexopt.inversion.tracking import reference_tracking
from flexopt.io.plant import read_plant_table
from flexopt.io.problem import MISSING, read_header
from flexopt.limits import read_limits, read_objective
from flexopt.modal import ModalModel
from flexopt.io.results import SolveOutput, diverged_output
from flexopt.inversion.result import MONOMIAL_TOLERANCE
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import mismatch_residuals
from flexopt.simulate import MODELS
from flexopt.validity import add_warning, deflection_fields

__all__ = ["run", "simulate_plant", "simulate_arm_deflection"]

_TABLES = ("plant", "inversion", "closed_loop", "limits", "objective", "evaluate")


def simulate_plant(plant: TransferFunctionPlant, plan, t: np.ndarray) -> np.ndarray:
    """Output of the plant (exact discretisation, first-order hold) under the plan's torque."""
    import scipy.signal as sig

    sys = plant.statespace()
    ss = sig.StateSpace(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D))
    _, y, _ = sig.lsim(ss, plan.torque(t), t)
    return np.asarray(y, float)


def simulate_arm_deflection(arm: FlexibleArm, plan, t: np.ndarray) -> np.ndarray:
    """Tip deflection ``eta1`` [m] of the arm's linear (modal) model under the plan's torque, open loop.

    The same exact discretisation as :func:`simulate_plant` (the torque linear between samples);
    used for the ``max_deflection_m`` report when the plant is the arm's own model and no closed
    loop is simulated.
    """
    import scipy.signal as sig

    A, B, C, names = ModalModel.from_arm(arm).statespace()
    row = C[[names.index("eta1")]]
    ss = sig.StateSpace(A, B, row, np.zeros((1, 1)))
    _, y, _ = sig.lsim(ss, plan.torque(t), t)
    return np.asarray(y, float).ravel()


def run(doc: dict, source: Path) -> SolveOutput:
    root, arm_model = read_header(doc, _TABLES)
    arm_params = arm_model.params
    own_plant = read_plant_table(root.table("plant", None))
    plant_is_arm = own_plant is None  # the [arm]'s own transfer function: its simulation is the arm's
    plant = own_plant if own_plant is not None else TransferFunctionPlant.from_arm(arm_model)
    limits = read_limits(root.table("limits", None))
    objective = read_objective(root.table("objective", None))
    constrained = limits.any or objective != "energy"
    inv = root.table("inversion")
    tf = inv.number("tf", None if objective == "time" else MISSING, positive=True)
    plan = OutputPlan(
        tf=tf if tf is not None else 1.0,  # placeholder: the search sets it
        yf=inv.number("yf"),
        n_initial=inv.integer("n_initial", 4, minimum=0),
        n_final=inv.integer("n_final", 6, minimum=1),
        coefficients=inv.integer("coefficients", None, minimum=1),
        # constrained plans default to "finite": with "laplace" the torque is cut at tf, and an
        # optimized plan's torque need not be small there (5-15% of the peak seen), which the cut
        # turns into residual vibration
        cancellation=inv.string("cancellation", "finite" if constrained else "laplace", choices=CANCELLATION_FORMS),
        # "torque" is the paper's (20); under limits plans get short and its output error from rest
        # shows (0.65 mm at 1.83 s with p = 24), so constrained designs default to "rest"
        initial_conditions=inv.string("initial_conditions", "rest" if constrained else "torque",
                                      choices=INITIAL_CONDITIONS),
    )
    method = inv.string("method", "cvxpy" if constrained else "analytic",
                        choices=tuple(dict.fromkeys((*BACKENDS, *LIMITED_METHODS))))
    basis = inv.string("basis", "polynomial", choices=BASES)
    degree = inv.integer("spline_degree", 7, minimum=1)
    precondition_given = inv.has("precondition")
    precondition = inv.boolean("precondition", True)
    inv.finish()
    if constrained and precondition_given:
        raise InvalidInputError("inversion.precondition", "applies to designs without [limits] and with the "
                                                          "'energy' objective (the limited programs are posed in the "
                                                          "coefficients directly); remove the key")
    if basis == "spline" and plan.coefficients is None:
        raise InvalidInputError("inversion.coefficients", "a spline output needs coefficients (p = pieces + "
                                                          "spline_degree), e.g. 40")
    plan = OutputPlan(**{**plan.__dict__, "basis": basis, "spline_degree": degree})
    if constrained and method not in LIMITED_METHODS:
        raise InvalidInputError("inversion.method", f"limits and the objectives 'peak'/'time' need one of "
                                                    f"{', '.join(LIMITED_METHODS)}, got {method!r}")
    if not constrained and method not in BACKENDS:
        raise InvalidInputError("inversion.method", f"{method!r} solves designs under [limits] only; without limits "
                                                    f"use one of {', '.join(BACKENDS)}")
    if objective == "time" and not limits.any:
        raise InvalidInputError("objective.kind", "'time' needs at least one entry in [limits]")
    cl = root.table("closed_loop", None)
    closed = None
    if cl is not None:
        closed = dict(kp=cl.number("kp", 4.0, nonnegative=True), kv=cl.number("kv", 0.33, nonnegative=True),
                      duration=cl.number("duration", None, positive=True))
        closed["models"] = cl.strings("models", ["nonlinear", "linear"], choices=MODELS)
        cl.finish()
        if closed["duration"] is not None and objective != "time" and closed["duration"] < plan.tf:
            raise InvalidInputError(cl.key("duration"), f"must be >= inversion.tf = {plan.tf}, got {closed['duration']}")

    evaluate_req = read_evaluate(root.table("evaluate", None), arm_model, "plan")
    design = None
    if constrained:
        design = design_with_limits(plant, plan, limits, objective, method, arm=arm_model)
        result = design.result
        plan = result.spec.plan
    else:
        result = stable_inversion(plant, plan, method, options={"precondition": precondition})
    if closed is not None and closed["duration"] is None:
        closed["duration"] = plan.tf + 1.0
    summary = {
        "warnings": [],
        "status": result.status.value,
        "method": method,
        "tf": plan.tf,
        "yf": plan.yf,
        "coefficients": result.coefficients.tolist(),
        "peak_torque": result.peak_torque,
        "cancellation_residual": result.cancellation_residual,
        "condition_number": result.condition_number,
        "solve_time_s": result.solve_time_s,
        "cancellation": plan.cancellation,
        "initial_conditions": plan.initial_conditions,
        "n_initial": plan.n_initial,
        "n_final": plan.n_final,
        "p": result.spec.p,
        "peak_time_s": result.peak_time,
        "energy": result.energy if np.isfinite(result.energy) else None,
        "torque_at_tf": result.torque_at_tf,
        "backend_status": result.backend_status,
        "constraint_violation": result.constraint_violation,
        "torque_amplification": result.torque_amplification,
        "plant": plant.describe(),
        "objective": objective,
        "basis": basis,
        "plan": result.plan_record(),
    }
    if result.reason is not None:
        summary["reason"] = result.reason
    if result.torque_divergence is not None:
        summary["torque_divergence"] = result.torque_divergence
    if not constrained:
        summary["precondition"] = precondition
    if basis == "polynomial":
        summary["monomial_error"] = result.monomial_error()
        if summary["monomial_error"] > MONOMIAL_TOLERANCE:
            add_warning(summary, f"the monomial coefficients, evaluated in double precision, miss the boundary "
                                 f"conditions by {summary['monomial_error']:.2g} of |yf| (scaled derivatives "
                                 f"|y^(k)| tf^k): rebuild y_d from 'plan' (Legendre basis) instead")
    if basis == "spline":  # "coefficients" are then the B-spline coefficients on these knots
        summary["spline_degree"] = degree
        summary["knots_s"] = (result.program.knots * plan.tf).tolist()
    if design is not None:
        summary.update({
            "limits": limits.as_dict(),
            "achieved": design.worst,
            "limit_violations": design.violations,
            "limit_report": design.limit_report,
            "limit_iterations": design.iterations,
            "constraint_points": design.constraint_points,
            "design_time_s": design.solve_time_s,
        })
        if design.bracket is not None:
            summary["bracket"] = list(design.bracket)
    diverges = plan.cancellation == "printed"
    if not diverges:
        t_stop = result.sample_times(1000.0)[-1]
        res = mismatch_residuals(result, t_stop, plan.yf, base=arm_model, detail=True)
        summary["residual_vibration"] = {k: r.vibration for k, r in res.items()}
        summary["residual_offset"] = {k: r.offset for k, r in res.items()}
        summary["residual_model"] = "linear arm model, [arm] parameters scaled per case; window 2 s after the torque"
    t = result.sample_times(1000.0)
    if closed is not None and not diverges:
        t = np.linspace(0.0, max(closed["duration"], t[-1]), int(round(max(closed["duration"], t[-1]) * 1000)) + 1)
    columns = {"t": t, "y_d": result.output(t), "tau": result.torque(t)}
    if not diverges:
        y_lin = simulate_plant(plant, result, t)
        columns["y_plant"] = y_lin
        summary["plant_tracking_error_max"] = float(np.max(np.abs(y_lin - columns["y_d"])))
    tracking = {}
    if closed is not None and not diverges:
        arm = arm_model
        for m in closed["models"]:
            try:
                tracking[m] = reference_tracking(result, arm, kp=closed["kp"], kv=closed["kv"], model=m,
                                                 duration=t[-1])
            except SimulationDivergedError as exc:
                models = list(closed["models"])
                return diverged_output(exc, {**summary, "design_status": result.status.value, "diverged_model": m,
                                             "models_not_run": models[models.index(m) + 1:]})
        columns["theta_d"] = next(iter(tracking.values())).theta_d
        for m, tr in tracking.items():
            columns[f"y_{m}"] = tr.sim.tip
            columns[f"theta_{m}"] = tr.sim.theta
            columns[f"eta1_{m}"] = tr.sim.eta1
            columns[f"tau_applied_{m}"] = tr.sim.tau
        summary["closed_loop"] = {m: {"max_tracking_error": tr.max_tracking_error, "final_error": tr.final_error,
                                      "residual_vibration": tr.residual_vibration,
                                      "max_tip_deflection": float(np.max(np.abs(tr.sim.eta1))),
                                      "peak_applied_torque": float(np.max(np.abs(tr.sim.tau)))}
                                  for m, tr in tracking.items()}
        summary["closed_loop"]["kp"] = closed["kp"]
        summary["closed_loop"]["kv"] = closed["kv"]
    # the small-deflection validity check, on the arm simulations this run makes: the closed loop
    # (every model), else the open-loop linear arm when the plant is the arm's own model; a
    # num/den plant without a closed loop (and the printed form) simulates no arm: null
    deflection, deflection_src = None, None
    if tracking:
        deflection = max(float(np.max(np.abs(tr.sim.eta1))) for tr in tracking.values())
        deflection_src = "closed_loop"
    elif plant_is_arm and not diverges:
        deflection = float(np.max(np.abs(simulate_arm_deflection(arm_model, result, t))))
        deflection_src = "open_loop_linear_arm"
    summary["deflection_source"] = deflection_src
    if deflection is None:
        summary.update({"max_deflection_m": None, "deflection_ratio": None})
    else:
        fields, warns = deflection_fields(deflection, arm_params.link_length)
        summary.update(fields)
        add_warning(summary, *warns)

    extra = {}
    if evaluate_req is not None and diverges:
        summary["evaluation"] = {"status": "skipped", "reason": "the printed form's torque diverges: nothing to run"}
        add_warning(summary, "[evaluate] was not run: the printed form's torque diverges")
    if evaluate_req is not None and not diverges:
        kp, kv = (closed["kp"], closed["kv"]) if closed is not None else (4.0, 0.33)
        extra = run_evaluation(evaluate_req, result, summary, {
            "kind": "reference tracking (planned torque + sampled joint PD on the encoder)", "kp": kp, "kv": kv,
            "velocity_filter_hz": evaluate_req.velocity_filter_hz}, planning_arm=arm_model, kp=kp, kv=kv,
            velocity_filter_hz=evaluate_req.velocity_filter_hz)

    def figures(d: Path):
        if tracking:
            plot_inversion(d, result, tracking)
        else:
            plot_torque_only(d, result)

    return SolveOutput(summary=summary, columns=columns, figures=figures, extra_tables=extra)
