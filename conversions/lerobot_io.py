"""Small settings for using LeRobot 0.6.1 (pinned exactly) from the converter and the viewer."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

VIDEO_BACKEND = "pyav"
"""Passed to LeRobotDataset: without it LeRobot probes torchcodec, which cannot load its FFmpeg
libraries here and logs a long traceback, before falling back to pyav (no videos are stored)."""


@contextmanager
def quiet_lerobot() -> Iterator[None]:
    """Silence LeRobot's and datasets' info logging and progress bars while converting."""
    import datasets

    loggers = [logging.getLogger(n) for n in ("lerobot", "datasets", "huggingface_hub")]
    levels = [lg.level for lg in loggers]
    bars = datasets.utils.logging.is_progress_bar_enabled()
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels, strict=True):
            lg.setLevel(lv)
        if bars:
            datasets.enable_progress_bars()
