"""Fuzzing the recording reader: a damaged bag gives its intact messages, then a RecordingError.

A recorder killed mid-write, a copy cut short, a flipped bit on an SD card,
a ``metadata.yaml`` edited by hand: :class:`~camcal_ros.bag.reader.BagReader`
must deliver every message it can prove intact (chunk CRCs), never a
corrupted one, raise only the documented :class:`~camcal_ros.core.errors.FileFormatError`
family (``RecordingError`` for damage), and never hang -- each read here is
bounded by an alarm.

Profiles: ``CAMCAL_FUZZ_PROFILE=ci`` (default) or ``long`` (``bench/fuzz_long.py``); see ``fuzz_settings.py``.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import shutil
import signal
import struct
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from fuzz_settings import fuzz
from hypothesis import given
from hypothesis import strategies as st

from camcal_ros.bag.messages import image_message, pose_stamped_message
from camcal_ros.bag.reader import BagReader, RecordingError
from camcal_ros.bag.writer import BagWriter
from camcal_ros.core.errors import FileFormatError

#: Longest a single read of a ~10 kB recording may take (it takes milliseconds).
READ_BOUND_S = 20.0


class ReadHung(Exception):
    """A read exceeded READ_BOUND_S: the reader loops or crawls on this input."""


@contextlib.contextmanager
def bounded(seconds: float = READ_BOUND_S):
    """Fail (rather than hang the suite) if the body runs longer than ``seconds``."""

    def expire(signum, frame):
        raise ReadHung(f"read took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ----------------------------------------------------------------------------- the recording

IMAGE_TOPIC, POSE_TOPIC = "/camera/image_raw", "/target_pose"
N_FRAMES = 10


def _record(path: Path, compression: str) -> None:
    rng = np.random.default_rng(21)
    with BagWriter(path, compression=compression, chunk_size=700) as writer:
        writer.add_metadata("camcal.ground_truth", {"json": '{"fx": 600.0}'})
        writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/Image")
        writer.add_topic(POSE_TOPIC, "geometry_msgs/msg/PoseStamped")
        for i in range(N_FRAMES):
            stamp = 1_000_000_000 + i * 100_000_000
            writer.write(IMAGE_TOPIC, image_message(rng.integers(0, 256, (6, 8), dtype=np.uint8), stamp, "cam"))
            T = np.eye(4)
            T[:3, 3] = rng.normal(size=3)
            writer.write(POSE_TOPIC, pose_stamped_message(T, stamp + 1, "world"))


_DIR = Path(tempfile.mkdtemp(prefix="camcal-fuzz-mcap-"))
atexit.register(shutil.rmtree, _DIR, ignore_errors=True)
RECORDINGS: dict[str, bytes] = {}
for _compression in ("none", "zstd", "lz4"):
    _record(_DIR / f"{_compression}.mcap", _compression)
    RECORDINGS[_compression] = (_DIR / f"{_compression}.mcap").read_bytes()


def _messages(path: Path, decoder: str = "raw"):
    """(topic, log_time_ns, payload) of every message, in delivery order (raises what the reader raises)."""
    with bounded():
        return [
            (m.topic, m.log_time_ns, bytes(m.message) if decoder == "raw" else m.message)
            for m in BagReader(path, decoder=decoder).messages()
        ]


ORIGINAL = {name: _messages(_DIR / f"{name}.mcap") for name in RECORDINGS}


def chunk_layout(data: bytes) -> list[tuple[int, int]]:
    """(end offset, message count) of each chunk, from the MCAP framing and mcap's own chunk parser."""
    from mcap import records
    from mcap.data_stream import ReadDataStream
    from mcap.stream_reader import breakup_chunk

    layout, offset = [], 8
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        body = data[offset + 9 : offset + 9 + length]
        offset += 9 + length
        if opcode == 0x06:
            chunk = records.Chunk.read(ReadDataStream(io.BytesIO(body)))
            n = sum(isinstance(r, records.Message) for r in breakup_chunk(chunk))
            layout.append((offset, n))
        elif opcode == 0x0F:
            break
    return layout


LAYOUT = {name: chunk_layout(data) for name, data in RECORDINGS.items()}


def test_the_recording_is_what_the_properties_assume():
    for name, messages in ORIGINAL.items():
        assert len(messages) == 2 * N_FRAMES
        assert len(LAYOUT[name]) >= 4, "several chunks, so damage can fall between them"
        assert sum(n for _, n in LAYOUT[name]) == 2 * N_FRAMES
        assert [t for _, t, _ in messages] == sorted(t for _, t, _ in messages)


# ----------------------------------------------------------------------------- mutations


@st.composite
def mutations(draw, max_edits: int = 3):
    """(recording name, edits): printed as such when a property fails, not as 10 kB of bytes."""
    name = draw(st.sampled_from(sorted(RECORDINGS)))
    size = len(RECORDINGS[name])
    edits = []
    for _ in range(draw(st.integers(1, max_edits))):
        kind = draw(st.sampled_from(["flip", "byte", "insert", "delete", "truncate"]))
        offset = draw(st.integers(0, size - 1))
        value = {
            "flip": st.integers(0, 7),
            "byte": st.integers(0, 255),
            "insert": st.binary(min_size=1, max_size=16),
            "delete": st.integers(1, 16),
            "truncate": st.just(None),
        }[kind]
        edits.append((kind, offset, draw(value)))
    return name, edits


def apply_edits(name: str, edits) -> bytes:
    data = bytearray(RECORDINGS[name])
    for kind, offset, value in edits:
        if not data:
            break
        offset %= len(data)
        if kind == "flip":
            data[offset] ^= 1 << value
        elif kind == "byte":
            data[offset] = value
        elif kind == "insert":
            data[offset:offset] = value
        elif kind == "delete":
            del data[offset : offset + value]
        else:
            del data[offset:]
    return bytes(data)


def _write(data: bytes) -> Path:
    path = Path(tempfile.mkstemp(suffix=".mcap", dir=_DIR)[1])
    path.write_bytes(data)
    return path


def _read_everything(path: Path, decoder: str):
    """Every reader entry point a command uses; returns the messages (or the documented error)."""
    with bounded():
        reader = BagReader(path, decoder=decoder)
        reader.topics()
        reader.metadata()
        try:
            reader.ground_truth()
        except FileFormatError:
            pass  # documented: the ground-truth record is there but damaged
        delivered = []
        try:
            for m in reader.messages():
                delivered.append((m.topic, m.log_time_ns, bytes(m.message) if decoder == "raw" else m.message))
        except RecordingError as exc:
            assert exc.messages_recovered == len(delivered)
            assert str(exc).strip()
        return delivered


def _assert_documented(exc: BaseException) -> None:
    assert not isinstance(exc, ReadHung), str(exc)
    assert isinstance(exc, FileFormatError), f"undocumented {type(exc).__name__}: {str(exc)[:300]}"
    assert str(exc).strip()


# ----------------------------------------------------------------------------- properties


@fuzz(300)
@given(mutations())
def test_a_damaged_recording_raises_only_recording_errors_and_never_hangs(mutation):
    name, edits = mutation
    path = _write(apply_edits(name, edits))
    try:
        for decoder in ("raw", "mcap_ros2"):
            try:
                _read_everything(path, decoder)
            except Exception as exc:
                _assert_documented(exc)
    finally:
        path.unlink()


@fuzz(300)
@given(mutations())
def test_no_damaged_message_is_ever_delivered(mutation):
    """Every message delivered is byte-identical to one that was recorded (chunk CRCs)."""
    name, edits = mutation
    path = _write(apply_edits(name, edits))
    try:
        try:
            delivered = _messages(path)
        except RecordingError:
            return  # the partial list is checked by the next properties
        except Exception as exc:
            _assert_documented(exc)
            return
        assert not (Counter(delivered) - Counter(ORIGINAL[name])), "a message that was never recorded"
    finally:
        path.unlink()


@fuzz(200)
@given(st.sampled_from(sorted(RECORDINGS)), st.integers(0, 10**6))
def test_a_cut_recording_gives_every_message_of_its_complete_chunks(name, cut_seed):
    """A recorder killed mid-write: the messages of every chunk before the cut, in order, then the error."""
    data = RECORDINGS[name]
    cut = cut_seed % (len(data) + 1)
    path = _write(data[:cut])
    delivered: list = []
    try:
        with bounded():
            try:
                for m in BagReader(path, decoder="raw").messages():
                    delivered.append((m.topic, m.log_time_ns, bytes(m.message)))
            except RecordingError as exc:
                assert exc.messages_recovered == len(delivered)
    except FileFormatError:
        assert cut < 8, "only a file cut inside the magic is 'not MCAP'"
        return
    finally:
        path.unlink()
    complete = sum(n for end, n in LAYOUT[name] if end <= cut)
    assert delivered == ORIGINAL[name][: len(delivered)], "not a prefix of the recording"
    assert len(delivered) >= complete, f"cut at {cut}: {len(delivered)} delivered, {complete} were complete"


@fuzz(300)
@given(st.sampled_from(sorted(RECORDINGS)), st.integers(0, 10**6), st.integers(0, 7))
def test_messages_before_a_flipped_bit_are_delivered(name, offset_seed, bit):
    data = bytearray(RECORDINGS[name])
    offset = offset_seed % len(data)
    data[offset] ^= 1 << bit
    path = _write(bytes(data))
    delivered: list = []
    try:
        with bounded():
            try:
                for m in BagReader(path, decoder="raw").messages():
                    delivered.append((m.topic, m.log_time_ns, bytes(m.message)))
            except RecordingError:
                pass
    except FileFormatError:
        assert offset < 8, "only a damaged magic makes a recording unrecognisable"
        return
    finally:
        path.unlink()
    before = sum(n for end, n in LAYOUT[name] if end <= offset)
    assert Counter(ORIGINAL[name][:before]) <= Counter(delivered), (
        f"bit {bit} of byte {offset} flipped: the {before} messages of the chunks before it were not all delivered"
    )


# ----------------------------------------------------------------------------- rosbag2 folder metadata

_METADATA = {
    "rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": 1_000_000_000},
        "starting_time": {"nanoseconds_since_epoch": 1_000_000_000},
        "message_count": 2 * N_FRAMES,
        "topics_with_message_count": [],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": ["bag_0.mcap"],
        "files": [
            {
                "path": "bag_0.mcap",
                "starting_time": {"nanoseconds_since_epoch": 1_000_000_000},
                "duration": {"nanoseconds": 1_000_000_000},
                "message_count": 2 * N_FRAMES,
            }
        ],
    }
}

scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
values = st.recursive(
    scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3), max_leaves=8
)


@st.composite
def metadata_documents(draw):
    doc = yaml.safe_load(yaml.safe_dump(_METADATA))
    info = doc["rosbag2_bagfile_information"]
    for _ in range(draw(st.integers(1, 3))):
        target = draw(st.sampled_from(["info", "file", "root"]))
        if target == "root":
            doc["rosbag2_bagfile_information"] = info = draw(values) if draw(st.booleans()) else info
        elif target == "info" and isinstance(info, dict):
            key = draw(st.sampled_from(["storage_identifier", "files", "relative_file_paths", "version"]))
            info.pop(key) if draw(st.booleans()) and key in info else info.__setitem__(key, draw(values))
        elif target == "file" and isinstance(info, dict) and isinstance(info.get("files"), list) and info["files"]:
            entry = info["files"][0]
            if isinstance(entry, dict):
                key = draw(st.sampled_from(["path", "starting_time"]))
                entry.pop(key) if draw(st.booleans()) and key in entry else entry.__setitem__(key, draw(values))
            else:
                info["files"][0] = draw(values)
    return yaml.safe_dump(doc)


@fuzz(200)
@given(metadata_documents())
def test_a_damaged_metadata_yaml_is_a_file_format_error(text):
    folder = Path(tempfile.mkdtemp(dir=_DIR))
    (folder / "bag_0.mcap").write_bytes(RECORDINGS["zstd"])
    (folder / "metadata.yaml").write_text(text)
    try:
        with bounded():
            reader = BagReader(folder, decoder="raw")
            assert sum(1 for _ in reader.messages()) == 2 * N_FRAMES
    except Exception as exc:
        _assert_documented(exc)


# ----------------------------------------------------------------------------- pinned findings


def _corrupt_metadata_record(data: bytes, how: str) -> bytes:
    """Damage the camcal.ground_truth Metadata record (outside every chunk, so no CRC covers it)."""
    buffer = bytearray(data)
    name = buffer.find(b"camcal.ground_truth")
    assert name > 0
    if how == "name_length":
        buffer[name - 4 : name] = struct.pack("<I", 0xFFFF)  # the name claims to run past the record
    elif how == "opcode":
        buffer[name - 13] = 0x7F  # opcode, 8-byte length, 4-byte name length, name: now no known record
    else:
        buffer[name] = 0xFF  # not UTF-8
    return bytes(buffer)


@pytest.mark.parametrize("how", ["name_length", "utf8", "opcode"])
def test_a_damaged_metadata_record_in_an_intact_file_is_a_file_format_error(how):
    """With the summary intact, metadata() reads the record through its index, unguarded."""
    path = _write(_corrupt_metadata_record(RECORDINGS["none"], how))
    try:
        reader = BagReader(path, decoder="raw")
        assert len(list(reader.messages())) == 2 * N_FRAMES  # the messages themselves are fine
        with pytest.raises(FileFormatError) as info:
            reader.ground_truth()
        assert "metadata record 'camcal.ground_truth' is lost" in str(info.value) and len(str(info.value)) < 600
    finally:
        path.unlink()


@pytest.mark.parametrize(
    "files",
    [
        [["bag_0.mcap"]],
        [{"starting_time": {"nanoseconds_since_epoch": 1}}],
        [{"path": "bag_0.mcap", "starting_time": 5}],
    ],
    ids=["entry_is_a_list", "entry_without_path", "starting_time_not_a_mapping"],
)
def test_malformed_file_entries_in_metadata_yaml_are_file_format_errors(tmp_path, files):
    (tmp_path / "bag_0.mcap").write_bytes(RECORDINGS["zstd"])
    doc = yaml.safe_load(yaml.safe_dump(_METADATA))
    doc["rosbag2_bagfile_information"]["files"] = files
    (tmp_path / "metadata.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(FileFormatError, match=r"is not a rosbag2 metadata file: 'files\[0\]"):
        BagReader(tmp_path)
