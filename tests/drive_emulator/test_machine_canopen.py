"""The multi-node SCARA machine with the canopen library as the master of both nodes."""

from __future__ import annotations

import math
import struct
import threading
import time
import uuid

import can
import canopen
import pytest

from drive_emulator.machine import PRODUCT_CODE_MACHINE, MachineEmulator
from drive_emulator.scara import ScaraPlant
from protocol.machine import ARM_POSITION_INDEX


@pytest.fixture
def machine_net():
    channel = f"h6-machine-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    emulator = MachineEmulator(drive_bus, ScaraPlant()).start()
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    nodes = {}
    for nid in (1, 2):
        node = canopen.RemoteNode(nid, canopen.ObjectDictionary())
        net.add_node(node)
        nodes[nid] = node
    try:
        yield emulator, net, nodes
    finally:
        net.disconnect()
        emulator.stop()
        drive_bus.shutdown()


def u32(node, index, sub=0):
    return struct.unpack("<I", node.sdo.upload(index, sub)[:4])[0]


def test_both_nodes_answer_sdo_and_walk_to_operation_enabled(machine_net):
    _, net, nodes = machine_net
    for nid, node in nodes.items():
        assert u32(node, 0x1000) == 0x00020192
        assert u32(node, 0x1018, 2) == PRODUCT_CODE_MACHINE
        assert u32(node, 0x1018, 4) == nid
        assert u32(node, 0x1600, 1) == (0x607A << 16) | 32          # RPDO1: target position
        assert u32(node, 0x1A00, 1) == (0x6064 << 16) | 32          # TPDO1: motor position
        assert u32(node, 0x1A00, 2) == (ARM_POSITION_INDEX << 16) | 32
        node.sdo.download(0x6060, 0, struct.pack("<b", 8))
        for cw in (6, 7, 15):
            node.sdo.download(0x6040, 0, struct.pack("<H", cw))
        assert struct.unpack("<H", node.sdo.upload(0x6041, 0))[0] & 0x6F == 0x27
        assert struct.unpack("<b", node.sdo.upload(0x6061, 0))[0] == 8
    with pytest.raises(canopen.SdoAbortedError):
        nodes[1].sdo.download(0x6060, 0, struct.pack("<b", 3))     # CSP only


def test_one_sync_moves_the_shared_mechanism_and_both_tpdos_answer(machine_net):
    """RPDO targets for both nodes at each SYNC: each SYNC's TPDOs arrive (motor and arm
    counts); joint 1 ramps to its target while joint 2 is told to hold, yet joint 2's arm moves
    (the coupling of the shared arm: M12 cos q2 and the spring). At rest the arm scale and the
    motor encoder agree through the gear ratio."""
    emulator, net, nodes = machine_net
    plant = emulator.plant
    net.nmt.state = "OPERATIONAL"
    for node in nodes.values():
        node.sdo.download(0x6060, 0, struct.pack("<b", 8))
        for cw in (6, 7, 15):
            node.sdo.download(0x6040, 0, struct.pack("<H", cw))
    got: dict[int, list[tuple[int, int]]] = {0x181: [], 0x182: []}
    lock = threading.Lock()

    def on_tpdo(can_id, data, timestamp):
        with lock:
            got[can_id].append(struct.unpack("<ii", bytes(data)))

    for cid in got:
        net.subscribe(cid, on_tpdo)
    j1 = plant.joints[0]
    counts_per_rad1 = j1.encoder_counts_per_rev * j1.gear_ratio / (2 * math.pi)
    goal1 = int(0.2 * counts_per_rad1)
    n_sync = 400
    arm2_peak = 0
    for k in range(n_sync):
        ramp = min(1.0, k / 200)
        net.send_message(0x201, struct.pack("<i", int(goal1 * ramp)))
        net.send_message(0x202, struct.pack("<i", 0))
        net.sync.transmit()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            with lock:
                if len(got[0x181]) > k and len(got[0x182]) > k:
                    arm2_peak = max(arm2_peak, abs(got[0x182][-1][1]))
                    break
            time.sleep(0.0002)
    assert emulator.counters.syncs == n_sync
    assert len(got[0x181]) == n_sync and len(got[0x182]) == n_sync
    motor1, arm1 = got[0x181][-1]
    assert abs(motor1 - goal1) < 0.01 * goal1
    arm_per_motor = j1.arm_encoder_counts_per_rev / (j1.encoder_counts_per_rev * j1.gear_ratio)
    assert abs(arm1 - motor1 * arm_per_motor) < 0.002 * abs(arm1)
    assert arm2_peak > 100                 # joint 2 was pushed by joint 1's motion
    true_counts = emulator.machine.motor_counts()
    assert abs(true_counts[0] - motor1) < 0.01 * goal1


def test_a_machine_built_outside_plugs_in_and_holds_its_start():
    """MachineEmulator(machine=...) serves any mechanism of the contract (here a ScaraMachine
    started away from 0): the nodes' targets start at its motor angles, so SYNCs without RPDOs
    keep it still, and 0x6064 is its encoder."""
    from drive_emulator.scara import ScaraMachine

    plant = ScaraPlant()
    mech = ScaraMachine(plant, initial_rad=(0.4, -0.7))
    channel = f"h6-machine-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emulator = MachineEmulator(drive_bus, machine=mech)
        start = mech.motor_counts()
        for _ in range(200):
            emulator.handle(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        assert emulator.counters.syncs == 200
        after = mech.motor_counts()
        for j in range(2):
            assert abs(after[j] - start[j]) <= 2
            assert emulator.nodes[plant.joints[j].node_id].od.get(0x6064) == after[j]
        assert mech.arm_rad()[1] == pytest.approx(-0.7, abs=1e-6)
    finally:
        drive_bus.shutdown()
