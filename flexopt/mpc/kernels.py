"""Compiled (Numba) kernels of the fast MPC step: the prediction's linearisation, the QP data, the warm start.

:func:`linearise_kernel` computes what :meth:`PredictionModel.linearise_numpy
<flexopt.mpc.model.PredictionModel.linearise_numpy>` computes (torque and path error along a plan and
their Jacobians in the plan) in one pass, instead of ~50 small numpy calls and a block-Toeplitz
product:

* the path terms at the ``n_f + 1`` prediction points (exosystem Chebyshev series, the rational
  schedule ``Pi, Gamma = P / d`` by one small GEMM and its speed derivatives by the quotient rule),
  stored point-index-last so the loops over the points vectorise;
* the Hermite-weighted forcing of every interval and its derivative in the plan;
* the convolution with ``K Phi^p`` and ``C_e Phi^p`` as the *state recursion*
  ``xi_{l+1} = Phi xi_l + z_l``; a plan column only recurs during its own sample, and is then carried
  by two shared recursions (see the comment in the kernel): far fewer operations than the
  Toeplitz product (``benchmarks/README.md``).

:func:`qp_data_kernel` fills the fast form's scaled QP in place (:meth:`FastMPC._qp_numpy
<flexopt.mpc.fast.FastMPC._qp_numpy>` is its numpy reference) and :func:`warm_start_sense` builds
DAQP's warm-start working set. What a step runs (``FastMPC.one_call``) is :func:`step_data_kernel`:
:func:`linearise_fused_kernel` (the same linearisation as :func:`linearise_kernel`, which is kept as its
oracle, in fewer passes) and the QP data on the causal Jacobians, in one call. The tests compare every
kernel with its numpy reference or oracle (agreement <= 1e-10 relative on the showcase's sizes; the
bound grows with the recursion's length and the cancellation in ``du_da``: 2.7e-10 measured at horizon
0.13 s, Ts 13 ms, 4 subdivisions). Kernels are compiled on first use and cached on disk (``cache=True``); without
Numba the numpy implementations are used (``KERNEL_AVAILABLE``). ``benchmarks/bench_mpc.py`` measures
the kernels against their numpy references and the whole step (results in ``benchmarks/README.md``).
"""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - the import itself is what is tested
    import numba

    KERNEL_AVAILABLE = True
except ImportError:  # pragma: no cover
    numba = None
    KERNEL_AVAILABLE = False

__all__ = ["KERNEL_AVAILABLE", "linearise_kernel", "linearise_fused_kernel", "qp_data_kernel", "step_data_kernel",
           "warm_start_sense", "post_solve_kernel"]


def _cheb_table(T, x, lo, hi, n):
    """``T[k, j] = T_k(s(x_j))`` for ``k < n``: :func:`flexopt.chebyshev.vander` (transposed), compiled."""
    c0, c1 = (lo + hi) / (hi - lo), 2.0 / (hi - lo)
    m = x.shape[0]
    for j in range(m):
        T[0, j] = 1.0
        T[1, j] = c1 * x[j] - c0
    for k in range(2, n):
        for j in range(m):
            T[k, j] = 2.0 * T[1, j] * T[k - 1, j] - T[k - 2, j]


if KERNEL_AVAILABLE:  # the kernels below call the compiled helper
    _cheb_table = numba.njit(cache=True, nogil=True)(_cheb_table)


def _path_omega(gamma_k, gamma_dot, a, t, Gv, Gg, S, Wc, d_lo, d_hi, nc, gam, v):
    """The path grid (fills ``gam``, ``v``) and ``omega_j``, ``S omega_j``, ``S^2 omega_j`` at the points
    (shape (q, nf+1) each); returns ``(T, om, som, s2om)``, ``T`` the Chebyshev table (reused for the schedule)."""
    nf1 = t.shape[0]
    N = a.shape[0]
    q = Wc.shape[1]
    nE = Wc.shape[0]
    # ---------------------------------------------------------------- path variable and speed
    dg = np.empty(nf1)
    for j in range(nf1):
        g = gamma_dot * t[j]
        vj = gamma_dot
        for i in range(N):
            g += Gg[j, i] * a[i]
            vj += Gv[j, i] * a[i]
        dg[j] = g
        gam[j] = gamma_k + g
        v[j] = vj
    # ---------------------------------------------------------------- omega_j = sum_k T_k(s_j) Wc_k
    T = np.empty((max(nE, nc, 2), nf1))
    _cheb_table(T, dg, d_lo, d_hi, nE)
    om = np.zeros((q, nf1))
    for k in range(nE):
        for c in range(q):
            w = Wc[k, c]
            for j in range(nf1):
                om[c, j] += w * T[k, j]
    som = np.zeros((q, nf1))
    s2om = np.zeros((q, nf1))
    for r in range(q):
        for c in range(q):
            w = S[r, c]
            for j in range(nf1):
                som[r, j] += w * om[c, j]
    for r in range(q):
        for c in range(q):
            w = S[r, c]
            for j in range(nf1):
                s2om[r, j] += w * som[c, j]
    return T, om, som, s2om


def _quotient_factors(dk):
    """From the denominator and its derivatives at the points (``dk``, shape (4, P)): ``1 / d`` and
    ``d^(k) / d``, k = 1..3, the factors of the quotient rule."""
    nf1 = dk.shape[1]
    rd = np.empty(nf1)
    g1 = np.empty(nf1)
    g2 = np.empty(nf1)
    g3 = np.empty(nf1)
    for j in range(nf1):
        rd[j] = 1.0 / dk[0, j]
        g1[j] = dk[1, j] * rd[j]
        g2[j] = dk[2, j] * rd[j]
        g3[j] = dk[3, j] * rd[j]
    return rd, g1, g2, g3


def _forcing(a, M, v, W, H, dt):
    """The Hermite-weighted forcing of every interval: ``alpha`` (nf,) and ``F`` (6, n, nf) = R, Lv, Lg, Rv, Rg, Ba."""
    nf = v.shape[0] - 1
    n = W.shape[1]
    # ---------------------------------------------------------------- forcing of every interval
    al = np.empty(nf)
    for l in range(nf):
        al[l] = a[l // M]
    Bl = np.empty((6, n, nf))  # the H10 (even) and H11 (odd) inputs at the left / right ends
    for c in range(n):
        for l in range(nf):
            A_, vl, vr = al[l], v[l], v[l + 1]
            Bl[0, c, l] = A_ * W[1, c, l] + vl * W[2, c, l]  # w' (R)
            Bl[1, c, l] = A_ * W[1, c, l + 1] + vr * W[2, c, l + 1]
            Bl[2, c, l] = A_ * W[3, c, l] + W[2, c, l] + vl * W[4, c, l]  # (Lv, Rv)
            Bl[3, c, l] = A_ * W[3, c, l + 1] + W[2, c, l + 1] + vr * W[4, c, l + 1]
            Bl[4, c, l] = A_ * W[4, c, l] + vl * W[5, c, l]  # (Lg, Rg)
            Bl[5, c, l] = A_ * W[4, c, l + 1] + vr * W[5, c, l + 1]
    F = np.zeros((6, n, nf))  # R, Lv, Lg, Rv, Rg, Ba
    for r in range(n):
        for c in range(n):
            h00, h01, h10, h11 = H[0, r, c], H[1, r, c], dt * H[2, r, c], dt * H[3, r, c]
            for l in range(nf):
                F[0, r, l] += h00 * W[0, c, l] + h01 * W[0, c, l + 1] + h10 * Bl[0, c, l] + h11 * Bl[1, c, l]
                F[1, r, l] += h00 * W[1, c, l] + h10 * Bl[2, c, l]
                F[2, r, l] += h00 * W[2, c, l] + h10 * Bl[4, c, l]
                F[3, r, l] += h01 * W[1, c, l + 1] + h11 * Bl[3, c, l]
                F[4, r, l] += h01 * W[2, c, l + 1] + h11 * Bl[5, c, l]
                F[5, r, l] += h10 * W[1, c, l] + h11 * W[1, c, l + 1]
    return al, F


def _recursion(xt0, al, F, Phi, KC, KCP, Gv, Gg, t, h, hv, hg, M, dt, u, du, e, de, kpq):
    """The state recursion and the outputs ``u, du, e, de`` (in place); returns ``Rr`` (N, n), the ``r_i``.

    With ``kpq`` of shape (4, 0) the finished columns are done inside the recursion (the first kernel);
    with shape (4, nf) their shared parts ``K P_l, K Q_l, C_e P_l, C_e Q_l`` are stored there and the
    finished columns are left to the caller."""
    nf = al.shape[0]
    N = du.shape[1]
    n = Phi.shape[0]
    inside = kpq.shape[1] == 0
    Ts = M * dt
    xv = np.empty(n)  # column 0: the value (starts at xt0)
    for r in range(n):
        xv[r] = xt0[r]
    xo = np.zeros(n)  # the own-sample column
    Pv = np.zeros(n)
    Qv = np.zeros(n)
    Rr = np.zeros((N, n))  # r_i of the columns whose sample is over
    z = np.empty((4, n))
    y = np.empty((4, n))
    for l in range(nf):
        b = l // M
        A_ = al[l]
        if l == b * M:
            for r in range(n):
                xo[r] = 0.0
        gvl, ggl, gvr, ggr = Gv[l, b], Gg[l, b], Gv[l + 1, b], Gg[l + 1, b]
        tl, tr = t[l], t[l + 1]
        for r in range(n):
            fR = F[0, r, l]
            fLv, fLg, fRv, fRg = A_ * F[1, r, l], A_ * F[2, r, l], A_ * F[3, r, l], A_ * F[4, r, l]
            z[0, r] = -A_ * fR
            z[1, r] = fLv * gvl + fLg * ggl + fRv * gvr + fRg * ggr + fR + A_ * F[5, r, l]
            z[2, r] = Ts * (fLv + fRv + fLg * tl + fRg * tr)
            z[3, r] = Ts * (fLg + fRg)
        for r in range(n):
            s0, s1, s2, s3 = z[0, r], z[1, r], z[2, r], z[3, r]
            for k in range(n):
                pk = Phi[r, k]
                s0 += pk * xv[k]
                s1 += pk * xo[k]
                s2 += pk * Pv[k]
                s3 += pk * Qv[k]
            y[0, r], y[1, r], y[2, r], y[3, r] = s0, s1, s2, s3
        uv = ev = uo = eo = kp = kq = ep = eq = 0.0
        for r in range(n):
            xv[r], xo[r], Pv[r], Qv[r] = y[0, r], y[1, r], y[2, r], y[3, r]
            kr, cr = KC[0, r], KC[1, r]
            uv += kr * y[0, r]
            ev += cr * y[0, r]
            uo += kr * y[1, r]
            eo += cr * y[1, r]
            kp += kr * y[2, r]
            kq += kr * y[3, r]
            ep += cr * y[2, r]
            eq += cr * y[3, r]
        j = l + 1
        u[l] = uv + h[j]
        e[l] = ev
        if not inside:
            kpq[0, l], kpq[1, l], kpq[2, l], kpq[3, l] = kp, kq, ep, eq
        for i in range(b if inside else 0):
            ci = (i + 0.5) * Ts
            mm = j - (i + 1) * M
            su = kp - ci * kq
            se = ep - ci * eq
            for r in range(n):
                su += KCP[0, mm, r] * Rr[i, r]
                se += KCP[1, mm, r] * Rr[i, r]
            du[l, i] = hv[j] * Gv[j, i] + hg[j] * Gg[j, i] - su
            de[l, i] = -se
        du[l, b] = hv[j] * Gv[j, b] + hg[j] * Gg[j, b] - uo
        de[l, b] = -eo
        for i in range(b + 1, N):
            du[l, i] = 0.0
            de[l, i] = 0.0
        if j == (b + 1) * M:  # column b's sample is over: keep r_b
            cb = (b + 0.5) * Ts
            for r in range(n):
                Rr[b, r] = xo[r] - Pv[r] + cb * Qv[r]
    return Rr


if KERNEL_AVAILABLE:
    _path_omega = numba.njit(cache=True, nogil=True)(_path_omega)
    _forcing = numba.njit(cache=True, nogil=True)(_forcing)
    _quotient_factors = numba.njit(cache=True, nogil=True)(_quotient_factors)
    _recursion = numba.njit(cache=True, nogil=True)(_recursion)


def _linearise(x, gamma_k, gamma_dot, om_k, a, par, M, t, Gv, Gg, Phi, H, KC, KCP, S, Wc, num, den,
               u, du, e, de, gam, v, xt0):
    """Fill ``u (nf), du (nf, N), e (nf), de (nf, N), gam (nf+1), v (nf+1), xt0 (n)``; return ``u0``.

    ``par = [dt, d_lo, d_hi, v_lo, v_hi]``; ``H = [H00, H01, H10, H11]`` (4, n, n); ``KC = [K; C_e]``
    (2, n); ``KCP = [K Phi^m; C_e Phi^m]`` (2, nf+1, n); ``Wc`` (nE, q): exosystem series already contracted
    with ``omega_k``; ``num`` (4 (n+1) q, nc), ``den`` (4, nc): the schedule's numerator and denominator and
    their derivatives (rows ``o, r, c``).

    Layout: what is evaluated at the points is stored point-index-last, so the inner loops run over
    the ``n_f + 1`` independent points (vectorised) instead of along a recurrence; only the state
    recursion is sequential, and there the inner loops run over the plan's columns.
    """
    nf1 = t.shape[0]
    n = Phi.shape[0]
    q = om_k.shape[0]
    nc = den.shape[1]
    n1q = (n + 1) * q
    dt, d_lo, d_hi, v_lo, v_hi = par[0], par[1], par[2], par[3], par[4]
    # ---------------------------------------------------------------- path variable, speed and omega
    T, om, som, s2om = _path_omega(gamma_k, gamma_dot, a, t, Gv, Gg, S, Wc, d_lo, d_hi, nc, gam, v)
    # ---------------------------------------------------------------- schedule X = P / d at v_j
    _cheb_table(T, v, v_lo, v_hi, nc)
    Tc = T[:nc]  # contiguous rows
    Pk = np.dot(num, Tc).reshape(4, n1q, nf1)  # one small GEMM (BLAS): 4 (n+1) q x nc x (nf+1)
    dk = np.dot(den, Tc)
    # quotient rule: X = P / d, X' = (P' - d' X) / d, ...
    X = np.empty((4, n1q, nf1))
    rd, g1, g2, g3 = _quotient_factors(dk)
    for rc in range(n1q):
        for j in range(nf1):
            x0 = Pk[0, rc, j] * rd[j]
            x1 = Pk[1, rc, j] * rd[j] - g1[j] * x0
            x2 = Pk[2, rc, j] * rd[j] - 2.0 * g1[j] * x1 - g2[j] * x0
            X[0, rc, j] = x0
            X[1, rc, j] = x1
            X[2, rc, j] = x2
            X[3, rc, j] = Pk[3, rc, j] * rd[j] - 3.0 * g1[j] * x2 - 3.0 * g2[j] * x1 - g3[j] * x0
    # error state now: xt0 = x - Pi(gamma_dot_k) omega_k (omega_k itself, not its series)
    for r in range(n):
        acc = 0.0
        for c in range(q):
            acc += X[0, r * q + c, 0] * om_k[c]
        xt0[r] = x[r] - acc
    # ---------------------------------------------------------------- contractions with omega
    h = np.zeros(nf1)  # Gamma omega
    hg = np.zeros(nf1)  # Gamma S omega
    hv = np.zeros(nf1)  # Gamma' omega
    # W[0..5]: Pi' om, Pi'' om, Pi' S om, Pi''' om, Pi'' S om, Pi' S^2 om
    W = np.zeros((6, n, nf1))
    for c in range(q):
        rc = n * q + c
        for j in range(nf1):
            h[j] += X[0, rc, j] * om[c, j]
            hg[j] += X[0, rc, j] * som[c, j]
            hv[j] += X[1, rc, j] * om[c, j]
    for r in range(n):
        for c in range(q):
            rc = r * q + c
            for j in range(nf1):
                W[0, r, j] += X[1, rc, j] * om[c, j]
                W[1, r, j] += X[2, rc, j] * om[c, j]
                W[2, r, j] += X[1, rc, j] * som[c, j]
                W[3, r, j] += X[3, rc, j] * om[c, j]
                W[4, r, j] += X[2, rc, j] * som[c, j]
                W[5, r, j] += X[1, rc, j] * s2om[c, j]
    # ---------------------------------------------------------------- forcing of every interval
    al, F = _forcing(a, M, v, W, H, dt)
    u0 = h[0]
    for r in range(n):
        u0 += KC[0, r] * xt0[r]
    # ---------------------------------------------------------------- recursion and outputs
    # Column i of the Jacobian (plan sample i) is zero before interval i M, is driven by its own sample's
    # forcing z_l^(i) on [i M, s_i), s_i = (i + 1) M, and after that by z_l^(i) = p_l - c_i q_l with
    # c_i = (i + 1/2) Ts, because there G_v = Ts and G_gamma = Ts (t - c_i). With the two shared recursions
    # P_{l+1} = Phi P_l + p_l and Q_{l+1} = Phi Q_l + q_l it is, for l >= s_i,
    #     xi_i(l) = Phi^(l - s_i) r_i + P_l - c_i Q_l,    r_i = xi_i(s_i) - P_{s_i} + c_i Q_{s_i},
    # so its outputs cost two dot products with the tables K Phi^m, C_e Phi^m (KCP) instead of a recursion.
    _recursion(xt0, al, F, Phi, KC, KCP, Gv, Gg, t, h, hv, hg, M, dt, u, du, e, de, np.empty((4, 0)))
    return u0


if KERNEL_AVAILABLE:
    linearise_kernel = numba.njit(cache=True, nogil=True)(_linearise)
else:  # pragma: no cover
    linearise_kernel = None


def _linearise_fused(x, gamma_k, gamma_dot, om_k, a, par, M, t, Gv, Gg, Phi, H, KC, KCP2, S, omega_cheb, num, den,
                     u, du, e, de, gam, v, xt0):
    """What :func:`linearise_kernel` computes (same arguments and outputs but three: ``KCP2`` is ``KCP``
    as one (2 (nf+1), n) table, ``omega_cheb`` the exosystem series (nE, q, q) not yet contracted with
    ``omega_k``, ``num`` the numerator rows followed by the denominator's 4 rows, for one GEMM), with fewer
    passes; returns ``u0``.

    * the finished columns' terms ``K Phi^m r_i`` (``i`` a plan column whose sample is over) for all ``m``
      and ``i`` in one small product after the state recursion, instead of a dot product of length n per
      point and column inside it;
    * ``omega_cheb @ omega_k`` inside (one small loop instead of a numpy call before the kernel);
    * the schedule's numerator contracted with ``omega_j`` (and ``S omega_j``, ``S^2 omega_j``) before the
      quotient rule, which is linear in the numerator: the rule runs on the 9 series per row that are
      used instead of on all (4, (n+1) q) entries, and no table of ``Pi, Gamma`` and derivatives is kept.

    The same arithmetic as :func:`linearise_kernel` up to the order of some sums (rounding).
    """
    nf1 = t.shape[0]
    nf = nf1 - 1
    n = Phi.shape[0]
    q = om_k.shape[0]
    nE = omega_cheb.shape[0]
    nc = den.shape[1]
    n1q = (n + 1) * q
    dt, d_lo, d_hi, v_lo, v_hi = par[0], par[1], par[2], par[3], par[4]
    # the exosystem series contracted with omega_k: Wc[k, c] = sum_d omega_cheb[k, c, d] omega_k[d]
    Wc = np.zeros((nE, q))
    for k in range(nE):
        for c in range(q):
            acc = 0.0
            for dd in range(q):
                acc += omega_cheb[k, c, dd] * om_k[dd]
            Wc[k, c] = acc
    # ---------------------------------------------------------------- path variable, speed and omega
    T, om, som, s2om = _path_omega(gamma_k, gamma_dot, a, t, Gv, Gg, S, Wc, d_lo, d_hi, nc, gam, v)
    # ---------------------------------------------------------------- schedule X = P / d at v_j
    _cheb_table(T, v, v_lo, v_hi, nc)
    Tc = T[:nc]  # contiguous rows
    PD = np.dot(num, Tc)  # one small GEMM (BLAS): (4 (n+1) q + 4) x nc x (nf+1), the denominator's rows last
    Pk = PD[:4 * n1q].reshape(4, n1q, nf1)
    dk = PD[4 * n1q:]
    # error state now: xt0 = x - Pi(gamma_dot_k) omega_k (omega_k itself, not its series)
    rd0 = 1.0 / dk[0, 0]
    for r in range(n):
        acc = 0.0
        for c in range(q):
            acc += Pk[0, r * q + c, 0] * om_k[c]
        xt0[r] = x[r] - acc * rd0
    # contractions with omega first, then the quotient rule X = P / d, X' = (P' - d' X) / d, ... on the
    # contracted series (it is linear in P with coefficients of the point only): only the 9 series each
    # row needs, and no table of X
    h = np.empty(nf1)  # Gamma omega
    hg = np.empty(nf1)  # Gamma S omega
    hv = np.empty(nf1)  # Gamma' omega
    # W[0..5]: Pi' om, Pi'' om, Pi' S om, Pi''' om, Pi'' S om, Pi' S^2 om
    W = np.empty((6, n, nf1))
    rd, g1, g2, g3 = _quotient_factors(dk)
    Y = np.empty((9, nf1))  # one row's contracted numerators: P0..P3 om, P0..P2 S om, P0, P1 S^2 om
    for r in range(n):
        for k in range(9):
            for j in range(nf1):
                Y[k, j] = 0.0
        for c in range(q):  # the loops over the points innermost (vectorised)
            rc = r * q + c
            for j in range(nf1):
                oc, sc, tc = om[c, j], som[c, j], s2om[c, j]
                a0, a1, a2 = Pk[0, rc, j], Pk[1, rc, j], Pk[2, rc, j]
                Y[0, j] += a0 * oc
                Y[1, j] += a1 * oc
                Y[2, j] += a2 * oc
                Y[3, j] += Pk[3, rc, j] * oc
                Y[4, j] += a0 * sc
                Y[5, j] += a1 * sc
                Y[6, j] += a2 * sc
                Y[7, j] += a0 * tc
                Y[8, j] += a1 * tc
        for j in range(nf1):
            rj, h1, h2, h3 = rd[j], g1[j], g2[j], g3[j]
            x0 = Y[0, j] * rj
            x1 = Y[1, j] * rj - h1 * x0
            x2 = Y[2, j] * rj - 2.0 * h1 * x1 - h2 * x0
            y0 = Y[4, j] * rj
            y1 = Y[5, j] * rj - h1 * y0
            z0 = Y[7, j] * rj
            W[0, r, j] = x1
            W[1, r, j] = x2
            W[2, r, j] = y1
            W[3, r, j] = Y[3, j] * rj - 3.0 * h1 * x2 - 3.0 * h2 * x1 - h3 * x0
            W[4, r, j] = Y[6, j] * rj - 2.0 * h1 * y1 - h2 * y0
            W[5, r, j] = Y[8, j] * rj - h1 * z0
    for j in range(nf1):
        p0 = p1 = s0 = 0.0
        for c in range(q):
            rc = n * q + c
            p0 += Pk[0, rc, j] * om[c, j]
            p1 += Pk[1, rc, j] * om[c, j]
            s0 += Pk[0, rc, j] * som[c, j]
        x0 = p0 * rd[j]
        h[j] = x0
        hg[j] = s0 * rd[j]
        hv[j] = p1 * rd[j] - g1[j] * x0
    # ---------------------------------------------------------------- forcing of every interval
    al, F = _forcing(a, M, v, W, H, dt)
    u0 = h[0]
    for r in range(n):
        u0 += KC[0, r] * xt0[r]
    # ---------------------------------------------------------------- recursion and outputs
    # Column i of the Jacobian (plan sample i) is zero before interval i M, is driven by its own sample's
    # forcing z_l^(i) on [i M, s_i), s_i = (i + 1) M, and after that by z_l^(i) = p_l - c_i q_l with
    # c_i = (i + 1/2) Ts, because there G_v = Ts and G_gamma = Ts (t - c_i). With the two shared recursions
    # P_{l+1} = Phi P_l + p_l and Q_{l+1} = Phi Q_l + q_l it is, for l >= s_i,
    #     xi_i(l) = Phi^(l - s_i) r_i + P_l - c_i Q_l,    r_i = xi_i(s_i) - P_{s_i} + c_i Q_{s_i},
    # so its outputs cost two dot products with the tables K Phi^m, C_e Phi^m (KCP) instead of a recursion.
    Ts = M * dt
    kpq = np.empty((4, nf))  # K P_l, K Q_l, C_e P_l, C_e Q_l after interval l
    Rr = _recursion(xt0, al, F, Phi, KC, KCP2.reshape(2, nf1, n), Gv, Gg, t, h, hv, hg, M, dt, u, du, e, de, kpq)
    # the finished columns: for l >= s_i = (i + 1) M, xi_i(l) = Phi^(l + 1 - s_i) r_i + P_l - c_i Q_l; the
    # terms K Phi^m r_i, C_e Phi^m r_i for every m and i in one product (KCP2 = [K Phi^m; C_e Phi^m], m = 0..nf)
    RrT = np.ascontiguousarray(Rr.T)
    UT = np.dot(KCP2, RrT)  # (2 (nf + 1), N)
    for l in range(M, nf):
        b = l // M
        j = l + 1
        hvj, hgj = hv[j], hg[j]
        k0, k1, k2, k3 = kpq[0, l], kpq[1, l], kpq[2, l], kpq[3, l]
        for i in range(b):
            ci = (i + 0.5) * Ts
            mm = j - (i + 1) * M
            du[l, i] = hvj * Gv[j, i] + hgj * Gg[j, i] - ((k0 - ci * k1) + UT[mm, i])
            de[l, i] = -((k2 - ci * k3) + UT[nf1 + mm, i])
    return u0


if KERNEL_AVAILABLE:
    linearise_fused_kernel = numba.njit(cache=True, nogil=True)(_linearise_fused)
else:  # pragma: no cover
    linearise_fused_kernel = None


def _qp_data_rows(u, du, e, de, a_bar, par, P_const, Gv_colsum, P, q, A, l, ub_, M):
    """:func:`qp_data_kernel` (``M = 0``: every column) or, with ``M`` the subdivisions, using the causal
    structure of the Jacobians: row ``j`` of ``du`` and ``de`` is zero past column ``j // M`` (its own MPC
    sample; the linearisation kernels store exact zeros there), so the terms skipped are exact zeros and
    the QP data are the same to the bit for finite input."""
    nf, N = du.shape
    am, um, cs, we, wv, dv, ub, gd, vmax, vm = par[0], par[1], par[2], par[3], par[4], par[5], par[6], par[7], \
        par[8], par[9]
    g, r = int(par[10]), int(par[11])
    ok = True
    nv = P.shape[0]
    for i in range(nv):
        for k in range(nv):
            P[i, k] = P_const[i, k]
    for i in range(N):
        q[i] = 2.0 * cs * wv * am * dv * Gv_colsum[i]
    cP = 2.0 * we * cs * am * am
    cq = 2.0 * cs * we * am
    for j in range(nf):
        nb = N if M == 0 else min(j // M + 1, N)  # columns that can be nonzero
        ec = e[j]
        uc = u[j]
        for i in range(nb):
            ec -= de[j, i] * a_bar[i]
            uc -= du[j, i] * a_bar[i]
        if not (abs(ec) < np.inf and abs(uc) < np.inf):
            ok = False
        uc /= um
        for i in range(nb):
            dji = de[j, i]
            q[i] += cq * dji * ec
            for k in range(nb):
                P[i, k] += cP * dji * de[j, k]
            ju = du[j, i] * (am / um)
            A[g + j, i] = ju
            A[g + nf + j, i] = ju
        for i in range(nb, N):
            A[g + j, i] = 0.0
            A[g + nf + j, i] = 0.0
        ub_[g + j] = ub - uc
        l[g + nf + j] = -ub - uc
    for j in range(N):
        l[r + j] = -gd / vm
        ub_[r + j] = (vmax - gd) / vm
    for i in range(N):
        if not abs(q[i]) < np.inf:
            ok = False
        for k in range(N):
            if not abs(P[i, k]) < np.inf:
                ok = False
    return ok


if KERNEL_AVAILABLE:
    _qp_data_rows = numba.njit(cache=True, nogil=True)(_qp_data_rows)


def _qp_data(u, du, e, de, a_bar, par, P_const, Gv_colsum, P, q, A, l, ub_):
    """The fast form's scaled QP data from a linearisation, in place (see :meth:`FastMPC._qp
    <flexopt.mpc.fast.FastMPC._qp>`); returns False when any input is not finite (nothing is trusted then).

    ``par = [am, um, cs, we, wv, gamma_dot - speed_target, ub, gamma_dot, vmax, vm, g, r]`` (row offsets ``g, r``
    as floats); ``P_const`` the constant Hessian; ``ub_`` the upper row bounds (``u`` of the QP).
    """
    return _qp_data_rows(u, du, e, de, a_bar, par, P_const, Gv_colsum, P, q, A, l, ub_, 0)

if KERNEL_AVAILABLE:
    qp_data_kernel = numba.njit(cache=True, nogil=True)(_qp_data)
else:  # pragma: no cover
    qp_data_kernel = None


def _step_data(x, gamma_k, gamma_dot, om_k, a, lpar, M, t, Gv, Gg, Phi, H, KC, KCP2, S, omega_cheb, num, den,
               u, du, e, de, gam, v, xt0, qpar, P_const, Gv_colsum, P, q, A, l, ub_):
    """One call per step of the fast form: :func:`linearise_fused_kernel` (arguments up to ``xt0``) and the
    QP data from it (the arguments of :func:`qp_data_kernel` after ``a_bar``, in place); returns
    ``(u0, finite)``."""
    u0 = linearise_fused_kernel(x, gamma_k, gamma_dot, om_k, a, lpar, M, t, Gv, Gg, Phi, H, KC, KCP2, S, omega_cheb,
                                num, den, u, du, e, de, gam, v, xt0)
    ok = _qp_data_rows(u, du, e, de, a, qpar, P_const, Gv_colsum, P, q, A, l, ub_, M)
    return u0, ok


if KERNEL_AVAILABLE:
    step_data_kernel = numba.njit(cache=True, nogil=True)(_step_data)
else:  # pragma: no cover
    step_data_kernel = None


def _warm_sense(lam, nxt, shifted, sense):
    """DAQP's ``sense`` for a warm start from the multipliers ``lam`` of the last solve (in place).

    A row with a nonzero multiplier was active: it is marked active (``1``), at its lower bound
    (``| 2``) when the multiplier is negative; with ``shifted`` the rows move by one MPC sample
    (``nxt``: old row -> new row, ``-1`` where it leaves the horizon).
    """
    for i in range(sense.shape[0]):
        sense[i] = 0
    for i in range(lam.shape[0]):
        li = lam[i]
        if li != 0.0:
            j = nxt[i] if shifted else i
            if j >= 0:
                sense[j] = 3 if li < 0.0 else 1


if KERNEL_AVAILABLE:
    warm_start_sense = numba.njit(cache=True, nogil=True)(_warm_sense)
else:  # pragma: no cover
    warm_start_sense = None


def _post_solve(xs, am, a_bar, u, du, abar_lin, a_new):
    """After a QP solve of the fast form, in one call: ``a_new = clip(xs[:-2] am, -am, am)`` (in place),
    ``max |a_new - a_bar|``, the slacks ``max(xs[-2:], 0)`` and the predicted ``max |u + du (a_new - abar_lin)|``.

    Returns ``(finite, dmax, s1, s2, pred)``; ``finite`` False (nothing else computed) when ``xs`` is not finite.
    What :meth:`FastMPC.step <flexopt.mpc.fast.FastMPC.step>` did in ~10 numpy calls; the moves are the
    same to the bit, ``pred`` (a reported figure) sums in another order.
    """
    n = xs.shape[0]
    for i in range(n):
        if not abs(xs[i]) < np.inf:
            return False, 0.0, 0.0, 0.0, 0.0
    N = n - 2
    dmax = 0.0
    for i in range(N):
        v = xs[i] * am
        v = min(max(v, -am), am)
        a_new[i] = v
        dv = abs(v - a_bar[i])
        if dv > dmax:
            dmax = dv
    pred = 0.0
    for j in range(u.shape[0]):
        acc = 0.0
        for i in range(N):
            acc += du[j, i] * (a_new[i] - abar_lin[i])
        val = abs(u[j] + acc)
        if val > pred:
            pred = val
    return True, dmax, max(xs[n - 2], 0.0), max(xs[n - 1], 0.0), pred


if KERNEL_AVAILABLE:
    post_solve_kernel = numba.njit(cache=True, nogil=True)(_post_solve)
else:  # pragma: no cover
    post_solve_kernel = None
