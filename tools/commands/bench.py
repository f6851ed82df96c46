"""`servotune bench`: performance figures of every part, measured, never asserted in tests.

Each part contributes a module ``tools/bench/<part>.py`` listed in PARTS with

    def run(quick: bool) -> dict[str, float | int | str]

returning figures whose keys carry their units (``sim_s_per_wall_s``,
``cycle_us``, ``sdo_round_trips_per_s``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

PARTS = ("protocol", "emulator", "tuner", "session", "cyclic", "ident", "live", "delta")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure performance (emulator speed, tuner cycle cost, bus throughput)",
        description=(
            "Measure the performance of each part on this machine and print a table "
            "(or one JSON object with --json). Figures carry their units in their names."
        ),
    )
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    p.add_argument("--quick", action="store_true", help="shorter runs (less precise figures)")
    p.add_argument(
        "--part", action="append", choices=PARTS,
        help="measure only this part (repeatable); default: all parts",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    parts = args.part or list(PARTS)
    results: dict[str, dict] = {}
    for part in parts:
        module = importlib.import_module(f"tools.bench.{part}")
        if not args.json:
            print(f"measuring {part} ...", file=sys.stderr, flush=True)
        results[part] = module.run(quick=args.quick)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for part, figures in results.items():
        print(f"\n[{part}]")
        width = max((len(k) for k in figures), default=0)
        for key, value in figures.items():
            shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
            print(f"  {key:<{width}}  {shown}")
    return 0
