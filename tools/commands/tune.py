"""`servotune tune`: tune a CANopen drive (emulated or real) through its test-run program."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tools.commands.busargs import add_bus_arguments, describe, open_bus
from tools.errors import JobError, UserError
from tools.live.options import add_live_arguments, start_live

if TYPE_CHECKING:          # annotations only; imported where used
    from tools.profiles.profile import DriveProfile
    from tools.session.loop import SessionOptions

# tools.session.runner.TRACE_FORMATS, written out so that registering this parser (every servotune
# start) does not import the session, the report and matplotlib.
# tests/vcan/test_cli_start.py checks that the two agree.
TRACE_FORMATS = ("blf", "log")


def add_session_arguments(p: argparse.ArgumentParser, out_help: str) -> None:
    """The options of a tuning session; ``out_help`` says what --out is and its default."""
    g = p.add_argument_group("tuning session")
    g.add_argument("--max-windows", type=int, default=None,
                   help="stop after this many evaluated windows (default: 40 with the product "
                        "method, whose windows are one stroke each; 12 with the paper's, 10 in "
                        "the demo)")
    g.add_argument("--window", type=int, default=1000,
                   help="samples per window of the paper's method, 100 ms each (default: "
                        "%(default)s = 100 s); the product method's windows are one stroke of the "
                        "test-run program")
    g.add_argument("--strategy", choices=("table", "proportional"),
                   help="gain strategy: stiffness table or proportional factors "
                        "(default: the tuner's default, see README)")
    g.add_argument("--keep-best", action="store_true",
                   help="on Ctrl-C keep the best set measured so far instead of rolling back")
    g.add_argument("--out", type=Path, help=out_help)
    g.add_argument("--json", action="store_true",
                   help="print one JSON document on stdout and nothing else there")
    g.add_argument("--quiet", "-q", action="store_true",
                   help="no progress lines (the final status and the folder are still printed)")
    g.add_argument("--profile", type=Path,
                   help="drive profile TOML mapping the tuner's parameters to the drive's objects "
                        "(default: the emulated drive's)")
    g.add_argument("--trace-format", choices=TRACE_FORMATS, default="blf",
                   help="CAN trace file format: blf or candump log (default: %(default)s)")
    g.add_argument("--tuner", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one tuner configuration field (repeatable), e.g. "
                        "--tuner zcr_deadband=3.0; every field with its unit and default: "
                        "docs/tuner.md, 'Configuration'")
    g.add_argument("--method", choices=("product", "paper"), default="product",
                   help="tuning method: product (the product's rule set, firmware_py/product.py: "
                        "safe start, inertia first, level search with notch and supervision "
                        "margins, off-table position gain and feed-forward) or paper (Karakaya "
                        "et al. as published, firmware_py/autotuner.py) (default: %(default)s)")
    g.add_argument("--poll", type=float, default=5.0,
                   help="drive time between log reads [s] (default: %(default)s); the live "
                        "view's charts get new samples once per poll")
    add_live_arguments(p)


def register(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune a CANopen servo drive (snapshot, tune, validate, report)",
        description=(
            "Tune a CiA 402 drive over CANopen with the heuristic data-driven tuner: snapshot its "
            "parameters, run a test-run program, read the 100 ms log, apply each new set "
            "transactionally, validate the final set and write a session folder "
            "(params_before.json, params_after.json, decisions.jsonl, log.csv, trace, report.md, "
            "plots). Ctrl-C rolls the drive back to the starting set."),
    )
    add_bus_arguments(p)
    g = p.add_argument_group("limits while tuning (a profile with [motion] only; they override "
                             "its [limits] and are restored after the session)")
    g.add_argument("--max-torque-pct", type=float, metavar="PCT",
                   help="torque limit 0x6072 during the session [%% of rated torque]")
    g.add_argument("--travel-mm", metavar="MIN:MAX",
                   help="software position limits 0x607D during the session, relative to where "
                        "the axis stands at the start [mm], e.g. --travel-mm=-50:10050")
    g = p.add_argument_group("timeouts (CANopen)")
    g.add_argument("--sdo-timeout", type=float, default=0.5, metavar="S",
                   help="SDO response timeout [s] (default: %(default)s); a slow bus or a slow "
                        "emulated drive may need more")
    g.add_argument("--heartbeat-timeout", type=float, default=1.0, metavar="S",
                   help="the drive is lost after this long without its heartbeat, and the "
                        "drive stops after this long (at least 1 s) without the session's [s] "
                        "(default: %(default)s)")
    p.add_argument("--program", choices=("constant", "variable"), default="constant",
                   help="test-run program: constant 400 mm/s, or variable 400/600 mm/s "
                        "(default: %(default)s)")
    g = p.add_argument_group("transport")
    g.add_argument("--transport", choices=("canopen", "modbus"), default="canopen",
                   help="how to reach the drive (default: %(default)s)")
    g.add_argument("--host", default="127.0.0.1",
                   help="Modbus TCP host of the drive (default: %(default)s)")
    g.add_argument("--port", type=tcp_port, default=5020,
                   help="Modbus TCP port, 1..65535 (default: %(default)s)")
    g.add_argument("--unit", type=int, default=None,
                   help="Modbus unit id (default: the --node-id)")
    p.add_argument("--lockstep", action="store_true",
                   help="the drive runs in lockstep with SYNC (an emulator started with "
                        "--timing sync): the session sends the SYNC frames that advance its time")
    add_session_arguments(p, "session folder (default: servotune_out/tune-<timestamp>)")
    p.set_defaults(func=run, defer_interrupt=True)


def tcp_port(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r} (1..65535)") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1..65535 (got {value})")
    return value


def load_profile(path: Path | None) -> DriveProfile:
    from tools.profiles.profile import DriveProfile, ProfileError

    try:
        return DriveProfile.load(path) if path else DriveProfile.default()
    except ProfileError as exc:
        raise UserError(str(exc)) from None


def with_limits(profile: DriveProfile, max_torque_pct: float | None,
                travel_mm: str | None) -> DriveProfile:
    """The profile with --max-torque-pct / --travel-mm in place of its [limits]."""
    import dataclasses
    import math

    if max_torque_pct is None and travel_mm is None:
        return profile
    if profile.master is None:
        raise UserError(f"--max-torque-pct and --travel-mm need a profile with [motion] (the "
                        f"master-side data path); {profile.path} has none")
    lim = profile.master.limits
    if max_torque_pct is not None:
        if not (math.isfinite(max_torque_pct) and max_torque_pct > 0):
            raise UserError(f"--max-torque-pct must be > 0 % (got {max_torque_pct})")
        lim = dataclasses.replace(lim, max_torque_pct=float(max_torque_pct))
    if travel_mm is not None:
        try:
            lo, hi = (float(v) for v in travel_mm.split(":"))
        except ValueError:
            raise UserError(f"--travel-mm must be MIN:MAX in mm (got {travel_mm!r})") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise UserError(f"--travel-mm: MIN must be below MAX (got {travel_mm!r})")
        lim = dataclasses.replace(lim, travel_min_mm=lo, travel_max_mm=hi)
    return dataclasses.replace(profile,
                               master=dataclasses.replace(profile.master, limits=lim))


def options_from_args(args, name: str, program: str) -> SessionOptions:
    from tools.session.loop import SessionOptions

    if args.window < 50:
        raise UserError(f"--window must be at least 50 samples (got {args.window})")
    method = getattr(args, "method", "product")
    if args.max_windows is None:
        args.max_windows = 40 if method == "product" else getattr(args, "paper_max_windows", 12)
    if args.max_windows < 1:
        raise UserError(f"--max-windows must be at least 1 (got {args.max_windows})")
    if not args.poll > 0:
        raise UserError(f"--poll must be > 0 s (got {args.poll})")
    return SessionOptions(name=name, program=program, max_windows=args.max_windows,
                          window=args.window, strategy=args.strategy, keep_best=args.keep_best,
                          poll_s=args.poll, tuner_overrides=parse_tuner_overrides(args.tuner),
                          method=getattr(args, "method", "product"))


def check_tuner_config(profile: DriveProfile, options: SessionOptions) -> None:
    """The profile's [tuner] section with the --tuner overrides, checked before the bus is
    opened (a range error or a typo is the user's, exit 2, not found after connecting)."""
    from tools.session.loop import SessionError, tuner_config

    try:
        tuner_config(profile, options)
    except SessionError as exc:
        raise UserError(str(exc)) from None


# The words a boolean --tuner field accepts (lower case; the input is folded to lower case).
BOOL_WORDS = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False,
              "on": True, "off": False}


def parse_tuner_overrides(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings -> TunerConfig overrides, typed like the field's default."""
    import dataclasses

    from firmware_py.config import TunerConfig

    defaults = {f.name: f.default for f in dataclasses.fields(TunerConfig)}
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in defaults or name == "limits":
            known = ", ".join(n for n in defaults if n != "limits")
            raise UserError(f"--tuner {item!r}: expected FIELD=VALUE with FIELD one of {known}")
        kind = type(defaults[name]) if defaults[name] is not None else int
        if kind is bool:
            # bool("false") is True: a boolean field takes only the words below.
            word = text.strip().lower()
            if word not in BOOL_WORDS:
                raise UserError(f"--tuner {item!r}: {name} is true or false (accepted: "
                                f"{', '.join(BOOL_WORDS)})")
            out[name] = BOOL_WORDS[word]
            continue
        try:
            out[name] = text.strip() if kind is str else kind(text)
        except ValueError:
            raise UserError(f"--tuner {item!r}: {text!r} is not a {kind.__name__}") from None
    return out


def run(args) -> int:
    from tools.session.runner import default_out_dir

    for name in ("sdo_timeout", "heartbeat_timeout"):
        value = getattr(args, name)
        if not (0.05 <= value <= 60.0):
            raise UserError(f"--{name.replace('_', '-')} must be 0.05..60 s (got {value})")
    profile = with_limits(load_profile(args.profile), args.max_torque_pct, args.travel_mm)
    options = options_from_args(args, args.program, args.program)
    check_tuner_config(profile, options)
    if args.transport == "modbus" and args.lockstep:
        raise UserError("--lockstep needs SYNC frames, which Modbus has not: run the drive "
                        "in realtime timing")
    out = args.out or default_out_dir("tune")
    live = start_live(args)             # a bad or busy --live address: before the bus opens
    try:
        if live is not None:
            live.attach(options)
        result = _run_session(args, profile, options, out,
                              None if live is None else live.observer)
    finally:
        if live is not None:
            live.close()
    if args.json:
        print(json.dumps({"scenarios": [result]}, indent=2))
    else:
        from tools.session.report import summary_lines
        if args.quiet:      # no progress and no tables; how it ended and where the files are
            print(summary_lines(result)[0])
        else:
            print("\n".join(summary_lines(result)))
            print()
        print(f"session folder: {out}")
    return 1 if result.get("status") in ("drive_fault", "tuner_error") else 0


def _run_session(args, profile, options, out: Path, observer) -> dict:
    """One session over the chosen transport; a link or session failure -> JobError."""
    from tools.links.base import LinkError
    from tools.session.loop import SessionError
    from tools.session.runner import run_canopen_session

    if args.transport == "modbus":
        import logging

        from tools.session.runner import run_modbus_session

        # pymodbus logs a failed connect through logging's last-resort handler, a raw line on
        # stderr before our own; the link turns every failure into a LinkError we report.
        logging.getLogger("pymodbus").addHandler(logging.NullHandler())
        unit = args.unit if args.unit is not None else args.node_id
        try:
            return run_modbus_session(args.host, args.port, unit, profile, options, out,
                                      quiet=args.quiet, observer=observer)
        except (LinkError, SessionError) as exc:
            raise JobError(str(exc)) from None
    bus = open_bus(args, receive_own_messages=True)
    try:
        return run_canopen_session(
            bus, args.node_id, profile, options, out, interface_desc=describe(args),
            lockstep=args.lockstep, trace_format=args.trace_format, quiet=args.quiet,
            observer=observer, sdo_timeout_s=args.sdo_timeout,
            heartbeat_timeout_s=args.heartbeat_timeout)
    except (LinkError, SessionError) as exc:
        raise JobError(str(exc)) from None
    finally:
        bus.shutdown()
