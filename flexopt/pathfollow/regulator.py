"""Regulator (Sylvester) equations (27), singular speeds and the gain schedule ``Pi(v), Gamma(v), L(v)``.

For a path speed ``v`` the regulator equations are::

    v Pi S = A Pi + B Gamma
         0 = C Pi + D Gamma - Q                                           (27)

With ``x = Pi omega`` and ``u = Gamma omega`` the plant then produces ``y = y_d(gamma)`` exactly
along ``gamma = v t``. They are solved here as one linear system in ``vec(Pi), vec(Gamma)``
(the Kronecker form, ``(n + m) q`` unknowns) with LAPACK (:func:`scipy.linalg.lu_factor`), which
handles any ``S`` (defective ones included, as the paper's path (29)) and any ``D``. The system is
singular exactly when some ``v * lambda_i(S)`` is a transmission zero of ``(A, B, C, D)``
(square plants): those speeds are refused with :class:`SingularRegulatorError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from flexopt.errors import InvalidInputError
from flexopt.pathfollow.exosystem import Exosystem

__all__ = [
    "LinearPlant",
    "RegulatorSolution",
    "SingularSpeed",
    "SingularRegulatorError",
    "solve_regulator",
    "singular_speeds",
    "GainSchedule",
    "RationalSchedule",
    "conditioning_report",
    "PATH_OUTPUTS",
]

#: steered outputs of the arm: tip angle y/(r+L) [rad], tip position [m], joint angle [rad]
PATH_OUTPUTS = ("tip_angle", "tip", "theta")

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
class LinearPlant:
    """A square linear plant ``(A, B, C, D)`` (``m`` inputs = ``p`` outputs).

    Parameters
    ----------
    A, B, C, D : array_like
        Shapes (n, n), (n, m), (p, n), (p, m) with ``p == m``.
    output : str
        Label of the output (``"tip_angle"`` for the arm's tip angle ``y / (r + L)``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    output: str = "y"

    def __post_init__(self):
        mats = {}
        for name in ("A", "B", "C", "D"):
            v = np.array(getattr(self, name), dtype=float)
            if v.ndim != 2 or not np.all(np.isfinite(v)):
                raise InvalidInputError(f"plant.{name}", f"must be a finite 2-D array, got shape {v.shape}")
            v.setflags(write=False)
            mats[name] = v
        A, B, C, D = mats["A"], mats["B"], mats["C"], mats["D"]
        n = A.shape[0]
        if A.shape != (n, n):
            raise InvalidInputError("plant.A", f"must be square, got {A.shape}")
        if B.shape[0] != n or C.shape[1] != n:
            raise InvalidInputError("plant.B", f"B {B.shape} and C {C.shape} do not fit A {A.shape}")
        if D.shape != (C.shape[0], B.shape[1]):
            raise InvalidInputError("plant.D", f"must have shape {(C.shape[0], B.shape[1])}, got {D.shape}")
        if C.shape[0] != B.shape[1]:
            raise InvalidInputError("plant", f"must be square (as many inputs as outputs), got {B.shape[1]} "
                                             f"inputs and {C.shape[0]} outputs")
        for k, v in mats.items():
            object.__setattr__(self, k, v)

    @classmethod
    def from_arm(cls, arm, output: str = "tip_angle") -> "LinearPlant":
        """The arm's linear model from torque to one output.

        ``"tip_angle"``: ``y / (r + L) = theta + eta1 / (r + L)`` [rad] (the paper's yf = pi/8
        is an angle); ``"tip"``: tip position [m]; ``"theta"``: joint angle [rad].
        """
        if output not in PATH_OUTPUTS:
            raise InvalidInputError("output", f"must be one of {', '.join(PATH_OUTPUTS)}, got {output!r}")
        if output == "tip_angle":
            c = arm.output_matrix("tip") / (arm.params.hub_radius + arm.params.link_length)
        else:
            c = arm.output_matrix(output)
        return cls(arm.A, arm.B, c[np.newaxis, :], np.zeros((1, arm.B.shape[1])), output=output)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def output_of(self, x: np.ndarray, u=None) -> np.ndarray:
        """``C x + D u`` for states of shape (n,) or (n, N)."""
        y = self.C @ x
        if u is not None:
            y = y + self.D @ np.atleast_2d(u)
        return y

    @cached_property
    def zeros(self) -> np.ndarray:
        """Finite transmission zeros: generalised eigenvalues of the Rosenbrock pencil, sorted."""
        from scipy.linalg import eigvals

        n, m = self.n, self.m
        M = np.block([[self.A, self.B], [self.C, self.D]])
        E = np.zeros_like(M)
        E[:n, :n] = np.eye(n)
        z = eigvals(M, E)
        z = z[np.isfinite(z) & (np.abs(z) < 1e12)]
        return np.sort_complex(z.astype(complex))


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
    n, m, q = plant.n, plant.m, exo.n_states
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
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v):
        raise InvalidInputError(field_name, f"must be a finite number, got {v!r}")
    if v < 0:
        raise InvalidInputError(field_name, f"must be >= 0 (the path is followed forwards), got {v!r}")
    return float(v)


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
        :func:`conditioning_report`). Solves with a condition number above ``1e13`` are refused too.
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
    from scipy.linalg import lu_factor, lu_solve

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


def _refuse_crossing(plant: LinearPlant, exo: Exosystem, v_lo: float, v_hi: float, singular_tol: float,
                     field_name: str) -> None:
    """Raise :class:`SingularRegulatorError` when a singular speed lies in ``[v_lo, v_hi]`` (no schedule crosses it)."""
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


def _cheb_nodes(n: int) -> np.ndarray:
    return np.cos(np.pi * (np.arange(n) + 0.5) / n)


@dataclass(frozen=True)
class GainSchedule:
    """Chebyshev interpolant of ``Pi(v)`` and ``Gamma(v)`` on an interval free of singular speeds.

    Build with :meth:`fit`. Evaluation costs one cosine per coefficient and a small matrix product
    (a few microseconds), for timing laws and MPC that need ``L(gamma_dot)`` at every step.

    Attributes
    ----------
    interval : (float, float)
        ``[v_lo, v_hi]``; evaluation outside is clamped to it.
    coeffs : ndarray, shape (degree + 1, n + m, q)
        Chebyshev coefficients of ``X(v) = [Pi(v); Gamma(v)]`` in ``s = (2 v - v_lo - v_hi) / (v_hi - v_lo)``.
    n_states : int
        ``n`` (rows of ``Pi``).
    accuracy : float
        Largest relative error ``|X_fit(v) - X(v)|_F / |X(v)|_F`` over a validation grid of
        ``n_check`` points (not the fit nodes) against direct solves.
    max_residual : float
        Largest relative residual of (27) among the direct solves used.
    max_condition : float
        Largest condition number met on the interval.
    n_check : int
        Validation points.
    """

    interval: tuple[float, float]
    coeffs: np.ndarray
    n_states: int
    accuracy: float
    max_residual: float
    max_condition: float
    n_check: int

    @property
    def degree(self) -> int:
        return self.coeffs.shape[0] - 1

    @classmethod
    def fit(cls, plant: LinearPlant, exo: Exosystem, v_lo: float, v_hi: float, *, tol: float = 1e-10,
            max_degree: int = 160, singular_tol: float = 1e-3, field_name: str = "speed") -> "GainSchedule":
        """Fit ``Pi, Gamma`` on ``[v_lo, v_hi]``, doubling the degree until ``accuracy <= tol``.

        Raises
        ------
        SingularRegulatorError
            When a singular speed lies in ``[v_lo, v_hi]`` (the schedule cannot cross it).
        InvalidInputError
            Bad interval.
        """
        v_lo = _check_speed(f"{field_name} (interval start)", v_lo)
        v_hi = _check_speed(field_name, v_hi)
        if not v_hi > v_lo:
            raise InvalidInputError(field_name, f"interval must have v_hi > v_lo, got [{v_lo}, {v_hi}]")
        _refuse_crossing(plant, exo, v_lo, v_hi, singular_tol, field_name)
        mid, half = 0.5 * (v_lo + v_hi), 0.5 * (v_hi - v_lo)

        def solve(v):
            return solve_regulator(plant, exo, v, singular_tol=singular_tol, field_name=field_name)

        n_check = 257
        checks = np.linspace(v_lo, v_hi, n_check)
        ref = [solve(v) for v in checks]
        ref_x = [np.vstack([r.Pi, r.Gamma]) for r in ref]
        max_res = max(r.residual for r in ref)
        max_cond = max(r.condition for r in ref)
        deg = 8
        while True:
            nodes = _cheb_nodes(deg + 1)
            sols = [solve(mid + half * s) for s in nodes]
            vals = np.array([np.vstack([r.Pi, r.Gamma]) for r in sols])  # (deg+1, n+m, q)
            k = np.arange(deg + 1)
            T = np.cos(np.outer(k, np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1)))  # T_k(node_j)
            coeffs = (2.0 / (deg + 1)) * np.tensordot(T, vals, axes=(1, 0))
            coeffs[0] *= 0.5
            sched = cls((v_lo, v_hi), coeffs, plant.n, 0.0, 0.0, 0.0, n_check)
            err = max(np.linalg.norm(sched._x(v) - x) / np.linalg.norm(x) for v, x in zip(checks, ref_x))
            max_res = max(max_res, max(r.residual for r in sols))
            max_cond = max(max_cond, max(r.condition for r in sols))
            if err <= tol or 2 * deg > max_degree:
                return cls((v_lo, v_hi), coeffs, plant.n, float(err), float(max_res), float(max_cond), n_check)
            deg *= 2

    def _x(self, v: float) -> np.ndarray:
        return _cheb_eval(self.interval, self.coeffs, v)

    def evaluate(self, v: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Pi(v), Gamma(v))``, shapes (n, q), (m, q)."""
        x = self._x(v)
        return x[:self.n_states], x[self.n_states:]

    def feedforward(self, K) -> "ScheduledGain":
        """The fast ``v -> L(v) = Gamma(v) - K Pi(v)`` for a fixed feedback gain ``K`` (paper's sign)."""
        K = np.atleast_2d(np.asarray(K, dtype=float))
        n = self.n_states
        c = self.coeffs[:, n:, :] - np.einsum("mn,knq->kmq", K, self.coeffs[:, :n, :])
        return ScheduledGain(self.interval, c)


@dataclass(frozen=True)
class ScheduledGain:
    """``v -> L(v)``, a Chebyshev series with coefficients of shape (degree + 1, m, q).

    Evaluation outside ``interval`` is clamped to it. :meth:`derivative` gives ``dL/dv`` (for
    linearising in the path speed, e.g. in MPC over ``gamma_dot``).
    """

    interval: tuple[float, float]
    coeffs: np.ndarray

    def __call__(self, v: float) -> np.ndarray:
        return _cheb_eval(self.interval, self.coeffs, v)

    @cached_property
    def _dcoeffs(self) -> np.ndarray:
        lo, hi = self.interval
        return np.polynomial.chebyshev.chebder(self.coeffs, axis=0) * (2.0 / (hi - lo))

    def derivative(self, v: float) -> np.ndarray:
        """``dL/dv`` at ``v``, shape (m, q)."""
        return _cheb_eval(self.interval, self._dcoeffs, v)


def cheb_vander(v, interval, n: int) -> np.ndarray:
    """``T_k(s(v))`` for ``k < n`` by the three-term recurrence, shape (P, n) (exact outside the interval too)."""
    lo, hi = interval
    s = (2.0 * np.atleast_1d(np.asarray(v, float)) - lo - hi) / (hi - lo)
    T = np.empty((s.size, max(n, 2)))
    T[:, 0] = 1.0
    T[:, 1] = s
    for k in range(2, n):
        T[:, k] = 2.0 * s * T[:, k - 1] - T[:, k - 2]
    return T[:, :n]


def regulator_denominator_roots(plant: LinearPlant, exo: Exosystem) -> np.ndarray:
    """Roots in ``v`` of ``det`` of the Kronecker system of (27): ``v = z_i / lambda_j`` for every plant zero
    ``z_i`` and every nonzero eigenvalue ``lambda_j`` of ``S`` (with its algebraic multiplicity)."""
    lam = np.linalg.eigvals(np.asarray(exo.S, float))
    scale = max(1.0, float(np.abs(lam).max())) if lam.size else 1.0
    lam = lam[np.abs(lam) > 1e-12 * scale]
    z = np.asarray(plant.zeros, complex)
    return (z[:, None] / lam[None, :]).ravel()


#: trailing numerator coefficients of :class:`RationalSchedule` below this fraction of the largest are rounding
#: noise of the interpolation (the true ones end abruptly: 6e-10 then ~4e-15 for the arm); the fit is validated after
NUMERATOR_TRUNCATION = 1e-13


@dataclass(frozen=True)
class RationalSchedule:
    """``X(v) = [Pi(v); Gamma(v)]`` in exact rational form ``X = P(v) / d(v)`` on an interval free of singular speeds.

    The Kronecker matrix of (27) is affine in ``v`` and, with ``S`` in Jordan form, block triangular with
    the Rosenbrock matrix at ``s = v lambda_j`` on its diagonal, so its determinant is (up to a constant)
    ``d(v) = prod_{i, lambda_j != 0} (v lambda_j - z_i)`` over the plant zeros ``z_i``. By Cramer's rule
    ``d(v) X(v)`` is then a *polynomial*: fitted by Chebyshev interpolation it terminates (degree 10
    for the arm and the path (29): 11 coefficients, against ~40 for the same accuracy with the plain
    Chebyshev schedule, whose convergence is limited by the pole at the singular speed just beyond
    ``vmax``). ``d`` is stored as a Chebyshev series too, normalised to ``max |d| = 1`` on the interval.
    Derivatives in ``v`` follow from the quotient rule (:meth:`derivatives`).

    Attributes
    ----------
    interval : (float, float)
        ``[v_lo, v_hi]`` of the fit (evaluation is exact outside it too, away from the singular speeds).
    num : ndarray, shape (deg_P + 1, n + m, q)
        Chebyshev coefficients of ``P = d X``.
    den : ndarray, shape (deg_d + 1,)
        Chebyshev coefficients of ``d``.
    n_states : int
    accuracy : float
        Largest ``|X_fit(v) - X(v)|_F / |X(v)|_F`` over ``n_check`` validation points against direct solves.
    n_check : int
    """

    interval: tuple[float, float]
    num: np.ndarray
    den: np.ndarray
    n_states: int
    accuracy: float
    n_check: int

    @classmethod
    def fit(cls, plant: LinearPlant, exo: Exosystem, v_lo: float, v_hi: float, *, tol: float = 1e-12,
            max_degree: int = 128, singular_tol: float = 1e-3, field_name: str = "speed") -> "RationalSchedule":
        """Fit on ``[v_lo, v_hi]`` (doubling the numerator's degree until the validation error is ``<= tol``;
        trailing coefficients at rounding level are then dropped).

        Raises
        ------
        SingularRegulatorError
            A singular speed in the interval (the same check as :meth:`GainSchedule.fit`).
        InvalidInputError
            Bad interval, or ``tol`` not reached by ``max_degree`` (field ``field_name``).
        """
        v_lo = _check_speed(f"{field_name} (interval start)", v_lo)
        v_hi = _check_speed(field_name, v_hi)
        if not v_hi > v_lo:
            raise InvalidInputError(field_name, f"interval must have v_hi > v_lo, got [{v_lo}, {v_hi}]")
        _refuse_crossing(plant, exo, v_lo, v_hi, singular_tol, field_name)
        interval = (v_lo, v_hi)

        def solve(v):
            r = solve_regulator(plant, exo, v, singular_tol=singular_tol, field_name=field_name)
            return np.vstack([r.Pi, r.Gamma])

        roots = regulator_denominator_roots(plant, exo)
        mid, half = 0.5 * (v_lo + v_hi), 0.5 * (v_hi - v_lo)

        def d_raw(v):
            v = np.atleast_1d(np.asarray(v, float))
            return np.prod(v[:, None] - roots[None, :], axis=1).real if roots.size else np.ones(v.size)

        nd = roots.size + 1
        nodes = mid + half * _cheb_nodes(nd)
        den = _cheb_fit_values(d_raw(nodes))
        scale = float(np.max(np.abs(cheb_vander(np.linspace(v_lo, v_hi, 257), interval, nd) @ den)))
        den = den / scale
        checks = np.linspace(v_lo, v_hi, 257)
        ref = np.array([solve(v) for v in checks])
        deg = 8
        while True:
            nodes = mid + half * _cheb_nodes(deg + 1)
            dv = cheb_vander(nodes, interval, nd) @ den
            vals = np.array([solve(v) for v in nodes]) * dv[:, None, None]
            num = _cheb_fit_values(vals)
            mag = np.abs(num).reshape(num.shape[0], -1).max(axis=1)
            keep = np.nonzero(mag > NUMERATOR_TRUNCATION * mag.max())[0]
            trial = cls(interval, np.array(num[:keep[-1] + 1]), den, plant.n, 0.0, checks.size)
            X = trial.derivatives(checks, order=0)[0]
            err = float(np.max(np.linalg.norm(X - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))))
            if err <= tol:
                return cls(interval, trial.num, den, plant.n, err, checks.size)
            if 2 * deg > max_degree:
                raise InvalidInputError(field_name, f"rational gain schedule on [{v_lo:.6g}, {v_hi:.6g}] reached "
                                                    f"only {err:.2e} (tol {tol:g}) at numerator degree {deg}")
            deg *= 2

    @property
    def degree(self) -> tuple[int, int]:
        """(numerator degree, denominator degree)."""
        return self.num.shape[0] - 1, self.den.shape[0] - 1

    @cached_property
    def num_derivatives(self) -> list:
        """Chebyshev coefficients of the numerator and its first 3 derivatives in ``v`` (4 arrays like ``num``)."""
        return _cheb_derivatives(self.num, self.interval, 3)

    @cached_property
    def den_derivatives(self) -> list:
        """Chebyshev coefficients of the denominator and its first 3 derivatives in ``v`` (4 arrays like ``den``)."""
        return _cheb_derivatives(self.den, self.interval, 3)

    def derivatives(self, v, order: int = 3) -> np.ndarray:
        """``X, X', ..., X^(order)`` at the speeds ``v`` (shape (P,)), shape (order + 1, P, n + m, q)."""
        if not 0 <= order <= 3:
            raise InvalidInputError("order", f"must be 0..3, got {order!r}")
        v = np.atleast_1d(np.asarray(v, float))
        T = cheb_vander(v, self.interval, max(self.num.shape[0], self.den.shape[0]))
        shape = self.num.shape[1:]
        Pk = [(T[:, :c.shape[0]] @ c.reshape(c.shape[0], -1)).reshape((v.size,) + shape)
              for c in self.num_derivatives[:order + 1]]
        dk = [T[:, :c.size] @ c for c in self.den_derivatives[:order + 1]]
        r = 1.0 / dk[0][:, None, None]
        g = [None] + [(dk[k] * r[:, 0, 0])[:, None, None] for k in range(1, order + 1)]  # d^(k) / d
        X = [Pk[0] * r]
        if order >= 1:
            X.append(Pk[1] * r - g[1] * X[0])
        if order >= 2:
            X.append(Pk[2] * r - 2.0 * g[1] * X[1] - g[2] * X[0])
        if order >= 3:
            X.append(Pk[3] * r - 3.0 * g[1] * X[2] - 3.0 * g[2] * X[1] - g[3] * X[0])
        return np.array(X)

    def evaluate(self, v: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Pi(v), Gamma(v))``, shapes (n, q), (m, q)."""
        x = self.derivatives(np.array([float(v)]), order=0)[0, 0]
        return x[:self.n_states], x[self.n_states:]


def _cheb_derivatives(c: np.ndarray, interval, k: int) -> list:
    """A Chebyshev series in ``v`` (coefficients along axis 0) and its first ``k`` derivatives in ``v``."""
    lo, hi = interval
    out = [c]
    for _ in range(k):
        c = out[-1]
        out.append(np.polynomial.chebyshev.chebder(c, axis=0) * (2.0 / (hi - lo)) if c.shape[0] > 1
                   else np.zeros((1,) + c.shape[1:]))
    return out


def _cheb_fit_values(vals: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients from values at the first-kind nodes :func:`_cheb_nodes` (axis 0)."""
    n = vals.shape[0]
    T = np.cos(np.outer(np.arange(n), np.pi * (np.arange(n) + 0.5) / n))
    c = (2.0 / n) * np.tensordot(T, vals, axes=(1, 0))
    c[0] *= 0.5
    return c


def _cheb_eval(interval, coeffs, v) -> np.ndarray:
    """Sum of ``coeffs[k] T_k(s(v))`` with ``T_k(s) = cos(k arccos s)`` (``v`` clamped to the interval)."""
    lo, hi = interval
    s = (2.0 * min(max(float(v), lo), hi) - lo - hi) / (hi - lo)
    n = coeffs.shape[0]
    t = np.cos(np.arange(n) * math.acos(min(max(s, -1.0), 1.0)))
    return (t @ coeffs.reshape(n, -1)).reshape(coeffs.shape[1:])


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
