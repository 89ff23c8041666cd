"""Where the project's 14 arm joints sit among the G1's 35 ``unitree_hg`` motor slots.

The G1 (29 DoF) numbers its motors legs 0–11, waist 12–14, left arm 15–21, right arm 22–28;
the project's :data:`teleop_lstm_constants.ARM_JOINTS` order (left shoulder pitch … wrist yaw,
then right) is the same order, so the arms are slots 15–28. Slot 29 carries no motor: on
``rt/arm_sdk`` its ``q`` is the weight in [0, 1] that blends the SDK's arm command with the
robot's own controller.
"""

from __future__ import annotations

import numpy as np

ARM_SLOTS: np.ndarray = np.arange(15, 29)
"""(14,) motor slots of the arm joints, in the project's joint order."""
WEIGHT_SLOT = 29
"""``motor_cmd[29].q`` on ``rt/arm_sdk``: 0 the robot's own controller, 1 the SDK's command."""
