"""Settings and fixtures for the whole suite: Hypothesis without deadlines, fresh virtual CAN
channels and emulated drives on them.

python-can's virtual channels belong to the whole process: two buses that name the same channel
hear each other, whichever test opened them. Every test therefore takes its channel from
:func:`new_channel`, which never gives out a name twice in one run, instead of keeping a
counter of its own.
"""

from __future__ import annotations

import itertools
import signal
from collections.abc import Callable, Iterator

import pytest
from hypothesis import settings

# No per-example deadline for any property test (most already said so one by one): timings
# belong in benchmarks, not in assertions, and Hypothesis's 200 ms default failed a CANopen
# format round trip at 305 ms on this 2-core machine at load 7.
settings.register_profile("servotune", deadline=None)
settings.load_profile("servotune")

# A shell without job control starts background commands with SIGINT ignored, and Python then
# keeps it ignored: the tests of Ctrl-C (and the sessions they start as subprocesses, which
# inherit the disposition) need the default handler whoever started the run.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

_channel_numbers = itertools.count()


@pytest.fixture(scope="session")
def new_channel() -> Callable[[str], str]:
    """``new_channel(prefix)`` is a virtual channel name no other test of this run uses,
    ``"<prefix>-<n>"`` (the prefix only helps a reader of a trace). Session-scoped, so that
    module-scoped fixtures can use it too."""
    def make(prefix: str = "test") -> str:
        return f"{prefix}-{next(_channel_numbers)}"
    return make


class EmulatedDrive:
    """An emulated drive (drive_emulator.DriveEmulator) on its own bus of a fresh virtual
    channel, and more buses on that channel for the test (a master, a listener)."""

    def __init__(self, channel: str, node_id: int, **emulator_kwargs) -> None:
        from drive_emulator import DriveEmulator

        self.channel = channel
        self._buses: list = []
        self.drive_bus = self.bus()
        self.emulator = DriveEmulator(self.drive_bus, node_id=node_id, **emulator_kwargs)

    def bus(self, **kwargs):
        """Another python-can bus on the drive's channel; shut down with the drive. A bus opened
        before :meth:`start` also receives the drive's boot-up message."""
        import can

        bus = can.Bus(interface="virtual", channel=self.channel, **kwargs)
        self._buses.append(bus)
        return bus

    def start(self) -> "EmulatedDrive":
        self.emulator.start()
        return self

    def close(self) -> None:
        self.emulator.stop()
        for bus in reversed(self._buses):
            bus.shutdown()


@pytest.fixture
def emulated_drive(new_channel) -> Iterator[Callable[..., EmulatedDrive]]:
    """``emulated_drive(prefix, node_id=1, start=True, **DriveEmulator kwargs)`` starts an
    emulated drive on a fresh virtual channel (``start=False``: open buses first, then call
    ``.start()``). Every drive is stopped and its buses shut down after the test, even when it
    failed."""
    made: list[EmulatedDrive] = []

    def make(prefix: str = "drive", *, node_id: int = 1, start: bool = True,
             **emulator_kwargs) -> EmulatedDrive:
        drive = EmulatedDrive(new_channel(prefix), node_id, **emulator_kwargs)
        made.append(drive)
        return drive.start() if start else drive

    yield make
    for drive in reversed(made):
        drive.close()
