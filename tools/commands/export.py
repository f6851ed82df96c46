"""`servotune export`: the drive's 100 ms log as CSV, Parquet or JSON lines (and a plot).

SOURCE is one of
- a session folder (its log.csv),
- a CAN trace file python-can reads (.log candump, .asc, .blf, .trc, .csv): the log is recovered
  from the SDO uploads of the log buffer (0x2F10:02) recorded in it,
- ``live``: upload the drive's whole log buffer now over --interface/--channel/--node-id.
The output goes to a temporary file that is renamed at the end: an interrupted export never
leaves half a file. Both outputs (-o and --plot) are checked before the source is read, so a
path that cannot be written is one line and nothing is written.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tools.commands.busargs import add_bus_arguments, describe, open_bus
from tools.errors import JobError, UserError

if TYPE_CHECKING:          # annotations only; imported where used
    import numpy as np

# tools.logs.table.FORMATS and tools.logs.trace.TRACE_SUFFIXES, written out so that registering this
# parser (every servotune start) does not import numpy, the trace readers and the emulator's
# log format. tests/vcan/test_cli_start.py checks that they agree.
FORMATS = ("csv", "parquet", "jsonl")
TRACE_SUFFIXES = (".log", ".asc", ".trc", ".csv", ".blf")


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export the drive's 100 ms log (from a session, a CAN trace, or live)",
        description=(
            "Export the drive log with columns seq, t_s, cmd_vel_mm_s, act_vel_mm_s, cmd_pos_mm, "
            "act_pos_mm, cmd_trq_pct, act_trq_pct, following_error_mm. SOURCE is a session "
            "folder, a CAN trace (" + ", ".join(TRACE_SUFFIXES) + ") or 'live'."),
    )
    p.add_argument("source", help="session folder, trace file, or 'live'")
    p.add_argument("-o", "--output", type=Path,
                   help="output file (default: <source name>.<format> in the current folder)")
    p.add_argument("--format", choices=FORMATS, help="output format (default: from -o's suffix, .csv, .parquet "
                   "or .jsonl, another suffix being refused; csv when -o has none)")
    p.add_argument("--plot", type=Path,
                   help="also write velocity against position of the whole log as a PNG")
    add_bus_arguments(p, node_id_default=None, node_id_help=(
        "CANopen node id of the drive, 1..127 (default: the one node whose log a trace holds; "
        "1 live)"))
    p.set_defaults(func=run)


def _stem(source: str) -> str:
    """The default output name's stem: a session folder's name, a trace's stem, or live."""
    if source == "live":
        return "live"
    path = Path(source)
    return path.name if path.is_dir() else path.stem


def _columns_from_source(args) -> dict[str, np.ndarray]:
    from tools.logs.table import LogTableError, read_csv, records_to_columns
    from tools.logs.trace import TraceError, log_from_trace

    src = args.source
    if src == "live":
        return _live(args)
    path = Path(src)
    if path.is_dir():
        log = path / "log.csv"
        if not log.is_file():
            raise UserError(f"{path}: not a session folder (no log.csv in it)")
        try:
            return read_csv(log)
        except LogTableError as exc:
            raise UserError(str(exc)) from None
    if not path.exists():
        raise UserError(f"{path}: no such file or folder")
    try:
        records = log_from_trace(path, args.node_id)
    except TraceError as exc:
        raise UserError(str(exc)) from None
    return records_to_columns(records)


def _plot_title(args, cols: dict[str, np.ndarray]) -> str:
    """What the exported log is: its source, node and the records it spans."""
    seq, t = cols["seq"], cols["t_s"]
    node = f", node {args.node_id}" if args.node_id is not None else ""
    span = (f"seq {int(seq[0])}..{int(seq[-1])}, {float(t[-1] - t[0]):.1f} s"
            if len(seq) else "empty")
    return f"{args.source}{node}: drive log, {len(seq)} records ({span})"


def _check_output(option: str, path: Path) -> None:
    """One line for an output path that cannot be written, before anything is read or written."""
    from tools.logs.atomic import check_writable

    try:
        check_writable(path)
    except IsADirectoryError:
        raise UserError(f"{option} {path}: is a folder; give a file name") from None
    except NotADirectoryError as exc:
        raise UserError(f"{option} {path}: {exc.filename} is not a folder") from None
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot create files in {exc.filename} "
                        f"({exc.strerror})") from None


def _live(args) -> dict[str, np.ndarray]:
    import numpy as np

    from tools.links.base import LinkError
    from tools.links.canopen import CanopenLink
    from tools.logs.table import records_to_columns
    from tools.profiles.profile import DriveProfile

    node = args.node_id or 1
    bus = open_bus(args)
    link = CanopenLink(bus, node, DriveProfile.default(), interface_desc=describe(args))
    try:
        try:
            link.identify()
        except LinkError:
            raise JobError(f"no answer from node {node} on {describe(args)}") from None
        oldest, newest = link.log_bounds()
        chunks = []
        seq = oldest
        print(f"uploading records {oldest}..{newest} ...", file=sys.stderr)
        while seq <= newest:
            try:
                recs = link.read_log(seq, newest - seq + 1)
            except LinkError as exc:
                raise JobError(str(exc)) from None
            if len(recs) == 0:
                break
            chunks.append(recs)
            seq = int(recs["seq"][-1]) + 1
        if not chunks:
            raise JobError(f"the drive's log is empty ({link.description})")
        return records_to_columns(np.concatenate(chunks))
    finally:
        link.close()
        bus.shutdown()


def run(args) -> int:
    from tools.logs.table import LogTableError, write_table

    fmt = args.format
    if fmt is None and args.output is not None and args.output.suffix:
        fmt = args.output.suffix.lower().lstrip(".")
        if fmt not in FORMATS:   # never a CSV under another format's name
            raise UserError(f"-o {args.output}: unknown suffix {args.output.suffix!r}; name the "
                            f"file {', '.join('.' + f for f in FORMATS)} or give --format")
    fmt = fmt or "csv"
    out = args.output or Path(f"{_stem(args.source)}.{fmt}")
    _check_output("-o", out)
    if args.plot:
        _check_output("--plot", args.plot)
    cols = _columns_from_source(args)
    try:
        write_table(out, cols, fmt)
    except LogTableError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise JobError(f"{out}: cannot write ({exc.strerror or exc})") from None
    if args.plot:
        from tools.session.plots import plot_log_velocity_vs_position
        try:
            plot_log_velocity_vs_position(args.plot, cols, _plot_title(args, cols))
        except OSError as exc:
            raise JobError(f"wrote {out}, but not the plot {args.plot} "
                           f"({exc.strerror or exc})") from None
    print(f"wrote {len(cols['seq'])} records to {out}", file=sys.stderr)
    return 0
