"""The rebuilt tf2_msgs interoperates: upstream type hash, latched /tf_static set semantics."""

from __future__ import annotations

import numpy as np
import ros_harness
from availability import REQUIRE_ROS, skip_or_fail

ros_harness.require_ros()

from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.qos import STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import StaticTransformPublisher, tf_message_type  # noqa: E402

TFMessage = tf_message_type()
if TFMessage is None:
    skip_or_fail("tf2_msgs is not installed; build it with scripts/build_tf2_msgs.sh VENV_DIR", REQUIRE_ROS, module_level=True)

# ros2/geometry2 tf2_msgs/msg/TFMessage as every ROS 2 release since Iron publishes it.
UPSTREAM_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

TOPIC = "/tf_static"


def _transform(x: float, parent: str, child: str):
    T = np.eye(4)
    T[0, 3] = x
    return conv.matrix_to_transform_stamped(T, parent, child, conv.ns_to_stamp(1))


def test_type_hash_on_the_wire_is_upstream(ros):
    node = ros.node("tf_hash_pub")
    StaticTransformPublisher(node).send([_transform(1.0, "world", "cam")])

    infos = ros_harness.wait_for(lambda: node.get_publishers_info_by_topic(TOPIC), what="/tf_static publisher")

    assert str(infos[0].topic_type) == "tf2_msgs/msg/TFMessage"
    assert str(infos[0].topic_type_hash) == UPSTREAM_TFMESSAGE_HASH


def test_late_joiner_gets_every_static_transform_once_latched(ros):
    publisher_node = ros.node("tf_static_pub")
    tf = StaticTransformPublisher(publisher_node)
    tf.send([_transform(1.0, "world", "camera_optical_frame")])
    tf.send([_transform(2.0, "tracked", "target")])
    tf.send([_transform(3.0, "world", "camera_optical_frame")])  # replaces the first

    late = ros.node("tf_static_late_sub")
    received = ros_harness.MessageCollector()
    late.create_subscription(TFMessage, TOPIC, received, STATIC_TF_QOS)
    msg = received.wait(what="latched /tf_static")

    by_child = {t.child_frame_id: t for t in msg.transforms}
    assert set(by_child) == {"camera_optical_frame", "target"}
    assert by_child["camera_optical_frame"].transform.translation.x == 3.0
    assert by_child["target"].header.frame_id == "tracked"
    assert received.count() == 1  # depth 1: only the last, complete set
