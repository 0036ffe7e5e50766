"""Property-based tests of stable inversion over random non-minimum-phase plants.

Each example is a random plant ``N(s)/D(s)`` and output plan; the properties are the ones the
method promises: the plan meets its boundary conditions, the divergent modes are cancelled to
round-off, the torque is finite and, simulated through the plant from rest, reproduces the plan,
and the analytic, CVXPY and CasADi methods give the same plan.

Generated ranges (see :func:`plants`):

* zeros: magnitudes log-uniform in [3, 100] (slower zeros, |z| in [0.5, 3], have their own property
  for the analytic backend, test_slow_zeros_are_solved_within_tolerance_or_refused, which says what
  happens there and why they need a finer simulation grid; the backends' agreement there is measured
  against 150-digit solutions in tests/test_inversion_cvxpy_conditioning.py); at least one with
  Re >= 0. Cancelled: 0-2 real right-half-plane zeros (optionally a near-repeated partner at
  relative distance 1e-3 ... 1e-1),
  0-1 complex right-half-plane pair (angle 10-80 deg from the real axis), 0-1 imaginary-axis pair.
  Stable: 0-2 real zeros, 0-1 complex pair (angle 10-60 deg), or the mirror images ``-z`` of the
  real unstable zeros (as in the arm, ``N`` even). Every pair of zeros is at relative distance
  >= 1e-3 and every zero at relative distance >= 1e-2 from every pole (a minimal plant).
* poles: always the double integrator ``s^2``; 0-2 modes ``s^2 + 2 zeta w s + w^2`` with w
  log-uniform in [1, 300] and zeta = 0 (undamped) or in [0.01, 0.5]; real stable poles in [1, 300]
  to reach a relative degree of 1-3.
* gain log-uniform in [1e-3, 1e3]; ``yf = +-10^[-3, 3]``.
* ``tf`` log-uniform with ``4 <= |z| tf`` for the cancelled zeros and ``|z| tf <= 300`` for every
  zero (the plan's exponentials are then resolved by the simulation grid below); cases where
  no such tf exists (max |z| / min |z_cancelled| > 75) are rejected.
* ``n_initial`` in [relative degree, relative degree + 3] (``initial_conditions = "rest"`` needs
  at least the relative degree), ``n_final`` = max(relative degree, [1, 6]) (the finite form needs
  ``y`` to be ``C^(r-1)`` at ``tf``), ``p`` = minimum + [0, 4].
* rejected (``assume``): plans whose row-scaled system has ``cond > COND_MAX`` (near a singular tf);
  plans whose tracking tolerance (an error estimate, see TRACK_FLOOR ...) exceeds TRACK_MAX, i.e. the
  torque's closed form cancels so many digits (clustered zeros: terms up to 1e14 x the peak) that
  the plan cannot be checked in double precision (two such plants are test_bug_* below); plans
  whose modes the simulation grid cannot resolve (tf * w > SIM_POINTS_MAX).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, note, settings
from hypothesis import strategies as st

from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.plant import TransferFunctionPlant
from flexopt.status import Status

from _property_helpers import (cascade, factors, library_constants_ignored, simulate_extrapolated, torque_amplification,
                               zero_sensitivity)

# --------------------------------------------------------------------------- tolerances (stated once)
EPS = np.finfo(float).eps
#: boundary conditions: each derivative y^(i) at an end, relative to max |y^(i)| on [0, tf]; the
#: plan's coefficients carry a relative error ~ eps * cond (cond = the result's condition number)
BC_FACTOR = 1e3
#: cancellation residual (amplitude of a divergent mode relative to the peak torque): round-off
#: level, <= RESIDUAL_FACTOR * eps * cond * (size of the terms it is the sum of, see residual_scale):
#: the coefficients' relative error eps * cond times the row's sensitivity; the exact case gives ~1e-14. CVXPY/CasADi stop at their tolerances (~1e-12 relative), hence
#: SOLVER_RESIDUAL_FACTOR for them
RESIDUAL_FACTOR = 1e3  # 1e2 was exceeded 7x (slow complex zeros |z| = 1, single-threaded BLAS run)
RESIDUAL_FLOOR = 1e-12  # the finite form at small |z tf| integrates its rows by quadrature
SOLVER_RESIDUAL_FACTOR = 1e6
#: simulated output vs plan, relative to |yf|. Simulation: cascade realisation of the case's factors
#: (tests/_property_helpers.py; the controller form of python-control's tf2ss is useless here),
#: exact first-order hold on SIM_POINTS, 2 and 4 SIM_POINTS steps, twice Richardson-extrapolated.
#: Tolerance per example, from an error estimate (measured over the 200 examples the largest
#: error / estimate ratio was 0.25):
#:   TRACK_FLOOR + DISC_FACTOR * disc + ROUND_FACTOR * (eps * amp + zsens) * gain
#: disc = the extrapolation's own error estimate; amp = size of the torque's closed-form terms over
#: the peak torque (digits lost evaluating it); zsens = torque error from the zeros' round-off
#: (np.roots, rounded coefficients); gain = peak torque * ||impulse response||_1 / |yf|, which
#: turns a torque error relative to the peak into an output error relative to |yf|.
TRACK_FLOOR = 1e-10
DISC_FACTOR = 4.0
ROUND_FACTOR = 1e2
SIM_POINTS = 500
SIM_POINTS_MAX = 4000  # steps on [0, tf] (times 7: n, 2n, 4n), at least tf * max mode frequency
#: examples whose tolerance would exceed TRACK_MAX cannot be checked in double precision
#: (at most 2 of the 5 failures the check exists to catch, 6 |yf| and 700 |yf|, would be masked
#: above it) and are rejected by ``assume``; see test_bug_* below for what that region contains
TRACK_MAX = 1e-4
#: analytic vs CVXPY (Clarabel on the preconditioned program, gap/feasibility tolerances 1e-15,
#: see flexopt.inversion.backends._cvxpy) vs CasADi (IPOPT, tol 1e-12): torques relative to the
#: peak torque; the solvers' coefficients carry ~ SOLVER_TOL * cond, and a torque evaluated from
#: them ~ that times amp (see above)
SOLVER_TOL = 1e-12
AGREE_FACTOR = 1e2
#: floor: the project's agreement tolerance for the three methods (1e-6 relative). Measured
#: (tests/test_inversion_cvxpy_conditioning.py has the numbers): the preconditioned CVXPY is
#: within 1e-7 of a 150-digit solution on the plants of this range, but the analytic reference
#: itself is up to 1.6e-5 off on some (laplace form, cond 2e5), which the cond * amp term covers
AGREE_FLOOR = 1e-6

#: plans whose row-scaled system (A_eq) is worse conditioned than this are not numerically
#: meaningful (near an exactly singular tf, e.g. tf = 2/z for (s - 1)/s^2 with p = 3, see
#: test_hardening_inputs.py) and are rejected by ``assume``
COND_MAX = 1e9

N_EXAMPLES = 200
N_METHOD_EXAMPLES = 20

_PROPERTY_SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=False,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                 HealthCheck.data_too_large])


# --------------------------------------------------------------------------- generation
def _log_uniform(lo, hi):
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda e: float(10.0 ** e))


@st.composite
def plants(draw, zero_range=(3.0, 100.0)):
    """A random non-minimum-phase plant description (a dict, printable when shrunk); every zero's
    magnitude is log-uniform in ``zero_range``."""
    mag = _log_uniform(*zero_range)
    angle = st.floats(np.radians(10.0), np.radians(80.0))
    rhp_real = draw(st.lists(mag, max_size=2))
    if rhp_real and draw(st.booleans()):
        rel = draw(_log_uniform(1e-3, 1e-1))
        rhp_real.append(rhp_real[0] * (1.0 + rel))  # near-repeated, still separated
    rhp_complex = [(r * np.cos(a), r * np.sin(a)) for r, a in draw(st.lists(st.tuples(mag, angle), max_size=1))]
    imag = draw(st.lists(mag, max_size=1))
    assume(rhp_real or rhp_complex or imag)
    if rhp_real and draw(st.booleans()):
        lhp_real = [-z for z in rhp_real]  # mirror images, as in the arm
    else:
        lhp_real = [-v for v in draw(st.lists(mag, max_size=2))]
    lhp_angle = st.floats(np.radians(10.0), np.radians(60.0))  # |Re z| >= |z|/2: tails of <= 80 s
    lhp_complex = [(-r * np.cos(a), r * np.sin(a)) for r, a in draw(st.lists(st.tuples(mag, lhp_angle), max_size=1))]
    zeros = ([complex(z) for z in rhp_real] + [complex(a, s * b) for a, b in rhp_complex for s in (1, -1)]
             + [complex(0.0, s * w) for w in imag for s in (1, -1)] + [complex(z) for z in lhp_real]
             + [complex(a, s * b) for a, b in lhp_complex for s in (1, -1)])
    modes = draw(st.lists(st.tuples(_log_uniform(1.0, 300.0),
                                     st.one_of(st.just(0.0), st.floats(0.01, 0.5))), max_size=2))
    rel_degree = draw(st.integers(1, 3))
    n_real_poles = max(0, len(zeros) + rel_degree - 2 - 2 * len(modes))
    real_poles = draw(st.lists(_log_uniform(1.0, 300.0), min_size=n_real_poles, max_size=n_real_poles))
    gain = draw(_log_uniform(1e-3, 1e3)) * draw(st.sampled_from([1.0, -1.0]))
    poles = ([0j, 0j] + [complex(-z * w, s * w * np.sqrt(1 - z * z)) for w, z in modes for s in (1, -1)]
             + [complex(-p) for p in real_poles])
    # separation: zeros from zeros (relative 1e-3), zeros from poles (relative 1e-2: minimal plant)
    zz = np.array(zeros)
    for i in range(zz.size):
        for j in range(i + 1, zz.size):
            assume(abs(zz[i] - zz[j]) >= 1e-3 * max(abs(zz[i]), abs(zz[j])))
        for p in poles:
            assume(abs(zz[i] - p) >= 1e-2 * max(abs(zz[i]), abs(p)))
    cancelled = [abs(z) for z in zz if z.real >= 0]
    lo, hi = 4.0 / min(cancelled), 300.0 / max(abs(zz))
    assume(lo <= hi)
    tf = float(lo * (hi / lo) ** draw(st.floats(0.0, 1.0)))
    yf = draw(_log_uniform(1e-3, 1e3)) * draw(st.sampled_from([1.0, -1.0]))
    return dict(rhp_real=rhp_real, rhp_complex=rhp_complex, imag=imag, lhp_real=lhp_real, lhp_complex=lhp_complex,
                modes=modes, real_poles=real_poles, gain=gain, rel_degree=rel_degree, tf=tf, yf=yf,
                extra_initial=draw(st.integers(0, 3)), n_final=draw(st.integers(1, 6)),
                extra_p=draw(st.integers(0, 4)))


def build(case):
    """``(plant, plan)`` from a case dict, with the finite form and the "rest" convention."""
    num = np.array([case["gain"]])
    for z in case["rhp_real"]:
        num = np.polymul(num, [1.0, -z])
    for z in case["lhp_real"]:
        num = np.polymul(num, [1.0, -z])
    for a, b in case["rhp_complex"] + case["lhp_complex"]:
        num = np.polymul(num, [1.0, -2.0 * a, a * a + b * b])
    for w in case["imag"]:
        num = np.polymul(num, [1.0, 0.0, w * w])
    den = np.array([1.0, 0.0, 0.0])
    for w, zeta in case["modes"]:
        den = np.polymul(den, [1.0, 2.0 * zeta * w, w * w])
    for p in case["real_poles"]:
        den = np.polymul(den, [1.0, p])
    plant = TransferFunctionPlant(num, den, name="random")
    r = plant.relative_degree
    # n_final >= r: the finite form holds y = yf after tf only if y is C^(r-1) there (else the torque
    # would need an impulse at tf; flexopt does not refuse n_final < r yet, see test_hardening_inputs.py)
    plan0 = OutputPlan(tf=case["tf"], yf=case["yf"], n_initial=r + case["extra_initial"],
                       n_final=max(case["n_final"], r),
                       cancellation="finite", initial_conditions="rest")
    p_min = plan0.n_initial + plan0.n_final + plant.n_cancelled
    plan = OutputPlan(**{**plan0.__dict__, "coefficients": p_min + case["extra_p"]})
    return plant, plan


def _describe(case, plant, plan):
    note(f"case = {case!r}")
    note(f"num = {plant.num.tolist()}")
    note(f"den = {plant.den.tolist()}")
    note(f"zeros = {plant.zeros.tolist()}")
    note(f"plan = {plan!r}")
    event(f"{plant.n_cancelled} cancelled zeros")
    event("imaginary-axis zeros" if case["imag"] else "no imaginary-axis zeros")
    event(f"relative degree {plant.relative_degree}")


def _replace(plan, **kw):
    return OutputPlan(**{**plan.__dict__, **kw})


def _assume_well_posed(plant, plan):
    """Reject plans at (or within round-off of) a singular tf: cond(A_eq) > COND_MAX."""
    from flexopt.inversion.factory import make_program
    from flexopt.inversion.spec import InversionSpec

    cond = float(np.linalg.cond(make_program(InversionSpec(plant, plan)).A_eq))
    if cond > COND_MAX:
        event("rejected: near-singular conditions")
    assume(cond <= COND_MAX)


# --------------------------------------------------------------------------- checks
def check_boundary_conditions(res):
    plan = res.spec.plan
    tol = BC_FACTOR * EPS * max(res.condition_number, 1.0)
    grid = np.linspace(0.0, plan.tf, 2001)
    assert abs(res.output(np.array([plan.tf]))[0] - plan.yf) <= tol * abs(plan.yf)
    for i in range(max(plan.n_initial, plan.n_final)):
        size = np.max(np.abs(res.output(grid, i)))
        if i < plan.n_initial:
            assert abs(res.output(np.array([0.0]), i)[0]) <= tol * size, f"y^({i})(0)"
        if 1 <= i < plan.n_final:
            assert abs(res.output(np.array([np.nextafter(plan.tf, 0)]), i)[0]) <= tol * size, f"y^({i})(tf)"


def residual_scale(res):
    """Round-off scale of the cancellation residual: the amplitude of a divergent mode is a sum
    ``sum_k F_k c_k / N'(z)`` (finite form: the imposed row, with its yf term) of large terms that
    cancel; its round-off is ~ eps * sum_k |F_k c_k| / |N'(z)|, reported relative to the peak torque
    (as the residual is). The condition number does not bound this: the terms grow like the
    plan's derivatives at the ends."""
    prog, c = res.program, res.basis_coefficients
    worst = 0.0
    for zd, row, ryf in prog.cancellation_rows:
        if prog.form == "finite":
            size = np.sum(np.abs(row * c)) + abs(ryf * prog.yf)
        else:
            size = np.sum(np.abs(zd.F * c))
        worst = max(worst, size / abs(zd.dN))
    return worst / res.peak_torque


def check_residual(res, factor=RESIDUAL_FACTOR):
    tol = max(RESIDUAL_FLOOR, factor * EPS * max(1.0, res.condition_number) * residual_scale(res))
    assert res.cancellation_residual <= tol, (res.cancellation_residual, tol)


def tracking_tolerance(plant, res, disc, g1):
    """Per-example tolerance of the tracking check (see TRACK_FLOOR ... at the top)."""
    gain = res.peak_torque * g1 / abs(res.spec.plan.yf)
    rnd = ROUND_FACTOR * (EPS * torque_amplification(res) + zero_sensitivity(plant, res)) * gain
    return TRACK_FLOOR + DISC_FACTOR * disc + rnd


def check_tracking(case, plant, res, *, resolve_real_poles=False, sim_points_max=SIM_POINTS_MAX):
    """Simulate the torque through the plant from rest: the output is the plan on [0, tf] and
    yf on [tf, 1.25 tf] (finite form: the exact tails hold it there). ``resolve_real_poles``: the
    grid resolves the real poles too (``p dt <= 1``), see SLOW_SIM_POINTS_MAX."""
    plan = res.spec.plan
    assert np.isfinite(res.peak_torque)
    # the Richardson error expansion holds only if the step resolves the plant's modes (w dt <= 1);
    # an unresolved undamped mode is excited by the hold's error (seen: w = 100, tf = 300 s)
    # and the torque's modes e^{z t} (|z| dt <= 0.15, asymptotic regime of the expansion)
    w_max = max([w for w, _ in case["modes"]] + [1.0] + (case["real_poles"] if resolve_real_poles else []))
    z_max = float(np.max(np.abs(plant.zeros)))
    n = 4 * int(np.ceil(max(SIM_POINTS, plan.tf * w_max, plan.tf * z_max / 0.15) / 4))
    if n > sim_points_max:
        event("rejected: plant modes not resolved by the simulation grid")
    assume(n <= SIM_POINTS_MAX)
    ss = cascade(*factors(case), case["gain"])
    pieces, disc, g1 = simulate_extrapolated(ss, res, n)
    tol = tracking_tolerance(plant, res, disc, g1)
    note(f"tracking tolerance / |yf| = {tol:.3g} (simulation error estimate {disc:.3g})")
    if tol > TRACK_MAX:
        event("rejected: tracking not checkable in double precision")
    assume(tol <= TRACK_MAX)
    err = 0.0
    for i, (t, y) in enumerate(pieces):
        y_d = res.output(t) if i == 0 else np.full(t.size, plan.yf)
        if i == 0:
            y_d[-1] = plan.yf
        err = max(err, float(np.max(np.abs(y - y_d))) / abs(plan.yf))
    note(f"{plan.cancellation}: tracking error / |yf| = {err:.3g}, cond = {res.condition_number:.3g}")
    assert err <= tol, (err, tol)


# --------------------------------------------------------------------------- the properties
_EXAMPLE_PAPER_LIKE = dict(rhp_real=[49.77], rhp_complex=[], imag=[], lhp_real=[-49.77], lhp_complex=[],
                           modes=[(49.03, 0.0)], real_poles=[], gain=92.5, rel_degree=2, tf=2.7, yf=-0.35,
                           extra_initial=2, n_final=6, extra_p=0)
_EXAMPLE_ALL_KINDS = dict(rhp_real=[20.0, 70.0], rhp_complex=[(8.0, 30.0)], imag=[40.0], lhp_real=[-20.0],
                          lhp_complex=[(-5.0, 30.0)], modes=[(15.0, 0.0), (120.0, 0.05)],
                          real_poles=[50.0, 30.0, 10.0, 5.0], gain=1e-3, rel_degree=1, tf=1.0, yf=0.3,
                          extra_initial=0, n_final=4, extra_p=2)

_seen: list = []


@settings(max_examples=N_EXAMPLES, **_PROPERTY_SETTINGS)
@example(_EXAMPLE_PAPER_LIKE)
@example(_EXAMPLE_ALL_KINDS)
@given(plants())
def _property_plan_cancels_and_tracks(case):
    plant, plan = build(case)
    _describe(case, plant, plan)
    _assume_well_posed(plant, plan)
    _assume_well_posed(plant, _replace(plan, cancellation="laplace"))
    res = stable_inversion(plant, plan)
    # the package flags a torque whose closed form cancels beyond 8 digits (MAX_EVALUATION_LOSS)
    lossy = EPS * torque_amplification(res) > 1e-8
    assert res.status is (Status.INACCURATE if lossy else Status.OPTIMAL)
    assert res.coefficients.shape == (plan.coefficients,) and np.all(np.isfinite(res.coefficients))
    check_boundary_conditions(res)
    check_residual(res)
    check_tracking(case, plant, res)
    lap = stable_inversion(plant, _replace(plan, cancellation="laplace"))
    check_boundary_conditions(lap)
    check_residual(lap)
    _seen.append(case)


def test_random_plants_plan_meets_conditions_cancels_and_tracks():
    """At least N_EXAMPLES random plants: boundary conditions, cancellation residual at round-off,
    finite torque, and the torque simulated through the plant reproduces the plan ("rest"
    convention, finite form, over [0, 1.25 tf]); the laplace form: boundary conditions and residual."""
    _seen.clear()
    with library_constants_ignored():
        _property_plan_cancels_and_tracks()
    assert len(_seen) >= N_EXAMPLES


_seen_methods: list = []


@settings(max_examples=N_METHOD_EXAMPLES, **_PROPERTY_SETTINGS)
@example(_EXAMPLE_ALL_KINDS, "finite")
@given(plants(), st.sampled_from(["finite", "laplace"]))
def _property_methods_agree(case, form):
    plant, plan = build(case)
    plan = _replace(plan, cancellation=form)
    _describe(case, plant, plan)
    _assume_well_posed(plant, plan)
    ref = stable_inversion(plant, plan, "analytic")
    t = np.linspace(0.0, np.nextafter(plan.tf, 0), 2001)
    tau_ref = ref.torque(t)
    amp = torque_amplification(ref)
    tol = AGREE_FLOOR + AGREE_FACTOR * SOLVER_TOL * max(1.0, ref.condition_number) * amp
    note(f"agreement tolerance {tol:.3g} (cond {ref.condition_number:.3g}, amp {amp:.3g})")
    if tol > TRACK_MAX:
        event("rejected: agreement not checkable")
    assume(tol <= TRACK_MAX)
    for method in ("cvxpy", "casadi"):
        res = stable_inversion(plant, plan, method)  # a SolverError fails the property
        err = np.max(np.abs(res.torque(t) - tau_ref)) / ref.peak_torque
        if method == "cvxpy":
            # preconditioned (backends.qr_precondition), Clarabel was optimal on 1100 of 1100 random plants
            # with zeros down to |z| = 0.5 (raw: 80 %, and "optimal" answers up to 312 x the peak off)
            assert res.status is Status.OPTIMAL, (method, res.backend_status, err)
        assert res.status.ok, (method, res.backend_status)
        if res.status is Status.INACCURATE:  # flagged by IPOPT: only a loose agreement is owed
            event(f"{method}: inaccurate")
            assert err <= 1e-3, (method, err)
            continue
        note(f"{method}: torque difference / peak = {err:.3g} (tolerance {tol:.3g})")
        assert err <= tol, (method, err)
        assert res.energy == pytest.approx(ref.energy, rel=2 * tol)
        check_residual(res, SOLVER_RESIDUAL_FACTOR)
    _seen_methods.append(case)


def test_random_plants_three_methods_agree():
    """Analytic, CVXPY and CasADi give the same torque (and energy) on N_METHOD_EXAMPLES random plants."""
    _seen_methods.clear()
    with library_constants_ignored():
        _property_methods_agree()
    assert len(_seen_methods) >= N_METHOD_EXAMPLES


# --------------------------------------------------------------------------- slow zeros, |z| in [0.5, 3]
#: Zeros this slow are excluded from the main property (its ranges hold tf <= 100 s); here every zero is
#: in SLOW_ZERO_RANGE, so tf = 4/|z| ... 300/|z| reaches 8 ... 600 s. Measured on 100 such plants (the
#: main property's checks and tolerances): boundary conditions and cancellation residuals held on all,
#: 9 were flagged "inaccurate" by the package (closed-form cancellation beyond 8 digits), and the
#: tracking check failed on 5, by 1.6-3.5 x its tolerance (errors 7e-8 ... 4e-7 |yf|). The cause was
#: the check, not the design: those plants have real poles at 150-300 rad/s and tf = 18-54 s, and
#: the grid (500 steps, sized by the undamped modes and the zeros only) took p dt ~ 10, outside the
#: asymptotic regime of the Richardson estimate; on 2000 / 8000 steps the same torques track to
#: 1e-10 / 1e-11 |yf|. So here the grid also resolves the real poles (p dt <= 1), with a larger
#: cap, and the main property's tolerances are kept: slow zeros are solved within them, flagged
#: "inaccurate", or refused with a typed error (a FlexoptError) -- never a silent wrong answer.
SLOW_ZERO_RANGE = (0.5, 3.0)
N_SLOW_EXAMPLES = 40
SLOW_SIM_POINTS_MAX = 20000

#: the first plant of the measurement above whose tracking check failed on the unresolved grid
#: (6.5e-8 |yf| against a tolerance of 4.0e-8; on the resolved grid, 5436 steps, 1e-10 |yf|)
_EXAMPLE_SLOW_FAST_POLES = dict(
    rhp_real=[], rhp_complex=[(0.7414201489001976, 0.34950663694565764)], imag=[],
    lhp_real=[-2.9999999999999996, -1.3108827987567087], lhp_complex=[(-0.7414201489001976, 0.34950663694565764)],
    modes=[], real_poles=[3.1622776601683795, 1.7784554452128265, 215.63485946503567, 2.062150109113753,
                          299.99999999999983, 1.0, 164.485504730016],
    gain=-0.9998594712341624, rel_degree=3, tf=18.13586241347274, yf=-0.9276339869259517, extra_initial=0,
    n_final=5, extra_p=4)

_seen_slow: list = []


@settings(max_examples=N_SLOW_EXAMPLES, **_PROPERTY_SETTINGS)
@example(_EXAMPLE_SLOW_FAST_POLES)
@given(plants(zero_range=SLOW_ZERO_RANGE))
def _property_slow_zeros(case):
    from flexopt.errors import FlexoptError

    plant, plan = build(case)
    _describe(case, plant, plan)
    _assume_well_posed(plant, plan)
    _assume_well_posed(plant, _replace(plan, cancellation="laplace"))
    try:
        res = stable_inversion(plant, plan)
    except FlexoptError as exc:  # a typed refusal is a truthful answer
        event(f"refused: {type(exc).__name__}")
        _seen_slow.append(case)
        return
    lossy = EPS * torque_amplification(res) > 1e-8
    assert res.status is (Status.INACCURATE if lossy else Status.OPTIMAL)
    assert np.all(np.isfinite(res.coefficients))
    check_boundary_conditions(res)
    check_residual(res)
    check_tracking(case, plant, res, resolve_real_poles=True, sim_points_max=SLOW_SIM_POINTS_MAX)
    lap = stable_inversion(plant, _replace(plan, cancellation="laplace"))
    check_boundary_conditions(lap)
    check_residual(lap)
    _seen_slow.append(case)


def test_slow_zeros_are_solved_within_tolerance_or_refused():
    """Plants with every zero in [0.5, 3]: the main property's checks (see SLOW_ZERO_RANGE), a typed
    refusal allowed; the example that failed on the unresolved grid is always run."""
    _seen_slow.clear()
    with library_constants_ignored():
        _property_slow_zeros()
    assert len(_seen_slow) >= N_SLOW_EXAMPLES


# --------------------------------------------------------------------------- package bugs found (strict xfail)
#: zeros 1, 1.1, 0.969 +- 0.247j, +-1j (a cluster at |z| = 1) over (s + 1)^5 s^2, tf = 4 s: the
#: first failure of the property at 1e-4 |yf| (2.6e-4 |yf| drift after tf, 4.7e-6 |yf| on [0, tf])
_CLUSTER = dict(rhp_real=[1.0, 1.1], rhp_complex=[(0.9689124217106447, 0.24740395925452294)], imag=[1.0],
                lhp_real=[], lhp_complex=[], modes=[], real_poles=[1.0] * 5, gain=1.0, rel_degree=1, tf=4.0,
                yf=1.0, extra_initial=0, n_final=1, extra_p=0)


def test_bug_clustered_zeros_are_not_refined():
    import mpmath

    plant, _ = build(_CLUSTER)
    with mpmath.workdps(50):
        exact = np.array([complex(r) for r in mpmath.polyroots([mpmath.mpf(float(v)) for v in plant.num[::-1]],
                                                               maxsteps=200, extraprec=200, asc=True)])
    err = max(float(np.min(np.abs(exact - z))) / abs(z) for z in plant.zeros)
    assert err <= 1e3 * EPS, err


#: five zeros within 0.14 % of |z| = 1 (+-1, +-1.00136, +-1j) and a pair at 14.8 +- 72j: the terms of
#: the torque's closed form are 2e11 x its peak (eps * amp = 5e-5: ~4 digits), status OPTIMAL, cond 2.4e5
_MEANINGLESS = dict(rhp_real=[1.0, 1.0013592926915942], rhp_complex=[(14.840399704281207, 72.01931243618762)],
                    imag=[1.0], lhp_real=[-1.0, -1.0013592926915942], lhp_complex=[],
                    modes=[(192.20584626081566, 0.0), (192.20584626081566, 0.0)],
                    real_poles=[2.727607403233104, 299.99999999999983, 3.1684561083243272, 17.752602993830266,
                                300.0000000000001], gain=-1.0, rel_degree=3, tf=4.04231566293649,
                    yf=-1.1885022274370185, extra_initial=0, n_final=4, extra_p=0)


def test_bug_status_ignores_torque_cancellation():
    plant, plan = build(_MEANINGLESS)
    res = stable_inversion(plant, plan)
    assert res.status is not Status.OPTIMAL or EPS * torque_amplification(res) <= 1e-8
