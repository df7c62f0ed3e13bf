"""View selection rejects blurred, moving, duplicate and tiny detections, with counted reasons."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import selection
from camcal_ros.core.config import SelectionConfig
from camcal_ros.core.coverage import view_geometry
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.observations import View
from camcal_ros.core.projection import project
from camcal_ros.core.selection import ViewSelector
from camcal_ros.core.targets import Chessboard

SIZE = (640, 480)
CAMERA = Intrinsics(600.0, 605.0, 322.0, 238.0)
LENS = Distortion("plumb_bob", (-0.2, 0.05, 0.001, -0.0005, 0.0))
BOARD = Chessboard(9, 6, 0.025)
MS = 1_000_000
#: For the tests of the other criteria: their views are isolated stills seconds apart, so
#: the motion test (which needs a previous detection within motion_window_s) is switched off.
NO_MOTION_TEST = {"motion_window_s": 0.0}


def board_view(u, v, depth, tilt_x_deg=0.0, tilt_y_deg=0.0, stamp_ns=0, lens=LENS, sharpness=0.6) -> View:
    """The board centred on pixel ray (u, v) at ``depth`` metres, turned by the tilts (degrees)."""
    centre = BOARD.object_points.mean(axis=0)
    R = Rotation.from_euler("yx", [tilt_x_deg, tilt_y_deg], degrees=True).as_matrix()
    ray = np.array([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, 1.0]) * depth
    T_camera_target = np.eye(4)
    T_camera_target[:3, :3] = R
    T_camera_target[:3, 3] = ray - R @ centre
    points = BOARD.object_points @ R.T + T_camera_target[:3, 3]
    uv = project(points, CAMERA, lens)
    assert np.all((uv > 0) & (uv < np.array(SIZE) - 1)), "test view leaves the image"
    return View(BOARD.object_points, uv, np.arange(len(uv)), SIZE, stamp_ns, T_camera_target, sharpness)


def _shifted(view: View, du: float, stamp_ns: int) -> View:
    return dataclasses.replace(view, image_points=view.image_points + [du, 0.0], stamp_ns=stamp_ns)


def _accept_if_good(selector: ViewSelector, view: View):
    decision = selector.check_frame(view)
    if decision.accepted:
        decision = selector.check_novelty(view, decision.geometry)
        if decision.accepted:
            selector.accept(view, decision.geometry)
    return decision


def test_blurred_frames_are_rejected():
    selector = ViewSelector(SelectionConfig(min_sharpness=0.2, **NO_MOTION_TEST))
    decision = selector.check_frame(board_view(320, 240, 0.6, sharpness=0.1))
    assert not decision.accepted and decision.reason == selection.BLURRED
    assert "0.1" in decision.detail
    assert selector.check_frame(board_view(320, 240, 0.6, stamp_ns=1000 * MS, sharpness=float("nan"))).accepted
    unblurred = ViewSelector(SelectionConfig(min_sharpness=0.0, **NO_MOTION_TEST))
    assert unblurred.check_frame(board_view(320, 240, 0.6, sharpness=0.01)).accepted


def test_default_blur_threshold_separates_real_sharp_and_blurred_images(shared_data):
    # The default min_sharpness against the real detector's metric on real photographs.
    from camcal_ros.core.detection import detect

    default = SelectionConfig().min_sharpness
    board = Chessboard(9, 6, 0.03)
    for name in ("left01.jpg", "left05.jpg", "left12.jpg"):
        image = cv2.imread(str(shared_data / "opencv_left_right" / "left" / name), cv2.IMREAD_GRAYSCALE)
        sharp = detect(image, board)
        blurred = detect(cv2.GaussianBlur(image, (0, 0), 2.5), board)  # defocus: ~6.6 px wide edges
        assert sharp is not None and blurred is not None
        assert sharp.sharpness > default > blurred.sharpness, name


def test_a_view_is_taken_only_when_the_target_is_confirmed_still():
    cfg = SelectionConfig(max_motion_px=2.0, motion_window_s=0.5, min_view_difference=0.0)
    selector = ViewSelector(cfg)
    first = board_view(320, 240, 0.6, stamp_ns=0)
    # one frame cannot show the target's speed: the first detection is only the reference
    decision = selector.check_frame(first)
    assert not decision.accepted and decision.reason == selection.UNCONFIRMED_MOTION
    moving = selector.check_frame(_shifted(first, 5.0, 33 * MS))  # 5 px in one 30 fps frame
    assert not moving.accepted and moving.reason == selection.MOVING
    assert "5.00 px" in moving.detail
    # 1 px per frame is slow enough
    assert selector.check_frame(_shifted(first, 6.0, 66 * MS)).accepted
    # 2 s later nothing within motion_window_s tells whether the board is still moving:
    # that frame becomes the reference, the next one (0.1 px later) confirms it still
    gap = selector.check_frame(_shifted(first, 60.0, 2066 * MS))
    assert not gap.accepted and gap.reason == selection.UNCONFIRMED_MOTION and "2 s older" in gap.detail
    assert selector.check_frame(_shifted(first, 60.1, 2166 * MS)).accepted
    assert selector.counts[selection.UNCONFIRMED_MOTION] == 2 and selector.counts[selection.MOVING] == 1


def test_a_board_moving_into_view_gives_no_view_until_it_stops():
    """The bug this rule fixes: the first detection after the board was out of sight was taken
    unchecked, so a board swept into view at 3 px per frame became a (blurred, mis-synced) view."""
    selector = ViewSelector(SelectionConfig(max_motion_px=2.0, motion_window_s=0.5, min_view_difference=0.0))
    arriving = board_view(300, 240, 0.6, stamp_ns=0)
    decisions = [selector.check_frame(_shifted(arriving, 3.0 * k, k * 100 * MS)) for k in range(4)]  # 10 fps, moving
    assert [d.reason for d in decisions] == [selection.UNCONFIRMED_MOTION] + [selection.MOVING] * 3
    # it stops: the frame after the stop is compared with the last moving one, the next confirms it still
    stopped = _shifted(arriving, 12.0, 400 * MS)
    assert selector.check_frame(stopped).reason == selection.MOVING
    assert selector.check_frame(_shifted(stopped, 0.05, 500 * MS)).accepted


def test_a_zero_motion_window_switches_the_motion_test_off():
    selector = ViewSelector(SelectionConfig(max_motion_px=2.0, motion_window_s=0.0, min_view_difference=0.0))
    first = board_view(320, 240, 0.6, stamp_ns=0)
    assert selector.check_frame(first).accepted  # an isolated still (triggered camera, photo folder)
    assert selector.check_frame(_shifted(first, 50.0, 33 * MS)).accepted
    assert not selector.counts


def test_near_duplicate_views_are_rejected_distinct_ones_kept():
    rng = np.random.default_rng(0)
    selector = ViewSelector(SelectionConfig(min_view_difference=0.15, **NO_MOTION_TEST))
    base = board_view(320, 240, 0.6, stamp_ns=0)
    assert _accept_if_good(selector, base).accepted
    # the same board held still 1 s later, corners jittering by detector noise
    again = dataclasses.replace(base, image_points=base.image_points + rng.normal(0, 0.1, base.image_points.shape),
                                stamp_ns=1000 * MS)
    decision = _accept_if_good(selector, again)
    assert not decision.accepted and decision.reason == selection.DUPLICATE_VIEW
    # moved to the right, closer, tilted: new information
    for k, (u, v, depth, tx, ty) in enumerate([(450, 240, 0.6, 0, 0), (320, 240, 0.35, 0, 0), (320, 240, 0.6, 35, 0)]):
        assert _accept_if_good(selector, board_view(u, v, depth, tx, ty, stamp_ns=(2 + k) * 1000 * MS)).accepted
    assert selector.n_accepted == 4
    assert selector.counts[selection.DUPLICATE_VIEW] == 1


def test_duplicate_tracked_pose_is_rejected_in_known_pose_mode():
    # image parameters switched off to isolate the pose test
    cfg = SelectionConfig(min_view_difference=0.0, min_pose_translation_m=0.02, min_pose_rotation_deg=2.0,
                          **NO_MOTION_TEST)
    selector = ViewSelector(cfg, use_poses=True)
    base = board_view(320, 240, 0.6, stamp_ns=0)
    assert _accept_if_good(selector, base).accepted
    T = base.T_world_tracked.copy()
    T[:3, 3] += [0.005, 0.0, 0.0]  # 5 mm, same orientation
    decision = _accept_if_good(selector, dataclasses.replace(base, T_world_tracked=T, stamp_ns=1000 * MS))
    assert not decision.accepted and decision.reason == selection.DUPLICATE_POSE
    T_far = base.T_world_tracked.copy()
    T_far[:3, 3] += [0.05, 0.0, 0.0]  # 5 cm
    assert _accept_if_good(selector, dataclasses.replace(base, T_world_tracked=T_far, stamp_ns=2000 * MS)).accepted
    T_turned = base.T_world_tracked.copy()
    T_turned[:3, :3] = T_turned[:3, :3] @ Rotation.from_euler("x", 5, degrees=True).as_matrix()
    assert _accept_if_good(selector, dataclasses.replace(base, T_world_tracked=T_turned, stamp_ns=3000 * MS)).accepted


def test_too_few_points_and_view_limit():
    selector = ViewSelector(SelectionConfig(min_points=6, max_views=2, **NO_MOTION_TEST))
    tiny = board_view(320, 240, 0.6)
    tiny = View(tiny.object_points[:5], tiny.image_points[:5], tiny.ids[:5], SIZE, 0)
    decision = selector.check_frame(tiny)
    assert decision.reason == selection.TOO_FEW_POINTS and "5 points" in decision.detail
    for k, u in enumerate((200, 450)):
        assert _accept_if_good(selector, board_view(u, 240, 0.6, stamp_ns=(k + 1) * 1000 * MS)).accepted
    assert selector.check_frame(board_view(320, 150, 0.5, stamp_ns=9000 * MS)).reason == selection.VIEW_LIMIT
    assert dict(selector.counts) == {selection.TOO_FEW_POINTS: 1, selection.VIEW_LIMIT: 1}


def test_view_parameters_follow_the_board():
    left, right = view_geometry(*_args(board_view(150, 240, 0.6))), view_geometry(*_args(board_view(490, 240, 0.6)))
    assert left.x < 0.3 < 0.7 < right.x
    top, bottom = view_geometry(*_args(board_view(320, 120, 0.6))), view_geometry(*_args(board_view(320, 360, 0.6)))
    assert top.y < 0.3 < 0.7 < bottom.y
    far, near = view_geometry(*_args(board_view(320, 240, 0.9))), view_geometry(*_args(board_view(320, 240, 0.35)))
    # apparent size ~ 1 / depth
    assert near.size / far.size == pytest.approx(0.9 / 0.35, rel=0.05)
    flat, tilted = view_geometry(*_args(board_view(320, 240, 0.6))), view_geometry(*_args(board_view(320, 240, 0.6, 40, 0)))
    assert flat.skew < 0.05 < tilted.skew


@pytest.mark.parametrize("tilt_x, tilt_y", [(0, 0), (30, 0), (-25, 0), (0, 30), (20, -20)])
def test_tilt_estimate_with_known_focal_length(tilt_x, tilt_y):
    view = board_view(320, 240, 0.6, tilt_x, tilt_y, lens=Distortion("none"))
    geometry = view_geometry(view.image_points, view.object_points, SIZE, focal_guess_px=CAMERA.fx)
    normal = view.T_world_tracked[:3, 2]  # T_camera_target: target z axis in the camera frame
    assert geometry.tilt_x_deg == pytest.approx(np.degrees(np.arctan2(normal[0], normal[2])), abs=1.0)
    assert geometry.tilt_y_deg == pytest.approx(np.degrees(np.arctan2(normal[1], normal[2])), abs=1.0)


def _args(view: View):
    return view.image_points, view.object_points, view.image_size
