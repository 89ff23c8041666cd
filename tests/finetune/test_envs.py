"""The fine-tuning env factory: ``auto`` and ``vector`` are the batched env, a removed or
unknown kind is refused naming the valid ones, and the full-level force reaches the env."""

from __future__ import annotations

import numpy as np
import pytest

from finetune.envs import resolve_env_kind


def test_auto_is_the_batched_env_and_unknown_kinds_are_refused() -> None:
    assert resolve_env_kind("auto") == resolve_env_kind("vector") == "vector"
    with pytest.raises(ValueError, match="'cuda'; valid: auto, vector$"):
        resolve_env_kind("cuda")
    with pytest.raises(ValueError, match="stand-in env was removed: use vector"):
        resolve_env_kind("standin")


@pytest.mark.parametrize("kind", ["auto", "vector"])
def test_make_vec_env_sets_the_force_at_full_level(kind: str) -> None:
    """EnvConfig.force_full_n reaches the env: at α = 0.5 of 40 N every held palm force is 20 N."""
    from finetune.envs import make_vec_env
    from teleop_data.contract import PRIV_WRENCH

    env = make_vec_env(kind, 2, ("pick_place",), False, nthread=1, force_full_n=40.0)
    env.set_alpha(np.full(2, 0.5))
    obs, info = env.reset(seed=3, options={"alpha": np.full(2, 0.5)})
    a = np.concatenate([info["q"], np.zeros((2, 14))], axis=1)
    for _ in range(85):
        *_, info = env.step(a)
    wrench = np.asarray(info[PRIV_WRENCH])
    np.testing.assert_allclose(np.linalg.norm(wrench[:, 0:3], axis=1), 20.0, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(wrench[:, 6:9], axis=1), 20.0, rtol=1e-9)
