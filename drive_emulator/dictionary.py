"""The emulated drive's object dictionary: every object the device answers, with units.

``build_dictionary(node_id)`` returns a fresh :class:`protocol.od.ObjectDictionary` holding
the objects below with their factory values. The device (``drive_emulator.device``) adds the
live behaviour (read providers and write hooks); ``servotune eds`` exports this same table.

User units on the bus (CiA 402 leaves them to the manufacturer; this drive uses):

=================  =========================================  ==========================
quantity           unit on the bus                            objects
=================  =========================================  ==========================
position           um (0.001 mm) of linear travel             0x6062 0x6064 0x607A 0x60F4
                                                              0x6065
position internal  encoder counts (2^20 per motor revolution) 0x6063
velocity           um/s                                       0x606B 0x606C 0x60FF 0x6081
acceleration       um/s^2                                     0x6083 0x6084 0x6085
torque             per mille of rated torque (1.27 N m)       0x6071 0x6072 0x6074 0x6077
=================  =========================================  ==========================

An entry's ``unit`` is the unit of ``raw * scale`` (mm, mm/s, mm/s^2, % with scale 0.001 or
0.1), as the EDS writes Unit and Factor and canopen's ``.phys`` computes.

Manufacturer objects, declared with their sub-indices in ``protocol.vendor`` (the family's
manufacturer profile, which the tools read too): drive parameters 0x3003..0x3222
(``PARAMETERS``, raw units, ``engineering = raw * scale``), parameter staging 0x3FFF, test run
0x2E00, log 0x2F10, signal generator 0x2F20, trace 0x2F30 and capture 0x2F31 (the logic:
``drive_emulator.scope``).
CiA 402 feed constant 0x6092 (the screw lead in um per revolution). This module adds what the
declaration leaves to the drive: names, access, ranges, factory values and descriptions.
"""

from __future__ import annotations

import dataclasses

from protocol.cobid import (check_node_id, emcy_cobid, rpdo_cobid, sdo_rx_cobid, sdo_tx_cobid,
                            tpdo_cobid)
from protocol.od import Access, DataType, ObjectDictionary, ObjectType, OdEntry
from protocol.pdo import add_pdo_objects, set_default_mapping

from protocol.cia402 import OpMode
from protocol.vendor import (CAPTURE_CAPACITY, CAPTURE_INDEX, DEVICE_TYPE, FEED_INDEX,
                             GENERATOR_AMPLITUDE_MAX_UM_S, GENERATOR_INDEX, LOG_INDEX, LOG_MAX_PER_READ, MAX_TORQUE_SPEC,
                             PARAMETERS, PRODUCT_CODE, REVISION, STAGING_INDEX, TEST_RUN_INDEX,
                             TEST_RUN_MODE, TRACE_CAPACITY, TRACE_INDEX, VENDOR_ID,
                             CaptureSub, GeneratorSub, LogSub, StagingSub, TestRunSub,
                             TraceSub, supported_drive_modes)

from drive_emulator.programs import TestRunConfig

U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32
RO, RW, WO, CONST = Access.RO, Access.RW, Access.WO, Access.CONST

# --- CiA 301 objects this drive gives a meaning ------------------------------------------
SAVE_INDEX = 0x1010
LOAD_INDEX = 0x1011
SAVE_SIGNATURE = 0x65766173     # "save" in little-endian ASCII (CiA 301)
LOAD_SIGNATURE = 0x64616F6C     # "load"

# 0x6007 (CiA 402): 1 = fault, so an axis whose master went away or stopped the node stops and
# says why in 0x603F; it is also what the drive did on heartbeat loss before 0x6007 existed
ABORT_CONNECTION_DEFAULT = 1
# 0x606E: one default SYNC cycle; a shorter time lets single noisy samples decide
VELOCITY_WINDOW_TIME_MS = 10
DEFAULT_LEAD_MM = 20.0          # screw lead of the default plant (0x6092 factory value)
TRACE_RATE_DEFAULT_HZ = 2000

# --- CiA 402 modes of the cascade drive (0x6502); an axis class says which it supports ---
MODE_PP, MODE_PV, MODE_CSP, MODE_CSV, MODE_CST = (int(OpMode.PP), int(OpMode.PV), int(OpMode.CSP),
                                                  int(OpMode.CSV), int(OpMode.CST))
SUPPORTED_MODES = (MODE_PP, MODE_PV, MODE_CSP, MODE_CSV, MODE_CST, TEST_RUN_MODE)
# bit 0 PP, bit 2 PV, bit 7 CSP, bit 8 CSV, bit 9 CST; bit 16 (manufacturer range 16..31):
# the test-run mode -1.
SUPPORTED_DRIVE_MODES = supported_drive_modes(SUPPORTED_MODES)

# --- default PDO mapping (index, subindex, bits) ------------------------------------------
# TPDO1: state, event driven (on change of the statusword or mode display, at most every
# 10 ms, and at least every 100 ms). TPDO2/3: live monitoring every 10th SYNC (= 100 ms at the
# default 10 ms cycle), so a lock-step master that sends a SYNC per cycle gets 10 frames/s each.
DEFAULT_TPDOS = (
    (1, ((0x6041, 0, 16), (0x6061, 0, 8)), 255, 100, 100),
    (2, ((0x6064, 0, 32), (0x606C, 0, 32)), 10, 0, 0),
    (3, ((0x6077, 0, 16), (0x6074, 0, 16), (0x60F4, 0, 32)), 10, 0, 0),
)
# (n, mapping, transmission type, inhibit time [100 us], event timer [ms])
DEFAULT_RPDOS = (
    (1, ((0x6040, 0, 16), (0x6060, 0, 8)), 255),
    (2, ((0x607A, 0, 32),), 1),
    (3, ((0x60FF, 0, 32),), 1),
)
# RPDO1 applies at reception; RPDO2/3 (set-points) at the next SYNC (synchronous type 1).
N_PDOS = 4
MAX_PDO_ENTRIES = 8


def _var(index: int, name: str, data_type: DataType, access: Access, default: object, *,
         sub: int = 0, lo: object = None, hi: object = None, unit: str = "", scale: float = 1.0,
         pdo: bool = False, description: str = "") -> OdEntry:
    return OdEntry(index, int(sub), name, data_type, access, default, lo, hi, unit, scale, pdo,
                   description)


def _communication(od: ObjectDictionary, node_id: int) -> None:
    od.add(_var(0x1000, "Device type", U32, RO, DEVICE_TYPE,
                description="CiA 402 servo drive"))
    od.add(_var(0x1001, "Error register", U8, RO, 0, pdo=True,
                description="bit 0 generic, bit 4 communication, bit 5 device profile"))
    od.add(_var(0x1005, "COB-ID SYNC", U32, RO, 0x80))
    od.add(_var(0x1006, "Communication cycle period", U32, RW, 10000, unit="us",
                description="sync timing: simulated time advanced per SYNC; a multiple of "
                            "the servo period (500 us at 2 kHz), or 0: no SYNC period (CiA "
                            "301), a SYNC then advances the last non-zero period"))
    od.add(_var(0x1008, "Manufacturer device name", DataType.VISIBLE_STRING, CONST,
                "servotune emulated 400 W servo drive"))
    od.add(_var(0x1009, "Manufacturer hardware version", DataType.VISIBLE_STRING, CONST,
                "emulated"))
    od.add(_var(0x100A, "Manufacturer software version", DataType.VISIBLE_STRING, CONST,
                "0.1.0"))
    od.add_record(SAVE_INDEX, "Store parameters", [
        _var(SAVE_INDEX, "Save all parameters", U32, RW, 1, sub=1,
             description='write 0x65766173 ("save") to store 0x3003..0x3222 and 0x6072 '
                         'to the --params file; reads 1 = saves on command'),
    ], ObjectType.ARRAY)
    od.add_record(LOAD_INDEX, "Restore default parameters", [
        _var(LOAD_INDEX, "Restore all default parameters", U32, RW, 1, sub=1,
             description='write 0x64616F6C ("load") to restore the factory parameters '
                         'at once and in the --params file (so also after the next reset)'),
    ], ObjectType.ARRAY)
    od.add(_var(0x1014, "COB-ID EMCY", U32, RO, emcy_cobid(node_id)))
    od.add_record(0x1016, "Consumer heartbeat time", [
        _var(0x1016, f"Consumer heartbeat time {i}", U32, RW, 0, sub=i,
             description="node id << 16 | time in ms; 0 = not used. Loss of that node's "
                         "heartbeat -> EMCY 0x8130 and the fault reaction")
        for i in range(1, 5)
    ], ObjectType.ARRAY)
    od.add(_var(0x1017, "Producer heartbeat time", U16, RW, 1000, unit="ms",
                description="wall-clock period of this node's heartbeat; 0 = off"))
    od.add_record(0x1018, "Identity object", [
        _var(0x1018, "Vendor-ID", U32, RO, VENDOR_ID, sub=1),
        _var(0x1018, "Product code", U32, RO, PRODUCT_CODE, sub=2),
        _var(0x1018, "Revision number", U32, RO, REVISION, sub=3),
        _var(0x1018, "Serial number", U32, RO, node_id, sub=4),
    ])
    od.add_record(0x1200, "SDO server parameter", [
        _var(0x1200, "COB-ID client to server", U32, RO, sdo_rx_cobid(node_id), sub=1),
        _var(0x1200, "COB-ID server to client", U32, RO, sdo_tx_cobid(node_id), sub=2),
    ])


def _cia402(od: ObjectDictionary) -> None:
    # ``unit`` is the unit of raw * scale (what canopen's .phys returns): the bus carries um,
    # um/s, um/s^2 and per mille; scale 0.001 makes mm, mm/s, mm/s^2, and 0.1 per cent
    mm = "mm"
    od.add(_var(0x6007, "Abort connection option code", I16, RW, ABORT_CONNECTION_DEFAULT,
                lo=0, hi=3,
                description="reaction to NMT STOPPED and to a lost heartbeat (0x1016): 0 no "
                            "action, 1 fault (EMCY, fault reaction), 2 disable voltage, 3 quick "
                            "stop (0x605A)"))
    od.add(_var(0x603F, "Error code", U16, RO, 0, pdo=True,
                description="last fault: 0x8611 following error, 0x8400 over-speed, "
                            "0x8130 heartbeat lost; 0 after fault reset"))
    od.add(_var(0x6040, "Controlword", U16, RW, 0, pdo=True))
    od.add(_var(0x6041, "Statusword", U16, RO, 0x0240, pdo=True,
                description="bits 10 target reached, 11 internal limit (torque), "
                            "12 set-point acknowledge (PP), 13 following error"))
    od.add(_var(0x605A, "Quick stop option code", I16, RW, 2, lo=0, hi=8,
                description="0 disable drive at once; 1-4 ramp (0x6085) to a stop, then "
                            "switch on disabled; 5-8 ramp to a stop and stay in quick stop "
                            "active (enable operation resumes)"))
    od.add(_var(0x6060, "Modes of operation", I8, RW, 0, pdo=True,
                description="1 PP, 3 PV, 8 CSP, 9 CSV, 10 CST, -1 manufacturer test run "
                            "(program in 0x2E00)"))
    od.add(_var(0x6061, "Modes of operation display", I8, RO, 0, pdo=True))
    od.add(_var(0x6062, "Position demand value", I32, RO, 0, unit=mm, scale=0.001, pdo=True,
                description="um (0.001 mm)"))
    od.add(_var(0x6063, "Position actual internal value", I32, RO, 0, unit="counts",
                pdo=True, description="encoder counts, 2^20 per motor revolution"))
    od.add(_var(0x6064, "Position actual value", I32, RO, 0, unit=mm, scale=0.001, pdo=True,
                description="um (0.001 mm)"))
    od.add(_var(0x6065, "Following error window", U32, RW, 50000, unit=mm, scale=0.001,
                description="um; 0xFFFFFFFF = following-error monitoring off"))
    od.add(_var(0x6066, "Following error time out", U16, RW, 100, unit="ms"))
    od.add(_var(0x6067, "Position window", U32, RW, 100, unit=mm, scale=0.001,
                description="um; PP target reached when the move is done and |error| <= this"))
    od.add(_var(0x606B, "Velocity demand value", I32, RO, 0, unit="mm/s", scale=0.001,
                pdo=True))
    od.add(_var(0x606C, "Velocity actual value", I32, RO, 0, unit="mm/s", scale=0.001,
                pdo=True))
    od.add(_var(0x606D, "Velocity window", U16, RW, 10000, unit="mm/s", scale=0.001,
                description="um/s; PV/CSV target reached when |mean velocity - target| <= "
                            "this for 0x606E"))
    od.add(_var(0x606E, "Velocity window time", U16, RW, VELOCITY_WINDOW_TIME_MS, unit="ms",
                description="target reached is set after this long in the window and cleared "
                            "after this long out of it"))
    od.add(_var(0x6071, "Target torque", I16, RW, 0, unit="%", scale=0.1, pdo=True,
                description="per mille of rated torque (1.27 N m)"))
    od.add(_var(0x6072, "Max torque", U16, RW, MAX_TORQUE_SPEC.default_raw,
                lo=MAX_TORQUE_SPEC.min_raw, hi=MAX_TORQUE_SPEC.max_raw, unit="%",
                scale=0.1, pdo=True,
                description="per mille of rated torque; also limited to the motor's peak"))
    od.add(_var(0x6074, "Torque demand", I16, RO, 0, unit="%", scale=0.1, pdo=True))
    od.add(_var(0x6077, "Torque actual value", I16, RO, 0, unit="%", scale=0.1,
                pdo=True))
    od.add(_var(0x607A, "Target position", I32, RW, 0, unit=mm, scale=0.001, pdo=True,
                description="um; PP: taken on the rising edge of controlword bit 4"))
    od.add_record(0x607D, "Software position limit", [
        _var(0x607D, "Min position limit", I32, RW, -(2**31), sub=1, unit=mm, scale=0.001,
             description="um; PP and CSP targets below it are clamped to it"),
        _var(0x607D, "Max position limit", I32, RW, 2**31 - 1, sub=2, unit=mm, scale=0.001,
             description="um; PP and CSP targets above it are clamped to it"),
    ])
    od.add(_var(0x6081, "Profile velocity", U32, RW, 400000, unit="mm/s", scale=0.001,
                pdo=True))
    od.add(_var(0x6083, "Profile acceleration", U32, RW, 2000000, lo=1, unit="mm/s^2",
                scale=0.001, pdo=True))
    od.add(_var(0x6084, "Profile deceleration", U32, RW, 2000000, lo=1, unit="mm/s^2",
                scale=0.001, pdo=True))
    od.add(_var(0x6085, "Quick stop deceleration", U32, RW, 10000000, lo=1, unit="mm/s^2",
                scale=0.001))
    od.add(_var(0x60F4, "Following error actual value", I32, RO, 0, unit=mm, scale=0.001,
                pdo=True))
    od.add(_var(0x60FF, "Target velocity", I32, RW, 0, unit="mm/s", scale=0.001, pdo=True))
    od.add(_var(0x6502, "Supported drive modes", U32, RO, SUPPORTED_DRIVE_MODES,
                description="PP, PV, CSP, CSV, CST and manufacturer bit 16 = test run (-1); "
                            "a plant of kind zhao: PV and CSV only (0x00000104)"))
    od.add_record(FEED_INDEX, "Feed constant", [
        _var(FEED_INDEX, "Feed", U32, RO, int(round(DEFAULT_LEAD_MM * 1000)), sub=1,
             unit=mm, scale=0.001,
             description="um of linear travel per the shaft revolutions of sub2 (the screw "
                         "lead); rad at the motor = counts * 2 pi / 2^20, rad/s = um/s * 2 pi "
                         "/ feed"),
        _var(FEED_INDEX, "Shaft revolutions", U32, RO, 1, sub=2),
    ])


def _parameters(od: ObjectDictionary) -> None:
    for spec in PARAMETERS:
        unit, scale = _engineering_unit(spec.unit_raw), spec.scale
        od.add(_var(spec.index, spec.name, U16, RW, spec.default_raw, lo=spec.min_raw,
                    hi=spec.max_raw, unit=unit, scale=scale,
                    description=f"{spec.description}; raw unit {spec.unit_raw}"))
    S = StagingSub
    od.add_record(STAGING_INDEX, "Parameter staging", [
        _var(STAGING_INDEX, "Stage mode", U8, RW, 0, sub=S.STAGE_MODE, lo=0, hi=1,
             description="1 = hold parameter writes until commit; reads return the staged "
                         "values"),
        _var(STAGING_INDEX, "Commit", U8, WO, 1, sub=S.COMMIT, lo=1, hi=1,
             description="write 1: apply every held write at one servo-cycle boundary"),
        _var(STAGING_INDEX, "Discard", U8, WO, 1, sub=S.DISCARD, lo=1, hi=1,
             description="write 1: drop the held writes"),
        _var(STAGING_INDEX, "Active parameter set", U16, RO, 0, sub=S.ACTIVE_SET, pdo=True,
             description="counter of applied parameter sets (the log's param_set)"),
    ])


def _engineering_unit(unit_raw: str) -> str:
    """'0.1 ms' -> 'ms' (the scale carries the 0.1)."""
    parts = unit_raw.split()
    unit = parts[-1] if len(parts) == 2 else unit_raw
    return "1/s" if unit == "/s" else unit


def _test_run(od: ObjectDictionary) -> None:
    d, S = TestRunConfig(), TestRunSub
    od.add_record(TEST_RUN_INDEX, "Test run", [
        _var(TEST_RUN_INDEX, "Program", U8, RW, d.program, sub=S.PROGRAM, lo=1, hi=3,
             description="1 constant speed, 2 variable speed, 3 point-to-point steps"),
        _var(TEST_RUN_INDEX, "Stroke", U32, RW, int(d.stroke_mm), sub=S.STROKE_MM, lo=1, unit="mm"),
        _var(TEST_RUN_INDEX, "Speed 1", U32, RW, int(d.speed1_mm_s), sub=S.SPEED1_MM_S, lo=1,
             unit="mm/s"),
        _var(TEST_RUN_INDEX, "Speed 2", U32, RW, int(d.speed2_mm_s), sub=S.SPEED2_MM_S, lo=1,
             unit="mm/s"),
        _var(TEST_RUN_INDEX, "Acceleration", U32, RW, int(round(d.accel_mm_s2)),
             sub=S.ACCEL_MM_S2, lo=1,
             unit="mm/s^2"),
        _var(TEST_RUN_INDEX, "Dwell", U16, RW, int(d.dwell_ms), sub=S.DWELL_MS, unit="ms"),
        _var(TEST_RUN_INDEX, "Step size", U32, RW, int(d.step_mm), sub=S.STEP_MM, lo=1, unit="mm"),
    ])


def _log(od: ObjectDictionary) -> None:
    S = LogSub
    od.add_record(LOG_INDEX, "Log", [
        _var(LOG_INDEX, "Log read seq", U32, RW, 0, sub=S.READ_SEQ,
             description="first sequence number the next read of sub2 returns; advances by "
                         "the records returned. Below the oldest held: abort 0x06090032; "
                         "above newest+1: 0x06090031"),
        _var(LOG_INDEX, "Log records", DataType.DOMAIN, RO, b"", sub=S.RECORDS,
             description="up to sub5 packed 40-byte records from sub1 (layout "
                         "protocol.vendor.LOG_RECORD); records overwritten since sub1 was "
                         "set: abort 0x08000020"),
        _var(LOG_INDEX, "Newest seq", U32, RO, 0, sub=S.NEWEST_SEQ,
             description="0xFFFFFFFF while the log is empty"),
        _var(LOG_INDEX, "Oldest seq", U32, RO, 0, sub=S.OLDEST_SEQ,
             description="0xFFFFFFFF while the log is empty"),
        _var(LOG_INDEX, "Max records per read", U16, RW, 100, sub=S.MAX_PER_READ, lo=1,
             hi=LOG_MAX_PER_READ),
        _var(LOG_INDEX, "Log period", U16, RW, 100, sub=S.PERIOD_MS, lo=1, hi=1000, unit="ms"),
    ])


def _scope(od: ObjectDictionary) -> None:
    S = GeneratorSub
    od.add_record(GENERATOR_INDEX, "Signal generator", [
        _var(GENERATOR_INDEX, "Amplitude", U32, RW, 15915, sub=S.AMPLITUDE_UM_S, lo=1,
             hi=GENERATOR_AMPLITUDE_MAX_UM_S, unit="mm/s", scale=0.001,
             description="sine amplitude A (15915 um/s = 5 rad/s at a 20 mm lead)"),
        _var(GENERATOR_INDEX, "Frequency", U32, RW, 1000, sub=S.FREQUENCY_MHZ, lo=1, unit="Hz",
             scale=0.001,
             description="f in mHz (used exactly: f = value / 1000 Hz); at or above half the "
                         "trace rate 0x2F30:1: abort 0x06090031"),
        _var(GENERATOR_INDEX, "Settle time", U16, RW, 100, sub=S.SETTLE_MS, unit="ms",
             description="the generator runs this long before the trace records"),
        _var(GENERATOR_INDEX, "Control", U8, RW, 0, sub=S.CONTROL, lo=0, hi=1,
             description="1 = start (OPERATION ENABLED in PV or CSV, else abort 0x08000022): "
                         "velocity command = 0x60FF + A sin(2 pi f t), t = 0 at the start; "
                         "after the settle time the trace records 0x2F30:2 samples, then the "
                         "generator stops. 0 = stop. Reads 1 while running"),
        _var(GENERATOR_INDEX, "Status", U8, RO, 0, sub=S.STATUS,
             description="0 idle, 1 settling, 2 recording, 3 done, 4 aborted (left "
                         "OPERATION ENABLED, mode change, fault, or stopped by writing 0)"),
    ])
    S = TraceSub
    od.add_record(TRACE_INDEX, "Trace", [
        _var(TRACE_INDEX, "Trace rate", U32, RW, TRACE_RATE_DEFAULT_HZ, sub=S.RATE_HZ, unit="Hz",
             description="must divide the servo rate exactly (else abort 0x06090030); "
                         "refused 0x08000022 while the generator runs"),
        _var(TRACE_INDEX, "Sample count", U32, RW, 1000, sub=S.SAMPLE_COUNT, lo=1,
             hi=TRACE_CAPACITY,
             description="samples one trace records"),
        _var(TRACE_INDEX, "Recorded", U32, RO, 0, sub=S.RECORDED,
             description="samples recorded in the current trace"),
        _var(TRACE_INDEX, "Capacity", U32, RO, TRACE_CAPACITY, sub=S.CAPACITY),
        _var(TRACE_INDEX, "Read offset", U32, RW, 0, sub=S.READ_OFFSET,
             description="first sample the next read of sub6 returns; above sub3: abort "
                         "0x06090031"),
        _var(TRACE_INDEX, "Data", DataType.DOMAIN, RO, b"", sub=S.DATA,
             description="at most sub7 samples from sub5 (sub5 advances by the count "
                         "returned); 8 bytes each, little-endian: INTEGER32 commanded velocity "
                         "um/s, INTEGER32 actual velocity um/s; sample k at t = (k + 1) / rate "
                         "after the recording start"),
        _var(TRACE_INDEX, "Max samples per read", U16, RW, 4096, sub=S.MAX_PER_READ, lo=1,
             hi=TRACE_CAPACITY),
    ])
    S = CaptureSub
    od.add_record(CAPTURE_INDEX, "Capture", [
        _var(CAPTURE_INDEX, "Capture rate", U32, RW, TRACE_RATE_DEFAULT_HZ, sub=S.RATE_HZ,
             unit="Hz",
             description="must divide the servo rate (sub9) exactly (else abort 0x06090030); "
                         "refused 0x08000022 while recording"),
        _var(CAPTURE_INDEX, "Sample count", U32, RW, 2000, sub=S.SAMPLE_COUNT, lo=1,
             hi=CAPTURE_CAPACITY, description="samples one capture records"),
        _var(CAPTURE_INDEX, "Control", U8, RW, 0, sub=S.CONTROL, lo=0, hi=1,
             description="1 = start, in any state and mode (clears the buffer; sample k at the "
                         "end of servo cycle (k + 1) x servo rate / rate after the start); "
                         "0 = stop. Reads 1 while recording"),
        _var(CAPTURE_INDEX, "Status", U8, RO, 0, sub=S.STATUS,
             description="0 idle, 2 recording, 3 done, 4 stopped by writing 0"),
        _var(CAPTURE_INDEX, "Recorded", U32, RO, 0, sub=S.RECORDED,
             description="samples recorded in the current capture"),
        _var(CAPTURE_INDEX, "Read offset", U32, RW, 0, sub=S.READ_OFFSET,
             description="first sample the next read of sub7 returns; above sub5: abort "
                         "0x06090031"),
        _var(CAPTURE_INDEX, "Data", DataType.DOMAIN, RO, b"", sub=S.DATA,
             description="at most sub8 samples from sub6 (sub6 advances by the count "
                         "returned); 12 bytes each, little-endian REAL32: commanded velocity "
                         "mm/s, velocity error (commanded - actual) mm/s, torque command % "
                         "rated (after filter, notches and limit)"),
        _var(CAPTURE_INDEX, "Max samples per read", U16, RW, 4096, sub=S.MAX_PER_READ, lo=1,
             hi=CAPTURE_CAPACITY),
        _var(CAPTURE_INDEX, "Servo rate", U32, RO, 2000, sub=S.SERVO_RATE_HZ, unit="Hz",
             description="the servo rate of the axis; the capture rate must divide it"),
        _var(CAPTURE_INDEX, "Capacity", U32, RO, CAPTURE_CAPACITY, sub=S.CAPACITY),
    ])


def _pdo_objects(od: ObjectDictionary, node_id: int) -> None:
    add_pdo_objects(od, node_id, n_rpdo=N_PDOS, n_tpdo=N_PDOS)
    for n, mapping, trans_type, inhibit, event in DEFAULT_TPDOS:
        set_default_mapping(od, "tpdo", n, list(mapping), cobid=tpdo_cobid(n, node_id),
                            trans_type=trans_type, inhibit_100us=inhibit,
                            event_timer_ms=event)
    for n, mapping, trans_type in DEFAULT_RPDOS:
        set_default_mapping(od, "rpdo", n, list(mapping), cobid=rpdo_cobid(n, node_id),
                            trans_type=trans_type)
    _values_become_defaults(od, [0x1400 + k for k in range(N_PDOS)]
                            + [0x1600 + k for k in range(N_PDOS)]
                            + [0x1800 + k for k in range(N_PDOS)]
                            + [0x1A00 + k for k in range(N_PDOS)])


def _values_become_defaults(od: ObjectDictionary, indices: list[int]) -> None:
    """Make the configured PDO values the entries' defaults, so the EDS documents the default
    mapping. protocol.pdo.set_default_mapping stores values only and ObjectDictionary has no
    public way to change a default, hence the direct replacement of the frozen entries."""
    for index in indices:
        for entry in od.subentries(index):
            key = (entry.index, entry.subindex)
            value = od.get(key)
            if value != entry.default:
                od._entries[key] = dataclasses.replace(entry, default=value)


def build_dictionary(node_id: int = 1) -> ObjectDictionary:
    """A fresh object dictionary of the emulated drive at ``node_id`` (factory values)."""
    node_id = check_node_id(node_id)
    od = ObjectDictionary()
    _communication(od, node_id)
    _cia402(od)
    _parameters(od)
    _test_run(od)
    _log(od)
    _scope(od)
    _pdo_objects(od, node_id)   # last: the default mappings refer to the objects above
    return od
