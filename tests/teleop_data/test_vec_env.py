"""The batched environment against the single one: same seeds and actions, same trajectories."""

from __future__ import annotations

import logging

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import teleop_data.env  # noqa: F401  (registers G1Teleop-v0 and its vector entry point)
from teleop_data.contract import (
    DYNAMICS_DIM,
    FEATURE_DIMS,
    OBS_STATE,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    TASKS,
)
from teleop_data.controllers import make_controller
from teleop_data.env import ENV_ID, G1TeleopEnv
from teleop_data.forces import ForceConfig
from teleop_data.robot import GRIPPER_OPEN_M
from teleop_data.tasks.pick_place import PickPlace
from teleop_data.vec_env import G1TeleopVecEnv

logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)

TICKS = 110
"""Long enough for the clutch to engage, the IK to move the arms and forces to start (1 s)."""
EXACT_KEYS = (PRIV_WRENCH, PRIV_DYNAMICS, "tau", "active", "success")
HAND_POSE_TOL = 1e-12
"""Palm quaternions go through a numpy ``mju_mat2Quat`` (1 ulp from MuJoCo's)."""


def _reference(task: str, seed: int, ticks: int, force: float):
    """Run G1TeleopEnv under IK+PD; return its actions, observations, rewards and infos."""
    env = G1TeleopEnv(task, force=force)
    ctrl = make_controller("ik")
    obs, info = env.reset(seed=seed)
    ctrl.reset(env.sim.joint_state()[0])
    actions, observations, rewards, infos = [], [obs], [], [info]
    for _ in range(ticks):
        q, tau = ctrl.act(env.loop._pending[5], env.loop.active)
        a = np.concatenate([q, tau])
        obs, r, *_, info = env.step(a)
        actions.append(a)
        observations.append(obs)
        rewards.append(r)
        infos.append(info)
    return actions, observations, rewards, infos


@pytest.mark.parametrize("task", TASKS)
def test_vec_env_reproduces_the_single_env(task):
    """Two slots, seeds s and s+1, IK actions recorded on G1TeleopEnv: every observation
    bit-identical (float32), joint state, torques, wrench, reward bit-identical (float64),
    the palm poses within 1e-12."""
    seed, force = 21, 6.0
    refs = [_reference(task, seed + k, TICKS, force) for k in range(2)]
    venv = G1TeleopVecEnv(num_envs=2, tasks=task, force=force, nthread=1)
    obs, info = venv.reset(seed=seed)
    for k in range(2):
        for key, v in obs.items():
            np.testing.assert_array_equal(v[k], refs[k][1][0][key], err_msg=key)
    worst_pose = 0.0
    for t in range(TICKS):
        obs, reward, term, trunc, info = venv.step(np.stack([r[0][t] for r in refs]))
        assert not term.any() and not trunc.any()
        for k, (_, ref_obs, ref_rew, ref_info) in enumerate(refs):
            for key, v in obs.items():
                np.testing.assert_array_equal(v[k], ref_obs[t + 1][key], err_msg=f"{key} t={t}")
            assert reward[k] == ref_rew[t]
            for key in EXACT_KEYS:
                np.testing.assert_array_equal(info[key][k], ref_info[t + 1][key], err_msg=key)
            np.testing.assert_array_equal(info["held_arms"][k], ref_info[t + 1]["held"])
            worst_pose = max(
                worst_pose,
                float(np.abs(info[PRIV_HAND_POSE][k] - ref_info[t + 1][PRIV_HAND_POSE]).max()),
            )
    assert worst_pose <= HAND_POSE_TOL
    assert np.abs(info[PRIV_WRENCH]).max() > 0.5  # the forces were on
    assert info["active"].any()  # and the operator had engaged


def test_box_touch_sensor_matches_the_contact_list():
    """pick_place's success reads "no finger touches the box" from contact sensors in the
    batch; they agree with PickPlace.box_held on MuJoCo's contact list, touching and not."""
    venv = G1TeleopVecEnv(num_envs=1, tasks="pick_place", nthread=1)
    venv.reset(seed=3)
    scene = venv._groups[0][2]
    m = scene.model
    task = PickPlace()
    task.bind(m)
    palm = scene.site_xpos[0, scene.index.palm_sites[1]].copy()
    seen = set()
    for shift, finger in ((0.0, 0.01), (0.0, GRIPPER_OPEN_M), (0.25, 0.01)):
        qpos = scene.qpos[0].copy()
        qpos[task._qadr : task._qadr + 3] = palm + [0.0, 0.0, shift]
        qpos[scene.index.finger_qpos[1]] = finger
        scene.qpos[0] = qpos
        scene.qvel[0] = 0.0
        scene.batch.step(nstep=1)  # the sensors see the state the step started from
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        expected = task.box_held(d)
        assert bool(scene.box_touched()[0]) == expected, (shift, finger)
        seen.add(expected)
    assert seen == {True, False}


def test_autoreset_gives_the_final_observation_and_truncates(monkeypatch):
    monkeypatch.setattr(PickPlace, "max_duration_s", 0.3)  # 15 ticks
    seed = 4
    single = G1TeleopEnv("pick_place")
    obs0, _ = single.reset(seed=seed)
    hold = np.concatenate([single.sim.joint_state()[0], np.zeros(14)])
    ref = [single.step(hold) for _ in range(15)]
    assert ref[-1][3] and not ref[-1][2]  # the single env truncates at tick 15
    venv = G1TeleopVecEnv(num_envs=1, tasks="pick_place", nthread=1)
    venv.reset(seed=seed)
    for t in range(15):
        obs, _, term, trunc, info = venv.step(hold[None])
        if t < 14:
            assert not (term[0] or trunc[0]) and "_final" not in info
    assert trunc[0] and not term[0] and info["_final"][0]
    for key, v in info["final_obs"].items():
        np.testing.assert_array_equal(v[0], ref[-1][0][key], err_msg=key)
    assert info["final_info"]["elapsed_steps"][0] == 15
    # The returned observation is the next episode's first, with its own seed.
    new_seed = int(info["episode_seed"][0])
    assert new_seed != seed and info["elapsed_steps"][0] == 0
    fresh, _ = single.reset(seed=new_seed)
    for key, v in obs.items():
        np.testing.assert_array_equal(v[0], fresh[key], err_msg=key)


def test_seeds_reproduce_across_autoresets(monkeypatch):
    monkeypatch.setattr(PickPlace, "max_duration_s", 0.2)
    runs = []
    for seed in (9, 9, 10):
        venv = G1TeleopVecEnv(num_envs=3, tasks="pick_place", nthread=1)
        obs, info = venv.reset(seed=seed)
        a = np.concatenate([info["q"], np.zeros((3, 14))], axis=1)
        traj = [obs[OBS_STATE].copy()]
        for _ in range(25):
            obs, *_, info = venv.step(a)
            traj.append(obs[OBS_STATE].copy())
        runs.append((np.stack(traj), info["episode_seed"].copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert not np.array_equal(runs[0][0], runs[2][0])
    assert not np.array_equal(runs[0][1], runs[2][1])


def test_make_vec_and_the_contract():
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", tasks="all")
    venv = envs.unwrapped if hasattr(envs, "unwrapped") else envs
    assert isinstance(venv, G1TeleopVecEnv)
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    for key, v in obs.items():
        assert v.shape == (3, FEATURE_DIMS[key]) and v.dtype == np.float32
    assert info[PRIV_DYNAMICS].shape == (3, DYNAMICS_DIM)
    assert info["task_index"].tolist() == [0, 1, 2]
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 28\)"):
        envs.step(np.zeros((3, 27)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tasks": "stack"}, "unknown task 'stack'; valid tasks: pick_place, door"),
        ({"tasks": ["door", "fly"]}, "unknown task 'fly'"),
        ({"num_envs": 0}, "num_envs must be an integer >= 1"),
        ({"nthread": 0}, "nthread must be an integer >= 1"),
        ({"force": -1.0}, "magnitude_n must be ≥ 0"),
    ],
)
def test_bad_configuration_is_refused_naming_it(kwargs, match):
    args = {"num_envs": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        G1TeleopVecEnv(**args)


def test_alpha_outside_unit_interval_is_refused():
    venv = G1TeleopVecEnv(num_envs=2, tasks="door", nthread=1)
    with pytest.raises(ValueError, match=r"alpha must be in \[0, 1\]; got \[1.5\] at slots \[1\]"):
        venv.set_alpha(np.array([0.5, 1.5]))
    with pytest.raises(ValueError, match="alpha must be in"):
        venv.reset(seed=0, options={"alpha": np.array([-0.1, 0.2])})
    with pytest.raises(ValueError, match="unknown reset options"):
        venv.reset(seed=0, options={"beta": 1})


def test_alpha_scales_the_applied_force():
    """Same seeds, α = 1 and α = 0.5: the palm forces of every tick differ by exactly 2×, and
    info reports each episode's α."""
    walls = {}
    for alpha in (1.0, 0.5):
        venv = G1TeleopVecEnv(num_envs=2, tasks="pick_place", force=ForceConfig(), nthread=1)
        venv.set_alpha(np.full(2, alpha))
        obs, info = venv.reset(seed=5)
        assert info["alpha"].tolist() == [alpha, alpha]
        a = np.concatenate([info["q"], np.zeros((2, 14))], axis=1)
        w = []
        for _ in range(80):  # forces start after 1 s (50 ticks)
            *_, info = venv.step(a)
            w.append(info[PRIV_WRENCH].copy())
        walls[alpha] = np.stack(w)
    assert np.abs(walls[1.0]).max() > 1.0
    np.testing.assert_array_equal(walls[0.5] * 2.0, walls[1.0])


def test_gripper_opening_matches_the_command():
    venv = G1TeleopVecEnv(num_envs=1, tasks="door", nthread=1)
    venv.reset(seed=1)
    scene = venv._groups[0][2]
    assert np.allclose(scene.ctrl[0, scene.index.fingers.ravel()], GRIPPER_OPEN_M)
