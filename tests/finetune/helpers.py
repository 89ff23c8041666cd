"""Shared helpers of the fine-tuning tests: a tiny teleop_lstm pretrained_model folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teleop_data.contract import DYNAMICS_DIM

TINY: dict = {
    "train_window": 12,
    "burn_in": 3,
    "vr_dims": [16],
    "proprio_dims": [32],
    "task_dims": [8],
    "trunk_dims": [32, 24],
    "lstm_hidden": 24,
    "head_dims": [16],
}
"""The tiny teleop_lstm of the plugin's tests (same structure as the default)."""


def tiny_spec_fields(policy_dir, **overrides) -> dict:
    """The :class:`~finetune.rollout.WorkerSpec` fields of the tests' one-task rollout on the
    batched env (no randomisation, default rewards and curriculum, std 0.02 rad / 0.5 N·m);
    ``overrides`` set or add fields (num_envs, steps_per_env, sequence_length, …)."""
    from finetune.config import CurriculumConfig, RewardConfig

    return {
        "policy_dir": str(policy_dir),
        "env_kind": "vector",
        "tasks": ("pick_place",),
        "first_slot": 0,
        "randomization": False,
        "reward_weights": vars(RewardConfig()),
        "curriculum": CurriculumConfig(),
        "std_q_rad": 0.02,
        "std_tau_nm": 0.5,
        **overrides,
    }


def tiny_spec(policy_dir, **overrides):
    """:func:`tiny_spec_fields` as a :class:`~finetune.rollout.WorkerSpec`."""
    from finetune.rollout import WorkerSpec

    return WorkerSpec(**tiny_spec_fields(policy_dir, **overrides))


def tiny_stats(seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """Plausible dataset statistics: joints around home (rad, rad/s), torques (N·m)."""
    rng = np.random.default_rng(seed)
    state_mean = np.r_[rng.normal(0.0, 0.3, 14), np.zeros(14)]
    state_std = np.r_[np.full(14, 0.3), np.full(14, 0.5)]
    act_mean = np.r_[state_mean[:14], rng.normal(0.0, 1.0, 14)]
    act_std = np.r_[np.full(14, 0.25), np.full(14, 2.0)]
    f = np.float32
    torque = {"mean": rng.normal(0.0, 1.0, 14).astype(f), "std": np.full(14, 1.5, f)}
    return {
        "observation.state": {"mean": state_mean.astype(f), "std": state_std.astype(f)},
        "observation.effort": torque,
        "observation.disturbance": {"mean": torque["mean"] * 0.1, "std": np.full(14, 0.8, f)},
        "observation.ik": {"mean": state_mean[:14].astype(f), "std": state_std[:14].astype(f)},
        "action": {"mean": act_mean.astype(f), "std": act_std.astype(f)},
    }


def make_tiny_policy_folder(path: Path, seed: int = 0, **overrides) -> Path:
    """Save an (untrained, seeded) tiny teleop_lstm with processors as a pretrained_model."""
    import torch
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(seed)
    inputs, outputs = contract_policy_features()
    cfg = TeleopLSTMConfig(
        device="cpu", input_features=inputs, output_features=outputs, **{**TINY, **overrides}
    )
    policy = TeleopLSTMPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=tiny_stats(seed))
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path


class FakeVecEnv:
    """A fast stand-in of the batched-env interface with short episodes (tests of the rollout
    bookkeeping only: no physics). Episode lengths cycle through ``lengths``; an episode ends
    terminated when its length is even, truncated when odd. Observations are seeded noise
    around a home pose; ``active`` alternates per arm every 3 ticks."""

    def __init__(self, num_envs: int, lengths: tuple[int, ...] = (5, 8, 11, 6)) -> None:
        self.num_envs = num_envs
        self.lengths = lengths
        self.alpha_next = np.zeros(num_envs)
        self.alpha = np.zeros(num_envs)

    def set_alpha(self, alpha: np.ndarray) -> None:
        self.alpha_next = np.asarray(alpha, dtype=float).copy()

    def _obs(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        n = len(rows)
        vr = np.zeros((n, 2, 7))
        vr[..., :3] = [0.3, 0.2, 0.1] + 0.02 * self.rng.normal(size=(n, 2, 3))
        q = self.rng.normal(size=(n, 2, 4))
        vr[..., 3:] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        task = np.zeros((n, 6))
        task[:, 0] = 1.0
        task[:, 5] = 1.0
        hand = vr.copy()
        hand[..., :3] += 0.01 * self.rng.normal(size=(n, 2, 3))
        return {
            "observation.vr": vr.reshape(n, 14).astype(np.float32),
            "observation.hand": hand.reshape(n, 14).astype(np.float32),
            "observation.state": self.rng.normal(0.0, 0.3, (n, 28)).astype(np.float32),
            "observation.task": task.astype(np.float32),
            "observation.effort": self.rng.normal(0.0, 1.0, (n, 14)).astype(np.float32),
            "observation.environment_state": np.zeros((n, 16), np.float32),
        }

    def _info(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        n = len(rows)
        t = self.t[rows]
        active = np.stack([(t // 3) % 2 == 0, (t // 3) % 3 != 1], axis=1)
        return {
            "privileged.wrench": self.rng.normal(size=(n, 12)),
            "privileged.hand_pose": self.rng.normal(0.0, 0.1, (n, 14)),
            "privileged.dynamics": np.ones((n, DYNAMICS_DIM)),
            "active": active,
            "success": t > 4,
            "target_pose": self.rng.normal(0.0, 0.1, (n, 14)),
            "q": self.rng.normal(0.0, 0.3, (n, 14)),
            "qd": self.rng.normal(0.0, 0.1, (n, 14)),
            "tau": self.rng.normal(0.0, 1.0, (n, 14)),
            "held": np.zeros(n, bool),
            "alpha": self.alpha[rows].copy(),
            "time_left_s": 1.0 - 0.02 * t,
            "episode_seed": np.zeros(n, np.int64),
            "task_index": np.zeros(n, np.int64),
            "elapsed_steps": t.astype(np.int64),
        }

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        if options and "alpha" in options:
            self.set_alpha(options["alpha"])
        self.t = np.zeros(self.num_envs, dtype=np.int64)
        self.ep = np.arange(self.num_envs)
        self.alpha = self.alpha_next.copy()
        rows = np.arange(self.num_envs)
        return self._obs(rows), self._info(rows)

    def step(self, actions):
        assert actions.shape == (self.num_envs, 28) and np.isfinite(actions).all()
        self.t += 1
        rows = np.arange(self.num_envs)
        length = np.array([self.lengths[e % len(self.lengths)] for e in self.ep])
        done = self.t >= length
        term = done & (length % 2 == 0)
        trunc = done & ~term
        final_obs, final_info = self._obs(rows), self._info(rows)
        self.ep[done] += self.num_envs
        self.t[done] = 0
        self.alpha[done] = self.alpha_next[done]
        obs, info = self._obs(rows), self._info(rows)
        info["final_obs"], info["final_info"], info["_final"] = final_obs, final_info, done
        return obs, -np.ones(self.num_envs), term, trunc, info

    def close(self) -> None:
        pass
