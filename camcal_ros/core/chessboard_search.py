"""Find a chessboard's inner corners in the search image; repair misplaced corners.

Steps 2-4 of the cascade described in :mod:`camcal_ros.core.detection`:

- **quick attempt**, :func:`_binary_attempt`: one ``findChessboardCorners``
  attempt (``CALIB_CB_PLAIN``) on the image binarised by Otsu's threshold and
  dilated;
- **locate**, :func:`saddle_points` and :func:`lattice_regions`: saddle points
  of the grey levels linked into lattice-like clusters (:class:`LatticeRegion`);
- **decode**, :func:`decode_region`: OpenCV's full cascade and/or single
  attempts on a crop around a cluster.

The locate and decode stages are public: they are the stages of the search,
documented with their shapes and units and tested on their own (the evidence a
board leaves, and what clutter leaves, is easier to pin down stage by stage than
through :func:`~camcal_ros.core.detection.detect` alone). The rest of the
module is private to :mod:`camcal_ros.core.detection`.

:func:`_find_chessboard` runs them in turn and returns ``(view, corners, how)``:
the image the corners were found in (the search image, or the full frame for
small squares of a downscaled one), the ``(rows*cols, 2)`` corners in
OpenCV's row-major order in pixels ``(u, v)`` of that image, and a note on
the path taken. Saddle points and regions are in search-image pixels.

After refinement, :func:`_repair_misfits` refines again the corners left off
the line through their lattice neighbours (``cells`` are ``(col, row)``
lattice coordinates, :func:`_board_cells`).

OpenCV without ``CALIB_CB_PLAIN`` (4.6; :data:`HAS_SINGLE_ATTEMPTS` False)
has no single attempts: the quick attempt is then ``cv2.checkChessboard`` as a
gate before the full search of the search image, and regions are decoded by the
full cascade only. The functions that branch on it take ``single_attempts``
(default: what this OpenCV offers), so that the 4.6 path also runs, and is
tested, on newer OpenCV (``detect(..., paths=DetectorPaths(...))``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .corner_refinement import (
    _PRESMOOTH_PER_SPACING,
    _PRESMOOTH_SIGMA_PX,
    _SUBPIX_MIN_HALF_WINDOW,
    _SUBPIX_WINDOW_FRACTION,
    _corner_subpix,
    _lattice_neighbour_distance,
    _median,
)
from .search_image import SearchImage, _scratch
from .targets import Chessboard

# --------------------------------------------------------------------------- locating the board

#: whether this OpenCV (not 4.6) can run a single findChessboardCorners attempt
#: on a binary image we made (CALIB_CB_PLAIN); without it only the full retry
#: cascade exists. The default of every ``single_attempts`` parameter.
HAS_SINGLE_ATTEMPTS: bool = hasattr(cv2, "CALIB_CB_PLAIN")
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
#: below this corner spacing (search px) a region of a downscaled frame is
#: decoded at full resolution (:func:`decode_region`)
FULL_RES_BELOW_SPACING_PX = 12.0
#: pixels Otsu's threshold is computed from
_OTSU_SAMPLES = 20000
#: at most this many regions are decoded per analysed image
_MAX_REGIONS = 2
#: a refined chessboard corner further off the line through its neighbours than
#: this fraction of the spacing is refined again from their midpoint
_MISFIT_FRACTION = 0.2
_CHESSBOARD_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
#: findChessboardCornersSB with the flags calibration users pass (the escalation)
_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
#: the escalation runs only on a cluster of at least this fraction of the board's
#: corners (and at most _CASCADE_MAX_FRACTION): below it the board is cut by the
#: frame or covered, and OpenCV's detectors, which want the whole board, fail too
_ESCALATE_MIN_FRACTION = 0.75
#: ... whose corners are at least this far apart (full-resolution px): OpenCV's
#: detectors find no squares smaller than about 5-6 px
_ESCALATE_MIN_SPACING_PX = 5.0
#: the whole-frame attempts of the escalation (hundreds of ms when they fail)
#: only for clusters at least this far apart: denser lattices are mostly
#: keyboards, grilles and screens (in the OpenCV sample scenes: 4-6 px), and SB
#: on the crop (milliseconds at that size) finds the boards among them
_ESCALATE_WHOLE_FRAME_MIN_SPACING_PX = 7.0
#: a downscaled search that found nothing looks again in the frame shrunk by two
#: when the search image is more than this many times smaller, else in the frame
_FINER_MIN_SCALE = 2.5
#: ... provided the search image held saddles for at least this fraction of the
#: board's corners
_FINER_MIN_SADDLE_FRACTION = 0.5


@dataclass(frozen=True)
class LatticeRegion:
    """A cluster of lattice-like saddle points: where a chessboard may be.

    Output of :func:`lattice_regions`, input of :func:`decode_region`.

    Attributes
    ----------
    box : (float, float, float, float)
        ``(u0, v0, u1, v1)``, the bounding box of the cluster's saddles, pixels
        ``(u, v)`` of the search image.
    spacing_px : float
        90th percentile of the saddles' nearest-neighbour distances, search-image
        pixels: about the imaged corner spacing.
    count : int
        Saddles in the cluster.
    """

    box: tuple[float, float, float, float]
    spacing_px: float
    count: int


def saddle_points(image: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X-junction candidates: the first step of locating a board.

    A chessboard corner is a saddle of the grey levels: the Hessian determinant
    is strongly negative there and the gradient vanishes. Peaks of
    ``R = Ixy^2 - Ixx Iyy`` (3x3 Sobel after a 3x3 Gaussian) over 5x5 pixels,
    above ``_SADDLE_FLOOR`` and ``_SADDLE_GRADIENT_WEIGHT`` times the squared
    gradient there, are kept.

    Parameters
    ----------
    image : (h, w) uint8
        The image analysed: the search image, or a copy of it shrunk by ``scale``.
    scale : float
        Size of the search image over that of ``image`` (1.0, or 2.0 for the
        half-resolution level); ``uv`` is returned in search-image pixels.

    Returns
    -------
    uv : (N, 2) float64
        Saddle positions, pixels ``(u, v)`` of the search image, to the pixel
        of ``image``.
    strength : (N,) float64
        ``R`` at each saddle (squared grey levels, 3x3 Sobel scale).
    polarity : (N, 2) float64
        Unit traceless part of the Hessian, ``(Ixy, (Ixx - Iyy) / 2)``
        normalised: it flips sign between neighbouring corners of a chessboard,
        whose dark and light quadrants are swapped.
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
    # OpenCV takes a scalar for src2; its stubs declare arrays only
    above = cv2.compare(response, _SADDLE_FLOOR, cv2.CMP_GT, dst=_scratch("saddle above", shape))  # type: ignore[call-overload]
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


def lattice_regions(uv: np.ndarray, strength: np.ndarray, polarity: np.ndarray, n_corners: int) -> list[LatticeRegion]:
    """Clusters of saddles that sit on a chessboard-like lattice, largest first:
    the second step of locating a board.

    A saddle is on a lattice when at least two saddles of opposite polarity lie
    within ``_LATTICE_REACH`` of its (and their) nearest-neighbour distance: a
    board's corner has two such neighbours, an edge corner three, an inner one
    four, while isolated saddles of clutter rarely have any.

    Parameters
    ----------
    uv, strength, polarity : (N, 2), (N,), (N, 2) float
        The saddles, as returned by :func:`saddle_points` (search-image pixels).
    n_corners : int
        Inner corners of the board looked for (``rows * cols``).

    Returns
    -------
    list of LatticeRegion
        At most ``_MAX_REGIONS`` clusters of at least ``_REGION_MIN_FRACTION *
        n_corners`` saddles, corners at least ``_REGION_MIN_SPACING_PX`` apart;
        empty when no board-sized lattice is in view (the frame is rejected).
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
        regions.append(LatticeRegion((lo[0], lo[1], hi[0], hi[1]), spacing, int(counts[lab])))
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


def _crop_box(region: LatticeRegion, view: SearchImage, search: SearchImage) -> tuple[int, int, int, int]:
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


def _binary_attempt(image: np.ndarray, board: Chessboard, dilations: int) -> np.ndarray | None:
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


def decode_region(
    search: SearchImage, region: LatticeRegion, board: Chessboard, single_attempts: bool = HAS_SINGLE_ATTEMPTS
) -> tuple[SearchImage, np.ndarray, str] | None:
    """The board's corners in the crop around ``region``: the decode stage.

    A cluster of 75-125 % of the board's corners gets OpenCV's full cascade of
    thresholds and dilations on the crop (its cost grows with the crop, not the
    frame); then, or for a sparser cluster only, the single attempts of
    :func:`_binary_attempt`.

    Parameters
    ----------
    search : SearchImage
        The frame and its search image, in which ``region`` was found.
    region : LatticeRegion
        From :func:`lattice_regions`, search-image pixels.
    board : Chessboard
    single_attempts : bool, optional
        Whether single ``CALIB_CB_PLAIN`` attempts may run (default
        :data:`HAS_SINGLE_ATTEMPTS`); False decodes with the cascade only, as
        on OpenCV 4.6.

    Returns
    -------
    (view, corners, how) or None
        ``view`` (a :class:`~camcal_ros.core.search_image.SearchImage`) is the
        image the corners are in: the search image, or the full frame when the
        search image is downscaled and ``region.spacing_px`` is below
        :data:`FULL_RES_BELOW_SPACING_PX`. ``corners`` is ``(rows*cols, 2)``
        float64, pixels ``(u, v)`` of ``view.image`` in OpenCV's row-major
        order, unrefined (cascade: refined on grey levels; "binary": good to
        1-3 px). ``how`` names the path, e.g. ``"cascade, saddle-lattice crop"``.
        None if the crop is under 24 px or nothing decoded.
    """
    view = search
    if search.downscaled and region.spacing_px < FULL_RES_BELOW_SPACING_PX:
        view = SearchImage(search.full, None)
    a0, b0, a1, b1 = _crop_box(region, view, search)
    crop = view.image[b0:b1, a0:a1]
    if min(crop.shape) < 24:
        return None
    offset = np.array([a0, b0], dtype=np.float64)
    n = board.object_points.shape[0]
    cascade = _CASCADE_MIN_FRACTION * n <= region.count <= _CASCADE_MAX_FRACTION * n
    if cascade or not single_attempts:
        # A cluster this complete is almost surely the board: OpenCV's own search
        # usually succeeds in its first attempts on the crop, and its corners
        # are refined on grey levels already.
        found, corners = cv2.findChessboardCorners(crop, board.pattern_size, flags=_CHESSBOARD_FLAGS)
        if found and corners is not None:
            return view, corners.reshape(-1, 2).astype(np.float64) + offset, "cascade, saddle-lattice crop"
    if single_attempts:
        binary = _binary_attempt(crop, board, dilations=2)
        if binary is not None:
            return view, binary + offset, "binary, saddle-lattice crop"
    return None


def _escalate(search: SearchImage, region: LatticeRegion, board: Chessboard):
    """OpenCV's stronger detectors where the cheap path failed on a board-sized cluster:
    ``(view, corners, how)`` or None.

    Tried in cost order, each tens to hundreds of milliseconds at 640x480 when it
    succeeds (up to a second or two when it fails), paid only by frames whose
    lattice evidence says a whole board is there:

    1. ``findChessboardCornersSB`` on the cluster's crop at full resolution,
       first with no flags (the fastest, and on blurred steep boards of small
       squares the most successful), then with the flags calibration users pass
       (:data:`_SB_FLAGS`); either decodes boards the threshold-based detector
       cannot;
    2. on the whole search image, the classic cascade (:data:`_CHESSBOARD_FLAGS`:
       its adaptive-threshold block size is a fraction of the image's smaller
       side, so it can succeed on the frame where it failed on the crop) and SB
       with :data:`_SB_FLAGS` (whose outcome also depends on the crop).

    The result is therefore a superset of what these OpenCV calls find on the
    search image and on the crop. SB's corners are good to a few tenths of a
    pixel, and up to several pixels on steep views; they are refined like those
    from a binary image.
    """
    view = SearchImage(search.full, None) if search.downscaled else search
    a0, b0, a1, b1 = _crop_box(region, view, search)
    crop = np.ascontiguousarray(view.image[b0:b1, a0:a1])
    size = board.pattern_size
    if min(crop.shape) >= 24:
        offset = np.array([a0, b0], dtype=np.float64)
        for flags, tag in ((0, "sb"), (_SB_FLAGS, "sb exhaustive")):
            found, corners = cv2.findChessboardCornersSB(crop, size, flags=flags)
            if found and corners is not None:
                return view, corners.reshape(-1, 2).astype(np.float64) + offset, f"{tag}, saddle-lattice crop"
    if region.spacing_px * min(search.scale_x, search.scale_y) < _ESCALATE_WHOLE_FRAME_MIN_SPACING_PX:
        return None  # keyboards, grilles and screens: not worth the whole frame
    found, corners = cv2.findChessboardCorners(search.image, size, flags=_CHESSBOARD_FLAGS)
    if found and corners is not None:
        return search, corners.reshape(-1, 2).astype(np.float64), "cascade, whole frame (escalated)"
    found, corners = cv2.findChessboardCornersSB(search.image, size, flags=_SB_FLAGS)
    if found and corners is not None:
        return search, corners.reshape(-1, 2).astype(np.float64), "sb exhaustive, whole frame"
    return None


def _find_chessboard(search: SearchImage, board: Chessboard, single_attempts: bool = HAS_SINGLE_ATTEMPTS):
    """:func:`_locate_and_decode` in the search image, then, if the search image is
    downscaled and nothing was found, again at a finer resolution: a search-image
    size must not cost recall.

    Squares under about 5 search pixels leave no saddle lattice in the search
    image, but still loose saddles: 32-78 of a 9x6 board's 54 at 7-10 px squares
    in 1920x1080 and 1280x720 frames, against 8-15 on clutter. Where at least
    half the board's corner count was seen, the finer look runs: a saddle search
    of the frame shrunk by two (or the frame itself when the search image is
    less than 2.5 times smaller), decoded only where it finds a lattice.
    """
    found, saddles = _locate_and_decode(search, board, quick=True, single_attempts=single_attempts)
    if found is not None or not search.downscaled:
        return found
    if saddles < _FINER_MIN_SADDLE_FRACTION * board.object_points.shape[0]:
        return None  # not even loose saddles where a board could be
    h, w = search.full.shape
    scale = max(search.scale_x, search.scale_y)
    finer = SearchImage(search.full, max(w, h) // 2 if scale > _FINER_MIN_SCALE else None)
    return _locate_and_decode(finer, board, quick=False, single_attempts=single_attempts)[0]


def _locate_and_decode(
    search: SearchImage, board: Chessboard, quick: bool, single_attempts: bool = HAS_SINGLE_ATTEMPTS
) -> tuple[tuple | None, int]:
    """Locate and decode the board: ``(view, corners (rows*cols, 2) view px, how)`` or None.

    A board in plain view (most frames of a calibration) comes out of one
    binary attempt on the whole search image, for less than locating it costs.
    Otherwise the board is located as a lattice of saddle points, at half the
    search resolution first (enough for squares of about 10 search px, at a
    quarter of the cost), then in the search image itself, and decoded in a
    crop around it. ``how`` says which path found it; "binary" and "sb"
    corners are good to a few pixels only. ``quick`` False (the finer look of
    :func:`_find_chessboard`) skips the whole-image attempt and the half
    level, which the coarser search image has covered. Returns ``(found or
    None, saddles)``, ``saddles`` the number of saddle points in ``search.image``
    (0 when it was not searched).
    """
    if quick and single_attempts:
        corners = _binary_attempt(search.image, board, dilations=1)
        if corners is not None:
            return (search, corners, "binary, whole frame"), 0
    elif quick and cv2.checkChessboard(search.image, board.pattern_size):
        # Without single attempts, the former pipeline first (same corners as
        # ever): OpenCV's gate, then its full search of the search image
        found, corners = cv2.findChessboardCorners(search.image, board.pattern_size, flags=_CHESSBOARD_FLAGS)
        if found and corners is not None:
            return (search, corners.reshape(-1, 2).astype(np.float64), "cascade, whole frame"), 0
    n = board.object_points.shape[0]
    levels = []
    if quick and min(search.image.shape) >= 200:
        h, w = search.image.shape
        half = cv2.resize(
            search.image, (w // 2, h // 2), dst=_scratch("half", (h // 2, w // 2)), interpolation=cv2.INTER_AREA
        )
        levels.append((half, 2.0))
    levels.append((search.image, 1.0))
    whole = None  # the first cluster that holds about a whole board
    saddles = 0
    for image, scale in levels:
        uv, strength, polarity = saddle_points(image, scale)
        saddles = len(uv)
        for region in lattice_regions(uv, strength, polarity, n):
            # A board the coarse level saw but could not decode is tried again in
            # the finer level's crop: the cascade's outcome depends on the crop.
            result = decode_region(search, region, board, single_attempts)
            if result is not None:
                return result, saddles
            if (
                whole is None
                and _ESCALATE_MIN_FRACTION * n <= region.count <= _CASCADE_MAX_FRACTION * n
                and region.spacing_px * min(search.scale_x, search.scale_y) >= _ESCALATE_MIN_SPACING_PX
            ):
                whole = region
    # The cheap path failed where a whole board could be: OpenCV's stronger
    # detectors on it, so that no board they find is lost.
    return (None if whole is None else _escalate(search, whole, board)), saddles


# --------------------------------------------------------------------------- lattice cells and misfit repair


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
        np.minimum(best[:, s : cols - 2 + s], dh, out=best[:, s : cols - 2 + s])
        np.minimum(best[s : rows - 2 + s], dv, out=best[s : rows - 2 + s])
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
