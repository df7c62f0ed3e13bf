"""Write MCAP recordings the way rosbag2's MCAP storage plugin writes them.

What a rosbag2 (Jazzy/Kilted) reader and Foxglove expect, and what
:class:`BagWriter` produces:

* header profile ``ros2``; one Schema per message type, encoding ``ros2msg``,
  data the full concatenated definition (:mod:`camcal_ros.bag.schemas`);
* one Channel per topic, message encoding ``cdr``, metadata
  ``offered_qos_profiles`` (rosbag2's QoS YAML, :func:`offered_qos_yaml`) and
  ``topic_type_hash`` (RIHS01, when known);
* Message records with log time and publish time (we set both to the header
  stamp, so replay and offline calibration see acquisition times);
* chunks compressed with zstd (default) or lz4, message indexes, and a summary
  with Statistics, so readers can seek.

Messages may be plain dicts (encoded by our pure-Python CDR encoder, :mod:`.cdr`:
no ROS needed, deterministic bytes; about 1 ms for a 1280x720 mono8 image, less
than building and serializing the rclpy message takes), rclpy message objects (serialized with
``rclpy.serialization.serialize_message``), or already serialized CDR bytes.

Example
-------
>>> with BagWriter("out.mcap") as bag:                       # doctest: +SKIP
...     bag.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
...     bag.write("/camera/image_raw", image_message(img, stamp_ns, "camera"))
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from ..core.errors import ConfigurationError, InvalidInputError
from .schemas import SCHEMA_ENCODING, message_definition, normalize_type_name, type_hash

__all__ = [
    "QosProfile",
    "offered_qos_yaml",
    "parse_offered_qos",
    "BagWriter",
    "COMPRESSIONS",
]

#: Chunk compressions by CLI name.
COMPRESSIONS = ("zstd", "lz4", "none")

# rmw's "infinite" duration as the Jazzy/Kilted RMWs report it (RMW_DURATION_INFINITE).
_INFINITE_SEC = 9223372036
_INFINITE_NSEC = 854775807

_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available")


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile as rosbag2 records it per topic.

    Defaults are what rosbag2 records for a typical sensor publisher discovered
    through the graph (history and depth are not reported by DDS discovery, hence
    ``unknown`` / 0; all durations infinite).

    Attributes
    ----------
    history, reliability, durability, liveliness : str
        rmw policy names (``"reliable"``, ``"transient_local"``, ...).
    depth : int
    deadline_ns, lifespan_ns, liveliness_lease_duration_ns : int or None
        None means infinite.
    avoid_ros_namespace_conventions : bool
    """

    history: str = "unknown"
    depth: int = 0
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int | None = None
    lifespan_ns: int | None = None
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (
            ("history", _HISTORY),
            ("reliability", _RELIABILITY),
            ("durability", _DURABILITY),
            ("liveliness", _LIVELINESS),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigurationError(f"QosProfile.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if int(self.depth) < 0:
            raise ConfigurationError(f"QosProfile.depth must be >= 0, got {self.depth}")

    def _yaml_lines(self) -> list[str]:
        def duration(name: str, ns: int | None) -> list[str]:
            sec, nsec = (_INFINITE_SEC, _INFINITE_NSEC) if ns is None else divmod(int(ns), 1_000_000_000)
            return [f"{name}:", f"  sec: {sec}", f"  nsec: {nsec}"]

        return [
            f"history: {self.history}",
            f"depth: {int(self.depth)}",
            f"reliability: {self.reliability}",
            f"durability: {self.durability}",
            *duration("deadline", self.deadline_ns),
            *duration("lifespan", self.lifespan_ns),
            f"liveliness: {self.liveliness}",
            *duration("liveliness_lease_duration", self.liveliness_lease_duration_ns),
            f"avoid_ros_namespace_conventions: {'true' if self.avoid_ros_namespace_conventions else 'false'}",
        ]


def offered_qos_yaml(profiles: Sequence[QosProfile]) -> str:
    """rosbag2's ``offered_qos_profiles`` string: a YAML sequence, one item per publisher.

    The layout is what yaml-cpp's ``YAML::Dump`` emits for rosbag2's encoder
    (metadata version 9, Jazzy and later: policies as names, durations as
    ``sec``/``nsec``, no trailing newline); an empty list is ``"[]"``.
    """
    if not profiles:
        return "[]"
    items = []
    for profile in profiles:
        lines = profile._yaml_lines()
        items.append("\n".join(["- " + lines[0]] + ["  " + line for line in lines[1:]]))
    return "\n".join(items)


def parse_offered_qos(text: str) -> list[dict[str, Any]]:
    """Parse an ``offered_qos_profiles`` string (any rosbag2 version) to plain dicts.

    Policies recorded as integers (metadata version <= 8, Humble/Iron) are
    turned into names; durations become nanoseconds (None for infinite).

    Raises
    ------
    InvalidInputError
        If the text is not a YAML sequence of mappings.
    """
    import yaml

    if not text or not text.strip():
        return []
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"offered_qos_profiles is not valid YAML: {exc}") from None
    if loaded is None:
        return []
    if not isinstance(loaded, list) or not all(isinstance(p, dict) for p in loaded):
        raise InvalidInputError("offered_qos_profiles must be a YAML sequence of mappings")

    # rmw enum order: SYSTEM_DEFAULT=0, then as listed
    enums = {"history": _HISTORY, "reliability": _RELIABILITY, "durability": _DURABILITY, "liveliness": _LIVELINESS}
    out = []
    for profile in loaded:
        item: dict[str, Any] = {}
        for key, value in profile.items():
            if key in enums and isinstance(value, int):
                names = enums[key]
                value = names[value] if 0 <= value < len(names) else "unknown"
            elif isinstance(value, dict) and "sec" in value:
                sec, nsec = int(value["sec"]), int(value.get("nsec", 0))
                infinite = (sec, nsec) in (
                    (_INFINITE_SEC, _INFINITE_NSEC),
                    (0x7FFFFFFF, 0xFFFFFFFF),
                    (0x7FFFFFFF, 0x7FFFFFFF),
                )
                value = None if infinite else sec * 1_000_000_000 + nsec
            item[key] = value
        out.append(item)
    return out


def _compression_type(name: str):
    from mcap.writer import CompressionType

    try:
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[name]
    except KeyError:
        raise ConfigurationError(f"compression must be one of {COMPRESSIONS}, got {name!r}") from None
    module = {"zstd": "zstandard", "lz4": "lz4.frame"}.get(name)
    if module is not None:
        import importlib

        try:
            importlib.import_module(module)
        except ImportError:
            package = module.split(".")[0]
            raise ConfigurationError(
                f"{name} compression needs the Python package {package!r} (pip install {package}); "
                "or choose compression 'none'"
            ) from None
    return kind


def _is_rclpy_message(message: Any) -> bool:
    return hasattr(type(message), "get_fields_and_field_types") and hasattr(type(message), "_TYPE_SUPPORT")


class BagWriter:
    """Write a single-file rosbag2-compatible MCAP recording.

    Parameters
    ----------
    output : str, Path or binary stream
        File to create (overwritten), or a writable binary stream (e.g. ``BytesIO``;
        left open on :meth:`close`).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Target uncompressed chunk size in bytes (rosbag2's default is 768 KiB;
        1 MiB keeps one 1280x720 mono8 frame per chunk).

    Notes
    -----
    Use as a context manager (or call :meth:`close`): the summary and footer are
    written only then, although a file cut short is still readable up to its
    last complete chunk (see :mod:`camcal_ros.bag.reader`).
    """

    def __init__(
        self,
        output: str | os.PathLike[str] | IO[bytes],
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
    ):
        from mcap.writer import Writer

        from .. import __version__

        kind = _compression_type(compression)
        if int(chunk_size) <= 0:
            raise ConfigurationError(f"chunk_size must be positive, got {chunk_size}")
        if isinstance(output, (str, os.PathLike)):
            self._stream: IO[bytes] = open(Path(output), "wb")
            self._owns_stream = True
        else:
            self._stream = output
            self._owns_stream = False
        self.compression = compression
        self._writer = Writer(self._stream, chunk_size=int(chunk_size), compression=kind)
        self._writer.start(profile="ros2", library=f"camcal_ros/{__version__}")
        self._schemas: dict[str, int] = {}  # type name -> schema id
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._types: dict[str, str] = {}  # topic -> type name
        self._encoders: dict[str, Any] = {}  # type name -> CDR encoder (.cdr)
        self._sequence: dict[str, int] = {}
        self.message_count = 0
        self._closed = False

    # ----------------------------------------------------------------- setup

    def add_topic(
        self,
        topic: str,
        type_name: str,
        qos: Sequence[QosProfile] = (QosProfile(),),
        definition_source: str = "auto",
    ) -> None:
        """Register a topic (Schema + Channel records). Call once per topic before writing.

        Parameters
        ----------
        topic : str
            Absolute topic name, e.g. ``"/camera/image_raw"``.
        type_name : str
            ``pkg/msg/Type``.
        qos : sequence of QosProfile
            Offered profiles to record (one per publisher).
        definition_source : {"auto", "installed", "shipped"}
            Where the ``.msg`` texts come from (see :func:`~camcal_ros.bag.schemas.message_definition`).

        Raises
        ------
        ConfigurationError
            If the topic is already registered, or its type has no definition.
        """
        self._check_open()
        if not topic.startswith("/"):
            raise ConfigurationError(f"topic {topic!r} must be absolute (start with '/')")
        if topic in self._channels:
            raise ConfigurationError(f"topic {topic} is already registered (type {self._types[topic]})")
        type_name = normalize_type_name(type_name)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            text = message_definition(type_name, definition_source)
            schema_id = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING, data=text.encode("utf-8")
            )
            self._schemas[type_name] = schema_id
        metadata = {"offered_qos_profiles": offered_qos_yaml(list(qos))}
        hash_string = type_hash(type_name)
        if hash_string:
            metadata["topic_type_hash"] = hash_string
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )
        self._types[topic] = type_name
        self._sequence[topic] = 0

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP Metadata record (string keys and values).

        Written where it is called: call it before the messages so that a
        recording cut short still carries it.
        """
        self._check_open()
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise InvalidInputError("metadata keys and values must be strings")
        self._writer.add_metadata(name, dict(data))

    # ----------------------------------------------------------------- writing

    def _encode(self, topic: str, message: Any) -> bytes:
        if isinstance(message, (bytes, bytearray, memoryview)):
            return bytes(message)
        if _is_rclpy_message(message):
            from rclpy.serialization import serialize_message

            return serialize_message(message)
        type_name = self._types[topic]
        encoder = self._encoders.get(type_name)
        if encoder is None:
            from .cdr import message_encoder

            encoder = message_encoder(type_name, message_definition(type_name))
            self._encoders[type_name] = encoder
        try:
            return encoder(message)
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise InvalidInputError(f"cannot encode message for {topic} as {type_name}: {exc}") from None

    def write(
        self,
        topic: str,
        message: Any,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one message.

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_topic`.
        message : dict, rclpy message, or bytes
            bytes are taken as serialized CDR.
        log_time_ns : int, optional
            Receive time, ns. Default: the message's ``header.stamp`` (messages
            without a header need an explicit time).
        publish_time_ns : int, optional
            Default: ``log_time_ns``.
        """
        self._check_open()
        channel_id = self._channels.get(topic)
        if channel_id is None:
            raise ConfigurationError(f"topic {topic} is not registered; call add_topic({topic!r}, type) first")
        if log_time_ns is None:
            log_time_ns = _header_stamp_ns(message)
            if log_time_ns is None:
                raise InvalidInputError(f"message on {topic} has no header.stamp; pass log_time_ns")
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise InvalidInputError(f"log time must be >= 0 ns, got {log_time_ns}")
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        data = self._encode(topic, message)
        self._sequence[topic] += 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=self._sequence[topic],
        )
        self.message_count += 1

    # ----------------------------------------------------------------- closing

    def _check_open(self) -> None:
        if self._closed:
            raise InvalidInputError("the recording is already closed")

    def close(self) -> None:
        """Write the summary and footer; close the file if this writer opened it."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            if self._owns_stream:
                self._stream.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _header_stamp_ns(message: Any) -> int | None:
    from .messages import stamp_to_ns

    try:
        header = message["header"] if isinstance(message, dict) else message.header
        stamp = header["stamp"] if isinstance(header, dict) else header.stamp
        return stamp_to_ns(stamp)
    except (KeyError, AttributeError, TypeError):
        return None
