"""Benchmark: the MPC closed loop (:func:`flexopt.mpc.run_mpc`) on its compiled route against the scipy route.

Run: ``python benchmarks/bench_mpc_closedloop.py [--repeat N] [--durations 1 2] [--draws N]``.

* The showcase MPC (:func:`flexopt.studies.montecarlo.showcase_mpc_design`: v_d = 2, umax = 0.2 N m,
  10 ms samples, 2 kHz output) from rest, on the linear and the nonlinear model, over each duration:
  ``simulator = "compiled"`` (the loop between samples compiled once per run, CVODES) and ``"scipy"``
  (DOP853 on the Python law), interleaved in the same process, ``--repeat`` times each; medians of the
  ``run_mpc`` call's wall and CPU time (the controller built before) and the split of a run: integration
  of the sample intervals (``MPCRun.integration_time_s``), the MPC steps (the sum of the steps'
  ``time_s``) and the rest (the compiled route's build, ~7 ms; the path end, the loop's bookkeeping, the
  outputs). The two runs must agree (gamma within
  1e-6 relative, tests/test_mpc_compiled.py's bound; it raises otherwise).
* With ``--draws N``: the Monte Carlo's MPC tasks (``mpc`` and ``mpc_robust``, design plant, FULL
  durations: 2 s on the nonlinear model) on the nominal arm and N drawn arms (seed 0), run as the study
  runs them (:func:`flexopt.studies.montecarlo.run_montecarlo`, one process) with ``StudyConfig.simulator``
  ``"compiled"`` and ``"scipy"``: median wall and CPU seconds per draw, the ratio.

BLAS on one thread (as ``flexopt bench``); the load average is printed. Nothing is asserted on time.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import scipy.linalg  # noqa: F401  (loaded before the BLAS limit below, so that it reaches scipy's BLAS)

from flexopt.bench import run_one_blas_thread
from flexopt.mpc import FastMPC, ReferenceMPC, run_mpc
from flexopt.studies import montecarlo as mc

ROUTES = ("compiled", "scipy")


def _one(design, plan, duration, model, simulator):
    fast = FastMPC(design)  # (built outside the timing: the same on both routes)
    t0, c0 = time.perf_counter(), time.process_time()
    run = run_mpc(design, duration, model, fast=fast, initial_plan=plan, simulator=simulator)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = sum(s.time_s for s in run.steps)
    return run, {"wall": wall, "cpu": cpu, "integration": run.integration_time_s, "steps": steps,
                 "rest": wall - run.integration_time_s - steps}


def closed_loop(durations, repeat: int) -> None:
    design = mc.showcase_mpc_design(max(durations))
    plan = ReferenceMPC(design).plan_at_rest()
    print(f"showcase MPC closed loop, {design.spec.sample_time * 1e3:g} ms samples, 2 kHz output; median of "
          f"{repeat} interleaved runs per route (times in s per run)")
    print(f"  {'run':<16} {'route':<9} {'wall':>7} {'CPU':>7} {'integr.':>8} {'MPC steps':>10} {'rest':>7}   "
          "ratio scipy/compiled")
    for duration in durations:
        for model in ("linear", "nonlinear"):
            _one(design, plan, duration, model, "compiled")  # warm-up (Numba, CasADi, caches)
            rows = {r: [] for r in ROUTES}
            runs = {}
            for _ in range(repeat):
                for route in ROUTES:
                    runs[route], row = _one(design, plan, duration, model, route)
                    rows[route].append(row)
            a, b = runs["scipy"].gamma, runs["compiled"].gamma
            if not np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(a)):
                raise AssertionError(f"{model} {duration} s: the routes' gamma differ by {np.max(np.abs(a - b)):.2e}")
            med = {r: {k: statistics.median(x[k] for x in v) for k in v[0]} for r, v in rows.items()}
            for route in ROUTES:
                m = med[route]
                ratio = "" if route == "compiled" else (
                    f"wall {m['wall'] / med['compiled']['wall']:5.1f}, CPU {m['cpu'] / med['compiled']['cpu']:5.1f}, "
                    f"integration {m['integration'] / med['compiled']['integration']:5.1f}")
                print(f"  {f'{duration:g} s {model}':<16} {route:<9} {m['wall']:7.3f} {m['cpu']:7.3f} "
                      f"{m['integration']:8.3f} {m['steps']:10.3f} {m['rest']:7.3f}   {ratio}")


def montecarlo(draws: int) -> None:
    config = dataclasses.replace(mc.FULL, controllers=("mpc", "mpc_robust"))
    designs = mc.design_controllers(config)
    per = {}
    for route in ROUTES:
        cfg = dataclasses.replace(config, simulator=route)
        res = mc.run_montecarlo(draws, 0, config=cfg, designs=dataclasses.replace(designs, config=cfg), n_jobs=1,
                                progress=False)
        per[route] = res
    print(f"Monte Carlo MPC tasks (design plant, {config.mpc_duration:g} s {config.model}), nominal + {draws} "
          "draws, one process; per task (median over the draws):")
    for c in config.controllers:
        cells = {}
        for route, res in per.items():
            sel = res.table["controller"] == c
            cells[route] = (float(np.median(res.task_times_s[sel])), float(np.median(res.task_cpu_s[sel])))
        (wc, uc), (ws, us) = cells["compiled"], cells["scipy"]
        same = np.array_equal(per["compiled"].table["status"][per["compiled"].table["controller"] == c],
                              per["scipy"].table["status"][per["scipy"].table["controller"] == c])
        print(f"  {c:<10} scipy wall {ws:.2f} s, CPU {us:.2f} s; compiled wall {wc:.2f} s, CPU {uc:.2f} s; "
              f"ratio scipy/compiled wall {ws / wc:.1f}, CPU {us / uc:.1f}; statuses equal: {same}")
        peak = [np.max(np.abs(per[r].table["peak_torque"][per[r].table["controller"] == c]
                              - per["scipy"].table["peak_torque"][per["scipy"].table["controller"] == c]))
                for r in ("compiled",)]
        print(f"  {'':<10} largest peak-torque difference between the routes {peak[0]:.1e} N m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--durations", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--draws", type=int, default=0, help="also the Monte Carlo's MPC tasks on N draws")
    args = ap.parse_args()

    def both():
        closed_loop(args.durations, args.repeat)
        if args.draws:
            montecarlo(args.draws)

    print(run_one_blas_thread(both)[1])


if __name__ == "__main__":
    main()
