"""Controllers that turn an observation into a joint command: IK+PD, IK+PD with gravity
compensation, and the hook for a learned policy checkpoint.

Every controller returns ``(q_target (14,), tau_ff (14,))``; the loop passes it through the safety
layer before the motor PD.
"""

from __future__ import annotations

from typing import Protocol

import mujoco
import numpy as np

from teleop_data.contract import Observation, unpack_vr
from teleop_data.ik import ArmIK, IKConfig
from teleop_data.robot import GRIPPER_OPEN_M, RobotIndex, build_robot_spec

CONTROLLERS: tuple[str, ...] = ("ik", "ik_gravity", "policy:PATH")


class Controller(Protocol):
    """A per-tick controller. ``active`` (2,) says which arms follow their targets this tick
    (clutch engaged and input accepted); an inactive arm must hold its joints."""

    name: str

    def reset(self, q: np.ndarray) -> None: ...

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def sync(self, q_command: np.ndarray) -> None:
        """Told the command that actually went to the motors (after the safety layer)."""
        ...


class GravityModel:
    """Gravity torques of the nominal robot (grippers included, payload unknown)."""

    def __init__(self) -> None:
        self.model = build_robot_spec(visual=False).compile()
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        self.data.qpos[self.index.finger_qpos.ravel()] = GRIPPER_OPEN_M
        self._out = np.zeros(self.model.nv)

    def torques(self, q: np.ndarray) -> np.ndarray:
        """g(q) (14,) N·m for arm joint positions ``q`` (14,) rad, at zero velocity."""
        m, d = self.model, self.data
        d.qpos[self.index.qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_rne(m, d, 0, self._out)
        return self._out[self.index.dof].copy()


class IKController:
    """IK (mink) to joint targets; τ_ff = 0 (the paper's baseline) or gravity compensation."""

    def __init__(self, gravity_compensation: bool = False, ik: IKConfig | None = None) -> None:
        self.name = "ik_gravity" if gravity_compensation else "ik"
        self.ik = ArmIK(ik)
        self.gravity = GravityModel() if gravity_compensation else None

    def reset(self, q: np.ndarray) -> None:
        self.ik.reset(q)

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = unpack_vr(obs.vr)
        q_target = self.ik.solve(pos, quat, active=active)
        if self.gravity is None:
            tau = np.zeros(14)
        else:
            tau = self.gravity.torques(obs.state[:14])
        return q_target, tau

    def sync(self, q_command: np.ndarray) -> None:
        if not np.array_equal(q_command, self.ik.configuration.q):
            self.ik.reset(q_command)


def make_controller(spec: str) -> Controller:
    """``ik``, ``ik_gravity`` or ``policy:PATH`` (a LeRobot ``pretrained_model`` folder).

    Raises ValueError naming the valid choices for anything else.
    """
    if spec == "ik":
        return IKController(False)
    if spec == "ik_gravity":
        return IKController(True)
    if spec.startswith("policy:"):
        path = spec.removeprefix("policy:")
        if not path:
            raise ValueError("policy controller needs a path: policy:PATH/TO/pretrained_model")
        return load_policy_controller(path)
    raise ValueError(f"unknown controller {spec!r}; valid: {', '.join(CONTROLLERS)}")


def load_policy_controller(path: str) -> Controller:
    """Load a LeRobot policy checkpoint as a controller (through LeRobot's factory, so the core
    never imports ``policies/``)."""
    raise NotImplementedError(
        f"policy controllers ({path}) need the teleop_lstm LeRobot plugin, which is not part of "
        "this build yet; use --controller ik or ik_gravity"
    )
