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
    DYNAMICS_INDEX,
    FEATURE_DIMS,
    OBS_HAND,
    OBS_STATE,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    TASKS,
)
from teleop_data.controllers import make_controller
from teleop_data.env import ENV_ID, G1TeleopEnv
from teleop_data.forces import ForceConfig
from teleop_data.hand_kinematics import HandKinematics
from teleop_data.randomization import RandomizationConfig
from teleop_data.robot import GRIPPER_OPEN_M
from teleop_data.safety import SafetyConfig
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


@pytest.mark.parametrize("force", [6.0, 0.0])
@pytest.mark.parametrize("task", TASKS)
def test_vec_env_reproduces_the_single_env(task, force):
    """Two slots, seeds s and s+1, IK actions recorded on G1TeleopEnv: every observation
    bit-identical (float32), joint state, torques, wrench, reward bit-identical (float64),
    the palm poses within 1e-12. With palm forces the substeps run one call each; without
    them (and no τ_ff) each tick is one call, its torques read from the sensor history."""
    seed = 21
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
    assert info["active"].any()  # the operator had engaged
    whole = venv._groups[0][2].whole_ticks
    if force:
        assert np.abs(info[PRIV_WRENCH]).max() > 0.5 and whole == 0  # the forces were on
    else:
        assert not info[PRIV_WRENCH].any() and whole == TICKS  # every tick in one call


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
    assert not info["held"][0] and not info["tau"][0].any()  # as reset() reports a new episode
    assert info["final_info"]["tau"][0].any()
    fresh, _ = single.reset(seed=new_seed)
    for key, v in obs.items():
        np.testing.assert_array_equal(v[0], fresh[key], err_msg=key)
    # And the new episode's physics goes on as the single env's (the batch continues its
    # steps from the reset rows' own stages, not the ended episode's).
    hold = np.concatenate([single.sim.joint_state()[0], np.zeros(14)])
    for t in range(10):
        ref_obs = single.step(hold)[0]
        obs = venv.step(hold[None])[0]
        for key, v in obs.items():
            np.testing.assert_array_equal(v[0], ref_obs[key], err_msg=f"{key} t={t}")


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


def test_alpha_with_alpha_full_n_is_a_force_in_newtons():
    """ForceConfig(alpha_full_n=40): α = 0.5 is a 20 N palm force (the evaluation's draw: a
    random direction, that magnitude), α = 0.25 exactly half of it on the same seeds."""
    walls = {}
    for alpha in (0.5, 0.25):
        fc = ForceConfig(alpha_full_n=40.0)
        venv = G1TeleopVecEnv(num_envs=2, tasks="pick_place", force=fc, nthread=1)
        venv.set_alpha(np.full(2, alpha))
        obs, info = venv.reset(seed=5)
        a = np.concatenate([info["q"], np.zeros((2, 14))], axis=1)
        w = []
        for _ in range(90):  # forces start after 1 s (50 ticks), ramp 0.5 s
            *_, info = venv.step(a)
            w.append(info[PRIV_WRENCH].copy())
        walls[alpha] = np.stack(w)
    held = walls[0.5][-5:]  # inside the first hold
    for palm in (slice(0, 3), slice(6, 9)):
        np.testing.assert_allclose(np.linalg.norm(held[:, :, palm], axis=-1), 20.0, rtol=1e-12)
    np.testing.assert_allclose(walls[0.25] * 2.0, walls[0.5], rtol=1e-12, atol=1e-12)


def test_gripper_opening_matches_the_command():
    venv = G1TeleopVecEnv(num_envs=1, tasks="door", nthread=1)
    venv.reset(seed=1)
    scene = venv._groups[0][2]
    assert np.allclose(scene.ctrl[0, scene.index.fingers.ravel()], GRIPPER_OPEN_M)


# ------------------------------------------------------------------------------ randomisation
def _dyn(info, name):
    return info[PRIV_DYNAMICS][:, DYNAMICS_INDEX[name]]


def test_randomised_values_lie_in_range_and_are_what_the_physics_uses():
    cfg = RandomizationConfig.paper()
    venv = G1TeleopVecEnv(num_envs=6, tasks="all", randomization=cfg, nthread=1)
    obs, info = venv.reset(seed=2)
    for name, (lo, hi) in (
        ("mass_scale", cfg.mass_scale),
        ("friction", cfg.friction),
        ("kp_scale", cfg.kp_scale),
        ("kd_scale", cfg.kd_scale),
        ("damping_scale", cfg.damping_scale),
        ("latency_s", cfg.latency_s),
        ("encoder_noise_rad", cfg.encoder_noise_rad),
    ):
        v = _dyn(info, name)
        assert ((v >= lo) & (v <= hi)).all(), (name, v)
        if name != "latency_s":
            assert np.unique(v).size == v.size, (name, v)  # drawn per episode
    for _, slots, scene, _ in venv._groups:
        m, ix = scene.model, scene.index
        mass = scene.batch.expanded("body_mass")
        fr = scene.batch.expanded("geom_friction")
        damp = scene.batch.expanded("dof_damping")
        gain = scene.batch.expanded("actuator_gainprm")
        bias = scene.batch.expanded("actuator_biasprm")
        robot = scene._robot_bodies
        for row, slot in enumerate(slots.tolist()):
            d = info[PRIV_DYNAMICS][slot]
            np.testing.assert_allclose(
                mass[row, robot], m.body_mass[robot] * d[DYNAMICS_INDEX["mass_scale"]], rtol=1e-12
            )
            np.testing.assert_allclose(
                fr[row, :, 0], m.geom_friction[:, 0] * d[DYNAMICS_INDEX["friction"]], rtol=1e-12
            )
            np.testing.assert_allclose(
                damp[row], m.dof_damping * d[DYNAMICS_INDEX["damping_scale"]], rtol=1e-12
            )
            kp = m.actuator_gainprm[ix.act_pd, 0] * d[DYNAMICS_INDEX["kp_scale"]]
            kd = -m.actuator_biasprm[ix.act_pd, 2] * d[DYNAMICS_INDEX["kd_scale"]]
            np.testing.assert_allclose(gain[row, ix.act_pd, 0], kp, rtol=1e-12)
            np.testing.assert_allclose(-bias[row, ix.act_pd, 1], kp, rtol=1e-12)
            np.testing.assert_allclose(-bias[row, ix.act_pd, 2], kd, rtol=1e-12)
            obj = scene._object_body
            kg = d[DYNAMICS_INDEX["object_mass_kg"]]
            if obj >= 0:
                assert mass[row, obj] == pytest.approx(kg, rel=1e-12)
                lo, hi = cfg.object_mass_scale
                assert lo * m.body_mass[obj] <= kg <= hi * m.body_mass[obj]
            else:
                assert kg == 0.0
            k = scene.latency[row]
            assert _dyn(info, "latency_s")[slot] == pytest.approx(k * scene.h, abs=1e-15)
    # Encoder noise on observation.state's positions only, within its amplitude; info is true.
    a = np.concatenate([info["q"], np.zeros((6, 14))], axis=1)
    for _ in range(3):
        obs, *_, info = venv.step(a)
        noise = obs[OBS_STATE][:, :14].astype(float) - info["q"]
        amp = _dyn(info, "encoder_noise_rad")[:, None]
        assert (np.abs(noise) <= amp + 1e-6).all()  # float32 rounding of the observation
        assert (np.abs(noise).max(axis=1) > 0.3 * amp[:, 0]).all()
        np.testing.assert_allclose(obs[OBS_STATE][:, 14:], info["qd"], rtol=1e-6, atol=1e-6)
        # observation.hand follows the noisy encoders (FK of the observed q), not the truth.
        fk = HandKinematics().observation(obs[OBS_STATE][:, :14].astype(float))
        np.testing.assert_allclose(obs[OBS_HAND], fk, atol=1e-5)
        off = np.abs(obs[OBS_HAND] - info[PRIV_HAND_POSE]).max(axis=1)
        assert (off > 1e-4).all() and (off < 0.05).all()


def test_default_randomization_is_nominal_and_bad_ranges_are_refused():
    assert not RandomizationConfig().active and RandomizationConfig.paper().active
    with pytest.raises(ValueError, match=r"RandomizationConfig.latency_s must be >= 0.*negative"):
        RandomizationConfig(latency_s=(-0.01, 0.01))
    with pytest.raises(ValueError, match=r"RandomizationConfig.friction must satisfy lo <= hi"):
        RandomizationConfig(friction=(1.2, 0.5))
    with pytest.raises(ValueError, match=r"RandomizationConfig.mass_scale is a scale"):
        RandomizationConfig(mass_scale=(-0.1, 1.0))
    with pytest.raises(ValueError, match=r"RandomizationConfig.encoder_noise_rad must be >= 0"):
        RandomizationConfig(encoder_noise_rad=(-0.01, 0.0))
    with pytest.raises(ValueError, match=r"latency_s must be <= 0.02 s"):
        RandomizationConfig(latency_s=(0.0, 0.05))
    with pytest.raises(ValueError, match="randomization must be a RandomizationConfig"):
        G1TeleopVecEnv(num_envs=1, randomization={"friction": (0.5, 1.0)})


@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_latency_of_k_substeps_delays_the_command_by_k(k):
    """A 0.1 rad step of one joint target: the PD target ramp (the integrator state) starts k
    substeps late, so after the tick it has covered (5 − k)/5 of the step, and it completes k
    substeps into the next tick."""
    h = 0.004
    cfg = RandomizationConfig(latency_s=(k * h, k * h))
    venv = G1TeleopVecEnv(num_envs=1, tasks="door", randomization=cfg, nthread=1)
    obs, info = venv.reset(seed=0)
    scene = venv._groups[0][2]
    assert scene.latency[0] == k and _dyn(info, "latency_s")[0] == pytest.approx(k * h)
    q0 = scene.act[0, scene.index.act_state].copy()
    hold = np.concatenate([q0, np.zeros(14)])[None]
    for _ in range(5):  # until the operator's first frames pass the input gate
        *_, info = venv.step(hold)
    assert not info["held"][0]
    np.testing.assert_array_equal(scene.act[0, scene.index.act_state], q0)
    step = np.zeros(14)
    step[3] = 0.1
    a = np.concatenate([q0 + step, np.zeros(14)])[None]
    venv.step(a)
    act = scene.act[0, scene.index.act_state]
    np.testing.assert_allclose(act - q0, step * (5 - k) / 5, atol=1e-12)
    venv.step(a)
    np.testing.assert_allclose(scene.act[0, scene.index.act_state] - q0, step, atol=1e-12)


def test_saturating_feedforward_is_bounded_as_in_the_single_env():
    """τ_ff at its limit, flipping sign: the per-substep speed bound acts in both envs, and the
    trajectories stay bit-identical (states, torques)."""
    seed = 8
    single = G1TeleopEnv("door")
    obs, _ = single.reset(seed=seed)
    venv = G1TeleopVecEnv(num_envs=1, tasks="door", nthread=1)
    vobs, _ = venv.reset(seed=seed)
    lim = single.action_space.high[14:].astype(float)
    top = 0.0
    for t in range(60):
        sign = 1.0 if (t // 15) % 2 == 0 else -1.0
        a = np.concatenate(
            [obs[OBS_STATE][:14].astype(float), sign * lim * ((-1) ** np.arange(14))]
        )
        obs, _, _, _, info = single.step(a)
        vobs, _, _, _, vinfo = venv.step(a[None])
        np.testing.assert_array_equal(vobs[OBS_STATE][0], obs[OBS_STATE], err_msg=f"t={t}")
        np.testing.assert_array_equal(vinfo["tau"][0], info["tau"])
        top = max(top, float(np.abs(vinfo["qd"][0]).max()))
    assert 3.0 < top <= SafetyConfig().max_joint_speed


@pytest.mark.slow  # ~8 s on an idle core: a whole episode in both envs
def test_a_whole_episode_ends_as_in_the_single_env():
    """door under IK+PD until the operator saves it: the vec env terminates on the same tick
    with the same success, and its final observation is the single env's last."""
    seed = 1000
    env = G1TeleopEnv("door")
    ctrl = make_controller("ik")
    obs, _ = env.reset(seed=seed)
    ctrl.reset(env.sim.joint_state()[0])
    venv = G1TeleopVecEnv(num_envs=1, tasks="door", nthread=1)
    venv.reset(seed=seed)
    for t in range(2000):
        q, tau = ctrl.act(env.loop._pending[5], env.loop.active)
        a = np.concatenate([q, tau])
        obs, r, term, trunc, info = env.step(a)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(a[None])
        assert (vterm[0], vtrunc[0], vr[0]) == (term, trunc, r), t
        if term or trunc:
            break
        for key, v in vobs.items():
            np.testing.assert_array_equal(v[0], obs[key], err_msg=f"{key} t={t}")
    assert term and info["success"]  # the operator saved a successful episode
    assert vinfo["_final"][0] and vinfo["final_info"]["success"][0]
    for key, v in vinfo["final_obs"].items():
        np.testing.assert_array_equal(v[0], obs[key], err_msg=key)
    assert vinfo["elapsed_steps"][0] == 0 and vinfo["final_info"]["elapsed_steps"][0] == t + 1


def test_randomised_forced_mixed_tasks_autoreset_and_stay_finite(monkeypatch):
    """All tasks, paper ranges, palm forces and α, episodes of 0.3 s: 40 ticks through two
    autoresets per slot; everything finite, new draws per episode, non-finite actions held."""
    from teleop_data.tasks.bimanual_insert import BimanualInsert
    from teleop_data.tasks.door import Door

    for cls in (PickPlace, Door, BimanualInsert):
        monkeypatch.setattr(cls, "max_duration_s", 0.3)
    venv = G1TeleopVecEnv(
        num_envs=3, tasks="all", force=8.0, randomization=RandomizationConfig.paper(), nthread=1
    )
    venv.set_alpha(np.array([0.2, 0.6, 1.0]))
    obs, info = venv.reset(seed=12)
    first = info[PRIV_DYNAMICS].copy()
    a = np.concatenate([info["q"], np.zeros((3, 14))], axis=1)
    ends = 0
    for t in range(40):
        act = a.copy()
        if t == 20:
            act[1, 3] = np.nan  # slot 1, left arm
        obs, r, term, trunc, info = venv.step(act)
        ends += int((term | trunc).sum())
        assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(r).all()
        if t == 20:
            assert info["held_arms"][1].tolist() == [True, False]
    assert ends == 6
    assert not np.array_equal(first, info[PRIV_DYNAMICS])
    np.testing.assert_array_equal(info["alpha"], [0.2, 0.6, 1.0])


def test_batched_rotations_match_mujoco():
    """transforms' batched rotations against mju_quat2Mat / mju_mat2Quat on random rotations (all
    four branches of mat2quat, batched and the all-positive-trace fast path): within 1 ulp."""
    from teleop_data.transforms import mat2quat_batch as mat2quat
    from teleop_data.transforms import quat2mat_batch as quat2mat

    rng = np.random.default_rng(0)
    q = rng.normal(size=(400, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[0] = [1.0, 0.0, 0.0, 0.0]
    mats = quat2mat(q)
    ref_m = np.empty((400, 9))
    ref_q = np.empty((400, 4))
    for i in range(400):
        mujoco.mju_quat2Mat(ref_m[i], q[i])
        mujoco.mju_mat2Quat(ref_q[i], mats[i].ravel())
    np.testing.assert_allclose(mats.reshape(-1, 9), ref_m, rtol=0, atol=4.5e-16)
    tr = np.trace(mats, axis1=1, axis2=2)
    assert (tr < 0).sum() > 50  # the other branches are exercised
    np.testing.assert_allclose(mat2quat(mats), ref_q, rtol=0, atol=4.5e-16)
    pos = tr > 0
    np.testing.assert_allclose(mat2quat(mats[pos]), ref_q[pos], rtol=0, atol=4.5e-16)
