"""Analytic against optimized torques on the paper's plant (eq. (17)), yf = -0.35 m.

Rows: the exact case solved by the three methods (they must coincide); the minimum-energy plan
with more coefficients (analytic KKT vs CasADi vs CVXPY); a torque-limited plan at a shorter tf
(the limit is the exact case's computed peak); the minimum-time spline plan. CasADi and CVXPY
solve in the variable preconditioned by the same QR the analytic path uses, so each of them is
also run with ``options={"precondition": False}`` (its own row) on the raw program.

Columns: tf, p, peak torque, energy, ``max_diff_to_analytic`` = ``max |tau - tau_analytic|`` against
the analytic solution of the same problem, ``max_diff_to_exact`` = ``max |tau - tau_150|`` against the
KKT point of the same (double precision) program solved with 150 significant digits (the
program's condition number is ~1e5 .. 1e10 and the KKT matrix squares it: 150 digits leave more
than 100), status, solve time. A row without such a reference (the analytic rows against
themselves; the inequality-constrained plans have no 150-digit solution here) has NaN there:
an empty CSV cell and "–" in the markdown, never a 0 that reads as perfect agreement. Both
differences are maxima over 20001 uniform samples of ``[0, tf)``. The figure overlays the torques.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flexopt.errors import SolverError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.backends import EqualityQP, compress
from flexopt.inversion.limited import design_with_limits, minimum_time
from flexopt.limits import Limits
from flexopt.plotting import figure, save
from flexopt.studies.min_time import PRINTED, TASK, torque_limit
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["analytic_vs_optimized", "write_analytic_vs_optimized", "exact_kkt_solution", "exact_kkt_solution_qp", "COLUMNS", "EXACT_DPS"]

#: CSV columns, in order
COLUMNS = ("problem", "method", "tf_s", "p", "peak_torque", "energy", "max_diff_to_analytic", "solve_time_s",
           "max_diff_to_exact", "status")
#: significant digits of the reference KKT solve
EXACT_DPS = 150
#: the backends' options for the rows on the raw (not preconditioned) program
RAW = {"precondition": False}


def exact_kkt_solution(program, dps: int = EXACT_DPS) -> np.ndarray:
    """The minimiser of ``||R c + r||^2`` s.t. ``A c = b`` of ``program``'s double-precision data,
    solved in ``dps``-digit arithmetic (mpmath LU of the KKT matrix), rounded to doubles.

    ``program`` is an inversion program (``energy_operator``, ``A_eq``, ``b_eq``); its objective is
    first compressed to ``n + 1`` rows (an orthogonal transformation, exact up to double rounding
    of the compressed data, which is part of the program the backends see too).
    """
    R, r = program.energy_operator
    return exact_kkt_solution_qp(compress(EqualityQP(R=R, r=r, A=program.A_eq, b=program.b_eq)), dps)


def exact_kkt_solution_qp(qp: EqualityQP, dps: int = EXACT_DPS) -> np.ndarray:
    """:func:`exact_kkt_solution` of an :class:`~flexopt.inversion.backends.EqualityQP` as given
    (``R^T R`` squares the condition number, ~1e40 on badly scaled plants: 150 digits leave > 100)."""
    import mpmath

    n, m = qp.n, qp.A.shape[0]
    with mpmath.workdps(dps):
        Rm, rm, Am = mpmath.matrix(qp.R.tolist()), mpmath.matrix(qp.r.tolist()), mpmath.matrix(qp.A.tolist())
        H, g = Rm.T * Rm, -(Rm.T * rm)
        K = mpmath.zeros(n + m, n + m)
        for i in range(n):
            for j in range(n):
                K[i, j] = H[i, j]
        for i in range(m):
            for j in range(n):
                K[n + i, j] = K[j, n + i] = Am[i, j]
        sol = mpmath.lu_solve(K, mpmath.matrix([g[k] for k in range(n)] + [float(v) for v in qp.b]))
        return np.array([float(sol[k]) for k in range(n)])


def analytic_vs_optimized(fast: bool = False) -> tuple[list[dict], dict]:
    """Rows of the table (keys :data:`COLUMNS`) and the plans (name -> InversionResult) for the figure."""
    yf = TASK["yf"]
    rows, plans = [], {}
    nan = float("nan")

    def grid(tf):
        return np.linspace(0.0, np.nextafter(tf, 0), 20001)

    def row(problem, method, res, ref=None, solve=None, exact=None):
        t = grid(res.tf)
        tau = res.torque(t)
        diff = float(np.max(np.abs(tau - ref.torque(t)))) if ref is not None else nan
        err = float(np.max(np.abs(tau - res.program.torque(exact, t)))) if exact is not None else nan
        rows.append({"problem": problem, "method": method, "tf_s": res.tf, "p": res.spec.p,
                     "peak_torque": res.peak_torque, "energy": res.energy, "max_diff_to_analytic": diff,
                     "solve_time_s": res.solve_time_s if solve is None else solve, "max_diff_to_exact": err,
                     "status": str(res.status.value)})

    for p, label in ((None, "exact case (21), p = 12"), (20, "minimum energy, p = 20")):
        plan = OutputPlan(tf=2.7, yf=yf, coefficients=p)
        ref = stable_inversion(PRINTED, plan, "analytic")
        exact = exact_kkt_solution(ref.program)
        row(label, "analytic", ref, exact=exact)
        for m in ("casadi", "cvxpy"):
            row(label, m, stable_inversion(PRINTED, plan, m), ref, exact=exact)
        for m in ("casadi", "cvxpy"):
            name = f"{m} (precondition = false)"
            try:
                row(label, name, stable_inversion(PRINTED, plan, m, RAW), ref, exact=exact)
            except SolverError as exc:  # a failure is a row of the table, not a gap in it
                rows.append({"problem": label, "method": name, "tf_s": plan.tf, "p": ref.spec.p, "peak_torque": nan,
                             "energy": nan, "max_diff_to_analytic": nan, "solve_time_s": nan,
                             "max_diff_to_exact": nan, "status": str(exc.status.value)})
        plans[label] = ref
    tau_max = torque_limit()
    lim = Limits(torque=tau_max)
    limited = OutputPlan(tf=2.2, yf=yf, coefficients=20, initial_conditions="rest", cancellation="finite")
    a = design_with_limits(PRINTED, limited, lim, "energy", "cvxpy")
    b = design_with_limits(PRINTED, limited, lim, "energy", "casadi")
    label = f"abs(tau) <= {tau_max:.5g} (exact case's peak), tf = 2.2 s, p = 20"
    row(label, "cvxpy", a.result, solve=a.solve_time_s)
    row(label, "casadi", b.result, a.result, solve=b.solve_time_s)
    plans["torque-limited, tf = 2.2 s"] = a.result
    p, basis = (24, "polynomial") if fast else (40, "spline")
    d = minimum_time(PRINTED, OutputPlan(tf=2.0, yf=yf, coefficients=p, basis=basis, initial_conditions="rest",
                                         cancellation="finite"), lim)
    row(f"minimum time, {basis} p = {p}", "cvxpy", d.result, solve=d.solve_time_s)
    plans[f"minimum time ({basis}), tf = {d.tf:.3f} s"] = d.result
    return rows, plans


def _g(v: float, spec: str) -> str:
    return "–" if math.isnan(v) else format(v, spec)


def write_analytic_vs_optimized(rows, plans, directory) -> list[Path]:
    """Write ``analytic_vs_optimized.csv`` (columns :data:`COLUMNS`, NaN as an empty cell), ``.md``
    (NaN as "–", torques in mN m) and ``.png``; return the three paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_rows(rows, directory / "analytic_vs_optimized.csv", COLUMNS, nan="")
    table = markdown_table(
        ["problem", "method", "status", "tf [s]", "p", "peak [mN m]", "energy [N² m² s]",
         "max abs(tau − tau_ref) [N m]", "max abs(tau − tau_150) [N m]", "solve [s]"],
        ([r["problem"], r["method"], r["status"], f"{r['tf_s']:.4f}", r["p"], _g(r["peak_torque"] * 1e3, ".4f"),
          _g(r["energy"], ".5g"), _g(r["max_diff_to_analytic"], ".2g"), _g(r["max_diff_to_exact"], ".2g"),
          _g(r["solve_time_s"], ".4f")] for r in rows))
    (directory / "analytic_vs_optimized.md").write_text(table + "\n")
    tau_max = torque_limit()
    fig, ax = figure()
    for name, res in plans.items():
        t = np.linspace(0, res.tf * 1.05, 3000)
        ax.plot(t, res.torque(t) * 1e3, label=name)
    ax.axhline(tau_max * 1e3, color="k", lw=0.6, ls=":")
    ax.axhline(-tau_max * 1e3, color="k", lw=0.6, ls=":")
    ax.set(xlabel="t [s]", ylabel="tau [mN m]", title="analytic vs optimized torques (eq. (17), yf = -0.35 m)")
    if plans:
        ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return [directory / "analytic_vs_optimized.csv", directory / "analytic_vs_optimized.md",
            save(fig, directory / "analytic_vs_optimized.png")]
