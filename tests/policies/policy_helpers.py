"""Helpers shared by the ``teleop_lstm`` tests (imported by name: pytest puts this folder on
sys.path through its conftest)."""

from __future__ import annotations

import torch

REPO_ID = "local/synthetic_g1_teleop"
"""repo_id of the synthetic test dataset (local root only)."""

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
"""Sizes of a model small enough for fast tests (same structure as the default)."""


def tiny_cli_flags() -> list[str]:
    """TINY as lerobot-train ``--policy.*`` flags."""
    out = []
    for k, v in TINY.items():
        val = "[" + ",".join(str(x) for x in v) + "]" if isinstance(v, list) else str(v)
        out.append(f"--policy.{k}={val}")
    return out


def make_config(tiny: bool = True, **overrides):
    """A TeleopLSTMConfig (tiny unless asked) with the contract's features, on CPU."""
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )

    inputs, outputs = contract_policy_features()
    kw = {**(TINY if tiny else {}), **overrides}
    return TeleopLSTMConfig(device="cpu", input_features=inputs, output_features=outputs, **kw)


def random_frames(n: int, batch: int = 2, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    """``n`` frames of normalised-looking policy inputs (B, D): unit quaternions in the VR
    targets and the measured palms (a few cm and degrees off the targets), one-hot-like task
    context."""
    g = torch.Generator().manual_seed(seed)
    frames = []
    for _ in range(n):
        vr = torch.randn(batch, 2, 7, generator=g)
        vr[..., :3] *= 0.1
        vr[..., 3:] /= vr[..., 3:].norm(dim=-1, keepdim=True)
        hand = vr.clone()
        hand[..., :3] += 0.03 * torch.randn(batch, 2, 3, generator=g)
        hand[..., 3:] += 0.05 * torch.randn(batch, 2, 4, generator=g)
        hand[..., 3:] /= hand[..., 3:].norm(dim=-1, keepdim=True)
        frames.append(
            {
                "observation.vr": vr.reshape(batch, 14),
                "observation.hand": hand.reshape(batch, 14),
                "observation.state": torch.randn(batch, 28, generator=g),
                "observation.task": torch.rand(batch, 6, generator=g),
                "observation.effort": torch.randn(batch, 14, generator=g),
                "observation.disturbance": torch.randn(batch, 14, generator=g),
                "observation.ik": torch.randn(batch, 14, generator=g),
            }
        )
    return frames


def stack_frames(frames: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Frames of (B, D) → one window (B, T, D) per key."""
    return {k: torch.stack([f[k] for f in frames], dim=1) for k in frames[0]}
