"""Path following, compiled: the closed loop of :func:`flexopt.pathfollow.simulate_path_following` as
one CasADi expression integrated by CVODES (:mod:`flexopt.cvodes`; the method and its tolerances in
:mod:`flexopt.simcore`, which re-exports :func:`simulate_path_following`).

:data:`SIMULATORS` names the two routes of a path-following run; :func:`simulate` runs either, the
compiled one falling back to the scipy route when the timing law is not expressible in CasADi.
"""

from __future__ import annotations

import time

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.cvodes import BACKEND, Diverged, check_common, integrate, margin_fn, raise_diverged, symbolic_margin
from flexopt.errors import InvalidInputError
from flexopt.pathfollow import simulation as pfs
from flexopt.simulate import MODELS
from flexopt.status import Status

__all__ = ["simulate_path_following", "simulate", "SIMULATORS", "BACKEND"]

#: the routes of a path-following run: ``"compiled"`` (:func:`simulate_path_following`, CVODES) and
#: ``"scipy"`` (:func:`flexopt.pathfollow.simulate_path_following`, DOP853); both at rtol 1e-9, atol
#: 1e-12, the tip within ``100 (rtol |y| + atol)`` of each other (tests/test_simcore.py)
SIMULATORS = ("compiled", "scipy")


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
    q = exo.n_states
    x = ca.SX.sym("x", arm.n_x)
    z = ca.SX.sym("z", 2)  # gamma, gamma_dot
    w = ca.SX.sym("omega", q)
    t = ca.SX.sym("t")
    g = ctrl.scheduled_gain
    if g is None:
        L = ca.DM(np.asarray(ctrl.L, dtype=float).reshape(1, q))
    else:  # the Chebyshev series in the clamped speed (flexopt.chebyshev.evaluate with clamp)
        coeffs, (lo, hi) = np.asarray(g.coeffs, dtype=float), g.interval
        v = ca.fmin(ca.fmax(z[1], lo), hi)
        sv = ca.fmin(ca.fmax((2.0 * v - lo - hi) / (hi - lo), -1.0), 1.0)
        T = [1.0, sv]
        for _ in range(2, coeffs.shape[0]):
            T.append(2.0 * sv * T[-1] - T[-2])
        L = sum(T[j] * ca.DM(coeffs[j].reshape(1, q)) for j in range(coeffs.shape[0]))
    u = ca.mtimes(ca.DM(np.asarray(ctrl.K, dtype=float).reshape(1, -1)), x) + ca.mtimes(L, w)
    try:
        accel = ca.SX(timing.accel(z[1]))
    except Exception as exc:  # noqa: BLE001 - any failure means the law is not symbolic
        raise InvalidInputError("timing", f"the compiled route needs a timing law whose accel is expressible in "
                                          f"CasADi ({type(timing).__name__}: {exc}); use the scipy route") from None
    ode = ca.vertcat(arm.casadi_rhs(model)(x, u), z[1], accel, z[1] * ca.mtimes(ca.DM(exo.S), w))
    s = ca.vertcat(x, z, w)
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
