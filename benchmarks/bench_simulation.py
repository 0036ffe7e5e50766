"""Benchmark: 5 s of the nonlinear model under the paper's joint PD vs the same run of the linear one;
the compiled closed loop (:mod:`flexopt.simcore`, CVODES) vs the scipy route.

Run: ``python benchmarks/bench_simulation.py [--repeat N]``. Prints absolute wall times on this
machine and the ratios measured in the same run (no timed assertions):

* nonlinear / linear, scipy route, a quintic joint move under the joint PD;
* scipy / compiled for 5 s of reference tracking on the nonlinear arm (the exact stable-inversion
  plan, tf = 2.7 s, yf = -0.35 m, feedforward + joint PD (22) on its joint reference; the Monte
  Carlo study's run), the compiled time including building the expression and the integrators;
  it raises if the two tips differ by more than ``2 * 100 * (rtol * 0.35 m + atol)``
  (``tests/test_simcore.py``);
* the same tracking run on the linear model: scipy, compiled, and the exact route
  (``simulate_tracking(..., method="expm")``: matrix exponentials, no integrator); it raises if the
  exact tip differs from either integrator's by more than that integrator's own bound
  ``100 * (rtol * 0.35 m + atol)`` (``tests/test_simcore_exact.py``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from flexopt import FlexibleArm, JointPD, simulate
from flexopt import simcore
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.plant import TransferFunctionPlant
from flexopt.simulate import joint_reference


def _reference(t):
    # smooth 0.3 rad rest-to-rest joint move over 1 s (quintic), then hold
    s = min(max(t, 0.0), 1.0)
    return 0.3 * (10 * s**3 - 15 * s**4 + 6 * s**5), 0.3 * (30 * s**2 - 60 * s**3 + 30 * s**4) * (t < 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    arm = FlexibleArm()
    law = JointPD(4.0, 0.33, _reference)
    times = {"linear": [], "nonlinear": []}
    for _ in range(args.repeat):
        for model in times:
            t0 = time.perf_counter()
            res = simulate(arm, 5.0, None, law, model=model, breakpoints=[1.0])
            times[model].append(time.perf_counter() - t0)
            assert np.all(np.isfinite(res.x))
    lin, nl = (statistics.median(times[m]) for m in ("linear", "nonlinear"))
    print(f"5 s simulation under joint PD (Kp=4, Kv=0.33), median of {args.repeat}:")
    print(f"  linear    {lin * 1e3:8.1f} ms")
    print(f"  nonlinear {nl * 1e3:8.1f} ms")
    print(f"  ratio nonlinear/linear = {nl / lin:.2f}")

    # the compiled closed loop against the scipy route: 5 s of nonlinear reference tracking
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=2.7, yf=-0.35, cancellation="finite", initial_conditions="rest"))
    t = np.linspace(0.0, 5.0, 5001)
    ref, _ = joint_reference(plan, arm, t)
    rtol, atol = 1e-10, 1e-13
    rounds = max(1, args.repeat // 2)
    a, b, routes = _tracking_routes(arm, plan, t, ref, "nonlinear", rounds, rtol, atol)
    diff = float(np.max(np.abs(a.tip - b.tip)))
    sc, co = (statistics.median(routes[k]) for k in ("scipy", "compiled"))
    print(f"5 s nonlinear reference tracking (plan + joint PD), median of {len(routes['scipy'])}:")
    print(f"  scipy solve_ivp[DOP853], Python RHS ({a.nfev} evaluations) {sc * 1e3:8.1f} ms")
    print(f"  compiled, {b.backend} (build included)       {co * 1e3:8.1f} ms; max tip difference {diff:.2g} m")
    print(f"  ratio scipy/compiled = {sc / co:.0f}")

    # the same run on the linear model: scipy, compiled (CVODES) and the exact route (matrix exponentials)
    a, b, routes = _tracking_routes(arm, plan, t, ref, "linear", rounds, rtol, atol)
    routes["exact"] = []
    for _ in range(5 * rounds):  # it is fast: five calls per round of the others, each timed
        t0 = time.perf_counter()
        e = simcore.simulate_tracking(arm, plan, t, kp=4.0, kv=0.33, model="linear", method="expm")
        routes["exact"].append(time.perf_counter() - t0)
    for other, name in ((a, "scipy"), (b, "compiled")):
        diff = float(np.max(np.abs(e.tip - other.tip)))
        if not diff <= 100 * (rtol * 0.35 + atol):  # the other route's global error bound alone
            raise AssertionError(f"exact and {name} tips differ by {diff:.3g} m")
    sc, co, ex = (statistics.median(routes[k]) for k in ("scipy", "compiled", "exact"))
    print(f"5 s linear reference tracking (plan + joint PD), median of {len(routes['scipy'])} "
          f"({len(routes['exact'])} for the exact route):")
    print(f"  scipy solve_ivp[DOP853], Python RHS ({a.nfev} evaluations) {sc * 1e3:8.1f} ms")
    print(f"  compiled, {b.backend} (build included)       {co * 1e3:8.1f} ms")
    print(f"  exact, {e.backend} ({e.nfev} augmented exponentials)     {ex * 1e3:8.1f} ms; "
          f"max tip difference to scipy {float(np.max(np.abs(e.tip - a.tip))):.2g} m")
    print(f"  ratio scipy/exact = {sc / ex:.0f}, compiled/exact = {co / ex:.1f}, scipy/compiled = {sc / co:.0f}")


def _tracking_routes(arm, plan, t, ref, model, rounds, rtol, atol):
    """The scipy and compiled tracking runs, ``rounds`` times each (timed); raises if their tips differ by
    more than ``2 * 100 * (rtol * 0.35 m + atol)``."""
    f = plan.torque_function()
    routes = {"scipy": [], "compiled": []}
    for _ in range(rounds):
        t0 = time.perf_counter()
        a = simulate(arm, t, f.scalar, JointPD(4.0, 0.33, ref), model=model, breakpoints=[plan.tf],
                     rtol=rtol, atol=atol)
        routes["scipy"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        b = simcore.simulate_tracking(arm, plan, t, kp=4.0, kv=0.33, model=model, rtol=rtol, atol=atol)
        routes["compiled"].append(time.perf_counter() - t0)
        diff = float(np.max(np.abs(a.tip - b.tip)))
        if not diff <= 2 * 100 * (rtol * 0.35 + atol):
            raise AssertionError(f"compiled and scipy tips differ by {diff:.3g} m ({model})")
    return a, b, routes

if __name__ == "__main__":
    main()
