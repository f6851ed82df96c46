"""The CANopen link in lockstep when the emulated drive is behind its SYNCs (a busy machine).

In lockstep every SYNC is simulated when the drive reaches it, so a request sent right after a
burst of SYNCs waits behind them. ``servotune bench --part session`` read 0x6041 right after a
200 s advance (20,000 SYNCs) and failed with "no SDO response ... (3 attempts)" on most runs.
The tests repeat that pattern with an SDO timeout far shorter than the drive needs to work
through the burst, which is what a busy machine does to the default timeout.
"""

from __future__ import annotations

import time

import can
import pytest

from protocol.canbus import CanPort
from protocol.errors import SdoTimeoutError
from protocol.od import DataType
from protocol.sdo import SdoClient
from tools.links.base import DriveLost
from tools.links.canopen import CanopenLink
from tools.profiles.profile import DriveProfile

TIMEOUT_S = 0.02          # far below the time 20,000 SYNCs take the emulator (seconds)


def test_lockstep_read_after_a_200_s_advance_waits_for_the_busy_drive(emulated_drive):
    drive = emulated_drive("link-load", timing="sync")
    bus = drive.bus()
    link = CanopenLink(bus, 1, DriveProfile.default(), lockstep=True, sdo_timeout_s=TIMEOUT_S,
                       sdo_retries=2)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        t0 = time.monotonic()
        link.advance(200.0)                     # 20,000 SYNCs, sent at once
        sw = link.statusword()                  # queued behind all of them
        behind_s = time.monotonic() - t0
        assert behind_s > 10 * TIMEOUT_S        # the drive really was behind the timeout
        assert sw & 0x6F == 0x27                # OPERATION ENABLED: the answer, not a timeout
        assert drive.emulator.sim_time_s == pytest.approx(200.0, abs=1.0)
        assert link._sdo.busy_waits > 0         # it waited on a busy drive, and said so
        oldest, newest = link.log_bounds()
        assert newest - oldest + 1 >= 1990      # 100 ms records of the 200 s, none lost
    finally:
        link.close()


def test_a_real_drive_link_keeps_its_timeout(emulated_drive):
    """Outside lockstep (a real drive) a silent node is lost after the timeout and retries."""
    drive = emulated_drive("link-load-real", timing="sync", start=False)   # never answers
    bus = drive.bus()
    link = CanopenLink(bus, 1, DriveProfile.default(), lockstep=False, sdo_timeout_s=TIMEOUT_S,
                       sdo_retries=1)
    try:
        t0 = time.monotonic()
        with pytest.raises(DriveLost):
            link.statusword()
        assert time.monotonic() - t0 < 1.0
    finally:
        link.close()


def test_busy_server_is_waited_for_only_while_busy_says_so():
    """SdoClient ``busy``: a silent server is waited for while busy() is True, then the
    request times out as without it; busy_limit_s bounds the wait."""
    channel = f"sdo-busy-{time.monotonic_ns()}"
    master = can.Bus(interface="virtual", channel=channel)
    port = CanPort(master)
    calls = []

    def busy() -> bool:
        calls.append(time.monotonic())
        return len(calls) <= 5               # alive for five extensions, then gone

    client = SdoClient(port, 5, timeout=TIMEOUT_S, retries=0, busy=busy, busy_limit_s=30.0)
    try:
        t0 = time.monotonic()
        with pytest.raises(SdoTimeoutError):
            client.read(0x1000, 0, DataType.UNSIGNED32)
        waited = time.monotonic() - t0
        assert client.busy_waits == 5
        assert waited >= 6 * TIMEOUT_S * 0.9  # the timeout plus five extensions
        limited = SdoClient(port, 5, timeout=TIMEOUT_S, retries=0, busy=lambda: True,
                            busy_limit_s=0.2)
        t0 = time.monotonic()
        with pytest.raises(SdoTimeoutError):
            limited.read(0x1000, 0, DataType.UNSIGNED32)
        assert 0.2 <= time.monotonic() - t0 < 2.0
        limited.close()
    finally:
        client.close()
        port.close()
        master.shutdown()


class DroppingBus(can.BusABC):
    """A virtual bus that loses the frames ``drop(msg)`` picks (a test shim for a lossy bus)."""

    def __init__(self, channel: str, drop) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel)
        self._drop = drop
        self.dropped = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        msg = self._inner.recv(timeout)
        if msg is not None and self._drop(msg):
            self.dropped += 1
            return None, False
        return msg, False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


@pytest.mark.parametrize("block", [False, True])
def test_a_log_read_broken_by_a_lost_frame_is_read_again_from_the_last_good_record(
        emulated_drive, block):
    """One SDO frame of a log upload is lost on the way: the link reads the same records again
    from the same sequence number, and the session gets every record once."""
    drive = emulated_drive("link-lossy", timing="sync")
    armed = {"on": False}

    def drop(msg: can.Message) -> bool:
        # the first segment of the upload that follows the arming (segmented: scs 0; block: a
        # data segment, whose first byte is its sequence number 1..127 with bit 7 = last)
        if not armed["on"] or msg.arbitration_id != 0x581 or not msg.data:
            return False
        first = msg.data[0]
        is_segment = (first >> 5 == 0) if not block else (0 < (first & 0x7F) and first >> 5 != 6
                                                          and first >> 5 != 4)
        if is_segment and len(msg.data) == 8:
            armed["on"] = False
            return True
        return False

    bus = DroppingBus(drive.channel, drop)
    link = CanopenLink(bus, 1, DriveProfile.default(), lockstep=False, sdo_timeout_s=0.2,
                       block_upload=block)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        for _ in range(3000):                   # 30 s of drive time: 300 records
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        deadline = time.monotonic() + 60.0
        while drive.emulator.sim_time_s < 29.9 and time.monotonic() < deadline:
            time.sleep(0.02)
        oldest, newest = link.log_bounds()
        assert newest - oldest + 1 >= 250
        armed["on"] = True
        recs = link.read_log(oldest, newest - oldest + 1)
        assert bus.dropped == 1
        if not block:        # a lost segment breaks a segmented upload: read again
            assert link.log_retries == 1
        # (a block upload may also recover inside the transfer: its acknowledge names the last
        # segment received and the server sends the rest again)
        again = link.read_log(oldest, newest - oldest + 1)      # nothing lost this time
        assert len(recs) >= 1 and recs.tobytes() == again.tobytes()
        seq = recs["seq"].astype(int)
        assert list(seq) == list(range(oldest, oldest + len(seq)))
    finally:
        link.close()
        bus.shutdown()
