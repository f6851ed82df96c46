"""CiA 402 drive profile: controlword commands, statusword states, the state machine as a
table of numbered transitions, modes of operation and the standard objects.

Transition numbers follow CiA 402 / IEC 61800-7-201 (0-16, fault transitions 13-15).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from protocol.errors import FrameError
from protocol.od import Access, DataType, ObjectDictionary, OdEntry


class Cia402State(Enum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


S = Cia402State

# statusword 0x6041: state -> (mask, value)
STATUSWORD_STATES: dict[Cia402State, tuple[int, int]] = {
    S.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    S.SWITCH_ON_DISABLED: (0x4F, 0x40),
    S.READY_TO_SWITCH_ON: (0x6F, 0x21),
    S.SWITCHED_ON: (0x6F, 0x23),
    S.OPERATION_ENABLED: (0x6F, 0x27),
    S.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    S.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    S.FAULT: (0x4F, 0x08),
}


class StatuswordBit(IntEnum):
    """Statusword bits besides the state bits (value = bit mask)."""

    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5            # 1 = quick stop NOT active
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    SETPOINT_ACK = 1 << 12         # PP: set-point acknowledge; CSV: target velocity ignored
    FOLLOWING_ERROR = 1 << 13      # PP, CSP


class Command(Enum):
    """Device control commands decoded from the controlword."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"            # also "disable operation" (same bits)
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


class Controlword(IntEnum):
    """Typical controlword values of the commands (0x6040)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080
    DISABLE_OPERATION = 0x0007


class ControlwordBit(IntEnum):
    NEW_SETPOINT = 1 << 4          # PP
    CHANGE_IMMEDIATELY = 1 << 5    # PP
    RELATIVE = 1 << 6              # PP
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


# controlword command -> (mask, value), checked in this order; fault reset is the
# rising edge of bit 7 and is decoded before these
COMMAND_MASKS: tuple[tuple[Command, int, int], ...] = (
    (Command.DISABLE_VOLTAGE, 0x82, 0x00),
    (Command.QUICK_STOP, 0x86, 0x02),
    (Command.SHUTDOWN, 0x87, 0x06),
    (Command.SWITCH_ON, 0x8F, 0x07),
    (Command.ENABLE_OPERATION, 0x8F, 0x0F),
)


@dataclass(frozen=True, slots=True)
class Transition:
    number: int
    source: tuple[Cia402State, ...]
    target: Cia402State
    trigger: str              # the command or event that fires it


_ALL_BUT_FAULT = tuple(s for s in S if s not in (S.FAULT_REACTION_ACTIVE, S.FAULT))

TRANSITIONS: dict[int, Transition] = {
    0: Transition(0, (), S.NOT_READY_TO_SWITCH_ON, "power on / reset (automatic)"),
    1: Transition(1, (S.NOT_READY_TO_SWITCH_ON,), S.SWITCH_ON_DISABLED, "initialised (automatic)"),
    2: Transition(2, (S.SWITCH_ON_DISABLED,), S.READY_TO_SWITCH_ON, "shutdown"),
    3: Transition(3, (S.READY_TO_SWITCH_ON,), S.SWITCHED_ON, "switch on"),
    4: Transition(4, (S.SWITCHED_ON,), S.OPERATION_ENABLED, "enable operation"),
    5: Transition(5, (S.OPERATION_ENABLED,), S.SWITCHED_ON, "disable operation"),
    6: Transition(6, (S.SWITCHED_ON,), S.READY_TO_SWITCH_ON, "shutdown"),
    7: Transition(7, (S.READY_TO_SWITCH_ON,), S.SWITCH_ON_DISABLED, "quick stop or disable voltage"),
    8: Transition(8, (S.OPERATION_ENABLED,), S.READY_TO_SWITCH_ON, "shutdown"),
    9: Transition(9, (S.OPERATION_ENABLED,), S.SWITCH_ON_DISABLED, "disable voltage"),
    10: Transition(10, (S.SWITCHED_ON,), S.SWITCH_ON_DISABLED, "disable voltage or quick stop"),
    11: Transition(11, (S.OPERATION_ENABLED,), S.QUICK_STOP_ACTIVE, "quick stop"),
    12: Transition(12, (S.QUICK_STOP_ACTIVE,), S.SWITCH_ON_DISABLED,
                   "disable voltage, or quick stop completed (option code 0-4)"),
    13: Transition(13, _ALL_BUT_FAULT, S.FAULT_REACTION_ACTIVE, "fault occurred (automatic)"),
    14: Transition(14, (S.FAULT_REACTION_ACTIVE,), S.FAULT, "fault reaction completed (automatic)"),
    15: Transition(15, (S.FAULT,), S.SWITCH_ON_DISABLED, "fault reset (rising edge of bit 7)"),
    16: Transition(16, (S.QUICK_STOP_ACTIVE,), S.OPERATION_ENABLED,
                   "enable operation (quick stop option code 5-8)"),
}

# (state, command) -> transition number; READY + enable operation takes transition 3
# (switch on), the next evaluation then takes 4, as CiA 402 allows
_BY_COMMAND: dict[tuple[Cia402State, Command], int] = {
    (S.SWITCH_ON_DISABLED, Command.SHUTDOWN): 2,
    (S.READY_TO_SWITCH_ON, Command.SWITCH_ON): 3,
    (S.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): 3,
    (S.SWITCHED_ON, Command.ENABLE_OPERATION): 4,
    (S.OPERATION_ENABLED, Command.SWITCH_ON): 5,
    (S.SWITCHED_ON, Command.SHUTDOWN): 6,
    (S.READY_TO_SWITCH_ON, Command.QUICK_STOP): 7,
    (S.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): 7,
    (S.OPERATION_ENABLED, Command.SHUTDOWN): 8,
    (S.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): 9,
    (S.SWITCHED_ON, Command.DISABLE_VOLTAGE): 10,
    (S.SWITCHED_ON, Command.QUICK_STOP): 10,
    (S.OPERATION_ENABLED, Command.QUICK_STOP): 11,
    (S.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): 12,
    (S.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): 16,
    (S.FAULT, Command.FAULT_RESET): 15,
}


def decode_controlword(controlword: int, prev_controlword: int = 0) -> Command | None:
    """The command in ``controlword``; fault reset needs the rising edge of bit 7."""
    if controlword & 0x80:
        return Command.FAULT_RESET if not prev_controlword & 0x80 else None
    for command, mask, value in COMMAND_MASKS:
        if controlword & mask == value:
            return command
    return None


def decode_statusword(statusword: int) -> Cia402State:
    """The state shown by a statusword; a pattern of no state -> FrameError."""
    if not 0 <= statusword <= 0xFFFF:
        raise FrameError(f"statusword must be 16-bit, got {statusword}")
    for state, (mask, value) in STATUSWORD_STATES.items():
        if statusword & mask == value:
            return state
    raise FrameError(f"statusword 0x{statusword:04X} shows no CiA 402 state")


def statusword_bits(state: Cia402State) -> int:
    """The state bits (0-3, 5, 6) of the statusword for ``state``."""
    return STATUSWORD_STATES[state][1]


def next_state(state: Cia402State, controlword: int, prev_controlword: int = 0, *,
               fault: bool = False, fault_reaction_done: bool = False,
               quick_stop_done: bool = False, quick_stop_option: int = 2,
               ) -> tuple[Cia402State, int | None]:
    """One evaluation of the state machine: (new state, transition number or None).

    ``fault``: a fault is present (13 from any non-fault state; blocks 15);
    ``fault_reaction_done``: the fault reaction finished (14); ``quick_stop_done``: the quick
    stop ramp finished (12 when ``quick_stop_option`` is 0-4); option 5-8 keeps QUICK STOP
    ACTIVE and allows 16.
    """
    if fault and state in _ALL_BUT_FAULT:
        return S.FAULT_REACTION_ACTIVE, 13
    if state is S.FAULT_REACTION_ACTIVE:
        return (S.FAULT, 14) if fault_reaction_done else (state, None)
    if state is S.NOT_READY_TO_SWITCH_ON:
        return S.SWITCH_ON_DISABLED, 1
    command = decode_controlword(controlword, prev_controlword)
    if state is S.QUICK_STOP_ACTIVE and command is not Command.DISABLE_VOLTAGE:
        holds = 5 <= quick_stop_option <= 8
        if quick_stop_done and not holds:
            return S.SWITCH_ON_DISABLED, 12
        if command is Command.ENABLE_OPERATION and not holds:
            return state, None
    if state is S.FAULT and fault:
        return state, None
    number = _BY_COMMAND.get((state, command)) if command is not None else None
    if number is None:
        return state, None
    return TRANSITIONS[number].target, number


class OpMode(IntEnum):
    """Modes of operation (0x6060 / 0x6061)."""

    NO_MODE = 0
    PP = 1       # profile position
    PV = 3       # profile velocity
    HM = 6       # homing
    CSP = 8      # cyclic synchronous position
    CSV = 9      # cyclic synchronous velocity
    CST = 10     # cyclic synchronous torque


# 0x6502 supported drive modes: mode -> bit
SUPPORTED_MODE_BITS: dict[OpMode, int] = {
    OpMode.PP: 0, OpMode.PV: 2, OpMode.HM: 5, OpMode.CSP: 7, OpMode.CSV: 8, OpMode.CST: 9,
}


def supported_modes_value(modes) -> int:
    """The 0x6502 value for ``modes``."""
    value = 0
    for m in modes:
        value |= 1 << SUPPORTED_MODE_BITS[OpMode(m)]
    return value


DEFAULT_MODES = (OpMode.PP, OpMode.PV, OpMode.CSP, OpMode.CSV, OpMode.CST)

I16, I32, U16, U32, I8 = (DataType.INTEGER16, DataType.INTEGER32, DataType.UNSIGNED16,
                          DataType.UNSIGNED32, DataType.INTEGER8)
RO, RW = Access.RO, Access.RW


def add_cia402_objects(od: ObjectDictionary, *, modes=DEFAULT_MODES, position_unit: str = "inc",
                       velocity_unit: str = "inc/s", acceleration_unit: str = "inc/s2") -> None:
    """Add the CiA 402 objects of the reference file with types, access, mappability, limits.

    Torques are per mille of rated torque. ``modes`` sets 0x6502 and the values 0x6060
    accepts (0 = no mode is always accepted).
    """
    modes = tuple(OpMode(m) for m in modes)
    allowed = (0,) + tuple(int(m) for m in modes)
    pm = "per mille of rated torque"
    for e in (
        OdEntry(0x603F, 0, "Error code", U16, RO, 0, pdo_mappable=True),
        OdEntry(0x6040, 0, "Controlword", U16, RW, 0, pdo_mappable=True),
        OdEntry(0x6041, 0, "Statusword", U16, RO, 0, pdo_mappable=True),
        OdEntry(0x605A, 0, "Quick stop option code", I16, RW, 2, min=0, max=8),
        OdEntry(0x6060, 0, "Modes of operation", I8, RW, 0, pdo_mappable=True, allowed=allowed),
        OdEntry(0x6061, 0, "Modes of operation display", I8, RO, 0, pdo_mappable=True),
        OdEntry(0x6062, 0, "Position demand value", I32, RO, 0, unit=position_unit, pdo_mappable=True),
        OdEntry(0x6063, 0, "Position actual internal value", I32, RO, 0, unit="inc", pdo_mappable=True),
        OdEntry(0x6064, 0, "Position actual value", I32, RO, 0, unit=position_unit, pdo_mappable=True),
        OdEntry(0x6065, 0, "Following error window", U32, RW, 0xFFFFFFFF, unit=position_unit),
        OdEntry(0x6066, 0, "Following error time out", U16, RW, 0, unit="ms"),
        OdEntry(0x606B, 0, "Velocity demand value", I32, RO, 0, unit=velocity_unit, pdo_mappable=True),
        OdEntry(0x606C, 0, "Velocity actual value", I32, RO, 0, unit=velocity_unit, pdo_mappable=True),
        OdEntry(0x6071, 0, "Target torque", I16, RW, 0, unit=pm, pdo_mappable=True),
        OdEntry(0x6072, 0, "Max torque", U16, RW, 1000, unit=pm, pdo_mappable=True),
        OdEntry(0x6074, 0, "Torque demand", I16, RO, 0, unit=pm, pdo_mappable=True),
        OdEntry(0x6077, 0, "Torque actual value", I16, RO, 0, unit=pm, pdo_mappable=True),
        OdEntry(0x607A, 0, "Target position", I32, RW, 0, unit=position_unit, pdo_mappable=True),
        OdEntry(0x6081, 0, "Profile velocity", U32, RW, 0, unit=velocity_unit, pdo_mappable=True),
        OdEntry(0x6083, 0, "Profile acceleration", U32, RW, 0, unit=acceleration_unit, pdo_mappable=True),
        OdEntry(0x6084, 0, "Profile deceleration", U32, RW, 0, unit=acceleration_unit, pdo_mappable=True),
        OdEntry(0x60F4, 0, "Following error actual value", I32, RO, 0, unit=position_unit,
                pdo_mappable=True),
        OdEntry(0x60FF, 0, "Target velocity", I32, RW, 0, unit=velocity_unit, pdo_mappable=True),
        OdEntry(0x6502, 0, "Supported drive modes", U32, RO, supported_modes_value(modes)),
    ):
        od.add(e)
