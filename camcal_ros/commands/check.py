"""``camcal check BAG --calibration camera.yaml``: is the deployed calibration still good?

The recording is fed through the same :class:`~camcal_ros.core.session.CalibrationSession`
as ``camcal calibrate`` (:func:`camcal_ros.commands.calibrate_bag.feed_recording`,
the node's parameters), and the views it accepts are scored against the
deployed calibration by :func:`camcal_ros.core.drift_check.check_drift`.

Inputs: the camera YAML in use (intrinsics, distortion) and, with
``--extrinsic``, the JSON report ``camcal calibrate --report`` wrote with it:
the extrinsic, the covariance, the noise estimate and its degrees of freedom
(keys listed in :meth:`DeployedCalibration.from_report`). Without the report
only the intrinsics are checked, against ``--sigma-px``, the calibration taken
as exact.

Exit status: 0 consistent, 3 drift detected, 1 cannot tell (no target seen,
too few views) or an input error, with the reason on stderr. Several
recordings (paths, globs, fsspec URLs) run as a fleet (:mod:`camcal_ros.fleet`):
the exit status is then the worst of theirs (an error counts as 1).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Exit status per verdict (the issue's fixed names).
EXIT_CONSISTENT = 0
EXIT_CANNOT_TELL = 1
EXIT_DRIFT = 3

#: DeployedCalibration modes -> the session's ``mode`` parameter.
_SESSION_MODE = {"planar": "planar", "known_poses": "known_pose", "camera_on_tracked": "known_pose"}
#: the session's camera_mount for each deployed mode (a wrist camera rides on the tracked frame)
_CAMERA_MOUNT = {"planar": "static", "known_poses": "static", "camera_on_tracked": "tracked"}


@dataclass(frozen=True)
class CheckSpec:
    """Everything a check of one recording needs besides the recording (picklable for workers).

    Attributes
    ----------
    calibration : str
        Camera YAML in use.
    extrinsic : str or None
        JSON report of that calibration (``camcal calibrate --report``).
    params : str or None
        ROS 2 params file (None: the package's ``config/camcal.yaml``).
    node_name : str
    overrides : dict
        Session parameters from the command line (topics, ...).
    alpha : float or None
        Family-wise false-alarm level; None: the params' ``check.alpha`` (what the node's ``~/check`` uses).
    min_views : int or None
        None: the params' ``check.min_views``.
    mode : str or None
        ``"planar"``: check the intrinsics only; None: the calibration's mode.
    sigma_px : float or None
        Pixel noise when there is no report.
    """

    calibration: str
    extrinsic: str | None = None
    params: str | None = None
    node_name: str = "camcal"
    overrides: dict = field(default_factory=dict)
    alpha: float | None = None
    min_views: int | None = None
    mode: str | None = None
    sigma_px: float | None = None


@dataclass(frozen=True)
class CheckOutcome:
    """A checked recording: the result and what was read."""

    recording: str
    camera: str
    result: Any  # DriftCheckResult
    frames: dict

    @property
    def exit_code(self) -> int:
        return exit_code(self.result)

    def to_dict(self) -> dict:
        return {"recording": self.recording, "camera": self.camera, "frames": self.frames, **self.result.to_dict()}


def exit_code(result: Any) -> int:
    """0 consistent, 3 drift, 1 cannot tell."""
    from ..core.drift_check import Verdict

    return {Verdict.CONSISTENT: EXIT_CONSISTENT, Verdict.DRIFT: EXIT_DRIFT}.get(result.verdict, EXIT_CANNOT_TELL)


def load_deployed(spec: CheckSpec):
    """(DeployedCalibration, camera_name) from the YAML and the report of ``spec``.

    Raises
    ------
    FileFormatError, ConfigurationError
        Unreadable files, a report of another camera, no noise estimate.
    """
    import numpy as np

    from ..core.camera_yaml import read_camera_yaml
    from ..core.drift_check import DeployedCalibration
    from ..core.errors import ConfigurationError, FileFormatError

    try:
        yaml = read_camera_yaml(spec.calibration)
    except OSError as exc:
        raise FileFormatError(f"cannot read the camera YAML {spec.calibration}: {exc.strerror or exc}") from exc
    if spec.extrinsic:
        try:
            report = json.loads(Path(spec.extrinsic).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"cannot read the calibration report {spec.extrinsic}: {exc}") from exc
        if not isinstance(report, dict):
            raise FileFormatError(f"{spec.extrinsic} is not a calibration report (a JSON object)")
        deployed = DeployedCalibration.from_report(report, yaml)
    else:
        if spec.sigma_px is None:
            raise ConfigurationError(
                f"{spec.calibration} holds no noise estimate or uncertainty: pass --extrinsic report.json (what "
                "`camcal calibrate --report` wrote with it) or --sigma-px"
            )
        # No covariance: the calibration counts as exact. Free parameters: the focal
        # lengths, the principal point and every non-zero coefficient (a solver never
        # returns exactly 0, so a 0 was held fixed, as k3 often is).
        names = ("fx", "fy", "cx", "cy") + tuple(n for n, c in yaml.distortion.as_dict().items() if c != 0.0)
        deployed = DeployedCalibration(
            yaml.intrinsics,
            yaml.distortion,
            yaml.image_size,
            "planar",
            float(spec.sigma_px),
            0,
            names,
            np.zeros((len(names), len(names))),
        )
    if spec.mode not in (None, "planar", _SESSION_MODE.get(deployed.mode)):
        raise ConfigurationError(
            f"--mode {spec.mode} needs a {spec.mode} calibration report; this one is {deployed.mode}"
        )
    if spec.mode == "planar":
        deployed = deployed.intrinsics_only() if deployed.mode != "planar" else deployed
    if deployed.mode not in _SESSION_MODE:
        raise ConfigurationError(
            f"the session records eye-to-hand or planar views; a {deployed.mode} calibration is checked with "
            "camcal_ros.core.drift_check.check_drift from the library, or intrinsics only with --mode planar"
        )
    return deployed, yaml.camera_name


def check_recording(
    recording: str | Path,
    spec: CheckSpec,
    on_message: Callable[[Any], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> CheckOutcome:
    """Feed ``recording`` through the session and check its views (a local path).

    ``warn`` receives warnings (a damaged recording, views at another image
    size). Raises the input errors of :func:`load_deployed` and of the reader.
    """
    from ..bag.reader import BagReader
    from ..core.drift_check import check_views
    from .calibrate_bag import (
        damage_warning,
        default_params_path,
        feed_recording,
        load_parameters,
        open_session,
        resolve_topics,
    )

    deployed, camera = load_deployed(spec)
    overrides = {
        **spec.overrides,
        "mode": _SESSION_MODE[deployed.mode],
        "camera_mount": _CAMERA_MOUNT[deployed.mode],
    }
    params_path = Path(spec.params) if spec.params else default_params_path()
    config, node_params = load_parameters(params_path, overrides, spec.node_name)
    reader = BagReader(recording)
    transport, pose_type = str(node_params.get("image_transport", "raw")), str(node_params.get("pose_type", ""))
    image_topic, pose_topic = resolve_topics(reader.topics(), config, transport, pose_type)
    session = open_session(config, node_params)
    summary = feed_recording(session, reader, image_topic, pose_topic, on_message=on_message)
    if summary.damage is not None and warn is not None:
        warn(damage_warning(summary))
    views = session.observations().views
    alpha = spec.alpha if spec.alpha is not None else config.check.alpha
    min_views = spec.min_views if spec.min_views is not None else config.check.min_views
    result = check_views(
        deployed, views, alpha=alpha, min_views=min_views, noise_tolerance=config.check.noise_tolerance
    )  # notes say what was left out
    frames = {
        "images": summary.images,
        "poses": summary.poses,
        "accepted": summary.accepted,
        "rejected": dict(sorted(summary.rejected.items())),
        "damaged": summary.damage is not None,
    }
    if summary.images == 0 and result.n_views == 0:
        from dataclasses import replace

        result = replace(result, message=f"cannot tell: no images on {image_topic} in {recording}")
    return CheckOutcome(str(recording), camera, result, frames)


def format_result(outcome: CheckOutcome) -> str:
    """The verdict line and a table of the tests (stdout)."""
    from ._console import format_table

    result = outcome.result
    lines = [result.message]
    if result.tests:
        rows = [
            [
                t.group,
                f"{t.magnitude:.4g} {t.unit}",
                " ".join(f"{c:+.3g}" for c in t.change) or "-",
                " ".join(f"{s:.3g}" for s in t.std) or "-",
                f"{t.sigma:.1f}",
                f"{t.p_value:.3g}",
                f"{t.p_adjusted:.3g}",
                "DRIFT" if t.drifted else "ok",
            ]
            for t in result.tests
        ]
        header = ["test", "figure", "change", "std", "sigma", "p", "p (Holm)", ""]
        lines += ["", format_table(rows, header)]
    frames = outcome.frames
    lines.append(
        f"{result.n_views} views checked ({frames['images']} images read, {frames['accepted']} accepted); "
        f"false-alarm level {result.alpha:g} over {len(result.tests)} tests (Holm)"
    )
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- command


def register(subparsers) -> None:
    from ..core.drift_check import DEFAULT_ALPHA, DEFAULT_MIN_VIEWS

    p = subparsers.add_parser(
        "check",
        help="check a deployed calibration against a recording (drift detection)",
        description=(
            "Feed the recording through the node's session and test whether its views are consistent with the "
            "deployed calibration: residuals against the calibration's noise and uncertainty, and each parameter "
            "group re-estimated on the new views. Exit 0 consistent, 3 drift detected, 1 cannot tell. Several "
            "recordings (paths, globs, fsspec URLs) run in parallel on Dask when installed (camcal_ros[fleet])."
        ),
    )
    p.add_argument("bags", nargs="+", metavar="BAG", help=".mcap file, rosbag2 folder, glob or fsspec URL")
    p.add_argument("--calibration", required=True, type=Path, help="the deployed camera YAML")
    p.add_argument(
        "--extrinsic",
        type=Path,
        help="JSON report of that calibration (camcal calibrate --report): extrinsic, covariance, noise",
    )
    p.add_argument("--report", type=Path, help="write the check's figures as JSON (one recording)")
    p.add_argument("--mode", choices=["known_pose", "planar"], help="planar: check the intrinsics only")
    p.add_argument(
        "--alpha",
        type=float,
        help=f"family-wise false-alarm level (default: the params' check.alpha, {DEFAULT_ALPHA:g})",
    )
    p.add_argument(
        "--min-views",
        type=int,
        help=f"fewer views: cannot tell (default: the params' check.min_views, {DEFAULT_MIN_VIEWS})",
    )
    p.add_argument("--sigma-px", type=float, help="pixel noise per coordinate when there is no --extrinsic report")
    p.add_argument("--params", type=Path, default=None, help="ROS 2 params file (default: config/camcal.yaml)")
    p.add_argument("--node-name", default="camcal", help="node entry to read in the params file")
    p.add_argument("--image-topic", help="image topic (default: from the params)")
    p.add_argument("--pose-topic", help="pose topic (default: from the params)")
    p.add_argument(
        "--pose-type",
        choices=["PoseStamped", "TransformStamped", "tf"],
        help="tf: poses from /tf and /tf_static, looked up from --world-frame to --tracked-frame",
    )
    p.add_argument("--world-frame", help="frame of the poses (pose_type tf: the root of the lookup, e.g. world)")
    p.add_argument("--tracked-frame", help="pose_type tf: the frame looked up, e.g. tool0")
    from ..fleet import add_fleet_arguments

    add_fleet_arguments(p)
    p.set_defaults(func=run)


def spec_from_args(args: argparse.Namespace) -> CheckSpec:
    """The :class:`CheckSpec` of the command line, its numbers checked (ConfigurationError)."""
    from ..core.errors import ConfigurationError

    if args.alpha is not None and not 0.0 < args.alpha < 1.0:
        raise ConfigurationError(f"--alpha is a false-alarm probability in (0, 1), got {args.alpha}")
    if args.min_views is not None and args.min_views < 1:
        raise ConfigurationError(f"--min-views must be at least 1, got {args.min_views}")
    if args.sigma_px is not None and not args.sigma_px > 0:
        raise ConfigurationError(f"--sigma-px must be a positive pixel noise, got {args.sigma_px}")
    keys = ("image_topic", "pose_topic", "pose_type", "world_frame", "tracked_frame")
    overrides = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    return CheckSpec(
        calibration=str(args.calibration),
        extrinsic=str(args.extrinsic) if args.extrinsic else None,
        params=str(args.params) if args.params else None,
        node_name=args.node_name,
        overrides=overrides,
        alpha=args.alpha,
        min_views=args.min_views,
        mode=args.mode,
        sigma_px=args.sigma_px,
    )


def run(args: argparse.Namespace) -> int:
    from .. import fleet
    from ..core.errors import ConfigurationError
    from ..core.fileio import atomic_write
    from ._console import Progress

    spec = spec_from_args(args)
    load_deployed(spec)  # a bad YAML or report fails now, once, not per recording
    recordings = fleet.expand_recordings(args.bags)
    if len(recordings) > 1 or fleet.wants_fleet(args):
        if args.report:
            raise ConfigurationError("--report is for one recording; with several use --summary results.csv")
        return fleet.run_check_many(recordings, spec, args)
    recording = recordings[0]

    def warn(text: str) -> None:
        print(f"camcal check: warning: {text}", file=sys.stderr)

    with fleet.local_copy(recording) as path, Progress(None, "camcal check: reading") as bar:
        outcome = check_recording(path, spec, on_message=lambda s: bar.update(status=f"{s.accepted} views"), warn=warn)
    outcome = CheckOutcome(recording, outcome.camera, outcome.result, outcome.frames)
    print(format_result(outcome))
    if args.report:
        atomic_write(args.report, json.dumps(outcome.to_dict(), indent=1) + "\n")
        print(f"wrote {args.report}")
    if outcome.exit_code == EXIT_CANNOT_TELL:
        print(f"camcal check: {outcome.result.message}", file=sys.stderr)
    return outcome.exit_code
