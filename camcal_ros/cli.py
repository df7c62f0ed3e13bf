"""The ``camcal`` command: calibrate from images or recordings, synthesise scenes, replay.

Each subcommand lives in :mod:`camcal_ros.commands` as a module with
``register(subparsers)``; this file only assembles them. Exit codes: 0 success,
1 a calibration or input error (message on stderr), 2 bad command-line usage.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from . import __version__

#: Subcommand modules under camcal_ros.commands, in the order ``--help`` lists them.
SUBCOMMANDS = (
    "calibrate_images",
    "calibrate_rig",
    "calibrate_bag",
    "synth",
    "replay",
    "report",
    "check",
    "params",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="camcal",
        description="Camera calibration: intrinsics, distortion and extrinsics, from images or MCAP recordings.",
    )
    parser.add_argument("--version", action="version", version=f"camcal {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(f".commands.{name}", __package__).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    from .core.errors import CalibrationError

    try:
        return int(args.func(args) or 0)
    except CalibrationError as exc:
        print(f"camcal {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"camcal {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
