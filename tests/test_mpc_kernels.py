"""The compiled kernels of the fast MPC step against their numpy references.

The kernels (:mod:`flexopt.mpc.kernels`) must compute the same linearisation and QP data as the
vectorised numpy implementations, to rounding; a closed-loop run with each gives the same trajectory.
"""

import math
import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.mpc import FastMPC, MPCSpec, design_mpc, run_mpc
from flexopt.mpc.kernels import KERNEL_AVAILABLE
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path
from flexopt.status import Status

pytestmark = pytest.mark.skipif(not KERNEL_AVAILABLE, reason="numba not installed")

YF = math.pi / 8
#: kernel vs numpy, relative to the largest entry: the same arithmetic in another order (recurrences for the
#: Chebyshev polynomials instead of cos/arccos, the state recursion instead of the Toeplitz product); measured
#: <= 2.3e-11 on ``du_da``, where ``h_v G_v`` and the convolution nearly cancel, on the showcase's sizes (the
#: tests' design); other horizons and subdivisions reach 2.7e-10 (horizon 0.13 s, Ts 13 ms, M 4): not a bound
#: for every size
KERNEL_TOL = 1e-10


def _design():
    ps = PathSpec(decaying_step_path(YF, 20.0), SmoothTiming(2.0, 10.0), duration=0.3)
    return design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0), FlexibleArm())


@pytest.fixture(scope="module")
def design():
    return _design()


def _cases(d, n=8, seed=4):
    """Random states, path positions, speeds and plans that keep the speed inside [0, vmax]."""
    rng = np.random.default_rng(seed)
    m, exo = d.model, d.path_spec.exosystem
    out = []
    while len(out) < n:
        x = 1e-2 * rng.standard_normal(6)
        g, v = rng.uniform(0.0, 0.6), rng.uniform(0.0, d.spec.vmax)
        a = rng.uniform(-d.spec.amax, d.spec.amax, m.N)
        vv = v + m.Gv @ a
        if vv.min() >= 0.0 and vv.max() <= d.spec.vmax:
            out.append((x, g, v, exo.omega(g), a))
    return out


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


def test_linearisation_kernel_matches_numpy(design):
    m = design.model
    assert m.kernel == "numba"
    for x, g, v, om, a in _cases(design):
        k, r = m.linearise(x, g, v, om, a), m.linearise_numpy(x, g, v, om, a)
        for name in ("u", "du_da", "e", "de_da", "gamma", "gamma_dot", "xt0"):
            assert _rel(getattr(k, name), getattr(r, name)) <= KERNEL_TOL, name
        assert abs(k.u0 - r.u0) <= KERNEL_TOL * max(abs(r.u0), np.max(np.abs(r.u)))


def test_qp_data_kernel_matches_numpy(design):
    fast = FastMPC(design)
    for x, g, v, om, a in _cases(design, n=4, seed=7):
        P, q, A, lo, up, ok = (np.copy(z) if isinstance(z, np.ndarray) else z for z in fast._qp(x, g, v, om, a))
        P0, q0, A0, lo0, up0, ok0 = fast._qp_numpy(fast._lin, v, a)
        assert ok and ok0
        for got, ref in ((P, P0), (q, q0), (A, A0)):
            assert _rel(got, ref) <= 1e-13
        fin = np.isfinite(lo0) & np.isfinite(up0)
        np.testing.assert_array_equal(np.isfinite(lo), np.isfinite(lo0))
        np.testing.assert_array_equal(np.isfinite(up), np.isfinite(up0))
        assert _rel(lo[fin], lo0[fin]) <= 1e-13 and _rel(up[fin], up0[fin]) <= 1e-13


def test_non_finite_state_is_reported_by_the_kernel_path(design):
    """A NaN in the measured state: the kernel flags the QP data, the step reports it and falls back."""
    fast = FastMPC(design)
    fast.reset(np.full(design.model.N, 5.0))
    x = np.zeros(6)
    x[2] = np.nan
    res = fast.step(x, 0.1, 1.0)
    assert res.status is Status.SOLVER_ERROR and res.fallback and "non-finite" in res.backend_status
    assert np.isfinite(res.accel)


def test_closed_loop_identical_with_either_implementation(design):
    """The whole RTI loop with the kernels and with numpy: the same moves to rounding."""
    from flexopt.mpc import ReferenceMPC

    d_np = _design()
    d_np.model.kernel = "numpy"
    plan0 = ReferenceMPC(design).plan_at_rest()
    a = run_mpc(design, 0.12, "linear", initial_plan=plan0, y_final=YF)
    b = run_mpc(d_np, 0.12, "linear", initial_plan=plan0, y_final=YF)
    assert all(s.status is Status.OPTIMAL for s in a.steps) and all(s.status is Status.OPTIMAL for s in b.steps)
    np.testing.assert_allclose([s.accel for s in a.steps], [s.accel for s in b.steps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)


def test_plain_chebyshev_schedule_gives_the_same_prediction(design):
    """The model also takes the plain Chebyshev GainSchedule (d = 1): the same linearisation to its accuracy."""
    from flexopt.mpc.model import PredictionModel

    b, m = design.baseline, design.model
    assert m.rational.degree[1] > 0  # the design uses the rational form
    cheb = PredictionModel(design.arm.A, design.arm.B, b.K, b.plant.C, design.path_spec.exosystem, design.schedule,
                           design.spec, D=b.plant.D)
    assert cheb.rational.degree[1] == 0 and cheb.schedule_terms > 30
    for x, g, v, om, a in _cases(design, n=3, seed=11):
        k, c = m.linearise(x, g, v, om, a), cheb.linearise(x, g, v, om, a)
        # the Chebyshev fit's derivatives are ~1e-8 relative (Pi''' enters du_da)
        assert _rel(k.u, c.u) <= 1e-8 and _rel(k.du_da, c.du_da) <= 1e-6 and _rel(k.de_da, c.de_da) <= 1e-6


def _showcase_1s():
    """The showcase design over 1 s and its first plan at rest (the reference form's)."""
    from flexopt.mpc import ReferenceMPC

    ps = PathSpec(decaying_step_path(YF, 20.0), SmoothTiming(2.0, 10.0), duration=1.0)
    d = design_mpc(ps, MPCSpec(umax=0.2, vmax=2.2, amax=50.0), FlexibleArm())
    return d, ReferenceMPC(d).plan_at_rest()


@pytest.mark.parametrize("model", ["nonlinear", "linear"])
def test_fused_bookkeeping_gives_the_same_moves_to_the_bit(model):
    """The step's bookkeeping after each solve in one compiled call (``FastMPC.fused``) against the numpy
    lines it replaces, on the showcase closed loop (1 s): the same arithmetic on each move (a product and a
    clip), so the moves, plans and slacks are bit-identical; the predicted max torque is summed in another
    order: within 1e-12 relative (16 products of magnitude <= |u|)."""
    d, plan0 = _showcase_1s()
    runs = []
    for fused in (True, False):
        fast = FastMPC(d)
        assert fast.fused  # numba available: fused by default
        fast.fused = fused
        runs.append(run_mpc(d, 1.0, model, fast=fast, initial_plan=plan0, y_final=YF))
    new, old = runs
    assert [s.accel for s in new.steps] == [s.accel for s in old.steps]
    assert all(np.array_equal(a.plan, b.plan) for a, b in zip(new.steps, old.steps))
    assert [s.info["torque_slack"] for s in new.steps] == [s.info["torque_slack"] for s in old.steps]
    pn = np.array([s.predicted_max_torque for s in new.steps])
    po = np.array([s.predicted_max_torque for s in old.steps])
    np.testing.assert_allclose(pn, po, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(new.tau, old.tau)


def test_one_pass_linearisation_matches_the_first_kernel_and_numpy(design):
    """``linearise_fused_kernel`` (the step's one-call route) against the first kernel, kept as the oracle,
    and the numpy reference: the same arithmetic in another order (the finished columns after the
    recursion, ``omega_cheb @ omega_k`` inside, the numerator contracted with omega before the quotient rule,
    which is linear in it), so within :data:`KERNEL_TOL`, argued above (the near cancellation in ``du_da``
    is the same); ``gamma``, ``gamma_dot`` come from the same loop: equal to the bit."""
    m = design.model
    for x, g, v, om, a in _cases(design, n=10, seed=21):
        new = m.linearise_fused(x, g, v, om, a)
        for ref in (m.linearise(x, g, v, om, a), m.linearise_numpy(x, g, v, om, a)):
            for name in ("u", "du_da", "e", "de_da", "xt0"):
                assert _rel(getattr(new, name), getattr(ref, name)) <= KERNEL_TOL, name
            assert abs(new.u0 - ref.u0) <= KERNEL_TOL * max(abs(ref.u0), np.max(np.abs(ref.u)))
        old = m.linearise(x, g, v, om, a)
        np.testing.assert_array_equal(new.gamma_dot, old.gamma_dot)
        np.testing.assert_array_equal(new.gamma, old.gamma)
        # the causal structure the QP data kernel relies on: exact zeros past each row's own sample
        causal = np.arange(m.N)[None, :] <= (np.arange(m.nf) // m.M)[:, None]
        assert not np.any(new.du_da[~causal]) and not np.any(new.de_da[~causal])


def test_one_call_qp_data_equal_the_qp_data_kernel_on_the_same_linearisation(design):
    """The step's one call (linearisation and QP data, ``FastMPC.one_call``) against :func:`qp_data_kernel` run
    on the linearisation it produced: the QP data kernel skips only exact zeros of the causal Jacobians, so
    ``P, q, A, l, u`` are equal to the bit; and against the two-call route within the linearisation's tolerance."""
    from flexopt.mpc.kernels import qp_data_kernel

    one, two = FastMPC(design), FastMPC(design)
    assert one.one_call
    two.one_call = False
    for x, g, v, om, a in _cases(design, n=4, seed=23):
        got = [np.copy(z) for z in one._qp(x, g, v, om, a)[:5]]
        lin = one._lin
        P, q, A, lo, up = (np.copy(z) for z in (one._P, one._q, one._A, one._l, one._u))
        ok = qp_data_kernel(lin.u, lin.du_da, lin.e, lin.de_da, a, one._kpar, one._P_const, one._Gv_colsum,
                            P, q, A, lo, up)
        assert ok
        for z, ref in zip(got, (P, q, A, lo, up)):
            np.testing.assert_array_equal(z, ref)
        ref2 = [np.copy(z) for z in two._qp(x, g, v, om, a)[:5]]
        for z, ref in zip(got, ref2):
            fin = np.isfinite(ref)
            np.testing.assert_array_equal(np.isfinite(z), fin)
            # A is du_da scaled (KERNEL_TOL); the bounds u - du_da a_bar, q and P (Je' ec, Je' Je) are short sums
            # of products of entries each within KERNEL_TOL of the largest: a few KERNEL_TOL, and P's constant
            # part (the largest entries) has none
            assert _rel(z[fin], ref[fin]) <= 4 * KERNEL_TOL


@pytest.mark.parametrize("model", ["nonlinear", "linear"])
def test_one_call_closed_loop_matches_the_two_call_route(model):
    """The showcase closed loop (1 s) with the one-call step and with the first kernels (linearisation, then QP
    data, then the numpy bookkeeping): the same moves, plans and torques to the tolerance of the kernel-vs-numpy
    loop above (the linearisations differ by rounding, <= KERNEL_TOL, amplified by the active-set solve)."""
    d, plan0 = _showcase_1s()
    runs = []
    for new in (True, False):
        fast = FastMPC(d)
        fast.one_call = fast.fused = new
        runs.append(run_mpc(d, 1.0, model, fast=fast, initial_plan=plan0, y_final=YF))
    a, b = runs
    assert [s.status for s in a.steps] == [s.status for s in b.steps]
    np.testing.assert_allclose([s.accel for s in a.steps], [s.accel for s in b.steps], rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.array([s.plan for s in a.steps]), np.array([s.plan for s in b.steps]), rtol=0,
                               atol=1e-7)
    np.testing.assert_allclose([s.predicted_max_torque for s in a.steps], [s.predicted_max_torque for s in b.steps],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)
