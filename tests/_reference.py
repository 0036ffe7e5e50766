"""High-precision (mpmath) references for stable inversion, computed independently of flexopt.

The system (21) is posed in the monomial basis and seconds, as printed, with the cancellation
conditions of eq. (10)-(11) corrected by their (j-1)! and initial-condition terms (Form I,
docs/design-notes.md §1), and solved with 60 significant digits.
"""

from __future__ import annotations

import mpmath as mp

DPS = 60


def rhp_zeros(num):
    with mp.workdps(DPS):
        roots = mp.polyroots([mp.mpf(c) for c in num][::-1], maxsteps=500, extraprec=400, asc=True)
        return [z for z in roots if mp.re(z) >= -mp.mpf(10) ** (-30) * abs(z)]


def monomial_system(num, den, tf, yf, n_initial=4, n_final=6, p=None, form="laplace", rest=False):
    """Rows and right-hand side of (21) in monomial coefficients a_1..a_p (mpmath matrices)."""
    with mp.workdps(DPS):
        tf, yf = mp.mpf(tf), mp.mpf(yf)
        den_mp = [mp.mpf(c) for c in den]
        d = den_mp[::-1]  # lowest power first
        zs = rhp_zeros(num)
        reps = [z for z in zs if mp.im(z) >= 0]
        n_c = len(zs)
        if p is None:
            p = n_initial + n_final + n_c
        R, b = [], []
        for z in reps:
            row = []
            for j in range(1, p + 1):
                if form == "printed":
                    v = 1 / z**j
                else:
                    i = j - 1
                    v = mp.polyval(d, z, asc=True) * mp.factorial(i) / z**j
                    if not rest:  # torque initial conditions: subtract the IC terms of y
                        v -= sum(d[k] * z ** (k - 1 - i) for k in range(i + 1, len(d))) * mp.factorial(i)
                row.append(v)
            parts = [mp.re] if mp.im(z) == 0 else [mp.re, mp.im]
            for part in parts:
                R.append([part(v) for v in row])
                b.append(mp.mpf(0))
        for i in range(n_initial):
            row = [mp.mpf(0)] * p
            row[i] = mp.factorial(i)
            R.append(row)
            b.append(mp.mpf(0))
        R.append([tf ** (j - 1) for j in range(1, p + 1)])
        b.append(yf)
        for i in range(1, n_final):
            R.append([mp.factorial(j - 1) / mp.factorial(j - 1 - i) * tf ** (j - 1 - i) if j - 1 >= i else mp.mpf(0)
                      for j in range(1, p + 1)])
            b.append(mp.mpf(0))
        return mp.matrix(R), mp.matrix(b)


def monomial_solution(num, den, tf, yf, **kw):
    """The monomial coefficients a_1..a_p as floats, solved at 60 digits."""
    with mp.workdps(DPS):
        A, b = monomial_system(num, den, tf, yf, **kw)
        a = mp.lu_solve(A, b)
        return [float(v) for v in a]


def monomial_condition(num, den, tf, yf, **kw) -> float:
    """2-norm condition number of the printed-style monomial system (no scaling)."""
    with mp.workdps(DPS):
        A, _ = monomial_system(num, den, tf, yf, **kw)
        s = mp.svd_r(A, compute_uv=False)
        return float(max(s) / min(s))


def regulator_derivatives(A, B, C, D, S, Q, v, order=3, dps=DPS):
    """``X = [Pi; Gamma]`` of the regulator equations (27) at speed ``v`` and its ``v``-derivatives
    ``X', ..., X^(order)``, with ``dps`` significant digits (a list of mpmath matrices, shape (n + m, q)).

    The equations ``v Pi S = A Pi + B Gamma``, ``C Pi + D Gamma = Q`` are posed column by column
    (the Kronecker form ``(v M1 + M0) x = b`` with ``M1 = [S^T kron I_n, 0; 0, 0]``) from the double
    entries taken as exact; differentiating ``k`` times in ``v`` gives ``M x^(k) = -k M1 x^(k-1)``.
    """
    import numpy as np

    A, B, C, D, S, Q = (np.atleast_2d(np.asarray(a, float)) for a in (A, B, C, D, S, Q))
    n, m, q, p = A.shape[0], B.shape[1], S.shape[0], C.shape[0]
    N = (n + m) * q
    with mp.workdps(dps):
        M = mp.zeros(N, N)
        M1 = mp.zeros(N, N)
        b = mp.zeros(N, 1)
        for j in range(q):  # column j of Pi: unknowns j*n .. j*n+n-1; of Gamma: n*q + j*m ...
            for i in range(n):
                row = j * n + i
                for jj in range(q):  # (v Pi S)_{ij} = v sum_jj Pi_{i jj} S_{jj j}
                    if S[jj, j]:
                        M1[row, jj * n + i] += mp.mpf(S[jj, j])
                for k in range(n):  # - (A Pi)_{ij}
                    if A[i, k]:
                        M[row, j * n + k] -= mp.mpf(A[i, k])
                for k in range(m):  # - (B Gamma)_{ij}
                    if B[i, k]:
                        M[row, n * q + j * m + k] -= mp.mpf(B[i, k])
            for i in range(p):
                row = n * q + j * p + i
                for k in range(n):
                    if C[i, k]:
                        M[row, j * n + k] += mp.mpf(C[i, k])
                for k in range(m):
                    if D[i, k]:
                        M[row, n * q + j * m + k] += mp.mpf(D[i, k])
                b[row] = mp.mpf(Q[i, j])
        Mv = M + mp.mpf(v) * M1
        xs = [mp.lu_solve(Mv, b)]
        for k in range(1, order + 1):
            xs.append(-k * mp.lu_solve(Mv, M1 * xs[-1]))
        out = []
        for x in xs:
            X = mp.zeros(n + m, q)
            for j in range(q):
                for i in range(n):
                    X[i, j] = x[j * n + i]
                for k in range(m):
                    X[n + k, j] = x[n * q + j * m + k]
            out.append(X)
        return out
