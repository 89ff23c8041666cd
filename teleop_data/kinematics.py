"""Body poses of an episode for the viewer, and the scene geometry to draw with them.

- From a recording: ``/tf`` holds every body's pose per tick relative to ``world`` or to the
  torso (the arm links); :func:`world_poses_from_tf` composes them into world poses.
- From a dataset episode: :class:`SceneKinematics` rebuilds the task's scene with the visual
  meshes (``TeleopSim(task, visual=True)``, reset with the episode's seed so the layout is the
  recorded one) and runs forward kinematics from ``observation.state`` (joint positions), the
  gripper commands and ``observation.environment_state`` (object poses, door angle).

Quaternions are MuJoCo wxyz here; the viewer (:mod:`teleop_data.episode_view`) converts them
to Rerun's xyzw when it logs. Shared by ``inspect-episode`` (``conversions``) and ``report
episode`` (``reporting``), so it lives in the core.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from teleop_data.robot import GRIPPER_OPEN_M
from teleop_data.schemas import FRAME_TORSO, FRAME_WORLD
from teleop_data.sim import TeleopSim
from teleop_data.transforms import quat_mul_batch, quat_rotate_batch


# ----------------------------------------------------------------------------- frames
def to_world(
    torso_pos: np.ndarray, torso_quat: np.ndarray, pos: np.ndarray, quat: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Torso-frame positions (…, 3) and quaternions (…, 4) → world frame."""
    p = torso_pos + quat_rotate_batch(torso_quat, pos)
    if quat is None:
        return p, None
    quat = np.asarray(quat, dtype=float)
    torso = np.broadcast_to(np.asarray(torso_quat, dtype=float), quat.shape)
    return p, quat_mul_batch(torso, quat)


# ----------------------------------------------------------------------------- poses
@dataclass
class BodyPoses:
    """World poses of named bodies over frames: ``pos`` (n, k, 3) m, ``quat`` (n, k, 4) wxyz."""

    names: tuple[str, ...]
    pos: np.ndarray
    quat: np.ndarray

    def index(self, name: str) -> int:
        return self.names.index(name)


def world_poses_from_tf(
    children: tuple[str, ...], parents: tuple[str, ...], pos: np.ndarray, quat: np.ndarray
) -> BodyPoses:
    """Compose ``/tf`` transforms (relative to ``world`` or ``torso_link``) into world poses."""
    if FRAME_TORSO not in children:
        raise ValueError(f"/tf has no {FRAME_TORSO!r} transform; cannot place the arms")
    t = children.index(FRAME_TORSO)
    if parents[t] != FRAME_WORLD:
        raise ValueError(f"/tf gives {FRAME_TORSO} relative to {parents[t]!r}, not {FRAME_WORLD}")
    wpos = np.array(pos, dtype=float, copy=True)
    wquat = np.array(quat, dtype=float, copy=True)
    under = np.array([p == FRAME_TORSO for p in parents])
    other = {p for p in parents if p not in (FRAME_WORLD, FRAME_TORSO)}
    if other:
        raise ValueError(f"/tf parent frames {sorted(other)} are not supported")
    tp = pos[:, t : t + 1]
    tq = quat[:, t : t + 1]
    p, q = to_world(tp, tq, pos[:, under], quat[:, under])
    wpos[:, under] = p
    wquat[:, under] = q
    return BodyPoses(tuple(children), wpos, wquat)


class SceneKinematics:
    """Forward kinematics of a task scene with the visual meshes, for dataset episodes."""

    def __init__(self, task: str, seed: int | None) -> None:
        self.sim = TeleopSim(task, visual=True)
        self.layout = self.sim.reset(np.random.default_rng(seed if seed is not None else 0))
        m = self.sim.model
        self.model, self.data = m, self.sim.data
        ix = self.sim.index
        mujoco.mj_forward(m, self.data)
        self.torso_pos = self.data.xpos[ix.torso_body].copy()
        self.torso_quat = self.data.xquat[ix.torso_body].copy()
        self._free = {}
        for obj, name in (("box", "box_free"), ("rod", "rod_free")):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j >= 0:
                self._free[obj] = int(m.jnt_qposadr[j])
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "door_hinge")
        self._door = int(m.jnt_qposadr[j]) if j >= 0 else None

    def body_names(self) -> tuple[str, ...]:
        m = self.model
        return tuple(m.body(b).name for b in range(1, m.nbody))

    def poses(
        self, state: np.ndarray, grippers: np.ndarray, env: np.ndarray
    ) -> tuple[BodyPoses, np.ndarray]:
        """Body world poses for each frame from ``observation.state`` (n, 28), gripper commands
        (n, 2) and ``observation.environment_state`` (n, 16); and the palm sites' world
        positions (n, 2, 3)."""
        m, d, ix = self.model, self.data, self.sim.index
        n = len(state)
        nb = m.nbody - 1
        pos = np.empty((n, nb, 3))
        quat = np.empty((n, nb, 4))
        palms = np.empty((n, 2, 3))
        box_rod = {"box": (0, 3), "rod": (7, 10)}
        for i in range(n):
            d.qpos[ix.qpos] = state[i, :14]
            opening = GRIPPER_OPEN_M * (1.0 - np.clip(grippers[i], 0.0, 1.0))
            d.qpos[ix.finger_qpos[:, 0]] = opening
            d.qpos[ix.finger_qpos[:, 1]] = opening
            for obj, adr in self._free.items():
                a, b = box_rod[obj]
                qv = env[i, b : b + 4]
                if np.linalg.norm(qv) > 0.5:
                    p, q = to_world(self.torso_pos, self.torso_quat, env[i, a : a + 3], qv)
                    d.qpos[adr : adr + 3] = p
                    d.qpos[adr + 3 : adr + 7] = q
            if self._door is not None:
                d.qpos[self._door] = env[i, 14]
            mujoco.mj_kinematics(m, d)
            pos[i] = d.xpos[1:]
            quat[i] = d.xquat[1:]
            palms[i] = d.site_xpos[ix.palm_sites]
        return BodyPoses(self.body_names(), pos, quat), palms


# ----------------------------------------------------------------------------- geometry
@dataclass
class GeomShape:
    """One geom to draw, in its body's frame. ``kind``: mesh, box, sphere, ellipsoid, capsule,
    cylinder or plane; ``size`` MuJoCo sizes; ``rgba`` 0–1."""

    name: str
    body: str  # "" for the world body
    kind: str
    pos: np.ndarray
    quat: np.ndarray
    size: np.ndarray
    rgba: np.ndarray
    vertices: np.ndarray | None = None  # (v, 3) mesh vertices in the geom frame
    faces: np.ndarray | None = None  # (f, 3) uint32
    normals: np.ndarray | None = None  # (v, 3)


_KINDS = {
    mujoco.mjtGeom.mjGEOM_PLANE: "plane",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}
VISUAL_GROUPS = (0, 1, 2)
"""Geom groups drawn by default: scene and task objects (0), grippers and markers (1), the G1's
visual meshes (2). Group 3 holds the collision primitives fitted to the meshes."""


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted per-vertex normals (v, 3) of a triangle mesh."""
    v = vertices[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], fn)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(norm > 0, norm, 1.0)


def scene_shapes(model: mujoco.MjModel, meshes: bool = True) -> list[GeomShape]:
    """The geoms of ``model`` to draw: visual groups 0–2 (or, with ``meshes`` False, the
    collision primitives of group 3 instead of the meshes of group 2). Mesh vertices are the
    compiled ones (MuJoCo re-centres STL meshes on their inertia frame), so they sit exactly
    where MuJoCo renders them."""
    groups = VISUAL_GROUPS if meshes else (0, 1, 3)
    out = []
    for g in range(model.ngeom):
        typ = int(model.geom_type[g])
        if int(model.geom_group[g]) not in groups or typ not in _KINDS:
            continue
        mat = int(model.geom_matid[g])
        rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
        if rgba[3] <= 0:
            continue
        b = int(model.geom_bodyid[g])
        shape = GeomShape(
            name=model.geom(g).name or f"geom{g}",
            body=model.body(b).name if b > 0 else "",
            kind=_KINDS[typ],
            pos=model.geom_pos[g].copy(),
            quat=model.geom_quat[g].copy(),
            size=model.geom_size[g].copy(),
            rgba=np.array(rgba, dtype=float),
        )
        if typ == mujoco.mjtGeom.mjGEOM_MESH:
            i = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[i]), int(model.mesh_vertnum[i])
            fa, fnum = int(model.mesh_faceadr[i]), int(model.mesh_facenum[i])
            shape.vertices = model.mesh_vert[va : va + vn].astype(np.float32)
            shape.faces = model.mesh_face[fa : fa + fnum].astype(np.uint32)
            shape.normals = vertex_normals(shape.vertices, shape.faces).astype(np.float32)
        out.append(shape)
    return out
