"""The cyclic CSV runtime: a CANopen motion controller's cycle for one axis.

``CyclicCsvRuntime`` closes the position loop of ``firmware_py.pdff.PdffController`` over the
bus at the SYNC period: each cycle the drive samples its position into TPDO4 (0x6063, encoder
counts, 2^20 per motor revolution) at SYNC, the block computes a velocity command in rad/s, and
the runtime sends it in RPDO3 (0x60FF, um/s), which the drive applies at the next SYNC: one
cycle of delay, as ``tools.model.simulate`` models it (``io_delay_cycles`` = 1).

Two ways to keep time:

=========  =================================================================================
lockstep   (the emulator in sync timing on a virtual bus) send SYNC, wait for that SYNC's
           TPDO, compute, send RPDO, next SYNC. Each SYNC advances the drive by 0x1006, so a
           run is deterministic and as fast as the bus and the drive allow.
periodic   (vcan, a real bus, the emulator in realtime timing) SYNC is sent on the wall clock
           every ``period_s`` (fixed schedule, no drift); the block runs on each TPDO. A cycle
           whose RPDO leaves after the next SYNC was due is counted late.
=========  =================================================================================

Set-up (``setup()``, or entering the ``with`` block): read the feed constant 0x6092 (um per
motor revolution; a drive without the object, abort 0x06020000, uses ``lead_mm``), learn the
NMT state from the drive's heartbeat (0x1017 set to 20 ms for the look, then restored), write
0x1006 = period, map TPDO4 = 0x6063 with transmission type 1 by the standard reconfiguration
(COB-ID bit 31 set, count 0, entry, count 1, type, COB-ID valid), check RPDO3 (0x60FF, type 1;
mapped the same way if not), NMT start, 0x60FF = 0, CiA 402 walk to OPERATION ENABLED in CSV
(mode 9). Teardown (``teardown()``, or leaving the ``with`` block): command 0, shutdown
(controlword 6: READY TO SWITCH ON), restore TPDO4, RPDO3 (if it had to be mapped), 0x6060,
0x1006, and the NMT state found (pre-operational or operational).

Units inside: rad and rad/s at the motor. On the bus: rad = counts * 2 pi / 2^20 and
um/s = rad/s * feed_um / (2 pi), rounded to the integer and clipped to INTEGER32.

Errors (``CyclicError`` is the root; ``tools.links.base.DriveLost`` for a drive that stops answering):
- ``GainError``: gains negative or not finite, refused before any frame of the run is sent.
- ``BlockStopped``: the block stopped with FOLLOWING_ERROR or NONFINITE_INPUT; carries
  ``error_id`` and ``cycle``; 0 was commanded first.
- ``DriveFault``: the drive sent an EMCY with a non-zero code during the run (a following
  error, an over-speed, ...); carries ``code`` and ``cycle``; 0 was commanded first.
- ``SetupError``: the drive refused the set-up (an SDO abort, a state it did not reach).
- ``DriveLost``: no TPDO for ``lost_after_cycles`` cycles in a row (0 commanded first), or SDO
  timeouts during set-up or teardown; the message names node and interface.

Why this file is a little over 600 lines: set-up (PDO mapping, SYNC period, NMT state), the
cycle in its two timings and the teardown that restores what set-up changed are one job, the
runtime's contract with the drive; split, each part would have to know the others' saved state.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from dataclasses import dataclass, field

import can
import numpy as np

from firmware_py.pdff import PdffConfig, PdffController, PdffError
from protocol.canbus import CanPort
from protocol.cia402 import OpMode
from protocol.cobid import (emcy_cobid, heartbeat_cobid, nmt_cobid, rpdo_cobid, sync_cobid,
                            tpdo_cobid)
from protocol.errors import ProtocolError, SdoAbortError, SdoTimeoutError
from protocol.nmt import NmtCommand, NmtState, build_nmt
from protocol.od import DataType
from protocol.pdo import PDO_NOT_VALID, mapping_value
from protocol.sdo import SdoClient
from protocol.vendor import FEED_INDEX, POSITION_COUNTS_PER_REV
from tools.errors import ToolsError
from tools import interrupt
from tools.model.simulate import Gains, SimResult, Trajectory
from tools.links.base import FAULT_STATES, DriveLost, state_name

__all__ = ["CyclicCsvRuntime", "CycleStats", "CyclicError", "GainError", "BlockStopped",
           "DriveFault", "SetupError", "COUNTS_PER_REV", "MODE_CSV", "check_gains"]

COUNTS_PER_REV = POSITION_COUNTS_PER_REV   # 0x6063 resolution (this drive family's convention)
MODE_CSV = int(OpMode.CSV)
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
_TPDO_N = 4                       # TPDO4: 0x6063, free in the default mapping
_RPDO_N = 3                       # RPDO3: 0x60FF, the default mapping
_TPDO_MAP = mapping_value(0x6063, 0, 32)
_RPDO_MAP = mapping_value(0x60FF, 0, 32)
_ABORT_NO_OBJECT = 0x06020000
_HB_LOOK_MS = 20                  # heartbeat period used for the look at the NMT state
_BUSY_LIMIT_S = 30.0              # lockstep: longest wait for the TPDO of a busy, alive drive


class CyclicError(ToolsError):
    """Root of the cyclic runtime's own errors; the message says what to do."""


class GainError(CyclicError, ValueError):
    """Gains that the block would refuse (negative or not finite); nothing was sent."""


class SetupError(CyclicError):
    """The drive refused the set-up or did not reach a state."""


class DriveFault(CyclicError):
    """The drive reported a fault (EMCY) during a run; carries the EMCY ``code``."""

    def __init__(self, code: int, cycle: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.cycle = cycle


class BlockStopped(CyclicError):
    """The PD + feed-forward block stopped the run with ``error_id`` at ``cycle`` (0-based)."""

    def __init__(self, error_id: PdffError, cycle: int, message: str) -> None:
        super().__init__(message)
        self.error_id = error_id
        self.cycle = cycle


@dataclass(slots=True)
class CycleStats:
    """Figures of the last run: cycles, TPDOs missing, late cycles (periodic mode only),
    compute time from the TPDO's arrival to the RPDO's send [s]."""

    cycles: int = 0
    tpdo_missing: int = 0
    late_cycles: int = 0
    busy_waits: int = 0           # lockstep: extra waits for the TPDO of a busy, alive drive
    compute_max_s: float = 0.0
    compute_mean_s: float = 0.0
    wall_s: float = 0.0
    _samples: list = field(default_factory=list, repr=False)


def check_gains(gains: Gains) -> None:
    """GainError unless every gain is finite and >= 0 (the block's own rule, checked early)."""
    for name, value in (("kp_per_s", gains.kp_per_s), ("kd", gains.kd), ("kaff_s", gains.kaff_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise GainError(f"gain {name} must be a finite number, got {value!r}")
        if value < 0:
            raise GainError(f"gain {name} must be >= 0, got {value!r}")


def _i32(counts: bytes) -> int:
    return int.from_bytes(counts[:4], "little", signed=True)


class CyclicCsvRuntime:
    """One axis in CSV under the PD + feed-forward block, cycled by SYNC. See the module text.

    ``CyclicCsvRuntime(bus, node_id, period_s=0.001, lockstep=True, lead_mm=20.0, ...)``;
    ``setup()``, ``run(traj, gains) -> SimResult``, ``idle(seconds)``, ``teardown()``,
    ``close()``; a context manager does setup on entry and teardown + close on exit.
    ``stats`` holds the last run's ``CycleStats``.
    """

    def __init__(self, bus: can.BusABC, node_id: int, period_s: float = 0.001, *,
                 lockstep: bool = True, lead_mm: float = 20.0, interface_desc: str = "",
                 vel_limit_radps: float = 300.0, max_following_error_rad: float = math.inf,
                 tpdo_timeout_s: float = 0.25, lost_after_cycles: int = 5,
                 sdo_timeout_s: float = 0.5, sdo_retries: int = 2) -> None:
        if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
            raise CyclicError(f"period_s must be > 0 s, got {period_s!r}")
        period_us = period_s * 1e6
        if abs(period_us - round(period_us)) > 1e-6:
            raise CyclicError(f"period_s must be a whole number of microseconds, got {period_s}")
        if not (math.isfinite(lead_mm) and lead_mm > 0):
            raise CyclicError(f"lead_mm must be > 0 mm, got {lead_mm!r}")
        if lost_after_cycles < 1:
            raise CyclicError(f"lost_after_cycles must be >= 1, got {lost_after_cycles}")
        self.node_id = node_id
        self.period_s = float(period_s)
        self.period_us = int(round(period_us))
        self.lockstep = lockstep
        self.lead_mm = float(lead_mm)
        self.description = f"node {node_id} on {interface_desc or 'the CAN bus'}"
        self._block_cfg = PdffConfig(period_s=self.period_s, vel_limit_radps=vel_limit_radps,
                                     max_following_error_rad=max_following_error_rad)
        self._tpdo_timeout_s = float(tpdo_timeout_s)
        self._lost_after = int(lost_after_cycles)
        self._port = CanPort(bus)
        # lockstep: an emulated drive simulates each SYNC when it reaches it, later on a busy
        # machine; while its heartbeat comes it is alive and behind, not lost (_drive_alive)
        self._sdo = SdoClient(self._port, node_id, timeout=sdo_timeout_s, retries=sdo_retries,
                              busy=self._drive_alive if lockstep else None)
        self._tpdo_q: queue.SimpleQueue = queue.SimpleQueue()
        self._last_hb: float | None = None         # monotonic time of the drive's last heartbeat
        self._hb_period_s = 1.0                    # its producer time (0x1017), read at setup
        self._hb_state: NmtState | None = None
        self._hb_event = threading.Event()
        self._emcy_code = 0
        self._unsubs = [self._port.subscribe(heartbeat_cobid(node_id), self._on_heartbeat),
                        self._port.subscribe(emcy_cobid(node_id), self._on_emcy)]
        self.feed_um_per_rev: float | None = None
        self.feed_source = ""
        self.stats = CycleStats()
        self._saved: dict = {}
        self._tpdo_cobid = tpdo_cobid(_TPDO_N, node_id)
        self._rpdo_cobid = rpdo_cobid(_RPDO_N, node_id)
        self._ready = False
        self._lost = False
        self._closed = False

    # ------------------------------------------------------------------ frames
    def _on_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        self._last_hb = time.monotonic()
        if data:
            try:
                self._hb_state = NmtState(data[0] & 0x7F)
            except ValueError:
                return
            self._hb_event.set()

    def _on_emcy(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 2:
            code = int.from_bytes(data[:2], "little")
            if code:                     # 0x0000 is "error reset / no error"
                self._emcy_code = code

    def _on_tpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 4:
            self._tpdo_q.put((time.perf_counter(), _i32(data)))

    def _send(self, can_id: int, data: bytes) -> None:
        self._port.send(can_id, data)

    def _send_command(self, um_per_s: int) -> None:
        self._send(self._rpdo_cobid, int(um_per_s).to_bytes(4, "little", signed=True))

    # ------------------------------------------------------------------ SDO
    def _read(self, index: int, sub: int, dt: DataType):
        try:
            return self._sdo.read(index, sub, dt)
        except SdoTimeoutError:
            self._lost = True
            raise DriveLost(f"no answer from {self.description} (SDO upload "
                            f"0x{index:04X}:{sub:02X} timed out)") from None
        except SdoAbortError as exc:
            raise SetupError(f"{self.description} refused reading 0x{index:04X}:{sub:02X}: "
                             f"abort 0x{exc.code:08X} ({exc.meaning})") from exc

    def _write(self, index: int, sub: int, value: int, dt: DataType) -> None:
        try:
            self._sdo.write(index, sub, value, dt)
        except SdoTimeoutError:
            self._lost = True
            raise DriveLost(f"no answer from {self.description} (SDO download "
                            f"0x{index:04X}:{sub:02X} timed out)") from None
        except SdoAbortError as exc:
            raise SetupError(f"{self.description} refused 0x{index:04X}:{sub:02X} = {value}: "
                             f"abort 0x{exc.code:08X} ({exc.meaning})") from exc

    # ------------------------------------------------------------------ conversions
    def counts_to_rad(self, counts: int) -> float:
        return counts * (2.0 * math.pi / COUNTS_PER_REV)

    def radps_to_um_per_s(self, radps: float) -> int:
        """The RPDO value for a command in rad/s: rounded, clipped to INTEGER32."""
        v = round(radps * self.feed_um_per_rev / (2.0 * math.pi))
        return I32_MIN if v < I32_MIN else I32_MAX if v > I32_MAX else int(v)

    # ------------------------------------------------------------------ set-up
    def _feed_constant(self) -> None:
        try:
            feed = self._sdo.read(FEED_INDEX, 1, DataType.UNSIGNED32)
            revs = self._sdo.read(FEED_INDEX, 2, DataType.UNSIGNED32)
        except SdoTimeoutError:
            self._lost = True
            raise DriveLost(f"no answer from {self.description} (SDO upload 0x6092 timed "
                            f"out): check node id, interface and bitrate") from None
        except SdoAbortError as exc:
            if exc.code != _ABORT_NO_OBJECT:
                raise SetupError(f"{self.description} refused the feed constant 0x6092: abort "
                                 f"0x{exc.code:08X} ({exc.meaning})") from exc
            self.feed_um_per_rev = self.lead_mm * 1000.0
            self.feed_source = "lead_mm (the drive has no 0x6092)"
            return
        if feed <= 0 or revs <= 0:
            raise SetupError(f"{self.description}: feed constant 0x6092 = {feed} um / {revs} "
                             f"rev is not usable")
        self.feed_um_per_rev = feed / revs
        self.feed_source = "0x6092"

    def _nmt_state(self) -> NmtState:
        """The drive's NMT state, from a heartbeat (producer briefly set to 20 ms)."""
        hb_ms = self._read(0x1017, 0, DataType.UNSIGNED16)
        self._hb_period_s = hb_ms / 1000.0
        self._hb_event.clear()
        self._hb_state = None
        self._write(0x1017, 0, _HB_LOOK_MS, DataType.UNSIGNED16)
        try:
            # the first heartbeat may have been on its way before the write: take a second one
            deadline = time.monotonic() + 1.0
            seen = 0
            while seen < 2 and time.monotonic() < deadline:
                if self._hb_event.wait(max(0.0, deadline - time.monotonic())):
                    self._hb_event.clear()
                    seen += 1
        finally:
            self._write(0x1017, 0, hb_ms, DataType.UNSIGNED16)
        if self._hb_state is None:
            raise SetupError(f"{self.description} sent no heartbeat with 0x1017 = "
                             f"{_HB_LOOK_MS} ms: cannot tell its NMT state")
        return self._hb_state

    def _save_pdo(self, comm: int, mapi: int) -> dict:
        return {"cobid": self._read(comm, 1, DataType.UNSIGNED32),
                "type": self._read(comm, 2, DataType.UNSIGNED8),
                "count": self._read(mapi, 0, DataType.UNSIGNED8),
                "entries": [self._read(mapi, s, DataType.UNSIGNED32) for s in range(1, 9)]}

    def _configure_pdo(self, comm: int, mapi: int, found: dict, entries: list[int],
                       trans_type: int, cobid11: int) -> None:
        """The standard sequence: invalidate, count 0, entries, count, type, validate."""
        rtr = found["cobid"] & (1 << 30)
        self._write(comm, 1, found["cobid"] | PDO_NOT_VALID, DataType.UNSIGNED32)
        self._write(mapi, 0, 0, DataType.UNSIGNED8)
        for s in range(1, 9):
            want = entries[s - 1] if s <= len(entries) else found["entries"][s - 1]
            if want != found["entries"][s - 1] or s <= len(entries):
                self._write(mapi, s, want, DataType.UNSIGNED32)
        self._write(mapi, 0, len(entries), DataType.UNSIGNED8)
        self._write(comm, 2, trans_type, DataType.UNSIGNED8)
        self._write(comm, 1, rtr | cobid11, DataType.UNSIGNED32)

    def _restore_pdo(self, comm: int, mapi: int, found: dict, written: list[int]) -> None:
        self._write(comm, 1, found["cobid"] | PDO_NOT_VALID, DataType.UNSIGNED32)
        self._write(mapi, 0, 0, DataType.UNSIGNED8)
        for s in range(1, 9):
            current = written[s - 1] if s <= len(written) else found["entries"][s - 1]
            if current != found["entries"][s - 1]:
                self._write(mapi, s, found["entries"][s - 1], DataType.UNSIGNED32)
        if found["count"]:
            self._write(mapi, 0, found["count"], DataType.UNSIGNED8)
        self._write(comm, 2, found["type"], DataType.UNSIGNED8)
        self._write(comm, 1, found["cobid"], DataType.UNSIGNED32)

    def _wait_state(self, wanted: str, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            sw = self._read(0x6041, 0, DataType.UNSIGNED16)
            if state_name(sw) == wanted:
                return
            if time.monotonic() > deadline:
                raise SetupError(f"{self.description} did not reach {wanted} (statusword "
                                 f"0x{sw:04X}, {state_name(sw)})")
            time.sleep(0.002)

    def setup(self) -> None:
        """Configure the drive for the cyclic run and enable it in CSV (see the module text)."""
        if self._ready:
            return
        if self._closed:
            raise CyclicError("the runtime is closed")
        self._feed_constant()
        s = self._saved
        s["nmt"] = self._nmt_state()
        s["cycle_us"] = self._read(0x1006, 0, DataType.UNSIGNED32)
        s["mode"] = self._read(0x6060, 0, DataType.INTEGER8)
        self._write(0x1006, 0, self.period_us, DataType.UNSIGNED32)
        s["tpdo"] = self._save_pdo(0x1800 + _TPDO_N - 1, 0x1A00 + _TPDO_N - 1)
        self._configure_pdo(0x1800 + _TPDO_N - 1, 0x1A00 + _TPDO_N - 1, s["tpdo"], [_TPDO_MAP],
                            1, self._tpdo_cobid)
        rp = self._save_pdo(0x1400 + _RPDO_N - 1, 0x1600 + _RPDO_N - 1)
        if rp["cobid"] & PDO_NOT_VALID or rp["type"] != 1 or rp["count"] != 1 \
                or rp["entries"][0] != _RPDO_MAP:
            s["rpdo"] = rp
            self._configure_pdo(0x1400 + _RPDO_N - 1, 0x1600 + _RPDO_N - 1, rp, [_RPDO_MAP], 1,
                                self._rpdo_cobid)
        else:
            self._rpdo_cobid = rp["cobid"] & 0x7FF
        self._unsubs.append(self._port.subscribe(self._tpdo_cobid, self._on_tpdo))
        if s["nmt"] is not NmtState.OPERATIONAL:
            self._send(nmt_cobid(), build_nmt(NmtCommand.START, self.node_id))
        self._write(0x60FF, 0, 0, DataType.INTEGER32)
        self._write(0x6060, 0, MODE_CSV, DataType.INTEGER8)
        if state_name(self._read(0x6041, 0, DataType.UNSIGNED16)) in FAULT_STATES:
            for cw in (0x0000, 0x0080, 0x0000):
                self._write(0x6040, 0, cw, DataType.UNSIGNED16)
        self._write(0x6040, 0, 0x0006, DataType.UNSIGNED16)
        self._wait_state("READY TO SWITCH ON")
        self._write(0x6040, 0, 0x0007, DataType.UNSIGNED16)
        self._wait_state("SWITCHED ON")
        self._write(0x6040, 0, 0x000F, DataType.UNSIGNED16)
        self._wait_state("OPERATION ENABLED")
        shown = self._read(0x6061, 0, DataType.INTEGER8)
        if shown != MODE_CSV:
            raise SetupError(f"{self.description} shows mode {shown} (0x6061), not CSV (9)")
        self._ready = True

    # ------------------------------------------------------------------ cycle
    def _drain(self) -> None:
        while True:
            try:
                self._tpdo_q.get_nowait()
            except queue.Empty:
                return

    def _await_tpdo(self, timeout_s: float):
        try:
            return self._tpdo_q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None

    def _drive_alive(self) -> bool:
        """The drive's heartbeat came within 2.5 producer periods (at least 1 s); False when
        its producer is off (0x1017 = 0): then nothing tells a busy drive from a lost one."""
        last = self._last_hb
        if last is None or self._hb_period_s <= 0:
            return False
        return time.monotonic() - last <= max(1.0, 2.5 * self._hb_period_s)

    def _await_lockstep_tpdo(self):
        """The TPDO answering the SYNC just sent, in lockstep: a drive still simulating is
        waited for while it is alive (see _drive_alive), for at most _BUSY_LIMIT_S; each
        extension is counted in ``stats.busy_waits``."""
        got = self._await_tpdo(self._tpdo_timeout_s)
        start = time.monotonic()
        while got is None and self._drive_alive() and time.monotonic() - start < _BUSY_LIMIT_S:
            self.stats.busy_waits += 1
            got = self._await_tpdo(self._tpdo_timeout_s)
        return got

    def _command_zero(self) -> None:
        """0 by RPDO (replaces a buffered command) and, unless the drive is lost, by SDO."""
        try:
            self._send_command(0)
        except ProtocolError:
            pass
        if not self._lost:
            self._write(0x60FF, 0, 0, DataType.INTEGER32)

    def _require_ready(self) -> None:
        if self._closed:
            raise CyclicError("the runtime is closed")
        if self._lost:
            raise DriveLost(f"lost {self.description} earlier: set up a new runtime")
        if not self._ready:
            raise CyclicError("call setup() (or enter the with block) before run()")

    def run(self, traj: Trajectory, gains: Gains) -> SimResult:
        """Follow ``traj`` (positions relative to where the axis stands now) with ``gains``.

        Returns the SimResult of the run (positions in rad at the motor, sample k taken at the
        SYNC of cycle k); ``stats`` gets the cycle figures. 0 is commanded at the end.
        """
        check_gains(gains)
        if abs(traj.period_s - self.period_s) > 1e-12:
            raise CyclicError(f"trajectory {traj.name} has period {traj.period_s} s, the runtime "
                              f"cycles at {self.period_s} s")
        self._require_ready()
        sw = self._read(0x6041, 0, DataType.UNSIGNED16)
        if state_name(sw) != "OPERATION ENABLED":
            raise SetupError(f"{self.description} is in {state_name(sw)}, not OPERATION ENABLED: "
                             f"teardown() and setup() again")
        self._emcy_code = 0
        n = int(traj.pos_rad.size)
        pos = traj.pos_rad.tolist()
        vel = traj.vel_radps.tolist()
        acc = traj.acc_radps2.tolist()
        act = np.empty(n)
        ucmd = np.empty(n)
        compute = np.empty(n)
        block = PdffController(self._block_cfg)
        bi, bo = block.inp, block.out
        bi.kp, bi.kd, bi.kaff = float(gains.kp_per_s), float(gains.kd), float(gains.kaff_s)
        bi.execute = True
        stats = CycleStats()
        self.stats = stats
        sync_id, sync_data = sync_cobid(), b""
        origin: int | None = None
        last = 0.0
        missing_run = 0
        sat = 0
        t_wall0 = time.perf_counter()
        t_next = t_wall0
        k = 0
        try:
            self._drain()
            for k in range(n):
                if interrupt.requested():          # Ctrl-C: stop here, at a cycle boundary
                    self._command_zero()
                    interrupt.check()
                if self.lockstep:
                    self._drain()
                    self._send(sync_id, sync_data)
                    got = self._await_lockstep_tpdo()
                else:
                    now = time.perf_counter()
                    if t_next > now:
                        time.sleep(t_next - now)
                    self._send(sync_id, sync_data)
                    t_sync = time.perf_counter()
                    t_next += self.period_s
                    # this SYNC's TPDO must come before the next SYNC is due; one that came
                    # before this SYNC answered an earlier one
                    while True:
                        got = self._await_tpdo(max(t_next - time.perf_counter(),
                                                   0.25 * self.period_s))
                        if got is None or got[0] >= t_sync:
                            break
                if got is None:
                    stats.tpdo_missing += 1
                    missing_run += 1
                    if missing_run >= self._lost_after:
                        self._lost = True
                        self._command_zero()
                        raise DriveLost(
                            f"lost {self.description}: no TPDO{_TPDO_N} for {missing_run} "
                            f"cycles in a row (cycle {k})")
                    t_rx = time.perf_counter()
                else:
                    missing_run = 0
                    t_rx, counts = got
                    if origin is None:
                        origin = counts
                    delta = ((counts - origin + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
                    last = self.counts_to_rad(delta)
                if self._emcy_code:
                    code = self._emcy_code
                    self._command_zero()
                    raise DriveFault(code, k, (
                        f"{self.description} reported fault 0x{code:04X} (EMCY) at cycle {k} "
                        f"of {traj.name}: read 0x603F, fix the cause, then set up again"))
                act[k] = last
                bi.cmd_pos = pos[k]
                bi.cmd_vel = vel[k]
                bi.cmd_acc = acc[k]
                bi.act_pos = last
                block.cycle()
                if bo.error:
                    self._command_zero()
                    raise BlockStopped(bo.error_id, k, (
                        f"the PD + feed-forward block stopped {self.description} with "
                        f"{bo.error_id.name} at cycle {k} of {traj.name} (0 commanded)"))
                ucmd[k] = bo.vel_cmd
                sat += bo.saturated
                self._send_command(self.radps_to_um_per_s(bo.vel_cmd))
                t_tx = time.perf_counter()
                compute[k] = t_tx - t_rx
                if not self.lockstep and t_tx > t_next:
                    stats.late_cycles += 1
            k = n
            self._command_zero()
        finally:
            stats.cycles = k
            if k:
                stats.compute_max_s = float(np.max(compute[:k]))
                stats.compute_mean_s = float(np.mean(compute[:k]))
            stats.wall_s = time.perf_counter() - t_wall0
        return SimResult(t_s=np.arange(n) * self.period_s, cmd_pos_rad=traj.pos_rad,
                         act_pos_rad=act, vel_cmd_radps=ucmd, error_rad=traj.pos_rad - act,
                         saturated_cycles=int(sat))

    def idle(self, seconds: float) -> None:
        """Hold command 0 for ``seconds`` (lockstep: that many SYNCs; periodic: wall time)."""
        self._require_ready()
        n = max(0, int(round(seconds / self.period_s)))
        for _ in range(n):
            interrupt.check()
            if self.lockstep:
                self._drain()
                self._send(sync_cobid(), b"")
                if self._await_lockstep_tpdo() is None:
                    self._lost = True
                    raise DriveLost(f"lost {self.description}: no TPDO{_TPDO_N} while idling")
            else:
                self._send(sync_cobid(), b"")
                time.sleep(self.period_s)

    # ------------------------------------------------------------------ teardown
    def teardown(self) -> None:
        """Command 0, shutdown, restore what set-up changed (not possible on a lost drive)."""
        if not self._ready:
            return
        self._ready = False
        if self._lost:
            return
        s = self._saved
        self._saved = {}
        self._command_zero()
        sw = self._read(0x6041, 0, DataType.UNSIGNED16)
        if state_name(sw) not in ("SWITCH ON DISABLED", "READY TO SWITCH ON", *FAULT_STATES):
            self._write(0x6040, 0, 0x0006, DataType.UNSIGNED16)
            self._wait_state("READY TO SWITCH ON")
        self._restore_pdo(0x1800 + _TPDO_N - 1, 0x1A00 + _TPDO_N - 1, s["tpdo"], [_TPDO_MAP])
        if "rpdo" in s:
            self._restore_pdo(0x1400 + _RPDO_N - 1, 0x1600 + _RPDO_N - 1, s["rpdo"], [_RPDO_MAP])
        if s["mode"] != MODE_CSV:
            self._write(0x6060, 0, s["mode"], DataType.INTEGER8)
        self._write(0x1006, 0, s["cycle_us"], DataType.UNSIGNED32)
        if s["nmt"] is NmtState.PRE_OPERATIONAL:
            self._send(nmt_cobid(), build_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, self.node_id))
        elif s["nmt"] is NmtState.STOPPED:
            self._send(nmt_cobid(), build_nmt(NmtCommand.STOP, self.node_id))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for unsub in self._unsubs:
            unsub()
        self._sdo.close()
        self._port.close()

    def __enter__(self) -> "CyclicCsvRuntime":
        try:
            self.setup()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.teardown()
        finally:
            self.close()
