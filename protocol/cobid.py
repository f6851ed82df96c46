"""COB-ID helpers for every CiA 301 service (predefined connection set, 11-bit identifiers)."""

from __future__ import annotations

from protocol.errors import NodeIdError

NMT_COBID = 0x000
SYNC_COBID = 0x080
EMCY_BASE = 0x080
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # server (device) -> client (master)
SDO_RX_BASE = 0x600  # client (master) -> server (device)
HEARTBEAT_BASE = 0x700


def check_node_id(node: int) -> int:
    """Return ``node`` as an int when it is a valid node id (1..127), else raise NodeIdError."""
    if isinstance(node, bool) or not isinstance(node, int):
        raise NodeIdError(f"node id must be an integer 1..127, got {node!r}")
    if not 1 <= node <= 127:
        raise NodeIdError(f"node id must be 1..127, got {node}")
    return int(node)


def _pdo_number(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 4:
        raise NodeIdError(f"PDO number of the predefined connection set must be 1..4, got {n!r}")
    return n


def nmt_cobid() -> int:
    return NMT_COBID


def sync_cobid() -> int:
    return SYNC_COBID


def emcy_cobid(node: int) -> int:
    return EMCY_BASE + check_node_id(node)


def tpdo_cobid(n: int, node: int) -> int:
    """Default COB-ID of TPDO ``n`` (1..4) of ``node``."""
    return TPDO_BASES[_pdo_number(n) - 1] + check_node_id(node)


def rpdo_cobid(n: int, node: int) -> int:
    """Default COB-ID of RPDO ``n`` (1..4) of ``node``."""
    return RPDO_BASES[_pdo_number(n) - 1] + check_node_id(node)


def sdo_rx_cobid(node: int) -> int:
    """SDO request COB-ID (master -> device), 0x600 + id."""
    return SDO_RX_BASE + check_node_id(node)


def sdo_tx_cobid(node: int) -> int:
    """SDO response COB-ID (device -> master), 0x580 + id."""
    return SDO_TX_BASE + check_node_id(node)


def heartbeat_cobid(node: int) -> int:
    """Heartbeat and boot-up COB-ID, 0x700 + id."""
    return HEARTBEAT_BASE + check_node_id(node)
