"""The batched training environment: N teleop episodes in one process, stepped together.

:class:`G1TeleopVecEnv` is a ``gymnasium.vector.VectorEnv`` over N slots; slot k runs task
``tasks[k % len(tasks)]`` and its episodes one after another (autoreset ``SAME_STEP``). Per task
there is one :class:`~teleop_data.vector.physics.BatchScene` (a ``mujoco.batch.Batch`` on the
process's cores) that runs the 250 Hz PD and the palm forces of all its slots at once; the
command gate of the safety layer, the observation, the reward, success and the episode status
are numpy over the leading N axis.

The input side is batched too, around what must stay per episode: each slot's scripted operator
is a generator program of its own (reacting to what it sees), stepped once per frame in a short
Python loop, while the per-frame numerics of all operators (visual correction, controller drive,
tremor; :mod:`teleop_data.vector.operators`), the per-arm clutch and the input gate of the
safety layer (:mod:`teleop_data.vector.inputs`) run in numpy over the slots. Rare ticks (an
engage or release, a hold, a clamp) go through the slot's own ``ArmClutch`` / ``SafetyLayer``,
the objects ``record-session`` and ``evaluate`` run. ``docs/benchmarks.md`` measures the cost.

With randomisation off, slot k's episode with seed s reproduces ``G1TeleopEnv`` with seed s
given the same actions: the physics and the joint state bit for bit, the torso-frame poses to
~1e-15 (``tests/teleop_data/test_vec_env.py``). See :mod:`teleop_data.randomization` for the
per-episode dynamics and ``docs/design.md`` ("Batched environment") for the decisions.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from teleop_data.contract import (
    ACTION_DIM,
    DYNAMICS_DIM,
    DYNAMICS_INDEX,
    ENV_STATE_DIM,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    TASKS,
    dynamics_vector,
    pack_hand,
    validate_task,
)
from teleop_data.forces import ForceConfig
from teleop_data.hand_kinematics import HandKinematics
from teleop_data.operators import OperatorConfig, ScriptedOperator, make_operator
from teleop_data.randomization import RandomizationConfig
from teleop_data.robot import CONTROL_DT, TORQUE_LIMITS
from teleop_data.safety import N_ARM_JOINTS, SafetyConfig, SafetyLayer
from teleop_data.sim import SceneState
from teleop_data.spaces import teleop_spaces
from teleop_data.tasks import make_task
from teleop_data.vector.inputs import ClutchBatch, InputGateBatch
from teleop_data.vector.operators import OperatorBatch
from teleop_data.vector.physics import BatchScene
from teleop_data.vector.scene import TaskReader

N_JOINTS = 14


def available_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _resolve_tasks(tasks: Sequence[str] | str) -> tuple[str, ...]:
    if isinstance(tasks, str):
        tasks = TASKS if tasks == "all" else (tasks,)
    out = tuple(tasks)
    if not out:
        raise ValueError(f"tasks must name at least one task (or 'all'); valid: {', '.join(TASKS)}")
    for t in out:
        if not isinstance(t, str):
            raise ValueError(f"tasks must be task names, got {t!r}; valid: {', '.join(TASKS)}")
        validate_task(t)
    return out


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        hint = " (or None: all cores)" if name == "nthread" else ""
        raise ValueError(f"{name} must be an integer >= 1{hint}, got {value!r}")
    return int(value)


def _force_config(force: float | ForceConfig) -> ForceConfig:
    if isinstance(force, ForceConfig):
        return force
    try:
        return ForceConfig(magnitude_n=float(force))
    except (TypeError, ValueError) as e:
        raise ValueError(f"force must be a magnitude in N or a ForceConfig: {e}") from None


@dataclass
class _Slot:
    """The per-episode input side of one slot (see the module docstring)."""

    operator: ScriptedOperator
    safety: SafetyLayer


class G1TeleopVecEnv(VectorEnv):
    """N G1 teleoperation episodes under scripted operators, batched.

    Args (keyword-only):
        num_envs: N ≥ 1.
        tasks: a task name, ``"all"`` or a list; slot k runs ``tasks[k % len(tasks)]``.
            (``task`` is accepted as an alias, as ``gymnasium.make_vec(..., task=...)``.)
        force: palm force, a magnitude in N or a :class:`ForceConfig` (as ``G1TeleopEnv``).
        randomization: per-episode dynamics ranges; None or the default: all nominal.
        operator: the scripted operators' settings.
        nthread: threads of each task's batch; default: the cores the process may use.

    ``reset(seed)``: slot k's first episode uses seed ``seed + k``; later episodes draw their
    seeds from the environment's generator (reproducible from ``seed``). ``options={"alpha":
    (N,)}`` sets every slot's force-curriculum level for the episodes this reset starts.

    ``step(actions (N, 28))`` → obs, reward (N,), terminated (N,), truncated (N,), info. Where an
    episode ended, obs row k is the next episode's first observation and ``info["final_obs"]``,
    ``info["final_info"]`` (same keys as ``info``) hold the ended one's last; ``info["_final"]``
    (N,) marks them. terminated: the operator ended the episode (save/discard); truncated: the
    task's time ran out first. reward: minus the mean tracking error (m) of the engaged hands,
    0 when none is engaged.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        *,
        num_envs: int,
        tasks: Sequence[str] | str = "pick_place",
        force: float | ForceConfig = 0.0,
        randomization: RandomizationConfig | None = None,
        operator: OperatorConfig | None = None,
        nthread: int | None = None,
        task: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        _check_count("num_envs", num_envs)
        if render_mode is not None:
            raise ValueError(
                f"G1TeleopVecEnv does not render: render_mode must be None, got {render_mode!r}"
            )
        self.tasks = _resolve_tasks(task if task is not None else tasks)
        fc = _force_config(force)
        if randomization is not None and not isinstance(randomization, RandomizationConfig):
            raise ValueError(
                "randomization must be a RandomizationConfig or None, "
                f"got {type(randomization).__name__}"
            )
        nthread = available_cores() if nthread is None else _check_count("nthread", nthread)
        self.num_envs = n = int(num_envs)
        self.force_config = fc
        self.randomization = randomization or RandomizationConfig()
        self.operator_config = operator
        self.nthread = int(nthread)

        self.slot_task = np.array([TASKS.index(self.tasks[k % len(self.tasks)]) for k in range(n)])
        self._groups: list[tuple[str, np.ndarray, BatchScene, TaskReader]] = []
        self._group_of = np.zeros(n, dtype=np.int64)
        self._row_of = np.zeros(n, dtype=np.int64)
        for gi, name in enumerate(dict.fromkeys(self.tasks)):
            slots = np.flatnonzero(self.slot_task == TASKS.index(name))
            # More threads than simulations only adds hand-offs.
            threads = min(self.nthread, len(slots))
            scene = BatchScene(name, len(slots), threads, fc, self.randomization)
            self._groups.append((name, slots, scene, TaskReader(scene)))
            self._group_of[slots] = gi
            self._row_of[slots] = np.arange(len(slots))
        # A group of every slot (one task) indexes the env's arrays by a slice: views, no gathers.
        self._group_sel = [slice(None) if len(g[1]) == n else g[1] for g in self._groups]
        ix = self._groups[0][2].index
        self._q_lo = ix.q_lower
        self._q_hi = ix.q_upper
        self._max_duration = np.array([make_task(TASKS[i]).max_duration_s for i in self.slot_task])
        self._hold_ticks = np.array(
            [make_task(TASKS[i]).success_hold_ticks for i in self.slot_task]
        )
        self._one_hot = np.eye(len(TASKS))[self.slot_task]
        self._safety_config = SafetyConfig()
        sc = self._safety_config
        self._cmd_lo = np.concatenate([self._q_lo + sc.joint_margin, -TORQUE_LIMITS])
        self._cmd_hi = np.concatenate([self._q_hi - sc.joint_margin, TORQUE_LIMITS])
        self._cmd_step = np.concatenate(
            [np.full(N_JOINTS, sc.max_step_rad), np.full(N_JOINTS, np.inf)]
        )
        self._slots: list[_Slot] = [self._make_slot(TASKS[i]) for i in self.slot_task]
        self._operators = OperatorBatch([s.operator for s in self._slots])
        self._clutch = ClutchBatch(n)
        self._gate = InputGateBatch([s.safety for s in self._slots])
        self._spaces()
        self._alloc()
        self._rng = np.random.default_rng()
        self._noise_rng = np.random.default_rng()
        self._next_alpha = np.full(n, np.nan)
        self._ready = False

    # ------------------------------------------------------------------ construction
    def _make_slot(self, task: str) -> _Slot:
        ix = self._groups[0][2].index
        return _Slot(
            operator=make_operator(task, self.operator_config),
            safety=SafetyLayer(self._safety_config, ix.q_lower, ix.q_upper, TORQUE_LIMITS),
        )

    def _spaces(self) -> None:
        self.single_observation_space, self.single_action_space = teleop_spaces(
            self._q_lo, self._q_hi
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def _alloc(self) -> None:
        n = self.num_envs
        self._hand_pos = np.zeros((n, 2, 3))
        self._hand_quat = np.zeros((n, 2, 4))
        self._env_state = np.zeros((n, ENV_STATE_DIM))
        self._q = np.zeros((n, N_JOINTS))
        self._qd = np.zeros((n, N_JOINTS))
        self._target_pos = np.zeros((n, 2, 3))
        self._target_quat = np.zeros((n, 2, 4))
        self._ok = np.zeros((n, 2), dtype=bool)
        self._engaged = np.zeros((n, 2), dtype=bool)
        self._grippers = np.zeros((n, 2))
        self._effort = np.zeros((n, N_JOINTS))  # N·m, the previous tick's mean motor torque
        self._events: list[list[str]] = [[] for _ in range(n)]
        self._frame_time = np.full(n, np.nan)  # device time of the newest frame (NaN: none yet)
        self._last_cmd = np.zeros((n, 2 * N_JOINTS))
        self._success = np.zeros(n, dtype=bool)
        self._streak = np.zeros(n, dtype=np.int64)
        self._outcome: list[str | None] = [None] * n
        self._t = np.zeros(n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._episode_seed = np.zeros(n, dtype=np.int64)
        self._noise_amp = np.zeros(n)
        self._hand_fk: HandKinematics | None = None  # built at the first noisy observation
        self._dynamics = np.tile(dynamics_vector(), (n, 1))
        self._wrench = np.zeros((n, 12))

    # ------------------------------------------------------------------ curriculum
    def set_alpha(self, alpha: np.ndarray | float) -> None:
        """Set each slot's force-curriculum level α ∈ [0, 1] (scalar or (N,)) for its NEXT
        episode: each palm force axis is then uniform in ±α·F_max (``forces.py``'s α mode)."""
        a = np.broadcast_to(np.asarray(alpha, dtype=float), (self.num_envs,)).copy()
        bad = ~np.isfinite(a) | (a < 0.0) | (a > 1.0)
        if bad.any():
            raise ValueError(
                f"alpha must be in [0, 1]; got {a[bad].tolist()} "
                f"at slots {np.flatnonzero(bad).tolist()}"
            )
        self._next_alpha = a

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            seeds = [int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = [int(s) for s in self._rng.integers(2**31, size=self.num_envs)]
        # Encoder noise has a generator of its own, so that it never shifts the episode seeds.
        self._noise_rng = np.random.default_rng(self._rng.integers(2**63))
        options = dict(options or {})
        if "alpha" in options:
            self.set_alpha(options.pop("alpha"))
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; valid: ['alpha']")
        self._reset_slots(np.arange(self.num_envs), seeds)
        self._ready = True
        obs = self._observe()
        info = self._info(
            np.zeros((self.num_envs, 2), dtype=bool), np.zeros((self.num_envs, N_JOINTS))
        )
        return obs, info

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {ACTION_DIM}), got {a.shape}"
            )
        q_t, tau_ff, held = self._filter_command(a, ~self._ok)
        engaged, target_pos = self._engaged.copy(), self._target_pos.copy()
        tau = np.zeros((self.num_envs, N_JOINTS))
        for (_, _, scene, reader), sel in zip(self._groups, self._group_sel, strict=True):
            rows_tau = scene.step(q_t[sel], tau_ff[sel], self._grippers[sel])
            tau[sel] = rows_tau
            self._wrench[sel, 0:3] = scene.forces[:, 0]
            self._wrench[sel, 6:9] = scene.forces[:, 1]
            reader.read(self, sel)
            self._update_success(sel, reader.success())
        self._effort[:] = tau  # observation.effort of the next tick
        self._t += CONTROL_DT
        self._elapsed += 1
        self._apply_events()
        err = np.linalg.norm(target_pos - self._hand_pos, axis=2)
        count = engaged.sum(axis=1)
        reward = np.where(count > 0, -(err * engaged).sum(axis=1) / np.maximum(count, 1), 0.0)
        terminated = np.array([o is not None for o in self._outcome])
        truncated = ~terminated & (self._t >= self._max_duration - 1e-9)
        obs = self._observe()
        info = self._info(held, tau)
        done = terminated | truncated
        if done.any():
            obs, info = self._autoreset(done, obs, info)
        return obs, reward, terminated, truncated, info

    def close(self, **kwargs: Any) -> None:
        self._ready = False

    # ------------------------------------------------------------------ episodes
    def _reset_slots(self, slots: np.ndarray, seeds: list[int]) -> None:
        alphas = self._next_alpha[slots]
        for gi, (_, gslots, scene, reader) in enumerate(self._groups):
            sel = self._group_of[slots] == gi
            if not sel.any():
                continue
            these = slots[sel]
            s_seeds = [seeds[i] for i in np.flatnonzero(sel)]
            rows = self._row_of[these]
            prngs = [np.random.default_rng((s, 0x52414E44)) for s in s_seeds]
            rngs = scene.reset_rows(rows, s_seeds, alphas[sel], prngs)
            reader.read(self, gslots)
            for slot, row, seed, rng in zip(
                these.tolist(), rows.tolist(), s_seeds, rngs, strict=True
            ):
                self._reset_episode(slot, row, seed, rng, scene)

    def _reset_episode(
        self, slot: int, row: int, seed: int, rng: np.random.Generator, scene: BatchScene
    ) -> None:
        """TeleopLoop.reset for one slot (same order of generator draws)."""
        s = self._slots[slot]
        q = self._q[slot]
        pos, quat = self._hand_pos[slot], self._hand_quat[slot]
        self._clutch.reset(slot, pos, quat)
        self._gate.reset(slot, q, pos, quat, 0.0)
        self._frame_time[slot] = np.nan
        self._last_cmd[slot, :N_JOINTS] = np.minimum(
            np.maximum(q, self._cmd_lo[:N_JOINTS]), self._cmd_hi[:N_JOINTS]
        )
        self._last_cmd[slot, N_JOINTS:] = 0.0
        self._grippers[slot] = 0.0
        self._effort[slot] = 0.0
        self._success[slot] = False
        self._streak[slot] = 0
        self._outcome[slot] = None
        self._events[slot] = []
        self._t[slot] = 0.0
        self._elapsed[slot] = 0
        self._episode_seed[slot] = seed
        s.operator.reset(self._scene_state(slot), np.random.default_rng(rng.integers(2**63)))
        self._operators.bind(slot)
        p = scene.params[row]
        self._noise_amp[slot] = p.encoder_noise_rad
        self._dynamics[slot] = dynamics_vector(
            mass_scale=p.mass_scale,
            friction=p.friction,
            kp_scale=p.kp_scale,
            kd_scale=p.kd_scale,
            damping_scale=p.damping_scale,
            latency_s=p.latency_substeps * scene.h,
            encoder_noise_rad=p.encoder_noise_rad,
            door_resistance_n=scene.resistance[row],
            object_mass_kg=scene.object_mass[row],
        )

    def _autoreset(
        self, done: np.ndarray, obs: dict[str, np.ndarray], info: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        slots = np.flatnonzero(done)
        final_obs = {k: v.copy() for k, v in obs.items()}
        final_info = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in info.items()}
        seeds = [int(x) for x in self._rng.integers(2**31, size=slots.size)]
        self._reset_slots(slots, seeds)
        new_obs = self._observe(slots)
        # The new episodes' rows, as reset() gives them (nothing held, no torque yet).
        new_info = self._info(np.zeros_like(info["held_arms"]), np.zeros_like(info["tau"]))
        for k in obs:
            obs[k][slots] = new_obs[k][slots]
        for k, v in new_info.items():
            if isinstance(v, np.ndarray) and v.shape[:1] == (self.num_envs,):
                info[k][slots] = v[slots]
        info["final_obs"] = final_obs
        info["final_info"] = final_info
        info["_final"] = done.copy()
        return obs, info

    # ------------------------------------------------------------------ per tick
    def _filter_command(
        self, a: np.ndarray, hold: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """SafetyLayer.filter_command over N: holds, joint range, rate bound, τ_ff limit."""
        last = self._last_cmd
        cmd = a
        finite = np.isfinite(cmd)
        held = hold.copy()
        if not finite.all():
            arm_ok = finite.reshape(-1, 2, 2, N_ARM_JOINTS).all(axis=(1, 3))
            held |= ~arm_ok
            cmd = np.where(finite, cmd, last)
        lo = np.maximum(self._cmd_lo, last - self._cmd_step)
        hi = np.minimum(self._cmd_hi, last + self._cmd_step)
        out = np.minimum(np.maximum(cmd, lo), hi)
        if held.any():
            mask = np.tile(np.repeat(held, N_ARM_JOINTS, axis=1), (1, 2))
            out = np.where(mask, last, out)
        self._last_cmd = out
        return out[:, :N_JOINTS], out[:, N_JOINTS:], held

    def _update_success(self, slots: np.ndarray | slice, now: np.ndarray) -> None:
        streak = np.where(now, self._streak[slots] + 1, 0)
        self._streak[slots] = streak
        self._success[slots] |= streak >= self._hold_ticks[slots]

    def _apply_events(self) -> None:
        for k, events in enumerate(self._events):
            for e in events:
                if e in ("save", "discard") and self._outcome[k] is None:
                    self._outcome[k] = e

    def _scene_state(self, slot: int) -> SceneState:
        g = self._groups[self._group_of[slot]]
        return g[3].scene_state(self, slot, int(self._row_of[slot]))

    def _scenes(self, idx: np.ndarray) -> list[SceneState]:
        """What the operators of slots ``idx`` (M,) see now, in that order (per task batched)."""
        if len(self._groups) == 1:
            return self._groups[0][3].scene_states(self, idx, self._row_of[idx])
        out: list[SceneState] = [None] * idx.size  # type: ignore[list-item]
        group = self._group_of[idx]
        for gi, (_, _, _, reader) in enumerate(self._groups):
            where = np.flatnonzero(group == gi)
            if where.size:
                slots = idx[where]
                got = reader.scene_states(self, slots, self._row_of[slots])
                for i, scene in zip(where.tolist(), got, strict=True):
                    out[i] = scene
        return out

    def _input(self, idx: np.ndarray) -> None:
        """The input side of slots ``idx``: the operators' frames (batched but for their
        scripts), the clutch on each newest frame and the safety layer's input gate (batched
        but for rare ticks), into the targets, flags and grippers of those slots."""
        todo = idx.tolist()
        # Every slot (each tick): views instead of gathers and scatters of whole arrays.
        sel = slice(None) if idx.size == self.num_envs else idx
        polled = self._operators.poll(
            todo, self._t[sel].tolist(), self._scenes(idx), self._hand_pos[sel]
        )
        rows = idx[polled.count[sel] > 0]
        if rows.size:
            frame = (polled.pos[rows], polled.quat[rows], polled.grip[rows], polled.trigger[rows])
            just = self._clutch.update(rows, frame, self._hand_pos[rows], self._hand_quat[rows])
            self._frame_time[rows] = polled.device_time[rows]
            for i, a in zip(*np.nonzero(just), strict=True):
                k = int(rows[i])
                self._gate.rebase(
                    k, int(a), self._clutch.out_pos[k, a], self._clutch.out_quat[k, a]
                )
            self._grippers[rows] = self._clutch.gripper[rows]
        for k in todo:
            self._events[k] = polled.events[k]
        self._engaged[sel] = self._clutch.engaged[sel]
        c = self._clutch
        ok = self._gate.check(
            idx, self._t[sel], self._frame_time[sel], c.out_pos[sel], c.out_quat[sel]
        )
        self._target_pos[sel] = self._gate.pos[sel]
        self._target_quat[sel] = self._gate.quat[sel]
        self._ok[sel] = ok

    def _observe(self, slots: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """TeleopLoop.observe for ``slots`` (default all): the operator's frames through clutch,
        buttons and the input gate (per slot), then every slot's observation (batched)."""
        idx = np.arange(self.num_envs) if slots is None else slots
        self._input(idx)
        q = self._q
        hand_pos, hand_quat = self._hand_pos, self._hand_quat  # FK of the true q
        if self._noise_amp.any():
            q = q + self._noise_rng.uniform(-1.0, 1.0, q.shape) * self._noise_amp[:, None]
            hand_pos, hand_quat = self._noisy_hand_poses(q)
        vr = np.concatenate(
            [
                self._target_pos[:, 0],
                self._target_quat[:, 0],
                self._target_pos[:, 1],
                self._target_quat[:, 1],
            ],
            axis=1,
        )
        task = np.concatenate(
            [
                self._one_hot,
                np.clip(self._grippers, 0.0, 1.0),
                self._engaged.any(axis=1, keepdims=True),
            ],
            axis=1,
        )
        return {
            OBS_VR: vr.astype(np.float32),
            OBS_STATE: np.concatenate([q, self._qd], axis=1).astype(np.float32),
            OBS_TASK: task.astype(np.float32),
            OBS_HAND: pack_hand(hand_pos, hand_quat).astype(np.float32),
            OBS_EFFORT: self._effort.astype(np.float32),
            OBS_ENV: self._env_state.astype(np.float32),
        }

    def _noisy_hand_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``observation.hand`` follows the noisy encoders: forward kinematics of the observed
        q (N, 14) for the episodes with encoder noise (a loop over them, ~25 µs each, only while
        that randomisation is on); the others keep their true palm poses (N, 2, 3), (N, 2, 4)."""
        if self._hand_fk is None:
            self._hand_fk = HandKinematics()
        noisy = np.flatnonzero(self._noise_amp)
        pos, quat = self._hand_pos.copy(), self._hand_quat.copy()
        pos[noisy], quat[noisy] = self._hand_fk.poses(q[noisy])
        return pos, quat

    def _info(self, held: np.ndarray, tau: np.ndarray) -> dict[str, Any]:
        hp = np.concatenate(
            [
                self._hand_pos[:, 0],
                self._hand_quat[:, 0],
                self._hand_pos[:, 1],
                self._hand_quat[:, 1],
            ],
            axis=1,
        )
        tp = np.concatenate(
            [
                self._target_pos[:, 0],
                self._target_quat[:, 0],
                self._target_pos[:, 1],
                self._target_quat[:, 1],
            ],
            axis=1,
        )
        alpha = np.zeros(self.num_envs)
        for _, slots, scene, _ in self._groups:
            alpha[slots] = scene.alpha
        return {
            PRIV_WRENCH: self._wrench.copy(),
            PRIV_HAND_POSE: hp,
            PRIV_DYNAMICS: self._dynamics.copy(),
            "active": self._engaged & self._ok,
            "success": self._success.copy(),
            "target_pose": tp,
            "q": self._q.copy(),
            "qd": self._qd.copy(),
            "tau": np.asarray(tau, dtype=float).copy(),
            "q_command": self._last_cmd[:, :N_JOINTS].copy(),
            "held": held.any(axis=1),
            "held_arms": held.copy(),
            "alpha": alpha,
            "t": self._t.copy(),
            "time_left_s": np.maximum(self._max_duration - self._t, 0.0),
            "episode_seed": self._episode_seed.copy(),
            "task_index": self.slot_task.astype(np.int64),
            "elapsed_steps": self._elapsed.copy(),
        }


__all__ = ["DYNAMICS_DIM", "DYNAMICS_INDEX", "G1TeleopVecEnv", "available_cores"]
