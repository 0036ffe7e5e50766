"""Regulator (Sylvester) equations (27) at one path speed, their singular speeds and the conditioning near them.

For a path speed ``v`` the regulator equations are::

    v Pi S = A Pi + B Gamma
         0 = C Pi + D Gamma - Q                                           (27)

With ``x = Pi omega`` and ``u = Gamma omega`` the plant then produces ``y = y_d(gamma)`` exactly
along ``gamma = v t``. They are solved here as one linear system in ``vec(Pi), vec(Gamma)``
(the Kronecker form, ``(n + m) q`` unknowns) with LAPACK (:func:`scipy.linalg.lu_factor`), which
handles any ``S`` (defective ones included, as the paper's path (29)) and any ``D``. The system is
singular exactly when some ``v * lambda_i(S)`` is a transmission zero of ``(A, B, C, D)``
(square plants): those speeds are refused with :class:`SingularRegulatorError`. Schedules over a
speed interval are in :mod:`flexopt.pathfollow.schedule`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from flexopt import validate
from flexopt.errors import InvalidInputError
from flexopt.pathfollow.exosystem import Exosystem
from flexopt.pathfollow.plant import LinearPlant

__all__ = ["RegulatorSolution", "SingularSpeed", "SingularRegulatorError", "solve_regulator", "singular_speeds",
           "check_schedule_interval", "conditioning_report", "MAX_CONDITION"]

#: refuse a solve whose 2-norm condition number exceeds this (numerically singular)
MAX_CONDITION = 1e13


class SingularRegulatorError(InvalidInputError):
    """The regulator equations (27) are singular (or nearly) at the requested speed.

    Attributes
    ----------
    speed : float
        The requested speed.
    zero : complex
        The plant zero that ``speed * eigenvalue`` meets.
    eigenvalue : complex
        The eigenvalue of ``S`` involved.
    singular_speed : float
        The exactly singular speed ``zero / eigenvalue``.
    """

    def __init__(self, field: str, message: str, *, speed: float, zero: complex, eigenvalue: complex,
                 singular_speed: float):
        self.speed = speed
        self.zero = zero
        self.eigenvalue = eigenvalue
        self.singular_speed = singular_speed
        super().__init__(field, message)


def _fmt(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.6g}" if abs(z.imag) <= 1e-12 * max(1.0, abs(z)) else f"{z.real:.6g}{z.imag:+.6g}j"


@dataclass(frozen=True)
class SingularSpeed:
    """A speed ``v* = zero / eigenvalue`` at which (27) is singular."""

    speed: float
    zero: complex
    eigenvalue: complex

    def as_dict(self) -> dict:
        return {"speed": self.speed, "zero": [self.zero.real, self.zero.imag],
                "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag]}


def singular_speeds(plant: LinearPlant, exo: Exosystem, v_max: float = math.inf) -> list[SingularSpeed]:
    """Positive speeds ``v <= v_max`` at which some ``v lambda_i(S)`` is a plant zero, ascending.

    A zero at the origin with an eigenvalue 0 of ``S`` makes every speed singular: that raises
    :class:`SingularRegulatorError` right away (field ``exosystem.S``).
    """
    out = []
    for z in plant.zeros:
        for lam in np.unique(exo.eigenvalues):
            if abs(lam) <= 1e-12 * max(1.0, np.abs(exo.eigenvalues).max()):
                if abs(z) <= 1e-9:
                    raise SingularRegulatorError(
                        "exosystem.S", f"regulator equations (27) are singular at every speed: S has the "
                                       f"eigenvalue 0 and the plant has a zero at {_fmt(z)}",
                        speed=0.0, zero=complex(z), eigenvalue=complex(lam), singular_speed=0.0)
                continue
            ratio = z / lam
            if ratio.real > 0 and abs(ratio.imag) <= 1e-9 * abs(ratio) and ratio.real <= v_max:
                s = SingularSpeed(float(ratio.real), complex(z), complex(lam))
                if not any(abs(s.speed - o.speed) <= 1e-12 * s.speed and o.zero == s.zero for o in out):
                    out.append(s)
    return sorted(out, key=lambda s: s.speed)


@dataclass(frozen=True)
class RegulatorSolution:
    """Solution of (27) at one speed.

    Attributes
    ----------
    speed : float
        The path speed ``v``.
    Pi : ndarray, shape (n, q)
    Gamma : ndarray, shape (m, q)
    condition : float
        2-norm condition number of the (equilibrated) Kronecker system.
    residual : float
        Relative residual ``max(|v Pi S - A Pi - B Gamma| / (|v Pi S| + |A Pi| + |B Gamma|),
        |C Pi + D Gamma - Q| / (|C Pi| + |D Gamma| + |Q|))`` (Frobenius norms).
    nearest_singular : SingularSpeed or None
        The singular speed closest to ``speed`` (any distance).
    """

    speed: float
    Pi: np.ndarray
    Gamma: np.ndarray
    condition: float
    residual: float
    nearest_singular: SingularSpeed | None = field(default=None)

    def feedforward_gain(self, K) -> np.ndarray:
        """``L = Gamma - K Pi`` (paper's sign convention ``u = K x + L omega``), shape (m, q)."""
        return self.Gamma - np.atleast_2d(K) @ self.Pi


def _kron_system(plant: LinearPlant, exo: Exosystem, v: float):
    n, q = plant.n, exo.n_states
    p = plant.C.shape[0]
    Iq = np.eye(q)
    # column-major vec: vec(Pi S) = (S' kron I) vec(Pi), vec(A Pi) = (I kron A) vec(Pi)
    top = np.hstack([v * np.kron(exo.S.T, np.eye(n)) - np.kron(Iq, plant.A), -np.kron(Iq, plant.B)])
    bot = np.hstack([np.kron(Iq, plant.C), np.kron(Iq, plant.D)])
    M = np.vstack([top, bot])
    rhs = np.concatenate([np.zeros(n * q), exo.Q.reshape(p * q, order="F")])
    return M, rhs


def _residual(plant, exo, v, Pi, Gam) -> float:
    nf = np.linalg.norm
    r1 = nf(v * Pi @ exo.S - plant.A @ Pi - plant.B @ Gam)
    d1 = nf(v * Pi @ exo.S) + nf(plant.A @ Pi) + nf(plant.B @ Gam)
    r2 = nf(plant.C @ Pi + plant.D @ Gam - exo.Q)
    d2 = nf(plant.C @ Pi) + nf(plant.D @ Gam) + nf(exo.Q)
    return float(max(r1 / d1 if d1 > 0 else r1, r2 / d2 if d2 > 0 else r2))


def _check_speed(field_name: str, v) -> float:
    """A path speed: the path is followed forwards, so ``>= 0``."""
    return validate.number(field_name, v, nonnegative=True)


def _check_compatible(plant: LinearPlant, exo: Exosystem) -> None:
    if exo.n_outputs != plant.C.shape[0]:
        raise InvalidInputError("exosystem.Q", f"must have {plant.C.shape[0]} row(s), one per plant output, "
                                               f"got shape {exo.Q.shape}")


def _singular_message(v, s: SingularSpeed, all_speeds, reason: str) -> str:
    listed = ", ".join(f"{o.speed:.6g}" for o in all_speeds) or "none"
    return (f"regulator equations (27) are singular at speed {v:.6g}: speed*lambda(S) = {_fmt(v * s.eigenvalue)} "
            f"(lambda = {_fmt(s.eigenvalue)}) {reason} the plant zero {_fmt(s.zero)} "
            f"(singular speed {s.speed:.6g}); choose a speed away from the singular speeds ({listed})")


def solve_regulator(plant: LinearPlant, exo: Exosystem, speed: float, *, singular_tol: float = 1e-3,
                    field_name: str = "speed") -> RegulatorSolution:
    """Solve the regulator equations (27) at one path speed.

    Parameters
    ----------
    plant : LinearPlant
        ``(A, B, C, D)``, square.
    exo : Exosystem
        ``S`` (q x q) and ``Q`` (p x q).
    speed : float
        Path speed ``v >= 0``.
    singular_tol : float
        Refuse when ``|v lambda_i(S) - z_j| <= singular_tol * |z_j|`` for some plant zero ``z_j``
        (relative distance; default 1e-3, where the gains have grown ~1e6-fold, see
        :func:`conditioning_report`). Solves with a condition number
        above ``1e13`` are refused too.
    field_name : str
        Name of the speed input in error messages.

    Returns
    -------
    RegulatorSolution

    Raises
    ------
    InvalidInputError
        Negative or non-finite speed; ``Q`` not matching the plant outputs.
    SingularRegulatorError
        ``speed`` at (or within ``singular_tol`` of) a singular speed; the message contains
        "singular", the speed and the zero.
    """
    v = _check_speed(field_name, speed)
    _check_compatible(plant, exo)
    sing = singular_speeds(plant, exo)
    nearest = min(sing, key=lambda s: abs(s.speed - v)) if sing else None
    for s in sing:
        if abs(v * s.eigenvalue - s.zero) <= singular_tol * max(abs(s.zero), 1e-12):
            why = "coincides with" if abs(v - s.speed) <= 1e-12 * s.speed else \
                f"is within the tolerance {singular_tol:g} (relative) of"
            raise SingularRegulatorError(field_name, _singular_message(v, s, sing, why), speed=v, zero=s.zero,
                                         eigenvalue=s.eigenvalue, singular_speed=s.speed)
    M, rhs = _kron_system(plant, exo, v)
    # equilibrate rows and columns (A has entries ~ omega^2 ~ 5e4 next to ones)
    r = 1.0 / np.maximum(np.abs(M).max(axis=1), 1e-300)
    Ms = M * r[:, None]
    c = 1.0 / np.maximum(np.abs(Ms).max(axis=0), 1e-300)
    Ms = Ms * c[None, :]
    cond = float(np.linalg.cond(Ms))
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        s = nearest
        if s is None:
            raise InvalidInputError(field_name, f"regulator equations (27) are numerically singular at speed "
                                                f"{v:.6g} (condition number {cond:.3g})")
        raise SingularRegulatorError(field_name, _singular_message(v, s, sing, f"(condition number {cond:.3g}) "
                                                                               "is numerically at"),
                                     speed=v, zero=s.zero, eigenvalue=s.eigenvalue, singular_speed=s.speed)
    lu = lu_factor(Ms, check_finite=False)
    X = c * lu_solve(lu, r * rhs, check_finite=False)
    X = X + c * lu_solve(lu, r * (rhs - M @ X), check_finite=False)  # one step of iterative refinement
    n, m, q = plant.n, plant.m, exo.n_states
    Pi = X[:n * q].reshape((n, q), order="F")
    Gam = X[n * q:].reshape((m, q), order="F")
    return RegulatorSolution(speed=v, Pi=Pi, Gamma=Gam, condition=cond, residual=_residual(plant, exo, v, Pi, Gam),
                             nearest_singular=nearest)


def check_schedule_interval(plant: LinearPlant, exo: Exosystem, v_lo, v_hi, singular_tol: float,
                            field_name: str) -> tuple[float, float]:
    """``(v_lo, v_hi)`` as floats, checked for a gain schedule: finite, ``0 <= v_lo < v_hi`` (else
    :class:`InvalidInputError`) and no singular speed in ``[v_lo, v_hi]`` (within ``singular_tol``,
    relative; else :class:`SingularRegulatorError`): a schedule cannot cross one."""
    v_lo = _check_speed(f"{field_name} (interval start)", v_lo)
    v_hi = _check_speed(field_name, v_hi)
    if not v_hi > v_lo:
        raise InvalidInputError(field_name, f"interval must have v_hi > v_lo, got [{v_lo}, {v_hi}]")
    _check_compatible(plant, exo)
    for s in singular_speeds(plant, exo):
        if v_lo <= s.speed * (1 + singular_tol) and s.speed * (1 - singular_tol) <= v_hi:
            raise SingularRegulatorError(
                field_name,
                f"the gain schedule on [{v_lo:.6g}, {v_hi:.6g}] crosses the singular speed {s.speed:.6g} "
                f"(speed*lambda(S) = plant zero {_fmt(s.zero)}, lambda = {_fmt(s.eigenvalue)}): the regulator "
                f"equations (27) are singular there, so a speed beyond it cannot be reached continuously "
                f"from rest; keep the speed below {s.speed:.6g}",
                speed=v_hi, zero=s.zero, eigenvalue=s.eigenvalue, singular_speed=s.speed)
    return v_lo, v_hi


def conditioning_report(plant: LinearPlant, exo: Exosystem, K, speed_range=(0.0, 5.0), *, n_grid: int = 51,
                        offsets=(1e-1, 1e-2, 1e-3), singular_tol: float = 1e-3) -> dict:
    """Singular speeds in a speed range and how the solution degrades near them (JSON-able).

    Returns
    -------
    dict with
        ``singular_speeds``: list of ``{"speed", "zero", "eigenvalue"}`` in the range;
        ``grid``: ``{"speed", "condition", "norm_L", "residual"}`` lists on ``n_grid`` speeds
        (speeds within ``singular_tol`` of a singular one are skipped);
        ``near_singular``: per singular speed, ``{"speed", "relative_offset", "condition", "norm_L"}``
        at ``v* (1 - offset)`` and ``v* (1 + offset)`` for each offset, and ``growth_exponent``, the
        slope of ``log |L|`` against ``log |v - v*|`` between the two closest samples below ``v*``
        (``-2`` for the double eigenvalue ``-omega_d`` of the path (29)).
    """
    K = np.atleast_2d(np.asarray(K, dtype=float))
    lo, hi = speed_range
    sing = singular_speeds(plant, exo, v_max=hi)
    sing = [s for s in sing if s.speed >= lo]
    grid = {"speed": [], "condition": [], "norm_L": [], "residual": []}
    for v in np.linspace(lo, hi, n_grid):
        try:
            sol = solve_regulator(plant, exo, v, singular_tol=singular_tol)
        except SingularRegulatorError:
            continue
        grid["speed"].append(float(v))
        grid["condition"].append(sol.condition)
        grid["norm_L"].append(float(np.linalg.norm(sol.feedforward_gain(K))))
        grid["residual"].append(sol.residual)
    near = []
    for s in sing:
        rows = []
        for side in (-1.0, 1.0):
            for off in offsets:
                v = s.speed * (1.0 + side * off)
                sol = solve_regulator(plant, exo, v, singular_tol=min(singular_tol, 0.5 * min(offsets)))
                rows.append({"speed": v, "relative_offset": side * off, "condition": sol.condition,
                             "norm_L": float(np.linalg.norm(sol.feedforward_gain(K)))})
        # slope from the two closest samples below v* (the asymptotic regime)
        below = sorted((r for r in rows if r["relative_offset"] < 0), key=lambda r: abs(r["relative_offset"]))[:2]
        slope = float(np.diff(np.log([r["norm_L"] for r in below]))[0]
                      / np.diff(np.log([abs(r["relative_offset"]) for r in below]))[0])
        near.append({**s.as_dict(), "samples": rows, "growth_exponent": slope})
    return {"speed_range": [float(lo), float(hi)], "singular_speeds": [s.as_dict() for s in sing],
            "grid": grid, "near_singular": near}
