"""Studies: reference tracking against path following on the same task."""

import pytest

from flexopt.studies.tracking_vs_path import compare_tracking_and_path, write_comparison


@pytest.mark.slow
def test_path_following_removes_what_reference_tracking_leaves(tmp_path):
    from flexopt.studies.tracking_vs_path import COLUMNS, EXACT, PAPER

    rows = compare_tracking_and_path(cases={"nominal": {}, "EI-10%": {"ei": 0.9}, "perturbed": "perturbed"},
                                     duration=5.0)
    by = {(r["case"], r["method"].split(" ")[0], r["plan"]): r for r in rows}
    assert len(by) == len(rows) == 9
    for case in ("nominal", "EI-10%", "perturbed"):
        paper, exact, path = by[(case, "reference", PAPER)], by[(case, "reference", EXACT)], by[(case, "path", "")]
        # all reach the target; path following leaves far less in the last second than the paper's plan
        for r in (paper, exact):
            assert r["final_error"] < 1e-5
        assert path["final_error"] < 1e-6
        assert path["residual_vibration"] < 0.1 * paper["residual_vibration"]
        for r in (paper, exact, path):
            # the shared metrics against the original columns: over the same last second the offset and
            # the oscillation about it are within max |y - yf| there, which is within the residual + |y_ref - yf|
            assert abs(r["final_offset_m"]) <= r["residual_vibration"] + 2e-6
            assert r["residual_vibration_m"] <= 2 * (r["residual_vibration"] + 2e-6)
            assert r["settle_band_m"] == 1e-4 and r["settle_time_s"] is not None and r["settle_time_s"] < 5.0
            assert r["max_deflection_m"] > 0.0
    # the nominal arm, exact plan: at rest the nonlinear terms vanish and the PD damps what they left during
    # the move, so the last second is at the integrator tolerance (rtol 1e-10 of |yf| ~ 3.5e-11 m; 1e-9 m
    # bounds it), while the paper's plan leaves far more
    assert by[("nominal", "reference", EXACT)]["residual_vibration"] <= 1e-9
    assert by[("nominal", "reference", PAPER)]["residual_vibration"] > 100 * 1e-9
    csv_path, md_path = write_comparison(rows, tmp_path)
    assert csv_path.read_text().splitlines()[0] == ",".join(COLUMNS)
    assert COLUMNS[:5] == ("case", "method", "final_error", "residual_vibration", "peak_torque")
    assert md_path.read_text().count("\n") == 2 + len(rows)


@pytest.mark.slow
def test_min_time_table_measures_every_row_alike_and_ranks_by_motion_time(min_time_fast_rows):
    import math

    from flexopt.studies.min_time import exact_case, torque_limit

    rows = min_time_fast_rows  # min_time_table(fast=True), shared with the reproduce test (conftest.py)
    ex = exact_case()
    assert torque_limit() == ex.peak_torque  # the limit is the exact case's computed peak, not 6.139e-3
    times = [r["motion_time_s"] for r in rows]
    assert times == sorted(times)
    by = {r["design"]: r for r in rows}
    exact = by["stable inversion, exact case (paper, p = 12)"]
    assert exact["tf_given"] and exact["peak_torque"] == ex.peak_torque
    for r in rows:
        assert r["peak_torque"] <= ex.peak_torque * (1 + 1e-3), r["design"]  # the spline/polynomial designs: 1e-3
        assert r["torque_end_s"] > 0 and r["motion_time_s"] > 0
        if "minimum time, " in r["design"] and r["design"].startswith("stable inversion"):
            assert r["torque_end_s"] > r["tf_s"] + 0.1, r["design"]  # the tails act after tf
        elif r["designed_on"] != "rigid":
            assert r["torque_end_s"] <= r["tf_s"] + 1e-9, r["design"]
        if math.isfinite(r["motion_time_s"]):
            assert r["motion_time_s"] <= max(r["tf_s"], r["torque_end_s"]) + 1e-9, r["design"]
    rigid = by["rigid-body bound 2 sqrt(abs(yf) / (g tau_max))"]
    assert rows[0] is rigid  # nothing settles before the rigid bang-bang
    flat = by["flatness (python-control flatsys, minimal basis)"]
    assert flat["tf_s"] == pytest.approx(2.898, abs=2e-3)


@pytest.mark.slow
def test_analytic_vs_optimized_has_raw_backend_rows_against_the_150_digit_solution(analytic_vs_optimized_fast):
    import math

    rows, _ = analytic_vs_optimized_fast  # analytic_vs_optimized(fast=True), shared (conftest.py)
    for problem in ("exact case (21), p = 12", "minimum energy, p = 20"):
        by = {r["method"]: r for r in rows if r["problem"] == problem}
        assert set(by) == {"analytic", "casadi", "cvxpy", "casadi (precondition = false)",
                           "cvxpy (precondition = false)"}
        assert math.isnan(by["analytic"]["max_diff_to_analytic"])
        peak = by["analytic"]["peak_torque"]
        for m, r in by.items():
            assert r["status"] == "optimal", m
            # against the 150-digit KKT point: every backend within its solver tolerance (Clarabel 1e-15,
            # IPOPT's default 1e-8 on a problem scaled to O(1)) times the torque's scale
            assert r["max_diff_to_exact"] <= 1e-8 * peak, m
    for r in rows:
        if r["problem"].startswith(("abs(tau)", "minimum time")):
            assert math.isnan(r["max_diff_to_exact"])
        if r["method"] == "analytic" or r["problem"].startswith("minimum time") or (
                r["problem"].startswith("abs(tau)") and r["method"] == "cvxpy"):
            assert math.isnan(r["max_diff_to_analytic"]), r
