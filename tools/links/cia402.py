"""DriveLink for any CiA 402 drive described by a profile with a master-side data path (issue 15).

The drive needs only the standard objects, PDOs, SYNC, heartbeat and its gains; the link does
what the native drive's log and test-run programs do, from the master's side, so the session
loop (tools.session.loop) runs unchanged:

- **motion**: the paper's programs (``constant``: stroke at speed1 and back; ``variable``:
  speed1/speed2 plateaus on the same stroke, each speed change a ramp centred on its section
  boundary; ``steps``: point-to-point) as profile-position moves (0x607A, 0x6081, 0x6083,
  0x6084, controlword bits 4 and 5, set-point acknowledge in statusword bit 12), from where
  the axis stands when the program starts; the dwell starts when the demand has arrived;
- **sampling**: the profile's TPDOs (type 1: at every SYNC) give demand and actual position
  and velocity, actual torque and the statusword of each SYNC period; every
  ``record_ms / sync_period_ms`` periods make one record of ``protocol.vendor.LOG_DTYPE``,
  as the drive's log has it: positions, velocities and statusword sampled at the record's end,
  the actual torque averaged over its periods, the commanded torque the mean of what the
  demand's acceleration needs with the inertia setting (rotor inertia x (1 + ratio)), the
  following error demand - actual;
- **lost samples**: a SYNC period whose TPDOs do not all come is lost; a record with a lost
  period is not made (its sequence number is skipped, so the session counts it in
  ``lost_records``) and never fed as data; ``lost_samples`` counts the periods. In lockstep a
  period is judged after an SDO read of the statusword has come back (the drive handles
  frames in order, so its TPDOs came before that answer or not at all);
- **apply**: by the profile's staging object, or at standstill: halt (controlword bit 8),
  wait for the demand to stop, switch the power stage off (disable operation), write every
  value, read every value back, enable again and resume the interrupted move. The parameter
  set counter of the records is the link's own (one per applied set);
- **limits**: 0x6072 and 0x607D (relative to the start position) from the profile, set at
  connect and restored at close; a program whose travel leaves 0x607D is refused before the
  first move; 0x1006 and the TPDOs are restored too;
- **safety**: the drive's heartbeat consumer watches the master (CanopenLink); when no TPDO
  comes for ``LOST_AFTER_PERIODS`` periods in a row the link sends quick stop and raises
  DriveLost; ``disable`` halts a moving axis before it switches the power stage off.

Time: in lockstep (an emulator in sync timing) every SYNC is sent after the previous period's
TPDOs came, so a run is reproducible; otherwise SYNC goes out on the wall clock every period.
"""

from __future__ import annotations

import math
import queue
import time

import can
import numpy as np

from protocol.cobid import nmt_cobid, sync_cobid, tpdo_cobid
from protocol.errors import ProtocolError, SdoAbortError
from protocol.od import DataType
from protocol.pdo import PDO_NOT_VALID, mapping_value
from protocol.vendor import LOG_DTYPE
from tools import interrupt
from tools.links.base import ApplyError, DriveLost, FastLook, LinkError, state_name
from tools.links.canopen import _DT, CanopenLink
from tools.profiles.master import SAMPLE_OBJECTS, MasterPath
from tools.profiles.profile import DriveProfile

MODE_PP = 1
CW_ENABLE = 0x000F
CW_SETPOINT = 0x0010 | 0x0020          # new set-point, change immediately
CW_HALT = 0x0100
SW_SETPOINT_ACK = 1 << 12
LOST_AFTER_PERIODS = 20                # no TPDO for this many SYNC periods: drive lost
LOCKSTEP_FENCE_S = 0.02                # lockstep: wait this long before the SDO fence
RECORD_CAPACITY = 20000                # records held (2000 s at 100 ms)
STOP_LIMIT_S = 30.0                    # drive time a halt may take before it is an error
_ABORT_NO_OBJECT = 0x06020000


def _variable_sections(stroke: float, v1: float, v2: float) -> list[tuple[float, float]]:
    """The paper's 400/600 mm/s plateaus: sections at 0, 22, 42, 62, 82 % of the stroke."""
    starts = (0.0, 0.22, 0.42, 0.62, 0.82)
    return [(f * stroke, v) for f, v in zip(starts, (v1, v2, v1, v2, v1))]


def program_plan(name: str, mp: MasterPath) -> list[tuple]:
    """One period of a program: ("move", target_mm, speed_mm_s, changes) and ("dwell", s);
    ``changes``: [(position_mm, direction, new_speed)]: when the demand passes position_mm
    moving in direction, the same target is sent again with new_speed (positions relative
    to the start)."""
    m = mp.motion
    dwell = ("dwell", m.dwell_ms / 1000.0)
    if name == "constant":
        return [("move", m.stroke_mm, m.speed1_mm_s, []), dwell,
                ("move", 0.0, m.speed1_mm_s, []), dwell]
    if name == "steps":
        return [("move", m.step_mm, m.speed1_mm_s, []), dwell,
                ("move", 0.0, m.speed1_mm_s, []), dwell]
    if name == "variable":
        secs = _variable_sections(m.stroke_mm, m.speed1_mm_s, m.speed2_mm_s)
        fwd, back = [], []
        for (_, v_prev), (b, v_next) in zip(secs, secs[1:]):
            d = abs(v_next ** 2 - v_prev ** 2) / (2.0 * m.accel_mm_s2)
            fwd.append((b - d / 2.0, 1, v_next))
            back.append((b + d / 2.0, -1, v_prev))
        back.reverse()
        return [("move", m.stroke_mm, secs[0][1], fwd), dwell,
                ("move", 0.0, secs[-1][1], back), dwell]
    raise LinkError(f"no master program {name!r} (known: constant, variable, steps)")


def program_travel(name: str, mp: MasterPath) -> tuple[float, float]:
    """(lowest, highest) position of a program relative to its start [mm]."""
    return (0.0, mp.motion.step_mm if name == "steps" else mp.motion.stroke_mm)


class Cia402Link(CanopenLink):
    """A CiA 402 drive with no log of its own; see the module docstring."""

    def __init__(self, bus: can.BusABC, node_id: int, profile: DriveProfile, **kwargs) -> None:
        if profile.master is None:
            raise LinkError(f"profile {profile.path} has no [motion] table: it is for a drive "
                            "with its own log (use CanopenLink)")
        super().__init__(bus, node_id, profile, **kwargs)
        # lockstep: how long the TPDOs of a SYNC may take before the SDO fence is sent (a
        # fence costs a round trip; a slow drive, given a long SDO timeout, gets longer)
        self._fence_s = max(LOCKSTEP_FENCE_S, kwargs.get("sdo_timeout_s", 0.5) / 25.0)
        self.mp: MasterPath = profile.master
        s = self.mp.sampling
        self.sync_period_s = s.sync_period_ms / 1000.0
        self._per_record = s.syncs_per_record
        self._tpdo_ids = [tpdo_cobid(n, node_id) if n <= 4 else None for n, _ in s.tpdo]
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._unsub_tpdo: list = []
        # records: a ring by sequence number (None = lost)
        self._ring: list = [None] * RECORD_CAPACITY
        self._next_seq = 0
        self._oldest = 0
        self._counter = 0
        self._period_vals: list[dict] = []   # the samples of the record being built
        self._boundary: dict | None = None   # the last sample of the previous record
        self._period_lost = False
        self._syncs = 0
        self._missing_run = 0
        self.lost_samples = 0
        self.lost_records = 0
        self.tpdo_frames = 0
        self._last: dict | None = None       # the latest complete sample
        self._saved: dict = {}
        self._lead_mm = 0.0
        self._inertia_pct = 0.0
        self._origin_mm = 0.0
        self._start_mm = 0.0
        self._program: str | None = None
        self._plan: list[tuple] = []
        self._step = 0
        self._step_state = "idle"            # idle | moving | dwell
        self._dwell_left = 0
        self._move_t0 = 0
        self._changes: list = []
        self._set_speed = 0.0
        self._set_target_mm = 0.0
        self._connected = False
        self._cobs: list[int] = []
        self._ids: set[int] = set()
        self._record_counter = 0
        self._t_sync = 0.0
        self._hold = False
        self._sample_ok = False
        self._look: list | None = None       # the samples of a fast look going on

    # -- units ---------------------------------------------------------------------------
    def _pos_mm(self, raw: int) -> float:
        return raw * self.mp.units.position_mm

    def _pos_raw(self, mm: float) -> int:
        return int(round(mm / self.mp.units.position_mm))

    # -- connect: check, configure, limits -----------------------------------------------
    def required_objects(self) -> list[tuple[int, int, str, str]]:
        """(index, sub, type, what) of every object this profile uses on the drive."""
        req = [(0x6040, 0, "UNSIGNED16", "controlword"), (0x6041, 0, "UNSIGNED16", "statusword"),
               (0x6060, 0, "INTEGER8", "modes of operation"),
               (0x6061, 0, "INTEGER8", "modes of operation display"),
               (0x607A, 0, "INTEGER32", "target position"),
               (0x6081, 0, "UNSIGNED32", "profile velocity"),
               (0x6083, 0, "UNSIGNED32", "profile acceleration"),
               (0x6084, 0, "UNSIGNED32", "profile deceleration"),
               (0x1006, 0, "UNSIGNED32", "communication cycle period"),
               (0x1016, 1, "UNSIGNED32", "consumer heartbeat time"),
               (0x1017, 0, "UNSIGNED16", "producer heartbeat time")]
        for o, (t, _, what) in SAMPLE_OBJECTS.items():
            if any(o in objs for _, objs in self.mp.sampling.tpdo):
                req.append((o, 0, t, what))
        for n, _ in self.mp.sampling.tpdo:
            req.append((0x1800 + n - 1, 1, "UNSIGNED32", f"TPDO{n} COB-ID"))
            req.append((0x1A00 + n - 1, 0, "UNSIGNED8", f"TPDO{n} mapping"))
        lim = self.mp.limits
        if lim.max_torque_pct is not None:
            req.append((0x6072, 0, "UNSIGNED16", "max torque"))
        if lim.travel_min_mm is not None:
            req.append((0x607D, 1, "INTEGER32", "software position limit (min)"))
            req.append((0x607D, 2, "INTEGER32", "software position limit (max)"))
        if self.mp.units.lead_mm is None:
            req.append((0x6092, 1, "UNSIGNED32", "feed constant"))
            req.append((0x6092, 2, "UNSIGNED32", "feed constant (shaft revolutions)"))
        if self.mp.apply_method == "staging":
            st = self.profile.staging
            for k in ("stage_subindex", "counter_subindex"):
                req.append((st["index"], st[k], "UNSIGNED8" if k == "stage_subindex"
                            else "UNSIGNED16", "parameter staging"))
        for name, pm in self.profile.params.items():
            req.append((pm.index, pm.subindex, pm.type, f"parameter {name}"))
        return req

    def check_objects(self) -> list[tuple[int, int, str, object]]:
        """Read every object the profile uses: (index, sub, what, value or the abort)."""
        out = []
        for index, sub, t, what in self.required_objects():
            try:
                value = self._read(index, sub, _DT[t])
            except SdoAbortError as exc:
                value = exc
            out.append((index, sub, what, value))
        return out

    def connect(self):
        ident = super().connect()
        for index, sub, what, value in self.check_objects():
            if isinstance(value, SdoAbortError):
                raise LinkError(
                    f"{self.description} lacks object 0x{index:04X}:{sub:02X} ({what}) that "
                    f"profile {self.profile.path} names: abort 0x{value.code:08X} "
                    f"({value.meaning})")
        self._setup()
        self._connected = True
        return ident

    def _setup(self) -> None:
        mp, s = self.mp, self._saved
        u = mp.units
        if u.lead_mm is not None:
            self._lead_mm = u.lead_mm
        else:
            feed = self._read(0x6092, 1, DataType.UNSIGNED32)
            revs = self._read(0x6092, 2, DataType.UNSIGNED32)
            if feed <= 0 or revs <= 0:
                raise LinkError(f"{self.description}: feed constant 0x6092 = {feed}/{revs} is "
                                "not usable: give units.lead_mm in the profile")
            self._lead_mm = self._pos_mm(feed) / revs
        self._inertia_pct = self.profile.params["inertia_ratio_pct"].to_eng(
            self.read_raw(self.profile.params["inertia_ratio_pct"]))
        s["mode"] = self._read(0x6060, 0, DataType.INTEGER8)
        s["cycle_us"] = self._read(0x1006, 0, DataType.UNSIGNED32)
        self._write(0x1006, 0, int(mp.sampling.sync_period_ms * 1000), DataType.UNSIGNED32)
        self._cycle_s = self.sync_period_s
        self._start_mm = self._pos_mm(self._read(0x6064, 0, DataType.INTEGER32))
        lim = mp.limits
        if lim.max_torque_pct is not None:
            s["max_torque"] = self._read(0x6072, 0, DataType.UNSIGNED16)
            self._write(0x6072, 0, int(round(lim.max_torque_pct / u.torque_pct)),
                        DataType.UNSIGNED16)
        if lim.travel_min_mm is not None:
            s["limits"] = (self._read(0x607D, 1, DataType.INTEGER32),
                           self._read(0x607D, 2, DataType.INTEGER32))
            self._write(0x607D, 1, self._pos_raw(self._start_mm + lim.travel_min_mm),
                        DataType.INTEGER32)
            self._write(0x607D, 2, self._pos_raw(self._start_mm + lim.travel_max_mm),
                        DataType.INTEGER32)
        s["tpdo"] = []
        for (n, objs), cobid in zip(mp.sampling.tpdo, self._tpdo_ids):
            comm, mapi = 0x1800 + n - 1, 0x1A00 + n - 1
            found = {"cobid": self._read(comm, 1, DataType.UNSIGNED32),
                     "type": self._read(comm, 2, DataType.UNSIGNED8),
                     "count": self._read(mapi, 0, DataType.UNSIGNED8)}
            found["entries"] = [self._read(mapi, k, DataType.UNSIGNED32)
                                for k in range(1, found["count"] + 1)]
            s["tpdo"].append((n, found))
            cob11 = cobid if cobid is not None else found["cobid"] & 0x7FF
            entries = [mapping_value(o, 0, SAMPLE_OBJECTS[o][1]) for o in objs]
            self._map_pdo(comm, mapi, found["cobid"], entries, 1, cob11)
            self._unsub_tpdo.append(self._port.subscribe(cob11, self._on_tpdo))
            self._cobs.append(cob11)
        self._ids = set(self._cobs)
        self._write(0x6083, 0, int(round(mp.motion.accel_mm_s2 / u.acceleration_mm_s2)),
                    DataType.UNSIGNED32)
        self._write(0x6084, 0, int(round(mp.motion.accel_mm_s2 / u.acceleration_mm_s2)),
                    DataType.UNSIGNED32)
        self._send(nmt_cobid(), bytes([0x01, self.node_id]))   # PDOs need OPERATIONAL

    def _map_pdo(self, comm: int, mapi: int, cobid: int, entries: list[int], trans: int,
                 cob11: int) -> None:
        """CiA 301's sequence: invalidate, count 0, entries, count, type, validate."""
        self._write(comm, 1, cobid | PDO_NOT_VALID, DataType.UNSIGNED32)
        self._write(mapi, 0, 0, DataType.UNSIGNED8)
        for k, e in enumerate(entries, start=1):
            self._write(mapi, k, e, DataType.UNSIGNED32)
        self._write(mapi, 0, len(entries), DataType.UNSIGNED8)
        self._write(comm, 2, trans, DataType.UNSIGNED8)
        self._write(comm, 1, (cobid & (1 << 30)) | cob11, DataType.UNSIGNED32)

    def _teardown(self) -> None:
        """Restore what _setup changed (TPDOs, 0x1006, 0x6072, 0x607D, the mode)."""
        s = self._saved
        for n, found in s.get("tpdo", []):
            comm, mapi = 0x1800 + n - 1, 0x1A00 + n - 1
            self._map_pdo(comm, mapi, found["cobid"], found["entries"], found["type"],
                          found["cobid"] & 0x7FF)
            if found["cobid"] & PDO_NOT_VALID:
                self._write(comm, 1, found["cobid"], DataType.UNSIGNED32)
        if "limits" in s:
            self._write(0x607D, 1, s["limits"][0], DataType.INTEGER32)
            self._write(0x607D, 2, s["limits"][1], DataType.INTEGER32)
        if "max_torque" in s:
            self._write(0x6072, 0, s["max_torque"], DataType.UNSIGNED16)
        if "cycle_us" in s:
            self._write(0x1006, 0, s["cycle_us"], DataType.UNSIGNED32)
        if "mode" in s:
            self._write(0x6060, 0, s["mode"], DataType.INTEGER8)
        self._saved = {}

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._connected:
                self._connected = False
                self._teardown()
        except (LinkError, ProtocolError):
            pass      # the drive is gone: its heartbeat consumer has stopped it
        finally:
            for unsub in self._unsub_tpdo:
                unsub()
            super().close()

    def store(self) -> None:
        """Write 0x1010:01 "save" (only when the profile says store = true)."""
        self._write(0x1010, 1, 0x65766173, DataType.UNSIGNED32)

    # -- sampling ------------------------------------------------------------------------
    def _on_tpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        self._q.put((can_id, bytes(data)))

    def _decode(self, frames: dict[int, bytes]) -> dict:
        vals = {}
        for (n, objs), cobid in zip(self.mp.sampling.tpdo, self._cobs):
            data, off = frames[cobid], 0
            for o in objs:
                t, bits, _ = SAMPLE_OBJECTS[o]
                size = bits // 8
                vals[o] = int.from_bytes(data[off:off + size], "little",
                                         signed=t.startswith("INTEGER"))
                off += size
        return vals

    def _collect(self, t_next: float | None) -> dict | None:
        """The TPDOs of the SYNC just sent, or None when one did not come (see module doc)."""
        frames: dict[int, bytes] = {}
        want = self._ids
        fenced = False
        while len(frames) < len(want):
            if self._lockstep:
                timeout = self._fence_s if not fenced else 0.0
            else:
                timeout = max(0.0, t_next - time.monotonic()) if t_next else 0.0
            try:
                cobid, data = self._q.get(timeout=timeout) if timeout > 0 else \
                    self._q.get_nowait()
            except queue.Empty:
                if self._lockstep and not fenced:
                    self._read(0x6041, 0, DataType.UNSIGNED16)   # the fence (in-order drive)
                    fenced = True
                    continue
                break
            if cobid in want:
                frames[cobid] = data
                self.tpdo_frames += 1
        if len(frames) < len(want):
            return None
        return self._decode(frames)

    def _sync_once(self) -> None:
        """One SYNC period: the motion step, SYNC, the sample, maybe a record."""
        if not self._hold:
            self._motion_step()
        t_next = None
        if not self._lockstep:      # SYNC on the wall clock: a fixed schedule, no drift
            now = time.monotonic()
            if self._t_sync > now:
                time.sleep(self._t_sync - now)
            elif now - self._t_sync > self.sync_period_s and self._syncs:
                # late by a period or more (the master was busy): those SYNC periods were not
                # sampled, so the record being built is lost; the schedule restarts, no burst
                self.lost_samples += int((now - self._t_sync) / self.sync_period_s)
                self._period_lost = True
                self._t_sync = now
            elif not self._syncs:
                self._t_sync = now
            self._t_sync += self.sync_period_s
            t_next = self._t_sync
        self._send(sync_cobid(), b"")
        self._syncs += 1
        sample = self._collect(t_next)
        self._sample_ok = sample is not None
        if self._look is not None:
            self._look.append(sample)
        if sample is None:
            self.lost_samples += 1
            self._missing_run += 1
            self._period_lost = True
            # lockstep: each missing period was fenced, so 20 in a row is a drive that answers
            # SDO but samples nothing; on the wall clock, also as long as the heartbeat
            # consumer's timeout (a busy machine may hold frames back for a while)
            need = LOST_AFTER_PERIODS if self._lockstep else max(
                LOST_AFTER_PERIODS, int(math.ceil(self._consumer_timeout_s / self.sync_period_s)))
            if self._missing_run >= need:
                self._quick_stop()
                raise DriveLost(f"lost {self.description}: no TPDOs for {self._missing_run} "
                                f"SYNC periods in a row")
        else:
            self._missing_run = 0
            self._last = sample
            if self._syncs == 1:
                self._boundary = sample      # the grid's start: the first record's boundary
            else:
                self._period_vals.append(sample)
        # the TPDOs answering SYNC k show the state at SYNC k - 1 (CiA 301: sampled at the
        # SYNC, sent after it): sample k - 1 ends a record when it is on the record grid
        if self._syncs > 1 and (self._syncs - 1) % self._per_record == 0:
            self._close_record()
            self._record_counter = self._counter     # the set the next record starts under

    def _close_record(self) -> None:
        seq = self._next_seq
        self._next_seq += 1
        vals, self._period_vals = self._period_vals, []
        boundary = self._boundary
        complete = not self._period_lost and len(vals) == self._per_record
        self._period_lost = False
        # the next record starts where this one ends: at this SYNC's sample, if it came
        self._boundary = vals[-1] if self._sample_ok and vals else None
        if not complete or boundary is None:
            self._ring[seq % RECORD_CAPACITY] = None
            self.lost_records += 1
            self._advance_oldest()
            return
        u = self.mp.units
        end = vals[-1]
        t_rec = self._per_record * self.sync_period_s
        acc = (end[0x606B] - boundary[0x606B]) * u.velocity_mm_s / t_rec    # mm/s^2
        jset = self.mp.rotor_inertia_kgm2 * (1.0 + self._inertia_pct / 100.0)
        cmd_trq = jset * (2.0 * math.pi / self._lead_mm) * acc / self.profile.rated_torque_nm \
            * 100.0
        act_trq = sum(v[0x6077] for v in vals) / len(vals) * u.torque_pct
        rec = np.zeros(1, dtype=LOG_DTYPE)[0]
        rec["seq"] = seq
        rec["t_ms"] = int(round((self._syncs - 1) * self.sync_period_s * 1000.0)) & 0xFFFFFFFF
        rec["cmd_vel"] = end[0x606B] * u.velocity_mm_s
        rec["act_vel"] = end[0x606C] * u.velocity_mm_s
        rec["cmd_pos"] = end[0x6062] * u.position_mm
        rec["act_pos"] = end[0x6064] * u.position_mm
        rec["cmd_trq"] = cmd_trq
        rec["act_trq"] = act_trq
        rec["following_error"] = (end[0x6062] - end[0x6064]) * u.position_mm
        rec["statusword"] = end[0x6041]
        rec["param_set"] = self._record_counter & 0xFFFF
        self._ring[seq % RECORD_CAPACITY] = rec
        self._advance_oldest()

    def _advance_oldest(self) -> None:
        self._oldest = max(self._oldest, self._next_seq - RECORD_CAPACITY)

    # -- the log the session reads --------------------------------------------------------
    def set_log_chunk(self, count: int) -> None:
        pass

    def log_bounds(self) -> tuple[int, int]:
        return (self._oldest, self._next_seq - 1) if self._next_seq else (0, -1)

    def read_log(self, from_seq: int, max_count: int) -> np.ndarray:
        """The records from the first one held at or after ``from_seq``, up to the next gap:
        a lost record ends the run, so the session sees it as a gap and counts it."""
        seq = max(from_seq, self._oldest)
        while seq < self._next_seq and self._ring[seq % RECORD_CAPACITY] is None:
            seq += 1
        out = []
        while seq < self._next_seq and len(out) < max(max_count, 1):
            rec = self._ring[seq % RECORD_CAPACITY]
            if rec is None:
                break
            out.append(rec)
            seq += 1
        return np.array(out, dtype=LOG_DTYPE)

    def param_set_counter(self) -> int:
        return self._counter

    # -- motion --------------------------------------------------------------------------
    def start_program(self, program: str) -> None:
        plan = program_plan(program, self.mp)
        lo, hi = program_travel(program, self.mp)
        lim = self.mp.limits
        if lim.travel_min_mm is not None and (lo < lim.travel_min_mm or hi > lim.travel_max_mm):
            raise LinkError(
                f"program {program} travels {lo:g}..{hi:g} mm from the start, outside the "
                f"software limits {lim.travel_min_mm:g}..{lim.travel_max_mm:g} mm of profile "
                f"{self.profile.path} ([limits] travel_min_mm/travel_max_mm)")
        self._write(0x6060, 0, MODE_PP, DataType.INTEGER8)
        self._origin_mm = self._pos_mm(self._read(0x6064, 0, DataType.INTEGER32))
        self._program, self._plan = program, plan
        self._step, self._step_state = 0, "idle"

    def enable(self) -> None:
        """The CiA 402 walk; a move the program was in (a fault, an apply) is sent again."""
        super().enable()
        if self._program is not None and self._step_state == "moving":
            self._setpoint(self._set_target_mm, self._set_speed)

    def _enabled(self) -> bool:
        return self._last is not None and state_name(self._last[0x6041]) == "OPERATION ENABLED"

    def _setpoint(self, target_mm: float, speed: float) -> None:
        u = self.mp.units
        self._write(0x607A, 0, self._pos_raw(self._origin_mm + target_mm), DataType.INTEGER32)
        self._write(0x6081, 0, int(round(speed / u.velocity_mm_s)), DataType.UNSIGNED32)
        self.write_controlword(CW_ENABLE | CW_SETPOINT)
        deadline = time.monotonic() + 2.0
        while not self.statusword() & SW_SETPOINT_ACK:
            if not self._lockstep:
                time.sleep(0.001)
            if time.monotonic() > deadline:
                raise LinkError(f"{self.description} did not acknowledge the set-point "
                                f"(statusword bit 12) for 0x607A")
        self.write_controlword(CW_ENABLE | 0x0020)
        self._set_target_mm, self._set_speed = target_mm, speed

    def _motion_step(self) -> None:
        """Before each SYNC: start, change or finish the program's moves and dwells."""
        if self._program is None or not self._enabled():
            return
        last = self._last
        if self._step_state == "idle":
            kind = self._plan[self._step]
            if kind[0] == "move":
                self._setpoint(kind[1], kind[2])
                self._changes = list(kind[3])
                self._step_state = "moving"
                self._move_t0 = self._syncs
            else:
                self._dwell_left = int(round(kind[1] / self.sync_period_s))
                self._step_state = "dwell"
            return
        if self._step_state == "moving":
            pos = self._pos_mm(last[0x6062]) - self._origin_mm
            if self._changes:
                at, direction, v = self._changes[0]
                if (pos - at) * direction >= 0:
                    self._changes.pop(0)
                    self._setpoint(self._set_target_mm, v)
            # the demand has arrived (the dwell starts there, as a drive's program has it),
            # or the drive says target reached (a target clamped by 0x607D)
            still = last[0x606B] == 0 and self._syncs > self._move_t0 + 1
            arrived = still and (abs(pos - self._set_target_mm) <= 2 * self.mp.units.position_mm
                                 or last[0x6041] & (1 << 10))
            if arrived:
                self._next_step()
        elif self._step_state == "dwell":
            self._dwell_left -= 1
            if self._dwell_left <= 0:
                self._next_step()

    def _next_step(self) -> None:
        self._step = (self._step + 1) % len(self._plan)
        self._step_state = "idle"
        self._motion_step()

    def _halt_to_standstill(self) -> None:
        """Halt (controlword bit 8) and run SYNCs until the demand velocity is 0."""
        if not self._enabled():
            return
        self.write_controlword(CW_ENABLE | CW_HALT)
        program, self._program = self._program, None
        try:
            for _ in range(int(STOP_LIMIT_S / self.sync_period_s)):
                self._sync_once()
                if self._last is not None and self._last[0x606B] == 0:
                    return
            raise LinkError(f"{self.description} did not come to a stop within "
                            f"{STOP_LIMIT_S:.0f} s of a halt")
        finally:
            self._program = program

    def _quick_stop(self) -> None:
        try:
            self.write_controlword(0x0002)
        except (LinkError, ProtocolError):
            pass

    def disable(self) -> None:
        """Halt a moving axis first, then shutdown (power stage off)."""
        try:
            self._halt_to_standstill()
        finally:
            self._program = None
            super().disable()

    # -- apply ---------------------------------------------------------------------------
    def apply_raw(self, values: dict[str, int]) -> int:
        if self.mp.apply_method == "staging":
            super().apply_raw(values)
        else:
            self._apply_at_standstill(values)
        if "inertia_ratio_pct" in values:
            self._inertia_pct = self.profile.params["inertia_ratio_pct"].to_eng(
                values["inertia_ratio_pct"])
        self._counter += 1      # the record in progress keeps the set it started under
        return self._counter

    def _apply_at_standstill(self, values: dict[str, int]) -> None:
        was_on = self._enabled()
        self._halt_to_standstill()
        if was_on:
            self.write_controlword(0x0007)         # disable operation: power stage off
            self.wait_state("SWITCHED ON")
        params = self.profile.params
        try:
            for name, raw in values.items():
                pm = params[name]
                self._write(pm.index, pm.subindex, raw, _DT[pm.type])
        except SdoAbortError as exc:
            raise ApplyError(
                f"{self.description} refused a parameter write: 0x{exc.index:04X}:"
                f"{exc.subindex:02X} abort 0x{exc.code:08X} ({exc.meaning})") from None
        for name, raw in values.items():
            got = self.read_raw(params[name])
            if got != raw:
                raise ApplyError(
                    f"{self.description}: read-back of {name} gave {got}, wrote {raw}")
        if was_on:
            self.enable()          # resumes the interrupted move

    # -- time ----------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        interrupt.check()
        n = max(1, int(round(seconds / self.sync_period_s)))
        try:
            for k in range(n):
                if k % 10 == 0:
                    interrupt.check()
                    self.check_alive()
                self._sync_once()
            self.check_alive()
        except DriveLost:
            self._quick_stop()          # whatever answers still stops the axis
            raise

    def wait_state(self, wanted: str, timeout_s: float = 2.0) -> None:
        """As DriveLink's; drive time advances through the sampling cycle (no motion step)."""
        deadline = time.monotonic() + timeout_s
        while True:
            sw = self.statusword()
            if state_name(sw) == wanted:
                return
            if time.monotonic() > deadline:
                raise LinkError(f"{self.description} did not reach {wanted} (statusword "
                                f"0x{sw:04X}, {state_name(sw)})")
            self._hold = True
            try:
                self._sync_once()
            finally:
                self._hold = False

    # -- the fast look, from the same stream ----------------------------------------------
    def fast_look(self, seconds: float) -> FastLook | None:
        """``advance(seconds)`` while keeping every SYNC sample: the servo-band look of a
        drive with no capture of its own, at the SYNC rate (1 / sync_period: 100 Hz at 10 ms,
        so it sees up to 50 Hz; a faster resonance folds below that). vel_err = demand -
        actual velocity (0x606B - 0x606C), torque = 0x6074 when the profile maps it, else the
        actual torque 0x6077, cmd_vel = 0x606B. A lost sample is never filled in: the look is
        the longest run of consecutive samples, None when that is shorter than half of it."""
        if not seconds > 0:
            raise LinkError(f"a fast look needs a positive length (got {seconds!r} s)")
        self._look = []
        try:
            self.advance(seconds)
        finally:
            look, self._look = self._look, None
        best, run = [], []
        for sample in look:
            if sample is None:
                run = []
                continue
            run.append(sample)
            if len(run) > len(best):
                best = run
        n = int(round(seconds / self.sync_period_s))
        if len(best) < max(2, n // 2):
            return None
        u = self.mp.units
        trq = 0x6074 if any(0x6074 in objs for _, objs in self.mp.sampling.tpdo) else 0x6077
        cmd = np.array([s[0x606B] for s in best], dtype=np.float64) * u.velocity_mm_s
        act = np.array([s[0x606C] for s in best], dtype=np.float64) * u.velocity_mm_s
        torque = np.array([s[trq] for s in best], dtype=np.float64) * u.torque_pct
        return FastLook(1.0 / self.sync_period_s, cmd - act, torque, cmd)

    # -- figures -------------------------------------------------------------------------
    def figures(self) -> dict:
        """The data path's figures of the session (the JSON record's "sampling")."""
        return {"sync_period_ms": self.mp.sampling.sync_period_ms,
                "tpdo_per_s": round(len(self._cobs) / self.sync_period_s, 1),
                "syncs": int(self._syncs), "tpdo_frames": int(self.tpdo_frames),
                "lost_samples": int(self.lost_samples), "lost_records": int(self.lost_records)}
