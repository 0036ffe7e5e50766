"""The core of the compiled closed loops: a CasADi expression of the loop integrated by CVODES.

Shared by :mod:`flexopt.simcore` (reference tracking), :mod:`flexopt.pathfollow.compiled` (path
following) and :mod:`flexopt.mpc.closedloop` (the MPC's closed loop); the module docstring of
:mod:`flexopt.simcore` describes the method, the tolerances, the breakpoints and how divergence is
detected. Here: :func:`integrate` (one CVODES integrator per segment between breakpoints, the
states on the output grid, the domain check), its built-once twin for a loop sampled by an outer
controller (:class:`IntervalIntegrator`, the held output a parameter), the input checks shared by
the loops (:func:`check_common`), the nonlinear model's domain margin as a function of the output
block (:func:`margin_fn`) and as a CasADi expression (:func:`symbolic_margin`), and the error
raised on divergence (:func:`raise_diverged`).

*Method and tolerances* (:func:`cvodes_options`, both integrators): CVODES runs Adams-Moulton
(:data:`METHOD`, variable order, Newton iterations) at :data:`TOL_FACTOR` (a hundredth) of the
requested ``rtol`` and ``atol``, so that its *global* error stays within the multiple of the
requested tolerances that DOP853's does, ``100 (rtol |s| + atol)`` (the premise of the
tests/test_simcore.py and tests/test_mpc_compiled.py bounds). CVODES controls each step's local
error; over a lightly damped mode the steps' errors add up for the mode's decay time, so its global
error is up to the number of steps in that time times the local one. On the 2-element arm (the
closed loop's least damped mode -7.1 +- 1307j, decay time 0.14 s, ~2000 steps) the default BDF at
the requested tolerance was 2100 times it (``eta2_dot``; MPC loop, replayed moves) and 1900 (5 s
path-following run), Adams 180-470 (MPC loop, 2- and 3-element arms); Adams at a hundredth is
within 5 times the requested tolerance on all of them and on the IST arm, DOP853 within 10-55. The
loops are not stiff at these tolerances (the steps, ~50-70 us, resolve the fastest mode,
``|h lambda| < 0.2``), and Adams' higher orders take fewer steps than BDF: it costs 0.8-0.9 times
BDF at the requested tolerance on the MPC loops and a 5 s tracking run, 1.3 times on a 5 s path-following
run of the IST arm (BDF at a hundredth: 1.0-1.9 times).
"""

from __future__ import annotations

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.simulate import DOMAIN_MARGIN, MODELS

__all__ = ["BACKEND", "MAX_NUM_STEPS", "METHOD", "TOL_FACTOR", "cvodes_options", "Diverged", "integrate",
           "IntervalIntegrator", "check_common", "margin_fn", "symbolic_margin", "raise_diverged"]

#: the backend recorded on the results of the compiled loops
BACKEND = "casadi.cvodes"
#: CVODES' limit of internal steps between two output times
MAX_NUM_STEPS = 200_000
#: CVODES' linear multistep method (module docstring)
METHOD = "adams"
#: CVODES' tolerances as a fraction of the requested ones (module docstring)
TOL_FACTOR = 1e-2


class Diverged(Exception):
    """A compiled run left the domain, became non-finite or CVODES stopped (time, state, status)."""

    def __init__(self, message, t, state, status):
        super().__init__(message)
        self.t, self.state, self.status = t, state, status


def _segments(t_eval, breakpoints):
    t0, t1 = t_eval[0], t_eval[-1]
    edges = np.unique(np.clip([t0, *[float(b) for b in breakpoints], t1], t0, t1))
    for a, b in zip(edges[:-1], edges[1:]):
        last = b == t1
        mask = (t_eval >= a) & ((t_eval <= b) if last else (t_eval < b))
        yield float(a), float(b), mask


def _check_block(block, t_block, margin):
    """Raise :class:`Diverged` at the first output sample of ``block`` (times ``t_block``) that is not finite
    (the sample before it is reported) or, with ``margin``, outside the nonlinear model's domain."""
    bad = np.nonzero(~np.all(np.isfinite(block), axis=0))[0]
    if bad.size:
        j = max(int(bad[0]) - 1, 0)
        raise Diverged("non-finite state", t_block[j], block[:, j], "nan")
    if margin is not None:
        # the frozen state's margin is DOMAIN_MARGIN to the polarised margin's round-off (<= 1e-12)
        low = np.nonzero(~(margin(block) > DOMAIN_MARGIN * (1.0 + 1e-3)))[0]
        if low.size:
            j = int(low[0])
            raise Diverged(f"it left the model's domain, its mass matrix is singular (margin {DOMAIN_MARGIN:g} "
                           "of the undeformed arm's reached by this output time)", t_block[j], block[:, j],
                           "left_domain")


def _frozen(ode, margin_sym):
    import casadi as ca  # deferred: casadi only on the compiled route

    if margin_sym is None:
        return ode
    # frozen outside the domain: CVODES does not stall at the singularity
    return ca.if_else(margin_sym > DOMAIN_MARGIN, ode, ca.DM.zeros(ode.shape))


def cvodes_options(rtol: float, atol: float) -> dict:
    """CasADi's ``cvodes`` options for the requested tolerances: :data:`METHOD` at :data:`TOL_FACTOR`
    of ``rtol`` and ``atol`` (module docstring), at most :data:`MAX_NUM_STEPS` steps between output times."""
    return {"abstol": float(atol) * TOL_FACTOR, "reltol": float(rtol) * TOL_FACTOR, "max_num_steps": MAX_NUM_STEPS,
            "linear_multistep_method": METHOD}


def _stopped(exc) -> str:
    return (f"the integrator stopped ({str(exc).splitlines()[-1][:200]}; the solution blows up or is "
            "too stiff)")


def integrate(t_sym, s_sym, ode, s0, t_eval, breakpoints, rtol, atol, margin=None, margin_sym=None):
    """States on ``t_eval`` (time along the last axis) and CVODES' right-hand-side evaluations; raises
    :class:`Diverged`."""
    import casadi as ca  # deferred: casadi only on the compiled route

    dae = {"x": s_sym, "t": t_sym, "ode": _frozen(ode, margin_sym)}
    opts = cvodes_options(rtol, atol)
    states = np.empty((s0.size, t_eval.size))
    s, filled, nfev = np.asarray(s0, dtype=float), 0, 0
    for a, b, mask in _segments(t_eval, breakpoints):
        grid = np.union1d(t_eval[mask], [b])
        integ = ca.integrator("closed_loop", "cvodes", dae, a, grid.tolist(), opts)
        try:
            out = np.asarray(integ(x0=s)["xf"], dtype=float)
        except RuntimeError as exc:
            raise Diverged(_stopped(exc), a, s, "cvodes_failed") from None
        nfev += int(integ.stats().get("nfevals", 0))
        k = int(mask.sum())
        block = out[:, :k]
        _check_block(block, t_eval[filled:filled + k], margin)
        states[:, filled:filled + k] = block
        filled += k
        s = out[:, -1]
    return states, nfev


class IntervalIntegrator:
    """CVODES for an autonomous loop with a parameter, built once and called once per interval.

    ``d s / dt = ode(s, p)`` (no explicit time) integrated from ``s0`` over ``grid`` (increasing, starting at
    0: the output times relative to the interval's start) with the parameter ``p`` held: the loop
    between two samples of a sampled outer controller whose output is ``p``. The integrator is
    built here, once (the ``casadi.integrator`` construction costs ~100 times a call); each call
    re-initialises CVODES at ``s0`` (nothing carries over between calls). The method and tolerances
    (:func:`cvodes_options`, the requested ``rtol``, ``atol`` scaled by :data:`TOL_FACTOR`), the frozen
    right-hand side outside the nonlinear model's domain (``margin_sym``) and the checks on the
    output grid (``margin``) are those of :func:`integrate`.

    Parameters
    ----------
    s_sym, p_sym : casadi.SX
        The state and parameter symbols.
    ode : casadi.SX
        The right-hand side, a function of ``s_sym`` and ``p_sym``.
    grid : array_like, shape (G,)
        Output times relative to the interval's start, ``grid[0] = 0``.
    rtol, atol : float
    margin, margin_sym : optional
        As :func:`integrate` (:func:`margin_fn`, :func:`symbolic_margin`).
    """

    def __init__(self, s_sym, p_sym, ode, grid, rtol, atol, margin=None, margin_sym=None):
        import casadi as ca  # deferred: casadi only on the compiled route

        self.grid = np.asarray(grid, dtype=float)
        if self.grid.ndim != 1 or self.grid.size < 2 or self.grid[0] != 0.0 or np.any(np.diff(self.grid) <= 0):
            raise InvalidInputError("grid", f"must increase from 0 with at least two times, got {grid!r}")
        dae = {"x": s_sym, "p": p_sym, "ode": _frozen(ode, margin_sym)}
        self._f = ca.integrator("interval", "cvodes", dae, 0.0, self.grid[1:].tolist(),
                                 cvodes_options(rtol, atol))
        self._margin = margin

    def __call__(self, s0, p, t0: float = 0.0) -> np.ndarray:
        """The states on ``t0 + grid`` (shape (n_s, G), the first column ``s0``); raises :class:`Diverged`
        with the absolute time (``t0`` plus the relative one)."""
        s0 = np.asarray(s0, dtype=float)
        try:
            out = np.asarray(self._f(x0=s0, p=p)["xf"], dtype=float)
        except RuntimeError as exc:
            raise Diverged(_stopped(exc), t0, s0, "cvodes_failed") from None
        states = np.hstack([s0[:, None], out.reshape(s0.size, -1)])
        _check_block(states, t0 + self.grid, self._margin)
        return states


def check_common(arm, model, x0):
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


def margin_fn(arm, model):
    if model != "nonlinear":
        return None
    return lambda block: np.atleast_1d(arm.mass_matrix_margin(block[:arm.n_x]))


def symbolic_margin(arm: FlexibleArm, x):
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


def raise_diverged(model, d: Diverged, nx):
    raise SimulationDivergedError(f"{model} simulation diverged (compiled route): {d}", backend=BACKEND, t=d.t,
                                  state=np.asarray(d.state, dtype=float)[:nx], backend_status=d.status)
