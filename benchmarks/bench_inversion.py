"""Benchmark: stable inversion solved analytic vs CasADi (IPOPT) vs CVXPY (Clarabel) vs dense (DAQP).

Run: ``python benchmarks/bench_inversion.py [--repeat N] [--no-limits]``. Prints, with ratios
measured in the same run (no timed assertions anywhere; BLAS on one thread, as ``flexopt bench``):

* the exact case of §5.1 (and p = 20): median wall time of the whole ``stable_inversion`` call
  (a new ``tf`` each call, so nothing of the plan is reused; the plant's zeros are refined once per
  numerator) and of the backend solve alone, ratio to the analytic method;
* the torque-limited design (20 coefficients, tf = 2.2 s) per method: a cold call (the first in the
  process: its per-p tables and the dense grid's matrix built, DAQP imported), one call on a new plan in
  a warm process, a sweep over ``tf`` (20 values in [1.9, 3.0] s, every design's program built; every
  4th for the slow methods) and, for ``dense``, a sweep over the limit on one plan (built once,
  re-solved), each as a ratio to python-control's optimal-trajectory solver (collocation, N = 40; its
  first run, the warmed-up second run printed too) on the same task (|tau| <= 6.139e-3 N m, yf = -0.35 m,
  arm model);
* the whole minimum-time search (24 coefficients) per method, with the programs it solved.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy  # noqa: F401  (loaded before the BLAS limit below, so that it reaches numpy's BLAS)
import scipy.linalg  # noqa: F401

from flexopt.bench import run_one_blas_thread
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.plant import TransferFunctionPlant

NUM, DEN = [92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]
PLANT = TransferFunctionPlant(NUM, DEN)


def _median(fun, n):
    ts, out = [], None
    for k in range(n):
        t0 = time.perf_counter()
        out = fun(k)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def exact(repeat: int) -> None:
    for p in (None, 20):
        total, backend = {}, {}
        for method in ("analytic", "casadi", "cvxpy"):
            stable_inversion(PLANT, OutputPlan(tf=2.7, yf=-0.35, coefficients=p), method)  # warm-up (imports)
            tt, tb = [], []
            for k in range(repeat):
                plan = OutputPlan(tf=2.7 + 1e-3 * (k + 1), yf=-0.35, coefficients=p)
                t0 = time.perf_counter()
                res = stable_inversion(PLANT, plan, method)
                tt.append(time.perf_counter() - t0)
                tb.append(res.solve_time_s)
            total[method], backend[method] = statistics.median(tt), statistics.median(tb)
        label = "minimum p = 12 (the linear system (21))" if p is None else f"p = {p} (minimum-energy KKT)"
        print(f"exact case tf = 2.7 s (+1 ms per call), {label}, median of {repeat}:")
        for m in total:
            print(f"  {m:9s} total {total[m] * 1e3:8.2f} ms  (x{total[m] / total['analytic']:6.1f})   "
                  f"backend {backend[m] * 1e3:8.3f} ms  (x{backend[m] / backend['analytic']:8.1f})")
    # a new plant object each call (same coefficients): the zero refinement is not redone
    t_new, _ = _median(lambda k: stable_inversion(TransferFunctionPlant(NUM, DEN), OutputPlan(tf=2.7, yf=-0.35)), repeat)
    print(f"  analytic, a new TransferFunctionPlant each call (p = 12): {t_new * 1e3:.2f} ms")
    # CPU time per call (this process's share of a loaded machine is not counted as its time)
    n = 10 * repeat
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(n):
        stable_inversion(PLANT, OutputPlan(tf=2.7 + 1e-3 * k, yf=-0.35))
    print(f"  analytic (p = 12), {n} calls: {(time.process_time() - c0) / n * 1e3:.2f} ms CPU, "
          f"{(time.perf_counter() - w0) / n * 1e3:.2f} ms wall per call")


def limited(repeat: int) -> None:
    from flexopt.arm import FlexibleArm
    from flexopt.baselines import collocation_design
    from flexopt.inversion.limited import design_with_limits, minimum_time
    from flexopt.limits import Limits

    lim = Limits(torque=6.139e-3)
    arm = FlexibleArm()
    t0 = time.perf_counter()
    collocation_design(arm, -0.35, 6.139e-3, tf=1.65, n_points=40)
    t_coll = time.perf_counter() - t0
    t0 = time.perf_counter()
    collocation_design(arm, -0.35, 6.139e-3, tf=1.65, n_points=40)
    t_warm = time.perf_counter() - t0
    print(f"python-control collocation (N = 40, tf = 1.65 s, same limit): {t_coll:.2f} s (first run, the baseline of "
          f"every ratio below), {t_warm:.2f} s warmed up (ratios against it: x {t_coll / t_warm:.2f} smaller)")

    def plan(tf):
        return OutputPlan(tf=tf, yf=-0.35, coefficients=20, initial_conditions="rest")

    tfs = [1.9 + 1.1 * k / 19 for k in range(20)]  # the tf sweep: 20 values in [1.9, 3.0] s
    search = OutputPlan(tf=2.0, yf=-0.35, coefficients=24, initial_conditions="rest", cancellation="finite")
    for i, method in enumerate(("dense", "cvxpy", "casadi")):
        t0 = time.perf_counter()
        d = design_with_limits(PLANT, plan(2.2 + 1e-4 * (i + 1)), lim, "energy", method)
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        design_with_limits(PLANT, plan(2.2 + 2e-4 * (i + 1)), lim, "energy", method)
        t_one = time.perf_counter() - t0
        sweep = tfs if method == "dense" else tfs[::4]
        ts = []
        for k, tf in enumerate(sweep):
            t0 = time.perf_counter()
            design_with_limits(PLANT, plan(tf + 1e-9 * i), lim, "energy", method)
            ts.append(time.perf_counter() - t0)
        t_tf = statistics.median(ts)
        line = (f"  {method:7s} limited design p = 20: cold {t_cold * 1e3:7.2f} ms (x{t_coll / t_cold:6.0f} faster "
                f"than collocation), one new plan {t_one * 1e3:7.2f} ms (x{t_coll / t_one:6.0f}), tf sweep "
                f"({len(sweep)} values in [1.9, 3.0] s) median {t_tf * 1e3:7.2f} ms (x{t_coll / t_tf:6.0f}), "
                f"max {max(ts) * 1e3:.2f} ms")
        if method == "dense":
            design_with_limits(PLANT, plan(2.2), lim, "energy", method)
            t_lim, _ = _median(lambda k: design_with_limits(PLANT, plan(2.2), Limits(torque=6.139e-3 * (1 + 0.01 * (k + 1))),
                                                            "energy", method), max(repeat, 5))
            line += f", limit sweep {t_lim * 1e3:6.2f} ms (x{t_coll / t_lim:6.0f})"
        print(line + f"; {d.solves} solves")
        t_min, m = _median(lambda k: minimum_time(PLANT, search, lim, method=method),
                           repeat if method == "dense" else 1)
        print(f"          minimum-time search p = 24: {t_min * 1e3:8.1f} ms (x{t_coll / t_min:.0f}), {m.solves} solves "
              f"({len(m.history)} times tried), tf = {m.tf:.5f} s, bracket [{m.bracket[0]:.5f}, {m.bracket[1]:.5f}]"
              + (f" (median of {repeat})" if method == "dense" else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--no-limits", action="store_true")
    args = ap.parse_args()
    def both():
        exact(args.repeat)
        if not args.no_limits:
            limited(args.repeat)

    print(run_one_blas_thread(both)[1])


if __name__ == "__main__":
    main()
