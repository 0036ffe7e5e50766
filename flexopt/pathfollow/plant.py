"""The square linear plant ``(A, B, C, D)`` that path following steers, and its transmission zeros."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import eigvals

from flexopt.errors import InvalidInputError

__all__ = ["LinearPlant", "PATH_OUTPUTS"]

#: steered outputs of the arm: tip angle y/(r+L) [rad], tip position [m], joint angle [rad]
PATH_OUTPUTS = ("tip_angle", "tip", "theta")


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
        n = self.n
        M = np.block([[self.A, self.B], [self.C, self.D]])
        E = np.zeros_like(M)
        E[:n, :n] = np.eye(n)
        z = eigvals(M, E)
        z = z[np.isfinite(z) & (np.abs(z) < 1e12)]
        return np.sort_complex(z.astype(complex))
