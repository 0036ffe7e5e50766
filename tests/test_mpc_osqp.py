"""OSQP as the fast MPC's QP solver on the showcase closed loop: no fallback, the limit held, DAQP's moves.

The showcase (problems/mpc_path_following.toml: section 5.2 path, v_d = 2, umax = 0.2 N m, 1 s) is run
with ``qp_solver = "osqp"``; every QP OSQP is given is also solved by DAQP (its own warm-started
workspace), whose active-set solution is exact up to rounding. The first moves are compared at every
step where the torque bound is not softened, with a tolerance per step:

* OSQP polished (``status_polish == 1``): its point solves the KKT system of the active set it read off
  the ADMM iterate. If that set is DAQP's, both solve the same linear system and differ by rounding,
  bounded through the condition number of the equilibrated KKT matrix of DAQP's active set (computed
  here, see :func:`_tolerance`);
* not polished: OSQP stopped on its residuals, ``||P x + q + A'y||_inf <= eps_abs + eps_rel * max(||P x||,
  ||A'y||, ||q||)`` (and the primal one). For a QP with ``P >= lambda_min I`` the error in ``x`` is then
  at most ``sqrt(n)`` times that dual residual over ``lambda_min`` (to first order in the primal
  residual, whose rows' multipliers the same ADMM step makes consistent).
"""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, design_mpc, run_mpc
from flexopt.mpc.qp import OSQP_DEFAULTS, DAQPBackend
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path
from flexopt.status import Status

YF = math.pi / 8
UMAX = 0.2
DURATION = 1.0  # the showcase's
#: rounding of a backward-stable solve of the active-set KKT system by either solver, relative to cond(K)
#: (a few hundred unit roundoffs: the system is ~30 x 30, solved by LDL' with refinement)
ROUNDOFF = 1e3 * np.finfo(float).eps


@pytest.fixture(scope="module")
def design():
    ps = PathSpec(decaying_step_path(YF, 20.0), SmoothTiming(2.0, 10.0), duration=DURATION)
    d = design_mpc(ps, MPCSpec(umax=UMAX, vmax=2.2, amax=50.0, qp_solver="osqp"), FlexibleArm())
    return d, ReferenceMPC(d).plan_at_rest()


def _equilibrate(K, sweeps=20):
    """Symmetric Ruiz equilibration ``D K D`` (rows and columns of unit max-norm): ``(D K D, d)``."""
    d = np.ones(K.shape[0])
    for _ in range(sweeps):
        r = 1.0 / np.sqrt(np.abs(K).max(axis=1))
        K = K * r[:, None] * r[None, :]
        d *= r
    return K, d


def _polished_on_daqps_set(polished, y, active):
    """OSQP polished on DAQP's active set (its nonzero multipliers): the branch of the rounding bound."""
    return bool(polished and np.array_equal(np.flatnonzero(y), active))


def _tolerance(P, q, A, x, y, polished, active, lam):
    # the polished bound needs OSQP's polished active set (its nonzero multipliers) to be DAQP's: with a
    # weakly active row more (a degenerate KKT system, met on the compiled closed loop's states at step 2)
    # the residual bound below holds instead (the polish is kept only when it meets the residuals)
    if _polished_on_daqps_set(polished, y, active):
        # rounding of the active-set KKT solve, componentwise: in the equilibrated variables the error is
        # <= ROUNDOFF cond(D K D) |v / d|_inf (v = [x; multipliers]), and x_0 = d_0 (v / d)_0 (the raw
        # cond(K) ~ 1e10 only measures the spread of the scales: slack curvature 1.6e5, accelerations 0.4)
        act = A[active]
        K = np.block([[P, act.T], [act, np.zeros((act.shape[0], act.shape[0]))]])
        Ks, dvec = _equilibrate(K)
        v = np.concatenate([x, lam[active]])
        return ROUNDOFF * np.linalg.cond(Ks) * dvec[0] * float(np.max(np.abs(v / dvec)))
    scale = max(float(np.max(np.abs(P @ x))), float(np.max(np.abs(A.T @ y))), float(np.max(np.abs(q))))
    dual = OSQP_DEFAULTS["eps_abs"] + OSQP_DEFAULTS["eps_rel"] * scale
    return math.sqrt(P.shape[0]) * dual / float(np.linalg.eigvalsh(P)[0])


@pytest.mark.parametrize("model", ["nonlinear", "linear"])
def test_osqp_showcase_closed_loop_holds_the_limit_and_matches_daqp(design, model):
    d, plan0 = design
    fast = FastMPC(d)
    assert fast.backend == "osqp"
    backend = fast._backend
    solve = backend.solve
    shadow, log = [], []

    def both(P, q, A, l, u, x0, shifted):
        if not shadow:
            shadow.append(DAQPBackend(P, q, A, l, u, {}, backend._next))
        out = solve(P, q, A, l, u, x0, shifted)
        xd, sd, _, _ = shadow[0].solve(P, q, A, l, u, None, shifted)
        assert sd is Status.OPTIMAL
        lam = shadow[0]._warm.copy()  # DAQP's multipliers (its next warm start)
        y = None if out[0] is None else backend._warm.copy()
        log.append((P.copy(), q.copy(), A.copy(), out[0], y, backend.last_polish == 1, np.flatnonzero(lam), lam, xd))
        return out

    pat_P, pat_A = fast._pattern()

    def both_checked(P, q, A, l, u, x0, shifted):
        # what OSQP does not store is structurally zero
        assert not np.any(P[~pat_P]) and not np.any(A[~pat_A])
        return both(P, q, A, l, u, x0, shifted)

    backend.solve = both_checked
    run = run_mpc(d, DURATION, model, fast=fast, initial_plan=plan0, y_final=YF)
    assert not any(s.fallback for s in run.steps), [s.backend_status for s in run.steps if s.fallback]
    assert all(s.status.ok for s in run.steps), [s.backend_status for s in run.steps if not s.status.ok]
    assert run.max_torque <= UMAX
    assert run.path_end_time is not None
    assert len(log) == len(run.steps)
    n_tight = 0
    for k, (step, (P, q, A, x, y, polished, active, lam, xd)) in enumerate(zip(run.steps, log)):
        if step.info["softened"]:
            continue
        tol = _tolerance(P, q, A, x, y, polished, active, lam)
        n_tight += _polished_on_daqps_set(polished, y, active)
        # the first move, in amax (the QP's scaled variable)
        assert abs(x[0] - xd[0]) <= tol, (k, x[0], xd[0], tol, polished)
    # the rounding bound (polished on DAQP's active set), not the looser residual one, is the one mostly checked
    assert n_tight >= len(run.steps) // 2, (n_tight, len(run.steps))


def test_cold_dual_start_at_the_slack_bound_multipliers(design):
    """Settled at the end of the path only the slack bounds are active; their multiplier is the exact penalty.

    Started from the bounds' multipliers (the cost gradient where the primal start sits on a bound) OSQP
    only confirms it; from a zero dual ADMM moves it by a factor rho / (P_ss + rho) per iteration."""
    from dataclasses import replace

    d, _ = design
    fast = FastMPC(replace(d, spec=replace(d.spec, osqp={"max_iter": 2000})))
    g_end = 10.0  # far past the end of the path (y_d settled), moving at v_d, the arm at rest at yf
    exo = d.path_spec.exosystem
    x_rest = np.array([0.0, 0.0, 0.0, YF, 0.0, 0.0])
    P, q, A, l, u, ok = fast._qp(x_rest, g_end, d.speed, exo.omega(g_end), np.zeros(d.model.N))
    assert ok
    x0 = np.zeros(P.shape[0])
    backend = fast._backend
    backend.drop_warm_start()
    x, status, _, cold_bounds = backend.solve(P, q, A, l, u, x0, False)
    assert status is Status.OPTIMAL
    backend._warm = np.zeros(A.shape[0])  # a zero dual start instead
    _, _, _, cold_zero = backend.solve(P, q, A, l, u, x0, False)
    assert cold_bounds <= 25 and cold_zero >= 10 * cold_bounds, (cold_bounds, cold_zero)


def test_iteration_limit_keeps_the_admm_iterate(design):
    """A step stopped by OSQP's iteration limit falls back and reports it, and keeps the last dual iterate as
    the next start (dropping it made every following step cold: a run of fallbacks)."""
    from dataclasses import replace

    d, plan0 = design
    fast = FastMPC(replace(d, spec=replace(d.spec, osqp={"max_iter": 20})))
    fast.reset(plan0)
    res = fast.step(np.zeros(6), 0.0, 0.0)
    assert res.status is Status.ITERATION_LIMIT and res.fallback, res.backend_status
    assert fast._backend._warm is not None and np.all(np.isfinite(fast._backend._warm))
    daqp = FastMPC(replace(d, spec=replace(d.spec, qp_solver="daqp", daqp={"iter_limit": 2})))
    daqp.reset(plan0)
    assert daqp.step(np.zeros(6), 0.0, 0.0).fallback and daqp._backend._warm is None  # DAQP starts cold again
