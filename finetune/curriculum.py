"""Force curriculum: each slot's α ∈ [0, 1] for its next episode (``forces.py`` α mode: each
axis of each palm force is uniform in ±α·F_max,axis).

Schedule over the run's progress p = steps done / steps planned:

- p < ``zero_stage_frac``: α = 0 (the critic warms up on the BC policy's own task);
- then every slot starts at ``alpha_start`` and, at each of its episode ends, moves up by
  ``step_up`` when that episode's mean engaged tracking error was below ``error_up_m``, down by
  ``step_down`` when above ``error_down_m``, else stays;
- always clipped to [floor(p), 1], the floor growing linearly from 0 at the end of the zero
  stage to ``floor_max`` (default 1) at ``floor_full_frac`` (with 1, every episode then runs at
  full force).
"""

from __future__ import annotations

import numpy as np

from finetune.config import CurriculumConfig


def floor(cfg: CurriculumConfig, progress: float) -> float:
    """The lowest level allowed at ``progress`` ∈ [0, 1] of the run."""
    span = cfg.floor_full_frac - cfg.zero_stage_frac
    return cfg.floor_max * float(np.clip((progress - cfg.zero_stage_frac) / span, 0.0, 1.0))


def in_zero_stage(cfg: CurriculumConfig, progress: float) -> bool:
    return progress < cfg.zero_stage_frac


def update_level(
    cfg: CurriculumConfig, level: float, tracking_error_m: float, progress: float
) -> float:
    """The slot's level for its next episode after an episode with mean engaged palm position
    error ``tracking_error_m`` (m; NaN = no engaged tick: no move), at ``progress``."""
    if in_zero_stage(cfg, progress):
        return 0.0
    if np.isfinite(tracking_error_m):
        if tracking_error_m < cfg.error_up_m:
            level += cfg.step_up
        elif tracking_error_m > cfg.error_down_m:
            level -= cfg.step_down
    return float(np.clip(level, floor(cfg, progress), 1.0))


class Curriculum:
    """The learner's per-slot levels (N,) and whether the zero stage has ended (saved with the
    PPO state)."""

    def __init__(self, cfg: CurriculumConfig, num_envs: int) -> None:
        self.cfg = cfg
        self.levels = np.zeros(num_envs)
        self.started = False

    def begin_iteration(self, progress: float) -> np.ndarray:
        """Levels for the slots' next episodes at ``progress``: 0 in the zero stage, every slot
        at ``alpha_start`` when it ends, then raised to the floor."""
        if in_zero_stage(self.cfg, progress):
            self.levels[:] = 0.0
            return self.levels.copy()
        if not self.started:
            self.levels[:] = self.cfg.alpha_start
            self.started = True
        self.levels = np.clip(self.levels, floor(self.cfg, progress), 1.0)
        return self.levels.copy()

    def state_dict(self) -> dict:
        return {"levels": self.levels.tolist(), "started": self.started}

    def load_state_dict(self, d: dict) -> None:
        levels = np.asarray(d["levels"], dtype=float)
        if levels.shape != self.levels.shape:
            raise ValueError(
                f"curriculum state has {levels.shape[0]} slots, this run {self.levels.shape[0]}"
            )
        self.levels, self.started = levels, bool(d["started"])
