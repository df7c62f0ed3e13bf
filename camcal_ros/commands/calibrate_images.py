"""``camcal calibrate-images DIR``: detect a target in a folder of images and calibrate (planar).

The images go through the node's calibration session (:class:`CalibrationSession`,
planar mode), so the view checks, the solver options (point-level outlier
rejection ``outlier_k_sigma`` on by default, robust loss, board warp) and the
quality gates are the node's and ``camcal calibrate``'s; only the rules meant
for a video stream (stillness, near-duplicate views) are off for a folder of
stills. Every argument is checked before the first image is read. A failed
gate or a solve that did not converge (unless ``--allow-not-converged``) exits
with status 1 and writes nothing. Otherwise it writes the
camera_calibration_parsers YAML (atomically) and, with ``--report``, the
versioned JSON report (:mod:`camcal_ros.report.schema`) with the corners, so
``camcal report`` draws coverage and residuals. Images are taken and listed in
natural order (``Image2`` before ``Image10``).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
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


def natural_key(name: str) -> tuple:
    """Sort key putting ``Image2`` before ``Image10`` (digit runs compare as numbers)."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part.lower()) for part in re.split(r"(\d+)", name))


def check_writable(path: Path, what: str) -> None:
    """Raise :class:`ConfigurationError` unless ``path`` can be written (its folder
    exists and is writable, and it is not a folder itself): checked before any work."""
    from ..core.errors import ConfigurationError

    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ConfigurationError(f"{what} {path} is a directory; give a file name")
    if not folder.is_dir():
        raise ConfigurationError(f"{what} {path}: the directory {folder} does not exist; create it first")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigurationError(f"{what} {path} is not writable; choose another place")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate-images",
        help="calibrate from a folder of images (unknown target poses)",
        description=(
            "Detect the target in every image of DIR and calibrate (Zhang init + bundle adjustment) through the "
            "node's session: the same view checks, outlier rejection and quality gates as camcal calibrate. A "
            "failed gate, or a solve that did not converge, exits with status 1 and writes nothing."
        ),
    )
    p.add_argument("directory", type=Path, metavar="DIR", help="folder of images")
    add_target_arguments(p)
    add_model_arguments(p)
    p.add_argument("--camera-name", default="camera", help="camera_name written to the YAML")
    p.add_argument("--output", "-o", type=Path, required=True, help="camera YAML to write")
    p.add_argument("--report", type=Path, help="JSON report to write (input of camcal report)")
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        help="ROS 2 params file for the gates and solver options (default: the package's config/camcal.yaml)",
    )
    p.add_argument("--node-name", default="camcal", help="node entry to read in the params file")
    g = p.add_argument_group("solver")
    g.add_argument("--robust-loss", choices=["none", "huber", "cauchy"], help="per-point loss (default: params)")
    g.add_argument("--robust-scale-px", type=float, help="scale of the robust loss, pixels (default: params)")
    g.add_argument(
        "--outlier-k-sigma",
        type=float,
        help="reject corners beyond k x the robust noise; 0 turns it off (default: params, 5)",
    )
    g.add_argument("--board-warp", action="store_true", help="estimate the board's flex (mrcal's 2-term warp)")
    g.add_argument(
        "--max-iterations", type=int, default=100, help="Levenberg-Marquardt iterations per solve (default 100)"
    )
    g.add_argument(
        "--allow-not-converged",
        action="store_true",
        help="write the result even if the solver stopped before converging (the other gates still apply)",
    )
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    """The session config: the params file with this command's overrides (planar, stills)."""
    from .calibrate_bag import default_params_path, load_parameters

    overrides = {
        "mode": "planar",
        "camera_name": args.camera_name,
        "target.pattern": args.pattern,
        "target.cols": args.cols,
        "target.rows": args.rows,
        "target.square_size": args.square_size,
        # a folder of stills: no stillness rule, no near-duplicate rule (every image is
        # its own view, as OpenCV takes them)
        "selection.motion_window_s": 0.0,
        "selection.min_view_difference": 0.0,
    }
    for key in ("marker_size", "dictionary"):
        if getattr(args, key, None) is not None:
            overrides[f"target.{key}"] = getattr(args, key)
    for key in ("model", "robust_loss", "robust_scale_px", "outlier_k_sigma"):
        if getattr(args, key, None) is not None:
            overrides[key] = getattr(args, key)
    if args.fix is not None:
        overrides["fix"] = list(parse_fix(args.fix))
    params_path = args.params if args.params is not None else default_params_path()
    config, _ = load_parameters(params_path, overrides, args.node_name)
    return config, params_path


def run(args: argparse.Namespace) -> int:
    import cv2

    from ..core import target_from_config
    from ..core.calibrate import check_fix
    from ..core.camera_yaml import CameraCalibration, write_camera_yaml
    from ..core.errors import CalibrationError, InsufficientDataError, InvalidInputError
    from ..core.fileio import atomic_write
    from ..core.session import CalibrationSession
    from ..report.schema import build_report, dumps, summary_line
    from ._console import Progress

    # every argument first: nothing is read before they are all good
    directory: Path = args.directory
    if not directory.is_dir():
        raise InvalidInputError(f"{directory} is not a directory of images")
    config, params_path = _config(args)
    target_from_config(config.target.to_dict())
    check_fix(config.fix, config.model)
    if args.max_iterations < 1:
        raise InvalidInputError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    check_writable(args.output, "--output")
    if args.report is not None:
        check_writable(args.report, "--report")
    files = sorted(
        (p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: natural_key(p.name)
    )
    if not files:
        raise InsufficientDataError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {directory}")

    session = CalibrationSession(config)
    by_stamp: dict[int, str] = {}
    rejected: list[dict] = []
    with Progress(len(files), "detecting") as bar:
        for k, path in enumerate(files):
            stamp_ns = (k + 1) * 1_000_000_000  # stills: one second apart, in natural order
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                rejected.append({"image": path.name, "reason": "unreadable image file"})
            else:
                decision = session.add_image(image, stamp_ns)
                if decision.accepted:
                    by_stamp[stamp_ns] = path.name
                else:
                    rejected.append({"image": path.name, "reason": decision.detail or decision.reason})
            bar.update(status=f"{len(by_stamp)} views")
    if not by_stamp:
        raise InsufficientDataError(
            f"the target was not found in any of {len(files)} images; check --pattern/--cols/--rows "
            "(inner corners, not squares)"
        )
    result = session.calibrate(estimate_board_warp=bool(args.board_warp), max_iterations=args.max_iterations)
    views = session.solved_views(result)
    names = [by_stamp.get(v.stamp_ns, "") for v in views]
    for view, reason in session.rejected_views(result):
        rejected.append({"image": by_stamp.get(view.stamp_ns, "?"), "reason": f"left out by the solver: {reason}"})
    rejected.sort(key=lambda r: natural_key(r["image"]))
    used = [names[i] for i in result.views_used]
    print(summarize(result, used, rejected, names))

    failed = session.check_gates(result)
    if args.allow_not_converged:
        failed = [f for f in failed if not f.startswith("the solver did not converge")]
    if failed:
        kept = ", ".join(str(p) for p in (args.output, args.report) if p is not None)
        raise CalibrationError(
            f"calibration rejected by gate{'s' if len(failed) > 1 else ''}: "
            + "; ".join(failed)
            + f". Nothing written ({kept} left as they were); relax the gates in the params file "
            f"({params_path if params_path is not None else 'built-in defaults'}) or add images"
        )
    calibration = CameraCalibration.from_result(result, camera_name=config.camera_name)
    report = None
    if args.report:
        report = build_report(
            result,
            views=views,
            view_names=names,
            source={"kind": "images", "directory": str(directory), "images": len(files)},
            config=config.to_params(),
            extra_views={"used": used, "rejected": rejected},
        )
    write_camera_yaml(args.output, calibration)
    if report is not None:
        atomic_write(args.report, dumps(report))
    print(summary_line(result))
    print(f"wrote {args.output}" + (f" and {args.report}" if args.report else ""))
    if not result.success:
        print("camcal calibrate-images: warning: the solver did not converge (--allow-not-converged)", file=sys.stderr)
    return 0


def summarize(result, used: list[str], rejected: list[dict], names: list[str] | None = None) -> str:
    """Solver status, parameter table (value, formal and cross-validated 1σ), RMS,
    per-view RMS by file name (natural order), rejected images and the model check."""
    from ..report.tables import result_table

    text = f"solver: {result.message}\n" + result_table(result)
    text += (
        f"\nRMS reprojection error {result.rms_px:.4f} px (per 2-D point), {result.n_points} points, "
        f"{result.iterations} iterations ({result.status}{'' if result.success else ': NOT converged'})"
        f"\nviews used {len(used)}, rejected {len(rejected)}"
    )
    if names is not None:
        per_view = sorted(
            ((names[i], rms) for i, rms in zip(result.views_used, result.per_view_rms_px)),
            key=lambda r: natural_key(r[0]),
        )
        width = max((len(n) for n, _ in per_view), default=0)
        text += "\nper-view RMS (px):"
        for name, rms in per_view:
            text += f"\n  {name:<{width}}  {rms:.4f}"
    for r in rejected:
        text += f"\n  rejected {r['image']}: {r['reason']}"
    for advice in (result.model_diagnostics or {}).get("advice") or []:
        text += f"\nmodel check: {advice}"
    return text
