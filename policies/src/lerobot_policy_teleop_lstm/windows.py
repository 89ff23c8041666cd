"""Training windows from an in-memory copy of the dataset: the fast data path of ``teleop_lstm``.

Why: LeRobot 0.6.1 builds a windowed sample in ``DatasetReader.get_item`` with one Hugging Face
``datasets`` query per windowed key (every ``observation.*`` key and ``action``), and each query
deep-copies the dataset's ``Features`` and converts row by row to tensors. For this policy's
windows (32 frames, 33 actions, five windowed keys of a 13-column dataset) that is ~45 ms a
sample on one idle core, 3× slower than the model update it feeds (docs/benchmarks.md, *BC data
path*). The policy therefore declares no delta indices when ``fast_windows`` is on (LeRobot then
loads one row per sample: the frame the sampler picked) and the first preprocessor step,
:class:`TeleopWindowStep`, replaces those single frames with windows gathered in one vectorised
``numpy`` indexing from :class:`WindowStore`, the dataset's numeric columns held in memory.

The windows follow LeRobot's delta-timestamp rules exactly (tested against ``LeRobotDataset``):
for a frame at absolute index i of an episode [start, end) and a delta d, the row is
clamp(i + d, start, end − 1) and ``<key>_is_pad`` is true where i + d falls outside the episode.

The store is bound once per process by the policy's constructor when LeRobot hands it the
dataset's metadata (``lerobot-train`` always does, fresh, resumed or fine-tuned), and the step
looks it up there; a rollout batch (no ``index``) passes through untouched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry
from teleop_lstm_constants import (
    ACTION,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    POLICY_INPUTS,
)

WINDOW_OBS_KEYS: tuple[str, ...] = POLICY_INPUTS
"""The observation keys the policy may read, windowed by :class:`TeleopWindowStep` (those of
them the dataset has: ``observation.hand`` and ``observation.effort`` are absent from datasets
converted before them)."""
OPTIONAL_OBS_KEYS: frozenset[str] = frozenset({OBS_HAND, OBS_EFFORT, OBS_DISTURBANCE, OBS_IK})


class WindowStore:
    """The numeric columns the policy reads, for every frame of a dataset, in memory.

    Args:
        columns: key → (N, D) float32 array, rows in absolute-index order (row r is frame
            ``index[r]``).
        index: (N,) int64 absolute frame index of each row.
        episode_from, episode_to: (N,) int64: the absolute index range [from, to) of each row's
            episode.
    """

    def __init__(
        self,
        columns: dict[str, np.ndarray],
        index: np.ndarray,
        episode_from: np.ndarray,
        episode_to: np.ndarray,
    ) -> None:
        n = len(index)
        for key, v in columns.items():
            if v.ndim != 2 or v.shape[0] != n:
                raise ValueError(f"WindowStore: column {key} must be (N={n}, D), got {v.shape}")
        order = np.argsort(index, kind="stable")
        self.index = np.asarray(index, dtype=np.int64)[order]
        self.columns = {
            k: np.ascontiguousarray(v[order], dtype=np.float32) for k, v in columns.items()
        }
        self.episode_from = np.asarray(episode_from, dtype=np.int64)[order]
        self.episode_to = np.asarray(episode_to, dtype=np.int64)[order]
        self._contiguous = n == 0 or bool(
            self.index[0] == 0 and np.array_equal(self.index, np.arange(n))
        )

    @classmethod
    def from_dataset(cls, root: str | Path, episodes: Any) -> WindowStore:
        """Load the columns of :data:`WINDOW_OBS_KEYS` and ``action`` from a LeRobot v3 dataset
        at ``root`` (``data/**/*.parquet``); ``episodes`` is the metadata's episode table (with
        ``episode_index``, ``dataset_from_index``, ``dataset_to_index``)."""
        import pyarrow.parquet as pq

        files = sorted(Path(root, "data").glob("*/*.parquet"))
        if not files:
            raise FileNotFoundError(f"teleop_lstm fast windows: no parquet files under {root}/data")
        names = set(pq.read_schema(files[0]).names)
        obs_keys = [k for k in WINDOW_OBS_KEYS if k in names or k not in OPTIONAL_OBS_KEYS]
        keys = [*obs_keys, ACTION]
        tables = [pq.read_table(f, columns=[*keys, "index", "episode_index"]) for f in files]
        cols = {k: np.concatenate([_column_2d(t, k) for t in tables]) for k in keys}
        index = np.concatenate([t.column("index").to_numpy() for t in tables])
        ep = np.concatenate([t.column("episode_index").to_numpy() for t in tables])
        ep_ids = np.asarray(episodes["episode_index"], dtype=np.int64)
        lookup = np.full(int(ep_ids.max()) + 1 if len(ep_ids) else 1, -1, dtype=np.int64)
        lookup[ep_ids] = np.arange(len(ep_ids))
        pos = lookup[ep]
        if (pos < 0).any():
            raise ValueError(
                f"teleop_lstm fast windows: {root} has frames of episodes missing from its "
                "metadata (meta/episodes): the dataset is inconsistent"
            )
        ep_from = np.asarray(episodes["dataset_from_index"], dtype=np.int64)[pos]
        ep_to = np.asarray(episodes["dataset_to_index"], dtype=np.int64)[pos]
        return cls(cols, index, ep_from, ep_to)

    def __len__(self) -> int:
        return len(self.index)

    def rows(self, abs_index: np.ndarray) -> np.ndarray:
        """Row numbers of absolute frame indices (same shape)."""
        if self._contiguous:
            return abs_index
        r = np.searchsorted(self.index, abs_index)
        if (r >= len(self.index)).any() or (
            self.index[np.minimum(r, len(self) - 1)] != abs_index
        ).any():
            raise KeyError("teleop_lstm fast windows: a frame index is not in the bound dataset")
        return r

    def gather(
        self, abs_index: np.ndarray, key: str, deltas: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Windows of ``key`` around frames ``abs_index`` (B,) at offsets ``deltas`` (K,):
        (values (B, K, D) float32, is_pad (B, K) bool), by LeRobot's clamp-and-pad rule."""
        row = self.rows(abs_index)
        start, end = self.episode_from[row], self.episode_to[row]
        want = abs_index[:, None] + deltas[None, :]
        is_pad = (want < start[:, None]) | (want >= end[:, None])
        clamped = np.clip(want, start[:, None], end[:, None] - 1)
        return self.columns[key][self.rows(clamped)], is_pad


def _column_2d(table: Any, key: str) -> np.ndarray:
    """A fixed-width list column of a pyarrow table as an (N, D) float32 array."""
    col = table.column(key).combine_chunks()
    flat = col.flatten().to_numpy(zero_copy_only=False)  # respects the list offsets
    return np.asarray(flat, dtype=np.float32).reshape(len(col), -1)


_BOUND: dict[str, Any] = {"store": None, "root": None}


def bind_training_dataset(dataset_meta: Any) -> WindowStore:
    """Load (once per dataset root and process) and bind the store of ``dataset_meta``'s
    dataset; :class:`TeleopWindowStep` reads from the bound store."""
    root = str(Path(dataset_meta.root).resolve())
    if _BOUND["root"] != root:
        _BOUND["store"] = WindowStore.from_dataset(root, dataset_meta.episodes)
        _BOUND["root"] = root
    return _BOUND["store"]


def bound_store() -> WindowStore | None:
    """The store bound by :func:`bind_training_dataset` in this process (None if none)."""
    return _BOUND["store"]


def unbind_training_dataset() -> None:
    """Forget the bound store (tests)."""
    _BOUND["store"] = _BOUND["root"] = None


def window_deltas(train_window: int) -> tuple[np.ndarray, np.ndarray]:
    """(observation deltas (T,), action deltas (T + 1,)) of a window of ``train_window`` frames:
    the same offsets as ``TeleopLSTMConfig.observation_delta_indices`` / ``action_delta_indices``
    with ``fast_windows`` off."""
    return np.arange(1 - train_window, 1), np.arange(-train_window, 1)


@ProcessorStepRegistry.register("teleop_lstm_windows")
@dataclass
class TeleopWindowStep(ProcessorStep):
    """Replace a training batch's single frames by windows of ``train_window`` frames (and
    ``train_window + 1`` actions) from the bound :class:`WindowStore`, with LeRobot's
    ``*_is_pad`` masks. Batches without an ``index`` (rollout) or already windowed pass through.
    """

    train_window: int = 32

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        comp = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        obs = transition.get(TransitionKey.OBSERVATION) or {}
        state = obs.get(OBS_STATE)
        if "index" not in comp or state is None or state.ndim != 2:
            return transition
        store = bound_store()
        if store is None:
            raise RuntimeError(
                "teleop_lstm fast windows: a training batch arrived but no dataset is bound in "
                "this process (the policy binds it when LeRobot passes dataset_meta); train with "
                "lerobot-train, or set --policy.fast_windows=false to let LeRobot build windows"
            )
        abs_index = torch.as_tensor(comp["index"]).reshape(-1).cpu().numpy().astype(np.int64)
        obs_d, act_d = window_deltas(self.train_window)
        device = state.device
        new_obs, new_comp = dict(obs), dict(comp)
        for key in (k for k in WINDOW_OBS_KEYS if k in store.columns):
            values, pad = store.gather(abs_index, key, obs_d)
            new_obs[key] = torch.from_numpy(values).to(device)
            new_comp[f"{key}_is_pad"] = torch.from_numpy(pad).to(device)
        if not torch.equal(new_obs[OBS_STATE][:, -1].to(state.dtype), state):
            raise RuntimeError(
                "teleop_lstm fast windows: the bound dataset does not hold the frames of this "
                "batch (observation.state differs at the sampled index); the policy was bound "
                "to another dataset"
            )
        actions, act_pad = store.gather(abs_index, ACTION, act_d)
        new = transition.copy()
        new[TransitionKey.OBSERVATION] = new_obs
        new[TransitionKey.ACTION] = torch.from_numpy(actions).to(device)
        new_comp[f"{ACTION}_is_pad"] = torch.from_numpy(act_pad).to(device)
        new[TransitionKey.COMPLEMENTARY_DATA] = new_comp
        return new

    def get_config(self) -> dict[str, Any]:
        return {"train_window": self.train_window}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
