"""The drive's built-in oscilloscope: a sine signal generator (0x2F20), a trace (0x2F30) and
a free-running capture (0x2F31, ``Capture``: the fast look at the servo band, in any mode).

A commissioning tool excites the velocity loop with a sine and records commanded and actual
velocity at a fixed rate; the master uploads the samples through a DOMAIN object. This module
is the logic; ``drive_emulator.device`` wires it to the object dictionary and the axis.

Generator (``Scope.start``), all in servo steps of the axis (``servo_rate_hz``):

    command(t) = offset + A sin(2 pi f t),     t = 0 at the start (sin(0) = 0)

The generator settles for ``settle_steps``, then the trace records ``n_samples`` samples, one
every ``decimation`` = servo rate / trace rate steps; sample k is taken at
t_k = settle + (k + 1) / trace rate, commanded and actual velocity at the same instant. After
the last sample the generator stops (the command is the offset again) and the status is DONE.

=========  ======  ============================================================
parameter  unit    meaning
=========  ======  ============================================================
amplitude  mm/s    A, sine amplitude (on the bus um/s, 0x2F20:1)
frequency  mHz     f * 1000 (0x2F20:2); the drive uses f = mHz / 1000 Hz exactly
settle     ms      generator time before the trace records (0x2F20:3)
rate       Hz      trace rate (0x2F30:1), must divide the servo rate
n_samples  -       samples per trace (0x2F30:2), 1..TRACE_CAPACITY
=========  ======  ============================================================

One sample is 8 bytes little-endian: int32 commanded velocity [um/s], int32 actual (measured)
velocity [um/s]. The objects, the sample format and the status values are the family's vendor
declarations (``protocol.vendor``: ``GENERATOR_INDEX``, ``TRACE_INDEX``, ``TRACE_SAMPLE``,
``TRACE_DTYPE``, ``decode_trace_samples``, ``GeneratorStatus``), which a master reads too.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.errors import SdoAbortCode
from protocol.vendor import (CAPTURE_CAPACITY, CAPTURE_DTYPE, CAPTURE_SAMPLE_SIZE, TRACE_CAPACITY,
                             TRACE_DTYPE, TRACE_SAMPLE_SIZE, CaptureStatus, GeneratorStatus)

from drive_emulator.errors import EmulatorError

__all__ = ["Capture", "CaptureStatus", "GeneratorStatus", "Scope", "ScopeError",
           "TRACE_CAPACITY", "TraceBuffer", "check_frequency", "check_trace_rate"]

_I32_LO, _I32_HI = -(2 ** 31), 2 ** 31 - 1


class ScopeError(EmulatorError, ValueError):
    """A generator or trace setting the drive refuses; ``abort_code`` is the SDO abort code."""

    def __init__(self, abort_code: SdoAbortCode, message: str) -> None:
        super().__init__(message)
        self.abort_code = abort_code


def check_trace_rate(rate_hz: int, servo_rate_hz: float) -> int:
    """The decimation servo_rate / rate; a rate that does not divide the servo rate is refused."""
    ratio = servo_rate_hz / rate_hz if rate_hz > 0 else 0.0
    if rate_hz <= 0 or ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        s = f"{servo_rate_hz:g}"
        raise ScopeError(SdoAbortCode.VALUE_RANGE,
                         f"trace rate {rate_hz} Hz must divide the servo rate {s} Hz exactly "
                         f"(e.g. {servo_rate_hz:g}, {servo_rate_hz / 2:g} or "
                         f"{servo_rate_hz / 4:g} Hz)")
    return int(round(ratio))


def check_frequency(freq_mhz: int, rate_hz: int) -> None:
    """The sine must stay below the Nyquist limit of the trace: f < rate / 2."""
    if freq_mhz >= rate_hz * 500:
        raise ScopeError(SdoAbortCode.VALUE_TOO_HIGH,
                         f"frequency {freq_mhz / 1000:g} Hz is at or above the Nyquist limit "
                         f"{rate_hz / 2:g} Hz of the {rate_hz} Hz trace: lower the frequency "
                         f"(0x2F20:2) or raise the trace rate (0x2F30:1)")


class TraceBuffer:
    """Fixed-capacity sample store (allocated once), read from an offset."""

    def __init__(self, capacity: int = TRACE_CAPACITY) -> None:
        self.capacity = int(capacity)
        self._buf = np.zeros(self.capacity, dtype=TRACE_DTYPE)
        self.recorded = 0

    def clear(self) -> None:
        self.recorded = 0

    def append(self, cmd_um_s: float, act_um_s: float) -> None:
        n = self.recorded
        if n >= self.capacity:
            return
        self._buf[n] = (_round_i32(cmd_um_s), _round_i32(act_um_s))
        self.recorded = n + 1

    def read_bytes(self, offset: int, max_count: int) -> bytes:
        """Up to ``max_count`` samples from ``offset`` (b"" at the end)."""
        n = max(0, min(int(max_count), self.recorded - int(offset)))
        return self._buf[offset:offset + n].tobytes()

    def samples(self) -> np.ndarray:
        return self._buf[:self.recorded].copy()


def _round_i32(value: float) -> int:
    if value != value:           # NaN
        return 0
    return max(_I32_LO, min(_I32_HI, int(round(value))))


class Scope:
    """Generator and trace state machine, stepped by the device in servo steps.

    The device calls ``steps_to_event()`` to learn how many servo steps it may run before the
    scope needs to look (a sample instant or the end of settling), runs them, then calls
    ``advanced(n, offset_mm_s, act_vel_mm_s)``.
    """

    def __init__(self, servo_rate_hz: float, capacity: int = TRACE_CAPACITY) -> None:
        rate = float(servo_rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"servo rate must be > 0 Hz (got {rate})")
        self.servo_rate_hz = rate
        self.servo_dt_s = 1.0 / self.servo_rate_hz
        self.trace = TraceBuffer(capacity)
        self.status = GeneratorStatus.IDLE
        self.read_offset = 0
        self.amplitude_mm_s = 0.0
        self.freq_hz = 0.0
        self._omega_dt = 0.0
        self._settle_steps = 0
        self._decimation = 1
        self._n_samples = 0
        self._n = 0                  # servo steps since the start
        self._next_sample_step = 0

    # ---- control ---------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.status in (GeneratorStatus.SETTLING, GeneratorStatus.RECORDING)

    @property
    def steps_since_start(self) -> int:
        return self._n

    def start(self, amplitude_mm_s: float, freq_mhz: int, settle_ms: int, rate_hz: int,
              n_samples: int) -> None:
        """Start the generator (t = 0 now); the trace is cleared. Refusals raise ScopeError."""
        decimation = check_trace_rate(rate_hz, self.servo_rate_hz)
        check_frequency(freq_mhz, rate_hz)
        if not 1 <= n_samples <= self.trace.capacity:
            raise ScopeError(SdoAbortCode.VALUE_TOO_HIGH,
                             f"sample count {n_samples} must be 1..{self.trace.capacity}")
        self.amplitude_mm_s = float(amplitude_mm_s)
        self.freq_hz = freq_mhz / 1000.0
        self._omega_dt = 2.0 * math.pi * self.freq_hz * self.servo_dt_s
        self._settle_steps = int(round(settle_ms / 1000.0 * self.servo_rate_hz))
        self._decimation = decimation
        self._n_samples = int(n_samples)
        self._n = 0
        self._next_sample_step = self._settle_steps + decimation
        self.trace.clear()
        self.read_offset = 0
        self.status = (GeneratorStatus.SETTLING if self._settle_steps > 0
                       else GeneratorStatus.RECORDING)

    def stop(self) -> None:
        """A write of 0 to the control: a run is aborted, a finished one goes back to idle."""
        self.status = GeneratorStatus.ABORTED if self.running else GeneratorStatus.IDLE

    def abort(self) -> None:
        """The drive left the state or mode the generator needs (or faulted)."""
        if self.running:
            self.status = GeneratorStatus.ABORTED

    # ---- stepping --------------------------------------------------------------------------
    def sine_mm_s(self, step: float) -> float:
        """A sin(2 pi f t) at t = ``step`` servo periods after the start."""
        return self.amplitude_mm_s * math.sin(self._omega_dt * step)

    def steps_to_event(self) -> int:
        """Servo steps until the next sample instant or the end of settling (>= 1)."""
        if self.status is GeneratorStatus.SETTLING:
            return max(1, self._settle_steps - self._n)
        return max(1, self._next_sample_step - self._n)

    def advanced(self, n_steps: int, offset_mm_s: float, act_vel_mm_s: float) -> bool:
        """The axis ran ``n_steps`` more steps; returns True when the run has just ended."""
        if not self.running:
            return False
        self._n += int(n_steps)
        if self.status is GeneratorStatus.SETTLING:
            if self._n >= self._settle_steps:
                self.status = GeneratorStatus.RECORDING
            return False
        if self._n >= self._next_sample_step:
            cmd = offset_mm_s + self.sine_mm_s(self._n)
            self.trace.append(cmd * 1000.0, act_vel_mm_s * 1000.0)
            self._next_sample_step += self._decimation
            if self.trace.recorded >= self._n_samples:
                self.status = GeneratorStatus.DONE
                return True
        return False

    # ---- reading ---------------------------------------------------------------------------
    def set_read_offset(self, offset: int) -> None:
        if offset > self.trace.recorded:
            raise ScopeError(SdoAbortCode.VALUE_TOO_HIGH,
                             f"read offset {offset} is beyond the buffer: {self.trace.recorded} "
                             f"samples recorded (0x2F30:3)")
        self.read_offset = int(offset)

    def read(self, max_count: int) -> bytes:
        """Packed samples from the read offset, at most ``max_count``; the offset advances."""
        data = self.trace.read_bytes(self.read_offset, max_count)
        self.read_offset += len(data) // TRACE_SAMPLE_SIZE
        return data


class Capture:
    """The free-running capture of 0x2F31 (``protocol.vendor.CaptureSub`` has the protocol).

    The axis calls it between pieces of servo steps (``AxisBase.run_steps``): while recording,
    it asks ``steps_to_sample()`` how many steps it may run, runs them, then calls
    ``stepped(n, axis)``; the capture takes a sample of the axis (``cmd_vel_mm_s``,
    ``act_vel_mm_s``, ``torque_command_pct``) when one is due. It never changes the axis, so a
    capture leaves the trajectory bit-identical. The buffer is allocated once.
    """

    def __init__(self, servo_rate_hz: float, capacity: int = CAPTURE_CAPACITY) -> None:
        rate = float(servo_rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"servo rate must be > 0 Hz (got {rate})")
        self.servo_rate_hz = rate
        self.capacity = int(capacity)
        self._buf = np.zeros(self.capacity, dtype=CAPTURE_DTYPE)
        self.status = CaptureStatus.IDLE
        self.recorded = 0
        self.read_offset = 0
        self.rate_hz = 0.0
        self._decimation = 1
        self._n_samples = 0
        self._countdown = 1

    @property
    def recording(self) -> bool:
        return self.status is CaptureStatus.RECORDING

    @property
    def decimation(self) -> int:
        return self._decimation

    def start(self, rate_hz: int, n_samples: int) -> None:
        """Clear and record ``n_samples`` at ``rate_hz``, the first sample after the next
        servo rate / rate_hz steps. Refusals raise ScopeError."""
        decimation = check_trace_rate(int(rate_hz), self.servo_rate_hz)
        if not 1 <= int(n_samples) <= self.capacity:
            raise ScopeError(SdoAbortCode.VALUE_TOO_HIGH,
                             f"capture sample count {n_samples} must be 1..{self.capacity}")
        self.rate_hz = self.servo_rate_hz / decimation
        self._decimation = decimation
        self._n_samples = int(n_samples)
        self._countdown = decimation
        self.recorded = 0
        self.read_offset = 0
        self.status = CaptureStatus.RECORDING

    def stop(self) -> None:
        """A write of 0: a capture still recording is STOPPED (its samples stay readable)."""
        if self.recording:
            self.status = CaptureStatus.STOPPED

    def steps_to_sample(self) -> int:
        """Servo steps until the next sample instant (>= 1)."""
        return max(1, self._countdown)

    def stepped(self, n_steps: int, axis) -> None:
        """The axis ran ``n_steps`` (never more than ``steps_to_sample()``)."""
        if not self.recording:
            return
        self._countdown -= int(n_steps)
        if self._countdown > 0:
            return
        cmd = axis.cmd_vel_mm_s
        row = self._buf[self.recorded]
        row["cmd_vel_mm_s"] = cmd
        row["vel_err_mm_s"] = cmd - axis.act_vel_mm_s
        row["torque_cmd_pct"] = axis.torque_command_pct
        self.recorded += 1
        self._countdown = self._decimation
        if self.recorded >= self._n_samples:
            self.status = CaptureStatus.DONE

    def set_read_offset(self, offset: int) -> None:
        if offset > self.recorded:
            raise ScopeError(SdoAbortCode.VALUE_TOO_HIGH,
                             f"read offset {offset} is beyond the capture: {self.recorded} "
                             f"samples recorded (0x2F31:5)")
        self.read_offset = int(offset)

    def read(self, max_count: int) -> bytes:
        """Packed samples from the read offset, at most ``max_count``; the offset advances."""
        n = max(0, min(int(max_count), self.recorded - self.read_offset))
        data = self._buf[self.read_offset:self.read_offset + n].tobytes()
        self.read_offset += len(data) // CAPTURE_SAMPLE_SIZE
        return data

    def samples(self) -> np.ndarray:
        """A copy of the samples recorded so far (CAPTURE_DTYPE)."""
        return self._buf[:self.recorded].copy()
