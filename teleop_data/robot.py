"""The G1 upper-body robot model, built from ``unitree_g1`` in mujoco_menagerie with ``MjSpec``.

What the build does to the menagerie model (``g1.xml``, 29 DoF):

- the floating base is removed, so the pelvis is fixed to the world; the legs are removed and the
  three waist joints deleted (the torso is welded to the pelvis);
- the menagerie's position actuators (kp 500) are replaced, per arm joint, by a PD pair (see
  :mod:`teleop_data.pd`): a ``general`` actuator with an integrator state carrying the
  interpolated target, and a ``motor`` carrying ``τ_ff + Kd·q̇*``; the joint's ``actfrcrange``
  clips their sum to the G1's torque limits (25 N·m, wrist pitch/yaw 5 N·m);
- the rubber hands are replaced by two-finger parallel grippers (slide joints driven by force-
  limited position actuators) that hold objects through contact only, with a ``*_palm`` site at
  the grasp centre: the frame the IK, the clutch, the forces and the metrics use;
- every collision mesh becomes a primitive fitted to that mesh, so the physics is identical in
  the viewer model (visual meshes kept, ``contype=0``) and the training model (no visual geoms);
- robot geoms collide with the world and task objects but not with each other (the IK keeps the
  hands off the torso).
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from teleop_lstm_constants import ARM_JOINTS  # the 14 actuated joints, state/action order

SIDES: tuple[str, str] = ("left", "right")
PALM_SITES: tuple[str, str] = ("left_palm", "right_palm")
HAND_BODIES: tuple[str, str] = ("left_gripper", "right_gripper")
TORQUE_LIMITS: np.ndarray = np.array([25.0, 25.0, 25.0, 25.0, 25.0, 5.0, 5.0] * 2)
"""N·m, from ``actuatorfrcrange`` of ``g1.xml`` (checked against the model at build time)."""

# Home pose: upper arms slightly back, forearms forward, palms about 28 cm in front of the torso.
HOME_Q: np.ndarray = np.array(
    [0.3, 0.12, 0.0, -0.2, 0.0, 0.2, 0.0, 0.3, -0.12, 0.0, -0.2, 0.0, 0.2, 0.0]
)

PHYSICS_DT = 0.004
"""s: the physics and motor-PD step (250 Hz)."""
CONTROL_DT = 0.02
"""s: the teleop and policy command period (50 Hz)."""

PALM_OFFSET_M = 0.055
"""Palm site (the grasp centre, midway along the fingers) from the gripper body origin (m)."""
FINGERTIP_FROM_PALM_M = 0.035
"""Fingertips lie this far (m) beyond the palm site along the hand's x axis."""

GRIPPER_OPEN_M = 0.05
"""Finger travel from the centre line when fully open (m): a 10 cm opening."""

GRIPPER_GROUP = 1
"""Gripper geoms are both visual and collision: a group the viewers show by default."""
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1
WORLD_CONTYPE = 1
WORLD_CONAFFINITY = 3


class RobotModelError(RuntimeError):
    """The G1 model could not be loaded; the message says how to fix it."""


@dataclass(frozen=True)
class PDGains:
    """Joint PD gains per arm joint (left arm order, mirrored on the right).

    Units: kp N·m/rad, kd N·m·s/rad. Defaults are near-critical damping for the link inertias
    (armature included) of the unloaded arm.
    """

    kp: tuple[float, ...] = (120.0, 120.0, 80.0, 100.0, 30.0, 25.0, 25.0)
    kd: tuple[float, ...] = (6.0, 6.0, 3.0, 4.0, 1.0, 0.8, 0.8)

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if len(v) != 7:
                raise ValueError(f"PDGains.{name} needs 7 values (one arm), got {len(v)}")
            if any((not np.isfinite(x)) or x < 0 for x in v):
                raise ValueError(f"PDGains.{name} must be finite and ≥ 0, got {v}")

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd), each (14,) in actuated order."""
        return np.array(self.kp * 2), np.array(self.kd * 2)


def menagerie_g1_xml(entry: str = "g1") -> str:
    """Path of the menagerie ``unitree_g1`` entry point, resolving or downloading it.

    Raises RobotModelError naming ``MENAGERIE_ROOT`` when it cannot be found.
    """
    try:
        import mujoco_menagerie
    except ImportError as e:  # pragma: no cover - a dependency of this project
        raise RobotModelError("mujoco-menagerie is not installed: run `uv sync`") from e
    try:
        path = mujoco_menagerie.get("unitree_g1").xml(entry)
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist")
        return str(path)
    except Exception as e:
        root = os.environ.get("MENAGERIE_ROOT")
        hint = (
            f"MENAGERIE_ROOT={root!r} has no usable unitree_g1/{entry}.xml"
            if root
            else "no network access to download it"
        )
        raise RobotModelError(
            f"cannot load the Unitree G1 model from mujoco_menagerie ({hint}): {e}. "
            "Set MENAGERIE_ROOT to a folder that contains unitree_g1/ "
            "(in this repository's CI: MENAGERIE_ROOT=../shared/menagerie)."
        ) from e


def _fit_collision_primitives(spec: mujoco.MjSpec) -> None:
    """Replace collision meshes by primitives MuJoCo fits to them (boxes on the torso)."""
    targets = []
    for i, g in enumerate(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.group == 3:
            if not g.name:
                g.name = f"{g.parent.name}_collision{i}"
            kind = (
                mujoco.mjtGeom.mjGEOM_BOX
                if g.parent.name in ("torso_link", "pelvis")
                else mujoco.mjtGeom.mjGEOM_CAPSULE
            )
            targets.append((g, kind))
    fit = spec.copy()
    for g, kind in targets:
        fit.geom(g.name).type = kind
    m = fit.compile()
    for g, kind in targets:
        mg = m.geom(g.name)
        g.type = kind
        g.meshname = ""
        g.size = mg.size.copy()
        g.pos = mg.pos.copy()
        g.quat = mg.quat.copy()


def _add_palm(spec: mujoco.MjSpec, side: str) -> mujoco.MjsBody:
    """Replace the rubber hand by the gripper's palm body, with the ``*_palm`` grasp site."""
    wrist = spec.body(f"{side}_wrist_yaw_link")
    for g in list(wrist.geoms):
        if g.meshname.endswith("rubber_hand"):
            spec.delete(g)
    grip = wrist.add_body(name=f"{side}_gripper", pos=[0.07, 0.0, 0.0])
    grip.add_geom(
        name=f"{side}_palm_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.02, 0.06, 0.025],
        mass=0.15,
        rgba=[0.25, 0.25, 0.28, 1],
        contype=ROBOT_CONTYPE,
        conaffinity=ROBOT_CONAFFINITY,
        group=GRIPPER_GROUP,
    )
    grip.add_site(name=f"{side}_palm", pos=[PALM_OFFSET_M, 0.0, 0.0], size=[0.008, 0, 0], group=4)
    return grip


def _add_gripper(spec: mujoco.MjSpec, side: str) -> None:
    """Two-finger parallel gripper on the wrist yaw link; fingers close along the link's y."""
    grip = _add_palm(spec, side)
    for k, direction in ((1, 1.0), (2, -1.0)):
        f = grip.add_body(name=f"{side}_finger{k}", pos=[0.055, 0.0, 0.0])
        f.add_joint(
            name=f"{side}_finger{k}_joint",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0.0, direction, 0.0],
            range=[0.0, GRIPPER_OPEN_M],
            damping=2.0,
            armature=0.01,
        )
        # Finger pad: 7 cm long along x, 1 cm thick, 3 cm tall; offset so its inner face sits at
        # the joint position from the centre line.
        f.add_geom(
            name=f"{side}_finger{k}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.035, 0.005, 0.015],
            pos=[0.0, direction * 0.005, 0.0],
            mass=0.04,
            friction=[1.2, 0.02, 0.001],
            condim=4,
            rgba=[0.15, 0.15, 0.15, 1],
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            group=GRIPPER_GROUP,
        )
        a = spec.add_actuator(
            name=f"{side}_finger{k}",
            target=f"{side}_finger{k}_joint",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
        )
        a.set_to_position(kp=800.0, kv=20.0)
        a.ctrlrange = [0.0, GRIPPER_OPEN_M]
        a.ctrllimited = True
        a.forcerange = [-30.0, 30.0]
        a.forcelimited = True


def _add_pd_actuators(spec: mujoco.MjSpec, gains: PDGains) -> None:
    """Per arm joint: integrator-state position actuator then a feed-forward motor."""
    kp, kd = gains.arrays()
    for i, name in enumerate(ARM_JOINTS):
        j = spec.joint(name)
        j.actfrclimited = True
        j.actfrcrange = [-TORQUE_LIMITS[i], TORQUE_LIMITS[i]]
        a = spec.add_actuator(name=f"{name}_pd", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        # act integrates ctrl (the target's rate), so one 50 Hz command ramps the target linearly
        # across the substeps inside a single mj_step(nstep) call.
        a.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm = [kp[i]] + [0.0] * 9
        a.biasprm = [0.0, -kp[i], -kd[i]] + [0.0] * 7
        a.ctrllimited = False
        a.forcelimited = False
        a.actlimited = False
    for name in ARM_JOINTS:
        a = spec.add_actuator(name=f"{name}_ff", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_motor()
        a.ctrllimited = False
        a.forcelimited = False


def build_robot_spec(
    *, visual: bool = True, grippers: bool = True, gains: PDGains | None = None
) -> mujoco.MjSpec:
    """The G1 upper-body spec: fixed pelvis, no legs, locked waist, PD actuators, grippers.

    ``visual`` keeps the visual meshes (viewer, Rerun); ``False`` gives the training model.
    ``grippers=False`` gives a kinematic arm-only model (14 DoF) for the IK.
    """
    spec = mujoco.MjSpec.from_file(menagerie_g1_xml("g1"))
    for k in list(spec.keys):
        spec.delete(k)
    for s in list(spec.sensors):
        spec.delete(s)
    for a in list(spec.actuators):
        spec.delete(a)
    for j in list(spec.body("pelvis").joints):
        spec.delete(j)
    for b in ("left_hip_pitch_link", "right_hip_pitch_link"):
        spec.delete(spec.body(b))
    for j in ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"):
        spec.delete(spec.joint(j))
    for i, name in enumerate(ARM_JOINTS):
        lim = spec.joint(name).actfrcrange[1]
        if abs(lim - TORQUE_LIMITS[i]) > 1e-9:
            raise RobotModelError(
                f"{name}: torque limit {lim} in g1.xml, expected {TORQUE_LIMITS[i]}"
            )
    _fit_collision_primitives(spec)
    for g in spec.geoms:
        if g.group == 3:
            g.contype = ROBOT_CONTYPE
            g.conaffinity = ROBOT_CONAFFINITY
    if grippers:
        for side in SIDES:
            _add_gripper(spec, side)
        _add_pd_actuators(spec, gains or PDGains())
    else:
        for side in SIDES:
            _add_palm(spec, side)
        # mink's collision avoidance skips pairs that fail the contype/conaffinity test: in the
        # kinematic model every geom may be checked against every other.
        for g in spec.geoms:
            g.contype, g.conaffinity = 1, 1
    if not visual:
        for g in list(spec.geoms):
            if g.group == 2:
                spec.delete(g)
        for m in list(spec.meshes):
            spec.delete(m)
    # A 250 Hz physics step: the PD runs at every step (≥ 250 Hz, docs/design.md § Control);
    # 5 substeps per 50 Hz command keep the training model near 10k control steps/s on one core.
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return spec


@functools.cache
def arm_ik_model() -> mujoco.MjModel:
    """Kinematic model with only the 14 arm joints (no grippers' joints, no objects) for mink."""
    return build_robot_spec(visual=False, grippers=False).compile()


def model_hash(model: mujoco.MjModel) -> str:
    """SHA-256 of the compiled model's binary (MJB) form: identifies the physics exactly."""
    size = mujoco.mj_sizeModel(model)
    buf = np.empty(size, dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()


@dataclass(frozen=True)
class RobotIndex:
    """Addresses of the robot's pieces inside a compiled scene model."""

    qpos: np.ndarray  # (14,) qpos addresses of the arm joints
    dof: np.ndarray  # (14,) dof addresses
    act_pd: np.ndarray  # (14,) actuator ids of the PD (integrator) actuators
    act_ff: np.ndarray  # (14,) actuator ids of the feed-forward motors
    act_state: np.ndarray  # (14,) indices into data.act of the PD actuators
    fingers: np.ndarray  # (2, 2) actuator ids of the finger actuators, per side
    finger_qpos: np.ndarray  # (2, 2)
    palm_sites: np.ndarray  # (2,) site ids
    hand_bodies: np.ndarray  # (2,) gripper body ids
    q_lower: np.ndarray  # (14,) joint range
    q_upper: np.ndarray  # (14,)
    torso_body: int

    @staticmethod
    def from_model(m: mujoco.MjModel) -> RobotIndex:
        jids = [m.joint(n).id for n in ARM_JOINTS]
        pd = np.array([m.actuator(f"{n}_pd").id for n in ARM_JOINTS])
        ff = np.array([m.actuator(f"{n}_ff").id for n in ARM_JOINTS])
        act_state = np.array([m.actuator_actadr[a] for a in pd])
        fingers = np.array([[m.actuator(f"{s}_finger{k}").id for k in (1, 2)] for s in SIDES])
        fq = np.array(
            [[m.jnt_qposadr[m.joint(f"{s}_finger{k}_joint").id] for k in (1, 2)] for s in SIDES]
        )
        return RobotIndex(
            qpos=np.array([m.jnt_qposadr[j] for j in jids]),
            dof=np.array([m.jnt_dofadr[j] for j in jids]),
            act_pd=pd,
            act_ff=ff,
            act_state=act_state,
            fingers=fingers,
            finger_qpos=fq,
            palm_sites=np.array([m.site(n).id for n in PALM_SITES]),
            hand_bodies=np.array([m.body(n).id for n in HAND_BODIES]),
            q_lower=np.array([m.jnt_range[j][0] for j in jids]),
            q_upper=np.array([m.jnt_range[j][1] for j in jids]),
            torso_body=m.body("torso_link").id,
        )
