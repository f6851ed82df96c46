"""The live view's command-line options (light: every servotune start registers them) and the
view a command starts from them (``start_live``)."""

from __future__ import annotations

import argparse
import ipaddress
import signal
import socket
import sys

from tools.errors import UserError

DEFAULT_PORT = 8402


def add_live_arguments(p: argparse.ArgumentParser, *, what: str = "the session") -> None:
    g = p.add_argument_group("live view (a page in the browser)")
    g.add_argument("--live", nargs="?", const=f"127.0.0.1:{DEFAULT_PORT}", default=None,
                   metavar="HOST:PORT",
                   help=f"serve a live page of {what} at http://HOST:PORT/ (charts of the last "
                        "30 s, the parameter sets, the windows, Stop and Keep-best buttons); "
                        f"without a value 127.0.0.1:{DEFAULT_PORT}; port 0: any free port (the "
                        "URL is printed on stderr)")
    g.add_argument("--live-allow-remote", action="store_true",
                   help="allow --live on an address that is not loopback (anyone who reaches "
                        "it can stop the session)")


def parse_address(text: str, *, allow_remote: bool = False,
                  option: str = "--live",
                  remote_flag: str = "--live-allow-remote") -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` (127.0.0.1) or ``[v6]:PORT`` -> (host, port); port 0 = any free
    one. A host that is not loopback is refused unless ``allow_remote`` (--live-allow-remote):
    the page can stop the axis, so it is not offered to the network by accident."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        raise UserError(f"{option} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:{DEFAULT_PORT}")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text, 10)
    except ValueError:
        raise UserError(f"{option} {text!r}: {port_text!r} is not a port number (0..65535)") \
            from None
    if not 0 <= port <= 65535:
        raise UserError(f"{option} {text!r}: a TCP port is 0..65535 (0: any free port)")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UserError(f"{option} {text!r}: cannot resolve {host!r} ({exc.strerror})") from None
    loopback = all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)
    if not loopback and not allow_remote:
        raise UserError(f"{option} {text!r}: {host} is not a loopback address; the page can stop "
                        f"the drive, so serving it to the network needs {remote_flag}")
    return host, port


class LiveView:
    """A hub and its server for one command; ``observer`` goes to TuningSession."""

    def __init__(self, hub, server) -> None:
        self.hub = hub
        self.server = server
        self.options = None         # the SessionOptions the Keep-best button changes

    @property
    def observer(self):
        return self.hub

    def attach(self, options) -> None:
        self.options = options

    def stop_session(self) -> str:
        """The Stop button: a Ctrl-C (tools.interrupt), taken at the session's next safe point."""
        from tools import interrupt

        if not interrupt.request(signal.SIGINT):
            return "nothing to stop (no session is running)"
        return "stopping as on Ctrl-C: the session rolls back (see the terminal)"

    def keep_best(self) -> str:
        """The Keep-best button: Ctrl-C with keep_best (the best set measured stays)."""
        if self.options is not None:
            self.options.keep_best = True
        return self.stop_session().replace("rolls back", "keeps the best set measured")

    def close(self) -> None:
        """Let the open pages get the last state (how the session ended; bounded: 2.5 s at
        most), then stop serving."""
        import time

        from tools.live.hub import IDLE_PERIOD_S

        if self.server.clients > 0 and self.hub.drain(2.0):
            time.sleep(2 * IDLE_PERIOD_S)
        self.server.stop()
        self.hub.close()


def start_live(args, *, stream=None) -> LiveView | None:
    """The live view the command's --live asks for (None without --live); prints its URL."""
    if getattr(args, "live", None) is None:
        return None
    from tools.live.hub import LiveHub
    from tools.live.server import LiveServer

    host, port = parse_address(args.live, allow_remote=args.live_allow_remote)
    hub = LiveHub("live", controls=True)
    view = LiveView(hub, None)
    view.server = LiveServer(hub, host, port, on_stop=view.stop_session,
                             on_keep_best=view.keep_best).start()
    print(f"live view: {view.server.url}", file=stream or sys.stderr, flush=True)
    return view
