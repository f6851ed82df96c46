"""Run one tuning session over CANopen on an open bus: trace, link, session, report."""

from __future__ import annotations

import datetime as _dt
import sys
from pathlib import Path

import can

from tools.links.base import LinkError
from tools.links.canopen import CanopenLink
from tools.profiles.profile import DriveProfile
from tools.session.report import write_report
from tools.session.loop import SessionOptions, TuningSession

TRACE_FORMATS = ("blf", "log")


def default_out_dir(prefix: str = "session") -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("servotune_out") / f"{prefix}-{stamp}"


def _run_and_report(session: TuningSession, true_inertia_ratio_pct: float | None) -> dict:
    """session.run(), then report.md and the plots; an interrupted session reports too."""
    try:
        result = session.run()
    except KeyboardInterrupt:
        if session.result is not None:       # rolled back: say so in report.md
            session.result["true_inertia_ratio_pct"] = true_inertia_ratio_pct
            write_report(session, session.result)
        raise
    result["true_inertia_ratio_pct"] = true_inertia_ratio_pct
    write_report(session, result)
    return result


def run_canopen_session(
    bus: can.BusABC,
    node_id: int,
    profile: DriveProfile,
    options: SessionOptions,
    out_dir: Path,
    *,
    interface_desc: str,
    lockstep: bool,
    trace_format: str = "blf",
    quiet: bool = False,
    true_inertia_ratio_pct: float | None = None,
    sdo_timeout_s: float = 0.5,
    heartbeat_timeout_s: float = 1.0,
    stream=None,
) -> dict:
    """One whole session on ``bus``; returns the scenario record (the JSON schema's entry)."""
    stream = stream or sys.stderr
    out_dir.mkdir(parents=True, exist_ok=True)
    trace = can.Logger(str(out_dir / f"trace.{trace_format}"))

    def progress(line: str) -> None:
        if not quiet:
            print(f"[{options.name}] {line}", file=stream, flush=True)

    link = CanopenLink(bus, node_id, profile, interface_desc=interface_desc, lockstep=lockstep,
                       trace=trace, sdo_timeout_s=sdo_timeout_s,
                       consumer_timeout_ms=int(heartbeat_timeout_s * 1000))
    try:
        ident = link.connect()
        progress(f"found {link.description}: vendor 0x{ident.vendor_id:08X} product "
                 f"0x{ident.product_code:08X} {ident.device_name!r}")
        session = TuningSession(link, profile, options, out_dir, progress=progress)
        result = _run_and_report(session, true_inertia_ratio_pct)
        return result
    finally:
        try:
            link.close()
        finally:
            trace.stop()


def run_modbus_session(host: str, port: int, unit: int, profile: DriveProfile,
                       options: SessionOptions, out_dir: Path, *, quiet: bool = False,
                       stream=None) -> dict:
    """One whole session over Modbus TCP (no CAN trace: the folder has no trace file)."""
    from tools.links.modbus import ModbusLink

    stream = stream or sys.stderr
    out_dir.mkdir(parents=True, exist_ok=True)

    def progress(line: str) -> None:
        if not quiet:
            print(f"[{options.name}] {line}", file=stream, flush=True)

    link = ModbusLink(host, port, unit, profile)
    try:
        ident = link.connect()
        progress(f"found {link.description}: vendor 0x{ident.vendor_id:08X} product "
                 f"0x{ident.product_code:08X}")
        session = TuningSession(link, profile, options, out_dir, progress=progress)
        return _run_and_report(session, None)
    finally:
        link.close()


__all__ = ["LinkError", "run_canopen_session", "run_modbus_session", "default_out_dir", "TRACE_FORMATS"]
