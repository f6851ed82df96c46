"""A tune or demo ended by a real signal (SIGINT, SIGTERM, SIGHUP) at any phase rolls back.

Each test starts `servotune demo` or `servotune tune --transport modbus` as a subprocess, waits
for a phase (a window applied, the validation window), sends a real signal and then reads what
the session left: the exit status 128 + signal, params_after.json read back from the drive
(equal to the snapshot), the drive's statusword (not OPERATION ENABLED) and report.md. Over
Modbus the drive lives in this process, so its state and parameters are read from it directly.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from drive_emulator.cia402_drive import State
from drive_emulator.device import DriveEmulator
from drive_emulator.modbus_server import start_drive_modbus_server
from tools.links.base import state_name
from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))

pytestmark = pytest.mark.timeout(240)


class _Job:
    """A servotune subprocess whose stderr lines are collected while it runs."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *argv], cwd=ROOT,
                                     env=dict(ENV, **(env or {})), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def wait_for(self, text: str, timeout_s: float = 150.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            if self.proc.poll() is not None:
                self._reader.join(5)
                pytest.fail(f"the job ended ({self.proc.returncode}) before {text!r}:\n"
                            + "".join(self.lines))
            time.sleep(0.05)
        pytest.fail(f"no {text!r} within {timeout_s} s:\n" + "".join(self.lines))

    def signal_and_wait(self, signum: int, timeout_s: float = 90.0) -> str:
        self.proc.send_signal(signum)
        try:
            self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        self.proc.stdout.close()
        return "".join(self.lines)


def _assert_rolled_back(folder: Path, signum: int, rc: int, err: str) -> dict:
    assert rc == 128 + signum, err
    assert "Traceback" not in err
    before = json.loads((folder / "params_before.json").read_text())
    after = json.loads((folder / "params_after.json").read_text())
    assert after["interrupted"] is True
    assert after["raw"] == before["raw"]
    assert state_name(after["statusword"]) != "OPERATION ENABLED"
    assert (folder / "report.md").read_text().count("interrupted") >= 1
    return after


# ---- demo (CANopen, lockstep) ------------------------------------------------------------------

def _demo(out: Path, max_windows: int, env: dict[str, str] | None = None) -> _Job:
    return _Job(["demo", "--scenario", "constant", "--window", "200", "--max-windows",
                 str(max_windows), "--out", str(out)], env)


def test_sigint_during_the_validation_window_of_a_demo_rolls_back(tmp_path):
    job = _demo(tmp_path / "demo", 2)
    job.wait_for("validation window on the final set")
    err = job.signal_and_wait(signal.SIGINT)
    _assert_rolled_back(tmp_path / "demo" / "constant", signal.SIGINT, job.proc.returncode, err)


@pytest.mark.parametrize("signum, phase", [
    (signal.SIGTERM, "window  1:"),
    (signal.SIGHUP, "window  1:"),
    (signal.SIGTERM, "found node 1"),          # connect / snapshot: taken at the enable
])
def test_sigterm_or_sighup_mid_demo_rolls_back_and_exits_128_plus_signal(tmp_path, signum,
                                                                           phase):
    job = _demo(tmp_path / "demo", 20)
    job.wait_for(phase)
    err = job.signal_and_wait(signum)
    _assert_rolled_back(tmp_path / "demo" / "constant", signum, job.proc.returncode, err)


# ---- tune over Modbus (the drive in this process) ----------------------------------------------

class _ModbusDrive:
    """An emulated drive in realtime timing sped up 40 times, served over Modbus TCP."""

    def __init__(self) -> None:
        channel = f"exit-paths-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drive = DriveEmulator(self.bus, 1, timing="realtime", speed=40.0, seed=1).start()
        self.server = start_drive_modbus_server(self.drive, "127.0.0.1", 0)

    def raw(self) -> dict[str, int]:
        profile = DriveProfile.default()
        od = self.drive.dictionary
        return {n: int(od.get((profile.params[n].index, profile.params[n].subindex)))
                for n in LOGICAL_PARAMS}

    def close(self) -> None:
        self.server.stop()
        self.drive.stop()
        self.bus.shutdown()


@pytest.fixture
def modbus_drive():
    d = _ModbusDrive()
    try:
        yield d
    finally:
        d.close()


def _tune_modbus(port: int, out: Path, max_windows: int,
                 env: dict[str, str] | None = None) -> _Job:
    return _Job(["tune", "--transport", "modbus", "--port", str(port), "--window", "200",
                 "--max-windows", str(max_windows), "--poll", "0.2", "--out", str(out)], env)


@pytest.mark.parametrize("signum, phase", [
    (signal.SIGINT, "validation window on the final set"),
    (signal.SIGTERM, "window  1:"),
    (signal.SIGHUP, "window  1:"),
])
def test_a_signal_to_a_modbus_tune_rolls_the_drive_back_and_disables_it(
        tmp_path, modbus_drive, signum, phase):
    start = modbus_drive.raw()
    job = _tune_modbus(modbus_drive.server.port, tmp_path / "t", 2 if "validation" in phase
                       else 20)
    job.wait_for(phase)
    err = job.signal_and_wait(signum)
    _assert_rolled_back(tmp_path / "t", signum, job.proc.returncode, err)
    assert modbus_drive.raw() == start
    assert modbus_drive.drive.state not in (State.OPERATION_ENABLED,)
