"""Messages written by BagWriter read back identical, and the file is shaped as rosbag2 writes it.

Decoded messages are compared, never bytes: rclpy leaves CDR padding bytes
uninitialised, so two serializations of one message can differ byte-wise.
"""

from __future__ import annotations

import array
import io

import numpy as np
import pytest
from availability import require_module

from camcal_ros.bag import messages as M
from camcal_ros.bag.reader import BagReader
from camcal_ros.bag.schemas import message_definition, type_hash
from camcal_ros.bag.writer import BagWriter, QosProfile, offered_qos_yaml
from camcal_ros.core.errors import ConfigurationError, InvalidInputError
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix

START_NS = 1_700_000_000_123_456_789
TOPICS = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/target_pose": "geometry_msgs/msg/PoseStamped",
}


def plain(value):
    """Decoded message (mcap_ros2 object, rclpy message or dict) -> nested plain values."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if hasattr(type(value), "get_fields_and_field_types"):  # rclpy
        return {name: plain(getattr(value, name)) for name in type(value).get_fields_and_field_types()}
    if hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):  # mcap_ros2
        return {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, array.array):
        return value.tobytes() if value.typecode == "B" else [float(v) for v in value]
    if isinstance(value, np.ndarray):
        return [float(v) for v in value.ravel()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    return value


def _scene_messages(rng, n=6, size=(64, 48)):
    """(topic, dict message) in time order: image + camera_info per frame, poses in between."""
    out = []
    intrinsics = Intrinsics(520.0, 521.5, 31.2, 23.9, 0.1)
    distortion = Distortion("plumb_bob", (-0.2, 0.05, 1e-3, -2e-4, 0.01))
    for i in range(n):
        stamp = START_NS + i * 100_000_000
        pose = make_transform(rodrigues_to_matrix(rng.normal(0, 0.5, 3)), rng.normal(0, 1.0, 3))
        out.append(("/target_pose", M.pose_stamped_message(pose, stamp - 7_000_000, "world")))
        image = rng.integers(0, 256, size=(size[1], size[0]), dtype=np.uint8)
        out.append(("/camera/image_raw", M.image_message(image, stamp, "camera_optical_frame")))
        out.append(
            ("/camera/camera_info", M.camera_info_message(intrinsics, distortion, size, stamp, "camera_optical_frame"))
        )
    return out


def _write(target, items, compression="zstd"):
    with BagWriter(target, compression=compression) as bag:
        for topic, type_name in TOPICS.items():
            bag.add_topic(topic, type_name)
        for topic, message in items:
            bag.write(topic, message)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_messages_read_back_identical(tmp_path, compression):
    items = _scene_messages(np.random.default_rng(0))
    path = tmp_path / "r.mcap"
    _write(path, items, compression)
    read = list(BagReader(path).messages())
    assert [(m.topic, plain(m.message)) for m in read] == [(t, plain(msg)) for t, msg in items]
    for m in read:
        assert m.type_name == TOPICS[m.topic]
        assert m.log_time_ns == m.publish_time_ns == M.stamp_to_ns(m.message.header.stamp)


def test_conversions_of_decoded_messages_restore_the_values(tmp_path):
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, size=(48, 64), dtype=np.uint8)
    T_world_tracked = make_transform(rodrigues_to_matrix([0.3, -1.2, 2.0]), [0.5, -0.25, 1.5])
    intrinsics, distortion = (
        Intrinsics(500.0, 502.0, 33.0, 22.0, 0.5),
        Distortion("equidistant", (0.1, -0.02, 0.003, 0.0)),
    )
    path = tmp_path / "c.mcap"
    _write(
        path,
        [
            ("/target_pose", M.pose_stamped_message(T_world_tracked, START_NS, "world")),
            ("/camera/image_raw", M.image_message(image, START_NS, "cam")),
            ("/camera/camera_info", M.camera_info_message(intrinsics, distortion, (64, 48), START_NS, "cam")),
        ],
    )
    by_topic = {m.topic: m.message for m in BagReader(path).messages()}
    np.testing.assert_array_equal(M.image_to_array(by_topic["/camera/image_raw"]), image)
    np.testing.assert_allclose(M.pose_to_matrix(by_topic["/target_pose"]), T_world_tracked, atol=1e-12)
    K, D, size = M.camera_info_to_model(by_topic["/camera/camera_info"])
    assert (K, D, size) == (intrinsics, distortion, (64, 48))


def test_file_has_rosbag2_records_readable_by_plain_mcap(tmp_path):
    """What `ros2 bag info` and Foxglove rely on, checked with the mcap package alone."""
    from mcap.reader import make_reader

    path = tmp_path / "s.mcap"
    items = _scene_messages(np.random.default_rng(2), n=4)
    _write(path, items)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(items)
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == set(TOPICS)
        for topic, channel in by_topic.items():
            schema = summary.schemas[channel.schema_id]
            assert schema.name == TOPICS[topic] and schema.encoding == "ros2msg"
            assert schema.data.decode() == message_definition(TOPICS[topic])
            assert channel.message_encoding == "cdr"
            assert channel.metadata["offered_qos_profiles"] == offered_qos_yaml([QosProfile()])
            assert channel.metadata["topic_type_hash"] == type_hash(TOPICS[topic])
        stamps = [m.log_time for _, _, m in reader.iter_messages()]
        assert stamps == sorted(stamps)


def test_writer_on_a_stream_leaves_it_open():
    buffer = io.BytesIO()
    _write(buffer, _scene_messages(np.random.default_rng(3), n=2))
    assert not buffer.closed and buffer.getvalue().endswith(b"\x89MCAP0\r\n")


def test_writer_rejects_misuse_before_writing_anything(tmp_path):
    bag = BagWriter(tmp_path / "m.mcap")
    with pytest.raises(ConfigurationError, match="not registered"):
        bag.write("/camera/image_raw", {})
    bag.add_topic("/chatter", "std_msgs/msg/String")
    with pytest.raises(ConfigurationError, match="already registered"):
        bag.add_topic("/chatter", "std_msgs/msg/String")
    with pytest.raises(InvalidInputError, match="no header.stamp"):
        bag.write("/chatter", {"data": "hello"})
    with pytest.raises(ConfigurationError, match="absolute"):
        bag.add_topic("relative", "std_msgs/msg/String")
    with pytest.raises(ConfigurationError, match="compression"):
        BagWriter(io.BytesIO(), compression="bz2")
    bag.write("/chatter", {"data": "hello"}, log_time_ns=5)
    bag.close()
    with pytest.raises(InvalidInputError, match="closed"):
        bag.write("/chatter", {"data": "again"}, log_time_ns=6)
    (message,) = BagReader(tmp_path / "m.mcap").messages()
    assert message.message.data == "hello" and message.log_time_ns == 5


# ----------------------------------------------------------------------------- rclpy


def test_rclpy_and_pure_python_serializations_decode_to_the_same_messages(tmp_path):
    """Bags of dict messages (mcap_ros2 encoder) read with rclpy's deserializer, and bags of
    rclpy messages read with mcap_ros2's decoder, give the same field values."""
    require_module("rclpy")  # fails under CAMCAL_REQUIRE_ROS=1
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, Image

    items = _scene_messages(np.random.default_rng(4), n=3)
    dict_path = tmp_path / "dicts.mcap"
    _write(dict_path, items)
    from_dicts_rclpy = [plain(m.message) for m in BagReader(dict_path, decoder="rclpy").messages()]
    from_dicts_pure = [plain(m.message) for m in BagReader(dict_path).messages()]
    assert from_dicts_rclpy == from_dicts_pure == [plain(msg) for _, msg in items]

    classes = {
        "sensor_msgs/msg/Image": Image,
        "sensor_msgs/msg/CameraInfo": CameraInfo,
        "geometry_msgs/msg/PoseStamped": PoseStamped,
    }
    rclpy_items = []
    for topic, msg in items:
        message = _to_rclpy(classes[TOPICS[topic]](), msg)
        rclpy_items.append((topic, message))
    ros_path = tmp_path / "rclpy.mcap"
    with BagWriter(ros_path) as bag:
        for topic, type_name in TOPICS.items():
            bag.add_topic(topic, type_name)
        for index, (topic, message) in enumerate(rclpy_items):
            if index % 2:  # also the pre-serialized path
                bag.write(topic, serialize_message(message), log_time_ns=M.stamp_to_ns(message.header.stamp))
            else:
                bag.write(topic, message)
    assert [plain(m.message) for m in BagReader(ros_path).messages()] == from_dicts_pure
    assert [plain(m.message) for m in BagReader(ros_path, decoder="rclpy").messages()] == from_dicts_pure


def _to_rclpy(message, values: dict):
    for name, value in values.items():
        current = getattr(message, name)
        if isinstance(value, dict):
            _to_rclpy(current, value)
        elif isinstance(value, bytes):
            setattr(message, name, value)
        elif isinstance(value, list):
            setattr(message, name, [float(v) for v in value])
        elif isinstance(current, bool):
            setattr(message, name, bool(value))
        else:
            setattr(message, name, value)
    return message
