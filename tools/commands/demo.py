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

from tools.errors import JobError, UserError
from tools.commands.emulate import OBJECT_SETS, OBJECTS_HELP
from tools.live.options import start_live
from tools.commands.tune import (add_session_arguments, check_tuner_config, load_profile,
                                 options_from_args)

# the shipped profile of each object set (demo --objects without --profile)
OBJECT_PROFILES = {"native": None, "generic": "generic.toml", "vendor-b": "vendor_b.toml"}

if TYPE_CHECKING:          # annotations only; imported where used
    from drive_emulator.plant import Plant

SCENARIOS = {"constant": "constant", "variable": "variable"}


# The plant file tools load the emulator: imported when used, so that registering the parser
# stays light (tests/vcan/test_cli_start.py).
def load_plant(path):
    from tools.emulated.plantfile import load_plant as load
    return load(path)


def plant_seed(plant, option):
    from tools.emulated.plantfile import plant_seed as seed
    return seed(plant, option)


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
    p.add_argument("--scenario", choices=("constant", "variable", "all", "identify", "scara"),
                   default="all",
                   help="constant / variable: tune the 400 W drive with the heuristic tuner "
                        "(Karakaya et al.) on that test-run program; all: both; identify: the Zhao et al. (2015) "
                        "flow on the emulated zhao drive (sweep, fit, Fibonacci tuning, "
                        "comparison with Ziegler-Nichols and the heuristic set over CANopen); "
                        "scara: the Kato et al. (1991) experiment on the emulated two-axis "
                        "flexible-joint SCARA (PD servo alone vs adaptive nonlinear "
                        "compensation, in this process) (default: %(default)s)")
    p.add_argument("--plant", type=Path,
                   help="plant TOML file (default: the built-in plant; for --scenario identify "
                        "the built-in zhao plant, drive_emulator/zhao_plant.toml; for --scenario "
                        "scara the built-in SCARA, drive_emulator/scara_plant.toml)")
    p.add_argument("--seed", type=int, default=None,
                   help="emulator noise seed (default: the plant file's [disturbance] seed; "
                        "the built-in plant's is 1); the report says which seed was used; for "
                        "--scenario scara the seed of the random estimation reference "
                        "(default there: 1)")
    p.add_argument("--objects", choices=OBJECT_SETS, default="native",
                   help=OBJECTS_HELP.replace("(default", "; without --profile the demo uses "
                                             "that shipped profile (default", 1))
    g = p.add_argument_group("scenario scara over a bus")
    g.add_argument("--scara-bus", choices=("none", "virtual", "external"), default="none",
                   help="none: the machine in this process, no bus; virtual: the multi-node "
                        "emulator on a python-can virtual bus in this process, streamed by the "
                        "multi-axis master in lockstep; external: an emulator in another "
                        "process (servotune emulate --plant drive_emulator/scara_plant.toml) on "
                        "--interface/--channel (default: %(default)s)")
    g.add_argument("--interface", help="python-can interface for --scara-bus external")
    g.add_argument("--channel", help="channel for --scara-bus external, e.g. vcan0")
    g.add_argument("--node-id", type=int, default=None,
                   help="first joint's node id for --scara-bus external (the emulator's "
                        "--node-id; default: the plant file's ids)")
    g.add_argument("--timing", choices=("lockstep", "periodic"), default="lockstep",
                   help="--scara-bus external: lockstep (SYNC after every answer) or periodic "
                        "(SYNC on the wall clock every 2 ms) (default: %(default)s)")
    g.add_argument("--estimate-s", type=float, default=30.0,
                   help="scenario scara: seconds of random reference for the estimation "
                        "(the paper: 30) (default: %(default)s)")
    g.add_argument("--refine-steps", type=int, default=6,
                   help="scenario scara: 30 -> 0 -> 30 deg step pairs of refinement "
                        "(default: %(default)s)")
    add_session_arguments(p, "output folder, one session folder per scenario in it "
                             "(default: servotune_out/demo-<timestamp>)")
    p.set_defaults(func=run, paper_max_windows=10, defer_interrupt=True)


def run_scenario(name: str, plant: Plant, args, out: Path, profile, live=None) -> dict:
    import can

    from drive_emulator import DriveEmulator
    from tools.session.runner import run_canopen_session

    channel = f"servotune-demo-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    seed, source = plant_seed(plant, args.seed)
    emulator = DriveEmulator(drive_bus, node_id=1, plant=plant, timing="sync", seed=seed,
                             objects=getattr(args, "objects", "native"))
    emulator.start()
    try:
        options = options_from_args(args, name, SCENARIOS[name])
        if live is not None:
            live.attach(options)
        result = run_canopen_session(
            master_bus, 1, profile, options, out / name, interface_desc=f"virtual:{channel}",
            lockstep=True, trace_format=args.trace_format, quiet=args.quiet or args.json,
            true_inertia_ratio_pct=plant.load.inertia_ratio_pct,
            observer=None if live is None else live.observer,
            facts={"seed": seed, "seed_source": source})
        # the drive time of the scenario [s], where the session does not report its own
        result.setdefault("drive_time_s", round(float(emulator.sim_time_s), 1))
        result.setdefault("inertia_estimate_pct", None)
        return result
    finally:
        emulator.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


def shipped_profile(objects: str) -> Path | None:
    """The profile shipped for an object set (None: the default, emulated_drive.toml)."""
    from importlib import resources

    name = OBJECT_PROFILES[objects]
    if name is None:
        return None
    return Path(str(resources.files("tools.profiles").joinpath(name)))


def _virtual_pair():
    import can

    channel = f"servotune-demo-{uuid.uuid4().hex[:8]}"
    return (channel, can.Bus(interface="virtual", channel=channel),
            can.Bus(interface="virtual", channel=channel, receive_own_messages=True))


def zhao_plant(path: Path | None) -> Plant:
    from importlib import resources

    from drive_emulator.plant import Plant

    if path is not None:
        return load_plant(path)
    with resources.as_file(resources.files("drive_emulator").joinpath("zhao_plant.toml")) as f:
        return Plant.from_toml(f)      # shipped with the package: an error is a broken install


def with_load(plant: Plant, load_inertia_kgm2: float) -> Plant:
    """The same drive with the load mounted (zhao kind: [zhao] load_inertia_kgm2)."""
    import dataclasses

    if plant.model.kind != "zhao":
        return plant
    return dataclasses.replace(
        plant, zhao=dataclasses.replace(plant.zhao, load_inertia_kgm2=load_inertia_kgm2))


def run_identify(args) -> int:
    """Zhao et al. (2015) on the embedded zhao drive: identify, optimize, validate (both over CANopen)."""
    from drive_emulator import DriveEmulator
    from protocol.errors import ProtocolError
    from tools.commands.identify import summary_lines
    from tools.commands.optimize import gains_lines
    from tools.master.cyclic import CyclicError
    from tools.model import IdentError
    from tools.model.flow import comparison_rows, gains_from_document, reduction_text
    from tools.ident.jobs import identify_job, optimize_job, validate_job
    from tools.ident.validate import unsettled_message
    from tools.model.document import default_datasheet
    from tools.model.pipeline import SweepConfig
    from tools.model.simulate import PlantModel
    from tools.links.base import LinkError
    from tools.links.canopen import CanopenLink
    from tools.profiles.profile import DriveProfile
    from tools.session.runner import default_out_dir

    quiet = args.quiet or args.json
    out = (args.out or default_out_dir("demo")) / "identify"

    def progress(line: str) -> None:
        if not quiet:
            print(f"[identify] {line}", file=sys.stderr, flush=True)

    plant = zhao_plant(args.plant)
    seed, seed_source = plant_seed(plant, args.seed)
    progress(f"noise seed {seed} ({seed_source})")
    datasheet, settings = default_datasheet()
    try:
        # 1. the drive on the bench (no load): sweep over CANopen
        channel, drive_bus, master_bus = _virtual_pair()
        emulator = DriveEmulator(drive_bus, node_id=1, plant=plant, timing="sync", seed=seed)
        emulator.start()
        link = CanopenLink(master_bus, 1, DriveProfile.default(),
                           interface_desc=f"virtual:{channel}", lockstep=True)
        try:
            link.connect()
            ident = identify_job(link, out, SweepConfig(), datasheet, settings, progress=progress)
        finally:
            link.close()
            emulator.stop()
            master_bus.shutdown()
            drive_bus.shutdown()
        # 2. model-based tuning on the identified model
        m = ident["model"]
        model = PlantModel(tuple(m["num"]), tuple(m["den"]), m["rotor_inertia_kgm2"])
        gains = optimize_job(model, out, progress=progress)
        # 3. the drive with its load mounted: every set over CANopen, CSV at the 1 ms SYNC
        load = gains["validation_load_inertia_kgm2"]
        progress(f"mounting the load: {load * 1e3:.2f}e-3 kg m^2 on the shaft")
        channel, drive_bus, master_bus = _virtual_pair()
        emulator = DriveEmulator(drive_bus, node_id=1, plant=with_load(plant, load),
                                 timing="sync", seed=seed + 1)
        emulator.start()
        try:
            val = validate_job(master_bus, 1, out, gains_from_document(gains),
                               interface_desc=f"virtual:{channel}", lockstep=True,
                               progress=progress)
        finally:
            emulator.stop()
            master_bus.shutdown()
            drive_bus.shutdown()
    except IdentError as exc:
        raise UserError(str(exc)) from None
    except (CyclicError, LinkError, ProtocolError) as exc:
        raise JobError(f"scenario identify: {exc}") from None
    doc = {
        "scenario": "identify",
        "seed": seed,
        "seed_source": seed_source,
        "fit.max_amp_err_db": ident["fit"]["max_amp_err_db"],
        "fit.max_phase_err_deg": ident["fit"]["max_phase_err_deg"],
        "gains.kp": gains["gains"]["kp"],
        "gains.kd": gains["gains"]["kd"],
        "gains.kaff": gains["gains"]["kaff"],
        "fit": ident["fit"],
        "gains": gains["gains"],
        "comparison": val["comparison"],
        "reduction_vs_zn_pct": val["reduction_vs_zn_pct"],
        "model": ident["model"],
        "groups": ident["groups"],
        "physical": ident["physical"],
        "sweep": ident["sweep"],
        "sets": gains["sets"],
        "margins": gains["margins"],
        "warnings": gains["warnings"],
        "unsettled": val["unsettled"],
        "ziegler_nichols": gains["ziegler_nichols"],
        "heuristic": gains["heuristic"],
        "tuning": gains["tuning"],
        "validation": {k: val[k] for k in ("step_rad", "settle_s", "period_s", "trajectories",
                                           "last_run_cycles", "wall_s")},
        "validation_load_inertia_kgm2": load,
        "files": ident["files"] + gains["files"] + val["files"],
    }
    failure = unsettled_message(val["comparison"], val["step_rad"], val["settle_s"])
    for w in gains["warnings"]:
        print(f"warning: {w}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(doc, indent=2))
        if failure is not None:
            raise JobError(f"scenario identify: {failure}")
        return 0
    print()
    print("\n".join(summary_lines(ident)))
    print()
    print("\n".join(gains_lines(gains)))
    print()
    print(f"on the emulated drive with the load mounted ({load * 1e3:.2f}e-3 kg m^2), over "
          "CANopen, CSV at the 1 ms SYNC:")
    print("\n".join(comparison_rows(val["comparison"])))
    if failure is None:
        print(reduction_text(val["reduction_vs_zn_pct"]) + " (Zhao et al. 2015: >= 50 % on tracking)")
    print(f"\nmodel, gains, comparison and plots: {out}")
    if failure is not None:
        raise JobError(f"scenario identify: {failure}")
    return 0


def run_scara(args) -> int:
    """Kato et al. (1991) on the emulated SCARA: PD alone vs adaptive compensation."""
    from drive_emulator.scara import ScaraPlantError
    from tools.emulated.scara_demo import run_demo, summary_lines
    from tools.session.runner import default_out_dir

    quiet = args.quiet or args.json
    out = (args.out or default_out_dir("demo")) / "scara"

    def progress(line: str) -> None:
        if not quiet:
            print(f"[scara] {line}", file=sys.stderr, flush=True)

    from tools.master.multi import MultiMasterError

    from tools.emulated.scara_run import ExperimentConfig

    if args.scara_bus == "external" and not (args.interface and args.channel):
        raise UserError("--scara-bus external needs --interface and --channel")
    if not (0.0 <= args.estimate_s <= 3600.0) or not (0 <= args.refine_steps <= 1000):
        raise UserError("--estimate-s must be 0..3600 s and --refine-steps 0..1000")
    cfg = ExperimentConfig(estimate_s=args.estimate_s, refine_steps=args.refine_steps)
    try:
        seed = 1 if args.seed is None else args.seed
        doc = run_demo(args.plant, seed, out, cfg, progress=progress, bus_mode=args.scara_bus,
                       interface=args.interface, channel=args.channel, node_id=args.node_id,
                       lockstep=args.timing == "lockstep")
    except ScaraPlantError as exc:
        raise UserError(str(exc)) from None
    except MultiMasterError as exc:
        raise JobError(f"scenario scara: {exc}") from None
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print("\n".join(summary_lines(doc)))
        if "bus" in doc:
            b = doc["bus"]
            print(f"\nover {b['interface']} ({b['timing']}): {b['syncs']} SYNCs at "
                  f"{b['sync_rate_hz']:.0f} Hz, TPDOs lost {b['tpdo_lost']}, late "
                  f"{b['tpdo_late']}, RPDOs late {b['rpdo_late']}")
        print(f"\nplots and scara.json: {out}")
    if doc["failures"]:
        raise JobError("scenario scara: " + "; ".join(doc["failures"]))
    return 0


def run(args) -> int:
    from drive_emulator.plant import Plant

    if args.scenario == "identify":
        if args.live is not None:
            raise UserError("--live shows the tuning sessions of --scenario constant, variable "
                            "or all; --scenario identify runs none")
        return run_identify(args)
    if args.scenario == "scara":
        return run_scara(args)
    from tools.links.base import LinkError
    from tools.session.report import summary_lines
    from tools.session.runner import default_out_dir
    from tools.session.loop import SessionError

    plant = load_plant(args.plant) if args.plant else Plant.default()
    profile = load_profile(args.profile or shipped_profile(args.objects))
    out = args.out or default_out_dir("demo")
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    for name in names:                  # every option checked before any drive starts
        check_tuner_config(profile, options_from_args(args, name, SCENARIOS[name]))
    results = []
    live = start_live(args)
    try:
        for name in names:
            if not (args.quiet or args.json):
                print(f"\n=== scenario {name}: tuning from the factory defaults ===",
                      file=sys.stderr)
            try:
                results.append(run_scenario(name, plant, args, out, profile, live))
            except (LinkError, SessionError) as exc:
                raise JobError(f"scenario {name}: {exc}") from None
    finally:
        if live is not None:
            live.close()
    if args.json:
        print(json.dumps({"scenarios": results}, indent=2))
    else:
        for r in results:
            print()
            print("\n".join(summary_lines(r)))
        print(f"\nsession folders and plots: {out}")
    return 0
