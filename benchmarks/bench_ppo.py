"""Throughput of fine-tuning: end-to-end env steps/s (rollout + update) and what the update's
epochs, minibatches and sequence length cost.

    uv run python -m benchmarks.bench_ppo --sizes default small --num-envs 16 --steps-per-env 64 \\
        --iterations 3

Policies are untrained ``teleop_lstm`` folders of the default and the small size (random
weights, plausible statistics) written to a temporary folder; the env is the one ``--env``
picks (``auto`` and ``vector``: the batched env). Reports medians over the iterations after the
first (warm-up), as a Markdown table on stdout and JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from finetune.config import (
    ENV_KINDS,
    ActorConfig,
    EnvConfig,
    FinetuneConfig,
    PPOConfig,
    RolloutConfig,
)
from finetune.envs import resolve_env_kind

SIZES: dict[str, dict[str, Any]] = {
    "default": {},
    "small": {"trunk_dims": [256, 128], "lstm_hidden": 256},
}


def make_policy(folder: Path, size: str) -> Path:
    """An untrained teleop_lstm pretrained_model of ``size`` with plausible statistics."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    inputs, outputs = contract_policy_features()
    cfg = TeleopLSTMConfig(
        device="cpu", input_features=inputs, output_features=outputs, **SIZES[size]
    )
    f = np.float32
    stats = {
        "observation.state": {
            "mean": np.zeros(28, f),
            "std": np.r_[np.full(14, 0.3), np.full(14, 0.5)].astype(f),
        },
        "action": {
            "mean": np.zeros(28, f),
            "std": np.r_[np.full(14, 0.25), np.full(14, 2.0)].astype(f),
        },
    }
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    policy = TeleopLSTMPolicy(cfg)
    for x in (policy, pre, post):
        x.save_pretrained(folder)
    return folder


def end_to_end(
    policy: Path,
    size: str,
    args: argparse.Namespace,
    torch_threads: int | None = None,
    update_threads: int | None = None,
) -> dict[str, Any]:
    """Iterations of the real learner loop (critic warm-up off: actor and critic update);
    ``torch_threads`` / ``update_threads``: those of :class:`FinetuneConfig` (None: its
    defaults)."""
    from finetune.rollout import config_worker_specs, make_backend
    from finetune.train import Learner, run_iteration

    cfg = FinetuneConfig(
        policy=str(policy),
        out=str(policy.parent / "run"),
        steps=10**9,
        env=EnvConfig(kind=args.env, num_envs=args.num_envs, randomization=True),
        rollout=RolloutConfig(steps_per_env=args.steps_per_env, overlap_bc=args.overlap_bc),
        ppo=PPOConfig(
            epochs=args.epochs, minibatches=args.minibatches, sequence_length=args.sequence_length
        ),
        update_threads=update_threads,
        torch_threads=torch_threads,
    )
    cfg.critic.warmup_max_iterations = 0
    learner = Learner(cfg, policy)  # resolves the thread counts
    torch.set_num_threads(cfg.torch_threads)
    learner.warmup_done = True
    backend = make_backend(
        "process",
        config_worker_specs(cfg, str(policy), 1, torch_threads=cfg.torch_threads),
    )
    recs = []
    try:
        for i in range(args.iterations):
            recs.append(run_iteration(learner, backend, first=i == 0))
        split = rollout_split(backend.workers[0], args.steps_per_env)
    finally:
        backend.close()
    keep = recs[1:] or recs
    med = {
        k: statistics.median(r[k] for r in keep)
        for k in ("rollout_s", "update_s", "steps_per_s", "rollout_steps_per_s")
    }
    n = cfg.steps_per_iteration
    return {
        "size": size,
        "torch_threads": cfg.torch_threads,
        "update_threads": cfg.update_threads,
        "parameters": sum(p.numel() for p in learner.actor.parameters()),
        "steps_per_iteration": n,
        **med,
        **split,
        "update_frames_per_s": n * args.epochs / med["update_s"],
    }


def threads_arg(text: str) -> tuple[int | None, int | None]:
    """``T/U`` (two positive integers) or ``auto`` → (torch_threads, update_threads)."""
    if text == "auto":
        return None, None
    t, sep, u = text.partition("/")
    if sep and t.isdigit() and u.isdigit() and int(t) > 0 and int(u) > 0:
        return int(t), int(u)
    raise argparse.ArgumentTypeError(
        f"--threads takes T/U (torch and update threads, positive integers, e.g. 1/2) or "
        f"auto, got {text!r}"
    )


def rollout_split(worker: Any, ticks: int) -> dict[str, float]:
    """The rollout's two halves measured apart on the same worker: the batched env stepped
    with the held pose (env steps/s), and the actor's plus the frozen BC's one-frame step at
    the batch of the env's slots (policy steps/s, both networks)."""
    from finetune.actor_critic import start_carry

    env = worker.env
    obs, info = env.reset(seed=123)
    n = len(info["q"])
    act = np.concatenate([info["q"], np.zeros((n, 14))], 1)
    t0 = time.perf_counter()
    for _ in range(ticks):
        env.step(act)
    env_s = time.perf_counter() - t0
    vr, st, obs_task, hand, *extra = worker._inputs(obs)
    carry = bc_carry = start_carry(worker.actor.policy, vr, st)
    t0 = time.perf_counter()
    for _ in range(ticks):
        task = worker.actor.context(obs_task, vr, hand, *extra)
        _, carry = worker.actor.step(vr, st, task, carry)
        if worker.bc is not None:
            bc_task = worker.bc.context(obs_task, vr, hand, *extra)
            _, bc_carry = worker.bc.step(vr, st, bc_task, bc_carry)
    pol_s = time.perf_counter() - t0
    return {
        "env_only_steps_per_s": n * ticks / env_s,
        "policy_only_steps_per_s": n * ticks / pol_s,
    }


def update_grid(policy: Path, args: argparse.Namespace) -> list[dict[str, Any]]:
    """The update alone on one collected rollout, per (epochs, minibatches, sequence length):
    wall time, frames/s through the network, and how far it moved the actor (approx-KL) and
    the critic (explained variance after the update on the same batch)."""
    from finetune.algorithms.ppo import PPO, explained_variance
    from finetune.rollout import LocalBackend, RolloutRequest, config_worker_specs
    from finetune.storage.rollout_storage import build_sequences
    from finetune.train import Learner

    torch.set_num_threads(1)  # the grid's setting (docs/benchmarks.md)
    rows = []
    for seq in args.grid_sequence_lengths:
        cfg = FinetuneConfig(
            policy=str(policy),
            out=str(policy.parent / "run"),
            steps=10**9,
            env=EnvConfig(kind=args.env, num_envs=args.num_envs),
            rollout=RolloutConfig(steps_per_env=args.steps_per_env, overlap_bc=args.overlap_bc),
            ppo=PPOConfig(sequence_length=seq),
        )
        learner = Learner(cfg, policy)
        backend = LocalBackend(config_worker_specs(cfg, str(policy), 1))
        traj = backend.collect(
            RolloutRequest(
                learner.actor_weights(), np.zeros(args.num_envs), 0.5, noise_seed=0, reset_seed=0
            )
        )
        backend.close()
        v, adv, ret = learner.advantages(traj)
        batch = build_sequences(traj, learner.actor.policy, adv, ret, v)
        actor0 = {k: t.clone() for k, t in learner.actor.policy.state_dict().items()}
        critic0 = {k: t.clone() for k, t in learner.critic.state_dict().items()}
        for epochs in args.grid_epochs:
            for mbs in args.grid_minibatches:
                learner.actor.policy.load_state_dict(actor0)
                learner.critic.load_state_dict(critic0)
                ppo_cfg = PPOConfig(epochs=epochs, minibatches=mbs, sequence_length=seq)
                # fixed actor lr and no KL stop: every configuration does all its steps
                fixed = ActorConfig(
                    lr=cfg.actor.lr, lr_min=cfg.actor.lr, lr_max=cfg.actor.lr, kl_stop=1e9
                )
                ppo = PPO(learner.actor, learner.critic, ppo_cfg, fixed, cfg.critic)
                t0 = time.perf_counter()
                st = ppo.update(batch, True, 0.0, torch.Generator().manual_seed(0))
                dt = time.perf_counter() - t0
                with torch.no_grad():
                    v_after = learner.critic(torch.from_numpy(traj.critic_obs)).double().numpy()
                    moved = kl_moved(learner, batch, actor0["log_std"])
                rows.append(
                    {
                        "sequence_length": seq,
                        "epochs": epochs,
                        "minibatches": mbs,
                        "update_s": dt,
                        "frames_per_s": traj.reward.size * epochs / dt,
                        "approx_kl": st.approx_kl,
                        "kl": st.kl,
                        "kl_moved": moved,
                        "ev_after": explained_variance(v_after.ravel(), ret.ravel()),
                        "sequences": int(batch.valid.shape[0]),
                        "padding": 1.0 - float(batch.valid.float().mean()),
                    }
                )
    return rows


def kl_moved(learner: Any, batch: Any, old_log_std: torch.Tensor) -> float:
    """KL(π_before ‖ π_after) per engaged tick over the whole batch: how far an update moved
    the actor (one sequence_mean call with the updated weights)."""
    from finetune.actor_critic import gaussian_kl

    a = learner.actor
    mean = a.sequence_mean(batch.vr, batch.state, batch.task, batch.prev_action, batch.carry)
    w = (batch.valid & (batch.mask.sum(-1) > 0)).float()
    kl = gaussian_kl(batch.old_mean, old_log_std, mean, a.policy.log_std, batch.mask)
    return float((kl * w).sum() / w.sum().clamp_min(1.0))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_ppo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--sizes", nargs="+", default=["default", "small"], choices=list(SIZES))
    p.add_argument("--env", default="auto", choices=list(ENV_KINDS))
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps-per-env", type=int, default=64)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--epochs", type=int, default=PPOConfig.epochs)
    p.add_argument("--minibatches", type=int, default=PPOConfig.minibatches)
    p.add_argument("--sequence-length", type=int, default=PPOConfig.sequence_length)
    p.add_argument("--grid-size", default="default", choices=list(SIZES))
    p.add_argument("--grid-epochs", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--grid-minibatches", type=int, nargs="+", default=[2, 8])
    p.add_argument("--grid-sequence-lengths", type=int, nargs="+", default=[16, 64])
    p.add_argument("--no-grid", action="store_true")
    p.add_argument(
        "--overlap-bc", action="store_true", help="RolloutConfig.overlap_bc in the end-to-end run"
    )
    p.add_argument(
        "--threads",
        type=threads_arg,
        nargs="+",
        default=[(None, None)],
        metavar="T/U|auto",
        help="FinetuneConfig.torch_threads / update_threads of the end-to-end run, e.g. 1/1; "
        "auto: the cores available (None); several: one run each, in turn, "
        "per size (default auto)",
    )
    p.add_argument("--json", type=Path, help="also write the results here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # the policies' set-up; each run sets its own counts
    env = resolve_env_kind(args.env)
    out: dict[str, Any] = {"env": env, "end_to_end": [], "grid": []}
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            pol = make_policy(Path(tmp) / size / "pretrained_model", size)
            for threads in args.threads:
                out["end_to_end"].append(end_to_end(pol, size, args, *threads))
                print(json.dumps(out["end_to_end"][-1]), flush=True)
        if not args.no_grid:
            pol = Path(tmp) / args.grid_size / "pretrained_model"
            if not pol.is_dir():
                make_policy(pol, args.grid_size)
            out["grid"] = update_grid(pol, args)
    print(f"\nenv: {env}, {args.num_envs} slots × {args.steps_per_env} ticks per iteration\n")
    print(
        "| size | torch / update threads | parameters | steps/iteration | rollout s | update s "
        "| end-to-end steps/s | rollout steps/s | env-only steps/s | actor+BC-only steps/s "
        "| update frames/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in out["end_to_end"]:
        print(
            f"| {r['size']} | {r['torch_threads']} / {r['update_threads']} | "
            f"{r['parameters']:,} | "
            f"{r['steps_per_iteration']} | "
            f"{r['rollout_s']:.2f} | {r['update_s']:.2f} | {r['steps_per_s']:.0f} | "
            f"{r['rollout_steps_per_s']:.0f} | {r['env_only_steps_per_s']:.0f} | "
            f"{r['policy_only_steps_per_s']:.0f} | {r['update_frames_per_s']:.0f} |"
        )
    if out["grid"]:
        print(
            "\n| sequence length | epochs | minibatches | update s | frames/s | KL moved "
            "| critic EV after | padding |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for r in out["grid"]:
            print(
                f"| {r['sequence_length']} | {r['epochs']} | {r['minibatches']} | "
                f"{r['update_s']:.2f} | {r['frames_per_s']:.0f} | {r['kl_moved']:.2e} | "
                f"{r['ev_after']:.2f} | {r['padding']:.0%} |"
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
