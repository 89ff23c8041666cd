"""Helpers shared by the recorder tests (imported as a plain module: tests/ has no packages)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def cli(name: str) -> list[str]:
    """Command line prefix running one of the console scripts with this interpreter (so the
    tests do not depend on PATH or on the scripts being installed)."""
    return [
        sys.executable,
        "-c",
        f"import sys; from recorders.cli import {name}; sys.exit({name}())",
    ]


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def np_equal(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
