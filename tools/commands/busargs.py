"""python-can's usual connection arguments for every command that opens a bus."""

from __future__ import annotations

import argparse
import errno
from typing import TYPE_CHECKING

from tools.errors import UserError

if TYPE_CHECKING:
    import can


def add_bus_arguments(p: argparse.ArgumentParser, *, node_id_default: int | None = 1,
                      node_id_help: str | None = None, required: bool = False,
                      node_id_type=None) -> None:
    """-i/--interface, -c/--channel, -b/--bitrate, -n/--node-id, the same in every command.

    ``required``: interface, channel and node id must be given (a device, which python-can's
    configuration file must not choose for it). ``node_id_type``: the parser's conversion of
    the node id (default ``node_id``, which checks 1..127).
    """
    g = p.add_argument_group(
        "CAN bus (python-can)" if required else
        "CAN bus (python-can; omitted values come from python-can's configuration file and "
        "environment, as can.Bus() does)")
    g.add_argument("--interface", "-i", required=required,
                   help="python-can interface, e.g. socketcan, virtual, pcan")
    g.add_argument("--channel", "-c", required=required,
                   help="channel, e.g. vcan0, can0, PCAN_USBBUS1")
    g.add_argument("--bitrate", "-b", type=int, help="bit rate [bit/s], e.g. 500000")
    if node_id_help is None:
        node_id_help = ("CANopen node id of the drive, 1..127" if required else
                        "CANopen node id of the drive, 1..127 (default: %(default)s)")
    g.add_argument("--node-id", "-n", type=node_id_type or node_id, required=required,
                   default=None if required else node_id_default, help=node_id_help)


def node_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 1 <= value <= 127:
        raise argparse.ArgumentTypeError(f"node id must be 1..127 (got {value})")
    return value


def describe(args: argparse.Namespace) -> str:
    iface = args.interface or "default interface"
    return f"{iface}:{args.channel}" if args.channel else iface


def open_bus(args: argparse.Namespace, **extra) -> "can.BusABC":
    import can

    kwargs = {k: getattr(args, k) for k in ("interface", "channel", "bitrate")
              if getattr(args, k, None) is not None}
    kwargs.update(extra)
    try:
        return can.Bus(**kwargs)
    except (can.CanInterfaceNotImplementedError, can.CanInitializationError, OSError,
            ValueError, ImportError) as exc:
        raise UserError(f"cannot open the CAN bus {describe(args)} ({exc}); {_hint(exc)}") \
            from None


def _hint(exc: Exception) -> str:
    """What to do about a bus that did not open (SocketCAN's errors carry an errno)."""
    code = getattr(exc, "errno", None)
    if code == errno.EAFNOSUPPORT:      # socket(PF_CAN, ...) itself refused
        return ("this kernel has no CAN support (SocketCAN), so no vcan0 or can0 either: "
                "use a Linux kernel with CAN and `servotune vcan-up`, or the VM of "
                "`make test-vcan` (docs/vcan.md); --interface virtual needs none")
    if code == errno.ENODEV:
        return ("no such CAN interface on this machine (`ip link` lists them); for vcan0 run "
                "`sudo servotune vcan-up` first")
    return "check --interface/--channel (for vcan0 run `servotune vcan-up` first)"
