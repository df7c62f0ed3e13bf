"""Recordings as rosbag2 writes them: its own fixtures, the fastwrite preset, per-message compression.

``rosbag2/`` of the shared data folder (the ``shared_data`` fixture) holds bags from ros2/rosbag2's test suite, written by
its C++ storage plugin (libmcap) and by the Go mcap writer (see its README).
The fastwrite preset writes no chunks, and ``compression_mode: message`` zstd-
compresses each message's data; both must be read, streaming, not reported as
damage.
"""

from __future__ import annotations

import gc
import tracemalloc

import pytest
import yaml
from availability import REQUIRE_SHARED_DATA, skip_or_fail

from camcal_ros.bag.reader import REORDER_WINDOW_BYTES, BagReader
from camcal_ros.bag.schemas import message_definition
from camcal_ros.bag.writer import parse_offered_qos
from camcal_ros.core.errors import ConfigurationError, FileFormatError


@pytest.fixture(scope="module")
def rosbag2_dir(shared_data):
    path = shared_data / "rosbag2"
    if not path.is_dir():
        skip_or_fail(f"{path} does not exist", REQUIRE_SHARED_DATA)
    return path


def _expected_counts(folder) -> dict[str, int]:
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}


@pytest.mark.parametrize("name", ["talker", "wbag", "cdr_test"])
def test_rosbag2_bags_give_every_message_metadata_yaml_counts(rosbag2_dir, name):
    folder = rosbag2_dir / name
    reader = BagReader(folder)
    counts: dict[str, int] = {}
    times = []
    for message in reader.messages():
        counts[message.topic] = counts.get(message.topic, 0) + 1
        times.append(message.log_time_ns)
    expected = _expected_counts(folder)
    assert counts == {topic: n for topic, n in expected.items() if n}
    assert times == sorted(times) and len(times) == reader.bag_metadata["message_count"]
    # the summary's counts agree with metadata.yaml, and every type is named
    topics = reader.topics()
    assert {t: i.message_count for t, i in topics.items()} == expected
    assert all(i.type_name.count("/") == 2 for i in topics.values())


def test_rosbag2_message_contents(rosbag2_dir):
    talker = [m.message.data for m in BagReader(rosbag2_dir / "talker").messages(["/topic"])]
    assert talker == [f"Hello, world! {i}" for i in range(10)]
    split = list(BagReader(rosbag2_dir / "wbag").messages(["AAA"]))
    assert len(split) == 804 and split[0].message.data.startswith("Hello, world!")
    cdr = list(BagReader(rosbag2_dir / "cdr_test").messages())
    basic = [m.message for m in cdr if m.topic == "/test_topic"]
    arrays = [m.message for m in cdr if m.topic == "/array_topic"]
    assert [b.int32_value for b in basic] == [123] * 3
    assert all(list(a.bool_values) == [True, False, True] and a.string_values[0] == "Complex Hello1" for a in arrays)


def test_a_folder_without_metadata_yaml_reads_its_files_in_order(rosbag2_dir):
    reader = BagReader(rosbag2_dir / "multiple_files")
    assert [p.name for p in reader.files] == [f"multiple_files_{i}.mcap" for i in range(3)]
    messages = list(reader.messages())
    assert len(messages) == reader.topics()["/chatter"].message_count == 3177
    assert [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)


def test_qos_profiles_and_type_hashes_of_every_writer_parse(rosbag2_dir):
    seen_hash = False
    for folder in sorted(p for p in rosbag2_dir.iterdir() if p.is_dir()):
        for topic, info in BagReader(folder).topics().items():
            for profile in parse_offered_qos(info.offered_qos_profiles):
                assert profile["reliability"] in ("reliable", "best_effort", "system_default"), (folder, topic)
                assert profile["durability"] in ("volatile", "transient_local", "system_default"), (folder, topic)
            if info.type_hash:
                seen_hash = True
                assert info.type_hash.startswith("RIHS01_") and len(info.type_hash) == 7 + 64
    assert seen_hash  # topics_and_services carries topic_type_hash


def test_service_event_topics_with_srv_text_schemas_are_named_not_called_damage(rosbag2_dir):
    path = rosbag2_dir / "topics_and_services"
    reader = BagReader(path)
    topics = reader.topics()
    plain = [t for t, i in topics.items() if "/srv/" not in i.type_name]
    assert sum(1 for _ in reader.messages(plain)) == sum(topics[t].message_count or 0 for t in plain) == 7
    with pytest.raises(ConfigurationError, match=r"AddTwoInts_Event cannot be decoded.*\.srv text.*decoder='raw'"):
        list(reader.messages())
    raw = list(BagReader(path, decoder="raw").messages(["/add_two_ints/_service_event"]))
    assert len(raw) == 6 and all(m.message[:2] == b"\x00\x01" for m in raw)


# ----------------------------------------------------------------------------- fastwrite (no chunks)


def _write_unchunked(path, n: int, size: int) -> None:
    from mcap.writer import Writer

    from camcal_ros.bag.cdr import message_encoder

    encode = message_encoder("sensor_msgs/msg/Image", message_definition("sensor_msgs/msg/Image"))
    with open(path, "wb") as stream:
        writer = Writer(stream, use_chunking=False)  # what rosbag2's fastwrite preset writes
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(
            "sensor_msgs/msg/Image", "ros2msg", message_definition("sensor_msgs/msg/Image").encode()
        )
        channel = writer.register_channel("/camera/image_raw", "cdr", schema)
        for i in range(n):
            data = bytes([i % 251]) * size
            cdr = encode(
                {"header": {"stamp": {"sec": i, "nanosec": 0}}, "height": 1, "width": size, "encoding": "mono8",
                 "step": size, "data": data}
            )  # fmt: skip
            writer.add_message(channel, log_time=i * 1000, data=cdr, publish_time=i * 1000, sequence=i)
        writer.finish()


def test_an_unchunked_recording_streams_in_bounded_memory(tmp_path):
    """96 MB of 1 MB images without chunks: the read holds a bounded window, not the file.

    tracemalloc counts every Python allocation (the message bytes included);
    the peak must stay below the reorder window plus a few messages, far below
    the file (before the fix the reader queued the whole file: peak > file size).
    """
    path = tmp_path / "fastwrite.mcap"
    n, size = 96, 1 << 20
    _write_unchunked(path, n, size)
    assert path.stat().st_size > n * size
    reader = BagReader(path, decoder="raw")
    gc.collect()
    tracemalloc.start()
    try:
        count = 0
        last = -1
        for message in reader.messages():
            assert message.log_time_ns > last and len(message.message) > size
            last = message.log_time_ns
            count += 1
            del message
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == n
    bound = REORDER_WINDOW_BYTES + 8 * size
    assert bound < path.stat().st_size / 2  # the check can fail: the window is much smaller than the file
    assert peak < bound, f"peak {peak / 2**20:.0f} MB while reading a {path.stat().st_size / 2**20:.0f} MB file"


# ----------------------------------------------------------------------------- compression_mode: message


def _write_per_message_zstd(folder, n: int = 12, with_metadata: bool = True) -> list[str]:
    """A rosbag2 bag whose message data are zstd frames (rosbag2's ``compression_mode: message``)."""
    import zstandard
    from mcap.writer import CompressionType, Writer

    from camcal_ros.bag.cdr import message_encoder

    folder.mkdir()
    definition = message_definition("std_msgs/msg/String")
    encode = message_encoder("std_msgs/msg/String", definition)
    texts = [f"message {i} " + "x" * i for i in range(n)]
    with open(folder / "bag_0.mcap", "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)  # rosbag2 does not compress chunks twice
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", definition.encode())
        channel = writer.register_channel("/chatter", "cdr", schema)
        compressor = zstandard.ZstdCompressor()
        for i, text in enumerate(texts):
            writer.add_message(channel, log_time=i, data=compressor.compress(encode({"data": text})), publish_time=i)
        writer.finish()
    if with_metadata:
        (folder / "metadata.yaml").write_text(
            yaml.safe_dump(
                {
                    "rosbag2_bagfile_information": {
                        "version": 5,
                        "storage_identifier": "mcap",
                        "relative_file_paths": ["bag_0.mcap"],
                        "compression_format": "zstd",
                        "compression_mode": "MESSAGE",
                        "message_count": n,
                    }
                }
            )
        )
    return texts


@pytest.mark.parametrize("with_metadata", [True, False], ids=["metadata_yaml", "file_alone"])
def test_per_message_compression_is_read_not_reported_as_damage(tmp_path, with_metadata):
    texts = _write_per_message_zstd(tmp_path / "bag", with_metadata=with_metadata)
    source = tmp_path / "bag" if with_metadata else tmp_path / "bag" / "bag_0.mcap"
    assert [m.message.data for m in BagReader(source).messages()] == texts
    raw = [m.message for m in BagReader(source, decoder="raw").messages()]
    assert all(r.startswith(b"\x00\x01\x00\x00") for r in raw)  # raw gives the CDR, decompressed


def test_per_message_compression_with_another_format_is_a_clear_error(tmp_path):
    _write_per_message_zstd(tmp_path / "bag")
    metadata = tmp_path / "bag" / "metadata.yaml"
    metadata.write_text(metadata.read_text().replace("compression_format: zstd", "compression_format: lzma"))
    with pytest.raises(FileFormatError, match="compressed with 'lzma'; only rosbag2's zstd"):
        BagReader(tmp_path / "bag")
