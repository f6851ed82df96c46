"""The live view's cost: the same lockstep session over the virtual bus with and without the
live view (hub, server, two browsers' event streams read in threads and one that reads
nothing), the updates per second a reading browser got, and whether the results were equal."""

from __future__ import annotations

import json
import socket
import tempfile
import threading
import time
from pathlib import Path

from tools.bench.session import _close, _rig
from tools.live.hub import LiveHub
from tools.live.server import LiveServer
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions
from tools.session.runner import run_canopen_session


class _Reader(threading.Thread):
    """An event-stream client that reads (counts messages carrying rows), or reads nothing."""

    def __init__(self, port: int, read: bool) -> None:
        super().__init__(daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.sock.sendall(b"GET /events HTTP/1.1\r\nHost: bench\r\n\r\n")
        self.read = read
        self.row_updates = 0
        self.first = self.last = None

    def run(self) -> None:
        if not self.read:
            return
        buf = b""
        try:
            while True:
                chunk = self.sock.recv(65536)
                if not chunk:
                    return
                buf += chunk
                while b"\n\n" in buf:
                    block, buf = buf.split(b"\n\n", 1)
                    if block.startswith(b"data: ") and json.loads(block[6:]).get("rows"):
                        now = time.perf_counter()
                        self.first = self.first or now
                        self.last = now
                        self.row_updates += 1
        except OSError:
            return


def _session(out: Path, window: int, live: bool) -> tuple[float, dict, list]:
    channel, drive_bus, master_bus, emu = _rig()
    hub = server = None
    readers: list[_Reader] = []
    try:
        observer = None
        if live:
            hub = LiveHub(controls=False)
            server = LiveServer(hub, "127.0.0.1", 0).start()
            readers = [_Reader(server.port, True), _Reader(server.port, True),
                       _Reader(server.port, False)]
            for r in readers:
                r.start()
            observer = hub
        options = SessionOptions(name="bench", window=window, max_windows=3)
        t0 = time.perf_counter()
        run_canopen_session(master_bus, 1, DriveProfile.default(), options, out,
                            interface_desc=f"virtual:{channel}", lockstep=True, quiet=True,
                            observer=observer)
        wall = time.perf_counter() - t0
    finally:
        _close(drive_bus, master_bus, emu)
        for r in readers:
            r.sock.close()
        if server is not None:
            server.stop()
            hub.close()
    rates = [r.row_updates / (r.last - r.first) for r in readers
             if r.read and r.first is not None and r.last > r.first]
    entries = (out / "decisions.jsonl").read_text().splitlines()
    return wall, {"dropped": 0 if hub is None else hub.dropped, "rates": rates}, entries


def run(quick: bool) -> dict:
    window = 300 if quick else 1000
    walls = {False: [], True: []}
    rates, dropped, equal = [], 0, True
    with tempfile.TemporaryDirectory() as tmp:
        reference = None
        for i in range(1 if quick else 2):
            for live in (False, True):          # interleaved: the machine's load hits both
                wall, info, entries = _session(Path(tmp) / f"{i}-{live}", window, live)
                walls[live].append(wall)
                rates += info["rates"]
                dropped += info["dropped"]
                reference = entries if reference is None else reference
                equal = equal and entries == reference
    return {
        "session_wall_s_without_live": round(min(walls[False]), 2),
        "session_wall_s_with_live": round(min(walls[True]), 2),
        "live_row_updates_per_s_per_browser": min(rates) if rates else 0.0,
        "live_events_dropped": dropped,
        "live_same_decisions": "yes" if equal else "NO",
    }
