"""`servotune view SESSION`: the live page replaying a finished session folder."""

from __future__ import annotations

import sys
from pathlib import Path

from tools.errors import UserError
from tools.live.options import DEFAULT_PORT


def register(sub) -> None:
    p = sub.add_parser(
        "view",
        help="replay a finished session folder in the live page (browser)",
        description=(
            "Serve the live page (as `tune --live` shows it) replaying a session folder: its "
            "log as the charts, its decisions as the window table, the start and final sets. "
            "A demo folder replays each scenario in turn. Runs until Ctrl-C."),
    )
    p.add_argument("session", type=Path, metavar="SESSION",
                   help="a session folder (params_before.json, decisions.jsonl, log.csv) or a "
                        "demo folder with one per scenario")
    p.add_argument("--address", default=f"127.0.0.1:{DEFAULT_PORT}", metavar="HOST:PORT",
                   help="where to serve the page (default: %(default)s; port 0: any free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow an --address that is not loopback")
    p.add_argument("--speed", type=float, default=10.0,
                   help="replay speed: drive seconds per wall second (default: %(default)s)")
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    from tools.live.hub import LiveHub
    from tools.live.options import parse_address
    from tools.live.replay import session_folders, start_replay
    from tools.live.server import LiveServer

    if not args.speed > 0:
        raise UserError(f"--speed must be > 0 drive seconds per wall second (got {args.speed})")
    folders = session_folders(args.session)
    host, port = parse_address(args.address, allow_remote=args.allow_remote, option="--address",
                               remote_flag="--allow-remote")
    hub = LiveHub("replay", controls=False)
    server = LiveServer(hub, host, port).start()
    print(f"live view: {server.url} (replaying {len(folders)} session"
          f"{'s' if len(folders) > 1 else ''} of {args.session}; Ctrl-C to end)",
          file=sys.stderr, flush=True)
    thread, stop = start_replay(hub, folders, args.speed)
    try:
        while True:
            time.sleep(0.2)
    except KeyboardInterrupt:
        return 0
    finally:
        stop.set()
        server.stop()
        hub.close()
