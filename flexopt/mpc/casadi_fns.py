"""The MPC's prediction along a plan as a CasADi function, for the IPOPT forms.

The reference MPC (:mod:`flexopt.mpc.reference`) and the offline optimum
(:func:`flexopt.mpc.baselines.offline_optimum`) both hand IPOPT the torque (and the reference MPC
also the path error) along a plan of path accelerations, from
:meth:`~flexopt.mpc.model.PredictionModel.linearise`: value and exact Jacobian, wrapped in a
:class:`casadi.Callback`. :func:`prediction_callback` is that wrapper, for both.
"""

from __future__ import annotations

import numpy as np

from flexopt.errors import InvalidInputError
from flexopt.validate import string

__all__ = ["prediction_callback", "PREDICTION_OUTPUTS"]

#: what :func:`prediction_callback` can stack: the torque ``u`` and the path error ``e`` (``nf``
#: points each, the linearisation's ``u`` / ``du_da`` and ``e`` / ``de_da``)
PREDICTION_OUTPUTS = {"u": ("u", "du_da"), "e": ("e", "de_da")}


def prediction_callback(model, outputs=("u", "e"), *, name: str = "mpc_prediction", state=None):
    """``a (N) -> [outputs...]`` along the plan ``a`` from a state, with its exact Jacobian.

    Parameters
    ----------
    model : PredictionModel
        The prediction (``N`` moves, ``nf`` points).
    outputs : sequence of {"u", "e"}
        What is stacked, in order (:data:`PREDICTION_OUTPUTS`): the output has ``nf`` entries per name.
    name : str
        CasADi name of the function (its Jacobian is ``name + "_jac"``).
    state : tuple, optional
        ``(x, gamma, gamma_dot, omega)`` the plan starts from, the arguments of
        :meth:`~flexopt.mpc.model.PredictionModel.linearise` before the plan; it can be set (or changed
        before each solve) by the returned object's ``set_state``.

    Returns
    -------
    casadi.Callback
        Call it on an ``(N, 1)`` CasADi expression. Its ``lin(a)`` is the linearisation at the plan
        ``a`` (numpy), cached for the last plan; ``set_state(state)`` sets the state and clears the cache.
        Keep the object alive as long as the NLP built on it (CasADi holds a raw pointer).

    Raises
    ------
    InvalidInputError
        ``outputs`` empty or naming something else than :data:`PREDICTION_OUTPUTS` (field ``outputs``).
    """
    import casadi as ca  # deferred: CasADi only for the IPOPT forms

    outputs = tuple(outputs)
    if not outputs:
        raise InvalidInputError("outputs", f"got {outputs!r}: name at least one of {sorted(PREDICTION_OUTPUTS)}")
    for o in outputs:
        string("outputs", o, tuple(PREDICTION_OUTPUTS))
    values = [PREDICTION_OUTPUTS[o][0] for o in outputs]
    derivatives = [PREDICTION_OUTPUTS[o][1] for o in outputs]
    N, n_out = model.N, model.nf * len(outputs)

    class _Jac(ca.Callback):
        def __init__(self, owner):
            ca.Callback.__init__(self)
            self.owner = owner
            self.construct(name + "_jac", {})

        def get_n_in(self):
            return 2

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(N, 1) if i == 0 else ca.Sparsity(n_out, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(n_out, N)

        def eval(self, arg):
            lin = self.owner.lin(np.array(arg[0]).ravel())
            return [np.vstack([getattr(lin, d) for d in derivatives])]

    class _Prediction(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.state = state
            self._cache = (None, None)
            self._jacs = []
            self.construct(name, {"enable_fd": False})

        def set_state(self, new_state):
            """The state ``(x, gamma, gamma_dot, omega)`` the plan starts from; clears the cache."""
            self.state = new_state
            self._cache = (None, None)

        def lin(self, a):
            key, val = self._cache
            if key is None or not np.array_equal(key, a):
                val = model.linearise(*self.state, a)
                self._cache = (a.copy(), val)
            return val

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(N, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(n_out, 1)

        def eval(self, arg):
            lin = self.lin(np.array(arg[0]).ravel())
            return [np.concatenate([getattr(lin, v) for v in values])]

        def has_jacobian(self, *args):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            jac = _Jac(self)
            self._jacs.append(jac)  # CasADi keeps only a raw pointer: keep the Python object alive
            return jac

    return _Prediction()
