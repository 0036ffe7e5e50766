"""Residual vibration of a planned torque, nominal and under parameter mismatch (every design family).

Torque signals
--------------
Two forms are accepted everywhere (:func:`as_torque` converts other objects):

* :class:`PiecewiseConstantTorque` ``(edges, values)``: ``tau = values[j]`` on
  ``[edges[j], edges[j+1])`` and 0 outside; simulated exactly (closed-form zero-order hold).
  Direct designs and input shapers are of this form.
* :class:`SmoothTorque` ``(fun, t_stop, breakpoints)``: a vectorised callable ``fun(t) -> tau``
  [N m], taken as 0 after ``t_stop``; it is sampled at interval midpoints on a fine grid
  (default 20 us, breakpoints kept as edges) and then simulated exactly, an O(dt^2) error.
  Stable-inversion results (anything with ``torque_function()`` and ``tf``) and plain callables
  become this form.

Residual vibration
------------------
The torque is applied from rest to the *linear* model of an arm (or of any
:class:`~flexopt.direct.modal.ModalModel`); on the window ``[t_end, t_end + window]``:

* ``vibration`` = max |y_tip - y_rigid| (the elastic part about the rest position the rigid mode
  reaches; with an exact rigid model this is max |y_tip - yf|);
* ``max_error`` = max |y_tip - yf|;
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
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm
from flexopt.direct.modal import ModalModel, simulate_pc
from flexopt.errors import InvalidInputError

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

#: default mismatch cases: name -> ArmParameters.scaled(**factors)
MISMATCH_CASES: dict[str, dict] = {
    "nominal": {},
    "EI-5%": {"ei": 0.95},
    "EI+5%": {"ei": 1.05},
    "rhoA-5%": {"rho_a": 0.95},
    "rhoA+5%": {"rho_a": 1.05},
}


@dataclass(frozen=True)
class PiecewiseConstantTorque:
    """Zero-order-hold torque.

    Attributes
    ----------
    edges : ndarray, shape (N + 1,)
        Strictly increasing interval edges [s].
    values : ndarray, shape (N,)
        Torque on each interval [N m]; zero before ``edges[0]`` and from ``edges[-1]`` on.
    """

    edges: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        e = np.asarray(self.edges, float)
        v = np.asarray(self.values, float)
        if e.ndim != 1 or e.size < 2 or v.shape != (e.size - 1,):
            raise InvalidInputError("torque", f"need edges of shape (N+1,) and values of shape (N,), got {e.shape}, {v.shape}")
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(v))) or np.any(np.diff(e) <= 0):
            raise InvalidInputError("torque", "edges must be finite and strictly increasing, values finite")
        e.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "edges", e)
        object.__setattr__(self, "values", v)

    @property
    def t_stop(self) -> float:
        """Time from which the torque is zero [s]."""
        return float(self.edges[-1])

    def __call__(self, t) -> np.ndarray:
        """Torque at times ``t`` [s] (vectorised), shape like ``t``."""
        t = np.asarray(t, float)
        k = np.searchsorted(self.edges, t, side="right") - 1
        inside = (k >= 0) & (k < self.values.size)
        return np.where(inside, self.values[np.clip(k, 0, self.values.size - 1)], 0.0)

    @property
    def peak(self) -> float:
        """max |tau| [N m] (exact for a zero-order hold)."""
        return float(np.max(np.abs(self.values)))

    @property
    def energy(self) -> float:
        """int tau^2 dt [N^2 m^2 s] (exact)."""
        return float(np.sum(np.diff(self.edges) * self.values**2))

    def max_rate(self) -> float:
        """Largest jump divided by the shortest adjacent interval [N m/s], jumps from and to 0 included.

        For a zero-order hold this is how flexopt defines the torque rate (the jump per sample
        divided by the sample period).
        """
        jumps = np.abs(np.diff(np.concatenate([[0.0], self.values, [0.0]])))
        h = np.diff(self.edges)
        hl = np.concatenate([[h[0]], np.minimum(h[:-1], h[1:]), [h[-1]]])
        return float(np.max(jumps / hl))


@dataclass(frozen=True)
class SmoothTorque:
    """A torque given by a vectorised callable, zero after ``t_stop``.

    Attributes
    ----------
    fun : callable
        ``fun(t: ndarray) -> ndarray`` [N m], same shape.
    t_stop : float
        The torque is taken as 0 from this time on [s].
    breakpoints : tuple of float
        Times where ``fun`` jumps (kept as edges when sampling).
    """

    fun: Callable
    t_stop: float
    breakpoints: tuple = field(default=())

    def __post_init__(self):
        if not callable(self.fun):
            raise InvalidInputError("torque", "fun must be callable")
        if not (np.isfinite(self.t_stop) and self.t_stop > 0):
            raise InvalidInputError("torque.t_stop", f"must be finite and > 0, got {self.t_stop!r}")

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        out = np.zeros(t.shape)
        m = (t >= 0) & (t < self.t_stop)
        out[m] = np.asarray(self.fun(t[m]), float)
        return out

    def to_piecewise_constant(self, dt: float = 2e-5, rule: str = "midpoint") -> PiecewiseConstantTorque:
        """Samples on a grid of step <= ``dt`` [s] that contains every breakpoint.

        ``rule="midpoint"``: the value at each interval's midpoint. ``rule="average"``: the
        interval mean by 2-point Gauss-Legendre (error O(dt^4) instead of O(dt^2)), so that the
        zero-order hold carries the same impulse ``int tau dt`` as the smooth torque to
        round-off and the rigid mode does not drift after the move.
        """
        if rule not in ("midpoint", "average"):
            raise InvalidInputError("rule", f"must be 'midpoint' or 'average', got {rule!r}")
        knots = np.unique(np.concatenate([[0.0, self.t_stop],
                                          [b for b in self.breakpoints if 0.0 < b < self.t_stop]]))
        parts = [np.linspace(a, b, max(int(np.ceil((b - a) / dt)), 1) + 1)[:-1] for a, b in zip(knots[:-1], knots[1:])]
        edges = np.concatenate(parts + [[self.t_stop]])
        mid = 0.5 * (edges[:-1] + edges[1:])
        if rule == "midpoint":
            vals = np.asarray(self.fun(mid), float)
        else:
            off = 0.5 * np.diff(edges) / np.sqrt(3.0)
            vals = 0.5 * (np.asarray(self.fun(mid - off), float) + np.asarray(self.fun(mid + off), float))
        if not np.all(np.isfinite(vals)):
            raise InvalidInputError("torque", "the torque function returned non-finite values")
        return PiecewiseConstantTorque(edges, vals)


def as_torque(obj, t_stop: float | None = None):
    """Convert a design result or callable to :class:`PiecewiseConstantTorque` / :class:`SmoothTorque`.

    Accepts the two torque forms, objects with a ``torque_signal()`` method (direct designs,
    baselines), stable-inversion results (``torque_function()`` and ``tf``; the finite form's tails
    are followed for 2 s), and plain vectorised callables (``t_stop`` required).
    """
    if isinstance(obj, (PiecewiseConstantTorque, SmoothTorque)):
        return obj
    if hasattr(obj, "torque_signal"):
        return obj.torque_signal()
    if hasattr(obj, "torque_function") and hasattr(obj, "tf"):
        stop = float(obj.tf) + (2.0 if getattr(obj, "has_tails", False) else 0.0)
        return SmoothTorque(obj.torque_function(), stop, (float(obj.tf),))
    if callable(obj):
        if t_stop is None:
            raise InvalidInputError("torque", "a plain callable needs t_stop (the time from which tau = 0)")
        return SmoothTorque(obj, float(t_stop))
    raise InvalidInputError("torque", f"cannot use {type(obj).__name__} as a torque signal")


def modal_model(model) -> ModalModel:
    """A :class:`ModalModel` from an arm, its parameters, a TF plant or a modal model."""
    if isinstance(model, ModalModel):
        return model
    if isinstance(model, ArmParameters):
        return ModalModel.from_arm(FlexibleArm(model))
    if isinstance(model, FlexibleArm):
        return ModalModel.from_arm(model)
    if hasattr(model, "num") and hasattr(model, "den"):
        return ModalModel.from_plant(model)
    raise InvalidInputError("model", f"cannot build a modal model from {type(model).__name__}")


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
        Default: the IST arm.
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
    from flexopt.direct.modal import terminal_state

    z = terminal_state(m, sig.edges, sig.values)
    lam = m.lam
    w = z[3::2] - np.conj(lam) * z[2::2]
    bound = float(np.sum(np.abs(w) * m.mode_amplitude_weights()))
    return Residual(vibration=float(np.max(np.abs(ye))), max_error=float(np.max(np.abs(y - yf))),
                    offset=float(yr[-1] - yf), bound=bound)


def residual_vibration(torque, t_end: float, arm=None, yf: float = 0.0, window: float = 2.0,
                       reference: str = "rest") -> float:
    """Residual vibration [m]: max |y_tip - y_rest| (``reference="rest"``) or max |y_tip - yf| (``"target"``)."""
    r = residual(torque, t_end, arm, yf, window)
    if reference == "rest":
        return r.vibration
    if reference == "target":
        return r.max_error
    raise InvalidInputError("reference", f"must be 'rest' or 'target', got {reference!r}")


def mismatch_residuals(torque, t_end: float, yf: float, base: ArmParameters = IST_ARM, cases: dict | None = None,
                       window: float = 2.0, detail: bool = False) -> dict:
    """Residual vibration under parameter mismatch.

    Parameters
    ----------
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
        params = base.scaled(**factors) if factors else base
        r = residual(sig, t_end, params, yf, window)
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
    from flexopt.direct.modal import terminal_state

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
