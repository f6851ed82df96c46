"""`servotune vcan-up` on a real kernel with vcan (inside the VM, as root)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.vcan.conftest import run_tool

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(240)]

NAME = "stvcan1"


def _flags(name: str) -> int:
    return int(Path("/sys/class/net", name, "flags").read_text(), 16)


def test_vcan_up_creates_a_new_interface_and_a_second_run_changes_nothing(servotune):
    if Path("/sys/class/net", NAME).exists():
        run_tool(["ip", "link", "del", NAME])
    try:
        first = run_tool(servotune("vcan-up", NAME))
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
        second = run_tool(servotune("vcan-up", NAME))
        assert second.returncode == 0, second.stderr
        assert second.stdout.strip() == f"{NAME}: already up, nothing to do"
    finally:
        if Path("/sys/class/net", NAME).exists():
            run_tool(["ip", "link", "del", NAME])
