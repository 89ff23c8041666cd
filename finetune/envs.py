"""The batched-environment factory of fine-tuning: ``kind`` ``auto`` / ``vector``.

Both are ``teleop_data.vec_env.G1TeleopVecEnv`` (the batched env, with domain randomisation);
``auto`` stays a name of it so that saved run configs and commands keep working. (A stand-in
over one ``G1TeleopEnv`` per slot was removed: the batched env runs every slot count, N ≥ 1.)
"""

from __future__ import annotations

from typing import Any

from finetune.config import ENV_KINDS
from teleop_data.forces import ForceConfig
from teleop_data.randomization import RandomizationConfig
from teleop_data.vec_env import G1TeleopVecEnv


def resolve_env_kind(kind: str) -> str:
    """``auto`` → ``vector``; others are checked and returned."""
    if kind not in ENV_KINDS:
        removed = " (the stand-in env was removed: use vector)" if kind == "standin" else ""
        raise ValueError(f"unknown env kind {kind!r}; valid: {', '.join(ENV_KINDS)}{removed}")
    return "vector"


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
    resolve_env_kind(kind)
    return G1TeleopVecEnv(
        num_envs=num_envs,
        tasks=list(tasks),
        force=ForceConfig(alpha=0.0, alpha_full_n=force_full_n),
        randomization=_randomization_on(RandomizationConfig) if randomization else None,
        nthread=nthread,
    )


def _randomization_on(cls: type) -> Any:
    """The batched env's randomisation with the paper's ranges (``RandomizationConfig.paper()``:
    masses ±10 %, friction 0.5–1.25, gains ±10 %, damping ±20 %, object mass ±20 %, latency
    0–20 ms, encoder noise ±0.01 rad)."""
    return cls.paper()
