"""Baselines against the anchors of docs/design-notes.md §1 (each torque simulated exactly through the arm)."""

import numpy as np
import pytest

from flexopt.arm import FlexibleArm
from flexopt.baselines import collocation_design, flatness_min_time, flatness_trajectory, shaped_bang_bang, shaper_impulses
from flexopt.errors import InvalidInputError
from flexopt.robustness import mismatch_residuals, residual

from _direct_cases import PRINTED, TAU_MAX, YF


def test_shaper_impulses_sum_to_one_and_cancel_the_mode():
    for kind in ("zv", "zvd"):
        t, a = shaper_impulses([49.03, 233.17], kind)
        assert a.sum() == pytest.approx(1.0)
        for w in (49.03, 233.17):
            assert abs(np.sum(a * np.exp(1j * w * t))) < 1e-12
    with pytest.raises(InvalidInputError, match="kind"):
        shaper_impulses([1.0], "ei")


@pytest.mark.parametrize("kind,tf,worst", [("zv", 1.678, 63e-6), ("zvd", 1.756, 2.3e-6)])
@pytest.mark.parametrize("plant", ["arm", "printed"])
def test_shaped_bang_bang_anchors(kind, tf, worst, plant):
    r = shaped_bang_bang(FlexibleArm() if plant == "arm" else PRINTED, YF, TAU_MAX, kind)
    assert r.tf == pytest.approx(tf, abs=1e-3)
    assert r.peak_torque <= TAU_MAX * (1 + 1e-12)
    res = mismatch_residuals(r, r.tf, YF, cases={"nominal": {}, "EI-5%": {"ei": 0.95}, "EI+5%": {"ei": 1.05}})
    assert max(res["EI-5%"], res["EI+5%"]) <= worst * 1.05
    assert res["nominal"] < (1e-12 if plant == "arm" else 1e-6)


def test_flatness_anchors():
    arm = FlexibleArm()
    _, peak27 = flatness_trajectory(arm, YF, 2.7)
    assert peak27 / TAU_MAX == pytest.approx(1.151, abs=2e-3)
    r = flatness_min_time(arm, YF, TAU_MAX, lo=2.7, hi=3.1)
    assert r.tf == pytest.approx(2.898, abs=2e-3)
    assert r.peak_torque <= TAU_MAX * (1 + 1e-9)
    assert residual(r, r.tf, arm, YF).vibration < 1e-8


@pytest.mark.slow
def test_collocation_reports_success_but_vibrates():
    arm = FlexibleArm()
    r = collocation_design(arm, YF, TAU_MAX, tf=1.65, n_points=40)
    assert r.info["success"]
    assert r.peak_torque <= TAU_MAX * (1 + 1e-6)
    v = residual(r, r.tf, arm, YF).vibration
    assert 1e-4 < v < 3e-3  # 0.5-1.3 mm on the exact model (docs/design-notes.md §1)


@pytest.mark.parametrize("lo, hi", [(None, None), (3.0, 3.1), (2.0, 2.8)])
def test_flatness_bracket_is_checked_at_both_ends(lo, hi):
    """A feasible lower end (3.0 s > the minimum 2.898 s) or an infeasible upper end (2.8 s) moves
    the bracket; formerly the first returned ~3.0 s and the second raised NoSolutionError."""
    arm = FlexibleArm()
    r = flatness_min_time(arm, YF, TAU_MAX, lo=lo, hi=hi)
    lo_f, hi_f = r.info["bracket"]
    p_lo, p_hi = r.info["bracket_peaks"]
    assert p_lo > TAU_MAX >= p_hi  # the final bracket straddles the limit
    assert hi_f - lo_f <= 1e-4 * hi_f and r.tf == hi_f
    assert r.tf == pytest.approx(2.898, abs=2e-3)
    assert r.info["expansions"] == (0 if lo is None else 1)


def test_flatness_default_bracket_starts_at_the_rigid_bound():
    from flexopt.baselines.flatness import flatness_trajectory as traj
    from flexopt.limits import rigid_time_bound
    from flexopt.robustness import modal_model

    arm = FlexibleArm()
    tb = rigid_time_bound(modal_model(arm).rigid_gain, YF, TAU_MAX)
    assert traj(arm, YF, tb)[1] > TAU_MAX  # no smooth design meets the limit at the rigid bound
    with pytest.raises(InvalidInputError, match="lo"):
        flatness_min_time(arm, YF, TAU_MAX, lo=3.0, hi=2.0)
    with pytest.raises(InvalidInputError, match="torque"):
        flatness_min_time(arm, YF, -1.0)
