"""ChArUco corners through whichever ArUco API this OpenCV offers.

OpenCV >= 4.7 has ``cv2.aruco.CharucoDetector``; 4.6 (opencv-contrib) has
the free functions ``detectMarkers`` and ``interpolateCornersCharuco``. Both
report a corner only where both markers beside it are found.
:func:`_find_charuco_corners` returns the corners as ``(M, 2)`` float64
pixels ``(u, v)`` of the image given, with their ``(M,)`` ids, which index
:attr:`~camcal_ros.core.targets.Charuco.object_points`.
:func:`_marker_candidates` counts the square outlines the marker detector
considered (accepted or not): the evidence that a board too small for the
search image could be there.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .targets import Charuco

#: whether this OpenCV (>= 4.7) has ``cv2.aruco.CharucoDetector``; 4.6
#: (opencv-contrib) has the free functions instead. The default API of
#: :func:`~camcal_ros.core.detection.detect` (``DetectorPaths.charuco_detector``).
HAS_CHARUCO_DETECTOR: bool = hasattr(cv2, "aruco") and hasattr(cv2.aruco, "CharucoDetector")


def _legacy_aruco() -> Any:
    """``cv2.aruco`` for the OpenCV 4.6 contrib free functions (``CharucoBoard_create``,
    ``detectMarkers``, ...): typed ``Any`` because the stubs of a newer OpenCV, which
    the type checker reads, no longer declare them. Only the 4.6 branches use it."""
    return cv2.aruco


def _charuco_backend(board: Charuco, modern: bool):
    """OpenCV board and detector objects for ``board``; built per call (microseconds)
    so that concurrent callers never share a detector."""
    aruco = cv2.aruco
    dictionary = aruco.getPredefinedDictionary(getattr(aruco, board.dictionary))
    size = (board.squares_x, board.squares_y)
    if modern:
        cv_board = aruco.CharucoBoard(size, board.square_size_m, board.marker_size_m, dictionary)
        charuco_params = aruco.CharucoParameters()
        # a corner is reported only when both markers beside it are found (OpenCV's
        # default, stated here because the 4.6 branch passes the same number)
        charuco_params.minMarkers = 2
        detector = aruco.CharucoDetector(cv_board, charuco_params, aruco.DetectorParameters())
        return cv_board, detector, dictionary, None
    legacy = _legacy_aruco()
    cv_board = legacy.CharucoBoard_create(
        board.squares_x, board.squares_y, board.square_size_m, board.marker_size_m, dictionary
    )
    return cv_board, None, dictionary, legacy.DetectorParameters_create()


def _find_charuco_corners(image: np.ndarray, board: Charuco, modern: bool):
    """``(corners (M, 2), ids (M,), n_markers)`` in ``image`` via the chosen OpenCV API."""
    cv_board, detector, dictionary, params = _charuco_backend(board, modern)
    if modern:
        corners, ids, _marker_corners, marker_ids = detector.detectBoard(image)
    else:
        marker_corners, marker_ids, _ = _legacy_aruco().detectMarkers(image, dictionary, parameters=params)
        if marker_ids is None or len(marker_ids) == 0:
            return None, None, 0
        _n, corners, ids = _legacy_aruco().interpolateCornersCharuco(
            marker_corners, marker_ids, image, cv_board, minMarkers=2
        )
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or corners is None or len(ids) == 0:
        return None, None, n_markers
    return np.asarray(corners, np.float64).reshape(-1, 2), np.asarray(ids, np.int64).ravel(), n_markers


def _marker_candidates(image: np.ndarray, board: Charuco, modern: bool) -> int:
    """Markers found plus square candidates rejected by the ArUco detector in ``image``.

    A board whose markers are too small to decode in a downscaled image still
    leaves dozens of rejected square candidates (a 1600x1200 frame shrunk to
    640x480 with 24 px squares: 2 markers, 73 rejected); clutter leaves a few.
    """
    _cv_board, _detector, dictionary, params = _charuco_backend(board, modern)
    if modern:
        _corners, ids, rejected = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters()).detectMarkers(
            image
        )
    else:
        _corners, ids, rejected = _legacy_aruco().detectMarkers(image, dictionary, parameters=params)
    return (0 if ids is None else len(ids)) + (0 if rejected is None else len(rejected))
