"""The studies' shared table writers: the exact bytes of the CSV and markdown layouts."""

from flexopt.studies.tables import markdown_table, write_rows


def test_write_rows_columns_order_and_nan(tmp_path):
    rows = [{"name": "a, b", "x": 0.1, "n": 3, "ok": True}, {"name": "c", "x": float("nan"), "n": 4, "ok": False}]
    assert write_rows(rows, tmp_path / "t.csv").read_bytes() == \
        b'name,x,n,ok\r\n"a, b",0.1,3,True\r\nc,nan,4,False\r\n'
    assert write_rows(rows, tmp_path / "t.csv", ["n", "name", "x", "ok"], nan="").read_bytes() == \
        b'n,name,x,ok\r\n3,"a, b",0.1,True\r\n4,c,,False\r\n'


def test_markdown_table_layout():
    assert markdown_table(["a", "b [s]"], [["x", 1], ["", "2.50"]]) == \
        "| a | b [s] |\n|---|---|\n| x | 1 |\n|  | 2.50 |"
    assert markdown_table(["a"], []) == "| a |\n|---|"


def _min_time_row(**kw):
    from flexopt.studies.min_time import CASES

    row = {"design": "d", "designed_on": "arm", "tf_s": 1.65, "peak_torque": 6.1e-3,
           **{f"residual_{k}": 1e-6 for k in CASES}, "solve_time_s": 0.1, "note": "",
           "torque_end_s": 1.65, "motion_time_s": 1.6, "tf_given": False}
    row.update(kw)
    return row


def test_min_time_table_columns_tf_given_and_a_tip_that_never_settles(tmp_path):
    """New columns (appended to the CSV), "(tf given)" for an input tf, "never" for an infinite
    motion time, CSV ``inf`` and empty NaN cells."""
    import csv
    import math

    from flexopt.studies.min_time import COLUMNS, write_table

    rows = [_min_time_row(design="a", torque_end_s=1.9313, motion_time_s=1.6631),
            _min_time_row(design="b", tf_s=1.65, tf_given=True, motion_time_s=math.inf),
            _min_time_row(design="rigid", residual_nominal=math.nan)]
    csv_path, md_path = write_table(rows, tmp_path)
    with open(csv_path) as fh:
        got = list(csv.DictReader(fh))
    assert tuple(got[0]) == COLUMNS
    assert list(COLUMNS[:11]) == ["design", "designed_on", "tf_s", "peak_torque", "residual_nominal", "residual_EI-5%",
                                  "residual_EI+5%", "residual_rhoA-5%", "residual_rhoA+5%", "solve_time_s", "note"]
    assert got[0]["torque_end_s"] == "1.9313" and got[0]["motion_time_s"] == "1.6631"
    assert got[1]["motion_time_s"] == "inf" and got[1]["tf_given"] == "True"
    assert got[2]["residual_nominal"] == ""
    md = md_path.read_text().splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head[2:5] == ["tf [s]", "torque ends [s]", "motion time [s]"]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in md[2:]]
    assert cells[0][2:5] == ["1.6500", "1.9313", "1.6631"]
    assert cells[1][2] == "1.6500 (tf given)" and cells[1][4].startswith("never")
    assert cells[2][6] == "–"


def test_analytic_vs_optimized_writes_a_dash_where_there_is_no_reference(tmp_path):
    """Formerly 0 in "max abs(tau − tau_ref)" for rows without a reference (reads as agreement)."""
    import csv
    import math

    from flexopt.studies.analytic_vs_optimized import COLUMNS, write_analytic_vs_optimized

    nan = math.nan
    rows = [{"problem": "exact", "method": "analytic", "tf_s": 2.7, "p": 12, "peak_torque": 6.1e-3, "energy": 3.7e-5,
             "max_diff_to_analytic": nan, "solve_time_s": 1e-4, "max_diff_to_exact": 2.6e-17, "status": "optimal"},
            {"problem": "exact", "method": "casadi (precondition = false)", "tf_s": 2.7, "p": 12,
             "peak_torque": 6.1e-3, "energy": 3.7e-5, "max_diff_to_analytic": 2.7e-17, "solve_time_s": 0.02,
             "max_diff_to_exact": nan, "status": "optimal"}]
    csv_path, md_path, _ = write_analytic_vs_optimized(rows, {}, tmp_path)
    with open(csv_path) as fh:
        got = list(csv.DictReader(fh))
    assert tuple(got[0]) == COLUMNS and COLUMNS[:8] == ("problem", "method", "tf_s", "p", "peak_torque", "energy",
                                                         "max_diff_to_analytic", "solve_time_s")
    assert got[0]["max_diff_to_analytic"] == "" and got[1]["max_diff_to_exact"] == ""
    md = md_path.read_text().splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    i, j = head.index("max abs(tau − tau_ref) [N m]"), head.index("max abs(tau − tau_150) [N m]")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in md[2:]]
    assert cells[0][i] == "–" and cells[0][j] == "2.6e-17"
    assert cells[1][i] == "2.7e-17" and cells[1][j] == "–"
    assert "0" not in (cells[0][i], cells[1][j])
