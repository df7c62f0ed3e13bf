"""Session configuration: one frozen value built from the node's ROS parameters.

The defaults live here and only here; ``config/camcal.yaml`` mirrors
:meth:`SessionConfig.to_params` (a test checks they agree) and ``camcal synth``
writes recordings that fit them (topics, a 9x6 chessboard of 25 mm squares).

Parameters may come nested (as a YAML params file holds them) or dotted (as
``rclpy`` lists them: ``target.square_size``). :meth:`SessionConfig.from_params`
checks everything at once and raises one :class:`ConfigurationError` listing every
problem, so a user fixes the file in one go, before any image is collected.

Parameter reference (units in the names' docstrings below):

==========================  =====================================================
``image_topic``             sensor_msgs/Image topic
``pose_topic``              geometry_msgs/PoseStamped of the tracked target (known_pose)
``mode``                    ``known_pose`` (poses from motion capture) or ``planar``
``target.*``                pattern, cols, rows, square_size, marker_size, dictionary, legacy_pattern
``model``, ``fix``          distortion model and parameters held fixed
``pose_sync_tolerance_s``   max time from an image to each pose bracketing it
``gates.*``                 acceptance gates of a calibration result
``selection.*``             per-frame view acceptance
``pose_noise``, ...         noise of the tracked poses: auto (estimated), fixed, exact
``robust_loss``, ...        outlier handling of the solver
``output_dir``, ...         where files go and how the node behaves
==========================  =====================================================

The node's own parameters (QoS, transports, calibration_url, ...; see
:data:`NODE_PARAMETERS`) may sit in the same params file: they are checked
here too (type, choices, range) but do not change the session, so the
offline ``camcal calibrate --params config/camcal.yaml`` reads the file the
node reads.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigurationError, FileFormatError
from .intrinsics import DISTORTION_COEFFICIENTS, INTRINSIC_NAMES

#: Calibration target patterns (names as ROS' camera_calibration ``--pattern`` uses them).
PATTERNS: tuple[str, ...] = ("chessboard", "charuco", "circles", "acircles", "circle_grid_marked")

#: Calibration modes.
MODES: tuple[str, ...] = ("known_pose", "planar")

#: Robust losses of the solver (``"none"``: least squares).
ROBUST_LOSSES: tuple[str, ...] = ("none", "huber", "cauchy")

#: Noise models of the tracked poses (known_pose mode), see ``SessionConfig.pose_noise``.
POSE_NOISE: tuple[str, ...] = ("auto", "fixed", "exact")
#: ``pose_type`` values: a pose topic's message type, or ``tf`` (the TF tree on /tf and /tf_static).
POSE_TYPES: tuple[str, ...] = ("PoseStamped", "TransformStamped", "tf")
#: ``camera_mount`` values: eye-to-hand (static camera) or eye-in-hand (camera on the tracked frame).
CAMERA_MOUNTS: tuple[str, ...] = ("static", "tracked")

#: Where each camera's directory is when ``output_dir`` is empty (the default).
DEFAULT_OUTPUT_ROOT = "~/.ros/camcal"

#: ROS-level parameters every node may carry; never an error, never used here.
_ROS_PARAMETERS: tuple[str, ...] = ("use_sim_time", "start_type_description_service")
_ROS_PARAMETER_PREFIXES: tuple[str, ...] = ("qos_overrides.",)


@dataclass(frozen=True)
class NodeParameter:
    """One parameter of the node itself (not of the session).

    Attributes
    ----------
    default : bool, int, float or str
        Also fixes the parameter's type.
    description : str
        What ``ros2 param describe`` shows.
    choices : tuple of str
        Allowed values of a string parameter (empty: any).
    value_range : tuple, optional
        ``(low, high)`` inclusive bounds of a number.
    read_only : bool
        Fixed after start (most are: changing them mid-run makes no sense).
    """

    default: Any
    description: str
    choices: tuple[str, ...] = ()
    value_range: tuple[float, float] | None = None
    read_only: bool = True


#: The node's own parameters, defined here once: the node declares them from this
#: table, ``config/camcal.yaml`` lists them, and :func:`build_config` accepts
#: (and checks) them in a params file, so the offline CLI reads the node's file.
NODE_PARAMETERS: dict[str, NodeParameter] = {
    "image_transport": NodeParameter(
        "raw",
        "raw: sensor_msgs/Image on image_topic; compressed: sensor_msgs/CompressedImage on <image_topic>/compressed",
        choices=("raw", "compressed"),
    ),
    "image_reliability": NodeParameter(
        "auto",
        "QoS reliability of the image subscription: auto (reliable when every publisher offers "
        "reliable, else best_effort, as rosbag2 records), best_effort (matches every publisher) or reliable",
        choices=("auto", "best_effort", "reliable"),
    ),
    "pose_type": NodeParameter(
        "PoseStamped",
        "message type on pose_topic: PoseStamped or TransformStamped; tf: T_world_tracked looked up in /tf and "
        "/tf_static from world_frame to tracked_frame (both required), pose_topic unused",
        choices=POSE_TYPES,
    ),
    "pose_reliability": NodeParameter(
        "auto",
        "QoS reliability of the pose subscription: auto (as image_reliability), best_effort or reliable",
        choices=("auto", "best_effort", "reliable"),
    ),
    "camera_info_topic": NodeParameter(
        "",
        "optional sensor_msgs/CameraInfo of the camera driver (reported in ~/status); empty: not subscribed",
    ),
    "calibration_url": NodeParameter(
        "",
        "calibration loaded and published at start if the file exists (file:///path.yaml, "
        "package://pkg/path.yaml; ${NAME}, ${ROS_HOME}); an unreadable file is reported and skipped",
    ),
    "set_camera_info_service": NodeParameter(
        "/camera/set_camera_info", "sensor_msgs/SetCameraInfo service of the camera driver, called by /camcal/commit"
    ),
    "commit_timeout_s": NodeParameter(
        5.0,
        "seconds /camcal/commit waits for the driver's service and its answer",
        value_range=(0.1, 300.0),
        read_only=False,
    ),
    "status_period_s": NodeParameter(1.0, "period of ~/status, seconds", value_range=(0.05, 60.0)),
    "rectify_alpha": NodeParameter(
        0.0,
        "0: the rectified image (P) keeps only valid pixels; 1: every source pixel",
        value_range=(0.0, 1.0),
        read_only=False,
    ),
    "tracked_frame": NodeParameter(
        "",
        "TF name of the tracked body (carrying the target, or the camera with camera_mount: tracked); "
        "pose_type tf: the frame looked up; empty: the pose messages' child_frame_id (TransformStamped) or 'tracked'",
    ),
    "target_frame": NodeParameter("calibration_target", "TF name of the target frame (T_tracked_target)"),
    "image_topics": NodeParameter(
        (),
        "camera rig: one sensor_msgs/Image topic per camera, calibrated jointly (camera 0 is the rig frame); "
        "empty: one camera on image_topic",
    ),
    "camera_names": NodeParameter(
        (),
        "camera rig: each camera's name (~/<name>/camera_info, <name>.yaml); empty: each image topic's namespace",
    ),
    "set_camera_info_services": NodeParameter(
        (),
        "camera rig: each camera driver's sensor_msgs/SetCameraInfo service, called by ~/commit; "
        "empty: /<name>/set_camera_info",
    ),
    "publish_tf": NodeParameter(
        True, "publish the calibrated transforms on /tf_static (false: ~/extrinsic only, the TF tree untouched)"
    ),
    "tf_child_frame": NodeParameter(
        "",
        "frame the camera's calibrated transform is published to, e.g. camera_link: world (camera_mount "
        "tracked: tracked_frame) -> tf_child_frame, composed with the URDF's tf_child_frame -> optical_frame "
        "from /tf_static, so that edge keeps its one parent; empty: the optical frame",
    ),
    "journal": NodeParameter(
        True,
        "append every accepted view to output_dir/journal_NNNN.mcap as it is accepted (on disk "
        "within 1 s), so that resume: true after a crash loses at most the last second",
    ),
}


# What ``ros2 param describe`` says of each session parameter, and the bounds rclpy
# enforces on top of the checks of :func:`build_config` (only bounds that are simple facts).
_SESSION_DOCS: dict[str, tuple[str, tuple[float, float] | None]] = {
    "image_topic": ("sensor_msgs/Image topic", None),
    "pose_topic": ("pose of the tracked target (known_pose mode)", None),
    "mode": ("known_pose: target poses from motion capture; planar: poses estimated per view", None),
    "target.pattern": (
        "chessboard | charuco | circles | acircles | circle_grid_marked (circles, the first one larger: "
        "its order follows that circle at any roll)",
        None,
    ),
    "target.cols": ("inner corners (circles; ChArUco: squares) per row", (2, 1000)),
    "target.rows": ("inner corners (circles; ChArUco: squares) per column", (2, 1000)),
    "target.square_size": ("square side / circle spacing, metres", None),
    "target.marker_size": ("ChArUco marker side, metres", None),
    "target.dictionary": ("ChArUco dictionary by name (DICT_5X5_100) or OpenCV id ('5')", None),
    "target.legacy_pattern": (
        "ChArUco board made with OpenCV < 4.6 or by calib.io (setLegacyPattern: top-left square white; "
        "differs for an even row count)",
        None,
    ),
    "target.search_max_side": (
        "longer side of the image the target is searched in, pixels (finer where a target is suspected); "
        "0: full resolution",
        (0, 100000),
    ),
    "model": ("distortion model: none | plumb_bob | rational_polynomial | equidistant", None),
    "fix": ("parameters held fixed (fx fy cx cy skew, or the model's coefficients); a list or 'a, b'", None),
    "pose_sync_tolerance_s": ("both poses bracketing an image must be this close to its stamp, seconds", None),
    "pending_timeout_s": ("how long an image waits for a later pose, seconds", None),
    "no_pose_warning_s": ("known_pose: status warns after this long with images but no poses, seconds", None),
    "pose_time_offset_s": (
        "known_pose: pose stamps run this much later than the images' (another clock), seconds; subtracted "
        "from each pose stamp; ~/status pose_lag_s estimates it",
        (-10.0, 10.0),
    ),
    "rig_sync_tolerance_s": (
        "camera rigs: frames of different cameras are one rig view when their stamps agree within this, seconds",
        None,
    ),
    "gates.max_rms_px": ("gate: RMS reprojection error, pixels per 2-D point", None),
    "gates.max_rel_std_f": ("gate: 1-sigma of fx, fy relative to their value", None),
    "gates.min_coverage": ("gate: fraction of the image grid cells hit by corners", (0.0, 1.0)),
    "gates.min_views": ("gate: fewest views used", (1, 100000)),
    "gates.max_baseline_std_mm": (
        "rig gate: 1-sigma of each camera's baseline from the first camera (the larger of formal and "
        "cross-validated), millimetres; 0: off",
        None,
    ),
    "selection.min_sharpness": ("1 / edge width in px (in focus: 0.5-1); 0 disables", None),
    "selection.max_motion_px": ("a view needs mean corner motion since the previous detection below this, px", None),
    "selection.motion_window_s": (
        "... and that detection this recent (> frame interval), seconds; frames further apart than this are "
        "isolated stills (known_pose: the poses must show them still); 0 disables",
        None,
    ),
    "selection.min_view_difference": ("L1 distance in (x, y, size, skew) to every accepted view", None),
    "selection.min_pose_translation_m": ("known_pose: a pose closer than this (metres) ...", None),
    "selection.min_pose_rotation_deg": ("... and this (degrees) to an accepted one is a duplicate", None),
    "selection.min_points": ("fewest detected points per view", None),
    "selection.max_views": ("most views kept", (1, 100000)),
    "check.alpha": ("~/check: family-wise false-alarm level of the drift check (Holm), in (0, 1)", None),
    "check.min_views": ("~/check: fewer views since the last reset: cannot tell", (1, 100000)),
    "check.noise_tolerance": (
        "~/check: corner noise up to this factor times the calibration's is not drift (it varies with distance, "
        "tilt, light), >= 1",
        None,
    ),
    "output_dir": ("every file is written inside this directory; empty: ~/.ros/camcal/<camera_name>", None),
    "camera_name": ("camera_name of the written YAML", None),
    "queue_size": ("frames waiting for detection; the oldest is dropped when full", (1, 1000)),
    "optical_frame": (
        "CameraInfo.header.frame_id; empty: the accepted images' frame (else camera_optical_frame)",
        None,
    ),
    "world_frame": ("frame of the poses; empty: the accepted poses' frame (else world)", None),
    "estimate_target_offset": ("known_pose: also estimate T_tracked_target", None),
    "camera_mount": (
        "known_pose: static (camera fixed in the world, target on the tracked frame) | tracked (eye-in-hand: "
        "camera on the tracked frame, target fixed in the world; T_world_target always estimated)",
        None,
    ),
    "trust_poses": ("known_pose: fuse the tracked poses (true) or average per-view poses (false)", None),
    "pose_noise": (
        "known_pose: tracked-pose noise auto (estimated) | fixed (pose_sigma_m, pose_sigma_deg) | exact",
        None,
    ),
    "pose_sigma_m": ("pose_noise fixed: 1-sigma per axis of the tracked position, metres", None),
    "pose_sigma_deg": ("pose_noise fixed: 1-sigma per axis of the tracked orientation, degrees", None),
    "pose_noise_expected_m": (
        "pose_noise auto: the tracker's 1-sigma position accuracy per axis (its spec), metres; an estimate "
        "over twice this is a warning (a model error hiding as pose noise); 0: no check",
        None,
    ),
    "pose_noise_expected_deg": (
        "pose_noise auto: the tracker's 1-sigma orientation accuracy per axis, degrees; as pose_noise_expected_m",
        None,
    ),
    "robust_loss": ("solver loss per point: none | huber | cauchy", None),
    "robust_scale_px": ("scale of the robust loss, pixels", None),
    "outlier_k_sigma": (
        "reject points beyond k times the robust noise estimate (a view losing half its points is left out "
        "and reported); 0: no rejection",
        None,
    ),
    "resume": ("start from the views journaled in output_dir (journal_NNNN.mcap; else observations.npz)", None),
}


@dataclass(frozen=True)
class ParameterSpec:
    """One row of the parameter table (see :func:`parameter_table`)."""

    name: str
    default: Any
    description: str
    value_range: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True
    node_only: bool = False


def parameter_table() -> list[ParameterSpec]:
    """Every parameter, once: the session's (defaults from :class:`SessionConfig`), then the node's.

    The node declares its ROS parameters from this table, ``camcal params``
    prints it (the README's table is that output; a test compares them), and a
    test checks ``config/camcal.yaml`` lists exactly these names.
    """
    rows = []
    for name, default in SessionConfig().to_flat_params().items():
        description, value_range = _SESSION_DOCS.get(name, ("", None))
        rows.append(ParameterSpec(name, default, description, value_range))
    for name, spec in NODE_PARAMETERS.items():
        rows.append(
            ParameterSpec(name, spec.default, spec.description, spec.value_range, spec.choices, spec.read_only, True)
        )
    return rows


def parameter_table_markdown() -> str:
    """The parameter table as Markdown (what README.md shows between its parameter markers)."""

    def shown(value: Any) -> str:
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, (list, tuple)):
            return "[" + ", ".join(map(str, value)) + "]"
        return f"'{value}'" if value == "" else str(value)

    lines = ["| parameter | default | range | what |", "|---|---|---|---|"]
    for row in parameter_table():
        bounds = f"{row.value_range[0]:g} .. {row.value_range[1]:g}" if row.value_range else ""
        where = " (node only)" if row.node_only else ""
        settable = "" if row.read_only else " Settable at run time."
        text = row.description.replace("|", "\\|")
        lines.append(f"| `{row.name}` | `{shown(row.default)}` | {bounds} | {text}{where}{settable} |")
    return "\n".join(lines) + "\n"


def node_parameter_defaults() -> dict[str, Any]:
    """``{name: default}`` of :data:`NODE_PARAMETERS` as ``config/camcal.yaml`` lists them (lists as lists)."""
    return {name: list(p.default) if isinstance(p.default, tuple) else p.default for name, p in NODE_PARAMETERS.items()}


@dataclass(frozen=True)
class TargetConfig:
    """Calibration target.

    Attributes
    ----------
    pattern : str
        One of :data:`PATTERNS`.
    cols, rows : int
        Inner corners (chessboard), circles (circle grids) or squares (ChArUco)
        per row and per column.
    square_size : float
        Square side (circle spacing) in metres.
    marker_size : float
        ChArUco marker side in metres (ChArUco only).
    dictionary : str
        ChArUco ArUco dictionary by name, e.g. ``"DICT_5X5_100"``, or by OpenCV's
        id as text (``"5"``; ChArUco only).
    legacy_pattern : bool
        ChArUco board in the layout of OpenCV < 4.6 and calib.io
        (:class:`~camcal_ros.core.targets.Charuco` ``legacy_pattern``).
    search_max_side : int
        Longer side, pixels, of the image the detector searches the target in
        (``search_max_side`` of :func:`camcal_ros.core.detection.detect`); 0
        searches at full resolution. Not part of :meth:`to_dict`: it changes
        how the target is found, not which target it is.
    """

    pattern: str = "chessboard"
    cols: int = 9
    rows: int = 6
    square_size: float = 0.025
    marker_size: float = 0.0
    dictionary: str = ""
    legacy_pattern: bool = False
    search_max_side: int = 640

    @property
    def detect_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`camcal_ros.core.detection.detect` (``search_max_side``; 0: None)."""
        return {"search_max_side": self.search_max_side or None}

    def to_dict(self) -> dict[str, Any]:
        """The dict :func:`camcal_ros.core.targets.target_from_config` takes."""
        out: dict[str, Any] = {
            "pattern": self.pattern,
            "cols": self.cols,
            "rows": self.rows,
            "square_size": self.square_size,
        }
        if self.pattern == "charuco":
            out["marker_size"] = self.marker_size
            if self.dictionary:
                out["dictionary"] = self.dictionary
            out["legacy_pattern"] = self.legacy_pattern
        return out


@dataclass(frozen=True)
class GateConfig:
    """A calibration is accepted only if it passes every gate.

    Attributes
    ----------
    max_rms_px : float
        Largest RMS reprojection error, pixels per 2-D point.
    max_rel_std_f : float
        Largest 1-sigma uncertainty of fx and fy relative to their values (0.01 = 1 %).
    min_coverage : float
        Smallest fraction of image grid cells that corners must have hit, 0..1.
    min_views : int
        Fewest accepted views.
    max_baseline_std_mm : float
        Rigs only: largest 1-sigma of each baseline (camera 0 to camera k), mm,
        the larger of the formal and the cross-validated one
        (:func:`camcal_ros.core.rig.rig_gate_failures`); 0 turns the gate off.
    """

    max_rms_px: float = 1.0
    max_rel_std_f: float = 0.01
    min_coverage: float = 0.6
    min_views: int = 10
    max_baseline_std_mm: float = 1.0


@dataclass(frozen=True)
class CheckConfig:
    """The node's ``~/check``: a drift check of the views since the last reset.

    Attributes
    ----------
    alpha : float
        Family-wise false-alarm level in (0, 1) (``alpha`` of
        :func:`camcal_ros.core.drift_check.check_views`).
    min_views : int
        Fewer views: "cannot tell".
    noise_tolerance : float
        ``noise_tolerance`` of :func:`camcal_ros.core.drift_check.check_views`.
    """

    alpha: float = 0.01  # drift_check.DEFAULT_ALPHA (a test keeps them equal)
    min_views: int = 4  # drift_check.DEFAULT_MIN_VIEWS
    noise_tolerance: float = 1.25  # drift_check.DEFAULT_NOISE_TOLERANCE


@dataclass(frozen=True)
class SelectionConfig:
    """Per-frame view acceptance (see :mod:`camcal_ros.core.selection`).

    Attributes
    ----------
    min_sharpness : float
        Frames whose ``Detection.sharpness`` (``1 / edge_width_px``, 1/px; an
        in-focus board gives 0.5-1) is below this are rejected as blurred; the
        default 0.2 rejects edges wider than 5 px. 0 disables the test.
    max_motion_px : float
        Reject a frame whose corners moved more than this (mean, pixels) since the
        previous detection.
    motion_window_s : float
        A frame is taken only if confirmed still: the previous detection is at
        most this much older and within ``max_motion_px``; the first detection
        after a longer gap is only the reference (``unconfirmed motion``). Keep
        it above the frame interval. Frames further apart than this (no frame
        in between) are isolated stills, taken without it (in known-pose mode
        only if the poses show the tracked frame still; :mod:`.selection`);
        0 switches the motion test off.
    min_view_difference : float
        Smallest L1 distance, in ROS camera_calibration's normalised
        ``(x, y, size, skew)`` view parameters, to every accepted view.
    min_pose_translation_m, min_pose_rotation_deg : float
        known_pose mode: a view whose target pose is within both of these of an
        accepted view's pose is a duplicate.
    min_points : int
        Fewest detected points a view must have (partial ChArUco detections).
    max_views : int
        Stop accepting views beyond this many (bounded memory and solve time).
    """

    min_sharpness: float = 0.2
    max_motion_px: float = 2.0
    motion_window_s: float = 0.5
    min_view_difference: float = 0.15
    min_pose_translation_m: float = 0.02
    min_pose_rotation_deg: float = 2.0
    min_points: int = 6
    max_views: int = 200


@dataclass(frozen=True)
class SessionConfig:
    """Everything a calibration session needs, validated.

    Attributes
    ----------
    image_topic, pose_topic : str
        Topics of the images and of the tracked target's pose.
    mode : str
        ``"known_pose"`` (target poses from motion capture; estimates intrinsics
        and ``T_camera_world``) or ``"planar"`` (Zhang; poses estimated per view).
    target : TargetConfig
    model : str
        Distortion model, a ``sensor_msgs/CameraInfo`` name.
    fix : tuple of str
        Parameters held at their initial value (``skew``, ``k3``, ...).
    pose_sync_tolerance_s : float
        An image gets a pose only if poses bracket its stamp and both are within
        this many seconds of it.
    pending_timeout_s : float
        How long an image waits for a pose that brackets it.
    no_pose_warning_s : float
        known_pose mode: after this long with images but no poses, status says so.
    pose_time_offset_s : float
        known_pose mode: how much later the pose stamps run than the images' for the
        same instant (a tracker on another clock), seconds; subtracted from every pose
        stamp. The session estimates it from the data (``status()["pose_lag_s"]``).
    rig_sync_tolerance_s : float
        Camera rigs: frames of different cameras are one rig view (one instant)
        when their stamps differ by at most this, seconds (hardware-triggered
        cameras agree to microseconds; free-running 30 Hz ones by up to 16 ms).
    gates : GateConfig
    selection : SelectionConfig
    check : CheckConfig
    output_dir : str
        Every file the session writes goes inside this directory (``~`` expanded);
        empty (the default): ``~/.ros/camcal/<camera_name>/``, so that two cameras
        never share one (:data:`DEFAULT_OUTPUT_ROOT`).
    camera_name : str
        ``camera_name`` of the written YAML.
    queue_size : int
        Subscription depth of the node.
    optical_frame : str
        ``CameraInfo.header.frame_id``; empty: the image header's frame.
    world_frame : str
        Frame of the poses; empty: taken from the first pose's header.
    estimate_target_offset : bool
        known_pose mode: also estimate ``T_tracked_target`` (the board is not
        exactly where the tracked body's origin is).
    camera_mount : str
        known_pose mode: ``"static"`` (eye-to-hand: the camera is fixed in the
        world, the target rides on the tracked frame) or ``"tracked"``
        (eye-in-hand: the camera rides on the tracked frame, the target is fixed
        in the world; solves ``T_camera_tracked`` and always ``T_world_target``).
    trust_poses : bool
        known_pose mode: fuse the tracked poses into the solve (True; how much
        they are trusted is ``pose_noise``) or calibrate with per-view poses and
        average (False).
    pose_noise : str
        known_pose mode, noise of the tracked poses: ``"auto"`` (estimated from
        the data by variance components; the reported uncertainty includes it),
        ``"fixed"`` (``pose_sigma_m`` / ``pose_sigma_deg``) or ``"exact"``
        (poses taken as exact: fastest, honest only for a tracker far better
        than the images).
    pose_sigma_m, pose_sigma_deg : float
        ``pose_noise: fixed``: 1-sigma per axis of the tracked frame's position
        (metres, world frame) and orientation (degrees, about its origin).
    pose_noise_expected_m, pose_noise_expected_deg : float
        ``pose_noise: auto``: what the tracker's spec says its 1-sigma per axis
        is. An estimate over twice either is reported: the images disagree with
        the poses beyond tracker noise, which is how a model error (a wrong
        square size, a too simple lens model, an unestimated offset) looks
        while the RMS stays low. 0 switches that check off.
    robust_loss : str
        Per-point loss of the solver: ``"none"`` (least squares), ``"huber"``
        or ``"cauchy"`` (scale ``robust_scale_px``).
    robust_scale_px : float
        Scale of the robust loss, pixels.
    outlier_k_sigma : float
        Points farther than this many times the robustly estimated noise are
        rejected, and a view that loses half its points (a wrong pose, a
        mismatched detection) is left out and reported; 0 turns rejection off.
    resume : bool
        Start from the views saved in ``output_dir``. The node reads its journals
        (``journal_NNNN.mcap``, every view as it was accepted) or, without one,
        ``observations.npz``; a :class:`~camcal_ros.core.session.CalibrationSession`
        on its own reads ``observations.npz`` (the core does not read MCAP).
    """

    image_topic: str = "/camera/image_raw"
    pose_topic: str = "/target_pose"
    mode: str = "known_pose"
    target: TargetConfig = field(default_factory=TargetConfig)
    model: str = "plumb_bob"
    fix: tuple[str, ...] = ("skew",)
    pose_sync_tolerance_s: float = 0.05
    pending_timeout_s: float = 1.0
    no_pose_warning_s: float = 5.0
    pose_time_offset_s: float = 0.0
    rig_sync_tolerance_s: float = 0.005
    gates: GateConfig = field(default_factory=GateConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    check: CheckConfig = field(default_factory=CheckConfig)
    output_dir: str = ""
    camera_name: str = "camera"
    queue_size: int = 5
    optical_frame: str = ""
    world_frame: str = ""
    estimate_target_offset: bool = False
    camera_mount: str = "static"
    trust_poses: bool = True
    pose_noise: str = "auto"
    pose_sigma_m: float = 0.0
    pose_sigma_deg: float = 0.0
    # 1 mm / 0.1 deg: a robot arm's absolute accuracy or a mocap system's, with margin
    pose_noise_expected_m: float = 0.001
    pose_noise_expected_deg: float = 0.1
    robust_loss: str = "none"
    robust_scale_px: float = 1.0
    # 5 sigma: a Gaussian 2-D residual exceeds it with probability exp(-12.5) ~ 4e-6,
    # so clean data loses nothing, while a view with a wrong pose (residuals of
    # tens of pixels) is found and left out.
    outlier_k_sigma: float = 5.0
    resume: bool = False

    @property
    def solver_options(self) -> dict[str, Any]:
        """Keyword arguments of the solvers for ``robust_loss``, ``robust_scale_px``, ``outlier_k_sigma``."""
        return {
            "robust_loss": None if self.robust_loss == "none" else self.robust_loss,
            "robust_scale_px": self.robust_scale_px,
            "outlier_k_sigma": self.outlier_k_sigma if self.outlier_k_sigma > 0 else None,
        }

    @property
    def pose_noise_options(self) -> dict[str, Any]:
        """``pose_sigma_m`` / ``pose_sigma_rad`` of ``calibrate_known_poses`` for ``pose_noise``."""
        if self.pose_noise == "auto":
            return {"pose_sigma_m": "auto", "pose_sigma_rad": "auto"}
        if self.pose_noise == "fixed":
            return {"pose_sigma_m": self.pose_sigma_m, "pose_sigma_rad": math.radians(self.pose_sigma_deg)}
        return {"pose_sigma_m": None, "pose_sigma_rad": None}

    @property
    def output_path(self) -> Path:
        """``output_dir`` with ``~`` expanded; empty: ``~/.ros/camcal/<camera_name>`` (sanitised)."""
        if not self.output_dir:
            from .camera_yaml import sanitize_camera_name

            return Path(DEFAULT_OUTPUT_ROOT).expanduser() / sanitize_camera_name(self.camera_name)
        return Path(self.output_dir).expanduser()

    def validate(self) -> SessionConfig:
        """Check a directly constructed config as :meth:`from_params` would; returns ``self``.

        Raises
        ------
        ConfigurationError
            Listing every problem found.
        """
        build_config(self.to_params())
        return self

    def to_params(self) -> dict[str, Any]:
        """Nested parameter dict (the ``ros__parameters`` of a params file)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                out[f.name] = dataclasses.asdict(value)
            elif isinstance(value, tuple):
                out[f.name] = list(value)
            else:
                out[f.name] = value
        return out

    def to_flat_params(self) -> dict[str, Any]:
        """Dotted parameter names -> values (what a node declares)."""
        return flatten_params(self.to_params())

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, allow_unknown: Iterable[str] = ()) -> SessionConfig:
        """Build and validate from nested or dotted parameters over the defaults.

        Parameters
        ----------
        params : mapping
            ``ros__parameters`` content; missing keys keep their defaults.
        allow_unknown : iterable of str
            Further dotted keys to ignore. The node's own parameters
            (:data:`NODE_PARAMETERS`) are always accepted (their type, choices
            and range checked, their values unused), and ROS-level ones
            (``use_sim_time``, ``qos_overrides.*``) always ignored.

        Raises
        ------
        ConfigurationError
            Listing every problem found.
        """
        return build_config(params, allow_unknown=allow_unknown)


# ----------------------------------------------------------------------------- schema

_SECTIONS: dict[str, type] = {
    "target": TargetConfig,
    "gates": GateConfig,
    "selection": SelectionConfig,
    "check": CheckConfig,
}


def _schema() -> dict[str, tuple[str, Any]]:
    """Dotted key -> (kind, default)."""
    schema: dict[str, tuple[str, Any]] = {}
    defaults = SessionConfig()
    for f in dataclasses.fields(SessionConfig):
        if f.name in _SECTIONS:
            section = getattr(defaults, f.name)
            for sf in dataclasses.fields(section):
                value = getattr(section, sf.name)
                schema[f"{f.name}.{sf.name}"] = (_kind(value), value)
        else:
            value = getattr(defaults, f.name)
            schema[f.name] = (_kind(value), value)
    return schema


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if isinstance(default, tuple):
        return "str_list"
    raise TypeError(f"no parameter kind for {default!r}")  # programming error in the schema


#: Deepest nesting of parameter sections accepted (the schema has 2 levels).
MAX_PARAMETER_DEPTH = 8
#: Longest rendering of a wrong value in a problem message (an alias bomb expands to megabytes).
MAX_VALUE_CHARS = 80


def flatten_params(params: Mapping[str, Any], prefix: str = "", _depth: int = 0) -> dict[str, Any]:
    """``{"target": {"cols": 9}}`` -> ``{"target.cols": 9}``; dotted keys pass through.

    Raises
    ------
    ConfigurationError
        For sections nested deeper than :data:`MAX_PARAMETER_DEPTH` (or a
        YAML alias that contains itself).
    """
    if _depth > MAX_PARAMETER_DEPTH:
        raise ConfigurationError(
            f"{prefix.rstrip('.')[:MAX_VALUE_CHARS]}: parameters nested more than {MAX_PARAMETER_DEPTH} deep "
            "(a YAML alias that refers to itself?)"
        )
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}.", _depth=_depth + 1))
        else:
            flat[name] = value
    return flat


def _shown(value: Any) -> str:
    """``repr(value)``, cut to :data:`MAX_VALUE_CHARS` (without building a huge repr first)."""
    if isinstance(value, (list, tuple, dict)) and len(value) > MAX_VALUE_CHARS:
        return f"a {type(value).__name__} of {len(value)} items"
    try:
        text = repr(value)
    except RecursionError:
        return f"a {type(value).__name__} nested too deeply to show"
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."


def _coerce(key: str, kind: str, value: Any, problems: list[str]) -> Any:
    """Convert a parameter value to its kind, or record why it cannot be."""
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        problems.append(f"{key}: must be true or false, got {_shown(value)}")
    elif kind == "int":
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        if (
            isinstance(value, numbers.Real)
            and not isinstance(value, bool)
            and math.isfinite(value)
            and float(value).is_integer()
        ):
            return int(float(value))
        problems.append(f"{key}: must be an integer, got {_shown(value)}")
    elif kind == "float":
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:  # an integer of hundreds of digits
                number = math.inf
            if math.isfinite(number):
                return number
            problems.append(f"{key}: must be finite, got {_shown(value)}")
        else:
            problems.append(f"{key}: must be a number, got {_shown(value)}")
    elif kind == "str":
        if isinstance(value, str):
            return value
        if key == "target.dictionary" and isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return str(int(value))  # a dictionary by OpenCV's id (``dictionary: 5`` in a YAML file)
        problems.append(f"{key}: must be a string, got {_shown(value)}")
    elif kind == "str_list":
        # a list, or a comma-separated string (what a command line gives)
        if isinstance(value, str):
            return tuple(p.strip() for p in value.split(",") if p.strip())
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(v.strip() for v in value if v.strip())
        problems.append(f"{key}: must be a list of names or a comma-separated string, got {_shown(value)}")
    return None


def _is_ros_parameter(key: str) -> bool:
    return key in _ROS_PARAMETERS or key.startswith(_ROS_PARAMETER_PREFIXES)


def build_config(params: Mapping[str, Any], *, allow_unknown: Iterable[str] = ()) -> SessionConfig:
    """See :meth:`SessionConfig.from_params`."""
    if not isinstance(params, Mapping):
        raise ConfigurationError(f"parameters must be a mapping, got {type(params).__name__}")
    schema = _schema()
    allowed_extra = set(allow_unknown)
    problems: list[str] = []
    values: dict[str, Any] = {key: default for key, (_kind_, default) in schema.items()}
    node_values: dict[str, Any] = {}
    for key, value in flatten_params(params).items():
        if key in NODE_PARAMETERS and key not in schema:
            _check_node_parameter(key, value, problems)
            node_values[key] = value
            continue
        if key not in schema:
            if not (_is_ros_parameter(key) or key in allowed_extra):
                close = difflib.get_close_matches(key, list(schema) + list(NODE_PARAMETERS), n=1)
                hint = f"; did you mean {close[0]}?" if close else ""
                shown_key = key if len(key) <= MAX_VALUE_CHARS else key[: MAX_VALUE_CHARS - 3] + "..."
                problems.append(f"{shown_key}: unknown parameter{hint}")
            continue
        coerced = _coerce(key, schema[key][0], value, problems)
        if coerced is not None:
            values[key] = coerced
    problems.extend(_semantic_problems(values))
    if node_values.get("pose_type") == "tf":
        # the one cross-check of a node parameter: the TF lookup needs both ends of the chain
        if values["mode"] != "known_pose":
            problems.append("pose_type: tf gives tracked poses, which only mode: known_pose uses")
        if not values["world_frame"] or not str(node_values.get("tracked_frame", "")):
            problems.append(
                "pose_type: tf needs world_frame and tracked_frame (the TF lookup world_frame -> tracked_frame, "
                "e.g. world and tool0)"
            )
    if problems:
        raise ConfigurationError(
            f"{len(problems)} configuration problem{'s' if len(problems) > 1 else ''}:\n  - " + "\n  - ".join(problems)
        )
    sections = {
        name: cls(**{k.split(".", 1)[1]: v for k, v in values.items() if k.startswith(name + ".")})
        for name, cls in _SECTIONS.items()
    }
    top = {k: v for k, v in values.items() if "." not in k}
    return SessionConfig(**top, **sections)


def _check_node_parameter(key: str, value: Any, problems: list[str]) -> None:
    """Type, choices and range of one of the node's own parameters (the value is not used here)."""
    spec = NODE_PARAMETERS[key]
    coerced = _coerce(key, _kind(spec.default), value, problems)
    if coerced is None:
        return
    if spec.choices and coerced not in spec.choices:
        problems.append(f"{key}: {_shown(coerced)} is not one of {', '.join(spec.choices)}")
    if spec.value_range is not None and not spec.value_range[0] <= coerced <= spec.value_range[1]:
        problems.append(f"{key}: {_shown(coerced)} is out of range [{spec.value_range[0]:g}, {spec.value_range[1]:g}]")


#: ``fix`` entries beyond parameter names: the solver's groups plus "distortion" and "aspect".
_FIX_SPECIAL: tuple[str, ...] = ("distortion", "aspect")
#: Fixing these needs a known start value, which a session does not have.
_FIX_NEEDS_VALUE: tuple[str, ...] = ("fx", "fy", "focal")


def fixable_parameters(model: str) -> tuple[str, ...]:
    """Names ``fix`` may list for ``model``: the intrinsics, the model's coefficients,
    and the groups of :func:`camcal_ros.core.calibrate.calibrate_planar`."""
    from .calibrate import FIX_GROUPS

    names = INTRINSIC_NAMES + DISTORTION_COEFFICIENTS.get(model, ())
    groups = tuple(g for g, members in FIX_GROUPS.items() if set(members) <= set(names))
    return names + groups + _FIX_SPECIAL


def _semantic_problems(v: dict[str, Any]) -> list[str]:
    """Every problem with the (type-correct) values, in parameter order."""
    problems: list[str] = []

    def need(condition: bool, message: str) -> None:
        if not condition:
            problems.append(message)

    need(v["mode"] in MODES, f"mode: unknown mode {_shown(v['mode'])}; use one of {', '.join(MODES)}")
    need(bool(v["image_topic"]), "image_topic: must not be empty")
    if v["mode"] == "known_pose":
        need(bool(v["pose_topic"]), "pose_topic: must not be empty in known_pose mode")

    pattern = v["target.pattern"]
    n_before = len(problems)
    need(pattern in PATTERNS, f"target.pattern: unknown pattern {_shown(pattern)}; use one of {', '.join(PATTERNS)}")
    for key in ("target.cols", "target.rows"):
        need(v[key] >= 2, f"{key}: must be at least 2, got {v[key]}")
    square = v["target.square_size"]
    need(square > 0, f"target.square_size: must be positive (metres), got {square}")
    if pattern == "charuco":
        if not v["target.dictionary"]:
            problems.append("target.dictionary: ChArUco needs an ArUco dictionary, e.g. DICT_5X5_100")
        marker = v["target.marker_size"]
        if marker <= 0:
            problems.append(f"target.marker_size: ChArUco needs a positive marker size (metres), got {marker}")
    if len(problems) == n_before:
        # The target's own checks (minimum sizes, plausible metres, dictionary
        # known and large enough) have the last word; run them now, not at the first image.
        from .targets import target_from_config

        target = TargetConfig(**{k.split(".", 1)[1]: val for k, val in v.items() if k.startswith("target.")})
        try:
            target_from_config(target.to_dict())
        except ConfigurationError as exc:
            problems.append(f"target: {exc}")

    model = v["model"]
    if model not in DISTORTION_COEFFICIENTS:
        problems.append(
            f"model: unknown distortion model {_shown(model)}; use one of {', '.join(DISTORTION_COEFFICIENTS)}"
        )
    else:
        allowed = fixable_parameters(model)
        for name in v["fix"]:
            if name in _FIX_NEEDS_VALUE:
                problems.append(
                    f"fix: {_shown(name)} needs a known value to hold, and a session starts from none; "
                    "remove it (or use 'aspect' to tie fy/fx)"
                )
            elif name not in allowed:
                hint = ""
                other = [m for m, names in DISTORTION_COEFFICIENTS.items() if name in names]
                if other:
                    hint = f" ({name} belongs to {', '.join(other)})"
                listed = " ".join(n for n in allowed if n not in _FIX_NEEDS_VALUE)
                problems.append(f"fix: {_shown(name)} is not a parameter of model {model}{hint}; it has {listed}")

    for key in ("pose_sync_tolerance_s", "pending_timeout_s", "no_pose_warning_s", "rig_sync_tolerance_s"):
        need(v[key] > 0, f"{key}: must be positive (seconds), got {v[key]}")
    need(
        abs(v["pose_time_offset_s"]) <= 10.0,
        f"pose_time_offset_s: must be within +-10 s, got {v['pose_time_offset_s']} (fix the clocks instead)",
    )
    side = v["target.search_max_side"]
    need(side == 0 or side >= 64, f"target.search_max_side: must be 0 (full resolution) or at least 64, got {side}")
    need(0.0 < v["check.alpha"] < 1.0, f"check.alpha: must be a probability in (0, 1), got {v['check.alpha']}")
    need(v["check.min_views"] >= 1, f"check.min_views: must be at least 1, got {v['check.min_views']}")
    need(
        math.isfinite(v["check.noise_tolerance"]) and v["check.noise_tolerance"] >= 1.0,
        f"check.noise_tolerance: a factor >= 1 on the calibration's corner noise, got {v['check.noise_tolerance']}",
    )
    need(v["gates.max_rms_px"] > 0, f"gates.max_rms_px: must be positive, got {v['gates.max_rms_px']}")
    need(v["gates.max_rel_std_f"] > 0, f"gates.max_rel_std_f: must be positive, got {v['gates.max_rel_std_f']}")
    need(0.0 <= v["gates.min_coverage"] <= 1.0, f"gates.min_coverage: must be in [0, 1], got {v['gates.min_coverage']}")
    need(v["gates.min_views"] >= 1, f"gates.min_views: must be at least 1, got {v['gates.min_views']}")
    need(
        v["gates.max_baseline_std_mm"] >= 0,
        f"gates.max_baseline_std_mm: must be >= 0 (millimetres; 0 turns the gate off), got {v['gates.max_baseline_std_mm']}",
    )

    need(
        v["selection.min_sharpness"] >= 0, f"selection.min_sharpness: must be >= 0, got {v['selection.min_sharpness']}"
    )
    need(
        v["selection.max_motion_px"] > 0,
        f"selection.max_motion_px: must be positive, got {v['selection.max_motion_px']}",
    )
    need(
        v["selection.motion_window_s"] >= 0,
        f"selection.motion_window_s: must be >= 0, got {v['selection.motion_window_s']}",
    )
    need(
        v["selection.min_view_difference"] >= 0,
        f"selection.min_view_difference: must be >= 0, got {v['selection.min_view_difference']}",
    )
    need(
        v["selection.min_pose_translation_m"] >= 0,
        f"selection.min_pose_translation_m: must be >= 0, got {v['selection.min_pose_translation_m']}",
    )
    need(
        v["selection.min_pose_rotation_deg"] >= 0,
        f"selection.min_pose_rotation_deg: must be >= 0, got {v['selection.min_pose_rotation_deg']}",
    )
    need(
        v["selection.min_points"] >= 4,
        f"selection.min_points: must be at least 4 (a homography), got {v['selection.min_points']}",
    )
    need(v["selection.max_views"] >= 1, f"selection.max_views: must be at least 1, got {v['selection.max_views']}")
    if v["selection.max_views"] >= 1 and v["gates.min_views"] > v["selection.max_views"]:
        problems.append(
            f"gates.min_views: {v['gates.min_views']} can never be reached with selection.max_views {v['selection.max_views']}"
        )

    need(
        v["robust_loss"] in ROBUST_LOSSES,
        f"robust_loss: unknown loss {_shown(v['robust_loss'])}; use one of {', '.join(ROBUST_LOSSES)}",
    )
    need(v["robust_scale_px"] > 0, f"robust_scale_px: must be positive (pixels), got {v['robust_scale_px']}")
    need(
        v["outlier_k_sigma"] == 0 or v["outlier_k_sigma"] >= 2,
        f"outlier_k_sigma: must be 0 (no rejection) or at least 2 (sigmas), got {v['outlier_k_sigma']}",
    )
    need(v["pose_noise"] in POSE_NOISE, f"pose_noise: unknown {v['pose_noise']!r}; use one of {', '.join(POSE_NOISE)}")
    # the bounds catch millimetres typed as metres; no tracker worth fusing is worse
    need(
        0.0 <= v["pose_sigma_m"] <= 0.05,
        f"pose_sigma_m: must be in [0, 0.05] metres, got {v['pose_sigma_m']} (millimetres typed as metres?)",
    )
    need(0.0 <= v["pose_sigma_deg"] <= 3.0, f"pose_sigma_deg: must be in [0, 3] degrees, got {v['pose_sigma_deg']}")
    need(
        0.0 <= v["pose_noise_expected_m"] <= 0.05,
        f"pose_noise_expected_m: must be in [0, 0.05] metres, got {v['pose_noise_expected_m']} (millimetres typed "
        "as metres?)",
    )
    need(
        0.0 <= v["pose_noise_expected_deg"] <= 3.0,
        f"pose_noise_expected_deg: must be in [0, 3] degrees, got {v['pose_noise_expected_deg']}",
    )
    if v["pose_noise"] == "fixed" and v["pose_sigma_m"] == 0 and v["pose_sigma_deg"] == 0:
        problems.append("pose_noise: fixed needs pose_sigma_m or pose_sigma_deg > 0 (or use exact / auto)")

    need(bool(v["camera_name"]), "camera_name: must not be empty")
    need(v["queue_size"] >= 1, f"queue_size: must be at least 1, got {v['queue_size']}")
    need(
        v["camera_mount"] in CAMERA_MOUNTS,
        f"camera_mount: unknown mount {_shown(v['camera_mount'])}; use one of {', '.join(CAMERA_MOUNTS)}",
    )
    if v["mode"] == "planar" and v["estimate_target_offset"]:
        problems.append("estimate_target_offset: only meaningful in known_pose mode; set it false or mode: known_pose")
    return problems


# ----------------------------------------------------------------------------- params files


def load_params_file(path: str | Path, node_name: str = "camcal") -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 params file.

    Entries under ``/**`` (every node) are merged first, then those under
    ``node_name`` or ``/node_name`` (a node's own win).

    Raises
    ------
    FileFormatError
        If the file is not a params file or has no entry for the node.
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path}: not valid YAML: {str(exc)[:500]}") from None
    except RecursionError:
        raise FileFormatError(f"{path}: YAML nested too deeply to be a params file") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise FileFormatError(f"{path}: unreadable value: {str(exc)[:200]}") from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: expected '{node_name}: {{ros__parameters: ...}}' at the top level")
    merged: dict[str, Any] = {}
    found = False
    for key in ("/**", node_name, "/" + node_name.lstrip("/")):
        entry = doc.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict) or not isinstance(entry.get("ros__parameters"), dict):
            raise FileFormatError(f"{path}: '{key}' must hold a 'ros__parameters' mapping")
        found = True
        merged = _deep_merge(merged, entry["ros__parameters"])
    if not found:
        raise FileFormatError(
            f"{path}: no parameters for node '{node_name}' (top-level keys: {', '.join(map(str, doc))})"
        )
    return merged


def _deep_merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def load_config(
    path: str | Path | None = None,
    node_name: str = "camcal",
    overrides: Mapping[str, Any] | None = None,
    *,
    allow_unknown: Iterable[str] = (),
) -> SessionConfig:
    """Defaults, then the params file (if given), then ``overrides`` (nested or dotted)."""
    params: dict[str, Any] = {}
    if path is not None:
        params = flatten_params(load_params_file(path, node_name))
    if overrides:
        params.update(flatten_params(overrides))
    return SessionConfig.from_params(params, allow_unknown=allow_unknown)


def format_params_file(config: SessionConfig, node_name: str = "/**") -> str:
    """A ROS 2 params file holding every parameter of ``config`` (keyed ``/**``: any node name)."""
    import yaml

    return yaml.safe_dump(
        {node_name: {"ros__parameters": config.to_params()}}, sort_keys=False, default_flow_style=False
    )
