"""A session that gets no usable data ends with a clear error and the rollback, never hangs.

Two cases the issue found: a Modbus session against a drive in sync timing (nobody advances
its clock: no new log record ever comes) and a second tuner on a drive that another master
switched off. Each session runs in a thread bounded in time; the test checks the error names
the cause, the starting set is back on the drive and the drive is off.
"""

from __future__ import annotations

import json
import threading
import uuid

import can
import pytest

from drive_emulator.cia402_drive import State
from drive_emulator.device import DriveEmulator
from drive_emulator.modbus_server import start_drive_modbus_server
from tools.links.modbus import ModbusLink
from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile
from tools.session.loop import SessionError, SessionOptions, TuningSession

pytestmark = pytest.mark.timeout(120)
PROFILE = DriveProfile.default()


class _Rig:
    def __init__(self, timing: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=f"stalls-{uuid.uuid4().hex}")
        kw = {"speed": 40.0} if timing == "realtime" else {}
        self.drive = DriveEmulator(self.bus, 1, timing=timing, seed=1, **kw).start()
        self.server = start_drive_modbus_server(self.drive, "127.0.0.1", 0)
        self.start_raw = self.raw()

    def link(self) -> ModbusLink:
        link = ModbusLink("127.0.0.1", self.server.port, 1, PROFILE, timeout_s=2.0)
        link.connect()
        return link

    def raw(self) -> dict[str, int]:
        od = self.drive.dictionary
        return {n: int(od.get((PROFILE.params[n].index, PROFILE.params[n].subindex)))
                for n in LOGICAL_PARAMS}

    def close(self) -> None:
        self.server.stop()
        self.drive.stop()
        self.bus.shutdown()


def _run_bounded(session: TuningSession, seconds: float = 60.0) -> BaseException | None:
    """session.run() in a thread; the exception it ended with (None: it returned)."""
    box: dict = {}

    def target() -> None:
        try:
            session.run()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["exc"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"the session hung for {seconds} s"
    return box.get("exc")


def test_modbus_session_on_a_drive_whose_clock_stands_still_ends_on_a_stall(tmp_path):
    rig = _Rig("sync")                      # sync timing: no SYNC over Modbus, time stands
    link = rig.link()
    try:
        session = TuningSession(link, PROFILE, SessionOptions(method="paper", window=200, max_windows=3,
                                                              poll_s=0.2), tmp_path)
        exc = _run_bounded(session)
        assert isinstance(exc, SessionError), exc
        assert "no new log records" in str(exc)
        assert rig.raw() == rig.start_raw
        assert rig.drive.state is not State.OPERATION_ENABLED
        after = json.loads((tmp_path / "params_after.json").read_text())
        held = {k: after["raw"][k] for k in rig.start_raw}    # (+ vel_ff_pct, product method)
        assert held == rig.start_raw and after["status"] == "stalled"
    finally:
        link.close()
        rig.close()


class _SecondMaster(ModbusLink):
    """A link whose drive another master switches off after ``polls`` advances."""

    def __init__(self, *a, other: ModbusLink, polls: int, **kw) -> None:
        super().__init__(*a, **kw)
        self._other, self._polls = other, polls

    def advance(self, seconds: float) -> None:
        self._polls -= 1
        if self._polls == 0:
            self._other.write_controlword(0x0006)     # the other master: shutdown
        super().advance(seconds)


def test_session_on_a_drive_another_master_switched_off_ends_with_not_enabled(tmp_path):
    rig = _Rig("realtime")
    other = rig.link()
    link = _SecondMaster("127.0.0.1", rig.server.port, 1, PROFILE, timeout_s=2.0, other=other,
                         polls=40)
    link.connect()
    try:
        session = TuningSession(link, PROFILE, SessionOptions(method="paper", window=1000, max_windows=20,
                                                              poll_s=0.2), tmp_path)
        exc = _run_bounded(session)
        assert isinstance(exc, SessionError), exc
        assert "not enabled" in str(exc)
        assert rig.raw() == rig.start_raw
        assert rig.drive.state is not State.OPERATION_ENABLED
    finally:
        link.close()
        other.close()
        rig.close()


def test_session_whose_program_stopped_ends_with_program_not_running(tmp_path):
    rig = _Rig("realtime")
    other = rig.link()
    link = rig.link()
    try:
        session = TuningSession(link, PROFILE, SessionOptions(method="paper", window=1000, max_windows=20,
                                                              poll_s=0.2), tmp_path)
        real_advance = link.advance
        calls = {"n": 0}

        def advance(seconds: float) -> None:
            calls["n"] += 1
            if calls["n"] == 30:
                other._write(other._mode, 3)    # another master: profile velocity, no target
            real_advance(seconds)

        link.advance = advance
        exc = _run_bounded(session)
        assert isinstance(exc, SessionError), exc
        assert "program not running" in str(exc)
        assert rig.raw() == rig.start_raw
        assert rig.drive.state is not State.OPERATION_ENABLED
    finally:
        link.close()
        other.close()
        rig.close()
