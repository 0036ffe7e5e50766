"""The direct torque program: exact ZOH of a modal plant, rest-to-rest equalities, limits, objective.

For a move time ``tf`` and ``N = samples`` intervals of length ``h = tf/N``, the torque is
``u_j`` on ``[j h, (j+1) h)`` and 0 after ``tf``. Decision variables are ``w = u / tau_s``
(``tau_s`` the torque limit, or the rigid bang-bang level when there is none), so every row is
O(1). Rows (all linear in ``w``, built by :func:`flexopt.modal.response_matrix` style
closed forms):

* nominal model at ``tf``: tip at ``yf``, rigid velocity 0, every elastic mode at rest (the real
  and imaginary parts of its eigen-coordinate, weighted to metres of tip), all divided by ``|yf|``;
* each robust model: elastic modes at rest (``RobustSet.max_residual = None``) or inside a box
  whose sum over modes bounds the residual tip vibration;
* ``|u_j| <= torque`` as variable bounds; ``|u_{j+1} - u_j| <= torque_rate h`` with the jumps
  from 0 at ``t = 0`` and back to 0 at ``tf`` included (the rate of a ZOH torque is defined as the
  jump per sample divided by the sample period);
* ``|eta1(t)| <= tip_deflection`` and ``|theta_dot(t)| <= joint_speed`` at the interior sample
  instants plus any "cut" times added by dense verification (stored as fractions of ``tf`` so
  that they carry over between the ``tf`` of a bisection).
"""

from __future__ import annotations

import math

import numpy as np

from flexopt.direct.spec import DirectSpec
from flexopt.engine.conic import ConicProgram
from flexopt.errors import InvalidInputError
from flexopt.modal import ModalModel, phi1, response_matrix

__all__ = ["DirectProgram", "LIMIT_OUTPUTS"]

#: limit name -> output of the modal model it bounds
LIMIT_OUTPUTS = {"tip_deflection": "eta1", "joint_speed": "theta_dot"}


class DirectProgram:
    """Builds the standard-form program for one ``tf``; holds the verification cuts.

    Parameters
    ----------
    model : ModalModel
        Nominal (design) model.
    spec : DirectSpec
    robust_models : list of ModalModel
        Off-nominal models (empty without ``spec.robust``).
    """

    def __init__(self, model: ModalModel, spec: DirectSpec, robust_models=()):
        self.model = model
        self.spec = spec
        self.robust_models = list(robust_models)
        self.cuts: dict[str, set] = {k: set() for k in LIMIT_OUTPUTS}
        lim = spec.limits
        for key, out in LIMIT_OUTPUTS.items():
            if getattr(lim, key) is not None and out not in model.outputs:
                raise InvalidInputError(f"limits.{key}", f"needs the arm's {out!r} output, but the design plant "
                                                         "is a transfer function (tip only); use the [arm] model "
                                                         "(drop num/den from [plant])")

    @property
    def samples(self) -> int:
        return self.spec.samples

    def edges(self, tf: float) -> np.ndarray:
        return np.linspace(0.0, tf, self.samples + 1)

    def torque_scale(self, tf: float) -> float:
        """``tau_s`` [N m]: the torque limit, else the rigid bang-bang torque for ``tf``."""
        if self.spec.limits.torque is not None:
            return self.spec.limits.torque
        return 4.0 * abs(self.spec.yf) / (self.model.rigid_gain * tf**2)

    @staticmethod
    def terminal_rows(model: ModalModel, edges: np.ndarray):
        """Rows mapping ``u`` to the terminal state in metres of tip, shape (2 + 2 (n_modes - 1), N).

        Row 0: rest tip position ``cp_0 p_0``; row 1: ``cp_0 v_0 tf`` (rigid velocity); then, for each
        elastic mode, ``Re`` and ``Im`` of ``k_i w_i`` (``|k_i w_i|`` is that mode's tip amplitude).
        """
        T = edges[-1]
        h = np.diff(edges)
        c = 0.5 * (edges[:-1] + edges[1:])
        cp0 = model.outputs["tip"][0][0]
        b = model.b
        rows = [cp0 * b[0] * h * (T - c), cp0 * b[0] * h * T]
        lam = model.lam[:, None]
        W = np.exp(lam * (T - edges[None, 1:])) * phi1(lam, h[None]) * b[1:, None]
        W = W * model.mode_amplitude_weights()[:, None]
        for i in range(W.shape[0]):
            rows.append(W[i].real)
            rows.append(W[i].imag)
        return np.array(rows)

    def check_times(self, key: str, tf: float) -> np.ndarray:
        e = self.edges(tf)
        extra = np.array(sorted(self.cuts[key])) * tf
        return np.unique(np.concatenate([e[1:-1], extra]))

    def build(self, tf: float) -> ConicProgram:
        """The program for move time ``tf`` [s] (variables ``w``, plus the peak ``s`` for objective peak)."""
        if not (math.isfinite(tf) and tf > 0):
            raise InvalidInputError("direct.tf", f"must be > 0, got {tf!r}")
        spec, lim = self.spec, self.spec.limits
        N = self.samples
        e = self.edges(tf)
        h = tf / N
        ts = self.torque_scale(tf)
        ay = abs(spec.yf)
        peak = spec.objective == "peak"
        n = N + (1 if peak else 0)
        A_rows, lo, hi = [], [], []

        def add(rows, lower, upper):
            rows = np.atleast_2d(rows)
            if peak:
                rows = np.hstack([rows, np.zeros((rows.shape[0], 1))])
            A_rows.append(rows)
            lo.append(np.broadcast_to(lower, rows.shape[0]).astype(float))
            hi.append(np.broadcast_to(upper, rows.shape[0]).astype(float))

        Tn = self.terminal_rows(self.model, e) * ts / ay
        rhs = np.zeros(Tn.shape[0])
        rhs[0] = spec.yf / ay
        add(Tn, rhs, rhs)
        rob = spec.robust
        for m in self.robust_models:
            Tm = self.terminal_rows(m, e)[2:] * ts / ay
            if rob.max_residual is None:
                add(Tm, 0.0, 0.0)
            else:
                box = rob.max_residual / (math.sqrt(2.0) * (m.n_modes - 1)) / ay
                add(Tm, -box, box)
        if lim.torque_rate is not None:
            D = np.zeros((N + 1, N))
            D[np.arange(N), np.arange(N)] = 1.0
            D[np.arange(1, N + 1), np.arange(N)] -= 1.0
            r = lim.torque_rate * h / ts
            add(D, -r, r)
        for key, out in LIMIT_OUTPUTS.items():
            L = getattr(lim, key)
            if L is None:
                continue
            G = response_matrix(self.model, out, e, self.check_times(key, tf)) * ts / L
            add(G, -1.0, 1.0)
        lbx = np.full(n, -np.inf)
        ubx = np.full(n, np.inf)
        if lim.torque is not None:
            lbx[:N], ubx[:N] = -1.0, 1.0
        g = np.zeros(n)
        R = r = None
        if spec.objective == "energy":  # int tau^2 dt / (tau_s^2 tf) = ||w||^2 / N
            R, r = np.eye(n) / math.sqrt(N), np.zeros(n)
        elif peak:
            g[-1] = 1.0
            Pk = np.hstack([np.eye(N), -np.ones((N, 1))])
            Nk = np.hstack([-np.eye(N), -np.ones((N, 1))])
            A_rows += [Pk, Nk]
            lo += [np.full(N, -np.inf)] * 2
            hi += [np.zeros(N)] * 2
            lbx[-1] = 0.0
        return ConicProgram(g=g, A=np.vstack(A_rows), lba=np.concatenate(lo), uba=np.concatenate(hi),
                            lbx=lbx, ubx=ubx, R=R, r=r)

    def torque_from(self, x: np.ndarray, tf: float) -> np.ndarray:
        """Torque values [N m], shape (N,), from a solution ``x`` of :meth:`build`."""
        return np.asarray(x[: self.samples], float) * self.torque_scale(tf)
