"""run_mpc's compiled route (the loop between MPC samples compiled once per run, CVODES) against the
scipy route (DOP853 on the Python law) as the oracle, on the showcase MPC.

Bounds. Both routes integrate each sample interval for rtol 1e-9, atol 1e-12 (CVODES at a hundredth of
them, :mod:`flexopt.cvodes`, so that its global error is within the multiple of them that DOP853's is).
With the same held moves (the oracle's, replayed by :class:`ReplayPlan`) they solve the same ODE, and
over the stable inner loop each route's global error stays within a small multiple of the tolerance
(100, as in tests/test_simcore.py; the two errors add): ``2 * 100 * (rtol * max|s_i| + atol)`` per state
``s_i``. The torque ``K x + L(gamma_dot) omega(gamma)`` inherits ``sum_i |K_i| b(x_i) + max|L' omega|
b(gamma_dot) + max|L S omega| b(gamma)`` from the state bounds ``b``.

In closed loop the MPC's moves feed the discrepancy back: each move is the solution of a strictly
convex QP (with the torque slack), a piecewise-affine, Lipschitz function of the measured state; on
this design a relative change ``d`` of the state moves it by about ``d * amax`` (relative Lipschitz
constant of order 1: the MPC's speed loop gain), and the stable loop forgets an interval's
discrepancy within ~10 samples (its speed loop's time constant, 0.1 s). So the two closed loops
differ by at most ``10 * 100 * rtol = 1e-6`` relative: :data:`LOOP_TOL` for ``gamma``, ``gamma_dot``,
``y`` (relative to their largest value), the moves (to ``amax``) and the torque (to ``sum_i |K_i|
max|x_i|``, the scale of its state bound).

That Lipschitz constant is measured, not bounded (the QP's Hessian has the small accel weight, 1e-3
against 100 on the error, and the showcase's speed target is the bound ``vmax``, where the constraint
can be weakly active). The measurement, on the 10-state arm at the showcase's target, where the moves
are the most sensitive: the scipy route at rtol 1e-9 against 1e-11 (states apart by its global error,
up to ~20 rtol relative) moves the moves by 6e-7 1/s^2 at most (step 18), 1.2e-8 ``amax``, and
``gamma_dot`` by 5e-9: a relative Lipschitz constant of order 1 there too. The scipy and compiled
closed loops differ by under 1 % of :data:`LOOP_TOL` there and on the IST arm.

The bounds see a wrong loop: ``omega`` restarted from ``omega(gamma0)`` instead of ``omega(gamma)`` at
each sample fails every comparison by orders of magnitude; the schedule evaluated unclamped outside
``[0, vmax]`` fails test_gain_expression_is_the_clamped_schedule (the runs themselves keep
``gamma_dot`` within ``[0, vmax]`` to ~1e-9, where the clamp changes nothing measurable). ``omega``
carried from one interval to the next instead of reset passes, as it should: ``omega' = gamma_dot S
omega`` is the derivative of ``omega(gamma(t))``, so the integrated ``omega`` stays within the
integration error of ``omega(gamma)``; the reset keeps that error to one interval's.
"""

import dataclasses
import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.arm.params import IST_ARM
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.mpc import FastMPC, MPCSpec, ReferenceMPC, ReplayPlan, design_mpc, run_mpc
from flexopt.mpc.closedloop import ATOL, RTOL, SIMULATORS, MPCLaw, law_torques
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path
from flexopt.pathfollow.compiled import gain_expression
from flexopt.pathfollow.simulation import path_end_gamma
from flexopt.studies.montecarlo import draw_samples, showcase_mpc_design
from flexopt.studies import montecarlo as mc

GLOBAL_OVER_LOCAL = 100.0
#: the two closed loops' relative difference (module docstring)
LOOP_TOL = 10 * GLOBAL_OVER_LOCAL * RTOL
DURATION = 0.5  # past the torque-limited transient (the limit is met from ~0.05 s to ~0.25 s)
LARGER_DURATION = 0.2  # the 10-state arm's runs: the torque-limited transient and the climb to gamma_dot ~2.1


def bound(scale):
    return 2 * GLOBAL_OVER_LOCAL * (RTOL * scale + ATOL)


@pytest.fixture(scope="module")
def showcase():
    d = showcase_mpc_design(DURATION)
    return d, ReferenceMPC(d).plan_at_rest()


@pytest.fixture(scope="module")
def drawn_arm():
    # the study's first drawn arm (seed 0): EI, rho A, hub inertia off by +3 %, -5 %, -9 %
    return FlexibleArm(IST_ARM.scaled(**dict(zip(mc.PARAMETERS, draw_samples(1, 0)[1]))))


def _runs(showcase, model, arm, robust):
    d, plan = showcase
    return {sim: run_mpc(d, DURATION, model, arm=arm, fast=FastMPC(d, robust=robust), initial_plan=plan,
                         simulator=sim) for sim in SIMULATORS}


def _torque_scale(design, run):
    return float(np.abs(design.K[0]) @ np.max(np.abs(run.x), axis=1))


def _assert_loops_agree(d, a, b):
    """Two closed loops within LOOP_TOL (module docstring): gamma, gamma_dot, y, the torque, the moves."""
    for k in ("gamma", "gamma_dot", "y"):
        ref = getattr(a, k)
        assert np.max(np.abs(getattr(b, k) - ref)) <= LOOP_TOL * np.max(np.abs(ref)), k
    assert np.max(np.abs(b.tau - a.tau)) <= LOOP_TOL * _torque_scale(d, a)
    moves = np.array([[s.accel for s in r.steps] for r in (a, b)])
    assert np.max(np.abs(moves[1] - moves[0])) <= LOOP_TOL * d.spec.amax


def _assert_torque_is_the_law(d, b):
    # the torque column is the law's on the compiled route's states, as the scipy route evaluates it (one sample
    # at a time: the vectorised schedule sums the same series by the Chebyshev matrix, equal to rounding,
    # ~degree^2 eps = 4e-13 relative, the bound of the gain test)
    law = [MPCLaw(d, np.zeros(2), 0.0).torque(t, b.x[:, i], [b.gamma[i], b.gamma_dot[i]]) for i, t in enumerate(b.t)]
    assert np.max(np.abs(b.tau - np.array(law))) <= 1e-12 * _torque_scale(d, b)


def test_gain_expression_is_the_clamped_schedule(showcase):
    """The compiled L(v) is design.gain's function, clamped to [0, vmax] outside it: the recurrence and
    the scalar route's cos(k t) differ by rounding, <= degree^2 eps sum|c_k| (the recurrence's growth)."""
    import casadi as ca

    d, _ = showcase
    v = ca.SX.sym("v")
    f = ca.Function("L", [v], [gain_expression(d.gain, v)])
    c = np.asarray(d.gain.coeffs)
    tol = c.shape[0] ** 2 * np.finfo(float).eps * np.abs(c).sum(axis=0).max()
    lo, hi = d.gain.interval
    for s in np.concatenate([np.linspace(lo - 0.5, hi + 0.5, 121), [lo, hi, lo - 1e-3, hi + 1e-3]]):
        assert np.max(np.abs(np.asarray(f(s), float).ravel() - d.gain(float(s)).ravel())) <= tol, s


@pytest.fixture(scope="module")
def larger():
    # a design on a two-element arm (10 states) at the showcase's target (the speed bound vmax)
    d = showcase_mpc_design(LARGER_DURATION, FlexibleArm(elements=2))
    return d, ReferenceMPC(d).plan_at_rest()


def _check_replay(d, plan, duration, model, arm=None):
    """The same held moves on both routes (the scipy route's own closed-loop moves): only the integration
    differs, each state within the routes' summed global errors (module docstring)."""
    oracle = run_mpc(d, duration, model, arm=arm, fast=FastMPC(d), initial_plan=plan, simulator="scipy")
    moves = np.array([s.accel for s in oracle.steps])
    a, b = (run_mpc(d, duration, model, arm=arm, fast=ReplayPlan(d, moves), simulator=sim)
            for sim in ("scipy", "compiled"))
    assert b.backend == "casadi.cvodes" and a.backend.startswith("scipy")
    assert np.array_equal(a.t, b.t) and np.array_equal(a.accel, b.accel)
    bx = bound(np.max(np.abs(a.x), axis=1))
    assert np.all(np.abs(b.x - a.x) <= bx[:, None]), np.max(np.abs(b.x - a.x), axis=1) / bx
    bg, bv = bound(np.max(np.abs(a.gamma))), bound(np.max(np.abs(a.gamma_dot)))
    assert np.max(np.abs(b.gamma - a.gamma)) <= bg
    assert np.max(np.abs(b.gamma_dot - a.gamma_dot)) <= bv
    assert np.max(np.abs(b.y - a.y)) <= bound(np.max(np.abs(a.y)))
    exo = d.path_spec.exosystem
    w = exo.omega_many(a.gamma)
    dL = np.max(np.abs(np.einsum("tq,qt->t", d.gain.derivative(a.gamma_dot)[:, 0, :], w)))
    LS = np.max(np.abs(np.einsum("tq,qt->t", d.gain(a.gamma_dot)[:, 0, :], exo.S @ w)))
    assert np.max(np.abs(b.tau - a.tau)) <= np.abs(d.K[0]) @ bx + dL * bv + LS * bg


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_replayed_moves_agree_to_the_integrators_tolerance(showcase, drawn_arm, model):
    """The drawn IST arm (6 states)."""
    d, plan = showcase
    _check_replay(d, plan, DURATION, model, drawn_arm)


def test_replayed_moves_agree_on_the_larger_arm(larger):
    """The 10-state arm, whose least damped closed-loop mode (-7.1 +- 1307j, decay time 0.14 s) keeps
    the integration errors of ~2000 CVODES steps (the reason for CVODES' method and tolerances,
    :mod:`flexopt.cvodes`; the BDF at rtol 1e-9 was 10 times over the bound on ``eta2_dot``)."""
    d, plan = larger
    _check_replay(d, plan, LARGER_DURATION, "nonlinear")


@pytest.mark.parametrize("model,arm,robust", [("linear", "nominal", "none"), ("nonlinear", "nominal", "none"),
                                              ("nonlinear", "drawn", "disturbance"),
                                              ("linear", "drawn", "disturbance")])
def test_closed_loop_agrees_with_the_scipy_oracle(showcase, drawn_arm, model, arm, robust):
    d, _ = showcase
    runs = _runs(showcase, model, drawn_arm if arm == "drawn" else None, robust)
    a, b = runs["scipy"], runs["compiled"]
    assert b.backend == "casadi.cvodes" and b.integration_time_s > 0  # no interval fell back to scipy
    assert np.array_equal(a.t, b.t) and len(a.steps) == len(b.steps) == round(DURATION / d.spec.sample_time)
    _assert_loops_agree(d, a, b)
    assert [s.status for s in a.steps] == [s.status for s in b.steps]
    _assert_torque_is_the_law(d, b)
    assert b.metrics()["torque_limit_held"] == a.metrics()["torque_limit_held"]


def test_larger_arm_on_both_routes(larger):
    """A design on a two-element arm (10 states) at the showcase's target: the compiled loop is built for
    the arm's size, and the closed loops agree as on the IST arm (module docstring)."""
    d, plan = larger
    a, b = (run_mpc(d, LARGER_DURATION, "nonlinear", fast=FastMPC(d), initial_plan=plan, simulator=sim)
            for sim in ("scipy", "compiled"))
    assert b.backend == "casadi.cvodes"
    assert b.x.shape == a.x.shape == (10, a.t.size)
    _assert_loops_agree(d, a, b)


def test_law_torques_is_the_scalar_law(showcase):
    d, _ = showcase
    rng = np.random.default_rng(1)
    x = rng.normal(scale=0.1, size=(d.arm.n_x, 50))
    z = np.vstack([rng.uniform(0.0, 1.0, 50), rng.uniform(-0.5, d.spec.vmax + 0.5, 50)])  # out of [0, vmax] too
    law = MPCLaw(d, np.zeros(2), 0.0)
    ref = np.array([law.torque(0.0, x[:, i], z[:, i]) for i in range(50)])
    assert np.max(np.abs(law_torques(d, x, z) - ref)) <= 1e-13 * np.max(np.abs(ref))


def test_diverging_loop_raises_with_the_time_on_both_routes():
    """test_mpc_problem's user arm (0.8 m link, 0.05 kg payload) at v_d = 0.5 on the nonlinear model:
    the deflection reaches the edge of the model's domain at ~0.12 s. The compiled route sees it on
    the output grid and reruns that interval on the scipy route, which locates the event."""
    arm = FlexibleArm(dataclasses.replace(IST_ARM, link_length=0.8, tip_mass=0.05))
    ps = PathSpec(decaying_step_path(math.pi / 8, 20.0), SmoothTiming(0.5, 10.0), lqr="eq30", duration=0.3)
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=0.6, amax=50.0, horizon=0.32), arm)
    plan = ReferenceMPC(d).plan_at_rest()
    err = {}
    for sim in SIMULATORS:
        with pytest.raises(SimulationDivergedError) as exc:
            run_mpc(d, 0.3, "nonlinear", fast=FastMPC(d), initial_plan=plan, simulator=sim)
        err[sim] = exc.value
    a, b = err["scipy"], err["compiled"]
    assert a.backend_status == b.backend_status == "left_domain" and 0.0 < a.t < 0.3
    # both errors are the scipy route's (run_mpc reruns the compiled route's failing interval there): its
    # event location (a root of the margin on DOP853's dense output, to a few eps), in the same interval,
    # from start states that differ by the two closed loops' difference (<= LOOP_TOL relative). That
    # moves the event by LOOP_TOL times the margin's time scale |m / m'| (the deflection grows on the
    # time scale of the run, <= 0.3 s): 3e-7 s; the compiled route's own grid-time (an output sample,
    # 5e-4 s) fails it
    assert abs(b.t - a.t) <= 1e-6
    assert a.backend == b.backend == "scipy.solve_ivp[DOP853]"
    assert len(b.state) == len(a.state) == d.arm.n_x + 2  # the plant's state, then gamma, gamma_dot


def test_interval_rerun_on_scipy_without_divergence(showcase, monkeypatch):
    """Two intervals on which the compiled route raises Diverged (patched) are rerun on the scipy route,
    which does not diverge there: the loop goes on and matches a pure compiled run within LOOP_TOL (the
    rerun intervals are integrated to the same tolerance by DOP853), the backend names both routes, and
    the torque column is still the law's on the states (the scipy intervals' included)."""
    from flexopt.cvodes import Diverged
    from flexopt.mpc import closedloop as cl

    d, plan = showcase
    duration = 0.2
    pure = run_mpc(d, duration, "nonlinear", fast=FastMPC(d), initial_plan=plan)
    original, calls = cl._CompiledInterval.__call__, []

    def failing(self, t0, x, *args):
        calls.append(t0)
        if len(calls) in (6, 15):  # within the torque-limited transient
            raise Diverged("patched", t0, x, "cvodes_failed")
        return original(self, t0, x, *args)

    monkeypatch.setattr(cl._CompiledInterval, "__call__", failing)
    b = run_mpc(d, duration, "nonlinear", fast=FastMPC(d), initial_plan=plan)
    assert len(calls) == len(b.steps) == round(duration / d.spec.sample_time)
    assert b.backend == "casadi.cvodes+scipy.solve_ivp[DOP853]"
    assert np.array_equal(b.t, pure.t)
    _assert_loops_agree(d, pure, b)
    _assert_torque_is_the_law(d, b)


def test_path_end_is_cached_by_the_exosystems_content(monkeypatch):
    """A pickled copy of the exosystem (a Monte Carlo worker's) and a freshly built one hit the cache: its key
    is the exosystem's content, not its closed form (a function, equal only to itself)."""
    import pickle

    from flexopt.mpc import closedloop as cl

    calls = []

    def counting(*args):
        calls.append(args)
        return path_end_gamma(*args)

    monkeypatch.setattr(cl, "_GAMMA_END", {})
    monkeypatch.setattr(cl, "path_end_gamma", counting)
    exo = decaying_step_path(math.pi / 8, 20.0)
    first = cl._gamma_end(exo, math.pi / 8, 1e-3)
    for other in (pickle.loads(pickle.dumps(exo)), decaying_step_path(math.pi / 8, 20.0)):
        assert other.closed_form is not exo.closed_form
        assert cl._gamma_end(other, math.pi / 8, 1e-3) == first
    assert len(calls) == 1
    cl._gamma_end(exo, math.pi / 8, 2e-3)  # another tolerance misses
    assert len(calls) == 2
    for k in range(40):  # eviction keeps the cache bounded
        cl._gamma_end(exo, math.pi / 8, 1e-3 * (1.0 + k / 100))
    assert len(cl._GAMMA_END) <= 32


def test_bad_simulator_and_arm_are_refused(showcase):
    d, _ = showcase
    with pytest.raises(InvalidInputError) as exc:
        run_mpc(d, 0.05, simulator="cvodes")
    assert exc.value.field == "simulator" and "cvodes" in str(exc.value)
    with pytest.raises(InvalidInputError) as exc:
        run_mpc(d, 0.05, arm=FlexibleArm(elements=2), simulator="compiled")
    assert exc.value.field == "arm"
