"""What the MPC on the path speed is asked to do: limits, horizon, weights, solver options.

The MPC decides the path acceleration ``gamma_ddot`` (held constant over each MPC sample) for the
inner law ``u = K x + L(gamma_dot) omega(gamma)`` of :mod:`flexopt.pathfollow`. Its cost over the
horizon ``[t_k, t_k + H]`` is::

    int w_error (y - y_d(gamma))^2 + w_speed (gamma_dot - v_t)^2 dt + sum_i Ts w_accel gamma_ddot_i^2

(the integral as a rectangle sum on the prediction grid), ``v_t`` the speed target (:class:`MPCSpec`
``speed_target``, default the path's ``v_d``), subject at every prediction point to
``|u| <= (1 - torque_margin) umax``, ``0 <= gamma_dot <= vmax`` and ``|gamma_ddot| <= amax``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

from flexopt.errors import InvalidInputError
from flexopt.validate import instance, integer, number, string

__all__ = ["MPCSpec", "MPCWeights", "QP_SOLVER_NAMES", "DAQP_SETTING_NAMES", "ROBUST_NAMES", "ROBUST_MARGIN", "ROBUST_GROWTH", "ROBUST_RATE", "ROBUST_GAIN", "ROBUST_MOVE_WEIGHT"]

#: QP solvers of the fast form (see :data:`flexopt.mpc.qp.QP_SOLVERS`)
QP_SOLVER_NAMES = ("daqp", "osqp")
#: robust options of the fast form (:class:`MPCSpec` ``robust``)
ROBUST_NAMES = ("none", "disturbance")
#: default ``robust_margin`` (fraction of ``umax`` at the first prediction point; the nominal
#: ``torque_margin`` still applies): measured on the +-10 % mismatch draws (docs/guide/mpc.md, "The robust option")
ROBUST_MARGIN = 0.06
#: default ``robust_growth`` (fraction of ``umax`` added linearly up to the horizon's end), measured likewise
#: (0.5 without the move weight; 0.25 with it holds the limit on the sampled evaluation plant too)
ROBUST_GROWTH = 0.25
#: default ``robust_rate`` [1/s^2 per sample]: the first move's largest change, measured likewise
ROBUST_RATE = 5.0
#: default ``robust_gain``: the estimate's update gain per MPC sample (1: unfiltered)
ROBUST_GAIN = 1.0
#: default ``robust_move_weight`` [cost s^3 per (1/s^2)^2 change, as ``weights.accel``]: on the sampled evaluation
#: plant (1 kHz inner law, 200 Hz amplifier, Kalman filter, residual modes) the unweighted moves alternate by
#: ~5 1/s^2 from sample to sample and the command overshoots the prediction by up to 0.3 umax; 0.5 keeps
#: the command within umax on the +-10 % draws (docs/guide/mpc.md, "The robust option")
ROBUST_MOVE_WEIGHT = 0.5
#: keys of ``daqp.Model.settings`` (DAQP 0.11)
DAQP_SETTING_NAMES = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol", "iter_limit",
                      "fval_bound", "eps_prox", "eta_prox", "rho_soft", "w_soft", "rel_subopt", "abs_subopt",
                      "sing_tol", "refactor_tol", "time_limit", "eq_reduction", "presolve")


@dataclass(frozen=True)
class MPCWeights:
    """Cost weights (per second of horizon).

    Attributes
    ----------
    error : float
        Weight on the path error ``(y - y_d(gamma))^2`` [1/(rad^2 s)] (tip angle output).
    speed : float
        Weight on ``(gamma_dot - v_t)^2``, ``v_t`` the speed target (:class:`MPCSpec` ``speed_target``).
    accel : float
        Weight on ``gamma_ddot^2`` (the internal-model law is exact only at constant speed).
    """

    error: float = 100.0
    speed: float = 1.0
    accel: float = 1e-3

    def __post_init__(self):
        for name in ("error", "speed"):
            object.__setattr__(self, name, number(f"weights.{name}", getattr(self, name), nonnegative=True))
        # accel > 0 keeps the QP strictly convex
        object.__setattr__(self, "accel", number("weights.accel", self.accel, positive=True))


@dataclass(frozen=True)
class MPCSpec:
    """Limits, horizon and discretisation of the MPC on ``gamma_ddot``.

    Parameters
    ----------
    umax : float
        Torque limit [N m], > 0, enforced on the inner law's torque at every prediction point.
    vmax : float
        Largest path speed, > 0. Must lie below the first singular speed ``v*`` of the regulator
        equations (27) with a clearance band: ``vmax <= (1 - singular_margin) v*`` (checked when the
        controller is built, field ``vmax``).
    amax : float
        Largest ``|gamma_ddot|`` [1/s^2], > 0.
    horizon : float
        Prediction horizon [s], > 0; it must cover one period of the slowest flexible mode
        (``2 pi / 49.03 = 0.128 s`` on the IST arm; checked when the controller is built).
    sample_time : float
        MPC sample ``Ts`` [s] (``gamma_ddot`` is held over it); the horizon is rounded up to a whole
        number ``N = ceil(horizon / Ts)`` of samples.
    subdivisions : int
        Prediction points per MPC sample (the inner-loop torque is constrained at ``Ts /
        subdivisions`` spacing, not only at MPC samples), >= 1.
    torque_margin : float
        Relative tightening of the torque limit in the MPC, ``0 <= margin <= 0.5`` (default 0.02):
        it covers the torque between the constraint points and, on the nonlinear plant, the model
        mismatch (measured in benchmarks/README.md). The limit itself is checked on the simulated
        trajectory at the inner-loop rate.
    singular_margin : float
        Relative clearance kept between ``vmax`` and the first singular speed, ``0 < margin < 1``.
    weights : MPCWeights
    qp_solver : str
        QP solver of the fast form, ``"daqp"`` (default, the dual active-set solver DAQP) or
        ``"osqp"``.
    osqp : dict
        OSQP settings for the fast form (merged over :data:`flexopt.mpc.qp.OSQP_DEFAULTS`).
    daqp : dict
        DAQP settings (keys of :data:`DAQP_SETTING_NAMES`, merged over
        :data:`flexopt.mpc.qp.DAQP_DEFAULTS`).
    ipopt : dict
        IPOPT options for the reference form (``"ipopt."`` prefix added; merged over defaults).
    robust : str
        ``"none"`` (default: the torque bound holds in the nominal prediction) or ``"disturbance"``:
        the fast form estimates the model mismatch as a constant forcing of the error state from the
        measured state (offset-free) and keeps ``|u_pred + du| <= ub - m`` at every prediction point,
        ``du`` the forcing's torque and ``m`` a margin growing over the horizon (see
        :mod:`flexopt.mpc.fast`). The reference (IPOPT) form ignores it.
    robust_margin : float
        With ``robust = "disturbance"``: the margin ``m`` at the first prediction point, a fraction of
        ``umax`` in ``[0, 0.5]`` (default :data:`ROBUST_MARGIN`).
    robust_growth : float
        With ``robust = "disturbance"``: what the margin grows by, linearly, up to the horizon's end, a
        fraction of ``umax`` in ``[0, 0.5]`` (default :data:`ROBUST_GROWTH`; without the move weight the error of the corrected
        prediction grows to ~0.3-0.8 umax at 160 ms on the +-10 % draws, docs/guide/mpc.md, "The robust option").
    robust_rate : float
        With ``robust = "disturbance"``: the largest change of the first move from the last one
        applied [1/s^2 per sample], > 0 (default :data:`ROBUST_RATE`): the prediction error of the
        coming sample grows with that change (~0.008 umax per 1/s^2 on the +-10 % draws).
    robust_gain : float
        With ``robust = "disturbance"``: the gain of the estimate's update, in ``(0, 1]`` (default
        :data:`ROBUST_GAIN`; 1 is the one-sample, unfiltered estimate): ``f += gain Psi_M^-1 delta``, a
        first-order filter of the one-sample estimate with pole ``1 - gain`` per MPC sample.
    robust_move_weight : float
        With ``robust = "disturbance"``: a weight on the moves' changes, ``sum_i Ts w (a_i - a_{i-1})^2``
        over the plan (``a_{-1}`` the last move applied, 0 after a reset), >= 0 (default
        :data:`ROBUST_MOVE_WEIGHT`): it damps the sample-to-sample alternation of the moves that the
        unfiltered estimate and a sampled, lagged inner loop otherwise set up.
    speed_target : float or None
        The speed ``v_t`` the cost's ``w_speed (gamma_dot - v_t)^2`` pulls ``gamma_dot`` towards, ``0 <
        speed_target <= vmax``; None (default) is the path's ``v_d`` (:attr:`MPCDesign.speed_target
        <flexopt.mpc.design.MPCDesign.speed_target>`). At ``v_d < vmax`` the cost holds the MPC back from
        the speeds up to ``vmax`` that the torque limit allows (and that the offline optimum uses).
    actuator_lag_hz : float or None
        None (default): the fast form predicts the inner law acting continuously on the arm. A bandwidth
        ``> 0`` [Hz]: it predicts the command of the inner law sampled at ``inner_rate_hz``, held over
        each control period and passed through the amplifier's first-order lag ``tau_a' = w (u -
        tau_a)``, ``w = 2 pi actuator_lag_hz``, to the (linear design) arm, started from the lag state
        the step is given (``FastMPC.step(..., lag_torque=)``; without it the command now, i.e. the lag at
        rest); the torque rows bound that command (what the amplifier saturates on; a first-order lag
        of a command within ``+-umax`` stays within it). The correction is exact for the linear design
        model and affine in the continuous prediction's torque (:mod:`flexopt.mpc.model`). The
        reference (IPOPT) form ignores it (lag-free).
    inner_rate_hz : float or None
        The inner law's rate [Hz] (the evaluation plant's ``rate_hz``), needed with
        ``actuator_lag_hz`` and only with it; the prediction's point spacing ``sample_time /
        subdivisions`` must be a whole number of its periods.
    """

    umax: float
    vmax: float
    amax: float
    horizon: float = 0.16
    sample_time: float = 0.01
    subdivisions: int = 5
    torque_margin: float = 0.02
    singular_margin: float = 0.05
    weights: MPCWeights = field(default_factory=MPCWeights)
    osqp: dict = field(default_factory=dict)
    ipopt: dict = field(default_factory=dict)
    qp_solver: str = "daqp"
    daqp: dict = field(default_factory=dict)
    robust: str = "none"
    robust_margin: float = ROBUST_MARGIN
    robust_growth: float = ROBUST_GROWTH
    robust_rate: float = ROBUST_RATE
    robust_gain: float = ROBUST_GAIN
    robust_move_weight: float = ROBUST_MOVE_WEIGHT
    speed_target: float | None = None
    actuator_lag_hz: float | None = None
    inner_rate_hz: float | None = None

    def __post_init__(self):
        for name in ("umax", "vmax", "amax", "horizon", "sample_time"):
            object.__setattr__(self, name, number(name, getattr(self, name), positive=True))
        object.__setattr__(self, "torque_margin", number("torque_margin", self.torque_margin, nonnegative=True,
                                                         maximum=0.5))
        object.__setattr__(self, "singular_margin", number("singular_margin", self.singular_margin, positive=True,
                                                           maximum=0.99))
        object.__setattr__(self, "subdivisions", integer("subdivisions", self.subdivisions, minimum=1))
        if self.sample_time > self.horizon:
            raise InvalidInputError("sample_time", f"must not exceed the horizon ({self.horizon:g} s), "
                                                   f"got {self.sample_time!r}")
        instance("weights", self.weights, MPCWeights)
        for name in ("osqp", "ipopt", "daqp"):
            if not isinstance(getattr(self, name), dict):
                raise InvalidInputError(name, "must be a dict of solver options")
        string("qp_solver", self.qp_solver, QP_SOLVER_NAMES)
        string("robust", self.robust, ROBUST_NAMES)
        for name in ("robust_margin", "robust_growth"):
            object.__setattr__(self, name, number(name, getattr(self, name), nonnegative=True, maximum=0.5))
        object.__setattr__(self, "robust_rate", number("robust_rate", self.robust_rate, positive=True))
        object.__setattr__(self, "robust_gain", number("robust_gain", self.robust_gain, positive=True, maximum=1.0))
        object.__setattr__(self, "robust_move_weight", number("robust_move_weight", self.robust_move_weight,
                                                              nonnegative=True))
        if self.speed_target is not None:
            ok = isinstance(self.speed_target, numbers.Real) and not isinstance(self.speed_target, bool) \
                and math.isfinite(self.speed_target) and 0.0 < self.speed_target <= self.vmax
            if not ok:
                raise InvalidInputError("speed_target", f"must be a finite speed with 0 < speed_target <= vmax = "
                                                        f"{self.vmax:g}, got {self.speed_target!r}: lower it to at "
                                                        "most vmax, or leave it out for the path's v_d")
            object.__setattr__(self, "speed_target", float(self.speed_target))
        self._check_lag()
        unknown = set(self.daqp) - set(DAQP_SETTING_NAMES)
        if unknown:
            raise InvalidInputError(f"daqp.{sorted(unknown)[0]}",
                                    f"unknown setting (known: {', '.join(DAQP_SETTING_NAMES)})")
        for k, v in self.daqp.items():
            number(f"daqp.{k}", v)

    def _check_lag(self) -> None:
        """Validate ``actuator_lag_hz`` and ``inner_rate_hz`` (both or neither; the fine step a whole number of
        inner periods)."""
        for name in ("actuator_lag_hz", "inner_rate_hz"):
            v = getattr(self, name)
            if v is None:
                continue
            ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and v > 0.0
            if not ok:
                raise InvalidInputError(name, f"must be a finite frequency > 0 [Hz] or left out, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.actuator_lag_hz is None:
            if self.inner_rate_hz is not None:
                raise InvalidInputError("inner_rate_hz", f"is only used with actuator_lag_hz, got {self.inner_rate_hz!r}"
                                                         " without it: set actuator_lag_hz too, or leave it out")
            return
        if self.inner_rate_hz is None:
            raise InvalidInputError("inner_rate_hz", "is needed with actuator_lag_hz (the inner law's rate, e.g. the "
                                                     "evaluation plant's rate_hz = 1000): set it")
        ratio = self.fine_step * self.inner_rate_hz
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise InvalidInputError("inner_rate_hz", f"the prediction's point spacing sample_time / subdivisions = "
                                                     f"{self.fine_step:g} s must be a whole number of inner periods; "
                                                     f"at {self.inner_rate_hz:g} Hz it is {ratio:.6g}: choose a rate "
                                                     "or subdivisions that divide")

    @property
    def n_steps(self) -> int:
        """``N``, MPC samples in the horizon."""
        return int(math.ceil(self.horizon / self.sample_time - 1e-9))

    @property
    def fine_step(self) -> float:
        """Spacing of the prediction points [s]."""
        return self.sample_time / self.subdivisions

    @property
    def torque_bound(self) -> float:
        """The tightened bound used inside the MPC, ``(1 - torque_margin) umax``."""
        return (1.0 - self.torque_margin) * self.umax
