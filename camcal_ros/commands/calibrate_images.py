"""``camcal calibrate-images DIR [DIR ...]``: calibrate from folders of images (planar, robot poses, rigs).

One folder calibrates one camera, planar by default; with ``--poses FILE`` (one
robot pose ``T_world_tracked`` per image, :mod:`camcal_ros.core.pose_table`) in
known-pose mode, eye-to-hand (``--camera-mount static``: unknown
``T_camera_world``, and ``T_tracked_target`` with ``--estimate-target-offset``)
or eye-in-hand (``--camera-mount tracked``: unknown ``T_camera_tracked`` and
``T_world_target``, always estimated). Before that solve the poses are checked
against the images (:func:`camcal_ros.core.pose_checks.check_poses_against_views`):
a convention mistake (inverted poses, w-first quaternions, millimetres), single
bad poses, a missing target offset or a wrong square size stop the run with
the fix named, unless ``--skip-pose-check``. Two or more folders (one per
camera) are a rig: :func:`camcal_ros.commands.calibrate_rig.run_rig`.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def add_target_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """Target options shared by the subcommands that detect a target."""
    g = parser.add_argument_group("target")
    g.add_argument(
        "--pattern",
        required=required,
        choices=["chessboard", "charuco", "circles", "acircles", "circle_grid_marked"],
        help="target type (circle_grid_marked: circles, the first one larger)",
    )
    g.add_argument("--cols", type=int, required=required, help="inner corners (or circles) per row")
    g.add_argument("--rows", type=int, required=required, help="inner corners (or circles) per column")
    g.add_argument("--square-size", type=float, required=required, help="square size (circle spacing) in metres")
    g.add_argument("--marker-size", type=float, help="ChArUco marker side in metres")
    g.add_argument("--dictionary", help="ChArUco dictionary by name (DICT_5X5_100) or OpenCV id (5)")
    g.add_argument(
        "--legacy-pattern",
        action="store_true",
        default=None,
        help="ChArUco board made with OpenCV < 4.6 or by calib.io (top-left square white)",
    )
    g.add_argument(
        "--search-max-side",
        type=int,
        help="longer side (px) of the image the target is searched in; 0: full resolution "
        "(default: target.search_max_side of the params file)",
    )


def add_params_arguments(parser: argparse.ArgumentParser) -> None:
    """The params file options: every command that detects and solves reads the node's file."""
    parser.add_argument(
        "--params",
        type=Path,
        default=None,
        help="ROS 2 params file for the target.*, gates.* and solver options "
        "(default: the package's config/camcal.yaml)",
    )
    parser.add_argument("--node-name", default="camcal", help="node entry to read in the params file")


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


#: Options only the single-camera path reads, with their defaults: given with two or
#: more folders they would be ignored, so they are refused instead.
_SINGLE_CAMERA_OPTIONS = {
    "output": None,
    "camera_name": "camera",
    "robust_loss": None,
    "robust_scale_px": None,
    "board_warp": False,
    "max_iterations": 100,
    "allow_not_converged": False,
    "poses": None,
    "camera_mount": None,
    "pose_units": None,
    "quaternion_order": None,
    "estimate_target_offset": False,
    "skip_pose_check": False,
}
#: Options only the rig path reads (``calibrate_rig.add_rig_arguments``), with their defaults.
_RIG_OPTIONS: dict[str, Any] = {
    "output_dir": None,
    "camera_names": None,
    "pairing": "auto",
    "rectify_alpha": 0.0,
    "max_baseline_std_mm": None,
    "known_camera": [],
}
#: The command-line fix for each convention mistake (``PoseFinding.fixes``) and finding code
#: (``PoseCheckCode`` value) of :mod:`~camcal_ros.core.pose_checks`.
_CLI_FIXES = {
    "w_first": "--quaternion-order wxyz (or quaternion_order: wxyz in the table)",
    "x_first": "--quaternion-order xyzw",
    "millimetres": "--pose-units mm (or units: mm in the table)",
    "invert": "invert the poses in the table (T_world_tracked), or swap --camera-mount",
    # finding codes (PoseCheckCode values) with a flag of their own
    "target_offset_missing": "--estimate-target-offset",
    "square_size_mismatch": "--square-size (the measured square, metres)",
}


def register(subparsers) -> None:
    from .calibrate_rig import add_rig_arguments

    p = subparsers.add_parser(
        "calibrate-images",
        help="calibrate a camera (or, from several folders, a rig) from folders of images",
        description=(
            "Detect the target in every image of DIR and calibrate (Zhang init + bundle adjustment) through the "
            "node's session: the same view checks, outlier rejection and quality gates as camcal calibrate. With "
            "--poses FILE (one robot pose per image) the calibration uses the poses (known-pose mode, eye-to-hand "
            "or eye-in-hand by --camera-mount), after checking them against the images. With two or more "
            "folders (one per camera) the cameras are calibrated jointly as a rig (the same as camcal "
            "calibrate-rig; --output-dir). A failed gate, a failed pose check, or a solve that did not converge "
            "exits with status 1 and writes nothing."
        ),
    )
    p.add_argument(
        "directory",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="folder of images; two or more folders (one per camera) calibrate a rig",
    )
    add_target_arguments(p)
    add_model_arguments(p)
    p.add_argument("--camera-name", default="camera", help="camera_name written to the YAML (one folder)")
    p.add_argument("--output", "-o", type=Path, help="camera YAML to write (one folder; required then)")
    p.add_argument("--report", type=Path, help="JSON report to write (input of camcal report)")
    add_params_arguments(p)
    g = p.add_argument_group("solver")
    g.add_argument("--robust-loss", choices=["none", "huber", "cauchy"], help="per-point loss (default: params)")
    g.add_argument("--robust-scale-px", type=float, help="scale of the robust loss, pixels (default: params)")
    g.add_argument(
        "--outlier-k-sigma",
        type=float,
        help="reject corners beyond k x the robust noise; 0 turns it off (default: params, 5; for a rig: off)",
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
    add_pose_arguments(p)
    add_rig_arguments(p, output_dir_required=False, outlier_option=False)
    p.set_defaults(func=run)


def add_pose_arguments(parser: argparse.ArgumentParser) -> None:
    """Known-pose options: a table of robot poses, one per image (issue 13)."""
    from ..core.pose_table import QUATERNION_ORDERS, UNITS

    g = parser.add_argument_group("robot poses (one folder)")
    g.add_argument(
        "--poses",
        type=Path,
        metavar="FILE",
        help="YAML/JSON/CSV table: image file name -> T_world_tracked (x y z qx qy qz qw, or a 4x4 matrix)",
    )
    g.add_argument(
        "--camera-mount",
        choices=["static", "tracked"],
        help="static (default): camera fixed, target on the tracked frame (eye-to-hand); "
        "tracked: camera on the tracked frame, target fixed in the world (eye-in-hand)",
    )
    g.add_argument("--pose-units", choices=list(UNITS), help="translation unit of the table if it does not say")
    g.add_argument(
        "--quaternion-order", choices=list(QUATERNION_ORDERS), help="quaternion order of the table if it does not say"
    )
    g.add_argument(
        "--estimate-target-offset",
        action="store_true",
        help="static mount: estimate T_tracked_target (the board is not at the tracked frame's origin); "
        "the tracked mount always estimates T_world_target",
    )
    g.add_argument(
        "--skip-pose-check",
        action="store_true",
        help="solve even if checking the poses against the images found a problem",
    )


def config_from_args(args: argparse.Namespace):
    """The session config: the params file with this command's overrides (planar, stills).

    One camera and a rig read it alike, so every ``target.*`` option (the
    pattern, its size, ``target.search_max_side``) and every gate
    (``--max-baseline-std-mm`` over ``gates.max_baseline_std_mm``) means the
    same in both. The session runs in planar mode even with ``--poses``: it
    detects and checks the views; the poses come from the table, not a topic,
    and the known-pose solve (which needs the camera mount) is made by
    :func:`_solve_known_poses`.

    Returns
    -------
    (SessionConfig, Path or None)
        The validated config and the params file read (None: built-in defaults).

    Raises
    ------
    ConfigurationError, FileFormatError
        Listing every problem of the file and the options.
    """
    from .calibrate_bag import default_params_path, load_parameters

    overrides = {
        "mode": "planar",
        "camera_name": getattr(args, "camera_name", None) or "camera",
        "target.pattern": args.pattern,
        "target.cols": args.cols,
        "target.rows": args.rows,
        "target.square_size": args.square_size,
        # a folder of stills: no stillness rule, no near-duplicate rule (every image is
        # its own view, as OpenCV takes them)
        "selection.motion_window_s": 0.0,
        "selection.min_view_difference": 0.0,
    }
    for key in ("marker_size", "dictionary", "legacy_pattern", "search_max_side"):
        if getattr(args, key, None) is not None:
            overrides[f"target.{key}"] = getattr(args, key)
    if getattr(args, "max_baseline_std_mm", None) is not None:
        overrides["gates.max_baseline_std_mm"] = args.max_baseline_std_mm
    for key in ("model", "robust_loss", "robust_scale_px", "outlier_k_sigma"):
        if getattr(args, key, None) is not None:
            overrides[key] = getattr(args, key)
    if args.fix is not None:
        overrides["fix"] = list(parse_fix(args.fix))
    given = getattr(args, "params", None)
    params_path = given if given is not None else default_params_path()
    config, _ = load_parameters(params_path, overrides, getattr(args, "node_name", "camcal"))
    return config, params_path


def _given(args: argparse.Namespace, defaults: dict) -> list[str]:
    """The options of ``defaults`` set to something else, as ``--flag`` names."""
    return ["--" + k.replace("_", "-") for k, d in defaults.items() if getattr(args, k, d) != d]


def run(args: argparse.Namespace) -> int:
    """One folder: a single camera (planar, or known poses with ``--poses``); two or more: a rig."""
    from ..core.errors import ConfigurationError

    directories = list(args.directory) if isinstance(args.directory, (list, tuple)) else [args.directory]
    if len(directories) >= 2:
        ignored = _given(args, _SINGLE_CAMERA_OPTIONS)
        if ignored:
            hint = " (a rig with robot poses is not supported from folders yet)" if args.poses is not None else ""
            raise ConfigurationError(
                f"{', '.join(ignored)} appl{'ies' if len(ignored) == 1 else 'y'} to one folder, but "
                f"{len(directories)} folders make a rig{hint}; remove {'it' if len(ignored) == 1 else 'them'} "
                "(a rig writes --output-dir OUT/<camera_name>.yaml)"
            )
        from .calibrate_rig import run_rig

        args.directory = directories
        return run_rig(args)
    ignored = _given(args, _RIG_OPTIONS)
    if ignored:
        raise ConfigurationError(
            f"{', '.join(ignored)} appl{'ies' if len(ignored) == 1 else 'y'} to a rig (two or more folders); "
            "one folder writes one camera YAML: use --output FILE (and --camera-name)"
        )
    if args.output is None:
        raise ConfigurationError("one folder calibrates one camera: pass --output FILE (the camera YAML to write)")
    if args.poses is None:
        for flag in ("camera_mount", "pose_units", "quaternion_order", "estimate_target_offset", "skip_pose_check"):
            if getattr(args, flag):
                raise ConfigurationError(f"--{flag.replace('_', '-')} needs --poses FILE (robot poses per image)")
    return run_single(args, directories[0])


def run_single(args: argparse.Namespace, directory: Path) -> int:
    """One camera from the images of ``directory`` (planar, or with ``args.poses`` known-pose)."""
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
    if not directory.is_dir():
        raise InvalidInputError(f"{directory} is not a directory of images")
    config, params_path = config_from_args(args)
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
    poses = _poses_for_files(args, files) if args.poses is not None else None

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
        # what the images said besides "not found" (e.g. a ChArUco board in the other layout)
        said = sorted({r["reason"] for r in rejected} - {"the target was not found in the image"})
        raise InsufficientDataError(
            f"the target was not found in any of {len(files)} images; check --pattern/--cols/--rows "
            "(inner corners, not squares)" + "".join(f"; {reason}" for reason in said[:3])
        )
    pose_check = None
    if poses is None:
        solved = session.solve(estimate_board_warp=bool(args.board_warp), max_iterations=args.max_iterations)
        result, views = solved.result, solved.views
        for view, reason in solved.rejected_views:
            rejected.append({"image": by_stamp.get(view.stamp_ns, "?"), "reason": f"left out by the solver: {reason}"})
    else:
        result, views, pose_check = _solve_known_poses(args, session, by_stamp, poses)
        for index, reason in result.views_rejected:
            rejected.append(
                {"image": by_stamp.get(views[int(index)].stamp_ns, "?"), "reason": f"left out by the solver: {reason}"}
            )
    names = [by_stamp.get(v.stamp_ns, "") for v in views]
    rejected.sort(key=lambda r: natural_key(r["image"]))
    used = [names[i] for i in result.views_used]
    print(summarize(result, used, rejected, names))
    if pose_check is not None:
        print(_transforms_text(result))
        print(_pose_check_text(pose_check, names))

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
        source = {"kind": "images", "directory": str(directory), "images": len(files)}
        if poses is not None:
            source.update(_pose_source(args, poses))
        report = build_report(
            result,
            views=views,
            view_names=names,
            source=source,
            config=config.to_params(),
            extra_views={"used": used, "rejected": rejected},
        )
        if pose_check is not None:
            report["pose_check"] = _pose_check_dict(pose_check, names, skipped=bool(args.skip_pose_check))
    write_camera_yaml(args.output, calibration)
    if report is not None:
        atomic_write(args.report, dumps(report))
    print(summary_line(result))
    print(f"wrote {args.output}" + (f" and {args.report}" if args.report else ""))
    if not result.success:
        print("camcal calibrate-images: warning: the solver did not converge (--allow-not-converged)", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- known poses


@dataclass(frozen=True)
class _Poses:
    """The table (:class:`~camcal_ros.core.pose_table.PoseTable`) and, per image file
    name, its ``T_world_tracked`` ((4, 4) ndarray, metres)."""

    table: Any
    by_name: dict[str, Any]


def _poses_for_files(args: argparse.Namespace, files: list[Path]) -> _Poses:
    """Read ``--poses`` and find every image's pose; a missing one is named (before any detection).

    Raises
    ------
    PoseTableError
        Unreadable table, bad rows, or images without a pose.
    """
    from ..core.pose_table import PoseTableError, read_pose_table

    table = read_pose_table(args.poses, units=args.pose_units, quaternion_order=args.quaternion_order)
    by_name = {}
    missing = []
    for path in files:
        pose = table.pose_for(path.name)
        if pose is None:
            missing.append(path.name)
        else:
            by_name[path.name] = pose
    if missing:
        listed = ", ".join(missing[:10]) + (f" and {len(missing) - 10} more" if len(missing) > 10 else "")
        raise PoseTableError(
            table.file,
            [
                f"has no pose for {len(missing)} of the {len(files)} images ({listed}); every image needs one: "
                "add the rows, or move those images out of the folder"
            ],
        )
    return _Poses(table, by_name)


def _pose_source(args: argparse.Namespace, poses: _Poses) -> dict:
    t = poses.table
    return {
        "poses": str(t.file),
        "camera_mount": args.camera_mount or "static",
        "pose_units": t.units,
        "quaternion_order": t.quaternion_order,
        "assumed": list(t.assumed),
    }


def _solve_known_poses(args: argparse.Namespace, session, by_stamp: dict[int, str], poses: _Poses):
    """Check the poses against the session's views, then :func:`calibrate_known_poses`.

    Returns
    -------
    result : CalibrationResult
        ``T_camera_world``/``T_tracked_target`` (static mount) or
        ``T_camera_tracked``/``T_world_target`` (tracked mount).
    views : tuple of View
        The solver's views (with their ``T_world_tracked``), solver order.
    pose_check : PoseCheckReport

    Raises
    ------
    CalibrationError
        The check found a problem (unless ``--skip-pose-check``), or the solve failed.
    """
    import dataclasses

    import numpy as np

    from ..core.calibrate import calibrate_known_poses
    from ..core.errors import CalibrationError
    from ..core.pose_checks import check_poses_against_views
    from ..core.session import pose_noise_warnings

    mount = args.camera_mount or "static"
    tracked = mount == "tracked"
    views = tuple(
        dataclasses.replace(v, T_world_tracked=np.asarray(poses.by_name[by_stamp[v.stamp_ns]], dtype=float))
        for v in session.observations().views
        if v.stamp_ns in by_stamp
    )
    names = [by_stamp[v.stamp_ns] for v in views]
    sizes = {tuple(v.image_size) for v in views}
    if len(sizes) != 1:
        raise CalibrationError(
            f"the images have several sizes ({', '.join(f'{w}x{h}' for w, h in sorted(sizes))}); one camera, "
            "one size: move the others out of the folder"
        )
    image_size = next(iter(sizes))
    object_points = [v.object_points for v in views]
    image_points = [v.image_points for v in views]
    X = np.array([v.T_world_tracked for v in views])
    # eye-in-hand: the board's place in the world is never known in advance, so always estimated
    estimate_offset = tracked or bool(args.estimate_target_offset)
    check = check_poses_against_views(
        X,
        object_points,
        image_points,
        image_size,
        camera_mount=mount,
        square_size_m=args.square_size,
        estimate_target_offset=estimate_offset,
    )
    if not check.ok and not args.skip_pose_check:
        raise CalibrationError(
            "the robot poses do not fit the images: "
            + "; ".join(_finding_text(f, names) for f in check.findings)
            + ". Nothing written; fix the poses (or the options named), or pass --skip-pose-check to solve anyway"
        )
    cfg = session.config
    options = {**cfg.solver_options, **cfg.pose_noise_options}
    try:
        result = calibrate_known_poses(
            object_points,
            image_points,
            list(X),
            image_size,
            model=cfg.model,
            fix=cfg.fix,
            camera_on_tracked=tracked,
            estimate_target_offset=estimate_offset,
            estimate_board_warp=bool(args.board_warp),
            max_iterations=args.max_iterations,
            **options,
        )
    except CalibrationError:
        raise
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise CalibrationError(f"calibration failed: {type(exc).__name__}: {exc}") from exc
    # the session's rule: pose noise far above the tracker's spec is a model error hiding (printed as "model check")
    spec = pose_noise_warnings(result, cfg.pose_noise_expected_m, cfg.pose_noise_expected_deg)
    if spec:
        diagnostics = dict(result.model_diagnostics or {})
        diagnostics["advice"] = [*diagnostics.get("advice", []), *spec]
        result = dataclasses.replace(result, model_diagnostics=diagnostics)
    return result, views, check


def _finding_text(finding, names: list[str]) -> str:
    """A pose-check finding for the command line: its message, the images it names, the flags that fix it."""
    text = finding.message
    if finding.views:
        text += " (images: " + ", ".join(names[v] for v in finding.views if 0 <= v < len(names)) + ")"
    flags = [_CLI_FIXES[f] for f in finding.fixes if f in _CLI_FIXES]
    if finding.code.value in _CLI_FIXES:
        flags.append(_CLI_FIXES[finding.code.value])
    if flags:
        text += ". On the command line: " + "; ".join(flags)
    return text


def _transforms_text(result) -> str:
    """The estimated transforms of a known-pose result, each component with its 1σ (the larger of
    formal and cross-validated, what the gates judge): translation in m ± mm, rotation vector in
    deg (left update about the destination frame's axes, the solver's parameters); for a wrist
    camera also ``T_tracked_camera`` as a URDF joint (xyz m, rpy rad), and the pose noise."""
    import math

    import numpy as np

    from ..core.transforms import invert_transform, matrix_to_rodrigues

    def sigma(name: str) -> float:
        values = (result.std.get(name), result.std_cross_validation.get(name))
        return max((float(v) for v in values if v is not None), default=math.nan)

    lines = []
    for name in ("T_camera_world", "T_tracked_target", "T_camera_tracked", "T_world_target"):
        T = getattr(result, name, None)
        if T is None:
            continue
        if f"{name}.tx" not in result.std:
            lines.append(f"{name}: held as given (not estimated)")
            continue
        t, r = np.asarray(T)[:3, 3], np.degrees(matrix_to_rodrigues(np.asarray(T)[:3, :3]))
        ts = [1e3 * sigma(f"{name}.t{c}") for c in "xyz"]
        rs = [math.degrees(sigma(f"{name}.r{c}")) for c in "xyz"]
        lines.append(
            f"{name}: t = ({', '.join(f'{v:+.4f}' for v in t)}) m ± ({', '.join(f'{v:.2f}' for v in ts)}) mm, "
            f"rotation vector ({', '.join(f'{v:+.3f}' for v in r)}) deg ± ({', '.join(f'{v:.3f}' for v in rs)}) deg"
        )
    if result.T_camera_tracked is not None:
        from scipy.spatial.transform import Rotation

        T = invert_transform(np.asarray(result.T_camera_tracked))
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")  # URDF rpy: fixed-axis roll, pitch, yaw
        lines.append(
            'T_tracked_camera as a URDF joint: <origin xyz="'
            + " ".join(f"{v:.6f}" for v in T[:3, 3])
            + '" rpy="'
            + " ".join(f"{v:.6f}" for v in rpy)
            + '"/>'
        )
    if getattr(result, "pose_noise", "") in ("auto", "fixed"):
        lines.append(
            f"tracked-pose noise ({'estimated' if result.pose_noise == 'auto' else 'as configured'}): "
            f"{1e3 * result.pose_sigma_m:.3g} mm, {math.degrees(result.pose_sigma_rad):.3g} deg per axis; σ includes it"
        )
    return "\n".join(lines)


def _pose_check_text(check, names: list[str]) -> str:
    if check.ok:
        text = "pose check: the robot poses agree with the images"
    else:
        text = "pose check (skipped by --skip-pose-check): " + "; ".join(
            _finding_text(f, names) for f in check.findings
        )
    if check.square_size_m is not None and check.square_size_std_m is not None:
        text += (
            f"\nboard square size from the metric poses: {1e3 * check.square_size_m:.3f} "
            f"± {1e3 * check.square_size_std_m:.3f} mm"
        )
    return text


def _pose_check_dict(check, names: list[str], skipped: bool) -> dict:
    return {
        "ok": check.ok,
        "skipped": skipped and not check.ok,
        "findings": [
            {
                "code": f.code.value,
                "message": f.message,
                "images": [names[v] for v in f.views if 0 <= v < len(names)],
                "fixes": list(f.fixes),
            }
            for f in check.findings
        ],
        "square_size_m": check.square_size_m,
        "square_size_std_m": check.square_size_std_m,
    }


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
