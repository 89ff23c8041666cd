"""The wire types against an independent C layout (ctypes, natural alignment) and the CRC
against a bit-by-bit reference of Unitree's ``crc32_core`` written here."""

from __future__ import annotations

import ctypes
import struct

import numpy as np
import pytest

from teleop_data.robot_dds.crc import crc32_words, crc_ok, message_crc, seal, struct_bytes
from teleop_data.robot_dds.idl import N_MOTORS, LowCmd_, LowState_, MotorCmd_, MotorState_


def reference_crc(data: bytes) -> int:
    """crc32_core as Unitree's C sources describe it: per little-endian uint32 word, MSB first,
    shift, XOR the polynomial on carry, then XOR it again if the data bit is set."""
    crc = 0xFFFFFFFF
    for (word,) in struct.iter_unpack("<I", data):
        for bit in range(31, -1, -1):
            carry = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if carry:
                crc ^= 0x04C11DB7
            if (word >> bit) & 1:
                crc ^= 0x04C11DB7
    return crc


class CMotorCmd(ctypes.Structure):
    _fields_ = (
        [("mode", ctypes.c_uint8)]
        + [(n, ctypes.c_float) for n in ("q", "dq", "tau", "kp", "kd")]
        + [("reserve", ctypes.c_uint32)]
    )


class CLowCmd(ctypes.Structure):
    _fields_ = [
        ("mode_pr", ctypes.c_uint8),
        ("mode_machine", ctypes.c_uint8),
        ("motor_cmd", CMotorCmd * 35),
        ("reserve", ctypes.c_uint32 * 4),
        ("crc", ctypes.c_uint32),
    ]


class CMotorState(ctypes.Structure):
    _fields_ = (
        [("mode", ctypes.c_uint8)]
        + [(n, ctypes.c_float) for n in ("q", "dq", "ddq", "tau_est")]
        + [
            ("temperature", ctypes.c_int16 * 2),
            ("vol", ctypes.c_float),
            ("sensor", ctypes.c_uint32 * 2),
            ("motorstate", ctypes.c_uint32),
            ("reserve", ctypes.c_uint32 * 4),
        ]
    )


class CIMUState(ctypes.Structure):
    _fields_ = [
        ("quaternion", ctypes.c_float * 4),
        ("gyroscope", ctypes.c_float * 3),
        ("accelerometer", ctypes.c_float * 3),
        ("rpy", ctypes.c_float * 3),
        ("temperature", ctypes.c_int16),
    ]


class CLowState(ctypes.Structure):
    _fields_ = [
        ("version", ctypes.c_uint32 * 2),
        ("mode_pr", ctypes.c_uint8),
        ("mode_machine", ctypes.c_uint8),
        ("tick", ctypes.c_uint32),
        ("imu_state", CIMUState),
        ("motor_state", CMotorState * 35),
        ("wireless_remote", ctypes.c_uint8 * 40),
        ("reserve", ctypes.c_uint32 * 4),
        ("crc", ctypes.c_uint32),
    ]


def _random_cmd(rng: np.random.Generator) -> tuple[LowCmd_, CLowCmd]:
    msg, c = LowCmd_(mode_pr=1, mode_machine=int(rng.integers(256))), CLowCmd()
    c.mode_pr, c.mode_machine = msg.mode_pr, msg.mode_machine
    for i in range(N_MOTORS):
        vals = np.float32(rng.normal(size=5)).tolist()
        m = MotorCmd_(int(rng.integers(2)), *vals, reserve=int(rng.integers(2**32)))
        msg.motor_cmd[i] = m
        cm = c.motor_cmd[i]
        cm.mode, cm.reserve = m.mode, m.reserve
        cm.q, cm.dq, cm.tau, cm.kp, cm.kd = vals
    msg.reserve = [int(x) for x in rng.integers(2**32, size=4)]
    c.reserve[:] = msg.reserve
    return msg, c


def _random_state(rng: np.random.Generator) -> tuple[LowState_, CLowState]:
    msg, c = LowState_(tick=int(rng.integers(2**32))), CLowState()
    c.tick = msg.tick
    quat = np.float32(rng.normal(size=4)).tolist()
    msg.imu_state.quaternion, msg.imu_state.temperature = quat, 41
    c.imu_state.quaternion[:], c.imu_state.temperature = quat, 41
    for i in range(N_MOTORS):
        vals = np.float32(rng.normal(size=4)).tolist()
        temp = [int(x) for x in rng.integers(-50, 100, size=2)]
        msg.motor_state[i] = MotorState_(1, *vals, temperature=temp, vol=np.float32(24.5).item())
        cm = c.motor_state[i]
        cm.mode, cm.vol = 1, 24.5
        cm.q, cm.dq, cm.ddq, cm.tau_est = vals
        cm.temperature[:] = temp
    msg.wireless_remote = [int(x) for x in rng.integers(256, size=40)]
    c.wireless_remote[:] = msg.wireless_remote
    return msg, c


def test_type_names_carry_unitrees_module_path() -> None:
    assert LowCmd_.__idl_typename__ == "unitree_hg.msg.dds_.LowCmd_"
    assert LowState_.__idl_typename__ == "unitree_hg.msg.dds_.LowState_"
    assert MotorCmd_.__idl_typename__ == "unitree_hg.msg.dds_.MotorCmd_"
    assert len(LowCmd_().motor_cmd) == 35 and len(LowState_().motor_state) == 35


def test_c_struct_sizes_and_xcdr1_payload_sizes() -> None:
    assert ctypes.sizeof(CLowCmd) == 1004 and ctypes.sizeof(CLowState) == 2092
    # XCDR1 packs the first motor slot 2 bytes earlier (no struct alignment), + 4 B header
    assert len(LowCmd_().serialize()) == 4 + 1000
    assert len(LowState_().serialize()) == 4 + 2088


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_struct_bytes_equal_the_c_layout(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cmd, c_cmd = _random_cmd(rng)
    state, c_state = _random_state(rng)
    assert struct_bytes(cmd) == bytes(c_cmd)
    assert struct_bytes(state) == bytes(c_state)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crc_matches_the_bitwise_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cmd, c_cmd = _random_cmd(rng)
    state, c_state = _random_state(rng)
    assert message_crc(cmd) == reference_crc(bytes(c_cmd)[:-4])
    assert message_crc(state) == reference_crc(bytes(c_state)[:-4])
    data = rng.integers(256, size=64, dtype=np.uint8).tobytes()
    assert crc32_words(data) == reference_crc(data)


def test_seal_and_check_round_trip_over_serialisation() -> None:
    cmd, _ = _random_cmd(np.random.default_rng(3))
    seal(cmd)
    back = LowCmd_.deserialize(cmd.serialize())
    assert crc_ok(back) and back.crc == cmd.crc
    back.motor_cmd[17].q = back.motor_cmd[17].q + 0.5  # one field changed: the CRC fails
    assert not crc_ok(back)


def test_crc_words_rejects_a_partial_word() -> None:
    with pytest.raises(ValueError, match="4-byte words"):
        crc32_words(b"abc")


@pytest.mark.parametrize("seed", [0, 1])
def test_codec_bytes_equal_the_idl_serialiser_both_ways(seed: int) -> None:
    from teleop_data.robot_dds.codec import (
        MotorArrays,
        StateTemplate,
        decode_command,
        decode_state,
        encode_command,
    )
    from teleop_data.robot_dds.joints import ARM_SLOTS

    rng = np.random.default_rng(seed)
    cols = [np.float32(rng.normal(size=N_MOTORS)).astype(float) for _ in range(5)]
    arrays = MotorArrays(*cols)
    msg = LowCmd_(mode_machine=3)
    for i in range(N_MOTORS):
        msg.motor_cmd[i] = MotorCmd_(1, *(float(c[i]) for c in cols))
    assert encode_command(arrays, mode=1, mode_machine=3) == seal(msg).serialize()
    back, ok = decode_command(msg.serialize())
    assert ok and all(
        np.array_equal(getattr(back, k), c)
        for k, c in zip("q dq tau kp kd".split(), cols, strict=True)
    )

    q, dq, tau = (np.float32(rng.normal(size=14)).astype(float) for _ in range(3))
    raw = StateTemplate.new().encode(1234, ARM_SLOTS, q, dq, tau)
    state = LowState_.deserialize(raw)
    assert crc_ok(state) and state.tick == 1234 and raw == state.serialize()
    assert [state.motor_state[s].q for s in ARM_SLOTS] == q.tolist()
    tick, m, ok = decode_state(raw)
    assert ok and tick == 1234 and np.array_equal(m.dq[ARM_SLOTS], dq)
