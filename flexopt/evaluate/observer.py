"""The steady-state discrete Kalman filter on the design model, and the sampled closed loop's
spectral radius (the stability of a sampled law with its observer on the evaluation arm)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SolverError
from flexopt.evaluate.controllers import ordered_dot
from flexopt.evaluate.spec import Actuator, Sensing

__all__ = ["zoh", "with_lag", "KalmanObserver", "kalman_observer", "sampled_loop_spectral_radius", "state_feedback_loop_matrix",
           "joint_pd_loop_matrix", "least_stable_mode", "ENCODER_FLOOR_RAD", "TIP_FLOOR_M"]

#: Measurement standard deviations the filter assumes at least, where the sensing is exact
#: (encoder_counts None, tip_noise_m 0): a filter needs a positive definite R.
ENCODER_FLOOR_RAD = 1e-6
TIP_FLOOR_M = 1e-7


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(Ad, Bd)`` (one matrix exponential)."""
    n, m = B.shape
    E = np.zeros((n + m, n + m))
    E[:n, :n], E[:n, n:] = A, B
    F = expm(E * dt)
    return F[:n, :n], F[:n, n:]


def with_lag(A: np.ndarray, B: np.ndarray, bandwidth_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``x' = A x + B u`` driven through the amplifier's first-order lag ``tau_a' = w (u - tau_a)``,
    ``w = 2 pi bandwidth_hz``: ``(Aw, Bw)`` of the state ``[x; tau_a]`` (the lag's torque the last entry;
    ``B`` one column)."""
    n = A.shape[0]
    w = 2.0 * np.pi * bandwidth_hz
    Aw = np.block([[A, B], [np.zeros((1, n)), -w * np.ones((1, 1))]])
    Bw = np.vstack([np.zeros((n, 1)), [[w]]])
    return Aw, Bw


@dataclass(frozen=True)
class KalmanObserver:
    """A current-estimate steady-state Kalman filter (immutable gains; the state lives in the runner).

    At sample k: ``xh = xp + L (z_k - Cm xp)`` (``z = [theta_meas, y_meas]``), the law uses
    ``xh`` (its first :attr:`n_design` entries), then ``xp = Ad xh + Bd u_k`` with ``u_k`` the
    torque the controller knows is applied over the interval (its command clipped to the known
    saturation; with the amplifier's lag in the model, the command the lag is fed with). The
    products are summed left to right (:func:`~flexopt.evaluate.controllers.ordered_dot`;
    :meth:`correct_terms`, :meth:`predict_terms` on any number type, for the runner's compiled
    route).

    Attributes
    ----------
    Ad, Bd : ndarray
        The filter model's ZOH discretisation at the control rate: the design model's, or the
        design model augmented with the amplifier's lag (state ``[x; tau_a]``).
    Cm : ndarray, shape (2, n)
        Measured outputs of the filter model: hub angle, tip position.
    L : ndarray, shape (n, 2)
        Filter gain.
    Q, R : ndarray
        The covariances it was computed with.
    lag_bandwidth_hz : float or None
        The amplifier lag in the model (its state the last one), None for none.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Cm: np.ndarray
    L: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    lag_bandwidth_hz: float | None = None

    @property
    def n_design(self) -> int:
        """How many leading entries of the estimate are the design model's state (what the laws read)."""
        return self.Ad.shape[0] - (0 if self.lag_bandwidth_hz is None else 1)

    @cached_property
    def _rows(self):
        return self.Cm.tolist(), self.L.tolist(), self.Ad.tolist(), self.Bd[:, 0].tolist()

    def correct_terms(self, xp, z) -> list:
        """``xp + L (z - Cm xp)`` entry by entry (sequences of floats or CasADi SX)."""
        Cm, L, _, _ = self._rows
        r = [z[i] - ordered_dot(row, xp) for i, row in enumerate(Cm)]
        return [xp[i] + ordered_dot(row, r) for i, row in enumerate(L)]

    def predict_terms(self, xh, u) -> list:
        """``Ad xh + Bd u`` entry by entry (sequences of floats or CasADi SX)."""
        _, _, Ad, Bd = self._rows
        return [ordered_dot(row, xh) + b * u for row, b in zip(Ad, Bd)]

    def correct(self, xp: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The estimate at a sample from the prediction ``xp`` and the readings ``z``."""
        return np.array(self.correct_terms(np.asarray(xp, float).tolist(), np.asarray(z, float).tolist()))

    def predict(self, xh: np.ndarray, u: float) -> np.ndarray:
        """The prediction at the next sample under the torque ``u``."""
        return np.array(self.predict_terms(np.asarray(xh, float).tolist(), float(u)))


def kalman_observer(design: FlexibleArm, sensing: Sensing, actuator: Actuator | None = None) -> KalmanObserver:
    """The filter of ``sensing`` (rate, encoder resolution, tip noise, process noise, observer) on
    ``design``.

    ``R = diag(step^2/12, sigma_tip^2)`` (the encoder's quantisation as uniform noise), floored at
    :data:`ENCODER_FLOOR_RAD` and :data:`TIP_FLOOR_M`; ``Q = q I`` on every state of the design
    model (noise on the torque channel alone leaves the undamped modes' Riccati equation without a
    stabilising solution).

    With ``sensing.observer == "kalman_lag"`` and an ``actuator`` with a lag (``bandwidth_hz``) the
    model is the design model augmented with the amplifier's first-order lag,
    ``tau_a' = w (u - tau_a)`` with ``w = 2 pi bandwidth_hz``: state ``[x; tau_a]``, the torque on
    the arm ``tau_a``, the exact ZOH discretisation over a sample with the command ``u`` held, the
    measured outputs ``Cm x + Dm tau_a``. The lag is the designer's model of the amplifier, not a
    disturbance: its process noise is 0 (``Q = diag(q I, 0)``), so its estimate is the lag's exact
    response to the commands fed (its gain row of ``L`` is zero), and the filter differs from
    ``"kalman"`` by predicting with the torque the lag applies instead of the command. Hub friction
    is not in the model. Without a lag (``actuator`` None or ideal bandwidth) it is ``"kalman"``'s
    filter; any other observer value gives ``"kalman"``'s too (the loop analyses call this for
    any sensing).

    Raises
    ------
    InvalidInputError
        For an arm with residual modes (the filter runs on the design model).
    SolverError
        When the discrete Riccati equation has no stabilising solution.
    """
    design.require_design_model("evaluate.design_arm")
    n = design.n_x
    Cm = design.C[[1, 0]]  # hub angle, tip
    Q = sensing.process_noise * np.eye(n)
    lag = None
    if sensing.observer == "kalman_lag" and actuator is not None and actuator.bandwidth_hz is not None:
        lag = float(actuator.bandwidth_hz)
        Ad, Bd = zoh(*with_lag(design.A, design.B, lag), sensing.dt)
        Cm = np.hstack([Cm, design.D[[1, 0]]])
        Q = np.block([[Q, np.zeros((n, 1))], [np.zeros((1, n + 1))]])
    else:
        Ad, Bd = zoh(design.A, design.B, sensing.dt)
    step = sensing.encoder_step
    r_enc = max((step**2 / 12.0) if step is not None else 0.0, ENCODER_FLOOR_RAD**2)
    r_tip = max(sensing.tip_noise_m**2, TIP_FLOOR_M**2)
    R = np.diag([r_enc, r_tip])
    try:
        P = solve_discrete_are(Ad.T, Cm.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"the Kalman filter's Riccati equation failed: {exc}", backend="scipy.solve_discrete_are",
                          backend_status=type(exc).__name__) from exc
    L = P @ Cm.T @ np.linalg.inv(Cm @ P @ Cm.T + R)
    return KalmanObserver(Ad=Ad, Bd=Bd, Cm=Cm, L=L, Q=Q, R=R, lag_bandwidth_hz=lag)


def sampled_loop_spectral_radius(plant: FlexibleArm, design: FlexibleArm, K: np.ndarray, sensing: Sensing,
                                 actuator: Actuator | None = None) -> float:
    """Spectral radius of the linear sampled loop the runner simulates: ``plant`` (ZOH at the
    control rate) through the ``actuator`` (its first-order lag and viscous friction; saturation,
    quantisation and Coulomb friction are not linear and are left out), the Kalman filter of
    ``sensing`` on ``design`` (``"kalman_lag"``: with the actuator's lag in its model) and
    ``u_k = K xh_k``: the largest eigenvalue modulus of
    :func:`state_feedback_loop_matrix`. < 1: the sampled loop is stable (without saturation).

    Loop state ``[x_k, (tau_k), xp_k, u_{k-1}]`` (plant state, the applied torque with a lag, the
    filter's prediction, the command held until sample k): the measurement at sample k is taken
    before the new command acts, so the plant's feedthrough ``D`` (appended modes) sees the torque
    then applied (``tau_k`` with a lag, ``u_{k-1}`` without).
    """
    M = state_feedback_loop_matrix(plant, design, K, sensing, actuator)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _actuated_plant(plant: FlexibleArm, actuator, dt: float):
    """The plant as the sampled laws see it, linear: ZOH ``(Phi, Gam)`` of the arm with the
    actuator's first-order lag (its torque a state) and viscous hub friction, and the measured
    outputs ``z_k = Cz w_k + Dz u_{k-1}`` (hub angle, tip) read before the new command acts."""
    c = 0.0 if actuator is None else float(actuator.viscous)
    lag = actuator is not None and actuator.bandwidth_hz is not None
    n = plant.n_x
    fr = np.zeros((1, n))
    fr[0, 0] = -c  # friction torque -c theta_dot (velocities first)
    A = plant.A + plant.B @ fr
    C = plant.C[[1, 0]] + plant.D[[1, 0]] @ fr
    D = plant.D[[1, 0]]
    if not lag:
        Phi, Gam = zoh(A, plant.B, dt)
        return Phi, Gam, C, D
    Phi, Gam = zoh(*with_lag(A, plant.B, actuator.bandwidth_hz), dt)
    return Phi, Gam, np.hstack([C, D]), np.zeros_like(D)


def state_feedback_loop_matrix(plant: FlexibleArm, design: FlexibleArm, K: np.ndarray, sensing: Sensing,
                               actuator=None) -> np.ndarray:
    """Transition matrix of the linear sampled loop ``u_k = K xh_k`` with the Kalman filter of
    ``sensing`` on ``design``, on ``plant`` through ``actuator``.

    Loop state ``[w_k, xp_k, u_{k-1}]``, with the actuator of the runner, linear: the first-order
    lag (its torque a plant state, so the measurement sees the lagged torque, not ``u_{k-1}``) and
    the viscous hub friction; ``xp`` the filter's prediction (with ``sensing.observer ==
    "kalman_lag"`` and a lag in ``actuator``, of the design model augmented with the lag:
    :func:`kalman_observer`). Not in it:
    saturation, encoder quantisation and Coulomb friction (not linear; to linearise the smoothed
    Coulomb friction at rest, pass an actuator whose ``viscous`` includes its slope
    ``coulomb / COULOMB_SMOOTHING_RAD_S``). ``actuator=None`` is the ideal actuator
    (:func:`sampled_loop_spectral_radius`'s loop).
    """
    K = np.atleast_2d(np.asarray(K, float))
    if K.shape != (1, design.n_x):
        raise InvalidInputError("K", f"must have shape (1, {design.n_x}) (the design model's state), got {K.shape}")
    obs = kalman_observer(design, sensing, actuator)
    Phi, Gam, Cz, Dz = _actuated_plant(plant, actuator, sensing.dt)
    n, m = Phi.shape[0], obs.Ad.shape[0]
    xh = np.hstack([obs.L @ Cz, np.eye(m) - obs.L @ obs.Cm, obs.L @ Dz])
    u = K @ xh[:design.n_x]  # the law reads the design model's part of the estimate
    top = np.hstack([Phi, np.zeros((n, m + 1))]) + Gam @ u
    return np.vstack([top, obs.Ad @ xh + obs.Bd @ u, u])


def joint_pd_loop_matrix(plant: FlexibleArm, sensing: Sensing, kp: float, kv: float, velocity_filter_hz: float,
                         actuator=None) -> np.ndarray:
    """Transition matrix of the sampled joint PD loop the runner simulates
    (:class:`~flexopt.evaluate.controllers.JointPDTracking` about its reference), linear.

    ``e_k = -theta_k`` (the encoder exact), ``r_k = a r_{k-1} + (1 - a)(e_k - e_{k-1})/dt`` with
    ``a = exp(-2 pi f dt)``, ``u_k = kp e_k + kv r_k``; loop state ``[w_k, e_{k-1}, r_{k-1},
    u_{k-1}]`` (``w`` the plant with the actuator's lag, as :func:`state_feedback_loop_matrix`,
    whose notes on what is left out apply).
    """
    dt = sensing.dt
    Phi, Gam, Cz, Dz = _actuated_plant(plant, actuator, dt)
    n = Phi.shape[0]
    a = float(np.exp(-2.0 * np.pi * velocity_filter_hz * dt))
    g = (1.0 - a) / dt
    E = np.concatenate([-Cz[0], [0.0, 0.0, -Dz[0, 0]]])  # e_k on the loop state
    R = g * E + np.concatenate([np.zeros(n), [-g, a, 0.0]])
    U = kp * E + kv * R
    top = np.hstack([Phi, np.zeros((n, 3))]) + Gam @ U[None, :]
    return np.vstack([top, E, R, U])


def least_stable_mode(M: np.ndarray, dt: float) -> dict:
    """The eigenvalue of a sampled loop's transition matrix ``M`` nearest the unit circle.

    Returns ``spectral_radius``, and that eigenvalue as a continuous-equivalent ``s = ln(z)/dt``:
    ``frequency_rad_s`` (``|s|``), ``damping_ratio`` (``-Re s / |s|``, < 0 unstable) and
    ``decay_rate_per_s`` (``-Re s = -ln(rho)/dt``).
    """
    z = np.linalg.eigvals(M)
    i = int(np.argmax(np.abs(z)))
    s = np.log(complex(z[i])) / dt
    return {"spectral_radius": float(abs(z[i])), "frequency_rad_s": float(abs(s)),
            "damping_ratio": float(-s.real / abs(s)) if abs(s) > 0 else 1.0, "decay_rate_per_s": float(-s.real)}
