"""Our CDR encoder (bag/cdr.py) writes what ROS 2 and mcap_ros2's public decoder read.

The encoder replaces ``mcap_ros2._dynamic`` (a private module). It is checked
against the wire format spelled out by hand (alignment after the 4-byte
header), against mcap_ros2's public ``DecoderFactory`` on every type we record
(both stacks), and against rclpy's own deserializer where rclpy is installed.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from availability import require_module
from fuzz_settings import fuzz
from hypothesis import given
from hypothesis import strategies as st
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from camcal_ros.bag import messages as M
from camcal_ros.bag.cdr import message_encoder
from camcal_ros.bag.schemas import message_definition
from camcal_ros.core.errors import ConfigurationError, InvalidInputError
from camcal_ros.core.intrinsics import Distortion, Intrinsics

HEADER = b"\x00\x01\x00\x00"


def _decode(type_name: str, definition: str, data: bytes):
    schema = Schema(id=1, name=type_name, encoding="ros2msg", data=definition.encode())
    return DecoderFactory().decoder_for("cdr", schema)(data)


def _recorded_messages() -> dict:
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3)
    return {
        "sensor_msgs/msg/Image": M.image_message(rng.integers(0, 256, (6, 8), dtype=np.uint8), 1_700_000_000_5, "cam"),
        "sensor_msgs/msg/CameraInfo": M.camera_info_message(
            Intrinsics(612.5, 611.0, 320.25, 240.75, 0.0),
            Distortion("plumb_bob", (-0.2, 0.05, 1e-3, -2e-4, 0.01)),
            (640, 480),
            42,
            "cam_optical",
        ),
        "geometry_msgs/msg/PoseStamped": M.pose_stamped_message(T, 2**40 + 7, "world"),
        "geometry_msgs/msg/TransformStamped": M.transform_stamped_message(T, 99, "world", "cam_optical"),
        "tf2_msgs/msg/TFMessage": M.tf_message([M.transform_stamped_message(T, 5, "a", "b")] * 3),
        "std_msgs/msg/String": {"data": "héllo wörld"},
    }


def test_wire_format_by_hand():
    """Alignment counts from the end of the encapsulation header; strings carry their NUL."""
    definition = "uint8 a\nfloat64 b\nstring s\nint16[] v\nuint32[2] f\n"
    data = message_encoder("pkg/msg/T", definition)({"a": 1, "b": 2.5, "s": "hi", "v": [-1, 2], "f": [7, 8]})
    expected = (
        HEADER
        + b"\x01" + b"\x00" * 7  # uint8, padded to the float64
        + struct.pack("<d", 2.5)
        + struct.pack("<I", 3) + b"hi\x00"  # length includes the NUL
        + b"\x00"  # align the sequence count to 4
        + struct.pack("<I", 2) + struct.pack("<2h", -1, 2)
        + struct.pack("<2I", 7, 8)  # fixed array: no count
    )  # fmt: skip
    assert data == expected


def test_constants_defaults_nesting_bounds_and_empty_messages_decode():
    definition = (
        "# a comment\n"
        "int32 LIMIT=5  # a constant is not on the wire\n"
        'string NAME="a#b"\n'
        "int32 x 7  # default\n"
        "string<=8 label 'lbl'\n"
        "pkg/Inner[2] pair\n"
        "Inner[<=3] some\n"
        "pkg/Empty nothing\n"
        + "=" * 80 + "\nMSG: pkg/Inner\nfloat32 w\nbool flag\n"
        + "=" * 80 + "\nMSG: pkg/Empty\n"
    )  # fmt: skip
    message = {"pair": [{"w": 1.5, "flag": True}, {"w": -2.0}], "some": [{"w": 3.0}]}
    decoded = _decode("pkg/msg/Outer", definition, message_encoder("pkg/msg/Outer", definition)(message))
    assert decoded.x == 7 and decoded.label == "lbl"
    assert [(p.w, p.flag) for p in decoded.pair] == [(1.5, True), (-2.0, False)]
    assert [s.w for s in decoded.some] == [3.0]


@pytest.mark.parametrize("type_name", sorted(_recorded_messages()))
def test_every_recorded_type_decodes_with_mcap_ros2s_public_decoder(type_name):
    message = _recorded_messages()[type_name]
    definition = message_definition(type_name)
    decoded = _decode(type_name, definition, message_encoder(type_name, definition)(message))
    if type_name == "sensor_msgs/msg/Image":
        assert bytes(decoded.data) == message["data"] and decoded.step == message["step"]
    elif type_name == "sensor_msgs/msg/CameraInfo":
        assert list(decoded.k) == message["k"] and list(decoded.d) == message["d"]
        assert decoded.distortion_model == "plumb_bob" and decoded.header.frame_id == "cam_optical"
    elif type_name == "geometry_msgs/msg/PoseStamped":
        assert decoded.header.stamp.sec == message["header"]["stamp"]["sec"]
        assert decoded.pose.position.x == message["pose"]["position"]["x"]
    elif type_name == "tf2_msgs/msg/TFMessage":
        assert [t.child_frame_id for t in decoded.transforms] == ["b"] * 3
    elif type_name == "std_msgs/msg/String":
        assert decoded.data == "héllo wörld"
    else:
        assert decoded.child_frame_id == "cam_optical"


def test_rclpy_deserializes_our_bytes_to_the_same_message():
    require_module("rclpy")  # fails under CAMCAL_REQUIRE_ROS=1
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import CameraInfo

    message = _recorded_messages()["sensor_msgs/msg/CameraInfo"]
    definition = message_definition("sensor_msgs/msg/CameraInfo")
    ours = message_encoder("sensor_msgs/msg/CameraInfo", definition)(message)
    ros = deserialize_message(ours, CameraInfo)
    assert list(ros.k) == message["k"] and list(ros.p) == message["p"] and ros.width == 640
    # and the same length as rclpy's own bytes (padding bytes may differ; ENVIRONMENT.md)
    assert len(serialize_message(ros)) == len(ours)


def test_values_that_do_not_fit_name_the_field():
    definition = message_definition("sensor_msgs/msg/CameraInfo")
    encode = message_encoder("sensor_msgs/msg/CameraInfo", definition)
    message = _recorded_messages()["sensor_msgs/msg/CameraInfo"]
    with pytest.raises(InvalidInputError, match=r"CameraInfo\.k must have exactly 9 elements, got 8"):
        encode({**message, "k": message["k"][:8]})
    with pytest.raises(InvalidInputError, match=r"CameraInfo\.width .* does not fit uint32"):
        encode({**message, "width": -1})
    with pytest.raises(InvalidInputError, match=r"CameraInfo\.distortion_model must be a string"):
        encode({**message, "distortion_model": 5})
    bounded = message_encoder("pkg/msg/B", "int8[<=2] v\nstring<=3 s\n")
    with pytest.raises(InvalidInputError, match="more than its bound of 2"):
        bounded({"v": [1, 2, 3]})
    with pytest.raises(InvalidInputError, match="longer than its bound of 3"):
        bounded({"s": "four"})
    with pytest.raises(ConfigurationError, match="wstring"):
        message_encoder("pkg/msg/W", "wstring w\n")
    with pytest.raises(ConfigurationError, match="MSG: pkg/Missing"):
        message_encoder("pkg/msg/N", "pkg/Missing m\n")({})


# ----------------------------------------------------------------------------- every primitive, any order

_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}
_VALUES = {
    **{base: st.integers(*bounds) for base, bounds in _RANGES.items()},
    "bool": st.booleans(),
    "float32": st.floats(width=32, allow_nan=False),
    "float64": st.floats(allow_nan=False),
    "string": st.text(alphabet=st.characters(blacklist_categories=["Cs"], blacklist_characters="\x00"), max_size=6),
}


@st.composite
def definitions_and_messages(draw):
    """A random flat definition (every primitive as scalar, sequence or fixed array, in any order) and a message."""
    fields = draw(st.lists(st.tuples(st.sampled_from(sorted(_VALUES)), st.sampled_from(["", "[]", "[3]"])),
                           min_size=1, max_size=8))  # fmt: skip
    lines, message = [], {}
    for i, (base, suffix) in enumerate(fields):
        lines.append(f"{base}{suffix} f{i}")
        if suffix == "":
            message[f"f{i}"] = draw(_VALUES[base])
        else:
            size = 3 if suffix == "[3]" else draw(st.integers(0, 4))
            message[f"f{i}"] = draw(st.lists(_VALUES[base], min_size=size, max_size=size))
    return "\n".join(lines) + "\n", message


@fuzz(200)
@given(definitions_and_messages())
def test_random_definitions_round_trip_through_the_public_decoder(case):
    """Alignment of every primitive after every other one, exact values (float32 values representable)."""
    definition, message = case
    decoded = _decode("pkg/msg/R", definition, message_encoder("pkg/msg/R", definition)(message))
    for name, value in message.items():
        got = getattr(decoded, name)
        assert (list(got) if isinstance(value, list) else got) == value, (definition, name)
