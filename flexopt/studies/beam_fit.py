"""Can a uniform Euler-Bernoulli beam on the IST hub have the printed transfer function eq. (17)?

The paper's torque-to-tip transfer function (eq. (17), as printed)::

    y/tau = (92.5 s^4 - 4.924e6 s^2 + 1.163e10) / (s^2 (s^4 + 56780 s^2 + 1.307e8))

has two elastic poles ``+-j omega_1``, ``+-j omega_2``, two real zero pairs ``+-z_1``, ``+-z_2``
(one of each pair in the right half plane) and the rigid gain ``g = 1.163e10 / 1.307e8`` (the
tip acceleration per unit torque of the rigid mode). This study fits the flexural rigidity ``EI``,
the mass per length ``rho*A``, the hub inertia ``I_H`` and a tip mass ``m_tip`` of the
``elements``-element beam model (:class:`flexopt.arm.FlexibleArm`, hub radius and link length of the
IST preset kept) to those five numbers, by multi-start least squares, twice:

* ``"all"``: all five targets ``omega_1, omega_2, z_1, z_2, g``;
* ``"poles"``: the poles and the rigid gain only (three targets for four parameters: when the
  fit is exact it is one member of a one-parameter family of exact fits, and the study reports
  where the zeros fall over the members its starts reach).

Residuals are the log ratios ``log(model / target)`` of the fitted targets (a relative error,
symmetric in over- and undershoot); every table also shows ``model / target - 1``.

Parameters of the fit (:data:`PARAMETERS`): ``log EI`` and ``log rho*A`` (bounded to three decades
either side of the preset), and ``I_H / I_ref`` and ``m_tip / m_ref`` (``I_ref`` the preset's hub
inertia, ``m_ref`` = 1 g) as plain scaled values with lower bounds ``1e-9`` (a hub inertia must be
positive) and 0, upper bounds 1e3. The two masses are not fitted in logs on purpose: the
all-targets optimum lies on ``I_H = m_tip = 0``, which a log parameter can only approach (its
gradient vanishes with the mass), ending short with no bound active; as plain values the bound is
reached and reported (``active`` of each start).

Starts (:func:`draw_starts`): start 0 is the IST preset (no tip mass); the others draw the factors
on ``EI``, ``rho*A``, ``I_H`` and ``m_tip / m_ref`` independently and log-uniformly on
``[0.3, 3]`` from ``numpy.random.default_rng(seed)`` (one ``(n - 1, 4)`` draw, so the first
starts of a larger study are those of a smaller one). Both fits use the same starts.

Solver: :func:`scipy.optimize.least_squares` with :data:`SOLVER_OPTIONS`: ``method="dogbox"``
(it holds a variable on its bound once the bound is active, so the all-targets fits end exactly
on the lower bounds ``I_H = 1e-9 I_ref``, ``m_tip = 0``; ``"trf"`` reaches the same cost strictly
inside them, with some 30% more evaluations) and a forward-difference Jacobian of this module
with absolute steps ``DIFF_STEP * max(1, |x_i|)`` (``DIFF_STEP = 1e-6``): the computed
frequencies carry round-off of about ``eps (omega_max / omega)^2`` ~ 1e-10 relative
(``omega_max`` ~ 1e5 rad/s, the elements' highest mode), so scipy's default step ``sqrt(eps)``
gives Jacobian errors of several percent, and its ``diff_step``, relative to ``|x_i|``, a step of
1e-15 at ``I_H / I_ref = 1e-9``: pure round-off, which stalls the solver on the bound.
``ftol`` and ``gtol`` are switched off so every start stops on the step size (``xtol``, status 3)
or the evaluation budget (status 0): for an exact fit the residual then is at most of the order
``|J| xtol (xtol + |x|)`` (the last Gauss-Newton step's size times the Jacobian), a bound the tests
recompute.

Example
-------
>>> from flexopt.studies.beam_fit import beam_fit          # doctest: +SKIP
>>> res = beam_fit(n_starts=6)                              # doctest: +SKIP
>>> res.fits["all"].best.rel_errors                         # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flexopt import validate
from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm
from flexopt.arm.params import EQ17_DENOMINATOR, EQ17_NUMERATOR, EQ17_TEXT
from flexopt.errors import InvalidInputError, SolverError
from flexopt.plotting import figure, save
from flexopt.studies.tables import markdown_table

__all__ = [
    "TARGET_NAMES",
    "FITS",
    "PARAMETERS",
    "SOLVER_OPTIONS",
    "OUTPUTS",
    "Targets",
    "StartResult",
    "FitResult",
    "BeamFit",
    "eq17_targets",
    "model_targets",
    "draw_starts",
    "beam_fit",
    "write_beam_fit",
    "plot_beam_fit",
    "run_study",
]

#: the fitted quantities, in residual order: elastic poles [rad/s], zero magnitudes [rad/s], rigid gain
TARGET_NAMES = ("pole1", "pole2", "zero1", "zero2", "rigid_gain")
UNITS = {"pole1": "rad/s", "pole2": "rad/s", "zero1": "rad/s", "zero2": "rad/s", "rigid_gain": "m/(N m s^2)"}
#: the two fits: name -> the targets it uses
FITS = {"all": TARGET_NAMES, "poles": ("pole1", "pole2", "rigid_gain")}
FIT_LABELS = {"all": "all five targets (two poles, two zero pairs, rigid gain)",
              "poles": "poles and rigid gain only"}
#: the fitted parameters (fields of ArmParameters), in the order of the solver's vector
PARAMETERS = ("ei", "rho_a", "hub_inertia", "tip_mass")
#: reference scales of the plain (not logarithmic) parameters [kg m^2], [kg]
HUB_INERTIA_REF = IST_ARM.hub_inertia
TIP_MASS_REF = 1e-3
#: solver options (see the module docstring: only the step-size test stops a start)
SOLVER_OPTIONS = {"method": "dogbox", "xtol": 1e-8, "ftol": None, "gtol": None, "max_nfev": 400}
#: forward-difference step of the Jacobian, absolute: DIFF_STEP * max(1, |x_i|), backwards at an upper bound
DIFF_STEP = 1e-6
#: start factors are log-uniform on this interval
START_RANGE = (0.3, 3.0)
#: spread over the starts: how many end within these fractions of the best cost (a cost below
#: NEAR_ABS, every log ratio below ~1.4e-6, counts as reaching an exact best)
NEAR_LEVELS = (0.001, 0.01, 0.1)
NEAR_ABS = 1e-12
#: exact-fit threshold on the largest log ratio of the fitted targets
EXACT = 1e-6
#: files written by :func:`write_beam_fit`
OUTPUTS = ("beam_fit.md", "beam_fit.json", "beam_fit.png")

_DECADES = 3.0  # log-parameter bounds: the preset's EI and rho*A times 10^(+-3)
_LOWER = np.array([math.log(IST_ARM.ei) - _DECADES * math.log(10), math.log(IST_ARM.rho_a) - _DECADES * math.log(10),
                   1e-9, 0.0])
_UPPER = np.array([math.log(IST_ARM.ei) + _DECADES * math.log(10), math.log(IST_ARM.rho_a) + _DECADES * math.log(10),
                   1e3, 1e3])
_BOUND_NAMES = ("lower", "", "upper")  # active_mask -1, 0, +1


# ------------------------------------------------------------------------------------- targets
@dataclass(frozen=True, eq=False)
class Targets:
    """Poles, zeros and rigid gain of eq. (17) as printed.

    Attributes
    ----------
    values : ndarray, shape (5,)
        ``omega_1, omega_2`` [rad/s] (the elastic poles ``+-j omega_i``), ``z_1, z_2`` [rad/s] (the
        zero pairs ``+-z_i``) and the rigid gain ``g = N(0) / (D(s)/s^2)(0)`` [m/(N m s^2)], in
        the order of :data:`TARGET_NAMES`.
    numerator, denominator : tuple of float
        The printed coefficients they come from (:data:`~flexopt.arm.params.EQ17_NUMERATOR`,
        :data:`~flexopt.arm.params.EQ17_DENOMINATOR`).
    """

    values: np.ndarray
    numerator: tuple = EQ17_NUMERATOR
    denominator: tuple = EQ17_DENOMINATOR

    def as_dict(self) -> dict:
        return dict(zip(TARGET_NAMES, map(float, self.values)))


def eq17_targets() -> Targets:
    """The five targets from the printed coefficients of eq. (17) (roots in ``lambda = s^2``)."""
    num = np.array(EQ17_NUMERATOR)[::2]  # even polynomials: coefficients of lambda^2, lambda, 1
    den = np.array(EQ17_DENOMINATOR)[:-2][::2]
    poles = np.sqrt(np.sort(-np.roots(den).real))  # D = lambda^2 + a lambda + b, both roots negative
    zeros = np.sqrt(np.sort(np.roots(num).real))  # N's roots in lambda: both positive (real zero pairs)
    gain = num[-1] / den[-1]
    return Targets(values=np.concatenate([poles, zeros, [gain]]))


def model_targets(params: ArmParameters, elements: int = 16) -> np.ndarray:
    """The five quantities of :data:`TARGET_NAMES` for a beam model.

    Parameters
    ----------
    params : ArmParameters
    elements : int
        Beam elements of :class:`~flexopt.arm.FlexibleArm`.

    Returns
    -------
    ndarray, shape (5,)
        The first two elastic natural frequencies, the two smallest positive real torque -> tip
        zeros (the right-half-plane members of the two lowest real zero pairs) and the rigid gain.

    Raises
    ------
    SolverError
        If the model has fewer than two real zero pairs (the quantity fitted does not exist).
    """
    arm = FlexibleArm(params, elements=elements)
    w = arm.natural_frequencies()[:2]
    z = arm.zeros("tip")
    real_pos = np.sort(z.real[(z.real > 0) & (np.abs(z.imag) <= 1e-9 * np.abs(z))])
    if w.size < 2 or real_pos.size < 2:
        raise SolverError(f"the {elements}-element model with {params} has {w.size} elastic modes and "
                          f"{real_pos.size} real zero pairs; the fit needs two of each")
    return np.concatenate([w, real_pos[:2], [arm.rigid_gain]])


# ------------------------------------------------------------------------------------- parameters
def _to_params(x: np.ndarray) -> ArmParameters:
    return IST_ARM.replace(ei=math.exp(x[0]), rho_a=math.exp(x[1]), hub_inertia=float(x[2]) * HUB_INERTIA_REF,
                           tip_mass=float(x[3]) * TIP_MASS_REF, name="beam fit")


def _to_vector(p: ArmParameters) -> np.ndarray:
    return np.array([math.log(p.ei), math.log(p.rho_a), p.hub_inertia / HUB_INERTIA_REF, p.tip_mass / TIP_MASS_REF])


def draw_starts(n_starts: int, seed=0) -> tuple[ArmParameters, ...]:
    """The multi-start set: the IST preset, then ``n_starts - 1`` seeded draws (module docstring).

    Parameters
    ----------
    n_starts : int
        Number of starts, >= 1.
    seed : int or None
        Seed of :func:`numpy.random.default_rng`.
    """
    n_starts = validate.integer("n_starts", n_starts, minimum=1)
    rng = np.random.default_rng(seed)
    f = np.exp(rng.uniform(math.log(START_RANGE[0]), math.log(START_RANGE[1]), size=(n_starts - 1, 4)))
    starts = [IST_ARM]
    for a, b, c, d in f:
        starts.append(IST_ARM.replace(ei=IST_ARM.ei * a, rho_a=IST_ARM.rho_a * b, hub_inertia=IST_ARM.hub_inertia * c,
                                      tip_mass=TIP_MASS_REF * d, name="start"))
    return tuple(starts)


# ------------------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class StartResult:
    """One least-squares run from one start.

    Attributes
    ----------
    index : int
        Position in the start set (0: the IST preset).
    start, params : ArmParameters
        Where it started and where the solver stopped.
    model : ndarray, shape (5,)
        :func:`model_targets` of ``params`` (all five, also those the fit did not use).
    log_ratios, rel_errors : ndarray, shape (5,)
        ``log(model / target)`` and ``model / target - 1``, order of :data:`TARGET_NAMES`.
    cost : float
        ``0.5 * sum(log_ratio**2)`` over the fitted targets (scipy's ``cost``).
    status : int
        scipy's termination status: 3 (step below ``xtol``) or 0 (evaluation budget); ftol and
        gtol are off (:data:`SOLVER_OPTIONS`).
    nfev : int
        Model evaluations, the finite-difference Jacobian's included.
    x : ndarray, shape (4,)
        The solver's final vector (``log EI``, ``log rho*A``, ``I_H / I_ref``, ``m_tip / m_ref``).
    active : dict
        Parameter name -> ``"lower"`` or ``"upper"`` for each bound active at the end.
    """

    index: int
    start: ArmParameters
    params: ArmParameters
    model: np.ndarray
    log_ratios: np.ndarray
    rel_errors: np.ndarray
    cost: float
    status: int
    nfev: int
    active: dict
    x: np.ndarray

    def as_dict(self) -> dict:
        return {"index": self.index, "start": _param_dict(self.start), "params": _param_dict(self.params),
                "model": dict(zip(TARGET_NAMES, map(float, self.model))),
                "log_ratios": dict(zip(TARGET_NAMES, map(float, self.log_ratios))),
                "rel_errors": dict(zip(TARGET_NAMES, map(float, self.rel_errors))),
                "cost": self.cost, "status": self.status, "nfev": self.nfev, "active_bounds": dict(self.active)}


@dataclass(frozen=True, eq=False)
class FitResult:
    """One fit (a target set) over every start.

    Attributes
    ----------
    name : str
        Key of :data:`FITS`.
    targets : tuple of str
        The fitted targets.
    starts : tuple of StartResult
        One per start, in start order.
    """

    name: str
    targets: tuple
    starts: tuple

    @property
    def best(self) -> StartResult:
        """The start with the lowest cost (the first of equal ones)."""
        return min(self.starts, key=lambda s: s.cost)

    def n_within(self, rel: float) -> int:
        """Starts whose cost is at most ``(1 + rel)`` times the best, or below :data:`NEAR_ABS`."""
        c = self.best.cost
        return sum(s.cost <= c * (1.0 + rel) or s.cost <= NEAR_ABS for s in self.starts)

    @property
    def n_near_best(self) -> int:
        """:meth:`n_within` 1%."""
        return self.n_within(0.01)

    def near_best(self, rel: float = 0.01) -> tuple:
        """The starts counted by :meth:`n_within`."""
        c = self.best.cost
        return tuple(s for s in self.starts if s.cost <= c * (1.0 + rel) or s.cost <= NEAR_ABS)

    def exact(self) -> tuple:
        """The starts that fit every used target to a log ratio below :data:`EXACT`."""
        idx = [TARGET_NAMES.index(t) for t in self.targets]
        return tuple(s for s in self.starts if np.max(np.abs(s.log_ratios[idx])) <= EXACT)

    def as_dict(self) -> dict:
        best = self.best
        exact = self.exact()
        out = {"label": FIT_LABELS.get(self.name, self.name), "targets": list(self.targets),
               "best_index": best.index, "best_cost": best.cost, "best_params": _param_dict(best.params),
               "best_active_bounds": dict(best.active),
               "best": {t: {"target": None, "model": float(best.model[i]), "rel_error": float(best.rel_errors[i]),
                            "log_ratio": float(best.log_ratios[i]), "fitted": t in self.targets}
                        for i, t in enumerate(TARGET_NAMES)},
               "n_starts": len(self.starts),
               "n_within_of_best_cost": {f"{100 * r:g}%": self.n_within(r) for r in NEAR_LEVELS},
               "near_best_rule": f"cost <= best * (1 + level) or cost <= {NEAR_ABS:g}",
               "n_exact": len(exact), "exact_rule": f"every fitted abs(log ratio) <= {EXACT:g}",
               "starts": [s.as_dict() for s in self.starts]}
        if exact:
            m = np.array([s.model for s in exact])
            out["exact_range"] = {t: [float(m[:, i].min()), float(m[:, i].max())] for i, t in enumerate(TARGET_NAMES)}
            tip = [s.params.tip_mass for s in exact]
            out["exact_range"]["tip_mass"] = [min(tip), max(tip)]
        return out


@dataclass(frozen=True, eq=False)
class BeamFit:
    """The fit experiment: eq. (17)'s targets, both fits, the settings.

    Attributes
    ----------
    targets : Targets
    fits : dict
        :data:`FITS` key -> :class:`FitResult`.
    elements : int
        Beam elements of the fitted model.
    seed : object
        Seed of the starts.
    n_starts : int
    wall_time_s : float
        Wall time of all fits (kept out of the markdown table).
    """

    targets: Targets
    fits: dict
    elements: int
    seed: object
    n_starts: int
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        fits = {}
        for name, fit in self.fits.items():
            d = fit.as_dict()
            for i, t in enumerate(TARGET_NAMES):
                d["best"][t]["target"] = float(self.targets.values[i])
            fits[name] = d
        return {"transfer_function": {"numerator": list(self.targets.numerator),
                                      "denominator": list(self.targets.denominator),
                                      "text": EQ17_TEXT},
                "targets": self.targets.as_dict(), "units": dict(UNITS), "elements": self.elements,
                "fixed": {"hub_radius": IST_ARM.hub_radius, "link_length": IST_ARM.link_length},
                "parameters": list(PARAMETERS),
                "parameterisation": {"ei": "log", "rho_a": "log", "hub_inertia": f"plain, / {HUB_INERTIA_REF:g}",
                                     "tip_mass": f"plain, / {TIP_MASS_REF:g}"},
                "bounds": {p: [_bound_value(p, _LOWER[i]), _bound_value(p, _UPPER[i])]
                           for i, p in enumerate(PARAMETERS)},
                "starts": {"n": self.n_starts, "seed": self.seed, "rule": "start 0 = IST preset (tip mass 0); "
                           f"others: factors log-uniform on [{START_RANGE[0]}, {START_RANGE[1]}] on EI, rho_a, "
                           f"hub_inertia and on tip_mass / {TIP_MASS_REF:g} kg"},
                "solver": {"function": "scipy.optimize.least_squares", **SOLVER_OPTIONS,
                           "jac": f"forward differences, step {DIFF_STEP:g} * max(1, abs(x_i))",
                           "residuals": "log(model / target) of the fitted targets"},
                "fits": fits, "conclusion": conclusion(self), "wall_time_s": self.wall_time_s}


def _bound_value(name: str, v: float) -> float:
    if name in ("ei", "rho_a"):
        return math.exp(v)
    return float(v) * (HUB_INERTIA_REF if name == "hub_inertia" else TIP_MASS_REF)


def _param_dict(p: ArmParameters) -> dict:
    return {k: getattr(p, k) for k in PARAMETERS}


# ------------------------------------------------------------------------------------- the fit
def _fit_one(index: int, start: ArmParameters, used: tuple, targets: Targets, elements: int) -> StartResult:
    from scipy.optimize import least_squares

    idx = [TARGET_NAMES.index(t) for t in used]
    goal = np.log(targets.values[idx])

    count = [0]
    last = [None, None]  # the residual at the last point evaluated (the Jacobian follows it)

    def residual(x):
        if last[0] is not None and np.array_equal(x, last[0]):
            return last[1].copy()
        count[0] += 1
        r = np.log(model_targets(_to_params(x), elements)[idx]) - goal
        last[0], last[1] = np.array(x, dtype=float), r
        return r.copy()

    def jacobian(x):
        r0 = residual(x)
        J = np.empty((r0.size, x.size))
        for i in range(x.size):
            h = DIFF_STEP * max(1.0, abs(x[i]))
            if x[i] + h > _UPPER[i]:
                h = -h
            xh = np.array(x, dtype=float)
            xh[i] += h
            count[0] += 1
            J[:, i] = (np.log(model_targets(_to_params(xh), elements)[idx]) - goal - r0) / h
        return J

    x0 = np.clip(_to_vector(start), _LOWER, _UPPER)
    res = least_squares(residual, x0, jac=jacobian, bounds=(_LOWER, _UPPER), **SOLVER_OPTIONS)
    if res.status < 0:  # pragma: no cover - only for improper input, which the bounds exclude
        raise SolverError(f"least_squares failed from start {index}: {res.message}")
    params = _to_params(res.x)
    model = model_targets(params, elements)
    # at a bound: flagged by the solver, or closer to it than the solver's step resolution
    tol = SOLVER_OPTIONS["xtol"] * (SOLVER_OPTIONS["xtol"] + np.linalg.norm(res.x))
    mask = np.where((res.x - _LOWER <= tol) | (res.active_mask < 0), -1, np.where(
        (_UPPER - res.x <= tol) | (res.active_mask > 0), 1, 0))
    active = {PARAMETERS[i]: _BOUND_NAMES[m + 1] for i, m in enumerate(mask) if m != 0}
    return StartResult(index=index, start=start, params=params, model=model,
                       log_ratios=np.log(model / targets.values), rel_errors=model / targets.values - 1.0,
                       cost=float(res.cost), status=int(res.status), nfev=count[0], active=active, x=res.x.copy())


def beam_fit(n_starts: int = 20, seed=0, *, elements: int = 16, fits=None, progress: bool | None = None) -> BeamFit:
    """Fit the beam model to eq. (17) from every start, for each fit of :data:`FITS`.

    Parameters
    ----------
    n_starts : int
        Starts per fit (:func:`draw_starts`; the same starts for every fit).
    seed : int or None
        Seed of the starts.
    elements : int
        Beam elements of :class:`~flexopt.arm.FlexibleArm` (default 16).
    fits : sequence of str, optional
        Keys of :data:`FITS` to run (default all).
    progress : bool or None
        tqdm progress bar over the starts (None: only on a terminal).

    Returns
    -------
    BeamFit
    """
    from tqdm import tqdm

    elements = validate.integer("elements", elements, minimum=1)
    names = tuple(FITS) if fits is None else tuple(fits)
    for n in names:
        if n not in FITS:
            raise InvalidInputError("fits", f"unknown fit {n!r}; allowed: {', '.join(FITS)}")
    starts = draw_starts(n_starts, seed)
    targets = eq17_targets()
    t0 = time.perf_counter()
    out = {}
    for name in names:
        runs = [_fit_one(i, s, FITS[name], targets, elements)
                for i, s in enumerate(tqdm(starts, desc=f"beam fit ({name})", disable=None if progress is None
                                           else not progress, leave=False))]
        out[name] = FitResult(name=name, targets=FITS[name], starts=tuple(runs))
    return BeamFit(targets=targets, fits=out, elements=elements, seed=seed, n_starts=len(starts),
                   wall_time_s=time.perf_counter() - t0)


# ------------------------------------------------------------------------------------- report
def _pct(v: float) -> str:
    return f"{100 * v:+.2f}%"


def conclusion(res: BeamFit) -> str:
    """One paragraph on what the numbers say (written from the numbers, not fixed text)."""
    parts = []
    allf = res.fits.get("all")
    if allf is not None:
        b = allf.best
        err = np.abs(b.rel_errors[:4])
        near = allf.near_best()
        act = ", ".join(f"{k} at its {v} bound" for k, v in b.active.items()) or "no bound active"
        parts.append(f"Fitting EI, rho*A, hub inertia and tip mass of the {res.elements}-element uniform beam to "
                     f"all five numbers of eq. (17) leaves {100 * err.min():.1f}-{100 * err.max():.1f}% error per "
                     f"pole/zero (pole1 {_pct(b.rel_errors[0])}, pole2 {_pct(b.rel_errors[1])}, zero1 "
                     f"{_pct(b.rel_errors[2])}, zero2 {_pct(b.rel_errors[3])}; rigid gain {_pct(b.rel_errors[4])}) "
                     f"at the best start (cost {b.cost:.6g}; {len(near)}/{len(allf.starts)} starts within 1% of it, "
                     f"{allf.n_within(0.001)} within 0.1%). The best fit has hub inertia {b.params.hub_inertia:.3g} "
                     f"kg m^2 and tip mass {b.params.tip_mass:.3g} kg ({act}); over the starts within 1% the hub "
                     f"inertia is at most {max(s.params.hub_inertia for s in near):.3g} kg m^2 and the tip mass at "
                     f"most {1e3 * max(s.params.tip_mass for s in near):.3g} g. The fit empties the hub and the "
                     "payload, and the bare uniform beam left cannot place both poles and both zeros (stated "
                     f"beforehand: 12-19% per pole/zero; measured here {100 * err.min():.1f}-{100 * err.max():.1f}% "
                     "with log-ratio residuals; the split of the error among the four depends on the error "
                     "measure minimised).")
    pol = res.fits.get("poles")
    if pol is not None:
        ex = pol.exact()
        if ex:
            m = np.array([s.model for s in ex])
            tip = [s.params.tip_mass for s in ex]
            z1, z2 = res.targets.values[2:4]
            parts.append(f"Fitting the poles and the rigid gain alone is exact from {len(ex)}/{len(pol.starts)} "
                         f"starts, but not unique (three numbers for four parameters): over those fits the tip mass "
                         f"runs from {1e3 * min(tip):.3g} to {1e3 * max(tip):.3g} g and the zeros land at "
                         f"{m[:, 2].min():.1f}-{m[:, 2].max():.1f} and {m[:, 3].min():.1f}-{m[:, 3].max():.1f} rad/s "
                         f"instead of {z1:.1f} and {z2:.1f}, i.e. at least {m[:, 2].min() / z1:.2f} and "
                         f"{m[:, 3].min() / z2:.2f} times the printed zeros." + _others(pol, ex))
        else:
            parts.append("No start fitted the poles and the rigid gain exactly.")
    parts.append("Eq. (17) is therefore not the transfer function of a uniform beam on this hub; the two-mode "
                 "model is itself the approximation.")
    return " ".join(parts)


def _others(fit: FitResult, exact: tuple) -> str:
    """A sentence on the starts that did not fit exactly (where they stopped)."""
    rest = [s for s in fit.starts if s not in exact]
    if not rest:
        return ""
    ends = sorted({(round(s.cost, 6), ", ".join(f"{k} {v}" for k, v in s.active.items()) or "none") for s in rest})
    listed = "; ".join(f"{c:.4g} (bounds active: {a})" for c, a in ends)
    return f" The other {len(rest)} starts stop at costs {listed}."


def _markdown(res: BeamFit) -> str:
    t = res.targets.values
    lines = ["# Eq. (17) against a uniform Euler-Bernoulli beam: the fit experiment", "",
             f"Printed eq. (17): `{EQ17_TEXT}`. "
             f"Model: `FlexibleArm(params, elements={res.elements})`, hub radius {IST_ARM.hub_radius:g} m and link "
             f"length {IST_ARM.link_length:g} m fixed; fitted EI, rho*A (in logs), hub inertia and tip mass (plain, "
             "lower bounds 1e-9 of the preset's hub inertia and 0). Residuals log(model/target); "
             f"`scipy.optimize.least_squares` ({SOLVER_OPTIONS['method']}, xtol {SOLVER_OPTIONS['xtol']:g}, ftol and "
             f"gtol off, forward differences with step {DIFF_STEP:g} max(1, abs(x))); "
             f"{res.n_starts} starts, seed {res.seed}: the IST preset, then factors log-uniform on "
             f"[{START_RANGE[0]}, {START_RANGE[1]}] (tip mass: times {1e3 * TIP_MASS_REF:g} g).", ""]
    for name, fit in res.fits.items():
        b = fit.best
        p = b.params
        act = ", ".join(f"{k} ({v})" for k, v in b.active.items()) or "none"
        lines += [f"## Fit: {FIT_LABELS.get(name, name)}", "",
                  f"Best start {b.index}, cost {b.cost:.4g}; EI = {p.ei:.4g} N m^2, rho*A = {p.rho_a:.4g} kg/m, "
                  f"hub inertia = {p.hub_inertia:.4g} kg m^2, tip mass = {p.tip_mass:.4g} kg; bounds active: {act}. "
                  "Starts within " + ", ".join(f"{100 * r:g}%: {fit.n_within(r)}" for r in NEAR_LEVELS)
                  + f" of {len(fit.starts)} (of the best cost; a cost below {NEAR_ABS:g} counts as exact).", ""]
        rows = [(tn + ("" if tn in fit.targets else " (not fitted)"), f"{t[i]:.5g}", f"{b.model[i]:.5g}",
                 _pct(b.rel_errors[i]), UNITS[tn]) for i, tn in enumerate(TARGET_NAMES)]
        lines += [markdown_table(("quantity", "eq. (17)", "fitted model", "relative error", "unit"), rows), ""]
        ex = fit.exact()
        if name == "poles" and ex:
            m = np.array([s.model for s in ex])
            tip = [s.params.tip_mass for s in ex]
            lines += [f"Exact fits ({len(ex)} starts, every fitted log ratio below {EXACT:g}): tip mass "
                      f"{1e3 * min(tip):.3g}-{1e3 * max(tip):.3g} g, zero1 {m[:, 2].min():.2f}-{m[:, 2].max():.2f} "
                      f"rad/s, zero2 {m[:, 3].min():.2f}-{m[:, 3].max():.2f} rad/s.", ""]
        srows = [(s.index, f"{s.cost:.3g}", f"{100 * np.max(np.abs(s.rel_errors[:4])):.2f}%", f"{s.params.ei:.4g}",
                  f"{s.params.rho_a:.4g}", f"{s.params.hub_inertia:.3g}", f"{s.params.tip_mass:.3g}",
                  f"{s.model[2]:.1f}", f"{s.model[3]:.1f}", s.status, ", ".join(s.active) or "-")
                 for s in sorted(fit.starts, key=lambda s: s.cost)]
        lines += ["<details><summary>every start, by cost</summary>", "",
                  markdown_table(("start", "cost", "max pole/zero error", "EI", "rho*A", "I_H", "m_tip", "zero1",
                                  "zero2", "status", "bounds active"), srows), "", "</details>", ""]
    lines += ["## Conclusion", "", conclusion(res), ""]
    return "\n".join(lines)


def plot_beam_fit(res: BeamFit, path) -> Path:
    """Left: every start's final cost, sorted, per fit. Right: the best fits' relative errors."""
    fig, (ax1, ax2) = figure(1, 2, figsize=(10, 3.8))
    for k, (name, fit) in enumerate(res.fits.items()):
        c = np.sort([max(s.cost, 1e-30) for s in fit.starts])
        ax1.semilogy(np.arange(1, c.size + 1), c, "o-", ms=4, label=FIT_LABELS.get(name, name))
        b = fit.best
        x = np.arange(len(TARGET_NAMES)) + (k - 0.5 * (len(res.fits) - 1)) * 0.35
        ax2.bar(x, 100 * b.rel_errors, width=0.35, label=f"{name} (best start {b.index})")
    ax1.set(xlabel="start, sorted by final cost", ylabel="cost 0.5 sum log(model/target)^2",
            title="final cost of every start")
    ax1.xaxis.get_major_locator().set_params(integer=True)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.axhline(0, color="k", lw=0.6)
    for v in (-5, 5):
        ax2.axhline(v, color="C3", lw=0.6, ls="--")
    ax2.set_xticks(np.arange(len(TARGET_NAMES)), TARGET_NAMES)
    ax2.set(ylabel="model / eq. (17) - 1 [%]", title=f"best fits, {res.elements}-element beam")
    ax2.grid(True, axis="y", alpha=0.3)
    ax2.legend(fontsize=8)
    return save(fig, path)


def write_beam_fit(res: BeamFit, directory) -> tuple[Path, Path, Path]:
    """Write :data:`OUTPUTS` (markdown report, JSON, figure) into ``directory``; return their paths."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    md = d / OUTPUTS[0]
    md.write_text(_markdown(res))
    js = d / OUTPUTS[1]
    js.write_text(json.dumps(res.as_dict(), indent=2, allow_nan=False) + "\n")
    png = plot_beam_fit(res, d / OUTPUTS[2])
    return md, js, png


def run_study(fast: bool = False, out_dir="results/model", *, n_starts: int | None = None, seed=0,
              progress: bool | None = None) -> dict:
    """The ``flexopt reproduce`` entry: fit (20 starts, 6 with ``fast``), write, return paths and result.

    Returns
    -------
    dict
        ``"result"``: the :class:`BeamFit`; ``"paths"``: the three written files (:data:`OUTPUTS`
        order); ``"text"``: :func:`conclusion`.
    """
    n = n_starts if n_starts is not None else (6 if fast else 20)
    res = beam_fit(n, seed, progress=progress)
    return {"result": res, "paths": write_beam_fit(res, out_dir), "text": conclusion(res)}
