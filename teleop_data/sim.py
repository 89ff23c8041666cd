"""The simulator: one task scene, the motor-level PD, palm forces, and the torso-frame views.

One control tick (50 Hz) = :attr:`TeleopSim.substeps` physics steps (250 Hz). Per tick the PD
receives a joint target and a feed-forward torque; inside the tick the target ramps linearly
from the previous one (the PD actuators' integrator state carries it), so the motor law at every
substep is

    τ = clip(Kp (q*(t) − q) + Kd (q̇* − q̇) + b(τ_ff, q̇), ±τ_lim),   q̇* = (q*_k − q*_{k−1}) / Δt,

where ``b`` (:func:`teleop_data.safety.bound_feedforward`), evaluated at every substep from the
joint velocities then, keeps τ_ff from driving a joint past the safety layer's speed limit
(a zero τ_ff, the IK's, passes unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from teleop_data.contract import DYNAMICS_NOMINAL
from teleop_data.forces import ForceConfig, ForceProfile, apply_palm_forces, palm_force_limits
from teleop_data.robot import (
    CONTROL_DT,
    GRIPPER_OPEN_M,
    HOME_Q,
    TORQUE_LIMITS,
    PDGains,
    RobotIndex,
    build_robot_spec,
)
from teleop_data.safety import ArmInertia, SafetyConfig, bound_feedforward
from teleop_data.tasks import ObjectView, Task, make_task


@dataclass
class TickResult:
    """What one control tick produced, from true sim state."""

    tau: np.ndarray  # (14,) mean motor torque over the substeps, N·m
    forces: np.ndarray  # (2,3) external force at each palm at the tick's end, N (world)


@dataclass
class SceneState:
    """A snapshot an operator reasons about: torso-frame hand and object poses."""

    t: float
    hand_pos: np.ndarray  # (2,3)
    hand_quat: np.ndarray  # (2,4)
    objects: ObjectView = field(default_factory=ObjectView)


def scene_model(task: str, *, visual: bool = False) -> mujoco.MjModel:
    """The compiled model of ``task``'s scene (default PD gains), as :class:`TeleopSim` builds
    it, without the simulation around it (a viewer needs only the geometry)."""
    spec = build_robot_spec(visual=visual, gains=PDGains())
    make_task(task).add_to_spec(spec)
    return spec.compile()


class TeleopSim:
    """A G1 upper-body scene for one task.

    Args:
        task: task name or instance.
        visual: keep the visual meshes (viewer/Rerun); the physics is the same either way.
        gains: motor PD gains.
        force: external force settings for the palms.
    """

    def __init__(
        self,
        task: str | Task,
        *,
        visual: bool = False,
        gains: PDGains | None = None,
        force: ForceConfig | None = None,
    ) -> None:
        self.task = make_task(task) if isinstance(task, str) else task
        self.gains = gains or PDGains()
        spec = build_robot_spec(visual=visual, gains=self.gains)
        self.task.add_to_spec(spec)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        self.task.bind(self.model)
        self.substeps = int(round(CONTROL_DT / self.model.opt.timestep))
        self.kp, self.kd = self.gains.arrays()
        self.force_config = force or ForceConfig()
        self._torso_pos = np.zeros(3)
        self._torso_rt = np.eye(3)
        self._prev_target = HOME_Q.copy()
        self._profiles: list[ForceProfile] = []
        self.f_max = np.zeros((2, 3))
        self.t = 0.0
        self._tau_acc = np.zeros(self.model.nv)
        self._forces = np.zeros((2, 3))
        self._quat = np.zeros(4)
        self._hand_cache: tuple[np.ndarray, np.ndarray] | None = None
        self.max_joint_speed = SafetyConfig().max_joint_speed
        """rad/s, the τ_ff speed bound (TeleopLoop sets it from its SafetyConfig)."""
        self._arm_inertia = ArmInertia(self.model, self.index.dof)

    # ----------------------------------------------------------------------------- episode
    def reset(self, seed: int | np.random.Generator) -> dict:
        """Home pose, seeded task layout and force profiles; returns the layout."""
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        m, d, ix = self.model, self.data, self.index
        mujoco.mj_resetData(m, d)
        d.qpos[ix.qpos] = HOME_Q
        d.act[ix.act_state] = HOME_Q
        d.ctrl[ix.fingers.ravel()] = GRIPPER_OPEN_M
        d.qpos[ix.finger_qpos.ravel()] = GRIPPER_OPEN_M
        layout = self.task.reset(m, d, rng)
        mujoco.mj_forward(m, d)
        self._hand_cache = None
        self._torso_pos = d.xpos[ix.torso_body].copy()
        self._torso_rt = d.xmat[ix.torso_body].reshape(3, 3).T.copy()
        self.f_max = np.stack(
            [
                palm_force_limits(
                    m,
                    d,
                    ix.palm_sites[k],
                    ix.dof[7 * k : 7 * k + 7],
                    TORQUE_LIMITS[7 * k : 7 * k + 7],
                )
                for k in range(2)
            ]
        )
        force_rng = np.random.default_rng(rng.integers(2**63))
        self._profiles = [
            ForceProfile(self.force_config, self.f_max[k], force_rng) for k in range(2)
        ]
        self._prev_target = HOME_Q.copy()
        self._forces[:] = 0.0
        self.t = 0.0
        return layout

    def dynamics(self) -> dict[str, float]:
        """This episode's ``privileged.dynamics`` by name (:data:`~teleop_data.contract.
        DYNAMICS_PARAMS`): nominal physics (no randomisation in the single-episode sim), the PD
        gain scales against :class:`PDGains`' defaults, the task's door resistance (N) and
        object mass (kg)."""
        ref_kp, ref_kd = PDGains().arrays()
        out = dict(DYNAMICS_NOMINAL)
        out["kp_scale"] = float(np.mean(self.kp / ref_kp))
        out["kd_scale"] = float(np.mean(self.kd / ref_kd))
        out["door_resistance_n"] = float(self.task.resistance_n())
        out["object_mass_kg"] = float(self.task.object_mass_kg())
        return out

    def set_force_alpha(self, alpha: float) -> None:
        """Curriculum hook: change α of both palms' profiles (next hold)."""
        for p in self._profiles:
            p.set_alpha(alpha)

    # ----------------------------------------------------------------------------- stepping
    def step(self, q_target: np.ndarray, tau_ff: np.ndarray, grippers: np.ndarray) -> TickResult:
        """Advance one control tick with joint targets (14,) rad, feed-forward torques (14,) N·m
        and gripper closures (2,) in [0, 1]. The inputs must already be safe (finite, in range)."""
        m, d, ix = self.model, self.data, self.index
        rate = (q_target - self._prev_target) / CONTROL_DT
        d.act[ix.act_state] = self._prev_target
        d.ctrl[ix.act_pd] = rate
        d.ctrl[ix.act_ff] = tau_ff + self.kd * rate
        opening = GRIPPER_OPEN_M * (1.0 - np.clip(grippers, 0.0, 1.0))
        d.ctrl[ix.fingers[:, 0]] = opening
        d.ctrl[ix.fingers[:, 1]] = opening
        acc = self._tau_acc
        acc[:] = 0.0
        forces_on = self.force_config.active
        h = m.opt.timestep
        bound_ff = bool(tau_ff.any())
        for k in range(self.substeps):
            if bound_ff:
                if k == 0:  # the inertia of the pose at the tick's start, for its substeps
                    mujoco.mj_crb(m, d)  # (forward_kinematics set cinert)
                    inv_inertia = self._arm_inertia.inverse(d.M)
                tau = bound_feedforward(
                    tau_ff, d.qvel[ix.dof], inv_inertia, TORQUE_LIMITS, self.max_joint_speed, h
                )
                d.ctrl[ix.act_ff] = tau + self.kd * rate
            if forces_on:
                t = self.t + k * h
                for s in range(2):
                    self._forces[s] = self._profiles[s].force(t)
                apply_palm_forces(m, d, self._forces, ix.palm_sites, ix.hand_bodies)
            mujoco.mj_step(m, d)
            acc += d.qfrc_actuator
        # mj_step leaves poses from before its integration: refresh them for the readers, and
        # the com-based quantities mj_applyFT's Jacobian uses at the next tick's first substep.
        self.forward_kinematics()
        self._prev_target = q_target.copy()
        self.t += CONTROL_DT
        return TickResult(tau=acc[ix.dof] / self.substeps, forces=self._forces.copy())

    def release(self) -> None:
        """Hand the arms back at an episode's end or a stop. A robot backend ramps its command
        weight to 0 here (:class:`teleop_data.robot_dds.backend.DdsRobot`); the simulator has
        nothing to release."""

    def link_state(self) -> np.ndarray | None:
        """(5,) what a robot backend's link saw this tick (``TickRecord.link``); None here."""
        return None

    def close(self) -> None:
        """Free what the backend holds (a robot backend's DDS link); nothing in the simulator."""

    def forward_kinematics(self) -> None:
        """Recompute poses (and com quantities) from ``data.qpos``; call after editing it."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        self._hand_cache = None

    # ----------------------------------------------------------------------------- reading
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True arm joint positions (14,) rad and velocities (14,) rad/s."""
        return self.data.qpos[self.index.qpos].copy(), self.data.qvel[self.index.dof].copy()

    def to_torso(self, p_world: np.ndarray) -> np.ndarray:
        """World point (3,) → torso frame."""
        return self._torso_rt @ (p_world - self._torso_pos)

    def to_torso_quat(self, q_world: np.ndarray) -> np.ndarray:
        """World orientation (4,) wxyz → torso frame."""
        mujoco.mju_mat2Quat(self._quat, (self._torso_rt @ _quat_mat(q_world)).ravel())
        return self._quat.copy()

    def hand_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """True palm poses in the torso frame: positions (2,3) m, quaternions (2,4) wxyz."""
        if self._hand_cache is None:
            self._hand_cache = self._compute_hand_poses()
        pos, quat = self._hand_cache
        return pos.copy(), quat.copy()

    def _compute_hand_poses(self) -> tuple[np.ndarray, np.ndarray]:
        d, ix = self.data, self.index
        pos = (d.site_xpos[ix.palm_sites] - self._torso_pos) @ self._torso_rt.T
        quat = np.empty((2, 4))
        for k in range(2):
            r = self._torso_rt @ d.site_xmat[ix.palm_sites[k]].reshape(3, 3)
            mujoco.mju_mat2Quat(quat[k], r.ravel())
        return pos, quat

    def scene_state(self) -> SceneState:
        """Hands and task objects in the torso frame, at the current time."""
        pos, quat = self.hand_poses()
        view = self.task.view(self.model, self.data)
        view = ObjectView(
            poses={
                k: (self.to_torso(p), self.to_torso_quat(q)) for k, (p, q) in view.poses.items()
            },
            scalars=dict(view.scalars),
        )
        return SceneState(t=self.t, hand_pos=pos, hand_quat=quat, objects=view)

    def success(self) -> bool:
        return self.task.success(self.model, self.data)

    def environment_state(self) -> np.ndarray:
        """``observation.environment_state`` (16,), object poses in the torso frame."""
        out = self.task.environment_state(self.model, self.data)
        for a in (0, 7):
            if out[a + 3] != 0.0 or out[a + 4] != 0.0 or out[a + 5] != 0.0 or out[a + 6] != 0.0:
                out[a : a + 3] = self.to_torso(out[a : a + 3])
                out[a + 3 : a + 7] = self.to_torso_quat(out[a + 3 : a + 7])
        return out

    def wrench(self) -> np.ndarray:
        """``privileged.wrench`` (12,): force (3) and torque (3, zero: pure forces) per palm."""
        out = np.zeros(12)
        out[0:3] = self._forces[0]
        out[6:9] = self._forces[1]
        return out


def _quat_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)
