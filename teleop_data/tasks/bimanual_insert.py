"""``bimanual_insert``: grasp a long rod with both hands, lift it off its supports and insert it
into a slot (a U-channel) on the table."""

from __future__ import annotations

import mujoco
import numpy as np

from teleop_data.robot import WORLD_CONAFFINITY, WORLD_CONTYPE
from teleop_data.tasks.base import (
    TABLE_TOP_Z,
    ObjectView,
    Task,
    add_static_box,
    add_table,
    free_body_pose,
)
from teleop_data.transforms import axis_angle_to_quat, quat_to_mat

ROD_RADIUS = 0.015
ROD_HALF_LENGTH = 0.28
ROD_MASS = 0.3
SUPPORT_Y = 0.25
SUPPORT_TOP_Z = TABLE_TOP_Z + 0.065
SLOT_HALF_WIDTH = 0.0225
"""Half the channel width (m): 7.5 mm of clearance on each side of the 3 cm rod."""
SLOT_HALF_LENGTH = 0.08
SLOT_FLOOR_Z = TABLE_TOP_Z + 0.03
SLOT_WALL_TOP_Z = SLOT_FLOOR_Z + 0.05
MAX_YAW_RAD = np.deg2rad(15.0)


class BimanualInsert(Task):
    name = "bimanual_insert"
    max_duration_s = 30.0

    def __init__(self) -> None:
        self.slot_xy = np.array([0.30, 0.0])

    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        add_table(spec)
        w = spec.worldbody
        # Two cradles hold the rod's ends: a block with a lip in front of and behind the rod,
        # so the round rod cannot roll away before it is grasped.
        h = (SUPPORT_TOP_Z - TABLE_TOP_Z) / 2
        lip_x = ROD_RADIUS + 0.003 + 0.005
        for k, y in (("l", SUPPORT_Y), ("r", -SUPPORT_Y)):
            cradle = w.add_body(name=f"cradle_{k}", pos=[0.375, y, TABLE_TOP_Z])
            add_static_box(cradle, f"support_{k}", (0.03, 0.02, h), (0.0, 0.0, h))
            for j, sx in (("front", 1.0), ("back", -1.0)):
                add_static_box(
                    cradle,
                    f"support_{k}_{j}",
                    (0.005, 0.02, 0.005),
                    (sx * lip_x, 0.0, 2 * h + 0.005),
                )
        slot = w.add_body(name="slot", pos=[0.30, 0.0, TABLE_TOP_Z])
        gray = (0.45, 0.45, 0.5, 1.0)
        base_h = (SLOT_FLOOR_Z - TABLE_TOP_Z) / 2
        add_static_box(slot, "slot_floor", (0.05, SLOT_HALF_LENGTH, base_h), (0, 0, base_h), gray)
        wall_h = (SLOT_WALL_TOP_Z - SLOT_FLOOR_Z) / 2
        for k, s in (("front", 1.0), ("back", -1.0)):
            add_static_box(
                slot,
                f"slot_wall_{k}",
                (0.01, SLOT_HALF_LENGTH, wall_h),
                (s * (SLOT_HALF_WIDTH + 0.01), 0, 2 * base_h + wall_h),
                gray,
            )
        rod = w.add_body(name="rod", pos=[0.375, 0.0, SUPPORT_TOP_Z + ROD_RADIUS])
        rod.add_freejoint(name="rod_free")
        rod.add_geom(
            name="rod_geom",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[ROD_RADIUS, ROD_HALF_LENGTH, 0],
            quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0],  # capsule axis along world y
            mass=ROD_MASS,
            rgba=[0.2, 0.4, 0.85, 1],
            contype=WORLD_CONTYPE,
            conaffinity=WORLD_CONAFFINITY,
            friction=[1.0, 0.01, 0.001],
            condim=4,
        )

    def bind(self, model: mujoco.MjModel) -> None:
        self._qadr = int(model.jnt_qposadr[model.joint("rod_free").id])
        self._vadr = int(model.jnt_dofadr[model.joint("rod_free").id])
        self._slot = model.body("slot").id
        self._cradles = [model.body(f"cradle_{k}").id for k in ("l", "r")]

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> dict:
        rod_x = rng.uniform(0.36, 0.39)
        rod_y = rng.uniform(-0.02, 0.02)
        self.slot_xy = np.array([rng.uniform(0.29, 0.31), rng.uniform(-0.02, 0.02)])
        for b in self._cradles:
            model.body_pos[b][0] = rod_x
        model.body_pos[self._slot][:2] = self.slot_xy
        data.qpos[self._qadr : self._qadr + 3] = [rod_x, rod_y, SUPPORT_TOP_Z + ROD_RADIUS]
        data.qpos[self._qadr + 3 : self._qadr + 7] = [1.0, 0.0, 0.0, 0.0]
        data.qvel[self._vadr : self._vadr + 6] = 0.0
        return {"rod_xy": [rod_x, rod_y], "slot_xy": self.slot_xy.tolist()}

    def rod_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return free_body_pose(data, self._qadr)

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        p, q = self.rod_pose(data)
        axis = quat_to_mat(q)[:, 1]  # the rod's long axis is its body y
        aligned = abs(axis[1]) >= np.cos(MAX_YAW_RAD)
        inside_x = abs(p[0] - self.slot_xy[0]) < SLOT_HALF_WIDTH
        centred_y = abs(p[1] - self.slot_xy[1]) < SLOT_HALF_LENGTH
        low = p[2] < SLOT_WALL_TOP_Z - ROD_RADIUS
        return bool(aligned and inside_x and centred_y and low)

    def view(self, model: mujoco.MjModel, data: mujoco.MjData) -> ObjectView:
        p, q = self.rod_pose(data)
        slot = np.array([*self.slot_xy, SLOT_FLOOR_Z + ROD_RADIUS])
        return ObjectView(
            poses={"rod": (p, q), "slot": (slot, axis_angle_to_quat([0, 0, 1], 0.0))},
            scalars={"rod_radius": ROD_RADIUS, "rod_half_length": ROD_HALF_LENGTH},
        )

    def _fill_environment_state(self, model, data, out: np.ndarray) -> None:
        p, q = self.rod_pose(data)
        out[7:10] = p
        out[10:14] = q

    def object_mass_kg(self) -> float:
        return ROD_MASS
