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
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from recorders.encode import EVENT_TYPES, episode_event, ns
from recorders.manifest import EpisodeEntry, Manifest, sha256_file, utc_now
from recorders.reading import read_linear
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


def recover_part(part: Path) -> RecoveryResult:
    """Rewrite ``part`` into a valid ``.mcap`` next to it (see the module doc)."""
    part = Path(part)
    if not part.name.endswith(PART_SUFFIX):
        raise ValueError(f"{part} is not a {PART_SUFFIX} file")
    final = part.with_name(part.name.removesuffix(".part"))
    if final.exists():
        raise FileExistsError(
            f"{final.name} already exists next to {part.name}; move one of them away and retry"
        )
    got = read_linear(part)
    tmp = part.with_name(part.name + ".recovering")
    ticks = 0
    last_tick: v1.ControlTick | None = None
    last_health: v1.RecorderHealth | None = None
    events: list[tuple[float, str]] = []
    last_log_time = 0
    last_pub = 0
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        library = got.header.library if got.header else ""
        w.start(profile=got.header.profile if got.header else "", library=library)
        schema_ids = {
            old: w.register_schema(s.name, s.encoding, s.data) for old, s in got.schemas.items()
        }
        channel_ids: dict[int, int] = {}
        topics: dict[int, tuple[str, str]] = {}
        for old, c in got.channels.items():
            channel_ids[old] = w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            schema = got.schemas.get(c.schema_id)
            topics[old] = (c.topic, schema.name if schema else "")
        meta = {m.name: dict(m.metadata) for m in got.metadata}
        for m in got.metadata:
            if m.name not in (METADATA_SUMMARY, METADATA_RECOVERY):
                w.add_metadata(m.name, dict(m.metadata))
        for a in got.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for msg in got.messages:
            cid = channel_ids.get(msg.channel_id)
            if cid is None:  # a message whose channel record was lost cannot be decoded
                continue
            w.add_message(cid, msg.log_time, msg.data, msg.publish_time, msg.sequence)
            last_log_time = max(last_log_time, msg.log_time)
            last_pub = msg.publish_time
            topic, schema = topics[msg.channel_id]
            if topic == TOPIC_TICK:
                ticks += 1
                last_tick = decode(schema, msg.data)
            elif topic == TOPIC_EPISODE:
                ev = decode(schema, msg.data)
                events.append((ev.sim_time, _EVENT_NAMES.get(ev.type, str(ev.type))))
            elif topic == TOPIC_HEALTH:
                last_health = decode(schema, msg.data)
        sim_t = last_tick.sim_time if last_tick is not None else 0.0
        detail = f"recovered {len(got.messages)} messages from {part.name}" + (
            f"; stream ended: {got.error}" if got.error else ""
        )
        ep_channel = next(
            (cid for old, cid in channel_ids.items() if topics[old][0] == TOPIC_EPISODE), None
        )
        if ep_channel is None:
            sid = w.register_schema(
                "teleop.v1.EpisodeEvent",
                MESSAGE_ENCODING,
                file_descriptor_set(MESSAGE_CLASSES[TOPIC_SCHEMAS[TOPIC_EPISODE]]),
            )
            ep_channel = w.register_channel(TOPIC_EPISODE, MESSAGE_ENCODING, sid)
        episode_no = episode_index(part.name) or 0
        tick_no = (last_tick.tick + 1) if last_tick is not None else 0
        ev = episode_event("recovered", sim_t, tick_no, episode_no, detail, "recovery")
        w.add_message(ep_channel, last_log_time, ev.SerializeToString(), max(last_pub, ns(sim_t)))
        outcome = next((e for _, e in events if e in ("save", "discard")), None)
        if outcome is None:
            outcome = next((e for _, e in events if e in ("timeout", "interrupted")), "incomplete")
        marks = [e for _, e in events if e in ("mark_success", "mark_fail")]
        marked = marks[-1].removeprefix("mark_") if marks else None
        dt = float(json.loads(meta.get("session", {}).get("rates", "{}")).get("control_dt", 0.02))
        summary = {
            "outcome": outcome,
            "marked": str(marked),
            "success": str(bool(last_tick.success) if last_tick is not None else False),
            "ticks": str(ticks),
            "duration_s": f"{(sim_t + dt) if last_tick is not None else 0.0:.6f}",
            "messages": str(len(got.messages) + 1),
            "dropped_ticks": str(last_health.dropped if last_health is not None else 0),
            "events": json.dumps([[t, e] for t, e in events] + [[sim_t, "recovered"]]),
            "recovered": "True",
        }
        w.add_metadata(
            METADATA_RECOVERY,
            {
                "source": part.name,
                "recovered_at": utc_now(),
                "messages": str(len(got.messages)),
                "stopped_at": got.error or "",
                "last_log_time": str(last_log_time),
                "last_sim_time": f"{sim_t:.6f}",
            },
        )
        w.add_metadata(METADATA_SUMMARY, summary)
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    fsync_dir(final.parent)
    part.unlink()
    fsync_dir(final.parent)
    ep = meta.get(METADATA_EPISODE, {})
    force = json.loads(ep.get("force", "{}") or "{}")
    seed = ep.get("seed")
    entry = EpisodeEntry(
        file=final.name,
        index=episode_no,
        task=ep.get("task", ""),
        seed=int(seed) if seed not in (None, "") else None,
        controller=ep.get("controller", ""),
        input=ep.get("input", ""),
        force_n=float(force.get("magnitude_n", 0.0)),
        outcome=outcome,
        marked=marked,
        success=summary["success"] == "True",
        duration_s=float(summary["duration_s"]),
        ticks=ticks,
        messages=len(got.messages) + 1,
        drops=int(summary["dropped_ticks"]),
        recovered=True,
        bytes=final.stat().st_size,
        sha256=sha256_file(final),
        model_hash=ep.get("model_hash", ""),
        started_at=ep.get("started_at", ""),
        note=detail,
    )
    return RecoveryResult(part, final, len(got.messages), ticks, sim_t, got.error, entry)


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
