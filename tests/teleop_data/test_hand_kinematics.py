"""``observation.hand``: forward kinematics of the measured joints, one definition for the
environments and the converter (teleop_data.hand_kinematics)."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_data.contract import OBS_HAND, PRIV_HAND_POSE, TASKS, pack_hand
from teleop_data.controllers import make_controller
from teleop_data.env import G1TeleopEnv
from teleop_data.hand_kinematics import HandKinematics
from teleop_data.sim import TeleopSim


@pytest.fixture(scope="module")
def fk() -> HandKinematics:
    return HandKinematics()


@pytest.mark.parametrize("task", TASKS)
def test_kinematics_equals_the_scene_palm_poses_bit_for_bit(fk, task) -> None:
    """The arms-only model gives exactly TeleopSim.hand_poses for any joint positions, in every
    task's scene (the task objects do not move the torso)."""
    sim = TeleopSim(task)
    sim.reset(3)
    rng = np.random.default_rng(7)
    qs = sim.joint_state()[0] + rng.normal(0.0, 0.3, (5, 14))
    pos, quat = fk.poses(qs)
    for i, q in enumerate(qs):
        sim.data.qpos[sim.index.qpos] = q
        sim.forward_kinematics()
        p_ref, q_ref = sim.hand_poses()
        assert np.array_equal(pos[i], p_ref) and np.array_equal(quat[i], q_ref)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-12)


def test_bad_shapes_are_refused_naming_them(fk) -> None:
    with pytest.raises(ValueError, match=r"q of shape \(n, 14\), got \(14,\)"):
        fk.poses(np.zeros(14))
    with pytest.raises(ValueError, match=r"pack_hand needs positions \(…, 2, 3\)"):
        pack_hand(np.zeros((2, 4)), np.zeros((2, 4)))


def test_pack_hand_layout() -> None:
    pos = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    quat = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]])
    assert pack_hand(pos, quat).tolist() == [
        1,
        2,
        3,
        0.1,
        0.2,
        0.3,
        0.4,
        4,
        5,
        6,
        0.5,
        0.6,
        0.7,
        0.8,
    ]
    assert pack_hand(np.stack([pos, pos]), np.stack([quat, quat])).shape == (2, 14)


def test_env_observes_the_palm_pose_of_the_tick_start() -> None:
    """G1TeleopEnv's observation.hand is the palm pose the observation's joints give, i.e. the
    true pose after the previous tick (privileged.hand_pose of the previous step's info)."""
    env = G1TeleopEnv("door")
    ctrl = make_controller("ik")
    obs, info = env.reset(seed=4)
    ctrl.reset(env.sim.joint_state()[0])
    fk = HandKinematics()
    moved = 0.0
    first = obs[OBS_HAND].copy()
    for _ in range(60):
        q_obs = obs["observation.state"][:14].astype(float)
        np.testing.assert_allclose(obs[OBS_HAND], fk.observation(q_obs[None])[0], atol=2e-6)
        np.testing.assert_array_equal(obs[OBS_HAND], info[PRIV_HAND_POSE].astype(np.float32))
        q, tau = ctrl.act(env.loop._pending[5], env.loop.active)
        obs, _, _, _, info = env.step(np.concatenate([q, tau]))
        moved = max(moved, float(np.abs(obs[OBS_HAND][:3] - first[:3]).max()))
    assert moved > 0.01  # the operator moved the hand: the observation followed it
