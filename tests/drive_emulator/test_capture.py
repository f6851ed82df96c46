"""The free-running capture 0x2F31 (the fast look) over SDO, driven by the `canopen` library.

Expected values come from the interface (protocol.vendor.CaptureSub's text, docs/emulator_device.md):
sample k at the end of servo cycle (k + 1) x decimation after the start, 12-byte REAL32 samples
(commanded velocity, commanded - actual velocity, torque command), the abort codes of the trace
(0x06090030 rate, 0x06090031/32 range, 0x08000022 while recording). The reference trajectory is a
second axis stepped one cycle at a time by the test and read through its public readouts.
"""

from __future__ import annotations

import hashlib
import itertools
import struct
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig
from drive_emulator.scope import Capture, ScopeError

NODE = 9
CAP = 0x2F31
STATE_ABORT, TOO_HIGH, TOO_LOW, RANGE = 0x08000022, 0x06090031, 0x06090032, 0x06090030
_channels = itertools.count()
ROOT = Path(__file__).resolve().parents[2]
SAMPLE = np.dtype([("cmd", "<f4"), ("err", "<f4"), ("trq", "<f4")])   # from the spec's text


class Peer:
    def __init__(self, **kwargs) -> None:
        channel = f"capture-peer-{next(_channels)}"
        self.device_bus = can.Bus(interface="virtual", channel=channel)
        self.emulator = DriveEmulator(self.device_bus, node_id=NODE, timing="sync", **kwargs)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect(interface="virtual", channel=channel)
        self.node = canopen.RemoteNode(NODE, canopen.ObjectDictionary())
        self.node.sdo.RESPONSE_TIMEOUT = 3.0
        self.network.add_node(self.node)
        self.emulator.start()

    def close(self) -> None:
        self.emulator.stop()
        self.network.disconnect()
        self.device_bus.shutdown()

    def write(self, index: int, sub: int, fmt: str, value: int) -> None:
        self.node.sdo.download(index, sub, struct.pack("<" + fmt, value))

    def read(self, index: int, sub: int, fmt: str) -> int:
        return struct.unpack("<" + fmt, self.node.sdo.upload(index, sub))[0]

    def syncs(self, n: int) -> None:
        for _ in range(n):
            self.network.send_message(0x080, b"")
        self.read(0x6041, 0, "H")          # answered once the SYNCs before it are simulated

    def samples(self) -> np.ndarray:
        self.write(CAP, 6, "I", 0)
        data = b""
        while True:
            with self.node.sdo.open(CAP, 7, "rb", block_transfer=True) as f:
                chunk = f.read()
            if not chunk:
                break
            data += chunk
        return np.frombuffer(data, dtype=SAMPLE)


@pytest.fixture
def peer():
    made = []

    def make(**kwargs) -> Peer:
        p = Peer(**kwargs)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def abort_code(fn) -> int:
    with pytest.raises(canopen.SdoAbortedError) as info:
        fn()
    return info.value.code


def test_capture_defaults_and_the_servo_rate_it_must_divide(peer):
    p = peer()
    assert p.read(CAP, 9, "I") == 2000                   # servo rate of the default plant
    assert p.read(CAP, 10, "I") == 16384                 # capacity
    assert (p.read(CAP, 1, "I"), p.read(CAP, 2, "I")) == (2000, 2000)
    assert (p.read(CAP, 3, "B"), p.read(CAP, 4, "B"), p.read(CAP, 5, "I")) == (0, 0, 0)


def test_capture_during_the_test_run_is_the_axis_sample_by_sample(peer):
    """A capture at 1 kHz during the constant-speed program equals, to float32, a second axis
    (same plant, parameters and seed) stepped one cycle at a time and read every 2nd cycle."""
    plant = Plant.from_toml(ROOT / "drive_emulator" / "resonant_plant.toml")
    p = peer(plant=plant, seed=3)
    p.write(0x2E00, 1, "B", 1)
    p.write(0x6060, 0, "b", -1)
    for cw in (0x06, 0x07, 0x0F):
        p.write(0x6040, 0, "H", cw)
    p.syncs(50)                                        # 0.5 s of the program
    p.write(CAP, 1, "I", 1000)
    p.write(CAP, 2, "I", 600)
    p.write(CAP, 3, "B", 1)
    assert p.read(CAP, 4, "B") == 2                   # recording
    p.syncs(60)                                       # 0.6 s: 600 samples at 1 kHz
    assert (p.read(CAP, 4, "B"), p.read(CAP, 5, "I"), p.read(CAP, 3, "B")) == (3, 600, 0)
    got = p.samples()
    assert len(got) == 600

    ref = ServoAxis(plant, DriveParams(), seed=3)
    ref.set_enabled(True)
    ref.start_program(TestRunConfig())
    ref.run_steps(1000)                                # the 50 SYNCs of 20 cycles
    expect = np.empty(600, dtype=SAMPLE)
    for k in range(600):
        ref.run_steps(2)
        expect[k] = (ref.cmd_vel_mm_s, ref.cmd_vel_mm_s - ref.act_vel_mm_s,
                     ref.torque_command_pct)
    assert np.array_equal(got, expect)
    assert float(np.sqrt(np.mean(got["err"].astype(float) ** 2))) > 100.0   # it oscillates


def test_capture_leaves_the_trajectory_bit_identical():
    def digest(capture: bool) -> str:
        ax = ServoAxis(Plant())
        if capture:
            ax.capture = Capture(ax.servo_rate_hz)
            ax.capture.start(2000, 3000)
        ax.set_enabled(True)
        ax.start_program(TestRunConfig())
        h = hashlib.sha256()
        for _ in range(200):
            ax.run_steps(20)
            h.update(np.array([ax.motor_pos_mm, ax.act_vel_mm_s, ax.act_trq_pct]).tobytes())
        return h.hexdigest()

    assert digest(True) == digest(False)


def test_capture_runs_while_disabled_and_reads_zero_torque(peer):
    p = peer()
    p.write(CAP, 2, "I", 100)
    p.write(CAP, 3, "B", 1)
    p.syncs(10)
    s = p.samples()
    assert len(s) == 100 and not np.any(s["trq"]) and not np.any(s["cmd"])


def test_capture_stop_keeps_the_samples_and_says_stopped(peer):
    p = peer()
    p.write(CAP, 2, "I", 1000)
    p.write(CAP, 3, "B", 1)
    p.syncs(5)                                           # 100 cycles = 100 samples
    p.write(CAP, 3, "B", 0)
    assert (p.read(CAP, 4, "B"), p.read(CAP, 5, "I")) == (4, 100)
    p.syncs(5)
    assert p.read(CAP, 5, "I") == 100 and len(p.samples()) == 100


@pytest.mark.parametrize("rate", [1500, 3000, 0])
def test_capture_rate_not_dividing_the_servo_rate_aborts_0x06090030(peer, rate):
    p = peer()
    assert abort_code(lambda: p.write(CAP, 1, "I", rate)) == RANGE


def test_capture_rate_change_while_recording_aborts_0x08000022(peer):
    p = peer()
    p.write(CAP, 3, "B", 1)
    assert abort_code(lambda: p.write(CAP, 1, "I", 1000)) == STATE_ABORT


@pytest.mark.parametrize("count, code", [(0, TOO_LOW), (16385, TOO_HIGH)])
def test_capture_sample_count_outside_1_to_capacity_aborts(peer, count, code):
    p = peer()
    assert abort_code(lambda: p.write(CAP, 2, "I", count)) == code


def test_capture_read_offset_beyond_recorded_aborts_0x06090031(peer):
    p = peer()
    p.write(CAP, 2, "I", 10)
    p.write(CAP, 3, "B", 1)
    p.syncs(1)
    assert abort_code(lambda: p.write(CAP, 6, "I", 11)) == TOO_HIGH


def test_capture_logic_refuses_a_count_above_its_capacity():
    c = Capture(2000.0, capacity=8)
    with pytest.raises(ScopeError):
        c.start(2000, 9)
    with pytest.raises(ScopeError):
        c.start(700, 4)


def test_capture_on_the_zhao_axis_records_its_torque_demand():
    from drive_emulator.axes import make_axis

    plant = Plant.from_toml(ROOT / "drive_emulator" / "zhao_plant.toml")
    ax = make_axis(plant, DriveParams(), 1, 100)
    ax.capture = Capture(ax.servo_rate_hz)
    ax.capture.start(int(ax.servo_rate_hz), 50)
    ax.set_enabled(True)
    ax.set_mode(AxisMode.VELOCITY)
    ax.set_velocity_target(50.0)
    ax.run_steps(40)
    ref = ax.trq_demand_pct
    ax.run_steps(10)
    s = ax.capture.samples()
    assert len(s) == 50 and s["torque_cmd_pct"][39] == np.float32(ref)
