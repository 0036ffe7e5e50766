"""Zero-vibration input shapers (ZV, ZVD) of every flexible mode, convolved, on the rigid bang-bang.

For an undamped mode of frequency ``omega`` [rad/s] (half period ``P = pi/omega``):

* ZV:  impulses ``[1/2, 1/2]`` at ``[0, P]``;
* ZVD: impulses ``[1/4, 1/2, 1/4]`` at ``[0, P, 2 P]`` (zero derivative of the residual w.r.t. omega).

The multi-mode shaper is the convolution of the per-mode shapers; its impulses sum to 1, so the
shaped bang-bang keeps ``|tau| <= torque`` and the rigid motion. Move time = bang-bang time
``2 sqrt(|yf|/(g torque))`` + the shaper's length (ZV.ZV 1.678 s, ZVD.ZVD 1.756 s, tests/test_baselines.py).
"""

from __future__ import annotations

import math
import time

import numpy as np

from flexopt.baselines.result import BaselineResult
from flexopt.limits import rigid_time_bound
from flexopt.modal import modal_model
from flexopt.signals import PiecewiseConstantTorque
from flexopt.validate import number, string

__all__ = ["SHAPERS", "shaper_impulses", "shaped_bang_bang"]

#: name -> (amplitudes, multiples of the half period)
SHAPERS = {"zv": ((0.5, 0.5), (0, 1)), "zvd": ((0.25, 0.5, 0.25), (0, 1, 2))}


def shaper_impulses(omegas, kind: str = "zv") -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and amplitudes of the convolved shaper for the frequencies ``omegas`` [rad/s], shape (K,)."""
    amps, mult = SHAPERS[string("kind", kind, SHAPERS)]
    times, weights = np.zeros(1), np.ones(1)
    for w in np.atleast_1d(np.asarray(omegas, float)):
        P = math.pi / number("omegas", w, positive=True)
        times = (times[:, None] + np.array(mult)[None, :] * P).ravel()
        weights = (weights[:, None] * np.array(amps)[None, :]).ravel()
    order = np.argsort(times, kind="stable")
    t, a = times[order], weights[order]
    ut, inv = np.unique(np.round(t, 15), return_inverse=True)
    return ut, np.bincount(inv, weights=a)


def shaped_bang_bang(model, yf: float, torque: float, kind: str = "zv") -> BaselineResult:
    """Rigid bang-bang at the torque limit, shaped for every flexible mode of ``model``.

    Parameters
    ----------
    model : FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel
        Source of the rigid gain ``g`` and the mode frequencies.
    yf : float
        Target tip position [m].
    torque : float
        Torque limit [N m].
    kind : {"zv", "zvd"}
    """
    t0 = time.perf_counter()
    m = modal_model(model)
    tb = rigid_time_bound(m.rigid_gain, yf, torque)
    ti, ai = shaper_impulses(m.omega[1:], kind)
    sgn = math.copysign(1.0, yf)
    # bang-bang = sgn*torque*(H(t) - 2 H(t - tb/2) + H(t - tb)); shaped = sum_i a_i bang-bang(t - t_i)
    steps_t = np.concatenate([ti, ti + tb / 2, ti + tb])
    steps_a = np.concatenate([ai, -2 * ai, ai]) * sgn * torque
    order = np.argsort(steps_t)
    st, sa = steps_t[order], steps_a[order]
    edges, inv = np.unique(np.round(st, 14), return_inverse=True)
    jump = np.bincount(inv, weights=sa)
    values = np.cumsum(jump)[:-1]
    values[np.abs(values) < 1e-12 * torque] = 0.0
    sig = PiecewiseConstantTorque(edges, values)
    name = {"zv": "ZV", "zvd": "ZVD"}[kind]
    return BaselineResult(name=".".join([name] * (m.n_modes - 1)) + " shaper", tf=float(edges[-1]),
                          peak_torque=sig.peak, torque=sig, solve_time_s=time.perf_counter() - t0,
                          info={"bang_bang_s": tb, "shaper_s": float(ti[-1]), "omegas": m.omega[1:].tolist()})
