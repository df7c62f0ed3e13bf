"""``camcal report report.json --output report.html|report.png``: pictures of a calibration.

Residuals per corner, RMS per view, where the corners fell in the image, the
estimated distortion field and the parameter table (± 1σ, and against the
ground truth for a synthetic recording). HTML is one self-contained file with
inline SVG; PNG is one page drawn with OpenCV. The format follows the output's
suffix.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

FORMATS = {".html": "html", ".htm": "html", ".png": "png"}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="draw a calibration report (HTML with SVG, or PNG)",
        description="Render the JSON report of camcal calibrate as a self-contained HTML page or a PNG.",
    )
    p.add_argument("report", type=Path, metavar="REPORT.json", help="JSON report (camcal calibrate --report)")
    p.add_argument("--output", "-o", type=Path, required=True, help="report.html or report.png")
    p.add_argument("--width", type=int, default=1200, help="PNG page width in pixels")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..core.errors import InvalidInputError
    from ..core.fileio import atomic_write
    from ..report.data import load_report

    kind = FORMATS.get(args.output.suffix.lower())
    if kind is None:
        raise InvalidInputError(f"cannot tell the format of {args.output}: name it .html or .png")
    data = load_report(args.report)
    if kind == "html":
        from ..report.html import render_html

        atomic_write(args.output, render_html(data))
    else:
        from ..report.png import encode_png, render_png

        if args.width < 640:
            raise InvalidInputError(f"--width must be at least 640 pixels, got {args.width}")
        atomic_write(args.output, encode_png(render_png(data, args.width)))
    if data.image_points is None:
        print(
            f"camcal report: {args.report} has no image points: the coverage map is empty "
            "(reports of camcal calibrate --report have them)",
            file=sys.stderr,
        )
    from ..report.schema import summary_line

    print(summary_line(data.raw))
    print(f"wrote {args.output}")
    return 0
