"""python-control interoperability: time series as ``control.TimeResponseData``.

The plants go the other way through :func:`flexopt.plant.as_plant` (a SISO
``control.TransferFunction`` or ``control.StateSpace`` becomes a
:class:`~flexopt.plant.TransferFunctionPlant`). The result classes with time series
(:class:`~flexopt.simulate.SimulationResult`, the path-following and MPC runs, the evaluation
runs) have a ``to_control()`` method built on :func:`time_response`, so python-control's plotting
(``data.plot()``), ``data.to_pandas()`` and analysis (``control.step_info(data.outputs[i],
data.time)``) apply to them.
"""

from __future__ import annotations

import numpy as np

from flexopt.errors import InvalidInputError

__all__ = ["time_response"]


def _rows(kind: str, series: dict | None, n: int) -> tuple[np.ndarray | None, list[str] | None]:
    if not series:
        return None, None
    names = list(series)
    rows = [np.asarray(series[k], dtype=float) for k in names]
    for k, r in zip(names, rows):
        if r.shape != (n,):
            raise InvalidInputError(f"{kind}.{k}", f"must have shape ({n},) like the time points, got {r.shape}")
    return np.vstack(rows), names


def time_response(t, outputs: dict, states: dict | None = None, inputs: dict | None = None,
                  title: str | None = None, sysname: str | None = None, success: bool = True,
                  message: str | None = None):
    """A python-control ``TimeResponseData`` from named 1-D time series.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time points [s].
    outputs, states, inputs : dict of str to array_like, shape (N,)
        Named series, in the order given (the names become the labels; time along the last axis
        of ``outputs``, ``states``, ``inputs``: shapes (n_outputs, N), (n_states, N), (n_inputs, N)).
    title, sysname : str, optional
        Passed to ``TimeResponseData``.
    success : bool
        Whether the run that produced the data completed (e.g. the integration reached the end).
    message : str, optional
        Kept as the response's ``message``.

    Returns
    -------
    control.TimeResponseData
        Not squeezed (``outputs`` stays 2-D also for one output), ``plot_inputs`` on.
    """
    import control  # python-control loads in ~0.5 s: only when converting

    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise InvalidInputError("t", f"must be 1-D, got shape {t.shape}")
    y, y_names = _rows("outputs", outputs, t.size)
    if y is None:
        raise InvalidInputError("outputs", "needs at least one series")
    x, x_names = _rows("states", states, t.size)
    u, u_names = _rows("inputs", inputs, t.size)
    return control.TimeResponseData(t, y, states=x, inputs=u, output_labels=y_names, state_labels=x_names,
                                    input_labels=u_names, title=title, sysname=sysname, issiso=False,
                                    squeeze=False, success=success, message=message)
