"""The node accounts for the messages it never received, over real Fast DDS on loopback.

Every DDS writer numbers its samples; a gap in the numbers a subscription
receives is a sample that never reached it. The node counts these per input
(``~/status`` ``lost`` and ``received``). The real-DDS test makes the gap
deterministic: the node is not spun while a reliable publisher sends more
than the node's subscription keeps (KEEP_LAST), every sample is acknowledged
into the subscription's history, and only the newest ``depth`` survive.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.executor import NodeExecutor  # noqa: E402
from camcal_ros.ros.message_loss import MESSAGE_INFO_SUPPORTED, MessageLossCounter  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import IMAGE_HISTORY_DEPTH, POSE_HISTORY_DEPTH  # noqa: E402


def _info(gid: bytes, sequence):
    return {
        "publication_sequence_number": sequence,
        "publisher_gid": {"implementation_identifier": "rmw_test", "data": gid},
    }


def test_gaps_are_counted_per_publisher_and_duplicates_are_not_losses():
    counter = MessageLossCounter()
    for sequence in (1, 2, 5, 6):  # 3 and 4 never arrived
        counter.count(_info(b"camera", sequence))
    for sequence in (10, 12):  # a second publisher, first seen at 10 (earlier ones were not ours): 11 missing
        counter.count(_info(b"camera2", sequence))
    counter.count(_info(b"camera", 6))  # the same sample twice (two subscriptions while re-subscribing)
    assert counter.summary() == (7, 3)

    counter.reset()  # /camcal/reset: counts restart, positions are kept (no false gap)
    counter.count(_info(b"camera", 7))
    assert counter.summary() == (1, 0)


def test_without_sequence_numbers_the_loss_is_unknown_not_zero():
    counter = MessageLossCounter()
    counter.count(None)  # rclpy without MessageInfo (Humble)
    counter.count({"publication_sequence_number": None, "publisher_gid": None})  # an RMW without them
    assert counter.summary() == (2, None)


def test_the_publishers_followed_are_bounded():
    counter = MessageLossCounter(max_publishers=2)
    for k in range(5):  # five drivers restarted in turn, each a new publisher
        counter.count(_info(bytes([k]), 100))
        counter.count(_info(bytes([k]), 101))
    assert len(counter._last) == 2
    assert counter.summary() == (10, 0)


@pytest.mark.skipif(not MESSAGE_INFO_SUPPORTED, reason="this rclpy passes no MessageInfo to callbacks")
def test_messages_overwritten_before_the_node_took_them_are_counted_lost(ros, tmp_path: Path):
    extra_images, extra_poses = 4, 3
    params = {
        "mode": "known_pose",
        "image_topic": "/loss/image",
        "pose_topic": "/loss/pose",
        "image_reliability": "reliable",
        "pose_reliability": "reliable",
        "output_dir": str(tmp_path / "out"),
        "journal": False,
    }
    node = CalibrationNode(context=ros.context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    # spun by the test alone: while it is not spun, the node takes nothing
    executor = NodeExecutor(num_threads=2, context=ros.context)
    executor.add_node(node)
    publisher = ros.node("loss_publisher")
    reliable = ReliabilityPolicy.RELIABLE
    images = publisher.create_publisher(Image, "/loss/image", QoSProfile(depth=50, reliability=reliable))
    poses = publisher.create_publisher(
        PoseStamped, "/loss/pose", QoSProfile(depth=2 * POSE_HISTORY_DEPTH, reliability=reliable)
    )
    stamp_ns = [10**12]

    def publish_image():
        stamp_ns[0] += 10**7
        images.publish(conv.numpy_to_image(np.zeros((24, 32), np.uint8), "mono8", "cam", conv.ns_to_stamp(stamp_ns[0])))

    def publish_pose():
        stamp_ns[0] += 10**6
        msg = PoseStamped()
        msg.header.frame_id, msg.header.stamp = "world", conv.ns_to_stamp(stamp_ns[0])
        msg.pose.orientation.w = 1.0
        poses.publish(msg)

    def spin_until(predicate, what: str):
        deadline = threading.Event()
        timer = threading.Timer(ros_harness.DEFAULT_TIMEOUT_S, deadline.set)
        timer.start()
        try:
            while not predicate():
                if deadline.is_set():
                    pytest.fail(f"timed out waiting for {what}: {node.status()['received']}")
                executor.spin_once(timeout_sec=0.05)
        finally:
            timer.cancel()

    try:
        ros_harness.wait_for(
            lambda: images.get_subscription_count() == 1 and poses.get_subscription_count() == 1,
            what="the node's subscriptions",
        )
        publish_image()
        publish_pose()  # the first of each publisher: where the counting starts
        spin_until(lambda: node.status()["received"] == {"image": 1, "pose": 1}, "the first image and pose")

        for _ in range(IMAGE_HISTORY_DEPTH + extra_images):
            publish_image()
        for _ in range(POSE_HISTORY_DEPTH + extra_poses):
            publish_pose()
        # every sample is in the node's subscription history (or pushed out of it) now
        assert images.wait_for_all_acked(Duration(seconds=ros_harness.DEFAULT_TIMEOUT_S))
        assert poses.wait_for_all_acked(Duration(seconds=ros_harness.DEFAULT_TIMEOUT_S))

        spin_until(
            lambda: node.status()["received"] == {"image": 1 + IMAGE_HISTORY_DEPTH, "pose": 1 + POSE_HISTORY_DEPTH},
            "the kept samples",
        )
        for _ in range(10):  # nothing more is coming
            executor.spin_once(timeout_sec=0.02)
        status = node.status()
        assert status["received"] == {"image": 1 + IMAGE_HISTORY_DEPTH, "pose": 1 + POSE_HISTORY_DEPTH}
        if not ros_harness.MESSAGE_INFO_HAS_PUBLISHER_GID:
            # Jazzy (rclpy 7.1): MessageInfo numbers the samples but does not say whose
            # they are, so gaps of two publishers cannot be told apart: unknown, not 0.
            assert status["lost"] == {"image": None, "pose": None}
            return
        assert status["lost"] == {"image": extra_images, "pose": extra_poses}

        # every image is accounted for: the session saw it, the queue dropped it, or it was lost
        ros_harness.wait_for(lambda: node.status()["queued_frames"] == 0, what="the worker to finish")
        status = node.status()
        refused = sum(n for key, n in status["rejected"].items() if key.startswith("image."))
        taken = status["session"]["frames_seen"] + status["dropped_frames"] + refused
        assert taken + status["lost"]["image"] == 1 + IMAGE_HISTORY_DEPTH + extra_images

        assert executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
    finally:
        executor.shutdown(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
        node.destroy_node()


def test_without_message_info_the_node_still_takes_every_image_and_says_loss_is_unknown(
    ros, tmp_path: Path, monkeypatch
):
    from camcal_ros.ros import node as node_module

    monkeypatch.setattr(node_module, "MESSAGE_INFO_SUPPORTED", False)  # as on Humble
    params = {
        "mode": "planar",
        "image_topic": "/noinfo/image",
        "image_reliability": "reliable",
        "output_dir": str(tmp_path / "out"),
        "journal": False,
    }
    node = ros.add(
        CalibrationNode(context=ros.context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    )
    publisher = ros.node("noinfo_publisher").create_publisher(
        Image, "/noinfo/image", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    ros_harness.wait_for(lambda: publisher.get_subscription_count() == 1, what="the node's subscription")
    for k in range(3):
        publisher.publish(
            conv.numpy_to_image(np.zeros((24, 32), np.uint8), "mono8", "cam", conv.ns_to_stamp(10**12 + k * 10**8))
        )
    ros_harness.wait_for(lambda: node.status()["received"]["image"] == 3, what="3 images")
    assert node.status()["lost"] == {"image": None}
