"""The one CSV writer and markdown-table formatter of the studies' result tables.

The CSV columns (names and order) and the markdown layout are public: users script against them.
Number formatting stays with each study (it is per column); these helpers only lay the cells out.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

__all__ = ["write_rows", "markdown_table"]


def write_rows(rows: Sequence[dict], path, columns: Sequence[str] | None = None, *, nan: str | None = None) -> Path:
    """Write ``rows`` (one dict per row) to the CSV file ``path`` and return it as a :class:`~pathlib.Path`.

    Parameters
    ----------
    rows : sequence of dict
        Each row's keys must be among ``columns`` (an extra key raises ``ValueError``; a missing one
        is written as an empty cell).
    path : str or Path
        The file (overwritten; its folder must exist).
    columns : sequence of str, optional
        Header and column order; default the keys of the first row, in order.
    nan : str, optional
        Text written for a float NaN (``""``: an empty cell); by default NaN is written as ``nan``.

    Values go to :mod:`csv` unchanged otherwise: floats as ``str`` (the shortest text that reads
    back to the same float), bools as ``True``/``False``; csv's default dialect (``\\r\\n`` line ends).
    """
    path = Path(path)
    columns = list(rows[0]) if columns is None else list(columns)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in rows:
            if nan is not None:
                r = {k: (nan if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            w.writerow(r)
    return path


def markdown_table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """A markdown table: the ``header`` line, the ``|---|`` rule, one line per row of (formatted) cells.

    Cells are written with ``str``, as ``| a | b |``; the lines are joined by ``"\\n"``, with no
    newline at the end.
    """
    line = lambda cells: "| " + " | ".join(map(str, cells)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "---|" * len(header), *map(line, rows)])
