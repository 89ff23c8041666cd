"""Tests for the task success detectors, seeded resets and environment_state (teleop_data.tasks).

States are constructed by writing object poses into ``data.qpos``/``qvel`` and running
``mj_forward`` (no physics steps), so each case changes one condition of the detector.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from teleop_data.contract import ENV_STATE_DIM
from teleop_data.ik import ArmIK
from teleop_data.robot import GRIPPER_OPEN_M, HOME_Q
from teleop_data.sim import TeleopSim
from teleop_data.tasks import TABLE_TOP_Z
from teleop_data.tasks.bimanual_insert import (
    ROD_RADIUS,
    SLOT_FLOOR_Z,
    SLOT_HALF_WIDTH,
    SUPPORT_TOP_Z,
)
from teleop_data.tasks.door import OPEN_ANGLE_RAD
from teleop_data.tasks.pick_place import BOX_HALF, TARGET_RADIUS
from teleop_data.transforms import axis_angle_to_quat

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
BOX_REST_Z = TABLE_TOP_Z + BOX_HALF[2]


@pytest.fixture(scope="module")
def pick_place() -> TeleopSim:
    return TeleopSim("pick_place")


@pytest.fixture(scope="module")
def door() -> TeleopSim:
    return TeleopSim("door")


@pytest.fixture(scope="module")
def insert() -> TeleopSim:
    return TeleopSim("bimanual_insert")


@pytest.fixture
def task_sim(request, pick_place, door, insert) -> TeleopSim:
    return {"pick_place": pick_place, "door": door, "bimanual_insert": insert}[request.param]


def free_adr(sim: TeleopSim, joint: str) -> tuple[int, int]:
    j = sim.model.joint(joint).id
    return int(sim.model.jnt_qposadr[j]), int(sim.model.jnt_dofadr[j])


def set_free(sim: TeleopSim, joint: str, pos, quat=IDENTITY, linvel=(0.0, 0.0, 0.0)) -> None:
    qa, va = free_adr(sim, joint)
    sim.data.qpos[qa : qa + 3] = pos
    sim.data.qpos[qa + 3 : qa + 7] = quat
    sim.data.qvel[va : va + 6] = 0.0
    sim.data.qvel[va : va + 3] = linvel
    mujoco.mj_forward(sim.model, sim.data)


# ----------------------------------------------------------------------------- pick_place
def box_at_target(sim: TeleopSim, dxy=(0.0, 0.0), dz=0.0, quat=IDENTITY, linvel=(0, 0, 0)):
    tx, ty = sim.task.target_xy
    set_free(sim, "box_free", [tx + dxy[0], ty + dxy[1], BOX_REST_Z + dz], quat, linvel)
    return sim.success()


def test_pick_place_success_at_the_target(pick_place):
    sim = pick_place
    sim.reset(0)
    assert not sim.success()  # the box starts away from the target
    assert box_at_target(sim)
    assert not sim.task.box_held(sim.data)


@pytest.mark.parametrize(
    ("case", "kwargs", "expected"),
    [
        ("3 cm off", {"dxy": (0.03, 0.0)}, True),
        ("6 cm off", {"dxy": (0.0, 0.06)}, False),
        ("just outside", {"dxy": (TARGET_RADIUS + 0.002, 0.0)}, False),
        ("tilted 10°", {"quat": axis_angle_to_quat([1, 0, 0], np.deg2rad(10))}, True),
        ("tilted 30°", {"quat": axis_angle_to_quat([1, 0, 0], np.deg2rad(30))}, False),
        ("tilted 30° about y", {"quat": axis_angle_to_quat([0, 1, 0], np.deg2rad(30))}, False),
        ("yawed 90°", {"quat": axis_angle_to_quat([0, 0, 1], np.pi / 2)}, True),
        ("lifted 3 cm", {"dz": 0.03}, False),
        ("moving 0.2 m/s", {"linvel": (0.2, 0.0, 0.0)}, False),
        ("moving 0.02 m/s", {"linvel": (0.0, 0.02, 0.0)}, True),
    ],
)
def test_pick_place_success_conditions(pick_place, case, kwargs, expected):
    pick_place.reset(1)
    assert box_at_target(pick_place, **kwargs) is expected, case


def test_pick_place_box_in_the_fingers_is_not_a_success(pick_place):
    sim = pick_place
    m, d, ix = sim.model, sim.data, sim.index
    sim.reset(2)
    # Bring the right palm down to box-centre height with the IK (kinematics only).
    ik = ArmIK()
    ik.reset(HOME_Q)
    p0, q0 = ik.palm_poses()
    target = p0.copy()
    target[1] += [0.1, 0.0, -0.044]
    for _ in range(60):
        q = ik.solve(target, q0)
    d.qpos[ix.qpos] = q
    mujoco.mj_forward(m, d)
    palm = d.site_xpos[ix.palm_sites[1]].copy()
    assert abs(palm[2] - BOX_REST_Z) < 0.03
    sim.task.target_xy = palm[:2].copy()
    box = [palm[0] + 0.01, palm[1], BOX_REST_Z]
    d.qpos[ix.finger_qpos[1]] = GRIPPER_OPEN_M
    set_free(sim, "box_free", box)
    assert not sim.task.box_held(d)
    assert sim.success()  # open fingers around the box: released
    d.qpos[ix.finger_qpos[1]] = BOX_HALF[1] - 0.005  # fingers pressed into the box's y faces
    set_free(sim, "box_free", box)
    assert sim.task.box_held(d)
    assert not sim.success()


# ----------------------------------------------------------------------------- door
@pytest.mark.parametrize(
    ("angle", "expected"), [(0.5, True), (OPEN_ANGLE_RAD, True), (0.2, False), (0.0, False)]
)
def test_door_success(door, angle, expected):
    door.reset(0)
    door.data.qpos[free_adr(door, "door_hinge")[0]] = angle
    mujoco.mj_forward(door.model, door.data)
    assert door.success() is expected


# ----------------------------------------------------------------------------- bimanual_insert
def rod_in_slot(sim: TeleopSim, dx=0.0, yaw_deg=0.0, z=SLOT_FLOOR_Z + ROD_RADIUS) -> bool:
    sx, sy = sim.task.slot_xy
    quat = axis_angle_to_quat([0, 0, 1], np.deg2rad(yaw_deg))
    set_free(sim, "rod_free", [sx + dx, sy, z], quat)
    return sim.success()


def test_insert_success_in_the_slot(insert):
    insert.reset(0)
    assert not insert.success()  # still on its supports
    qa, _ = free_adr(insert, "rod_free")
    assert insert.data.qpos[qa + 2] == pytest.approx(SUPPORT_TOP_Z + ROD_RADIUS)
    assert rod_in_slot(insert)
    # The rod lies on the slot floor: touching it, and the long axis is world y.
    rod_axis = insert.data.xmat[insert.model.body("rod").id].reshape(3, 3)[:, 1]
    np.testing.assert_allclose(rod_axis, [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize(
    ("case", "kwargs", "expected"),
    [
        ("5 mm off in x", {"dx": 0.005}, True),
        ("3 cm off in x", {"dx": 0.03}, False),
        ("just outside in x", {"dx": -(SLOT_HALF_WIDTH + 0.001)}, False),
        ("rotated 10°", {"yaw_deg": 10.0}, True),
        ("rotated 30°", {"yaw_deg": 30.0}, False),
        ("rotated 180°", {"yaw_deg": 180.0}, True),  # the rod is symmetric end for end
        ("above the walls", {"z": SUPPORT_TOP_Z + ROD_RADIUS}, False),
    ],
)
def test_insert_success_conditions(insert, case, kwargs, expected):
    insert.reset(1)
    assert rod_in_slot(insert, **kwargs) is expected, case


def test_insert_rod_on_supports_is_not_a_success(insert):
    for seed in range(5):
        insert.reset(seed)
        assert not insert.success(), seed


# ----------------------------------------------------------------------------- resets
@pytest.mark.parametrize("task_sim", ["pick_place", "door", "bimanual_insert"], indirect=True)
def test_reset_is_deterministic_from_the_seed(task_sim):
    sim = task_sim
    layout_a = sim.reset(7)
    qpos_a = sim.data.qpos.copy()
    model_a = (
        sim.model.body_pos.copy(),
        sim.model.geom_pos.copy(),
        sim.model.dof_frictionloss.copy(),
    )
    env_a = sim.environment_state()
    layout_b = sim.reset(8)
    assert layout_b != layout_a
    layout_c = sim.reset(7)
    assert layout_c == layout_a
    np.testing.assert_array_equal(sim.data.qpos, qpos_a)
    np.testing.assert_array_equal(sim.environment_state(), env_a)
    for before, after in zip(
        model_a, (sim.model.body_pos, sim.model.geom_pos, sim.model.dof_frictionloss), strict=True
    ):
        np.testing.assert_array_equal(after, before)
    # The arms start at home, at rest, with open fingers.
    q, qd = sim.joint_state()
    np.testing.assert_array_equal(q, HOME_Q)
    np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_array_equal(sim.data.qpos[sim.index.finger_qpos.ravel()], GRIPPER_OPEN_M)
    # Generator seeds work too and give the same as the integer seed.
    assert sim.reset(np.random.default_rng(7)) == layout_a


@pytest.mark.parametrize("task_sim", ["pick_place", "door", "bimanual_insert"], indirect=True)
def test_torso_orientation_is_identity(task_sim):
    sim = task_sim
    sim.reset(0)
    np.testing.assert_allclose(
        sim.data.xmat[sim.index.torso_body].reshape(3, 3), np.eye(3), atol=1e-12
    )


def same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(a, b, atol=1e-9) or np.allclose(a, -b, atol=1e-9))


def test_environment_state_pick_place(pick_place):
    sim = pick_place
    sim.reset(3)
    torso = sim.data.xpos[sim.index.torso_body].copy()
    quat = axis_angle_to_quat([0.3, -0.2, 1.0], 0.7)
    set_free(sim, "box_free", [0.41, -0.13, 0.9], quat)
    env = sim.environment_state()
    assert env.shape == (ENV_STATE_DIM,) == (16,)
    np.testing.assert_allclose(env[0:3], np.array([0.41, -0.13, 0.9]) - torso, atol=1e-12)
    assert same_rotation(env[3:7], quat)
    np.testing.assert_array_equal(env[7:], 0.0)  # no rod, no door


def test_environment_state_bimanual_insert(insert):
    sim = insert
    sim.reset(4)
    torso = sim.data.xpos[sim.index.torso_body].copy()
    qa, _ = free_adr(sim, "rod_free")
    env = sim.environment_state()
    assert env.shape == (16,)
    np.testing.assert_allclose(env[7:10], sim.data.qpos[qa : qa + 3] - torso, atol=1e-12)
    assert same_rotation(env[10:14], sim.data.qpos[qa + 3 : qa + 7])
    np.testing.assert_array_equal(env[:7], 0.0)
    np.testing.assert_array_equal(env[14:], 0.0)
    quat = axis_angle_to_quat([0, 0, 1], -0.4)
    set_free(sim, "rod_free", [0.3, 0.05, 0.78], quat)
    env = sim.environment_state()
    np.testing.assert_allclose(env[7:10], np.array([0.3, 0.05, 0.78]) - torso, atol=1e-12)
    assert same_rotation(env[10:14], quat)


def test_environment_state_door(door):
    sim = door
    sim.reset(5)
    qa, va = free_adr(sim, "door_hinge")
    sim.data.qpos[qa] = 0.42
    sim.data.qvel[va] = -0.7
    mujoco.mj_forward(sim.model, sim.data)
    env = sim.environment_state()
    assert env.shape == (16,)
    np.testing.assert_array_equal(env[14:], [0.42, -0.7])
    np.testing.assert_array_equal(env[:14], 0.0)


# ----------------------------------------------------------------------------- after physics
def settle(sim: TeleopSim, ticks: int = 25) -> None:
    for _ in range(ticks):
        sim.step(HOME_Q, np.zeros(14), np.zeros(2))


def test_placed_box_stays_a_success_after_settling(pick_place):
    pick_place.reset(6)
    assert box_at_target(pick_place)
    settle(pick_place)
    assert pick_place.success()
    qa, _ = free_adr(pick_place, "box_free")
    assert abs(pick_place.data.qpos[qa + 2] - BOX_REST_Z) < 0.003


def test_inserted_rod_stays_a_success_after_settling(insert):
    insert.reset(6)
    assert rod_in_slot(insert, z=SLOT_FLOOR_Z + ROD_RADIUS + 0.002)
    settle(insert)
    assert insert.success()
    qa, _ = free_adr(insert, "rod_free")
    assert abs(insert.data.qpos[qa + 2] - (SLOT_FLOOR_Z + ROD_RADIUS)) < 0.003
