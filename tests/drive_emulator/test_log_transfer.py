"""The log at 0x2F10 read by sequence number over SDO (segmented upload), and determinism.

The records are decoded with numpy from the documented layout (40 bytes, little-endian:
seq u32, t_ms u32, 7 x f32, statusword u16, param_set u16), independently of our decoder.
"""

from __future__ import annotations

import itertools
import struct

import can
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from protocol.canbus import CanPort
from protocol.errors import SdoAbortError
from protocol.od import DataType
from protocol.sdo import SdoClient

NODE = 7
LOG = 0x2F10
U16, U32, I8 = DataType.UNSIGNED16, DataType.UNSIGNED32, DataType.INTEGER8
RECORD = np.dtype([("seq", "<u4"), ("t_ms", "<u4"), ("cmd_vel", "<f4"), ("act_vel", "<f4"),
                   ("cmd_pos", "<f4"), ("act_pos", "<f4"), ("cmd_trq", "<f4"),
                   ("act_trq", "<f4"), ("following_error", "<f4"), ("statusword", "<u2"),
                   ("param_set", "<u2")])
_channels = itertools.count()


class Master:
    """A minimal lock-step master on its own bus: SDO client plus SYNC and NMT frames."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.port = CanPort(self.bus)
        self.sdo = SdoClient(self.port, NODE, timeout=2.0)

    def upload_raw(self, index: int, sub: int) -> bytes:
        """A plain CiA 301 segmented upload on the bus, written here from the standard's
        frame layout (independent of protocol.sdo), without the port's reader thread."""
        self.port.close()                       # from now on this master reads the bus itself
        response = self._request(bytes([0x40]) + struct.pack("<HB", index, sub) + bytes(4))
        assert response[0] >> 5 == 2, response.hex()            # initiate upload response
        if response[0] & 0x02:                                  # expedited
            unused = (response[0] >> 2) & 3 if response[0] & 1 else 0
            return response[4:8 - unused]
        size = struct.unpack("<I", response[4:8])[0]
        out, toggle = bytearray(), 0
        while True:
            seg = self._request(bytes([0x60 | toggle << 4]) + bytes(7))
            assert seg[0] >> 5 == 0 and (seg[0] >> 4) & 1 == toggle, seg.hex()
            out += seg[1:8 - ((seg[0] >> 1) & 7)]
            toggle ^= 1
            if seg[0] & 1:
                break
        assert len(out) == size
        return bytes(out)

    def _request(self, data: bytes) -> bytes:
        self.bus.send(can.Message(arbitration_id=0x600 + NODE, data=data, is_extended_id=False))
        while True:
            msg = self.bus.recv(2.0)
            assert msg is not None, "no SDO response"
            if msg.arbitration_id == 0x580 + NODE:
                return bytes(msg.data)

    def syncs(self, n: int) -> None:
        for _ in range(n):
            self.port.send(0x080, b"")

    def close(self) -> None:
        self.sdo.close()
        self.port.close()
        self.bus.shutdown()


@pytest.fixture
def rig():
    made = []

    def make(**kwargs):
        channel = f"log-transfer-{next(_channels)}"
        device_bus = can.Bus(interface="virtual", channel=channel)
        emulator = DriveEmulator(device_bus, node_id=NODE, **kwargs).start()
        master = Master(channel)
        made.append((emulator, master, device_bus))
        return emulator, master

    yield make
    for emulator, master, device_bus in made:
        emulator.stop()
        master.close()
        device_bus.shutdown()


def enable_test_run(master: Master, program: int = 1) -> None:
    master.sdo.write(0x2E00, 1, program, DataType.UNSIGNED8)
    master.sdo.write(0x6060, 0, -1, I8)
    for cw in (0x06, 0x07, 0x0F):
        master.sdo.write(0x6040, 0, cw, U16)


def read_new(master: Master) -> np.ndarray:
    """Upload 0x2F10:02 until nothing new: the records since the last read."""
    chunks = []
    while True:
        data = master.sdo.upload(LOG, 2)
        if not data:
            break
        assert len(data) % RECORD.itemsize == 0
        chunks.append(np.frombuffer(data, dtype=RECORD))
    return np.concatenate(chunks) if chunks else np.zeros(0, dtype=RECORD)


def test_ten_thousand_consecutive_records_read_by_sequence_without_gap(rig):
    emulator, master = rig(timing="sync", log_period_ms=1)
    master.sdo.write(LOG, 5, 200, U16)                  # records per upload
    enable_test_run(master)
    got, total = [], 0
    while total < 10_000:
        for _ in range(100):                            # 1 s simulated = 1000 new records
            master.bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        while True:                                     # then everything new, by sequence
            data = master.sdo.upload_block(LOG, 2)      # SDO block upload (CiA 301, CRC)
            if not data:
                break
            assert len(data) % RECORD.itemsize == 0
            got.append(np.frombuffer(data, dtype=RECORD))
            total += len(got[-1])
    records = np.concatenate(got)[:10_000]
    assert np.array_equal(records["seq"], np.arange(10_000))
    assert np.array_equal(np.diff(records["t_ms"].astype(np.int64)), np.ones(9_999))
    assert emulator.axis.log.oldest_seq == 0            # nothing was overwritten
    # the axis moved during the run: the records carry the motion
    assert records["act_pos"].max() > 100.0
    # state bits of OPERATION ENABLED (mask 0x6F -> 0x27) in every record
    assert np.all(records["statusword"] & 0x6F == 0x27)


def test_read_seq_older_than_the_buffer_aborts_value_too_low(rig):
    emulator, master = rig(timing="sync", log_period_ms=1)
    capacity = emulator.axis.log.capacity
    master.syncs(capacity // 10 + 50)                  # more records than the ring holds
    oldest = master.sdo.read(LOG, 4, U32)
    newest = master.sdo.read(LOG, 3, U32)
    assert oldest > 0 and newest - oldest + 1 == capacity
    with pytest.raises(SdoAbortError) as info:
        master.sdo.write(LOG, 1, oldest - 1, U32)
    assert info.value.code == 0x06090032
    assert info.value.meaning == "value of parameter written too low"
    with pytest.raises(SdoAbortError) as info:
        master.sdo.write(LOG, 1, newest + 2, U32)
    assert info.value.code == 0x06090031
    # a valid start, then the ring overtakes it before the upload: 0x08000020
    master.sdo.write(LOG, 1, oldest, U32)
    master.syncs(10)
    with pytest.raises(SdoAbortError) as info:
        master.sdo.upload(LOG, 2)
    assert info.value.code == 0x08000020


def test_read_seq_advances_by_the_records_returned(rig):
    emulator, master = rig(timing="sync", log_period_ms=10)
    master.syncs(50)                                   # 0.5 s -> 50 records
    master.sdo.write(LOG, 5, 7, U16)
    master.sdo.write(LOG, 1, 20, U32)
    first = np.frombuffer(master.sdo.upload(LOG, 2), dtype=RECORD)
    assert list(first["seq"]) == list(range(20, 27))
    assert master.sdo.read(LOG, 1, U32) == 27
    master.sdo.write(LOG, 1, 20, U32)                   # rewind re-reads the same bytes,
    again = np.frombuffer(master.upload_raw(LOG, 2), dtype=RECORD)   # by a plain client too
    assert again.tobytes() == first.tobytes()


def test_log_period_object_sets_the_record_spacing(rig):
    emulator, master = rig(timing="sync", log_period_ms=100)
    master.sdo.write(LOG, 6, 25, U16)
    master.syncs(40)                                    # 0.4 s
    records = read_new(master)
    assert len(records) == 16
    assert set(np.diff(records["t_ms"].astype(np.int64))) == {25}


def _scripted_run(rig, seed: int) -> bytes:
    emulator, master = rig(timing="sync", seed=seed, log_period_ms=5)
    master.sdo.write(0x3101, 0, 900, U16)               # a parameter change mid-way
    enable_test_run(master, program=2)
    master.syncs(150)
    master.sdo.write(0x3100, 0, 400, U16)
    master.syncs(150)
    newest = master.sdo.read(LOG, 3, U32)
    assert newest == 3 * 1000 // 5 - 1                  # 3 s at 5 ms
    return read_new(master).tobytes()


def test_sync_mode_same_seed_and_frames_give_identical_log_bytes(rig):
    first = _scripted_run(rig, seed=11)
    second = _scripted_run(rig, seed=11)
    other = _scripted_run(rig, seed=12)
    assert len(first) == 600 * RECORD.itemsize
    assert first == second
    assert first != other                               # the seed does reach the physics
