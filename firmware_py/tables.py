"""Stiffness tables: F_table(R) of the paper's eq. 9, built from the text of CSV data files.

File format (``tables/*.csv``): lines starting with ``#`` are the header (provenance of every
number); the first other line names the columns; one row per stiffness level::

    level,pos_gain_per_s,spd_gain_hz,spd_int_ms,trq_filt_ms
    1,6.7,10.0,120.0,3.75

Extra columns are ignored. The loader checks: the five columns exist; every value is a finite
number > 0; levels strictly increasing; position gain non-decreasing and velocity gain strictly
increasing in level (so the inverse lookup is unique); integral time and torque filter
non-increasing in level (a stiffer level never has a slower integrator or a longer filter).
Violations raise ``TableError`` naming the file, the line and the column. The firmware reads no
file: ``tools.stiffness`` reads the CSV (the packaged default or a user's) and hands the text to
``StiffnessTable.from_text``.
"""

from __future__ import annotations

import csv
import math
from bisect import bisect_right

from firmware_py.errors import TableError

COLUMNS = ("level", "pos_gain_per_s", "spd_gain_hz", "spd_int_ms", "trq_filt_ms")
# Column indices for StiffnessTable.value() (used inside the cycle: no tuples built).
POS_GAIN = 0
SPD_GAIN = 1
SPD_INT = 2
TRQ_FILT = 3

# direction each gain column must follow as the level rises: +1 non-decreasing, +2 strictly
# increasing, -1 non-increasing
_MONOTONE = {"pos_gain_per_s": 1, "spd_gain_hz": 2, "spd_int_ms": -1, "trq_filt_ms": -1}


class StiffnessTable:
    """Piecewise-linear map level -> (pos gain [1/s], spd gain [Hz], spd int [ms], trq filt [ms]).

    Built once (construction may allocate); ``value``/``lookup``/``level_of_spd_gain`` only
    read tuples of floats and are safe inside a cycle (``lookup`` returns a new tuple).
    """

    def __init__(self, rows: list[tuple[float, float, float, float, float]],
                 source: str = "<rows>") -> None:
        self.source = source
        _validate(rows, source, None)
        self.rows = tuple(tuple(float(v) for v in r) for r in rows)
        self.levels = tuple(r[0] for r in self.rows)
        self._cols = tuple(tuple(r[c + 1] for r in self.rows) for c in range(4))
        self.col_min = tuple(min(c) for c in self._cols)
        self.col_max = tuple(max(c) for c in self._cols)

    # --- building from text (the caller reads the file: firmware reads none) -----------
    @classmethod
    def from_text(cls, text: str, source: str = "<text>") -> "StiffnessTable":
        numbered = [(i + 1, line) for i, line in enumerate(text.splitlines())
                    if line.strip() and not line.lstrip().startswith("#")]
        if not numbered:
            raise TableError(f"{source}: no column header line and no rows")
        header_no, header_line = numbered[0]
        header = [h.strip() for h in next(csv.reader([header_line]))]
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise TableError(
                f"{source} line {header_no}: missing column(s) {', '.join(missing)}; "
                f"the header must name {','.join(COLUMNS)}")
        index = [header.index(c) for c in COLUMNS]
        rows, line_nos = [], []
        for line_no, line in numbered[1:]:
            cells = next(csv.reader([line]))
            row = []
            for col, i in zip(COLUMNS, index):
                if i >= len(cells):
                    raise TableError(f"{source} line {line_no}: no value for column {col}")
                try:
                    row.append(float(cells[i]))
                except ValueError:
                    raise TableError(
                        f"{source} line {line_no}: column {col} value {cells[i].strip()!r} "
                        "is not a number") from None
            rows.append(tuple(row))
            line_nos.append(line_no)
        _validate(rows, source, line_nos)
        table = cls.__new__(cls)
        StiffnessTable.__init__(table, rows, source)
        return table

    # --- lookup ---------------------------------------------------------------------------
    def value(self, column: int, level: float) -> float:
        """One column (POS_GAIN, SPD_GAIN, SPD_INT, TRQ_FILT) at a fractional level,
        piecewise linear, clamped at the first and last rows."""
        lv = self.levels
        col = self._cols[column]
        if level <= lv[0]:
            return col[0]
        if level >= lv[-1]:
            return col[-1]
        k = bisect_right(lv, level)          # lv[k-1] <= level < lv[k]
        x0 = lv[k - 1]
        y0 = col[k - 1]
        return y0 + (col[k] - y0) * (level - x0) / (lv[k] - x0)

    def lookup(self, level: float) -> tuple[float, float, float, float]:
        """(pos gain [1/s], spd gain [Hz], spd int [ms], trq filt [ms]) at ``level`` (eq. 9)."""
        return (self.value(POS_GAIN, level), self.value(SPD_GAIN, level),
                self.value(SPD_INT, level), self.value(TRQ_FILT, level))

    def level_of_spd_gain(self, spd_gain: float) -> float:
        """The fractional level whose velocity gain is ``spd_gain`` [Hz] (inverse of the
        SPD_GAIN column, piecewise linear, clamped to the first/last level)."""
        col = self._cols[SPD_GAIN]
        lv = self.levels
        if spd_gain <= col[0]:
            return lv[0]
        if spd_gain >= col[-1]:
            return lv[-1]
        k = bisect_right(col, spd_gain)
        return lv[k - 1] + (lv[k] - lv[k - 1]) * (spd_gain - col[k - 1]) / (col[k] - col[k - 1])

    def __repr__(self) -> str:
        return f"StiffnessTable({self.source!r}, levels {self.levels[0]:g}..{self.levels[-1]:g})"


def _validate(rows, source: str, line_nos: list[int] | None) -> None:
    """Raise TableError for the first problem; ``line_nos`` are file lines (None: row numbers)."""
    if len(rows) < 2:
        raise TableError(f"{source}: needs at least 2 rows, has {len(rows)}")
    if line_nos is None:
        wheres = [f"{source} row {k + 1}" for k in range(len(rows))]
    else:
        wheres = [f"{source} line {n}" for n in line_nos]
    for row, where in zip(rows, wheres):
        if len(row) != len(COLUMNS):
            raise TableError(f"{where}: expected {len(COLUMNS)} values, got {len(row)}")
        for col, v in zip(COLUMNS, row):
            if not math.isfinite(v) or v <= 0.0:
                raise TableError(f"{where}: column {col} must be a finite number > 0, got {v:g}")
    for k in range(1, len(rows)):
        where = wheres[k]
        prev, cur = rows[k - 1], rows[k]
        if not cur[0] > prev[0]:
            raise TableError(
                f"{where}: levels must be strictly increasing "
                f"(level {cur[0]:g} after {prev[0]:g}); "
                "sort the rows by level")
        for c, col in enumerate(COLUMNS[1:], start=1):
            d = cur[c] - prev[c]
            rule = _MONOTONE[col]
            ok = d > 0 if rule == 2 else (d >= 0 if rule == 1 else d <= 0)
            if not ok:
                need = {2: "strictly increase", 1: "not decrease", -1: "not increase"}[rule]
                raise TableError(
                    f"{where}: column {col} must {need} with the level "
                    f"({prev[c]:g} at level {prev[0]:g}, {cur[c]:g} at level {cur[0]:g})")
