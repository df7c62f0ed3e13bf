"""Find calibration targets in images, fast enough for a 30 fps stream.

Pixel coordinates are OpenCV's: ``(u, v)`` with ``(0, 0)`` the centre of the
top-left pixel. ``image_size`` is ``(width, height)``.

How :func:`detect` spends its time
----------------------------------
A plain ``cv2.findChessboardCorners`` is cheap when a board is in view (about
2 ms at 640x480) but costs 0.2-3 s on a frame *without* one, because it retries
dozens of threshold and dilation variants before giving up; its
``CALIB_CB_FAST_CHECK`` does not help on cluttered scenes, whose rectangles pass
its binary pre-check. So detection runs as a cascade:

1. **search image**: the frame is converted to 8-bit grey and shrunk
   (``cv2.INTER_AREA``) so its longer side is at most ``search_max_side`` pixels;
2. **gate** (chessboards): ``cv2.checkChessboard`` on the search image rejects a
   frame without a board in a few milliseconds;
3. **detect** on the search image (``findChessboardCorners``, the ArUco/ChArUco
   detector, or ``findCirclesGrid``);
4. **refine** at full resolution, only around the features: corners with
   ``cv2.cornerSubPix`` on a lightly smoothed crop, the window sized per corner
   from the imaged squares; circle centres with a darkness-weighted centroid
   corrected for perspective.

Smallest boards found
---------------------
Sizes are in pixels *of the search image*; multiply by ``longer_side /
search_max_side`` for the frame. Chessboard squares must image at 13 px or more:
the gate ignores blobs smaller than 10 px after a 1-px erosion (the detector
itself would manage 8 px, but only at the cost of the slow no-board case).
ChArUco markers need a perimeter of 3 % of the search image's longer side
(OpenCV's ``minMarkerPerimeterRate``), circles an area of 16 px^2 (4.5 px
diameter). Pass a larger ``search_max_side``, or ``None`` for the full frame,
to find smaller boards; the no-board time grows with the searched area (about
14 ms at 1280x720 and 33 ms at 1920x1080 for the chessboard gate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

import cv2
import numpy as np

from .errors import DetectionError
from .targets import Charuco, Chessboard, CircleGrid

Target = Union[Chessboard, Charuco, CircleGrid]

#: cornerSubPix stopping rule: 40 iterations or a step below 1e-4 px
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-4)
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
_SUBPIX_MIN_HALF_WINDOW = 2
_SUBPIX_MAX_HALF_WINDOW = 11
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
        How the points were found, e.g. ``"chessboard: findChessboardCorners@0.50x + cornerSubPix"``.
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
        per corner, ``0.3 x`` the distance to the nearest neighbouring corner,
        clamped to [2, 11] (ChArUco: also kept off the markers).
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
            self.image = cv2.resize(gray, (ws, hs), interpolation=cv2.INTER_AREA)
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
    cells = np.asarray(cells, dtype=np.int64)
    origin = cells.min(axis=0)
    c, r = (cells - origin).T
    grid = np.full((r.max() + 3, c.max() + 3, 2), np.nan)  # one cell of NaN padding all round
    grid[r + 1, c + 1] = uv
    nearest = np.full(len(uv), np.inf)
    for dr, dc in _NEIGHBOURS:
        d = np.hypot(*(grid[r + 1 + dr, c + 1 + dc] - uv).T)
        nearest = np.fmin(nearest, np.where(np.isnan(d), np.inf, d))
    known = np.isfinite(nearest)
    if np.any(known):
        nearest[~known] = np.median(nearest[known])
    return nearest


def _half_windows(neighbour_px: np.ndarray, fraction: float, cap_px: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-corner cornerSubPix half-windows from the neighbour distances (px)."""
    hw = np.floor(fraction * neighbour_px)
    if cap_px is not None:
        hw = np.minimum(hw, cap_px)
    hw = np.where(np.isfinite(hw), hw, _SUBPIX_MAX_HALF_WINDOW)
    return np.clip(hw, _SUBPIX_MIN_HALF_WINDOW, _SUBPIX_MAX_HALF_WINDOW).astype(np.int64)


def _corner_subpix(
    gray: np.ndarray, uv: np.ndarray, half_windows: np.ndarray, presmooth_sigma: float = 0.0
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
    if presmooth_sigma > 0:
        h, w = gray.shape
        pad = int(np.max(half_windows)) + int(np.ceil(4 * presmooth_sigma)) + 3
        u0 = max(int(np.floor(uv[:, 0].min())) - pad, 0)
        v0 = max(int(np.floor(uv[:, 1].min())) - pad, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, w)
        v1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, h)
        image = cv2.GaussianBlur(gray[v0:v1, u0:u1].astype(np.float32), (0, 0), presmooth_sigma)
        origin = np.array([u0, v0], dtype=np.float64)
    out = (uv - origin).astype(np.float32).reshape(-1, 1, 2)
    for hw in np.unique(half_windows):
        pick = half_windows == hw
        out[pick] = cv2.cornerSubPix(image, out[pick].copy(), (int(hw), int(hw)), (-1, -1), _SUBPIX_CRITERIA)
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
) -> tuple[np.ndarray, np.ndarray]:
    """Refine corners found in the search image at full resolution.

    ``cells`` (M, 2) lattice coordinates ``(col, row)`` of the corners.
    ``cap_fraction``: also keep each half-window below ``cap_fraction x`` the
    neighbour distance (ChArUco markers sit that close to the corners).
    Returns ``(uv (M, 2) full-resolution pixels, half_windows (M,))``.
    """
    uv_small = np.asarray(uv_small, dtype=np.float64).reshape(-1, 2)
    uv = search.to_full(uv_small)
    neighbour = _lattice_neighbour_distance(uv, cells)
    if fixed_half_window is not None:
        # a fixed window reproduces plain OpenCV refinement: no pre-smoothing either
        half_windows = np.full(len(uv), int(fixed_half_window))
        sigma = 0.0
    else:
        half_windows = _corner_half_windows(neighbour, cap_fraction)
        # small squares get less blur so that neighbouring edges stay apart
        spacing = float(np.median(neighbour))
        sigma = float(np.clip(_PRESMOOTH_PER_SPACING * spacing, 0.0, _PRESMOOTH_SIGMA_PX)) if np.isfinite(spacing) else 0.0
    scale = max(search.scale_x, search.scale_y)
    if search.downscaled and half_windows.min() < 2.0 * scale:
        # The detector's corners are good to about half a search pixel, so
        # upscaled they can be further off than a small full-resolution window
        # reaches; refining in the search image first brings them to ~0.1 px.
        neighbour_small = _lattice_neighbour_distance(uv_small, cells)
        uv_small = _corner_subpix(search.image, uv_small, _corner_half_windows(neighbour_small, cap_fraction))
        uv = search.to_full(uv_small)
    return _corner_subpix(search.full, uv, half_windows, sigma), half_windows


# --------------------------------------------------------------------------- quality


def _quality(gray: np.ndarray, uv: np.ndarray, half_size: int) -> tuple[float, float]:
    """``(edge_width_px, contrast)``: medians over square patches around ``uv``.

    At most 24 features (spread over the ids) are looked at: the medians do not
    need more, and the cost stays flat for large boards.
    """
    h, w = gray.shape
    r = int(np.clip(half_size, 3, 8))  # enough to hold black, white and an edge
    if len(uv) > 24:
        uv = uv[np.linspace(0, len(uv) - 1, 24).round().astype(np.int64)]
    centre = np.round(uv).astype(np.int64)
    keep = (centre[:, 0] >= r + 1) & (centre[:, 0] < w - r - 1) & (centre[:, 1] >= r + 1) & (centre[:, 1] < h - r - 1)
    if not np.any(keep):
        return float("nan"), float("nan")
    centre = centre[keep]
    offsets = np.arange(-r - 1, r + 2)
    rows = centre[:, 1, None, None] + offsets[None, :, None]
    cols = centre[:, 0, None, None] + offsets[None, None, :]
    patches = gray[rows, cols].astype(np.float64)  # (K, 2r+3, 2r+3)
    gy = 0.5 * (patches[:, 2:, 1:-1] - patches[:, :-2, 1:-1])
    gx = 0.5 * (patches[:, 1:-1, 2:] - patches[:, 1:-1, :-2])
    steepest = np.sqrt(gx * gx + gy * gy).reshape(len(centre), -1).max(axis=1)
    inner = patches[:, 1:-1, 1:-1].reshape(len(centre), -1)
    n = inner.shape[1]
    k_low, k_high = int(0.05 * (n - 1)), int(0.95 * (n - 1))
    ranked = np.partition(inner, (k_low, k_high), axis=1)  # 5th/95th percentiles, cheaply
    contrast = ranked[:, k_high] - ranked[:, k_low]
    valid = steepest > 0
    # rise distance of a blurred step ~ contrast / steepest slope (Gaussian: 2.56 sigma)
    width = np.median(contrast[valid] / steepest[valid]) if np.any(valid) else float("nan")
    return float(width), float(np.median(contrast))


def _fit_homography(xy: np.ndarray, uv: np.ndarray) -> Optional[np.ndarray]:
    """Normalised DLT homography ``uv ~ H [xy; 1]`` from (N >= 4) point pairs (Hartley-Zisserman alg. 4.2)."""

    def normaliser(p):
        mean = p.mean(axis=0)
        scale = np.sqrt(2.0) / max(np.mean(np.linalg.norm(p - mean, axis=1)), 1e-12)
        return np.array([[scale, 0.0, -scale * mean[0]], [0.0, scale, -scale * mean[1]], [0.0, 0.0, 1.0]])

    Tx, Tu = normaliser(xy), normaliser(uv)
    a = xy * Tx[0, 0] + Tx[:2, 2]
    b = uv * Tu[0, 0] + Tu[:2, 2]
    n = len(a)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = a, 1.0
    A[0::2, 6:8], A[0::2, 8] = -b[:, :1] * a, -b[:, 0]
    A[1::2, 3:5], A[1::2, 5] = a, 1.0
    A[1::2, 6:8], A[1::2, 8] = -b[:, 1:] * a, -b[:, 1]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < 1e-12 * sv[0]:
        return None
    H = np.linalg.inv(Tu) @ vt[-1].reshape(3, 3) @ Tx
    return H / H[2, 2] if abs(H[2, 2]) > 1e-15 else H


def _apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = xy @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:]


def _homography_rms(object_xy: np.ndarray, uv: np.ndarray) -> float:
    if len(uv) < 5:
        return 0.0 if len(uv) == 4 else float("nan")
    H = _fit_homography(object_xy, uv)
    if H is None:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((_apply_homography(H, object_xy) - uv) ** 2, axis=1))))


def _make_detection(gray, target, ids, uv, method, partial, feature_half_size) -> Detection:
    order = np.argsort(ids, kind="stable")
    ids = np.asarray(ids, dtype=np.int64)[order]
    uv = np.ascontiguousarray(uv[order], dtype=np.float64)
    object_points = np.array(target.object_points[ids], dtype=np.float64)
    edge_width, contrast = _quality(gray, uv, feature_half_size)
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
    ex = np.mean(grid[:, -1] - grid[:, 0], axis=0)
    ey = np.mean(grid[-1, :] - grid[0, :], axis=0)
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


def _sample(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean grey value in a 3x3 neighbourhood of each point (clipped to the image)."""
    h, w = gray.shape
    u = np.clip(np.round(uv[:, 0]).astype(np.int64), 1, w - 2)
    v = np.clip(np.round(uv[:, 1]).astype(np.int64), 1, h - 2)
    total = np.zeros(len(uv))
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            total += gray[v + dv, u + du]
    return total / 9.0


def _orient_chessboard(gray: np.ndarray, corners: np.ndarray, board: Chessboard) -> np.ndarray:
    """Reorder OpenCV's ``(rows*cols, 2)`` corners to the guarantee stated in :func:`detect`."""
    grid = _right_handed(corners.reshape(board.rows, board.cols, 2))
    # colour of each inner square, sampled at the mean of its four corners
    centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])
    colour = _sample(gray, centres.reshape(-1, 2)).reshape(centres.shape[:2])
    candidates = []
    for k, turned in _turns(grid):
        c = np.rot90(colour, k, axes=(0, 1))
        i, j = np.indices(c.shape)
        # the square after inner corner (i, j) is black when i + j is even
        darkness = float(np.mean(c[(i + j) % 2 == 1]) - np.mean(c[(i + j) % 2 == 0]))
        candidates.append((darkness, _x_axis_rightness(turned), turned))
    best_darkness = max(d for d, _, _ in candidates)
    # orderings whose colours fit as well as the best one are indistinguishable
    tied = [cand for cand in candidates if cand[0] >= best_darkness - 1e-6 * (abs(best_darkness) + 1)]
    _, _, chosen = max(tied, key=lambda cand: cand[1])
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


# --------------------------------------------------------------------------- chessboard


def _detect_chessboard(gray, board: Chessboard, max_side, fixed_hw) -> Optional[Detection]:
    search = _SearchImage(gray, max_side)
    # checkChessboard is the gate: without it a board-less frame costs
    # findChessboardCorners hundreds of milliseconds of retries.
    if not cv2.checkChessboard(search.image, board.pattern_size):
        return None
    found, corners = cv2.findChessboardCorners(search.image, board.pattern_size, flags=_CHESSBOARD_FLAGS)
    if not found or corners is None:
        return None
    corners = _orient_chessboard(search.image, corners.reshape(-1, 2).astype(np.float64), board)
    j, i = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    cells = np.column_stack([j.ravel(), i.ravel()])
    uv, half_windows = _refine_corners(search, corners, cells, fixed_hw)
    hw = int(np.median(half_windows))
    method = f"chessboard: findChessboardCorners{search.tag()} + cornerSubPix"
    return _make_detection(gray, board, np.arange(len(uv)), uv, method, False, hw)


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
    uv, half_windows = _refine_corners(search, corners, cells, fixed_hw, cap_fraction=cap_fraction)
    hw = int(np.median(half_windows))
    api = "CharucoDetector" if modern else "detectMarkers + interpolateCornersCharuco"
    method = f"charuco: {api}{search.tag()} + cornerSubPix"
    partial = len(ids) < board.object_points.shape[0]
    return _make_detection(gray, board, ids, uv, method, partial, hw)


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
