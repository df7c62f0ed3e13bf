"""Coverage advice for a wrist camera (``camera_mount: tracked``): move the camera, not the board.

The same views (board in the camera frame) give the same progress in both
mounts; only who is told to move changes. Through :func:`compute_coverage`
and a tracked-mount session's ``status()["advice"]``.
"""

from __future__ import annotations

import numpy as np
from test_coverage import SIZE, board_view, coverage_of, left_only_views
from test_session import MS, S, detection_at, diverse_poses

from camcal_ros.core.config import SessionConfig
from camcal_ros.core.coverage import CoverageGoals, compute_coverage
from camcal_ros.core.session import CalibrationSession
from camcal_ros.core.transforms import invert_transform

CAMERA_MOVES = CoverageGoals(camera_moves=True)
#: verbs a person holding a board would follow; a wrist camera's advice must not use them
BOARD_VERBS = ("move the board", "tilt the board", "show the board", "rotate the tracked target", "cover the ")


def _assert_camera_advice(advice) -> None:
    assert advice, "expected advice"
    for text in advice:
        assert not any(verb in text for verb in BOARD_VERBS), text


def test_each_shortfall_tells_the_wrist_camera_what_to_do():
    narrow = [board_view(320, 240, 1.2, tx, 0) for tx in (-3, 3)]  # far, untilted, centred, little rotation
    for views in (left_only_views(), narrow):
        board = coverage_of(views, poses=True)
        camera = coverage_of(views, poses=True, goals=CAMERA_MOVES)
        assert camera.progress == board.progress  # the same measurement, whoever moves
        assert len(camera.advice) == len(board.advice)
        _assert_camera_advice(camera.advice)
    camera = coverage_of(narrow, poses=True, goals=CAMERA_MOVES)
    assert any(a.startswith("move the camera closer to the board") for a in camera.advice)
    assert sum(a.startswith("tilt the camera more") for a in camera.advice) == 2
    assert any(a.startswith("rotate the camera (the tracked frame) more") for a in camera.advice)
    left = coverage_of(left_only_views(), goals=CAMERA_MOVES)
    assert "aim the camera so the board covers the right third of the image" in left.advice
    assert compute_coverage(SIZE, [], [], None, CAMERA_MOVES).advice == ("point the camera at the whole target",)


def test_a_tracked_mount_session_advises_moving_the_camera(tmp_path):
    rng = np.random.default_rng(51)
    params = {"mode": "known_pose", "camera_mount": "tracked", "output_dir": str(tmp_path)}
    params["selection.motion_window_s"] = 0.0
    session = CalibrationSession(SessionConfig.from_params(params))
    T_world_target = np.eye(4)
    for k, T_camera_target in enumerate(diverse_poses()[:2]):  # two views: every axis short
        T_world_tracked = T_world_target @ invert_transform(T_camera_target)  # camera = tracked frame
        stamp = (k + 1) * S
        session.add_pose(T_world_tracked, stamp - 5 * MS, "world")
        session.add_pose(T_world_tracked, stamp + 5 * MS, "world")
        assert session.add_detection(detection_at(T_camera_target, rng), stamp).accepted
    advice = [a for a in session.status()["advice"] if not a.startswith("collect ")]
    _assert_camera_advice(advice)
