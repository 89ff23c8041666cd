"""The output folder: checks before a session starts, a lock against two sessions sharing it,
and atomic, durable small-file writes."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import tempfile
from pathlib import Path

EPISODE_PREFIX = "episode_"
PART_SUFFIX = ".mcap.part"
LOCK_NAME = ".record-session.lock"
PROBE_BYTES = 64 * 1024


class OutputDirError(RuntimeError):
    """The output folder cannot take a recording; the message says why and what to do."""


def episode_name(index: int) -> str:
    """``episode_000003.mcap`` for index 3."""
    if index < 0:
        raise ValueError(f"episode index must be ≥ 0, got {index}")
    return f"{EPISODE_PREFIX}{index:06d}.mcap"


def episode_index(name: str) -> int | None:
    """The index in ``episode_NNNNNN.mcap[.part]`` (None for other names)."""
    if not name.startswith(EPISODE_PREFIX):
        return None
    digits = name[len(EPISODE_PREFIX) :].split(".", 1)[0]
    return int(digits) if digits.isdigit() else None


def prepare_output_dir(path: Path, min_free_bytes: int) -> Path:
    """Create ``path`` if needed and prove it takes a file (created, written, fsynced, removed:
    permission bits alone say nothing for root or on read-only mounts), and that at least
    ``min_free_bytes`` are free. Returns the absolute path; raises OutputDirError."""
    path = Path(path).expanduser()
    if path.exists() and not path.is_dir():
        raise OutputDirError(
            f"output folder {path} exists and is not a folder; choose another --out"
        )
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputDirError(
            f"cannot create the output folder {path}: {e.strerror or e}; choose a writable --out"
        ) from e
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=path)
    except OSError as e:
        raise OutputDirError(
            f"output folder {path} is not writable: {e.strerror or e}; choose a writable --out "
            "or fix its permissions"
        ) from e
    try:
        try:
            os.write(fd, b"\0" * PROBE_BYTES)
            os.fsync(fd)
        except OSError as e:
            full = e.errno in (errno.ENOSPC, errno.EDQUOT)
            raise OutputDirError(
                f"output folder {path} cannot take data: {e.strerror or e}"
                + ("; free some space" if full else "; choose another --out")
            ) from e
    finally:
        os.close(fd)
        try:
            os.unlink(probe)
        except OSError:
            pass
    free = shutil.disk_usage(path).free
    if free < min_free_bytes:
        raise OutputDirError(
            f"output folder {path} has {format_mib(free)} free, below the "
            f"{format_mib(min_free_bytes)} a session needs (--min-free-mb); free space or "
            "choose another --out"
        )
    return path.resolve()


def format_mib(n_bytes: float) -> str:
    """``n_bytes`` in MiB with the digits it needs (``0.5 MiB``, ``2 MiB``, ``1,024 MiB``):
    a quarter of ``--min-free-mb 2`` is not "0 MiB"."""
    mib = n_bytes / 2**20
    return f"{mib:,.0f} MiB" if mib >= 10 else f"{mib:.2g} MiB"


def free_bytes(path: Path) -> int:
    return shutil.disk_usage(path).free


class FolderLock:
    """An exclusive advisory lock on an output folder (``flock`` on a lock file), so a second
    record-session or recover-session cannot touch another's ``.part`` files."""

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            finally:
                os.close(fd)
            raise OutputDirError(
                f"{self.path.parent} is in use by another record-session or recover-session "
                f"(pid {holder}); wait for it or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def fsync_dir(path: Path) -> None:
    """fsync a folder so renames inside it survive a power loss (best effort)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` via a fsynced temporary file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600; a manifest is for everyone who reads the data
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=2, sort_keys=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(path.parent)
