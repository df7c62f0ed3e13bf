"""Coverage per axis, advice a person can follow, and the coverage picture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core.coverage import (
    CoverageGoals,
    compute_coverage,
    grid_hits,
    render_coverage_image,
    view_geometry,
)
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.observations import View
from camcal_ros.core.projection import project
from camcal_ros.core.targets import Chessboard

SIZE = (640, 480)
CAMERA = Intrinsics(600.0, 605.0, 322.0, 238.0)
LENS = Distortion("plumb_bob", (-0.2, 0.05, 0.001, -0.0005, 0.0))
BOARD = Chessboard(9, 6, 0.025)


def board_view(u, v, depth, tilt_x_deg=0.0, tilt_y_deg=0.0) -> View:
    centre = BOARD.object_points.mean(axis=0)
    R = Rotation.from_euler("yx", [tilt_x_deg, tilt_y_deg], degrees=True).as_matrix()
    ray = np.array([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, 1.0]) * depth
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = ray - R @ centre
    uv = project(BOARD.object_points @ R.T + T[:3, 3], CAMERA, LENS)
    assert np.all((uv > 0) & (uv < np.array(SIZE) - 1)), "test view leaves the image"
    return View(BOARD.object_points, uv, np.arange(len(uv)), SIZE, 0, T)


def coverage_of(views, poses=False, goals=CoverageGoals()):
    geometries = [view_geometry(v.image_points, v.object_points, v.image_size) for v in views]
    return compute_coverage(
        SIZE, [v.image_points for v in views], geometries,
        [v.T_world_tracked for v in views] if poses else None, goals,
    )


def left_only_views():
    return [board_view(115, v, d, tx, ty) for v in (110, 240, 370) for d, tx, ty in ((0.6, -25, 0), (0.7, 20, 20))]


def good_views():
    views = []
    for u in (120, 320, 520):
        for v in (100, 240, 380):
            views.append(board_view(u, v, 0.55, 25 if u < 320 else -25, -25 if v > 240 else 25))
    views += [board_view(320, 240, 0.3, 0, 0), board_view(320, 240, 1.0, 10, 5)]
    return views


def test_left_only_views_ask_for_the_right_third():
    coverage = coverage_of(left_only_views())
    assert coverage.progress["grid"] < 1.0
    assert "cover the right third of the image" in coverage.advice
    assert not any("left third" in a for a in coverage.advice)
    assert coverage.grid_hits[:, :2].sum() > 0 and coverage.grid_hits[:, -2:].sum() == 0


def test_well_spread_views_complete_every_axis():
    coverage = coverage_of(good_views(), poses=True)
    assert coverage.grid_fraction >= 0.6
    assert coverage.complete, coverage.progress
    assert coverage.advice == ()
    assert set(coverage.progress) == {"grid", "tilt", "distance", "pose_spread"}


def test_fronto_parallel_views_ask_for_tilt():
    views = [board_view(u, v, 0.55) for u in (120, 320, 520) for v in (100, 240, 380)]
    coverage = coverage_of(views)
    # not 0: before calibration, barrel distortion makes off-centre boards look ~10 degrees tilted
    assert coverage.progress["tilt"] < 0.5
    assert sum("tilt the board more" in a for a in coverage.advice) == 2  # both axes
    assert coverage.progress["grid"] == 1.0


def test_distant_board_asks_to_come_closer():
    views = [board_view(u, v, 1.2, tx, 0) for u, v, tx in ((150, 120, 25), (490, 360, -25), (320, 240, 0))]
    coverage = coverage_of(views)
    assert coverage.size_max < 0.5
    assert any(a.startswith("move the board closer") for a in coverage.advice)


def test_no_views_advise_showing_the_target():
    coverage = compute_coverage(SIZE, [], [], None)
    assert coverage.n_views == 0 and not coverage.complete
    assert coverage.advice == ("show the whole target to the camera",)


def test_pose_spread_measures_tracked_orientations():
    views = [board_view(320, 240, 0.6, tx, 0) for tx in (-20, 0, 20)]
    coverage = coverage_of(views, poses=True)
    assert coverage.pose_rotation_spread_deg == pytest.approx(40.0, abs=0.5)
    narrow = coverage_of([board_view(320, 240, 0.6, tx, 0) for tx in (-5, 5)], poses=True)
    assert narrow.progress["pose_spread"] < 0.5
    assert any("rotate the tracked target more" in a for a in narrow.advice)


def test_grid_hits_counts_corners_per_cell():
    points = [np.array([[0.0, 0.0], [639.0, 479.0], [320.0, 10.0]]), np.array([[639.0, 0.0], [-5.0, 5.0]])]
    hits = grid_hits(points, SIZE, (4, 3))
    assert hits.shape == (3, 4) and hits.sum() == 4  # the point outside the image is ignored
    assert hits[0, 0] == 1 and hits[2, 3] == 1 and hits[0, 2] == 1 and hits[0, 3] == 1


def test_coverage_image_shades_uncovered_cells_and_draws_corners():
    views = left_only_views()
    geometries = [view_geometry(v.image_points, v.object_points, v.image_size) for v in views]
    image = render_coverage_image(SIZE, views, downscale=4, grid=(6, 4), geometries=geometries)
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    # right third: nothing seen, shaded red
    right = image[:, 120:].reshape(-1, 3)
    assert np.mean(np.all(right == [96, 24, 24], axis=1)) > 0.95  # all but the grid lines
    # left third: green cells with the yellow corner dots
    left = image[:, :50].reshape(-1, 3)
    assert np.any(np.all(left == [255, 230, 40], axis=1))
    assert np.any(np.all(left == [16, 48, 16], axis=1))
    full = render_coverage_image(SIZE, views, downscale=1)
    assert full.shape == (480, 640, 3)
    odd = render_coverage_image((641, 481), [], downscale=4)
    assert odd.shape == (math.ceil(481 / 4), math.ceil(641 / 4), 3)
