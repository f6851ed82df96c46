"""A DriveLink to an emulated axis in this process: no bus, the session at the axis' full speed.

``SimLink(plant)`` drives a :class:`drive_emulator.axis.ServoAxis` directly, so that the shipped
``TuningSession`` can be run on many plants quickly (``tools.emulated.evaluate``) and compared
with the same session over a bus. It keeps to what the drive shows on the bus
(``drive_emulator.device``, sync timing):

- parameters are raw integers at the profile's indices (``tools/profiles/emulated_drive.toml``),
  held in the drive's raw table and handed to the axis as ``params_from_raw(raw)``, so values,
  resolution and range checks are the device's; ``apply_raw`` stages, commits and reads back;
  a committed set waits for the next cycle boundary, and the parameter-set counter is the axis'
  applied count plus one while a set waits (0x3FFF:04);
- time advances in whole communication cycles (0x1006, 10 ms by default), each cycle the servo
  steps of one SYNC followed by the device's supervision, as a sync-timing drive does per SYNC;
- the CiA 402 state machine of ``protocol.cia402`` on controlword writes, with the test-run
  mode (-1) as the mode of operation; a following-error or over-speed fault decelerates the
  axis with 0x6085 and ends in FAULT at standstill or after 1 s, as on the device;
- the log is the axis' own ring buffer (the device's 20,000 records), read by sequence number;
  a record overwritten before it was read raises LogOverrun.

- ``fast_look(seconds)`` is ``advance(seconds)`` with the drive's free-running capture
  (0x2F31, the same ``drive_emulator.scope.Capture``) recording the servo band.

What a tuning session does not use (PDO, SDO, NMT, heartbeats, the other modes of operation,
the generator and trace) is not here: for those, run the session against ``DriveEmulator`` over a bus.
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.dictionary import build_dictionary
from drive_emulator.params import ParamError, factory_raw, params_from_raw, spec_for
from drive_emulator.plant import Plant
from drive_emulator.programs import ProgramError, TestRunConfig
from drive_emulator.scope import Capture
from protocol.cia402 import Cia402State, StatuswordBit, next_state, statusword_bits
from protocol.vendor import CAPTURE_CAPACITY
from tools import interrupt
from tools.links.base import (ApplyError, DriveLink, DriveLost, FastLook, Identity, LinkError,
                              LogOverrun, fast_look_plan)
from tools.profiles.profile import DriveProfile, ParamMap

State = Cia402State

LOG_CAPACITY_RECORDS = 20000       # as the device's log ring (drive_emulator.device)
FAULT_REACTION_S = 1.0             # longest deceleration before the power stage goes off [s]
TEST_RUN_MODE = -1                 # the manufacturer mode of the test-run programs
_FOLLOWING_OFF = 0xFFFFFFFF        # 0x6065 value: following-error monitoring off
_FAULT_FOLLOWING, _FAULT_OVERSPEED = 0x8611, 0x8400   # 0x603F codes (CiA 402)

# statusword bit 4 (voltage enabled) is on where the power stage has voltage (as the device)
_VOLTAGE_STATES = (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                   State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)
_STATE_BITS = {s: statusword_bits(s) | (StatuswordBit.VOLTAGE_ENABLED if s in _VOLTAGE_STATES
                                        else 0) | StatuswordBit.REMOTE for s in State}


class SimLink(DriveLink):
    """The emulated servo drive's axis, reached by direct calls (see the module docstring).

    ``plant``: the truth (default ``Plant.default()``); ``seed``: the axis' noise seed (as
    ``DriveEmulator(seed=...)``); ``params_raw``: a starting set {index: raw} over the factory
    set (as the device's --params file); ``profile``: the drive profile the session uses.
    """

    def __init__(self, plant: Plant | None = None, *, seed: int | None = 1,
                 profile: DriveProfile | None = None, node_id: int = 1,
                 params_raw: dict[int, int] | None = None, log_period_ms: int = 100) -> None:
        self.plant = Plant.default() if plant is None else plant
        if self.plant.is_zhao:
            raise LinkError("SimLink runs the cascade axis (ServoAxis); the Zhao et al. model "
                            "has no test-run programs: use DriveEmulator over a bus")
        self.profile = profile or DriveProfile.default()
        self.node_id = node_id
        self.description = f"simulated drive (in-process, node {node_id}, no bus)"
        # The device's object dictionary, for its defaults only (identity, cycle period,
        # following-error window, quick-stop deceleration, test-run sub-entries).
        self._od = build_dictionary(node_id)
        raw = factory_raw()
        try:
            if params_raw:
                raw.update({int(i): int(v) for i, v in params_raw.items()})
            params = params_from_raw(raw)
        except ParamError as exc:
            raise LinkError(f"{self.description}: bad starting parameters: {exc}") from None
        self._raw = raw                       # the active set {index: raw}
        self._staged: dict[int, int] = {}      # written during apply_raw, not committed yet
        self._pending = False                 # a committed set waits for the next cycle
        self.axis = ServoAxis(self.plant, params, seed=seed, log_capacity=LOG_CAPACITY_RECORDS)
        self.axis.set_log_period(log_period_ms)
        self.axis.statusword_provider = self.statusword
        self._capture = Capture(self.axis.servo_rate_hz)       # as the device's 0x2F31
        self.axis.capture = self._capture
        period_us = int(self._od.get(0x1006))
        self.cycle_steps = max(1, int(round(period_us / 1e6 / self.axis.servo_dt_s)))
        self._state = State.SWITCH_ON_DISABLED
        self._cw_prev = 0
        self._mode = 0
        self._program = int(self._od.get((0x2E00, 1)))
        self._fault_code = 0
        self._reaction_t0_s = 0.0
        self._closed = False

    # -- identity, liveness ---------------------------------------------------------------
    def identify(self) -> Identity:
        od = self._od
        return Identity(*(int(od.get((0x1018, sub))) for sub in (1, 2, 3, 4)),
                        str(od.get(0x1008)))

    def check_alive(self) -> None:
        if self._closed:
            raise DriveLost(f"{self.description} was closed")

    def close(self) -> None:
        self._closed = True

    # -- parameters -----------------------------------------------------------------------
    def _index(self, pm: ParamMap) -> int:
        if pm.subindex != 0 or pm.index not in self._raw:
            raise LinkError(f"{self.description} has no parameter at 0x{pm.index:04X}:"
                            f"{pm.subindex:02X} ({pm.name}): check the profile")
        return pm.index

    def read_raw(self, pm: ParamMap) -> int:
        index = self._index(pm)
        return int(self._staged.get(index, self._raw[index]))

    def param_set_counter(self) -> int:
        return (self.axis.param_set + (1 if self._pending else 0)) & 0xFFFF

    def apply_raw(self, values: dict[str, int]) -> int:
        """Stage every value, commit them as one set (range-checked as the device does), read
        them back; the set reaches the axis at the next cycle boundary."""
        self.check_alive()
        try:
            for name, raw in values.items():
                index = self._index(self.profile.params[name])
                spec = spec_for(index)
                if not spec.min_raw <= int(raw) <= spec.max_raw:
                    raise ApplyError(
                        f"{self.description} refused a parameter write: 0x{index:04X}:00 "
                        f"value {raw} outside {spec.min_raw}..{spec.max_raw} ({spec.name})")
                self._staged[index] = int(raw)
            new = dict(self._raw)
            new.update(self._staged)
            try:
                params_from_raw(new)
            except ParamError as exc:
                raise ApplyError(f"{self.description} refused the parameter set: {exc}") \
                    from None
        finally:
            self._staged.clear()          # committed or discarded: nothing stays staged
        self._raw = new
        self._pending = True
        for name, raw in values.items():
            got = self.read_raw(self.profile.params[name])
            if got != raw:
                raise ApplyError(f"{self.description}: read-back of {name} gave {got}, "
                                 f"wrote {raw}")
        return self.param_set_counter()

    # -- log ------------------------------------------------------------------------------
    def log_bounds(self) -> tuple[int, int]:
        log = self.axis.log
        return int(log.oldest_seq), int(log.newest_seq)

    def read_log(self, from_seq: int, max_count: int) -> np.ndarray:
        log = self.axis.log
        if from_seq < max(0, log.oldest_seq):
            raise LogOverrun(f"{self.description}: log record {from_seq} was overwritten "
                             f"before it was read (the oldest held is {log.oldest_seq})")
        if from_seq > log.newest_seq + 1:
            raise LinkError(f"{self.description}: log record {from_seq} does not exist yet "
                            f"(the newest is {log.newest_seq})")
        return log.records(from_seq, max(0, int(max_count)))

    # -- CiA 402 --------------------------------------------------------------------------
    def statusword(self) -> int:
        state = self._state
        sw = _STATE_BITS[state]
        if state is State.OPERATION_ENABLED:
            axis = self.axis
            if self._mode == TEST_RUN_MODE and not axis.program_running:
                sw |= StatuswordBit.TARGET_REACHED
            if axis.torque_limited:
                sw |= StatuswordBit.INTERNAL_LIMIT
            window_um = int(self._od.get(0x6065))
            if self._mode == TEST_RUN_MODE and window_um != _FOLLOWING_OFF \
                    and abs(axis.following_error_mm) * 1000.0 > window_um:
                sw |= StatuswordBit.FOLLOWING_ERROR
        elif state in (State.FAULT, State.FAULT_REACTION_ACTIVE) \
                and self._fault_code == _FAULT_FOLLOWING:
            sw |= StatuswordBit.FOLLOWING_ERROR
        return int(sw)

    def write_controlword(self, value: int) -> None:
        self.check_alive()
        prev, self._cw_prev = self._cw_prev, int(value)
        if self._state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
            return                                   # the device ignores the controlword here
        option = int(self._od.get(0x605A))
        new, number = next_state(self._state, int(value), prev, quick_stop_option=option)
        if number is None:
            return
        self._transition(new, number)
        if number == 3:      # "enable operation" in READY TO SWITCH ON: 3, then 4 at once
            new, number = next_state(self._state, int(value), int(value),
                                     quick_stop_option=option)
            if number == 4:
                self._transition(new, number)

    def _transition(self, new: State, number: int) -> None:
        self._state = new
        if number in (4, 16):
            if not self.axis.enabled:
                self.axis.set_enabled(True)
            self._start_mode()
        elif number in (5, 8, 9, 12):
            self.axis.set_enabled(False)
        elif number == 11:                            # quick stop
            if int(self._od.get(0x605A)) == 0:
                self.axis.set_enabled(False)
                self._state = State.SWITCH_ON_DISABLED   # transition 12 at once
            else:
                self._decelerate()
                self._reaction_t0_s = self.axis.t_s
        elif number == 15:
            self.axis.clear_faults()
            self._fault_code = 0

    def start_program(self, program: str) -> None:
        self.check_alive()
        number = self.program_number(program)
        running = self._mode == TEST_RUN_MODE and self.axis.program_running
        if running and number == self._program:
            return                          # the device does not restart a running program
        self._program = number
        self._mode = TEST_RUN_MODE
        if self._state is State.OPERATION_ENABLED:
            self._start_mode()

    def _start_mode(self) -> None:
        """Run the mode of operation in OPERATION ENABLED: the test-run program, else hold."""
        od, axis = self._od, self.axis
        window_um = int(od.get(0x6065))
        axis.set_following_error_window(
            math.inf if window_um == _FOLLOWING_OFF else window_um / 1000.0, od.get(0x6066))
        if self._mode != TEST_RUN_MODE:
            axis.set_mode(AxisMode.POSITION)
            return
        try:
            axis.start_program(self._test_run_config())
        except ProgramError:
            axis.set_mode(AxisMode.POSITION)           # hold; the master sees no motion

    def _test_run_config(self) -> TestRunConfig:
        def get(sub: int) -> float:
            return float(self._od.get((0x2E00, sub)))

        return TestRunConfig(program=self._program, stroke_mm=get(2), speed1_mm_s=get(3),
                             speed2_mm_s=get(4), accel_mm_s2=get(5), dwell_ms=get(6),
                             step_mm=get(7))

    def _decelerate(self) -> None:
        """Velocity control to rest with the quick-stop deceleration 0x6085 (um/s^2)."""
        axis = self.axis
        axis.set_mode(AxisMode.VELOCITY)
        axis.velocity_accel_mm_s2 = int(self._od.get(0x6085)) / 1000.0
        axis.set_velocity_target(0.0)
        axis.set_following_error_window(math.inf, 0)

    # -- the fast look ----------------------------------------------------------------------
    def fast_look(self, seconds: float) -> FastLook:
        """``advance(seconds)`` with the drive's capture (0x2F31's logic, the same
        ``drive_emulator.scope.Capture``) recording at the servo rate, or the highest integer
        fraction of it that fits the capture; the samples are the float32 values the device
        would upload."""
        axis = self.axis
        cycles = max(1, int(round(seconds / (self.cycle_steps * axis.servo_dt_s))))
        drive_s = cycles * self.cycle_steps * axis.servo_dt_s
        rate_hz, n = fast_look_plan(drive_s, axis.servo_rate_hz, CAPTURE_CAPACITY)
        capture = self._capture
        capture.start(rate_hz, n)
        try:
            self.advance(drive_s)
        finally:
            capture.stop()
        return FastLook.from_samples(capture.rate_hz, capture.samples())

    # -- time -----------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Whole communication cycles of drive time, each followed by the supervision."""
        interrupt.check()
        self.check_alive()
        axis = self.axis
        for _ in range(max(1, int(round(seconds / (self.cycle_steps * axis.servo_dt_s))))):
            if self._pending:
                axis.set_params(params_from_raw(self._raw))   # applies at this boundary
                self._pending = False
            axis.run_steps(self.cycle_steps)
            self._supervise()

    def _supervise(self) -> None:
        axis, state = self.axis, self._state
        if state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            if axis.following_error_fault:
                self._fault(_FAULT_FOLLOWING)
            elif axis.overspeed:
                self._fault(_FAULT_OVERSPEED)
        holds = 5 <= int(self._od.get(0x605A)) <= 8       # quick stop option: stay stopped
        if self._state is State.FAULT_REACTION_ACTIVE or (
                self._state is State.QUICK_STOP_ACTIVE and not holds):
            stopped = axis.at_standstill and abs(axis.cmd_vel_mm_s) < 1e-6
            if stopped or axis.t_s - self._reaction_t0_s > FAULT_REACTION_S:
                axis.set_enabled(False)
                self._state = (State.FAULT if self._state is State.FAULT_REACTION_ACTIVE
                               else State.SWITCH_ON_DISABLED)       # transition 14 / 12

    def _fault(self, code: int) -> None:
        self._fault_code = code
        self._state = State.FAULT_REACTION_ACTIVE                   # transition 13
        self._reaction_t0_s = self.axis.t_s
        if self.axis.enabled:
            self._decelerate()
