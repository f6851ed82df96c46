"""The emulated servo drive as a CANopen CiA 402 device on a python-can bus: the node.

``DriveEmulator`` puts an axis (``drive_emulator.axes``: the cascade or the zhao kind) behind
the object dictionary of :func:`drive_emulator.dictionary.build_dictionary` and answers a master
on ``bus``. This module is the node: the bus loop and its timing modes, the routing of frames
(NMT, heartbeat producer 0x1017 and consumer 0x1016, SYNC, EMCY, SDO, PDO) and the NMT resets.
The rooms behind it, one job each:

=====================  ===================================================================
``cia402_drive``       CiA 402 state machine, modes, PP generator, fault reaction, statusword,
                       the signal generator run, the simulation of servo cycles
``param_store``        parameters: active set, staging, save and load, the --params file
``log``                the log ring buffer and the read cursor of 0x2F10
``od_hooks``           which object reads or writes what (the wiring tables)
=====================  ===================================================================

One thread (started by :meth:`DriveEmulator.start`) owns the bus reading and the physics, so
frames are handled strictly in arrival order: in ``sync`` timing a burst of SYNCs followed by
an SDO request is answered after the SYNCs were simulated.

Timing modes (``timing``):

========  ===================================================================================
sync      each SYNC advances simulated time by 0x1006 (us; while 0x1006 is 0, "no SYNC
          period" in CiA 301, by the last non-zero value); nothing moves between SYNCs.
          The same seed and the same frames give bit-identical logs.
realtime  simulated time is paced to the wall clock (steps are run in small batches).
free      as fast as possible (benchmarks, long simulated runs).
========  ===================================================================================

The heartbeat producer, the heartbeat consumer and the TPDO event timers always run on the
wall clock (``time.monotonic``), because the master's heartbeat is wall-clock. The consumer
judges the master by when its frames *arrived* (the bus's receive time stamp), not by when this
loop got round to them: a real drive handles each frame as it comes, while the emulator may fall
behind its receive queue (a burst of SYNCs in sync timing takes the emulator wall time to
simulate, more on a busy machine) and would otherwise take a master's heartbeats queued behind
the burst for a lost master. While frames wait in the queue the consumer's clock is the arrival
time of the frame in hand; when the queue is empty it is the wall clock, so a master that
really stopped is still found after the consumer time.

Decisions where the standards leave room (also in docs/emulator_device.md; those of the
CiA 402 application are in ``cia402_drive``, of the parameters in ``param_store``, of the log
in ``log.LogCursor``):

- At a SYNC the synchronous RPDOs received before it are applied and the synchronous TPDOs
  are sampled (CiA 301), then, in sync timing, the cycle is simulated: the TPDOs answering
  SYNC k show the state at the end of cycle k - 1, an SDO read after SYNC k the state at the
  end of cycle k.
- Nothing a frame or a hook raises stops the loop: a malformed frame is counted
  (``counters.bad_frames``), anything else too (``counters.handler_errors``) and kept for
  diagnosis (``last_loop_exception``), as the SDO server keeps its own.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import can

from protocol.canbus import FramePayload
from protocol.cobid import (check_node_id, emcy_cobid, heartbeat_cobid, sdo_rx_cobid,
                            sdo_tx_cobid)
from protocol.emcy import EmcyCode, ErrorRegister, build_emcy
from protocol.errors import FrameError, NodeIdError, SdoAbortCode, SdoAbortError
from protocol.heartbeat import HeartbeatConsumer, HeartbeatProducer
from protocol.nmt import NmtCommand, NmtSlave, NmtState, build_heartbeat, parse_heartbeat
from protocol.od import ObjectDictionary
from protocol.pdo import PdoScheduler
from protocol.sdo import SdoServer
from protocol.sync import parse_sync
from protocol.vendor import FEED_INDEX, LOG_INDEX, LogSub

from drive_emulator import od_hooks
from drive_emulator.axes import make_axis
from drive_emulator.cia402_drive import Cia402Drive, State
from drive_emulator.dictionary import build_dictionary
from drive_emulator.errors import DeviceConfigError, DeviceError
from drive_emulator.log import LogCursor
from drive_emulator.param_store import (PARAM_INDICES, PARAMS_FILE_FORMAT, ParameterStore,
                                        read_params_file, write_params_file)
from drive_emulator.params import factory_raw
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig
from drive_emulator.variants import OBJECT_SETS, apply_object_set

__all__ = ["DeviceConfigError", "DeviceCounters", "DeviceError", "DriveEmulator",
           "LOG_CAPACITY_RECORDS", "PARAMS_FILE_FORMAT", "PARAM_INDICES", "State",
           "TIMING_MODES", "read_params_file", "write_params_file"]

TIMING_MODES = ("sync", "realtime", "free")
LOG_CAPACITY_RECORDS = 20000

_RECV_TIMEOUT_S = 0.01          # sync timing: longest wait for a frame between wall tasks
_REALTIME_BATCH_S = 0.002       # realtime timing: steps are run in batches of about this
_FREE_BATCH_STEPS = 20          # free timing: steps between two looks at the bus
_HEARTBEAT_IDS = range(0x701, 0x780)


@dataclasses.dataclass(slots=True)
class DeviceCounters:
    """What the device loop has seen (for tests and diagnostics)."""

    frames: int = 0
    syncs: int = 0
    ignored: int = 0             # frames for nobody here, or not allowed in this NMT state
    bad_frames: int = 0          # malformed frames that were dropped
    handler_errors: int = 0      # unexpected exceptions caught by the loop (never fatal)
    send_errors: int = 0
    emcys: int = 0


class DriveEmulator:
    """An emulated 400 W servo drive speaking CANopen CiA 402 on ``bus``.

    ``DriveEmulator(bus, node_id=1, plant=Plant.default(), timing="sync", seed=1,
    params_file=None, log_period_ms=100, objects="native")`` (``objects``: the object set the
    bus sees, ``drive_emulator.variants``); ``start()`` returns at once (background thread),
    ``stop()`` joins (idempotent), usable as a context manager. ``dictionary`` is the object
    dictionary, ``plant`` the truth, ``axis`` the simulated axis. The bus is not closed.
    """

    def __init__(self, bus: can.BusABC, node_id: int = 1, plant: Plant | None = None,
                 timing: str = "sync", seed: int | None = 1,
                 params_file: str | Path | None = None, log_period_ms: int = 100,
                 speed: float = 1.0, objects: str = "native") -> None:
        try:
            self.node_id = check_node_id(node_id)
        except NodeIdError as exc:
            raise DeviceConfigError(str(exc)) from None
        if timing not in TIMING_MODES:
            raise DeviceConfigError(f"timing must be one of {', '.join(TIMING_MODES)} "
                                    f"(got {timing!r})")
        if isinstance(log_period_ms, bool) or not isinstance(log_period_ms, int) \
                or not 1 <= log_period_ms <= 1000:
            raise DeviceConfigError(f"log period must be 1..1000 ms (got {log_period_ms!r})")
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) \
                or not 0.01 <= speed <= 1000.0:
            raise DeviceConfigError(f"speed must be 0.01..1000 x real time (got {speed!r})")
        if objects not in OBJECT_SETS:
            raise DeviceConfigError(f"objects must be one of {', '.join(OBJECT_SETS)} "
                                    f"(got {objects!r})")
        self.objects = objects
        self.bus = bus
        self.timing = timing
        self.speed = float(speed)  # realtime timing: simulated seconds per wall second
        self.plant = Plant.default() if plant is None else plant
        self.params_file = None if params_file is None else Path(params_file)
        self.counters = DeviceCounters()
        self._last_exception: BaseException | None = None
        self.dictionary: ObjectDictionary = build_dictionary(self.node_id)
        od = self.dictionary

        self._params = ParameterStore(od, self.params_file)    # reads the --params file
        self.axis = make_axis(self.plant, self._params.startup_params, seed,
                              LOG_CAPACITY_RECORDS)
        self.axis.set_log_period(log_period_ms)
        self._servo_period_us = 1e6 / self.axis.servo_rate_hz
        self._sync_period_us = od.get(0x1006)      # simulated per SYNC (0x1006 = 0 keeps it)
        od.set(0x6502, self.axis.supported_drive_modes)
        od.set((FEED_INDEX, 1), int(round(self.plant.bus_lead_mm * 1000.0)))
        od.set((LOG_INDEX, LogSub.PERIOD_MS), log_period_ms)
        # values right after the build: what a reset restores (the parameters come from the
        # store, which shows its active set now)
        self._factory_values = {(e.index, e.subindex): od.get((e.index, e.subindex))
                                for e in od}
        self._params.show_active()

        self._sdo = SdoServer(od, self.node_id)
        self._nmt = NmtSlave(self.node_id)
        self._pdo = PdoScheduler(od)
        self._hb = HeartbeatProducer(od.get(0x1017))
        self._hb_consumer = HeartbeatConsumer()
        self._lost_nodes: set[int] = set()          # heartbeats lost without a fault (0x6007)
        self._frame_time: float | None = None       # arrival of the frame in hand (monotonic)
        self._epoch_minus_mono = time.time() - time.monotonic()   # python-can stamps: epoch
        self._emcy_id = emcy_cobid(self.node_id)
        self._sdo_rx = sdo_rx_cobid(self.node_id)
        self._sdo_tx = sdo_tx_cobid(self.node_id)
        self._hb_id = heartbeat_cobid(self.node_id)

        self._lock = threading.RLock()       # device state vs. a test thread's direct calls
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._drive = Cia402Drive(od, self.axis, self._send_emcy)
        self._log_cursor = LogCursor(self.axis.log)
        self._last_state_key: tuple[int, int] | None = None
        self.axis.statusword_provider = self._drive.statusword
        self._install_hooks()

    def _install_hooks(self) -> None:
        counts_per_mm = self.plant.sensor.encoder_counts_per_rev / self.plant.bus_lead_mm
        reads = od_hooks.live_reads(self.axis, counts_per_mm, self._drive, self._params,
                                    self._log_cursor, self.dictionary)
        writes = od_hooks.application_writes(self.axis, self._drive, self._params,
                                             self._log_cursor)
        writes[0x1006] = self._on_cycle_period
        writes[0x1017] = self._hb.set_period
        writes.update({(0x1016, sub): (lambda v, s=sub: self._on_consumer_entry(s, v))
                       for sub in range(1, 5)})
        od_hooks.install(self.dictionary, self._lock, reads, writes)

        def write_param(index: int, raw: int) -> None:
            self._params.on_param_write(index, raw)
            self.dictionary.set(index, raw)

        apply_object_set(self.dictionary, self.objects, self._lock, write_param)

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "DriveEmulator":
        """Start the device thread (sends the boot-up message first); returns at once."""
        if self._thread is not None:
            return self
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name=f"drive-emulator-{self.node_id}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the device thread and wait for it (idempotent). The bus stays open."""
        self._stop_event.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "DriveEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ read-outs
    @property
    def state(self) -> State:
        return self._drive.state

    @property
    def nmt_state(self) -> NmtState:
        return self._nmt.state

    @property
    def test_run(self) -> TestRunConfig | None:
        """The test-run program last started (mode -1), or None."""
        return self._drive.running_cfg

    @property
    def last_sdo_exception(self) -> BaseException | None:
        """An unexpected exception of an SDO request's handling (answered with abort
        0x08000000), for diagnostics; None while there was none."""
        return self._sdo.last_exception

    @property
    def last_loop_exception(self) -> BaseException | None:
        """The last exception the device loop caught and counted (``counters.handler_errors``
        or ``send_errors``), for diagnostics; None while there was none."""
        return self._last_exception

    @property
    def sim_time_s(self) -> float:
        return self.axis.t_s

    @property
    def cycle_steps(self) -> int:
        """Servo steps simulated per SYNC in sync timing (0x1006 / servo period; while 0x1006
        is 0, the last non-zero period)."""
        return int(round(self._sync_period_us / self._servo_period_us))

    # ------------------------------------------------------------------ the loop
    def _run(self) -> None:
        self._boot()
        runner = {"sync": self._run_sync, "realtime": self._run_realtime,
                  "free": self._run_free}[self.timing]
        runner()

    def _run_sync(self) -> None:
        while not self._stop_event.is_set():
            msg = self._recv(_RECV_TIMEOUT_S)
            if msg is not None:
                self._handle_message(msg)
            self._wall_tasks()

    def _run_free(self) -> None:
        while not self._stop_event.is_set():
            while True:
                msg = self._recv(0.0)
                if msg is None:
                    break
                self._handle_message(msg)
            self._guarded(self._advance, _FREE_BATCH_STEPS)
            self._wall_tasks()

    def _run_realtime(self) -> None:
        dt = self.axis.servo_dt_s / self.speed    # wall seconds per servo step
        t0 = time.monotonic() - self.axis.t_s / self.speed
        while not self._stop_event.is_set():
            due = int((time.monotonic() - t0) / dt) - self.axis.steps
            if due > 0:
                if due * dt > 0.5:                 # fell far behind (a stall): drop the time
                    t0 += (due - 1) * dt
                    due = 1
                self._guarded(self._advance, due)
            msg = self._recv(_REALTIME_BATCH_S)
            if msg is not None:
                self._handle_message(msg)
            self._wall_tasks()

    def _caught(self, exc: BaseException) -> None:
        """Count and keep an exception the loop must survive."""
        self.counters.handler_errors += 1
        self._last_exception = exc

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            msg = self.bus.recv(timeout)
        except Exception as exc:          # a bus error must not end the loop
            self._caught(exc)
            time.sleep(min(timeout, 0.01) if timeout else 0.001)
            msg = None
        self._frame_time = None if msg is None else self._arrival_time(msg)
        return msg

    def _arrival_time(self, msg: can.Message) -> float:
        """When ``msg`` reached the bus, on the monotonic clock. python-can stamps received
        frames with the epoch clock (``time.time()``; SocketCAN: the kernel's receive time); a
        stamp that is missing or not plausible (0, in the future) counts as now."""
        now = time.monotonic()
        stamp = msg.timestamp - self._epoch_minus_mono if msg.timestamp else now
        return stamp if now - 60.0 < stamp <= now else now

    def _bus_now(self) -> float:
        """The consumer's clock: the arrival time of the frame in hand while the loop works
        through its receive queue, the wall clock when the queue is empty (see module text)."""
        return self._frame_time if self._frame_time is not None else time.monotonic()

    def _guarded(self, fn, *args) -> None:
        try:
            with self._lock:
                fn(*args)
        except Exception as exc:          # nothing may stop the control loop
            self._caught(exc)

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=FramePayload(data),
                                      is_extended_id=False))
        except Exception as exc:          # a full queue or a bus gone: the frame is lost
            self.counters.send_errors += 1
            self._last_exception = exc

    # ------------------------------------------------------------------ frames
    def _handle_message(self, msg: can.Message) -> None:
        self.counters.frames += 1
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            self.counters.ignored += 1
            return
        try:
            with self._lock:
                self._dispatch(msg.arbitration_id, bytes(msg.data))
                self._after_frame()
        except FrameError:
            self.counters.bad_frames += 1
        except Exception as exc:          # a frame must never stop the node
            self._caught(exc)

    def _dispatch(self, can_id: int, data: bytes) -> None:
        """Route one frame by its COB-ID; in STOPPED only NMT and heartbeats are taken."""
        if can_id == 0x000:
            self._on_nmt(data)
        elif can_id in _HEARTBEAT_IDS:
            self._on_heartbeat(can_id, data)
        elif self._nmt.state is NmtState.STOPPED:
            self.counters.ignored += 1
        elif can_id == 0x080:
            self._on_sync(data)
        elif can_id == self._sdo_rx:
            for response in self._sdo.handle_all(data):   # a block upload sends a block
                self._send(self._sdo_tx, response)
        elif self._nmt.pdo_allowed and self._pdo.on_rpdo(can_id, data):
            self._report_pdo_errors()
        else:
            self.counters.ignored += 1

    def _on_nmt(self, data: bytes) -> None:
        before = self._nmt.state
        new = self._nmt.handle(data)
        if new is None:
            return
        if new is NmtState.STOPPED and before is not NmtState.STOPPED:
            # 0x6007 (CiA 402); no EMCY can go out in STOPPED, 0x603F/0x1001 say why. In sync
            # timing no SYNC is taken in STOPPED, so a fault reaction ends on the wall clock.
            self._drive.abort_connection(EmcyCode.COMMUNICATION,
                                         ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
                                         wall_limit=self.timing == "sync")
        if self._nmt.bootup_pending:
            if self._nmt.reset is NmtCommand.RESET_NODE:
                self._reset_node()
            else:
                self._reset_communication()
            self._boot()
        elif new is not before:
            self._pdo.reset()

    def _on_heartbeat(self, can_id: int, data: bytes) -> None:
        node = can_id - 0x700
        if node == self.node_id:
            return
        state = parse_heartbeat(data)
        self._hb_consumer.on_heartbeat(node, self._bus_now(), state)
        if node in self._lost_nodes:
            self._lost_nodes.discard(node)
            self._comm_error_gone()

    def _on_sync(self, data: bytes) -> None:
        counter = parse_sync(data)
        self.counters.syncs += 1
        if self._nmt.pdo_allowed:
            out = self._pdo.on_sync(counter)   # applies buffered synchronous RPDOs, samples TPDOs
            self._report_pdo_errors()
            for cobid, payload in out:
                self._send(cobid, payload)
        if self.timing == "sync":
            self._advance(self.cycle_steps)

    def _on_heartbeat_lost(self, node: int) -> None:
        """0x6007's reaction; but for a fault (option 1, whose EMCY the fault sends) the loss
        is a communication error: EMCY 0x8130 now, EMCY 0x0000 when the node is heard again."""
        register = ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION
        if self._drive.abort_connection(EmcyCode.HEARTBEAT_ERROR, register, bytes([node]),
                                        wall_limit=self.timing == "sync"):
            return
        self._lost_nodes.add(node)
        self._drive.comm_register = register
        self._send_emcy(EmcyCode.HEARTBEAT_ERROR, self._drive.show_error_register(),
                        bytes([node]))

    def _comm_error_gone(self) -> None:
        """EMCY 0x0000 once no communication error is left (CiA 301 error reset)."""
        drive = self._drive
        if drive.comm_register and not self._pdo.length_faults and not self._lost_nodes:
            drive.comm_register = 0
            self._send_emcy(EmcyCode.NO_ERROR, drive.show_error_register())

    def _report_pdo_errors(self) -> None:
        """EMCY for each PDO error, with 0x1001 as it now is; once no RPDO has a length error
        any more (a frame of the right length came), EMCY 0x0000 with what 0x1001 then holds
        (CiA 301: the error reset)."""
        drive = self._drive
        while self._pdo.errors:
            exc = self._pdo.errors.pop(0)
            code = getattr(exc, "emcy_code", None)
            if code:
                drive.comm_register = ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION
                self._send_emcy(int(code), drive.show_error_register())
        self._comm_error_gone()

    def _boot(self) -> None:
        with self._lock:
            frame = self._nmt.boot()
            self._pdo.reset()
            self._send(self._hb_id, frame)

    def _after_frame(self) -> None:
        """Event-driven TPDOs (254/255) go out when the statusword or the mode display change."""
        if not self._nmt.pdo_allowed:
            return
        key = (self._drive.statusword(), self._drive.mode)
        if key != self._last_state_key:
            self._last_state_key = key
            for n in range(1, self._pdo.n_tpdo + 1):
                if self.dictionary.get((0x1800 + n - 1, 2)) >= 254:
                    self._pdo.trigger(n)

    def _send_emcy(self, code: int, register: int, manufacturer: bytes = b"") -> None:
        if self._nmt.state not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            return
        self.counters.emcys += 1
        self._send(self._emcy_id, build_emcy(int(code), int(register), manufacturer))

    # ------------------------------------------------------------------ wall-clock tasks
    def _wall_tasks(self) -> None:
        try:
            with self._lock:
                now = time.monotonic()
                if self._hb.tick(now) and self._nmt.state is not NmtState.BOOTUP:
                    self._send(self._hb_id, build_heartbeat(self._nmt.state))
                for node in self._hb_consumer.check(self._bus_now()):
                    self._on_heartbeat_lost(node)
                if self._nmt.pdo_allowed:
                    self._after_frame()
                    for cobid, payload in self._pdo.on_time(time.monotonic()):
                        self._send(cobid, payload)
                        self._pdo.sent(cobid, time.monotonic())   # inhibit from the bus
                self._drive.check_wall_time(now)
        except Exception as exc:          # the wall tasks must never stop the loop
            self._caught(exc)

    # ------------------------------------------------------------------ simulation
    def _advance(self, n_steps: int) -> None:
        """Simulate ``n_steps`` servo cycles (a waiting parameter set first), then supervise."""
        if n_steps <= 0:
            return
        params = self._params.take_pending()
        if params is not None:
            self.axis.set_params(params)           # applies at this step boundary
        self._drive.advance(n_steps)
        if self._nmt.pdo_allowed:
            self._after_frame()

    # ------------------------------------------------------------------ communication objects
    def _on_cycle_period(self, value: int) -> None:
        """0x1006: a multiple of the servo period, or 0 (CiA 301: no SYNC period). With 0 a
        SYNC in sync timing still advances the last non-zero period: the drive's servo clock
        does not stop because the master stopped declaring its cycle, and an axis frozen
        between SYNCs would look like a dead drive."""
        if value == 0:
            return
        steps = value / self._servo_period_us
        if value < 0 or abs(steps - round(steps)) > 1e-9:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, 0x1006, 0,
                                f"must be 0 or a positive multiple of the servo period "
                                f"({self._servo_period_us:g} us)")
        self._sync_period_us = value

    def _on_consumer_entry(self, sub: int, value: int) -> None:
        entries = [self.dictionary.get((0x1016, s)) for s in range(1, 5)]
        entries[sub - 1] = value
        try:
            self._hb_consumer.configure(entries)
        except SdoAbortError as exc:     # name the sub-index that was written
            raise SdoAbortError(exc.code, 0x1016, sub, exc.detail) from None

    # ------------------------------------------------------------------ resets (NMT)
    def _restore(self, lo: int, hi: int) -> None:
        od = self.dictionary
        for (index, sub), value in self._factory_values.items():
            if lo <= index <= hi:
                od.set((index, sub), value)

    def _reset_communication(self) -> None:
        self._restore(0x1000, 0x1FFF)
        self._pdo.length_faults.clear()
        self._lost_nodes.clear()
        self._drive.comm_register = 0
        self._drive.show_error_register()
        self._sync_period_us = self.dictionary.get(0x1006)
        self._pdo.reset()
        self._hb.set_period(self.dictionary.get(0x1017))
        self._hb_consumer.configure([])

    def _reset_node(self) -> None:
        """Reset application: every object to its power-on value, parameters from the file."""
        self._restore(0x2000, 0x9FFF)
        try:
            raw = self._params.startup_raw()
        except DeviceConfigError as exc:   # the file went bad since the start: factory set
            self._caught(exc)
            raw = factory_raw()
        self._params.reset(raw)
        self.axis.set_log_period(self.dictionary.get((LOG_INDEX, LogSub.PERIOD_MS)))
        self._drive.reset()
        self._log_cursor.reset()
        self._last_state_key = None
        self.axis.clear_faults()
        self._reset_communication()

    # ------------------------------------------------------------------ other transports
    def communication_lost(self, manufacturer: bytes = b"") -> None:
        """A master outside CANopen went silent (the Modbus watchdog): stop the axis as a
        heartbeat loss does (fault reaction, EMCY 0x8130)."""
        with self._lock:
            self._drive.fault(EmcyCode.HEARTBEAT_ERROR,
                              ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
                              manufacturer=manufacturer, wall_limit=self.timing == "sync")
