"""Shared recordings and datasets for the conversion tests (built once per test session).

The recordings come from the real recorder (``record-session`` in a subprocess, ~10 s for two
8.5 s episodes); variants (dropped ticks, other outcomes) are edited copies of them.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from conv_helpers import REPO_ID, record

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local roots only: the hub is never needed


@dataclass(frozen=True)
class Session:
    folder: Path
    files: tuple[Path, ...]


@pytest.fixture(scope="session")
def session(tmp_path_factory: pytest.TempPathFactory) -> Session:
    """Two saved pick_place episodes (seeds 0 and 1) recorded by ``record-session``."""
    folder = record(tmp_path_factory.mktemp("recordings") / "session_a", episodes=2, seed=0)
    files = tuple(sorted(folder.glob("episode_*.mcap")))
    assert len(files) == 2, files
    return Session(folder, files)


@pytest.fixture(scope="session")
def recording(session: Session):
    """The first episode of :func:`session`, read with every stream."""
    from conversions.recording import read_episode

    return read_episode(session.files[0], controller=True, tf=True, logs=True)


@pytest.fixture(scope="session")
def dataset_root(session: Session, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:func:`session` converted at 50 fps (do not modify: copy it first)."""
    from conversions.dataset import ConvertConfig, convert_sessions

    root = tmp_path_factory.mktemp("datasets") / "g1_teleop"
    convert_sessions([session.folder], ConvertConfig(root=root, repo_id=REPO_ID, progress=False))
    return root


@pytest.fixture
def session_copy(session: Session, tmp_path: Path) -> Path:
    """A private copy of the session folder, for tests that add files to it."""
    dst = tmp_path / "recordings"
    shutil.copytree(session.folder, dst)
    return dst
