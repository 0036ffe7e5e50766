"""Simulations that diverge, the path-following status, and the small-deflection warning.

The user's arm (a 0.8 m link with a 0.05 kg payload) on the section 5.2 path at v_d = 0.5 with the
paper's LQR weights: the nonlinear simulation leaves the model's domain (its mass matrix turns
singular) and must say so (status "diverged", exit 4, the time and the state, no RuntimeWarning);
on the linear model the run converges but the tip deflects 65 % of the link length, which the
summary must flag.
"""

import csv
import dataclasses
import json
import math
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.arm.params import IST_ARM
from flexopt.cli import main
from flexopt.validity import DEFLECTION_WARNING_RATIO

ROOT = Path(__file__).resolve().parents[1]
#: the former figures 5-7 settings (v_d = 2, the LQR gain), kept as the "fast" variant
PAPER = (ROOT / "problems" / "paper_path_following_fast.toml").read_text()
YF = math.pi / 8

USER_ARM = """
[arm]
link_length = 0.8
tip_mass = 0.05
[path]
speed = 0.5
yf = 0.39269908169872414
omega_d = 20.0
duration = {duration}
model = "{model}"
compare = {compare}
[path.timing]
law = "smooth"
k = 10.0
[path.lqr]
preset = "eq30"
"""


def _paper(speed: float, duration: float, model: str = "nonlinear") -> dict:
    text = (PAPER.replace("speed = 2.0 ", f"speed = {speed} ").replace("duration = 5.0", f"duration = {duration}")
            .replace("compare = true", "compare = false").replace('model = "nonlinear"', f'model = "{model}"'))
    assert f"speed = {speed} " in text and f"duration = {duration}" in text
    return tomllib.loads(text)


def _run_path(doc: dict):
    """The ``[path]`` runner without the figures (the summary and the columns are what is judged)."""
    from flexopt.pathfollow.problem import run

    return run(doc, Path("p.toml"))


def _mass_matrix_det_ratio(arm: FlexibleArm, x) -> float:
    """det M(e) / det M(0) of the nonlinear mass matrix [[J0 + e'He, m'], [m, M_ee]], built from M and G."""
    e = np.asarray(x[4:6], dtype=float)
    H = arm.M[1:, 1:] - arm.G
    Me = arm.M.copy()
    Me[0, 0] += e @ H @ e
    return float(np.linalg.det(Me) / np.linalg.det(arm.M))


def test_user_arm_nonlinear_diverges_exit_4_with_time_and_state(tmp_path, capsys):
    f = tmp_path / "user.toml"
    f.write_text(USER_ARM.format(duration=5.0, model="nonlinear", compare="true"))
    out = tmp_path / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["solve", str(f), "--out", str(out)])
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
    cap = capsys.readouterr()
    assert code == 4
    assert "diverged" in cap.err and "no solution" not in cap.err
    m = re.search(r"at t = ([0-9.eE+-]+) s \(state ([^)]*)\)", cap.err)
    assert m, cap.err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and "diverged" in cap.out
    assert s["message"] in cap.err
    t, state = s["diverged_at_s"], np.array(s["diverged_state"])
    assert 0 < t < 5.0 and float(m.group(1)) == pytest.approx(t, rel=1e-5)
    assert state.shape == (8,)  # plant state (velocities first), then gamma, gamma_dot
    np.testing.assert_allclose([float(v) for v in m.group(2).split(",")], state, rtol=1e-3)
    # where it stopped the mass matrix is singular to DOMAIN_MARGIN: det M(e) / det M(0) equals the
    # Schur complement's ratio (M_ee is constant); solve_ivp locates the event to round-off
    from flexopt.simulate import DOMAIN_MARGIN

    arm = FlexibleArm(IST_ARM.replace(link_length=0.8, tip_mass=0.05))
    assert _mass_matrix_det_ratio(arm, state) == pytest.approx(DOMAIN_MARGIN, rel=1e-3)


def test_user_arm_linear_is_not_silently_optimal(tmp_path, capsys):
    """Converged on the linear model, but a 0.52 m deflection on a 0.8 m link carries the warning;
    the nonlinear comparison run diverges and is reported as such, not dropped."""
    f = tmp_path / "user.toml"
    f.write_text(USER_ARM.format(duration=2.0, model="linear", compare="true"))
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    eta1 = np.array(rows[1:], dtype=float)[:, rows[0].index("eta1")]
    peak = float(np.max(np.abs(eta1)))  # the CSV carries 12 significant digits
    assert s["max_deflection_m"] == pytest.approx(peak, rel=1e-11)
    assert s["max_deformation"] == s["max_deflection_m"]  # the public key is kept
    assert s["deflection_ratio"] == pytest.approx(peak / 0.8, rel=1e-11)
    assert s["deflection_ratio"] == pytest.approx(0.52 / 0.8, abs=0.01)
    assert any("small-deflection" in w and "65.2%" in w for w in s["warnings"]), s["warnings"]
    assert s["status"] == "optimal" and s["convergence"]["converged"]
    diverged = [d for d in s["comparison_skipped"] if d.get("status") == "diverged"]
    assert {d["model"] for d in diverged} == {"nonlinear"}
    assert any("diverged" in w and "nonlinear" in w for w in s["warnings"])


def test_path_run_cut_short_is_inaccurate_with_reason():
    """v_d = 1 for 0.4 s: gamma reaches 0.30 of the 0.46 where the path (29) ends: not converged."""
    out = _run_path(_paper(1.0, 0.4, "linear"))
    s = out.summary
    assert s["status"] == "inaccurate" and s["reason_codes"] == ["not_converged"]
    assert "has not ended" in s["reason"]
    conv = s["convergence"]
    assert not conv["converged"] and conv["path_end_time_s"] is None
    # gamma_end from the closed form of (29): (1 + w g) exp(-w g) = 1e-3
    from scipy.optimize import brentq

    g_end = brentq(lambda g: (1 + 20 * g) * math.exp(-20 * g) - 1e-3, 0.1, 2.0, xtol=1e-15)
    assert conv["gamma_end"] == pytest.approx(g_end, rel=1e-9)
    assert out.columns["gamma"][-1] < g_end


@pytest.fixture(scope="module")
def slow_paper_run():
    """The paper's path at v_d = 0.5 on the nonlinear model, long enough to pass the path end (1.02 s)."""
    return _run_path(_paper(0.5, 1.5))


def test_paper_path_at_low_speed_is_optimal_without_warning(slow_paper_run):
    s = slow_paper_run.summary
    assert s["status"] == "optimal" and s["reason"] is None and s["reason_codes"] == []
    assert s["convergence"]["converged"] and s["final_tracking_error"] <= 1e-3 * YF
    peak = float(np.max(np.abs(slow_paper_run.columns["eta1"])))
    assert s["max_deflection_m"] == peak and s["deflection_ratio"] == pytest.approx(peak / 0.5, rel=1e-15)
    assert s["deflection_ratio"] < DEFLECTION_WARNING_RATIO
    assert s["warnings"] == []


def test_paper_path_at_vd_2_carries_the_deflection_warning():
    """The fast variant (the former figures 5-7 case): the tip deflects 91 mm on the 0.5 m link
    (18 %), the status stays optimal (the run converged) but not without the warning."""
    s = _run_path(_paper(2.0, 1.0)).summary
    assert s["status"] == "optimal"
    assert 0.085 <= s["max_deflection_m"] <= 0.095  # results/paper_path_following_fast: 0.0911 m
    assert s["deflection_ratio"] == pytest.approx(s["max_deflection_m"] / 0.5, rel=1e-15)
    assert any("small-deflection" in w for w in s["warnings"])


def test_assess_flags_an_unconverged_error_and_the_singular_band():
    """The two other ways a run is inaccurate, on the recorded run with its signals altered."""
    from flexopt.pathfollow.simulation import simulate_path_following

    doc = _paper(0.5, 1.5, "linear")
    from flexopt.pathfollow.problem import read_path_problem

    spec, arm, _, _ = read_path_problem(doc)
    spec = dataclasses.replace(spec, duration=1.1)
    r = simulate_path_following(spec, arm, "linear")
    assert r.assess(YF)["status"] == "optimal"
    bound = 1e-3 * YF
    err = r.error.copy()
    err[-1] = 1.01 * bound
    a = r.assess(YF)
    b = dataclasses.replace(r, error=err).assess(YF)
    assert a["final_error_bound"] == pytest.approx(bound, rel=1e-15)
    assert b["status"] == "inaccurate" and b["reason_codes"] == ["not_converged"] and "final |error|" in b["reason"]
    # gamma_dot driven into the band: within singular_tol (1e-3) of v* = 49.77 / 20 (relative)
    v_star = r.controller.singular_speeds[0].speed
    near = dataclasses.replace(r, gamma_dot=r.gamma_dot / r.gamma_dot.max() * v_star * (1 - 5e-4))
    c = near.assess(YF)
    assert c["status"] == "inaccurate" and c["reason_codes"] == ["singular_clearance"]
    assert c["min_singular_clearance"] == pytest.approx(5e-4, rel=1e-6)
    across = dataclasses.replace(r, gamma_dot=r.gamma_dot / r.gamma_dot.max() * v_star * 1.5)
    assert across.assess(YF)["min_singular_clearance"] == 0.0  # crossed between samples
    assert a["min_singular_clearance"] == pytest.approx(1 - 0.5 / v_star, rel=1e-3)


INVERSION_FAST_MOVE = """
[plant]
preset = "ist"
[inversion]
tf = 0.4
yf = -3.0
n_initial = 4
n_final = 6
cancellation = "finite"
initial_conditions = "rest"
[closed_loop]
kp = 4.0
kv = 0.33
duration = 0.4
models = ["nonlinear"]
"""


def test_inversion_closed_loop_that_leaves_the_model_domain_is_diverged(tmp_path, capsys):
    """A 3 m tip move in 0.4 s under the joint PD: the nonlinear arm's mass matrix turns singular
    during the move. The inversion runner reports status "diverged" (exit 4, time and state), not a
    traceback, not "no solution", and still writes the summary of the design."""
    f = tmp_path / "fast.toml"
    f.write_text(INVERSION_FAST_MOVE)
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 4
    err = capsys.readouterr().err
    assert err.startswith("flexopt: simulation diverged") and "at t = " in err and "state" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and s["diverged_model"] == "nonlinear" and s["models_not_run"] == []
    assert s["design_status"] == "optimal"
    assert 0.0 < s["diverged_at_s"] < 0.4 and len(s["diverged_state"]) == 6
    assert s["peak_torque"] > 0 and "plan" in s  # the design itself is kept


def test_a_diverged_state_with_non_finite_components_is_written_as_null(tmp_path):
    """The result files never hold NaN: a diverged state's non-finite entries become null."""
    from flexopt.errors import SimulationDivergedError
    from flexopt.io.results import diverged_output, write_results

    exc = SimulationDivergedError("test", backend="b", t=0.5, state=[1.0, float("nan"), float("inf")])
    out = diverged_output(exc, {"problem": "test"})
    assert out.exit_code == 4
    write_results(tmp_path / "o", out)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["status"] == "diverged" and s["diverged_state"] == [1.0, None, None]
