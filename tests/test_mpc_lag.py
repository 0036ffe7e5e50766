"""The fast MPC's prediction through the amplifier lag and the inner law's hold (``MPCSpec.actuator_lag_hz``).

The evaluation plant of :mod:`tests.test_mpc_robust_eval` (the +-10 % draws of the Monte Carlo study,
4 appended modes, 1 % damping, a 200 Hz amplifier, a 1 kHz sampled inner law, no sensor noise), with
the filter that knows the lag (``observer = "kalman_lag"``), whose lag state the MPC reads.
"""

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from scipy.linalg import expm

from flexopt import FlexibleArm
from flexopt.arm import IST_ARM
from flexopt.errors import InvalidInputError
from flexopt.evaluate import LabSetup, evaluate, run_design
from flexopt.mpc import FastMPC, MPCSampled, ReferenceMPC
from flexopt.mpc.problem import read_mpc_problem
from flexopt.status import Status
from flexopt.studies.montecarlo import MPC_SHOWCASE, PARAMETERS, draw_samples, showcase_mpc_design, showcase_mpc_spec

UMAX = MPC_SHOWCASE["umax"]
LAG = {"actuator_lag_hz": 200.0, "inner_rate_hz": 1000.0}
#: the limit on the 1 kHz command samples: 0.1 % above umax, as in tests/test_mpc_robust_eval.py
LIMIT_TOL = 1.001
LAB = LabSetup(damping_ratio=0.01, encoder_counts=None, tip_noise_m=0.0, observer="kalman_lag")
#: the draws of draw_samples(64, 0) on which the robust MPC breaks umax most with "kalman_lag" and the
#: lag-free prediction (measured 1.0566 and 1.0486 umax; with the option 0.9960 and 0.9917)
WORST = (31, 4)
DURATION = 0.4


def _plant(index):
    factors = draw_samples(64, 0)[index]
    arm = FlexibleArm(IST_ARM.scaled(**{p: float(f) for p, f in zip(PARAMETERS, factors)}))
    return LAB.plant(arm, torque_limit=UMAX)


def _run(design, plan0, index):
    ctl = MPCSampled(design, FastMPC(design), plan0, y_final=MPC_SHOWCASE["yf"])
    ev = run_design(ctl, _plant(index), DURATION, planning_arm=FlexibleArm(), window_s=0.1)
    return ev, ctl


@pytest.fixture(scope="module")
def designs():
    off = showcase_mpc_design(DURATION, robust="disturbance")
    on = showcase_mpc_design(DURATION, robust="disturbance", **LAG)
    return off, ReferenceMPC(off).plan_at_rest(), on, ReferenceMPC(on).plan_at_rest()


def test_default_off_is_the_lag_free_mpc(designs):
    """Without the option nothing changes: no correction, the one-call kernel route, the runner hands no
    lag state to the law, and a lag state passed to the step is ignored bit for bit. (The whole loop against
    the code before the option, both routes and observers, was compared once, bit for bit, by hand; this
    test checks the step, not that history.)"""
    off = designs[0]
    assert off.spec.actuator_lag_hz is None and off.spec.inner_rate_hz is None and off.model.lag is None
    a, b = FastMPC(off), FastMPC(off)
    assert not a.lag_aware and a.one_call == (off.model.kernel == "numba")
    ctl = MPCSampled(off, a)
    ctl.reset(1e-3)
    assert ctl.compiled_law(np.arange(3) * 1e-3).lag_state is False
    exo = off.path_spec.exosystem
    x = np.zeros(off.arm.n_x)
    g, v = exo.gamma0, 0.0
    for k in range(4):
        ra, rb = a.step(x, g, v), b.step(x, g, v, lag_torque=0.05)
        assert np.array_equal(ra.plan, rb.plan) and ra.accel == rb.accel
        v += off.spec.sample_time * ra.accel
        g += off.spec.sample_time * v
        x = x + 1e-4 * (k + 1)


def test_predicted_command_matches_the_held_law_through_the_lag(designs):
    """The corrected prediction of the command against a simulation of the linear design arm behind the
    lag (exact ZOH over each 1 ms period) with the inner law sampled and held, the path clock exact under
    the held plan, from a state off the path's equilibrium and a lag state off the command.

    Tolerance: the correction's one approximation is the continuous torque interpolated by a
    degree-M polynomial through the M + 1 points of each MPC sample (M = subdivisions = 5). For a
    mode ``exp(lambda t)`` of the continuous loop that error is at most ``|lambda|^(M+1) max|prod (s -
    s_l)| / (M+1)!`` of its amplitude; with the fastest pole of ``A + B K`` and the torque's own range as
    the amplitude that is the bound below (~7e-3 umax here; the corrected prediction is measured at
    ~1e-4 umax). The lag-free prediction misses the command by ~0.3 umax on the same plan."""
    on = designs[2]
    m, lag = on.model, on.model.lag
    exo = on.path_spec.exosystem
    A, B = on.arm.A, on.arm.B.reshape(-1, 1)
    K = np.asarray(on.K, float).reshape(1, -1)
    n = A.shape[0]
    rng = np.random.default_rng(1)
    g, v = exo.gamma0 + 0.3, 1.2
    om = exo.omega(g)
    x = m.schedule_at(v)[0] @ om + 1e-3 * rng.standard_normal(n)
    a = np.clip(20.0 * rng.standard_normal(m.N), -on.spec.amax, on.spec.amax)
    tau0 = float(K[0] @ x + on.gain(v)[0] @ om) + 0.05 * UMAX
    uc = m.predict(x, g, v, om, a).u  # the continuous law's torque at the points j = 0 .. nf
    pred = lag.command(uc[0], uc[1:], tau0)
    # the loop: [x; tau]' = [A x + B tau; w (c - tau)], c held over each period
    Aa = np.zeros((n + 2, n + 2))
    Aa[:n, :n], Aa[:n, n], Aa[n, n], Aa[n, n + 1] = A, B[:, 0], -lag.w, lag.w
    E = expm(Aa * lag.h)
    R = int(round(on.spec.sample_time / lag.h))
    z, gg, vv, cmd = np.r_[x, tau0], g, v, []
    for q in range(m.N * R):
        c = float(K[0] @ z[:n] + on.gain(vv)[0] @ exo.omega(gg))
        cmd.append(c)
        z = (E @ np.r_[z, c])[:n + 1]
        ai = a[q // R]
        gg, vv = gg + lag.h * vv + 0.5 * lag.h**2 * ai, vv + lag.h * ai
    sim = np.array(cmd)[lag.r::lag.r]  # points j = 1 .. nf - 1
    k = sim.size
    M, dt = on.spec.subdivisions, on.spec.fine_step
    s = np.linspace(0.0, on.spec.sample_time, 2001)
    node_poly = np.max(np.abs(np.prod(s[:, None] - dt * np.arange(M + 1)[None, :], axis=1)))
    lam = float(np.max(np.abs(np.linalg.eigvals(m.Acl))))
    bound = lam ** (M + 1) * node_poly / math.factorial(M + 1) * float(np.ptp(uc))
    err = float(np.max(np.abs(pred[:k] - sim)))
    assert err <= bound, (err / UMAX, bound / UMAX)
    assert bound < 0.02 * UMAX  # the bound itself says something
    assert float(np.max(np.abs(uc[1:k + 1] - sim))) > 0.2 * UMAX  # without the correction: far off


def test_step_linearises_the_corrected_command(designs):
    """The fast form's torque rows are the corrected command: at the linearisation point the
    linearisation's torque is the corrected prediction, and the Jacobian is exact (the correction is
    linear in the continuous torque): a central difference of the corrected prediction agrees."""
    on = designs[2]
    fast = FastMPC(on, robust="none")
    m, lag = on.model, on.model.lag
    assert fast.lag_aware and not fast.one_call
    exo = on.path_spec.exosystem
    g, v = exo.gamma0 + 0.2, 1.0
    om = exo.omega(g)
    x = m.schedule_at(v)[0] @ om
    a = np.linspace(5.0, -5.0, m.N)
    fast._tau0 = tau0 = 0.03
    fast._qp(x, g, v, om, a)
    lin = fast._lin

    def cmd(plan):
        u = m.predict(x, g, v, om, plan).u
        return lag.command(u[0], u[1:], tau0)

    assert np.allclose(lin.u, cmd(a), rtol=0, atol=1e-9 * UMAX)
    e = 1e-4
    for i in (0, 3, m.N - 1):
        d = np.zeros(m.N)
        d[i] = e
        fd = (cmd(a + d) - cmd(a - d)) / (2 * e)
        # central difference: O(e^2) truncation of the smooth path terms, rounding ~1e-16 / e
        assert np.allclose(lin.du_da[:, i], fd, rtol=0, atol=1e-6 * np.max(np.abs(fd)) + 1e-9), i
    # one_call is a public switch: set on a lag-aware solver it must not bypass the correction (the fused
    # kernel would overwrite the corrected linearisation)
    forced = FastMPC(on, robust="none")
    forced.one_call = True
    forced._tau0 = tau0
    forced._qp(x, g, v, om, a)
    assert np.array_equal(forced._lin.u, lin.u) and np.array_equal(forced._lin.du_da, lin.du_da)


@pytest.mark.parametrize("index", WORST)
def test_robust_holds_the_limit_with_the_option(designs, index):
    """On the worst draws the robust MPC with the lag-free prediction breaks umax with "kalman_lag" (so
    the test can fail); predicting the held, lagged command it holds it, every step optimal."""
    off, plan_off, on, plan_on = designs
    ev, _ = _run(off, plan_off, index)
    assert np.max(np.abs(ev.tau_cmd)) > 1.02 * UMAX
    ev, ctl = _run(on, plan_on, index)
    assert np.max(np.abs(ev.tau_cmd)) <= LIMIT_TOL * UMAX, (index, np.max(np.abs(ev.tau_cmd)) / UMAX)
    assert all(s.status == Status.OPTIMAL for s in ctl.steps) and not any(s.fallback for s in ctl.steps)
    end = ev.metrics["path_end_time_s"]
    assert end is not None and math.isfinite(end)


@pytest.mark.parametrize("kw,field", [
    ({"actuator_lag_hz": 0.0, "inner_rate_hz": 1000.0}, "actuator_lag_hz"),
    ({"actuator_lag_hz": -200.0, "inner_rate_hz": 1000.0}, "actuator_lag_hz"),
    ({"actuator_lag_hz": float("nan"), "inner_rate_hz": 1000.0}, "actuator_lag_hz"),
    ({"actuator_lag_hz": True, "inner_rate_hz": 1000.0}, "actuator_lag_hz"),
    ({"actuator_lag_hz": "200", "inner_rate_hz": 1000.0}, "actuator_lag_hz"),
    ({"actuator_lag_hz": 200.0}, "inner_rate_hz"),
    ({"inner_rate_hz": 1000.0}, "inner_rate_hz"),
    ({"actuator_lag_hz": 200.0, "inner_rate_hz": 0.0}, "inner_rate_hz"),
    ({"actuator_lag_hz": 200.0, "inner_rate_hz": 750.0}, "inner_rate_hz"),  # 2 ms is 1.5 periods
])
def test_bad_values_raise_with_the_field(kw, field):
    with pytest.raises(InvalidInputError) as exc:
        showcase_mpc_spec(**kw)
    assert exc.value.field == field


def test_rate_must_be_the_plants(designs):
    ctl = MPCSampled(designs[2])
    with pytest.raises(InvalidInputError) as exc:
        ctl.reset(0.5e-3)
    assert exc.value.field == "mpc.inner_rate_hz"


def test_problem_keys():
    base = "[path]\nspeed = 2.0\nyf = 0.39269908169872414\nomega_d = 20.0\nduration = 0.3\nmodel = \"linear\"\n" \
           "[path.timing]\nlaw = \"smooth\"\nk = 10.0\n[path.lqr]\npreset = \"eq30\"\n" \
           "[mpc]\numax = 0.2\nvmax = 2.2\namax = 50.0\n"
    spec = read_mpc_problem(tomllib.loads(base + "actuator_lag_hz = 200.0\ninner_rate_hz = 1000.0\n"))[1]
    assert (spec.actuator_lag_hz, spec.inner_rate_hz) == (200.0, 1000.0)
    assert read_mpc_problem(tomllib.loads(base))[1].actuator_lag_hz is None
    for extra, field in (("actuator_lag_hz = -1.0\ninner_rate_hz = 1000.0\n", "mpc.actuator_lag_hz"),
                         ("actuator_lag_hz = 200.0\n", "mpc.inner_rate_hz")):
        with pytest.raises(InvalidInputError) as exc:
            read_mpc_problem(tomllib.loads(base + extra))
        assert exc.value.field == field


def test_lag_state_reaches_the_mpc(designs):
    """With "kalman_lag" the MPC's steps get the filter's lag state (both routes agree bit for bit: the
    compiled route hands it to rows())."""
    on, plan_on = designs[2], designs[3]
    seen = {}
    for route in ("compiled", "python"):
        fast = FastMPC(on)
        got = []
        orig = fast.step

        def spy(x, g, v, omega=None, lag_torque=None, _orig=orig, _got=got):
            _got.append(lag_torque)
            return _orig(x, g, v, omega, lag_torque=lag_torque)

        fast.step = spy
        ctl = MPCSampled(on, fast, plan_on, y_final=MPC_SHOWCASE["yf"])
        ev = evaluate(ctl, _plant(0), 0.05, design_arm=FlexibleArm(), window_s=0.01, route=route)
        assert all(t is not None and math.isfinite(t) for t in got) and len(got) == 6
        seen[route] = (np.array(got), ev.tau_cmd)
    assert np.array_equal(seen["compiled"][0], seen["python"][0])
    assert np.array_equal(seen["compiled"][1], seen["python"][1])
    # "kalman": no lag state; the MPC takes the command now as its stand-in
    plant = _plant(0)
    plant = dataclasses.replace(plant, sensing=dataclasses.replace(plant.sensing, observer="kalman"))
    fast = FastMPC(on)
    got = []
    orig = fast.step
    fast.step = lambda x, g, v, omega=None, lag_torque=None: (got.append(lag_torque),
                                                               orig(x, g, v, omega, lag_torque=lag_torque))[1]
    run_design(MPCSampled(on, fast, plan_on, y_final=MPC_SHOWCASE["yf"]), plant, 0.05, planning_arm=FlexibleArm(),
               window_s=0.01)
    assert got and all(t is None for t in got)


def test_full_state_hands_over_the_true_lag_state(designs):
    """With "full_state" (an arm without appended modes) the lag state the MPC gets is the plant's own:
    the applied torque at the sample, before the new command acts (``Evaluation.tau``), on both routes."""
    on, plan_on = designs[2], designs[3]
    setup = dataclasses.replace(LAB, residual_modes=0, observer="full_state")
    for route in ("compiled", "python"):
        fast = FastMPC(on)
        got = []
        orig = fast.step
        fast.step = lambda x, g, v, omega=None, lag_torque=None: (got.append(lag_torque),
                                                                   orig(x, g, v, omega, lag_torque=lag_torque))[1]
        ctl = MPCSampled(on, fast, plan_on, y_final=MPC_SHOWCASE["yf"])
        ev = evaluate(ctl, setup.plant(FlexibleArm(), torque_limit=UMAX), 0.05, design_arm=FlexibleArm(),
                      window_s=0.01, route=route)
        assert len(got) == 6 and np.array_equal(np.array(got), ev.tau[::10]), route
        assert np.any(np.array(got) != 0.0)
