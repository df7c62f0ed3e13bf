"""Pose checks where poses enter a session: ``camcal calibrate BAG`` on recordings with the usual mistakes.

One ``camcal synth`` recording (PoseStamped, static camera, 16 key poses,
640x480, the default 0.2 mm / 0.02 deg pose noise) is rewritten with one
mistake each, as a robot driver would publish it: poses inverted
(flange -> base), quaternions written w-first, translations in millimetres;
the wrong mount is the unchanged recording calibrated as eye-in-hand. Each must
stop the calibration with the fix named instead of a solver "not converged" or
a quiet success at tens of pixels. Two poses rotated by 3 degrees must be named
(by image stamp) and left out, and the calibration still succeed. A recording
rendered with a board 3 % larger than configured must give the square-size
warning with the measured size within its reported sigma of the truth.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_cli_calibrate_bag import run_cli

from camcal_ros.bag.messages import field as get
from camcal_ros.bag.messages import pose_stamped_message, pose_to_matrix, stamp_to_ns
from camcal_ros.bag.reader import BagReader
from camcal_ros.bag.writer import BagWriter
from camcal_ros.commands.calibrate_bag import default_params_path
from camcal_ros.core.transforms import invert_transform, matrix_to_quaternion, quaternion_to_matrix

SQUARE = 0.025
SYNTH = ["--views", "16", "--seed", "11", "--resolution", "640x480", "--square-size", str(SQUARE)]
POSE_TOPIC = "/target_pose"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pose_checks") / "arm.mcap"
    code, _, err = run_cli("synth", "--output", path, *SYNTH)
    assert code == 0, err
    return path


def rewrite_poses(source: Path, target: Path, change) -> None:
    """Copy ``source`` to ``target`` with every pose ``T`` (4x4, stamp ns) replaced by ``change(T, stamp_ns)``."""
    reader = BagReader(source)
    topics = reader.topics()
    poses = [
        (stamp_to_ns(get(get(m.message, "header"), "stamp")), get(get(m.message, "header"), "frame_id"), m.message)
        for m in reader.messages([POSE_TOPIC])
    ]
    raw = BagReader(source, decoder="raw")
    with BagWriter(target) as bag:
        for name, info in topics.items():
            bag.add_topic(name, info.type_name)
        for name, data in reader.metadata():
            bag.add_metadata(name, data)
        k = 0
        for m in raw.messages():
            if m.topic == POSE_TOPIC:
                stamp, frame, message = poses[k]
                k += 1
                changed = change(pose_to_matrix(message), stamp)
                bag.write(POSE_TOPIC, pose_stamped_message(changed, stamp, frame), log_time_ns=m.log_time_ns)
            else:
                bag.write(m.topic, m.message, log_time_ns=m.log_time_ns)


def _w_first(T: np.ndarray, _stamp: int) -> np.ndarray:
    """A driver that puts (w, x, y, z) into the (x, y, z, w) fields."""
    x, y, z, w = matrix_to_quaternion(T[:3, :3])
    out = T.copy()
    out[:3, :3] = quaternion_to_matrix(np.array([w, x, y, z]))
    return out


def _millimetres(T: np.ndarray, _stamp: int) -> np.ndarray:
    out = T.copy()
    out[:3, 3] *= 1000.0
    return out


def _calibrate(recording: Path, tmp_path: Path, *extra) -> tuple[int, str, str]:
    return run_cli(
        "calibrate",
        recording,
        "--mode",
        "known_pose",
        "-o",
        tmp_path / "c.yaml",
        "--report",
        tmp_path / "r.json",
        *extra,
    )


@pytest.mark.parametrize(
    ("mistake", "extra", "expected"),
    [
        (lambda T, s: invert_transform(T), (), "the poses look like flange→base: invert them"),
        (_w_first, (), "the quaternions look like w x y z read as x y z w"),
        (_millimetres, (), "the translations look like millimetres"),
        (None, ("--camera-mount", "tracked"), "set camera_mount: static"),
    ],
    ids=["inverted", "w_first", "millimetres", "wrong_mount"],
)
def test_each_pose_convention_mistake_fails_with_its_fix(recording, tmp_path, mistake, extra, expected):
    bag = recording
    if mistake is not None:
        bag = tmp_path / "mistake.mcap"
        rewrite_poses(recording, bag, mistake)
    code, stdout, err = _calibrate(bag, tmp_path, *extra)
    assert code != 0
    assert "do not fit the images, so nothing was solved" in err, err
    assert expected in err, err
    assert "not converged" not in err
    assert not (tmp_path / "c.yaml").exists()


def test_the_unchanged_recording_passes_the_check(recording, tmp_path):
    code, stdout, err = _calibrate(recording, tmp_path)
    assert code == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    assert "Pose check" not in report.get("message", ""), report.get("message")
    assert not any("square_size" in a for a in report["model_diagnostics"].get("advice", []))
    assert "far above the tracker's spec" not in stdout + err


def test_two_corrupted_poses_are_named_and_left_out(recording, tmp_path):
    truth = BagReader(recording).ground_truth()
    keys = [k for k in truth["key_poses"] if k["in_view"]]
    corrupted = [keys[3], keys[9]]
    intervals = [(k["dwell_start_ns"], k["dwell_end_ns"]) for k in corrupted]
    R_error = Rotation.from_rotvec(np.radians([2.0, -2.0, 1.0])).as_matrix()  # 3 deg

    def corrupt(T: np.ndarray, stamp: int) -> np.ndarray:
        if not any(start - 10**8 <= stamp <= end + 10**8 for start, end in intervals):
            return T
        out = T.copy()
        out[:3, :3] = T[:3, :3] @ R_error
        return out

    bag = tmp_path / "corrupt.mcap"
    rewrite_poses(recording, bag, corrupt)
    code, stdout, err = _calibrate(bag, tmp_path)
    assert code == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    left_out = [v for v in report["views"]["left_out_by_solver"] if "disagrees with the other views" in v["reason"]]
    stamps = sorted(v["stamp_ns"] for v in left_out)
    assert stamps, report["views"]["left_out_by_solver"]
    # every view named lies in a corrupted dwell, and both corrupted dwells are named
    for stamp in stamps:
        assert any(start <= stamp <= end for start, end in intervals), (stamp, intervals)
    for start, end in intervals:
        assert any(start <= stamp <= end for stamp in stamps), (start, end, stamps)
    assert "disagrees with the other views" in stdout + err


def test_a_board_three_percent_larger_is_measured_and_reported(tmp_path_factory, tmp_path):
    """Rendered with 25.75 mm squares, calibrated with the shipped params' 25 mm (target.square_size)."""
    larger = SQUARE * 1.03
    path = tmp_path_factory.mktemp("larger") / "larger.mcap"
    code, _, err = run_cli("synth", "--output", path, *SYNTH[:-2], "--square-size", str(larger))
    assert code == 0, err
    code, stdout, err = _calibrate(path, tmp_path)
    text = stdout + err
    assert f"the board measures 3.0 % larger than target.square_size ({SQUARE:.4f} m)" in text, text
    match = re.search(r"measured ([0-9.]+) ± ([0-9.]+) m", text)
    assert match, text
    measured, sigma = float(match.group(1)), float(match.group(2))
    # the estimate within 3 of its sigma of the truth (sigma printed to 0.01 mm: that rounding added)
    assert abs(measured - larger) <= 3 * sigma + 1e-5, (measured, sigma)
    if code == 0:  # the gates may also refuse it; the warning is in the report when written
        report = json.loads((tmp_path / "r.json").read_text())
        assert any("target.square_size" in a for a in report["model_diagnostics"]["advice"])
    # pose_noise auto absorbs the 3 % as millimetres of "tracker noise": far above the 1 mm spec
    assert "far above the tracker's spec" in text, text
    # with a tracker spec of 10 mm that much noise is no surprise: no warning
    params = tmp_path / "params.yaml"
    shipped = Path(default_params_path()).read_text()
    params.write_text(shipped.replace("pose_noise_expected_m: 0.001", "pose_noise_expected_m: 0.01"))
    code, stdout, err = _calibrate(path, tmp_path, "--params", params)
    assert "far above the tracker's spec" not in stdout + err
    assert "the board measures 3.0 % larger" in stdout + err


def test_pose_noise_expected_refuses_millimetres_typed_as_metres():
    from camcal_ros.core.config import SessionConfig
    from camcal_ros.core.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="pose_noise_expected_m: must be in"):
        SessionConfig.from_params({"pose_noise_expected_m": 1.0})
    assert SessionConfig.from_params({"pose_noise_expected_deg": 0.0}).pose_noise_expected_deg == 0.0


def test_a_tf_lookup_the_wrong_way_round_names_the_frames_to_swap(tmp_path):
    """pose_type tf with world_frame and tracked_frame swapped: the poses come out inverted."""
    recording = tmp_path / "arm.mcap"
    code, _, err = run_cli(
        "synth", "--output", recording, "--pose-type", "tf", "--views", "16", "--seed", "1", "--resolution", "320x240"
    )
    assert code == 0, err
    code, _, err = run_cli(
        "calibrate", recording, "--pose-type", "tf", "--world-frame", "tool0", "--tracked-frame", "world",
        "-o", tmp_path / "c.yaml",
    )  # fmt: skip
    assert code != 0 and "do not fit the images, so nothing was solved" in err, err
    assert "On /tf (tool0 -> world): the lookup runs the wrong way: swap world_frame and tracked_frame" in err
