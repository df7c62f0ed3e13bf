"""Isolated stills: frames further apart than ``selection.motion_window_s`` need no stillness rule.

With the default ``motion_window_s`` (0.5 s) a frame is a view only once a
detection less than the window older confirms the target still; a source of
stills (a folder of images converted to a recording, a stop-and-shoot robot)
never has one. A frame whose previous *frame* is older than the window is an
isolated still (``core/selection.py``): taken, unless in known-pose mode the
poses in the 0.1 s before it show the tracked frame moving. Tested through the
session with exact synthetic detections and through ``camcal calibrate`` on
``camcal synth`` recordings at 1 frame per second.
"""

from __future__ import annotations

import json

import numpy as np
from test_cli_calibrate_bag import run_cli
from test_session import MS, T_CAMERA_WORLD, S, detection_at, diverse_poses

from camcal_ros.core.config import SessionConfig
from camcal_ros.core.selection import MOVING, UNCONFIRMED_MOTION
from camcal_ros.core.session import CalibrationSession
from camcal_ros.core.transforms import invert_transform


def _session(tmp_path, mode: str) -> CalibrationSession:
    # the shipped selection defaults (motion_window_s 0.5 s): nothing switched off
    return CalibrationSession(SessionConfig.from_params({"mode": mode, "output_dir": str(tmp_path)}))


def test_one_pose_per_still_one_second_apart_calibrates_with_the_defaults(tmp_path):
    """A folder of images with one robot pose each, converted to a recording: pose stamp = image stamp."""
    rng = np.random.default_rng(41)
    session = _session(tmp_path, "known_pose")
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    decisions = []
    for k, T_camera_target in enumerate(diverse_poses()):
        stamp = (k + 1) * S
        session.add_pose(T_world_camera @ T_camera_target, stamp, "world")
        decisions.append(session.add_detection(detection_at(T_camera_target, rng), stamp))
    decisions += session.flush()
    # the first frame of a stream has no earlier frame: no evidence of stills yet
    assert decisions[0].reason == UNCONFIRMED_MOTION
    assert all(d.accepted for d in decisions[1:]), [(d.reason, d.detail) for d in decisions if not d.accepted]
    solved = session.solve()
    assert solved.result.success and session.check_gates(solved.result) == []


def test_a_slow_camera_on_a_moving_arm_is_caught_by_the_poses(tmp_path):
    """Frames 1 s apart, poses at 50 Hz with the tracked frame moving 20 mm/s: every frame is 'moving'."""
    rng = np.random.default_rng(42)
    session = _session(tmp_path, "known_pose")
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    decisions = []
    for k, T_camera_target in enumerate(diverse_poses()[:6]):
        stamp = (k + 1) * S
        for j in range(-10, 3):  # 20 ms apart around the image, 0.4 mm per step
            T = T_world_camera @ T_camera_target
            T = T.copy()
            T[:3, 3] += [0.0004 * j, 0.0, 0.0]
            session.add_pose(T, stamp + j * 20 * MS, "world")
        decisions.append(session.add_detection(detection_at(T_camera_target, rng), stamp))
    decisions += session.poll()
    final = [d for d in decisions if not d.pending]
    moving = [d for d in final if d.reason == MOVING]
    assert len(moving) == len(final) - 1 and not any(d.accepted for d in final), [(d.reason, d.detail) for d in final]
    assert "the tracked frame moved 2.0 mm" in moving[0].detail


def test_planar_stills_one_second_apart_are_taken_and_video_still_needs_two_frames(tmp_path):
    rng = np.random.default_rng(43)
    stills = _session(tmp_path / "stills", "planar")
    decisions = [stills.add_detection(detection_at(T, rng), (k + 1) * S) for k, T in enumerate(diverse_poses())]
    assert decisions[0].reason == UNCONFIRMED_MOTION and all(d.accepted for d in decisions[1:])
    # 10 frames per second: the frame after the target came into view is the reference, as before
    video = _session(tmp_path / "video", "planar")
    T = diverse_poses()[0]
    video.add_detection(detection_at(T, rng), 10 * S)  # the stream's first frame
    first = video.add_detection(detection_at(diverse_poses()[1], rng), 10 * S + 100 * MS)  # target jumped
    assert not first.accepted and first.reason == MOVING


def test_camcal_calibrate_takes_one_frame_per_second_stills_and_rejects_the_moving_frames(tmp_path):
    """synth at 1 fps: each key pose held for one frame; with --motion-frames 1 a frame while moving between."""
    results = {}
    for motion_frames in ("0", "1"):
        recording = tmp_path / f"stills_{motion_frames}.mcap"
        code, _, err = run_cli(
            "synth", "--output", recording, "--views", "16", "--seed", "3", "--fps", "1", "--dwell-frames", "1",
            "--motion-frames", motion_frames, "--supersample", "2",
        )  # fmt: skip
        assert code == 0, err
        report_path = tmp_path / f"report_{motion_frames}.json"
        code, _, err = run_cli(
            "calibrate", recording, "-o", tmp_path / f"c{motion_frames}.yaml", "--report", report_path
        )
        assert code == 0, err
        results[motion_frames] = json.loads(report_path.read_text())
    stills, moving = results["0"], results["1"]
    # every still with the whole board in view but the stream's first frame becomes a view
    truth_in_view = 16
    assert len(stills["views"]["observations"]) >= truth_in_view - 2, stills["views"]["frames_rejected"]
    # the frames taken while the arm moves are rejected by the poses, and cost no still
    assert moving["views"]["frames_rejected"].get(MOVING, 0) >= 12, moving["views"]["frames_rejected"]
    assert len(moving["views"]["observations"]) == len(stills["views"]["observations"])
