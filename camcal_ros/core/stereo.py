"""Stereo rectification of a calibrated camera pair, as ``stereo_image_proc`` consumes it.

Given two cameras and ``T_cam0_cam1`` (camera 1's optical frame in camera 0's),
rectification rotates both image planes onto one plane parallel to the
baseline so that a scene point lands on the same image row in both rectified
images; the rectified cameras share one camera matrix ``K'`` and

    P_0 = K' [I | 0],    P_1 = K' [I | (-B, 0, 0)^T]  (horizontal rig)

so ``P_1[0, 3] = -f' B`` with ``B`` the baseline in metres. This is Bouguet's
construction as ``cv2.stereoRectify`` implements it (each camera rotated by
half the relative rotation, then both about the baseline; ``CALIB_ZERO_DISPARITY``:
equal principal points), which is also what ROS' ``camera_calibration`` runs
for a stereo pair; ``alpha`` (``rectify_alpha``) scales ``K'`` between
keeping only valid pixels (0) and keeping every source pixel (1). Fisheye
(``equidistant``) pairs use ``cv2.fisheye.stereoRectify`` (``balance = alpha``).

The CameraInfo of camera i then carries ``R = R_i`` (raw camera frame ->
rectified frame) and ``P = P_i``.

OpenCV's ``R, T`` arguments map camera 0's frame into camera 1's
(``p_1 = R p_0 + T``): they are ``T_cam1_cam0``.

The check (:func:`rectified_row_errors`): undistort each camera's points,
rotate by ``R_i``, project by ``P_i``; matching corners must agree in ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigurationError, InvalidInputError
from .intrinsics import Distortion, Intrinsics
from .projection import undistort_points
from .transforms import invert_transform

__all__ = ["StereoRectification", "stereo_rectify", "rectify_points", "rectified_row_errors"]


@dataclass(frozen=True, eq=False)
class StereoRectification:
    """Rectification of a stereo pair.

    Attributes
    ----------
    R0, R1 : (3, 3) arrays
        Rotation of each raw optical frame into its rectified frame
        (CameraInfo ``R``).
    P0, P1 : (3, 4) arrays
        Projection matrices of the rectified images (CameraInfo ``P``), pixels;
        ``P1[0, 3] = -f' B`` (horizontal) or ``P1[1, 3] = -f' B`` (vertical rig).
    Q : (4, 4) array
        Disparity-to-depth matrix (``cv2.reprojectImageTo3D``), metres.
    baseline_m : float
        ``B``, the distance between the optical centres.
    alpha : float
        The ``rectify_alpha`` used.
    image_size : (width, height)
    """

    R0: np.ndarray
    R1: np.ndarray
    P0: np.ndarray
    P1: np.ndarray
    Q: np.ndarray
    baseline_m: float
    alpha: float
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        for name in ("R0", "R1", "P0", "P1", "Q"):
            value = np.array(getattr(self, name), dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def vertical(self) -> bool:
        """True when the rectified cameras are stacked in ``y`` (``P1[1, 3] != 0``)."""
        return abs(self.P1[1, 3]) > abs(self.P1[0, 3])


def _opencv_distortion(distortion: Distortion) -> np.ndarray:
    return distortion.as_array() if distortion.model != "none" else np.zeros(5)


def stereo_rectify(
    intrinsics0: Intrinsics,
    distortion0: Distortion,
    intrinsics1: Intrinsics,
    distortion1: Distortion,
    image_size,
    T_cam0_cam1,
    alpha: float = 0.0,
) -> StereoRectification:
    """Rectify a stereo pair (module docstring).

    Parameters
    ----------
    intrinsics0, distortion0, intrinsics1, distortion1
        The raw cameras (pixels).
    image_size : (width, height)
        Both cameras' (rectification needs one size, as OpenCV's).
    T_cam0_cam1 : (4, 4) array
        Camera 1's optical frame in camera 0's, metres.
    alpha : float
        0..1: 0 keeps only valid pixels (ROS' default), 1 every source pixel.

    Raises
    ------
    InvalidInputError
        ``T_cam0_cam1`` not rigid, zero baseline, ``alpha`` outside [0, 1].
    ConfigurationError
        One camera ``equidistant`` and the other not.
    """
    import cv2

    if not 0.0 <= float(alpha) <= 1.0:
        raise InvalidInputError(f"rectify alpha must be in [0, 1], got {alpha}")
    T_cam1_cam0 = invert_transform(np.asarray(T_cam0_cam1, dtype=float))
    # contiguous copies: OpenCV refuses strided views
    R, T = np.ascontiguousarray(T_cam1_cam0[:3, :3]), np.ascontiguousarray(T_cam1_cam0[:3, 3])
    baseline = float(np.linalg.norm(T))
    if baseline < 1e-9:
        raise InvalidInputError("the two cameras share one optical centre (zero baseline); they cannot be rectified")
    size = (int(image_size[0]), int(image_size[1]))
    fisheye = (distortion0.model == "equidistant", distortion1.model == "equidistant")
    if fisheye[0] != fisheye[1]:
        raise ConfigurationError(
            "stereo rectification needs both cameras fisheye (equidistant) or neither, got "
            f"{distortion0.model} and {distortion1.model}; calibrate both with the same kind of model"
        )
    if fisheye[0]:
        R0, R1, P0, P1, Q = cv2.fisheye.stereoRectify(
            intrinsics0.K,
            distortion0.as_array().reshape(4, 1),
            intrinsics1.K,
            distortion1.as_array().reshape(4, 1),
            size,
            R,
            T.reshape(3, 1),
            cv2.CALIB_ZERO_DISPARITY,
            balance=float(alpha),
        )
    else:
        R0, R1, P0, P1, Q, _roi0, _roi1 = cv2.stereoRectify(
            intrinsics0.K,
            _opencv_distortion(distortion0),
            intrinsics1.K,
            _opencv_distortion(distortion1),
            size,
            R,
            T.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=float(alpha),
        )
    return StereoRectification(R0, R1, P0, P1, Q, baseline, float(alpha), size)


def rectify_points(uv, intrinsics: Intrinsics, distortion: Distortion, R: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Raw pixels (N, 2) -> rectified pixels (N, 2): undistort, rotate by ``R``, project by ``P[:, :3]``."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    xy = undistort_points(uv, intrinsics, distortion)
    rays = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(R).T
    h = rays @ np.asarray(P)[:, :3].T
    return h[:, :2] / h[:, 2:3]


def _matches(obj0: np.ndarray, obj1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the target points present in both views (matched by position, 1 um grid)."""
    key0 = {tuple(np.round(p * 1e6).astype(np.int64)): i for i, p in enumerate(obj0)}
    pairs = [(key0[k], j) for j, p in enumerate(obj1) if (k := tuple(np.round(p * 1e6).astype(np.int64))) in key0]
    if not pairs:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    i0, i1 = zip(*pairs)
    return np.array(i0), np.array(i1)


def rectified_row_errors(
    rect: StereoRectification,
    intrinsics0: Intrinsics,
    distortion0: Distortion,
    intrinsics1: Intrinsics,
    distortion1: Distortion,
    object_points,
    image_points,
) -> np.ndarray:
    """Row disagreement ``v_0 - v_1`` (pixels) of every target point both cameras saw.

    Parameters
    ----------
    rect : StereoRectification
    object_points, image_points : ``[camera][view]`` lists (two cameras) of arrays or None
        As :func:`~camcal_ros.core.rig.calibrate_rig_planar` takes them; points
        are matched between the cameras by their target coordinates.

    Returns
    -------
    (M,) array
        ``u`` differences instead for a vertical rig (``rect.vertical``).
    """
    if len(object_points) != 2 or len(image_points) != 2:
        raise InvalidInputError("rectified_row_errors needs the observations of exactly two cameras")
    axis = 0 if rect.vertical else 1
    out = []
    for o0, i0, o1, i1 in zip(object_points[0], image_points[0], object_points[1], image_points[1]):
        if o0 is None or o1 is None or i0 is None or i1 is None:
            continue
        a, b = _matches(np.asarray(o0, dtype=float), np.asarray(o1, dtype=float))
        if not len(a):
            continue
        r0 = rectify_points(np.asarray(i0)[a], intrinsics0, distortion0, rect.R0, rect.P0)
        r1 = rectify_points(np.asarray(i1)[b], intrinsics1, distortion1, rect.R1, rect.P1)
        out.append(r0[:, axis] - r1[:, axis])
    return np.concatenate(out) if out else np.zeros(0)
