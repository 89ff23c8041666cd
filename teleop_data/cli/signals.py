"""SIGINT and SIGTERM end a long command the same way (docs/design.md § Hardening).

Inside :func:`stop_on_signals` both raise :class:`Interrupted` (a KeyboardInterrupt, so every
``finally`` runs and the command's own handler prints one line saying what was kept and how to go
on); the same signal again within 1 s is the same request (``uv run`` forwards SIGTERM to a child
that the process group's SIGTERM reached too) and is ignored.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached the command (``signal_name`` says which)."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signal_name, 130)


def signal_name(e: BaseException) -> str:
    """Which signal a KeyboardInterrupt came from (a plain one: SIGINT)."""
    return getattr(e, "signal_name", "SIGINT")


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (see the module)."""
    seen: dict[int, float] = {}

    def handler(signum: int, _frame: Any) -> None:
        now = time.monotonic()
        if now - seen.get(signum, -math.inf) < 1.0:
            return
        seen[signum] = now
        raise Interrupted(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
