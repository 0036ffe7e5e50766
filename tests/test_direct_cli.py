"""``[direct]`` problem files through the CLI: outputs, bad input (exit 2), infeasible (exit 3)."""

import json
from pathlib import Path

import numpy as np
import pytest

from flexopt.cli import main

from _problem_texts import PLANT_EQ17

ROOT = Path(__file__).resolve().parents[1]

BASE = PLANT_EQ17 + """[limits]
torque = 6.139e-3
"""


def _solve(tmp_path, text, name="p.toml"):
    f = tmp_path / name
    f.write_text(text)
    out = tmp_path / "out"
    return main(["solve", str(f), "--out", str(out)]), out


@pytest.mark.parametrize("name", ["direct_min_time", "direct_robust"])
def test_problem_files_run(tmp_path, name):
    out = tmp_path / name
    assert main(["solve", str(ROOT / "problems" / f"{name}.toml"), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("status", "tf", "bracket", "peak_torque", "limit_violations", "residual_vibration", "solve_time_s",
                "samples", "max_deflection_m", "deflection_ratio", "deflection_model"):
        assert key in s
    # direct_min_time designs on the [plant] transfer function, which has no eta1 output: the deflection
    # is the [arm]'s (IST, 0.5 m link); direct_robust designs on the arm itself
    assert s["deflection_model"] == ("design model" if name == "direct_robust" else
                                     "arm:ist (linear; the [plant] transfer function has no eta1 output)")
    assert s["deflection_ratio"] == pytest.approx(s["max_deflection_m"] / 0.5, rel=1e-15)
    assert 0 < s["deflection_ratio"] < 0.05 and s["warnings"] == []
    assert "coefficients" not in s
    assert s["status"] == "optimal"
    assert s["limit_violations"]["torque"]["ratio"] <= 1.001
    assert set(s["residual_vibration"]) >= {"nominal", "EI-5%", "EI+5%"}
    data = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert {"t", "tau", "y"} <= set(data.dtype.names)
    assert np.max(np.diff(data["t"])) <= 1e-3 + 1e-12
    assert abs(data["y"][-1] - (-0.35)) < 1e-6
    if name == "direct_robust":
        assert s["tf"] < 1.756
        assert max(s["residual_vibration"][k] for k in ("EI-5%", "EI+5%", "rhoA-5%", "rhoA+5%")) <= 2e-6 * 1.001
    else:
        assert s["tf"] <= 1.001 * s["rigid_bound_s"]


def test_infeasible_exit_3_with_bound(tmp_path, capsys):
    code, out = _solve(tmp_path, BASE + "[direct]\nyf = -0.35\ntf = 1.5\n")
    assert code == 3
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "infeasible"
    assert "1.60090" in s["message"] and s["rigid_bound_s"] == pytest.approx(1.60089, abs=1e-5)
    assert "1.60090" in capsys.readouterr().err


@pytest.mark.parametrize("extra,key", [
    ("[direct]\nyf = -0.35\n", "direct.tf"),  # energy needs tf
    ("[direct]\nyf = -0.35\ntf = 2.0\nsample = 10\n", "direct.sample"),
    ("[direct]\nyf = -0.35\ntf = 2.0\nsamples = 2.5\n", "direct.samples"),
    ("[direct]\nyf = -0.35\ntf = -1.0\n", "direct.tf"),
    ("[direct]\nyf = -0.35\ntf = 2.0\nmethod = 'gurobi'\n", "direct.method"),
    ("[direct]\nyf = -0.35\n[objective]\nkind = 'time'\ntf = 1\n", "objective.tf"),
    ("[direct]\nyf = -0.35\n[objective]\nkind = 'fast'\n", "objective.kind"),
    ("[direct]\nyf = -0.35\ntf = 2.0\n[robust]\nei = [1.0]\n", "robust.ei"),
    ("[direct]\nyf = -0.35\ntf = 2.0\n[robust]\nei = [0.9]\nmax_residual = -1.0\n", "robust.max_residual"),
    ("[direct]\nyf = -0.35\ntf = 2.0\n[limits2]\n", "limits2"),
])
def test_bad_input_exit_2_names_the_key(tmp_path, capsys, extra, key):
    code, _ = _solve(tmp_path, BASE + extra)
    assert code == 2
    assert key in capsys.readouterr().err


def test_state_limit_with_tf_plant_is_refused(tmp_path, capsys):
    code, _ = _solve(tmp_path, BASE + "tip_deflection = 1e-3\n[direct]\nyf = -0.35\ntf = 2.0\n")
    assert code == 2
    assert "limits.tip_deflection" in capsys.readouterr().err


def test_deflection_of_the_design_matches_an_independent_simulation(tmp_path):
    """max_deflection_m of a design on the arm's own model (exact modal response at 10 kHz) against
    flexopt.simulate (DOP853, rtol 1e-9) of the same zero-order-hold torque on the same grid."""
    from flexopt import FlexibleArm, SampledTorque, simulate
    from flexopt.arm.params import IST_ARM
    from flexopt.direct.problem import DEFLECTION_RATE_HZ, max_deflection
    from flexopt.direct.solve import direct_design
    from flexopt.direct.spec import DirectSpec
    from flexopt.limits import Limits

    arm = FlexibleArm(IST_ARM)
    res = direct_design(arm, DirectSpec(yf=-0.35, samples=60, tf=2.0, limits=Limits(), objective="energy"), "cvxpy",
                        arm=IST_ARM)
    d, where = max_deflection(res, IST_ARM)
    assert where == "design model"
    end = res.tf + 1.0
    t = np.linspace(0.0, end, int(np.ceil(end * DEFLECTION_RATE_HZ)) + 1)
    sim = simulate(arm, t, SampledTorque(res.edges, np.append(res.values, 0.0), hold="zoh"))
    assert d == pytest.approx(float(np.max(np.abs(sim.eta1))), rel=1e-6)
    code, out = _solve(tmp_path, "[direct]\nyf = -0.35\ntf = 2.0\nsamples = 60\n")
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["deflection_model"] == "design model" and s["max_deflection_m"] == pytest.approx(d, rel=1e-9)
