"""``flexopt solve`` on ``[mpc]`` problems: bad inputs exit 2 naming the key."""

from pathlib import Path

import pytest

from flexopt.cli import main

ROOT = Path(__file__).resolve().parents[1]

BASE = """
[path]
speed = 2.0
yf = 0.39269908169872414
omega_d = 20.0
duration = 0.3
model = "linear"
compare = false
[path.timing]
law = "smooth"
k = 10.0
[path.lqr]
preset = "eq30"
[mpc]
{mpc}
"""
GOOD = {"umax": "0.2", "vmax": "2.2", "amax": "50.0", "horizon": "0.16"}


def _write(tmp_path, **over):
    keys = {**GOOD, **over}
    f = tmp_path / "m.toml"
    f.write_text(BASE.format(mpc="\n".join(f"{k} = {v}" for k, v in keys.items())))
    return f


@pytest.mark.parametrize("key,value,match", [
    ("umax", "0.0", "mpc.umax"), ("umax", "-1.0", "mpc.umax"),
    ("vmax", "0.0", "mpc.vmax"), ("vmax", "2.45", "mpc.vmax"), ("vmax", "3.0", "mpc.vmax"),
    ("amax", "0.0", "mpc.amax"), ("horizon", "0.0", "mpc.horizon"), ("horizon", "-0.1", "mpc.horizon"),
    ("horizon", "0.05", "mpc.horizon"), ("qp_solver", '"cvxopt"', "mpc.qp_solver"),
    ("qp_solver", '"active_set"', "mpc.qp_solver"),
    ("torque_margin", "0.6", "mpc.torque_margin"),
])
def test_bad_inputs_exit_2(tmp_path, capsys, key, value, match):
    f = _write(tmp_path, **{key: value})
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr()
    assert match in err.err + err.out


@pytest.mark.parametrize("line,match", [("toll = 1e-9", "mpc.daqp.toll"),
                                        ('iter_limit = "many"', "mpc.daqp.iter_limit")])
def test_bad_daqp_setting_exit_2(tmp_path, capsys, line, match):
    f = _write(tmp_path)
    f.write_text(f.read_text() + f"[mpc.daqp]\n{line}\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    assert match in "".join(capsys.readouterr())


def test_unknown_key_exit_2(tmp_path, capsys):
    f = _write(tmp_path, umaxx="0.2")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "mpc.umaxx" in "".join(capsys.readouterr())


def test_summary_reports_the_deflection(tmp_path):
    """The primary run's largest |eta1| and its ratio to the 0.5 m link, in the summary and per run."""
    import tomllib

    import numpy as np

    from flexopt.mpc.problem import run
    from flexopt.validity import DEFLECTION_WARNING_RATIO

    f = _write(tmp_path, reference="false", both_models="false")
    out = run(tomllib.loads(f.read_text()), f)
    s = out.summary
    peak = float(np.max(np.abs(out.columns["eta1"])))
    assert s["max_deflection_m"] == peak and s["deflection_ratio"] == pytest.approx(peak / 0.5, rel=1e-15)
    r = s["runs"]["linear"]
    assert r["max_deflection_m"] == peak and r["deflection_ratio"] == s["deflection_ratio"]
    assert s["deflection_ratio"] > DEFLECTION_WARNING_RATIO  # v_d = 2 on the IST arm (figs 5-7's speed)
    assert any("small-deflection" in w for w in s["warnings"])
    # the route the closed loop and the baseline actually ran on ([path] simulator, compiled by default;
    # run_mpc's backend: "+scipy..." only when an interval fell back)
    assert s["simulator"] == "compiled"
    assert r["backend"] == "casadi.cvodes" and r["baseline_backend"] == "casadi.cvodes"
    assert 0 < r["integration_time_s"] < r["wall_time_s"]


USER_ARM = """
[arm]
link_length = 0.8
tip_mass = 0.05
""" + BASE.replace("speed = 2.0", "speed = 0.5").replace('model = "linear"', 'model = "nonlinear"')


def test_diverging_closed_loop_is_diverged_exit_4(tmp_path, capsys):
    """The user's arm (0.8 m link, 0.05 kg payload) on the nonlinear model: even with the torque
    held to 0.2 N m the deflection reaches the edge of the model's domain (singular mass matrix)
    within 0.3 s; the summary says diverged, the message gives the time and the state."""
    import json
    import warnings

    f = tmp_path / "u.toml"
    keys = {**GOOD, "vmax": "0.6", "horizon": "0.32", "reference": "false", "both_models": "false"}
    f.write_text(USER_ARM.format(mpc="\n".join(f"{k} = {v}" for k, v in keys.items())))
    out = tmp_path / "o"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["solve", str(f), "--out", str(out)])
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]
    err = capsys.readouterr().err
    assert code == 4 and "diverged" in err and "at t = " in err and "(state " in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and s["problem"] == "mpc"
    assert 0 < s["diverged_at_s"] < 0.3 and len(s["diverged_state"]) == 8


def test_compare_robust_needs_the_nominal_mpc(tmp_path, capsys):
    f = _write(tmp_path, compare_robust="true", robust='"disturbance"')
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "mpc.compare_robust" in "".join(capsys.readouterr())


def test_compare_robust_reports_the_robust_run(tmp_path):
    """``compare_robust``: the robust fast form of the same design, run on the file's model, is in
    ``robust_comparison`` with the figures of a direct ``run_mpc`` of it, and holds umax there
    (1.001: the output grid's resolution of the limit, as everywhere in the MPC tests)."""
    import tomllib

    import numpy as np

    from flexopt.mpc import FastMPC, ReferenceMPC, design_mpc, run_mpc
    from flexopt.mpc.problem import read_mpc_problem, run

    f = _write(tmp_path, reference="false", both_models="false", compare_robust="true")
    doc = tomllib.loads(f.read_text())
    s = run(doc, f).summary
    rc = s["robust_comparison"]
    assert rc["robust"] == "disturbance" and set(rc) == {"robust", "speed_target", "linear"}
    path_spec, spec, arm, model, opts = read_mpc_problem(doc)
    design = design_mpc(path_spec, spec, arm)
    assert rc["speed_target"] == design.speed_target == path_spec.speed  # no speed_target in the file: v_d
    plan = ReferenceMPC(design).plan_at_rest()  # the problem's first plan, as run() makes it
    r = run_mpc(design, path_spec.duration, model, fast=FastMPC(design, robust="disturbance"), initial_plan=plan,
                output_rate=opts["output_rate"], y_final=opts["yf"], path_end_tol=opts["path_end_tol"])
    assert rc["linear"]["max_torque"] == pytest.approx(float(np.max(np.abs(r.tau))), rel=1e-9)
    assert rc["linear"]["max_torque"] <= 1.001 * spec.umax
    assert rc["linear"]["status"] == r.status
