"""The policy's half of the observation/action contract: feature keys, dimensions, joint order.

The one definition of these names and sizes. The ``teleop_lstm`` plugin takes them from here (as
LeRobot's own policies take theirs from ``lerobot.utils.constants``), and the core's
``teleop_data.contract`` imports them from here and adds the rest (environment state,
privileged features, packing helpers). A top-level module of the plugin's wheel, not a
submodule of ``lerobot_policy_teleop_lstm``: importing anything inside that package first runs
its ``__init__``, which must register the policy with LeRobot (``lerobot`` and ``torch``, ~10 s
to import), and the core reads these constants in processes that never touch torch. Pure
Python, no imports: see docs/design.md § Plugin.

Units and frames: poses in the robot torso frame (x forward, y left, z up), metres, unit
quaternions wxyz; joints in :data:`ARM_JOINTS` order, rad and rad/s; torques N·m.
"""

from __future__ import annotations

TASKS: tuple[str, ...] = ("pick_place", "door", "bimanual_insert")
"""Task names, in the order of the one-hot in ``observation.task``."""

ARM_SIDES: tuple[str, str] = ("left", "right")
ARM_JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow",
    "wrist_roll",
    "wrist_pitch",
    "wrist_yaw",
)
"""The 7 joints of one arm, shoulder to wrist."""

ARM_JOINTS: tuple[str, ...] = tuple(
    f"{side}_{name}_joint" for side in ARM_SIDES for name in ARM_JOINT_NAMES
)
"""The 14 actuated joints (MJCF names of the Unitree G1) in the order of ``observation.state``
and ``action``: left arm, then right arm."""

N_JOINTS = len(ARM_JOINTS)  # 14

OBS_VR = "observation.vr"
OBS_STATE = "observation.state"
OBS_TASK = "observation.task"
OBS_HAND = "observation.hand"
OBS_EFFORT = "observation.effort"
OBS_DISTURBANCE = "observation.disturbance"
OBS_IK = "observation.ik"
ACTION = "action"

VR_DIM = 2 * (3 + 4)  # per hand: target position (3, m) + quaternion wxyz (4)
STATE_DIM = 2 * N_JOINTS  # joint positions (rad), then velocities (rad/s)
TASK_DIM = len(TASKS) + 2 + 1  # task one-hot, gripper commands in [0, 1] (2), engaged flag
HAND_DIM = 2 * (3 + 4)  # per hand: measured palm position (3, m) + quaternion wxyz (4)
EFFORT_DIM = N_JOINTS  # mean motor torque of the previous control tick (N·m)
DISTURBANCE_DIM = N_JOINTS  # the disturbance observer's external-torque estimate (N·m)
IK_DIM = N_JOINTS  # the IK solution of the VR targets (rad)
ACTION_DIM = 2 * N_JOINTS  # joint position targets (rad), then feed-forward torques (N·m)

POLICY_INPUTS: tuple[str, ...] = (
    OBS_VR,
    OBS_STATE,
    OBS_TASK,
    OBS_HAND,
    OBS_EFFORT,
    OBS_DISTURBANCE,
    OBS_IK,
)
"""The features a policy may read, in this order; everything else in a dataset is not an input.
``observation.hand`` is the palm pose that forward kinematics gives for the measured joint
positions of ``observation.state`` (what the robot's own kinematics reports, never a true pose
the robot could not know); a policy may leave it out (``teleop_lstm``'s ``hand_input``).
``observation.effort`` is the mean torque the motors applied during the previous control tick
(what joint current sensing reports; zeros on an episode's first tick), LeRobot's name for joint
effort; ``teleop_lstm`` reads it with ``effort_input``. ``observation.disturbance`` is the
generalised-momentum observer's estimate of the external joint torque from those two (the
nominal arm model, no privileged state; zeros on an episode's first tick), read with
``disturbance_input``. ``observation.ik`` is the IK (mink) solution of this tick's VR targets,
integrated from the joint command executed the tick before (what ``ik``'s joint target is),
read with ``ik_input`` and by ``action_mode="ik_residual"``."""

POLICY_FEATURE_DIMS: dict[str, int] = {
    OBS_VR: VR_DIM,
    OBS_STATE: STATE_DIM,
    OBS_TASK: TASK_DIM,
    OBS_HAND: HAND_DIM,
    OBS_EFFORT: EFFORT_DIM,
    OBS_DISTURBANCE: DISTURBANCE_DIM,
    OBS_IK: IK_DIM,
    ACTION: ACTION_DIM,
}
"""Length of each policy input and of the action (every one a flat float32 vector)."""
