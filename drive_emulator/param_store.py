"""The drive's parameter store: the active set, staging, save and load, and the --params file.

The raw values (bus integers of ``protocol.vendor.PARAMETERS`` and 0x6072) live here; the
object dictionary shows them and the axis takes a changed set at the next servo-cycle boundary
(``take_pending``). Decisions (also in docs/emulator_device.md):

- A write without staging becomes the active set at once and reaches the axis at the next
  step boundary (in sync timing: when the next SYNC is simulated).
- With staging (0x3FFF:01 = 1) writes are held; reads return the held values (the dictionary
  stores them); commit (0x3FFF:02) applies them all at one step boundary; discard (0x3FFF:03),
  or switching staging off, drops them and the dictionary shows the active values again.
- 0x3FFF:04 is the number of sets the axis has applied plus one while a set waits for the next
  step boundary.
- 0x1010:01 "save" writes the active set to the --params file (atomically); 0x1011:01 "load"
  applies the factory set at once and writes it to the --params file too, so that the next
  reset node or power-on starts with the defaults (CiA 301: restored defaults are valid from
  the next reset on; a file left as it was would bring the stored set back).

Refusals are SDO aborts: an impossible value 0x06090030, a save or load without its signature
or a save without a file 0x08000020.
"""

from __future__ import annotations

import json
from pathlib import Path

from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.fileio import atomic_write_text
from protocol.od import ObjectDictionary
from protocol.vendor import STAGING_INDEX, StagingSub

from drive_emulator.dictionary import LOAD_INDEX, LOAD_SIGNATURE, SAVE_INDEX, SAVE_SIGNATURE
from drive_emulator.errors import DeviceConfigError
from drive_emulator.params import (MAX_TORQUE_SPEC, PARAMETERS, DriveParams, ParamError,
                                   factory_raw, params_from_raw)

__all__ = ["PARAMS_FILE_FORMAT", "PARAM_INDICES", "ParameterStore", "read_params_file",
           "write_params_file"]

PARAMS_FILE_FORMAT = "servotune-drive-params"
PARAM_INDICES = tuple(spec.index for spec in PARAMETERS) + (MAX_TORQUE_SPEC.index,)


def read_params_file(path: str | Path) -> dict[int, int]:
    """Raw parameter values from a --params JSON file; missing file -> {}.

    Format: ``{"format": "servotune-drive-params", "version": 1,
    "parameters": {"0x3003": 10, ...}}`` (raw bus values). Any problem raises
    DeviceConfigError with one line naming the file and the key.
    """
    p = Path(path)
    if not p.exists():
        return {}
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DeviceConfigError(f"{p}: not a readable JSON params file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != PARAMS_FILE_FORMAT:
        raise DeviceConfigError(f"{p}: not a servotune params file (\"format\" must be "
                                f"\"{PARAMS_FILE_FORMAT}\")")
    table = doc.get("parameters")
    if not isinstance(table, dict):
        raise DeviceConfigError(f"{p}: \"parameters\" must be an object of index: raw value")
    raw: dict[int, int] = {}
    for key, value in table.items():
        try:
            index = int(key, 16)
        except (TypeError, ValueError):
            raise DeviceConfigError(f"{p}: parameters.{key}: not a hex index like \"0x3100\"") \
                from None
        if index not in PARAM_INDICES:
            raise DeviceConfigError(f"{p}: parameters.{key}: not a drive parameter")
        if isinstance(value, bool) or not isinstance(value, int):
            raise DeviceConfigError(f"{p}: parameters.{key}: must be an integer raw value "
                                    f"(got {value!r})")
        raw[index] = value
    try:
        params_from_raw(raw)
    except ParamError as exc:
        raise DeviceConfigError(f"{p}: parameters: {exc}") from None
    return raw


def write_params_file(path: str | Path, raw: dict[int, int]) -> None:
    """Store raw parameter values atomically (temp file + os.replace)."""
    doc = {"format": PARAMS_FILE_FORMAT, "version": 1,
           "parameters": {f"0x{i:04X}": int(raw[i]) for i in sorted(raw)}}
    atomic_write_text(Path(path), json.dumps(doc, indent=2) + "\n")


class ParameterStore:
    """Active, staged and pending raw parameter sets of one drive, shown in ``dictionary``.

    The constructor reads the power-on set (``startup_raw()``: factory values, then the
    --params file; DeviceConfigError if the file is unusable); ``show_active`` puts it into
    the dictionary. The
    ``on_*`` methods are the write hooks of the objects they name; ``counter()`` is 0x3FFF:04
    given the count the axis has applied.
    """

    def __init__(self, dictionary: ObjectDictionary, params_file: Path | None) -> None:
        self.dictionary = dictionary
        self.params_file = params_file
        raw = self.startup_raw()
        self.active_raw = dict(raw)
        self._staged: dict[int, int] = {}
        self._staging = False
        self._pending_raw: dict[int, int] | None = None

    def show_active(self) -> None:
        """Write the active set into the dictionary (at power-on, after the node has taken
        the dictionary's factory values)."""
        for index, value in self.active_raw.items():
            self.dictionary.set(index, value)

    def startup_raw(self) -> dict[int, int]:
        """Factory values overlaid with the --params file (DeviceConfigError if unusable)."""
        raw = factory_raw()
        if self.params_file is not None:
            raw.update(read_params_file(self.params_file))
        return raw

    @property
    def startup_params(self) -> DriveParams:
        return params_from_raw(self.active_raw)

    # ---- the axis side ----------------------------------------------------------------------
    @property
    def pending(self) -> bool:
        return self._pending_raw is not None

    def take_pending(self) -> DriveParams | None:
        """The set waiting for the next step boundary (once), or None."""
        if self._pending_raw is None:
            return None
        params = params_from_raw(self._pending_raw)
        self._pending_raw = None
        return params

    def counter(self, applied: int) -> int:
        """0x3FFF:04: sets applied by the axis, plus one while a set is waiting."""
        return (applied + (1 if self._pending_raw is not None else 0)) & 0xFFFF

    # ---- resets -----------------------------------------------------------------------------
    def reset(self, raw: dict[int, int]) -> None:
        """NMT reset node: staging off, ``raw`` active (the dictionary shows it)."""
        self._staged.clear()
        self._staging = False
        self.set_active(raw)

    def set_active(self, raw: dict[int, int]) -> None:
        """Make ``raw`` the active set: the OD shows it, the axis takes it at the next step."""
        params_from_raw(raw)                       # refuses an impossible set before storing
        self.active_raw = dict(raw)
        for index, value in raw.items():
            self.dictionary.set(index, value)
        self._pending_raw = dict(raw)

    # ---- write hooks ------------------------------------------------------------------------
    def on_param_write(self, index: int, value: int) -> None:
        if self._staging:
            self._staged[index] = value
            return
        new = dict(self.active_raw)
        new[index] = value
        try:
            params_from_raw(new)
        except ParamError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, index, 0, str(exc)) from None
        self.active_raw = new
        self._pending_raw = dict(new)

    def on_stage_mode(self, value: int) -> None:
        if not value:
            self.on_discard()
        self._staging = bool(value)

    def on_commit(self, value: int) -> None:
        if not self._staged:
            return
        new = dict(self.active_raw)
        new.update(self._staged)
        try:
            params_from_raw(new)
        except ParamError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, STAGING_INDEX, StagingSub.COMMIT,
                                str(exc)) from None
        self._staged.clear()
        self.active_raw = new
        self._pending_raw = dict(new)

    def on_discard(self, value: int = 1) -> None:
        for index in self._staged:
            self.dictionary.set(index, self.active_raw[index])
        self._staged.clear()

    def on_save(self, value: int) -> None:
        if value != SAVE_SIGNATURE:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                'write 0x65766173 ("save") to store the parameters')
        if self.params_file is None:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                "the emulator was started without a --params file")
        try:
            write_params_file(self.params_file, self.active_raw)
        except OSError as exc:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                f"cannot write {self.params_file}: {exc.strerror}") from None

    def on_load(self, value: int) -> None:
        if value != LOAD_SIGNATURE:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, LOAD_INDEX, 1,
                                'write 0x64616F6C ("load") to restore the defaults')
        self._staged.clear()
        factory = factory_raw()
        if self.params_file is not None:    # CiA 301: the defaults from the next reset on
            try:
                write_params_file(self.params_file, factory)
            except OSError as exc:
                raise SdoAbortError(SdoAbortCode.CANNOT_STORE, LOAD_INDEX, 1,
                                    f"cannot write {self.params_file}: {exc.strerror}") from None
        self.set_active(factory)
