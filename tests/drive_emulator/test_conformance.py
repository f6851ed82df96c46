"""CiA 301/402 conformance of the emulated drive, with the independent ``canopen`` library as
the reader of its EDS and as its master (issue 14, items 8-13).

Every expectation comes from the standards (CiA 306 EDS keys, CiA 301 identity, EMCY and
store/restore rules, CiA 402 objects) or from the drive's own identity object, never from the
code under test.
"""

from __future__ import annotations

import configparser
import itertools
import time

import can
import canopen
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.device import State
from tools.cli import main

VENDOR_ID, PRODUCT_CODE, REVISION = 0xA5E, 0x400, 0x10000
NODE = 5
SAVE, LOAD = 0x65766173, 0x64616F6C     # CiA 301 signatures "save", "load"
_channels = itertools.count()


@pytest.fixture
def rig(tmp_path):
    """``make(**DriveEmulator kwargs) -> (emulator, node, network)``: the emulator in sync
    timing and a canopen RemoteNode built from the drive's own exported EDS; no SYNC runs
    unless a test sends one (``network.sync.transmit()``)."""
    eds = exported_eds(tmp_path, NODE)
    made = []

    def make(**kwargs):
        channel = f"conformance-{next(_channels)}"
        device_bus = can.Bus(interface="virtual", channel=channel)
        kwargs.setdefault("timing", "sync")
        emulator = DriveEmulator(device_bus, node_id=NODE, **kwargs)
        network = canopen.Network()
        network.connect(interface="virtual", channel=channel)
        node = network.add_node(NODE, eds)
        node.sdo.RESPONSE_TIMEOUT = 2.0     # a shared test machine
        made.append((emulator, network, device_bus))
        emulator.start()
        return emulator, node, network

    yield make
    for emulator, network, device_bus in made:
        network.disconnect()
        emulator.stop()
        device_bus.shutdown()


def wait_until(predicate, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def syncs(node, network, n: int) -> None:
    """Send n SYNCs and return once the drive has simulated them (an SDO answer comes after)."""
    for _ in range(n):
        network.sync.transmit()
    node.sdo[0x1001].raw


def exported_eds(tmp_path, node: int) -> str:
    out = tmp_path / f"drive{node}.eds"
    assert main(["eds", "-o", str(out), "--node-id", str(node)]) == 0
    return str(out)


def ini_of(path: str) -> configparser.RawConfigParser:
    ini = configparser.RawConfigParser()
    ini.optionxform = str
    ini.read(path)
    return ini


# --- item 8: the EDS ---------------------------------------------------------------------------
def test_eds_device_info_matches_the_identity_object(tmp_path):
    ini = ini_of(exported_eds(tmp_path, 1))
    info = ini["DeviceInfo"]
    assert int(info["VendorNumber"], 0) == VENDOR_ID
    assert int(info["ProductNumber"], 0) == PRODUCT_CODE
    assert int(info["RevisionNumber"], 0) == REVISION
    assert info["ProductName"] == ini["1008"]["DefaultValue"]
    assert info["SimpleBootUpSlave"] == "1"           # the drive boots itself (CiA 306)
    assert "DeviceComissioning" not in ini            # a DCF section, not an EDS one


@pytest.mark.parametrize("node", [1, 5])
def test_eds_node_dependent_cob_ids_are_relative_and_canopen_resolves_them(tmp_path, node):
    path = exported_eds(tmp_path, node)
    ini = ini_of(path)
    relative = {"1014": "$NODEID+0x80", "1200sub1": "$NODEID+0x600",
                "1200sub2": "$NODEID+0x580", "1400sub1": "$NODEID+0x200",
                "1800sub1": "$NODEID+0x40000180"}
    for section, text in relative.items():
        assert ini[section]["DefaultValue"] == text, section
    od = canopen.import_od(path, node)
    assert od[0x1014].default == 0x80 + node
    assert od[0x1200][1].default == 0x600 + node
    assert od[0x1200][2].default == 0x580 + node
    assert od[0x1400][1].default == 0x200 + node
    assert od[0x1801][1].default == 0x40000280 + node
    assert od[0x1018][1].default == VENDOR_ID
    # the same file serves another node id
    other = canopen.import_od(path, 7)
    assert other[0x1200][1].default == 0x607


def test_eds_units_label_what_phys_returns(tmp_path):
    od = canopen.import_od(exported_eds(tmp_path, 1), 1)
    # raw 0x6064 is um; canopen's .phys = raw * Factor; so Unit must be the unit of raw*Factor
    for index, sub, unit in ((0x6064, 0, "mm"), (0x606C, 0, "mm/s"), (0x6083, 0, "mm/s^2"),
                             (0x6077, 0, "%"), (0x6092, 1, "mm"), (0x2F20, 2, "Hz")):
        var = od[index] if sub == 0 else od[index][sub]
        assert var.unit == unit, hex(index)
    for var in _variables(od):
        if var.factor != 1:
            assert var.unit not in ("um", "um/s", "um/s^2", "per mille", "mHz"), var.name


def test_eds_values_hold_no_equals_sign(tmp_path):
    with open(exported_eds(tmp_path, 1), encoding="ascii") as fh:
        for line in fh:
            key, sep, value = line.partition("=")
            assert "=" not in value, line


def _variables(od):
    for obj in od.values():
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            yield obj
        else:
            yield from obj.values()


# --- item 9: 0x1006 = 0 ----------------------------------------------------------------------
def test_cycle_period_0_is_accepted_and_a_sync_keeps_the_last_period(rig):
    emulator, node, network = rig()
    node.sdo[0x1006].raw = 5000
    node.sdo[0x1006].raw = 0                  # CiA 301: 0 = no SYNC period (not used)
    assert node.sdo[0x1006].raw == 0
    t0 = emulator.sim_time_s
    syncs(node, network, 10)
    assert emulator.sim_time_s - t0 == pytest.approx(10 * 0.005)


# --- item 10: EMCY register = 0x1001, and the error reset ------------------------------------
def test_emcy_register_matches_0x1001_and_an_error_reset_follows(rig):
    emulator, node, network = rig()
    node.nmt.state = "OPERATIONAL"
    assert wait_until(lambda: emulator.nmt_state == 0x05)
    network.send_message(0x200 + NODE, b"\x06")           # RPDO1 maps 3 bytes
    emcy = node.emcy.wait(0x8210, timeout=3.0)
    assert emcy is not None
    assert emcy.register & 0x11 == 0x11                   # generic + communication
    assert node.sdo[0x1001].raw == emcy.register
    network.send_message(0x200 + NODE, b"\x00\x00\x00")   # a good RPDO1: the error is gone
    reset = node.emcy.wait(0x0000, timeout=3.0)
    assert reset is not None
    assert reset.register == node.sdo[0x1001].raw == 0
    assert node.emcy.active == []


# --- item 11: 0x1011 "load", then a reset ----------------------------------------------------
def test_restore_defaults_holds_after_reset_node_and_restart(rig, tmp_path):
    path = tmp_path / "params.json"
    emulator, node, network = rig(params_file=path)
    node.sdo[0x3100].raw = 700
    node.sdo[0x1010][1].raw = SAVE
    node.sdo[0x1011][1].raw = LOAD
    node.nmt.send_command(0x81)                            # reset node
    node.nmt.wait_for_bootup(3.0)
    assert node.sdo[0x3100].raw == 500                     # the factory value (paper Table 2)
    emulator.stop()
    _, node2, _ = rig(params_file=path)                   # power cycle: a new process
    assert node2.sdo[0x3100].raw == 500


# --- item 13: 0x6007 abort connection option code -----------------------------------------
def moving_in_pv(rig, option: int | None):
    """A drive in free timing (time runs without SYNCs) moving at 100 mm/s in PV, 0x6007 =
    ``option`` (None: the factory value), then NMT STOPPED by the canopen master."""
    emulator, node, network = rig(timing="free")
    if option is not None:
        node.sdo[0x6007].raw = option
    node.sdo[0x6060].raw = 3                              # PV
    for word in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = word
    node.sdo[0x60FF].raw = 100_000                        # um/s
    assert wait_until(lambda: abs(emulator.axis.act_vel_mm_s - 100.0) < 10.0, timeout=5.0)
    node.nmt.state = "STOPPED"
    assert wait_until(lambda: emulator.nmt_state == 0x04)
    return emulator, node


def test_abort_connection_factory_value_is_fault_on_nmt_stopped(rig):
    emulator, node = moving_in_pv(rig, None)
    assert wait_until(lambda: emulator.state is State.FAULT, timeout=5.0)
    assert not emulator.axis.enabled
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x6007].raw == 1                      # the documented default
    assert node.sdo[0x603F].raw != 0


@pytest.mark.parametrize("option, final", [(2, State.SWITCH_ON_DISABLED),
                                           (3, State.SWITCH_ON_DISABLED)])
def test_abort_connection_disable_voltage_and_quick_stop_stop_the_axis(rig, option, final):
    emulator, _ = moving_in_pv(rig, option)
    assert wait_until(lambda: emulator.state is final, timeout=5.0)
    assert not emulator.axis.enabled
    assert wait_until(lambda: abs(emulator.axis.act_vel_mm_s) < 5.0)   # was 100 mm/s


def test_abort_connection_0_keeps_the_axis_moving(rig):
    emulator, _ = moving_in_pv(rig, 0)
    # the mean velocity over 0.3 s of drive time (one sample could sit on a load bump or noise)
    t0, p0 = emulator.axis.t_s, emulator.axis.act_pos_mm
    time.sleep(0.3)
    t1, p1 = emulator.axis.t_s, emulator.axis.act_pos_mm
    assert emulator.state is State.OPERATION_ENABLED
    assert t1 - t0 > 0.1
    assert abs((p1 - p0) / (t1 - t0) - 100.0) < 10.0


def test_abort_connection_quick_stop_on_heartbeat_loss_reports_and_resets_the_error(rig):
    emulator, node, network = rig()
    master = 0x21
    node.sdo[0x6007].raw = 3
    node.sdo[0x1016][1].raw = master << 16 | 300          # watch node 0x21, 300 ms
    for word in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = word
    network.send_message(0x700 + master, b"\x05")         # heard once, then silent
    emcy = node.emcy.wait(0x8130, timeout=3.0)
    assert emcy is not None and emcy.data[0] == master
    assert emulator.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)   # no fault
    assert node.sdo[0x1001].raw == emcy.register and emcy.register & 0x11 == 0x11
    network.send_message(0x700 + master, b"\x05")         # the master is back
    reset = node.emcy.wait(0x0000, timeout=3.0)
    assert reset is not None and reset.register == node.sdo[0x1001].raw == 0


# --- item 12: PV target reached (0x606D/0x606E) and the TPDO inhibit time --------------------
TARGET_REACHED = 1 << 10


def enabled_in_pv(node, network, target_um_s: int) -> None:
    node.sdo[0x6060].raw = 3
    for word in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = word
    node.sdo[0x60FF].raw = target_um_s


def test_pv_target_reached_is_steady_at_a_steady_velocity(rig):
    emulator, node, network = rig()
    assert node.sdo[0x606D].raw == 10_000                 # velocity window, um/s
    assert node.sdo[0x606E].raw > 0                       # velocity window time, ms
    enabled_in_pv(node, network, 100_000)                 # 100 mm/s
    syncs(node, network, 100)                             # 1 s: ramped up (0x6083 2 m/s^2)
    bits = []
    for _ in range(200):                                  # 2 s, one look per 10 ms cycle
        syncs(node, network, 1)
        bits.append(bool(node.sdo[0x6041].raw & TARGET_REACHED))
    assert all(bits), f"{bits.count(False)} of 200 cycles not reached"
    node.sdo[0x60FF].raw = 200_000                        # a new target: not reached at once
    assert not node.sdo[0x6041].raw & TARGET_REACHED
    syncs(node, network, 100)
    assert node.sdo[0x6041].raw & TARGET_REACHED


def test_pv_target_reached_waits_for_the_window_time(rig):
    emulator, node, network = rig()
    node.sdo[0x606E].raw = 100                            # ms
    enabled_in_pv(node, network, 0)                       # at rest, at the target
    syncs(node, network, 9)                               # 90 ms in the window
    assert not node.sdo[0x6041].raw & TARGET_REACHED
    syncs(node, network, 2)                               # 110 ms
    assert node.sdo[0x6041].raw & TARGET_REACHED


def test_tpdo_inhibit_time_holds_when_a_send_is_late(rig):
    """TPDO1 (event driven, inhibit 0x1800:3 = 100 x 100 us) while its events come every
    millisecond; some frames reach the bus 4 ms after the drive decided to send them (a busy
    machine). No two frames may be closer than 10 ms on the bus."""
    emulator, node, network = rig()
    assert node.sdo[0x1800][3].raw == 100
    stamps = []
    network.subscribe(0x180 + NODE, lambda cob_id, data, t: stamps.append(t))
    real_send, count = emulator.bus.send, itertools.count()

    def late_send(msg, timeout=None):
        if msg.arbitration_id == 0x180 + NODE and next(count) % 2 == 0:
            time.sleep(0.004)
        real_send(msg, timeout)
    emulator.bus.send = late_send
    node.nmt.state = "OPERATIONAL"
    for word in (0x06, 0x07, 0x0F):
        node.sdo[0x6040].raw = word
    end = time.monotonic() + 0.5
    mode = 3
    while time.monotonic() < end:                         # mode display changes: events
        mode = 9 if mode == 3 else 3
        node.sdo[0x6060].raw = mode
    time.sleep(0.05)
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert len(gaps) >= 10
    assert min(gaps) >= 0.010, f"min gap {min(gaps) * 1000:.2f} ms"
