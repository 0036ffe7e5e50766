"""The command line a user expects: --version, plain-words help listing the problem kinds,
solve --quiet/--verbose, several files per solve (one subdirectory each, the largest exit code)."""

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from flexopt.cli import KIND_WORDS, main
from flexopt.registry import PROBLEM_KINDS

from _problem_texts import PLANT_EQ17

ROOT = Path(__file__).resolve().parents[1]
INV = PLANT_EQ17 + "[inversion]\ntf = 2.7\nyf = -0.35\n"
#: below the rigid-body bound 2 sqrt(|yf| / (g tau_max)) = 1.6009 s: a proven "no solution", exit 3, fast
NO_SOLUTION = PLANT_EQ17 + "[limits]\ntorque = 6.139e-3\n[direct]\nyf = -0.35\ntf = 1.0\n"
BAD = "[inversion]\ntf = -1.0\nyf = -0.35\n"  # exit 2, naming inversion.tf
#: reST / Sphinx markup that must not reach a terminal
MARKUP = re.compile(r"``|:(func|class|meth|mod|data|attr):`")


def _write(tmp_path, name, text):
    f = tmp_path / name
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(text)
    return f


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


# ----------------------------------------------------------------- --version, --help
def test_version_is_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert capsys.readouterr().out.strip() == f"flexopt {declared}"


@pytest.mark.parametrize("command", [(), ("model",), ("solve",), ("reproduce",)])
def test_help_is_plain_words_and_lists_the_problem_kinds(capsys, command):
    text = _help(capsys, *command)
    assert not MARKUP.search(text), MARKUP.search(text)
    for table in PROBLEM_KINDS:
        assert f"[{table}]" in text and KIND_WORDS[table] in text
    assert 'README, section "Problem files"' in text
    for code in ("0", "2", "3", "4"):
        assert re.search(rf"^\s+{code}\s+\w", text, re.M), f"exit code {code} not explained"


def test_help_follows_the_registry(capsys, monkeypatch):
    """A kind registered later shows up too (the help reads the registry, not a copy)."""
    monkeypatch.setitem(PROBLEM_KINDS, "demo", "some.module:run")
    assert "[demo]" in _help(capsys, "solve") and "some.module:run" in _help(capsys)


def test_readme_has_the_sections_the_help_points_at():
    readme = (ROOT / "README.md").read_text()
    assert "\n## Problem files\n" in readme
    for table in PROBLEM_KINDS:
        assert re.search(rf"^### `\[{table}\]`", readme, re.M), table
    assert re.search(r"^### `\[evaluate\]`", readme, re.M)


# ----------------------------------------------------------------- solve: default, quiet, verbose
def test_default_output_is_unchanged(tmp_path, capsys):
    f = _write(tmp_path, "p.toml", NO_SOLUTION)
    out = tmp_path / "o"
    assert main(["solve", str(f), "--out", str(out)]) == 3
    cap = capsys.readouterr()
    assert cap.out == f"{f}: status infeasible; results in {out}/\n"
    assert cap.err.startswith("flexopt: no solution: ") and len(cap.err.splitlines()) == 1
    assert json.loads((out / "summary.json").read_text())["status"] == "infeasible"


def test_quiet_prints_nothing_but_errors(tmp_path):
    """Through a real process, so output written by C libraries to file descriptor 1 counts too."""
    good, bad = _write(tmp_path, "good.toml", INV), _write(tmp_path, "bad.toml", BAD)
    proc = subprocess.run([sys.executable, "-m", "flexopt", "solve", "--quiet", str(good), str(bad),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"})
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.splitlines() == [f"flexopt: {bad}: invalid input: inversion.tf: must be a finite number > 0, "
                                        "got -1.0"]
    assert json.loads((tmp_path / "o" / "good" / "summary.json").read_text())["status"] == "optimal"


def test_verbose_reports_each_stage(tmp_path, capsys):
    f = _write(tmp_path, "p.toml", NO_SOLUTION)
    out = tmp_path / "o"
    assert main(["solve", "--verbose", str(f), "--out", str(out)]) == 3
    cap = capsys.readouterr()
    assert cap.out == f"{f}: status infeasible; results in {out}/\n"  # stdout as without --verbose
    stages = [line for line in cap.err.splitlines() if not line.startswith("flexopt: no solution")]
    e = re.escape
    expect = [e(f"reading {f}"), e("problem kind [direct]: " + KIND_WORDS["direct"]), "solving",
              r"solved in [0-9.e+-]+ s: status infeasible", e(f"writing {out}/ (summary.json"),
              e(f"done with {f} in ") + r"[0-9.e+-]+ s: \d+ files in " + e(f"{out}/")]
    assert len(stages) == len(expect), cap.err
    for line, pattern in zip(stages, expect):
        assert re.match("flexopt: " + pattern, line), (line, pattern)


def test_quiet_and_verbose_exclude_each_other(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["solve", "-q", "-v", str(tmp_path / "p.toml")])
    assert exc.value.code == 2  # argparse's usage error
    assert "not allowed with" in capsys.readouterr().err


# ----------------------------------------------------------------- solve: several files
def test_several_files_one_subdirectory_each_and_the_largest_code(tmp_path, capsys):
    bad = _write(tmp_path, "a_bad.toml", BAD)
    nosol = _write(tmp_path, "sub/b_nosol.toml", NO_SOLUTION)
    good = _write(tmp_path, "c_good.toml", INV)
    out = tmp_path / "o"
    code = main(["solve", str(bad), str(nosol), str(good), "--out", str(out)])
    assert code == max(2, 3, 0)  # every file is solved in turn, the failing one does not stop the others
    cap = capsys.readouterr()
    assert cap.out.splitlines() == [f"{nosol}: status infeasible; results in {out / 'b_nosol'}/",
                                    f"{good}: status optimal; results in {out / 'c_good'}/"]
    err = cap.err.splitlines()
    assert err[0].startswith(f"flexopt: {bad}: invalid input: inversion.tf") and len(err) == 2
    assert err[1].startswith(f"flexopt: {nosol}: no solution: ")
    assert sorted(p.name for p in out.iterdir()) == ["b_nosol", "c_good"]
    assert json.loads((out / "c_good" / "summary.json").read_text())["status"] == "optimal"
    assert (out / "c_good" / "trajectory.csv").is_file()


def test_several_files_without_out_go_where_single_solves_would(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = _write(tmp_path, "x/one.toml", NO_SOLUTION), _write(tmp_path, "two.toml", NO_SOLUTION)
    assert main(["solve", str(a), str(b)]) == 3
    capsys.readouterr()
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["one", "two"]


def test_several_files_with_one_stem_are_refused_before_solving(tmp_path, capsys):
    a, b = _write(tmp_path, "x/p.toml", NO_SOLUTION), _write(tmp_path, "y/p.toml", NO_SOLUTION)
    out = tmp_path / "o"
    assert main(["solve", str(a), str(b), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and "same name stem 'p'" in cap.err and len(cap.err.splitlines()) == 1
    assert not out.exists()
