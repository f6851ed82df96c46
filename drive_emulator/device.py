"""The emulated servo drive as a CANopen CiA 402 device on a python-can bus.

``DriveEmulator`` puts a :class:`drive_emulator.axis.ServoAxis` behind the object dictionary
of :func:`drive_emulator.dictionary.build_dictionary` and answers a master on ``bus``:
NMT, heartbeat producer (0x1017) and consumer (0x1016), SYNC, EMCY, SDO, PDO, the CiA 402
state machine, parameters with staging, save and load, the test-run programs and the log.

One thread (started by :meth:`DriveEmulator.start`) owns the bus reading and the physics, so
frames are handled strictly in arrival order: in ``sync`` timing a burst of SYNCs followed by
an SDO request is answered after the SYNCs were simulated.

Timing modes (``timing``):

========  ===================================================================================
sync      each SYNC advances simulated time by 0x1006 (us); nothing moves between SYNCs.
          The same seed and the same frames give bit-identical logs.
realtime  simulated time is paced to the wall clock (steps are run in small batches).
free      as fast as possible (benchmarks, long simulated runs).
========  ===================================================================================

The heartbeat producer, the heartbeat consumer and the TPDO event timers always run on the
wall clock (``time.monotonic``), because the master's heartbeat is wall-clock.

Decisions where the standards leave room (also in docs/emulator_device.md):

- At a SYNC the synchronous RPDOs received before it are applied and the synchronous TPDOs
  are sampled (CiA 301), then, in sync timing, the cycle is simulated: the TPDOs answering
  SYNC k show the state at the end of cycle k - 1, an SDO read after SYNC k the state at the
  end of cycle k.
- The CiA 402 state machine is evaluated when the controlword arrives (not at the next SYNC),
  so a master can walk the states by SDO without sending SYNCs.
- Fault reaction (following error 0x8611, over-speed 0x8400, heartbeat loss 0x8130): EMCY,
  0x603F and 0x1001 are set, the axis decelerates with 0x6085 in velocity control and is
  disabled at standstill (or after 1 s of simulated time) -> FAULT. After heartbeat loss in
  sync timing no SYNC may come any more, so the reaction is also ended after 1 s of wall time.
- Parameter writes without staging take effect at the next servo-cycle boundary (in sync
  timing: when the next SYNC is simulated). With staging (0x3FFF:01 = 1) writes are held,
  reads return the held (staged) values, commit applies them all at one step boundary,
  discard (or switching staging off) drops them.
- 0x3FFF:04 is the number of parameter sets the axis has applied plus one while a set is
  waiting for the next step boundary; the log's ``param_set`` field shows the applied count.
- 0x1011:01 "load" applies the factory parameters at once; the --params file is left as it is
  until the next "save".
- Log reads: 0x2F10:01 is the first sequence number the next upload of 0x2F10:02 returns; every
  upload advances it by the records returned. A master that loses an upload rewinds 0x2F10:01.
  Writing a value below the oldest record aborts 0x06090032 (too low), above newest + 1
  0x06090031 (too high); an upload whose records were overwritten since aborts 0x08000020.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from pathlib import Path

import can

from protocol.cia402 import (Cia402State, ControlwordBit, StatuswordBit, next_state,
                             statusword_bits)
from protocol.cobid import (check_node_id, emcy_cobid, heartbeat_cobid, sdo_rx_cobid,
                            sdo_tx_cobid)
from protocol.emcy import EmcyCode, ErrorRegister, build_emcy
from protocol.errors import FrameError, NodeIdError, SdoAbortCode, SdoAbortError
from protocol.fileio import atomic_write_text
from protocol.heartbeat import HeartbeatConsumer, HeartbeatProducer
from protocol.nmt import NmtCommand, NmtSlave, NmtState, build_heartbeat, parse_heartbeat
from protocol.od import ObjectDictionary
from protocol.pdo import PdoScheduler
from protocol.sdo import SdoServer
from protocol.sync import parse_sync

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.dictionary import (FEED_INDEX, GENERATOR_INDEX, LOAD_INDEX,
                                       LOAD_SIGNATURE, LOG_INDEX, MODE_CSP, MODE_CST,
                                       MODE_CSV, MODE_PP, MODE_PV, SAVE_INDEX, SAVE_SIGNATURE,
                                       STAGING_INDEX, SUPPORTED_DRIVE_MODES, SUPPORTED_MODES,
                                       TEST_RUN_INDEX, TEST_RUN_MODE, TRACE_INDEX,
                                       ZHAO_SUPPORTED_DRIVE_MODES, ZHAO_SUPPORTED_MODES,
                                       build_dictionary)
from drive_emulator.log import LOG_RECORD_SIZE, LogRangeError
from drive_emulator.params import (MAX_TORQUE_SPEC, PARAMETERS, ParamError, factory_raw,
                                   params_from_raw)
from drive_emulator.plant import Plant
from drive_emulator.programs import ProgramError, TestRunConfig
from drive_emulator.scope import Scope, ScopeError, check_frequency, check_trace_rate
from drive_emulator.zhao_axis import ZHAO_SERVO_RATE_HZ, ZhaoAxis

TIMING_MODES = ("sync", "realtime", "free")
LOG_CAPACITY_RECORDS = 20000
PARAMS_FILE_FORMAT = "servotune-drive-params"
PARAM_INDICES = tuple(spec.index for spec in PARAMETERS) + (MAX_TORQUE_SPEC.index,)

_RECV_TIMEOUT_S = 0.01          # sync timing: longest wait for a frame between wall tasks
_REALTIME_BATCH_S = 0.002       # realtime timing: steps are run in batches of about this
_FREE_BATCH_STEPS = 20          # free timing: steps between two looks at the bus
_FAULT_REACTION_SIM_S = 1.0     # longest deceleration before the power stage is switched off
_FAULT_REACTION_WALL_S = 1.0    # ... after heartbeat loss in sync timing (no SYNC may come)
_PV_WINDOW_MM_S = 10.0          # PV/CSV target reached: |actual - target velocity| below this
_FOLLOWING_OFF = 0xFFFFFFFF     # 0x6065 value: following-error monitoring off


class DeviceError(Exception):
    """Root of the drive emulator's device errors."""


class DeviceConfigError(DeviceError, ValueError):
    """A constructor argument or a --params file that cannot be used (one line, names it)."""


State = Cia402State      # the power states, from protocol.cia402

# statusword bit 4 (voltage enabled) is on in the states where the power stage has voltage
_VOLTAGE_STATES = (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                   State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)
_STATE_BITS = {state: statusword_bits(state) | (0x10 if state in _VOLTAGE_STATES else 0)
               for state in State}
SW_REMOTE = StatuswordBit.REMOTE
SW_TARGET_REACHED = StatuswordBit.TARGET_REACHED
SW_INTERNAL_LIMIT = StatuswordBit.INTERNAL_LIMIT
SW_SETPOINT_ACK = StatuswordBit.SETPOINT_ACK   # PP: set-point acknowledge; CSx: follows command
SW_FOLLOWING_ERROR = StatuswordBit.FOLLOWING_ERROR
CW_HALT = ControlwordBit.HALT
CW_NEW_SETPOINT = ControlwordBit.NEW_SETPOINT
CW_RELATIVE = ControlwordBit.RELATIVE


class _ProfileGenerator:
    """Online trapezoidal set-point generator (PP moves, halts, quick stops), mm and s.

    Each ``step`` moves the command towards ``target`` with |acceleration| <= accel and
    |velocity| <= v_max, braking with ``decel`` so that it arrives at rest.
    """

    __slots__ = ("pos", "vel", "target", "v_max", "accel", "decel", "done")

    def __init__(self, pos: float, vel: float) -> None:
        self.pos, self.vel = pos, vel
        self.target = pos
        self.v_max, self.accel, self.decel = 0.0, 1.0, 1.0
        self.done = True

    def move(self, target: float, v_max: float, accel: float, decel: float) -> None:
        self.target, self.v_max = target, abs(v_max)
        self.accel, self.decel = max(accel, 1e-9), max(decel, 1e-9)
        self.done = False

    def stop(self, decel: float) -> None:
        """Come to rest as soon as possible with ``decel``."""
        d = max(decel, 1e-9)
        stop_dist = self.vel * abs(self.vel) / (2.0 * d)
        self.move(self.pos + stop_dist, abs(self.vel), d, d)

    def step(self, dt: float) -> None:
        if self.done:
            return
        d = self.target - self.pos
        if abs(d) <= 1e-9 and abs(self.vel) <= self.decel * dt:
            self.pos, self.vel, self.done = self.target, 0.0, True
            return
        v_brake = math.sqrt(2.0 * self.decel * abs(d))
        v_des = math.copysign(min(self.v_max, v_brake), d)
        dv = v_des - self.vel
        lim = (self.accel if abs(v_des) > abs(self.vel) and v_des * self.vel >= 0
               else self.decel) * dt
        self.vel += max(-lim, min(lim, dv))
        new = self.pos + self.vel * dt
        if (self.target - new) * d <= 0.0:     # would pass the target within this step
            new, self.vel, self.done = self.target, 0.0, True
        self.pos = new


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
    params_file=None, log_period_ms=100)``; ``start()`` returns at once (background thread),
    ``stop()`` joins (idempotent), usable as a context manager. ``dictionary`` is the object
    dictionary, ``plant`` the truth, ``axis`` the simulated axis. The bus is not closed.
    """

    def __init__(self, bus: can.BusABC, node_id: int = 1, plant: Plant | None = None,
                 timing: str = "sync", seed: int | None = 1,
                 params_file: str | Path | None = None, log_period_ms: int = 100,
                 speed: float = 1.0) -> None:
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
        self.bus = bus
        self.timing = timing
        self.speed = float(speed)  # realtime timing: simulated seconds per wall second
        self.plant = Plant.default() if plant is None else plant
        self.params_file = None if params_file is None else Path(params_file)
        self.counters = DeviceCounters()
        self.dictionary: ObjectDictionary = build_dictionary(self.node_id)
        od = self.dictionary
        self._zhao = self.plant.is_zhao
        self._supported_modes = ZHAO_SUPPORTED_MODES if self._zhao else SUPPORTED_MODES
        od.set(0x6502, ZHAO_SUPPORTED_DRIVE_MODES if self._zhao else SUPPORTED_DRIVE_MODES)
        od.set((FEED_INDEX, 1), int(round(self.plant.bus_lead_mm * 1000.0)))
        # values right after the build: what a reset restores
        self._factory_values = {(e.index, e.subindex): od.get((e.index, e.subindex))
                                for e in od}
        raw = factory_raw()
        if self.params_file is not None:
            raw.update(read_params_file(self.params_file))
        self._active_raw = dict(raw)
        self._staged: dict[int, int] = {}
        self._staging = False
        self._pending_raw: dict[int, int] | None = None
        axis_class = ZhaoAxis if self._zhao else ServoAxis
        self.axis = axis_class(self.plant, params_from_raw(raw), seed=seed,
                               log_capacity=LOG_CAPACITY_RECORDS)
        self.axis.statusword_provider = self._statusword
        self.axis.set_log_period(log_period_ms)
        self._servo_rate_hz = ZHAO_SERVO_RATE_HZ if self._zhao else self.plant.drive.servo_rate_hz
        self._servo_period_us = 1e6 / self._servo_rate_hz
        self._scope = Scope(self._servo_rate_hz)
        self._vel_offset_mm_s = 0.0
        for index, value in raw.items():
            od.set(index, value)
        od.set((LOG_INDEX, 6), log_period_ms)
        self._factory_values[(LOG_INDEX, 6)] = log_period_ms

        self._sdo = SdoServer(od, self.node_id)
        self._nmt = NmtSlave(self.node_id)
        self._pdo = PdoScheduler(od)
        self._hb = HeartbeatProducer(od.get(0x1017))
        self._hb_consumer = HeartbeatConsumer()
        self._emcy_id = emcy_cobid(self.node_id)
        self._sdo_rx = sdo_rx_cobid(self.node_id)
        self._sdo_tx = sdo_tx_cobid(self.node_id)
        self._hb_id = heartbeat_cobid(self.node_id)

        self._lock = threading.RLock()       # device state vs. a test thread's direct calls
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._reset_application_state()
        self._install_hooks()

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
        return self._state

    @property
    def nmt_state(self) -> NmtState:
        return self._nmt.state

    @property
    def test_run(self) -> TestRunConfig | None:
        """The test-run program last started (mode -1), or None."""
        return self._running_cfg

    @property
    def last_sdo_exception(self) -> BaseException | None:
        """An unexpected exception of an SDO request's handling (answered with abort
        0x08000000), for diagnostics; None while there was none."""
        return self._sdo.last_exception

    @property
    def sim_time_s(self) -> float:
        return self.axis.t_s

    @property
    def cycle_steps(self) -> int:
        """Servo steps simulated per SYNC in sync timing (0x1006 / servo period)."""
        return int(round(self.dictionary.get(0x1006) / self._servo_period_us))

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

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except Exception:          # a bus error must not end the loop
            self.counters.handler_errors += 1
            time.sleep(min(timeout, 0.01) if timeout else 0.001)
            return None

    def _guarded(self, fn, *args) -> None:
        try:
            with self._lock:
                fn(*args)
        except Exception:          # nothing may stop the control loop
            self.counters.handler_errors += 1

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except Exception:
            self.counters.send_errors += 1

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
        except Exception:
            self.counters.handler_errors += 1

    def _dispatch(self, can_id: int, data: bytes) -> None:
        if can_id == 0x000:
            self._on_nmt(data)
            return
        nmt = self._nmt.state
        if nmt is NmtState.STOPPED:          # only NMT (and the heartbeat we consume)
            if 0x701 <= can_id <= 0x77F:
                self._on_heartbeat(can_id, data)
            else:
                self.counters.ignored += 1
            return
        if can_id == 0x080:
            self._on_sync(data)
        elif can_id == self._sdo_rx:
            for response in self._sdo.handle_all(data):   # a block upload sends a block
                self._send(self._sdo_tx, response)
        elif 0x701 <= can_id <= 0x77F:
            self._on_heartbeat(can_id, data)
        elif self._nmt.pdo_allowed and self._pdo.on_rpdo(can_id, data):
            self._report_pdo_errors()
        else:
            self.counters.ignored += 1

    def _on_nmt(self, data: bytes) -> None:
        before = self._nmt.state
        new = self._nmt.handle(data)
        if new is None:
            return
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
        self._hb_consumer.on_heartbeat(node, time.monotonic(), state)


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

    def _report_pdo_errors(self) -> None:
        while self._pdo.errors:
            exc = self._pdo.errors.pop(0)
            code = getattr(exc, "emcy_code", None)
            if code:
                self._send_emcy(int(code), ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION)

    def _boot(self) -> None:
        with self._lock:
            frame = self._nmt.boot()
            self._pdo.reset()
            self._send(self._hb_id, frame)

    def _after_frame(self) -> None:
        """Event-driven TPDOs (254/255) go out when the statusword or the mode display change."""
        if not self._nmt.pdo_allowed:
            return
        key = (self._statusword(), self._mode)
        if key != self._last_state_key:
            self._last_state_key = key
            for n in range(1, self._pdo.n_tpdo + 1):
                if self.dictionary.get((0x1800 + n - 1, 2)) >= 254:
                    self._pdo.trigger(n)

    # ------------------------------------------------------------------ wall-clock tasks
    def _wall_tasks(self) -> None:
        try:
            with self._lock:
                now = time.monotonic()
                if self._hb.tick(now) and self._nmt.state is not NmtState.BOOTUP:
                    self._send(self._hb_id, build_heartbeat(self._nmt.state))
                for node in self._hb_consumer.check(now):
                    self._fault(EmcyCode.HEARTBEAT_ERROR,
                                ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
                                manufacturer=bytes([node]), wall_limit=self.timing == "sync")
                if self._nmt.pdo_allowed:
                    self._after_frame()
                    for cobid, payload in self._pdo.on_time(now):
                        self._send(cobid, payload)
                if (self._state is State.FAULT_REACTION_ACTIVE and self._fault_wall_limit
                        and now - self._fault_wall_t0 > _FAULT_REACTION_WALL_S):
                    self._end_fault_reaction()
        except Exception:
            self.counters.handler_errors += 1

    # ------------------------------------------------------------------ simulation
    def _advance(self, n_steps: int) -> None:
        """Simulate ``n_steps`` servo cycles, then supervise (faults, ends of moves)."""
        if n_steps <= 0:
            return
        axis = self.axis
        if self._pending_raw is not None:
            axis.set_params(params_from_raw(self._pending_raw))   # applies at this boundary
            self._pending_raw = None
        gen = self._gen
        done = 0
        if self._scope.running:
            done = self._advance_scope(n_steps)
        if gen is not None and not gen.done and axis.enabled and axis.mode == AxisMode.POSITION:
            dt = axis.servo_dt_s
            while done < n_steps and not gen.done:
                gen.step(dt)
                axis.set_position_target(gen.pos)
                axis.run_steps(1)
                done += 1
        if done < n_steps:
            axis.run_steps(n_steps - done)
        self._supervise()

    def _advance_scope(self, n_steps: int) -> int:
        """Run up to ``n_steps`` with the signal generator on; returns the steps run.

        The axis runs in pieces that end at the trace's sample instants. The cascade axis gets
        the command per servo step (offset + the sine at the middle of the step, held over the
        step).
        """
        scope, axis = self._scope, self.axis
        done = 0
        while done < n_steps and scope.running:
            if not self._scope_allowed():
                self._scope_abort()
                break
            k = min(n_steps - done, scope.steps_to_event())
            base = scope.steps_since_start
            offset = self._vel_offset_mm_s
            if self._zhao:
                axis.run_steps(k)              # the axis adds the sine, exact between steps
            else:
                for j in range(k):
                    axis.set_velocity_target(offset + scope.sine_mm_s(base + j + 0.5))
                    axis.run_steps(1)
            done += k
            if scope.advanced(k, offset, axis.act_vel_mm_s):
                self._scope_end()
        return done

    def _supervise(self) -> None:
        axis, state = self.axis, self._state
        if state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            if axis.following_error_fault:
                self._fault(EmcyCode.FOLLOWING_ERROR,
                            ErrorRegister.GENERIC | ErrorRegister.DEVICE_PROFILE)
            elif axis.overspeed:
                self._fault(EmcyCode.OVER_SPEED,
                            ErrorRegister.GENERIC | ErrorRegister.DEVICE_PROFILE)
        state = self._state
        if state is State.FAULT_REACTION_ACTIVE:
            if self._stopped() or axis.t_s - self._fault_sim_t0 > _FAULT_REACTION_SIM_S:
                self._end_fault_reaction()
        elif state is State.QUICK_STOP_ACTIVE and not 5 <= self.dictionary.get(0x605A) <= 8:
            if self._stopped() or axis.t_s - self._qs_sim_t0 > _FAULT_REACTION_SIM_S:
                self._disable()
                self._state = State.SWITCH_ON_DISABLED          # transition 12
        if self._nmt.pdo_allowed:
            self._after_frame()

    def _stopped(self) -> bool:
        return self.axis.at_standstill and abs(self.axis.cmd_vel_mm_s) < 1e-6

    # ------------------------------------------------------------------ CiA 402
    def _reset_application_state(self) -> None:
        self._state = State.SWITCH_ON_DISABLED    # transitions 0 and 1 happen at power-up
        self._cw_prev = 0
        self._mode = 0
        self._gen: _ProfileGenerator | None = None
        self._pp_ack = False
        self._halted = False
        self._fault_code = 0
        self._fault_sim_t0 = 0.0
        self._fault_wall_t0 = 0.0
        self._fault_wall_limit = False
        self._qs_sim_t0 = 0.0
        self._running_cfg: TestRunConfig | None = None
        self._log_read_seq = 0
        self._last_state_key: tuple[int, int] | None = None
        self._scope = Scope(self._servo_rate_hz)
        self._vel_offset_mm_s = 0.0
        self.axis.set_enabled(False)

    def _on_controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        state = self._state
        if state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
            return
        option = self.dictionary.get(0x605A)
        new, transition = next_state(state, cw, prev, quick_stop_option=option)
        if transition == 15:
            self._fault_reset()
            return
        if transition:
            self._transition(new, transition)
            if transition == 3:     # "enable operation" in READY: 3, then 4 at once (CiA 402)
                new, transition = next_state(self._state, cw, cw, quick_stop_option=option)
                if transition == 4:
                    self._transition(new, transition)
        if self._state is State.OPERATION_ENABLED:
            self._mode_bits(cw, prev)
        if self._scope.running and not self._scope_allowed():
            self._scope_abort()

    def _transition(self, new: State, transition: int) -> None:
        self._state = new
        if transition in (4, 16):
            if not self.axis.enabled:
                self.axis.set_enabled(True)
            self._apply_mode(self._requested_mode())
        elif transition in (5, 8, 9):
            self._disable()
        elif transition == 11:
            option = self.dictionary.get(0x605A)
            if option == 0:
                self._disable()
                self._state = State.SWITCH_ON_DISABLED          # transition 12 at once
            else:
                self._decelerate(self.dictionary.get(0x6085) / 1000.0)
                self._qs_sim_t0 = self.axis.t_s
        elif transition == 12:
            self._disable()

    def _disable(self) -> None:
        if self._scope.running:
            self._scope_abort()
        self.axis.set_enabled(False)
        self._gen = None
        self._pp_ack = False

    def _decelerate(self, decel_mm_s2: float) -> None:
        """Velocity control to zero with ``decel_mm_s2`` (quick stop, fault reaction)."""
        axis = self.axis
        if self._scope.running:
            self._scope_abort()
        self._gen = None
        axis.set_mode(AxisMode.VELOCITY)
        axis.velocity_accel_mm_s2 = decel_mm_s2
        self._set_velocity_target(0.0)
        axis.set_following_error_window(math.inf, 0)

    def _requested_mode(self) -> int:
        return self.dictionary.get(0x6060)

    def _apply_mode(self, mode: int) -> None:
        """Make ``mode`` the running mode (0x6061); drives the axis when enabled."""
        od, axis = self.dictionary, self.axis
        if self._scope.running:
            self._scope_abort()                 # a mode change ends a generator run
        self._mode = mode
        od.set(0x6061, mode)
        self._gen = None
        self._pp_ack = False
        if self._state is not State.OPERATION_ENABLED:
            return
        window_um = od.get(0x6065)
        if mode in (MODE_PP, MODE_CSP, TEST_RUN_MODE, 0) and window_um != _FOLLOWING_OFF:
            axis.set_following_error_window(window_um / 1000.0, od.get(0x6066))
        else:
            axis.set_following_error_window(math.inf, 0)
        if mode == MODE_PP:
            axis.set_mode(AxisMode.POSITION)
            self._gen = _ProfileGenerator(axis.cmd_pos_mm, 0.0)
        elif mode in (MODE_PV, MODE_CSV):
            axis.set_mode(AxisMode.VELOCITY)
            axis.velocity_accel_mm_s2 = od.get(0x6083) / 1000.0 if mode == MODE_PV else 0.0
            self._set_velocity_target(0.0 if self._halted else od.get(0x60FF) / 1000.0)
        elif mode == MODE_CST:
            axis.set_mode(AxisMode.TORQUE)
            axis.set_torque_target(od.get(0x6071) / 10.0)
        elif mode == TEST_RUN_MODE:
            try:
                self._running_cfg = self._test_run_config()
                axis.start_program(self._running_cfg)
            except ProgramError:
                axis.set_mode(AxisMode.POSITION)     # hold; the master sees no motion
        else:   # CSP (follows 0x607A from its next write) and "no mode": hold position
            axis.set_mode(AxisMode.POSITION)

    def _test_run_config(self) -> TestRunConfig:
        od = self.dictionary

        def get(sub: int) -> int:
            return od.get((TEST_RUN_INDEX, sub))

        return TestRunConfig(program=get(1), stroke_mm=float(get(2)),
                             speed1_mm_s=float(get(3)), speed2_mm_s=float(get(4)),
                             accel_mm_s2=float(get(5)), dwell_ms=float(get(6)),
                             step_mm=float(get(7)))

    def _mode_bits(self, cw: int, prev: int) -> None:
        """Halt (bit 8) and the PP set-point handshake (bits 4, 6) in OPERATION ENABLED."""
        od, axis, mode = self.dictionary, self.axis, self._mode
        halt = bool(cw & CW_HALT)
        if halt != self._halted:
            self._halted = halt
            if mode == MODE_PV:
                self._set_velocity_target(0.0 if halt else od.get(0x60FF) / 1000.0)
            elif mode == MODE_PP and halt and self._gen is not None:
                self._gen.stop(od.get(0x6084) / 1000.0)
        gen = self._gen
        if mode != MODE_PP or gen is None:
            return
        if cw & CW_NEW_SETPOINT and not prev & CW_NEW_SETPOINT and not halt:
            target = od.get(0x607A) / 1000.0
            if cw & CW_RELATIVE:
                target += gen.target
            gen.move(target, od.get(0x6081) / 1000.0, od.get(0x6083) / 1000.0,
                     od.get(0x6084) / 1000.0)
            self._pp_ack = True
        elif not cw & CW_NEW_SETPOINT:
            self._pp_ack = False

    # ------------------------------------------------------------------ faults
    def _fault(self, code: int, register: int, manufacturer: bytes = b"",
               wall_limit: bool = False) -> None:
        if self._state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
            return
        if self._scope.running:
            self._scope_abort()
        od = self.dictionary
        self._fault_code = int(code)
        od.set(0x603F, int(code))
        od.set(0x1001, int(register))
        self._send_emcy(int(code), int(register), manufacturer)
        self._state = State.FAULT_REACTION_ACTIVE                   # transition 13
        self._fault_sim_t0 = self.axis.t_s
        self._fault_wall_t0 = time.monotonic()
        self._fault_wall_limit = wall_limit
        if self.axis.enabled:
            self._decelerate(od.get(0x6085) / 1000.0)
        else:
            self._end_fault_reaction()

    def _end_fault_reaction(self) -> None:
        self._disable()
        self._state = State.FAULT                                   # transition 14

    def _fault_reset(self) -> None:
        self.axis.clear_faults()
        self._fault_code = 0
        self.dictionary.set(0x603F, 0)
        self.dictionary.set(0x1001, 0)
        self._send_emcy(EmcyCode.NO_ERROR, 0)
        self._state = State.SWITCH_ON_DISABLED                      # transition 15

    def _send_emcy(self, code: int, register: int, manufacturer: bytes = b"") -> None:
        if self._nmt.state not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            return
        self.counters.emcys += 1
        self._send(self._emcy_id, build_emcy(int(code), int(register), manufacturer))

    # ------------------------------------------------------------------ statusword
    def _statusword(self) -> int:
        state = self._state
        sw = _STATE_BITS[state] | SW_REMOTE
        if state is State.OPERATION_ENABLED:
            sw |= self._operation_bits()
        elif state in (State.FAULT, State.FAULT_REACTION_ACTIVE) \
                and self._fault_code == EmcyCode.FOLLOWING_ERROR:
            sw |= SW_FOLLOWING_ERROR
        return sw

    def _operation_bits(self) -> int:
        """Statusword bits 10-13 in OPERATION ENABLED."""
        od, axis, mode = self.dictionary, self.axis, self._mode
        sw = 0
        if mode == MODE_PP:
            gen = self._gen
            if (gen is None or gen.done) and \
                    abs(axis.following_error_mm) * 1000.0 <= od.get(0x6067):
                sw |= SW_TARGET_REACHED
            if self._pp_ack:
                sw |= SW_SETPOINT_ACK
        elif mode in (MODE_PV, MODE_CSV):
            target = 0.0 if self._halted else od.get(0x60FF) / 1000.0
            if abs(axis.act_vel_mm_s - target) < _PV_WINDOW_MM_S:
                sw |= SW_TARGET_REACHED
            if mode == MODE_CSV:
                sw |= SW_SETPOINT_ACK
        elif mode in (MODE_CSP, MODE_CST):
            sw |= SW_SETPOINT_ACK
        elif mode == TEST_RUN_MODE and not axis.program_running:
            sw |= SW_TARGET_REACHED
        if axis.torque_limited:
            sw |= SW_INTERNAL_LIMIT
        window = od.get(0x6065)
        if mode in (MODE_PP, MODE_CSP, TEST_RUN_MODE) and window != _FOLLOWING_OFF \
                and abs(axis.following_error_mm) * 1000.0 > window:
            sw |= SW_FOLLOWING_ERROR
        return sw

    # ------------------------------------------------------------------ resets (NMT)
    def _restore(self, lo: int, hi: int) -> None:
        od = self.dictionary
        for (index, sub), value in self._factory_values.items():
            if lo <= index <= hi:
                od.set((index, sub), value)

    def _reset_communication(self) -> None:
        self._restore(0x1000, 0x1FFF)
        self._pdo.reset()
        self._hb.set_period(self.dictionary.get(0x1017))
        self._hb_consumer.configure([])

    def _reset_node(self) -> None:
        """Reset application: every object to its power-on value, parameters from the file."""
        self._restore(0x2000, 0x9FFF)
        raw = factory_raw()
        if self.params_file is not None:
            try:
                raw.update(read_params_file(self.params_file))
            except DeviceConfigError:
                self.counters.handler_errors += 1
        self._staged.clear()
        self._staging = False
        self._set_active(raw)
        self.axis.set_log_period(self.dictionary.get((LOG_INDEX, 6)))
        self._reset_application_state()
        self.axis.clear_faults()
        self._reset_communication()

    # ------------------------------------------------------------------ parameters
    def _set_active(self, raw: dict[int, int]) -> None:
        """Make ``raw`` the active set: the OD shows it, the axis takes it at the next step."""
        params_from_raw(raw)                       # refuses an impossible set before storing
        self._active_raw = dict(raw)
        for index, value in raw.items():
            self.dictionary.set(index, value)
        self._pending_raw = dict(raw)

    def _on_param_write(self, index: int, value: int) -> None:
        if self._staging:
            self._staged[index] = value
            return
        new = dict(self._active_raw)
        new[index] = value
        try:
            params_from_raw(new)
        except ParamError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, index, 0, str(exc)) from None
        self._active_raw = new
        self._pending_raw = dict(new)

    def _on_stage_mode(self, value: int) -> None:
        if not value:
            self._discard()
        self._staging = bool(value)

    def _on_commit(self, value: int) -> None:
        if not self._staged:
            return
        new = dict(self._active_raw)
        new.update(self._staged)
        try:
            params_from_raw(new)
        except ParamError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, STAGING_INDEX, 2, str(exc)) from None
        self._staged.clear()
        self._active_raw = new
        self._pending_raw = dict(new)

    def _discard(self, value: int = 1) -> None:
        for index in self._staged:
            self.dictionary.set(index, self._active_raw[index])
        self._staged.clear()

    def _param_set_counter(self) -> int:
        return (self.axis.param_set + (1 if self._pending_raw is not None else 0)) & 0xFFFF

    def _on_save(self, value: int) -> None:
        if value != SAVE_SIGNATURE:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                'write 0x65766173 ("save") to store the parameters')
        if self.params_file is None:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                "the emulator was started without a --params file")
        try:
            write_params_file(self.params_file, self._active_raw)
        except OSError as exc:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, SAVE_INDEX, 1,
                                f"cannot write {self.params_file}: {exc.strerror}") from None

    def _on_load(self, value: int) -> None:
        if value != LOAD_SIGNATURE:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, LOAD_INDEX, 1,
                                'write 0x64616F6C ("load") to restore the defaults')
        self._staged.clear()
        self._set_active(factory_raw())

    # ------------------------------------------------------------------ log
    def _on_log_read_seq(self, value: int) -> None:
        log = self.axis.log
        oldest = max(0, log.oldest_seq)
        if value < oldest:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_LOW, LOG_INDEX, 1,
                                f"record {value} was overwritten; the oldest held is {oldest}")
        if value > log.newest_seq + 1:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_HIGH, LOG_INDEX, 1,
                                f"record {value} does not exist yet; the newest is "
                                f"{log.newest_seq}")
        self._log_read_seq = value

    def _log_records(self) -> bytes:
        max_count = self.dictionary.get((LOG_INDEX, 5))
        try:
            data = self.axis.log.read_bytes(self._log_read_seq, max_count)
        except LogRangeError as exc:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, LOG_INDEX, 2, str(exc)) from None
        self._log_read_seq += len(data) // LOG_RECORD_SIZE
        return data

    def _on_log_period(self, value: int) -> None:
        self.axis.set_log_period(value)

    # ------------------------------------------------------------------ generator and trace
    def _set_velocity_target(self, vel_mm_s: float) -> None:
        """The velocity target of PV/CSV (0x60FF, 0 when halted): the generator's offset."""
        self._vel_offset_mm_s = vel_mm_s
        self.axis.set_velocity_target(vel_mm_s)

    def _scope_allowed(self) -> bool:
        return (self._state is State.OPERATION_ENABLED and self._mode in (MODE_PV, MODE_CSV)
                and self.axis.enabled and self.axis.mode == AxisMode.VELOCITY)

    def _scope_abort(self) -> None:
        self._scope.abort()
        self._scope_end()

    def _scope_end(self) -> None:
        """The generator stopped (done or aborted): the command is 0x60FF (the offset) again."""
        axis = self.axis
        if self._zhao:
            axis.stop_sine()
        axis.set_velocity_target(self._vel_offset_mm_s)
        axis.velocity_accel_mm_s2 = (self.dictionary.get(0x6083) / 1000.0
                                     if self._mode == MODE_PV else 0.0)

    def _on_generator_control(self, value: int) -> None:
        scope, od = self._scope, self.dictionary
        if value == 0:
            was_running = scope.running
            scope.stop()
            if was_running:
                self._scope_end()
            return
        if not (self._state is State.OPERATION_ENABLED and self._mode in (MODE_PV, MODE_CSV)):
            raise SdoAbortError(
                SdoAbortCode.CANNOT_STORE_DEVICE_STATE, GENERATOR_INDEX, 4,
                f"the generator starts only in OPERATION ENABLED with mode PV (3) or CSV (9); "
                f"the drive is in {self._state.name} with mode {self._mode}: enable it in "
                f"velocity mode first")
        try:
            scope.start(od.get((GENERATOR_INDEX, 1)) / 1000.0, od.get((GENERATOR_INDEX, 2)),
                        od.get((GENERATOR_INDEX, 3)), od.get((TRACE_INDEX, 1)),
                        od.get((TRACE_INDEX, 2)))
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, GENERATOR_INDEX, 4, str(exc)) from None
        # the command is exactly 0x60FF + the sine: no PV ramp while the generator runs
        self.axis.velocity_accel_mm_s2 = 0.0
        if self._zhao:
            self.axis.start_sine(scope.amplitude_mm_s, scope.freq_hz)

    def _on_generator_frequency(self, value: int) -> None:
        try:
            check_frequency(value, self.dictionary.get((TRACE_INDEX, 1)))
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, GENERATOR_INDEX, 2, str(exc)) from None

    def _on_trace_rate(self, value: int) -> None:
        if self._scope.running:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE_DEVICE_STATE, TRACE_INDEX, 1,
                                "the trace rate cannot change while the generator runs: "
                                "stop it (0x2F20:4 = 0) or wait for status 3")
        try:
            check_trace_rate(value, self._servo_rate_hz)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, TRACE_INDEX, 1, str(exc)) from None

    def _on_trace_offset(self, value: int) -> None:
        try:
            self._scope.set_read_offset(value)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, TRACE_INDEX, 5, str(exc)) from None

    def _trace_data(self) -> bytes:
        return self._scope.read(self.dictionary.get((TRACE_INDEX, 7)))

    # ------------------------------------------------------------------ hooks
    def _install_hooks(self) -> None:  # noqa: C901 - one table of wiring
        od, axis = self.dictionary, self.axis

        def on_write(key, fn) -> None:
            """Hooks run under the device lock: a write from another thread than the device
            loop (a test, a second SDO server) never interleaves with a cycle."""
            def locked(value, fn=fn) -> None:
                with self._lock:
                    fn(value)
            od.on_write(key, locked)

        def clamp(value: float, lo: int, hi: int) -> int:
            if value != value:          # NaN
                return 0
            return max(lo, min(hi, int(round(value))))

        i32, i16 = (-(2**31), 2**31 - 1), (-(2**15), 2**15 - 1)
        counts_per_mm = self.plant.sensor.encoder_counts_per_rev / self.plant.bus_lead_mm
        live = {
            0x6041: self._statusword,
            0x6062: lambda: clamp(axis.cmd_pos_mm * 1000.0, *i32),
            0x6063: lambda: clamp(axis.act_pos_mm * counts_per_mm, *i32),
            0x6064: lambda: clamp(axis.act_pos_mm * 1000.0, *i32),
            0x606B: lambda: clamp(axis.cmd_vel_mm_s * 1000.0, *i32),
            0x606C: lambda: clamp(axis.act_vel_mm_s * 1000.0, *i32),
            0x6074: lambda: clamp(axis.trq_demand_pct * 10.0, *i16),
            0x6077: lambda: clamp(axis.act_trq_pct * 10.0, *i16),
            0x60F4: lambda: clamp(axis.following_error_mm * 1000.0, *i32),
            (STAGING_INDEX, 4): self._param_set_counter,
            (LOG_INDEX, 1): lambda: self._log_read_seq,
            (LOG_INDEX, 2): self._log_records,
            (LOG_INDEX, 3): lambda: axis.log.newest_seq & 0xFFFFFFFF,
            (LOG_INDEX, 4): lambda: axis.log.oldest_seq & 0xFFFFFFFF,
            (GENERATOR_INDEX, 4): lambda: 1 if self._scope.running else 0,
            (GENERATOR_INDEX, 5): lambda: int(self._scope.status),
            (TRACE_INDEX, 3): lambda: self._scope.trace.recorded,
            (TRACE_INDEX, 5): lambda: self._scope.read_offset,
            (TRACE_INDEX, 6): self._trace_data,
        }
        for key, fn in live.items():
            od.on_read(key, fn)

        for index in PARAM_INDICES:
            on_write(index, lambda v, i=index: self._on_param_write(i, v))
        on_write((STAGING_INDEX, 1), self._on_stage_mode)
        on_write((STAGING_INDEX, 2), self._on_commit)
        on_write((STAGING_INDEX, 3), self._discard)
        on_write((SAVE_INDEX, 1), self._on_save)
        on_write((LOAD_INDEX, 1), self._on_load)
        on_write((LOG_INDEX, 1), self._on_log_read_seq)
        on_write((LOG_INDEX, 6), self._on_log_period)
        on_write((GENERATOR_INDEX, 2), self._on_generator_frequency)
        on_write((GENERATOR_INDEX, 4), self._on_generator_control)
        on_write((TRACE_INDEX, 1), self._on_trace_rate)
        on_write((TRACE_INDEX, 5), self._on_trace_offset)

        def cycle_period(value: int) -> None:
            steps = value / self._servo_period_us
            if value <= 0 or abs(steps - round(steps)) > 1e-9:
                raise SdoAbortError(SdoAbortCode.VALUE_RANGE, 0x1006, 0,
                                    f"must be a positive multiple of the servo period "
                                    f"({self._servo_period_us:g} us)")
        on_write(0x1006, cycle_period)
        on_write(0x1017, lambda v: self._hb.set_period(v))
        for sub in range(1, 5):
            def consumer(value: int, sub=sub) -> None:
                entries = [od.get((0x1016, s)) for s in range(1, 5)]
                entries[sub - 1] = value
                try:
                    self._hb_consumer.configure(entries)
                except SdoAbortError as exc:     # name the sub-index that was written
                    raise SdoAbortError(exc.code, 0x1016, sub, exc.detail) from None
            on_write((0x1016, sub), consumer)

        on_write(0x6040, self._on_controlword)

        def mode(value: int) -> None:
            if value != 0 and value not in self._supported_modes:
                modes = ", ".join(str(m) for m in self._supported_modes)
                raise SdoAbortError(SdoAbortCode.VALUE_RANGE, 0x6060, 0,
                                    f"mode {value} is not supported by this drive (0x6502); "
                                    f"use one of {modes}")
            if value != self._mode:
                self._apply_mode(value)
            elif value == TEST_RUN_MODE and self._state is State.OPERATION_ENABLED and (
                    not axis.program_running or self._test_run_config() != self._running_cfg):
                self._apply_mode(value)      # -1 again: (re)start the program of 0x2E00
        on_write(0x6060, mode)

        def target_position(value: int) -> None:
            if self._state is State.OPERATION_ENABLED and self._mode == MODE_CSP:
                axis.set_position_target(value / 1000.0)
        on_write(0x607A, target_position)

        def target_velocity(value: int) -> None:
            if self._state is State.OPERATION_ENABLED and self._mode in (MODE_PV, MODE_CSV) \
                    and not self._halted:
                self._set_velocity_target(value / 1000.0)
        on_write(0x60FF, target_velocity)

        def target_torque(value: int) -> None:
            if self._state is State.OPERATION_ENABLED and self._mode == MODE_CST:
                axis.set_torque_target(value / 10.0)
        on_write(0x6071, target_torque)

        def profile_accel(value: int) -> None:
            if self._state is State.OPERATION_ENABLED and self._mode == MODE_PV \
                    and not self._scope.running:
                axis.velocity_accel_mm_s2 = value / 1000.0
        on_write(0x6083, profile_accel)

        def following(window_um: int | None = None, timeout_ms: int | None = None) -> None:
            window_um = od.get(0x6065) if window_um is None else window_um
            timeout_ms = od.get(0x6066) if timeout_ms is None else timeout_ms
            if self._state is State.OPERATION_ENABLED and \
                    self._mode in (MODE_PP, MODE_CSP, TEST_RUN_MODE, 0):
                axis.set_following_error_window(
                    math.inf if window_um == _FOLLOWING_OFF else window_um / 1000.0, timeout_ms)
        on_write(0x6065, lambda v: following(window_um=v))
        on_write(0x6066, lambda v: following(timeout_ms=v))
