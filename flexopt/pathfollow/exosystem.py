"""Exosystems generating geometric paths: ``d omega/d gamma = S omega``, ``y_d = Q omega`` (eq. 24).

The paper (section 4) assumes a neutrally stable exosystem, ``S + S' = 0``. flexopt accepts any
real ``S``: the regulator equations (27) only need the *non-resonance* condition (no
``v * lambda(S)`` equal to a plant zero), and tracking ``e = C (x - Pi omega) -> 0`` follows from
``A + B K`` Hurwitz for any ``omega(gamma)``. What changes without skew symmetry:

* eigenvalues of ``S`` with negative real part give path components that die out along
  ``gamma`` (the paper's path (29) is of this kind: ``lambda(S) = {0, -omega_d, -omega_d}``, with a
  Jordan block, so ``S`` is not even diagonalisable);
* eigenvalues with positive real part (or defective ones on the imaginary axis, e.g. a ramp) give
  paths that grow without bound; they are allowed (a ramp is a legitimate path) and flagged by
  :attr:`Exosystem.bounded`, since the plant state then grows too.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np

from flexopt.errors import InvalidInputError
from flexopt.validate import array, number

__all__ = ["Exosystem", "decaying_step_path"]


@dataclass(frozen=True)
class Exosystem:
    """A linear exosystem in the path variable ``gamma`` (eq. 24 of the paper).

    ``d omega / d gamma = S omega``, ``omega(gamma0) = omega0``, ``y_d(gamma) = Q omega(gamma)``.

    Parameters
    ----------
    S : array_like, shape (q, q)
        Exosystem matrix (any real matrix; see the module docstring about ``S + S' = 0``).
    Q : array_like, shape (p, q)
        Output map; ``p`` must equal the number of plant outputs being steered (1 here).
        A 1-D array is read as one row.
    omega0 : array_like, shape (q,)
        Exosystem state at ``gamma0``.
    gamma0 : float
        Initial path variable (default 0).
    name : str
        Label used in reports.
    closed_form : callable, optional
        ``gamma -> omega(gamma)`` (shape (q,)), an exact closed form used instead of the matrix
        exponential for speed; it must agree with ``expm(S (gamma - gamma0)) omega0``
        (see :func:`decaying_step_path`).

    Raises
    ------
    InvalidInputError
        ``exosystem.S`` not square or not finite, ``exosystem.Q`` with a column count other than
        ``q``, ``exosystem.omega0`` of the wrong length, ``exosystem.gamma0`` not finite.
    """

    S: np.ndarray
    Q: np.ndarray
    omega0: np.ndarray
    gamma0: float = 0.0
    name: str = field(default="custom", compare=False)
    closed_form: Callable[[float], np.ndarray] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        S = array("exosystem.S", self.S, 2)
        if S.shape[0] != S.shape[1]:
            raise InvalidInputError("exosystem.S", f"must be square, got shape {S.shape}")
        q = S.shape[0]
        Q = np.atleast_2d(array("exosystem.Q", self.Q, (1, 2)))
        if Q.shape[1] != q:
            raise InvalidInputError("exosystem.Q", f"must have {q} columns (S is {q}x{q}), got shape {Q.shape}")
        w0 = array("exosystem.omega0", self.omega0, 1)
        if w0.shape != (q,):
            raise InvalidInputError("exosystem.omega0", f"must have {q} entries (S is {q}x{q}), got {w0.size}")
        for name, arr in (("S", S), ("Q", Q), ("omega0", w0)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "gamma0", number("exosystem.gamma0", self.gamma0))

    # ------------------------------------------------------------------ shape
    @property
    def n_states(self) -> int:
        """``q``, the dimension of ``omega``."""
        return self.S.shape[0]

    @property
    def n_outputs(self) -> int:
        """``p``, the number of path outputs."""
        return self.Q.shape[0]

    @cached_property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``S`` (shape (q,), complex, sorted)."""
        return np.sort_complex(np.linalg.eigvals(self.S).astype(complex))

    @property
    def skew_symmetric(self) -> bool:
        """True when ``S + S' = 0`` (the paper's assumption)."""
        return bool(np.allclose(self.S + self.S.T, 0.0, atol=1e-12 * max(1.0, np.abs(self.S).max())))

    @cached_property
    def bounded(self) -> bool:
        """True when ``omega(gamma)`` stays bounded for ``gamma >= gamma0`` from every ``omega0``.

        (Every eigenvalue has a negative real part, or a zero real part and a trivial Jordan
        block.)
        """
        lam = self.eigenvalues
        scale = max(1.0, float(np.abs(lam).max()))
        tol = 1e-9 * scale
        if np.any(lam.real > tol):
            return False
        q = self.n_states
        for mu in np.unique(np.round(lam[np.abs(lam.real) <= tol], 9)):
            alg = int(np.sum(np.abs(lam - mu) <= 1e-6 * scale))
            geo = q - np.linalg.matrix_rank(self.S - mu * np.eye(q), tol=1e-8 * scale)
            if geo < alg:
                return False
        return True

    # ------------------------------------------------------------ evaluation
    @cached_property
    def _eig(self):
        lam, V = np.linalg.eig(self.S)
        if np.linalg.cond(V) > 1e6:  # defective or nearly so: use the matrix exponential
            return None
        return lam, V, np.linalg.solve(V, self.omega0.astype(complex))

    def omega(self, gamma: float) -> np.ndarray:
        """``omega(gamma) = expm(S (gamma - gamma0)) omega0``, shape (q,)."""
        if self.closed_form is not None:
            return np.asarray(self.closed_form(float(gamma)), dtype=float)
        eig = self._eig
        s = float(gamma) - self.gamma0
        if eig is not None:
            lam, V, c = eig
            return (V @ (np.exp(lam * s) * c)).real
        from scipy.linalg import expm

        return expm(self.S * s) @ self.omega0

    def omega_expm(self, gamma: float) -> np.ndarray:
        """``omega(gamma)`` by the matrix exponential, ignoring any closed form (for checks)."""
        from scipy.linalg import expm

        return expm(self.S * (float(gamma) - self.gamma0)) @ self.omega0

    def omega_many(self, gamma) -> np.ndarray:
        """``omega`` at many path values, shape (q, N) for ``gamma`` of shape (N,)."""
        g = np.atleast_1d(np.asarray(gamma, dtype=float))
        return np.array([self.omega(gi) for gi in g]).T.reshape(self.n_states, g.size)

    def y_d(self, gamma) -> np.ndarray:
        """Desired output ``Q omega(gamma)``, shape (p, N) for ``gamma`` of shape (N,)."""
        return self.Q @ self.omega_many(gamma)

    def dy_d(self, gamma, order: int = 1) -> np.ndarray:
        """Derivative of ``y_d`` with respect to ``gamma``: ``Q S^order omega``, shape (p, N)."""
        return self.Q @ np.linalg.matrix_power(self.S, order) @ self.omega_many(gamma)


def _decaying_step_omega(omega_d: float, gamma: float) -> np.ndarray:
    e = math.exp(-omega_d * gamma)
    return np.array([1.0, e, gamma * e])


def decaying_step_path(yf: float, omega_d: float) -> Exosystem:
    """The paper's path (29): ``y_d(gamma) = (1 - exp(-omega_d gamma) (1 + omega_d gamma)) yf``.

    Realisation (checked in tests/test_pathfollow_regulator.py):
    ``omega = [1, exp(-omega_d gamma), gamma exp(-omega_d gamma)]``,
    ``S = [[0, 0, 0], [0, -omega_d, 0], [0, 1, -omega_d]]``, ``Q = yf [1, -1, -omega_d]``,
    ``omega(0) = [1, 1, 0]``, so ``y_d(0) = 0`` and ``y_d -> yf``. ``S`` is not skew-symmetric:
    its eigenvalues are ``{0, -omega_d, -omega_d}`` (a 2x2 Jordan block).

    Parameters
    ----------
    yf : float
        Final value of the path (in the units of the steered output; rad for the tip angle), nonzero
        (a zero path needs no path following).
    omega_d : float
        Convergence rate of the path in the path variable [1/unit of gamma], > 0.
    """
    yf, wd = number("yf", yf, nonzero=True), number("omega_d", omega_d, positive=True)
    return Exosystem(
        S=np.array([[0.0, 0.0, 0.0], [0.0, -wd, 0.0], [0.0, 1.0, -wd]]),
        Q=yf * np.array([[1.0, -1.0, -wd]]),
        omega0=np.array([1.0, 1.0, 0.0]),
        gamma0=0.0,
        name=f"decaying step (29), yf={yf:g}, omega_d={wd:g}",
        closed_form=functools.partial(_decaying_step_omega, wd),
    )
