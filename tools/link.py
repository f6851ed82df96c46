"""The session's way to a drive: one small interface, one implementation per transport.

``DriveLink`` is everything a tuning session needs from a drive: identity, parameters by logical
name (raw values; the profile converts), transactional apply, the 100 ms log by sequence number,
the CiA 402 enable sequence and the test-run programs, and the advance of time. The session code
is written once against it; ``CanopenLink`` implements it over CANopen SDO (issue 5), and a Modbus
implementation can follow without a second copy of the session.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from tools.profile import DriveProfile, ParamMap


class LinkError(Exception):
    """The drive could not be reached or refused something; the message names node and interface."""


class DriveLost(LinkError):
    """The drive stopped answering (heartbeat lost or SDO timeouts)."""


class ApplyError(LinkError):
    """A parameter set could not be applied (refused write, read-back mismatch)."""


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
        ...

    @abc.abstractmethod
    def enable(self) -> None:
        ...

    @abc.abstractmethod
    def disable(self) -> None:
        ...

    @abc.abstractmethod
    def start_program(self, program: str) -> None:
        ...

    @abc.abstractmethod
    def statusword(self) -> int:
        ...

    @abc.abstractmethod
    def fault_reset(self) -> None:
        ...

    @abc.abstractmethod
    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of drive time pass (SYNC frames for a lockstep drive, else sleep)."""
        ...

    @abc.abstractmethod
    def check_alive(self) -> None:
        """Raise DriveLost when the drive's heartbeat has stopped."""
        ...

    @abc.abstractmethod
    def close(self) -> None:
        ...
