"""Shared helpers of the fine-tuning tests: a tiny teleop_lstm pretrained_model folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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


def tiny_stats(seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """Plausible dataset statistics: joints around home (rad, rad/s), torques (N·m)."""
    rng = np.random.default_rng(seed)
    state_mean = np.r_[rng.normal(0.0, 0.3, 14), np.zeros(14)]
    state_std = np.r_[np.full(14, 0.3), np.full(14, 0.5)]
    act_mean = np.r_[state_mean[:14], rng.normal(0.0, 1.0, 14)]
    act_std = np.r_[np.full(14, 0.25), np.full(14, 2.0)]
    f = np.float32
    return {
        "observation.state": {"mean": state_mean.astype(f), "std": state_std.astype(f)},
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
