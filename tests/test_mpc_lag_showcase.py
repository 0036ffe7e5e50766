"""The lag-aware robust MPC in the showcase's comparison (``[mpc] compare_lag_aware``,
``robust_comparison.evaluation_lag_aware``) and its row of ``results/tables/mpc_vs_path_following.md``.

The showcase's file (``problems/mpc_path_following.toml``) with its evaluation plant, noise included,
run over 0.5 s instead of 1.5 s (the path ends near 0.33 s; a 1 s run gives the same robust peaks,
docs/design-notes.md §8-9), and the robust comparison without its per-model runs.
"""

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

import flexopt.mpc.problem as mp
from flexopt.errors import InvalidInputError
from flexopt.evaluate import run_design
from flexopt.mpc import FastMPC, MPCSampled, ReferenceMPC
from flexopt.mpc.design import design_mpc
from flexopt.reproduce import _mpc_table

ROOT = Path(__file__).resolve().parents[1]
DURATION = 0.5
#: the limit on the 1 kHz command samples: 0.1 % above umax, as in tests/test_mpc_lag.py
LIMIT_TOL = 1.001


def _doc():
    return tomllib.loads((ROOT / "problems" / "mpc_path_following.toml").read_text())


def _read(doc):
    return mp.read_mpc_problem(doc)


@pytest.fixture(scope="module")
def showcase():
    path_spec, spec, arm, _, opts = _read(_doc())
    design = design_mpc(path_spec, spec, arm)
    opts = {**opts, "evaluate": dataclasses.replace(opts["evaluate"], duration=DURATION, window_s=0.1)}
    return design, arm, opts


@pytest.fixture(scope="module")
def comparison(showcase):
    """robust_comparison with the key on (no per-model runs), recording what each evaluation ran on."""
    design, arm, opts = showcase
    seen = []
    real = mp.run_design

    def spy(controller, plant, *a, **kw):
        seen.append((plant.sensing.observer, controller.design.spec.actuator_lag_hz,
                     controller.design.spec.robust_margin, controller.design.spec.robust_growth))
        return real(controller, plant, *a, **kw)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(mp, "run_design", spy)
        out = mp.robust_comparison(design, [], None, opts["yf"], opts, arm, design.path_spec)
    return out, seen


def test_key_round_trips():
    opts = _read(_doc())[4]
    assert opts["compare_lag_aware"] is True  # the showcase turns it on
    assert opts["lag_aware"] == {"actuator_lag_hz": 200.0, "inner_rate_hz": 1000.0, **mp.LAG_AWARE_ROBUST_MARGINS}
    assert mp.LAG_AWARE_ROBUST_MARGINS == {"robust_margin": 0.03, "robust_growth": 0.1}
    doc = _doc()
    doc["mpc"].pop("compare_lag_aware")
    opts = _read(doc)[4]
    assert opts["compare_lag_aware"] is False and opts["lag_aware"] is None  # the default
    doc["mpc"]["compare_lag_aware"] = False
    assert _read(doc)[4]["lag_aware"] is None
    doc["evaluate"]["actuator"]["bandwidth_hz"] = 400.0
    doc["evaluate"]["sensing"]["rate_hz"] = 500.0  # 5 control periods per MPC sample, 1 per 2 ms point
    doc["mpc"]["compare_lag_aware"] = True
    got = _read(doc)[4]["lag_aware"]
    assert (got["actuator_lag_hz"], got["inner_rate_hz"]) == (400.0, 500.0)


def _bad(edit):
    doc = _doc()
    edit(doc)
    with pytest.raises(InvalidInputError) as exc:
        _read(doc)
    return exc.value


def test_bad_uses_name_the_key():
    assert _bad(lambda d: d["mpc"].update(compare_lag_aware="yes")).field == "mpc.compare_lag_aware"
    e = _bad(lambda d: d["mpc"].update(compare_robust=False))
    assert e.field == "mpc.compare_lag_aware" and "compare_robust" in e.message
    e = _bad(lambda d: d.pop("evaluate"))
    assert e.field == "mpc.compare_lag_aware" and "[evaluate]" in e.message
    e = _bad(lambda d: d["evaluate"]["actuator"].pop("bandwidth_hz"))
    assert e.field == "mpc.compare_lag_aware" and "bandwidth_hz" in e.message
    # 100 Hz divides the 10 ms MPC sample but not its 2 ms prediction points: the lag-aware prediction refuses
    e = _bad(lambda d: d["evaluate"]["sensing"].update(rate_hz=100.0))
    assert e.field == "mpc.compare_lag_aware" and "inner_rate_hz" in e.message


def test_entry_with_the_key_and_not_without(showcase, comparison):
    out, seen = comparison
    design, arm, opts = showcase
    assert "evaluation" in out and "evaluation_lag_aware" in out
    # the lag-free robust run on the file's plant ("kalman"), then the lag-aware one with "kalman_lag"
    assert seen == [("kalman", None, 0.06, 0.25), ("kalman_lag", 200.0, 0.03, 0.1)]
    off = {**opts, "lag_aware": None, "evaluate": dataclasses.replace(opts["evaluate"], duration=0.02, window_s=0.01)}
    out_off = mp.robust_comparison(design, [], None, opts["yf"], off, arm, design.path_spec)
    assert "evaluation" in out_off and "evaluation_lag_aware" not in out_off


def test_lag_aware_entry_holds_the_limit(showcase, comparison):
    """On the showcase's evaluation plant, its noise included, the lag-aware robust MPC with "kalman_lag"
    keeps the command within umax (measured 0.879 umax; the lag-free robust MPC with that filter peaks
    at 1.025 umax, docs/design-notes.md §8), every step unsoftened, and ends the path earlier than the
    lag-free robust MPC with the file's "kalman" (measured 0.3333 against 0.3361 s, §9)."""
    out, _ = comparison
    design, _, opts = showcase
    lag, ref = out["evaluation_lag_aware"], out["evaluation"]
    assert set(ref) < set(lag)  # the figures of the existing entry, and more
    umax = design.spec.umax
    assert lag["status"] == "optimal"
    assert lag["peak_command"] <= LIMIT_TOL * umax, lag["peak_command"] / umax
    assert lag["saturated_time_s"] == 0.0
    assert lag["observer"] == "kalman_lag" and lag["actuator_lag_hz"] == opts["evaluate"].plant.actuator.bandwidth_hz
    assert lag["inner_rate_hz"] == opts["evaluate"].plant.sensing.rate_hz
    # the linear sampled loop with the filter that knows the lag (0.998606, docs/design-notes.md §8)
    assert lag["loop_spectral_radius"] < 1.0
    assert lag["path_end_time_s"] is not None and ref["path_end_time_s"] is not None
    assert lag["path_end_time_s"] < ref["path_end_time_s"]


def test_lag_free_robust_breaks_the_limit_with_kalman_lag(showcase):
    """The contrast that makes the limit above a test: on the same plant with "kalman_lag", the robust
    fast form with the lag-free prediction (the file's margins) breaks umax (measured 1.025 umax and
    1 ms of saturation; docs/design-notes.md §8)."""
    design, arm, opts = showcase
    design = design.with_speed_target(design.robust_speed_target)
    req = opts["evaluate"]
    plant = dataclasses.replace(req.plant, sensing=dataclasses.replace(req.plant.sensing, observer="kalman_lag"))
    ctl = MPCSampled(design, FastMPC(design, robust="disturbance"), ReferenceMPC(design).plan_at_rest(),
                     y_final=opts["yf"], path_end_tol=opts["path_end_tol"])
    ev = run_design(ctl, plant, DURATION, window_s=0.1, planning_arm=arm)
    assert ev.metrics["peak_command"] > 1.01 * design.spec.umax


def test_plan_at_rest_is_lag_free(showcase):
    """The lag-aware run starts from the robust comparison's plan at rest: the reference form that
    computes it has no lag and no robust margins, so those fields leave it unchanged, to the bit."""
    design, _, opts = showcase
    design = design.with_speed_target(design.robust_speed_target)
    lag = design_mpc(design.path_spec, dataclasses.replace(design.spec, **opts["lag_aware"]), design.arm)
    assert np.array_equal(ReferenceMPC(design).plan_at_rest(), ReferenceMPC(lag).plan_at_rest())


def _summary(rc):
    return {"model": "nonlinear", "torque_limit": 0.2, "speed": 2.0, "step_time_median_s": 1e-3,
            "step_time_p99_s": 2e-3, "reference_step_time_median_s": 0.1, "n_fallback": 0,
            "baseline_max_torque": 0.3, "baseline_time_over_limit_s": 0.02, "baseline_path_end_time_s": 0.327,
            "max_torque": 0.199, "time_over_limit_s": 0.0, "path_end_time_s": 0.31, "torque_bound_in_mpc": 0.196,
            "evaluation": {"peak_command": 0.34, "saturated_time_s": 0.06, "path_end_time_s": 0.308,
                           "observer": "kalman", "rate_hz": 1000.0},
            "robust_comparison": rc}


ROW = "robust MPC, lag-aware prediction (amplifier 200 Hz, inner law at 1000 Hz, margins 0.03 / 0.1), " \
      "kalman_lag observer, evaluation plant"


def test_table_row(tmp_path):
    rc = {"robust": "disturbance", "speed_target": 2.0,
          "nonlinear": {"max_torque": 0.1824, "time_over_limit_s": 0.0, "path_end_time_s": 0.3335},
          "evaluation": {"peak_command": 0.1855, "saturated_time_s": 0.0, "path_end_time_s": 0.3361,
                         "mpc_n_softened": 1, "status": "optimal"}}
    old = _mpc_table(_summary(rc), tmp_path).read_text()  # a summary from before the key
    assert "robust MPC on the evaluation plant" in old and "lag-aware" not in old
    lag = {"observer": "kalman_lag", "actuator_lag_hz": 200.0, "inner_rate_hz": 1000.0, "robust_margin": 0.03,
           "robust_growth": 0.1, "loop_spectral_radius": 0.9986, "peak_command": 0.1758, "saturated_time_s": 0.0,
           "path_end_time_s": 0.3333, "mpc_n_softened": 0, "status": "optimal"}
    text = _mpc_table(_summary({**rc, "evaluation_lag_aware": lag}), tmp_path).read_text()
    row = next(line for line in text.splitlines() if ROW in line)
    assert row.endswith("| 0.1758 | 0.0 | 0.3333 |"), row
    assert text.index("robust MPC on the evaluation plant") < text.index(ROW)
    # a diverged lag-aware run (status and message, no figures): no row, the rest of the table as before
    bad = {**rc, "evaluation_lag_aware": {"observer": "kalman_lag", "status": "diverged", "message": "x"}}
    assert _mpc_table(_summary(bad), tmp_path).read_text() == old
