"""Writing result directories atomically: ``summary.json``, ``trajectory.csv`` and figures."""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from flexopt.errors import FlexoptError, InvalidInputError

__all__ = ["SolveOutput", "write_results", "check_output_dir", "to_jsonable", "diverged_output"]


@dataclass
class SolveOutput:
    """What a problem runner hands to the writer.

    Attributes
    ----------
    summary : dict
        JSON-able summary (numpy scalars and arrays are converted); written as ``summary.json``.
    columns : dict of str -> ndarray, optional
        Equal-length 1-D columns written as ``trajectory.csv`` (header row, in insertion order).
    figures : callable, optional
        ``figures(directory: Path) -> None`` writes PNG files into the directory.
    extra_tables : dict of str -> dict of columns
        Additional CSV files, name (without ``.csv``) -> columns.
    exit_code : int
        0; 3 when the problem is well posed but has no solution; 4 when the solver or a simulation
        failed (e.g. status ``diverged``). The summary says why.
    """

    summary: dict
    columns: dict | None = None
    figures: Callable[[Path], None] | None = None
    extra_tables: dict = field(default_factory=dict)
    exit_code: int = 0


def diverged_output(exc, summary: dict) -> SolveOutput:
    """The result of a run whose simulation diverged: ``summary`` plus status ``diverged``, exit code 4.

    ``exc`` is a :class:`flexopt.errors.SimulationDivergedError`; the summary gains ``status``,
    ``message``, ``backend``, ``backend_status``, ``diverged_at_s`` and ``diverged_state``.
    """
    summary = {**summary, "status": exc.status, "message": str(exc), "backend": exc.backend,
               "backend_status": exc.backend_status, "diverged_at_s": exc.t,
               # a component that is no longer finite is written as null (the files never hold NaN)
               "diverged_state": None if exc.state is None else
               [v if math.isfinite(v) else None for v in exc.state]}
    return SolveOutput(summary=summary, exit_code=exc.exit_code)


def to_jsonable(obj):
    """Convert numpy types, enums and tuples; refuse NaN and infinity."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            raise FlexoptError(f"refusing to write a non-finite number ({v}) into a result file")
        return v
    if hasattr(obj, "value") and isinstance(getattr(obj, "value"), str):  # enums such as Status
        return obj.value
    return obj


def _write_csv(path: Path, columns: dict) -> None:
    names = list(columns)
    data = [np.asarray(columns[n], dtype=float).ravel() for n in names]
    lengths = {d.size for d in data}
    if len(lengths) != 1:
        raise FlexoptError(f"CSV columns of unequal length: {dict(zip(names, map(len, data)))}")
    table = np.column_stack(data)
    if not np.all(np.isfinite(table)):
        bad = [n for n, d in zip(names, data) if not np.all(np.isfinite(d))]
        raise FlexoptError(f"refusing to write non-finite values into {path.name} (columns {bad})")
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.12g")


def check_output_dir(out_dir) -> None:
    """Refuse, before any work, an output directory that :func:`write_results` could not create.

    Nothing is created: the nearest existing ancestor must be a writable directory, and ``out_dir``
    itself, if it exists, a directory.

    Raises
    ------
    InvalidInputError
        Field ``--out``: ``out_dir`` is an existing file, or lies under a file or an unwritable
        directory.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InvalidInputError("--out", f"{str(out_dir)!r} is an existing file, not a directory; "
                                         "give a directory path")
    ancestor = out_dir.absolute()
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InvalidInputError("--out", f"cannot create output directory {str(out_dir)!r}: {str(ancestor)!r} "
                                         "is a file, not a directory; give a directory path")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InvalidInputError("--out", f"cannot create output directory {str(out_dir)!r}: {str(ancestor)!r} "
                                         "is not writable; give a directory you can write to")


def write_results(out_dir, output: SolveOutput) -> Path:
    """Write a result directory atomically (built in a temporary directory, then moved in place).

    An existing directory of the same name is replaced only once the new one is complete.
    """
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    check_output_dir(out_dir)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=parent))
    except OSError as exc:
        raise InvalidInputError("--out", f"cannot create output directory {str(out_dir)!r}: {exc.strerror}") from None
    try:
        text = json.dumps(to_jsonable(output.summary), indent=2, allow_nan=False)
        (tmp / "summary.json").write_text(text + "\n")
        if output.columns is not None:
            _write_csv(tmp / "trajectory.csv", output.columns)
        for name, cols in output.extra_tables.items():
            _write_csv(tmp / f"{name}.csv", cols)
        if output.figures is not None:
            output.figures(tmp)
        if out_dir.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=parent))
            os.replace(out_dir, old / out_dir.name)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
