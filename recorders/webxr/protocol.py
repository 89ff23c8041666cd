"""The page ↔ server messages (JSON text over the secure WebSocket), and their strict validation.

Page → server:

- ``frame`` (every XR frame, or ~72 Hz from the virtual controller)::

    {"type": "frame", "seq": 17, "t": 12345.6,
     "left":  {"p": [x, y, z], "q": [x, y, z, w], "grip": 0.0, "trigger": 0.0,
               "buttons": ["X"], "tracked": true, "emulated": false},
     "right": {...}}

  ``t`` ms is the XRFrame time (the page's ``performance.now()`` clock), ``seq`` the page's
  frame counter; ``p`` m and ``q`` (xyzw, as WebXR's DOMPointReadOnly) are the grip-space pose in
  the ``local-floor`` reference space (y up), ``null`` when the controller has no pose. ``grip``
  and ``trigger`` are in [0, 1]; ``buttons`` names the pressed ones (left X/Y/thumbstick, right
  A/B/thumbstick); ``emulated`` is WebXR's ``emulatedPosition``.
- ``ping`` ``{"type": "ping", "id": n, "c": ms}``: the server echoes it as ``pong`` (the page's
  round trip). ``pong`` ``{"type": "pong", "id": n, "s": ms, "c": ms}``: the page's immediate
  answer to a server ``ping`` (the server's round trip and the clock offset).
- ``hello`` ``{"type": "hello", "mode": "immersive-vr" | "virtual" | ..., "agent": "..."}``.

Server → page: ``pong``, ``ping`` ``{"type": "ping", "id": n, "s": ms}``, ``status`` (connection,
latency, episode, clutch), ``haptic`` ``{"type": "haptic", "hand": "left", "intensity": 0.8,
"duration_ms": 60, "reason": "engage"}``.

Anything else (bad JSON, a wrong schema, wrong types, NaN or infinite numbers, unknown buttons, a
non-unit quaternion) raises :class:`Malformed` with a short reason, which the server counts.
Orientation is converted from WebXR's xyzw to wxyz here, the one boundary; positions stay in
the WebXR convention (the clutch turns them z-up).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from teleop_data.vr_input import LEFT_BUTTONS, RIGHT_BUTTONS, HandInput

MAX_POSITION_M = 100.0
"""Larger controller coordinates are nonsense from any reference space: rejected."""
QUAT_NORM_TOL = 1e-2
"""A quaternion whose norm is further from 1 is rejected (float32 poses are well inside)."""
MAX_SEQ = 2**53
MAX_PAGE_CLOCK_MS = 1e11
"""A page clock (``performance.now()``, ms since the page loaded) beyond ~3 years is not one:
a connection's first frame with a later ``t`` is dropped (``time_range``)."""
MAX_TIME_LEAD_MS = 2000.0
"""How far a frame's ``t`` may run ahead of the server's receipt clock, ms: mapped through the
ping clock offset when one is known, else relative to the connection's first frame. Transit
only makes a frame late, never early, so this covers clock jitter and drift, not the network."""
MAX_SEQ_GAP = 1000
MAX_FRAME_HZ = 1000.0
"""``seq`` may run ahead of the connection's first frame by at most MAX_SEQ_GAP plus
MAX_FRAME_HZ frames a second of receipt time (dropped frames leave gaps; 2^53 − 1 does not)."""

DROP_REASONS: tuple[str, ...] = (
    "oversized",  # over max_message_bytes
    "rate",  # beyond the rate limit
    "binary",  # a binary WebSocket message
    "bad_json",
    "nonfinite",  # NaN or ±inf anywhere
    "schema",  # wrong keys, types or ranges
    "bad_quaternion",
    "unknown_type",
    "out_of_order",  # seq or frame time not increasing within a connection
    "time_range",  # frame time ahead of the receipt clock (or an absurd first one)
    "seq_range",  # seq ahead of what the connection can have sent
    "buffer_full",  # the jitter buffer overflowed (oldest frame dropped)
)
"""Why a message was dropped; each is counted."""

HAND_KEYS = frozenset({"p", "q", "grip", "trigger", "buttons", "tracked", "emulated"})
FRAME_KEYS = frozenset({"type", "seq", "t", "left", "right"})


class Malformed(ValueError):
    """A message that is dropped; ``reason`` is one of :data:`DROP_REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True, slots=True)
class FrameMessage:
    """A validated ``frame``: ``seq``, ``t_ms`` (page clock), both hands in WebXR convention."""

    seq: int
    t_ms: float
    left: HandInput
    right: HandInput


@dataclass(frozen=True, slots=True)
class PingMessage:
    """The page's round-trip probe: echo ``id`` and ``c`` back."""

    id: int
    c: float


@dataclass(frozen=True, slots=True)
class PongMessage:
    """The page's answer to the server's ping ``id`` sent at server ms ``s``; ``c`` page ms."""

    id: int
    s: float
    c: float


@dataclass(frozen=True, slots=True)
class HelloMessage:
    """What the page runs: ``mode`` and the browser's ``agent`` string (both trimmed)."""

    mode: str
    agent: str


Message = FrameMessage | PingMessage | PongMessage | HelloMessage


def _reject_constant(name: str) -> float:
    raise Malformed("nonfinite", f"JSON constant {name}")


def _finite(obj: dict, key: str, where: str) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise Malformed("schema", f"{where}.{key} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):  # 1e999 parses as inf
        raise Malformed("nonfinite", f"{where}.{key} is {f}")
    return f


def _integer(obj: dict, key: str, where: str) -> int:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < MAX_SEQ:
        raise Malformed("schema", f"{where}.{key} must be an integer in [0, 2^53), got {v!r:.40}")
    return v


def _vector(v: object, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise Malformed("schema", f"{where} must be a list of {n} numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise Malformed("schema", f"{where} must hold numbers, got {type(x).__name__}")
        f = float(x)
        if not math.isfinite(f):
            raise Malformed("nonfinite", f"{where} holds {f}")
        out.append(f)
    return out


def parse_hand(obj: object, side: str, emulated_is_lost: bool = True) -> HandInput:
    """One hand of a frame (``side`` "left" or "right") as a :class:`HandInput`."""
    if not isinstance(obj, dict):
        raise Malformed("schema", f"{side} must be an object")
    keys = obj.keys()
    if keys != HAND_KEYS:
        missing, extra = sorted(HAND_KEYS - keys), sorted(keys - HAND_KEYS)
        raise Malformed("schema", f"{side}: missing {missing}, unexpected {str(extra)[:60]}")
    tracked, emulated = obj["tracked"], obj["emulated"]
    if not isinstance(tracked, bool) or not isinstance(emulated, bool):
        raise Malformed("schema", f"{side}.tracked and {side}.emulated must be true/false")
    grip = _finite(obj, "grip", side)
    trigger = _finite(obj, "trigger", side)
    if not (0.0 <= grip <= 1.0 and 0.0 <= trigger <= 1.0):
        raise Malformed("schema", f"{side}.grip/trigger must be in [0, 1]")
    buttons = obj["buttons"]
    allowed = LEFT_BUTTONS if side == "left" else RIGHT_BUTTONS
    if not isinstance(buttons, list) or len(buttons) > 8:
        raise Malformed("schema", f"{side}.buttons must be a list of at most 8 names")
    for b in buttons:
        if not isinstance(b, str) or b not in allowed:
            raise Malformed("schema", f"{side}.buttons: {b!r:.20} is not one of {sorted(allowed)}")
    p, q = obj["p"], obj["q"]
    if p is None or q is None:
        if tracked:
            raise Malformed("schema", f"{side}: a tracked hand needs both p and q")
        pos, quat_wxyz = [math.nan] * 3, [math.nan] * 4
    else:
        pos = _vector(p, 3, f"{side}.p")
        x, y, z, w = _vector(q, 4, f"{side}.q")
        if max(abs(c) for c in pos) > MAX_POSITION_M:
            raise Malformed("schema", f"{side}.p is more than {MAX_POSITION_M:g} m out")
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not abs(n - 1.0) <= QUAT_NORM_TOL:
            raise Malformed("bad_quaternion", f"{side}.q has norm {n:.4g}")
        quat_wxyz = [w / n, x / n, y / n, z / n]  # WebXR xyzw → MuJoCo wxyz, here only
    usable = tracked and not (emulated and emulated_is_lost)
    return HandInput.trusted(
        np.array(pos),
        np.array(quat_wxyz),
        grip,
        trigger,
        frozenset(buttons),
        tracked=usable,
        emulated_position=emulated,
    )


def parse_message(data: str | bytes, emulated_is_lost: bool = True) -> Message:
    """Validate one WebSocket message (size and rate are the server's checks)."""
    if isinstance(data, bytes | bytearray | memoryview):
        raise Malformed("binary", "binary messages are not part of the protocol")
    try:
        obj = json.loads(data, parse_constant=_reject_constant)
    except Malformed:
        raise
    except (ValueError, RecursionError) as e:
        raise Malformed("bad_json", str(e)[:80]) from None
    if not isinstance(obj, dict):
        raise Malformed("schema", f"a message must be a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind == "frame":
        if obj.keys() != FRAME_KEYS:
            raise Malformed("schema", f"frame keys must be {sorted(FRAME_KEYS)}")
        return FrameMessage(
            seq=_integer(obj, "seq", "frame"),
            t_ms=_nonneg(_finite(obj, "t", "frame"), "frame.t"),
            left=parse_hand(obj["left"], "left", emulated_is_lost),
            right=parse_hand(obj["right"], "right", emulated_is_lost),
        )
    if kind == "ping":
        _keys(obj, {"type", "id", "c"})
        return PingMessage(_integer(obj, "id", "ping"), _finite(obj, "c", "ping"))
    if kind == "pong":
        _keys(obj, {"type", "id", "s", "c"})
        return PongMessage(
            _integer(obj, "id", "pong"), _finite(obj, "s", "pong"), _finite(obj, "c", "pong")
        )
    if kind == "hello":
        _keys(obj, {"type", "mode", "agent"})
        mode, agent = obj["mode"], obj["agent"]
        if not isinstance(mode, str) or not isinstance(agent, str):
            raise Malformed("schema", "hello.mode and hello.agent must be strings")
        return HelloMessage(mode[:32], agent[:256])
    raise Malformed("unknown_type", f"type {kind!r:.30}")


def _nonneg(v: float, where: str) -> float:
    if v < 0:
        raise Malformed("schema", f"{where} must be ≥ 0")
    return v


def _keys(obj: dict, keys: set[str]) -> None:
    if obj.keys() != keys:
        raise Malformed("schema", f"{obj.get('type')} keys must be {sorted(keys)}")


def dumps(obj: dict) -> str:
    """Compact JSON for the page (finite numbers only: NaN would not be valid JSON)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)
