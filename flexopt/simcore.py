"""Compiled closed-loop simulation: the whole loop as one CasADi expression, integrated by CVODES.

The routes of :func:`flexopt.simulate.simulate` call a Python right-hand side from scipy's
``solve_ivp``; on a 5 s closed-loop run of the nonlinear arm that call is nearly all of the time
(tens of thousands of evaluations). Here the plant (:meth:`FlexibleArm.casadi_rhs`, linear or
nonlinear, any number of elements or modes), the control law and its reference are written once
as a CasADi expression and integrated by CasADi's ``cvodes`` (SUNDIALS, variable-order BDF with
Newton iterations, in C) on the requested output grid, with the same relative and absolute
tolerances as the scipy route. Two closed loops:

* :func:`simulate_tracking`: reference tracking, the plan's feedforward torque plus the joint PD
  (22) around the plan's joint reference. The feedforward (Legendre series plus exponential
  modes of :class:`~flexopt.inversion.program.TorqueFunction`) is symbolic in ``t``; the joint
  reference is the planning arm's *linear* model driven by that feedforward, integrated alongside
  as extra states (the scipy route interpolates the same response by a 1 kHz cubic Hermite
  spline, whose interpolation error is below the integrators' tolerances).
* :func:`simulate_path_following`: the internal-model law ``u = K x + L(gamma_dot) omega(gamma)``
  of :class:`~flexopt.pathfollow.PathController`, the gain schedule's Chebyshev series symbolic in
  ``gamma_dot`` (clamped to its interval as the scipy route does), the timing law's
  ``gamma_ddot`` and the exosystem's ``omega`` integrated as states (``d omega / dt = gamma_dot S
  omega``, exact for every exosystem).

Both return the result objects of the scipy route (:class:`~flexopt.simulate.SimulationResult`,
:class:`~flexopt.pathfollow.PathFollowingResult`) on the same output times, with ``backend =
"casadi.cvodes"``. Integration restarts at the breakpoints as in the scipy route (the plan's
``tf``): one integrator per segment between breakpoints, built per call (the plant differs from
draw to draw in a Monte Carlo study, so nothing survives between calls).

Divergence: CVODES failing (step size collapsing, too many steps), a non-finite state, or, on the
nonlinear model, :meth:`FlexibleArm.mass_matrix_margin` at or below
:data:`~flexopt.simulate.DOMAIN_MARGIN` at an output time. CVODES has no terminal event here:
the right-hand side is frozen (zero) once the margin falls to ``DOMAIN_MARGIN`` (so CVODES does not
stall at the singular mass matrix, and the state stays at the edge of the domain), and the margin
is checked on the output grid. With ``fallback=True`` (default) such a run is rerun
on the scipy route, which stops at the event itself and raises
:class:`~flexopt.errors.SimulationDivergedError` with its exact time and state (or returns its
result, with its own backend, if it does not diverge); with ``fallback=False`` the error is raised
here, its time that of the first output sample found outside the domain (or of the segment's start
when CVODES failed), i.e. known to one output interval only.
"""

from __future__ import annotations

import time

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.pathfollow import simulation as pfs
from flexopt.simulate import (DOMAIN_MARGIN, MODELS, JointPD, SimulationResult, joint_reference, output_times,
                              simulate)
from flexopt.status import Status

__all__ = ["BACKEND", "simulate_tracking", "simulate_path_following", "casadi_torque"]

#: the backend recorded on the results of this module
BACKEND = "casadi.cvodes"
#: CVODES' limit of internal steps between two output times
MAX_NUM_STEPS = 200_000


class _Diverged(Exception):
    def __init__(self, message, t, state, status):
        super().__init__(message)
        self.t, self.state, self.status = t, state, status


def casadi_torque(torque_function, t):
    """A plan's feedforward torque as a CasADi expression in the symbol ``t``.

    ``torque_function`` (field ``plan`` in errors) is a :class:`~flexopt.inversion.program.TorqueFunction` (a plan's
    ``torque_function()``): ``tau(t)`` on ``[0, tf)`` is the Legendre series in ``2 t / tf - 1``
    (Clenshaw's recurrence, as its ``scalar``) plus the modes ``Re(a e^{z (t - t0)})``; from ``tf``
    on the constant plus the tail modes of the finite form, or 0.
    """
    import casadi as ca  # deferred: casadi only on the compiled route

    f = torque_function
    for name in ("tf", "poly", "inside", "after", "finite", "const_after"):
        if not hasattr(f, name):
            raise InvalidInputError("plan", f"the compiled route needs a plan's torque_function() (a Legendre "
                                              f"series plus modes); got {type(f).__name__} without {name!r}")
    tf = float(f.tf)
    poly = [float(v) for v in np.asarray(f.poly, dtype=float)]
    x = 2.0 * t / tf - 1.0
    b1 = b2 = 0.0
    for k in range(len(poly) - 1, 0, -1):
        b1, b2 = poly[k] + (2 * k + 1) / (k + 1) * x * b1 - (k + 1) / (k + 2) * b2, b1
    inside = poly[0] + x * b1 - 0.5 * b2

    def modes(val, terms):
        for z, a, t0 in terms:
            z, a = complex(z), complex(a)
            s = t - float(t0)
            val = val + ca.exp(z.real * s) * (a.real * ca.cos(z.imag * s) - a.imag * ca.sin(z.imag * s))
        return val

    inside = modes(inside, f.inside)
    after = modes(float(f.const_after), f.after) if f.finite else 0.0
    return ca.if_else(t < tf, inside, after)


def _segments(t_eval, breakpoints):
    t0, t1 = t_eval[0], t_eval[-1]
    edges = np.unique(np.clip([t0, *[float(b) for b in breakpoints], t1], t0, t1))
    for a, b in zip(edges[:-1], edges[1:]):
        last = b == t1
        mask = (t_eval >= a) & ((t_eval <= b) if last else (t_eval < b))
        yield float(a), float(b), mask


def _integrate(t_sym, s_sym, ode, s0, t_eval, breakpoints, rtol, atol, margin=None, margin_sym=None):
    """States on ``t_eval`` (time along the last axis) and CVODES' right-hand-side evaluations; raises
    :class:`_Diverged`."""
    import casadi as ca  # deferred: casadi only on the compiled route

    if margin_sym is not None:  # frozen outside the domain: CVODES does not stall at the singularity
        ode = ca.if_else(margin_sym > DOMAIN_MARGIN, ode, ca.DM.zeros(ode.shape))
    dae = {"x": s_sym, "t": t_sym, "ode": ode}
    opts = {"abstol": float(atol), "reltol": float(rtol), "max_num_steps": MAX_NUM_STEPS}
    states = np.empty((s0.size, t_eval.size))
    s, filled, nfev = np.asarray(s0, dtype=float), 0, 0
    for a, b, mask in _segments(t_eval, breakpoints):
        grid = np.union1d(t_eval[mask], [b])
        integ = ca.integrator("closed_loop", "cvodes", dae, a, grid.tolist(), opts)
        try:
            out = np.asarray(integ(x0=s)["xf"], dtype=float)
        except RuntimeError as exc:
            raise _Diverged(f"the integrator stopped ({str(exc).splitlines()[-1][:200]}; the solution blows up or is "
                            "too stiff)", a, s, "cvodes_failed") from None
        nfev += int(integ.stats().get("nfevals", 0))
        k = int(mask.sum())
        block = out[:, :k]
        bad = np.nonzero(~np.all(np.isfinite(block), axis=0))[0]
        if bad.size:
            j = max(int(bad[0]) - 1, 0)
            raise _Diverged("non-finite state", t_eval[filled + j], block[:, j], "nan")
        if margin is not None:
            # the frozen state's margin is DOMAIN_MARGIN to the polarised margin's round-off (<= 1e-12)
            low = np.nonzero(~(margin(block) > DOMAIN_MARGIN * (1.0 + 1e-3)))[0]
            if low.size:
                j = int(low[0])
                raise _Diverged(f"it left the model's domain, its mass matrix is singular (margin {DOMAIN_MARGIN:g} "
                                "of the undeformed arm's reached by this output time)",
                                t_eval[filled + j], block[:, j], "left_domain")
        states[:, filled:filled + k] = block
        filled += k
        s = out[:, -1]
    return states, nfev


def _check_common(arm, model, x0):
    if not isinstance(arm, FlexibleArm):
        raise InvalidInputError("arm", f"must be a FlexibleArm, got {type(arm).__name__}")
    validate.string("model", model, MODELS)
    x0 = np.zeros(arm.n_x) if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (arm.n_x,) or not np.all(np.isfinite(x0)):
        raise InvalidInputError("x0", f"must be a finite array of shape ({arm.n_x},), got shape {x0.shape}")
    if model == "nonlinear" and not arm.mass_matrix_margin(x0) > DOMAIN_MARGIN:
        raise InvalidInputError("x0", f"outside the nonlinear model's domain (mass matrix margin "
                                      f"{arm.mass_matrix_margin(x0):.3g}); start from a smaller deformation")
    return x0


def _margin_fn(arm, model):
    if model != "nonlinear":
        return None
    return lambda block: np.atleast_1d(arm.mass_matrix_margin(block[:arm.n_x]))


def _symbolic_margin(arm: FlexibleArm, x):
    """:meth:`FlexibleArm.mass_matrix_margin` as a CasADi expression of the state symbol ``x``.

    The margin is ``1 + e' H e / s(0)``, quadratic in the deformation ``e``: its matrix is recovered
    by polarisation from the method itself (at deformations of 0.1 m, where the quadratic terms
    are exact to round-off) and checked at one more state, so any arm the method handles is handled.
    """
    import casadi as ca  # deferred: casadi only on the compiled route

    n, ne = arm.n_q, arm.n_e
    h = 0.1

    def m(e):
        s = np.zeros(arm.n_x)
        s[n + 1:] = e
        return float(arm.mass_matrix_margin(s)) - 1.0

    E = np.eye(ne) * h
    diag = np.array([m(E[i]) for i in range(ne)])
    H = np.diag(diag)
    for i in range(ne):
        for j in range(i + 1, ne):
            H[i, j] = H[j, i] = 0.5 * (m(E[i] + E[j]) - diag[i] - diag[j])
    H /= h * h
    probe = np.linspace(0.05, -0.03, ne)
    if abs(1.0 + probe @ H @ probe - (m(probe) + 1.0)) > 1e-12:  # not quadratic: keep the output-grid check only
        return None
    e = x[n + 1:]
    return 1.0 + ca.dot(e, ca.mtimes(ca.DM(H), e))


def _raise(model, d: _Diverged, nx):
    raise SimulationDivergedError(f"{model} simulation diverged (compiled route): {d}", backend=BACKEND, t=d.t,
                                  state=np.asarray(d.state, dtype=float)[:nx], backend_status=d.status)


def simulate_tracking(arm: FlexibleArm, plan, t_eval, *, kp: float = 4.0, kv: float = 0.33,
                      model: str = "nonlinear", reference_arm: FlexibleArm | None = None, x0=None,
                      rtol: float = 1e-10, atol: float = 1e-13, fallback: bool = True) -> SimulationResult:
    """Reference tracking, compiled: the plan's feedforward plus the joint PD (22) on its joint reference.

    The closed loop of ``simulate(arm, t_eval, plan.torque_function().scalar, JointPD(kp, kv, ref),
    model=model, breakpoints=[plan.tf], rtol=rtol, atol=atol)`` with ``ref`` the plan's joint
    reference on ``reference_arm``'s linear model (:func:`flexopt.simulate.joint_reference`).

    Parameters
    ----------
    arm : FlexibleArm
        The simulated plant.
    plan : InversionResult
        A stable-inversion plan (``torque_function()``, ``tf``).
    t_eval : array_like, shape (N,), or float
        Output times, as :func:`flexopt.simulate.simulate`.
    kp, kv : float
        Joint PD gains.
    model : {"nonlinear", "linear"}
    reference_arm : FlexibleArm, optional
        The arm the joint reference is planned on (default the nominal ``FlexibleArm()``).
    x0 : array_like, shape (arm.n_x,), optional
        Initial plant state (the reference starts at rest).
    rtol, atol : float
        CVODES' tolerances (those of the scipy route by default).
    fallback : bool
        Rerun a diverging run on the scipy route (module docstring).

    Returns
    -------
    SimulationResult
        ``backend = "casadi.cvodes"`` (or the scipy route's after a fallback that did not diverge).

    Raises
    ------
    SimulationDivergedError
        The run diverges or leaves the nonlinear model's domain.
    """
    import casadi as ca  # deferred: casadi only on the compiled route

    JointPD(kp, kv)  # validates the gains
    x0 = _check_common(arm, model, x0)
    t_eval = output_times(t_eval)
    ref_arm = FlexibleArm() if reference_arm is None else reference_arm
    if not isinstance(ref_arm, FlexibleArm):
        raise InvalidInputError("reference_arm", f"must be a FlexibleArm, got {type(ref_arm).__name__}")
    if not (callable(getattr(plan, "torque_function", None)) and hasattr(plan, "tf")):
        raise InvalidInputError("plan", f"must be a plan with torque_function() and tf (a stable-inversion plan), "
                                        f"got {type(plan).__name__}")
    f = plan.torque_function()
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", arm.n_x)
    xr = ca.SX.sym("x_ref", ref_arm.n_x)
    u_ff = casadi_torque(f, t)
    th_d = ca.mtimes(ca.DM(ref_arm.C[1:2]), xr) + float(ref_arm.D[1, 0]) * u_ff  # the reference's joint angle
    u = u_ff + kp * (th_d - x[arm.n_q]) + kv * (xr[0] - x[0])
    ode = ca.vertcat(arm.casadi_rhs(model)(x, u), ca.mtimes(ca.DM(ref_arm.A), xr) + ca.DM(ref_arm.B) * u_ff)
    s = ca.vertcat(x, xr)
    start = time.perf_counter()
    try:
        states, nfev = _integrate(t, s, ode, np.concatenate([x0, np.zeros(ref_arm.n_x)]), t_eval, [plan.tf], rtol, atol,
                            _margin_fn(arm, model), _symbolic_margin(arm, x) if model == "nonlinear" else None)
    except _Diverged as d:
        if not fallback:
            _raise(model, d, arm.n_x)
        ref, _ = joint_reference(plan, ref_arm, t_eval)
        return simulate(arm, t_eval, f.scalar, JointPD(kp, kv, ref), model=model, x0=x0, breakpoints=[plan.tf],
                        rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    xs = states[:arm.n_x]
    tau = np.asarray(ca.Function("tau", [t, s], [u]).map(t_eval.size)(t_eval[None, :], states), dtype=float).ravel()
    outputs = arm.C @ xs + arm.D @ tau[None, :]
    return SimulationResult(t=t_eval, x=xs, tau=tau, tip=outputs[0], theta=outputs[1], eta1=outputs[2],
                            z=np.zeros((0, t_eval.size)), model=model, status=Status.OPTIMAL, nfev=nfev,
                            wall_time_s=wall, arm=arm, backend=BACKEND)


def simulate_path_following(spec, arm: FlexibleArm, model: str = "linear", *, controller=None, x0=None,
                            rtol: float = 1e-9, atol: float = 1e-12, fallback: bool = True):
    """Path following, compiled: :func:`flexopt.pathfollow.simulate_path_following` through CVODES.

    The same parameters (except ``method``: CVODES chooses), defaults and result
    (:class:`~flexopt.pathfollow.PathFollowingResult`, on the same output times),
    ``backend = "casadi.cvodes"``; ``fallback`` as in
    :func:`simulate_tracking`. ``nfev`` counts CVODES' right-hand-side evaluations.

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
    x0 = _check_common(arm, model, x0)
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
        states, nfev = _integrate(t, s, ode, s0, t_eval, [], rtol, atol, _margin_fn(arm, model),
                            _symbolic_margin(arm, x) if model == "nonlinear" else None)
    except _Diverged as d:
        if not fallback:
            _raise(model, d, arm.n_x)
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
