"""A gymnasium environment over the teleop loop: the agent is the controller.

Each ``step(action)`` is one 50 Hz control tick: the 28-dim action (14 joint targets, 14
feed-forward torques) goes through the same safety layer as every controller into the motor PD;
then the scripted operator's next controller frames update the clutch and the observation. The
operator is part of the environment, exactly as a person is part of teleoperation: it decides
where the hands should go and ends the episode by saving it.

Observations follow :mod:`teleop_data.contract` (float32). ``info`` carries the privileged values
(``privileged.wrench``, ``privileged.hand_pose``, ``privileged.dynamics``), the per-arm
``active`` flags and the task's success. The default reward is the negative mean tracking error
(m) of the engaged hands; fine-tuning defines its own reward terms on ``info``.

Vectorise in one process with ``gymnasium.vector.SyncVectorEnv`` (docs/design.md § PPO: on
two cores, process-based vector envs cost more than they gain).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from teleop_data.contract import (
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    Observation,
    dynamics_vector,
    pack_vr,
    split_action,
    validate_task,
)
from teleop_data.forces import ForceConfig
from teleop_data.loop import TeleopLoop
from teleop_data.operators import OperatorConfig, make_operator
from teleop_data.sim import TeleopSim
from teleop_data.spaces import teleop_spaces

ENV_ID = "G1Teleop-v0"


class _ExternalController:
    """Stands in for a controller inside the loop: the action comes from ``step``."""

    name = "external"

    def reset(self, q: np.ndarray) -> None:
        pass

    def act(self, obs: Observation, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise RuntimeError("the environment applies actions through step()")

    def sync(self, q_command: np.ndarray) -> None:
        pass


class G1TeleopEnv(gym.Env):
    """G1 arm teleoperation of one task under a scripted operator.

    Args:
        task: ``pick_place``, ``door`` or ``bimanual_insert``.
        force: external palm force, a magnitude in N or a :class:`ForceConfig`.
        operator: the scripted operator's settings.
        visual: build the viewer model (meshes) instead of the training model.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str = "pick_place",
        force: float | ForceConfig = 0.0,
        operator: OperatorConfig | None = None,
        visual: bool = False,
        render_mode: str | None = None,
    ) -> None:
        validate_task(task)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        fc = force if isinstance(force, ForceConfig) else ForceConfig(magnitude_n=float(force))
        self.sim = TeleopSim(task, visual=visual or render_mode is not None, force=fc)
        self.loop = TeleopLoop(self.sim, _ExternalController(), make_operator(task, operator))
        ix = self.sim.index
        self.observation_space, self.action_space = teleop_spaces(ix.q_lower, ix.q_upper)
        self._obs: Observation | None = None
        self._renderer = None

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2**31)) if seed is None else int(seed)
        layout = self.loop.reset(episode_seed)
        self._obs = self.loop.observe()
        info = self._info()
        info["layout"] = layout
        info["episode_seed"] = episode_seed
        return self._to_gym(self._obs), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        q_target, tau_ff = split_action(np.asarray(action, dtype=float))
        rec = self.loop.apply(q_target, tau_ff)
        engaged = rec.engaged
        if engaged.any():
            err = np.linalg.norm(rec.target_pos - rec.hand_pos, axis=1)
            reward = -float(err[engaged].mean())
        else:
            reward = 0.0
        terminated = self.loop.status.outcome is not None
        truncated = not terminated and self.loop.done
        self._obs = self.loop.observe()
        info = self._info()
        info["held"] = rec.held
        info["tau"] = rec.tau
        info["q_command"] = rec.q_command
        return self._to_gym(self._obs), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.sim.model, 480, 640)
        cam = mujoco.MjvCamera()
        cam.lookat[:] = [0.3, 0.0, 0.85]
        cam.distance, cam.azimuth, cam.elevation = 1.4, 200.0, -30.0
        self._renderer.update_scene(self.sim.data, cam)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _to_gym(obs: Observation) -> dict[str, np.ndarray]:
        return {k: v.astype(np.float32) for k, v in obs.as_dict().items()}

    def _info(self) -> dict[str, Any]:
        sim = self.sim
        hp, hq = sim.hand_poses()
        dyn = dynamics_vector(sim.dynamics())
        return {
            PRIV_WRENCH: sim.wrench(),
            PRIV_HAND_POSE: pack_vr(hp, hq),
            PRIV_DYNAMICS: dyn,
            "active": self.loop.active.copy(),
            "success": self.loop.status.success,
            "t": sim.t,
        }


gym.register(
    id=ENV_ID,
    entry_point="teleop_data.env:G1TeleopEnv",
    vector_entry_point="teleop_data.vec_env:G1TeleopVecEnv",
)
