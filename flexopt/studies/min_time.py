"""Minimum time and its baselines, every row measured in the same run.

Task: rest-to-rest, ``yf = -0.35`` m, ``|tau| <=`` the exact case's peak (computed here from the
exact design, :func:`torque_limit`: 6.1388e-3 N m), the printed eq. (17) plant (or the IST arm's
model, where a row says so).

Columns measured alike for every row:

* ``tf_s``: the design's final time (searched minimum, or an input where ``tf_given``);
* ``torque_end_s``: the time after which ``|tau|`` stays below 1e-6 of its peak
  (:func:`flexopt.robustness.torque_end`); later than ``tf`` for the finite cancellation form,
  whose stable tails act after ``tf``;
* ``motion_time_s``: the time after which the tip stays within 1 µm of ``yf`` on the design's own
  model (:func:`flexopt.robustness.motion_time`; ``inf`` when it never does). Rows are ranked by it.
* residual vibration: max elastic tip motion about the rest position over 2 s after the torque
  ends, exact simulation on the IST arm's linear model, nominal and EI / rho*A +-5%.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from flexopt.arm import FlexibleArm
from flexopt.arm.params import EQ17_DENOMINATOR, EQ17_NUMERATOR
from flexopt.baselines import collocation_design, flatness_min_time, shaped_bang_bang
from flexopt.direct import DirectSpec, RobustSet, direct_design
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.limited import minimum_time
from flexopt.limits import Limits, rigid_time_bound
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import MOTION_TOL_M, as_torque, mismatch_residuals, motion_time, torque_end
from flexopt.signals import SmoothTorque
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["min_time_table", "write_table", "exact_case", "torque_limit", "TASK", "CASES", "COLUMNS"]

PRINTED = TransferFunctionPlant(list(EQ17_NUMERATOR), list(EQ17_DENOMINATOR))
#: the task; ``torque`` is the exact case's peak rounded to 4 digits, for labels (the study's limit
#: is the unrounded :func:`torque_limit`)
TASK = {"yf": -0.35, "torque": 6.139e-3}
CASES = ("nominal", "EI-5%", "EI+5%", "rhoA-5%", "rhoA+5%")
#: CSV columns of the table, in order
COLUMNS = ("design", "designed_on", "tf_s", "peak_torque", *(f"residual_{k}" for k in CASES), "solve_time_s", "note",
           "torque_end_s", "motion_time_s", "tf_given")


def exact_case():
    """The paper's exact case on eq. (17): stable inversion, tf = 2.7 s, p = 12 (an InversionResult)."""
    return stable_inversion(PRINTED, OutputPlan(tf=2.7, yf=TASK["yf"]))


def torque_limit() -> float:
    """The study's torque limit [N m]: the exact case's computed peak ``max |tau|``."""
    return float(exact_case().peak_torque)


def _design_torque(result):
    """A stable-inversion result as a torque signal with its whole tail (to e^-40, the program's
    ``tail_length``) for the finite form, cut at ``tf`` otherwise."""
    stop = result.tf + (result.program.tail_length if result.has_tails else 0.0)
    return SmoothTorque(result.torque_function(), stop, (float(result.tf),))


def min_time_table(fast: bool = False, progress=None) -> list[dict]:
    """Rows (keys :data:`COLUMNS`), ranked by ``motion_time_s`` (``inf`` last).

    ``fast`` uses fewer spline coefficients and skips python-control's collocation (slow).
    ``progress`` (optional) is called with each row name before it is computed.
    """
    yf = TASK["yf"]
    arm = FlexibleArm()
    models = {"eq.(17)": PRINTED, "arm": arm}
    rows = []

    def add(name, on, tf, peak, torque, solve, note="", tf_given=False):
        torque = as_torque(torque, t_stop=tf)
        res = mismatch_residuals(torque, torque.t_stop, yf)  # the window starts when the torque stops
        motion = motion_time(torque, models[on], yf)
        if math.isinf(motion):
            note = "; ".join(filter(None, [note, "the tip does not stay within 1 µm of yf on its design model"]))
        rows.append({"design": name, "designed_on": on, "tf_s": tf, "tf_given": tf_given,
                     "torque_end_s": torque_end(torque), "motion_time_s": motion,
                     "peak_torque": peak, **{f"residual_{k}": res[k] for k in CASES}, "solve_time_s": solve,
                     "note": note})

    def step(name):
        if progress is not None:
            progress(name)

    step("exact case")
    t0 = time.perf_counter()
    ex = exact_case()
    tau = float(ex.peak_torque)
    lim = Limits(torque=tau)
    add("stable inversion, exact case (paper, p = 12)", "eq.(17)", 2.7, ex.peak_torque, _design_torque(ex),
        time.perf_counter() - t0, note="the paper's design; its peak is the torque limit", tf_given=True)
    for p, basis, label in ((24, "polynomial", "polynomial, p = 24"),
                            (40, "spline", "spline, p = 40 (degree 7)")):
        step(label)
        d = minimum_time(PRINTED, OutputPlan(tf=2.0, yf=yf, coefficients=p, basis=basis, initial_conditions="rest",
                                             cancellation="finite"), lim)
        r = d.result
        add(f"stable inversion, minimum time, {label}", "eq.(17)", r.tf, r.peak_torque, _design_torque(r),
            d.solve_time_s, note=f"bracket [{d.bracket[0]:.5f}, {d.bracket[1]:.5f}]; torque tails after tf")
    spec = DirectSpec(yf=yf, samples=200, limits=lim, objective="time")
    step("direct")
    r = direct_design(PRINTED, spec)
    add("direct torque, minimum time (200 samples)", "eq.(17)", r.tf, r.peak_torque, r, r.solve_time_s,
        note=f"bracket [{r.bracket[0]:.5f}, {r.bracket[1]:.5f}]")
    for rs, label in ((RobustSet.from_factors(ei=(0.95, 1.05)), "rest at EI x {0.95, 1, 1.05}"),
                      (RobustSet.from_factors(ei=(0.95, 1.05), rho_a=(0.95, 1.05), max_residual=2e-6),
                       "<= 2 um at EI, rhoA +-5%")):
        step(label)
        r = direct_design(arm, DirectSpec(yf=yf, samples=200, limits=lim, objective="time", robust=rs))
        add(f"direct torque, robust: {label}", "arm", r.tf, r.peak_torque, r, r.solve_time_s)
    step("flatness")
    r = flatness_min_time(arm, yf, tau)
    add("flatness (python-control flatsys, minimal basis)", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s,
        note=f"bracket [{r.info['bracket'][0]:.5f}, {r.info['bracket'][1]:.5f}]")
    for kind in ("zv", "zvd"):
        step(kind)
        r = shaped_bang_bang(arm, yf, tau, kind)
        add(f"{r.name} on the rigid bang-bang", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s)
    if not fast:
        step("collocation")
        r = collocation_design(arm, yf, tau, tf=1.65, n_points=40)
        add("python-control optimal (collocation, N = 40)", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s,
            note="reports " + ("success" if r.info.get("success") else "failure"), tf_given=True)
    g = EQ17_NUMERATOR[-1] / EQ17_DENOMINATOR[-3]  # eq. (17)'s rigid gain N(0) / (D(s) / s^2)(0)
    tb = rigid_time_bound(g, yf, tau)
    # the rigid bang-bang's tip, y - yf = -g tau (tb - t)^2 / 2 while braking, enters the band this early
    tm = tb - math.sqrt(2.0 * MOTION_TOL_M / (g * tau))
    rows.append({"design": "rigid-body bound 2 sqrt(abs(yf) / (g tau_max))", "designed_on": "rigid",
                 "tf_s": tb, "tf_given": False, "torque_end_s": tb, "motion_time_s": tm, "peak_torque": tau,
                 **{f"residual_{k}": float("nan") for k in CASES}, "solve_time_s": 0.0,
                 "note": "no design can be faster"})
    rows.sort(key=lambda r: r["motion_time_s"])  # stable: ties keep the order above
    return rows


def _motion(v: float) -> str:
    return "never (leaves 1 µm)" if math.isinf(v) else f"{v:.4f}"


def write_table(rows: list[dict], directory: Path, name: str = "min_time_table") -> tuple[Path, Path]:
    """Write ``name.csv`` (columns :data:`COLUMNS`; NaN as an empty cell, a tip that never settles
    as ``inf``) and ``name.md`` (residuals in µm, NaN as "–", ``inf`` as "never (leaves 1 µm)")."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv_path = write_rows(rows, directory / f"{name}.csv", COLUMNS, nan="")
    md_path = directory / f"{name}.md"
    fmt = lambda v: "–" if math.isnan(v) else f"{v * 1e6:.3g}"  # noqa: E731
    table = markdown_table(
        ["design", "designed on", "tf [s]", "torque ends [s]", "motion time [s]", "peak [mN m]",
         "residual [µm] nominal", "EI −5%", "EI +5%", "ρA −5%", "ρA +5%", "solve [s]", "note"],
        ([r["design"], r["designed_on"], f"{r['tf_s']:.4f}" + (" (tf given)" if r.get("tf_given") else ""),
          f"{r['torque_end_s']:.4f}", _motion(r["motion_time_s"]), f"{r['peak_torque'] * 1e3:.4f}",
          *(fmt(r[f"residual_{k}"]) for k in CASES), f"{r['solve_time_s']:.3f}", r["note"]] for r in rows))
    md_path.write_text(table + "\n")
    return csv_path, md_path
