"""record-session under a tiny open-file limit (issue #26): the one error line, exit 1, and what
was taken released: no "Exception ignored … BufferError", no leaked shared_memory warning, no
ring segment left in /dev/shm."""

from __future__ import annotations

import resource
import subprocess
from pathlib import Path

import pytest
from rec_helpers import cli, cli_env


@pytest.mark.parametrize("limit", [8, 10, 12])
def test_no_file_descriptor_left_is_one_line(tmp_path: Path, limit: int) -> None:
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit))

    proc = subprocess.Popen(
        [*cli("record_main"), "--out", str(tmp_path / "rec"), "--status-interval", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
        preexec_fn=cap,
    )
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("record-session: error: cannot ")
    assert "Too many open files" in lines[0] and "raise" in lines[0]
    assert "Exception ignored" not in err and "leaked" not in err
    assert not list(Path("/dev/shm").glob(f"g1rec_{proc.pid}_*"))  # the ring was removed
    assert not list((tmp_path / "rec").glob("episode_*"))


def test_a_ring_that_gets_no_semaphore_removes_its_segment() -> None:
    import os

    from recorders.ring import ShmRing

    class NoSemaphores:
        def Semaphore(self, n: int):  # multiprocessing's name
            raise OSError(24, "Too many open files")

    with pytest.raises(OSError, match="Too many open files"):
        ShmRing(4, 4096, NoSemaphores())
    assert not list(Path("/dev/shm").glob(f"g1rec_{os.getpid()}_*"))


def test_a_ring_whose_segment_cannot_be_registered_removes_it(monkeypatch) -> None:
    """SharedMemory creates the segment, then registers it with the resource tracker (a process
    and a pipe: file descriptors of its own); when that fails for want of descriptors (seen on
    a fresh clone's CI under ulimit -n 8) the segment is removed and the errno kept, so that
    record-session names the open-file limit."""
    import errno
    import multiprocessing
    import os
    from multiprocessing import resource_tracker

    from recorders.ring import ShmRing

    def no_fd(name: str, rtype: str) -> None:
        raise OSError(errno.EMFILE, "Too many open files")

    monkeypatch.setattr(resource_tracker, "register", no_fd)
    with pytest.raises(OSError) as info:
        ShmRing(4, 4096, multiprocessing.get_context("spawn"))
    assert info.value.errno == errno.EMFILE
    assert not list(Path("/dev/shm").glob(f"g1rec_{os.getpid()}_*"))
