"""The robust option of the MPC (``MPCSpec.robust = "disturbance"``): the torque limit on mismatched arms.

The draws are the Monte Carlo study's (:func:`flexopt.studies.montecarlo.draw_samples`, seed 0, 64
uniform +-10 % draws of EI, rho A and the hub inertia; row 0 is the nominal arm), regenerated here,
each arm built as the study builds it (``IST_ARM.scaled``), on the nonlinear plant.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from flexopt import FlexibleArm
from flexopt.arm import IST_ARM
from flexopt.errors import InvalidInputError
from flexopt.mpc import FastMPC, ReferenceMPC, run_mpc
from flexopt.mpc.problem import read_mpc_problem
from flexopt.status import Status
from flexopt.studies.montecarlo import MPC_SHOWCASE, PARAMETERS, draw_samples, showcase_mpc_design, showcase_mpc_spec

UMAX = MPC_SHOWCASE["umax"]
#: the limit on the inner-loop output grid (2 kHz): 0.1 % above umax, the tolerance the task states
LIMIT_TOL = 1.001
#: the worst draws of the nominal MPC in the measured sweep (seed 0, 1 s runs; peak / umax 1.27-1.31,
#: README "[mpc]"): sample indices of draw_samples(64, 0), row 0 being the nominal arm
WORST_DRAWS = (18, 33, 2)
DURATION = 1.0  # s: the path ends near 0.33 s; the Monte Carlo's fast configuration runs the MPC 1 s


@pytest.fixture(scope="module")
def designs():
    nominal = showcase_mpc_design(DURATION)
    robust = showcase_mpc_design(DURATION, robust="disturbance")
    # the two aim at different speeds (MPC_SHOWCASE's speed_target, robust_speed_target): each its own plan at rest
    return nominal, robust, ReferenceMPC(nominal).plan_at_rest(), ReferenceMPC(robust).plan_at_rest()


def _arm(index):
    factors = draw_samples(64, 0)[index]
    return FlexibleArm(IST_ARM.scaled(**{p: float(f) for p, f in zip(PARAMETERS, factors)}))


def test_default_is_nominal_and_inputs_checked(designs):
    assert showcase_mpc_spec().robust == "none" and FastMPC(designs[0]).robust == "none"
    with pytest.raises(InvalidInputError) as exc:
        FastMPC(designs[0], robust="tube")
    assert exc.value.field == "robust"
    for kw, field in (({"robust": "tube"}, "robust"), ({"robust_margin": -0.1}, "robust_margin"),
                      ({"robust_growth": 0.6}, "robust_growth"), ({"robust_rate": 0.0}, "robust_rate")):
        with pytest.raises(InvalidInputError) as exc:
            showcase_mpc_spec(**kw)
        assert exc.value.field == field


def test_problem_keys_named(tmp_path):
    import tomllib
    from pathlib import Path
    doc = tomllib.loads(Path(__file__).parents[1].joinpath("problems", "mpc_path_following.toml").read_text())
    doc.pop("evaluate", None)
    doc["mpc"]["compare_robust"] = False  # (the showcase compares with the robust form; not with robust itself)
    doc["mpc"].pop("compare_lag_aware", None)  # (a run of that comparison on the [evaluate] plant)
    assert read_mpc_problem({**doc, "mpc": {**doc["mpc"], "robust": "disturbance"}})[1].robust == "disturbance"
    for key, value in (("robust", "scenario"), ("robust_margin", 0.7), ("robust_rate", -1.0)):
        with pytest.raises(InvalidInputError) as exc:
            read_mpc_problem({**doc, "mpc": {**doc["mpc"], key: value}})
        assert exc.value.field == f"mpc.{key}"


def test_forcing_response_matches_quadrature(designs):
    """``Psi_j = int_0^tau_j expm(Acl s) ds`` against adaptive quadrature (independent route)."""
    m = designs[1].model
    for j in (1, m.M, m.nf):
        ref = quad_vec(lambda s: expm(m.Acl * s), 0.0, m.t[j], epsabs=1e-14, epsrel=1e-12)[0]
        # quadrature tolerance 1e-12 relative; the recursion adds rounding of nf products
        assert np.max(np.abs(m.Psi[j] - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_state_after_sample_matches_kernel_torque(designs):
    """The error state one sample ahead (numpy recursion) gives the torque the compiled linearisation
    predicts at that point (two implementations of the same discretisation)."""
    d = designs[1]
    m, exo = d.model, d.path_spec.exosystem
    rng = np.random.default_rng(3)
    for gamma, gdot in ((0.1, 0.4), (0.3, 1.5), (0.6, 2.1)):
        x = 1e-2 * rng.standard_normal(m.n)
        a = rng.uniform(-20, 20, m.N)
        lin = m.linearise(x, gamma, gdot, exo.omega(gamma), a)
        xt = m.error_state_after_sample(x, gamma, gdot, exo.omega(gamma), a[0])
        _, G = m.schedule_at(lin.gamma_dot[m.M])
        u = m.K[0] @ xt + (G @ exo.omega(lin.gamma[m.M]))[0]
        assert abs(u - lin.u[m.M - 1]) <= 1e-9 * max(1.0, abs(lin.u[m.M - 1]))


def test_estimate_vanishes_on_the_design_model(designs):
    """On the linear design plant the prediction is exact up to its discretisation (< 0.1 % of umax,
    tests/test_mpc_closed_loop.py), so the disturbance's torque stays at that level."""
    _, robust, _, plan0 = designs
    run = run_mpc(robust, 0.4, "linear", fast=FastMPC(robust), initial_plan=plan0)
    du = np.array([s.info["disturbance"] for s in run.steps])
    assert np.max(np.abs(du)) <= 2e-3 * UMAX
    assert run.max_torque <= UMAX and run.status == Status.OPTIMAL


@pytest.mark.parametrize("index", WORST_DRAWS)
def test_robust_holds_the_limit_on_the_worst_draws(designs, index):
    nominal, robust, _, plan0 = designs
    # the last draw through the option of FastMPC on the nominal design at the robust option's speed target
    # (what the Monte Carlo, running both, uses)
    at_target = nominal.with_speed_target(nominal.robust_speed_target)
    design, fast = (at_target, FastMPC(at_target, robust="disturbance")) if index == WORST_DRAWS[-1] else \
        (robust, FastMPC(robust))
    run = run_mpc(design, DURATION, "nonlinear", arm=_arm(index), fast=fast, initial_plan=plan0)
    assert np.median(np.diff(run.t)) <= 0.5e-3 + 1e-12  # checked on the 2 kHz output grid
    assert run.max_torque <= LIMIT_TOL * UMAX, (index, run.max_torque / UMAX)
    assert all(s.status == Status.OPTIMAL for s in run.steps), [(k, s.backend_status) for k, s in
                                                                 enumerate(run.steps) if s.status != Status.OPTIMAL]
    assert not any(s.fallback for s in run.steps)
    assert run.path_end_time is not None and math.isfinite(run.path_end_time)


def test_nominal_breaks_the_limit_on_a_worst_draw(designs):
    """Without the option the same draw breaks the limit (so the test above can fail)."""
    nominal, _, plan0, _ = designs
    run = run_mpc(nominal, 0.5, "nonlinear", arm=_arm(WORST_DRAWS[0]), fast=FastMPC(nominal), initial_plan=plan0)
    assert run.max_torque > 1.1 * UMAX


def test_reset_restores_the_first_moves_own_bounds(designs):
    """The rate bound on the first move is written into the QP's persistent bounds; after
    ``reset()`` (no last move) a reused solver must plan as a fresh one does (the move weight's term,
    which starts from a last move of 0, as well). The reused solver first runs at speed 1 with the arm
    at rest (the MPC brakes hard: its last move far from the first move at rest)."""
    _, robust, _, _ = designs
    x0 = np.zeros(robust.arm.n_x)
    g0 = robust.path_spec.exosystem.gamma0
    first = FastMPC(robust).step(x0, g0, 0.0).plan
    reused = FastMPC(robust)
    for _ in range(2):
        last = reused.step(x0, g0, 1.0).plan[0]
    assert abs(last - first[0]) > 2 * robust.spec.robust_rate  # else the test could not fail
    reused.reset()
    np.testing.assert_array_equal(reused.step(x0, g0, 0.0).plan, first)
