"""The binary form of one control tick in the recorder's queue (producer → writer process).

The control loop must stay cheap, so a tick travels as raw bytes: the head scalars packed with
one ``struct`` call, then the tick's arrays exactly as they sit in memory, joined by one
``bytes.join`` (several times cheaper than ``np.concatenate`` for ~30 small arrays), copied into
a queue slot once. The writer process turns them into protobuf messages. Integers (tick index,
sequence numbers, drop counts) are exact in float64 below 2**53.

Layout (little-endian):

- :data:`HEAD` and then the frames' scalars (:data:`FRAME_SCALAR_DIM` each) as float64, one
  ``struct`` call;
- the float64 :data:`TICK_FIELDS`, then the /tf body world poses (``n_bodies`` × 3 positions,
  then × 4 quaternions wxyz), then the frames' poses (:data:`FRAME_POSE_DIM` each);
- :data:`BOOL_FIELDS` as one byte each;
- the reason and the event strings (UTF-8, joined by :data:`SEP`).

Every float field must be float64 and every bool field bool: the packer checks the total size
of each tick against the layout, so a changed dtype fails loudly instead of garbling data.
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np

from teleop_data.contract import ENV_STATE_DIM, STATE_DIM, TASK_DIM, VR_DIM, WRENCH_DIM

if sys.byteorder != "little":  # pragma: no cover - the raw array bytes are native-endian
    raise ImportError("recorders.packing assumes a little-endian machine")

KIND_BEGIN = 1
KIND_TICK = 2
KIND_STATE = 3
KIND_EVENT = 4
KIND_LOG = 5
KIND_END = 6
KIND_STOP = 7

HEAD: tuple[str, ...] = (
    "tick",
    "t",
    "success",
    "n_frames",
    "dropped",
    "n_reason_bytes",
    "n_event_bytes",
    "has_raw",
)
TICK_FIELDS: tuple[tuple[str, int], ...] = (
    ("q", 14),
    ("qd", 14),
    ("tau", 14),
    ("q_command", 14),
    ("tau_ff", 14),
    ("grippers", 2),
    ("obs_vr", VR_DIM),
    ("obs_state", STATE_DIM),
    ("obs_task", TASK_DIM),
    ("obs_env", ENV_STATE_DIM),
    ("target_pos", 6),
    ("target_quat", 8),
    ("hand_pos", 6),
    ("hand_quat", 8),
    ("wrench", WRENCH_DIM),
    ("q_raw", 14),
    ("tau_raw", 14),
)
"""float64 fields; all but q_raw and tau_raw (the controller's command before the safety layer)
are TickRecord attributes, see :data:`RECORD_FLOATS`."""
RECORD_FLOATS: tuple[str, ...] = (
    "q",
    "qd",
    "tau",
    "q_command",
    "tau_ff",
    "grippers",
    "obs.vr",
    "obs.state",
    "obs.task",
    "obs.environment_state",
    "target_pos",
    "target_quat",
    "hand_pos",
    "hand_quat",
    "wrench",
)
BOOL_FIELDS: tuple[tuple[str, int], ...] = (("engaged", 2), ("held", 2))
BOOL_BYTES = sum(n for _, n in BOOL_FIELDS)

FRAME_POSE_DIM = 14
"""Per frame: left position 3 and orientation 4 (wxyz, WebXR), then the same for the right hand."""
FRAME_SCALAR_DIM = 12
"""Per frame: device_time, seq, then per hand (left, right): grip, trigger, tracked,
emulated_position, then the left and the right button bit masks."""
FRAME_DIM = FRAME_POSE_DIM + FRAME_SCALAR_DIM
N_HEAD = len(HEAD)
HEAD_STRUCT = struct.Struct(f"<{N_HEAD}d")
SEP = "\x1e"
"""Joins the reason (and event) strings of a tick; it never occurs in them."""

BUTTON_BITS: dict[str, int] = {"X": 1, "Y": 2, "A": 1, "B": 2, "thumbstick": 4}
LEFT_BIT_NAMES: tuple[tuple[int, str], ...] = ((1, "X"), (2, "Y"), (4, "thumbstick"))
RIGHT_BIT_NAMES: tuple[tuple[int, str], ...] = ((1, "A"), (2, "B"), (4, "thumbstick"))

# One C call each for all of a tick's float arrays, its bool arrays, and a frame's fields.
_GET_FLOATS = attrgetter(*RECORD_FLOATS)
_GET_BOOLS = attrgetter(*(name for name, _ in BOOL_FIELDS))
_GET_HAND = attrgetter(
    "grip", "trigger", "tracked", "emulated_position", "buttons", "position", "orientation"
)
_HEAD_STRUCTS: dict[int, struct.Struct] = {}


def _head_struct(n_frames: int) -> struct.Struct:
    """The head plus ``n_frames`` frames' scalars."""
    st = _HEAD_STRUCTS.get(n_frames)
    if st is None:
        st = _HEAD_STRUCTS[n_frames] = struct.Struct(f"<{N_HEAD + FRAME_SCALAR_DIM * n_frames}d")
    return st


def button_mask(buttons: frozenset[str]) -> int:
    """Bit mask of a hand's pressed buttons (see :data:`BUTTON_BITS`)."""
    m = 0
    for b in buttons:
        m |= BUTTON_BITS[b]
    return m


def button_names(mask: int, right: bool) -> list[str]:
    """Inverse of :func:`button_mask` for the left (X/Y) or right (A/B) controller."""
    table = RIGHT_BIT_NAMES if right else LEFT_BIT_NAMES
    return [name for bit, name in table if mask & bit]


def encode_strings(items: tuple[str, ...]) -> bytes:
    return SEP.join(items).encode("utf-8") if items else b""


def decode_strings(data: bytes) -> list[str]:
    return data.decode("utf-8").split(SEP) if data else []


@dataclass(frozen=True)
class TickLayout:
    """Offsets of every field of a packed tick's fixed float64 block (:data:`TICK_FIELDS`, then
    the body poses), for a scene with ``n_bodies`` ``/tf`` bodies; ``fixed`` is its length."""

    n_bodies: int
    offsets: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)
    fixed: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.n_bodies < 1:
            raise ValueError(f"TickLayout.n_bodies must be ≥ 1, got {self.n_bodies}")
        off = 0
        offsets: dict[str, tuple[int, int]] = {}
        for name, n in TICK_FIELDS:
            offsets[name] = (off, off + n)
            off += n
        offsets["body_pos"] = (off, off + 3 * self.n_bodies)
        off += 3 * self.n_bodies
        offsets["body_quat"] = (off, off + 4 * self.n_bodies)
        off += 4 * self.n_bodies
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "fixed", off)

    def floats(self, n_frames: int) -> int:
        """Number of float64 values of a tick with ``n_frames`` frames."""
        return N_HEAD + self.fixed + FRAME_DIM * n_frames

    def nbytes(self, n_frames: int, n_strings: int = 0) -> int:
        """Payload bytes of a tick with ``n_frames`` frames and ``n_strings`` string bytes."""
        return 8 * self.floats(n_frames) + BOOL_BYTES + n_strings

    def get(self, fixed_block: np.ndarray, name: str) -> np.ndarray:
        a, b = self.offsets[name]
        return fixed_block[a:b]


@dataclass(frozen=True)
class UnpackedTick:
    """A packed tick as the writer sees it (arrays are views of the payload)."""

    head: tuple[float, ...]  # HEAD values
    fixed: np.ndarray  # the fixed float64 block, indexed by TickLayout.offsets
    fixed_bytes: memoryview  # the same block as bytes
    frame_poses: np.ndarray  # (n_frames, FRAME_POSE_DIM)
    frame_scalars: np.ndarray  # (n_frames, FRAME_SCALAR_DIM)
    engaged: list[bool]
    held: list[bool]
    reasons: list[str]
    events: list[str]

    @property
    def tick(self) -> int:
        return int(self.head[0])

    @property
    def t(self) -> float:
        return self.head[1]


def unpack(layout: TickLayout, payload: bytes) -> UnpackedTick:
    """Split a packed tick (see the module doc) into its parts; ValueError if it does not fit
    the layout."""
    head = HEAD_STRUCT.unpack_from(payload, 0)
    nf, n_reason, n_event = int(head[3]), int(head[5]), int(head[6])
    expect = layout.nbytes(nf, n_reason + n_event)
    if len(payload) != expect:
        raise ValueError(f"packed tick of {len(payload)} B does not match its layout ({expect} B)")
    vec = np.frombuffer(payload, np.float64, count=layout.floats(nf))
    a = N_HEAD + FRAME_SCALAR_DIM * nf
    b = a + layout.fixed
    flags = [bool(x) for x in payload[8 * len(vec) : 8 * len(vec) + BOOL_BYTES]]
    s = payload[8 * len(vec) + BOOL_BYTES :]
    return UnpackedTick(
        head=head,
        fixed=vec[a:b],
        fixed_bytes=memoryview(payload)[8 * a : 8 * b],
        frame_poses=vec[b:].reshape(nf, FRAME_POSE_DIM),
        frame_scalars=vec[N_HEAD:a].reshape(nf, FRAME_SCALAR_DIM),
        engaged=flags[0:2],
        held=flags[2:4],
        reasons=decode_strings(s[:n_reason]),
        events=decode_strings(s[n_reason:]),
    )


def frame_hand(
    pose: np.ndarray, scalars: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, int, bool, bool]]:
    """Hand ``k`` (0 left, 1 right) of one packed frame: position (3), orientation (4, wxyz),
    (grip, trigger, button mask, tracked, emulated_position)."""
    p = 7 * k
    s = 2 + 4 * k
    return (
        pose[p : p + 3],
        pose[p + 3 : p + 7],
        (
            float(scalars[s]),
            float(scalars[s + 1]),
            int(scalars[10 + k]),
            bool(scalars[s + 2]),
            bool(scalars[s + 3]),
        ),
    )


class TickPacker:
    """Packs a :class:`~teleop_data.loop.TickRecord` in the :class:`TickLayout` (the control
    loop's side of the queue)."""

    def __init__(self, n_bodies: int) -> None:
        self.layout = TickLayout(n_bodies)
        self.fixed = self.layout.fixed
        self._zero_raw = (np.zeros(14), np.zeros(14))

    def pack(
        self,
        rec,
        raw: tuple[np.ndarray, np.ndarray] | None,
        tick: int,
        dropped: int,
        body_pos: np.ndarray,
        body_quat: np.ndarray,
    ) -> bytes:
        """The packed tick. ``raw`` is the controller's ``(q_target, tau_ff)`` (None: zeros);
        ``body_pos`` (n_bodies, 3) and ``body_quat`` (n_bodies, 4) are the /tf bodies' world
        poses (``MjData.xpos[1:]``, ``xquat[1:]``: views made once serve every tick). Raises
        ValueError if a field has the wrong dtype or size."""
        frames = rec.frames
        nf = len(frames)
        reasons = SEP.join(rec.reasons).encode() if rec.reasons else b""
        events = SEP.join(rec.events).encode() if rec.events else b""
        scalars = [
            tick,
            rec.t,
            rec.success,
            nf,
            dropped,
            len(reasons),
            len(events),
            raw is not None,
        ]
        parts = [b"", *_GET_FLOATS(rec), *(raw or self._zero_raw), body_pos, body_quat]
        for f in frames:
            lg, lt, ltr, lem, lb, lp, lq = _GET_HAND(f.left)
            rg, rt, rtr, rem, rb, rp, rq = _GET_HAND(f.right)
            scalars += (
                f.device_time,
                f.seq,
                lg,
                lt,
                ltr,
                lem,
                rg,
                rt,
                rtr,
                rem,
                button_mask(lb) if lb else 0,
                button_mask(rb) if rb else 0,
            )
            parts += (lp, lq, rp, rq)
        parts[0] = _head_struct(nf).pack(*scalars)
        parts += _GET_BOOLS(rec)
        if reasons:
            parts.append(reasons)
        if events:
            parts.append(events)
        data = b"".join(parts)
        expect = (
            8 * (N_HEAD + self.fixed + FRAME_DIM * nf) + BOOL_BYTES + len(reasons) + len(events)
        )
        if len(data) != expect:
            raise ValueError(
                f"a TickRecord field has an unexpected dtype or size: packed {len(data)} B, "
                f"layout says {expect} B (floats must be float64, engaged/held bool)"
            )
        return data
