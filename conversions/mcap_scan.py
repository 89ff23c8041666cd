"""Messages of some topics from a finished MCAP file, fast.

``mcap``'s reader parses every record of every chunk into Python objects (~9 µs each); an episode
has ~4,400 messages of which the converter needs ~1,300, so that parsing was most of reading a
file. Here the summary (channels, schemas, chunk index) still comes from ``mcap``; each chunk is
then decompressed, its CRC checked, and its records walked by their (opcode, length) headers, as
the MCAP specification lays them out, keeping only the Message records of the wanted channels.
Files without a chunk index or with an unknown compression go through ``mcap``'s reader instead.
A test checks that both give the same messages.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

from mcap.reader import make_reader
from mcap.records import ChunkIndex

OP_CHUNK = 0x06
OP_MESSAGE = 0x05
_HEADER = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_FIXED = struct.Struct("<QQQI")  # start time, end time, uncompressed size, CRC


class ScanError(ValueError):
    """The file's bytes do not hold what its chunk index says (a damaged file)."""


@dataclass(frozen=True, slots=True)
class RawMessage:
    topic: str
    schema: str  # schema name ("" when the channel has none)
    log_time: int
    publish_time: int
    data: bytes


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if kind == "":
        return data
    if kind == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if kind == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ScanError(f"unknown chunk compression {kind!r}")


def _chunk_records(buf: memoryview, index: ChunkIndex) -> bytes:
    """The uncompressed records of the chunk that ``index`` points at."""
    off = index.chunk_start_offset
    op, length = _HEADER.unpack_from(buf, off)
    if op != OP_CHUNK:
        raise ScanError(f"no chunk record at byte {off} (opcode {op:#x})")
    p = off + _HEADER.size
    end = p + length
    if end > len(buf):
        raise ScanError(f"chunk at byte {off} runs past the end of the file")
    _, _, size, crc = _CHUNK_FIXED.unpack_from(buf, p)
    p += _CHUNK_FIXED.size
    (n,) = struct.unpack_from("<I", buf, p)
    kind = bytes(buf[p + 4 : p + 4 + n]).decode()
    p += 4 + n
    (n,) = struct.unpack_from("<Q", buf, p)
    p += 8
    if p + n > end:
        raise ScanError(f"chunk at byte {off}: records run past the chunk")
    data = _decompress(kind, bytes(buf[p : p + n]), size)
    if len(data) != size:
        raise ScanError(f"chunk at byte {off}: {len(data)} bytes uncompressed, expected {size}")
    if crc and zlib.crc32(data) != crc:
        raise ScanError(f"chunk at byte {off}: CRC mismatch")
    return data


def iter_messages(data: bytes, topics: list[str]) -> Iterator[RawMessage]:
    """Messages on ``topics`` from the MCAP file ``data``, in file order (chunk by chunk)."""
    import io

    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:
        yield from _fallback(data, topics)
        return
    wanted = {
        cid: (ch.topic, summary.schemas[ch.schema_id].name if ch.schema_id else "")
        for cid, ch in summary.channels.items()
        if ch.topic in topics
    }
    if not wanted:
        return
    buf = memoryview(data)
    header, message = _HEADER.unpack_from, _MESSAGE.unpack_from
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if not any(cid in wanted for cid in index.message_index_offsets):
            continue
        records = _chunk_records(buf, index)
        view = memoryview(records)
        p, end = 0, len(records)
        while p < end:
            op, length = header(records, p)
            body = p + 9
            p = body + length
            if p > end:
                raise ScanError("a record runs past the end of its chunk")
            if op != OP_MESSAGE:
                continue
            cid, _, log_time, publish_time = message(records, body)
            ch = wanted.get(cid)
            if ch is not None:
                yield RawMessage(ch[0], ch[1], log_time, publish_time, bytes(view[body + 22 : p]))


def _fallback(data: bytes, topics: list[str]) -> Iterator[RawMessage]:
    import io

    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    for schema, channel, m in reader.iter_messages(topics=topics, log_time_order=False):
        yield RawMessage(
            channel.topic, schema.name if schema else "", m.log_time, m.publish_time, m.data
        )
