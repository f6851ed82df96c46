"""The multi-axis CSP master against the SCARA machine emulator on a virtual bus."""

from __future__ import annotations

import math
import uuid

import can
import pytest

from drive_emulator.machine import MachineEmulator
from drive_emulator.scara import ScaraPlant
from tools.master.multi import MultiCspMaster, MultiMasterError


@pytest.fixture
def rig():
    ch = f"h6-multi-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=ch)
    master_bus = can.Bus(interface="virtual", channel=ch)
    emulator = MachineEmulator(drive_bus, ScaraPlant()).start()
    try:
        yield emulator, master_bus
    finally:
        emulator.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


@pytest.mark.parametrize("lockstep", [True, False])
def test_both_nodes_follow_their_targets_at_one_sync(rig, lockstep):
    """Ramps for both joints streamed by RPDO: every SYNC is answered by both nodes in lockstep
    (none lost), each joint ends at its target, the emulator saw exactly the master's SYNCs.
    Periodic timing on a loaded host may lose or delay some TPDOs: counted, never fatal."""
    emulator, bus = rig
    plant = emulator.plant
    kc = [j.encoder_counts_per_rev * j.gear_ratio / (2 * math.pi) for j in plant.joints]
    goal = (0.15, -0.25)
    n = 500

    def step(k, samples):
        assert len(samples) == 2 and all(s is not None for s in samples)
        r = min(1.0, k / 250)
        return [goal[j] * r * kc[j] for j in range(2)]

    with MultiCspMaster(bus, plant.node_ids, 0.002, lockstep=lockstep) as master:
        stats = master.run(n, step)
        last = master._last
    assert stats.syncs == n and stats.cycles == n
    assert stats.tpdo_received + stats.tpdo_lost == 2 * n
    if lockstep:
        assert stats.tpdo_lost == 0 and stats.tpdo_late == 0
    else:
        assert stats.sync_rate_hz == pytest.approx(500.0, rel=0.2)
        assert stats.tpdo_received > n
    assert emulator.counters.syncs == n
    for j in range(2):
        assert abs(last[j][0] / kc[j] - goal[j]) < 0.01 * abs(goal[j])


def test_bad_arguments_and_a_missing_node_are_clear_errors(rig):
    _, bus = rig
    with pytest.raises(MultiMasterError, match="distinct"):
        MultiCspMaster(bus, (1, 1))
    with pytest.raises(MultiMasterError, match="period_s"):
        MultiCspMaster(bus, (1, 2), 1e-5)
    m = MultiCspMaster(bus, (1, 9), sdo_timeout_s=0.1)
    try:
        with pytest.raises(MultiMasterError, match="no answer from node 9"):
            m.setup()
    finally:
        m.close()
