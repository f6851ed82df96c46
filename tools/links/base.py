"""The session's way to a drive: one small interface, one implementation per transport.

``DriveLink`` is everything a tuning session needs from a drive: identity, parameters by logical
name (raw values; the profile converts), transactional apply, the 100 ms log by sequence number,
the CiA 402 enable sequence and the test-run programs, the advance of time, and (where a drive
can) a fast look at the servo band (``fast_look`` -> ``FastLook``). The session code
is written once against it; ``CanopenLink`` implements it over CANopen SDO (issue 5), and a Modbus
implementation can follow without a second copy of the session.
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass

import numpy as np

from numerics import spectrum
from tools.errors import ToolsError
from tools.profiles.profile import DriveProfile, ParamMap


# CiA 402 statusword decoding (mask, value), reference file.
_SW_STATES = (
    (0x4F, 0x00, "NOT READY TO SWITCH ON"),
    (0x4F, 0x40, "SWITCH ON DISABLED"),
    (0x6F, 0x21, "READY TO SWITCH ON"),
    (0x6F, 0x23, "SWITCHED ON"),
    (0x6F, 0x27, "OPERATION ENABLED"),
    (0x6F, 0x07, "QUICK STOP ACTIVE"),
    (0x4F, 0x0F, "FAULT REACTION ACTIVE"),
    (0x4F, 0x08, "FAULT"),
)
FAULT_STATES = ("FAULT", "FAULT REACTION ACTIVE")


def state_name(statusword: int) -> str:
    """The CiA 402 state a statusword shows."""
    for mask, value, name in _SW_STATES:
        if statusword & mask == value:
            return name
    return f"UNKNOWN (0x{statusword:04X})"


class LinkError(ToolsError):
    """The drive could not be reached or refused something; the message names node and interface."""


class DriveLost(LinkError):
    """The drive stopped answering (heartbeat lost or SDO timeouts)."""


class LogOverrun(LinkError):
    """The drive overwrote log records before they were read (a reader slower than the log)."""


class ApplyError(LinkError):
    """A parameter set could not be applied (refused write, read-back mismatch)."""


#: the fast look's dominant frequency ignores lines below this [Hz]: the test-run program's
#: own ramps and plateaus (a few Hz at most) are not an oscillation
FAST_LOOK_MIN_HZ = 5.0
#: the fast look's torque ripple is the torque above this [Hz] (2nd-order Butterworth
#: high-pass): well above the ramps' and the position loop's band, below any mechanical mode
#: the plant family has (60 Hz and up)
FAST_LOOK_RIPPLE_CUTOFF_HZ = 40.0


@dataclass(frozen=True, slots=True, eq=False)
class FastLook:
    """A short look at the servo band: samples a drive captured at ``rate_hz``, all arrays of
    one length, sample i at i / rate_hz after the look began (+ one sample period).

    | field | unit | meaning |
    |---|---|---|
    | rate_hz | Hz | samples per second (the servo rate or an integer fraction of it) |
    | vel_err_mm_s | mm/s | commanded minus actual (detected motor) velocity |
    | torque_pct | % rated | torque command into the current loop (after filter, notches, limit) |
    | cmd_vel_mm_s | mm/s | commanded velocity (the log's cmd_vel) |

    The figures a tuner reads (numerics.spectrum has the definitions): ``vel_err_rms_mm_s``,
    ``dominant_hz`` (strongest line of the mean-removed velocity error above
    ``FAST_LOOK_MIN_HZ``, Hann window, log-parabolic interpolation; 0.0 = none),
    ``torque_ripple_pct`` (RMS of the torque above ``FAST_LOOK_RIPPLE_CUTOFF_HZ``).
    """

    rate_hz: float
    vel_err_mm_s: np.ndarray
    torque_pct: np.ndarray
    cmd_vel_mm_s: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.vel_err_mm_s)
        if not (len(self.torque_pct) == len(self.cmd_vel_mm_s) == n):
            raise ValueError("FastLook arrays must have one length")
        if not self.rate_hz > 0:
            raise ValueError(f"FastLook rate must be > 0 Hz (got {self.rate_hz})")

    @classmethod
    def from_samples(cls, rate_hz: float, samples: np.ndarray) -> "FastLook":
        """From capture samples (``protocol.vendor.CAPTURE_DTYPE``), as float64 arrays."""
        return cls(float(rate_hz), samples["vel_err_mm_s"].astype(np.float64),
                   samples["torque_cmd_pct"].astype(np.float64),
                   samples["cmd_vel_mm_s"].astype(np.float64))

    @property
    def n_samples(self) -> int:
        return len(self.vel_err_mm_s)

    @property
    def seconds(self) -> float:
        """Length of the look [s]."""
        return self.n_samples / self.rate_hz

    @property
    def vel_err_rms_mm_s(self) -> float:
        """RMS of the velocity error [mm/s], its mean included."""
        return spectrum.rms(self.vel_err_mm_s)

    @property
    def dominant_hz(self) -> float:
        """Strongest line of the mean-removed velocity error above FAST_LOOK_MIN_HZ [Hz]."""
        return self.dominant_frequency_hz(FAST_LOOK_MIN_HZ)

    def dominant_frequency_hz(self, min_hz: float) -> float:
        """As ``dominant_hz`` with another lower bound [Hz]."""
        return spectrum.dominant_frequency_hz(self.vel_err_mm_s, self.rate_hz, min_hz)

    @property
    def torque_ripple_pct(self) -> float:
        """RMS of the torque command above FAST_LOOK_RIPPLE_CUTOFF_HZ [% rated]."""
        cutoff = min(FAST_LOOK_RIPPLE_CUTOFF_HZ, 0.25 * self.rate_hz)
        return spectrum.highpass_rms(self.torque_pct, self.rate_hz, cutoff)


def fast_look_plan(seconds: float, servo_rate_hz: float, capacity: int) -> tuple[int, int]:
    """(rate [Hz], samples) of a capture of ``seconds``: the servo rate itself, or the highest
    whole-Hz integer fraction of it whose samples fit ``capacity``. LinkError for a length
    that is not positive."""
    if not seconds > 0:
        raise LinkError(f"a fast look needs a positive length (got {seconds!r} s)")
    steps = seconds * servo_rate_hz
    d = max(1, math.ceil(steps / capacity - 1e-9))
    while d <= servo_rate_hz:                # rates down to 1 Hz
        rate = servo_rate_hz / d
        if abs(rate - round(rate)) < 1e-9 * rate and math.floor(steps / d + 1e-9) <= capacity:
            return int(round(rate)), max(1, int(math.floor(steps / d + 1e-9)))
        d += 1
    raise LinkError(f"no whole-Hz capture rate divides the servo rate {servo_rate_hz:g} Hz "
                    f"and fits {seconds:g} s into {capacity} samples")


@dataclass(frozen=True, slots=True)
class Identity:
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    device_name: str


class DriveLink(abc.ABC):
    """Interface; see the module docstring. Raw values are integers in the drive's own units."""

    description: str = "drive"

    @abc.abstractmethod
    def identify(self) -> Identity:
        ...

    @abc.abstractmethod
    def read_raw(self, pm: ParamMap) -> int:
        ...

    @abc.abstractmethod
    def apply_raw(self, values: dict[str, int]) -> int:
        """Stage, write, commit and read back a set; return the drive's new parameter-set counter."""
        ...

    @abc.abstractmethod
    def param_set_counter(self) -> int:
        ...

    @abc.abstractmethod
    def log_bounds(self) -> tuple[int, int]:
        """(oldest, newest) sequence numbers in the drive's log; newest < oldest when empty."""
        ...

    @abc.abstractmethod
    def read_log(self, from_seq: int, max_count: int) -> np.ndarray:
        """Records from ``from_seq`` on: at most ``max_count`` requested, but a transport whose
        one transfer carries more (a drive that logged on meanwhile) returns them all."""
        ...

    @abc.abstractmethod
    def write_controlword(self, value: int) -> None:
        """Write the CiA 402 controlword (0x6040)."""
        ...

    def prepare_enable(self) -> None:
        """Transport-specific step before the CiA 402 walk (CANopen: NMT start)."""

    def wait_state(self, wanted: str, timeout_s: float = 2.0) -> None:
        """Poll the statusword until the drive shows ``wanted`` (drive time advances)."""
        deadline = time.monotonic() + timeout_s
        while True:
            sw = self.statusword()
            if state_name(sw) == wanted:
                return
            if time.monotonic() > deadline:
                raise LinkError(
                    f"{self.description} did not reach {wanted} (statusword 0x{sw:04X}, "
                    f"{state_name(sw)})")
            self.advance(0.01)

    def enable(self) -> None:
        """Walk the CiA 402 state machine to OPERATION ENABLED (fault reset first if needed)."""
        self.prepare_enable()
        if state_name(self.statusword()) in FAULT_STATES:
            self.fault_reset()
        self.write_controlword(0x0006)        # shutdown
        self.wait_state("READY TO SWITCH ON")
        self.write_controlword(0x0007)        # switch on
        self.wait_state("SWITCHED ON")
        self.write_controlword(0x000F)        # enable operation
        self.wait_state("OPERATION ENABLED")

    def disable(self) -> None:
        self.write_controlword(0x0006)        # shutdown: power stage off

    def fault_reset(self) -> None:
        """Rising edge of controlword bit 7."""
        for cw in (0x0000, 0x0080, 0x0000):
            self.write_controlword(cw)

    def program_number(self, program: str) -> int:
        """The profile's test-run program number for a name; LinkError when unknown."""
        programs = self.profile.test_run["programs"]
        if program not in programs:
            raise LinkError(
                f"the drive profile names no test-run program {program!r} "
                f"(known: {', '.join(programs)})")
        return int(programs[program])

    @abc.abstractmethod
    def start_program(self, program: str) -> None:
        ...

    @abc.abstractmethod
    def statusword(self) -> int:
        ...

    @abc.abstractmethod
    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of drive time pass (SYNC frames for a lockstep drive, else sleep)."""
        ...

    def fast_look(self, seconds: float) -> FastLook | None:
        """Let ``seconds`` of drive time pass as ``advance(seconds)`` does (the log keeps
        flowing) while the drive captures its servo-band signals; None when the link or the
        drive has no such capture (the default)."""
        return None

    @abc.abstractmethod
    def check_alive(self) -> None:
        """Raise DriveLost when the drive's heartbeat has stopped."""
        ...

    @abc.abstractmethod
    def close(self) -> None:
        ...
