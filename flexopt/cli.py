"""Command-line interface: ``flexopt model | solve | reproduce``.

Exit codes (every subcommand): 0 success; 2 invalid input (the message names the field or
value and what is allowed); 3 a well-posed problem without a solution; 4 the solver (or a
simulation) failed, the problem may have a solution; 1 anything else.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flexopt.arm import FlexibleArm, preset
from flexopt.errors import FlexoptError
from flexopt.io.problem import TableReader, load_problem, read_arm_model
from flexopt.registry import solve_file
from flexopt.report import format_model_report, model_report
from flexopt.reproduce import reproduce

__all__ = ["main"]

#: exit code -> the words the one-line error message starts with
_KIND = {2: "invalid input", 3: "no solution",
         4: "solver failed (the problem may have a solution)"}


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


def _cmd_solve(args) -> int:
    out, summary, code = solve_file(args.file, args.out)
    status = summary.get("status", "?")
    print(f"{args.file}: status {status}; results in {out}/")
    if code:
        print(f"flexopt: {_kind(code, status)}: {summary.get('message', status)}", file=sys.stderr)
    return code


def _cmd_reproduce(args) -> int:
    return reproduce(Path(args.out), Path(args.problems), fast=args.fast)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flexopt", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("model", help="print the arm model: parameters, transfer function, poles, zeros")
    g = m.add_mutually_exclusive_group()
    g.add_argument("--preset", default="ist", help="parameter preset (default: ist)")
    g.add_argument("--arm", default=None, metavar="FILE",
                   help="a problem file: print the model of its [arm] table (the IST preset if it has none)")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=_cmd_model)
    s = sub.add_parser("solve", help="solve a TOML problem file, write summary.json, trajectory.csv, figures")
    s.add_argument("file", help="problem file (TOML)")
    s.add_argument("--out", default=None, help="output directory (default: results/<file stem>/)")
    s.set_defaults(func=_cmd_solve)
    r = sub.add_parser("reproduce", help="run every problem in problems/ and write results/ with an index")
    r.add_argument("--out", default="results", help="output directory (default: results/)")
    r.add_argument("--problems", default="problems", help="directory of problem files (default: problems/)")
    r.add_argument("--fast", action="store_true", help="coarser settings, for smoke tests")
    r.set_defaults(func=_cmd_reproduce)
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
