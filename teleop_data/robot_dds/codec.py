"""Fast encode/decode of ``LowCmd_`` / ``LowState_`` wire bytes with numpy structured arrays.

cyclonedds' Python serialiser takes ~0.7 ms for one ``LowState_`` (35 nested structs), too slow
for 500 Hz on a busy machine; these codecs build the same bytes (byte for byte, tested against
:meth:`IdlStruct.serialize`) in tens of µs. They work on the C struct layout (the one the CRC
covers, numpy ``align=True``) and convert to and from XCDR1 by the first motor slot's padding
(see :mod:`teleop_data.robot_dds.crc`).

Arrays are per motor slot, shape (35,), float64 in, float64 out (float32 on the wire).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_data.robot_dds.crc import FIRST_MOTOR_OFFSET, crc32_words
from teleop_data.robot_dds.idl import N_MOTORS

CDR_LE_HEADER = b"\x00\x01\x00\x00"

MOTOR_CMD = np.dtype(
    [("mode", "u1"), ("q", "<f4"), ("dq", "<f4"), ("tau", "<f4"), ("kp", "<f4"),
     ("kd", "<f4"), ("reserve", "<u4")],
    align=True,
)  # fmt: skip
LOW_CMD = np.dtype(
    [("mode_pr", "u1"), ("mode_machine", "u1"), ("motor_cmd", MOTOR_CMD, (N_MOTORS,)),
     ("reserve", "<u4", (4,)), ("crc", "<u4")],
    align=True,
)  # fmt: skip
MOTOR_STATE = np.dtype(
    [("mode", "u1"), ("q", "<f4"), ("dq", "<f4"), ("ddq", "<f4"), ("tau_est", "<f4"),
     ("temperature", "<i2", (2,)), ("vol", "<f4"), ("sensor", "<u4", (2,)),
     ("motorstate", "<u4"), ("reserve", "<u4", (4,))],
    align=True,
)  # fmt: skip
IMU_STATE = np.dtype(
    [("quaternion", "<f4", (4,)), ("gyroscope", "<f4", (3,)), ("accelerometer", "<f4", (3,)),
     ("rpy", "<f4", (3,)), ("temperature", "<i2")],
    align=True,
)  # fmt: skip
LOW_STATE = np.dtype(
    [("version", "<u4", (2,)), ("mode_pr", "u1"), ("mode_machine", "u1"), ("tick", "<u4"),
     ("imu_state", IMU_STATE), ("motor_state", MOTOR_STATE, (N_MOTORS,)),
     ("wireless_remote", "u1", (40,)), ("reserve", "<u4", (4,)), ("crc", "<u4")],
    align=True,
)  # fmt: skip


# Both first motor slots sit at 2 mod 4 in the payload: C pads 2 bytes before the slot (to 4)
# and 3 after its mode byte; CDR pads 1 after the mode byte. The struct is 4 B longer.
assert all(k % 4 == 2 for k in FIRST_MOTOR_OFFSET.values())
C_EXTRA_BYTES = 4


def _to_cdr(c: bytes, first: int) -> bytes:
    return CDR_LE_HEADER + c[:first] + c[first + 2 : first + 3] + b"\0" + c[first + 6 :]


def _from_cdr(raw: bytes, first: int) -> bytes:
    p = raw[len(CDR_LE_HEADER) :]
    return p[:first] + bytes(2) + p[first : first + 1] + bytes(3) + p[first + 2 :]


def _check(raw: bytes, dtype: np.dtype, first: int, what: str) -> None:
    if raw[:2] != CDR_LE_HEADER[:2]:
        raise ValueError(f"{what}: not a little-endian XCDR1 payload (header {raw[:4].hex()})")
    expected = len(CDR_LE_HEADER) + dtype.itemsize - C_EXTRA_BYTES
    if len(raw) != expected:
        raise ValueError(f"{what}: {len(raw)} B on the wire, expected {expected} B")


def wire_crc_ok(raw: bytes) -> bool:
    """Whether a ``LowCmd_`` or ``LowState_`` on the wire (told apart by size) carries the CRC
    of the rest; False for any other size or encoding."""
    for dtype, first in ((LOW_CMD, FIRST_MOTOR_OFFSET["LowCmd_"]),
                         (LOW_STATE, FIRST_MOTOR_OFFSET["LowState_"])):  # fmt: skip
        if len(raw) == len(CDR_LE_HEADER) + dtype.itemsize - C_EXTRA_BYTES:
            if raw[:2] != CDR_LE_HEADER[:2]:
                return False
            c = _from_cdr(raw, first)
            return crc32_words(c[:-4]) == int.from_bytes(c[-4:], "little")
    return False


def seal_struct(rec: np.ndarray) -> None:
    """Set ``rec["crc"]`` (a one-element structured array) from the rest of its bytes."""
    rec["crc"] = crc32_words(rec.tobytes()[:-4])


def encode_struct(rec: np.ndarray) -> bytes:
    """XCDR1 bytes (header included) of a sealed ``LOW_CMD`` or ``LOW_STATE`` record."""
    first = FIRST_MOTOR_OFFSET["LowCmd_" if rec.dtype == LOW_CMD else "LowState_"]
    return _to_cdr(rec.tobytes(), first)


def decode_struct(raw: bytes, dtype: np.dtype) -> tuple[np.ndarray, bool]:
    """The C-layout record (one-element array of ``dtype``) of XCDR1 bytes, and whether its
    CRC holds. Raises ValueError for bytes of the wrong size or encoding."""
    name = "LowCmd_" if dtype == LOW_CMD else "LowState_"
    first = FIRST_MOTOR_OFFSET[name]
    _check(raw, dtype, first, name)
    c = _from_cdr(raw, first)
    rec = np.frombuffer(c, dtype=dtype, count=1).copy()
    return rec, int(rec["crc"][0]) == crc32_words(c[:-4])


@dataclass
class MotorArrays:
    """Per-slot values (35,) of one message: q rad, dq rad/s, tau N·m, kp N·m/rad, kd N·m·s/rad
    (a command), or q, dq, tau = tau_est (a state; kp, kd zero)."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray

    @staticmethod
    def zeros() -> MotorArrays:
        return MotorArrays(*(np.zeros(N_MOTORS) for _ in range(5)))


def encode_command(m: MotorArrays, mode: np.ndarray | int = 1, mode_machine: int = 0) -> bytes:
    """A sealed ``LowCmd_`` on the wire from per-slot arrays (35,) (``q[29]`` is the weight on
    ``rt/arm_sdk``)."""
    rec = np.zeros(1, dtype=LOW_CMD)
    mc = rec["motor_cmd"][0]
    mc["mode"] = mode
    mc["q"], mc["dq"], mc["tau"], mc["kp"], mc["kd"] = m.q, m.dq, m.tau, m.kp, m.kd
    rec["mode_machine"] = mode_machine
    seal_struct(rec)
    return encode_struct(rec)


def decode_command(raw: bytes) -> tuple[MotorArrays, bool]:
    """Per-slot arrays of a ``LowCmd_`` on the wire, and whether its CRC holds."""
    rec, ok = decode_struct(raw, LOW_CMD)
    mc = rec["motor_cmd"][0]
    arrays = MotorArrays(*(mc[k].astype(float) for k in ("q", "dq", "tau", "kp", "kd")))
    return arrays, ok


@dataclass
class StateTemplate:
    """A reusable ``LowState_`` record: fill the arm slots and :meth:`encode` (≈20 µs)."""

    rec: np.ndarray

    @staticmethod
    def new(mode_machine: int = 0) -> StateTemplate:
        rec = np.zeros(1, dtype=LOW_STATE)
        rec["mode_machine"] = mode_machine
        rec["imu_state"]["quaternion"] = (1.0, 0.0, 0.0, 0.0)
        rec["motor_state"]["mode"] = 1
        return StateTemplate(rec)

    def encode(self, tick: int, slots: np.ndarray, q, dq, tau_est) -> bytes:
        """Sealed bytes with ``tick`` (ms) and ``q``/``dq``/``tau_est`` at motor ``slots``."""
        ms = self.rec["motor_state"][0]
        ms["q"][slots], ms["dq"][slots], ms["tau_est"][slots] = q, dq, tau_est
        self.rec["tick"] = tick & 0xFFFFFFFF
        seal_struct(self.rec)
        return encode_struct(self.rec)


def decode_state(raw: bytes) -> tuple[int, MotorArrays, bool]:
    """``tick`` (ms), per-slot q/dq/tau_est (35,) of a ``LowState_`` on the wire, and whether
    its CRC holds."""
    rec, ok = decode_struct(raw, LOW_STATE)
    ms = rec["motor_state"][0]
    z = np.zeros(N_MOTORS)
    arrays = MotorArrays(ms["q"].astype(float), ms["dq"].astype(float),
                         ms["tau_est"].astype(float), z, z.copy())  # fmt: skip
    return int(rec["tick"][0]), arrays, ok


_TICK_AT = len(CDR_LE_HEADER) + LOW_STATE.fields["tick"][1]
assert _TICK_AT + 4 <= len(CDR_LE_HEADER) + FIRST_MOTOR_OFFSET["LowState_"]  # before the padding


def state_tick(raw: bytes) -> int:
    """The ``tick`` (ms) of ``LowState_`` wire bytes, read in place (no decoding, no CRC
    check: for counting gaps in the stream)."""
    return int.from_bytes(raw[_TICK_AT : _TICK_AT + 4], "little")
