"""CANopen SDO and Modbus writing the same 32-bit object at once never tear it.

An SDO server (protocol.sdo.SdoServer) answers on a python-can virtual bus in its own thread,
the Modbus server in its own; both serve one dictionary. Writers on both sides store values
whose two halves differ; readers on both sides must only ever see whole values.
"""

from __future__ import annotations

import threading
import uuid

import can
from pymodbus.client import ModbusTcpClient

from protocol.canbus import CanPort
from protocol.od import DataType
from protocol.sdo import SdoClient, SdoServer

from .test_modbus_fixtures import NODE, FakeDrive, drive_like_od, served

STROKE = (0x2E00, 2)       # UNSIGNED32, rw, >= 1
STROKE_ADDRESS = 203       # its holding registers 203 (high word), 204 (low word)
SDO_VALUES = (0x11112222, 0x33334444)
MODBUS_VALUES = (0x5555AAAA, 0x7777CCCC)
ROUNDS = 150


class _SdoDevice:
    """The device side: SDO requests from the bus answered in one thread, under the lock."""

    def __init__(self, od, lock, channel: str) -> None:
        self.server = SdoServer(od, NODE)
        self.lock = lock
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.02)
            if msg is None or msg.arbitration_id != self.server.rx_cobid:
                continue
            with self.lock:
                resp = self.server.handle(bytes(msg.data))
            if resp is not None:
                self.bus.send(can.Message(arbitration_id=self.server.tx_cobid, data=resp,
                                          is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


def test_concurrent_sdo_and_modbus_writes_never_tear_a_32_bit_value():
    od = drive_like_od()
    fake = FakeDrive(od)
    od.set(STROKE, SDO_VALUES[0])
    whole = set(SDO_VALUES) | set(MODBUS_VALUES)
    channel = f"modbus-tear-{uuid.uuid4().hex}"
    device = _SdoDevice(od, fake.lock, channel)
    seen_sdo: list[int] = []
    seen_modbus: list[int] = []
    errors: list[BaseException] = []
    with served(od, lock=fake.lock) as handle:
        def sdo_side() -> None:
            bus = can.Bus(interface="virtual", channel=channel)
            port = CanPort(bus)
            client = SdoClient(port, NODE, timeout=1.0)
            try:
                for i in range(ROUNDS):
                    client.write(*STROKE, SDO_VALUES[i % 2], DataType.UNSIGNED32)
                    seen_sdo.append(client.read(*STROKE, DataType.UNSIGNED32))
            except BaseException as exc:  # reported below
                errors.append(exc)
            finally:
                port.close()
                bus.shutdown()

        def modbus_writer() -> None:
            client = ModbusTcpClient("127.0.0.1", port=handle.port, timeout=2, retries=0)
            client.connect()
            try:
                for i in range(ROUNDS):
                    v = MODBUS_VALUES[i % 2]
                    r = client.write_registers(STROKE_ADDRESS, [v >> 16, v & 0xFFFF],
                                               device_id=NODE)
                    assert not r.isError(), r
            except BaseException as exc:
                errors.append(exc)
            finally:
                client.close()

        def modbus_reader() -> None:
            client = ModbusTcpClient("127.0.0.1", port=handle.port, timeout=2, retries=0)
            client.connect()
            try:
                for _ in range(2 * ROUNDS):
                    r = client.read_holding_registers(STROKE_ADDRESS, count=2, device_id=NODE)
                    assert not r.isError(), r
                    seen_modbus.append((r.registers[0] << 16) | r.registers[1])
            except BaseException as exc:
                errors.append(exc)
            finally:
                client.close()

        threads = [threading.Thread(target=f) for f in (sdo_side, modbus_writer, modbus_reader)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    device.close()
    assert not errors, errors
    assert len(seen_sdo) == ROUNDS and len(seen_modbus) == 2 * ROUNDS
    assert set(seen_sdo) <= whole, {hex(v) for v in set(seen_sdo) - whole}
    assert set(seen_modbus) <= whole, {hex(v) for v in set(seen_modbus) - whole}
    assert od.get(STROKE) in whole
    # both sides' values were seen by both readers at least once: the writes interleaved
    assert set(seen_modbus) & set(SDO_VALUES) or set(seen_sdo) & set(MODBUS_VALUES)
