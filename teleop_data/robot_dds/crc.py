"""Unitree's CRC32 of a low-level message, as the G1's firmware checks it.

Unitree computes it over the message's C struct (natural alignment, little-endian) read as
32-bit words, all but the last (the ``crc`` field itself): ``crc32_core(words, size/4 − 1)``,
MSB-first per word, polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no final XOR. That is
CRC-32/MPEG-2 over each word's big-endian bytes, which this module computes with ``zlib``
(C speed, ~10 µs per command): zlib's CRC-32 is the bit-reflected twin of MPEG-2, so

    mpeg2(b) = reverse32(zlib.crc32(reverse_bits_per_byte(b)) ^ 0xFFFFFFFF).

The C struct and the XCDR1 payload differ in one place only: C aligns a nested struct (4 B)
where CDR aligns only its members, so the first motor slot starts 2 bytes later in C
(``LowCmd_``: payload 1000 B, struct 1004 B; ``LowState_``: 2088 B, 2092 B). :func:`struct_bytes`
inserts that padding (zeros, as Unitree's Python SDK packs it).
"""

from __future__ import annotations

import zlib

from teleop_data.robot_dds.idl import LowCmd_, LowState_

CDR_HEADER_BYTES = 4
"""The encapsulation header ahead of an XCDR1 payload."""

_REVERSE_BITS = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _reverse32(x: int) -> int:
    return int(f"{x:032b}"[::-1], 2)


def crc32_words(data: bytes) -> int:
    """Unitree's ``crc32_core`` over ``data`` (length a multiple of 4) as little-endian uint32
    words."""
    if len(data) % 4:
        raise ValueError(f"crc32_words needs a whole number of 4-byte words, got {len(data)} B")
    n = len(data)
    big_endian = bytearray(n)  # each word MSB first, as crc32_core reads it
    for k in range(4):
        big_endian[k::4] = data[3 - k :: 4]
    reflected = zlib.crc32(bytes(big_endian).translate(_REVERSE_BITS)) ^ 0xFFFFFFFF
    return _reverse32(reflected)


FIRST_MOTOR_OFFSET = {"LowCmd_": 2, "LowState_": 70}
"""Payload offset (B) of ``motor_cmd[0]`` / ``motor_state[0]``: in the C struct it is padded to
the next multiple of 4, then its ``mode`` byte is followed by 3 pad bytes as in CDR."""


def struct_bytes(msg: LowCmd_ | LowState_) -> bytes:
    """The message's C struct bytes (natural alignment, little-endian), ``crc`` included."""
    raw = msg.serialize()
    if raw[:2] != b"\x00\x01":  # CDR_LE
        raise ValueError(f"expected a little-endian XCDR1 payload, header {raw[:4].hex()}")
    p = raw[CDR_HEADER_BYTES:]
    k = FIRST_MOTOR_OFFSET[type(msg).__name__]
    pad = -k % 4
    # CDR: ... | mode @k | pad to k+2 ... | q @(k+2); C: ... | pad | mode @k+pad | 3 pad | q
    return p[:k] + bytes(pad) + p[k : k + 1] + bytes(3) + p[k + 2 :]


def message_crc(msg: LowCmd_ | LowState_) -> int:
    """The CRC Unitree puts in ``msg.crc``: over every word of the struct but the last."""
    return crc32_words(struct_bytes(msg)[:-4])


def seal(msg: LowCmd_ | LowState_) -> LowCmd_ | LowState_:
    """Set ``msg.crc`` from the rest of the message; returns ``msg``."""
    msg.crc = message_crc(msg)
    return msg


def crc_ok(msg: LowCmd_ | LowState_) -> bool:
    """Whether ``msg.crc`` matches the rest of the message."""
    return int(msg.crc) == message_crc(msg)
