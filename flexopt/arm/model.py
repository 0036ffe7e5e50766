"""Assumed-modes model of the one-link flexible arm: linear and "quadratic in the deformation".

Generalised coordinates ``q = [theta, eta1, eta2]``: hub angle and the amplitudes of the two
cubic Hermite shape functions ``phi1 = 3 xi^2 - 2 xi^3`` and ``phi2 = xi^2 - xi^3`` (``xi = x/L``)
of a beam clamped at the hub radius.

State ordering (one ordering everywhere in flexopt, the paper's, velocities first)::

    x = [theta_dot, eta1_dot, eta2_dot, theta, eta1, eta2]

Under this ordering the paper's LQR gain (30) stabilises the model (tests/test_pathfollow_lqr.py).

Outputs of the linear model: tip position ``y = (r + L) theta + eta1`` [m] (``phi1(L) = 1``,
``phi2(L) = 0``), joint angle ``theta`` [rad] and tip deflection ``eta1`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from flexopt.arm.params import IST_ARM, ArmParameters
from flexopt.errors import InvalidInputError

__all__ = ["FlexibleArm", "STATE_NAMES", "OUTPUT_NAMES", "even_poly_to_s"]

STATE_NAMES = ("theta_dot", "eta1_dot", "eta2_dot", "theta", "eta1", "eta2")
OUTPUT_NAMES = ("tip", "theta", "eta1")

# Hermite shape functions in xi, coefficients lowest power first (numpy.polynomial convention)
_PHI = (np.array([0.0, 0.0, 3.0, -2.0]), np.array([0.0, 0.0, 1.0, -1.0]))
_N_MODES = 2


def even_poly_to_s(coeffs_lambda: np.ndarray) -> np.ndarray:
    """Turn a polynomial in ``lambda = s^2`` (highest power first) into one in ``s``."""
    coeffs_lambda = np.asarray(coeffs_lambda, dtype=float)
    out = np.zeros(2 * len(coeffs_lambda) - 1)
    out[::2] = coeffs_lambda
    return out


@dataclass(frozen=True)
class _NonlinearConstants:
    """Constant matrices of the nonlinear model, as nested tuples of floats."""

    j0: float
    m_te: tuple  # (M12, M13)
    m_ee: tuple  # 2x2
    k_ee: tuple  # 2x2
    h_ee: tuple  # M_ee - G, 2x2
    m_ee_inv: tuple  # 2x2


class FlexibleArm:
    """The assumed-modes model of a one-link flexible arm.

    Parameters
    ----------
    params : ArmParameters, optional
        Physical parameters; defaults to the IST preset fitted to eq. (17).

    Attributes
    ----------
    M, K : ndarray, shape (3, 3)
        Mass and stiffness matrices for ``q = [theta, eta1, eta2]``.
    G : ndarray, shape (2, 2)
        Geometric-stiffness (foreshortening) matrix of the elastic coordinates per unit
        ``theta_dot^2``; the nonlinear model (:meth:`qdd`) uses it.
    A, B, C, D : ndarray
        Linear state-space matrices for the state ordering :data:`STATE_NAMES` and outputs
        :data:`OUTPUT_NAMES`; shapes (6, 6), (6, 1), (3, 6), (3, 1).
    """

    n_q = 1 + _N_MODES
    n_x = 2 * n_q

    def __init__(self, params: ArmParameters | None = None):
        if params is None:
            params = IST_ARM
        if not isinstance(params, ArmParameters):
            raise TypeError(f"params must be ArmParameters, got {type(params).__name__}")
        self.params = params
        self._build_matrices()

    # ------------------------------------------------------------------ matrices
    def _build_matrices(self):
        p = self.params
        r, L, rho_a, ei, mp = p.hub_radius, p.link_length, p.rho_a, p.ei, p.tip_mass
        # Gauss-Legendre on [0, L], exact for the polynomial integrands (degree <= 15)
        xg, wg = np.polynomial.legendre.leggauss(8)
        x = 0.5 * L * (xg + 1.0)
        w = 0.5 * L * wg
        xi = x / L
        P = np.polynomial.polynomial
        phi = np.array([P.polyval(xi, c) for c in _PHI])  # (2, ng)
        dphi = np.array([P.polyval(xi, P.polyder(c)) / L for c in _PHI])
        ddphi = np.array([P.polyval(xi, P.polyder(c, 2)) / L**2 for c in _PHI])
        phi_tip = np.array([P.polyval(1.0, c) for c in _PHI])

        n = self.n_q
        M = np.zeros((n, n))
        K = np.zeros((n, n))
        M[0, 0] = p.hub_inertia + np.sum(w * rho_a * (r + x) ** 2) + mp * (r + L) ** 2
        M[0, 1:] = phi @ (w * rho_a * (r + x)) + mp * (r + L) * phi_tip
        M[1:, 0] = M[0, 1:]
        M[1:, 1:] = (phi * (w * rho_a)) @ phi.T + mp * np.outer(phi_tip, phi_tip)
        K[1:, 1:] = (ddphi * (w * ei)) @ ddphi.T
        axial = rho_a * ((r + L) ** 2 - (r + x) ** 2) / 2.0 + mp * (r + L)  # centrifugal load / theta_dot^2
        G = (dphi * (w * axial)) @ dphi.T
        self.M, self.K, self.G = M, K, G

        Minv = np.linalg.inv(M)
        A = np.zeros((self.n_x, self.n_x))
        A[:n, n:] = -Minv @ K
        A[n:, :n] = np.eye(n)
        B = np.zeros((self.n_x, 1))
        B[:n, 0] = Minv[:, 0]
        C = np.zeros((3, self.n_x))
        C[0, n + 0] = r + L  # tip = (r+L) theta + eta1
        C[0, n + 1] = 1.0
        C[1, n + 0] = 1.0
        C[2, n + 1] = 1.0
        self.A, self.B, self.C, self.D = A, B, C, np.zeros((3, 1))

    @property
    def rigid_inertia(self) -> float:
        """J0 = M11: inertia of hub, undeformed link and payload about the joint [kg m^2]."""
        return float(self.M[0, 0])

    @cached_property
    def _nl(self) -> _NonlinearConstants:
        t = lambda a: tuple(map(tuple, np.asarray(a, dtype=float).tolist()))  # noqa: E731
        m_ee = self.M[1:, 1:]
        return _NonlinearConstants(
            j0=float(self.M[0, 0]),
            m_te=tuple(self.M[0, 1:].tolist()),
            m_ee=t(m_ee),
            k_ee=t(self.K[1:, 1:]),
            h_ee=t(m_ee - self.G),
            m_ee_inv=t(np.linalg.inv(m_ee)),
        )

    # ----------------------------------------------------------- linear model
    def statespace(self):
        """The linear model as a python-control ``StateSpace`` (input torque, 3 outputs)."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, inputs=["tau"],
                          outputs=list(OUTPUT_NAMES), states=list(STATE_NAMES))

    def output_matrix(self, output: str = "tip") -> np.ndarray:
        """Row ``C`` of one output (``"tip"``, ``"theta"``, ``"eta1"``), shape (6,)."""
        try:
            return self.C[OUTPUT_NAMES.index(output)].copy()
        except ValueError:
            raise InvalidInputError("output", f"unknown output {output!r}; allowed: {', '.join(OUTPUT_NAMES)}") from None

    @cached_property
    def squared_natural_frequencies(self) -> np.ndarray:
        """omega_i^2 of the undamped modes, ascending, rigid mode exactly 0 [rad^2/s^2]."""
        from scipy.linalg import eigh

        w2 = eigh(self.K, self.M, eigvals_only=True)
        w2[np.abs(w2) < 1e-12 * np.max(np.abs(w2))] = 0.0  # K has a structural zero row: rigid mode
        return np.sort(w2)

    def natural_frequencies(self) -> np.ndarray:
        """Natural frequencies of the flexible modes [rad/s] (the rigid mode omitted)."""
        w2 = self.squared_natural_frequencies
        return np.sqrt(w2[w2 > 0])

    def tf_coefficients(self, output: str = "tip") -> tuple[np.ndarray, np.ndarray]:
        """Torque-to-output transfer function ``N(s)/D(s)``, highest power first, ``D`` monic.

        Computed from the mass and stiffness matrices, not from the state space:
        ``D(s) = det(M s^2 + K)/det(M)`` from the generalised eigenvalues and
        ``N(s) = -det([[M s^2 + K, b], [c, 0]])/det(M)``, a polynomial in ``s^2`` recovered by
        interpolation at well-spread points (both are even polynomials: no damping).
        """
        c = self.output_matrix(output)[self.n_q:]  # output in terms of q
        b = np.zeros(self.n_q)
        b[0] = 1.0
        n = self.n_q
        den_lam = np.poly(-self.squared_natural_frequencies)  # prod (lambda + w^2), monic
        detM = np.linalg.det(self.M)
        scale = float(np.max(self.squared_natural_frequencies))
        mu = np.cos(np.pi * (np.arange(n) + 0.5) / n)  # Chebyshev nodes in [-1, 1]
        vals = []
        for m in mu:
            lam = m * scale
            bordered = np.zeros((n + 1, n + 1))
            bordered[:n, :n] = self.K + lam * self.M
            bordered[:n, n] = b
            bordered[n, :n] = c
            vals.append(-np.linalg.det(bordered) / detM)
        coef_mu = np.linalg.solve(np.vander(mu, n), np.array(vals))  # numerator degree <= n-1 in lambda
        coef_lam = coef_mu / scale ** np.arange(n - 1, -1, -1)
        coef_lam = np.trim_zeros(np.where(np.abs(coef_lam) < 1e-14 * np.max(np.abs(coef_lam)), 0.0, coef_lam), "f")
        return even_poly_to_s(coef_lam), even_poly_to_s(den_lam)

    def transfer_function(self, output: str = "tip"):
        """Torque-to-output transfer function as a python-control ``TransferFunction``."""
        import control

        num, den = self.tf_coefficients(output)
        return control.tf(num, den)

    def poles(self) -> np.ndarray:
        """Poles of the linear model (``+-j omega_i``, the rigid mode a double pole at 0)."""
        return np.sort_complex(np.linalg.eigvals(self.A))

    def zeros(self, output: str = "tip") -> np.ndarray:
        """Transmission zeros of torque -> output, from the numerator of :meth:`tf_coefficients`."""
        num, _ = self.tf_coefficients(output)
        lam = np.roots(num[::2]).astype(complex)
        s = np.sqrt(lam)
        return np.sort_complex(np.concatenate([s, -s]))

    @property
    def rigid_gain(self) -> float:
        """``g = N(0) / (D(s)/s^2)(0)``: tip acceleration per unit torque of the rigid mode."""
        num, den = self.tf_coefficients("tip")
        return float(num[-1] / den[-3])

    # -------------------------------------------------------- nonlinear model
    def qdd(self, q, qd, tau):
        """Accelerations of the nonlinear model "quadratic in the deformation".

        The rotating inextensible beam with its foreshortening ``u(x) = -1/2 int_0^x v'^2`` kept to
        second order in ``eta`` (checked in tests/test_nonlinear_model.py). Written once in scalar
        arithmetic so that it works for floats and for CasADi symbols alike::

            [J0 + e'He] thdd + m'edd + 2 thd e'H ed = tau
            m thdd + M_ee edd + [K_ee - thd^2 H] e = 0,   H = M_ee - G

        Parameters
        ----------
        q, qd : sequence of 3 scalars
            ``[theta, eta1, eta2]`` and their rates.
        tau : scalar
            Hub torque [N m].

        Returns
        -------
        list of 3 scalars: ``[theta_ddot, eta1_ddot, eta2_ddot]``.
        """
        c = self._nl
        nm = _N_MODES
        e = [q[1 + i] for i in range(nm)]
        ed = [qd[1 + i] for i in range(nm)]
        thd = qd[0]
        he = [sum(c.h_ee[i][j] * e[j] for j in range(nm)) for i in range(nm)]
        ehe = sum(e[i] * he[i] for i in range(nm))
        edhe = sum(ed[i] * he[i] for i in range(nm))
        thd2 = thd * thd
        f_th = tau - 2.0 * thd * edhe
        f_e = [-sum((c.k_ee[i][j] - thd2 * c.h_ee[i][j]) * e[j] for j in range(nm)) for i in range(nm)]
        # block elimination with the constant M_ee: edd = M_ee^-1 (f_e - m thdd)
        minv_fe = [sum(c.m_ee_inv[i][j] * f_e[j] for j in range(nm)) for i in range(nm)]
        minv_m = [sum(c.m_ee_inv[i][j] * c.m_te[j] for j in range(nm)) for i in range(nm)]
        schur = c.j0 + ehe - sum(c.m_te[i] * minv_m[i] for i in range(nm))
        thdd = (f_th - sum(c.m_te[i] * minv_fe[i] for i in range(nm))) / schur
        edd = [minv_fe[i] - minv_m[i] * thdd for i in range(nm)]
        return [thdd, *edd]

    @cached_property
    def _schur0(self) -> float:
        c = self._nl
        return c.j0 - sum(c.m_te[i] * c.m_ee_inv[i][j] * c.m_te[j] for i in range(_N_MODES) for j in range(_N_MODES))

    def mass_matrix_margin(self, x):
        """Distance of a state from the edge of the nonlinear model's domain, 1 for the undeformed arm.

        The nonlinear model's mass matrix ``[[J0 + e'He, m'], [m, M_ee]]`` (see :meth:`qdd`) is
        positive definite exactly when its Schur complement ``s(e) = J0 + e'He - m' M_ee^-1 m`` is
        positive (``M_ee`` is constant and positive definite). ``H = M_ee - G`` need not be positive:
        for both the IST arm and longer links with a payload the geometric stiffness ``G`` exceeds
        ``M_ee``, ``H`` is negative definite and ``s(e)`` falls with the deformation until it reaches
        0 at a finite deflection (0.378 m of ``eta1`` for the IST arm): there the mass matrix is
        singular, the accelerations are unbounded and the model ends. This returns ``s(e) / s(0)``;
        the state is inside the domain while it is > 0.

        Parameters
        ----------
        x : array_like, shape (6,) or (6, N)
            State(s), velocities first (only ``eta1, eta2`` enter).

        Returns
        -------
        float or ndarray, shape (N,)
        """
        x = np.asarray(x, dtype=float)
        c = self._nl
        e = x[self.n_q + 1:]
        ehe = sum(e[i] * c.h_ee[i][j] * e[j] for i in range(_N_MODES) for j in range(_N_MODES))
        return (self._schur0 + ehe) / self._schur0

    def nonlinear_rhs(self, x, tau) -> np.ndarray:
        """``dx/dt`` of the nonlinear model for a numpy state ``x`` (shape (6,)) and torque."""
        n = self.n_q
        acc = self.qdd(x[n:], x[:n], tau)
        return np.array([*acc, x[0], x[1], x[2]])

    def linear_rhs(self, x, tau) -> np.ndarray:
        """``dx/dt = A x + B tau`` for a numpy state ``x`` (shape (6,))."""
        return self.A @ x + self.B[:, 0] * tau

    def casadi_rhs(self, kind: str = "nonlinear"):
        """CasADi ``Function('rhs', [x(6), tau], [xdot(6)])`` of the nonlinear (or linear) model."""
        import casadi as ca

        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("tau")
        if kind == "nonlinear":
            n = self.n_q
            acc = self.qdd([x[n + i] for i in range(n)], [x[i] for i in range(n)], u)
            xdot = ca.vertcat(*acc, x[0], x[1], x[2])
        elif kind == "linear":
            xdot = ca.mtimes(ca.DM(self.A), x) + ca.DM(self.B) * u
        else:
            raise InvalidInputError("kind", f"must be 'linear' or 'nonlinear', got {kind!r}")
        return ca.Function("rhs", [x, u], [xdot], ["x", "tau"], ["xdot"])

    def energy(self, x) -> float:
        """Total mechanical energy of the nonlinear model [J] (conserved when tau = 0).

        Works for a single state (shape (6,)) or a trajectory (shape (6, N)).
        """
        x = np.asarray(x, dtype=float)
        n = self.n_q
        qd, q = x[:n], x[n:]
        e, ed, thd = q[1:], qd[1:], qd[0]
        H = self.M[1:, 1:] - self.G
        ehe = np.einsum("i...,ij,j...->...", e, H, e)
        kin = 0.5 * (self.M[0, 0] + ehe) * thd**2 + thd * np.einsum("i,i...->...", self.M[0, 1:], ed) \
            + 0.5 * np.einsum("i...,ij,j...->...", ed, self.M[1:, 1:], ed)
        pot = 0.5 * np.einsum("i...,ij,j...->...", e, self.K[1:, 1:], e)
        return kin + pot

    def clamped_frequencies(self, hub_speed: float = 0.0) -> np.ndarray:
        """Frequencies of the elastic modes with the hub spun at a constant ``hub_speed`` [rad/s].

        From the nonlinear model's elastic equations, ``M_ee edd + (K_ee - Omega^2 H) e = 0``;
        at ``hub_speed = 0`` these are the hub-clamped (cantilever) frequencies.
        """
        from scipy.linalg import eigh

        H = self.M[1:, 1:] - self.G
        w2 = eigh(self.K[1:, 1:] - hub_speed**2 * H, self.M[1:, 1:], eigvals_only=True)
        return np.sqrt(np.sort(w2))

    def __repr__(self) -> str:
        return f"FlexibleArm({self.params!r})"
