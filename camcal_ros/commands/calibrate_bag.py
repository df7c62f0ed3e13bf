"""``camcal calibrate BAG.mcap``: calibrate offline from a recording, exactly as the node would live.

The recording's images and tracked poses are fed, in log-time order, into the
same :class:`~camcal_ros.core.session.CalibrationSession` the node drives, with
the same parameters (a ROS 2 params file; default the package's
``config/camcal.yaml``), so a recording calibrated here gives the numbers the
live node gives for the same frames. No DDS is involved and rclpy is not needed.

``BAG`` is one ``.mcap`` file or a rosbag2 folder (``metadata.yaml``). A
recording cut short or damaged is calibrated from what survives, with a
warning saying how much that is. The quality gates of the params apply: a
calibration that fails one exits with status 1, names the gate, and writes
nothing (files from an earlier run stay as they were).

Output: ``camera.yaml`` (camera_calibration_parsers format, atomic), optionally
a JSON report (:meth:`CalibrationResult.to_dict` plus the per-view image points,
recording information and, for ``camcal synth`` recordings, the comparison with
the ground truth in the ``camcal.ground_truth`` metadata record), and a summary
table on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..fleet import add_fleet_arguments, expand_recordings, run_calibrate_many, wants_fleet
from ..report.truth import compare_with_truth
from .calibrate_images import add_model_arguments, parse_fix

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped")
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: The TF topics ``pose_type: tf`` reads (as ``ros2 bag record /tf /tf_static`` writes them).
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"

#: Rejection key of an image message that cannot be converted to a grey image.
IMAGE_UNREADABLE = "unreadable image message"


# ----------------------------------------------------------------------------- parameters


def default_params_path() -> Path | None:
    """The package's ``config/camcal.yaml``: beside the sources, or in the ament share directory.

    Returns None when neither exists (then the built-in defaults, which that
    file mirrors, apply).
    """
    import os

    source_tree = Path(__file__).resolve().parents[2] / "config" / "camcal.yaml"
    if source_tree.is_file():
        return source_tree
    if os.environ.get("AMENT_PREFIX_PATH"):
        try:
            from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

            try:
                installed = Path(get_package_share_directory("camcal_ros")) / "config" / "camcal.yaml"
            except PackageNotFoundError:
                installed = None
            if installed is not None and installed.is_file():
                return installed
        except ImportError:
            pass
    installed = Path(sys.prefix) / "share" / "camcal_ros" / "config" / "camcal.yaml"
    return installed if installed.is_file() else None


def load_parameters(
    params_path: Path | None,
    overrides: dict | None = None,
    node_name: str = "camcal",
):
    """Session config and node parameters from a params file, with command-line overrides.

    Parameters
    ----------
    params_path : Path or None
        ROS 2 params file; None: the built-in defaults.
    overrides : dict, optional
        Dotted session parameters that win over the file (``mode``, ``image_topic``, ...).
    node_name : str
        Entry of the params file to read.

    Returns
    -------
    (SessionConfig, dict)
        The validated session configuration (``resume`` forced off: offline, the
        recording is the only input) and the node-only parameters
        (:data:`camcal_ros.core.config.NODE_PARAMETERS`) the file sets; of those,
        ``image_transport`` and ``rectify_alpha`` change what this command does.

    Raises
    ------
    ConfigurationError, FileFormatError
        Listing every problem of the file.
    """
    from ..core.config import NODE_PARAMETERS, SessionConfig, flatten_params, load_params_file

    params: dict[str, Any] = {}
    if params_path is not None:
        params = flatten_params(load_params_file(params_path, node_name))
    # the node's own parameters stay in: the config checks them (and ignores their values)
    params.update(overrides or {})
    node_params = {name: params[name] for name in NODE_PARAMETERS if name in params}
    params["resume"] = False
    return SessionConfig.from_params(params), node_params


# ----------------------------------------------------------------------------- feeding


@dataclass
class FeedSummary:
    """What :func:`feed_recording` did.

    Attributes
    ----------
    image_topic, pose_topic : str
        Topics read (``pose_topic`` "" in planar mode).
    images, poses : int
        Messages of each fed to the session.
    decisions : list of FrameDecision
        Final decision of every image the session saw, in stamp order of delivery.
    rejected : Counter
        Reason -> count over every image (the session's reasons and this command's).
    damage : RecordingError or None
        The damage that ended the recording early, if any.
    first_stamp_ns, last_stamp_ns : int or None
        Stamps of the first and last image.
    expected_messages : int or None
        Messages of both topics the recording's summary announces (None if unknown).
    """

    image_topic: str
    pose_topic: str
    images: int = 0
    poses: int = 0
    decisions: list = field(default_factory=list)
    rejected: Counter = field(default_factory=Counter)
    damage: Any = None
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    expected_messages: int | None = None

    @property
    def accepted(self) -> int:
        return sum(1 for d in self.decisions if d.accepted)


def _type_topics(topics: dict, types: tuple[str, ...]) -> list[str]:
    return sorted(t for t, info in topics.items() if info.type_name in types)


def resolve_topics(
    topics: dict, config, image_transport: str = "raw", pose_type: str = "PoseStamped"
) -> tuple[str, str]:
    """The image and pose topics to read, checked against the recording's.

    ``image_transport: compressed`` (or a recording that has only
    ``<image_topic>/compressed``) reads the CompressedImage topic, as the node does.
    ``pose_type: tf`` reads :data:`TF_TOPIC` (returned as the pose topic) and,
    when recorded, :data:`TF_STATIC_TOPIC`.

    Raises
    ------
    InsufficientDataError
        If a topic is missing or has an unusable type; the message lists the
        candidates in the recording.
    """
    from ..core.errors import InsufficientDataError

    image_topic = config.image_topic
    compressed = image_topic.rstrip("/") + "/compressed"
    if image_transport == "compressed" or (image_topic not in topics and compressed in topics):
        image_topic = compressed
    candidates = _type_topics(topics, IMAGE_TYPES)
    if image_topic not in topics:
        raise InsufficientDataError(
            f"the recording has no image topic {image_topic}; image topics in it: "
            f"{', '.join(candidates) or 'none'} (pass --image-topic)"
        )
    if topics[image_topic].type_name not in IMAGE_TYPES:
        raise InsufficientDataError(
            f"{image_topic} carries {topics[image_topic].type_name}, not an image; image topics: "
            f"{', '.join(candidates) or 'none'} (pass --image-topic)"
        )
    if config.mode != "known_pose":
        return image_topic, ""
    if pose_type == "tf":
        tf_topics = _type_topics(topics, (TF_TYPE,))
        if TF_TOPIC not in tf_topics:
            raise InsufficientDataError(
                f"pose_type tf needs {TF_TOPIC} ({TF_TYPE}), but the recording has "
                + (f"only {', '.join(tf_topics)}" if tf_topics else "no TFMessage topic")
                + " (record /tf /tf_static, or pass --pose-type PoseStamped --pose-topic ...)"
            )
        return image_topic, TF_TOPIC
    pose_topic = config.pose_topic
    candidates = _type_topics(topics, POSE_TYPES)
    if pose_topic not in topics:
        raise InsufficientDataError(
            f"known_pose mode needs the tracked pose, but the recording has no topic {pose_topic}; pose topics "
            f"in it: {', '.join(candidates) or 'none'} (pass --pose-topic, or --mode planar)"
        )
    if topics[pose_topic].type_name not in POSE_TYPES:
        raise InsufficientDataError(
            f"{pose_topic} carries {topics[pose_topic].type_name}, not PoseStamped or TransformStamped "
            f"(pose topics: {', '.join(candidates) or 'none'})"
        )
    return image_topic, pose_topic


def recorded_pose(message: Any):
    """``(T_world_tracked (4, 4), stamp ns, frame_id)`` of a decoded PoseStamped / TransformStamped,
    or None when it is malformed: the node rejects such a pose too, so it never becomes part of a view."""
    from ..bag.messages import field as get
    from ..bag.messages import pose_to_matrix
    from ..core.errors import CalibrationError

    try:
        return pose_to_matrix(message), _stamp_ns(message), str(get(get(message, "header"), "frame_id"))
    except (CalibrationError, KeyError, AttributeError, TypeError, ValueError):
        return None


def _stamp_ns(message: Any) -> int:
    from ..bag.messages import field as get
    from ..bag.messages import stamp_to_ns

    return stamp_to_ns(get(get(message, "header"), "stamp"))


def image_for_detection(message: Any, type_name: str):
    """Grey image of a decoded Image or CompressedImage, converted as the node converts it.

    16-bit images stay 16-bit (the node's ``eight_bit=False``): detection
    rescales them by percentile.

    Raises
    ------
    InvalidInputError
        If the message cannot be decoded.
    """
    from ..bag.messages import field as get
    from ..bag.messages import image_to_array
    from ..core import image_encoding

    if type_name == "sensor_msgs/msg/CompressedImage":
        return image_encoding.compressed_to_gray(get(message, "data"), get(message, "format"), eight_bit=False)
    return image_encoding.to_gray(image_to_array(message), get(message, "encoding"), eight_bit=False)


def open_session(config, node_params: dict, **kwargs: Any):
    """The :class:`~camcal_ros.core.session.CalibrationSession` for ``config``, with a TF
    pose source (``world_frame -> tracked_frame``) when ``pose_type`` is ``tf``."""
    from ..core.session import CalibrationSession, tf_pose_source

    if config.mode == "known_pose":
        pose_type, tracked = str(node_params.get("pose_type", "")), str(node_params.get("tracked_frame", ""))
        kwargs["tf"] = tf_pose_source(pose_type, config.world_frame, tracked)
    return CalibrationSession(config, **kwargs)


def feed_recording(
    session,
    reader,
    image_topic: str,
    pose_topic: str = "",
    on_message: Callable[[FeedSummary], None] | None = None,
) -> FeedSummary:
    """Feed a recording's images and poses to ``session`` in log-time order.

    What the node does per message, minus DDS: an image whose header stamp is
    not after the previous image's is rejected (the node's rule, so a looped
    recording behaves the same), images are converted to grey as the node
    converts them, poses go to :meth:`~CalibrationSession.add_pose` with their
    header stamp; with a TF pose source (:func:`open_session`) ``pose_topic`` is
    :data:`TF_TOPIC` and it and :data:`TF_STATIC_TOPIC` go to
    :meth:`~CalibrationSession.add_tf_message`. At the end every frame still waiting for a pose is decided
    (:meth:`~CalibrationSession.flush`).

    Parameters
    ----------
    session : CalibrationSession
    reader : camcal_ros.bag.reader.BagReader
    image_topic, pose_topic : str
        ``pose_topic`` "" reads no poses (planar mode).
    on_message : callable, optional
        Called with the running summary after every message (progress).

    Returns
    -------
    FeedSummary
        ``damage`` holds the :class:`~camcal_ros.bag.reader.RecordingError` if the
        recording ended early; the messages before it were used.
    """
    from ..core.errors import CalibrationError

    topics = reader.topics()
    wanted = [image_topic] + ([pose_topic] if pose_topic else [])
    use_tf = session.tf_source is not None
    if use_tf and TF_STATIC_TOPIC in topics:
        wanted.append(TF_STATIC_TOPIC)
    counts = [topics[t].message_count for t in wanted if t in topics]
    summary = FeedSummary(image_topic, pose_topic)
    if counts and all(c is not None for c in counts):
        summary.expected_messages = int(sum(counts))
    image_type = topics[image_topic].type_name if image_topic in topics else IMAGE_TYPES[0]

    def damaged(error) -> None:
        summary.damage = error

    def reject(stamp_ns: int, reason: str) -> None:
        from ..core.session import REJECTED, FrameDecision

        summary.rejected[reason] += 1
        summary.decisions.append(FrameDecision(stamp_ns, REJECTED, reason, reason))

    def decided(decision) -> None:
        if decision.pending:
            return
        summary.decisions.append(decision)
        if not decision.accepted:
            summary.rejected[decision.reason] += 1

    for recorded in reader.messages(wanted, on_damage=damaged):
        message = recorded.message
        if recorded.topic == image_topic:
            summary.images += 1
            try:
                stamp_ns = _stamp_ns(message)
            except (KeyError, AttributeError, TypeError, ValueError):
                reject(recorded.log_time_ns, IMAGE_UNREADABLE)
                continue
            if summary.first_stamp_ns is None:
                summary.first_stamp_ns = stamp_ns
            summary.last_stamp_ns = stamp_ns
            try:
                gray = image_for_detection(message, image_type)
            except (CalibrationError, KeyError, AttributeError, TypeError, ValueError):
                reject(stamp_ns, IMAGE_UNREADABLE)
                continue
            decided(session.add_image(gray, stamp_ns))
        elif use_tf:
            summary.poses += 1
            session.add_tf_message(message, static=recorded.topic == TF_STATIC_TOPIC)
        else:
            summary.poses += 1
            pose = recorded_pose(message)
            if pose is not None:
                session.add_pose(*pose)
        for late in session.poll():
            decided(late)
        if on_message is not None:
            on_message(summary)
    for late in session.flush():
        decided(late)
    return summary


# ----------------------------------------------------------------------------- truth


# ----------------------------------------------------------------------------- report

# compare_with_truth lives in camcal_ros.report.truth (one report producer, one truth
# comparison); it is imported at the top of this module for its callers.


def build_report(
    result,
    views,
    summary: FeedSummary,
    reader,
    config,
    truth: dict | None,
    comparison: dict | None,
    status: dict,
    left_out=(),
    edges=None,
) -> dict:
    """The JSON report (:func:`camcal_ros.report.schema.build_report`, versioned) of a recording.

    ``views`` are :attr:`SessionSolve.views` (the indices of
    ``views_used`` and ``residual_view``); ``left_out`` is
    :attr:`SessionSolve.rejected_views`. Adds the frame counts to
    ``views`` and the recording (path, topics, damage, session status) as
    ``source``; ``recording`` repeats it under its old name.
    """
    from ..report.schema import build_report as build

    damage = summary.damage
    recording = {
        "kind": "recording",
        "path": str(reader.path),
        "files": [str(p) for p in reader.files],
        "size_bytes": int(reader.size),
        "image_topic": summary.image_topic,
        "pose_topic": summary.pose_topic,
        "images": summary.images,
        "poses": summary.poses,
        "first_image_stamp_ns": summary.first_stamp_ns,
        "last_image_stamp_ns": summary.last_stamp_ns,
        "damaged": damage is not None,
        "damage": None
        if damage is None
        else {
            "message": str(damage),
            "reason": damage.reason,
            "file": damage.path,
            "offset": damage.offset,
            "fraction": damage.fraction,
            "messages_recovered": damage.messages_recovered,
        },
        "session_status": status,
    }
    report = build(
        result,
        views=views,
        source=recording,
        config=config.to_params(),
        extra_views={
            "frames_seen": summary.images,
            "frames_accepted": summary.accepted,
            "frames_rejected": dict(sorted(summary.rejected.items())),
            "left_out_by_solver": [{"stamp_ns": v.stamp_ns, "reason": r} for v, r in left_out],
        },
        truth=truth,
        comparison=comparison,
        edges=edges,
    )
    report["recording"] = report["source"]
    return report


# ----------------------------------------------------------------------------- text


def summarize(
    result, summary: FeedSummary, comparison: dict | None = None, trust_poses: bool = False, left_out=()
) -> str:
    """Parameter table (value ± 1σ, and against the truth when known), RMS, view counts.

    Known-pose mode: the tracked-pose noise the solve modelled (estimated with
    ``pose_noise: auto``), or, with ``pose_noise: exact`` and ``trust_poses``,
    the caveat that σ treats the tracked poses as exact; ``left_out`` lists
    ``(view, reason)`` of the views the solver rejected.
    """
    from ..report.tables import result_table

    text = result_table(result, comparison)
    text += (
        f"\nRMS reprojection error {result.rms_px:.4f} px (per 2-D point), "
        f"{result.n_points} points, {result.iterations} iterations ({result.status})"
    )
    extrinsic = (comparison or {}).get("extrinsic")
    if result.T_camera_world is not None:
        from ..core.transforms import invert_transform

        p = invert_transform(result.T_camera_world)[:3, 3]
        text += f"\ncamera position in the world frame: ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m"
        if extrinsic is not None:
            maha = extrinsic["mahalanobis"]
            text += (
                f"\nextrinsic error vs truth: translation {extrinsic['translation_error_mm']:.2f} mm "
                f"(camera position {extrinsic['position_error_mm']:.2f} mm), "
                f"rotation {extrinsic['rotation_error_deg']:.4f} deg"
                + ("" if maha is None else f", {maha:.2f}σ (Mahalanobis, 6 dof)")
            )
    elif result.T_camera_tracked is not None:
        from ..core.transforms import invert_transform

        p = invert_transform(result.T_camera_tracked)[:3, 3]
        text += f"\ncamera position on the tracked frame (eye-in-hand): ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m"
        if extrinsic is not None:
            maha = extrinsic["mahalanobis"]
            text += (
                f"\nT_camera_tracked error vs truth: translation {extrinsic['translation_error_mm']:.2f} mm "
                f"(camera position {extrinsic['position_error_mm']:.2f} mm), "
                f"rotation {extrinsic['rotation_error_deg']:.4f} deg"
                + ("" if maha is None else f", {maha:.2f}σ (Mahalanobis, 6 dof)")
            )
    offset = (comparison or {}).get("target_offset")
    if offset is not None:
        maha = offset["mahalanobis"]
        text += (
            f"\ntarget offset error vs truth: translation {offset['translation_error_mm']:.2f} mm, "
            f"rotation {offset['rotation_error_deg']:.4f} deg"
            + ("" if maha is None else f", {maha:.2f}σ (Mahalanobis, 6 dof)")
        )
    pose_noise = getattr(result, "pose_noise", "")
    if pose_noise in ("auto", "fixed"):
        how = "estimated from the data" if pose_noise == "auto" else "as configured"
        text += (
            f"\ntracked-pose noise ({how}): {result.pose_sigma_m * 1e3:.3g} mm, "
            f"{math.degrees(result.pose_sigma_rad):.3g} deg per axis; σ includes it"
        )
        if (result.variance_components or {}).get("at_ceiling"):
            text += "\n  (the estimate reached its ceiling: the poses disagree with the images)"
    elif trust_poses and result.T_camera_world is not None:
        text += "\n  (σ treats the tracked poses as exact (pose_noise: exact): pose noise is not in it)"
    for note in (comparison or {}).get("notes", []):
        text += f"\n  ({note})"
    used = len(result.views_used)
    text += (
        f"\nviews used {used}, left out by the solver {len(left_out)}; "
        f"frames read {summary.images}, accepted as views {summary.accepted}"
    )
    for view, reason in left_out:
        text += f"\n  view at {view.stamp_ns * 1e-9:.3f} s left out by the solver: {reason}"
    if summary.rejected:
        text += "\nframes rejected: " + ", ".join(f"{reason} {n}" for reason, n in summary.rejected.most_common())
    if result.outliers:
        text += f"\noutlier corners rejected: {len(result.outliers)}"
    for advice in (result.model_diagnostics or {}).get("advice") or []:
        text += f"\nmodel check: {advice}"
    return text


def damage_warning(summary: FeedSummary) -> str:
    """One sentence: where a damaged recording ends and how much of it was used."""
    damage = summary.damage
    where = f" at byte {damage.offset}" if damage.offset is not None else ""
    readable = f"the first {damage.fraction:.0%} of the file, " if damage.fraction is not None else ""
    span = ""
    if summary.first_stamp_ns is not None and summary.last_stamp_ns is not None:
        span = f" ({1e-9 * (summary.last_stamp_ns - summary.first_stamp_ns):.1f} s)"
    expected = f" of the {summary.expected_messages} announced" if summary.expected_messages else ""
    poses = f" and {summary.poses} poses" if summary.pose_topic else ""
    return (
        f"warning: recording {damage.path} is damaged ({damage.reason}{where}); calibrating on what "
        f"survives before it: {readable}{summary.images} images{span}{poses}{expected}, "
        f"{summary.accepted} accepted as views"
    )


# ----------------------------------------------------------------------------- command


def register(subparsers) -> None:
    from ..core.config import CAMERA_MOUNTS, MODES, POSE_NOISE
    from ..core.config import POSE_TYPES as POSE_TYPE_NAMES

    p = subparsers.add_parser(
        "calibrate",
        help="calibrate from an MCAP recording (as the node would, offline)",
        description=(
            "Feed the images and poses of BAG (an .mcap file or a rosbag2 folder), in log-time order, into the "
            "node's calibration session with the node's parameters, and write the calibration. Quality gates "
            "from the params apply: a failed gate exits with status 1 and writes nothing."
        ),
    )
    p.add_argument(
        "bag",
        nargs="+",
        metavar="BAG",
        help=".mcap file or rosbag2 folder; several (paths, globs, fsspec URLs) calibrate one camera each, "
        "in parallel on Dask when installed, --output then being a directory",
    )
    p.add_argument(
        "--params", type=Path, default=None, help="ROS 2 params file (default: the package's config/camcal.yaml)"
    )
    p.add_argument("--node-name", default="camcal", help="node entry to read in the params file")
    p.add_argument("--image-topic", help="sensor_msgs/Image (or CompressedImage) topic (default: from the params)")
    p.add_argument(
        "--image-topics",
        help="a camera rig: one image topic per camera, comma-separated (/left/image_raw,/right/image_raw); "
        "writes --output-dir OUT/<camera_name>.yaml (see camcal_ros.commands.calibrate_bag_rig)",
    )
    p.add_argument(
        "--camera-names", help="--image-topics: the cameras' names, a,b,... (default: the topics' namespaces)"
    )
    p.add_argument("--output-dir", type=Path, help="--image-topics: directory of the per-camera YAMLs")
    p.add_argument("--pose-topic", help="PoseStamped/TransformStamped topic of the tracked target")
    p.add_argument(
        "--pose-type",
        choices=list(POSE_TYPE_NAMES),
        help="message type on --pose-topic, or tf: T_world_tracked looked up in /tf and /tf_static from "
        "--world-frame to --tracked-frame (default: from the params)",
    )
    p.add_argument("--world-frame", help="frame of the poses (pose_type tf: the root of the lookup, e.g. world)")
    p.add_argument("--tracked-frame", help="pose_type tf: the frame looked up, e.g. tool0")
    p.add_argument(
        "--tf-child-frame",
        help="the camera's joint ends in this frame (e.g. camera_link; its -> optical from the bag's /tf_static)",
    )
    p.add_argument(
        "--camera-mount",
        choices=list(CAMERA_MOUNTS),
        help="static: camera fixed, target on the tracked frame; tracked: eye-in-hand (default: from the params)",
    )
    p.add_argument("--mode", choices=list(MODES), help="known_pose or planar (default: from the params)")
    p.add_argument(
        "--pose-noise",
        choices=list(POSE_NOISE),
        help="known_pose: noise of the tracked poses, auto (estimated), fixed or exact (default: from the params)",
    )
    p.add_argument(
        "--pose-sigma-m", type=float, help="pose_noise fixed: 1-sigma per axis of the tracked position, metres"
    )
    p.add_argument(
        "--pose-sigma-deg", type=float, help="pose_noise fixed: 1-sigma per axis of the tracked orientation, degrees"
    )
    add_model_arguments(p)
    p.add_argument("--camera-name", help="camera_name written to the YAML (default: from the params)")
    p.add_argument(
        "--output",
        "-o",
        type=Path,
        help="camera YAML to write (a directory with several recordings); required but with --image-topics",
    )
    p.add_argument("--report", type=Path, help="JSON report to write (input of camcal report)")
    add_fleet_arguments(p)
    p.set_defaults(func=run)


def overrides_from_args(args: argparse.Namespace) -> dict:
    """The params-file overrides that ``camcal calibrate``'s options stand for (also used by the fleet)."""
    overrides: dict[str, Any] = {}
    for key in (
        "image_topic",
        "pose_topic",
        "mode",
        "model",
        "camera_name",
        "pose_noise",
        "pose_sigma_m",
        "pose_sigma_deg",
        "pose_type",
        "world_frame",
        "tracked_frame",
        "camera_mount",
        "tf_child_frame",
    ):
        value = getattr(args, key, None)
        if value is not None:
            overrides[key] = value
    if getattr(args, "fix", None) is not None:
        overrides["fix"] = list(parse_fix(args.fix))
    return overrides


def run(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigurationError

    if getattr(args, "image_topics", None):
        if len(args.bag) != 1 or not Path(args.bag[0]).exists():
            raise ConfigurationError(f"--image-topics calibrates one recording; got {args.bag}")
        args.bag = Path(args.bag[0])
        return run_one(args)
    if args.output is None and getattr(args, "output_dir", None) is None:
        raise ConfigurationError("pass --output camera.yaml (or --image-topics ... --output-dir OUT for a rig)")
    if len(args.bag) == 1 and Path(args.bag[0]).exists() and not wants_fleet(args):
        # one recording, as before: a file or a rosbag2 folder, read by BagReader as it is
        args.bag = Path(args.bag[0])
        return run_one(args)
    return run_calibrate_many(expand_recordings(args.bag), args)


def run_one(args: argparse.Namespace) -> int:
    """``camcal calibrate`` of one recording (``args.bag`` a path)."""
    from ..bag.reader import BagReader, RecordingError
    from ..core.camera_yaml import CameraCalibration, write_camera_yaml
    from ..core.errors import CalibrationError, ConfigurationError, InsufficientDataError
    from ..core.fileio import atomic_write
    from ._console import Progress
    from .joint_output import recording_edges, write_joint

    params_path = args.params if args.params is not None else default_params_path()
    config, node_params = load_parameters(params_path, overrides_from_args(args), args.node_name)
    from .calibrate_bag_rig import run_rig_bag, split_topics

    rig_topics = split_topics(getattr(args, "image_topics", None) or node_params.get("image_topics"))
    if rig_topics:  # --image-topics, or the params' image_topics: a rig
        return run_rig_bag(args, config, node_params, rig_topics)
    if args.output is None:
        raise ConfigurationError("pass --output camera.yaml (--output-dir is for a rig's --image-topics)")
    reader = BagReader(args.bag)
    topics = reader.topics()
    image_topic, pose_topic = resolve_topics(
        topics, config, str(node_params.get("image_transport", "raw")), str(node_params.get("pose_type", ""))
    )
    try:
        truth = reader.ground_truth()
    except RecordingError as exc:
        # The truth is only for the comparison table: a damaged record must not cost the calibration.
        print(f"camcal calibrate: warning: ground truth unreadable, comparison skipped: {exc}", file=sys.stderr)
        truth = None

    session = open_session(config, node_params)
    print(
        f"camcal calibrate: {args.bag} ({config.mode} mode, {config.target.pattern} "
        f"{config.target.cols}x{config.target.rows}, {config.model}; params "
        f"{params_path if params_path is not None else 'built-in defaults'})",
        file=sys.stderr,
    )
    counts = [topics[t].message_count for t in (image_topic, pose_topic) if t]
    known = [c for c in counts if c is not None]
    total = sum(known) if len(known) == len(counts) else None  # unknown when cut short
    with Progress(total, "camcal calibrate: reading") as bar:
        summary = feed_recording(
            session,
            reader,
            image_topic,
            pose_topic,
            on_message=lambda s: bar.update(status=f"{s.accepted} views"),
        )
    if summary.damage is not None:
        print(damage_warning(summary), file=sys.stderr)
    if summary.images == 0:
        raise InsufficientDataError(f"no images on {image_topic} in {args.bag}")

    try:
        solved = session.solve()
        result = solved.result
    except CalibrationError as exc:
        rejected = ", ".join(f"{r} {n}" for r, n in summary.rejected.most_common()) or "none"
        lag = session.pose_lag_advice()
        text = f"{exc} ({summary.images} frames read, {summary.accepted} accepted; rejected: {rejected})"
        text += f"; likely cause: {lag}" if lag else ""
        tf_fault = session.status().get("last_tf_fault")
        text += f"; tf: {tf_fault}" if tf_fault else ""
        try:
            error = type(exc)(text)  # keep the type (InsufficientDataError, ...) with the counts added
        except TypeError:
            error = CalibrationError(text)
        raise error from exc
    status = session.status()
    for warning in status.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)

    comparison = compare_with_truth(result, truth) if truth is not None else None
    left_out = solved.rejected_views
    print(
        summarize(
            result,
            summary,
            comparison,
            trust_poses=config.mode == "known_pose" and config.trust_poses,
            left_out=left_out,
        )
    )

    failed = session.check_gates(result)
    if failed:
        kept = ", ".join(str(p) for p in (args.output, args.report) if p is not None)
        raise CalibrationError(
            f"calibration rejected by gate{'s' if len(failed) > 1 else ''}: "
            + "; ".join(failed)
            + f". Nothing written ({kept} left as they were); relax the gates in the params file or record more views"
            + (f"; likely cause: {session.pose_lag_advice()}" if session.pose_lag_advice() else "")
        )

    alpha = float(node_params.get("rectify_alpha", 0.0))
    calibration = CameraCalibration.from_result(result, camera_name=config.camera_name, alpha=alpha)
    edges = recording_edges(result, reader, config, node_params, image_topic)  # as the node would publish them
    report = build_report(result, solved.views, summary, reader, config, truth, comparison, status, left_out, edges)
    write_camera_yaml(args.output, calibration)
    if args.report:
        atomic_write(args.report, json.dumps(report, indent=1) + "\n")
    joint = write_joint(Path(args.output).parent, report["calibrated_joint"])
    print(f"wrote {args.output}" + (f" and {args.report}" if args.report else "") + (f" and {joint}" if joint else ""))
    return 0
