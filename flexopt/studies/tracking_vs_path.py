"""Reference tracking (stable inversion + joint PD) against path following (internal model + LQR).

The paper's conclusion (§6): reference tracking is open loop with respect to the tip, so model
mismatch leaves a permanent vibration, while path following removes it. Measured here on the
same task for both: the tip from rest to ``yf = -0.35`` m, simulated for 5 s on the nonlinear
model of a possibly mismatched arm, with both controllers designed on the nominal IST arm.

* Reference tracking: a stable-inversion plan (tf = 2.7 s, p = 12) on the nominal arm's own
  transfer function, with the joint PD (22), Kp = 4, Kv = 0.33, around the planned joint
  trajectory of the nominal linear model. Two plans, one row each (:data:`PLANS`): the exact
  plan (``cancellation = "finite"``, ``initial_conditions = "rest"``: the linear arm follows it
  from rest to round-off, docs/design-notes.md §1) and the paper's form (``"laplace"``, the torque
  initial conditions (20): the torque is cut at tf and starts as if the plant's initial state
  matched, which leaves ~1 µm).
* Path following: path (29) in metres (``output = "tip"``), omega_d = 20, the smooth timing law
  (k = 10, v_d = 0.2: the path is 99.9% complete at gamma = 0.46, t ~ 2.4 s), LQR preset (30).

Metrics (:data:`COLUMNS`): ``final_error = |y(5 s) - yf|``; ``residual_vibration = max |y - y_ref|``
over the last second, ``y_ref`` each method's own reference (the plan, or the path y_d(gamma(t)),
which is still ~1 µm short of yf at 4 s); ``peak_torque``; and the outcome metrics every
controller shares (:func:`flexopt.evaluate.metrics.outcome_metrics`, the names of the evaluation summary):
``final_offset_m``, ``residual_vibration_m`` (offset removed), ``settle_time_s`` in the band
``settle_band_m``, ``max_deflection_m``, ``max_tracking_error_m``. Cases: nominal, EI and rho*A
+-10%, and the nominal arm started with its tip deflected by 1 mm.

:func:`tracking_causes` separates what reference tracking's tip error comes from, one cause at a
time against the exact plan on the linear model: the plan's form, the nonlinearity, planning on
eq. (17) as printed (rounded coefficients) while simulating the fitted arm, and +-10% mismatch;
and the same for the paper's Fig. 2 run (problems/paper_stable_inversion.toml).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexopt.arm import IST_ARM, FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.evaluate.spec import DEFAULT_SETTLE_BAND_M
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.tracking import ReferenceTracking, reference_tracking
from flexopt.evaluate.metrics import outcome_metrics
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller
# the closed loops' routes (SIMULATORS): "compiled" (flexopt.simcore, CVODES, the default) or "scipy"
# (solve_ivp), at the same tolerances (tracking rtol 1e-10, atol 1e-13; path following rtol 1e-9, atol
# 1e-12), the tips within 100 (rtol |yf| + atol) of each other (tests/test_simcore.py; ~5e-11 m measured on
# the exact plan over 5 s). The causes' numerical floor is then CVODES' (~5e-11 m, DOP853's ~2e-13 m), both
# far below its 1e-9 m bound
from flexopt.pathfollow.compiled import SIMULATORS
from flexopt.pathfollow.compiled import simulate as simulate_path
from flexopt.plant import TransferFunctionPlant
from flexopt.studies.min_time import PRINTED
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["compare_tracking_and_path", "tracking_causes", "run_study", "MISMATCH_10", "PLANS", "EXACT", "PAPER",
           "COLUMNS", "CAUSE_COLUMNS", "FIG2", "write_comparison", "write_causes", "tip_deflected", "plan_for",
           "shared_metrics", "track_plan", "SIMULATORS"]

MISMATCH_10 = {"nominal": {}, "EI-10%": {"ei": 0.9}, "EI+10%": {"ei": 1.1}, "rhoA-10%": {"rho_a": 0.9},
               "rhoA+10%": {"rho_a": 1.1}}
#: a perturbation: the tip deflected by 1 mm at t = 0 (the paper: path following "still removes the
#: external perturbation"); the one-element arm's state, :func:`tip_deflected` for any arm
PERTURBED_X0 = np.array([0.0, 0.0, 0.0, 0.0, 1e-3, 0.0])

#: the ``plan`` column: the exact plan and the paper's form of the same task
PLANS = {"exact (finite/rest)": {"cancellation": "finite", "initial_conditions": "rest"},
         "paper (laplace/torque)": {"cancellation": "laplace", "initial_conditions": "torque"}}
EXACT, PAPER = PLANS
TRACKING = "reference tracking (inversion + PD)"
PATH = "path following (internal model + LQR)"
#: the plan's final time [s] (the paper's exact case)
TF = 2.7
#: the last window of the shared metrics [s]
WINDOW_S = 1.0
#: the paper's Fig. 2 run (problems/paper_stable_inversion.toml): the paper's form planned on eq. (17)
#: as printed, simulated with the joint PD on the fitted arm for 4 s
FIG2 = {"plant": PRINTED, "plan": PAPER, "tf": TF, "yf": -0.35, "duration": 4.0}
#: the outcome metrics of :func:`flexopt.evaluate.metrics.outcome_metrics` the table carries (with ``peak_torque``)
SHARED = ("final_offset_m", "residual_vibration_m", "settle_time_s", "settle_band_m", "max_deflection_m",
          "max_tracking_error_m")
#: ``tracking_vs_path.csv`` columns (the first five are the original table's)
COLUMNS = ("case", "method", "final_error", "residual_vibration", "peak_torque", "plan") + SHARED
#: ``tracking_causes.csv`` columns
CAUSE_COLUMNS = ("task", "cause", "with", "against", "max_error_move_m", "max_error_after_m", "final_offset_m",
                 "how")


def tip_deflected(arm: FlexibleArm, deflection: float = 1e-3) -> np.ndarray:
    """The arm at rest with its tip deflected by ``deflection`` [m].

    One element (the studies' arm): ``eta1 = deflection``, ``eta2 = 0`` (the paper's two-mode
    coordinates). Any other arm: the static shape of a tip load, ``e = K_ee^-1 c`` scaled to the
    tip deflection (setting one node's deflection alone would be a kink, with far more elastic
    energy than a deflected beam), appended residual modes at rest.
    """
    x0 = np.zeros(arm.n_x)
    if arm.elements == 1 and arm.modes == 2:
        x0[arm.state_names.index("eta1")] = deflection
        return x0
    na = 1 + arm.n_e
    c = arm.output_matrix("eta1")[arm.n_q + 1:arm.n_q + na]
    e = np.linalg.solve(arm.K[1:na, 1:na], c)
    x0[arm.n_q + 1:arm.n_q + na] = deflection * e / (c @ e)
    return x0


#: reference tracking's joint PD (22) and output rate, as :func:`~flexopt.inversion.tracking.reference_tracking`
TRACKING_PD = {"kp": 4.0, "kv": 0.33}
TRACKING_RATE_HZ = 1000.0


def track_plan(plan, arm: FlexibleArm, *, model: str, duration: float, planning_arm: FlexibleArm, x0=None,
               simulator: str = "compiled") -> ReferenceTracking:
    """:func:`~flexopt.inversion.tracking.reference_tracking` of ``plan`` on ``arm`` (joint PD (22),
    Kp = 4, Kv = 0.33, the joint reference on ``planning_arm``'s linear model, 1 kHz output, rtol 1e-10,
    atol 1e-13), on the route ``simulator`` (:data:`SIMULATORS`): the same run and result, the closed
    loop compiled by :func:`flexopt.simcore.simulate_tracking` (which reruns a diverging run on the
    scipy route)."""
    return reference_tracking(plan, arm, **TRACKING_PD, model=model, duration=duration, rate_hz=TRACKING_RATE_HZ,
                              planning_arm=planning_arm, x0=x0, simulator=simulator)


def plan_for(plant: TransferFunctionPlant, plan: str, yf: float, tf: float = TF):
    """The stable-inversion plan ``plan`` (a key of :data:`PLANS`) of the task on ``plant``."""
    return stable_inversion(plant, OutputPlan(tf=tf, yf=yf, **PLANS[plan]))


def shared_metrics(t, y, y_ref, yf: float, tau, tip_deflection, arm: FlexibleArm) -> dict:
    """``peak_torque`` and the :data:`SHARED` outcome metrics of one run (last window :data:`WINDOW_S`,
    band ``DEFAULT_SETTLE_BAND_M`` of the evaluation layer), by :func:`flexopt.evaluate.metrics.outcome_metrics`."""
    m, _ = outcome_metrics(t, y, yf, tau=tau, tip_deflection=tip_deflection, link_length=arm.params.link_length,
                           settle_band_m=DEFAULT_SETTLE_BAND_M, window_s=WINDOW_S, y_ref=y_ref)
    return {k: m[k] for k in ("peak_torque",) + SHARED}


def _arm(factors) -> FlexibleArm:
    return FlexibleArm(IST_ARM.scaled(**factors) if isinstance(factors, dict) and factors else IST_ARM)


def _compare(cases, duration, model, yf, speed, progress, simulator="compiled"):
    """The rows and the reference-tracking runs ``{(case, plan, model): ReferenceTracking}``."""
    cases = dict(MISMATCH_10, **{"tip deflected 1 mm at t=0": "perturbed"}) if cases is None else cases
    nominal = FlexibleArm()
    own = TransferFunctionPlant.from_arm(nominal)
    plans = {name: plan_for(own, name, yf) for name in PLANS}
    spec = PathSpec(exosystem=decaying_step_path(yf, 20.0), timing=SmoothTiming(speed=speed, k=10.0), lqr="eq30",
                    duration=duration, output="tip")
    controller = design_path_controller(spec, nominal)
    rows, runs = [], {}
    for name, factors in cases.items():
        if progress is not None:
            progress(name)
        arm = _arm(factors)
        x0 = tip_deflected(arm) if factors == "perturbed" else None
        done = []
        for plan_name, plan in plans.items():
            rt = track_plan(plan, arm, model=model, duration=duration, planning_arm=nominal, x0=x0,
                            simulator=simulator)
            runs[(name, plan_name, model)] = rt
            done.append((TRACKING, plan_name, rt.sim.t, rt.sim.tip, rt.y_d, rt.sim.tau, rt.sim.eta1))
        pf = simulate_path(spec, arm, model, controller=controller, x0=x0, simulator=simulator)
        done.append((PATH, "", pf.t, pf.tip, pf.y_d, pf.tau, pf.eta1))
        for method, plan_name, t, y, ref, tau, eta1 in done:
            last = t >= t[-1] - WINDOW_S
            shared = shared_metrics(t, y, ref, yf, tau, eta1, arm)
            rows.append({"case": name, "method": method, "final_error": float(abs(y[-1] - yf)),
                         "residual_vibration": float(np.max(np.abs(y[last] - ref[last]))),
                         "peak_torque": shared.pop("peak_torque"), "plan": plan_name, **shared})
    return rows, runs


def compare_tracking_and_path(cases: dict | None = None, duration: float = 5.0, model: str = "nonlinear",
                              yf: float = -0.35, speed: float = 0.2, progress=None,
                              simulator: str = "compiled") -> list[dict]:
    """One row per (case, method, plan), the columns :data:`COLUMNS`.

    Reference tracking has two rows per case, the exact plan and the paper's (``plan`` column, keys
    of :data:`PLANS`); path following one (``plan`` empty). ``simulator``: :data:`SIMULATORS`.
    """
    return _compare(cases, duration, model, yf, speed, progress, simulator)[0]


def _error(rt: ReferenceTracking, n: int) -> np.ndarray:
    """The tip error ``y - y_d`` of a run, its first ``n`` samples."""
    return (rt.sim.tip - rt.y_d)[:n]


def _added(t, e_with, e_against, tf: float) -> dict:
    """What a cause adds: ``d = e_with - e_against`` during the move, after it and over the last window."""
    d = e_with - e_against
    last = t >= t[-1] - WINDOW_S - 1e-12
    return {"max_error_move_m": float(np.max(np.abs(d[t <= tf]))),
            "max_error_after_m": float(np.max(np.abs(d[t >= tf]))),
            "final_offset_m": float(np.mean(d[last]))}


def tracking_causes(runs: dict | None = None, duration: float = 5.0, yf: float = -0.35, progress=None,
                    simulator: str = "compiled") -> list[dict]:
    """What reference tracking's tip error comes from, one cause at a time (:data:`CAUSE_COLUMNS`).

    Every number is of the difference of two runs' tip errors ``e = y - y_d`` (``y_d`` each run's own
    plan; after tf, ``y_d = yf``), the run with the cause against the run without it, Kp = 4,
    Kv = 0.33, the joint reference from the nominal linear model: its max during the move
    (``t <= tf``), after it (``t >= tf``) and its mean over the last second (``final_offset_m``).

    Study task (tf = 2.7 s, ``yf``, ``duration``), against the exact plan (:data:`EXACT`) on the
    nominal arm's own transfer function, linear model (itself ~1e-13 m from its plan: the first row):
    (a) the paper's form of the plan, (b) the nonlinear model, (c) the plan made on eq. (17) as
    printed (simulated on the fitted arm), (d) +-10% mismatch (the nonlinear model, against the
    nominal arm's nonlinear run; per column the worst case). Fig. 2 (:data:`FIG2`, its 4 s): the
    total, then the plan's form, the rounding and the nonlinearity added in turn, so the three
    differences sum to the total.

    Parameters
    ----------
    runs : dict, optional
        Reference-tracking runs of :func:`run_study` (``{(case, plan, model): ReferenceTracking}``)
        with the same ``duration`` and ``yf``; their nominal and mismatched exact-plan runs on the
        nonlinear model are reused (else run here: nominal and :data:`MISMATCH_10`); they must come
        from the same ``simulator``.
    simulator : {"compiled", "scipy"}
        The route of the runs made here (:data:`SIMULATORS`).
    """
    if not duration > TF:
        raise InvalidInputError("duration", f"must exceed the plan's tf = {TF} s (the causes are measured during "
                                            f"and after the move), got {duration!r}")
    nominal = FlexibleArm()
    own = TransferFunctionPlant.from_arm(nominal)
    cache: dict = {}

    def track(plant, plan, model, arm=nominal, T=duration) -> ReferenceTracking:
        key = (id(plant), plan, model, id(arm), T)
        if key not in cache:
            if progress is not None:
                progress(f"causes: {plan}, {model}")
            cache[key] = track_plan(plan_for(plant, plan, yf), arm, model=model, duration=T, planning_arm=nominal,
                                    simulator=simulator)
        return cache[key]

    if runs is None:
        runs = {(name, EXACT, "nonlinear"): track(own, EXACT, "nonlinear", _arm(f)) for name, f in MISMATCH_10.items()}
    base = track(own, EXACT, "linear")
    t = base.sim.t
    n = t.size
    e0 = _error(base, n)
    zero = np.zeros(n)
    exact_nl = runs.get(("nominal", EXACT, "nonlinear")) or track(own, EXACT, "nonlinear")
    for rt in list(runs.values()) + [exact_nl]:
        if rt.sim.t.size != n or not np.allclose(rt.sim.t, t, rtol=0.0, atol=1e-12):
            raise InvalidInputError("runs", f"the runs given must share this call's duration ({duration:g} s) and its "
                                            "1 kHz time grid; pass the runs of run_study with the same duration")
    task = f"study task (tf = {TF} s, yf = {yf} m, {duration:g} s)"
    base_name = "exact plan, own TF, linear"
    rows = [
        {"task": task, "cause": "none (numerical floor)", "with": base_name, "against": "its plan y_d",
         **_added(t, e0, zero, TF),
         "how": "The exact plan's own tip error on the linear model: round-off and integrator tolerance "
                "(rtol 1e-10, atol 1e-13), the floor under every other row."},
        {"task": task, "cause": "(a) the plan's form", "with": "paper plan, own TF, linear", "against": base_name,
         **_added(t, _error(track(own, PAPER, "linear"), n), e0, TF),
         "how": "The paper's form (laplace, torque initial conditions) against the exact plan, both planned on "
                "the arm's own transfer function and simulated on its linear model."},
        {"task": task, "cause": "(b) nonlinearity", "with": "exact plan, own TF, nonlinear", "against": base_name,
         **_added(t, _error(exact_nl, n), e0, TF),
         "how": "The exact plan simulated on the nonlinear model against the same plan on the linear model."},
        {"task": task, "cause": "(c) eq. (17) as printed", "with": "exact plan on printed eq. (17), linear",
         "against": base_name, **_added(t, _error(track(PRINTED, EXACT, "linear"), n), e0, TF),
         "how": "The exact plan made on eq. (17)'s printed (rounded) coefficients and simulated on the fitted "
                "arm's linear model, against the plan made on the arm's own transfer function."},
    ]
    mismatch = {name: rt for (name, plan, model), rt in runs.items()
                if plan == EXACT and model == "nonlinear" and MISMATCH_10.get(name)}
    if mismatch:
        e_nl = _error(exact_nl, n)
        added = {name: _added(t, _error(rt, n), e_nl, TF) for name, rt in mismatch.items()}
        worst = {k: max(added, key=lambda c: abs(added[c][k])) for k in ("max_error_move_m", "max_error_after_m",
                                                                          "final_offset_m")}
        rows.append({"task": task, "cause": "(d) +-10% mismatch",
                     "with": "exact plan, nonlinear, mismatched arm (worst: move " + worst["max_error_move_m"]
                             + ", after " + worst["max_error_after_m"] + ", offset " + worst["final_offset_m"] + ")",
                     "against": "exact plan, own TF, nonlinear, nominal arm",
                     **{k: added[c][k] for k, c in worst.items()},
                     "how": "The exact plan of the nominal arm simulated on the nonlinear model of each mismatched "
                            f"arm ({', '.join(mismatch)}) against the nominal arm's; per column the worst case."})
    # Fig. 2: the paper's form on eq. (17) as printed, nonlinear model, over its own duration
    T2, tf2 = FIG2["duration"], FIG2["tf"]
    if FIG2["yf"] != yf or T2 > duration:
        return rows
    m = int(np.count_nonzero(t <= T2 + 1e-12))
    t2 = t[:m]
    fig2_nl = track(FIG2["plant"], FIG2["plan"], "nonlinear", T=T2)
    fig2_lin = track(FIG2["plant"], FIG2["plan"], "linear", T=T2)
    e_paper = _error(track(own, PAPER, "linear"), m)
    e_nl, e_lin = _error(fig2_nl, m), _error(fig2_lin, m)
    fig = f"Fig. 2 (problems/paper_stable_inversion.toml, {T2:g} s)"
    rows += [
        {"task": fig, "cause": "all (Fig. 2 as run)", "with": "paper plan on printed eq. (17), nonlinear",
         "against": base_name, **_added(t2, e_nl, e0[:m], tf2),
         "how": "Fig. 2's run against the exact plan on the arm's own transfer function, linear model; the "
                "three rows below add one cause each and sum to it."},
        {"task": fig, "cause": "(a) the plan's form", "with": "paper plan, own TF, linear", "against": base_name,
         **_added(t2, e_paper, e0[:m], tf2),
         "how": "As (a) of the study task, over Fig. 2's 4 s."},
        {"task": fig, "cause": "(c) eq. (17) as printed", "with": "paper plan on printed eq. (17), linear",
         "against": "paper plan, own TF, linear", **_added(t2, e_lin, e_paper, tf2),
         "how": "The paper's plan made on the printed coefficients against the same form made on the arm's own "
                "transfer function, both on the linear model of the fitted arm."},
        {"task": fig, "cause": "(b) nonlinearity", "with": "paper plan on printed eq. (17), nonlinear",
         "against": "paper plan on printed eq. (17), linear", **_added(t2, e_nl, e_lin, tf2),
         "how": "Fig. 2's plan on the nonlinear model against the same plan on the linear model."},
    ]
    return rows


def run_study(out_dir, cases: dict | None = None, duration: float = 5.0, yf: float = -0.35, progress=None,
              simulator: str = "compiled") -> dict:
    """The comparison (nonlinear model) and its causes table, written to ``out_dir``; every run on the
    route ``simulator`` (:data:`SIMULATORS`).

    Returns ``{"rows", "causes", "paths"}``, ``paths`` = (``tracking_vs_path.csv``, ``.md``,
    ``tracking_causes.csv``, ``.md``).
    """
    rows, runs = _compare(cases, duration, "nonlinear", yf, 0.2, progress, simulator)
    causes = tracking_causes(runs, duration=duration, yf=yf, progress=progress, simulator=simulator)
    paths = (*write_comparison(rows, out_dir), *write_causes(causes, out_dir))
    return {"rows": rows, "causes": causes, "paths": paths}


def _um(v) -> str:
    return "" if v is None else f"{v * 1e6:.3g}"


def write_comparison(rows: list[dict], directory, name: str = "tracking_vs_path"):
    """CSV (:data:`COLUMNS`) and a markdown table (errors in µm)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_rows(rows, directory / f"{name}.csv", COLUMNS)
    table = markdown_table(
        ["case", "method", "plan", "final error [µm]", "residual vibration vs reference, last 1 s [µm]",
         "final offset [µm]", "residual vibration, offset removed [µm]",
         f"settle time (±{DEFAULT_SETTLE_BAND_M * 1e6:g} µm) [s]", "peak torque [mN m]", "max deflection [mm]"],
        ([r["case"], r["method"], r.get("plan", ""), _um(r["final_error"]), _um(r["residual_vibration"]),
          _um(r.get("final_offset_m")), _um(r.get("residual_vibration_m")),
          "" if r.get("settle_time_s") is None else f"{r['settle_time_s']:.3g}", f"{r['peak_torque'] * 1e3:.3g}",
          "" if r.get("max_deflection_m") is None else f"{r['max_deflection_m'] * 1e3:.3g}"] for r in rows))
    (directory / f"{name}.md").write_text(table + "\n")
    return directory / f"{name}.csv", directory / f"{name}.md"


def write_causes(rows: list[dict], directory, name: str = "tracking_causes"):
    """CSV (:data:`CAUSE_COLUMNS`) and a markdown table (µm) of :func:`tracking_causes`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_rows(rows, directory / f"{name}.csv", CAUSE_COLUMNS)
    table = markdown_table(
        ["task", "cause", "with", "against", "max error during the move [µm]", "max error after the move [µm]",
         "offset, last 1 s [µm]", "how it was measured"],
        ([r["task"], r["cause"], r["with"], r["against"], _um(r["max_error_move_m"]), _um(r["max_error_after_m"]),
          _um(r["final_offset_m"]), r["how"]] for r in rows))
    (directory / f"{name}.md").write_text(table + "\n")
    return directory / f"{name}.csv", directory / f"{name}.md"
