"""What the batched environment reads from a task's batch each tick, over its rows: joint state,
torso-frame palm and object poses, ``observation.environment_state``, the task's success
condition; and, per slot, the :class:`~teleop_data.sim.SceneState` its operator sees.

Each reader mirrors the single-episode code it replaces (``TeleopSim.hand_poses``,
``Task.environment_state`` / ``view`` / ``success``), tested against it.
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np

from teleop_data.sim import SceneState
from teleop_data.tasks import ObjectView
from teleop_data.tasks import bimanual_insert as bi
from teleop_data.tasks import door as dr
from teleop_data.tasks import pick_place as pp
from teleop_data.vector.kernels import mat2quat, quat2mat
from teleop_data.vector.physics import BatchScene


class SlotArrays(Protocol):
    """The batched env's per-slot arrays that the readers fill and read (``G1TeleopVecEnv``'s,
    named here so that this module stays below ``teleop_data.vec_env``): joint state ``_q``,
    ``_qd`` (N, 14); torso-frame palms ``_hand_pos`` (N, 2, 3) m, ``_hand_quat`` (N, 2, 4);
    ``_env_state`` (N, 16); slot times ``_t`` (N,) s."""

    _q: np.ndarray
    _qd: np.ndarray
    _hand_pos: np.ndarray
    _hand_quat: np.ndarray
    _env_state: np.ndarray
    _t: np.ndarray


_COS_TILT = float(np.cos(pp.MAX_TILT_RAD))
_COS_YAW = float(np.cos(bi.MAX_YAW_RAD))


class TaskReader:
    """Readers for one :class:`BatchScene`."""

    def __init__(self, scene: BatchScene) -> None:
        self.scene = scene
        m = scene.model
        self.task = scene.task_name
        self._free = {"pick_place": "box_free", "bimanual_insert": "rod_free"}.get(self.task)
        if self._free:
            j = m.joint(self._free).id
            self._qadr = int(m.jnt_qposadr[j])
            self._vadr = int(m.jnt_dofadr[j])
        if self.task == "door":
            j = m.joint("door_hinge").id
            self._qadr = int(m.jnt_qposadr[j])
            self._vadr = int(m.jnt_dofadr[j])
        self._obj_pos = np.zeros((scene.n, 3))
        self._obj_quat = np.zeros((scene.n, 4))

    # ------------------------------------------------------------------ per tick
    def read(self, env: SlotArrays, slots: np.ndarray | slice) -> None:
        """Fill the env's per-slot arrays for this group's ``slots`` (its slot indices, or a
        slice that selects them) from the batch."""
        sc, ix = self.scene, self.scene.index
        self._rt, self._tp = sc.torso_rt, sc.torso_pos
        q, qd = sc.joint_state()
        env._q[slots] = q
        env._qd[slots] = qd
        site_pos = sc.site_xpos[:, ix.palm_sites]  # (n, 2, 3)
        site_mat = sc.site_xmat[:, ix.palm_sites].reshape(-1, 2, 3, 3)
        env._hand_pos[slots] = (site_pos - self._tp) @ self._rt.T
        env._hand_quat[slots] = mat2quat(self._rt @ site_mat)
        out = np.zeros((sc.n, 16))
        if self._free:
            p = sc.qpos[:, self._qadr : self._qadr + 3]
            qw = sc.qpos[:, self._qadr + 3 : self._qadr + 7]
            tp = (p - self._tp) @ self._rt.T
            tq = mat2quat(self._rt @ quat2mat(qw))
            self._obj_pos, self._obj_quat = tp, tq
            a = 0 if self.task == "pick_place" else 7
            out[:, a : a + 3] = tp
            out[:, a + 3 : a + 7] = tq
        else:
            out[:, 14] = sc.qpos[:, self._qadr]
            out[:, 15] = sc.qvel[:, self._vadr]
        env._env_state[slots] = out

    def success(self) -> np.ndarray:
        """(n,) bool: the task's instantaneous success condition on the true state."""
        sc = self.scene
        if self.task == "door":
            return sc.qpos[:, self._qadr] >= dr.OPEN_ANGLE_RAD
        p = sc.qpos[:, self._qadr : self._qadr + 3]
        q = sc.qpos[:, self._qadr + 3 : self._qadr + 7]
        w, x, y, z = q.T
        if self.task == "pick_place":
            in_region = np.linalg.norm(p[:, :2] - sc.goal_xy, axis=1) <= pp.TARGET_RADIUS
            on_table = np.abs(p[:, 2] - (pp.TABLE_TOP_Z + pp.BOX_HALF[2])) < 0.01
            upright = (1 - 2 * (x * x + y * y)) >= _COS_TILT
            v = sc.qvel[:, self._vadr : self._vadr + 3]
            at_rest = np.linalg.norm(v, axis=1) < 0.05
            return in_region & on_table & upright & at_rest & ~sc.box_touched()
        slot = sc.goal_xy
        axis_y = 1 - 2 * (x * x + z * z)  # R[1, 1]: the rod's long axis is its body y
        aligned = np.abs(axis_y) >= _COS_YAW
        inside_x = np.abs(p[:, 0] - slot[:, 0]) < bi.SLOT_HALF_WIDTH
        centred_y = np.abs(p[:, 1] - slot[:, 1]) < bi.SLOT_HALF_LENGTH
        low = p[:, 2] < bi.SLOT_WALL_TOP_Z - bi.ROD_RADIUS
        return aligned & inside_x & centred_y & low

    # ------------------------------------------------------------------ per slot
    def scene_states(
        self, env: SlotArrays, slots: np.ndarray, rows: np.ndarray
    ) -> list[SceneState]:
        """The operators' views of ``slots`` (M,) (rows ``rows`` (M,) of this batch) now, one
        :class:`TickScene` each: the hands and the moving object as rows of arrays gathered
        for this tick (fresh, never written again), the object view built on first read."""
        sc = self.scene
        hand_pos, hand_quat = env._hand_pos[slots], env._hand_quat[slots]
        times = env._t[slots].tolist()
        r = rows.tolist()
        statics = [sc.static_views[i] for i in r]
        if self.task == "door":
            moving: list = sc.qpos[rows, self._qadr].tolist()
        else:
            moving = list(zip(self._obj_pos[rows], self._obj_quat[rows], strict=True))
        name = _MOVING[self.task]
        return [
            TickScene(t, p, q, statics[i], name, moving[i])
            for i, (t, p, q) in enumerate(zip(times, hand_pos, hand_quat, strict=True))
        ]

    def scene_state(self, env: SlotArrays, slot: int, row: int) -> SceneState:
        """The operator's view of slot ``slot`` (row ``row`` of this batch) now."""
        return self.scene_states(env, np.array([slot]), np.array([row]))[0]


_MOVING = {"pick_place": "box", "bimanual_insert": "rod", "door": None}
"""The object that moves in an episode, per task (the door: its angle, a scalar)."""


class TickScene(SceneState):
    """A :class:`SceneState` of one slot at one tick whose :class:`ObjectView` is built when
    first read (most frames read only the hands): the episode's static objects plus the moving
    one, ``moving`` = (position (3,) m, quaternion (4,)) of object ``name``, or the door angle
    (rad) where ``name`` is None. The arrays are never written after the tick."""

    def __init__(
        self,
        t: float,
        hand_pos: np.ndarray,
        hand_quat: np.ndarray,
        static: dict,
        name: str | None,
        moving: tuple[np.ndarray, np.ndarray] | float,
    ) -> None:
        self.t, self.hand_pos, self.hand_quat = t, hand_pos, hand_quat
        self._static, self._name, self._moving = static, name, moving

    @functools.cached_property
    def objects(self) -> ObjectView:  # type: ignore[override]
        poses = dict(self._static["poses"])
        scalars = dict(self._static["scalars"])
        if self._name is None:
            scalars["door_angle"] = self._moving
        else:
            poses[self._name] = self._moving
        return ObjectView(poses=poses, scalars=scalars)


__all__ = ["TaskReader", "TickScene"]
