"""``camcal calibrate-images DIR``: detect a target in a folder of images and calibrate (planar).

Writes the camera_calibration_parsers YAML (atomically) and, optionally, a JSON
report with every value of the :class:`~camcal_ros.core.result.CalibrationResult`
plus which images were used or rejected and why.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def add_target_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """Target options shared by the subcommands that detect a target."""
    g = parser.add_argument_group("target")
    g.add_argument(
        "--pattern", required=required, choices=["chessboard", "charuco", "circles", "acircles"], help="target type"
    )
    g.add_argument("--cols", type=int, required=required, help="inner corners (or circles) per row")
    g.add_argument("--rows", type=int, required=required, help="inner corners (or circles) per column")
    g.add_argument("--square-size", type=float, required=required, help="square size (circle spacing) in metres")
    g.add_argument("--marker-size", type=float, help="ChArUco marker side in metres")
    g.add_argument("--dictionary", help="ChArUco dictionary, e.g. DICT_5X5_100")


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("model")
    g.add_argument(
        "--model",
        default=None,
        choices=["plumb_bob", "rational_polynomial", "equidistant", "none"],
        help="distortion model (CameraInfo name; default plumb_bob)",
    )
    g.add_argument(
        "--fix", default=None, help="comma-separated parameters held fixed, e.g. k3,skew (skew is fixed unless freed)"
    )


def target_config_from_args(args: argparse.Namespace) -> dict:
    config = {"pattern": args.pattern, "cols": args.cols, "rows": args.rows, "square_size": args.square_size}
    if args.marker_size is not None:
        config["marker_size"] = args.marker_size
    if args.dictionary is not None:
        config["dictionary"] = args.dictionary
    return config


def parse_fix(text: str | None) -> tuple[str, ...]:
    if not text:
        return ()
    return tuple(p.strip() for p in text.split(",") if p.strip())


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate-images",
        help="calibrate from a folder of images (unknown target poses)",
        description="Detect the target in every image of DIR and calibrate (Zhang init + bundle adjustment).",
    )
    p.add_argument("directory", type=Path, metavar="DIR", help="folder of images")
    add_target_arguments(p)
    add_model_arguments(p)
    p.add_argument("--camera-name", default="camera", help="camera_name written to the YAML")
    p.add_argument("--output", "-o", type=Path, required=True, help="camera YAML to write")
    p.add_argument("--report", type=Path, help="JSON report to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import cv2

    from ..core import calibrate_planar, detect, target_from_config
    from ..core.camera_yaml import CameraCalibration, write_camera_yaml
    from ..core.errors import InsufficientDataError, InvalidInputError
    from ..core.fileio import atomic_write
    from ._console import Progress

    directory: Path = args.directory
    if not directory.is_dir():
        raise InvalidInputError(f"{directory} is not a directory of images")
    files = sorted(p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InsufficientDataError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {directory}")
    target = target_from_config(target_config_from_args(args))

    detections, names, rejected = [], [], []
    image_size = None
    with Progress(len(files), "detecting") as bar:
        for path in files:
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                rejected.append({"image": path.name, "reason": "unreadable image file"})
            else:
                size = (image.shape[1], image.shape[0])
                if image_size is None:
                    image_size = size
                if size != image_size:
                    rejected.append(
                        {
                            "image": path.name,
                            "reason": f"size {size[0]}x{size[1]} differs from {image_size[0]}x{image_size[1]}",
                        }
                    )
                else:
                    det = detect(image, target)
                    if det is None:
                        rejected.append({"image": path.name, "reason": "target not detected"})
                    else:
                        detections.append(det)
                        names.append(path.name)
            bar.update(status=f"{len(detections)} detected")

    if not detections:
        raise InsufficientDataError(
            f"the target was not found in any of {len(files)} images; check --pattern/--cols/--rows "
            "(inner corners, not squares)"
        )
    result = calibrate_planar(
        [d.object_points for d in detections],
        [d.image_points for d in detections],
        image_size,
        model=args.model or "plumb_bob",
        fix=parse_fix(args.fix),
    )
    calibration = CameraCalibration.from_result(result, camera_name=args.camera_name)
    write_camera_yaml(args.output, calibration)

    used = [names[i] for i in result.views_used]
    for index, reason in result.views_rejected:
        rejected.append({"image": names[index], "reason": reason})
    if args.report:
        report = result.to_dict()
        # Flat copies of the headline values, so a reader need not know the nesting.
        report.update({name: getattr(result.intrinsics, name) for name in ("fx", "fy", "cx", "cy", "skew")})
        report["views"] = {"used": used, "rejected": rejected}
        report["images_directory"] = str(directory)
        atomic_write(args.report, json.dumps(report, indent=1))
    print(summarize(result, used, rejected))
    print(f"wrote {args.output}" + (f" and {args.report}" if args.report else ""))
    return 0


def summarize(result, used: list[str], rejected: list[dict]) -> str:
    """Parameter table (value ± 1σ), RMS and view counts."""
    from ._console import format_table

    rows = []
    values = {
        **{n: getattr(result.intrinsics, n) for n in ("fx", "fy", "cx", "cy", "skew")},
        **result.distortion.as_dict(),
    }
    for name, value in values.items():
        std = result.std.get(name)
        rows.append([name, f"{value:.6g}", "fixed" if std is None else f"{std:.3g}"])
    text = format_table(rows, ["parameter", "value", "std (1σ)"])
    text += (
        f"\nRMS reprojection error {result.rms_px:.4f} px (per 2-D point)"
        f"\nviews used {len(used)}, rejected {len(rejected)}"
    )
    for r in rejected:
        text += f"\n  rejected {r['image']}: {r['reason']}"
    return text
