"""The session's status line: rewritten in place on a terminal, periodic plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class StatusLine:
    """Shows one line of status. On a TTY it is redrawn at most every ``tty_interval_s``;
    elsewhere (logs, pipes) a full line is printed every ``interval_s`` (0: every update)."""

    def __init__(
        self,
        stream: TextIO | None = None,
        interval_s: float = 2.0,
        tty: bool | None = None,
        tty_interval_s: float = 0.1,
    ) -> None:
        if interval_s < 0:
            raise ValueError(f"StatusLine.interval_s must be ≥ 0 s, got {interval_s}")
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval_s = tty_interval_s if self.tty else interval_s
        self._last = -float("inf")
        self._shown = False

    def due(self) -> bool:
        """Whether :meth:`update` would draw now (callers skip building the text otherwise)."""
        return time.monotonic() - self._last >= self.interval_s

    def update(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
            self._shown = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A permanent line (the status line is redrawn below it)."""
        if self.tty and self._shown:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        self._shown = False
        self._last = -float("inf")

    def close(self) -> None:
        if self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"
