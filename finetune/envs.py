"""The batched-environment factory of fine-tuning: ``kind`` ``auto`` / ``vector`` / ``standin``.

``vector`` is ``teleop_data.vec_env.G1TeleopVecEnv`` (the batched env, with domain
randomisation); ``standin`` is :class:`finetune.standin_env.StandInVecEnv` (the same interface
over one G1TeleopEnv per slot, no randomisation); ``auto`` takes the batched env when it can be
imported and the stand-in otherwise.
"""

from __future__ import annotations

import warnings
from typing import Any

from finetune.config import ENV_KINDS
from teleop_data.forces import ForceConfig


def batched_env_class() -> type | None:
    """``G1TeleopVecEnv`` if ``teleop_data.vec_env`` can be imported, else None."""
    try:
        from teleop_data.vec_env import G1TeleopVecEnv
    except ImportError:
        return None
    return G1TeleopVecEnv


def resolve_env_kind(kind: str) -> str:
    """``auto`` → ``vector`` or ``standin``; others are checked and returned."""
    if kind not in ENV_KINDS:
        raise ValueError(f"unknown env kind {kind!r}; valid: {', '.join(ENV_KINDS)}")
    if kind == "auto":
        return "vector" if batched_env_class() is not None else "standin"
    if kind == "vector" and batched_env_class() is None:
        raise ValueError(
            "env kind 'vector' needs teleop_data.vec_env.G1TeleopVecEnv, which cannot be "
            "imported here; use --env standin (or auto)"
        )
    return kind


def make_vec_env(
    kind: str,
    num_envs: int,
    tasks: tuple[str, ...],
    randomization: bool,
    nthread: int = 1,
    force_full_n: float | None = None,
) -> Any:
    """A batched env of ``num_envs`` slots (slot k runs ``tasks[k % len(tasks)]``) with the
    interface of the batched-env contract (reset/step/set_alpha, SAME_STEP autoreset);
    ``force_full_n``: the force (N) at α = 1 (None: the per-axis α mode of ``forces.py``)."""
    kind = resolve_env_kind(kind)
    force = ForceConfig(alpha=0.0, alpha_full_n=force_full_n)
    if kind == "vector":
        cls = batched_env_class()
        rand = None
        if randomization:
            from teleop_data.randomization import RandomizationConfig

            rand = _randomization_on(RandomizationConfig)
        return cls(
            num_envs=num_envs,
            tasks=list(tasks),
            force=force,
            randomization=rand,
            nthread=nthread,
        )
    from finetune.standin_env import StandInVecEnv

    if randomization:
        warnings.warn(
            "the stand-in env has no domain randomisation: running without it", stacklevel=2
        )
    return StandInVecEnv(num_envs=num_envs, tasks=list(tasks), force=force)


def _randomization_on(cls: type) -> Any:
    """The batched env's randomisation with the paper's ranges (``RandomizationConfig.paper()``:
    masses ±10 %, friction 0.5–1.25, gains ±10 %, damping ±20 %, object mass ±20 %, latency
    0–20 ms, encoder noise ±0.01 rad)."""
    return cls.paper()
