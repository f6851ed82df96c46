"""`servotune emulate --modbus` and `servotune tune --transport modbus`, as a user runs them:
two processes, the drive served over Modbus TCP on 127.0.0.1, a whole session through it."""

from __future__ import annotations

from tests.tools.test_tuner_plants import CALIBRATION_FLAGS

# the paper's method with the calibration flags the profile carried until issue 13
CALIBRATION_ARGS = [a for k, v in CALIBRATION_FLAGS.items() for a in ("--tuner", f"{k}={v}")]

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _servotune(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_tune_over_modbus_against_an_emulator_in_another_process(tmp_path):
    port = _free_port()
    emu = _servotune("emulate", "--interface", "virtual", "--channel", f"mb-{port}",
                     "--node-id", "4", "--timing", "realtime", "--speed", "40",
                     "--modbus", f"127.0.0.1:{port}")
    try:
        first = emu.stdout.readline()
        assert f"Modbus TCP 127.0.0.1:{port} unit 4" in first, first
        tune = subprocess.run(
            [sys.executable, "-m", "tools.cli", "tune", "--method", "paper", "--transport", "modbus", "--port",
             str(port), "--node-id", "4", "--window", "200", "--max-windows", "4", "--poll",
             "0.2", "--json", "--out", str(tmp_path / "s"), *CALIBRATION_ARGS],
            cwd=ROOT, capture_output=True, text=True, timeout=240)
        assert tune.returncode == 0, tune.stderr
        doc = json.loads(tune.stdout)
        (s,) = doc["scenarios"]
        assert s["lost_records"] == 0
        assert s["after"]["mae_vel"] < 0.5 * s["before"]["mae_vel"]
        for name in ("params_before.json", "params_after.json", "decisions.jsonl", "log.csv",
                     "report.md"):
            assert (tmp_path / "s" / name).is_file(), name
        assert not list((tmp_path / "s").glob("trace.*"))  # Modbus: no CAN trace
    finally:
        emu.send_signal(signal.SIGINT)
        try:
            emu.wait(timeout=30)
        finally:
            if emu.poll() is None:
                emu.kill()
    assert emu.returncode == 0


def test_tune_over_modbus_with_nobody_listening_names_the_address(tmp_path):
    port = _free_port()
    t0 = time.monotonic()
    tune = subprocess.run(
        [sys.executable, "-m", "tools.cli", "tune", "--method", "paper", "--transport", "modbus", "--port", str(port),
         "--out", str(tmp_path / "s")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert tune.returncode == 1
    assert f"127.0.0.1:{port}" in tune.stderr
    assert "Traceback" not in tune.stderr
    assert time.monotonic() - t0 < 120


def test_emulate_with_a_bad_modbus_address_is_one_line_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "emulate", "--interface", "virtual", "--channel",
         "x", "--node-id", "1", "--modbus", "127.0.0.1:notaport"],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "--modbus" in proc.stderr and "Traceback" not in proc.stderr
