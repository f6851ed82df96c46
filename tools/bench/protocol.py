"""Protocol-layer figures: our SDO server and client side by side with the canopen library's.

Each comparison is a pair that differs in one peer only, every peer on its own python-can bus
(a pair has a virtual channel of its own, so no third bus wakes for its frames):

- server: a canopen ``RemoteNode`` client against our ``SdoServer`` (answering from a
  ``CanPort`` subscription, as the emulated drive does) vs against a canopen ``LocalNode``;
- client: our ``SdoClient`` vs a canopen ``RemoteNode``, both against our server.

The whole part runs on one CPU (the process's threads pinned to the first CPU it may use, the
mask restored afterwards; ``pinned_cpu`` names it, or says why not). Unpinned, a request's
round trip is three thread wake-ups (client -> server reader -> client reader -> client), and
on a VM a wake-up that crosses to an idle vCPU costs 50-100 us (an interrupt to the hypervisor)
against a few us on the same CPU: which of those a request meets depends on where the
scheduler put the threads, so whole rounds of one pair fell into a "slow mode" at a third of
the rate (5,000 instead of 15,000-19,000 requests per second), and the ratios measured the
scheduler. Pinned, every wake-up is a context switch on one CPU and a ratio measures the CPU
each stack spends per request.

The pairs are interleaved in short batches, the order flipping every round, so a load that
comes and goes on the machine hits both sides alike. A ratio is ours / canopen (above 1.0 means
ours is faster), from the summed times of all rounds; ``_min``/``_max`` give the spread of the
per-round ratios. The canopen library is a test dependency: without it only the figures of our
own side are measured and ``canopen`` says why.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
import uuid
from typing import Callable

import can

from protocol.canbus import CanPort
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.sdo import SdoClient, SdoServer, build_initiate_upload_request

NODE = 9
VALUE = 0x12345678
BLOB = bytes(range(256)) * 4   # 1024 bytes: 147 segments, 21 segments of a 127-segment block


def _dictionary() -> ObjectDictionary:
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "value", DataType.UNSIGNED32, Access.RW, VALUE))
    od.add(OdEntry(0x2001, 0, "blob", DataType.DOMAIN, Access.RW, BLOB))
    return od


class _OurServer:
    """Our SdoServer on a bus of its own, answering from the port's reader thread."""

    def __init__(self, channel: str) -> None:
        self.server = SdoServer(_dictionary(), NODE)
        self.port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
        self.port.subscribe(self.server.rx_cobid, self._serve)

    def _serve(self, can_id: int, data: bytes, timestamp: float) -> None:
        for response in self.server.handle_all(data):
            self.port.send(self.server.tx_cobid, response)

    def close(self) -> None:
        self.port.close()


class _OurClient:
    def __init__(self, channel: str) -> None:
        self.port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
        self.client = SdoClient(self.port, NODE, timeout=1.0)

    def close(self) -> None:
        self.client.close()
        self.port.close()


def _canopen_network(canopen, channel: str):
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05   # the CanPort's reader timeout: only shutdown waits on it
    network.connect(interface="virtual", channel=channel)
    return network


def _canopen_client(canopen, channel: str):
    network = _canopen_network(canopen, channel)
    node = canopen.RemoteNode(NODE, canopen.ObjectDictionary())
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 1.0
    return network, node.sdo


def _canopen_server(canopen, channel: str):
    from canopen.objectdictionary import datatypes

    od = canopen.ObjectDictionary()
    for index, data_type, value in ((0x2000, datatypes.UNSIGNED32, VALUE),
                                    (0x2001, datatypes.DOMAIN, BLOB)):
        var = canopen.objectdictionary.ODVariable(f"v{index:04X}", index, 0)
        var.data_type = data_type
        var.access_type = "rw"
        od.add_object(var)
    network = _canopen_network(canopen, channel)
    node = canopen.LocalNode(NODE, od)
    network.add_node(node)
    node.set_data(0x2000, 0, VALUE.to_bytes(4, "little"), check_writable=False)
    node.set_data(0x2001, 0, BLOB, check_writable=False)
    return network


def _server_cost_us(quick: bool) -> float:
    server = SdoServer(_dictionary(), NODE)
    request = build_initiate_upload_request(0x2000, 0)
    n = 2000 if quick else 20000
    t0 = time.perf_counter()
    for _ in range(n):
        server.handle(request)
    return (time.perf_counter() - t0) / n * 1e6


def _interleave(pairs: dict[str, tuple[Callable[[], object], Callable[[], object], int, float]],
                rounds: int) -> dict[str, float]:
    """Time the two sides of each pair operation by operation, alternating (which side goes
    first flips every operation), so that a load that comes and goes hits both alike.

    ``pairs[name] = (ours, canopen, batch, unit)``: one call of a side is one operation, a
    round is ``batch`` operations per side. A rate is ``unit`` (an operation, or kB of a
    transfer) per median operation time: on a shared machine a few operations of either side
    stall for milliseconds while another process runs, and a mean would mostly measure those
    stalls. ``_ratio`` is canopen's median time over ours; ``_ratio_min``/``_max`` are the
    lowest and highest of the per-round ratios. ``_cpu_ratio`` is canopen's CPU time per
    operation over ours (every thread of this process: client, readers, server), which the
    machine's load barely moves."""
    clock, cpu = time.perf_counter, time.process_time
    figures: dict[str, float] = {}
    for name, (ours, theirs, batch, unit) in pairs.items():
        mine_all: list[float] = []
        theirs_all: list[float] = []
        per_round = []
        cpu_s = [0.0, 0.0]
        for r in range(rounds):
            mine: list[float] = []
            other: list[float] = []
            for i in range(batch):
                ours_first = (r + i) % 2 == 0
                c0, t0 = cpu(), clock()
                (ours if ours_first else theirs)()
                c1, t1 = cpu(), clock()
                (theirs if ours_first else ours)()
                c2, t2 = cpu(), clock()
                mine.append(t1 - t0 if ours_first else t2 - t1)
                other.append(t2 - t1 if ours_first else t1 - t0)
                cpu_s[0] += c1 - c0 if ours_first else c2 - c1
                cpu_s[1] += c2 - c1 if ours_first else c1 - c0
            per_round.append(statistics.median(other) / statistics.median(mine))
            mine_all += mine
            theirs_all += other
        mine_s, theirs_s = statistics.median(mine_all), statistics.median(theirs_all)
        figures[f"{name}_ours_per_s"] = unit / mine_s
        figures[f"{name}_canopen_per_s"] = unit / theirs_s
        figures[f"{name}_ratio"] = theirs_s / mine_s
        figures[f"{name}_ratio_min"] = min(per_round)
        figures[f"{name}_ratio_max"] = max(per_round)
        figures[f"{name}_cpu_ratio"] = cpu_s[1] / cpu_s[0]
    return figures


@contextlib.contextmanager
def _one_cpu(figures: dict):
    """Pin the calling thread (and so every thread it starts) to one CPU, restore on exit."""
    try:
        mask = os.sched_getaffinity(0)
    except (AttributeError, OSError) as exc:   # not Linux, or not permitted
        figures["pinned_cpu"] = f"not pinned ({exc.__class__.__name__})"
        yield
        return
    cpu = min(mask)
    os.sched_setaffinity(0, {cpu})
    figures["pinned_cpu"] = f"cpu {cpu} of {len(mask)} allowed"
    try:
        yield
    finally:
        os.sched_setaffinity(0, mask)


def run(quick: bool) -> dict:
    figures: dict[str, float | str] = {}
    with _one_cpu(figures):
        _run(quick, figures)
    return figures


def _run(quick: bool, figures: dict) -> None:
    figures["sdo_server_expedited_upload_us"] = _server_cost_us(quick)
    try:
        import canopen
    except ImportError:
        canopen = None
        figures["canopen"] = "not installed (a test dependency): no side-by-side figures"
    base = f"bench-proto-{uuid.uuid4().hex}"
    closers: list[Callable[[], None]] = []
    try:
        ours_ch = f"{base}-ours"   # our client and our server
        closers.append(_OurServer(ours_ch).close)
        client = _OurClient(ours_ch)
        closers.append(client.close)
        ours = client.client
        if canopen is None:   # our side alone
            n = 300 if quick else 3000
            t0 = time.perf_counter()
            for _ in range(n):
                ours.upload(0x2000, 0)
            figures["sdo_client_expedited_upload_ours_per_s"] = n / (time.perf_counter() - t0)
            return
        vs_ours_ch = f"{base}-canopen-client"   # canopen client, our server
        closers.append(_OurServer(vs_ours_ch).close)
        network, co_ours = _canopen_client(canopen, vs_ours_ch)
        closers.append(network.disconnect)
        theirs_ch = f"{base}-canopen"            # canopen client, canopen server
        closers.append(_canopen_server(canopen, theirs_ch).disconnect)
        network, co_theirs = _canopen_client(canopen, theirs_ch)
        closers.append(network.disconnect)
        word = VALUE.to_bytes(4, "little")
        kb = len(BLOB) / 1000

        def block_upload() -> bytes:
            with co_ours.open(0x2001, 0, "rb", block_transfer=True) as fp:
                return fp.read()

        # (ours, canopen, operations per side and round, unit of one operation)
        n = 50 if quick else 300
        pairs = {
            "sdo_server_expedited_upload": (lambda: co_ours.upload(0x2000, 0),
                                            lambda: co_theirs.upload(0x2000, 0), n, 1.0),
            "sdo_server_expedited_download": (lambda: co_ours.download(0x2000, 0, word),
                                              lambda: co_theirs.download(0x2000, 0, word), n, 1.0),
            "sdo_server_segmented_upload_kB": (lambda: co_ours.upload(0x2001, 0),
                                               lambda: co_theirs.upload(0x2001, 0), 2, kb),
            "sdo_client_expedited_upload": (lambda: ours.upload(0x2000, 0),
                                            lambda: co_ours.upload(0x2000, 0), n, 1.0),
            "sdo_client_expedited_download": (lambda: ours.download(0x2000, 0, word),
                                              lambda: co_ours.download(0x2000, 0, word), n, 1.0),
            "sdo_client_segmented_upload_kB": (lambda: ours.upload(0x2001, 0),
                                               lambda: co_ours.upload(0x2001, 0), 2, kb),
            "sdo_client_block_upload_kB": (lambda: ours.upload_block(0x2001, 0), block_upload,
                                           10, kb),
        }
        for ours_op, theirs_op, _batch, _unit in pairs.values():   # both sides read the same
            if ours_op() != theirs_op():
                raise RuntimeError("the two sides of a pair read different values")
        figures.update(_interleave(pairs, 2 if quick else 10))
    finally:
        for close in reversed(closers):
            close()
