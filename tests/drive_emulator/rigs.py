"""A test rig shared by the device tests: an emulated drive in sync timing and an SDO master,
each on its own can.Bus of one fresh virtual channel."""

from __future__ import annotations

import itertools
from typing import Iterator

import can

from drive_emulator import DriveEmulator
from protocol.canbus import CanPort
from protocol.od import DataType
from protocol.sdo import SdoClient

_channels = itertools.count()


def sdo_rig(node: int, prefix: str) -> Iterator:
    """Yield ``make(**DriveEmulator kwargs) -> (emulator, sdo, syncs)``; cleans up after.

    ``syncs(n)`` sends n SYNC frames and returns once the drive has simulated them (an SDO
    read queued behind them is answered only then)."""
    made = []

    def make(**kwargs):
        channel = f"{prefix}-{next(_channels)}"
        device_bus = can.Bus(interface="virtual", channel=channel)
        emulator = DriveEmulator(device_bus, node_id=node, timing="sync", **kwargs).start()
        master_bus = can.Bus(interface="virtual", channel=channel)
        port = CanPort(master_bus)
        sdo = SdoClient(port, node, timeout=2.0)
        made.append((emulator, device_bus, port, master_bus))

        def syncs(n: int) -> None:
            for _ in range(n):
                port.send(0x080, b"")
            sdo.read(0x6041, 0, DataType.UNSIGNED16)

        return emulator, sdo, syncs

    yield make
    for emulator, device_bus, port, master_bus in made:
        emulator.stop()
        port.close()
        master_bus.shutdown()
        device_bus.shutdown()
