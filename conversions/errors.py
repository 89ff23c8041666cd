"""Errors of the conversion stage: each message names the file and says what to do."""

from __future__ import annotations

from pathlib import Path


class ConversionError(RuntimeError):
    """The conversion cannot go on; the message says why and how to fix it."""


class RecordingError(ConversionError):
    """One episode file is unreadable or inconsistent. ``path`` is the file."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class NoInputError(ConversionError):
    """The inputs hold nothing to convert (no episode files): a usage error (exit status 2)."""
