"""The ``[plant]`` table of a problem file: ``preset = "ist"`` or ``num``/``den`` (highest power first)."""

from __future__ import annotations

from flexopt.errors import InvalidInputError
from flexopt.io.problem import TableReader
from flexopt.plant import TransferFunctionPlant

__all__ = ["read_plant_table"]


def read_plant_table(table: TableReader | None) -> TransferFunctionPlant | None:
    """A ``[plant]`` table: ``num`` and ``den`` give a plant; absent or ``preset = "ist"`` give None
    (the caller then uses the arm model)."""
    if table is None:
        return None
    preset = table.string("preset", None)
    if preset is not None:
        if table.has("num") or table.has("den"):
            raise InvalidInputError(table.key("preset"), "give either preset or num/den, not both")
        if preset != "ist":
            raise InvalidInputError(table.key("preset"), f"unknown preset {preset!r}; allowed: 'ist'")
        table.finish()
        return None
    num = table.numbers("num")
    den = table.numbers("den")
    table.finish()
    return TransferFunctionPlant(num, den, name="plant")
