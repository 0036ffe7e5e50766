"""``flexopt solve`` on ``[path]`` problems: the paper's file, output keys, and bad inputs (exit 2)."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexopt.cli import main
from flexopt.pathfollow import EQ30_GAIN

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "problems" / "paper_path_following.toml"

SUMMARY_KEYS = ("status", "lqr_gain", "peak_torque", "final_tracking_error", "max_tracking_error",
                "final_deformation", "singular_speeds", "residual_vibration", "comparison", "schedule",
                "regulator", "closed_loop_poles", "conditioning")
CSV_COLUMNS = ("t", "y", "y_d", "gamma", "gamma_dot", "tau", "eta1", "error")

BASE = """
[path]
speed = {speed}
{path_def}
duration = 0.5
model = "linear"
compare = false
{extra}

[path.timing]
law = "{law}"
{timing}

{lqr}
"""
PATH_29 = "yf = 0.39269908169872414\nomega_d = 20.0"
LQR = '[path.lqr]\npreset = "eq30"'


def _write(tmp_path, speed=1.0, path_def=PATH_29, extra="", law="smooth", timing="k = 10.0", lqr=LQR):
    f = tmp_path / "p.toml"
    f.write_text(BASE.format(speed=speed, path_def=path_def, extra=extra, law=law, timing=timing, lqr=lqr))
    return f


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pf") / "paper"
    assert main(["solve", str(PAPER), "--out", str(out)]) == 0
    return out


def test_paper_problem_summary(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in s, key
    assert s["status"] == "optimal" and s["output"] == "tip_angle"
    rel = np.abs(np.array(s["lqr_gain"]) - EQ30_GAIN[0]) / np.abs(EQ30_GAIN[0])
    assert rel.max() <= 0.02
    assert s["state_order"][:3] == ["theta_dot", "eta1_dot", "eta2_dot"]
    np.testing.assert_allclose(s["singular_speeds"], [49.772 / 20, 225.31 / 20], rtol=1e-4)
    yf = math.pi / 8
    assert s["final_tracking_error"] <= 1e-3 * yf and s["final_deformation"] <= 1e-6
    # smooth law, k = 10, v_d = 0.6: below the 0.12 N m of v_d = 1 (docs/design-notes.md §1; the peak grows with v_d)
    assert 0.0 < s["peak_torque"] < 0.12 and s["gain_source"] == "eq30"
    assert s["schedule"]["accuracy"] <= 1e-9 and s["regulator"]["residual"] <= 1e-9
    runs = {(c["timing_law"], c["model"]) for c in s["comparison"]}
    assert runs == {(a, b) for a in ("smooth", "speed_assigned") for b in ("linear", "nonlinear")}
    for c in s["comparison"]:
        assert c["final_tracking_error"] <= 1e-3 * yf


def test_paper_problem_trajectory_and_figures(paper_run):
    with (paper_run / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    for col in CSV_COLUMNS:
        assert col in header, col
    data = np.array(rows[1:], dtype=float)
    t = data[:, header.index("t")]
    assert t[0] == 0.0 and t[-1] == pytest.approx(5.0) and np.max(np.diff(t)) <= 0.5e-3 + 1e-12
    assert np.sum(t < 0.01) >= 100  # dense samples at the start
    y, yd = data[:, header.index("y")], data[:, header.index("y_d")]
    assert abs(y[-1] - math.pi / 8) <= 1e-9 and abs(yd[-1] - math.pi / 8) <= 1e-12
    for name in ("fig5_desired_path", "fig6_tracking_error", "fig7_deformation", "timing_laws", "gain_schedule"):
        assert (paper_run / f"{name}.png").stat().st_size > 10_000, name


def test_custom_exosystem_equals_path_29(tmp_path):
    """The same path given as a general [path.exosystem] (matrix exponential) gives the same run."""
    import tomllib

    from flexopt.pathfollow import simulate_path_following
    from flexopt.pathfollow.problem import read_path_problem

    exo = ("[path.exosystem]\nS = [[0.0, 0.0, 0.0], [0.0, -20.0, 0.0], [0.0, 1.0, -20.0]]\n"
           "Q = [0.39269908169872414, -0.39269908169872414, -7.853981633974483]\nomega0 = [1.0, 1.0, 0.0]")
    runs = []
    for path_def, extra in ((PATH_29, ""), ("", exo)):
        text = _write(tmp_path, speed=1.5, path_def=path_def).read_text().replace("[path.timing]",
                                                                               extra + "\n[path.timing]")
        spec, arm, model, _ = read_path_problem(tomllib.loads(text.replace("duration = 0.5", "duration = 0.25")))
        runs.append(simulate_path_following(spec, arm, model))
    assert runs[1].spec.exosystem.closed_form is None and runs[0].spec.exosystem.closed_form is not None
    np.testing.assert_allclose(runs[1].tau, runs[0].tau, rtol=0, atol=1e-8 * runs[0].peak_torque)
    np.testing.assert_allclose(runs[1].error, runs[0].error, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kwargs,key,words", [
    (dict(path_def="", extra="[path.exosystem]\nS = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nQ = [1.0, 0.0, 0.0]\n"
                               "omega0 = [1.0, 0.0, 0.0]"), "path.exosystem.S", "square"),
    (dict(path_def="", extra="[path.exosystem]\nS = [[0.0, 0.0], [0.0, -1.0]]\nQ = [1.0, 0.0, 0.0]\n"
                               "omega0 = [1.0, 0.0]"), "path.exosystem.Q", "columns"),
    (dict(path_def="", extra="[path.exosystem]\nS = [[0.0, 0.0], [0.0, -1.0]]\nQ = [[1.0, 0.0], [0.0, 1.0]]\n"
                               "omega0 = [1.0, 0.0]"), "path.exosystem.Q", "row"),
    (dict(speed=-1.0), "path.speed", "> 0"),
    (dict(speed=0.0), "path.speed", "> 0"),
    (dict(lqr=""), "path.lqr", "missing"),
    (dict(lqr="[path.lqr]\nR = 1.0"), "path.lqr.Q", "missing"),
    (dict(lqr="[path.lqr]\nq_tip = 1e5"), "path.lqr.R", "missing"),
    (dict(lqr="[path.lqr]\nq_tip = 1e5\nR = -1.0"), "path.lqr.R", "> 0"),
    (dict(lqr='[path.lqr]\npreset = "eq30"\nR = 2.0'), "path.lqr.R", "preset"),
    (dict(lqr="[path.lqr]\nQ = [[1.0, 2.0], [2.0, 1.0]]\nR = 1.0"), "path.lqr.Q", "shape"),
    (dict(speed=3.0), "path.speed", "cannot be reached continuously from rest"),
    (dict(speed=3.0, law="speed_assigned", timing=""), "path.speed", "cannot be reached continuously"),
    (dict(speed=2.4886229340962673), "path.speed", "singular"),
    (dict(speed=2.487), "path.speed", "within the tolerance"),
    (dict(timing=""), "path.timing.k", "missing"),
    (dict(law="fast"), "path.timing.law", "must be one of"),
    (dict(extra='colour = "red"'), "path.colour", "unknown key"),
    (dict(extra='model_kind = "linear"'), "path.model_kind", "unknown key"),
    (dict(extra="sample_rate = 500.0"), "path.sample_rate", ">= 2000"),
    (dict(extra='simulator = "euler"'), "path.simulator", "must be one of"),
    (dict(path_def="yf = 0.3"), "path.omega_d", "missing"),
    (dict(path_def=PATH_29 + "\n[path.exosystem]\nS = [[0.0]]\nQ = [1.0]\nomega0 = [1.0]"), "path.exosystem",
     "not both"),
    (dict(timing="k = 10.0\nallow_beyond_singular = true"), "path.allow_beyond_singular", "speed-assigned"),
])
def test_bad_inputs_exit_2_naming_the_key(tmp_path, capsys, kwargs, key, words):
    f = _write(tmp_path, **kwargs)
    assert main(["solve", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert key in err and words in err, err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_singular_message_names_speed_and_zero(tmp_path, capsys):
    f = _write(tmp_path, speed=2.4886229340962673)
    assert main(["solve", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "singular" in err and "2.48862" in err and "-49.7725" in err


@pytest.mark.parametrize("law,timing", [("smooth", "k = 10.0"), ("speed_assigned", "")])
def test_simulator_routes_agree(tmp_path, law, timing):
    """[path].simulator: the compiled route (the default, CVODES) and the scipy route (DOP853) are both
    integrated to rtol 1e-9, atol 1e-12 on the same output grid: their outputs differ by at most the
    band 100 (rtol |y| + atol) of tests/test_simcore.py; each summary names its route and integrator."""
    from flexopt.registry import solve_file

    out = {}
    for sim in ("compiled", "scipy"):
        f = _write(tmp_path, speed=1.0, law=law, timing=timing, extra=f'simulator = "{sim}"')
        d, summary, code = solve_file(f, tmp_path / sim)
        assert code == 0 and summary["simulator"] == sim
        with (d / "trajectory.csv").open() as fh:
            rows = list(csv.reader(fh))
        out[sim] = (summary, {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])})
    assert out["compiled"][0]["backend"] == "casadi.cvodes" and out["scipy"][0]["backend"].startswith("scipy")
    a, b = out["compiled"][1], out["scipy"][1]
    np.testing.assert_array_equal(a["t"], b["t"])  # the same output times
    rtol, atol = 1e-9, 1e-12
    for col in ("y", "gamma", "error"):
        assert np.max(np.abs(a[col] - b[col])) <= 100 * (rtol * np.max(np.abs(b[col])) + atol), col
    band = 100 * (rtol * math.pi / 8 + atol)  # the output's scale is yf = pi/8
    for k in ("final_tracking_error", "max_tracking_error"):
        assert abs(out["compiled"][0][k] - out["scipy"][0][k]) <= band, k
