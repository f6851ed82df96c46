"""python-can's socketcan bus against can-utils on a real vcan0: separate processes, a kernel.

Expected frames are written out by hand in can-utils' own notation (``ID#DATA``, 3 hex digits
for an 11-bit id, 8 for a 29-bit one, ``R`` for a remote frame), not taken from our code.
"""

from __future__ import annotations

import time

import can
import pytest

from tests.vcan.conftest import WAIT_S, run_tool

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(240)]

# (python-can message, the line candump -L must print after the timestamp and channel)
SENT = [
    (can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False),
     "123#DEADBEEF"),
    (can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
     "1ABCDEF0#0001020304050607"),
    (can.Message(arbitration_id=0x000, data=b"", is_extended_id=False), "000#"),
    (can.Message(arbitration_id=0x456, is_remote_frame=True, dlc=0, is_extended_id=False),
     "456#R"),
    (can.Message(arbitration_id=0x603, data=bytes.fromhex("4018100100000000"),
                 is_extended_id=False), "603#4018100100000000"),
]


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))


def _recv_n(bus: can.BusABC, n: int, timeout_s: float = WAIT_S) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(timeout=1.0)
        if m is not None:
            got.append(m)
    return got


def test_python_can_frames_are_recorded_by_candump_in_its_log_format(bus, candump):
    rec = candump()
    rec.wait_ready(bus)
    for msg, _ in SENT:
        bus.send(msg)
    rec.wait_count(len(SENT))
    lines = rec.recorded_lines()
    assert [ln.split(" ", 2)[1:] for ln in lines] == [["vcan0", text] for _, text in SENT]
    assert all(ln.startswith("(") and ln.split(" ")[0].endswith(")") for ln in lines)
    # The same recording read back by python-can's reader of candump .log files.
    assert [_key(m) for m in rec.messages()] == [_key(m) for m, _ in SENT]


def test_cansend_frames_are_received_by_python_can(bus):
    cases = [
        ("123#DEADBEEF", (0x123, False, False, 4, bytes.fromhex("DEADBEEF"))),
        ("1ABCDEF0#11.22.33", (0x1ABCDEF0, True, False, 3, bytes.fromhex("112233"))),
        ("7FF#R", (0x7FF, False, True, 0, b"")),
        ("583#4B18100100000000", (0x583, False, False, 8, bytes.fromhex("4B18100100000000"))),
    ]
    for text, _ in cases:
        proc = run_tool(["cansend", "vcan0", text])
        assert proc.returncode == 0, proc.stderr
    got = _recv_n(bus, len(cases))
    assert [_key(m) for m in got] == [want for _, want in cases]
    assert all(m.channel == "vcan0" for m in got)


def test_cangen_bounded_burst_is_received_completely_and_matches_candump(bus, candump, peers):
    count = 200
    rec = candump()
    rec.wait_ready(bus)
    # Random ids, lengths and data; 2 ms apart so that the slow guest's reader keeps up.
    gen = peers.start("cangen", ["cangen", "vcan0", "-n", str(count), "-g", "2"])
    got = _recv_n(bus, count)
    assert gen.wait() == 0, gen.describe()
    rec.wait_count(count)
    recorded = rec.messages()
    assert len(got) == count
    assert len(recorded) == count
    # Two independent receivers (python-can in this process, candump in its own) agree frame
    # by frame, and the frames are what cangen generates: classic frames, 11-bit ids.
    assert [_key(m) for m in got] == [_key(m) for m in recorded]
    assert all(not m.is_extended_id and m.arbitration_id <= 0x7FF and m.dlc <= 8 for m in got)
    # cangen's payloads are random: 200 frames that were all the same would mean a stuck reader.
    assert len({_key(m) for m in got}) > count // 2
