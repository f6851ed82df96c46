"""`servotune demo`: the main job on the embedded default.

An emulated drive (sync timing) on a python-can virtual bus in this process, starting from the
paper's factory defaults (its Table 2), and a full tuning session for each scenario. Prints a
before/after table per scenario in the shape of the paper's Tables 2/3/5 and writes the plots.
"""

from __future__ import annotations

import json
import sys
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from tools.cli import JobError, UserError
from tools.cmd_tune import add_session_arguments, load_profile, options_from_args

if TYPE_CHECKING:          # annotations only; imported where used
    from drive_emulator.plant import Plant

SCENARIOS = {"constant": "constant", "variable": "variable"}


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="tune the embedded emulated drive from factory defaults (the main job)",
        description=(
            "Run the whole product on the embedded default: an emulated 400 W drive on a "
            "python-can virtual bus in this process, starting from the paper's factory defaults, "
            "tuned by a full session per scenario. Prints before/after tables and writes each "
            "session folder with its plots."),
    )
    p.add_argument("--scenario", choices=("constant", "variable", "all"), default="all",
                   help="which test-run scenario to tune (default: %(default)s)")
    p.add_argument("--plant", type=Path, help="plant TOML file (default: the built-in plant)")
    p.add_argument("--seed", type=int, default=1, help="emulator noise seed (default: 1)")
    add_session_arguments(p)
    p.set_defaults(func=run, max_windows=10)


def run_scenario(name: str, plant: Plant, args, out: Path, profile) -> dict:
    import can

    from drive_emulator import DriveEmulator
    from tools.runner import run_canopen_session

    channel = f"servotune-demo-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    emulator = DriveEmulator(drive_bus, node_id=1, plant=plant, timing="sync", seed=args.seed)
    emulator.start()
    try:
        options = options_from_args(args, name, SCENARIOS[name])
        return run_canopen_session(
            master_bus, 1, profile, options, out / name, interface_desc=f"virtual:{channel}",
            lockstep=True, trace_format=args.trace_format, quiet=args.quiet or args.json,
            true_inertia_ratio_pct=plant.load.inertia_ratio_pct)
    finally:
        emulator.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


def run(args) -> int:
    from drive_emulator.plant import Plant, PlantError
    from tools.link import LinkError
    from tools.report import summary_lines
    from tools.runner import default_out_dir
    from tools.session import SessionError

    try:
        plant = Plant.from_toml(args.plant) if args.plant else Plant.default()
    except PlantError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{args.plant}: {exc.strerror}") from None
    profile = load_profile(args.profile)
    out = args.out or default_out_dir("demo")
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    results = []
    for name in names:
        if not (args.quiet or args.json):
            print(f"\n=== scenario {name}: tuning from the factory defaults ===", file=sys.stderr)
        try:
            results.append(run_scenario(name, plant, args, out, profile))
        except (LinkError, SessionError) as exc:
            raise JobError(f"scenario {name}: {exc}") from None
    if args.json:
        print(json.dumps({"scenarios": results}, indent=2))
    else:
        for r in results:
            print()
            print("\n".join(summary_lines(r)))
        print(f"\nsession folders and plots: {out}")
    return 0
