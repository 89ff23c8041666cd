"""The LeRobot features of a converted dataset: the contract (docs/design.md § Contract) as
float32 vectors with per-dimension names, and the task strings.

The names match the synthetic dataset of the policy plugin, so a policy trained on either sees
the same metadata. Quaternions are wxyz (``qw, qx, qy, qz``), poses in the torso frame, wrenches
in the world frame.
"""

from __future__ import annotations

from teleop_data.contract import (
    ACTION,
    FEATURE_DIMS,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
)
from teleop_data.contract import FEATURE_NAMES as CONTRACT_FEATURE_NAMES

ROBOT_TYPE = "unitree_g1_arms"
"""``robot_type`` in the dataset's info.json."""

TASK_PROMPTS: dict[str, str] = {
    "pick_place": "Pick up the box from the table and place it in the target region.",
    "door": "Open the hinged door by its handle.",
    "bimanual_insert": "Grasp the long rod with both hands and insert it into the slot.",
}
"""The LeRobot ``task`` string of each recorded task (one per episode)."""

# Per-dimension names of every feature live with the contract.
FEATURE_NAMES = CONTRACT_FEATURE_NAMES

FEATURE_ORDER: tuple[str, ...] = (
    OBS_VR,
    OBS_STATE,
    OBS_TASK,
    OBS_HAND,
    OBS_EFFORT,
    OBS_DISTURBANCE,
    OBS_IK,
    OBS_ENV,
    ACTION,
    PRIV_WRENCH,
    PRIV_HAND_POSE,
    PRIV_DYNAMICS,
)

QUAT_SLICES: dict[str, tuple[slice, ...]] = {
    OBS_VR: (slice(3, 7), slice(10, 14)),
    OBS_HAND: (slice(3, 7), slice(10, 14)),
    PRIV_HAND_POSE: (slice(3, 7), slice(10, 14)),
    OBS_ENV: (slice(3, 7), slice(10, 14)),
}
"""Where each feature holds quaternions (slerped, never lerped)."""

for _k, _n in FEATURE_NAMES.items():
    if len(_n) != FEATURE_DIMS[_k]:  # pragma: no cover - a contract change must update this
        raise RuntimeError(f"{_k}: {len(_n)} names for {FEATURE_DIMS[_k]} dimensions")


def dataset_features() -> dict[str, dict]:
    """LeRobot ``features`` for :meth:`LeRobotDataset.create`: float32, shape (D,), names."""
    return {
        k: {"dtype": "float32", "shape": (FEATURE_DIMS[k],), "names": list(FEATURE_NAMES[k])}
        for k in FEATURE_ORDER
    }


def task_prompt(task: str) -> str:
    """The ``task`` string of a recorded task name; raises ValueError for an unknown one."""
    try:
        return TASK_PROMPTS[task]
    except KeyError:
        raise ValueError(
            f"unknown task {task!r} in the recording; known: {', '.join(TASK_PROMPTS)}"
        ) from None
