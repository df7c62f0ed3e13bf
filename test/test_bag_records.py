"""The one MCAP record parser (bag/records.py) that the reader and the journal share.

Its promise: a record is yielded only when all its bytes are there; damage (a
cut, a bad opcode, a length that claims more than the file holds) stops the
iteration with the offset of the damaged record, without reading what the
damaged length claims.
"""

from __future__ import annotations

import io
import struct

import pytest
from mcap.writer import CompressionType, Writer

from camcal_ros.bag.records import (
    MAGIC,
    RecordDamage,
    chunk_records,
    iter_records,
    magic_status,
    parse_record,
)


def _mcap_bytes(chunked: bool = True, n: int = 5) -> bytes:
    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.NONE, use_chunking=chunked, chunk_size=64)
    writer.start(profile="ros2", library="test")
    schema = writer.register_schema("pkg/msg/T", "ros2msg", b"uint8 a\n")
    channel = writer.register_channel("/t", "cdr", schema)
    for i in range(n):
        writer.add_message(channel, log_time=i, data=bytes([0, 1, 0, 0, i]), publish_time=i, sequence=i)
    writer.finish()
    return buffer.getvalue()


def _data_records(data: bytes, **kwargs) -> list:
    stream = io.BytesIO(data)
    stream.seek(len(MAGIC))
    return list(iter_records(stream, size=len(data), **kwargs))


def test_magic_status():
    assert magic_status(MAGIC) == "mcap"
    assert magic_status(MAGIC[:3]) == "cut" and magic_status(b"") == "cut"
    assert magic_status(b"\x89PNG\r\n\x1a\n") == "foreign"


def test_an_intact_file_gives_every_record_and_its_messages():
    from mcap.opcode import Opcode

    data = _mcap_bytes(chunked=False)
    records = [parse_record(r.opcode, r.body, r.offset) for r in _data_records(data)]
    payloads = [m.data[-1] for m in records if type(m).__name__ == "Message"]
    assert payloads == [0, 1, 2, 3, 4]
    chunked = _data_records(_mcap_bytes(chunked=True))
    inner = [
        m.data[-1]
        for r in chunked
        if r.opcode == Opcode.CHUNK
        for m in chunk_records(parse_record(r.opcode, r.body, r.offset))
        if type(m).__name__ == "Message"
    ]
    assert inner == [0, 1, 2, 3, 4]


def test_a_cut_at_any_byte_yields_only_whole_records_then_says_truncated():
    data = _mcap_bytes(chunked=False)
    whole = _data_records(data)
    ends = [r.offset + 9 + len(r.body) for r in whole]
    data_end = ends[-1]  # the DataEnd record follows the last yielded record
    for cut in range(len(MAGIC), data_end + 1):
        stream = io.BytesIO(data[:cut])
        stream.seek(len(MAGIC))
        got = []
        with pytest.raises(RecordDamage) as info:
            for record in iter_records(stream, size=cut):
                got.append(record)
        assert "truncated" in info.value.reason
        assert got == [r for r, end in zip(whole, ends) if end <= cut], cut
        assert info.value.offset == (ends[len(got) - 1] if got else len(MAGIC))


def test_a_damaged_length_is_found_before_anything_is_read():
    data = bytearray(_mcap_bytes(chunked=False))
    first = _data_records(bytes(data))[1]  # after the Header record
    struct.pack_into("<Q", data, first.offset + 1, 2**62)  # claims 4 EB

    class Guard(io.BytesIO):
        def read(self, n=-1):
            assert n is not None and 0 <= n < 2**20, f"asked to read {n} bytes"
            return super().read(n)

    stream = Guard(bytes(data))
    stream.seek(len(MAGIC))
    with pytest.raises(RecordDamage) as info:
        list(iter_records(stream, size=len(data)))
    assert info.value.offset == first.offset and "truncated" in info.value.reason


def test_invalid_opcodes_are_damage_and_private_records_are_skipped():
    data = bytearray(_mcap_bytes(chunked=False))
    records = _data_records(bytes(data))
    zeroed = bytearray(data)
    zeroed[records[2].offset] = 0x00
    with pytest.raises(RecordDamage, match="opcode 0x00") as info:
        _data_records(bytes(zeroed))
    assert info.value.offset == records[2].offset
    private = bytearray(data)
    private[records[2].offset] = 0x80  # a private record of the same length
    assert [r.offset for r in _data_records(bytes(private))] == [r.offset for i, r in enumerate(records) if i != 2]


def test_unparsable_bodies_and_chunks_are_record_damage():
    from mcap.opcode import Opcode

    with pytest.raises(RecordDamage, match="unreadable record") as info:
        parse_record(Opcode.METADATA, b"\xff\xff\xff\x7f", offset=77)
    assert info.value.offset == 77
    chunk = next(r for r in _data_records(_mcap_bytes(chunked=True)) if r.opcode == Opcode.CHUNK)
    body = bytearray(chunk.body)
    body[-3] ^= 0xFF  # a flipped bit in the records: the CRC catches it
    with pytest.raises(RecordDamage, match="CRC"):
        chunk_records(parse_record(Opcode.CHUNK, bytes(body)), chunk.offset)
