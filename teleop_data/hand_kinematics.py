"""``observation.hand``: palm poses from the measured joint positions (forward kinematics).

The robot knows its joint angles and its own kinematic model, so the pose of each palm that these
imply is an observation it has, whatever noise the encoders add; the true pose (contacts, link
flex, the noise itself) stays privileged (``privileged.hand_pose``). One definition for the
environment (:class:`teleop_data.env.G1TeleopEnv`, :class:`teleop_data.vec_env.G1TeleopVecEnv`
with encoder noise) and the converter (``observation.hand`` of every dataset frame from its
``observation.state``). Why a policy gets it: docs/design.md § Policy, "observation.hand".

Frames and units: torso frame (x forward, y left, z up), metres, unit quaternions wxyz as MuJoCo's
``mju_mat2Quat`` returns them (the same numbers as :meth:`teleop_data.sim.TeleopSim.hand_poses`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from teleop_data.contract import ARM_JOINTS, pack_hand
from teleop_data.robot import RobotIndex, build_robot_spec

N_JOINTS = len(ARM_JOINTS)


class HandKinematics:
    """Forward kinematics of the G1 arms alone (no task objects): joint positions → palm poses
    in the torso frame. The torso is fixed in every scene, so the result does not depend on the
    task."""

    def __init__(self) -> None:
        self.model = build_robot_spec(visual=False).compile()
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        mujoco.mj_kinematics(self.model, self.data)
        ix = self.index
        self._torso_pos = self.data.xpos[ix.torso_body].copy()
        self._torso_rt = self.data.xmat[ix.torso_body].reshape(3, 3).T.copy()

    def poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (n, 14) rad in ``ARM_JOINTS`` order → palm positions (n, 2, 3) m and
        quaternions (n, 2, 4) wxyz, torso frame."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != N_JOINTS:
            raise ValueError(
                f"HandKinematics.poses needs q of shape (n, {N_JOINTS}), got {q.shape}"
            )
        m, d, ix = self.model, self.data, self.index
        n = len(q)
        pos = np.empty((n, 2, 3))
        quat = np.empty((n, 2, 4))
        for i in range(n):
            d.qpos[ix.qpos] = q[i]
            mujoco.mj_kinematics(m, d)
            pos[i] = (d.site_xpos[ix.palm_sites] - self._torso_pos) @ self._torso_rt.T
            for k in range(2):
                r = self._torso_rt @ d.site_xmat[ix.palm_sites[k]].reshape(3, 3)
                mujoco.mju_mat2Quat(quat[i, k], r.ravel())
        return pos, quat

    def observation(self, q: np.ndarray) -> np.ndarray:
        """Joint positions (n, 14) rad → ``observation.hand`` (n, 14)."""
        return pack_hand(*self.poses(q))
