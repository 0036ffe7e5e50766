"""Command-line interface: ``flexopt model | solve | reproduce | bench`` (and ``flexopt --version``).

Exit codes (every subcommand): 0 success; 2 invalid input (the message names the field or
value and what is allowed); 3 a well-posed problem without a solution; 4 the solver (or a
simulation) failed, the problem may have a solution; 1 anything else. ``flexopt solve`` with
several files exits with the largest of the files' codes (as ``flexopt reproduce`` does).
The help texts are plain words built here (argparse prints them as they are), not docstrings.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import textwrap
import warnings
from importlib import metadata
from pathlib import Path

from flexopt.arm import FlexibleArm, preset
from flexopt.errors import FlexoptError, InvalidInputError
from flexopt.io.problem import TableReader, load_problem, read_arm_model
from flexopt.registry import PROBLEM_KINDS, solve_file
from flexopt.report import format_model_report, model_report
from flexopt.reproduce import reproduce

__all__ = ["main", "version"]

#: exit code -> the words the one-line error message starts with
_KIND = {2: "invalid input", 3: "no solution",
         4: "solver failed (the problem may have a solution)"}

#: problem table -> what it solves, in the help texts (a kind registered without words shows its runner)
KIND_WORDS = {
    "inversion": "stable inversion: a planned tip motion and its bounded torque (limits, minimum time)",
    "direct": "direct torque design: a piecewise-constant torque (energy, peak or minimum time; robust)",
    "mpc": "MPC on the path speed, run in closed loop through the arm",
    "path": "path following: a timing law and an LQR gain, simulated through the arm",
}

_KEYS_HINT = ('The keys of each table are listed in the README, section "Problem files" (one subsection '
              "per table: [inversion], [direct], [path], [mpc], and the optional [arm] and [evaluate]).")

_EXIT_CODES = """\
exit codes:
  0  success
  2  invalid input: the message names the field or value and what is allowed
  3  no solution: the problem is well posed and proven to have none
  4  the solver or a simulation failed: the problem may still have a solution
  1  any other error"""


def version() -> str:
    """The installed distribution's version (``importlib.metadata``)."""
    try:
        return metadata.version("flexopt")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed: pip install -e .)"


def _wrap(text: str, indent: str = "") -> str:
    return textwrap.fill(text, width=88, initial_indent=indent, subsequent_indent=indent)


def _kinds_text() -> str:
    """The problem kinds known now (the registry, in its order) with what each solves."""
    lines = ["problem kinds (the first of these tables in a file decides):"]
    for table, target in PROBLEM_KINDS.items():
        lines.append(f"  [{table}]".ljust(15) + KIND_WORDS.get(table, f"(runner {target})"))
    return "\n".join(lines) + "\n\n" + _wrap(_KEYS_HINT)


def _kind(code: int, status=None) -> str:
    """The words before the message; a diverged simulation (exit 4 too) says so."""
    if code == 4 and str(status) == "diverged":
        return "simulation diverged (the problem may have a solution)"
    return _KIND.get(code, "error")


def _cmd_model(args) -> int:
    if args.arm is not None:
        doc = load_problem(args.arm)
        arm = read_arm_model(TableReader(doc["arm"], "arm") if "arm" in doc else None)
    else:
        arm = FlexibleArm(preset(args.preset))
    rep = model_report(arm)
    print(json.dumps(rep, indent=2) if args.json else format_model_report(rep))
    return 0


@contextlib.contextmanager
def _quiet():
    """Nothing on stdout (Python's and, on a real terminal or pipe, the C libraries' too) and no warnings."""
    fd_saved = None
    if sys.stdout is sys.__stdout__ and sys.stdout is not None:
        try:
            sys.stdout.flush()
            fd_saved = os.dup(1)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)
        except (OSError, ValueError):  # no file descriptor behind stdout
            fd_saved = None
    try:
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        if fd_saved is not None:
            os.dup2(fd_saved, 1)
            os.close(fd_saved)


def _solve_one(path: Path, out_dir, log) -> tuple[Path, dict, int]:
    """Solve one file into ``out_dir`` (default ``results/<stem>``), reporting each stage to ``log``."""
    return solve_file(path, out_dir, log=log, describe=lambda kind: KIND_WORDS.get(kind, PROBLEM_KINDS[kind]))


def _out_dirs(files: list[Path], out) -> list[Path | None]:
    """Where each file's results go: ``--out`` itself for one file, ``--out/<stem>`` for several."""
    if len(files) == 1:
        return [out]
    stems: dict[str, Path] = {}
    for f in files:
        if f.stem in stems:
            raise InvalidInputError("file", f"{stems[f.stem]} and {f} have the same name stem {f.stem!r}: their "
                                            "results would overwrite each other; rename one or solve them in "
                                            "separate runs")
        stems[f.stem] = f
    return [None if out is None else Path(out) / f.stem for f in files]


def _cmd_solve(args) -> int:
    files = [Path(f) for f in args.file]
    several = len(files) > 1

    def log(msg: str) -> None:
        if args.verbose:
            print(f"flexopt: {msg}", file=sys.stderr, flush=True)

    def error(f: Path, code: int, status, message: str) -> None:
        where = f"{f}: " if several else ""
        print(f"flexopt: {where}{_kind(code, status)}: {message}", file=sys.stderr)

    outs = _out_dirs(files, args.out)
    worst = 0
    for k, (f, out_dir) in enumerate(zip(files, outs)):
        if several:
            log(f"file {k + 1} of {len(files)}")
        try:
            with _quiet() if args.quiet else contextlib.nullcontext():
                out, summary, code = _solve_one(f, out_dir, log)
        except FlexoptError as exc:
            error(f, exc.exit_code, getattr(exc, "status", None), str(exc))
            worst = max(worst, exc.exit_code)
            continue
        status = summary.get("status", "?")
        if not args.quiet:
            print(f"{f}: status {status}; results in {out}/", flush=True)
        if code:
            error(f, code, status, summary.get("message", status))
        worst = max(worst, code)
    if several:
        log(f"{len(files)} files, exit code {worst} (the largest of the files' codes)")
    return worst


def _cmd_reproduce(args) -> int:
    return reproduce(Path(args.out), Path(args.problems), fast=args.fast)


def _cmd_bench(args) -> int:
    # deferred: the benchmarks' module is only needed by this command
    from flexopt.bench import format_table, run_bench

    rows, context = run_bench(quick=args.quick, log=lambda msg: print(f"flexopt: {msg}", file=sys.stderr,
                                                                        flush=True))
    print(format_table(rows, context))
    if args.json is not None:
        Path(args.json).write_text(json.dumps({"rows": [r.to_dict() for r in rows], "context": context},
                                              indent=2) + "\n")
    return 0


_BENCH_DESCRIPTION = (
    "Time what decides whether flexopt fits a loop rate: one torque-limited design, one minimum-time "
    "search, one MPC closed loop (per step) and a 5 s evaluation run with a compiled nonlinear closed "
    "loop, each against a baseline measured in the same process (another route of the project for the "
    "same task). Prints one table, ratio = baseline time / time, a footnote per row saying what is "
    "timed and how often, and the machine's load average. Takes about a minute on 2 cores shared with other "
    "jobs, less on idle ones.")

_DESCRIPTION = ("Trajectory design for flexible robot arms: print the arm model, solve a problem file "
                "(TOML), reproduce the founding paper's cases, or time the benchmarks that decide a loop rate.")

_SOLVE_DESCRIPTION = (
    "Solve one or more problem files (TOML). Each is solved in turn; for each, summary.json, "
    "trajectory.csv and figures are written into results/<file stem>/, or into the directory given "
    "with --out. With several files, --out DIR holds one subdirectory per file, DIR/<file stem>/ "
    "(two files with the same stem are refused before anything is solved), a failing file does not "
    "stop the others, and the exit code is the largest of the files' codes. Prints one line per "
    "file, FILE: status S; results in DIR/, and errors on stderr.")


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    p = argparse.ArgumentParser(
        prog="flexopt", formatter_class=fmt, description=_wrap(_DESCRIPTION),
        epilog=(_kinds_text() + "\n\n" + _EXIT_CODES
                + "\n\nRun 'flexopt COMMAND --help' for the options of one command."))
    p.add_argument("--version", action="version", version=f"flexopt {version()}",
                   help="print the installed version of flexopt and exit")
    sub = p.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    m = sub.add_parser(
        "model", help="print the arm model: parameters, transfer function, poles, zeros", formatter_class=fmt,
        description=_wrap("Print the arm model: its parameters, the torque-to-tip transfer function, poles, "
                          "zeros and natural frequencies, of a parameter preset or of the [arm] table of a "
                          "problem file."),
        epilog=_kinds_text() + "\n\n" + _EXIT_CODES)
    g = m.add_mutually_exclusive_group()
    g.add_argument("--preset", default="ist", help="parameter preset (default: ist)")
    g.add_argument("--arm", default=None, metavar="FILE",
                   help="a problem file: print the model of its [arm] table (the IST preset if it has none)")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=_cmd_model)
    s = sub.add_parser("solve", help="solve TOML problem files, write summary.json, trajectory.csv, figures",
                       formatter_class=fmt, description=_wrap(_SOLVE_DESCRIPTION),
                       epilog=_kinds_text() + "\n\n" + _EXIT_CODES)
    s.add_argument("file", nargs="+", help="problem file(s) (TOML)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: results/<file stem>/; with several files: DIR/<file stem>/)")
    v = s.add_mutually_exclusive_group()
    v.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing on stdout and no warnings; errors still go to stderr")
    v.add_argument("-v", "--verbose", action="store_true",
                   help="report each stage (reading, problem kind, solving, writing) with its time on stderr")
    s.set_defaults(func=_cmd_solve)
    r = sub.add_parser(
        "reproduce", help="run every problem in problems/ and write results/ with an index", formatter_class=fmt,
        description=_wrap("Solve every problem file in a directory and run the paper's studies, writing "
                          "each result directory, the comparison tables and an index, results/README.md."),
        epilog=_kinds_text() + "\n\n" + _EXIT_CODES)
    r.add_argument("--out", default="results", help="output directory (default: results/)")
    r.add_argument("--problems", default="problems", help="directory of problem files (default: problems/)")
    r.add_argument("--fast", action="store_true", help="coarser settings, for smoke tests")
    r.set_defaults(func=_cmd_reproduce)
    b = sub.add_parser("bench", help="time a limited design, a minimum-time search, MPC and an evaluation run",
                       formatter_class=fmt, description=_wrap(_BENCH_DESCRIPTION), epilog=_EXIT_CODES)
    b.add_argument("--quick", action="store_true",
                   help="one repetition each and shorter closed loops (a smoke run; the ratios are noisier)")
    b.add_argument("--json", default=None, metavar="FILE",
                   help="also write the rows and the run's context (load, settings) to FILE as JSON")
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except FlexoptError as exc:
        print(f"flexopt: {_kind(exc.exit_code, getattr(exc, 'status', None))}: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
