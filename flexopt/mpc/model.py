"""The MPC's prediction model in error coordinates, on a fine time grid.

With the gain schedule ``Pi(v), Gamma(v)`` of the regulator equations (27) (``v Pi S = A Pi + B Gamma``,
``C Pi + D Gamma = Q``) and the inner law ``u = K x + L(gamma_dot) omega(gamma)``,
``L = Gamma - K Pi``, the error state ``xt = x - Pi(gamma_dot) omega(gamma)`` obeys exactly::

    xt' = (A + B K) xt - Pi'(gamma_dot) omega(gamma) gamma_ddot
    u   = K xt + Gamma(gamma_dot) omega(gamma)
    e   = y - y_d(gamma) = (C + D K) xt

so the large, nearly cancelling terms of ``u = K x + L omega`` (``|L omega|`` reaches ~60 N m for a
0.2 N m torque) never appear: the forcing ``w = Pi' omega`` is multiplied by ``gamma_ddot`` and vanishes
at constant speed. On the prediction grid ``tau_j = j Ts / subdivisions`` (``j = 0 .. n_f``):

* ``gamma_j = gamma_k + gamma_dot_k tau_j + (G_gamma a)_j`` and ``gamma_dot_j = gamma_dot_k + (G_v a)_j``
  exactly (``a`` the path accelerations held over each MPC sample);
* ``xt_{j+1} = Phi xt_j - alpha_j r_j`` with ``r_j = H_00 w_j + H_01 w_{j+1} + dt (H_10 w'_j + H_11 w'_{j+1})``:
  exact discretisation of ``A + B K`` with ``w`` a cubic Hermite interpolant on each interval
  (``w' = Pi'' omega alpha_j + Pi' S omega gamma_dot``, one-sided with the interval's acceleration
  ``alpha_j``). A first-order hold is not enough near ``vmax``, where ``Pi'`` changes fast at full
  acceleration (``benchmarks/README.md``); the cubic hold is ``O(dt^4)``. The loop has a pole near
  -416 rad/s, so no fixed-step integrator; the sums over ``j`` are one product with a constant
  block-Toeplitz matrix;
* ``omega(gamma_j) = E(gamma_j - gamma_k) omega(gamma_k)`` with ``E(d) = expm(S d)`` a Chebyshev series
  in ``d`` fitted once on the reachable range (~1e-14; kept in ``omega_fit_error``);
* ``Pi, Gamma`` and their first three speed derivatives from the exact rational form
  ``P(v) / d(v)`` of :class:`~flexopt.pathfollow.schedule.RationalSchedule` (11 + 9 Chebyshev
  terms for the arm and path (29); a plain Chebyshev schedule, as :class:`GainSchedule`, is accepted
  too, with ``d = 1``).

:meth:`PredictionModel.linearise` runs the compiled kernel of :mod:`flexopt.mpc.kernels` (the
state recursion instead of the block-Toeplitz product); :meth:`PredictionModel.linearise_numpy` is
the vectorised numpy reference it is tested against.

Jacobians with respect to ``a`` are exact (the fast form's SQP converges to the reference form's
solution). Arrays use the prediction-point index along the first axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from flexopt import chebyshev
from flexopt.evaluate.observer import with_lag, zoh
from flexopt.mpc.kernels import KERNEL_AVAILABLE, linearise_fused_kernel, linearise_kernel
from flexopt.mpc.spec import MPCSpec
from flexopt.pathfollow.exosystem import Exosystem
from flexopt.pathfollow.schedule import GainSchedule, RationalSchedule

__all__ = ["PredictionModel", "Linearisation", "Prediction", "PathTerms", "LagCorrection"]

#: trailing Chebyshev coefficients of ``[Pi; Gamma]`` below this fraction of the largest are dropped
SCHEDULE_TRUNCATION = 1e-11


def _fit_expm(S: np.ndarray, lo: float, hi: float, tol: float = 1e-14, max_terms: int = 256):
    """Chebyshev coefficients ``M_k`` (shape (n, q, q)) with ``expm(S d) ~ sum_k T_k(s(d)) M_k`` on ``[lo, hi]``.

    Returns the coefficients and the largest error against :func:`scipy.linalg.expm` on a
    validation grid of 101 points, relative to ``max(1, |expm|)``.
    """
    checks = np.linspace(lo, hi, 101)
    ref = np.array([expm(S * d) for d in checks])
    n = 16
    while True:
        c = chebyshev.truncate(chebyshev.fit(lambda d: expm(S * d), (lo, hi), n), 1e-17)
        err = float(np.max(np.abs(chebyshev.evaluate(c, (lo, hi), checks) - ref) / np.maximum(1.0, np.abs(ref))))
        if err <= tol or 2 * n > max_terms:
            return c, err
        n *= 2


@dataclass(frozen=True)
class PathTerms:
    """Path terms at the prediction points ``j = 0 .. n_f`` for one plan (shapes (n_f + 1,) or (n_f + 1, n)).

    ``dgamma = gamma_j - gamma_k``, ``gamma_dot``; ``omega`` (q columns), ``h = Gamma omega`` (the
    steady-state torque), ``h_gamma = Gamma S omega``, ``h_v = Gamma' omega``; the forcing
    ``w = Pi' omega`` (n columns) and its derivatives ``w_v = Pi'' omega``, ``w_gamma = Pi' S omega``,
    ``w_vv = Pi''' omega``, ``w_vg = Pi'' S omega``, ``w_gg = Pi' S^2 omega`` (None when not asked for).
    """

    dgamma: np.ndarray
    gamma_dot: np.ndarray
    omega: np.ndarray
    h: np.ndarray
    h_gamma: np.ndarray
    h_v: np.ndarray
    w: np.ndarray
    w_v: np.ndarray
    w_gamma: np.ndarray
    w_vv: np.ndarray = None
    w_vg: np.ndarray = None
    w_gg: np.ndarray = None


@dataclass(frozen=True)
class Linearisation:
    """Torque and path error along a plan at prediction points ``j = 1 .. n_f`` and their Jacobians.

    ``u`` (shape (n_f,)) [N m], ``du_da`` (shape (n_f, N)); ``e = y - y_d`` (shape (n_f,)) [rad],
    ``de_da`` (shape (n_f, N)); ``u0`` the torque now; ``gamma``, ``gamma_dot`` at ``j = 0 .. n_f``;
    ``xt0`` the error state now (shape (n,)).
    """

    u: np.ndarray
    du_da: np.ndarray
    e: np.ndarray
    de_da: np.ndarray
    u0: float
    gamma: np.ndarray
    gamma_dot: np.ndarray
    xt0: np.ndarray


@dataclass(frozen=True)
class Prediction:
    """Nonlinear prediction for one plan: torque ``u``, output ``y``, ``y_d``, ``gamma``, ``gamma_dot``
    at prediction points ``j = 0 .. n_f`` (shape (n_f + 1,)); ``t`` the times from the current one [s]."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_d: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray


class LagCorrection:
    """The inner law's command on the real loop, as a correction of the continuous prediction's torque.

    The continuous prediction has ``x_c' = A x_c + B u_c``, ``u_c = K x_c + L omega`` (the torque
    ``u_c = K xt + Gamma omega`` of the error coordinates). On the loop, the law is sampled every
    ``h = 1 / inner_rate_hz`` and held, ``c_i = K x(t_i) + L omega(t_i)``, and reaches the arm through
    ``tau' = w (c_i - tau)``. With ``d = x - x_c`` (``d(0) = 0``: both start from the state the step is
    given) exactly, for the linear design model::

        d'   = A d + B (tau - u_c(t))
        tau' = w (u_c(t_i) + K d(t_i) - tau)      on [t_i, t_i + h)
        c_i  = u_c(t_i) + K d(t_i)

    a linear system driven by ``u_c`` and started from ``[0; tau_0]``. So the command at the
    prediction points is ``c_j = u_c,j + (T U)_j + t_tau_j tau_0``, ``U = [u_c,0 .. u_c,nf]`` the
    continuous torques at the prediction points: affine in the continuous prediction, with the
    constant matrices below, and its Jacobian with respect to the plan is ``(I + T_1) du_c/da``
    (``T_1`` the columns of ``j >= 1``; exact, no further linearisation). Inside each MPC sample
    ``u_c`` is the degree-``subdivisions`` polynomial through its ``subdivisions + 1`` points (``u_c``
    is smooth within a sample; its slope jumps where ``gamma_ddot`` does, at the samples); the
    integral of each period is a 12-point Gauss-Legendre rule (the integrand is the polynomial times
    a matrix exponential: not exact, but its error at a 1 kHz period is far below the interpolation's). The
    interpolation is the only approximation: its error is that of interpolating the continuous
    loop's torque (fastest pole ~ -416 rad/s on the IST arm) on ``Ts / subdivisions`` spacing.

    Attributes
    ----------
    T : ndarray, shape (nf, nf + 1)
        ``K d`` at points ``j = 1 .. nf`` per ``U``.
    t_tau : ndarray, shape (nf,)
        ``K d`` at points ``j = 1 .. nf`` per unit of ``tau_0``.
    D1 : ndarray, shape (n, M + 1)
        ``d`` one MPC sample ahead per ``U[:M + 1]`` (the robust option's one-sample prediction).
    d1_tau : ndarray, shape (n,)
        ``d`` one MPC sample ahead per unit of ``tau_0``.
    """

    #: Gauss-Legendre nodes per inner period
    NODES = 12

    def __init__(self, A, B, K, spec: MPCSpec):
        A = np.asarray(A, float)
        B = np.asarray(B, float).reshape(-1, 1)
        K = np.asarray(K, float).reshape(1, -1)
        n = A.shape[0]
        N, M = spec.n_steps, spec.subdivisions
        nf, dt = N * M, spec.fine_step
        h = 1.0 / spec.inner_rate_hz
        r = int(round(dt / h))  # inner periods per prediction point (MPCSpec checks it is whole)
        R = r * M  # per MPC sample
        w = 2.0 * np.pi * spec.actuator_lag_hz
        self.w, self.h, self.r = w, h, r
        Aa, Ba = with_lag(A, B, spec.actuator_lag_hz)  # the state [z; tau_a]
        # exact ZOH of the command c_i (held over the inner period)
        Phi, Gam = zoh(Aa, Ba, h)
        Gam = Gam[:, 0]
        # the period's integral of exp(Aa (h - s)) [B; 0] u_c(t_i + s) ds by Gauss-Legendre
        xg, wg = np.polynomial.legendre.leggauss(self.NODES)
        sg = 0.5 * h * (xg + 1.0)
        Bu = np.r_[B[:, 0], 0.0]
        Eg = np.array([expm(Aa * (h - si)) @ Bu for si in sg]) * (0.5 * h * wg)[:, None]  # (NODES, n+1)
        nodes = dt * np.arange(M + 1)

        def lagrange(s):  # weights of the M + 1 points of a sample at local times s, shape (len(s), M + 1)
            s = np.atleast_1d(s)[:, None]
            out = np.ones((s.shape[0], M + 1))
            for l in range(M + 1):
                for k in range(M + 1):
                    if k != l:
                        out[:, l] *= (s[:, 0] - nodes[k]) / (nodes[l] - nodes[k])
            return out

        Ka = np.r_[K[0], 0.0]
        Zq = np.zeros((n + 1, nf + 1))
        zt = np.zeros(n + 1)
        zt[n] = 1.0
        T, t_tau = np.zeros((nf, nf + 1)), np.zeros(nf)
        for q in range(N * R):
            m, p = divmod(q, R)
            cols = slice(m * M, m * M + M + 1)
            ell = lagrange(p * h)[0]  # u_c at the sample
            Xi = Eg.T @ lagrange(p * h + sg)  # (n+1, M+1)
            kz = Ka @ Zq
            Zn = Phi @ Zq + np.outer(Gam, kz)
            Zn[:, cols] += np.outer(Gam, ell) - Xi
            zt = Phi @ zt + Gam * (Ka @ zt)
            Zq = Zn
            if (q + 1) % r == 0:
                j = (q + 1) // r
                T[j - 1], t_tau[j - 1] = Ka @ Zq, Ka @ zt
            if q + 1 == R:
                self.D1, self.d1_tau = Zq[:n, :M + 1].copy(), zt[:n].copy()
        self.T, self.t_tau = T, t_tau
        self.T1 = np.ascontiguousarray(T[:, 1:])

    def command(self, u0: float, u, tau0: float) -> np.ndarray:
        """The command at points ``j = 1 .. nf`` from the continuous torques ``u0`` (now) and ``u`` (shape (nf,))
        and the lag state ``tau0``, shape (nf,)."""
        return u + self.T[:, 0] * u0 + self.T1 @ u + self.t_tau * tau0

    def state_after_sample(self, u0: float, u, tau0: float) -> np.ndarray:
        """``d = x - x_c`` one MPC sample ahead from the continuous torques ``u0`` and ``u[:M]``, shape (n,)."""
        M = self.D1.shape[1] - 1
        return self.D1[:, 0] * u0 + self.D1[:, 1:] @ np.asarray(u, float)[:M] + self.d1_tau * tau0


class PredictionModel:
    """Constant matrices of the prediction (built once) and vectorised evaluators of the path terms.

    Parameters
    ----------
    A, B : ndarray, shapes (n, n), (n, 1)
        Linear plant.
    K : ndarray, shape (1, n)
        Inner feedback gain (paper's sign, ``u = K x + ...``).
    C : ndarray, shape (1, n)
        Steered output.
    exosystem : Exosystem
    schedule : RationalSchedule or GainSchedule
        ``v -> Pi(v), Gamma(v)`` on ``[0, vmax]``.
    spec : MPCSpec
    D : ndarray, shape (1, 1), optional
        Feedthrough of the steered output (default 0).
    """

    def __init__(self, A, B, K, C, exosystem: Exosystem, schedule: GainSchedule, spec: MPCSpec, D=None):
        self.spec = spec
        self.exo = exosystem
        self.schedule = schedule
        A = np.asarray(A, float)
        B = np.asarray(B, float).reshape(-1, 1)
        self.K = np.asarray(K, float).reshape(1, -1)
        self.C = np.asarray(C, float).reshape(1, -1)
        Dm = np.zeros((1, 1)) if D is None else np.asarray(D, float).reshape(1, 1)
        self.Ce = self.C + Dm @ self.K  # e = (C + D K) xt
        self.Acl = A + B @ self.K
        n = A.shape[0]
        self.n = n
        N, M = spec.n_steps, spec.subdivisions
        nf = N * M
        dt, Ts = spec.fine_step, spec.sample_time
        self.N, self.M, self.nf, self.dt, self.Ts = N, M, nf, dt, Ts
        self.t = dt * np.arange(nf + 1)
        # --- path variable: exact double integrator, a_i held on [i Ts, (i+1) Ts)
        tau = self.t[:, None]
        start = Ts * np.arange(N)[None, :]
        inside = np.clip(tau - start, 0.0, Ts)
        self.Gv = inside  # (nf+1, N): gamma_dot_j - gamma_dot_k
        self.Gg = 0.5 * inside**2 + Ts * np.clip(tau - start - Ts, 0.0, None)  # gamma_j - gamma_k - v_k tau_j
        self.knots = M * np.arange(1, N + 1)  # prediction indices of the MPC samples after the current one
        self.Gk = self.Gv[self.knots]  # (N, N), gamma_dot at the MPC samples
        self.Bexp = np.kron(np.eye(N), np.ones((M, 1)))  # (nf, N): alpha_j = a_{j // M}
        # --- error state: exact discretisation of xt' = Acl xt + w_in, w_in cubic Hermite on each interval
        Phi = expm(self.Acl * dt)
        self.Phi = Phi
        xg, wg = np.polynomial.legendre.leggauss(24)
        sg = 0.5 * (xg + 1.0)  # nodes on [0, 1]
        Eg = np.array([expm(self.Acl * dt * (1.0 - si)) for si in sg]) * (0.5 * dt * wg)[:, None, None]
        herm = np.array([2 * sg**3 - 3 * sg**2 + 1, sg**3 - 2 * sg**2 + sg, -2 * sg**3 + 3 * sg**2, sg**3 - sg**2])
        self.H00, self.H10, self.H01, self.H11 = np.einsum("hg,gab->hab", herm, Eg)
        Fp = np.empty((nf + 1, n, n))
        Fp[0] = np.eye(n)
        for p in range(nf):
            Fp[p + 1] = Phi @ Fp[p]
        # a constant forcing f of the error state (the robust option's disturbance): its effect after tau_j
        # is Psi_j f, Psi_j = int_0^tau_j expm(Acl s) ds (Psi_{j+1} = Psi_j + Phi^j Psi_1)
        aug = np.zeros((2 * n, 2 * n))
        aug[:n, :n], aug[:n, n:] = self.Acl * dt, np.eye(n) * dt
        Psi1 = expm(aug)[:n, n:]
        Psi = np.empty((nf + 1, n, n))
        Psi[0] = 0.0
        for p in range(nf):
            Psi[p + 1] = Psi[p] + Fp[p] @ Psi1
        self.Psi = Psi
        #: torque after tau_j (j = 1 .. nf) per unit of a constant forcing f: rows K Psi_j, shape (nf, n)
        self.Uf = np.einsum("n,pnm->pm", self.K[0], Psi[1:])
        #: the amplifier lag and the inner law's hold (spec.actuator_lag_hz; None: the continuous law)
        self.lag = None if spec.actuator_lag_hz is None else LagCorrection(A, B, self.K, spec)
        Fu = np.einsum("n,pnm->pm", self.K[0], Fp)  # (nf+1, n): K Phi^p
        Fe = np.einsum("n,pnm->pm", self.Ce[0], Fp)
        self.Ux, self.Yx = Fu[1:], Fe[1:]  # rows j = 1..nf acting on xt0
        self.U0 = self.K[0]
        # block-Toeplitz convolution: out_j = sum_{l < j} F[j-1-l] . z_l, rows j = 1..nf, columns (l, c)
        lag = np.arange(nf)[:, None] - np.arange(nf)[None, :]  # j-1-l with j-1 the row index
        mask = (lag >= 0)[:, :, None]
        Wu = np.where(mask, Fu[np.clip(lag, 0, None)], 0.0).reshape(nf, nf * n)
        We = np.where(mask, Fe[np.clip(lag, 0, None)], 0.0).reshape(nf, nf * n)
        W = np.vstack([Wu, We])  # (2 nf, nf n)
        W[np.abs(W) < 1e-20 * np.abs(W).max()] = 0.0  # no subnormal numbers (they slow the product down)
        self.W = W
        # W is block lower triangular: row block [r0, r1) of the torque (and error) rows needs only the
        # first r1 * n columns, so the product is done by row blocks (benchmarks/README.md)
        nb = 4
        edges = np.linspace(0, nf, nb + 1).round().astype(int)
        self._W_blocks = [(np.r_[np.arange(r0, r1), nf + np.arange(r0, r1)], r1 * n,
                           np.ascontiguousarray(W[np.r_[np.arange(r0, r1), nf + np.arange(r0, r1)], :r1 * n]))
                          for r0, r1 in zip(edges[:-1], edges[1:])]
        # --- exosystem: Chebyshev fit of dgamma -> expm(S dgamma) on the reachable range
        S = np.asarray(exosystem.S, float)
        self.S = S
        self.Q = np.asarray(exosystem.Q, float)[0]
        T = self.t[-1]
        span = spec.vmax * T * 1.05 + 1e-9
        self.d_lo, self.d_hi = -0.1 * span, span
        self.omega_cheb, self.omega_fit_error = _fit_expm(S, self.d_lo, self.d_hi)
        # --- schedule [Pi; Gamma] = P(v) / d(v) (rational, exact) or a plain Chebyshev series (d = 1)
        if isinstance(schedule, RationalSchedule):
            self.rational = schedule
        else:
            c = chebyshev.truncate(np.asarray(schedule.coeffs, float), SCHEDULE_TRUNCATION)
            self.rational = RationalSchedule(tuple(schedule.interval), c, np.ones(1), schedule.n_states,
                                             float(schedule.accuracy), schedule.n_check)
        rs = self.rational
        self.v_lo, self.v_hi = (float(b) for b in rs.interval)
        self.q = q = rs.num.shape[2]
        nc = max(rs.num.shape[0], rs.den.shape[0])
        self.schedule_terms = rs.num.shape[0] + rs.den.shape[0]
        # numerator and denominator and their first three derivatives, zero-padded to nc terms (kernels)
        self._num = np.zeros((4, nc, n + 1, q))
        self._den = np.zeros((4, nc))
        for k, (cn, cd) in enumerate(zip(rs.num_derivatives, rs.den_derivatives)):
            self._num[k, :cn.shape[0]] = cn
            self._den[k, :cd.size] = cd
        # constant right factors of the Jacobian of the forcing: [Bexp, Gv_j, Gg_j, Gv_{j+1}, Gg_{j+1}]
        # kernel data (flexopt.mpc.kernels)
        self.kernel = "numba" if KERNEL_AVAILABLE else "numpy"
        self._kpar = np.array([dt, self.d_lo, self.d_hi, self.v_lo, self.v_hi])
        self._H = np.ascontiguousarray(np.stack([self.H00, self.H01, self.H10, self.H11]))
        self._KC = np.ascontiguousarray(np.vstack([self.K[0], self.Ce[0]]))
        self._KCP = np.ascontiguousarray(np.stack([Fu, Fe]))  # K Phi^m, C_e Phi^m, m = 0..nf
        # numerator coefficients as rows (order, r, c) x columns k, for one GEMM with the T_k table
        self._numT = np.ascontiguousarray(self._num.reshape(4, self._num.shape[1], -1).transpose(0, 2, 1)
                                          .reshape(-1, self._num.shape[1]))
        self.Gv, self.Gg = np.ascontiguousarray(self.Gv), np.ascontiguousarray(self.Gg)
        self._Y5 = np.ascontiguousarray(np.stack([self.Bexp, self.Gv[:-1], self.Gg[:-1], self.Gv[1:], self.Gg[1:]],
                                                 axis=1))  # (nf, 5, N)
        # kernels.linearise_fused_kernel: K Phi^m, C_e Phi^m as one table; its constant arguments in call order
        self._KCP2 = np.ascontiguousarray(self._KCP.reshape(-1, n))
        self._numden = np.ascontiguousarray(np.vstack([self._numT, self._den]))  # one GEMM for both
        self.omega_cheb = np.ascontiguousarray(self.omega_cheb, dtype=float)
        self.fused_constants = (self._kpar, self.M, self.t, self.Gv, self.Gg, self.Phi, self._H, self._KC, self._KCP2,
                                self.S, self.omega_cheb, self._numden, self._den)

    # ------------------------------------------------------------------ path terms
    def omega_many(self, omega_k: np.ndarray, dgamma: np.ndarray) -> np.ndarray:
        """``omega`` at ``gamma_k + dgamma`` (shape (P,)), shape (P, q)."""
        Wc = self.omega_cheb @ omega_k  # (deg+1, q)
        return chebyshev.evaluate(Wc, (self.d_lo, self.d_hi), np.atleast_1d(np.asarray(dgamma, float)))

    def schedule_at(self, v: float) -> tuple[np.ndarray, np.ndarray]:
        """``Pi(v)`` and ``Gamma(v)`` of the schedule, shapes (n, q), (1, q)."""
        return self.rational.evaluate(v)

    def error_state(self, x, gamma_dot: float, omega) -> np.ndarray:
        """``xt = x - Pi(gamma_dot) omega``, shape (n,)."""
        return np.asarray(x, float) - self.schedule_at(gamma_dot)[0] @ np.asarray(omega, float)

    def path_grid(self, gamma_dot_k: float, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``gamma_j - gamma_k`` and ``gamma_dot_j`` at the prediction points for the plan ``a``."""
        return gamma_dot_k * self.t + self.Gg @ a, gamma_dot_k + self.Gv @ a

    def path_terms(self, gamma_dot_k: float, omega_k, a, derivatives: bool = True, points: int | None = None
                   ) -> PathTerms:
        """:class:`PathTerms` along the plan ``a`` (shape (N,)) from ``(gamma_dot_k, omega(gamma_k))``, at the
        prediction points ``j = 0 .. n_f`` (or the first ``points`` of them)."""
        n = self.n
        dg, v = self.path_grid(gamma_dot_k, np.asarray(a, float))
        if points is not None:
            dg, v = dg[:points], v[:points]
        om = self.omega_many(np.asarray(omega_k, float), dg)
        som = om @ self.S.T
        X = self.rational.derivatives(v, order=3 if derivatives else 2)  # (order+1, P, n+1, q)
        Y1, Y2, G0 = X[1], X[2, :, :n], X[0, :, n]
        if not derivatives:
            Om = np.stack([om, som], axis=2)  # (P, q, 2)
            P1 = Y1[:, :n] @ Om  # (P, n, 2): Pi' omega, Pi' S omega
            return PathTerms(dg, v, om, np.einsum("pq,pq->p", G0, om), None, None, P1[:, :, 0],
                             (Y2 @ om[:, :, None])[:, :, 0], P1[:, :, 1])
        Om = np.stack([om, som, som @ self.S.T], axis=2)  # (P, q, 3)
        Y3 = X[3, :, :n]
        X1 = Y1 @ Om  # (P, n+1, 3)
        X2 = Y2 @ Om[:, :, :2]  # (P, n, 2)
        hh = (G0[:, None, :] @ Om[:, :, :2])[:, 0]  # (P, 2): Gamma omega, Gamma S omega
        return PathTerms(dg, v, om, hh[:, 0], hh[:, 1], X1[:, n, 0], X1[:, :n, 0], X2[:, :, 0], X1[:, :n, 1],
                         (Y3 @ om[:, :, None])[:, :, 0], X2[:, :, 1], X1[:, :n, 2])

    def _conv(self, Z: np.ndarray) -> np.ndarray:
        """``W @ Z`` (shape (2 nf, k)) using the block lower-triangular structure of ``W``."""
        out = np.empty((self.W.shape[0], Z.shape[1]))
        for rows, nc, Wb in self._W_blocks:
            out[rows] = Wb @ Z[:nc]
        return out

    def _forcing(self, pt: PathTerms, alpha: np.ndarray) -> np.ndarray:
        """``r_j`` (shape (n_f, n)): the Hermite-weighted forcing over each interval (before ``alpha_j``)."""
        v = pt.gamma_dot
        wd_l = alpha[:, None] * pt.w_v[:-1] + v[:-1, None] * pt.w_gamma[:-1]  # w' at the left ends
        wd_r = alpha[:, None] * pt.w_v[1:] + v[1:, None] * pt.w_gamma[1:]  # ... at the right ends
        return (pt.w[:-1] @ self.H00.T + pt.w[1:] @ self.H01.T
                + self.dt * (wd_l @ self.H10.T + wd_r @ self.H11.T))

    def linearise(self, x, gamma_k: float, gamma_dot_k: float, omega_k, a_bar, out: Linearisation | None = None
                  ) -> Linearisation:
        """Torque and path error along ``a_bar`` (shape (N,)) from the plant state ``x`` and their Jacobians.

        Computed by the compiled kernel (:mod:`flexopt.mpc.kernels`) when ``self.kernel == "numba"``
        (the default where Numba is installed), else by :meth:`linearise_numpy`; the two agree to rounding.
        ``out`` (kernel only): a :class:`Linearisation` from :meth:`new_linearisation`, owned by the
        caller, whose arrays (and ``u0``) are overwritten and which is returned: no allocation per step.
        """
        if self.kernel != "numba":
            return self.linearise_numpy(x, gamma_k, gamma_dot_k, omega_k, a_bar)
        om_k = np.ascontiguousarray(omega_k, dtype=float)
        lin = self.new_linearisation() if out is None else out
        u0 = linearise_kernel(np.ascontiguousarray(x, dtype=float), float(gamma_k), float(gamma_dot_k), om_k,
                              np.ascontiguousarray(a_bar, dtype=float), self._kpar, self.M, self.t, self.Gv, self.Gg,
                              self.Phi, self._H, self._KC, self._KCP, self.S, self.omega_cheb @ om_k, self._numT,
                              self._den,
                              lin.u, lin.du_da, lin.e, lin.de_da, lin.gamma, lin.gamma_dot, lin.xt0)
        if out is None:
            return Linearisation(lin.u, lin.du_da, lin.e, lin.de_da, float(u0), lin.gamma, lin.gamma_dot, lin.xt0)
        object.__setattr__(lin, "u0", float(u0))  # the caller's buffer (frozen for everyone else)
        return lin

    def linearise_fused(self, x, gamma_k: float, gamma_dot_k: float, omega_k, a_bar) -> Linearisation:
        """:meth:`linearise` by the one-pass kernel :func:`~flexopt.mpc.kernels.linearise_fused_kernel` (what
        :class:`~flexopt.mpc.fast.FastMPC` runs each step, with the QP data, in
        :func:`~flexopt.mpc.kernels.step_data_kernel`); the same to rounding. Needs Numba."""
        lin = self.new_linearisation()
        u0 = linearise_fused_kernel(np.ascontiguousarray(x, dtype=float), float(gamma_k), float(gamma_dot_k),
                                    np.ascontiguousarray(omega_k, dtype=float), np.ascontiguousarray(a_bar, dtype=float),
                                    *self.fused_constants, lin.u, lin.du_da, lin.e, lin.de_da, lin.gamma,
                                    lin.gamma_dot, lin.xt0)
        return Linearisation(lin.u, lin.du_da, lin.e, lin.de_da, float(u0), lin.gamma, lin.gamma_dot, lin.xt0)

    def new_linearisation(self) -> Linearisation:
        """A :class:`Linearisation` with uninitialised arrays of the right shapes (``u0`` NaN)."""
        nf, N, n = self.nf, self.N, self.n
        return Linearisation(np.empty(nf), np.empty((nf, N)), np.empty(nf), np.empty((nf, N)), float("nan"),
                             np.empty(nf + 1), np.empty(nf + 1), np.empty(n))

    def linearise_numpy(self, x, gamma_k: float, gamma_dot_k: float, omega_k, a_bar) -> Linearisation:
        """:meth:`linearise` in vectorised numpy (block-Toeplitz convolution): the reference implementation."""
        a_bar = np.asarray(a_bar, float)
        pt = self.path_terms(gamma_dot_k, omega_k, a_bar)
        xt0 = self.error_state(x, gamma_dot_k, omega_k)
        alpha = self.Bexp @ a_bar  # (nf,)
        R = self._forcing(pt, alpha)  # (nf, n)
        Gv, Gg, dt, v = self.Gv, self.Gg, self.dt, pt.gamma_dot
        H00, H01, H10, H11 = self.H00.T, self.H01.T, self.H10.T, self.H11.T
        al = alpha[:, None]
        # d r_j / d a = Lv Gv_j + Lg Gg_j + Rv Gv_{j+1} + Rg Gg_{j+1} + Ba Bexp_j
        Lv = pt.w_v[:-1] @ H00 + dt * ((al * pt.w_vv[:-1] + pt.w_gamma[:-1] + v[:-1, None] * pt.w_vg[:-1]) @ H10)
        Lg = pt.w_gamma[:-1] @ H00 + dt * ((al * pt.w_vg[:-1] + v[:-1, None] * pt.w_gg[:-1]) @ H10)
        Rv = pt.w_v[1:] @ H01 + dt * ((al * pt.w_vv[1:] + pt.w_gamma[1:] + v[1:, None] * pt.w_vg[1:]) @ H11)
        Rg = pt.w_gamma[1:] @ H01 + dt * ((al * pt.w_vg[1:] + v[1:, None] * pt.w_gg[1:]) @ H11)
        Ba = dt * (pt.w_v[:-1] @ H10 + pt.w_v[1:] @ H11)
        X5 = np.stack([R + al * Ba, al * Lv, al * Lg, al * Rv, al * Rg], axis=2)  # (nf, n, 5)
        Z = np.empty((self.nf, self.n, self.N + 1))
        Z[:, :, 0] = al * R
        Z[:, :, 1:] = X5 @ self._Y5  # batched (n x 5) @ (5 x N)
        out = self._conv(Z.reshape(self.nf * self.n, self.N + 1))  # (2 nf, N + 1)
        nf = self.nf
        u = self.Ux @ xt0 - out[:nf, 0] + pt.h[1:]
        du = pt.h_v[1:, None] * Gv[1:] + pt.h_gamma[1:, None] * Gg[1:] - out[:nf, 1:]
        e = self.Yx @ xt0 - out[nf:, 0]
        return Linearisation(u=u, du_da=du, e=e, de_da=-out[nf:, 1:], u0=float(self.U0 @ xt0 + pt.h[0]),
                             gamma=gamma_k + pt.dgamma, gamma_dot=pt.gamma_dot, xt0=xt0)

    def error_state_after_sample(self, x, gamma_k: float, gamma_dot_k: float, omega_k, accel: float) -> np.ndarray:
        """The predicted error state ``xt`` one MPC sample ahead (point ``M``) under ``gamma_ddot = accel``
        held over the sample (no disturbance), shape (n,): the recursion ``xt_{j+1} = Phi xt_j - alpha_j r_j``."""
        M = self.M
        a = np.zeros(self.N)
        a[0] = accel
        pt = self.path_terms(gamma_dot_k, omega_k, a, derivatives=False, points=M + 1)
        alpha = np.full(M, float(accel))
        r = self._forcing(pt, alpha)  # (M, n)
        xt = self.error_state(x, gamma_dot_k, omega_k)
        for j in range(M):
            xt = self.Phi @ xt - alpha[j] * r[j]
        return xt

    def predict(self, x, gamma_k: float, gamma_dot_k: float, omega_k, a) -> Prediction:
        """Nonlinear prediction of torque and output for the plan ``a`` (shape (N,))."""
        a = np.asarray(a, float)
        pt = self.path_terms(gamma_dot_k, omega_k, a, derivatives=False)
        xt0 = self.error_state(x, gamma_dot_k, omega_k)
        alpha = self.Bexp @ a
        z = alpha[:, None] * self._forcing(pt, alpha)
        out = self._conv(z.reshape(-1, 1))[:, 0]
        nf = self.nf
        u = np.concatenate([[self.U0 @ xt0], self.Ux @ xt0 - out[:nf]]) + pt.h
        yd = pt.omega @ self.Q
        e = np.concatenate([[self.Ce[0] @ xt0], self.Yx @ xt0 - out[nf:]])
        return Prediction(t=self.t, u=u, y=e + yd, y_d=yd, gamma=gamma_k + pt.dgamma, gamma_dot=pt.gamma_dot)
