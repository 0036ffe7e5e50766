"""SISO transfer-function plants ``N(s)/D(s)``, the classification of their zeros, and python-control
systems taken as plants (:func:`as_plant`)."""

from __future__ import annotations

import re

import sys
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from flexopt.errors import InvalidInputError

__all__ = ["TransferFunctionPlant", "as_plant", "is_control_system", "IMAG_AXIS_TOL", "ZERO_SEPARATION_TOL",
           "ORIGIN_TOL"]

#: a zero with ``|Re z|`` <= IMAG_AXIS_TOL * ``|z|`` is treated as lying on the imaginary axis (cancelled)
IMAG_AXIS_TOL = 1e-9
#: zeros closer than ZERO_SEPARATION_TOL * ``max(|z|, 1)`` are refused as repeated
ZERO_SEPARATION_TOL = 1e-6
#: converting a python-control ``StateSpace``: a pole with ``|p| <= ORIGIN_TOL * max|p|`` is put at s = 0
#: (a rigid body's double pole at 0 comes out of an eigenvalue solver at ~sqrt(eps ||A||) in a
#: general realisation; 1e-6 of the fastest pole is a time constant far beyond any motion planned)
ORIGIN_TOL = 1e-6


def _coeffs(name: str, c) -> np.ndarray:
    try:
        arr = np.atleast_1d(np.asarray(c, dtype=float))
    except (TypeError, ValueError):
        raise InvalidInputError(name, f"must be a list of real coefficients, got {c!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise InvalidInputError(name, "must be a non-empty 1-D list of coefficients (highest power first)")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(name, f"coefficients must be finite, got {arr.tolist()}")
    nz = np.flatnonzero(arr)
    if nz.size == 0:
        raise InvalidInputError(name, "is identically zero")
    return arr[nz[0]:]


def _refine_roots(coeffs: np.ndarray, roots: np.ndarray, steps: int = 4) -> np.ndarray:
    """Newton steps on the polynomial in 40-digit arithmetic (mpmath) from ``np.roots``' values.

    ``np.roots`` (eigenvalues of the companion matrix) is backward stable only: clustered zeros
    come out ~1e-13 relative off the roots of the given coefficients, and the torque's modes can
    amplify that by 1e9. A few Newton steps at high precision give the roots to double precision.
    """
    import mpmath

    if roots.size == 0:
        return roots
    with mpmath.workdps(40):
        c = [mpmath.mpf(float(v)) for v in coeffs][::-1]  # lowest power first
        dc = [c[i] * i for i in range(1, len(c))]
        out = []
        for r in roots:
            z = mpmath.mpc(r.real, r.imag)
            for _ in range(steps):
                d = mpmath.polyval(dc, z, asc=True)
                if d == 0:
                    break
                z = z - mpmath.polyval(c, z, asc=True) / d
            zc = complex(z)
            out.append(zc if np.isfinite(zc) and abs(zc - r) <= 1e-6 * max(abs(r), 1.0) else r)
    return np.array(out, dtype=complex)


@lru_cache(maxsize=256)
def _zeros_of(num_bytes: bytes) -> np.ndarray:
    """The refined, tidied and sorted roots of the numerator whose float64 coefficients (highest
    power first, monic denominator applied) are ``num_bytes``; a read-only array.

    Keyed on the exact coefficients, so never stale: any other ``num`` is another key. Bounded
    (least recently used out), so a sweep over many plants keeps memory bounded.
    """
    num = np.frombuffer(num_bytes, dtype=float)
    z = np.roots(num) if num.size > 1 else np.zeros(0, complex)
    z = _refine_roots(num, np.asarray(z, dtype=complex))
    # tidy the imaginary axis and the real axis to exact values
    z = np.where(np.abs(z.real) <= IMAG_AXIS_TOL * np.abs(z), 1j * z.imag, z)
    z = np.where(np.abs(z.imag) <= 1e-12 * np.abs(z), z.real + 0j, z)
    z = z[np.lexsort((z.imag, z.real))]
    z.setflags(write=False)
    return z


def _tidy(roots: np.ndarray) -> np.ndarray:
    """Roots with ``|Re| <= IMAG_AXIS_TOL |z|`` put on the imaginary axis, ``|Im| <= 1e-12 |z|`` on the real axis."""
    z = np.asarray(roots, dtype=complex)
    z = np.where(np.abs(z.real) <= IMAG_AXIS_TOL * np.abs(z), 1j * z.imag, z)
    return np.where(np.abs(z.imag) <= 1e-12 * np.abs(z), z.real + 0j, z)


def _invariant_zeros(A, B, C, D) -> np.ndarray:
    """Finite generalised eigenvalues of ``[[A, B], [C, D]] - s [[I, 0], [0, 0]]`` (SISO): the invariant zeros.

    An eigenvalue ``alpha / beta`` counts as finite when ``|beta| > 1e-12 |alpha|``, as in
    :meth:`flexopt.arm.FlexibleArm.zeros`.
    """
    from scipy.linalg import eig

    n = A.shape[0]
    L = np.block([[A, B], [C, D]])
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = np.eye(n)
    al, be = eig(L, M, right=False, homogeneous_eigvals=True)
    finite = np.abs(be) > 1e-12 * np.abs(al)
    return np.asarray(al[finite] / be[finite], dtype=complex)


def is_control_system(value) -> bool:
    """Whether ``value`` is a python-control LTI system (``TransferFunction``, ``StateSpace``, ...).

    Reads ``sys.modules`` only: a python-control object exists only once ``control`` is imported.
    """
    ct = sys.modules.get("control")
    lti = getattr(ct, "LTI", None) if ct is not None else None
    return lti is not None and isinstance(value, lti)


def as_plant(value, field: str = "plant"):
    """``value`` as a plant flexopt designs on: a python-control system becomes a :class:`TransferFunctionPlant`.

    Every other value (a ``TransferFunctionPlant``, a ``FlexibleArm``, ...) is returned unchanged,
    for the caller's own check. The one conversion at the boundary of the design functions that
    take a SISO transfer-function plant; see :meth:`TransferFunctionPlant.from_control`.
    """
    if is_control_system(value):
        return TransferFunctionPlant.from_control(value, field=field)
    return value


_TF_ACCURACY = 1e-8  # largest relative error of an arm's monomial transfer function accepted for design


@dataclass(frozen=True)
class TransferFunctionPlant:
    """A proper SISO plant ``y/u = N(s)/D(s)``, i.e. ``N(d/dt) u = D(d/dt) y``.

    Parameters
    ----------
    num, den : sequence of float
        Coefficients, highest power first. They are normalised so that ``den`` is monic.
    name : str
        Label for reports.

    Raises
    ------
    InvalidInputError
        For a zero or non-finite polynomial, an improper plant (``deg N > deg D``), ``N(0) = 0``
        (a zero at the origin cannot be inverted with a rest-to-rest plan), or repeated /
        nearly repeated zeros (closer than ``ZERO_SEPARATION_TOL`` relative): their cancellation
        conditions would need derivatives of the Laplace transform, which is not implemented.
    """

    num: np.ndarray
    den: np.ndarray
    name: str = field(default="plant", compare=False)

    def __post_init__(self):
        num = _coeffs("plant.num", self.num)
        den = _coeffs("plant.den", self.den)
        if num.size > den.size:
            raise InvalidInputError("plant.num", f"improper plant: deg N = {num.size - 1} > deg D = {den.size - 1}; "
                                                 "the torque would need derivatives of the output beyond its order")
        if num[-1] == 0.0:
            raise InvalidInputError("plant.num", "N(0) = 0: a zero at s = 0 blocks a rest-to-rest motion "
                                                 "(the static gain of the inverse is infinite)")
        lead = den[0]
        num, den = num / lead, den / lead
        num.setflags(write=False)
        den.setflags(write=False)
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)
        z = self.zeros
        if z.size and den.size > 1:
            poles = np.roots(den)
            gap = np.min(np.abs(z[:, None] - poles[None, :]), axis=1)
            k = int(np.argmin(gap / np.maximum(np.abs(z), 1.0)))
            if gap[k] <= ZERO_SEPARATION_TOL * max(abs(z[k]), 1.0):
                raise InvalidInputError("plant.num", f"N and D share the root {z[k]:.6g} (a pole-zero cancellation); "
                                                     "remove the common factor")
        if z.size > 1:
            dist = np.where(np.eye(z.size, dtype=bool), np.inf, np.abs(z[:, None] - z[None, :]))
            scale = np.maximum(np.maximum(np.abs(z[:, None]), np.abs(z[None, :])), 1.0)
            i, j = np.unravel_index(np.argmin(dist / scale), dist.shape)
            if dist[i, j] <= ZERO_SEPARATION_TOL * scale[i, j]:
                raise InvalidInputError("plant.num", f"repeated or nearly repeated zeros {z[i]:.6g} and {z[j]:.6g}; "
                                                     "separate them (relative distance must exceed "
                                                     f"{ZERO_SEPARATION_TOL:g}) or perturb the numerator")

    # ----------------------------------------------------------------- factories
    @classmethod
    def from_arm(cls, arm, output: str = "tip") -> "TransferFunctionPlant":
        """Torque-to-output plant of a :class:`~flexopt.arm.FlexibleArm`.

        Raises
        ------
        InvalidInputError
            (field ``arm``) for an arm with appended residual modes (an evaluation plant: design
            on ``arm.design_model()``), and when the arm has so many modes that its transfer function in monomial
            coefficients is off by more than 1e-8 somewhere across its poles and zeros
            (:meth:`~flexopt.arm.FlexibleArm.tf_accuracy`).
        """
        arm.require_design_model()
        num, den = arm.tf_coefficients(output)
        err = arm.tf_accuracy(output)
        if not err <= _TF_ACCURACY:
            raise InvalidInputError("arm", f"the arm's {arm.n_e} elastic coordinates give a transfer function whose "
                                           f"monomial coefficients are off by {err:.2g} (relative) at its own poles "
                                           f"and zeros, above {_TF_ACCURACY:g}: design on fewer modes "
                                           "(FlexibleArm(..., modes=k) or the [arm] key modes)")
        return cls(num, den, name=f"{arm.params.name}:{output}")

    @classmethod
    def from_control(cls, sys, name: str | None = None, field: str = "plant") -> "TransferFunctionPlant":
        """From a SISO continuous-time python-control ``TransferFunction`` or ``StateSpace``.

        A ``TransferFunction`` keeps its coefficients as given (so ``control.tf(num, den)`` gives
        the same plant as ``TransferFunctionPlant(num, den)``). A ``StateSpace`` is converted as
        :meth:`~flexopt.arm.FlexibleArm.tf_coefficients` does, never by expanding determinants:
        ``D(s)`` from the eigenvalues of ``A``, ``N(s)`` from the invariant zeros (the finite generalised
        eigenvalues of the Rosenbrock pencil, as for the arm) and the leading coefficient, the feedthrough ``D`` or the Markov parameter ``C A^(r-1) B``
        (``r`` the relative degree). Poles and zeros with ``|Re p| <= IMAG_AXIS_TOL |p|`` are put on
        the imaginary axis, poles with ``|p| <= ORIGIN_TOL max|p|`` at the origin.

        Parameters
        ----------
        sys : control.TransferFunction or control.StateSpace
            One input, one output, continuous time (``dt = 0`` or ``None``). For a MIMO system
            pass one channel, ``sys[i, j]`` (output ``i`` from input ``j``).
        name : str, optional
            Label for reports (default: the system's own name).
        field : str
            The input named in errors.

        Raises
        ------
        InvalidInputError
            (``field``) for anything but a python-control LTI system, a MIMO or discrete-time
            system, and for what :class:`TransferFunctionPlant` refuses.
        """
        if not is_control_system(sys):
            raise InvalidInputError(field, f"must be a control.TransferFunction or control.StateSpace, "
                                           f"got {type(sys).__name__}")
        import control as ct  # imported already: sys is one of its objects

        shape = (sys.noutputs, sys.ninputs)
        if shape != (1, 1):
            raise InvalidInputError(field, f"a python-control system with {shape[1]} inputs and {shape[0]} outputs "
                                           "is not SISO: pass one channel, sys[i, j] (output i from input j), "
                                           "e.g. arm.statespace()[0, 0] for the tip")
        if sys.isdtime(strict=True):
            raise InvalidInputError(field, f"a discrete-time system (dt = {sys.dt}) is not a continuous plant: pass "
                                           "the continuous-time model (dt = 0), e.g. before control.sample_system")
        given = getattr(sys, "name", None) or ""
        # python-control names unnamed systems "sys[<counter>]": a per-process label, not the user's
        label = name if name is not None else ("plant" if re.fullmatch(r"sys\[\d+\]", given) or not given else given)
        if isinstance(sys, ct.TransferFunction):
            return cls(np.asarray(sys.num[0][0], dtype=float), np.asarray(sys.den[0][0], dtype=float), name=label)
        if not isinstance(sys, ct.StateSpace):
            raise InvalidInputError(field, f"must be a control.TransferFunction or control.StateSpace, "
                                           f"got {type(sys).__name__}")
        A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
        if A.shape[0] == 0:
            raise InvalidInputError(field, "a static gain (no states) is not a plant to plan a motion on")
        poles = _tidy(np.linalg.eigvals(A))
        big = np.max(np.abs(poles))
        poles = np.where(np.abs(poles) <= ORIGIN_TOL * big, 0.0, poles)
        zeros = _tidy(_invariant_zeros(A, B, C, D))
        r = poles.size - zeros.size
        if r == 0:
            lead = float(D[0, 0])
        else:
            lead = float((C @ np.linalg.matrix_power(A, r - 1) @ B)[0, 0])
        if lead == 0.0 or not np.isfinite(lead):
            raise InvalidInputError(field, f"the leading coefficient of N(s) (the Markov parameter for relative "
                                           f"degree {r}) is {lead}: the system is not a minimal SISO realisation; "
                                           "pass control.minreal(sys) or a TransferFunction")
        num = lead * np.real(np.poly(zeros)) if zeros.size else np.array([lead])
        den = np.real(np.poly(poles))
        return cls(num, den, name=label)

    # ----------------------------------------------------------------- properties
    @property
    def m(self) -> int:
        """Degree of the numerator."""
        return self.num.size - 1

    @property
    def n(self) -> int:
        """Degree of the denominator (the order of the plant)."""
        return self.den.size - 1

    @property
    def relative_degree(self) -> int:
        return self.n - self.m

    @cached_property
    def zeros(self) -> np.ndarray:
        """Roots of ``N``, sorted by real part then imaginary part (read-only).

        Computed once per numerator (:func:`_zeros_of`, keyed on the normalised coefficients'
        bytes): a new plant object with the same ``num`` reuses the 40-digit refinement.
        """
        return _zeros_of(self.num.tobytes())

    @cached_property
    def cancelled_zeros(self) -> np.ndarray:
        """Zeros with Re >= 0 (right half-plane and imaginary axis): their modes must be cancelled."""
        return self.zeros[self.zeros.real >= 0]

    @cached_property
    def poles(self) -> np.ndarray:
        return np.asarray(np.roots(self.den), dtype=complex)

    @property
    def n_cancelled(self) -> int:
        """Number of real cancellation conditions (one per cancelled zero, counted with conjugates)."""
        return int(self.cancelled_zeros.size)

    def N(self, s):
        return np.polyval(self.num, s)

    def D(self, s):
        return np.polyval(self.den, s)

    def dN(self, s):
        return np.polyval(np.polyder(self.num), s)

    def inverse_taylor(self, order: int, time_scale: float = 1.0) -> np.ndarray:
        """Taylor coefficients ``h_0..h_{order-1}`` of ``D(s/T)/N(s/T)`` at ``s = 0`` (``T = time_scale``).

        The polynomial particular solution of ``N(d/dt) tau = D(d/dt) y`` for a polynomial ``y`` is
        ``tau_p = sum_r h_r y^(r)``; with ``T = tf`` the derivatives are those in normalised time.
        """
        n_low = self.num[::-1] * time_scale ** -np.arange(self.num.size, dtype=float)
        d_low = self.den[::-1] * time_scale ** -np.arange(self.den.size, dtype=float)
        h = np.zeros(order)
        for r in range(order):
            acc = d_low[r] if r < d_low.size else 0.0
            for i in range(1, min(r, n_low.size - 1) + 1):
                acc -= n_low[i] * h[r - i]
            h[r] = acc / n_low[0]
        return h

    def statespace(self):
        """A python-control realisation, balanced for conditioning (for simulation)."""
        import control

        sys = control.tf2ss(control.tf(self.num, self.den))
        return sys

    def describe(self) -> dict:
        pairs = lambda z: [[float(v.real), float(v.imag)] for v in z]  # noqa: E731
        return {"num": self.num.tolist(), "den": self.den.tolist(), "zeros": pairs(self.zeros),
                "cancelled_zeros": pairs(self.cancelled_zeros)}
