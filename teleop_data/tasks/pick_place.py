"""``pick_place``: grasp a 0.5 kg box on a table with the right hand and place it in a target
region marked on the table."""

from __future__ import annotations

import mujoco
import numpy as np

from teleop_data.robot import WORLD_CONAFFINITY, WORLD_CONTYPE
from teleop_data.tasks.base import TABLE_TOP_Z, ObjectView, Task, add_table, free_body_pose
from teleop_data.transforms import axis_angle_to_quat, quat_to_mat

BOX_HALF = (0.03, 0.03, 0.05)
"""Box half sizes (m): 6 × 6 × 10 cm, grasped across its y faces."""
BOX_MASS = 0.5
TARGET_RADIUS = 0.04
"""Success: the box centre lies within this distance (m) of the target centre in the xy plane."""
MAX_TILT_RAD = np.deg2rad(15.0)


class PickPlace(Task):
    name = "pick_place"
    max_duration_s = 25.0

    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        add_table(spec)
        box = spec.worldbody.add_body(name="box", pos=[0.4, -0.2, TABLE_TOP_Z + BOX_HALF[2]])
        box.add_freejoint(name="box_free")
        box.add_geom(
            name="box_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(BOX_HALF),
            mass=BOX_MASS,
            rgba=[0.85, 0.3, 0.2, 1],
            contype=WORLD_CONTYPE,
            conaffinity=WORLD_CONAFFINITY,
            friction=[1.0, 0.01, 0.001],
            condim=4,
        )
        # The target marker is a visual disc flush with the table: it has no physics.
        target = spec.worldbody.add_body(
            name="place_target", mocap=True, pos=[0.4, 0.0, TABLE_TOP_Z]
        )
        target.add_geom(
            name="place_target_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[TARGET_RADIUS, 0.0005, 0],
            rgba=[0.2, 0.8, 0.3, 0.5],
            contype=0,
            conaffinity=0,
            group=1,
        )

    def bind(self, model: mujoco.MjModel) -> None:
        self._qadr = int(model.jnt_qposadr[model.joint("box_free").id])
        self._vadr = int(model.jnt_dofadr[model.joint("box_free").id])
        self._mocap = int(model.body_mocapid[model.body("place_target").id])
        self._box_geom = model.geom("box_geom").id
        self._finger_geoms = {model.geom(f"right_finger{k}_geom").id for k in (1, 2)} | {
            model.geom(f"left_finger{k}_geom").id for k in (1, 2)
        }
        self.target_xy = np.array([0.4, 0.0])

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> dict:
        box_xy = np.array([rng.uniform(0.31, 0.36), rng.uniform(-0.24, -0.16)])
        yaw = rng.uniform(-0.25, 0.25)
        self.target_xy = np.array([rng.uniform(0.30, 0.35), rng.uniform(-0.05, 0.03)])
        data.qpos[self._qadr : self._qadr + 3] = [*box_xy, TABLE_TOP_Z + BOX_HALF[2]]
        data.qpos[self._qadr + 3 : self._qadr + 7] = axis_angle_to_quat([0, 0, 1], yaw)
        data.qvel[self._vadr : self._vadr + 6] = 0.0
        data.mocap_pos[self._mocap] = [*self.target_xy, TABLE_TOP_Z]
        return {"box_xy": box_xy.tolist(), "box_yaw": yaw, "target_xy": self.target_xy.tolist()}

    def box_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return free_body_pose(data, self._qadr)

    def box_held(self, data: mujoco.MjData) -> bool:
        """True while any finger touches the box."""
        for i in range(data.ncon):
            c = data.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if self._box_geom in pair and pair & self._finger_geoms:
                return True
        return False

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        p, q = self.box_pose(data)
        in_region = np.linalg.norm(p[:2] - self.target_xy) <= TARGET_RADIUS
        on_table = abs(p[2] - (TABLE_TOP_Z + BOX_HALF[2])) < 0.01
        upright = quat_to_mat(q)[2, 2] >= np.cos(MAX_TILT_RAD)
        at_rest = np.linalg.norm(data.qvel[self._vadr : self._vadr + 3]) < 0.05
        return bool(in_region and on_table and upright and at_rest and not self.box_held(data))

    def view(self, model: mujoco.MjModel, data: mujoco.MjData) -> ObjectView:
        p, q = self.box_pose(data)
        tgt = np.array([*self.target_xy, TABLE_TOP_Z + BOX_HALF[2]])
        return ObjectView(
            poses={"box": (p, q), "target": (tgt, np.array([1.0, 0.0, 0.0, 0.0]))},
            scalars={"box_half_height": BOX_HALF[2], "box_half_width": BOX_HALF[1]},
        )

    def _fill_environment_state(self, model, data, out: np.ndarray) -> None:
        p, q = self.box_pose(data)
        out[0:3] = p
        out[3:7] = q

    def object_mass_kg(self) -> float:
        return BOX_MASS
