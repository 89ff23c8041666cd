"""A small Python client of the page's protocol, for tests, the benchmark and debugging without a
browser: it sends frames like the page does and answers the server's clock pings."""

from __future__ import annotations

import json
import ssl
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from urllib.parse import urlsplit


def hand(
    p: Sequence[float] | None = (0.2, 1.1, -0.35),
    q: Sequence[float] | None = (0.0, 0.0, 0.0, 1.0),
    grip: float = 0.0,
    trigger: float = 0.0,
    buttons: Sequence[str] = (),
    tracked: bool = True,
    emulated: bool = False,
) -> dict:
    """One hand of a ``frame`` message: ``p`` m (WebXR, y up), ``q`` xyzw."""
    return {
        "p": None if p is None else list(p),
        "q": None if q is None else list(q),
        "grip": grip,
        "trigger": trigger,
        "buttons": list(buttons),
        "tracked": tracked,
        "emulated": emulated,
    }


def frame(seq: int, t_ms: float, left: dict, right: dict) -> str:
    """A ``frame`` message as JSON text."""
    return json.dumps({"type": "frame", "seq": seq, "t": t_ms, "left": left, "right": right})


class PageClient:
    """Connects to ``base_url`` (the page URL the server printed, ``https://host:port/prefix/``)
    trusting the certificate in ``cafile``. A thread receives: it answers pings and keeps the
    statuses and haptic requests (``statuses``, ``haptics``)."""

    def __init__(
        self,
        base_url: str,
        cafile: Path | str,
        origin: str | None = None,
        path: str = "ws",
        answer_pings: bool = True,
    ) -> None:
        parts = urlsplit(base_url)
        self.url = f"wss://{parts.netloc}{parts.path.rstrip('/')}/{path}"
        self.origin = origin if origin is not None else f"https://{parts.netloc}"
        self.ctx = ssl.create_default_context(cafile=str(cafile))
        self.answer_pings = answer_pings
        self.statuses: list[dict] = []
        self.haptics: list[dict] = []
        self.pongs: list[dict] = []
        self.close_code: int | None = None
        self.close_reason: str = ""
        self.ws = None
        self._thread: threading.Thread | None = None
        self.seq = 0

    def connect(self, timeout: float = 20.0) -> PageClient:
        from websockets.sync.client import connect

        self._cm = connect(
            self.url,
            ssl=self.ctx,
            origin=self.origin,
            open_timeout=timeout,
            compression=None,
            max_size=None,
            proxy=None,  # localhost only, never through a proxy from the environment
        )
        self.ws = self._cm.__enter__()  # a context manager from websockets 17.1 on
        self._thread = threading.Thread(target=self._receive, daemon=True, name="page-client")
        self._thread.start()
        return self

    def _receive(self) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for text in self.ws:
                msg = json.loads(text)
                kind = msg.get("type")
                if kind == "ping" and self.answer_pings:
                    c = time.monotonic() * 1000.0
                    self.send_raw(
                        json.dumps({"type": "pong", "id": msg["id"], "s": msg["s"], "c": c})
                    )
                elif kind == "status":
                    self.statuses.append(msg)
                elif kind == "haptic":
                    self.haptics.append(msg)
                elif kind == "pong":
                    self.pongs.append(msg)
        except ConnectionClosed:
            pass
        finally:
            self.close_code = self.ws.close_code
            self.close_reason = self.ws.close_reason or ""

    def send_raw(self, data: str | bytes) -> bool:
        """Send one message as is; False when the connection is closed."""
        from websockets.exceptions import ConnectionClosed

        try:
            self.ws.send(data)
            return True
        except ConnectionClosed:
            return False

    def send_frame(self, left: dict, right: dict, t_ms: float | None = None) -> bool:
        """Send a frame with the next seq and ``t_ms`` (default: now on the monotonic clock)."""
        t = time.monotonic() * 1000.0 if t_ms is None else t_ms
        ok = self.send_raw(frame(self.seq, t, left, right))
        self.seq += 1
        return ok

    def wait_closed(self, timeout: float = 5.0) -> int | None:
        """Wait for the server to close the connection; its close code (None: still open)."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.close_code

    def close(self) -> None:
        if self.ws is not None:
            self._cm.__exit__(None, None, None)
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> PageClient:
        return self if self.ws is not None else self.connect()

    def __exit__(self, *exc) -> None:
        self.close()
