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
