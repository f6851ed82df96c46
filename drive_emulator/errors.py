"""The root of every exception the drive emulator raises, like ``protocol.errors.ProtocolError``.

``EmulatorError`` is what a caller catches to handle any refusal of the emulator (a bad plant
file, a constructor argument, a test-run program, a register request). Each subclass keeps its
other base (``ValueError``, ``LookupError``), so code that caught those still does.

======================  =====================================  ===========================
class                   raised for                             module
======================  =====================================  ===========================
DeviceError             the CANopen device                     ``device``
DeviceConfigError       a constructor argument, a --params     ``device``, ``param_store``
                        file (also ValueError)
PlantError              a plant description (ValueError)       ``plant``
ParamError              a raw parameter value (ValueError)     ``params``
ProgramError            a test-run program (ValueError)        ``programs``
ScopeError              a generator or trace setting, with     ``scope``
                        its SDO abort code (ValueError)
LogRangeError           a log read outside the ring buffer     ``log``
                        (LookupError)
ZhaoModelError          a zhao model parameter (ValueError)    ``zhao``
ModbusServerError       the Modbus server (and its subclasses  ``modbus_server``
                        ModbusAddressError, RegisterAccessError)
======================  =====================================  ===========================
"""

from __future__ import annotations

__all__ = ["DeviceConfigError", "DeviceError", "EmulatorError"]


class EmulatorError(Exception):
    """Root of the drive emulator's exceptions; the message is one line a user can act on."""


class DeviceError(EmulatorError):
    """Root of the drive emulator's device errors."""


class DeviceConfigError(DeviceError, ValueError):
    """A constructor argument or a --params file that cannot be used (one line, names it)."""
