"""Tests for the differential IK (teleop_data.ik) and the IK controllers in the physics loop."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.contract import Observation, pack_hand, pack_state, pack_task, pack_vr
from teleop_data.controllers import IKController
from teleop_data.ik import ArmIK, IKConfig
from teleop_data.robot import CONTROL_DT, HOME_Q
from teleop_data.sim import TeleopSim
from teleop_data.transforms import quat_angle

POS_TOL_M = 0.005
ANGLE_TOL_RAD = np.deg2rad(2.0)
# 5–8 cm moves of each palm from home (left, right), orientation kept.
OFFSETS = {
    "forward_out": np.array([[0.04, 0.03, 0.04], [0.05, -0.02, -0.04]]),
    "up_in": np.array([[0.0, -0.04, 0.05], [-0.03, 0.03, 0.05]]),
    "down_back": np.array([[-0.03, 0.0, -0.06], [0.0, -0.05, -0.02]]),
}
# Up and out: clear of the table, the box and the torso in the pick_place scene.
LOOP_OFFSET = np.array([[0.0, 0.04, 0.05], [-0.03, -0.03, 0.05]])


@pytest.fixture(scope="module")
def ik() -> ArmIK:
    return ArmIK()


@pytest.fixture(scope="module")
def home_palms(ik) -> tuple[np.ndarray, np.ndarray]:
    ik.reset(HOME_Q)
    return ik.palm_poses()


@pytest.fixture(scope="module")
def sim() -> TeleopSim:
    return TeleopSim("pick_place")


def pose_errors(pos, quat, target_pos, target_quat) -> tuple[np.ndarray, np.ndarray]:
    dp = np.linalg.norm(pos - target_pos, axis=1)
    da = np.array([quat_angle(quat[k], target_quat[k]) for k in range(2)])
    return dp, da


@pytest.mark.parametrize("offset", list(OFFSETS), ids=list(OFFSETS))
def test_ik_reaches_a_reachable_target(ik, home_palms, offset):
    p0, q0 = home_palms
    off = OFFSETS[offset]
    assert np.all((np.linalg.norm(off, axis=1) >= 0.05) & (np.linalg.norm(off, axis=1) <= 0.08))
    target = p0 + off
    ik.reset(HOME_Q)
    ticks = 0
    while ticks < 100:
        ik.solve(target, q0)
        ticks += 1
        dp, da = pose_errors(*ik.palm_poses(), target, q0)
        if dp.max() < POS_TOL_M and da.max() < ANGLE_TOL_RAD:
            break
    # Measured: 5-6 ticks (the joint-speed limit allows 0.08 rad per tick).
    assert dp.max() < POS_TOL_M, (ticks, dp)
    assert da.max() < ANGLE_TOL_RAD, (ticks, np.rad2deg(da))
    # The solution respects the joint ranges.
    m = ik.model
    assert np.all(ik.q >= m.jnt_range[:, 0] - 1e-6) and np.all(ik.q <= m.jnt_range[:, 1] + 1e-6)


def test_ik_respects_the_joint_speed_limit(ik, home_palms):
    p0, q0 = home_palms
    ik.reset(HOME_Q)
    prev = ik.q
    limit = ik.config.max_joint_speed * CONTROL_DT
    far = p0 + np.array([[0.15, 0.1, 0.15], [0.15, -0.1, -0.1]])
    steps = []
    for _ in range(10):
        q = ik.solve(far, q0)
        steps.append(np.abs(q - prev).max())
        prev = q
    assert max(steps) <= limit + 1e-9
    assert max(steps) > 0.2 * limit  # it does move


def test_palm_poses_match_the_simulator(ik, sim):
    """The IK's torso frame is the scenes' torso frame: same palm poses for the same joints."""
    sim.reset(0)
    ik.reset(HOME_Q)
    sp, sq = sim.hand_poses()
    ip, iq = ik.palm_poses()
    np.testing.assert_allclose(ip, sp, atol=1e-9)
    dp, da = pose_errors(ip, iq, sp, sq)
    assert da.max() < 1e-6


def run_loop(sim: TeleopSim, controller: IKController, offset: np.ndarray, seconds: float = 2.0):
    sim.reset(0)
    controller.reset(HOME_Q)
    p0, q0 = sim.hand_poses()
    target = p0 + offset
    grippers = np.zeros(2)
    active = np.ones(2, bool)
    for _ in range(int(round(seconds / CONTROL_DT))):
        q, qd = sim.joint_state()
        obs = Observation(
            vr=pack_vr(target, q0),
            state=pack_state(q, qd),
            task=pack_task("pick_place", grippers, active),
            hand=pack_hand(*sim.hand_poses()),
            environment_state=sim.environment_state(),
            effort=np.zeros(14),
        )
        q_target, tau_ff = controller.act(obs, active)
        controller.sync(q_target)
        sim.step(q_target, tau_ff, grippers)
    return pose_errors(*sim.hand_poses(), target, q0)


def test_ik_gravity_reaches_the_target_through_the_physics(sim):
    dp, da = run_loop(sim, IKController(gravity_compensation=True), LOOP_OFFSET)
    # Measured: 0.4 / 0.5 mm, 0.09° / 0.08°.
    assert dp.max() < POS_TOL_M, dp
    assert da.max() < ANGLE_TOL_RAD, np.rad2deg(da)


def test_ik_without_gravity_compensation_sags(sim):
    dp, da = run_loop(sim, IKController(gravity_compensation=False), LOOP_OFFSET)
    # Measured: 16.2 / 14.0 mm and 3.6° / 3.2°: the PD alone leaves a steady-state error.
    assert np.all((dp > POS_TOL_M) & (dp < 0.05)), dp
    assert np.all(da < np.deg2rad(10.0)), np.rad2deg(da)


def test_unreachable_target_keeps_the_solution_smooth(ik, home_palms):
    _, q0 = home_palms
    m = ik.model
    ik.reset(HOME_Q)
    xpos = ik.configuration.data.xpos
    # The torso's orientation is the identity (checked in test_tasks): torso frame = world − torso.
    shoulders = (
        np.array([xpos[m.body(f"{s}_shoulder_pitch_link").id] for s in ("left", "right")])
        - xpos[m.body("torso_link").id]
    )
    target = shoulders + np.array([0.6, 0.0, 0.0])
    history = np.array([ik.solve(target, q0) for _ in range(150)])
    dp, _ = pose_errors(*ik.palm_poses(), target, q0)
    assert dp.min() > 0.05  # really out of reach
    steps = np.diff(history, axis=0)
    assert np.abs(steps[50:]).max() < 0.05
    last = steps[-100:]
    signs = np.sign(np.where(np.abs(last) > 1e-12, last, 0.0))
    flips = np.sum(signs[1:] * signs[:-1] < 0, axis=0)
    variation = np.abs(last).sum(axis=0)
    # Measured: at most 1 flip per joint, total variation ≤ 0.07 rad.
    assert np.all((flips <= 2) | (variation < 0.05)), (flips, variation)
    assert np.all(np.isfinite(history))


@pytest.mark.parametrize("active", [(True, False), (False, True)], ids=["left_only", "right_only"])
def test_inactive_arm_keeps_its_joints(ik, home_palms, active):
    p0, q0 = home_palms
    start = HOME_Q + np.tile([0.05, 0.0, 0.02, -0.05, 0.0, 0.03, 0.0], 2)
    ik.reset(start)
    target = p0 + OFFSETS["forward_out"]
    on = np.repeat(np.array(active), 7)
    for _ in range(30):
        q = ik.solve(target, q0, active=np.array(active))
        np.testing.assert_array_equal(q[~on], start[~on])
        np.testing.assert_array_equal(ik.q[~on], start[~on])
    assert np.abs(q[on] - start[on]).max() > 0.05  # the active arm moved
    # Re-activating both arms moves the frozen one again.
    q = ik.solve(target, q0, active=np.array([True, True]))
    assert np.abs(q[~on] - start[~on]).max() > 0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("position_cost", -1.0),
        ("orientation_cost", float("nan")),
        ("lm_damping", -0.5),
        ("posture_cost", float("inf")),
        ("solver_damping", -1e-3),
        ("hand_torso_min_distance", -0.01),
        ("max_joint_speed", 0.0),
        ("max_joint_speed", float("nan")),
        ("iterations", 0),
    ],
)
def test_ik_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"IKConfig.{field}"):
        IKConfig(**{field: value})


def test_hand_torso_collision_avoidance_is_active():
    """mink drops pairs that fail contype/conaffinity: the IK must keep hand–torso pairs."""
    import mink

    ik = ArmIK()
    (limit,) = [lim for lim in ik.limits if isinstance(lim, mink.CollisionAvoidanceLimit)]
    torso = ik.model.body("torso_link").id
    bodies = {(ik.model.geom_bodyid[a], ik.model.geom_bodyid[b]) for a, b in limit.geom_id_pairs}
    for side in ("left", "right"):
        hand = ik.model.body(f"{side}_gripper").id
        assert (hand, torso) in bodies or (torso, hand) in bodies


def test_a_target_inside_the_torso_keeps_the_palm_outside():
    ik = ArmIK()
    p0, q0 = ik.palm_poses()
    target = p0.copy()
    target[0] = [0.05, 0.0, 0.0]  # the torso's centre, in the torso frame
    for _ in range(150):
        ik.solve(target, q0)
    import mujoco

    d = mujoco.MjData(ik.model)
    d.qpos[:] = ik.q
    mujoco.mj_forward(ik.model, d)
    torso = ik.model.body("torso_link").id
    hand = ik.model.body("left_gripper").id
    fromto = np.zeros(6)
    dmin = min(
        mujoco.mj_geomDistance(ik.model, d, a, b, 0.5, fromto)
        for a in range(ik.model.ngeom)
        if ik.model.geom_bodyid[a] == hand
        for b in range(ik.model.ngeom)
        if ik.model.geom_bodyid[b] == torso
    )
    assert dmin > 0.0, f"palm penetrates the torso by {-dmin * 1000:.1f} mm"
