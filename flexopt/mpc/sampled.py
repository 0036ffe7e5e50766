"""The MPC as a sampled controller on an evaluation plant (:class:`MPCSampled`).

Two rates, as on a real loop: the MPC decides ``gamma_ddot`` at its own sample time (``spec.sample_time``,
10 ms in the showcase) from the state it is given (the Kalman filter's estimate or the true design
state, :mod:`flexopt.evaluate`), and holds it; the inner law ``u = K x + L(gamma_dot) omega(gamma)``
runs at the control rate (``rate_hz`` of the plant's sensing, e.g. 1 kHz) on the state of each
control sample, its command held until the next one. The path clock ``[gamma, gamma_dot]`` is the
controller's own, advanced exactly under the held ``gamma_ddot``.

What differs from :func:`~flexopt.mpc.closedloop.run_mpc`: there the inner law acts continuously
on the true state, which is the MPC's prediction assumption; here it is sampled and held and reads
an estimate, so its torque differs from the predicted one by the hold (half a control period of
delay) and the estimation error — the torque limit the MPC keeps in its prediction is not a limit
on the command here, and the run's ``peak_command`` says how far it holds. The fast form's robust
option (``MPCSpec.robust = "disturbance"``, with its move weight) keeps the command within umax on
the showcase's noise-free evaluation plant and its +-10 % draws (docs/guide/mpc.md, "On the evaluation plant").
That margin was measured with the ``"kalman"`` filter, which predicts with the command as if the amplifier
had no lag; with ``"kalman_lag"`` (the lag in the filter, the estimate nearer the true state) the
same robust MPC exceeds umax by up to 6 % on those draws, as it does on the true state: its prediction
has no amplifier lag (docs/design-notes.md, "The Kalman filter that knows the amplifier's lag").
With ``MPCSpec.actuator_lag_hz`` (and ``inner_rate_hz``, which :meth:`MPCSampled.reset` checks against
the plant's rate) the fast form predicts the held, lagged command instead, started from the lag state the
runner hands over (:attr:`~flexopt.evaluate.controllers.Measurement.lag`: the ``"kalman_lag"`` filter's
estimate, the true one with ``"full_state"``; none with ``"kalman"``, where the MPC takes the command now);
measured in docs/design-notes.md ("The MPC's prediction through the amplifier lag and the hold").
"""

from __future__ import annotations

import numpy as np

from flexopt.errors import InvalidInputError
from flexopt.evaluate.controllers import CompiledLaw, ordered_dot
from flexopt.evaluate.design import register_sampled_form
from flexopt.mpc.closedloop import crossing_time, path_end_gamma, worst_step_status
from flexopt.mpc.design import MPCDesign
from flexopt.mpc.fast import FastMPC
from flexopt.status import Status

__all__ = ["MPCSampled"]

class MPCSampled:
    """The MPC on the path speed around the internal-model law, as a sampled controller.

    Parameters
    ----------
    design : MPCDesign
    fast : FastMPC, optional
        The controller (built from ``design`` if omitted; reset at each run, never rebuilt).
    initial_plan : array_like, shape (N,), optional
        The plan the first step linearises around (see :meth:`FastMPC.reset`; the problem files
        use the IPOPT form's solution at rest, as :func:`~flexopt.mpc.closedloop.run_mpc` does).
    y_final : float, optional
        The path's final value, in the path's output (default ``y_d`` at a large ``gamma``); the
        controller's ``yf`` and reference are tip positions [m] (a ``tip_angle`` path scaled by
        ``r + L``, as :class:`~flexopt.evaluate.controllers.PathFollowingSampled`).
    path_end_tol : float
        Path end: ``gamma`` reaches the point after which ``|y_d - y_final| <= path_end_tol |y_final|``.

    Notes
    -----
    ``reset(dt)`` refuses a control period that does not divide the MPC sample time (field
    ``mpc.sample_time``). :meth:`report` gives the run's MPC figures (``path_end_time_s``, step
    counts and statuses) and its status: the worst step status (``optimal`` when every step solved).
    The design model's state is the MPC's: ``needs_state`` is True.
    """

    needs_state = True

    def __init__(self, design: MPCDesign, fast: FastMPC | None = None, initial_plan=None, *,
                 y_final: float | None = None, path_end_tol: float = 1e-3):
        if not isinstance(design, MPCDesign):
            raise InvalidInputError("design", f"must be an MPCDesign (flexopt.mpc.design_mpc), got {type(design).__name__}")
        self.design = design
        self.fast = FastMPC(design) if fast is None else fast
        self._initial_plan = None if initial_plan is None else np.asarray(initial_plan, float).copy()
        exo = design.path_spec.exosystem
        self._exo = exo
        y_final = float(exo.y_d([exo.gamma0 + 1e3])[0, 0]) if y_final is None else float(y_final)
        self.gamma_end = path_end_gamma(exo, y_final, path_end_tol)
        # the runner compares tip positions [m]: a path on the tip angle (or on theta) is scaled by r + L
        p = design.arm.params
        self._scale = 1.0 if design.path_spec.output == "tip" else p.hub_radius + p.link_length
        self.yf = self._scale * y_final
        self._gamma: list[float] = []
        self._steps: list = []
        self._gain_k = np.asarray(design.K, float)[0].tolist()
        #: the MPC predicts the held law through the amplifier lag (spec.actuator_lag_hz): it reads the lag state
        self._lag_aware = bool(getattr(self.fast, "lag_aware", False))

    @property
    def state_size(self) -> int:
        """The length of the design state the inner law's ``K`` and the MPC read."""
        return len(self._gain_k)

    # ------------------------------------------------------------------ Controller protocol
    def reset(self, dt: float) -> None:
        Ts = self.design.spec.sample_time
        ratio = Ts / dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise InvalidInputError("mpc.sample_time", f"must be a whole number of control periods: {Ts:g} s at "
                                                       f"{1.0 / dt:g} Hz is {ratio:.6g} periods; choose a sample time "
                                                       "or a rate_hz that divide")
        rate = self.fast.design.spec.inner_rate_hz  # the solver's own spec: it is the one that predicts the lag
        if self._lag_aware and abs(rate * dt - 1.0) > 1e-9:
            raise InvalidInputError("mpc.inner_rate_hz", f"the MPC predicts an inner law at {rate:g} Hz, but the "
                                                         f"plant's control rate is {1.0 / dt:g} Hz: set inner_rate_hz "
                                                         "to the plant's rate_hz")
        self._dt, self._every = dt, n
        self._k = 0
        self._z = np.array([self._exo.gamma0, 0.0])
        self._accel = 0.0
        self._gamma, self._steps = [], []
        self.fast.reset(self._initial_plan)

    def feedforward(self, t: float) -> float:
        return 0.0

    def feedforward_array(self, t: np.ndarray) -> np.ndarray:
        """:meth:`feedforward` at many times (none: the inner law is all feedback)."""
        return np.zeros(np.shape(t))

    def command(self, m) -> float:
        g, v = float(self._z[0]), float(self._z[1])
        omega = self._exo.omega(g)
        if self._k % self._every == 0:
            res = self.fast.step(m.x, g, v, omega, lag_torque=getattr(m, "lag", None)) if self._lag_aware else \
                self.fast.step(m.x, g, v, omega)
            self._steps.append(res)
            self._accel = float(res.accel)
        self._gamma.append(g)
        # the inner law of run_mpc (MPCLaw), K x summed left to right (flexopt.evaluate.ordered_dot)
        u = ordered_dot(self._gain_k, m.x.tolist()) + float(self.design.gain(v)[0] @ omega)
        h, a = self._dt, self._accel
        self._z = np.array([g + h * v + 0.5 * h * h * a, v + h * a])  # exact under the held gamma_ddot
        self._k += 1
        return u

    def compiled_law(self, ts: np.ndarray) -> CompiledLaw:
        """:meth:`command` for the runner's compiled route (:class:`~flexopt.evaluate.controllers.CompiledLaw`):
        every ``every`` samples the runner hands over the design state, the MPC decides there as
        :meth:`command` does, and the inner law of the next samples is ``u = K x + p_k`` with
        ``p_k = L(gamma_dot_k) omega(gamma_k)`` on the clock advanced exactly under the held
        ``gamma_ddot``, computed as :meth:`command` computes them."""
        d, exo, K = self.design, self._exo, self._gain_k

        def rows(k, n, x, lag=None):
            g, v = float(self._z[0]), float(self._z[1])
            if self._k % self._every == 0:
                res = self.fast.step(x, g, v, exo.omega(g), lag_torque=lag) if self._lag_aware else \
                    self.fast.step(x, g, v, exo.omega(g))
                self._steps.append(res)
                self._accel = float(res.accel)
            h, a = self._dt, self._accel
            out = np.empty((n, 1))
            for j in range(n):  # the path term and the clock of command(), exact under the held gamma_ddot
                self._gamma.append(g)
                out[j, 0] = float(d.gain(v)[0] @ exo.omega(g))
                g, v = g + h * v + 0.5 * h * h * a, v + h * a
                self._z = np.array([g, v])
            self._k += n
            return out

        return CompiledLaw(0, 1, np.zeros(0), lambda w, p, theta, y, x: (ordered_dot(K, [x[i] for i in range(len(K))])
                                                                        + p[0], []), rows, lambda w: None,
                           block=self._every, lag_state=self._lag_aware)

    def reference(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if len(self._gamma) != t.size:
            raise InvalidInputError("t", "the path reference exists at the last run's samples only")
        return self._scale * self._exo.y_d(np.array(self._gamma))[0]

    # ------------------------------------------------------------------ the run's MPC figures
    @property
    def gamma(self) -> np.ndarray:
        """The path variable at each control sample of the last run."""
        return np.array(self._gamma)

    @property
    def steps(self) -> list:
        """The MPC steps of the last run (:class:`~flexopt.mpc.fast.StepResult`, one per MPC sample)."""
        return list(self._steps)

    def report(self) -> dict:
        """``status`` (the worst step status) and the MPC's figures of the last run: ``path_end_time_s``
        (None when the path did not end), ``mpc_steps`` (one per MPC sample, the run's last sample
        included: the runner commands there too, and that move is never applied), ``mpc_n_fallback``, ``mpc_n_softened``,
        ``mpc_step_statuses`` (count per status), ``mpc_accel_max_abs``, ``mpc_sample_time_s`` and
        ``torque_limit_in_mpc`` (the bound the MPC keeps in its prediction, ``(1 - torque_margin) umax``)."""
        steps = self._steps
        t = self._dt * np.arange(len(self._gamma))
        status = worst_step_status(steps)
        return {
            "status": status,
            "path_end_time_s": crossing_time(t, self.gamma, self.gamma_end) if t.size else None,
            "mpc_steps": len(steps),
            "mpc_n_fallback": int(sum(s.fallback for s in steps)),
            "mpc_n_softened": int(sum(bool(s.info.get("softened", False)) for s in steps)),
            "mpc_step_statuses": {str(k): int(sum(s.status == k for s in steps)) for k in Status
                                  if any(s.status == k for s in steps)},
            "mpc_accel_max_abs": float(max((abs(s.accel) for s in steps), default=0.0)),
            "mpc_sample_time_s": self.design.spec.sample_time,
            "torque_limit_in_mpc": self.design.spec.torque_bound,
        }

    def duration(self) -> float:
        """The path spec's duration [s] (the default run length)."""
        return float(self.design.path_spec.duration)


register_sampled_form(MPCDesign, MPCSampled)  # run_design(mpc_design, plant) runs it as MPCSampled(mpc_design)
