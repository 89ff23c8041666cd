"""The golden cases through today's batched env (``G1TeleopVecEnv``), N slots at once.

The batched env takes actions (N, 28); it runs no controller itself (PPO's rollout computes a
policy's actions outside it, ``finetune/rollout.py``). Here each slot gets its own controller
(``make_controller(spec)``), stepped outside the env from what the env reports, in the order the
per-episode loop calls it: ``act(observation, active)`` → env step → ``sync(q_command)`` and
``observe_torque(tau)``. The controller's :class:`~teleop_data.contract.Observation` is built
in float64 from ``info`` (``target_pose``, ``q``/``qd``, ``privileged.hand_pose``, the previous
``tau``) where the per-episode loop hands over float64, and from the float32 observation only
for ``observation.task`` and ``observation.environment_state`` (which no controller here reads
beyond a float32 cast).

:class:`SeededVecEnv` adds what the env's public API lacks for this: every slot reset with a
seed of the caller's (``reset_seeds``; ``reset(seed)`` gives slot k seed + k), and, per step,
the τ_ff the command gate let through and the clutch state and grippers at observe time (read
from the env's own state after its methods ran; nothing is written).
"""

from __future__ import annotations

import numpy as np
from golden_trace import Case, Rows, Trace, inference_dtype, quiet

from teleop_data.contract import OBS_ENV, OBS_TASK, PRIV_HAND_POSE, PRIV_WRENCH, Observation
from teleop_data.vec_env import G1TeleopVecEnv


class SeededVecEnv(G1TeleopVecEnv):
    """``G1TeleopVecEnv`` with per-slot seeds and per-step records of τ_ff, clutch, grippers."""

    def reset_seeds(self, seeds: list[int]) -> tuple[dict[str, np.ndarray], dict]:
        """``reset()``, but slot k's first episode uses ``seeds[k]`` (the same order of
        generator draws as ``reset(seed=seeds[0])`` otherwise)."""
        n = self.num_envs
        self._rng = np.random.default_rng(int(seeds[0]))
        self._noise_rng = np.random.default_rng(self._rng.integers(2**63))
        self._reset_slots(np.arange(n), [int(s) for s in seeds])
        self._ready = True
        obs = self._observe()
        return obs, self._info(np.zeros((n, 2), dtype=bool), np.zeros((n, 14)))

    def _filter_command(self, a, hold):
        q, tau_ff, held = super()._filter_command(a, hold)
        self.gated_tau_ff = tau_ff.copy()  # (N, 14) N·m, what the PD got this step
        return q, tau_ff, held

    def _input(self, idx: np.ndarray) -> None:
        super()._input(idx)
        self.observed_engaged = self._engaged.copy()  # (N, 2) bool
        self.observed_grippers = self._grippers.copy()  # (N, 2)


def _observation(obs: dict, info: dict, effort: np.ndarray, k: int) -> Observation:
    """Slot ``k``'s controller observation, float64 where the env reports float64."""
    return Observation(
        vr=np.array(info["target_pose"][k], dtype=float),
        state=np.concatenate([info["q"][k], info["qd"][k]]).astype(float),
        task=np.asarray(obs[OBS_TASK][k], dtype=float),
        hand=np.array(info[PRIV_HAND_POSE][k], dtype=float),
        environment_state=np.asarray(obs[OBS_ENV][k], dtype=float),
        effort=np.array(effort[k], dtype=float),
    )


def _slot_info(info: dict, done: np.ndarray, k: int) -> dict:
    """Slot ``k``'s row of the step's info, its ended episode's where ``done[k]``."""
    src = info["final_info"] if done[k] else info
    return {key: v[k] for key, v in src.items() if isinstance(v, np.ndarray) and v.ndim}


def batched_traces(case: Case, n: int, nthread: int = 1) -> list[Trace]:
    """``case`` in each of ``n`` slots of one batched env (every slot the case's seed), run
    until every slot's first episode ended; slot k's trace."""
    from teleop_data.controllers import make_controller

    quiet()
    env = SeededVecEnv(num_envs=n, tasks=case.task, force=case.force_n, nthread=nthread)
    ctrls = [make_controller(case.controller) for _ in range(n)]
    obs, info = env.reset_seeds([case.seed] * n)
    effort = np.zeros((n, 14))
    for k, c in enumerate(ctrls):
        c.reset(np.array(info["q"][k]))
    rows = [Rows() for _ in range(n)]
    outcome: list[str | None] = [None] * n
    live = np.ones(n, dtype=bool)
    while live.any():
        before = {key: info[key].copy() for key in ("t", "target_pose")}
        actions = np.zeros((n, 28))
        for k, c in enumerate(ctrls):
            q, tau = c.act(_observation(obs, info, effort, k), info["active"][k].copy())
            actions[k] = np.concatenate([q, tau])
        engaged, grippers = env.observed_engaged.copy(), env.observed_grippers.copy()
        env_state = obs[OBS_ENV].astype(float)
        obs, _, term, trunc, info = env.step(actions)
        done = term | trunc
        for k in np.flatnonzero(live):
            after = _slot_info(info, done, k)
            ctrls[k].sync(np.array(after["q_command"]))
            observe = getattr(ctrls[k], "observe_torque", None)
            if observe is not None:
                observe(np.array(after["tau"]))
            effort[k] = after["tau"]
            rows[k].add(
                t=before["t"][k],
                q=after["q"],
                qd=after["qd"],
                tau=after["tau"],
                q_command=after["q_command"],
                tau_ff=env.gated_tau_ff[k],
                target=before["target_pose"][k],
                hand=after[PRIV_HAND_POSE],
                grippers=grippers[k],
                wrench=after[PRIV_WRENCH],
                env=env_state[k],
                engaged=engaged[k],
                held=after["held_arms"],
                success=after["success"],
                frames=-1,  # the env does not report frame counts
            )
            if done[k]:
                live[k] = False
                outcome[k] = "save" if term[k] else None
    env.close()
    dtype = inference_dtype(ctrls[0])
    return [Trace(r.arrays(), o, dtype) for r, o in zip(rows, outcome, strict=True)]


__all__ = ["SeededVecEnv", "batched_traces"]
