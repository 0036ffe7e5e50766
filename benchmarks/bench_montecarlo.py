"""Benchmark: the Monte Carlo study's cost per draw, per controller and plant; the design plant's
compiled simulator against the scipy route; reference tracking before/after planning its joint
reference once per study.

Run: ``python benchmarks/bench_montecarlo.py [--draws N] [--plant design|evaluation|both] [--fast]``.
For each draw and plant (the study's draws, seed 0) it runs every controller's task as the study does
(:func:`flexopt.studies.montecarlo.run_montecarlo` with ``n_jobs = 1``, one row at a time) and, for
reference tracking, the route it replaced, interleaved in the same run: the public functions
:func:`flexopt.inversion.tracking.reference_tracking` (design plant) and
:func:`flexopt.evaluate.run_design` (evaluation plant), which plan the joint reference on every draw
and evaluate it through scipy's spline. Both routes' rows must be equal (it raises otherwise). On the
design plant the tracking and path-following tasks also run with ``StudyConfig.simulator = "scipy"``
(the study's default is ``"compiled"``, :mod:`flexopt.simcore`), interleaved: the replaced route's rows
are then the scipy ones, and the compiled rows must agree with them to the bound of
``tests/test_montecarlo.py`` (tip metrics within ``2 * 100 * (rtol * 0.35 m + atol)``). Prints wall
and CPU seconds and the ratios; nothing is asserted on time.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from flexopt import FlexibleArm
from flexopt.evaluate import run_design
from flexopt.inversion.tracking import reference_tracking
from flexopt.studies import montecarlo as mc

_SKIP = ("wall_time_s", "cpu_time_s")


def _old_tracking(d: mc.Designs, arm: FlexibleArm, plant: str) -> dict:
    """Reference tracking's row the way the study computed it before (joint reference per draw)."""
    c = d.config
    if plant == "design":
        rt = reference_tracking(d.plan, arm, model=c.model, duration=c.tracking_duration, planning_arm=FlexibleArm())
        return mc._metrics(rt.sim.t, rt.sim.tip, rt.y_d, rt.sim.tau, c.yf, c.window, rt.sim.eta1,
                           arm.params.link_length)
    ev = run_design(d.plan, c.lab.plant(arm, torque_limit=None, model=c.model), c.tracking_duration,
                    planning_arm=FlexibleArm(), window_s=c.window)
    return mc._metrics(ev.t, ev.y, ev.y_ref, ev.tau, c.yf, c.window, ev.tip_deflection, arm.params.link_length,
                       tau_cmd=ev.tau_cmd, held=True)


def _timed(fn, *args):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - t0, time.process_time() - c0


#: rtol, atol of the design plant's runs (tracking; path following) and the tip metrics compared
_TOLERANCES = {"tracking": (mc.TRACKING_TOLERANCES["rtol"], mc.TRACKING_TOLERANCES["atol"]), "path": (1e-9, 1e-12)}
_TIP_METRICS = ("residual_vibration", "final_error", "final_offset_m", "residual_vibration_m", "max_deflection_m")


def _check_close(c: str, compiled: dict, scipy_row: dict, where: str) -> None:
    rtol, atol = _TOLERANCES[c]
    bound = 2 * 100 * (rtol * 0.35 + atol)
    bad = [m for m in _TIP_METRICS if not abs(compiled[m] - scipy_row[m]) <= bound]
    if bad or compiled["status"] != scipy_row["status"]:
        raise AssertionError(f"{where} {c}: compiled and scipy rows differ beyond {bound:.1e} m in {bad}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=1, help="random draws per plant (the nominal arm is added)")
    ap.add_argument("--plant", choices=("design", "evaluation", "both"), default="both")
    ap.add_argument("--fast", action="store_true", help="the study's FAST durations")
    args = ap.parse_args()
    plants = ("design", "evaluation") if args.plant == "both" else (args.plant,)
    factors = mc.draw_samples(args.draws, 0)
    for plant in plants:
        config = dataclasses.replace(mc.FAST if args.fast else mc.FULL, plant=plant)
        designs, t_design, _ = _timed(mc.design_controllers, config)
        scipy_designs = dataclasses.replace(designs, config=dataclasses.replace(config, simulator="scipy"))
        cost = {c: [] for c in mc.CONTROLLERS}
        scipy_cost = {c: [] for c in ("tracking", "path")} if plant == "design" else {}
        old = []
        for i, f in enumerate(factors):
            for c in mc.CONTROLLERS:
                row, wall, cpu = _timed(mc._task, designs, i, c, tuple(f))
                cost[c].append((wall, cpu))
                replaced = row
                if c in scipy_cost:
                    replaced, w_s, c_s = _timed(mc._task, scipy_designs, i, c, tuple(f))
                    scipy_cost[c].append((w_s, c_s))
                    _check_close(c, row, replaced, f"{plant} draw {i}")
                if c == "tracking":
                    ref, w_old, c_old = _timed(_old_tracking, designs, mc._arm(f), plant)
                    old.append((w_old, c_old))
                    diff = [k for k in ref if ref[k] != replaced[k]]
                    if diff:
                        raise AssertionError(f"{plant} draw {i}: the rows differ in {diff}")
        med = {c: tuple(statistics.median(x[k] for x in v) for k in (0, 1)) for c, v in cost.items()}
        print(f"{plant} plant ({'FAST' if args.fast else 'FULL'} durations), {len(factors)} arms "
              f"(nominal + {args.draws}), designs {t_design:.1f} s:")
        print(f"  {'controller':<10} {'wall median [s]':>16} {'CPU median [s]':>15}")
        for c, (w, u) in med.items():
            print(f"  {c:<10} {w:16.2f} {u:15.2f}")
        if scipy_cost:
            print("  design-plant simulator, median per draw, compiled (CVODES) vs scipy (solve_ivp), rows within "
                  "the integrators' bound:")
            for c, v in scipy_cost.items():
                ws, us = (statistics.median(x[k] for x in v) for k in (0, 1))
                print(f"    {c:<8} scipy wall {ws:.2f} s, CPU {us:.2f} s; compiled wall {med[c][0]:.3f} s, CPU "
                      f"{med[c][1]:.3f} s; ratio scipy/compiled: wall {ws / med[c][0]:.0f}, CPU {us / med[c][1]:.0f}")
        wo, co = statistics.median(w for w, _ in old), statistics.median(u for _, u in old)
        ref_cost = scipy_cost.get("tracking", cost["tracking"])
        wn, cn = (statistics.median(x[k] for x in ref_cost) for k in (0, 1))
        print(f"  tracking before (joint reference per draw, scipy spline): wall {wo:.2f} s, CPU {co:.2f} s; "
              f"ratio before/after (both on the scipy route): wall {wo / wn:.2f}, CPU {co / cn:.2f} (rows equal)")
        total = sum(u for _, u in med.values())
        line = f"  one draw of every controller: {total:.2f} s CPU"
        if scipy_cost:
            before = total + sum(statistics.median(u for _, u in v) - med[c][1] for c, v in scipy_cost.items())
            line += f" (with simulator = 'scipy': {before:.2f} s CPU, ratio {before / total:.1f})"
        print(line)


if __name__ == "__main__":
    main()
