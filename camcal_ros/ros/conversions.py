"""ROS messages <-> numpy arrays and core values.

The only module of the package that knows both ``sensor_msgs``/``geometry_msgs``
types and the core's types. Every ``*_to_*`` function that reads a message
validates it and raises :class:`RejectedMessage` (an
:class:`~camcal_ros.core.errors.InvalidInputError`) whose ``reason`` is a short
key the node counts in ``~/status`` and whose text says what was wrong.

Frames and names
----------------
``T_world_tracked`` (4, 4) maps points of the tracked body's frame into the
world frame: it is the pose a ``PoseStamped`` with ``header.frame_id = world``
carries, and the transform a ``TransformStamped`` with ``header.frame_id =
world`` and ``child_frame_id = tracked`` carries (tf2's convention:
``header.frame_id`` is the parent). Quaternions are ``(x, y, z, w)``.

Images come out in numpy's ``(row, col[, channel])`` order with the encoding's
channel order (see :mod:`camcal_ros.core.image_encoding`, which holds the
byte-layout rules shared with the recording reader).
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, Transform, TransformStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..core import image_encoding, pose_validation, transforms
from ..core.camera_yaml import CameraCalibration, camera_info_distortion
from ..core.errors import InvalidInputError
from ..core.intrinsics import DISTORTION_COEFFICIENTS, Distortion

#: Largest accepted deviation of a pose quaternion's norm from 1 (the rule lives in
#: :mod:`camcal_ros.core.pose_validation`, shared with the recording reader).
QUATERNION_NORM_TOLERANCE = pose_validation.QUATERNION_NORM_TOLERANCE


class RejectedMessage(InvalidInputError):
    """A message that cannot be used, with a short ``reason`` key for counters.

    Reasons: ``encoding``, ``size``, ``data``, ``decode``, ``non_finite``,
    ``quaternion``, ``camera_info``.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# ----------------------------------------------------------------------------- time


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


# ----------------------------------------------------------------------------- images


def image_to_numpy(msg: Image) -> np.ndarray:
    """``sensor_msgs/Image`` -> array in the encoding's layout.

    Honours ``step`` (row padding) and ``is_bigendian`` (16-bit encodings).

    Returns
    -------
    ndarray
        ``(height, width)`` or ``(height, width, channels)``, uint8 or uint16,
        channels in the encoding's order (``rgb8`` stays RGB). May be a
        read-only view of ``msg.data``.

    Raises
    ------
    RejectedMessage
        ``reason`` ``encoding`` (unknown encoding), ``size`` (zero width or
        height) or ``data`` (``step`` too small, data shorter than
        ``step * height``).
    """
    if msg.encoding not in image_encoding.ENCODINGS:
        raise RejectedMessage(
            "encoding",
            f"unsupported image encoding {msg.encoding!r}; supported: {', '.join(sorted(image_encoding.ENCODINGS))}",
        )
    if msg.width == 0 or msg.height == 0:
        raise RejectedMessage("size", f"image has zero size ({msg.width}x{msg.height})")
    try:
        return image_encoding.image_from_buffer(
            msg.encoding, msg.width, msg.height, msg.step, msg.data, bool(msg.is_bigendian)
        )
    except InvalidInputError as exc:
        raise RejectedMessage("data", str(exc)) from None


def image_to_gray(msg: Image, *, eight_bit: bool = True) -> np.ndarray:
    """``sensor_msgs/Image`` -> ``(height, width)`` gray image for detection.

    Colour images are converted to gray, Bayer mosaics debayered first (cv2).
    With ``eight_bit`` 16-bit images are reduced to their high byte (as
    cv_bridge does); without it they stay uint16, which detection rescales by
    percentile -- the better choice for 10/12-bit data in 16-bit containers,
    whose high byte is nearly black.
    """
    return image_encoding.to_gray(image_to_numpy(msg), msg.encoding, eight_bit=eight_bit)


def image_to_bgr(msg: Image) -> np.ndarray:
    """``sensor_msgs/Image`` -> ``(height, width, 3)`` BGR (Bayer debayered, mono replicated)."""
    return image_encoding.to_bgr(image_to_numpy(msg), msg.encoding)


def numpy_to_image(
    image: np.ndarray,
    encoding: str,
    frame_id: str = "",
    stamp: Time | None = None,
) -> Image:
    """Array -> ``sensor_msgs/Image`` (little-endian, unpadded rows).

    Parameters
    ----------
    image : ndarray
        ``(height, width)`` or ``(height, width, channels)`` in ``encoding``'s
        layout and dtype (uint8 for ``*8``, uint16 for ``*16``).
    encoding : str
        A ROS image encoding, e.g. ``"rgb8"``.
    frame_id : str
        ``header.frame_id`` (the camera's optical frame).
    stamp : builtin_interfaces/Time, optional

    Raises
    ------
    InvalidInputError
        If the array does not fit the encoding.
    """
    width, height, step, data = image_encoding.image_to_buffer(image, encoding)
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=0, step=step)
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.data = data
    return msg


def compressed_image_to_numpy(msg: CompressedImage) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG, PNG, ...) -> array via ``cv2.imdecode``.

    Returns
    -------
    ndarray
        As :func:`~camcal_ros.core.image_encoding.decode_compressed` returns it.

    Raises
    ------
    RejectedMessage
        ``reason`` ``data`` for an empty payload, ``decode`` when OpenCV
        cannot decode it.
    """
    try:
        return image_encoding.decode_compressed(msg.data, msg.format)
    except image_encoding.CompressedImageError as exc:  # reason: "data" or "decode"
        raise RejectedMessage(exc.reason, str(exc)) from None


def compressed_image_to_gray(msg: CompressedImage, *, eight_bit: bool = True) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` -> ``(height, width)`` gray for detection (see :func:`image_to_gray`)."""
    try:
        return image_encoding.compressed_to_gray(msg.data, msg.format, eight_bit=eight_bit)
    except image_encoding.CompressedImageError as exc:  # reason: "data" or "decode"
        raise RejectedMessage(exc.reason, str(exc)) from None


# ----------------------------------------------------------------------------- camera info


def calibration_to_camera_info(
    calibration: CameraCalibration,
    frame_id: str,
    stamp: Time | None = None,
) -> CameraInfo:
    """:class:`~camcal_ros.core.camera_yaml.CameraCalibration` -> ``sensor_msgs/CameraInfo``.

    ``binning_x = binning_y = 0`` and an all-zero ROI (full resolution), as
    ``camera_info_manager`` publishes a freshly loaded calibration.

    Parameters
    ----------
    calibration : CameraCalibration
    frame_id : str
        The camera's *optical* frame (REP 103), e.g. ``camera_optical_frame``.
    stamp : builtin_interfaces/Time, optional
        Time of the calibration.
    """
    width, height = calibration.image_size
    model, coefficients = camera_info_distortion(calibration.distortion)  # never "none": plumb_bob, zeros
    msg = CameraInfo(
        width=int(width),
        height=int(height),
        distortion_model=model,
        d=list(coefficients),
        k=np.asarray(calibration.K, dtype=np.float64).ravel(),
        r=np.asarray(calibration.R, dtype=np.float64).ravel(),
        p=np.asarray(calibration.P, dtype=np.float64).ravel(),
        binning_x=0,
        binning_y=0,
    )
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def camera_info_to_calibration(msg: CameraInfo, camera_name: str = "camera") -> CameraCalibration:
    """``sensor_msgs/CameraInfo`` -> :class:`~camcal_ros.core.camera_yaml.CameraCalibration`.

    Raises
    ------
    RejectedMessage
        ``reason`` ``camera_info``: zero size, an uncalibrated camera
        (``K`` all zero, as drivers publish before calibration), an unknown
        distortion model, or coefficients that do not fit the model.
    """
    if msg.width == 0 or msg.height == 0:
        raise RejectedMessage("camera_info", f"camera_info has zero size ({msg.width}x{msg.height})")
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RejectedMessage("camera_info", "camera_info is uncalibrated (K has no positive focal lengths)")
    model = msg.distortion_model
    if model == "" and len(msg.d) == 0:
        model = "none"
    if model not in DISTORTION_COEFFICIENTS:
        raise RejectedMessage(
            "camera_info",
            f"camera_info distortion_model {model!r} is not one of {sorted(DISTORTION_COEFFICIENTS)}",
        )
    try:
        return CameraCalibration(
            image_size=(int(msg.width), int(msg.height)),
            camera_name=camera_name,
            K=K,
            distortion=Distortion(model, tuple(float(c) for c in msg.d)),
            R=np.asarray(msg.r, dtype=np.float64).reshape(3, 3),
            P=np.asarray(msg.p, dtype=np.float64).reshape(3, 4),
        )
    except InvalidInputError as exc:
        raise RejectedMessage("camera_info", f"camera_info is not usable: {exc}") from None


# ----------------------------------------------------------------------------- poses


def _matrix(translation: tuple, quaternion: tuple, tolerance: float) -> np.ndarray:
    try:
        return pose_validation.pose_to_transform(translation, quaternion, tolerance)
    except pose_validation.InvalidPoseError as exc:  # reason: "non_finite" or "quaternion"
        raise RejectedMessage(exc.reason, str(exc)) from None


def pose_to_matrix(msg: PoseStamped | Pose, quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE) -> np.ndarray:
    """``PoseStamped``/``Pose`` -> (4, 4) ``T_world_tracked`` (metres).

    ``world`` is ``msg.header.frame_id``; the tracked body is the frame whose
    pose the message reports.

    Raises
    ------
    RejectedMessage
        ``reason`` ``non_finite`` (NaN/inf) or ``quaternion`` (norm off 1 by more
        than ``quaternion_tolerance``). A quaternion within tolerance is
        normalised.
    """
    pose = msg.pose if isinstance(msg, PoseStamped) else msg
    p, q = pose.position, pose.orientation
    return _matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), quaternion_tolerance)


def transform_to_matrix(
    msg: TransformStamped | Transform, quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE
) -> np.ndarray:
    """``TransformStamped``/``Transform`` -> (4, 4) ``T_parent_child``.

    ``parent`` is ``header.frame_id`` and ``child`` is ``child_frame_id``
    (tf2's convention), so for a tracker's output this is ``T_world_tracked``.

    Raises
    ------
    RejectedMessage
        As :func:`pose_to_matrix`.
    """
    transform = msg.transform if isinstance(msg, TransformStamped) else msg
    t, q = transform.translation, transform.rotation
    return _matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w), quaternion_tolerance)


def matrix_to_transform_stamped(
    T_parent_child: np.ndarray,
    parent_frame: str,
    child_frame: str,
    stamp: Time | None = None,
) -> TransformStamped:
    """(4, 4) ``T_parent_child`` -> ``TransformStamped`` (``header.frame_id = parent_frame``).

    Raises
    ------
    InvalidInputError
        If ``T_parent_child`` is not a finite rigid transform (rotation
        orthonormal to 1e-6, last row ``[0, 0, 0, 1]``).
    """
    T = np.asarray(T_parent_child, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(f"T_parent_child must be a finite (4, 4) array, got shape {T.shape}")
    R = T[:3, :3]
    if np.max(np.abs(R @ R.T - np.eye(3))) > 1e-6 or np.linalg.det(R) <= 0 or np.max(np.abs(T[3] - [0, 0, 0, 1])) > 0:
        raise InvalidInputError(f"T_parent_child is not a rigid transform: {T.tolist()}")
    msg = TransformStamped()
    msg.header.frame_id = parent_frame
    if stamp is not None:
        msg.header.stamp = stamp
    msg.child_frame_id = child_frame
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (float(v) for v in T[:3, 3])
    q = msg.transform.rotation
    q.x, q.y, q.z, q.w = (float(v) for v in transforms.matrix_to_quaternion(R))
    return msg
