"""Minimum time and its baselines for the task of issue 4, every row measured in the same run.

Task: rest-to-rest, ``yf = -0.35`` m, ``|tau| <= 6.139e-3`` N m (the exact case's peak), the
printed eq. (17) plant (or the arm model's own transfer function, where a row says so).
Residual vibration: max elastic tip motion about the rest position over 2 s after the torque
ends, exact simulation on the IST arm's linear model, nominal and EI / rho*A +-5%.
"""

from __future__ import annotations

import time
from pathlib import Path

from flexopt.arm import FlexibleArm
from flexopt.limits import Limits, rigid_time_bound
from flexopt.plant import TransferFunctionPlant

__all__ = ["min_time_table", "write_table", "TASK", "CASES"]

PRINTED = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])
TASK = {"yf": -0.35, "torque": 6.139e-3}
CASES = ("nominal", "EI-5%", "EI+5%", "rhoA-5%", "rhoA+5%")


def min_time_table(fast: bool = False, progress=None) -> list[dict]:
    """Rows: design, designed_on, tf_s, peak_torque, residual per case, solve_time_s, note.

    ``fast`` uses fewer spline coefficients and skips python-control's collocation (slow).
    ``progress`` (optional) is called with each row name before it is computed.
    """
    from flexopt.baselines import collocation_design, flatness_min_time, shaped_bang_bang
    from flexopt.direct import DirectSpec, RobustSet, direct_design
    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.inversion.limited import minimum_time
    from flexopt.robustness import mismatch_residuals

    yf, tau = TASK["yf"], TASK["torque"]
    lim = Limits(torque=tau)
    arm = FlexibleArm()
    rows = []

    def add(name, on, tf, peak, torque, solve, t_stop=None, note=""):
        res = mismatch_residuals(torque, t_stop if t_stop is not None else tf, yf)
        rows.append({"design": name, "designed_on": on, "tf_s": tf, "peak_torque": peak,
                     **{f"residual_{k}": res[k] for k in CASES}, "solve_time_s": solve, "note": note})

    def step(name):
        if progress is not None:
            progress(name)

    step("exact case")
    t0 = time.perf_counter()
    ex = stable_inversion(PRINTED, OutputPlan(tf=2.7, yf=yf))
    add("stable inversion, exact case (paper, p = 12)", "eq.(17)", 2.7, ex.peak_torque, ex,
        time.perf_counter() - t0, note="the paper's design; sets the torque limit")
    for p, basis, label in ((24, "polynomial", "polynomial, p = 24"),
                            (40, "spline", "spline, p = 40 (degree 7)")):
        step(label)
        d = minimum_time(PRINTED, OutputPlan(tf=2.0, yf=yf, coefficients=p, basis=basis, initial_conditions="rest",
                                             cancellation="finite"), lim)
        r = d.result
        add(f"stable inversion, minimum time, {label}", "eq.(17)", r.tf, r.peak_torque, r, d.solve_time_s,
            t_stop=r.sample_times()[-1], note=f"bracket [{d.bracket[0]:.5f}, {d.bracket[1]:.5f}]")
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
    r = flatness_min_time(arm, yf, tau, lo=2.7, hi=3.1)
    add("flatness (python-control flatsys, minimal basis)", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s)
    for kind in ("zv", "zvd"):
        step(kind)
        r = shaped_bang_bang(arm, yf, tau, kind)
        add(f"{r.name} on the rigid bang-bang", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s)
    if not fast:
        step("collocation")
        r = collocation_design(arm, yf, tau, tf=1.65, n_points=40)
        add("python-control optimal (collocation, N = 40)", "arm", r.tf, r.peak_torque, r.torque, r.solve_time_s,
            note="reports " + ("success" if r.info.get("success") else "failure"))
    g = 1.163e10 / 1.307e8
    rows.append({"design": "rigid-body bound 2 sqrt(abs(yf) / (g tau_max))", "designed_on": "rigid",
                 "tf_s": rigid_time_bound(g, yf, tau), "peak_torque": tau,
                 **{f"residual_{k}": float("nan") for k in CASES}, "solve_time_s": 0.0, "note": "no design can be faster"})
    return rows


def write_table(rows: list[dict], directory: Path, name: str = "min_time_table") -> tuple[Path, Path]:
    """Write ``name.csv`` (NaN as an empty cell) and ``name.md`` (residuals in µm, NaN as "–")."""
    import math

    from flexopt.studies.tables import markdown_table, write_rows

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv_path = write_rows(rows, directory / f"{name}.csv", nan="")
    md_path = directory / f"{name}.md"
    fmt = lambda v: "–" if math.isnan(v) else f"{v * 1e6:.3g}"  # noqa: E731
    table = markdown_table(
        ["design", "designed on", "tf [s]", "peak [mN m]", "residual [µm] nominal", "EI −5%", "EI +5%", "ρA −5%",
         "ρA +5%", "solve [s]", "note"],
        ([r["design"], r["designed_on"], f"{r['tf_s']:.4f}", f"{r['peak_torque'] * 1e3:.4f}",
          *(fmt(r[f"residual_{k}"]) for k in CASES), f"{r['solve_time_s']:.3f}", r["note"]] for r in rows))
    md_path.write_text(table + "\n")
    return csv_path, md_path
