"""Messages of some topics from a finished MCAP file, fast.

``mcap``'s reader parses every record of every chunk into Python objects (~9 µs each); an episode
has ~4,900 messages of which the converter needs ~1,300, so that parsing was most of reading a
file. Here the summary (channels, schemas, chunk index) still comes from ``mcap`` (read once:
:func:`summary`); each chunk with a wanted channel is decompressed and its CRC checked, and the
chunk's MessageIndex records (written after it: per channel, the offset of every message in the
uncompressed chunk) say where the wanted messages are, so no other record is touched. A chunk
without message indexes has its records walked by their (opcode, length) headers, as the MCAP
specification lays them out. Files without a chunk index or with an unknown compression go
through ``mcap``'s reader instead. A test checks that all paths give the same messages.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from mcap.reader import make_reader
from mcap.records import ChunkIndex

OP_CHUNK = 0x06
OP_MESSAGE = 0x05
OP_MESSAGE_INDEX = 0x07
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


def summary(data: bytes):
    """The file's MCAP summary (``mcap.records.Summary``, or None when it has none)."""
    return make_reader(io.BytesIO(data)).get_summary()


def _indexed_offsets(buf: memoryview, index: ChunkIndex, channels: Iterable[int]) -> np.ndarray:
    """Sorted offsets, in the uncompressed chunk, of the messages of ``channels`` (from the
    chunk's MessageIndex records: opcode, length, channel id, then (log time, offset) pairs)."""
    parts = []
    for cid in channels:
        off = index.message_index_offsets.get(cid)
        if off is None:
            continue
        op, length = _HEADER.unpack_from(buf, off)
        if op != OP_MESSAGE_INDEX or off + _HEADER.size + length > len(buf):
            raise ScanError(f"no message index record at byte {off} (opcode {op:#x})")
        body = off + _HEADER.size
        (got_cid,) = struct.unpack_from("<H", buf, body)
        (n,) = struct.unpack_from("<I", buf, body + 2)
        if got_cid != cid or n % 16 or n + 6 > length:
            raise ScanError(f"message index at byte {off} is not for channel {cid}")
        pairs = np.frombuffer(buf, dtype="<u8", count=n // 8, offset=body + 6).reshape(-1, 2)
        parts.append(pairs[:, 1])
    if not parts:
        return np.empty(0, dtype=np.uint64)
    return np.sort(np.concatenate(parts))


def iter_messages(data: bytes, topics: list[str], file_summary=None) -> Iterator[RawMessage]:
    """Messages on ``topics`` from the MCAP file ``data``, in file order (chunk by chunk).
    ``file_summary``: the file's :func:`summary`, if already read."""
    file_summary = summary(data) if file_summary is None else file_summary
    if file_summary is None or not file_summary.chunk_indexes:
        yield from _fallback(data, topics)
        return
    wanted = {
        cid: (ch.topic, file_summary.schemas[ch.schema_id].name if ch.schema_id else "")
        for cid, ch in file_summary.channels.items()
        if ch.topic in topics
    }
    if not wanted:
        return
    buf = memoryview(data)
    header, message = _HEADER.unpack_from, _MESSAGE.unpack_from
    for index in sorted(file_summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        present = [cid for cid in wanted if cid in index.message_index_offsets]
        if index.message_index_offsets and not present:
            continue
        records = _chunk_records(buf, index)
        view = memoryview(records)
        end = len(records)
        if present:
            for p in _indexed_offsets(buf, index, present).tolist():
                if p + 31 > end:
                    raise ScanError(f"a message index points past the end of its chunk ({p})")
                op, length = header(records, p)
                body = p + 9
                stop = body + length
                cid, _, log_time, publish_time = message(records, body)
                ch = wanted.get(cid)
                if op != OP_MESSAGE or stop > end or ch is None:
                    raise ScanError(f"a message index points at no message of its channel ({p})")
                yield RawMessage(
                    ch[0], ch[1], log_time, publish_time, bytes(view[body + 22 : stop])
                )
            continue
        p = 0
        while p < end:  # no message index: walk the records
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
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    for schema, channel, m in reader.iter_messages(topics=topics, log_time_order=False):
        yield RawMessage(
            channel.topic, schema.name if schema else "", m.log_time, m.publish_time, m.data
        )
