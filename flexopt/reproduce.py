"""``flexopt reproduce``: every problem file, the comparison tables and an index, into ``results/``.

Layout of the output directory::

    README.md                 the index: each figure and table with one line on what it shows
    index.json                the same, machine-readable
    model/                    the arm model (eq. (17), poles, zeros)
    <problem stem>/           one directory per file in problems/ (summary.json, trajectory.csv, PNGs)
    tables/                   comparison tables (CSV + markdown) and their figures

Nothing is dropped silently: a study that cannot run (a missing dependency, an error) or that
does not write every file of :data:`STUDY_OUTPUTS` is reported on stderr with its name, gets an
index entry with ``"status": "failed"`` and the reason, and makes the exit code non-zero (the
error's own code for a flexopt error, 1 otherwise). Every study entry of ``index.json`` carries
``"study"``, ``"status"`` (``"ok"`` or ``"failed"``) and ``"outputs"`` (its files, relative to the
output directory). Every entry carries ``"elapsed_s"``: the wall time in seconds of the step (the
model, one problem file or one study) that wrote it; each step's time is also printed on stderr.
"""

from __future__ import annotations

import json
import sys
import time
import traceback
from pathlib import Path

from flexopt.arm import FlexibleArm
from flexopt.errors import FlexoptError
from flexopt.evaluate.spec import evaluation_arm
from flexopt.io import SolveOutput, write_results
from flexopt.io.results import to_jsonable
from flexopt.plotting import plot_model
from flexopt.registry import solve_file
from flexopt.report import PAPER_COLUMNS, evaluation_arm_table, model_report, paper_vs_flexopt, paper_vs_flexopt_markdown
from flexopt.studies.tables import write_rows

__all__ = ["reproduce", "FIGURE_NOTES", "STUDIES", "STUDY_OUTPUTS", "STUDY_DIRS"]

#: the comparison studies, in run order
STUDIES = ("paper_vs_flexopt", "analytic_vs_optimized", "min_time", "tracking_vs_path", "paper_claims", "montecarlo",
           "montecarlo_evaluation", "beam_fit", "claims")
#: files each study must write into ``tables/`` (or into its directory of :data:`STUDY_DIRS`)
STUDY_OUTPUTS = {
    "paper_vs_flexopt": ("paper_vs_flexopt.csv", "paper_vs_flexopt.md"),
    "analytic_vs_optimized": ("analytic_vs_optimized.csv", "analytic_vs_optimized.md", "analytic_vs_optimized.png"),
    "min_time": ("min_time_table.csv", "min_time_table.md"),
    "tracking_vs_path": ("tracking_vs_path.csv", "tracking_vs_path.md", "tracking_causes.csv", "tracking_causes.md"),
    "paper_claims": ("paper_claims.csv", "paper_claims.md", "paper_claims.png"),
    "montecarlo": ("montecarlo.csv", "montecarlo_summary.md", "montecarlo.png"),
    "montecarlo_evaluation": ("montecarlo_evaluation.csv", "montecarlo_evaluation_summary.md",
                              "montecarlo_evaluation.png"),
    "beam_fit": ("beam_fit.md", "beam_fit.json", "beam_fit.png"),
    "claims": ("claims.csv", "claims.md"),
}
#: the index's first section: the paper's numbers and claims against flexopt's
PAPER_SECTION = "The paper against flexopt"
#: studies that write somewhere other than ``tables/`` (name -> directory under the output directory)
STUDY_DIRS = {"beam_fit": "model"}

#: one line per figure a problem run writes (file name -> what it shows)
FIGURE_NOTES = {
    "model.png": "Bode magnitude of torque -> tip and the pole-zero map: two right-half-plane zeros (eq. (18)).",
    "fig2_tracking_error.png": "Fig. 2: tip tracking error of the stable-inversion plan with the joint PD (22), "
                               "nonlinear and linear models. Its ~4.4 µm error is almost all (4.2 µm, a constant "
                               "offset) from planning on eq. (17)'s printed, rounded coefficients and simulating the "
                               "fitted arm, whose rigid gain differs by 1.2e-5; the nonlinearity the paper names adds "
                               "0.35 µm during the move and nothing after, the paper's plan form (laplace, torque "
                               "initial conditions) 0.16 µm during and 0.5 µm after (tables/tracking_causes.md).",
    "fig3_tip_deflection.png": "Fig. 3: elastic tip displacement during the move (nearly antisymmetric, no residual).",
    "fig4_torque.png": "Fig. 4: the planned torque and the torque applied with the PD loop.",
    "plan.png": "The planned tip output y_d(t).",
    "fig5_desired_path.png": "Fig. 5: the desired output (29) against the path variable gamma and, below, the output "
                             "and y_d(gamma(t)) against time over the transient (path end marked).",
    "fig6_tracking_error.png": "Fig. 6: path-following tracking error, nonlinear and linear model: the whole run, "
                               "the transient zoomed (each run's peak and the path end marked) and on a log scale "
                               "(decay at the closed loop's slowest rate to round-off).",
    "fig7_deformation.png": "Fig. 7: end-effector deformation eta1: the whole run, the transient zoomed in mm against "
                            "the small-deflection limit (+-5 % of the link, drawn when in range), and on a log scale.",
    "timing_laws.png": "Speed-assigned vs smooth timing law: torque and gamma_dot.",
    "gain_schedule.png": "The gain schedule L(v) over 0..5 and its singular speeds.",
    "direct.png": "Direct torque design: piecewise-constant torque and the simulated tip.",
    "mpc_speed.png": "MPC: gamma_dot(t) against the requested speed v_d.",
    "mpc_torque.png": "MPC and the smooth baseline: torque against the limit.",
    "mpc_path_error.png": "MPC: path error y - y_d(gamma).",
    "torque.png": "The planned torque.",
    "paper_claims.png": "After arrival: the tip's error after a 1 mm deflection at rest at yf, reference tracking "
                        "vs path following, on the evaluation plant and on the design model saturated at the limit.",
    "beam_fit.png": "Eq. (17) fitted by a uniform 16-element beam: every start's final cost and the best fits' "
                    "error per pole, zero and rigid gain.",
}


def _rel(p: Path, root: Path) -> str:
    return str(p.relative_to(root)).replace("\\", "/")


def _mpc_table(summary: dict, directory: Path) -> Path:
    """Path following (smooth law) vs MPC under the torque limit, from the MPC run's summary."""
    rows = [("smooth timing law (baseline)", summary["baseline_max_torque"], summary["baseline_time_over_limit_s"],
             summary["baseline_path_end_time_s"]),
            ("MPC on gamma_ddot (fast form)", summary["max_torque"], summary.get("time_over_limit_s", 0.0),
             summary["path_end_time_s"])]
    ev = summary.get("evaluation")
    if isinstance(ev, dict) and ev.get("peak_command") is not None:  # the same MPC on the problem's evaluation plant
        rows.append((f"MPC on the evaluation plant ({ev['observer']} observer, inner law at {ev['rate_hz']:g} Hz): "
                     "the command before the amplifier's saturation", ev["peak_command"], ev["saturated_time_s"],
                     ev.get("path_end_time_s")))
    rc = summary.get("robust_comparison")
    primary = summary.get("model")
    if isinstance(rc, dict):  # the same design's robust fast form (robust = "disturbance")
        r = rc.get(primary)
        if isinstance(r, dict) and r.get("max_torque") is not None:
            rows.append(("MPC on gamma_ddot, robust option (fast form, mismatch estimate and margins)",
                         r["max_torque"], r["time_over_limit_s"], r["path_end_time_s"]))
        rev = rc.get("evaluation")
        if isinstance(rev, dict) and rev.get("peak_command") is not None and isinstance(ev, dict):
            rows.append((f"robust MPC on the evaluation plant ({ev['observer']} observer, inner law at "
                         f"{ev['rate_hz']:g} Hz): the command before the amplifier's saturation", rev["peak_command"],
                         rev["saturated_time_s"], rev.get("path_end_time_s")))
        lag = rc.get("evaluation_lag_aware")  # compare_lag_aware: absent from older summaries
        if isinstance(lag, dict) and lag.get("peak_command") is not None:
            rows.append((f"robust MPC, lag-aware prediction (amplifier {lag['actuator_lag_hz']:g} Hz, inner law at "
                         f"{lag['inner_rate_hz']:g} Hz, margins {lag['robust_margin']:g} / {lag['robust_growth']:g}), "
                         f"{lag.get('observer', 'kalman_lag')} observer, evaluation plant: the command before the "
                         "amplifier's saturation", lag["peak_command"], lag["saturated_time_s"],
                         lag.get("path_end_time_s")))
    bl = summary.get("baselines")
    if isinstance(bl, dict) and isinstance(bl.get("models"), dict) and primary in bl["models"]:
        # fair baselines on the primary model (flexopt.mpc.baselines)
        b = bl["models"][primary]
        fs, oo = b["smooth_fastest"], b["offline_optimum"]
        aim = "" if fs.get("speed") is None else f"v = {fs['speed']:g}, the MPC's speed target, "
        rows.append((f"fastest smooth timing law within the limit ({aim}k = {fs['k']:.4g}, bracketed to "
                     f"{fs['k_rtol']:g} relative)", fs["max_torque"], fs["time_over_limit_s"], fs["path_end_time_s"]))
        rows.append(("offline optimum (IPOPT over the whole motion on the linear design model, local optimum), "
                     f"replayed on the {primary} plant", oo["max_torque"], oo["time_over_limit_s"],
                     oo["path_end_time_s"]))
    target = summary.get("speed_target")
    aim = "" if target is None else f", MPC speed target {target:g}"
    lines = [f"Torque limit {summary['torque_limit']:g} N m, v_d = {summary.get('speed', '?')}{aim}; "
             f"fast step median {summary['step_time_median_s'] * 1e6:.0f} µs, p99 "
             f"{summary['step_time_p99_s'] * 1e6:.0f} µs; IPOPT reference step median "
             f"{summary['reference_step_time_median_s'] * 1e3:.1f} ms; fallbacks {summary.get('n_fallback', '?')}.", "",
             "| timing law | max abs(tau) [N m] | time over the limit [ms] | path end [s] |", "|---|---|---|---|"]
    for name, tau, over, end in rows:
        end_s = "not reached" if end is None else f"{end:.4f}"
        lines.append(f"| {name} | {tau:.4f} | {over * 1e3:.1f} | {end_s} |")
    if isinstance(bl, dict) and isinstance(bl.get("models"), dict):
        # the robust columns only when the summary has the robust MPC beside the baselines (compare_robust)
        robust = any("mpc_robust" in b for b in bl["models"].values())
        k_file = next((m["smooth_file_k"]["k"] for m in bl["models"].values() if m.get("smooth_file_k")), "?")
        v_file = next((m["smooth_file_k"].get("speed") for m in bl["models"].values() if m.get("smooth_file_k")), None)
        v_fast = next((m["smooth_fastest"].get("speed") for m in bl["models"].values()), None)
        head = ["model", f"smooth k = {k_file}" + ("" if v_file is None else f", v = {v_file:g}") + " [s]",
                "fastest smooth within limit" + ("" if v_fast is None else f", v = {v_fast:g}") + " [s]",
                "MPC" + ("" if target is None else f", v = {target:g}") + " [s]"]
        v_rob = next((m["mpc_robust"].get("speed_target") for m in bl["models"].values() if "mpc_robust" in m), None)
        head += ["robust MPC" + ("" if v_rob is None else f", v = {v_rob:g}") + " [s]"] * robust
        head += ["offline optimum [s]", "MPC gap to the optimum"]
        head += ["robust MPC gap to the optimum"] * robust + ["bound from vmax, amax [s]"]
        lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

        def _s(v, fmt="{:.4f}"):
            return "not reached" if v is None else fmt.format(v)

        for m, b in bl["models"].items():
            sk = b.get("smooth_file_k") or {}
            rb = b.get("mpc_robust") or {}
            cells = [m, _s(sk.get("path_end_time_s")), _s(b["smooth_fastest"]["path_end_time_s"]),
                     _s(b["mpc"]["path_end_time_s"])]
            cells += [_s(rb.get("path_end_time_s"))] * robust
            cells += [_s(b["offline_optimum"]["path_end_time_s"]), _s(b.get("mpc_gap_to_optimum"), "{:.1%}")]
            cells += [_s(b.get("mpc_robust_gap_to_optimum"), "{:.1%}")] * robust
            cells += [_s(bl.get("kinematic_lower_bound_s"))]
            lines.append("| " + " | ".join(cells) + " |")
        if bl.get("comparison"):
            lines += ["", f"Speeds compared: {bl['comparison']}."]
        oo = bl.get("offline_optimum", {})
        lines += ["", f"Offline optimum: IPOPT {oo.get('ipopt_status')} in {oo.get('iterations')} iterations "
                      f"({oo.get('solve_time_s', float('nan')):.1f} s over {len(oo.get('starts', {}))} warm starts, "
                      f"best from {oo.get('best_start')}); the torque is constrained every "
                      f"{oo.get('grid_step_s', float('nan')) * 1e3:g} ms at umax (the MPC uses its tightened bound "
                      f"{summary.get('torque_bound_in_mpc', float('nan')):g} N m)."]
        var = bl.get("offline_optimum_variants") or {}
        parts = []
        for key, what in (("at_mpc_torque_bound", "at the MPC's tightened torque bound"),
                          ("speed_at_most_v_d", "with gamma_dot <= v_d (the path's speed)"),
                          ("speed_at_most_target", "with gamma_dot <= the MPC's speed target")):
            v = var.get(key)
            if isinstance(v, dict) and v.get("arrival_time_s") is not None:
                parts.append(f"{what}: {v['arrival_time_s']:.4f} s")
        if parts:
            lines.append("The same optimum (linear design model) " + "; ".join(parts) + ".")
    path = directory / "mpc_vs_path_following.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def reproduce(out: Path, problems: Path, fast: bool = False) -> int:
    """Run everything; return the worst exit code met (0 when everything solved and every study
    wrote its outputs; a study that could not run counts with its error's exit code, 1 for an
    error that is not a flexopt error, e.g. a missing dependency)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tables = out / "tables"
    files = sorted(problems.glob("*.toml")) if problems.is_dir() else []
    steps = ["model"] + [f"problem:{f.stem}" for f in files] + [f"study:{s}" for s in STUDIES]
    entries: list[dict] = []
    summaries: dict = {}
    worst = 0
    bar = tqdm(steps, desc="reproduce", unit="run", file=sys.stderr, disable=None)
    for step in bar:
        bar.set_postfix_str(step)
        kind, _, name = step.partition(":")
        n_before, t0 = len(entries), time.perf_counter()
        try:
            if step == "model":
                arm = FlexibleArm()
                d = write_results(out / "model", SolveOutput(summary=model_report(arm),
                                                             figures=lambda d: plot_model(arm, d / "model.png")))
                entries.append({"section": "The arm model", "title": "model", "text": "The IST arm's assumed-modes "
                                "model; `model/summary.json` has the parameters, eq. (17), poles and zeros.",
                                "figures": [_rel(d / "model.png", out)], "tables": []})
                ev = evaluation_arm(arm)
                (d / "evaluation_arm.md").write_text(evaluation_arm_table(arm, ev))
                (d / "evaluation_arm.json").write_text(json.dumps(to_jsonable(model_report(ev)), indent=2) + "\n")
                entries.append({"section": "The arm model", "title": "evaluation arm",
                                "text": "The standard evaluation arm: the design model with the 16-element beam's "
                                        "modes 3-6 appended (statically corrected) and 1 % damping; "
                                        "`model/evaluation_arm.md` compares its poles and zeros with the design "
                                        "model's, `model/evaluation_arm.json` is its full model report.",
                                "figures": [], "tables": [_rel(d / "evaluation_arm.md", out)]})
            elif kind == "problem":
                f = problems / f"{name}.toml"
                d, summary, code = solve_file(f, out / name)
                worst = max(worst, code)
                summaries[name] = summary
                pngs = sorted(d.glob("*.png"))
                entries.append({"section": "Problems", "title": f"`problems/{f.name}`",
                                "text": f"status `{summary.get('status')}`" + _headline(summary),
                                "figures": [_rel(p, out) for p in pngs], "tables": []})
            else:
                entry = _run_study(name, fast, tables, out, summaries)
                missing = [f for f in entry["outputs"] if not (out / f).is_file()]
                if missing:
                    raise _StudyIncomplete(f"did not write {', '.join(missing)}")
                entries.append(entry)
        except Exception as exc:  # noqa: BLE001 - every failure is reported and counted, none dropped
            code = exc.exit_code if isinstance(exc, FlexoptError) else 1
            if not isinstance(exc, (FlexoptError, _StudyIncomplete)):
                traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
            reason = str(exc) if isinstance(exc, (FlexoptError, _StudyIncomplete)) else f"{type(exc).__name__}: {exc}"
            if kind == "study":
                print(f"flexopt: study {name!r} could not run: {reason}", file=sys.stderr)
                entries.append({"section": "Studies that failed", "title": name, "study": name, "status": "failed",
                                "text": f"**Not run: {reason}** (exit code {code}).", "figures": [], "tables": [],
                                "outputs": []})
            else:
                print(f"flexopt: {step}: {reason}", file=sys.stderr)
            worst = max(worst, code)
        elapsed = time.perf_counter() - t0
        for e in entries[n_before:]:  # the wall time of the step that wrote the entry (the model step writes two)
            e["elapsed_s"] = round(elapsed, 3)
        print(f"flexopt: {step} took {elapsed:.1f} s", file=sys.stderr)
    _write_index(out, entries)
    return worst


class _StudyIncomplete(Exception):
    """A study returned without writing all of its :data:`STUDY_OUTPUTS`."""


def _run_study(name: str, fast: bool, tables: Path, out: Path, summaries: dict) -> dict:
    """Run one study of :data:`STUDIES`; return its index entry (``status`` ``"ok"``)."""
    outputs = [_rel(out / STUDY_DIRS.get(name, "tables") / f, out) for f in STUDY_OUTPUTS[name]]
    for f in outputs:  # an earlier run's file must not pass for this run's (nor be read by a later study)
        (out / f).unlink(missing_ok=True)
    entry = {"study": name, "status": "ok", "outputs": outputs}
    if name == "paper_vs_flexopt":
        plain = {k: to_jsonable(summaries.get(k)) for k in ("paper_stable_inversion", "paper_path_following",
                                                            "paper_path_following_fast")}
        rows = paper_vs_flexopt(FlexibleArm(), plain["paper_stable_inversion"], plain["paper_path_following"],
                                plain["paper_path_following_fast"])
        tables.mkdir(parents=True, exist_ok=True)
        write_rows(rows, tables / "paper_vs_flexopt.csv", PAPER_COLUMNS)
        (tables / "paper_vs_flexopt.md").write_text(paper_vs_flexopt_markdown(rows))
        entry.update({"section": PAPER_SECTION, "title": "Paper vs flexopt",
                      "text": "The paper's printed numbers against what flexopt computes and runs: eq. (17) and its "
                              "poles, the zeros (18), the tasks of sections 5.1 and 5.2, the gain (30) against "
                              "flexopt's LQR gain, entry by entry and by closed-loop poles.",
                      "figures": [], "tables": [_rel(tables / "paper_vs_flexopt.md", out)]})
    elif name == "analytic_vs_optimized":
        # deferred: the study's design stack stays off the CLI start-up; an unimportable study fails alone
        from flexopt.studies.analytic_vs_optimized import analytic_vs_optimized, write_analytic_vs_optimized

        paths = write_analytic_vs_optimized(*analytic_vs_optimized(fast=fast), tables)
        entry.update({"section": "Comparison tables", "title": "Analytic vs optimized torques",
                      "text": "The exact case by the three methods (identical to round-off), CasADi and CVXPY "
                              "also on the raw program (precondition = false), the minimum-energy plan with more "
                              "freedom, a torque-limited plan, the minimum-time plan; each against the analytic "
                              "torque and against a 150-digit solution of the same program (– where there is "
                              "none).",
                      "figures": [_rel(paths[2], out)], "tables": [_rel(paths[1], out)]})
    elif name == "min_time":
        # deferred: the study's design stack stays off the CLI start-up; an unimportable study fails alone
        from flexopt.studies.min_time import min_time_table, write_table

        paths = write_table(min_time_table(fast=fast), tables)
        entry.update({"section": "Comparison tables", "title": "Minimum time and its baselines",
                      "text": "yf = -0.35 m, abs(tau) <= the exact case's peak (6.1388e-3 N m): each design family "
                              "and baseline, measured in the same run and ranked by the motion time (the tip "
                              "within 1 µm of yf for good, on the design's own model); \"torque ends\" is when "
                              "abs(tau) stays below 1e-6 of its peak (the finite-form inversions keep a tail "
                              "after tf); residual vibration nominal and EI/rhoA +-5%.",
                      "figures": [], "tables": [_rel(paths[1], out)]})
    elif name == "tracking_vs_path":
        # deferred: the study's design stack stays off the CLI start-up; an unimportable study fails alone
        from flexopt.studies.tracking_vs_path import MISMATCH_10, run_study as run_tracking

        # fast: the nominal arm only, over 4 s (the move, 1.3 s after it and Fig. 2's own 4 s: every
        # file and column, the mismatch rows left out); the study's numbers are tested on their own
        fast_args = {"cases": {"nominal": {}}, "duration": 4.0} if fast else {}
        paths = run_tracking(tables, **fast_args)["paths"]
        cases = ("the nominal arm only over 4 s (--fast)" if fast else
                 f"mismatch cases {', '.join(MISMATCH_10)} and a 1 mm tip perturbation")
        texts = ["Reference tracking (inversion + joint PD; the exact plan and the paper's form) vs path following "
                 f"(internal model + LQR), same task, nonlinear model, {cases}. The causes table separates reference tracking's tip error into the "
                 "plan's form, the nonlinearity, eq. (17)'s printed digits and mismatch, for this task and for "
                 "Fig. 2."]
        tabs = [_rel(paths[1], out), _rel(paths[3], out)]
        mpc = next((s for s in summaries.values() if s.get("problem") == "mpc"), None)
        if mpc is not None:
            tabs.append(_rel(_mpc_table(mpc, tables), out))
            entry["outputs"].append(tabs[-1])
            texts.append("Second table: path following with the smooth timing law vs the MPC on gamma_ddot "
                         "under a torque limit (the MPC showcase).")
        entry.update({"section": "Comparison tables", "title": "Reference tracking vs path following vs MPC",
                      "text": " ".join(texts), "figures": [], "tables": tabs})
    elif name == "paper_claims":
        # deferred: the study's design stack stays off the CLI start-up; an unimportable study fails alone
        from flexopt.studies.paper_claims import paper_claims, write_paper_claims

        runs: dict = {}
        paths = write_paper_claims(paper_claims(fast=fast, runs=runs), tables, runs=runs)
        entry.update({"section": "Comparison tables", "title": "The paper's claims on an evaluation plant",
                      "text": "Reference tracking (exact plan + joint PD on the encoder) vs path following (LQR + "
                              "Kalman, fastest smooth timing law under the plan's peak torque) vs flexopt's MPC on the "
                              "path speed (same path, gain and limit), same task, "
                              "actuator and sensing, on the nonlinear design model and on the evaluation plant "
                              "(4 residual modes, 0.5 % damping, saturation, 200 Hz lag, friction, 2^20 encoder, "
                              "10 µm tip noise); sensitivity to friction, encoder and noise; a 1 mm tip deflection "
                              "after arrival; the sampled loops' spectral radii.",
                      "figures": [_rel(paths[2], out)], "tables": [_rel(paths[1], out)]})
    elif name == "montecarlo":
        # deferred: numba (MPC kernels) off the CLI start-up; an unimportable study fails alone (module docstring)
        from flexopt.studies.montecarlo import run_study

        written = run_study(n_samples=2 if fast else 64, seed=0, n_jobs=1 if fast else -1, scheduler=None,
                            out_dir=tables, fast=fast)
        entry.update({"section": "Robustness", "title": "Monte Carlo over model mismatch",
                      "text": "EI, rhoA, hub inertia +-10% and the nonlinear model: residual vibration, final "
                              "error and peak torque of reference tracking, path following and MPC. "
                              + written["result"].outcomes_text(),
                      "figures": [_rel(tables / "montecarlo.png", out)],
                      "tables": [_rel(tables / "montecarlo_summary.md", out)]})
    elif name == "montecarlo_evaluation":
        # deferred: numba (MPC kernels) off the CLI start-up; an unimportable study fails alone (module docstring)
        from flexopt.studies.montecarlo import run_study

        written = run_study(n_samples=2 if fast else 64, seed=0, n_jobs=1 if fast else -1, scheduler=None,
                            out_dir=tables, fast=fast, plant="evaluation", stem="montecarlo_evaluation")
        entry.update({"section": "Robustness", "title": "Monte Carlo over model mismatch on the evaluation plant",
                      "text": "The same draws, each arm as an evaluation plant (4 appended modes, damping 0.005, "
                              "200 Hz amplifier, friction, 2^20 encoder, 10 µm tip sensor, Kalman observer at "
                              "1 kHz), every controller sampled as on a real loop; reference tracking with the exact "
                              "plan. " + written["result"].outcomes_text(),
                      "figures": [_rel(tables / "montecarlo_evaluation.png", out)],
                      "tables": [_rel(tables / "montecarlo_evaluation_summary.md", out)]})
    elif name == "beam_fit":
        # deferred: scipy.optimize and the fit stay off the CLI start-up; an unimportable study fails alone
        from flexopt.studies.beam_fit import run_study as run_beam_fit

        written = run_beam_fit(fast=fast, n_starts=2 if fast else None, out_dir=out / STUDY_DIRS[name])
        entry.update({"section": "The arm as a continuum beam", "title": "Eq. (17) against a uniform beam",
                      "text": "Multi-start least squares of EI, rhoA, hub inertia and tip mass of the 16-element "
                              "beam model to eq. (17)'s poles, zeros and rigid gain, and to its poles and gain "
                              f"only; report `{_rel(written['paths'][0], out)}`. " + written["text"],
                      "figures": [_rel(written["paths"][2], out)], "tables": []})
    elif name == "claims":
        # deferred: read only here, after every table it reads was written
        from flexopt.studies.claims import claims, write_claims

        rows = claims(tables)
        paths = write_claims(rows, tables)
        entry.update({"section": PAPER_SECTION, "title": "Claims",
                      "text": "Each claim of the paper's sections 5 and 6, what flexopt measured (the tables of "
                              "this run it comes from), the number and a verdict by the stated rule: holds / does "
                              "not hold / holds only under stated conditions.",
                      "figures": [], "tables": [_rel(paths[1], out)]})
    else:  # pragma: no cover - STUDIES and this function change together
        raise _StudyIncomplete(f"unknown study {name!r}")
    return entry


def _headline(summary: dict) -> str:
    keys = [("tf", "tf = {:.4g} s"), ("peak_torque", "peak torque {:.4g} N m"),
            ("cancellation_residual", "cancellation residual {:.2g}"),
            ("final_tracking_error", "final tracking error {:.2g}"), ("max_torque", "max torque {:.4g} N m")]
    parts = [fmt.format(summary[k]) for k, fmt in keys if isinstance(summary.get(k), (int, float))]
    return (": " + ", ".join(parts)) if parts else ""


def _write_index(out: Path, entries: list[dict]) -> None:
    lines = ["# Results", "",
             "Written by `flexopt reproduce` (see the repository README). Each entry: what it is, its figures "
             "(with one line on what each shows) and its tables.", ""]
    section = None
    # the paper's numbers and claims first: what a reader of the paper looks for
    entries = sorted(entries, key=lambda e: e["section"] != PAPER_SECTION)
    for e in entries:
        if e["section"] != section:
            section = e["section"]
            lines += [f"## {section}", ""]
        lines += [f"### {e['title']}", "", e["text"], ""]
        for fig in e["figures"]:
            note = FIGURE_NOTES.get(Path(fig).name, "")
            lines += [f"![{Path(fig).stem}]({fig})", "", f"*{note}*" if note else "", ""]
        for tab in e["tables"]:
            lines += [f"Table `{tab}`:", "", (out / tab).read_text(), ""]
    (out / "README.md").write_text("\n".join(lines))
    (out / "index.json").write_text(json.dumps(entries, indent=2) + "\n")
