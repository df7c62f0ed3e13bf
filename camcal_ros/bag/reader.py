"""Stream messages out of MCAP recordings, ours or rosbag2's, damaged or whole.

A recording is one ``.mcap`` file, or a rosbag2 folder (``metadata.yaml`` plus
``<name>_0.mcap``, ``<name>_1.mcap``, ...; files read in the order of their
``starting_time``, or of their index when ``metadata.yaml`` is missing because
the recorder was killed). Files compressed whole by rosbag2 (``.mcap.zstd``) are
read too.

:meth:`BagReader.messages` yields :class:`RecordedMessage` tuples in log-time
order, one chunk in memory at a time:

* a file with an intact summary is read through its chunk index (chunks without
  the wanted topics are skipped; overlapping chunks are merged by log time);
* a file without one (cut short: the recorder died before writing the footer),
  or without chunks (rosbag2's ``fastwrite`` preset), is scanned record by
  record, re-ordered by log time within a bounded window
  (:data:`REORDER_WINDOW_BYTES`), so memory does not grow with the file.

rosbag2's ``compression_mode: message`` (each message's data a zstd frame) is
decompressed per message; ``compression_mode: file`` gives ``.mcap.zstd`` files.
Record framing is :mod:`.records`, shared with the journal.

Damage (a truncated record, a chunk whose CRC or decompression fails, a
message that does not decode) ends the stream: every message read before it is
still yielded, then :class:`RecordingError` says where the damage is and how
many messages came through, e.g. *recording damaged after 61 % of its bytes:
123 messages before the damage were read*. Pass ``on_damage`` to receive that
error instead of it being raised.
"""

from __future__ import annotations

import heapq
import io
import json
import os
import re
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple, Union

from ..core.errors import ConfigurationError, FileFormatError
from .records import (
    FOOTER_RECORD_SIZE,
    MAGIC,
    RECORD_PREFIX,
    RecordDamage,
    chunk_records,
    describe,
    iter_records,
    magic_status,
    parse_record,
)

__all__ = [
    "GROUND_TRUTH_METADATA",
    "RecordingError",
    "RecordedMessage",
    "TopicInfo",
    "BagReader",
    "read_messages",
    "read_ground_truth",
]

#: Name of the MCAP metadata record ``camcal synth`` writes; key ``"json"``.
GROUND_TRUTH_METADATA = "camcal.ground_truth"


#: Messages read outside an indexed chunk are re-ordered by log time within a
#: window of this many messages / bytes (a file written by rosbag2 is in receive
#: order already; the window absorbs the small disorder of multi-threaded writers).
REORDER_WINDOW_MESSAGES = 4096
REORDER_WINDOW_BYTES = 32 * 2**20
#: Largest message a per-message-compressed rosbag2 bag may hold decompressed.
_MAX_MESSAGE_BYTES = 2**31
_ZSTD_FRAME_MAGIC = b"\x28\xb5\x2f\xfd"

PathLike = Union[str, "os.PathLike[str]"]


class RecordingError(FileFormatError):
    """A recording is damaged; the messages before the damage were delivered.

    Attributes
    ----------
    path : str
        File in which the damage is.
    reason : str
        What is wrong (truncated record, CRC mismatch, ...).
    offset : int or None
        Byte offset of the damaged record in ``path``.
    fraction : float or None
        Position of the damage in the whole recording (all its files), 0..1;
        close to 1 for a file that was cut short (its full size is unknown).
    messages_recovered : int
        Messages (of the requested topics) yielded before the damage.

    ``consequence`` replaces the end of the message (what was lost, what to do)
    for damage outside the message stream, e.g. an unreadable Metadata record.
    """

    def __init__(
        self,
        path: str,
        reason: str,
        offset: int | None,
        fraction: float | None,
        messages_recovered: int,
        consequence: str | None = None,
    ):
        self.path = str(path)
        self.reason = reason
        self.offset = offset
        self.fraction = fraction
        self.messages_recovered = int(messages_recovered)
        at = f" at byte {offset}" if offset is not None else ""
        if self.truncated:
            what = f"ends early: the file was cut short{at} (the recorder did not finish it)"
        else:
            where = f"after {fraction:.0%} of its bytes" if fraction is not None else "part-way"
            what = f"is damaged {where} ({reason}{at})"
        if consequence is None:
            consequence = (
                f"{self.messages_recovered} messages before the damage were read, "
                "the rest is lost. Re-record, or use the messages recovered."
            )
        super().__init__(f"recording {self.path} {what}; {consequence}")

    @property
    def truncated(self) -> bool:
        """True if the file simply ends early (as when the recorder was killed)."""
        return "truncated" in self.reason


class RecordedMessage(NamedTuple):
    """One message of a recording.

    Attributes
    ----------
    topic : str
    log_time_ns : int
        Receive time (rosbag2) or, in our recordings, the header stamp.
    publish_time_ns : int
    message : Any
        Decoded message (``mcap_ros2`` object or rclpy message), or the CDR bytes
        with ``decoder="raw"``.
    type_name : str
        ``pkg/msg/Type``.
    sequence : int
    """

    topic: str
    log_time_ns: int
    publish_time_ns: int
    message: Any
    type_name: str
    sequence: int


class TopicInfo(NamedTuple):
    """A topic of a recording.

    ``message_count`` is None when the file has no summary; ``offered_qos_profiles``
    and ``type_hash`` are rosbag2's channel metadata ("" when absent).
    """

    topic: str
    type_name: str
    message_count: int | None
    offered_qos_profiles: str
    type_hash: str


# ---------------------------------------------------------------------- records

# Record framing, parsing and chunk expansion live in .records (shared with the
# journal); _Damage is its RecordDamage.
_Damage = RecordDamage
_describe = describe


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------- one file


@dataclass
class _Summary:
    schemas: dict
    channels: dict
    chunk_indexes: list
    metadata_indexes: list
    statistics: Any


class _McapFile:
    """Low-level access to one MCAP file (seekable) or stream (not seekable)."""

    def __init__(self, path: Path):
        self.path = path
        self.compressed = path.name.endswith(".zstd")
        self.size = path.stat().st_size
        self._summary: _Summary | None = None
        self._summary_error: str | None = None
        self._summary_read = False

    # -- opening
    def _open(self) -> tuple[IO[bytes], IO[bytes]]:
        """(record stream, raw file) - the same object unless the file is zstd-compressed."""
        raw = open(self.path, "rb")
        if not self.compressed:
            return raw, raw
        try:
            import zstandard
        except ImportError:
            raw.close()
            raise ConfigurationError(
                f"{self.path} is zstd-compressed; install the Python package 'zstandard'"
            ) from None
        return zstandard.ZstdDecompressor().stream_reader(raw), raw

    def _check_magic(self, stream: IO[bytes]) -> None:
        magic = stream.read(len(MAGIC))
        status = magic_status(magic)
        if status == "cut":
            raise _Damage("file ends before its MCAP header (truncated)", 0)
        if status == "foreign":
            raise FileFormatError(
                f"{self.path} is not an MCAP file (starts with {magic[:8]!r}); "
                "record with rosbag2's mcap storage (ros2 bag record -s mcap) or camcal synth"
            )

    # -- summary
    def summary(self) -> _Summary | None:
        """The summary section, or None if the file has none or it is damaged."""
        if self._summary_read:
            return self._summary
        self._summary_read = True
        if self.compressed:
            return None
        try:
            self._summary = self._read_summary()
        except Exception as exc:  # any failure: the file is read linearly instead
            self._summary_error = _describe(exc)
            self._summary = None
        return self._summary

    def _read_summary(self) -> _Summary | None:
        from mcap import records as r
        from mcap.opcode import Opcode

        with open(self.path, "rb") as f:
            self._check_magic(f)
            if self.size < 8 + FOOTER_RECORD_SIZE + 8:
                raise _Damage("file too short for a footer")
            f.seek(self.size - 8)
            if f.read(8) != MAGIC:
                raise _Damage("no closing magic: the file was not finished")
            f.seek(self.size - 8 - FOOTER_RECORD_SIZE)
            opcode, length = RECORD_PREFIX.unpack(f.read(9))
            if opcode != Opcode.FOOTER:
                raise _Damage("no footer record")
            footer = parse_record(opcode, f.read(length))
            if footer.summary_start == 0:
                return None
            f.seek(footer.summary_start)
            summary_bytes = f.read(self.size - 8 - FOOTER_RECORD_SIZE - footer.summary_start)
            if footer.summary_crc:
                crc = zlib.crc32(summary_bytes)
                crc = zlib.crc32(
                    struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, footer.summary_start, footer.summary_offset_start),
                    crc,
                )
                if crc != footer.summary_crc:
                    raise _Damage("summary CRC mismatch")
        summary = _Summary({}, {}, [], [], None)
        start = footer.summary_start
        for offset, opcode, body in iter_records(
            io.BytesIO(summary_bytes), start=start, size=start + len(summary_bytes), to_end=True
        ):
            record = parse_record(opcode, body, offset)
            if isinstance(record, r.Schema):
                summary.schemas[record.id] = record
            elif isinstance(record, r.Channel):
                summary.channels[record.id] = record
            elif isinstance(record, r.ChunkIndex):
                summary.chunk_indexes.append(record)
            elif isinstance(record, r.MetadataIndex):
                summary.metadata_indexes.append(record)
            elif isinstance(record, r.Statistics):
                summary.statistics = record
        return summary

    # -- linear scan
    def records(self, skip_chunk_contents: bool = False) -> Iterator[tuple[int, Any]]:
        """``(offset, record)`` for every data-section record, chunks expanded.

        Raises :class:`_Damage` at the first incomplete or unparsable record.
        Chunk contents are yielded as ``(chunk_offset, record)`` after a
        ``(offset, Chunk)`` marker; with ``skip_chunk_contents`` chunks are
        skipped without being decompressed.
        """
        from mcap import records as r
        from mcap.opcode import Opcode

        stream, raw = self._open()
        skip = (Opcode.CHUNK, Opcode.MESSAGE_INDEX) if skip_chunk_contents else ()
        try:
            try:
                self._check_magic(stream)
            except (FileFormatError, _Damage):
                raise
            except Exception as exc:  # a zstd-compressed file that fails at its first bytes
                raise _Damage(f"file does not decompress ({_describe(exc)})", 0) from None
            size = None if self.compressed else self.size
            for offset, opcode, body in iter_records(stream, size=size, skip=skip):
                record = parse_record(opcode, body, offset)
                if isinstance(record, r.Chunk):
                    yield offset, record
                    for inner in chunk_records(record, offset):
                        yield offset, inner
                elif record is not None:
                    yield offset, record
        finally:
            stream.close()
            if raw is not stream:
                raw.close()

    def read_chunk(self, f: IO[bytes], chunk_index) -> list:
        """Records of the chunk at ``chunk_index`` (raises :class:`_Damage`)."""
        from mcap import records as r

        offset = chunk_index.chunk_start_offset
        f.seek(offset)
        prefix = f.read(9)
        if len(prefix) < 9:
            raise _Damage("chunk cut short", offset)
        opcode, length = RECORD_PREFIX.unpack(prefix)
        if 9 + length != chunk_index.chunk_length or offset + 9 + length > self.size:
            raise _Damage("chunk record header does not match the chunk index", offset)
        body = f.read(length)
        if len(body) < length:
            raise _Damage("chunk cut short", offset)
        chunk = parse_record(opcode, body, offset)
        if not isinstance(chunk, r.Chunk):
            raise _Damage("chunk index points at something that is not a chunk", offset)
        return chunk_records(chunk, offset)

    def read_record_at(self, offset: int, expected: type):
        """The ``expected`` record (e.g. ``mcap.records.Metadata``) at ``offset``, from a summary index.

        The summary's CRC does not cover the record it points at; raises
        :class:`_Damage` if that record is cut short, unparsable or of another kind.
        """
        offset = int(offset)
        if not 8 <= offset <= self.size - 9:
            raise _Damage(f"summary index points outside the file (offset {offset}, size {self.size})", offset)
        with open(self.path, "rb") as f:
            f.seek(offset)
            opcode, length = RECORD_PREFIX.unpack(f.read(9))
            if offset + 9 + length > self.size:  # checked before reading: a damaged length can claim exabytes
                raise _Damage(f"indexed {expected.__name__} record runs past the end of the file", offset)
            body = f.read(length)
        try:
            record = parse_record(opcode, body, offset)
        except _Damage as damage:
            raise _Damage(
                damage.reason.replace("unreadable record", f"unreadable {expected.__name__} record"), offset
            ) from None
        if not isinstance(record, expected):
            raise _Damage(f"summary index points at a record that is not a {expected.__name__}", offset)
        return record


# ---------------------------------------------------------------------- decoders


class _Decoders:
    """Message decoding per schema: mcap_ros2 (pure Python), rclpy, or raw bytes."""

    def __init__(self, kind: str):
        if kind not in ("mcap_ros2", "rclpy", "raw"):
            raise ConfigurationError(f"decoder must be 'mcap_ros2', 'rclpy' or 'raw', got {kind!r}")
        self.kind = kind
        self._cache: dict[tuple[str, bytes], Callable[[bytes], Any]] = {}

    def decoder_for(self, schema) -> Callable[[bytes], Any]:
        if self.kind == "raw":
            return bytes
        if schema is None:
            raise ConfigurationError("a channel has no schema; only decoder='raw' can read it")
        key = (schema.name, bytes(schema.data))
        decoder = self._cache.get(key)
        if decoder is not None:
            return decoder
        if self.kind == "rclpy":
            decoder = self._rclpy_decoder(schema.name)
        else:
            if schema.encoding != "ros2msg":
                raise ConfigurationError(
                    f"schema of {schema.name} is encoded as {schema.encoding!r}; the pure-Python "
                    "decoder reads only 'ros2msg' (use decoder='rclpy' with the type installed)"
                )
            decoder = self._mcap_ros2_decoder(schema)
        self._cache[key] = decoder
        return decoder

    @staticmethod
    def _mcap_ros2_decoder(schema: Any) -> Callable[[bytes], Any]:
        """mcap_ros2's public decoder for ``schema``.

        ``DecoderFactory`` caches by schema id, and ids repeat across the files
        of a rosbag2 folder with other meanings: one factory per definition
        (our cache key is the schema's name and text).
        """
        from mcap_ros2.decoder import DecoderFactory

        def unusable(why: str) -> ConfigurationError:
            return ConfigurationError(
                f"the schema stored for {_clip(schema.name, 120)} cannot be decoded ({why}); "
                "leave its topic out (topics=[...]) or read it with decoder='raw'"
            )

        text = bytes(schema.data).decode("utf-8", errors="replace")
        if any(line.strip() == "---" for line in text.splitlines()):
            # Some rosbag2 versions stored a service's .srv text as the schema of its
            # _Event message: request and response, not the event's own fields.
            raise unusable("it is .srv text (request --- response), not a message definition")
        try:
            decoder = DecoderFactory().decoder_for("cdr", schema)
        except Exception as exc:  # the vendored rosidl parser raises its own types
            raise unusable(_describe(exc)) from None
        if decoder is None:  # only for a non-cdr/ros2msg pair, excluded above
            raise unusable(f"encoding {schema.encoding!r}")
        return decoder

    @staticmethod
    def _rclpy_decoder(type_name: str) -> Callable[[bytes], Any]:
        import importlib

        from rclpy.serialization import deserialize_message

        from .schemas import _split_type_name

        package, name = _split_type_name(type_name)
        try:
            message_class = getattr(importlib.import_module(f"{package}.msg"), name)
        except (ImportError, AttributeError):
            raise ConfigurationError(
                f"message type {type_name} is not installed for rclpy; use decoder='mcap_ros2'"
            ) from None
        return lambda data: deserialize_message(data, message_class)


# ---------------------------------------------------------------------- the reader


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


class BagReader:
    """Read a recording: one ``.mcap`` file or a rosbag2 folder.

    Parameters
    ----------
    path : str or Path
    decoder : {"mcap_ros2", "rclpy", "raw"}
        ``mcap_ros2`` decodes from the schema stored in the file (no ROS needed);
        ``rclpy`` uses the installed message classes (real rclpy messages);
        ``raw`` yields the CDR bytes.

    Raises
    ------
    FileFormatError
        If the path is not a recording (missing, not MCAP, empty folder, bad
        ``metadata.yaml``).
    """

    def __init__(self, path: PathLike, decoder: str = "mcap_ros2"):
        self.path = Path(path)
        self._decoders = _Decoders(decoder)
        self.bag_metadata: dict | None = None
        self._per_message_compression = False
        self.files: list[Path] = self._resolve_files()
        self._files = [_McapFile(p) for p in self.files]
        self.size = sum(f.size for f in self._files)

    # -- layout
    def _resolve_files(self) -> list[Path]:
        if not self.path.exists():
            raise FileFormatError(f"recording {self.path} does not exist")
        if self.path.is_file():
            return [self.path]
        metadata_path = self.path / "metadata.yaml"
        if metadata_path.is_file():
            return self._files_from_metadata(metadata_path)
        found = sorted(
            (p for p in self.path.iterdir() if p.name.endswith((".mcap", ".mcap.zstd")) and p.is_file()),
            key=_natural_key,
        )
        if not found:
            raise FileFormatError(f"{self.path} contains no metadata.yaml and no .mcap files")
        return found

    def _files_from_metadata(self, metadata_path: Path) -> list[Path]:
        """Files listed by rosbag2's ``metadata.yaml``, in the order of their ``starting_time``.

        Raises :class:`FileFormatError` naming the field for a file rosbag2
        would not have written (wrong types, missing ``path``).
        """
        import yaml

        def bad(problem: str) -> FileFormatError:
            return FileFormatError(f"{metadata_path} is not a rosbag2 metadata file: {problem}")

        try:
            with open(metadata_path, encoding="utf-8") as stream:
                document = yaml.safe_load(stream)
        except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError, ValueError) as exc:
            # ValueError: an integer of thousands of digits; RecursionError: absurd nesting
            raise bad(f"{type(exc).__name__}: {_clip(str(exc), 300)}") from None
        info = document.get("rosbag2_bagfile_information") if isinstance(document, dict) else None
        if not isinstance(info, dict):
            raise bad("no 'rosbag2_bagfile_information' mapping at the top level")
        self.bag_metadata = info
        storage = info.get("storage_identifier", "mcap")
        if not isinstance(storage, str):
            raise bad(f"'storage_identifier' must be a string, got {type(storage).__name__}")
        if storage not in ("mcap", ""):
            raise FileFormatError(
                f"{self.path} is stored as {_clip(repr(storage), 80)}; only mcap recordings can be read "
                "(convert with: ros2 bag convert)"
            )
        self._per_message_compression = self._compression_mode(info, bad)
        entries: list[tuple[int, int, str]] = []
        files_info = info.get("files") or []
        if files_info:
            if not isinstance(files_info, list):
                raise bad(f"'files' must be a list, got {type(files_info).__name__}")
            for index, entry in enumerate(files_info):
                start_ns, relative = self._file_entry(entry, index, bad)
                entries.append((start_ns, index, relative))
        else:
            relative_paths = info.get("relative_file_paths") or []
            if not isinstance(relative_paths, list) or not all(isinstance(p, str) and p for p in relative_paths):
                raise bad("'relative_file_paths' must be a list of file names")
            entries = [(0, index, p) for index, p in enumerate(relative_paths)]
        if not entries:
            raise FileFormatError(f"{metadata_path} lists no files")
        paths = []
        for _, _, relative in sorted(entries):
            candidates = [self.path / relative, self.path / Path(relative).name]
            existing = next((c for c in candidates if c.is_file()), None)
            if existing is None:
                raise FileFormatError(f"{metadata_path} lists {relative}, which is not in {self.path}")
            paths.append(existing)
        return paths

    @staticmethod
    def _compression_mode(info: dict, bad: Callable[[str], FileFormatError]) -> bool:
        """True for rosbag2's ``compression_mode: message`` (each message zstd-compressed).

        ``file`` mode needs nothing here: its files are ``.mcap.zstd``, read as such.
        """
        mode = info.get("compression_mode", "")
        fmt = info.get("compression_format", "")
        if not isinstance(mode, str) or not isinstance(fmt, str):
            raise bad("'compression_mode' and 'compression_format' must be strings")
        if mode.lower() != "message":
            return False
        if fmt.lower() != "zstd":
            raise FileFormatError(
                f"messages are compressed with {_clip(repr(fmt), 40)}; only rosbag2's zstd can be read "
                "(decompress with: ros2 bag convert)"
            )
        return True

    @staticmethod
    def _file_entry(entry: Any, index: int, bad: Callable[[str], FileFormatError]) -> tuple[int, str]:
        """``(starting_time_ns, path)`` of one ``files`` entry of ``metadata.yaml``."""
        where = f"files[{index}]"
        if not isinstance(entry, dict):
            raise bad(f"'{where}' must be a mapping with 'path' and 'starting_time', got {type(entry).__name__}")
        relative = entry.get("path")
        if not isinstance(relative, str) or not relative:
            got = "nothing" if relative is None else "''" if relative == "" else type(relative).__name__
            raise bad(f"'{where}.path' must be a file name, got {got}")
        start = entry.get("starting_time")
        if start is None:
            return 0, relative
        if not isinstance(start, dict):
            raise bad(
                f"'{where}.starting_time' must be a mapping with 'nanoseconds_since_epoch', got {type(start).__name__}"
            )
        start_ns = start.get("nanoseconds_since_epoch")
        if start_ns is None:
            return 0, relative
        if isinstance(start_ns, bool) or not isinstance(start_ns, int):
            raise bad(
                f"'{where}.starting_time.nanoseconds_since_epoch' must be an integer, got {type(start_ns).__name__}"
            )
        return start_ns, relative

    # -- information
    def topics(self) -> dict[str, TopicInfo]:
        """Topics of all files (types, counts where a summary has them, rosbag2 metadata)."""
        out: dict[str, TopicInfo] = {}
        counts: dict[str, int | None] = {}
        for mcap_file in self._files:
            summary = mcap_file.summary()
            if summary is not None:
                stats = summary.statistics
                for channel_id, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    count = stats.channel_message_counts.get(channel_id, 0) if stats is not None else None
                    self._merge_topic(out, counts, channel, schema, count)
            else:
                schemas: dict = {}
                try:
                    for _, record in mcap_file.records():
                        kind = type(record).__name__
                        if kind == "Schema":
                            schemas[record.id] = record
                        elif kind == "Channel":
                            self._merge_topic(out, counts, record, schemas.get(record.schema_id), None)
                except _Damage:
                    pass  # topics seen before the damage are all we can know
        return {topic: info._replace(message_count=counts.get(topic)) for topic, info in out.items()}

    @staticmethod
    def _merge_topic(out, counts, channel, schema, count) -> None:
        if channel.topic not in out:
            out[channel.topic] = TopicInfo(
                topic=channel.topic,
                type_name=schema.name if schema is not None else "",
                message_count=None,
                offered_qos_profiles=channel.metadata.get("offered_qos_profiles", ""),
                type_hash=channel.metadata.get("topic_type_hash", ""),
            )
            counts[channel.topic] = count
        elif channel.topic in counts:
            previous = counts[channel.topic]
            counts[channel.topic] = None if previous is None or count is None else previous + count

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        """Every MCAP Metadata record, ``(name, {key: value})``, in file order.

        Raises
        ------
        RecordingError
            If a file's intact summary indexes a Metadata record that is damaged
            (the summary CRC does not cover it). In a file without a summary,
            records after damage are simply not found.
        """
        from mcap import records as r

        out: list[tuple[str, dict[str, str]]] = []
        for mcap_file in self._files:
            summary = mcap_file.summary()
            if summary is not None:
                for index in summary.metadata_indexes:
                    try:
                        record = mcap_file.read_record_at(index.offset, r.Metadata)
                    except _Damage as damage:
                        fraction = (
                            damage.offset / mcap_file.size if damage.offset is not None and mcap_file.size else None
                        )
                        raise RecordingError(
                            str(mcap_file.path),
                            damage.reason,
                            damage.offset,
                            fraction,
                            0,
                            consequence=f"its metadata record {_clip(repr(index.name), 80)} is lost; "
                            "the messages are read separately and may be intact",
                        ) from None
                    out.append((record.name, dict(record.metadata)))
                continue
            try:
                for _, record in mcap_file.records(skip_chunk_contents=True):
                    if type(record).__name__ == "Metadata":
                        out.append((record.name, dict(record.metadata)))
            except _Damage:
                pass
        return out

    def ground_truth(self) -> dict | None:
        """The ``camcal.ground_truth`` record of a synthetic recording, parsed; None if absent.

        Raises
        ------
        FileFormatError
            If the record exists but its ``json`` value is not a JSON object;
            :class:`RecordingError` if a Metadata record is damaged (see :meth:`metadata`).
        """
        for name, values in self.metadata():
            if name != GROUND_TRUTH_METADATA:
                continue
            try:
                value = json.loads(values["json"])
            except (KeyError, ValueError) as exc:
                raise FileFormatError(f"{self.path}: {GROUND_TRUTH_METADATA} has no valid 'json' key ({exc})") from None
            if not isinstance(value, dict):
                raise FileFormatError(f"{self.path}: {GROUND_TRUTH_METADATA} 'json' is not an object")
            return value
        return None

    # -- messages
    def messages(
        self,
        topics: Iterable[str] | None = None,
        on_damage: Callable[[RecordingError], None] | None = None,
    ) -> Iterator[RecordedMessage]:
        """Messages of ``topics`` (all when None), in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
        on_damage : callable, optional
            Called with the :class:`RecordingError` when the recording is damaged;
            iteration then ends normally. Without it the error is raised after the
            last recoverable message.

        Yields
        ------
        RecordedMessage
        """
        wanted = None if topics is None else {topics} if isinstance(topics, str) else set(topics)
        count = 0
        bytes_before = 0
        for mcap_file in self._files:
            summary = mcap_file.summary()
            generator = (
                self._indexed_messages(mcap_file, summary, wanted)
                if summary is not None and summary.chunk_indexes
                else self._linear_messages(mcap_file, wanted)
            )
            try:
                for item in generator:
                    count += 1
                    yield item
            except _Damage as damage:
                offset = damage.offset
                fraction = None
                if offset is not None and self.size > 0 and not mcap_file.compressed:
                    fraction = (bytes_before + offset) / self.size
                error = RecordingError(str(mcap_file.path), damage.reason, offset, fraction, count)
                if on_damage is None:
                    raise error from None
                on_damage(error)
                return
            bytes_before += mcap_file.size

    def _payload(self, channel: Any, message: Any, offset: int | None) -> bytes:
        """The message's CDR bytes, decompressed if rosbag2 compressed it on its own.

        rosbag2's ``compression_mode: message`` stores each message's data as a
        zstd frame. CDR data starts with its encapsulation header (first byte 0),
        a zstd frame with its magic, so the frame is recognised even without the
        ``metadata.yaml`` that declares the mode.
        """
        data = message.data
        if not (self._per_message_compression or bytes(data[:4]) == _ZSTD_FRAME_MAGIC):
            return data
        import zstandard

        try:
            # max_output_size: frames written in streaming mode do not state their size
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=_MAX_MESSAGE_BYTES)
        except zstandard.ZstdError as exc:
            raise _Damage(
                f"message on {channel.topic} does not decompress (rosbag2 per-message zstd: {_clip(str(exc), 120)})",
                offset,
            ) from None

    def _make(self, schema, channel, message, offset: int | None = None) -> RecordedMessage:
        data = self._payload(channel, message, offset)
        try:
            decoded = self._decoders.decoder_for(schema)(data)
        except ConfigurationError:
            raise
        except Exception as exc:
            raise _Damage(f"message on {channel.topic} does not decode ({_describe(exc)})", offset) from None
        return RecordedMessage(
            topic=channel.topic,
            log_time_ns=int(message.log_time),
            publish_time_ns=int(message.publish_time),
            message=decoded,
            type_name=schema.name if schema is not None else "",
            sequence=int(message.sequence),
        )

    def _indexed_messages(self, mcap_file: _McapFile, summary: _Summary, wanted) -> Iterator[RecordedMessage]:
        from mcap import records as r

        chunk_indexes = []
        for index in summary.chunk_indexes:
            if wanted is not None and index.message_index_offsets:
                topics_in_chunk = {
                    summary.channels[c].topic for c in index.message_index_offsets if c in summary.channels
                }
                if not topics_in_chunk & wanted:
                    continue
            chunk_indexes.append(index)
        chunk_indexes.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
        # heap of (log_time, chunk offset, position in chunk, schema, channel, message)
        queue: list = []
        with open(mcap_file.path, "rb") as f:
            for chunk_index in chunk_indexes:
                while queue and queue[0][0] <= chunk_index.message_start_time:
                    _, offset, _, schema, channel, message = heapq.heappop(queue)
                    yield self._make(schema, channel, message, offset)
                try:
                    records = mcap_file.read_chunk(f, chunk_index)
                except _Damage:
                    # Everything already read is intact: deliver it, then report.
                    while queue:
                        _, offset, _, schema, channel, message = heapq.heappop(queue)
                        yield self._make(schema, channel, message, offset)
                    raise
                for position, record in enumerate(records):
                    if not isinstance(record, r.Message):
                        continue
                    channel = summary.channels.get(record.channel_id)
                    if channel is None:
                        raise _Damage(f"message of unknown channel {record.channel_id}", chunk_index.chunk_start_offset)
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    schema = summary.schemas.get(channel.schema_id)
                    heapq.heappush(
                        queue,
                        (record.log_time, chunk_index.chunk_start_offset, position, schema, channel, record),
                    )
        while queue:
            _, offset, _, schema, channel, message = heapq.heappop(queue)
            yield self._make(schema, channel, message, offset)

    def _linear_messages(self, mcap_file: _McapFile, wanted) -> Iterator[RecordedMessage]:
        from mcap import records as r

        schemas: dict = {}
        channels: dict = {}
        # A bounded reorder window: chunks flush it at their start time; messages
        # outside chunks (rosbag2's fastwrite preset writes no chunks) are held
        # only until the window is full, so the file is never held in memory.
        queue: list = []
        queued_bytes = 0
        serial = 0
        try:
            for offset, record in mcap_file.records():
                if isinstance(record, r.Chunk):
                    # Chunks are written in time order: nothing later in the file is
                    # older than this chunk's first message.
                    while queue and queue[0][0] <= record.message_start_time:
                        item = heapq.heappop(queue)
                        queued_bytes -= len(item[4].data)
                        yield self._make(*item[2:])
                elif isinstance(record, r.Schema):
                    schemas[record.id] = record
                elif isinstance(record, r.Channel):
                    channels[record.id] = record
                elif isinstance(record, r.Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise _Damage(f"message of unknown channel {record.channel_id}", offset)
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    serial += 1
                    heapq.heappush(
                        queue, (record.log_time, serial, schemas.get(channel.schema_id), channel, record, offset)
                    )
                    queued_bytes += len(record.data)
                    while len(queue) > REORDER_WINDOW_MESSAGES or queued_bytes > REORDER_WINDOW_BYTES:
                        item = heapq.heappop(queue)
                        queued_bytes -= len(item[4].data)
                        yield self._make(*item[2:])
        except _Damage:
            while queue:
                yield self._make(*heapq.heappop(queue)[2:])
            raise
        while queue:
            yield self._make(*heapq.heappop(queue)[2:])


def read_messages(
    path: PathLike,
    topics: Iterable[str] | None = None,
    decoder: str = "mcap_ros2",
    on_damage: Callable[[RecordingError], None] | None = None,
) -> Iterator[RecordedMessage]:
    """Shorthand for ``BagReader(path, decoder).messages(topics, on_damage)``."""
    return BagReader(path, decoder=decoder).messages(topics, on_damage=on_damage)


def read_ground_truth(path: PathLike) -> dict | None:
    """Shorthand for ``BagReader(path).ground_truth()``."""
    return BagReader(path, decoder="raw").ground_truth()
