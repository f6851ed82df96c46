"""A real signal landing exactly in each short phase of a session: connect, snapshot, a window,
apply, validation, report (the windows and validation are also hit by timing alone in
test_exit_paths.py).

``SERVOTUNE_PAUSE_AT=<phase>`` (tools/interrupt.py, a documented testing aid) makes the session
print ``servotune: paused at <phase>`` and wait there; the test then sends the signal, so it
lands in that phase every time. The pause only records the signal, as at any moment of the
phase; the session takes it where it would anyway. What each test checks is what README
"Ending a session early" promises: exit 128 + signal; up to the validation window the starting
set is back on the drive and the drive is off (params_after.json read back from the drive,
``"interrupted": true``); in the report phase the drive is already off on the final set, the
report is finished and the command still exits 128 + signal. Over Modbus the drive lives in
this process, so its parameters and its state are read from it directly as well.

Each test starts a servotune subprocess and runs a short session (slow stage).
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from drive_emulator.cia402_drive import State
from tests.tools.test_exit_paths import (_assert_rolled_back, _demo, _Job, _tune_modbus,
                                         modbus_drive)  # noqa: F401 (a fixture)
from tools.interrupt import PAUSE_ENV, PAUSE_PHASES
from tools.links.base import state_name

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

ROLLED_BACK = ("connect", "snapshot", "window", "apply", "validation")


def _paused(job: _Job, phase: str) -> None:
    job.wait_for(f"servotune: paused at {phase} ({PAUSE_ENV})")


def _assert_report_complete(folder: Path, *, plots_expected: bool = False) -> str:
    """report.md written whole (atomically: all of it or none): every section, one row per
    window of decisions.jsonl, every plot it names present and shown, nothing cut off."""
    report = (folder / "report.md").read_text()
    assert report.startswith("# servotune session: ")
    assert "## Windows" in report and "## Files" in report
    assert "- `trace.*`: the CAN trace of the whole session" in report
    decisions = (folder / "decisions.jsonl").read_text().splitlines()
    rows = [line for line in report.splitlines() if line.startswith("| ") and
            line.split("|")[1].strip().isdigit()]
    assert len(rows) == len(decisions)
    plots = [line[3:-1] for line in report.splitlines() if line.startswith("- `") and
             line.endswith(".png`")]
    assert bool(plots) or not plots_expected, report
    for name in plots:
        assert (folder / name).stat().st_size > 0
        assert f"![{name}]({name})" in report
    last = f"![{plots[-1]}]({plots[-1]})\n" if plots else "(python-can logger)\n\n"
    assert report.endswith(last), report[-200:]
    return report


def _assert_finished_then_interrupted(folder: Path, signum: int, rc: int, err: str) -> dict:
    """The report phase: the session had ended, its files are whole, the exit says signal."""
    assert rc == 128 + signum, err
    assert "Traceback" not in err
    assert "interrupted" in err.splitlines()[-1]
    after = json.loads((folder / "params_after.json").read_text())
    assert "interrupted" not in after
    assert after["status"] in ("converged", "max_windows", "restored_start")
    assert state_name(after["statusword"]) != "OPERATION ENABLED"
    report = _assert_report_complete(folder, plots_expected=True)
    assert f"status {after['status']}" in report
    return after


def test_every_phase_of_the_session_has_a_pause_point():
    """Each phase a test below pauses in is one of the aid's phases and the other way round."""
    assert set(PAUSE_PHASES) == set(ROLLED_BACK) | {"report"}


# ---- tune over Modbus: the drive's parameters and state read from it directly ----------------

@pytest.mark.parametrize("signum, phase", [
    (signal.SIGINT, "connect"),
    (signal.SIGTERM, "snapshot"),
    (signal.SIGHUP, "window"),
    (signal.SIGINT, "apply"),
    (signal.SIGTERM, "validation"),
])
def test_a_signal_in_a_phase_of_a_modbus_tune_rolls_back(tmp_path, modbus_drive, signum, phase):
    start = modbus_drive.raw()
    job = _tune_modbus(modbus_drive.server.port, tmp_path / "t", 2, {PAUSE_ENV: phase})
    _paused(job, phase)
    err = job.signal_and_wait(signum)
    after = _assert_rolled_back(tmp_path / "t", signum, job.proc.returncode, err)
    assert after["raw"] == start == modbus_drive.raw()
    assert modbus_drive.drive.state is not State.OPERATION_ENABLED
    _assert_report_complete(tmp_path / "t")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_in_the_report_phase_of_a_modbus_tune_finishes_the_files(
        tmp_path, modbus_drive, signum):
    job = _tune_modbus(modbus_drive.server.port, tmp_path / "t", 2, {PAUSE_ENV: "report"})
    _paused(job, "report")
    assert modbus_drive.drive.state is not State.OPERATION_ENABLED   # off before the report
    assert not (tmp_path / "t" / "report.md").exists()
    err = job.signal_and_wait(signum)
    after = _assert_finished_then_interrupted(tmp_path / "t", signum, job.proc.returncode, err)
    assert after["raw"] == modbus_drive.raw()
    assert modbus_drive.drive.state is not State.OPERATION_ENABLED


# ---- demo over CANopen (the drive in the subprocess: read back by the session) -----------------

@pytest.mark.parametrize("signum, phase", [
    (signal.SIGHUP, "connect"),
    (signal.SIGINT, "snapshot"),
    (signal.SIGTERM, "apply"),
])
def test_a_signal_in_a_phase_of_a_demo_rolls_back(tmp_path, signum, phase):
    job = _demo(tmp_path / "demo", 2, {PAUSE_ENV: phase})
    _paused(job, phase)
    err = job.signal_and_wait(signum)
    folder = tmp_path / "demo" / "constant"
    _assert_rolled_back(folder, signum, job.proc.returncode, err)
    _assert_report_complete(folder)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_in_the_report_phase_of_a_demo_finishes_the_files(tmp_path, signum):
    job = _demo(tmp_path / "demo", 2, {PAUSE_ENV: "report"})
    _paused(job, "report")
    err = job.signal_and_wait(signum)
    _assert_finished_then_interrupted(tmp_path / "demo" / "constant", signum,
                                      job.proc.returncode, err)


def test_an_unknown_pause_phase_is_refused_before_the_bus(tmp_path):
    job = _Job(["demo", "--scenario", "constant", "--out", str(tmp_path / "d")],
               {PAUSE_ENV: "windows"})
    rc = job.proc.wait(60)
    job._reader.join(5)
    err = "".join(job.lines)
    assert rc == 2, err
    assert f"{PAUSE_ENV}='windows' is not a phase" in err and "report" in err
    assert not (tmp_path / "d").exists()
