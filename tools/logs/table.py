"""The drive's 100 ms log as a table: columns, CSV/JSONL/Parquet writers, CSV reader.

Columns (units in the names): seq, t_s, cmd_vel_mm_s, act_vel_mm_s, cmd_pos_mm, act_pos_mm,
cmd_trq_pct, act_trq_pct, following_error_mm. Every writer goes through a temporary file and
a rename (tools.logs.atomic), so an interrupted export never leaves half a file.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from tools.errors import ToolsError
from tools.logs.atomic import atomic_output

COLUMNS = (
    "seq",
    "t_s",
    "cmd_vel_mm_s",
    "act_vel_mm_s",
    "cmd_pos_mm",
    "act_pos_mm",
    "cmd_trq_pct",
    "act_trq_pct",
    "following_error_mm",
)
# Log-record field (protocol.vendor.LOG_RECORD) behind each column, with the unit factor.
_FIELDS = {
    "seq": ("seq", 1),
    "t_s": ("t_ms", 1e-3),
    "cmd_vel_mm_s": ("cmd_vel", 1),
    "act_vel_mm_s": ("act_vel", 1),
    "cmd_pos_mm": ("cmd_pos", 1),
    "act_pos_mm": ("act_pos", 1),
    "cmd_trq_pct": ("cmd_trq", 1),
    "act_trq_pct": ("act_trq", 1),
    "following_error_mm": ("following_error", 1),
}
FORMATS = ("csv", "parquet", "jsonl")


class LogTableError(ToolsError, ValueError):
    """A log table that cannot be read or written; the message names the file."""


def records_to_columns(records: np.ndarray) -> dict[str, np.ndarray]:
    """Log records (structured array of LOG_RECORDs) -> columns in engineering units."""
    cols: dict[str, np.ndarray] = {}
    for name in COLUMNS:
        field, factor = _FIELDS[name]
        values = records[field]
        cols[name] = values.astype(np.int64) if name == "seq" else values.astype(np.float64) * factor
    return cols


def _fmt(name: str, value) -> str:
    if name == "seq":
        return str(int(value))
    # float32 values carry ~7 significant digits; repr of the float64 keeps them exactly.
    return repr(float(value))


def write_table(path: str | Path, cols: dict[str, np.ndarray], fmt: str) -> None:
    """Write the columns to ``path`` in ``fmt`` (csv, jsonl or parquet), atomically."""
    if fmt == "csv":
        with atomic_output(path, "w") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(COLUMNS)
            n = len(cols["seq"])
            arrays = [cols[c] for c in COLUMNS]
            for i in range(n):
                w.writerow([_fmt(c, a[i]) for c, a in zip(COLUMNS, arrays)])
    elif fmt == "jsonl":
        with atomic_output(path, "w") as fh:
            n = len(cols["seq"])
            for i in range(n):
                row = {c: (int(cols[c][i]) if c == "seq" else float(cols[c][i])) for c in COLUMNS}
                fh.write(json.dumps(row) + "\n")
    elif fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise LogTableError(
                "Parquet output needs pyarrow, which is not installed: "
                "pip install -e '.[parquet]' in the project's folder (or choose --format csv)") from None
        table = pa.table({c: cols[c] for c in COLUMNS})
        with atomic_output(path, "wb") as fh:
            pq.write_table(table, fh)
    else:
        raise LogTableError(f"unknown format {fmt!r} (choose one of {', '.join(FORMATS)})")


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a log table written by write_table(..., 'csv') (e.g. a session's log.csv)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None or tuple(header) != COLUMNS:
                raise LogTableError(
                    f"{path}:1: not a servotune log table (expected header {','.join(COLUMNS)})")
            rows = []
            for lineno, row in enumerate(reader, start=2):
                if len(row) != len(COLUMNS):
                    raise LogTableError(
                        f"{path}:{lineno}: expected {len(COLUMNS)} values, got {len(row)}")
                try:
                    rows.append([float(v) for v in row])
                except ValueError:
                    raise LogTableError(f"{path}:{lineno}: a value is not a number") from None
    except FileNotFoundError:
        raise LogTableError(f"{path}: no such file") from None
    data = np.array(rows, dtype=np.float64).reshape(-1, len(COLUMNS))
    cols = {c: data[:, i] for i, c in enumerate(COLUMNS)}
    cols["seq"] = cols["seq"].astype(np.int64)
    return cols
