"""Problem-file reader, atomic result writer and the CLI skeleton (exit codes, model --json)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from flexopt import FlexoptError, InvalidInputError
from flexopt.cli import main
from flexopt.io import SolveOutput, TableReader, load_problem, write_results
from flexopt.io.problem import read_arm


def test_table_reader_checks_types_ranges_and_unknown_keys():
    t = TableReader({"tf": 2.7, "n": 4, "name": "x", "v": [1, 2.5], "flag": True}, "inversion")
    assert t.number("tf", positive=True) == 2.7
    assert t.integer("n", minimum=1) == 4
    assert t.string("name", choices=("x", "y")) == "x"
    assert t.numbers("v") == [1.0, 2.5]
    assert t.boolean("flag") is True
    assert t.number("missing", None) is None
    t.finish()
    cases = [
        ({"tf": "2.7"}, lambda r: r.number("tf"), "inversion.tf"),
        ({"tf": -1.0}, lambda r: r.number("tf", positive=True), "inversion.tf"),
        ({"tf": math.nan}, lambda r: r.number("tf"), "inversion.tf"),
        ({"tf": math.inf}, lambda r: r.number("tf"), "inversion.tf"),
        ({"tf": True}, lambda r: r.number("tf"), "inversion.tf"),
        ({"n": 4.0}, lambda r: r.integer("n"), "inversion.n"),
        ({"m": "z"}, lambda r: r.string("m", choices=("a", "b")), "inversion.m"),
        ({"v": [1, "a"]}, lambda r: r.numbers("v"), r"inversion.v\[1\]"),
        ({"v": [1, math.nan]}, lambda r: r.numbers("v"), r"inversion.v\[1\]"),
        ({}, lambda r: r.number("tf"), "inversion.tf"),
        ({"S": [[1, 2], [3]]}, lambda r: r.matrix("S"), "inversion.S"),
    ]
    for data, read, key in cases:
        with pytest.raises(InvalidInputError, match=key):
            read(TableReader(data, "inversion"))
    r = TableReader({"tf": 1.0, "tff": 2.0}, "inversion")
    r.number("tf")
    with pytest.raises(InvalidInputError, match="inversion.tff: unknown key"):
        r.finish()


def test_read_arm_overrides_and_factors():
    p = read_arm(TableReader({"preset": "ist", "ei_factor": 1.05, "tip_mass": 0.01}, "arm"))
    assert p.ei == pytest.approx(0.2005 * 1.05) and p.tip_mass == 0.01
    with pytest.raises(InvalidInputError, match="arm.ei"):
        read_arm(TableReader({"ei": -1.0}, "arm"))
    with pytest.raises(InvalidInputError, match="arm.colour"):
        read_arm(TableReader({"colour": 1.0}, "arm"))


def test_load_problem_errors(tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        load_problem(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[inversion\ntf = 2")
    with pytest.raises(InvalidInputError, match="not valid TOML"):
        load_problem(bad)


def test_write_results_is_atomic_and_refuses_nan(tmp_path):
    out = tmp_path / "run"
    write_results(out, SolveOutput(summary={"status": "optimal", "x": np.float64(1.5)},
                                   columns={"t": np.arange(3.0), "tau": np.zeros(3)}))
    assert json.loads((out / "summary.json").read_text()) == {"status": "optimal", "x": 1.5}
    assert (out / "trajectory.csv").read_text().splitlines()[0] == "t,tau"
    with pytest.raises(FlexoptError, match="non-finite"):
        write_results(out, SolveOutput(summary={"status": "optimal", "x": math.nan}))
    # the earlier complete directory is untouched and no temporary directory is left behind
    assert json.loads((out / "summary.json").read_text())["x"] == 1.5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    with pytest.raises(FlexoptError, match="non-finite"):
        write_results(tmp_path / "run2", SolveOutput(summary={}, columns={"t": np.array([0.0, np.inf])}))
    assert not (tmp_path / "run2").exists()


def test_model_json(capsys):
    assert main(["model", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ("parameters", "transfer_function", "poles", "zeros", "natural_frequencies_rad_s"):
        assert key in rep
    assert rep["transfer_function"]["den"][0] == 1.0
    np.testing.assert_allclose(rep["transfer_function"]["num"], [92.5, 0, -4.924e6, 0, 1.163e10], rtol=1e-3)
    assert rep["parameters"]["link_length"] == 0.5 and rep["parameters"]["hub_radius"] == 0.075
    zeros = sorted(re for re, im in rep["zeros"])
    np.testing.assert_allclose(zeros, [-225.29, -49.77, 49.77, 225.29], rtol=1e-3)
    assert all(len(p) == 2 for p in rep["poles"])
    np.testing.assert_allclose(rep["natural_frequencies_rad_s"], [49.03, 233.17], rtol=2e-4)


def test_model_text(capsys):
    assert main(["model"]) == 0
    out = capsys.readouterr().out
    assert "zeros" in out and "49.77" in out


def test_cli_exit_codes(tmp_path, capsys):
    assert main(["model", "--preset", "unknown"]) == 2
    assert "preset" in capsys.readouterr().err
    assert main(["solve", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    empty = tmp_path / "empty.toml"
    empty.write_text("title = 'nothing'\n")
    assert main(["solve", str(empty)]) == 2
    assert "no problem table" in capsys.readouterr().err


def test_console_script_runs_as_module():
    proc = subprocess.run([sys.executable, "-m", "flexopt", "model", "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "natural_frequencies_rad_s" in json.loads(proc.stdout)
