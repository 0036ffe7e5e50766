"""The N-element arm (``FlexibleArm(params, elements=N, modes=..., damping_ratio=...)``) against
closed forms of the Euler-Bernoulli beam, the Rayleigh-Ritz theory of the finite-element and the
modal-reduction eigenvalues, the energy balance of the nonlinear model and the definition of
modal damping, and independently computed reference values of the continuum beam (high-precision
arithmetic outside the project, quoted at their printed precision)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import eigh
from scipy.optimize import brentq

from flexopt import FlexibleArm, IST_ARM, InvalidInputError, simulate
from flexopt.modal import ModalModel
from flexopt.plant import TransferFunctionPlant

P = IST_ARM
R, L, RHO_A, EI = P.hub_radius, P.link_length, P.rho_a, P.ei

# eq. (17) (the one-element arm): y/tau = (92.5 s^4 - 4.924e6 s^2 + 1.163e10) / (s^2 (s^4 + 56780 s^2 + 1.307e8))
PRINTED_NUM = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]
PRINTED_DEN = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]


def _cantilever_beta_l():
    """The first three roots of cos(x) cosh(x) = -1 (clamped-free Euler-Bernoulli beam), to 1e-15."""
    return np.array([brentq(lambda x: np.cos(x) * np.cosh(x) + 1.0, a, b, xtol=1e-15)
                     for a, b in ((1.0, 2.5), (4.0, 5.5), (7.0, 8.5))])


def _cantilever_frequencies():
    return _cantilever_beta_l() ** 2 * np.sqrt(EI / (RHO_A * L**4))


def _tip_row(arm):
    return arm.output_matrix("eta1")[arm.n_q + 1:]


# ----------------------------------------------------------------- 1. clamped-free beam
def test_cantilever_roots_are_the_published_constants():
    np.testing.assert_allclose(_cantilever_beta_l(), [1.875104, 4.694091, 7.854757], atol=5e-7)  # 6 decimals


@pytest.mark.parametrize("elements", [8, 12, 16])
def test_heavy_hub_gives_clamped_free_frequencies(elements):
    """Hub inertia 1e3 kg m^2 holds the hub nearly still: the elastic frequencies are the cantilever's.

    Two separate errors, each bounded on its own:
    - discretisation: the exactly clamped element model (clamped_frequencies) is a Rayleigh-Ritz
      approximation of the beam, so it lies above the exact frequencies; cubic Hermite elements
      converge as h^4 and N >= 8 is well inside 0.2 %;
    - hub coupling: with a free hub of inertia J0 the frequencies rise above the clamped ones
      (interlacing: constraining theta lowers each elastic eigenvalue). Writing the free-hub problem in
      mass-normalised clamped modes, its secular equation gives, to first order in 1/J0,
      omega_free / omega_clamped - 1 = p_k^2 / (2 J0), p_k = phi_k' m_theta_eta (the mode's
      coupling to the hub); second-order terms are O(sum p_j^2 / J0) = O(1e-5) relative to that.
    """
    arm = FlexibleArm(P.replace(hub_inertia=1e3), elements=elements)
    exact = _cantilever_frequencies()
    clamped = arm.clamped_frequencies()[:3]
    free = arm.natural_frequencies()[:3]
    mu, phi = eigh(arm.K[1:, 1:], arm.M[1:, 1:])
    p = phi[:, :3].T @ arm.M[1:, 0]
    first_order = p**2 / (2.0 * arm.M[0, 0])
    np.testing.assert_allclose(free / clamped - 1.0, first_order, rtol=1e-2)
    assert np.all(first_order < 3e-6)  # the coupling is far below the 0.2 % tolerance
    assert np.all(clamped >= exact * (1 - 1e-13))  # Ritz: from above
    np.testing.assert_allclose(clamped, exact, rtol=2e-3)
    np.testing.assert_allclose(free, exact, rtol=2e-3)
    if elements >= 12:  # the independently reported precision for 12 elements
        np.testing.assert_allclose(free, exact, rtol=1.3e-4)


def test_clamped_frequencies_converge_at_fourth_order():
    """Cubic Hermite elements: eigenvalue error O(h^{2(p+1-m)}) = O(h^4) (p = 3, m = 2); halving h
    divides the error by 16 (log2 ratio 4, pre-asymptotic effects a few per cent at N = 8)."""
    exact = _cantilever_frequencies()
    err = [FlexibleArm(elements=n).clamped_frequencies()[:3] / exact - 1.0 for n in (8, 16)]
    rate = np.log2(err[0] / err[1])
    assert np.all((rate > 3.8) & (rate < 4.2)), rate


# ----------------------------------------------------------------- 2. mesh doubling
def test_mesh_doubling_never_raises_a_frequency_and_converges():
    """Halving the elements gives nested trial spaces (each Hermite cubic on h is one on h/2), so by
    Courant-Fischer no eigenvalue of the free-hub model can rise; only round-off is allowed."""
    freqs = {n: FlexibleArm(elements=n).natural_frequencies() for n in (1, 2, 4, 8, 16, 32)}
    for n in (1, 2, 4, 8, 16):
        coarse, fine = freqs[n], freqs[2 * n]
        assert coarse.size == 2 * n and fine.size == 4 * n
        assert np.all(fine[:coarse.size] <= coarse * (1 + 1e-12)), n
    change = 1.0 - freqs[32][:4] / freqs[16][:4]
    assert np.all(change[:3] < 1e-4) and change[3] < 5e-4, change


def _assert_printed(got, printed, decimals):
    """``got`` rounds to the printed values (half a unit in the last place, plus round-off)."""
    np.testing.assert_allclose(got, printed, rtol=0, atol=0.5 * 10.0**-decimals + 1e-9)


def test_frequencies_and_zeros_match_the_continuum_beam_reference():
    """16 and 32 elements against independently computed values (IST preset, hub free), to the
    digits printed there; one element gives eq. (17)'s frequencies."""
    _assert_printed(FlexibleArm(elements=1).natural_frequencies(), [49.034, 233.175], 3)
    arm16 = FlexibleArm(elements=16)
    _assert_printed(arm16.natural_frequencies()[:6], [48.866, 152.507, 381.026, 731.216, 1201.004, 1789.886], 3)
    _assert_printed(FlexibleArm(elements=32).natural_frequencies()[:5],
                    [48.866, 152.507, 381.011, 731.113, 1200.546], 3)
    z = arm16.zeros("tip")
    real = z.real[np.abs(z.imag) <= 1e-9 * np.abs(z)]  # undamped: +-pairs (the large ones complex)
    rhp = np.sort(real[real > 0])
    np.testing.assert_allclose(np.sort(-real[real < 0]), rhp, rtol=1e-12)
    _assert_printed(rhp[:3], [53.95, 308.97, 789.66], 2)


# ----------------------------------------------------------------- 3. one element; N-element matrices
def test_one_element_two_modes_is_the_two_mode_model():
    base = FlexibleArm(P)
    for same in (FlexibleArm(P, elements=1, modes=2, damping_ratio=0.0),
                 FlexibleArm(P, elements=1, damping_ratio=[0, 0])):
        assert same.n_e == 2 and same.Cd is None
        for name in ("M", "K", "G", "A", "B", "C", "D"):
            np.testing.assert_array_equal(getattr(same, name), getattr(base, name), err_msg=name)
        num, den = same.tf_coefficients("tip")
        for got, printed in zip(np.concatenate([num, den]), PRINTED_NUM + PRINTED_DEN):
            if printed == 0.0:
                assert got == 0.0
            else:
                assert got == pytest.approx(printed, rel=1e-3)  # eq. (17)'s 4 significant digits


@pytest.mark.parametrize("elements", [1, 3, 7])
def test_element_matrices_reproduce_exact_integrals(elements):
    """Closed forms any N must meet: Hermite cubics hold every clamped cubic field exactly, and
    8-point Gauss quadrature integrates the polynomial integrands exactly.

    - static tip flexibility of a clamped-free beam, L^3/(3 EI) (the exact deflection is cubic);
    - for w(x) = x^2 (nodes w_k = x_k^2, psi_k = -L w'(x_k) = -2 L x_k): rho_a int w^2,
      rho_a int (r + x) w, EI int w''^2 and int rho_a ((r+L)^2 - (r+x)^2)/2 w'^2;
      for w(x) = x^3 the same mass and geometric integrals (degree 6) and EI int w''^2 = 12 EI L^3;
    - J0 = I_H + rho_a ((r+L)^3 - r^3)/3.
    """
    arm = FlexibleArm(P, elements=elements)
    xk = np.arange(elements, 0, -1) * (L / elements)  # node positions, tip node first

    def nodal(w, dw):
        v = np.zeros(arm.n_e)
        v[0::2], v[1::2] = w(xk), -L * dw(xk)
        return v

    v2 = nodal(lambda x: x**2, lambda x: 2 * x)
    v3 = nodal(lambda x: x**3, lambda x: 3 * x**2)
    flex = np.linalg.solve(arm.K[1:, 1:], np.eye(arm.n_e)[:, 0])[0]
    assert flex == pytest.approx(L**3 / (3 * EI), rel=1e-12)
    assert v2 @ arm.M[1:, 1:] @ v2 == pytest.approx(RHO_A * L**5 / 5, rel=1e-12)
    assert arm.M[0, 1:] @ v2 == pytest.approx(RHO_A * (R * L**3 / 3 + L**4 / 4), rel=1e-12)
    assert v2 @ arm.K[1:, 1:] @ v2 == pytest.approx(4 * EI * L, rel=1e-12)
    assert v3 @ arm.K[1:, 1:] @ v3 == pytest.approx(12 * EI * L**3, rel=1e-12)
    # degree-6 integrands: these need the quadrature's full exactness
    assert v3 @ arm.M[1:, 1:] @ v3 == pytest.approx(RHO_A * L**7 / 7, rel=1e-12)
    g3_exact = 4.5 * RHO_A * ((R + L) ** 2 * L**5 / 5 - (R**2 * L**5 / 5 + R * L**6 / 3 + L**7 / 7))
    assert v3 @ arm.G @ v3 == pytest.approx(g3_exact, rel=1e-12)
    g_exact = 2 * RHO_A * ((R + L) ** 2 * L**3 / 3 - (R**2 * L**3 / 3 + R * L**4 / 2 + L**5 / 5))
    assert v2 @ arm.G @ v2 == pytest.approx(g_exact, rel=1e-12)
    assert arm.rigid_inertia == pytest.approx(P.hub_inertia + RHO_A * ((R + L) ** 3 - R**3) / 3, rel=1e-12)
    assert arm.state_names[:2] == ("theta_dot", "eta1_dot") and arm.state_names[arm.n_q + 1] == "eta1"


# ----------------------------------------------------------------- 4. energy
def _deformed_spinning_state(arm, spin=5.0, tip=0.01):
    """A rotating state with the first two cantilever shapes in the deformation and the rate."""
    _, shapes = eigh(arm.K[1:, 1:], arm.M[1:, 1:])
    c = _tip_row(arm)
    s1 = shapes[:, 0] / (c @ shapes[:, 0])
    s2 = shapes[:, 1] / np.max(np.abs(shapes[:, 1]))
    x = np.zeros(arm.n_x)
    x[0] = spin
    x[1:arm.n_q] = 0.3 * s1
    x[arm.n_q + 1:] = tip * s1 + 0.2 * tip * s2
    return x


@pytest.mark.parametrize("kw", [dict(elements=3), dict(elements=4, modes=3)], ids=["N3-full", "N4-modes3"])
def test_undamped_nonlinear_model_conserves_energy(kw):
    """tau = 0, no damping: E is a first integral. DOP853 at rtol 1e-10 keeps the state's relative
    error per step below ~rtol; E is a smooth function of the state, so over a few thousand steps the
    drift stays below 100 rtol = 1e-8 relative (dissipative or energy-injecting errors in the model would
    show at the size of the nonlinear terms, ~1e-2 relative)."""
    arm = FlexibleArm(P, **kw)
    assert arm.n_e > 2  # the vectorised numpy path
    x0 = _deformed_spinning_state(arm)
    sol = solve_ivp(lambda t, x: arm.nonlinear_rhs(x, 0.0), (0.0, 0.1), x0, method="DOP853",
                    rtol=1e-10, atol=1e-13)
    assert sol.status == 0
    e = arm.energy(sol.y)
    drift = np.max(np.abs(e - e[0])) / e[0]
    assert drift < 1e-8, drift  # 100 rtol
    # the state really moved: the deformation changed by far more than the tolerance
    assert np.max(np.abs(sol.y[arm.n_q + 1] - x0[arm.n_q + 1])) > 1e-3


def _energy_gradient(arm, x):
    """Analytic gradient of the nonlinear model's energy (derived independently of the code):
    E = 1/2 qd' M(e) qd + 1/2 e' K e, M(e) = M + [[e' H e, 0], [0, 0]], H = M_ee - G."""
    n = arm.n_q
    qd, e = x[:n], x[n + 1:]
    H = arm.M[1:, 1:] - arm.G
    Mq = arm.M.copy()
    Mq[0, 0] += e @ H @ e
    g = np.zeros(arm.n_x)
    g[:n] = Mq @ qd
    g[n + 1:] = qd[0] ** 2 * (H @ e) + arm.K[1:, 1:] @ e
    return g


@pytest.mark.parametrize("kw", [dict(elements=3, damping_ratio=0.05),
                                dict(elements=4, modes=3, damping_ratio=[0.02, 0.05, 0.1]),
                                dict(elements=2, damping_ratio=0.03)], ids=["N3", "N4-modes3", "N2"])
def test_damped_energy_rate_is_torque_power_minus_dissipation(kw):
    """dE/dt = grad E . f = tau theta_dot - qd' Cd qd, checked at random states two ways: the
    analytic gradient (round-off) and a difference of energy() along f. E(x + s f) is a polynomial of
    degree 4 in s, so the five-point stencil (E(-2h) - 8 E(-h) + 8 E(h) - E(2h)) / (12 h) is exact
    for it and only round-off remains, ~ 10 eps max|E| / h."""
    arm = FlexibleArm(P, **kw)
    rng = np.random.default_rng(3)
    n = arm.n_q
    scale = np.concatenate([[5.0], np.full(arm.n_e, 0.3), [1.0], np.full(arm.n_e, 0.01)])
    for _ in range(5):
        x = rng.normal(size=arm.n_x) * scale
        tau = rng.normal() * 0.05
        f = arm.nonlinear_rhs(x, tau)
        qd = x[:n]
        expected = tau * qd[0] - qd @ arm.Cd @ qd
        dissipation = qd @ arm.Cd @ qd
        assert dissipation > 0
        ref = abs(tau * qd[0]) + dissipation
        assert _energy_gradient(arm, x) @ f == pytest.approx(expected, abs=1e-9 * ref)
        hstep = 0.1 * np.linalg.norm(x) / np.linalg.norm(f)
        e = [arm.energy(x + k * hstep * f) for k in (-2, -1, 1, 2)]
        fd = (e[0] - 8 * e[1] + 8 * e[2] - e[3]) / (12 * hstep)
        roundoff = 10 * np.finfo(float).eps * max(map(abs, e)) / hstep
        assert fd == pytest.approx(expected, abs=1e-9 * ref + roundoff)


def _angular_momentum(arm, x):
    """dE/d theta_dot = (J0 + e' H e) theta_dot + m' ed: conserved at tau = 0 (theta is cyclic and
    the modal damping exerts no torque on the hub: Cd e_theta = 0)."""
    n = arm.n_q
    e, ed, thd = x[n + 1:], x[1:n], x[0]
    H = arm.M[1:, 1:] - arm.G
    return (arm.M[0, 0] + np.einsum("i...,ij,j...->...", e, H, e)) * thd + arm.M[0, 1:] @ ed


def test_damped_energy_decreases_monotonically_to_the_rigid_spin():
    """tau = 0 with damping: E falls monotonically towards the rigid spin of the same angular
    momentum h, E_inf = h^2 / (2 J0); mode 1 (zeta = 0.05, 49 rad/s) keeps exp(-2 zeta w t) = 0.38
    of its energy after 0.2 s, the higher modes less."""
    arm = FlexibleArm(P, elements=3, damping_ratio=0.05)
    x0 = _deformed_spinning_state(arm)
    res = simulate(arm, np.linspace(0.0, 0.2, 401), None, model="nonlinear", x0=x0, rtol=1e-10, atol=1e-13)
    e = arm.energy(res.x)
    assert np.all(np.diff(e) <= 1e-10 * e[0])  # integrator error per sample ~ rtol
    h = _angular_momentum(arm, res.x)
    np.testing.assert_allclose(h, h[0], rtol=1e-8)
    e_inf = h[0] ** 2 / (2 * arm.M[0, 0])
    assert np.all(e > e_inf)
    assert e[-1] - e_inf < 0.5 * (e[0] - e_inf)


# ----------------------------------------------------------------- 5. damping
def test_free_decay_of_mode_one_returns_the_damping_ratio():
    """Start in the first undamped free-hub mode (modal damping keeps it alone: the undamped modes
    diagonalise the damping); the tip deflection is A e^{-zeta w t}(cos wd t + zeta w/wd sin wd t),
    whose maxima are at t = 2 pi k / wd, so the logarithmic decrement over n periods is
    delta = 2 pi zeta / sqrt(1 - zeta^2) exactly."""
    zeta = 0.01
    arm = FlexibleArm(P, elements=4, modes=4, damping_ratio=zeta)
    _, phi = eigh(arm.K, arm.M)
    mode = phi[:, 1] / (_tip_row(arm) @ phi[1:, 1])  # first elastic mode, unit tip deflection
    x0 = np.concatenate([np.zeros(arm.n_q), 0.01 * mode])
    w1 = arm.natural_frequencies()[0]
    period = 2 * np.pi / w1
    t = np.linspace(0.0, 10.5 * period, 10501)
    res = simulate(arm, t, None, model="linear", x0=x0, rtol=1e-10, atol=1e-14)
    y = res.eta1
    k = np.nonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]))[0] + 1
    # parabolic refinement of each sampled maximum
    a, b, c = y[k - 1], y[k], y[k + 1]
    peaks = b - 0.25 * (a - c) ** 2 / (a - 2 * b + c)
    peaks = np.concatenate([[y[0]], peaks])
    n = peaks.size - 1
    assert n == 10
    delta = np.log(peaks[0] / peaks[-1]) / n
    zeta_measured = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert zeta_measured == pytest.approx(zeta, rel=0.02)
    # the rigid mode was not excited: its coordinate e_theta' M q (constant for tau = 0) stays 0
    q = res.x[arm.n_q:]
    assert np.max(np.abs(arm.M[0] @ q)) < 1e-9 * np.max(np.abs(arm.M @ q))


@pytest.mark.parametrize("zeta", [0.01, [0.01, 0.02, 0.05, 0.3]], ids=["uniform", "per-mode"])
def test_linear_poles_are_the_modal_damping_poles(zeta):
    undamped = FlexibleArm(P, elements=4, modes=4)
    arm = FlexibleArm(P, elements=4, modes=4, damping_ratio=zeta)
    np.testing.assert_allclose(arm.damping_ratio, np.broadcast_to(zeta, (4,)))
    w = undamped.natural_frequencies()
    z = np.broadcast_to(np.asarray(zeta, float), w.shape)
    expected = -z * w + 1j * w * np.sqrt(1 - z**2)
    poles = arm.poles()
    upper = poles[poles.imag > 0]
    upper = upper[np.argsort(upper.imag)]
    np.testing.assert_allclose(upper, expected, rtol=1e-9)
    assert np.sum(np.abs(poles) < 1e-9 * w[0]) == 2  # rigid rotation is not damped
    np.testing.assert_allclose(arm.natural_frequencies(), w, rtol=1e-14)  # damping leaves M, K alone
    # a pure rotation (the rigid mode, M-orthogonal to every elastic one) meets no damping force
    np.testing.assert_allclose(arm.Cd[:, 0], 0.0, rtol=0, atol=1e-12 * np.abs(arm.Cd).max())


@pytest.mark.parametrize("kw,field", [
    (dict(damping_ratio=1.0), "damping_ratio"),
    (dict(damping_ratio=-0.1), "damping_ratio"),
    (dict(damping_ratio=float("nan")), "damping_ratio"),
    (dict(elements=2, damping_ratio=[0.01, 0.02]), "damping_ratio"),
    (dict(elements=1, damping_ratio=[0.01, 1.5]), "damping_ratio[1]"),
    (dict(elements=0), "elements"),
    (dict(elements=2.0), "elements"),
    (dict(elements=-3), "elements"),
    (dict(elements=2, modes=0), "modes"),
    (dict(elements=2, modes=5), "modes"),
    (dict(elements=2, modes=2.5), "modes"),
    (dict(elements=2, modes=True), "modes"),
])
def test_bad_element_inputs_name_the_field(kw, field):
    with pytest.raises(InvalidInputError) as info:
        FlexibleArm(P, **kw)
    assert info.value.field == field


# ----------------------------------------------------------------- 6. nonlinear rhs
CASES = [(2, None, 0.0), (2, None, 0.05), (3, None, [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]), (4, 3, 0.02), (2, 1, 0.1)]
CASE_IDS = ["N2", "N2-damped", "N3-per-mode", "N4-modes3", "N2-modes1"]


@pytest.mark.parametrize("elements,modes,damping", CASES, ids=CASE_IDS)
def test_numpy_and_casadi_rhs_agree_away_from_rest(elements, modes, damping):
    """The numpy right-hand side (vectorised for n_e > 2) against the scalar equations traced by CasADi."""
    arm = FlexibleArm(P, elements=elements, modes=modes, damping_ratio=damping)
    f = arm.casadi_rhs("nonlinear")
    rng = np.random.default_rng(1)
    scale = np.concatenate([[5.0], np.full(arm.n_e, 0.5), [1.0], np.full(arm.n_e, 0.03)])
    nonlinear = 0.0
    for _ in range(10):
        x = rng.normal(size=arm.n_x) * scale
        u = rng.normal()
        got = arm.nonlinear_rhs(x, u)
        ref = np.array(f(x, u)).ravel()
        # different summation orders: round-off relative to the largest force term
        big = np.max(np.abs(ref)) + np.max(np.abs(arm.A)) * np.max(np.abs(x))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * big)
        nonlinear = max(nonlinear, np.max(np.abs(got - arm.linear_rhs(x, u))) / np.max(np.abs(got)))
    assert nonlinear > 1e-4  # the states are far enough from rest for the nonlinear terms to count


@pytest.mark.parametrize("elements,modes,damping", [(3, None, 0.05), (3, None, 0.0), (4, 3, [0.02, 0.05, 0.1])],
                         ids=["N3-damped", "N3", "N4-modes3"])
def test_linearisation_at_rest_is_the_linear_model(elements, modes, damping):
    import casadi as ca

    arm = FlexibleArm(P, elements=elements, modes=modes, damping_ratio=damping)
    f = arm.casadi_rhs("nonlinear")
    x = ca.SX.sym("x", arm.n_x)
    u = ca.SX.sym("u")
    jac = ca.Function("lin", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    A, B = (np.array(m) for m in jac(np.zeros(arm.n_x), 0.0))
    assert np.max(np.abs(A - arm.A)) <= 1e-9 * np.max(np.abs(arm.A))
    assert np.max(np.abs(B - arm.B)) <= 1e-9 * np.max(np.abs(arm.B))
    # independent of CasADi: central differences of the numpy right-hand side; the model is
    # quadratic-plus-cubic in x, so the O(h^2) truncation at h = 1e-7 is far below round-off
    h = 1e-7
    A_fd = np.column_stack([(arm.nonlinear_rhs(h * e, 0.0) - arm.nonlinear_rhs(-h * e, 0.0)) / (2 * h)
                            for e in np.eye(arm.n_x)])
    np.testing.assert_allclose(A_fd, arm.A, rtol=0, atol=1e-6 * np.abs(arm.A).max())
    B_fd = (arm.nonlinear_rhs(np.zeros(arm.n_x), h) - arm.nonlinear_rhs(np.zeros(arm.n_x), -h)) / (2 * h)
    np.testing.assert_allclose(B_fd, arm.B[:, 0], rtol=0, atol=1e-6 * np.abs(arm.B).max())


# ----------------------------------------------------------------- 7. modal reduction
def test_modal_reduction_is_the_ritz_projection_and_bounded():
    """modes=4 of 16 elements is the Ritz projection on span{e_theta, 4 cantilever modes} (each scaled
    to unit tip deflection, built here from the full model). Its frequencies are sandwiched:
    full_k <= reduced_k (Rayleigh-Ritz) and reduced_k <= max Rayleigh quotient over the projection
    of the first k+1 exact modes into the subspace (Courant-Fischer with that k+1-dimensional trial
    space)."""
    full = FlexibleArm(P, elements=16)
    red = FlexibleArm(P, elements=16, modes=4, damping_ratio=0.0)
    _, t = eigh(full.K[1:, 1:], full.M[1:, 1:])
    t = t[:, :4] / t[0, :4]  # unit tip deflection (w_N is the first elastic coordinate)
    V = np.zeros((full.n_q, 5))
    V[0, 0] = 1.0
    V[1:, 1:] = t
    for name, big, small in (("M", full.M, red.M), ("K", full.K, red.K)):
        np.testing.assert_allclose(V.T @ big @ V, small, rtol=0, atol=1e-9 * np.abs(small).max(), err_msg=name)
    np.testing.assert_allclose(t.T @ full.G @ t, red.G, rtol=0, atol=1e-9 * np.abs(red.G).max())
    # tip deflection of the full arm from the modal coordinates is their sum
    np.testing.assert_allclose(_tip_row(full) @ t, 1.0, rtol=1e-14)
    np.testing.assert_array_equal(_tip_row(red), np.ones(4))
    np.testing.assert_array_equal(red.output_matrix("tip")[red.n_q:], [R + L, 1, 1, 1, 1])

    w2, U = eigh(full.K, full.M)
    proj = V @ np.linalg.solve(V.T @ full.M @ V, V.T @ full.M)  # M-orthogonal projector on span V
    f_full = np.sqrt(np.maximum(w2[1:5], 0))
    f_red = red.natural_frequencies()
    for k in range(1, 5):
        Y = proj @ U[:, :k + 1]
        upper = np.sqrt(eigh(Y.T @ full.K @ Y, Y.T @ full.M @ Y, eigvals_only=True).max())
        assert f_full[k - 1] * (1 - 1e-12) <= f_red[k - 1] <= upper * (1 + 1e-10), k
    np.testing.assert_allclose(f_red, f_full, rtol=1e-3)  # the bound itself is below 2e-4 here


@pytest.mark.parametrize("zeta", [0.02, [0.01, 0.02, 0.04, 0.08]])
def test_modal_model_carries_the_damping(zeta):
    arm = FlexibleArm(P, elements=16, modes=4, damping_ratio=zeta)
    mm = ModalModel.from_arm(arm)
    np.testing.assert_array_equal(mm.zeta[1:], np.broadcast_to(zeta, (4,)))
    np.testing.assert_allclose(mm.omega[1:], arm.natural_frequencies(), rtol=1e-12)
    # the modal tip row reproduces the state-space transfer function at a few frequencies
    cp, _ = mm.outputs["tip"]
    c = arm.output_matrix("tip")
    for w in (5.0, 60.0, 400.0):
        s = 1j * w
        g_ss = c @ np.linalg.solve(s * np.eye(arm.n_x) - arm.A, arm.B[:, 0])
        g_mm = cp[0] * mm.b[0] / s**2 + np.sum(cp[1:] * mm.b[1:] / (s**2 + 2 * mm.zeta[1:] * mm.omega[1:] * s
                                                                    + mm.omega[1:] ** 2))
        assert g_mm == pytest.approx(g_ss, rel=1e-9)


# ----------------------------------------------------------------- 8. transfer function
@pytest.mark.parametrize("elements", [1, 2, 4])
@pytest.mark.parametrize("damping", [0.0, 0.02])
def test_transfer_function_coefficients_match_state_space(elements, damping):
    """The monomial N/D against C (sI - A)^-1 B by a linear solve (no polynomial). Bound: 1e-8
    relative, the accuracy TransferFunctionPlant.from_arm requires for design."""
    arm = FlexibleArm(P, elements=elements, damping_ratio=damping)
    num, den = arm.tf_coefficients("tip")
    assert den[0] == 1.0 and den.size == arm.n_x + 1 and num.size == arm.n_x - 1
    if damping == 0.0:
        assert np.all(num[1::2] == 0.0) and np.all(den[1::2] == 0.0)  # even in s
    wn = arm.natural_frequencies()
    w = np.geomspace(0.3 * wn[0], 3.0 * wn[-1], 25)
    c = arm.output_matrix("tip")
    for wi in w:
        s = 1j * wi
        ref = c @ np.linalg.solve(s * np.eye(arm.n_x) - arm.A, arm.B[:, 0])
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(ref, rel=1e-8)
    TransferFunctionPlant.from_arm(arm)  # accepted for design
    assert num[-1] / den[-3] == pytest.approx(arm.rigid_gain, rel=1e-8)  # N(0) / (D/s^2)(0) = (r+L)/J0, same bound


def test_transfer_function_plant_refuses_a_large_full_arm():
    with pytest.raises(InvalidInputError) as info:
        TransferFunctionPlant.from_arm(FlexibleArm(P, elements=8))
    assert info.value.field == "arm"
    TransferFunctionPlant.from_arm(FlexibleArm(P, elements=8, modes=4))  # the reduced one is accepted
