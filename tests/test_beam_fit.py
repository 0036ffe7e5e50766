"""The fit of a uniform beam to eq. (17) (:mod:`flexopt.studies.beam_fit`): targets from the printed
coefficients, every reported pole/zero recomputed by an independent route, the all-targets optimum
against its closed form, the poles fit exact to the solver's tolerance, and the written files."""

import json
import math

import numpy as np
import pytest
import scipy.linalg as sl

from flexopt.arm import IST_ARM, FlexibleArm
from flexopt.errors import InvalidInputError
from flexopt.studies import beam_fit as bf

EPS = np.finfo(float).eps
N_STARTS = 4  # the first four of the study's seeded starts: each fit reaches its best among them


@pytest.fixture(scope="module")
def res():
    return bf.beam_fit(n_starts=N_STARTS, seed=0, progress=False)


# ------------------------------------------------------------------------------ targets and starts
def test_targets_are_the_roots_of_the_printed_coefficients():
    """Quadratic formula in lambda = s^2 on the printed numbers (no np.roots); the rigid gain N(0)/(D/s^2)(0)."""
    t = bf.eq17_targets().values
    a, c = 56780.0, 1.307e8  # lambda^2 + a lambda + c
    lam_p = np.array([(a - math.sqrt(a * a - 4 * c)) / 2, (a + math.sqrt(a * a - 4 * c)) / 2])
    n2, n1, n0 = 92.5, -4.924e6, 1.163e10
    disc = math.sqrt(n1 * n1 - 4 * n2 * n0)
    lam_z = np.array([(-n1 - disc) / (2 * n2), (-n1 + disc) / (2 * n2)])
    expected = np.concatenate([np.sqrt(lam_p), np.sqrt(lam_z), [n0 / c]])
    # both routes are a few flops on well-separated roots (discriminants far from 0): 1e-12 is
    # ~1e4 unit round-offs
    np.testing.assert_allclose(t, expected, rtol=1e-12)
    # the printed zeros of eq. (17), as the paper's text gives them (49.8 and 225.3 rad/s)
    assert round(t[2], 1) == 49.8 and round(t[3], 1) == 225.3


def test_starts_are_seeded_nested_and_in_range():
    s4, s8 = bf.draw_starts(4, seed=3), bf.draw_starts(8, seed=3)
    assert s8[:4] == s4 and s4[0] == IST_ARM
    for s in s8[1:]:
        for f in (s.ei / IST_ARM.ei, s.rho_a / IST_ARM.rho_a, s.hub_inertia / IST_ARM.hub_inertia,
                  s.tip_mass / bf.TIP_MASS_REF):
            assert bf.START_RANGE[0] <= f <= bf.START_RANGE[1]


@pytest.mark.parametrize("kwargs, field", [({"n_starts": 0}, "n_starts"), ({"fits": ["zeros"]}, "fits"),
                                           ({"elements": 0}, "elements")])
def test_bad_inputs_name_their_field(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        bf.beam_fit(**{"n_starts": 1, **kwargs})


# ------------------------------------------------------------------------------ independent routes
def _tip_gain(arm, s):
    """Torque -> tip transfer function at a real s > 0: c (s^2 M + K)^-1 b (a symmetric definite solve)."""
    cq = arm.C[0, arm.n_q:]
    return cq @ np.linalg.solve(s * s * arm.M + arm.K, np.eye(arm.n_q)[:, 0])


def _check_model_values(p, model):
    """Poles by a Sturm count, zeros by a sign change of the transfer function, the gain in closed form.

    delta = 1e-7 relative: the computed poles and zeros carry round-off of about
    eps (omega_max / omega)^2 (omega_max the elements' highest mode, ~1e5 rad/s), at most ~1e-9 here;
    the LDL^T inertia and the solve are backward stable, so 100x that is a safe bracket.
    """
    arm = FlexibleArm(p, elements=16)
    delta = 1e-7
    for i, w in enumerate(model[:2]):  # omega_i: exactly i eigenvalues of (K, M) below (w(1-d))^2 (the rigid 0 too)
        below = [int(np.sum(sl.ldl(arm.K - (w * (1 + e)) ** 2 * arm.M)[1].diagonal() < 0)) for e in (-delta, delta)]
        assert below == [i + 1, i + 2], (p, i, below)
    z1, z2 = model[2:4]
    for z in (z1, z2):
        assert np.sign(_tip_gain(arm, z * (1 - delta))) != np.sign(_tip_gain(arm, z * (1 + delta))), (p, z)
    # z1 is the smallest positive real zero and z2 the next: G(s) keeps its sign in between
    # (G ~ g / s^2 > 0 near 0; a 300-point geometric grid)
    for lo, hi, sign in ((1.0, z1, 1.0), (z1, z2, -1.0)):
        grid = np.geomspace(lo * (1 + 1e-3), hi * (1 - 1e-3), 300)
        assert all(np.sign(_tip_gain(arm, s)) == sign for s in grid), (p, lo, hi)
    r, L = p.hub_radius, p.link_length
    j0 = p.hub_inertia + p.rho_a * ((r + L) ** 3 - r**3) / 3 + p.tip_mass * (r + L) ** 2
    assert model[4] == pytest.approx((r + L) / j0, rel=1e-12)  # Gauss quadrature is exact for these moments


@pytest.mark.parametrize("fit", list(bf.FITS))
def test_reported_poles_zeros_and_gain_are_those_of_the_returned_parameters(res, fit):
    for s in res.fits[fit].starts:
        _check_model_values(s.params, s.model)
        np.testing.assert_array_equal(s.rel_errors, s.model / res.targets.values - 1.0)


def test_stated_poles_only_member_has_the_printed_poles_and_the_zeros_97_and_556():
    """The member stated beforehand (EI 0.339, rhoA 0.0471, I_H 3.33e-3, 0.47 g), independent of the fit:
    its values carry 3 digits (relative 1.5e-3 on rhoA), so its poles match to ~1e-3 and 97, 556 to 1%."""
    p = IST_ARM.replace(ei=0.339, rho_a=0.0471, hub_inertia=3.33e-3, tip_mass=0.47e-3)
    m = bf.model_targets(p)
    t = bf.eq17_targets().values
    np.testing.assert_allclose(m[[0, 1, 4]], t[[0, 1, 4]], rtol=3e-3)
    np.testing.assert_allclose(m[2:4], [97.0, 556.0], rtol=1e-2)


# ------------------------------------------------------------------------------ the all-targets fit
def _corner():
    """Closed form of the fit on I_H = its lower bound, m_tip = 0: there every frequency is
    a_i sqrt(EI/rhoA) and the gain ~ 1/rhoA, so the best log scale is the mean log ratio."""
    p1 = IST_ARM.replace(ei=1.0, rho_a=1.0, hub_inertia=bf._LOWER[2] * bf.HUB_INERTIA_REF, tip_mass=0.0)
    u = bf.model_targets(p1)[:4] / bf.eq17_targets().values[:4]
    log_c = -np.mean(np.log(u))
    return np.exp(log_c) * u - 1.0, 0.5 * np.sum((np.log(u) + log_c) ** 2)


def test_all_targets_fit_ends_on_the_empty_hub_corner_and_its_closed_form(res):
    best = res.fits["all"].best
    assert best.active.get("hub_inertia") == "lower" and best.params.tip_mass <= 1e-9
    errors, cost = _corner()
    # The solver sees the cost only through the residuals' round-off eps_r ~ eps (omega_max/omega_1)^2
    # (x10 for safety): near the optimum a step that moves the log ratios by d lowers the cost by
    # ~d^2, invisible once d^2 < |r| eps_r. So the fit can stop sqrt(|r| eps_r) (~2e-5) from the
    # closed form in each log ratio (3x that allowed), and its cost |r| eps_r above it.
    w_max = FlexibleArm(best.params, elements=16).natural_frequencies()[-1]
    eps_r = 10 * EPS * (w_max / best.model[0]) ** 2
    r_norm = np.linalg.norm(best.log_ratios)
    np.testing.assert_allclose(best.log_ratios[:4], np.log1p(errors), rtol=0, atol=3 * math.sqrt(r_norm * eps_r))
    assert cost - r_norm * eps_r <= best.cost <= cost + 3 * r_norm * eps_r
    assert abs(best.log_ratios[4]) <= 3 * math.sqrt(r_norm * eps_r)  # the rigid gain is matched


def test_the_corner_is_a_minimum_in_hub_inertia_and_tip_mass(res):
    """KKT sign at the lower bounds: raising I_H or m_tip from the best point (EI, rhoA at their
    optimum) raises the cost. Steps of 1e-2 in the scaled variables (1% of the preset's hub
    inertia, 10 mg) move the cost by >1e-6, far above its round-off (~1e-10 x the residuals)."""
    best = res.fits["all"].best
    goal = np.log(res.targets.values)

    def cost(x):
        return 0.5 * np.sum((np.log(bf.model_targets(bf._to_params(x))) - goal) ** 2)

    c0 = cost(best.x)
    for i in (2, 3):
        x = best.x.copy()
        x[i] += 1e-2
        assert cost(x) - c0 > 1e-6, bf.PARAMETERS[i]


def test_all_targets_fit_cannot_bring_every_pole_and_zero_below_5_percent(res):
    """The claim: a uniform beam cannot carry eq. (17). The largest error at the best fit is ~19%
    and the smallest ~11% (closed form, previous test), so 5% holds with a factor 2 margin on each
    target, enough to survive a different element count or error measure (the minimax split at the
    corner still leaves 17%)."""
    fit = res.fits["all"]
    assert np.max(np.abs(fit.best.rel_errors[:4])) > 0.05
    for s in fit.starts:  # no start did better than the best (the best is the minimum over starts)
        assert np.max(np.abs(s.rel_errors[:4])) > 0.05
    errors, _ = _corner()
    assert np.all(np.abs(errors) > 0.05)


# ------------------------------------------------------------------------------ the poles fit
def test_poles_fit_is_exact_to_the_solver_tolerance(res):
    """Bound: the solver stops (status 3) on a step below xtol (xtol + |x|); the residual left is at
    most |J| times that step (J recomputed here by central differences) plus the frequencies'
    round-off eps (omega_max / omega)^2."""
    fit = res.fits["poles"]
    best = fit.best
    assert best.status == 3
    idx = [bf.TARGET_NAMES.index(t) for t in fit.targets]
    goal = np.log(res.targets.values[idx])

    def r(x):
        return np.log(bf.model_targets(bf._to_params(x))[idx]) - goal

    h = 1e-4
    J = np.column_stack([(r(best.x + h * e) - r(best.x - h * e)) / (2 * h) for e in np.eye(4)])
    xtol = bf.SOLVER_OPTIONS["xtol"]
    w_max = FlexibleArm(best.params, elements=16).natural_frequencies()[-1]
    floor = 10 * EPS * (w_max / res.targets.values[0]) ** 2
    bound = np.linalg.norm(J, 2) * xtol * (xtol + np.linalg.norm(best.x)) + floor
    assert bound < 1e-6  # the bound itself is tight: ~1e-7
    assert np.all(np.abs(best.log_ratios[idx]) <= bound), (best.log_ratios[idx], bound)
    np.testing.assert_allclose(best.model[[0, 1]], bf.eq17_targets().values[:2], rtol=bound)


def test_poles_fit_is_a_family_whose_zeros_stay_far_from_the_printed_ones(res):
    """Every exact fit puts zero1 above 1.5x and zero2 above 2x the printed zeros (measured: >= 1.88x and
    >= 2.38x over the study's starts; margins for the starts of other seeds), and the exact fits differ
    (three targets for four parameters): their tip masses spread over more than 0.1 g."""
    fit = res.fits["poles"]
    ex = fit.exact()
    assert len(ex) >= 2
    z = res.targets.values[2:4]
    for s in ex:
        assert s.model[2] > 1.5 * z[0] and s.model[3] > 2.0 * z[1]
    tip = [s.params.tip_mass for s in ex]
    assert max(tip) - min(tip) > 1e-4


# ------------------------------------------------------------------------------ files
def test_files_written_with_the_declared_keys(res, tmp_path):
    from flexopt.reproduce import STUDIES, STUDY_DIRS, STUDY_OUTPUTS

    assert "beam_fit" in STUDIES and STUDY_OUTPUTS["beam_fit"] == bf.OUTPUTS and STUDY_DIRS["beam_fit"] == "model"
    paths = bf.write_beam_fit(res, tmp_path)
    assert [p.name for p in paths] == list(bf.OUTPUTS)
    data = json.loads(paths[1].read_text())
    assert set(data) == {"transfer_function", "targets", "units", "elements", "fixed", "parameters",
                         "parameterisation", "bounds", "starts", "solver", "fits", "conclusion", "wall_time_s"}
    assert set(data["fits"]) == set(bf.FITS) and data["elements"] == 16
    assert data["targets"] == pytest.approx(dict(zip(bf.TARGET_NAMES, res.targets.values)), rel=0)
    for name, fit in res.fits.items():
        d = data["fits"][name]
        assert {"label", "targets", "best_index", "best_cost", "best_params", "best_active_bounds", "best",
                "n_starts", "n_within_of_best_cost", "n_exact", "starts"} <= set(d)
        assert d["best_index"] == fit.best.index and d["best_cost"] == fit.best.cost
        assert len(d["starts"]) == N_STARTS
        for i, t in enumerate(bf.TARGET_NAMES):
            row = d["best"][t]
            assert set(row) == {"target", "model", "rel_error", "log_ratio", "fitted"}
            assert row["model"] == fit.best.model[i] and row["rel_error"] == fit.best.rel_errors[i]
            assert row["fitted"] == (t in fit.targets)
    md = paths[0].read_text()
    for t in bf.TARGET_NAMES:
        assert f"| {t} " in md
    assert "## Conclusion" in md and data["conclusion"] in md
    assert paths[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and paths[2].stat().st_size > 1000
