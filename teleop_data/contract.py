"""The observation/action contract (docs/design.md § Contract): one definition for the recorder,
the converter, the policy, the environment and the rollout.

The policy's half of it (feature keys, dimensions, task order, joint order) is defined in
:mod:`teleop_lstm_constants`, which ships with the policy plugin so that the plugin stands alone,
and is imported from there; this module adds the features no policy reads and the packing
helpers.

Frames and units: poses are in the robot torso frame (x forward, y left, z up), metres, unit
quaternions wxyz; joint values in the actuated order of :data:`ARM_JOINTS` (left arm then right
arm; :data:`teleop_data.robot.ARM_JOINTS` is the same tuple), rad and rad/s; torques N·m.

Features
--------
``observation.vr`` (14)
    left then right target hand pose as produced by the clutch: position (3) + quaternion (4).
``observation.state`` (28)
    14 arm joint positions, then 14 joint velocities (measured, with encoder noise if enabled).
``observation.task`` (6)
    task one-hot (3, order :data:`TASKS`), left and right gripper commands in [0, 1] (2),
    engaged (1): 1.0 when at least one arm's clutch is engaged.
``observation.hand`` (14)
    left then right palm pose, position (3) + quaternion (4), from forward kinematics of the
    joint positions in ``observation.state`` (so with their encoder noise, if any):
    :class:`teleop_data.hand_kinematics.HandKinematics`. Without noise it equals the true palm
    pose at the start of the tick.
``observation.effort`` (14)
    the mean torque the motors applied during the previous control tick (N·m, after the torque
    limits: what joint current sensing reports; zeros on an episode's first tick). The
    disturbance observer of ``ik_dob`` estimates the external torque from it and the joints.
``observation.disturbance`` (14)
    that estimate (N·m): :class:`teleop_data.dob.DisturbanceFeature` over the episode's
    ``observation.state`` and ``observation.effort`` (the nominal arm, no privileged state;
    zeros on the first tick). Not part of :class:`Observation`: a controller that reads it
    (``policy:PATH`` with ``disturbance_input``) runs the observer itself, and the converter
    runs the same one over the recorded ticks.
``observation.ik`` (14)
    the IK solution (rad) of this tick's accepted VR targets, integrated from the command
    executed the tick before (:class:`teleop_data.ik.ArmIK` as ``ik`` runs it: the joint
    target of ``ik``). Not part of :class:`Observation` either: ``policy:PATH`` with
    ``ik_input`` runs the IK itself, the converter replays it over the recorded ticks.
``action`` (28)
    14 joint position targets (rad), then 14 feed-forward torques (N·m).
``observation.environment_state`` (16)
    box position (3) + quaternion (4), rod position (3) + quaternion (4), door angle (rad),
    door angular velocity (rad/s); the entries of objects absent from the task are zero.
Privileged (dataset and critic only, never a policy input)
    ``privileged.wrench`` (12): true external force (3) and torque (3) at each palm, world frame;
    ``privileged.hand_pose`` (14): true palm poses; ``privileged.dynamics`` (9): the randomised
    dynamics parameters (see :data:`DYNAMICS_PARAMS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from teleop_lstm_constants import (
    ACTION,
    ACTION_DIM,
    ARM_JOINTS,
    DISTURBANCE_DIM,
    EFFORT_DIM,
    HAND_DIM,
    IK_DIM,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    STATE_DIM,
    TASK_DIM,
    TASKS,
    VR_DIM,
)
from teleop_lstm_constants import POLICY_INPUTS as POLICY_INPUTS  # re-exported for the core

ENV_STATE_DIM = 16
WRENCH_DIM = 12
HAND_POSE_DIM = 14
DYNAMICS_PARAMS: tuple[str, ...] = (
    "mass_scale",
    "friction",
    "kp_scale",
    "kd_scale",
    "latency_s",
    "encoder_noise_rad",
    "door_resistance_n",
    "object_mass_kg",
    "damping_scale",
)
"""Names of ``privileged.dynamics`` in order (scales are dimensionless; latency s, encoder
noise amplitude rad, door resistance N at the handle, object mass kg). New names are appended so
existing indices keep their meaning; fill vectors by name through :func:`dynamics_vector`."""
DYNAMICS_DIM = len(DYNAMICS_PARAMS)
DYNAMICS_INDEX: dict[str, int] = {name: i for i, name in enumerate(DYNAMICS_PARAMS)}
"""Name → index into ``privileged.dynamics``."""
DYNAMICS_NOMINAL: dict[str, float] = {
    "mass_scale": 1.0,
    "friction": 1.0,
    "kp_scale": 1.0,
    "kd_scale": 1.0,
    "latency_s": 0.0,
    "encoder_noise_rad": 0.0,
    "door_resistance_n": 0.0,
    "object_mass_kg": 0.0,
    "damping_scale": 1.0,
}
"""Values without randomisation (door resistance and object mass are the task's own)."""
assert tuple(DYNAMICS_NOMINAL) == DYNAMICS_PARAMS


def dynamics_vector(values: dict[str, float] | None = None, **named: float) -> np.ndarray:
    """``privileged.dynamics`` (DYNAMICS_DIM,) from names: the nominal values, overridden by
    ``values`` and keyword arguments. Raises ValueError for a name not in DYNAMICS_PARAMS."""
    merged = dict(DYNAMICS_NOMINAL)
    for name, v in {**(values or {}), **named}.items():
        if name not in DYNAMICS_INDEX:
            raise ValueError(
                f"unknown dynamics parameter {name!r}; valid: {', '.join(DYNAMICS_PARAMS)}"
            )
        merged[name] = float(v)
    return np.array([merged[k] for k in DYNAMICS_PARAMS])


OBS_ENV = "observation.environment_state"
PRIV_WRENCH = "privileged.wrench"
PRIV_HAND_POSE = "privileged.hand_pose"
PRIV_DYNAMICS = "privileged.dynamics"

FEATURE_DIMS: dict[str, int] = {
    OBS_VR: VR_DIM,
    OBS_STATE: STATE_DIM,
    OBS_TASK: TASK_DIM,
    OBS_HAND: HAND_DIM,
    OBS_EFFORT: EFFORT_DIM,
    OBS_DISTURBANCE: DISTURBANCE_DIM,
    OBS_IK: IK_DIM,
    OBS_ENV: ENV_STATE_DIM,
    ACTION: ACTION_DIM,
    PRIV_WRENCH: WRENCH_DIM,
    PRIV_HAND_POSE: HAND_POSE_DIM,
    PRIV_DYNAMICS: DYNAMICS_DIM,
}


def _feature_names() -> dict[str, list[str]]:
    pose = [f"{s}_{c}" for s in ("left", "right") for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    names = {
        OBS_VR: pose,
        OBS_STATE: [f"{j}.pos" for j in ARM_JOINTS] + [f"{j}.vel" for j in ARM_JOINTS],
        OBS_TASK: [*TASKS, "left_gripper", "right_gripper", "engaged"],
        OBS_HAND: pose,
        OBS_EFFORT: [f"{j}.effort" for j in ARM_JOINTS],
        OBS_DISTURBANCE: [f"{j}.tau_ext" for j in ARM_JOINTS],
        OBS_IK: [f"{j}.q_ik" for j in ARM_JOINTS],
        OBS_ENV: [
            *(f"box_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")),
            *(f"rod_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")),
            "door_angle",
            "door_rate",
        ],
        ACTION: [f"{j}.q_target" for j in ARM_JOINTS] + [f"{j}.tau_ff" for j in ARM_JOINTS],
        PRIV_WRENCH: [
            f"{s}_{c}" for s in ("left", "right") for c in ("fx", "fy", "fz", "tx", "ty", "tz")
        ],
        PRIV_HAND_POSE: pose,
        PRIV_DYNAMICS: list(DYNAMICS_PARAMS),
    }
    for k, n in names.items():
        assert len(n) == FEATURE_DIMS[k], (k, len(n))
    return names


FEATURE_NAMES: dict[str, list[str]] = _feature_names()
"""Per-dimension names of every feature, in the contract's order."""


def lerobot_features() -> dict[str, dict]:
    """LeRobot feature specs of the contract: float32, shapes and per-dimension names."""
    return {
        k: {"dtype": "float32", "shape": (FEATURE_DIMS[k],), "names": list(n)}
        for k, n in FEATURE_NAMES.items()
    }


def validate_task(task: str) -> str:
    """Return ``task`` if it is known, else raise ValueError listing the valid names."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    return task


def task_one_hot(task: str) -> np.ndarray:
    """(3,) one-hot of ``task`` in :data:`TASKS` order."""
    v = np.zeros(len(TASKS))
    v[TASKS.index(validate_task(task))] = 1.0
    return v


def pack_vr(target_pos: np.ndarray, target_quat: np.ndarray) -> np.ndarray:
    """(2,3) positions and (2,4) quaternions → ``observation.vr`` (14,)."""
    return np.concatenate([target_pos[0], target_quat[0], target_pos[1], target_quat[1]])


def unpack_vr(vr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``observation.vr`` (…, 14) → positions (…, 2, 3), quaternions (…, 2, 4)."""
    vr = np.asarray(vr)
    if vr.shape[-1] != VR_DIM:
        raise ValueError(f"observation.vr must have last dimension {VR_DIM}, got shape {vr.shape}")
    v = vr.reshape(*vr.shape[:-1], 2, 7)
    return v[..., :3], v[..., 3:]


def pack_hand(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Palm positions (…, 2, 3) m and quaternions (…, 2, 4) → ``observation.hand`` (…, 14):
    left position, left quaternion, right position, right quaternion."""
    pos, quat = np.asarray(pos), np.asarray(quat)
    if pos.shape[-2:] != (2, 3) or quat.shape[-2:] != (2, 4) or pos.shape[:-2] != quat.shape[:-2]:
        raise ValueError(
            f"pack_hand needs positions (…, 2, 3) and quaternions (…, 2, 4) with the same leading "
            f"shape, got {pos.shape} and {quat.shape}"
        )
    return np.concatenate([pos, quat], axis=-1).reshape(*pos.shape[:-2], HAND_DIM)


def pack_state(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """(14,) positions and (14,) velocities → ``observation.state`` (28,)."""
    return np.concatenate([q, qd])


def pack_task(task: str, grippers: np.ndarray, engaged: np.ndarray) -> np.ndarray:
    """``observation.task`` (6,): one-hot, gripper commands (2,), any-arm-engaged flag."""
    return np.concatenate(
        [task_one_hot(task), np.clip(grippers, 0.0, 1.0), [float(np.any(engaged))]]
    )


def split_action(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``action`` (28,) → joint targets (14,), feed-forward torques (14,); checks the shape."""
    a = np.asarray(action, dtype=float)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    return a[:14], a[14:]


@dataclass(frozen=True, slots=True)
class Observation:
    """One control tick's observation: what a controller may see (no privileged values)."""

    vr: np.ndarray  # (14,)
    state: np.ndarray  # (28,)
    task: np.ndarray  # (6,)
    hand: np.ndarray  # (14,) palm poses from forward kinematics of state's joint positions
    environment_state: np.ndarray  # (16,)
    effort: np.ndarray  # (14,) N·m, mean motor torque of the previous tick (zeros at the start)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {
            OBS_VR: self.vr,
            OBS_STATE: self.state,
            OBS_TASK: self.task,
            OBS_HAND: self.hand,
            OBS_EFFORT: self.effort,
            OBS_ENV: self.environment_state,
        }
