"""The MCAP writer process: the only owner of ``mcap.writer.Writer`` (docs/design.md § Recording).

It takes items from the shared ring (:mod:`recorders.ring`), serialises them to protobuf (so the
control loop never does), and writes one ``episode_NNNNNN.mcap.part`` per episode:

- ``flush()`` at least every ``flush_interval_s`` of wall time *and* of sim time (whichever
  comes first: a session faster than real time flushes by sim time), so a ``kill -9`` loses at
  most about that much; chunks are also capped at ``chunk_size`` bytes;
- ``fsync`` after the episode's opening records and at every episode event;
- on the episode's end: summary metadata, ``finish()``, fsync, rename ``.part`` → ``.mcap``,
  fsync of the folder; the result goes back to the session on a queue;
- if the session process dies (the writer is re-parented), it writes what it already received,
  flushes, fsyncs and exits, leaving the ``.part`` for recovery.

Times (docs/recording.md): a message's ``log_time`` is the session's simulation clock,
``log_base_ns + sim time`` (the session's start on the epoch plus the message's sim time, episodes
laid end to end), so viewers play an episode at simulated speed whatever the real-time factor;
its ``publish_time`` is the wall clock when the session enqueued it (epoch ns from the monotonic
clock anchored at the session's start). Both are checked into MCAP's unsigned 64-bit range.

This module must not import MuJoCo: the process starts with ``spawn`` and should start fast.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from recorders.encode import (
    EpisodeSpec,
    TickEncoder,
    episode_event,
    log_line,
    mujoco_state,
    ns,
    scene_update,
)
from recorders.packing import (
    KIND_BEGIN,
    KIND_END,
    KIND_EVENT,
    KIND_LOG,
    KIND_STATE,
    KIND_STOP,
    KIND_TICK,
    unpack,
)
from recorders.ring import (
    ST_BYTES,
    ST_DROPPED,
    ST_EPISODE_OPEN,
    ST_FLUSHES,
    ST_MAX_DEPTH,
    ST_MESSAGES,
    ST_WRITER_ALIVE_NS,
    ST_WRITER_ERROR,
    Item,
    ShmRing,
)
from recorders.storage import fsync_dir
from teleop_data.schemas import (
    ATTACHMENT_MODEL,
    MEDIA_TYPE_MJB,
    MESSAGE_CLASSES,
    MESSAGE_ENCODING,
    METADATA_EPISODE,
    METADATA_SESSION,
    METADATA_SUMMARY,
    TOPIC_EPISODE,
    TOPIC_HEALTH,
    TOPIC_LOG,
    TOPIC_MUJOCO_STATE,
    TOPIC_SCENE,
    TOPIC_SCHEMAS,
    file_descriptor_set,
    v1,
)

LIBRARY = "g1-teleop recorders"
U64 = 1 << 64


@dataclass(frozen=True)
class WriterOptions:
    """Writer process settings. ``flush_interval_s`` s (> 0), ``chunk_size`` bytes (≥ 1 KiB),
    ``compression`` "zstd" or "none", ``anchor_ns``: epoch ns minus monotonic ns of the
    session (so both processes stamp on one clock)."""

    anchor_ns: int
    flush_interval_s: float = 1.0
    chunk_size: int = 256 * 1024
    compression: str = "zstd"
    poll_s: float = 0.02
    cpus: tuple[int, ...] | None = None  # CPUs the writer may run on (None: the OS decides)

    def __post_init__(self) -> None:
        if not self.flush_interval_s > 0:
            raise ValueError(
                f"WriterOptions.flush_interval_s must be > 0 s, got {self.flush_interval_s}"
            )
        if self.chunk_size < 1024:
            raise ValueError(f"WriterOptions.chunk_size must be ≥ 1024 B, got {self.chunk_size}")
        if self.compression not in ("zstd", "none"):
            raise ValueError(
                f"WriterOptions.compression must be 'zstd' or 'none', got {self.compression!r}"
            )
        if not self.poll_s > 0:
            raise ValueError(f"WriterOptions.poll_s must be > 0 s, got {self.poll_s}")


class EpisodeFile:
    """One episode's ``.part`` file and its MCAP writer."""

    def __init__(self, begin: dict, options: WriterOptions, wall_ns: int) -> None:
        self.part = Path(begin["path"])
        if not self.part.name.endswith(".mcap.part"):
            raise ValueError(f"episode files are written as *.mcap.part, got {self.part}")
        self.final = self.part.with_name(self.part.name.removesuffix(".part"))
        self.options = options
        self.spec = EpisodeSpec(**begin["spec"])
        self.encoder = TickEncoder(self.spec)
        self.episode = self.spec.episode
        self.file = open(self.part, "xb")  # never overwrite an existing episode
        comp = CompressionType.ZSTD if options.compression == "zstd" else CompressionType.NONE
        self.writer = Writer(self.file, chunk_size=options.chunk_size, compression=comp)
        self.writer.start(profile="", library=LIBRARY)
        self.messages = 0
        self.flushes = 0
        t0 = float(begin.get("t", 0.0))
        self.log_base = int(begin.get("log_base_ns", wall_ns))  # log_time = base + sim ns
        self.last_sim_time = t0
        self.last_log_time = self.log_ns(t0)
        self.last_wall_ns = wall_ns
        self.clamped = 0  # times that fell outside MCAP's uint64 range (never expected)
        log_time = self.last_log_time
        self._seq: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic, schema in TOPIC_SCHEMAS.items():
            if schema not in schema_ids:
                schema_ids[schema] = self.writer.register_schema(
                    name=schema,
                    encoding=MESSAGE_ENCODING,
                    data=file_descriptor_set(MESSAGE_CLASSES[schema]),
                )
            self._channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_ids[schema]
            )
        self.writer.add_metadata(METADATA_SESSION, begin["session"])
        self.writer.add_metadata(METADATA_EPISODE, begin["episode"])
        if begin.get("model_mjb"):
            self.writer.add_attachment(
                create_time=wall_ns,
                log_time=log_time,
                name=ATTACHMENT_MODEL,
                media_type=MEDIA_TYPE_MJB,
                data=begin["model_mjb"],
            )
        self.write(TOPIC_SCENE, log_time, wall_ns, scene_update(begin.get("geoms", ())))
        self._last_flush_wall = time.monotonic()
        self._last_flush_sim = 0.0
        self.flush(sync=True)

    # ------------------------------------------------------------------ writing
    def log_ns(self, sim_t: float) -> int:
        """log_time of sim time ``sim_t`` s: the session's simulation clock, epoch ns."""
        return self.log_base + ns(sim_t)

    def write(self, topic: str, log_time: int, publish_time: int, msg) -> None:
        if not (0 <= log_time < U64 and 0 <= publish_time < U64):
            log_time = min(max(log_time, 0), U64 - 1)
            publish_time = min(max(publish_time, 0), U64 - 1)
            self.clamped += 1
        seq = self._seq.get(topic, 0) + 1
        self._seq[topic] = seq
        self.writer.add_message(
            channel_id=self._channels[topic],
            log_time=log_time,
            data=msg if isinstance(msg, bytes) else msg.SerializeToString(),
            publish_time=publish_time,
            sequence=seq,
        )
        self.messages += 1
        self.last_log_time = max(self.last_log_time, log_time)

    def tick(self, payload: bytes, wall_ns: int) -> float:
        """Write one packed tick enqueued at ``wall_ns``; returns its sim time (s). Every
        message of the tick (its controller frames too) is logged at the tick's sim time."""
        packed = unpack(self.encoder.layout, payload)
        sc = packed.frame_scalars
        if len(sc) and not _frame_clocks_ok(sc):
            packed = dataclasses.replace(packed, frame_scalars=_bounded_frame_clocks(sc))
            self.clamped += 1
        t = float(packed.t)
        log_time = self.log_ns(t)
        self.last_wall_ns = wall_ns
        for topic, _source_time, msg in self.encoder.encode(packed):
            self.write(topic, log_time, wall_ns, msg)
        self.last_sim_time = t
        return t

    def state(self, payload: bytes, wall_ns: int) -> None:
        msg = mujoco_state(np.frombuffer(payload, np.float64))
        self.last_wall_ns = wall_ns
        self.write(TOPIC_MUJOCO_STATE, self.log_ns(msg.sim_time), wall_ns, msg)

    def event(self, ev: dict, wall_ns: int) -> None:
        msg = episode_event(
            ev["kind"], ev["t"], ev["tick"], self.episode, ev.get("detail", ""), ev["source"]
        )
        self.last_wall_ns = wall_ns
        self.write(TOPIC_EPISODE, self.log_ns(ev["t"]), wall_ns, msg)
        self.flush(sync=True)

    def log(self, item: dict, wall_ns: int) -> None:
        msg = log_line(item["level"], item["text"], item["t"])
        self.last_wall_ns = wall_ns
        self.write(TOPIC_LOG, self.log_ns(item["t"]), wall_ns, msg)

    def health(self, ring: ShmRing) -> None:
        st = ring.stats
        now = self.options.anchor_ns + time.monotonic_ns()
        lag = (now - self.last_wall_ns) / 1e9
        msg = v1.RecorderHealth(
            sim_time=self.last_sim_time,
            queue_depth=max(0, ring.depth),
            queue_capacity=ring.n_slots,
            max_queue_depth=int(st[ST_MAX_DEPTH]),
            dropped=int(st[ST_DROPPED]),
            enqueued=ring.last_seq,
            messages_written=self.messages,
            bytes_written=self.file.tell(),
            flushes=self.flushes,
            writer_lag_s=max(0.0, lag),
        )
        self.write(TOPIC_HEALTH, self.log_ns(self.last_sim_time), now, msg)

    # ------------------------------------------------------------------ durability
    def due(self) -> bool:
        return (
            time.monotonic() - self._last_flush_wall >= self.options.flush_interval_s
            or self.last_sim_time - self._last_flush_sim >= self.options.flush_interval_s
        )

    def flush(self, sync: bool = False) -> None:
        """Close the open chunk and hand everything to the OS; ``sync`` also fsyncs."""
        self.writer.flush()
        if sync:
            os.fsync(self.file.fileno())
        self.flushes += 1
        self._last_flush_wall = time.monotonic()
        self._last_flush_sim = self.last_sim_time

    def finish(self, summary: dict) -> dict:
        """Summary metadata, MCAP summary section, fsync, rename to ``.mcap``; the result."""
        self.writer.add_metadata(METADATA_SUMMARY, summary)
        self.writer.finish()
        self.file.flush()
        os.fsync(self.file.fileno())
        size = self.file.tell()
        self.file.close()
        os.replace(self.part, self.final)
        fsync_dir(self.final.parent)
        return {
            "ok": True,
            "path": str(self.final),
            "messages": self.messages,
            "bytes": size,
            "last_log_time": self.last_log_time,
            "clamped_times": self.clamped,
        }

    def abandon(self) -> None:
        """The session died: keep what was received, durable, as an unfinished ``.part``."""
        try:
            self.writer.flush()
            self.file.flush()
            os.fsync(self.file.fileno())
        finally:
            self.file.close()


def writer_main(
    ring: ShmRing, results: Connection, options: WriterOptions, parent_pid: int
) -> None:
    """Entry point of the writer process (see the module doc). ``results`` is the sending end
    of the pipe on which each episode's result dict goes back to the session."""
    # Ctrl-C (and a group-wide SIGTERM) reach this process too: the session decides how to
    # stop and says so; were it gone, this process notices and exits by itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _yield_to_control_loop()
    if options.cpus and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(options.cpus))
    ring.attach()
    try:
        _WriterLoop(ring, results, options, parent_pid).run()
    finally:
        ring.close()


@dataclass
class _WriterLoop:
    """The writer's main loop: one open episode file at most; after a failure (``failed``, the
    message sent to the session) items are skipped up to the episode's end."""

    ring: ShmRing
    results: Connection
    options: WriterOptions
    parent_pid: int
    ep: EpisodeFile | None = None
    failed: str | None = None

    def parent_alive(self) -> bool:
        return os.getppid() == self.parent_pid

    @property
    def writing(self) -> bool:
        """An episode file is open and healthy."""
        return self.ep is not None and self.failed is None

    def run(self) -> None:
        """Take items until a stop, or until the session process is gone."""
        st = self.ring.stats
        while True:
            st[ST_WRITER_ALIVE_NS] = time.monotonic_ns()
            item = self.ring.pop(None, self.parent_alive)
            if item is None:
                if not self.parent_alive():
                    if self.writing:
                        self.ep.abandon()
                    return
                self._idle()
                continue
            if item.kind == KIND_STOP:
                if self.writing:  # stopped mid-episode: leave it to recovery
                    self.ep.abandon()
                return
            if self.failed is not None:
                self._skip(item)
                continue
            try:
                self._write(item)
            except Exception as e:
                self._fail(e)

    def _idle(self) -> None:
        """Nothing queued: flush if one is due (with a health record), then wait a poll."""
        if self.writing and self.ep.due():
            self.ep.health(self.ring)
            self.ep.flush()
            _publish(self.ring.stats, self.ep)
        time.sleep(self.options.poll_s)

    def _skip(self, item: Item) -> None:
        """After a failure: drop items; the episode's end reports the failure once more and
        lets the next episode try again."""
        if item.kind == KIND_END:
            self.results.send({"ok": False, "error": self.failed})
            self.failed = None
            self.ep = None

    def _write(self, item: Item) -> None:
        """One ring item into the open file (a begin opens one, an end finishes it)."""
        kind, payload, wall_ns = item.kind, item.payload, item.log_time
        ep = self.ep
        if kind == KIND_BEGIN:
            self._begin(payload, wall_ns)
        elif kind == KIND_END:
            self._end(pickle.loads(payload))
        elif ep is None:
            pass  # an item outside an episode has nowhere to go
        elif kind == KIND_TICK:
            ep.tick(payload, wall_ns)
        elif kind == KIND_STATE:
            ep.state(payload, wall_ns)
        elif kind == KIND_EVENT:
            ep.event(pickle.loads(payload), wall_ns)
        elif kind == KIND_LOG:
            ep.log(pickle.loads(payload), wall_ns)
        if self.ep is not None and self.ep.due():
            self.ep.health(self.ring)
            self.ep.flush()
        if self.ep is not None:
            _publish(self.ring.stats, self.ep)

    def _begin(self, payload: bytes, wall_ns: int) -> None:
        if self.ep is not None:  # a begin without an end: keep the old file for recovery
            self.ep.abandon()
        self.ep = EpisodeFile(pickle.loads(payload), self.options, wall_ns)
        self.ring.stats[ST_EPISODE_OPEN] = self.ep.episode + 1

    def _end(self, summary: dict) -> None:
        """Finish the file with ``summary`` (metadata values as text) and send the result."""
        if self.ep is None:
            self.results.send({"ok": False, "error": "episode end without a begin"})
            return
        self.ep.health(self.ring)
        summary.setdefault("messages", self.ep.messages)
        self.results.send(self.ep.finish({k: str(v) for k, v in summary.items()}))
        self.ep = None
        self.ring.stats[ST_EPISODE_OPEN] = 0

    def _fail(self, e: Exception) -> None:
        """Report a write error (fatal for this episode) and keep what the file holds."""
        self.failed = _describe(e, self.ep)
        self.ring.stats[ST_WRITER_ERROR] = 1
        self.results.send({"ok": False, "error": self.failed, "fatal": True})
        if self.ep is not None:
            try:
                self.ep.abandon()
            except Exception:
                pass
            self.ep = None


MAX_FRAME_TIME_S = 9e9
"""Device times are written as int64 ns (timestamps) and seq as a varint: beyond these bounds
(or non-finite) a controller frame's clocks are clamped, never passed on (the sources and the
loop already bound them; this is the last line)."""
MAX_FRAME_SEQ = float(2**62)


def _frame_clocks_ok(sc: np.ndarray) -> bool:
    d, q = sc[:, 0], sc[:, 1]
    return bool(np.all((d >= 0) & (d <= MAX_FRAME_TIME_S) & (q >= 0) & (q <= MAX_FRAME_SEQ)))


def _bounded_frame_clocks(sc: np.ndarray) -> np.ndarray:
    out = np.array(sc)
    out[:, 0] = np.clip(np.nan_to_num(out[:, 0]), 0.0, MAX_FRAME_TIME_S)
    out[:, 1] = np.clip(np.nan_to_num(out[:, 1]), 0.0, MAX_FRAME_SEQ)
    return out


def _yield_to_control_loop() -> None:
    """Ask the OS to favour the control loop over this process when they share a core
    (SCHED_BATCH: no wake-up preemption). Linux only; elsewhere a no-op."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_BATCH"):
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass


def _publish(st: memoryview, ep: EpisodeFile) -> None:
    st[ST_MESSAGES] = ep.messages
    st[ST_BYTES] = ep.file.tell() if not ep.file.closed else 0
    st[ST_FLUSHES] = ep.flushes


def _describe(e: Exception, ep: EpisodeFile | None) -> str:
    where = f" writing {ep.part}" if ep is not None else ""
    if isinstance(e, OSError) and e.strerror:
        hint = (
            "; free space in the output folder, then run recover-session on it"
            if e.errno == 28
            else ""
        )
        return f"recording writer failed{where}: {e.strerror}{hint}"
    return f"recording writer failed{where}: {e!r}\n{traceback.format_exc(limit=4)}"


def summary_json(obj) -> str:
    """JSON text for a metadata value (MCAP metadata values are strings)."""
    return json.dumps(obj, separators=(",", ":"), sort_keys=True)
