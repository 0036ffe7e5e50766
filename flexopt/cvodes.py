"""The core of the compiled closed loops: a CasADi expression of the loop integrated by CVODES.

Shared by :mod:`flexopt.simcore` (reference tracking) and :mod:`flexopt.pathfollow.compiled` (path
following); the module docstring of :mod:`flexopt.simcore` describes the method, the tolerances,
the breakpoints and how divergence is detected. Here: :func:`integrate` (one CVODES integrator per
segment between breakpoints, the states on the output grid, the domain check), the input checks
shared by both loops (:func:`check_common`), the nonlinear model's domain margin as a function of
the output block (:func:`margin_fn`) and as a CasADi expression (:func:`symbolic_margin`), and the
error raised on divergence (:func:`raise_diverged`).
"""

from __future__ import annotations

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.simulate import DOMAIN_MARGIN, MODELS

__all__ = ["BACKEND", "MAX_NUM_STEPS", "Diverged", "integrate", "check_common", "margin_fn", "symbolic_margin",
           "raise_diverged"]

#: the backend recorded on the results of the compiled loops
BACKEND = "casadi.cvodes"
#: CVODES' limit of internal steps between two output times
MAX_NUM_STEPS = 200_000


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


def integrate(t_sym, s_sym, ode, s0, t_eval, breakpoints, rtol, atol, margin=None, margin_sym=None):
    """States on ``t_eval`` (time along the last axis) and CVODES' right-hand-side evaluations; raises
    :class:`Diverged`."""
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
            raise Diverged(f"the integrator stopped ({str(exc).splitlines()[-1][:200]}; the solution blows up or is "
                            "too stiff)", a, s, "cvodes_failed") from None
        nfev += int(integ.stats().get("nfevals", 0))
        k = int(mask.sum())
        block = out[:, :k]
        bad = np.nonzero(~np.all(np.isfinite(block), axis=0))[0]
        if bad.size:
            j = max(int(bad[0]) - 1, 0)
            raise Diverged("non-finite state", t_eval[filled + j], block[:, j], "nan")
        if margin is not None:
            # the frozen state's margin is DOMAIN_MARGIN to the polarised margin's round-off (<= 1e-12)
            low = np.nonzero(~(margin(block) > DOMAIN_MARGIN * (1.0 + 1e-3)))[0]
            if low.size:
                j = int(low[0])
                raise Diverged(f"it left the model's domain, its mass matrix is singular (margin {DOMAIN_MARGIN:g} "
                                "of the undeformed arm's reached by this output time)",
                                t_eval[filled + j], block[:, j], "left_domain")
        states[:, filled:filled + k] = block
        filled += k
        s = out[:, -1]
    return states, nfev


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
