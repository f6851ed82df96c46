"""`servotune eds -o FILE`: write the EDS (CiA 306) of the emulated drive's object dictionary.

Uses ``drive_emulator.build_dictionary(node_id)``; when the emulator is not installed it
exports the protocol layer's sample CiA 402 dictionary and says so.
"""

from __future__ import annotations

import sys
from pathlib import Path

from protocol.cobid import check_node_id
from protocol.errors import NodeIdError
from tools.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "eds",
        help="write the EDS (CiA 306) file of the emulated drive",
        description=("Write the electronic data sheet (CiA 306 text) of the emulated drive's "
                     "object dictionary, for CANopen masters and configuration tools."),
    )
    p.add_argument("-o", "--output", type=Path, required=True, metavar="FILE",
                   help="EDS file to write (replaced atomically)")
    p.add_argument("--node-id", "-n", type=int, default=1,
                   help="node id the dictionary is built for (1..127, default 1)")
    p.set_defaults(func=run)


def dictionary(node_id: int):
    """(object dictionary, where it came from)."""
    try:
        from drive_emulator import build_dictionary
    except ImportError as exc:
        if exc.name != "drive_emulator":   # a broken emulator must not be hidden
            raise
        from protocol.sample import sample_dictionary
        return sample_dictionary(node_id), "sample dictionary (drive_emulator not available)"
    return build_dictionary(node_id), "emulated drive"


def run(args) -> int:
    from protocol.eds import write_eds

    try:
        node_id = check_node_id(args.node_id)
    except NodeIdError as exc:
        raise UserError(str(exc)) from None
    out: Path = args.output
    if out.is_dir():
        raise UserError(f"{out}: is a folder, give a file name")
    if not out.parent.exists():
        raise UserError(f"{out.parent}: no such folder")
    od, source = dictionary(node_id)
    product = "servotune emulated drive" if source == "emulated drive" else "servotune sample drive"
    try:
        write_eds(out, od, node_id=node_id, product_name=product, file_name=out.name,
                  description=f"servotune {source}, node {node_id}")
    except OSError as exc:
        raise UserError(f"{out}: cannot write ({exc.strerror or exc})") from None
    print(f"wrote {out}: {len(od.objects())} objects from the {source}", file=sys.stderr)
    return 0
