"""The SCARA scenario over SocketCAN: `servotune emulate` of the two-node SCARA machine and
`servotune demo --scenario scara --scara-bus external` in separate processes.

The master streams both nodes at one SYNC in lockstep (the guest runs Python ~25 times slower
than a host: a 2 ms wall-clock schedule is not what this stage can judge); a short estimation
(2 s of random reference, no refinement: about 5,000 SYNCs) keeps the run near 8 minutes. The truth is the
plant file both processes read; the master sees only the bus.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.vcan.conftest import CHANNEL, SERVOTUNE_START_S, Peers, servotune_argv

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(2400)]

NODE = 11
ROOT = Path(__file__).resolve().parents[2]
RUN_S = 1800.0


def test_scara_demo_against_the_machine_emulator_in_two_processes(tmp_path):
    peers = Peers(tmp_path)
    out = tmp_path / "demo-out"
    plant = str(ROOT / "drive_emulator" / "scara_plant.toml")
    try:
        machine = peers.start("emulate", servotune_argv(
            "emulate", "--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(NODE),
            "--plant", plant))
        machine.wait_output(f"SCARA machine, nodes {NODE}, {NODE + 1} on socketcan:{CHANNEL}",
                            timeout_s=SERVOTUNE_START_S)
        demo = peers.start("demo", servotune_argv(
            "demo", "--scenario", "scara", "--scara-bus", "external", "--interface", "socketcan",
            "--channel", CHANNEL, "--node-id", str(NODE), "--timing", "lockstep",
            "--estimate-s", "2", "--refine-steps", "0", "--plant", plant, "--out", str(out),
            "--json"))
        rc = demo.wait(timeout_s=SERVOTUNE_START_S + RUN_S)
        assert machine.running(), "the machine emulator ended during the run"
    finally:
        peers.stop_all()
    doc = json.loads((out / "scara" / "scara.json").read_text())
    assert doc["bus"]["timing"] == "lockstep"
    assert doc["bus"]["tpdo_lost"] == 0 and doc["bus"]["syncs"] > 4000
    for j in doc["joints"]:
        # even a short estimation beats the PD servo alone by far on tracking
        assert j["adaptive"]["tracking_rms_deg"] < 0.5 * j["pd"]["tracking_rms_deg"], j
    assert rc in (0, 1), demo.describe()      # 1: a threshold of the full run not met (short run)
