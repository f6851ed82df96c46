"""The independent `canopen` library's BaseNode402 drives the emulator over a virtual bus.

The master's object dictionary is rebuilt from ours with canopen's own classes (names, types,
access), so canopen does its own encoding and decoding; every expectation below comes from
CiA 301/402 (abort codes, state names, statusword masks), not from our code.
"""

from __future__ import annotations

import itertools
import time

import can
import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.profiles.p402 import BaseNode402

from drive_emulator import DriveEmulator
from drive_emulator.device import State
from protocol.od import Access, ObjectType

NODE = 5
_channels = itertools.count()


def canopen_od(our_od) -> canopen.ObjectDictionary:
    """canopen's dictionary with the same objects (types, access, mappability) as ours."""
    od = canopen.ObjectDictionary()
    for obj in our_od.objects():
        subs = our_od.subentries(obj.index)
        if obj.object_type is ObjectType.VAR:
            od.add_object(_variable(subs[0], obj.name))
            continue
        container = (ODRecord if obj.object_type is ObjectType.RECORD else ODArray)(
            obj.name, obj.index)
        for e in subs:
            container.add_member(_variable(e, e.name))
        od.add_object(container)
    return od


def _variable(entry, name: str) -> ODVariable:
    var = ODVariable(name, entry.index, entry.subindex)
    var.data_type = int(entry.data_type)
    var.access_type = {Access.RO: "ro", Access.WO: "wo", Access.RW: "rw",
                       Access.CONST: "const"}[entry.access]
    var.pdo_mappable = entry.pdo_mappable
    if isinstance(entry.default, (int, float)) and not isinstance(entry.default, bool):
        var.default = entry.default
    return var


def wait_until(predicate, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.fixture
def peer():
    """(emulator, canopen node, network) on a fresh virtual channel, SYNC every 10 ms."""
    channel = f"canopen-peer-{next(_channels)}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    emulator = DriveEmulator(device_bus, node_id=NODE, timing="sync")
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    node = BaseNode402(NODE, canopen_od(emulator.dictionary))
    # the library's timeouts (0.2 .. 0.8 s) assume an idle machine; the test machine is shared
    node.TIMEOUT_CHECK_TPDO = 1.0
    node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
    node.TIMEOUT_SWITCH_STATE_FINAL = 4.0
    node.TIMEOUT_SWITCH_OP_MODE = 2.0
    network.add_node(node)
    emulator.start()
    try:
        node.nmt.state = "OPERATIONAL"
        assert wait_until(lambda: emulator.nmt_state == 0x05)
        network.sync.start(0.01)
        node.setup_402_state_machine()
        assert node.tpdo[1].wait_for_reception(1.0) is not None   # TPDO1: event timer 100 ms
        yield emulator, node, network
    finally:
        network.sync.stop()
        network.disconnect()
        emulator.stop()
        device_bus.shutdown()


def test_base_node_402_walks_every_state_to_operation_enabled(peer):
    emulator, node, _ = peer
    assert node.state == "SWITCH ON DISABLED"
    for target, ours in (("READY TO SWITCH ON", State.READY_TO_SWITCH_ON),
                         ("SWITCHED ON", State.SWITCHED_ON),
                         ("OPERATION ENABLED", State.OPERATION_ENABLED)):
        node.state = target
        assert node.state == target
        assert emulator.state is ours
    assert emulator.axis.enabled
    # quick stop with option code 6 (stay in QUICK STOP ACTIVE), back by transition 16; with
    # the default option 2 a drive at rest leaves that state at once (tested in test_cia402)
    node.sdo[0x605A].raw = 6
    node.state = "QUICK STOP ACTIVE"
    assert emulator.state is State.QUICK_STOP_ACTIVE
    node.state = "OPERATION ENABLED"
    assert emulator.state is State.OPERATION_ENABLED
    node.state = "SWITCHED ON"
    assert emulator.state is State.SWITCHED_ON and not emulator.axis.enabled
    node.state = "SWITCH ON DISABLED"
    assert emulator.state is State.SWITCH_ON_DISABLED


def test_base_node_402_switches_modes_and_reads_them_back(peer):
    emulator, node, _ = peer
    node.state = "OPERATION ENABLED"
    for mode in ("CYCLIC SYNCHRONOUS POSITION", "PROFILED VELOCITY",
                 "CYCLIC SYNCHRONOUS VELOCITY", "PROFILED POSITION"):
        node.op_mode = mode
        assert node.op_mode == mode
    assert node.sdo[0x6061].raw == 1
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
    assert not node.is_op_mode_supported("HOMING")


def test_profile_velocity_mode_moves_the_axis_at_the_target_velocity(peer):
    emulator, node, _ = peer
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED VELOCITY"
    node.sdo[0x60FF].raw = 100_000          # 100 mm/s in um/s
    assert wait_until(lambda: abs(node.sdo[0x606C].raw - 100_000) < 10_000, timeout=5.0)


def test_parameters_read_write_and_abort_codes(peer):
    _, node, _ = peer
    assert node.sdo[0x3100].raw == 500               # paper Table 2: 50.0 /s
    node.sdo[0x3100].raw = 650
    assert node.sdo[0x3100].raw == 650
    cases = [
        (lambda: setattr(node.sdo[0x3100], "raw", 30001), 0x06090031),   # above max 30000
        (lambda: setattr(node.sdo[0x3100], "raw", 9), 0x06090032),       # below min 10
        (lambda: setattr(node.sdo[0x6041], "raw", 0), 0x06010002),       # read-only
        (lambda: node.sdo.upload(0x5555, 0), 0x06020000),                # no such object
        (lambda: node.sdo.upload(0x1018, 9), 0x06090011),                # no such sub-index
        (lambda: node.sdo.upload(0x3FFF, 2), 0x06010001),                # write-only commit
        (lambda: setattr(node.sdo[0x6060], "raw", 6), 0x06090030),       # homing unsupported
    ]
    for action, code in cases:
        with pytest.raises(canopen.SdoAbortedError) as info:
            action()
        assert info.value.code == code


def test_notch_parameters_write_reach_the_axis_and_out_of_range_aborts(peer):
    emulator, node, _ = peer
    # factory: both notches off (5000 Hz, MINAS' convention), width 1.00, full depth
    assert [node.sdo[i].raw for i in range(0x3201, 0x3207)] == [5000, 100, 0, 5000, 100, 0]
    node.sdo[0x3201].raw = 310
    node.sdo[0x3202].raw = 45
    node.sdo[0x3206].raw = 30
    assert (node.sdo[0x3201].raw, node.sdo[0x3202].raw, node.sdo[0x3206].raw) == (310, 45, 30)
    assert wait_until(lambda: emulator.axis.params.notch1_hz == 310.0)
    p = emulator.axis.params
    assert (p.notch1_width, p.notch2_depth_pct) == (pytest.approx(0.45), 30.0)
    cases = [(0x3201, 5001, 0x06090031), (0x3201, 49, 0x06090032),       # 50..5000 Hz
             (0x3202, 501, 0x06090031), (0x3202, 4, 0x06090032),         # width 0.05..5.00
             (0x3203, 101, 0x06090031), (0x3206, 101, 0x06090031),       # depth 0..100 %
             (0x3204, 0, 0x06090032), (0x3205, 0, 0x06090032)]
    for index, raw, code in cases:
        with pytest.raises(canopen.SdoAbortedError) as info:
            node.sdo[index].raw = raw
        assert info.value.code == code, (hex(index), raw)
    assert node.sdo[0x3201].raw == 310 and emulator.axis.params.notch1_hz == 310.0


def test_tpdo_remapped_with_pdo_save_carries_the_new_objects(peer):
    emulator, node, network = peer
    tpdo = node.tpdo[4]
    tpdo.clear()
    tpdo.add_variable(0x6064)           # position actual value
    tpdo.add_variable(0x3FFF, 4)        # active parameter set counter
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    assert node.sdo[0x1A03][0].raw == 2
    assert node.sdo[0x1A03][1].raw == 0x60640020
    assert node.sdo[0x1A03][2].raw == 0x3FFF0410
    count = node.sdo[0x3FFF][4].raw
    node.sdo[0x3101].raw = 800          # one parameter write: one more parameter set
    assert node.sdo[0x3FFF][4].raw == count + 1
    network.sync.stop()
    time.sleep(0.05)
    tpdo.wait_for_reception(0.01)       # drop what is queued
    position = node.sdo[0x6064].raw     # no SYNC, no simulated time until the next one
    network.sync.transmit()
    assert tpdo.wait_for_reception(1.0) is not None
    assert tpdo[0].raw == position      # TPDOs are sampled at the SYNC, before its cycle
    assert tpdo[1].raw == count + 1


def test_following_error_is_reported_by_emcy_0x8611_and_fault_reset_recovers(peer):
    emulator, node, _ = peer
    node.sdo[0x6065].raw = 1000         # 1 mm window
    node.sdo[0x6066].raw = 10           # 10 ms
    node.state = "OPERATION ENABLED"
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    start = node.sdo[0x6064].raw
    node.sdo[0x607A].raw = start + 10_000           # a 10 mm step in CSP (500 mm/s demand)
    assert wait_until(lambda: any(e.code == 0x8611 for e in node.emcy.log), timeout=5.0)
    emcy = next(e for e in node.emcy.log if e.code == 0x8611)
    assert emcy.register & 0x01
    assert wait_until(lambda: node.state == "FAULT")
    assert node.statusword & (1 << 13)               # following error bit
    assert node.sdo[0x603F].raw == 0x8611
    node.controlword = 0x0000
    node.controlword = 0x0080                        # rising edge of bit 7
    assert wait_until(lambda: node.state == "SWITCH ON DISABLED")
    assert node.sdo[0x603F].raw == 0
    assert wait_until(lambda: node.emcy.active == [])   # EMCY 0x0000 error reset was sent
