"""The [evaluate] table of an [inversion] problem: keys, errors, summary and evaluation.csv."""

import csv
import json

import pytest

from flexopt.cli import main
from flexopt.evaluate import COLUMNS, METRICS

BASE = """
[plant]
preset = "ist"
[inversion]
tf = 2.7
yf = -0.35
cancellation = "finite"
initial_conditions = "rest"
"""


def _solve(tmp_path, text, capsys=None):
    f = tmp_path / "p.toml"
    f.write_text(BASE + text)
    out = tmp_path / "out"
    code = main(["solve", str(f), "--out", str(out)])
    return code, out


def test_exact_plan_on_its_own_linear_model_stays_exact(tmp_path):
    """The exact case (finite/rest, planned on the arm's own transfer function) run as a sampled
    loop with an exact encoder on the design model: the joint PD sees zero error, so the tip follows
    the plan to the integrator's accuracy (RK4, omega h <= 0.1: well below 1e-9 m)."""
    code, out = _solve(tmp_path, '[evaluate]\nmodel = "linear"\nduration = 4.0\n')
    assert code == 0
    ev = json.loads((out / "summary.json").read_text())["evaluation"]
    assert set(METRICS) <= set(ev)
    assert ev["max_tracking_error_m"] < 1e-9 and abs(ev["final_offset_m"]) < 1e-9
    assert ev["residual_vibration_m"] < 1e-9 and ev["settle_time_s"] < 2.7
    assert ev["duration_s"] == 4.0 and ev["model"] == "linear" and ev["status"] == "optimal"
    rows = list(csv.reader((out / "evaluation.csv").open()))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 4001 + 1


def test_evaluation_arm_and_actuator_are_used(tmp_path):
    code, out = _solve(tmp_path, """
[evaluate]
duration = 3.0
window_s = 0.2
[evaluate.arm]
residual_modes = 2
damping_ratio = 0.01
[evaluate.actuator]
torque_limit = 0.005
""")
    assert code == 0
    ev = json.loads((out / "summary.json").read_text())["evaluation"]
    assert ev["arm"]["residual_modes"] == 2 and ev["actuator"]["torque_limit"] == 0.005
    # the plan peaks at 6.14e-3 N m: the 5e-3 limit clips it, and the applied torque never exceeds it
    assert ev["peak_command"] > 0.006 and ev["peak_torque"] <= 0.005 * (1 + 1e-12)
    assert ev["saturated_time_s"] > 0.0


@pytest.mark.parametrize("text, key", [
    ("[evaluate]\nmodle = 'linear'\n", "evaluate.modle"),
    ("[evaluate]\nmodel = 'exact'\n", "evaluate.model"),
    ("[evaluate]\nduration = 3.0005\n", "evaluate.duration"),
    ("[evaluate]\nwindow_s = 9.0\nduration = 3.0\n", "evaluate.window_s"),
    ("[evaluate.arm]\nelements = 0\n", "evaluate.arm.elements"),
    ("[evaluate.actuator]\ntorque_limit = -1.0\n", "evaluate.actuator.torque_limit"),
    ("[evaluate.sensing]\nobserver = 'luenberger'\n", "evaluate.sensing.observer"),
    ("[evaluate.sensing]\nencoder_counts = 1.5\n", "evaluate.sensing.encoder_counts"),
    ("[evaluate.sensing]\nrate = 500.0\n", "evaluate.sensing.rate"),
    ("[evaluate.sensing]\nobserver = 'kalman'\n", "evaluate.sensing.observer"),  # the PD reads no state
])
def test_bad_evaluate_keys_exit_2_naming_the_dotted_key(tmp_path, capsys, text, key):
    code, _ = _solve(tmp_path, text)
    assert code == 2
    assert key in capsys.readouterr().err


PATH = """
[path]
speed = 2.0
yf = 0.39269908169872414
omega_d = 20.0
duration = 2.0
model = "linear"
compare = false
[path.timing]
law = "smooth"
k = 10.0
[path.lqr]
preset = "eq30"
"""


def test_path_following_on_its_design_model_is_the_continuous_law_sampled(tmp_path):
    """The sampled internal-model law (1 kHz, true state) on the linear design model against the
    continuous run of the same file: the zero-order hold delays the law by dt/2 on average, which
    moves the tip by ~dt/2 |y'| (peak tip speed ~0.5 m/s: ~2.5e-4 m at most) and changes nothing
    once the path has settled; the settled loop ends within the convergence bound."""
    f = tmp_path / "p.toml"
    f.write_text(PATH + "[evaluate]\nmodel = \"linear\"\n")
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    ev = s["evaluation"]
    assert ev["observer"] == "full_state" and ev["duration_s"] == 2.0
    rows = list(csv.DictReader((out / "evaluation.csv").open()))
    cont = list(csv.DictReader((out / "trajectory.csv").open()))
    t_c = [float(r["t"]) for r in cont]
    import numpy as np

    tip_c = np.interp([float(r["t"]) for r in rows], t_c, [float(r["tip"]) for r in cont])
    diff = np.abs(np.array([float(r["y"]) for r in rows]) - tip_c)
    assert 1e-6 < diff.max() < 2.5e-4
    yf_tip = (0.075 + 0.5) * 0.39269908169872414  # the tip angle pi/8 as a tip position
    assert abs(ev["final_offset_m"]) < 1e-3 * yf_tip  # the path-following convergence bound


MPC = (PATH.replace("duration = 2.0", "duration = 0.6") + """
[mpc]
umax = 0.2
vmax = 2.2
amax = 50.0
reference = false
both_models = false
""")


def test_mpc_runs_on_the_evaluation_plant_with_its_own_sample_time(tmp_path):
    """[evaluate] in an [mpc] problem: the MPC decides every 10 ms (61 steps in 0.6 s: the last sample's too), the inner law
    runs at 1 kHz; the summary carries the MPC's own figures and evaluation.csv is written. The
    sampled loop ends the path within a few control periods of the continuous-law run (the hold
    delays the law by half a period; test_mpc_sampled.py measures the convergence order)."""
    f = tmp_path / "m.toml"
    f.write_text(MPC + '[evaluate]\nmodel = "linear"\n')
    out = tmp_path / "o"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    ev = s["evaluation"]
    assert ev["status"] == "optimal" and ev["mpc_steps"] == 61 and ev["duration_s"] == 0.6
    assert ev["controller"]["mpc_sample_time_s"] == 0.01 and ev["mpc_step_statuses"] == {"optimal": 61}
    assert s["path_end_time_s"] is not None and abs(ev["path_end_time_s"] - s["path_end_time_s"]) < 5e-3
    rows = list(csv.reader((out / "evaluation.csv").open()))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 601 + 1


def test_mpc_evaluation_rate_must_divide_the_mpc_sample(tmp_path, capsys):
    f = tmp_path / "m.toml"
    f.write_text(MPC + "[evaluate]\n[evaluate.sensing]\nrate_hz = 1250.0\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "evaluate.sensing.rate_hz" in err and "12.5 periods" in err


def test_direct_program_on_its_own_linear_model_arrives_and_excites_appended_modes(tmp_path):
    """A direct (zero-order-hold) program open loop on its linear design model: each integration
    step gets the program's exact mean torque, so the tip follows the design's exact modal response
    up to where a jump falls inside a step (O(h^2) per jump): well below 1e-8 m. On the undamped
    evaluation arm the same program leaves micrometres of vibration in the appended modes."""
    base = "[direct]\nyf = -0.35\nsamples = 200\ntf = 2.0\n[evaluate]\nduration = 4.0\n"
    f = tmp_path / "d.toml"
    f.write_text(base + 'model = "linear"\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "a")]) == 0
    ev = json.loads((tmp_path / "a" / "summary.json").read_text())["evaluation"]
    assert ev["max_tracking_error_m"] < 1e-8 and ev["residual_vibration_m"] < 1e-8
    f.write_text(base + 'model = "linear"\n[evaluate.arm]\nresidual_modes = 4\n')
    assert main(["solve", str(f), "--out", str(tmp_path / "b")]) == 0
    ev = json.loads((tmp_path / "b" / "summary.json").read_text())["evaluation"]
    assert ev["residual_vibration_m"] > 1e-6


def test_evaluate_arm_changes_the_design_arm(tmp_path):
    """[evaluate.arm] keys apply on top of [arm]: its parameters stay unless a preset is named."""
    f = tmp_path / "p.toml"
    f.write_text(BASE + "[arm]\nei_factor = 1.1\n[evaluate]\nduration = 3.0\n[evaluate.arm]\nresidual_modes = 1\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) == 0
    arm = json.loads((tmp_path / "o" / "summary.json").read_text())["evaluation"]["arm"]
    assert arm["parameters"]["ei"] == pytest.approx(1.1 * 0.2005, rel=1e-12) and arm["residual_modes"] == 1


def test_printed_form_skips_the_evaluation_and_says_so(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(BASE.replace('cancellation = "finite"', 'cancellation = "printed"') + "[evaluate]\n")
    assert main(["solve", str(f), "--out", str(tmp_path / "o")]) in (0, 4)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["evaluation"]["status"] == "skipped" and any("[evaluate]" in w for w in s["warnings"])


@pytest.mark.parametrize("observer", ["kalman", "kalman_lag"])
def test_kalman_loop_reports_its_spectral_radius_and_warns_when_unstable(tmp_path, observer):
    """A [path] law on a Kalman filter (with the amplifier's lag in its model or not):
    evaluation.loop_spectral_radius is the sampled loop's, the amplifier's lag included (the value
    sampled_loop_spectral_radius gives for the same plant), and a radius >= 1 is a warning (here 4
    appended modes at damping 0.005 behind a 200 Hz amplifier: unstable with either filter,
    docs/design-notes.md §7 and §8)."""
    from flexopt import FlexibleArm
    from flexopt.evaluate import Actuator, Sensing, evaluation_arm, sampled_loop_spectral_radius
    from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller

    f = tmp_path / "p.toml"
    f.write_text(PATH + f"""[evaluate]
model = "linear"
duration = 0.5
[evaluate.arm]
residual_modes = 4
damping_ratio = 0.005
[evaluate.actuator]
bandwidth_hz = 200.0
[evaluate.sensing]
observer = "{observer}"
""")
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    rho = s["evaluation"]["loop_spectral_radius"]
    spec = PathSpec(decaying_step_path(0.39269908169872414, 20.0), SmoothTiming(2.0, 10.0), lqr="eq30")
    K = design_path_controller(spec, FlexibleArm()).K
    expected = sampled_loop_spectral_radius(evaluation_arm(damping_ratio=0.005), FlexibleArm(), K,
                                            Sensing(observer=observer), Actuator(bandwidth_hz=200.0))
    assert rho == expected and rho > 1.0
    assert any("unstable on the evaluation plant" in w for w in s["warnings"])
    assert s["evaluation"]["observer"] == s["evaluation"]["sensing"]["observer"] == observer
