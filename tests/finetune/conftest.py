"""Fixtures of the fine-tuning tests."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from helpers import make_tiny_policy_folder  # noqa: E402


@pytest.fixture(scope="session")
def tiny_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny, seeded teleop_lstm pretrained_model folder."""
    return make_tiny_policy_folder(tmp_path_factory.mktemp("bc") / "pretrained_model")
