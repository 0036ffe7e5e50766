"""Path following, compiled: the closed loop of :func:`flexopt.pathfollow.simulate_path_following` as
one CasADi expression integrated by CVODES (:mod:`flexopt.cvodes`; the method and its tolerances in
:mod:`flexopt.simcore`, which re-exports :func:`simulate_path_following`).

:data:`SIMULATORS` names the two routes of a path-following run; :func:`simulate` runs either, the
compiled one falling back to the scipy route when the timing law is not expressible in CasADi.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.cvodes import BACKEND, Diverged, check_common, integrate, margin_fn, raise_diverged, symbolic_margin
from flexopt.errors import InvalidInputError
from flexopt.pathfollow import simulation as pfs
from flexopt.simulate import MODELS
from flexopt.status import Status

__all__ = ["simulate_path_following", "simulate", "SIMULATORS", "BACKEND", "InnerLoop", "inner_loop",
           "gain_expression"]

#: the routes of a path-following run: ``"compiled"`` (:func:`simulate_path_following`, CVODES) and
#: ``"scipy"`` (:func:`flexopt.pathfollow.simulate_path_following`, DOP853); both for rtol 1e-9, atol
#: 1e-12 (CVODES at a hundredth of them, :mod:`flexopt.cvodes`), the tip within ``2 * 100 (rtol |y| + atol)``
#: of each other (tests/test_simcore.py)
SIMULATORS = ("compiled", "scipy")


@dataclass(frozen=True)
class InnerLoop:
    """The internal-model loop as CasADi expressions (:func:`inner_loop`).

    Attributes
    ----------
    x, z, w : casadi.SX
        Symbols of the plant state (``n_x``), ``z = [gamma, gamma_dot]`` and the exosystem state ``omega``.
    u : casadi.SX
        The torque ``K x + L(gamma_dot) omega``.
    s : casadi.SX
        The loop's state ``[x; z; omega]``.
    ode : casadi.SX
        Its right-hand side ``[plant(x, u); gamma_dot; accel; gamma_dot S omega]``.
    """

    x: object
    z: object
    w: object
    u: object
    s: object
    ode: object


def gain_expression(gain, v):
    """``L(v)`` as a CasADi row (shape (1, q)): a constant ``L`` (array), or a
    :class:`~flexopt.pathfollow.schedule.ScheduledGain` evaluated as its ``__call__`` does, the
    Chebyshev series in the speed clamped to its interval (:func:`flexopt.chebyshev.evaluate` with
    ``clamp``: ``v``, then ``s(v)``, clamped), by the three-term recurrence (``T_k(cos t) = cos(k t)``
    there, equal to round-off)."""
    import casadi as ca  # deferred: casadi only on the compiled route

    if not hasattr(gain, "coeffs"):
        return ca.DM(np.asarray(gain, dtype=float).reshape(1, -1))
    coeffs, (lo, hi) = np.asarray(gain.coeffs, dtype=float), gain.interval
    if coeffs.ndim != 3 or coeffs.shape[1] != 1:
        raise InvalidInputError("gain", f"must be a single-input schedule (coefficients of shape (n, 1, q)), got "
                                        f"shape {coeffs.shape}")
    q = coeffs.shape[2]
    v = ca.fmin(ca.fmax(v, lo), hi)
    sv = ca.fmin(ca.fmax((2.0 * v - lo - hi) / (hi - lo), -1.0), 1.0)
    T = [1.0, sv]
    for _ in range(2, coeffs.shape[0]):
        T.append(2.0 * sv * T[-1] - T[-2])
    return sum(T[j] * ca.DM(coeffs[j].reshape(1, q)) for j in range(coeffs.shape[0]))


def inner_loop(arm: FlexibleArm, model: str, K, gain, exo, accel) -> InnerLoop:
    """The loop ``u = K x + L(gamma_dot) omega(gamma)`` through the plant as one CasADi expression.

    The path-following route (:func:`simulate_path_following`) and the MPC's closed loop between its
    samples (:func:`flexopt.mpc.closedloop.run_mpc`) both integrate it.

    Parameters
    ----------
    arm : FlexibleArm
    model : {"linear", "nonlinear"}
        The plant's right-hand side (:meth:`FlexibleArm.casadi_rhs`).
    K : array_like, shape (1, n_x) or (n_x,)
    gain : ScheduledGain or array_like
        ``L(v)`` (:func:`gain_expression`).
    exo : Exosystem
        ``omega`` is integrated as states, ``d omega / dt = gamma_dot S omega`` (exact for every exosystem:
        the derivative of ``omega(gamma(t))``).
    accel : callable
        ``z -> gamma_ddot`` as a CasADi expression of ``z = [gamma, gamma_dot]`` (a timing law, or a
        parameter symbol for a held MPC move).

    Returns
    -------
    InnerLoop
    """
    import casadi as ca  # deferred: casadi only on the compiled route

    x = ca.SX.sym("x", arm.n_x)
    z = ca.SX.sym("z", 2)  # gamma, gamma_dot
    w = ca.SX.sym("omega", exo.n_states)
    u = ca.mtimes(ca.DM(np.asarray(K, dtype=float).reshape(1, -1)), x) + ca.mtimes(gain_expression(gain, z[1]), w)
    ode = ca.vertcat(arm.casadi_rhs(model)(x, u), z[1], accel(z), z[1] * ca.mtimes(ca.DM(exo.S), w))
    return InnerLoop(x=x, z=z, w=w, u=u, s=ca.vertcat(x, z, w), ode=ode)


def simulate(spec, arm: FlexibleArm, model: str = "linear", *, controller=None, x0=None,
             simulator: str = "compiled"):
    """One path-following run on the route ``simulator`` (:data:`SIMULATORS`).

    ``"compiled"`` runs :func:`simulate_path_following` (a diverging run is rerun on the scipy route,
    which raises with the exact time) or, for a timing law whose ``accel`` is not expressible in
    CasADi, the scipy route; ``"scipy"`` runs :func:`flexopt.pathfollow.simulate_path_following`.
    The other parameters, the result and the errors are those of both.
    """
    if validate.string("simulator", simulator, SIMULATORS) == "compiled":
        try:
            return simulate_path_following(spec, arm, model, controller=controller, x0=x0)
        except InvalidInputError as exc:
            if exc.field != "timing":
                raise
    return pfs.simulate_path_following(spec, arm, model, controller=controller, x0=x0)


def simulate_path_following(spec, arm: FlexibleArm, model: str = "linear", *, controller=None, x0=None,
                            rtol: float = 1e-9, atol: float = 1e-12, fallback: bool = True):
    """Path following, compiled: :func:`flexopt.pathfollow.simulate_path_following` through CVODES.

    The same parameters (except ``method``: CVODES chooses), defaults and result
    (:class:`~flexopt.pathfollow.PathFollowingResult`, on the same output times),
    ``backend = "casadi.cvodes"``; ``fallback`` as in
    :func:`flexopt.simcore.simulate_tracking`. ``nfev`` counts CVODES' right-hand-side evaluations.

    Raises
    ------
    SimulationDivergedError
        The run diverges or leaves the nonlinear model's domain.
    InvalidInputError
        A controller whose gain does not fit the arm (field ``controller``); a timing law whose
        ``accel`` is not expressible in CasADi (field ``timing``).
    """
    import casadi as ca  # deferred: casadi only on the compiled route

    if model not in MODELS:
        raise InvalidInputError("model", f"must be one of {', '.join(MODELS)}, got {model!r}")
    ctrl = pfs.design_path_controller(spec, arm) if controller is None else controller
    pfs.check_gain_fits(ctrl.K, arm, "controller")
    x0 = check_common(arm, model, x0)
    # the law's own exosystem and timing law, as on the scipy route (PathFollowingLaw reads them from
    # the controller's spec; ``spec`` gives the output grid and the desired output)
    exo, timing = ctrl.spec.exosystem, ctrl.spec.timing

    def accel(z):
        try:
            return ca.SX(timing.accel(z[1]))
        except Exception as exc:  # noqa: BLE001 - any failure means the law is not symbolic
            raise InvalidInputError("timing", f"the compiled route needs a timing law whose accel is expressible in "
                                              f"CasADi ({type(timing).__name__}: {exc}); use the scipy route") from None

    g = ctrl.scheduled_gain
    loop = inner_loop(arm, model, ctrl.K, ctrl.L if g is None else g, exo, accel)
    x, z, w, u, s, ode = loop.x, loop.z, loop.w, loop.u, loop.s, loop.ode
    t = ca.SX.sym("t")
    t_eval = pfs.sample_times(spec.duration, spec.sample_rate)
    z0 = np.array([exo.gamma0, timing.gamma_dot0], dtype=float)
    s0 = np.concatenate([x0, z0, exo.omega(exo.gamma0)])
    start = time.perf_counter()
    try:
        states, nfev = integrate(t, s, ode, s0, t_eval, [], rtol, atol, margin_fn(arm, model),
                                symbolic_margin(arm, x) if model == "nonlinear" else None)
    except Diverged as d:
        if not fallback:
            raise_diverged(model, d, arm.n_x)
        return pfs.simulate_path_following(spec, arm, model, controller=ctrl, x0=x0, rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    xs, gamma, gamma_dot = states[:arm.n_x], states[arm.n_x], states[arm.n_x + 1]
    # the torque as the scipy route reports it: omega evaluated from gamma, the gain from gamma_dot
    torque = ca.Function("tau", [x, z, w], [u]).map(t_eval.size)
    tau = np.asarray(torque(xs, states[arm.n_x:arm.n_x + 2], exo.omega_many(gamma)), dtype=float).ravel()
    outputs = arm.C @ xs + arm.D @ tau[None, :]
    y = ctrl.plant.output_of(xs)[0]
    y_d = spec.exosystem.y_d(gamma)[0]  # as the scipy route
    return pfs.PathFollowingResult(spec=spec, model=model, t=t_eval, x=xs, tau=tau, y=y, y_d=y_d, error=y - y_d,
                                   gamma=gamma, gamma_dot=gamma_dot, tip=outputs[0], theta=outputs[1],
                                   eta1=outputs[2], status=Status.OPTIMAL, nfev=nfev, wall_time_s=wall,
                                   controller=ctrl, arm=arm, backend=BACKEND)
