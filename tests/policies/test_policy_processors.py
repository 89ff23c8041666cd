"""Processors of teleop_lstm: normalisation from dataset statistics, exact round trip, what
passes through, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.policies.factory import make_pre_post_processors
from lerobot_policy_teleop_lstm.processor_teleop_lstm import condition_stats
from policy_helpers import make_config, random_frames


def _batch(meta, n: int = 8) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    frame = random_frames(1, batch=n)[0]
    st = meta.stats
    state = torch.as_tensor(st["observation.state"]["mean"], dtype=torch.float32)
    state = state + torch.as_tensor(st["observation.state"]["std"], dtype=torch.float32) * (
        torch.randn(n, 28, generator=g)
    )
    action = torch.as_tensor(st["action"]["mean"], dtype=torch.float32) + torch.as_tensor(
        st["action"]["std"], dtype=torch.float32
    ) * torch.randn(n, 28, generator=g)
    return {**frame, "observation.state": state, "action": action}


def test_round_trip_and_pass_through(synthetic_meta) -> None:
    cfg = make_config()
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    batch = _batch(synthetic_meta)
    out = pre({k: v.clone() for k, v in batch.items()})
    # state and action normalised: roughly zero-mean, unit-scale
    assert out["observation.state"].abs().mean() < 3.0
    assert not torch.allclose(out["action"], batch["action"])
    # VR targets (metres, unit quaternions) and the task context pass through untouched.
    assert torch.equal(out["observation.vr"], batch["observation.vr"])
    assert torch.equal(out["observation.task"], batch["observation.task"])
    back = post(out["action"])
    assert torch.allclose(back, batch["action"], atol=1e-6, rtol=1e-6)


def test_normalisation_uses_the_dataset_statistics(synthetic_meta) -> None:
    cfg = make_config()
    pre, _ = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    st = synthetic_meta.stats["observation.state"]
    mean = torch.as_tensor(st["mean"], dtype=torch.float32)
    std = torch.as_tensor(np.maximum(st["std"], cfg.min_std), dtype=torch.float32)
    batch = _batch(synthetic_meta)
    out = pre(batch)
    ref = (batch["observation.state"] - mean) / (std + 1e-8)
    assert torch.allclose(out["observation.state"], ref, atol=1e-5)


def test_constant_dimensions_are_floored(synthetic_meta) -> None:
    """An IK+PD dataset has τ_ff ≡ 0: its std is 0 and must not blow up the normalisation."""
    stats = {k: dict(v) for k, v in synthetic_meta.stats.items()}
    stats["action"]["mean"] = np.r_[stats["action"]["mean"][:14], np.zeros(14)]
    stats["action"]["std"] = np.r_[stats["action"]["std"][:14], np.zeros(14)]
    cfg = make_config(min_std=0.01)
    conditioned = condition_stats(stats, cfg)
    assert set(conditioned) == {
        "observation.state",
        "observation.effort",
        "observation.disturbance",
        "observation.ik",
        "action",
    }  # the normalised features the dataset has; vr, task, hand pass through
    assert (conditioned["action"]["std"][14:] == np.float32(cfg.min_std_tau)).all()
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    batch = _batch(synthetic_meta)
    batch["action"][:, 14:] = 0.0
    out = pre({k: v.clone() for k, v in batch.items()})
    assert torch.equal(out["action"][:, 14:], torch.zeros(8, 14))
    assert torch.allclose(post(out["action"]), batch["action"], atol=1e-6, rtol=1e-6)


def test_min_max_mode_round_trips(synthetic_meta) -> None:
    cfg = make_config(normalization_mapping={"STATE": "MIN_MAX", "ACTION": "MIN_MAX"})
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    batch = _batch(synthetic_meta)
    out = pre({k: v.clone() for k, v in batch.items()})
    assert torch.allclose(post(out["action"]), batch["action"], atol=1e-5, rtol=1e-6)


def test_saved_processors_reload_identically(synthetic_meta, tmp_path) -> None:
    cfg = make_config()
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    pre2, post2 = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    batch = _batch(synthetic_meta)
    a = pre({k: v.clone() for k, v in batch.items()})
    b = pre2({k: v.clone() for k, v in batch.items()})
    for k in ("observation.vr", "observation.state", "observation.task", "action"):
        assert torch.equal(a[k], b[k])
    assert torch.equal(post(a["action"]), post2(b["action"]))


def test_torque_scale_rule(synthetic_meta) -> None:
    """The rule: every scale is floored at min_std (rad, rad/s), the 14 feed-forward torques of
    ``action`` at min_std_tau (N·m); a torque that did vary keeps its own std; MIN_MAX floors
    half the range the same way."""
    stats = {k: dict(v) for k, v in synthetic_meta.stats.items()}
    tau_std = np.r_[np.zeros(7), np.full(6, 0.05), 2.0]
    stats["action"]["std"] = np.r_[np.full(14, 1e-4), tau_std]
    stats["action"]["min"] = np.r_[np.zeros(14), -tau_std]
    stats["action"]["max"] = np.r_[np.zeros(14), tau_std]
    cfg = make_config(min_std=0.02, min_std_tau=0.75)
    got = condition_stats(stats, cfg)["action"]
    want = np.r_[np.full(14, 0.02), np.full(13, 0.75), 2.0].astype(np.float32)
    np.testing.assert_array_equal(got["std"], want)
    np.testing.assert_allclose((got["max"] - got["min"]) / 2, want, rtol=1e-6)
    assert (condition_stats(stats, cfg)["observation.state"]["std"] >= 0.02).all()
    with pytest.raises(ValueError, match="min_std_tau"):
        make_config(min_std_tau=0.0)
