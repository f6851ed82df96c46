"""The servotune entry point: help, and no traceback for a user's mistake."""

import subprocess
import sys


def test_cli_unknown_command_exits_2_without_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "no-such-command"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "invalid choice" in proc.stderr
