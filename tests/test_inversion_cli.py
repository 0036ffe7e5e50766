"""`flexopt solve` on [inversion] problem files: outputs, figures and the bad-input catalogue."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from flexopt.cli import main

from _problem_texts import PLANT_EQ17

ROOT = Path(__file__).resolve().parents[1]
PAPER_FILE = ROOT / "problems" / "paper_stable_inversion.toml"

SUMMARY_KEYS = {"status", "method", "tf", "yf", "coefficients", "peak_torque", "cancellation_residual",
                "condition_number", "solve_time_s"}


@pytest.fixture(scope="module")
def paper_run(paper_stable_inversion_run):
    """``flexopt solve`` on :data:`PAPER_FILE` (the session's run, conftest.py)."""
    return paper_stable_inversion_run


def test_paper_problem_summary(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["status"] == "optimal" and s["method"] == "analytic"
    assert s["tf"] == 2.7 and s["yf"] == -0.35 and len(s["coefficients"]) == 12
    assert s["peak_torque"] == pytest.approx(6.139e-3, rel=2e-4)
    assert s["cancellation_residual"] < 1e-12
    assert s["condition_number"] < 1e7
    # the plan simulated through the printed plant (exact discretisation) follows y_d
    assert s["plant_tracking_error_max"] < 1e-5 * 0.35
    # closed loop on the nonlinear arm (figures 2-4): small error, no residual vibration to speak of
    cl = s["closed_loop"]["nonlinear"]
    assert cl["max_tracking_error"] < 2e-5 and cl["residual_vibration"] < 2e-5


def test_paper_problem_trajectory_and_figures(paper_run):
    with open(paper_run / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    assert {"t", "y_d", "tau"} <= set(header)
    t = data[:, header.index("t")]
    assert t[0] == 0.0 and t[-1] >= 2.7 and np.max(np.diff(t)) <= 1e-3 + 1e-12
    assert np.all(np.isfinite(data))
    tau = data[:, header.index("tau")]
    assert np.max(np.abs(tau)) == pytest.approx(6.139e-3, rel=1e-3)
    for name in ("fig2_tracking_error.png", "fig3_tip_deflection.png", "fig4_torque.png"):
        assert (paper_run / name).stat().st_size > 5000


def _write(tmp_path, text, name="p.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


GOOD = PLANT_EQ17 + """[inversion]
tf = 2.7
yf = -0.35
"""


@pytest.mark.parametrize("method", ["casadi", "cvxpy"])
def test_methods_from_problem_file(tmp_path, method):
    f = _write(tmp_path, GOOD + f'method = "{method}"\ncoefficients = 14\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["method"] == method and s["p"] == 14 and s["status"] == "optimal"
    assert s["precondition"] is True


@pytest.mark.parametrize("value", [False, True])
@pytest.mark.parametrize("method", ["analytic", "casadi", "cvxpy"])
def test_precondition_key_reaches_the_backend(tmp_path, monkeypatch, method, value):
    """``precondition = false|true`` is passed to the backend's options and echoed in the summary."""
    from flexopt.inversion import backends

    seen = []
    inner = backends.BACKENDS[method]
    monkeypatch.setitem(backends.BACKENDS, method, lambda qp, options: seen.append(dict(options)) or inner(qp, options))
    f = _write(tmp_path, GOOD + f'method = "{method}"\ncoefficients = 14\nprecondition = {str(value).lower()}\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["precondition"] is value and s["method"] == method
    assert seen and seen[0]["precondition"] is value
    assert s["status"] in ("optimal", "inaccurate")  # the raw path is allowed to be less accurate


def test_precondition_key_is_refused_under_limits(tmp_path, capsys):
    f = _write(tmp_path, GOOD + "precondition = false\n[limits]\ntorque = 0.01\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "inversion.precondition" in capsys.readouterr().err


def test_printed_form_from_problem_file(tmp_path):
    f = _write(tmp_path, GOOD + 'cancellation = "printed"\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["cancellation_residual"] > 1e-6 and s["energy"] is None
    assert (tmp_path / "o" / "torque.png").exists()
    # the optimization succeeded, the design did not: its torque diverges (~1e255 N m at tf)
    assert s["status"] == "inaccurate" and s["reason"].startswith("divergent torque")
    div = s["torque_divergence"]
    assert div["mode_amplitude"] == s["cancellation_residual"]
    assert div["growth_rate_per_s"] == pytest.approx(225.29, rel=1e-3)  # the fastest zero of eq. (17)
    # log10 |alpha| e^{z tf} / peak: the divergent part at tf, measured by the written peak itself
    assert div["log10_ratio_at_tf"] > 200
    assert abs(div["log10_ratio_at_tf"] - np.log10(s["peak_torque"] / 6.139e-3)) < 1.0
    assert s["max_deflection_m"] is None and s["deflection_source"] is None  # nothing simulated


def test_deflection_fields_from_the_closed_loop(paper_run):
    s = json.loads((paper_run / "summary.json").read_text())
    assert s["deflection_source"] == "closed_loop"
    worst = max(s["closed_loop"][m]["max_tip_deflection"] for m in ("nonlinear", "linear"))
    assert s["max_deflection_m"] == worst and s["deflection_ratio"] == pytest.approx(worst / 0.5, rel=1e-12)
    assert not any("small-deflection" in w for w in s.get("warnings", []))  # 0.3% of the link


def test_deflection_fields_open_loop_on_the_arm_and_the_warning(tmp_path):
    """The arm's own plant, no closed loop: the open-loop linear arm gives the deflection; a soft
    arm (EI / 40) deflects beyond 5% of the link and the summary says so."""
    f = _write(tmp_path, '[plant]\npreset = "ist"\n[arm]\nei_factor = 0.025\n[inversion]\ntf = 2.7\nyf = -0.35\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["deflection_source"] == "open_loop_linear_arm"
    assert s["deflection_ratio"] == pytest.approx(s["max_deflection_m"] / 0.5, rel=1e-12)
    assert s["deflection_ratio"] > 0.05  # EI / 40: the first mode at ~49/sqrt(40) rad/s
    assert any("small-deflection" in w for w in s["warnings"])


BAD = [
    ("unknown key", GOOD + "tff = 3.0\n", "inversion.tff"),
    ("unknown table", GOOD + "[limitz]\ntorque = 1.0\n", "limitz"),
    ("wrong type", GOOD.replace("tf = 2.7", 'tf = "2.7"'), "inversion.tf"),
    ("tf zero", GOOD.replace("tf = 2.7", "tf = 0.0"), "inversion.tf"),
    ("tf negative", GOOD.replace("tf = 2.7", "tf = -2.7"), "inversion.tf"),
    ("nan", GOOD.replace("yf = -0.35", "yf = nan"), "inversion.yf"),
    ("inf", GOOD.replace("tf = 2.7", "tf = inf"), "inversion.tf"),
    ("p below minimum", GOOD + "coefficients = 11\n", "inversion.coefficients"),
    ("p not integer", GOOD + "coefficients = 12.0\n", "inversion.coefficients"),
    ("improper plant", GOOD.replace("den = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]", "den = [1.0, 2.0]"),
     "plant.num"),
    ("zero plant", GOOD.replace("num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]", "num = [0.0]"), "plant.num"),
    ("N(0) = 0", GOOD.replace("1.163e10]", "0.0]"), "plant.num"),
    ("repeated zeros", GOOD.replace("num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]", "num = [1.0, -100.0, 2500.0]"),
     "plant.num"),
    ("nan coefficient", GOOD.replace("92.5", "nan"), r"plant.num\[0\]"),
    ("bad method", GOOD + 'method = "gurobi"\n', "inversion.method"),
    ("bad cancellation", GOOD + 'cancellation = "exact"\n', "inversion.cancellation"),
    ("missing tf", GOOD.replace("tf = 2.7\n", ""), "inversion.tf"),
    ("preset and num", GOOD.replace("[plant]\n", '[plant]\npreset = "ist"\n'), "plant.preset"),
    ("closed loop duration", GOOD + "[closed_loop]\nduration = 1.0\n", "closed_loop.duration"),
    ("closed loop model", GOOD + '[closed_loop]\nmodels = ["quadratic"]\n', "closed_loop.models"),
    ("rest needs n_initial", GOOD + 'initial_conditions = "rest"\nn_initial = 1\n', "inversion.n_initial"),
    ("malformed toml", "[inversion\ntf = 2.7\n", "not valid TOML"),
]


@pytest.mark.parametrize("label,text,key", BAD, ids=[b[0] for b in BAD])
def test_bad_problem_files_exit_2_naming_the_key(tmp_path, capsys, label, text, key):
    f = _write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "invalid input" in err
    import re

    assert re.search(key, err), err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
