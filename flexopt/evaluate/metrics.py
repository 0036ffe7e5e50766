"""One vocabulary of outcome metrics for every run, sampled or continuous (:func:`outcome_metrics`).

The names are those of ``summary.json``'s ``evaluation`` object (:data:`OUTCOME_METRICS`):

* ``final_offset_m``: mean of ``y - yf`` over the last window;
* ``residual_vibration_m``: ``max |y - mean|`` over the last window (the oscillation, offset removed);
* ``settle_time_s``: the first sample after the last one with ``|y - yf| > settle_band_m`` (0 when
  never outside), None when the run does not stay inside the band for at least
  :data:`DEFAULT_SETTLE_DWELL_S` after it (:func:`settle_time`: an oscillation whose last sample
  happens to fall inside the band is not settled);
* ``peak_torque`` (applied), ``peak_command`` (before saturation);
* ``saturated_time_s``: the time the command spends above the torque limit (0 without one);
* ``max_deflection_m``, ``deflection_ratio`` (over the link length);
* ``max_tracking_error_m``: ``max |y - y_ref|`` (None without a reference).
"""

from __future__ import annotations

import numpy as np

from flexopt import validate
from flexopt.errors import InvalidInputError
from flexopt.validity import deflection_fields

__all__ = ["OUTCOME_METRICS", "DEFAULT_SETTLE_DWELL_S", "outcome_metrics", "settle_time", "time_above"]

#: a run is settled only if it stays in the band for at least this long [s] after the settle time:
#: longer than one period of the IST arm's slowest flexible mode (2 pi / 49.03 rad/s = 0.128 s), so
#: an oscillation about yf crossing into the band near the end of a run is not read as settled
DEFAULT_SETTLE_DWELL_S = 0.2

#: the outcome metrics, in order (the run's settings follow them in an evaluation's ``metrics``)
OUTCOME_METRICS = ("final_offset_m", "residual_vibration_m", "settle_time_s", "settle_band_m", "peak_torque",
                   "peak_command", "saturated_time_s", "max_deflection_m", "deflection_ratio", "max_tracking_error_m")


def _series(field: str, value, n: int) -> np.ndarray:
    """A finite 1-D array of ``n`` samples (one per time of ``t``)."""
    arr = validate.array(field, value, 1)
    if arr.size != n:
        raise InvalidInputError(field, f"must have one value per time sample ({n}), got {arr.size}")
    return arr


def settle_time(t, y, yf: float, band: float, dwell_s: float = DEFAULT_SETTLE_DWELL_S) -> float | None:
    """The first sample after the last one with ``|y - yf| > band`` [s]: 0 when never outside; None
    when the run ends outside the band or stays inside it for less than ``dwell_s`` after that."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    outside = np.nonzero(np.abs(y - yf) > band)[0]
    if outside.size == 0:
        return 0.0
    if outside[-1] == t.size - 1:
        return None
    settle = float(t[outside[-1] + 1])
    return settle if t[-1] - settle >= dwell_s - 1e-12 else None


def time_above(t: np.ndarray, u: np.ndarray, level: float, *, held: bool) -> float:
    """Time with ``|u| > level`` [s].

    ``held``: ``u[k]`` acts over ``[t[k], t[k+1])`` (a sampled command; the last sample never
    acts). Otherwise ``u`` is a continuous signal, linearly interpolated and measured on a 10 µs grid.
    """
    t, u = np.asarray(t, float), np.asarray(u, float)
    if held:
        return float(np.sum(np.diff(t)[np.abs(u[:-1]) > level]))
    tt = np.arange(t[0], t[-1], 1e-5)
    return float(np.count_nonzero(np.abs(np.interp(tt, t, u)) > level) * 1e-5)


def outcome_metrics(t, y, yf: float, *, tau, tip_deflection, link_length: float, window_s: float,
                    settle_band_m: float, tau_cmd=None, torque_limit: float | None = None, y_ref=None,
                    held: bool = True, settle_dwell_s: float = DEFAULT_SETTLE_DWELL_S) -> tuple[dict, list[str]]:
    """The outcome metrics of one run (module docstring) and its small-deflection warnings.

    Parameters
    ----------
    t, y : ndarray
        Times [s] and the true tip position [m].
    yf : float
        The target the offset and the settle band refer to [m].
    tau, tau_cmd : ndarray
        Applied torque and the command before saturation (default: the applied torque).
    tip_deflection : ndarray
        True tip deflection [m].
    link_length : float
    window_s, settle_band_m : float
    torque_limit : float, optional
    y_ref : ndarray, optional
        The design's tip reference (for ``max_tracking_error_m``).
    held : bool
        ``tau_cmd`` is a sampled, held command (True) or a continuous signal (see :func:`time_above`).
    settle_dwell_s : float
        See :func:`settle_time`.
    """
    t = validate.array("metrics.t", t, 1)
    n = t.size
    y = _series("metrics.y", y, n)
    tau = _series("metrics.tau", tau, n)
    tip_deflection = _series("metrics.tip_deflection", tip_deflection, n)
    tau_cmd = tau if tau_cmd is None else _series("metrics.tau_cmd", tau_cmd, n)
    yf = validate.number("metrics.yf", yf)
    settle_band_m = validate.number("metrics.settle_band_m", settle_band_m, positive=True)
    window_s = validate.number("metrics.window_s", window_s, positive=True)
    last = t >= t[-1] - window_s - 1e-12
    mean = float(np.mean(y[last]))
    settle = settle_time(t, y, yf, settle_band_m, settle_dwell_s)
    saturated = 0.0 if torque_limit is None else time_above(t, tau_cmd, torque_limit, held=held)
    fields, warnings = deflection_fields(float(np.max(np.abs(tip_deflection))), link_length)
    return {
        "final_offset_m": mean - yf,
        "residual_vibration_m": float(np.max(np.abs(y[last] - mean))),
        "settle_time_s": settle,
        "settle_band_m": settle_band_m,
        "peak_torque": float(np.max(np.abs(tau))),
        "peak_command": float(np.max(np.abs(tau_cmd))),
        "saturated_time_s": saturated,
        **fields,
        "max_tracking_error_m": None if y_ref is None else float(np.max(np.abs(y - _series("metrics.y_ref", y_ref, n)))),
    }, warnings
