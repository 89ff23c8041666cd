"""``door``: push a hinged door open with the left hand against a resistance (0–40 N at the
handle) that the controller does not know."""

from __future__ import annotations

import mujoco
import numpy as np

from teleop_data.robot import WORLD_CONAFFINITY, WORLD_CONTYPE
from teleop_data.tasks.base import ObjectView, Task, add_floor, add_static_box

DOOR_WIDTH = 0.40
DOOR_HALF_THICKNESS = 0.01
DOOR_HEIGHT = 0.45
HANDLE_RADIUS = 0.25
"""Distance (m) from the hinge axis to the handle, where the resistance is quoted."""
OPEN_ANGLE_RAD = 0.35
"""Success: the door is open at least this far (20°)."""
RESISTANCE_RANGE_N = (0.0, 40.0)
DOOR_CENTER_Z = 0.87
"""World height (m) of the door's centre and handle: 3 cm above the torso origin."""


class Door(Task):
    name = "door"
    max_duration_s = 20.0

    def __init__(self) -> None:
        self.resistance = 0.0
        self.hinge_xy = np.array([0.34, -0.03])

    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        w = spec.worldbody
        add_floor(spec)
        # The frame: a post beside the hinge that the door never touches.
        add_static_box(w, "door_post", (0.02, 0.02, 0.3), (0.34, -0.07, DOOR_CENTER_Z))
        door = w.add_body(name="door", pos=[0.34, -0.03, DOOR_CENTER_Z])
        # Axis -z: a positive angle swings the free edge away from the robot (+x).
        door.add_joint(
            name="door_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, -1.0],
            range=[0.0, 1.4],
            damping=0.3,
            frictionloss=0.0,
            armature=0.01,
        )
        door.add_geom(
            name="door_panel",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[DOOR_HALF_THICKNESS, DOOR_WIDTH / 2, DOOR_HEIGHT / 2],
            pos=[DOOR_HALF_THICKNESS, DOOR_WIDTH / 2, 0.0],
            mass=2.0,
            rgba=[0.6, 0.5, 0.35, 1],
            contype=WORLD_CONTYPE,
            conaffinity=WORLD_CONAFFINITY,
            friction=[0.6, 0.01, 0.001],
        )
        door.add_site(name="door_handle", pos=[-0.01, HANDLE_RADIUS, 0.0], size=[0.012, 0, 0])
        door.add_geom(
            name="door_handle_geom",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.012, 0, 0],
            pos=[-0.012, HANDLE_RADIUS, 0.0],
            rgba=[0.8, 0.8, 0.2, 1],
            contype=0,
            conaffinity=0,
            group=1,
        )

    def bind(self, model: mujoco.MjModel) -> None:
        self._jid = model.joint("door_hinge").id
        self._qadr = int(model.jnt_qposadr[self._jid])
        self._vadr = int(model.jnt_dofadr[self._jid])
        self._body = model.body("door").id
        self._post = model.body("world").id
        self._post_geom = model.geom("door_post").id

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> dict:
        self.hinge_xy = np.array([rng.uniform(0.33, 0.35), rng.uniform(-0.05, -0.01)])
        self.resistance = float(rng.uniform(*RESISTANCE_RANGE_N))
        model.body_pos[self._body][:2] = self.hinge_xy
        model.geom_pos[self._post_geom][:2] = self.hinge_xy + [0.0, -0.04]
        # Coulomb friction at the hinge: the handle needs `resistance` newtons to move.
        model.dof_frictionloss[self._vadr] = self.resistance * HANDLE_RADIUS
        data.qpos[self._qadr] = 0.0
        data.qvel[self._vadr] = 0.0
        return {"hinge_xy": self.hinge_xy.tolist(), "resistance_n": self.resistance}

    def angle(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self._qadr])

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        return self.angle(data) >= OPEN_ANGLE_RAD

    def view(self, model: mujoco.MjModel, data: mujoco.MjData) -> ObjectView:
        hinge = np.array([*self.hinge_xy, model.body_pos[self._body][2]])
        return ObjectView(
            poses={"hinge": (hinge, np.array([1.0, 0.0, 0.0, 0.0]))},
            scalars={
                "door_angle": self.angle(data),
                "handle_radius": HANDLE_RADIUS,
                "open_angle": OPEN_ANGLE_RAD,
            },
        )

    def _fill_environment_state(self, model, data, out: np.ndarray) -> None:
        out[14] = self.angle(data)
        out[15] = data.qvel[self._vadr]

    def resistance_n(self) -> float:
        return self.resistance
