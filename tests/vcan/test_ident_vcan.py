"""Identification over SocketCAN on a real kernel: `servotune emulate` of the zhao drive and
`servotune identify` in separate processes, as a user runs them.

The drive runs in real time (its own clock), so the sweep's timing is the drive's, not the
master's; the master polls the generator status and uploads each trace by SDO block upload
through the kernel's vcan0. The truth the fit is compared with is the drive model's transfer
function from its parameters (drive_emulator.zhao), not anything the sweep produced.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoParams, frequency_response
from tests.vcan.conftest import CHANNEL, SERVOTUNE_START_S, Peers, servotune_argv

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(900)]

NODE = 4
ROOT = Path(__file__).resolve().parents[2]
# Five frequencies from 2 to 40 Hz, 0.25 s recorded each: about 5 s of drive time. The bound
# leaves a slow guest (software emulation) room for the sweep and its uploads.
SWEEP_ARGS = ("--f-min", "2", "--f-max", "40", "--count", "5", "--record", "0.25")
SWEEP_S = 300.0


def test_identify_against_emulate_in_two_processes_fits_the_true_model(tmp_path):
    peers = Peers(tmp_path)
    out = tmp_path / "identify-out"
    try:
        drive = peers.start("emulate", servotune_argv(
            "emulate", "--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(NODE),
            "--timing", "realtime", "--plant", str(ROOT / "drive_emulator" / "zhao_plant.toml")))
        drive.wait_output(f"servotune emulate: node {NODE} on socketcan:{CHANNEL}",
                          timeout_s=SERVOTUNE_START_S)
        ident = peers.start("identify", servotune_argv(
            "identify", "--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(NODE),
            *SWEEP_ARGS, "--out", str(out), "--quiet"))
        rc = ident.wait(timeout_s=SERVOTUNE_START_S + SWEEP_S)
        assert rc == 0, ident.describe()
        assert drive.running(), "the emulated drive ended during the sweep"
    finally:
        peers.stop_all()
    doc = json.loads((out / "model.json").read_text())
    assert doc["sweep"]["frequencies"] == 5
    assert (out / "bode.png").stat().st_size > 1000
    num, den = np.array(doc["model"]["num"]), np.array(doc["model"]["den"])
    f = np.logspace(math.log10(2.0), math.log10(40.0), 100)
    s = 2j * np.pi * f
    h_fit = np.polyval(num, s) / np.polyval(den, s)
    h_true = frequency_response(ZhaoParams(), f)
    assert np.max(np.abs(20 * np.log10(np.abs(h_fit / h_true)))) < 0.5
    assert np.max(np.abs(np.degrees(np.angle(h_fit / h_true)))) < 6.0
