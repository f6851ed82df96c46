"""The Modbus communication watchdog of the emulated drive, and `tune` over Modbus arming it.

Modbus has no heartbeat: a tuner that dies (SIGKILL, a pulled cable) leaves the axis moving
unless the drive watches the requests itself. Holding register WATCHDOG_ADDRESS holds the
timeout in ms (0 = off, the default, as on vendors' drives); when no request came within it,
the drive stops the axis as a heartbeat loss does (fault reaction, EMCY 0x8130).
"""

from __future__ import annotations

import signal
import time
import uuid

import can
import pytest
from pymodbus.client import ModbusTcpClient

from drive_emulator.cia402_drive import State
from drive_emulator.device import DriveEmulator
from drive_emulator.modbus_server import start_drive_modbus_server
from protocol.vendor_modbus import WATCHDOG_ADDRESS
from tools.links.modbus import ModbusLink
from tools.profiles.profile import DriveProfile

from tests.tools.test_exit_paths import _tune_modbus

pytestmark = pytest.mark.timeout(120)
FAULTED = (State.FAULT_REACTION_ACTIVE, State.FAULT)


@pytest.fixture
def rig():
    bus = can.Bus(interface="virtual", channel=f"watchdog-{uuid.uuid4().hex}")
    drive = DriveEmulator(bus, 1, timing="realtime", speed=40.0, seed=1).start()
    server = start_drive_modbus_server(drive, "127.0.0.1", 0)
    link = ModbusLink("127.0.0.1", server.port, 1, DriveProfile.default(), timeout_s=2.0)
    try:
        yield drive, server, link
    finally:
        link.close()
        server.stop()
        drive.stop()
        bus.shutdown()


def _enabled(link: ModbusLink) -> None:
    link.connect()
    link.start_program("constant")
    link.enable()


def _wait_for_state(drive, states, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if drive.state in states:
            return True
        time.sleep(0.02)
    return False


def test_watchdog_off_by_default_leaves_a_silent_master_running(rig):
    drive, _, link = rig
    _enabled(link)
    assert link.read_watchdog_ms() == 0
    time.sleep(1.0)
    assert drive.state is State.OPERATION_ENABLED


def test_watchdog_stops_the_axis_when_no_request_comes_within_the_timeout(rig):
    drive, _, link = rig
    _enabled(link)
    link.set_watchdog_ms(300)
    assert link.read_watchdog_ms() == 300
    assert _wait_for_state(drive, FAULTED, 5.0)
    assert drive.dictionary.get(0x603F) == 0x8130


def test_watchdog_is_fed_by_requests_and_advance(rig):
    drive, _, link = rig
    _enabled(link)
    link.set_watchdog_ms(300)
    t0 = time.monotonic()
    link.advance(1.5)            # five times the timeout: advance keeps the drive fed
    assert time.monotonic() - t0 >= 1.5
    # it fed it in slices of a quarter of the timeout (75 ms), not of ADVANCE_SLICE_S (250 ms,
    # which left 50 ms for a request to come late, less than a loaded machine takes)
    assert drive.state is State.OPERATION_ENABLED
    assert drive.dictionary.get(0x603F) != 0x8130
    link.set_watchdog_ms(0)


def test_watchdog_register_rejects_a_multi_register_write(rig):
    _, server, _ = rig
    client = ModbusTcpClient("127.0.0.1", port=server.port, timeout=2.0)
    assert client.connect()
    try:
        rsp = client.write_registers(WATCHDOG_ADDRESS, [100, 0], device_id=1)
        assert rsp.isError() and rsp.exception_code == 2
    finally:
        client.close()


def test_a_killed_modbus_tune_leaves_the_axis_stopped_by_the_watchdog(tmp_path, rig):
    drive, server, _ = rig
    job = _tune_modbus(server.port, tmp_path / "t", 20)
    job.wait_for("window  1:")
    assert drive.state is State.OPERATION_ENABLED
    job.signal_and_wait(signal.SIGKILL)
    assert _wait_for_state(drive, FAULTED, 10.0), drive.state


def test_a_modbus_tune_clears_the_watchdog_when_it_ends(tmp_path, rig):
    drive, server, link = rig
    job = _tune_modbus(server.port, tmp_path / "t", 20)
    job.wait_for("window  1:")
    link.connect()
    assert link.read_watchdog_ms() > 0
    job.signal_and_wait(signal.SIGTERM)
    assert link.read_watchdog_ms() == 0
    time.sleep(1.0)
    assert drive.state not in FAULTED


def _polled(watchdog, start: float, until: float, step: float) -> float:
    t = start
    while t < until:
        t += step
        watchdog.poll(t)
    return t


def test_watchdog_counts_watched_time_only():
    from drive_emulator.modbus_server import CommWatchdog
    period = CommWatchdog.POLL_S
    fired = []
    dog = CommWatchdog(on_expiry=lambda: fired.append(1))
    dog.timeout_ms = 300
    dog.feed()
    t0 = dog._last
    dog.poll(t0)
    # the server's own thread stalls for 1 s (a request waits unread in the socket): not the
    # master's silence, so no expiry; the request read after the stall feeds it
    dog.poll(t0 + 1.0)
    assert not fired and dog.stalled_s > 0.9
    dog.feed()
    # a master that is gone: timely polls, no request -> it fires after 300 ms of them
    t = dog._last
    dog.poll(t)
    t = _polled(dog, t, t + 0.29, period)
    assert not fired
    _polled(dog, t, t + 0.03, period)
    assert fired == [1]
    # and when every poll comes late (a loaded machine), it still fires, later, never earlier
    fired.clear()
    dog.feed()
    t = dog._last
    dog.poll(t)
    t = _polled(dog, t, t + 0.3, 3 * period)
    assert not fired
    _polled(dog, t, t + 1.0, 3 * period)
    assert fired == [1]
