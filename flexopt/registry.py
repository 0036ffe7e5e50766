"""Problem kinds known to ``flexopt solve``, registered by name and imported lazily; :func:`solve_file`.

A problem file is dispatched on the first of these top-level tables it contains. Each target
is ``"module:function"`` with the signature ``run(doc: dict, source: Path) -> SolveOutput``;
the function validates the document (raising ``InvalidInputError`` naming the key) and solves.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable

from flexopt.errors import InvalidInputError
from flexopt.io import load_problem, write_results

__all__ = ["PROBLEM_KINDS", "register", "runner_for", "solve_file"]

#: top-level table -> "module:function"
PROBLEM_KINDS: dict[str, str] = {
    "inversion": "flexopt.inversion.problem:run",
    "direct": "flexopt.direct.problem:run",
    "mpc": "flexopt.mpc.problem:run",  # before "path": an MPC problem may carry a [path] table too
    "path": "flexopt.pathfollow.problem:run",
}


def register(table: str, target: str) -> None:
    """Register a problem kind (``target`` is ``"module:function"``)."""
    PROBLEM_KINDS[table] = target


def runner_for(doc: dict) -> tuple[str, Callable]:
    """The problem kind and runner for a parsed problem document."""
    for table, target in PROBLEM_KINDS.items():
        if table in doc:
            module, func = target.split(":")
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as exc:
                if exc.name and module.startswith(exc.name):
                    raise InvalidInputError(table, f"problem kind [{table}] is not available in this version") from None
                raise
            return table, getattr(mod, func)
    raise InvalidInputError("problem file", "no problem table found; expected one of "
                            + ", ".join(f"[{t}]" for t in PROBLEM_KINDS))


def solve_file(path, out_dir=None) -> tuple[Path, dict, int]:
    """Solve one problem file into ``out_dir`` (default ``results/<stem>``).

    Returns the directory, the summary and the exit code (0; 3 no solution; 4 solver failure).
    """
    path = Path(path)
    doc = load_problem(path)
    _, run = runner_for(doc)
    output = run(doc, path)
    out = Path(out_dir) if out_dir is not None else Path("results") / path.stem
    write_results(out, output)
    return out, output.summary, output.exit_code
