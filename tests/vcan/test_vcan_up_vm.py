"""`servotune vcan-up` on a real kernel with vcan (inside the VM, as root).

One `servotune` start costs 20-60 s in the guest (see docs/vcan.md), so the command line runs
once, to create the link; the second, idempotent call goes through the same function in this
process, against the same real sysfs.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.vcan.conftest import CHANNEL, SERVOTUNE_START_S, run_tool
from tools.commands.vcan_up import vcan_up

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(2 * SERVOTUNE_START_S)]

NAME = "stvcan1"


def _flags(name: str) -> int:
    return int(Path("/sys/class/net", name, "flags").read_text(), 16)


def test_vcan_up_creates_a_new_interface_and_a_second_run_changes_nothing(servotune):
    if Path("/sys/class/net", NAME).exists():
        run_tool(["ip", "link", "del", NAME])
    try:
        first = run_tool(servotune("vcan-up", NAME), timeout_s=SERVOTUNE_START_S)
        if os.geteuid() != 0:          # a developer's host with vcan0 but without root
            assert first.returncode == 2
            assert f"creating {NAME} needs root" in first.stderr
            return
        assert first.returncode == 0, first.stderr
        assert first.stdout.strip() == f"{NAME}: up (vcan, kernel {os.uname().release})"
        assert int(Path("/sys/class/net", NAME, "type").read_text()) == 280   # ARPHRD_CAN
        assert _flags(NAME) & 0x1                                              # IFF_UP
        link = run_tool(["ip", "-details", "link", "show", NAME])
        assert "vcan" in link.stdout.split()
        assert vcan_up(NAME) == f"{NAME}: already up, nothing to do"
        # vcan0, brought up by the VM stage (or the developer) before the tests:
        assert vcan_up(CHANNEL) == f"{CHANNEL}: already up, nothing to do"
    finally:
        if Path("/sys/class/net", NAME).exists():
            run_tool(["ip", "link", "del", NAME])
