"""Compiled closed-loop simulation: the whole loop as one CasADi expression, integrated by CVODES.

The routes of :func:`flexopt.simulate.simulate` call a Python right-hand side from scipy's
``solve_ivp``; on a 5 s closed-loop run of the nonlinear arm that call is nearly all of the time
(tens of thousands of evaluations). Here the plant (:meth:`FlexibleArm.casadi_rhs`, linear or
nonlinear, any number of elements or modes), the control law and its reference are written once
as a CasADi expression and integrated by CasADi's ``cvodes`` (SUNDIALS, variable-order
Adams-Moulton with Newton iterations, in C) on the requested output grid, for the relative and
absolute tolerances of the scipy route: CVODES runs at a hundredth of them, so that its global
error stays within the multiple of them that DOP853's does (:mod:`flexopt.cvodes`, *Method and
tolerances*). Two closed loops:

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

The shared CVODES core is :mod:`flexopt.cvodes`; the path-following loop lives in
:mod:`flexopt.pathfollow.compiled` (re-exported here), so the ``[path]`` problems can run it.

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

from flexopt.arm.model import FlexibleArm
from flexopt.cvodes import BACKEND, MAX_NUM_STEPS, Diverged, check_common, integrate, margin_fn, raise_diverged, \
    symbolic_margin
from flexopt.errors import InvalidInputError
from flexopt.pathfollow.compiled import simulate_path_following
from flexopt.simulate import JointPD, SimulationResult, joint_reference, output_times, simulate
from flexopt.status import Status

__all__ = ["BACKEND", "MAX_NUM_STEPS", "simulate_tracking", "simulate_path_following", "casadi_torque"]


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
        The requested tolerances (those of the scipy route by default); CVODES runs at
        :data:`flexopt.cvodes.TOL_FACTOR` of them.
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
    x0 = check_common(arm, model, x0)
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
        states, nfev = integrate(t, s, ode, np.concatenate([x0, np.zeros(ref_arm.n_x)]), t_eval, [plan.tf], rtol, atol,
                            margin_fn(arm, model), symbolic_margin(arm, x) if model == "nonlinear" else None)
    except Diverged as d:
        if not fallback:
            raise_diverged(model, d, arm.n_x)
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
