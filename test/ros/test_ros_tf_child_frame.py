"""Fitting the robot's TF tree: ``tf_child_frame`` and ``publish_tf`` over real Fast DDS.

A "URDF" node latches ``camera_link -> camera_optical_frame`` on ``/tf_static``
(as robot_state_publisher does); the camcal node, with ``tf_child_frame:
camera_link``, must then publish ``world -> camera_link`` such that composed
with the URDF's edge it is the calibrated ``world -> optical`` (what
``~/extrinsic`` carries and ``report.json`` holds), and the optical frame keeps
its one parent. Without the URDF edge the calibrate answer and ``~/status``
say what to do, the calibration stays published on ``~/camera_info`` and
``~/extrinsic``, and once the edge is there a second calibrate succeeds with
the same views. ``publish_tf: false`` puts nothing on ``/tf_static`` (the joint on
``camera_link`` is still reported, to paste into the URDF).

The scene is test/ros/scene.py (rendered views, a static camera, a tracked
board, PoseStamped poses 10 ms either side of each image).
"""

from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest
import ros_harness
from availability import REQUIRE_ROS, skip_or_fail

ros_harness.require_ros()

import scene  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.core.transforms import invert_transform, make_transform, matrix_to_quaternion  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS, STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import StaticTransformPublisher, tf_message_type  # noqa: E402

TFMessage = tf_message_type()
if TFMessage is None:
    skip_or_fail(
        "tf2_msgs is not installed; build it with scripts/build_tf2_msgs.sh VENV_DIR", REQUIRE_ROS, module_level=True
    )

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
OPTICAL, LINK = "camera_optical_frame", "camera_link"
#: A URDF's camera_link -> camera_optical_frame: REP 103 optical axes from a link's x-forward, 2 cm off.
T_LINK_OPTICAL = make_transform(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.02, -0.01, 0.005])
#: The error of a published transform must lie within this many of its reported sigmas per axis,
#: plus a floor for rendering and detector bias (corners after cornerSubPix: 0.02-0.03 px).
N_SIGMA = 3.0
FLOOR_MM, FLOOR_DEG = 0.5, 0.02


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def _node(ros, tmp_path, **params) -> CalibrationNode:
    values = {
        "output_dir": str(tmp_path / "out"),
        "selection.motion_window_s": 0.0,
        "image_topic": "/tfc/image_raw",
        "pose_topic": "/tfc/board_pose",
        "optical_frame": OPTICAL,
        "image_reliability": "reliable",
        "pose_reliability": "reliable",
        **params,
    }
    overrides = [Parameter(name, value=value) for name, value in values.items()]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


def _play(ros, node: CalibrationNode, frames, min_views: int = 12) -> None:
    """Publish every frame with a pose 10 ms either side, 1 s apart in stamp; wait until the node took them."""
    player = ros.node("tfc_player")
    images = player.create_publisher(Image, "/tfc/image_raw", RELIABLE)
    poses = player.create_publisher(PoseStamped, "/tfc/board_pose", RELIABLE)
    ros_harness.wait_for(
        lambda: images.get_subscription_count() > 0 and poses.get_subscription_count() > 0, what="the node to subscribe"
    )
    readers = [s for s in node.subscriptions if s.topic_name in ("/tfc/image_raw", "/tfc/board_pose")]
    ros_harness.wait_for(lambda: all(s.get_publisher_count() > 0 for s in readers), what="the player to match")

    def pose(T: np.ndarray, stamp_ns: int) -> None:
        msg = PoseStamped()
        msg.header.frame_id, msg.header.stamp = "world", conv.ns_to_stamp(stamp_ns)
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = (float(v) for v in T[:3, 3])
        q.x, q.y, q.z, q.w = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
        poses.publish(msg)

    stamp = 1_000 * 10**9
    for frame in frames:
        stamp += 10**9
        pose(frame.T_world_tracked, stamp - 10_000_000)
        images.publish(conv.numpy_to_image(frame.image, "mono8", OPTICAL, conv.ns_to_stamp(stamp)))
        pose(frame.T_world_tracked, stamp + 10_000_000)
        threading.Event().wait(0.05)  # a camera's pace: the node detects one while the next comes

    def done() -> bool:
        status = node.status()
        return (
            status["session"]["frames_seen"] >= len(frames)
            and status["queued_frames"] == 0
            and status["session"]["frames_pending"] == 0
        )

    ros_harness.wait_for(done, timeout_s=60.0, what=f"the node to take {len(frames)} frames")
    assert node.status()["session"]["views_accepted"] >= min_views, node.status()["session"]


def _calibrate(ros, name: str):
    client = ros.node(f"tfc_client_{name}").create_client(Trigger, "/camcal/calibrate")
    return ros.call(client, Trigger.Request(), timeout_s=90.0)


def _ours(collector: ros_harness.MessageCollector) -> list:
    """/tf_static messages of the camcal node (the URDF node's carry camera_link -> optical only)."""
    return [m for m in list(collector.messages) if any(t.header.frame_id == "world" for t in m.transforms)]


def _listen(ros, name: str):
    listener = ros.node(f"tfc_listener_{name}")
    tf_static, extrinsic, camera_info = (ros_harness.MessageCollector() for _ in range(3))
    listener.create_subscription(TFMessage, "/tf_static", tf_static, STATIC_TF_QOS)
    listener.create_subscription(TransformStamped, "/camcal/extrinsic", extrinsic, LATCHED_QOS)
    listener.create_subscription(CameraInfo, "/camcal/camera_info", camera_info, LATCHED_QOS)
    return tf_static, extrinsic, camera_info


def _urdf(ros) -> None:
    """robot_state_publisher's part: camera_link -> camera_optical_frame, latched."""
    urdf = StaticTransformPublisher(ros.node("tfc_urdf"))
    urdf.send([conv.matrix_to_transform_stamped(T_LINK_OPTICAL, LINK, OPTICAL, conv.ns_to_stamp(0))])


def _rotation_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def test_camera_link_edge_composes_with_the_urdf_to_the_calibrated_optical_frame(ros, tmp_path, frames):
    _urdf(ros)
    node = _node(ros, tmp_path, tf_child_frame=LINK)
    tf_static, extrinsic, _ = _listen(ros, "link")
    _play(ros, node, frames)

    response = _calibrate(ros, "link")

    assert response.success, response.message
    ros_harness.wait_for(lambda: _ours(tf_static), what="the calibration on /tf_static")
    by_child = {t.child_frame_id: t for t in _ours(tf_static)[-1].transforms}
    assert OPTICAL not in by_child  # the optical frame keeps its one parent, the URDF's camera_link
    published = by_child[LINK]
    assert published.header.frame_id == "world"
    T_world_link = conv.transform_to_matrix(published)
    T_world_optical = conv.transform_to_matrix(extrinsic.wait(what="~/extrinsic"))
    assert (extrinsic.last.header.frame_id, extrinsic.last.child_frame_id) == ("world", OPTICAL)
    np.testing.assert_allclose(T_world_link @ T_LINK_OPTICAL, T_world_optical, atol=1e-9)

    saved = ros.call(ros.node("tfc_save").create_client(Trigger, "/camcal/save"), Trigger.Request())
    assert saved.success, saved.message
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    np.testing.assert_allclose(invert_transform(np.asarray(report["T_camera_world"])), T_world_optical, atol=1e-9)
    joint = report["calibrated_joint"]
    assert (joint["parent"], joint["child"]) == ("world", LINK)
    np.testing.assert_allclose(joint["xyz"], T_world_link[:3, 3], atol=1e-9)
    assert f'<child link="{LINK}"/>' in joint["xacro"]

    # the uncertainty of what is published, in mm and degrees, covers the true error
    last = node.status()["last_calibration"]
    (camera, *_) = last["transform_uncertainty"]
    assert (camera["parent"], camera["child"]) == ("world", LINK)
    formal, cross = camera["uncertainty"]["formal"], camera["uncertainty"]["cross_validated"]
    for sigmas in (formal, cross):
        values = [*sigmas["translation_mm_xyz"], *sigmas["rotation_deg_xyz"]]
        assert all(v is not None and math.isfinite(v) and v > 0 for v in values), sigmas
    T_true = invert_transform(scene.T_CAMERA_WORLD) @ invert_transform(T_LINK_OPTICAL)
    error_mm = (T_world_link[:3, 3] - T_true[:3, 3]) * 1e3
    for axis, (error, sigma_f, sigma_cv) in enumerate(
        zip(error_mm, formal["translation_mm_xyz"], cross["translation_mm_xyz"])
    ):
        assert abs(error) <= N_SIGMA * max(sigma_f, sigma_cv) + FLOOR_MM, (axis, error, sigma_f, sigma_cv)
    angle = _rotation_deg(T_world_link[:3, :3] @ T_true[:3, :3].T)
    assert angle <= N_SIGMA * max(formal["rotation_deg"], cross["rotation_deg"]) + FLOOR_DEG
    noise = last["pose_noise"]
    assert noise["pose_noise"] == "auto" and math.isfinite(noise["sigma_mm"]) and noise["sigma_mm"] >= 0
    assert node.status()["calibration"]["transform_uncertainty"][0]["child"] == LINK
    assert report["pose_noise_estimate"]["sigma_mm"] == pytest.approx(noise["sigma_mm"])


def test_missing_urdf_edge_is_named_and_the_calibration_kept(ros, tmp_path, frames):
    node = _node(ros, tmp_path, tf_child_frame=LINK)
    tf_static, extrinsic, camera_info = _listen(ros, "missing")
    _play(ros, node, frames)
    views = node.status()["session"]["views_accepted"]

    response = _calibrate(ros, "missing")

    expected = (
        f"tf_child_frame {LINK}: no {LINK} -> {OPTICAL} on /tf_static; "
        "publish the URDF (robot_state_publisher) or clear tf_child_frame"
    )
    assert not response.success and expected in response.message, response.message
    status = node.status()
    assert expected in status["last_calibration"]["message"]
    assert expected in status["calibration"]["tf_problem"]
    camera_info.wait(what="~/camera_info")  # the calibration is published, only not on /tf_static
    assert extrinsic.wait(what="~/extrinsic").child_frame_id == OPTICAL
    assert not any(
        t.child_frame_id in (LINK, OPTICAL) for m in list(tf_static.messages) for t in m.transforms
    )  # nothing with a second parent went out

    _urdf(ros)  # the URDF comes up: calibrate again, nothing was lost
    ros_harness.wait_for(lambda: _urdf_seen(tf_static), what="the URDF edge on /tf_static")
    again = _calibrate(ros, "again")
    assert again.success, again.message
    assert node.status()["session"]["views_accepted"] == views
    ros_harness.wait_for(
        lambda: any(LINK in {t.child_frame_id for t in m.transforms} for m in _ours(tf_static)),
        what="world -> camera_link on /tf_static",
    )


def _urdf_seen(collector: ros_harness.MessageCollector) -> bool:
    return any(t.header.frame_id == LINK for m in list(collector.messages) for t in m.transforms)


def test_publish_tf_false_publishes_nothing_on_tf_static(ros, tmp_path, frames):
    _urdf(ros)  # with tf_child_frame the joint to paste into the URDF is still reported on camera_link
    node = _node(ros, tmp_path, publish_tf=False, tf_child_frame=LINK)
    _, extrinsic, _ = _listen(ros, "off")
    _play(ros, node, frames)

    response = _calibrate(ros, "off")

    assert response.success, response.message
    assert extrinsic.wait(what="~/extrinsic").child_frame_id == OPTICAL
    publishers = node.get_publishers_info_by_topic("/tf_static")
    assert all(info.node_name != node.get_name() for info in publishers), [p.node_name for p in publishers]
    assert node.status()["calibration"]["transforms"] == []
    assert node.status()["last_calibration"]["transform_uncertainty"][0]["child"] == LINK
    assert node.status()["tf_static"] is False
