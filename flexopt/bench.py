"""``flexopt bench``: the timings that decide whether flexopt fits a loop rate, each against a baseline.

Every row is measured in this process, its baseline too, so the ratio (baseline time / time) is the
figure that carries over to another machine; the absolute times are this machine's at its load
(:func:`run_bench` records ``os.getloadavg()``). The problems are the benchmark scripts' own
(``benchmarks/bench_inversion.py``, ``bench_direct.py``, ``bench_mpc.py``, ``bench_evaluate.py``,
``bench_simulation.py``); nothing here asserts on a time.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import asdict, dataclass

__all__ = ["BenchRow", "run_bench", "format_table", "bench_settings", "median_time"]

#: The minimum-time task of the paper: tip to yf [m] with |tau| <= TAU [N m].
_YF, _TAU = -0.35, 6.139e-3


@dataclass(frozen=True)
class BenchRow:
    """One timing and its baseline, measured in the same process.

    Attributes
    ----------
    name : str
        Short label of the benchmark.
    what : str
        What is timed (the flexopt route).
    time_s : float
        Median wall time of the flexopt route [s].
    baseline : str
        What the baseline is (another route the project has for the same task).
    baseline_s : float
        Median wall time of the baseline [s].
    ratio : float
        ``baseline_s / time_s`` (above 1: flexopt's route is faster).
    repeats : int
        Timed repetitions of each side (medians over them).
    note : str
        What the repetitions are and what is excluded (the footnote of the table).
    """

    name: str
    what: str
    time_s: float
    baseline: str
    baseline_s: float
    ratio: float
    repeats: int
    note: str

    def to_dict(self) -> dict:
        """The row as a JSON-able dict (the keys of ``--json``)."""
        return asdict(self)


def bench_settings(quick: bool) -> dict:
    """Repetitions and run lengths: the full run, or ``quick`` (one repetition, shorter closed loops)."""
    if quick:
        return {"repeats": 1, "evaluation_repeats": 1, "mpc_duration_s": 0.1, "evaluation_s": 5.0,
                "simulation_s": 1.0}
    return {"repeats": 3, "evaluation_repeats": 1, "mpc_duration_s": 0.3, "evaluation_s": 5.0, "simulation_s": 5.0}


def median_time(fun, repeats: int, warm_up: bool = True):
    """Median wall time of ``fun()`` over ``repeats`` calls (after one untimed warm-up call) and its last value."""
    out = fun() if warm_up else None
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fun()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def run_one_blas_thread(fun):
    """``fun()`` with BLAS on one thread, as :func:`run_bench` runs; returns its result and a line
    stating the load average before and after (the benchmark scripts print it under their figures).
    Load numpy and scipy before calling, so that the limit reaches their BLAS."""
    from threadpoolctl import threadpool_limits  # deferred: only the benchmark scripts need it

    load0 = os.getloadavg()
    with threadpool_limits(limits=1, user_api="blas"):
        out = fun()
    load1 = os.getloadavg()
    return out, (f"load average (1/5/15 min) before {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, after "
                 f"{load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on {os.cpu_count()} cores; BLAS on one thread")


def _row(name, what, t, baseline, tb, repeats, note) -> BenchRow:
    return BenchRow(name, what, float(t), baseline, float(tb), float(tb) / float(t), int(repeats), note)


def bench_limited(repeats: int) -> list[BenchRow]:
    """Torque-limited stable inversion (p = 20, tf = 2.2 s) against python-control's collocation, four ways.

    ``dense`` (DAQP on the engine's standard form, no modelling layer): a cold call (the first in the
    process, on a plan not built before), a sweep over the torque limit on one plan (the program built
    once, re-solved: the design a user waits on in a sweep) and a sweep over ``tf`` (a program built per
    design); and the default CVXPY route over the same ``tf`` sweep. One collocation run is the baseline of all.
    """
    # deferred: the design stack (CVXPY, python-control) loads only when this benchmark runs
    from flexopt.arm import FlexibleArm
    # deferred: as above
    from flexopt.baselines import collocation_design
    # deferred: as above
    from flexopt.inversion import OutputPlan
    # deferred: as above
    from flexopt.inversion.limited import design_with_limits
    # deferred: as above
    from flexopt.limits import Limits
    # deferred: as above (the founding paper's eq. (17) as printed, the minimum-time study's plant)
    from flexopt.studies.min_time import PRINTED as plant

    n = max(5, 2 * repeats + 1)
    lim = Limits(torque=_TAU)

    def plan(tf):
        return OutputPlan(tf=tf, yf=_YF, coefficients=20, initial_conditions="rest")

    t0 = time.perf_counter()
    design_with_limits(plant, plan(2.2 + 1e-3), lim, "energy", "dense")  # cold: nothing built or imported
    t_cold = time.perf_counter() - t0
    # a sweep over the limit on one plan: its program is built once (by the first call), then re-solved
    design_with_limits(plant, plan(2.2), lim, "energy", "dense")
    limits = iter([Limits(torque=_TAU * (1.0 + 0.01 * k)) for k in range(1, n + 1)])
    t_lim, _ = median_time(lambda: design_with_limits(plant, plan(2.2), next(limits), "energy", "dense"), n,
                           warm_up=False)
    tfs = {m: iter([2.2 + 0.01 * k for k in range(1, n + 2)]) for m in ("dense", "cvxpy")}
    t_tf, _ = median_time(lambda: design_with_limits(plant, plan(next(tfs["dense"])), lim, "energy", "dense"), n)
    t_cv, _ = median_time(lambda: design_with_limits(plant, plan(next(tfs["cvxpy"])), lim, "energy", "cvxpy"),
                          repeats)
    arm = FlexibleArm()
    tb, _ = median_time(lambda: collocation_design(arm, _YF, _TAU, tf=1.65, n_points=40), 1, warm_up=False)
    base = "python-control collocation, N = 40, tf = 1.65 s"
    what = "stable inversion, |tau| <= 6.139 mN m, p = 20, tf = 2.2 s"
    coll = "collocation: 1 run (no warm-up)"
    return [_row("limited design", f"{what} (CVXPY, the default), a new tf each call", t_cv, base, tb, repeats,
                 f"median of {repeats} after a warm-up, tf = 2.21, 2.22, ... s; {coll}"),
            _row("limited design, cold", f"{what} (dense: DAQP called directly), the first call in the process",
                 t_cold, base, tb, 1, f"one call, its program built and DAQP imported; {coll}"),
            _row("limited design, tf sweep", f"{what} (dense), a new tf each call (its program built each time)",
                 t_tf, base, tb, n, f"median of {n} after a warm-up, tf = 2.21, 2.22, ... s; {coll}"),
            _row("limited design, limit sweep", f"{what} (dense), a new torque limit each call (the program built "
                 "once, re-solved)", t_lim, base, tb, n,
                 f"median of {n}, limits 1.01, 1.02, ... x 6.139 mN m on the plan built by a previous call; {coll}")]


def bench_exact(repeats: int) -> list[BenchRow]:
    """The exact case (p = 12, tf = 2.7 s): the whole ``stable_inversion`` call, analytic against CVXPY."""
    # deferred: the design stack loads only when this benchmark runs
    from flexopt.inversion import OutputPlan, stable_inversion
    # deferred: as above (the founding paper's eq. (17) as printed)
    from flexopt.studies.min_time import PRINTED as plant

    n = max(20, 10 * repeats)
    tfs = {m: iter([2.7 + 1e-3 * k for k in range(n + 2)]) for m in ("analytic", "cvxpy")}
    c0 = time.process_time()
    t, _ = median_time(lambda: stable_inversion(plant, OutputPlan(tf=next(tfs["analytic"]), yf=_YF)), n)
    cpu = (time.process_time() - c0) / (n + 1)
    tb, _ = median_time(lambda: stable_inversion(plant, OutputPlan(tf=next(tfs["cvxpy"]), yf=_YF), "cvxpy"), repeats)
    return [_row("exact inversion", "stable_inversion whole call (program, solve, result with peak and energy), "
                 "p = 12, analytic, a new tf each call", t, "the same call, CVXPY (Clarabel)", tb, n,
                 f"median of {n} (analytic, {cpu * 1e3:.2f} ms CPU per call) and {repeats} (CVXPY) after a warm-up "
                 "each, tf = 2.700, 2.701, ... s")]


def bench_inversion_minimum_time(repeats: int) -> list[BenchRow]:
    """The output-planning minimum-time search (p = 24, finite form): dense against CVXPY, solves counted."""
    # deferred: the design stack loads only when this benchmark runs
    from flexopt.inversion import OutputPlan
    # deferred: as above
    from flexopt.inversion.limited import minimum_time
    # deferred: as above
    from flexopt.limits import Limits
    # deferred: as above (the founding paper's eq. (17) as printed, the minimum-time study's plant)
    from flexopt.studies.min_time import PRINTED as plant

    plan = OutputPlan(tf=2.0, yf=_YF, coefficients=24, initial_conditions="rest", cancellation="finite")
    lim = Limits(torque=_TAU)
    t, r = median_time(lambda: minimum_time(plant, plan, lim, method="dense"), repeats)
    tb, rb = median_time(lambda: minimum_time(plant, plan, lim, method="cvxpy"), 1, warm_up=False)
    return [_row("minimum-time inversion", f"stable inversion, p = 24, |tau| <= 6.139 mN m, whole search ({r.solves} "
                 f"solves, {len(r.history)} times tried, dense)", t,
                 f"the same search, CVXPY ({rb.solves} solves)", tb, repeats,
                 f"median of {repeats} whole searches after a warm-up; CVXPY: 1 run; tf = {r.tf:.5f} s")]


def bench_minimum_time(repeats: int) -> list[BenchRow]:
    """The direct minimum-time search (200 samples, LP bisection): CVXPY (the default) against CasADi."""
    # deferred: the design stack loads only when this benchmark runs
    from flexopt.direct import DirectSpec, direct_design
    # deferred: as above
    from flexopt.limits import Limits
    # deferred: as above (the founding paper's eq. (17) as printed, the minimum-time study's plant)
    from flexopt.studies.min_time import PRINTED as plant

    spec = DirectSpec(yf=_YF, samples=200, limits=Limits(torque=_TAU), objective="time")
    t, r = median_time(lambda: direct_design(plant, spec, "cvxpy"), repeats)
    tb, _ = median_time(lambda: direct_design(plant, spec, "casadi"), repeats)
    return [_row("minimum-time search", f"direct torque design, 200 samples, |tau| <= 6.139 mN m, whole search "
                 f"({r.n_solves} LPs, CVXPY, the default)", t, "the same search, CasADi backend", tb, repeats,
                 f"median of {repeats} whole searches after a warm-up each")]


def bench_mpc(duration: float) -> list[BenchRow]:
    """MPC closed loop on the nonlinear arm: the fast (RTI, DAQP) step against the IPOPT reference form's."""
    # deferred: the MPC stack (Numba kernels, DAQP, CasADi) loads only when this benchmark runs
    from flexopt.arm import FlexibleArm
    # deferred: as above
    from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, design_mpc, run_mpc
    # deferred: as above
    from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path

    yf = math.pi / 8
    ps = PathSpec(decaying_step_path(yf, 20.0), SmoothTiming(2.0, 10.0), duration=duration)
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0, qp_solver="daqp"), FlexibleArm())
    fast, ref = FastMPC(d), ReferenceMPC(d)
    plan0 = ref.plan_at_rest()
    run = run_mpc(d, duration, "nonlinear", fast=fast, reference=ref, initial_plan=plan0, y_final=yf)
    m = run.metrics()
    n = m["n_steps"] - 1
    note = (f"{n} steps of {d.spec.sample_time * 1e3:g} ms ({duration:g} s of closed loop on the nonlinear arm), "
            "the first (cold) step excluded; IPOPT solved on the same states after the loop")
    return [_row("MPC step, median", "fast (RTI) step, DAQP, per step", m["step_time_median_s"],
                 "reference (IPOPT) form, per step", m["reference_step_time_median_s"], n, note),
            _row("MPC step, p99", "fast (RTI) step, DAQP, 99th percentile", m["step_time_p99_s"],
                 "reference (IPOPT) form, 99th percentile", m["reference_step_time_p99_s"], n, note)]


def bench_evaluation(repeats: int, eval_repeats: int, duration: float, sim_duration: float) -> list[BenchRow]:
    """A 5 s evaluation run, and a nonlinear closed loop compiled (CVODES) against the scipy route."""
    import numpy as np

    # deferred: the simulation stack (CasADi, SciPy integrators) loads only when this benchmark runs
    from flexopt import simcore
    # deferred: as above
    from flexopt.arm import FlexibleArm
    # deferred: as above
    from flexopt.evaluate import EvaluationPlant, Sensing, evaluation_arm, run_design
    # deferred: as above
    from flexopt.inversion import OutputPlan, stable_inversion
    # deferred: as above
    from flexopt.plant import TransferFunctionPlant
    # deferred: as above
    from flexopt.simulate import JointPD, joint_reference, simulate

    arm = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=2.7, yf=_YF, cancellation="finite", initial_conditions="rest"))
    sensing = Sensing(observer="kalman", encoder_counts=8192, tip_noise_m=1e-5)
    ev_plant = EvaluationPlant(evaluation_arm(arm), sensing=sensing, model="nonlinear")
    base_plant = EvaluationPlant(arm, sensing=sensing, model="nonlinear")
    run_design(plan, base_plant, 0.5, planning_arm=arm)  # warm-up (imports, first builds), 0.5 s only
    t_ev, _ = median_time(lambda: run_design(plan, ev_plant, duration, planning_arm=arm), eval_repeats,
                           warm_up=False)
    t_base, _ = median_time(lambda: run_design(plan, base_plant, duration, planning_arm=arm), eval_repeats,
                             warm_up=False)
    rows = [_row("evaluation run", f"run_design, {duration:g} s, nonlinear arm + 4 residual modes, 1 kHz joint "
                 "PD, Kalman, 8192-count encoder", t_ev, "the same run on the two-mode design model", t_base,
                 eval_repeats, f"median of {eval_repeats} each, after one 0.5 s warm-up run; the ratio is the "
                 "residual modes' cost (below 1: slower than the baseline)")]
    t = np.linspace(0.0, sim_duration, int(round(sim_duration * 1000)) + 1)
    ref, _ = joint_reference(plan, arm, t)
    f = plan.torque_function()
    rtol, atol = 1e-10, 1e-13
    tc, _ = median_time(lambda: simcore.simulate_tracking(arm, plan, t, kp=4.0, kv=0.33, model="nonlinear",
                                                           rtol=rtol, atol=atol), repeats, warm_up=False)
    ts, _ = median_time(lambda: simulate(arm, t, f.scalar, JointPD(4.0, 0.33, ref), model="nonlinear",
                                          breakpoints=[plan.tf], rtol=rtol, atol=atol), 1, warm_up=False)
    rows.append(_row("nonlinear closed loop", f"{sim_duration:g} s reference tracking (plan + joint PD), compiled "
                     "(flexopt.simcore, CVODES, build included)", tc,
                     "the scipy route (flexopt.simulate, DOP853, Python RHS)", ts, repeats,
                     f"compiled: median of {repeats} (no warm-up, each builds its integrators); scipy: 1 run; "
                     f"rtol {rtol:g}"))
    return rows


def run_bench(quick: bool = False, log=None) -> tuple[list[BenchRow], dict]:
    """Run every benchmark; return the rows and the run's context (load, settings, total time).

    Parameters
    ----------
    quick : bool
        One repetition and shorter closed loops (:func:`bench_settings`).
    log : callable, optional
        Called with a short message before each benchmark (e.g. to print progress on stderr).

    Returns
    -------
    rows : list of BenchRow
    context : dict
        ``load_before`` and ``load_after`` (``os.getloadavg()``, 1/5/15 min), ``cpu_count``,
        ``settings``, ``quick``, ``blas_threads`` (1: the whole run holds one BLAS thread),
        ``sections_s`` (wall time of each benchmark, setup included), ``total_s`` and ``cpu_s`` (this process's CPU time: about the wall time on idle cores).
    """
    s = bench_settings(quick)
    context = {"load_before": list(os.getloadavg()), "cpu_count": os.cpu_count(), "settings": s, "quick": quick,
               "blas_threads": 1}
    t0, c0 = time.perf_counter(), time.process_time()
    rows: list[BenchRow] = []
    steps = (("exact inversion", lambda: bench_exact(s["repeats"])),
             ("limited design", lambda: bench_limited(s["repeats"])),
             ("minimum-time search", lambda: bench_minimum_time(s["repeats"])),
             ("minimum-time inversion", lambda: bench_inversion_minimum_time(s["repeats"])),
             ("MPC closed loop", lambda: bench_mpc(s["mpc_duration_s"])),
             ("evaluation and simulation", lambda: bench_evaluation(s["repeats"], s["evaluation_repeats"],
                                                                    s["evaluation_s"], s["simulation_s"])))
    sections = {}
    # One BLAS thread throughout (as run_mpc holds around its loop): the problems' products are small, and on
    # a shared machine BLAS threads waiting for a core cost more than they gain (the python-control baseline
    # took ~16 s with the default threads at load ~3, ~6 s with one). numpy and scipy are loaded first so
    # that the limit reaches their BLAS.
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        for label, fun in steps:
            if log is not None:
                log(f"bench: {label}")
            t1 = time.perf_counter()
            rows.extend(fun())
            sections[label] = time.perf_counter() - t1
    context["sections_s"] = sections
    context["total_s"] = time.perf_counter() - t0
    context["cpu_s"] = time.process_time() - c0
    context["load_after"] = list(os.getloadavg())
    return rows, context


def _fmt_time(t: float) -> str:
    if t < 1e-3:
        return f"{t * 1e6:.0f} us"
    if t < 1.0:
        return f"{t * 1e3:.1f} ms"
    return f"{t:.2f} s"


def format_table(rows: list[BenchRow], context: dict | None = None) -> str:
    """The rows as one plain-text table, with a numbered footnote per row and the machine's load."""
    head = ("benchmark", "time", "baseline", "ratio", "")
    body = [(r.name, _fmt_time(r.time_s), _fmt_time(r.baseline_s), f"{r.ratio:.3g}x", f"[{k + 1}]")
            for k, r in enumerate(rows)]
    widths = [max(len(x[i]) for x in (head, *body)) for i in range(len(head))]
    align = (str.ljust, str.rjust, str.rjust, str.rjust, str.ljust)

    def line(cells):
        return "  ".join(a(c, w) for a, c, w in zip(align, cells, widths)).rstrip()

    out = [line(head), "  ".join("-" * w for w in widths)]
    out += [line(b) for b in body]
    out.append("")
    out.append("ratio = baseline time / time (above 1: the flexopt route is faster); both measured in this process, "
               "BLAS on one thread.")
    for k, r in enumerate(rows):
        out.append(f"[{k + 1}] {r.what}; baseline: {r.baseline}. {r.note}.")
    if context is not None:
        lb, la = context["load_before"], context["load_after"]
        out.append(f"load average (1/5/15 min) before {lb[0]:.2f}/{lb[1]:.2f}/{lb[2]:.2f}, after "
                   f"{la[0]:.2f}/{la[1]:.2f}/{la[2]:.2f} on {context['cpu_count']} cores; total "
                   f"{context['total_s']:.1f} s wall, {context['cpu_s']:.1f} s CPU"
                   f"{' (--quick)' if context.get('quick') else ''}.")
    return "\n".join(out)
