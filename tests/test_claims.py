"""The claims table: each verdict follows its stated rule from the measured tables it reads."""

import pytest

from flexopt.studies.claims import CLAIMS_COLUMNS, claims, write_claims
from flexopt.studies.tables import write_rows

RT, PF = "reference tracking (inversion + joint PD)", "path following (internal model + LQR)"
MPC = "MPC on gamma_ddot (same path and inner law)"
CONTINUOUS = "nonlinear design model, continuous inner law on the true state"
LIMIT = 6.1411e-3  # the task's limit (the exact plan's peak)


def test_labels_are_the_producers():
    """The labels these tables are written with are the study's (a renamed label would turn a
    verdict into "not measured" without an error)."""
    from flexopt.studies import paper_claims as pc

    assert (pc.RT, pc.PF, pc.MPC, pc.MPC_CONTINUOUS) == (RT, PF, MPC, CONTINUOUS)


def _tables(tmp_path, *, nl=4e-7, rnd=4e-6, rt_decay="1.8", pf_decays=("1.2", "", ""), status="optimal",
            mpc_peaks=(29.1e-3, 29.7e-3, 33.6), mpc_status="infeasible", mpc=True, mpc_limit=LIMIT):
    t = tmp_path / "tables"
    t.mkdir(parents=True)
    task, fig = "study task (tf = 2.7 s, yf = -0.35 m, 5 s)", "Fig. 2 (problems/paper_stable_inversion.toml, 4 s)"
    write_rows([
        {"task": task, "cause": "none (numerical floor)", "max_error_move_m": 1e-13, "max_error_after_m": 1e-13},
        {"task": task, "cause": "(a) the plan's form", "max_error_move_m": 1.3e-6, "max_error_after_m": 9.8e-7},
        {"task": task, "cause": "(b) nonlinearity", "max_error_move_m": 1.3e-7, "max_error_after_m": 1e-12},
        {"task": fig, "cause": "all (Fig. 2 as run)", "max_error_move_m": nl + rnd + 1e-7, "max_error_after_m": 0.0},
        {"task": fig, "cause": "(a) the plan's form", "max_error_move_m": 1e-7, "max_error_after_m": 0.0},
        {"task": fig, "cause": "(c) eq. (17) as printed", "max_error_move_m": rnd, "max_error_after_m": 0.0},
        {"task": fig, "cause": "(b) nonlinearity", "max_error_move_m": nl, "max_error_after_m": 0.0},
    ], t / "tracking_causes.csv", ["task", "cause", "max_error_move_m", "max_error_after_m"])
    plants = ("nonlinear design model, ideal actuator, full state",
              "nonlinear design model, saturated at the limit, full state", "evaluation plant")
    rows = [{"section": "motion", "case": "design model", "controller": PF, "residual_vibration_m": 3e-7,
             "final_offset_m": 5e-8},
            {"section": "motion", "case": "evaluation plant", "controller": PF, "residual_vibration_m": 4.6e-4,
             "final_offset_m": -1.3e-4},
            {"section": "motion", "case": "evaluation plant", "controller": RT, "residual_vibration_m": 3.6e-6,
             "final_offset_m": 3e-7},
            {"section": "stability", "case": "evaluation arm, lag + viscous friction", "controller": PF,
             "spectral_radius": 1.00188}]
    if mpc:
        rows += [{"section": "motion", "case": c, "controller": MPC, "plant": p, "status": mpc_status,
                  "peak_command": u, "time_over_limit_s": 0.3 if u > LIMIT else 0.0, "mpc_softened_steps": 36,
                  "torque_limit": mpc_limit}
                 for (c, p), u in zip((("design model, continuous law", CONTINUOUS),
                                       ("design model", "nonlinear design model, ideal actuator, full state"),
                                       ("evaluation plant", "evaluation plant")), mpc_peaks)]
        rows.append({"section": "stability", "case": "evaluation arm, lag + viscous friction", "controller": MPC,
                     "spectral_radius": 1.00188})
    rows += [{"section": "after arrival", "controller": RT, "plant": p, "decay_time_s": rt_decay,
              "status": status} for p in plants]
    rows += [{"section": "after arrival", "controller": PF, "plant": p, "decay_time_s": d, "status": status}
             for p, d in zip(plants, pf_decays)]
    write_rows(rows, t / "paper_claims.csv", ["section", "case", "controller", "plant", "status", "residual_vibration_m",
                                               "final_offset_m", "spectral_radius", "decay_time_s", "peak_command",
                                               "time_over_limit_s", "mpc_softened_steps", "torque_limit"])
    gains = [{"quantity": f"gain (30), x{i} entry", "rel_diff": d} for i, d in enumerate((0.0073, -0.0098))]
    moduli = [{"quantity": f"closed-loop pole modulus {i + 1} [rad/s]", "paper": p, "flexopt": q,
               "rel_diff": (q - p) / p} for i, (p, q) in enumerate(((415.7, 273.5), (230.4, 250.8)))]
    write_rows(gains + moduli, t / "paper_vs_flexopt.csv", ["quantity", "paper", "flexopt", "rel_diff"])
    mc = [{"nominal": n, "controller": c, "residual_vibration_m": v} for n in (True, False, False)
          for c, v in (("tracking", 3e-6), ("path", 3e-2), ("mpc", 4e-3))]
    write_rows(mc, t / "montecarlo_evaluation.csv", ["nominal", "controller", "residual_vibration_m"])
    return t


def _verdicts(t):
    return {r["claim"]: r["verdict"] for r in claims(t)}


def test_verdicts_follow_the_rules(tmp_path):
    v = _verdicts(_tables(tmp_path))
    assert v["fig2"] == "does not hold"  # nonlinearity 0.4 of 4.5 µm
    assert v["mismatch"] == "holds"  # 0.13 µm < 1 µm
    # the paper's plan leaves 0.98 µm; the exact one 1e-13 m (and 3.6 µm < 10 µm on the plant)
    assert v["no_residual"].startswith("holds only under stated conditions: with the exact plan")
    assert v["converge"].startswith("holds only under stated conditions: on the design model")
    assert v["permanent"] == "does not hold"  # it decays in 1.8 s
    assert v["removes"] == ("holds only under stated conditions: only on "
                            "nonlinear design model, ideal actuator, full state")
    assert v["robust"] == "does not hold"  # path 3 cm median against 3 µm
    assert v["lqr"] == "holds only under stated conditions: the entries only"
    assert v["mpc_limit"] == "does not hold"  # 29 mN m > 6.14 mN m even with the continuous law


def test_mpc_limit_rule(tmp_path):
    """Every run at or under the limit: holds (the limit itself counts as kept: the rule has no
    tolerance); only the continuous law under it: conditional, naming it; a diverged run or no MPC
    rows (a table from before the MPC row): not measured, and the other claims unaffected."""
    v = _verdicts(_tables(tmp_path / "a", mpc_peaks=(LIMIT, 6.0e-3, 5.9e-3), mpc_status="optimal"))
    assert v["mpc_limit"] == "holds"
    v = _verdicts(_tables(tmp_path / "b", mpc_peaks=(6.0e-3, 1.001 * LIMIT, 0.34)))
    assert v["mpc_limit"] == "holds only under stated conditions: only continuous law, design model"
    v = _verdicts(_tables(tmp_path / "c", mpc_status="diverged"))
    assert v["mpc_limit"] == "not measured"
    v = _verdicts(_tables(tmp_path / "f", mpc_limit=""))  # no limit to judge against
    assert v["mpc_limit"] == "not measured"
    v = _verdicts(_tables(tmp_path / "d", mpc=False))
    assert v["mpc_limit"] == "not measured" and v["removes"] != "not measured"
    row = next(r for r in claims(_tables(tmp_path / "e")) if r["claim"] == "mpc_limit")
    assert "29.1 mN m" in row["number"] and "36 steps softened" in row["number"] and "1.001880" in row["number"]


def test_the_other_side_of_each_rule(tmp_path):
    v = _verdicts(_tables(tmp_path, nl=4e-6, rnd=4e-7, rt_decay="", pf_decays=("1.2", "0.4", "0.5")))
    assert v["fig2"] == "holds" and v["permanent"] == "holds" and v["removes"] == "holds"


def test_a_decay_at_the_end_of_the_run_is_not_a_decay_and_a_failed_run_is_not_measured(tmp_path):
    """A decay time within the last second of the 5 s after-arrival run (an oscillation entering the
    band at the end) does not count; a run that diverged has no verdict."""
    v = _verdicts(_tables(tmp_path / "a", rt_decay="4.5", pf_decays=("1.2", "4.9", "4.99")))
    assert v["permanent"] == "holds"
    assert v["removes"].endswith("only on nonlinear design model, ideal actuator, full state")
    v = _verdicts(_tables(tmp_path / "b", status="diverged"))
    assert v["permanent"] == "not measured" and v["removes"] == "not measured"


def test_missing_tables_are_not_measured_and_the_files_are_written(tmp_path):
    (tmp_path / "paper_claims.csv").write_text("| a table of something else |\n")  # lacks the columns read
    rows = claims(tmp_path)
    assert {r["verdict"] for r in rows} == {"not measured"} and len(rows) == 9
    csv_path, md = write_claims(rows, tmp_path / "out")
    assert csv_path.read_text().splitlines()[0] == ",".join(CLAIMS_COLUMNS)
    assert md.read_text().count("\n") == len(rows) + 2


@pytest.mark.parametrize("claim", ["fig2", "permanent", "removes", "lqr", "mpc_limit"])
def test_each_row_carries_its_rule(tmp_path, claim):
    row = next(r for r in claims(_tables(tmp_path)) if r["claim"] == claim)
    assert row["rule"] and row["number"] != "–"
    assert row["paper"].startswith('"') or (claim == "mpc_limit" and row["paper"].startswith("flexopt: "))
