"""`flexopt reproduce`: every study runs or is reported as an error, its outputs and index entries
exist, and the cheap problems reproduce the committed ``results/`` (golden values, derived
tolerances)."""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flexopt.cli import main
from flexopt.registry import solve_file

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
U = np.finfo(float).eps / 2  # unit round-off

EXPECTED = [
    "model/model.png",
    "paper_stable_inversion/fig2_tracking_error.png",
    "paper_stable_inversion/fig3_tip_deflection.png",
    "paper_stable_inversion/fig4_torque.png",
    "paper_path_following/fig5_desired_path.png",
    "paper_path_following/fig6_tracking_error.png",
    "paper_path_following/fig7_deformation.png",
    "paper_path_following_fast/fig5_desired_path.png",
    "paper_path_following_fast/fig6_tracking_error.png",
    "paper_path_following_fast/fig7_deformation.png",
    "mpc_path_following/mpc_torque.png",
    "direct_min_time/direct.png",
    "tables/paper_vs_flexopt.md",
    "tables/claims.md",
    "tables/analytic_vs_optimized.md",
    "tables/analytic_vs_optimized.png",
    "tables/min_time_table.md",
    "tables/min_time_table.csv",
    "tables/tracking_vs_path.md",
    "tables/paper_claims.md",
    "tables/paper_claims.png",
    "tables/mpc_vs_path_following.md",
    "tables/montecarlo.csv",
    "tables/montecarlo_summary.md",
    "tables/montecarlo.png",
    "tables/montecarlo_evaluation_summary.md",
    "tables/montecarlo_evaluation.png",
]


#: problem files whose full runs are tested on their own (figures, summaries, golden values:
#: tests/test_inversion_cli.py and the session fixture of conftest.py, tests/test_paper_figures.py,
#: tests/test_pathfollow_problem.py, tests/test_divergence_and_validity.py); the reproduce test takes
#: their committed output directories instead of rerunning them (minutes of closed loops)
COMMITTED_PROBLEMS = ("paper_stable_inversion", "paper_path_following", "paper_path_following_fast")


def _cheap_problems(tmp_path) -> Path:
    """Every problem file of ``problems/``, the MPC showcase trimmed to 0.6 s (its path ends near
    0.31 s) on its primary model without the baselines (tests/test_mpc_baselines.py), the others as
    they are."""
    d = tmp_path / "problems"
    d.mkdir()
    for f in sorted((ROOT / "problems").glob("*.toml")):
        text = f.read_text()
        if f.stem == "mpc_path_following":
            for old, new in (("duration = 1.0 ", "duration = 0.6 "), ("duration = 1.5 ", "duration = 0.6 "),
                             ("window_s = 0.5 ", "window_s = 0.25 "), ("baselines = true", "baselines = false"),
                             ("both_models = true", "both_models = false")):
                assert old in text, old  # the file changed: adapt the trimming
                text = text.replace(old, new)
        (d / f.name).write_text(text)
    return d


@pytest.mark.slow
def test_reproduce_fast_writes_every_listed_file(tmp_path, monkeypatch, min_time_fast_rows,
                                                analytic_vs_optimized_fast):
    import shutil

    import flexopt.reproduce as rp
    from flexopt.reproduce import STUDIES, STUDY_DIRS, STUDY_OUTPUTS

    real_solve, solved = rp.solve_file, []

    def solve(f, out_dir):
        f, out_dir = Path(f), Path(out_dir)
        if f.stem not in COMMITTED_PROBLEMS:
            solved.append(f.stem)
            return real_solve(f, out_dir)
        shutil.copytree(RESULTS / f.stem, out_dir, dirs_exist_ok=True)
        summary = json.loads((out_dir / "summary.json").read_text())
        return out_dir, summary, 0

    monkeypatch.setattr(rp, "solve_file", solve)
    # the two design studies' fast tables as their own tests compute them (session fixtures, conftest.py):
    # the same function and arguments, run once per session
    import flexopt.studies.analytic_vs_optimized as avo
    import flexopt.studies.min_time as mt

    monkeypatch.setattr(mt, "min_time_table", lambda fast=False: min_time_fast_rows if fast else pytest.fail("fast"))
    monkeypatch.setattr(avo, "analytic_vs_optimized",
                        lambda fast=False: analytic_vs_optimized_fast if fast else pytest.fail("fast"))
    out = tmp_path / "results"
    problems = _cheap_problems(tmp_path)
    assert main(["reproduce", "--out", str(out), "--problems", str(problems), "--fast"]) == 0
    assert sorted(solved + list(COMMITTED_PROBLEMS)) == sorted(f.stem for f in problems.glob("*.toml"))
    for rel in EXPECTED:
        f = out / rel
        assert f.is_file() and f.stat().st_size > 200, rel
    index = (out / "README.md").read_text()
    for rel in EXPECTED:
        if rel.endswith(".png"):
            assert f"]({rel})" in index, rel
    assert (out / "model" / "model.png").stat().st_size > 1000 and "model/model.png" in index
    assert "| design |" in index and "rigid-body bound" in index  # the min-time table is shown
    assert "motion time [s]" in index and "torque ends [s]" in index
    assert "draws over the limit" in index  # the Monte Carlo outcomes are repeated in the index
    assert index.index("## The paper against flexopt") < index.index("## The arm model")  # the paper first
    mpc_table = (out / "tables" / "mpc_vs_path_following.md").read_text()
    assert "MPC on the evaluation plant (kalman observer" in mpc_table  # the showcase's [evaluate] row
    entries = json.loads((out / "index.json").read_text())
    assert {e["section"] for e in entries} >= {"The arm model", "Problems", "Comparison tables", "Robustness"}
    # every study has exactly one entry, ran, and every output it declares exists and is shown
    by_study = {e["study"]: e for e in entries if "study" in e}
    assert set(by_study) == set(STUDIES)
    for name in STUDIES:
        e = by_study[name]
        assert e["status"] == "ok", e
        assert {f"{STUDY_DIRS.get(name, 'tables')}/{f}" for f in STUDY_OUTPUTS[name]} <= set(e["outputs"]), name
        for rel in e["outputs"]:
            assert (out / rel).is_file() and (out / rel).stat().st_size > 200, rel
        for rel in e["figures"]:
            assert f"]({rel})" in index, rel
        for rel in e["tables"]:
            assert f"Table `{rel}`" in index, rel
    # every problem file got its directory with a summary
    for f in (ROOT / "problems").glob("*.toml"):
        assert (out / f.stem / "summary.json").is_file(), f.name


# ------------------------------------------------------------------ a study that cannot run
def _fake_studies(monkeypatch, incomplete=()):
    """Replace the three cheap studies by writers of their declared files (``incomplete``: skip those)."""
    import flexopt.studies.analytic_vs_optimized as avo
    import flexopt.studies.min_time as mt
    import flexopt.studies.tracking_vs_path as tvp

    def writer(*names):
        def write(rows, *rest):
            d = Path(rest[-1])
            d.mkdir(parents=True, exist_ok=True)
            paths = []
            for n in names:
                p = d / n
                if n not in incomplete:
                    p.write_text("| fake table |\n|---|\n" + "x" * 300 + "\n")
                paths.append(p)
            return paths
        return write

    monkeypatch.setattr(avo, "analytic_vs_optimized", lambda fast=False: ([], {}))
    monkeypatch.setattr(avo, "write_analytic_vs_optimized", writer("analytic_vs_optimized.csv",
                                                                   "analytic_vs_optimized.md",
                                                                   "analytic_vs_optimized.png"))
    monkeypatch.setattr(mt, "min_time_table", lambda fast=False: [])
    monkeypatch.setattr(mt, "write_table", writer("min_time_table.csv", "min_time_table.md"))
    from flexopt.reproduce import STUDY_OUTPUTS

    monkeypatch.setattr(tvp, "run_study", lambda out_dir, cases=None, **kw:
                        {"paths": writer(*STUDY_OUTPUTS["tracking_vs_path"])([], out_dir)})
    import flexopt.studies.paper_claims as pc

    monkeypatch.setattr(pc, "paper_claims", lambda fast=False, runs=None: [])
    write_pc = writer("paper_claims.csv", "paper_claims.md", "paper_claims.png")
    monkeypatch.setattr(pc, "write_paper_claims", lambda rows, directory, runs=None: write_pc(rows, directory))
    import flexopt.studies.beam_fit as bf
    from flexopt.reproduce import STUDY_OUTPUTS

    def fake_beam_fit(fast=False, out_dir="results/model", **kw):
        return {"paths": writer(*STUDY_OUTPUTS["beam_fit"])([], out_dir), "text": "fake"}

    monkeypatch.setattr(bf, "run_study", fake_beam_fit)


def test_a_study_that_cannot_be_imported_is_an_error_named_in_stderr_and_index(tmp_path, monkeypatch, capsys):
    """The Monte Carlo study's module missing (as when a dependency is): formerly skipped, exit 0."""
    _fake_studies(monkeypatch)
    monkeypatch.setitem(sys.modules, "flexopt.studies.montecarlo", None)  # import raises ImportError
    out = tmp_path / "res"
    start = time.perf_counter()
    code = main(["reproduce", "--out", str(out), "--problems", str(tmp_path / "none"), "--fast"])
    wall = time.perf_counter() - start
    assert code != 0
    err = capsys.readouterr().err
    assert "montecarlo" in err
    entries = json.loads((out / "index.json").read_text())
    # every entry, failed ones too, has its step's wall time; the steps run one after another inside the
    # call, so their times (the model step's two entries counted once) sum to at most the call's wall time
    assert all(isinstance(e["elapsed_s"], float) and e["elapsed_s"] >= 0 for e in entries), entries
    steps = {(e["study"] if "study" in e else e["section"]): e["elapsed_s"] for e in entries}
    assert sum(steps.values()) <= wall + 5e-4 * len(steps)  # each elapsed_s rounded to 1 ms
    for name in ("model", *(e["study"] for e in entries if "study" in e)):
        assert f"flexopt: {'study:' if name != 'model' else ''}{name} took " in err, name
    failed = [e for e in entries if e.get("status") == "failed"]
    # both Monte Carlo studies (design plant, evaluation plant) live in the missing module
    assert [e["study"] for e in failed] == ["montecarlo", "montecarlo_evaluation"]
    assert "montecarlo" in (out / "README.md").read_text()
    ok = {e["study"] for e in entries if e.get("status") == "ok"}
    assert ok == {"paper_vs_flexopt", "analytic_vs_optimized", "min_time", "tracking_vs_path", "paper_claims",
                  "beam_fit", "claims"}


def test_a_study_that_does_not_write_its_outputs_is_an_error(tmp_path, monkeypatch, capsys):
    _fake_studies(monkeypatch, incomplete=("min_time_table.csv",))
    monkeypatch.setitem(sys.modules, "flexopt.studies.montecarlo", None)
    out = tmp_path / "res"
    assert main(["reproduce", "--out", str(out), "--problems", str(tmp_path / "none"), "--fast"]) != 0
    err = capsys.readouterr().err
    assert "min_time" in err and "min_time_table.csv" in err
    failed = {e["study"] for e in json.loads((out / "index.json").read_text()) if e.get("status") == "failed"}
    assert failed == {"min_time", "montecarlo", "montecarlo_evaluation"}


# ------------------------------------------------------------------ golden values
def _committed(name):
    return json.loads((RESULTS / name / "summary.json").read_text())


def _shared(new: dict, ref: dict, keys):
    """The keys present in both summaries (another run may have added keys)."""
    return [k for k in keys if k in new and k in ref]


@pytest.fixture(scope="module")
def exact_case(tmp_path_factory):
    """``problems/paper_stable_inversion.toml`` without its ``[closed_loop]`` table (the design's
    summary keys are the same; the closed-loop simulations are what makes the file slow)."""
    import tomllib

    d = tmp_path_factory.mktemp("golden")
    text = (ROOT / "problems" / "paper_stable_inversion.toml").read_text()
    head, sep, tail = text.partition("\n[closed_loop]")
    assert sep and "\n[" not in tail  # [closed_loop] is the last table: cutting it keeps the others
    f = d / "exact.toml"
    f.write_text(head + "\n")
    assert "closed_loop" not in tomllib.loads(f.read_text())
    _, summary, code = solve_file(f, d / "exact")
    assert code == 0
    return summary


def _exact_case_program():
    """The exact case's program and basis coefficients (for the tolerances only)."""
    from flexopt.inversion import OutputPlan, stable_inversion
    from flexopt.plant import TransferFunctionPlant

    ref = _committed("paper_stable_inversion")
    plant = TransferFunctionPlant(ref["plant"]["num"], ref["plant"]["den"])
    res = stable_inversion(plant, OutputPlan(tf=ref["tf"], yf=ref["yf"], n_initial=ref["n_initial"],
                                             n_final=ref["n_final"], cancellation=ref["cancellation"]))
    return res


def test_exact_case_coefficients_match_the_committed_results(exact_case):
    """The coefficients solve the square system (21) of condition kappa (the summary's
    ``condition_number``, in the scaled Legendre basis ``c`` it is solved in). A backward-stable
    solve of a p x p system gives ``||dc|| <= p u kappa ||c||`` per run, so two runs (this machine
    and the one that wrote ``results/``) differ by at most twice that; the monomials are
    ``a = M c`` (exact map M), so ``|da_i| <= (|M| 1)_i ||dc||_inf`` plus each run's rounding of
    the product, ``p u (|M| |c|)_i``."""
    ref = _committed("paper_stable_inversion")
    new = exact_case
    assert new["status"] == ref["status"] == "optimal"
    res = _exact_case_program()
    prog, c = res.program, res.basis_coefficients
    p = c.size
    M = np.column_stack([prog.monomial_coefficients(e) for e in np.eye(p)])
    kappa = max(new["condition_number"], ref["condition_number"])
    dc = 2 * p * U * kappa * np.linalg.norm(c)
    tol = np.abs(M) @ np.full(p, dc) + 2 * p * U * (np.abs(M) @ np.abs(c))
    a_new, a_ref = np.array(new["coefficients"]), np.array(ref["coefficients"])
    assert a_new.shape == a_ref.shape == (p,)
    assert np.all(np.abs(a_new - a_ref) <= tol), (np.abs(a_new - a_ref) / tol).max()
    # the bound is loose where |M| amplifies (up to 1e-3 of a_5, ~1e-6 of the larger ones) but
    # still fixes every coefficient that carries the plan to two or more digits
    big = np.abs(a_ref) > 1e-6
    assert np.all(tol[big] < 1e-2 * np.abs(a_ref[big]))


def test_exact_case_peak_matches_the_committed_results(exact_case):
    """``tau = Phi c`` is linear in the coefficients: ``|d tau| <= max_t sum_j |Phi_j(t)| ||dc||_inf``
    with ``||dc||`` bounded as in the coefficient test, plus the rounding of evaluating the sum in
    each run, ``p u max_t sum_j |Phi_j(t) c_j|``; the peak moves by no more than the torque."""
    ref = _committed("paper_stable_inversion")
    new = exact_case
    res = _exact_case_program()
    prog, c = res.program, res.basis_coefficients
    p = c.size
    t = np.linspace(0.0, np.nextafter(res.tf, 0), 20001)
    Phi, _ = prog.torque_matrix(t)
    Phi = np.abs(Phi)
    kappa = max(new["condition_number"], ref["condition_number"])
    dc = 2 * p * U * kappa * np.linalg.norm(c)
    tol = float(np.max(Phi.sum(axis=1)) * dc + 2 * p * U * np.max(Phi @ np.abs(c)))
    assert abs(new["peak_torque"] - ref["peak_torque"]) <= tol, (new["peak_torque"], ref["peak_torque"], tol)
    assert tol < 1e-6 * ref["peak_torque"]  # the peak is fixed to six digits or more
    for k in _shared(new, ref, ["peak_time_s"]):
        # the peak is a smooth maximum: its time is fixed only to sqrt(tol / |tau''|) (~1e-4 s here)
        tau2 = np.abs(prog.torque_matrix(np.array([ref[k]]), derivative=2)[0] @ c)[0]
        assert abs(new[k] - ref[k]) <= math.sqrt(2 * tol / tau2) + 1e-12 * res.tf


def test_direct_min_time_matches_the_committed_results(tmp_path):
    """The minimum time is found by bisection on tf: each run's true minimum lies in its final
    bracket ``[lo, tf]``, so two runs agree within the wider bracket. The rigid-body bound is a
    closed form of a few roundings (64 u)."""
    ref = _committed("direct_min_time")
    _, new, code = solve_file(ROOT / "problems" / "direct_min_time.toml", tmp_path / "direct")
    assert code == 0 and new["status"] == ref["status"] == "optimal"
    width = max(new["tf"] - new["bracket"][0], ref["tf"] - ref["bracket"][0])
    assert 0 < width < 1e-3
    assert abs(new["tf"] - ref["tf"]) <= width
    for k in _shared(new, ref, ["rigid_bound_s"]):
        assert new[k] == pytest.approx(ref[k], rel=64 * U)
    assert new["tf"] >= new["rigid_bound_s"]


@pytest.mark.slow
def test_path_following_final_error_matches_the_committed_results(tmp_path):
    """The final tracking error is a converged value: it is set by the integrator's error control
    (DOP853, rtol 1e-9, atol 1e-12 on the state), not by the plan, and the closed loop (slowest pole
    -35.3 /s with the printed gain (30), -41.0 /s with the LQR gain) forgets older errors, so both
    runs lie within the error band ``100 (rtol |yf| + atol)`` (the band of the last ~100 steps) and so
    does their difference."""
    ref = _committed("paper_path_following")
    _, new, code = solve_file(ROOT / "problems" / "paper_path_following.toml", tmp_path / "path")
    assert code == 0
    yf = ref["exosystem"]["Q"][0][0]  # the path's final value (the Q row's constant) [rad]
    band = 100 * (1e-9 * abs(yf) + 1e-12)
    for k in _shared(new, ref, ["final_tracking_error", "final_deformation"]):
        assert abs(new[k]) <= band and abs(ref[k]) <= band, (k, new[k], ref[k])
        assert abs(new[k] - ref[k]) <= band
