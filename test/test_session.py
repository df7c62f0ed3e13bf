"""The calibration session end to end, and the configuration it is built from.

Synthetic detections come from projecting the board through a known camera
(``core.projection``), so the truth is known exactly; the real-image test runs
the whole pipeline (real detector, real solver) on the OpenCV sample images.
"""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import selection, sync
from camcal_ros.core.config import (
    NODE_PARAMETERS,
    SessionConfig,
    format_params_file,
    load_config,
    load_params_file,
    node_parameter_defaults,
)
from camcal_ros.core.detection import Detection
from camcal_ros.core.errors import CalibrationError, ConfigurationError, FileFormatError, InsufficientDataError
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import distort_normalized, project
from camcal_ros.core.session import IMAGE_NOT_AFTER_PREVIOUS, NOT_DETECTED, CalibrationSession
from camcal_ros.core.targets import Chessboard
from camcal_ros.core.transforms import interpolate_transform, invert_transform

REPO = Path(__file__).resolve().parents[1]
S = 1_000_000_000
MS = 1_000_000
SIZE = (640, 480)
CAMERA = Intrinsics(600.0, 605.0, 322.0, 238.0)
CAMERA_SMALL = Intrinsics(300.0, 302.5, 161.0, 119.0)  # the same lens at half the resolution
LENS = Distortion("plumb_bob", (-0.2, 0.05, 0.001, -0.0005, 0.0))
BOARD = Chessboard(9, 6, 0.025)  # the config default target
NOISE_PX = 0.1


def _transform(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def board_pose(u, v, depth, tilt_x_deg, tilt_y_deg, camera=CAMERA) -> np.ndarray:
    """T_camera_target: the board centred on the ray through pixel (u, v), turned by the tilts."""
    centre = BOARD.object_points.mean(axis=0)
    R = Rotation.from_euler("yx", [tilt_x_deg, tilt_y_deg], degrees=True).as_matrix()
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0]) * depth
    return _transform(R, ray - R @ centre)


def detection_at(T_camera_target, rng, camera=CAMERA, size=SIZE, edge_width_px=1.5) -> Detection:
    points = BOARD.object_points @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
    uv = project(points, camera, LENS) + rng.normal(0.0, NOISE_PX, (len(points), 2))
    assert np.all((uv > 0) & (uv < np.array(size) - 1)), "test view leaves the image"
    return Detection(
        image_points=uv,
        object_points=BOARD.object_points.copy(),
        ids=np.arange(len(uv)),
        image_size=size,
        method="synthetic",
        partial=False,
        edge_width_px=edge_width_px,
        contrast=200.0,
        homography_rms_px=0.0,
    )


def diverse_poses() -> list[np.ndarray]:
    """14 views: far boards over a 3x3 grid of the image and near ones, tilted both ways about both axes."""
    poses = []
    for u, tilt_x in ((150, 30), (322, -20), (490, -30)):
        for v, tilt_y in ((120, -25), (238, 20), (355, 25)):
            poses.append(board_pose(u, v, 0.8, -tilt_x, tilt_y))
    for u, tilt_x in ((200, 25), (440, -25)):
        for v, tilt_y in ((170, -20), (305, 20)):
            poses.append(board_pose(u, v, 0.42, tilt_x, tilt_y))
    poses.append(board_pose(322, 238, 0.38, 0, 30))
    return poses


N_VIEWS = len(diverse_poses())


def _distortion_difference_px(distortion: Distortion) -> float:
    """Largest pixel difference between ``distortion`` and the true lens over the central
    80 % of the image (k1..k3 trade off against each other; their effect is what counts)."""
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 17) * SIZE[0], np.linspace(0.1, 0.9, 17) * SIZE[1])
    xy = np.column_stack([(u.ravel() - CAMERA.cx) / CAMERA.fx, (v.ravel() - CAMERA.cy) / CAMERA.fy])
    difference = distort_normalized(xy, distortion) - distort_normalized(xy, LENS)
    return float(np.max(np.linalg.norm(difference * [CAMERA.fx, CAMERA.fy], axis=1)))


def assert_recovers_camera(result) -> None:
    """The truth lies within 4 reported standard deviations (a 1-in-16000 miss for a
    correct solver and covariance), and those are small: 14 views of 54 corners at
    0.1 px noise pin the focal length to ~0.15 % (about 0.85 px)."""
    for name in ("fx", "fy", "cx", "cy"):
        error = getattr(result.intrinsics, name) - getattr(CAMERA, name)
        sigma = result.std[name]
        assert sigma < 2.0, (name, sigma)
        assert abs(error) < 4 * sigma, (name, error, sigma)
    # k1..k3 trade off against each other; the lens they describe must match to
    # a fraction of a pixel where there were corners
    assert _distortion_difference_px(result.distortion) < 0.6


#: The tests feed isolated detections seconds apart, which the motion test (a view needs an
#: earlier detection within motion_window_s to confirm the target still) would all refuse:
#: it is switched off here and exercised by test_a_view_is_taken_once_the_target_is_seen_still.
ISOLATED_STILLS = {"selection.motion_window_s": 0.0}


def planar_config(tmp_path, **overrides) -> SessionConfig:
    params = {"mode": "planar", "output_dir": str(tmp_path), **ISOLATED_STILLS}
    params.update(overrides)
    return SessionConfig.from_params(params)


def known_pose_config(tmp_path, **overrides) -> SessionConfig:
    params = {"mode": "known_pose", "output_dir": str(tmp_path), **ISOLATED_STILLS}
    params.update(overrides)
    return SessionConfig.from_params(params)


#: The static camera in the motion-capture world: 1.5 m up, looking along world +y, tilted down a little.
T_CAMERA_WORLD = invert_transform(
    _transform(Rotation.from_euler("xz", [-100.0, 5.0], degrees=True).as_matrix(), [0.3, -0.2, 1.5])
)


# ============================================================================ end to end


def test_planar_session_recovers_the_camera(tmp_path):
    rng = np.random.default_rng(11)
    session = CalibrationSession(planar_config(tmp_path))
    for k, T in enumerate(diverse_poses()):
        decision = session.add_detection(detection_at(T, rng), stamp_ns=k * S)
        assert decision.accepted, decision.detail
    result = session.calibrate()
    assert_recovers_camera(result)
    assert result.rms_px == pytest.approx(NOISE_PX * np.sqrt(2), rel=0.2)  # per 2-D point
    assert session.check_gates(result) == []
    status = session.status()
    assert status["views_accepted"] == N_VIEWS and status["enough_data"]


def test_known_pose_session_recovers_camera_and_its_pose(tmp_path):
    rng = np.random.default_rng(12)
    session = CalibrationSession(known_pose_config(tmp_path))
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    for k, T_camera_target in enumerate(diverse_poses()):
        T_world_tracked = T_world_camera @ T_camera_target  # target = tracked body (no offset)
        stamp = (k + 1) * S
        # the pose before the image, the image, then the pose after it (mocap arrives late)
        assert session.add_pose(T_world_tracked, stamp - 5 * MS, "world").accepted
        decision = session.add_detection(detection_at(T_camera_target, rng), stamp)
        assert decision.pending and decision.reason == sync.WAITING_FOR_POSE
        assert session.add_pose(T_world_tracked, stamp + 5 * MS, "world").accepted
        (late,) = session.poll()
        assert late.accepted and late.stamp_ns == stamp, late.detail
        np.testing.assert_allclose(late.view.T_world_tracked, T_world_tracked, atol=1e-12)
    result = session.calibrate()
    assert_recovers_camera(result)
    # measured errors over seeds: <= 0.13 mm and 0.04 degrees; the bounds leave 4x room
    T_error = result.T_camera_world @ invert_transform(T_CAMERA_WORLD)
    assert np.linalg.norm(T_error[:3, 3]) < 0.5e-3  # metres
    assert np.degrees(Rotation.from_matrix(T_error[:3, :3]).magnitude()) < 0.15
    status = session.status()
    assert status["world_frame"] == "world"
    assert status["views_accepted"] == N_VIEWS and status["frames_pending"] == 0
    assert "pose_spread" in status["coverage"]


def test_known_pose_session_estimates_the_target_offset(tmp_path):
    # the board is glued 3 cm off the tracked body's origin and turned by 4 degrees
    rng = np.random.default_rng(25)
    T_tracked_target = _transform(
        Rotation.from_euler("zx", [4.0, -2.0], degrees=True).as_matrix(), [0.03, -0.01, 0.005]
    )
    session = CalibrationSession(known_pose_config(tmp_path, estimate_target_offset=True))
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    for k, T_camera_target in enumerate(diverse_poses()):
        T_world_tracked = T_world_camera @ T_camera_target @ invert_transform(T_tracked_target)
        stamp = (k + 1) * S
        session.add_pose(T_world_tracked, stamp - 5 * MS, "world")
        session.add_detection(detection_at(T_camera_target, rng), stamp)
        session.add_pose(T_world_tracked, stamp + 5 * MS, "world")
    assert all(d.accepted for d in session.poll())
    result = session.calibrate()
    assert_recovers_camera(result)
    # measured over seeds: <= 0.09 mm and 0.008 degrees
    offset_error = result.T_tracked_target @ invert_transform(T_tracked_target)
    assert np.linalg.norm(offset_error[:3, 3]) < 0.5e-3
    assert np.degrees(Rotation.from_matrix(offset_error[:3, :3]).magnitude()) < 0.05


def test_real_images_through_detector_and_solver(shared_data, tmp_path):
    config = planar_config(tmp_path, **{"target.square_size": 0.03})  # the OpenCV samples: 9x6, 30 mm
    session = CalibrationSession(config)
    decisions = []
    for k in range(1, 15):
        image = cv2.imread(str(shared_data / "opencv_left_right" / "left" / f"left{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
        decisions.append(session.add_image(image, k * S))
    assert all(d.accepted or d.reason == selection.DUPLICATE_VIEW for d in decisions)
    assert sum(d.accepted for d in decisions) >= 10
    result = session.calibrate()
    # reference: OpenCV 5.1 and mrcal on the same images, fx 532.8 (Bouguet 533.0)
    assert result.intrinsics.fx == pytest.approx(532.8, rel=0.005)
    assert result.intrinsics.cx == pytest.approx(341.8, abs=4.0)
    assert result.rms_px < 0.3


def test_a_view_is_taken_once_the_target_is_seen_still(tmp_path):
    """Default selection (motion_window_s 0.5 s): the first frame of each stop only shows where
    the board is, the next one (100 ms later, corners 0.1 px of noise apart) confirms it still
    and becomes the view; a board swept through the image gives none, not even its first frame.
    The camera streams at 10 fps throughout (frames without the board while it is out of sight):
    frames further apart than the window would be isolated stills (test_selection_stills)."""
    rng = np.random.default_rng(19)
    session = CalibrationSession(SessionConfig.from_params({"mode": "planar", "output_dir": str(tmp_path)}))
    empty = np.zeros((SIZE[1], SIZE[0]), np.uint8)

    def out_of_sight(start: int, end: int) -> None:
        for t in range(start, end, 100 * MS):
            assert session.add_image(empty, t).reason == NOT_DETECTED

    decisions, stamp = [], 0
    for T in diverse_poses()[:4]:
        out_of_sight(stamp + 200 * MS, stamp + 2 * S)
        stamp += 2 * S  # the board is moved, out of sight, for 2 s, then held
        decisions += [
            session.add_detection(detection_at(T, rng), stamp),
            session.add_detection(detection_at(T, rng), stamp + 100 * MS),
        ]
    assert [d.reason for d in decisions[::2]] == [selection.UNCONFIRMED_MOTION] * 4
    assert all(d.accepted for d in decisions[1::2])
    out_of_sight(stamp + 200 * MS, stamp + 2 * S)
    for k in range(5):  # 2 s later, swept through the image at 20 px per 10 fps frame
        swept = session.add_detection(
            detection_at(board_pose(200 + 20 * k, 240, 0.6, 0, 0), rng), stamp + 2 * S + k * 100 * MS
        )
        assert not swept.accepted
    rejected = session.status()["rejected"]
    assert rejected == {selection.UNCONFIRMED_MOTION: 5, selection.MOVING: 4, NOT_DETECTED: rejected[NOT_DETECTED]}
    assert session.status()["views_accepted"] == 4


# ============================================================================ pose sync in the session


def test_pending_frame_gets_interpolated_pose_when_later_pose_arrives(tmp_path):
    rng = np.random.default_rng(13)
    session = CalibrationSession(known_pose_config(tmp_path))
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    T_a = T_world_camera @ board_pose(300, 240, 0.6, 10, 5)
    T_b = T_world_camera @ board_pose(302, 240, 0.6, 10.5, 5)  # the board moves a little in 10 ms
    session.add_pose(T_a, 10 * S, "world")
    stamp = 10 * S + 4 * MS
    decision = session.add_detection(detection_at(T_CAMERA_WORLD @ T_a, rng), stamp)
    assert decision.pending
    assert session.poll() == []  # nothing decided yet
    assert session.status()["frames_pending"] == 1
    session.add_pose(T_b, 10 * S + 10 * MS, "world")
    (final,) = session.poll()
    assert final.accepted
    np.testing.assert_allclose(final.view.T_world_tracked, interpolate_transform(T_a, T_b, 0.4), atol=1e-12)
    assert session.poll() == []  # delivered once


def test_pending_frame_times_out_as_stale(tmp_path):
    rng = np.random.default_rng(14)
    session = CalibrationSession(known_pose_config(tmp_path, pending_timeout_s=1.0))
    T = invert_transform(T_CAMERA_WORLD) @ board_pose(300, 240, 0.6, 10, 5)
    session.add_pose(T, 10 * S, "world")
    assert session.add_detection(detection_at(board_pose(300, 240, 0.6, 10, 5), rng), 10 * S + 10 * MS).pending
    assert session.poll(now_ns=10 * S + 500 * MS) == []  # still within the timeout
    (final,) = session.poll(now_ns=12 * S)
    assert not final.accepted and final.reason == sync.POSE_STALE
    assert session.status()["rejected"] == {sync.POSE_STALE: 1}


def test_flush_decides_every_pending_frame(tmp_path):
    rng = np.random.default_rng(15)
    session = CalibrationSession(known_pose_config(tmp_path))
    for k, T in enumerate(diverse_poses()[:3]):
        assert session.add_detection(detection_at(T, rng), (k + 1) * S).pending  # no pose ever
    finals = session.flush()
    assert [d.reason for d in finals] == [sync.NO_POSE_YET] * 3
    assert session.status()["frames_pending"] == 0


def test_stale_pose_and_pose_gap_are_rejected(tmp_path):
    rng = np.random.default_rng(16)
    session = CalibrationSession(known_pose_config(tmp_path, pose_sync_tolerance_s=0.05))
    T = invert_transform(T_CAMERA_WORLD) @ board_pose(300, 240, 0.6, 10, 5)
    session.add_pose(T, 10 * S, "world")
    session.add_pose(T, 11 * S, "world")  # a 1 s hole in the mocap stream
    gap = session.add_detection(detection_at(board_pose(300, 240, 0.6, 10, 5), rng), 10 * S + 500 * MS)
    assert gap.status == "rejected" and gap.reason == sync.POSE_GAP


def test_no_poses_message_says_how_to_switch(tmp_path):
    rng = np.random.default_rng(17)
    session = CalibrationSession(known_pose_config(tmp_path, no_pose_warning_s=5.0))
    detection = detection_at(board_pose(300, 240, 0.6, 10, 5), rng)
    for k in range(7):
        session.add_detection(detection, k * S)
    status = session.status()
    assert status["message"] == "no poses on /target_pose for 6 s: publish the target pose or set mode: planar"
    assert status["advice"][0] == status["message"]
    json.dumps(status)  # JSON-able for the node's status topic


def test_time_going_backwards_resets_buffers_with_warning(tmp_path):
    rng = np.random.default_rng(18)
    session = CalibrationSession(known_pose_config(tmp_path))
    T = invert_transform(T_CAMERA_WORLD) @ board_pose(300, 240, 0.6, 10, 5)
    session.add_pose(T, 100 * S, "world")
    assert session.add_detection(detection_at(board_pose(300, 240, 0.6, 10, 5), rng), 100 * S + 5 * MS).pending
    decision = session.add_pose(T, 1 * S, "world")  # the bag starts over
    assert decision.accepted and "backwards" in decision.warning
    (dropped,) = session.poll()
    assert dropped.reason == "time went backwards"
    assert any("backwards" in w for w in session.status()["warnings"])
    # the images follow (2 s < 100 s): that clears the pose buffer again, so this image
    # finds no pose at all (not a stale one from t = 1.01 s)
    session.add_pose(T, 1 * S + 10 * MS, "world")
    later = session.add_detection(detection_at(board_pose(300, 240, 0.6, 10, 5), rng), 2 * S)
    assert later.pending and later.reason == sync.NO_POSE_YET
    assert sum("image time went backwards" in w for w in session.status()["warnings"]) == 1


# ============================================================================ bad inputs never raise


def test_bad_inputs_are_rejected_with_reasons_not_raised(tmp_path):
    session = CalibrationSession(known_pose_config(tmp_path))
    bad_pose = np.full((4, 4), np.nan)
    decision = session.add_pose(bad_pose, 1 * S, "world")
    assert not decision.accepted and "non-finite" in decision.reason
    assert not session.add_pose(np.eye(3), 2 * S, "world").accepted
    assert not session.add_pose(np.eye(4), "yesterday", "world").accepted

    assert session.add_image("not an image", 1 * S).reason == "bad image"
    assert session.add_image(np.zeros((0, 0), np.uint8), 1 * S).reason == "bad image"
    assert session.add_image(np.zeros((480, 640), np.float64), 1 * S).reason == "bad image"  # detector refuses float
    assert session.add_image(np.zeros((480, 640), np.uint8), -5).reason == "bad image"
    assert session.add_image(np.full((480, 640), 128, np.uint8), 2 * S).reason == "target not detected"
    assert session.add_detection(object(), 3 * S).reason == "bad detection"

    status = session.status()
    assert status["poses_rejected"] == 3 and status["poses_received"] == 3
    assert status["rejected"] == {"bad image": 4, "target not detected": 1, "bad detection": 1}
    assert status["views_accepted"] == 0
    with pytest.raises(InsufficientDataError):
        session.calibrate()


def test_planar_mode_ignores_poses(tmp_path):
    session = CalibrationSession(planar_config(tmp_path))
    decision = session.add_pose(np.eye(4), 1, "world")
    assert not decision.accepted and "planar" in decision.reason


def test_dropped_frames_are_counted(tmp_path):
    session = CalibrationSession(planar_config(tmp_path))
    session.note_dropped()
    session.note_dropped(4)
    assert session.status()["frames_dropped"] == 5


# ============================================================================ sizes, gates, threads, files


def test_resolution_change_keeps_sizes_apart_and_calibrates_the_current(tmp_path):
    rng = np.random.default_rng(19)
    session = CalibrationSession(planar_config(tmp_path))
    poses = diverse_poses()
    for k, T in enumerate(poses):
        session.add_detection(detection_at(T, rng), k * S)
    big = Intrinsics(1200.0, 1210.0, 644.0, 476.0)  # the same lens at twice the resolution
    for k, T in enumerate(poses[:6]):  # same geometry, every pixel coordinate doubled
        session.add_detection(detection_at(T, rng, camera=big, size=(1280, 960)), (100 + k) * S)
    status = session.status()
    assert status["views_by_size"] == {"640x480": N_VIEWS, "1280x960": 6}
    assert status["image_size"] == [1280, 960] and status["views_accepted"] == 6
    assert any("image size changed from 640x480 to 1280x960" in w for w in status["warnings"])

    current = session.calibrate()
    assert current.image_size == (1280, 960)
    assert any(f"not used: {N_VIEWS} views at 640x480" in w for w in session.status()["warnings"])
    old = session.calibrate(image_size=(640, 480))
    assert old.image_size == (640, 480)
    assert_recovers_camera(old)

    with pytest.raises(InsufficientDataError, match=f"{N_VIEWS} at 640x480") as refused:
        session.calibrate(image_size=(320, 240))
    # the node's Trigger cannot pass an image size: the advice must be one it can follow
    assert "pass image_size" not in str(refused.value) and "collect views at this size" in str(refused.value)


def test_gates_report_every_failure(tmp_path):
    rng = np.random.default_rng(20)
    strict = planar_config(
        tmp_path,
        **{"gates.max_rms_px": 0.01, "gates.max_rel_std_f": 1e-6, "gates.min_views": 50, "selection.max_views": 60},
    )
    session = CalibrationSession(strict)
    for k, T in enumerate(diverse_poses()[:3]):  # the left column of the image only
        session.add_detection(detection_at(T, rng), k * S)
    failed = session.check_gates(session.calibrate())
    joined = "\n".join(failed)
    for fragment in ("gates.max_rms_px", "fx uncertainty", "fy uncertainty", "gates.min_views", "gates.min_coverage"):
        assert fragment in joined
    assert len(failed) == 5


def test_images_keep_flowing_while_calibrating(tmp_path):
    rng = np.random.default_rng(21)
    session = CalibrationSession(planar_config(tmp_path, **{"selection.min_view_difference": 0.0}))
    poses = diverse_poses()
    for k, T in enumerate(poses):
        session.add_detection(detection_at(T, rng), k * S)
    extra = [detection_at(T, rng) for T in poses]
    errors = []

    def feed():
        try:
            for k, det in enumerate(extra):
                session.add_detection(det, (100 + k) * S)
                session.status()
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=feed)
    thread.start()
    result = session.calibrate()
    thread.join()
    assert errors == []
    assert_recovers_camera(result)
    assert session.status()["views_accepted"] == 2 * len(poses)  # nothing lost while solving


def test_save_and_resume(tmp_path):
    rng = np.random.default_rng(22)
    config = planar_config(tmp_path)
    session = CalibrationSession(config)
    for k, T in enumerate(diverse_poses()[:6]):
        session.add_detection(detection_at(T, rng), k * S)
    path = session.save_observations()
    assert path == (tmp_path / "observations.npz").resolve()
    with pytest.raises(ConfigurationError, match="outside output_dir"):
        session.save_observations("../elsewhere.npz")

    resumed = CalibrationSession(planar_config(tmp_path, resume=True))
    assert resumed.status()["views_accepted"] == 6
    # the restored views count as accepted: showing one again is a duplicate
    again = resumed.add_detection(detection_at(diverse_poses()[0], rng), 50 * S)
    assert again.reason == selection.DUPLICATE_VIEW
    with pytest.raises(ConfigurationError, match="different|target"):
        CalibrationSession(planar_config(tmp_path, resume=True, **{"target.cols": 7}))


def test_image_stamp_rule_repeats_rejected_a_loop_starts_afresh(tmp_path):
    """The one stamp rule the node and ``camcal calibrate`` share: a repeated or slightly
    reordered image is refused; a jump back (a bag loop) starts the stream again, and its
    first frame is taken (the CLI used to refuse it while the node took it)."""
    rng = np.random.default_rng(31)
    session = CalibrationSession(planar_config(tmp_path))
    poses = diverse_poses()
    image = np.zeros((SIZE[1], SIZE[0]), np.uint8)
    assert session.add_detection(detection_at(poses[0], rng), 10 * S).accepted
    session.find_target(image, 10 * S + 1 * MS)  # a frame without a board: the previous stamp moves on
    repeated = session.find_target(image, 10 * S + 1 * MS)
    assert repeated.reason == IMAGE_NOT_AFTER_PREVIOUS and "not after the previous" in repeated.detail
    reordered = session.find_target(image, 10 * S)  # 1 ms back: within the reorder tolerance
    assert reordered.reason == IMAGE_NOT_AFTER_PREVIOUS
    looped = session.find_target(image, 1 * S)  # 9 s back: the bag starts over
    assert looped.reason != IMAGE_NOT_AFTER_PREVIOUS
    status = session.status()
    assert status["time_jumps"] == 1
    assert status["rejected"][IMAGE_NOT_AFTER_PREVIOUS] == 2
    session.reset()
    assert session.status()["time_jumps"] == 0


def test_reset_forgets_everything(tmp_path):
    rng = np.random.default_rng(23)
    session = CalibrationSession(planar_config(tmp_path))
    session.add_detection(detection_at(diverse_poses()[0], rng), 0)
    session.reset()
    status = session.status()
    assert status["views_accepted"] == 0 and status["frames_seen"] == 0 and status["image_size"] is None


def test_solver_errors_stay_typed(tmp_path):
    rng = np.random.default_rng(24)
    session = CalibrationSession(planar_config(tmp_path))
    session.add_detection(detection_at(diverse_poses()[0], rng), 0)
    with pytest.raises(CalibrationError):
        session.calibrate()  # one view cannot determine the focal length


# ============================================================================ configuration


def test_params_file_mirrors_the_defaults():
    params = load_params_file(REPO / "config" / "camcal.yaml")
    # every parameter in one place: the session's and the node's own
    assert params == {**SessionConfig().to_params(), **node_parameter_defaults()}
    assert set(NODE_PARAMETERS).isdisjoint(SessionConfig().to_flat_params())
    config = SessionConfig.from_params(params)
    assert config == SessionConfig()
    assert load_config(REPO / "config" / "camcal.yaml") == SessionConfig()  # what `camcal calibrate --params` does
    # what camcal synth records: image and pose topics, a 9x6 chessboard of 25 mm
    assert (config.image_topic, config.pose_topic, config.mode) == ("/camera/image_raw", "/target_pose", "known_pose")
    assert (config.target.pattern, config.target.cols, config.target.rows, config.target.square_size) == (
        "chessboard",
        9,
        6,
        0.025,
    )


def test_validation_lists_every_problem_at_once():
    with pytest.raises(ConfigurationError) as info:
        SessionConfig.from_params(
            {
                "mode": "magic",
                "target": {"pattern": "charuco", "square_size": 0.0},
                "model": "plumb_bob",
                "fix": ["k4", "skew"],
                "gates": {"min_coverage": 1.5},
                "pose_sync_tolerance_s": -1,
                "queue_size": "five",
                "selection.max_motion_pz": 3,
            }
        )
    message = str(info.value)
    expected = [
        "mode: unknown mode 'magic'",
        "target.square_size: must be positive",
        "target.dictionary: ChArUco needs an ArUco dictionary",
        "target.marker_size: ChArUco needs a positive marker size",
        "fix: 'k4' is not a parameter of model plumb_bob",
        "gates.min_coverage: must be in [0, 1]",
        "pose_sync_tolerance_s: must be positive",
        "queue_size: must be an integer",
        "selection.max_motion_pz: unknown parameter; did you mean selection.max_motion_px?",
    ]
    for fragment in expected:
        assert fragment in message
    assert message.startswith(f"{len(expected)} configuration problems")


@pytest.mark.parametrize(
    "params, fragment",
    [
        ({"target.pattern": "checkerboard"}, "unknown pattern 'checkerboard'"),
        ({"model": "equidistant", "fix": "k5"}, "'k5' is not a parameter of model equidistant"),
        ({"fix": "fx"}, "needs a known value"),
        ({"target": {"pattern": "charuco", "marker_size": 0.03, "dictionary": "DICT_4X4_50"}}, "smaller than"),
        (
            {"target": {"pattern": "charuco", "marker_size": 0.018, "dictionary": "DICT_NOPE"}},
            "unknown ArUco dictionary",
        ),
        ({"mode": "planar", "estimate_target_offset": True}, "only meaningful in known_pose"),
        ({"target.square_size": 25}, "implausibly large"),
    ],
)
def test_single_problems_are_named(params, fragment):
    with pytest.raises(ConfigurationError, match=fragment):
        SessionConfig.from_params(params)


def test_nested_dotted_and_string_forms_agree():
    nested = SessionConfig.from_params(
        {"target": {"cols": 7, "rows": 5}, "fix": ["k3", "skew"], "gates": {"min_views": 4}}
    )
    dotted = SessionConfig.from_params({"target.cols": 7, "target.rows": 5, "fix": "k3, skew", "gates.min_views": 4})
    assert nested == dotted
    assert nested.fix == ("k3", "skew")
    # ROS-level parameters are not ours and are not errors
    assert (
        SessionConfig.from_params({"use_sim_time": True, "qos_overrides./camera/image_raw.depth": 3}) == SessionConfig()
    )
    assert SessionConfig.from_params({"publish_rate_hz": 2.0}, allow_unknown=["publish_rate_hz"]) == SessionConfig()
    # numpy scalars (a node computing a default) are numbers too; booleans are not
    assert SessionConfig.from_params({"queue_size": np.int64(3)}).queue_size == 3
    with pytest.raises(ConfigurationError, match="queue_size: must be an integer"):
        SessionConfig.from_params({"queue_size": True})


def test_node_parameters_in_a_params_file_are_checked_but_do_not_change_the_session():
    given = {"image_transport": "compressed", "commit_timeout_s": 2, "journal": False, "calibration_url": ""}
    assert SessionConfig.from_params(given) == SessionConfig()
    with pytest.raises(ConfigurationError) as info:
        SessionConfig.from_params(
            {"image_transport": "theora", "rectify_alpha": 2.0, "status_period_s": "often", "image_transprot": "raw"}
        )
    message = str(info.value)
    for fragment in (
        "image_transport: 'theora' is not one of raw, compressed",
        "rectify_alpha: 2.0 is out of range [0, 1]",
        "status_period_s: must be a number",
        "image_transprot: unknown parameter; did you mean image_transport?",
    ):
        assert fragment in message, fragment


def test_solver_options_reach_the_solver(tmp_path, monkeypatch):
    from camcal_ros.core import calibrate as solvers

    seen = {}

    def fake_known_poses(*args, **kwargs):
        seen.update(kwargs)
        raise InsufficientDataError("stop here")

    monkeypatch.setattr(solvers, "calibrate_known_poses", fake_known_poses)
    rng = np.random.default_rng(26)
    config = known_pose_config(
        tmp_path,
        trust_poses=False,
        robust_loss="cauchy",
        robust_scale_px=2.0,
        outlier_k_sigma=0.0,
        estimate_target_offset=True,
    )
    session = CalibrationSession(config)
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    T_camera_target = diverse_poses()[0]
    session.add_pose(T_world_camera @ T_camera_target, S - 5 * MS, "world")
    session.add_detection(detection_at(T_camera_target, rng), S)
    session.add_pose(T_world_camera @ T_camera_target, S + 5 * MS, "world")
    assert [d.accepted for d in session.poll()] == [True]
    with pytest.raises(InsufficientDataError, match="stop here"):
        session.calibrate()
    assert seen["trust_poses"] is False and seen["estimate_target_offset"] is True
    assert (seen["robust_loss"], seen["robust_scale_px"], seen["outlier_k_sigma"]) == ("cauchy", 2.0, None)
    with pytest.raises(InsufficientDataError):
        session.calibrate(outlier_k_sigma=4.0)  # the caller's options win over the config's
    assert seen["outlier_k_sigma"] == 4.0


def test_a_view_with_a_wrong_pose_is_left_out_and_named(tmp_path):
    # 14 good views; the mocap pose of one is off by 20 degrees and 6 cm (a tracking glitch)
    rng = np.random.default_rng(27)
    session = CalibrationSession(known_pose_config(tmp_path))
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    wrong = 6
    for k, T_camera_target in enumerate(diverse_poses()):
        T_world_tracked = T_world_camera @ T_camera_target
        if k == wrong:
            T_world_tracked = T_world_tracked.copy()
            T_world_tracked[:3, :3] = Rotation.from_euler("z", 20, degrees=True).as_matrix() @ T_world_tracked[:3, :3]
            T_world_tracked[:3, 3] += [0.05, -0.03, 0.02]
        stamp = (k + 1) * S
        session.add_pose(T_world_tracked, stamp - 5 * MS, "world")
        session.add_detection(detection_at(T_camera_target, rng), stamp)
        session.add_pose(T_world_tracked, stamp + 5 * MS, "world")
    assert all(d.accepted for d in session.poll())
    solved = session.solve()
    result = solved.result
    assert_recovers_camera(result)
    assert session.check_gates(result) == []
    assert len(solved.views) == len(result.per_view_rms_px)  # the views the indices refer to
    ((view, reason),) = solved.rejected_views
    # named by the pose check before solving (the solver's outlier rejection caught it before there was one)
    assert view.stamp_ns == (wrong + 1) * S and "disagrees with the other views" in reason
    # without rejection the wrong pose drags the whole solve: with the poses taken as exact the
    # same data fail the RMS gate; with their noise estimated (the default) the glitch inflates
    # that estimate to its ceiling, which fails a gate too
    dragged_solve = session.solve(check_poses=False, outlier_k_sigma=None, pose_sigma_m=None, pose_sigma_rad=None)
    dragged = dragged_solve.result
    assert dragged_solve.rejected_views == []
    assert any("RMS reprojection error" in gate for gate in session.check_gates(dragged))
    dragged = session.solve(check_poses=False, outlier_k_sigma=None).result
    assert dragged.variance_components["at_ceiling"]
    assert any("tracked-pose noise" in gate for gate in session.check_gates(dragged))


def test_direct_construction_is_validated_by_the_session(tmp_path):
    with pytest.raises(ConfigurationError, match="unknown mode"):
        CalibrationSession(SessionConfig(mode="both", output_dir=str(tmp_path)))


def test_params_file_wildcards_and_round_trip(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    queue_size: 3\n"
        "/camcal:\n  ros__parameters:\n    queue_size: 9\n    target:\n      cols: 7\n"
    )
    params = load_params_file(path)
    assert params == {"use_sim_time": True, "queue_size": 9, "target": {"cols": 7}}
    config = load_config(path, overrides={"mode": "planar"})
    assert (config.queue_size, config.target.cols, config.mode) == (9, 7, "planar")
    # "/**" applies to every node
    assert load_params_file(path, node_name="other") == {"use_sim_time": True, "queue_size": 3}
    only_camcal = tmp_path / "only.yaml"
    only_camcal.write_text("camcal:\n  ros__parameters:\n    queue_size: 2\n")
    with pytest.raises(FileFormatError, match="no parameters for node 'other'"):
        load_params_file(only_camcal, node_name="other")

    written = tmp_path / "written.yaml"
    written.write_text(format_params_file(config))
    assert load_config(written) == config


def test_a_stray_frame_of_another_size_does_not_hide_the_views(tmp_path):
    """A 2x2 frame (or another publisher's) without the target used to become the "current" size:
    status showed 0 views and calibrate() answered "pass image_size"."""
    rng = np.random.default_rng(41)
    session = CalibrationSession(planar_config(tmp_path))
    for k, T in enumerate(diverse_poses()):
        session.add_detection(detection_at(T, rng), (k + 1) * S)
    n_views = session.status()["views_accepted"]
    assert n_views >= 6
    stray = session.add_image(np.zeros((2, 2), np.uint8), 100 * S)
    assert not stray.accepted
    status = session.status()
    assert status["image_size"] == list(SIZE) and status["views_accepted"] == n_views
    assert session.calibrate().image_size == SIZE


def test_enough_data_follows_the_gates_known_before_solving(tmp_path):
    rng = np.random.default_rng(42)
    session = CalibrationSession(planar_config(tmp_path, **{"gates.min_views": 3, "gates.min_coverage": 0.0}))
    for k, T in enumerate(diverse_poses()[:3]):
        session.add_detection(detection_at(T, rng), (k + 1) * S)
    status = session.status()
    assert status["views_accepted"] == 3
    assert status["enough_data"] is True and status["message"].startswith("enough data")


def test_a_stray_pose_frame_before_any_view_does_not_lock_out_the_real_one(tmp_path):
    session = CalibrationSession(known_pose_config(tmp_path))
    assert session.add_pose(np.eye(4), 1 * S, "odom").accepted  # one stray message
    followed = session.add_pose(np.eye(4), 2 * S, "world")  # the real stream
    assert followed.accepted
    assert session.status()["world_frame"] == "world"
    assert any("changed from 'odom' to 'world'" in w for w in session.status()["warnings"])
    session.reset()
    assert session.status()["world_frame"] == ""


def test_status_names_why_poses_and_images_are_unusable(tmp_path):
    rng = np.random.default_rng(43)
    session = CalibrationSession(known_pose_config(tmp_path, no_pose_warning_s=2.0, world_frame="world"))
    for k in range(4):
        session.add_pose(np.eye(4), k * S, "odom")  # every pose in the wrong frame
        session.add_detection(detection_at(board_pose(300, 240, 0.6, 10, 5), rng), k * S + 5 * MS)
    message = session.status()["message"]
    assert message.startswith("no usable poses on /target_pose") and "'odom' is not the world frame" in message

    images = CalibrationSession(planar_config(tmp_path))
    for _ in range(3):
        images.add_image(np.zeros((480, 640), np.uint8), -1)  # a negative stamp
    message = images.status()["message"]
    assert message.startswith("no usable images on") and "3 rejected" in message and ">= 0" in message


def _moving_target(t_s: float) -> np.ndarray:
    """T_camera_target of a board waved by hand: smooth but irregular, inside the image."""
    u = 320 + 90 * np.sin(1.3 * t_s) + 25 * np.sin(4.1 * t_s)
    v = 240 + 60 * np.cos(0.7 * t_s) + 20 * np.sin(3.3 * t_s + 1)
    return board_pose(u, v, 0.8 + 0.1 * np.sin(2.1 * t_s), 10 * np.sin(0.9 * t_s), 8 * np.cos(1.1 * t_s))


@pytest.mark.parametrize("lag_s, offset_s", [(0.3, 0.0), (0.3, 0.3)], ids=["lagging", "corrected"])
def test_a_tracker_clock_offset_is_estimated_from_the_motion_and_named(tmp_path, lag_s, offset_s):
    """Poses stamped 0.3 s late (another clock): status says so and what to set; with
    pose_time_offset_s set to it, the estimate is ~0 and nothing is said."""
    rng = np.random.default_rng(44)
    session = CalibrationSession(known_pose_config(tmp_path, pose_time_offset_s=offset_s))
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    for k in range(1000):  # 10 s of a 100 Hz tracker, stamped lag_s late
        t = k * 0.01
        session.add_pose(T_world_camera @ _moving_target(t), int((t + lag_s) * S) + S, "world")
        if k % 3 == 0:  # ~33 Hz camera
            session.add_detection(detection_at(_moving_target(t), rng), int(t * S) + S)
    status = session.status()
    if offset_s == 0.0:
        assert status["pose_lag_s"] == pytest.approx(lag_s, abs=0.02)
        assert re.fullmatch(
            r"poses lag images by ~0\.(29|30|31) s: check clock sync or set pose_time_offset_s: 0\.(29|30|31)",
            status["advice"][0],
        ), status["advice"]
    else:
        assert status["pose_lag_s"] == pytest.approx(0.0, abs=0.02)
        assert not any("pose_time_offset_s" in line for line in status["advice"])


def test_two_publishers_of_different_sizes_are_named_once(tmp_path):
    rng = np.random.default_rng(45)
    session = CalibrationSession(planar_config(tmp_path))
    small = (320, 240)
    for k, T in enumerate(diverse_poses()[:8]):
        session.add_detection(detection_at(T, rng), (k + 1) * S)  # 640x480
        session.add_detection(detection_at(T, rng, size=small, camera=CAMERA_SMALL), (k + 1) * S + 10 * MS)
    warnings = session.status()["warnings"]
    named = [w for w in warnings if "alternates between" in w]
    assert len(named) == 1 and "two publishers on /camera/image_raw?" in named[0]
    assert sum("image size changed" in w for w in warnings) < 4  # not one warning per frame
