"""``[direct]`` problem files: parse, design, verify, simulate, report.

Keys (docs/guide/direct.md; the generated table in docs/reference/problem-files.md)::

    [plant]     (optional) preset = "ist" or num = [...], den = [...]; default: the [arm]'s own model
    [arm]       (optional) see flexopt.io.problem.read_arm; base of the robust models and mismatch cases
    [direct]    yf, samples = 200, tf (required unless objective time), method = "cvxpy" | "casadi" | "ipopt",
                time_tol = 1e-4, verify_factor = 10, residual_window = 2.0
    [limits]    torque, torque_rate, tip_deflection, joint_speed (each optional)
    [objective] kind = "energy" | "peak" | "time"
    [robust]    ei = [0.95, 1.05], rho_a = [...] (factors, one at a time), max_residual (m, optional)
    [evaluate]  (optional) the program open loop on an evaluation plant (flexopt.evaluate.problem)

``summary.json`` reports ``max_deflection_m``, the largest tip deflection ``|eta1|`` of the designed
torque applied from rest (exact simulation on ``[0, tf + 1 s]``, sampled at 10 kHz), and
``deflection_ratio`` (over the link length), with a ``warnings`` entry above 5 %
(:mod:`flexopt.validity`). ``deflection_model`` says where it was simulated: the design model, or,
for a ``[plant]`` transfer function (which has no ``eta1`` output), the linear model of the ``[arm]``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flexopt.arm import FlexibleArm
from flexopt.direct.solve import METHODS, direct_design
from flexopt.direct.spec import DirectSpec, RobustSet
from flexopt.errors import InvalidInputError, NoSolutionError
from flexopt.evaluate.problem import read_evaluate, run_evaluation
from flexopt.io.plant import read_plant_table
from flexopt.io.problem import TableReader, read_header
from flexopt.io.results import SolveOutput
from flexopt.limits import read_limits, read_objective
from flexopt.modal import ModalModel, simulate_pc
from flexopt.plant import TransferFunctionPlant
from flexopt.plotting import figure, save
from flexopt.robustness import MISMATCH_CASES, mismatch_residuals, residual
from flexopt.validity import add_warning, deflection_fields

__all__ = ["run", "read_robust"]

_TABLES = ("plant", "direct", "limits", "objective", "robust", "evaluate")


def read_robust(table: TableReader | None) -> RobustSet | None:
    """``[robust]``: ``ei`` and ``rho_a`` factor lists (one at a time), ``max_residual`` [m]."""
    if table is None:
        return None
    ei = table.numbers("ei", [], positive=True)
    rho = table.numbers("rho_a", [], positive=True)
    mr = table.number("max_residual", None, positive=True)
    table.finish()
    if not [v for v in ei + rho if v != 1.0]:
        raise InvalidInputError(table.key("ei"), "give at least one factor != 1 in ei or rho_a")
    return RobustSet.from_factors(ei, rho, mr)


def _read_plant(table: TableReader | None, arm: FlexibleArm):
    """The design plant: the [arm] model itself unless [plant] gives num/den (tip output only)."""
    plant = read_plant_table(table)
    return plant if plant is not None else arm


#: sampling of the deflection check [Hz]: the 37 Hz second mode's peak is missed by < 1e-4 (relative)
DEFLECTION_RATE_HZ = 10_000.0


def max_deflection(res, arm: FlexibleArm) -> tuple[float, str]:
    """Largest ``|eta1|`` [m] of the design's torque from rest on ``[0, tf + 1 s]``, and where it was simulated."""
    if "eta1" in res.model.outputs:
        model, where = res.model, "design model"
    else:
        model = ModalModel.from_arm(arm)
        where = f"arm:{arm.params.name} (linear; the [plant] transfer function has no eta1 output)"
    end = res.tf + 1.0
    t = np.linspace(0.0, end, int(math.ceil(end * DEFLECTION_RATE_HZ)) + 1)
    eta1 = simulate_pc(model, res.edges, res.values, t, ("eta1",))["eta1"]
    return float(np.max(np.abs(eta1))), where


def run(doc: dict, source: Path) -> SolveOutput:
    root, arm_model = read_header(doc, _TABLES)
    arm_params = arm_model.params
    evaluate_req = read_evaluate(root.table("evaluate", None), arm_model, "direct")
    plant = _read_plant(root.table("plant", None), arm_model)
    limits = read_limits(root.table("limits", None))
    kind = read_objective(root.table("objective", None))
    robust = read_robust(root.table("robust", None))
    d = root.table("direct")
    yf = d.number("yf")
    samples = d.integer("samples", 200, minimum=4, maximum=20000)
    tf = d.number("tf", None, positive=True)
    method = d.string("method", "cvxpy", choices=tuple(METHODS))
    time_tol = d.number("time_tol", 1e-4, minimum=1e-9, maximum=0.1)
    verify_factor = d.integer("verify_factor", 10, minimum=10)
    window = d.number("residual_window", 2.0, positive=True)
    d.finish()
    spec = DirectSpec(yf=yf, samples=samples, tf=tf, limits=limits, objective=kind, robust=robust,
                      time_tol=time_tol, verify_factor=verify_factor)
    base = {"title": doc.get("title"), "objective": kind, "method": method, "samples": samples, "yf": yf,
            "limits": limits.as_dict(),
            "plant": plant.describe() if isinstance(plant, TransferFunctionPlant) else f"arm:{arm_params.name}"}
    try:
        res = direct_design(plant, spec, method, arm=arm_params)
    except NoSolutionError as exc:
        summary = {**base, "status": str(exc.status or "infeasible"), "message": str(exc),
                   "rigid_bound_s": exc.bound, "tf": tf}
        return SolveOutput(summary=summary, exit_code=3)
    cases = dict(MISMATCH_CASES)
    if robust is not None:
        cases.update(robust.case_names())
    resid = mismatch_residuals(res, res.tf, yf, base=arm_model, cases=cases, window=window, detail=True)
    nominal_design = residual(res, res.tf, res.model, yf, window)
    deflection_m, deflection_model = max_deflection(res, arm_model)
    deflection, deflection_warnings = deflection_fields(deflection_m, arm_params.link_length)
    summary = {
        **base,
        "status": res.status.value,
        "tf": res.tf,
        "bracket": list(res.bracket) if res.bracket is not None else None,
        "rigid_bound_s": res.rigid_bound,
        "peak_torque": res.peak_torque,
        "energy": res.energy,
        "max_torque_rate": res.max_rate,
        "limit_violations": res.limit_violations,
        "limit_report": res.limit_violations,  # the key every design family's summary has
        "residual_vibration": {k: r.vibration for k, r in resid.items()},
        "residual_offset": {k: r.offset for k, r in resid.items()},
        "residual_design_model": nominal_design.vibration,
        "terminal_error": res.terminal_error,
        "robust": None if robust is None else {"models": [list(m) for m in robust.models],
                                               "max_residual": robust.max_residual},
        "solve_time_s": res.solve_time_s,
        "n_solves": res.n_solves,
        "refinements": res.refinements,
        "backend_status": res.backend_status,
        "rate_definition": "largest jump per sample (from 0 at t=0 and back to 0 at tf included) / sample period",
        **deflection,
        "deflection_model": deflection_model,
        "warnings": [],
    }
    add_warning(summary, *deflection_warnings)
    t = res.sample_times(1000.0, after=1.0)
    names = [n for n in ("tip", "eta1", "theta_dot") if n in res.model.outputs]
    ys = res.simulate(t, names)
    columns = {"t": t, "tau": res.torque(t), "y": ys["tip"]}
    for n in names[1:]:
        columns[n] = ys[n]

    def figures(directory: Path):
        fig, ax = figure(2, 1, sharex=True)
        ax[0].step(res.edges, np.append(res.values, 0.0), where="post")
        ax[0].set_ylabel("torque [N m]")
        ax[1].plot(t, ys["tip"])
        ax[1].axhline(yf, color="k", lw=0.5)
        ax[1].set_ylabel("tip [m]")
        ax[1].set_xlabel("t [s]")
        ax[0].set_title(f"direct design, {kind}, tf = {res.tf:.4f} s")
        save(fig, directory / "direct.png")

    extra = run_evaluation(evaluate_req, res, summary, {
        "kind": "open loop (the zero-order-hold program, exact mean torque per integration step)"})
    return SolveOutput(summary=summary, columns=columns, figures=figures, extra_tables=extra)
