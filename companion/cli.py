"""The ``ffb`` command line: one dispatcher, each subcommand in its own module.

Each module in :mod:`companion.commands` exposes ``register(subparsers)`` which
adds its subcommand(s) with ``set_defaults(func=...)``; ``func(args) -> int``
returns the exit code. :data:`COMMAND_MODULES` lists the modules with the
top-level commands each adds: a run imports only the module of the command it
names (the others' imports, such as the MAVLink runtime or python-control,
would otherwise slow every command's start-up). A name with a dot is a module
outside :mod:`companion.commands`: ``ffb campaign`` lives with the campaign
driver, which flies ``ffb demo`` and so sits above the commands.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from companion.commands.config_file import ConfigFileError, reparse_with_config

#: Modules under companion.commands that define subcommands, in --help order, with the
#: top-level commands each one adds.
COMMAND_MODULES: dict[str, tuple[str, ...]] = {
    "design": ("design",),
    "companion_run": ("companion",),
    "demo": ("demo",),
    "telemetry": ("monitor", "record", "plot"),
    "foxglove": ("foxglove",),
    "vehicles": ("vehicles",),
    "companion.campaign.command": ("campaign",),
    "export": ("export",),
}


def command_of(argv: list[str]) -> str | None:
    """The top-level command named in ``argv`` (the first word that is not an option: the
    global options take no value); ``None`` without one or when help is asked before it."""
    for word in argv:
        if word in ("-h", "--help"):
            return None
        if not word.startswith("-"):
            return word
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``ffb`` argument parser.

    With ``command`` (a top-level command name), only the module that defines it is
    imported and registered: ``ffb design synthesize`` does not import the MAVLink
    runtime of ``ffb companion``. Without one, or for a name no module defines, every
    command (the full help, and argparse's error listing the valid commands).
    """
    parser = argparse.ArgumentParser(
        prog="ffb",
        description=(
            "Combined feedforward/feedback (Ff/Fb) trajectory tracking for UAVs: "
            "H-infinity loop-shaping design, MAVLink companion, SITL plant, Zenoh telemetry."
        ),
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = [m for m, commands in COMMAND_MODULES.items() if command in commands]
    for name in modules or COMMAND_MODULES:
        importlib.import_module(command_module(name)).register(sub)
    return parser


def command_module(name: str) -> str:
    """The module path of a :data:`COMMAND_MODULES` key."""
    return name if "." in name else f"companion.commands.{name}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ffb`` console script."""
    # One OpenBLAS thread unless the user set it: every matrix here is small (6x6 per
    # control step, under 100 states in the design), where OpenBLAS's worker threads only
    # wait for a core; on a shared machine their spinning cost several times the work
    # (bench/bench_design.py, bench/bench_lockstep.py). Set here, before any command
    # imports numpy, and inherited by the processes a command starts (the plant, Dask
    # workers); the library itself leaves a user's process as it is.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(command_of(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    try:
        args = reparse_with_config(parser, argv, args)
    except ConfigFileError as exc:
        print(f"ffb: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2) if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
