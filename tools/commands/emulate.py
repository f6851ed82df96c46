"""`servotune emulate`: run the emulated CiA 402 servo drive on a CAN bus until SIGINT/SIGTERM.

    servotune emulate --interface virtual --channel demo --node-id 1 --timing sync
    servotune emulate -i socketcan -c vcan0 -n 1                  # the same short options as tune

Prints one start-up line, runs until interrupted and exits 0 after a clean stop. A bad
argument (interface, channel, plant or params file, node id) is one line and exit 2.
"""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

from protocol.cobid import check_node_id
from protocol.errors import NodeIdError
from tools.commands.busargs import add_bus_arguments, open_bus
from tools.errors import JobError, UserError
from tools.live.options import add_live_arguments, start_live

# drive_emulator.device.TIMING_MODES, written out so that `servotune --help` does not import
# the emulator (numpy, python-can): every servotune start registers this parser.
# tests/vcan/test_cli_start.py checks that the two agree.
TIMING_MODES = ("sync", "realtime", "free")
# drive_emulator.variants.OBJECT_SETS, written out for the same reason (checked by a test).
OBJECT_SETS = ("native", "generic", "vendor-b")
OBJECTS_HELP = ("the objects the drive shows: native (its log 0x2F10, test-run programs "
                "0x2E00, staging 0x3FFF, trace 0x2F30), generic (a plain CiA 402 drive: those "
                "hidden), vendor-b (generic with the gains at 0x2100.. in a second maker's "
                "units); tune generic with tools/profiles/generic.toml, vendor-b with "
                "vendor_b.toml (default: %(default)s)")


# The plant file tools load the emulator: imported when used, so that registering the parser
# stays light (tests/vcan/test_cli_start.py).
def load_plant(path):
    from tools.emulated.plantfile import load_plant as load
    return load(path)


def plant_seed(plant, option):
    from tools.emulated.plantfile import plant_seed as seed
    return seed(plant, option)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate",
        help="run the emulated CiA 402 servo drive on a CAN bus",
        description=(
            "Run the emulated 400 W servo drive as a CANopen CiA 402 device on a python-can "
            "bus until SIGINT or SIGTERM. Timing: sync = each SYNC advances simulated time by "
            "0x1006 (deterministic lock-step), realtime = paced to the wall clock, free = as "
            "fast as possible."
        ),
    )
    # run() checks the node id's range, so that 0 or 128 is one line as every other bad value
    add_bus_arguments(p, required=True, node_id_type=int)
    p.add_argument("--plant", type=Path, default=None, metavar="FILE",
                   help="plant TOML file (default: the built-in default plant); a file with "
                        "[model] kind = \"scara\" serves the multi-axis SCARA machine, one "
                        "node per joint with ids --node-id, --node-id + 1 "
                        "(drive_emulator/scara_plant.toml; sync timing: one period per SYNC)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="drive parameter JSON file: read at start-up, written by 0x1010 save")
    p.add_argument("--timing", choices=TIMING_MODES, default="realtime",
                   help="simulation timing (default realtime)")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed of the disturbances (default: the plant file's "
                        "[disturbance] seed; the built-in plant's is 1)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="realtime timing: simulated seconds per wall-clock second "
                        "(default 1 = real time; e.g. 20 for a faster test bench)")
    p.add_argument("--objects", choices=OBJECT_SETS, default="native", help=OBJECTS_HELP)
    p.add_argument("--modbus", metavar="HOST:PORT", default=None,
                   help="also serve the drive over Modbus TCP at HOST:PORT (e.g. "
                        "127.0.0.1:5020; ':5020' binds 127.0.0.1); unit id = node id")
    add_live_arguments(p, what="the drive (its 100 ms log, state and parameters; Stop = "
                               "Ctrl-C)")
    p.set_defaults(func=run)


LIVE_PERIOD_S = 0.1     # the live view reads the drive's log this often [s]


def _feed_live(emulator, view, node_id: int, where: str, stop: threading.Event) -> None:
    """The live view of the drive itself: its log, CiA 402 state and tuning parameters (read
    from its object dictionary through the default profile's map), until ``stop``."""
    from tools.logs.table import records_to_columns
    from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile

    profile = DriveProfile.default()
    od = emulator.dictionary
    log = emulator.axis.log

    def params() -> dict:
        out = {}
        for name in LOGICAL_PARAMS:
            pm = profile.params[name]
            v = pm.to_eng(int(od.get((pm.index, pm.subindex))))
            out[name] = int(v) if name == "stiffness" else round(v, 6)
        return out

    hub = view.hub
    hub("started", {"name": "emulate", "program": None, "drive": f"node {node_id} on {where}",
                    "params": params(), "max_windows": None, "window_n": None,
                    "validate": False})
    next_seq = max(0, log.newest_seq + 1)
    tick = 0
    while not stop.wait(LIVE_PERIOD_S):
        newest = log.newest_seq
        if newest + 1 < next_seq:            # the log was cleared (a reset)
            next_seq = max(0, log.oldest_seq)
        if newest >= next_seq:
            recs = log.records(max(next_seq, log.oldest_seq), newest - next_seq + 1)
            if len(recs):
                hub("samples", {"cols": records_to_columns(recs)})
                next_seq = int(recs["seq"][-1]) + 1
        tick += 1
        if tick % 5 == 0:
            hub("applied", {"params": params()})
            hub("state", {"state": f"drive {emulator.state.name}, simulated "
                                   f"{emulator.sim_time_s:.1f} s"})


def run_machine(args: argparse.Namespace, text: str) -> int:
    """A ``[model] kind = "scara"`` plant: the multi-axis machine, one node per joint: node ids
    --node-id, --node-id + 1, ... (--params and --modbus do not apply); sync timing."""
    import dataclasses

    from drive_emulator.machine import MachineEmulator
    from drive_emulator.scara import ScaraPlantError, scara_plant_from_text

    try:
        try:
            plant = scara_plant_from_text(text, str(args.plant))
        except ScaraPlantError as exc:
            raise UserError(f"{args.plant}: {exc}") from None
        base = check_node_id(args.node_id)
        if base + len(plant.joints) - 1 > 127:
            raise UserError(f"--node-id {base}: the {len(plant.joints)} nodes need ids up to "
                            f"{base + len(plant.joints) - 1} > 127")
        plant = dataclasses.replace(plant, joints=tuple(
            dataclasses.replace(j, node_id=base + k) for k, j in enumerate(plant.joints)))
    except (ScaraPlantError, NodeIdError) as exc:
        raise UserError(str(exc)) from None
    if args.modbus is not None or args.params is not None:
        raise UserError("--modbus and --params are for a single drive, not a SCARA machine")
    bus = open_bus(args)
    try:
        emulator = MachineEmulator(bus, plant)
        stop = threading.Event()
        previous = {sig: signal.signal(sig, lambda *_: stop.set())
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            emulator.start()
            ids = ", ".join(str(n) for n in plant.node_ids)
            print(f"servotune emulate: SCARA machine, nodes {ids} on {args.interface}:"
                  f"{args.channel}, one mechanism stepped per SYNC (Ctrl-C to stop)", flush=True)
            while not stop.wait(0.2):
                if not emulator.running:
                    break
            emulator.stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    finally:
        bus.shutdown()
    if not stop.is_set():
        raise JobError("the machine loop ended unexpectedly")
    return 0


def run(args: argparse.Namespace) -> int:
    from drive_emulator.device import DeviceConfigError, DriveEmulator
    from drive_emulator.plant import Plant
    from drive_emulator.scara import is_scara_plant_text

    if args.plant is not None:
        try:
            text = args.plant.read_text(encoding="utf-8")
        except OSError as exc:
            raise UserError(f"{args.plant}: cannot read: {exc.strerror}") from None
        if is_scara_plant_text(text):
            return run_machine(args, text)

    try:
        node_id = check_node_id(args.node_id)
    except NodeIdError as exc:
        raise UserError(str(exc)) from None
    if args.bitrate is not None and args.bitrate <= 0:
        raise UserError(f"--bitrate must be > 0 (got {args.bitrate})")
    plant = load_plant(args.plant) if args.plant is not None else Plant.default()
    seed, seed_source = plant_seed(plant, args.seed)
    if args.params is not None and not args.params.parent.is_dir():
        raise UserError(f"{args.params.parent}: no such folder for the params file")
    modbus_addr = None
    if args.modbus is not None:
        from drive_emulator.modbus_server import ModbusServerError, parse_modbus_address
        try:
            modbus_addr = parse_modbus_address(args.modbus)
        except (ModbusServerError, ValueError) as exc:
            raise UserError(str(exc)) from None
    bus = open_bus(args)
    modbus = None
    try:
        try:
            emulator = DriveEmulator(bus, node_id=node_id, plant=plant, timing=args.timing,
                                     seed=seed, params_file=args.params,
                                     speed=args.speed, objects=args.objects)
        except DeviceConfigError as exc:
            raise UserError(str(exc)) from None
        stop = threading.Event()
        live = start_live(args)
        if live is not None:        # Stop on the page: what Ctrl-C does here
            live.stop_session = lambda: (stop.set(), "stopping the emulated drive")[1]
            live.hub.keep_best = False
            live.server.on_stop = live.stop_session
            live.server.on_keep_best = None
        previous = {sig: signal.signal(sig, lambda *_: stop.set())
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            emulator.start()
            if live is not None:
                threading.Thread(target=_feed_live, daemon=True, name="servotune-live-feed",
                                 args=(emulator, live, node_id,
                                       f"{args.interface}:{args.channel}", stop)).start()
            if modbus_addr is not None:
                from drive_emulator.modbus_server import (ModbusServerError,
                                                          start_drive_modbus_server)
                try:
                    modbus = start_drive_modbus_server(emulator, *modbus_addr)
                except ModbusServerError as exc:     # port in use, address not ours
                    emulator.stop()
                    raise UserError(f"--modbus {args.modbus}: {exc}") from None
                except (OSError, RuntimeError) as exc:
                    emulator.stop()
                    raise UserError(f"--modbus {args.modbus!r}: cannot serve there ({exc})") \
                        from None
            print(f"servotune emulate: node {node_id} on {args.interface}:{args.channel}, "
                  f"timing {args.timing}"
                  + (f" x{args.speed:g}" if args.timing == "realtime" and args.speed != 1 else "")
                  + f", seed {seed} ({seed_source})"
                  + (f", objects {args.objects}" if args.objects != "native" else "")
                  + (f", params {args.params}" if args.params else "")
                  + (f", Modbus TCP {modbus.host}:{modbus.port} unit {node_id}" if modbus else "")
                  + " (Ctrl-C to stop)", flush=True)
            while not stop.wait(0.2):
                if not emulator.running:
                    break
            if modbus is not None:
                modbus.stop()
            emulator.stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if live is not None:
                live.close()
    finally:
        bus.shutdown()
    if not stop.is_set():
        raise JobError("the device loop ended unexpectedly")
    return 0
