"""Stable inversion with a piecewise-polynomial (B-spline) output, ``basis = "spline"``.

The output is a clamped B-spline of degree ``d`` on ``n`` equal pieces of ``[0, tf]``
(``p = n + d`` coefficients). A piecewise polynomial is a sum of one-sided polynomials that start
at "events": ``t = 0`` (the initial derivatives), each interior knot (the jumps of the
derivatives there) and, for the finite form, ``tf`` (the output then held at ``yf``). The event
at ``kappa`` with jumps ``J^(m)`` excites each zero mode ``e^{z (t - kappa)}`` with amplitude

    A(z) = D_m(z) / N'(z) * sum_m J^(m) z^(-m-1)

(``D_m = D`` with the plant at rest; ``D_{<=m}`` at ``t = 0`` with the torque convention). The
torque is ``tau = sum_r h_r y^(r)`` piecewise (``h_r``: Taylor coefficients of ``D/N``) plus the
modes. A mode with ``Re z >= 0`` is cancelled by ``sum_events A e^{-z kappa} = 0``, and is written
anti-causally, ``-sum_{kappa > t} A e^{z (t - kappa)}``, which is bounded and exact under that
condition. The same interface as :class:`flexopt.inversion.program.InversionProgram`.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import BSpline, PPoly

from flexopt.errors import InvalidInputError
from flexopt.inversion.program import composite_gauss_legendre
from flexopt.inversion.backends import matrix_condition
from flexopt.inversion.spec import InversionSpec

__all__ = ["SplineProgram"]


@dataclass(frozen=True)
class _Zero:
    z: complex
    dN: complex
    Dz: complex


class SplineProgram:
    """Linear description of a spline-output stable-inversion problem (built once)."""

    def __init__(self, spec: InversionSpec):
        self.spec = spec
        self.plant, self.plan = spec.plant, spec.plan
        self.tf, self.yf, self.p = spec.plan.tf, spec.plan.yf, spec.p
        self.form = spec.plan.cancellation
        if self.form == "printed":
            raise InvalidInputError("inversion.cancellation", "the printed form is defined for the polynomial basis only")
        d = spec.plan.spline_degree
        self.degree = d
        self.pieces = self.p - d
        if self.pieces < 1:
            raise InvalidInputError("inversion.coefficients", f"a spline of degree {d} needs at least {d + 1} "
                                                              f"coefficients, got {self.p}")
        r = self.plant.relative_degree
        if d < r + 1:
            raise InvalidInputError("inversion.spline_degree", f"must be >= relative degree + 1 = {r + 1} for a "
                                                               f"continuous torque, got {d}")
        self.knots = np.linspace(0.0, 1.0, self.pieces + 1)  # normalised time
        self.t_knots = np.concatenate([np.zeros(d), self.knots, np.ones(d)])
        self._build_basis()
        self.zeros = [_Zero(complex(z), complex(self.plant.dN(z)), complex(self.plant.D(z))) for z in self.plant.zeros]
        self._build_events()
        self._build_constraints()

    # --------------------------------------------------------------- basis
    def _build_basis(self):
        d, p, tf = self.degree, self.p, self.tf
        # local power-basis coefficients per piece from the right-limit derivatives at each knot
        # (BSpline evaluates any degree; FITPACK's PPoly.from_spline is limited to degree <= 5)
        x = self.knots
        coef = np.zeros((d + 1, self.pieces, p))
        eye = np.eye(p)
        fact = np.array([float(np.prod(np.arange(1, m + 1))) for m in range(d + 1)])
        for j in range(p):
            bs = BSpline(self.t_knots, eye[j], d, extrapolate=False)
            for m in range(d + 1):
                coef[d - m, :, j] = bs(x[:-1], nu=m) / fact[m]
        self.pp = PPoly(coef, x, extrapolate=False)
        # derivative tables at the knots: left and right limits, per order m and basis j (in seconds)
        nk = self.pieces + 1
        self.right = np.zeros((nk, d + 1, p))  # y^(m)(kappa+)
        self.left = np.zeros((nk, d + 1, p))  # y^(m)(kappa-)
        c = coef  # c[k, i, j]: coefficient of (s - x_i)^(d-k)
        h = np.diff(self.pp.x)
        for i in range(self.pieces):
            for m in range(d + 1):
                # right limit at x_i: m! * coefficient of (s-x_i)^m
                self.right[i, m] = fact[m] * c[d - m, i]
                # left limit at x_{i+1}: derivative of the local polynomial at s - x_i = h_i
                powers = np.arange(d, -1, -1)  # exponent of each row
                w = np.array([np.prod(np.arange(e - m + 1, e + 1)) * h[i] ** (e - m) if e >= m else 0.0
                              for e in powers])
                self.left[i + 1, m] = w @ c[:, i]
        scale = tf ** -np.arange(d + 1, dtype=float)
        self.right *= scale[None, :, None]
        self.left *= scale[None, :, None]

    @cached_property
    def _h(self) -> np.ndarray:
        """Taylor coefficients of D(sigma/tf)/N(sigma/tf) (normalised time), orders 0..d."""
        return self.plant.inverse_taylor(self.degree + 1, self.tf)

    @cached_property
    def _tau_pp(self) -> PPoly:
        """tau_p = sum_r h_r y^(r) per basis function, as one PPoly in s with trailing axis p."""
        c = np.zeros_like(self.pp.c)
        for r, hr in enumerate(self._h):
            if hr == 0.0:
                continue
            dc = self.pp.derivative(r).c if r else self.pp.c
            c[r:] += hr * dc  # pad the derivative's coefficients on top
        return PPoly(c, self.pp.x, extrapolate=False)

    # --------------------------------------------------------------- events
    def _build_events(self):
        """Events: (time [s], jumps J[m, j] for the coefficients, jumps for yf, is_t0)."""
        d, tf = self.degree, self.tf
        ev = [(0.0, self.right[0].copy(), np.zeros(d + 1), True)]
        for i in range(1, self.pieces):
            ev.append((self.knots[i] * tf, self.right[i] - self.left[i], np.zeros(d + 1), False))
        if self.form == "finite":
            J = -self.left[-1].copy()
            Jy = np.zeros(d + 1)
            Jy[0] = 1.0
            ev.append((tf, J, Jy, False))
        self.events = ev

    def _d_factor(self, zr: _Zero, is_t0: bool) -> np.ndarray:
        """D_m(z) per derivative order m (torque convention at t = 0: partial sums)."""
        m = np.arange(self.degree + 1)
        if not is_t0 or self.plan.initial_conditions == "rest":
            return np.full(m.size, zr.Dz)
        d_low = self.plant.den[::-1]
        partial = np.cumsum(d_low * zr.z ** np.arange(d_low.size))
        return np.array([partial[min(k, d_low.size - 1)] for k in m])

    def _amplitudes(self, zr: _Zero, keep_initial: bool = True):
        """Per event: (kappa, amplitude row over c, amplitude per unit yf)."""
        m = np.arange(self.degree + 1)
        zinv = zr.z ** -(m + 1.0)
        out = []
        for kappa, J, Jy, is_t0 in self.events:
            w = self._d_factor(zr, is_t0) * zinv / zr.dN
            if is_t0 and not keep_initial:
                w = np.where(m >= self.plan.n_initial, w, 0.0)
            out.append((kappa, w @ J, complex(w @ Jy)))
        return out

    @cached_property
    def cancelled(self):
        return [zr for zr in self.zeros if zr.z.real >= 0]

    @cached_property
    def stable(self):
        return [zr for zr in self.zeros if zr.z.real < 0]

    # --------------------------------------------------------------- constraints
    def _build_constraints(self):
        rows, rhs, labels = [], [], []
        for i in range(self.plan.n_initial):
            rows.append(self.right[0, i])
            rhs.append(0.0)
            labels.append(f"y^({i})(0) = 0")
        rows.append(self.left[-1, 0])
        rhs.append(self.yf)
        labels.append("y(tf) = yf")
        for i in range(1, self.plan.n_final):
            rows.append(self.left[-1, i])
            rhs.append(0.0)
            labels.append(f"y^({i})(tf) = 0")
        #: one (zero, row, coefficient of yf) per cancelled zero (one of each conjugate pair): row @ c + coef * yf = 0
        self.cancellation_rows = []
        for zr in self.cancelled:
            if zr.z.imag < 0:
                continue
            row = np.zeros(self.p, complex)
            ryf = 0.0 + 0.0j
            for kappa, a, ay in self._amplitudes(zr, keep_initial=False):
                e = cmath.exp(-zr.z * kappa)
                row += a * e
                ryf += ay * e
            self.cancellation_rows.append((zr, row, ryf))
            parts = [("", np.real)] if zr.z.imag == 0 else [("Re ", np.real), ("Im ", np.imag)]
            for tag, part in parts:
                rows.append(part(row))
                rhs.append(-part(ryf) * self.yf)
                labels.append(f"{tag}cancel z = {zr.z:.6g}")
        A = np.array(rows, float)
        b = np.array(rhs, float)
        s = np.max(np.abs(A), axis=1)
        s[s == 0] = 1.0
        self.A_eq, self.b_eq, self.row_labels = A / s[:, None], b / s, labels

    @cached_property
    def conditions_condition(self) -> float:
        """2-norm condition number of the row-scaled conditions ``A_eq`` (1 when there are none), computed once."""
        return matrix_condition(self.A_eq)

    # --------------------------------------------------------------- evaluation
    def torque_matrix(self, t, bounded: bool = False, derivative: int = 0):
        """``(Phi, phi)``: ``tau^(derivative)(t) = Phi @ c + phi * yf``, shapes (N, p), (N,)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tf, k = self.tf, derivative
        Phi = np.zeros((t.size, self.p), complex)
        phi = np.zeros(t.size, complex)
        inside = t < tf
        s = np.clip(t[inside] / tf, 0.0, 1.0)
        if s.size:
            pp = self._tau_pp.derivative(k) if k else self._tau_pp
            Phi[inside] = np.nan_to_num(pp(s)) / tf**k
        if self.form == "finite" and k == 0:
            phi[~inside] += self.plant.den[-1] / self.plant.num[-1]
        elif self.form != "finite":
            Phi[~inside] = 0.0  # the torque is cut at tf
        for zr, causal in [(zr, True) for zr in self.stable] + [(zr, False) for zr in self.cancelled]:
            amps = self._amplitudes(zr)
            kap = np.array([a[0] for a in amps])
            Arow = np.array([a[1] for a in amps])  # (events, p)
            Ayf = np.array([a[2] for a in amps])
            dt_ = t[:, None] - kap[None, :]
            if causal:  # stable modes start at their event (and stop at tf when the torque is cut)
                on = dt_ >= 0
                if self.form != "finite":
                    on &= inside[:, None]
                sign = 1.0
            else:  # cancelled modes, written anti-causally: bounded
                on = (dt_ < 0) & (t[:, None] >= 0)
                sign = -1.0
            E = np.exp(np.where(on, zr.z * dt_, -np.inf)) * (sign * zr.z**k)
            Phi += E @ Arow
            phi += E @ Ayf
        return Phi.real, phi.real

    def torque(self, c, t, bounded: bool = False) -> np.ndarray:
        Phi, phi = self.torque_matrix(t, bounded)
        return Phi @ c + phi * self.yf

    def torque_values(self, c, t, derivative: int = 0, bounded: bool = False) -> np.ndarray:
        """``tau^(derivative)(t)`` for coefficients ``c`` (:meth:`torque_matrix` times ``c``)."""
        Phi, phi = self.torque_matrix(t, bounded, derivative)
        return Phi @ np.asarray(c, float) + phi * self.yf

    def term_size(self, c) -> float:
        """Sum of the sizes of the torque's closed-form terms [N m] (largest piece's local
        polynomial plus every mode amplitude), as for the polynomial program."""
        c = np.asarray(c, float)
        poly = float(np.max(np.sum(np.abs(self._tau_pp.c @ c), axis=0)))
        modes = sum(abs(a @ c + ay * self.yf) for zr in self.zeros for _, a, ay in self._amplitudes(zr))
        return poly + float(modes)

    def torque_function(self, c, bounded: bool = False):
        c = np.asarray(c, float)

        class _F:
            def __call__(_, t):
                return self.torque(c, np.asarray(t, float).ravel()).reshape(np.shape(t))

            def scalar(_, t):
                return float(self.torque(c, np.array([t]))[0])

        return _F()

    def output(self, c, t, derivative: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s = np.clip(t / self.tf, 0.0, 1.0)
        pp = self.pp.derivative(derivative) if derivative else self.pp
        val = np.nan_to_num(pp(s)) @ np.asarray(c, float) / self.tf**derivative
        if derivative == 0:
            return np.where(t > self.tf, self.yf, np.where(t < 0, 0.0, val))
        return np.where((t > self.tf) | (t < 0), 0.0, val)

    @cached_property
    def tail_length(self) -> float:
        if self.form != "finite" or not self.stable:
            return 0.0
        return 40.0 / min(-zr.z.real for zr in self.stable)

    @cached_property
    def quadrature(self):
        zmax = max([abs(zr.z) for zr in self.zeros] + [1.0])
        per = max(2, int(np.ceil(self.tf / self.pieces * zmax / 2.0)))
        xs, ws = [], []
        edges = self.knots * self.tf
        for a, b in zip(edges[:-1], edges[1:]):
            x, w = composite_gauss_legendre(a, b, per)
            xs.append(x), ws.append(w)
        if self.tail_length:
            x, w = composite_gauss_legendre(self.tf, self.tf + self.tail_length, 64)
            xs.append(x), ws.append(w)
        return np.concatenate(xs), np.concatenate(ws)

    @cached_property
    def energy_operator(self):
        x, w = self.quadrature
        Phi, phi = self.torque_matrix(x)
        sw = np.sqrt(w)
        return Phi * sw[:, None], phi * sw * self.yf

    def polish(self, c) -> np.ndarray:
        """The coefficients with the boundary conditions made exact.

        On a clamped B-spline ``y^(k)(0)`` depends only on ``c_0..c_k`` and ``y^(k)(tf)`` only on
        the last ``k + 1`` coefficients, so ``y^(k)(0) = 0`` for ``k < n_initial`` and ``y(tf) =
        yf``, ``y^(k)(tf) = 0`` for ``k < n_final`` are exactly ``c_0 = .. = c_{n_initial-1} = 0``
        and the last ``n_final`` coefficients ``= yf``. The solvers meet them to round-off of the
        scaled rows only, which the derivative scale ``(degree pieces / tf)^k`` amplifies (1e-5
        ``|yf|`` in ``y^(5)(tf) tf^5`` for 33 pieces of degree 7); written exactly, the end
        derivatives vanish exactly in any arithmetic. The change is of the solver's round-off.
        """
        c = np.asarray(c, float).copy()
        d = self.degree
        c[:min(self.plan.n_initial, d + 1)] = 0.0
        c[self.p - min(self.plan.n_final, d + 1):] = self.yf
        return c

    def monomial_coefficients(self, c):
        """Not defined for a spline: returns the B-spline coefficients (see ``knots``)."""
        return np.asarray(c, float).copy()

    def cancellation_amplitudes(self, c) -> np.ndarray:
        c = np.asarray(c, float)
        return np.array([abs(row @ c + ryf * self.yf) for _, row, ryf in self.cancellation_rows])
