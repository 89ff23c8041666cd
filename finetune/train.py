"""The learner: one process that alternates rollout collection and the PPO update.

Per iteration: curriculum levels → collect (the backend's workers) → critic normaliser update
→ values, bootstraps, GAE → sequences → PPO update (critic only while it warms up) → one JSON
log line → a checkpoint every ``checkpoint_every`` iterations and at the end
(:mod:`finetune.checkpoint`). ``resume=True`` continues from ``checkpoints/last``: learner
state, optimisers, curriculum and RNG are restored exactly; the environments restart with
fresh episodes (a MuJoCo episode in flight is not checkpointed).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from finetune import checkpoint as ckpt
from finetune.actor_critic import Actor, Critic, Normaliser, load_pretrained
from finetune.algorithms.ppo import PPO, explained_variance, gae, next_values_of
from finetune.config import DEFAULT_STD_Q_RAD, FinetuneConfig
from finetune.curriculum import Curriculum
from finetune.rewards import TERMS
from finetune.rollout import RolloutRequest, config_worker_specs, make_backend
from finetune.storage.rollout_storage import Trajectories, build_sequences
from teleop_data.fileio import check_output_dir
from teleop_data.vec_env import available_cores

LOG_NAME = "train_log.jsonl"


class Learner:
    """Actor, critic, PPO, curriculum and counters of a run."""

    def __init__(self, cfg: FinetuneConfig, policy_dir: Path, init_std: bool = True) -> None:
        self.cfg = cfg
        policy, self.pre, self.post = load_pretrained(policy_dir)
        if cfg.actor.std_q_rad is None:  # resolved here, so the saved config holds the value
            cfg.actor.std_q_rad = DEFAULT_STD_Q_RAD[policy.config.action_mode]
        resolve_threads(cfg)  # likewise
        self.norm = Normaliser.from_processors(self.pre, self.post)
        if init_std and cfg.actor.init == "scratch":  # a fresh run of the ablation
            reinitialize(policy, cfg.rollout.seed)
        self.actor = Actor(policy, self.norm)
        if init_std:  # a resumed actor keeps its learned std
            self.actor.init_std(cfg.actor.std_q_rad, cfg.actor.std_tau_nm)
        policy.train()
        with torch.random.fork_rng():  # seeded: a run and its lr-0 control share their critic
            torch.manual_seed(2_000_003 * cfg.rollout.seed + 0xC417)
            self.critic = Critic(cfg.critic.hidden, cfg.critic.privileged)
        self.ppo = PPO(self.actor, self.critic, cfg.ppo, cfg.actor, cfg.critic)
        self.curriculum = Curriculum(cfg.curriculum, cfg.env.num_envs)
        self.gen = torch.Generator().manual_seed(cfg.rollout.seed)
        self.iteration = 0
        self.steps = 0
        self.warmup_done = cfg.critic.warmup_max_iterations == 0
        self.warmup_iterations = 0

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {
            "critic": self.critic.state_dict(),
            "ppo": self.ppo.state_dict(),
            "curriculum": self.curriculum.state_dict(),
            "generator": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "warmup_done": self.warmup_done,
            "warmup_iterations": self.warmup_iterations,
        }

    def load(self, folder: Path) -> None:
        """Restore from a checkpoint folder (its actor weights were loaded as the policy)."""
        state, train_state = ckpt.load_state(folder)
        self.critic.load_state_dict(state["critic"])
        self.ppo.load_state_dict(state["ppo"])
        self.curriculum.load_state_dict(state["curriculum"])
        self.gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.warmup_done = bool(state["warmup_done"])
        self.warmup_iterations = int(state["warmup_iterations"])
        self.iteration = int(train_state["iteration"])
        self.steps = int(train_state["steps"])

    def actor_weights(self) -> dict[str, np.ndarray]:
        return {
            k: v.detach().cpu().numpy().copy() for k, v in self.actor.policy.state_dict().items()
        }

    # ------------------------------------------------------------------ one iteration
    def advantages(self, traj: Trajectories) -> tuple[np.ndarray, ...]:
        """Values, GAE advantages and returns (T, N) of a rollout (the critic's input normaliser
        is first updated with its inputs, its return normaliser then with the returns)."""
        self.critic.norm.update(torch.from_numpy(traj.critic_obs))
        with torch.no_grad():
            v = self.critic(torch.from_numpy(traj.critic_obs)).double().numpy()
            vf = self.critic(torch.from_numpy(traj.final_critic_obs)).double().numpy()
            vl = self.critic(torch.from_numpy(traj.last_critic_obs)).double().numpy()
        nxt = next_values_of(v, vf, vl, traj.terminated, traj.truncated)
        adv, ret = gae(
            traj.reward,
            v,
            nxt,
            traj.terminated,
            traj.truncated,
            self.cfg.ppo.gamma,
            self.cfg.ppo.lam,
        )
        self.critic.ret_norm.update(torch.from_numpy(ret.reshape(-1, 1)))
        return v, adv, ret

    def bc_pull(self, progress: float) -> float:
        a = self.cfg.actor
        if a.bc_pull_decay_frac is None:
            return a.bc_pull
        return a.bc_pull * max(0.0, 1.0 - progress / a.bc_pull_decay_frac)

    def update(self, traj: Trajectories, progress: float) -> dict[str, Any]:
        """Advantages and the PPO update of one rollout, on ``cfg.update_threads`` torch
        threads (the thread count is restored afterwards)."""
        with torch_threads(self.cfg.update_threads):
            return self._update(traj, progress)

    def _update(self, traj: Trajectories, progress: float) -> dict[str, Any]:
        v, adv, ret = self.advantages(traj)
        ev = explained_variance(v.ravel(), ret.ravel())
        if not self.warmup_done:
            self.warmup_iterations += 1
            if (np.isfinite(ev) and ev >= self.cfg.critic.warmup_explained_variance) or (
                self.warmup_iterations > self.cfg.critic.warmup_max_iterations
            ):
                self.warmup_done = True
        batch = build_sequences(traj, self.actor.policy, adv, ret, v)
        stats = self.ppo.update(batch, self.warmup_done, self.bc_pull(progress), self.gen)
        return {
            "explained_variance": ev,
            "critic_warmup": not self.warmup_done,
            "bc_pull": self.bc_pull(progress),
            "sequences": int(batch.valid.shape[0]),
            "value_mean": float(v.mean()),
            "return_mean": float(ret.mean()),
            **vars(stats),
        }


def resolve_threads(cfg: FinetuneConfig) -> None:
    """Fill ``cfg.torch_threads`` (cores ÷ workers) and ``cfg.update_threads`` (cores) where
    they are None (asked for: the defaults are 1), from the cores this process may use."""
    cores = available_cores()
    if cfg.torch_threads is None:
        cfg.torch_threads = max(1, cores // cfg.rollout.workers)
    if cfg.update_threads is None:
        cfg.update_threads = cores


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch's intra-op thread count set to ``n`` inside the block (None: unchanged)."""
    before = torch.get_num_threads()
    if n is not None and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def reinitialize(policy: torch.nn.Module, seed: int) -> None:
    """Re-initialise every layer of ``policy`` (each module's own ``reset_parameters``, from a
    generator seeded by ``seed`` but not at ``seed`` itself, so a policy built under
    ``torch.manual_seed(seed)`` is not reproduced; the global generator is left as it was);
    buffers (normalisation, action scales) and the log-std (set by ``init_std``) are kept."""
    with torch.random.fork_rng():
        torch.manual_seed(1_000_003 * seed + 0x5C2A7)
        for m in policy.modules():
            if m is not policy and hasattr(m, "reset_parameters"):
                m.reset_parameters()


def iteration_record(traj: Trajectories, weights: dict[str, float]) -> dict[str, Any]:
    """The rollout part of a log line: reward terms, episodes, tracking, α."""
    engaged = traj.active.any(-1)
    rec: dict[str, Any] = {"reward_mean": float(traj.reward.mean())}
    for k in TERMS:
        raw = traj.reward_terms[k]
        rec[f"reward/{k}"] = float(raw.mean())
        rec[f"reward_weighted/{k}"] = float(weights[k] * raw.mean())
    track = -traj.reward_terms["tracking_position"]
    rec["tracking_position_m"] = float(track[engaged].mean()) if engaged.any() else None
    ori = -traj.reward_terms["tracking_orientation"]
    rec["tracking_orientation_rad"] = float(ori[engaged].mean()) if engaged.any() else None
    eps = traj.episodes
    rec["episodes"] = len(eps)
    rec["success_rate"] = float(np.mean([e["success"] for e in eps])) if eps else None
    for task in sorted({e["task"] for e in eps}):
        rec[f"success/{task}"] = float(np.mean([e["success"] for e in eps if e["task"] == task]))
    rec["episode_return_mean"] = float(np.mean([e["return"] for e in eps])) if eps else None
    rec["episode_length_mean"] = float(np.mean([e["length"] for e in eps])) if eps else None
    lv = traj.levels
    rec["alpha"] = {
        "mean": float(lv.mean()),
        "min": float(lv.min()),
        "max": float(lv.max()),
        "p10": float(np.quantile(lv, 0.1)),
        "p50": float(np.median(lv)),
        "p90": float(np.quantile(lv, 0.9)),
    }
    rec["alpha_episodes_mean"] = float(np.mean([e["alpha"] for e in eps])) if eps else None
    return rec


def train(
    cfg: FinetuneConfig,
    resume: bool = False,
    quiet: bool = False,
    verbose: bool = False,
    *,
    start: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Run (or continue) the fine-tuning described by ``cfg``; returns the last checkpoint.
    ``quiet``: no progress bar; ``verbose``: keep the safety layer's per-tick warnings.
    ``resume``: continue from ``start`` (default :func:`finetune.checkpoint.resume_point`);
    else a new run, into a folder of another run only with ``overwrite`` (which replaces it)."""
    out = Path(cfg.out)
    if resume:
        learner, ref = resumed_learner(cfg, start or ckpt.resume_point(out))
        return run_learner(learner, ref, quiet, verbose)
    learner, ref = new_learner(cfg, overwrite)
    try:
        return run_learner(learner, ref, quiet, verbose)
    except BaseException:
        if not ckpt.step_folders(out):  # nothing kept yet: leave nothing to block the next start
            ckpt.clear_run(out)
        raise


def run_learner(learner: Learner, ref: Path, quiet: bool, verbose: bool) -> Path:
    """Iterate ``learner`` to its config's steps (rollout workers built on the reference policy
    ``ref``), a checkpoint every ``checkpoint_every`` iterations and at the end; the last."""
    cfg = learner.cfg
    out = Path(cfg.out)
    torch.set_num_threads(cfg.torch_threads)  # resolved by the learner
    cfg.save(out / "finetune_config.json")
    backend = make_backend(
        cfg.rollout.backend,
        config_worker_specs(
            cfg,
            str(ref),
            cfg.rollout.workers,
            torch_threads=cfg.torch_threads,
            need_bc=cfg.reward.imitation > 0 or cfg.actor.bc_pull > 0,
            verbose=verbose,
        ),
    )
    bar = tqdm(
        total=cfg.steps,
        initial=min(learner.steps, cfg.steps),
        unit="step",
        dynamic_ncols=True,
        disable=quiet,
        desc="finetune-ppo",
    )
    last_folder = None
    first = True
    try:
        with (out / LOG_NAME).open("a") as log:
            while learner.iteration < cfg.iterations:
                rec = run_iteration(learner, backend, first)
                first = False
                log.write(json.dumps(rec) + "\n")
                log.flush()
                bar.update(min(learner.steps, cfg.steps) - bar.n)
                bar.set_postfix_str(_postfix(rec))
                if learner.iteration % cfg.checkpoint_every == 0 or (
                    learner.iteration == cfg.iterations
                ):
                    last_folder = save(learner, out)
    finally:
        bar.close()
        backend.close()
    return last_folder or ckpt.last_checkpoint(out)


def resumed_learner(cfg: FinetuneConfig, last: Path) -> tuple[Learner, Path]:
    """The learner of a resumed run at checkpoint ``last`` (checked by ``resume_point``), and
    the run's reference policy (checked here, before anything loads)."""
    out = Path(cfg.out)
    check_output_dir(out, "--resume")
    ref = out / "reference" / "pretrained_model"
    todo = f"the run's reference policy is damaged: start afresh with --out {out} --overwrite"
    ckpt.check_pretrained(ref, todo)
    ckpt.remove_partial(out)
    learner = Learner(cfg, last / "pretrained_model", init_std=False)
    learner.load(last)
    ckpt.truncate_log(out / LOG_NAME, learner.iteration)
    return learner, ref


def new_learner(cfg: FinetuneConfig, overwrite: bool) -> tuple[Learner, Path]:
    """The learner of a new run: the policy's files and ``--out`` checked, the folder claimed
    (``run.json``), the policy copied to ``reference/``. A start that fails from there on
    removes what it wrote, so the next start is not blocked by it."""
    from teleop_data.controllers import PolicyController

    out = Path(cfg.out)
    policy = PolicyController.check_folder(cfg.policy)  # a clear error before anything is written
    ckpt.check_pretrained(policy, "use a complete pretrained_model folder")
    check_output_dir(out, "--out")
    digest = ckpt.policy_digest(policy)
    ckpt.claim_run(out, cfg.policy, digest, cfg.to_dict(), overwrite)
    try:
        ref = ckpt.copy_reference(policy, out, digest)
        return Learner(cfg, policy), ref  # the same bytes as ref; errors name the user's folder
    except BaseException:
        ckpt.clear_run(out)
        raise


def run_iteration(learner: Learner, backend: Any, first: bool) -> dict[str, Any]:
    cfg = learner.cfg
    progress = learner.steps / cfg.steps
    levels = learner.curriculum.begin_iteration(progress)
    seed = cfg.rollout.seed
    req = RolloutRequest(
        weights=learner.actor_weights(),
        levels=levels,
        progress=progress,
        noise_seed=seed * 7919 + learner.iteration,
        reset_seed=seed + 1_000_003 * learner.iteration if first else None,
    )
    t0 = time.perf_counter()
    traj = backend.collect(req)
    t1 = time.perf_counter()
    learner.curriculum.levels = traj.levels.copy()
    upd = learner.update(traj, progress)
    t2 = time.perf_counter()
    n = traj.reward.size
    learner.iteration += 1
    learner.steps += n
    rec = {
        "iteration": learner.iteration,
        "steps": learner.steps,
        "progress": progress,
        "rollout_s": t1 - t0,
        "update_s": t2 - t1,
        "steps_per_s": n / (t2 - t0),
        "rollout_steps_per_s": n / (t1 - t0),
    }
    rec.update(iteration_record(traj, vars(cfg.reward)))
    rec.update(upd)
    std = learner.actor.physical_std()
    rec["std_q_rad"] = float(std[:14].mean())
    rec["std_tau_nm"] = float(std[14:].mean())
    return rec


def save(learner: Learner, out: Path) -> Path:
    def write(tmp: Path) -> None:
        ckpt.save_pretrained_folder(
            learner.actor.policy, learner.pre, learner.post, tmp / "pretrained_model"
        )
        ckpt.save_state(
            tmp, learner.state_dict(), {"iteration": learner.iteration, "steps": learner.steps}
        )
        learner.cfg.save(tmp / "finetune_config.json")

    return ckpt.write_checkpoint(out, learner.steps, write)


def _postfix(rec: dict[str, Any]) -> str:
    def f(v: Any, fmt: str) -> str:
        return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt % v

    track = rec["tracking_position_m"]
    return (
        f"{rec['steps_per_s']:.0f} st/s R {rec['reward_mean']:.3f} "
        f"track {f(None if track is None else track * 1000, '%.1f')} mm "
        f"α {rec['alpha']['mean']:.2f} KL {f(rec['kl'], '%.4f')} "
        f"EV {f(rec['explained_variance'], '%.2f')}"
        f"{' warm-up' if rec['critic_warmup'] else ''}"
    )
