"""Target detection: real images, rendered ground truth, ordering, speed path, bad inputs.

Rendered views are exact: the board is mapped into the image by a known
homography ``H`` (target metres -> pixels, pixel centres at integers) and every
pixel an edge crosses is averaged over 8 x 8 sub-samples of ``intensity_at``, so
the true image of each feature is ``H`` applied to its object point (circles:
see :func:`test_ellipse_centre_offsets_match_the_imaged_disc`). A Gaussian blur
of 0.8 px (a well-focused lens) and grey-level noise of sigma 1 follow.

Tolerances: the brief's 0.05 px RMS. cornerSubPix reaches 0.01-0.03 px on these
renders; the rendering itself is exact to about 0.005 px.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from camcal_ros.core import (
    Charuco,
    Chessboard,
    CircleGrid,
    Detection,
    DetectionError,
    DetectorPaths,
    chessboard_search,
    circle_grids,
    detect,
    search_image,
)
from camcal_ros.core.corner_consistency import check_corners
from camcal_ros.core.detection import draw_detection

WHITE, BLACK = 220.0, 30.0
TOL_RMS_PX = 0.05

HAS_ARUCO = hasattr(cv2, "aruco")
HAS_MODERN_CHARUCO = HAS_ARUCO and hasattr(cv2.aruco, "CharucoDetector")
HAS_LEGACY_CHARUCO = HAS_ARUCO and hasattr(cv2.aruco, "interpolateCornersCharuco")
needs_aruco = pytest.mark.skipif(not HAS_ARUCO, reason="this OpenCV build has no cv2.aruco")


# --------------------------------------------------------------------------- rendering


def _homography(xy: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Least-squares plane-to-image homography (OpenCV's, all points)."""
    H, _ = cv2.findHomography(np.asarray(xy, np.float64), np.asarray(uv, np.float64), 0)
    return H / H[2, 2]


def _apply(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:]


def render(target, H, size, rng=None, blur_sigma=0.8, noise=1.0, background=None, supersample=8):
    """Grey uint8 image of ``target`` under ``H`` (target xy metres -> pixel uv).

    Pixels whose corners, edge midpoints and centre all see the same colour are
    uniform; the others are averaged over ``supersample**2`` regular sub-samples.
    """
    w, h = size
    Hinv = np.linalg.inv(H)

    def sample(u, v):
        return target.intensity_at(_apply(Hinv, np.column_stack([u.ravel(), v.ravel()])), background=np.nan).reshape(
            u.shape
        )

    cu, cv = np.meshgrid(np.arange(w + 1) - 0.5, np.arange(h + 1) - 0.5)
    corner = sample(cu, cv)
    hu, hv = np.meshgrid(np.arange(w, dtype=float), np.arange(h + 1) - 0.5)
    hmid = sample(hu, hv)
    vu, vv = np.meshgrid(np.arange(w + 1) - 0.5, np.arange(h, dtype=float))
    vmid = sample(vu, vv)
    pu, pv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    centre = sample(pu, pv)
    probes = np.stack(
        [
            corner[:-1, :-1],
            corner[:-1, 1:],
            corner[1:, :-1],
            corner[1:, 1:],
            hmid[:-1],
            hmid[1:],
            vmid[:, :-1],
            vmid[:, 1:],
            centre,
        ]
    )
    probes = np.where(np.isnan(probes), -1.0, probes)
    mixed_v, mixed_u = np.nonzero(np.any(probes != probes[-1:], axis=0))

    board = np.where(np.isnan(centre), 0.0, centre)  # reflectance where on the sheet
    coverage = np.where(np.isnan(centre), 0.0, 1.0)  # fraction of the pixel on the sheet
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    ou, ov = [a.ravel() for a in np.meshgrid(offsets, offsets)]
    for start in range(0, len(mixed_u), 20000):
        u, v = mixed_u[start : start + 20000], mixed_v[start : start + 20000]
        values = sample(u[:, None] + ou[None], v[:, None] + ov[None])
        on = ~np.isnan(values)
        coverage[v, u] = on.mean(axis=1)
        board[v, u] = np.where(on, values, 0.0).sum(axis=1) / np.maximum(on.sum(axis=1), 1)
    back = np.full((h, w), WHITE) if background is None else background.astype(np.float64)
    img = coverage * (BLACK + (WHITE - BLACK) * board) + (1.0 - coverage) * back
    if blur_sigma:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise and rng is not None:
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def view_homography(target, size, rng, fill=0.6, angle=None, tilt=0.2):
    """A homography showing the whole sheet at ``fill`` of the image, turned by
    ``angle`` (random if None) with a perspective of strength ``tilt``."""
    w, h = size
    x0, y0, x1, y1 = target.extent_m
    bw, bh = x1 - x0, y1 - y0
    angle = rng.uniform(-np.pi, np.pi) if angle is None else angle
    c, s = np.cos(angle), np.sin(angle)
    # shrink so that the turned sheet still fits
    scale = fill * min(w / (abs(c) * bw + abs(s) * bh), h / (abs(s) * bw + abs(c) * bh))
    centre = np.array([[1, 0, -(x0 + bw / 2)], [0, 1, -(y0 + bh / 2)], [0, 0, 1.0]])
    perspective = np.array(
        [[1, 0, 0], [0, 1, 0], [rng.uniform(-tilt, tilt) * 2 / bw, rng.uniform(-tilt, tilt) * 2 / bh, 1]]
    )
    similarity = np.array([[scale * c, -scale * s, 0], [scale * s, scale * c, 0], [0, 0, 1.0]])
    shift = np.array(
        [[1, 0, w / 2 + rng.uniform(-0.05, 0.05) * w], [0, 1, h / 2 + rng.uniform(-0.05, 0.05) * h], [0, 0, 1.0]]
    )
    return shift @ similarity @ perspective @ centre


def clutter(size, rng):
    """A busy background: rectangles, discs and lines of random grey levels."""
    w, h = size
    img = np.full((h, w), float(rng.integers(60, 200)), np.uint8)
    for _ in range(w * h // 4000):
        grey, kind = int(rng.integers(0, 256)), int(rng.integers(0, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(5, w // 6)), y + int(rng.integers(5, h // 6))), grey, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), int(rng.integers(3, w // 15)), grey, -1)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), grey, int(rng.integers(1, 4)))
    img = cv2.GaussianBlur(img, (0, 0), 1.0).astype(np.float64) + rng.normal(0, 3, (h, w))
    return np.clip(img, 0, 255).astype(np.uint8)


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def true_points(H, detection):
    return _apply(H, detection.object_points[:, :2])


def x_axis_rightness(H_or_points, target=None) -> float:
    """u-component of the unit image direction of the target's +x axis at its centre."""
    xy = target.object_points[:, :2]
    c = xy.mean(axis=0)
    a, b = _apply(H_or_points, np.array([c, c + [1e-3, 0.0]]))
    d = b - a
    return float(d[0] / np.hypot(*d))


def right_handed(detection) -> bool:
    """Does the fitted plane-to-image map keep orientation (z into the board)?"""
    H = _homography(detection.object_points[:, :2], detection.image_points)
    c = detection.object_points[:, :2].mean(axis=0)
    a, bx, by = _apply(H, np.array([c, c + [1e-3, 0], c + [0, 1e-3]]))
    ex, ey = bx - a, by - a
    return bool(ex[0] * ey[1] - ex[1] * ey[0] > 0)


# --------------------------------------------------------------------------- real images

BOARD_9x6 = Chessboard(9, 6, 0.030)
REFERENCE_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
# Bouguet-toolbox-consistent OpenCV plumb_bob results from the data set's README
README_CAMERAS = {
    "left": ((532.993, 533.150, 341.762, 234.096), (-0.2895, 0.1021, 0.00112, -0.00029, 0.0)),
    "right": ((536.938, 536.528, 326.872, 249.247), (-0.2899, 0.1078, -0.00079, 0.00018, 0.0)),
}


@pytest.fixture(scope="module")
def real_views(shared_data: Path):
    """``{side: [(gray image, Detection), ...]}`` for the 14 + 14 OpenCV sample images."""
    folder = shared_data / "opencv_left_right"
    views = {}
    for side in ("left", "right"):
        files = sorted((folder / side).glob(f"{side}*.jpg"))
        assert len(files) == 14, f"expected 14 {side} images in {folder / side}"
        views[side] = [
            (img, detect(img, BOARD_9x6)) for img in (cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files)
        ]
    return views


def _reference_corners(gray):
    found, corners = cv2.findChessboardCorners(
        gray, (9, 6), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    assert found
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), REFERENCE_CRITERIA).reshape(-1, 2).astype(np.float64)


def _match(points, reference):
    """``reference`` reordered to ``points`` (nearest neighbour; corners are >= 19 px apart here)."""
    d = np.linalg.norm(points[:, None] - reference[None], axis=2)
    return reference[np.argmin(d, axis=1)]


def test_real_boards_are_all_found(real_views):
    for side, views in real_views.items():
        for k, (_gray, det) in enumerate(views):
            assert det is not None, f"{side}{k + 1:02d}: board not found"
            assert det.num_points == 54 and not det.partial
            np.testing.assert_array_equal(det.ids, np.arange(54))
            assert det.image_size == (640, 480)
            np.testing.assert_array_equal(det.object_points, BOARD_9x6.object_points)


def test_real_ordering_follows_the_printed_board(real_views):
    """9 x 6 is odd x even, so ids are tied to the physical corners: the outer square
    diagonally before id 0 is black and the one after id 53 white (checked on the
    outer squares, which the detector's colour test does not look at; sampled a
    quarter of the diagonal in, as the printed outer squares are cut short)."""
    for side, views in real_views.items():
        for k, (gray, det) in enumerate(views):
            grid = det.image_points.reshape(6, 9, 2)
            ex0, ey0 = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
            ex1, ey1 = grid[-1, -1] - grid[-1, -2], grid[-1, -1] - grid[-2, -1]
            before = grid[0, 0] - 0.25 * (ex0 + ey0)
            after = grid[-1, -1] + 0.25 * (ex1 + ey1)
            dark, light = (float(gray[int(round(p[1])), int(round(p[0]))]) for p in (before, after))
            assert light - dark > 60, f"{side}{k + 1:02d}: outer squares {dark:.0f} / {light:.0f} grey"
            assert right_handed(det), f"{side}{k + 1:02d}: mirrored ordering"


def _median_epipolar_px(left, right, E, f):
    """Median distance (px at focal length f) of right points from their epipolar lines."""
    lines = np.column_stack([left, np.ones(len(left))]) @ E.T
    r = np.column_stack([right, np.ones(len(right))])
    d = np.abs(np.sum(lines * r, axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    return float(np.median(d) * f)


def test_real_stereo_pairs_agree_on_ids(real_views):
    """The pairs see the same board at the same instant: with consistent ids every
    left/right correspondence satisfies one epipolar geometry. A pair whose ids
    were turned by 180 degrees would break it (checked as a control)."""
    normalised = {}
    for side, views in real_views.items():
        (fx, fy, cx, cy), dist = README_CAMERAS[side]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        normalised[side] = [
            cv2.undistortPoints(det.image_points.reshape(-1, 1, 2), K, np.array(dist)).reshape(-1, 2)
            for _, det in views
        ]
    left, right = np.vstack(normalised["left"]), np.vstack(normalised["right"])
    E, _ = cv2.findEssentialMat(left, right, np.eye(3), method=cv2.LMEDS)
    E = E[:3]
    f = README_CAMERAS["left"][0][0]
    for k, (pair_left, pair_right) in enumerate(zip(normalised["left"], normalised["right"])):
        assert _median_epipolar_px(pair_left, pair_right, E, f) < 1.0, f"pair {k + 1:02d} disagrees"
    turned = normalised["right"][0][::-1]
    assert _median_epipolar_px(normalised["left"][0], turned, E, f) > 10.0


def test_real_fixed_window_reproduces_opencv_reference(real_views):
    """With the reference's own half-window, detect() is the reference: the same
    cornerSubPix (40 iterations here, 30 there, both to 1e-3 px), from a start
    that is the same corner to well within the window, hence a 0.01 px bound,
    five times tighter than the brief's 0.05 px."""
    for side, views in real_views.items():
        for k, (gray, _) in enumerate(views):
            det = detect(gray, BOARD_9x6, subpix_half_window=5)
            reference = _match(det.image_points, _reference_corners(gray))
            assert rms(det.image_points, reference) <= 0.01, f"{side}{k + 1:02d}"


def test_real_adaptive_window_agrees_with_reference_and_calibrates_better(real_views):
    """The default refinement (0.3 x corner spacing, 6-11 px here, on a lightly
    smoothed crop) differs from a fixed 5 px window by the spread that any change
    of window shows on these JPEGs (4 vs 5 px alone moves corners by 0.03-0.15 px
    RMS), with no systematic shift, and its corners calibrate each camera with a
    lower reprojection RMS than the reference corners (README: 0.198 / 0.211 px)."""
    for side, views in real_views.items():
        ours, reference = [], []
        for k, (gray, det) in enumerate(views):
            ref = _match(det.image_points, _reference_corners(gray))
            assert rms(det.image_points, ref) <= 0.2, f"{side}{k + 1:02d}"
            ours.append(det.image_points.astype(np.float32))
            reference.append(ref.astype(np.float32))
        offset = np.mean(np.vstack(ours) - np.vstack(reference), axis=0)
        assert np.hypot(*offset) <= 0.05, f"{side}: mean shift {offset}"
        object_points = [BOARD_9x6.object_points.astype(np.float32)] * 14
        rms_ours = cv2.calibrateCamera(object_points, ours, (640, 480), None, None)[0]
        rms_ref = cv2.calibrateCamera(object_points, reference, (640, 480), None, None)[0]
        assert rms_ours < 0.95 * rms_ref, f"{side}: {rms_ours:.4f} vs reference {rms_ref:.4f} px"


def test_real_fixed_11px_window_hurts_calibration(real_views):
    """OpenCV's customary 11 px half-window on these 19-37 px squares: the
    calibration RMS is far above the default refinement's (README, plain
    OpenCV: 0.41 px vs 0.198 px; here 0.34 px vs 0.177 px, the
    neighbour-consistency check having dropped or re-refined the corners that
    window pulls furthest off, which it finds)."""
    views = real_views["left"]
    ours = [det.image_points.astype(np.float32) for _, det in views]
    fixed_detections = [detect(gray, BOARD_9x6, subpix_half_window=11) for gray, _ in views]
    fixed = [det.image_points.astype(np.float32) for det in fixed_detections]
    rms_ours = cv2.calibrateCamera(
        [det.object_points.astype(np.float32) for _, det in views], ours, (640, 480), None, None
    )[0]
    rms_fixed = cv2.calibrateCamera(
        [det.object_points.astype(np.float32) for det in fixed_detections], fixed, (640, 480), None, None
    )[0]
    assert rms_fixed > 1.6 * rms_ours
    assert sum(len(det.dropped_ids) + len(det.rerefined_ids) for det in fixed_detections) > 0
    assert all(len(det.dropped_ids) == 0 for _, det in views)  # the default refinement keeps every corner


def _spy_on_full_searches(monkeypatch):
    """Record ``(pixels searched, single attempt?)`` of every findChessboardCorners call.

    A spy on a public OpenCV function, kept on purpose: these tests state what
    a frame *without* a board costs in OpenCV's retry cascade, and detect()
    returns None for such a frame, so there is no Detection to report it in;
    a statistics channel only for this would be API surface no caller needs.
    The spy sees every call because the detector looks ``cv2.findChessboardCorners``
    up on the module at each call (``CALIB_CB_PLAIN`` in the flags marks a
    single attempt).
    """
    calls = []
    original = cv2.findChessboardCorners
    plain = getattr(cv2, "CALIB_CB_PLAIN", 0)

    def spy(image, pattern, *args, **kwargs):
        flags = kwargs.get("flags", args[1] if len(args) > 1 else 0)
        calls.append((image.shape[0] * image.shape[1], bool(plain and flags & plain)))
        return original(image, pattern, *args, **kwargs)

    monkeypatch.setattr(cv2, "findChessboardCorners", spy)
    return calls


def test_real_scenes_without_the_board_are_rejected_cheaply(real_views, monkeypatch):
    """The lab scenes with the board painted out: detect() returns None, and
    OpenCV's full cascade of retries (0.2 s on a whole board-less 640x480 frame,
    7 s at 1920x1080: BENCHMARKS.md; ours: 2-3 ms) only
    ever runs on small crops where a lattice of X-junctions was seen: the
    scenes include keyboards and a monitor showing small chessboards. Every
    other call is a single attempt on a binary image."""
    calls = _spy_on_full_searches(monkeypatch)
    for views in real_views.values():
        for gray, det in views[::3]:
            H = _homography(det.object_points[:, :2], det.image_points)
            x0, y0, x1, y1 = BOARD_9x6.extent_m
            sheet = _apply(H, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
            sheet = (sheet - sheet.mean(axis=0)) * 1.08 + sheet.mean(axis=0)
            mask = np.zeros_like(gray)
            cv2.fillConvexPoly(mask, np.round(sheet).astype(np.int32), 255)
            empty = cv2.inpaint(gray, mask, 3, cv2.INPAINT_TELEA)
            assert detect(empty, BOARD_9x6) is None
    cascades = [pixels for pixels, single in calls if not single]
    assert all(pixels <= 640 * 480 / 16 for pixels in cascades), cascades


# --------------------------------------------------------------------------- synthetic chessboards


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_chessboard_corners_match_ground_truth(seed):
    rng = np.random.default_rng(seed)
    H = view_homography(BOARD_9x6, (640, 480), rng, fill=rng.uniform(0.5, 0.8))
    det = detect(render(BOARD_9x6, H, (640, 480), rng), BOARD_9x6)
    assert det is not None
    # odd x even board: ids are physical, so the truth needs no re-indexing
    assert rms(det.image_points, true_points(H, det)) <= TOL_RMS_PX
    assert right_handed(det)
    assert det.homography_rms_px <= TOL_RMS_PX  # flat board, no lens distortion


@pytest.mark.parametrize("size, seed", [((1280, 720), 4), ((1920, 1080), 5)])
def test_downscaled_search_refines_at_full_resolution(size, seed):
    rng = np.random.default_rng(seed)
    H = view_homography(BOARD_9x6, size, rng, fill=0.6, tilt=0.15)
    det = detect(render(BOARD_9x6, H, size, rng), BOARD_9x6)
    assert det is not None and "@0." in det.method  # found in the shrunk image
    assert det.image_size == size
    assert rms(det.image_points, true_points(H, det)) <= TOL_RMS_PX


@pytest.mark.parametrize(
    "target, min_rightness",
    [
        (Chessboard(8, 6, 0.03), 0.0),  # half turn ambiguous
        (Chessboard(7, 7, 0.03), 0.0),  # odd square: colours fix quarter turns, not the half turn
        (Chessboard(6, 6, 0.03), np.cos(np.pi / 4)),  # even square: all four turns look alike
    ],
)
def test_symmetric_chessboards_follow_the_documented_rule(target, min_rightness):
    """No image can tell a symmetric board's orientations apart; detect() picks
    the one whose +x axis points most to the right and stays right-handed."""
    rng = np.random.default_rng(6)
    for angle in (0.3, 1.9, -2.9):  # not near the 45 / 90 degree ties
        H = view_homography(target, (640, 480), rng, fill=0.7, angle=angle, tilt=0.1)
        det = detect(render(target, H, (640, 480), rng), target)
        assert det is not None and right_handed(det)
        fitted = _homography(det.object_points[:, :2], det.image_points)
        assert x_axis_rightness(fitted, target) >= min_rightness - 1e-9
        # the points themselves are right: each lies on one true corner
        truth = _apply(H, target.object_points[:, :2])
        assert rms(det.image_points, _match(det.image_points, truth)) <= TOL_RMS_PX


def _min_spacing_px(H, board) -> float:
    grid = _apply(H, board.object_points[:, :2]).reshape(board.rows, board.cols, 2)
    return float(min(np.linalg.norm(np.diff(grid, axis=a), axis=2).min() for a in (0, 1)))


def test_adaptive_window_beats_fixed_11px_on_a_small_board():
    """Corners 13.5 px apart (just above the gate's floor): a fixed 11 px
    half-window (23 px wide) reaches the neighbouring corners and pulls the
    corners off; the adaptive window does not."""
    rng = np.random.default_rng(11)
    for angle in (0.4, 2.2):
        H = view_homography(BOARD_9x6, (640, 480), np.random.default_rng(0), fill=0.5, angle=angle, tilt=0.1)
        H = view_homography(
            BOARD_9x6,
            (640, 480),
            np.random.default_rng(0),
            fill=0.5 * 13.5 / _min_spacing_px(H, BOARD_9x6),
            angle=angle,
            tilt=0.1,
        )
        image = render(BOARD_9x6, H, (640, 480), rng)
        adaptive, fixed = detect(image, BOARD_9x6), detect(image, BOARD_9x6, subpix_half_window=11)
        assert adaptive is not None and fixed is not None
        error_adaptive = rms(adaptive.image_points, true_points(H, adaptive))
        error_fixed = rms(fixed.image_points, true_points(H, fixed))
        assert error_adaptive <= TOL_RMS_PX
        assert error_fixed > 3 * error_adaptive


def test_small_boards_in_a_downscaled_frame_are_found_and_refined_at_full_resolution():
    """A 1280x720 frame with ~20 px squares images them at ~10 px in the 640 px
    search image, under the former gate's 13 px floor: found by default now, and
    refined at full resolution as accurately as a search of the whole frame."""
    rng = np.random.default_rng(12)
    size = (1280, 720)
    H = view_homography(BOARD_9x6, size, rng, fill=0.26, tilt=0.05, angle=0.2)
    image = render(BOARD_9x6, H, size, rng)
    det = detect(image, BOARD_9x6)
    assert det is not None and det.image_size == size
    assert rms(det.image_points, true_points(H, det)) <= TOL_RMS_PX
    full = detect(image, BOARD_9x6, search_max_side=None)
    assert full is not None and rms(full.image_points, det.image_points) <= 0.02


def test_crops_of_small_squares_are_decoded_at_full_resolution():
    """When the saddle lattice (not the quick whole-frame attempt) finds a board
    whose squares are small in the downscaled search image, its crop is decoded
    in the full-resolution frame."""
    rng = np.random.default_rng(12)
    size = (1280, 720)
    H = view_homography(BOARD_9x6, size, rng, fill=0.26, tilt=0.05, angle=0.2)
    image = render(BOARD_9x6, H, size, rng, background=clutter(size, rng))
    search = search_image.SearchImage(image, 640)
    uv, strength, polarity = chessboard_search.saddle_points(search.image, 1.0)
    regions = chessboard_search.lattice_regions(uv, strength, polarity, 54)
    assert regions and regions[0].spacing_px < chessboard_search.FULL_RES_BELOW_SPACING_PX
    decoded = chessboard_search.decode_region(search, regions[0], BOARD_9x6)
    assert decoded is not None
    view, corners, _ = decoded
    assert not view.downscaled and view.image.shape == (720, 1280)
    truth = _apply(H, BOARD_9x6.object_points[:, :2])
    assert rms(corners, _match(corners, truth)) <= 3.0  # before refinement


@pytest.mark.parametrize(
    "spacing_px, seed, tolerance_px", [(8.0, 15, 0.08), (10.0, 16, TOL_RMS_PX), (12.0, 17, TOL_RMS_PX)]
)
def test_far_boards_with_small_squares_are_found(spacing_px, seed, tolerance_px):
    """Squares of 8-12 px in a 640x480 frame on clutter: too small for the former
    gate (its 1-px erosion needed about 13 px), found now; plain
    findChessboardCorners on the whole frame finds them too. At 8 px the
    refinement window is only 2 px and its error reaches 0.05-0.06 px on these
    renders (whichever path found the corners), hence 0.08 px there."""
    rng = np.random.default_rng(seed)
    size = (640, 480)
    H = view_homography(BOARD_9x6, size, rng, fill=0.3, tilt=0.1)
    H = view_homography(
        BOARD_9x6, size, np.random.default_rng(seed), fill=0.3 * spacing_px / _min_spacing_px(H, BOARD_9x6), tilt=0.1
    )
    image = render(BOARD_9x6, H, size, rng, background=clutter(size, rng))
    assert cv2.findChessboardCorners(image, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)[
        0
    ]
    det = detect(image, BOARD_9x6)
    assert det is not None
    assert rms(det.image_points, true_points(H, det)) <= tolerance_px
    assert right_handed(det)


@pytest.mark.parametrize("seed, blur_sigma, spacing_px", [(26, 1.8, 10.0), (25, 2.2, 12.0)])
def test_defocused_boards_with_small_squares_keep_their_accuracy(seed, blur_sigma, spacing_px):
    """Blur of ~2 px on 10-12 px squares: the 0.3-spacing window (3 px) alone
    sees mostly noise and drifted by 0.3-1 px RMS on these renders; widened to
    1.5 edge widths (here ~4-5 px, at most half the spacing) the corners are
    as good as with OpenCV's customary fixed 5 px half-window, and within
    0.07 px of the truth."""
    rng = np.random.default_rng(seed)
    size = (640, 480)
    H = view_homography(BOARD_9x6, size, rng, fill=0.3, tilt=0.15)
    H = view_homography(
        BOARD_9x6, size, np.random.default_rng(seed), fill=0.3 * spacing_px / _min_spacing_px(H, BOARD_9x6), tilt=0.15
    )
    image = render(BOARD_9x6, H, size, rng, blur_sigma=blur_sigma, background=clutter(size, rng))
    det = detect(image, BOARD_9x6)
    fixed = detect(image, BOARD_9x6, subpix_half_window=5)
    assert det is not None and fixed is not None
    assert det.edge_width_px > 2.5  # the board is blurred
    error = rms(det.image_points, true_points(H, det))
    assert error <= 0.07
    assert error <= rms(fixed.image_points, true_points(H, fixed)) + 0.02


def test_a_corner_that_converged_off_the_lattice_is_refined_again(board_view):
    """Blurred boards can leave a corner 3-4 px off after refinement (it started
    too far away): such a corner disagrees with where its lattice neighbours put
    it and is refined again from there (the documented seam
    ``corner_consistency.check_corners``, which detect() runs on every view);
    the others stay."""
    H, gray, det = board_view
    uv = np.array(det.image_points)
    cells = np.column_stack([det.ids % BOARD_9x6.cols, det.ids // BOARD_9x6.cols])
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    np.fill_diagonal(d, np.inf)
    spacing = float(np.median(d.min(axis=1)))

    def refine_again(seeds, rows):
        return cv2.cornerSubPix(
            gray, seeds.astype(np.float32).reshape(-1, 1, 2), (4, 4), (-1, -1), REFERENCE_CRITERIA
        ).reshape(-1, 2)

    for k, direction in ((22, (0.8, -0.6)), (0, (-0.6, 0.8))):  # an inner corner and a corner of the board
        moved = uv.copy()
        moved[k] += 0.3 * spacing * np.array(direction)
        result = check_corners(moved, cells, refine_again)
        assert result.rerefined.tolist() == [k] and len(result.dropped) == 0
        assert np.linalg.norm(result.uv[k] - uv[k]) <= 0.1
        others = np.arange(len(uv)) != k
        np.testing.assert_array_equal(result.uv[others], moved[others])
    clean = check_corners(uv, cells, refine_again)  # nothing to repair
    assert len(clean.rerefined) == len(clean.dropped) == 0 and np.array_equal(clean.uv, uv)


def test_saddle_lattice_marks_every_corner_and_nothing_in_clutter():
    """The locator's evidence: each of the 54 corners of a rendered board has a
    saddle point within 1.5 px and they form one lattice region around the board;
    busy clutter yields saddles but no region."""
    rng = np.random.default_rng(18)
    size = (640, 480)
    H = view_homography(BOARD_9x6, size, rng, fill=0.5, tilt=0.2)
    image = render(BOARD_9x6, H, size, rng, background=clutter(size, rng))
    uv, strength, polarity = chessboard_search.saddle_points(image, 1.0)
    truth = _apply(H, BOARD_9x6.object_points[:, :2])
    nearest = np.linalg.norm(truth[:, None] - uv[None], axis=2).min(axis=1)
    assert np.all(nearest <= 1.5)
    regions = chessboard_search.lattice_regions(uv, strength, polarity, 54)
    assert len(regions) >= 1
    u0, v0, u1, v1 = regions[0].box
    assert np.all((truth >= [u0 - 2, v0 - 2]) & (truth <= [u1 + 2, v1 + 2]))
    assert 0.6 * 54 <= regions[0].count <= 1.2 * 54
    for _ in range(3):
        uv, strength, polarity = chessboard_search.saddle_points(clutter(size, rng), 1.0)
        assert len(uv) > 0 and chessboard_search.lattice_regions(uv, strength, polarity, 54) == []


@pytest.mark.parametrize("seed", [19, 20])
def test_quick_binary_decode_is_as_accurate_as_the_full_cascade(seed):
    """The corners of the single binary attempt are only good to 1-3 px; after
    refinement they agree with those from OpenCV's full cascade (the path taken
    on OpenCV 4.6, forced here) to 0.02 px."""
    if not DetectorPaths().chessboard_single_attempts:
        pytest.skip("this OpenCV has no CALIB_CB_PLAIN: the cascade is the only path")
    rng = np.random.default_rng(seed)
    H = view_homography(BOARD_9x6, (640, 480), rng, fill=rng.uniform(0.4, 0.7), tilt=0.2)
    image = render(BOARD_9x6, H, (640, 480), rng, background=clutter((640, 480), rng))
    quick = detect(image, BOARD_9x6)
    assert quick is not None and "(binary" in quick.method
    cascade = detect(image, BOARD_9x6, paths=DetectorPaths(chessboard_single_attempts=False))
    assert cascade is not None and "(cascade" in cascade.method
    np.testing.assert_array_equal(quick.ids, cascade.ids)
    assert rms(quick.image_points, cascade.image_points) <= 0.02
    assert rms(quick.image_points, true_points(H, quick)) <= TOL_RMS_PX


def test_boards_cut_by_the_frame_or_covered_give_none_cheaply(monkeypatch):
    """Calibration streams show many incomplete boards. They are rejected, and
    the full cascade, if it runs, only runs on a crop around the visible part
    (OpenCV < 4.8, without single attempts, keeps the former gated full search)."""
    calls = _spy_on_full_searches(monkeypatch)
    rng = np.random.default_rng(21)
    size = (640, 480)
    H = view_homography(BOARD_9x6, size, rng, fill=0.55, angle=0.1, tilt=0.1)
    image = render(BOARD_9x6, H, size, rng)
    cut = _apply(H, np.array([[0.125, 0.0]]))[0, 0]  # between the 5th and 6th corner columns
    covered = image.copy()
    covered[:, int(cut) :] = clutter(size, rng)[:, int(cut) :]
    shifted = np.roll(image, -int(cut) + 20, axis=1)
    shifted[:, -(int(cut) - 20) :] = 200  # the board runs off the left edge
    for frame in (covered, shifted):
        assert detect(frame, BOARD_9x6) is None
    if DetectorPaths().chessboard_single_attempts:
        cascades = [pixels for pixels, single in calls if not single]
        assert all(pixels <= 640 * 480 / 4 for pixels in cascades), cascades


@pytest.mark.parametrize(
    "target",
    [
        BOARD_9x6,
        pytest.param(Charuco(7, 5, 0.04, 0.03), marks=needs_aruco),
        CircleGrid(7, 6, 0.03),
        CircleGrid(4, 11, 0.02, asymmetric=True),
    ],
)
def test_frames_without_a_target_give_none(target):
    rng = np.random.default_rng(13)
    for size in ((640, 480), (1280, 720)):
        assert detect(np.full(size[::-1], 128, np.uint8), target) is None
        assert detect(clutter(size, rng), target) is None


def test_clutter_never_reaches_the_full_chessboard_search(monkeypatch):
    """Busy board-less 720p frames cost at most single findChessboardCorners
    attempts: the full cascade of retries never runs on them."""
    calls = _spy_on_full_searches(monkeypatch)
    rng = np.random.default_rng(14)
    for _ in range(5):
        assert detect(clutter((1280, 720), rng), BOARD_9x6) is None
    assert [pixels for pixels, single in calls if not single] == []


# --------------------------------------------------------------------------- ChArUco


CHARUCO = Charuco(7, 5, 0.04, 0.03, "DICT_4X4_50")

_CHARUCO_PATHS = [
    pytest.param(
        True,
        marks=pytest.mark.skipif(not HAS_MODERN_CHARUCO, reason="needs OpenCV >= 4.7 CharucoDetector"),
        id="CharucoDetector",
    ),
    pytest.param(
        False,
        marks=pytest.mark.skipif(not HAS_LEGACY_CHARUCO, reason="needs the OpenCV 4.6 contrib aruco API"),
        id="interpolateCornersCharuco",
    ),
]


def test_charuco_api_is_chosen_by_feature():
    assert DetectorPaths().charuco_detector == HAS_MODERN_CHARUCO


def test_paths_this_opencv_lacks_are_refused():
    """A DetectorPaths naming an API the installed OpenCV lacks is an error that
    says so, never a silent fallback to the other path."""
    gray = np.full((480, 640), 128, np.uint8)
    asked = [
        (BOARD_9x6, DetectorPaths(chessboard_single_attempts=True), hasattr(cv2, "CALIB_CB_PLAIN"), "CALIB_CB_PLAIN")
    ]
    if HAS_ARUCO:
        asked += [
            (CHARUCO, DetectorPaths(charuco_detector=True), HAS_MODERN_CHARUCO, "CharucoDetector"),
            (CHARUCO, DetectorPaths(charuco_detector=False), HAS_LEGACY_CHARUCO, "interpolateCornersCharuco"),
        ]
    for target, paths, available, api in asked:
        if available:
            assert detect(gray, target, paths=paths) is None
        else:
            with pytest.raises(DetectionError, match=api):
                detect(gray, target, paths=paths)
    with pytest.raises(DetectionError, match="DetectorPaths"):
        detect(gray, BOARD_9x6, paths="cascade")


@pytest.mark.parametrize("modern", _CHARUCO_PATHS)
@pytest.mark.parametrize("seed", [21, 22])
def test_charuco_full_board_matches_ground_truth(modern, seed):
    rng = np.random.default_rng(seed)
    H = view_homography(CHARUCO, (640, 480), rng, fill=0.75, tilt=0.15)
    gray = render(CHARUCO, H, (640, 480), rng)
    det = detect(gray, CHARUCO, paths=DetectorPaths(charuco_detector=modern))
    assert det is not None and not det.partial
    np.testing.assert_array_equal(det.ids, np.arange(24))
    assert rms(det.image_points, true_points(H, det)) <= TOL_RMS_PX
    if modern == DetectorPaths().charuco_detector:  # the path detect() takes by default
        public = detect(gray, CHARUCO)
        np.testing.assert_allclose(public.image_points, det.image_points)


@pytest.fixture(scope="module")
def occluded_charuco():
    """A view with the right third of the board covered by clutter."""
    rng = np.random.default_rng(23)
    H = view_homography(CHARUCO, (640, 480), rng, fill=0.75, angle=0.1, tilt=0.1)
    gray = render(CHARUCO, H, (640, 480), rng)
    cover = clutter((640, 480), rng)
    cut = _apply(H, np.array([[0.17, 0.0]]))[0, 0]  # just right of the 4th corner column (x = 0.16 m)
    gray[:, int(cut) :] = cover[:, int(cut) :]
    return H, gray, cut


@pytest.mark.parametrize("modern", _CHARUCO_PATHS)
def test_charuco_partial_view_matches_ground_truth(modern, occluded_charuco):
    H, gray, cut = occluded_charuco
    det = detect(gray, CHARUCO, paths=DetectorPaths(charuco_detector=modern))
    assert det is not None and det.partial
    assert 6 <= det.num_points < 24
    assert np.all(det.image_points[:, 0] < cut)  # nothing from the covered part
    assert rms(det.image_points, true_points(H, det)) <= TOL_RMS_PX


@needs_aruco
def test_charuco_min_corners(occluded_charuco):
    _, gray, _ = occluded_charuco
    found = detect(gray, CHARUCO)
    assert found is not None
    assert detect(gray, CHARUCO, min_corners=found.num_points) is not None
    assert detect(gray, CHARUCO, min_corners=found.num_points + 1) is None


# --------------------------------------------------------------------------- circle grids


def test_ellipse_centre_offsets_match_the_imaged_disc():
    """The perspective correction's geometry: the centroid of a disc's image
    (found here by brute-force sampling) is the image of its centre plus the
    offset computed from the conic."""
    rng = np.random.default_rng(31)
    grid = CircleGrid(4, 5, 0.02, diameter_m=0.012)
    H = view_homography(grid, (640, 480), rng, fill=0.8, tilt=0.5)
    centre_xy = grid.object_points[7:8, :2]
    radius = 0.006
    # disc sampled uniformly by area in the target plane, weighted by the image-area Jacobian
    t = np.linspace(0, 1, 1001)[:-1] + 0.0005
    rr, aa = np.meshgrid(np.sqrt(t) * radius, t * 2 * np.pi)
    xy = centre_xy + np.column_stack([(rr * np.cos(aa)).ravel(), (rr * np.sin(aa)).ravel()])
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    jac = abs(np.linalg.det(H)) / np.abs(p[:, 2]) ** 3  # |d(u,v)/d(x,y)| of a homography
    uv = p[:, :2] / p[:, 2:]
    centroid = (uv * jac[:, None]).sum(axis=0) / jac.sum()
    offset = circle_grids.ellipse_centre_offsets(H, centre_xy, radius)[0]
    np.testing.assert_allclose(_apply(H, centre_xy)[0] + offset, centroid, atol=1e-4)
    assert np.hypot(*offset) > 0.05  # the correction matters at this tilt


@pytest.mark.parametrize(
    "target",
    [pytest.param(CHARUCO, marks=needs_aruco, id="charuco"), pytest.param(CircleGrid(7, 6, 0.03), id="circles")],
)
def test_downscaled_search_for_charuco_and_circles(target):
    rng = np.random.default_rng(35)
    H = view_homography(target, (1280, 720), rng, fill=0.6, angle=0.3, tilt=0.15)
    det = detect(render(target, H, (1280, 720), rng), target)
    assert det is not None and "@0.50x" in det.method
    truth = _apply(H, target.object_points[:, :2])
    assert rms(det.image_points, _match(det.image_points, truth)) <= TOL_RMS_PX


@pytest.mark.parametrize(
    "target, seed",
    [
        (CircleGrid(7, 6, 0.03), 32),
        (CircleGrid(4, 11, 0.02, asymmetric=True), 33),
        (CircleGrid(4, 11, 0.02, asymmetric=True), 34),
    ],
)
def test_circle_grid_centres_match_ground_truth(target, seed):
    rng = np.random.default_rng(seed)
    H = view_homography(target, (640, 480), rng, fill=0.7, tilt=0.25)
    det = detect(render(target, H, (640, 480), rng), target)
    assert det is not None and right_handed(det)
    truth = _apply(H, target.object_points[:, :2])
    if target.asymmetric and target.rows % 2 == 1:
        # unambiguous pattern: ids are physical
        assert rms(det.image_points, truth[det.ids]) <= TOL_RMS_PX
    else:
        assert rms(det.image_points, _match(det.image_points, truth)) <= TOL_RMS_PX
        fitted = _homography(det.object_points[:, :2], det.image_points)
        assert x_axis_rightness(fitted, target) >= -1e-9


# --------------------------------------------------------------------------- inputs


@pytest.fixture(scope="module")
def board_view():
    rng = np.random.default_rng(41)
    H = view_homography(BOARD_9x6, (640, 480), rng, fill=0.6)
    gray = render(BOARD_9x6, H, (640, 480), rng)
    return H, gray, detect(gray, BOARD_9x6)


def test_colour_alpha_and_deep_images_give_the_same_corners(board_view):
    _, gray, reference = board_view
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    variants = {
        "bgr": bgr,
        "bgra": cv2.cvtColor(gray, cv2.COLOR_GRAY2BGRA),
        "hw1": gray[:, :, None],
        "non-contiguous": np.ascontiguousarray(np.dstack([gray, gray]))[:, :, 0],
    }
    for name, image in variants.items():
        det = detect(image, BOARD_9x6)
        assert det is not None, name
        np.testing.assert_allclose(det.image_points, reference.image_points, atol=1e-4, err_msg=name)
    # 12-bit data in a 16-bit container: stretched, so the corners agree to refinement noise
    deep = detect(gray.astype(np.uint16) * 16, BOARD_9x6)
    assert deep is not None and rms(deep.image_points, reference.image_points) <= 0.02


@pytest.mark.parametrize(
    "image, words",
    [
        (np.zeros((480, 640), np.float32), ["dtype", "uint8", "float32"]),
        (np.zeros((480, 640), np.float64), ["dtype", "float64"]),
        (np.zeros((480, 640), bool), ["dtype", "bool"]),
        (np.zeros((480, 640), np.int32), ["dtype", "int32"]),
        (np.zeros((480, 640, 2), np.uint8), ["shape", "(480, 640, 2)", "BGR"]),
        (np.zeros((480, 640, 5), np.uint8), ["shape"]),
        (np.zeros((2, 480, 640, 3), np.uint8), ["shape"]),
        (np.zeros((0, 0), np.uint8), ["empty"]),
        (np.zeros((8, 8), np.uint8), ["too small"]),
        ([[0, 1], [2, 3]], ["numpy array", "list"]),
    ],
)
def test_bad_images_raise_detection_error(image, words):
    with pytest.raises(DetectionError) as info:
        detect(image, BOARD_9x6)
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"search_max_side": 10}, ["search_max_side", ">= 64"]),
        ({"search_max_side": 640.0}, ["search_max_side", "integer"]),
        ({"subpix_half_window": 0}, ["subpix_half_window"]),
        ({"min_corners": 3}, ["min_corners", ">= 4"]),
    ],
)
def test_bad_options_raise_detection_error(kwargs, words):
    with pytest.raises(DetectionError) as info:
        detect(np.zeros((480, 640), np.uint8), BOARD_9x6, **kwargs)
    for word in words:
        assert word in str(info.value)


def test_unknown_target_raises_detection_error():
    with pytest.raises(DetectionError, match="Chessboard, Charuco or CircleGrid"):
        detect(np.zeros((480, 640), np.uint8), {"pattern": "chessboard"})


# --------------------------------------------------------------------------- the result


def test_detection_is_an_immutable_value(board_view):
    _, gray, det = board_view
    assert isinstance(det, Detection)
    with pytest.raises(dataclasses.FrozenInstanceError):
        det.partial = True
    for array in (det.image_points, det.object_points, det.ids):
        with pytest.raises(ValueError):
            array[0] = 0
    assert det.image_points.dtype == np.float64 and det.image_points.shape == (54, 2)
    assert det.ids.dtype == np.int64 and np.all(np.diff(det.ids) > 0)
    np.testing.assert_array_equal(det.object_points, BOARD_9x6.object_points[det.ids])


def test_quality_figures_track_blur_and_contrast():
    """edge_width_px approximates the 10-90 % rise distance, 2.56 sigma of the
    total blur (lens blur plus the pixel's own 1/sqrt(12) px); contrast the
    black-to-white difference."""
    rng = np.random.default_rng(42)
    H = view_homography(BOARD_9x6, (640, 480), rng, fill=0.7, tilt=0.1)
    widths = []
    for sigma in (0.8, 2.0):
        det = detect(render(BOARD_9x6, H, (640, 480), rng, blur_sigma=sigma), BOARD_9x6)
        expected = 2.563 * np.hypot(sigma, 1 / np.sqrt(12))
        assert det.edge_width_px == pytest.approx(expected, rel=0.25)
        assert det.contrast == pytest.approx(WHITE - BLACK, rel=0.15)
        widths.append(det.edge_width_px)
    assert widths[1] > 1.8 * widths[0]
    assert det.sharpness == pytest.approx(1 / det.edge_width_px)


def test_draw_detection_marks_the_points(board_view):
    _, gray, det = board_view
    before = gray.copy()
    canvas = draw_detection(gray, det)
    assert canvas.shape == (480, 640, 3) and canvas.dtype == np.uint8
    np.testing.assert_array_equal(gray, before)  # input untouched
    u, v = np.round(det.image_points[0]).astype(int)
    patch = canvas[v - 10 : v + 11, u - 10 : u + 11].astype(int)
    assert np.any(patch[:, :, 0] != patch[:, :, 2])  # coloured marks on a grey image
