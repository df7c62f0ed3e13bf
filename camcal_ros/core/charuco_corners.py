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

Legacy boards (``Charuco.legacy_pattern``; OpenCV < 4.6, calib.io) are the one
place where the two APIs need different code, kept in :func:`_charuco_backend`:
OpenCV >= 4.7 has ``CharucoBoard.setLegacyPattern``; 4.6 has neither that nor
the legacy layout, so its board is emulated (see :func:`_legacy_board_46`).
A board printed in the other layout than configured is recognised from the
markers found (:func:`_check_layout`) and reported, never given wrong ids.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import cv2
import numpy as np

from .errors import DetectionError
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
    """``(OpenCV board, detector or None, dictionary, 4.6 detector parameters or None,
    corner id map or None)`` for ``board``; built per call (microseconds) so that
    concurrent callers never share a detector. The id map (4.6 legacy boards only)
    turns the OpenCV board's corner ids into ``board``'s (-1: not a corner of it)."""
    aruco = cv2.aruco
    dictionary = aruco.getPredefinedDictionary(getattr(aruco, board.dictionary))
    size = (board.squares_x, board.squares_y)
    if modern:
        cv_board = aruco.CharucoBoard(size, board.square_size_m, board.marker_size_m, dictionary)
        if board.legacy_pattern:
            cv_board.setLegacyPattern(True)  # OpenCV >= 4.7 (4.6 has no such call: _legacy_board_46)
        charuco_params = aruco.CharucoParameters()
        # a corner is reported only when both markers beside it are found (OpenCV's
        # default, stated here because the 4.6 branch passes the same number)
        charuco_params.minMarkers = 2
        detector = aruco.CharucoDetector(cv_board, charuco_params, aruco.DetectorParameters())
        return cv_board, detector, dictionary, None, None
    legacy = _legacy_aruco()
    if board.legacy_pattern and board.differs_from_legacy:
        cv_board, id_map = _legacy_board_46(board, dictionary)
        return cv_board, None, dictionary, legacy.DetectorParameters_create(), id_map
    cv_board = legacy.CharucoBoard_create(
        board.squares_x, board.squares_y, board.square_size_m, board.marker_size_m, dictionary
    )
    return cv_board, None, dictionary, legacy.DetectorParameters_create(), None


def _legacy_board_46(board: Charuco, dictionary) -> tuple[Any, np.ndarray]:
    """An OpenCV 4.6 board that finds the legacy layout of ``board``, and its corner id map.

    The legacy layout's markers sit on the squares with ``a + b`` even, those of
    4.6's (current) layout on ``a + b`` odd: shifted by one column, the legacy
    board is part of a current board one square wider, ``(squares_x + 1,
    squares_y)``, whose square ``(a + 1, b)`` is the legacy square ``(a, b)``.
    That board's markers get the legacy ids (``setIds``); those of its extra
    first column, which is not printed, get ids no dictionary has, so they are
    never found, and the corners beside them -- one marker short of the two
    ``interpolateCornersCharuco`` needs -- are never reported. The wider board's
    inner corner ``(a + 1, b)`` is the legacy corner ``(a, b)``: same pixels,
    ids mapped by the returned ``(squares_x * (squares_y - 1),)`` array.
    """
    sx, sy = board.squares_x, board.squares_y
    wide = _legacy_aruco().CharucoBoard_create(sx + 1, sy, board.square_size_m, board.marker_size_m, dictionary)
    col, row = (index.ravel() for index in np.meshgrid(np.arange(sx + 1), np.arange(sy)))
    white = (col + row) % 2 == 1  # 4.6's white squares, row-major as its marker ids
    legacy_ids = board.marker_of_square  # (sy, sx), -1 on black squares
    never_printed = 1 << 20  # above every dictionary's size (the largest holds 2320 markers)
    ids = [
        int(legacy_ids[bi, ai - 1]) if ai >= 1 else never_printed + k
        for k, (ai, bi) in enumerate(zip(col[white], row[white]))
    ]
    wide.setIds(np.asarray(ids, dtype=np.int32))
    corner_a, corner_b = np.meshgrid(np.arange(sx), np.arange(sy - 1))  # the wide board's inner corners
    id_map = np.where(corner_a >= 1, corner_b * (sx - 1) + corner_a - 1, -1).ravel()
    return wide, id_map


def _find_charuco_corners(image: np.ndarray, board: Charuco, modern: bool):
    """``(corners (M, 2), ids (M,), n_markers)`` in ``image`` via the chosen OpenCV API.

    Raises
    ------
    DetectionError
        The markers found are arranged as the other layout (legacy or current)
        places them, not as ``board`` does (see :func:`_check_layout`).
    """
    cv_board, detector, dictionary, params, id_map = _charuco_backend(board, modern)
    if modern:
        corners, ids, marker_corners, marker_ids = detector.detectBoard(image)
    else:
        marker_corners, marker_ids, _ = _legacy_aruco().detectMarkers(image, dictionary, parameters=params)
        if marker_ids is None or len(marker_ids) == 0:
            return None, None, 0
        _n, corners, ids = _legacy_aruco().interpolateCornersCharuco(
            marker_corners, marker_ids, image, cv_board, minMarkers=2
        )
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if n_markers >= _LAYOUT_CHECK_MIN_MARKERS and board.differs_from_legacy:
        _check_layout(board, marker_corners, marker_ids)
    if ids is None or corners is None or len(ids) == 0:
        return None, None, n_markers
    corners = np.asarray(corners, np.float64).reshape(-1, 2)
    ids = np.asarray(ids, np.int64).ravel()
    if id_map is not None:
        ids = id_map[ids]
        corners, ids = corners[ids >= 0], ids[ids >= 0]
        if len(ids) == 0:
            return None, None, n_markers
    return corners, ids, n_markers


#: fewest markers that tell the layouts apart: two squares map onto any two by a homography
_LAYOUT_CHECK_MIN_MARKERS = 3
#: a layout fits when the homography through its marker corners misses them by less than
#: this fraction of the imaged marker side (RMS); the wrong layout misses by about a square
_LAYOUT_FIT_FRACTION = 0.25


@functools.lru_cache(maxsize=8)
def _other_layout(board: Charuco) -> Charuco:
    return dataclasses.replace(board, legacy_pattern=not board.legacy_pattern)


def _layout_misfit(board: Charuco, ids: np.ndarray, image_corners: np.ndarray) -> float:
    """RMS px by which the best plane-to-image homography through ``board``'s corners of
    markers ``ids`` misses the ``(M, 4, 2)`` image corners found."""
    obj = board.marker_corners[ids][:, :, :2].reshape(-1, 2)
    uv = image_corners.reshape(-1, 2)
    H, _ = cv2.findHomography(obj, uv, 0)
    if H is None:
        return float("inf")
    proj = cv2.perspectiveTransform(obj[None], H)[0]
    return float(np.sqrt(np.mean(np.sum((proj - uv) ** 2, axis=1))))


def _check_layout(board: Charuco, marker_corners, marker_ids) -> None:
    """Raise DetectionError when the markers found fit the other layout and not ``board``'s.

    Both layouts use the same marker ids on different squares, so a board of the
    other layout yields plausible-looking markers whose corners
    ``interpolateCornersCharuco`` would place on the wrong squares. The marker
    corners themselves tell: a plane-to-image homography fits them to a fraction
    of a pixel in the right layout and misses by about a square in the wrong one.
    """
    ids = np.asarray(marker_ids, np.int64).ravel()
    image_corners = np.asarray(marker_corners, np.float64).reshape(-1, 4, 2)
    on_board = ids < board.num_markers
    ids, image_corners = ids[on_board], image_corners[on_board]
    if len(ids) < _LAYOUT_CHECK_MIN_MARKERS:
        return
    side_px = float(np.median(np.linalg.norm(np.roll(image_corners, 1, axis=1) - image_corners, axis=2)))
    own = _layout_misfit(board, ids, image_corners)
    if own <= _LAYOUT_FIT_FRACTION * side_px:
        return
    other = _layout_misfit(_other_layout(board), ids, image_corners)
    if other > _LAYOUT_FIT_FRACTION * side_px:
        return  # neither fits: markers of some other board, not a layout mix-up
    if board.legacy_pattern:
        raise DetectionError(
            f"the ChArUco markers found are laid out as OpenCV >= 4.6 prints {board.squares_x}x{board.squares_y} "
            "boards (top-left square black), not in the legacy layout configured: set target.legacy_pattern: "
            "false (camcal: no --legacy-pattern; Charuco(..., legacy_pattern=False))"
        )
    raise DetectionError(
        f"the ChArUco markers found are laid out as OpenCV < 4.6 and calib.io print {board.squares_x}x"
        f"{board.squares_y} boards (legacy layout: top-left square white, carrying marker 0): set "
        "target.legacy_pattern: true (camcal: --legacy-pattern; Charuco(..., legacy_pattern=True))"
    )


def _marker_candidates(image: np.ndarray, board: Charuco, modern: bool) -> int:
    """Markers found plus square candidates rejected by the ArUco detector in ``image``.

    A board whose markers are too small to decode in a downscaled image still
    leaves dozens of rejected square candidates (a 1600x1200 frame shrunk to
    640x480 with 24 px squares: 2 markers, 73 rejected); clutter leaves a few.
    """
    _cv_board, _detector, dictionary, params, _id_map = _charuco_backend(board, modern)
    if modern:
        _corners, ids, rejected = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters()).detectMarkers(
            image
        )
    else:
        _corners, ids, rejected = _legacy_aruco().detectMarkers(image, dictionary, parameters=params)
    return (0 if ids is None else len(ids)) + (0 if rejected is None else len(rejected))
