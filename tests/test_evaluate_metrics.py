"""The shared outcome metrics (flexopt.evaluate.metrics) on signals with closed-form answers."""

import math

import numpy as np
import pytest

from flexopt.evaluate import OUTCOME_METRICS, outcome_metrics
from flexopt.evaluate.metrics import time_above


def _run(y, t, **kw):
    z = np.zeros_like(t)
    args = dict(tau=z, tip_deflection=z, link_length=0.5, window_s=1.0, settle_band_m=1e-4)
    args.update(kw)
    return outcome_metrics(t, y, -0.35, **args)[0]


def test_offset_and_vibration_of_a_sine_about_an_offset():
    """y = yf + c + a sin(2 pi f t): over a window of whole periods the mean is yf + c (to the
    sampling's quadrature error, zero for an equispaced grid over whole periods up to one end
    sample: a / N) and the largest deviation from it is a (sampled: within a (1 - cos(pi f dt)))."""
    t = np.linspace(0.0, 3.0, 30001)
    a, c, f = 2e-5, 3e-6, 5.0
    m = _run(-0.35 + c + a * np.sin(2 * np.pi * f * t), t)
    assert list(m) == list(OUTCOME_METRICS)
    n = np.count_nonzero(t >= 2.0 - 1e-12)
    assert m["final_offset_m"] == pytest.approx(c, abs=a / n + 1e-18)
    assert m["residual_vibration_m"] == pytest.approx(a, abs=a * (1 - math.cos(math.pi * f * 1e-4)) + a / n)
    assert m["settle_time_s"] == 0.0  # never outside the 1e-4 band


def test_settle_time_of_an_exponential_approach():
    """y = yf + e^{-t}: the last sample outside the band is at t < ln(1/band), so the settle time
    is the first grid point at or after ln(1e4) = 9.2103 s."""
    t = np.linspace(0.0, 12.0, 12001)
    m = _run(-0.35 + np.exp(-t), t)
    assert math.log(1e4) <= m["settle_time_s"] <= math.log(1e4) + 1e-3
    assert _run(-0.35 + np.exp(-t / 10), t)["settle_time_s"] is None  # still outside at the end


def test_time_above_held_and_continuous():
    """A held command acts for whole periods; a continuous triangle 0 -> 1 -> 0 over [0, 2] is above
    1/2 for exactly 1 s (the 10 us grid: within 1e-5)."""
    t = np.arange(6) * 1e-3
    u = np.array([0.0, 2.0, 2.0, 0.0, 2.0, 5.0])  # the last sample never acts
    assert time_above(t, u, 1.0, held=True) == pytest.approx(3e-3, rel=1e-12)
    tt = np.array([0.0, 1.0, 2.0])
    assert time_above(tt, np.array([0.0, 1.0, 0.0]), 0.5, held=False) == pytest.approx(1.0, abs=2e-5)
    m = _run(np.full(6, -0.35), t, tau=np.minimum(u, 1.0), tau_cmd=u, torque_limit=1.0)
    assert m["peak_command"] == 5.0 and m["peak_torque"] == 1.0 and m["saturated_time_s"] == pytest.approx(3e-3)


def test_an_oscillation_that_ends_in_the_band_is_not_settled():
    """A steady 100 µm oscillation about yf whose last samples fall inside the 1e-4 m band: without
    the dwell rule its 'settle time' would be the run's end. It must stay inside for
    DEFAULT_SETTLE_DWELL_S (longer than the slowest flexible mode's period) to count."""
    from flexopt.evaluate.metrics import DEFAULT_SETTLE_DWELL_S, settle_time

    t = np.linspace(0.0, 5.0, 5001)
    y = -0.35 + 1e-4 * 1.5 * np.cos(2 * np.pi * 7.8 * (t - 5.0))  # the last sample at the crest: outside
    y[-3:] = -0.35  # the last three samples inside
    assert settle_time(t, y, -0.35, 1e-4) is None
    assert 2 * np.pi / 49.03 < DEFAULT_SETTLE_DWELL_S
    y[t > 4.5] = -0.35  # inside for the last 0.5 s: settled then
    assert settle_time(t, y, -0.35, 1e-4) == pytest.approx(4.501, abs=1e-9)
