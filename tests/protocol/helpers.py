"""Shared test helpers: a sample dictionary and an in-memory port wired to an SDO server."""

from __future__ import annotations

from protocol.od import Access, DataType, ObjectDictionary, OdEntry


def h(text: str) -> bytes:
    """Bytes from a hex trace written with spaces: h("40 17 10 00 00 00 00 00")."""
    return bytes.fromhex(text)


def sample_od() -> ObjectDictionary:
    od = ObjectDictionary()
    od.add(OdEntry(0x1000, 0, "Device type", DataType.UNSIGNED32, Access.RO, 0x00020192))
    od.add(OdEntry(0x1001, 0, "Error register", DataType.UNSIGNED8, Access.RO, 0, pdo_mappable=True))
    od.add(OdEntry(0x1008, 0, "Manufacturer device name", DataType.VISIBLE_STRING, Access.CONST,
                   "servotune emu"))
    od.add(OdEntry(0x1017, 0, "Producer heartbeat time", DataType.UNSIGNED16, Access.RW, 0, unit="ms"))
    od.add(OdEntry(0x2000, 0, "Trace buffer", DataType.DOMAIN, Access.RW, b""))
    od.add(OdEntry(0x2001, 0, "Password", DataType.UNSIGNED32, Access.WO, 0))
    od.add(OdEntry(0x2002, 0, "Gain", DataType.REAL32, Access.RW, 1.5, min=0.0, max=100.0))
    od.add(OdEntry(0x2003, 0, "Enable", DataType.BOOLEAN, Access.RW, False))
    od.add(OdEntry(0x2004, 0, "Offset", DataType.INTEGER16, Access.RW, 0, min=-1000, max=1000))
    od.add(OdEntry(0x2005, 0, "Label", DataType.VISIBLE_STRING, Access.RW, ""))
    od.add(OdEntry(0x2006, 0, "Mode", DataType.INTEGER8, Access.RW, 1, allowed=(1, 3, 8)))
    od.add_record(0x2010, "Limits", [
        OdEntry(0x2010, 1, "Max current", DataType.UNSIGNED16, Access.RW, 100, max=500, unit="mA",
                scale=10.0),
        OdEntry(0x2010, 2, "Max speed", DataType.INTEGER32, Access.RW, 3000, pdo_mappable=True),
    ])
    return od


class LoopPort:
    """A CanPort stand-in: frames sent to ``server.rx_cobid`` are answered synchronously.

    ``sent`` and ``received`` record the trace; ``drop`` (a set of request numbers, counted
    from 0) silences the server for those requests to exercise timeouts and retries.
    """

    def __init__(self, server=None, *, multi: bool = False, tamper=None) -> None:
        self.server = server
        self.multi = multi          # serve with handle_all (block upload)
        self.tamper = tamper        # tamper(request_number, frames) -> frames
        self.lose: set[int] = set()  # request numbers that never reach the server
        self.sent: list[tuple[int, bytes]] = []
        self.received: list[tuple[int, bytes]] = []
        self.subs: dict = {}
        self.drop: set[int] = set()
        self.replace: dict[int, bytes] = {}
        self._n = 0

    def subscribe(self, can_id, fn):
        self.subs.setdefault(can_id, []).append(fn)
        return lambda: self.subs[can_id].remove(fn)

    def send(self, can_id: int, data: bytes) -> None:
        self.sent.append((can_id, bytes(data)))
        if self.server is None or can_id != self.server.rx_cobid:
            return
        n = self._n
        self._n += 1
        if n in self.lose:
            return
        if self.multi:
            frames = self.server.handle_all(data)
        else:
            response = self.server.handle(data)
            frames = [] if response is None else [response]
        if n in self.replace:
            frames = [self.replace[n]]
        if self.tamper is not None:
            frames = self.tamper(n, frames)
        if n in self.drop:
            return
        for response in frames:
            self.received.append((self.server.tx_cobid, response))
            for fn in self.subs.get(self.server.tx_cobid, []):
                fn(self.server.tx_cobid, response, 0.0)
