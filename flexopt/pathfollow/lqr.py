"""The LQR state feedback (28) in the paper's sign convention ``u = K x``.

``J = int x' Q x + u' R u + 2 x' N u dt``; python-control's :func:`control.lqr` returns ``K_ctl``
for ``u = -K_ctl x``, so the paper's gain is ``K = -K_ctl``. States are ordered velocities first,
as the arm's ``state_names``: ``x = [theta_dot, eta1_dot .. eta{n_e}_dot, theta, eta1 .. eta{n_e}]``
(``[theta_dot, eta1_dot, eta2_dot, theta, eta1, eta2]`` for the one-element arm).

The LQR (28) is solved on any arm's ``(A, B)``. The printed gain (30) exists only for the
one-element (6-state) arm: :func:`eq30_gain` refuses other sizes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexopt.errors import InvalidInputError, SolverError

__all__ = ["LQRWeights", "LQRDesign", "lqr_gain", "eq30_gain", "EQ30_GAIN", "EQ30_PRESET"]

#: The paper's printed gain (30), velocities-first ordering, ``u = K x`` (one-element arm, 6 states).
EQ30_GAIN = np.array([[-10.25, -16.85, -2.32, -181.83, -126.24, 8.12]])
EQ30_GAIN.setflags(write=False)

#: Weights of the ``"eq30"`` preset: ``Q = q_tip C_tip' C_tip + q_theta_dot e1 e1'``, ``R = 1`` with
#: the tip *position* output ``C_tip = [0, 0, 0, r + L, 1, 0]`` [m]; on the IST arm their gain is within
#: 1% of every entry of (30) (largest 0.98%, checked in tests/test_pathfollow_lqr.py), but its closed
#: loop is not (30)'s: fastest pole -273.5 against -415.7, slowest -41.0 against -35.3 (docs/design-notes.md
#: section 1; the problem summary's ``gain_comparison``). ``q_diag`` is given for the
#: one-element arm; on an arm with more elastic coordinates the same two terms (tip position and
#: hub speed ``theta_dot``, the first state) are used, every other diagonal entry 0.
EQ30_PRESET = {"q_tip": 1e5, "q_diag": (0.085, 0.0, 0.0, 0.0, 0.0, 0.0), "R": 1.0}


def eq30_gain(arm, field_name: str = "gain") -> np.ndarray:
    """The printed gain (30) (a copy, shape (1, 6)) for an arm of 6 states.

    Raises
    ------
    InvalidInputError
        (field ``field_name``) for an arm whose state is not the one-element arm's 6 states: (30)
        is printed only for that model.
    """
    n = getattr(arm, "n_x", None)
    if n != EQ30_GAIN.shape[1]:
        raise InvalidInputError(field_name, f"the printed gain (30) exists only for the one-element arm (6 states); "
                                            f"this arm has {n} states ({getattr(arm, 'n_e', '?')} elastic "
                                            "coordinates): use gain = 'lqr'")
    return np.array(EQ30_GAIN)


def _mat(name: str, value, shape) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(name, f"must be numeric, got {value!r}") from None
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.ndim == 1 and shape[1] == 1 and arr.size == shape[0]:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise InvalidInputError(name, f"must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(name, "entries must be finite")
    return arr


@dataclass(frozen=True)
class LQRWeights:
    """Weights of the LQR cost (28).

    Parameters
    ----------
    Q : array_like, shape (n, n)
        State weight, symmetric positive semidefinite.
    R : array_like, shape (m, m) or float
        Input weight, symmetric positive definite.
    N : array_like, shape (n, m), optional
        Cross weight (default zero); ``[[Q, N], [N', R]]`` must be positive semidefinite.
    name : str
        Label used in reports.
    """

    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray | None = None
    name: str = field(default="custom", compare=False)

    def __post_init__(self):
        Q = np.array(self.Q, dtype=float)
        if Q.ndim != 2 or Q.shape[0] != Q.shape[1]:
            raise InvalidInputError("lqr.Q", f"must be a square matrix, got shape {Q.shape}")
        n = Q.shape[0]
        R = np.array(self.R, dtype=float)
        m = 1 if R.ndim == 0 else R.shape[0]
        Q = _mat("lqr.Q", Q, (n, n))
        R = _mat("lqr.R", R, (m, m))
        N = np.zeros((n, m)) if self.N is None else _mat("lqr.N", self.N, (n, m))
        scale = max(1.0, np.abs(Q).max(), np.abs(R).max())
        if not np.allclose(Q, Q.T, rtol=0, atol=1e-12 * scale):
            raise InvalidInputError("lqr.Q", "must be symmetric")
        if not np.allclose(R, R.T, rtol=0, atol=1e-12 * scale):
            raise InvalidInputError("lqr.R", "must be symmetric")
        if np.linalg.eigvalsh(R).min() <= 0:
            raise InvalidInputError("lqr.R", f"must be positive definite, got eigenvalues {np.linalg.eigvalsh(R)}")
        if np.linalg.eigvalsh(Q).min() < -1e-10 * scale:
            raise InvalidInputError("lqr.Q", f"must be positive semidefinite, smallest eigenvalue "
                                             f"{np.linalg.eigvalsh(Q).min():.3g}")
        joint = np.block([[Q, N], [N.T, R]])
        if np.linalg.eigvalsh(joint).min() < -1e-10 * scale:
            raise InvalidInputError("lqr.N", "makes [[Q, N], [N', R]] indefinite (the cost is unbounded below)")
        for k, v in (("Q", Q), ("R", R), ("N", N)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)

    @classmethod
    def from_terms(cls, arm, *, q_tip: float = 0.0, q_diag=None, Q=None, R=1.0, N=None,
                   name: str = "custom") -> "LQRWeights":
        """``Q = q_tip C_tip' C_tip + diag(q_diag) + Q`` with the arm's tip-position row ``C_tip`` [m]."""
        n = arm.n_x
        if q_tip < 0:
            raise InvalidInputError("lqr.q_tip", f"must be >= 0, got {q_tip!r}")
        total = np.zeros((n, n))
        c = arm.output_matrix("tip")
        total += q_tip * np.outer(c, c)
        if q_diag is not None:
            d = np.asarray(q_diag, dtype=float)
            if d.shape != (n,):
                raise InvalidInputError("lqr.q_diag", f"must have {n} entries (velocities first), got {d.size}")
            if np.any(d < 0):
                raise InvalidInputError("lqr.q_diag", "entries must be >= 0")
            total += np.diag(d)
        if Q is not None:
            total += _mat("lqr.Q", Q, (n, n))
        return cls(total, R, N, name=name)

    @classmethod
    def eq30(cls, arm) -> "LQRWeights":
        """The preset whose gain is within 1 % of each entry of the paper's (30) on the IST arm.

        Its closed-loop poles are not (30)'s (fastest -273.5 against -415.7; :data:`EQ30_PRESET`).

        On any arm: weight ``q_tip`` on the tip position and ``0.085`` on the hub speed (the first
        state), nothing else (:data:`EQ30_PRESET`); for the one-element arm exactly its weights.
        """
        q_diag = np.zeros(arm.n_x)
        q_diag[0] = EQ30_PRESET["q_diag"][0]  # theta_dot; the preset's other entries are 0
        return cls.from_terms(arm, q_tip=EQ30_PRESET["q_tip"], q_diag=q_diag, R=EQ30_PRESET["R"],
                              name="eq30")


@dataclass(frozen=True)
class LQRDesign:
    """An LQR gain and its closed loop.

    Attributes
    ----------
    K : ndarray, shape (m, n)
        Gain for ``u = K x`` (paper's sign), velocities-first states.
    poles : ndarray, shape (n,)
        Eigenvalues of ``A + B K``, sorted by real part.
    weights : LQRWeights
    """

    K: np.ndarray
    poles: np.ndarray
    weights: LQRWeights

    @property
    def hurwitz(self) -> bool:
        return bool(np.all(self.poles.real < 0))


def lqr_gain(A, B, weights: LQRWeights) -> LQRDesign:
    """Solve the LQR (28) with python-control and return the paper-sign gain ``K = -K_ctl``.

    Raises
    ------
    InvalidInputError
        Weights whose size does not match ``(A, B)``.
    SolverError
        When the Riccati solver fails (e.g. ``(A, B)`` not stabilisable); keeps its message.
    """
    import control

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    if weights.Q.shape != (n, n):
        raise InvalidInputError("lqr.Q", f"must be {n}x{n} for this plant, got {weights.Q.shape}")
    if weights.R.shape != (m, m):
        raise InvalidInputError("lqr.R", f"must be {m}x{m} for this plant, got {weights.R.shape}")
    try:
        K_ctl, _, _ = control.lqr(A, B, weights.Q, weights.R, weights.N)
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise SolverError(str(exc), backend="control.lqr", backend_status=type(exc).__name__) from exc
    K = -np.asarray(K_ctl, dtype=float)
    poles = np.linalg.eigvals(A + B @ K)
    poles = poles[np.argsort(poles.real)]
    if not np.all(poles.real < 0):
        raise SolverError(f"closed loop A + BK is not Hurwitz (poles {poles})", backend="control.lqr",
                          backend_status="unstable")
    return LQRDesign(K=K, poles=poles, weights=weights)
