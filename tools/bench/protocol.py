"""Protocol-layer figures: SDO server cost per request, SDO throughput against a bare server."""

from __future__ import annotations

import threading
import time
import uuid

import can

from protocol.canbus import CanPort
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.sdo import SdoClient, SdoServer, build_initiate_upload_request

NODE = 9


def _dictionary() -> ObjectDictionary:
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "value", DataType.UNSIGNED32, Access.RW, 0x12345678))
    od.add(OdEntry(0x2001, 0, "blob", DataType.DOMAIN, Access.RW, bytes(range(256)) * 16))
    return od


def run(quick: bool) -> dict:
    od = _dictionary()
    server = SdoServer(od, NODE)
    request = build_initiate_upload_request(0x2000, 0)
    n = 2000 if quick else 20000
    t0 = time.perf_counter()
    for _ in range(n):
        server.handle(request)
    figures: dict[str, float] = {"sdo_server_expedited_upload_us": (time.perf_counter() - t0) / n * 1e6}
    channel = f"bench-proto-{uuid.uuid4().hex}"
    sbus = can.Bus(interface="virtual", channel=channel)
    cbus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            msg = sbus.recv(0.02)
            if msg is None or msg.arbitration_id != 0x600 + NODE:
                continue
            for resp in server.handle_all(bytes(msg.data)):
                sbus.send(can.Message(arbitration_id=0x580 + NODE, data=resp,
                                      is_extended_id=False))

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    port = CanPort(cbus)
    client = SdoClient(port, NODE, timeout=1.0)
    try:
        m = 300 if quick else 3000
        t0 = time.perf_counter()
        for _ in range(m):
            client.read(0x2000, 0, DataType.UNSIGNED32)
        figures["sdo_expedited_round_trips_per_s"] = m / (time.perf_counter() - t0)
        k = 5 if quick else 30
        t0 = time.perf_counter()
        for _ in range(k):
            client.upload(0x2001, 0)
        figures["sdo_segmented_upload_kB_per_s"] = k * 4096 / 1000 / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(k):
            client.upload_block(0x2001, 0)
        figures["sdo_block_upload_kB_per_s"] = k * 4096 / 1000 / (time.perf_counter() - t0)
    finally:
        stop.set()
        thread.join()
        port.close()
        cbus.shutdown()
        sbus.shutdown()
    return figures
