"""Reference form of the MPC: the nonlinear program in CasADi, solved by IPOPT to convergence.

Same decision (``N`` path accelerations and the two torque slacks), grid, error-coordinate
prediction, cost and constraints as the fast form, but solved as the full nonlinear program (an
interior-point method run to ``tol = 1e-10``) instead of one QP per step. The torque and the path
error along a plan come from :meth:`~flexopt.mpc.model.PredictionModel.linearise` wrapped in a
CasADi :class:`casadi.Callback` (:func:`~flexopt.mpc.casadi_fns.prediction_callback`: value and exact
Jacobian; the Jacobians are checked against finite differences in the tests), and IPOPT uses a
limited-memory Hessian (a symbolic form of the prediction was far slower to build and to solve:
``benchmarks/README.md``).

Built once; the state is set on the callback before each solve, warm-started from the shifted
previous solution.
"""

from __future__ import annotations

import time

import numpy as np

from flexopt.errors import SolverError
from flexopt.mpc.casadi_fns import prediction_callback
from flexopt.mpc.design import MPCDesign
from flexopt.mpc.fast import SLACK_PENALTY, StepResult, finish_step, judge_slack, slack_quadratic
from flexopt.status import MPC_IPOPT_STATUS, Status, ipopt_status

__all__ = ["ReferenceMPC", "MPC_IPOPT_STATUS", "IPOPT_DEFAULTS", "IPOPT_CONSTR_VIOL_TOL"]

# MPC_IPOPT_STATUS (IPOPT's words as the MPC reads them: flexopt.status.IPOPT_STATUS with
# Restoration_Failed read as infeasible) lives in flexopt.status and is re-exported here

#: IPOPT's own default ``constr_viol_tol`` (absolute), the tolerance of the residual check of a
#: stalled search direction when ``spec.ipopt`` does not set it
IPOPT_CONSTR_VIOL_TOL = 1e-4

IPOPT_DEFAULTS = {"tol": 1e-10, "acceptable_tol": 1e-8, "max_iter": 500, "print_level": 0, "sb": "yes",
                  "mu_strategy": "adaptive", "hessian_approximation": "limited-memory"}


class ReferenceMPC:
    """CasADi/IPOPT form of the MPC, built once; :meth:`step` has the signature of :meth:`FastMPC.step`."""

    backend = "ipopt"

    def __init__(self, design: MPCDesign):
        import casadi as ca

        self.design = design
        self.spec = spec = design.spec
        m = self.model = design.model
        N, nf, M = m.N, m.nf, m.M
        self._pred = prediction_callback(m, ("u", "e"), name="mpc_prediction")
        z = ca.MX.sym("z", N + 2)
        a, s1, s2 = z[:N], z[N], z[N + 1]
        p = ca.MX.sym("p")  # gamma_dot_k
        ue = self._pred(a)
        u, e = ue[:nf], ue[nf:]
        v = p + ca.mtimes(ca.DM(m.Gv[1:]), a)
        wts = spec.weights
        J = wts.error * m.dt * ca.sumsqr(e) + wts.speed * m.dt * ca.sumsqr(v - design.speed_target) \
            + wts.accel * m.Ts * ca.sumsqr(a) + SLACK_PENALTY * (s1 + s2) + slack_quadratic(spec.umax) * (s1**2 + s2**2)
        Ms = M
        g = ca.vertcat(u[:Ms] - s1, u[:Ms] + s1, u[Ms:] - s2, u[Ms:] + s2, p + ca.mtimes(ca.DM(m.Gk), a))
        ub, inf = spec.torque_bound, np.inf
        self._lbg = np.concatenate([np.full(Ms, -inf), np.full(Ms, -ub), np.full(nf - Ms, -inf), np.full(nf - Ms, -ub),
                                    np.zeros(N)])
        self._ubg = np.concatenate([np.full(Ms, ub), np.full(Ms, inf), np.full(nf - Ms, ub), np.full(nf - Ms, inf),
                                    np.full(N, spec.vmax)])
        self._lbx = np.concatenate([np.full(N, -spec.amax), [0.0, 0.0]])
        self._ubx = np.concatenate([np.full(N, spec.amax), [inf, inf]])
        self.options = {**IPOPT_DEFAULTS, **spec.ipopt}
        opts = {"ipopt." + k: val for k, val in self.options.items()}
        opts["print_time"] = False
        t0 = time.perf_counter()
        try:
            self._solver = ca.nlpsol("mpc_reference", "ipopt", {"x": z, "p": p, "f": J, "g": g}, opts)
        except RuntimeError as exc:
            raise SolverError(f"building the NLP failed: {exc}", backend="ipopt", backend_status="build",
                              status=Status.SOLVER_ERROR) from exc
        self.build_time_s = time.perf_counter() - t0
        self._plan = np.zeros(N)
        self._fresh = True

    def reset(self, plan=None) -> None:
        """Start again: the next step is warm-started from ``plan`` (not shifted), default zeros."""
        self._plan = np.zeros(self.model.N) if plan is None else np.asarray(plan, float).copy()
        self._fresh = True

    @property
    def plan(self) -> np.ndarray:
        return self._plan.copy()

    def plan_at_rest(self) -> np.ndarray:
        """The plan of a fresh solve at rest (zero state, ``gamma0``, ``gamma_dot = 0``): the first
        plan the fast form starts from (the RTI's linearisation around a zero plan is degenerate
        there). Resets the solver first."""
        self.reset()
        return self.step(np.zeros(self.design.arm.n_x), self.design.path_spec.exosystem.gamma0, 0.0).plan

    def step(self, x, gamma: float, gamma_dot: float, omega=None) -> StepResult:
        """Solve the NLP at this state; reports and falls back like :meth:`FastMPC.step`."""
        t_start = time.perf_counter()
        if omega is None:
            omega = self.design.path_spec.exosystem.omega(gamma)
        omega = np.asarray(omega, float)
        self._pred.set_state((np.asarray(x, float), float(gamma), float(gamma_dot), omega))
        shifted = self._plan.copy() if self._fresh else np.concatenate([self._plan[1:], [0.0]])
        self._fresh = False
        a0 = np.clip(shifted, -self.spec.amax, self.spec.amax)
        kw = {"x0": np.concatenate([a0, [0.0, 0.0]]), "p": gamma_dot, "lbx": self._lbx, "ubx": self._ubx,
              "lbg": self._lbg, "ubg": self._ubg}
        t0 = time.perf_counter()
        backend_status, iters, sol = "not run", 0, None
        try:
            sol = self._solver(**kw)
            stats = self._solver.stats()
            backend_status = str(stats.get("return_status", "unknown"))
            iters = int(stats.get("iter_count", 0))
        except RuntimeError as exc:  # CasADi raises on evaluation errors; report, never raise in the loop
            backend_status = f"RuntimeError: {exc}"
        solver_time = time.perf_counter() - t0
        zs = None if sol is None else np.array(sol["x"]).ravel()
        residual = None
        if sol is not None and np.all(np.isfinite(zs)):
            g = np.array(sol["g"]).ravel()
            residual = float(max(np.max(self._lbg - g), np.max(g - self._ubg), np.max(self._lbx - zs),
                                 np.max(zs - self._ubx), 0.0)) if np.all(np.isfinite(g)) else None
        status, accepted = ipopt_status(backend_status, residual,
                                        float(self.options.get("constr_viol_tol", IPOPT_CONSTR_VIOL_TOL)),
                                        MPC_IPOPT_STATUS)
        if zs is not None and not np.all(np.isfinite(zs)):
            status, backend_status = Status.SOLVER_ERROR, backend_status + " (non-finite x)"
        fallback = zs is None or not status.ok
        pred = float("nan")
        info = {"torque_slack": 0.0, "softened": False}
        if accepted is not None:
            info["accepted_after"] = accepted
        if fallback:
            plan = shifted
        else:
            plan = zs[:self.model.N]
            slack = max(0.0, float(zs[-2]), float(zs[-1]))
            pred = float(np.max(np.abs(self._pred.lin(np.array(plan)).u)))
            status, backend_status = judge_slack(self.spec, slack, status, backend_status, info)
        res = finish_step(self.spec, plan, gamma_dot, status, backend_status, fallback, t_start, solver_time, iters,
                          pred, info)
        self._plan = res.plan
        return res
