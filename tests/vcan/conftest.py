"""Fixtures for the tests marked ``vcan``: a real ``vcan0`` and peers in separate processes.

Run them with ``pytest -m vcan tests/vcan`` (the project's default ``-m 'not vcan and not slow'``
leaves them out of ``make test-unit``). ``bash .ci/vcan/run-vcan-tests.sh`` boots a Linux kernel in a VM,
brings ``vcan0`` up and runs them there with ``SERVOTUNE_IN_VM=1``.

- No ``/sys/class/net/vcan0``: a vcan test is skipped with the reason, except inside the VM
  (``SERVOTUNE_IN_VM=1``), where it fails: the stage must not pass by skipping everything.
- Every peer runs as its own process, as a user would start it: :func:`peers` starts any
  command line (``servotune emulate ...``, ``candump ...``) with its output in files and always
  ends it at teardown, even when the test failed; :func:`servotune` gives the command line of
  this checkout's ``servotune``; :func:`candump` records the bus in candump's ``-L`` format.

Inside the VM Python runs about 25 times slower than on the host: the waits here are generous
and bounded, and every wait that runs out fails with the peer's output attached.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

CHANNEL = "vcan0"
ROOT = Path(__file__).resolve().parents[2]
IN_VM_VAR = "SERVOTUNE_IN_VM"
# The console script of the venv that runs pytest (an editable install of this checkout).
SERVOTUNE_SCRIPT = Path(sys.executable).with_name("servotune")

# A frame the recorder fixture sends until it sees it in candump's output; it is dropped from
# the start of the recording afterwards. 'ready' in ASCII.
PROBE_ID = 0x7FF
PROBE_DATA = b"ready"
# The frame `Candump.wait_flushed` sends at the end: the kernel delivers frames to candump in
# order, so once it shows this one it has recorded every frame sent before. 'end' in ASCII.
END_DATA = b"end"

WAIT_S = 60.0          # bound for any single wait inside the slow VM
# One `servotune` start in the guest took 20-27 s on a quiet machine and over 60 s at load 5:
# the command line imports every subcommand module, over 9p.
SERVOTUNE_START_S = 300.0
STOP_GRACE_S = 5.0     # SIGTERM, then SIGKILL after this


def vcan_present(channel: str = CHANNEL) -> bool:
    return Path("/sys/class/net", channel).exists()


def in_vm() -> bool:
    return os.environ.get(IN_VM_VAR) == "1"


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is None or vcan_present():
        return
    if in_vm():
        pytest.fail(f"{IN_VM_VAR}=1 but /sys/class/net/{CHANNEL} does not exist: the VM stage "
                    f"did not bring {CHANNEL} up", pytrace=False)
    pytest.skip(f"no {CHANNEL} on this host (/sys/class/net/{CHANNEL} is missing): run "
                f"`sudo servotune vcan-up` first, or `make test-vcan` to use a VM")


# ---- peers: separate processes that are always ended ---------------------------------------
class Peer:
    """One command line running in its own session; its stdout and stderr go to files."""

    def __init__(self, name: str, argv: Sequence[str], folder: Path, *,
                 cwd: Path = ROOT, env: dict[str, str] | None = None) -> None:
        self.name = name
        self.argv = [str(a) for a in argv]
        self.out_path = folder / f"{name}.out"
        self.err_path = folder / f"{name}.err"
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=cwd,
                env={**os.environ, **(env or {})}, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def describe(self) -> str:
        return (f"{self.name} ({' '.join(self.argv)}), exit {self.proc.returncode}\n"
                f"--- stdout ---\n{self.stdout()[-2000:]}\n--- stderr ---\n{self.stderr()[-2000:]}")

    def wait_output(self, text: str, timeout_s: float = WAIT_S, *, stream: str = "stdout") -> str:
        """Wait until `text` appears in the peer's stdout (or stderr); return that output.

        A peer that ends first, or a wait that runs out, fails the test with its output.
        """
        read = self.stdout if stream == "stdout" else self.stderr
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = read()
            if text in got:
                return got
            if not self.running():
                pytest.fail(f"{self.name} ended before printing {text!r}\n{self.describe()}",
                            pytrace=False)
            time.sleep(0.2)
        pytest.fail(f"{self.name} printed no {text!r} within {timeout_s:.0f} s\n"
                    f"{self.describe()}", pytrace=False)

    def wait(self, timeout_s: float = WAIT_S) -> int:
        """Wait for the exit status; a peer still running after timeout_s fails the test."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            pytest.fail(f"{self.name} still ran after {timeout_s:.0f} s\n{self.describe()}",
                        pytrace=False)

    def send_signal(self, signo: int) -> None:
        if self.running():
            os.killpg(self.proc.pid, signo)

    def stop(self, signo: int = signal.SIGTERM) -> int:
        """Send signo to the peer's process group, then SIGKILL after a grace period."""
        if self.running():
            try:
                os.killpg(self.proc.pid, signo)
                return self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return self.proc.wait(timeout=STOP_GRACE_S)


class Peers:
    """Starts peers for one test and ends every one of them at teardown."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._peers: list[Peer] = []

    def start(self, name: str, argv: Sequence[str], **kwargs) -> Peer:
        peer = Peer(name, argv, self.folder, **kwargs)
        self._peers.append(peer)
        return peer

    def stop_all(self) -> None:
        for peer in reversed(self._peers):
            try:
                peer.stop()
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass


@pytest.fixture
def peers(tmp_path: Path):
    group = Peers(tmp_path)
    try:
        yield group
    finally:
        group.stop_all()


def servotune_argv(*args: str) -> list[str]:
    """The command line a user types, ``servotune *args``, for this checkout."""
    if SERVOTUNE_SCRIPT.exists():
        return [str(SERVOTUNE_SCRIPT), *args]
    return [sys.executable, "-c", "import sys; from tools.cli import main; sys.exit(main())",
            *args]


@pytest.fixture
def servotune() -> Callable[..., list[str]]:
    """``servotune(*args)`` is the command line a user types, for this checkout."""
    return servotune_argv


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S,
               watch: Sequence[Peer] = ()) -> None:
    """Poll `condition` until it holds; fail naming `what` (with the watched peers' output)
    when it does not within timeout_s, or as soon as a watched peer has ended."""
    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return
        ended = [p for p in watch if not p.running()]
        if ended or time.monotonic() >= deadline:
            why = (f"{', '.join(p.name for p in ended)} ended" if ended
                   else f"not within {timeout_s:.0f} s")
            details = "\n".join(p.describe() for p in watch)
            pytest.fail(f"waiting for {what}: {why}\n{details}", pytrace=False)
        time.sleep(0.2)


def run_tool(argv: Sequence[str], timeout_s: float = WAIT_S) -> subprocess.CompletedProcess:
    """Run a short command to its end (cansend, servotune vcan-up); bounded."""
    return subprocess.run([str(a) for a in argv], capture_output=True, text=True, cwd=ROOT,
                          stdin=subprocess.DEVNULL, timeout=timeout_s, check=False)


# ---- the candump recorder ------------------------------------------------------------------
class Candump:
    """``candump -L <channel>`` in its own process, line-buffered into ``<name>.log``.

    candump writes to a pipe or file with full buffering; ``stdbuf -oL`` makes every frame a
    flushed line, so the test can watch the file grow and wait for a count instead of a time.
    """

    def __init__(self, peers: Peers, name: str = "candump", channel: str = CHANNEL) -> None:
        self.channel = channel
        self.peer = peers.start(name, ["stdbuf", "-oL", "candump", "-L", channel])
        self.log_path = self.peer.out_path.with_suffix(".log")

    def lines(self) -> list[str]:
        return [ln for ln in self.peer.stdout().splitlines() if ln.strip()]

    def wait_ready(self, bus, timeout_s: float = WAIT_S) -> None:
        """Send the probe frame over bus until candump shows it: from then on it records."""
        import can
        probe_text = f"{PROBE_ID:03X}#{PROBE_DATA.hex().upper()}"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.peer.running():
                pytest.fail(f"candump ended before it was ready\n{self.peer.describe()}",
                            pytrace=False)
            bus.send(can.Message(arbitration_id=PROBE_ID, data=PROBE_DATA, is_extended_id=False))
            time.sleep(0.2)
            if any(ln.endswith(probe_text) for ln in self.lines()):
                return
        pytest.fail(f"candump showed no probe frame within {timeout_s:.0f} s\n"
                    f"{self.peer.describe()}", pytrace=False)

    def wait_count(self, count: int, timeout_s: float = WAIT_S) -> None:
        """Wait until candump has shown `count` frames after the probes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.recorded_lines()) >= count:
                return
            time.sleep(0.1)
        pytest.fail(f"candump recorded {len(self.recorded_lines())} of {count} frames within "
                    f"{timeout_s:.0f} s\n{self.peer.describe()}", pytrace=False)

    def wait_flushed(self, bus, timeout_s: float = WAIT_S) -> None:
        """Send the end frame over bus and wait until candump shows it: every frame sent
        before it is then recorded. The recording ends before the end frame."""
        import can
        end_text = f"{PROBE_ID:03X}#{END_DATA.hex().upper()}"
        bus.send(can.Message(arbitration_id=PROBE_ID, data=END_DATA, is_extended_id=False))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(ln.endswith(end_text) for ln in self.lines()):
                return
            if not self.peer.running():
                break
            time.sleep(0.1)
        pytest.fail(f"candump showed no end frame within {timeout_s:.0f} s\n"
                    f"{self.peer.describe()}", pytrace=False)

    def recorded_lines(self) -> list[str]:
        """candump's lines after the leading probe frames and before an end frame."""
        probe_text = f"{PROBE_ID:03X}#{PROBE_DATA.hex().upper()}"
        end_text = f"{PROBE_ID:03X}#{END_DATA.hex().upper()}"
        lines = self.lines()
        start = 0
        while start < len(lines) and lines[start].endswith(probe_text):
            start += 1
        end = next((i for i in range(start, len(lines)) if lines[i].endswith(end_text)),
                   len(lines))
        return lines[start:end]

    def stop(self) -> Path:
        """End candump and write its recording (without probes) as a candump .log file."""
        self.peer.stop(signal.SIGINT)
        self.log_path.write_text("".join(f"{ln}\n" for ln in self.recorded_lines()))
        return self.log_path

    def messages(self) -> list:
        """The recording read back with python-can's own reader of the candump format."""
        import can
        return list(can.LogReader(str(self.stop())))


@pytest.fixture
def candump(peers: Peers) -> Callable[..., Candump]:
    """``candump()`` starts a recorder of vcan0; call ``wait_ready(bus)`` before sending."""
    def start(name: str = "candump", channel: str = CHANNEL) -> Candump:
        return Candump(peers, name, channel)
    return start


@pytest.fixture
def bus():
    """python-can's socketcan bus on vcan0, in the test's own process."""
    import can
    b = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        yield b
    finally:
        b.shutdown()
