"""Direct torque designs, checked independently of the solver (scipy simulation of the plant)."""

import numpy as np
import pytest
import scipy.signal as sig

from flexopt.arm import FlexibleArm
from flexopt.direct import DirectSpec, RobustSet, direct_design
from flexopt.errors import InvalidInputError, NoSolutionError
from flexopt.limits import LIMIT_TOLERANCE, Limits
from flexopt.robustness import mismatch_residuals
from flexopt.status import Status

from _direct_cases import PRINTED, RIGID_BOUND, TAU_MAX, YF

#: terminal tolerance of an exact discretisation solved by an LP/QP [m]
TERMINAL_TOL = 1e-9


def simulate_independently(res, system, t_after=0.5, dt=None):
    """Apply the ZOH torque to ``system`` (scipy cont2discrete per sample, then free motion), outputs (n_out, n_t)."""
    A, B, C = system
    h = res.edges[1] - res.edges[0]
    sub = 10
    Ad, Bd, *_ = sig.cont2discrete((A, B, C, np.zeros((C.shape[0], 1))), h / sub, method="zoh")
    x = np.zeros(A.shape[0])
    ys, ts = [C @ x], [0.0]
    u = np.concatenate([np.repeat(res.values, sub), np.zeros(int(round(t_after / h)) * sub)])
    for k, uk in enumerate(u):
        x = Ad @ x + Bd[:, 0] * uk
        ys.append(C @ x)
        ts.append((k + 1) * h / sub)
    return np.array(ts), np.array(ys).T


def arm_system(arm):
    return arm.A, arm.B, arm.C  # rows: tip, theta, eta1


@pytest.fixture(scope="module")
def min_time():
    spec = DirectSpec(yf=YF, samples=200, limits=Limits(torque=TAU_MAX), objective="time")
    return direct_design(PRINTED, spec, "cvxpy")


def test_min_time_within_a_tenth_percent_of_rigid_bound(min_time):
    r = min_time
    assert r.status is Status.OPTIMAL
    assert r.rigid_bound == pytest.approx(RIGID_BOUND, abs=5e-4)
    assert r.rigid_bound <= r.tf <= r.rigid_bound * 1.001
    lo, hi = r.bracket
    assert lo < hi == r.tf and hi - lo <= 1e-4 * hi
    assert r.tf == pytest.approx(1.602, abs=1e-3)  # docs/design-notes.md §1


def test_min_time_design_is_feasible_through_the_plant(min_time):
    import control

    r = min_time
    ss = control.tf2ss(control.tf(PRINTED.num, PRINTED.den))
    t, y = simulate_independently(r, (np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)))
    assert np.max(np.abs(r.values)) <= TAU_MAX * (1 + 1e-9)
    after = t >= r.tf - 1e-12
    assert np.max(np.abs(y[0, after] - YF)) < 1e-7 * abs(YF)  # tf2ss companion form is ill-conditioned
    assert r.terminal_error < TERMINAL_TOL


def test_min_time_below_the_bracket_is_infeasible(min_time):
    r = min_time
    for tf in (r.bracket[0], 0.98 * r.tf):
        with pytest.raises(NoSolutionError, match="infeasible") as exc:
            direct_design(PRINTED, DirectSpec(yf=YF, samples=200, tf=tf, limits=Limits(torque=TAU_MAX),
                                              objective="energy"))
        assert exc.value.status is Status.INFEASIBLE
    assert f"{r.rigid_bound:.5f}" in str(exc.value) and exc.value.bound == pytest.approx(r.rigid_bound)


@pytest.fixture(scope="module")
def limited_spec():
    # energy-optimal 2.0 s move with every limit; tip deflection and joint speed bind
    return DirectSpec(yf=YF, samples=120, tf=2.0, objective="energy",
                      limits=Limits(torque=TAU_MAX, torque_rate=0.1, tip_deflection=1.8e-3, joint_speed=0.45))


@pytest.fixture(scope="module")
def limited(limited_spec):
    return {m: direct_design(FlexibleArm(), limited_spec, m) for m in ("cvxpy", "casadi", "ipopt")}


def test_limited_design_meets_limits_on_a_dense_grid(limited, arm):
    r = limited["cvxpy"]
    lim = r.spec.limits
    t, y = simulate_independently(r, arm_system(arm), t_after=0.5)
    inside = t <= r.tf + 1e-12
    assert np.max(np.abs(y[0, ~inside] - YF)) < TERMINAL_TOL
    assert np.max(np.abs(y[2, inside])) <= lim.tip_deflection * (1 + LIMIT_TOLERANCE)
    thd = np.gradient(y[1], t)  # independent joint speed from theta (checked at 10x the sample rate)
    assert np.max(np.abs(thd[inside])) <= lim.joint_speed * (1 + LIMIT_TOLERANCE) * 1.002
    jumps = np.abs(np.diff(np.concatenate([[0.0], r.values, [0.0]])))
    assert np.max(jumps) / (r.tf / r.spec.samples) <= lim.torque_rate * (1 + 1e-9)
    # the state limits are active, otherwise this test checks nothing
    assert r.limit_violations["tip_deflection"]["ratio"] > 0.99
    assert r.limit_violations["joint_speed"]["ratio"] > 0.99
    for v in r.limit_violations.values():
        assert v["ratio"] <= 1 + LIMIT_TOLERANCE


def test_backends_agree_on_the_limited_problem(limited):
    ref = limited["cvxpy"]
    for m in ("casadi", "ipopt"):
        r = limited[m]
        assert r.energy == pytest.approx(ref.energy, rel=1e-5)
        assert np.max(np.abs(r.values - ref.values)) <= 2e-3 * TAU_MAX


def test_peak_objective_backends_agree_and_beat_energy(arm):
    spec = DirectSpec(yf=YF, samples=100, tf=2.0, objective="peak", limits=Limits(tip_deflection=3e-3))
    peaks = {m: direct_design(arm, spec, m).peak_torque for m in ("cvxpy", "casadi")}
    assert peaks["casadi"] == pytest.approx(peaks["cvxpy"], rel=1e-6)
    e = direct_design(arm, DirectSpec(yf=YF, samples=100, tf=2.0, objective="energy",
                                      limits=Limits(tip_deflection=3e-3)))
    assert peaks["cvxpy"] <= e.peak_torque * (1 + 1e-9)
    assert peaks["cvxpy"] >= 4 * abs(YF) / (arm.rigid_gain * 2.0**2) * (1 - 1e-9)  # rigid bang-bang level


@pytest.mark.parametrize("robust", [RobustSet.from_factors(ei=(0.95, 1.05)),
                                    RobustSet.from_factors(ei=(0.95, 1.05), rho_a=(0.95, 1.05), max_residual=2e-6)])
def test_robust_min_time_residual_within_bound(robust, arm):
    spec = DirectSpec(yf=YF, samples=200, limits=Limits(torque=TAU_MAX), objective="time", robust=robust)
    r = direct_design(arm, spec, "casadi")
    bound = robust.max_residual if robust.max_residual is not None else 1e-9
    res = mismatch_residuals(r, r.tf, YF, cases=robust.case_names())
    assert max(res.values()) <= bound * (1 + 1e-6)
    assert r.tf < 1.756  # faster than ZVD.ZVD (docs/design-notes.md §1)
    with pytest.raises(NoSolutionError, match="infeasible"):
        direct_design(arm, DirectSpec(yf=YF, samples=200, tf=0.98 * r.tf, limits=Limits(torque=TAU_MAX),
                                      objective="energy", robust=robust), "casadi")


def test_bad_specs():
    with pytest.raises(InvalidInputError, match="direct.tf"):
        DirectSpec(yf=YF, objective="energy")
    with pytest.raises(InvalidInputError, match="direct.tf"):
        DirectSpec(yf=YF, tf=2.0, objective="time", limits=Limits(torque=1.0))
    with pytest.raises(InvalidInputError, match="limits.torque"):
        DirectSpec(yf=YF, objective="time")
    with pytest.raises(InvalidInputError, match="direct.samples"):
        DirectSpec(yf=YF, tf=1.0, samples=2)
    with pytest.raises(InvalidInputError, match="direct.yf"):
        DirectSpec(yf=0.0, tf=1.0)
    with pytest.raises(InvalidInputError, match="limits.tip_deflection"):
        direct_design(PRINTED, DirectSpec(yf=YF, tf=2.0, limits=Limits(tip_deflection=1e-3)))
    with pytest.raises(InvalidInputError, match="direct.method"):
        direct_design(PRINTED, DirectSpec(yf=YF, tf=2.0), "gurobi")
    with pytest.raises(InvalidInputError, match="direct.method"):
        direct_design(PRINTED, DirectSpec(yf=YF, limits=Limits(torque=TAU_MAX), objective="time"), "ipopt")
