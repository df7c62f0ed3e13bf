"""ROS parameter descriptors of the node's parameters, and how a wrong override is named.

Every parameter the node declares gets a descriptor (type, description,
read-only, range), as ros2/examples declare theirs, so ``ros2 param describe``
documents it and rclpy refuses a wrongly typed or out-of-range value itself.
The parameters are defined once in the core, so that config/camcal.yaml and
the offline CLI know them too: the session's in
:meth:`camcal_ros.core.config.SessionConfig.to_flat_params` (described and
ranged here), the node's own in :data:`camcal_ros.core.config.NODE_PARAMETERS`
(which carry their description and range). What a descriptor cannot say
(choices, typos, rules across parameters) the node and the core check, and
name in one ConfigurationError.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

__all__ = [
    "SESSION_DESCRIPTIONS",
    "SESSION_RANGES",
    "TYPE_NAMES",
    "coerce_override",
    "parameter_descriptor",
    "parameter_type",
]

# Ranges of session parameters that rclpy enforces on top of the core's checks
# (which give the messages); only bounds that are simple facts.
SESSION_RANGES: dict[str, tuple] = {
    "gates.min_coverage": (0.0, 1.0),
    "queue_size": (1, 1000),
    "target.cols": (2, 1000),
    "target.rows": (2, 1000),
    "gates.min_views": (1, 100000),
    "selection.max_views": (1, 100000),
}

# What ``ros2 param describe`` says of a session parameter; one not listed here
# says "see config/camcal.yaml".
SESSION_DESCRIPTIONS: dict[str, str] = {
    "image_topic": "sensor_msgs/Image topic",
    "pose_topic": "pose of the tracked target (known_pose mode)",
    "mode": "known_pose: target poses from motion capture; planar: poses estimated per view",
    "target.pattern": "chessboard | charuco | circles | acircles",
    "target.cols": "inner corners (circles; ChArUco: squares) per row",
    "target.rows": "inner corners (circles; ChArUco: squares) per column",
    "target.square_size": "square side / circle spacing, metres",
    "target.marker_size": "ChArUco marker side, metres",
    "target.dictionary": "ChArUco dictionary, e.g. DICT_5X5_100",
    "model": "distortion model: none | plumb_bob | rational_polynomial | equidistant",
    "fix": "parameters held fixed (fx fy cx cy skew, or the model's coefficients)",
    "pose_sync_tolerance_s": "both poses bracketing an image must be this close to its stamp, seconds",
    "pending_timeout_s": "how long an image waits for a later pose, seconds",
    "no_pose_warning_s": "known_pose: status warns after this long with images but no poses, seconds",
    "output_dir": "every file /camcal/save writes goes inside this directory",
    "camera_name": "camera_name of the written YAML",
    "queue_size": "frames waiting for detection; the oldest is dropped when full",
    "optical_frame": "CameraInfo.header.frame_id; empty: the image header's (else camera_optical_frame)",
    "world_frame": "frame of the poses; empty: the first pose's header (else world)",
    "estimate_target_offset": "known_pose: also estimate T_tracked_target",
    "trust_poses": "known_pose: fuse the tracked poses (true) or average per-view poses (false)",
    "pose_noise": "known_pose: tracked-pose noise auto (estimated) | fixed (pose_sigma_m, pose_sigma_deg) | exact",
    "pose_sigma_m": "pose_noise fixed: 1-sigma per axis of the tracked position, metres",
    "pose_sigma_deg": "pose_noise fixed: 1-sigma per axis of the tracked orientation, degrees",
    "robust_loss": "solver loss per point: none | huber | cauchy",
    "robust_scale_px": "scale of the robust loss, pixels",
    "outlier_k_sigma": "reject points beyond k times the robust noise estimate (a view losing half its "
    "points is left out and reported); 0: no rejection",
    "resume": "start from the views journaled in output_dir (journal_NNNN.mcap; else observations.npz)",
}


def parameter_type(value: Any) -> int:
    """The ``ParameterType`` of a default value (a list is a string array)."""
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)):
        return ParameterType.PARAMETER_STRING_ARRAY
    raise TypeError(f"no ROS parameter type for {value!r}")  # programming error


def parameter_descriptor(
    name: str, default: Any, description: str, read_only: bool, value_range: tuple | None
) -> ParameterDescriptor:
    """The descriptor of parameter ``name``, typed by ``default``; ``value_range`` is ``(low, high)`` or None."""
    kind = parameter_type(default)
    descriptor = ParameterDescriptor(name=name, type=kind, description=description, read_only=read_only)
    if value_range is not None:
        low, high = value_range
        if kind == ParameterType.PARAMETER_INTEGER:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
            ]
    return descriptor


#: How a parameter type is named in "must be ..., got ...".
TYPE_NAMES = {
    ParameterType.PARAMETER_BOOL: "a boolean",
    ParameterType.PARAMETER_INTEGER: "an integer",
    ParameterType.PARAMETER_DOUBLE: "a number",
    ParameterType.PARAMETER_STRING: "a string",
    ParameterType.PARAMETER_STRING_ARRAY: "a list of strings",
}


def coerce_override(kind: int, value: Any) -> Any:
    """An override of the wrong but harmless type, converted as the offline CLI takes it; else None.

    ``3`` for a double; for a list of strings: an empty list of any type, and
    "not set" (what rcl makes of ``fix: []`` in a params file), as ``[]``, and a
    string as its comma- or space-separated items (``"skew, k3"``).
    """
    if kind == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == ParameterType.PARAMETER_STRING_ARRAY:
        if value is None:
            return []
        if isinstance(value, str):
            return [item for item in value.replace(",", " ").split() if item]
        if isinstance(value, (list, tuple)) and len(value) == 0:
            return []  # "fix: []" from the command line: an empty byte/integer array
    return None
