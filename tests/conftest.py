"""Shared test set-up: find the G1 model offline.

``mujoco_menagerie`` resolves ``unitree_g1`` from ``MENAGERIE_ROOT`` when it is set (else it
downloads into its cache). CI sets it to ``../shared/menagerie``; when it is unset and that
folder exists next to the repository, the tests use it too, as an absolute path so the tests do
not depend on the working directory.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_MENAGERIE = (REPO_ROOT / ".." / "shared" / "menagerie").resolve()


def pytest_configure(config: pytest.Config) -> None:
    # Done at configure time (before collection and before any module-scoped scene fixture) so
    # that every model build in the session sees the same root.
    if not os.environ.get("MENAGERIE_ROOT") and SHARED_MENAGERIE.is_dir():
        os.environ["MENAGERIE_ROOT"] = str(SHARED_MENAGERIE)


@pytest.fixture(scope="session", autouse=True)
def menagerie_root() -> str | None:
    """The MENAGERIE_ROOT in force for the session (None: mujoco_menagerie's own cache)."""
    root = os.environ.get("MENAGERIE_ROOT")
    if root and not (Path(root) / "unitree_g1" / "g1.xml").is_file():
        pytest.exit(
            f"MENAGERIE_ROOT={root!r} has no unitree_g1/g1.xml; point it at a folder that holds "
            "unitree_g1/ (in this repository: ../shared/menagerie)",
            returncode=4,
        )
    return root
