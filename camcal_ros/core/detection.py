"""Find calibration targets in images, fast enough for a 30 fps stream.

Pixel coordinates are OpenCV's: ``(u, v)`` with ``(0, 0)`` the centre of the
top-left pixel. ``image_size`` is ``(width, height)``.

How :func:`detect` spends its time
----------------------------------
A plain ``cv2.findChessboardCorners`` is cheap when a board is in view (1.5-3 ms
at 640x480) but costs 0.2-20 s on a frame *without* one, because it
retries up to 56 threshold and dilation variants before giving up; its
``CALIB_CB_FAST_CHECK`` does not help on cluttered scenes, whose rectangles pass
its binary pre-check. So detection runs as a cascade:

1. **search image**: the frame is converted to 8-bit grey and shrunk
   (``cv2.INTER_AREA``) so its longer side is at most ``search_max_side`` pixels;
2. **quick attempt** (chessboards): one findChessboardCorners attempt on the
   search image binarised by Otsu's threshold and dilated once
   (``CALIB_CB_PLAIN``), which costs under a millisecond at 640x480 whether it
   succeeds or not. A board in plain view is found here;
3. **locate** (chessboards, when 2 fails): chessboard corners are saddle points
   of the grey levels. Saddles are picked out by the Hessian determinant, kept
   where the gradient vanishes, and linked into a lattice where neighbours have
   opposite polarity (the dark and light quadrants swap from one corner to the
   next). A frame with no cluster of at least 60 % of the board's corners is
   rejected without any further search. Looked for at half the search
   resolution first, then at the search resolution (small squares);
4. **decode** the cluster's crop: if the cluster holds 75-125 % of the board's
   corners, OpenCV's full cascade of retries on the crop only (its cost grows
   with the crop; its first attempts usually succeed); then, or for a sparser
   cluster only, single attempts as in 2 (dilated once and twice).
   Small squares of a downscaled frame are decoded in the full-resolution crop.
   ChArUco and circle grids go straight to the ArUco/ChArUco detector or
   ``findCirclesGrid`` on the search image;
5. **refine** at full resolution, only around the features: corners with
   ``cv2.cornerSubPix`` on a lightly smoothed crop, the window sized per corner
   from the imaged squares and widened to 1.5 edge widths on blurred boards
   (corners from a binary image, good to 1-3 px, and those of blurred boards
   get a first pass with windows half-way to the neighbours; a chessboard
   corner left off the line through its neighbours is refined again from
   their midpoint); circle centres with a darkness-weighted centroid corrected
   for perspective.

Frame-sized work images are kept per thread and reused (a few MB per thread
at 1920x1080): allocating them afresh costs page faults worth a tenth of a
millisecond per image at 640x480.

On the rendered frames of ``bench/detection_speed.py`` a 9x6 board costs about
as much as plain findChessboardCorners + cornerSubPix at 640x480 (1.5-2 ms) and
less at 1280x720 and 1920x1080 (where plain OpenCV searches the whole frame),
and a frame without a board 2-5 ms (plain OpenCV: 0.7-20 s).

OpenCV without ``CALIB_CB_PLAIN`` (4.6) has no single attempts: step 2 is the
former pipeline there (``cv2.checkChessboard`` on the search image as a gate,
then the full search of the search image, as slow as plain OpenCV when the gate
passes without a board), and step 4 runs the cascade on any cluster, finding
the small boards the gate rejects.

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

import functools
import threading
from dataclasses import dataclass
from typing import Optional, Union

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .errors import DetectionError
from .targets import Charuco, Chessboard, CircleGrid

Target = Union[Chessboard, Charuco, CircleGrid]

#: cornerSubPix stopping rule: 40 iterations or a step below 1e-3 px (50 times
#: finer than the corners' accuracy; 1e-4 px moved no corner by more than 1e-3 px)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
#: cornerSubPix half-window as a fraction of the distance to the nearest
#: neighbouring corner. Larger windows average more pixels (less noise) until
#: they reach the neighbouring squares' edges, which do not pass through the
#: corner and pull it off. 0.3 keeps the window inside the four squares around
#: the corner with room for blur and perspective. On the OpenCV left/right
#: images it gave the lowest calibration RMS of 0.2-0.4 (0.177/0.179 px; a fixed
#: half-window of 5 gives 0.198/0.210 px, 0.4 gives 0.205/0.266 px).
_SUBPIX_WINDOW_FRACTION = 0.3
#: Gaussian pre-smoothing before cornerSubPix (see _corner_subpix), px, and its
#: reduction for small squares (sigma <= 0.1 x corner spacing)
_PRESMOOTH_SIGMA_PX = 1.0
_PRESMOOTH_PER_SPACING = 0.1
#: first pass for corners found in a binary image (off by up to 2-3 px): windows
#: reaching about half-way to the neighbouring corners (at most 6 px, which
#: covers the error), loose stopping rule
_COARSE_WINDOW_FRACTION = 0.5
_COARSE_MIN_HALF_WINDOW = 3
_COARSE_MAX_HALF_WINDOW = 6
_COARSE_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 6, 0.1)
#: the cornerSubPix that ends findChessboardCorners on grey images (half-window 2)
_OPENCV_FINAL_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 15, 0.1)
_SUBPIX_MIN_HALF_WINDOW = 2
_SUBPIX_MAX_HALF_WINDOW = 11
#: half-windows also span this many edge widths (10-90 % rise, as
#: Detection.edge_width_px) of the imaged edges, up to this fraction of the
#: corner spacing: on defocused boards with small squares the 0.3-spacing
#: window alone drifts by a pixel or more
_BLUR_WINDOW_PER_EDGE_WIDTH = 1.5
_BLUR_REACH_FRACTION = 0.5
#: a refined chessboard corner further off the line through its neighbours than
#: this fraction of the spacing is refined again from their midpoint
_MISFIT_FRACTION = 0.2
_CHESSBOARD_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE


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

    @property
    def num_points(self) -> int:
        return int(len(self.ids))

    @property
    def sharpness(self) -> float:
        """``1 / edge_width_px`` (1/px): larger is sharper."""
        return 1.0 / self.edge_width_px if self.edge_width_px > 0 else float("inf")


def detect(
    image: np.ndarray,
    target: Target,
    *,
    search_max_side: Optional[int] = 640,
    subpix_half_window: Optional[int] = None,
    min_corners: int = 6,
) -> Optional[Detection]:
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
        docstring); ``None`` searches at full resolution.
    subpix_half_window : int or None
        Fixed ``cornerSubPix`` half-window in pixels; ``None`` (default) sizes it
        per corner, ``0.3 x`` the distance to the nearest neighbouring corner but
        at least 1.5 edge widths (up to half that distance), clamped to [2, 11]
        (ChArUco: also kept off the markers).
    min_corners : int
        ChArUco only: fewest corners accepted (>= 4). Chessboards and circle grids
        are found whole or not at all.

    Returns
    -------
    Detection or None
        None if the target is not in view.

    Raises
    ------
    DetectionError
        If the image or an option is unusable (dtype, shape, empty).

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
    gray = _to_gray8(image)
    if isinstance(target, Chessboard):
        return _detect_chessboard(gray, target, search_max_side, subpix_half_window)
    if isinstance(target, Charuco):
        return _detect_charuco(gray, target, search_max_side, subpix_half_window, min_corners)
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
        raise DetectionError(
            f"image must be (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA, got shape {image.shape}"
        )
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


class _SearchImage:
    """The grey frame shrunk for searching, with the map back to full resolution."""

    def __init__(self, gray: np.ndarray, max_side: Optional[int]):
        self.full = gray
        h, w = gray.shape
        if max_side is None or max(w, h) <= max_side:
            self.image = gray
            self.scale_x = self.scale_y = 1.0
        else:
            factor = max_side / max(w, h)
            ws, hs = max(1, int(round(w * factor))), max(1, int(round(h * factor)))
            # a per-thread work array: the search image lives only while detect() runs
            self.image = cv2.resize(gray, (ws, hs), dst=_scratch("search", (hs, ws)), interpolation=cv2.INTER_AREA)
            self.scale_x, self.scale_y = w / ws, h / hs

    @property
    def downscaled(self) -> bool:
        return self.scale_x != 1.0 or self.scale_y != 1.0

    def to_full(self, uv_small: np.ndarray) -> np.ndarray:
        # pixel centres: small pixel i covers full pixels [i*s, (i+1)*s), centre (i+0.5)*s - 0.5
        uv = np.empty_like(uv_small, dtype=np.float64)
        uv[:, 0] = (uv_small[:, 0] + 0.5) * self.scale_x - 0.5
        uv[:, 1] = (uv_small[:, 1] + 0.5) * self.scale_y - 0.5
        return uv

    def tag(self) -> str:
        return f"@{1.0 / self.scale_x:.2f}x" if self.downscaled else ""


# --------------------------------------------------------------------------- sub-pixel corners


#: lattice steps to the neighbouring corners; the diagonals matter where a
#: steeply viewed square images as a thin parallelogram with a short diagonal
_NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _lattice_neighbour_distance(uv: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Distance (px) from each corner to its nearest found neighbour (of 8) on the lattice.

    ``uv`` (M, 2) image points, ``cells`` (M, 2) integer lattice coordinates
    ``(col, row)``. Corners without a found neighbour get the median of the others.
    """
    neighbours, present = _lattice_neighbours(np.asarray(cells, dtype=np.int64).tobytes(), len(cells))
    diff = uv[neighbours] - uv[None]  # (8, M, 2); absent neighbours point at the corner itself
    d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    nearest = np.where(present, d, np.inf).min(axis=0)
    known = np.isfinite(nearest)
    if not np.all(known) and np.any(known):
        nearest[~known] = np.median(nearest[known])
    return nearest


@functools.lru_cache(maxsize=64)
def _lattice_neighbours(cells_bytes: bytes, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(index (8, M), present (8, M))``: each corner's 8 lattice neighbours among
    the found corners (``index`` is the corner itself where one is absent)."""
    cells = np.frombuffer(cells_bytes, dtype=np.int64).reshape(m, 2)
    origin = cells.min(axis=0)
    c, r = (cells - origin).T
    grid = np.full((r.max() + 3, c.max() + 3), -1, dtype=np.int64)  # one cell of padding all round
    grid[r + 1, c + 1] = np.arange(m)
    dr, dc = np.array(_NEIGHBOURS).T
    index = grid[r[None] + 1 + dr[:, None], c[None] + 1 + dc[:, None]]
    present = index >= 0
    index = np.where(present, index, np.arange(m)[None])
    index.setflags(write=False)
    present.setflags(write=False)
    return index, present


def _half_windows(neighbour_px: np.ndarray, fraction: float, cap_px: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-corner cornerSubPix half-windows from the neighbour distances (px)."""
    hw = np.floor(fraction * neighbour_px)
    if cap_px is not None:
        hw = np.minimum(hw, cap_px)
    hw = np.where(np.isfinite(hw), hw, _SUBPIX_MAX_HALF_WINDOW)
    return np.clip(hw, _SUBPIX_MIN_HALF_WINDOW, _SUBPIX_MAX_HALF_WINDOW).astype(np.int64)


def _corner_subpix(
    gray: np.ndarray, uv: np.ndarray, half_windows: np.ndarray, presmooth_sigma: float = 0.0,
    criteria=_SUBPIX_CRITERIA,
) -> np.ndarray:
    """cornerSubPix with a half-window per corner (one call per distinct size).

    ``presmooth_sigma`` > 0 first blurs the region around the corners with a
    Gaussian of that sigma (px). The blurred image of a corner is still
    point-symmetric about it, so the corner does not move, but cornerSubPix's
    interpolated gradients lock far less onto pixel centres on smooth edges:
    on rendered boards sigma = 1 px cuts the error of sharp images about in half.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    origin = np.zeros(2)
    image = gray
    sizes = sorted(set(np.asarray(half_windows).tolist()))
    if presmooth_sigma > 0:
        h, w = gray.shape
        pad = int(sizes[-1]) + int(np.ceil(4 * presmooth_sigma)) + 3
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        u0, v0 = max(int(lo[0]) - pad, 0), max(int(lo[1]) - pad, 0)
        u1, v1 = min(int(hi[0]) + pad + 2, w), min(int(hi[1]) + pad + 2, h)
        crop = _scratch("subpix crop", (v1 - v0, u1 - u0), np.float32)
        crop[...] = gray[v0:v1, u0:u1]
        image = cv2.GaussianBlur(crop, (0, 0), presmooth_sigma, dst=_scratch("subpix blur", crop.shape, np.float32))
        origin = np.array([u0, v0], dtype=np.float64)
    out = (uv - origin).astype(np.float32).reshape(-1, 1, 2)
    if len(sizes) == 1:
        out = cv2.cornerSubPix(image, out, (int(sizes[0]),) * 2, (-1, -1), criteria)
    else:
        # one call per window size, on contiguous runs of the corners sorted by size
        order = np.argsort(half_windows, kind="stable")
        runs = np.searchsorted(np.asarray(half_windows)[order], sizes + [sizes[-1] + 1])
        ordered = out[order]
        for hw, start, stop in zip(sizes, runs[:-1], runs[1:]):
            ordered[start:stop] = cv2.cornerSubPix(image, ordered[start:stop], (int(hw), int(hw)), (-1, -1), criteria)
        out[order] = ordered
    return out.reshape(-1, 2).astype(np.float64) + origin


def _corner_half_windows(neighbour_px: np.ndarray, cap_fraction: Optional[float]) -> np.ndarray:
    cap = None if cap_fraction is None else np.floor(cap_fraction * neighbour_px)
    return _half_windows(neighbour_px, _SUBPIX_WINDOW_FRACTION, cap)


def _refine_corners(
    search: _SearchImage,
    uv_small: np.ndarray,
    cells: np.ndarray,
    fixed_half_window: Optional[int],
    cap_fraction: Optional[float] = None,
    coarse: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine corners found in the search image at full resolution.

    ``cells`` (M, 2) lattice coordinates ``(col, row)`` of the corners.
    ``cap_fraction``: also keep each half-window below ``cap_fraction x`` the
    neighbour distance (ChArUco markers sit that close to the corners).
    ``coarse``: the corners are only good to a few search pixels (found in a
    binary image) and are first brought to findChessboardCorners' own accuracy.
    Returns ``(uv (M, 2) full-resolution pixels, half_windows (M,), quality)``;
    ``quality`` is :func:`_quality`'s ``(edge_width_px, contrast)`` around the
    corners, or None where it was not measured.
    """
    uv_small = np.asarray(uv_small, dtype=np.float64).reshape(-1, 2)
    neighbour_small = _lattice_neighbour_distance(uv_small, cells)

    def first_pass(uv_small):
        # Corners from a binary image are off by up to 2-3 search pixels, and so
        # are OpenCV's own on blurred squares: a first pass in the search image,
        # with windows reaching about half-way to the neighbouring corners,
        # brings them to about 0.1 px; then the step that ends
        # findChessboardCorners on grey images, so that the corners start where
        # OpenCV's own would. Only then are the windows below sized from the
        # corner spacing (sized from the rough corners, some would differ by a
        # pixel and converge elsewhere).
        pre = np.clip(np.floor(_COARSE_WINDOW_FRACTION * neighbour_small),
                      _COARSE_MIN_HALF_WINDOW, _COARSE_MAX_HALF_WINDOW).astype(np.int64)
        uv_small = _corner_subpix(search.image, uv_small, pre, criteria=_COARSE_CRITERIA)
        return _corner_subpix(search.image, uv_small, np.full(len(uv_small), 2), criteria=_OPENCV_FINAL_CRITERIA)

    if coarse:
        uv_small = first_pass(uv_small)
    quality = None
    edge_width = float("nan")
    if fixed_half_window is None:
        # How blurred the corners are: a blurred corner spreads its gradients over
        # a few edge widths, and a window much smaller than that sees mostly noise.
        # The figures are those the Detection reports (the corners move by a
        # fraction of a pixel from here on, the patches not at all).
        window_px = _SUBPIX_WINDOW_FRACTION * _median(neighbour_small) * search.scale_x
        quality = _quality(search.full, search.to_full(uv_small), int(window_px))
        edge_width = quality[0]
        if not coarse and np.isfinite(edge_width) and _BLUR_WINDOW_PER_EDGE_WIDTH * edge_width > window_px:
            uv_small = first_pass(uv_small)
            quality = None  # measured around corners that have moved since
    uv = search.to_full(uv_small)
    neighbour = _lattice_neighbour_distance(uv, cells)
    if fixed_half_window is not None:
        # a fixed window reproduces plain OpenCV refinement: no pre-smoothing either
        half_windows = np.full(len(uv), int(fixed_half_window))
        sigma = 0.0
    else:
        half_windows = _corner_half_windows(neighbour, cap_fraction)
        if np.isfinite(edge_width):
            # the window also spans _BLUR_WINDOW_PER_EDGE_WIDTH edge widths, as far
            # as half-way to the neighbouring corners (and clear of ChArUco markers)
            reach = np.floor(_BLUR_REACH_FRACTION * neighbour)
            if cap_fraction is not None:
                reach = np.minimum(reach, np.floor(cap_fraction * neighbour))
            blur_min = np.minimum(np.ceil(_BLUR_WINDOW_PER_EDGE_WIDTH * edge_width), reach)
            half_windows = np.clip(np.maximum(half_windows, blur_min), _SUBPIX_MIN_HALF_WINDOW,
                                   _SUBPIX_MAX_HALF_WINDOW).astype(np.int64)
        # small squares get less blur so that neighbouring edges stay apart
        spacing = _median(neighbour)
        sigma = float(np.clip(_PRESMOOTH_PER_SPACING * spacing, 0.0, _PRESMOOTH_SIGMA_PX)) if np.isfinite(spacing) else 0.0
    scale = max(search.scale_x, search.scale_y)
    if search.downscaled and half_windows.min() < 2.0 * scale:
        # The detector's corners are good to about half a search pixel, so
        # upscaled they can be further off than a small full-resolution window
        # reaches; refining in the search image first brings them to ~0.1 px.
        neighbour_small = _lattice_neighbour_distance(uv_small, cells)
        uv_small = _corner_subpix(search.image, uv_small, _corner_half_windows(neighbour_small, cap_fraction))
        uv = search.to_full(uv_small)
    return _corner_subpix(search.full, uv, half_windows, sigma), half_windows, quality


# --------------------------------------------------------------------------- quality


def _median(values: np.ndarray) -> float:
    """Median of a small 1-D array (np.median's overhead is ten times the work here)."""
    s = np.sort(values)
    n = len(s)
    return float(s[n // 2]) if n % 2 else float(0.5 * (s[n // 2 - 1] + s[n // 2]))


@functools.lru_cache(maxsize=64)
def _spread_picks(n: int, k: int) -> np.ndarray:
    """``k`` indices spread evenly over ``range(n)``."""
    pick = np.linspace(0, n - 1, k).round().astype(np.int64)
    pick.setflags(write=False)
    return pick


def _quality(gray: np.ndarray, uv: np.ndarray, half_size: int) -> tuple[float, float]:
    """``(edge_width_px, contrast)``: medians over square patches around ``uv``.

    At most 24 features (spread over the ids) are looked at: the medians do not
    need more, and the cost stays flat for large boards.
    """
    h, w = gray.shape
    r = int(min(max(half_size, 3), 8))  # enough to hold black, white and an edge
    if len(uv) > 24:
        uv = uv[_spread_picks(len(uv), 24)]
    centre = np.rint(uv).astype(np.int64)
    keep = (centre[:, 0] >= r + 1) & (centre[:, 0] < w - r - 1) & (centre[:, 1] >= r + 1) & (centre[:, 1] < h - r - 1)
    if not np.any(keep):
        return float("nan"), float("nan")
    centre = centre[keep]
    k = len(centre)
    side = 2 * r + 3
    offsets = np.arange(-r - 1, r + 2)
    window = (offsets[:, None] * w + offsets[None, :]).ravel()
    patches = np.ascontiguousarray(gray).ravel()[(centre[:, 1] * w + centre[:, 0])[:, None] + window]
    patches = patches.reshape(k, side, side).astype(np.float32)  # (K, 2r+3, 2r+3)
    gy = patches[:, 2:, 1:-1] - patches[:, :-2, 1:-1]
    gx = patches[:, 1:-1, 2:] - patches[:, 1:-1, :-2]
    steepest = 0.5 * np.sqrt((gx * gx + gy * gy).reshape(k, -1).max(axis=1))
    ranked = np.sort(patches[:, 1:-1, 1:-1].reshape(k, -1), axis=1)
    n = ranked.shape[1]
    contrast = ranked[:, int(0.95 * (n - 1))] - ranked[:, int(0.05 * (n - 1))]  # 95th - 5th percentile
    valid = steepest > 0
    # rise distance of a blurred step ~ contrast / steepest slope (Gaussian: 2.56 sigma)
    width = _median(contrast[valid] / steepest[valid]) if np.any(valid) else float("nan")
    return width, _median(contrast)


def _fit_homography(xy: np.ndarray, uv: np.ndarray) -> Optional[np.ndarray]:
    """Normalised DLT homography ``uv ~ H [xy; 1]`` from (N >= 4) point pairs (Hartley-Zisserman alg. 4.2)."""
    mx, mu = xy.mean(axis=0), uv.mean(axis=0)
    a, b = xy - mx, uv - mu
    sx = np.sqrt(2.0) / max(np.sqrt(a[:, 0] ** 2 + a[:, 1] ** 2).mean(), 1e-12)
    su = np.sqrt(2.0) / max(np.sqrt(b[:, 0] ** 2 + b[:, 1] ** 2).mean(), 1e-12)
    a, b = a * sx, b * su
    n = len(a)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = a, 1.0
    A[0::2, 6:8], A[0::2, 8] = -b[:, :1] * a, -b[:, 0]
    A[1::2, 3:5], A[1::2, 5] = a, 1.0
    A[1::2, 6:8], A[1::2, 8] = -b[:, 1:] * a, -b[:, 1]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < 1e-12 * sv[0]:
        return None
    Tx = np.array([[sx, 0.0, -sx * mx[0]], [0.0, sx, -sx * mx[1]], [0.0, 0.0, 1.0]])
    Tu_inv = np.array([[1.0 / su, 0.0, mu[0]], [0.0, 1.0 / su, mu[1]], [0.0, 0.0, 1.0]])
    H = Tu_inv @ vt[-1].reshape(3, 3) @ Tx
    return H / H[2, 2] if abs(H[2, 2]) > 1e-15 else H


def _apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = xy @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:]


def _homography_rms(object_xy: np.ndarray, uv: np.ndarray) -> float:
    """RMS distance (px) of ``uv`` from the normalised-DLT homography fitted to them.

    The same fit as :func:`_fit_homography`, solved through the 9x9 normal
    matrix (a third of the cost of the SVD, and as exact for a well-spread set)
    and evaluated in the normalised coordinates.
    """
    if len(uv) < 5:
        return 0.0 if len(uv) == 4 else float("nan")
    a, b = object_xy - object_xy.mean(axis=0), uv - uv.mean(axis=0)
    sx = np.sqrt(2.0) / max(np.sqrt((a * a).sum(axis=1)).mean(), 1e-12)
    su = np.sqrt(2.0) / max(np.sqrt((b * b).sum(axis=1)).mean(), 1e-12)
    a, b = a * sx, b * su
    A = np.zeros((len(a), 2, 9))
    A[:, 0, 0:2], A[:, 0, 2] = a, 1.0
    A[:, 0, 6:8], A[:, 0, 8] = -b[:, :1] * a, -b[:, 0]
    A[:, 1, 3:5], A[:, 1, 5] = a, 1.0
    A[:, 1, 6:8], A[:, 1, 8] = -b[:, 1:] * a, -b[:, 1]
    A = A.reshape(-1, 9)
    eigenvalues, vectors = np.linalg.eigh(A.T @ A)
    if not eigenvalues[1] > 1e-12 * eigenvalues[-1]:
        return float("nan")  # the points do not fix a homography
    h = vectors[:, 0].reshape(3, 3)
    p = a @ h[:, :2].T + h[:, 2]
    r = p[:, :2] / p[:, 2:] - b
    return float(np.sqrt((r * r).sum(axis=1).mean()) / su)


def _make_detection(gray, target, ids, uv, method, partial, feature_half_size, quality=None) -> Detection:
    """The frozen Detection; ``quality`` is ``(edge_width_px, contrast)`` if already
    measured around these features (else measured here, with ``feature_half_size``)."""
    order = np.argsort(ids, kind="stable")
    ids = np.asarray(ids, dtype=np.int64)[order]
    uv = np.ascontiguousarray(uv[order], dtype=np.float64)
    object_points = np.array(target.object_points[ids], dtype=np.float64)
    edge_width, contrast = quality if quality is not None else _quality(gray, uv, feature_half_size)
    for a in (uv, object_points, ids):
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
    )


# --------------------------------------------------------------------------- orientation


def _right_handed(grid: np.ndarray) -> np.ndarray:
    """Flip the columns of a ``(rows, cols, 2)`` grid whose ordering is mirrored.

    The target frame (x along a row, y down the rows, z into the board) seen from
    its printed side has image ``x cross y`` > 0 (image v points down).
    """
    ex = (grid[:, -1] - grid[:, 0]).sum(axis=0)
    ey = (grid[-1, :] - grid[0, :]).sum(axis=0)
    if ex[0] * ey[1] - ex[1] * ey[0] < 0:
        return grid[:, ::-1]
    return grid


def _turns(grid: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The re-orderings of a ``(rows, cols, ...)`` grid by quarter turns that keep its shape."""
    ks = (0, 1, 2, 3) if grid.shape[0] == grid.shape[1] else (0, 2)
    # np.rot90 with k turns the index grid counter-clockwise (as printed, y down: clockwise)
    return [(k, np.rot90(grid, k, axes=(0, 1))) for k in ks]


def _x_axis_rightness(grid: np.ndarray) -> float:
    ex = np.mean(grid[:, -1] - grid[:, 0], axis=0)
    return float(ex[0] / (np.hypot(ex[0], ex[1]) + 1e-12))


_OFFSETS_3x3 = np.array([(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1)], dtype=np.int64).T


def _sample(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean grey value in a 3x3 neighbourhood of each point (clipped to the image)."""
    h, w = gray.shape
    at = np.rint(uv).astype(np.int64)
    np.clip(at, 1, (w - 2, h - 2), out=at)
    flat = at[:, 1] * w + at[:, 0]
    return np.ascontiguousarray(gray).ravel()[flat[:, None] + (_OFFSETS_3x3[0] * w + _OFFSETS_3x3[1])].mean(axis=1)


@functools.lru_cache(maxsize=16)
def _square_colour_weights(rows: int, cols: int) -> tuple[tuple[int, ...], np.ndarray]:
    """``(turns, W (K, (rows-1)*(cols-1)))``: ``W[k] @ colour`` is the darkness test of turn ``k``.

    In the ordering turned by ``k`` quarter turns the square after inner corner
    ``(i, j)`` is black when ``i + j`` is even: ``W[k]`` averages the squares
    that should be white minus those that should be black, in the unturned order.
    """
    turns = (0, 1, 2, 3) if rows == cols else (0, 2)
    index = np.arange((rows - 1) * (cols - 1)).reshape(rows - 1, cols - 1)
    weights = np.zeros((len(turns), index.size))
    for n, k in enumerate(turns):
        turned = np.rot90(index, k, axes=(0, 1))
        i, j = np.indices(turned.shape)
        white = (i + j) % 2 == 1
        weights[n, turned[white]] = 1.0 / np.count_nonzero(white)
        weights[n, turned[~white]] = -1.0 / np.count_nonzero(~white)
    weights.setflags(write=False)
    return turns, weights


def _orient_chessboard(gray: np.ndarray, corners: np.ndarray, board: Chessboard) -> np.ndarray:
    """Reorder OpenCV's ``(rows*cols, 2)`` corners to the guarantee stated in :func:`detect`."""
    grid = _right_handed(corners.reshape(board.rows, board.cols, 2))
    # colour of each inner square, sampled at the mean of its four corners
    centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])
    colour = _sample(gray, centres.reshape(-1, 2))
    turns, weights = _square_colour_weights(board.rows, board.cols)
    darkness = weights @ colour
    # orderings whose colours fit as well as the best one are indistinguishable
    best = darkness.max()
    tied = [n for n in range(len(turns)) if darkness[n] >= best - 1e-6 * (abs(best) + 1)]
    if len(tied) == 1:
        chosen = np.rot90(grid, turns[tied[0]], axes=(0, 1))
    else:
        chosen = max((np.rot90(grid, turns[n], axes=(0, 1)) for n in tied), key=_x_axis_rightness)
    return chosen.reshape(-1, 2)


def _orient_circles(centres: np.ndarray, grid_target: CircleGrid) -> Optional[np.ndarray]:
    """Make a circle grid's ordering right-handed and, where the pattern is
    symmetric, pick the turn whose ``+x`` axis points most to the right.
    None if an asymmetric grid's ordering cannot be made right-handed."""
    rows, cols = grid_target.rows, grid_target.cols
    grid = centres.reshape(rows, cols, 2)
    if not grid_target.asymmetric:
        grid = _right_handed(grid)
        return max(_turns(grid), key=lambda kt: _x_axis_rightness(kt[1]))[1].reshape(-1, 2)
    # Asymmetric: the object point lattice itself fixes the ordering up to a
    # half turn when rows is even; check handedness with the true geometry.
    obj = grid_target.object_points[:, :2]
    candidates = [grid.reshape(-1, 2)]
    if rows % 2 == 0:
        candidates.append(grid[::-1, ::-1].reshape(-1, 2))
    good = []
    for cand in candidates:
        H = _fit_homography(obj, cand)
        if H is None:
            continue
        # orientation-preserving plane-to-image map: det of the 2x2 affine part
        # evaluated at the board centre is positive
        J = _homography_jacobian(H, obj.mean(axis=0))
        if np.linalg.det(J) > 0:
            good.append(cand)
    if not good:
        return None  # a mirrored ordering would give a pose behind the board
    return max(good, key=lambda c: _x_axis_rightness(c.reshape(rows, cols, 2)))


def _homography_jacobian(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    x, y = xy
    p = H @ np.array([x, y, 1.0])
    J = np.empty((2, 2))
    for a in range(2):
        J[a] = (H[a, :2] * p[2] - p[a] * H[2, :2]) / p[2] ** 2
    return J


# --------------------------------------------------------------------------- chessboard: locating the board

#: newer OpenCV (not 4.6) runs a single findChessboardCorners attempt on a binary
#: image we made (CALIB_CB_PLAIN); without it only the full retry cascade exists
_HAS_PLAIN_FLAG = hasattr(cv2, "CALIB_CB_PLAIN")
_KERNEL_3x3 = np.ones((3, 3), np.uint8)
#: saddle peaks are maxima over 5x5 pixels of the analysed image
_SADDLE_NMS = np.ones((5, 5), np.uint8)
#: smallest saddle response R = 16 (Ixy^2 - Ixx Iyy) (3x3 Sobel, grey levels):
#: an X-junction of about 25 grey levels contrast under 1.3 px of blur
_SADDLE_FLOOR = 300.0
#: R must exceed this times the squared central-difference gradient at the peak.
#: The gradient vanishes at an X-junction and peaks on edges, where the 3x3
#: Hessian is not isotropic (diagonal edges) and gives spurious saddles.
_SADDLE_GRADIENT_WEIGHT = 2.8
#: saddles weaker than this fraction of the board's typical ones are dropped
#: (R scales with contrast squared: a 3x brighter half of the board still passes)
_SADDLE_RELATIVE = 0.1
#: lattice neighbours are at most this many times a saddle's nearest-neighbour distance
_LATTICE_REACH = 2.2
#: a region needs this fraction of the board's corners as lattice saddles to be tried ...
_REGION_MIN_FRACTION = 0.6
#: ... and this fraction before the full findChessboardCorners cascade runs on it
#: (but not more than the upper one: a larger board than the one asked for, whose
#: every frame would otherwise pay the cascade's failure)
_CASCADE_MIN_FRACTION = 0.75
_CASCADE_MAX_FRACTION = 1.25
#: regions whose corners are closer than this (search px) cannot be decoded
_REGION_MIN_SPACING_PX = 4.0
#: below this corner spacing (search px) a downscaled frame is decoded at full resolution
_FULL_RES_BELOW_SPACING_PX = 12.0
#: pixels Otsu's threshold is computed from
_OTSU_SAMPLES = 20000
#: at most this many regions are decoded per analysed image
_MAX_REGIONS = 2


@dataclass(frozen=True)
class _Region:
    """A cluster of lattice-like saddle points: where a chessboard may be."""

    box: tuple[float, float, float, float]  # (u0, v0, u1, v1) of the saddles, search px
    spacing_px: float  # 90th percentile nearest-neighbour distance, search px
    count: int  # saddles in the cluster


def _saddle_points(image: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X-junction candidates: ``(uv (N, 2), strength (N,), polarity (N, 2))``.

    ``uv`` in pixels of an image ``scale`` times the size of ``image`` (the search
    image). A chessboard corner is a saddle of the grey levels: the Hessian
    determinant is strongly negative there and the gradient vanishes. ``polarity``
    is the unit traceless part of the Hessian, ``(Ixy, (Ixx - Iyy) / 2)``: it
    flips sign between neighbouring corners of a chessboard, whose dark and light
    quadrants are swapped.
    """
    shape = image.shape
    smooth = cv2.GaussianBlur(image, (3, 3), 0, dst=_scratch("saddle smooth", shape))
    dxx = cv2.Sobel(smooth, cv2.CV_16S, 2, 0, ksize=3, dst=_scratch("saddle dxx", shape, np.int16))
    dyy = cv2.Sobel(smooth, cv2.CV_16S, 0, 2, ksize=3, dst=_scratch("saddle dyy", shape, np.int16))
    dxy = cv2.Sobel(smooth, cv2.CV_16S, 1, 1, ksize=3, dst=_scratch("saddle dxy", shape, np.int16))
    response = cv2.multiply(dxy, dxy, dst=_scratch("saddle response", shape, np.float32), dtype=cv2.CV_32F)
    product = cv2.multiply(dxx, dyy, dst=_scratch("saddle product", shape, np.float32), dtype=cv2.CV_32F)
    cv2.subtract(response, product, dst=response)
    cv2.dilate(response, _SADDLE_NMS, dst=product)  # the 5x5 maxima
    peaks = cv2.compare(response, product, cv2.CMP_GE, dst=_scratch("saddle peaks", shape))
    above = cv2.compare(response, _SADDLE_FLOOR, cv2.CMP_GT, dst=_scratch("saddle above", shape))
    cv2.bitwise_and(peaks, above, dst=peaks)
    found = cv2.findNonZero(peaks)
    if found is None:
        return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
    h, w = smooth.shape
    found = found.reshape(-1, 2)
    # flat indices, kept a pixel off the border for the central differences
    at = np.clip(found[:, 1], 1, h - 2) * w + np.clip(found[:, 0], 1, w - 2)
    flat = smooth.ravel()
    gx = flat[at + 1].astype(np.float32) - flat[at - 1]
    gy = flat[at + w].astype(np.float32) - flat[at - w]
    strength = response.ravel()[at]
    keep = strength >= _SADDLE_GRADIENT_WEIGHT * (gx * gx + gy * gy)
    at, found, strength = at[keep], found[keep], strength[keep].astype(np.float64)
    sxy, sxx, syy = dxy.ravel()[at], dxx.ravel()[at], dyy.ravel()[at]
    polarity = np.empty((len(at), 2))
    polarity[:, 0] = sxy
    polarity[:, 1] = 0.5 * (sxx.astype(np.float64) - syy)
    polarity /= np.maximum(np.sqrt(polarity[:, 0] ** 2 + polarity[:, 1] ** 2), 1e-9)[:, None]
    uv = (found.astype(np.float64) + 0.5) * scale - 0.5
    return uv, strength, polarity


def _lattice_regions(uv: np.ndarray, strength: np.ndarray, polarity: np.ndarray, n_corners: int) -> list[_Region]:
    """Clusters of saddles that sit on a chessboard-like lattice, largest first.

    A saddle is on a lattice when at least two saddles of opposite polarity lie
    within ``_LATTICE_REACH`` of its (and their) nearest-neighbour distance: a
    board's corner has two such neighbours, an edge corner three, an inner one
    four, while isolated saddles of clutter rarely have any.
    """
    need = int(np.ceil(_REGION_MIN_FRACTION * n_corners))
    if len(uv) < need:
        return []
    rank = len(strength) - min(len(strength), n_corners // 2 + 1)
    typical = np.partition(strength, rank)[rank]  # the (n/2 + 1)-th strongest
    keep = strength >= _SADDLE_RELATIVE * typical
    uv, polarity = uv[keep], polarity[keep]
    if len(uv) < need:
        return []
    k = min(9, len(uv))
    dist, index = cKDTree(uv).query(uv, k=k)
    dist, index = dist[:, 1:], index[:, 1:]
    nearest = dist[:, 0]
    linked = (dist <= _LATTICE_REACH * nearest[:, None]) & (dist <= _LATTICE_REACH * nearest[index])
    linked &= np.einsum("ikj,ij->ik", polarity[index], polarity) < -0.3
    on_lattice = linked.sum(axis=1) >= 2
    if np.count_nonzero(on_lattice) < need:
        return []
    linked &= on_lattice[:, None] & on_lattice[index]
    label = _linked_components(np.where(linked, index, np.arange(len(uv))[:, None]))
    label = np.where(on_lattice, label, -1)
    counts = np.bincount(label[on_lattice], minlength=len(uv))
    regions = []
    for lab in np.argsort(counts)[::-1][:_MAX_REGIONS]:
        if counts[lab] < need:
            break
        pick = label == lab
        spacing = float(np.percentile(nearest[pick], 90))
        if spacing < _REGION_MIN_SPACING_PX:
            continue
        lo, hi = uv[pick].min(axis=0), uv[pick].max(axis=0)
        regions.append(_Region((lo[0], lo[1], hi[0], hi[1]), spacing, int(counts[lab])))
    return regions


def _linked_components(neighbours: np.ndarray) -> np.ndarray:
    """Connected-component labels (the smallest member index) of a graph given as
    ``(M, K)`` neighbour indices per node (a node's own index where it has none)."""
    label = np.arange(len(neighbours))
    flat = neighbours.ravel()
    for _ in range(len(neighbours)):
        new = np.minimum(label, label[neighbours].min(axis=1))  # pull from neighbours
        np.minimum.at(new, flat, np.repeat(new, neighbours.shape[1]))  # push to them (links are directed)
        new = new[new]  # jump to the label's own label
        if np.array_equal(new, label):
            break
        label = new
    return label


def _crop_box(region: _Region, view: "_SearchImage", search: "_SearchImage") -> tuple[int, int, int, int]:
    """Integer crop ``(u0, v0, u1, v1)`` of ``view.image`` around ``region`` (found in ``search``).

    The margin of two corner spacings holds the outer squares and a quiet zone
    beyond them; findChessboardCorners also rejects corners within 8 px of the
    image border.
    """
    margin = 2.0 * region.spacing_px + 6.0
    # search px -> full px -> view px
    sx, sy = search.scale_x / view.scale_x, search.scale_y / view.scale_y
    u0, v0, u1, v1 = region.box
    h, w = view.image.shape
    a0 = max(0, int(np.floor((u0 - margin + 0.5) * sx - 0.5)))
    b0 = max(0, int(np.floor((v0 - margin + 0.5) * sy - 0.5)))
    a1 = min(w, int(np.ceil((u1 + margin + 0.5) * sx - 0.5)) + 1)
    b1 = min(h, int(np.ceil((v1 + margin + 0.5) * sy - 0.5)) + 1)
    return a0, b0, a1, b1


_THREAD_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype=np.uint8) -> np.ndarray:
    """A contiguous work array kept per thread under ``name`` (contents undefined).

    A fresh frame-sized array per call costs page faults worth a tenth of a
    millisecond at 640x480 (large allocations are mapped anew each time); these
    are reused. Valid until the next call with the same ``name`` in the thread:
    never return one to a caller of :func:`detect`.
    """
    buffers = getattr(_THREAD_SCRATCH, "buffers", None)
    if buffers is None:
        buffers = _THREAD_SCRATCH.buffers = {}
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    buffer = buffers.get(name)
    if buffer is None or buffer.size < size:
        buffer = buffers[name] = np.empty(max(size, 1), np.uint8)
    return buffer[:size].view(dtype).reshape(shape)


def _binary_attempt(image: np.ndarray, board: Chessboard, dilations: int) -> Optional[np.ndarray]:
    """findChessboardCorners on ``image`` binarised by Otsu's threshold, dilated
    once, then (``dilations`` = 2) twice, as a single attempt each
    (CALIB_CB_PLAIN): ``(rows*cols, 2)`` corners good to 1-3 px, or None.

    Dilating the white squares separates black squares that touch at a corner.
    An attempt costs about as much when it fails as when it succeeds (under a
    millisecond on a 640x480 image), unlike OpenCV's own cascade of up to 56
    threshold and dilation variants.
    """
    # Otsu's threshold from a subsample: the histogram of every pixel costs
    # more than the rest of the binarisation
    step = max(1, int(np.sqrt(image.size / _OTSU_SAMPLES)))
    sample = np.ascontiguousarray(image[::step, ::step]) if step > 1 else image
    level, _ = cv2.threshold(sample, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    binary = _scratch("binary", image.shape)
    cv2.threshold(image, level, 255, cv2.THRESH_BINARY, dst=binary)
    for _ in range(dilations):
        cv2.dilate(binary, _KERNEL_3x3, dst=binary)
        found, corners = cv2.findChessboardCorners(binary, board.pattern_size, flags=cv2.CALIB_CB_PLAIN)
        if found and corners is not None:
            return corners.reshape(-1, 2).astype(np.float64)
    return None


def _decode_region(search: "_SearchImage", region: _Region, board: Chessboard):
    """The board's corners in ``region``: ``(view, corners (rows*cols, 2) view px, how)`` or None.

    ``view`` is the image the corners are in: the search image, or the full
    frame for small squares in a downscaled one. A cluster of 75-125 % of the
    board's corners gets OpenCV's full cascade of thresholds and dilations on
    the crop (its cost grows with the crop, not the frame); then, or for a
    sparser cluster only, the single attempts of :func:`_binary_attempt`.
    """
    view = search
    if search.downscaled and region.spacing_px < _FULL_RES_BELOW_SPACING_PX:
        view = _SearchImage(search.full, None)
    a0, b0, a1, b1 = _crop_box(region, view, search)
    crop = view.image[b0:b1, a0:a1]
    if min(crop.shape) < 24:
        return None
    offset = np.array([a0, b0], dtype=np.float64)
    n = board.object_points.shape[0]
    cascade = _CASCADE_MIN_FRACTION * n <= region.count <= _CASCADE_MAX_FRACTION * n
    if cascade or not _HAS_PLAIN_FLAG:
        # A cluster this complete is almost surely the board: OpenCV's own search
        # usually succeeds in its first attempts on the crop, and its corners
        # are refined on grey levels already.
        found, corners = cv2.findChessboardCorners(crop, board.pattern_size, flags=_CHESSBOARD_FLAGS)
        if found and corners is not None:
            return view, corners.reshape(-1, 2).astype(np.float64) + offset, "cascade, saddle-lattice crop"
    if _HAS_PLAIN_FLAG:
        corners = _binary_attempt(crop, board, dilations=2)
        if corners is not None:
            return view, corners + offset, "binary, saddle-lattice crop"
    return None


def _find_chessboard(search: "_SearchImage", board: Chessboard):
    """Locate and decode the board: ``(view, corners (rows*cols, 2) view px, how)`` or None.

    A board in plain view (most frames of a calibration) comes out of one
    binary attempt on the whole search image, for less than locating it costs.
    Otherwise the board is located as a lattice of saddle points, at half the
    search resolution first (enough for squares of about 10 search px, at a
    quarter of the cost), then in the search image itself, and decoded in a
    crop around it. ``how`` says which path found it; "binary" corners are
    good to a few pixels only.
    """
    if _HAS_PLAIN_FLAG:
        corners = _binary_attempt(search.image, board, dilations=1)
        if corners is not None:
            return search, corners, "binary, whole frame"
    elif cv2.checkChessboard(search.image, board.pattern_size):
        # Without single attempts, the former pipeline first (same corners as
        # ever): OpenCV's gate, then its full search of the search image
        found, corners = cv2.findChessboardCorners(search.image, board.pattern_size, flags=_CHESSBOARD_FLAGS)
        if found and corners is not None:
            return search, corners.reshape(-1, 2).astype(np.float64), "cascade, whole frame"
    n = board.object_points.shape[0]
    levels = []
    if min(search.image.shape) >= 200:
        h, w = search.image.shape
        half = cv2.resize(search.image, (w // 2, h // 2), dst=_scratch("half", (h // 2, w // 2)),
                          interpolation=cv2.INTER_AREA)
        levels.append((half, 2.0))
    levels.append((search.image, 1.0))
    for image, scale in levels:
        uv, strength, polarity = _saddle_points(image, scale)
        for region in _lattice_regions(uv, strength, polarity, n):
            # A board the coarse level saw but could not decode is tried again in
            # the finer level's crop: the cascade's outcome depends on the crop.
            result = _decode_region(search, region, board)
            if result is not None:
                return result
    return None


# --------------------------------------------------------------------------- chessboard


def _board_cells(board: Chessboard) -> np.ndarray:
    """``(rows*cols, 2)`` lattice coordinates ``(col, row)`` of the corners, row-major (read-only)."""
    return _grid_cells(board.rows, board.cols)


@functools.lru_cache(maxsize=16)
def _grid_cells(rows: int, cols: int) -> np.ndarray:
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    cells = np.column_stack([j.ravel(), i.ravel()])
    cells.setflags(write=False)
    return cells


def _lattice_misfits(uv: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """``(rows*cols,)`` how far (px) each corner is from being collinear with
    its lattice neighbours: the smallest second difference ``|p[j-1] - 2 p[j] +
    p[j+1]|`` over the row and column triples that contain it. Perspective and
    lens distortion bend the lattice only slowly (a fraction of a pixel per
    triple), so a corner that converged onto the wrong point stands out in all
    its triples, and its neighbours keep one clean triple each."""
    g = uv.reshape(rows, cols, 2)
    best = np.full((rows, cols), np.inf)
    dh = g[:, :-2] + g[:, 2:] - 2.0 * g[:, 1:-1]  # (rows, cols-2), centred on column j+1
    dh = np.sqrt(dh[..., 0] ** 2 + dh[..., 1] ** 2)
    dv = g[:-2] + g[2:] - 2.0 * g[1:-1]
    dv = np.sqrt(dv[..., 0] ** 2 + dv[..., 1] ** 2)
    for s in (0, 1, 2):  # the triples centred before, on and after each corner
        np.minimum(best[:, s:cols - 2 + s], dh, out=best[:, s:cols - 2 + s])
        np.minimum(best[s:rows - 2 + s], dv, out=best[s:rows - 2 + s])
    return best.ravel()


def _repair_misfits(image: np.ndarray, uv: np.ndarray, half_windows: np.ndarray, board: Chessboard) -> np.ndarray:
    """Corners more than a fifth of the spacing off the lattice are refined again
    from the midpoint of their row or column neighbours (blurred boards: a few
    corners start 3-4 px off and converge onto the wrong point)."""
    rows, cols = board.rows, board.cols
    misfit = _lattice_misfits(uv, rows, cols)
    # quick test against the smallest spacing that could be: the window sizes
    if not np.any(misfit > _MISFIT_FRACTION * _SUBPIX_MIN_HALF_WINDOW / _SUBPIX_WINDOW_FRACTION):
        return uv
    neighbour = _lattice_neighbour_distance(uv, _board_cells(board))
    bad = misfit > _MISFIT_FRACTION * neighbour
    if not np.any(bad) or np.count_nonzero(bad) > len(uv) // 4:
        return uv
    g = uv.reshape(rows, cols, 2)
    seeds = []
    for k in np.flatnonzero(bad):
        r, c = divmod(int(k), cols)
        guesses = [0.5 * (g[r, c - 1] + g[r, c + 1])] if 0 < c < cols - 1 else []
        guesses += [0.5 * (g[r - 1, c] + g[r + 1, c])] if 0 < r < rows - 1 else []
        if not guesses:  # a corner of the board: extrapolate along its row
            step = 1 if c == 0 else -1
            guesses = [2.0 * g[r, c + step] - g[r, c + 2 * step]]
        seeds.append(np.mean(guesses, axis=0))
    sigma = float(np.clip(_PRESMOOTH_PER_SPACING * _median(neighbour), 0.0, _PRESMOOTH_SIGMA_PX))
    repaired = uv.copy()
    repaired[bad] = _corner_subpix(image, np.array(seeds), half_windows[bad], sigma)
    fixed = _lattice_misfits(repaired, rows, cols) <= _MISFIT_FRACTION * neighbour
    out = uv.copy()
    out[bad & fixed] = repaired[bad & fixed]  # keep a corner the retry did not place on the lattice
    return out


def _detect_chessboard(gray, board: Chessboard, max_side, fixed_hw) -> Optional[Detection]:
    search = _SearchImage(gray, max_side)
    found = _find_chessboard(search, board)
    if found is None:
        return None
    view, corners, how = found
    corners = _orient_chessboard(view.image, corners, board)
    uv, half_windows, quality = _refine_corners(view, corners, _board_cells(board), fixed_hw,
                                                coarse=how.startswith("binary"))
    if fixed_hw is None and board.rows >= 3 and board.cols >= 3:
        uv = _repair_misfits(gray, uv, half_windows, board)
    hw = int(_median(half_windows))
    method = f"chessboard: findChessboardCorners{view.tag()} ({how}) + cornerSubPix"
    return _make_detection(gray, board, np.arange(len(uv)), uv, method, False, hw, quality)


# --------------------------------------------------------------------------- charuco

# Feature detection picks one of two OpenCV APIs by what the module offers:
# >= 4.7 has CharucoDetector, 4.6 (opencv-contrib) has the free functions.
_HAS_CHARUCO_DETECTOR = hasattr(cv2, "aruco") and hasattr(cv2.aruco, "CharucoDetector")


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
    cv_board = aruco.CharucoBoard_create(board.squares_x, board.squares_y, board.square_size_m,
                                         board.marker_size_m, dictionary)
    return cv_board, None, dictionary, aruco.DetectorParameters_create()


def _find_charuco_corners(image: np.ndarray, board: Charuco, modern: bool):
    """``(corners (M, 2), ids (M,), n_markers)`` in ``image`` via the chosen OpenCV API."""
    cv_board, detector, dictionary, params = _charuco_backend(board, modern)
    if modern:
        corners, ids, _marker_corners, marker_ids = detector.detectBoard(image)
    else:
        marker_corners, marker_ids, _ = cv2.aruco.detectMarkers(image, dictionary, parameters=params)
        if marker_ids is None or len(marker_ids) == 0:
            return None, None, 0
        _n, corners, ids = cv2.aruco.interpolateCornersCharuco(
            marker_corners, marker_ids, image, cv_board, minMarkers=2
        )
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or corners is None or len(ids) == 0:
        return None, None, n_markers
    return np.asarray(corners, np.float64).reshape(-1, 2), np.asarray(ids, np.int64).ravel(), n_markers


def _detect_charuco(gray, board: Charuco, max_side, fixed_hw, min_corners, modern=None) -> Optional[Detection]:
    if modern is None:
        modern = _HAS_CHARUCO_DETECTOR
    search = _SearchImage(gray, max_side)
    corners, ids, _ = _find_charuco_corners(search.image, board, modern)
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
    uv, half_windows, quality = _refine_corners(search, corners, cells, fixed_hw, cap_fraction=cap_fraction)
    hw = int(np.median(half_windows))
    api = "CharucoDetector" if modern else "detectMarkers + interpolateCornersCharuco"
    method = f"charuco: {api}{search.tag()} + cornerSubPix"
    partial = len(ids) < board.object_points.shape[0]
    return _make_detection(gray, board, ids, uv, method, partial, hw, quality)


# --------------------------------------------------------------------------- circle grids


#: grey-level step between the blob detector's thresholds (OpenCV default 10)
_BLOB_THRESHOLD_STEP = 10.0
#: smallest blob area, px^2 of the search image (OpenCV default 25); smaller lets
#: clutter confuse the grid search
_BLOB_MIN_AREA = 16.0


def _blob_detector(image_shape, grid: CircleGrid):
    params = cv2.SimpleBlobDetector_Params()
    h, w = image_shape
    # a circle cannot be larger than its share of the image
    cell = (w * h) / (grid.cols * grid.rows * (2.0 if grid.asymmetric else 1.0))
    circle_fraction = np.pi * (0.5 * grid.diameter_m) ** 2 / grid.spacing_m ** 2
    params.thresholdStep = float(_BLOB_THRESHOLD_STEP)
    params.minArea = float(_BLOB_MIN_AREA)
    params.maxArea = float(max(params.minArea * 4, 2.0 * cell * circle_fraction))
    params.minDistBetweenBlobs = 10.0  # OpenCV default; grid neighbours are further apart
    params.filterByColor = True
    params.blobColor = 0
    return cv2.SimpleBlobDetector_create(params)


def _refine_circle_centres(
    gray: np.ndarray, uv: np.ndarray, radius_px: np.ndarray, neighbour_px: np.ndarray, iterations: int = 3
) -> np.ndarray:
    """Darkness-weighted centroids of the imaged circles, at full resolution.

    Inside a disc that holds the whole (blurred) circle but no neighbour, the
    weight ``clip((white - I) / (white - black), 0, 1)`` counts anti-aliased edge
    pixels by their coverage, so the result is the imaged blob's area centroid
    to a small fraction of a pixel. ``white`` is the median of a ring just outside
    the circle, ``black`` that of its core. A circle whose window leaves the image
    or shows no contrast keeps its previous centre.
    """
    h, w = gray.shape
    out = uv.astype(np.float64).copy()
    r = np.asarray(radius_px, dtype=np.float64)
    ring_in = np.maximum(1.25 * r, r + 1.5)
    outer = np.minimum(np.maximum(1.6 * r, ring_in + 1.5), np.asarray(neighbour_px) - r - 1.5)
    usable = outer > ring_in
    if not np.any(usable):
        return out
    reach = int(np.ceil(outer[usable].max())) + 1
    offsets = np.arange(-reach, reach + 1)
    for _ in range(iterations):
        base = np.floor(out).astype(np.int64)  # (K, 2) integer anchor (u, v)
        inside = usable & (base[:, 0] - reach >= 0) & (base[:, 1] - reach >= 0) \
            & (base[:, 0] + reach < w) & (base[:, 1] + reach < h)
        k = np.flatnonzero(inside)
        if len(k) == 0:
            break
        uu = base[k, 0, None, None] + offsets[None, None, :]  # (K, 1, P)
        vv = base[k, 1, None, None] + offsets[None, :, None]  # (K, P, 1)
        patch = gray[vv, uu].astype(np.float64)  # (K, P, P)
        du = uu - out[k, 0, None, None]
        dv = vv - out[k, 1, None, None]
        dist2 = du * du + dv * dv
        disc = dist2 <= (outer[k] ** 2)[:, None, None]
        ring = disc & (dist2 >= (ring_in[k] ** 2)[:, None, None])
        core = dist2 <= ((0.5 * r[k]) ** 2)[:, None, None]
        white = _masked_median(patch, ring)
        black = _masked_median(patch, core)
        ok = np.isfinite(white) & np.isfinite(black) & (white - black >= 10.0)  # grey levels
        span = np.where(ok, white - black, 1.0)[:, None, None]
        weight = np.clip((white[:, None, None] - patch) / span, 0.0, 1.0) * disc
        total = weight.sum(axis=(1, 2))
        ok &= total > 0
        total = np.where(ok, total, 1.0)
        cu = (weight * du).sum(axis=(1, 2)) / total
        cv = (weight * dv).sum(axis=(1, 2)) / total
        out[k[ok], 0] += cu[ok]
        out[k[ok], 1] += cv[ok]
    return out


def _masked_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of ``values[i][mask[i]]`` for each ``i`` (NaN where the mask is empty)."""
    n = len(values)
    flat = np.sort(np.where(mask, values, np.inf).reshape(n, -1), axis=1)  # masked-out last
    count = mask.reshape(n, -1).sum(axis=1)
    lo = np.clip((count - 1) // 2, 0, None)[:, None]
    hi = np.clip(count // 2, 0, None)[:, None]
    median = 0.5 * (np.take_along_axis(flat, lo, 1) + np.take_along_axis(flat, hi, 1))[:, 0]
    return np.where(count > 0, median, np.nan)


def _ellipse_centre_offsets(H: np.ndarray, centres_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Image offset from each circle centre's projection to the imaged ellipse's centre, px.

    Under perspective a circle images as an ellipse whose centre is not the
    image of the circle's centre. The image conic of circle ``C`` is
    ``H^-T C H^-1``, and its centre the pole of the line at infinity.
    """
    Hinv = np.linalg.inv(H)
    a, b = centres_xy[:, 0], centres_xy[:, 1]
    C = np.zeros((len(a), 3, 3))
    C[:, 0, 0] = C[:, 1, 1] = 1.0
    C[:, 0, 2] = C[:, 2, 0] = -a
    C[:, 1, 2] = C[:, 2, 1] = -b
    C[:, 2, 2] = a * a + b * b - radius_m * radius_m
    conic = Hinv.T[None] @ C @ Hinv[None]  # (K, 3, 3)
    centre = -np.linalg.solve(conic[:, :2, :2], conic[:, :2, 2:])[:, :, 0]
    return centre - _apply_homography(H, centres_xy)


def _detect_circles(gray, grid: CircleGrid, max_side) -> Optional[Detection]:
    search = _SearchImage(gray, max_side)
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
    centres = _orient_circles(centres.reshape(-1, 2).astype(np.float64), grid)
    if centres is None:
        return None
    uv = search.to_full(centres)
    # imaged radius from the local spacing: nearest neighbour x diameter / nearest pitch
    nearest_pitch = grid.spacing_m * (np.sqrt(2.0) if grid.asymmetric else 1.0)
    diff = uv[:, None, :] - uv[None, :, :]
    dist = np.sqrt((diff ** 2).sum(axis=2))
    np.fill_diagonal(dist, np.inf)
    neighbour_px = dist.min(axis=1)
    radius_px = 0.5 * grid.diameter_m / nearest_pitch * neighbour_px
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
        uv = blob_centres - _ellipse_centre_offsets(H, xy, 0.5 * grid.diameter_m)
    method = f"{grid.pattern_name}: findCirclesGrid{search.tag()} + centroid + perspective correction"
    half = int(np.clip(np.median(radius_px) * 1.3, 2, 20))
    return _make_detection(gray, grid, np.arange(len(uv)), uv, method, False, half)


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
