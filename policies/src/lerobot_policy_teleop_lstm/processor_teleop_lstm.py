"""Pre- and post-processors of ``teleop_lstm`` (found by LeRobot's factory by name).

Pre: training windows (``fast_windows``: a training batch's sampled frames → windows from the
in-memory dataset, :mod:`.windows`; rollout batches pass through) → rename (none) → add a batch
dimension to unbatched inputs → device → normalise ``observation.state``, ``observation.effort``
and ``observation.disturbance`` (when read) and ``action`` with the dataset statistics.
``observation.vr`` (metres, unit quaternions) and ``observation.task`` (one-hot, [0, 1] values)
pass through in their own units.
Post: unnormalise ``action`` → CPU.

The statistics are conditioned once, here, and saved with the checkpoint: the scale of every
dimension (std for MEAN_STD, half of max − min for MIN_MAX) is floored, so that a dimension that
never moved in the data maps to 0 instead of dividing by ~0. The rule (:func:`scale_floor`): the
joint positions, velocities and joint targets at ``config.min_std`` (rad, rad/s), the 14
feed-forward torques of ``action`` at ``config.min_std_tau`` (N·m, default 0.5). The torque floor
is a physical unit on purpose: with gravity-compensated demonstrations the wrist torques barely
move (std ~0.01 N·m), and a scale that small would make one unit of a later Gaussian (PPO's
exploration) a hundredth of a newton-metre; at 0.5 N·m a unit is a torque that moves the arm.
Normalisation and unnormalisation use the same conditioned numbers, so they are exact inverses
(up to LeRobot's ``eps`` = 1e-8 in the denominator).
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
from teleop_lstm_constants import (
    ACTION,
    N_JOINTS,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_IK,
    OBS_STATE,
)

from .configuration_teleop_lstm import TeleopLSTMConfig
from .windows import TeleopWindowStep

NORMALISED_KEYS: tuple[str, ...] = (OBS_STATE, OBS_EFFORT, OBS_DISTURBANCE, OBS_IK, ACTION)
TORQUE_INPUTS: frozenset[str] = frozenset({OBS_EFFORT, OBS_DISTURBANCE})
"""Observations in N·m, normalised with their scales floored at ``min_std_tau``."""
OPTIONAL_NORMALISED: frozenset[str] = TORQUE_INPUTS | {OBS_IK}
"""Normalised observations beside ``observation.state``, when the policy reads them."""


def scale_floor(key: str, dim: int, config: TeleopLSTMConfig) -> np.ndarray:
    """(dim,) floor of the normalisation scale of ``key``: ``min_std`` everywhere, except the
    torques, floored at ``min_std_tau`` N·m: the feed-forward torques of ``action`` (its last 14
    entries), ``observation.effort`` and ``observation.disturbance``."""
    floor = np.full(dim, config.min_std)
    if key == ACTION:
        floor[N_JOINTS:] = config.min_std_tau
    elif key in TORQUE_INPUTS:
        floor[:] = config.min_std_tau
    return floor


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
        dim = next(iter(s.values())).shape[-1] if s else 0
        floor = scale_floor(key, dim, config)
        if "std" in s:
            s["std"] = np.maximum(s["std"], floor)
        if "min" in s and "max" in s:
            lo, hi = s["min"], s["max"]
            half = np.maximum((hi - lo) / 2.0, floor)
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
            *([TeleopWindowStep(train_window=config.train_window)] if config.fast_windows else []),
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=config.device),
            NormalizerProcessorStep(
                features=features,
                norm_map=config.normalization_mapping,
                stats=stats,
                normalize_observation_keys={OBS_STATE}
                | (OPTIONAL_NORMALISED & set(config.input_features)),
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


def affine_center_scale(
    stats: dict[str, np.ndarray], mode: NormalizationMode
) -> tuple[np.ndarray, np.ndarray]:
    """(center, scale) of conditioned statistics: x = center + scale · x_normalised (MEAN_STD:
    mean and std; MIN_MAX: the middle and half the range, LeRobot mapping [min, max] → [−1, 1])."""
    if NormalizationMode(mode) is NormalizationMode.MEAN_STD:
        return stats["mean"], stats["std"]
    return (stats["max"] + stats["min"]) / 2.0, (stats["max"] - stats["min"]) / 2.0
