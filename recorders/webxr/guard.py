"""Keeps the WebXR server's connections from exhausting the session's file descriptors.

Every accepted TCP connection costs the recording process a file descriptor until it closes,
and one that never sends a byte holds it through the TLS handshake timeout. About 1,000 idle
connections under the common 1,024 soft limit used to leave nothing for the recorder (the
manifest, the episode file's checksum), so the saved episode went missing.

:class:`GuardedListener` is the listening socket; its ``accept`` (called by asyncio's accept
loop) hands each new connection to a :class:`ConnectionGuard`, which

- refuses it (closes it at once) when its descriptor number shows that fewer than
  ``reserve_fds`` descriptors would be left under the soft ``RLIMIT_NOFILE`` limit (descriptors
  are allocated lowest first, so the number is how many are in use below it);
- keeps at most ``max_pending`` connections that have not authenticated (not yet the driving
  WebSocket client): a newer one evicts the oldest (its socket is shut down, so its transport
  ends cleanly), so idle connections cannot lock the operator's page out;
- logs one line per burst of refusals (not one per connection).

Everything runs on the server's event-loop thread.
"""

from __future__ import annotations

import logging
import resource
import socket
import time
from collections import OrderedDict

_log = logging.getLogger(__name__)

RESERVED_FDS = 64
"""Descriptors kept free for the recorder (files, pipes, the manifest's temporary file)."""
MAX_PENDING = 32
"""Unauthenticated connections (TLS or HTTP handshake, page downloads) held at once."""
BURST_GAP_S = 5.0
"""A refusal after this long without one starts a new burst (and a new log line)."""


def soft_fd_limit() -> int | None:
    """The soft RLIMIT_NOFILE limit, or None when unlimited."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return None if soft == resource.RLIM_INFINITY else int(soft)


class ConnectionGuard:
    """The accounting behind :class:`GuardedListener` (see module doc). ``count(key)`` is told
    of each ``refused.fds`` (closed at once) and ``evicted`` (oldest pending one shut down)."""

    def __init__(
        self,
        count=None,
        max_pending: int = MAX_PENDING,
        reserve_fds: int = RESERVED_FDS,
        fd_limit: int | None = -1,
    ) -> None:
        if max_pending < 1:
            raise ValueError(f"ConnectionGuard.max_pending must be ≥ 1, got {max_pending}")
        self.max_pending = max_pending
        self.reserve_fds = reserve_fds
        self.fd_limit = soft_fd_limit() if fd_limit == -1 else fd_limit
        self._count = count or (lambda key, n=1: None)
        self._pending: OrderedDict[int, TrackedSocket] = OrderedDict()  # fd → socket, oldest first
        self.open = 0
        self._burst_last = -1e9
        self._burst_n = 0

    # ------------------------------------------------------------------ accept side
    def admit(self, conn: TrackedSocket) -> bool:
        """A new connection: True to keep it (now pending), False when it must be closed."""
        fd = conn.fileno()
        if self.fd_limit is not None and fd >= self.fd_limit - self.reserve_fds:
            self._refused("fds", f"fewer than {self.reserve_fds} file descriptors left")
            self._evict_oldest()  # make room for the next one (the operator's, perhaps)
            return False
        if len(self._pending) >= self.max_pending:
            self._count("evicted")  # the oldest unauthenticated connection makes room
            self._log_burst(f"over {self.max_pending} unauthenticated connections")
            self._evict_oldest()
        self._pending[fd] = conn
        self.open += 1
        conn.guard = self
        return True

    def _evict_oldest(self) -> None:
        if not self._pending:
            return
        _, old = self._pending.popitem(last=False)
        try:  # the transport sees EOF and closes the socket itself (never close it under it)
            old.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def refused_elsewhere(self, text: str) -> None:
        """A refusal outside :meth:`admit` (accept() itself failed): logged per burst."""
        self._evict_oldest()
        self._log_burst(text)

    def _refused(self, why: str, text: str) -> None:
        self._count(f"refused.{why}")
        self._log_burst(text)

    def _log_burst(self, text: str) -> None:
        now = time.monotonic()
        if now - self._burst_last > BURST_GAP_S:
            if self._burst_n:
                _log.warning("webxr: the last burst refused %d connection(s)", self._burst_n)
            _log.warning(
                "webxr: refusing connections (%s; %d open); recording goes on", text, self.open
            )
            self._burst_n = 0
        self._burst_n += 1
        self._burst_last = now

    # ------------------------------------------------------------------ connection side
    def authenticated(self, fd: int) -> None:
        """The connection on ``fd`` became an accepted WebSocket client: no longer pending."""
        self._pending.pop(fd, None)

    def closed(self, conn: TrackedSocket, fd: int) -> None:
        if self._pending.get(fd) is conn:
            del self._pending[fd]
        self.open -= 1

    @property
    def pending(self) -> int:
        return len(self._pending)


class TrackedSocket(socket.socket):
    """An accepted connection that tells its guard when it closes."""

    guard: ConnectionGuard | None = None

    def close(self) -> None:
        guard, self.guard = self.guard, None
        if guard is not None:
            guard.closed(self, self.fileno())
        super().close()


class GuardedListener(socket.socket):
    """A listening socket whose ``accept`` asks its :class:`ConnectionGuard` first; a refused
    connection is closed before anything else sees it."""

    guard: ConnectionGuard

    def accept(self) -> tuple[TrackedSocket, object]:
        while True:
            fd, addr = self._accept()
            conn = TrackedSocket(self.family, self.type, self.proto, fileno=fd)
            if self.guard.admit(conn):
                return conn, addr
            conn.close()  # refused; the loop's next accept gets BlockingIOError when none wait


def listen(host: str, port: int, guard: ConnectionGuard, backlog: int = 128) -> GuardedListener:
    """A :class:`GuardedListener` bound to ``host``:``port`` (0: any free port); raises OSError."""
    infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    family, type_, proto, _, addr = infos[0]
    sock = GuardedListener(family, type_, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if family == socket.AF_INET6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
        sock.bind(addr)
        sock.listen(backlog)
    except OSError:
        sock.close()
        raise
    sock.guard = guard
    return sock
