"""Schema texts and channel metadata match what rosbag2 writes.

rosbag2 (``LocalMessageDefinitionSource``) stores a type's ``.msg`` text, then
each dependency once, depth first in sorted order, each after an 80-``=`` line and
``MSG: pkg/Type``. A reader such as Foxglove or ``mcap_ros2`` rebuilds the types
from that text, so a wrong order, a missing or a repeated block breaks decoding
in other tools. The checks below use their own line-based parser (not the
library's regex) so that a shared mistake cannot hide.
"""

from __future__ import annotations

import copy
import hashlib
import json

import pytest
import yaml
from availability import REQUIRE_ROS, skip_or_fail

from camcal_ros.bag import schemas
from camcal_ros.bag.writer import QosProfile, offered_qos_yaml, parse_offered_qos

TYPES = [
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/CameraInfo",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "std_msgs/msg/String",
]
PRIMITIVES = {
    "bool",
    "byte",
    "char",
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "string",
    "wstring",
}


def _field_types(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, by plain line parsing."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        type_token = line.split()[0]  # constants have primitive types: skipped below
        base = type_token.split("[", 1)[0].split("<=", 1)[0]
        if base in PRIMITIVES:
            continue
        out.append(base if "/" in base else f"{package}/{base}")
    return sorted(set(out))


def _expected_blocks(root: str, source: str) -> list[tuple[str, str]]:
    """[(name, text)] in rosbag2 order, built from the .msg files directly."""
    seen: set[str] = set()
    blocks = []

    def visit(name: str) -> None:
        package = name.split("/")[0]
        text = schemas.msg_text(name, source)
        blocks.append((name, text))
        for dependency in _field_types(text, package):
            if dependency not in seen:
                seen.add(dependency)
                visit(dependency)

    visit(root)
    return blocks


def _assemble(blocks: list[tuple[str, str]]) -> str:
    text = blocks[0][1]
    for name, body in blocks[1:]:
        text += "\n" + "=" * 80 + "\n" + f"MSG: {name}\n" + body
    return text


def _installed(type_name: str) -> bool:
    return schemas.installed_msg_path(type_name) is not None


@pytest.mark.parametrize("type_name", TYPES)
@pytest.mark.parametrize("source", ["shipped", "installed"])
def test_definition_follows_rosbag2_rules(type_name, source):
    if source == "installed" and not _installed(type_name):
        skip_or_fail(f"{type_name} is not installed in this environment", REQUIRE_ROS)
    text = schemas.message_definition(type_name, source)
    assert text == _assemble(_expected_blocks(type_name, source))
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert len(names) == len(set(names)), "a dependency appears twice"


def test_image_definition_is_the_2232_bytes_rosbag2_writes():
    text = schemas.message_definition("sensor_msgs/msg/Image", "shipped")
    assert len(text.encode("utf-8")) == 2232
    assert [line for line in text.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]


def _declarations(text: str) -> list[str]:
    """The definition without comments and blank lines: what a decoder reads."""
    lines = (line.split("#", 1)[0].rstrip() for line in text.splitlines())
    return [line for line in lines if line]


def _ros_distro_is_kilted() -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ros-rclpy").startswith("9.")
    except PackageNotFoundError:
        return False


@pytest.mark.parametrize("type_name", TYPES)
def test_shipped_texts_equal_the_installed_ros_definitions(type_name):
    """The copies for pip users are Kilted's ROS files byte for byte; on Jazzy they declare
    the same fields (its builtin_interfaces/Time differs in a comment only)."""
    if not _installed(type_name):
        skip_or_fail(f"{type_name} is not installed in this environment", REQUIRE_ROS)
    shipped = schemas.message_definition(type_name, "shipped")
    installed = schemas.message_definition(type_name, "installed")
    assert _declarations(shipped) == _declarations(installed)
    if _ros_distro_is_kilted():
        assert shipped == installed


def test_shared_dependencies_are_listed_once_depth_first():
    """PoseStamped: Pose (then its Point, Quaternion) before std_msgs/Header (then Time)."""
    text = schemas.message_definition("geometry_msgs/msg/PoseStamped", "shipped")
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == [
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "std_msgs/Header",
        "builtin_interfaces/Time",
    ]


def test_mcap_ros2_parses_every_definition():
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    for type_name in TYPES:
        text = schemas.message_definition(type_name, "shipped")
        schema = Schema(id=1, name=type_name, encoding="ros2msg", data=text.encode())
        assert callable(DecoderFactory().decoder_for("cdr", schema))


def test_unknown_type_raises_configuration_error():
    from camcal_ros.core.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="no .msg definition"):
        schemas.message_definition("sensor_msgs/msg/NoSuchType", "shipped")
    with pytest.raises(ConfigurationError, match="pkg/msg/Type"):
        schemas.message_definition("Image")


def _rihs01(description: dict) -> str:
    """RIHS01 as rosidl_generator_type_description computes it (defaults excluded)."""
    hashable = copy.deepcopy(description)
    for field in hashable["type_description"]["fields"]:
        field.pop("default_value", None)
    for referenced in hashable["referenced_type_descriptions"]:
        for field in referenced["fields"]:
            field.pop("default_value", None)
    return "RIHS01_" + hashlib.sha256(json.dumps(hashable, separators=(", ", ": ")).encode()).hexdigest()


@pytest.mark.parametrize("type_name", TYPES)
def test_shipped_type_hashes_equal_the_ros_type_support(type_name):
    path = schemas.installed_msg_path(type_name)
    if path is None or not path.with_suffix(".json").is_file():
        skip_or_fail(f"{type_name} type description not installed", REQUIRE_ROS)
    description = json.loads(path.with_suffix(".json").read_text())
    installed = next(h["hash_string"] for h in description["type_hashes"] if h["type_name"] == type_name)
    assert schemas._SHIPPED_TYPE_HASHES[type_name] == installed
    assert _rihs01(description["type_description_msg"]) == installed
    assert schemas.type_hash(type_name) == installed


def test_tf_message_hash_is_derived_from_transform_stamped():
    """tf2_msgs may be absent; its hash follows from TransformStamped's description."""
    path = schemas.installed_msg_path("geometry_msgs/msg/TransformStamped")
    if path is None:
        skip_or_fail("geometry_msgs type descriptions not installed", REQUIRE_ROS)
    stamped = json.loads(path.with_suffix(".json").read_text())["type_description_msg"]
    unbounded_sequence_of_nested = 1 + 144  # FieldType.NESTED_TYPE + UNBOUNDED_SEQUENCE offset
    top = {
        "type_name": "tf2_msgs/msg/TFMessage",
        "fields": [
            {
                "name": "transforms",
                "type": {
                    "type_id": unbounded_sequence_of_nested,
                    "capacity": 0,
                    "string_capacity": 0,
                    "nested_type_name": "geometry_msgs/msg/TransformStamped",
                },
                "default_value": "",
            }
        ],
    }
    referenced = sorted(
        [stamped["type_description"], *stamped["referenced_type_descriptions"]], key=lambda d: d["type_name"]
    )
    expected = _rihs01({"type_description": top, "referenced_type_descriptions": referenced})
    assert schemas._SHIPPED_TYPE_HASHES["tf2_msgs/msg/TFMessage"] == expected


def test_offered_qos_yaml_is_rosbag2s_layout():
    """yaml-cpp's dump of rosbag2's encoder (metadata version 9): names, sec/nsec, no final newline."""
    text = offered_qos_yaml(
        [
            QosProfile(
                reliability="best_effort",
                durability="transient_local",
                depth=1,
                history="keep_last",
                deadline_ns=1_500_000_000,
            )
        ]
    )
    lines = text.split("\n")
    assert lines[0] == "- history: keep_last"
    assert all(line.startswith("  ") for line in lines[1:])
    assert not text.endswith("\n")
    loaded = yaml.safe_load(text)
    assert loaded == [
        {
            "history": "keep_last",
            "depth": 1,
            "reliability": "best_effort",
            "durability": "transient_local",
            "deadline": {"sec": 1, "nsec": 500_000_000},
            "lifespan": {"sec": 9223372036, "nsec": 854775807},
            "liveliness": "automatic",
            "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
            "avoid_ros_namespace_conventions": False,
        }
    ]
    assert offered_qos_yaml([]) == "[]"


def test_offered_qos_of_older_rosbag2_versions_is_understood():
    """Humble/Iron wrote policies as integers (metadata version <= 8)."""
    legacy = (
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
        "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
        "  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n"
        "  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
        "  avoid_ros_namespace_conventions: false"
    )
    (profile,) = parse_offered_qos(legacy)
    assert profile["history"] == "unknown"
    assert profile["reliability"] == "reliable"
    assert profile["durability"] == "volatile"
    assert profile["liveliness"] == "automatic"
    assert profile["deadline"] is None  # Foxy-era Fast DDS "infinite"
    assert profile["lifespan"] == 0
    round_trip = parse_offered_qos(offered_qos_yaml([QosProfile()]))
    assert round_trip[0]["reliability"] == "reliable" and round_trip[0]["deadline"] is None
