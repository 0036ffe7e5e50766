"""Problem kinds known to ``flexopt solve``, registered by name and imported lazily; :func:`solve_file`.

A problem file is dispatched on the first of these top-level tables it contains. Each target
is ``"module:function"`` with the signature ``run(doc: dict, source: Path) -> SolveOutput``;
the function validates the document (raising ``InvalidInputError`` naming the key) and solves.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path
from typing import Callable

from flexopt.errors import InvalidInputError
from flexopt.io import load_problem, write_results
from flexopt.io.results import check_output_dir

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


def solve_file(path, out_dir=None, log: Callable[[str], None] | None = None,
               describe: Callable[[str], str] | None = None) -> tuple[Path, dict, int]:
    """Solve one problem file into ``out_dir`` (default ``results/<stem>``).

    Parameters
    ----------
    path : path-like
        The problem file (TOML).
    out_dir : path-like, optional
        Where ``summary.json`` and the other outputs go; default ``results/<stem>``.
    log : callable, optional
        Called with one line of text at each stage (read, dispatch, solve, write), with times;
        ``flexopt solve --verbose`` passes a writer to stderr.
    describe : callable, optional
        Words for a problem kind in the log (default: its runner's ``module:function``).

    Returns
    -------
    out : Path
        The output directory.
    summary : dict
        The run's ``summary.json`` content.
    exit_code : int
        0; 3 no solution; 4 solver failure.
    """
    say = log if log is not None else (lambda msg: None)
    path = Path(path)
    t0 = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else Path("results") / path.stem
    check_output_dir(out)  # before the solve, which may take minutes
    say(f"reading {path}")
    doc = load_problem(path)
    kind, run = runner_for(doc)
    say(f"problem kind [{kind}]: {describe(kind) if describe is not None else PROBLEM_KINDS[kind]}")
    say("solving (the design, then the simulations and evaluations the file asks for)")
    t1 = time.perf_counter()
    output = run(doc, path)
    say(f"solved in {time.perf_counter() - t1:.3g} s: status {output.summary.get('status', '?')}")
    say(f"writing {out}/ (summary.json" + (", trajectory.csv" if output.columns is not None else "")
        + (", figures" if output.figures is not None else "") + ")")
    write_results(out, output)
    say(f"done with {path} in {time.perf_counter() - t0:.3g} s: {len(list(out.iterdir()))} files in {out}/")
    return out, output.summary, output.exit_code
