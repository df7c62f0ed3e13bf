"""Reading real-world recordings: cut short, corrupted, split into a rosbag2 folder.

A recorder killed mid-run leaves a file without its summary; a bad disk flips
bytes. The user must get every message before the damage (to calibrate on) and
a message that says how much was lost -- never a crash, never silent loss.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from camcal_ros.bag import messages as M
from camcal_ros.bag.reader import BagReader, RecordingError, read_messages
from camcal_ros.bag.writer import BagWriter
from camcal_ros.core.errors import FileFormatError

START_NS = 1_600_000_000_000_000_000
PERIOD_NS = 50_000_000


def _write_recording(path, n_frames=40, first_frame=0, chunk_size=8 * 1024, seed=0):
    """Images (one or two per chunk) and poses; returns the (topic, stamp) list in time order."""
    rng = np.random.default_rng(seed)
    written = []
    with BagWriter(path, chunk_size=chunk_size) as bag:
        bag.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        bag.add_topic("/target_pose", "geometry_msgs/msg/PoseStamped")
        for i in range(first_frame, first_frame + n_frames):
            stamp = START_NS + i * PERIOD_NS
            bag.write("/target_pose", M.pose_stamped_message(np.eye(4), stamp - 1000, "world"))
            image = rng.integers(0, 256, size=(48, 64), dtype=np.uint8)  # incompressible: real chunk sizes
            bag.write("/camera/image_raw", M.image_message(image, stamp, "cam"))
            written += [("/target_pose", stamp - 1000), ("/camera/image_raw", stamp)]
    return written


def _chunks(path):
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), summary


def test_whole_file_streams_in_log_time_order(tmp_path):
    path = tmp_path / "whole.mcap"
    written = _write_recording(path)
    read = [(m.topic, m.log_time_ns) for m in read_messages(path)]
    assert read == written
    images = [m.log_time_ns for m in read_messages(path, topics=["/camera/image_raw"])]
    assert images == [s for t, s in written if t == "/camera/image_raw"]


@pytest.mark.parametrize("cut_fraction", [0.6, 0.33, 0.9])
def test_file_cut_short_yields_every_complete_chunk_then_says_so(tmp_path, cut_fraction):
    path = tmp_path / "cut.mcap"
    written = _write_recording(path)
    chunks, _ = _chunks(path)
    data = path.read_bytes()
    cut = int(cut_fraction * len(data))
    path.write_bytes(data[:cut])
    # messages whose chunk lies wholly before the cut are recoverable, no others
    complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    expected = sum(_count_in_chunk(data, c) for c in complete)
    got = []
    with pytest.raises(RecordingError) as info:
        for message in read_messages(path):
            got.append((message.topic, message.log_time_ns))
    assert got == written[: len(got)], "recovered messages must be the recording's first ones, in order"
    assert len(got) == expected
    error = info.value
    assert error.messages_recovered == len(got)
    assert error.truncated and "cut short" in str(error) and f"{len(got)} messages" in str(error)
    last_complete_end = max(c.chunk_start_offset + c.chunk_length for c in complete)
    assert last_complete_end <= error.offset < cut


def _count_in_chunk(data: bytes, chunk_index) -> int:
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    start = chunk_index.chunk_start_offset + 9
    chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start : start + chunk_index.chunk_length])))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


def test_damage_can_be_reported_to_a_callback_instead(tmp_path):
    path = tmp_path / "cut.mcap"
    written = _write_recording(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    errors = []
    got = list(read_messages(path, on_damage=errors.append))
    assert len(errors) == 1 and errors[0].messages_recovered == len(got) > 0
    assert [(m.topic, m.log_time_ns) for m in got] == written[: len(got)]


@pytest.mark.parametrize("damage", ["chunk data", "record length"])
def test_corrupt_bytes_mid_file_stop_at_the_damaged_chunk(tmp_path, damage):
    path = tmp_path / "corrupt.mcap"
    written = _write_recording(path)
    chunks, _ = _chunks(path)
    data = bytearray(path.read_bytes())
    victim = chunks[len(chunks) // 2]
    if damage == "chunk data":
        middle = victim.chunk_start_offset + victim.chunk_length // 2
        data[middle : middle + 16] = bytes(b ^ 0x5A for b in data[middle : middle + 16])
    else:  # an absurd record length in the chunk's header
        data[victim.chunk_start_offset + 1 : victim.chunk_start_offset + 9] = (2**40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    before = sum(_count_in_chunk(bytes(data), c) for c in chunks if c.chunk_start_offset < victim.chunk_start_offset)
    got = []
    with pytest.raises(RecordingError) as info:
        for message in BagReader(path).messages():
            got.append((message.topic, message.log_time_ns))
    assert got == written[:before]
    error = info.value
    assert error.offset == victim.chunk_start_offset and not error.truncated
    assert error.fraction == pytest.approx(victim.chunk_start_offset / len(data))
    assert f"damaged after {error.fraction:.0%}" in str(error) and f"{before} messages" in str(error)


def test_not_an_mcap_file_is_a_clear_error(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("hello")
    with pytest.raises(FileFormatError, match="not an MCAP file"):
        list(BagReader(path).messages())
    with pytest.raises(FileFormatError, match="does not exist"):
        BagReader(tmp_path / "missing.mcap")


def _metadata_yaml(folder, files, reverse_paths=False):
    """A rosbag2 (Jazzy, version 9) metadata.yaml for ``files`` [(name, start_ns, count)]."""
    relative = [name for name, _, _ in files]
    info = {
        "rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "mcap",
            "relative_file_paths": relative[::-1] if reverse_paths else relative,
            "duration": {"nanoseconds": 0},
            "starting_time": {"nanoseconds_since_epoch": files[0][1]},
            "message_count": sum(c for _, _, c in files),
            "topics_with_message_count": [],
            "compression_format": "",
            "compression_mode": "",
            # listed out of order on purpose: the reader must sort by starting_time
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": 1},
                    "message_count": count,
                }
                for name, start, count in (files[::-1] if reverse_paths else files)
            ],
            "custom_data": None,
            "ros_distro": "jazzy",
        }
    }
    (folder / "metadata.yaml").write_text(yaml.safe_dump(info))


def test_rosbag2_folder_with_two_files_reads_as_one_recording(tmp_path):
    folder = tmp_path / "rosbag2_2024_01_01-00_00_00"
    folder.mkdir()
    first = _write_recording(folder / "rosbag2_2024_01_01-00_00_00_0.mcap", n_frames=10, first_frame=0, seed=1)
    second = _write_recording(folder / "rosbag2_2024_01_01-00_00_00_1.mcap", n_frames=10, first_frame=10, seed=2)
    _metadata_yaml(
        folder,
        [
            ("rosbag2_2024_01_01-00_00_00_0.mcap", first[0][1], len(first)),
            ("rosbag2_2024_01_01-00_00_00_1.mcap", second[0][1], len(second)),
        ],
        reverse_paths=True,
    )
    reader = BagReader(folder)
    assert [p.name for p in reader.files] == [
        "rosbag2_2024_01_01-00_00_00_0.mcap",
        "rosbag2_2024_01_01-00_00_00_1.mcap",
    ]
    assert [(m.topic, m.log_time_ns) for m in reader.messages()] == first + second
    assert reader.topics()["/camera/image_raw"].message_count == 20


def test_damage_in_the_second_file_counts_the_whole_recording(tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    first = _write_recording(folder / "bag_0.mcap", n_frames=10, first_frame=0, seed=1)
    second = _write_recording(folder / "bag_1.mcap", n_frames=10, first_frame=10, seed=2)
    data = (folder / "bag_1.mcap").read_bytes()
    (folder / "bag_1.mcap").write_bytes(data[: len(data) // 2])
    size = (folder / "bag_0.mcap").stat().st_size + len(data) // 2
    got = []
    with pytest.raises(RecordingError) as info:
        for message in BagReader(folder).messages():  # no metadata.yaml: the recorder was killed
            got.append((message.topic, message.log_time_ns))
    assert got == (first + second)[: len(got)] and len(got) > len(first)
    assert info.value.fraction == pytest.approx((size - len(data) // 2 + info.value.offset) / size)


def test_folder_without_metadata_orders_files_by_their_index(tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    expected = []
    for index in (0, 1, 2, 10):  # "bag_10" sorts after "bag_2"
        expected += _write_recording(folder / f"bag_{index}.mcap", n_frames=2, first_frame=2 * index, seed=index)
    assert [(m.topic, m.log_time_ns) for m in BagReader(folder).messages()] == expected


def test_metadata_listing_a_missing_file_is_a_clear_error(tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    written = _write_recording(folder / "bag_0.mcap", n_frames=2)
    _metadata_yaml(folder, [("bag_0.mcap", written[0][1], 4), ("bag_1.mcap", written[-1][1] + 1, 4)])
    with pytest.raises(FileFormatError, match="bag_1.mcap"):
        BagReader(folder)


def test_topics_of_a_cut_file_are_still_listed(tmp_path):
    path = tmp_path / "cut.mcap"
    _write_recording(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    topics = BagReader(path).topics()
    assert set(topics) == {"/camera/image_raw", "/target_pose"}
    assert topics["/camera/image_raw"].type_name == "sensor_msgs/msg/Image"
    assert topics["/camera/image_raw"].message_count is None  # no summary: unknown


def test_metadata_written_first_survives_truncation(tmp_path):
    path = tmp_path / "gt.mcap"
    with BagWriter(path, chunk_size=4096) as bag:
        bag.add_metadata("camcal.ground_truth", {"json": '{"fx": 600.0}'})
        bag.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        for i in range(10):
            bag.write("/camera/image_raw", M.image_message(np.zeros((48, 64), np.uint8), START_NS + i, "cam"))
    assert BagReader(path).ground_truth() == {"fx": 600.0}
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert BagReader(path).ground_truth() == {"fx": 600.0}


def test_rosbag2_file_compressed_recording_is_read_whole_or_cut(tmp_path):
    """`ros2 bag record --compression-mode file` leaves <name>_0.mcap.zstd files."""
    zstandard = pytest.importorskip("zstandard")
    plain = tmp_path / "plain.mcap"
    written = _write_recording(plain, n_frames=150)  # several 128 KiB zstd blocks
    compressed = zstandard.ZstdCompressor().compress(plain.read_bytes())
    whole, cut = tmp_path / "bag_0.mcap.zstd", tmp_path / "cut_0.mcap.zstd"
    whole.write_bytes(compressed)
    cut.write_bytes(compressed[: len(compressed) // 2])
    assert [(m.topic, m.log_time_ns) for m in BagReader(whole).messages()] == written
    got = []
    with pytest.raises(RecordingError) as info:
        for message in BagReader(cut).messages():
            got.append((message.topic, message.log_time_ns))
    assert 0 < len(got) < len(written) and got == written[: len(got)]
    assert info.value.messages_recovered == len(got)
