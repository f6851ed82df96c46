"""The emulated 400 W servo drive: physics (``axis``, ``plant``) behind a CANopen CiA 402 device.

``DriveEmulator(bus, node_id=1, plant=Plant.default(), timing="sync", seed=1)`` is the device;
``build_dictionary(node_id)`` its object dictionary (for EDS export). A plant of
``[model] kind = "zhao"`` puts the seed-000 velocity-mode drive (``zhao_axis.ZhaoAxis``) behind
the same dictionary; ``scope`` is the signal generator and trace (0x2F20, 0x2F30).
"""

from drive_emulator.device import DriveEmulator
from drive_emulator.dictionary import build_dictionary
from drive_emulator.errors import DeviceConfigError, DeviceError, EmulatorError
from drive_emulator.plant import Plant

__all__ = ["DeviceConfigError", "DeviceError", "DriveEmulator", "EmulatorError", "Plant", "build_dictionary"]
