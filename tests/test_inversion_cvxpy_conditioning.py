"""The CVXPY backend on badly scaled inversion programs (slow zeros): preconditioned, it is exact.

``min ||R c + r||^2  s.t.  A c = b`` is posed to CVXPY/Clarabel in the variable ``y`` of
``c = P y`` (``flexopt.inversion.backends.qr_precondition``; the objective and constraints are the
same, on the same ``c``). Measured before/after on random plants generated as in
tests/test_hardening_properties.py (both cancellation forms, ``cond(A_eq) <= 1e9``, agreement
tolerance <= 1e-4), torque error relative to the peak against a 150-digit solution of the same
float program; counts are Clarabel's optimal / optimal_inaccurate / failed:

=====================================  ====  ======================  =====================
plants                                 N     raw (before)            preconditioned
=====================================  ====  ======================  =====================
a zero in [0.5, 3], others [0.5, 100]  100   85 / 15 / 0, max 312    100 / 0 / 0, 6.9e-10
(same, other seed)                     300   238 / 61 / 1, max 51    300 / 0 / 0, 9.2e-8
zeros in [3, 100] (the property's)     100   78 / 22 / 0, 2.6e-8     100 / 0 / 0, 2.9e-8
(same, other seed)                     300   237 / 63 / 0, max 1.4   300 / 0 / 0, 8.9e-9
zeros in [0.5, 100]                    300   242 / 58 / 0, max 49    300 / 0 / 0, 9.3e-7
=====================================  ====  ======================  =====================

("max" = the largest error among the answers Clarabel called optimal; its optimal_inaccurate
answers were up to 112 x the peak off before.) The same numbers with OPENBLAS_NUM_THREADS=1
and 2. OSQP (``options={"solver": "OSQP"}``, eps 1e-12), on the first 40 of the first and third
rows: raw 26 / 3 / 11 and 34 / 1 / 5 with "optimal" answers up to 26 x off; preconditioned
33 / 0 / 7 and 37 / 1 / 2, "optimal" within 7.4e-8.

On these plants the analytic backend itself (null-space method on the raw data) was up to
4.8e-4 off the 150-digit solution (7.9e-5 on ``_SLOW_64`` below), more than the property's
agreement tolerance on 5 of the 1100; it now also works in ``y`` with one refinement step
(7.4e-7 at most). The casadi backend (IPOPT) is posed in ``y`` as well: raw, it answered
Solve_Succeeded up to 51 x the peak off on 30 of the 1100 beyond the agreement tolerance;
preconditioned, 1100 / 0 / 0 within 5.0e-7 (table in ``_casadi``'s docstring). The plants below were each answered "optimal" by raw Clarabel with the torque
1.1 ... 312 x the peak off.
"""

from __future__ import annotations

import numpy as np
import pytest

from flexopt.inversion import stable_inversion
from flexopt.inversion.backends import EqualityQP, compress, qr_precondition, solve_qp
from flexopt.status import Status
from flexopt.studies.analytic_vs_optimized import exact_kkt_solution_qp

from test_hardening_properties import _replace, build

#: raw Clarabel "optimal", torque 312 x the peak off; the analytic backend 7.9e-5 off
_SLOW_64 = dict(rhp_real=[2.185443422559363, 42.504855984785586],
                rhp_complex=[(0.23151488706614612, 1.0239820254178447)], imag=[], lhp_real=[-29.21493760756293],
                lhp_complex=[(-13.913508604620606, 19.139904304522304)],
                modes=[(3.836764340132708, 0.0), (83.85321896864049, 0.0)],
                real_poles=[7.382994411755876, 3.1569784839234085, 227.4357041996568, 21.057713306725024],
                gain=0.04814495347757093, rel_degree=3, tf=3.861953280134728, yf=-2.0351236717788668,
                extra_initial=2, n_final=6, extra_p=1)
#: raw "optimal", 26 x off
_SLOW_24 = dict(rhp_real=[2.913754836401895], rhp_complex=[(0.5410779376549094, 0.32969574025802884)], imag=[],
                lhp_real=[-2.913754836401895], lhp_complex=[], modes=[(21.35728972747448, 0.0)],
                real_poles=[5.137035993435048, 27.723940250527328, 97.98381749237969], gain=0.12814048481901297,
                rel_degree=3, tf=6.4881363571164465, yf=0.0045949839781477325, extra_initial=1, n_final=1, extra_p=4)
#: raw "optimal", 1.1 x off; preconditioned with Clarabel's own equilibration: NumericalError at iteration 1
_SLOW_69 = dict(rhp_real=[0.6009252178271718, 3.904920581570999],
                rhp_complex=[(1.2949669772165304, 1.4636344926545186)], imag=[], lhp_real=[-5.710179841619293],
                lhp_complex=[(-12.678787561967612, 16.37709138018772)], modes=[],
                real_poles=[19.63286594199409, 195.5508586294532, 267.1329921428911, 17.07497435609253,
                            22.741706024706584, 124.7795210038453, 28.6841278282788, 22.495214833702978],
                gain=-941.8533763686386, rel_degree=3, tf=7.196854679200848, yf=0.018924247476150503,
                extra_initial=0, n_final=5, extra_p=1)
#: raw "optimal", 12 x off; preconditioned with Clarabel's equilibration: optimal_inaccurate, 0.11 x off
_SLOW_131 = dict(rhp_real=[0.9907716050160587, 9.522452082827833],
                 rhp_complex=[(27.705524944696645, 16.723484654043215)], imag=[],
                 lhp_real=[-20.425417553895407, -13.534922618034507],
                 lhp_complex=[(-3.586598423304603, 5.828255093032346)],
                 modes=[(19.712418002030674, 0.0), (171.9981025455375, 0.23098785174575606)],
                 real_poles=[1.537781771377146, 6.821326746859986, 8.557674912831576], gain=0.005043244071223015,
                 rel_degree=1, tf=4.65520575567753, yf=-0.0011637035119260132, extra_initial=2, n_final=6, extra_p=1)
#: zeros in the property's range [3, 100]: raw "optimal", 1.4 x off; the analytic backend 1.6e-5 off
_NORM_188 = dict(rhp_real=[], rhp_complex=[(17.017840577440264, 24.85757415434839)], imag=[3.229456322577757],
                 lhp_real=[], lhp_complex=[], modes=[(141.4876964254461, 0.0), (41.3790225919082, 0.2730344282414979)],
                 real_poles=[], gain=134.13744877339494, rel_degree=1, tf=1.4967120277202377, yf=437.35338144004277,
                 extra_initial=3, n_final=4, extra_p=4)

#: raw IPOPT (casadi backend) Solve_Succeeded, 51 x off; preconditioned 1.6e-10
_SLOW_197 = dict(rhp_real=[0.7867538260938042], rhp_complex=[(10.71176326276587, 9.96741751294199)],
                 imag=[2.7703102787664786], lhp_real=[], lhp_complex=[],
                 modes=[(3.3435582114572546, 0.2801216125540475), (4.114451666153487, 0.0)], real_poles=[],
                 gain=-0.001732827016597322, rel_degree=1, tf=6.544780874664672, yf=-0.014697837659447337,
                 extra_initial=1, n_final=4, extra_p=4)
#: raw IPOPT Solve_Succeeded, 47 x off; preconditioned 3.5e-9; the analytic backend 1.9e-4 off
_WIDE_126 = dict(rhp_real=[24.51782618504261], rhp_complex=[(2.088930409655324, 6.585176560948008)],
                 imag=[1.416082163496666], lhp_real=[-24.51782618504261],
                 lhp_complex=[(-82.47273230728106, 28.76046446338336)], modes=[(86.17137916520778, 0.0)],
                 real_poles=[2.8466391065623107, 132.273898958458, 13.655480529643885, 3.1278329720495814,
                             92.23170886125064, 49.19050303906256],
                 gain=0.002638684540776829, rel_degree=2, tf=2.8803976337888884, yf=-2.4787145616112047,
                 extra_initial=1, n_final=5, extra_p=4)
#: raw IPOPT Solve_Succeeded, 4.7 x off; preconditioned 7.8e-10
_SLOW_31 = dict(rhp_real=[56.93301589199728, 0.8142210936922241], rhp_complex=[], imag=[1.1618828609076266],
                lhp_real=[-10.424309330579076], lhp_complex=[(-4.215131178738891, 2.013452176791507)],
                modes=[(41.657684128643034, 0.49301317268819134)],
                real_poles=[1.2910254105282697, 37.29233685360851, 230.13021169337804, 229.2507721194031,
                            50.221230304531716],
                gain=0.17677803212363716, rel_degree=2, tf=4.941409134442754, yf=0.5908104714902525,
                extra_initial=2, n_final=4, extra_p=3)

CASES = {"slow_64": _SLOW_64, "slow_24": _SLOW_24, "slow_69": _SLOW_69, "slow_131": _SLOW_131, "norm_188": _NORM_188}
#: torque error / peak against the 150-digit solution (measured: <= 8.9e-9 on these five)
EXACT_TOL = 1e-7
#: the casadi backend's regression plants: CASES (raw IPOPT 3e-7 ... 26 x off on them: slow_24 26 x,
#: norm_188 1.4 x) and three more (raw 4.7 ... 51 x off); preconditioned <= 6.7e-9 on all eight
CASADI_CASES = {**CASES, "slow_197": _SLOW_197, "wide_126": _WIDE_126, "slow_31": _SLOW_31}


def _program(case):
    plant, plan = build(case)
    return stable_inversion(plant, _replace(plan, cancellation="laplace"))


def _qp(res):
    prog = res.program
    R, r = prog.energy_operator
    return compress(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq))


def _exact(qp, dps=150):
    """The KKT point of the float program, solved with ``dps`` digits (mpmath LU of the KKT matrix)."""
    return exact_kkt_solution_qp(qp, dps)


def _torque_error(res, c):
    """max |tau(c) - tau(res)| / peak over [0, tf)."""
    t = np.linspace(0.0, np.nextafter(res.tf, 0), 2001)
    return float(np.max(np.abs(res.program.torque(c, t) - res.torque(t))) / res.peak_torque)


def _difference(res, c1, c2):
    """max |tau(c1) - tau(c2)| / peak of ``res`` over [0, tf)."""
    t = np.linspace(0.0, np.nextafter(res.tf, 0), 2001)
    return float(np.max(np.abs(res.program.torque(c1, t) - res.program.torque(c2, t))) / res.peak_torque)


@pytest.mark.parametrize("solver", ["CLARABEL", "OSQP"])
@pytest.mark.parametrize("name", list(CASES))
def test_cvxpy_is_optimal_and_exact_on_badly_scaled_programs(name, solver):
    ref = _program(CASES[name])  # analytic: only for the program and the peak torque
    qp = _qp(ref)
    exact = _exact(qp)
    sol = solve_qp(qp, "cvxpy", {"solver": solver})
    assert sol.status is Status.OPTIMAL, sol.backend_status
    err = _difference(ref, sol.c, exact)
    assert err <= EXACT_TOL, err
    assert np.max(np.abs(qp.A @ sol.c - qp.b)) <= 1e-12 * max(1.0, np.max(np.abs(qp.b)))


@pytest.mark.parametrize("name", list(CASADI_CASES))
def test_casadi_is_optimal_and_exact_on_badly_scaled_programs(name):
    """IPOPT in the preconditioned variable (``_casadi``); raw it said Solve_Succeeded up to 51 x off."""
    ref = _program(CASADI_CASES[name])
    qp = _qp(ref)
    sol = solve_qp(qp, "casadi")
    assert sol.status is Status.OPTIMAL, sol.backend_status
    err = _difference(ref, sol.c, _exact(qp))
    assert err <= EXACT_TOL, err
    assert np.max(np.abs(qp.A @ sol.c - qp.b)) <= 1e-12 * max(1.0, np.max(np.abs(qp.b)))


def test_casadi_precondition_can_be_turned_off():
    rng = np.random.default_rng(0)
    qp = EqualityQP(R=rng.normal(size=(8, 5)), r=rng.normal(size=8), A=rng.normal(size=(2, 5)), b=rng.normal(size=2))
    ref = solve_qp(qp, "analytic").c
    for opts in ({}, {"precondition": False}, {"precondition": True, "ipopt": {"tol": 1e-10}}):
        sol = solve_qp(qp, "casadi", opts)
        assert sol.status is Status.OPTIMAL, (opts, sol.backend_status)
        assert np.allclose(sol.c, ref, rtol=1e-6, atol=1e-8), opts


@pytest.mark.parametrize("name", ["slow_64", "norm_188"])
def test_stable_inversion_cvxpy_agrees_with_exact_through_the_public_api(name):
    plant, plan = build(CASES[name])
    plan = _replace(plan, cancellation="laplace")
    res = stable_inversion(plant, plan, "cvxpy")
    assert res.status is Status.OPTIMAL and res.backend_status == "optimal"
    err = _torque_error(res, _exact(_qp(res)))  # res.torque is the CVXPY torque here
    assert err <= EXACT_TOL, err


@pytest.mark.parametrize("name", ["slow_64", "norm_188", "wide_126"])
def test_analytic_backend_keeps_its_digits_on_slow_zero_plants(name):
    """Formerly a strict xfail: the raw null-space method was 7.9e-5 (slow_64), 1.6e-5 (norm_188) and
    1.9e-4 (wide_126) x the peak off the 150-digit solution, beyond the property's agreement
    tolerance on slow_64; preconditioned with one refinement step 5.9e-11, 2.2e-8, 1.2e-8."""
    ref = _program(CASADI_CASES[name])  # analytic (default method), preconditioned
    assert ref.status is Status.OPTIMAL
    assert _torque_error(ref, _exact(_qp(ref))) <= EXACT_TOL


def test_analytic_raw_null_space_method_is_still_available_and_loses_digits():
    """``precondition=False`` reproduces the old answer (7.9e-5 off on slow_64)."""
    ref = _program(_SLOW_64)
    prog = ref.program
    R, r = prog.energy_operator
    raw = solve_qp(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq), "analytic", {"precondition": False})
    assert raw.status is Status.OPTIMAL
    assert raw.info["condition_number"] == pytest.approx(ref.condition_number, rel=1e-6)
    assert _difference(ref, raw.c, _exact(_qp(ref))) > 1e-6


def test_preconditioned_data_are_well_scaled():
    """The substituted matrices have singular values near one where the raw ones span decades."""
    qp = _qp(_program(_SLOW_64))
    P, s, w = qr_precondition(qp)
    raw = np.linalg.svd(np.vstack([qp.R / np.linalg.norm(qp.R, 2), qp.A]), compute_uv=False)
    pre = np.linalg.svd(np.vstack([qp.R @ P / s, (qp.A @ P) / w[:, None]]), compute_uv=False)
    assert raw[0] / raw[-1] > 1e9
    assert pre[0] / pre[-1] < 10.0
    assert np.all(np.isfinite(P)) and np.linalg.cond(P) < 1e15  # invertible: the same c for every y


def test_rank_deficient_program_falls_back_to_column_scaling_and_solves():
    """R = 0 and one constraint: [R; A] has rank 1, any c with A c = b is optimal."""
    qp = EqualityQP(R=np.zeros((4, 3)), r=np.zeros(4), A=np.array([[1.0, 2.0, 3.0]]), b=np.array([2.0]))
    P, _, _ = qr_precondition(qp)
    assert np.count_nonzero(P - np.diag(np.diag(P))) == 0  # diagonal: the column-norm fallback
    sol = solve_qp(qp, "cvxpy")
    assert sol.status.ok and abs((qp.A @ sol.c)[0] - 2.0) <= 1e-9


def test_precondition_can_be_turned_off():
    rng = np.random.default_rng(0)
    qp = EqualityQP(R=rng.normal(size=(8, 5)), r=rng.normal(size=8), A=rng.normal(size=(2, 5)), b=rng.normal(size=2))
    ref = solve_qp(qp, "analytic").c
    for opts in ({}, {"precondition": False}):
        sol = solve_qp(qp, "cvxpy", opts)
        assert sol.status is Status.OPTIMAL, (opts, sol.backend_status)
        assert np.allclose(sol.c, ref, rtol=1e-6, atol=1e-8), opts
