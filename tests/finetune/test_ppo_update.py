"""The PPO update moves the actor the right way: actions with positive advantage become more
likely, those with negative advantage less; the critic's loss falls; a hard KL stop stops."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import FakeVecEnv, tiny_spec

from finetune.actor_critic import Critic
from finetune.algorithms.ppo import PPO
from finetune.config import ActorConfig, CriticConfig, PPOConfig
from finetune.rollout import RolloutRequest, RolloutWorker
from finetune.storage.rollout_storage import build_sequences


def rollout(policy_dir):
    spec = tiny_spec(policy_dir, num_envs=4, steps_per_env=24, sequence_length=8)
    w = RolloutWorker(spec, env=FakeVecEnv(4))
    return w, w.collect(RolloutRequest(None, np.zeros(4), 0.5, noise_seed=0, reset_seed=0))


def log_probs(w, b) -> torch.Tensor:
    with torch.no_grad():
        mean = w.actor.sequence_mean(b.vr, b.state, b.task, b.prev_action, b.carry)
        return w.actor.log_prob(mean, b.action, b.mask)


def test_update_follows_the_advantage_sign(tiny_policy) -> None:
    w, tr = rollout(tiny_policy)
    rng = np.random.default_rng(0)
    adv = rng.choice([-1.0, 1.0], size=tr.reward.shape)
    ret = rng.normal(size=tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, adv, ret, np.zeros_like(ret))
    before = log_probs(w, b)
    critic = Critic((32,))
    critic.ret_norm.update(torch.from_numpy(ret.reshape(-1, 1)))
    acfg = ActorConfig(lr=1e-3, lr_min=1e-3, lr_max=1e-3, kl_stop=1e9)
    ppo = PPO(
        w.actor,
        critic,
        PPOConfig(epochs=6, minibatches=1, normalize_advantages=False),
        acfg,
        CriticConfig(lr=1e-2),
    )
    st0 = ppo.update(b, True, 0.0, torch.Generator().manual_seed(0))
    after = log_probs(w, b)
    engaged = b.valid & (b.mask.sum(-1) > 0)
    d = after - before
    up, down = d[engaged & (b.advantages > 0)].mean(), d[engaged & (b.advantages < 0)].mean()
    assert up > 0 > down, (float(up), float(down))
    assert st0.actor_steps == 6 and st0.critic_steps == 6 and not st0.kl_stopped
    st1 = ppo.update(b, False, 0.0, torch.Generator().manual_seed(1))  # critic only
    assert st1.actor_steps == 0 and st1.critic_loss < st0.critic_loss
    torch.testing.assert_close(log_probs(w, b), after)  # a frozen actor does not move


def test_hard_kl_stop(tiny_policy) -> None:
    w, tr = rollout(tiny_policy)
    adv = np.random.default_rng(1).normal(size=tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, adv, adv, np.zeros_like(adv))
    acfg = ActorConfig(lr=1e-3, lr_min=1e-3, lr_max=1e-3, kl_target=1e-6, kl_stop=1e-5)
    ppo = PPO(w.actor, Critic((8,)), PPOConfig(epochs=4, minibatches=2), acfg, CriticConfig())
    st = ppo.update(b, True, 0.0, torch.Generator().manual_seed(0))
    assert st.kl_stopped and st.actor_steps < 8 and st.critic_steps == 8


def test_adaptive_lr_ignores_the_first_steps_zero_kl(tiny_policy) -> None:
    """One minibatch step: its KL (measured before the step) is 0 and must not raise the rate;
    with two steps the second's KL (after one step) is what moves it."""
    w, tr = rollout(tiny_policy)
    adv = np.random.default_rng(2).normal(size=tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, adv, adv, np.zeros_like(adv))
    acfg = ActorConfig(lr=1e-4, lr_min=1e-6, lr_max=1e-3, kl_target=0.05, kl_stop=1e9)
    ppo = PPO(w.actor, Critic((8,)), PPOConfig(epochs=1, minibatches=1), acfg, CriticConfig())
    st = ppo.update(b, True, 0.0, torch.Generator().manual_seed(0))
    assert st.actor_steps == 1 and st.kl == 0.0
    assert ppo.actor_lr == pytest.approx(1e-4, rel=1e-12)
    ppo2 = PPO(w.actor, Critic((8,)), PPOConfig(epochs=2, minibatches=1), acfg, CriticConfig())
    st2 = ppo2.update(b, True, 0.0, torch.Generator().manual_seed(0))
    assert st2.actor_steps == 2 and 0.0 < st2.kl * 2 < 0.5 * acfg.kl_target
    assert ppo2.actor_lr == pytest.approx(1.5e-4, rel=1e-12)  # tiny KL after one step: × 1.5


def test_trainable_subset_moves_only_its_weights(tiny_policy) -> None:
    w, tr = rollout(tiny_policy)
    adv = np.random.default_rng(2).choice([-1.0, 1.0], size=tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, adv, adv, np.zeros_like(adv))
    before = {k: v.detach().clone() for k, v in w.actor.policy.named_parameters()}
    acfg = ActorConfig(lr=1e-3, lr_min=1e-3, lr_max=1e-3, kl_stop=1e9, trainable="last_layer")
    ppo = PPO(w.actor, Critic((8,)), PPOConfig(epochs=2, minibatches=1), acfg, CriticConfig())
    n_last = len(list(w.actor.policy.head[-1].parameters()))
    assert len(ppo.actor_params) == n_last + 1  # the output layer's weight and bias, log-std
    st = ppo.update(b, True, 0.0, torch.Generator().manual_seed(0))
    assert st.actor_steps == 2
    last = {
        f"head.{len(w.actor.policy.head) - 1}.{n}"
        for n, _ in w.actor.policy.head[-1].named_parameters()
    }
    moved = {
        k for k, v in w.actor.policy.named_parameters() if not torch.equal(v.detach(), before[k])
    }
    assert moved == last | {"log_std"}, sorted(moved)
    with pytest.raises(ValueError, match="trainable must be one of all, head, last_layer"):
        ActorConfig(trainable="lstm")
    with pytest.raises(ValueError, match="trainable must be 'all' with init='scratch'"):
        ActorConfig(init="scratch", trainable="head", bc_pull=0.0)


def test_update_on_two_threads_matches_one_and_restores_the_count(tiny_policy, tmp_path) -> None:
    """``FinetuneConfig.update_threads`` (a fast path): the learner's update on 2 torch threads
    moves the actor and the critic as on 1, to float32 reduction-order tolerance, and leaves
    the caller's thread count as it was."""
    from finetune.config import EnvConfig, FinetuneConfig
    from finetune.train import Learner

    _, tr = rollout(tiny_policy)
    moved = []
    for threads in (1, 2):
        cfg = FinetuneConfig(
            policy=str(tiny_policy),
            out=str(tmp_path / f"o{threads}"),
            env=EnvConfig(kind="vector", num_envs=4),
            ppo=PPOConfig(epochs=2, minibatches=2, sequence_length=8),
            update_threads=threads,
        )
        torch.manual_seed(0)  # the critic's initial weights
        learner = Learner(cfg, tiny_policy)
        learner.warmup_done = True
        before = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            stats = learner.update(tr, 0.5)
            assert torch.get_num_threads() == 1
        finally:
            torch.set_num_threads(before)
        assert stats["actor_steps"] == 4
        moved.append(
            {k: v.detach().clone() for k, v in learner.actor.policy.state_dict().items()}
            | {f"critic.{k}": v.detach().clone() for k, v in learner.critic.state_dict().items()}
        )
    for k in moved[0]:
        torch.testing.assert_close(moved[1][k], moved[0][k], rtol=1e-4, atol=1e-6, msg=k)
