"""``camcal synth`` writes a recording whose ground truth really describes its images.

The recordings feed every end-to-end accuracy check, so the tests prove: the
ground truth is readable with the plain ``mcap`` package and has the fixed keys;
the images, the published poses and that ground truth agree to detector
accuracy; the pose noise is what the metadata says; topics and target match the
default configuration; the same seed gives the same recording.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from camcal_ros.bag.messages import image_to_array, pose_to_matrix
from camcal_ros.bag.reader import BagReader
from camcal_ros.commands import synth
from camcal_ros.core.config import SessionConfig
from camcal_ros.core.errors import ConfigurationError
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import project
from camcal_ros.core.targets import target_from_config
from camcal_ros.core.transforms import interpolate_transform, invert_transform

FIXED_KEYS = {
    "fx",
    "fy",
    "cx",
    "cy",
    "skew",
    "distortion_model",
    "D",
    "width",
    "height",
    "T_world_camera",
    "T_tracked_target",
    "pose_noise_position_m",
    "pose_noise_angle_rad",
}
DEMO = Path(__file__).resolve().parents[1] / "data" / "demo.mcap"
SMALL = ["--resolution", "320x240", "--views", "6", "--out-of-view-every", "3"]


def _synth(path: Path, *argv: str) -> int:
    parser = argparse.ArgumentParser()
    synth.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["synth", "--output", str(path), *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Small recording, no pose noise, an offset board, a skewed rational lens."""
    path = tmp_path_factory.mktemp("synth") / "exact.mcap"
    assert (
        _synth(
            path,
            *SMALL,
            "--seed",
            "4",
            "--pose-noise-mm",
            "0",
            "--pose-noise-deg",
            "0",
            "--model",
            "rational_polynomial",
            "--skew",
            "0.4",
            "--target-offset",
            "0.02,-0.01,0.03,5,-3,10",
        )
        == 0
    )
    return path


def _ground_truth_with_plain_mcap(path: Path) -> dict:
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == "camcal.ground_truth"]
    assert len(records) == 1
    return json.loads(records[0].metadata["json"])


def test_ground_truth_is_readable_with_plain_mcap_and_has_the_fixed_keys(recording):
    truth = _ground_truth_with_plain_mcap(recording)
    assert FIXED_KEYS <= set(truth)
    assert (truth["width"], truth["height"]) == (320, 240)
    assert truth["distortion_model"] == "rational_polynomial" and len(truth["D"]) == 8
    assert truth["skew"] == 0.4
    T_tracked_target = np.array(truth["T_tracked_target"])
    assert T_tracked_target.shape == (4, 4)
    np.testing.assert_allclose(T_tracked_target[:3, 3], [0.02, -0.01, 0.03])
    assert np.array(truth["T_world_camera"]).shape == (4, 4)
    assert truth["pose_noise_position_m"] == 0.0 and truth["pose_noise_angle_rad"] == 0.0
    assert BagReader(recording).ground_truth() == truth


def test_topics_and_target_are_the_default_configuration(recording):
    defaults = SessionConfig()
    reader = BagReader(recording)
    truth = reader.ground_truth()
    topics = reader.topics()
    assert {t: i.type_name for t, i in topics.items()} == {
        defaults.image_topic: "sensor_msgs/msg/Image",
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        defaults.pose_topic: "geometry_msgs/msg/PoseStamped",
    }
    assert truth["target"] == defaults.target.to_dict()
    assert topics[defaults.image_topic].message_count == truth["num_frames"]
    first = {}
    for message in reader.messages():
        first.setdefault(message.topic, message.message)
    image, info, pose = first[defaults.image_topic], first["/camera/camera_info"], first[defaults.pose_topic]
    assert (image.encoding, image.width, image.height, image.header.frame_id) == (
        "mono8",
        320,
        240,
        "camera_optical_frame",
    )
    # nominal, uncalibrated camera_info: what a driver without a calibration publishes
    assert list(info.k) == [256.0, 0.0, 159.5, 0.0, 256.0, 119.5, 0.0, 0.0, 1.0]
    assert info.distortion_model == "" and list(info.d) == []
    assert pose.header.frame_id == "world"


def _views(reader: BagReader):
    """(stamp, image, T_world_tracked interpolated from the published poses)."""
    truth = reader.ground_truth()
    poses, images = [], []
    for message in reader.messages([truth["image_topic"], truth["pose_topic"]]):
        if message.topic == truth["pose_topic"]:
            poses.append((message.log_time_ns, pose_to_matrix(message.message)))
        else:
            images.append((message.log_time_ns, image_to_array(message.message)))
    stamps = np.array([s for s, _ in poses])
    out = []
    for stamp, image in images:
        j = int(np.searchsorted(stamps, stamp))
        assert 0 < j < len(stamps), "poses must bracket every image"
        s = (stamp - stamps[j - 1]) / (stamps[j] - stamps[j - 1])
        out.append((stamp, image, interpolate_transform(poses[j - 1][1], poses[j][1], s)))
    return truth, out


def _find_corners(image: np.ndarray, target):
    """Plain OpenCV chessboard corners (ids in object-point order), or None.

    Not core.detect: this test is about the recording, and must not depend on the
    detector's speed-up gates (which miss some small boards, see its module notes).
    """
    import cv2

    found, corners = cv2.findChessboardCorners(
        image, target.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        return None
    corners = corners.reshape(-1, 2)
    grid = corners.reshape(target.rows, target.cols, 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=0), axis=2).min(), np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
    )
    half = max(2, int(0.3 * spacing))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-4)
    return cv2.cornerSubPix(
        image, corners.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), criteria
    ).reshape(-1, 2)


def test_images_poses_and_ground_truth_agree_to_detector_accuracy(recording):
    """Project the board with the ground-truth camera, camera pose, board offset and the
    *published* poses: the corners found in the images sit there (no pose noise here)."""
    truth, views = _views(BagReader(recording))
    target = target_from_config(truth["target"])
    intrinsics = Intrinsics(truth["fx"], truth["fy"], truth["cx"], truth["cy"], truth["skew"])
    distortion = Distortion(truth["distortion_model"], truth["D"])
    T_camera_world = invert_transform(np.array(truth["T_world_camera"]))
    T_tracked_target = np.array(truth["T_tracked_target"])
    dwell = [(v["dwell_start_ns"], v["dwell_end_ns"], v["in_view"]) for v in truth["key_poses"]]
    squared, checked, missed_out_of_view = [], 0, 0
    for stamp, image, T_world_tracked in views:
        in_view = [flag for start, end, flag in dwell if start <= stamp < end]
        if not in_view:
            continue  # moving between key poses
        corners = _find_corners(image, target)
        if not in_view[0]:
            missed_out_of_view += corners is None
            continue
        assert corners is not None, "a board in full view at rest must be found"
        T_camera_target = T_camera_world @ T_world_tracked @ T_tracked_target
        points = target.object_points @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
        expected = project(points, intrinsics, distortion)
        if np.linalg.norm(corners[0] - expected[0]) > np.linalg.norm(corners[0] - expected[-1]):
            corners = corners[::-1]  # OpenCV may report the grid from the other end
        squared.append(np.sum((corners - expected) ** 2, axis=1))
        checked += 1
    assert checked >= 6 * truth["dwell_frames"]
    assert missed_out_of_view >= 1, "the recording must contain frames where the board left the view"
    # detector error on s=3, blur 0.8 renders is ~0.05 px; a wrong frame or offset would be pixels
    rms = float(np.sqrt(np.mean(np.concatenate(squared))))
    assert rms < 0.1


def test_robot_holds_still_while_dwelling(recording):
    truth, views = _views(BagReader(recording))
    dwelling = {}
    for stamp, image, _ in views:
        for index, view in enumerate(truth["key_poses"]):
            if view["dwell_start_ns"] <= stamp < view["dwell_end_ns"]:
                dwelling.setdefault(index, []).append(image)
    assert len(dwelling) == len(truth["key_poses"])
    for images in dwelling.values():
        assert len(images) == truth["dwell_frames"]
        for image in images[1:]:
            np.testing.assert_array_equal(image, images[0])  # no image noise by default


def test_published_pose_error_is_the_recorded_noise(tmp_path):
    path = tmp_path / "noisy.mcap"
    assert (
        _synth(path, *SMALL, "--views", "12", "--seed", "9", "--pose-noise-mm", "0.5", "--pose-noise-deg", "0.05") == 0
    )
    reader = BagReader(path)
    truth = reader.ground_truth()
    assert truth["pose_noise_position_m"] == pytest.approx(0.5e-3)
    assert truth["pose_noise_angle_rad"] == pytest.approx(math.radians(0.05))
    poses = [(m.log_time_ns, pose_to_matrix(m.message)) for m in reader.messages([truth["pose_topic"]])]
    errors = []
    for view in truth["key_poses"]:
        T_true = np.array(view["T_world_tracked"])
        held = [T for stamp, T in poses if view["dwell_start_ns"] <= stamp < view["dwell_end_ns"]]
        assert held
        for T in held:  # the documented model: t + dt (world), R @ exp(dr) (tracked frame)
            dt = T[:3, 3] - T_true[:3, 3]
            dR = T_true[:3, :3].T @ T[:3, :3]
            np.testing.assert_allclose(dt, view["pose_error"][:3], atol=1e-9)
            angle = math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))
            assert angle == pytest.approx(np.linalg.norm(view["pose_error"][3:]), abs=1e-7)
        errors.append(view["pose_error"])
    errors = np.array(errors)
    # 1-sigma per axis as stated (loose: about 40 samples per kind)
    assert 0.5 < np.std(errors[:, :3]) / 0.5e-3 < 1.5
    assert 0.5 < np.std(errors[:, 3:]) / math.radians(0.05) < 1.5


def test_same_seed_gives_the_same_recording(tmp_path):
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path in (first, second):
        assert (
            _synth(
                path,
                "--resolution",
                "160x120",
                "--views",
                "3",
                "--seed",
                "2",
                "--pattern",
                "charuco",
                "--cols",
                "5",
                "--rows",
                "4",
                "--square-size",
                "0.04",
            )
            == 0
        )
    a, b = list(BagReader(first).messages()), list(BagReader(second).messages())
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        assert (x.topic, x.log_time_ns) == (y.topic, y.log_time_ns)
        if x.topic == "/camera/image_raw":
            np.testing.assert_array_equal(image_to_array(x.message), image_to_array(y.message))
    assert BagReader(first).ground_truth()["target"]["pattern"] == "charuco"


def test_bad_options_are_reported_before_rendering(tmp_path):
    with pytest.raises(ConfigurationError, match="--views"):
        _synth(tmp_path / "x.mcap", "--views", "1")
    with pytest.raises(ConfigurationError, match="does not exist"):
        _synth(tmp_path / "no" / "such" / "x.mcap")
    with pytest.raises(ConfigurationError, match="target-offset"):
        _synth(tmp_path / "x.mcap", "--target-offset", "1,2")
    with pytest.raises(SystemExit):
        _synth(tmp_path / "x.mcap", "--resolution", "640by480")
    assert not list(tmp_path.iterdir()), "nothing is written when the options are wrong"


def test_committed_demo_recording_is_small_and_complete():
    assert DEMO.is_file(), "data/demo.mcap is generated by `make demo-data` and committed"
    assert DEMO.stat().st_size <= 5.5e6
    truth = _ground_truth_with_plain_mcap(DEMO)
    assert FIXED_KEYS <= set(truth)
    assert truth["distortion_model"] == "plumb_bob" and truth["pose_noise_position_m"] > 0
    assert (truth["width"], truth["height"]) == (640, 480)
    defaults = SessionConfig()
    assert truth["target"] == defaults.target.to_dict()
    topics = BagReader(DEMO).topics()
    assert topics[defaults.image_topic].message_count == truth["num_frames"] >= 40
    assert topics[defaults.pose_topic].type_name == "geometry_msgs/msg/PoseStamped"


# ----------------------------------------------------------------------------- a simulated arm on /tf

TF_SMALL = ["--resolution", "320x240", "--views", "6", "--out-of-view-every", "0", "--pose-type", "tf"]


@pytest.fixture(scope="module", params=["static", "tracked"])
def arm_recording(request, tmp_path_factory):
    """A 6-joint arm on /tf at 500 Hz, exact joints, both mounts (eye-in-hand: the camera on tool0)."""
    path = tmp_path_factory.mktemp("arm") / f"{request.param}.mcap"
    assert (
        _synth(
            path,
            *TF_SMALL,
            "--camera-mount",
            request.param,
            "--seed",
            "6",
            "--tf-rate",
            "500",
            "--joint-noise-deg",
            "0",
        )
        == 0
    )
    return request.param, path


def _tf_buffer_of(reader: BagReader):
    """Every /tf and /tf_static message in a TfBuffer (as the node and `camcal calibrate` will read them)."""
    from camcal_ros.core.tf_buffer import TfBuffer

    buffer, problems = TfBuffer(history_s=3600.0, max_samples_per_edge=10**6), []
    for message in reader.messages(["/tf", "/tf_static"]):
        problems += buffer.add_tf_message(message.message, static=message.topic == "/tf_static")
    return buffer, problems


def test_arm_recording_has_the_tf_tree_of_a_6_joint_arm(arm_recording):
    mount, path = arm_recording
    reader = BagReader(path)
    topics = reader.topics()
    assert topics["/tf"].type_name == "tf2_msgs/msg/TFMessage"
    assert topics["/tf_static"].type_name == "tf2_msgs/msg/TFMessage"
    assert "durability: transient_local" in topics["/tf_static"].offered_qos_profiles
    assert "durability: volatile" in topics["/tf"].offered_qos_profiles
    truth = reader.ground_truth()
    assert truth["camera_mount"] == mount and truth["pose_type"] == "tf" and truth["tracked_frame"] == "tool0"
    buffer, problems = _tf_buffer_of(reader)
    assert problems == []
    edges = {(e.parent, e.child): e for e in buffer.edges()}
    dynamic = [k for k, e in edges.items() if not e.static]
    chain = list(zip(truth["arm_frames"][1:7], truth["arm_frames"][2:8]))
    assert sorted(dynamic) == sorted(chain) and buffer.chain("base_link", "wrist_3_link") == chain  # 6 joints
    assert len(dynamic) == 6 and all(edges[k].rate_hz == pytest.approx(500.0, rel=1e-3) for k in dynamic)
    assert {k for k, e in edges.items() if e.static} == {("world", "base_link"), ("wrist_3_link", "tool0")}
    np.testing.assert_allclose(
        buffer.lookup("world", "base_link", 0, 0.0).transform(), truth["T_world_base"], atol=1e-9
    )
    if mount == "tracked":
        assert {"T_tracked_camera", "T_camera_tracked", "T_world_target"} <= set(truth)
        assert "T_world_camera" not in truth and "T_tracked_target" not in truth
        np.testing.assert_allclose(
            np.array(truth["T_tracked_camera"]) @ np.array(truth["T_camera_tracked"]), np.eye(4), atol=1e-12
        )
    else:
        assert FIXED_KEYS <= set(truth)


def test_arm_images_show_the_tf_tree_s_pose_to_detector_accuracy(arm_recording):
    """Look up world -> tool0 from /tf at each image stamp (lerp + slerp on every joint edge), project the
    board through the ground truth of the mount: the corners found sit there. At rest the lookup is the
    key pose's forward kinematics exactly."""
    mount, path = arm_recording
    reader = BagReader(path)
    truth = reader.ground_truth()
    buffer, _ = _tf_buffer_of(reader)
    target = target_from_config(truth["target"])
    intrinsics = Intrinsics(truth["fx"], truth["fy"], truth["cx"], truth["cy"], truth["skew"])
    distortion = Distortion(truth["distortion_model"], truth["D"])
    squared, checked = [], 0
    for message in reader.messages([truth["image_topic"]]):
        stamp = message.log_time_ns
        views = [v for v in truth["key_poses"] if v["dwell_start_ns"] <= stamp < v["dwell_end_ns"]]
        if not views:
            continue
        T_world_tool = buffer.lookup("world", "tool0", stamp, tolerance_s=0.002).transform()
        np.testing.assert_allclose(T_world_tool, views[0]["T_world_tracked"], atol=1e-9)
        if mount == "static":
            T = invert_transform(np.array(truth["T_world_camera"])) @ T_world_tool @ np.array(truth["T_tracked_target"])
        else:
            T = np.array(truth["T_camera_tracked"]) @ invert_transform(T_world_tool) @ np.array(truth["T_world_target"])
        corners = _find_corners(image_to_array(message.message), target)
        assert corners is not None
        expected = project(target.object_points @ T[:3, :3].T + T[:3, 3], intrinsics, distortion)
        if np.linalg.norm(corners[0] - expected[0]) > np.linalg.norm(corners[0] - expected[-1]):
            corners = corners[::-1]
        squared.append(np.sum((corners - expected) ** 2, axis=1))
        checked += 1
    assert checked == 6 * truth["dwell_frames"]
    assert float(np.sqrt(np.mean(np.concatenate(squared)))) < 0.1  # as the PoseStamped recording above


def test_arm_joint_noise_is_what_the_ground_truth_records(tmp_path):
    """Published joints off by --joint-noise-deg per key pose; the flange error they make is recorded per key."""
    path = tmp_path / "noisy_arm.mcap"
    assert _synth(path, *TF_SMALL, "--views", "8", "--seed", "2", "--joint-noise-deg", "0.05") == 0
    reader = BagReader(path)
    truth = reader.ground_truth()
    buffer, _ = _tf_buffer_of(reader)
    for view in truth["key_poses"]:
        stamp = (view["dwell_start_ns"] + view["dwell_end_ns"]) // 2
        T_published = buffer.lookup("world", "tool0", stamp, tolerance_s=0.01).transform()
        T_true = np.array(view["T_world_tracked"])
        np.testing.assert_allclose(T_published[:3, 3] - T_true[:3, 3], view["pose_error"][:3], atol=1e-9)
    joint_errors = np.array([v["joint_error_rad"] for v in truth["key_poses"]])
    assert 0.4 < np.std(joint_errors) / math.radians(0.05) < 1.6  # 48 draws
    errors = np.array([v["pose_error"] for v in truth["key_poses"]])
    assert truth["pose_noise_position_m"] == pytest.approx(float(np.sqrt(np.mean(errors[:, :3] ** 2))))


def test_wrist_camera_with_a_pose_topic(tmp_path):
    """--camera-mount tracked with a TransformStamped pose topic: the camera rides on the tracked frame."""
    path = tmp_path / "wrist.mcap"
    assert (
        _synth(
            path,
            *SMALL,
            "--seed",
            "4",
            "--camera-mount",
            "tracked",
            "--pose-type",
            "TransformStamped",
            "--pose-noise-mm",
            "0",
            "--pose-noise-deg",
            "0",
        )
        == 0
    )
    reader = BagReader(path)
    truth = reader.ground_truth()
    assert reader.topics()[truth["pose_topic"]].type_name == "geometry_msgs/msg/TransformStamped"
    for view in truth["key_poses"]:
        if not view["in_view"]:
            continue
        T = (
            np.array(truth["T_camera_tracked"])
            @ invert_transform(np.array(view["T_world_tracked"]))
            @ np.array(truth["T_world_target"])
        )
        np.testing.assert_allclose(T, view["T_camera_target"], atol=1e-9)  # the eye-in-hand chain holds
    _, views = _views(reader)  # the published poses bracket every image
    assert views and all(image.shape == (240, 320) for _, image, _ in views)


def test_a_yuyv_camera_calibrates_as_its_mono8_twin(tmp_path):
    """The same scene recorded as mono8 and as YUYV (luma = the mono8 image): `camcal calibrate` decodes the
    YUYV frames to the same grey images, so the calibrations are identical."""
    from camcal_ros.cli import main

    results = {}
    for encoding in ("mono8", "yuv422_yuy2"):
        path = tmp_path / f"{encoding}.mcap"
        assert _synth(path, "--resolution", "320x240", "--views", "16", "--seed", "8", "--encoding", encoding) == 0
        report = tmp_path / f"{encoding}.json"
        assert (
            main(["calibrate", str(path), "--output", str(tmp_path / f"{encoding}.yaml"), "--report", str(report)]) == 0
        )
        results[encoding] = json.loads(report.read_text())
    mono, yuyv = results["mono8"], results["yuv422_yuy2"]
    assert BagReader(tmp_path / "yuv422_yuy2.mcap").topics()["/camera/image_raw"].message_count > 0
    assert mono["intrinsics"] == yuyv["intrinsics"] and mono["rms_px"] == yuyv["rms_px"]


def test_robot_options_are_checked_before_rendering(tmp_path):
    with pytest.raises(ConfigurationError, match="tf-rate"):
        _synth(tmp_path / "x.mcap", "--pose-type", "tf", "--tf-rate", "5")
    with pytest.raises(ConfigurationError, match="board is fixed"):
        _synth(tmp_path / "x.mcap", "--camera-mount", "tracked", "--target-offset", "0.1,0,0")
    with pytest.raises(ConfigurationError, match="even image width"):
        _synth(tmp_path / "x.mcap", "--encoding", "nv12", "--resolution", "321x240")
    assert not list(tmp_path.iterdir())
