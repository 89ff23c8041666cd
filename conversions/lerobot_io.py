"""Small, documented adaptations to LeRobot 0.6.1's dataset writer (pinned exactly).

:func:`episode_buffer`: a whole episode for ``save_episode(episode_data=...)`` instead of one
``add_frame`` per frame (each validates and appends; ~0.07 ms a frame here).

:func:`skip_image_embedding`: ``DatasetWriter._save_episode_data`` passes every episode through
``io_utils.embed_images``, a row-by-row ``datasets.Dataset.map(embed_table_storage)`` that turns
image paths into embedded bytes. A dataset without image or video features has nothing to embed
and the map returns the same table, but it costs ~3 ms a frame here (1.4 s of a 1.6 s
``save_episode`` for a 425-frame episode, one core). For such datasets only, the context replaces
that call by the identity while it is active; the written parquet files are the same (tested:
``tests/conversions/test_dataset.py``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

VIDEO_BACKEND = "pyav"
"""Passed to LeRobotDataset: without it LeRobot probes torchcodec, which cannot load its FFmpeg
libraries here and logs a long traceback, before falling back to pyav (no videos are stored)."""


def has_visual_features(features: dict[str, dict]) -> bool:
    return any(ft.get("dtype") in ("image", "video") for ft in features.values())


@contextmanager
def skip_image_embedding(features: dict[str, dict], enabled: bool = True) -> Iterator[bool]:
    """While active, LeRobot's writer skips its image-embedding pass if ``features`` has no image
    or video feature (and ``enabled``). Yields whether the pass is skipped."""
    import lerobot.datasets.dataset_writer as writer

    original = getattr(writer, "embed_images", None)
    if not enabled or original is None or has_visual_features(features):
        yield False
        return
    writer.embed_images = _identity
    try:
        yield True
    finally:
        writer.embed_images = original


def _identity(dataset):
    return dataset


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


def episode_buffer(
    features: dict[str, dict],
    frames: dict[str, np.ndarray],
    task: str,
    episode_index: int,
    fps: int,
) -> dict:
    """The episode buffer ``LeRobotDataset.add_frame`` would build for ``frames`` (feature →
    (n, D) arrays of the feature's dtype and shape), for ``save_episode(episode_data=...)``:
    one call per episode instead of one ``add_frame`` (and its per-frame validation) per frame.
    The checks ``add_frame`` makes per frame are made here once per array; ``timestamp`` is
    ``frame_index / fps`` exactly as ``add_frame`` computes it."""
    import numpy as np

    counts = {a.shape[0] for a in frames.values()}
    if len(counts) != 1 or 0 in counts:
        raise ValueError(f"every feature needs the same, non-zero number of frames: {counts}")
    (n,) = counts
    extra = set(frames) - set(features)
    if extra:
        raise ValueError(f"frames have features the dataset lacks: {sorted(extra)}")
    auto = {
        "timestamp": [i / fps for i in range(n)],
        "frame_index": list(range(n)),
        "episode_index": episode_index,
        "index": [],
        "task_index": [],
    }
    # Keys in the order add_frame's buffer has them (they order the stats columns).
    buf: dict = {"size": n, "task": [task] * n}
    for key, ft in features.items():
        if key in auto:
            buf[key] = auto[key]
            continue
        a = frames.get(key)
        if a is None:
            raise ValueError(f"episode frames lack the feature {key!r}")
        want = (n, *ft["shape"])
        if a.dtype != np.dtype(ft["dtype"]) or a.shape != want:
            raise ValueError(
                f"{key}: got {a.dtype} {a.shape}, the dataset needs {ft['dtype']} {want}"
            )
        buf[key] = a
    return buf
