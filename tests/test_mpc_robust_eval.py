"""The robust MPC on the sampled evaluation plant, without sensor noise.

The MPC decides ``gamma_ddot`` every 10 ms (:class:`flexopt.mpc.MPCSampled`); the inner law and its
Kalman filter run at 1 kHz on the evaluation arm of each mismatch draw (4 appended modes, 1 %
damping, a 200 Hz amplifier saturating at umax, hub friction: :class:`flexopt.evaluate.LabSetup`
with an exact encoder and no tip noise). The draws are the Monte Carlo study's
(:func:`flexopt.studies.montecarlo.draw_samples`, seed 0, 64 uniform +-10 % draws; row 0 is the
nominal arm). The limit is checked on the command (before saturation) at every 1 kHz sample.
"""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.arm import IST_ARM
from flexopt.errors import InvalidInputError
from flexopt.evaluate import LabSetup, run_design
from flexopt.mpc import FastMPC, MPCSampled, ReferenceMPC, design_mpc
from flexopt.status import Status
from flexopt.studies.montecarlo import MPC_SHOWCASE, PARAMETERS, draw_samples, showcase_mpc_design, showcase_mpc_spec

UMAX = MPC_SHOWCASE["umax"]
#: the limit on the inner-loop output grid (1 kHz command samples): 0.1 % above umax, the stated tolerance
LIMIT_TOL = 1.001
#: the evaluation plant without sensor noise, at 1 % damping (at the lab set-up's 0.5 % the sampled inner
#: loop with the gain (30), its filter and the amplifier is itself unstable: no MPC can hold a limit there)
LAB = LabSetup(damping_ratio=0.01, encoder_counts=None, tip_noise_m=0.0)
#: draws of draw_samples(64, 0): the nominal arm, the draw the nominal MPC breaks most (7.9 umax), and two
#: on which the robust option without the move weight broke the limit by 7-30 % (README "[mpc]")
DRAWS = (0, 4, 10, 16)
#: the path ends near 0.33 s; every excess measured came before 0.15 s
DURATION = 0.4


@pytest.fixture(scope="module")
def designs():
    robust = showcase_mpc_design(DURATION, robust="disturbance")
    return robust, ReferenceMPC(robust).plan_at_rest()


def _run(design, fast, plan0, index):
    factors = draw_samples(64, 0)[index]
    arm = FlexibleArm(IST_ARM.scaled(**{p: float(f) for p, f in zip(PARAMETERS, factors)}))
    ctl = MPCSampled(design, fast, plan0, y_final=MPC_SHOWCASE["yf"])
    ev = run_design(ctl, LAB.plant(arm, torque_limit=UMAX), DURATION, planning_arm=FlexibleArm(), window_s=0.1)
    return ev, ctl


def test_new_keys_checked():
    assert showcase_mpc_spec().robust_move_weight > 0 and showcase_mpc_spec().robust_gain == 1.0
    for kw, field in (({"robust_move_weight": -1.0}, "robust_move_weight"), ({"robust_gain": 0.0}, "robust_gain"),
                      ({"robust_gain": 1.5}, "robust_gain")):
        with pytest.raises(InvalidInputError) as exc:
            showcase_mpc_spec(**kw)
        assert exc.value.field == field


@pytest.mark.parametrize("index", DRAWS)
def test_robust_holds_the_command_on_the_evaluation_plant(designs, index):
    robust, plan0 = designs
    ev, ctl = _run(robust, FastMPC(robust), plan0, index)
    assert np.max(np.abs(ev.tau_cmd)) <= LIMIT_TOL * UMAX, (index, np.max(np.abs(ev.tau_cmd)) / UMAX)
    assert all(s.status == Status.OPTIMAL for s in ctl.steps), [(k, s.backend_status) for k, s in
                                                                enumerate(ctl.steps) if s.status != Status.OPTIMAL]
    assert not any(s.fallback for s in ctl.steps)
    end = ev.metrics["path_end_time_s"]
    assert end is not None and math.isfinite(end)


def test_nominal_and_unweighted_robust_break_it(designs):
    """Without the option, and with the option's earlier settings (no move weight), the same plant
    breaks the limit (so the test above can fail): measured 7.9 and 1.11 umax."""
    robust, plan0 = designs
    ev, _ = _run(robust, FastMPC(robust, robust="none"), plan0, DRAWS[1])
    assert np.max(np.abs(ev.tau_cmd)) > 1.5 * UMAX
    # the option's settings before the move weight (margin 0.04, growth 0.5)
    unweighted = design_mpc(robust.path_spec, showcase_mpc_spec(robust="disturbance", robust_move_weight=0.0, robust_margin=0.04,
                                                    robust_growth=0.5), FlexibleArm())
    ev, _ = _run(unweighted, FastMPC(unweighted), plan0, DRAWS[0])
    assert np.max(np.abs(ev.tau_cmd)) > 1.05 * UMAX
