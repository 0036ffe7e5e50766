"""Closed loop: the MPC at its sample rate, the inner law in continuous time, through the plant.

Between MPC samples ``gamma_ddot`` is held (zero-order hold) and the inner law
``u = K x + L(gamma_dot) omega(gamma)`` acts continuously, with the law's states
``z = [gamma, gamma_dot]``; the torque is recorded at the inner-loop output rate (default 2 kHz) —
the rate at which the torque limit is checked. Each sample interval is integrated on one of two
routes (``simulator``, the names of :data:`flexopt.pathfollow.compiled.SIMULATORS`), both for
rtol 1e-9, atol 1e-12 (:data:`RTOL`, :data:`ATOL`; CVODES runs at a hundredth of them, so that its
global error stays within the multiple of them that DOP853's does: :mod:`flexopt.cvodes`, *Method
and tolerances*), on the same output times:

* ``"compiled"`` (default): the loop between samples as one CasADi expression
  (:func:`flexopt.pathfollow.compiled.inner_loop`, the expression of the compiled path-following
  route: the gain schedule's clamped Chebyshev series, ``d omega / dt = gamma_dot S omega``) with
  the held ``gamma_ddot`` as CVODES' parameter, built once per run
  (:class:`flexopt.cvodes.IntervalIntegrator`) and called once per interval. ``omega`` is reset to
  ``exo.omega(gamma)`` at every sample, so the integrated ``omega`` never drifts from the scipy
  route's (which evaluates ``omega(gamma)`` at every right-hand side) by more than one interval's
  integration error. The torque is the law's evaluated on the integrated states afterwards by the
  same functions as :meth:`MPCLaw.torque` (``design.gain``, ``exo.omega``), vectorised.
* ``"scipy"``: :func:`flexopt.simulate.simulate` (DOP853) with the Python law :class:`MPCLaw`,
  the oracle of the compiled route (tests/test_mpc_compiled.py) and its benchmark baseline
  (benchmarks/bench_mpc_closedloop.py).

*Path end*: the time at which ``gamma`` reaches ``gamma_end``, the smallest path value after which
``|y_d(gamma) - y_final| <= path_end_tol |y_final|`` (default ``1e-3``; for the path (29)
``y_final = yf``), interpolated linearly between output samples.

*Divergence*: a plant simulation that diverges or leaves the model's domain inside a sample
interval stops the loop with :class:`~flexopt.errors.SimulationDivergedError` (status
``"diverged"``; its time is the absolute time of the run, its state the plant's then ``gamma,
gamma_dot``). On the compiled route an interval in which CVODES fails or leaves the domain on the
output grid is rerun on the scipy route, which raises with the exact time of the event (or, if it
does not diverge, gives that interval's states, and the loop goes on).

*BLAS threads*: the loop runs inside ``threadpoolctl.threadpool_limits(limits=1, user_api="blas")``,
entered once per run (an entry costs more than a step). The MPC's and the integrator's products
are small, and on a loaded machine OpenBLAS's thread hand-off costs more than a step (see
:mod:`flexopt.mpc.fast`; timings in ``benchmarks/README.md``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.cvodes import BACKEND, Diverged, IntervalIntegrator, margin_fn, symbolic_margin
from flexopt.errors import InvalidInputError
from flexopt.mpc.design import MPCDesign
from flexopt.mpc.fast import FastMPC
from flexopt.pathfollow.compiled import SIMULATORS, inner_loop
from flexopt.pathfollow.simulation import check_gain_fits, crossing_time, path_end_gamma, state_names
from flexopt.simulate import MODELS, simulate
from flexopt.status import Status
from flexopt.validity import deflection_fields

__all__ = ["MPCLaw", "MPCRun", "run_mpc", "law_torques", "path_end_gamma", "crossing_time", "time_over",
           "worst_step_status", "STEP_STATUS_ORDER", "SIMULATORS", "RTOL", "ATOL"]


#: the sample intervals' integration tolerances, on both routes
RTOL, ATOL = 1e-9, 1e-12


@dataclass(frozen=True)
class MPCLaw:
    """Inner law over one MPC sample: ``u = K x + L(gamma_dot) omega(gamma)``, ``z' = [gamma_dot, accel]``."""

    design: MPCDesign
    z0: np.ndarray
    accel: float
    n_states: int = 2

    def torque(self, t, x, z) -> float:
        d = self.design
        return float(d.K[0] @ x + d.gain(z[1])[0] @ d.path_spec.exosystem.omega(z[0]))

    def dz(self, t, x, z) -> np.ndarray:
        return np.array([z[1], self.accel])


def law_torques(design: MPCDesign, x: np.ndarray, z: np.ndarray, omega: np.ndarray | None = None) -> np.ndarray:
    """:meth:`MPCLaw.torque` at many states: ``K x + L(gamma_dot) omega(gamma)``, shape (T,).

    ``x`` shape (n_x, T), ``z = [gamma; gamma_dot]`` shape (2, T); ``omega`` (shape (q, T)), if given,
    is ``exosystem.omega_many(z[0])``. The same functions as the scalar law (``design.gain``, clamped,
    and ``exosystem.omega``); the gain's series is summed by the Chebyshev matrix there
    (:func:`flexopt.chebyshev.vander`) instead of ``cos(k t)``, equal to round-off.
    """
    L = design.gain(np.asarray(z[1], dtype=float))[:, 0, :]  # (T, q)
    w = design.path_spec.exosystem.omega_many(z[0]) if omega is None else omega  # (q, T)
    return design.K[0] @ x + np.einsum("tq,qt->t", L, w)


#: path_end_gamma by content of its arguments (a Monte Carlo study calls run_mpc with one design per draw; the
#: grid search costs ~30 ms, a third of a compiled 2 s run)
_GAMMA_END: dict = {}


def _gamma_end(exo, y_final: float, tol: float) -> float:
    # the exosystem's content: S, Q, omega0, gamma0. Not its closed_form (a function, compared by identity: an
    # unpickled copy, as in the Monte Carlo's worker processes, or a fresh decaying_step_path() would miss),
    # which Exosystem requires to agree with expm(S (gamma - gamma0)) omega0, as its equality ignores it
    key = tuple((a.shape, a.tobytes()) for a in (exo.S, exo.Q, exo.omega0)) + (exo.gamma0, float(y_final),
                                                                              float(tol))
    hit = _GAMMA_END.get(key)
    if hit is None:
        hit = path_end_gamma(exo, y_final, tol)
        if len(_GAMMA_END) >= 32:  # a few paths per process at most; drop the oldest (if still there)
            _GAMMA_END.pop(next(iter(_GAMMA_END), None), None)
        _GAMMA_END[key] = hit
    return hit


class _CompiledInterval:
    """The inner loop over one MPC sample through CVODES, built once per run; ``omega`` reset at each call."""

    def __init__(self, design: MPCDesign, arm: FlexibleArm, model: str, grid: np.ndarray):
        import casadi as ca  # deferred: casadi only on the compiled route

        p = ca.SX.sym("gamma_ddot")  # the held move
        self._exo = design.path_spec.exosystem
        loop = inner_loop(arm, model, design.K, design.gain, self._exo, lambda z: p)
        self._integ = IntervalIntegrator(loop.s, p, loop.ode, grid, RTOL, ATOL, margin_fn(arm, model),
                                         symbolic_margin(arm, loop.x) if model == "nonlinear" else None)
        self._nx = arm.n_x

    def __call__(self, t0: float, x: np.ndarray, gamma: float, gdot: float, accel: float):
        s = self._integ(np.concatenate([x, [gamma, gdot], self._exo.omega(gamma)]), accel, t0)
        return s[:self._nx], s[self._nx:self._nx + 2]


#: the MPC steps' statuses, best first (a run's status is the worst met)
STEP_STATUS_ORDER = (Status.OPTIMAL, Status.INACCURATE, Status.ITERATION_LIMIT, Status.INFEASIBLE, Status.SOLVER_ERROR)


def worst_step_status(steps) -> Status:
    """The worst status of ``steps`` (:data:`STEP_STATUS_ORDER`); ``optimal`` for none."""
    return max((s.status for s in steps), key=STEP_STATUS_ORDER.index, default=Status.OPTIMAL)


def time_over(t: np.ndarray, tau: np.ndarray, level: float) -> float:
    """Total time with ``|tau| > level`` [s], from the samples resampled at 10 us (linear interpolation)."""
    tt = np.arange(t[0], t[-1], 1e-5)
    return float(np.count_nonzero(np.abs(np.interp(tt, t, tau)) > level) * 1e-5)


@dataclass(frozen=True)
class MPCRun:
    """A closed-loop MPC run. Arrays have time along the last axis.

    Attributes
    ----------
    design : MPCDesign
    model : str
        Simulated plant, ``"linear"`` or ``"nonlinear"``.
    t : ndarray, shape (T,)
        Output times at the inner-loop rate [s].
    x : ndarray, shape (n_x, T)
        Plant states (velocities first, the arm's ``state_names``).
    tau, y, y_d, error, gamma, gamma_dot, accel, eta1 : ndarray, shape (T,)
        Torque [N m], steered output and its desired value (tip angle [rad]), ``y - y_d``, path
        variable, path speed, the held ``gamma_ddot``, deformation ``eta1`` [m].
    steps : list of StepResult
        Fast-form steps, one per MPC sample.
    reference_steps : list of StepResult
        Reference-form steps on the same states (empty unless requested).
    gamma_end : float
    wall_time_s : float
    arm : FlexibleArm or None
        The simulated plant (its link length scales ``deflection_ratio``).
    backend : str or None
        The intervals' integrator, ``"casadi.cvodes"`` (compiled route; ``+scipy`` when an interval
        was rerun on the scipy route) or ``"scipy.solve_ivp[DOP853]"``.
    integration_time_s : float or None
        Wall time of the intervals' integration within ``wall_time_s`` [s] (the rest is the MPC steps
        and the loop's bookkeeping).
    """

    design: MPCDesign
    model: str
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    y: np.ndarray
    y_d: np.ndarray
    error: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    accel: np.ndarray
    eta1: np.ndarray
    steps: list = field(repr=False)
    reference_steps: list = field(repr=False)
    gamma_end: float
    wall_time_s: float
    arm: FlexibleArm | None = field(default=None, repr=False)
    backend: str | None = None
    integration_time_s: float | None = None

    @property
    def max_torque(self) -> float:
        return float(np.max(np.abs(self.tau)))

    @property
    def path_end_time(self) -> float | None:
        return crossing_time(self.t, self.gamma, self.gamma_end)

    @property
    def status(self) -> Status:
        """``optimal`` when every fast step solved, else the worst status met (the loop still ran)."""
        return worst_step_status(self.steps)

    @property
    def max_deflection(self) -> float:
        """``max |eta1|`` over the output samples: the largest tip deflection [m]."""
        return float(np.max(np.abs(self.eta1)))

    def deflection(self) -> tuple[dict, list[str]]:
        """``max_deflection_m``, ``deflection_ratio`` and the small-deflection warning (:mod:`flexopt.validity`)."""
        arm = self.design.arm if self.arm is None else self.arm
        return deflection_fields(self.max_deflection, arm.params.link_length)

    def step_times(self) -> np.ndarray:
        return np.array([s.time_s for s in self.steps])

    def to_control(self):
        """The run as a python-control ``TimeResponseData`` (time along the last axis, inner-loop rate).

        Outputs ``y``, ``y_d``, ``error``, ``gamma``, ``gamma_dot``, ``accel``, ``eta1``; states ``x``
        (the arm's ``state_names``); input ``tau``. The loop always runs to its end (``success``);
        ``message`` gives :attr:`status`, the worst MPC step status.
        """
        # deferred: only to_control() needs the python-control bridge
        from flexopt.interop import time_response

        outs = {k: getattr(self, k) for k in ("y", "y_d", "error", "gamma", "gamma_dot", "accel", "eta1")}
        arm = self.design.arm if self.arm is None else self.arm
        return time_response(self.t, outs, states=dict(zip(state_names(self.x.shape[0], arm), self.x)),
                             inputs={"tau": self.tau}, title=f"flexopt MPC closed loop ({self.model} model)",
                             message=f"status {self.status}")

    def metrics(self) -> dict:
        """Scalar figures (JSON-able); step timings exclude the first (cold) step."""
        spec = self.design.spec
        st = self.step_times()[1:]
        qp = np.array([s.solver_time_s for s in self.steps])[1:]
        out = {
            "model": self.model,
            "status": self.status,
            "max_torque": self.max_torque,
            "torque_limit": spec.umax,
            "torque_limit_held": bool(self.max_torque <= spec.umax),
            "time_over_limit_s": time_over(self.t, self.tau, spec.umax),
            "path_end_time_s": self.path_end_time,
            "final_tracking_error": float(abs(self.error[-1])),
            "max_tracking_error": float(np.max(np.abs(self.error))),
            "final_deformation": float(abs(self.eta1[-1])),
            **self.deflection()[0],
            "gamma_dot_min": float(np.min(self.gamma_dot)),
            "gamma_dot_max": float(np.max(self.gamma_dot)),
            "gamma_ddot_max_abs": float(np.max(np.abs(self.accel))),
            "n_steps": len(self.steps),
            "n_fallback": int(sum(s.fallback for s in self.steps)),
            "n_softened": int(sum(bool(s.info.get("softened", False)) for s in self.steps)),
            "max_torque_slack": float(max((s.info.get("torque_slack", 0.0) for s in self.steps), default=0.0)),
            "step_statuses": {str(k): int(sum(s.status == k for s in self.steps)) for k in Status
                              if any(s.status == k for s in self.steps)},
            "step_time_median_s": float(np.median(st)) if st.size else None,
            "step_time_p99_s": float(np.percentile(st, 99)) if st.size else None,
            "step_time_max_s": float(np.max(st)) if st.size else None,
            "qp_time_median_s": float(np.median(qp)) if qp.size else None,
            "qp_time_p99_s": float(np.percentile(qp, 99)) if qp.size else None,
            "share_outside_qp": float(1.0 - np.sum(qp) / np.sum(st)) if st.size and np.sum(st) > 0 else None,
            "qp_iterations_median": float(np.median([s.iterations for s in self.steps])),
            "linearise_time_median_s": float(np.median([s.info.get("linearise_time_s", np.nan)
                                                        for s in self.steps[1:]])) if st.size else None,
            "wall_time_s": self.wall_time_s,
        }
        if self.reference_steps:
            rt = np.array([s.time_s for s in self.reference_steps])[1:]
            diff = np.array([abs(a.accel - b.accel) for a, b in zip(self.steps, self.reference_steps)])
            soft = np.array([bool(a.info.get("softened", False)) or bool(b.info.get("softened", False))
                             for a, b in zip(self.steps, self.reference_steps)])
            out.update({
                "reference_step_time_median_s": float(np.median(rt)) if rt.size else None,
                "reference_step_time_p99_s": float(np.percentile(rt, 99)) if rt.size else None,
                "reference_to_fast_ratio": float(np.median(rt) / np.median(st)) if rt.size and st.size else None,
                "first_move_max_diff": float(np.max(diff)),
                "first_move_median_diff": float(np.median(diff)),
                "first_move_p95_diff": float(np.percentile(diff, 95)),
                "first_move_max_diff_rel_amax": float(np.max(diff) / spec.amax),
                # where the largest difference is: RTI (one QP) against a converged NLP differs most at
                # steps where the measured state sits past the tightened bound and the torque slack is used
                "first_move_max_diff_step": int(np.argmax(diff)),
                "first_move_max_diff_softened": bool(soft[int(np.argmax(diff))]),
                "first_move_max_diff_unsoftened": float(np.max(diff[~soft])) if np.any(~soft) else None,
                "reference_statuses": {str(k): int(sum(s.status == k for s in self.reference_steps)) for k in Status
                                       if any(s.status == k for s in self.reference_steps)},
            })
        return out

    def columns(self) -> dict:
        """CSV columns ``t, y, y_d, error, gamma, gamma_dot, gamma_ddot, tau, eta1`` and the states
        (``x_<name>`` for each of the simulated arm's ``state_names``)."""
        cols = {"t": self.t, "y": self.y, "y_d": self.y_d, "error": self.error, "gamma": self.gamma,
                "gamma_dot": self.gamma_dot, "gamma_ddot": self.accel, "tau": self.tau, "eta1": self.eta1}
        arm = self.design.arm if self.arm is None else self.arm
        cols.update({f"x_{n}": self.x[i] for i, n in enumerate(state_names(self.x.shape[0], arm))})
        return cols


def run_mpc(design: MPCDesign, duration: float, model: str = "linear", *, arm: FlexibleArm | None = None,
            fast: FastMPC | None = None, reference=None, initial_plan=None, output_rate: float = 2000.0,
            y_final: float | None = None, path_end_tol: float = 1e-3, simulator: str = "compiled") -> MPCRun:
    """Run the fast MPC in closed loop from rest through the plant.

    Parameters
    ----------
    design : MPCDesign
    duration : float
        Simulated time [s] (rounded up to whole MPC samples).
    model : {"linear", "nonlinear"}
    arm : FlexibleArm, optional
        Simulated plant (default the design arm), with as many states as the design arm.
    fast : FastMPC, optional
        The controller (built from ``design`` if omitted; reused solvers are reset, never rebuilt).
    reference : ReferenceMPC, optional
        If given, also solved on the state of every step (its moves are not applied), in order, after
        the loop (so that its solves do not disturb the fast form's timing).
    initial_plan : ndarray, shape (N,), optional
        Plan the first RTI step linearises around; default the reference form's solution at rest
        (needs ``reference``), else zeros (degenerate from rest, see :meth:`FastMPC.reset`).
    output_rate : float
        Inner-loop output rate [Hz], >= 1000; torques are recorded (and the limit checked) there.
    y_final : float, optional
        Final value of the path for the path-end definition; default ``y_d`` at a large ``gamma``.
    path_end_tol : float
    simulator : {"compiled", "scipy"}
        The route of the sample intervals' integration (module docstring): CVODES on the loop
        compiled once per run, or scipy's DOP853 on the Python law.

    Raises
    ------
    SimulationDivergedError
        When the plant simulation diverges or leaves the model's domain (module docstring).
    InvalidInputError
        An ``arm`` with another number of states than the design arm (field ``arm``); an unknown
        ``simulator`` (field ``simulator``).
    """
    if model not in MODELS:
        raise InvalidInputError("model", f"must be one of {', '.join(MODELS)}, got {model!r}")
    if not (isinstance(output_rate, (int, float)) and output_rate >= 1000):
        raise InvalidInputError("output_rate", f"must be >= 1000 Hz, got {output_rate!r}")
    validate.string("simulator", simulator, SIMULATORS)
    spec = design.spec
    Ts = spec.sample_time
    n_steps = int(math.ceil(duration / Ts - 1e-9))
    sub = int(math.ceil(output_rate * Ts - 1e-9))
    plant_arm = design.arm if arm is None else arm
    check_gain_fits(design.K, plant_arm, "arm")
    exo = design.path_spec.exosystem
    if y_final is None:
        y_final = float(exo.y_d([exo.gamma0 + 1e3])[0, 0])
    gamma_end = _gamma_end(exo, y_final, path_end_tol)
    grid = Ts * np.arange(sub + 1) / sub  # one interval's output times, relative to its sample
    compiled = _CompiledInterval(design, plant_arm, model, grid) if simulator == "compiled" else None
    fast = FastMPC(design) if fast is None else fast
    if initial_plan is None and reference is not None:
        reference.reset()
        initial_plan = reference.step(np.zeros(plant_arm.n_x), exo.gamma0, 0.0).plan
    fast.reset(initial_plan)
    if reference is not None:
        reference.reset(initial_plan)
    x = np.zeros(plant_arm.n_x)
    gamma, gdot = exo.gamma0, 0.0
    T, X, TAU, Z, ACC = [], [], [], [], []
    steps, ref_steps, states = [], [], []
    backends, t_int = set(), 0.0
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):  # held around the whole loop (see module doc)
        for k in range(n_steps):
            t0 = k * Ts
            omega = exo.omega(gamma)
            res = fast.step(x, gamma, gdot, omega)
            steps.append(res)
            if reference is not None:
                states.append((x, gamma, gdot, omega))
            t_eval = t0 + grid
            tic = time.perf_counter()
            xb = None
            if compiled is not None:
                try:
                    xb, zb = compiled(t0, x, gamma, gdot, res.accel)
                    backends.add(BACKEND)
                except Diverged:  # rerun on the scipy route, which raises at the event's exact time
                    pass
            if xb is None:
                sim = simulate(plant_arm, t_eval, None, MPCLaw(design, np.array([gamma, gdot]), res.accel),
                               model=model, x0=x, rtol=RTOL, atol=ATOL)
                xb, zb = sim.x, sim.z
                backends.add(sim.backend)
                if compiled is None:  # the scipy route's own torque column
                    TAU.append(sim.tau if k == n_steps - 1 else sim.tau[:-1])
            t_int += time.perf_counter() - tic
            keep = slice(None) if k == n_steps - 1 else slice(0, -1)
            T.append(t_eval[keep])
            X.append(xb[:, keep])
            Z.append(zb[:, keep])
            ACC.append(np.full(T[-1].size, res.accel))
            x = xb[:, -1]
            gamma, gdot = float(zb[0, -1]), float(zb[1, -1])
        wall = time.perf_counter() - start
        # the reference form on the same states, in the same order (it warm-starts from its own previous
        # solution), after the loop: interleaved, its solves evict the fast form's data from the caches
        # and slow the fast step down (benchmarks/README.md)
        for st in states:
            ref_steps.append(reference.step(*st))
    t = np.concatenate(T)
    xs = np.concatenate(X, axis=1)
    z = np.concatenate(Z, axis=1)
    w = exo.omega_many(z[0])
    tau = np.concatenate(TAU) if compiled is None else law_torques(design, xs, z, w)
    y = design.baseline.plant.output_of(xs)[0]
    y_d = (exo.Q @ w)[0]  # exo.y_d(z[0])
    eta1 = plant_arm.output_matrix("eta1") @ xs  # the tip deflection, for any number of elastic coordinates
    return MPCRun(design=design, model=model, t=t, x=xs, tau=tau, y=y, y_d=y_d, error=y - y_d,
                  gamma=z[0], gamma_dot=z[1], accel=np.concatenate(ACC), eta1=eta1, steps=steps,
                  reference_steps=ref_steps, gamma_end=gamma_end, wall_time_s=wall, arm=plant_arm,
                  backend="+".join(sorted(backends)), integration_time_s=t_int)
