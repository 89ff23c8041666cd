"""The stand-in batched env speaks the batched-env interface (keys, shapes, SAME_STEP
autoreset, set_alpha), and the factory picks it when the batched env is absent."""

from __future__ import annotations

import numpy as np
import pytest

from finetune.envs import batched_env_class, resolve_env_kind
from finetune.standin_env import INFO_KEYS, OBS_KEYS, StandInVecEnv
from teleop_data.contract import FEATURE_DIMS, TASKS


def test_interface_and_same_step_autoreset() -> None:
    env = StandInVecEnv(num_envs=2, tasks=["door", "pick_place"])
    for e in env.envs:
        e.sim.task.max_duration_s = 0.1  # 5 ticks: the time limit truncates
    obs, info = env.reset(seed=5, options={"alpha": np.array([0.0, 0.5])})
    for k in OBS_KEYS:
        assert obs[k].shape == (2, FEATURE_DIMS[k]) and obs[k].dtype == np.float32
    assert set(INFO_KEYS) <= set(info)
    np.testing.assert_array_equal(info["episode_seed"], [5, 6])
    np.testing.assert_array_equal(info["task_index"], [TASKS.index("door"), 0])
    np.testing.assert_array_equal(info["alpha"], [0.0, 0.5])
    env.set_alpha(np.array([0.25, 1.0]))
    home = info["q"][0].copy()
    for _ in range(5):
        obs, rew, term, trunc, info = env.step(np.tile(np.r_[home, np.zeros(14)], (2, 1)))
        assert rew.shape == (2,) and info["active"].shape == (2, 2)
    assert trunc.all() and not term.any() and info["_final"].all()
    np.testing.assert_array_equal(info["final_info"]["elapsed_steps"], [5, 5])
    np.testing.assert_array_equal(info["final_info"]["alpha"], [0.0, 0.5])  # ended episodes
    np.testing.assert_array_equal(info["elapsed_steps"], [0, 0])  # new episodes began
    np.testing.assert_array_equal(info["alpha"], [0.25, 1.0])
    assert (info["episode_seed"] != [5, 6]).all()
    assert info["final_obs"]["observation.state"].shape == (2, 28)
    with pytest.raises(ValueError, match="alpha must be in \\[0, 1\\]"):
        env.set_alpha(np.array([0.5, 1.5]))
    with pytest.raises(ValueError, match="no domain randomisation"):
        StandInVecEnv(num_envs=1, randomization=object())


def test_auto_picks_the_batched_env_when_importable() -> None:
    expected = "vector" if batched_env_class() is not None else "standin"
    assert resolve_env_kind("auto") == expected
    with pytest.raises(ValueError, match="auto, vector, standin"):
        resolve_env_kind("cuda")


@pytest.mark.parametrize("kind", ["vector", "standin"])
def test_make_vec_env_sets_the_force_at_full_level(kind: str) -> None:
    """EnvConfig.force_full_n reaches the env: at α = 0.5 of 40 N every held palm force is 20 N."""
    from finetune.envs import make_vec_env
    from teleop_data.contract import PRIV_WRENCH

    env = make_vec_env(kind, 2, ("pick_place",), False, nthread=1, force_full_n=40.0)
    env.set_alpha(np.full(2, 0.5))
    obs, info = env.reset(seed=3, options={"alpha": np.full(2, 0.5)})
    a = np.concatenate([info["q"], np.zeros((2, 14))], axis=1)
    for _ in range(85):
        *_, info = env.step(a)
    wrench = np.asarray(info[PRIV_WRENCH])
    np.testing.assert_allclose(np.linalg.norm(wrench[:, 0:3], axis=1), 20.0, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(wrench[:, 6:9], axis=1), 20.0, rtol=1e-9)
