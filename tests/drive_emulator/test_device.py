"""DriveEmulator as a CANopen device: NMT, heartbeat producer/consumer, EMCY, SYNC timing,
0x1006, robustness against any frame, the EDS of its dictionary, and `servotune emulate`.

Frame layouts and codes below are CiA 301 (reference file), written out by hand.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import canopen
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drive_emulator import DeviceConfigError, DriveEmulator, build_dictionary
from drive_emulator.device import State
from protocol.canbus import CanPort
from protocol.eds import export_eds
from protocol.errors import SdoAbortError, SdoTimeoutError
from protocol.od import DataType
from protocol.sdo import SdoClient

NODE = 13
U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
REPO = Path(__file__).resolve().parents[2]
_channels = itertools.count()


class Rig:
    """Emulator plus a master bus whose frames the test can inspect."""

    def __init__(self, **kwargs) -> None:
        self.channel = f"device-{next(_channels)}"
        self.device_bus = can.Bus(interface="virtual", channel=self.channel)
        self.master_bus = can.Bus(interface="virtual", channel=self.channel)
        self.frames: list[tuple[int, bytes]] = []
        self.port = CanPort(self.master_bus)
        self.port.subscribe(None, lambda i, d, t: self.frames.append((i, bytes(d))))
        self.sdo = SdoClient(self.port, NODE, timeout=0.5, retries=1)
        self.emulator = DriveEmulator(self.device_bus, node_id=NODE, **kwargs)

    def syncs(self, n: int) -> None:
        for _ in range(n):
            self.port.send(0x080, b"")
        self.sdo.read(0x6041, 0, U16)

    def of(self, can_id: int) -> list[bytes]:
        return [d for i, d in list(self.frames) if i == can_id]

    def close(self) -> None:
        self.emulator.stop()
        self.port.close()
        self.master_bus.shutdown()
        self.device_bus.shutdown()


@pytest.fixture
def rig():
    made: list[Rig] = []

    def make(start: bool = True, **kwargs) -> Rig:
        r = Rig(**kwargs)
        made.append(r)
        if start:
            r.emulator.start()
        return r
    yield make
    for r in made:
        r.close()


def wait_for(predicate, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.01)
    return predicate()


# ------------------------------------------------------------------ NMT and heartbeat
def test_start_sends_boot_up_then_heartbeats_in_pre_operational(rig):
    r = rig(start=False)
    r.emulator.dictionary.write_raw(0x1017, 0, (50).to_bytes(2, "little"))   # 50 ms
    r.emulator.start()
    assert wait_for(lambda: len(r.of(0x700 + NODE)) >= 3)
    frames = r.of(0x700 + NODE)
    assert frames[0] == b"\x00"                          # boot-up
    assert set(frames[1:]) == {b"\x7f"}                   # pre-operational


def test_nmt_start_stop_and_sdo_only_outside_stopped(rig):
    r = rig()
    r.sdo.write(0x1017, 0, 20, U16)
    r.port.send(0x000, bytes([0x01, NODE]))              # start
    assert wait_for(lambda: r.of(0x700 + NODE)[-1:] == [b"\x05"])
    assert r.emulator.nmt_state == 0x05
    r.port.send(0x000, bytes([0x02, 0]))                 # stop, broadcast
    assert wait_for(lambda: r.of(0x700 + NODE)[-1:] == [b"\x04"])
    with pytest.raises(SdoTimeoutError):
        r.sdo.read(0x1000, 0, U32)                       # no SDO in STOPPED
    r.port.send(0x000, bytes([0x80, NODE]))              # pre-operational
    assert r.sdo.read(0x1000, 0, U32) == 0x00020192      # CiA 402 device, servo drive
    r.port.send(0x000, bytes([0x01, NODE + 1]))          # another node: ignored
    time.sleep(0.05)
    assert r.emulator.nmt_state == 0x7F


def test_tpdos_only_in_operational(rig):
    r = rig()
    r.syncs(20)
    assert not [i for i, _ in r.frames if 0x180 < i < 0x500]
    r.port.send(0x000, bytes([0x01, 0]))
    r.syncs(20)                                          # TPDO2/3: every 10th SYNC
    assert len(r.of(0x280 + NODE)) == 2 and len(r.of(0x380 + NODE)) == 2
    assert len(r.of(0x180 + NODE)) >= 1                  # TPDO1: at start, then on change
    sw = int.from_bytes(r.of(0x180 + NODE)[-1][:2], "little")
    assert sw & 0x4F == 0x40                             # switch on disabled


def test_rpdos_drive_the_state_machine_and_csp_target_applies_at_the_next_sync(rig):
    r = rig()
    r.port.send(0x000, bytes([0x01, NODE]))              # operational
    for cw in (0x06, 0x07, 0x0F):                        # RPDO1: controlword + mode 8 (CSP)
        r.port.send(0x200 + NODE, cw.to_bytes(2, "little") + bytes([8]))
    r.sdo.read(0x6041, 0, U16)
    assert r.emulator.state is State.OPERATION_ENABLED
    assert r.sdo.read(0x6061, 0, DataType.INTEGER8) == 8
    here = r.sdo.read(0x6064, 0, DataType.INTEGER32)
    target = here + 2_000                                # 2 mm
    r.port.send(0x300 + NODE, target.to_bytes(4, "little", signed=True))   # RPDO2, type 1
    assert r.sdo.read(0x607A, 0, DataType.INTEGER32) == 0          # held until the SYNC
    r.syncs(1)
    assert r.sdo.read(0x607A, 0, DataType.INTEGER32) == target
    r.syncs(50)
    assert abs(r.sdo.read(0x6064, 0, DataType.INTEGER32) - target) < 50


def test_rpdo_shorter_than_its_mapping_sends_emcy_0x8210(rig):
    r = rig()
    r.port.send(0x000, bytes([0x01, NODE]))
    r.port.send(0x200 + NODE, b"\x06")                   # RPDO1 needs 3 bytes
    assert wait_for(lambda: r.of(0x080 + NODE))
    assert int.from_bytes(r.of(0x080 + NODE)[0][:2], "little") == 0x8210
    assert r.emulator.state is State.SWITCH_ON_DISABLED  # nothing was applied


def test_reset_node_restores_parameters_and_boots_again(rig):
    r = rig()
    r.sdo.write(0x3100, 0, 900, U16)
    r.sdo.write(0x1017, 0, 0, U16)
    r.frames.clear()
    r.port.send(0x000, bytes([0x81, NODE]))
    assert wait_for(lambda: r.of(0x700 + NODE)[:1] == [b"\x00"])
    assert r.sdo.read(0x3100, 0, U16) == 500
    assert r.sdo.read(0x1017, 0, U16) == 1000           # communication values too
    assert r.emulator.state is State.SWITCH_ON_DISABLED


def test_reset_communication_keeps_application_parameters(rig):
    r = rig()
    r.sdo.write(0x3100, 0, 900, U16)
    r.sdo.write(0x1006, 0, 5000, U32)
    r.frames.clear()
    r.port.send(0x000, bytes([0x82, NODE]))
    assert wait_for(lambda: r.of(0x700 + NODE)[:1] == [b"\x00"])
    assert r.sdo.read(0x1006, 0, U32) == 10000
    assert r.sdo.read(0x3100, 0, U16) == 900


def test_master_heartbeat_loss_sends_emcy_0x8130_and_faults(rig):
    r = rig()
    master = 0x21
    r.sdo.write(0x1016, 1, master << 16 | 300, U32)      # watch node 0x21, 300 ms
    for word in (0x06, 0x07, 0x0F):
        r.sdo.write(0x6040, 0, word, U16)
    for _ in range(5):                                    # alive for a while ...
        r.port.send(0x700 + master, b"\x05")
        time.sleep(0.02)
    assert r.emulator.state is State.OPERATION_ENABLED
    assert wait_for(lambda: r.of(0x080 + NODE), timeout=2.0)   # ... then silent
    emcy = r.of(0x080 + NODE)[0]
    assert int.from_bytes(emcy[:2], "little") == 0x8130
    assert emcy[2] & 0x11 == 0x11                         # generic + communication
    assert emcy[3] == master                              # which node was lost
    # sync timing without SYNCs: the reaction ends on the wall clock
    assert wait_for(lambda: r.emulator.state is State.FAULT, timeout=3.0)
    assert not r.emulator.axis.enabled
    assert r.sdo.read(0x603F, 0, U16) == 0x8130


def test_heartbeats_queued_behind_a_sync_burst_are_no_heartbeat_loss(rig):
    """The master beats every 50 ms while it sends a burst of SYNCs that takes the emulator
    seconds of wall time to simulate (1,000 s of drive time): the beats wait in the receive
    queue behind the SYNCs, but they arrived on time, so the 500 ms consumer must not fire.
    (Judged by when the loop reached them, the gap behind the burst was seconds: a fault.)"""
    r = rig()
    master = 0x21
    r.sdo.write(0x1006, 0, 50_000, U32)                  # 50 ms of drive time per SYNC
    r.sdo.write(0x1016, 1, master << 16 | 500, U32)      # watch node 0x21, 500 ms
    stop = threading.Event()

    def beat() -> None:
        while not stop.is_set():
            r.port.send(0x700 + master, b"\x05")
            stop.wait(0.05)

    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    try:
        time.sleep(0.2)
        t0 = time.monotonic()
        for _ in range(20_000):
            r.port.send(0x080, b"")
        while r.emulator.sim_time_s < 999.0 and time.monotonic() - t0 < 120.0:
            time.sleep(0.05)
        behind_s = time.monotonic() - t0
    finally:
        stop.set()
        beater.join()
    assert r.emulator.sim_time_s >= 999.0
    assert behind_s > 1.0          # the loop was behind its queue for longer than the consumer time
    assert not r.of(0x080 + NODE), "EMCY: heartbeats queued behind the burst were taken as lost"
    assert r.emulator.state is not State.FAULT


def test_two_drives_on_one_bus_answer_only_their_own_node_id():
    channel = "device-two-drives"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    drives = [DriveEmulator(buses[0], node_id=2).start(),
              DriveEmulator(buses[1], node_id=3).start()]
    port = CanPort(buses[2])
    try:
        serials = [SdoClient(port, n, timeout=1.0).read(0x1018, 4, U32) for n in (2, 3)]
        assert serials == [2, 3]                          # serial number = node id
        SdoClient(port, 3, timeout=1.0).write(0x3100, 0, 800, U16)
        assert SdoClient(port, 2, timeout=1.0).read(0x3100, 0, U16) == 500
        port.send(0x000, bytes([0x01, 0]))                # NMT start to all
        assert wait_for(lambda: all(d.nmt_state == 0x05 for d in drives))
    finally:
        for d in drives:
            d.stop()
        port.close()
        for b in buses:
            b.shutdown()


def test_duplicate_consumer_entry_aborts_0x06040043(rig):
    r = rig()
    r.sdo.write(0x1016, 1, 0x21 << 16 | 100, U32)
    with pytest.raises(SdoAbortError) as info:
        r.sdo.write(0x1016, 2, 0x21 << 16 | 200, U32)
    assert info.value.code == 0x06040043


# ------------------------------------------------------------------ timing
def test_sync_timing_advances_only_with_sync_by_the_cycle_period(rig):
    r = rig(timing="sync")
    time.sleep(0.1)
    assert r.emulator.sim_time_s == 0.0
    r.syncs(10)
    assert r.emulator.axis.steps == 10 * 20             # 10 ms / 0.5 ms
    r.sdo.write(0x1006, 0, 2500, U32)
    r.syncs(4)
    assert r.emulator.axis.steps == 200 + 4 * 5


def test_cycle_period_that_is_not_a_servo_multiple_aborts(rig):
    r = rig()
    for value in (750, 10_001):                           # 0 is allowed: no SYNC period
        with pytest.raises(SdoAbortError) as info:
            r.sdo.write(0x1006, 0, value, U32)
        assert info.value.code == 0x06090030
    assert r.sdo.read(0x1006, 0, U32) == 10_000


@pytest.mark.parametrize("timing", ["free", "realtime"])
def test_free_and_realtime_timing_advance_without_sync(rig, timing):
    r = rig(timing=timing)
    assert wait_for(lambda: r.emulator.sim_time_s > 0.05, timeout=3.0)


def test_stop_is_idempotent_and_context_manager_joins(rig):
    bus = can.Bus(interface="virtual", channel="device-ctx")
    try:
        with DriveEmulator(bus, timing="free") as emulator:
            assert wait_for(lambda: emulator.running)
        assert not emulator.running
        emulator.stop()
        emulator.stop()
    finally:
        bus.shutdown()


@pytest.mark.parametrize("kwargs, word", [
    ({"timing": "fast"}, "timing"),
    ({"node_id": 0}, "node id"),
    ({"node_id": 128}, "node id"),
    ({"log_period_ms": 0}, "log period"),
    ({"log_period_ms": 1001}, "log period"),
])
def test_bad_constructor_arguments_raise_device_config_error(kwargs, word):
    bus = can.Bus(interface="virtual", channel="device-bad-args")
    try:
        with pytest.raises(DeviceConfigError, match=word):
            DriveEmulator(bus, **kwargs)
    finally:
        bus.shutdown()


# ------------------------------------------------------------------ robustness
_IDS = st.sampled_from([0x000, 0x080, 0x600 + NODE, 0x200 + NODE, 0x300 + NODE,
                        0x400 + NODE, 0x700 + 0x21]) | st.integers(0, 0x7FF)
_SDO_LIKE = st.builds(lambda cs, index, sub, data: bytes([cs]) + index.to_bytes(2, "little")
                      + bytes([sub]) + data,
                      st.integers(0, 255),
                      st.sampled_from([0x1006, 0x1010, 0x1016, 0x1017, 0x1A00, 0x1800,
                                       0x2F10, 0x3100, 0x3FFF, 0x6040, 0x6060, 0x607A,
                                       0x5555]),
                      st.integers(0, 9), st.binary(min_size=4, max_size=4))
_FRAMES = st.lists(st.tuples(_IDS, st.binary(max_size=8) | _SDO_LIKE), max_size=30)


@pytest.fixture(scope="module")
def robust_rig():
    r = Rig(timing="sync")
    r.emulator.start()
    yield r
    r.close()


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=_FRAMES)
def test_any_frames_never_stop_the_device(robust_rig, frames):
    r = robust_rig
    before = r.emulator.counters.frames
    for can_id, data in frames:
        r.port.send(can_id, data[:8])
    # let the device answer them all, so no stale SDO response reaches our client below
    assert wait_for(lambda: r.emulator.counters.frames >= before + len(frames))
    time.sleep(0.02)
    # whatever happened (stopped, reset, faults), a master can take it back
    r.port.send(0x000, bytes([0x80, 0]))                 # pre-operational
    assert r.sdo.read(0x1000, 0, U32) == 0x00020192
    assert r.emulator.running
    assert r.emulator.counters.handler_errors == 0
    assert r.emulator.last_sdo_exception is None          # no hook failed unexpectedly


# ------------------------------------------------------------------ dictionary
# issue 3 parameter table: index -> (min, max, default, engineering unit per raw unit)
ISSUE_TABLE = {
    0x3003: (1, 20, 10, 1.0), 0x3004: (0, 10000, 100, 1.0),
    0x3100: (10, 30000, 500, 0.1), 0x3105: (10, 30000, 300, 0.1),
    0x3101: (10, 32767, 750, 0.1), 0x3106: (10, 32767, 500, 0.1),
    0x3102: (10, 10000, 500, 0.1), 0x3107: (10, 10000, 500, 0.1),
    0x3104: (0, 2500, 50, 0.01), 0x3109: (0, 2500, 50, 0.01),
    0x3110: (0, 1000, 300, 0.1), 0x3112: (0, 1000, 0, 0.1),
    0x3115: (0, 1, 1, 1.0), 0x3222: (0, 10000, 0, 0.1),
}


def test_parameter_objects_follow_the_issue_table():
    od = build_dictionary(1)
    for index, (lo, hi, default, scale) in ISSUE_TABLE.items():
        e = od.entry((index, 0))
        assert (e.data_type, e.access.value) == (DataType.UNSIGNED16, "rw"), hex(index)
        assert (e.min, e.max, e.default) == (lo, hi, default), hex(index)
        assert e.scale == pytest.approx(scale), hex(index)
    assert [s.subindex for s in od.subentries(0x3FFF)] == [0, 1, 2, 3, 4]
    assert od.entry((0x3FFF, 4)).access.value == "ro"
    assert [s.subindex for s in od.subentries(0x2F10)] == [0, 1, 2, 3, 4, 5, 6]
    assert od.entry((0x2F10, 2)).data_type is DataType.DOMAIN
    assert (od.entry((0x2F10, 5)).min, od.entry((0x2F10, 5)).max) == (1, 200)
    assert od.entry((0x6060, 0)).data_type is DataType.INTEGER8


# ------------------------------------------------------------------ EDS
def test_eds_of_the_dictionary_imports_into_canopen_with_units_and_default_mapping(tmp_path):
    path = tmp_path / "drive.eds"
    path.write_text(export_eds(build_dictionary(1), node_id=1))
    od = canopen.import_od(str(path), 1)
    assert od[0x3100].min == 10 and od[0x3100].max == 30000 and od[0x3100].default == 500
    assert od[0x3101].default == 750 and od[0x3115].default == 1 and od[0x3222].default == 0
    assert (od[0x6064].unit, od[0x6064].factor) == ("mm", 0.001)   # raw um * 0.001 = mm
    assert (od[0x6071].unit, od[0x6071].factor) == ("%", 0.1)       # per mille * 0.1 = %
    assert od[0x2F10][2].data_type == canopen.objectdictionary.DOMAIN
    assert od[0x1A00][0].default == 2
    assert od[0x1A00][1].default == 0x6041 << 16 | 16   # statusword
    assert od[0x1A00][2].default == 0x6061 << 16 | 8    # mode display
    assert od[0x1A02][3].default == 0x60F4 << 16 | 32   # following error
    assert od[0x1600][1].default == 0x6040 << 16 | 16   # controlword in RPDO1


# ------------------------------------------------------------------ CLI
def _cli(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    entry = "import sys; from tools.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", entry, *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def test_cli_emulate_prints_one_line_and_exits_0_on_sigterm(tmp_path):
    params = tmp_path / "params.json"
    proc = _cli("emulate", "--interface", "virtual", "--channel", "cli-emulate",
                "--node-id", "4", "--timing", "sync", "--params", str(params))
    try:
        line = proc.stdout.readline()
        assert "node 4" in line and "sync" in line
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert out == "" and err == ""


@pytest.mark.parametrize("args, text", [
    (["--node-id", "0"], "node id"),
    (["--node-id", "1", "--plant", "/nonexistent/plant.toml"], "plant"),
    (["--node-id", "1", "--interface-x"], None),
])
def test_cli_emulate_bad_arguments_exit_2_with_one_line(args, text):
    base = ["emulate", "--interface", "virtual", "--channel", "cli-bad"]
    proc = _cli(*base, *args)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    if text is not None:
        assert len(err.strip().splitlines()) == 1 and text in err
    assert "Traceback" not in err


def test_cli_emulate_bad_params_file_exit_2(tmp_path):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"format": "servotune-drive-params",
                                  "parameters": {"0x3101": 99999}}))
    proc = _cli("emulate", "--interface", "virtual", "--channel", "cli-bad-params",
                "--node-id", "2", "--params", str(params))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert len(err.strip().splitlines()) == 1 and "0x3101" in err
