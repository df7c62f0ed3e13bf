"""Sub-pixel refinement of corners, and the quality figures of a detection.

Positions are pixels ``(u, v)`` (``(0, 0)`` the centre of the top-left pixel)
of the image named: the search image or the full-resolution frame (see
:class:`~camcal_ros.core.search_image.SearchImage`). Corner sets are
``(M, 2)`` float64, with ``cells`` ``(M, 2)`` integer lattice coordinates
``(col, row)`` of the same corners.

- :func:`_refine_corners`: corners found in the search image refined at full
  resolution with ``cv2.cornerSubPix`` on a lightly smoothed crop, the
  half-window sized per corner from the distance to its nearest lattice
  neighbour (0.3 x, at least 1.5 edge widths on blurred boards, clamped to
  [2, 11] px); corners from a binary image, good to 1-3 px, get a coarse
  first pass. :func:`_corner_subpix` is the cornerSubPix call with a window
  per corner.
- :func:`_quality`: ``(edge_width_px, contrast)`` around the features, the
  figures :class:`~camcal_ros.core.detection.Detection` reports (px and 8-bit
  grey levels).
- plane-to-image homographies ``uv ~ H [x, y, 1]`` from target-plane ``xy``
  (metres, target frame) to pixels: :func:`_fit_homography` (normalised DLT),
  :func:`_apply_homography`, :func:`_homography_jacobian`, and
  :func:`_homography_rms` (``Detection.homography_rms_px``).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import cv2
import numpy as np

from .search_image import SearchImage, _scratch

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


# --------------------------------------------------------------------------- sub-pixel corners


#: lattice steps to the neighbouring corners; the diagonals matter where a
#: steeply viewed square images as a thin parallelogram with a short diagonal
_NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _lattice_neighbour_distance(uv: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Distance (px) from each corner to its nearest found neighbour (of 8) on the lattice.

    ``uv`` (M, 2) image points, ``cells`` (M, 2) integer lattice coordinates
    ``(col, row)``. Corners without a found neighbour get the median of the others.
    """
    neighbours, absent = _lattice_neighbours(np.asarray(cells, dtype=np.int64).tobytes(), len(cells))
    diff = uv[neighbours] - uv  # (8, M, 2); absent neighbours point at the corner itself
    nearest = np.sqrt((np.einsum("kmd,kmd->km", diff, diff) + absent).min(axis=0))
    known = np.isfinite(nearest)
    if not np.all(known) and np.any(known):
        nearest[~known] = np.median(nearest[known])
    return nearest


@functools.lru_cache(maxsize=64)
def _lattice_neighbours(cells_bytes: bytes, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(index (8, M), absent (8, M))``: each corner's 8 lattice neighbours among
    the found corners (``index`` is the corner itself where one is absent, and
    ``absent`` is 0 where one is found, inf where not: added to squared distances)."""
    cells = np.frombuffer(cells_bytes, dtype=np.int64).reshape(m, 2)
    origin = cells.min(axis=0)
    c, r = (cells - origin).T
    grid = np.full((r.max() + 3, c.max() + 3), -1, dtype=np.int64)  # one cell of padding all round
    grid[r + 1, c + 1] = np.arange(m)
    dr, dc = np.array(_NEIGHBOURS).T
    index = grid[r[None] + 1 + dr[:, None], c[None] + 1 + dc[:, None]]
    present = index >= 0
    index = np.where(present, index, np.arange(m)[None])
    absent = np.where(present, 0.0, np.inf)
    index.setflags(write=False)
    absent.setflags(write=False)
    return index, absent


def _half_windows(neighbour_px: np.ndarray, fraction: float, cap_px: np.ndarray | None = None) -> np.ndarray:
    """Per-corner cornerSubPix half-windows from the neighbour distances (px)."""
    hw = np.floor(fraction * neighbour_px)
    if cap_px is not None:
        hw = np.minimum(hw, cap_px)
    hw = np.where(np.isfinite(hw), hw, _SUBPIX_MAX_HALF_WINDOW)
    return np.clip(hw, _SUBPIX_MIN_HALF_WINDOW, _SUBPIX_MAX_HALF_WINDOW).astype(np.int64)


def _corner_subpix(
    gray: np.ndarray,
    uv: np.ndarray,
    half_windows: np.ndarray | int,
    presmooth_sigma: float = 0.0,
    criteria=_SUBPIX_CRITERIA,
) -> np.ndarray:
    """cornerSubPix with a half-window per corner (one call per distinct size), or
    one ``half_windows`` for all.

    ``presmooth_sigma`` > 0 first blurs the region around the corners with a
    Gaussian of that sigma (px). The blurred image of a corner is still
    point-symmetric about it, so the corner does not move, but cornerSubPix's
    interpolated gradients lock far less onto pixel centres on smooth edges:
    on rendered boards sigma = 1 px cuts the error of sharp images about in half.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    half_windows = np.asarray(half_windows)
    sizes = [int(half_windows)] if half_windows.ndim == 0 else sorted(set(half_windows.tolist()))
    image = gray
    origin = None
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
    out: np.ndarray = (uv if origin is None else uv - origin).astype(np.float32).reshape(-1, 1, 2)
    if len(sizes) == 1:
        out = cv2.cornerSubPix(image, out, (sizes[0],) * 2, (-1, -1), criteria)
    else:
        # one call per window size, on contiguous runs of the corners sorted by size
        order = np.argsort(half_windows, kind="stable")
        runs = np.searchsorted(half_windows[order], sizes + [sizes[-1] + 1])
        ordered = out[order]
        for hw, start, stop in zip(sizes, runs[:-1], runs[1:]):
            ordered[start:stop] = cv2.cornerSubPix(image, ordered[start:stop], (int(hw), int(hw)), (-1, -1), criteria)
        out[order] = ordered
    refined = out.reshape(-1, 2).astype(np.float64)
    if origin is not None:
        refined += origin
    return refined


def _corner_half_windows(neighbour_px: np.ndarray, cap_fraction: float | None) -> np.ndarray:
    cap = None if cap_fraction is None else np.floor(cap_fraction * neighbour_px)
    return _half_windows(neighbour_px, _SUBPIX_WINDOW_FRACTION, cap)


def _refine_corners(
    search: SearchImage,
    uv_small: np.ndarray,
    cells: np.ndarray,
    fixed_half_window: int | None,
    cap_fraction: float | None = None,
    coarse: bool = False,
    saddle_min_edge_per_spacing: float | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float] | None, bool, QualityPatches | None]:
    """Refine corners found in the search image at full resolution.

    ``cells`` (M, 2) lattice coordinates ``(col, row)`` of the corners.
    ``cap_fraction``: also keep each half-window below ``cap_fraction x`` the
    neighbour distance (ChArUco markers sit that close to the corners).
    ``coarse``: the corners are only good to a few search pixels (found in a
    binary image) and are first brought to findChessboardCorners' own accuracy.
    ``saddle_min_edge_per_spacing``: with adaptive windows, a board whose edge
    width is at least this fraction of the corner spacing is left for
    :func:`_saddle_refine` after the first passes (the final cornerSubPix would
    be wasted on it).
    Returns ``(uv (M, 2) full-resolution pixels, half_windows (M,), quality,
    final, measured_at)``; ``quality`` is :func:`_quality`'s ``(edge_width_px,
    contrast)`` around the corners, or None where it was not measured, and
    ``measured_at`` its patches (so that a caller measuring again can tell
    whether it would measure the same); ``final`` is False where the corners
    were left for the saddle refinement (good to a few tenths of a pixel only).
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
        pre = np.clip(
            np.floor(_COARSE_WINDOW_FRACTION * neighbour_small), _COARSE_MIN_HALF_WINDOW, _COARSE_MAX_HALF_WINDOW
        ).astype(np.int64)
        uv_small = _corner_subpix(search.image, uv_small, pre, criteria=_COARSE_CRITERIA)
        return _corner_subpix(search.image, uv_small, 2, criteria=_OPENCV_FINAL_CRITERIA)

    if coarse:
        uv_small = first_pass(uv_small)
    quality = measured_at = None
    edge_width = float("nan")
    if fixed_half_window is None:
        # How blurred the corners are: a blurred corner spreads its gradients over
        # a few edge widths, and a window much smaller than that sees mostly noise.
        # The figures are those the Detection reports (the corners move by a
        # fraction of a pixel from here on, the patches not at all).
        window_px = _SUBPIX_WINDOW_FRACTION * _median(neighbour_small) * search.scale_x
        measured_at = _quality_patches(search.full.shape, search.to_full(uv_small), int(window_px))
        quality = _quality_on(search.full, measured_at)
        edge_width = quality[0]
        if not coarse and math.isfinite(edge_width) and _BLUR_WINDOW_PER_EDGE_WIDTH * edge_width > window_px:
            uv_small = first_pass(uv_small)
            quality = measured_at = None  # measured around corners that have moved since
    uv = search.to_full(uv_small)
    neighbour = _lattice_neighbour_distance(uv, cells)
    spacing = _median(neighbour)
    if fixed_half_window is not None:
        # a fixed window reproduces plain OpenCV refinement: no pre-smoothing either
        half_windows = np.full(len(uv), int(fixed_half_window))
        sigma = 0.0
    else:
        half_windows = _corner_half_windows(neighbour, cap_fraction)
        if math.isfinite(edge_width):
            # the window also spans _BLUR_WINDOW_PER_EDGE_WIDTH edge widths, as far
            # as half-way to the neighbouring corners (and clear of ChArUco markers)
            reach_fraction = _BLUR_REACH_FRACTION if cap_fraction is None else min(_BLUR_REACH_FRACTION, cap_fraction)
            blur_min = np.minimum(
                math.ceil(_BLUR_WINDOW_PER_EDGE_WIDTH * edge_width), np.floor(reach_fraction * neighbour)
            )
            half_windows = np.clip(
                np.maximum(half_windows, blur_min), _SUBPIX_MIN_HALF_WINDOW, _SUBPIX_MAX_HALF_WINDOW
            ).astype(np.int64)
        # small squares get less blur so that neighbouring edges stay apart
        sigma = _presmooth_sigma(spacing)
    scale = max(search.scale_x, search.scale_y)
    if search.downscaled and half_windows.min() < 2.0 * scale:
        # The detector's corners are good to about half a search pixel, so
        # upscaled they can be further off than a small full-resolution window
        # reaches; refining in the search image first brings them to ~0.1 px.
        neighbour_small = _lattice_neighbour_distance(uv_small, cells)
        uv_small = _corner_subpix(search.image, uv_small, _corner_half_windows(neighbour_small, cap_fraction))
        uv = search.to_full(uv_small)
    if (
        fixed_half_window is None
        and saddle_min_edge_per_spacing is not None
        and math.isfinite(edge_width)
        and edge_width >= saddle_min_edge_per_spacing * spacing
    ):
        return uv, half_windows, quality, False, measured_at
    return _corner_subpix(search.full, uv, half_windows, sigma), half_windows, quality, True, measured_at


def _presmooth_sigma(spacing_px: float) -> float:
    """The cornerSubPix pre-smoothing sigma (px) for a median corner spacing ``spacing_px``:
    :data:`_PRESMOOTH_PER_SPACING` of it, at most :data:`_PRESMOOTH_SIGMA_PX` (0 if unknown)."""
    if not math.isfinite(spacing_px):
        return 0.0
    return min(max(_PRESMOOTH_PER_SPACING * spacing_px, 0.0), _PRESMOOTH_SIGMA_PX)


# --------------------------------------------------------------------------- saddle-point refinement

#: the saddle refinement smooths each corner to a total Gaussian sigma of this
#: fraction of the corner spacing ...
_SADDLE_SIGMA_PER_SPACING = 0.1
#: ... or of this many times the board's own blur sigma (edge width / 2.56), if more ...
_SADDLE_SIGMA_PER_BLUR = 2.0
#: ... but never more than this fraction of the spacing (the neighbouring
#: corners' edges, which do not pass through the corner, stay out of reach)
_SADDLE_MAX_SIGMA_PER_SPACING = 0.25
#: smallest added smoothing (px): a sampled Gaussian derivative needs about this
_SADDLE_MIN_KERNEL_SIGMA = 0.8
#: Newton steps (of at most 1 px each) from corners good to a few tenths of a
#: pixel: two or three reach 1e-3 px on every render tried
_SADDLE_ITERATIONS = 5
#: the steps stop once every corner's last step was below this (px). Newton
#: converges quadratically near the saddle: on the 5800 corners of the
#: renders of bench/detection_recall.py the error left after a step of s px
#: was at most 0.1 s^2, i.e. at most 0.004 px here (measured: 0.002 px; the
#: median and maximum errors of every condition unchanged at 1e-4 px), a
#: tenth of the corners' noise. Most boards then take a single step; a stop
#: at 0.1 px costs a second step on most boards for 1e-3 px.
_SADDLE_STOP_STEP_PX = 0.2
#: the patch of each corner is cut once, this many pixels wider than the
#: kernel all round, so that the corner moves inside it without the kernel's
#: support jumping with the rounded position (re-cut for corners that move further)
_SADDLE_MARGIN_PX = 2


def _saddle_refine(gray: np.ndarray, uv: np.ndarray, spacing_px: float, edge_width_px: float) -> np.ndarray:
    """Chessboard corners as saddle points of the smoothed image, ``(M, 2)`` px.

    An X-junction is point-symmetric about the corner (opposite quadrants have
    the same colour), whatever the perspective, and so is its image under any
    point-symmetric blur: the gradient of the image smoothed by a Gaussian
    vanishes exactly at the corner, which is a saddle there (Lucchese & Mitra
    2002; Placht et al., ROCHADE, 2014, fit the same saddle with a quadratic).
    Each corner is moved by Newton steps ``-H^-1 g`` on the gradient ``g`` and
    Hessian ``H`` of ``G_sigma * image`` evaluated at the corner itself with
    sampled Gaussian-derivative kernels (no image-sized filtering), until the
    steps are below :data:`_SADDLE_STOP_STEP_PX` (quadratic convergence: the
    corners are then within 0.004 px of the saddle, measured 0.002 px).

    The smoothing brings the total blur to ``max(0.1 x spacing, 2 x board blur)``
    sigma, at most 0.25 x spacing: enough for the quadratic shape near the
    saddle to hold and for noise to average out, little enough that the next
    corners' edges stay out of the kernel. Unlike ``cornerSubPix``, whose window
    must end before the neighbouring squares, this does not lose accuracy on
    blurred boards of small squares (on the renders of
    ``bench/detection_recall.py``: 0.04 instead of 0.12 px median error).

    An illumination gradient (vignetting, uneven light) adds a slope that moves
    the saddle; it is estimated from the smoothed grey level at the corners (a
    quadratic surface over the board, which tracks the illumination since every
    corner sits at mid-grey) and subtracted from ``g``.

    All corners are stepped together: each iteration is a few dozen batched
    numpy operations on ``(M, n, n)`` patches cut once per corner, whatever
    the number of corners (one or two iterations on most boards).

    ``spacing_px``: median distance to the nearest lattice neighbour;
    ``edge_width_px``: the board's 10-90 % edge rise (:func:`_quality`).
    Corners where the smoothed image is not a saddle (determinant of ``H`` >= 0)
    keep their position.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    blur_sigma = edge_width_px / 2.56 if math.isfinite(edge_width_px) else 0.0
    total = max(_SADDLE_SIGMA_PER_SPACING * spacing_px, _SADDLE_SIGMA_PER_BLUR * blur_sigma)
    total = min(max(total, 1.0), max(1.0, _SADDLE_MAX_SIGMA_PER_SPACING * spacing_px))
    sigma = max(math.sqrt(max(total**2 - blur_sigma**2, 0.0)), _SADDLE_MIN_KERNEL_SIGMA)
    # the kernel reaches 3 sigma + 1 px from the corner; the patch a margin more
    reach = math.ceil(3.0 * sigma) + 1 + _SADDLE_MARGIN_PX
    n = 2 * reach + 1
    h, w = gray.shape
    if h < n or w < n:
        return uv.copy()
    flat = np.ascontiguousarray(gray).ravel()
    window = (np.arange(n)[:, None] * w + np.arange(n)).ravel()  # (n*n,) flat offsets of a patch
    top_left = np.array([w - n, h - n])
    inv_s2 = 1.0 / sigma**2
    p = uv.copy()
    # per corner: the pixel the patch is centred on, and the patch's pixel
    # coordinates (moved inside the frame at its border: the kernel weights use
    # the true offsets, so an off-centre patch only truncates)
    anchor = np.rint(p).astype(np.int64)  # (M, 2)
    origin = np.minimum(np.maximum(anchor - reach, 0), top_left)
    patches = flat[(origin[:, 1] * w + origin[:, 0])[:, None] + window].reshape(-1, n, n).astype(np.float32)
    pixels = origin[:, :, None] + np.arange(n)  # (M, 2, n): u of the columns, v of the rows
    # the illumination's slope, from the grey level at every corner (moves by
    # < 1 px from here: fitted once; none for boards too small to fit it)
    slope = None
    for _ in range(_SADDLE_ITERATIONS):
        # separable kernels of sum_q I(q) G(p - q) and its p-derivatives, e = p - q;
        # every corner is stepped each time (the arrays are small: the number of
        # numpy calls, not their size, sets the cost)
        k = _gaussian_kernels(p[:, :, None] - pixels, inv_s2)  # (M, 2, 3, n): u, v
        S = np.matmul(k[:, 1], np.matmul(patches, k[:, 0].transpose(0, 2, 1)))  # (M, 3, 3): [v-order, u-order]
        if slope is None and len(p) >= 10:
            slope = _illumination_slope(p, S[:, 0, 0])
        g = S[:, _GRADIENT_AT, _GRADIENT_AT[::-1]]  # (M, 2): d/du, d/dv
        if slope is not None:
            g -= slope
        diagonal = S[:, _CURVATURE_AT, _CURVATURE_AT[::-1]]  # (M, 2): d2/dv2, d2/du2
        ixy = S[:, 1, 1]
        det = diagonal[:, 0] * diagonal[:, 1] - ixy * ixy
        # the Newton step -H^-1 g with H = [[Iuu, Iuv], [Iuv, Ivv]] in closed form
        step = (ixy[:, None] * g[:, ::-1] - diagonal * g) / np.where(det < 0.0, det, -1.0)[:, None]
        step = np.where((det < 0.0)[:, None], np.clip(step, -1.0, 1.0), 0.0)
        p += step
        if np.abs(step).max() < _SADDLE_STOP_STEP_PX:
            break
        # a corner that left its patch's margin gets a patch centred on it again
        moved = np.flatnonzero(np.abs(p - anchor).max(axis=1) > _SADDLE_MARGIN_PX)
        if len(moved):
            anchor[moved] = np.rint(p[moved]).astype(np.int64)
            origin = np.minimum(np.maximum(anchor[moved] - reach, 0), top_left)
            patches[moved] = flat[(origin[:, 1] * w + origin[:, 0])[:, None] + window].reshape(-1, n, n)
            pixels[moved] = origin[:, :, None] + np.arange(n)
    return p


#: where the gradient (d/du at [0, 1], d/dv at [1, 0]) and the curvatures
#: (d2/dv2 at [2, 0], d2/du2 at [0, 2]) sit in the (3, 3) moments
#: ``[v-order, u-order]`` of :func:`_saddle_refine`
_GRADIENT_AT = np.array([0, 1])
_CURVATURE_AT = np.array([2, 0])


def _gaussian_kernels(e: np.ndarray, inv_s2: float) -> np.ndarray:
    """``(..., 3, n)`` float32 rows ``[G, dG/dp, d2G/dp2]`` of a normalised 1-D
    Gaussian at offsets ``e = p - q`` (..., n), px (float32 keeps 1e-6 px in
    the Newton step, and the products with the patches cheaper)."""
    g = np.exp((-0.5 * inv_s2) * (e * e))
    g /= g.sum(axis=-1, keepdims=True)
    out = np.empty(e.shape[:-1] + (3, e.shape[-1]), dtype=np.float32)
    out[..., 0, :] = g
    ge = g * e
    out[..., 1, :] = -inv_s2 * ge
    out[..., 2, :] = inv_s2 * (inv_s2 * ge * e - g)
    return out


def _illumination_slope(uv: np.ndarray, level: np.ndarray) -> np.ndarray:
    """``(M, 2)`` gradient (grey levels / px) at ``uv`` of a quadratic surface fitted
    to the smoothed grey ``level`` (M,) at the corners: the illumination's slope."""
    d = uv - uv.mean(axis=0)
    scale = max(math.sqrt(float(np.vdot(d, d)) / d.size), 1.0)  # conditions the fit only
    d /= scale
    basis = np.empty((len(d), 6))  # [1, x, y, x^2, x y, y^2]
    basis[:, 0] = 1.0
    basis[:, 1:3] = d
    basis[:, 3:5] = d * d[:, :1]
    basis[:, 5] = d[:, 1] * d[:, 1]
    c = np.linalg.lstsq(basis, level, rcond=None)[0]
    # the surface's gradient [c1 + 2 c3 x + c4 y, c2 + c4 x + 2 c5 y], back in px
    return (c[1:3] + d @ np.array([[2.0 * c[3], c[4]], [c[4], 2.0 * c[5]]])) / scale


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


class QualityPatches(NamedTuple):
    """Where :func:`_quality` looks: ``radius`` (px) and the ``(K, 2)`` integer
    ``(u, v)`` centres of its square patches (at most 24, inside the frame)."""

    radius: int
    centres: np.ndarray

    def same_as(self, other: QualityPatches | None) -> bool:
        """True if ``other`` is the same set of patches (the figures would be the same)."""
        return (
            other is not None
            and other.radius == self.radius
            and other.centres.shape == self.centres.shape
            and bool(np.array_equal(other.centres, self.centres))
        )


def _quality_patches(shape: tuple[int, ...], uv: np.ndarray, half_size: int) -> QualityPatches:
    """The patches :func:`_quality` measures around ``uv`` (M, 2) px in an image of ``shape`` (h, w)."""
    h, w = shape[:2]
    r = int(min(max(half_size, 3), 8))  # enough to hold black, white and an edge
    if len(uv) > 24:
        uv = uv[_spread_picks(len(uv), 24)]
    centre = np.rint(uv).astype(np.int64)
    keep = np.all((centre >= r + 1) & (centre < (w - r - 1, h - r - 1)), axis=1)
    return QualityPatches(r, centre[keep])


def _quality(gray: np.ndarray, uv: np.ndarray, half_size: int) -> tuple[float, float]:
    """``(edge_width_px, contrast)``: medians over square patches around ``uv``.

    At most 24 features (spread over the ids) are looked at: the medians do not
    need more, and the cost stays flat for large boards.
    """
    return _quality_on(gray, _quality_patches(gray.shape, uv, half_size))


@functools.lru_cache(maxsize=32)
def _patch_offsets(r: int, w: int) -> np.ndarray:
    """Flat offsets ``(side * side,)`` of a ``side = 2r + 3`` square patch in an image ``w`` px wide."""
    offsets = np.arange(-r - 1, r + 2)
    window = (offsets[:, None] * w + offsets[None, :]).ravel()
    window.setflags(write=False)
    return window


def _quality_on(gray: np.ndarray, patches: QualityPatches) -> tuple[float, float]:
    """:func:`_quality` on the patches of :func:`_quality_patches`."""
    r, centre = patches
    k = len(centre)
    if k == 0:
        return float("nan"), float("nan")
    w = gray.shape[1]
    side = 2 * r + 3
    pixels = np.ascontiguousarray(gray).ravel()[(centre[:, 1] * w + centre[:, 0])[:, None] + _patch_offsets(r, w)]
    pixels = pixels.reshape(k, side, side).astype(np.float32)  # (K, 2r+3, 2r+3)
    gy = pixels[:, 2:, 1:-1] - pixels[:, :-2, 1:-1]
    gx = pixels[:, 1:-1, 2:] - pixels[:, 1:-1, :-2]
    steepest = 0.5 * np.sqrt((gx * gx + gy * gy).reshape(k, -1).max(axis=1))
    ranked = np.sort(pixels[:, 1:-1, 1:-1].reshape(k, -1), axis=1)
    n = ranked.shape[1]
    contrast = ranked[:, int(0.95 * (n - 1))] - ranked[:, int(0.05 * (n - 1))]  # 95th - 5th percentile
    valid = steepest > 0
    # rise distance of a blurred step ~ contrast / steepest slope (Gaussian: 2.56 sigma)
    width = _median(contrast[valid] / steepest[valid]) if np.any(valid) else float("nan")
    return width, _median(contrast)


def _fit_homography(xy: np.ndarray, uv: np.ndarray) -> np.ndarray | None:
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


def _homography_jacobian(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``(2, 2)`` derivative of the image point ``H [x, y, 1]`` (px) w.r.t. the plane point ``xy`` (2,)."""
    x, y = xy
    p = H @ np.array([x, y, 1.0])
    J = np.empty((2, 2))
    for a in range(2):
        J[a] = (H[a, :2] * p[2] - p[a] * H[2, :2]) / p[2] ** 2
    return J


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
    A: np.ndarray = np.zeros((len(a), 2, 9))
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
