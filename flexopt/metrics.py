"""Outcome metrics of a run, one vocabulary for every controller and study.

The names are those of the ``evaluation`` object of ``summary.json``
(:data:`flexopt.evaluate.METRICS`): a run's tip ``y(t)`` against its final value ``yf`` over the
last window, the settling time into a band, the peak torque and the largest tip deflection.
"""

from __future__ import annotations

import numpy as np

from flexopt import validate
from flexopt.errors import InvalidInputError
from flexopt.validity import deflection_fields

__all__ = ["outcome_metrics", "OUTCOME_METRICS"]

#: keys of :func:`outcome_metrics`'s dict, in order
OUTCOME_METRICS = ("final_offset_m", "residual_vibration_m", "settle_time_s", "settle_band_m", "peak_torque",
                   "peak_command", "saturated_time_s", "max_deflection_m", "deflection_ratio", "max_tracking_error_m")


def _series(field: str, value, n: int) -> np.ndarray:
    """A finite 1-D array of ``n`` samples (one per time of ``t``)."""
    arr = validate.array(field, value, 1)
    if arr.size != n:
        raise InvalidInputError(field, f"must have one value per time sample ({n}), got {arr.size}")
    return arr


def outcome_metrics(t, y, yf: float, *, tau, tip_deflection, link_length: float, window_s: float,
                    settle_band_m: float, y_ref=None, tau_cmd=None,
                    torque_limit: float | None = None) -> tuple[dict, list[str]]:
    """The outcome of one run of the tip from rest to ``yf``.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], increasing; equally spaced when ``torque_limit`` is given.
    y : array_like, shape (N,)
        True tip position [m].
    yf : float
        Final value the metrics refer to [m].
    tau : array_like, shape (N,)
        Torque applied [N m].
    tip_deflection : array_like, shape (N,)
        Tip deflection [m].
    link_length : float
        Link length [m] (``deflection_ratio`` and its warning).
    settle_band_m : float
        Band of ``|y - yf|`` a settled run stays within [m], > 0.
    window_s : float
        The last window [s] (``t >= t[-1] - window_s``), > 0; the whole run when it is shorter.
    y_ref : array_like, shape (N,), optional
        The design's tip reference; ``max_tracking_error_m`` is None without it.
    tau_cmd : array_like, shape (N,), optional
        Command before saturation (default ``tau``).
    torque_limit : float, optional
        The actuator's limit; ``saturated_time_s`` counts the samples (but the last) whose command
        exceeds it, one sample period each (0 without a limit).

    Returns
    -------
    metrics : dict
        :data:`OUTCOME_METRICS`: ``final_offset_m`` (mean of ``y - yf`` over the last window),
        ``residual_vibration_m`` (max ``|y - mean|`` there: the oscillation with the offset removed),
        ``settle_time_s`` (the first sample after the last one with ``|y - yf| > settle_band_m``; 0 when
        there is none, None when the run ends outside the band), ``settle_band_m``, ``peak_torque``
        (max ``|tau|``), ``peak_command``, ``saturated_time_s``, ``max_deflection_m``,
        ``deflection_ratio`` (over the link length), ``max_tracking_error_m`` (max ``|y - y_ref|``).
    warnings : list of str
        A deflection beyond the small-deflection model's validity (:mod:`flexopt.validity`).
    """
    t = validate.array("metrics.t", t, 1)
    n = t.size
    y = _series("metrics.y", y, n)
    tau = _series("metrics.tau", tau, n)
    tip_deflection = _series("metrics.tip_deflection", tip_deflection, n)
    tau_cmd = tau if tau_cmd is None else _series("metrics.tau_cmd", tau_cmd, n)
    yf = validate.number("metrics.yf", yf)
    band = validate.number("metrics.settle_band_m", settle_band_m, positive=True)
    window_s = validate.number("metrics.window_s", window_s, positive=True)
    last = t >= t[-1] - window_s - 1e-12
    mean = float(np.mean(y[last]))
    outside = np.nonzero(np.abs(y - yf) > band)[0]
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == n - 1:
        settle = None
    else:
        settle = float(t[outside[-1] + 1])
    saturated = 0.0
    if torque_limit is not None:
        saturated = float(np.count_nonzero(np.abs(tau_cmd[:-1]) > torque_limit) * (t[1] - t[0]))
    fields, warnings = deflection_fields(float(np.max(np.abs(tip_deflection))), link_length)
    tracking = None
    if y_ref is not None:
        tracking = float(np.max(np.abs(y - _series("metrics.y_ref", y_ref, n))))
    return {
        "final_offset_m": mean - yf,
        "residual_vibration_m": float(np.max(np.abs(y[last] - mean))),
        "settle_time_s": settle,
        "settle_band_m": band,
        "peak_torque": float(np.max(np.abs(tau))),
        "peak_command": float(np.max(np.abs(tau_cmd))),
        "saturated_time_s": saturated,
        **fields,
        "max_tracking_error_m": tracking,
    }, warnings
