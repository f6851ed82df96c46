"""The CiA 402 drive behind the node: power state machine, modes, PP generator, faults, scope run.

``Cia402Drive`` turns what a master writes (controlword, modes of operation, targets) into
commands of the axis, simulates servo cycles (``advance``) and supervises them (following
error, over-speed, the end of a fault reaction or quick stop), and computes the statusword.
It knows nothing of the bus: the node (``drive_emulator.device``) calls it under its lock and
gives it a function that sends an EMCY. The axis behind it is either kind (``drive_emulator.
axes``); everything that differs between them is behind the axis interface.

Decisions where CiA 402 leaves room (also in docs/emulator_device.md):

- The state machine is evaluated when the controlword arrives (not at the next SYNC), so a
  master can walk the states by SDO without sending SYNCs.
- Fault reaction (following error 0x8611, over-speed 0x8400, heartbeat loss 0x8130): EMCY,
  0x603F and 0x1001 are set, the axis decelerates with 0x6085 in velocity control and is
  disabled at standstill (or after 1 s of simulated time) -> FAULT. After heartbeat loss in
  sync timing no SYNC may come any more, so the reaction is also ended after 1 s of wall time
  (``check_wall_time``).
- Abort connection (0x6007, default 1 = fault): see ``abort_connection``; the node calls it on
  NMT STOPPED and on heartbeat loss.
- The signal generator (0x2F20) runs only in OPERATION ENABLED in PV or CSV; leaving that
  state or mode, or a fault, aborts it.
- The capture (0x2F31) is free-running: it starts in any state and mode and nothing but a
  write of 0 or the end of its count stops it (a fault, a mode change or a disable do not).
"""

from __future__ import annotations

import math
import time
from typing import Callable

from protocol.cia402 import Cia402State, ControlwordBit, StatuswordBit, next_state, statusword_bits
from protocol.emcy import EmcyCode, ErrorRegister
from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.od import ObjectDictionary
from protocol.vendor import (CAPTURE_INDEX, GENERATOR_INDEX, TEST_RUN_INDEX, TEST_RUN_MODE,
                             TRACE_INDEX, CaptureSub, GeneratorSub, TestRunSub, TraceSub)

from drive_emulator.axis import AxisBase, AxisMode
from drive_emulator.dictionary import MODE_CSP, MODE_CST, MODE_CSV, MODE_PP, MODE_PV
from drive_emulator.programs import ProgramError, TestRunConfig
from drive_emulator.scope import Capture, Scope, ScopeError, check_frequency, check_trace_rate

__all__ = ["Cia402Drive", "ProfileGenerator", "State"]

State = Cia402State      # the power states, from protocol.cia402

FAULT_REACTION_SIM_S = 1.0      # longest deceleration before the power stage is switched off
FAULT_REACTION_WALL_S = 1.0     # ... after heartbeat loss in sync timing (no SYNC may come)
FOLLOWING_OFF = 0xFFFFFFFF      # 0x6065 value: following-error monitoring off
_POSITION_MODES = (MODE_PP, MODE_CSP, TEST_RUN_MODE, 0)   # following error supervised
_VELOCITY_MODES = (MODE_PV, MODE_CSV)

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

SendEmcy = Callable[[int, int, bytes], None]


class ProfileGenerator:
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


class Cia402Drive:
    """The CiA 402 application of one drive: ``dictionary`` and ``axis`` are shared with the
    node; ``send_emcy(code, register, manufacturer)`` reports a fault on the bus."""

    def __init__(self, dictionary: ObjectDictionary, axis: AxisBase,
                 send_emcy: SendEmcy) -> None:
        self.dictionary = dictionary
        self.axis = axis
        self._send_emcy = send_emcy
        self.reset()

    def reset(self) -> None:
        """Power-on state (NMT reset node): transitions 0 and 1 happen at once."""
        self.state = State.SWITCH_ON_DISABLED
        self.mode = 0
        self.halted = False
        self.running_cfg: TestRunConfig | None = None   # the test-run program last started
        self.scope = Scope(self.axis.servo_rate_hz)
        self.capture = Capture(self.axis.servo_rate_hz)
        self.axis.capture = self.capture
        self._cw_prev = 0
        self._gen: ProfileGenerator | None = None
        self._pp_ack = False
        self._fault_code = 0
        self._fault_register = 0     # 0x1001 bits of the drive fault
        self.comm_register = 0       # 0x1001 bits of the node's communication errors
        self._fault_sim_t0 = 0.0
        self._fault_wall_t0 = 0.0
        self._fault_wall_limit = False
        self._qs_sim_t0 = 0.0
        self._vel_offset_mm_s = 0.0
        self._reset_velocity_window()
        self.axis.set_enabled(False)

    # ------------------------------------------------------------------ the controlword
    def on_controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        state = self.state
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
                new, transition = next_state(self.state, cw, cw, quick_stop_option=option)
                if transition == 4:
                    self._transition(new, transition)
        if self.state is State.OPERATION_ENABLED:
            self._mode_bits(cw, prev)
        if self.scope.running and not self._scope_allowed():
            self._scope_abort()

    def _transition(self, new: State, transition: int) -> None:
        self.state = new
        if transition in (4, 16):
            if not self.axis.enabled:
                self.axis.set_enabled(True)
            self._apply_mode(self.dictionary.get(0x6060))
        elif transition in (5, 8, 9):
            self._disable()
        elif transition == 11:
            option = self.dictionary.get(0x605A)
            if option == 0:
                self._disable()
                self.state = State.SWITCH_ON_DISABLED          # transition 12 at once
            else:
                self._decelerate(self.dictionary.get(0x6085) / 1000.0)
                self._qs_sim_t0 = self.axis.t_s
        elif transition == 12:
            self._disable()

    def _disable(self) -> None:
        if self.scope.running:
            self._scope_abort()
        self.axis.set_enabled(False)
        self._gen = None
        self._pp_ack = False

    def _decelerate(self, decel_mm_s2: float) -> None:
        """Velocity control to zero with ``decel_mm_s2`` (quick stop, fault reaction)."""
        axis = self.axis
        if self.scope.running:
            self._scope_abort()
        self._gen = None
        axis.set_mode(AxisMode.VELOCITY)
        axis.velocity_accel_mm_s2 = decel_mm_s2
        self._set_velocity_target(0.0)
        axis.set_following_error_window(math.inf, 0)

    def _mode_bits(self, cw: int, prev: int) -> None:
        """Halt (bit 8) and the PP set-point handshake (bits 4, 6) in OPERATION ENABLED."""
        od, mode = self.dictionary, self.mode
        halt = bool(cw & CW_HALT)
        if halt != self.halted:
            self.halted = halt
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
            target = self._soft_limited(target)
            gen.move(target, od.get(0x6081) / 1000.0, od.get(0x6083) / 1000.0,
                     od.get(0x6084) / 1000.0)
            self._pp_ack = True
        elif not cw & CW_NEW_SETPOINT:
            self._pp_ack = False

    # ------------------------------------------------------------------ modes and targets
    def on_mode(self, value: int) -> None:
        """A write of 0x6060: refused unless the axis supports the mode (0x6502)."""
        supported = self.axis.SUPPORTED_MODES
        if value != 0 and value not in supported:
            modes = ", ".join(str(m) for m in supported)
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, 0x6060, 0,
                                f"mode {value} is not supported by this drive (0x6502); "
                                f"use one of {modes}")
        if value != self.mode:
            self._apply_mode(value)
        elif value == TEST_RUN_MODE and self.state is State.OPERATION_ENABLED and (
                not self.axis.program_running or self._test_run_config() != self.running_cfg):
            self._apply_mode(value)      # -1 again: (re)start the program of 0x2E00

    def _apply_mode(self, mode: int) -> None:
        """Make ``mode`` the running mode (0x6061); drives the axis when enabled."""
        od, axis = self.dictionary, self.axis
        if self.scope.running:
            self._scope_abort()                 # a mode change ends a generator run
        self.mode = mode
        od.set(0x6061, mode)
        self._reset_velocity_window()
        self._gen = None
        self._pp_ack = False
        if self.state is not State.OPERATION_ENABLED:
            return
        window_um = od.get(0x6065)
        if mode in _POSITION_MODES and window_um != FOLLOWING_OFF:
            axis.set_following_error_window(window_um / 1000.0, od.get(0x6066))
        else:
            axis.set_following_error_window(math.inf, 0)
        if mode == MODE_PP:
            axis.set_mode(AxisMode.POSITION)
            self._gen = ProfileGenerator(axis.cmd_pos_mm, 0.0)
        elif mode in _VELOCITY_MODES:
            axis.set_mode(AxisMode.VELOCITY)
            axis.velocity_accel_mm_s2 = od.get(0x6083) / 1000.0 if mode == MODE_PV else 0.0
            self._set_velocity_target(0.0 if self.halted else od.get(0x60FF) / 1000.0)
        elif mode == MODE_CST:
            axis.set_mode(AxisMode.TORQUE)
            axis.set_torque_target(od.get(0x6071) / 10.0)
        elif mode == TEST_RUN_MODE:
            try:
                self.running_cfg = self._test_run_config()
                axis.start_program(self.running_cfg)
            except ProgramError:
                axis.set_mode(AxisMode.POSITION)     # hold; the master sees no motion
        else:   # CSP (follows 0x607A from its next write) and "no mode": hold position
            axis.set_mode(AxisMode.POSITION)

    def _test_run_config(self) -> TestRunConfig:
        od, S = self.dictionary, TestRunSub

        def get(sub: int) -> int:
            return od.get((TEST_RUN_INDEX, sub))

        return TestRunConfig(program=get(S.PROGRAM), stroke_mm=float(get(S.STROKE_MM)),
                             speed1_mm_s=float(get(S.SPEED1_MM_S)),
                             speed2_mm_s=float(get(S.SPEED2_MM_S)),
                             accel_mm_s2=float(get(S.ACCEL_MM_S2)),
                             dwell_ms=float(get(S.DWELL_MS)), step_mm=float(get(S.STEP_MM)))

    def _operating(self, *modes: int) -> bool:
        return self.state is State.OPERATION_ENABLED and self.mode in modes

    def _soft_limited(self, target_mm: float) -> float:
        """A position target clamped to the software position limits 0x607D [mm]."""
        od = self.dictionary
        lo, hi = od.get((0x607D, 1)) / 1000.0, od.get((0x607D, 2)) / 1000.0
        return min(max(target_mm, lo), hi) if lo <= hi else target_mm

    def on_target_position(self, value: int) -> None:
        if self._operating(MODE_CSP):
            self.axis.set_position_target(self._soft_limited(value / 1000.0))

    def on_target_velocity(self, value: int) -> None:
        if self._operating(*_VELOCITY_MODES) and not self.halted:
            self._set_velocity_target(value / 1000.0)

    def on_target_torque(self, value: int) -> None:
        if self._operating(MODE_CST):
            self.axis.set_torque_target(value / 10.0)

    def on_profile_accel(self, value: int) -> None:
        if self._operating(MODE_PV) and not self.scope.running:
            self.axis.velocity_accel_mm_s2 = value / 1000.0

    def on_following(self, window_um: int | None = None, timeout_ms: int | None = None) -> None:
        """A write of 0x6065 or 0x6066: the supervision of the position modes follows."""
        od = self.dictionary
        window_um = od.get(0x6065) if window_um is None else window_um
        timeout_ms = od.get(0x6066) if timeout_ms is None else timeout_ms
        if self._operating(*_POSITION_MODES):
            self.axis.set_following_error_window(
                math.inf if window_um == FOLLOWING_OFF else window_um / 1000.0, timeout_ms)

    def _set_velocity_target(self, vel_mm_s: float) -> None:
        """The velocity target of PV/CSV (0x60FF, 0 when halted): the generator's offset. A
        target that moved by more than the velocity window is not reached (yet)."""
        if abs(vel_mm_s - self._vel_offset_mm_s) > self.dictionary.get(0x606D) / 1000.0:
            self._reset_velocity_window()
        self._vel_offset_mm_s = vel_mm_s
        self.axis.set_velocity_target(vel_mm_s)

    # ------------------------------------------------------------------ velocity window
    def _reset_velocity_window(self) -> None:
        self._vel_reached = False
        self._vel_in_s = 0.0        # how long the velocity has been in the window (s)
        self._vel_out_s = 0.0       # ... out of it

    def _velocity_window(self, pos0_mm: float, t0_s: float) -> None:
        """PV/CSV "target reached" (CiA 402 0x606D velocity window, 0x606E window time).

        The velocity judged is the mean over the cycles just simulated (position change /
        time), not one servo sample: the sampled velocity carries the encoder's noise (about
        6 mm/s rms on the default plant, peaks beyond the 10 mm/s window every few ms), its
        mean over 10 ms about 0.5 mm/s. The bit is set once that velocity has been in the
        window for 0x606E, and cleared once it has been out of it for 0x606E (hysteresis in
        time), or at once when the target moves by more than the window."""
        if not self._operating(*_VELOCITY_MODES):
            self._reset_velocity_window()
            return
        axis = self.axis
        dt = axis.t_s - t0_s
        if dt <= 0.0:
            return
        od = self.dictionary
        hold_s = od.get(0x606E) / 1000.0 - 1e-9
        mean = (axis.act_pos_mm - pos0_mm) / dt
        if abs(mean - self._vel_offset_mm_s) <= od.get(0x606D) / 1000.0:
            self._vel_in_s += dt
            self._vel_out_s = 0.0
            if self._vel_in_s >= hold_s:
                self._vel_reached = True
        else:
            self._vel_out_s += dt
            self._vel_in_s = 0.0
            if self._vel_out_s >= hold_s:
                self._vel_reached = False

    # ------------------------------------------------------------------ signal generator
    def _scope_allowed(self) -> bool:
        return (self._operating(*_VELOCITY_MODES) and self.axis.enabled
                and self.axis.mode == AxisMode.VELOCITY)

    def _scope_abort(self) -> None:
        self.scope.abort()
        self._scope_end()

    def _scope_end(self) -> None:
        """The generator stopped (done or aborted): the command is 0x60FF (the offset) again."""
        axis = self.axis
        axis.stop_sine()
        axis.set_velocity_target(self._vel_offset_mm_s)
        axis.velocity_accel_mm_s2 = (self.dictionary.get(0x6083) / 1000.0
                                     if self.mode == MODE_PV else 0.0)

    def on_generator_control(self, value: int) -> None:
        scope, od = self.scope, self.dictionary
        if value == 0:
            was_running = scope.running
            scope.stop()
            if was_running:
                self._scope_end()
            return
        if not self._operating(*_VELOCITY_MODES):
            raise SdoAbortError(
                SdoAbortCode.CANNOT_STORE_DEVICE_STATE, GENERATOR_INDEX, GeneratorSub.CONTROL,
                f"the generator starts only in OPERATION ENABLED with mode PV (3) or CSV (9); "
                f"the drive is in {self.state.name} with mode {self.mode}: enable it in "
                f"velocity mode first")
        G, T = GeneratorSub, TraceSub
        try:
            scope.start(od.get((GENERATOR_INDEX, G.AMPLITUDE_UM_S)) / 1000.0,
                        od.get((GENERATOR_INDEX, G.FREQUENCY_MHZ)),
                        od.get((GENERATOR_INDEX, G.SETTLE_MS)),
                        od.get((TRACE_INDEX, T.RATE_HZ)), od.get((TRACE_INDEX, T.SAMPLE_COUNT)))
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, GENERATOR_INDEX, G.CONTROL, str(exc)) from None
        # the command is exactly 0x60FF + the sine: no PV ramp while the generator runs
        self.axis.velocity_accel_mm_s2 = 0.0
        self.axis.start_sine(scope.amplitude_mm_s, scope.freq_hz)

    def on_generator_frequency(self, value: int) -> None:
        try:
            check_frequency(value, self.dictionary.get((TRACE_INDEX, TraceSub.RATE_HZ)))
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, GENERATOR_INDEX, GeneratorSub.FREQUENCY_MHZ,
                                str(exc)) from None

    def on_trace_rate(self, value: int) -> None:
        if self.scope.running:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE_DEVICE_STATE, TRACE_INDEX,
                                TraceSub.RATE_HZ,
                                "the trace rate cannot change while the generator runs: "
                                "stop it (0x2F20:4 = 0) or wait for status 3")
        try:
            check_trace_rate(value, self.axis.servo_rate_hz)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, TRACE_INDEX, TraceSub.RATE_HZ, str(exc)) from None

    def on_trace_offset(self, value: int) -> None:
        try:
            self.scope.set_read_offset(value)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, TRACE_INDEX, TraceSub.READ_OFFSET,
                                str(exc)) from None

    def trace_data(self) -> bytes:
        """0x2F30:6: at most 0x2F30:7 samples from the read offset."""
        return self.scope.read(self.dictionary.get((TRACE_INDEX, TraceSub.MAX_PER_READ)))

    # ------------------------------------------------------------------ capture 0x2F31
    def on_capture_control(self, value: int) -> None:
        if value == 0:
            self.capture.stop()
            return
        od, C = self.dictionary, CaptureSub
        try:
            self.capture.start(od.get((CAPTURE_INDEX, C.RATE_HZ)),
                               od.get((CAPTURE_INDEX, C.SAMPLE_COUNT)))
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, CAPTURE_INDEX, C.CONTROL, str(exc)) from None

    def on_capture_rate(self, value: int) -> None:
        if self.capture.recording:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE_DEVICE_STATE, CAPTURE_INDEX,
                                CaptureSub.RATE_HZ,
                                "the capture rate cannot change while it records: stop it "
                                "(0x2F31:3 = 0) or wait for status 3")
        try:
            check_trace_rate(value, self.axis.servo_rate_hz)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, CAPTURE_INDEX, CaptureSub.RATE_HZ,
                                str(exc)) from None

    def on_capture_offset(self, value: int) -> None:
        try:
            self.capture.set_read_offset(value)
        except ScopeError as exc:
            raise SdoAbortError(exc.abort_code, CAPTURE_INDEX, CaptureSub.READ_OFFSET,
                                str(exc)) from None

    def capture_data(self) -> bytes:
        """0x2F31:7: at most 0x2F31:8 samples from the read offset."""
        return self.capture.read(self.dictionary.get((CAPTURE_INDEX, CaptureSub.MAX_PER_READ)))

    def _advance_scope(self, n_steps: int) -> int:
        """Run up to ``n_steps`` with the signal generator on; returns the steps run.

        The axis runs in pieces that end at the trace's sample instants; the axis adds the sine
        to the offset its own way (``AxisBase.run_generator_steps``).
        """
        scope, axis = self.scope, self.axis
        done = 0
        while done < n_steps and scope.running:
            if not self._scope_allowed():
                self._scope_abort()
                break
            k = min(n_steps - done, scope.steps_to_event())
            offset = self._vel_offset_mm_s
            axis.run_generator_steps(k, offset, scope.sine_mm_s, scope.steps_since_start)
            done += k
            if scope.advanced(k, offset, axis.act_vel_mm_s):
                self._scope_end()
        return done

    # ------------------------------------------------------------------ simulation
    def advance(self, n_steps: int) -> None:
        """Simulate ``n_steps`` servo cycles (> 0), then supervise (faults, ends of moves)."""
        axis, gen = self.axis, self._gen
        pos0_mm, t0_s = axis.act_pos_mm, axis.t_s
        done = 0
        if self.scope.running:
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
        self._velocity_window(pos0_mm, t0_s)
        self._supervise()

    def _supervise(self) -> None:
        axis, state = self.axis, self.state
        if state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            if axis.following_error_fault:
                self.fault(EmcyCode.FOLLOWING_ERROR,
                           ErrorRegister.GENERIC | ErrorRegister.DEVICE_PROFILE)
            elif axis.overspeed:
                self.fault(EmcyCode.OVER_SPEED,
                           ErrorRegister.GENERIC | ErrorRegister.DEVICE_PROFILE)
        state = self.state
        if state is State.FAULT_REACTION_ACTIVE:
            if self._stopped() or axis.t_s - self._fault_sim_t0 > FAULT_REACTION_SIM_S:
                self._end_fault_reaction()
        elif state is State.QUICK_STOP_ACTIVE and not 5 <= self.dictionary.get(0x605A) <= 8:
            if self._stopped() or axis.t_s - self._qs_sim_t0 > FAULT_REACTION_SIM_S:
                self._disable()
                self.state = State.SWITCH_ON_DISABLED          # transition 12

    def _stopped(self) -> bool:
        return self.axis.at_standstill and abs(self.axis.cmd_vel_mm_s) < 1e-6

    # ------------------------------------------------------------------ faults
    @property
    def error_register(self) -> int:
        """0x1001: the drive fault's bits and the node's communication bits (CiA 301: bit 0
        generic is set while any error is)."""
        register = self._fault_register | self.comm_register
        return register | ErrorRegister.GENERIC if register else 0

    def show_error_register(self) -> int:
        """Write :attr:`error_register` to 0x1001 and return it (what an EMCY carries)."""
        register = self.error_register
        self.dictionary.set(0x1001, register)
        return register

    def fault(self, code: int, register: int, manufacturer: bytes = b"",
              wall_limit: bool = False) -> None:
        """Enter the fault reaction (transition 13) unless already faulted; ``wall_limit``:
        also end it after FAULT_REACTION_WALL_S of wall time (``check_wall_time``)."""
        if self.state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
            return
        if self.scope.running:
            self._scope_abort()
        od = self.dictionary
        self._fault_code = int(code)
        od.set(0x603F, int(code))
        self._fault_register = int(register)
        self._send_emcy(int(code), self.show_error_register(), manufacturer)
        self.state = State.FAULT_REACTION_ACTIVE                   # transition 13
        self._fault_sim_t0 = self.axis.t_s
        self._fault_wall_t0 = time.monotonic()
        self._fault_wall_limit = wall_limit
        if self.axis.enabled:
            self._decelerate(od.get(0x6085) / 1000.0)
        else:
            self._end_fault_reaction()

    def abort_connection(self, code: int, register: int, manufacturer: bytes = b"",
                         wall_limit: bool = False) -> bool:
        """The reaction of 0x6007 to a lost connection (NMT STOPPED, heartbeat loss): 1 the
        fault ``code`` (in any state, as a fault would), 2 disable voltage, 3 quick stop (in
        OPERATION ENABLED, with 0x605A), 0 nothing. True when it raised the fault (whose EMCY
        then went out)."""
        option = self.dictionary.get(0x6007)
        if option == 1:
            self.fault(code, register, manufacturer, wall_limit)
            return True
        if option == 2 and self.state in _VOLTAGE_STATES \
                and self.state is not State.FAULT_REACTION_ACTIVE:
            self._disable()
            self.state = State.SWITCH_ON_DISABLED          # transitions 7, 9, 10 or 12
        elif option == 3 and self.state is State.OPERATION_ENABLED:
            self._transition(State.QUICK_STOP_ACTIVE, 11)
        return False

    def check_wall_time(self, now: float) -> None:
        """End a wall-limited fault reaction that has lasted FAULT_REACTION_WALL_S."""
        if (self.state is State.FAULT_REACTION_ACTIVE and self._fault_wall_limit
                and now - self._fault_wall_t0 > FAULT_REACTION_WALL_S):
            self._end_fault_reaction()

    def _end_fault_reaction(self) -> None:
        self._disable()
        self.state = State.FAULT                                   # transition 14

    def _fault_reset(self) -> None:
        self.axis.clear_faults()
        self._fault_code = 0
        self._fault_register = 0
        self.dictionary.set(0x603F, 0)
        self._send_emcy(EmcyCode.NO_ERROR, self.show_error_register(), b"")
        self.state = State.SWITCH_ON_DISABLED                      # transition 15

    # ------------------------------------------------------------------ statusword
    def statusword(self) -> int:
        state = self.state
        sw = _STATE_BITS[state] | SW_REMOTE
        if state is State.OPERATION_ENABLED:
            sw |= self._operation_bits()
        elif state in (State.FAULT, State.FAULT_REACTION_ACTIVE) \
                and self._fault_code == EmcyCode.FOLLOWING_ERROR:
            sw |= SW_FOLLOWING_ERROR
        return sw

    def _operation_bits(self) -> int:
        """Statusword bits 10-13 in OPERATION ENABLED."""
        od, axis, mode = self.dictionary, self.axis, self.mode
        sw = 0
        if mode == MODE_PP:
            gen = self._gen
            if (gen is None or gen.done) and \
                    abs(axis.following_error_mm) * 1000.0 <= od.get(0x6067):
                sw |= SW_TARGET_REACHED
            if self._pp_ack:
                sw |= SW_SETPOINT_ACK
        elif mode in _VELOCITY_MODES:
            if self._vel_reached:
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
        if mode in (MODE_PP, MODE_CSP, TEST_RUN_MODE) and window != FOLLOWING_OFF \
                and abs(axis.following_error_mm) * 1000.0 > window:
            sw |= SW_FOLLOWING_ERROR
        return sw
