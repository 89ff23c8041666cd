"""A stand-in for the batched environment (``teleop_data.vec_env.G1TeleopVecEnv``): the same
interface (the batched-env contract agreed with the vec-env work: names, shapes, SAME_STEP
autoreset, ``set_alpha``, the info keys) over one :class:`teleop_data.env.G1TeleopEnv` per slot,
stepped one after the other in this process. No domain randomisation (``privileged.dynamics``
holds the nominal values).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from teleop_data.contract import (
    ACTION_DIM,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    TASKS,
)
from teleop_data.env import G1TeleopEnv
from teleop_data.forces import ForceConfig

OBS_KEYS: tuple[str, ...] = (OBS_VR, OBS_STATE, OBS_TASK, OBS_HAND, OBS_EFFORT, OBS_ENV)
INFO_KEYS: tuple[str, ...] = (
    "privileged.wrench",
    "privileged.hand_pose",
    "privileged.dynamics",
    "active",
    "success",
    "target_pose",
    "q",
    "qd",
    "tau",
    "held",
    "held_arms",
    "alpha",
    "time_left_s",
    "episode_seed",
    "task_index",
    "elapsed_steps",
)


class StandInVecEnv:
    """``num_envs`` G1TeleopEnv slots behind the batched-env interface.

    Args:
        num_envs: slots; slot k runs ``tasks[k % len(tasks)]``.
        tasks: task names or ``"all"``.
        force: ignored when α is set (every episode runs the α force mode, α = 0 by default).
        randomization: must be None (the stand-in has no randomisation).
    """

    def __init__(
        self,
        *,
        num_envs: int,
        tasks: Sequence[str] | str = "pick_place",
        force: float | ForceConfig = 0.0,
        randomization: Any = None,
        operator: Any = None,
        nthread: int | None = None,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"StandInVecEnv: num_envs must be an integer ≥ 1, got {num_envs!r}")
        if randomization is not None:
            raise ValueError(
                "StandInVecEnv has no domain randomisation: pass randomization=None, or install "
                "the batched env (teleop_data.vec_env) for randomised dynamics"
            )
        self._alpha_full_n = force.alpha_full_n if isinstance(force, ForceConfig) else None
        names = list(TASKS) if tasks == "all" else [tasks] if isinstance(tasks, str) else tasks
        self.tasks = tuple(names)
        self.num_envs = num_envs
        self.envs = [
            G1TeleopEnv(self.tasks[k % len(self.tasks)], force=force, operator=operator)
            for k in range(num_envs)
        ]
        self._task_index = np.array([TASKS.index(e.sim.task.name) for e in self.envs])
        self._next_alpha = np.zeros(num_envs)
        self._alpha = np.zeros(num_envs)
        self._seeds = np.zeros(num_envs, dtype=np.int64)
        self._steps = np.zeros(num_envs, dtype=np.int64)
        self._rng = np.random.default_rng()

    # ------------------------------------------------------------------ interface
    def set_alpha(self, alpha: np.ndarray) -> None:
        """Each slot's α ∈ [0, 1] for its next episode (applied at that slot's next reset)."""
        a = np.asarray(alpha, dtype=float)
        if a.shape != (self.num_envs,):
            raise ValueError(f"set_alpha: alpha must have shape ({self.num_envs},), got {a.shape}")
        if not (np.isfinite(a).all() and (a >= 0).all() and (a <= 1).all()):
            raise ValueError(f"set_alpha: every alpha must be in [0, 1], got {a}")
        self._next_alpha = a.copy()

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reset every slot; slot k's first episode uses ``seed + k``."""
        if options and "alpha" in options:
            self.set_alpha(options["alpha"])
        self._rng = np.random.default_rng(seed)
        base = int(self._rng.integers(2**31)) if seed is None else int(seed)
        rows = [self._reset_slot(k, base + k) for k in range(self.num_envs)]
        return _stack([r[0] for r in rows]), _stack([r[1] for r in rows])

    def step(self, actions: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One tick of every slot: actions (N, 28) → obs, reward (N,), terminated (N,),
        truncated (N,), info; ended slots restart at once (SAME_STEP autoreset)."""
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(
                f"step: actions must have shape ({self.num_envs}, {ACTION_DIM}), got {a.shape}"
            )
        obs_rows, info_rows, final_obs, final_info = [], [], [], []
        rew = np.zeros(self.num_envs)
        term = np.zeros(self.num_envs, dtype=bool)
        trunc = np.zeros(self.num_envs, dtype=bool)
        for k, env in enumerate(self.envs):
            o, r, te, tr, inf = env.step(a[k])
            self._steps[k] += 1
            row = self._info_row(k, inf)
            rew[k], term[k], trunc[k] = r, te, tr
            final_obs.append(o)
            final_info.append(row)
            if te or tr:
                o, row = self._reset_slot(k, int(self._rng.integers(2**31)))
            obs_rows.append(o)
            info_rows.append(row)
        info = _stack(info_rows)
        done = term | trunc
        info["final_obs"] = _stack(final_obs)
        info["final_info"] = _stack(final_info)
        info["_final"] = done
        return _stack(obs_rows), rew, term, trunc, info

    def close(self) -> None:
        for e in self.envs:
            e.close()

    # ------------------------------------------------------------------ helpers
    def _reset_slot(self, k: int, seed: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        env = self.envs[k]
        self._alpha[k] = self._next_alpha[k]
        env.sim.force_config = ForceConfig(
            alpha=float(self._alpha[k]), alpha_full_n=self._alpha_full_n
        )
        self._seeds[k] = seed
        self._steps[k] = 0
        o, inf = env.reset(seed=seed)
        inf["tau"] = np.zeros(14)
        inf["held"] = np.zeros(2, dtype=bool)
        return o, self._info_row(k, inf)

    def _info_row(self, k: int, inf: dict[str, Any]) -> dict[str, Any]:
        env = self.envs[k]
        q, qd = env.sim.joint_state()
        vr = env._obs.vr  # the clutch targets after safety, as observation.vr
        return {
            "privileged.wrench": inf["privileged.wrench"],
            "privileged.hand_pose": inf["privileged.hand_pose"],
            "privileged.dynamics": inf["privileged.dynamics"],
            "active": env.loop.active.copy(),
            "success": bool(inf["success"]),
            "target_pose": np.array(vr, dtype=float),
            "q": q,
            "qd": qd,
            "tau": np.asarray(inf["tau"], dtype=float),
            # the executed joint command, as the batched env reports it (the reset pose first)
            "q_command": np.asarray(inf.get("q_command", q), dtype=float),
            "held": bool(np.any(inf["held"])),
            "held_arms": np.asarray(inf["held"], dtype=bool),
            "alpha": float(self._alpha[k]),
            "time_left_s": max(env.sim.task.max_duration_s - env.sim.t, 0.0),
            "episode_seed": int(self._seeds[k]),
            "task_index": int(self._task_index[k]),
            "elapsed_steps": int(self._steps[k]),
        }


def _stack(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        v = np.stack([np.asarray(r[key]) for r in rows])
        if v.dtype == np.float64 and key in OBS_KEYS:
            v = v.astype(np.float32)
        out[key] = v
    return out
