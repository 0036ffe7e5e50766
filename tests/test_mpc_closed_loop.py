"""MPC on the path speed: limits held through the plant, forms agree, failures reported."""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, ReplayPlan, design_mpc, run_mpc, time_over
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, simulate_path_following
from flexopt.status import DAQP_EXITFLAGS, DAQP_STATUS, Status

YF = math.pi / 8
UMAX = 0.2
#: first-move agreement of the SQP-converged fast form and IPOPT (IPOPT tol 1e-10, L-BFGS Hessian)
FIRST_MOVE_TOL = 1e-4  # relative to amax
#: torque prediction of the error-coordinate model against the simulated linear plant (measured 0.06 %)
PREDICTION_TOL = 2e-3  # relative to umax


@pytest.fixture(scope="module")
def setup():
    arm = FlexibleArm()
    ps = PathSpec(decaying_step_path(YF, 20.0), SmoothTiming(2.0, 10.0), duration=0.45)
    d = design_mpc(ps, MPCSpec(umax=UMAX, vmax=2.2, amax=50.0), arm)
    ref = ReferenceMPC(d)
    plan0 = ref.plan_at_rest()
    return arm, ps, d, ref, plan0


@pytest.fixture(scope="module")
def nonlinear_run(setup):
    arm, ps, d, ref, plan0 = setup
    return run_mpc(d, 0.45, "nonlinear", initial_plan=plan0, y_final=YF)


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_torque_limit_held_and_baseline_breaks_it(setup, nonlinear_run, model):
    arm, ps, d, _, plan0 = setup
    run = nonlinear_run if model == "nonlinear" else run_mpc(d, 0.45, "linear", initial_plan=plan0, y_final=YF)
    assert np.median(np.diff(run.t)) <= 0.5e-3 + 1e-12  # checked at the inner-loop rate (2 kHz)
    assert run.max_torque <= UMAX
    base = simulate_path_following(ps, arm, model, controller=d.baseline)
    assert base.peak_torque >= 1.1 * UMAX
    assert time_over(base.t, base.tau, 1.1 * UMAX) >= 0.010
    # gamma_dot within [0, vmax] and clear of the singular speed
    assert run.gamma_dot.min() >= -1e-9 and run.gamma_dot.max() <= d.spec.vmax + 1e-9
    assert run.gamma_dot.max() <= 0.95 * d.first_singular_speed
    assert np.all(np.abs(run.accel) <= d.spec.amax + 1e-9)
    assert run.path_end_time is not None  # reaches the end of the path
    assert abs(run.error[-1]) <= 1e-3 * YF
    # no failed step, and the limit is actually used (the MPC is not trivially conservative)
    assert not any(s.fallback for s in run.steps)
    assert all(s.status == Status.OPTIMAL for s in run.steps), [s.backend_status for s in run.steps if not s.status.ok]
    assert run.max_torque >= 0.97 * UMAX


def test_prediction_matches_plant(setup):
    """The error-coordinate prediction of torque and output agrees with the simulated linear closed loop."""
    arm, ps, d, _, plan0 = setup
    m = d.model
    for plan in (plan0, np.concatenate([np.full(4, 40.0), np.full(4, 10.0), np.zeros(m.N - 8)])):
        run = run_mpc(d, m.N * m.Ts, "linear", fast=ReplayPlan(d, plan), y_final=YF)
        pred = m.predict(np.zeros(6), 0.0, 0.0, ps.exosystem.omega(0.0), plan)
        tau = np.interp(pred.t, run.t, run.tau)
        assert np.max(np.abs(tau - pred.u)) <= PREDICTION_TOL * UMAX
        np.testing.assert_allclose(np.interp(pred.t, run.t, run.gamma), pred.gamma, atol=1e-9)
        np.testing.assert_allclose(np.interp(pred.t, run.t, run.y), pred.y, atol=1e-6)


def test_linearisation_jacobians_match_finite_differences(setup):
    _, ps, d, _, _ = setup
    m = d.model
    rng = np.random.default_rng(3)
    x, g, v = 1e-3 * rng.standard_normal(6), 0.05, 0.8
    om = ps.exosystem.omega(g)
    a = rng.uniform(-5.0, 5.0, m.N)
    lin = m.linearise(x, g, v, om, a)
    h = 1e-4
    for i in (0, 5, m.N - 1):
        ap, am = a.copy(), a.copy()
        ap[i] += h
        am[i] -= h
        lp, lm = m.linearise(x, g, v, om, ap), m.linearise(x, g, v, om, am)
        np.testing.assert_allclose((lp.u - lm.u) / (2 * h), lin.du_da[:, i], atol=1e-8, rtol=1e-5)
        np.testing.assert_allclose((lp.e - lm.e) / (2 * h), lin.de_da[:, i], atol=1e-10, rtol=1e-5)


def test_prediction_callback_is_the_linearisation(setup):
    """The CasADi wrapper the IPOPT forms share (reference MPC: ``u; e``, offline optimum: ``u``) returns
    the linearisation's numbers as they are: value and CasADi's Jacobian of it equal to the bit."""
    import casadi as ca

    from flexopt.errors import InvalidInputError
    from flexopt.mpc.casadi_fns import prediction_callback

    _, ps, d, _, _ = setup
    m = d.model
    rng = np.random.default_rng(5)
    state = (1e-3 * rng.standard_normal(6), 0.05, 0.8, ps.exosystem.omega(0.05))
    a = rng.uniform(-5.0, 5.0, m.N)
    lin = m.linearise(*state, a)
    sym = ca.MX.sym("a", m.N)
    for outputs, value, jac in ((("u", "e"), np.concatenate([lin.u, lin.e]), np.vstack([lin.du_da, lin.de_da])),
                                (("u",), lin.u, lin.du_da), (("e", "u"), np.concatenate([lin.e, lin.u]),
                                                             np.vstack([lin.de_da, lin.du_da]))):
        cb = prediction_callback(m, outputs, name="test_prediction", state=None)
        cb.set_state(state)
        fn = ca.Function("f", [sym], [cb(sym), ca.jacobian(cb(sym), sym)])
        v, j = fn(a)
        np.testing.assert_array_equal(np.array(v).ravel(), value)
        np.testing.assert_array_equal(np.array(j), jac)
    cb.set_state((np.zeros(6), 0.0, 0.0, ps.exosystem.omega(0.0)))  # a new state clears the cached plan
    np.testing.assert_array_equal(cb.lin(a).u, m.linearise(np.zeros(6), 0.0, 0.0, ps.exosystem.omega(0.0), a).u)
    for bad in ((), ("u", "torque")):
        with pytest.raises(InvalidInputError) as info:
            prediction_callback(m, bad)
        assert info.value.field == "outputs"


@pytest.mark.parametrize("qp_solver", ["daqp", "osqp"])
def test_fast_and_reference_agree_on_first_move(setup, nonlinear_run, qp_solver):
    """SQP-converged fast form vs IPOPT on states of a closed-loop run; tolerance FIRST_MOVE_TOL * amax."""
    _, _, d, ref, _ = setup
    fast = FastMPC(d, sqp_iterations=30, qp_solver=qp_solver)
    run = nonlinear_run
    ks = (3, 8, 14, 25)  # the saturated arc (3, 8) and after it
    for k in ks:
        i = int(round(k * d.spec.sample_time / np.median(np.diff(run.t))))
        x, g, v = run.x[:, i], run.gamma[i], run.gamma_dot[i]
        ref.reset(run.steps[k].plan)
        r = ref.step(x, g, v)
        fast.reset(run.steps[k].plan)
        f = fast.step(x, g, v)
        assert r.status == Status.OPTIMAL and f.status == Status.OPTIMAL, (r.backend_status, f.backend_status)
        assert f.info["sqp_converged"]
        assert abs(f.accel - r.accel) <= FIRST_MOVE_TOL * d.spec.amax, (k, f.accel, r.accel)


#: RTI (one QP per step) against IPOPT converged, on the closed-loop states, where neither softens its bound
#: (measured 2.5e-3 nonlinear, 5.1e-4 linear, i.e. <= 5e-5 amax)
RTI_FIRST_MOVE_TOL = 2e-4  # relative to amax


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_rti_first_move_agrees_with_ipopt_in_closed_loop(setup, model):
    """Both forms on the same states at every step of a closed-loop run (the first-move figure of the summary).

    One QP per step does not converge the NLP where the measured state already sits past the tightened
    torque bound (the exact-penalty slack is active): there the move may differ by a few 1/s^2 (5.3 on
    the nonlinear run, one step), and the metrics say so; everywhere else they agree to RTI_FIRST_MOVE_TOL.
    """
    _, _, d, ref, plan0 = setup
    run = run_mpc(d, 0.45, model, reference=ref, initial_plan=plan0, y_final=YF)
    m = run.metrics()
    assert all(r.status.ok for r in run.reference_steps)
    assert m["first_move_max_diff_unsoftened"] <= RTI_FIRST_MOVE_TOL * d.spec.amax, m
    assert m["first_move_median_diff"] <= 1e-6 * d.spec.amax
    if m["first_move_max_diff"] > RTI_FIRST_MOVE_TOL * d.spec.amax:
        assert m["first_move_max_diff_softened"], m
        k = m["first_move_max_diff_step"]
        # from that state, a few SQP iterations recover the reference move: it is RTI, not a model mismatch
        i = int(round(k * d.spec.sample_time / np.median(np.diff(run.t))))
        fast = FastMPC(d, sqp_iterations=30)
        fast.reset(run.steps[k - 1].plan)
        fast._fresh = False  # linearise around the shifted previous plan, as in the loop
        f = fast.step(run.x[:, i], run.gamma[i], run.gamma_dot[i])
        assert f.info["sqp_converged"] and abs(f.accel - run.reference_steps[k].accel) <= FIRST_MOVE_TOL * d.spec.amax


def test_impossible_limit_is_reported_not_raised(setup):
    arm, ps, d, _, _ = setup
    fast = FastMPC(d)
    fast.reset(np.full(d.model.N, 10.0))
    # a state with a large joint speed: |K x| alone exceeds the limit for the whole horizon
    x = np.array([5.0, 0, 0, 0, 0, 0])
    res = fast.step(x, 0.1, 1.0)
    assert not res.status.ok
    assert res.status in (Status.INFEASIBLE, Status.ITERATION_LIMIT)
    assert res.fallback or res.info["torque_slack"] > d.spec.torque_margin * d.spec.umax
    assert np.isfinite(res.accel) and abs(res.accel) <= d.spec.amax
    assert 0.0 <= 1.0 + res.accel * d.spec.sample_time <= d.spec.vmax


def test_one_daqp_workspace_warm_started_and_blas_single_threaded(setup):
    """The DAQP model is set up once and reused; the shifted working set warm-starts it; BLAS is held to
    one thread during the loop and restored after."""
    from threadpoolctl import threadpool_info

    _, _, d, _, plan0 = setup
    fast = FastMPC(d)
    model = fast._backend._model
    threads = []
    step = fast.step

    def spy(*args, **kw):
        threads.append(max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))
        return step(*args, **kw)

    fast.step = spy
    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    run = run_mpc(d, 0.2, "linear", fast=fast, initial_plan=plan0, y_final=YF)
    assert threads and set(threads) == {1}
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before
    assert fast._backend._model is model and fast.n_setups == 1
    assert all(s.status == Status.OPTIMAL for s in run.steps)
    warm = [s.iterations for s in run.steps[1:]]
    # the same states solved cold (working set dropped before each QP) need more iterations
    cold = []
    for k in range(1, len(run.steps)):
        i = int(round(k * d.spec.sample_time / np.median(np.diff(run.t))))
        fast.reset(run.steps[k - 1].plan)
        fast._fresh = False  # linearise around the same shifted plan as in the loop, but cold
        cold.append(step(run.x[:, i], run.gamma[i], run.gamma_dot[i]).iterations)
    assert np.median(warm) <= 1 and sum(warm) < 0.6 * sum(cold), (warm, cold)


def test_daqp_status_table_covers_its_exit_flags():
    assert set(DAQP_STATUS) == set(DAQP_EXITFLAGS)
    assert all(isinstance(v, Status) for v in DAQP_STATUS.values())
    assert DAQP_STATUS[1] is Status.OPTIMAL and all(not v.ok for k, v in DAQP_STATUS.items() if k != 1)


def _daqp_large():
    rng = np.random.default_rng(0)
    M, A = rng.standard_normal((400, 60)), rng.standard_normal((300, 60))
    return M.T @ M + np.eye(60), 100.0 * rng.standard_normal(60), A, np.ones(300), -np.ones(300), \
        np.zeros(300, dtype=np.int32)


def _daqp_case(flag):
    """A small QP (H, f, A, bupper, blower, sense, settings) on which DAQP returns ``flag``."""
    H, f = np.diag([1.0, 2.0]), np.array([-3.0, 1.0])
    A = np.array([[1.0, 1.0], [1.0, -1.0]])
    bu, bl = np.array([1.0, 1.0, 1.5, 1.5]), np.array([-1.0, -1.0, -1.5, -1.5])
    z = np.zeros(4, dtype=np.int32)
    rng = np.random.default_rng(0)
    big = rng.standard_normal((80, 20))
    Hb, fb, Ab = big.T @ big + np.eye(20), 100.0 * rng.standard_normal(20), rng.standard_normal((60, 20))
    ones = np.ones(60)
    return {
        1: (H, f, A, bu, bl, z, {}),
        2: (np.eye(1), np.zeros(1), np.array([[1.0], [1.0]]), np.array([np.inf, 0.0]), np.array([1.0, -np.inf]),
            np.array([8, 8], dtype=np.int32), {}),  # soft rows relaxed: the hard ones conflict
        -1: (np.eye(1), np.zeros(1), np.array([[1.0], [1.0]]), np.array([np.inf, 0.0]), np.array([1.0, -np.inf]),
             np.zeros(2, dtype=np.int32), {}),  # x >= 1 and x <= 0
        -2: (Hb, fb, Ab, ones, -ones, np.zeros(60, dtype=np.int32), {"progress_tol": 1e10, "cycle_tol": 1}),
        -3: (None, np.array([1.0]), np.array([[1.0]]), np.array([1.0]), np.array([-np.inf]),
             np.zeros(1, dtype=np.int32), {}),  # an LP, unbounded below
        -4: (Hb, fb, Ab, ones, -ones, np.zeros(60, dtype=np.int32), {"iter_limit": 2}),
        -5: (-np.eye(2), np.zeros(2), A, bu, bl, z, {"eps_prox": 0.0}),
        -6: (H, f, np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.ones(3), -np.ones(3),
             np.full(3, 5, dtype=np.int32), {}),  # three equalities in two variables
        -7: _daqp_large() + ({"time_limit": 1e-9},),  # checked after some iterations: needs a larger QP
    }[flag]


@pytest.mark.parametrize("flag", sorted(DAQP_STATUS), ids=[DAQP_EXITFLAGS[k] for k in sorted(DAQP_STATUS)])
def test_each_daqp_exit_flag_is_real_and_mapped(flag):
    """Each entry of DAQP_STATUS: a QP on which DAQP really returns that flag, and its project status."""
    import daqp

    H, f, A, bu, bl, sense, settings = _daqp_case(flag)
    got = daqp.solve(H, f, A, bu, bl, sense, **settings)[2]
    assert got == flag
    expected = {1: Status.OPTIMAL, 2: Status.INFEASIBLE, -1: Status.INFEASIBLE, -2: Status.SOLVER_ERROR,
                -3: Status.SOLVER_ERROR, -4: Status.ITERATION_LIMIT, -5: Status.SOLVER_ERROR,
                -6: Status.SOLVER_ERROR, -7: Status.ITERATION_LIMIT}[flag]
    assert DAQP_STATUS[flag] is expected


def test_daqp_failure_reported_by_the_step(setup):
    """A real DAQP iteration limit inside a step: reported (status, DAQP's words), shifted plan applied."""
    _, _, d, _, plan0 = setup
    from dataclasses import replace

    fast = FastMPC(replace(d, spec=replace(d.spec, daqp={"iter_limit": 2})))
    fast.reset(plan0)
    res = fast.step(np.zeros(6), 0.0, 0.0)
    assert res.status is Status.ITERATION_LIMIT and res.fallback, res.backend_status
    assert "iteration limit" in res.backend_status and "-4" in res.backend_status
    np.testing.assert_array_equal(res.plan[1:], plan0[1:])
    # an exit flag DAQP may add later maps to solver_error, never to a silent success
    assert DAQP_STATUS.get(-99, Status.SOLVER_ERROR) is Status.SOLVER_ERROR
