"""Wire types matching Unitree's ``unitree_hg`` IDL byte for byte (XCDR1, final, little-endian).

Type names carry the IDL module path (``unitree_hg::msg::dds_::LowCmd_`` on the wire), so a
G1, Unitree's SDKs and Unitree's MuJoCo simulator match these topics. Field order and array
sizes are the IDL's; every struct is ``@final`` with sequential member ids, as Unitree's are.

Serialised payload sizes (after the 4-byte CDR encapsulation header) equal the C struct sizes
that the CRC covers: ``MotorCmd_`` 28 B, ``LowCmd_`` 1004 B, ``MotorState_`` 56 B,
``IMUState_`` 54 B (56 inside ``LowState_``, aligned), ``LowState_`` 2092 B.

No ``from __future__ import annotations`` here: cyclonedds reads the field types at runtime.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct, types
from cyclonedds.idl import annotations as annotate

N_MOTORS = 35
"""Motor slots in every ``unitree_hg`` low-level message (the G1 uses 29, slot 29 is the
arm_sdk weight)."""


def _zeros(n: int, kind=float) -> list:
    return [kind(0)] * n


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorCmd_(IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):
    """One motor's command: ``q`` rad, ``dq`` rad/s, ``tau`` N·m (feed-forward), ``kp``
    N·m/rad, ``kd`` N·m·s/rad; the motor applies τ = kp(q − q̂) + kd(dq − dq̂) + tau."""

    mode: types.uint8 = 0
    q: types.float32 = 0.0
    dq: types.float32 = 0.0
    tau: types.float32 = 0.0
    kp: types.float32 = 0.0
    kd: types.float32 = 0.0
    reserve: types.uint32 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowCmd_(IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):
    """The low-level command (``rt/lowcmd``, or the arms on ``rt/arm_sdk``); ``crc`` is
    :func:`teleop_data.robot_dds.crc.command_crc` of the rest."""

    mode_pr: types.uint8 = 0
    mode_machine: types.uint8 = 0
    motor_cmd: types.array[MotorCmd_, N_MOTORS] = field(
        default_factory=lambda: [MotorCmd_() for _ in range(N_MOTORS)]
    )
    reserve: types.array[types.uint32, 4] = field(default_factory=lambda: _zeros(4, int))
    crc: types.uint32 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorState_(IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):
    """One motor's measured state: ``q`` rad, ``dq`` rad/s, ``ddq`` rad/s², ``tau_est`` N·m,
    ``temperature`` °C (two sensors), ``vol`` V."""

    mode: types.uint8 = 0
    q: types.float32 = 0.0
    dq: types.float32 = 0.0
    ddq: types.float32 = 0.0
    tau_est: types.float32 = 0.0
    temperature: types.array[types.int16, 2] = field(default_factory=lambda: _zeros(2, int))
    vol: types.float32 = 0.0
    sensor: types.array[types.uint32, 2] = field(default_factory=lambda: _zeros(2, int))
    motorstate: types.uint32 = 0
    reserve: types.array[types.uint32, 4] = field(default_factory=lambda: _zeros(4, int))


@dataclass
@annotate.final
@annotate.autoid("sequential")
class IMUState_(IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):
    """Torso IMU: quaternion wxyz, gyroscope rad/s, accelerometer m/s², rpy rad, °C."""

    quaternion: types.array[types.float32, 4] = field(default_factory=lambda: [1.0, 0, 0, 0])
    gyroscope: types.array[types.float32, 3] = field(default_factory=lambda: _zeros(3))
    accelerometer: types.array[types.float32, 3] = field(default_factory=lambda: _zeros(3))
    rpy: types.array[types.float32, 3] = field(default_factory=lambda: _zeros(3))
    temperature: types.int16 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowState_(IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):
    """The low-level state on ``rt/lowstate`` (~500 Hz); ``tick`` counts ms on the robot;
    ``crc`` is :func:`teleop_data.robot_dds.crc.state_crc` of the rest."""

    version: types.array[types.uint32, 2] = field(default_factory=lambda: _zeros(2, int))
    mode_pr: types.uint8 = 0
    mode_machine: types.uint8 = 0
    tick: types.uint32 = 0
    imu_state: IMUState_ = field(default_factory=IMUState_)
    motor_state: types.array[MotorState_, N_MOTORS] = field(
        default_factory=lambda: [MotorState_() for _ in range(N_MOTORS)]
    )
    wireless_remote: types.array[types.uint8, 40] = field(default_factory=lambda: _zeros(40, int))
    reserve: types.array[types.uint32, 4] = field(default_factory=lambda: _zeros(4, int))
    crc: types.uint32 = 0
