"""A bounded single-producer/single-consumer queue in shared memory, between the control loop and
the writer process.

Why not ``multiprocessing.Queue``: its feeder thread pickles in the producer process and needs the
GIL, which a busy control loop (MuJoCo keeps the GIL in ``mj_step``) hands over only every switch
interval, so a burst of ticks backs up and drops. Here a producer copies bytes into a fixed slot
and posts a semaphore: no thread, no pickling, about a microsecond of locking.

Layout: a stats page of int64 counters, then ``n_slots`` slots of ``slot_bytes``. A slot starts
with a 32-byte header (kind, part, n_parts, payload length, log_time ns, item sequence). An item
larger than one slot spans consecutive slots. Two POSIX semaphores count free and filled slots;
they also order the memory accesses (sem_post/sem_wait are full barriers), so the producer's index
and the consumer's index are private to each side.

Drop policy: drop-newest. A non-blocking push that finds too few free slots drops the item and
counts it (:attr:`ShmRing.dropped`); blocking pushes (episode control items) wait instead.
"""

from __future__ import annotations

import errno
import os
import struct
import time
from dataclasses import dataclass
from multiprocessing import shared_memory
from multiprocessing.context import BaseContext
from pathlib import Path

import numpy as np

HEADER = struct.Struct("<IIIIqQ")
"""kind, part index, number of parts, payload bytes in this slot, log_time ns, item sequence."""
HEADER_BYTES = HEADER.size
STATS_BYTES = 4096
NAMES_AT = 2048
"""Byte offset in the stats page of the ring's semaphore names (so that a later session can
remove them once the creator is dead: a kill -9 skips Python's cleanup)."""
SHM_PREFIX = "g1rec"

# Indices into the int64 stats page. The producer writes the first block, the writer the second;
# each side only reads the other's for status display, so no ordering is needed.
ST_PUSHED_SLOTS = 0
ST_DROPPED = 2
ST_POPPED_SLOTS = 8
ST_MAX_DEPTH = 9
ST_MESSAGES = 10
ST_BYTES = 11
ST_FLUSHES = 12
ST_WRITER_ALIVE_NS = 13
ST_WRITER_ERROR = 14
ST_EPISODE_OPEN = 15  # 1 + the episode index whose file the writer has open, 0 for none


_keep_alive: list = []
"""Mappings that could not be closed (a view was still held): kept referenced so that their
``__del__`` does not complain at exit."""


class RingTimeout(TimeoutError):
    """A blocking push waited longer than its timeout: the writer is stuck or gone."""


@dataclass(frozen=True)
class Item:
    """One item taken from the ring (``payload`` is a private copy)."""

    kind: int
    log_time: int
    seq: int
    payload: bytes


class ShmRing:
    """The shared ring. Create it in the producer; pass it to the writer process as a
    ``Process`` argument (it pickles only while spawning), where :meth:`attach` maps it."""

    def __init__(self, n_slots: int, slot_bytes: int, ctx: BaseContext) -> None:
        if n_slots < 2:
            raise ValueError(f"ShmRing.n_slots must be ≥ 2, got {n_slots}")
        if slot_bytes < 4 * HEADER_BYTES or slot_bytes % 8:
            raise ValueError(
                f"ShmRing.slot_bytes must be a multiple of 8 and ≥ {4 * HEADER_BYTES}, "
                f"got {slot_bytes}"
            )
        self.n_slots = int(n_slots)
        self.slot_bytes = int(slot_bytes)
        self.payload_bytes = self.slot_bytes - HEADER_BYTES
        cleanup_stale_segments()
        name = f"{SHM_PREFIX}_{os.getpid()}_{time.monotonic_ns() % 10**9}"
        size = STATS_BYTES + self.n_slots * self.slot_bytes
        try:
            self._shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        except OSError as e:
            _unlink_segment(name)  # created before a later step (the resource tracker) failed
            if e.errno in (errno.EMFILE, errno.ENFILE):
                raise  # no file descriptor left: the caller names the open-file limit
            raise OSError(
                e.errno,
                f"cannot create a {size / 2**20:.0f} MiB shared-memory queue ({e}); "
                "lower --queue-size or free space in /dev/shm",
            ) from e
        self.name = name
        self._owner = True
        self.stats = self._slots = self._slots_f64 = None
        try:
            self._free = ctx.Semaphore(self.n_slots)
            self._filled = ctx.Semaphore(0)
            self._map()
            names = "\n".join(_sem_name(s) for s in (self._free, self._filled)).encode()
            self._shm.buf[NAMES_AT : NAMES_AT + len(names)] = names
            # Touch every page now: a first write into a fresh shared page costs a page fault
            # (~10 µs in a VM), which would otherwise land on the control loop once per slot.
            self._slots_f64.fill(0.0)
        except BaseException:  # no semaphore left (file descriptors): release the segment
            self.close()
            raise
        self._head = 0  # producer side: next slot to write
        self._tail = 0  # consumer side: next slot to read
        self._seq = 0
        self.last_seq = 0
        self.dropped = 0
        self.enqueued = 0

    def _map(self) -> None:
        buf = self._shm.buf
        # A memoryview of int64: item access is several times cheaper than numpy's.
        self.stats = buf[:STATS_BYTES].cast("q")
        self._slots = buf[STATS_BYTES:]
        self._slots_f64 = np.ndarray(
            (self.n_slots, self.slot_bytes // 8), dtype=np.float64, buffer=self._slots
        )

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for k in ("_shm", "stats", "_slots", "_slots_f64"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._owner = False
        self._shm = None

    def attach(self) -> None:
        """Map the shared memory in the writer process."""
        # The attach registers the name with the resource tracker again; a spawned child shares
        # its parent's tracker, so that is a no-op and the creator alone unlinks the segment.
        self._shm = shared_memory.SharedMemory(name=self.name, create=False)
        self._map()

    # ------------------------------------------------------------------ producer
    @property
    def depth(self) -> int:
        """Slots enqueued and not yet taken by the writer (approximate, for display)."""
        return int(self.stats[ST_PUSHED_SLOTS] - self.stats[ST_POPPED_SLOTS])

    def push(
        self,
        kind: int,
        data: bytes | memoryview,
        log_time: int,
        *,
        block: bool,
        timeout: float = 30.0,
        consumer_alive=None,
    ) -> bool:
        """Enqueue ``data`` (any size: it may span slots). Non-blocking: False and a counted drop
        when the ring lacks room. Blocking: waits for the writer, RingTimeout after ``timeout``
        s or as soon as ``consumer_alive()`` says False; an item larger than the whole ring
        streams through it slot by slot."""
        n = len(data)
        per = self.payload_bytes
        if n <= per:  # the control loop's path: one slot
            if not self._free.acquire(False):
                if not block:
                    self.dropped += 1
                    self.stats[ST_DROPPED] = self.dropped
                    return False
                self._acquire_free(timeout, consumer_alive)
            head = self._head
            off = (head % self.n_slots) * self.slot_bytes
            self._seq += 1
            HEADER.pack_into(self._slots, off, kind, 0, 1, n, log_time, self._seq)
            self._slots[off + HEADER_BYTES : off + HEADER_BYTES + n] = data
            self._head = head = head + 1
            self.enqueued += 1
            self.stats[ST_PUSHED_SLOTS] = head
            self._filled.release()
            return True
        parts = max(1, -(-n // per))
        if not block:
            got = 0
            while got < parts and self._free.acquire(False):
                got += 1
            if got < parts:
                for _ in range(got):
                    self._free.release()
                self.dropped += 1
                self.stats[ST_DROPPED] = self.dropped
                return False
        mv = memoryview(data).cast("B")
        self._seq += 1
        for i in range(parts):
            if block:
                self._acquire_free(timeout, consumer_alive)
            off = (self._head % self.n_slots) * self.slot_bytes
            chunk = mv[i * per : (i + 1) * per]
            HEADER.pack_into(self._slots, off, kind, i, parts, len(chunk), log_time, self._seq)
            self._slots[off + HEADER_BYTES : off + HEADER_BYTES + len(chunk)] = chunk
            self._head += 1
            self.stats[ST_PUSHED_SLOTS] = self._head
            self._filled.release()
        self.enqueued += 1
        return True

    def _acquire_free(self, timeout: float, consumer_alive) -> None:
        deadline = time.monotonic() + timeout
        while not self._free.acquire(True, 0.25):
            if consumer_alive is not None and not consumer_alive():
                raise RingTimeout("the recording writer process is gone")
            if time.monotonic() > deadline:
                raise RingTimeout(
                    f"the recording writer took no data for {timeout:.0f} s (queue full)"
                )

    # ------------------------------------------------------------------ consumer
    def pop(self, timeout: float | None = None, producer_alive=None) -> Item | None:
        """The next item, or None when nothing arrived within ``timeout`` s (None: don't wait).
        ``producer_alive()`` is asked while waiting for the rest of a multi-slot item; False
        abandons it (None).

        The writer polls with ``timeout=None`` and sleeps when the ring is empty: a producer's
        post then wakes nobody, so the control loop is never preempted by the writer waking up.
        """
        got = (
            self._filled.acquire(False) if timeout is None else self._filled.acquire(True, timeout)
        )
        if not got:
            return None
        chunks: list[bytes] = []
        while True:
            off = (self._tail % self.n_slots) * self.slot_bytes
            kind, part, parts, n, log_time, seq = HEADER.unpack_from(self._slots, off)
            chunks.append(bytes(self._slots[off + HEADER_BYTES : off + HEADER_BYTES + n]))
            self._tail += 1
            depth = int(self.stats[ST_PUSHED_SLOTS]) - self._tail + 1
            self.stats[ST_POPPED_SLOTS] = self._tail
            if depth > self.stats[ST_MAX_DEPTH]:
                self.stats[ST_MAX_DEPTH] = depth
            self._free.release()
            if part + 1 >= parts:
                break
            # The producer posts each slot of a multi-slot item as it writes it.
            while not self._filled.acquire(True, 0.5):
                if producer_alive is not None and not producer_alive():
                    return None
        payload = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        self.last_seq = seq  # = items the producer had enqueued by then
        return Item(kind, log_time, seq, payload)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Unmap; the creating process also removes the segment."""
        shm = self._shm
        if shm is None:
            return
        views = (self.stats, self._slots)
        self.stats = None  # drop the views into the mapping before closing it
        self._slots = None
        self._slots_f64 = None
        self._shm = None
        try:
            for v in views:
                if v is not None:
                    v.release()
            shm.close()
        except BufferError:  # a view still held elsewhere: the mapping goes with the process
            _keep_alive.append(shm)
        if self._owner:
            try:
                shm.unlink()
            except FileNotFoundError:
                pass


def cleanup_stale_segments(root: Path = Path("/dev/shm")) -> list[str]:
    """Remove ring segments left by recorder processes that died (kill -9 skips cleanup).
    Segment names carry the creator's pid; only segments of dead pids are removed."""
    removed = []
    if not root.is_dir():
        return removed
    for p in root.glob(f"{SHM_PREFIX}_*"):
        try:
            pid = int(p.name.split("_")[1])
        except (IndexError, ValueError):
            continue
        if _pid_alive(pid):
            continue
        try:
            with open(p, "rb") as f:
                f.seek(NAMES_AT)
                names = f.read(STATS_BYTES - NAMES_AT).split(b"\0", 1)[0].decode().split()
            for name in names:  # Linux keeps a named semaphore "/x" as /dev/shm/sem.x
                sem = root / f"sem.{name.lstrip('/')}"
                if name and sem.exists():
                    sem.unlink()
                    removed.append(sem.name)
            p.unlink()
            removed.append(p.name)
        except (OSError, UnicodeDecodeError):
            pass
    return removed


def _sem_name(sem) -> str:
    """The OS name of a multiprocessing semaphore ("" where it has none)."""
    return getattr(getattr(sem, "_semlock", None), "name", None) or ""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _unlink_segment(name: str) -> None:
    """Remove the POSIX shared-memory segment ``name`` if it exists: SharedMemory creates it
    before registering it with the resource tracker, a step that needs file descriptors of its
    own and may fail without removing it."""
    try:
        import _posixshmem

        _posixshmem.shm_unlink("/" + name)
    except (ImportError, OSError):
        pass
