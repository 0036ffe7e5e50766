"""Modal realisation of the linear plant and exact responses to piecewise-constant torques.

A :class:`ModalModel` is the plant written as independent second-order blocks driven by the
same torque ``tau`` [N m]::

    p_0'' = b_0 tau                                   (rigid mode, double integrator)
    p_i'' = -omega_i^2 p_i - 2 zeta_i omega_i p_i' + b_i tau      (i = 1 .. n_modes - 1)
    y_o   = sum_i cp[o, i] p_i + cv[o, i] p_i'         (every named output o)

This realisation is well conditioned (each block is scaled on its own), and its zero-order
hold is exact in closed form. Each flexible block is handled through its complex eigen-coordinate
``w_i = v_i - conj(lambda_i) p_i`` (``lambda_i = -zeta_i omega_i + j omega_di``), which obeys
``w' = lambda w + b tau``; for a piecewise-constant torque on edges ``e_0 < ... < e_N``::

    w(t) = sum_j exp(lambda (t - e_{j+1})) (exp(lambda h_j) - 1)/lambda b u_j    (full intervals)

so the response at any set of times is a matrix product (:func:`response_matrix`) and a
simulation is vectorised (:func:`simulate_pc`), both exact up to round-off. :func:`modal_model`
is the one constructor from an arm, its parameters or a transfer-function plant.

Modal state layout used by every function here: ``z = [p_0, v_0, p_1, v_1, ...]``, shape
``(2 n_modes,)``, velocities ``v_i = p_i'``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from flexopt.arm import ArmParameters, FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.plant import as_plant

__all__ = ["ModalModel", "modal_model", "phi1", "response_matrix", "simulate_pc", "terminal_state", "free_response"]


def phi1(lam: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``(exp(lam h) - 1)/lam`` evaluated without cancellation (``h`` where ``lam = 0``)."""
    lam = np.asarray(lam, dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.expm1(lam * h) / lam
    return np.where(lam == 0, h + 0j, out)


@dataclass(frozen=True)
class ModalModel:
    """A SISO-input plant in modal form (rigid mode first), with named outputs.

    Attributes
    ----------
    omega : ndarray, shape (n_modes,)
        Natural frequencies [rad/s]; ``omega[0] = 0`` is the rigid mode.
    zeta : ndarray, shape (n_modes,)
        Damping ratios (0 for the undamped arm); ``zeta[0]`` is unused.
    b : ndarray, shape (n_modes,)
        Input gain of each mode.
    outputs : mapping str -> (cp, cv)
        Output rows on the modal positions and velocities, each an ndarray of shape (n_modes,).
        Always contains ``"tip"`` [m]; arm models also ``"theta"`` [rad], ``"eta1"`` [m],
        ``"theta_dot"`` [rad/s] and ``"eta1_dot"`` [m/s].
    name : str
        Label for reports.
    """

    omega: np.ndarray
    zeta: np.ndarray
    b: np.ndarray
    outputs: MappingProxyType
    name: str = field(default="plant", compare=False)

    def __post_init__(self):
        om = np.asarray(self.omega, float)
        ze = np.asarray(self.zeta, float)
        b = np.asarray(self.b, float)
        if om.ndim != 1 or om.shape != ze.shape or om.shape != b.shape or om.size < 1 or om[0] != 0.0:
            raise InvalidInputError("plant", "a modal model needs matching 1-D omega, zeta, b with a rigid mode first")
        if np.any(om[1:] <= 0) or np.any(ze[1:] < 0) or np.any(ze[1:] >= 1):
            raise InvalidInputError("plant", "flexible modes need omega > 0 and 0 <= zeta < 1 (oscillatory poles)")
        outs = {}
        for k, (cp, cv) in dict(self.outputs).items():
            cp, cv = np.asarray(cp, float), np.asarray(cv, float)
            if cp.shape != om.shape or cv.shape != om.shape:
                raise InvalidInputError("plant", f"output {k!r} rows must have shape {om.shape}")
            outs[k] = (cp, cv)
        if "tip" not in outs:
            raise InvalidInputError("plant", "a modal model needs a 'tip' output")
        for a in (om, ze, b):
            a.setflags(write=False)
        object.__setattr__(self, "omega", om)
        object.__setattr__(self, "zeta", ze)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "outputs", MappingProxyType(outs))

    # ------------------------------------------------------------------ factories
    @classmethod
    def from_arm(cls, arm) -> "ModalModel":
        """Modal form of a :class:`~flexopt.arm.FlexibleArm`'s linear model (mass-normalised modes).

        ``K phi = omega^2 M phi`` with ``phi^T M phi = 1``; ``q = Phi p``; ``b = Phi^T e_theta``
        (torque acts on the hub angle). Signs are fixed so that ``b_i > 0``. The arm's modal damping
        ``damping_ratio`` is diagonal in these coordinates and becomes ``zeta`` exactly.
        """
        from scipy.linalg import eigh

        arm.require_design_model()  # a modal model has no feedthrough
        w2, Phi = eigh(arm.K, arm.M)
        order = np.argsort(w2)
        w2, Phi = w2[order], Phi[:, order]
        w2[np.abs(w2) < 1e-12 * np.max(np.abs(w2))] = 0.0
        if w2[0] != 0.0 or np.any(w2[1:] <= 0):
            raise InvalidInputError("arm", "expected one rigid mode and positive flexible frequencies")
        b = Phi[0, :].copy()
        sign = np.where(b < 0, -1.0, 1.0)
        Phi = Phi * sign
        b = b * sign
        n = arm.n_q
        zero = np.zeros(n)
        c_tip = arm.output_matrix("tip")[n:]
        c_th = arm.output_matrix("theta")[n:]
        c_e1 = arm.output_matrix("eta1")[n:]
        outputs = {
            "tip": (c_tip @ Phi, zero),
            "theta": (c_th @ Phi, zero),
            "eta1": (c_e1 @ Phi, zero),
            "theta_dot": (zero, c_th @ Phi),
            "eta1_dot": (zero, c_e1 @ Phi),
        }
        zeta = np.concatenate([[0.0], arm.damping_ratio])  # the arm's damping is modal, diagonal here
        return cls(np.sqrt(w2), zeta, b, outputs, name=f"arm:{arm.params.name}")

    @classmethod
    def from_plant(cls, plant) -> "ModalModel":
        """Modal form of a strictly proper :class:`~flexopt.plant.TransferFunctionPlant` (output ``"tip"``).

        The denominator must be ``s^2 D0(s)`` with ``D0(0) != 0`` and simple complex roots
        (a rigid double integrator plus oscillatory modes, as eq. (17)). Partial fractions:
        ``N/(s^2 D0) = g/s^2 + h/s + sum (a_i s + c_i)/(s^2 + 2 zeta_i omega_i s + omega_i^2)``.
        """
        num, den = np.asarray(plant.num, float), np.asarray(plant.den, float)
        if num.size >= den.size:
            raise InvalidInputError("plant.num", "the direct design needs a strictly proper plant (deg N < deg D)")
        if den.size < 3 or den[-1] != 0.0 or den[-2] != 0.0 or (den.size > 3 and den[-3] == 0.0):
            raise InvalidInputError("plant.den", "the direct design needs exactly a double pole at s = 0 "
                                                 "(rigid body): den must end in ..., d2 != 0, 0, 0")
        d0 = den[:-2]
        poles = np.roots(d0) if d0.size > 1 else np.zeros(0, complex)
        up = poles[poles.imag > 0]
        if 2 * up.size != poles.size or np.any(np.abs(poles.imag) <= 1e-12 * np.abs(poles)):
            raise InvalidInputError("plant.den", "besides the double pole at 0 every pole must be one of a complex "
                                                 f"(oscillatory) pair; got poles {np.round(poles, 6).tolist()}")
        if up.size > 1:
            d = np.where(np.eye(up.size, dtype=bool), np.inf, np.abs(up[:, None] - up[None, :]))
            if np.min(d) <= 1e-9 * np.max(np.abs(up)):
                raise InvalidInputError("plant.den", "repeated oscillatory poles are not supported")
        up = up[np.argsort(np.abs(up))]
        up = np.where(np.abs(up.real) <= 1e-9 * np.abs(up), 1j * up.imag, up)  # undamped to round-off
        N = lambda s: np.polyval(num, s)  # noqa: E731
        D0 = lambda s: np.polyval(d0, s)  # noqa: E731
        dD0 = np.polyder(d0) if d0.size > 1 else np.zeros(1)
        g = N(0.0) / D0(0.0)
        h = (np.polyval(np.polyder(num), 0.0) * D0(0.0) - N(0.0) * np.polyval(dD0, 0.0)) / D0(0.0) ** 2 \
            if num.size > 1 else -N(0.0) * np.polyval(dD0, 0.0) / D0(0.0) ** 2
        omega, zeta, cp, cv = [0.0], [0.0], [float(g)], [float(h)]
        for p in up:
            r = N(p) / (p**2 * np.polyval(dD0, p))  # residue of N/(s^2 D0) at p
            omega.append(float(abs(p)))
            zeta.append(float(-p.real / abs(p)))
            cv.append(float(2.0 * r.real))
            cp.append(float(-2.0 * (r * np.conj(p)).real))
        n = len(omega)
        return cls(np.array(omega), np.array(zeta), np.ones(n), {"tip": (np.array(cp), np.array(cv))},
                   name=getattr(plant, "name", "plant"))

    # ------------------------------------------------------------------ properties
    @property
    def n_modes(self) -> int:
        return int(self.omega.size)

    @property
    def lam(self) -> np.ndarray:
        """Eigenvalue with positive imaginary part of each flexible mode, shape (n_modes - 1,)."""
        om, ze = self.omega[1:], self.zeta[1:]
        return -ze * om + 1j * om * np.sqrt(1.0 - ze**2)

    @property
    def rigid_gain(self) -> float:
        """Steady tip acceleration per unit torque of the rigid mode, ``g`` [m/(N m s^2)]."""
        return float(self.outputs["tip"][0][0] * self.b[0])

    def output(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(cp, cv)`` rows of one output."""
        try:
            return self.outputs[name]
        except KeyError:
            raise InvalidInputError("output", f"this plant has no output {name!r}; available: "
                                              f"{', '.join(self.outputs)} (limits on eta1 or theta_dot need "
                                              "the arm model, not a num/den plant)") from None

    def mode_amplitude_weights(self) -> np.ndarray:
        """Tip amplitude per unit ``|w_i|`` of each flexible mode, shape (n_modes - 1,)."""
        cp, cv = self.outputs["tip"]
        lam = self.lam
        # y_i = cp p + cv v with p = Im w / wd, v = Re w + Re(lam) p  ->  y_i = Re(w * k_i)
        k = cv[1:] - 1j * (cp[1:] + cv[1:] * lam.real) / lam.imag
        return np.abs(k)

    def statespace(self):
        """``(A, B, C, names)`` of the modal state space (layout ``[p_0, v_0, p_1, v_1, ...]``)."""
        n = self.n_modes
        A = np.zeros((2 * n, 2 * n))
        B = np.zeros((2 * n, 1))
        for i in range(n):
            A[2 * i, 2 * i + 1] = 1.0
            A[2 * i + 1, 2 * i] = -self.omega[i] ** 2
            A[2 * i + 1, 2 * i + 1] = -2.0 * self.zeta[i] * self.omega[i]
            B[2 * i + 1, 0] = self.b[i]
        names = tuple(self.outputs)
        C = np.zeros((len(names), 2 * n))
        for r, k in enumerate(names):
            C[r, 0::2], C[r, 1::2] = self.outputs[k]
        return A, B, C, names


def modal_model(plant, key: str = "model") -> ModalModel:
    """A :class:`ModalModel` from a FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel.

    A SISO python-control ``TransferFunction`` or ``StateSpace`` is taken as its
    :class:`~flexopt.plant.TransferFunctionPlant` (:func:`~flexopt.plant.as_plant`). ``key`` names the
    input in the :class:`~flexopt.errors.InvalidInputError` raised for anything else.
    """
    plant = as_plant(plant, key)
    if isinstance(plant, ModalModel):
        return plant
    if isinstance(plant, ArmParameters):
        return ModalModel.from_arm(FlexibleArm(plant))
    if isinstance(plant, FlexibleArm):
        return ModalModel.from_arm(plant)
    if hasattr(plant, "num") and hasattr(plant, "den"):
        return ModalModel.from_plant(plant)
    raise InvalidInputError(key, f"cannot build a modal model from {type(plant).__name__}; give a FlexibleArm, "
                                 "ArmParameters, TransferFunctionPlant or ModalModel")


def _rows_from_w(model: ModalModel, name: str, W: np.ndarray, P0: np.ndarray, V0: np.ndarray) -> np.ndarray:
    """Assemble an output from the rigid ``p_0, v_0`` parts and the flexible ``w`` parts.

    ``W`` has the flexible mode on axis 0: shape (n_modes - 1, ...); ``P0``/``V0`` shape (...).
    """
    cp, cv = model.output(name)
    lam = model.lam
    shape = (-1,) + (1,) * (W.ndim - 1)
    p = W.imag / lam.imag.reshape(shape)
    v = W.real + lam.real.reshape(shape) * p
    out = cp[0] * P0 + cv[0] * V0
    out = out + np.sum(cp[1:].reshape(shape) * p + cv[1:].reshape(shape) * v, axis=0)
    return out


def _check_edges(edges) -> np.ndarray:
    e = np.asarray(edges, float)
    if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0) or not np.all(np.isfinite(e)):
        raise InvalidInputError("torque.edges", "must be a strictly increasing 1-D array of >= 2 finite times")
    return e


def response_matrix(model: ModalModel, name: str, edges, t) -> np.ndarray:
    """Linear map from piecewise-constant torque values to an output at given times.

    Parameters
    ----------
    model : ModalModel
    name : str
        Output name (``"tip"``, ``"eta1"``, ``"theta_dot"``, ...).
    edges : array_like, shape (N + 1,)
        Interval edges [s]; torque ``u_j`` on ``[e_j, e_{j+1})``, zero before ``e_0`` and after ``e_N``.
    t : array_like, shape (n_t,)
        Evaluation times [s].

    Returns
    -------
    ndarray, shape (n_t, N)
        ``y(t) = G @ u`` from rest at ``e_0``, exact.
    """
    e = _check_edges(edges)
    t = np.atleast_1d(np.asarray(t, float))
    lo, hi = e[None, :-1], e[None, 1:]
    hj = hi - lo
    tt = t[:, None]
    d = np.clip(tt - lo, 0.0, hj)  # time spent in interval j before t, (n_t, N)
    b = model.b
    V0 = b[0] * d
    P0 = b[0] * (d * (tt - lo) - 0.5 * d**2)
    lam = model.lam[:, None, None]
    # w(t) contribution of u_j: exp(lam (t - lo - d)) * (exp(lam d) - 1)/lam * b
    W = np.exp(lam * (tt - lo - d)[None]) * phi1(lam, d[None]) * b[1:, None, None]
    return _rows_from_w(model, name, W, P0, V0)


def terminal_state(model: ModalModel, edges, values) -> np.ndarray:
    """Modal state ``z`` (layout ``[p_0, v_0, p_1, v_1, ...]``) at the last edge, from rest at the first."""
    e = _check_edges(edges)
    u = np.asarray(values, float)
    T = e[-1]
    h = np.diff(e)
    b = model.b
    z = np.zeros(2 * model.n_modes)
    z[1] = b[0] * np.sum(h * u)
    z[0] = b[0] * np.sum(h * u * (T - 0.5 * (e[:-1] + e[1:])))
    lam = model.lam[:, None]
    w = np.sum(np.exp(lam * (T - e[None, 1:])) * phi1(lam, h[None]) * b[1:, None] * u[None], axis=1)
    p = w.imag / model.lam.imag
    z[2::2] = p
    z[3::2] = w.real + model.lam.real * p
    return z


def free_response(model: ModalModel, name: str, z0: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Output at times ``tau`` [s] after a state ``z0`` with zero torque, shape like ``tau``."""
    tau = np.asarray(tau, float)
    z0 = np.asarray(z0, float)
    lam = model.lam
    p, v = z0[2::2], z0[3::2]
    w0 = v - np.conj(lam) * p
    shape = (-1,) + (1,) * tau.ndim
    W = w0.reshape(shape) * np.exp(lam.reshape(shape) * tau[None])
    P0 = z0[0] + z0[1] * tau
    V0 = np.full(tau.shape, z0[1])
    return _rows_from_w(model, name, W, P0, V0)


def simulate_pc(model: ModalModel, edges, values, t, names=("tip",)) -> dict:
    """Outputs at times ``t`` for a piecewise-constant torque applied from rest (exact, vectorised).

    Parameters
    ----------
    edges : array_like, shape (N + 1,)
    values : array_like, shape (N,)
        Torque on each interval [N m]; zero outside ``[e_0, e_N)``.
    t : array_like, shape (n_t,)
    names : sequence of str

    Returns
    -------
    dict name -> ndarray, shape (n_t,)
    """
    e = _check_edges(edges)
    u = np.asarray(values, float)
    if u.shape != (e.size - 1,):
        raise InvalidInputError("torque.values", f"need {e.size - 1} values for {e.size} edges, got {u.shape}")
    t = np.atleast_1d(np.asarray(t, float))
    h = np.diff(e)
    b = model.b
    lam = model.lam[:, None]
    # prefix sums at the edges, anchored at each edge time to stay well scaled (|exp(lam t)| = 1 undamped)
    imp = np.concatenate([[0.0], np.cumsum(h * u)])
    mom = np.concatenate([[0.0], np.cumsum(h * u * 0.5 * (e[:-1] + e[1:]))])
    terms = np.exp(-lam * e[None, 1:]) * phi1(lam, h[None]) * b[1:, None] * u[None]
    S = np.concatenate([np.zeros((lam.shape[0], 1), complex), np.cumsum(terms, axis=1)], axis=1)
    k = np.clip(np.searchsorted(e, t, side="right") - 1, 0, e.size - 1)  # edge at or before t
    before = t < e[0]
    ek = e[k]
    uk = np.where(k < u.size, u[np.minimum(k, u.size - 1)], 0.0)
    uk = np.where(before, 0.0, uk)
    dt = np.where(before, 0.0, t - ek)
    v_k = b[0] * imp[k]
    p_k = b[0] * (ek * imp[k] - mom[k])
    V0 = v_k + b[0] * uk * dt
    P0 = p_k + v_k * dt + 0.5 * b[0] * uk * dt**2
    W = np.exp(lam * t[None]) * S[:, k] + phi1(lam, dt[None]) * b[1:, None] * uk[None]
    out = {}
    for name in names:
        y = _rows_from_w(model, name, W, P0, V0)
        out[name] = np.where(before, 0.0, y)
    return out
