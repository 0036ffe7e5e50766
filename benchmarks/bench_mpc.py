"""Benchmark: MPC on the path speed — per-step time of the fast (RTI) and reference (IPOPT) forms.

Run: ``python benchmarks/bench_mpc.py [--duration T] [--model linear|nonlinear] [--qp-solver daqp|osqp|both]
[--no-reference] [--profile] [--no-blas-limit]``. Prints median and p99 step times over a closed-loop run (the first,
cold step excluded) for each QP backend (default both, DAQP and OSQP in the same run, then a side-by-side table with
the QP-only times and "rest" = step - QP - linearisation, and a summary of the aims' figures: step median/p99, QP
median, share outside the QP, IPOPT / fast step), the ratio to IPOPT on the same states (IPOPT solved on
the first backend's run), the share of the step spent outside the QP solver, the same for the first backend
with the first kernels (``-np``: linearisation and QP data in two calls, bookkeeping in numpy),
the first-move differences (median and max over the run), fallbacks and softened steps, the torque
prediction error of the model against the simulated linear plant, and the max torque and path end
on both plant models (IPOPT is solved on the states of both runs). Also measured: what
the compiled linearisation kernel against its numpy reference on the run's states, what
``threadpool_limits(limits=1, user_api="blas")`` costs per entry (why :func:`run_mpc` holds it around
the loop, not per step) and, for DAQP, a persistent ``daqp.Model`` (``update`` + ``solve``) against
``daqp.solve`` building a new workspace on every call, on the QPs of the run. ``--profile``: the step's parts
alone on the run's states (first kernels against the one call) and a cProfile of one closed-loop run (no timed
assertions).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from threadpoolctl import threadpool_limits

from flexopt import FlexibleArm
from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, ReplayPlan, design_mpc, run_mpc
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path


class _Recorder:
    """Wraps a backend's ``solve`` and keeps a copy of every QP it is given (for the DAQP comparison)."""

    def __init__(self, backend):
        self.backend, self.qps = backend, []

    def __getattr__(self, name):
        return getattr(self.backend, name)

    def solve(self, P, q, A, l, u, x0, shifted):
        self.qps.append((P.copy(), q.copy(), A.copy(), l.copy(), u.copy()))
        return self.backend.solve(P, q, A, l, u, x0, shifted)


def _daqp_workspace_overhead(fast: FastMPC, qps: list, us: float) -> None:
    """Time per QP: persistent daqp.Model (update + solve, cold and warm) vs daqp.solve (new workspace)."""
    import daqp

    b = fast._backend
    n = qps[0][0].shape[0]
    data = [(P, q, A[n:], u, l) for P, q, A, l, u in qps]  # the first n rows are the simple bounds
    zeros = np.zeros(qps[0][2].shape[0], dtype=np.int32)
    with threadpool_limits(limits=1, user_api="blas"):
        t_new, x_new = [], []
        for P, q, A, bu, bl in data:
            t0 = time.perf_counter()
            x, _, flag, _ = daqp.solve(P, q, A, bu, bl, zeros, **b.settings)
            t_new.append(time.perf_counter() - t0)
            x_new.append(x)
        model = daqp.Model()
        model.settings = b.settings
        P, q, A, bu, bl = data[0]
        model.setup(P, q, A, bu, bl, zeros)
        t_cold, x_cold = [], []
        for P, q, A, bu, bl in data:
            t0 = time.perf_counter()
            model.update(H=P, f=q, A=A, bupper=bu, blower=bl, sense=zeros)
            x, _, flag, _ = model.solve()
            t_cold.append(time.perf_counter() - t0)
            x_cold.append(x)
    dx = max(float(np.max(np.abs(a - c))) for a, c in zip(x_new, x_cold))
    print(f"DAQP per QP ({len(data)} QPs of the run, cold start): daqp.solve (new workspace each call) median "
          f"{np.median(t_new) * us:.1f} us, persistent Model update+solve median {np.median(t_cold) * us:.1f} us "
          f"(max |x difference| {dx:.1e}); warm-started in the loop: see 'QP median' above")


def _kernel_against_numpy(d, run, us: float) -> None:
    """The prediction's linearisation on the states of the run: compiled kernel against the numpy reference."""
    m = d.model
    exo = d.path_spec.exosystem
    dt = np.median(np.diff(run.t))
    cases = []
    for k in range(1, len(run.steps), 5):
        i = int(round(k * d.spec.sample_time / dt))
        cases.append((run.x[:, i], run.gamma[i], run.gamma_dot[i], exo.omega(run.gamma[i]), run.steps[k - 1].plan))
    with threadpool_limits(limits=1, user_api="blas"):
        times = {}
        for name, fn in (("kernel", m.linearise), ("numpy", m.linearise_numpy)):
            fn(*cases[0])
            t0 = time.perf_counter()
            for _ in range(10):
                for c in cases:
                    fn(*c)
            times[name] = (time.perf_counter() - t0) / (10 * len(cases))
        diff = max(float(np.max(np.abs(m.linearise(*c).du_da - m.linearise_numpy(*c).du_da))) for c in cases)
    print(f"linearise on {len(cases)} states of the run: kernel {times['kernel'] * us:.1f} us, numpy reference "
          f"{times['numpy'] * us:.1f} us (ratio {times['numpy'] / times['kernel']:.1f}; max |du/da difference| "
          f"{diff:.1e} N m s^2)")


def _parts_on_run_states(d, run, us: float) -> None:
    """The step's parts on states of the run, each alone (hot caches): the linearisation and the QP data by the
    first kernels (two calls) and in one call (``FastMPC.one_call``)."""
    from flexopt.mpc.kernels import qp_data_kernel

    exo = d.path_spec.exosystem
    dt = np.median(np.diff(run.t))
    cases = []
    for k in range(1, len(run.steps), 5):
        i = int(round(k * d.spec.sample_time / dt))
        cases.append((np.ascontiguousarray(run.x[:, i]), float(run.gamma[i]), float(run.gamma_dot[i]),
                      exo.omega(run.gamma[i]), run.steps[k - 1].plan))
    one, two = FastMPC(d), FastMPC(d)
    two.one_call = False
    m, buf = d.model, two._linbuf

    def lin_only(c):
        m.linearise(*c, out=buf)

    def qp_only(c):
        qp_data_kernel(buf.u, buf.du_da, buf.e, buf.de_da, c[4], two._kpar, two._P_const, two._Gv_colsum, two._P,
                       two._q, two._A, two._l, two._u)

    fns = {"linearise (first kernel)": lin_only, "QP data (first kernel)": qp_only,
           "both, two calls (_qp, one_call=False)": lambda c: two._qp(*c),
           "both, one call (_qp, one_call=True)": lambda c: one._qp(*c)}
    times = {name: [] for name in fns}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, fn in fns.items():
            fn(cases[0])
        for _ in range(5):  # interleaved rounds, minimum per part (the load varies)
            for name, fn in fns.items():
                t0 = time.perf_counter()
                for _ in range(20):
                    for c in cases:
                        fn(c)
                times[name].append((time.perf_counter() - t0) / (20 * len(cases)))
    print(f"step parts alone on {len(cases)} states of the run (min of 5 interleaved rounds): " + ", ".join(
        f"{name} {min(t) * us:.1f} us" for name, t in times.items()))


def _profile_run(d, plan0, yf: float, duration: float) -> None:
    """cProfile of one closed-loop run (DAQP, nonlinear plant): the step's functions by own time."""
    import cProfile
    import pstats

    fast = FastMPC(d)
    pr = cProfile.Profile()
    pr.enable()
    run = run_mpc(d, duration, "nonlinear", fast=fast, initial_plan=plan0, y_final=yf)
    pr.disable()
    n = len(run.steps)
    st = pstats.Stats(pr)
    rows = []
    for (path, _, func), (_, ncalls, tt, ct, _) in st.stats.items():
        if "flexopt/mpc" in path or "daqp" in func or func in ("update", "solve"):
            if ncalls >= n:
                rows.append((tt, ct, ncalls, f"{path.rsplit('/', 1)[-1]}:{func}"))
    rows.sort(reverse=True)
    print(f"cProfile, {n} steps of a {duration:g} s run (the profiler's overhead included; own / cumulative time "
          "per step):")
    for tt, ct, ncalls, name in rows[:12]:
        print(f"  {name:40s} calls/step {ncalls / n:4.1f}  own {tt / n * 1e6:7.1f} us  cum {ct / n * 1e6:7.1f} us")


def _threadpool_entry_cost(us: float) -> None:
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        with threadpool_limits(limits=1, user_api="blas"):
            pass
    print(f"threadpool_limits(limits=1, user_api='blas') enter+exit: {(time.perf_counter() - t0) / n * us:.1f} us "
          f"(held once around run_mpc's loop)")


def _print_run(model: str, name: str, m: dict, d, us: float) -> None:
    print(f"--- {model}, {name}: steps {m['n_steps']}, fallbacks {m['n_fallback']}, softened {m['n_softened']} "
          f"(max slack {m['max_torque_slack']:.2e} N m), statuses {m['step_statuses']}")
    print(f"fast form   median {m['step_time_median_s'] * us:8.1f} us   p99 {m['step_time_p99_s'] * us:8.1f} us"
          f"   max {m['step_time_max_s'] * us:8.1f} us")
    print(f"  QP        median {m['qp_time_median_s'] * us:8.1f} us   p99 {m['qp_time_p99_s'] * us:8.1f} us"
          f"   share outside QP {m['share_outside_qp']:.2f}   QP iterations median {m['qp_iterations_median']:g}")
    print(f"  linearise median {m['linearise_time_median_s'] * us:8.1f} us (prediction kernel: {d.model.kernel})")
    if "reference_step_time_median_s" in m:
        print(f"IPOPT form  median {m['reference_step_time_median_s'] * us:8.1f} us   p99 "
              f"{m['reference_step_time_p99_s'] * us:8.1f} us   ratio {m['reference_to_fast_ratio']:.1f}")
        print(f"first move |fast - ipopt|: median {m['first_move_median_diff']:.2e}, max "
              f"{m['first_move_max_diff']:.2e} (amax {d.spec.amax:g}); IPOPT statuses {m['reference_statuses']}")
    end = "not reached" if m["path_end_time_s"] is None else f"{m['path_end_time_s']:.4f} s"
    print(f"max torque {m['max_torque']:.5f} N m (limit {d.spec.umax:g}), path end {end}")


def _print_side_by_side(rows: list, first: str, us: float) -> None:
    """One line per (plant model, backend), all from this run: step and QP times, the rest of the step, ratios."""
    print(f"=== side by side (same run; 'rest' = step - QP - linearise, medians; ratio = IPOPT median on the "
          f"{first} run's states / step median; moves against the {first} run; 'lin med': the linearisation "
          f"and the QP data in one call (FastMPC.one_call); '-np': the first kernels, linearisation and QP data in "
          f"two calls, and the step's bookkeeping in numpy (one_call = fused = False)) ===")
    print(f"{'model':9s} {'qp':7s} {'step med':>9s} {'step p99':>9s} {'QP med':>8s} {'QP p99':>9s} {'lin med':>8s} "
          f"{'rest med':>8s} {'outside':>7s} {'ratio':>6s} {'fallb':>5s} {'max tau':>8s} {'max|da|':>8s}")
    for model, name, m, rest, ipopt, dmove in rows:
        ratio = f"{ipopt / m['step_time_median_s']:6.1f}" if ipopt else "     -"
        print(f"{model:9s} {name:7s} {m['step_time_median_s'] * us:9.1f} {m['step_time_p99_s'] * us:9.1f} "
              f"{m['qp_time_median_s'] * us:8.1f} {m['qp_time_p99_s'] * us:9.1f} "
              f"{m['linearise_time_median_s'] * us:8.1f} {rest * us:8.1f} {m['share_outside_qp']:7.2f} {ratio} "
              f"{m['n_fallback']:5d} {m['max_torque']:8.5f} {dmove:8.1e}")


def _print_summary(rows: list, first: str, us: float) -> None:
    """The aims' figures of this run: whole-step median/p99, QP median, share outside the QP (from the medians,
    and from the sums as in ``MPCRun.metrics``) and IPOPT / fast step, for the first backend with the one-call
    step and with the first kernels (``-np``)."""
    print(f"=== summary ({first}; share = 1 - QP / step, from the medians and from the sums; same run) ===")
    for model, name, m, rest, ipopt, dmove in rows:
        if name not in (first, first + "-np"):
            continue
        st, qp = m["step_time_median_s"], m["qp_time_median_s"]
        ratio = f"{ipopt / st:.0f}x" if ipopt else "-"
        print(f"{model:9s} {name:8s} step median {st * us:6.1f} us  p99 {m['step_time_p99_s'] * us:7.1f} us  QP median "
              f"{qp * us:5.1f} us  share outside QP {1.0 - qp / st:.2f} (sums {m['share_outside_qp']:.2f})  "
              f"IPOPT / fast {ratio}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--model", default="nonlinear")
    ap.add_argument("--qp-solver", default="both", choices=["daqp", "osqp", "both"],
                    help="QP backend(s) of the fast form; 'both': DAQP and OSQP side by side in the same run")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--profile", action="store_true",
                    help="also cProfile one closed-loop run and time the step's parts alone on its states")
    ap.add_argument("--no-blas-limit", action="store_true",
                    help="run the loop with the default BLAS threads (to see what the limit buys)")
    args = ap.parse_args()
    if args.no_blas_limit:
        import contextlib

        import flexopt.mpc.closedloop as cl

        cl.threadpool_limits = lambda **kw: contextlib.nullcontext()
    arm = FlexibleArm()
    yf = math.pi / 8
    ps = PathSpec(decaying_step_path(yf, 20.0), SmoothTiming(2.0, 10.0), duration=args.duration)
    backends = ["daqp", "osqp"] if args.qp_solver == "both" else [args.qp_solver]
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0, qp_solver=backends[0]), arm)
    fast, ref = FastMPC(d), ReferenceMPC(d)
    plan0 = ref.plan_at_rest()
    us = 1e6
    m_ = d.model
    print(f"horizon {m_.N} x {d.spec.sample_time * 1e3:g} ms, {m_.nf} prediction points, schedule terms "
          f"{m_.schedule_terms} (of {d.schedule.coeffs.shape[0]}), qp solvers {', '.join(backends)}, "
          f"torque margin {d.spec.torque_margin:g}")
    # torque prediction error against the simulated linear plant, open loop from rest
    for name, plan in (("rest plan", plan0), ("aggressive plan", np.r_[np.full(4, 40.0), np.full(4, 10.0),
                                                                      np.zeros(m_.N - 8)])):
        run = run_mpc(d, m_.N * m_.Ts, "linear", fast=ReplayPlan(d, plan), y_final=yf)
        pred = m_.predict(np.zeros(6), 0.0, 0.0, ps.exosystem.omega(0.0), plan)
        err = np.max(np.abs(np.interp(pred.t, run.t, run.tau) - pred.u))
        print(f"torque prediction error ({name}, max |u| {np.max(np.abs(pred.u)):.3f} N m): {err:.2e} N m "
              f"= {100 * err / d.spec.umax:.3f} % of umax")
    other = "linear" if args.model == "nonlinear" else "nonlinear"
    rec = None
    if fast.backend == "daqp":
        rec = fast._backend = _Recorder(fast._backend)
    fasts = {backends[0]: fast}
    for name in backends[1:]:
        fasts[name] = FastMPC(d, qp_solver=name)
    rows = []
    for model in (args.model, other):
        ipopt_median, moves = None, {}
        # the first backend again with the step's bookkeeping in numpy (FastMPC.fused = False: before the fused
        # kernel), for the before/after ratio in the same run
        for name in backends + [backends[0] + "-np"]:
            # IPOPT on the states of the first backend's run only; the others' ratio uses its median (same process)
            with_ref = name == backends[0] and not args.no_reference
            fm = fasts[name.removesuffix("-np")]
            fm.fused = fm.one_call = d.model.kernel == "numba" and not name.endswith("-np")
            run = run_mpc(d, args.duration, model, fast=fm, reference=ref if with_ref else None,
                          initial_plan=plan0, y_final=yf)
            fm.fused = fm.one_call = d.model.kernel == "numba"
            m = run.metrics()
            moves[name] = np.array([s.accel for s in run.steps])
            _print_run(model, name, m, d, us)
            if with_ref and "reference_step_time_median_s" in m:
                ipopt_median = m["reference_step_time_median_s"]
            st = np.array([s.time_s for s in run.steps[1:]])
            qp = np.array([s.solver_time_s for s in run.steps[1:]])
            lin = np.array([s.info["linearise_time_s"] for s in run.steps[1:]])
            rows.append((model, name, m, np.median(st - qp - lin), ipopt_median,
                         float(np.max(np.abs(moves[name] - moves[backends[0]])))))
    _print_side_by_side(rows, backends[0], us)
    _print_summary(rows, backends[0], us)
    _kernel_against_numpy(d, run, us)
    if args.profile:
        _parts_on_run_states(d, run, us)
        _profile_run(d, plan0, yf, args.duration)
    _threadpool_entry_cost(us)
    if rec is not None:
        fast._backend = rec.backend
        _daqp_workspace_overhead(fast, rec.qps, us)


if __name__ == "__main__":
    main()
