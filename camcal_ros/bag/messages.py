"""Plain-Python ROS messages for recordings, and conversions of decoded ones.

Builders return nested ``dict`` messages that :class:`~camcal_ros.bag.writer.BagWriter`
encodes with our pure-Python CDR encoder (:mod:`.cdr`; no ROS needed).
Converters accept any message-like object with the ROS field names: the objects
``mcap_ros2`` decodes, real rclpy messages, or these dicts.

Frames: ``pose_stamped_message(T_world_tracked, ...)`` carries the pose of the
tracked frame in ``header.frame_id`` (``world``); :func:`pose_to_matrix` returns
the same ``T_world_tracked``, mapping tracked-frame points into world.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import pose_validation as _pose_validation
from ..core.errors import InvalidInputError
from ..core.image_encoding import image_from_buffer, image_to_buffer
from ..core.intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics

__all__ = [
    "field",
    "stamp_to_ns",
    "ns_to_stamp",
    "header_message",
    "image_message",
    "camera_info_message",
    "pose_stamped_message",
    "transform_stamped_message",
    "tf_message",
    "image_to_array",
    "pose_to_matrix",
    "camera_info_to_model",
]


def field(message: Any, name: str) -> Any:
    """``message.name`` for objects, ``message[name]`` for dict messages."""
    if isinstance(message, dict):
        return message[name]
    return getattr(message, name)


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(field(stamp, "sec")) * 1_000_000_000 + int(field(stamp, "nanosec"))


def ns_to_stamp(stamp_ns: int) -> dict:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` dict (nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def header_message(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": ns_to_stamp(stamp_ns), "frame_id": str(frame_id)}


def image_message(image: np.ndarray, stamp_ns: int, frame_id: str, encoding: str = "mono8") -> dict:
    """``sensor_msgs/msg/Image`` from an array (see :func:`~camcal_ros.core.image_encoding.image_to_buffer`)."""
    width, height, step, data = image_to_buffer(image, encoding)
    return {
        "header": header_message(stamp_ns, frame_id),
        "height": height,
        "width": width,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": step,
        "data": data,
    }


def camera_info_message(
    intrinsics: Intrinsics,
    distortion: Distortion,
    image_size: tuple[int, int],
    stamp_ns: int,
    frame_id: str,
) -> dict:
    """``sensor_msgs/msg/CameraInfo`` of a monocular camera (R = I, P = [K | 0]).

    ``Distortion("none")`` gives ``distortion_model: ""`` and ``d: []``, what
    ``camera_info_manager`` publishes for a camera it has no calibration for (the
    nominal camera_info of ``camcal synth``). A calibrated camera without
    distortion is ``plumb_bob`` with zeros, as the node publishes it
    (:func:`~camcal_ros.core.camera_yaml.camera_info_distortion`).

    Parameters
    ----------
    image_size : (width, height)
    """
    width, height = (int(v) for v in image_size)
    K = intrinsics.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return {
        "header": header_message(stamp_ns, frame_id),
        "height": height,
        "width": width,
        "distortion_model": "" if distortion.model == "none" else distortion.model,
        "d": [float(c) for c in distortion.coefficients],
        "k": [float(v) for v in K.ravel()],
        "r": [float(v) for v in np.eye(3).ravel()],
        "p": [float(v) for v in P.ravel()],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def _pose_fields(T: np.ndarray) -> tuple[dict, dict]:
    from ..core.transforms import matrix_to_quaternion

    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(f"pose must be a finite (4, 4) transform, got shape {T.shape}")
    x, y, z, w = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
    t = [float(v) for v in T[:3, 3]]
    return {"x": t[0], "y": t[1], "z": t[2]}, {"x": x, "y": y, "z": z, "w": w}


def pose_stamped_message(T_frame_child: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    """``geometry_msgs/msg/PoseStamped``: the pose of a child frame in ``frame_id``.

    Parameters
    ----------
    T_frame_child : (4, 4)
        Maps child-frame points into ``frame_id`` (e.g. ``T_world_tracked``).
    """
    position, orientation = _pose_fields(T_frame_child)
    return {
        "header": header_message(stamp_ns, frame_id),
        "pose": {"position": position, "orientation": orientation},
    }


def transform_stamped_message(T_parent_child: np.ndarray, stamp_ns: int, parent_frame: str, child_frame: str) -> dict:
    """``geometry_msgs/msg/TransformStamped`` (tf2 convention: child's pose in parent)."""
    translation, rotation = _pose_fields(T_parent_child)
    return {
        "header": header_message(stamp_ns, parent_frame),
        "child_frame_id": str(child_frame),
        "transform": {"translation": translation, "rotation": rotation},
    }


def tf_message(transforms: list[dict]) -> dict:
    """``tf2_msgs/msg/TFMessage`` from :func:`transform_stamped_message` dicts."""
    return {"transforms": list(transforms)}


def image_to_array(message: Any) -> np.ndarray:
    """``sensor_msgs/Image`` (decoded or rclpy) -> array in the encoding's layout.

    Returns ``(height, width)`` or ``(height, width, channels)``; see
    :func:`~camcal_ros.core.image_encoding.image_from_buffer` for the rules and errors.
    """
    return image_from_buffer(
        field(message, "encoding"),
        field(message, "width"),
        field(message, "height"),
        field(message, "step"),
        field(message, "data"),
        bool(field(message, "is_bigendian")),
    )


#: Largest accepted deviation of a pose quaternion's norm from 1 (the rule is
#: :func:`~camcal_ros.core.pose_validation.pose_to_transform`'s, which the live node
#: applies too, so a recording calibrated offline sees the poses the node saw).
QUATERNION_NORM_TOLERANCE = _pose_validation.QUATERNION_NORM_TOLERANCE


def pose_to_matrix(message: Any, quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE) -> np.ndarray:
    """(4, 4) transform from ``PoseStamped``, ``Pose``, ``TransformStamped`` or ``Transform``.

    For a PoseStamped in frame ``world`` this is ``T_world_child``; for a
    TransformStamped it is ``T_parent_child`` (``header.frame_id`` <- ``child_frame_id``).

    Raises
    ------
    InvalidInputError
        An :class:`~camcal_ros.core.pose_validation.InvalidPoseError` if a value
        is not finite, or the quaternion's norm differs from 1 by more than
        ``quaternion_tolerance`` (a quaternion within it is normalised).
    """

    def has(obj: Any, name: str) -> bool:
        return name in obj if isinstance(obj, dict) else hasattr(obj, name)

    body = message
    if has(body, "pose"):
        body = field(body, "pose")
    elif has(body, "transform"):
        body = field(body, "transform")
    if has(body, "position"):
        t, q = field(body, "position"), field(body, "orientation")
    else:
        t, q = field(body, "translation"), field(body, "rotation")
    return _pose_validation.pose_to_transform(
        [field(t, "x"), field(t, "y"), field(t, "z")],
        [field(q, "x"), field(q, "y"), field(q, "z"), field(q, "w")],
        quaternion_tolerance,
    )


def camera_info_to_model(message: Any) -> tuple[Intrinsics, Distortion, tuple[int, int]]:
    """``sensor_msgs/CameraInfo`` -> ``(Intrinsics, Distortion, (width, height))``.

    An empty ``distortion_model`` (or an all-zero ``D``) means no distortion.

    Raises
    ------
    InvalidInputError
        If K is not a valid camera matrix or the model is unknown.
    """
    K = np.asarray(list(field(message, "k")), dtype=float).reshape(3, 3)
    model = str(field(message, "distortion_model")) or "none"
    coefficients = [float(v) for v in field(message, "d")]
    if model not in DISTORTION_COEFFICIENTS:
        raise InvalidInputError(
            f"CameraInfo distortion_model {model!r} is not supported; use one of {sorted(DISTORTION_COEFFICIENTS)}"
        )
    if model == "none" and any(coefficients):
        raise InvalidInputError("CameraInfo has distortion coefficients but no distortion_model")
    return (
        Intrinsics.from_K(K),
        Distortion(model, tuple(coefficients) if model != "none" else ()),
        (int(field(message, "width")), int(field(message, "height"))),
    )
