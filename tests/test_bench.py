"""``flexopt bench``: the command runs, and its JSON holds every row with consistent figures.

Nothing here is asserted on a time: only that each timing exists, is finite and positive, and that
the ratio is the row's own baseline / time (to rounding: the two are stored as the same floats).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

from flexopt.bench import BenchRow, format_table

#: The benchmarks the command promises (the exact inversion, the limited design four ways, the two
#: minimum-time searches, the MPC step, the evaluation run and the compiled closed loop).
EXPECTED = {"exact inversion", "limited design", "limited design, cold", "limited design, tf sweep",
            "limited design, limit sweep", "minimum-time search", "minimum-time inversion", "MPC step, median",
            "MPC step, p99", "evaluation run", "nonlinear closed loop"}


def test_bench_quick_writes_every_row(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "flexopt", "bench", "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    rows = doc["rows"]
    assert {r["name"] for r in rows} == EXPECTED
    for r in rows:
        for key in ("time_s", "baseline_s", "ratio"):
            assert math.isfinite(r[key]) and r[key] > 0, (r["name"], key, r[key])
        # ratio is defined as baseline / time; both stored as floats, so only rounding separates them
        assert math.isclose(r["ratio"], r["baseline_s"] / r["time_s"], rel_tol=1e-12), r
        assert r["repeats"] >= 1 and r["what"] and r["baseline"] and r["note"]
    ctx = doc["context"]
    assert ctx["quick"] is True
    assert len(ctx["load_before"]) == 3 and len(ctx["load_after"]) == 3
    # the table on stdout: one line per row, its footnotes and the load
    for r in rows:
        assert r["name"] in proc.stdout
    assert "load average" in proc.stdout
    assert f"[{len(rows)}]" in proc.stdout


def test_table_lists_rows_footnotes_and_load():
    rows = [BenchRow("a", "timed a", 2e-4, "base a", 4e-2, 200.0, 5, "median of 5"),
            BenchRow("b", "timed b", 3.0, "base b", 1.5, 0.5, 1, "one run")]
    ctx = {"load_before": [1.0, 2.0, 3.0], "load_after": [1.5, 2.0, 3.0], "cpu_count": 2, "total_s": 12.0,
           "cpu_s": 10.0}
    text = format_table(rows, ctx)
    lines = text.splitlines()
    assert lines[2].startswith("a") and "200 us" in lines[2] and "40.0 ms" in lines[2] and "200x" in lines[2]
    assert lines[3].startswith("b") and "3.00 s" in lines[3] and "0.5x" in lines[3]
    assert "[1] timed a; baseline: base a. median of 5." in text
    assert "[2] timed b; baseline: base b. one run." in text
    assert "before 1.00/2.00/3.00" in text and "on 2 cores" in text


def test_bench_help_is_plain_words(capsys):
    import re

    import pytest

    from flexopt.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bench", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert not re.search(r"``|:(func|class|meth|mod):`", text)
    assert "--quick" in text and "--json" in text and "baseline" in text
