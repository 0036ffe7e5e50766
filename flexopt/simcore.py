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

*The exact linear route* (``simulate_tracking(..., model="linear", method="expm")``). On the linear
model the whole tracking loop is linear time-invariant, ``s' = M s + N u_ff(t)`` with ``s`` the plant
and the reference states, and the feedforward is, on each piece between breakpoints (``tf``), a
polynomial plus exponentials: the output of an autonomous linear generator. Per run of equal output
steps ``h`` one matrix exponential of the loop augmented with the generator (the polynomial's scaled
Taylor coefficients ``p^(j)(t) h^j``, a nilpotent shift, and the modes ``diag(z)``, in real form) gives
``s(t + h) = Phi s(t) + Gamma g(t)``, the generator's state ``g`` taken from the closed form at each
output time (so the shift is never propagated over a segment, only over one step); the recurrence is a
prefix scan over the powers ``Phi^(2^m)``. Exact to round-off: ``Gamma`` from scipy's ``expm`` of the
balanced augmented matrix, ``Phi`` and its powers in extended precision (``numpy.longdouble``), as they
multiply every output's state (scipy's double-precision powers left ~6e-14 m in a 5 s tip of the
2-element arm). No integrator, no tolerances; ``nfev`` counts the augmented exponentials (one per run of
equal steps). A torque without that closed form, or a run that does not stay finite, takes the CVODES
route.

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
from numpy.polynomial import legendre as npleg

from flexopt.arm.model import FlexibleArm
from flexopt.cvodes import BACKEND, MAX_NUM_STEPS, Diverged, check_common, integrate, margin_fn, raise_diverged, \
    symbolic_margin
from flexopt import validate
from flexopt.errors import InvalidInputError
from flexopt.pathfollow.compiled import simulate_path_following
from flexopt.simulate import JointPD, SimulationResult, joint_reference, output_times, simulate
from flexopt.status import Status

__all__ = ["BACKEND", "EXACT_BACKEND", "TRACKING_METHODS", "MAX_NUM_STEPS", "simulate_tracking",
           "simulate_path_following", "casadi_torque"]

#: the backend word of the exact linear route of :func:`simulate_tracking` (``method="expm"``)
EXACT_BACKEND = "exact[expm]"

#: the routes of :func:`simulate_tracking`: CVODES on the compiled expression, or the linear loop solved exactly
TRACKING_METHODS = ("cvodes", "expm")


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


def _torque_pieces(f):
    """The plan's feedforward as generator pieces, or None when ``f`` is not a Legendre-plus-modes torque.

    A list of ``(end, poly, scale, modes)``: on ``[previous end, end)`` the torque is the Legendre series
    ``poly`` in ``x = scale * t - 1`` plus ``Re(a e^{z (t - t0)})`` for ``(z, a, t0)`` in ``modes`` (the
    evaluation of :class:`~flexopt.inversion.program.TorqueFunction`: the inside expression before ``tf``,
    the constant plus the tails, or 0, from ``tf`` on).
    """
    for name in ("tf", "poly", "inside", "after", "finite", "const_after"):
        if not hasattr(f, name):
            return None
    try:
        tf = float(f.tf)
        poly = np.asarray(f.poly, dtype=float).ravel()
        inside = [(complex(z), complex(a), float(t0)) for z, a, t0 in f.inside]
        after = [(complex(z), complex(a), float(t0)) for z, a, t0 in f.after] if f.finite else []
        const = float(f.const_after) if f.finite else 0.0
    except (TypeError, ValueError):
        return None
    values = [tf, const, *poly, *(v for m in inside + after for v in (m[0], m[1], m[2]))]
    if not (tf > 0 and np.all(np.isfinite(np.asarray(values, dtype=complex)))):
        return None
    return [(tf, poly, 2.0 / tf, inside), (np.inf, np.array([const]), 0.0, after)]


class _Generator:
    """One piece of the feedforward as the output of an autonomous linear system, in steps of ``h``.

    The state at a time ``t`` is ``g = [p(t), p'(t) h, ..., p^(d)(t) h^d, modes]``: the polynomial's scaled
    Taylor coefficients (``dg_j / d(s/h) = g_(j+1)``, a nilpotent shift: exact for a polynomial of degree
    ``d``) and, per mode, ``Re e`` (a real ``z``) or ``(Re e, Im e)`` with ``e = a e^{z (t - t0)}``. The
    state is computed afresh from the closed form at the start of every step (not propagated), so the
    shift's conditioning over a long segment never enters: only one step's exponential does.
    """

    def __init__(self, poly, scale, modes):
        self.derivs = [poly]  # Legendre coefficients of p, p', p'', ... in x (d/dt = scale d/dx)
        while self.derivs[-1].size > 1:
            self.derivs.append(npleg.legder(self.derivs[-1]) * scale)
        if not np.any(poly):
            self.derivs = []
        self.scale, self.modes = scale, modes
        self.n = len(self.derivs) + sum(1 if z.imag == 0.0 else 2 for z, _, _ in modes)

    def generator(self, h):
        """``(G, c)``: ``dg/d(s/h) = G g`` and the torque ``c @ g``."""
        G, c = np.zeros((self.n, self.n)), np.zeros(self.n)
        nd = len(self.derivs)
        G[np.arange(nd - 1), np.arange(1, nd)] = 1.0
        if nd:
            c[0] = 1.0
        k = nd
        for z, _, _ in self.modes:
            c[k] = 1.0
            if z.imag == 0.0:
                G[k, k] = z.real * h
                k += 1
            else:
                G[k:k + 2, k:k + 2] = h * np.array([[z.real, -z.imag], [z.imag, z.real]])
                k += 2
        return G, c

    def state(self, t, h):
        """The generator's state at the times ``t`` for steps of ``h``, shape ``(n, t.size)``."""
        g = np.empty((self.n, t.size))
        x = self.scale * t - 1.0
        for j, d in enumerate(self.derivs):
            g[j] = npleg.legval(x, d) * h**j
        k = len(self.derivs)
        for z, a, t0 in self.modes:
            if z.imag == 0.0:
                g[k] = a.real * np.exp(z.real * (t - t0))
                k += 1
            else:
                e = a * np.exp(z * (t - t0))
                g[k], g[k + 1] = e.real, e.imag
                k += 2
        return g


def _balance(E):
    """The diagonal of a similarity ``D`` that balances ``E`` (LAPACK ``gebal``; powers of 2, so exact)."""
    from scipy.linalg import matrix_balance

    with np.errstate(invalid="ignore"):  # scipy casts its unused permutation (permute=False) to int
        return np.diag(matrix_balance(E, permute=False)[1])


def _balanced_expm(E):
    """``scipy.linalg.expm(E)`` on ``E`` balanced: its rounding is relative to the balanced norm, so the
    small blocks (the loop's response to the generator, ``Gamma``) keep their own relative accuracy."""
    from scipy.linalg import expm

    scale = _balance(E)
    return expm(E / scale[:, None] * scale[None, :]) * scale[:, None] / scale[None, :]


def _extended_expm(E):
    """``expm(E)`` in extended precision, as a ``numpy.longdouble`` array (64-bit significand on x86): the
    balanced matrix scaled by ``2^-s`` to a 1-norm of at most 1/2, its Taylor series summed to the
    extended precision's rounding and squared ``s`` times.

    The loop's ``Phi^(2^m)`` of the prefix scan multiply the states of every output: computed by scipy's
    double-precision ``expm(2^m h M)`` (norms up to ~2600 on the 2-element arm), they left ~6e-14 m in
    its tip over 5 s, against the same route with every exponential computed by mpmath at 34 digits; the
    powers squared in extended precision from this ``Phi`` leave none that the oracle can see. Where
    ``longdouble`` is double (Windows, macOS on arm64) this is double precision (unmeasured there)."""
    scale = _balance(E)
    X = (E / scale[:, None] * scale[None, :]).astype(np.longdouble)
    norm = float(np.max(np.sum(np.abs(X), axis=0)))
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = X / np.longdouble(2.0**s)
    F = np.eye(E.shape[0], dtype=np.longdouble) + X
    term, eps = X, np.finfo(np.longdouble).eps
    for k in range(2, 60):
        term = term @ X / k
        F += term
        if np.max(np.abs(term)) <= eps * np.max(np.abs(F)) * 1e-2:
            break
    for _ in range(s):
        F = F @ F
    return F * (scale[:, None] / scale[None, :]).astype(np.longdouble)


def _exact_linear_loop(M, N, pieces, s0, t_eval):
    """``s' = M s + N u_ff(t)`` solved exactly on the output grid, piece by piece.

    Per run of equal steps ``h`` between breakpoints: one matrix exponential of the loop augmented with the
    piece's generator gives ``s(t + h) = Phi s(t) + Gamma g(t)`` (``g`` the generator's state, from the
    closed form); the recurrence ``s_(k+1) = Phi s_k + w_k`` is summed as a prefix scan in ``log2`` levels,
    each a product with ``Phi^(2^m)`` (squared in extended precision from the extended-precision ``Phi``).
    A run is a maximal sequence of steps equal to a few ulps of the times, taken as the uniform grid
    between its ends when no time is further than that from it (the state's time offset is then rounding);
    otherwise one step. Returns the states on ``t_eval`` (shape ``(n_s, N)``), the torque ``u_ff`` there
    and the number of (augmented) matrix exponentials.
    """
    ns = M.shape[0]
    states = np.empty((ns, t_eval.size))
    u_ff = np.empty(t_eval.size)
    n_expm = 0
    s = np.asarray(s0, dtype=float)
    start, t_end = -np.inf, t_eval[-1]
    begin = t_eval[0]
    for end, poly, scale, modes in pieces:
        last = end >= t_end
        lo, hi = max(begin, start), min(end, t_end)
        if hi < lo or (hi == lo and not last):
            start = end
            continue
        mask = (t_eval >= lo) & ((t_eval <= hi) if last else (t_eval < hi))
        idx = np.nonzero(mask)[0]
        nodes = np.union1d(t_eval[idx], [lo, hi])
        gen = _Generator(poly, scale, modes)
        c = gen.generator(1.0)[1]  # the torque's row (independent of the step)
        traj = np.empty((ns, nodes.size))
        traj[:, 0] = s
        forcing = np.empty(nodes.size)
        steps = np.diff(nodes)
        tol = 8 * np.finfo(float).eps * max(abs(nodes[0]), abs(nodes[-1]))
        i = 0
        while i < steps.size:  # maximal runs of equal steps (to a few ulps of the times)
            off = np.nonzero(np.abs(steps[i + 1:] - steps[i]) > 2 * tol)[0]
            j = i + 1 + int(off[0]) if off.size else steps.size
            L = j - i
            h = (nodes[j] - nodes[i]) / L
            tk = nodes[i] + h * np.arange(L)
            if L > 1 and np.max(np.abs(tk - nodes[i:j])) > tol:  # a drifting grid: one step at a time
                j, L, h, tk = i + 1, 1, steps[i], nodes[i:i + 1]
            G = gen.generator(h)[0]
            E = np.zeros((ns + gen.n, ns + gen.n))
            E[:ns, :ns] = M * h
            E[:ns, ns:] = h * np.outer(N, c)
            E[ns:, ns:] = G
            F = _balanced_expm(E)  # Gamma: used once per step, in double
            Phi = _extended_expm(M * h)  # Phi: raised to the scan's powers, in extended precision
            n_expm += 1
            g = gen.state(tk, h)
            forcing[i:j] = c @ g
            S = np.empty((ns, L + 1))
            S[:, 0] = traj[:, i]
            S[:, 1:] = F[:ns, ns:] @ g
            d, P = 1, Phi
            while d <= L:  # S_k <- sum_(m <= k) Phi^(k-m) S_m: a Hillis-Steele scan
                S[:, d:] += P.astype(float) @ S[:, :-d]
                d *= 2
                if d <= L:
                    P = P @ P  # Phi^d squared in extended precision (relative error ~ d * 1e-19)
            traj[:, i + 1:j + 1] = S[:, 1:]
            i = j
        forcing[-1] = c @ gen.state(nodes[-1:], 1.0)[:, 0]
        pos = np.searchsorted(nodes, t_eval[idx])
        states[:, idx] = traj[:, pos]
        u_ff[idx] = forcing[pos]
        s = traj[:, -1]
        start = end
        if last:
            break
    return states, u_ff, n_expm


def simulate_tracking(arm: FlexibleArm, plan, t_eval, *, kp: float = 4.0, kv: float = 0.33,
                      model: str = "nonlinear", reference_arm: FlexibleArm | None = None, x0=None,
                      rtol: float = 1e-10, atol: float = 1e-13, fallback: bool = True,
                      method: str = "cvodes") -> SimulationResult:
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
    method : {"cvodes", "expm"}
        ``"cvodes"``: the compiled expression integrated by CVODES. ``"expm"`` (linear model only): the
        loop solved exactly, to round-off (module docstring, *The exact linear route*); ``rtol`` and
        ``atol`` do not apply. A plan whose torque is not a Legendre series plus modes (a spline plan),
        or a run that does not stay finite, takes the ``"cvodes"`` route instead.

    Returns
    -------
    SimulationResult
        ``backend = "casadi.cvodes"`` (or the scipy route's after a fallback that did not diverge), or
        :data:`EXACT_BACKEND` on the exact route (``nfev`` then counts its matrix exponentials).

    Raises
    ------
    SimulationDivergedError
        The run diverges or leaves the nonlinear model's domain.
    """
    JointPD(kp, kv)  # validates the gains
    validate.string("method", method, TRACKING_METHODS)
    x0 = check_common(arm, model, x0)
    t_eval = output_times(t_eval)
    ref_arm = FlexibleArm() if reference_arm is None else reference_arm
    if not isinstance(ref_arm, FlexibleArm):
        raise InvalidInputError("reference_arm", f"must be a FlexibleArm, got {type(ref_arm).__name__}")
    if not (callable(getattr(plan, "torque_function", None)) and hasattr(plan, "tf")):
        raise InvalidInputError("plan", f"must be a plan with torque_function() and tf (a stable-inversion plan), "
                                        f"got {type(plan).__name__}")
    f = plan.torque_function()
    if method == "expm":
        if model != "linear":
            raise InvalidInputError("method", f"'expm' solves the linear model only, got model={model!r}; use "
                                              "method='cvodes' for the nonlinear one")
        pieces = _torque_pieces(f)
        if pieces is not None:
            exact = _exact_tracking(arm, ref_arm, pieces, t_eval, kp, kv, x0)
            if exact is not None:
                return exact
    import casadi as ca  # deferred: casadi only on the compiled route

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


def _exact_tracking(arm, ref_arm, pieces, t_eval, kp, kv, x0):
    """The linear tracking loop solved by :func:`_exact_linear_loop`, or None when it does not stay finite.

    The loop's state ``s = (x, x_ref)``: ``u = (1 + kp D_ref[1]) u_ff + K s`` with ``K`` the joint PD on the
    reference's joint angle ``C_ref[1] x_ref + D_ref[1] u_ff`` and rate ``x_ref[0]``; ``x' = A x + B u``,
    ``x_ref' = A_ref x_ref + B_ref u_ff`` (the compiled route's expression, term for term).
    """
    n, nr = arm.n_x, ref_arm.n_x
    K = np.zeros(n + nr)
    K[arm.n_q] -= kp
    K[0] -= kv
    K[n:] += kp * np.asarray(ref_arm.C[1], dtype=float)
    K[n] += kv
    gain = 1.0 + kp * float(ref_arm.D[1, 0])
    B = np.asarray(arm.B, dtype=float)[:, 0]
    M = np.zeros((n + nr, n + nr))
    M[:n, :n] = arm.A
    M[:n] += np.outer(B, K)
    M[n:, n:] = ref_arm.A
    N = np.concatenate([gain * B, np.asarray(ref_arm.B, dtype=float)[:, 0]])
    start = time.perf_counter()
    states, u_ff, n_expm = _exact_linear_loop(M, N, pieces, np.concatenate([x0, np.zeros(nr)]), t_eval)
    wall = time.perf_counter() - start
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(u_ff))):
        return None
    xs = states[:n]
    tau = gain * u_ff + K @ states
    outputs = arm.C @ xs + arm.D @ tau[None, :]
    return SimulationResult(t=t_eval, x=xs, tau=tau, tip=outputs[0], theta=outputs[1], eta1=outputs[2],
                            z=np.zeros((0, t_eval.size)), model="linear", status=Status.OPTIMAL, nfev=n_expm,
                            wall_time_s=wall, arm=arm, backend=EXACT_BACKEND)
