"""The binary form of one control tick in the recorder's queue (producer → writer process).

The control loop must stay cheap, so a tick travels as raw bytes: the head scalars packed with
one ``struct`` call, then the tick's arrays exactly as they sit in memory, joined by one
``bytes.join`` (several times cheaper than ``np.concatenate`` for ~30 small arrays), copied into
a queue slot once. The writer process turns them into protobuf messages. Integers (tick index,
sequence numbers, drop counts) are exact in float64 below 2**53.

Layout (little-endian):

- :data:`HEAD` and then the frames' scalars (:data:`FRAME_SCALAR_DIM` each) as float64, one
  ``struct`` call;
- the float64 slots of :func:`float_slots` (the tick table's, :mod:`teleop_data.schemas.tick`,
  then the extra per-tick arrays), then the /tf body world poses (``n_bodies`` × 3 positions,
  then × 4 quaternions wxyz), then the frames' poses (:data:`FRAME_POSE_DIM` each);
- the tick table's bool vectors (:data:`BOOL_FIELDS`) as one byte each;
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

from teleop_data.contract import WRENCH_DIM
from teleop_data.schemas.tick import CONTROL_TICK, TickSchema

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
    "present",
)
"""The head scalars of a packed tick (float64); ``present`` is a bit mask of the tick's
optional fields (bit i: ``schema.optional[i]`` carries values)."""
H = {name: i for i, name in enumerate(HEAD)}
"""Index of each :data:`HEAD` entry."""
EXTRA_FLOATS: tuple[tuple[str, int, str], ...] = (
    ("wrench", WRENCH_DIM, "wrench"),
    ("q_raw", 14, ""),
    ("tau_raw", 14, ""),
)
"""float64 slots beside the ControlTick fields, for the other per-tick messages: (slot, width,
TickRecord attribute); q_raw and tau_raw are the controller's command before the safety layer
(the packer's ``raw`` argument, not a TickRecord attribute)."""


def float_slots(schema: TickSchema = CONTROL_TICK) -> tuple[tuple[str, int, str], ...]:
    """(slot, width, TickRecord attribute) of every float64 slot of a packed tick's fixed
    block, in order: the tick table's float vectors that every tick has, its poses'
    positions as ``<name>_pos`` (3 per pose; all poses' positions adjacent, so the writer
    reads them as one block) then their quaternions as ``<name>_quat`` (4 per pose, wxyz),
    :data:`EXTRA_FLOATS`, and last the table's optional float vectors (zeros when absent), so
    the packer appends them after everything it always sends."""
    out = [(f.name, f.width, f.source) for f in schema.doubles if not f.optional]
    out += [(f"{f.name}_pos", 3 * f.width, f"{f.source}_pos") for f in schema.poses]
    out += [(f"{f.name}_quat", 4 * f.width, f"{f.source}_quat") for f in schema.poses]
    out += EXTRA_FLOATS
    out += [(f.name, f.width, f.source) for f in schema.optional]
    return tuple(out)


TICK_FIELDS: tuple[tuple[str, int], ...] = tuple((n, w) for n, w, _ in float_slots())
"""float64 slots of the default tick table (see :func:`float_slots`)."""
BOOL_FIELDS: tuple[tuple[str, int], ...] = tuple((f.name, f.width) for f in CONTROL_TICK.bools)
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
    """Offsets of every slot of a packed tick's fixed float64 block (:func:`float_slots` of
    ``schema``, then the body poses), for a scene with ``n_bodies`` ``/tf`` bodies; ``fixed``
    is its length, ``bool_bytes`` the bytes of the bool vectors."""

    n_bodies: int
    schema: TickSchema = CONTROL_TICK
    offsets: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)
    fixed: int = field(init=False, repr=False, compare=False)
    bool_bytes: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.n_bodies < 1:
            raise ValueError(f"TickLayout.n_bodies must be ≥ 1, got {self.n_bodies}")
        off = 0
        offsets: dict[str, tuple[int, int]] = {}
        for name, n, _ in float_slots(self.schema):
            offsets[name] = (off, off + n)
            off += n
        offsets["body_pos"] = (off, off + 3 * self.n_bodies)
        off += 3 * self.n_bodies
        offsets["body_quat"] = (off, off + 4 * self.n_bodies)
        off += 4 * self.n_bodies
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "fixed", off)
        object.__setattr__(self, "bool_bytes", sum(f.width for f in self.schema.bools))

    def floats(self, n_frames: int) -> int:
        """Number of float64 values of a tick with ``n_frames`` frames."""
        return N_HEAD + self.fixed + FRAME_DIM * n_frames

    def nbytes(self, n_frames: int, n_strings: int = 0) -> int:
        """Payload bytes of a tick with ``n_frames`` frames and ``n_strings`` string bytes."""
        return 8 * self.floats(n_frames) + self.bool_bytes + n_strings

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
    flags: dict[str, list[bool]]  # the schema's bool vectors by field name
    reasons: list[str]
    events: list[str]

    @property
    def tick(self) -> int:
        return int(self.head[H["tick"]])

    @property
    def t(self) -> float:
        return self.head[H["t"]]

    @property
    def success(self) -> bool:
        return bool(self.head[H["success"]])

    @property
    def n_frames(self) -> int:
        return int(self.head[H["n_frames"]])

    @property
    def has_raw(self) -> bool:
        """The controller's command before the safety layer came with the tick."""
        return bool(self.head[H["has_raw"]])

    @property
    def present(self) -> int:
        """Bit mask of the optional fields that carry values (bit i: ``schema.optional[i]``)."""
        return int(self.head[H["present"]])

    @property
    def engaged(self) -> list[bool]:
        return self.flags["engaged"]

    @property
    def held(self) -> list[bool]:
        return self.flags["held"]


def unpack(layout: TickLayout, payload: bytes) -> UnpackedTick:
    """Split a packed tick (see the module doc) into its parts; ValueError if it does not fit
    the layout."""
    head = HEAD_STRUCT.unpack_from(payload, 0)
    nf = int(head[H["n_frames"]])
    n_reason, n_event = int(head[H["n_reason_bytes"]]), int(head[H["n_event_bytes"]])
    expect = layout.nbytes(nf, n_reason + n_event)
    if len(payload) != expect:
        raise ValueError(f"packed tick of {len(payload)} B does not match its layout ({expect} B)")
    vec = np.frombuffer(payload, np.float64, count=layout.floats(nf))
    a = N_HEAD + FRAME_SCALAR_DIM * nf
    b = a + layout.fixed
    end = 8 * len(vec)
    flags: dict[str, list[bool]] = {}
    for f in layout.schema.bools:
        flags[f.name] = [bool(x) for x in payload[end : end + f.width]]
        end += f.width
    s = payload[end:]
    return UnpackedTick(
        head=head,
        fixed=vec[a:b],
        fixed_bytes=memoryview(payload)[8 * a : 8 * b],
        frame_poses=vec[b:].reshape(nf, FRAME_POSE_DIM),
        frame_scalars=vec[N_HEAD:a].reshape(nf, FRAME_SCALAR_DIM),
        flags=flags,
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
    loop's side of the queue). What it takes from the record follows the tick table
    (``schema``): one ``attrgetter`` for its always-present float vectors and pose arrays
    (then the extra slots), one for its bool vectors, one for its optional vectors."""

    def __init__(self, n_bodies: int, schema: TickSchema = CONTROL_TICK) -> None:
        self.layout = TickLayout(n_bodies, schema)
        self.fixed = self.layout.fixed
        self._bool_bytes = self.layout.bool_bytes
        self._zero_raw = (np.zeros(14), np.zeros(14))
        optional = {f.name for f in schema.optional}
        always = [src for name, _, src in float_slots(schema) if src and name not in optional]
        self._get_floats = attrgetter(*always)  # the raw command has no source: an argument
        self._get_bools = attrgetter(*(f.source for f in schema.bools))
        opt = [f.source for f in schema.optional]
        self._get_optional = attrgetter(*opt) if len(opt) > 1 else None
        self._optional_sources = tuple(opt)
        self._zeros = tuple(np.zeros(f.width) for f in schema.optional)

    def _optional(self, rec) -> tuple[tuple, int]:
        """The record's optional float vectors (zeros where absent, None) and their presence
        bit mask."""
        if not self._zeros:
            return (), 0
        values = (
            self._get_optional(rec)
            if self._get_optional is not None
            else (getattr(rec, self._optional_sources[0]),)
        )
        present = 0
        for bit, v in enumerate(values):
            if v is not None:
                present |= 1 << bit
        if present == 0:  # the common case: no expert
            return self._zeros, 0
        if present == (1 << len(values)) - 1:
            return values, present
        filled = tuple(z if v is None else v for v, z in zip(values, self._zeros, strict=True))
        return filled, present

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
        optional, present = self._optional(rec)
        scalars = [  # in HEAD's order
            tick,
            rec.t,
            rec.success,
            nf,
            dropped,
            len(reasons),
            len(events),
            raw is not None,
            present,
        ]
        parts = [b"", *self._get_floats(rec), *(raw or self._zero_raw), *optional]
        parts += (body_pos, body_quat)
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
        parts += self._get_bools(rec)
        if reasons:
            parts.append(reasons)
        if events:
            parts.append(events)
        data = b"".join(parts)
        expect = (
            8 * (N_HEAD + self.fixed + FRAME_DIM * nf)
            + self._bool_bytes
            + len(reasons)
            + len(events)
        )
        if len(data) != expect:
            raise ValueError(
                f"a TickRecord field has an unexpected dtype or size: packed {len(data)} B, "
                f"layout says {expect} B (floats must be float64, engaged/held bool)"
            )
        return data
