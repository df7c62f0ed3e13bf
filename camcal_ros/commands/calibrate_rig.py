"""``camcal calibrate-rig DIR DIR [DIR ...]``: calibrate a camera rig from one folder of images per camera.

The images of different folders are paired into rig views (one capture instant):

* ``number``: by the last number in each file name (``left07.png`` with
  ``right07.png``); a frame missing from one folder is a view that camera did
  not see;
* ``order``: by position in the natural sort of the file names (``img2`` before
  ``img10``); every folder must hold the same number of images;
* ``auto`` (default): ``number`` when every file name carries a number, unique
  within its folder, and all folders hold the same numbers (then both rules
  agree); ``order`` when the names carry no usable numbers and the counts
  agree. Anything else is ambiguous and refused, naming the rule to choose.

Writes ``OUT/<camera_name>.yaml`` per camera (camera_calibration_parsers
format); with exactly two cameras these are a rectified stereo pair as
``stereo_image_proc`` expects (``rectification_matrix`` R_i,
``projection_matrix`` P_i with ``P_1[0, 3] = -f' B``). ``--report`` writes a
JSON with every camera, every camera-to-camera transform and its uncertainty.

:func:`run_rig` is what ``calibrate-images`` calls when it is given two or more
folders; it takes the same namespace.
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path

from .calibrate_images import (
    IMAGE_SUFFIXES,
    add_model_arguments,
    add_params_arguments,
    add_target_arguments,
    config_from_args,
)

PAIRING_RULES = ("auto", "number", "order")
_NUMBER = re.compile(r"(\d+)")


def natural_key(name: str) -> list:
    """Sort key that orders embedded numbers by value (``img2`` before ``img10``)."""
    return [int(part) if part.isdigit() else part.lower() for part in _NUMBER.split(name)]


def _frame_number(path: Path) -> int | None:
    numbers = _NUMBER.findall(path.stem)
    return int(numbers[-1]) if numbers else None


@dataclass(frozen=True)
class Pairing:
    """How the folders' images were paired into rig views.

    rule : ``"number"`` or ``"order"``; views : list of rig views, each a tuple
    with one ``Path`` or None per camera; reason : one sentence for the report.
    """

    rule: str
    views: list[tuple[Path | None, ...]]
    reason: str


def pair_images(folders: list[list[Path]], rule: str = "auto") -> Pairing:
    """Pair the images of several folders into rig views (module docstring).

    Raises
    ------
    InvalidInputError
        Ambiguous or impossible pairing; the message says which ``--pairing`` to pass.
    """
    from ..core.errors import InvalidInputError

    if rule not in PAIRING_RULES:
        raise InvalidInputError(f"pairing must be one of {PAIRING_RULES}, got {rule!r}")
    folders = [sorted(files, key=lambda p: natural_key(p.name)) for files in folders]
    counts = [len(f) for f in folders]
    numbers = [[_frame_number(p) for p in files] for files in folders]
    numbered = all(n is not None for ns in numbers for n in ns) and all(len(set(ns)) == len(ns) for ns in numbers)
    same_numbers = numbered and all(set(ns) == set(numbers[0]) for ns in numbers)
    if rule == "auto":
        if same_numbers:
            rule, reason = "number", "every file name carries a frame number and all folders hold the same numbers"
        elif not numbered and len(set(counts)) == 1:
            rule, reason = "order", "the file names carry no unique frame numbers; paired by natural-sort order"
        else:
            detail = (
                f"the folders hold different frame numbers (counts {counts})"
                if numbered
                else f"the folders hold {counts} images and their names carry no unique frame numbers"
            )
            raise InvalidInputError(
                f"cannot tell which images belong together: {detail}; pass --pairing number (pair by the number "
                "in the name; missing frames are views a camera did not see) or --pairing order (by position "
                "in natural sort; needs equal counts), or fix the folders"
            )
    else:
        reason = f"--pairing {rule}"
    if rule == "order":
        if len(set(counts)) != 1:
            raise InvalidInputError(
                f"--pairing order needs the same number of images in every folder, got {counts}; "
                "remove the unpaired images or use --pairing number"
            )
        return Pairing("order", [tuple(v) for v in zip(*folders)], reason)
    if not numbered:
        bad = next(p for files, ns in zip(folders, numbers) for p, n in zip(files, ns) if n is None or ns.count(n) > 1)
        raise InvalidInputError(
            f"--pairing number needs one unique number in every file name; {bad} has none or shares it"
        )
    by_number = [dict(zip(ns, files)) for ns, files in zip(numbers, folders)]
    union = sorted({n for ns in numbers for n in ns if n is not None})
    return Pairing("number", [tuple(d.get(n) for d in by_number) for n in union], reason)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate-rig",
        help="calibrate a camera rig from one folder of images per camera (alias of calibrate-images DIR DIR ...)",
        description="Detect the target in every folder's images, pair them into rig views and calibrate all "
        "cameras and their relative poses jointly (two cameras: a rectified stereo pair).",
    )
    p.add_argument("directories", type=Path, nargs="+", metavar="DIR", help="one folder of images per camera")
    add_target_arguments(p)
    add_model_arguments(p)
    add_rig_arguments(p)
    add_params_arguments(p)
    p.add_argument("--report", type=Path, help="JSON report to write")
    p.set_defaults(func=run_rig)


def add_rig_arguments(
    parser: argparse.ArgumentParser, output_dir_required: bool = True, outlier_option: bool = True
) -> None:
    """The rig options. ``calibrate-images`` adds them with ``output_dir_required=False``
    (its single-camera ``--output`` stays) and ``outlier_option=False`` (it has its own
    ``--outlier-k-sigma``, same destination, default None = off for a rig) and hands two
    or more folders to :func:`run_rig`, which then refuses a missing ``--output-dir``."""
    g = parser.add_argument_group("rig (two or more folders)")
    g.add_argument("--camera-names", help="comma-separated camera names, one per folder (default: the folder names)")
    g.add_argument(
        "--output-dir", type=Path, required=output_dir_required, help="writes OUT/<camera_name>.yaml per camera"
    )
    g.add_argument("--pairing", choices=PAIRING_RULES, default="auto", help="how images of the folders are paired")
    g.add_argument(
        "--rectify-alpha",
        type=float,
        default=0.0,
        help="stereo rectification scaling: 0 only valid pixels (default), 1 every source pixel",
    )
    if outlier_option:
        g.add_argument(
            "--outlier-k-sigma",
            type=float,
            default=None,
            help="reject corners beyond k times the robust noise estimate (4 flags 0.03 %% of good corners); "
            "default off",
        )
    g.add_argument(
        "--known-camera",
        action="append",
        default=[],
        metavar="NAME=YAML",
        help="a camera already calibrated: its intrinsics and distortion from this camera YAML are held fixed and "
        "only its pose in the rig is solved (repeatable)",
    )
    g.add_argument(
        "--max-baseline-std-mm",
        type=float,
        default=None,
        help="gate: refuse the rig if a baseline's 1-sigma (formal or cross-validated, the larger) exceeds this, "
        "mm; 0: off (default: gates.max_baseline_std_mm of the params file)",
    )


def _camera_names(args: argparse.Namespace, directories: list[Path]) -> list[str]:
    from ..core.camera_yaml import sanitize_camera_name
    from ..core.errors import ConfigurationError

    if args.camera_names:
        names = [n.strip() for n in args.camera_names.split(",")]
        if len(names) != len(directories):
            raise ConfigurationError(f"--camera-names lists {len(names)} names for {len(directories)} folders")
    else:
        names = [d.resolve().name for d in directories]
    cleaned = [sanitize_camera_name(n) for n in names]
    if len(set(cleaned)) != len(cleaned):
        raise ConfigurationError(f"camera names must be distinct, got {cleaned}; pass --camera-names")
    return cleaned


def known_cameras_from_args(specs: list[str], names: list[str]) -> dict:
    """``--known-camera NAME=YAML`` -> ``{camera index: (Intrinsics, Distortion)}`` for the rig solvers,
    checked (name among the cameras, file readable) before any image is read."""
    from ..core.camera_yaml import read_camera_yaml
    from ..core.errors import CalibrationError, ConfigurationError

    known: dict = {}
    for spec in specs or ():
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ConfigurationError(f"--known-camera {spec!r}: expected NAME=camera.yaml")
        if name not in names:
            raise ConfigurationError(f"--known-camera {spec!r}: no camera {name!r} in this rig (cameras: {names})")
        try:
            calibration = read_camera_yaml(path)
        except (OSError, CalibrationError) as exc:
            raise ConfigurationError(f"--known-camera {spec!r}: {exc}") from None
        known[names.index(name)] = (calibration.intrinsics, calibration.distortion)
    return known


def detect_rig_views(pairing: Pairing, target, names: list[str], detect_options: dict | None = None):
    """Detect the target in every paired image.

    ``detect_options`` are keyword arguments of :func:`camcal_ros.core.detection.detect`
    (``TargetConfig.detect_options``: ``search_max_side``), as the single-camera session uses.

    Returns
    -------
    object_points, image_points : ``[camera][view]`` lists of arrays or None
    image_sizes : list of (width, height) per camera
    rejected : list of {"camera", "image", "reason"}
    """
    import cv2

    from ..core import detect
    from ..core.errors import InsufficientDataError
    from ._console import Progress

    K = len(names)
    obj: list[list] = [[] for _ in range(K)]
    img: list[list] = [[] for _ in range(K)]
    sizes: list = [None] * K
    rejected = []
    with Progress(len(pairing.views) * K, "detecting") as bar:
        for view in pairing.views:
            for k, path in enumerate(view):
                found = None
                if path is not None:
                    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                    if image is None:
                        rejected.append({"camera": names[k], "image": path.name, "reason": "unreadable image file"})
                    else:
                        size = (image.shape[1], image.shape[0])
                        sizes[k] = sizes[k] or size
                        if size != sizes[k]:
                            rejected.append(
                                {
                                    "camera": names[k],
                                    "image": path.name,
                                    "reason": f"size {size} differs from {sizes[k]}",
                                }
                            )
                        else:
                            found = detect(image, target, **(detect_options or {}))
                            if found is None:
                                rejected.append(
                                    {"camera": names[k], "image": path.name, "reason": "target not detected"}
                                )
                obj[k].append(found.object_points if found is not None else None)
                img[k].append(found.image_points if found is not None else None)
                bar.update()
    for k in range(K):
        if sizes[k] is None or all(o is None for o in obj[k]):
            raise InsufficientDataError(
                f"the target was not found in any image of camera {names[k]!r}; check --pattern/--cols/--rows"
            )
    return obj, img, sizes, rejected


def run_rig(args: argparse.Namespace) -> int:
    from ..core import target_from_config
    from ..core.camera_yaml import write_camera_yaml
    from ..core.errors import CalibrationError, InsufficientDataError, InvalidInputError
    from ..core.fileio import atomic_write
    from ..core.rig import calibrate_rig_planar, rig_gate_failures

    # calibrate-images names its positional folders "directory"
    folders = getattr(args, "directories", None) or getattr(args, "directory", None) or []
    directories: list[Path] = [Path(d) for d in (folders if isinstance(folders, (list, tuple)) else [folders])]
    if len(directories) < 2:
        raise InvalidInputError("a rig needs at least two folders of images, one per camera")
    if getattr(args, "output_dir", None) is None:
        raise InvalidInputError("a rig writes one YAML per camera: pass --output-dir OUT (not --output)")
    files = []
    for d in directories:
        if not d.is_dir():
            raise InvalidInputError(f"{d} is not a directory of images")
        found = [p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        if not found:
            raise InsufficientDataError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {d}")
        files.append(found)
    names = _camera_names(args, directories)
    known_cameras = known_cameras_from_args(getattr(args, "known_camera", []), names)
    # the single camera's config (params file + options): target.*, model, fix and gates mean the same
    config, params_path = config_from_args(args)
    max_baseline_std_mm = config.gates.max_baseline_std_mm
    pairing = pair_images(files, args.pairing)
    target = target_from_config(config.target.to_dict())
    obj, img, sizes, rejected = detect_rig_views(pairing, target, names, config.target.detect_options)
    result = calibrate_rig_planar(
        obj,
        img,
        sizes,
        camera_names=names,
        model=config.model,
        fix=config.fix,
        known_cameras=known_cameras or None,
        outlier_k_sigma=getattr(args, "outlier_k_sigma", None) or None,  # 0: off, as for one camera
    )

    calibrations, rectification, row_rms, notes = rig_calibrations(result, sizes, args.rectify_alpha, obj, img)
    failed = rig_gate_failures(result, max_baseline_std_mm)
    print(summarize_rig(result, pairing, rejected, row_rms))
    for note in notes:
        print(note)
    if failed:
        # as a single camera's gates: the figures are printed, nothing is written
        kept = ", ".join(str(p) for p in (args.output_dir, args.report) if p is not None)
        raise CalibrationError(
            f"rig rejected by gate{'s' if len(failed) > 1 else ''}: "
            + "; ".join(failed)
            + f". Nothing written ({kept} left as they were); relax the gate (--max-baseline-std-mm, or "
            f"gates.max_baseline_std_mm in {params_path if params_path is not None else 'the params file'}) "
            "or add images"
        )

    args.output_dir.mkdir(parents=True, exist_ok=True)
    if args.report:
        report = result.to_dict()
        report["pairing"] = {
            "rule": pairing.rule,
            "reason": pairing.reason,
            "views": [[p.name if p is not None else None for p in v] for v in pairing.views],
        }
        report["images_directories"] = dict(zip(names, (str(d) for d in directories)))
        report["rejected"] = rejected
        report["gates"] = {"max_baseline_std_mm": max_baseline_std_mm, "failed": failed}
        report["notes"] = notes
        if rectification is not None:
            report["stereo"] = stereo_report(rectification, names, row_rms)
        atomic_write(args.report, json.dumps(report, indent=1))
    written = [write_camera_yaml(args.output_dir / f"{c.camera_name}.yaml", c) for c in calibrations]
    print("wrote " + ", ".join(str(p) for p in written) + (f" and {args.report}" if args.report else ""))
    return 0


#: Two cameras whose optical axes differ by more than this (degrees) are not rectified as a
#: stereo pair: they share no view (a back-to-back pair), and stereoRectify would turn them 90 degrees.
MAX_STEREO_AXES_DEG = 90.0


def stereo_report(rectification, names, row_rms: float | None) -> dict:
    """The report's ``stereo`` entry: alpha, baseline (m), R_i and P_i per camera name, row RMS (px)."""
    return {
        "rectify_alpha": rectification.alpha,
        "baseline_m": rectification.baseline_m,
        "R": dict(zip(names, (rectification.R0.tolist(), rectification.R1.tolist()))),
        "P": dict(zip(names, (rectification.P0.tolist(), rectification.P1.tolist()))),
        "rectified_row_rms_px": row_rms,
    }


def rig_calibrations(result, sizes, rectify_alpha: float, object_points, image_points):
    """What a rig writes per camera: its :class:`CameraCalibration` (a rectified stereo pair for two
    cameras of one image size: R_i, P_i with ``P_1[0, 3] = -f' B``), the rectification (or None),
    the RMS of the rectified row differences of the corners both saw (px, or None) and notes.

    One rule for :func:`run_rig` (image folders), ``camcal calibrate --image-topics`` and the
    node's rig mode; it leaves a back-to-back pair (known-pose rigs, :data:`MAX_STEREO_AXES_DEG`)
    monocular.

    ``object_points`` / ``image_points`` are ``calibrate_rig_planar``'s ``[camera][view]`` lists
    (None where unseen); known-pose rigs pass each camera's own lists (rows then compare only
    where the lists pair up, so pass None to skip the row check).
    """
    import numpy as np

    from ..core.camera_yaml import CameraCalibration
    from ..core.stereo import rectified_row_errors, stereo_rectify

    names = list(result.camera_names)
    calibrations = [CameraCalibration.from_result(c, camera_name=n) for c, n in zip(result.cameras, names)]
    rectification = None
    row_rms = None
    notes = []
    if len(names) == 2 and sizes[0] != sizes[1]:
        # stereo_image_proc (and cv2.stereoRectify) need one image size for the pair
        notes.append(
            f"not rectified as a stereo pair: the images are {sizes[0][0]}x{sizes[0][1]} and {sizes[1][0]}x{sizes[1][1]}; "
            "the YAMLs are monocular (R = I)"
        )
    axes_deg = 0.0
    if len(names) == 2:
        # angle between the two optical axes: a back-to-back pair has no common view to rectify
        axes_deg = float(np.degrees(np.arccos(np.clip(result.T_cam0_camk[1][2, 2], -1.0, 1.0))))
        if axes_deg > MAX_STEREO_AXES_DEG:
            notes.append(
                f"not rectified as a stereo pair: the optical axes are {axes_deg:.0f} degrees apart "
                f"(more than {MAX_STEREO_AXES_DEG:g}); the YAMLs are monocular (R = I)"
            )
    if len(names) == 2 and sizes[0] == sizes[1] and axes_deg <= MAX_STEREO_AXES_DEG:
        c0, c1 = result.cameras
        rectification = stereo_rectify(
            c0.intrinsics,
            c0.distortion,
            c1.intrinsics,
            c1.distortion,
            sizes[0],
            result.T_cam0_camk[1],
            rectify_alpha,
        )
        calibrations = [
            CameraCalibration(sizes[0], names[0], c0.intrinsics.K, c0.distortion, rectification.R0, rectification.P0),
            CameraCalibration(sizes[1], names[1], c1.intrinsics.K, c1.distortion, rectification.R1, rectification.P1),
        ]
        if object_points is not None:
            rows = rectified_row_errors(
                rectification, c0.intrinsics, c0.distortion, c1.intrinsics, c1.distortion, object_points, image_points
            )
            row_rms = float((rows**2).mean() ** 0.5) if len(rows) else None
    return calibrations, rectification, row_rms, notes


def summarize_rig(result, pairing: Pairing, rejected: list[dict], row_rms: float | None) -> str:
    """Per-camera intrinsics, every camera-to-camera transform with its sigmas, RMS."""
    import numpy as np

    from ._console import format_table

    rows = []
    for name, cam, rms in zip(result.camera_names, result.cameras, result.rms_px_per_camera):
        i = cam.intrinsics
        rows.append(
            [name, f"{i.fx:.2f}", f"{i.fy:.2f}", f"{i.cx:.2f}", f"{i.cy:.2f}", f"{rms:.4f}", len(cam.views_used)]
        )
    text = format_table(rows, ["camera", "fx", "fy", "cx", "cy", "RMS px", "views"])
    rows = []
    for tr in result.transforms:
        t = 1e3 * tr.T_parent_child[:3, 3]
        std, cv = tr.std, tr.cross_validated_std
        rows.append(
            [
                f"{tr.parent} -> {tr.child}",
                f"({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f})",
                f"{np.linalg.norm(t):.3f}",
                f"{std.baseline_mm:.3f}",
                "-" if cv is None else f"{cv.baseline_mm:.3f}",
                f"{std.angle_deg:.3f}",
                "-" if cv is None else f"{cv.angle_deg:.3f}",
            ]
        )
    text += "\n" + format_table(
        rows, ["transform", "t mm", "baseline mm", "σ mm", "σ_cv mm", "σ rot deg", "σ_cv rot deg"]
    )
    text += f"\nimages paired by {pairing.rule} ({pairing.reason}); {len(pairing.views)} rig views"
    text += f"\nRMS reprojection error {result.rms_px:.4f} px (per 2-D point, all cameras)"
    if row_rms is not None:
        text += f"\nrectified rows agree to {row_rms:.3f} px RMS"
    for r in rejected:
        text += f"\n  rejected {r['camera']}/{r['image']}: {r['reason']}"
    return text
