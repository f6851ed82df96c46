"""Every exception of drive_emulator derives from EmulatorError and keeps its other bases."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import drive_emulator
from drive_emulator.errors import EmulatorError

# the other bases each class had before the root existed: code that caught them still does
KEPT_BASES = {
    "DeviceConfigError": ValueError, "PlantError": ValueError, "ParamError": ValueError,
    "ProgramError": ValueError, "ScopeError": ValueError, "ZhaoModelError": ValueError,
    "ModbusAddressError": ValueError, "LogRangeError": LookupError,
}


def _exception_classes() -> dict[str, type]:
    found = {}
    for info in pkgutil.iter_modules(drive_emulator.__path__):
        module = importlib.import_module(f"drive_emulator.{info.name}")
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, BaseException) \
                    and obj.__module__ == module.__name__:
                found[name] = obj
    return found


def test_every_emulator_exception_derives_from_emulator_error():
    classes = _exception_classes()
    assert len(classes) >= 12            # the root and the eleven classes below it
    for name, cls in classes.items():
        assert issubclass(cls, EmulatorError), name


def test_emulator_exceptions_keep_their_value_and_lookup_error_bases():
    classes = _exception_classes()
    for name, base in KEPT_BASES.items():
        assert issubclass(classes[name], base), name


def test_emulator_error_is_importable_from_the_package():
    assert drive_emulator.EmulatorError is EmulatorError
