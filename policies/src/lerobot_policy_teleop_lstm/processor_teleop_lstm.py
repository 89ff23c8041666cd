"""Pre- and post-processors of ``teleop_lstm`` (found by LeRobot's factory by name).

Pre: rename (none) → add a batch dimension to unbatched inputs → device → normalise
``observation.state`` and ``action`` with the dataset statistics. ``observation.vr`` (metres, unit
quaternions) and ``observation.task`` (one-hot, [0, 1] values) pass through in their own units.
Post: unnormalise ``action`` → CPU.

The statistics are conditioned once, here, and saved with the checkpoint: the scale of every
dimension (std for MEAN_STD, max − min for MIN_MAX) is floored at ``config.min_std`` (resp.
2 × ``min_std``) so that a dimension that never moved in the data (for instance the feed-forward
torques of an IK+PD dataset, all zero) maps to 0 instead of dividing by ~0. Normalisation and
unnormalisation use the same conditioned numbers, so they are exact inverses (up to LeRobot's
``eps`` = 1e-8 in the denominator).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.configs import NormalizationMode
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines
from teleop_lstm_constants import ACTION, OBS_STATE

from .configuration_teleop_lstm import TeleopLSTMConfig

NORMALISED_KEYS: tuple[str, ...] = (OBS_STATE, ACTION)


def _as_array(v: Any) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy().astype(np.float64)
    return np.asarray(v, dtype=np.float64)


def condition_stats(
    stats: dict[str, dict[str, Any]] | None, config: TeleopLSTMConfig
) -> dict[str, dict[str, np.ndarray]] | None:
    """Statistics of :data:`NORMALISED_KEYS` with their scales floored (see the module docs).

    Keeps mean/std and min/max (float32 arrays); other features and statistics are dropped (the
    policy normalises nothing else). None stays None (processors without statistics pass through).
    """
    if stats is None:
        return None
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in NORMALISED_KEYS:
        if key not in stats:
            continue
        s = {k: _as_array(v) for k, v in stats[key].items() if k in ("mean", "std", "min", "max")}
        if "std" in s:
            s["std"] = np.maximum(s["std"], config.min_std)
        if "min" in s and "max" in s:
            lo, hi = s["min"], s["max"]
            half = np.maximum((hi - lo) / 2.0, config.min_std)
            mid = (hi + lo) / 2.0
            s["min"], s["max"] = mid - half, mid + half
        mode = NormalizationMode(
            config.normalization_mapping["ACTION" if key == ACTION else "STATE"]
        )
        needed = ("mean", "std") if mode is NormalizationMode.MEAN_STD else ("min", "max")
        missing = [n for n in needed if n not in s]
        if missing:
            raise ValueError(
                f"dataset statistics of {key} lack {', '.join(missing)}, needed for {mode.value} "
                "normalisation"
            )
        out[key] = {k: v.astype(np.float32) for k, v in s.items()}
    return out


def make_teleop_lstm_pre_post_processors(
    config: TeleopLSTMConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The (preprocessor, postprocessor) pair of a ``teleop_lstm`` policy."""
    stats = condition_stats(dataset_stats, config)
    features = {**config.input_features, **config.output_features}
    return make_policy_processor_pipelines(
        input_steps=[
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=config.device),
            NormalizerProcessorStep(
                features=features,
                norm_map=config.normalization_mapping,
                stats=stats,
                normalize_observation_keys={OBS_STATE},
            ),
        ],
        output_steps=[
            UnnormalizerProcessorStep(
                features=config.output_features,
                norm_map=config.normalization_mapping,
                stats=stats,
            ),
            DeviceProcessorStep(device="cpu"),
        ],
    )
