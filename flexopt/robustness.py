"""Residual vibration of a planned torque, nominal and under parameter mismatch (every design family).

Torque signals are those of :mod:`flexopt.signals` (re-exported here); models are built by
:func:`flexopt.modal.modal_model` (re-exported here as ``modal_model``).

Residual vibration
------------------
The torque is applied from rest to the *linear* model of an arm (or of any
:class:`~flexopt.modal.ModalModel`); on the window ``[t_end, t_end + window]``:

* ``vibration`` = ``max |y_tip - y_rigid|`` (the elastic part about the rest position the rigid mode
  reaches; with an exact rigid model this is ``max |y_tip - yf|``);
* ``max_error`` = ``max |y_tip - yf|``;
* ``offset`` = y_rigid(t_end + window) - yf (a gain mismatch, e.g. rho*A, moves the rest
  position; no feedforward can remove that, so it is reported apart from the vibration).

The window is sampled with >= 100 points per period of the fastest mode (relative error of a
sampled maximum <= 5e-4), and ``bound`` is the sum of the elastic mode amplitudes at
``t_stop`` (an upper bound for all later times when the torque is zero).

Note: a design on the *printed* eq. (17) plant, applied to the fitted arm, leaves a floor of a
few um because (17)'s coefficients are rounded to 4 digits; for robustness studies design on
``TransferFunctionPlant.from_arm(FlexibleArm())`` or the arm itself so that "nominal" is exact.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.modal import ModalModel, modal_model, simulate_pc, terminal_state
from flexopt.signals import PiecewiseConstantTorque, SmoothTorque, as_torque

__all__ = [
    "PiecewiseConstantTorque",
    "SmoothTorque",
    "as_torque",
    "Residual",
    "residual",
    "residual_vibration",
    "mismatch_residuals",
    "MISMATCH_CASES",
    "modal_model",
    "torque_end",
    "motion_time",
    "TORQUE_END_REL",
    "MOTION_TOL_M",
]

#: ``torque_end``: the torque counts as ended once ``|tau|`` stays below this fraction of its peak
TORQUE_END_REL = 1e-6
#: ``motion_time``: the move counts as done once the tip stays within this distance of ``yf`` [m]
MOTION_TOL_M = 1e-6

#: default mismatch cases: name -> ``ArmParameters.scaled(**factors)``
MISMATCH_CASES: dict[str, dict] = {
    "nominal": {},
    "EI-5%": {"ei": 0.95},
    "EI+5%": {"ei": 1.05},
    "rhoA-5%": {"rho_a": 0.95},
    "rhoA+5%": {"rho_a": 1.05},
}


@dataclass(frozen=True)
class Residual:
    """Residual motion after a move (metres of tip; see the module docstring)."""

    vibration: float
    max_error: float
    offset: float
    bound: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _window_grid(model: ModalModel, t_end: float, window: float) -> np.ndarray:
    wmax = float(np.max(model.omega)) if model.n_modes > 1 else 1.0
    n = max(2001, int(np.ceil(window * wmax / (2 * np.pi) * 100)) + 1)
    return np.linspace(t_end, t_end + window, n)


def residual(torque, t_end: float, model=None, yf: float = 0.0, window: float = 2.0, dt: float = 2e-5) -> Residual:
    """Residual motion on ``[t_end, t_end + window]`` of a torque applied from rest (linear model).

    Parameters
    ----------
    torque : PiecewiseConstantTorque, SmoothTorque or convertible (see :func:`as_torque`)
    t_end : float
        End of the move [s] (the design's ``tf``).
    model : FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel
        Default: the IST arm (a SISO python-control system is taken as its TransferFunctionPlant).
    yf : float
        Target tip position [m].
    window : float
        Length of the observation window [s], > 0.
    dt : float
        Sampling step for smooth torques [s].
    """
    if not (np.isfinite(window) and window > 0):
        raise InvalidInputError("window", f"must be > 0, got {window!r}")
    m = modal_model(IST_ARM if model is None else model)
    sig = as_torque(torque, t_stop=t_end)
    if isinstance(sig, SmoothTorque):
        sig = sig.to_piecewise_constant(dt)
    cp, cv = m.outputs["tip"]
    rigid = np.zeros_like(cp)
    rigid[0] = 1.0
    aug = dataclasses.replace(m, outputs={**m.outputs, "_rigid": (cp * rigid, cv * rigid),
                                          "_elastic": (cp * (1 - rigid), cv * (1 - rigid))})
    t = _window_grid(m, t_end, window)
    ys = simulate_pc(aug, sig.edges, sig.values, t, names=("tip", "_rigid", "_elastic"))
    y, yr, ye = ys["tip"], ys["_rigid"], ys["_elastic"]
    # amplitude bound at the stop time: sum over modes of |w_i| * weight_i
    z = terminal_state(m, sig.edges, sig.values)
    lam = m.lam
    w = z[3::2] - np.conj(lam) * z[2::2]
    bound = float(np.sum(np.abs(w) * m.mode_amplitude_weights()))
    return Residual(vibration=float(np.max(np.abs(ye))), max_error=float(np.max(np.abs(y - yf))),
                    offset=float(yr[-1] - yf), bound=bound)


def residual_vibration(torque, t_end: float, arm=None, yf: float = 0.0, window: float = 2.0,
                       reference: str = "rest") -> float:
    """Residual vibration [m]: ``max |y_tip - y_rest|`` (``reference="rest"``) or
    ``max |y_tip - yf|`` (``"target"``)."""
    r = residual(torque, t_end, arm, yf, window)
    if reference == "rest":
        return r.vibration
    if reference == "target":
        return r.max_error
    raise InvalidInputError("reference", f"must be 'rest' or 'target', got {reference!r}")


def mismatch_residuals(torque, t_end: float, yf: float, base: ArmParameters | FlexibleArm = IST_ARM,
                       cases: dict | None = None, window: float = 2.0, detail: bool = False) -> dict:
    """Residual vibration under parameter mismatch.

    Parameters
    ----------
    base : ArmParameters or FlexibleArm
        The nominal arm. ArmParameters give one-element arms; a FlexibleArm's off-nominal arms keep
        its elements, modes and damping.
    cases : dict name -> dict of factors for :meth:`ArmParameters.scaled`
        Default :data:`MISMATCH_CASES` (nominal, EI +-5%, rho*A +-5%).
    detail : bool
        Return :class:`Residual` objects instead of the vibration [m].

    Returns
    -------
    dict name -> float (or Residual)
    """
    cases = MISMATCH_CASES if cases is None else cases
    sig = as_torque(torque, t_stop=t_end)
    if isinstance(sig, SmoothTorque):
        sig = sig.to_piecewise_constant()
    out = {}
    for name, factors in cases.items():
        if isinstance(base, FlexibleArm):
            model = FlexibleArm(base.params.scaled(**factors), elements=base.elements, modes=base.modes,
                                damping_ratio=base.damping_ratio) if factors else base
        else:
            model = base.scaled(**factors) if factors else base
        r = residual(sig, t_end, model, yf, window)
        out[name] = r if detail else r.vibration
    return out


def torque_end(torque, rel: float = TORQUE_END_REL, dt: float = 2e-5) -> float:
    """Time [s] after which ``|tau| < rel * max |tau|`` for good (the torque has ended).

    Parameters
    ----------
    torque : PiecewiseConstantTorque, SmoothTorque or convertible (see :func:`as_torque`)
        A stable-inversion result of the finite form keeps its tails (they act after ``tf``).
    rel : float
        Threshold relative to the peak, in ``(0, 1)`` (default :data:`TORQUE_END_REL`).
    dt : float
        Sampling step for smooth torques [s]; the last crossing is then refined by bisection on
        the torque function to ``1e-12 * t_stop`` (assuming one crossing per step: the step is
        far below the period of any mode here).

    Returns
    -------
    float
        Exact for a zero-order hold (the end of the last interval whose value reaches the
        threshold); ``t_stop`` when a smooth torque is still above the threshold there (it is
        cut to 0); 0 for a torque that is identically 0.
    """
    if not (np.isfinite(rel) and 0 < rel < 1):
        raise InvalidInputError("rel", f"must be in (0, 1), got {rel!r}")
    sig = as_torque(torque)
    if isinstance(sig, PiecewiseConstantTorque):
        a = np.abs(sig.values)
        above = np.flatnonzero(a >= rel * a.max()) if a.max() > 0 else np.zeros(0, int)
        return float(sig.edges[above[-1] + 1]) if above.size else 0.0
    n = max(int(np.ceil(sig.t_stop / dt)), 1) + 1
    t = np.linspace(0.0, np.nextafter(sig.t_stop, 0.0), n)
    a = np.abs(sig(t))
    if not np.all(np.isfinite(a)):
        raise InvalidInputError("torque", "the torque function returned non-finite values")
    if a.max() == 0:
        return 0.0
    thr = rel * a.max()
    above = np.flatnonzero(a >= thr)
    k = int(above[-1])
    if k == n - 1:
        return float(sig.t_stop)
    lo, hi = float(t[k]), float(t[k + 1])
    while hi - lo > 1e-12 * sig.t_stop:
        mid = 0.5 * (lo + hi)
        if abs(float(sig(np.array([mid]))[0])) >= thr:
            lo = mid
        else:
            hi = mid
    return hi


def motion_time(torque, model=None, yf: float = 0.0, tol: float = MOTION_TOL_M, window: float = 2.0,
                dt: float = 2e-5) -> float:
    """Time [s] after which the tip stays within ``tol`` of ``yf`` (linear model, torque from rest).

    The tip is computed exactly (zero-order hold; smooth torques replaced by their interval means
    on a grid of step ``dt``, which keeps the impulse and so the rigid mode's final velocity) on ``[0, t_stop + window]`` at >= 100 points per period of the fastest
    mode (a sampled excursion is then within 5e-4 of the true one), and the last sample outside
    the band is refined by bisection. Beyond ``t_stop + window`` the torque is zero and the tip
    is bounded by the rigid offset, the rigid drift over one more window and the sum of the
    elastic amplitudes (the supremum of an undamped vibration over all later times); when that
    bound exceeds ``tol`` the tip never settles and the result is ``inf``.

    Parameters
    ----------
    torque : PiecewiseConstantTorque, SmoothTorque or convertible (see :func:`as_torque`)
    model : FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel
        The model the tip is simulated on (a design's own model); default the IST arm.
    yf : float
        Target tip position [m].
    tol : float
        Band half-width [m] (default :data:`MOTION_TOL_M`, 1 µm).
    window : float
        Simulated time after the torque stops [s].
    dt : float
        Sampling step for smooth torques [s].

    Returns
    -------
    float
        The time, or ``inf`` when the tip does not stay within ``tol`` (residual vibration or
        offset above ``tol``).
    """
    if not (np.isfinite(tol) and tol > 0):
        raise InvalidInputError("tol", f"must be > 0, got {tol!r}")
    if not (np.isfinite(window) and window > 0):
        raise InvalidInputError("window", f"must be > 0, got {window!r}")
    m = modal_model(IST_ARM if model is None else model)
    sig = as_torque(torque)
    if isinstance(sig, SmoothTorque):
        sig = sig.to_piecewise_constant(dt, rule="average")
    t_stop = sig.t_stop
    horizon = t_stop + window
    # state at the end of the simulated horizon: rigid offset and drift, elastic amplitudes
    ext_e = np.concatenate([sig.edges, [horizon]])
    ext_v = np.concatenate([sig.values, [0.0]])
    z = terminal_state(m, ext_e, ext_v)
    cp, cv = m.outputs["tip"]
    rigid_end = cp[0] * z[0] + cv[0] * z[1]
    w = z[3::2] - np.conj(m.lam) * z[2::2]
    beyond = abs(rigid_end - yf) + abs(cp[0] * z[1]) * window + float(np.sum(np.abs(w) * m.mode_amplitude_weights()))
    if beyond > tol:
        return float("inf")
    wmax = float(np.max(m.omega)) if m.n_modes > 1 else 1.0
    n = max(2001, int(np.ceil(horizon * wmax / (2 * np.pi) * 100)) + 1)
    t = np.linspace(0.0, horizon, n)
    y = simulate_pc(m, sig.edges, sig.values, t)["tip"]
    out = np.flatnonzero(np.abs(y - yf) > tol)
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == n - 1:
        return float("inf")
    lo, hi = float(t[k]), float(t[k + 1])
    while hi - lo > 1e-12 * horizon:
        mid = 0.5 * (lo + hi)
        if abs(float(simulate_pc(m, sig.edges, sig.values, np.array([mid]))["tip"][0]) - yf) > tol:
            lo = mid
        else:
            hi = mid
    return hi
