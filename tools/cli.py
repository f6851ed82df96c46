"""The `servotune` command line: one entry point, one module per subcommand.

Each subcommand lives in ``tools/commands/<name>.py`` and exposes
``register(subparsers) -> None``, which adds its parser and sets
``func=<callable(args) -> int>`` as the parser default. A user's mistake is
reported as one line on stderr with exit status 2 (argparse's convention);
a failure of the job itself exits 1. No traceback is shown for either. Without a command
``servotune`` prints its help on stderr and exits 2, as argparse does for a missing argument.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tools.errors import JobError, UserError

# Subcommand modules, in the order `--help` lists them. Every one must import: a module that
# fails to import is an error of the installation, never a silently missing subcommand.
SUBCOMMANDS = (
    "demo",
    "tune",
    "emulate",
    "export",
    "evaluate",
    "eds",
    "bench",
    "identify",
    "optimize",
    "optimum",
    "plants",
    "validate",
    "vcan_up",
    "view",
    "profile",
)


class _VersionAction(argparse.Action):
    """``--version``: the installed package's version, looked up only when asked for."""

    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from importlib import metadata

        try:
            version = metadata.version("servotune")
        except metadata.PackageNotFoundError:
            version = "(not installed: run `make` or pip install -e . in the project's folder)"
        print(f"servotune {version}")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="servotune",
        description=(
            "Servo-drive auto-tuner for CANopen CiA 402 drives, with an emulated "
            "drive to develop and prove it against. Units: positions in mm, "
            "velocities in mm/s, torques in % of rated torque, times in s "
            "unless an option says otherwise."
        ),
    )
    parser.add_argument("--version", action=_VersionAction,
                        help="print the installed servotune version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"tools.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):     # no command: argparse's convention, help and 2
        parser.print_help(sys.stderr)
        return 2
    try:
        if getattr(args, "defer_interrupt", False):
            from tools import interrupt
            try:
                interrupt.pause_phase()     # a bad SERVOTUNE_PAUSE_AT before anything runs
            except ValueError as exc:
                raise UserError(str(exc)) from None
            with interrupt.deferred():
                return int(args.func(args) or 0)
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"servotune {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except JobError as exc:
        print(f"servotune {args.command}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f"servotune {args.command}: interrupted", file=sys.stderr)
        from tools.interrupt import exit_status
        return exit_status(exc)


if __name__ == "__main__":  # pragma: no cover
    # `python -m tools.cli` runs this file as __main__: use the importable module's main so
    # that UserError / JobError raised by the subcommands are the classes it catches.
    from tools.cli import main as _main

    sys.exit(_main())
