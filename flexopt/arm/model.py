"""Assumed-modes model of the one-link flexible arm: linear and "quadratic in the deformation".

One element (the paper's model): generalised coordinates ``q = [theta, eta1, eta2]``, the hub
angle and the amplitudes of the two cubic Hermite shape functions ``phi1 = 3 xi^2 - 2 xi^3`` and
``phi2 = xi^2 - xi^3`` (``xi = x/L``) of a beam clamped at the hub radius. ``elements = N``
chains N such elements (:class:`FlexibleArm`), optionally reduced to fewer modes, damped, and
with appended residual modes.

State ordering (one ordering everywhere in flexopt, the paper's, velocities first)::

    x = [theta_dot, eta1_dot, eta2_dot, theta, eta1, eta2]        (one element: STATE_NAMES)
    x = [theta_dot, eta1_dot, ..., theta, eta1, ...]             (any size: FlexibleArm.state_names)

Under this ordering the paper's LQR gain (30) stabilises the model (tests/test_pathfollow_lqr.py).

Outputs of the linear model: tip position ``y = (r + L) theta + w(L)`` [m], joint angle ``theta``
[rad] and tip deflection ``w(L)`` [m], named ``"tip"``, ``"theta"``, ``"eta1"`` (for one element
``w(L) = eta1``: ``phi1(L) = 1``, ``phi2(L) = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from flexopt import validate
from flexopt.arm.params import IST_ARM, ArmParameters
from flexopt.errors import InvalidInputError

__all__ = ["FlexibleArm", "STATE_NAMES", "OUTPUT_NAMES", "even_poly_to_s"]

STATE_NAMES = ("theta_dot", "eta1_dot", "eta2_dot", "theta", "eta1", "eta2")
OUTPUT_NAMES = ("tip", "theta", "eta1")


# Hermite shape functions of one element in its local coordinate xi in [0, 1], coefficients lowest
# power first, for the node's (w, psi = -L w') with the factor each needs as a function of h/L.
_RIGHT = ((np.array([0.0, 0.0, 3.0, -2.0]), lambda hl: 1.0), (np.array([0.0, 0.0, 1.0, -1.0]), lambda hl: hl))
_LEFT = ((np.array([1.0, 0.0, -3.0, 2.0]), lambda hl: 1.0), (np.array([0.0, 1.0, -2.0, 1.0]), lambda hl: -hl))
_MAX_ELEMENTS = 64
_SCALAR_LIMIT = 2  # elastic coordinates up to which the scalar right-hand side is used


def _state_names(n_e: int, n_r: int = 0) -> tuple[str, ...]:
    pos = [f"eta{i + 1}" for i in range(n_e)] + [f"r{i + 1}" for i in range(n_r)]
    return ("theta_dot", *(f"{e}_dot" for e in pos), "theta", *pos)


def _modal_damping(M: np.ndarray, K: np.ndarray, zeta: np.ndarray):
    """Modal damping matrix ``M Phi diag(2 zeta omega) Phi^T M`` over the mass-normalised elastic
    modes of ``(K, M)`` (the rigid mode first, undamped); None without damping."""
    if not np.any(zeta):
        return None
    from scipy.linalg import eigh

    w2, Phi = eigh(K, M)  # mass-normalised, ascending: the rigid mode first
    om = np.sqrt(np.maximum(w2[1:], 0.0))
    Pe = M @ Phi[:, 1:]
    Cd = (Pe * (2.0 * zeta * om)) @ Pe.T
    return 0.5 * (Cd + Cd.T)


def _damping(value, modes: int) -> np.ndarray:
    """Damping ratio per kept elastic mode, each in [0, 1)."""
    if np.ndim(value) == 0:
        z = validate.number("damping_ratio", value, nonnegative=True, below=1.0)
        return np.full(modes, z)
    vals = list(value)
    if len(vals) != modes:
        raise InvalidInputError("damping_ratio", f"needs one ratio per kept elastic mode ({modes}), got {len(vals)}; "
                                                 "or give one number for every mode")
    return np.array([validate.number(f"damping_ratio[{i}]", v, nonnegative=True, below=1.0)
                     for i, v in enumerate(vals)])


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
    m_te: tuple  # (M12, M13, ...)
    m_ee: tuple  # n_e x n_e
    k_ee: tuple  # n_e x n_e
    h_ee: tuple  # M_ee - G, n_e x n_e
    m_ee_inv: tuple  # n_e x n_e
    damping: tuple | None  # n_q x n_q, None without damping


class FlexibleArm:
    """The assumed-modes (finite-element) model of a one-link flexible arm.

    The link is ``elements`` cubic Hermite beam elements of equal length ``h = L/elements``,
    clamped at the hub radius. Each node ``k = 1 .. elements`` carries two elastic degrees of
    freedom: its deflection ``w_k`` [m] and ``psi_k = -L w'(x_k)`` [m] (the slope scaled by the
    link length, so that one element is exactly the two shape functions of the module docstring).
    The elastic coordinates are ordered tip node first, ``[w_N, psi_N, w_{N-1}, psi_{N-1}, ...]``,
    so ``eta1`` is the tip deflection for every ``elements``.

    With ``modes`` below ``2 elements`` the elastic coordinates are replaced by the amplitudes of
    the first ``modes`` hub-clamped (cantilever) modes of the element model, each scaled to a unit
    tip deflection (a Ritz reduction: every matrix of the linear and the nonlinear model is
    projected on the same basis). ``damping_ratio`` adds modal damping ``zeta_i`` to every elastic
    mode ``i`` of the (reduced) arm, hub free: the damping matrix is
    ``M Phi diag(2 zeta_i omega_i) Phi^T M`` over the mass-normalised elastic modes, so the
    linear model's poles are exactly ``-zeta_i omega_i +- j omega_i sqrt(1 - zeta_i^2)`` and rigid
    rotation is not damped. The nonlinear model carries the same linear damping force.

    ``residual_modes = k`` makes the arm an evaluation plant: it appends the elastic modes
    ``n_e + 1 .. n_e + k`` of the undamped ``residual_elements``-element beam with the same
    parameters (hub free) as a linear modal bank, each mode ``i`` with its torque participation
    ``b_i`` and its participation ``c_i`` in each output, statically corrected: it adds
    ``b_i c_i (1/(s^2 + 2 zeta_i omega_i s + omega_i^2) - 1/omega_i^2)`` to every transfer function,
    so the arm's own model keeps its static and low-frequency behaviour (the correction is the
    feedthrough ``D``). In the nonlinear model the bank is driven by the applied torque and adds to
    the outputs (tip, hub angle, tip deflection) without coupling back into the arm's nonlinear
    dynamics. Designs refuse such an arm (:meth:`require_design_model`); :meth:`design_model` drops
    the bank.

    ``FlexibleArm(params)`` (one element, both DOF kept, no damping) is the paper's two-mode model.

    Parameters
    ----------
    params : ArmParameters, optional
        Physical parameters; defaults to the IST preset fitted to eq. (17).
    elements : int, optional
        Number of beam elements N >= 1 (default 1).
    modes : int, optional
        Elastic modes kept, 1 .. 2N (default all 2N: the element coordinates themselves).
    damping_ratio : float or sequence of float, optional
        Modal damping ratio in [0, 1) of every elastic mode (the kept ones, then the appended
        ones), or one per mode (default 0).
    residual_modes : int, optional
        Modes appended as an evaluation plant (default 0).
    residual_elements : int, optional
        Elements of the beam the appended modes come from (default 16).

    Attributes
    ----------
    n_q, n_x : int
        Generalised coordinates ``1 + n_e + residual_modes`` and states ``2 n_q`` (``n_e`` elastic
        coordinates of the arm itself).
    state_names : tuple of str
        ``theta_dot, eta1_dot .. eta{n_e}_dot, r1_dot .. r{k}_dot, theta, eta1 .. eta{n_e}, r1 ..
        r{k}`` (velocities first, as :data:`STATE_NAMES` for one element; ``r`` the appended modes).
    M, K, Cd : ndarray, shape (n_q, n_q)
        Mass, stiffness and damping matrices for ``q = [theta, eta1, ..., r1, ...]`` (the appended
        modes block-diagonal, mass-normalised; ``Cd`` None without damping).
    G : ndarray, shape (n_e, n_e)
        Geometric-stiffness (foreshortening) matrix of the elastic coordinates per unit
        ``theta_dot^2``; the nonlinear model (:meth:`qdd`) uses it.
    A, B, C, D : ndarray
        Linear state-space matrices for the state ordering :attr:`state_names` and outputs
        :data:`OUTPUT_NAMES` (``"eta1"`` is the tip deflection); shapes (n_x, n_x), (n_x, 1),
        (3, n_x), (3, 1).
    """

    def __init__(self, params: ArmParameters | None = None, *, elements: int = 1, modes: int | None = None,
                 damping_ratio=0.0, residual_modes: int = 0, residual_elements: int = 16):
        if params is None:
            params = IST_ARM
        if not isinstance(params, ArmParameters):
            raise TypeError(f"params must be ArmParameters, got {type(params).__name__}")
        self.params = params
        self.elements = validate.integer("elements", elements, minimum=1, maximum=_MAX_ELEMENTS)
        n_fe = 2 * self.elements
        self.modes = n_fe if modes is None else validate.integer("modes", modes, minimum=1, maximum=n_fe)
        self.residual_modes = validate.integer("residual_modes", residual_modes, minimum=0)
        self.residual_elements = validate.integer("residual_elements", residual_elements, minimum=1,
                                                  maximum=_MAX_ELEMENTS)
        if self.residual_modes and 2 * self.residual_elements < self.modes + self.residual_modes:
            raise InvalidInputError("residual_elements", f"{self.residual_elements} elements have "
                                    f"{2 * self.residual_elements} elastic modes, fewer than the {self.modes} kept "
                                    f"plus the {self.residual_modes} appended; use more residual_elements")
        self.damping_ratio = _damping(damping_ratio, self.modes + self.residual_modes)
        self.n_e = self.modes
        self.n_q = 1 + self.n_e + self.residual_modes
        self.n_x = 2 * self.n_q
        self.state_names = _state_names(self.n_e, self.residual_modes)
        self._build_matrices()

    # ------------------------------------------------------------------ matrices
    def _build_matrices(self):
        p = self.params
        r, L, rho_a, ei, mp = p.hub_radius, p.link_length, p.rho_a, p.ei, p.tip_mass
        N = self.elements
        h = L / N
        # Gauss-Legendre on each element, exact for the polynomial integrands (degree <= 15)
        xg, wg = np.polynomial.legendre.leggauss(8)
        P = np.polynomial.polynomial
        n_fe = 2 * N
        ng = xg.size
        x_local = 0.5 * h * (xg + 1.0)
        xi = x_local / h
        x = np.concatenate([e * h + x_local for e in range(N)])
        w = np.tile(0.5 * h * wg, N)
        phi = np.zeros((n_fe, N * ng))
        dphi = np.zeros_like(phi)
        ddphi = np.zeros_like(phi)
        local = {}  # the same on every element: (side, k) -> (value, slope, curvature) at the Gauss points
        for side, shapes in (("right", _RIGHT), ("left", _LEFT)):
            for k, (c, scale) in enumerate(shapes):
                sc = scale(h / L)
                local[side, k] = (sc * P.polyval(xi, c), sc * P.polyval(xi, P.polyder(c)) / h,
                                  sc * P.polyval(xi, P.polyder(c, 2)) / h**2)
        for e in range(N):
            cols = slice(e * ng, (e + 1) * ng)
            for node, side in ((e + 1, "right"), (e, "left")):
                if node == 0:
                    continue  # clamped at the hub radius
                for k in range(2):
                    row = 2 * (N - node) + k
                    phi[row, cols], dphi[row, cols], ddphi[row, cols] = local[side, k]
        phi_tip = np.zeros(n_fe)
        phi_tip[0] = 1.0  # w_N

        m_ee = (phi * (w * rho_a)) @ phi.T + mp * np.outer(phi_tip, phi_tip)
        k_ee = (ddphi * (w * ei)) @ ddphi.T
        m_te = phi @ (w * rho_a * (r + x)) + mp * (r + L) * phi_tip
        axial = rho_a * ((r + L) ** 2 - (r + x) ** 2) / 2.0 + mp * (r + L)  # centrifugal load / theta_dot^2
        g_ee = (dphi * (w * axial)) @ dphi.T
        tip_row = phi_tip
        if self.modes < n_fe:  # Ritz reduction on the hub-clamped modes, unit tip deflection each
            from scipy.linalg import eigh

            _, T = eigh(k_ee, m_ee, subset_by_index=[0, self.modes - 1])
            tip = T[0]
            if np.any(np.abs(tip) <= 1e-9 * np.max(np.abs(T), axis=0)):
                raise InvalidInputError("modes", "a kept cantilever mode does not move the tip; keep fewer modes")
            T = T / tip
            m_ee, k_ee, g_ee = T.T @ m_ee @ T, T.T @ k_ee @ T, T.T @ g_ee @ T
            m_te = m_te @ T
            tip_row = np.ones(self.modes)

        na = 1 + self.n_e  # the arm's own coordinates; the residual bank follows them
        Ma = np.zeros((na, na))
        Ka = np.zeros((na, na))
        Ma[0, 0] = p.hub_inertia + np.sum(w * rho_a * (r + x) ** 2) + mp * (r + L) ** 2
        Ma[0, 1:] = m_te
        Ma[1:, 0] = Ma[0, 1:]
        Ma[1:, 1:] = m_ee
        Ka[1:, 1:] = k_ee
        self.G = g_ee
        Cda = _modal_damping(Ma, Ka, self.damping_ratio[:self.n_e])
        Mainv = np.linalg.inv(Ma)
        bank = self._residual_bank() if self.residual_modes else None

        n = self.n_q
        if bank is None:
            M, K, Cd, Minv = Ma, Ka, Cda, Mainv
        else:
            om, zeta, b, _ = bank
            M, K, Minv = np.eye(n), np.zeros((n, n)), np.eye(n)
            M[:na, :na], K[:na, :na], Minv[:na, :na] = Ma, Ka, Mainv
            K[na:, na:] = np.diag(om**2)
            Cd = np.zeros((n, n))
            if Cda is not None:
                Cd[:na, :na] = Cda
            Cd[na:, na:] = np.diag(2.0 * zeta * om)
            Cd = Cd if np.any(Cd) else None
        self.M, self.K, self.Cd = M, K, Cd
        self._na, self._bank = na, bank
        self._b_in = np.zeros(n)  # the torque's generalised force on q: the hub, and each appended mode
        self._b_in[0] = 1.0
        if bank is not None:
            self._b_in[na:] = bank[2]

        A = np.zeros((self.n_x, self.n_x))
        A[:n, n:] = -Minv @ K
        if self.Cd is not None:
            A[:n, :n] = -Minv @ self.Cd
        A[n:, :n] = np.eye(n)
        B = np.zeros((self.n_x, 1))
        B[:na, 0] = Mainv[:, 0]
        C = np.zeros((3, self.n_x))
        D = np.zeros((3, 1))
        C[0, n + 0] = r + L  # tip = (r+L) theta + tip deflection
        C[0, n + 1:n + na] = tip_row
        C[1, n + 0] = 1.0
        C[2, n + 1:n + na] = tip_row
        if bank is not None:  # each appended mode adds c_o (p - b tau / omega^2) to output o
            om, _, b, c = bank
            B[na:n, 0] = b
            C[:, n + na:] = c
            D[:, 0] = -(c * b / om**2).sum(axis=1)
        self.A, self.B, self.C, self.D = A, B, C, D

    def _residual_bank(self):
        """The appended modes: ``(omega, zeta, b, c)`` with ``c`` of shape (3, k) (tip, theta, eta1).

        The elastic modes ``n_e + 1 .. n_e + k`` of the undamped ``residual_elements``-element beam
        with the same parameters, hub free, mass-normalised: ``b`` is the mode's torque
        participation (its hub-angle component, made > 0), ``c`` its participation in each output.
        """
        from scipy.linalg import eigh

        ref = FlexibleArm(self.params, elements=self.residual_elements)
        w2, Phi = eigh(ref.K, ref.M)
        cols = np.arange(1 + self.n_e, 1 + self.n_e + self.residual_modes)
        Phi = Phi[:, cols]
        b = Phi[0].copy()
        Phi = Phi * np.where(b < 0, -1.0, 1.0)
        b = Phi[0].copy()
        c = ref.C[:, ref.n_q:] @ Phi
        return np.sqrt(w2[cols]), self.damping_ratio[self.n_e:], b, c

    @property
    def rigid_inertia(self) -> float:
        """J0 = M11: inertia of hub, undeformed link and payload about the joint [kg m^2]."""
        return float(self.M[0, 0])

    @cached_property
    def _nl(self) -> _NonlinearConstants:
        t = lambda a: tuple(map(tuple, np.asarray(a, dtype=float).tolist()))  # noqa: E731
        na = self._na
        m_ee = self.M[1:na, 1:na]
        cd = None if self.Cd is None or not np.any(self.Cd[:na, :na]) else self.Cd[:na, :na]
        return _NonlinearConstants(
            j0=float(self.M[0, 0]),
            m_te=tuple(self.M[0, 1:na].tolist()),
            m_ee=t(m_ee),
            k_ee=t(self.K[1:na, 1:na]),
            h_ee=t(m_ee - self.G),
            m_ee_inv=t(np.linalg.inv(m_ee)),
            damping=None if cd is None else t(cd),
        )

    @cached_property
    def _nl_arrays(self) -> dict:
        """The nonlinear model's constants as arrays (the vectorised numpy right-hand side)."""
        na = self._na
        m_ee = self.M[1:na, 1:na]
        minv = np.linalg.inv(m_ee)
        m_te = self.M[0, 1:na]
        cd = None if self.Cd is None or not np.any(self.Cd[:na, :na]) else self.Cd[:na, :na]
        return {"h": m_ee - self.G, "k": self.K[1:na, 1:na], "minv": minv, "minv_m": minv @ m_te, "m_te": m_te,
                "schur0": float(self.M[0, 0] - m_te @ minv @ m_te), "cd": cd}

    # ----------------------------------------------------------- linear model
    def statespace(self):
        """The linear model as a python-control ``StateSpace`` (input torque, 3 outputs)."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, inputs=["tau"],
                          outputs=list(OUTPUT_NAMES), states=list(self.state_names))

    def output_matrix(self, output: str = "tip") -> np.ndarray:
        """Row ``C`` of one output (``"tip"``, ``"theta"``, ``"eta1"``: the tip deflection), shape (n_x,)."""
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

        Built from the poles, the transmission zeros (:meth:`zeros`) and the leading coefficient
        ``c M^-1 b`` (the Markov parameter ``C A B``), never by expanding determinants. Without damping both are even
        polynomials, formed in ``lambda = s^2`` from the symmetric problems ``det(K + lambda M) = 0``
        and ``det([[K + lambda M, b], [c, 0]]) = 0``, so the odd coefficients are exactly 0.
        Monomial coefficients lose accuracy as the degree grows (many elements): for analysis of
        large models use :meth:`zeros`, :meth:`poles` and the state space.
        """
        c = self.output_matrix(output)
        d = float(self.D[OUTPUT_NAMES.index(output), 0])
        # the feedthrough (appended modes), else c A b: every output reads positions only
        lead = d if d != 0.0 else float(c[self.n_q:] @ self.B[:self.n_q, 0])
        if lead == 0.0:
            raise InvalidInputError("output", f"output {output!r} has relative degree above 2: not supported")
        if self.Cd is None:
            den_lam = np.poly(-self.squared_natural_frequencies)  # prod (lambda + w^2), monic
            num_lam = lead * np.real(np.poly(self._zeros_lambda(c[self.n_q:], d)))
            return even_poly_to_s(num_lam), even_poly_to_s(den_lam)
        den = np.real(np.poly(self.poles()))
        den[-2:] = 0.0  # the rigid double integrator, exactly
        num = lead * np.real(np.poly(self.zeros(output)))
        return num, den

    def _zeros_lambda(self, cq: np.ndarray, d: float = 0.0) -> np.ndarray:
        """Zeros in ``lambda = s^2`` of an undamped output ``cq q + d tau``: the finite eigenvalues
        of the bordered pencil ``[[K, b], [cq, -d]] + lambda [[M, 0], [0, 0]]``."""
        from scipy.linalg import eig

        n = self.n_q
        Aa = np.zeros((n + 1, n + 1))
        Bb = np.zeros((n + 1, n + 1))
        Aa[:n, :n] = self.K
        Aa[:n, n] = self._b_in  # the torque on the hub angle (and on each appended mode)
        Aa[n, :n] = cq
        Aa[n, n] = -d
        Bb[:n, :n] = -self.M
        al, be = eig(Aa, Bb, right=False, homogeneous_eigvals=True)
        finite = np.abs(be) > 1e-12 * np.abs(al)
        lam = al[finite] / be[finite]
        return np.sort(np.real_if_close(lam, tol=1e6))

    def transfer_function(self, output: str = "tip"):
        """Torque-to-output transfer function as a python-control ``TransferFunction``."""
        import control

        num, den = self.tf_coefficients(output)
        return control.tf(num, den)

    def poles(self) -> np.ndarray:
        """Poles of the linear model (``+-j omega_i``, the rigid mode a double pole at 0)."""
        return np.sort_complex(np.linalg.eigvals(self.A))

    def zeros(self, output: str = "tip", *, static_correction: bool = True) -> np.ndarray:
        """Transmission zeros of torque -> output, sorted.

        Undamped: ``s = +-sqrt(lambda)`` of the bordered pencil in ``lambda = s^2`` (see
        :meth:`tf_coefficients`); damped: the finite generalised eigenvalues of the state-space
        (Rosenbrock) pencil. ``static_correction=False`` drops the appended modes' feedthrough
        (their static correction), to show what appending them uncorrected would do.
        """
        c = self.output_matrix(output)
        d = self.D[OUTPUT_NAMES.index(output):OUTPUT_NAMES.index(output) + 1]
        if not static_correction:
            d = np.zeros_like(d)
        if self.Cd is None:
            s = np.sqrt(self._zeros_lambda(c[self.n_q:], float(d[0, 0])).astype(complex))
            return np.sort_complex(np.concatenate([s, -s]))
        from scipy.linalg import eig

        n = self.n_x
        Aa = np.block([[self.A, self.B], [c[None, :], d]])
        Bb = np.zeros((n + 1, n + 1))
        Bb[:n, :n] = np.eye(n)
        al, be = eig(Aa, Bb, right=False, homogeneous_eigvals=True)
        finite = np.abs(be) > 1e-12 * np.abs(al)
        return np.sort_complex(al[finite] / be[finite])

    @property
    def rigid_gain(self) -> float:
        """``g = (r + L) / J0``: tip acceleration per unit torque of the rigid mode [m/(N m s^2)].

        The rigid mode is the hub angle alone (``K`` has a zero first row and column), so this is
        ``N(0) / (D(s)/s^2)(0)`` of the torque-to-tip transfer function for every model size.
        """
        return float(self.output_matrix("tip")[self.n_q] / self.M[0, 0])

    def tf_accuracy(self, output: str = "tip") -> float:
        """Largest relative error of :meth:`tf_coefficients`' monomial form against the state space,
        over frequencies spread across the poles and zeros (round-off grows with the model size)."""
        num, den = self.tf_coefficients(output)
        w_all = np.abs(np.concatenate([self.poles(), self.zeros(output)]))
        w_all = w_all[w_all > 0]
        w = np.geomspace(0.3 * w_all.min(), 3.0 * w_all.max(), 40)
        s = 1j * w
        c = self.output_matrix(output)
        d = float(self.D[OUTPUT_NAMES.index(output), 0])
        ref = np.array([c @ np.linalg.solve(si * np.eye(self.n_x) - self.A, self.B[:, 0]) + d for si in s])
        with np.errstate(all="ignore"):
            err = np.max(np.abs(np.polyval(num, s) / np.polyval(den, s) - ref) / np.abs(ref))
        return float(err) if np.isfinite(err) else float("inf")

    # -------------------------------------------------------- nonlinear model
    def qdd(self, q, qd, tau):
        """Accelerations of the nonlinear model "quadratic in the deformation".

        The rotating inextensible beam with its foreshortening ``u(x) = -1/2 int_0^x v'^2`` kept to
        second order in ``eta`` (checked in tests/test_nonlinear_model.py). Written once in scalar
        arithmetic so that it works for floats and for CasADi symbols alike::

            [J0 + e'He] thdd + m'edd + 2 thd e'H ed + (Cd qd)_0 = tau
            m thdd + M_ee edd + [K_ee - thd^2 H] e + (Cd qd)_e = 0,   H = M_ee - G

        (``Cd`` the modal damping matrix, absent without damping).

        Parameters
        ----------
        q, qd : sequence of n_q scalars
            ``[theta, eta1, ...]`` and their rates.
        tau : scalar
            Hub torque [N m].

        Returns
        -------
        list of n_q scalars: ``[theta_ddot, eta1_ddot, ...]``.
        """
        c = self._nl
        nm = self.n_e
        na = self._na
        e = [q[1 + i] for i in range(nm)]
        ed = [qd[1 + i] for i in range(nm)]
        thd = qd[0]
        he = [sum(c.h_ee[i][j] * e[j] for j in range(nm)) for i in range(nm)]
        ehe = sum(e[i] * he[i] for i in range(nm))
        edhe = sum(ed[i] * he[i] for i in range(nm))
        thd2 = thd * thd
        f_th = tau - 2.0 * thd * edhe
        f_e = [-sum((c.k_ee[i][j] - thd2 * c.h_ee[i][j]) * e[j] for j in range(nm)) for i in range(nm)]
        if c.damping is not None:
            f_th = f_th - sum(c.damping[0][j] * qd[j] for j in range(nm + 1))
            f_e = [f_e[i] - sum(c.damping[1 + i][j] * qd[j] for j in range(nm + 1)) for i in range(nm)]
        # block elimination with the constant M_ee: edd = M_ee^-1 (f_e - m thdd)
        minv_fe = [sum(c.m_ee_inv[i][j] * f_e[j] for j in range(nm)) for i in range(nm)]
        minv_m = [sum(c.m_ee_inv[i][j] * c.m_te[j] for j in range(nm)) for i in range(nm)]
        schur = c.j0 + ehe - sum(c.m_te[i] * minv_m[i] for i in range(nm))
        thdd = (f_th - sum(c.m_te[i] * minv_fe[i] for i in range(nm))) / schur
        edd = [minv_fe[i] - minv_m[i] * thdd for i in range(nm)]
        if self._bank is None:
            return [thdd, *edd]
        om, zeta, b, _ = self._bank  # the appended modes: linear, driven by the torque alone
        pdd = [-float(om[j] ** 2) * q[na + j] - float(2.0 * zeta[j] * om[j]) * qd[na + j] + float(b[j]) * tau
               for j in range(self.residual_modes)]
        return [thdd, *edd, *pdd]

    def _qdd_arrays(self, x, tau) -> np.ndarray:
        """:meth:`qdd` in numpy matrix arithmetic (same equations), for states with many coordinates."""
        a = self._nl_arrays
        n, na = self.n_q, self._na
        qd, e = x[:na], x[n + 1:n + na]
        thd, ed = qd[0], qd[1:]
        he = a["h"] @ e
        f_th = tau - 2.0 * thd * (ed @ he)
        f_e = -(a["k"] @ e) + thd * thd * he
        if a["cd"] is not None:
            cq = a["cd"] @ qd
            f_th -= cq[0]
            f_e -= cq[1:]
        minv_fe = a["minv"] @ f_e
        thdd = (f_th - a["m_te"] @ minv_fe) / (a["schur0"] + e @ he)
        if self._bank is None:
            return np.concatenate([[thdd], minv_fe - a["minv_m"] * thdd])
        om, zeta, b, _ = self._bank
        pdd = -om**2 * x[n + na:] - 2.0 * zeta * om * x[na:n] + b * tau
        return np.concatenate([[thdd], minv_fe - a["minv_m"] * thdd, pdd])

    @cached_property
    def _schur0(self) -> float:
        c = self._nl
        nm = self.n_e
        return c.j0 - sum(c.m_te[i] * c.m_ee_inv[i][j] * c.m_te[j] for i in range(nm) for j in range(nm))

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
        x : array_like, shape (n_x,) or (n_x, N)
            State(s), velocities first (only the deformation ``eta1, ...`` enters).

        Returns
        -------
        float or ndarray, shape (N,)
        """
        x = np.asarray(x, dtype=float)
        e = x[self.n_q + 1:self.n_q + self._na]
        if self.n_e > _SCALAR_LIMIT:
            ehe = np.einsum("i...,ij,j...->...", e, self._nl_arrays["h"], e)
        else:
            c = self._nl
            nm = self.n_e
            ehe = sum(e[i] * c.h_ee[i][j] * e[j] for i in range(nm) for j in range(nm))
        return (self._schur0 + ehe) / self._schur0

    def nonlinear_rhs(self, x, tau) -> np.ndarray:
        """``dx/dt`` of the nonlinear model for a numpy state ``x`` (shape (n_x,)) and torque.

        Scalar arithmetic (:meth:`qdd`) for up to two elastic coordinates, where it is the faster;
        numpy matrix arithmetic beyond.
        """
        n = self.n_q
        if self.n_e > _SCALAR_LIMIT or self._bank is not None:
            return np.concatenate([self._qdd_arrays(x, tau), x[:n]])
        acc = self.qdd(x[n:], x[:n], tau)
        return np.array([*acc, *x[:n]])

    def linear_rhs(self, x, tau) -> np.ndarray:
        """``dx/dt = A x + B tau`` for a numpy state ``x`` (shape (n_x,))."""
        return self.A @ x + self.B[:, 0] * tau

    def casadi_rhs(self, kind: str = "nonlinear"):
        """CasADi ``Function('rhs', [x(n_x), tau], [xdot(n_x)])`` of the nonlinear (or linear) model."""
        import casadi as ca

        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("tau")
        if kind == "nonlinear":
            n = self.n_q
            acc = self.qdd([x[n + i] for i in range(n)], [x[i] for i in range(n)], u)
            xdot = ca.vertcat(*acc, *(x[i] for i in range(n)))
        elif kind == "linear":
            xdot = ca.mtimes(ca.DM(self.A), x) + ca.DM(self.B) * u
        else:
            raise InvalidInputError("kind", f"must be 'linear' or 'nonlinear', got {kind!r}")
        return ca.Function("rhs", [x, u], [xdot], ["x", "tau"], ["xdot"])

    def energy(self, x) -> float:
        """Total mechanical energy of the nonlinear model [J] (conserved when tau = 0).

        Works for a single state (shape (n_x,)) or a trajectory (shape (n_x, N)). With damping it
        decreases by the dissipated power ``qd' Cd qd``. Appended modes add their modal energy
        ``(p'^2 + omega^2 p^2)/2`` (mass-normalised).
        """
        x = np.asarray(x, dtype=float)
        n, na = self.n_q, self._na
        qd, q = x[:na], x[n:n + na]
        e, ed, thd = q[1:], qd[1:], qd[0]
        H = self.M[1:na, 1:na] - self.G
        ehe = np.einsum("i...,ij,j...->...", e, H, e)
        kin = 0.5 * (self.M[0, 0] + ehe) * thd**2 + thd * np.einsum("i,i...->...", self.M[0, 1:na], ed) \
            + 0.5 * np.einsum("i...,ij,j...->...", ed, self.M[1:na, 1:na], ed)
        pot = 0.5 * np.einsum("i...,ij,j...->...", e, self.K[1:na, 1:na], e)
        if self._bank is not None:
            om = self._bank[0].reshape((-1,) + (1,) * (x.ndim - 1))
            kin = kin + 0.5 * np.sum(x[na:n] ** 2, axis=0)
            pot = pot + 0.5 * np.sum((om * x[n + na:]) ** 2, axis=0)
        return kin + pot

    def clamped_frequencies(self, hub_speed: float = 0.0) -> np.ndarray:
        """Frequencies of the elastic modes with the hub spun at a constant ``hub_speed`` [rad/s].

        From the nonlinear model's elastic equations, ``M_ee edd + (K_ee - Omega^2 H) e = 0``;
        at ``hub_speed = 0`` these are the hub-clamped (cantilever) frequencies (of the arm's own
        coordinates: appended modes are not included).
        """
        from scipy.linalg import eigh

        na = self._na
        H = self.M[1:na, 1:na] - self.G
        w2 = eigh(self.K[1:na, 1:na] - hub_speed**2 * H, self.M[1:na, 1:na], eigvals_only=True)
        return np.sqrt(np.sort(w2))

    @property
    def discretisation(self) -> dict:
        """``elements``, ``modes``, ``damping_ratio`` (one float when all modes share it),
        ``residual_modes`` and ``residual_elements``: the keyword arguments that rebuild this model."""
        z = self.damping_ratio
        return {"elements": self.elements, "modes": self.modes,
                "damping_ratio": float(z[0]) if np.all(z == z[0]) else z.tolist(),
                "residual_modes": self.residual_modes, "residual_elements": self.residual_elements}

    def with_params(self, params: ArmParameters) -> "FlexibleArm":
        """The same discretisation (elements, modes, damping) on other physical parameters."""
        return FlexibleArm(params, elements=self.elements, modes=self.modes, damping_ratio=self.damping_ratio,
                           residual_modes=self.residual_modes, residual_elements=self.residual_elements)

    @property
    def residual_bank(self):
        """The appended modes as ``(omega, zeta, b, c)`` (``c`` shape (3, k): tip, theta, tip
        deflection), or None without any."""
        return self._bank

    @property
    def domain_form(self) -> tuple[float, np.ndarray]:
        """``(s0, H)`` of :meth:`mass_matrix_margin`: the margin is ``(s0 + e' H e) / s0`` over the
        arm's own elastic coordinates ``e``."""
        a = self._nl_arrays
        return a["schur0"], a["h"]

    def require_design_model(self, field: str = "arm") -> None:
        """Raise :class:`~flexopt.errors.InvalidInputError` (``field``) if this arm appends residual
        modes: designs take the arm's own model, the appended modes belong to the evaluation plant."""
        if self.residual_modes:
            raise InvalidInputError(field, f"this arm appends {self.residual_modes} residual modes: it is an "
                                           "evaluation plant (the modes a design ignores, statically corrected); "
                                           "design on arm.design_model(), i.e. without residual_modes")

    def design_model(self) -> "FlexibleArm":
        """This arm without its appended modes (itself when it has none): the model designs use."""
        if not self.residual_modes:
            return self
        return FlexibleArm(self.params, elements=self.elements, modes=self.modes,
                           damping_ratio=self.damping_ratio[:self.n_e])

    def scaled(self, **factors: float) -> "FlexibleArm":
        """:meth:`with_params` of ``params.scaled(**factors)``, e.g. ``scaled(ei=1.05)`` (mismatch studies)."""
        return self.with_params(self.params.scaled(**factors))

    def __repr__(self) -> str:
        if self.elements == 1 and self.modes == 2 and not np.any(self.damping_ratio) and not self.residual_modes:
            return f"FlexibleArm({self.params!r})"
        d = ", ".join(f"{k}={v!r}" for k, v in self.discretisation.items())
        return f"FlexibleArm({self.params!r}, {d})"
