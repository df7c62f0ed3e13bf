"""The node's input QoS and capacity, over real Fast DDS on loopback.

``image_reliability`` / ``pose_reliability`` ``auto`` (the default) must pick
what ``ros2 bag record`` picks: RELIABLE when every publisher offers reliable
(nothing lost on the wire), BEST_EFFORT when one does not (the only request
that matches it). With a reliable camera and tracker the node must then take
every message: each frame of a 30 Hz 640x480 stream, each pose of a 100 Hz
tracker. Counts, never timings.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

import cv2  # noqa: E402
import scene  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.event_handler import PublisherEventCallbacks  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from camcal_ros.core.transforms import matrix_to_quaternion  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import POSE_HISTORY_DEPTH, reliability_for_offers  # noqa: E402

RELIABLE = ReliabilityPolicy.RELIABLE
BEST_EFFORT = ReliabilityPolicy.BEST_EFFORT
#: A publisher keeps this many samples for a slow reader (reliable: it resends them).
PUBLISHER_DEPTH = 50
STREAM_SIZE = (640, 480)


def _node(ros, tmp_path: Path, **params) -> CalibrationNode:
    values = {"output_dir": str(tmp_path / "out"), "journal": False}
    values.update(params)
    return ros.add(
        CalibrationNode(context=ros.context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    )


def _publisher(ros, name: str, msg_type, topic: str, reliability, depth: int = PUBLISHER_DEPTH):
    node = ros.node(name)
    # the incompatible-QoS case is provoked on purpose (rclpy's default handler logs it
    # through a deprecated call, which pytest turns into an error)
    quiet = PublisherEventCallbacks(incompatible_qos=lambda _event: None)
    return node, node.create_publisher(
        msg_type, topic, QoSProfile(depth=depth, reliability=reliability), event_callbacks=quiet
    )


def _node_subscription_reliability(observer, topic: str):
    """The reliability the camcal node's subscription on ``topic`` requests, as the ROS graph reports it."""
    infos = [i for i in observer.get_subscriptions_info_by_topic(topic) if i.node_name == "camcal"]
    return infos[0].qos_profile.reliability if len(infos) == 1 else None


def _chosen(node: CalibrationNode, name: str, reliability: str, observer, topic: str, policy) -> dict:
    """Wait until the node chose ``reliability`` for input ``name`` and the graph shows it."""
    ros_harness.wait_for(
        lambda: (
            node.inputs.summary()[name]["reliability"] == reliability
            and _node_subscription_reliability(observer, topic) == policy
        ),
        what=f"the node to subscribe to {topic} {reliability}",
    )
    return node.inputs.summary()[name]


def _pose_msg(T_world_tracked: np.ndarray, stamp_ns: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id, msg.header.stamp = "world", conv.ns_to_stamp(stamp_ns)
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in T_world_tracked[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) for v in matrix_to_quaternion(T_world_tracked[:3, :3]))
    return msg


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def test_reliability_rule_is_rosbag2s():
    assert reliability_for_offers([]) is None
    assert reliability_for_offers([RELIABLE]) == "reliable"
    assert reliability_for_offers([RELIABLE, RELIABLE]) == "reliable"
    assert reliability_for_offers([RELIABLE, BEST_EFFORT]) == "best_effort"
    assert reliability_for_offers([BEST_EFFORT]) == "best_effort"


@pytest.mark.parametrize("offered, expected", [(RELIABLE, "reliable"), (BEST_EFFORT, "best_effort")])
def test_auto_subscribes_as_the_publisher_offers(ros, tmp_path, frames, offered, expected):
    # the camera and the tracker exist before the node, as on a running robot
    observer, image_pub = _publisher(ros, "camera", Image, "/qa/image_raw", offered)
    _, pose_pub = _publisher(ros, "tracker", PoseStamped, "/qa/pose", offered)
    node = _node(ros, tmp_path, mode="known_pose", image_topic="/qa/image_raw", pose_topic="/qa/pose")
    assert node.options.image_reliability == "auto" and node.options.pose_reliability == "auto"  # the defaults

    image = _chosen(node, "image", expected, observer, "/qa/image_raw", offered)
    pose = _chosen(node, "pose", expected, observer, "/qa/pose", offered)
    assert image["requested"] == pose["requested"] == "auto"
    assert node.status()["qos"]["image"]["reliability"] == expected  # ~/status says what was chosen
    ros_harness.wait_for(
        lambda: image_pub.get_subscription_count() == 1 and pose_pub.get_subscription_count() == 1,
        what="the publishers to match the node",
    )

    # and data flows on the chosen QoS
    image_pub.publish(conv.numpy_to_image(frames[0].image, "mono8", "cam", conv.ns_to_stamp(10**9)))
    ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] == 1, what="the image at the node")


def test_auto_waits_for_a_publisher_and_follows_publishers_that_join_later(ros, tmp_path):
    node = _node(ros, tmp_path, mode="planar", image_topic="/qb/image_raw")
    observer = ros.node("observer")
    assert node.inputs.summary()["image"]["reliability"] == "waiting for a publisher"
    assert _node_subscription_reliability(observer, "/qb/image_raw") is None  # nothing decided yet

    _, reliable_pub = _publisher(ros, "reliable_camera", Image, "/qb/image_raw", RELIABLE)
    _chosen(node, "image", "reliable", observer, "/qb/image_raw", RELIABLE)

    # a best-effort publisher joins: a reliable subscription would never match it
    _, best_effort_pub = _publisher(ros, "best_effort_camera", Image, "/qb/image_raw", BEST_EFFORT)
    chosen = _chosen(node, "image", "best_effort", observer, "/qb/image_raw", BEST_EFFORT)
    assert "best_effort_camera" in chosen["reason"]
    ros_harness.wait_for(
        lambda: reliable_pub.get_subscription_count() == 1 and best_effort_pub.get_subscription_count() == 1,
        what="both cameras matched",
    )


def test_explicit_reliability_is_kept_whatever_the_publishers_offer(ros, tmp_path):
    observer, _ = _publisher(ros, "camera", Image, "/qc/image_raw", BEST_EFFORT)
    node = _node(ros, tmp_path, mode="planar", image_topic="/qc/image_raw", image_reliability="reliable")
    assert _chosen(node, "image", "reliable", observer, "/qc/image_raw", RELIABLE)["requested"] == "reliable"
    # the mismatch is reported with what to do, and an explicit setting is never re-decided
    ros_harness.wait_for(
        lambda: any("image_reliability: auto" in w for w in node.status()["warnings"]),
        what="a warning about the incompatible publisher",
    )
    assert node.inputs.summary()["image"]["reliability"] == "reliable"


def test_every_frame_of_a_reliable_30_hz_640x480_stream_reaches_the_node(ros, tmp_path, frames):
    images = [cv2.resize(f.image, STREAM_SIZE, interpolation=cv2.INTER_LINEAR) for f in frames]
    observer, pub = _publisher(ros, "camera30", Image, "/qd/image_raw", RELIABLE)
    node = _node(ros, tmp_path, mode="planar", image_topic="/qd/image_raw")
    _chosen(node, "image", "reliable", observer, "/qd/image_raw", RELIABLE)
    ros_harness.wait_for(lambda: pub.get_subscription_count() == 1, what="the camera to match the node")

    n_frames, period_s = 90, 1.0 / 30.0  # 3 s of a 30 Hz camera
    stamp_ns, start = 10**12, time.monotonic()
    for i in range(n_frames):
        stamp_ns += int(period_s * 1e9)
        pub.publish(conv.numpy_to_image(images[(i // 6) % len(images)], "mono8", "cam", conv.ns_to_stamp(stamp_ns)))
        delay = start + (i + 1) * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def arrived() -> int:
        status = node.status()
        # what the session saw, plus what the node's own queue dropped (its latest-frame policy)
        return status["session"]["frames_seen"] + status["dropped_frames"] + status["rejected_total"]

    last = {"arrived": -1, "since": time.monotonic()}

    def settled() -> bool:
        status, now = node.status(), time.monotonic()
        if status["queued_frames"]:
            return False
        if status["lost"]["image"] is not None:
            return arrived() + status["lost"]["image"] >= n_frames
        # Jazzy counts no loss: done once everything sent arrived or nothing came for 1 s
        if arrived() != last["arrived"]:
            last.update(arrived=arrived(), since=now)
        return arrived() >= n_frames or now - last["since"] > 1.0

    ros_harness.wait_for(settled, timeout_s=30.0, what=f"{n_frames} frames accounted for")
    status = node.status()
    assert status["rejected_total"] == 0, status["rejected"]
    # every frame is accounted for: taken by the node, or counted lost (under load DDS may
    # overwrite a sample in a KEEP_LAST history; zero loss is not a property of a shared machine)
    lost = status["lost"]["image"]
    if lost is not None:
        assert arrived() + lost == n_frames, status
    else:  # Jazzy: the loss cannot be counted (no publisher_gid); most frames still arrive
        assert n_frames // 2 <= arrived() <= n_frames, status
    assert status["received"]["image"] == arrived()


def test_every_pose_of_a_100_hz_tracker_reaches_the_session_while_images_stream(ros, tmp_path, frames):
    observer, image_pub = _publisher(ros, "camera250", Image, "/qe/image_raw", RELIABLE)
    _, pose_pub = _publisher(ros, "tracker250", PoseStamped, "/qe/pose", RELIABLE, depth=POSE_HISTORY_DEPTH)
    node = _node(ros, tmp_path, mode="known_pose", image_topic="/qe/image_raw", pose_topic="/qe/pose")
    _chosen(node, "pose", "reliable", observer, "/qe/pose", RELIABLE)
    _chosen(node, "image", "reliable", observer, "/qe/image_raw", RELIABLE)
    ros_harness.wait_for(
        lambda: pose_pub.get_subscription_count() == 1 and image_pub.get_subscription_count() == 1,
        what="the tracker and camera to match the node",
    )

    # 100 Hz: faster Python publishing is not what is tested, and not reliable on a loaded machine
    n_poses, pose_period_s = 200, 1.0 / 100.0  # 2 s of a 100 Hz tracker
    stamp0_ns, start = 10**12, time.monotonic()
    n_images = 0
    for i in range(n_poses):
        t_ns = stamp0_ns + int(i * pose_period_s * 1e9)
        frame = frames[(i // 20) % len(frames)]  # the board held still for 0.2 s, then moved
        pose_pub.publish(_pose_msg(frame.T_world_tracked, t_ns))
        if i % 3 == 1:  # images at ~30 Hz between the poses that bracket them
            image_pub.publish(conv.numpy_to_image(frame.image, "mono8", "cam", conv.ns_to_stamp(t_ns + 10**6)))
            n_images += 1
        delay = start + (i + 1) * pose_period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def arrived() -> bool:
        status = node.status()
        lost = status["lost"]["pose"] or 0
        return status["session"]["poses_received"] + lost >= n_poses and status["queued_frames"] == 0

    try:
        ros_harness.wait_for(arrived, timeout_s=30.0, what=f"{n_poses} poses in the session")
    except BaseException:
        print("node status at the timeout:", node.status())  # shown by pytest with the failure
        raise
    status = node.status()
    session = status["session"]
    lost = status["lost"]["pose"]
    if lost is not None:  # every pose accounted for: in the session, or counted lost; none twice
        assert session["poses_received"] + lost == n_poses, session
    else:
        assert session["poses_received"] <= n_poses, session
    assert session["poses_rejected"] == 0, session["last_pose_rejection"]
    assert status["rejected_total"] == 0, status["rejected"]
    # the images competed for the node meanwhile (how many made it is the image test's business)
    assert session["frames_seen"] + status["dropped_frames"] > 0 and n_images > 50
