"""The observation journal survives crashes: every view that was appended comes back, exactly.

What a user relies on: a session killed at any moment (SIGKILL, a crash, a
file cut anywhere) resumes with every view journaled before the failure, bit
for bit, and never with a damaged or invented one; a reset or a fresh start
is not undone by a later resume.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from fuzz_settings import fuzz
from hypothesis import given
from hypothesis import strategies as st

from camcal_ros.bag import journal
from camcal_ros.bag.journal import (
    EVENT_TOPIC,
    OBSERVATION_TOPIC,
    JournalWriter,
    journal_paths,
    load_journals,
    load_observations,
    next_journal_path,
    open_journal,
    parse_journal,
    read_journal,
    scan_journal,
)
from camcal_ros.core.errors import FileFormatError, InvalidInputError
from camcal_ros.core.observations import View

REPO_ROOT = Path(__file__).resolve().parents[1]
METADATA = {
    "target": {"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 0.025},
    "mode": "known_pose",
    "camera_name": "cam",
}


def make_view(rng: np.random.Generator, index: int, n_points: int = 54, pose: bool = True) -> View:
    """A view whose values use every bit of float64 (so 'exact' is a real claim)."""
    T = None
    if pose:
        T = np.eye(4)
        T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        T[:3, 3] = rng.normal(size=3)
    return View(
        object_points=np.column_stack([rng.uniform(0, 0.2, size=(n_points, 2)), np.zeros(n_points)]),
        image_points=rng.uniform(0, 640, size=(n_points, 2)) + rng.normal(size=(n_points, 2)) * 1e-9,
        ids=rng.permutation(10 * n_points + 1)[:n_points],
        image_size=(640, 480),
        stamp_ns=1_700_000_000_000_000_000 + index * 50_000_000,
        T_world_tracked=T,
        sharpness=float(rng.uniform(0.2, 1.0)),
        world_frame="world" if pose else "",
    )


def assert_same_view(a: View, b: View) -> None:
    """Bit-for-bit equality of every field (tobytes: distinguishes -0.0 and NaN payloads too)."""
    assert a.object_points.shape == b.object_points.shape
    assert a.object_points.tobytes() == b.object_points.tobytes()
    assert a.image_points.tobytes() == b.image_points.tobytes()
    assert a.ids.dtype == b.ids.dtype and a.ids.tobytes() == b.ids.tobytes()
    assert a.image_size == b.image_size
    assert a.stamp_ns == b.stamp_ns
    assert (a.T_world_tracked is None) == (b.T_world_tracked is None)
    if a.T_world_tracked is not None:
        assert a.T_world_tracked.tobytes() == b.T_world_tracked.tobytes()
    assert (np.isnan(a.sharpness) and np.isnan(b.sharpness)) or a.sharpness == b.sharpness
    assert a.world_frame == b.world_frame


def assert_prefix(recovered, written) -> None:
    assert len(recovered) <= len(written)
    for a, b in zip(recovered, written):
        assert_same_view(a, b)


def chunk_ends(data: bytes) -> list[int]:
    """End offsets of the Chunk records (opcode 0x06), by walking the MCAP framing directly.

    Independent of the journal reader: the test's own definition of "record fully written".
    """
    ends = []
    offset = 8
    while offset + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        offset += 9 + length
        if opcode == 0x06:
            ends.append(offset)
        if opcode == 0x0F:  # DataEnd
            break
    return ends


def write_journal(path: Path, views, **kwargs) -> bytes:
    with JournalWriter(path, METADATA, **kwargs) as writer:
        for view in views:
            writer.append(view)
    return path.read_bytes()


# ----------------------------------------------------------------------------- round trip


def test_round_trip_is_exact_and_a_standard_mcap_file(tmp_path):
    rng = np.random.default_rng(1)
    views = [make_view(rng, i, pose=bool(i % 2)) for i in range(30)]
    views.append(View(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int64), (1, 1), 0))  # empty view
    path = tmp_path / "journal_0001.mcap"
    write_journal(path, views)

    contents = scan_journal(path)
    assert contents.complete and contents.damage == ""
    assert contents.metadata == METADATA
    assert contents.views_recovered == len(views)
    for a, b in zip(contents.views, views):
        assert_same_view(a, b)

    # Any MCAP tool can read it through its summary: one message per view plus the start event.
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        by_topic = {summary.channels[i].topic: n for i, n in counts.items()}
        first = json.loads(next(m for _, c, m in reader.iter_messages(topics=[OBSERVATION_TOPIC])).data)
    assert topics == {OBSERVATION_TOPIC, EVENT_TOPIC}
    assert by_topic == {OBSERVATION_TOPIC: len(views), EVENT_TOPIC: 1}
    assert first["stamp_ns"] == views[0].stamp_ns


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def views(draw):
    n = draw(st.integers(0, 6))

    def arrays(cols):
        return st.lists(st.lists(finite, min_size=cols, max_size=cols), min_size=n, max_size=n)

    pose = draw(st.none() | st.lists(finite, min_size=16, max_size=16))
    return View(
        object_points=np.array(draw(arrays(3)), dtype=np.float64).reshape(n, 3),
        image_points=np.array(draw(arrays(2)), dtype=np.float64).reshape(n, 2),
        ids=np.array(draw(st.lists(st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n)), dtype=np.int64),
        image_size=(draw(st.integers(1, 2**31)), draw(st.integers(1, 2**31))),
        stamp_ns=draw(st.integers(-(2**70), 2**70)),
        T_world_tracked=None if pose is None else np.array(pose).reshape(4, 4),
        sharpness=draw(st.floats(allow_nan=True, allow_infinity=True)),
        world_frame=draw(st.text(max_size=12)),
    )


@fuzz(60)
@given(st.lists(views(), min_size=1, max_size=4))
def test_round_trip_of_arbitrary_views_is_exact(written):
    # -0.0, subnormals, 1e308, NaN/inf sharpness, unicode frames, 70-bit stamps
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "j.mcap"
        write_journal(path, written)
        recovered = read_journal(path)
    assert len(recovered) == len(written)
    for a, b in zip(recovered, written):
        assert_same_view(a, b)


# ----------------------------------------------------------------------------- cut files


@pytest.mark.slow  # 7 s on the 2-core machine (full suite, --durations)
def test_cut_at_every_byte_of_the_last_records_recovers_exactly_the_complete_ones(tmp_path):
    rng = np.random.default_rng(2)
    written = [make_view(rng, i, n_points=4) for i in range(6)]
    data = write_journal(tmp_path / "full.mcap", written)
    ends = chunk_ends(data)
    view_ends = ends[1:]  # chunk 0 holds the start event
    assert len(view_ends) == len(written)

    for cut in range(ends[-4] - 40, len(data) + 1):  # the last 3-4 views, the data end, summary, footer
        contents = parse_journal(data[:cut])
        expected = sum(1 for end in view_ends if end <= cut)
        assert contents.views_recovered == expected, f"cut at byte {cut}"
        assert_prefix(contents.views, written)
        assert bool(contents.damage) == (not contents.complete)


def test_cut_at_random_offsets_of_a_full_size_journal(tmp_path):
    rng = np.random.default_rng(3)
    written = [make_view(rng, i) for i in range(40)]
    data = write_journal(tmp_path / "full.mcap", written)
    view_ends = chunk_ends(data)[1:]
    cut_path = tmp_path / "cut.mcap"
    for cut in sorted(rng.integers(0, len(data) + 1, size=150)):
        cut_path.write_bytes(data[:cut])  # through a real file, as after a crash
        contents = scan_journal(cut_path)
        assert contents.views_recovered == sum(1 for end in view_ends if end <= cut), f"cut at byte {cut}"
        assert_prefix(contents.views, written)


def test_damaged_bytes_never_give_a_wrong_view(tmp_path):
    """Bit flips, overwritten, inserted or deleted bytes: always an exact prefix (CRC per view)."""
    rng = np.random.default_rng(4)
    written = [make_view(rng, i, n_points=8) for i in range(10)]
    data = write_journal(tmp_path / "full.mcap", written)
    for trial in range(400):
        buffer = bytearray(data)
        offset = int(rng.integers(0, len(buffer)))
        kind = trial % 4
        if kind == 0:
            buffer[offset] ^= 1 << int(rng.integers(0, 8))
        elif kind == 1:
            buffer[offset] = int(rng.integers(0, 256))
        elif kind == 2:
            buffer[offset:offset] = rng.bytes(int(rng.integers(1, 9)))
        else:
            del buffer[offset : offset + int(rng.integers(1, 9))]
        try:
            contents = parse_journal(bytes(buffer))
        except FileFormatError as exc:
            assert offset < 8 + 200, f"only damage at the very start may make it unrecognisable: {exc}"
            continue
        assert_prefix(contents.views, written)


def test_zeros_after_a_power_cut_end_the_journal_cleanly():
    """Some filesystems show the unwritten tail of a file as zeros after a power cut."""
    rng = np.random.default_rng(14)
    written = [make_view(rng, i) for i in range(5)]
    with tempfile.TemporaryDirectory() as directory:
        data = write_journal(Path(directory) / "j.mcap", written)
    cut = chunk_ends(data)[3]  # views 1-3 complete
    contents = parse_journal(data[:cut] + bytes(4096))
    assert contents.views_recovered == 3 and "opcode 0x00" in contents.damage
    assert_prefix(contents.views, written)


def test_empty_and_foreign_files(tmp_path):
    empty = tmp_path / "journal_0001.mcap"
    empty.write_bytes(b"")
    contents = scan_journal(empty)  # created, then killed before the header: an empty journal
    assert contents.views == () and contents.damage and not contents.barrier

    png = tmp_path / "picture.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(FileFormatError, match="not an MCAP file"):
        scan_journal(png)

    from camcal_ros.bag.writer import BagWriter

    bag = tmp_path / "recording.mcap"
    with BagWriter(bag, compression="none") as writer:
        writer.add_topic("/pose", "geometry_msgs/msg/PoseStamped")
        writer.write(
            "/pose",
            {
                "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "w"},
                "pose": {
                    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
            },
        )
    with pytest.raises(FileFormatError, match="not a camcal journal"):
        scan_journal(bag)


# ----------------------------------------------------------------------------- a killed writer

# The writer process: appends deterministic views, printing each index once append() returned.
_CHILD = r"""
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_journal import make_view
from camcal_ros.bag.journal import JournalWriter

path, period_s = sys.argv[2], float(sys.argv[3])
rng = np.random.default_rng(5)
writer = JournalWriter(path, {"mode": "planar"})
i = 0
while True:
    writer.append(make_view(rng, i))
    print(i, writer.views_synced, flush=True)
    i += 1
    if period_s:
        time.sleep(period_s)
"""


@pytest.mark.parametrize("period_s, kill_after", [(0.05, 30), (0.0, 300)], ids=["20_views_per_s", "burst"])
def test_sigkill_mid_stream_loses_no_acknowledged_view(tmp_path, period_s, kill_after):
    path = tmp_path / "journal_0001.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(Path(__file__).resolve().parent), str(path), str(period_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    acknowledged, synced = -1, 0
    try:
        for line in child.stdout:
            acknowledged, synced = (int(word) for word in line.split())
            if acknowledged + 1 >= kill_after:
                break
        os.kill(child.pid, signal.SIGKILL)  # mid-stream: it keeps appending until the signal lands
    finally:
        child.kill()
        _, stderr = child.communicate(timeout=30)
    assert acknowledged + 1 >= kill_after, f"writer died early: {stderr}"

    contents = scan_journal(path)
    rng = np.random.default_rng(5)
    expected = [make_view(rng, i) for i in range(contents.views_recovered)]
    assert_prefix(contents.views, expected)
    # Every view whose append() returned is there (the bound asked for is "at most the
    # last second lost": 20 views at 20 views/s; the journal loses none).
    assert contents.views_recovered >= acknowledged + 1
    assert not contents.complete and contents.damage
    # A SIGKILL keeps the page cache, so the views above would be there without any fsync;
    # the journal's own accounting shows the fsyncs happened: at 20 views/s, 30 views take
    # at least 1.5 s, longer than the 1 s fsync interval, so an fsync covered views mid-stream.
    assert synced <= acknowledged + 1
    if period_s:
        assert synced >= 1, f"no fsync within the stream: {synced} of {acknowledged + 1} views synced"


# ----------------------------------------------------------------------------- syncing


def test_an_idle_journal_is_fsynced_by_its_timer(tmp_path, monkeypatch):
    synced = threading.Event()
    real_fsync = os.fsync
    writer = JournalWriter(tmp_path / "j.mcap", METADATA, fsync_interval_s=0.2)

    def recording_fsync(fd):
        real_fsync(fd)
        if fd == writer._file.fileno():
            synced.set()

    monkeypatch.setattr(journal.os, "fsync", recording_fsync)
    writer._last_sync = journal.time.monotonic()  # the creation sync just happened: the next is deferred
    writer.append(make_view(np.random.default_rng(6), 0))
    try:
        assert synced.wait(timeout=20.0), "no fsync after the last append: a power cut would lose it"
    finally:
        writer.close()


def test_fsync_interval_zero_syncs_every_append(tmp_path, monkeypatch):
    calls = []
    real_fsync = os.fsync
    monkeypatch.setattr(journal.os, "fsync", lambda fd: (calls.append(fd), real_fsync(fd)))
    rng = np.random.default_rng(7)
    with JournalWriter(tmp_path / "j.mcap", METADATA, fsync_interval_s=0.0) as writer:
        before = len(calls)
        for i in range(5):
            writer.append(make_view(rng, i))
        assert len(calls) - before >= 5


def test_a_failed_write_stops_the_journal_and_keeps_what_it_had(tmp_path, monkeypatch):
    rng = np.random.default_rng(8)
    written = [make_view(rng, i) for i in range(4)]
    path = tmp_path / "j.mcap"
    writer = JournalWriter(path, METADATA, fsync_interval_s=0.0)
    for view in written[:3]:
        writer.append(view)

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(journal.os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space"):
        writer.append(written[3])
    with pytest.raises(OSError, match="open a new journal"):
        writer.append(written[3])
    monkeypatch.undo()
    writer.close()
    contents = scan_journal(path)
    assert contents.views_recovered >= 3
    assert_prefix(contents.views, written)


def test_concurrent_appends_keep_every_view(tmp_path):
    rng = np.random.default_rng(9)
    written = [make_view(rng, i, n_points=20) for i in range(120)]
    path = tmp_path / "j.mcap"
    with JournalWriter(path, METADATA) as writer:
        threads = [
            threading.Thread(target=lambda part: [writer.append(v) for v in part], args=(written[k::4],))
            for k in range(4)
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    contents = scan_journal(path)
    assert contents.complete and contents.views_recovered == len(written)
    recovered = {v.stamp_ns: v for v in contents.views}
    for view in written:
        assert_same_view(recovered[view.stamp_ns], view)


def test_writer_misuse_is_refused(tmp_path):
    path = tmp_path / "j.mcap"
    writer = JournalWriter(path, METADATA)
    with pytest.raises(InvalidInputError, match="takes a View"):
        writer.append({"image_points": []})
    with pytest.raises(FileExistsError):
        JournalWriter(path, METADATA)  # a journal is history: never overwritten
    writer.close()
    writer.close()
    writer.flush()  # harmless once closed
    with pytest.raises(InvalidInputError, match="closed"):
        writer.append(make_view(np.random.default_rng(0), 0))
    with pytest.raises(InvalidInputError, match="JSON"):
        JournalWriter(tmp_path / "k.mcap", {"bad": object()})
    with pytest.raises(InvalidInputError, match="fsync_interval_s"):
        JournalWriter(tmp_path / "l.mcap", fsync_interval_s=-1)


# ----------------------------------------------------------------------------- resume across files


def test_resume_reads_every_journal_in_number_order(tmp_path):
    rng = np.random.default_rng(10)
    batches = [[make_view(rng, 10 * k + i, n_points=6) for i in range(3)] for k in range(3)]
    for k, batch in enumerate(batches):
        with open_journal(tmp_path, METADATA, resumed=k > 0) as writer:
            for view in batch:
                writer.append(view)
    # number order, not name order: journal_0010 comes after journal_0009
    (tmp_path / "journal_0003.mcap").rename(tmp_path / "journal_0010.mcap")
    assert [p.name for p in journal_paths(tmp_path)] == ["journal_0001.mcap", "journal_0002.mcap", "journal_0010.mcap"]
    assert next_journal_path(tmp_path).name == "journal_0011.mcap"

    loaded = load_journals(tmp_path)
    assert_prefix(loaded.views, [v for batch in batches for v in batch])
    assert len(loaded.views) == 9 and loaded.metadata == METADATA and not loaded.damaged
    observations = load_observations(tmp_path)
    assert len(observations) == 9 and observations.metadata == METADATA


def test_a_crashed_journal_contributes_its_complete_views(tmp_path):
    rng = np.random.default_rng(11)
    first = [make_view(rng, i) for i in range(5)]
    second = [make_view(rng, 100 + i) for i in range(5)]
    write_journal(tmp_path / "journal_0001.mcap", first)
    data = write_journal(tmp_path / "journal_0002.mcap", second, resumed=True)
    ends = chunk_ends(data)
    (tmp_path / "journal_0002.mcap").write_bytes(data[: ends[3] + 17])  # killed while writing view 4
    loaded = load_journals(tmp_path)
    assert len(loaded.views) == 5 + 3
    assert_prefix(loaded.views, first + second)
    assert [Path(f.path).name for f in loaded.damaged] == ["journal_0002.mcap"]


def test_reset_and_fresh_start_are_not_undone_by_a_resume(tmp_path):
    rng = np.random.default_rng(12)
    views = [make_view(rng, i, n_points=6) for i in range(8)]
    with open_journal(tmp_path, METADATA) as writer:
        writer.append(views[0])
        writer.append(views[1])
        writer.append_reset()  # the user cleared a bad start
        writer.append(views[2])
    assert_prefix(load_journals(tmp_path).views, [views[2]])
    assert len(load_journals(tmp_path).views) == 1

    with open_journal(tmp_path, METADATA, resumed=True) as writer:
        writer.append(views[3])
    assert len(load_journals(tmp_path).views) == 2

    with open_journal(tmp_path, METADATA, resumed=False) as writer:  # resume: false
        writer.append(views[4])
    loaded = load_journals(tmp_path)
    assert len(loaded.views) == 1
    assert_same_view(loaded.views[0], views[4])

    # A journal cut before its start event (killed while opening) is no barrier.
    next_journal_path(tmp_path).write_bytes(b"\x89MCAP0\r")
    assert len(load_journals(tmp_path).views) == 1


def test_journals_of_different_targets_are_not_mixed(tmp_path):
    rng = np.random.default_rng(13)
    with open_journal(tmp_path, METADATA) as writer:
        writer.append(make_view(rng, 0))
    other = dict(METADATA, target={"pattern": "chessboard", "cols": 7, "rows": 5, "square_size": 0.03})
    with open_journal(tmp_path, other, resumed=True) as writer:
        writer.append(make_view(rng, 1))
    with pytest.raises(FileFormatError, match="different targets"):
        load_journals(tmp_path)


def test_open_journal_creates_the_directory_and_a_fresh_file(tmp_path):
    directory = tmp_path / "out" / "session"
    with open_journal(directory, METADATA) as a, open_journal(directory, METADATA) as b:
        assert a.path != b.path  # two writers never share a file
    assert [p.name for p in journal_paths(directory)] == ["journal_0001.mcap", "journal_0002.mcap"]
    assert journal_paths(tmp_path / "missing") == []


def test_a_full_disk_stops_the_node_journal_with_advice_that_works_and_keeps_its_count(tmp_path, monkeypatch):
    """ENOSPC: the advice used to be "call /camcal/save", which cannot work on a full disk;
    views_written dropped to 0 once the journal stopped."""
    import errno

    from camcal_ros.ros.journal_keeper import JournalKeeper

    warnings: list[str] = []
    keeper = JournalKeeper(True, tmp_path, METADATA, False, [], list, warnings.append, "/camcal/save")
    rng = np.random.default_rng(9)
    keeper.append(make_view(rng, 0))
    assert keeper.info()["views_written"] == 1 and keeper.info()["path"]

    def full(self, view):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(JournalWriter, "append", full)
    keeper.append(make_view(rng, 1))
    assert "the disk is full: free space there, then call /camcal/save to keep them" in warnings[-1]
    info = keeper.info()
    assert info["views_written"] == 1 and "No space left" in info["error"]
    keeper.append(make_view(rng, 2))  # stopped: refused quietly, nothing more written or warned
    assert len(warnings) == 1
    keeper.close()
