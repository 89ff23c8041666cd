"""Recovering unfinished episode files (``*.mcap.part``) after a crash (docs/design.md § Recording).

A ``.part`` is read linearly up to its first broken record (:func:`recorders.reading.read_linear`);
the good records are rewritten in their order into a valid ``episode_NNNNNN.mcap``, followed by an
EpisodeEvent ``RECOVERED``, a ``recovery`` metadata record and the episode summary rebuilt from
the stream; the manifest marks the entry recovered. The ``.part`` is removed once the new file is
durable.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Message
from mcap.writer import CompressionType, Writer

from recorders.encode import EVENT_TYPES, episode_event, ns
from recorders.episode_entry import EpisodeEntry, sha256_file, utc_now
from recorders.manifest import Manifest
from recorders.reading import LinearRead, read_linear
from recorders.storage import PART_SUFFIX, episode_index, fsync_dir
from teleop_data.schemas import (
    MESSAGE_CLASSES,
    MESSAGE_ENCODING,
    METADATA_EPISODE,
    METADATA_RECOVERY,
    METADATA_SUMMARY,
    TOPIC_EPISODE,
    TOPIC_HEALTH,
    TOPIC_SCHEMAS,
    TOPIC_TICK,
    decode,
    file_descriptor_set,
    v1,
)
from teleop_data.schemas.summary import EpisodeSummary

_EVENT_NAMES = {v: k for k, v in EVENT_TYPES.items()}


@dataclass
class RecoveryResult:
    """What recovering one ``.part`` gave. Times in s (sim time)."""

    part: Path
    output: Path
    messages: int
    ticks: int
    last_sim_time: float
    stopped_at: str | None  # why the linear read stopped (None: the file was complete)
    entry: EpisodeEntry

    def describe(self) -> str:
        why = f"; stream ended: {self.stopped_at}" if self.stopped_at else ""
        return (
            f"recovered {self.part.name} → {self.output.name}: {self.messages} messages, "
            f"{self.ticks} ticks, {self.last_sim_time:.2f} s of sim time{why}"
        )


@dataclass
class _Channels:
    """The copied file's channels: old channel id → new id, and → (topic, schema name)."""

    ids: dict[int, int] = field(default_factory=dict)
    topics: dict[int, tuple[str, str]] = field(default_factory=dict)

    def new_id_of(self, topic: str) -> int | None:
        return next((new for old, new in self.ids.items() if self.topics[old][0] == topic), None)


@dataclass
class _Stream:
    """What the kept messages say about the episode. ``events``: (sim time s, event name);
    ``last_log_time`` and ``last_publish_time`` ns (MCAP times)."""

    ticks: int = 0
    last_tick: v1.ControlTick | None = None
    last_health: v1.RecorderHealth | None = None
    events: list[tuple[float, str]] = field(default_factory=list)
    last_log_time: int = 0
    last_publish_time: int = 0

    @property
    def sim_time(self) -> float:
        """Sim time (s) of the last kept tick (0 without one)."""
        return self.last_tick.sim_time if self.last_tick is not None else 0.0

    def note(self, topic: str, schema: str, msg: Message) -> None:
        self.last_log_time = max(self.last_log_time, msg.log_time)
        self.last_publish_time = msg.publish_time
        if topic == TOPIC_TICK:
            self.ticks += 1
            self.last_tick = decode(schema, msg.data)
        elif topic == TOPIC_EPISODE:
            ev = decode(schema, msg.data)
            self.events.append((ev.sim_time, _EVENT_NAMES.get(ev.type, str(ev.type))))
        elif topic == TOPIC_HEALTH:
            self.last_health = decode(schema, msg.data)


@dataclass(frozen=True)
class _Recovered:
    """What the rewritten file holds beyond the copied records (for the manifest entry)."""

    stream: _Stream
    metadata: dict[str, dict[str, str]]  # the .part's metadata records by name
    summary: dict[str, str]  # the episode summary record as written
    episode: int
    detail: str


def recover_part(part: Path) -> RecoveryResult:
    """Rewrite ``part`` into a valid ``.mcap`` next to it (see the module doc)."""
    part = Path(part)
    final = _output_path(part)
    got = read_linear(part)
    tmp = part.with_name(part.name + ".recovering")
    with open(tmp, "wb") as f:
        rec = _write_recovered(Writer(f, compression=CompressionType.ZSTD), got, part)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    fsync_dir(final.parent)
    part.unlink()
    fsync_dir(final.parent)
    entry = _manifest_entry(final, rec, len(got.messages) + 1)
    stream = rec.stream
    return RecoveryResult(
        part, final, len(got.messages), stream.ticks, stream.sim_time, got.error, entry
    )


def _output_path(part: Path) -> Path:
    """The ``episode_NNNNNN.mcap`` that ``part`` becomes (refused if it is taken)."""
    if not part.name.endswith(PART_SUFFIX):
        raise ValueError(f"{part} is not a {PART_SUFFIX} file")
    final = part.with_name(part.name.removesuffix(".part"))
    if final.exists():
        raise FileExistsError(
            f"{final.name} already exists next to {part.name}; move one of them away and retry"
        )
    return final


def _write_recovered(w: Writer, got: LinearRead, part: Path) -> _Recovered:
    """The whole new file: the kept records in their order, then the RECOVERED event, the
    ``recovery`` record and the rebuilt summary; ``w`` is finished."""
    library = got.header.library if got.header else ""
    w.start(profile=got.header.profile if got.header else "", library=library)
    channels = _copy_schemas_and_channels(w, got)
    for m in got.metadata:
        if m.name not in (METADATA_SUMMARY, METADATA_RECOVERY):
            w.add_metadata(m.name, dict(m.metadata))
    for a in got.attachments:
        w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
    stream = _copy_messages(w, got, channels)
    detail = f"recovered {len(got.messages)} messages from {part.name}" + (
        f"; stream ended: {got.error}" if got.error else ""
    )
    episode = episode_index(part.name) or 0
    _add_recovered_event(w, channels, stream, episode, detail)
    metadata = {m.name: dict(m.metadata) for m in got.metadata}
    summary = _summary(stream, metadata, len(got.messages) + 1).to_metadata()
    w.add_metadata(METADATA_RECOVERY, _recovery_record(part, got, stream))
    w.add_metadata(METADATA_SUMMARY, summary)
    w.finish()
    return _Recovered(stream, metadata, summary, episode, detail)


def _copy_schemas_and_channels(w: Writer, got: LinearRead) -> _Channels:
    schema_ids = {
        old: w.register_schema(s.name, s.encoding, s.data) for old, s in got.schemas.items()
    }
    out = _Channels()
    for old, c in got.channels.items():
        out.ids[old] = w.register_channel(
            c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
        )
        schema = got.schemas.get(c.schema_id)
        out.topics[old] = (c.topic, schema.name if schema else "")
    return out


def _copy_messages(w: Writer, got: LinearRead, channels: _Channels) -> _Stream:
    """Every kept message whose channel is known, unchanged and in order; what they say."""
    stream = _Stream()
    for msg in got.messages:
        cid = channels.ids.get(msg.channel_id)
        if cid is None:  # a message whose channel record was lost cannot be decoded
            continue
        w.add_message(cid, msg.log_time, msg.data, msg.publish_time, msg.sequence)
        topic, schema = channels.topics[msg.channel_id]
        stream.note(topic, schema, msg)
    return stream


def _add_recovered_event(
    w: Writer, channels: _Channels, stream: _Stream, episode: int, detail: str
) -> None:
    """The closing EpisodeEvent ``RECOVERED`` (on a new episode channel if the file had none),
    logged at the last kept log time so that times stay in order."""
    channel = channels.new_id_of(TOPIC_EPISODE)
    if channel is None:
        sid = w.register_schema(
            "teleop.v1.EpisodeEvent",
            MESSAGE_ENCODING,
            file_descriptor_set(MESSAGE_CLASSES[TOPIC_SCHEMAS[TOPIC_EPISODE]]),
        )
        channel = w.register_channel(TOPIC_EPISODE, MESSAGE_ENCODING, sid)
    last = stream.last_tick
    sim_t = stream.sim_time
    tick_no = (last.tick + 1) if last is not None else 0
    ev = episode_event("recovered", sim_t, tick_no, episode, detail, "recovery")
    publish = max(stream.last_publish_time, ns(sim_t))
    w.add_message(channel, stream.last_log_time, ev.SerializeToString(), publish)


def _summary(stream: _Stream, metadata: dict[str, dict[str, str]], messages: int) -> EpisodeSummary:
    """The episode summary rebuilt from the stream: the first save/discard (else timeout or
    interrupted, else ``incomplete``) is the outcome, the last mark wins; ``messages`` counts
    the RECOVERED event; the duration (s) adds one control step to the last tick's time."""
    names = [e for _, e in stream.events]
    outcome = next((e for e in names if e in ("save", "discard")), None)
    if outcome is None:
        outcome = next((e for e in names if e in ("timeout", "interrupted")), "incomplete")
    marks = [e for e in names if e in ("mark_success", "mark_fail")]
    rates = json.loads(metadata.get("session", {}).get("rates", "{}"))
    dt = float(rates.get("control_dt", 0.02))
    last, health = stream.last_tick, stream.last_health
    return EpisodeSummary(
        outcome=outcome,
        marked=marks[-1].removeprefix("mark_") if marks else None,
        success=bool(last.success) if last is not None else False,
        ticks=stream.ticks,
        duration_s=(stream.sim_time + dt) if last is not None else 0.0,
        messages=messages,
        dropped_ticks=health.dropped if health is not None else 0,
        events=(*stream.events, (stream.sim_time, "recovered")),
        recovered=True,
    )


def _recovery_record(part: Path, got: LinearRead, stream: _Stream) -> dict[str, str]:
    return {
        "source": part.name,
        "recovered_at": utc_now(),
        "messages": str(len(got.messages)),
        "stopped_at": got.error or "",
        "last_log_time": str(stream.last_log_time),
        "last_sim_time": f"{stream.sim_time:.6f}",
    }


def _manifest_entry(final: Path, rec: _Recovered, messages: int) -> EpisodeEntry:
    """The manifest entry of the finished file, from its episode record and summary."""
    ep = rec.metadata.get(METADATA_EPISODE, {})
    force = json.loads(ep.get("force", "{}") or "{}")
    seed = ep.get("seed")
    summary = EpisodeSummary.from_metadata(rec.summary)
    return EpisodeEntry(
        file=final.name,
        index=rec.episode,
        task=ep.get("task", ""),
        seed=int(seed) if seed not in (None, "") else None,
        controller=ep.get("controller", ""),
        input=ep.get("input", ""),
        force_n=float(force.get("magnitude_n", 0.0)),
        outcome=summary.outcome,
        marked=summary.marked,
        success=summary.success,
        duration_s=summary.duration_s,
        ticks=rec.stream.ticks,
        messages=messages,
        drops=summary.dropped_ticks,
        recovered=True,
        bytes=final.stat().st_size,
        sha256=sha256_file(final),
        model_hash=ep.get("model_hash", ""),
        started_at=ep.get("started_at", ""),
        note=rec.detail,
    )


def recover_folder(folder: Path, manifest: Manifest | None = None) -> list[RecoveryResult]:
    """Recover every ``*.mcap.part`` in ``folder`` and record them in its manifest (the caller
    holds the folder's lock), after :meth:`Manifest.reconcile` has added the finished files it
    lacked (its notes say so). Returns one result per recovered file; a file that cannot be
    recovered raises."""
    folder = Path(folder)
    manifest = manifest or Manifest.load(folder)
    manifest.reconcile()
    out = []
    for part in sorted(folder.glob(f"*{PART_SUFFIX}")):
        r = recover_part(part)
        manifest.upsert(r.entry)
        manifest.save()
        out.append(r)
    return out
