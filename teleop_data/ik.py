"""Differential IK for both G1 arms with mink.

Tasks: a FrameTask per palm site (Levenberg–Marquardt damping near 1 keeps an unreachable target
from making the solution oscillate), a PostureTask towards the home pose. Limits: joint ranges,
joint speeds, and collision avoidance between each hand and the torso. The IK integrates in
command space: its configuration is the previous solution, not the measured joints, so the PD's
tracking error does not feed back into the targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from teleop_data.robot import ARM_JOINTS, CONTROL_DT, HOME_Q, PALM_SITES, arm_ik_model


@dataclass(frozen=True)
class IKConfig:
    """Costs, damping and limits of the IK. Units: cost weights per m / per rad, rad/s."""

    position_cost: float = 1.0
    orientation_cost: float = 0.3
    lm_damping: float = 1.0
    posture_cost: float = 1e-2
    max_joint_speed: float = 4.0
    iterations: int = 1
    solver_damping: float = 1e-3
    hand_torso_min_distance: float = 0.02

    def __post_init__(self) -> None:
        for name in (
            "position_cost",
            "orientation_cost",
            "lm_damping",
            "posture_cost",
            "solver_damping",
            "hand_torso_min_distance",
        ):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"IKConfig.{name} must be finite and ≥ 0, got {v}")
        if not self.max_joint_speed > 0:
            raise ValueError(
                f"IKConfig.max_joint_speed must be > 0 rad/s, got {self.max_joint_speed}"
            )
        if self.iterations < 1:
            raise ValueError(f"IKConfig.iterations must be ≥ 1, got {self.iterations}")


class ArmIK:
    """Solves for the 14 arm joint targets that bring both palms to torso-frame targets.

    The kinematic model has the torso fixed exactly as in the scenes, so its world frame equals
    the scenes' world frame; targets are given in the torso frame and shifted here.
    """

    def __init__(self, config: IKConfig | None = None) -> None:
        self.config = c = config or IKConfig()
        self.model = arm_ik_model()
        assert tuple(self.model.joint(i).name for i in range(self.model.njnt)) == ARM_JOINTS
        self.configuration = mink.Configuration(self.model)
        self.hand_tasks = [
            mink.FrameTask(
                s,
                "site",
                position_cost=c.position_cost,
                orientation_cost=c.orientation_cost,
                lm_damping=c.lm_damping,
            )
            for s in PALM_SITES
        ]
        self.posture = mink.PostureTask(self.model, cost=c.posture_cost)
        self.posture.set_target(HOME_Q)
        torso_geoms = mink.get_body_geom_ids(self.model, self.model.body("torso_link").id)
        pairs = [
            (mink.get_body_geom_ids(self.model, self.model.body(f"{s}_gripper").id), torso_geoms)
            for s in ("left", "right")
        ]
        self.limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, {j: c.max_joint_speed for j in ARM_JOINTS}),
            mink.CollisionAvoidanceLimit(
                self.model,
                pairs,
                minimum_distance_from_collisions=c.hand_torso_min_distance,
                collision_detection_distance=0.05,
            ),
        ]
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        torso = self.model.body("torso_link").id
        self._torso_pos = d.xpos[torso].copy()
        self._torso_quat = d.xquat[torso].copy()
        self._tasks = [*self.hand_tasks, self.posture]
        self._task_on = [True, True]
        self.reset(HOME_Q)

    def reset(self, q: np.ndarray) -> None:
        """Restart the command-space integration from joint positions ``q`` (14,)."""
        self.configuration.update(np.asarray(q, dtype=float).copy())

    def follow(self, q_command: np.ndarray) -> None:
        """Told the joint command that reached the motors (14,) rad: where the safety layer
        changed the solution, the integration restarts from what was executed."""
        if not np.array_equal(q_command, self.configuration.q):
            self.reset(q_command)

    @property
    def q(self) -> np.ndarray:
        """The current IK solution (14,) rad."""
        return self.configuration.q.copy()

    def palm_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Palm poses of the current solution in the torso frame: (2,3), (2,4)."""
        pos = np.empty((2, 3))
        quat = np.empty((2, 4))
        qt_inv = np.array([self._torso_quat[0], *(-self._torso_quat[1:])])
        for k, s in enumerate(PALM_SITES):
            t = self.configuration.get_transform_frame_to_world(s, "site")
            p = t.translation() - self._torso_pos
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, qt_inv)
            pos[k] = rot.reshape(3, 3) @ p
            mujoco.mju_mulQuat(quat[k], qt_inv, t.rotation().wxyz)
        return pos, quat

    def solve(
        self,
        target_pos: np.ndarray,
        target_quat: np.ndarray,
        active: np.ndarray | None = None,
        dt: float = CONTROL_DT,
    ) -> np.ndarray:
        """Advance the solution one control period towards torso-frame palm targets.

        Args:
            target_pos: (2,3) m. target_quat: (2,4) wxyz.
            active: (2,) bool; an inactive arm keeps its joints (its task cost is zeroed).
            dt: s, the period the joint-speed limit applies to.
        Returns:
            joint targets (14,) rad.
        """
        c = self.config
        tq = np.empty(4)
        for k, task in enumerate(self.hand_tasks):
            on = True if active is None else bool(active[k])
            if on != self._task_on[k]:
                task.set_position_cost(c.position_cost if on else 0.0)
                task.set_orientation_cost(c.orientation_cost if on else 0.0)
                self._task_on[k] = on
            mujoco.mju_mulQuat(tq, self._torso_quat, np.asarray(target_quat[k], dtype=float))
            world_p = self._torso_pos + _rotate(self._torso_quat, target_pos[k])
            task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(tq), world_p))
        frozen = None if active is None else ~np.repeat(np.asarray(active, bool), 7)
        q_before = self.configuration.q.copy()
        h = dt / c.iterations
        for _ in range(c.iterations):
            v = mink.solve_ik(
                self.configuration,
                self._tasks,
                h,
                solver="daqp",
                damping=c.solver_damping,
                limits=self.limits,
            )
            if frozen is not None:
                v[frozen] = 0.0
            self.configuration.integrate_inplace(v, h)
        q = self.configuration.q
        if frozen is not None and frozen.any():
            q = q.copy()
            q[frozen] = q_before[frozen]
            self.configuration.update(q)
        return self.configuration.q.copy()


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=float), q)
    return out
