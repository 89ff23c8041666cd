"""The rollout's and the update's fast paths give the values of their references: the numpy arm
mask, the log-probability with the std given, the critic input written in place, the BC policy
on the actor's context and in a helper thread, Adam's foreach step."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from helpers import FakeVecEnv, tiny_spec
from test_backends import assert_same

from finetune.actor_critic import (
    CRITIC_DIM,
    CRITIC_FEATURES,
    Actor,
    Critic,
    Normaliser,
    arm_mask,
    arm_mask_numpy,
    critic_observation,
    load_pretrained,
)
from finetune.algorithms.ppo import PPO
from finetune.config import ActorConfig, CriticConfig, PPOConfig
from finetune.rollout import RolloutRequest, RolloutWorker, WorkerSpec
from finetune.storage.rollout_storage import build_sequences
from teleop_data.contract import OBS_STATE


def spec(policy_dir, n: int = 3, overlap_bc: bool = False) -> WorkerSpec:
    return tiny_spec(
        policy_dir, num_envs=n, steps_per_env=17, sequence_length=5, overlap_bc=overlap_bc
    )


def test_arm_mask_puts_each_arm_on_its_joint_and_torque_dims() -> None:
    active = np.random.default_rng(0).random((9, 2)) < 0.5
    m = arm_mask_numpy(active)
    assert m.shape == (9, 28) and m.dtype == bool
    for arm, (q, tau) in enumerate(((slice(0, 7), slice(14, 21)), (slice(7, 14), slice(21, 28)))):
        for dims in (q, tau):
            np.testing.assert_array_equal(m[:, dims], np.repeat(active[:, arm : arm + 1], 7, 1))
    np.testing.assert_array_equal(arm_mask(torch.from_numpy(active)).numpy(), m)


def test_log_prob_given_std_equals_log_prob(tiny_policy) -> None:
    policy, pre, post = load_pretrained(tiny_policy)
    actor = Actor(policy, Normaliser.from_processors(pre, post))
    actor.init_std(0.03, 0.7)
    g = torch.Generator().manual_seed(2)
    mean = torch.randn(33, 28, generator=g)
    action = mean + 0.2 * torch.randn(33, 28, generator=g)
    mask = arm_mask(torch.rand(33, 2, generator=g) < 0.6).float()
    with torch.no_grad():
        fast = actor.log_prob_given_std(mean, action, mask, policy.std)
        ref = actor.log_prob(mean, action, mask)
    torch.testing.assert_close(fast, ref, rtol=0.0, atol=0.0)


def test_critic_observation_equals_its_parts(tiny_policy) -> None:
    _, pre, post = load_pretrained(tiny_policy)
    norm = Normaliser.from_processors(pre, post)
    rng = np.random.default_rng(3)
    n = 4
    data = {key: rng.normal(size=(n, w)) for key, w in CRITIC_FEATURES}
    data["alpha"] = np.array([0.5, np.nan, 0.0, np.nan])  # NaN: an episode without α
    data["time_left_s"] = rng.random(n)
    obs = {k: v for k, v in data.items() if k.startswith("observation")}
    info = {k: v for k, v in data.items() if not k.startswith("observation")}
    parts = [
        norm.state(v) if key == OBS_STATE else np.reshape(v, (n, -1)).astype(np.float32)
        for key, v in ((key, data[key]) for key, _ in CRITIC_FEATURES)
    ]
    want = np.nan_to_num(np.concatenate(parts, axis=1), nan=0.0)
    got = critic_observation(obs, info, norm)
    assert got.dtype == np.float32 and got.shape == (n, CRITIC_DIM)
    np.testing.assert_array_equal(got, want)
    assert got[1, -2] == 0.0 and got[0, -2] == 0.5


def test_bc_shares_the_actors_context(tiny_policy) -> None:
    w = RolloutWorker(spec(tiny_policy), env=FakeVecEnv(3))
    assert not w._bc_own_context  # one folder: one config
    obs, _ = w.env.reset(seed=0)
    vr, _, task, hand, *extra = w._inputs(obs)
    torch.testing.assert_close(
        w.bc.context(task, vr, hand, *extra),
        w.actor.context(task, vr, hand, *extra),
        rtol=0.0,
        atol=0.0,
    )


def test_overlapped_bc_gives_the_same_trajectories(tiny_policy) -> None:
    """The BC step in a helper thread (``overlap_bc``) changes no value; episodes end inside."""
    trajs = []
    for overlap in (False, True):
        w = RolloutWorker(spec(tiny_policy, overlap_bc=overlap), env=FakeVecEnv(3))
        weights = {k: v.numpy() + 0.01 for k, v in w.actor.policy.state_dict().items()}
        first = w.collect(RolloutRequest(weights, np.zeros(3), 0.5, noise_seed=4, reset_seed=5))
        trajs.append((first, w.collect(RolloutRequest(None, np.zeros(3), 0.5, noise_seed=6))))
        w.close()
    (a1, a2), (b1, b2) = trajs
    assert a2.episode_start.sum() > 0 and not np.array_equal(a1.mean, a1.bc_mean)
    assert_same(a1, b1)
    assert_same(a2, b2)


def adam_single_tensor(ppo: PPO) -> None:
    for opt in (ppo.actor_opt, ppo.critic_opt):
        for group in opt.param_groups:
            group["foreach"] = False


@pytest.mark.parametrize("reload", [False, True])
def test_foreach_adam_equals_the_single_tensor_loop(tiny_policy, reload: bool) -> None:
    """Two PPO updates with Adam's foreach step (the default) and with its per-tensor loop
    give the same weights; a reloaded optimiser state keeps foreach on."""
    w = RolloutWorker(spec(tiny_policy, n=4), env=FakeVecEnv(4))
    tr = w.collect(RolloutRequest(None, np.zeros(4), 0.5, noise_seed=0, reset_seed=0))
    rng = np.random.default_rng(1)
    adv, ret = rng.normal(size=tr.reward.shape), rng.normal(size=tr.reward.shape)
    batch = build_sequences(tr, w.actor.policy, adv, ret, np.zeros_like(ret))
    actor0 = copy.deepcopy(w.actor.policy.state_dict())
    torch.manual_seed(0)
    critic = Critic((32,))
    critic0 = copy.deepcopy(critic.state_dict())
    acfg = ActorConfig(lr=1e-3, lr_min=1e-3, lr_max=1e-3, kl_stop=1e9)
    weights = []
    for foreach in (True, False):
        w.actor.policy.load_state_dict(actor0)
        critic.load_state_dict(critic0)
        ppo = PPO(w.actor, critic, PPOConfig(epochs=2, minibatches=2), acfg, CriticConfig())
        if reload:
            ppo.load_state_dict(ppo.state_dict())
        if not foreach:
            adam_single_tensor(ppo)
        assert all(g["foreach"] is foreach for g in ppo.actor_opt.param_groups)
        for seed in (0, 1):
            st = ppo.update(batch, True, 0.1, torch.Generator().manual_seed(seed))
            assert st.actor_steps == 4
        weights.append([p.detach().clone() for p in [*w.actor.parameters(), *critic.parameters()]])
    for a, b in zip(*weights, strict=True):
        torch.testing.assert_close(a, b, rtol=0.0, atol=0.0)
    assert not torch.equal(weights[0][0], actor0[next(iter(actor0))])  # the update moved it
