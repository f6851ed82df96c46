"""The manufacturer profile of the servotune drive family: its vendor objects, declared once.

What a master must know of this family beyond CiA 301 and CiA 402, as a drive's manual would
state it: the identity, the object numbers and sub-indices of the manufacturer area, the
drive parameters (Panasonic MINAS numbering), the 100 ms log record and the trace sample. The
emulated drive (``drive_emulator``) serves these objects and the tools (``tools``) read them;
both import them from here, so a client never learns a drive's formats from the emulator.
The Modbus register map over the same objects is ``protocol.vendor_modbus``.

=======  ===============================  ===========================================
index    object                           sub-indices
=======  ===============================  ===========================================
0x2E00   test-run program                 ``TestRunSub`` (program, stroke, speeds, ...)
0x2F10   log (ring buffer of records)     ``LogSub`` (read seq, records DOMAIN, ...)
0x2F20   signal generator (sine)          ``GeneratorSub``; status ``GeneratorStatus``
0x2F30   trace (commanded/actual vel.)    ``TraceSub`` (rate, count, ..., data DOMAIN)
0x2F31   capture (fast look, any mode)    ``CaptureSub``; samples ``CAPTURE_SAMPLE``
0x3003   drive parameters, UNSIGNED16     ``PARAMETERS`` (sub-index 0, raw units; the
..0x3222                                  notch filters 0x3201..0x3206 among them)
0x3FFF   parameter staging                ``StagingSub`` (stage mode, commit, ...)
0x6092   CiA 402 feed constant            sub1 feed [um], sub2 shaft revolutions
=======  ===============================  ===========================================

Modes of operation: CiA 402's (``protocol.cia402.OpMode``) plus the manufacturer mode
``TEST_RUN_MODE`` = -1 (bit 16 of 0x6502), which runs the program configured in 0x2E00.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import construct as cs
import numpy as np

from protocol.cia402 import supported_modes_value

__all__ = [
    "CAPTURE_CAPACITY", "CAPTURE_DTYPE", "CAPTURE_INDEX", "CAPTURE_SAMPLE", "CAPTURE_SAMPLE_SIZE",
    "CaptureStatus", "CaptureSub", "decode_capture_samples",
    "DEVICE_TYPE", "FEED_INDEX", "GENERATOR_AMPLITUDE_MAX_UM_S", "GENERATOR_INDEX",
    "GeneratorStatus", "GeneratorSub", "LOG_DTYPE", "LOG_EMPTY_SEQ", "LOG_INDEX",
    "LOG_MAX_PER_READ", "LOG_RECORD", "LOG_RECORD_SIZE", "LOG_RECORD_STRUCT", "LogSub",
    "MAX_TORQUE_SPEC", "NOTCH_INDICES", "NOTCH_OFF_HZ", "PARAMETERS", "POSITION_COUNTS_PER_REV",
    "PRODUCT_CODE", "ParamSpec",
    "REVISION", "STAGING_INDEX", "StagingSub", "TEST_RUN_INDEX", "TEST_RUN_MODE",
    "TEST_RUN_MODE_BIT", "TRACE_CAPACITY", "TRACE_DTYPE", "TRACE_INDEX", "TRACE_SAMPLE",
    "TRACE_SAMPLE_SIZE", "TestRunProgram", "TestRunSub", "TraceSub", "VENDOR_ID",
    "decode_records", "decode_trace_samples", "encode_records", "supported_drive_modes",
]

# --- identity (0x1000, 0x1018) ----------------------------------------------------------
VENDOR_ID = 0x00000A5E          # no CiA-assigned vendor id: a private value, documented
PRODUCT_CODE = 0x00000400       # "400 W"
REVISION = 0x00010000           # 1.0
DEVICE_TYPE = 0x00020192        # CiA 402 (0x0192), additional information 0x0002 = servo drive

# --- test run 0x2E00 and the manufacturer mode of operation -----------------------------
TEST_RUN_INDEX = 0x2E00
TEST_RUN_MODE = -1              # 0x6060 value: run the program of 0x2E00
TEST_RUN_MODE_BIT = 16          # its bit in 0x6502 (manufacturer range 16..31)


class TestRunSub(IntEnum):
    """Sub-indices of 0x2E00 (engineering units on the bus)."""

    __test__ = False  # not a pytest test class

    PROGRAM = 1         # UNSIGNED8, TestRunProgram
    STROKE_MM = 2       # UNSIGNED32
    SPEED1_MM_S = 3     # UNSIGNED32
    SPEED2_MM_S = 4     # UNSIGNED32
    ACCEL_MM_S2 = 5     # UNSIGNED32
    DWELL_MS = 6        # UNSIGNED16, standstill at each end
    STEP_MM = 7         # UNSIGNED32, program 3


class TestRunProgram(IntEnum):
    """0x2E00:1."""

    __test__ = False  # not a pytest test class

    CONSTANT_SPEED = 1
    VARIABLE_SPEED = 2
    POINT_TO_POINT = 3


# --- log 0x2F10 -------------------------------------------------------------------------
LOG_INDEX = 0x2F10
LOG_MAX_PER_READ = 200          # records per DOMAIN upload, upper limit of 0x2F10:05
LOG_EMPTY_SEQ = 0xFFFFFFFF      # newest and oldest seq (sub3, sub4) of an empty log


class LogSub(IntEnum):
    """Sub-indices of 0x2F10."""

    READ_SEQ = 1        # UNSIGNED32 rw: first seq the next upload of sub2 returns
    RECORDS = 2         # DOMAIN ro: up to sub5 packed LOG_RECORDs from sub1
    NEWEST_SEQ = 3      # UNSIGNED32 ro, LOG_EMPTY_SEQ while empty
    OLDEST_SEQ = 4      # UNSIGNED32 ro, LOG_EMPTY_SEQ while empty
    MAX_PER_READ = 5    # UNSIGNED16 rw, 1..LOG_MAX_PER_READ
    PERIOD_MS = 6       # UNSIGNED16 rw, 1..1000 ms between records


# The log record, 40 bytes little-endian (units: mm, mm/s, % of rated torque):
#   seq            record number 0, 1, 2, ... without gaps
#   t_ms           simulated time of the sample
#   cmd_vel        mm/s, commanded velocity (after the position command filter)
#   act_vel        mm/s, detected motor velocity
#   cmd_pos        mm, commanded position
#   act_pos        mm, encoder position
#   cmd_trq        % rated, J_motor (1 + ratio setting/100) x commanded angular acceleration
#   act_trq        % rated, measured motor torque
#   following_error  mm, cmd_pos - act_pos
#   statusword     CiA 402 0x6041 at the sample
#   param_set      count of committed parameter sets (mod 65536)
LOG_RECORD = cs.Struct(
    "seq" / cs.Int32ul,
    "t_ms" / cs.Int32ul,
    "cmd_vel" / cs.Float32l,
    "act_vel" / cs.Float32l,
    "cmd_pos" / cs.Float32l,
    "act_pos" / cs.Float32l,
    "cmd_trq" / cs.Float32l,
    "act_trq" / cs.Float32l,
    "following_error" / cs.Float32l,
    "statusword" / cs.Int16ul,
    "param_set" / cs.Int16ul,
)
LOG_RECORD_SIZE = 40

LOG_DTYPE = np.dtype([
    ("seq", "<u4"), ("t_ms", "<u4"),
    ("cmd_vel", "<f4"), ("act_vel", "<f4"), ("cmd_pos", "<f4"), ("act_pos", "<f4"),
    ("cmd_trq", "<f4"), ("act_trq", "<f4"), ("following_error", "<f4"),
    ("statusword", "<u2"), ("param_set", "<u2"),
])

#: the same layout for a hot path (struct is several times faster than construct)
LOG_RECORD_STRUCT = struct.Struct("<II7fHH")
assert LOG_RECORD_STRUCT.size == LOG_RECORD_SIZE == LOG_RECORD.sizeof() == LOG_DTYPE.itemsize


def decode_records(data: bytes) -> np.ndarray:
    """Records (LOG_DTYPE) from a whole number of 40-byte records (an upload of 0x2F10:2)."""
    if len(data) % LOG_RECORD_SIZE:
        raise ValueError(f"log data length {len(data)} is not a multiple of {LOG_RECORD_SIZE}")
    return np.frombuffer(bytes(data), dtype=LOG_DTYPE).copy()


def encode_records(records: np.ndarray) -> bytes:
    """The wire bytes of records (a LOG_DTYPE array, or one that casts to it field by field)."""
    return np.asarray(records).astype(LOG_DTYPE, casting="same_kind").tobytes()


# --- signal generator 0x2F20 and trace 0x2F30 --------------------------------------------
GENERATOR_INDEX = 0x2F20        # sine velocity command
TRACE_INDEX = 0x2F30            # trace of commanded and actual velocity
GENERATOR_AMPLITUDE_MAX_UM_S = 10_000_000
TRACE_CAPACITY = 16384          # samples the trace buffer holds (0x2F30:4)


class GeneratorSub(IntEnum):
    """Sub-indices of 0x2F20."""

    AMPLITUDE_UM_S = 1  # UNSIGNED32
    FREQUENCY_MHZ = 2   # UNSIGNED32, f = value / 1000 Hz exactly
    SETTLE_MS = 3       # UNSIGNED16, generator time before the trace records
    CONTROL = 4         # UNSIGNED8, 1 start, 0 stop
    STATUS = 5          # UNSIGNED8 ro, GeneratorStatus


class GeneratorStatus(IntEnum):
    """0x2F20:5."""

    IDLE = 0
    SETTLING = 1
    RECORDING = 2
    DONE = 3
    ABORTED = 4      # left OPERATION ENABLED, mode change, fault, or stopped by a write of 0


class TraceSub(IntEnum):
    """Sub-indices of 0x2F30."""

    RATE_HZ = 1         # UNSIGNED32, must divide the servo rate
    SAMPLE_COUNT = 2    # UNSIGNED32, 1..TRACE_CAPACITY
    RECORDED = 3        # UNSIGNED32 ro
    CAPACITY = 4        # UNSIGNED32 ro, TRACE_CAPACITY
    READ_OFFSET = 5     # UNSIGNED32, first sample the next read of sub6 returns
    DATA = 6            # DOMAIN ro, packed TRACE_SAMPLEs
    MAX_PER_READ = 7    # UNSIGNED16


# One sample: commanded and actual (measured) velocity at the same instant, um/s.
TRACE_SAMPLE = cs.Struct("cmd_vel_um_s" / cs.Int32sl, "act_vel_um_s" / cs.Int32sl)
TRACE_SAMPLE_SIZE = 8
TRACE_DTYPE = np.dtype([("cmd_vel_um_s", "<i4"), ("act_vel_um_s", "<i4")])
assert TRACE_SAMPLE.sizeof() == TRACE_SAMPLE_SIZE == TRACE_DTYPE.itemsize


def decode_trace_samples(data: bytes) -> np.ndarray:
    """Samples (TRACE_DTYPE) from a whole number of 8-byte samples (an upload of 0x2F30:6)."""
    if len(data) % TRACE_SAMPLE_SIZE:
        raise ValueError(f"trace data length {len(data)} is not a multiple of "
                         f"{TRACE_SAMPLE_SIZE}")
    return np.frombuffer(bytes(data), dtype=TRACE_DTYPE).copy()


# --- free-running capture 0x2F31 (the fast look) -----------------------------------------
CAPTURE_INDEX = 0x2F31          # servo-band capture of velocity error and torque command
CAPTURE_CAPACITY = 16384        # samples the capture buffer holds (0x2F31:10)


class CaptureSub(IntEnum):
    """Sub-indices of 0x2F31.

    A free-running capture: started by writing 1 to CONTROL in any state and mode (a test run
    going on, the generator, standstill, disabled), it records SAMPLE_COUNT samples, one every
    servo rate / RATE_HZ servo cycles, sample k at the end of cycle (k + 1) x decimation after
    the start; then STATUS is DONE. Nothing else of the drive changes."""

    RATE_HZ = 1         # UNSIGNED32 rw, must divide the servo rate (sub9)
    SAMPLE_COUNT = 2    # UNSIGNED32 rw, 1..CAPTURE_CAPACITY
    CONTROL = 3         # UNSIGNED8 rw: 1 = start (clears the buffer), 0 = stop; reads 1 running
    STATUS = 4          # UNSIGNED8 ro, CaptureStatus
    RECORDED = 5        # UNSIGNED32 ro
    READ_OFFSET = 6     # UNSIGNED32 rw, first sample the next read of sub7 returns
    DATA = 7            # DOMAIN ro, packed CAPTURE_SAMPLEs from sub6 (sub6 advances)
    MAX_PER_READ = 8    # UNSIGNED16 rw, 1..CAPTURE_CAPACITY
    SERVO_RATE_HZ = 9   # UNSIGNED32 ro, the servo rate the rate must divide
    CAPACITY = 10       # UNSIGNED32 ro, CAPTURE_CAPACITY


class CaptureStatus(IntEnum):
    """0x2F31:4."""

    IDLE = 0
    RECORDING = 2
    DONE = 3
    STOPPED = 4      # stopped by a write of 0 before the count was reached


# One capture sample, 12 bytes little-endian, all at the same servo cycle:
#   cmd_vel_mm_s     mm/s, commanded velocity (after the position command filter; the log's)
#   vel_err_mm_s     mm/s, commanded minus detected motor velocity (the log's cmd - act)
#   torque_cmd_pct   % rated, torque command into the current loop (after the torque filter,
#                    the notch filters and the torque limit)
CAPTURE_SAMPLE = cs.Struct("cmd_vel_mm_s" / cs.Float32l, "vel_err_mm_s" / cs.Float32l,
                           "torque_cmd_pct" / cs.Float32l)
CAPTURE_SAMPLE_SIZE = 12
CAPTURE_DTYPE = np.dtype([("cmd_vel_mm_s", "<f4"), ("vel_err_mm_s", "<f4"),
                          ("torque_cmd_pct", "<f4")])
assert CAPTURE_SAMPLE.sizeof() == CAPTURE_SAMPLE_SIZE == CAPTURE_DTYPE.itemsize


def decode_capture_samples(data: bytes) -> np.ndarray:
    """Samples (CAPTURE_DTYPE) from a whole number of 12-byte samples (an upload of 0x2F31:7)."""
    if len(data) % CAPTURE_SAMPLE_SIZE:
        raise ValueError(f"capture data length {len(data)} is not a multiple of "
                         f"{CAPTURE_SAMPLE_SIZE}")
    return np.frombuffer(bytes(data), dtype=CAPTURE_DTYPE).copy()


# --- parameter staging 0x3FFF -----------------------------------------------------------
STAGING_INDEX = 0x3FFF


class StagingSub(IntEnum):
    """Sub-indices of 0x3FFF."""

    STAGE_MODE = 1      # UNSIGNED8 rw: 1 = hold parameter writes until commit
    COMMIT = 2          # UNSIGNED8 wo: 1 = apply every held write at one servo-cycle boundary
    DISCARD = 3         # UNSIGNED8 wo: 1 = drop the held writes
    ACTIVE_SET = 4      # UNSIGNED16 ro: counter of applied parameter sets (the log's param_set)


# --- CiA 402 conventions of this family ---------------------------------------------------
FEED_INDEX = 0x6092             # feed constant: sub1 um of travel per sub2 shaft revolutions
POSITION_COUNTS_PER_REV = 1 << 20   # 0x6063 (position actual internal value) resolution


# --- drive parameters 0x3003..0x3222 (and the CiA 402 torque limit 0x6072) ---------------
@dataclass(frozen=True)
class ParamSpec:
    """One object-dictionary entry of a drive parameter (raw = bus integer).

    ``field`` names the parameter in engineering units (``engineering = raw * scale``, the
    unit is ``unit_raw`` without its factor); the range and the factory value are raw.
    """

    index: int
    name: str
    field: str
    unit_raw: str
    scale: float
    min_raw: int
    max_raw: int
    default_raw: int
    description: str
    subindex: int = 0
    data_type: str = "UNSIGNED16"
    access: str = "rw"

    def to_engineering(self, raw: int) -> float:
        return raw * self.scale

    def to_raw(self, value: float) -> int:
        return int(round(value / self.scale))


# Numbering follows Panasonic MINAS (0x3000 + class * 0x100 + number, e.g. Pr1.00 -> 0x3100);
# factory values are Karakaya et al.'s factory set (their Table 2). Every entry is UNSIGNED16,
# sub-index 0, read-write, raw units.
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(0x3003, "stiffness level", "stiffness", "-", 1, 1, 20, 10,
              "Pr0.03 machine stiffness level; selects a gain set in the tuner's table"),
    ParamSpec(0x3004, "inertia ratio", "inertia_ratio_pct", "%", 1, 0, 10000, 100,
              "Pr0.04 load/rotor inertia ratio assumed by the drive; scales the velocity gain"),
    ParamSpec(0x3100, "position loop gain 1", "pos_gain1_per_s", "0.1 /s", 0.1, 10, 30000, 500,
              "Pr1.00 position loop proportional gain, set 1 (moving)"),
    ParamSpec(0x3101, "velocity loop gain 1", "spd_gain1_hz", "0.1 Hz", 0.1, 10, 32767, 750,
              "Pr1.01 velocity loop gain, set 1; Kv = 2 pi f J_motor (1 + ratio/100)"),
    ParamSpec(0x3102, "velocity integral time 1", "spd_int1_ms", "0.1 ms", 0.1, 10, 10000, 500,
              "Pr1.02 velocity loop integral time, set 1; 10000 (1000 ms) = integral off"),
    ParamSpec(0x3104, "torque filter 1", "trq_filt1_ms", "0.01 ms", 0.01, 0, 2500, 50,
              "Pr1.04 first-order torque command filter time constant, set 1"),
    ParamSpec(0x3105, "position loop gain 2", "pos_gain2_per_s", "0.1 /s", 0.1, 10, 30000, 300,
              "Pr1.05 position loop proportional gain, set 2 (standstill)"),
    ParamSpec(0x3106, "velocity loop gain 2", "spd_gain2_hz", "0.1 Hz", 0.1, 10, 32767, 500,
              "Pr1.06 velocity loop gain, set 2"),
    ParamSpec(0x3107, "velocity integral time 2", "spd_int2_ms", "0.1 ms", 0.1, 10, 10000, 500,
              "Pr1.07 velocity loop integral time, set 2; 10000 (1000 ms) = integral off"),
    ParamSpec(0x3109, "torque filter 2", "trq_filt2_ms", "0.01 ms", 0.01, 0, 2500, 50,
              "Pr1.09 torque command filter time constant, set 2"),
    ParamSpec(0x3110, "velocity feed-forward gain", "vff_pct", "0.1 %", 0.1, 0, 1000, 300,
              "Pr1.10 velocity feed-forward from the position command"),
    ParamSpec(0x3112, "torque feed-forward gain", "tff_pct", "0.1 %", 0.1, 0, 1000, 0,
              "Pr1.12 torque feed-forward from the commanded acceleration"),
    ParamSpec(0x3115, "gain switching", "gain_switching", "-", 1, 0, 1, 1,
              "Pr1.15 0 = always set 1, 1 = set 2 at standstill"),
    *(
        # Pr2.01..2.06: two notch (band-stop) filters on the torque command, after MINAS; the
        # conventions (5000 Hz = off, width = -3 dB bandwidth / centre frequency, depth = gain
        # at the centre in %) are NOTCH_OFF_HZ and docs/emulator_physics.md, "Notch filters"
        spec
        for n, base in ((1, 0x3201), (2, 0x3204))
        for spec in (
            ParamSpec(base, f"notch {n} frequency", f"notch{n}_hz", "Hz", 1, 50, 5000, 5000,
                      f"Pr2.{base - 0x3200:02d} notch {n} centre frequency; 5000 = off"),
            ParamSpec(base + 1, f"notch {n} width", f"notch{n}_width", "0.01", 0.01, 5, 500,
                      100, f"Pr2.{base - 0x3200 + 1:02d} notch {n} width: -3 dB bandwidth of "
                           f"the full notch / centre frequency (= 1/Q)"),
            ParamSpec(base + 2, f"notch {n} depth", f"notch{n}_depth_pct", "%", 1, 0, 100, 0,
                      f"Pr2.{base - 0x3200 + 2:02d} notch {n} depth: gain at the centre "
                      f"frequency, 0 = full notch, 100 = pass-through"),
        )
    ),
    ParamSpec(0x3222, "position command filter", "pos_cmd_filter_ms", "0.1 ms", 0.1, 0, 10000, 0,
              "Pr2.22 first-order position command smoothing time constant"),
)

#: a notch frequency (Pr2.01, Pr2.04) at this value is off, as on MINAS drives
NOTCH_OFF_HZ = 5000
#: the notch objects, in PARAMETERS: frequency, width, depth of notch 1, then of notch 2
NOTCH_INDICES = (0x3201, 0x3202, 0x3203, 0x3204, 0x3205, 0x3206)

#: CiA 402 max torque, per mille of rated torque (the drive also clamps to the motor's peak)
MAX_TORQUE_SPEC = ParamSpec(0x6072, "max torque", "max_torque_pct", "0.1 %", 0.1, 0, 5000, 3000,
                            "0x6072 torque limit, per mille of rated torque")


def supported_drive_modes(modes) -> int:
    """The 0x6502 value of ``modes``: CiA 402 modes by their standard bits, and the manufacturer
    mode ``TEST_RUN_MODE`` (-1) as bit 16."""
    cia = [m for m in modes if m != TEST_RUN_MODE]
    value = supported_modes_value(cia)
    if len(cia) != len(tuple(modes)):
        value |= 1 << TEST_RUN_MODE_BIT
    return value
