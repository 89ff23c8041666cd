"""The shared-memory queue between the control loop and the writer process."""

from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path

import pytest

from recorders.ring import (
    NAMES_AT,
    SHM_PREFIX,
    STATS_BYTES,
    RingTimeout,
    ShmRing,
    cleanup_stale_segments,
)

CTX = mp.get_context("spawn")


@pytest.fixture
def ring():
    r = ShmRing(4, 4096, CTX)
    yield r
    r.close()


def test_items_come_out_in_order_with_their_times(ring: ShmRing) -> None:
    for i in range(3):
        assert ring.push(5, bytes([i]) * (10 + i), log_time=100 + i, block=False)
    got = [ring.pop() for _ in range(3)]
    assert [g.payload for g in got] == [bytes([i]) * (10 + i) for i in range(3)]
    assert [g.log_time for g in got] == [100, 101, 102]
    assert [g.kind for g in got] == [5, 5, 5]
    assert got[0].seq < got[1].seq < got[2].seq
    assert ring.pop() is None


def test_an_item_larger_than_a_slot_spans_slots(ring: ShmRing) -> None:
    data = os.urandom(3 * ring.payload_bytes + 17)
    assert ring.push(1, data, 0, block=False)
    assert ring.pop().payload == data


def test_a_full_queue_drops_the_newest_and_counts(ring: ShmRing) -> None:
    for i in range(4):
        assert ring.push(1, b"x", i, block=False)
    assert not ring.push(1, b"y", 9, block=False)
    assert not ring.push(1, b"y", 9, block=False)
    assert ring.dropped == 2
    assert ring.depth == 4
    # a two-slot item does not fit into one free slot: dropped, and the slot is given back
    assert ring.pop().payload == b"x"
    assert not ring.push(1, b"z" * (ring.payload_bytes + 1), 10, block=False)
    assert ring.dropped == 3
    assert ring.push(1, b"w", 11, block=False)
    assert [ring.pop().payload for _ in range(4)] == [b"x", b"x", b"x", b"w"]


def test_a_blocking_push_gives_up_when_the_consumer_is_gone(ring: ShmRing) -> None:
    for _ in range(4):
        ring.push(1, b"x", 0, block=False)
    with pytest.raises(RingTimeout, match="gone"):
        ring.push(1, b"y", 0, block=True, timeout=5, consumer_alive=lambda: False)
    with pytest.raises(RingTimeout, match="took no data"):
        ring.push(1, b"y", 0, block=True, timeout=0.3)


def _consume(r: ShmRing, n: int, out) -> None:
    r.attach()
    total = 0
    got = 0
    while got < n:
        item = r.pop(timeout=5)
        if item is None:
            break
        total += sum(item.payload)
        got += 1
    out.put((got, total))
    r.close()


def test_another_process_reads_what_this_one_writes() -> None:
    r = ShmRing(8, 4096, CTX)
    out = CTX.Queue()
    p = CTX.Process(target=_consume, args=(r, 50, out))
    p.start()
    try:
        expect = 0
        for i in range(50):
            data = bytes([i % 251]) * (100 + 97 * i)  # some of them span slots
            expect += sum(data)
            r.push(3, data, i, block=True, timeout=30, consumer_alive=p.is_alive)
        assert out.get(timeout=30) == (50, expect)
    finally:
        p.join(10)
        r.close()


def test_stale_segments_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = tmp_path / f"{SHM_PREFIX}_999999999_1"
    alive = tmp_path / f"{SHM_PREFIX}_{os.getpid()}_1"
    other = tmp_path / "something_else"
    page = bytearray(STATS_BYTES)
    page[NAMES_AT : NAMES_AT + 16] = b"/mp-aaaa\n/mp-bbb"
    dead.write_bytes(bytes(page))
    for p in (
        alive,
        other,
        tmp_path / "sem.mp-aaaa",
        tmp_path / "sem.mp-bbb",
        tmp_path / "sem.mp-cccc",
    ):
        p.write_bytes(b"")
    assert sorted(cleanup_stale_segments(tmp_path)) == sorted(
        [dead.name, "sem.mp-aaaa", "sem.mp-bbb"]
    )
    assert alive.exists() and other.exists() and not dead.exists()
    assert (tmp_path / "sem.mp-cccc").exists()  # not ours: kept


def test_the_ring_records_its_semaphore_names(ring: ShmRing) -> None:
    names = bytes(ring._shm.buf[NAMES_AT:STATS_BYTES]).split(b"\0", 1)[0].decode().split()
    assert len(names) == 2 and all(n.startswith("/mp-") for n in names)
    assert all(Path("/dev/shm", "sem." + n[1:]).exists() for n in names)


def test_ring_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="n_slots"):
        ShmRing(1, 4096, CTX)
    with pytest.raises(ValueError, match="slot_bytes"):
        ShmRing(4, 100, CTX)
