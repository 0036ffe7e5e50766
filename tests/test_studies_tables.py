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
