"""Circle grids: the blob detector for ``findCirclesGrid``, and centre refinement.

:func:`_blob_detector` configures ``cv2.SimpleBlobDetector`` for a grid in an
image of a given ``(h, w)`` shape (areas in px^2 of that image).
:func:`_refine_circle_centres` moves ``(K, 2)`` centres, pixels ``(u, v)`` of
the full-resolution frame, to the darkness-weighted centroids of the imaged
circles, and :func:`ellipse_centre_offsets` gives the ``(K, 2)`` px offsets
from the images of the circle centres to those of the ellipses' centres under
a plane-to-image homography (target-plane metres to pixels), which perspective
makes differ. :func:`_orient_marked_grid` orders a
:class:`~camcal_ros.core.targets.MarkedCircleGrid` by its larger origin circle.
"""

from __future__ import annotations

import cv2
import numpy as np

from .corner_refinement import _apply_homography
from .target_orientation import _right_handed, _turns
from .targets import CircleGrid, MarkedCircleGrid

#: grey-level step between the blob detector's thresholds (OpenCV default 10)
_BLOB_THRESHOLD_STEP = 10.0
#: smallest blob area, px^2 of the search image (OpenCV default 25); smaller lets
#: clutter confuse the grid search
_BLOB_MIN_AREA = 16.0


def _blob_detector(image_shape, grid: CircleGrid):
    params = cv2.SimpleBlobDetector.Params()
    h, w = image_shape
    # a circle cannot be larger than its share of the image
    cell = (w * h) / (grid.cols * grid.rows * (2.0 if grid.asymmetric else 1.0))
    assert grid.diameter_m is not None  # CircleGrid sets its default (0.4 x spacing)
    largest = grid.marker_diameter_m if isinstance(grid, MarkedCircleGrid) else grid.diameter_m
    assert largest is not None
    circle_fraction = np.pi * (0.5 * largest) ** 2 / grid.spacing_m**2
    params.thresholdStep = float(_BLOB_THRESHOLD_STEP)
    params.minArea = float(_BLOB_MIN_AREA)
    params.maxArea = float(max(params.minArea * 4, 2.0 * cell * circle_fraction))
    params.minDistBetweenBlobs = 10.0  # OpenCV default; grid neighbours are further apart
    params.filterByColor = True
    params.blobColor = 0
    return cv2.SimpleBlobDetector.create(params)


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
        inside = (
            usable
            & (base[:, 0] - reach >= 0)
            & (base[:, 1] - reach >= 0)
            & (base[:, 0] + reach < w)
            & (base[:, 1] + reach < h)
        )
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


#: the origin circle of a marked grid must image at least this many times the area of
#: the runner-up corner circle (printed: 1.5^2 = 2.25 x by default, at least 1.3^2 =
#: 1.69 x; perspective across one spacing changes the ratio by a few per cent)
_MARKER_AREA_RATIO = 1.4


def _orient_marked_grid(gray: np.ndarray, centres: np.ndarray, grid: MarkedCircleGrid) -> np.ndarray | None:
    """Order ``findCirclesGrid``'s ``(rows*cols, 2)`` centres so that id 0 is the large origin circle.

    The ordering is made right-handed (as every target's, see
    :mod:`~camcal_ros.core.target_orientation`), then of the turns that keep the
    grid's shape (half turns; quarter turns too when ``rows == cols``) the one
    whose first circle is the largest of the corner circles is taken. Size is
    the dark area around each corner centre, over the squared distance to its
    grid neighbours (which cancels the local scale of perspective). None when
    no corner circle stands out (:data:`_MARKER_AREA_RATIO`): a board without
    the marker, or one too blurred or small to tell, is not given ids at random.

    Parameters
    ----------
    gray : (H, W) uint8
        The image the centres were found in.
    centres : (rows*cols, 2) float
        Pixels ``(u, v)`` of ``gray``.
    """
    rows, cols = grid.rows, grid.cols
    candidates = _turns(_right_handed(centres.reshape(rows, cols, 2)))
    sizes = [_relative_dark_area(gray, turned) for _, turned in candidates]
    order = np.argsort(sizes)[::-1]
    best, runner_up = sizes[order[0]], sizes[order[1]]
    if not (np.isfinite(best) and best >= _MARKER_AREA_RATIO * max(runner_up, 1e-12)):
        return None
    return candidates[order[0]][1].reshape(-1, 2)


def _relative_dark_area(gray: np.ndarray, grid_uv: np.ndarray) -> float:
    """Dark area around ``grid_uv[0, 0]`` (px^2) over the squared distance to its neighbours.

    Dark: below the midpoint of the darkest and brightest pixel within half a
    grid step of the centre, which holds the whole circle (diameter < 0.8 x
    spacing) and no neighbour. NaN where that window leaves the image.
    """
    centre = grid_uv[0, 0]
    step = 0.5 * (np.linalg.norm(grid_uv[0, 1] - centre) + np.linalg.norm(grid_uv[1, 0] - centre))
    reach = 0.5 * step
    h, w = gray.shape
    u0, v0 = int(np.floor(centre[0] - reach)), int(np.floor(centre[1] - reach))
    u1, v1 = int(np.ceil(centre[0] + reach)), int(np.ceil(centre[1] + reach))
    if u0 < 0 or v0 < 0 or u1 >= w or v1 >= h or step <= 0:
        return float("nan")
    patch = gray[v0 : v1 + 1, u0 : u1 + 1].astype(np.float64)
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    disc = (uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= reach**2
    values = patch[disc]
    threshold = 0.5 * (values.min() + values.max())
    return float(np.count_nonzero(values < threshold)) / step**2


def ellipse_centre_offsets(H: np.ndarray, centres_xy: np.ndarray, radius_m) -> np.ndarray:
    """Image offset from each circle centre's projection to the imaged ellipse's centre.

    Under perspective a circle images as an ellipse whose centre is not the
    image of the circle's centre. The image conic of circle ``C`` is
    ``H^-T C H^-1``, and its centre the pole of the line at infinity. This is
    the perspective correction of circle-grid centres in
    :func:`~camcal_ros.core.detection.detect` (subtracted from the blob
    centroids), public so that its geometry is tested on its own.

    Parameters
    ----------
    H : (3, 3) float
        Plane-to-image homography: target-plane ``(x, y)`` metres to pixels
        ``(u, v)`` (pixel centres at integers).
    centres_xy : (K, 2) float
        Circle centres in the target plane, metres.
    radius_m : float or (K,) float
        Circle radius, metres (one for all, or one per circle).

    Returns
    -------
    (K, 2) float64
        ``ellipse centre - H(centre)`` per circle, pixels ``(u, v)``.
    """
    Hinv = np.linalg.inv(H)
    a, b = centres_xy[:, 0], centres_xy[:, 1]
    C = np.zeros((len(a), 3, 3))
    C[:, 0, 0] = C[:, 1, 1] = 1.0
    C[:, 0, 2] = C[:, 2, 0] = -a
    C[:, 1, 2] = C[:, 2, 1] = -b
    radius = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), a.shape)
    C[:, 2, 2] = a * a + b * b - radius * radius
    conic = Hinv.T[None] @ C @ Hinv[None]  # (K, 3, 3)
    centre = -np.linalg.solve(conic[:, :2, :2], conic[:, :2, 2:])[:, :, 0]
    return centre - _apply_homography(H, centres_xy)
