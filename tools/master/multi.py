"""The multi-axis cyclic CSP master: N nodes streamed at one SYNC.

``MultiCspMaster(bus, node_ids, period_s=0.002, lockstep=True)``: each cycle one SYNC; each node
answers with its TPDO1 (0x6064 motor position and, when ``arm_scale`` is set, 0x2F50 the arm
scale, both INTEGER32) and gets one RPDO1 (0x607A target position, INTEGER32), applied by the
drive at the next SYNC. Set-up (``setup()``): per node 0x1006 = period, RPDO1/TPDO1 mapped by the
standard reconfiguration (COB-ID invalid, count 0, entries, count, type 1, COB-ID valid), 0x6060
= 8 (CSP), NMT start, controlword 6, 7, 15 and the statusword checked for OPERATION ENABLED.
``teardown()``: controlword 6 (READY TO SWITCH ON), NMT pre-operational.

Timing:

=========  ================================================================================
lockstep   (an emulator in sync timing) send SYNC, wait for every node's TPDO answering it
           (up to ``tpdo_timeout_s``, 5 s: an emulator on a loaded host or in the slow VM can
           take a second for a period), compute, send the RPDOs, next SYNC: reproducible, as fast
           as the bus and the drives.
periodic   (vcan, a real bus) SYNC on the wall clock every ``period_s`` (a fixed schedule, no
           drift); the TPDOs are awaited until ``tpdo_deadline_frac`` of the period; a node's
           TPDO missing then is counted lost (its last sample is reused), one arriving later is
           counted late and dropped; RPDOs leaving after the next SYNC was due are counted late.
=========  ================================================================================

``run(n_cycles, step)``: ``step(k, samples) -> targets``; samples and targets are per node in
``node_ids`` order, samples as (motor_counts, arm_counts or None). ``stats`` holds the counts
and the SYNC rate reached.
"""

from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass

import can

from protocol.canbus import CanPort
from protocol.cia402 import OpMode
from protocol.cobid import check_node_id, rpdo_cobid, sync_cobid, tpdo_cobid
from protocol.errors import NodeIdError, SdoAbortError, SdoTimeoutError
from protocol.machine import ARM_POSITION_INDEX
from protocol.nmt import NmtCommand, build_nmt
from protocol.od import DataType
from protocol.pdo import PDO_NOT_VALID, mapping_value
from protocol.sdo import SdoClient
from tools.errors import ToolsError

__all__ = ["MultiCspMaster", "MultiStats", "MultiMasterError", "ScaraBusTransport"]

U8, U16, U32, I8 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32, DataType.INTEGER8


class MultiMasterError(ToolsError):
    """A node refused the set-up, stopped answering, or a bad argument."""


@dataclass
class MultiStats:
    cycles: int = 0
    syncs: int = 0
    tpdo_received: int = 0
    tpdo_lost: int = 0
    tpdo_late: int = 0
    rpdo_late: int = 0
    wall_s: float = 0.0

    @property
    def sync_rate_hz(self) -> float:
        return self.syncs / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self) -> dict:
        return {"cycles": self.cycles, "syncs": self.syncs, "tpdo_received": self.tpdo_received,
                "tpdo_lost": self.tpdo_lost, "tpdo_late": self.tpdo_late,
                "rpdo_late": self.rpdo_late, "wall_s": self.wall_s,
                "sync_rate_hz": self.sync_rate_hz}


class MultiCspMaster:
    def __init__(self, bus: can.BusABC, node_ids, period_s: float = 0.002, *,
                 lockstep: bool = True, arm_scale: bool = True, tpdo_timeout_s: float = 5.0,
                 tpdo_deadline_frac: float = 0.8, sdo_timeout_s: float = 0.5,
                 lost_after_cycles: int = 3, interface_desc: str = "") -> None:
        try:
            self.node_ids = tuple(check_node_id(n) for n in node_ids)
        except NodeIdError as exc:
            raise MultiMasterError(str(exc)) from None
        if not self.node_ids or len(set(self.node_ids)) != len(self.node_ids):
            raise MultiMasterError(f"node ids must be distinct and at least one: {node_ids}")
        if not (math.isfinite(period_s) and 250e-6 <= period_s <= 0.1):
            raise MultiMasterError(f"period_s must be 0.25..100 ms, got {period_s}")
        if not 0.1 <= tpdo_deadline_frac < 1.0:
            raise MultiMasterError("tpdo_deadline_frac must be in [0.1, 1)")
        self.period_s = float(period_s)
        self.period_us = int(round(period_s * 1e6))
        self.lockstep = lockstep
        self.arm_scale = arm_scale
        self.description = interface_desc or "the CAN bus"
        self._tpdo_timeout_s = tpdo_timeout_s
        self._deadline = tpdo_deadline_frac
        self._lost_after = lost_after_cycles
        self._port = CanPort(bus)
        self._sdo = {n: SdoClient(self._port, n, timeout=sdo_timeout_s) for n in self.node_ids}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._index = {tpdo_cobid(1, n): i for i, n in enumerate(self.node_ids)}
        self._unsubs = [self._port.subscribe(cid, self._on_tpdo) for cid in self._index]
        self._last: list = [None] * len(self.node_ids)
        self.stats = MultiStats()
        self._ready = False

    def _on_tpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 4:
            motor = int.from_bytes(data[:4], "little", signed=True)
            arm = int.from_bytes(data[4:8], "little", signed=True) if len(data) >= 8 else None
            self._q.put((time.perf_counter(), self._index[can_id], motor, arm))

    # ------------------------------------------------------------------ set-up
    def _write(self, node: int, index: int, sub: int, value: int, dt: DataType) -> None:
        try:
            self._sdo[node].write(index, sub, value, dt)
        except SdoTimeoutError:
            raise MultiMasterError(f"no answer from node {node} on {self.description} "
                                   f"(SDO 0x{index:04X}:{sub:02X})") from None
        except SdoAbortError as exc:
            raise MultiMasterError(f"node {node} refused 0x{index:04X}:{sub:02X} = {value}: "
                                   f"abort 0x{exc.code:08X} ({exc.meaning})") from None

    def _read(self, node: int, index: int, sub: int, dt: DataType) -> int:
        try:
            return self._sdo[node].read(index, sub, dt)
        except SdoTimeoutError:
            raise MultiMasterError(f"no answer from node {node} on {self.description} "
                                   f"(SDO 0x{index:04X}:{sub:02X})") from None
        except SdoAbortError as exc:
            raise MultiMasterError(f"node {node} refused reading 0x{index:04X}:{sub:02X}: "
                                   f"abort 0x{exc.code:08X} ({exc.meaning})") from None

    def _map(self, node: int, comm: int, mapi: int, cobid: int, entries) -> None:
        self._write(node, comm, 1, PDO_NOT_VALID | cobid, U32)
        self._write(node, mapi, 0, 0, U8)
        for s, (index, sub, bits) in enumerate(entries, 1):
            self._write(node, mapi, s, mapping_value(index, sub, bits), U32)
        self._write(node, mapi, 0, len(entries), U8)
        self._write(node, comm, 2, 1, U8)
        self._write(node, comm, 1, cobid, U32)

    def setup(self) -> None:
        for n in self.node_ids:
            self._write(n, 0x1006, 0, self.period_us, U32)
            self._map(n, 0x1400, 0x1600, rpdo_cobid(1, n), [(0x607A, 0, 32)])
            tx = [(0x6064, 0, 32)] + ([(ARM_POSITION_INDEX, 0, 32)] if self.arm_scale else [])
            self._map(n, 0x1800, 0x1A00, tpdo_cobid(1, n), tx)
            self._write(n, 0x6060, 0, int(OpMode.CSP), I8)
            self._port.send(0, build_nmt(NmtCommand.START, n))
        for n in self.node_ids:
            pos = self._read(n, 0x6064, 0, DataType.INTEGER32)
            self._write(n, 0x607A, 0, pos, DataType.INTEGER32)
            for cw in (6, 7, 15):
                self._write(n, 0x6040, 0, cw, U16)
            sw = self._read(n, 0x6041, 0, U16)
            if sw & 0x6F != 0x27:
                raise MultiMasterError(f"node {n} did not reach OPERATION ENABLED "
                                       f"(statusword 0x{sw:04X})")
            self._last[self.node_ids.index(n)] = (pos, None)
        self._ready = True

    def teardown(self) -> None:
        if not self._ready:
            return
        self._ready = False
        for n in self.node_ids:
            try:
                self._write(n, 0x6040, 0, 6, U16)
            except MultiMasterError:
                pass
            self._port.send(0, build_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, n))

    def close(self) -> None:
        self.teardown()
        for u in self._unsubs:
            u()
        self._port.close()

    def __enter__(self) -> "MultiCspMaster":
        self.setup()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the cycle
    def _drain_late(self) -> None:
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                return
            self.stats.tpdo_late += 1

    def _collect(self, deadline: float, lockstep: bool) -> list:
        got = [None] * len(self.node_ids)
        missing = len(got)
        while missing:
            timeout = deadline - time.perf_counter()
            if timeout <= 0:
                break
            try:
                _, i, motor, arm = self._q.get(timeout=timeout)
            except queue.Empty:
                break
            if got[i] is None:
                missing -= 1
            got[i] = (motor, arm)
        out = []
        for i, g in enumerate(got):
            if g is None:
                self.stats.tpdo_lost += 1
                out.append(self._last[i])
            else:
                self.stats.tpdo_received += 1
                self._last[i] = g
                out.append(g)
        if lockstep and missing == len(got):
            self._silent += 1
        else:
            self._silent = 0
        return out

    def send_targets(self, targets) -> None:
        for n, t in zip(self.node_ids, targets):
            v = int(round(t))
            v = max(-(1 << 31), min((1 << 31) - 1, v))
            self._port.send(rpdo_cobid(1, n), v.to_bytes(4, "little", signed=True))

    def begin(self) -> None:
        """Start the cycle clock (``run`` does it; call before ``sync_once`` by hand)."""
        if not self._ready:
            raise MultiMasterError("setup() first")
        self._silent = 0
        self._k = 0
        self._start = time.perf_counter()

    def sync_once(self) -> list:
        """One SYNC (on the schedule in periodic timing) and the TPDOs answering it."""
        T = self.period_s
        k = self._k
        if self.lockstep:
            self._port.send(sync_cobid(), b"")
            self.stats.syncs += 1
            samples = self._collect(time.perf_counter() + self._tpdo_timeout_s, True)
            if self._silent >= self._lost_after:
                raise MultiMasterError(f"no TPDO from any node on {self.description} for "
                                       f"{self._lost_after} cycles")
        else:
            due = self._start + k * T
            if k and time.perf_counter() > due:
                self.stats.rpdo_late += 1        # the last cycle's RPDOs left after this SYNC was due
            while True:
                now = time.perf_counter()
                if now >= due:
                    break
                if due - now > 0.0007:
                    time.sleep(min(due - now - 0.0005, 0.001))
            self._drain_late()
            self._port.send(sync_cobid(), b"")
            self.stats.syncs += 1
            samples = self._collect(due + self._deadline * T, False)
        self._k = k + 1
        self.stats.cycles += 1
        self.stats.wall_s = time.perf_counter() - self._start
        return samples

    def run(self, n_cycles: int, step) -> MultiStats:
        """``n_cycles`` cycles of SYNC, TPDOs, ``step(k, samples) -> targets``, RPDOs."""
        if n_cycles < 0:
            raise MultiMasterError("n_cycles must be >= 0")
        self.begin()
        for k in range(n_cycles):
            samples = self.sync_once()
            self.send_targets(step(k, samples))
        return self.stats


class ScaraBusTransport:
    """The SCARA experiment's transport over the bus (``tools.emulated.scara_run``): each
    ``sample()`` is one SYNC of ``master``, ``send(u)`` the RPDOs; angles in rad on the arm
    side through ``motor_counts_per_rad`` / ``arm_counts_per_rad`` per joint. The drives apply
    an RPDO at the next SYNC and reach it a period later: the set-point lead is 2 cycles."""

    lead_cycles = 2

    def __init__(self, master: MultiCspMaster, motor_counts_per_rad, arm_counts_per_rad):
        self.master = master
        self.kc = tuple(motor_counts_per_rad)
        self.ka = tuple(arm_counts_per_rad)
        master.begin()

    def sample(self):
        s = self.master.sync_once()
        motor = tuple(s[j][0] / self.kc[j] for j in range(len(s)))
        arm = tuple((s[j][1] if s[j][1] is not None else 0) / self.ka[j] for j in range(len(s)))
        return motor, arm

    def send(self, u) -> None:
        self.master.send_targets([u[j] * self.kc[j] for j in range(len(u))])
