"""A multi-axis emulated machine: several CiA 402 nodes on one bus sharing one mechanism.

``MachineEmulator(bus, plant)`` serves one node per joint of ``plant`` (node ids from the plant
file), each with its own object dictionary, SDO server, NMT slave and PDOs, and steps the shared
mechanism (``drive_emulator.scara.ScaraMachine``) once per SYNC by the SYNC period 0x1006 (sync
timing: nothing moves between SYNCs, a run is reproducible, and a master sending SYNC on the
wall clock drives it just as well). The mechanism object needs only ``n_axes``,
``step_sync(targets_rad, period_s)``, ``motor_counts()`` and ``arm_counts()`` and a ``plant``
with ``joints[j].node_id / gear_ratio / encoder_counts_per_rev``: another machine (a delta
robot) plugs in the same way.

Each node (mode CSP only, 0x6060 = 8):

==========  ======================================================================
0x6040/41   controlword / statusword, the CiA 402 state machine (protocol.cia402)
0x607A      target position, motor encoder counts (RPDO1 by default, type 1)
0x6064      position actual value, motor encoder counts (TPDO1 by default, type 1)
0x2F50      arm-side position from the external scale, arm counts (TPDO1 by default)
0x1006      communication cycle period, us (default 2000; node 1's value is used)
==========  ======================================================================

At a SYNC each node applies its buffered RPDOs and samples its TPDOs (the state at the end of
the previous cycle, as ``drive_emulator.device`` does), then the mechanism runs one period with
the new targets. A node not in OPERATION ENABLED + CSP holds its last set-point.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import can

from protocol.cia402 import Cia402State, OpMode, add_cia402_objects, next_state, statusword_bits
from protocol.cobid import sdo_rx_cobid, sdo_tx_cobid
from protocol.errors import FrameError
from protocol.machine import ARM_POSITION_INDEX
from protocol.nmt import NmtSlave
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.pdo import PdoScheduler, add_pdo_objects, set_default_mapping
from protocol.sdo import SdoServer
from protocol.vendor import DEVICE_TYPE, REVISION, VENDOR_ID

from drive_emulator.errors import DeviceConfigError
from drive_emulator.scara import ScaraMachine, ScaraPlant

__all__ = ["MachineEmulator", "MachineCounters", "PRODUCT_CODE_MACHINE"]

PRODUCT_CODE_MACHINE = 0x00000502     # "5-02": a node of a multi-axis machine
_STATUS_REMOTE = 1 << 9
_STATUS_TARGET_REACHED = 1 << 10
_SYNC_ID = 0x80


@dataclass
class MachineCounters:
    syncs: int = 0
    frames: int = 0
    bad_frames: int = 0


class _Node:
    """One CiA 402 node of the machine."""

    def __init__(self, node_id: int, axis: int, counts_per_rad: float) -> None:
        self.node_id = node_id
        self.axis = axis
        self.counts_per_rad = counts_per_rad
        od = ObjectDictionary()
        U8, U16, U32, I32 = (DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32,
                             DataType.INTEGER32)
        od.add(OdEntry(0x1000, 0, "Device type", U32, Access.CONST, DEVICE_TYPE))
        od.add(OdEntry(0x1001, 0, "Error register", U8, Access.RO, 0))
        od.add(OdEntry(0x1006, 0, "Communication cycle period", U32, Access.RW, 2000, min=250,
                       max=100000, unit="us"))
        od.add_record(0x1018, "Identity object", [
            OdEntry(0x1018, 1, "Vendor-ID", U32, Access.RO, VENDOR_ID),
            OdEntry(0x1018, 2, "Product code", U32, Access.RO, PRODUCT_CODE_MACHINE),
            OdEntry(0x1018, 3, "Revision number", U32, Access.RO, REVISION),
            OdEntry(0x1018, 4, "Serial number", U32, Access.RO, node_id)])
        add_cia402_objects(od, modes=(OpMode.CSP,))
        od.add(OdEntry(ARM_POSITION_INDEX, 0, "Arm position (external scale)", I32, Access.RO, 0,
                       unit="inc (arm scale)", pdo_mappable=True))
        add_pdo_objects(od, node_id)
        set_default_mapping(od, "rpdo", 1, [(0x607A, 0, 32)], trans_type=1)
        set_default_mapping(od, "tpdo", 1, [(0x6064, 0, 32), (ARM_POSITION_INDEX, 0, 32)],
                            trans_type=1)
        self.od = od
        self.sdo = SdoServer(od, node_id)
        self.nmt = NmtSlave(node_id)
        self.pdo = PdoScheduler(od)
        self.state = Cia402State.SWITCH_ON_DISABLED
        self.prev_cw = 0
        self.hold_counts = 0
        od.on_write(0x6040, self._on_controlword)
        od.on_write(0x6060, lambda v: od.set(0x6061, v))
        self._show_state()

    def _show_state(self) -> None:
        self.od.set(0x6041, statusword_bits(self.state) | _STATUS_REMOTE | _STATUS_TARGET_REACHED)

    def _on_controlword(self, cw: int) -> None:
        state, _ = next_state(self.state, int(cw), self.prev_cw)
        self.prev_cw = int(cw)
        if state is Cia402State.OPERATION_ENABLED and self.state is not state:
            self.od.set(0x607A, self.hold_counts)      # no jump at enable
        self.state = state
        self._show_state()

    @property
    def csp_enabled(self) -> bool:
        return (self.state is Cia402State.OPERATION_ENABLED
                and self.od.get(0x6061) == int(OpMode.CSP))


class MachineEmulator:
    """The machine's nodes on ``bus``; ``start()`` / ``stop()`` a background thread (or call
    ``handle(msg)`` from your own loop). The bus is not closed."""

    def __init__(self, bus: can.BusABC, plant: ScaraPlant | None = None,
                 initial_rad: tuple[float, ...] | None = None, machine=None) -> None:
        """``machine``: any mechanism of the contract above, already built (a delta robot);
        then ``plant`` is its ``machine.plant`` and the start targets are its motor angles.
        Without it a ``ScaraMachine`` of ``plant`` (default: the built-in SCARA) at
        ``initial_rad`` (default 0)."""
        self.bus = bus
        if machine is not None:
            self.machine = machine
            self.plant = machine.plant
        else:
            self.plant = ScaraPlant() if plant is None else plant
            self.plant.validate()
            init = (tuple(initial_rad) if initial_rad is not None
                    else (0.0,) * len(self.plant.joints))
            self.machine = ScaraMachine(self.plant, initial_rad=init)
        if len(self.plant.joints) != self.machine.n_axes:
            raise DeviceConfigError(f"{self.machine.n_axes} axes but {len(self.plant.joints)} "
                                    "joints in the plant")
        ids = [jp.node_id for jp in self.plant.joints]
        if len(set(ids)) != len(ids):
            raise DeviceConfigError(f"node ids must differ (got {ids})")
        self.nodes: dict[int, _Node] = {}
        for j, jp in enumerate(self.plant.joints):
            cpr = jp.encoder_counts_per_rev * jp.gear_ratio / (2 * math.pi)
            self.nodes[jp.node_id] = _Node(jp.node_id, j, cpr)
        counts = self.machine.motor_counts()
        self._targets = [0.0] * len(self.nodes)
        for n in self.nodes.values():
            self._targets[n.axis] = counts[n.axis] / n.counts_per_rad
        self.counters = MachineCounters()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sdo_rx = {sdo_rx_cobid(n): node for n, node in self.nodes.items()}
        self._publish()
        for node in self.nodes.values():
            node.hold_counts = node.od.get(0x6064)

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "MachineEmulator":
        if self._thread is not None:
            raise DeviceConfigError("the machine emulator is already running")
        self._boot()
        self._thread = threading.Thread(target=self._run, name="machine-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "MachineEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _boot(self) -> None:
        for node in self.nodes.values():
            self._send(0x700 + node.node_id, node.nmt.boot())

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.handle(msg)

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except can.CanError:
            pass

    # ------------------------------------------------------------------ frames
    def handle(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return
        with self._lock:
            self.counters.frames += 1
            cid = msg.arbitration_id
            data = bytes(msg.data)
            try:
                if cid == 0:
                    self._on_nmt(data)
                elif cid == _SYNC_ID:
                    self._on_sync()
                elif cid in self._sdo_rx:
                    node = self._sdo_rx[cid]
                    if node.nmt.sdo_allowed:
                        for reply in node.sdo.handle_all(data):
                            self._send(sdo_tx_cobid(node.node_id), reply)
                else:
                    for node in self.nodes.values():
                        if node.nmt.pdo_allowed and node.pdo.on_rpdo(cid, data):
                            break
            except FrameError:
                self.counters.bad_frames += 1

    def _on_nmt(self, data: bytes) -> None:
        for node in self.nodes.values():
            before = node.nmt.state
            state = node.nmt.handle(data)
            if state is None:
                continue
            if state != before:
                node.pdo.reset()
            if node.nmt.bootup_pending:
                self._send(0x700 + node.node_id, node.nmt.boot())

    def _on_sync(self) -> None:
        self.counters.syncs += 1
        for node in self.nodes.values():
            if node.nmt.pdo_allowed:
                for cobid, payload in node.pdo.on_sync():
                    self._send(cobid, payload)
        for node in self.nodes.values():
            j = node.axis
            if node.csp_enabled:
                self._targets[j] = node.od.get(0x607A) / node.counts_per_rad
            node.hold_counts = int(round(self._targets[j] * node.counts_per_rad))
        first = self.nodes[self.plant.joints[0].node_id]
        period_s = first.od.get(0x1006) * 1e-6
        self.machine.step_sync(self._targets, period_s)
        self._publish()

    def _publish(self) -> None:
        motor = self.machine.motor_counts()
        arm = self.machine.arm_counts()
        for node in self.nodes.values():
            node.od.set(0x6064, _i32(motor[node.axis]))
            node.od.set(ARM_POSITION_INDEX, _i32(arm[node.axis]))


def _i32(v: int) -> int:
    return ((int(v) + (1 << 31)) % (1 << 32)) - (1 << 31)
