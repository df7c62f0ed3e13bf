"""The calibration node end to end, over real Fast DDS on loopback.

A publisher node plays synthetic frames (rendered through a known camera) and
tracked poses; a client calls the node's services; the tests compare what
comes back on ``~/camera_info``, ``~/extrinsic`` and ``/tf_static`` with the
ground truth, within the uncertainty the node itself reports.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

import cv2  # noqa: E402
import scene  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402
from sensor_msgs.srv import SetCameraInfo  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.core import session as core_session  # noqa: E402
from camcal_ros.core.camera_yaml import CameraCalibration, read_camera_yaml, write_camera_yaml  # noqa: E402
from camcal_ros.core.errors import ConfigurationError, InsufficientDataError  # noqa: E402
from camcal_ros.core.intrinsics import Distortion, Intrinsics  # noqa: E402
from camcal_ros.core.observations import ObservationSet  # noqa: E402
from camcal_ros.core.projection import project, undistort_points  # noqa: E402
from camcal_ros.core.session import IMAGE_NOT_AFTER_PREVIOUS  # noqa: E402
from camcal_ros.core.transforms import invert_transform, matrix_to_quaternion  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS, STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import tf_message_type  # noqa: E402

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
REPO_ROOT = Path(__file__).resolve().parents[2]

# Errors must lie within this many of the node's reported standard deviations
# (two-sided 4 sigma: about 1 in 16 000 for Gaussian errors), plus a small
# floor for what the noise model does not contain: rendering and detector bias
# (corner error after cornerSubPix on rendered boards is 0.02-0.03 px).
N_SIGMA = 4.0


@pytest.fixture(scope="module")
def frames_identity():
    return scene.make_frames()


@pytest.fixture(scope="module")
def frames_offset():
    return scene.make_frames(T_tracked_target=scene.T_TRACKED_TARGET_OFFSET)


def _make_node(ros, tmp_path: Path, **params) -> CalibrationNode:
    # isolated stills 1 s apart: the stillness check (selection.motion_window_s) is off
    defaults = {"output_dir": str(tmp_path / "out"), "selection.motion_window_s": 0.0}
    defaults.update(params)
    overrides = [Parameter(name, value=value) for name, value in defaults.items()]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


class Player:
    """Publishes frames and tracked poses with increasing stamps, as a camera and mocap would."""

    def __init__(
        self,
        ros,
        image_topic: str,
        pose_topic: str = "",
        pose_type=PoseStamped,
        compressed: bool = False,
        frame_id: str = "cam_optical_hdr",
    ) -> None:
        self.node = ros.node("player")
        self.compressed = compressed
        image_type = CompressedImage if compressed else Image
        topic = image_topic + "/compressed" if compressed else image_topic
        self.image_pub = self.node.create_publisher(image_type, topic, RELIABLE)
        self.pose_pub = self.node.create_publisher(pose_type, pose_topic, RELIABLE) if pose_topic else None
        self.pose_type = pose_type
        self.frame_id = frame_id
        self.stamp_ns = 1_000 * 10**9
        ros_harness.wait_for(lambda: self.image_pub.get_subscription_count() > 0, what=f"a subscriber on {topic}")
        if self.pose_pub is not None:
            ros_harness.wait_for(
                lambda: self.pose_pub.get_subscription_count() > 0, what=f"a subscriber on {pose_topic}"
            )

    def next_stamp(self) -> int:
        # 1 s apart: far beyond selection.motion_window_s, so no frame counts as "moving"
        self.stamp_ns += 10**9
        return self.stamp_ns

    def image(self, image: np.ndarray, stamp_ns: int):
        stamp = conv.ns_to_stamp(stamp_ns)
        if self.compressed:
            ok, png = cv2.imencode(".png", image)
            assert ok
            msg = CompressedImage(format="png", data=png.tobytes())
            msg.header.stamp, msg.header.frame_id = stamp, self.frame_id
        else:
            msg = conv.numpy_to_image(image, "mono8", self.frame_id, stamp)
        self.image_pub.publish(msg)

    def pose(self, T_world_tracked: np.ndarray, stamp_ns: int, frame: str = "world"):
        if self.pose_type is TransformStamped:
            msg = conv.matrix_to_transform_stamped(T_world_tracked, frame, "board_body", conv.ns_to_stamp(stamp_ns))
        else:
            msg = PoseStamped()
            msg.header.frame_id, msg.header.stamp = frame, conv.ns_to_stamp(stamp_ns)
            p, q = msg.pose.position, msg.pose.orientation
            p.x, p.y, p.z = (float(v) for v in T_world_tracked[:3, 3])
            q.x, q.y, q.z, q.w = (float(v) for v in matrix_to_quaternion(T_world_tracked[:3, :3]))
        self.pose_pub.publish(msg)

    def play(self, frames, node: CalibrationNode, min_views: int, rounds: int = 3) -> dict:
        """Play every frame (poses 10 ms either side) until ``min_views`` are accepted."""
        for _ in range(rounds):
            seen = node.status()["session"]["frames_seen"]
            for frame in frames:
                stamp = self.next_stamp()
                if self.pose_pub is not None:
                    self.pose(frame.T_world_tracked, stamp - 10_000_000)
                self.image(frame.image, stamp)
                if self.pose_pub is not None:
                    self.pose(frame.T_world_tracked, stamp + 10_000_000)
                threading.Event().wait(0.05)  # 20 Hz, a camera's pace
            # Best-effort images may be lost on the wire: wait until every frame
            # arrived or nothing has changed for a second, with the queue empty.
            _wait_quiet(node, seen + len(frames))
            status = node.status()
            if status["session"]["views_accepted"] >= min_views:
                return status
        pytest.fail(f"only {node.status()['session']['views_accepted']} views accepted: {node.status()}")


def _wait_quiet(node: CalibrationNode, expected_frames: int, quiet_s: float = 1.0) -> None:
    import time

    last_seen, last_change = -1, time.monotonic()

    def settled() -> bool:
        nonlocal last_seen, last_change
        status = node.status()
        seen = status["session"]["frames_seen"]
        if seen != last_seen:
            last_seen, last_change = seen, time.monotonic()
        idle = status["queued_frames"] == 0 and status["session"]["frames_pending"] == 0
        return idle and (seen >= expected_frames or time.monotonic() - last_change > quiet_s)

    ros_harness.wait_for(settled, timeout_s=60.0, what="the node to process the frames")


def _client(ros, name: str):
    node = ros.node(f"client_{name.strip('/').replace('/', '_')}")
    return node.create_client(Trigger, name)


def _latched(ros, msg_type, topic: str, qos=LATCHED_QOS, count: int = 1):
    """A late joiner: subscribe now and wait for the latched message(s)."""
    collector = ros_harness.MessageCollector()
    ros.node(f"late_{topic.strip('/').replace('/', '_')}").create_subscription(msg_type, topic, collector, qos)
    collector.wait(count, what=f"latched {topic}")
    return collector


def _std(status: dict, name: str) -> float:
    return status["calibration"]["std"][name]


def _check_intrinsics(camera_info: CameraInfo, status: dict) -> None:
    truth = scene.INTRINSICS
    K = np.reshape(camera_info.k, (3, 3))
    for name, value in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        sigma = _std(status, name)
        expected = getattr(truth, name)
        assert abs(value - expected) <= N_SIGMA * sigma + 5e-4 * expected, (name, value, expected, sigma)
    # The lens as a whole: pixels through the true model back out through the
    # estimated one land where they started, over the central 80 % of the image
    # (coefficients trade off against each other; the mapping is what matters).
    # Allowed: the principal point's uncertainty, which shifts every pixel, plus
    # 0.2 px for the distortion's (largest at the image corners).
    width, height = scene.IMAGE_SIZE
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 12) * width, np.linspace(0.1, 0.9, 9) * height)
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    xy = undistort_points(uv, truth, scene.DISTORTION)
    estimated = Intrinsics.from_K(K)
    uv_back = project(
        np.column_stack([xy, np.ones(len(xy))]),
        estimated,
        Distortion(camera_info.distortion_model, tuple(camera_info.d)),
    )
    allowed = N_SIGMA * math.hypot(_std(status, "cx"), _std(status, "cy")) + 0.2
    assert np.max(np.linalg.norm(uv_back - uv, axis=1)) < allowed


def _rotation_angle(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


# ----------------------------------------------------------------------------- end to end


def test_known_pose_calibration_publishes_camera_info_extrinsic_and_tf(ros, tmp_path, frames_offset):
    node = _make_node(
        ros,
        tmp_path,
        mode="known_pose",
        image_topic="/kp/image_raw",
        pose_topic="/kp/board_pose",
        pose_type="TransformStamped",
        estimate_target_offset=True,
        optical_frame="kp_optical",
    )
    player = Player(ros, "/kp/image_raw", "/kp/board_pose", pose_type=TransformStamped)
    player.play(frames_offset, node, min_views=12)

    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0)

    assert response.success, response.message
    assert "\n" not in response.message
    for word in ("RMS", "fx", "fy", "cx", "cy", "±", "views used"):
        assert word in response.message
    status = node.status()

    # late joiners get the latched results
    camera_info = _latched(ros, CameraInfo, "/camcal/camera_info").last
    assert camera_info.header.frame_id == "kp_optical"
    assert (camera_info.width, camera_info.height) == scene.IMAGE_SIZE
    assert camera_info.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(np.reshape(camera_info.r, (3, 3)), np.eye(3))
    _check_intrinsics(camera_info, status)

    extrinsic = _latched(ros, TransformStamped, "/camcal/extrinsic").last
    assert (extrinsic.header.frame_id, extrinsic.child_frame_id) == ("world", "kp_optical")
    T_camera_world = invert_transform(conv.transform_to_matrix(extrinsic))
    t_error = T_camera_world[:3, 3] - scene.T_CAMERA_WORLD[:3, 3]
    for axis, error in zip("xyz", t_error):
        assert abs(error) <= N_SIGMA * _std(status, f"T_camera_world.t{axis}") + 5e-4, (axis, error)
    sigma_rotation = math.sqrt(sum(_std(status, f"T_camera_world.r{a}") ** 2 for a in "xyz"))
    angle = _rotation_angle(T_camera_world[:3, :3] @ scene.T_CAMERA_WORLD[:3, :3].T)
    assert angle <= N_SIGMA * sigma_rotation + math.radians(0.02)

    TFMessage = tf_message_type()
    if TFMessage is not None:
        tf = _latched(ros, TFMessage, "/tf_static", qos=STATIC_TF_QOS).last
        by_child = {t.child_frame_id: t for t in tf.transforms}
        assert set(by_child) == {"kp_optical", "calibration_target"}
        np.testing.assert_allclose(
            conv.transform_to_matrix(by_child["kp_optical"]), conv.transform_to_matrix(extrinsic), atol=1e-12
        )
        offset = by_child["calibration_target"]
        assert offset.header.frame_id == "board_body"  # the poses' child_frame_id
        T_tracked_target = conv.transform_to_matrix(offset)
        # the offset is estimated from 14 views: within 1 mm and 0.1 deg of the truth
        np.testing.assert_allclose(T_tracked_target[:3, 3], scene.T_TRACKED_TARGET_OFFSET[:3, 3], atol=1e-3)
        angle = _rotation_angle(T_tracked_target[:3, :3] @ scene.T_TRACKED_TARGET_OFFSET[:3, :3].T)
        assert angle < math.radians(0.1)

    coverage = _latched(ros, Image, "/camcal/coverage").last
    assert coverage.encoding == "rgb8" and (coverage.width, coverage.height) == (120, 90)  # 1/4 scale
    assert coverage.header.frame_id == "kp_optical"

    # save: YAML equal to what is published, JSON report, observations
    saved = ros.call(_client(ros, "/camcal/save"), Trigger.Request())
    assert saved.success, saved.message
    out = tmp_path / "out"
    calibration = read_camera_yaml(out / "camera.yaml")
    np.testing.assert_array_equal(calibration.K, np.reshape(camera_info.k, (3, 3)))
    np.testing.assert_array_equal(calibration.P, np.reshape(camera_info.p, (3, 4)))
    assert calibration.distortion.coefficients == tuple(camera_info.d)
    report = json.loads((out / "report.json").read_text())
    assert report["rms_px"] == pytest.approx(status["calibration"]["rms_px"])
    assert len(ObservationSet.load(out / "observations.npz")) == status["session"]["views_accepted"]


def test_planar_calibration_from_compressed_images(ros, tmp_path, frames_identity):
    node = _make_node(ros, tmp_path, mode="planar", image_topic="/pl/image_raw", image_transport="compressed")
    player = Player(ros, "/pl/image_raw", compressed=True)
    player.play(frames_identity, node, min_views=12)

    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0)

    assert response.success, response.message
    camera_info = _latched(ros, CameraInfo, "/camcal/camera_info").last
    assert camera_info.header.frame_id == "cam_optical_hdr"  # optical_frame empty: the images' frame
    _check_intrinsics(camera_info, node.status())
    assert node.status()["calibration"]["source"] == "calibrate"
    assert node.status()["calibration"]["transforms"] == []  # planar mode has no world: no extrinsic


def test_failed_gate_keeps_the_previous_calibration(ros, tmp_path, frames_identity):
    stored = CameraCalibration.from_intrinsics(
        Intrinsics(450.0, 450.0, 240.0, 180.0), Distortion("plumb_bob", ()), scene.IMAGE_SIZE, "camera"
    )
    path = write_camera_yaml(tmp_path / "stored.yaml", stored)
    node = _make_node(
        ros,
        tmp_path,
        mode="planar",
        image_topic="/gate/image_raw",
        calibration_url=f"file://{path}",
        **{"gates.min_views": 40},
    )
    Player(ros, "/gate/image_raw").play(frames_identity, node, min_views=12)

    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0)

    assert not response.success
    assert "gates.min_views" in response.message and "previous calibration stays published" in response.message
    info = _latched(ros, CameraInfo, "/camcal/camera_info")
    assert np.reshape(info.last.k, (3, 3))[0, 0] == 450.0
    assert node.status()["calibration"]["source"] == str(path)


# ----------------------------------------------------------------------------- services


def _stored_calibration(tmp_path: Path) -> Path:
    calibration = CameraCalibration.from_intrinsics(scene.INTRINSICS, scene.DISTORTION, scene.IMAGE_SIZE, "cam")
    return write_camera_yaml(tmp_path / "cam.yaml", calibration)


def test_calibration_url_is_published_at_start_and_committed_to_the_driver(ros, tmp_path, monkeypatch):
    path = _stored_calibration(tmp_path)
    monkeypatch.setenv("ROS_HOME", str(tmp_path))
    received = []

    def set_camera_info(request, response):
        received.append(request.camera_info)
        response.success, response.status_message = True, "stored in the driver"
        return response

    driver = ros.node("fake_camera_driver")
    driver.create_service(SetCameraInfo, "/fake_camera/set_camera_info", set_camera_info)
    node = _make_node(
        ros,
        tmp_path,
        calibration_url="file://${ROS_HOME}/${NAME}.yaml",
        camera_name="cam",
        set_camera_info_service="/fake_camera/set_camera_info",
    )

    published = _latched(ros, CameraInfo, "/camcal/camera_info").last
    assert np.reshape(published.k, (3, 3))[0, 0] == scene.INTRINSICS.fx

    response = ros.call(_client(ros, "/camcal/commit"), Trigger.Request())

    assert response.success, response.message
    assert "stored in the driver" in response.message
    assert len(received) == 1
    np.testing.assert_array_equal(received[0].k, published.k)
    assert tuple(received[0].d) == tuple(published.d)
    assert node.status()["calibration"]["source"] == str(path)


def test_commit_without_a_driver_fails_cleanly(ros, tmp_path):
    node = _make_node(
        ros,
        tmp_path,
        calibration_url=f"file://{_stored_calibration(tmp_path)}",
        set_camera_info_service="/nobody/set_camera_info",
        commit_timeout_s=0.5,
    )
    response = ros.call(_client(ros, "/camcal/commit"), Trigger.Request())
    assert not response.success
    assert "/nobody/set_camera_info" in response.message and "driver" in response.message
    # and the node is still serving
    assert ros.call(_client(ros, "/camcal/reset"), Trigger.Request()).success
    assert node.status()["calibration"] is not None


def test_services_and_outputs_follow_the_node_name_so_two_cameras_do_not_collide(ros, tmp_path):
    overrides = [Parameter("output_dir", value=str(tmp_path / "left"))]
    ros.add(CalibrationNode("camcal_left", context=ros.context, parameter_overrides=overrides))
    response = ros.call(_client(ros, "/camcal_left/calibrate"), Trigger.Request())
    assert not response.success and response.message  # no views yet: refused with a reason
    assert ros.call(_client(ros, "/camcal_left/reset"), Trigger.Request()).success
    # nothing is served under the default name
    assert not _client(ros, "/camcal/calibrate").wait_for_service(timeout_sec=0.5)


def test_commit_before_any_calibration_says_so_and_driver_info_is_reported(ros, tmp_path):
    node = _make_node(ros, tmp_path, camera_info_topic="/drv/camera_info")
    response = ros.call(_client(ros, "/camcal/commit"), Trigger.Request())
    assert not response.success and "nothing to commit" in response.message

    driver = ros.node("driver_info_pub")
    info = conv.calibration_to_camera_info(
        CameraCalibration.from_intrinsics(scene.INTRINSICS, scene.DISTORTION, scene.IMAGE_SIZE), "drv_optical"
    )
    publisher = driver.create_publisher(CameraInfo, "/drv/camera_info", 10)  # a driver's default QoS

    def reported():
        publisher.publish(info)  # a driver publishes with every frame; the node may join late
        return node.status().get("driver_camera_info")

    reported = ros_harness.wait_for(reported, what="driver camera_info", interval_s=0.1)
    assert reported["fx"] == scene.INTRINSICS.fx and reported["width"] == scene.IMAGE_SIZE[0]


def test_a_slow_detector_drops_the_oldest_frames_and_counts_them(ros, tmp_path, monkeypatch, frames_identity):
    release, entered = threading.Event(), threading.Event()
    original = core_session.CalibrationSession.find_target  # the node's detection step

    def slow_find_target(self, image, stamp_ns):
        entered.set()
        release.wait(30.0)
        return original(self, image, stamp_ns)

    monkeypatch.setattr(core_session.CalibrationSession, "find_target", slow_find_target)
    node = _make_node(
        ros, tmp_path, mode="planar", image_topic="/slow/image_raw", queue_size=2, image_reliability="reliable"
    )
    player = Player(ros, "/slow/image_raw")
    try:
        player.image(frames_identity[0].image, player.next_stamp())
        assert entered.wait(ros_harness.DEFAULT_TIMEOUT_S)  # the worker holds frame 0
        for k, frame in enumerate(frames_identity[1:8], start=1):
            player.image(frame.image, player.next_stamp())
            # one at a time, so the subscription's own history never overflows
            ros_harness.wait_for(
                lambda k=k: node.status()["queued_frames"] + node.status()["dropped_frames"] == k,
                what=f"frame {k} to reach the queue",
            )
        # one frame in the (blocked) worker, the newest two queued, five dropped
        assert (node.status()["queued_frames"], node.status()["dropped_frames"]) == (2, 5)
    finally:
        release.set()
    ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] == 3, what="the 3 kept frames")
    status = node.status()
    assert status["session"]["frames_dropped"] == 5  # the session counts them too (note_dropped)
    accepted_stamps = [v.stamp_ns for v in node.session.observations()]
    assert accepted_stamps[-2:] == [player.stamp_ns - 10**9, player.stamp_ns]  # the newest frames survived


def test_malformed_stored_calibration_is_ignored(ros, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 640\ncamera_matrix: [1, 2\n")
    node = _make_node(ros, tmp_path, calibration_url=f"file://{bad}")
    assert node.status()["calibration"] is None
    assert ros.call(_client(ros, "/camcal/save"), Trigger.Request()).success is False  # nothing to save: a clear no


def test_second_calibrate_call_is_busy_and_topics_keep_flowing(ros, tmp_path, monkeypatch, frames_identity):
    release = threading.Event()
    entered = threading.Event()

    def slow_calibrate(self, *args, **kwargs):
        entered.set()
        release.wait(30.0)
        raise InsufficientDataError("no views yet: show the target to the camera")

    monkeypatch.setattr(core_session.CalibrationSession, "solve", slow_calibrate)
    node = _make_node(ros, tmp_path, mode="planar", image_topic="/busy/image_raw")
    player = Player(ros, "/busy/image_raw")
    client = _client(ros, "/camcal/calibrate")
    assert client.wait_for_service(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
    first = client.call_async(Trigger.Request())
    assert entered.wait(ros_harness.DEFAULT_TIMEOUT_S)
    try:
        second = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request())
        assert not second.success and second.message.startswith("busy")
        assert node.status()["calibrating"] is True
        # images still reach the worker while the calibration runs
        player.image(frames_identity[0].image, player.next_stamp())
        ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] >= 1, what="an image during calibrate")
    finally:
        release.set()
    answer = ros.result(first, what="the first calibrate call")
    assert not answer.success and "no views yet" in answer.message
    assert node.status()["calibrating"] is False


def test_bad_messages_are_counted_and_the_node_keeps_its_views(ros, tmp_path, frames_identity):
    node = _make_node(
        ros,
        tmp_path,
        mode="known_pose",
        image_topic="/bad/image_raw",
        pose_topic="/bad/pose",
        image_reliability="reliable",
        pose_reliability="reliable",
    )
    status_topic = ros_harness.MessageCollector()
    ros.node("status_listener").create_subscription(String, "/camcal/status", status_topic, 10)
    player = Player(ros, "/bad/image_raw", "/bad/pose")
    good = player.play(frames_identity[:3], node, min_views=3)["session"]["views_accepted"]

    stamp = player.next_stamp()
    short = conv.numpy_to_image(frames_identity[0].image, "mono8", "cam", conv.ns_to_stamp(stamp))
    short.data = bytes(short.data)[:-100]
    player.image_pub.publish(short)
    zero = Image(encoding="mono8")
    zero.header.stamp = conv.ns_to_stamp(player.next_stamp())
    player.image_pub.publish(zero)
    weird = conv.numpy_to_image(frames_identity[0].image, "mono8", "cam", conv.ns_to_stamp(player.next_stamp()))
    weird.encoding = "yuv_unheard_of"
    player.image_pub.publish(weird)
    repeated = player.next_stamp()
    player.image(frames_identity[1].image, repeated)
    player.image(frames_identity[1].image, repeated)  # a repeated stamp: time not moving forward

    nan_pose = frames_identity[0].T_world_tracked.copy()
    nan_pose[0, 3] = np.nan
    player.pose(nan_pose, player.next_stamp())
    bad_quaternion = PoseStamped()
    bad_quaternion.header.frame_id = "world"
    bad_quaternion.header.stamp = conv.ns_to_stamp(player.next_stamp())
    bad_quaternion.pose.orientation.w = 0.5  # norm 0.5
    player.pose_pub.publish(bad_quaternion)

    expected = {"image.data": 1, "image.size": 1, "image.encoding": 1, "pose.non_finite": 1, "pose.quaternion": 1}
    ros_harness.wait_for(
        lambda: all(node.status()["rejected"].get(k, 0) >= n for k, n in expected.items()),
        what=f"rejection counters {expected}",
    )
    status = node.status()
    assert {k: status["rejected"].get(k, 0) for k in expected} == expected
    # the stamp rule is the session's (one rule for node and CLI)
    ros_harness.wait_for(
        lambda: node.status()["session"]["rejected"].get(IMAGE_NOT_AFTER_PREVIOUS) == 1,
        what="the repeated stamp refused by the session",
    )
    assert status["session"]["views_accepted"] == good  # nothing collected was lost

    # the same counters reach ~/status subscribers, and the node still answers
    ros_harness.wait_for(
        lambda: (
            status_topic.last is not None
            and json.loads(status_topic.last.data)["rejected_total"] >= sum(expected.values())
        ),
        what="~/status with the counters",
    )
    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0)
    # answered, with a failure that says why (too few views) and changes nothing
    assert not response.success
    assert response.message.startswith("calibration failed") or "gates.min_views" in response.message, response.message
    assert node.status()["calibration"] is None
    assert node.status()["session"]["views_accepted"] == good


# ----------------------------------------------------------------------------- configuration


def test_invalid_parameters_fail_at_start_with_one_message(ros, tmp_path):
    overrides = [
        Parameter("mode", value="sideways"),
        Parameter("target.cols", value=1),
        Parameter("target.square_sise", value=0.03),
        Parameter("image_transport", value="theora"),
        Parameter("gates.max_rms_px", value="small"),
    ]
    with pytest.raises(ConfigurationError) as info:
        CalibrationNode(context=ros.context, parameter_overrides=overrides)
    message = str(info.value)
    for fragment in ("mode", "target.cols", "did you mean target.square_size", "image_transport", "gates.max_rms_px"):
        assert fragment in message, fragment
    assert message.startswith("node 'camcal': 5 configuration problems")


def test_harmless_type_slips_in_params_files_are_accepted(ros, tmp_path):
    # "square_size: 1" is an integer to YAML and "fix: []" has no element type;
    # both mean the obvious thing, and rclpy alone would refuse them.
    node = _make_node(ros, tmp_path, **{"target.square_size": 1, "fix": [], "gates.max_rms_px": 2})
    assert node.config.target.square_size == 1.0 and node.config.fix == ()
    assert node.get_parameter("gates.max_rms_px").value == 2.0


def test_shipped_params_file_configures_the_node(ros, tmp_path):
    from camcal_ros.core.config import load_params_file

    params = load_params_file(REPO_ROOT / "config" / "camcal.yaml")
    flat = {}

    def walk(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}{k}.", v)
        else:
            flat[prefix[:-1]] = value

    walk("", params)
    flat["output_dir"] = str(tmp_path / "out")
    node = ros.add(
        CalibrationNode(context=ros.context, parameter_overrides=[Parameter(k, value=v) for k, v in flat.items()])
    )
    assert node.config.target.cols == params["target"]["cols"]
    # read-only where changing mid-run makes no sense; tunable where it is safe
    assert node.describe_parameter("mode").read_only
    assert not node.describe_parameter("commit_timeout_s").read_only
    assert node.describe_parameter("gates.min_coverage").floating_point_range[0].to_value == 1.0


def test_launch_file_compiles_and_names_the_node_and_params_file():
    # launch/launch_ros are not on PyPI: the file cannot run here, so check what can be checked.
    import ast

    source = (REPO_ROOT / "launch" / "camcal.launch.py").read_text()
    compile(source, "camcal.launch.py", "exec")
    tree = ast.parse(source)
    functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert {"camcal_ros", "camcal_node", "camcal.yaml"} <= strings


def test_main_returns_2_on_bad_parameters_and_0_on_shutdown(ros, tmp_path):
    import rclpy

    from camcal_ros.ros.node import main

    assert main(["--ros-args", "-p", "mode:=sideways", "-p", f"output_dir:={tmp_path}"]) == 2

    exit_code = []
    runner = threading.Thread(
        target=lambda: exit_code.append(
            main(["--ros-args", "-p", f"output_dir:={tmp_path}", "-p", "image_topic:=/main/image_raw"])
        ),
        daemon=True,
    )
    runner.start()
    client = _client(ros, "/camcal/calibrate")
    assert client.wait_for_service(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
    rclpy.shutdown()  # what a launch system's SIGINT handler or an embedding program does
    runner.join(timeout=ros_harness.DEFAULT_TIMEOUT_S)
    assert not runner.is_alive() and exit_code == [0]
