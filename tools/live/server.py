"""The live view's web server: one page, its script, the state as JSON and server-sent events.

Standard library only (http.server in a daemon thread, ThreadingHTTPServer: one thread per
browser). Server-sent events need no dependency and suit a one-way stream of updates; the two
buttons are plain POSTs. Nothing is fetched from outside: the page and its canvas charts are
package data (tools/live/static).

Routes: ``GET /`` the page, ``GET /live.js``, ``GET /state`` (a snapshot, JSON), ``GET /events``
(text/event-stream, one JSON message per event), ``POST /stop`` and ``POST /keep-best``.
"""

from __future__ import annotations

import json
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Callable

from tools.errors import UserError
from tools.live.hub import LiveHub
from tools.live.options import DEFAULT_PORT
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/live.js": ("live.js", "text/javascript; charset=utf-8")}


def _static(name: str) -> bytes:
    return resources.files("tools.live.static").joinpath(name).read_bytes()


class LiveServer:
    """The page and its event stream for one hub, in a daemon thread.

    ``on_stop`` / ``on_keep_best``: what the buttons do (None: the button answers 409, as in a
    replay); each returns a sentence for the page.
    """

    def __init__(self, hub: LiveHub, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 on_stop: Callable[[], str] | None = None,
                 on_keep_best: Callable[[], str] | None = None) -> None:
        self.hub = hub
        self.on_stop = on_stop
        self.on_keep_best = on_keep_best
        self.stopping = threading.Event()
        self.clients = 0            # event streams open now
        self.clients_total = 0
        handler = type("Handler", (_Handler,), {"live": self})
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        server_cls = type("Server", (ThreadingHTTPServer,),
                          {"address_family": family, "daemon_threads": True,
                           "allow_reuse_address": True})
        try:
            self.httpd = server_cls((host, port), handler)
        except OSError as exc:
            raise UserError(f"--live {host}:{port}: cannot serve there ({exc.strerror or exc})") \
                from None
        self.host, self.port = self.httpd.server_address[:2]
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={
            "poll_interval": 0.2}, name="servotune-live-http", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> "LiveServer":
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        self.httpd.shutdown()
        self.httpd.server_close()


class _Handler(BaseHTTPRequestHandler):
    live: LiveServer
    protocol_version = "HTTP/1.1"
    server_version = "servotune-live"

    def log_message(self, format, *args) -> None:     # noqa: A002 - no access log on stderr
        pass

    def _send(self, status: int, body: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, doc) -> None:
        self._send(status, json.dumps(doc).encode(), "application/json")

    def do_GET(self) -> None:       # noqa: N802 - http.server's name
        path = self.path.split("?", 1)[0]
        if path in STATIC:
            name, ctype = STATIC[path]
            self._send(HTTPStatus.OK, _static(name), ctype)
        elif path == "/state":
            self._json(HTTPStatus.OK, self.live.hub.snapshot())
        elif path == "/events":
            self._events()
        else:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such page: {path}"})

    def do_POST(self) -> None:      # noqa: N802
        path = self.path.split("?", 1)[0]
        length = int(self.headers.get("Content-Length") or 0)
        if length:
            self.rfile.read(min(length, 65536))
        action = {"/stop": self.live.on_stop, "/keep-best": self.live.on_keep_best}
        if path not in action:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such action: {path}"})
        elif action[path] is None:
            self._json(HTTPStatus.CONFLICT, {"error": f"{path[1:]}: not available in this "
                                                      f"view ({self.live.hub.mode})"})
        else:
            self._json(HTTPStatus.OK, {"done": action[path]()})

    def _events(self) -> None:
        live = self.live
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        cursor = live.hub.client()
        live.clients += 1
        live.clients_total += 1
        try:
            while True:
                msg = cursor.next_message(live.stopping)
                if msg is None:
                    return
                self.wfile.write(b"data: " + json.dumps(msg).encode() + b"\n\n")
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, OSError):
            return          # the browser went away: its cursor goes with it
        finally:
            live.clients -= 1
