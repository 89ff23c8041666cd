"""Tests for the G1 upper-body model build (teleop_data.robot)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from teleop_data.robot import (
    ARM_JOINTS,
    TORQUE_LIMITS,
    PDGains,
    RobotIndex,
    RobotModelError,
    build_robot_spec,
    model_hash,
)
from teleop_data.sim import TeleopSim

FREE = mujoco.mjtJoint.mjJNT_FREE
MESH = mujoco.mjtGeom.mjGEOM_MESH
# qpos entries each task adds: a free box, a door hinge, a free rod.
TASK_NQ = {"pick_place": 7, "door": 1, "bimanual_insert": 7}
FINGER_NQ = 4


@pytest.fixture(scope="module")
def robot_models() -> dict[str, mujoco.MjModel]:
    """The robot alone, as the viewer (visual) and training (no visual) models."""
    return {
        "visual": build_robot_spec(visual=True).compile(),
        "training": build_robot_spec(visual=False).compile(),
    }


@pytest.fixture(scope="module")
def pick_place_model() -> mujoco.MjModel:
    return TeleopSim("pick_place").model


def joint_names(m: mujoco.MjModel) -> list[str]:
    return [m.joint(i).name for i in range(m.njnt)]


def test_scene_has_the_arm_joints_in_order(pick_place_model):
    m = pick_place_model
    names = joint_names(m)
    assert [n for n in names if n in ARM_JOINTS] == list(ARM_JOINTS)
    ix = RobotIndex.from_model(m)
    # qpos/dof addresses increase in ARM_JOINTS order (left arm, then right arm).
    assert np.all(np.diff(ix.qpos) > 0)
    assert np.all(np.diff(ix.dof) > 0)
    assert all(m.jnt_type[m.joint(n).id] == mujoco.mjtJoint.mjJNT_HINGE for n in ARM_JOINTS)


@pytest.mark.parametrize("task", ["pick_place", "door", "bimanual_insert"])
def test_scene_dofs_are_arms_fingers_and_task_objects(task, pick_place_model):
    m = pick_place_model if task == "pick_place" else TeleopSim(task).model
    assert m.nq == len(ARM_JOINTS) + FINGER_NQ + TASK_NQ[task]
    # The only free joints belong to task objects, never to the robot.
    free_bodies = [m.body(m.jnt_bodyid[j]).name for j in range(m.njnt) if m.jnt_type[j] == FREE]
    assert free_bodies == {"pick_place": ["box"], "door": [], "bimanual_insert": ["rod"]}[task]


def test_robot_has_no_base_leg_or_waist_joints(robot_models):
    for m in robot_models.values():
        names = joint_names(m)
        assert m.nq == len(ARM_JOINTS) + FINGER_NQ
        assert m.nv == m.nq
        assert not any(m.jnt_type[j] == FREE for j in range(m.njnt))
        assert m.body_jntnum[m.body("pelvis").id] == 0
        for part in ("hip", "knee", "ankle", "waist", "floating"):
            assert not [n for n in names if part in n], part
        bodies = [m.body(i).name for i in range(m.nbody)]
        for part in ("hip", "knee", "ankle"):
            assert not [b for b in bodies if part in b], part
        # The pelvis hangs from the world directly.
        assert m.body_parentid[m.body("pelvis").id] == 0


def test_torque_limits_on_actfrcrange(pick_place_model):
    m = pick_place_model
    jids = [m.joint(n).id for n in ARM_JOINTS]
    assert np.all(m.jnt_actfrclimited[jids])
    np.testing.assert_array_equal(m.jnt_actfrcrange[jids, 0], -TORQUE_LIMITS)
    np.testing.assert_array_equal(m.jnt_actfrcrange[jids, 1], TORQUE_LIMITS)
    assert TORQUE_LIMITS.tolist() == [25.0] * 5 + [5.0] * 2 + [25.0] * 5 + [5.0] * 2


def test_visual_and_training_models_have_the_same_physics(robot_models):
    v, t = robot_models["visual"], robot_models["training"]
    assert v.nbody == t.nbody
    assert [v.body(i).name for i in range(v.nbody)] == [t.body(i).name for i in range(t.nbody)]
    np.testing.assert_array_equal(v.body_mass, t.body_mass)
    np.testing.assert_array_equal(v.body_inertia, t.body_inertia)
    np.testing.assert_array_equal(v.body_ipos, t.body_ipos)
    cv, ct = v.geom_contype != 0, t.geom_contype != 0
    assert cv.sum() == ct.sum() > 0
    np.testing.assert_array_equal(v.geom_type[cv], t.geom_type[ct])
    np.testing.assert_array_equal(v.geom_size[cv], t.geom_size[ct])
    np.testing.assert_array_equal(v.geom_pos[cv], t.geom_pos[ct])
    np.testing.assert_array_equal(v.geom_quat[cv], t.geom_quat[ct])
    np.testing.assert_array_equal(v.geom_bodyid[cv], t.geom_bodyid[ct])


def test_visual_model_keeps_meshes_only_as_non_colliding_geoms(robot_models):
    v, t = robot_models["visual"], robot_models["training"]
    assert t.nmesh == 0
    assert not np.any(t.geom_type == MESH)
    mesh = v.geom_type == MESH
    assert mesh.sum() > 0
    assert np.all(v.geom_contype[mesh] == 0) and np.all(v.geom_conaffinity[mesh] == 0)
    # Every colliding geom is a primitive in both models.
    assert not np.any((v.geom_contype != 0) & mesh)


def test_missing_model_names_menagerie_root(tmp_path, monkeypatch):
    # mujoco_menagerie builds a fresh Cache (reading MENAGERIE_ROOT) on every call, so pointing
    # the variable at an empty folder is enough; only arm_ik_model caches a compiled model.
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(RobotModelError, match="MENAGERIE_ROOT"):
        build_robot_spec()


def test_model_folder_without_g1_xml_names_menagerie_root(tmp_path, monkeypatch):
    (tmp_path / "unitree_g1").mkdir()
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(RobotModelError, match="MENAGERIE_ROOT"):
        build_robot_spec()


def test_model_hash_is_stable_and_tracks_the_gains(robot_models):
    h = model_hash(robot_models["training"])
    assert len(h) == 64
    assert model_hash(build_robot_spec(visual=False).compile()) == h
    kp = list(PDGains().kp)
    kp[3] += 1.0
    changed = build_robot_spec(visual=False, gains=PDGains(kp=tuple(kp))).compile()
    assert model_hash(changed) != h


def test_pd_gains_reject_bad_values():
    with pytest.raises(ValueError, match="PDGains.kp"):
        PDGains(kp=(1.0,) * 6)
    with pytest.raises(ValueError, match="PDGains.kd"):
        PDGains(kd=(1.0,) * 6 + (-1.0,))
