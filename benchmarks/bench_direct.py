"""Benchmark and comparison table for the minimum-time task (yf = -0.35 m, |tau| <= 6.139e-3 N m).

Run: ``python benchmarks/bench_direct.py [--repeat N] [--no-table]``. Everything is measured in
this run: the whole minimum-time search and one direct program (energy at tf = 2.0 s) per backend,
with the ratio to python-control's collocation (N = 40) on the same task and the number of LPs each
search solved; then one row per design with tf, peak torque, residual vibration (nominal and EI/rhoA
+-5%, exact simulation on the IST arm's linear model) and solve time. No timed assertions anywhere;
BLAS on one thread (as ``flexopt bench``), the load average printed.
"""

from __future__ import annotations

import argparse
import time

import numpy  # noqa: F401  (loaded before the BLAS limit in main, so that it reaches numpy's BLAS)
import scipy.linalg  # noqa: F401

from flexopt.arm import FlexibleArm
from flexopt.bench import median_time, run_one_blas_thread
from flexopt.baselines import collocation_design, flatness_min_time, shaped_bang_bang
from flexopt.direct import DirectSpec, RobustSet, direct_design
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.limits import Limits
from flexopt.plant import TransferFunctionPlant
from flexopt.robustness import mismatch_residuals
from flexopt.studies.min_time import PRINTED

YF, TAU = -0.35, 6.139e-3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    print(run_one_blas_thread(lambda: run(args))[1])


def run(args) -> None:
    arm = FlexibleArm()
    lim = Limits(torque=TAU)
    t_coll, coll = median_time(lambda: collocation_design(arm, YF, TAU, tf=1.65, n_points=40), 1)
    print(f"python-control collocation (N = 40, tf = 1.65 s): {t_coll:.2f} s, success={coll.info['success']}")
    spec_time = DirectSpec(yf=YF, samples=200, limits=lim, objective="time")
    spec_one = DirectSpec(yf=YF, samples=200, tf=2.0, limits=lim, objective="energy")
    print(f"direct program, median of {args.repeat} (ratio = time / collocation solve):")
    for method in ("cvxpy", "casadi", "dense", "ipopt"):
        if method != "ipopt":
            t_min, r = median_time(lambda: direct_design(PRINTED, spec_time, method), args.repeat)
            print(f"  {method:7s} minimum-time search {t_min * 1e3:8.1f} ms (x{t_min / t_coll:.4f}), "
                  f"{r.n_solves} LPs, tf = {r.tf:.5f} s, bracket [{r.bracket[0]:.5f}, {r.bracket[1]:.5f}]")
        t_one, _ = median_time(lambda: direct_design(PRINTED, spec_one, method), args.repeat)
        print(f"  {method:7s} one energy QP (tf = 2 s)  {t_one * 1e3:8.1f} ms (x{t_one / t_coll:.4f})")
    if args.no_table:
        return
    own = TransferFunctionPlant.from_arm(arm)
    rows = []

    def row(name, design_on, tf, peak, torque, solve):
        res = mismatch_residuals(torque, tf, YF)
        rows.append((name, design_on, tf, peak, res, solve))

    t0 = time.perf_counter()
    ex = stable_inversion(PRINTED, OutputPlan(tf=2.7, yf=YF))
    row("exact case (stable inversion, p = 12)", "eq.(17)", 2.7, ex.peak_torque, ex, time.perf_counter() - t0)
    t0 = time.perf_counter()
    ex2 = stable_inversion(own, OutputPlan(tf=2.7, yf=YF))
    row("exact case (stable inversion, p = 12)", "arm TF", 2.7, ex2.peak_torque, ex2, time.perf_counter() - t0)
    for plant, label in ((PRINTED, "eq.(17)"), (arm, "arm")):
        r = direct_design(plant, spec_time)
        row("direct, minimum time (200 samples)", label, r.tf, r.peak_torque, r, r.solve_time_s)
    for rs, label in ((RobustSet.from_factors(ei=(0.95, 1.05)), "robust: rest at EI x{0.95,1,1.05}"),
                      (RobustSet.from_factors(ei=(0.95, 1.05), rho_a=(0.95, 1.05), max_residual=2e-6),
                       "robust: <= 2 um at EI, rhoA +-5%")):
        r = direct_design(arm, DirectSpec(yf=YF, samples=200, limits=lim, objective="time", robust=rs))
        row("direct " + label, "arm", r.tf, r.peak_torque, r, r.solve_time_s)
    r = flatness_min_time(arm, YF, TAU, lo=2.7, hi=3.1)
    row("flatness (python-control, minimal basis)", "arm", r.tf, r.peak_torque, r, r.solve_time_s)
    for kind in ("zv", "zvd"):
        r = shaped_bang_bang(arm, YF, TAU, kind)
        row(r.name + " on rigid bang-bang", "arm", r.tf, r.peak_torque, r, r.solve_time_s)
    row(coll.name + (" success" if coll.info["success"] else " FAILED"), "arm", coll.tf, coll.peak_torque, coll,
        coll.solve_time_s)
    print()
    print("| design | designed on | tf [s] | peak [mN m] | nominal [m] | EI-5% | EI+5% | rhoA-5% | rhoA+5% | solve [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, on, tf, peak, res, solve in rows:
        cells = " | ".join(f"{res[k]:.2g}" for k in ("nominal", "EI-5%", "EI+5%", "rhoA-5%", "rhoA+5%"))
        print(f"| {name} | {on} | {tf:.4f} | {peak * 1e3:.4f} | {cells} | {solve:.3f} |")
    print("\nresiduals: max |elastic tip motion| over 2 s after tf on the IST arm's linear model (scaled "
          "for the mismatch cases); polynomial/spline output-planning rows: see the inversion benchmark")


if __name__ == "__main__":
    main()
