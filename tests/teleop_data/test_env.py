"""The gymnasium environment: seeding, the contract, equivalence with the teleop loop."""

from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np
import pytest

import teleop_data.env  # noqa: F401  (registers G1Teleop-v0)
from teleop_data.contract import ACTION, FEATURE_DIMS, OBS_STATE, OBS_VR, PRIV_WRENCH
from teleop_data.controllers import make_controller
from teleop_data.env import ENV_ID, G1TeleopEnv
from teleop_data.loop import TeleopLoop
from teleop_data.operators import make_operator
from teleop_data.sim import TeleopSim

logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)


@pytest.fixture(scope="module")
def env() -> G1TeleopEnv:
    return G1TeleopEnv("pick_place")


def _hold_action(env: G1TeleopEnv) -> np.ndarray:
    return np.concatenate([env.sim.joint_state()[0], np.zeros(14)])


def test_reset_is_deterministic_from_a_seed(env):
    runs = []
    for seed in (7, 7, 8):
        obs, info = env.reset(seed=seed)
        traj = [obs[OBS_STATE].copy()]
        a = _hold_action(env)
        for _ in range(30):
            obs, *_ = env.step(a)
            traj.append(np.concatenate([obs[OBS_STATE], obs[OBS_VR]]))
        runs.append((info["layout"], np.concatenate([t.ravel() for t in traj])))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][0] != runs[2][0]


def test_observations_follow_the_contract(env):
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    for key, value in obs.items():
        assert value.shape == (FEATURE_DIMS[key],) and value.dtype == np.float32
    assert env.action_space.shape == (FEATURE_DIMS[ACTION],)
    assert info[PRIV_WRENCH].shape == (FEATURE_DIMS[PRIV_WRENCH],)
    with pytest.raises(ValueError, match=r"action must have shape \(28,\)"):
        env.step(np.zeros(27))


def test_env_driven_by_ik_equals_the_ik_loop():
    """Stepping the env with IK+PD actions reproduces TeleopLoop with the IK controller exactly."""
    seed = 5
    sim = TeleopSim("door")
    loop = TeleopLoop(sim, make_controller("ik"), make_operator("door"))
    loop.reset(seed)
    ref = [loop.tick().q for _ in range(120)]

    env = G1TeleopEnv("door")
    env.reset(seed=seed)
    ctrl = make_controller("ik")
    ctrl.reset(env.sim.joint_state()[0])
    got = []
    for _ in range(120):
        q_cmd, tau = ctrl.act(env.loop._pending[-1], env.loop.active)
        env.step(np.concatenate([q_cmd, tau]))
        ctrl.sync(env.sim._prev_target)
        got.append(env.sim.joint_state()[0])
    np.testing.assert_array_equal(np.array(got), np.array(ref))


def test_vectorises_in_one_process():
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID, task="door") for _ in range(2)])
    obs, _ = venv.reset(seed=[0, 1])
    assert obs[OBS_STATE].shape == (2, 28)
    a = np.tile(np.concatenate([obs[OBS_STATE][0, :14], np.zeros(14)]), (2, 1))
    obs, reward, term, trunc, _ = venv.step(a)
    assert reward.shape == (2,) and not term.any() and not trunc.any()
    venv.close()
