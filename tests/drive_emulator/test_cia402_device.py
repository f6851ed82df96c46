"""The device's CiA 402 behaviour: statusword per state, transitions, fault reset edge,
quick stop option codes, PP handshake, halt. Statusword masks are taken from the `canopen`
library's table (canopen.profiles.p402.State402.SW_MASK), not from our code.
"""

from __future__ import annotations

import itertools
import time

import can
import pytest
from canopen.profiles.p402 import State402

from drive_emulator import DriveEmulator
from drive_emulator.device import State
from protocol.errors import SdoAbortError
from protocol.od import DataType

from .rigs import sdo_rig

NODE = 11
U16, U32, I8, I16, I32 = (DataType.UNSIGNED16, DataType.UNSIGNED32, DataType.INTEGER8,
                          DataType.INTEGER16, DataType.INTEGER32)
_channels = itertools.count()


def wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.01)
    return predicate()


def shown_state(statusword: int) -> str:
    """The state name canopen's masks decode from a statusword."""
    names = [name for name, (mask, value) in State402.SW_MASK.items()
             if statusword & mask == value]
    assert len(names) == 1, (hex(statusword), names)
    return names[0]


@pytest.fixture
def offline():
    """An emulator whose thread is not started: the test writes through the dictionary
    (exactly what an SDO download does after decoding) and reads the statusword."""
    bus = can.Bus(interface="virtual", channel=f"cia402-offline-{next(_channels)}")
    emulator = DriveEmulator(bus, node_id=NODE)
    od = emulator.dictionary

    def cw(value: int) -> str:
        od.write_raw(0x6040, 0, value.to_bytes(2, "little"))
        return shown_state(od.get(0x6041))
    yield emulator, cw
    bus.shutdown()


@pytest.fixture
def rig():
    yield from sdo_rig(NODE, "cia402")


def test_statusword_shows_each_state_of_the_standard_walk(offline):
    emulator, cw = offline
    assert shown_state(emulator.dictionary.get(0x6041)) == "SWITCH ON DISABLED"
    assert cw(0x06) == "READY TO SWITCH ON"
    assert cw(0x07) == "SWITCHED ON"
    assert cw(0x0F) == "OPERATION ENABLED"
    assert emulator.axis.enabled
    assert cw(0x07) == "SWITCHED ON"            # transition 5: disable operation
    assert not emulator.axis.enabled
    assert cw(0x06) == "READY TO SWITCH ON"     # 6
    assert cw(0x00) == "SWITCH ON DISABLED"     # 7
    sw = emulator.dictionary.get(0x6041)
    assert sw & (1 << 9)                         # remote


def test_disable_voltage_and_shutdown_from_operation_enabled(offline):
    emulator, cw = offline
    for word in (0x06, 0x07, 0x0F):
        cw(word)
    assert cw(0x06) == "READY TO SWITCH ON"     # transition 8
    for word in (0x07, 0x0F):
        cw(word)
    assert cw(0x00) == "SWITCH ON DISABLED"     # transition 9
    assert not emulator.axis.enabled


def test_enable_operation_in_ready_switches_on_and_enables(offline):
    emulator, cw = offline
    cw(0x06)
    assert cw(0x0F) == "OPERATION ENABLED"      # transitions 3 then 4
    assert emulator.state is State.OPERATION_ENABLED


def test_commands_that_do_not_apply_leave_the_state(offline):
    _, cw = offline
    assert cw(0x0F) == "SWITCH ON DISABLED"     # enable from switch-on disabled: nothing
    assert cw(0x07) == "SWITCH ON DISABLED"


def test_quick_stop_option_0_disables_at_once(offline):
    emulator, cw = offline
    emulator.dictionary.write_raw(0x605A, 0, (0).to_bytes(2, "little"))
    for word in (0x06, 0x07, 0x0F):
        cw(word)
    assert cw(0x02) == "SWITCH ON DISABLED"     # 11 and 12 together
    assert not emulator.axis.enabled


def test_quick_stop_ramps_to_rest_then_switch_on_disabled(rig):
    emulator, sdo, syncs = rig()
    sdo.write(0x6060, 0, 3, I8)                 # PV
    sdo.write(0x60FF, 0, 200_000, I32)          # 200 mm/s
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    syncs(50)                                   # 0.5 s: at speed
    assert sdo.read(0x606C, 0, I32) > 150_000
    sdo.write(0x6040, 0, 0x02, U16)
    assert shown_state(sdo.read(0x6041, 0, U16)) == "QUICK STOP ACTIVE"
    syncs(60)
    assert shown_state(sdo.read(0x6041, 0, U16)) == "SWITCH ON DISABLED"
    assert abs(emulator.axis.act_vel_mm_s) < 5.0


def test_quick_stop_option_6_holds_and_enable_operation_resumes(rig):
    emulator, sdo, syncs = rig()
    sdo.write(0x605A, 0, 6, I16)
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    sdo.write(0x6040, 0, 0x02, U16)
    syncs(30)
    assert shown_state(sdo.read(0x6041, 0, U16)) == "QUICK STOP ACTIVE"
    assert emulator.axis.enabled
    sdo.write(0x6040, 0, 0x0F, U16)             # transition 16
    assert shown_state(sdo.read(0x6041, 0, U16)) == "OPERATION ENABLED"


def provoke_following_error(sdo, syncs) -> None:
    sdo.write(0x6065, 0, 500, U32)              # 0.5 mm
    sdo.write(0x6066, 0, 5, U16)                # 5 ms
    sdo.write(0x6060, 0, 8, I8)                 # CSP
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    here = sdo.read(0x6064, 0, I32)
    sdo.write(0x607A, 0, here + 5_000, I32)     # 5 mm step
    syncs(30)


def test_fault_reset_on_rising_edge_of_bit_7_clears_the_fault(rig):
    emulator, sdo, syncs = rig()
    provoke_following_error(sdo, syncs)
    sw = sdo.read(0x6041, 0, U16)
    assert shown_state(sw) == "FAULT" and sw & (1 << 13)
    assert sdo.read(0x603F, 0, U16) == 0x8611
    assert sdo.read(0x1001, 0, DataType.UNSIGNED8) & 0x01
    sdo.write(0x6040, 0, 0x0080, U16)          # rising edge (previous word 0x0F)
    assert shown_state(sdo.read(0x6041, 0, U16)) == "SWITCH ON DISABLED"
    assert sdo.read(0x603F, 0, U16) == 0
    assert sdo.read(0x1001, 0, DataType.UNSIGNED8) == 0


def test_fault_reset_bit_held_high_does_not_reset_a_new_fault(rig):
    emulator, sdo, syncs = rig()
    master_node = 0x20
    sdo.write(0x6040, 0, 0x0080, U16)          # bit 7 high from now on (no fault yet)
    sdo.write(0x1016, 1, master_node << 16 | 50, U32)
    sdo.port.send(0x700 + master_node, bytes([0x05]))   # one heartbeat, then silence
    assert wait_for(lambda: emulator.state is State.FAULT, 3.0)   # heartbeat lost
    sdo.write(0x6040, 0, 0x0080, U16)          # same word again: no edge
    assert emulator.state is State.FAULT
    sdo.write(0x6040, 0, 0x0000, U16)
    sdo.write(0x6040, 0, 0x0080, U16)          # edge
    assert emulator.state is State.SWITCH_ON_DISABLED


def test_profile_position_move_acknowledges_and_reaches_the_target(rig):
    emulator, sdo, syncs = rig()
    sdo.write(0x6060, 0, 1, I8)                 # PP
    sdo.write(0x6081, 0, 200_000, U32)          # 200 mm/s
    sdo.write(0x6083, 0, 2_000_000, U32)        # 2000 mm/s^2
    sdo.write(0x6084, 0, 2_000_000, U32)
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    start = sdo.read(0x6064, 0, I32)
    target = start + 50_000                     # 50 mm
    sdo.write(0x607A, 0, target, I32)
    sdo.write(0x6040, 0, 0x1F, U16)             # new set-point (bit 4)
    sw = sdo.read(0x6041, 0, U16)
    assert sw & (1 << 12) and not sw & (1 << 10)
    sdo.write(0x6040, 0, 0x0F, U16)
    assert not sdo.read(0x6041, 0, U16) & (1 << 12)
    # 50 mm at 200 mm/s with 0.1 s ramps: 0.35 s; allow settling
    syncs(35)
    demand = sdo.read(0x6062, 0, I32)
    assert abs(demand - target) < 1_000         # the profile is nearly there
    syncs(40)
    sw = sdo.read(0x6041, 0, U16)
    assert sw & (1 << 10)                       # target reached
    assert sdo.read(0x6062, 0, I32) == target
    assert abs(sdo.read(0x6064, 0, I32) - target) <= 100
    # the profile never exceeded the profile velocity
    assert emulator.axis.log.records()["cmd_vel"].max() <= 200.0 + 1e-3


def test_halt_in_profile_velocity_stops_and_release_resumes(rig):
    emulator, sdo, syncs = rig()
    sdo.write(0x6060, 0, 3, I8)
    sdo.write(0x60FF, 0, 100_000, I32)
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    syncs(40)
    assert abs(sdo.read(0x606C, 0, I32) - 100_000) < 10_000
    sdo.write(0x6040, 0, 0x010F, U16)          # halt
    syncs(40)
    assert abs(sdo.read(0x606C, 0, I32)) < 10_000
    assert shown_state(sdo.read(0x6041, 0, U16)) == "OPERATION ENABLED"
    sdo.write(0x6040, 0, 0x000F, U16)
    syncs(40)
    assert abs(sdo.read(0x606C, 0, I32) - 100_000) < 10_000


def test_over_speed_raises_emcy_0x8400_and_faults(rig):
    emulator, sdo, syncs = rig()
    limit_um_s = emulator.plant.drive.overspeed_rpm / 60.0 * emulator.plant.transmission.lead_mm \
        * 1000.0
    sdo.write(0x6060, 0, 9, I8)                 # CSV
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    sdo.write(0x60FF, 0, int(limit_um_s * 1.3), I32)
    syncs(50)
    assert sdo.read(0x603F, 0, U16) == 0x8400
    assert shown_state(sdo.read(0x6041, 0, U16)) == "FAULT"


def test_unsupported_mode_is_refused_and_display_follows_supported_ones(offline):
    emulator, _ = offline
    od = emulator.dictionary
    for mode in (1, 3, 8, 9, 10, -1):
        od.write_raw(0x6060, 0, mode.to_bytes(1, "little", signed=True))
        assert od.get(0x6061) == mode
    supported = od.get(0x6502)
    # CiA 402 bit numbers: PP 0, PV 2, CSP 7, CSV 8, CST 9; none of HM (5), IP (6), PT (3)
    assert supported & 0xFFFF == (1 << 0) | (1 << 2) | (1 << 7) | (1 << 8) | (1 << 9)
    for mode in (2, 4, 6, 7):
        with pytest.raises(SdoAbortError) as info:
            od.write_raw(0x6060, 0, mode.to_bytes(1, "little"))
        assert info.value.code == 0x06090030


def test_test_run_mode_starts_the_program_of_0x2E00_and_restarts_on_a_new_one(rig):
    emulator, sdo, syncs = rig()
    sdo.write(0x2E00, 1, 1, DataType.UNSIGNED8)
    sdo.write(0x2E00, 3, 300, U32)                  # speed 1: 300 mm/s
    sdo.write(0x6060, 0, -1, I8)
    for word in (0x06, 0x07, 0x0F):
        sdo.write(0x6040, 0, word, U16)
    assert emulator.test_run.program == 1 and emulator.test_run.speed1_mm_s == 300.0
    syncs(200)                                      # 2 s: on the plateau
    assert abs(sdo.read(0x606B, 0, I32) - 300_000) < 1_000
    assert not sdo.read(0x6041, 0, U16) & (1 << 10)  # running: target not reached
    sdo.write(0x2E00, 1, 3, DataType.UNSIGNED8)
    sdo.write(0x6060, 0, -1, I8)                    # same mode again, new program
    assert emulator.test_run.program == 3
    assert emulator.axis.program_running
