"""Typed configuration of a PPO fine-tuning run (``finetune-ppo``).

One dataclass per concern, each field documented with its unit; every value is validated in
``__post_init__`` and a bad one is refused with a message naming the field and the value. The
whole :class:`FinetuneConfig` is saved as JSON beside every checkpoint
(``finetune_config.json``) and read back by ``--resume``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from teleop_data.contract import TASKS

ENV_KINDS: tuple[str, ...] = ("auto", "vector")
BACKENDS: tuple[str, ...] = ("process", "ray")
ACTOR_INITS: tuple[str, ...] = ("bc", "scratch")
ACTOR_TRAINABLE: tuple[str, ...] = ("all", "head", "last_layer")
DEFAULT_STD_Q_RAD: dict[str, float] = {"absolute": 0.02, "relative": 0.005, "ik_residual": 0.005}
"""ActorConfig.std_q_rad when left None, by the BC policy's ``action_mode`` (rad)."""


def _positive_int(owner: str, name: str, v: Any, minimum: int = 1) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
        raise ValueError(f"{owner}.{name} must be an integer ≥ {minimum}, got {v!r}")


def _finite(
    owner: str,
    name: str,
    v: Any,
    lo: float | None = None,
    hi: float | None = None,
    open_lo: bool = False,
) -> None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if open_lo else v >= lo
    if ok and hi is not None:
        ok = v <= hi
    if not ok:
        lo_s = "" if lo is None else (f"> {lo}" if open_lo else f"≥ {lo}")
        hi_s = "" if hi is None else f"≤ {hi}"
        rng = " and ".join(s for s in (lo_s, hi_s) if s)
        raise ValueError(
            f"{owner}.{name} must be a finite number{' ' + rng if rng else ''}, got {v!r}"
        )


def _choice(owner: str, name: str, v: Any, valid: tuple[str, ...]) -> None:
    if v not in valid:
        raise ValueError(f"{owner}.{name} must be one of {', '.join(valid)}, got {v!r}")


def resolve_tasks(tasks: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``"all"``, one task name, a comma-separated list or a sequence → a tuple of task names;
    raises ValueError naming the unknown ones and listing the valid names."""
    if isinstance(tasks, str):
        names = list(TASKS) if tasks == "all" else [t.strip() for t in tasks.split(",") if t]
    else:
        names = list(tasks)
    bad = [t for t in names if t not in TASKS]
    if not names or bad:
        raise ValueError(
            f"EnvConfig.tasks: unknown task(s) {bad or names!r}; valid: all, {', '.join(TASKS)}"
        )
    return tuple(names)


@dataclass
class EnvConfig:
    """Which batched environment collects experience, and how many slots."""

    kind: str = "auto"
    """``auto`` or ``vector``: both ``teleop_data.vec_env.G1TeleopVecEnv``, the batched env
    (``auto`` kept for saved configs)."""
    tasks: tuple[str, ...] = TASKS
    """Tasks of the slots: slot k runs ``tasks[k % len(tasks)]`` (``"all"`` = every task)."""
    num_envs: int = 16
    """Environment slots in all (split evenly over the rollout workers)."""
    randomization: bool = True
    """Domain randomisation as the batched env's ``RandomizationConfig`` default-on ranges."""
    force_full_n: float | None = 40.0
    """N: the palm force at curriculum level α = 1. Each hold draws a random direction of
    magnitude α × this (the evaluation's ``--force`` draw, so α = 0.75 is ``--force 30``);
    None: the per-axis α mode, each axis uniform in ±α·F_max (F_max = 94/40/31 N)."""
    physics_threads: int | None = None
    """Threads of each task's ``mujoco.batch`` (None: the process's cores ÷ the workers)."""

    def __post_init__(self) -> None:
        _choice("EnvConfig", "kind", self.kind, ENV_KINDS)
        if self.force_full_n is not None:
            _finite("EnvConfig", "force_full_n", self.force_full_n, lo=0.0, open_lo=True)
        if self.physics_threads is not None:
            _positive_int("EnvConfig", "physics_threads", self.physics_threads)
        self.tasks = resolve_tasks(self.tasks)
        _positive_int("EnvConfig", "num_envs", self.num_envs)
        if not isinstance(self.randomization, bool):
            raise ValueError(
                f"EnvConfig.randomization must be true or false, got {self.randomization!r}"
            )


@dataclass
class RolloutConfig:
    """How experience is collected per iteration."""

    steps_per_env: int = 128
    """Control ticks (50 Hz) per slot per iteration; an iteration has num_envs × this steps."""
    workers: int = 1
    """Rollout workers (processes or Ray actors); 1 runs in the learner's process."""
    backend: str = "process"
    """``process`` (multiprocessing, spawn) or ``ray`` (Ray actors; ``pip install .[ray]``)."""
    seed: int = 0
    """Base seed: slot k's first episode uses seed + k; action noise per iteration from it."""
    overlap_bc: bool = False
    """Step the frozen BC policy in a helper thread while the env steps (same values, tested;
    whether it is faster on a given machine is measured with ``python -m benchmarks.bench_ppo
    --overlap-bc``, docs/benchmarks.md)."""

    def __post_init__(self) -> None:
        _positive_int("RolloutConfig", "steps_per_env", self.steps_per_env, 2)
        _positive_int("RolloutConfig", "workers", self.workers)
        _choice("RolloutConfig", "backend", self.backend, BACKENDS)
        _positive_int("RolloutConfig", "seed", self.seed, 0)
        if not isinstance(self.overlap_bc, bool):
            raise ValueError(
                f"RolloutConfig.overlap_bc must be true or false, got {self.overlap_bc!r}"
            )


@dataclass
class ActorConfig:
    """The actor (the BC policy itself) and its optimiser."""

    std_q_rad: float | None = None
    """Initial exploration std of the joint targets, rad (converted to normalised units through
    the BC action scales). None (the default) picks by the BC policy's ``action_mode`` when the
    run starts, and the run's saved config holds the value picked
    (:data:`DEFAULT_STD_Q_RAD`): 0.02 rad for ``absolute`` targets, 0.005 rad for ``relative``
    and ``ik_residual`` ones (an IK-residual target's IK follows the executed, noisy command,
    as a relative target follows the measured joints). The relative policy does not undo
    per-tick target noise, which accumulates: with 0.02 rad its tracking error grew to 9–20 cm
    within 400 ticks at 0 N, with 0.005 rad to ~6 cm (docs/design.md § Fine-tuning)."""
    std_tau_nm: float = 0.5
    """Initial exploration std of the feed-forward torques, N·m."""
    lr: float = 2e-5
    """Initial actor learning rate (Adam); moved by the adaptive-KL schedule."""
    lr_min: float = 1e-6
    """Lower bound of the adaptive-KL learning rate."""
    lr_max: float = 3e-4
    """Upper bound of the adaptive-KL learning rate."""
    kl_target: float = 0.05
    """Target KL(old ‖ new) per iteration (nats, summed over the engaged action dims): lr ÷ 1.5
    above 2× target, × 1.5 below ½ target. Summed over up to 28 dims, 0.05 moves each mean by
    ~0.06 σ an iteration (σ = 0.005 rad: 0.3 mrad); 0.01 allowed less than half of that
    (docs/design.md § Fine-tuning)."""
    kl_stop: float = 0.15
    """Hard stop: the actor takes no more minibatch steps this iteration once KL exceeds it."""
    clip: float = 0.2
    """PPO ratio clip ε."""
    entropy_coef: float = 0.0
    """Entropy bonus weight (masked dimensions only)."""
    bc_pull: float = 0.01
    """Initial weight of the KL(π ‖ π_BC) pull towards the frozen BC policy. The KL is in units
    of σ², so a weight w holds the mean within ~1/w σ of BC against unit-scale advantages: 0.5
    held it within ~2 σ (0.01 rad), 0.01 within ~0.5 rad."""
    bc_pull_decay_frac: float | None = 0.5
    """The pull decays linearly to 0 by this fraction of the run's steps; None holds it at
    ``bc_pull`` for the whole run (an anchor against the updates' random walk)."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip of the actor's update."""
    init: str = "bc"
    """``bc``: start from the BC weights. ``scratch`` (the ablation): the same architecture with
    every layer re-initialised (seeded by ``rollout.seed``), keeping the BC normalisation and
    action scales; there is then no BC policy to imitate, so ``reward.imitation`` and
    ``bc_pull`` must be 0."""
    trainable: str = "all"
    """Which of the actor's weights PPO updates (the log-std always): ``all``; ``head`` (the
    MLP after the LSTM); ``last_layer`` (the head's output layer, 28 × (its width + 1)
    weights). The rest stay at their BC values, and the update's backward pass stops at the
    first trained layer (docs/design.md § Fine-tuning)."""

    def __post_init__(self) -> None:
        _choice("ActorConfig", "init", self.init, ACTOR_INITS)
        _choice("ActorConfig", "trainable", self.trainable, ACTOR_TRAINABLE)
        if self.init == "scratch" and self.trainable != "all":
            raise ValueError(
                f"ActorConfig.trainable must be 'all' with init='scratch' (re-initialised "
                f"layers that are never trained are noise), got {self.trainable!r}"
            )
        if self.std_q_rad is not None:
            _finite("ActorConfig", "std_q_rad", self.std_q_rad, 0.0, open_lo=True)
        for n in ("std_tau_nm", "lr_min", "lr_max", "kl_target", "kl_stop"):
            _finite("ActorConfig", n, getattr(self, n), 0.0, open_lo=True)
        _finite("ActorConfig", "lr", self.lr, 0.0)
        if not self.lr_min <= self.lr_max:
            raise ValueError(f"ActorConfig.lr_min ({self.lr_min}) must be ≤ lr_max ({self.lr_max})")
        if self.lr > 0 and not self.lr_min <= self.lr <= self.lr_max:
            raise ValueError(
                f"ActorConfig.lr must be 0 (frozen actor: the BC control run) or in "
                f"[lr_min, lr_max] = [{self.lr_min}, {self.lr_max}], got {self.lr}"
            )
        if self.kl_stop <= self.kl_target:
            raise ValueError(
                f"ActorConfig.kl_stop ({self.kl_stop}) must exceed kl_target ({self.kl_target})"
            )
        _finite("ActorConfig", "clip", self.clip, 0.0, 1.0, open_lo=True)
        for n in ("entropy_coef", "bc_pull", "max_grad_norm"):
            _finite("ActorConfig", n, getattr(self, n), 0.0)
        if self.bc_pull_decay_frac is not None:
            _finite(
                "ActorConfig", "bc_pull_decay_frac", self.bc_pull_decay_frac, 0.0, 1.0, open_lo=True
            )


@dataclass
class CriticConfig:
    """The asymmetric critic (own MLP over actor obs + privileged values) and its warm-up."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the value MLP (ELU, LayerNorm after the first)."""
    lr: float = 1e-3
    """Critic learning rate (Adam)."""
    warmup_explained_variance: float = 0.5
    """The actor stays frozen until the critic's explained variance reaches this."""
    warmup_max_iterations: int = 50
    """…or for at most this many iterations (0: no warm-up)."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip of the critic's update."""
    privileged: bool = True
    """The asymmetric critic: it reads the privileged values (wrench, true palm poses,
    dynamics, α, environment state, time left) beside the actor's observation. False (the
    ablation): the same network with those inputs zeroed, so it sees what the actor sees."""

    def __post_init__(self) -> None:
        if not isinstance(self.privileged, bool):
            raise ValueError(
                f"CriticConfig.privileged must be true or false, got {self.privileged!r}"
            )
        self.hidden = tuple(self.hidden)
        if not self.hidden or any(not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(
                f"CriticConfig.hidden must be a non-empty list of sizes ≥ 1, got {self.hidden!r}"
            )
        _finite("CriticConfig", "lr", self.lr, 0.0, open_lo=True)
        _finite("CriticConfig", "warmup_explained_variance", self.warmup_explained_variance, hi=1.0)
        _positive_int("CriticConfig", "warmup_max_iterations", self.warmup_max_iterations, 0)
        _finite("CriticConfig", "max_grad_norm", self.max_grad_norm, 0.0)


@dataclass
class PPOConfig:
    """Returns, advantages and the update's schedule."""

    gamma: float = 0.99
    """Discount per 50 Hz tick (0.99: a horizon of ~2 s)."""
    lam: float = 0.95
    """GAE λ."""
    epochs: int = 2
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches per epoch (of sequences)."""
    sequence_length: int = 32
    """Longest training sequence (ticks): rollouts split at episode ends and every this many
    ticks; the actor's carry is stored at each piece's start."""
    normalize_advantages: bool = True
    """Standardise advantages per minibatch (over valid, engaged steps)."""

    def __post_init__(self) -> None:
        _finite("PPOConfig", "gamma", self.gamma, 0.0, 1.0)
        _finite("PPOConfig", "lam", self.lam, 0.0, 1.0)
        _positive_int("PPOConfig", "epochs", self.epochs)
        _positive_int("PPOConfig", "minibatches", self.minibatches)
        _positive_int("PPOConfig", "sequence_length", self.sequence_length, 2)


@dataclass
class RewardConfig:
    """Weights of the reward terms (see :mod:`finetune.rewards`; each term is ≤ 0 except
    success, so every weight is ≥ 0)."""

    tracking_position: float = 20.0
    """Per m of mean palm position error of the engaged hands."""
    tracking_orientation: float = 2.0
    """Per rad of mean palm orientation error of the engaged hands."""
    joint_acceleration: float = 1e-4
    """Per (rad/s²)² of mean squared true joint acceleration (the BC policy's rollouts: ~2,800
    without exploration noise, ~3,100–4,000 with 0.01–0.02 rad of it, so ~0.3 of reward a tick,
    about the tracking term's 20 × 1–2 cm; docs/design.md § Fine-tuning)."""
    joint_jerk: float = 1e-8
    """Per (rad/s³)² of mean squared true joint jerk."""
    torque: float = 0.1
    """Per unit of mean squared motor torque ÷ torque limit."""
    imitation: float = 0.05
    """Per unit of mean squared distance (normalised action units) to the frozen BC action."""
    success: float = 10.0
    """Once, at the tick the task's success condition is first met."""

    def __post_init__(self) -> None:
        for f in fields(self):
            _finite("RewardConfig", f.name, getattr(self, f.name), 0.0)


@dataclass
class CurriculumConfig:
    """Per-episode force level α ∈ [0, 1] (``forces.py`` α mode) for each slot."""

    zero_stage_frac: float = 0.05
    """α = 0 for this first fraction of the run's steps."""
    alpha_start: float = 0.1
    """Every slot's level when the zero stage ends."""
    step_up: float = 0.05
    """Level increase after an episode with tracking error below ``error_up_m``."""
    step_down: float = 0.05
    """Level decrease after an episode with tracking error above ``error_down_m``."""
    error_up_m: float = 0.03
    """Mean engaged palm position error (m) under which the level goes up."""
    error_down_m: float = 0.06
    """Mean engaged palm position error (m) over which the level goes down."""
    floor_full_frac: float = 2.0 / 3.0
    """The level's floor grows linearly from 0 (end of the zero stage) to ``floor_max`` at this
    fraction."""
    floor_max: float = 1.0
    """The floor's final level. Below 1, the last part of a run keeps some episodes under the
    full force; 0 turns the floor off, e.g. for a fixed-α run (``alpha_start`` = α,
    ``step_up`` = ``step_down`` = 0, ``zero_stage_frac`` = 0)."""

    def __post_init__(self) -> None:
        _finite("CurriculumConfig", "floor_max", self.floor_max, 0.0, 1.0)
        _finite("CurriculumConfig", "zero_stage_frac", self.zero_stage_frac, 0.0, 1.0)
        for n in ("alpha_start", "step_up", "step_down"):
            _finite("CurriculumConfig", n, getattr(self, n), 0.0, 1.0)
        for n in ("error_up_m", "error_down_m"):
            _finite("CurriculumConfig", n, getattr(self, n), 0.0, open_lo=True)
        if self.error_up_m > self.error_down_m:
            raise ValueError(
                f"CurriculumConfig.error_up_m ({self.error_up_m}) must be ≤ "
                f"error_down_m ({self.error_down_m})"
            )
        _finite("CurriculumConfig", "floor_full_frac", self.floor_full_frac, 0.0, 1.0, open_lo=True)
        if self.floor_full_frac <= self.zero_stage_frac:
            raise ValueError(
                f"CurriculumConfig.floor_full_frac ({self.floor_full_frac}) must "
                f"exceed zero_stage_frac ({self.zero_stage_frac})"
            )


@dataclass
class FinetuneConfig:
    """A whole run: the BC policy, the length, the output, and every part's settings."""

    policy: str = ""
    """The BC ``teleop_lstm`` ``pretrained_model`` folder to fine-tune."""
    steps: int = 100_000
    """Environment steps (ticks over all slots) to train for."""
    out: str = ""
    """Output folder: checkpoints/<step>/pretrained_model (+ last), train_log.jsonl."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (the last iteration always writes one)."""
    torch_threads: int | None = 1
    """torch threads of each rollout worker (its policy steps) and of the learner outside its
    update; None: the cores this process may use ÷ the workers, resolved when the run starts and
    saved. The default 1 holds up on a shared machine: on the 2-core VM one thread (with the
    update's) ran as fast as the cores when the machine was quiet, and 2.4× faster beside one
    CPU-bound process (docs/benchmarks.md, *Throughput beside a CPU-bound competitor*)."""
    update_threads: int | None = 1
    """torch threads of the learner's update (critic values, GAE inputs, the PPO epochs);
    None: the cores this process may use, resolved when the run starts and saved. On the quiet
    2-core VM 2 threads made the update itself 1.6× faster (docs/design.md, *Session 7*), but
    the update is a few % of an iteration; beside a CPU-bound process a thread waiting for a
    busy core made the same update ~18× slower, hence the default 1."""
    env: EnvConfig = field(default_factory=EnvConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.policy, str) or not self.policy:
            raise ValueError(
                "FinetuneConfig.policy must name a teleop_lstm pretrained_model "
                f"folder, got {self.policy!r}"
            )
        if not isinstance(self.out, str) or not self.out:
            raise ValueError(f"FinetuneConfig.out must name an output folder, got {self.out!r}")
        _positive_int("FinetuneConfig", "steps", self.steps)
        _positive_int("FinetuneConfig", "checkpoint_every", self.checkpoint_every)
        for name in ("torch_threads", "update_threads"):
            if getattr(self, name) is not None:
                _positive_int("FinetuneConfig", name, getattr(self, name))
        if self.env.num_envs % self.rollout.workers:
            raise ValueError(
                f"EnvConfig.num_envs ({self.env.num_envs}) must be a multiple of "
                f"RolloutConfig.workers ({self.rollout.workers})"
            )
        if self.actor.init == "scratch" and (self.reward.imitation > 0 or self.actor.bc_pull > 0):
            raise ValueError(
                "ActorConfig.init 'scratch' has no BC policy to imitate: set "
                f"reward.imitation (now {self.reward.imitation}) and actor.bc_pull (now "
                f"{self.actor.bc_pull}) to 0"
            )

    @property
    def steps_per_iteration(self) -> int:
        """Environment steps collected per iteration (all slots)."""
        return self.env.num_envs * self.rollout.steps_per_env

    @property
    def iterations(self) -> int:
        """Iterations of the run (the last may overshoot ``steps`` by < one iteration)."""
        return -(-self.steps // self.steps_per_iteration)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FinetuneConfig:
        """The inverse of :meth:`to_dict`; unknown keys are refused with their names."""
        sections = {
            "env": EnvConfig,
            "rollout": RolloutConfig,
            "actor": ActorConfig,
            "critic": CriticConfig,
            "ppo": PPOConfig,
            "reward": RewardConfig,
            "curriculum": CurriculumConfig,
        }
        top = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - top)
        if unknown:
            raise ValueError(f"FinetuneConfig: unknown keys {unknown}; valid: {sorted(top)}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k in sections:
                sec = sections[k]
                names = {f.name for f in fields(sec)}
                bad = sorted(set(v) - names)
                if bad:
                    raise ValueError(f"{sec.__name__}: unknown keys {bad}; valid: {sorted(names)}")
                kw[k] = sec(**v)
            else:
                kw[k] = v
        return cls(**kw)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> FinetuneConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))
