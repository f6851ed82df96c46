"""Run one tuning session over CANopen on an open bus: trace, link, session, report."""

from __future__ import annotations

import datetime as _dt
import sys
from pathlib import Path

import can

from tools import interrupt
from tools.links.base import LinkError
from tools.links.canopen import CanopenLink
from tools.links.cia402 import Cia402Link
from tools.profiles.profile import DriveProfile
from tools.session.report import write_report
from tools.session.loop import SessionError, SessionOptions, TuningSession

TRACE_FORMATS = ("blf", "log")
# The drive's Modbus watchdog while a session runs [ms]: the link sends a request at least every
# 0.25 s (ModbusLink.ADVANCE_SLICE_S), a window's evaluation takes well under a second.
MODBUS_WATCHDOG_MS = 3000


def default_out_dir(prefix: str = "session") -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("servotune_out") / f"{prefix}-{stamp}"


class _PendingTrace(can.Listener):
    """The session's CAN trace: frames are held until ``open()`` names the file (once the drive
    answered), then written there with every later frame; a failed connect writes nothing."""

    def __init__(self) -> None:
        self._held: list[can.Message] = []
        self._logger: can.Listener | None = None

    def open(self, path: Path) -> None:
        self._logger = can.Logger(str(path))
        for msg in self._held:
            self._logger.on_message_received(msg)
        self._held = []

    def on_message_received(self, msg: can.Message) -> None:
        if self._logger is None:
            self._held.append(msg)
        else:
            self._logger.on_message_received(msg)

    def stop(self) -> None:
        if self._logger is not None:
            self._logger.stop()


def _run_and_report(session: TuningSession, true_inertia_ratio_pct: float | None,
                    done_with_drive=lambda: None, facts: dict | None = None) -> dict:
    """session.run(), ``done_with_drive()``, then report.md and the plots; an interrupted
    session reports too. ``facts``: what the caller knows of the drive that the session cannot
    read (an emulator's noise seed and its source), added to the record before the report."""
    try:
        result = session.run()
    except (KeyboardInterrupt, SessionError):
        done_with_drive()
        if session.result is not None:       # rolled back: say so in report.md
            session.result["true_inertia_ratio_pct"] = true_inertia_ratio_pct
            session.result.update(facts or {})
            write_report(session, session.result)
        raise
    done_with_drive()
    result["true_inertia_ratio_pct"] = true_inertia_ratio_pct
    result.update(facts or {})
    interrupt.pause_at("report")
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
    observer=None,
    facts: dict | None = None,
) -> dict:
    """One whole session on ``bus``; returns the scenario record (the JSON schema's entry),
    with ``facts`` (see ``_run_and_report``) in it."""
    stream = stream or sys.stderr
    trace = _PendingTrace()     # the folder and the trace file only once the drive answered

    def progress(line: str) -> None:
        if not quiet:
            print(f"[{options.name}] {line}", file=stream, flush=True)

    # a profile with a master-side data path ([motion]): the link moves and samples the axis
    link_cls = Cia402Link if profile.data_path == "master" else CanopenLink
    link = link_cls(bus, node_id, profile, interface_desc=interface_desc, lockstep=lockstep,
                    trace=trace, sdo_timeout_s=sdo_timeout_s,
                    consumer_timeout_ms=int(heartbeat_timeout_s * 1000),
                    drive_consumer_ms=max(1000, int(heartbeat_timeout_s * 1000)))
    try:
        interrupt.pause_at("connect")
        ident = link.connect()
        out_dir.mkdir(parents=True, exist_ok=True)
        trace.open(out_dir / f"trace.{trace_format}")
        progress(f"found {link.description}: vendor 0x{ident.vendor_id:08X} product "
                 f"0x{ident.product_code:08X} {ident.device_name!r}")
        session = TuningSession(link, profile, options, out_dir, progress=progress,
                                observer=observer)
        result = _run_and_report(session, true_inertia_ratio_pct, facts=facts)
        if isinstance(link, Cia402Link):
            result["sampling"] = link.figures()
            if profile.master.store and result.get("status") == "converged":
                link.store()
        return result
    finally:
        try:
            link.close()
        finally:
            trace.stop()


def run_modbus_session(host: str, port: int, unit: int, profile: DriveProfile,
                       options: SessionOptions, out_dir: Path, *, quiet: bool = False,
                       stream=None, observer=None) -> dict:
    """One whole session over Modbus TCP (no CAN trace: the folder has no trace file)."""
    from tools.links.modbus import ModbusLink

    stream = stream or sys.stderr

    def progress(line: str) -> None:
        if not quiet:
            print(f"[{options.name}] {line}", file=stream, flush=True)

    link = ModbusLink(host, port, unit, profile)
    armed = False

    def disarm() -> None:           # the report and the plots send no request
        nonlocal armed
        if armed:
            armed = False
            link.set_watchdog_ms(0)

    try:
        interrupt.pause_at("connect")
        ident = link.connect()
        out_dir.mkdir(parents=True, exist_ok=True)     # only once the drive answered
        progress(f"found {link.description}: vendor 0x{ident.vendor_id:08X} product "
                 f"0x{ident.product_code:08X}")
        armed = _arm_watchdog(link, progress)
        session = TuningSession(link, profile, options, out_dir, progress=progress,
                                observer=observer)
        return _run_and_report(session, None, disarm)
    finally:
        try:
            disarm()
        except LinkError:
            pass                    # the drive is gone: its watchdog has stopped the axis
        link.close()


def _arm_watchdog(link, progress) -> bool:
    """Arm the drive's Modbus communication watchdog (MODBUS_WATCHDOG_MS); False when the
    drive has none (exception 02: no such register) and the session runs without it."""
    from tools.links.modbus import RegisterRefused

    try:
        link.set_watchdog_ms(MODBUS_WATCHDOG_MS)
    except RegisterRefused as exc:
        if exc.exception_code != 0x02:
            raise
        progress("warning: the drive has no Modbus communication watchdog: if this process "
                 "dies, nothing stops the axis")
        return False
    return True


__all__ = ["LinkError", "run_canopen_session", "run_modbus_session", "default_out_dir", "TRACE_FORMATS"]
