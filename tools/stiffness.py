"""Stiffness tables read from their CSV files for the firmware (which reads no file itself).

``default_table()`` is the packaged 400 W table (``tables/stiffness_400w.csv``, shipped inside the
installed ``tables`` package); ``table_from_csv(path)`` reads a user's table. Both hand the text to
``firmware_py.tables.StiffnessTable.from_text``, which checks it and names file, line and column.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from firmware_py.errors import TableError
from firmware_py.tables import StiffnessTable

DEFAULT_TABLE = "stiffness_400w.csv"


def default_table() -> StiffnessTable:
    """The packaged 400 W table."""
    text = resources.files("tables").joinpath(DEFAULT_TABLE).read_text(encoding="utf-8")
    return StiffnessTable.from_text(text, f"tables/{DEFAULT_TABLE}")


def table_from_csv(path: str | Path) -> StiffnessTable:
    """The table in the CSV file ``path``; TableError when it cannot be read or is not valid."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TableError(f"{path}: cannot read stiffness table ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise TableError(f"{path}: not a text file (UTF-8 CSV expected)") from None
    return StiffnessTable.from_text(text, str(path))
