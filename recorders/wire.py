"""Protobuf wire encoding for the writer's per-tick messages, without the message API.

Building ~10 messages a tick through the Python protobuf API costs ~0.5 ms; the writer process
would then take a third of a core at 10× real time and crowd the control loop out of the shared
caches. The wire format is simple and stable (varint keys, length-delimited submessages and packed
repeated fields, little-endian doubles), and the packed tick already holds every float field as
little-endian float64 bytes, so most of a message is a key and a slice of the payload.

Keys are looked up by field *name* in the generated descriptors, with the field's type checked,
so a renumbered field follows and a retyped one fails at import. Every encoder is tested to parse
back equal to the same message built through the API (``tests/recorders/test_wire.py``).
Scalar fields are written even when zero; proto3 parsers read that as the default value.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.timestamp_pb2 import Timestamp

WT_VARINT, WT_I64, WT_LEN = 0, 1, 2
_VARINT_TYPES = {
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_INT64,
    FieldDescriptor.TYPE_INT32,
    FieldDescriptor.TYPE_BOOL,
    FieldDescriptor.TYPE_ENUM,
}
_SMALL = [bytes([n]) for n in range(128)]
DOUBLE = struct.Struct("<d")


def varint(n: int) -> bytes:
    """Unsigned varint of ``n`` ≥ 0."""
    if n < 128:
        return _SMALL[n]
    out = bytearray()
    while n >= 128:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def key(desc: Descriptor, name: str, kind: str) -> bytes:
    """The key bytes of field ``name`` of message ``desc``, checking it is of ``kind``:
    ``double``, ``varint`` (ints, bools, enums), ``packed_double``, ``packed_bool``, ``string``,
    ``repeated_string``, ``message`` or ``repeated_message``."""
    f = desc.fields_by_name[name]
    t, rep = f.type, f.is_repeated
    ok = {
        "double": t == FieldDescriptor.TYPE_DOUBLE and not rep,
        "varint": t in _VARINT_TYPES and not rep,
        "packed_double": t == FieldDescriptor.TYPE_DOUBLE and rep,
        "packed_bool": t == FieldDescriptor.TYPE_BOOL and rep,
        "string": t == FieldDescriptor.TYPE_STRING and not rep,
        "repeated_string": t == FieldDescriptor.TYPE_STRING and rep,
        "message": t == FieldDescriptor.TYPE_MESSAGE and not rep,
        "repeated_message": t == FieldDescriptor.TYPE_MESSAGE and rep,
    }[kind]
    if not ok:
        raise TypeError(f"{desc.full_name}.{name} is not a {kind} field: the wire encoder is stale")
    wt = {"double": WT_I64, "varint": WT_VARINT}.get(kind, WT_LEN)
    return varint(f.number << 3 | wt)


_K_SECONDS = key(Timestamp.DESCRIPTOR, "seconds", "varint")
_K_NANOS = key(Timestamp.DESCRIPTOR, "nanos", "varint")


def delimited(k: bytes, body: bytes | memoryview) -> bytes:
    """A length-delimited field: key, length, body."""
    return b"".join((k, varint(len(body)), body))


def timestamp(k: bytes, t_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` field at ``t_ns`` ≥ 0 ns (zero parts left out)."""
    sec, nanos = divmod(t_ns, 1_000_000_000)
    body = (_K_SECONDS + varint(sec) if sec else b"") + (_K_NANOS + varint(nanos) if nanos else b"")
    return k + varint(len(body)) + body


def bools(k: bytes, values: Sequence[bool]) -> bytes:
    """A packed repeated bool field."""
    return k + varint(len(values)) + bytes(values)


class PoseRecords:
    """Wire bytes of ``n`` pose-like submessage bodies: a 3-double vector field ``pos_key``
    (x, y, z = fields 1, 2, 3) then a 4-double quaternion field ``rot_key`` (x, y, z, w = 1..4),
    as in foxglove.Pose, foxglove.FrameTransform (from field 4) and teleop.v1.Pose. The doubles
    sit in a byte template written through strided numpy views; quaternions go in as wxyz."""

    SIZE = 67  # 1 + 1 + 3 × 9, then 1 + 1 + 4 × 9

    def __init__(self, n: int, pos_key: bytes, rot_key: bytes) -> None:
        if len(pos_key) != 1 or len(rot_key) != 1:
            raise ValueError("PoseRecords needs one-byte keys (field numbers below 16)")
        one = bytearray(self.SIZE)
        one[0:2] = pos_key + bytes([27])
        for i in range(3):
            one[2 + 9 * i] = (i + 1) << 3 | WT_I64
        one[29:31] = rot_key + bytes([36])
        for i in range(4):
            one[31 + 9 * i] = (i + 1) << 3 | WT_I64
        self.n = n
        self.buf = bytearray(bytes(one) * n)
        self._pos = np.ndarray((n, 3), "<f8", self.buf, 3, (self.SIZE, 9))
        self._rot = np.ndarray((n, 4), "<f8", self.buf, 32, (self.SIZE, 9))
        self._view = memoryview(self.buf)

    def fill(self, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Write the first ``len(pos)`` ≤ n records: positions (m, 3), quaternions (m, 4, wxyz)."""
        m = len(pos)
        self._pos[:m] = pos
        self._rot[:m, :3] = quat_wxyz[:, 1:]
        self._rot[:m, 3] = quat_wxyz[:, 0]

    def record(self, i: int) -> memoryview:
        """Record ``i`` as filled last (valid until the next :meth:`fill`)."""
        return self._view[i * self.SIZE : (i + 1) * self.SIZE]


VEC3_FIELD = struct.Struct("<BBBdBdBd")
"""A Vector3-like submessage field with a one-byte key: key, 27, then x, y, z with their keys."""


def vec3_field(k: bytes, v: Sequence[float]) -> bytes:
    return VEC3_FIELD.pack(k[0], 27, 0x09, v[0], 0x11, v[1], 0x19, v[2])
