"""Find calibration targets in images, fast enough for a 30 fps stream.

Pixel coordinates are OpenCV's: ``(u, v)`` with ``(0, 0)`` the centre of the
top-left pixel. ``image_size`` is ``(width, height)``.

This module holds the public API (:class:`Detection`, :func:`detect`,
:class:`DetectorPaths`, :func:`draw_detection`), the input conversion, and the per-target pipelines
that chain the steps below; the steps live in

- :mod:`camcal_ros.core.search_image`: the search image (step 1) and per-thread
  work arrays;
- :mod:`camcal_ros.core.chessboard_search`: finding chessboards (steps 2-4) and
  the repair of misplaced corners (step 5);
- :mod:`camcal_ros.core.charuco_corners`: ChArUco corners through the ArUco API
  of this OpenCV (step 4);
- :mod:`camcal_ros.core.circle_grids`: the blob detector for
  ``findCirclesGrid`` (step 4) and the refinement of circle centres (step 5);
- :mod:`camcal_ros.core.corner_refinement`: cornerSubPix refinement (step 5),
  the quality figures and plane-to-image homographies;
- :mod:`camcal_ros.core.target_orientation`: the ordering of the found features
  by which ids follow the printed target (see :func:`detect`).

How :func:`detect` spends its time
----------------------------------
A plain ``cv2.findChessboardCorners`` is cheap when a board is in view (1.5-3 ms
at 640x480) but costs 0.2-20 s on a frame *without* one, because it
retries up to 56 threshold and dilation variants before giving up; its
``CALIB_CB_FAST_CHECK`` does not help on cluttered scenes, whose rectangles pass
its binary pre-check. So detection runs as a cascade:

1. **search image** (``search_image``): the frame is converted to 8-bit grey
   and shrunk (``cv2.INTER_AREA``) so its longer side is at most
   ``search_max_side`` pixels;
2. **quick attempt** (chessboards, ``chessboard_search``): one
   findChessboardCorners attempt on the search image binarised by Otsu's
   threshold and dilated once (``CALIB_CB_PLAIN``), which costs under a
   millisecond at 640x480 whether it succeeds or not. A board in plain view is
   found here;
3. **locate** (chessboards when 2 fails, ``chessboard_search``): chessboard
   corners are saddle points of the grey levels. Saddles are picked out by the
   Hessian determinant, kept where the gradient vanishes, and linked into a
   lattice where neighbours have opposite polarity (the dark and light
   quadrants swap from one corner to the next). A frame with no cluster of at
   least 60 % of the board's corners is rejected without any further search.
   Looked for at half the search resolution first, then at the search
   resolution (small squares);
4. **decode** the cluster's crop (``chessboard_search``): if the cluster holds
   75-125 % of the board's corners, OpenCV's full cascade of retries on the
   crop only (its cost grows with the crop; its first attempts usually
   succeed); then, or for a sparser cluster only, single attempts as in 2
   (dilated once and twice). Small squares of a downscaled frame are decoded
   in the full-resolution crop. ChArUco and circle grids go straight to the
   ArUco/ChArUco detector (``charuco_corners``) or ``findCirclesGrid``
   (``circle_grids``) on the search image;
   **Escalation** (chessboards, ``chessboard_search._escalate``): when 2-4
   fail although a cluster holds 75-125 % of the board's corners at a spacing
   of 7 px or more, OpenCV's stronger detectors run: ``findChessboardCornersSB``
   on the cluster's crop (no flags, then NORMALIZE | EXHAUSTIVE | ACCURACY),
   then the classic cascade and SB on the whole search image, so that every
   board these find is found (tens to hundreds of ms, up to a second or two
   when all fail; board-less frames never pay it). **Finer look**: a
   downscaled search that found nothing looks again, for chessboards in the
   frame shrunk by two (squares too small for the search image leave no saddle
   lattice there; about 3 ms at 1920x1080), for ChArUco at full resolution
   when the marker detector saw a marker or 8 square outlines: a search-image
   size never costs recall;
5. **refine** at full resolution, only around the features: corners with
   ``cv2.cornerSubPix`` on a lightly smoothed crop (``corner_refinement``), the
   window sized per corner from the imaged squares and widened to 1.5 edge
   widths on blurred boards (corners from a binary image or SB, good to 1-3 px,
   and those of blurred boards get a first pass with windows half-way to the
   neighbours; a chessboard corner left off the line through its neighbours is
   refined again from their midpoint, ``chessboard_search``). Chessboards
   whose edge width is 0.12 x the corner spacing or more (blur on small
   squares, where cornerSubPix's window is squeezed between the neighbouring
   squares and drifts) are refined instead as saddle points of the smoothed
   image (``_saddle_refine``; ``Detection.refinement`` says which). Circle
   centres with a darkness-weighted centroid corrected for perspective
   (``circle_grids``);
6. **check** (chessboards and ChArUco, ``corner_consistency``): every corner
   against the position a quadratic through its 5x5 lattice neighbourhood
   predicts; one that disagrees is refined again from there with half the
   window, or dropped (``Detection.rerefined_ids``, ``dropped_ids``); a view
   with fewer than half its corners consistent is not returned. The
   prediction is a fixed linear map of the corners per board (cached), so a
   clean view costs one small matrix product.

Frame-sized work images are kept per thread and reused (a few MB per thread
at 1920x1080): allocating them afresh costs page faults worth a tenth of a
millisecond per image at 640x480.

On the rendered frames of ``bench/detection_speed.py`` a 9x6 board costs about
1.3-1.4 times plain findChessboardCorners + cornerSubPix at 640x480 (2-2.5 ms:
finding it costs about half of plain OpenCV's search, and the refinement,
orientation, quality figures and check after it about 1.4 ms against plain's
one cornerSubPix of 0.1 ms; that benchmark's stage table says where), about
as much at 1280x720 and less at 1920x1080 (where plain OpenCV searches the
whole frame), and a frame without a board 2-5 ms (plain OpenCV: 0.2-14 s).
Recall, accuracy and cost under hard conditions: ``bench/detection_recall.py``.

OpenCV without ``CALIB_CB_PLAIN`` (4.6) has no single attempts: step 2 is the
former pipeline there (``cv2.checkChessboard`` on the search image as a gate,
then the full search of the search image, as slow as plain OpenCV when the gate
passes without a board), and step 4 runs the cascade on any cluster, finding
the small boards the gate rejects. :class:`DetectorPaths` chooses these paths
(default: what the installed OpenCV offers), so that the 4.6 path can run on a
newer OpenCV too.

Smallest boards found
---------------------
Chessboard squares of about 7 px in the frame, as small as plain
``findChessboardCorners`` manages, provided they image at 5 px or more in the
search image (where saddles are looked for); squares of 8 px and less are
refined to about 0.05 px (the cornerSubPix window is then 2 px). On heavily
defocused small boards (edge width beyond about 0.4 x the square) some corners
stay 0.3-0.8 px off; ``edge_width_px`` and ``homography_rms_px`` show it.
ChArUco markers need a perimeter of 3 % of the search image's longer side
(OpenCV's ``minMarkerPerimeterRate``), circles an area of 16 px^2 (4.5 px
diameter) in the search image. Pass a larger ``search_max_side``, or ``None``
for the full frame, to find smaller boards of any kind; the no-board cost grows
with the searched area.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .charuco_corners import HAS_CHARUCO_DETECTOR, _find_charuco_corners, _marker_candidates
from .chessboard_search import HAS_SINGLE_ATTEMPTS, _board_cells, _find_chessboard, _repair_misfits
from .circle_grids import _blob_detector, _orient_marked_grid, _refine_circle_centres, ellipse_centre_offsets
from .corner_consistency import check_corners
from .corner_refinement import (
    _SUBPIX_MIN_HALF_WINDOW,
    _corner_subpix,
    _fit_homography,
    _homography_rms,
    _lattice_neighbour_distance,
    _median,
    _presmooth_sigma,
    _quality,
    _quality_on,
    _quality_patches,
    _refine_corners,
    _saddle_refine,
)
from .errors import DetectionError
from .search_image import SearchImage
from .target_orientation import _orient_chessboard, _orient_circles
from .targets import Charuco, Chessboard, CircleGrid, MarkedCircleGrid

Target = Chessboard | Charuco | CircleGrid

#: chessboards whose edge width (10-90 % rise) is at least this fraction of the
#: corner spacing are refined by the saddle estimator, the others by cornerSubPix
#: alone. Sharp boards measure 0.05-0.10 (the OpenCV sample and fisheye webcam
#: images at most 0.099), blur of 1.5 px sigma at 30 px squares 0.11-0.16, the
#: held-out camera's kind of board 0.2-0.25. Below it both estimators agree with
#: the rendered truth to about 0.03 px; above it cornerSubPix drifts. On the real
#: sample images cornerSubPix's corners are the ones OpenCV's reference matches.
_SADDLE_MIN_EDGE_PER_SPACING = 0.12

#: a view is dropped whole when fewer than this fraction of its corners agree
#: with their lattice neighbours (corner_consistency)
_MIN_CONSISTENT_FRACTION = 0.5

_EMPTY_IDS = np.zeros(0, dtype=np.int64)
_EMPTY_IDS.setflags(write=False)

#: a downscaled ChArUco search that found no marker looks again at full
#: resolution when the marker detector saw at least this many square outlines
_CHARUCO_FULL_RES_CANDIDATES = 8


@dataclass(frozen=True)
class Detection:
    """One view of a target: matched image and object points plus quality figures.

    Attributes
    ----------
    image_points : (M, 2) float64
        Feature positions ``(u, v)`` in pixels of the full-resolution image.
    object_points : (M, 3) float64
        The same features in the target frame, metres (``target.object_points[ids]``).
    ids : (M,) int64
        Indices into ``target.object_points``, ascending.
    image_size : (int, int)
        ``(width, height)`` of the image.
    method : str
        How the points were found, e.g.
        ``"chessboard: findChessboardCorners@0.50x (binary, whole frame) + cornerSubPix"``.
    partial : bool
        True if only some of the target's points were found (ChArUco).
    edge_width_px : float
        Median 10-90 % rise distance of the edges at the features, estimated as
        local contrast / steepest gradient; about ``2.56 sigma`` for a Gaussian
        blur ``sigma``. An in-focus board gives 1-2 px; motion blur or defocus
        makes it grow. Comparable to ``cv2.estimateChessboardSharpness``.
    contrast : float
        Median local black-to-white difference at the features, 8-bit grey levels.
    homography_rms_px : float
        RMS distance of the points from the best-fitting plane-to-image
        homography. Noise-level on a flat board seen by a distortion-free
        camera; lens distortion and false matches raise it.
    rerefined_ids : (R,) int64
        Ids of corners that disagreed with the position their lattice
        neighbours predict (:mod:`camcal_ros.core.corner_consistency`) and were
        refined again with a smaller window; they are in ``ids``.
    dropped_ids : (D,) int64
        Ids of corners that disagreed and could not be re-refined: they are left
        out of ``ids`` (and ``partial`` is then True). Empty for a clean view.
    refinement : str
        The sub-pixel estimator of the final positions: ``"saddle"`` (chessboards
        with adaptive windows: the saddle point of the smoothed image, see
        :func:`~camcal_ros.core.corner_refinement._saddle_refine`),
        ``"cornerSubPix"`` (a fixed ``subpix_half_window``, and ChArUco, whose
        markers sit too close to the corners for the saddle's smoothing) or
        ``"centroid"`` (circle grids).
    """

    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    image_size: tuple[int, int]
    method: str
    partial: bool
    edge_width_px: float
    contrast: float
    homography_rms_px: float
    rerefined_ids: np.ndarray = field(default_factory=lambda: _EMPTY_IDS)
    dropped_ids: np.ndarray = field(default_factory=lambda: _EMPTY_IDS)
    refinement: str = "cornerSubPix"

    @property
    def num_points(self) -> int:
        return int(len(self.ids))

    @property
    def sharpness(self) -> float:
        """``1 / edge_width_px`` (1/px): larger is sharper."""
        return 1.0 / self.edge_width_px if self.edge_width_px > 0 else float("inf")


@dataclass(frozen=True)
class DetectorPaths:
    """Which OpenCV code path :func:`detect` takes where OpenCV versions differ.

    ``DetectorPaths()`` is what the installed OpenCV offers, and what
    :func:`detect` uses when ``paths`` is None. Another value runs the other
    path where this OpenCV has it too, e.g. the OpenCV 4.6 chessboard path
    (``chessboard_single_attempts=False``) on a newer OpenCV, to compare the two
    (the tests run both paths on each stack); ``Detection.method`` names the
    path taken.

    Attributes
    ----------
    chessboard_single_attempts : bool
        Single ``findChessboardCorners`` attempts on binary images
        (``CALIB_CB_PLAIN``, absent from OpenCV 4.6): steps 2 and 4 of the
        module docstring. False: OpenCV's full cascade only, behind
        ``cv2.checkChessboard`` on the search image, as on 4.6 (same recall on
        clean views, slower on frames without a board).
    charuco_detector : bool
        ChArUco corners through ``cv2.aruco.CharucoDetector`` (OpenCV >= 4.7);
        False: ``detectMarkers`` + ``interpolateCornersCharuco`` (the 4.6
        contrib API, absent from newer OpenCV).
    """

    chessboard_single_attempts: bool = HAS_SINGLE_ATTEMPTS
    charuco_detector: bool = HAS_CHARUCO_DETECTOR


def _check_paths(paths: DetectorPaths, target) -> None:
    """Raise DetectionError if ``paths`` asks for an API this OpenCV lacks (for ``target``)."""
    if not isinstance(paths, DetectorPaths):
        raise DetectionError(f"paths must be a DetectorPaths or None, got {type(paths).__name__}")
    if isinstance(target, Chessboard) and paths.chessboard_single_attempts and not HAS_SINGLE_ATTEMPTS:
        raise DetectionError(
            f"chessboard_single_attempts=True needs cv2.CALIB_CB_PLAIN, which OpenCV {cv2.__version__} lacks; "
            "pass DetectorPaths() for what this OpenCV offers"
        )
    if isinstance(target, Charuco) and hasattr(cv2, "aruco"):
        api = "CharucoDetector" if paths.charuco_detector else "interpolateCornersCharuco"
        if not hasattr(cv2.aruco, api):
            raise DetectionError(
                f"charuco_detector={paths.charuco_detector} needs cv2.aruco.{api}, which OpenCV {cv2.__version__} "
                "lacks; pass DetectorPaths() for what this OpenCV offers"
            )


def detect(
    image: np.ndarray,
    target: Target,
    *,
    search_max_side: int | None = 640,
    subpix_half_window: int | None = None,
    min_corners: int = 6,
    paths: DetectorPaths | None = None,
) -> Detection | None:
    """Find ``target`` in ``image``.

    Parameters
    ----------
    image : ndarray
        ``(H, W)`` grey, ``(H, W, 1)``, ``(H, W, 3)`` BGR or ``(H, W, 4)`` BGRA;
        ``uint8``, or ``uint16`` (scaled so that its 99.9th percentile maps to
        255, which suits 10/12-bit data in 16-bit containers).
    target : Chessboard, Charuco or CircleGrid
    search_max_side : int or None
        Longer side of the image the target is searched in (see the module
        docstring); ``None`` searches at full resolution. Where the downscaled
        search finds nothing but saw evidence of a target (saddle points,
        ArUco square outlines), it looks again at a finer resolution, so the
        default costs no recall on small targets in large frames.
    subpix_half_window : int or None
        Fixed ``cornerSubPix`` half-window in pixels; ``None`` (default) sizes it
        per corner, ``0.3 x`` the distance to the nearest neighbouring corner but
        at least 1.5 edge widths (up to half that distance), clamped to [2, 11]
        (ChArUco: also kept off the markers).
    min_corners : int
        ChArUco only: fewest corners accepted (>= 4). Chessboards and circle grids
        are found whole or not at all.
    paths : DetectorPaths or None
        Which OpenCV code paths to take where OpenCV versions differ; None
        (default) is ``DetectorPaths()``, what the installed OpenCV offers.

    Returns
    -------
    Detection or None
        None if the target is not in view, or if fewer than half of a
        chessboard's or ChArUco board's corners agree with the positions their
        lattice neighbours predict (the view, not a few corners, is wrong).
        Corners that disagree are refined again or left out
        (``Detection.rerefined_ids``, ``Detection.dropped_ids``; a chessboard
        with dropped corners is ``partial``).

    Raises
    ------
    DetectionError
        If the image or an option is unusable (dtype, shape, empty), or
        ``paths`` asks for an OpenCV API this OpenCV lacks.

    Notes
    -----
    Chessboard ids: when one of ``cols``, ``rows`` is even and the other odd, the
    board differs from itself turned by 180 degrees, and ids follow the printed
    board (id 0 is the corner whose diagonal neighbour square towards ``-x, -y``
    is black) in every view. When both are even or both odd no image can tell the
    two orientations apart; then id 0 is chosen so that the board's ``+x`` axis
    (the mean direction of its rows) points into the right half of the image, so
    the ids of a board turned through about 90 degrees in the image may swap
    between views. Square boards (``cols == rows``) can also be read after a
    quarter turn; with an odd count the colours tell quarter turns apart, with
    an even count they do not and the ``+x`` axis is taken within 45 degrees of
    the image's ``+u``. Symmetric circle grids have no colours and follow the
    ``+x`` rule; asymmetric grids with an odd number of rows are unambiguous.
    In all cases the ordering is right-handed: a camera that sees the printed side
    finds the target's ``z`` axis pointing away from it.
    """
    if not isinstance(target, (Chessboard, Charuco, CircleGrid)):
        raise DetectionError(
            f"target must be a Chessboard, Charuco or CircleGrid (see target_from_config), got {type(target).__name__}"
        )
    if search_max_side is not None:
        search_max_side = _int_option("search_max_side", search_max_side, 64, "or None for the full frame")
    if subpix_half_window is not None:
        subpix_half_window = _int_option("subpix_half_window", subpix_half_window, 1, "or None for adaptive windows")
    min_corners = _int_option("min_corners", min_corners, 4, "(a homography needs 4 points)")
    if paths is None:
        paths = DetectorPaths()
    _check_paths(paths, target)
    gray = _to_gray8(image)
    if isinstance(target, Chessboard):
        return _detect_chessboard(gray, target, search_max_side, subpix_half_window, paths.chessboard_single_attempts)
    if isinstance(target, Charuco):
        return _detect_charuco(gray, target, search_max_side, subpix_half_window, min_corners, paths.charuco_detector)
    return _detect_circles(gray, target, search_max_side)


def _int_option(name: str, value, minimum: int, hint: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise DetectionError(f"{name} must be an integer >= {minimum} {hint}, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------- image input


def _to_gray8(image: np.ndarray) -> np.ndarray:
    """Validate ``image`` and return it as a contiguous ``(H, W)`` uint8 array."""
    if not isinstance(image, np.ndarray):
        raise DetectionError(f"image must be a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise DetectionError(f"image is empty (shape {image.shape}); pass a decoded frame")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise DetectionError(f"image must be (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA, got shape {image.shape}")
    if min(image.shape[:2]) < 16:
        raise DetectionError(f"image of {image.shape[1]}x{image.shape[0]} px is too small to hold a target")
    if image.dtype == np.uint16:
        # 10/12/16-bit data: stretch by a robust maximum (a subsample keeps this ~1 ms)
        top = float(np.percentile(image[::4, ::4], 99.9))
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(top, 1.0))
    elif image.dtype != np.uint8:
        raise DetectionError(
            f"image dtype must be uint8 or uint16, got {image.dtype}; convert float images with "
            f"(np.clip(image, 0, 1) * 255).astype(np.uint8)"
        )
    if image.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(np.ascontiguousarray(image), code)
    return np.ascontiguousarray(image)


# --------------------------------------------------------------------------- per-target pipelines


def _make_detection(
    gray,
    target,
    ids,
    uv,
    method,
    partial,
    feature_half_size,
    quality=None,
    rerefined=(),
    dropped=(),
    refinement="cornerSubPix",
) -> Detection:
    """The frozen Detection; ``quality`` is ``(edge_width_px, contrast)`` if already
    measured around these features (else measured here, with ``feature_half_size``);
    ``rerefined`` and ``dropped`` are ids (see :class:`Detection`)."""
    rerefined_ids = np.sort(np.asarray(rerefined, dtype=np.int64))
    dropped_ids = np.sort(np.asarray(dropped, dtype=np.int64))
    order = np.argsort(ids, kind="stable")
    ids = np.asarray(ids, dtype=np.int64)[order]
    uv = np.ascontiguousarray(uv[order], dtype=np.float64)
    object_points = np.array(target.object_points[ids], dtype=np.float64)
    edge_width, contrast = quality if quality is not None else _quality(gray, uv, feature_half_size)
    for a in (uv, object_points, ids, rerefined_ids, dropped_ids):
        a.setflags(write=False)
    return Detection(
        image_points=uv,
        object_points=object_points,
        ids=ids,
        image_size=(int(gray.shape[1]), int(gray.shape[0])),
        method=method,
        partial=bool(partial),
        edge_width_px=edge_width,
        contrast=contrast,
        homography_rms_px=_homography_rms(object_points[:, :2], uv),
        rerefined_ids=rerefined_ids,
        dropped_ids=dropped_ids,
        refinement=refinement,
    )


# --------------------------------------------------------------------------- chessboard


def _detect_chessboard(gray, board: Chessboard, max_side, fixed_hw, single_attempts: bool) -> Detection | None:
    search = SearchImage(gray, max_side)
    found = _find_chessboard(search, board, single_attempts)
    if found is None:
        return None
    view, corners, how = found
    corners = _orient_chessboard(view.image, corners, board)
    cells = _board_cells(board)
    uv, half_windows, quality, final, measured_at = _refine_corners(
        view,
        corners,
        cells,
        fixed_hw,
        coarse=how.startswith(("binary", "sb")),
        saddle_min_edge_per_spacing=_SADDLE_MIN_EDGE_PER_SPACING,
    )
    if fixed_hw is None and board.rows >= 3 and board.cols >= 3:
        uv = _repair_misfits(gray, uv, half_windows, board)
    ids = np.arange(len(uv))
    neighbour = _lattice_neighbour_distance(uv, cells)
    spacing = _median(neighbour)
    sigma = 0.0 if fixed_hw is not None else _presmooth_sigma(spacing)
    hw = int(_median(half_windows))
    if fixed_hw is None:
        # measured around the refined corners: around the coarse ones of a binary
        # image or SB, the patches miss the corners and the edges look sharper
        # (the same patches as in _refine_corners give the same figures)
        patches = _quality_patches(gray.shape, uv, hw)
        if quality is None or not patches.same_as(measured_at):
            quality = _quality_on(gray, patches)
    edge = quality[0] if quality is not None else float("nan")
    if not final or (fixed_hw is None and edge >= _SADDLE_MIN_EDGE_PER_SPACING * spacing):
        # Blurred edges across small squares: cornerSubPix's window is squeezed
        # between the neighbouring squares and drifts (0.1-4 px on the renders of
        # bench/detection_recall.py); the saddle of the smoothed image, from the
        # cornerSubPix start, stays within a few hundredths (corner_refinement)
        uv = _saddle_refine(gray, uv, spacing, edge)
        refinement = "saddle"

        def refine_again(seeds, rows):
            return _saddle_refine(gray, _subpix_again(gray, seeds, half_windows[rows], sigma), spacing, edge)
    else:
        refinement = "cornerSubPix"

        def refine_again(seeds, rows):
            return _subpix_again(gray, seeds, half_windows[rows], sigma)

    # the spacing of the corners before the saddle moved them by tenths of a pixel:
    # the check's limits are hundredths of it
    checked = check_corners(uv, cells, refine_again, spacing_px=neighbour)
    if np.count_nonzero(checked.keep) < _MIN_CONSISTENT_FRACTION * len(uv):
        return None  # most corners disagree with each other: the view, not a few corners, is wrong
    detector = "findChessboardCornersSB" if how.startswith("sb") else "findChessboardCorners"
    method = f"chessboard: {detector}{view.tag()} ({how}) + {refinement}"
    return _make_detection(
        gray,
        board,
        ids[checked.keep],
        checked.uv,
        method,
        len(checked.dropped) > 0,
        hw,
        quality,
        rerefined=ids[checked.rerefined],
        dropped=ids[checked.dropped],
        refinement=refinement,
    )


def _subpix_again(gray, seeds, half_windows, sigma) -> np.ndarray:
    """cornerSubPix from ``seeds`` (K, 2) px with half the former half-windows (at
    least 2): the retry of a corner that disagreed with its neighbours. Seeds
    predicted outside the frame stay there (the check then drops them)."""
    h, w = gray.shape
    inside = (seeds[:, 0] >= 0) & (seeds[:, 0] <= w - 1) & (seeds[:, 1] >= 0) & (seeds[:, 1] <= h - 1)
    out = np.array(seeds, dtype=np.float64)
    if np.any(inside):
        smaller = np.maximum(np.asarray(half_windows)[inside] // 2, _SUBPIX_MIN_HALF_WINDOW)
        out[inside] = _corner_subpix(gray, out[inside], smaller, sigma)
    return out


# --------------------------------------------------------------------------- charuco


def _detect_charuco(gray, board: Charuco, max_side, fixed_hw, min_corners, modern: bool) -> Detection | None:
    search = SearchImage(gray, max_side)
    corners, ids, n_markers = _find_charuco_corners(search.image, board, modern)
    n_all = board.object_points.shape[0]
    if search.downscaled and (ids is None or len(ids) < n_all):
        # A search-image size must not cost recall: markers too small for the
        # search image are looked for again at full resolution where the marker
        # detector saw a marker or enough square outlines for a board.
        if n_markers > 0 or _marker_candidates(search.image, board, modern) >= _CHARUCO_FULL_RES_CANDIDATES:
            full = SearchImage(gray, None)
            corners_full, ids_full, _ = _find_charuco_corners(full.image, board, modern)
            if ids_full is not None and (ids is None or len(ids_full) > len(ids)):
                search, corners, ids = full, corners_full, ids_full
    if ids is None or len(ids) < min_corners:
        return None
    nx = board.squares_x - 1
    cells = np.column_stack([ids % nx, ids // nx])
    # Corners must not all lie on one line, or they fix no homography.
    xy = board.object_points[ids, :2]
    if np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)[-1] < 0.5 * board.square_size_m:
        return None
    # cornerSubPix windows must stay off the markers, which start
    # (square - marker) / 2 from the corner along both axes.
    cap_fraction = 0.5 * (board.square_size_m - board.marker_size_m) / board.square_size_m
    uv, half_windows, quality, _, _ = _refine_corners(search, corners, cells, fixed_hw, cap_fraction=cap_fraction)
    neighbour = _lattice_neighbour_distance(uv, cells)
    sigma = 0.0 if fixed_hw is not None else _presmooth_sigma(_median(neighbour))

    def refine_again(seeds, rows):
        return _subpix_again(gray, seeds, half_windows[rows], sigma)

    checked = check_corners(uv, cells, refine_again, spacing_px=neighbour)
    kept = np.count_nonzero(checked.keep)
    if kept < min_corners or kept < _MIN_CONSISTENT_FRACTION * len(uv):
        return None
    hw = int(np.median(half_windows))
    api = "CharucoDetector" if modern else "detectMarkers + interpolateCornersCharuco"
    method = f"charuco: {api}{search.tag()} + cornerSubPix"
    partial = np.count_nonzero(checked.keep) < n_all
    return _make_detection(
        gray,
        board,
        ids[checked.keep],
        checked.uv,
        method,
        partial,
        hw,
        quality,
        rerefined=ids[checked.rerefined],
        dropped=ids[checked.dropped],
    )


# --------------------------------------------------------------------------- circle grids


def _detect_circles(gray, grid: CircleGrid, max_side) -> Detection | None:
    search = SearchImage(gray, max_side)
    blobs = _blob_detector(search.image.shape, grid)
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if grid.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    found, centres = cv2.findCirclesGrid(search.image, grid.pattern_size, flags=flags, blobDetector=blobs)
    if not found and len(blobs.detect(search.image)) >= grid.cols * grid.rows:
        # k-means clustering copes with stronger perspective but is confused by
        # clutter, so it is only the fallback, and only where enough blobs are
        found, centres = cv2.findCirclesGrid(
            search.image, grid.pattern_size, flags=flags | cv2.CALIB_CB_CLUSTERING, blobDetector=blobs
        )
    if not found or centres is None:
        return None
    centres = centres.reshape(-1, 2).astype(np.float64)
    if isinstance(grid, MarkedCircleGrid):
        ordered = _orient_marked_grid(search.image, centres, grid)  # id 0 is the large circle
    else:
        ordered = _orient_circles(centres, grid)
    if ordered is None:
        return None
    uv = search.to_full(ordered)
    assert grid.diameter_m is not None  # CircleGrid sets its default (0.4 x spacing)
    # imaged radius from the local spacing: nearest neighbour x diameter / nearest pitch
    nearest_pitch = grid.spacing_m * (np.sqrt(2.0) if grid.asymmetric else 1.0)
    diff = uv[:, None, :] - uv[None, :, :]
    dist = np.sqrt((diff**2).sum(axis=2))
    np.fill_diagonal(dist, np.inf)
    neighbour_px = dist.min(axis=1)
    radius_px = grid.radii_m / nearest_pitch * neighbour_px
    blob_centres = _refine_circle_centres(gray, uv, radius_px, neighbour_px)
    # The blob centroids are the imaged ellipses' centres; move them to the images
    # of the circle centres with the offsets a homography fitted to them predicts
    # (two rounds: the first fit is itself off by the offsets).
    xy = grid.object_points[:, :2]
    uv = blob_centres
    for _ in range(2):
        H = _fit_homography(xy, uv)
        if H is None:
            break
        uv = blob_centres - ellipse_centre_offsets(H, xy, grid.radii_m)
    method = f"{grid.pattern_name}: findCirclesGrid{search.tag()} + centroid + perspective correction"
    half = int(np.clip(np.median(radius_px) * 1.3, 2, 20))
    return _make_detection(gray, grid, np.arange(len(uv)), uv, method, False, half, refinement="centroid")


# --------------------------------------------------------------------------- drawing


def draw_detection(image: np.ndarray, detection: Detection) -> np.ndarray:
    """A BGR copy of ``image`` with the detection drawn on it (for reports).

    Points are joined in id order (rows of the board), id 0 is ringed, and each
    point is coloured from blue (first id) to red (last).
    """
    gray_or_bgr = image
    if image.dtype != np.uint8:
        gray_or_bgr = _to_gray8(image)
    if gray_or_bgr.ndim == 2:
        canvas = cv2.cvtColor(gray_or_bgr, cv2.COLOR_GRAY2BGR)
    elif gray_or_bgr.shape[2] == 4:
        canvas = cv2.cvtColor(gray_or_bgr, cv2.COLOR_BGRA2BGR)
    elif gray_or_bgr.shape[2] == 1:
        canvas = cv2.cvtColor(gray_or_bgr[:, :, 0], cv2.COLOR_GRAY2BGR)
    else:
        canvas = gray_or_bgr.copy()
    scale = max(1, int(round(max(canvas.shape[:2]) / 640)))
    shift = 4  # draw with 1/16 px precision
    pts = np.round(detection.image_points * (1 << shift)).astype(np.int32)
    n = max(1, len(pts) - 1)
    for k in range(len(pts)):
        colour = (int(255 * (1 - k / n)), 64, int(255 * k / n))
        if k > 0:
            cv2.line(canvas, tuple(pts[k - 1]), tuple(pts[k]), colour, scale, cv2.LINE_AA, shift)
        cv2.circle(canvas, tuple(pts[k]), (3 * scale) << shift, colour, scale, cv2.LINE_AA, shift)
    if len(pts):
        cv2.circle(canvas, tuple(pts[0]), (8 * scale) << shift, (0, 255, 0), 2 * scale, cv2.LINE_AA, shift)
    return canvas
