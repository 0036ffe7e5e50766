"""Analytic against optimized torques on the paper's plant (eq. (17)), yf = -0.35 m.

Rows: the exact case solved by the three methods (they must coincide); the minimum-energy plan
with more coefficients (analytic KKT vs CasADi vs CVXPY); a torque-limited plan at a shorter tf;
the minimum-time spline plan. Columns: tf, p, peak torque, energy, max |tau - tau_analytic| (same
problem), solve time. The figure overlays the torques.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexopt.limits import Limits
from flexopt.studies.min_time import PRINTED, TASK
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["analytic_vs_optimized", "write_analytic_vs_optimized"]


def analytic_vs_optimized(fast: bool = False) -> tuple[list[dict], dict]:
    """Rows of the table and the plans (name -> InversionResult) for the figure."""
    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.inversion.limited import design_with_limits, minimum_time

    yf = TASK["yf"]
    rows, plans = [], {}

    def row(problem, method, res, ref=None, solve=None):
        t = np.linspace(0.0, np.nextafter(res.tf, 0), 20001)
        diff = float(np.max(np.abs(res.torque(t) - ref.torque(t)))) if ref is not None else 0.0
        rows.append({"problem": problem, "method": method, "tf_s": res.tf, "p": res.spec.p,
                     "peak_torque": res.peak_torque, "energy": res.energy, "max_diff_to_analytic": diff,
                     "solve_time_s": res.solve_time_s if solve is None else solve})

    for p, label in ((None, "exact case (21), p = 12"), (20, "minimum energy, p = 20")):
        plan = OutputPlan(tf=2.7, yf=yf, coefficients=p)
        ref = stable_inversion(PRINTED, plan, "analytic")
        row(label, "analytic", ref)
        for m in ("casadi", "cvxpy"):
            row(label, m, stable_inversion(PRINTED, plan, m), ref)
        plans[label] = ref
    lim = Limits(torque=TASK["torque"])
    limited = OutputPlan(tf=2.2, yf=yf, coefficients=20, initial_conditions="rest", cancellation="finite")
    a = design_with_limits(PRINTED, limited, lim, "energy", "cvxpy")
    b = design_with_limits(PRINTED, limited, lim, "energy", "casadi")
    row("abs(tau) <= 6.139e-3, tf = 2.2 s, p = 20", "cvxpy", a.result, solve=a.solve_time_s)
    row("abs(tau) <= 6.139e-3, tf = 2.2 s, p = 20", "casadi", b.result, a.result, solve=b.solve_time_s)
    plans["torque-limited, tf = 2.2 s"] = a.result
    p, basis = (24, "polynomial") if fast else (40, "spline")
    d = minimum_time(PRINTED, OutputPlan(tf=2.0, yf=yf, coefficients=p, basis=basis, initial_conditions="rest",
                                         cancellation="finite"), lim)
    row(f"minimum time, {basis} p = {p}", "cvxpy", d.result, solve=d.solve_time_s)
    plans[f"minimum time ({basis}), tf = {d.tf:.3f} s"] = d.result
    return rows, plans


def write_analytic_vs_optimized(rows, plans, directory) -> list[Path]:
    from flexopt.plotting import figure, save

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_rows(rows, directory / "analytic_vs_optimized.csv")
    table = markdown_table(
        ["problem", "method", "tf [s]", "p", "peak [mN m]", "energy [N² m² s]", "max abs(tau − tau_ref) [N m]",
         "solve [s]"],
        ([r["problem"], r["method"], f"{r['tf_s']:.4f}", r["p"], f"{r['peak_torque'] * 1e3:.4f}", f"{r['energy']:.5g}",
          f"{r['max_diff_to_analytic']:.2g}", f"{r['solve_time_s']:.4f}"] for r in rows))
    (directory / "analytic_vs_optimized.md").write_text(table + "\n")
    fig, ax = figure()
    for name, res in plans.items():
        t = np.linspace(0, res.tf * 1.05, 3000)
        ax.plot(t, res.torque(t) * 1e3, label=name)
    ax.axhline(TASK["torque"] * 1e3, color="k", lw=0.6, ls=":")
    ax.axhline(-TASK["torque"] * 1e3, color="k", lw=0.6, ls=":")
    ax.set(xlabel="t [s]", ylabel="tau [mN m]", title="analytic vs optimized torques (eq. (17), yf = -0.35 m)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return [directory / "analytic_vs_optimized.csv", directory / "analytic_vs_optimized.md",
            save(fig, directory / "analytic_vs_optimized.png")]
