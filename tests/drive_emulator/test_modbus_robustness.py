"""Bad input on the Modbus socket: malformed MBAP headers, truncated and garbage frames.

None of it may stop the server or hold up the drive's control loop; a served request that is
malformed gets exception 03, an unknown function code 01, byte for byte. A property test feeds
arbitrary register requests to the register view and checks it only ever refuses cleanly.
"""

from __future__ import annotations

import random
import socket
import threading

from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.modbus_server import DriveRegisters, RegisterAccessError
from protocol.vendor_modbus import REGISTER_MAP, Table

from .test_modbus_fixtures import NODE, FakeDrive, client_for, drive_like_od, raw_request, served

BAD_FRAMES = 500


def _mbap(tid: int, length: int, unit: int, pid: int = 0) -> bytes:
    return (tid.to_bytes(2, "big") + pid.to_bytes(2, "big") + length.to_bytes(2, "big")
            + bytes([unit]))


def _bad_frames(rng: random.Random, n: int) -> list[bytes]:
    """n frames of the kinds a broken or hostile client sends."""
    makers = [
        lambda: _mbap(rng.randrange(65536), 6, NODE, pid=rng.randrange(1, 65536))
        + bytes.fromhex("03 0000 0001"),                                  # wrong protocol id
        lambda: _mbap(rng.randrange(65536), rng.choice((0, 1)), NODE),    # length 0 or 1
        lambda: _mbap(1, 0xFFFF, NODE) + bytes(rng.randrange(0, 40)),     # length far too big
        lambda: _mbap(2, 6, NODE) + bytes.fromhex("03 00"),               # truncated PDU
        lambda: bytes(rng.randrange(256) for _ in range(rng.randrange(1, 7))),  # < MBAP
        lambda: bytes(rng.randrange(256) for _ in range(rng.randrange(7, 80))),  # garbage
        lambda: _mbap(3, 2, NODE) + bytes([rng.choice((3, 4, 6, 16, 23))]),  # FC, no data
        lambda: _mbap(4, 9, NODE) + bytes.fromhex("10 0002 0001 04 0258"),   # count mismatch
        lambda: _mbap(5, 6, NODE) + bytes([rng.randrange(24, 128)]) + bytes(4),  # unknown FC
    ]
    return [rng.choice(makers)() for _ in range(n)]


def test_malformed_and_truncated_frames_do_not_stop_the_server_or_the_control_loop():
    od = drive_like_od()
    fake = FakeDrive(od)
    stop = threading.Event()
    cycles = [0]

    def control_loop() -> None:  # stands in for the drive's loop: takes the device lock
        while not stop.is_set():
            with fake.lock:
                cycles[0] += 1
            stop.wait(0.001)

    loop = threading.Thread(target=control_loop, daemon=True)
    loop.start()
    rng = random.Random(8)
    frames = _bad_frames(rng, BAD_FRAMES)
    try:
        with served(od, lock=fake.lock) as handle:
            for i in range(0, BAD_FRAMES, 5):  # 5 frames per connection, then hang up
                with socket.create_connection(("127.0.0.1", handle.port), timeout=2) as s:
                    for frame in frames[i:i + 5]:
                        s.sendall(frame)
            before = cycles[0]
            with client_for(handle) as client:
                response = client.read_holding_registers(2, count=2, device_id=NODE)
                assert response.registers == [500, 750]
                assert not client.write_register(2, 640, device_id=NODE).isError()
            assert handle.running
            stop.wait(0.05)
            assert cycles[0] > before and loop.is_alive()
    finally:
        stop.set()
        loop.join()
    assert od.get(0x3100) == 640
    assert od.get(0x3101) == 750  # nothing in the flood changed a parameter


def test_truncated_read_request_answers_exception_03_byte_for_byte():
    od = drive_like_od()
    with served(od) as handle:
        reply = raw_request(handle.port, _mbap(0x0A0B, 2, NODE) + b"\x03")
    assert reply == bytes.fromhex("0A0B 0000 0003 03 83 03")


def test_unknown_function_code_answers_exception_01_byte_for_byte():
    od = drive_like_od()
    with served(od) as handle:
        reply = raw_request(handle.port, _mbap(0x0001, 6, NODE) + bytes.fromhex("41 0000 0001"))
    assert reply == bytes.fromhex("0001 0000 0003 03 C1 01")


def test_write_multiple_with_wrong_byte_count_answers_exception_03_and_stores_nothing():
    od = drive_like_od()
    with served(od) as handle:
        # FC 16 at 2, 2 registers, byte count 4 but only 2 data bytes
        reply = raw_request(handle.port, _mbap(7, 9, NODE) + bytes.fromhex("10 0002 0002 04 0258"))
    assert reply == bytes.fromhex("0007 0000 0003 03 90 03")
    assert od.get(0x3100) == 500


def test_frames_split_across_tcp_segments_are_reassembled():
    od = drive_like_od()
    with served(od) as handle:
        with socket.create_connection(("127.0.0.1", handle.port), timeout=2) as s:
            frame = _mbap(9, 6, NODE) + bytes.fromhex("03 0002 0001")
            for b in frame:
                s.sendall(bytes([b]))
            reply = s.recv(260)
    assert reply == bytes.fromhex("0009 0000 0005 03 03 02 01F4")


# --- any register request: a value or a clean refusal, never a broken dictionary ---------------
_REGS = DriveRegisters(drive_like_od())
FakeDrive(_REGS.od)


@settings(max_examples=300, deadline=None)
@given(table=st.sampled_from([Table.HOLDING, Table.INPUT]),
       address=st.one_of(st.integers(0, 1200), st.integers(0, 65535)),
       count=st.integers(0, 130),
       values=st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=10),
       write=st.booleans())
def test_any_register_request_returns_registers_or_a_modbus_exception(table, address, count,
                                                                      values, write):
    try:
        if write:
            _REGS.write(address, values)
        else:
            regs = _REGS.read(table, address, count)
            assert len(regs) == count and all(0 <= r <= 0xFFFF for r in regs)
    except RegisterAccessError as exc:
        assert exc.exception_code in (2, 3, 4)
    for row in REGISTER_MAP:  # every value still inside its declared range
        if row.access == "rw":
            entry = _REGS.od.entry((row.index, row.subindex))
            value = _REGS.od.get((row.index, row.subindex))
            assert entry.min is None or value >= entry.min
            assert entry.max is None or value <= entry.max
