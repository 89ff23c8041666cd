"""A thread-safe jitter buffer between the WebSocket thread and the control loop.

Each frame is stamped with its receipt time ``r`` (server monotonic clock, s) and its device
time ``d`` (s, the page's clock). The buffer estimates the fastest transit seen recently,
``base = min(r − d)`` over a sliding window, and releases each frame at

    release = max(r, d + base + delay)

so a frame that came through the network as fast as the best recent one waits ``delay``, and
one that was late by ``j`` waits ``max(0, delay − j)``: jitter up to ``delay`` is smoothed out
(frames leave spaced as the headset made them), later frames leave at once. With ``delay = 0``
a frame is released on receipt. Frames leave in arrival order (the head of line decides).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Buffered[T]:
    """A frame with its receipt and release times (s, server monotonic clock)."""

    item: T
    receipt: float
    release: float


class JitterBuffer[T]:
    """Bounded FIFO with device-time-paced release (see module doc). ``delay_s`` s of playout
    delay, ``capacity`` frames at most (pushing more drops the oldest, counted in
    :attr:`overflowed`), ``window_s`` s over which the fastest transit is tracked."""

    def __init__(self, delay_s: float, capacity: int, window_s: float = 2.0) -> None:
        if not delay_s >= 0.0:
            raise ValueError(f"JitterBuffer delay_s must be ≥ 0 s, got {delay_s!r}")
        if capacity < 1:
            raise ValueError(f"JitterBuffer capacity must be ≥ 1, got {capacity!r}")
        if not window_s > 0.0:
            raise ValueError(f"JitterBuffer window_s must be > 0 s, got {window_s!r}")
        self.delay_s = float(delay_s)
        self.capacity = int(capacity)
        self.window_s = float(window_s)
        self._lock = threading.Lock()
        self._items: deque[Buffered[T]] = deque()
        self._transit: deque[tuple[float, float]] = deque()  # (receipt, r − d), increasing r − d
        self.overflowed = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def new_clock(self) -> None:
        """Forget the transit estimate (a new connection brings a new device clock)."""
        with self._lock:
            self._transit.clear()

    def clear(self) -> int:
        """Drop everything waiting; returns how many frames that was."""
        with self._lock:
            n = len(self._items)
            self._items.clear()
            return n

    def push(self, item: T, receipt: float, device_time: float) -> float:
        """Queue ``item`` received at ``receipt`` s with device time ``device_time`` s; returns
        its release time."""
        transit = receipt - device_time
        with self._lock:
            tr = self._transit
            while tr and tr[-1][1] >= transit:  # monotonic deque: the window minimum at tr[0]
                tr.pop()
            tr.append((receipt, transit))
            horizon = receipt - self.window_s
            while tr[0][0] < horizon:
                tr.popleft()
            base = tr[0][1]
            release = max(receipt, device_time + base + self.delay_s)
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.overflowed += 1
            self._items.append(Buffered(item, receipt, release))
            return release

    def pop_ready(self, now: float) -> list[Buffered[T]]:
        """Frames whose release time is ≤ ``now`` s, oldest first."""
        out: list[Buffered[T]] = []
        with self._lock:
            items = self._items
            while items and items[0].release <= now:
                out.append(items.popleft())
        return out
