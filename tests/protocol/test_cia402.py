"""CiA 402: statusword decoding, controlword commands, the numbered transitions, objects."""

import pytest
from hypothesis import given, strategies as st

from protocol.cia402 import (STATUSWORD_STATES, TRANSITIONS, Cia402State, Command, Controlword,
                             OpMode, add_cia402_objects, decode_controlword, decode_statusword,
                             next_state, statusword_bits, supported_modes_value)
from protocol.errors import FrameError, SdoAbortError
from protocol.od import Access, DataType, ObjectDictionary

S = Cia402State

# statuswords as real drives send them (state bits plus voltage enabled / remote / target reached)
STATUSWORDS = [
    (0x0000, S.NOT_READY_TO_SWITCH_ON),
    (0x0250, S.SWITCH_ON_DISABLED),
    (0x0231, S.READY_TO_SWITCH_ON),
    (0x0233, S.SWITCHED_ON),
    (0x0637, S.OPERATION_ENABLED),
    (0x0617, S.QUICK_STOP_ACTIVE),
    (0x021F, S.FAULT_REACTION_ACTIVE),
    (0x0218, S.FAULT),
    (0x0238, S.FAULT),
]


@pytest.mark.parametrize("sw,state", STATUSWORDS)
def test_decode_statusword_real_words(sw, state):
    assert decode_statusword(sw) is state


@pytest.mark.parametrize("state", list(S))
def test_statusword_bits_decode_back_to_their_state(state):
    assert decode_statusword(statusword_bits(state)) is state
    assert decode_statusword(statusword_bits(state) | 0xFF90 & ~STATUSWORD_STATES[state][0]) is state


def test_statusword_without_state_raises_frame_error():
    with pytest.raises(FrameError):
        decode_statusword(0x0001)


@given(st.integers(0, 0xFFFF))
def test_decode_statusword_any_word_is_state_or_frame_error(sw):
    try:
        state = decode_statusword(sw)
    except FrameError:
        return
    mask, value = STATUSWORD_STATES[state]
    assert sw & mask == value


@pytest.mark.parametrize("cw,prev,command", [
    (0x0006, 0, Command.SHUTDOWN), (0x0007, 0, Command.SWITCH_ON),
    (0x000F, 0, Command.ENABLE_OPERATION), (0x0000, 0, Command.DISABLE_VOLTAGE),
    (0x0002, 0, Command.QUICK_STOP), (0x0080, 0, Command.FAULT_RESET), (0x0080, 0x80, None),
    (0x010F, 0, Command.ENABLE_OPERATION),   # halt bit does not change the command
    (0x001F, 0, Command.ENABLE_OPERATION),   # PP new set-point bit neither
    (0x0004, 0, Command.DISABLE_VOLTAGE), (0x0003, 0, Command.QUICK_STOP),
    (0x000E, 0, Command.SHUTDOWN), (0x008F, 0x80, None),   # bit 7 held: no command
])
def test_decode_controlword(cw, prev, command):
    assert decode_controlword(cw, prev) is command


def test_controlword_typical_values():
    assert (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION,
            Controlword.QUICK_STOP, Controlword.FAULT_RESET) == (6, 7, 0xF, 2, 0x80)


def test_transition_table_numbers_0_to_16():
    assert sorted(TRANSITIONS) == list(range(17))
    assert TRANSITIONS[13].target is S.FAULT_REACTION_ACTIVE
    assert TRANSITIONS[14].target is S.FAULT
    assert TRANSITIONS[15].source == (S.FAULT,) and TRANSITIONS[15].target is S.SWITCH_ON_DISABLED


CASES = [  # (from, controlword, prev, to, number)
    (S.NOT_READY_TO_SWITCH_ON, 0x00, 0, S.SWITCH_ON_DISABLED, 1),
    (S.SWITCH_ON_DISABLED, 0x06, 0, S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, 0x07, 0, S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, 0x0F, 0, S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, 0x07, 0, S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, 0x06, 0, S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, 0x00, 0, S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, 0x02, 0, S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, 0x06, 0, S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, 0x00, 0, S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, 0x00, 0, S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, 0x02, 0, S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, 0x02, 0, S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, 0x00, 0, S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, 0x80, 0x00, S.SWITCH_ON_DISABLED, 15),
    (S.FAULT, 0x80, 0x80, S.FAULT, None),     # no rising edge
    (S.SWITCH_ON_DISABLED, 0x0F, 0, S.SWITCH_ON_DISABLED, None),
    (S.OPERATION_ENABLED, 0x0F, 0x0F, S.OPERATION_ENABLED, None),
    (S.READY_TO_SWITCH_ON, 0x0F, 0, S.SWITCHED_ON, 3),    # then 4 on the next evaluation
]


@pytest.mark.parametrize("src,cw,prev,dst,number", CASES)
def test_next_state_command_transitions(src, cw, prev, dst, number):
    assert next_state(src, cw, prev) == (dst, number)


def test_fault_transitions_13_14_15_and_fault_blocks_reset():
    assert next_state(S.OPERATION_ENABLED, 0x0F, 0x0F, fault=True) == (S.FAULT_REACTION_ACTIVE, 13)
    assert next_state(S.FAULT_REACTION_ACTIVE, 0x0F, 0x0F) == (S.FAULT_REACTION_ACTIVE, None)
    assert next_state(S.FAULT_REACTION_ACTIVE, 0x0F, 0x0F, fault_reaction_done=True) == (S.FAULT, 14)
    assert next_state(S.FAULT, 0x80, 0, fault=True) == (S.FAULT, None)
    assert next_state(S.FAULT, 0x80, 0) == (S.SWITCH_ON_DISABLED, 15)


def test_quick_stop_option_codes_12_and_16():
    assert next_state(S.QUICK_STOP_ACTIVE, 0x02, 0x02, quick_stop_done=True) == (S.SWITCH_ON_DISABLED, 12)
    assert next_state(S.QUICK_STOP_ACTIVE, 0x0F, 0x02) == (S.QUICK_STOP_ACTIVE, None)
    assert next_state(S.QUICK_STOP_ACTIVE, 0x0F, 0x02, quick_stop_option=6) == (S.OPERATION_ENABLED, 16)
    assert next_state(S.QUICK_STOP_ACTIVE, 0x02, 0x02, quick_stop_done=True,
                      quick_stop_option=6) == (S.QUICK_STOP_ACTIVE, None)


def test_opmode_values_and_supported_modes_bits():
    assert [int(m) for m in (OpMode.PP, OpMode.PV, OpMode.HM, OpMode.CSP, OpMode.CSV, OpMode.CST)] == \
        [1, 3, 6, 8, 9, 10]
    # PP bit 0, PV bit 2, CSP bit 7, CSV bit 8, CST bit 9
    assert supported_modes_value([OpMode.PP, OpMode.PV, OpMode.CSP, OpMode.CSV, OpMode.CST]) == 0x385


REFERENCE_TYPES = {
    0x603F: DataType.UNSIGNED16, 0x6040: DataType.UNSIGNED16, 0x6041: DataType.UNSIGNED16,
    0x605A: DataType.INTEGER16, 0x6060: DataType.INTEGER8, 0x6061: DataType.INTEGER8,
    0x6062: DataType.INTEGER32, 0x6063: DataType.INTEGER32, 0x6064: DataType.INTEGER32,
    0x6065: DataType.UNSIGNED32, 0x6066: DataType.UNSIGNED16, 0x606B: DataType.INTEGER32,
    0x606C: DataType.INTEGER32, 0x6071: DataType.INTEGER16, 0x6072: DataType.UNSIGNED16,
    0x6074: DataType.INTEGER16, 0x6077: DataType.INTEGER16, 0x607A: DataType.INTEGER32,
    0x6081: DataType.UNSIGNED32, 0x6083: DataType.UNSIGNED32, 0x6084: DataType.UNSIGNED32,
    0x60F4: DataType.INTEGER32, 0x60FF: DataType.INTEGER32, 0x6502: DataType.UNSIGNED32,
}


def test_cia402_objects_have_reference_types_and_access():
    od = ObjectDictionary()
    add_cia402_objects(od)
    assert {e.index: e.data_type for e in od} == REFERENCE_TYPES
    assert od.entry((0x6041, 0)).access is Access.RO
    assert od.entry((0x6040, 0)).access is Access.RW
    assert od.entry((0x6040, 0)).pdo_mappable and od.entry((0x6064, 0)).pdo_mappable
    assert od.get((0x6502, 0)) == 0x385


def test_modes_of_operation_refuses_unsupported_mode_06090030():
    od = ObjectDictionary()
    add_cia402_objects(od, modes=[OpMode.CSV])
    od.write_raw(0x6060, 0, b"\x09")
    with pytest.raises(SdoAbortError) as info:
        od.write_raw(0x6060, 0, b"\x08")
    assert info.value.code == 0x06090030
