"""One episode file's entry in ``manifest.json`` (:class:`EpisodeEntry`), and the file hash
it records. Below both :mod:`recorders.manifest` (which lists entries) and
:mod:`recorders.reading` (which makes an entry from a file's own metadata)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, fields
from pathlib import Path

OUTCOMES = ("save", "discard", "timeout", "interrupted", "incomplete")
"""``save``/``discard``: the operator's choice; ``timeout``: the task's time limit ended it;
``interrupted``: the session was stopped (SIGINT/SIGTERM); ``incomplete``: a recovered episode
whose stream ended before any of those."""


@dataclass
class EpisodeEntry:
    """One episode file. Times in s; ``drops`` ticks dropped by a full queue."""

    file: str
    index: int
    task: str = ""
    seed: int | None = None
    controller: str = ""
    input: str = ""
    force_n: float = 0.0
    outcome: str = "incomplete"
    discarded: bool = False
    marked: str | None = None
    success: bool = False
    duration_s: float = 0.0
    ticks: int = 0
    messages: int = 0
    drops: int = 0
    recovered: bool = False
    bytes: int = 0
    sha256: str = ""
    model_hash: str = ""
    started_at: str = ""
    wall_s: float | None = None
    note: str = ""

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(
                f"EpisodeEntry.outcome must be one of {', '.join(OUTCOMES)}, got {self.outcome!r}"
            )
        self.discarded = self.outcome == "discard"

    @staticmethod
    def from_dict(d: dict) -> EpisodeEntry:
        names = {f.name for f in fields(EpisodeEntry)}
        return EpisodeEntry(**{k: v for k, v in d.items() if k in names})


def sha256_file(path: Path, block: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
