"""The gymnasium spaces of one teleop episode, shared by ``G1TeleopEnv`` (``teleop_data.env``)
and the batched env (``teleop_data.vec_env``, which batches them), below both."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from teleop_data.contract import (
    ACTION_DIM,
    EFFORT_DIM,
    ENV_STATE_DIM,
    HAND_DIM,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    STATE_DIM,
    TASK_DIM,
    VR_DIM,
)
from teleop_data.robot import TORQUE_LIMITS


def teleop_spaces(q_lower: np.ndarray, q_upper: np.ndarray) -> tuple[spaces.Dict, spaces.Box]:
    """One episode's (observation space, action space): the contract observations (float32,
    unbounded) and the 28-dim action, joint targets within the joint range ``q_lower``/``q_upper``
    (14, rad) and feed-forward torques within the torque limits (N·m)."""
    box = lambda n: spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
    obs = spaces.Dict(
        {
            OBS_VR: box(VR_DIM),
            OBS_STATE: box(STATE_DIM),
            OBS_TASK: box(TASK_DIM),
            OBS_HAND: box(HAND_DIM),
            OBS_EFFORT: box(EFFORT_DIM),
            OBS_ENV: box(ENV_STATE_DIM),
        }
    )
    low = np.concatenate([q_lower, -TORQUE_LIMITS]).astype(np.float32)
    high = np.concatenate([q_upper, TORQUE_LIMITS]).astype(np.float32)
    return obs, spaces.Box(low, high, (ACTION_DIM,), np.float32)
