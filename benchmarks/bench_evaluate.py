"""Benchmark: a 5 s evaluation run (nonlinear arm with 4 residual modes, a 1 kHz sampled LQR law
with a Kalman observer) against the same run on the two-mode design model, in one process.

Run: ``python benchmarks/bench_evaluate.py [--repeat N]``. Prints wall times on this machine and
their ratio (no timed assertions). The issue's aim: the residual-mode run within 2 s.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from flexopt import FlexibleArm
from flexopt.evaluate import EvaluationPlant, Sensing, StateFeedback, evaluate, evaluation_arm
from flexopt.pathfollow.lqr import LQRWeights, lqr_gain


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    design = FlexibleArm()
    K = lqr_gain(design.A, design.B, LQRWeights.eq30(design)).K
    sensing = Sensing(observer="kalman", encoder_counts=8192, tip_noise_m=1e-5)
    arms = {"design model (baseline)": design, "evaluation arm, 4 residual modes": evaluation_arm(design)}
    times = {k: [] for k in arms}
    for _ in range(args.repeat):
        for name, arm in arms.items():
            x0 = np.zeros(arm.n_x)
            x0[arm.n_q] = 0.05
            t0 = time.perf_counter()
            r = evaluate(StateFeedback(K), EvaluationPlant(arm, sensing=sensing, model="nonlinear"), 5.0,
                         design_arm=design, x0=x0)
            times[name].append(time.perf_counter() - t0)
            assert np.all(np.isfinite(r.y))
    med = {k: statistics.median(v) for k, v in times.items()}
    base = med["design model (baseline)"]
    print(f"5 s nonlinear evaluation, 1 kHz LQR + Kalman, median of {args.repeat}:")
    for k, v in med.items():
        print(f"  {k:34s} {v * 1e3:8.1f} ms   ratio {v / base:5.2f}")


if __name__ == "__main__":
    main()
