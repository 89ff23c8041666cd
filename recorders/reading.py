"""Reading recordings back: finished files through ``mcap``'s seeking reader, unfinished
(``.part``) ones linearly up to the first broken record."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from recorders.episode_entry import EpisodeEntry, sha256_file
from recorders.storage import episode_index
from teleop_data.schemas import (
    METADATA_EPISODE,
    METADATA_SUMMARY,
    decode,
)
from teleop_data.schemas.summary import EpisodeSummary


@dataclass
class DecodedMessage:
    topic: str
    schema: str
    log_time: int
    publish_time: int
    sequence: int
    message: object


def iter_messages(path: Path, topics: Iterable[str] | None = None) -> Iterator[DecodedMessage]:
    """Decoded messages of a finished recording in log-time order (optionally some topics)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(topics=list(topics) if topics else None):
            yield DecodedMessage(
                channel.topic,
                schema.name,
                msg.log_time,
                msg.publish_time,
                msg.sequence,
                decode(schema.name, msg.data),
            )


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """Metadata records of a finished recording by name (a later record of a name wins)."""
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def read_attachments(path: Path) -> dict[str, bytes]:
    with open(path, "rb") as f:
        return {a.name: a.data for a in make_reader(f).iter_attachments()}


@dataclass
class LinearRead:
    """Everything a linear read of a (possibly truncated) file got before it stopped."""

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    error: str | None = None  # why the read stopped (None: it reached the footer)


def read_linear(path: Path) -> LinearRead:
    """Read ``path`` front to back with the non-seeking reader, keeping every record up to the
    first one that is truncated or fails its CRC (a chunk is kept only whole)."""
    out = LinearRead()
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 31)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    out.messages.append(rec)
                elif isinstance(rec, Schema):
                    out.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    out.channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    out.metadata.append(rec)
                elif isinstance(rec, Attachment):
                    out.attachments.append(rec)
                elif isinstance(rec, Header):
                    out.header = rec
        except Exception as e:  # the contract: stop at the first broken record, whatever it is
            out.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    return out


def entry_from_file(path: Path) -> EpisodeEntry:
    """A manifest entry from a finished episode file's own metadata."""
    path = Path(path)
    meta = read_metadata(path)
    ep = meta.get(METADATA_EPISODE, {})
    summ = meta.get(METADATA_SUMMARY, {})
    index = episode_index(path.name)

    def num(d: dict, k: str, cast, default):
        try:
            return cast(d[k])
        except (KeyError, ValueError, TypeError):
            return default

    force = json.loads(ep.get("force", "{}") or "{}")
    summary = EpisodeSummary.from_metadata(summ)
    return EpisodeEntry(
        file=path.name,
        index=index if index is not None else -1,
        task=ep.get("task", ""),
        seed=num(ep, "seed", int, None),
        controller=ep.get("controller", ""),
        input=ep.get("input", ""),
        force_n=float(force.get("magnitude_n", 0.0)),
        outcome=summary.outcome,
        marked=summary.marked,
        success=summary.success,
        duration_s=summary.duration_s,
        ticks=summary.ticks,
        messages=summary.messages or 0,
        drops=summary.dropped_ticks,
        recovered=summary.recovered,
        bytes=path.stat().st_size,
        sha256=sha256_file(path),
        model_hash=ep.get("model_hash", ""),
        started_at=ep.get("started_at", ""),
        wall_s=summary.wall_s,
    )
