"""``WebXRInput``: the teleop loop's input source for a headset (or the page's virtual controller).

Frames arrive on the server thread, are validated (:mod:`recorders.webxr.protocol`), mapped
onto one session-wide timeline and queued in a :class:`~recorders.webxr.jitter.JitterBuffer`;
:meth:`WebXRInput.poll` hands the loop the frames released by now, oldest first. Everything
safety-related stays in the loop (the clutch, :class:`teleop_data.safety.SafetyLayer`'s
stale-input watchdog and pose-jump gates); this source only makes sure the loop *sees* a loss:

- A disconnect, or no frame for ``lost_after_s``, is delivered as one frame with both
  controllers untracked, which makes the clutch let go (and lock out until grip is released).
  Its device time repeats the last frame's, so the watchdog still counts from the last real one.
- Device time is the page's XRFrame time in s; ``seq`` the page's counter. On a new connection
  (a reloaded page starts its clock again) both are shifted so they keep increasing over the
  session, which the safety layer's time check requires.

The loop is paced by the wall clock for this input (``record-session`` does that for every
human input), and the jitter buffer works on the server's monotonic clock.

Feedback (:meth:`on_tick`, called after each control tick): a haptic pulse on clutch engage,
a warning pulse while a target is unreachable, the page's status (episode, clutch, holds,
latency), and once per ``log_interval_s`` a ``webxr_latency {json}`` line for the recording.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorders.webxr.certs import CertificateInfo, ensure_certificate
from recorders.webxr.config import WebXRConfig
from recorders.webxr.jitter import JitterBuffer
from recorders.webxr.protocol import DROP_REASONS, FrameMessage
from recorders.webxr.server import ClientState, WebXRServer
from teleop_data.safety import ARM_NAMES
from teleop_data.vr_input import ControllerFrame, HandInput

_log = logging.getLogger(__name__)

LATENCY_LOG_PREFIX = "webxr_latency "
"""Latency lines in the recording's ``/log`` start with this, then a JSON object."""
WORKSPACE_CLAMP = "position clamped to workspace"
"""The safety layer's reason text for a workspace clamp (``"<arm>: position clamped ..."``)."""
HAPTIC_ENGAGE = (0.6, 40)
HAPTIC_WARN = (1.0, 120)


def _untracked() -> HandInput:
    nan3, nan4 = np.full(3, np.nan), np.full(4, np.nan)
    return HandInput.trusted(nan3, nan4, 0.0, 0.0, frozenset(), tracked=False)


def percentiles(samples, qs=(50, 99)) -> dict[str, float] | None:
    """{"median", "p99", "n"} of ``samples`` (None when empty), rounded to 0.01."""
    if not samples:
        return None
    a = np.asarray(samples, dtype=float)
    p50, p99 = np.percentile(a, qs)
    return {"median": round(float(p50), 3), "p99": round(float(p99), 3), "n": int(a.size)}


class StoppedWaiting(KeyboardInterrupt):
    """SIGINT/SIGTERM while waiting for the operator's first A press; ``signal_name`` says
    which, so the exit status is right even if the session had not noted it yet."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@dataclass
class _Episode:
    index: int = 0
    state: str = "idle"  # idle | waiting | running | ended | finished
    t: float = 0.0
    outcome: str | None = None
    marked: str | None = None
    success: bool = False
    engaged: list[bool] = field(default_factory=lambda: [False, False])
    held: list[bool] = field(default_factory=lambda: [False, False])


class WebXRInput:
    """Input source for ``record-session --input webxr`` (see module doc).

    ``message`` prints operator-facing lines (default: stderr); ``clock`` is the monotonic clock
    in s (tests may replace it). Use as a context manager or call :meth:`close`.
    """

    name = "webxr"

    def __init__(
        self,
        config: WebXRConfig | None = None,
        message: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or WebXRConfig()
        self._message = message or (lambda s: print(s, file=sys.stderr, flush=True))
        self._clock = clock
        self.buffer: JitterBuffer[ControllerFrame] = JitterBuffer(
            self.config.jitter_delay_s, self.config.buffer_frames
        )
        self.server: WebXRServer | None = None
        self.certificate: CertificateInfo | None = None
        self._lock = threading.Lock()
        # timeline (server thread writes, under _lock)
        self._conn: int | None = None
        self._seq_shift = 0
        self._t_shift = 0.0
        self._last_seq_out = -1
        self._last_t_out = -math.inf
        self._receipts: dict[int, tuple[float, float | None]] = {}  # seq → (receipt, latency ms)
        self._receipt_order: deque[int] = deque()
        self._last_receipt: float | None = None
        self._a_down = False
        self._start_armed = False
        self._start = threading.Event()
        self._disconnected_since_frame = False
        # loop side
        self._lost_sent = True  # nothing to let go of before the first frame
        self._last_delivered: ControllerFrame | None = None
        self.episode = _Episode()
        self._prev_engaged = [False, False]
        self._far_s = [0.0, 0.0]
        self._last_warn = [-math.inf, -math.inf]
        self._last_tick_t: float | None = None
        self._window_latency: list[float] = []
        self._window_rtc: list[float] = []
        self._shown: tuple[float | None, float | None] = (None, None)  # last medians shown
        self._next_log = 0.0
        self.haptics_sent: deque[tuple[str, str]] = deque(maxlen=1000)  # (hand, reason)
        self._client_seen: tuple[int, str] | None = None  # (id, mode) last logged
        self.frames_delivered = 0
        self.lost_frames = 0
        self.timeline_dropped = 0  # frames the session timeline refused (see _on_frame)

    # ------------------------------------------------------------------ lifetime
    def start(self) -> list[str]:
        """Make or load the certificate, start serving, print the URLs; returns them."""
        if self.server is not None and self.server.running:
            return self.server.urls()
        cfg = self.config
        self.certificate = ensure_certificate(cfg.host, cfg.cert, cfg.key, cfg.cert_dir)
        self.server = WebXRServer(
            cfg,
            self.certificate,
            on_frame=self._on_frame,
            on_connect=self._on_connect,
            on_disconnect=self._on_disconnect,
            status=self.status,
        )
        self.server.start()
        urls = self.server.urls()
        cert = self.certificate
        made = "made a new self-signed certificate" if cert.created else "certificate"
        self._message(
            f"webxr: serving {'the LAN' if not cfg.loopback else 'localhost only'}; open "
            + " or ".join(urls)
            + f" in the headset's browser\nwebxr: {made} {cert.cert} (SHA-256 {cert.fingerprint})"
            + ("; accept it once in the browser" if cert.self_signed else "")
        )
        return urls

    def describe(self) -> dict:
        """The settings for the recording's metadata (paths as text; never the token)."""
        out = {}
        for f in dataclasses.fields(self.config):
            v = getattr(self.config, f.name)
            out[f.name] = str(v) if isinstance(v, Path) else v
        out["token"] = "<required, not recorded>" if self.config.token_required else None
        out["token_required"] = self.config.token_required
        out["protocol"] = "see recorders/webxr/protocol.py"
        return out

    @property
    def urls(self) -> list[str]:
        return self.server.urls() if self.server is not None else []

    def close(self) -> None:
        """Tell the page the session is over and stop the server."""
        self.episode.state = "finished"
        if self.server is not None:
            self.server.send(self.status())
            time.sleep(0.05)  # let the last status go out
            self.server.close()

    def __enter__(self) -> WebXRInput:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self.server is not None and self.server.active is not None

    # ------------------------------------------------------------------ server thread
    def _on_connect(self, client: ClientState) -> None:
        _log.info("webxr: client %d connected from %s", client.id, client.remote)

    def _on_disconnect(self, client: ClientState) -> None:
        with self._lock:
            if self._conn == client.id:
                self._disconnected_since_frame = True
        _log.info("webxr: client %d disconnected", client.id)

    def _on_frame(
        self, client: ClientState, msg: FrameMessage, receipt: float, latency_ms: float | None
    ) -> None:
        t_s = msg.t_ms / 1000.0
        lost: ControllerFrame | None = None
        with self._lock:
            if client.id != self._conn:  # a new page clock: keep the timeline increasing
                if self._conn is not None:
                    # Another client drove until now: the clutch lets go before this one's
                    # first frame (its reference space and poses are unrelated to the last).
                    self._last_seq_out += 1
                    lost = ControllerFrame(
                        _untracked(), _untracked(), self._last_t_out, self._last_seq_out
                    )
                self._conn = client.id
                # The connection's first frame follows the last one out (its seq may start
                # anywhere below 2^53: the recorded seq stays small and exact as a float64).
                self._seq_shift = self._last_seq_out + 1 - msg.seq
                self._t_shift = max(0.0, self._last_t_out + 1e-6 - t_s)
                self.buffer.new_clock()
            seq = msg.seq + self._seq_shift
            dev_t = t_s + self._t_shift
            if seq <= self._last_seq_out or dev_t <= self._last_t_out:
                # Cannot happen for one connection (the server checks); counted if it does.
                self.timeline_dropped += 1
                return
            self._last_seq_out, self._last_t_out = seq, dev_t
            self._last_receipt = receipt
            self._disconnected_since_frame = False
            self._receipts[seq] = (receipt, latency_ms)
            self._receipt_order.append(seq)
            while len(self._receipt_order) > 4 * self.config.buffer_frames:
                self._receipts.pop(self._receipt_order.popleft(), None)
            a_down = "A" in msg.right.buttons
            if a_down and not self._a_down and self._start_armed:
                self._start.set()
            self._a_down = a_down
        if lost is not None:
            self.buffer.push(lost, receipt, lost.device_time)
            self.buffer.new_clock()  # the lost frame's old device time must not set the base
            self.lost_frames += 1
        frame = ControllerFrame(msg.left, msg.right, dev_t, seq)
        self.buffer.push(frame, receipt, dev_t)

    # ------------------------------------------------------------------ InputSource
    def reset(self, scene, rng: np.random.Generator) -> None:
        """Start an episode: serve (first time), wait for the operator's A press if
        ``wait_for_start``, drop the frames that came before, and clear the feedback state."""
        self.start()
        ep = self.episode
        self.episode = _Episode(index=ep.index + (1 if ep.state != "idle" else 0))
        self.episode.state = "waiting"
        if self.config.wait_for_start:
            self._wait_for_start()
        self.buffer.clear()
        with self._lock:
            self._receipts.clear()
            self._receipt_order.clear()
        self._lost_sent = True  # no frame delivered in this episode yet
        self._last_delivered = None
        self._prev_engaged = [False, False]
        self._far_s = [0.0, 0.0]
        self._last_tick_t = None
        self._window_latency.clear()
        self._window_rtc.clear()
        self._next_log = self._clock() + self.config.log_interval_s
        self.episode.state = "running"

    def _wait_for_start(self) -> None:
        cfg = self.config
        with self._lock:
            self._start.clear()
            self._start_armed = True
        # Interruptible before the prompt: a stop sent as soon as it is read must end the wait.
        restore = self._interruptible()
        self._message(
            f"webxr: episode {self.episode.index + 1}: press A on the right controller to start"
            + ("" if self.connected else " (waiting for the page: " + " or ".join(self.urls) + ")")
        )
        deadline = None if cfg.start_timeout_s is None else self._clock() + cfg.start_timeout_s
        try:
            while not self._start.wait(0.05):
                if deadline is not None and self._clock() > deadline:
                    raise TimeoutError(
                        f"webxr: nobody pressed A within {cfg.start_timeout_s:g} s to start the "
                        "episode; open the page on the headset (see the URL above) and press A"
                    )
        except KeyboardInterrupt:
            self._message("webxr: stopped while waiting for the operator; this episode never began")
            raise
        finally:
            restore()
            with self._lock:
                self._start_armed = False

    def _interruptible(self) -> Callable[[], None]:
        """While waiting for the operator, SIGINT/SIGTERM (after the session's own handler has
        noted them) stop the wait with KeyboardInterrupt: no episode file is open yet."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {}

        def handler(signum, frame) -> None:
            prev = old.get(signum)
            if callable(prev):
                prev(signum, frame)
            raise StoppedWaiting(signal.Signals(signum).name)

        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, handler)

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)

        return restore

    def poll(self, t: float, scene) -> list[ControllerFrame]:
        """Frames released by the jitter buffer by now (wall clock), oldest first; plus one
        tracking-lost frame after a disconnect or a gap of ``lost_after_s``."""
        now = self._clock()
        frames = [b.item for b in self.buffer.pop_ready(now)]
        if frames:
            self._last_delivered = frames[-1]
            self._lost_sent = False
            self.frames_delivered += len(frames)
        elif not self._lost_sent and len(self.buffer) == 0:
            with self._lock:
                gap = (
                    self._last_receipt is None
                    or now - self._last_receipt > self.config.lost_after_s
                )
                lost = self._disconnected_since_frame or gap
                if lost:
                    seq = self._last_seq_out + 1
                    self._last_seq_out = seq
                    self._seq_shift += 1  # the page's next frame must come after this one
            if lost:
                last = self._last_delivered
                t_dev = last.device_time if last is not None else 0.0
                frames = [ControllerFrame(_untracked(), _untracked(), t_dev, seq)]
                self._lost_sent = True
                self.lost_frames += 1
        return frames

    # ------------------------------------------------------------------ feedback
    def on_tick(self, rec) -> list[tuple[str, str]]:
        """Feedback after one control tick (a :class:`~teleop_data.loop.TickRecord`): haptics,
        the page's status, latency bookkeeping. Returns (level, text) lines for the recording's
        log (a latency line about once per ``log_interval_s``)."""
        cfg = self.config
        now = self._clock()
        ep = self.episode
        ep.t = float(rec.t)
        engaged = [bool(rec.engaged[0]), bool(rec.engaged[1])]
        held = [bool(rec.held[0]), bool(rec.held[1])]
        ep.engaged, ep.held = engaged, held
        ep.success = bool(rec.success)
        ended_now = False
        for e in rec.events:
            if e in ("save", "discard") and ep.outcome is None:
                ep.outcome = e
                ep.state = "ended"
                ended_now = True  # the episode's last word on latency and drops, below
            elif e in ("mark_success", "mark_fail"):
                ep.marked = e.removeprefix("mark_")
        dt = 0.0 if self._last_tick_t is None else max(0.0, ep.t - self._last_tick_t)
        self._last_tick_t = ep.t
        for k, hand in enumerate(ARM_NAMES):
            if engaged[k] and not self._prev_engaged[k]:
                self._haptic(hand, "engage", *HAPTIC_ENGAGE)
                self._far_s[k] = 0.0
            self._prev_engaged[k] = engaged[k]
            if not engaged[k]:
                self._far_s[k] = 0.0
                continue
            dist = float(
                np.linalg.norm(np.asarray(rec.target_pos[k]) - np.asarray(rec.hand_pos[k]))
            )
            self._far_s[k] = self._far_s[k] + dt if dist > cfg.unreachable_m else 0.0
            clamped = any(r.startswith(f"{hand}: {WORKSPACE_CLAMP}") for r in rec.reasons)
            why = (
                "unreachable"
                if self._far_s[k] > cfg.unreachable_s
                else "workspace"
                if clamped
                else "hold"
                if held[k]
                else None
            )
            if why is not None and now - self._last_warn[k] >= cfg.haptic_repeat_s:
                self._last_warn[k] = now
                self._haptic(hand, why, *HAPTIC_WARN)
        if rec.frames:
            with self._lock:
                got = self._receipts.get(rec.frames[-1].seq)
            if got is not None:
                receipt, latency = got
                self._window_rtc.append((now - receipt) * 1000.0)
                if latency is not None:
                    self._window_latency.append(latency)
        lines: list[tuple[str, str]] = []
        active = self.server.active if self.server is not None else None
        seen = None if active is None else (active.id, active.mode)
        if seen != self._client_seen:  # provenance: which client (headset or virtual) drove
            if active is None:
                lines.append(("warning", "webxr: no client connected"))
            else:
                lines.append(
                    (
                        "info",
                        f"webxr: client {active.id} driving ({active.mode or 'unknown mode'}; "
                        f"{active.agent[:120] or 'no user agent'})",
                    )
                )
            self._client_seen = seen
        if now >= self._next_log or ended_now:
            self._next_log = now + cfg.log_interval_s
            lines.append(("info", LATENCY_LOG_PREFIX + json.dumps(self.latency_summary(True))))
        return lines

    def _haptic(self, hand: str, reason: str, intensity: float, duration_ms: int) -> None:
        self.haptics_sent.append((hand, reason))
        if self.server is not None:
            self.server.send(
                {
                    "type": "haptic",
                    "hand": hand,
                    "intensity": intensity,
                    "duration_ms": duration_ms,
                    "reason": reason,
                }
            )

    def latency_summary(self, clear: bool = False) -> dict:
        """Latency since the last summary (ms): frame time → receipt (server clock, via the
        ping clock offset), receipt → end of the control tick that used the frame, ping round
        trip; plus the drop counters."""
        server = self.server
        rtts = list(server.rtt_samples) if server is not None else []
        if server is not None and clear:
            server.rtt_samples.clear()
        active = server.active if server is not None else None
        out = {
            "frames": len(self._window_rtc),
            "frame_to_receipt_ms": percentiles(self._window_latency),
            "receipt_to_tick_end_ms": percentiles(self._window_rtc),
            "rtt_ms": percentiles(rtts),
            "clock_offset_ms": None
            if active is None or active.clock_offset_ms() is None
            else round(active.clock_offset_ms(), 3),
            "jitter_delay_ms": round(self.config.jitter_delay_s * 1000.0, 3),
            "connected": active is not None,
            "client_mode": None if active is None else active.mode,
            "counts": self.counts(),
        }
        if clear:
            self._window_latency = []
            self._window_rtc = []
        return out

    def counts(self) -> dict[str, int]:
        """Server counters (messages, frames, connections, rejections, ``dropped.<reason>``),
        plus buffer overflows and tracking-lost frames."""
        c = self.server.counts() if self.server is not None else {}
        if self.buffer.overflowed:
            c["dropped.buffer_full"] = self.buffer.overflowed
        c["lost_frames"] = self.lost_frames
        if self.timeline_dropped:
            c["dropped.out_of_order"] = c.get("dropped.out_of_order", 0) + self.timeline_dropped
        return c

    def dropped(self) -> int:
        """Messages dropped so far, all reasons."""
        c = self.counts()
        return sum(c.get(f"dropped.{r}", 0) for r in DROP_REASONS)

    def status(self) -> dict:
        """What the page shows (called on the server thread)."""
        ep = self.episode
        lat = self._window_latency[-50:]
        rtc = self._window_rtc[-50:]
        # Right after a latency line the windows are empty: keep showing the last figures.
        shown = (
            self._shown[0] if not lat else round(float(np.median(lat)), 2),
            self._shown[1] if not rtc else round(float(np.median(rtc)), 2),
        )
        self._shown = shown
        return {
            "type": "status",
            "episode": {
                "index": ep.index + 1,
                "state": ep.state,
                "t": round(ep.t, 2),
                "outcome": ep.outcome,
                "marked": ep.marked,
                "success": ep.success,
            },
            "engaged": list(ep.engaged),
            "held": list(ep.held),
            "frame_to_receipt_ms": shown[0],
            "receipt_to_tick_end_ms": shown[1],
            "dropped": self.dropped(),
        }
