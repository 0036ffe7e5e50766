"""Path following with internal-model control (section 4): spec, controller design, law, simulation.

The law is ``u = K x + L(gamma_dot) omega(gamma)`` with ``L = Gamma - K Pi`` (eq. 26). It plugs
into :func:`flexopt.simulate.simulate` as a :class:`~flexopt.simulate.FeedbackLaw` with states
``z = [gamma, gamma_dot]``; ``omega(gamma)`` is evaluated from the exosystem's flow.

*Path end*: the time at which ``gamma`` reaches ``gamma_end``, the smallest path value after which
``|y_d(gamma) - y_final| <= tol |y_final|`` (:func:`path_end_gamma`, :func:`crossing_time`).

*Convergence* (:meth:`PathFollowingResult.assess`): a run has converged when it has passed the
path end (``tol = CONVERGENCE_TOL = 1e-3``) and its final tracking error is at most
``CONVERGENCE_TOL * |y_final|``, the bound of the path end itself. Once the path settles, the error
state of the internal-model law (``x~' = (A + BK) x~ - dPi/dv gamma_ddot omega``) loses its forcing
and decays at the closed loop's slowest rate, so a converged run ends many orders below the bound
(``docs/design-notes.md`` section 6); a larger final error means a loop that does not converge, and
a run that ends before the path end has not converged either, whatever its error.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.validity import deflection_fields
from flexopt.pathfollow.exosystem import Exosystem
from flexopt.pathfollow.lqr import LQRDesign, LQRWeights, eq30_gain, lqr_gain
from flexopt.pathfollow.plant import PATH_OUTPUTS, LinearPlant
from flexopt.pathfollow.regulator import (RegulatorSolution, SingularRegulatorError, SingularSpeed, singular_speeds,
                                          solve_regulator)
from flexopt.pathfollow.schedule import GainSchedule, ScheduledGain
from flexopt.pathfollow.timing import TimingLaw
from flexopt.simulate import MODELS, simulate
from flexopt.status import Status

__all__ = [
    "PathSpec",
    "PathController",
    "PathFollowingLaw",
    "PathFollowingResult",
    "design_path_controller",
    "simulate_path_following",
    "GAIN_SOURCES",
    "CONVERGENCE_TOL",
    "path_end_gamma",
    "crossing_time",
    "state_names",
    "check_gain_fits",
]

#: relative bound of the path end and of the final tracking error of a converged run (module docstring)
CONVERGENCE_TOL = 1e-3

def path_end_gamma(exo: Exosystem, y_final: float, tol: float = 1e-3, gamma_max: float = 1e3) -> float:
    """Smallest ``gamma_end`` with ``|y_d(gamma) - y_final| <= tol |y_final|`` for all ``gamma >= gamma_end``
    (checked on a grid up to the last exceedance found before ``gamma_max``, refined by bisection).

    Raises
    ------
    InvalidInputError
        (field ``path_end_tol``) when the path does not settle before ``gamma_max``.
    """
    from scipy.optimize import brentq

    g = np.concatenate([np.linspace(exo.gamma0, exo.gamma0 + 10.0, 20001), np.linspace(10.0, gamma_max, 2000)[1:]])
    dev = np.abs(exo.y_d(g)[0] - y_final) - tol * abs(y_final)
    over = np.nonzero(dev > 0)[0]
    if over.size == 0:
        return float(g[0])
    k = over[-1]
    if k == g.size - 1:
        raise InvalidInputError("path_end_tol", f"the path does not settle within {tol:g} of {y_final:g} "
                                                f"before gamma = {gamma_max:g}")
    fn = lambda s: abs(exo.y_d([s])[0, 0] - y_final) - tol * abs(y_final)  # noqa: E731
    return float(brentq(fn, g[k], g[k + 1], xtol=1e-14))


def crossing_time(t: np.ndarray, gamma: np.ndarray, gamma_end: float) -> float | None:
    """First time ``gamma(t) >= gamma_end`` (linear interpolation), None if never."""
    k = np.nonzero(gamma >= gamma_end)[0]
    if k.size == 0:
        return None
    i = int(k[0])
    if i == 0:
        return float(t[0])
    g0, g1 = gamma[i - 1], gamma[i]
    return float(t[i - 1] + (gamma_end - g0) / (g1 - g0) * (t[i] - t[i - 1]))


def state_names(n_x: int, arm: FlexibleArm | None = None) -> tuple[str, ...]:
    """The state names of an arm (``arm.state_names``), or those of an arm with ``n_x`` states."""
    if arm is not None and getattr(arm, "n_x", None) == n_x:
        return tuple(arm.state_names)
    eta = [f"eta{i + 1}" for i in range(n_x // 2 - 1)]
    return ("theta_dot", *(f"{e}_dot" for e in eta), "theta", *eta)


def check_gain_fits(K, arm: FlexibleArm, field_name: str) -> None:
    """Refuse a feedback gain designed for an arm with another number of states than ``arm``."""
    n = np.shape(K)[-1]
    if n != arm.n_x:
        raise InvalidInputError(field_name, f"the controller's feedback gain has {n} entries but the simulated arm "
                                            f"has {arm.n_x} states ({arm.n_e} elastic coordinates): design the "
                                            "controller on an arm of the same elements and modes")


#: where the applied feedback gain comes from: the LQR (28) of the spec's weights, or eq. (30) verbatim
GAIN_SOURCES = ("lqr", "eq30")


@dataclass(frozen=True)
class PathSpec:
    """What to do: follow the exosystem's path with a timing law, from rest.

    Parameters
    ----------
    exosystem : Exosystem
        The path ``y_d(gamma)`` (e.g. :func:`~flexopt.pathfollow.exosystem.decaying_step_path`).
    timing : TimingLaw
        :class:`~flexopt.pathfollow.timing.SpeedAssigned` or ``SmoothTiming``; carries ``v_d``.
    lqr : LQRWeights or "eq30"
        Weights of (28); ``"eq30"`` is the preset whose gain is within 1 % of each entry of the
        paper's (30), not of its closed-loop poles (on an arm of any size:
        :meth:`~flexopt.pathfollow.lqr.LQRWeights.eq30`).
    gain : {"lqr", "eq30"}
        Apply the LQR gain of ``lqr`` (default) or the printed gain (30) verbatim; (30) exists only
        for the one-element arm (6 states), other arms are refused at design.
    duration : float
        Simulated time [s], > 0.
    output : {"tip_angle", "tip", "theta"}
        Steered output; ``"tip_angle"`` is ``y / (r + L)`` [rad], which makes the paper's
        ``yf = pi/8`` an angle.
    sample_rate : float
        Output sampling [Hz] (>= 2000: the closed loop has a real pole near -274 to -416 rad/s), plus
        200 log-spaced samples in the first 50 ms where the speed-assigned law has its torque step.
    singular_tol : float
        Relative distance of ``v lambda(S)`` to a plant zero below which (27) is refused.
    schedule_tol : float
        Target relative accuracy of the gain schedule (smooth law).
    allow_beyond_singular : bool
        Speed-assigned law only: accept ``v_d`` beyond a singular speed (``gamma_dot`` jumps to
        ``v_d`` at ``t = 0``, never passing the singular speed). Default False: refused, since such
        a speed cannot be reached continuously from rest.
    """

    exosystem: Exosystem
    timing: TimingLaw
    lqr: LQRWeights | str = "eq30"
    gain: str = "lqr"
    duration: float = 5.0
    output: str = "tip_angle"
    sample_rate: float = 2000.0
    singular_tol: float = 1e-3
    schedule_tol: float = 1e-10
    allow_beyond_singular: bool = False

    def __post_init__(self):
        if not isinstance(self.exosystem, Exosystem):
            raise InvalidInputError("exosystem", f"must be an Exosystem, got {type(self.exosystem).__name__}")
        if not isinstance(self.timing, TimingLaw):
            raise InvalidInputError("timing", f"must be a TimingLaw, got {type(self.timing).__name__}")
        if not (isinstance(self.lqr, LQRWeights) or self.lqr == "eq30"):
            raise InvalidInputError("lqr", f"must be LQRWeights or 'eq30', got {self.lqr!r}")
        validate.string("gain", self.gain, GAIN_SOURCES)
        validate.string("output", self.output, PATH_OUTPUTS)
        for name in ("duration", "singular_tol", "schedule_tol"):
            validate.number(name, getattr(self, name), positive=True)
        validate.number("sample_rate", self.sample_rate, minimum=2000.0 - 1e-9)  # 2 kHz, to round-off
        if self.allow_beyond_singular and self.timing.scheduled:
            raise InvalidInputError("allow_beyond_singular", f"only for the speed-assigned law; the "
                                                             f"{self.timing.kind!r} law passes through every "
                                                             "speed from 0 to v_d")

    @property
    def speed(self) -> float:
        """The assigned speed ``v_d``."""
        return self.timing.speed


@dataclass(frozen=True)
class PathController:
    """The designed controller: ``K``, the regulator solution at ``v_d`` and, if needed, the schedule.

    Attributes
    ----------
    spec : PathSpec
    plant : LinearPlant
        The design model (torque -> steered output).
    lqr : LQRDesign
        The LQR solution of the spec's weights (reported as ``lqr_gain`` even when ``gain = "eq30"``).
    K : ndarray, shape (1, n_x)
        Applied feedback gain, ``u = K x``.
    regulator : RegulatorSolution
        Solution of (27) at ``v_d``.
    L : ndarray, shape (1, q)
        ``Gamma(v_d) - K Pi(v_d)``.
    schedule : GainSchedule or None
        Fit of ``Pi, Gamma`` on ``[0, v_d]`` (smooth law).
    scheduled_gain : ScheduledGain or None
        ``gamma_dot -> L(gamma_dot)`` from the schedule.
    singular_speeds : list of SingularSpeed
        All positive singular speeds of (plant, exosystem).
    closed_loop_poles : ndarray
        Eigenvalues of ``A + B K`` for the applied ``K``.
    """

    spec: PathSpec
    plant: LinearPlant
    lqr: LQRDesign
    K: np.ndarray
    regulator: RegulatorSolution
    L: np.ndarray
    schedule: GainSchedule | None
    scheduled_gain: ScheduledGain | None
    singular_speeds: list[SingularSpeed]
    closed_loop_poles: np.ndarray

    def law(self) -> "PathFollowingLaw":
        """The feedback law for :func:`flexopt.simulate.simulate`."""
        return PathFollowingLaw(self)

    def gain_at(self, gamma_dot: float) -> np.ndarray:
        """``L`` used by the law at a path speed, shape (1, q)."""
        if self.scheduled_gain is not None:
            return self.scheduled_gain(gamma_dot)
        return self.L


def design_path_controller(spec: PathSpec, arm: FlexibleArm) -> PathController:
    """Design ``K`` (LQR), solve (27) at ``v_d`` and fit ``L(gamma_dot)`` on ``[0, v_d]`` if the law needs it.

    Raises
    ------
    SingularRegulatorError
        ``v_d`` at or near a singular speed (field ``speed``), or beyond one (the message says it
        cannot be reached continuously from rest).
    InvalidInputError
        Exosystem not matching the plant (``exosystem.Q``); ``gain = "eq30"`` on an arm other than
        the one-element (6-state) arm (field ``gain``).
    """
    if not isinstance(arm, FlexibleArm):
        raise InvalidInputError("arm", f"must be a FlexibleArm, got {type(arm).__name__}")
    plant = LinearPlant.from_arm(arm, spec.output)
    exo = spec.exosystem
    weights = LQRWeights.eq30(arm) if isinstance(spec.lqr, str) else spec.lqr
    design = lqr_gain(arm.A, arm.B, weights)
    K = design.K if spec.gain == "lqr" else eq30_gain(arm)
    poles = np.linalg.eigvals(arm.A + arm.B @ K)
    poles = poles[np.argsort(poles.real)]
    if not np.all(poles.real < 0):
        raise InvalidInputError("gain", f"closed loop A + BK is not Hurwitz for this arm (poles {poles})")
    v = spec.speed
    reg = solve_regulator(plant, exo, v, singular_tol=spec.singular_tol, field_name="speed")
    sing = singular_speeds(plant, exo)
    crossed = [s for s in sing if s.speed < v]
    if crossed and not spec.allow_beyond_singular:
        s = crossed[0]
        hint = "" if spec.timing.scheduled else \
            " (the speed-assigned law can jump past it: set allow_beyond_singular = true)"
        raise SingularRegulatorError(
            "speed", f"speed {v:.6g} lies beyond the singular speed {s.speed:.6g} of the regulator equations (27) "
                     f"(speed*lambda(S) = plant zero {complex(s.zero).real:.6g}): it cannot be reached continuously "
                     f"from rest, since gamma_dot would pass {s.speed:.6g} where L(gamma_dot) does not exist; "
                     f"choose a speed below {s.speed:.6g}{hint}",
            speed=v, zero=s.zero, eigenvalue=s.eigenvalue, singular_speed=s.speed)
    schedule = gain_fn = None
    if spec.timing.scheduled:
        lo, hi = spec.timing.speed_range()
        schedule = GainSchedule.fit(plant, exo, lo, hi, tol=spec.schedule_tol, singular_tol=spec.singular_tol,
                                    field_name="speed")
        gain_fn = schedule.feedforward(K)
    return PathController(spec=spec, plant=plant, lqr=design, K=K, regulator=reg, L=reg.feedforward_gain(K),
                          schedule=schedule, scheduled_gain=gain_fn, singular_speeds=sing, closed_loop_poles=poles)


@dataclass(frozen=True)
class PathFollowingLaw:
    """``u = K x + L(gamma_dot) omega(gamma)``, states ``z = [gamma, gamma_dot]`` (a FeedbackLaw).

    ``dz/dt = [gamma_dot, timing.accel(gamma_dot)]``; ``L`` is the schedule's ``L(gamma_dot)`` for
    the smooth law and the constant ``L(v_d)`` for the speed-assigned one.
    """

    controller: PathController
    n_states: int = 2
    z0: np.ndarray = field(init=False)

    def __post_init__(self):
        c = self.controller
        object.__setattr__(self, "z0", np.array([c.spec.exosystem.gamma0, c.spec.timing.gamma_dot0]))
        object.__setattr__(self, "_k", np.asarray(c.K, dtype=float)[0])
        object.__setattr__(self, "_gain", c.scheduled_gain)
        object.__setattr__(self, "_L", np.asarray(c.L, dtype=float)[0])
        object.__setattr__(self, "_omega", c.spec.exosystem.omega)
        object.__setattr__(self, "_accel", c.spec.timing.accel)

    def torque(self, t, x, z) -> float:
        L = self._L if self._gain is None else self._gain(z[1])[0]
        return float(self._k @ x + L @ self._omega(z[0]))

    def dz(self, t, x, z) -> np.ndarray:
        return np.array([z[1], self._accel(z[1])])


@dataclass(frozen=True)
class PathFollowingResult:
    """A simulated path-following run. Arrays have time along the last axis.

    Attributes
    ----------
    spec : PathSpec
    model : str
        ``"linear"`` or ``"nonlinear"`` plant.
    t : ndarray, shape (N,)
        Time [s].
    x : ndarray, shape (n_x, N)
        Plant states, velocities first (the arm's ``state_names``).
    tau : ndarray, shape (N,)
        Torque ``K x + L omega`` [N m].
    y, y_d, error : ndarray, shape (N,)
        Steered output ``C_path x`` (tip angle [rad] by default), desired ``y_d(gamma(t))``, and
        ``error = y - y_d``.
    gamma, gamma_dot : ndarray, shape (N,)
        Path variable and its rate.
    tip, theta, eta1 : ndarray, shape (N,)
        Tip position [m], joint angle [rad], end-effector deformation ``eta1`` [m].
    status : Status
        Of the integration (``optimal``: it reached the end); :meth:`assess` judges the run.
    nfev : int
    wall_time_s : float
        Integration wall time.
    controller : PathController
    arm : FlexibleArm or None
        The simulated plant (its link length scales ``deflection_ratio``).
    backend : str
        The integrator (``"scipy.solve_ivp[DOP853]"``; ``"casadi.cvodes"`` from :mod:`flexopt.simcore`).
    """

    spec: PathSpec
    model: str
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    y: np.ndarray
    y_d: np.ndarray
    error: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    tip: np.ndarray
    theta: np.ndarray
    eta1: np.ndarray
    status: Status
    nfev: int
    wall_time_s: float
    controller: PathController = field(repr=False)
    arm: FlexibleArm | None = field(default=None, repr=False)
    backend: str = "scipy.solve_ivp[DOP853]"

    @property
    def peak_torque(self) -> float:
        """``max |tau|`` over the samples [N m]."""
        return float(np.max(np.abs(self.tau)))

    @property
    def max_tracking_error(self) -> float:
        return float(np.max(np.abs(self.error)))

    @property
    def final_tracking_error(self) -> float:
        return float(abs(self.error[-1]))

    @property
    def final_deformation(self) -> float:
        """``|eta1(T)|`` [m]."""
        return float(abs(self.eta1[-1]))

    @property
    def residual_window(self) -> float:
        """Length of the final window used for residual vibration: ``min(1 s, duration / 5)``."""
        return min(1.0, self.t[-1] / 5.0)

    @property
    def residual_vibration(self) -> float:
        """``max |eta1|`` over the final window [m]."""
        mask = self.t >= self.t[-1] - self.residual_window
        return float(np.max(np.abs(self.eta1[mask])))

    @property
    def max_deflection(self) -> float:
        """``max |eta1|`` over the samples: the largest tip deflection [m]."""
        return float(np.max(np.abs(self.eta1)))

    def deflection(self) -> tuple[dict, list[str]]:
        """``max_deflection_m``, ``deflection_ratio`` and the small-deflection warning (:mod:`flexopt.validity`)."""
        if self.arm is None:
            raise InvalidInputError("arm", "this result does not carry its arm; simulate with simulate_path_following")
        return deflection_fields(self.max_deflection, self.arm.params.link_length)

    def singular_clearance(self) -> float | None:
        """Smallest relative distance ``|gamma_dot lambda(S) - z| / |z|`` to a singular speed over the run.

        ``0`` when ``gamma_dot`` crossed a singular speed between samples; None without singular
        speeds. Compare with ``spec.singular_tol``, the band the design keeps clear.
        """
        gd = np.asarray(self.gamma_dot, dtype=float)
        worst = None
        for s in self.controller.singular_speeds:
            d = np.abs(gd * s.eigenvalue - s.zero) / max(abs(s.zero), 1e-12)
            side = np.sign(gd - s.speed)
            m = 0.0 if np.any(side[1:] * side[:-1] < 0) else float(np.min(d))
            worst = m if worst is None else min(worst, m)
        return worst

    def to_control(self):
        """The run as a python-control ``TimeResponseData`` (time along the last axis).

        Outputs ``y``, ``y_d``, ``error``, ``gamma``, ``gamma_dot``, ``tip``, ``theta``, ``eta1``;
        states ``x`` (the arm's ``state_names``); input ``tau``. ``success``: the integration
        reached the end.
        """
        # deferred: only to_control() needs the python-control bridge
        from flexopt.interop import time_response

        outs = {k: getattr(self, k) for k in ("y", "y_d", "error", "gamma", "gamma_dot", "tip", "theta", "eta1")}
        return time_response(self.t, outs, states=dict(zip(state_names(self.x.shape[0], self.arm), self.x)),
                             inputs={"tau": self.tau}, title=f"flexopt path following ({self.model} model)",
                             success=self.status == Status.OPTIMAL, message=f"status {self.status}")

    def assess(self, y_final: float | None = None, tol: float = CONVERGENCE_TOL) -> dict:
        """Judge the run: converged to the path's end, and clear of the singular speeds?

        Parameters
        ----------
        y_final : float, optional
            Final value of the path (``yf`` of the path (29)); default ``y_d`` at ``gamma0 + 1e3``.
            A path that does not settle there has no path end: only the final error is judged.
        tol : float
            Relative bound of the path end and of the final tracking error (module docstring).

        Returns
        -------
        dict
            ``status`` (``optimal`` or ``inaccurate``), ``reason`` (None, or one sentence per problem
            joined by "; "), ``reason_codes`` (``"not_converged"``, ``"singular_clearance"``) and the
            numbers judged: ``converged``, ``final_error_bound``, ``gamma_end``, ``path_end_time_s``,
            ``min_singular_clearance``, ``clearance_band``.
        """
        exo = self.spec.exosystem
        if y_final is None:
            y_final = float(exo.y_d([exo.gamma0 + 1e3])[0, 0])
        scale = max(abs(float(y_final)), float(np.max(np.abs(self.y_d))))
        try:
            gamma_end = path_end_gamma(exo, y_final, tol)
            end = crossing_time(self.t, self.gamma, gamma_end)
        except InvalidInputError:
            gamma_end = end = None
        bound = tol * scale
        final = self.final_tracking_error
        codes, reasons = [], []
        if gamma_end is not None and end is None:
            codes.append("not_converged")
            reasons.append(f"the path has not ended by t = {self.t[-1]:g} s (gamma = {self.gamma[-1]:.6g} < "
                           f"gamma_end = {gamma_end:.6g}, where y_d is within {tol:g}*|yf| of yf): run longer")
        elif final > bound:
            codes.append("not_converged")
            reasons.append(f"tracking error not converged: final |error| = {final:.3g} > {tol:g}*|yf| = "
                           f"{bound:.3g} at t = {self.t[-1]:g} s")
        clearance = self.singular_clearance()
        band = self.spec.singular_tol
        if clearance is not None and clearance <= band:
            codes.append("singular_clearance")
            reasons.append(f"gamma_dot came within {clearance:.3g} (relative) of a singular speed "
                           f"{', '.join(f'{s.speed:.6g}' for s in self.controller.singular_speeds)}, inside the "
                           f"clearance band singular_tol = {band:g}: L(gamma_dot) is unreliable there")
        return {
            "status": Status.INACCURATE if codes else Status.OPTIMAL,
            "reason": "; ".join(reasons) if reasons else None,
            "reason_codes": codes,
            "converged": "not_converged" not in codes,
            "final_error_bound": bound,
            "gamma_end": gamma_end,
            "path_end_time_s": end,
            "min_singular_clearance": clearance,
            "clearance_band": band,
        }

    def metrics(self) -> dict:
        """Scalar figures of merit (JSON-able); the deflection fields when the result carries its arm."""
        k = int(np.argmax(np.abs(self.tau)))
        e2 = self.error**2
        return {
            "model": self.model,
            "timing_law": self.spec.timing.kind,
            "speed": self.spec.speed,
            "peak_torque": self.peak_torque,
            "peak_torque_time": float(self.t[k]),
            "initial_torque": float(self.tau[0]),
            "max_tracking_error": self.max_tracking_error,
            "final_tracking_error": self.final_tracking_error,
            "rms_tracking_error": float(np.sqrt(np.sum(0.5 * (e2[1:] + e2[:-1]) * np.diff(self.t))
                                                / (self.t[-1] - self.t[0]))),
            "max_deformation": self.max_deflection,
            **(self.deflection()[0] if self.arm is not None else {}),
            "final_deformation": self.final_deformation,
            "residual_vibration": self.residual_vibration,
            "residual_window_s": self.residual_window,
            "nfev": self.nfev,
            "wall_time_s": self.wall_time_s,
        }

    def columns(self) -> dict[str, np.ndarray]:
        """CSV columns: ``t, y, y_d, error, gamma, gamma_dot, tau, eta1, tip, theta`` and the states
        (``x_<name>`` for each of the arm's ``state_names`` but those equal to the columns ``theta``
        and ``eta1``; on a modally reduced arm the tip deflection ``eta1`` sums the modal
        coordinates, and the state ``x_eta1`` is kept)."""
        cols = {"t": self.t, "y": self.y, "y_d": self.y_d, "error": self.error, "gamma": self.gamma,
                "gamma_dot": self.gamma_dot, "tau": self.tau, "eta1": self.eta1, "tip": self.tip,
                "theta": self.theta}
        names = state_names(self.x.shape[0], self.arm)
        skip = {"theta"}
        if self.arm is None or np.array_equal(self.arm.output_matrix("eta1"), np.eye(len(names))[names.index("eta1")]):
            skip.add("eta1")
        cols.update({f"x_{n}": self.x[i] for i, n in enumerate(names) if n not in skip})
        return cols


def sample_times(duration: float, sample_rate: float) -> np.ndarray:
    """Uniform samples at ``sample_rate`` plus 200 log-spaced ones in ``(0, min(50 ms, T/2)]``."""
    uniform = np.linspace(0.0, duration, int(round(sample_rate * duration)) + 1)
    early = np.geomspace(1e-6, min(0.05, 0.5 * duration), 200)
    return np.union1d(uniform, early)


def simulate_path_following(spec: PathSpec, arm: FlexibleArm, model: str = "linear", *,
                            controller: PathController | None = None, x0=None, method: str = "DOP853",
                            rtol: float = 1e-9, atol: float = 1e-12) -> PathFollowingResult:
    """Simulate path following from rest through the plant.

    Parameters
    ----------
    spec : PathSpec
    arm : FlexibleArm
        The simulated plant. For a model-mismatch study pass the mismatched arm here and a
        ``controller`` designed on the nominal arm.
    model : {"linear", "nonlinear"}
    controller : PathController, optional
        Default: ``design_path_controller(spec, arm)``.
    x0 : array_like, shape (n_x,), optional
        Initial plant state (the arm's ``state_names``); default rest at the origin.
    method, rtol, atol
        Integrator options for :func:`flexopt.simulate.simulate` (DOP853 at rtol 1e-9 resolves the
        speed-assigned torque step and the fast closed-loop pole; checked against rtol 1e-12).

    Returns
    -------
    PathFollowingResult

    Raises
    ------
    SimulationDivergedError
        When the simulation diverges or leaves the model's domain (see :func:`flexopt.simulate.simulate`).
    InvalidInputError
        A ``controller`` whose gain does not fit the simulated arm's states (field ``controller``).
    """
    if model not in MODELS:
        raise InvalidInputError("model", f"must be one of {', '.join(MODELS)}, got {model!r}")
    ctrl = design_path_controller(spec, arm) if controller is None else controller
    check_gain_fits(ctrl.K, arm, "controller")
    law = ctrl.law()
    t_eval = sample_times(spec.duration, spec.sample_rate)
    start = time.perf_counter()
    sim = simulate(arm, t_eval, None, law, model=model, x0=x0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    gamma, gamma_dot = sim.z[0], sim.z[1]
    exo = spec.exosystem
    y = ctrl.plant.output_of(sim.x)[0]
    y_d = exo.y_d(gamma)[0]
    return PathFollowingResult(spec=spec, model=model, t=sim.t, x=sim.x, tau=sim.tau, y=y, y_d=y_d, error=y - y_d,
                               gamma=gamma, gamma_dot=gamma_dot, tip=sim.tip, theta=sim.theta, eta1=sim.eta1,
                               status=sim.status, nfev=sim.nfev, wall_time_s=wall, controller=ctrl, arm=arm,
                               backend=sim.backend)
