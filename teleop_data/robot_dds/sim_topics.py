"""Sim-only DDS topics between the teleop loop and the DDS sim robot (never on a G1).

A G1's ``rt/lowstate`` carries the robot's joints, nothing about the world around it, and
``rt/arm_sdk`` carries the arms, not the hands (a G1's hands, when fitted, have their own
topics and types). Against the sim robot two topics of the project's own close that gap, so an
episode over DDS sees the same scene as one in process:

- ``sim/scene`` (sim robot → loop, 100 Hz, with that state's ``rt/lowstate`` tick): the sim
  robot's whole MuJoCo ``qpos`` / ``qvel`` (objects, door, fingers, arms). The loop's twin
  copies everything but the arm joints from it (those still come from ``rt/lowstate``).
- ``sim/grippers`` (loop → sim robot, every tick once a ``sim/scene`` was seen): the two
  gripper closures in [0, 1] that the twin's scene would apply in process.

The type names live in the module ``teleop_sim`` so nothing of Unitree's can match them. A loop
that never hears ``sim/scene`` (a real G1) publishes nothing on ``sim/grippers``.

No ``from __future__ import annotations`` here: cyclonedds reads the field types at runtime.
"""

from dataclasses import dataclass, field

import numpy as np
from cyclonedds.idl import IdlStruct, types
from cyclonedds.idl import annotations as annotate

SIM_SCENE_TOPIC = "sim/scene"
SIM_GRIPPERS_TOPIC = "sim/grippers"


@dataclass
@annotate.final
@annotate.autoid("sequential")
class SimScene_(IdlStruct, typename="teleop_sim.msg.SimScene_"):
    """The sim robot's MuJoCo state: ``tick`` ms (as its ``rt/lowstate``), ``qpos`` (nq,) and
    ``qvel`` (nv,) in MuJoCo's units (m, rad, quaternions wxyz; m/s, rad/s)."""

    tick: types.uint32 = 0
    qpos: types.sequence[types.float64] = field(default_factory=list)
    qvel: types.sequence[types.float64] = field(default_factory=list)


@dataclass
@annotate.final
@annotate.autoid("sequential")
class SimGrippers_(IdlStruct, typename="teleop_sim.msg.SimGrippers_"):
    """Gripper closures (left, right) in [0, 1]: 0 open, 1 closed."""

    closure: types.array[types.float64, 2] = field(default_factory=lambda: [0.0, 0.0])


def encode_scene(tick: int, qpos: np.ndarray, qvel: np.ndarray) -> bytes:
    """Wire bytes of a :class:`SimScene_`."""
    msg = SimScene_(
        tick & 0xFFFFFFFF, np.asarray(qpos, float).tolist(), np.asarray(qvel, float).tolist()
    )
    return msg.serialize()


def decode_scene(raw: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """``tick`` ms, ``qpos``, ``qvel`` of :class:`SimScene_` wire bytes. Raises ValueError
    (or the deserialiser's own error) for bytes that are not one."""
    msg = SimScene_.deserialize(raw)
    return int(msg.tick), np.asarray(msg.qpos, dtype=float), np.asarray(msg.qvel, dtype=float)


def encode_grippers(closure: np.ndarray) -> bytes:
    """Wire bytes of a :class:`SimGrippers_`, closures clipped to [0, 1] (non-finite: 0)."""
    c = np.nan_to_num(np.asarray(closure, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    return SimGrippers_(np.clip(c, 0.0, 1.0).tolist()).serialize()


def decode_grippers(raw: bytes) -> np.ndarray:
    """(2,) closures of :class:`SimGrippers_` wire bytes, clipped to [0, 1] (non-finite: 0)."""
    c = np.asarray(SimGrippers_.deserialize(raw).closure, dtype=float)
    return np.clip(np.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)


def always_valid(raw: bytes) -> bool:
    """The sim-only topics carry no CRC: an :class:`~teleop_data.robot_dds.transport.Inbox`
    check that accepts every sample (decoding validates it)."""
    return True
