"""`servotune profile check`: read every object a drive profile names through the bus."""

from __future__ import annotations

import sys
from pathlib import Path

from tools.commands.busargs import add_bus_arguments, describe, open_bus
from tools.errors import JobError, UserError


def register(sub) -> None:
    p = sub.add_parser(
        "profile",
        help="check a drive profile against a drive",
        description="Drive profiles (tools/profiles/*.toml): `profile check` reads every object "
                    "the profile names (gains, staging, log, test run; or for a profile with "
                    "[motion] the CiA 402 objects it moves, samples and limits the axis with) "
                    "through SDO and reports each; nothing is written.")
    actions = p.add_subparsers(dest="profile_action", metavar="ACTION", required=True)
    c = actions.add_parser("check", help="read every object the profile names from the drive",
                           description="Read every object of --profile from the drive (SDO "
                                       "uploads only) and print one line per object; exit 1 "
                                       "naming the first object the drive lacks.")
    add_bus_arguments(c)
    c.add_argument("--profile", type=Path, required=True, help="drive profile TOML file")
    c.set_defaults(func=run_check)


def drive_log_objects(profile) -> list[tuple[int, int, str, str]]:
    """(index, sub, type, what) of a drive-log profile: its parameters and vendor objects."""
    out = [(pm.index, pm.subindex, pm.type, f"parameter {name}")
           for name, pm in profile.params.items()]
    st, lg, tr = profile.staging, profile.log, profile.test_run
    out.append((st["index"], st["counter_subindex"], "UNSIGNED16", "parameter staging counter"))
    out.append((lg["index"], lg["newest_subindex"], "UNSIGNED32", "log: newest record"))
    out.append((lg["index"], lg["oldest_subindex"], "UNSIGNED32", "log: oldest record"))
    out.append((lg["index"], lg["read_seq_subindex"], "UNSIGNED32", "log: read position"))
    out.append((tr["index"], tr["program_subindex"], "UNSIGNED8", "test-run program"))
    return out


def run_check(args) -> int:
    from protocol.errors import SdoAbortError
    from tools.links.base import LinkError
    from tools.links.canopen import _DT, CanopenLink
    from tools.links.cia402 import Cia402Link
    from tools.commands.tune import load_profile

    profile = load_profile(args.profile)
    bus = open_bus(args)
    try:
        master = profile.data_path == "master"
        link = (Cia402Link if master else CanopenLink)(bus, args.node_id, profile,
                                                        interface_desc=describe(args))
        try:
            try:
                ident = link.identify()
            except LinkError:
                raise JobError(f"no answer from node {args.node_id} on {describe(args)}: check "
                               "the node id, the interface and the bitrate") from None
            print(f"profile {profile.path} ({profile.name}) against node {args.node_id}: vendor "
                  f"0x{ident.vendor_id:08X} product 0x{ident.product_code:08X}")
            objects = link.required_objects() if master else drive_log_objects(profile)
            missing = []
            for index, sub, t, what in objects:
                try:
                    value = link.read_object(index, sub, _DT[t])
                    line = f"ok       {value}"
                except SdoAbortError as exc:
                    line = f"MISSING  abort 0x{exc.code:08X} ({exc.meaning})"
                    missing.append((index, sub, what))
                print(f"  0x{index:04X}:{sub:02X}  {what:<40} {line}")
        except LinkError as exc:
            raise JobError(str(exc)) from None
        finally:
            link.close()
    finally:
        bus.shutdown()
    if missing:
        index, sub, what = missing[0]
        raise JobError(f"the drive lacks object 0x{index:04X}:{sub:02X} ({what}) that profile "
                       f"{profile.path} names ({len(missing)} of {len(objects)} missing)")
    print(f"all {len(objects)} objects match", file=sys.stdout)
    return 0
