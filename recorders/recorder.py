"""The control loop's side of recording: cheap enqueues into the shared ring, one writer process.

Per control tick :meth:`Recorder.tick` packs the tick's arrays as raw bytes
(:mod:`recorders.packing`; plus the /tf body poses, read from ``MjData`` after the tick, where
``TeleopSim.step`` has already refreshed the kinematics), copies them into one queue slot and
posts it: no protobuf, no I/O, no thread, no lock held. Ticks are dropped (and counted) when the
queue is full; episode control items (begin, events, end) wait instead, since losing them would
lose the episode's meaning.
"""

from __future__ import annotations

import errno
import multiprocessing as mp
import os
import pickle
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from recorders.encode import EVENT_TYPES
from recorders.packing import (
    KIND_BEGIN,
    KIND_END,
    KIND_EVENT,
    KIND_LOG,
    KIND_STATE,
    KIND_STOP,
    KIND_TICK,
    TickPacker,
)
from recorders.ring import (
    ST_BYTES,
    ST_EPISODE_OPEN,
    ST_FLUSHES,
    ST_MAX_DEPTH,
    ST_MESSAGES,
    ST_WRITER_ERROR,
    RingTimeout,
    ShmRing,
)
from recorders.writer import WriterOptions, writer_main
from teleop_data.robot import PALM_SITES
from teleop_data.schemas import FRAME_TORSO, FRAME_WORLD
from teleop_data.schemas.tick import CONTROL_TICK, LABEL_FIELDS, LINK_FIELDS

STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)
"""mj_getState spec of MujocoState messages: everything mj_step reads (incl. warm start)."""


class RecorderError(RuntimeError):
    """The recording writer failed; the message says what happened and what to do."""


def _out_of_resources(what: str, e: OSError) -> RecorderError:
    """A RecorderError for a start-up step that found no file descriptor (or memory) left."""
    import resource

    hint = "free shared memory (/dev/shm) or lower --queue-size"
    if e.errno in (errno.EMFILE, errno.ENFILE):
        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
        hint = f"the limit is {soft} open files: raise it (ulimit -n 1024)"
    return RecorderError(f"cannot {what}: {e.strerror or e}; {hint}")


@dataclass(frozen=True)
class RecorderConfig:
    """Queue and file settings. ``queue_slots`` (≥ 2) slots of ``slot_bytes`` (a tick is
    ~3.3 kB plus 208 B a controller frame; a bigger one spans slots); flush at least every
    ``flush_interval_s`` (wall and sim time); chunks of at most ``chunk_size`` bytes;
    ``compression`` zstd|none; ``end_timeout_s`` for the writer to open or finish a file."""

    queue_slots: int = 2048
    slot_bytes: int = 8192
    flush_interval_s: float = 1.0
    chunk_size: int = 256 * 1024
    compression: str = "zstd"
    end_timeout_s: float = 120.0
    writer_cpus: tuple[int, ...] | None = None
    """Pin the writer process to these CPUs (e.g. away from the control loop's core)."""
    wait_backlog: int = 50
    """Unpaced ticks (``tick(wait=True)``) wait while this many slots are queued (50 ≈ 1 s of
    ticks), so a crash can only lose about that much that never reached the writer."""

    def __post_init__(self) -> None:
        if self.queue_slots < 2:
            raise ValueError(f"RecorderConfig.queue_slots must be ≥ 2, got {self.queue_slots}")
        if self.slot_bytes < 4096 or self.slot_bytes % 8:
            raise ValueError(
                f"RecorderConfig.slot_bytes must be a multiple of 8 and ≥ 4096, "
                f"got {self.slot_bytes}"
            )
        if self.wait_backlog < 1:
            raise ValueError(f"RecorderConfig.wait_backlog must be ≥ 1, got {self.wait_backlog}")
        if not self.end_timeout_s > 0:
            raise ValueError(f"RecorderConfig.end_timeout_s must be > 0, got {self.end_timeout_s}")
        # The rest is checked by WriterOptions.
        WriterOptions(0, self.flush_interval_s, self.chunk_size, self.compression)


def tf_bodies(model: mujoco.MjModel) -> tuple[tuple[str, ...], tuple[str, ...], np.ndarray]:
    """Bodies published on ``/tf``: (names, parent frames, body ids). Bodies below the torso are
    expressed in the torso frame, the rest (pelvis, waist, torso, task objects) in the world."""
    torso = model.body(FRAME_TORSO).id
    names, parents, ids = [], [], []
    for b in range(1, model.nbody):
        a = b
        while a not in (0, torso):
            a = int(model.body_parentid[a])
        names.append(model.body(b).name or f"body{b}")
        parents.append(FRAME_TORSO if (a == torso and b != torso) else FRAME_WORLD)
        ids.append(b)
    return tuple(names), tuple(parents), np.array(ids)


def scene_geoms(model: mujoco.MjModel) -> list[dict]:
    """The primitive geoms of ``model`` in their bodies' frames, for ``/scene``."""
    out = []
    for g in range(model.ngeom):
        rgba = model.geom_rgba[g]
        if rgba[3] <= 0.0 or model.geom_type[g] in (
            mujoco.mjtGeom.mjGEOM_MESH,
            mujoco.mjtGeom.mjGEOM_HFIELD,
        ):
            continue
        b = int(model.geom_bodyid[g])
        out.append(
            {
                "name": model.geom(g).name,
                "frame": FRAME_WORLD if b == 0 else (model.body(b).name or f"body{b}"),
                "type": int(model.geom_type[g]),
                "size": model.geom_size[g].tolist(),
                "pos": model.geom_pos[g].tolist(),
                "quat": model.geom_quat[g].tolist(),
                "rgba": rgba.tolist(),
            }
        )
    return out


def model_bytes(model: mujoco.MjModel) -> bytes:
    """The compiled model as MJB bytes."""
    buf = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


class Recorder:
    """Owns the ring and the writer process for one session (many episodes)."""

    def __init__(self, config: RecorderConfig | None = None) -> None:
        self.config = config or RecorderConfig()
        c = self.config
        self._ctx = mp.get_context("spawn")
        self._results = self._results_w = None
        self._closed = False
        self._started = False
        try:
            self.ring = ShmRing(c.queue_slots, c.slot_bytes, self._ctx)
        except OSError as e:
            raise _out_of_resources("create the recording queue", e) from None
        try:
            # A pipe, not a Queue: a Queue's named semaphores would outlive a kill -9.
            self._results, self._results_w = self._ctx.Pipe(duplex=False)
        except OSError as e:
            self.ring.close()
            raise _out_of_resources("open the writer's pipe", e) from None
        self.anchor_ns = time.time_ns() - time.monotonic_ns()
        self.session_start_ns = self.anchor_ns + time.monotonic_ns()
        self._log_end_ns: int | None = None  # last log_time of the previous episode
        self.options = WriterOptions(
            anchor_ns=self.anchor_ns,
            flush_interval_s=c.flush_interval_s,
            chunk_size=c.chunk_size,
            compression=c.compression,
            cpus=tuple(c.writer_cpus) if c.writer_cpus else None,
        )
        self._proc = self._ctx.Process(
            target=writer_main,
            args=(self.ring, self._results_w, self.options, os.getpid()),
            name="mcap-writer",
            daemon=True,
        )
        self._started = False
        self._closed = False
        self._packer: TickPacker | None = None
        self.tick_index = 0
        self._drops_at_begin = 0
        self._backlog = min(c.wait_backlog, c.queue_slots)
        self.last_result: dict | None = None
        self._fatal: str | None = None

    # ------------------------------------------------------------------ lifetime
    def start(self) -> None:
        """Start the writer process (about a second; do it while the scene builds). A start
        that fails (no file descriptor or process left) releases the ring and the pipe and
        raises RecorderError."""
        if not self._started:
            try:
                self._proc.start()
            except OSError as e:
                self.close()
                raise _out_of_resources("start the recording writer process", e) from None
            self._results_w.close()  # the writer holds its own end now
            self._started = True

    def now_ns(self) -> int:
        """The wall clock (publish_time): the monotonic clock anchored to the epoch at the
        session's start, ns."""
        return self.anchor_ns + time.monotonic_ns()

    def log_base_ns(self, t: float) -> int:
        """log_time = this + sim ns for an episode beginning at sim time ``t`` s: the session's
        simulation clock, which starts at the session's start (epoch ns) and lays the episodes
        end to end, 1 ms apart (docs/recording.md)."""
        start = self.session_start_ns
        if self._log_end_ns is not None:
            start = max(start, self._log_end_ns + 1_000_000)
        return start - int(round(t * 1e9))

    @property
    def writer_alive(self) -> bool:
        return self._started and self._proc.is_alive()

    def _check(self) -> None:
        if self._fatal is None:
            try:
                while self._results.poll():
                    r = self._results.recv()
                    if not r.get("ok") and r.get("fatal"):
                        self._fatal = r["error"]
                    else:
                        self.last_result = r
            except (EOFError, OSError):  # the writer is gone: reported below
                pass
        if self._fatal is not None:
            raise RecorderError(self._fatal)
        if self._started and not self._proc.is_alive():
            raise RecorderError(
                f"the recording writer process exited (code {self._proc.exitcode}); "
                "the episode's .part file is kept: run recover-session on the folder"
            )

    def _push(self, kind: int, obj, *, block: bool = True) -> bool:
        data = obj if isinstance(obj, bytes) else pickle.dumps(obj, pickle.HIGHEST_PROTOCOL)
        try:
            return self.ring.push(
                kind, data, self.now_ns(), block=block, consumer_alive=self._proc.is_alive
            )
        except RingTimeout as e:
            self._check()
            raise RecorderError(str(e)) from e

    def close(self, timeout: float = 30.0) -> None:
        """Stop the writer (after it wrote everything queued) and free the ring."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._started and self._proc.is_alive():
                try:
                    self.ring.push(
                        KIND_STOP,
                        b"",
                        self.now_ns(),
                        block=True,
                        timeout=timeout,
                        consumer_alive=self._proc.is_alive,
                    )
                except RingTimeout:
                    pass
                self._proc.join(timeout)
                if self._proc.is_alive():
                    self._proc.terminate()
                    self._proc.join(5)
        finally:
            self.ring.close()
            for end in (self._results, self._results_w):
                if end is not None:
                    end.close()

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ episodes
    def begin_episode(
        self,
        path: str | os.PathLike,
        episode: int,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        controller: str,
        session_meta: dict[str, str],
        episode_meta: dict[str, str],
        t: float = 0.0,
        *,
        labels: bool = False,
        link: bool = False,
    ) -> None:
        """Open ``path`` (``*.mcap.part``) for a new episode of ``model`` (after the task's
        reset: the attachment is that model) and write its opening records and state.
        ``labels``: the ticks carry the tick table's optional fields (the DAgger labels of
        ``TickRecord.expert_*``); without, those are neither packed nor written. ``link``: the
        ticks carry ``TickRecord.link`` (a robot over DDS: state age, counts, weight, drops)."""
        self._check()
        self.start()
        names, parents, ids = tf_bodies(model)
        self._model, self._data = model, data
        if not np.array_equal(ids, np.arange(1, model.nbody)):
            raise ValueError("tf_bodies must list every body but the world, in id order")
        optional = (LABEL_FIELDS if labels else ()) + (LINK_FIELDS if link else ())
        schema = (
            CONTROL_TICK.with_optional(optional) if optional else CONTROL_TICK.without_optional()
        )
        self._packer = TickPacker(len(names), schema)
        # Views into MjData, made once: they always show the current poses.
        self._body_pos, self._body_quat = data.xpos[1:], data.xquat[1:]
        self._state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
        self.tick_index = 0
        self._drops_at_begin = self.ring.dropped
        begin = {
            "path": os.fspath(path),
            "t": float(t),
            "log_base_ns": self.log_base_ns(t),
            "spec": {
                "episode": int(episode),
                "controller": controller,
                "bodies": names,
                "parents": parents,
                "palms": tuple(PALM_SITES),
                "schema": schema,
            },
            "session": session_meta,
            "episode": episode_meta,
            "model_mjb": model_bytes(model),
            "geoms": scene_geoms(model),
        }
        self._push(KIND_BEGIN, begin)
        self.state(t, block=True)
        self._wait_open(int(episode))

    def _wait_open(self, episode: int) -> None:
        """Wait until the writer has the episode's file open and its opening records durable,
        so a crash from the first tick on leaves a recoverable file."""
        deadline = time.monotonic() + self.config.end_timeout_s
        while self.ring.stats[ST_EPISODE_OPEN] != episode + 1:
            self._check()
            if time.monotonic() > deadline:
                raise RecorderError(
                    f"the recording writer did not open the episode file within "
                    f"{self.config.end_timeout_s:.0f} s"
                )
            time.sleep(0.002)

    def tick(
        self, rec, raw: tuple[np.ndarray, np.ndarray] | None = None, *, wait: bool = False
    ) -> bool:
        """Enqueue one :class:`~teleop_data.loop.TickRecord` (and the controller's raw command
        ``(q_target, tau_ff)``). When the queue is full the tick is dropped (counted; returns
        False), or with ``wait`` the call waits for room: right for a simulation that is not
        paced to the wall clock, where waiting costs nothing but time."""
        tick = self.tick_index
        self.tick_index = tick + 1
        ring = self.ring
        data = self._packer.pack(rec, raw, tick, ring.dropped, self._body_pos, self._body_quat)
        if wait and ring.depth >= self._backlog:
            self._wait_backlog()
        now = self.anchor_ns + time.monotonic_ns()
        try:
            return ring.push(KIND_TICK, data, now, block=wait, consumer_alive=self._proc.is_alive)
        except RingTimeout as e:
            self._check()
            raise RecorderError(str(e)) from e

    def _wait_backlog(self) -> None:
        deadline = time.monotonic() + self.config.end_timeout_s
        while self.ring.depth >= self._backlog:
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self._check()
                raise RecorderError("the recording writer stopped taking data")
            time.sleep(0.001)

    def state(self, t: float, *, block: bool = False) -> bool:
        """Enqueue the full MuJoCo integration state (mj_getState) at control time ``t``."""
        m, d = self._model, self._data
        mujoco.mj_getState(m, d, self._state, STATE_SPEC)
        head = np.array([self.tick_index, t, STATE_SPEC, d.time, m.nq, m.nv, m.na], dtype=float)
        data = np.concatenate([head, self._state]).tobytes()
        if block:
            return self._push(KIND_STATE, data)
        return self.ring.push(KIND_STATE, data, self.now_ns(), block=False)

    def event(
        self,
        kind: str,
        t: float,
        detail: str = "",
        source: str = "session",
        tick: int | None = None,
    ) -> None:
        """Enqueue an episode event at control time ``t`` s during tick ``tick`` (default: the
        next tick); never dropped, and the writer fsyncs after it."""
        if kind not in EVENT_TYPES:
            raise ValueError(f"unknown episode event {kind!r}; valid: {', '.join(EVENT_TYPES)}")
        tick = self.tick_index if tick is None else tick
        self._push(
            KIND_EVENT, {"kind": kind, "t": t, "tick": tick, "detail": detail, "source": source}
        )

    def log(self, level: str, text: str, t: float) -> bool:
        """Enqueue a log line for ``/log`` (dropped, and counted, when the queue is full)."""
        return self._push(KIND_LOG, {"level": level, "text": text, "t": t}, block=False)

    def end_episode(self, summary: dict[str, str]) -> dict:
        """Close the episode: the writer adds ``summary`` as metadata, finishes and renames the
        file. Returns the writer's result (path, messages, bytes). Raises RecorderError."""
        self._push(KIND_END, summary)
        deadline = time.monotonic() + self.config.end_timeout_s
        while True:
            try:
                if not self._results.poll(0.25):
                    raise TimeoutError
                r = self._results.recv()
            except (TimeoutError, EOFError, OSError):
                if not self._proc.is_alive():
                    self._check()
                if time.monotonic() > deadline:
                    raise RecorderError(
                        f"the recording writer did not finish the episode within "
                        f"{self.config.end_timeout_s:.0f} s"
                    ) from None
                continue
            if not r.get("ok"):
                raise RecorderError(r.get("error", "the recording writer failed"))
            self.last_result = r
            if "last_log_time" in r:
                self._log_end_ns = int(r["last_log_time"])
            return r

    # ------------------------------------------------------------------ health
    def health(self) -> dict[str, int]:
        """Queue depth and capacity (slots), drops (session and episode), writer counters."""
        st = self.ring.stats
        if st is not None and st[ST_WRITER_ERROR]:
            try:
                self._check()
            except RecorderError:
                pass
        return {
            "depth": max(0, self.ring.depth) if st is not None else 0,
            "capacity": self.ring.n_slots,
            "max_depth": int(st[ST_MAX_DEPTH]) if st is not None else 0,
            "dropped": self.ring.dropped,
            "episode_dropped": self.ring.dropped - self._drops_at_begin,
            "enqueued": self.ring.enqueued,
            "messages": int(st[ST_MESSAGES]) if st is not None else 0,
            "bytes": int(st[ST_BYTES]) if st is not None else 0,
            "flushes": int(st[ST_FLUSHES]) if st is not None else 0,
        }

    def check(self) -> None:
        """Raise RecorderError if the writer failed or died."""
        self._check()
