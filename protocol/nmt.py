"""NMT module control, boot-up and heartbeat frames, and the NMT slave state machine (CiA 301 7.3.2)."""

from __future__ import annotations

from enum import IntEnum

from protocol import formats as f
from protocol.cobid import check_node_id
from protocol.errors import FrameError


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of COB-ID 0x000)."""

    START = 0x01                  # enter OPERATIONAL
    STOP = 0x02                   # enter STOPPED
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as they appear in the heartbeat byte."""

    BOOTUP = 0x00                 # sent once, when initialisation is complete
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# which services a state allows (CiA 301 table 81)
SDO_ALLOWED = {NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL}
PDO_ALLOWED = {NmtState.OPERATIONAL}


def build_nmt(command: NmtCommand, node: int = 0) -> bytes:
    """The 2-byte NMT frame; ``node`` 0 addresses all nodes."""
    if node != 0:
        check_node_id(node)
    return f.build(f.NMT_COMMAND, dict(command=NmtCommand(command), node=node))


def parse_nmt(data: bytes) -> tuple[NmtCommand, int]:
    """(command, node) from an NMT frame; bad length, command or node id -> FrameError."""
    msg = f.parse(f.NMT_COMMAND, data)
    try:
        command = NmtCommand(msg.command)
    except ValueError:
        raise FrameError(f"unknown NMT command 0x{msg.command:02X}") from None
    if msg.node > 127:
        raise FrameError(f"NMT node id {msg.node} outside 0..127")
    return command, msg.node


def build_heartbeat(state: NmtState) -> bytes:
    """The 1-byte heartbeat (toggle bit 0)."""
    return f.build(f.HEARTBEAT, dict(toggle=0, state=NmtState(state)))


def build_bootup() -> bytes:
    return build_heartbeat(NmtState.BOOTUP)


def parse_heartbeat(data: bytes) -> NmtState:
    """The NMT state in a heartbeat or boot-up frame; anything else -> FrameError.

    Bit 7 (the node-guarding toggle) is ignored, as a heartbeat consumer must.
    """
    msg = f.parse(f.HEARTBEAT, data)
    try:
        return NmtState(msg.state)
    except ValueError:
        raise FrameError(f"unknown NMT state 0x{msg.state:02X} in heartbeat") from None


class NmtSlave:
    """The NMT state machine of one device.

    ``boot()`` ends initialisation: the caller sends the returned boot-up frame and the
    node is PRE-OPERATIONAL. ``handle(data)`` applies one NMT frame and returns the new
    state, or None when the frame is for another node or malformed (a device ignores it).
    After a reset command ``reset`` holds that command and ``bootup_pending`` is True: the
    application resets itself (RESET_NODE: all parameters; RESET_COMMUNICATION: 0x1000-0x1FFF)
    and calls ``boot()`` again.
    """

    def __init__(self, node_id: int) -> None:
        self.node_id = check_node_id(node_id)
        self.state: NmtState = NmtState.BOOTUP
        self.bootup_pending = True
        self.reset: NmtCommand | None = None

    def boot(self) -> bytes:
        self.state = NmtState.PRE_OPERATIONAL
        self.bootup_pending = False
        self.reset = None
        return build_bootup()

    @property
    def sdo_allowed(self) -> bool:
        return self.state in SDO_ALLOWED

    @property
    def pdo_allowed(self) -> bool:
        return self.state in PDO_ALLOWED

    def handle(self, data: bytes) -> NmtState | None:
        try:
            command, node = parse_nmt(data)
        except FrameError:
            return None
        if node not in (0, self.node_id):
            return None
        if command is NmtCommand.START:
            self.state = NmtState.OPERATIONAL
        elif command is NmtCommand.STOP:
            self.state = NmtState.STOPPED
        elif command is NmtCommand.ENTER_PRE_OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        else:  # reset node / reset communication: back through initialisation
            self.state = NmtState.BOOTUP
            self.bootup_pending = True
            self.reset = command
        return self.state
