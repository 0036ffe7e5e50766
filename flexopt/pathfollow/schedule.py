"""Gain schedules of (27) on a speed interval: ``[Pi; Gamma](v)`` as a Chebyshev series (:class:`GainSchedule`)
or in exact rational form (:class:`RationalSchedule`), and ``L(v) = Gamma(v) - K Pi(v)`` (:class:`ScheduledGain`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from flexopt import chebyshev
from flexopt.errors import InvalidInputError
from flexopt.pathfollow.exosystem import Exosystem
from flexopt.pathfollow.plant import LinearPlant
from flexopt.pathfollow.regulator import check_schedule_interval, solve_regulator

__all__ = ["GainSchedule", "ScheduledGain", "RationalSchedule", "regulator_denominator_roots",
           "NUMERATOR_TRUNCATION", "ROUNDOFF_FACTOR"]


@dataclass(frozen=True)
class GainSchedule:
    """Chebyshev interpolant of ``Pi(v)`` and ``Gamma(v)`` on an interval free of singular speeds.

    Build with :meth:`fit`. Evaluation at one speed is one vectorised cosine and a small matrix product
    (:func:`flexopt.chebyshev.evaluate`), for timing laws and MPC that need ``L(gamma_dot)`` at every step.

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

        Raises :class:`SingularRegulatorError` or :class:`InvalidInputError` for an interval that crosses a
        singular speed or is not one (:func:`~flexopt.pathfollow.regulator.check_schedule_interval`).
        """
        interval = check_schedule_interval(plant, exo, v_lo, v_hi, singular_tol, field_name)

        def solve(v):
            return solve_regulator(plant, exo, v, singular_tol=singular_tol, field_name=field_name)

        n_check = 257
        checks = np.linspace(*interval, n_check)
        ref = [solve(v) for v in checks]
        ref_x = [np.vstack([r.Pi, r.Gamma]) for r in ref]
        max_res = max(r.residual for r in ref)
        max_cond = max(r.condition for r in ref)
        deg = 8
        while True:
            sols = [solve(v) for v in chebyshev.nodes(deg + 1, interval)]
            coeffs = chebyshev.fit_values([np.vstack([r.Pi, r.Gamma]) for r in sols])  # (deg+1, n+m, q)
            err = max(np.linalg.norm(chebyshev.evaluate(coeffs, interval, v, clamp=True) - x) / np.linalg.norm(x)
                      for v, x in zip(checks, ref_x))  # as evaluated in use, one speed at a time
            max_res = max(max_res, max(r.residual for r in sols))
            max_cond = max(max_cond, max(r.condition for r in sols))
            if err <= tol or 2 * deg > max_degree:
                return cls(interval, coeffs, plant.n, float(err), float(max_res), float(max_cond), n_check)
            deg *= 2

    def evaluate(self, v: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Pi(v), Gamma(v))``, shapes (n, q), (m, q)."""
        x = chebyshev.evaluate(self.coeffs, self.interval, v, clamp=True)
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
        return chebyshev.evaluate(self.coeffs, self.interval, v, clamp=True)

    @cached_property
    def _dcoeffs(self) -> np.ndarray:
        return chebyshev.derivative(self.coeffs, self.interval)

    def derivative(self, v: float) -> np.ndarray:
        """``dL/dv`` at ``v``, shape (m, q)."""
        return chebyshev.evaluate(self._dcoeffs, self.interval, v, clamp=True)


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

#: the validation of :class:`RationalSchedule` cannot resolve errors below the direct solves' own, ``~ kappa eps``
#: (a backward-stable solve of condition ``kappa``): a fit within ``ROUNDOFF_FACTOR kappa eps`` is at round-off
ROUNDOFF_FACTOR = 10.0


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

        When ``tol`` is not reached by ``max_degree`` but the best fit's error is at the validation's own
        round-off, ``ROUNDOFF_FACTOR * kappa * eps`` with ``kappa`` the largest condition number of the
        validating solves (plants whose regulator equations are worse conditioned than the one-element
        arm's, e.g. arms with more elastic coordinates), that fit is returned (its ``accuracy`` says how
        close it is).

        Raises as :meth:`GainSchedule.fit`, and :class:`InvalidInputError` (field ``field_name``) when neither
        ``tol`` nor the round-off level is reached by ``max_degree``.
        """
        v_lo, v_hi = interval = check_schedule_interval(plant, exo, v_lo, v_hi, singular_tol, field_name)
        conditions = []

        def solve(v):
            r = solve_regulator(plant, exo, v, singular_tol=singular_tol, field_name=field_name)
            conditions.append(r.condition)
            return np.vstack([r.Pi, r.Gamma])

        roots = regulator_denominator_roots(plant, exo)
        x = chebyshev.nodes(roots.size + 1, interval)  # d(v) = prod (v - root) is real, of degree roots.size
        den = chebyshev.fit_values(np.prod(x[:, None] - roots[None, :], axis=1).real)
        checks = np.linspace(*interval, 257)
        den = den / float(np.max(np.abs(chebyshev.evaluate(den, interval, checks))))
        ref = np.array([solve(v) for v in checks])
        floor = ROUNDOFF_FACTOR * max(conditions) * np.finfo(float).eps
        deg = 8
        best = None
        while True:
            x = chebyshev.nodes(deg + 1, interval)
            vals = np.array([solve(v) for v in x]) * chebyshev.evaluate(den, interval, x)[:, None, None]
            num = chebyshev.truncate(chebyshev.fit_values(vals), NUMERATOR_TRUNCATION)
            trial = cls(interval, num, den, plant.n, 0.0, checks.size)
            X = trial.derivatives(checks, order=0)[0]
            err = float(np.max(np.linalg.norm(X - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))))
            if err <= tol:
                return cls(interval, trial.num, den, plant.n, err, checks.size)
            if best is None or err < best[0]:
                best = (err, trial.num)
            if 2 * deg > max_degree:
                if best[0] <= floor:
                    return cls(interval, best[1], den, plant.n, best[0], checks.size)
                raise InvalidInputError(field_name, f"rational gain schedule on [{v_lo:.6g}, {v_hi:.6g}] reached "
                                                    f"only {best[0]:.2e} (tol {tol:g}, round-off level {floor:.2g}) "
                                                    f"by numerator degree {deg}")
            deg *= 2

    @property
    def degree(self) -> tuple[int, int]:
        """(numerator degree, denominator degree)."""
        return self.num.shape[0] - 1, self.den.shape[0] - 1

    @cached_property
    def num_derivatives(self) -> list:
        """Chebyshev coefficients of the numerator and its first 3 derivatives in ``v`` (4 arrays like ``num``)."""
        return [chebyshev.derivative(self.num, self.interval, k) for k in range(4)]

    @cached_property
    def den_derivatives(self) -> list:
        """Chebyshev coefficients of the denominator and its first 3 derivatives in ``v`` (4 arrays like ``den``)."""
        return [chebyshev.derivative(self.den, self.interval, k) for k in range(4)]

    def derivatives(self, v, order: int = 3) -> np.ndarray:
        """``X, X', ..., X^(order)`` at the speeds ``v`` (shape (P,)), shape (order + 1, P, n + m, q)."""
        if not 0 <= order <= 3:
            raise InvalidInputError("order", f"must be 0..3, got {order!r}")
        v = np.atleast_1d(np.asarray(v, float))
        T = chebyshev.vander(v, self.interval, max(self.num.shape[0], self.den.shape[0]))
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
