"""Crash-tolerant journal of accepted views: an append-only MCAP file per session start.

A calibration session on a robot is many minutes of moving an arm. The
journal makes sure a crash, a ``SIGKILL`` or a power cut costs at most the
last second of it: every accepted :class:`~camcal_ros.core.observations.View`
is appended to an MCAP file in ``output_dir`` the moment it is accepted, and a
resumed session reads every complete record back.

File layout
-----------
One file per session start, ``output_dir/journal_0001.mcap``,
``journal_0002.mcap``, ... (:func:`open_journal` picks the next free number and
creates it exclusively, so two processes never share a file). Each file is a
standard MCAP file (``mcap info`` / Foxglove read it) with two JSON channels:

* ``/camcal/observation`` (schema ``camcal/Observation``, encoding
  ``jsonschema``): one message per accepted view, with every field of
  ``View``; floats are written with ``repr`` precision, so reading gives back
  identical arrays. ``sharpness`` NaN is written ``null``, infinities as
  ``"inf"`` / ``"-inf"`` (strict JSON has neither).
* ``/camcal/journal_event`` (schema ``camcal/JournalEvent``): a ``start``
  event first (format version, the session's metadata, whether this session
  ``resumed`` the journals before it), and a ``reset`` event when the
  session's views were cleared.

Every message goes into its own chunk (uncompressed, CRC-32 of its content)
which is handed to the operating system before :meth:`JournalWriter.append`
returns: a killed process loses no view that ``append`` returned for. The
file is ``fsync``-ed at most ``fsync_interval_s`` (1 s) after a view, by a
timer, so a power cut loses at most that second.

Reading
-------
:func:`scan_journal` walks the file linearly, record by record, as a stream
(it never needs the summary a killed writer did not write) and stops cleanly
at the first damage: a record cut short, a chunk whose CRC fails, a record
that does not parse, a view number out of sequence. What it returns is always
an exact prefix of what was written, never a damaged view.

Resume
------
:func:`load_journals` reads every ``journal_NNNN.mcap`` of ``output_dir`` in
number order. The views a resumed session starts from are those after the
last *barrier*: a ``reset`` event, or the ``start`` of a session that did not
resume (``resumed=False``, e.g. ``resume: false``). So neither ``/reset`` nor
a fresh start is undone by a later resume. The new session then appends to a
new file (``open_journal(..., resumed=True)``); the old files stay untouched.

Example
-------
>>> with open_journal(output_dir, metadata, resumed=False) as journal:  # doctest: +SKIP
...     journal.append(decision.view)
>>> views = load_journals(output_dir).views                              # doctest: +SKIP
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np

from ..core.errors import FileFormatError, InvalidInputError
from ..core.observations import ObservationSet, View

__all__ = [
    "JOURNAL_FORMAT_VERSION",
    "OBSERVATION_SCHEMA",
    "EVENT_SCHEMA",
    "OBSERVATION_TOPIC",
    "EVENT_TOPIC",
    "JournalWriter",
    "JournalContents",
    "JournalSet",
    "scan_journal",
    "parse_journal",
    "read_journal",
    "journal_paths",
    "next_journal_path",
    "open_journal",
    "load_journals",
    "load_observations",
]

_log = logging.getLogger(__name__)

#: Version of the record layout; readers refuse files of a newer version.
JOURNAL_FORMAT_VERSION = 1
OBSERVATION_SCHEMA = "camcal/Observation"
EVENT_SCHEMA = "camcal/JournalEvent"
OBSERVATION_TOPIC = "/camcal/observation"
EVENT_TOPIC = "/camcal/journal_event"

_FILE_NAME = "journal_{:04d}.mcap"
_FILE_PATTERN = re.compile(r"^journal_(\d+)\.mcap$")
_MAGIC = b"\x89MCAP0\r\n"
_RECORD_PREFIX = struct.Struct("<BQ")

PathLike = Union[str, "os.PathLike[str]"]

_OBSERVATION_JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": OBSERVATION_SCHEMA,
    "description": "One accepted calibration view (camcal_ros.core.observations.View).",
    "type": "object",
    "properties": {
        "sequence": {"type": "integer", "description": "1, 2, ... within the file"},
        "stamp_ns": {"type": "integer", "description": "image stamp, ns"},
        "image_size": {"type": "array", "items": {"type": "integer"}, "description": "[width, height], px"},
        "object_points": {"type": "array", "description": "(N, 3) target-frame points, m"},
        "image_points": {"type": "array", "description": "(N, 2) pixel coordinates (u, v)"},
        "ids": {"type": "array", "items": {"type": "integer"}, "description": "(N,) target point indices"},
        "T_world_tracked": {"type": ["array", "null"], "description": "(4, 4) pose of the tracked body in world"},
        "sharpness": {"type": ["number", "string", "null"], "description": "null = NaN; 'inf', '-inf'"},
        "world_frame": {"type": "string"},
    },
    "required": ["sequence", "stamp_ns", "image_size", "object_points", "image_points", "ids"],
}

_EVENT_JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": EVENT_SCHEMA,
    "description": "Journal life cycle: 'start' (first message) and 'reset' (views before it are void).",
    "type": "object",
    "properties": {
        "event": {"enum": ["start", "reset"]},
        "format_version": {"type": "integer"},
        "resumed": {"type": "boolean", "description": "start: this session continued the earlier journals"},
        "metadata": {
            "type": "object",
            "description": "start: the session's target, mode, camera_name, camera_mount (static or tracked)",
        },
        "library": {"type": "string"},
    },
    "required": ["event"],
}


# ----------------------------------------------------------------------------- encoding


def _encode_sharpness(value: float) -> Any:
    if math.isnan(value):
        return None
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _decode_sharpness(value: Any) -> float:
    if value is None:
        return math.nan
    if value in ("inf", "-inf"):
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"sharpness {value!r:.40} is not a number")
    return float(value)


def _encode_view(view: View, sequence: int) -> bytes:
    record = {
        "sequence": sequence,
        "stamp_ns": view.stamp_ns,
        "image_size": list(view.image_size),
        # tolist() gives Python floats; json writes them with repr, which round-trips exactly
        "object_points": view.object_points.tolist(),
        "image_points": view.image_points.tolist(),
        "ids": view.ids.tolist(),
        "T_world_tracked": None if view.T_world_tracked is None else view.T_world_tracked.tolist(),
        "sharpness": _encode_sharpness(view.sharpness),
        "world_frame": view.world_frame,
    }
    return json.dumps(record, allow_nan=False, separators=(",", ":")).encode("utf-8")


def _decode_view(record: dict) -> tuple[int, View]:
    """``(sequence, View)`` from a decoded observation record (raises on anything malformed)."""
    pose = record.get("T_world_tracked")
    view = View(
        object_points=np.array(record["object_points"], dtype=np.float64).reshape(-1, 3),
        image_points=np.array(record["image_points"], dtype=np.float64).reshape(-1, 2),
        ids=np.array(record["ids"], dtype=np.int64).reshape(-1),
        image_size=tuple(record["image_size"]),
        stamp_ns=_strict_int(record["stamp_ns"], "stamp_ns"),
        T_world_tracked=None if pose is None else np.array(pose, dtype=np.float64),
        sharpness=_decode_sharpness(record.get("sharpness")),
        world_frame=str(record.get("world_frame", "")),
    )
    return _strict_int(record["sequence"], "sequence"), view


def _strict_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer")
    return value


# ----------------------------------------------------------------------------- writing


def _fsync_directory(directory: Path) -> None:
    """Persist a new directory entry (POSIX); silently unavailable elsewhere."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class JournalWriter:
    """Append accepted views to a new journal file.

    Parameters
    ----------
    path : str or os.PathLike
        File to create; an existing file is never overwritten (a journal is history).
    metadata : dict, optional
        JSON-able session description (target, mode, camera_name: what
        ``ObservationSet.metadata`` holds), stored in the ``start`` event and
        compared on resume.
    resumed : bool
        True if this session started from the views of the journals before
        this one. False makes this file a barrier: :func:`load_journals`
        ignores the files before it.
    fsync_interval_s : float
        Longest time a view stays written but not ``fsync``-ed (power-cut
        window). 0 syncs inside every :meth:`append`.

    Raises
    ------
    FileExistsError
        If ``path`` exists.
    OSError
        If the file cannot be created or written.
    InvalidInputError
        If ``metadata`` is not JSON-able or ``fsync_interval_s`` is negative.

    Notes
    -----
    Thread-safe: :meth:`append` may be called from any thread. After an
    ``OSError`` (disk full, ...) the writer refuses further views: open a new
    journal; the views already in this file stay readable.
    """

    def __init__(
        self,
        path: PathLike,
        metadata: dict[str, Any] | None = None,
        *,
        resumed: bool = False,
        fsync_interval_s: float = 1.0,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        from .. import __version__

        if not (isinstance(fsync_interval_s, (int, float)) and fsync_interval_s >= 0.0):
            raise InvalidInputError(f"fsync_interval_s must be a number >= 0, got {fsync_interval_s!r}")
        try:
            start = json.dumps(
                {
                    "event": "start",
                    "format_version": JOURNAL_FORMAT_VERSION,
                    "resumed": bool(resumed),
                    "metadata": dict(metadata or {}),
                    "library": f"camcal_ros/{__version__}",
                },
                allow_nan=False,
                separators=(",", ":"),
            ).encode("utf-8")
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"journal metadata must be JSON-able: {exc}") from None

        self.path = Path(path)
        self.fsync_interval_s = float(fsync_interval_s)
        self.views_written = 0
        #: Views on the disk for sure (the last fsync covered them); the rest are in the page
        #: cache (they survive the process, not a power cut) for at most fsync_interval_s.
        self.views_synced = 0
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._closed = False
        self._failure: OSError | None = None
        self._unsynced = False
        self._last_sync = time.monotonic()

        self._file = open(self.path, "xb")  # exclusive: never append into another session's file
        try:
            # One chunk per view (flushed in append), uncompressed: a chunk is the unit
            # the CRC protects, and a view is too small (~2-5 kB) to gain from zstd.
            self._writer = Writer(
                self._file,
                chunk_size=1 << 20,
                compression=CompressionType.NONE,
                enable_crcs=True,
            )
            self._writer.start(profile="", library=f"camcal_ros/{__version__}")
            observation_schema = self._writer.register_schema(
                OBSERVATION_SCHEMA, "jsonschema", json.dumps(_OBSERVATION_JSON_SCHEMA).encode("utf-8")
            )
            event_schema = self._writer.register_schema(
                EVENT_SCHEMA, "jsonschema", json.dumps(_EVENT_JSON_SCHEMA).encode("utf-8")
            )
            self._observation_channel = self._writer.register_channel(OBSERVATION_TOPIC, "json", observation_schema)
            self._event_channel = self._writer.register_channel(EVENT_TOPIC, "json", event_schema)
            self._events_written = 0
            self._write_locked(self._event_channel, start, sequence=0)
            self._sync_locked()
            _fsync_directory(self.path.parent if str(self.path.parent) else Path("."))
        except BaseException:
            self._file.close()
            raise

    # ----------------------------------------------------------------- writing

    def _write_locked(self, channel_id: int, data: bytes, sequence: int) -> None:
        """Add one message as its own chunk and hand it to the OS (the caller holds the lock)."""
        now_ns = time.time_ns()  # log time = when it was journaled (image stamps may be simulated)
        try:
            self._writer.add_message(channel_id, log_time=now_ns, data=data, publish_time=now_ns, sequence=sequence)
            self._writer.flush()  # finishes the chunk and flushes Python's buffer to the kernel
        except OSError as exc:
            self._failure = exc
            raise
        self._unsynced = True

    def _sync_locked(self) -> None:
        try:
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._failure = exc
            raise
        self._unsynced = False
        self._last_sync = time.monotonic()
        self.views_synced = self.views_written

    def _check_writable(self) -> None:
        if self._closed:
            raise InvalidInputError(f"journal {self.path} is closed")
        if self._failure is not None:
            raise OSError(
                f"journal {self.path} stopped after a write error ({self._failure}); "
                "open a new journal (its earlier views are intact)"
            )

    def append(self, view: View) -> None:
        """Journal one accepted view.

        When it returns, the view is in the kernel's page cache (it survives the
        process being killed); it reaches the disk within ``fsync_interval_s``.

        Raises
        ------
        InvalidInputError
            ``view`` is not a View, or the journal is closed.
        OSError
            The write failed (the journal then refuses further views).
        """
        if not isinstance(view, View):
            raise InvalidInputError(f"JournalWriter.append takes a View, got {type(view).__name__}")
        with self._lock:
            self._check_writable()
            sequence = self.views_written + 1
            self._write_locked(self._observation_channel, _encode_view(view, sequence), sequence)
            self.views_written = sequence
            self._sync_when_due_locked()

    def append_reset(self) -> None:
        """Record that the session's views were cleared: a resume starts after this point."""
        with self._lock:
            self._check_writable()
            self._events_written += 1
            self._write_locked(self._event_channel, b'{"event":"reset"}', self._events_written)
            self._sync_locked()  # rare and important: a reset must not be lost to a power cut

    def _sync_when_due_locked(self) -> None:
        due = self._last_sync + self.fsync_interval_s
        now = time.monotonic()
        if now >= due:
            self._sync_locked()
        elif self._timer is None:
            # Views often stop coming (the user reads the status): a timer keeps the
            # power-cut window at fsync_interval_s without an idle polling thread.
            self._timer = threading.Timer(due - now, self._timer_fired)
            self._timer.daemon = True
            self._timer.start()

    def _timer_fired(self) -> None:
        with self._lock:
            self._timer = None
            if self._closed or self._failure is not None or not self._unsynced:
                return
            try:
                self._sync_locked()
            except OSError as exc:  # reported by the next append
                _log.warning("journal %s: fsync failed: %s", self.path, exc)

    def flush(self) -> None:
        """Force everything written so far onto the disk (``fsync``); nothing to do once closed.

        Raises
        ------
        OSError
            If the journal failed earlier or the sync fails.
        """
        with self._lock:
            if self._closed:
                return
            self._check_writable()
            self._sync_locked()

    def close(self) -> None:
        """Write the MCAP summary and footer, sync and close. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            try:
                if self._failure is None:
                    self._writer.finish()
                    self._file.flush()
                    os.fsync(self._file.fileno())
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def linked(self) -> bool:
        """False once the file was deleted (or its directory removed) while open.

        Writes to a deleted file still succeed, into an inode nothing can reach
        again: a resume would find nothing. One ``fstat``, about a microsecond.
        """
        with self._lock:
            if self._closed:
                return self.path.exists()
            try:
                return os.fstat(self._file.fileno()).st_nlink > 0
            except OSError:
                return False

    def __enter__(self) -> JournalWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class JournalContents:
    """What one journal file holds, read up to its first damage.

    Attributes
    ----------
    path : str
    views : tuple of View
        The views after the file's last ``reset`` event, in the order written.
    views_recovered : int
        ``len(views)``.
    metadata : dict
        Session metadata of the ``start`` event ({} if the file was cut before it).
    resumed : bool
        The ``start`` event's flag: this session continued the journals before it.
    barrier : bool
        Views of earlier files do not carry over past this file (it has a
        ``reset`` event, or its start event says the session did not resume).
        A file cut before its start event is no barrier.
    complete : bool
        The data section ended properly (the writer was closed).
    damage : str
        "" if the file was read to its end; otherwise what stopped the reading.
    damage_offset : int or None
        Byte offset of the damaged record.
    """

    path: str
    views: tuple[View, ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    resumed: bool = False
    barrier: bool = False
    complete: bool = False
    damage: str = ""
    damage_offset: int | None = None

    @property
    def views_recovered(self) -> int:
        return len(self.views)

    @property
    def summary(self) -> str:
        """One line for a log: how many views, and where the damage is."""
        text = f"{self.path}: {self.views_recovered} views"
        if self.damage:
            at = f" at byte {self.damage_offset}" if self.damage_offset is not None else ""
            text += f" recovered; reading stopped{at}: {self.damage}"
        return text


class _Stop(Exception):
    """Internal: damage at ``offset``; everything before it has been delivered."""

    def __init__(self, reason: str, offset: int | None):
        super().__init__(reason)
        self.reason = reason
        self.offset = offset


def _records(data: bytes):
    """``(offset, opcode, body)`` of each data-section record; stops at DataEnd.

    Raises :class:`_Stop` where the framing is damaged (the framing is
    :func:`camcal_ros.bag.records.iter_records`, shared with the recording reader).
    """
    from .records import RecordDamage, iter_records

    stream = io.BytesIO(data)
    stream.seek(len(_MAGIC))
    try:
        yield from iter_records(stream, start=len(_MAGIC), size=len(data))
    except RecordDamage as damage:
        raise _Stop(damage.reason, damage.offset) from None


def _chunk_messages(body: bytes, offset: int, schemas: dict, channels: dict) -> list:
    """Messages of one chunk record, CRC-checked; schemas and channels update the maps."""
    from mcap import records as r
    from mcap.opcode import Opcode

    from .records import RecordDamage, chunk_records, parse_record

    try:
        chunk = parse_record(Opcode.CHUNK, body, offset)
    except RecordDamage as damage:
        raise _Stop(f"chunk unreadable ({damage.reason})", offset) from None
    if chunk.uncompressed_crc == 0:
        raise _Stop("chunk has no CRC (not written by a camcal journal)", offset)
    try:
        records = chunk_records(chunk, offset)
    except RecordDamage as damage:
        raise _Stop(f"chunk unreadable ({damage.reason})", offset) from None
    messages = []
    for record in records:
        if isinstance(record, r.Schema):
            schemas[record.id] = record
        elif isinstance(record, r.Channel):
            channels[record.id] = record
        elif isinstance(record, r.Message):
            messages.append(record)
    return messages


def scan_journal(path: PathLike) -> JournalContents:
    """Read a journal file up to its first damage.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    JournalContents
        ``damage`` says why reading stopped early ("" for an intact file).

    Raises
    ------
    FileFormatError
        If the file is not a camcal journal at all (not MCAP, or MCAP without
        the journal's channels), or was written by a newer camcal.
    OSError
        If it cannot be read.
    """
    path = Path(path)
    return parse_journal(path.read_bytes(), source=str(path))


def parse_journal(data: bytes, source: str = "<journal>") -> JournalContents:
    """:func:`scan_journal` of a journal's bytes (``source`` names it in messages)."""
    from mcap.opcode import Opcode

    data = bytes(data)
    if len(data) < len(_MAGIC):
        if _MAGIC.startswith(data):  # cut before its first record: an empty journal
            return JournalContents(source, (), damage="file ends inside the MCAP magic (cut short)", damage_offset=0)
        raise FileFormatError(f"{source} is not a camcal journal (not an MCAP file)")
    if not data.startswith(_MAGIC):
        raise FileFormatError(f"{source} is not a camcal journal (not an MCAP file: starts {data[:8]!r})")

    schemas: dict = {}
    channels: dict = {}
    views: list[View] = []
    metadata: dict[str, Any] = {}
    started = False
    resumed = False
    reset = False
    next_sequence = 1
    damage, damage_offset, complete = "", None, False
    try:
        for offset, opcode, body in _records(data):
            if opcode != Opcode.CHUNK:
                continue  # header, message indexes: nothing the journal needs
            for message in _chunk_messages(body, offset, schemas, channels):
                channel = channels.get(message.channel_id)
                schema = schemas.get(channel.schema_id) if channel is not None else None
                if channel is None or schema is None:
                    raise _Stop(f"message of unknown channel {message.channel_id}", offset)
                if schema.name not in (EVENT_SCHEMA, OBSERVATION_SCHEMA):
                    continue  # another kind of MCAP file (checked below), or a newer camcal's record
                try:
                    record = json.loads(message.data)
                    if not isinstance(record, dict):
                        raise ValueError("record is not a JSON object")
                except ValueError as exc:
                    raise _Stop(f"{channel.topic} record is not JSON ({exc})", offset) from None
                if schema.name == EVENT_SCHEMA:
                    event = record.get("event")
                    if event == "start":
                        version = record.get("format_version")
                        if not isinstance(version, int) or version > JOURNAL_FORMAT_VERSION:
                            raise FileFormatError(
                                f"{source} is journal format {version!r}; this camcal reads up to "
                                f"{JOURNAL_FORMAT_VERSION}: update camcal_ros"
                            )
                        started = True
                        resumed = bool(record.get("resumed", False))
                        given = record.get("metadata")
                        metadata = given if isinstance(given, dict) else {}
                    elif event == "reset":
                        views.clear()
                        reset = True
                    else:
                        raise _Stop(f"unknown journal event {str(event)[:40]!r}", offset)
                elif schema.name == OBSERVATION_SCHEMA:
                    if not started:
                        raise _Stop("observation before the journal's start event", offset)
                    try:
                        sequence, view = _decode_view(record)
                    except (KeyError, TypeError, ValueError, OverflowError, InvalidInputError) as exc:
                        raise _Stop(f"view {next_sequence} does not decode ({exc})", offset) from None
                    if sequence != next_sequence:
                        raise _Stop(f"view {next_sequence} is missing (next record is view {sequence})", offset)
                    next_sequence += 1
                    views.append(view)
            if not started:
                # the first chunk holds the start event; anything else is another kind of MCAP file
                raise FileFormatError(f"{source} is an MCAP file but not a camcal journal (no start event)")
        complete = True
    except _Stop as stop:
        damage, damage_offset = stop.reason, stop.offset
    if complete and not started:
        raise FileFormatError(f"{source} is an MCAP file but not a camcal journal (no start event)")
    return JournalContents(
        path=source,
        views=tuple(views),
        metadata=metadata,
        resumed=resumed,
        # A file cut before its start event says nothing about the files before it.
        barrier=reset or (started and not resumed),
        complete=complete,
        damage=damage,
        damage_offset=damage_offset,
    )


def read_journal(path: PathLike) -> list[View]:
    """The views of a journal file, every complete record up to any damage.

    Damage is logged (warning) with the number of views recovered; use
    :func:`scan_journal` to get it as a value.

    Raises
    ------
    FileFormatError
        If the file is not a camcal journal.
    """
    contents = scan_journal(path)
    if contents.damage:
        _log.warning("%s", contents.summary)
    return list(contents.views)


# ----------------------------------------------------------------------------- a directory of journals


def journal_paths(output_dir: PathLike) -> list[Path]:
    """``journal_NNNN.mcap`` files of ``output_dir`` in number order ([] if none or no directory)."""
    directory = Path(output_dir)
    if not directory.is_dir():
        return []
    numbered = []
    for entry in directory.iterdir():
        match = _FILE_PATTERN.match(entry.name)
        if match and entry.is_file():
            numbered.append((int(match.group(1)), entry))
    return [p for _, p in sorted(numbered)]


def next_journal_path(output_dir: PathLike) -> Path:
    """The path the next journal of ``output_dir`` gets (one past the highest number)."""
    existing = journal_paths(output_dir)
    last = _FILE_PATTERN.match(existing[-1].name) if existing else None  # journal_paths listed matches only
    number = int(last.group(1)) + 1 if last is not None else 1
    return Path(output_dir) / _FILE_NAME.format(number)


def open_journal(
    output_dir: PathLike,
    metadata: dict[str, Any] | None = None,
    *,
    resumed: bool = False,
    fsync_interval_s: float = 1.0,
) -> JournalWriter:
    """Create the next ``journal_NNNN.mcap`` in ``output_dir`` (created if missing).

    Parameters are those of :class:`JournalWriter`; ``resumed=True`` when the
    session was started from :func:`load_journals` of this directory.
    """
    directory = Path(output_dir)
    directory.mkdir(parents=True, exist_ok=True)
    for _ in range(100):  # another process may take the same number between listing and creating
        try:
            return JournalWriter(
                next_journal_path(directory), metadata, resumed=resumed, fsync_interval_s=fsync_interval_s
            )
        except FileExistsError:
            continue
    raise OSError(f"could not create a new journal in {directory}: every name was taken")


@dataclass(frozen=True)
class JournalSet:
    """The views a resumed session starts from, and what each file contributed.

    Attributes
    ----------
    views : tuple of View
        Views of the files from the last barrier on, in file order.
    metadata : dict
        The session metadata of those files ({} if none).
    files : tuple of JournalContents
        Every journal file read, in number order (including those before the barrier).
    used : tuple of str
        Paths of the files whose views are in ``views``.
    """

    views: tuple[View, ...]
    metadata: dict[str, Any]
    files: tuple[JournalContents, ...]
    used: tuple[str, ...]

    @property
    def damaged(self) -> tuple[JournalContents, ...]:
        """Files whose reading stopped at damage (the last one, normally, after a crash)."""
        return tuple(f for f in self.files if f.damage)


def load_journals(output_dir: PathLike) -> JournalSet:
    """Read every journal of ``output_dir`` and collect the views a resume continues from.

    Raises
    ------
    FileFormatError
        A ``journal_NNNN.mcap`` that is not a journal, or journals since the
        last barrier that disagree on the target (the message names them).
    """
    files = tuple(scan_journal(p) for p in journal_paths(output_dir))
    start = 0
    for index, contents in enumerate(files):
        if contents.barrier:
            start = index
    used = [f for f in files[start:] if f.metadata or f.views]
    targets = {json.dumps(f.metadata.get("target"), sort_keys=True) for f in used if f.views}
    if len(targets) > 1:
        listing = "; ".join(f"{Path(f.path).name}: {f.metadata.get('target')}" for f in used if f.views)
        raise FileFormatError(
            f"the journals in {output_dir} were taken with different targets ({listing}); "
            "move the old journal files away or start with resume: false"
        )
    mounts = {f.metadata["camera_mount"] for f in used if f.views and "camera_mount" in f.metadata}
    if len(mounts) > 1:
        listing = "; ".join(
            f"{Path(f.path).name}: camera_mount {f.metadata.get('camera_mount', 'not recorded')}"
            for f in used
            if f.views
        )
        raise FileFormatError(
            f"the journals in {output_dir} were taken with different camera mounts ({listing}); "
            "move the journal files of the other mount away or start with resume: false"
        )
    views = tuple(v for f in files[start:] for v in f.views)
    metadata = next((dict(f.metadata) for f in reversed(used) if f.metadata), {})
    return JournalSet(views, metadata, files, tuple(f.path for f in files[start:]))


def load_observations(output_dir: PathLike) -> ObservationSet:
    """:func:`load_journals` as the :class:`ObservationSet` a ``CalibrationSession`` resumes from."""
    journals = load_journals(output_dir)
    return ObservationSet(journals.views, metadata=journals.metadata)
