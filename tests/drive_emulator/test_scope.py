"""Signal generator 0x2F20 and trace 0x2F30 over SDO, driven by the `canopen` library.

Expected values come from the interface text (docs/emulator_device.md, issue 7's spec): the
abort codes, the sample instants t_k = (k + 1) / rate after the recording start, the sine
command 0x60FF + A sin(2 pi f t) with t = 0 at the start, the 8-byte sample layout.
"""

from __future__ import annotations

import itertools
import math
import struct

import can
import canopen
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.plant import Plant
from drive_emulator.scope import GeneratorStatus, Scope, ScopeError, TraceBuffer

NODE = 7
GEN, TRACE = 0x2F20, 0x2F30
STATE_ABORT = 0x08000022
TOO_HIGH = 0x06090031
RANGE = 0x06090030
_channels = itertools.count()

class Peer:
    """SDO by the canopen library; every value packed here from the spec's data types."""

    def __init__(self, **kwargs) -> None:
        channel = f"scope-peer-{next(_channels)}"
        self.device_bus = can.Bus(interface="virtual", channel=channel)
        self.emulator = DriveEmulator(self.device_bus, node_id=NODE, timing="sync", **kwargs)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05       # a short recv timeout: a quick disconnect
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

    def upload(self, index: int, sub: int, block: bool = False) -> bytes:
        if not block:
            return self.node.sdo.upload(index, sub)
        with self.node.sdo.open(index, sub, "rb", block_transfer=True) as f:
            return f.read()

    def syncs(self, n: int) -> None:
        """n SYNC frames; returns once the drive has simulated them (an SDO read after them)."""
        for _ in range(n):
            self.network.send_message(0x080, b"")
        self.read(0x6041, 0, "H")

    def enable(self, mode: int) -> None:
        self.write(0x6060, 0, "b", mode)
        for cw in (0x06, 0x07, 0x0F):
            self.write(0x6040, 0, "H", cw)
        assert self.read(0x6041, 0, "H") & 0x6F == 0x27       # operation enabled

    def trace(self, block: bool = True) -> np.ndarray:
        """All recorded samples, (n, 2) int: commanded, actual [um/s]."""
        self.write(TRACE, 5, "I", 0)
        data = b""
        while True:
            chunk = self.upload(TRACE, 6, block)
            if not chunk:
                break
            data += chunk
        return np.frombuffer(data, dtype="<i4").reshape(-1, 2).astype(float)


def phasor(t: np.ndarray, y: np.ndarray, f_hz: float) -> complex:
    """Least squares y = a sin(w t) + b cos(w t) + c; the phasor a + j b of the sine part."""
    w = 2.0 * np.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    a, b, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(a, b)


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


# ---- the scope logic alone ---------------------------------------------------------------------
def test_scope_sample_instants_are_settle_plus_k_plus_one_decimations():
    scope = Scope(2000.0)
    scope.start(1.0, 1000, settle_ms=10, rate_hz=500, n_samples=3)   # settle 20 steps, dec 4
    seen = []
    while scope.running:
        k = scope.steps_to_event()
        done = scope.advanced(k, 0.0, 0.0)
        seen.append((scope.steps_since_start, scope.trace.recorded, done))
    assert seen == [(20, 0, False), (24, 1, False), (28, 2, False), (32, 3, True)]
    assert scope.status is GeneratorStatus.DONE


def test_scope_commanded_sample_is_offset_plus_sine_at_the_sample_instant():
    scope = Scope(8000.0)
    scope.start(2.0, 7000, settle_ms=0, rate_hz=1000, n_samples=5)
    while scope.running:
        scope.advanced(scope.steps_to_event(), 0.25, 0.0)
    t = (np.arange(5) + 1) / 1000.0
    expected = np.round((0.25 + 2.0 * np.sin(2 * np.pi * 7.0 * t)) * 1000.0)
    assert scope.trace.samples()["cmd_vel_um_s"].tolist() == expected.tolist()


def test_trace_buffer_rounds_and_clamps_to_int32():
    buf = TraceBuffer(4)
    buf.append(1.5e12, -2.4)
    buf.append(float("nan"), 2.6)
    got = np.frombuffer(buf.read_bytes(0, 10), dtype="<i4").tolist()
    assert got == [2 ** 31 - 1, -2, 0, 3]


@pytest.mark.parametrize("rate, servo", [(1500, 2000.0), (3000, 2000.0), (0, 2000.0),
                                         (3000, 8000.0)])
def test_scope_rate_not_dividing_the_servo_rate_refused_value_range(rate, servo):
    with pytest.raises(ScopeError) as info:
        Scope(servo).start(1.0, 100, 0, rate, 10)
    assert info.value.abort_code == RANGE
    assert "divide the servo rate" in str(info.value)


# ---- over the bus, the cascade plant -------------------------------------------------------------
def test_feed_constant_is_lead_in_um_per_one_revolution(peer):
    p = peer(plant=Plant.from_dict({"transmission": {"lead_mm": 12.5}}))
    assert p.read(0x6092, 1, "I") == 12500
    assert p.read(0x6092, 2, "I") == 1


def test_generator_defaults_and_trace_capacity_as_specified(peer):
    p = peer()
    assert [p.read(GEN, s, f) for s, f in ((1, "I"), (2, "I"), (3, "H"), (4, "B"), (5, "B"))] \
        == [15915, 1000, 100, 0, 0]
    assert [p.read(TRACE, s, "I") for s in (1, 2, 3, 4, 5)] == [2000, 1000, 0, 16384, 0]
    assert p.read(TRACE, 7, "H") == 4096


def test_empty_trace_read_at_offset_zero_returns_empty_domain(peer):
    p = peer()
    assert p.upload(TRACE, 6) == b""
    assert p.upload(TRACE, 6, block=True) == b""


def test_cascade_csv_sine_5hz_gives_plausible_ratio_and_the_sample_count(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 2, "I", 5000)
    p.write(TRACE, 2, "I", 800)
    p.write(GEN, 4, "B", 1)
    assert p.read(GEN, 5, "B") == GeneratorStatus.SETTLING
    p.syncs(100)                               # 1 s simulated > 0.1 s settle + 0.4 s trace
    assert p.read(GEN, 5, "B") == GeneratorStatus.DONE
    assert p.read(GEN, 4, "B") == 0
    assert p.read(TRACE, 3, "I") == 800
    x = p.trace(block=True)
    assert x.shape == (800, 2)
    t = (np.arange(800) + 1) / 2000.0
    h = phasor(t, x[:, 1], 5.0) / phasor(t, x[:, 0], 5.0)
    assert 0.5 < abs(h) < 1.5
    # the commanded samples are the spec's sine at t = settle + (k + 1) / rate, t = 0 at start
    expected = np.round(15915 * np.sin(2 * np.pi * 5.0 * (0.1 + t)))
    assert np.max(np.abs(x[:, 0] - expected)) <= 1


def test_generator_adds_the_sine_to_the_target_and_returns_to_it_after_the_run(peer):
    p = peer()
    p.enable(9)
    p.write(0x60FF, 0, "i", 30000)
    p.syncs(30)
    p.write(GEN, 3, "H", 0)
    p.write(TRACE, 2, "I", 100)
    p.write(GEN, 4, "B", 1)
    p.syncs(10)
    x = p.trace()
    t = (np.arange(100) + 1) / 2000.0
    expected = np.round(30000 + 15915 * np.sin(2 * np.pi * 1.0 * t))
    assert np.max(np.abs(x[:, 0] - expected)) <= 1
    assert p.read(GEN, 5, "B") == GeneratorStatus.DONE
    assert p.read(0x606B, 0, "i") == 30000          # velocity demand is 0x60FF again


def test_start_in_switch_on_disabled_aborts_0x08000022(peer):
    p = peer()
    assert abort_code(lambda: p.write(GEN, 4, "B", 1)) == STATE_ABORT
    assert p.read(GEN, 5, "B") == GeneratorStatus.IDLE


def test_start_in_pp_mode_on_cascade_aborts_0x08000022(peer):
    p = peer()
    p.enable(1)
    assert abort_code(lambda: p.write(GEN, 4, "B", 1)) == STATE_ABORT


def test_frequency_at_nyquist_of_trace_rate_refused_at_write_0x06090031(peer):
    p = peer()
    assert abort_code(lambda: p.write(GEN, 2, "I", 1_000_000)) == TOO_HIGH    # 1000 Hz = 2000/2
    p.write(GEN, 2, "I", 999_999)
    assert p.read(GEN, 2, "I") == 999_999


def test_frequency_above_nyquist_after_lowering_the_rate_refused_at_start(peer):
    p = peer()
    p.write(GEN, 2, "I", 300_000)            # 300 Hz, fine at 2000 Hz
    p.write(TRACE, 1, "I", 500)              # Nyquist now 250 Hz
    p.enable(3)
    assert abort_code(lambda: p.write(GEN, 4, "B", 1)) == TOO_HIGH
    assert p.read(GEN, 5, "B") == GeneratorStatus.IDLE


def test_sample_count_above_capacity_aborts_0x06090031(peer):
    p = peer()
    assert abort_code(lambda: p.write(TRACE, 2, "I", 16385)) == TOO_HIGH
    p.write(TRACE, 2, "I", 16384)


@pytest.mark.parametrize("rate", [1500, 3000, 0, 7])
def test_trace_rate_not_dividing_servo_rate_aborts_0x06090030(peer, rate):
    p = peer()
    assert abort_code(lambda: p.write(TRACE, 1, "I", rate)) == RANGE
    assert p.read(TRACE, 1, "I") == 2000


def test_trace_rate_change_while_running_aborts_0x08000022(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 4, "B", 1)
    assert abort_code(lambda: p.write(TRACE, 1, "I", 1000)) == STATE_ABORT


def test_read_offset_beyond_recorded_aborts_0x06090031(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 3, "H", 0)
    p.write(TRACE, 2, "I", 40)
    p.write(GEN, 4, "B", 1)
    p.syncs(2)
    assert p.read(TRACE, 3, "I") == 40
    p.write(TRACE, 5, "I", 40)                    # == recorded: allowed, reads nothing
    assert p.upload(TRACE, 6) == b""
    assert abort_code(lambda: p.write(TRACE, 5, "I", 41)) == TOO_HIGH


def test_two_reads_of_half_the_samples_equal_one_read_and_advance_the_offset(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 3, "H", 0)
    p.write(TRACE, 2, "I", 200)
    p.write(GEN, 4, "B", 1)
    p.syncs(12)
    p.write(TRACE, 5, "I", 0)
    whole = p.upload(TRACE, 6, block=True)
    assert len(whole) == 200 * 8
    assert p.read(TRACE, 5, "I") == 200
    p.write(TRACE, 7, "H", 100)
    p.write(TRACE, 5, "I", 0)
    first = p.upload(TRACE, 6)
    assert p.read(TRACE, 5, "I") == 100
    second = p.upload(TRACE, 6, block=True)
    assert p.read(TRACE, 5, "I") == 200
    assert len(first) == len(second) == 800
    assert first + second == whole
    assert p.upload(TRACE, 6) == b""


def test_disable_mid_run_sets_status_aborted(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 4, "B", 1)
    p.syncs(20)
    assert p.read(GEN, 5, "B") == GeneratorStatus.RECORDING
    p.write(0x6040, 0, "H", 0x07)               # disable operation: leaves OPERATION ENABLED
    assert p.read(GEN, 5, "B") == GeneratorStatus.ABORTED
    recorded = p.read(TRACE, 3, "I")
    p.syncs(20)
    assert p.read(TRACE, 3, "I") == recorded      # nothing more is recorded


def test_mode_change_mid_run_sets_status_aborted(peer):
    p = peer()
    p.enable(9)
    p.write(GEN, 4, "B", 1)
    p.syncs(2)
    p.write(0x6060, 0, "b", 3)
    assert p.read(GEN, 5, "B") == GeneratorStatus.ABORTED


def test_stop_mid_run_aborts_and_stop_after_done_goes_idle(peer):
    p = peer()
    p.enable(3)
    p.write(GEN, 4, "B", 1)
    p.syncs(2)
    p.write(GEN, 4, "B", 0)
    assert p.read(GEN, 5, "B") == GeneratorStatus.ABORTED
    p.write(GEN, 3, "H", 0)
    p.write(TRACE, 2, "I", 10)
    p.write(GEN, 4, "B", 1)                       # a start clears the trace
    assert p.read(TRACE, 3, "I") == 0
    p.syncs(1)
    assert p.read(GEN, 5, "B") == GeneratorStatus.DONE
    p.write(GEN, 4, "B", 0)
    assert p.read(GEN, 5, "B") == GeneratorStatus.IDLE
    assert p.read(TRACE, 3, "I") == 10            # the trace stays readable


def test_generator_is_in_the_eds_built_from_the_dictionary():
    from drive_emulator.dictionary import build_dictionary
    od = build_dictionary(1)
    assert od.get((0x6092, 1)) == 20000
    assert od.get((TRACE, 4)) == 16384
    names = {(e.index, e.subindex): e.name for e in od}
    assert names[(TRACE, 6)] == "Data"
    assert names[(GEN, 4)] == "Control"
