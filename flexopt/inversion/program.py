"""The stable-inversion problem as linear algebra, in normalised time and a Legendre basis.

The plan is ``y(t) = sum_k c_k L_k(t / tf)``, ``L_k`` the Legendre polynomials shifted to
``[0, 1]``. Everything the methods need is linear (or affine in ``yf``) in ``c``:

* boundary conditions and zero-cancellation conditions: ``A_eq c = b_eq``;
* the torque at any time: ``tau(t) = Phi(t) c + phi(t) yf`` (closed form, below);
* the energy ``int tau^2 dt`` by composite Gauss-Legendre quadrature (exact to round-off).

Torque in closed form. The plant ``N(d/dt) tau = D(d/dt) y`` with ``tau^(i)(0) = 0`` (``i < m``)
has, on ``[0, tf)``, the solution ``tau = tau_p + sum_z alpha_z e^{z t}`` over the zeros ``z`` of
``N``: ``tau_p = sum_r h_r y^(r)`` with ``h_r`` the Taylor coefficients of ``D(s)/N(s)`` at 0,
and ``alpha_z = F(z) / N'(z)``, ``F(z) = sum_m y^(m)(0) z^(-m-1) D_{<=m}(z)`` the Laplace transform
of ``D(d/dt) y`` with the initial-condition terms ("Form I": the paper's eq. (10)-(11) with the
``(j-1)!`` and initial-condition terms that (11) as printed omits; checked against a 60-digit solve
in tests/test_inversion_exact.py). The cancellation conditions set ``alpha_z = 0`` for the zeros
with ``Re z >= 0`` ("laplace"); in the "finite" form ("Form II") the output is held at ``yf``
after ``tf`` and the conditions instead cancel the mode after ``tf``:
``alpha_z e^{z tf} + beta_z = 0`` with ``beta_z = D(z) [yf / z - sum_m y^(m)(tf) z^(-m-1)] / N'(z)``;
on ``[0, tf)`` such a mode is written ``-beta_z e^{z (t - tf)}`` (bounded) and after ``tf`` only the
stable modes remain. The "printed" form imposes eq. (11) as printed, ``sum_j a_j / z^j = 0``.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass
from functools import cached_property, lru_cache
from math import factorial

import numpy as np
from numpy.polynomial import legendre as npleg

from flexopt.inversion.backends import matrix_condition
from flexopt.inversion.spec import InversionSpec

__all__ = ["InversionProgram", "legendre_endpoint_derivatives", "composite_gauss_legendre", "unit_grid",
           "UNIT_GRID_MAX", "UNIT_GRID_MIN_COLUMNS", "energy_intervals"]


@lru_cache(maxsize=16)
def _gauss_legendre(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """``leggauss(nodes)`` once per node count (an eigenvalue problem each call otherwise), read-only."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def composite_gauss_legendre(a: float, b: float, intervals: int, nodes: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of ``nodes``-point Gauss-Legendre on ``intervals`` equal pieces of ``[a, b]``."""
    xg, wg = _gauss_legendre(nodes)
    edges = np.linspace(a, b, intervals + 1)
    h = np.diff(edges)
    x = (edges[:-1, None] + 0.5 * h[:, None] * (xg[None, :] + 1.0)).ravel()
    w = (0.5 * h[:, None] * wg[None, :]).ravel()
    return x, w


#: largest grid x basis size whose normalised-time Vandermonde matrix is kept (:func:`unit_grid`; 16 MB)
UNIT_GRID_MAX = 2_000_000


#: a grid's Vandermonde matrix is built with at least this many columns (:func:`unit_grid`)
UNIT_GRID_MIN_COLUMNS = 32


def unit_grid(n: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """``x = linspace(-1, 1, n)`` and ``legvander(x, p - 1)``: a uniform grid in normalised time
    ``x = 2 t / tf - 1`` and its Vandermonde matrix, the same for every tf (read-only). The times of the grid
    are ``min((x + 1) tf / 2, t_end)``, within an ulp of ``linspace(0, t_end, n)`` for ``t_end`` = tf less an ulp.

    One matrix of ``max(p, UNIT_GRID_MIN_COLUMNS)`` columns is built per grid size (the last few kept; ``p``
    columns when that would exceed :data:`UNIT_GRID_MAX` entries) and its
    first ``p`` columns returned (a Fortran-ordered view, as ``legvander``'s own result): column ``k`` of the
    recurrence does not depend on the degree, so the values are ``legvander(x, p - 1)``'s bit for bit, and the
    exact inversion's peak search (p = 12) and the limited designs (p = 20-24) share one matrix."""
    n, p = int(n), int(p)
    columns = max(p, UNIT_GRID_MIN_COLUMNS)
    x, V = _unit_grid(n, columns if n * columns <= UNIT_GRID_MAX else p)  # never more than UNIT_GRID_MAX entries
    return x, V[:, :p]


@lru_cache(maxsize=4)
def _unit_grid(n: int, columns: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.linspace(-1.0, 1.0, n)
    V = npleg.legvander(x, columns - 1)
    x.setflags(write=False)
    V.setflags(write=False)
    return x, V


#: the largest number of quadrature pieces (:attr:`InversionProgram.quadrature_intervals` caps there too)
_MAX_INTERVALS = 4000


def energy_intervals(needed: int) -> int:
    """The number of 16-node pieces on ``[0, 1]`` of :attr:`InversionProgram.energy_factor`: the smallest
    ``ceil(16 * 2**(k / 4))`` at least ``needed`` (at most 4000), so that the plans of a sweep over tf share a
    few node sets (each at least as fine as the program's own quadrature, whose error is below rounding)."""
    k = 0
    while True:
        n = int(np.ceil(16.0 * 2.0 ** (k / 4.0)))
        if n >= needed or n >= _MAX_INTERVALS:
            return min(n, _MAX_INTERVALS)
        k += 1


@lru_cache(maxsize=4)  # each nodes x p doubles (~1 MB on the paper's plant; at most 64 000 x p)
def _unit_energy_basis(intervals: int, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(u, sqrt(w), Q, R)``: the composite Gauss-Legendre nodes and root weights on ``[0, 1]``
    (:func:`composite_gauss_legendre`) and factors ``Q R = sqrt(w) legvander(2 u - 1, p - 1)``, ``Q`` with
    orthonormal columns: what the energy of every plan with these nodes and ``p`` shares, whatever its tf
    (read-only, the last few kept).

    The shifted Legendre polynomials are orthogonal on ``[0, 1]`` with ``int L_k^2 = 1 / (2k + 1)``, and the
    quadrature integrates their products exactly while ``2 (p - 1) <= 31`` per piece (to far below rounding
    on the >= 2p pieces used beyond), so ``R = diag(1 / sqrt(2k + 1))`` and ``Q`` is the scaled matrix itself;
    checked (``|Q^T Q - I| <= 64 p u``), else ``Q R`` is a Householder QR."""
    u, w = composite_gauss_legendre(0.0, 1.0, intervals)
    sw = np.sqrt(w)
    B = npleg.legvander(2.0 * u - 1.0, p - 1)
    B *= sw[:, None]  # in place: one matrix of nodes x p allocated (its pages are the build's cost), not three
    d = np.sqrt(2.0 * np.arange(p) + 1.0)
    if np.max(np.abs((B.T @ B) * np.outer(d, d) - np.eye(p))) <= 64 * p * np.finfo(float).eps:  # Q^T Q - I
        B *= d
        Q, R = B, np.diag(1.0 / d)
    else:
        Q, R = np.linalg.qr(B)
    for a in (u, sw, Q, R):
        a.setflags(write=False)
    return u, sw, Q, R


def legendre_endpoint_derivatives(p: int) -> tuple[np.ndarray, np.ndarray]:
    """``L_k^(m)(0)`` and ``L_k^(m)(1)`` of the shifted Legendre polynomials, shape (p, p) [m, k].

    Closed form: ``L_k^(m)(1) = (k+m)! / (m! (k-m)!)`` and ``L_k^(m)(0) = (-1)^(k+m) L_k^(m)(1)``.
    Computed once per ``p`` (fresh copies are returned).
    """
    e0, e1 = _endpoint_derivatives(p)
    return e0.copy(), e1.copy()


@lru_cache(maxsize=64)
def _endpoint_derivatives(p: int) -> tuple[np.ndarray, np.ndarray]:
    at1 = np.zeros((p, p))
    for k in range(p):
        for m in range(k + 1):
            at1[m, k] = factorial(k + m) / (factorial(m) * factorial(k - m))
    sign = np.array([[(-1.0) ** (k + m) for k in range(p)] for m in range(p)])
    return sign * at1, at1


@lru_cache(maxsize=64)
def _legendre_derivative_powers(p: int) -> tuple[np.ndarray, ...]:
    """``legder(I_p, r, scl=2, axis=0)`` for r = 0..p-1: the derivatives in normalised time of each
    basis function as Legendre coefficients (integers, so exact in double while below 2**53).

    Depends on ``p`` only, so it is computed once per ``p`` (read-only arrays) instead of once per
    program; the entries are those ``legder`` returns, padded to ``p`` rows.
    """
    out = []
    dr = np.eye(p)
    for r in range(p):
        # legder(I, r) runs its one-derivative step r times on the same array: one step on the previous
        # order's result is the same arithmetic (bit for bit), in p steps instead of p (p - 1) / 2
        if r:
            dr = _legder_step(dr, 2.0)
        d = np.zeros((p, p))
        d[: dr.shape[0]] = dr
        d.setflags(write=False)
        out.append(d)
    return tuple(out)


def _legder_step(c: np.ndarray, scl: float) -> np.ndarray:
    """``legder(c, 1, scl, axis=0)`` of a 2-D ``c`` with at least 2 rows, bit for bit, in whole-array operations.

    ``legder`` scales ``c``, then for ``j = n .. 3`` sets ``der[j - 1] = (2j - 1) c[j]`` and adds ``c[j]`` into
    ``c[j - 2]`` (``n`` = rows - 1), then ``der[1] = 3 c[2]``, ``der[0] = c[1]``: each row of one parity from
    ``n`` or ``n - 1`` down to 1 becomes the running sum of those above it, added in the same order as a
    cumulative sum of the reversed rows (sequential; ``a + b == b + a`` exactly), and ``der[i] = (2i + 1) c[i + 1]``
    of those sums (``1 * x == x``)."""
    c = c * scl
    n = c.shape[0] - 1
    for top in (n, n - 1):
        if top >= 1:
            c[top:0:-2] = np.cumsum(c[top:0:-2], axis=0)
    return np.arange(1, 2 * n, 2, dtype=float)[:, None] * c[1:]


def _legval(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The Legendre series ``sum c_k P_k(x)`` (Clenshaw, as ``numpy.polynomial.legendre.legval`` does),
    with the recurrence's scalars folded and the array operations in place: about half the passes
    over ``x`` for the long grids of the peak search and the verification (same recurrence, so the
    same values to the rounding of the folded scalars)."""
    c = np.asarray(c, float)
    if c.size <= 2:
        return npleg.legval(x, c)
    nd = c.size
    c0 = np.full(x.shape, c[-2])
    c1 = np.full(x.shape, c[-1])
    tmp = np.empty(x.shape)
    for i in range(3, c.size + 1):
        nd -= 1
        np.copyto(tmp, c0)
        np.multiply(c1, -(nd - 1) / nd, out=c0)
        c0 += c[-i]
        c1 *= x
        c1 *= (2 * nd - 1) / nd
        c1 += tmp
    c1 *= x
    c1 += c0
    return c1


def _add_modes(P: np.ndarray, p: np.ndarray, modes) -> None:
    """``P += Re(E W)``, ``p += Re(E w)`` in place for modes ``(E column, W row, w)`` (real arithmetic)."""
    if not modes:
        return
    E = np.column_stack([m[0] for m in modes])
    W = np.array([m[1] for m in modes], dtype=complex)
    w = np.array([m[2] for m in modes], dtype=complex)
    P += E.real @ W.real - E.imag @ W.imag
    p += E.real @ w.real - E.imag @ w.imag


@dataclass(frozen=True)
class _ZeroData:
    z: complex
    dN: complex
    F: np.ndarray  # Form I transform row (complex, length p)
    Stf: np.ndarray  # series at tf: sum_m y^(m)(tf) z^(-m-1), per basis function
    Dz: complex | None = None  # D(z) (plant.D(z), kept: the forms' rows and torques use it many times)


class InversionProgram:
    """Linear description of one stable-inversion problem (built once, immutable).

    Parameters
    ----------
    spec : InversionSpec

    Attributes
    ----------
    p : int
        Number of coefficients.
    A_eq : ndarray, shape (n_eq, p)
        Boundary and cancellation conditions on ``c`` (rows scaled to unit max-norm).
    b_eq : ndarray, shape (n_eq,)
    row_labels : list of str
        What each row of ``A_eq`` is.
    """

    def __init__(self, spec: InversionSpec):
        self.spec = spec
        self.plant = spec.plant
        self.plan = spec.plan
        self.tf = spec.plan.tf
        self.yf = spec.plan.yf
        self.p = spec.p
        self.form = spec.plan.cancellation
        p, tf = self.p, self.tf
        e0, e1 = legendre_endpoint_derivatives(p)
        scale = tf ** -np.arange(p, dtype=float)
        self.D0 = e0 * scale[:, None]  # y^(m)(0) per unit c_k  [m, k]
        self.D1 = e1 * scale[:, None]  # y^(m)(tf)
        self._build_zero_data()
        self._build_constraints()

    # ------------------------------------------------------------------ zeros
    def _build_zero_data(self):
        pl = self.plant
        p = self.p
        self.zero_data: list[_ZeroData] = []
        dN = pl.dN(pl.zeros)  # N'(z) at every zero in one evaluation
        powers = np.arange(p) + 1.0
        for z, dNz in zip(pl.zeros, dN):
            Dz = pl.D(complex(z))  # the value every pl.D(zd.z) below computed again
            Dle = self._d_partial(z, Dz)
            zinv = z ** -powers
            F = (self.D0 * (zinv * Dle)[:, None]).sum(axis=0)
            Stf = (self.D1 * zinv[:, None]).sum(axis=0)
            self.zero_data.append(_ZeroData(z=complex(z), dN=complex(dNz), F=F, Stf=Stf, Dz=Dz))

    def _cancel_rows(self, zd: _ZeroData) -> tuple[np.ndarray, complex]:
        """Complex cancellation row and its yf-coefficient for one cancelled zero.

        Terms in ``y^(m)(0)`` with ``m < n_initial`` are left out of the series: the initial
        conditions make them vanish, and keeping them (they are the largest) only spoils the
        scaling of the row. The system is the same in exact arithmetic.
        """
        z, tf = zd.z, self.tf
        m = np.arange(self.p)
        keep = (m >= self.plan.n_initial)[:, None]
        if self.form == "laplace":
            return self._series_row(zd, keep), 0.0
        if self.form == "printed":
            fact = np.array([float(factorial(k)) for k in m])
            return (np.where(keep, self.D0, 0.0) / fact[:, None] * (z ** -(m + 1.0))[:, None]).sum(axis=0), 0.0
        # finite: F(z) + e^{-z tf} G(z) = 0 with G = D(z) [yf/z - Stf]
        Dz = zd.Dz
        ez = np.exp(-z * tf)
        if abs(z * tf) > 2.0 * self.p:
            return self._series_row(zd, keep) - Dz * ez * zd.Stf, Dz * ez / z
        # small |z tf|: the two series cancel; integrate int_0^tf y e^{-zt} dt by quadrature instead
        x, w = composite_gauss_legendre(0.0, 1.0, intervals=max(4, int(np.ceil(abs(z * tf)))), nodes=24)
        V = npleg.legvander(2 * x - 1, self.p - 1)
        fin = tf * (V * (w * np.exp(-z * tf * x))[:, None]).sum(axis=0)
        d_gt = Dz - self._d_partial(z, Dz)  # D_{>m}(z): the initial-condition terms (0 at rest)
        ic0 = (self.D0 * (z ** -(np.arange(self.p) + 1.0) * d_gt)[:, None]).sum(axis=0)
        return Dz * fin - ic0, Dz * ez / z

    def _d_partial(self, z, Dz=None) -> np.ndarray:
        """``D_{<=m}(z)`` for m = 0..p-1 (initial conditions "torque"), or ``D(z)`` for all m ("rest").

        With the torque's initial conditions imposed (``tau^(i)(0) = 0``) the transform of
        ``D(d/dt) y`` carries the initial-condition terms of ``y``: ``D(z) Y(z) - IC(z)``, whose
        coefficient of ``y^(m)(0) z^(-m-1)`` is ``D_{<=m}(z)``. With the plant at rest the relation
        is ``N T = D Y`` exactly and the coefficient is ``D(z)`` (``Dz`` when given: ``plant.D(z)``).
        """
        d_low = self.plant.den[::-1]
        if self.plan.initial_conditions == "rest":
            return np.full(self.p, np.polyval(self.plant.den, z) if Dz is None else Dz, dtype=complex)
        partial = np.cumsum(d_low * z ** np.arange(d_low.size))
        return partial[np.minimum(np.arange(self.p), d_low.size - 1)].astype(complex)

    def _series_row(self, zd: _ZeroData, keep) -> np.ndarray:
        """Form I transform row restricted to the derivative orders in ``keep``."""
        z = zd.z
        Dle = self._d_partial(z, zd.Dz)
        zinv = z ** -(np.arange(self.p) + 1.0)
        return (np.where(keep, self.D0, 0.0) * (zinv * Dle)[:, None]).sum(axis=0)

    @cached_property
    def cancelled(self) -> list[_ZeroData]:
        return [zd for zd in self.zero_data if zd.z.real >= 0]

    @cached_property
    def stable(self) -> list[_ZeroData]:
        return [zd for zd in self.zero_data if zd.z.real < 0]

    # ------------------------------------------------------------ constraints
    def _build_constraints(self):
        rows, rhs, labels = [], [], []
        for i in range(self.plan.n_initial):
            rows.append(self.D0[i])
            rhs.append(0.0)
            labels.append(f"y^({i})(0) = 0")
        rows.append(self.D1[0])
        rhs.append(self.yf)
        labels.append("y(tf) = yf")
        for i in range(1, self.plan.n_final):
            rows.append(self.D1[i])
            rhs.append(0.0)
            labels.append(f"y^({i})(tf) = 0")
        #: one (zero, row, coefficient of yf) per cancelled zero (one of each conjugate pair): row @ c + coef * yf = 0
        self.cancellation_rows = []
        for zd in self.cancelled:
            if zd.z.imag < 0:
                continue  # the conjugate's condition is the same
            r, ryf = self._cancel_rows(zd)
            self.cancellation_rows.append((zd, r, ryf))
            parts = [("", np.real)] if zd.z.imag == 0 else [("Re ", np.real), ("Im ", np.imag)]
            for tag, part in parts:
                rows.append(part(r))
                rhs.append(-part(ryf) * self.yf)
                labels.append(f"{tag}cancel z = {zd.z:.6g}")
        A = np.array(rows, dtype=float)
        b = np.array(rhs, dtype=float)
        s = np.max(np.abs(A), axis=1)
        s[s == 0] = 1.0
        self.A_eq = A / s[:, None]
        self.b_eq = b / s
        self.row_labels = labels

    @cached_property
    def conditions_condition(self) -> float:
        """2-norm condition number of the row-scaled conditions ``A_eq`` (1 when there are none), computed once."""
        return matrix_condition(self.A_eq)

    # ------------------------------------------------------------------ torque
    @cached_property
    def _tau_p_coeffs(self) -> np.ndarray:
        """Legendre coefficients of tau_p for each basis function, shape (p, p) [coef, k]."""
        p = self.p
        h = self.plant.inverse_taylor(p, self.tf)
        T = np.zeros((p, p))
        powers = _legendre_derivative_powers(p)
        for r in range(p):
            if h[r] == 0.0:
                continue
            T += h[r] * powers[r]
        return T

    def torque_matrix(self, t, bounded: bool = False, derivative: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, phi)`` with ``tau^(derivative)(t) = Phi @ c + phi * yf``; shapes (N, p) and (N,).

        For "laplace" and "printed" the torque is 0 after ``tf`` (the plan ends there; the
        torque is cut). For "finite" the exact tails after ``tf`` are included. For "printed"
        the divergent modes its conditions leave are part of the torque unless ``bounded``.
        The modes are added in real arithmetic, all of a region's in one product
        (``Re E Re W - Im E Im W``), never as an (N, p) complex array.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tf = self.tf
        k = derivative
        inside = t < tf
        after = ~inside
        Phi = np.zeros((t.size, self.p))
        phi = np.zeros(t.size)
        ti = t[inside]
        if ti.size:
            x = 2.0 * ti / tf - 1.0
            T = npleg.legder(self._tau_p_coeffs, k, scl=2.0 / tf, axis=0) if k else self._tau_p_coeffs
            P_in = npleg.legvander(x, T.shape[0] - 1) @ T
            p_in = np.zeros(ti.size)
            modes = []  # (z^k e^{z (t - t0)}, row over c, coefficient of yf)
            for zd in self.stable:
                modes.append((zd.z**k * np.exp(zd.z * ti), zd.F / zd.dN, 0.0))
            for zd in self.cancelled:
                if self.form == "printed" and not bounded:
                    modes.append((zd.z**k * np.exp(zd.z * ti), zd.F / zd.dN, 0.0))
                elif self.form == "finite":
                    Dz = zd.Dz
                    modes.append((zd.z**k * np.exp(zd.z * (ti - tf)), Dz * zd.Stf / zd.dN,  # -beta_z
                                  -Dz / (zd.z * zd.dN)))
            _add_modes(P_in, p_in, modes)
            if inside.all():
                Phi, phi = P_in, p_in
            else:
                Phi[inside], phi[inside] = P_in, p_in
        ta = t[after]
        if ta.size and self.form == "finite":
            pl = self.plant
            P_af = np.zeros((ta.size, self.p))
            p_af = np.full(ta.size, pl.den[-1] / pl.num[-1] if k == 0 else 0.0)
            modes = []
            for zd in self.stable:
                Dz = zd.Dz
                amp_c = zd.F / zd.dN * np.exp(zd.z * tf) - Dz * zd.Stf / zd.dN  # alpha e^{z tf} + beta
                modes.append((zd.z**k * np.exp(zd.z * (ta - tf)), amp_c, Dz / (zd.z * zd.dN)))
            _add_modes(P_af, p_af, modes)
            Phi[after], phi[after] = P_af, p_af
        return Phi, phi

    def torque(self, c, t, bounded: bool = False) -> np.ndarray:
        """The torque of coefficients ``c`` at times ``t`` (:class:`TorqueFunction`: ``c`` first, no matrix)."""
        return TorqueFunction(self, c, bounded)(np.atleast_1d(np.asarray(t, dtype=float)))

    def torque_values(self, c, t, derivative: int = 0, bounded: bool = False) -> np.ndarray:
        """``tau^(derivative)(t)`` for coefficients ``c`` (the values of :meth:`torque_matrix` times ``c``)."""
        return TorqueFunction(self, c, bounded, derivative)(np.atleast_1d(np.asarray(t, dtype=float)))

    def term_size(self, c) -> float:
        """Sum of the sizes of the torque's closed-form terms (Legendre coefficients of the
        polynomial part, amplitudes of the modes) [N m]: evaluating the torque loses
        log10(term_size / peak) digits to cancellation."""
        return TorqueFunction(self, c, bounded=True).term_size()

    def torque_function(self, c, bounded: bool = False) -> "TorqueFunction":
        """Fast closed-form evaluator of the torque for coefficients ``c``."""
        return TorqueFunction(self, c, bounded)

    def output(self, c, t, derivative: int = 0) -> np.ndarray:
        """Planned output (or its derivative) at times ``t``; held at ``yf`` after ``tf``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tt = np.clip(t, 0.0, self.tf)
        coef = npleg.legder(np.asarray(c, float), derivative, scl=2.0) if derivative else np.asarray(c, float)
        val = npleg.legval(2.0 * tt / self.tf - 1.0, coef) / self.tf**derivative
        if derivative == 0:
            return np.where(t > self.tf, self.yf, np.where(t < 0, 0.0, val))
        return np.where((t > self.tf) | (t < 0), 0.0, val)

    # ------------------------------------------------------------ quadrature
    @cached_property
    def tail_length(self) -> float:
        """Length after tf over which the stable tails are integrated (to e^-40)."""
        if self.form != "finite" or not self.stable:
            return 0.0
        return 40.0 / min(-zd.z.real for zd in self.stable)

    @cached_property
    def quadrature_intervals(self) -> int:
        """Number of 16-node Gauss-Legendre pieces on ``[0, tf]`` (:attr:`quadrature`)."""
        zmax = max([abs(zd.z) for zd in self.zero_data] + [1.0])
        return int(min(4000, max(16, np.ceil(self.tf * zmax / 2.0), 2 * self.p)))

    @cached_property
    def quadrature(self) -> tuple[np.ndarray, np.ndarray]:
        """Nodes and weights for ``int tau^2 dt`` over ``[0, tf]`` (plus the tails for "finite")."""
        x, w = composite_gauss_legendre(0.0, self.tf, self.quadrature_intervals)
        if self.tail_length:
            xt, wt = composite_gauss_legendre(self.tf, self.tf + self.tail_length, 64)
            x, w = np.concatenate([x, xt]), np.concatenate([w, wt])
        return x, w

    @cached_property
    def energy_operator(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, r)`` with ``int tau^2 dt = ||R c + r||^2``, R of shape (n_nodes, p).

        For "printed" the divergent modes are left out (their energy is astronomically large
        and does not depend smoothly on the plan): the objective is the bounded part's energy.
        """
        x, w = self.quadrature
        Phi, phi = self.torque_matrix(x, bounded=True)
        sw = np.sqrt(w)
        return Phi * sw[:, None], phi * sw * self.yf

    @cached_property
    def energy_factor(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(R, r)`` with ``||R c + r|| = ||R_q c + r_q||`` (``(R_q, r_q)`` = :attr:`energy_operator`, to rounding)
        in ``p + k`` rows, ``k`` the real columns of the stable modes; None for the finite form (its tails).

        The torque inside ``[0, tf)`` is ``B K c`` with ``B = [V, Re E, Im E]`` (``V`` the Legendre
        Vandermonde matrix, ``E = e^{z t}`` of the stable modes; a real ``z`` has no imaginary column) and
        ``K = [tau_p coefficients; Re W; -Im W]``, ``W = F / N'(z)``; with the quadrature in normalised time
        ``t = u tf``, ``sqrt(w) B = sqrt(tf) [sqrt(w_u) V, sqrt(w_u) E]``, whose polynomial block and its QR
        factors ``Q R_v`` do not depend on tf (:func:`_unit_energy_basis`, kept per node count and ``p``). Per tf
        only the modes' columns are projected out of ``Q`` (classical Gram-Schmidt, with a second pass when a
        column loses more than half its norm, ``C``) and their remainder factored (``R_e``):
        ``sqrt(w) B = sqrt(tf) [Q, Q_e] [[R_v, C], [0, R_e]]``, so ``R = sqrt(tf) [[R_v, C], [0, R_e]] K`` and
        ``r = 0`` (no term in ``yf`` inside ``[0, tf)``). Both factorisations are backward stable: ``R`` and the
        operator's own QR factor agree to ``O(u)`` of ``||R_q||``. Nodes: :func:`energy_intervals` of
        :attr:`quadrature_intervals` pieces.
        """
        if self.form == "finite":
            return None
        p, tf = self.p, self.tf
        u, sw, Q, Rv = _unit_energy_basis(energy_intervals(self.quadrature_intervals), p)
        cols, rows = [], []
        for zd in self.stable:  # as torque_matrix(bounded=True) inside [0, tf): the stable modes only
            W = zd.F / zd.dN
            if zd.z.imag == 0.0:
                cols.append(np.exp(zd.z.real * tf * u))
                rows.append(W.real)
            else:
                e = np.exp(zd.z * tf * u)
                cols += [e.real, e.imag]
                rows += [W.real, -W.imag]
        T = self._tau_p_coeffs
        if not cols:
            R = np.sqrt(tf) * (Rv @ T)
        else:
            Ew = sw[:, None] * np.column_stack(cols)
            norms2 = np.einsum("ij,ij->j", Ew, Ew)  # squared column norms (only compared below)
            C = Q.T @ Ew
            Ew -= Q @ C
            if np.any(np.einsum("ij,ij->j", Ew, Ew) < 0.25 * norms2):
                # much of a column was in the polynomials' span: project once more ("twice is enough"; one
                # pass already leaves only O(u) of the span when a column keeps half its norm or more)
                C2 = Q.T @ Ew
                Ew -= Q @ C2
                C += C2
            Re = np.linalg.qr(Ew, mode="r")
            Km = np.array(rows)
            R = np.sqrt(tf) * np.vstack([Rv @ T + C @ Km, Re @ Km])
        r = np.zeros(R.shape[0])
        for a in (R, r):  # cached on the program, which every design on a cached plan shares
            a.setflags(write=False)
        return R, r

    # ---------------------------------------------------------------- reports
    def polish(self, c, digits: int = 60, steps: int = 2) -> np.ndarray:
        """The coefficients with their conditions re-imposed in exact arithmetic, rounded to double.

        The solvers meet ``A_eq c = b_eq`` to round-off *of the row-scaled system*; the highest
        derivatives at the ends amplify that (``L_k^(m)(1)`` grows like ``k^(2m)``), so the
        doubles of a solve with ``p = 20`` can miss ``y^(5)(tf) tf^5`` by ~1e-6 ``|yf|``. Here the
        residual of every boundary and cancellation condition is computed in ``digits``-digit
        arithmetic (mpmath; the zeros refined by Newton on the written ``num``, the conditions
        in their full Form I / Form II transforms) and removed by minimum-norm corrections
        (``steps`` of iterative refinement; the correction is solved in double, to ``cond(A) u``
        relative, so two steps leave ~``(cond(A) u)^2`` of the residual). Only the final rounding
        to double remains: each condition then holds to ``u sum_j |w_j c_j|``, ``w_j`` the
        condition on basis function ``j``. The change is of the solver's own round-off.
        """
        import mpmath as mp

        c = np.asarray(c, float)
        p, tf, yf = self.p, self.tf, self.yf
        pl = self.plant
        with mp.workdps(digits):
            T, Y = mp.mpf(tf), mp.mpf(yf)
            fact = [mp.factorial(k) for k in range(2 * p)]
            # L_k^(m)(1) = (k+m)! / (m! (k-m)!), L_k^(m)(0) = (-1)^(k+m) L_k^(m)(1); per second: / tf^m
            at1 = [[fact[k + m] / (fact[m] * fact[k - m]) / T**m if k >= m else mp.mpf(0) for k in range(p)]
                   for m in range(p)]
            at0 = [[(-1) ** (k + m) * at1[m][k] for k in range(p)] for m in range(p)]
            rows, rhs = [], []
            for i in range(self.plan.n_initial):
                rows.append(at0[i]), rhs.append(mp.mpf(0))
            for i in range(self.plan.n_final):
                rows.append(at1[i]), rhs.append(Y if i == 0 else mp.mpf(0))
            num = [mp.mpf(float(v)) for v in pl.num[::-1]]  # ascending powers
            dnum = [i * v for i, v in enumerate(num)][1:]
            den_low = [mp.mpf(float(v)) for v in pl.den[::-1]]
            for zd, _, _ in self.cancellation_rows:
                z = mp.mpc(zd.z)
                for _ in range(8):  # Newton on the written num
                    z -= mp.polyval(num, z, asc=True) / mp.polyval(dnum, z, asc=True)
                Dz = sum(d * z**i for i, d in enumerate(den_low))
                if self.plan.initial_conditions == "rest":
                    Dm = [Dz] * p
                else:
                    Dm = [sum(d * z**i for i, d in enumerate(den_low) if i <= m) for m in range(p)]
                if self.form == "printed":
                    row = [sum(at0[m][k] / fact[m] / z ** (m + 1) for m in range(self.plan.n_initial, p))
                           for k in range(p)]
                    ryf = mp.mpc(0)
                else:
                    row = [sum(at0[m][k] * Dm[m] / z ** (m + 1) for m in range(p)) for k in range(p)]
                    ryf = mp.mpc(0)
                    if self.form == "finite":
                        e = mp.exp(-z * T)
                        row = [row[k] - Dz * e * sum(at1[m][k] / z ** (m + 1) for m in range(p)) for k in range(p)]
                        ryf = Dz * e / z
                parts = [mp.re] if zd.z.imag == 0 else [mp.re, mp.im]
                for part in parts:
                    rows.append([part(v) for v in row]), rhs.append(-part(ryf) * Y)
            A = mp.matrix(rows)
            b = mp.matrix(rhs)
            scale = np.array([float(max(abs(v) for v in r)) or 1.0 for r in rows])
            As = np.array([[float(v) for v in r] for r in rows]) / scale[:, None]
            x = mp.matrix([mp.mpf(float(v)) for v in c])
            for _ in range(steps):
                res = b - A * x
                rs = np.array([float(v) for v in res]) / scale
                dx = np.linalg.lstsq(As, rs, rcond=None)[0]
                x = x + mp.matrix([mp.mpf(float(v)) for v in dx])
            return np.array([float(v) for v in x])

    def monomial_coefficients(self, c) -> np.ndarray:
        """``a_1..a_p`` of ``y_d(t) = sum a_i t^(i-1)``, t in seconds."""
        fact = np.array([float(factorial(m)) for m in range(self.p)])
        return (self.D0 @ np.asarray(c, float)) / fact

    def cancellation_amplitudes(self, c) -> np.ndarray:
        """Amplitude of each divergent mode ``e^{z t}``, Re z >= 0, left by ``c`` (one per pair).

        "laplace"/"printed": ``|alpha_z|``, the mode from ``t = 0`` (computed with the exact Form I
        transform, so "printed" shows what its conditions leave); "finite": ``|alpha_z e^{z tf} +
        beta_z|`` expressed at ``t = 0``: the mismatch between the torque's initial conditions and
        the mode anchored at ``tf`` (``(F(z) + e^{-z tf} G(z)) / N'(z)``, the imposed condition).
        """
        c = np.asarray(c, float)
        out = []
        for zd, r, ryf in self.cancellation_rows:
            if self.form == "finite":
                val = (r @ c + ryf * self.yf) / zd.dN
            else:
                val = (zd.F @ c) / zd.dN
            out.append(abs(val))
        return np.array(out)


class TorqueFunction:
    """Fast evaluation of one plan's torque, from its closed form (polynomial + exponentials).

    ``tau(t)`` on ``[0, tf)``: a Legendre series in ``2 t/tf - 1`` plus modes ``A e^{z (t - t0)}``;
    after ``tf``: a constant plus modes (the finite form's tails), or 0.
    """

    def __init__(self, prog: InversionProgram, c, bounded: bool = False, derivative: int = 0):
        c = np.asarray(c, float)
        k = derivative
        self.tf = prog.tf
        T = prog._tau_p_coeffs
        self.poly = (npleg.legder(T, k, scl=2.0 / prog.tf, axis=0) if k else T) @ c
        inside, after = [], []
        for zd in prog.stable:
            inside.append((zd.z, complex(zd.z**k * (zd.F @ c / zd.dN)) if k else complex(zd.F @ c / zd.dN), 0.0))
        for zd in prog.cancelled:
            if prog.form == "printed" and not bounded:
                inside.append((zd.z, complex(zd.z**k * (zd.F @ c / zd.dN)) if k else complex(zd.F @ c / zd.dN), 0.0))
            elif prog.form == "finite":
                Dz = zd.Dz
                amp = (Dz * (zd.Stf @ c) - Dz * prog.yf / zd.z) / zd.dN
                inside.append((zd.z, complex(zd.z**k * amp) if k else complex(amp), prog.tf))
        self.const_after = 0.0
        if prog.form == "finite":
            pl = prog.plant
            self.const_after = float(pl.den[-1] / pl.num[-1] * prog.yf) if k == 0 else 0.0
            for zd in prog.stable:
                Dz = zd.Dz
                amp = zd.F @ c / zd.dN * np.exp(zd.z * prog.tf) - Dz * (zd.Stf @ c) / zd.dN + Dz * prog.yf / (zd.z * zd.dN)
                after.append((zd.z, complex(zd.z**k * amp) if k else complex(amp), prog.tf))
        self.inside, self.after = inside, after
        self.finite = prog.form == "finite"
        self._poly_list = [float(v) for v in self.poly]

    @staticmethod
    def _modes(val, modes, t):
        """``val += Re(a e^{z (t - t0)})`` per mode; a real exponential for a real ``z`` (its complex
        exponential has a zero imaginary part, so the real part is the same to the exponential's rounding)."""
        for z, a, t0 in modes:
            if z.imag == 0.0:
                val += a.real * np.exp(z.real * (t - t0))
            else:
                val += (a * np.exp(z * (t - t0))).real
        return val

    def term_size(self) -> float:
        """Sum of the sizes of the terms inside ``[0, tf)``: the Legendre coefficients of the polynomial part and
        the amplitudes of the modes (:meth:`InversionProgram.term_size`)."""
        return float(np.sum(np.abs(self.poly)) + sum(abs(a) for _, a, _ in self.inside))

    @staticmethod
    def _modes_together(vals, modes_of, t):
        """:meth:`_modes` for several functions whose modes have the same ``z`` and ``t0`` in the same order
        (the derivatives of one plan's torque): each exponential computed once, each sum the same, bit for bit."""
        for j, (z, _, t0) in enumerate(modes_of[0]):
            if z.imag == 0.0:
                e = np.exp(z.real * (t - t0))
                for val, modes in zip(vals, modes_of):
                    val += modes[j][1].real * e
            else:
                e = np.exp(z * (t - t0))
                for val, modes in zip(vals, modes_of):
                    val += (modes[j][1] * e).real
        return vals

    @staticmethod
    def on_grid_together(funcs, t: np.ndarray, V: np.ndarray) -> list:
        """``[f.on_grid(t, V) for f in funcs]`` for functions of one program (e.g. the torque and its rate of one
        plan), bit for bit, with each mode's exponential on the grid computed once for all of them."""
        f0 = funcs[0]
        same = all(len(f.inside) == len(f0.inside) and len(f.after) == len(f0.after) and f.tf == f0.tf
                   and f.finite == f0.finite
                   and all(a[0] == b[0] and a[2] == b[2] for a, b in zip(f.inside + f.after, f0.inside + f0.after))
                   for f in funcs)
        if not same:
            return [f.on_grid(t, V) for f in funcs]
        t = np.asarray(t, dtype=float)
        polys = []
        for f in funcs:
            poly = np.zeros(V.shape[1])
            poly[: f.poly.size] = f.poly
            polys.append(poly)
        m = t < f0.tf
        if m.all():
            return TorqueFunction._modes_together([V @ poly for poly in polys], [f.inside for f in funcs], t)
        outs = [np.zeros(t.shape) for _ in funcs]
        ti = t[m]
        if V.shape[0] == t.size:
            V = V[m]
        elif V.shape[0] != ti.size:
            raise ValueError(f"V has {V.shape[0]} rows: neither the grid's {t.size} nor its {ti.size} before tf")
        for out, val in zip(outs, TorqueFunction._modes_together([V @ poly for poly in polys],
                                                                 [f.inside for f in funcs], ti)):
            out[m] = val
        if f0.finite:
            ta = t[~m]
            vals = TorqueFunction._modes_together([np.full(ta.shape, f.const_after) for f in funcs],
                                                  [f.after for f in funcs], ta)
            for out, val in zip(outs, vals):
                out[~m] = val
        return outs

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        m = t < self.tf
        if m.all():
            return self._modes(_legval(2.0 * t / self.tf - 1.0, self.poly), self.inside, t)
        out = np.zeros(t.shape)
        ti = t[m]
        out[m] = self._modes(_legval(2.0 * ti / self.tf - 1.0, self.poly), self.inside, ti)
        if self.finite:
            ta = t[~m]
            out[~m] = self._modes(np.full(ta.shape, self.const_after), self.after, ta)
        return out

    def on_grid(self, t: np.ndarray, V: np.ndarray) -> np.ndarray:
        """The values at the times ``t`` given ``V = legvander(2 t / tf - 1, q)`` of those times, ``q + 1 >=
        len(poly)`` (a grid's Vandermonde matrix, built once by the caller for many coefficient vectors):
        the polynomial part is one product instead of a recurrence over the grid. ``V`` may instead hold only
        the rows of the times before tf (as many rows as those times, fewer than ``t``; a grid that runs past tf),
        used as ``V[t < tf]`` is (C-ordered as that copy, the same products bit for bit; Fortran-ordered, as
        ``legvander`` returns them, the same to the rounding of the products' summation order)."""
        t = np.asarray(t, dtype=float)
        poly = np.zeros(V.shape[1])
        poly[: self.poly.size] = self.poly
        m = t < self.tf
        if m.all():
            return self._modes(V @ poly, self.inside, t)
        out = np.zeros(t.shape)
        ti = t[m]
        if V.shape[0] == t.size:
            V = V[m]
        elif V.shape[0] != ti.size:
            raise ValueError(f"V has {V.shape[0]} rows: neither the grid's {t.size} nor its {ti.size} before tf")
        out[m] = self._modes(V @ poly, self.inside, ti)
        if self.finite:
            ta = t[~m]
            out[~m] = self._modes(np.full(ta.shape, self.const_after), self.after, ta)
        return out

    def scalar(self, t: float) -> float:
        """Scalar evaluation in plain Python floats (for ODE right-hand sides)."""
        if t < self.tf:
            x = 2.0 * t / self.tf - 1.0
            # Clenshaw recurrence for the Legendre series
            b1 = b2 = 0.0
            poly = self._poly_list
            for k in range(len(poly) - 1, 0, -1):
                b1, b2 = poly[k] + (2 * k + 1) / (k + 1) * x * b1 - (k + 1) / (k + 2) * b2, b1
            val = poly[0] + x * b1 - 0.5 * b2
            for z, a, t0 in self.inside:
                val += (a * cmath.exp(z * (t - t0))).real
            return val
        if not self.finite:
            return 0.0
        val = self.const_after
        for z, a, t0 in self.after:
            val += (a * cmath.exp(z * (t - t0))).real
        return val
