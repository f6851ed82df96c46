"""The object-dictionary hooks of the drive application: which object reads or writes what.

Two tables: ``live_reads`` (objects whose value is computed when read: the axis' signals in
bus units, counters, the log and trace uploads) and ``application_writes`` (objects whose write
acts: parameters and staging, the log cursor, the CiA 402 objects, the generator and trace).
The handlers live in the rooms they belong to (``param_store``, ``log``, ``cia402_drive``);
``install`` registers both tables, every write hook under the node's lock, so a write from
another thread than the device loop (a test, a second SDO server, the Modbus server) never
interleaves with a cycle. The node adds its communication objects (0x1006, 0x1016, 0x1017).
"""

from __future__ import annotations

import threading
from typing import Callable

from protocol.od import ObjectDictionary
from protocol.vendor import (CAPTURE_INDEX, GENERATOR_INDEX, LOG_INDEX, STAGING_INDEX,
                             TRACE_INDEX, CaptureSub, GeneratorSub, LogSub, StagingSub, TraceSub)

from drive_emulator.axis import AxisBase
from drive_emulator.cia402_drive import Cia402Drive
from drive_emulator.dictionary import LOAD_INDEX, SAVE_INDEX
from drive_emulator.log import LogCursor
from drive_emulator.param_store import PARAM_INDICES, ParameterStore

__all__ = ["Reads", "Writes", "application_writes", "install", "live_reads"]

Reads = dict[object, Callable[[], object]]       # key (index or (index, sub)) -> provider
Writes = dict[object, Callable[[int], None]]      # key -> hook

_I32 = (-(2**31), 2**31 - 1)
_I16 = (-(2**15), 2**15 - 1)


def _clamp(value: float, lo: int, hi: int) -> int:
    """A bus integer of an engineering value, saturated to the object's type (NaN -> 0)."""
    if value != value:
        return 0
    return max(lo, min(hi, int(round(value))))


def live_reads(axis: AxisBase, counts_per_mm: float, drive: Cia402Drive,
               params: ParameterStore, log_cursor: LogCursor,
               dictionary: ObjectDictionary) -> Reads:
    """Read providers: the axis in bus units (um, um/s, per mille, counts) and the counters."""
    c = _clamp
    return {
        0x6041: drive.statusword,
        0x6062: lambda: c(axis.cmd_pos_mm * 1000.0, *_I32),
        0x6063: lambda: c(axis.act_pos_mm * counts_per_mm, *_I32),
        0x6064: lambda: c(axis.act_pos_mm * 1000.0, *_I32),
        0x606B: lambda: c(axis.cmd_vel_mm_s * 1000.0, *_I32),
        0x606C: lambda: c(axis.act_vel_mm_s * 1000.0, *_I32),
        0x6074: lambda: c(axis.trq_demand_pct * 10.0, *_I16),
        0x6077: lambda: c(axis.act_trq_pct * 10.0, *_I16),
        0x60F4: lambda: c(axis.following_error_mm * 1000.0, *_I32),
        (STAGING_INDEX, StagingSub.ACTIVE_SET): lambda: params.counter(axis.param_set),
        (LOG_INDEX, LogSub.READ_SEQ): lambda: log_cursor.read_seq,
        (LOG_INDEX, LogSub.RECORDS):
            lambda: log_cursor.read(dictionary.get((LOG_INDEX, LogSub.MAX_PER_READ))),
        (LOG_INDEX, LogSub.NEWEST_SEQ): lambda: axis.log.newest_seq & 0xFFFFFFFF,
        (LOG_INDEX, LogSub.OLDEST_SEQ): lambda: axis.log.oldest_seq & 0xFFFFFFFF,
        (GENERATOR_INDEX, GeneratorSub.CONTROL): lambda: 1 if drive.scope.running else 0,
        (GENERATOR_INDEX, GeneratorSub.STATUS): lambda: int(drive.scope.status),
        (TRACE_INDEX, TraceSub.RECORDED): lambda: drive.scope.trace.recorded,
        (TRACE_INDEX, TraceSub.READ_OFFSET): lambda: drive.scope.read_offset,
        (TRACE_INDEX, TraceSub.DATA): drive.trace_data,
        (CAPTURE_INDEX, CaptureSub.CONTROL): lambda: 1 if drive.capture.recording else 0,
        (CAPTURE_INDEX, CaptureSub.STATUS): lambda: int(drive.capture.status),
        (CAPTURE_INDEX, CaptureSub.RECORDED): lambda: drive.capture.recorded,
        (CAPTURE_INDEX, CaptureSub.READ_OFFSET): lambda: drive.capture.read_offset,
        (CAPTURE_INDEX, CaptureSub.DATA): drive.capture_data,
        (CAPTURE_INDEX, CaptureSub.SERVO_RATE_HZ): lambda: int(round(axis.servo_rate_hz)),
    }


def application_writes(axis: AxisBase, drive: Cia402Drive, params: ParameterStore,
                       log_cursor: LogCursor) -> Writes:
    """Write hooks of the drive application (a hook may refuse with an SdoAbortError)."""
    writes: Writes = {index: (lambda v, i=index: params.on_param_write(i, v))
                      for index in PARAM_INDICES}
    writes.update({
        (STAGING_INDEX, StagingSub.STAGE_MODE): params.on_stage_mode,
        (STAGING_INDEX, StagingSub.COMMIT): params.on_commit,
        (STAGING_INDEX, StagingSub.DISCARD): params.on_discard,
        (SAVE_INDEX, 1): params.on_save,
        (LOAD_INDEX, 1): params.on_load,
        (LOG_INDEX, LogSub.READ_SEQ): log_cursor.seek,
        (LOG_INDEX, LogSub.PERIOD_MS): axis.set_log_period,
        (GENERATOR_INDEX, GeneratorSub.FREQUENCY_MHZ): drive.on_generator_frequency,
        (GENERATOR_INDEX, GeneratorSub.CONTROL): drive.on_generator_control,
        (TRACE_INDEX, TraceSub.RATE_HZ): drive.on_trace_rate,
        (TRACE_INDEX, TraceSub.READ_OFFSET): drive.on_trace_offset,
        (CAPTURE_INDEX, CaptureSub.CONTROL): drive.on_capture_control,
        (CAPTURE_INDEX, CaptureSub.RATE_HZ): drive.on_capture_rate,
        (CAPTURE_INDEX, CaptureSub.READ_OFFSET): drive.on_capture_offset,
        0x6040: drive.on_controlword,
        0x6060: drive.on_mode,
        0x607A: drive.on_target_position,
        0x60FF: drive.on_target_velocity,
        0x6071: drive.on_target_torque,
        0x6083: drive.on_profile_accel,
        0x6065: lambda v: drive.on_following(window_um=v),
        0x6066: lambda v: drive.on_following(timeout_ms=v),
    })
    return writes


def install(dictionary: ObjectDictionary, lock: threading.RLock, reads: Reads,
            writes: Writes) -> None:
    """Register the read providers as they are and every write hook under ``lock``."""
    for key, fn in reads.items():
        dictionary.on_read(key, fn)
    for key, fn in writes.items():
        dictionary.on_write(key, _locked(lock, fn))


def _locked(lock: threading.RLock, fn: Callable[[int], None]) -> Callable[[int], None]:
    def locked(value) -> None:
        with lock:
            fn(value)
    return locked
