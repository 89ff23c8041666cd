"""The HTTPS + secure WebSocket server of the WebXR page, on an asyncio loop in its own thread.

One port serves both: plain GETs get the page's static files, an upgrade on ``<prefix>ws``
becomes the controller socket. ``<prefix>`` is ``/`` on loopback and ``/<token>/`` when a token
is required (``--host`` on the LAN), so every relative URL of the page carries the token.

Checks, each counted in :attr:`WebXRServer.counters`: the ``Host`` header must name this machine
(DNS-rebinding guard); the token must match (constant-time compare); the socket's ``Origin``
must equal the page's own origin; messages over the size limit or the rate limit are dropped;
malformed ones (see :mod:`recorders.webxr.protocol`) are dropped. Nothing a client sends raises
out of a connection handler, and one client's failure never stops the server. A rejected
socket is closed with 1008 (policy violation) and a reason the page shows.

One client drives at a time: a newer authenticated connection takes over (a reloaded page) and
the older one is closed with 4000. The server also measures, per connection, the round trip of
its pings and the offset between the page's clock and its own (from the fastest recent ping).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import hmac
import itertools
import logging
import secrets
import socket
import ssl
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from recorders.webxr.certs import CertificateInfo, lan_addresses, server_context
from recorders.webxr.config import LOOPBACK_NAMES, WebXRConfig, is_loopback
from recorders.webxr.guard import ConnectionGuard, listen
from recorders.webxr.protocol import (
    MAX_FRAME_HZ,
    MAX_PAGE_CLOCK_MS,
    MAX_SEQ_GAP,
    MAX_TIME_LEAD_MS,
    FrameMessage,
    HelloMessage,
    Malformed,
    PingMessage,
    PongMessage,
    dumps,
    parse_message,
)

_log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
STATIC_FILES: dict[str, str] = {
    "": "index.html",
    "index.html": "index.html",
    "app.js": "app.js",
    "style.css": "style.css",
}
CONTENT_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
}
CLOSE_POLICY = 1008
CLOSE_REPLACED = 4000
CLOSE_SHUTDOWN = 1001
HARD_MAX_BYTES = 65536
"""websockets itself closes a connection (1009) on a message larger than this; anything between
the configured limit and this is dropped and counted instead."""
PING_SAMPLES = 16
HANDSHAKE_TIMEOUT_S = 5.0
"""TLS handshake, and then the HTTP request, must each complete within this (s)."""


def server_ms() -> float:
    """The server's clock for the page protocol: monotonic, in ms."""
    return time.monotonic() * 1000.0


@dataclass
class ClientState:
    """One authenticated controller connection."""

    id: int
    remote: str
    origin: str
    opened: float = field(default_factory=time.monotonic)
    mode: str = ""
    agent: str = ""
    last_seq: int = -1
    last_t_ms: float = -1.0
    first: tuple[int, float, float] | None = None  # the first accepted frame: seq, t ms, receipt s
    bucket: float = 0.0
    bucket_t: float = field(default_factory=time.monotonic)
    frames: int = 0
    pings: dict[int, float] = field(default_factory=dict)  # id → server ms sent
    samples: deque[tuple[float, float]] = field(  # (rtt ms, page→server clock offset ms)
        default_factory=lambda: deque(maxlen=PING_SAMPLES)
    )
    outbox: asyncio.Queue | None = None
    closed: bool = False

    def clock_offset_ms(self) -> float | None:
        """server_ms − page_ms, from the fastest recent ping (None before the first pong)."""
        if not self.samples:
            return None
        return min(self.samples)[1]

    def rtt_ms(self) -> float | None:
        """The latest ping round trip, ms."""
        return self.samples[-1][0] if self.samples else None

    def admit(self, msg: FrameMessage, receipt: float) -> str | None:
        """Check a frame's ``seq`` and ``t`` (untrusted) against this connection's earlier
        frames and the receipt clock (s); the drop reason, or None (then it is recorded as the
        latest). ``t`` may not lead the receipt clock by more than MAX_TIME_LEAD_MS (through
        the ping clock offset, else relative to the first frame), ``seq`` may not outrun what
        the connection can have sent (see :mod:`recorders.webxr.protocol`)."""
        seq, t = msg.seq, msg.t_ms
        if seq <= self.last_seq or t <= self.last_t_ms:
            return "out_of_order"
        first = self.first
        off = self.clock_offset_ms()
        if off is not None and t > receipt * 1000.0 - off + MAX_TIME_LEAD_MS:
            return "time_range"
        if first is None:
            if t > MAX_PAGE_CLOCK_MS:
                return "time_range"
            self.first = (seq, t, receipt)
        else:
            seq0, t0, r0 = first
            elapsed_ms = (receipt - r0) * 1000.0
            if t - t0 > elapsed_ms + MAX_TIME_LEAD_MS:
                return "time_range"
            if seq - seq0 > MAX_SEQ_GAP + MAX_FRAME_HZ * elapsed_ms / 1000.0:
                return "seq_range"
        self.last_seq, self.last_t_ms = seq, t
        return None


FrameCallback = Callable[[ClientState, FrameMessage, float, float | None], None]
"""(client, frame, receipt s monotonic, frame→receipt latency ms or None)."""


class WebXRServer:
    """Serves the page and the controller socket (see module doc).

    ``on_frame`` runs on the server thread for every valid frame, ``on_connect(client)`` when a
    client becomes the driving one, ``on_disconnect(client)`` when it stops being it.
    ``status()`` supplies the dict sent to the page every ``status_interval_s``.
    """

    def __init__(
        self,
        config: WebXRConfig,
        certificate: CertificateInfo,
        on_frame: FrameCallback,
        on_connect: Callable[[ClientState], None] | None = None,
        on_disconnect: Callable[[ClientState], None] | None = None,
        status: Callable[[], dict] | None = None,
    ) -> None:
        self.config = config
        self.certificate = certificate
        self.on_frame = on_frame
        self.on_connect = on_connect or (lambda c: None)
        self.on_disconnect = on_disconnect or (lambda c: None)
        self.status = status or dict
        self.token: str | None = None
        if config.token_required:
            self.token = config.token or secrets.token_urlsafe(24)
        self.prefix = f"/{self.token}/" if self.token else "/"
        self.counters: Counter[str] = Counter()
        self.rtt_samples: deque[float] = deque(maxlen=4096)
        self._counter_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._active: ClientState | None = None
        self._active_lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.port: int | None = None
        self._conns: set = set()
        self.guard = ConnectionGuard(count=self._count)
        self._rejects: dict[int, str | None] = {}  # id(connection) → why its upgrade is refused
        self._allowed_hosts = self._host_names()
        self._files = {k: (STATIC_DIR / v) for k, v in STATIC_FILES.items()}
        for p in self._files.values():
            if not p.is_file():
                raise FileNotFoundError(f"the WebXR page file {p} is missing from the install")

    # ------------------------------------------------------------------ lifetime
    def start(self, timeout: float = 15.0) -> None:
        """Bind and serve in a background thread; raises OSError (e.g. the port is taken)."""
        if self._thread is not None:
            return
        ctx = server_context(self.certificate)
        self._thread = threading.Thread(
            target=self._thread_main, args=(ctx,), name="webxr-server", daemon=True
        )
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"the WebXR server did not start within {timeout:.0f} s")
        if self._error is not None:
            err, self._error = self._error, None
            self._thread = None
            if isinstance(err, OSError):
                raise OSError(
                    err.errno,
                    f"cannot listen on {self.config.host}:{self.config.port} ({err.strerror}); "
                    "pass another --port (0 picks a free one) or stop what uses it",
                ) from err
            raise err

    def close(self, timeout: float = 5.0) -> None:
        """Close every connection and stop the server thread."""
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop already ended
            loop.call_soon_threadsafe(self._stop.set)
        thread.join(timeout)
        self._thread = None
        self._loop = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _thread_main(self, ctx: ssl.SSLContext) -> None:
        try:
            asyncio.run(self._main(ctx))
        except BaseException as e:  # reported by start(); never kill the process from here
            if not self._ready.is_set():
                self._error = e
                self._ready.set()
            else:
                _log.exception("the WebXR server thread failed")

    async def _main(self, ctx: ssl.SSLContext) -> None:
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._loop.set_exception_handler(self._loop_error)
        self._stop = asyncio.Event()
        listener = listen(self.config.host, self.config.port, self.guard)
        async with serve(
            self._handler,
            sock=listener,
            ssl=ctx,
            ssl_handshake_timeout=HANDSHAKE_TIMEOUT_S,
            process_request=self._process_request,
            max_size=max(HARD_MAX_BYTES, 4 * self.config.max_message_bytes),
            max_queue=64,
            compression=None,
            ping_interval=5.0,
            ping_timeout=10.0,
            close_timeout=2.0,
            open_timeout=HANDSHAKE_TIMEOUT_S,
            server_header="g1-teleop-webxr",
            logger=_log.getChild("ws"),
        ) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()
            for c in list(self._conns):
                with contextlib.suppress(Exception):
                    await c.close(CLOSE_SHUTDOWN, "session finished")

    def _loop_error(self, loop: asyncio.AbstractEventLoop, context: dict) -> None:
        """The event loop's error hook: out of descriptors in accept() becomes one counted
        warning per burst (asyncio pauses accepting for a second by itself), not a traceback
        per connection; anything else goes to asyncio's default handler."""
        exc = context.get("exception")
        if isinstance(exc, OSError) and exc.errno in (errno.EMFILE, errno.ENFILE):
            self._count("refused.fds")
            self.guard.refused_elsewhere(f"accept(): {exc.strerror}")
            return
        loop.default_exception_handler(context)

    # ------------------------------------------------------------------ URLs
    def _host_names(self) -> set[str]:
        names = set(LOOPBACK_NAMES)
        h = self.config.host.lower()
        if h not in ("0.0.0.0", "::"):
            names.add(h.strip("[]"))
        if not is_loopback(h):
            names.update(lan_addresses())
            name = socket.gethostname().lower()
            if name:
                names.update({name, name + ".local"})
        return names

    def urls(self) -> list[str]:
        """The page's URLs (with the token when required): the LAN one(s) first, if serving
        the LAN, then localhost (which USB port forwarding reaches)."""
        port = self.port if self.port is not None else self.config.port
        out = []
        h = self.config.host
        if not is_loopback(h):
            hosts = lan_addresses() if h in ("0.0.0.0", "::") else [h]
            out += [f"https://{a}:{port}{self.prefix}" for a in hosts]
        out.append(f"https://localhost:{port}{self.prefix}")
        return out

    # ------------------------------------------------------------------ HTTP
    def _count(self, key: str, n: int = 1) -> None:
        with self._counter_lock:
            self.counters[key] += n

    def _host_ok(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        try:
            host = urlsplit("//" + host_header).hostname
        except ValueError:
            return False
        return host is not None and host.lower() in self._allowed_hosts

    def _token_path(self, path: str) -> str | None:
        """The part of ``path`` after the prefix, or None when the prefix (token) is wrong.
        ``"/<token>"`` without the final slash gives ``"\0redirect"``."""
        path = urlsplit(path).path
        if not path.startswith("/"):
            return None
        if self.token is None:
            return path[1:]
        given, sep, tail = path[1:].partition("/")
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return None
        return tail if sep else "\0redirect"

    def _process_request(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        headers = request.headers
        for name in ("Host", "Upgrade", "Origin"):
            if len(headers.get_all(name)) > 1:  # ambiguous: which one would a proxy use?
                self._count("rejected_host" if name == "Host" else "rejected_headers")
                body = f"400 more than one {name} header\n".encode()
                return self._response(Response, Headers, 400, "Bad Request", body, ".txt")
        upgrade = "websocket" in headers.get("Upgrade", "").lower()
        reject = None
        if not self._host_ok(headers.get("Host")):
            self._count("rejected_host")
            reject = "host not allowed"
        rest = self._token_path(request.path)
        if reject is None and rest is None:
            self._count("rejected_token")
            reject = "invalid or missing token"
        if upgrade:
            # The handler closes a rejected socket with 1008 and the reason, for the page.
            if reject is None and rest != "ws":
                reject = "unknown socket path"
            self._rejects[id(connection)] = reject
            while len(self._rejects) > 256:  # upgrades that never reached the handler
                self._rejects.pop(next(iter(self._rejects)))
            return None
        if reject is not None:
            body = (
                f"403 {reject}. Open the URL that record-session printed "
                "(it carries the token when serving the LAN).\n"
            )
            return self._response(Response, Headers, 403, "Forbidden", body.encode(), ".txt")
        if rest == "\0redirect":
            resp = self._response(Response, Headers, 308, "Permanent Redirect", b"", ".txt")
            resp.headers["Location"] = self.prefix
            return resp
        if rest == "favicon.ico":
            return self._response(Response, Headers, 204, "No Content", b"", ".txt")
        name = STATIC_FILES.get(rest)
        if name is None:
            return self._response(Response, Headers, 404, "Not Found", b"404 not found\n", ".txt")
        body = self._files[rest].read_bytes()
        return self._response(Response, Headers, 200, "OK", body, Path(name).suffix)

    def _response(self, Response, Headers, status: int, reason: str, body: bytes, suffix: str):
        h = Headers()
        h["Content-Type"] = CONTENT_TYPES.get(suffix, "text/plain; charset=utf-8")
        h["Content-Length"] = str(len(body))
        h["Cache-Control"] = "no-store"
        h["X-Content-Type-Options"] = "nosniff"
        h["Referrer-Policy"] = "no-referrer"  # the token is in the URL
        h["Content-Security-Policy"] = (
            "default-src 'self'; connect-src 'self'; img-src 'self' data:; "
            "frame-ancestors 'none'; base-uri 'none'"
        )
        h["Permissions-Policy"] = "xr-spatial-tracking=(self)"
        h["Connection"] = "close"
        return Response(status, reason, h, body)

    # ------------------------------------------------------------------ WebSocket
    async def _handler(self, ws) -> None:
        self._conns.add(ws)
        client: ClientState | None = None
        try:
            reason = self._rejects.pop(id(ws), "rejected")
            origin = ws.request.headers.get("Origin")
            host = ws.request.headers.get("Host", "")
            if reason is None and origin != f"https://{host}":
                self._count("rejected_origin")
                reason = f"origin {origin!r:.60} is not this page's"
            if reason is not None:
                with contextlib.suppress(Exception):
                    await ws.close(CLOSE_POLICY, reason[:120])
                return
            sock = ws.transport.get_extra_info("socket")
            if sock is not None:
                self.guard.authenticated(sock.fileno())
            client = ClientState(next(self._ids), str(ws.remote_address), origin or "")
            client.bucket = float(self.config.rate_burst)
            client.outbox = asyncio.Queue(maxsize=256)
            self._count("connections")
            self._take_over(client)
            sender = asyncio.create_task(self._sender(ws, client))
            try:
                async for data in ws:
                    if client.closed:
                        break
                    self._receive(ws, client, data)
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await sender
        except Exception:  # a broken connection must never take the server down
            _log.debug("WebXR connection ended with an error", exc_info=True)
        finally:
            self._conns.discard(ws)
            if client is not None:
                client.closed = True
                self._release(client)

    def _take_over(self, client: ClientState) -> None:
        with self._active_lock:
            old, self._active = self._active, client
        if old is not None and not old.closed:
            old.closed = True
            self._count("replaced")
            if old.outbox is not None:
                with contextlib.suppress(asyncio.QueueFull):
                    old.outbox.put_nowait(("close", CLOSE_REPLACED, "replaced by a newer client"))
            self._safe(self.on_disconnect, old)
        self._safe(self.on_connect, client)

    def _release(self, client: ClientState) -> None:
        with self._active_lock:
            was_active = self._active is client
            if was_active:
                self._active = None
        if was_active:
            self._safe(self.on_disconnect, client)

    def _safe(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:
            _log.exception("WebXR callback %s failed", getattr(fn, "__name__", fn))

    @property
    def active(self) -> ClientState | None:
        """The driving client, if one is connected."""
        return self._active

    def _receive(self, ws, client: ClientState, data: str | bytes) -> None:
        """Validate and dispatch one message; drops are counted, nothing raises."""
        cfg = self.config
        receipt = time.monotonic()
        self._count("messages")
        n = len(data)
        limit = cfg.max_message_bytes
        if n > limit or (isinstance(data, str) and 4 * n > limit and len(data.encode()) > limit):
            self._count("dropped.oversized")
            return
        client.bucket = min(
            float(cfg.rate_burst), client.bucket + (receipt - client.bucket_t) * cfg.max_rate_hz
        )
        client.bucket_t = receipt
        if client.bucket < 1.0:
            self._count("dropped.rate")
            return
        client.bucket -= 1.0
        try:
            msg = parse_message(data, cfg.emulated_is_lost)
        except Malformed as e:
            self._count(f"dropped.{e.reason}")
            _log.debug("dropped a WebXR message: %s", e)
            return
        except Exception:  # belt and braces: a parser bug drops the message, not the session
            self._count("dropped.schema")
            _log.exception("unexpected error parsing a WebXR message")
            return
        if isinstance(msg, FrameMessage):
            why = client.admit(msg, receipt)
            if why is not None:
                self._count(f"dropped.{why}")
                return
            client.frames += 1
            self._count("frames")
            off = client.clock_offset_ms()
            latency = None if off is None else receipt * 1000.0 - (msg.t_ms + off)
            self._safe(self.on_frame, client, msg, receipt, latency)
        elif isinstance(msg, PingMessage):
            self._queue(client, {"type": "pong", "id": msg.id, "c": msg.c, "s": server_ms()})
        elif isinstance(msg, PongMessage):
            sent = client.pings.pop(msg.id, None)
            if sent is None or sent != msg.s:
                self._count("dropped.schema")
                return
            now = receipt * 1000.0
            rtt = now - sent
            client.samples.append((rtt, (sent + now) / 2.0 - msg.c))
            self.rtt_samples.append(rtt)
        elif isinstance(msg, HelloMessage):
            client.mode, client.agent = msg.mode, msg.agent

    def _queue(self, client: ClientState, obj) -> None:
        if client.outbox is None:
            return
        try:
            client.outbox.put_nowait(obj)
        except asyncio.QueueFull:
            self._count("outbox_full")

    async def _sender(self, ws, client: ClientState) -> None:
        """Sends queued messages, the status every status_interval_s and clock pings."""
        cfg = self.config
        ping_ids = itertools.count(1)
        next_status = next_ping = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_ping:
                pid = next(ping_ids)
                s = server_ms()
                client.pings[pid] = s
                if len(client.pings) > PING_SAMPLES:
                    client.pings.pop(next(iter(client.pings)))
                await ws.send(dumps({"type": "ping", "id": pid, "s": s}))
                next_ping = now + cfg.ping_interval_s
            if now >= next_status:
                await ws.send(dumps(self._status_for(client)))
                next_status = now + cfg.status_interval_s
            timeout = max(0.0, min(next_status, next_ping) - time.monotonic())
            try:
                item = await asyncio.wait_for(client.outbox.get(), timeout)
            except TimeoutError:
                continue
            if isinstance(item, tuple) and item[0] == "close":
                await ws.close(item[1], item[2])
                return
            await ws.send(dumps(item))

    def _status_for(self, client: ClientState) -> dict:
        try:
            st = dict(self.status())
        except Exception:
            _log.exception("WebXR status callback failed")
            st = {}
        off = client.clock_offset_ms()
        st.update(
            type="status",
            connected=True,
            client=client.id,
            rtt_ms=_round(client.rtt_ms()),
            clock_offset_ms=_round(off),
            server_ms=server_ms(),
        )
        return st

    # ------------------------------------------------------------------ thread-safe sends
    def send(self, obj: dict) -> bool:
        """Queue ``obj`` for the driving client (from any thread); False if none."""
        client, loop = self._active, self._loop
        if client is None or loop is None or client.closed:
            return False
        try:
            loop.call_soon_threadsafe(self._queue, client, obj)
        except RuntimeError:
            return False
        return True

    def counts(self) -> dict[str, int]:
        with self._counter_lock:
            return dict(self.counters)


def _round(v: float | None, nd: int = 2) -> float | None:
    return None if v is None else round(v, nd)
