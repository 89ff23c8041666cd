"""Settings of the WebXR input: where it listens, its security limits, buffering and feedback."""

from __future__ import annotations

import ipaddress
import math
import numbers
from dataclasses import dataclass
from pathlib import Path

DEFAULT_PORT = 8443
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host.lower() in LOOPBACK_NAMES or host.lower().endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _number(name: str, value: object, *, minimum: float, strict: bool, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"WebXRConfig.{name} must be a finite number, got {value!r}")
    v = float(value)
    if (strict and not v > minimum) or (not strict and not v >= minimum):
        raise ValueError(
            f"WebXRConfig.{name} must be {'>' if strict else '≥'} {minimum}, got {v!r}"
        )
    return v


def _integer(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ValueError(f"WebXRConfig.{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


@dataclass(frozen=True)
class WebXRConfig:
    """How ``record-session --input webxr`` serves the page and treats what comes back.

    Network: ``host`` to bind (``127.0.0.1`` default; ``0.0.0.0`` or a LAN address serves the
    LAN and then requires a token), ``port`` (0: any free port). TLS: the user's own ``cert`` and
    ``key`` (PEM files, both or neither), else a self-signed pair made once in ``cert_dir``
    (default ``$XDG_CONFIG_HOME/g1-teleop/webxr``). ``token``: the URL secret; None makes a random
    one when required. ``require_token``: None means "when not on loopback".

    Limits: messages over ``max_message_bytes`` B, or beyond ``max_rate_hz`` msg/s (token bucket
    with ``rate_burst`` messages of slack), are dropped and counted.

    Timing (s): ``jitter_delay_s`` playout delay of the jitter buffer (0: deliver on receipt);
    ``buffer_frames`` frames it holds at most (oldest dropped, counted); after ``lost_after_s``
    without a frame the loop gets a tracking-lost frame (the clutch lets go; shorter hiccups
    are the safety layer's: its stale-input watchdog holds the arms after 0.1 s);
    ``ping_interval_s`` between clock/round-trip probes; ``status_interval_s`` between status
    messages to the page; ``log_interval_s`` between latency lines in the recording.

    Feedback: a warning pulse when an engaged hand is more than ``unreachable_m`` m from its
    target for over ``unreachable_s`` s (or clamped by the workspace, or held by safety), at
    most every ``haptic_repeat_s`` s per hand. ``emulated_is_lost``: treat a dead-reckoned
    (``emulatedPosition``) controller as untracked. ``wait_for_start``: each episode waits for
    the operator to press A (``start_timeout_s`` s at most; None: no limit).
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    cert: Path | None = None
    key: Path | None = None
    cert_dir: Path | None = None
    token: str | None = None
    require_token: bool | None = None
    max_message_bytes: int = 4096
    max_rate_hz: float = 200.0
    rate_burst: int = 50
    jitter_delay_s: float = 0.01
    buffer_frames: int = 512
    lost_after_s: float = 0.5
    ping_interval_s: float = 0.5
    status_interval_s: float = 0.1
    log_interval_s: float = 1.0
    unreachable_m: float = 0.05
    unreachable_s: float = 0.3
    haptic_repeat_s: float = 0.5
    emulated_is_lost: bool = True
    wait_for_start: bool = True
    start_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"WebXRConfig.host must be a host name or address, got {self.host!r}")
        object.__setattr__(self, "port", _integer("port", self.port, 0, 65535))
        for name in ("cert", "key", "cert_dir"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, Path(v).expanduser())
        if (self.cert is None) != (self.key is None):
            raise ValueError(
                "WebXRConfig.cert and WebXRConfig.key go together: give both PEM files (your "
                f"own certificate and its private key) or neither, got cert={self.cert!r}, "
                f"key={self.key!r}"
            )
        if self.token is not None:
            if not isinstance(self.token, str) or len(self.token) < 16:
                raise ValueError(
                    "WebXRConfig.token must be a string of at least 16 characters, got "
                    f"{'a shorter one' if isinstance(self.token, str) else repr(self.token)}"
                )
            if not all(c.isalnum() or c in "-_" for c in self.token):
                raise ValueError("WebXRConfig.token may only use letters, digits, '-' and '_'")
        if self.require_token is not None and not isinstance(self.require_token, bool):
            raise ValueError(
                f"WebXRConfig.require_token must be True, False or None, got {self.require_token!r}"
            )
        object.__setattr__(
            self,
            "max_message_bytes",
            _integer("max_message_bytes", self.max_message_bytes, 64, 1 << 20),
        )
        object.__setattr__(self, "rate_burst", _integer("rate_burst", self.rate_burst, 1, 10_000))
        object.__setattr__(
            self, "buffer_frames", _integer("buffer_frames", self.buffer_frames, 1, 1 << 20)
        )
        for name, minimum, strict in (
            ("max_rate_hz", 0.0, True),
            ("jitter_delay_s", 0.0, False),
            ("lost_after_s", 0.0, True),
            ("ping_interval_s", 0.0, True),
            ("status_interval_s", 0.0, True),
            ("log_interval_s", 0.0, True),
            ("unreachable_m", 0.0, True),
            ("unreachable_s", 0.0, False),
            ("haptic_repeat_s", 0.0, False),
        ):
            object.__setattr__(
                self, name, _number(name, getattr(self, name), minimum=minimum, strict=strict)
            )
        object.__setattr__(
            self,
            "start_timeout_s",
            _number(
                "start_timeout_s", self.start_timeout_s, minimum=0.0, strict=True, allow_none=True
            ),
        )
        if self.jitter_delay_s > 0.5:
            raise ValueError(
                f"WebXRConfig.jitter_delay_s must be ≤ 0.5 s (it adds to every frame's latency), "
                f"got {self.jitter_delay_s!r}"
            )
        for name in ("emulated_is_lost", "wait_for_start"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"WebXRConfig.{name} must be True or False, got {getattr(self, name)!r}"
                )

    @property
    def loopback(self) -> bool:
        """Whether the server listens on loopback only."""
        return is_loopback(self.host)

    @property
    def token_required(self) -> bool:
        """Whether page and socket URLs must carry the token."""
        return (not self.loopback) if self.require_token is None else self.require_token
