"""The paper's claims (sections 5 and 6), each against what flexopt measured, with a verdict.

Built from the tables the other studies of the same ``flexopt reproduce`` run wrote (``tables/``):
``tracking_causes.csv`` (reference tracking's error, cause by cause), ``paper_claims.csv`` (the same
task, actuator and sensing for both controllers, after arrival, loop stability),
``montecarlo_evaluation.csv`` (mismatch on the evaluation plant) and ``paper_vs_flexopt.csv``. One row
is flexopt's own claim, not the paper's: that its MPC on the path speed keeps the torque limit
(``paper_claims.csv``'s MPC rows, the same task and limit).
Nothing is measured here: a claim whose table is missing is "not measured".

Verdicts follow stated rules (:data:`RULES`), never tuning: "holds", "does not hold", or "holds only
under stated conditions" (the conditions named in the row).
"""

from __future__ import annotations

import csv
from pathlib import Path

from flexopt.studies.paper_claims import AFTER_ARRIVAL_S, MPC, MPC_CONTINUOUS
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["CLAIMS_COLUMNS", "RULES", "claims", "write_claims"]

CLAIMS_COLUMNS = ("claim", "section", "paper", "measured", "number", "verdict", "rule")

HOLDS, FAILS, CONDITIONAL, UNMEASURED = ("holds", "does not hold", "holds only under stated conditions",
                                         "not measured")

#: the rule behind each verdict, as printed in the table
RULES = {
    "fig2": "holds if the nonlinearity's max error during the move exceeds half of Fig. 2's total max error "
            "during the move",
    "no_residual": "holds if the paper's plan itself leaves less than 1 nm after the move on its design model; "
                   "conditional (with the exact plan) if the exact plan leaves below 1 % of the paper plan's "
                   "residual there and below 10 µm on the evaluation plant",
    "converge": "holds if path following's residual vibration and final offset are both below 1 µm on the design "
                "model and on the evaluation plant; conditional if only on the design model",
    "mismatch": "holds if the nonlinearity adds less than 1 µm to the exact plan's error during the move",
    "permanent": "holds if reference tracking does not decay to 1 % of a 1 mm deflection after arrival on the "
                 "evaluation plant (no decay time, or one less than 1 s before the run's end); a run that did not "
                 "complete is not measured",
    "removes": "holds if path following decays to 1 % of the deflection (at least 1 s before the run's end) on "
               "every plant; conditional if only on some (named); a run that did not complete is not measured",
    "robust": "holds if path following's median residual vibration (offset removed) over the mismatch draws on "
              "the evaluation plant is below reference tracking's",
    "lqr": "holds if every entry and every closed-loop pole modulus is within 1 %; conditional if only the "
           "entries are",
    "mpc_limit": "holds if the MPC's peak command is at most the task's limit in every motion run (its continuous "
                 "law on the design model, sampled on the design model, sampled on the evaluation plant); "
                 "conditional if only in some (named); a run that did not complete is not measured",
}


def _read(path: Path, columns: tuple) -> list[dict] | None:
    """The table's rows, or None when it is missing or lacks one of ``columns`` (then its claims
    are "not measured")."""
    if not path.is_file():
        return None
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        if not set(columns) <= set(reader.fieldnames or ()):
            return None
        return rows


def _num(v) -> float | None:
    if v is None or v == "":
        return None
    try:
        return float(v)
    except ValueError:
        return None


def _find(rows, **match):
    for r in rows or ():
        if all(r.get(k) == v or (callable(v) and v(r.get(k))) for k, v in match.items()):
            return r
    return None


#: after arrival, a decay counts only if the run then stays in the band for this long [s]
DECAY_DWELL_S = 1.0


def _complete(r) -> bool:
    """A run that completed (a diverged or failed one has no metrics to judge)."""
    return r.get("status") == "optimal"


def _complete_mpc(r) -> bool:
    """An MPC run that completed: its status is its worst step's, and a step that could not keep
    the torque bound (``infeasible``: softened) or solved inaccurately still moved the arm; only a
    plant simulation that diverged (or no status) leaves nothing to judge."""
    return r.get("status") not in (None, "", "diverged")


def _decayed(r) -> bool:
    d = _num(r["decay_time_s"])
    return d is not None and d <= AFTER_ARRIVAL_S - DECAY_DWELL_S


def _decay_text(r) -> str:
    d = _num(r["decay_time_s"])
    return "never decays" if d is None else f"decays in {d:.3g} s"


def _um(v) -> str:
    return "–" if v is None else f"{v * 1e6:.3g} µm"


def _median(values):
    v = sorted(x for x in values if x is not None)
    if not v:
        return None
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def claims(tables: Path) -> list[dict]:
    """One row per claim (:data:`CLAIMS_COLUMNS`), from the tables in ``tables``."""
    tables = Path(tables)
    causes = _read(tables / "tracking_causes.csv", ("task", "cause", "max_error_move_m", "max_error_after_m"))
    pc = _read(tables / "paper_claims.csv", ("section", "case", "controller", "plant", "status", "residual_vibration_m",
                                             "final_offset_m", "decay_time_s", "spectral_radius"))
    mc = _read(tables / "montecarlo_evaluation.csv", ("nominal", "controller", "residual_vibration_m"))
    pv = _read(tables / "paper_vs_flexopt.csv", ("quantity", "paper", "flexopt", "rel_diff"))
    rows = []

    def add(key, section, paper, measured, number, verdict):
        rows.append({"claim": key, "section": section, "paper": paper, "measured": measured, "number": number,
                     "verdict": verdict, "rule": RULES[key]})

    # 5.1: Fig. 2's error is the nonlinearity's
    quote = ("\"The tracking error is very small, and this error is due to the fact that the simulated model is "
             "quadratic in the deformation and not linear as assumed for the controller\"")
    fig2 = [r for r in causes or () if r["task"].startswith("Fig. 2")]
    total = _find(fig2, cause="all (Fig. 2 as run)")
    nl = _find(fig2, cause="(b) nonlinearity")
    rnd = _find(fig2, cause="(c) eq. (17) as printed")
    plan = _find(fig2, cause="(a) the plan's form")
    t = abs(_num(total["max_error_move_m"]) or 0.0) if total else 0.0
    if total and nl and rnd and plan and t > 0:
        parts = {k: abs(_num(r["max_error_move_m"]) or 0.0) for k, r in
                 (("nonlinearity", nl), ("rounding of eq. (17)", rnd), ("plan's form", plan))}
        share = parts["nonlinearity"] / t
        add("fig2", "5.1", quote, "Fig. 2's max tip error during the move, and what the plan's form, planning on "
            "the printed (rounded) eq. (17) and the nonlinear model each add (tables/tracking_causes.md)",
            f"total {_um(t)}: " + ", ".join(f"{k} {_um(v)}" for k, v in parts.items())
            + f" (nonlinearity {share:.0%} of the total)", HOLDS if share > 0.5 else FAILS)
    else:
        add("fig2", "5.1", quote, "tables/tracking_causes.csv", "–", UNMEASURED)

    # 5.1: point-to-point motion without residual vibration
    quote = "\"point to point motion without residual vibration\" (Fig. 3)"
    paper_plan = _find(causes, cause="(a) the plan's form", task=lambda s: s and s.startswith("study task"))
    floor = _find(causes, cause="none (numerical floor)")
    rt_eval = _find(pc, section="motion", case="evaluation plant", controller=lambda s: s and s.startswith("reference"))
    if paper_plan and floor and rt_eval:
        after_paper = abs(_num(paper_plan["max_error_after_m"]) or 0.0)
        after_exact = abs(_num(floor["max_error_after_m"]) or 0.0)
        vib_eval = _num(rt_eval["residual_vibration_m"])
        ok_design = after_exact < 0.01 * after_paper
        ok_eval = vib_eval is not None and vib_eval < 1e-5
        verdict = HOLDS if after_paper < 1e-9 else (
            CONDITIONAL + ": with the exact plan (finite cancellation, from rest), not the paper's form"
            if ok_design and ok_eval else FAILS)
        add("no_residual", "5.1", quote, "residual after the move: the paper's plan and the exact plan (finite/rest) "
            "on the linear design model; the exact plan on the evaluation plant (residual vibration, last 1 s)",
            f"paper plan {_um(after_paper)}, exact plan {_um(after_exact)}; evaluation plant {_um(vib_eval)}",
            verdict)
    else:
        add("no_residual", "5.1", quote, "tables/tracking_causes.csv, tables/paper_claims.csv", "–", UNMEASURED)

    # 5.1/6: good results in the presence of the higher-order deformation terms
    quote = "\"Very good results were obtained in the presence of model mismatch due to the higher order terms\""
    nl_task = _find(causes, cause="(b) nonlinearity", task=lambda s: s and s.startswith("study task"))
    if nl_task:
        v = abs(_num(nl_task["max_error_move_m"]) or 0.0)
        add("mismatch", "6", quote, "what the nonlinear model adds to the exact plan's tip error during the move",
            _um(v), HOLDS if v < 1e-6 else FAILS)
    else:
        add("mismatch", "6", quote, "tables/tracking_causes.csv", "–", UNMEASURED)

    # 5.2: the tracking error and the deformation converge to zero
    quote = "\"the tracking error and the end-effector deformation converge to zero\""
    pf_design = _find(pc, section="motion", case="design model", controller=lambda s: s and s.startswith("path"))
    pf_eval = _find(pc, section="motion", case="evaluation plant", controller=lambda s: s and s.startswith("path"))
    loop = _find(pc, section="stability", case="evaluation arm, lag + viscous friction",
                 controller=lambda s: s and s.startswith("path"))
    if pf_design and pf_eval:
        def small(r):
            v, o = _num(r["residual_vibration_m"]), _num(r.get("final_offset_m"))
            return v is not None and o is not None and v < 1e-6 and abs(o) < 1e-6, v, o
        ok_d, vd, od = small(pf_design)
        ok_e, ve, oe = small(pf_eval)
        rho = _num(loop["spectral_radius"]) if loop else None
        add("converge", "5.2", quote, "path following's residual vibration and final offset over the last second "
            "of the 5 s move, nonlinear design model (full state) and evaluation plant (Kalman filter); the "
            "sampled loop's spectral radius there",
            f"design model {_um(vd)} (offset {_um(od)}); evaluation plant {_um(ve)} (offset {_um(oe)})"
            + (f", spectral radius {rho:.6f}" if rho else ""),
            HOLDS if ok_d and ok_e else (CONDITIONAL + ": on the design model with the full state" if ok_d else FAILS))
    else:
        add("converge", "5.2", quote, "tables/paper_claims.csv", "–", UNMEASURED)

    # 6: reference tracking becomes passive and leaves a permanent vibration
    quote = ("\"when the reference achieves the final value, the controller becomes passive ... resulting on a "
             "permanent vibration\"")
    after = [r for r in pc or () if r["section"] == "after arrival"]
    rt_after = [r for r in after if r["controller"].startswith("reference")]
    ev = _find(rt_after, plant="evaluation plant")
    if ev is not None and _complete(ev):
        parts = [f"{r['plant']}: {_decay_text(r)}" for r in rt_after]
        add("permanent", "6", quote, "a 1 mm tip deflection at rest at yf, the joint PD about its final reference: "
            "time to decay to 10 µm (1 %)", "; ".join(parts), FAILS if _decayed(ev) else HOLDS)
    else:
        add("permanent", "6", quote, "tables/paper_claims.csv", "–", UNMEASURED)

    # 6: path following removes the perturbation even at the final value
    quote = "\"Even when the system reaches the final value, it still removes the external perturbation\""
    pf_after = [r for r in after if r["controller"].startswith("path")]
    if pf_after and all(_complete(r) for r in pf_after):
        decayed = [r["plant"] for r in pf_after if _decayed(r)]
        parts = [f"{r['plant']}: {_decay_text(r)}" for r in pf_after]
        verdict = HOLDS if len(decayed) == len(pf_after) else (
            CONDITIONAL + ": only on " + "; ".join(decayed) if decayed else FAILS)
        add("removes", "6", quote, "the same 1 mm deflection under path following's law at the end of its path",
            "; ".join(parts), verdict)
    else:
        add("removes", "6", quote, "tables/paper_claims.csv", "–", UNMEASURED)

    # 6: path following is the more robust controller
    quote = "\"the path-following controller is a much more developed and robust controller\""
    if mc:
        draws = [r for r in mc if r.get("nominal") in ("False", "false", "0")]
        med = {c: _median([_num(r["residual_vibration_m"]) for r in draws if r["controller"] == c])
               for c in ("tracking", "path")}
        n = sum(r["controller"] == "path" for r in draws)
        if None not in med.values():
            unstable = (f"; path following's sampled loop is unstable on the evaluation arm (spectral radius "
                        f"{_num(loop['spectral_radius']):.6f}), on every draw as on the nominal arm"
                        if loop and (_num(loop["spectral_radius"]) or 0.0) >= 1.0 else "")
            add("robust", "6", quote, "residual vibration (offset removed, last second) over the ±10 % mismatch draws "
                "on the evaluation plant, median", f"reference tracking {_um(med['tracking'])}, path following "
                f"{_um(med['path'])} ({n} draws){unstable}", HOLDS if med["path"] < med["tracking"] else FAILS)
        else:
            add("robust", "6", quote, "tables/montecarlo_evaluation.csv", "–", UNMEASURED)
    else:
        add("robust", "6", quote, "tables/montecarlo_evaluation.csv", "–", UNMEASURED)

    # 5.2: the Matlab LQR gives (30)
    quote = "\"the Matlab LQR function was used yielding the following gains\" (30)"
    gains = [r for r in pv or () if r["quantity"].startswith("gain (30)")]
    moduli = [r for r in pv or () if r["quantity"].startswith("closed-loop pole modulus")]
    if gains and moduli:
        worst = max(abs(_num(r["rel_diff"]) or 0.0) for r in gains)
        pole_diff = max(abs(_num(r["rel_diff"]) or 0.0) for r in moduli)
        fast = moduli[0]
        add("lqr", "5.2", quote, "flexopt's LQR (Q = 1e5 C_tip' C_tip + 0.085 e1 e1', R = 1) against the printed "
            "entries, and the closed-loop pole moduli of each", f"largest entry difference {worst:.2%}; largest "
            f"pole-modulus difference {pole_diff:.0%} (fastest {_num(fast['paper']):.4g} rad/s with (30), "
            f"{_num(fast['flexopt']):.4g} with the LQR gain)",
            HOLDS if worst < 0.01 and pole_diff < 0.01 else (CONDITIONAL + ": the entries only" if worst < 0.01
                                                              else FAILS))
    else:
        add("lqr", "5.2", quote, "tables/paper_vs_flexopt.csv", "–", UNMEASURED)

    # flexopt's own: the MPC on the path speed keeps the torque limit
    quote = ("flexopt: the MPC decides gamma_ddot so that \"|u| <= umax\" holds over a receding horizon; it \"keeps "
             "its torque limit in its prediction (the continuous law on the true state)\" (docs/guide/mpc.md, docs/guide/evaluation.md)")
    runs = [("continuous law, design model", _find(pc, section="motion", controller=MPC, plant=MPC_CONTINUOUS)),
            ("sampled, design model", _find(pc, section="motion", controller=MPC, case="design model")),
            ("sampled, evaluation plant", _find(pc, section="motion", controller=MPC, case="evaluation plant"))]
    limits = {_num(r.get("torque_limit")) for _, r in runs if r is not None}
    limit = limits.pop() if len(limits) == 1 else None  # the task's limit, one for every run
    mpc_loop = _find(pc, section="stability", case="evaluation arm, lag + viscous friction", controller=MPC)
    if limit and all(r is not None and _complete_mpc(r) and _num(r.get("peak_command")) is not None
                     for _, r in runs):
        held = [name for name, r in runs if _num(r["peak_command"]) <= limit]
        parts = [f"{name}: peak {_num(r['peak_command']) * 1e3:.4g} mN m"
                 + (f", {_num(r.get('time_over_limit_s')):.3g} s over" if _num(r.get("time_over_limit_s")) else "")
                 + (f", {int(_num(r['mpc_softened_steps']))} steps softened" if _num(r.get("mpc_softened_steps"))
                    else "")
                 for name, r in runs]
        rho = _num(mpc_loop["spectral_radius"]) if mpc_loop else None
        add("mpc_limit", "flexopt", quote, "the MPC's peak command against the task's limit "
            f"({limit * 1e3:.4g} mN m, the exact plan's peak) on the same task and path as path following",
            "; ".join(parts) + (f"; its inner law's sampled loop on the evaluation arm: spectral radius {rho:.6f}"
                                if rho else ""),
            HOLDS if len(held) == len(runs) else (CONDITIONAL + ": only " + "; ".join(held) if held else FAILS))
    else:
        add("mpc_limit", "flexopt", quote, "tables/paper_claims.csv (MPC rows)", "–", UNMEASURED)
    return rows


def write_claims(rows: list[dict], directory, name: str = "claims") -> tuple[Path, Path]:
    """``<name>.csv`` (:data:`CLAIMS_COLUMNS`) and ``<name>.md``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv_path = write_rows(rows, directory / f"{name}.csv", CLAIMS_COLUMNS)
    md = markdown_table(["§", "the paper says", "measured", "number", "verdict"],
                        ([r["section"], r["paper"], r["measured"], r["number"], f"**{r['verdict']}** ({r['rule']})"]
                         for r in rows))
    md_path = directory / f"{name}.md"
    md_path.write_text(md + "\n")
    return csv_path, md_path
