"""Fair baselines of the MPC (flexopt.mpc.baselines): the fastest smooth law within the limit, the
offline optimum, and their place in the problem's summary and the results table."""

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flexopt.errors import InvalidInputError
from flexopt.mpc import FastMPC, ReferenceMPC, design_mpc, path_end_gamma, run_mpc
from flexopt.mpc import baselines as B
from flexopt.mpc.model import PredictionModel
from flexopt.mpc.problem import read_mpc_problem
from flexopt.pathfollow.simulation import design_path_controller, simulate_path_following
from flexopt.pathfollow.timing import SmoothTiming
from flexopt.reproduce import _mpc_table

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def setup():
    doc = tomllib.loads((ROOT / "problems" / "mpc_path_following.toml").read_text())
    doc["path"]["duration"] = 0.6  # the path ends near 0.31 s; shorter runs keep the test quick
    path_spec, spec, arm, _, opts = read_mpc_problem(doc)
    design = design_mpc(path_spec, spec, arm)
    exo = path_spec.exosystem
    gamma_end = path_end_gamma(exo, opts["yf"], opts["path_end_tol"])
    return design, gamma_end, opts


@pytest.fixture(scope="module")
def fastest(setup):
    design, gamma_end, _ = setup
    return B.fastest_smooth_law(design, "linear", gamma_end=gamma_end, k_start=7.5, widen=1.1, n_checks=1)


@pytest.fixture(scope="module")
def offline(setup, fastest):
    design, gamma_end, opts = setup
    init = ReferenceMPC(design).plan_at_rest()
    mpc = run_mpc(design, 0.6, "linear", fast=FastMPC(design), initial_plan=init, y_final=opts["yf"])
    warm = {"mpc": np.array([s.accel for s in mpc.steps]),
            "smooth_fastest": B.sampled_smooth_plan(fastest.k, fastest.speed, design.spec.sample_time, 60)}
    opt = B.offline_optimum(design, gamma_end=gamma_end, plan_duration=0.4, warm_starts=warm, subdivisions=20)
    return opt, mpc, warm


def _smooth_peak(design, k):
    """Peak torque of the smooth law at rate k aiming at the MPC's speed target, by the path-following
    route alone (its own design, scheduled on [0, target])."""
    spec = dataclasses.replace(design.path_spec, timing=SmoothTiming(design.speed_target, k), duration=0.6)
    res = simulate_path_following(spec, design.arm, "linear", controller=design_path_controller(spec, design.arm))
    return float(np.max(np.abs(res.tau)))


def test_fastest_k_is_the_limit(setup, fastest):
    design, _, _ = setup
    umax = design.spec.umax
    assert fastest.point.max_torque <= umax
    assert fastest.k_over is not None and fastest.k_over - fastest.k <= fastest.rtol * fastest.k
    # independent route (a fresh design of the smooth law): k passes, k (1 + rtol) breaks the limit
    assert _smooth_peak(design, fastest.k) <= umax
    assert _smooth_peak(design, fastest.k * (1.0 + fastest.rtol)) > umax
    assert fastest.monotone
    # the law aims at the MPC's speed target (the showcase's 2.2 = vmax, not v_d = 2.0): equal top speeds
    assert fastest.speed == design.speed_target == design.spec.vmax != design.speed
    assert fastest.summary()["speed"] == fastest.speed
    # the smooth law's gamma_ddot peaks at k v: within amax
    assert fastest.k * fastest.speed <= design.spec.amax


def test_offline_constraints_on_its_grid(setup, offline):
    design, gamma_end, _ = setup
    opt, _, _ = offline
    spec, m = design.spec, opt.model
    exo = design.path_spec.exosystem
    a = opt.plan
    # the numpy reference prediction (not the compiled kernel IPOPT used): |u| <= umax up to IPOPT's
    # constr_viol_tol (1e-9 absolute) and the two implementations' rounding (1e-12 relative of |L omega| ~ 1e3)
    u = m.linearise_numpy(np.zeros(design.arm.n_x), exo.gamma0, 0.0, exo.omega(exo.gamma0), a).u
    assert np.max(np.abs(u)) <= spec.umax + 1e-8
    assert np.all(np.abs(a) <= spec.amax * (1 + 1e-12))
    v = np.concatenate([[0.0], np.cumsum(a) * m.Ts])  # gamma_dot at the samples (piecewise linear between)
    assert np.all(v >= -1e-9) and np.all(v <= spec.vmax + 1e-9)
    # gamma at the arrival time, integrated here from the plan (piecewise quadratic from rest)
    T = opt.arrival_time_s
    i = int(T // m.Ts)
    g = exo.gamma0 + sum(v[j] * m.Ts + 0.5 * a[j] * m.Ts**2 for j in range(i))
    s = T - i * m.Ts
    g += v[i] * s + 0.5 * a[i] * s**2
    assert g >= gamma_end - 1e-9


def test_offline_replay_within_limit_to_discretisation(setup, offline):
    design, _, opts = setup
    opt, _, _ = offline
    exo = design.path_spec.exosystem
    umax = design.spec.umax
    rep = B.replay_plan(design, opt.plan, "linear", duration=0.6, y_final=opts["yf"])
    # the prediction's cubic hold is O(dt^4): with the same plan on a grid twice as coarse,
    # u_coarse - u_fine ~ (16 - 1) err_fine, so err_fine ~ max|u_coarse - u_fine| / 15 (Richardson);
    # factor 2 for the asymptotic regime, plus the integrator (rtol 1e-9 on |K x| <~ 1e2)
    m = opt.model
    coarse = PredictionModel(design.arm.A, design.arm.B, design.K, design.baseline.plant.C, exo, design.model.rational,
                             dataclasses.replace(design.spec, horizon=m.N * m.Ts, subdivisions=m.M // 2),
                             D=design.baseline.plant.D)
    st = (np.zeros(design.arm.n_x), exo.gamma0, 0.0, exo.omega(exo.gamma0))
    u_f = m.linearise_numpy(*st, opt.plan).u
    u_c = coarse.linearise_numpy(*st, opt.plan).u
    tol = 2.0 * np.max(np.abs(u_c - u_f[1::2])) / 15.0 + 1e-7
    assert rep.max_torque <= umax + tol
    # the replay is the plan: the same arrival time (gamma integrated exactly both ways; the crossing
    # interpolated linearly on the 0.5 ms grid: |gamma_ddot| dt^2 / 8 / gamma_dot < 1e-5 s)
    assert abs(rep.path_end_time - opt.arrival_time_s) < 1e-5


def test_offline_not_worse_than_warm_starts_and_above_bound(setup, offline, fastest):
    design, gamma_end, opts = setup
    opt, mpc, _ = offline
    spec = design.spec
    for name, s in opt.starts.items():
        assert s["status"].ok, name
        assert s["arrival_time_s"] <= s["start_arrival_time_s"] + 1e-9, name
    assert opt.arrival_time_s <= mpc.path_end_time
    assert opt.arrival_time_s <= fastest.point.path_end_time_s
    # independent bound: from rest at |gamma_ddot| <= amax up to gamma_dot = vmax, then vmax
    d = gamma_end - design.path_spec.exosystem.gamma0
    assert d > spec.vmax**2 / (2 * spec.amax)
    bound = spec.vmax / spec.amax + (d - spec.vmax**2 / (2 * spec.amax)) / spec.vmax
    assert B.kinematic_lower_bound(gamma_end, design.path_spec.exosystem.gamma0, spec.vmax, spec.amax) \
        == pytest.approx(bound, rel=1e-12)
    assert opt.arrival_time_s >= bound
    # a shorter distance is reached in the acceleration phase only
    assert B.kinematic_lower_bound(0.01, 0.0, spec.vmax, spec.amax) == pytest.approx(math.sqrt(2 * 0.01 / spec.amax))


def test_sampled_smooth_plan_matches_speed():
    k, v, Ts = 7.0, 2.0, 0.01
    a = B.sampled_smooth_plan(k, v, Ts, 30)
    t = Ts * np.arange(31)
    assert np.allclose(np.concatenate([[0.0], np.cumsum(a) * Ts]), v * (1 - np.exp(-k * t)), rtol=0, atol=1e-13)


def test_bad_inputs(setup):
    design, gamma_end, _ = setup
    with pytest.raises(InvalidInputError) as e:
        B.fastest_smooth_law(design, gamma_end=gamma_end, rtol=0.0)
    assert e.value.field == "rtol"
    with pytest.raises(InvalidInputError) as e:
        B.offline_optimum(design, gamma_end=gamma_end, plan_duration=0.4, warm_starts={})
    assert e.value.field == "warm_starts"
    with pytest.raises(InvalidInputError) as e:  # beyond the schedule's range [0, spec.vmax]
        B.offline_optimum(design, gamma_end=gamma_end, plan_duration=0.4, warm_starts={"z": [0.0]},
                          vmax=1.1 * design.spec.vmax)
    assert e.value.field == "vmax"
    with pytest.raises(InvalidInputError) as e:
        B.smooth_law_point(design, -1.0, gamma_end=gamma_end)
    assert e.value.field == "k"


def test_problem_option():
    doc = tomllib.loads((ROOT / "problems" / "mpc_path_following.toml").read_text())
    doc["mpc"].pop("baselines", None)
    assert read_mpc_problem(doc)[4]["baselines"] is False
    doc["mpc"]["baselines"] = "yes"
    with pytest.raises(InvalidInputError) as e:
        read_mpc_problem(doc)
    assert e.value.field == "mpc.baselines"


def test_table_rows(tmp_path):
    law = {"max_torque": 0.2, "time_over_limit_s": 0.0, "path_end_time_s": 0.36}
    summary = {"model": "linear", "torque_limit": 0.2, "speed": 2.0, "step_time_median_s": 1e-3,
               "step_time_p99_s": 2e-3, "reference_step_time_median_s": 0.1, "n_fallback": 0,
               "baseline_max_torque": 0.3, "baseline_time_over_limit_s": 0.02, "baseline_path_end_time_s": 0.327,
               "max_torque": 0.199, "time_over_limit_s": 0.0, "path_end_time_s": 0.31, "torque_bound_in_mpc": 0.196,
               "evaluation": {"peak_command": 0.34, "saturated_time_s": 0.06, "path_end_time_s": 0.308,
                              "observer": "kalman", "rate_hz": 1000.0},
               "baselines": {"kinematic_lower_bound_s": 0.23, "offline_optimum": {"ipopt_status": "Solve_Succeeded"},
                             "models": {"linear": {
                                 "smooth_file_k": {**law, "k": 10.0, "path_end_time_s": 0.327},
                                 "smooth_fastest": {**law, "k": 7.0, "k_rtol": 1e-3},
                                 "mpc": law, "offline_optimum": {**law, "path_end_time_s": 0.288},
                                 "mpc_gap_to_optimum": 0.31 / 0.288 - 1}}}}
    text = _mpc_table(summary, tmp_path).read_text()
    for row in ("smooth timing law (baseline)", "MPC on gamma_ddot (fast form)", "MPC on the evaluation plant",
                "fastest smooth timing law within the limit (k = 7", "offline optimum"):
        assert row in text
    assert "7.6%" in text  # 0.31 / 0.288 - 1


def test_table_speed_target_and_robust_columns(tmp_path):
    """The table says which speed each law aims at, and puts the robust MPC beside the nominal one."""
    law = {"max_torque": 0.2, "time_over_limit_s": 0.0, "path_end_time_s": 0.35}
    summary = {"model": "linear", "torque_limit": 0.2, "speed": 2.0, "speed_target": 2.2, "step_time_median_s": 1e-3,
               "step_time_p99_s": 2e-3, "reference_step_time_median_s": 0.1, "n_fallback": 0,
               "baseline_max_torque": 0.3, "baseline_time_over_limit_s": 0.02, "baseline_path_end_time_s": 0.327,
               "max_torque": 0.199, "time_over_limit_s": 0.0, "path_end_time_s": 0.292, "torque_bound_in_mpc": 0.196,
               "baselines": {"kinematic_lower_bound_s": 0.23, "comparison": "equal top speeds",
                             "offline_optimum": {"ipopt_status": "Solve_Succeeded"},
                             "offline_optimum_variants": {"speed_at_most_target": {"arrival_time_s": 0.29}},
                             "models": {"linear": {
                                 "smooth_file_k": {**law, "k": 10.0, "speed": 2.0, "path_end_time_s": 0.327},
                                 "smooth_fastest": {**law, "k": 6.26, "k_rtol": 1e-3, "speed": 2.2},
                                 "mpc": {**law, "path_end_time_s": 0.292},
                                 "mpc_robust": {**law, "path_end_time_s": 0.329, "speed_target": 2.0},
                                 "offline_optimum": {**law, "path_end_time_s": 0.288},
                                 "mpc_gap_to_optimum": 0.292 / 0.288 - 1,
                                 "mpc_robust_gap_to_optimum": 0.329 / 0.288 - 1}}}}
    text = _mpc_table(summary, tmp_path).read_text()
    assert "MPC speed target 2.2" in text
    assert "fastest smooth timing law within the limit (v = 2.2, the MPC's speed target, k = 6.26" in text
    assert "smooth k = 10.0, v = 2 [s]" in text and "fastest smooth within limit, v = 2.2 [s]" in text
    assert "| MPC, v = 2.2 [s] | robust MPC, v = 2 [s] |" in text and "| robust MPC gap to the optimum |" in text
    assert "| 1.4% | 14.2% |" in text  # 0.292 / 0.288 - 1, 0.329 / 0.288 - 1
    assert "with gamma_dot <= the MPC's speed target: 0.2900 s" in text
    assert "Speeds compared: equal top speeds." in text
