"""Damage-tolerant framing of MCAP records: the one parser the reader and the journal share.

An MCAP file (https://mcap.dev/spec) is the 8-byte magic, then records of
``opcode (uint8) | length (uint64 LE) | body (length bytes)``. A recording cut
short, a flipped bit or a damaged length must never make us read past a
record's end, misinterpret the next one, or allocate what a damaged length
claims. Everything here reads one record at a time, checks its length against
what the file can hold *before* reading it, and turns any failure into
:class:`RecordDamage` with the byte offset of the damaged record, so that a
caller can deliver what came before and say where the damage is.

``mcap``'s own parsers (``mcap.records``, ``mcap.stream_reader.breakup_chunk``)
decode record bodies; their exceptions on damaged bytes (``EndOfFile``,
``struct.error``, ``UnicodeDecodeError``, ``CRCValidationError``, zstd/lz4
errors, ...) are all reported as :class:`RecordDamage`.

Callers: :mod:`.reader` (recordings, including zstd-compressed streams that
cannot seek) and :mod:`.journal` (the observation journal).
"""

from __future__ import annotations

import functools
import io
import struct
from collections.abc import Container, Iterator
from typing import IO, Any, NamedTuple

__all__ = [
    "MAGIC",
    "FOOTER_RECORD_SIZE",
    "RECORD_PREFIX",
    "RawRecord",
    "RecordDamage",
    "chunk_records",
    "describe",
    "iter_records",
    "magic_status",
    "parse_record",
]

MAGIC = b"\x89MCAP0\r\n"
#: opcode, length; then the body.
RECORD_PREFIX = struct.Struct("<BQ")
#: A whole Footer record: opcode, length, summary_start, summary_offset_start, summary_crc.
FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
#: Opcodes 0x80..0xFF are reserved for private records (skipped); below that, only
#: the spec's own. Any other opcode is damage (a zero byte where a record should start).
_FIRST_PRIVATE_OPCODE = 0x80


class RecordDamage(Exception):
    """The record at ``offset`` (bytes from the start of the file) is damaged or cut short.

    ``reason`` says what is wrong; it contains ``"truncated"`` when the data simply ends early.
    """

    def __init__(self, reason: str, offset: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.offset = offset


class RawRecord(NamedTuple):
    """One framed record: ``offset`` of its opcode byte in the file, ``opcode``, ``body`` bytes."""

    offset: int
    opcode: int
    body: bytes


def describe(exc: BaseException) -> str:
    """A short description of why ``mcap`` could not read a record."""
    text = str(exc).strip()
    name = type(exc).__name__
    if name == "CRCValidationError":
        return "chunk CRC mismatch: the bytes were altered"
    # zstandard raises ZstdError, lz4 a RuntimeError naming LZ4F
    if name == "ZstdError" or "LZ4" in text.upper():
        return f"chunk does not decompress ({_clip(text, 200) or name})"
    return f"{name}: {_clip(text, 200)}" if text else name


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def magic_status(head: bytes) -> str:
    """``"mcap"`` if ``head`` (the first 8 bytes) is the MCAP magic, ``"cut"`` if a prefix of it, else ``"foreign"``."""
    if head == MAGIC:
        return "mcap"
    return "cut" if len(head) < len(MAGIC) and MAGIC.startswith(head) else "foreign"


@functools.cache
def _valid_opcodes() -> frozenset[int]:
    from mcap.opcode import Opcode

    return frozenset(int(op) for op in Opcode)


@functools.cache
def _parsers() -> dict[int, Any]:
    """Opcode -> ``mcap.records`` parser of the records we use (Message is read apart: it needs the length)."""
    from mcap import records as r
    from mcap.opcode import Opcode

    return {
        Opcode.SCHEMA: r.Schema.read,
        Opcode.CHANNEL: r.Channel.read,
        Opcode.CHUNK: r.Chunk.read,
        Opcode.CHUNK_INDEX: r.ChunkIndex.read,
        Opcode.METADATA: r.Metadata.read,
        Opcode.METADATA_INDEX: r.MetadataIndex.read,
        Opcode.STATISTICS: r.Statistics.read,
        Opcode.HEADER: r.Header.read,
        Opcode.FOOTER: r.Footer.read,
        Opcode.DATA_END: r.DataEnd.read,
    }


def iter_records(
    stream: IO[bytes],
    start: int = len(MAGIC),
    size: int | None = None,
    skip: Container[int] = (),
    to_end: bool = False,
) -> Iterator[RawRecord]:
    """The records of ``stream`` from its current position (file offset ``start``).

    Parameters
    ----------
    stream : binary file object
        Positioned at ``start`` (after the magic, for the data section).
        Need not be seekable (a zstd decompression stream).
    start : int
        File offset of the stream's current position; offsets are reported from it.
    size : int, optional
        Bytes the stream holds from file offset 0 (the file size). A record whose
        length runs past it is damage, found before anything is read. Without
        it (a decompression stream) the length is checked by reading.
    skip : container of int
        Opcodes whose bodies are skipped (seeked over when the stream can) and
        not yielded, e.g. chunks when only Metadata records are wanted.
    to_end : bool
        False (the data section): stop cleanly at DataEnd or Footer; the end of
        the data before either is damage ("truncated"). True (a summary section
        held in memory): stop cleanly where the data ends.

    Yields
    ------
    RawRecord

    Raises
    ------
    RecordDamage
        At the first record that is cut short, has an invalid opcode, or cannot
        be read from the stream (a damaged compressed file).
    """
    from mcap.opcode import Opcode

    valid = _valid_opcodes()
    seekable = stream.seekable() if hasattr(stream, "seekable") else False

    def read(n: int, at: int) -> bytes:
        try:
            return stream.read(n)
        except Exception as exc:  # a damaged compressed file fails inside the decompressor
            raise RecordDamage(f"file does not decompress ({describe(exc)})", at) from None

    offset = start
    while True:
        prefix = read(RECORD_PREFIX.size, offset)
        if not prefix:
            if to_end:
                return
            raise RecordDamage(
                "file ends without a footer (truncated: the writer was killed or is still running)", offset
            )
        if len(prefix) < RECORD_PREFIX.size:
            raise RecordDamage("file ends inside a record header (truncated)", offset)
        opcode, length = RECORD_PREFIX.unpack(prefix)
        if opcode not in valid and opcode < _FIRST_PRIVATE_OPCODE:
            # Strict on purpose: skipping it would skip whatever the damaged bytes were, and
            # deliver later records as if nothing were missing.
            what = "damaged bytes" if opcode == 0 else "damaged bytes, or a record type newer than the mcap package"
            raise RecordDamage(f"invalid record opcode 0x{opcode:02x} ({what})", offset)
        end = offset + RECORD_PREFIX.size + length
        if size is not None and end > size:  # checked first: a damaged length can claim exabytes
            raise RecordDamage("file ends inside a record (truncated)", offset)
        if opcode in skip or opcode >= _FIRST_PRIVATE_OPCODE:
            if seekable:
                stream.seek(length, io.SEEK_CUR)
            else:
                _discard(read, length, offset)
            offset = end
            continue
        body = read(length, offset)
        if len(body) < length:
            raise RecordDamage("file ends inside a record (truncated)", offset)
        if not to_end and opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return  # the data section is complete
        yield RawRecord(offset, opcode, body)
        offset = end


def _discard(read: Any, length: int, offset: int) -> None:
    """Read and drop ``length`` bytes in bounded pieces (a stream that cannot seek)."""
    remaining = length
    while remaining:
        piece = read(min(remaining, 1 << 20), offset)
        if not piece:
            raise RecordDamage("file ends inside a record (truncated)", offset)
        remaining -= len(piece)


def parse_record(opcode: int, body: bytes, offset: int | None = None) -> Any:
    """The ``mcap.records`` object of one record body; None for records we do not use.

    Raises
    ------
    RecordDamage
        If the body does not parse (``offset`` is reported with it).
    """
    from mcap import records as r
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode

    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            return r.Message.read(stream, len(body))
        parser = _parsers().get(opcode)
        return parser(stream) if parser is not None else None
    except Exception as exc:  # mcap raises EndOfFile, struct.error, UnicodeDecodeError, ... on damage
        raise RecordDamage(f"unreadable record ({describe(exc)})", offset) from None


def chunk_records(chunk: Any, offset: int | None = None) -> list:
    """The records inside an ``mcap.records.Chunk``, decompressed and CRC-checked.

    Raises
    ------
    RecordDamage
        If the chunk's compression is unknown, it does not decompress, its CRC
        does not match, or a record inside it does not parse.
    """
    from mcap.stream_reader import breakup_chunk

    if chunk.compression not in ("", "zstd", "lz4"):
        raise RecordDamage(f"chunk compressed with unsupported {_clip(repr(chunk.compression), 40)}", offset)
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except Exception as exc:  # a damaged chunk can make the mcap parsers raise anything
        raise RecordDamage(describe(exc), offset) from None
