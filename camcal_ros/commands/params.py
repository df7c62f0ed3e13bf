"""``camcal params``: every parameter of the node and of ``camcal calibrate``, from the one table.

``camcal params`` prints the Markdown table README.md shows (a test keeps the two equal);
``camcal params --yaml`` prints a params file of the defaults.
"""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "params",
        help="list every parameter (defaults, ranges, what each does)",
        description="Every parameter of camcal_node and `camcal calibrate`, from camcal_ros.core.config.",
    )
    parser.add_argument("--yaml", action="store_true", help="print a params file of the defaults instead")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..core.config import SessionConfig, format_params_file, parameter_table_markdown

    print(format_params_file(SessionConfig()) if args.yaml else parameter_table_markdown(), end="")
    return 0
