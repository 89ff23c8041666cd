"""Fixtures for the ``teleop_lstm`` plugin tests: a small synthetic LeRobot dataset."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from policy_helpers import REPO_ID

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the hub is never needed: local roots only


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finalized synthetic LeRobot v3 dataset (6 episodes of ~60 frames, fps 50) with the
    contract's features, repo_id :data:`REPO_ID`."""
    from synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("datasets") / "synthetic_g1_teleop"
    make_synthetic_dataset(root, repo_id=REPO_ID, episodes=6, frames=60, seed=0)
    return root


@pytest.fixture(scope="session")
def synthetic_meta(synthetic_root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(REPO_ID, root=synthetic_root)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory, synthetic_meta) -> Path:
    """A pretrained_model folder (untrained tiny policy, processors with the synthetic stats)."""
    import torch
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
    from policy_helpers import make_config

    torch.manual_seed(0)
    cfg = make_config()
    policy = TeleopLSTMPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    path = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path
