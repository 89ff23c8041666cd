"""What every task provides: scene objects, a seeded layout, a success detector, observations."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import mujoco
import numpy as np

from teleop_data.contract import ENV_STATE_DIM
from teleop_data.robot import WORLD_CONAFFINITY, WORLD_CONTYPE

TABLE_TOP_Z = 0.75
"""World height of the table top (m); the pelvis is at 0.793 m, the torso origin at 0.837 m."""


@dataclass
class ObjectView:
    """What an operator can see of the task objects: world-frame poses (m, wxyz) and scalars.

    The simulator converts poses to the torso frame before an operator sees them."""

    poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    scalars: dict[str, float] = field(default_factory=dict)


def add_static_box(
    body: mujoco.MjsBody,
    name: str,
    half: tuple[float, float, float],
    pos: tuple[float, float, float],
    rgba: tuple[float, float, float, float] = (0.55, 0.42, 0.3, 1.0),
) -> mujoco.MjsGeom:
    """A box geom that collides with the robot and the objects."""
    return body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half),
        pos=list(pos),
        rgba=list(rgba),
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
        friction=[1.0, 0.01, 0.001],
    )


def add_floor(spec: mujoco.MjSpec) -> None:
    """A ground plane at z = 0, so that a dropped object comes to rest."""
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2.0, 2.0, 0.05],
        rgba=[0.3, 0.32, 0.35, 1],
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
    )


def add_table(spec: mujoco.MjSpec, x: float = 0.55, half: tuple[float, float] = (0.3, 0.5)) -> None:
    """A 4 cm table top whose upper face is at :data:`TABLE_TOP_Z`, with one leg block."""
    w = spec.worldbody
    add_floor(spec)
    add_static_box(w, "table_top", (half[0], half[1], 0.02), (x, 0.0, TABLE_TOP_Z - 0.02))
    w.add_geom(
        name="table_leg",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.05, 0.05, (TABLE_TOP_Z - 0.04) / 2],
        pos=[x, 0.0, (TABLE_TOP_Z - 0.04) / 2],
        rgba=[0.4, 0.3, 0.2, 1],
        contype=0,
        conaffinity=0,
    )


class Task(ABC):
    """A teleoperation task. Subclasses add objects to the scene spec before it is compiled,
    then bind to the compiled model."""

    name: str = ""
    max_duration_s: float = 30.0
    success_hold_ticks: int = 10
    """The success condition must hold this many consecutive control ticks (0.2 s at 50 Hz)."""

    @abstractmethod
    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, geoms and joints to the robot spec."""

    @abstractmethod
    def bind(self, model: mujoco.MjModel) -> None:
        """Look up ids and addresses in the compiled model."""

    @abstractmethod
    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> dict:
        """Randomise the layout into ``data`` (and per-episode model parameters); returns the
        layout as plain numbers for logs."""

    @abstractmethod
    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        """The instantaneous success condition on true sim state."""

    @abstractmethod
    def view(self, model: mujoco.MjModel, data: mujoco.MjData) -> ObjectView:
        """Object poses (world frame) and scalars an operator can see."""

    def environment_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """``observation.environment_state`` (16,): box pose, rod pose, door angle and rate."""
        out = np.zeros(ENV_STATE_DIM)
        self._fill_environment_state(model, data, out)
        return out

    @abstractmethod
    def _fill_environment_state(
        self, model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray
    ) -> None: ...

    def resistance_n(self) -> float:
        """The task's hidden resistance (door), N; 0 for tasks without one."""
        return 0.0

    def object_mass_kg(self) -> float:
        return 0.0


def free_body_pose(data: mujoco.MjData, qpos_adr: int) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and quaternion (4,) of a free body from its qpos address."""
    return data.qpos[qpos_adr : qpos_adr + 3].copy(), data.qpos[qpos_adr + 3 : qpos_adr + 7].copy()
