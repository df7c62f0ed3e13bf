"""The detector under the conditions that defeated it on real cameras.

Views come from :mod:`camcal_ros.sim.hard_views` (seeded renders, 640x480,
mild barrel distortion, clutter): blur, squares of 12 px, JPEG quality 30-70,
interlace, analogue noise, 60 degree tilt, vignetting, and the held-out old
camera's 13x12-corner board of 19-24 px squares with blur, flat and steeply
tilted. Truth is ``project`` of the object points (the renderer's accuracy is
tested in test_render.py).

Tolerances (issue 12): every board that one of OpenCV's detectors finds, on
the frame or on the board's crop, is found; no false positives; no corner
more than 0.5 px off the truth; median signed error and mean error vector
within 0.02 px; outward scale within 0.02 % (the real-image finding was
0.07 %). ``bench/detection_recall.py`` measures the same on 12 views per
condition against each OpenCV detector.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from camcal_ros.core import Charuco, Chessboard, detect
from camcal_ros.core.corner_consistency import check_corners, predict_from_neighbours
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix
from camcal_ros.sim import hard_views
from camcal_ros.sim.render import render_target

SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE


def _cells(board: Chessboard, ids: np.ndarray) -> np.ndarray:
    return np.column_stack([ids % board.cols, ids // board.cols])


def _opencv_finds(view) -> dict[str, bool]:
    """Which of OpenCV's detectors find the board: SB and classic, on the frame and on the crop."""
    pattern = view.board.pattern_size
    square = float(np.median(np.linalg.norm(np.diff(view.truth_uv.reshape(-1, pattern[0], 2), axis=1), axis=2)))
    lo = np.maximum(np.floor(view.truth_uv.min(axis=0) - 2 * square), 0).astype(int)
    hi = np.ceil(view.truth_uv.max(axis=0) + 2 * square).astype(int) + 1
    crop = np.ascontiguousarray(view.image[lo[1] : hi[1], lo[0] : hi[0]])
    out = {}
    for where, image in (("frame", view.image), ("crop", crop)):
        out[f"SB {where}"] = bool(cv2.findChessboardCornersSB(image, pattern, flags=SB_FLAGS)[0])
        out[f"classic {where}"] = bool(cv2.findChessboardCorners(image, pattern, flags=CLASSIC_FLAGS)[0])
    return out


# The views where OpenCV's detectors disagree (found by bench/detection_recall.py),
# and one of each other condition
RECALL_SET = [("tilt_blur_13x12", s) for s in range(6)] + [("old_camera_13x12", 0), ("small_12px", 0), ("blur_3", 0)]


@pytest.mark.parametrize("condition, seed", RECALL_SET)
def test_every_board_an_opencv_detector_finds_is_found(condition, seed):
    view = hard_views.hard_view(condition, seed)
    found = _opencv_finds(view)
    det = detect(view.image, view.board)
    if any(found.values()):
        assert det is not None, f"{condition} #{seed}: OpenCV finds it ({found}), we do not"
        assert not det.partial


def test_the_escalation_finds_boards_the_classic_detector_misses():
    """On steep blurred views of the 13x12 board the classic detector fails where
    SB succeeds; the cheap path fails too, and the escalation is what finds them."""
    methods = []
    for seed in range(6):
        view = hard_views.hard_view("tilt_blur_13x12", seed)
        det = detect(view.image, view.board)
        if det is not None:
            methods.append(det.method)
    assert any("SB" in m for m in methods), methods


@pytest.mark.parametrize("condition", sorted(hard_views.CONDITIONS))
def test_no_false_positives_on_boardless_frames(condition):
    board = hard_views.hard_view(condition, 0).board
    for seed in range(2):
        assert detect(hard_views.empty_view(seed, condition), board) is None


@pytest.mark.parametrize("condition", sorted(hard_views.CONDITIONS))
def test_no_corner_off_and_no_bias_on_hard_renders(condition):
    errors, centred = [], []
    for seed in range(3):
        view = hard_views.hard_view(condition, seed)
        det = detect(view.image, view.board)
        assert det is not None, f"{condition} #{seed} not found"
        truth = view.truth_uv[det.ids]
        e = det.image_points - truth
        worst = int(np.argmax(np.hypot(*e.T)))
        assert np.hypot(*e[worst]) <= 0.5, f"{condition} #{seed}: corner {det.ids[worst]} off by {e[worst]} px"
        errors.append(e)
        centred.append(truth - truth.mean(axis=0))
    e, r = np.vstack(errors), np.vstack(centred)
    assert np.all(np.abs(np.median(e, axis=0)) <= 0.02), np.median(e, axis=0)
    assert np.all(np.abs(e.mean(axis=0)) <= 0.02), e.mean(axis=0)
    outward = float(np.sum(e * r) / np.sum(r * r))  # e = k (truth - centre)
    assert abs(outward) <= 2e-4, f"outward scale {100 * outward:+.4f} %"


def test_blurred_small_squares_use_the_saddle_estimator_and_sharp_boards_cornersubpix():
    """The estimator is chosen per board from its edge width and corner spacing
    and named in the Detection; on the blurred 20 px squares of the old camera
    it beats cornerSubPix (alone, as a fixed window) by a wide margin."""
    sharp = detect(hard_views.hard_view("sharp", 0).image, hard_views.hard_view("sharp", 0).board)
    assert sharp.refinement == "cornerSubPix" and "cornerSubPix" in sharp.method
    view = hard_views.hard_view("old_camera_13x12", 1)
    det = detect(view.image, view.board)
    assert det.refinement == "saddle" and "saddle" in det.method
    fixed = detect(view.image, view.board, subpix_half_window=5)
    assert fixed.refinement == "cornerSubPix"
    ours = np.median(np.hypot(*(det.image_points - view.truth_uv[det.ids]).T))
    plain = np.median(np.hypot(*(fixed.image_points - view.truth_uv[fixed.ids]).T))
    assert ours < 0.6 * plain, (ours, plain)


# --------------------------------------------------------------------------- gross corners


def test_outer_column_corners_dragged_into_the_next_square_are_refined_again():
    """The real-image failure: corners of the outer columns 7-9 px off, inside the
    neighbouring black square. The neighbour check finds those, and re-refined
    from the position their neighbours predict they land on the truth."""
    view = hard_views.hard_view("old_camera_13x12", 2)
    det = detect(view.image, view.board)
    cells = _cells(view.board, det.ids)
    uv = det.image_points.copy()
    outer = np.flatnonzero((cells[:, 0] == view.board.cols - 1) & (cells[:, 1] % 2 == 1))[:5]
    row_step = uv[outer - 1] - uv[outer]  # towards the neighbouring column: the next square
    uv[outer] += (
        row_step / np.linalg.norm(row_step, axis=1, keepdims=True) * np.array([7.0, 8.0, 9.0, 7.5, 8.5])[:, None]
    )

    def refine_again(seeds, rows):
        return cv2.cornerSubPix(
            view.image, seeds.astype(np.float32).reshape(-1, 1, 2), (3, 3), (-1, -1), (3, 30, 1e-3)
        ).reshape(-1, 2)

    result = check_corners(uv, cells, refine_again)
    flagged = set(result.rerefined.tolist() + result.dropped.tolist())
    assert set(outer.tolist()) <= flagged
    # a board corner predicted by extrapolation from a displaced neighbour may be
    # flagged too (and refined again, harmlessly); nothing else is
    assert len(flagged - set(outer.tolist())) <= 1
    assert len(result.rerefined) >= 4
    kept_truth = view.truth_uv[det.ids][result.keep]
    assert np.max(np.hypot(*(result.uv - kept_truth).T)) <= 0.5
    untouched = np.setdiff1d(np.arange(len(uv)), sorted(flagged))
    np.testing.assert_array_equal(result.uv[np.isin(np.flatnonzero(result.keep), untouched)], uv[untouched])


def test_a_corner_that_cannot_be_refined_again_is_dropped_and_the_view_says_so():
    view = hard_views.hard_view("sharp", 1)
    det = detect(view.image, view.board)
    cells = _cells(view.board, det.ids)
    uv = det.image_points.copy()
    uv[20] += (6.0, -5.0)
    result = check_corners(uv, cells, lambda seeds, rows: seeds + 3.0)  # a retry that cannot succeed
    assert result.dropped.tolist() == [20] and len(result.rerefined) == 0
    assert not result.keep[20] and result.keep.sum() == len(uv) - 1


def test_the_quadratic_prediction_follows_lens_curvature():
    """On the real OpenCV sample boards (strong barrel distortion, k1 = -0.29)
    neighbours predict each corner to about the corner noise, and every corner
    of every view passes the check (the default pipeline drops nothing there)."""
    folder = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opencv_left_right" / "left"
    board = Chessboard(9, 6, 0.030)
    for path in sorted(folder.glob("left*.jpg"))[:5]:
        det = detect(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), board)
        _, residual = predict_from_neighbours(det.image_points, _cells(board, det.ids))
        assert np.nanmedian(residual) < 0.35, path.name
        assert len(det.dropped_ids) == 0 and len(det.rerefined_ids) == 0


def test_the_cached_prediction_map_is_the_least_squares_quadratic_of_the_neighbours():
    """predict_from_neighbours applies a linear map cached per board; it must equal
    the definition: per corner, the least-squares quadratic in the cell offsets
    through its usable 5x5 neighbours, evaluated at the corner's own cell
    (1e-9 px: the two differ by rounding only). Checked with some corners unusable."""
    rng = np.random.default_rng(12)
    board = Chessboard(9, 6, 0.025)
    cells = _cells(board, np.arange(54))
    c, r = cells.T.astype(float)
    # a bent, noisy lattice: perspective-like quadratic terms plus 0.3 px noise
    uv = np.column_stack([100 + 30 * c + 0.8 * c * r - 0.3 * c**2, 80 + 28 * r + 0.5 * r**2 - 0.4 * c * r])
    uv += rng.normal(0.0, 0.3, uv.shape)
    usable = np.ones(54, dtype=bool)
    usable[[3, 20, 21, 40]] = False
    for mask in (None, usable):
        predicted, residual = predict_from_neighbours(uv, cells, mask)
        ok = np.ones(54, dtype=bool) if mask is None else mask
        for i in range(54):
            d = cells - cells[i]
            near = (np.abs(d).max(axis=1) <= 2) & (np.arange(54) != i) & ok
            basis = np.column_stack(
                [np.ones(near.sum()), d[near, 0], d[near, 1], d[near, 0] ** 2, d[near, 0] * d[near, 1], d[near, 1] ** 2]
            )
            if near.sum() < 8 or len(set(d[near, 0])) < 3 or len(set(d[near, 1])) < 3:
                assert np.isnan(residual[i])
                continue
            coef = np.linalg.lstsq(basis, uv[near], rcond=None)[0]
            assert np.allclose(predicted[i], coef[0], atol=1e-9), i
            assert residual[i] == pytest.approx(np.linalg.norm(coef[0] - uv[i]), abs=1e-9)


def test_the_saddle_refinement_is_a_stable_fixed_point():
    """The saddle estimator stops once its Newton steps are below 0.2 px, leaving
    at most 0.004 px of Newton's error (corner_refinement). Refined again from
    its own result, on blurred boards with corners started 0.3 px off, no corner
    may move by more than 0.006 px: that error plus the dependence of the
    truncated kernel on the pixel a patch is centred on (up to 0.005 px at
    blur sigma 3 px); a third pass, started that close, by less than 1e-4 px."""
    from camcal_ros.core.corner_refinement import _lattice_neighbour_distance, _saddle_refine

    rng = np.random.default_rng(7)
    for condition in ("blur_3", "old_camera_13x12", "small_12px"):
        view = hard_views.hard_view(condition, 0)
        det = detect(view.image, view.board)
        assert det.refinement == "saddle"
        cells = _cells(view.board, det.ids)
        spacing = float(np.median(_lattice_neighbour_distance(det.image_points, cells)))
        start = view.truth_uv[det.ids] + rng.normal(0.0, 0.3, (len(det.ids), 2))
        once = _saddle_refine(view.image, start, spacing, det.edge_width_px)
        again = _saddle_refine(view.image, once, spacing, det.edge_width_px)
        third = _saddle_refine(view.image, again, spacing, det.edge_width_px)
        assert np.abs(again - once).max() <= 0.006, condition
        assert np.abs(third - again).max() < 1e-4, condition
        assert np.abs(once - view.truth_uv[det.ids]).max() < 0.5, condition


def test_detection_fields_for_checked_corners_are_read_only_ids():
    det = detect(hard_views.hard_view("sharp", 2).image, hard_views.hard_view("sharp", 2).board)
    for ids in (det.dropped_ids, det.rerefined_ids):
        assert ids.dtype == np.int64 and ids.ndim == 1 and not ids.flags.writeable


# --------------------------------------------------------------------------- real sets and search size


def test_fisheye_webcam_every_board_found_and_close_to_opencv(shared_data):
    """README: OpenCV's classic detector finds the 6x9 board in 15/15 images (SB in 1/15)."""
    files = sorted((shared_data / "fisheye_webcam").glob("*.jpg"))
    assert len(files) == 15
    board = Chessboard(6, 9, 0.025)
    for path in files:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        det = detect(gray, board)
        assert det is not None and not det.partial, path.name
        found, corners = cv2.findChessboardCorners(gray, (6, 9), flags=CLASSIC_FLAGS)
        assert found
        ref = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), (3, 30, 1e-3)).reshape(-1, 2)
        d = np.linalg.norm(det.image_points[:, None] - ref[None], axis=2).min(axis=1)
        assert np.median(d) < 0.3, (path.name, np.median(d))


def _view(target, size, f, square_px, seed):
    rng = np.random.default_rng(seed)
    K = Intrinsics(f, f, size[0] / 2 - 0.5, size[1] / 2 - 0.5, 0.0)
    x0, y0, x1, y1 = target.extent_m
    z = f * target.square_size_m / square_px
    R = rodrigues_to_matrix(rng.uniform(-0.3, 0.3, 3) * [1, 1, 0.3])
    T = make_transform(R, np.array([*(rng.uniform(-0.1, 0.1, 2) * z), z]) - R @ [(x0 + x1) / 2, (y0 + y1) / 2, 0])
    return render_target(target, K, Distortion("none", ()), T, size, blur_sigma_px=0.8, noise_sigma=1.5, rng=rng)


@pytest.mark.parametrize("square_px", [8, 10])
def test_search_size_never_costs_recall_for_small_squares_in_large_frames(square_px):
    """1920x1080 frames with 8-10 px squares: 3 px in the default 640 px search image,
    too small to see there; the finer look finds them as the full-resolution search does."""
    board = Chessboard(9, 6, 0.02)
    for seed in range(2):
        image = _view(board, (1920, 1080), 1400.0, square_px, seed)
        assert detect(image, board, search_max_side=None) is not None
        det = detect(image, board)
        assert det is not None and not det.partial


@pytest.mark.skipif(not hasattr(cv2, "aruco"), reason="this OpenCV build has no cv2.aruco")
def test_search_size_never_costs_recall_for_charuco():
    """The held-out 1600x1200 ChArUco set: 10/16 at search_max_side=640 before,
    15/16 at full resolution. Markers of 18 px in the frame are 7 px in the search
    image, below the marker detector's reach; the full-resolution look finds as
    many corners as a full-resolution search."""
    board = Charuco(11, 8, 0.02, 0.015, "DICT_4X4_50")
    for seed in range(2):
        image = _view(board, (1600, 1200), 1200.0, 24, seed)
        full = detect(image, board, search_max_side=None)
        det = detect(image, board)
        assert full is not None and det is not None
        assert det.num_points >= full.num_points - 1
