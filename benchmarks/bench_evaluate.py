"""Benchmark: the evaluation runner. (1) A 5 s evaluation run (nonlinear arm with 4 residual modes, a
1 kHz sampled LQR law with a Kalman observer) against the same run on the two-mode design model.
(2) Its two routes on the Monte Carlo's runs: the compiled route (``evaluate(route="compiled")``, the
default where the controller has a compiled law) against the per-sample Python route
(``route="python"``), interleaved in one process.

Run: ``python benchmarks/bench_evaluate.py [--repeat N] [--part residual|routes|both]``. Prints wall
times on this machine and their ratios (no timed assertions), with the load average.

Part (2) runs the Monte Carlo study's controllers as designed by
:func:`flexopt.studies.montecarlo.design_controllers` (reference tracking 5 s, path following 5 s, the
MPC and its robust option 2 s) on the nominal arm's evaluation plant in two set-ups: the study's
laboratory plant (:class:`~flexopt.evaluate.LabSetup`: 4 appended modes, damping 0.005, 200 Hz
amplifier, viscous and Coulomb friction, 2^20-count encoder, 10 um tip noise, Kalman filter) and the
``[evaluate]`` tables of ``problems/mpc_path_following.toml`` (4 appended modes, damping 0.01, 200 Hz
amplifier, no friction, the same sensing), each with the study's torque limit (0.2 N m for the MPCs,
none for the others). Per run it reports the loop's time per sample (the runner's ``wall_time_s``:
the sampled loop and, on the compiled route, the law's tables) and the whole call (the interval's
build, the feedforward tables and the metrics included), medians over the repetitions. The two
routes' outputs must be equal bit for bit (it raises otherwise).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
import tomllib
from pathlib import Path

import numpy as np
import scipy.linalg  # noqa: F401  (loaded before the BLAS limit, so that it reaches scipy's BLAS)

from flexopt import FlexibleArm
from flexopt.bench import run_one_blas_thread
from flexopt.evaluate import (DEFAULT_VELOCITY_FILTER_HZ, EvaluationPlant, JointPDTracking, PathFollowingSampled,
                              Sensing, StateFeedback, evaluate, evaluation_arm)
from flexopt.evaluate.problem import read_evaluate
from flexopt.io.problem import TableReader
from flexopt.mpc import FastMPC, MPCSampled
from flexopt.pathfollow.lqr import LQRWeights, lqr_gain
from flexopt.studies import montecarlo as mc

PROBLEM = Path(__file__).resolve().parents[1] / "problems" / "mpc_path_following.toml"
#: the outputs that must agree bit for bit between the routes
_SIGNALS = ("y", "tau_cmd", "tau", "theta_meas", "y_meas", "x", "y_ref")


def residual_modes(repeat: int) -> None:
    design = FlexibleArm()
    K = lqr_gain(design.A, design.B, LQRWeights.eq30(design)).K
    sensing = Sensing(observer="kalman", encoder_counts=8192, tip_noise_m=1e-5)
    arms = {"design model (baseline)": design, "evaluation arm, 4 residual modes": evaluation_arm(design)}
    times = {k: [] for k in arms}
    for _ in range(repeat):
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
    print(f"5 s nonlinear evaluation, 1 kHz LQR + Kalman, median of {repeat}:")
    for k, v in med.items():
        print(f"  {k:34s} {v * 1e3:8.1f} ms   ratio {v / base:5.2f}")


def _problem_plant() -> EvaluationPlant:
    """The evaluation plant of the MPC problem file's ``[evaluate]`` tables."""
    data = tomllib.loads(PROBLEM.read_text())
    return read_evaluate(TableReader(data["evaluate"], "evaluate"), FlexibleArm(), "path").plant


def _controllers(d: mc.Designs) -> dict:
    """name -> (factory of a fresh controller, duration [s], torque limit), as the study runs them."""
    c = d.config
    f = d.plan.torque_function()
    ref = mc.tracking_reference(d.plan, c.tracking_duration)

    def mpc(robust):
        return lambda: MPCSampled(d.mpc_design, FastMPC(d.mpc_design, robust=robust), d.mpc_initial_plan,
                                  y_final=mc.MPC_SHOWCASE["yf"])

    return {
        "tracking": (lambda: JointPDTracking(f.scalar, d.plan.yf, d.plan.output, ref, **mc.TRACKING_PD,
                                             velocity_filter_hz=DEFAULT_VELOCITY_FILTER_HZ, torque_array=f),
                     c.tracking_duration, mc.TORQUE_LIMITS["tracking"]),
        "path": (lambda: PathFollowingSampled(d.path_controller, FlexibleArm()), c.path_duration,
                 mc.TORQUE_LIMITS["path"]),
        "mpc": (mpc(mc.MPC_ROBUST["mpc"]), c.mpc_duration, mc.TORQUE_LIMITS["mpc"]),
        "mpc_robust": (mpc(mc.MPC_ROBUST["mpc_robust"]), c.mpc_duration, mc.TORQUE_LIMITS["mpc_robust"]),
    }


def routes(repeat: int) -> None:
    t0 = time.perf_counter()
    d = mc.design_controllers(dataclasses.replace(mc.FULL, plant="evaluation"))
    print(f"designs (Monte Carlo, FULL durations) {time.perf_counter() - t0:.1f} s")
    problem = _problem_plant()
    nominal = FlexibleArm()
    header = (f"  {'controller':<10} {'plant':<8} {'samples':>7} | {'loop per sample [us]':^30} | "
              f"{'whole call [ms]':^30}")
    print(f"the compiled route against the per-sample Python route, medians of {repeat} interleaved runs each:")
    print(header)
    print(f"  {'':<10} {'':<8} {'':>7} | {'python':>9} {'compiled':>9} {'ratio':>9} | {'python':>9} {'compiled':>9} "
          f"{'ratio':>9}")
    for name, (make, duration, limit) in _controllers(d).items():
        plants = {"lab": d.config.lab.plant(nominal, torque_limit=limit, model=d.config.model),
                  "problem": dataclasses.replace(problem, actuator=dataclasses.replace(problem.actuator,
                                                                                       torque_limit=limit))}
        for pname, plant in plants.items():
            runs = {"python": [], "compiled": []}
            last = {}
            evaluate(make(), plant, 0.1, design_arm=nominal)  # warm-up (first builds)
            for _ in range(repeat):
                for route in runs:
                    ctl = make()
                    t1 = time.perf_counter()
                    ev = evaluate(ctl, plant, duration, design_arm=nominal, route=route)
                    runs[route].append((time.perf_counter() - t1, ev.wall_time_s / ev.t.size))
                    last[route] = ev
            a, b = last["python"], last["compiled"]
            bad = [k for k in _SIGNALS if not np.array_equal(getattr(a, k), getattr(b, k))]
            if bad or a.metrics != b.metrics:
                raise AssertionError(f"{name} on {pname}: the routes differ in {bad or 'the metrics'}")
            med = {r: [statistics.median(x[i] for x in v) for i in (0, 1)] for r, v in runs.items()}
            (cp, lp), (cc, lc) = med["python"], med["compiled"]
            print(f"  {name:<10} {pname:<8} {a.t.size:>7} | {lp * 1e6:9.1f} {lc * 1e6:9.1f} {lp / lc:9.2f} | "
                  f"{cp * 1e3:9.1f} {cc * 1e3:9.1f} {cp / cc:9.2f}")
    print("  (outputs equal bit for bit on every row)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--part", choices=("residual", "routes", "both"), default="both")
    args = ap.parse_args()

    def run():
        if args.part in ("residual", "both"):
            residual_modes(args.repeat)
        if args.part in ("routes", "both"):
            routes(args.repeat)

    print(run_one_blas_thread(run)[1])


if __name__ == "__main__":
    main()
