"""Clipped PPO for the recurrent BC actor and the asymmetric critic.

Returns and advantages (:func:`gae`), then per iteration ``epochs`` passes over the rollout's
sequences in ``minibatches`` minibatches; per minibatch one ``sequence_mean`` call recomputes
the actor's means and the critic is evaluated on every tick. Losses (all averaged over the
valid ticks of the minibatch; the actor's over ticks with an engaged arm):

- actor: the clipped surrogate −min(r·A, clip(r, 1 ± ε)·A), r = π/π_old over the engaged
  dims, minus ``entropy_coef`` × entropy, plus β(progress) × KL(π ‖ π_BC) (the decaying pull
  to the frozen BC policy, same std: Σ (μ − μ_BC)² / 2σ² over the engaged dims);
- critic: ½ (V − R)² in the units of the critic's running return normaliser.

The actor and the critic have their own Adam optimisers and learning rates. The actor's rate
follows an adaptive-KL schedule (÷ 1.5 when the KL of a minibatch is above 2 × target, × 1.5
below ½ target, within [lr_min, lr_max]) and stops for the iteration once the KL exceeds
``kl_stop``. A minibatch's KL is measured before its own step, so the first minibatch of an
update (KL 0 by construction) does not move the rate: counting it raised the rate × 1.5
every iteration, and with the KL stop taken after the second step the schedule sat 5–10 ×
above its start (docs/design.md § Fine-tuning). While the critic warms up the actor is frozen
(critic steps only).

Diagnostics (CleanRL's): approx-KL ((r − 1) − log r), the exact Gaussian KL, the clip
fraction, the explained variance of the values before the update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from finetune.actor_critic import Actor, Critic, gaussian_kl
from finetune.config import ActorConfig, CriticConfig, PPOConfig
from finetune.storage.rollout_storage import SequenceBatch


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over a (T, N) rollout → (advantages, returns).

    ``values[t]`` = V(s_t). ``next_values[t]`` = V of the observation that followed tick t in
    the same episode: V(s_{t+1}) within an episode, V(final observation) where the episode was
    truncated at t (time limit: the future is real, just cut off, so we bootstrap from the
    state it was in), anything where it terminated at t (the operator ended it: no future,
    the bootstrap is multiplied by 0). The last tick's next value is V(obs after the rollout).

        δ_t = r_t + γ · (1 − terminated_t) · next_values_t − V(s_t)
        A_t = δ_t + γλ · (1 − done_t) · A_{t+1}         done = terminated | truncated

    (at an episode end the recursion stops: A_{t+1} belongs to the next episode), and the
    critic's target is R_t = A_t + V(s_t).
    """
    t_len = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    done = terminated | truncated
    for t in reversed(range(t_len)):
        delta = rewards[t] + gamma * (1.0 - terminated[t]) * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - done[t]) * last
        adv[t] = last
    return adv, adv + values


def next_values_of(
    values: np.ndarray,
    final_values: np.ndarray,
    last_value: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
) -> np.ndarray:
    """``next_values`` of :func:`gae` (T, N): V(s_{t+1}) shifted from ``values``,
    ``last_value`` (N,) at the last tick, ``final_values`` where truncated, 0 where
    terminated."""
    nxt = np.concatenate([values[1:], last_value[None]], axis=0)
    nxt = np.where(truncated, final_values, nxt)
    return np.where(terminated, 0.0, nxt)


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """1 − Var(target − pred) / Var(target) (NaN when the target is constant)."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


@dataclass
class UpdateStats:
    """Means over the minibatch steps of one update."""

    actor_loss: float = 0.0
    critic_loss: float = 0.0
    entropy: float = 0.0
    bc_kl: float = 0.0
    approx_kl: float = 0.0
    kl: float = 0.0
    clip_fraction: float = 0.0
    actor_steps: int = 0
    critic_steps: int = 0
    kl_stopped: bool = False
    actor_lr: float = 0.0


class PPO:
    """The learner's update: owns the optimisers and the adaptive actor learning rate."""

    def __init__(
        self,
        actor: Actor,
        critic: Critic,
        ppo: PPOConfig,
        actor_cfg: ActorConfig,
        critic_cfg: CriticConfig,
    ) -> None:
        self.actor, self.critic = actor, critic
        self.cfg, self.acfg, self.ccfg = ppo, actor_cfg, critic_cfg
        self.actor_lr = actor_cfg.lr
        self.actor_params = actor.set_trainable(actor_cfg.trainable)
        # foreach: one call per step for all tensors instead of a Python loop over them (the
        # same elementwise arithmetic, the same values; CPU's default is the loop)
        self.actor_opt = torch.optim.Adam(
            self.actor_params, lr=max(actor_cfg.lr, 1e-12), foreach=True
        )
        self.critic_opt = torch.optim.Adam(critic.net.parameters(), lr=critic_cfg.lr, foreach=True)

    def state_dict(self) -> dict:
        return {
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "actor_lr": self.actor_lr,
        }

    def load_state_dict(self, d: dict) -> None:
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        for opt in (self.actor_opt, self.critic_opt):  # states saved before foreach was set
            for group in opt.param_groups:
                group["foreach"] = True
        self.actor_lr = float(d["actor_lr"])

    def update(
        self, batch: SequenceBatch, train_actor: bool, bc_pull: float, generator: torch.Generator
    ) -> UpdateStats:
        """``epochs`` × ``minibatches`` steps over ``batch``; the actor only if
        ``train_actor`` and its learning rate is > 0."""
        st = UpdateStats()
        train_actor = train_actor and self.acfg.lr > 0
        n_seq = batch.valid.shape[0]
        n_mb = min(self.cfg.minibatches, n_seq)
        sums: dict[str, float] = {}
        n_actor = 0
        self._old_log_std = self.actor.policy.log_std.detach().clone()
        for _ in range(self.cfg.epochs):
            perm = torch.randperm(n_seq, generator=generator)
            for idx in perm.chunk(n_mb):
                mb = batch.rows(idx)
                st.critic_loss += self._critic_step(mb)
                st.critic_steps += 1
                if train_actor and not st.kl_stopped:
                    out = self._actor_step(mb, bc_pull)
                    n_actor += 1
                    for k, v in out.items():
                        sums[k] = sums.get(k, 0.0) + v
                    if n_actor > 1:  # the first step's KL is 0: no step has been taken yet
                        self._adapt_lr(out["kl"])
                    if out["kl"] > self.acfg.kl_stop:
                        st.kl_stopped = True
        st.critic_loss /= max(st.critic_steps, 1)
        st.actor_steps = n_actor
        for k, v in sums.items():
            setattr(st, k, v / n_actor)
        st.actor_lr = self.actor_lr
        return st

    # ------------------------------------------------------------------ steps
    def _critic_step(self, mb: SequenceBatch) -> float:
        v = self.critic.normalized(mb.critic_obs)
        target = self.critic.normalize_returns(mb.returns)
        w = mb.valid.float()
        loss = (0.5 * (v - target).square() * w).sum() / w.sum().clamp_min(1.0)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.net.parameters(), self.ccfg.max_grad_norm)
        self.critic_opt.step()
        return float(loss.detach())

    def _actor_step(self, mb: SequenceBatch, bc_pull: float) -> dict[str, float]:
        a = self.actor
        mean = a.sequence_mean(mb.vr, mb.state, mb.task, mb.prev_action, mb.carry)
        mask = mb.mask
        engaged = mb.valid & (mask.sum(-1) > 0)  # ticks that carry policy gradient
        w = engaged.float()
        n = w.sum().clamp_min(1.0)
        log_prob = a.log_prob(mean, mb.action, mask)
        log_ratio = log_prob - mb.old_log_prob
        ratio = log_ratio.exp()
        adv = mb.advantages
        if self.cfg.normalize_advantages and engaged.sum() > 1:
            m = (adv * w).sum() / n
            s = (((adv - m).square() * w).sum() / n).sqrt()
            adv = (adv - m) / (s + 1e-8)
        eps = self.acfg.clip
        surr = torch.minimum(ratio * adv, ratio.clamp(1 - eps, 1 + eps) * adv)
        policy_loss = -(surr * w).sum() / n
        entropy = (a.entropy(mask) * w).sum() / n
        log_std = a.policy.log_std
        bc_kl = (gaussian_kl(mean, log_std, mb.bc_mean, log_std.detach(), mask) * w).sum() / n
        loss = policy_loss - self.acfg.entropy_coef * entropy + bc_pull * bc_kl
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor_params, self.acfg.max_grad_norm)
        for g in self.actor_opt.param_groups:
            g["lr"] = self.actor_lr
        self.actor_opt.step()
        with torch.no_grad():
            approx_kl = (((ratio - 1) - log_ratio) * w).sum() / n
            old = self._old_log_std
            kl = (gaussian_kl(mb.old_mean, old, mean, log_std, mask) * w).sum() / n
            clipped = ((ratio - 1).abs() > eps).float()
            clip_frac = (clipped * w).sum() / n
        return {
            "actor_loss": float(policy_loss.detach()),
            "entropy": float(entropy.detach()),
            "bc_kl": float(bc_kl.detach()),
            "approx_kl": float(approx_kl),
            "kl": float(kl),
            "clip_fraction": float(clip_frac),
        }

    def _adapt_lr(self, kl: float) -> None:
        c = self.acfg
        if kl > 2.0 * c.kl_target:
            self.actor_lr = max(self.actor_lr / 1.5, c.lr_min)
        elif kl < 0.5 * c.kl_target:
            self.actor_lr = min(self.actor_lr * 1.5, c.lr_max)
