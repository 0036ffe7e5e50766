"""Reference tracking's tip error, its causes separated; the shared outcome metrics.

The exact plan (finite cancellation, rest initial conditions) on the arm's own transfer function
is followed by the linear arm from rest exactly (N T = D Y, docs/design-notes.md §1), so with the
joint PD (22) around the planned joint trajectory the loop has nothing to correct: what is left
is numerical. The other causes (the paper's plan form, eq. (17)'s printed digits, the
nonlinearity, mismatch) are measured by the study against that floor.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.tracking import reference_tracking
from flexopt.evaluate.metrics import OUTCOME_METRICS, outcome_metrics
from flexopt.plant import TransferFunctionPlant
from flexopt.studies import tracking_vs_path as tvp

TF, YF = 2.7, -0.35
#: the bound on the exact plan's tip error [m]. Not a measured value: the closed loop and the joint
#: reference are two DOP853 integrations at rtol = 1e-10, atol = 1e-13 (flexopt.simulate), whose
#: per-step error is ~rtol |x| (|yf| = 0.35 m: ~3.5e-11 m) and accumulates over the ~1e4 steps of a
#: 3.7 s run, plus the cubic Hermite interpolation of the joint reference between its 1 kHz
#: samples. 1e-9 m leaves that room and is still 100x below the smallest physical cause (the
#: torque initial conditions, ~5e-7 |yf| = 1.75e-7 m by OutputPlan's documentation).
NUMERICAL_BOUND_M = 1e-9


def _track(plant, **plan):
    arm = FlexibleArm()
    result = stable_inversion(plant, OutputPlan(tf=TF, yf=YF, **plan))
    return result, reference_tracking(result, arm, kp=4.0, kv=0.33, model="linear", planning_arm=arm)


def test_exact_plan_on_the_linear_arm_tracks_to_the_integrator_tolerance():
    arm = FlexibleArm()
    plan, rt = _track(TransferFunctionPlant.from_arm(arm), cancellation="finite", initial_conditions="rest")
    assert rt.sim.t[-1] == pytest.approx(TF + 1.0)  # the move and 1 s after it
    err = np.abs(rt.sim.tip - plan.output(rt.sim.t))
    assert np.max(err) <= NUMERICAL_BOUND_M, np.max(err)
    assert abs(rt.sim.tip[-1] - YF) <= NUMERICAL_BOUND_M  # y_d = yf after tf: the plan's boundary condition


def test_the_bound_tells_the_paper_initial_conditions_apart():
    """The same loop with the paper's torque initial conditions (20) misses by far more than the bound."""
    arm = FlexibleArm()
    _, rt = _track(TransferFunctionPlant.from_arm(arm), cancellation="finite", initial_conditions="torque")
    # OutputPlan documents the miss as ~5e-7 |yf| for this plan ("~": half of it is kept as the floor),
    # which is far above the bound
    assert rt.max_tracking_error > 0.5 * 5e-7 * abs(YF) > 50 * NUMERICAL_BOUND_M


def test_printed_coefficients_leave_the_rigid_gain_offset():
    """Planned on eq. (17) as printed, run on the fitted arm: the tip ends at yf k_arm / k_printed.

    The torque of a plan that brings a type-2 plant k H(s)/s^2 (H(0) = 1) to rest at yf has zero
    impulse, and the final position is -k int t tau dt: linear in the rigid gain k. The PD holds the
    joint at the fitted arm's own response to that torque, so the arm ends where its rigid gain
    takes it. k_arm = (r + L) / J0 with J0 = I_H + rho A L (L^2 + 3 L r + 3 r^2) / 3 (the arm's rigid
    inertia, no tip mass), k_printed = 1.163e10 / 1.307e8 (eq. (17)'s digits).
    """
    arm = FlexibleArm()
    p = arm.params
    assert p.tip_mass == 0.0
    r, L = p.hub_radius, p.link_length
    j0 = p.hub_inertia + p.rho_a * L * (L ** 2 + 3 * L * r + 3 * r ** 2) / 3
    k_arm, k_printed = (r + L) / j0, 1.163e10 / 1.307e8
    expected = YF * (k_arm / k_printed - 1.0)
    _, rt = _track(tvp.PRINTED, cancellation="finite", initial_conditions="rest")
    last = rt.sim.t >= rt.sim.t[-1] - 0.5
    offset = float(np.mean(rt.sim.tip[last])) - YF
    assert abs(expected) > 1e-6  # the rounding matters at the µm level
    assert offset == pytest.approx(expected, abs=NUMERICAL_BOUND_M)


def test_fig2_constants_are_the_problem_file():
    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "problems" / "paper_stable_inversion.toml").read_text())
    assert np.array_equal(doc["plant"]["num"], tvp.PRINTED.num) and np.array_equal(doc["plant"]["den"], tvp.PRINTED.den)
    inv = doc["inversion"]
    fig2 = tvp.FIG2
    assert (inv["tf"], inv["yf"], doc["closed_loop"]["duration"]) == (fig2["tf"], fig2["yf"], fig2["duration"])
    assert (inv["cancellation"], inv.get("initial_conditions", "torque")) == tuple(tvp.PLANS[tvp.FIG2["plan"]].values())
    assert (doc["closed_loop"]["kp"], doc["closed_loop"]["kv"]) == (4.0, 0.33)


def test_outcome_metrics_closed_forms():
    t = np.linspace(0.0, 3.0, 3001)
    yf, a, b = -0.35, 2e-6, 5e-7
    # a step into the band at t = 1 s, then an offset a and a sinusoid of amplitude b, 4 whole periods
    # in the last second (mean exactly a over the window's 1001 samples up to the end-point sample)
    y = np.where(t < 1.0, 0.0, yf + a + b * np.sin(2 * np.pi * 4 * t))
    tau = np.sin(t)
    m, warnings = outcome_metrics(t, y, yf, tau=tau, tip_deflection=1e-3 * np.cos(t), link_length=0.5,
                                  settle_band_m=1e-4, window_s=1.0, y_ref=np.full_like(t, yf))
    assert tuple(m) == OUTCOME_METRICS and warnings == []
    last = t >= 2.0
    assert m["final_offset_m"] == pytest.approx(a, abs=b / 1000)
    # the 1 ms grid samples the crest to within (2 pi 4 * 0.5e-3)^2 / 2 ~ 8e-5 relative
    assert m["residual_vibration_m"] == pytest.approx(b, rel=2e-3)
    assert m["settle_time_s"] == pytest.approx(1.0)  # the first sample inside the band
    assert m["peak_torque"] == m["peak_command"] == pytest.approx(1.0, abs=1e-6)
    assert m["saturated_time_s"] == 0.0 and m["max_deflection_m"] == pytest.approx(1e-3)
    assert m["deflection_ratio"] == pytest.approx(2e-3) and m["max_tracking_error_m"] == pytest.approx(abs(yf))
    assert last.sum() == 1001
    # a run that ends outside the band has no settling time; a limit counts the saturated samples
    m2, _ = outcome_metrics(t, np.zeros_like(t), yf, tau=tau, tip_deflection=0 * t, link_length=0.5, window_s=1.0,
                            settle_band_m=1e-4, tau_cmd=2 * tau, torque_limit=1.0)
    assert m2["settle_time_s"] is None and m2["max_tracking_error_m"] is None
    # |2 sin t| > 1 on (pi/6, 5 pi/6): 2 pi / 3 s, to one 1 ms sample at each end
    assert m2["saturated_time_s"] == pytest.approx(2 * np.pi / 3, abs=2e-3)
    assert m2["peak_command"] == pytest.approx(2.0, abs=1e-6)
    with pytest.raises(InvalidInputError, match="metrics.tau"):
        outcome_metrics(t, y, yf, tau=tau[:-1], tip_deflection=tau, link_length=0.5, window_s=1.0, settle_band_m=1e-4)
    with pytest.raises(InvalidInputError, match="metrics.settle_band_m"):
        outcome_metrics(t, y, yf, tau=tau, tip_deflection=tau, link_length=0.5, window_s=1.0, settle_band_m=0.0)


def test_causes_need_a_run_longer_than_the_plan():
    with pytest.raises(InvalidInputError, match="duration"):
        tvp.tracking_causes(duration=2.0)


@pytest.mark.slow
def test_causes_table_separates_the_causes(tmp_path):
    rows = tvp.tracking_causes(runs={}, duration=5.0, yf=YF)
    by = {(r["task"].split(" ")[0], r["cause"].split(" ")[0]): r for r in rows}
    floor = by[("study", "none")]
    assert max(floor["max_error_move_m"], floor["max_error_after_m"]) <= NUMERICAL_BOUND_M
    # the paper's plan leaves far more than the floor; the exact plan on the nonlinear model is back
    # at the floor after the move (at rest the nonlinear terms vanish and the PD damps the rest)
    assert by[("study", "(a)")]["max_error_after_m"] > 100 * NUMERICAL_BOUND_M
    assert by[("study", "(b)")]["max_error_move_m"] > 100 * NUMERICAL_BOUND_M
    # the printed digits: the rigid-gain offset (test_printed_coefficients_leave_the_rigid_gain_offset)
    assert abs(by[("study", "(c)")]["final_offset_m"]) > 1e-6
    # Fig. 2: the three differences telescope to the total, so their offsets add exactly (round-off)
    parts = [by[("Fig.", c)]["final_offset_m"] for c in ("(a)", "(c)", "(b)")]
    total = by[("Fig.", "all")]
    assert sum(parts) == pytest.approx(total["final_offset_m"], abs=1e-15)
    assert total["max_error_move_m"] <= sum(by[("Fig.", c)]["max_error_move_m"] for c in ("(a)", "(c)", "(b)")) + 1e-15
    assert ("study", "(d)") not in by  # no mismatched runs given
    csv_path, md_path = tvp.write_causes(rows, tmp_path)
    assert csv_path.read_text().splitlines()[0] == ",".join(tvp.CAUSE_COLUMNS)
    assert md_path.read_text().count("\n") == 2 + len(rows)
    assert all(math.isfinite(r["max_error_move_m"]) for r in rows)
