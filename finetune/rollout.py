"""Rollout collection: (weights, seeds, curriculum levels, randomisation) → trajectories.

A :class:`RolloutWorker` owns a batched env of some of the run's slots, a copy of the actor and
the frozen BC policy. :meth:`RolloutWorker.collect` is the whole collection step as one call:
given a :class:`RolloutRequest` (actor weights, the slots' curriculum levels, the run's
progress, seeds) it steps its slots ``steps_per_env`` ticks and returns
:class:`~finetune.storage.rollout_storage.Trajectories` (the slots' episodes continue across
calls). Backends run the same worker class: in the learner's process (one worker), in
``workers`` spawned processes, or on Ray actors; the learner joins their slots.

Per tick and slot: normalise the observation with the frozen BC statistics, the actor's mean
from its explicit carry (``select_action``'s computation), a Gaussian sample on the engaged arms'
dims (released arms: the mean torque, the joint command held), physical units → the env; the
BC policy follows the same observations with its own carry (the imitation target).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from finetune import curriculum as cur
from finetune.actor_critic import (
    Actor,
    Normaliser,
    arm_mask_numpy,
    carry_set_rows,
    carry_to_numpy,
    critic_observation,
    load_pretrained,
    start_carry,
    write_critic_observation,
)
from finetune.config import CurriculumConfig
from finetune.envs import make_vec_env
from finetune.rewards import TERMS, RewardState, compute_rewards
from finetune.storage.rollout_storage import Trajectories
from teleop_data.contract import (
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    TASKS,
    unpack_vr,
)
from teleop_data.dob import ArmDynamics, DisturbanceFeature
from teleop_data.ik import ArmIK
from teleop_data.vec_env import available_cores


@dataclass
class WorkerSpec:
    """What a worker is built from (sent once)."""

    policy_dir: str
    """The BC ``pretrained_model`` folder: architecture, processors, frozen BC weights."""
    env_kind: str
    tasks: tuple[str, ...]
    """The run's tasks: global slot g runs ``tasks[g % len(tasks)]``."""
    first_slot: int
    num_envs: int
    randomization: bool
    reward_weights: dict[str, float]
    curriculum: CurriculumConfig
    steps_per_env: int
    sequence_length: int
    std_q_rad: float
    std_tau_nm: float
    torch_threads: int = 1
    force_full_n: float | None = None
    """N at α = 1 (``EnvConfig.force_full_n``; None: the per-axis α mode)."""
    physics_threads: int = 1
    """Threads of each task's ``mujoco.batch``."""
    need_bc: bool = True
    """Run the frozen BC policy alongside (imitation reward, BC pull); off when both are 0."""
    overlap_bc: bool = False
    """Step the frozen BC policy in a helper thread while the env steps (the same values; pays
    where a core is idle during the env's single-threaded part)."""
    verbose: bool = False
    """Keep the safety layer's per-tick warnings (held ticks, e.g. before the operator's first
    controller frame): noise over thousands of episodes, so off by default as in evaluate."""


@dataclass
class RolloutRequest:
    """One collection step."""

    weights: dict[str, np.ndarray] | None
    """Actor state dict (numpy), or None: keep the last weights."""
    levels: np.ndarray
    """(N,) curriculum levels of the worker's slots for their next episodes."""
    progress: float
    """Run progress ∈ [0, 1] (curriculum schedule)."""
    noise_seed: int
    """Seed of this call's action noise."""
    reset_seed: int | None = None
    """Reset the slots first (slot g's episode uses reset_seed + g); None: continue."""


class RolloutWorker:
    """A batched env and the policies that act in it; see the module docstring."""

    def __init__(self, spec: WorkerSpec, env: Any = None) -> None:
        """``env``: an already built batched env of ``spec.num_envs`` slots (else made from
        ``spec``)."""
        torch.set_num_threads(spec.torch_threads)
        if not spec.verbose:
            logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
        self.spec = spec
        policy, pre, post = load_pretrained(spec.policy_dir)
        policy.eval()
        self.norm = Normaliser.from_processors(pre, post)
        self.actor = Actor(policy, self.norm)
        self.actor.init_std(spec.std_q_rad, spec.std_tau_nm)
        self.bc = None
        if spec.need_bc:
            bc, _, _ = load_pretrained(spec.policy_dir)
            bc.eval()
            self.bc = Actor(bc, self.norm)
        # Same folder, same config: the context input (no weights) is the actor's.
        self._bc_own_context = self.bc is not None and bc.config != policy.config
        self._pool = None
        if spec.overlap_bc and self.bc is not None:
            self._pool = ThreadPoolExecutor(
                1, initializer=torch.set_num_threads, initargs=(spec.torch_threads,)
            )
        n = spec.num_envs
        slot_tasks = [spec.tasks[(spec.first_slot + k) % len(spec.tasks)] for k in range(n)]
        if env is None:
            env = make_vec_env(
                spec.env_kind,
                n,
                tuple(slot_tasks),
                spec.randomization,
                nthread=spec.physics_threads,
                force_full_n=spec.force_full_n,
            )
        self.env = env
        self.levels = np.zeros(n)
        self._obs: dict[str, np.ndarray] | None = None
        # observation.disturbance, for a policy that reads it: one observer per slot, run on
        # each slot's observations as PolicyController runs it (the env does not provide it).
        self._observers: list[DisturbanceFeature] | None = None
        reads = policy.config.input_features or {}
        # observation.ik likewise: one IK per slot, integrated from the executed command.
        self._iks = [ArmIK() for _ in range(n)] if OBS_IK in reads else None
        if OBS_DISTURBANCE in reads:
            dynamics = ArmDynamics()
            self._observers = [DisturbanceFeature(dynamics=dynamics) for _ in range(n)]

    # ------------------------------------------------------------------ state
    def _reset(self, seed: int, levels: np.ndarray) -> None:
        obs, info = self.env.reset(
            seed=seed + self.spec.first_slot, options={"alpha": levels.copy()}
        )
        starts = np.ones(self.spec.num_envs, dtype=bool)
        self._add_disturbance(obs, starts)
        self._add_ik(obs, info, starts)
        self._obs, self._info = obs, info
        n = self.spec.num_envs
        vr, st = self._inputs(obs)[:2]
        self.carry = start_carry(self.actor.policy, vr, st)
        self.bc_carry = start_carry(self.bc.policy, vr, st) if self.bc else None
        self.hold = np.asarray(info["q"], dtype=np.float32).copy()
        self.rstate = RewardState(n)
        self.rstate.reset_rows(np.ones(n, bool), info["qd"])
        self.next_start = np.ones(n, dtype=bool)
        self._acc = _EpisodeAccumulator(n)

    def _inputs(self, obs: dict[str, np.ndarray]) -> tuple[torch.Tensor, ...]:
        vr = torch.from_numpy(np.asarray(obs[OBS_VR], np.float32))
        st = torch.from_numpy(self.norm.state(obs[OBS_STATE]))
        task = torch.from_numpy(np.asarray(obs[OBS_TASK], np.float32))
        hand = torch.from_numpy(np.asarray(obs[OBS_HAND], np.float32))
        effort, dist, ik = (
            None if obs.get(k) is None else torch.from_numpy(np.asarray(obs[k], np.float32))
            for k in (OBS_EFFORT, OBS_DISTURBANCE, OBS_IK)
        )
        return vr, st, task, hand, effort, dist, ik

    def _add_ik(self, obs: dict[str, np.ndarray], info: dict, starts: np.ndarray) -> None:
        """Put ``observation.ik`` (N, 14) into ``obs`` when the policy reads it, as
        PolicyController computes it: each slot's IK told the command the env executed
        (``info["q_command"]``), or restarted from the measured joints where ``starts`` (N,)
        marks an episode's first observation, then solving for this observation's targets with
        this tick's active arms."""
        if self._iks is None:
            return
        out = np.empty((len(self._iks), 14), dtype=np.float32)
        for k, ik in enumerate(self._iks):
            if starts[k]:
                ik.reset(np.asarray(info["q"][k], dtype=float))
            else:
                ik.follow(np.asarray(info["q_command"][k], dtype=float))
            pos, quat = unpack_vr(np.asarray(obs[OBS_VR][k], dtype=float))
            out[k] = ik.solve(pos, quat, active=np.asarray(info["active"][k], dtype=bool))
        obs[OBS_IK] = out

    def _add_disturbance(self, obs: dict[str, np.ndarray], starts: np.ndarray) -> None:
        """Put ``observation.disturbance`` (N, 14) into ``obs`` when the policy reads it: each
        slot's observer advanced by this observation, reset first where ``starts`` (N,) marks
        an episode's first one."""
        if self._observers is None:
            return
        out = np.empty((len(self._observers), 14), dtype=np.float32)
        for k, feat in enumerate(self._observers):
            if starts[k]:
                feat.reset()
            out[k] = feat.update(obs[OBS_STATE][k], obs[OBS_EFFORT][k])
        obs[OBS_DISTURBANCE] = out

    # ------------------------------------------------------------------ collection
    @torch.no_grad()
    def collect(self, req: RolloutRequest) -> Trajectories:
        """Step every slot ``steps_per_env`` ticks (see the module docstring)."""
        spec = self.spec
        if req.weights is not None:
            self.actor.policy.load_state_dict(
                {k: torch.from_numpy(np.array(v)) for k, v in req.weights.items()}
            )
        self.levels = np.asarray(req.levels, dtype=float).copy()
        if req.reset_seed is not None or self._obs is None:
            self._reset(0 if req.reset_seed is None else req.reset_seed, self.levels)
        self.env.set_alpha(self.levels)
        gen = torch.Generator().manual_seed(int(req.noise_seed))
        buf = _Buffer(
            spec.steps_per_env,
            spec.num_envs,
            spec.sequence_length,
            self.actor.policy.context_dim,
        )
        self._std = self.actor.policy.std  # (28,) constant over the call
        for t in range(spec.steps_per_env):
            self._tick(t, buf, gen, req.progress)
        last = critic_observation(self._obs, self._info, self.norm)
        return buf.finish(last, self.levels.copy())

    def _tick(self, t: int, buf: _Buffer, gen: torch.Generator, progress: float) -> None:
        obs, info = self._obs, self._info
        if t % self.spec.sequence_length == 0:
            buf.carries.append(carry_to_numpy(self.carry))
        vr, st, obs_task, hand, effort, dist, ik = self._inputs(obs)
        task = self.actor.context(obs_task, vr, hand, effort, dist, ik)  # the update's input
        prev = self.carry.last_action  # a tensor of the previous step, never written in place
        mean, carry = self.actor.step(vr, st, task, self.carry)
        active = np.asarray(info["active"], dtype=bool)
        mask_np = arm_mask_numpy(active)
        bc_result = self._bc_start(vr, st, task, obs_task, hand, (effort, dist, ik), mean)
        mask = torch.from_numpy(mask_np)
        noise = torch.randn(mean.shape, generator=gen)
        action = torch.where(mask, mean + self._std * noise, mean)
        maskf = mask.float()
        log_prob = self.actor.log_prob_given_std(mean, action, maskf, self._std)
        action_np = action.numpy()
        phys = self.norm.action_to_physical(action_np)
        arm_active = mask_np[:, :14]  # (N, 14) joint-target dims
        phys[:, :14] = np.where(arm_active, phys[:, :14], self.hold)
        self.hold = phys[:, :14].copy()
        nobs, _, term, trunc, ninfo = self.env.step(phys.astype(np.float64))
        bc_mean, bc_carry = bc_result()
        done = term | trunc
        self._add_disturbance(nobs, done)  # a done slot's row is its next episode's start
        self._add_ik(nobs, ninfo, done)
        after = _merge_final(ninfo, done)
        reward, terms = compute_rewards(
            self.spec.reward_weights,
            self.rstate,
            info,
            after,
            action_np,
            bc_mean.numpy(),
            mask_np,
        )
        write_critic_observation(buf.critic_obs[t], obs, info, st.numpy())
        if done.any():
            fo = ninfo["final_obs"]
            write_critic_observation(
                buf.final_critic_obs[t], fo, after, self.norm.state(fo[OBS_STATE])
            )
        buf.store(
            t,
            vr=vr.numpy(),
            state=st.numpy(),
            task=task.numpy(),
            prev_action=prev.numpy(),
            action=action_np,
            mean=mean.numpy(),
            log_prob=log_prob.numpy(),
            active=active,
            bc_mean=bc_mean.numpy(),
            reward=reward,
            terminated=term,
            truncated=trunc,
            episode_start=self.next_start,
            terms=terms,
        )
        self._acc.add(reward, terms, active)
        self.carry, self.bc_carry = carry, bc_carry
        if done.any():
            self._end_episodes(np.flatnonzero(done), buf, after, nobs, ninfo, progress)
        self.next_start = done.copy()
        self._obs, self._info = nobs, ninfo

    def _bc_start(self, *inputs: Any) -> Callable[[], tuple[torch.Tensor, Any]]:
        """Start :meth:`_bc_step` on ``inputs`` (in the helper thread with ``overlap_bc``, else
        now); the returned callable gives its result."""
        if self._pool is None:
            result = self._bc_step(*inputs)
            return lambda: result
        return self._pool.submit(self._bc_step, *inputs).result

    @torch.no_grad()
    def _bc_step(
        self,
        vr: torch.Tensor,
        st: torch.Tensor,
        task: torch.Tensor,
        obs_task: torch.Tensor,
        hand: torch.Tensor,
        extra: tuple[torch.Tensor | None, ...],
        mean: torch.Tensor,
    ) -> tuple[torch.Tensor, Any]:
        """The frozen BC policy's mean (N, 28) and next carry on the tick's inputs (without a
        BC policy: the actor's ``mean`` and no carry). Both policies come from the same folder,
        so they share the context input ``task`` (a function of the config and the
        observation only: no weights)."""
        if self.bc is None:
            return mean, None
        if self._bc_own_context:
            task = self.bc.context(obs_task, vr, hand, *extra)
        return self.bc.step(vr, st, task, self.bc_carry)

    def _end_episodes(
        self,
        rows: np.ndarray,
        buf: _Buffer,
        after: dict[str, np.ndarray],
        nobs: dict[str, np.ndarray],
        ninfo: dict[str, np.ndarray],
        progress: float,
    ) -> None:
        """Log the episodes that ended in ``rows``, update their slots' levels, restart them."""
        for k in rows:
            ep = self._acc.pop(int(k), after, TASKS)
            buf.episodes.append(ep)
            self.levels[k] = cur.update_level(
                self.spec.curriculum, self.levels[k], ep["tracking_position_m"], progress
            )
        self.env.set_alpha(self.levels)
        self._restart_rows(rows, nobs, ninfo)

    def _restart_rows(self, rows: np.ndarray, nobs: dict, ninfo: dict) -> None:
        """Fresh carries, holds and reward memory for the slots whose episode just began."""
        vr, st = self._inputs({k: v[rows] for k, v in nobs.items()})[:2]
        self.carry = carry_set_rows(self.carry, rows, start_carry(self.actor.policy, vr, st))
        if self.bc is not None:
            self.bc_carry = carry_set_rows(self.bc_carry, rows, start_carry(self.bc.policy, vr, st))
        self.hold[rows] = np.asarray(ninfo["q"], dtype=np.float32)[rows]
        self.rstate.reset_rows(rows, ninfo["qd"])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
        self.env.close()


def _merge_final(info: dict[str, np.ndarray], done: np.ndarray) -> dict[str, np.ndarray]:
    """Per-slot info after the tick: the ended episode's final info where ``done``."""
    if not done.any():
        return info
    fin = info["final_info"]
    out = {}
    for k, v in info.items():
        if k in fin:
            m = done.reshape(-1, *([1] * (np.ndim(v) - 1)))
            out[k] = np.where(m, fin[k], v)
        else:
            out[k] = v
    return out


class _EpisodeAccumulator:
    """Per-slot sums over the running episode (return, terms, tracking errors)."""

    def __init__(self, n: int) -> None:
        self.ret = np.zeros(n)
        self.length = np.zeros(n, dtype=np.int64)
        self.terms = {k: np.zeros(n) for k in TERMS}
        self.track = np.zeros(n)
        self.track_ori = np.zeros(n)
        self.engaged = np.zeros(n)

    def add(self, reward: np.ndarray, terms: dict[str, np.ndarray], active: np.ndarray) -> None:
        self.ret += reward
        self.length += 1
        for k, v in terms.items():
            self.terms[k] += v
        eng = active.any(1)
        self.track += np.where(eng, -terms["tracking_position"], 0.0)
        self.track_ori += np.where(eng, -terms["tracking_orientation"], 0.0)
        self.engaged += eng

    def pop(self, k: int, after: dict[str, np.ndarray], tasks: tuple[str, ...]) -> dict:
        e = max(self.engaged[k], 1.0)
        ep = {
            "task": tasks[int(after["task_index"][k])],
            "length": int(self.length[k]),
            "return": float(self.ret[k]),
            "success": bool(after["success"][k]),
            "alpha": float(after["alpha"][k]),
            "tracking_position_m": float(self.track[k] / e) if self.engaged[k] else float("nan"),
            "tracking_orientation_rad": float(self.track_ori[k] / e)
            if self.engaged[k]
            else float("nan"),
            "terms": {n: float(v[k]) for n, v in self.terms.items()},
        }
        self.ret[k] = 0.0
        self.length[k] = 0
        self.track[k] = self.track_ori[k] = self.engaged[k] = 0.0
        for v in self.terms.values():
            v[k] = 0.0
        return ep


class _Buffer:
    """Preallocated (T, N, ·) arrays of one collection step."""

    def __init__(self, t_len: int, n: int, seq_len: int, context_dim: int) -> None:
        from finetune.actor_critic import CRITIC_DIM

        f32 = np.float32
        self.seq_len = seq_len
        self.a = {
            "vr": np.zeros((t_len, n, 14), f32),
            "state": np.zeros((t_len, n, 28), f32),
            "task": np.zeros((t_len, n, context_dim), f32),  # the actor's context input
            "prev_action": np.zeros((t_len, n, 28), f32),
            "action": np.zeros((t_len, n, 28), f32),
            "mean": np.zeros((t_len, n, 28), f32),
            "log_prob": np.zeros((t_len, n), f32),
            "active": np.zeros((t_len, n, 2), bool),
            "bc_mean": np.zeros((t_len, n, 28), f32),
            "reward": np.zeros((t_len, n)),
            "terminated": np.zeros((t_len, n), bool),
            "truncated": np.zeros((t_len, n), bool),
            "episode_start": np.zeros((t_len, n), bool),
            "critic_obs": np.zeros((t_len, n, CRITIC_DIM), f32),
            "final_critic_obs": np.zeros((t_len, n, CRITIC_DIM), f32),
        }
        self.critic_obs = self.a["critic_obs"]  # written in place per tick (NaNs kept)
        self.final_critic_obs = self.a["final_critic_obs"]  # zero where no episode ended
        self.terms = {k: np.zeros((t_len, n)) for k in TERMS}
        self.carries: list[dict[str, np.ndarray]] = []
        self.episodes: list[dict] = []

    def store(self, t: int, terms: dict[str, np.ndarray], **kw: Any) -> None:
        for k, v in kw.items():
            self.a[k][t] = v
        for k, v in terms.items():
            self.terms[k][t] = v

    def finish(self, last_critic_obs: np.ndarray, levels: np.ndarray) -> Trajectories:
        for x in (self.critic_obs, self.final_critic_obs):  # α NaN → 0, once for all ticks
            np.nan_to_num(x, nan=0.0, copy=False)
        carries = {k: np.stack([c[k] for c in self.carries]) for k in self.carries[0]}
        return Trajectories(
            **self.a,
            last_critic_obs=last_critic_obs,
            carries=carries,
            reward_terms=self.terms,
            episodes=self.episodes,
            levels=levels,
            sequence_length=self.seq_len,
        )


# ---------------------------------------------------------------------------- backends
def split_request(req: RolloutRequest, specs: list[WorkerSpec]) -> list[RolloutRequest]:
    """The per-worker requests (each worker's slice of the levels; noise seeds differ)."""
    out = []
    for w, s in enumerate(specs):
        lv = req.levels[s.first_slot : s.first_slot + s.num_envs]
        out.append(
            RolloutRequest(
                req.weights, lv, req.progress, req.noise_seed * 1_000_003 + w, req.reset_seed
            )
        )
    return out


class LocalBackend:
    """One worker in the learner's process."""

    def __init__(self, specs: list[WorkerSpec]) -> None:
        self.specs = specs
        self.workers = [RolloutWorker(s) for s in specs]

    def collect(self, req: RolloutRequest) -> Trajectories:
        reqs = split_request(req, self.specs)
        return Trajectories.concat_envs(
            [w.collect(r) for w, r in zip(self.workers, reqs, strict=True)]
        )

    def close(self) -> None:
        for w in self.workers:
            w.close()


def _worker_main(spec: WorkerSpec, conn: Any) -> None:
    """Process entry: build a worker, then answer ``collect`` requests until ``None``. SIGINT
    and SIGTERM are the learner's to handle (a Ctrl-C reaches the whole process group): it
    stops its workers itself, so they ignore both."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    try:
        worker = RolloutWorker(spec)
        conn.send(("ready", None))
    except Exception as e:  # report start-up failures to the learner
        conn.send(("error", repr(e)))
        return
    while True:
        req = conn.recv()
        if req is None:
            worker.close()
            return
        try:
            conn.send(("ok", worker.collect(req)))
        except Exception as e:
            conn.send(("error", repr(e)))


class ProcessBackend:
    """``workers`` spawned processes, each a :class:`RolloutWorker`."""

    def __init__(self, specs: list[WorkerSpec]) -> None:
        ctx = mp.get_context("spawn")
        self.specs = specs
        self.conns, self.procs = [], []
        for s in specs:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker_main, args=(s, child), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)
        for c in self.conns:
            self._receive(c)

    @staticmethod
    def _receive(conn: Any) -> Any:
        status, value = conn.recv()
        if status == "error":
            raise RuntimeError(f"rollout worker failed: {value}")
        return value

    def collect(self, req: RolloutRequest) -> Trajectories:
        for c, r in zip(self.conns, split_request(req, self.specs), strict=True):
            c.send(r)
        return Trajectories.concat_envs([self._receive(c) for c in self.conns])

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(None)
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()


class RayBackend:
    """The same workers as Ray actors (``ray.init()`` unless Ray is already initialised)."""

    def __init__(self, specs: list[WorkerSpec]) -> None:
        ray = import_ray()
        self._own = not ray.is_initialized()  # started here: shut down in close()
        if self._own:
            ray.init(num_cpus=len(specs), include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(RolloutWorker)
        self.ray, self.specs = ray, specs
        self.actors = [remote.remote(s) for s in specs]

    def collect(self, req: RolloutRequest) -> Trajectories:
        refs = [
            a.collect.remote(r)
            for a, r in zip(self.actors, split_request(req, self.specs), strict=True)
        ]
        return Trajectories.concat_envs(self.ray.get(refs))

    def close(self) -> None:
        for a in self.actors:
            self.ray.kill(a)
        if self._own:
            self.ray.shutdown()


def import_ray() -> Any:
    """``ray``, or ImportError saying how to install it."""
    # Ray re-runs `uv run` for its workers when the driver was started with it (a fresh
    # environment per worker, minutes on a loaded machine): use this interpreter instead.
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "the ray backend needs Ray: install the optional extra (uv sync --extra ray, or "
            "pip install 'g1-teleop[ray]')"
        ) from e
    return ray


def worker_specs(n_envs: int, workers: int, **common: Any) -> list[WorkerSpec]:
    """Split ``n_envs`` slots evenly over ``workers`` specs."""
    per = n_envs // workers
    return [WorkerSpec(first_slot=w * per, num_envs=per, **common) for w in range(workers)]


def config_worker_specs(cfg: Any, policy_dir: str, workers: int, **extra: Any) -> list[WorkerSpec]:
    """The worker specs of a :class:`finetune.config.FinetuneConfig` (env, rewards, curriculum,
    rollout length, sequence length, the actor's initial std) over ``workers`` specs; ``extra``
    sets the remaining :class:`WorkerSpec` fields (threads, BC, verbosity)."""
    return worker_specs(
        cfg.env.num_envs,
        workers,
        policy_dir=policy_dir,
        env_kind=cfg.env.kind,
        tasks=cfg.env.tasks,
        randomization=cfg.env.randomization,
        force_full_n=cfg.env.force_full_n,
        physics_threads=cfg.env.physics_threads or max(1, available_cores() // workers),
        reward_weights=vars(cfg.reward),
        curriculum=cfg.curriculum,
        steps_per_env=cfg.rollout.steps_per_env,
        sequence_length=cfg.ppo.sequence_length,
        std_q_rad=cfg.actor.std_q_rad,
        std_tau_nm=cfg.actor.std_tau_nm,
        overlap_bc=cfg.rollout.overlap_bc,
        **extra,
    )


def make_backend(name: str, specs: list[WorkerSpec]) -> Any:
    """``process`` (in-process for one worker, spawned processes otherwise) or ``ray``."""
    if name == "ray":
        return RayBackend(specs)
    if name != "process":
        raise ValueError(f"unknown rollout backend {name!r}; valid: process, ray")
    return LocalBackend(specs) if len(specs) == 1 else ProcessBackend(specs)
