"""The MPC's speed target (MPCSpec.speed_target, [mpc] speed_target): the speed its cost pulls
gamma_dot towards, and the fastest smooth law of the baselines aiming at the same speed."""

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flexopt.errors import InvalidInputError
from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, design_mpc, path_end_gamma, run_mpc
from flexopt.mpc import baselines as B
from flexopt.mpc.problem import read_mpc_problem

ROOT = Path(__file__).resolve().parents[1]
DURATION = 0.5  # the showcase's path ends near 0.29-0.31 s; by 0.5 s only the speed term is left


def _doc(**mpc):
    doc = tomllib.loads((ROOT / "problems" / "mpc_path_following.toml").read_text())
    doc["path"]["duration"] = DURATION
    doc["mpc"].pop("speed_target", None)
    doc["mpc"].update(mpc)
    return doc


@pytest.fixture(scope="module")
def designs():
    """The showcase's design with the target unset, set to v_d, and set to vmax (one build each)."""
    path_spec, spec, arm, _, opts = read_mpc_problem(_doc())
    out = {name: design_mpc(path_spec, dataclasses.replace(spec, speed_target=v), arm)
           for name, v in (("unset", None), ("v_d", path_spec.speed), ("vmax", spec.vmax))}
    return out, opts


def _run(design, opts):
    plan0 = ReferenceMPC(design).plan_at_rest()
    return plan0, run_mpc(design, DURATION, "linear", fast=FastMPC(design), initial_plan=plan0, y_final=opts["yf"])


@pytest.fixture(scope="module")
def runs(designs):
    d, opts = designs
    return {name: _run(design, opts) for name, design in d.items()}


def test_key_round_trips():
    spec = read_mpc_problem(_doc(speed_target=2.1))[1]
    assert spec.speed_target == 2.1
    assert read_mpc_problem(_doc())[1].speed_target is None
    assert read_mpc_problem(_doc(speed_target=2))[1].speed_target == 2.0  # an integer is a number
    # the showcase file sets it to vmax
    doc = tomllib.loads((ROOT / "problems" / "mpc_path_following.toml").read_text())
    spec = read_mpc_problem(doc)[1]
    assert spec.speed_target == spec.vmax == 2.2


@pytest.mark.parametrize("value", [2.3, 0.0, -1.0, math.inf, math.nan, "fast", True])
def test_bad_values_name_the_field(value):
    with pytest.raises(InvalidInputError) as e:
        read_mpc_problem(_doc(speed_target=value))
    assert e.value.field == "mpc.speed_target"
    with pytest.raises(InvalidInputError) as e:
        MPCSpec(umax=0.2, vmax=2.2, amax=50.0, speed_target=value)
    assert e.value.field == "speed_target"
    assert "speed_target" in e.value.message


def test_design_property(designs):
    d, _ = designs
    assert d["unset"].speed_target == d["unset"].speed == 2.0
    assert d["vmax"].speed_target == 2.2 and d["vmax"].speed == 2.0  # v_d stays the path's


def test_unset_is_the_path_speed_bit_for_bit(runs):
    """speed_target = None is the cost at v_d: the same first plan and the same closed loop, to the bit."""
    (p_unset, r_unset), (p_vd, r_vd), (p_vmax, r_vmax) = runs["unset"], runs["v_d"], runs["vmax"]
    assert np.array_equal(p_unset, p_vd)
    assert np.array_equal(r_unset.tau, r_vd.tau) and np.array_equal(r_unset.gamma_dot, r_vd.gamma_dot)
    assert np.array_equal([s.accel for s in r_unset.steps], [s.accel for s in r_vd.steps])
    # and the target is read: another target gives another first plan and another loop
    assert not np.array_equal(p_unset, p_vmax)
    assert not np.allclose(r_unset.gamma_dot, r_vmax.gamma_dot)


def test_cost_pulls_gamma_dot_to_the_target(runs, designs):
    d, _ = designs
    for name, target in (("unset", 2.0), ("vmax", 2.2)):
        _, r = runs[name]
        assert r.max_torque <= d[name].spec.umax
        # after the path end (~0.3 s) y_d(gamma) is flat to path_end_tol = 1e-3 |yf|: the error term's pull on
        # the speed is of that order, the speed term and |gamma_ddot| <= amax = 50 1/s^2 bring gamma_dot to the
        # target within ~10 ms of the path end; 0.01 is 5 % of the 0.2 difference between the two targets
        assert abs(r.gamma_dot[-1] - target) < 0.01, (name, r.gamma_dot[-1])
    # the faster target ends the path earlier
    assert runs["vmax"][1].path_end_time < runs["unset"][1].path_end_time


def test_smooth_law_aims_at_the_target(designs):
    d, opts = designs
    design = d["vmax"]
    gamma_end = path_end_gamma(design.path_spec.exosystem, opts["yf"], opts["path_end_tol"])
    k = 7.0
    p = B.smooth_law_point(design, k, "linear", gamma_end=gamma_end, duration=DURATION)
    # gamma_dot = v (1 - exp(-k t)) exactly (the law), integrated to rtol 1e-9: 1e-6 absolute is far inside
    t = p.result.t
    assert np.allclose(p.result.gamma_dot, 2.2 * (1.0 - np.exp(-k * t)), rtol=0, atol=1e-6)
    # an explicit speed overrides the target (v_d here), within (0, vmax]
    p_vd = B.smooth_law_point(design, k, "linear", gamma_end=gamma_end, duration=DURATION, speed=2.0)
    assert np.allclose(p_vd.result.gamma_dot, 2.0 * (1.0 - np.exp(-k * p_vd.result.t)), rtol=0, atol=1e-6)
    with pytest.raises(InvalidInputError) as e:
        B.smooth_law_point(design, k, gamma_end=gamma_end, speed=2.5)
    assert e.value.field == "speed"


def test_showcase_targets_and_the_robust_rule(designs):
    """The showcase's nominal MPC aims at vmax, its robust option at v_d (where its margins are measured),
    in the Monte Carlo's spec and in the problem's robust comparison alike."""
    from flexopt.mpc.problem import robust_speed_target
    from flexopt.studies.montecarlo import MPC_SHOWCASE, showcase_mpc_spec

    assert showcase_mpc_spec().speed_target == MPC_SHOWCASE["speed_target"] == 2.2
    assert showcase_mpc_spec(robust="disturbance").speed_target is None
    assert showcase_mpc_spec(robust="disturbance", speed_target=2.1).speed_target == 2.1
    d, _ = designs
    assert robust_speed_target(d["vmax"]) is None and robust_speed_target(d["unset"]) is None
    assert robust_speed_target(d["vmax"].with_speed_target(1.5)) == 1.5  # a target below v_d is kept
    moved = d["vmax"].with_speed_target(None)
    assert moved.speed_target == 2.0 and moved.model is d["vmax"].model  # the cost only: nothing rebuilt
    with pytest.raises(InvalidInputError) as e:
        d["vmax"].with_speed_target(3.0)
    assert e.value.field == "speed_target"


def test_problem_summary_reports_the_targets(tmp_path):
    """run(): ``speed`` stays v_d, ``speed_target`` is the file's; compare_robust's robust form aims at
    v_d, from its own plan at rest (the same run as the robust design at v_d, rebuilt here)."""
    from flexopt.mpc.problem import run

    doc = _doc(speed_target=2.2, reference=False, both_models=False, baselines=False, compare_robust=True,
               compare_lag_aware=False)  # (it needs the [evaluate] plant, popped here)
    doc["path"]["model"] = "linear"
    doc.pop("evaluate", None)
    s = run(doc, tmp_path / "m.toml").summary
    assert s["speed"] == 2.0 and s["speed_target"] == 2.2
    assert s["gamma_dot_max"] == pytest.approx(2.2, abs=0.01)  # the MPC reaches its target (see above)
    rc = s["robust_comparison"]
    assert rc["speed_target"] == 2.0
    path_spec, spec, arm, _, opts = read_mpc_problem(doc)
    robust = design_mpc(path_spec, dataclasses.replace(spec, speed_target=None), arm)
    r = run_mpc(robust, DURATION, "linear", fast=FastMPC(robust, robust="disturbance"),
                initial_plan=ReferenceMPC(robust).plan_at_rest(), output_rate=opts["output_rate"], y_final=opts["yf"],
                path_end_tol=opts["path_end_tol"])
    # the same computation twice (IPOPT's plan at rest converged to tol 1e-10 each time)
    assert rc["linear"]["max_torque"] == pytest.approx(r.max_torque, rel=1e-9)
    assert rc["linear"]["path_end_time_s"] == pytest.approx(r.path_end_time, rel=1e-9)
    # at v_d the robust form overshoots to ~2.10 catching up on the path after its torque-limited phase and
    # settles back to 2.0 only by ~1 s; at the file's 2.2 it would sit at 2.2 from ~0.4 s on: the two are told
    # apart by a band well inside that 0.1 difference
    assert np.max(r.gamma_dot) < 2.2 - 0.05


def test_baselines_at_a_target_between_v_d_and_vmax(tmp_path):
    """A target strictly between v_d and vmax: the fastest smooth law aims at it, and the offline optimum
    gains the variant gamma_dot <= target, between the optimum (<= vmax) and the v_d variant."""
    from flexopt.mpc.problem import run

    doc = _doc(speed_target=2.1, reference=False, both_models=False, baselines=True, compare_robust=False,
               compare_lag_aware=False)  # (it needs the [evaluate] plant, popped here)
    doc["path"]["model"] = "linear"
    doc["path"]["duration"] = 0.6
    doc.pop("evaluate", None)
    b = run(doc, tmp_path / "m.toml").summary["baselines"]
    assert b["speed"] == 2.0 and b["speed_target"] == 2.1 and "2.1" in b["comparison"]
    lin = b["models"]["linear"]
    assert lin["smooth_fastest"]["speed"] == 2.1 and lin["smooth_file_k"]["speed"] == 2.0
    assert lin["mpc"]["speed_target"] == 2.1 and lin["mpc_gap_to_optimum"] is not None
    var = b["offline_optimum_variants"]
    assert var["speed_at_most_target"]["vmax"] == 2.1
    # nested feasible sets (gamma_dot <= 2.0 within <= 2.1 within <= 2.2): each a local optimum from the
    # optimum's scaled plan, ordered as the sets are (IPOPT's tol 1e-8 on the arrival time)
    t_opt, t_target, t_vd = (b["offline_optimum"]["arrival_time_s"], var["speed_at_most_target"]["arrival_time_s"],
                             var["speed_at_most_v_d"]["arrival_time_s"])
    assert t_opt - 1e-8 <= t_target <= t_vd + 1e-8
    assert t_target > t_opt + 1e-4  # the bound binds: the optimum runs at vmax = 2.2 for most of the motion
