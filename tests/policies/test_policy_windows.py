"""The fast data path (``fast_windows``): windows gathered from the in-memory dataset equal
LeRobot's delta-timestamp windows, tensor for tensor and pad mask for pad mask."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from policy_helpers import REPO_ID, make_config

KEYS = ("observation.vr", "observation.state", "observation.task", "action")


@pytest.fixture()
def bound(synthetic_meta):
    from lerobot_policy_teleop_lstm.windows import bind_training_dataset, unbind_training_dataset

    unbind_training_dataset()
    store = bind_training_dataset(synthetic_meta)
    yield store
    unbind_training_dataset()


def _sample_indices(meta, n: int, seed: int) -> list[int]:
    """Random frames plus every episode's first, second, last and second-to-last frame (windows
    that cross the episode start, and the last frames whose actions reach the end)."""
    rng = np.random.default_rng(seed)
    eps = meta.episodes
    edge = []
    for a, b in zip(eps["dataset_from_index"], eps["dataset_to_index"], strict=True):
        edge += [a, a + 1, b - 2, b - 1]
    return sorted({*map(int, rng.integers(0, meta.total_frames, n)), *map(int, edge)})


def test_store_windows_equal_lerobot_dataset_windows(synthetic_root: Path, synthetic_meta, bound):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot_policy_teleop_lstm.windows import WINDOW_OBS_KEYS, window_deltas

    cfg = make_config(train_window=16, fast_windows=False)
    ref = LeRobotDataset(
        REPO_ID, root=synthetic_root, delta_timestamps=resolve_delta_timestamps(cfg, synthetic_meta)
    )
    obs_d, act_d = window_deltas(16)
    idx = _sample_indices(synthetic_meta, 20, seed=3)
    crossed = 0
    for i in idx:
        item = ref[i]
        for key in (*WINDOW_OBS_KEYS, "action"):
            values, pad = bound.gather(np.array([i]), key, act_d if key == "action" else obs_d)
            assert torch.equal(torch.from_numpy(values[0]), item[key]), (i, key)
            assert torch.equal(torch.from_numpy(pad[0]), item[f"{key}_is_pad"]), (i, key)
        crossed += bool(item["action_is_pad"].any())
    assert crossed >= 6  # windows that reach before an episode's start were among them


def test_preprocessed_fast_batches_equal_lerobot_batches(
    synthetic_root: Path, synthetic_meta, bound
) -> None:
    """Through the whole preprocessor (windows, then normalisation): the same batch as with
    LeRobot's windows, for a batch that mixes episode starts, ends and middles."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    slow_cfg, fast_cfg = make_config(fast_windows=False), make_config()
    idx = _sample_indices(synthetic_meta, 8, seed=5)
    collate = torch.utils.data.default_collate

    def batch(cfg):
        ds = LeRobotDataset(
            REPO_ID,
            root=synthetic_root,
            delta_timestamps=resolve_delta_timestamps(cfg, synthetic_meta),
        )
        pre, _ = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
        return pre(collate([ds[i] for i in idx]))

    slow, fast = batch(slow_cfg), batch(fast_cfg)
    for key in KEYS:
        assert fast[key].shape == slow[key].shape, key
        torch.testing.assert_close(fast[key], slow[key], rtol=0, atol=0, msg=key)
        assert torch.equal(fast[f"{key}_is_pad"], slow[f"{key}_is_pad"]), key


def test_window_step_refuses_a_batch_of_another_dataset(synthetic_meta, bound) -> None:
    from lerobot.policies.factory import make_pre_post_processors

    pre, _ = make_pre_post_processors(make_config(), dataset_stats=synthetic_meta.stats)
    b = {
        "observation.vr": torch.zeros(2, 14),
        "observation.state": torch.full((2, 28), 123.0),
        "observation.task": torch.zeros(2, 6),
        "action": torch.zeros(2, 28),
        "index": torch.tensor([0, 5]),
    }
    with pytest.raises(RuntimeError, match="does not hold the frames"):
        pre(b)


def test_window_step_without_a_bound_dataset_says_how_to_fix(synthetic_meta) -> None:
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.windows import unbind_training_dataset

    unbind_training_dataset()
    pre, _ = make_pre_post_processors(make_config(), dataset_stats=synthetic_meta.stats)
    b = {k: torch.zeros(1, d) for k, d in zip(KEYS, (14, 28, 6, 28), strict=True)}
    with pytest.raises(RuntimeError, match="fast_windows=false"):
        pre({**b, "index": torch.tensor([0])})
    # A rollout batch (no index) passes through the window step untouched.
    out = pre({k: v for k, v in b.items() if k != "action"})
    assert out["observation.state"].shape == (1, 28)


def test_a_saved_pipeline_with_the_window_step_loads_in_a_fresh_process(
    synthetic_meta, tmp_path: Path
) -> None:
    """Rollout loads a checkpoint's preprocessor by registry name: importing the plugin alone
    must register ``teleop_lstm_windows`` (a fresh interpreter, nothing else imported)."""
    import subprocess
    import sys

    from lerobot.policies.factory import make_pre_post_processors

    pre, _ = make_pre_post_processors(make_config(), dataset_stats=synthetic_meta.stats)
    assert type(pre.steps[0]).__name__ == "TeleopWindowStep"
    pre.save_pretrained(tmp_path)
    code = (
        "import lerobot_policy_teleop_lstm\n"
        "from lerobot.processor import PolicyProcessorPipeline\n"
        f"p = PolicyProcessorPipeline.from_pretrained({str(tmp_path)!r}, "
        "config_filename='policy_preprocessor.json')\n"
        "print(type(p.steps[0]).__name__)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "TeleopWindowStep"
