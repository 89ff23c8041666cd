"""finetune-ppo: PPO fine-tuning of a BC ``teleop_lstm`` policy under a force curriculum.

    finetune-ppo --policy outputs/bc/checkpoints/last/pretrained_model --tasks all \\
        --steps 1000000 --out outputs/ppo
    finetune-ppo --resume outputs/ppo                 # continue after a stop or a kill
    finetune-ppo ... --set actor.lr=0 --set ppo.epochs=3   # any config field (JSON value)

Writes ``OUT/checkpoints/<step>/pretrained_model`` (+ ``last``): ``evaluate --controller
policy:OUT/checkpoints/last/pretrained_model`` and ``lerobot-train --policy.path=…`` read them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from finetune.config import BACKENDS, ENV_KINDS, FinetuneConfig

FLAG_FIELDS: dict[str, str] = {
    "tasks": "env.tasks",
    "env": "env.kind",
    "num_envs": "env.num_envs",
    "workers": "rollout.workers",
    "backend": "rollout.backend",
    "steps_per_env": "rollout.steps_per_env",
    "seed": "rollout.seed",
    "epochs": "ppo.epochs",
    "minibatches": "ppo.minibatches",
    "sequence_length": "ppo.sequence_length",
    "actor_lr": "actor.lr",
    "critic_lr": "critic.lr",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="finetune-ppo",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Every field of finetune/config.py can be set with --set SECTION.FIELD=VALUE "
        "(VALUE as JSON, e.g. --set reward.torque=0.2 --set critic.hidden=[512,256]).",
    )
    p.add_argument("--policy", help="BC teleop_lstm pretrained_model folder to fine-tune")
    p.add_argument("--out", help="output folder (checkpoints, train_log.jsonl)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from checkpoints/last")
    p.add_argument("--steps", type=int, help="environment steps in all (default 100000)")
    p.add_argument("--tasks", help="all, or a comma-separated list of tasks (default all)")
    p.add_argument(
        "--env",
        choices=ENV_KINDS,
        help="auto: the batched env if importable, else the stand-in (default auto)",
    )
    p.add_argument("--num-envs", type=int, help="environment slots in all (default 16)")
    p.add_argument("--workers", type=int, help="rollout workers (default 1: in-process)")
    p.add_argument("--backend", choices=BACKENDS, help="rollout workers' backend")
    p.add_argument("--steps-per-env", type=int, help="ticks per slot per iteration")
    p.add_argument("--seed", type=int, help="base seed")
    p.add_argument("--epochs", type=int, help="PPO epochs per iteration")
    p.add_argument("--minibatches", type=int, help="minibatches per epoch")
    p.add_argument("--sequence-length", type=int, help="longest training sequence (ticks)")
    p.add_argument("--actor-lr", type=float, help="actor learning rate (0: frozen actor)")
    p.add_argument("--critic-lr", type=float, help="critic learning rate")
    p.add_argument("--checkpoint-every", type=int, help="iterations between checkpoints")
    p.add_argument(
        "--update-threads",
        type=int,
        help="torch threads of the PPO update (default: the cores this process may use; "
        "set 1 on a machine shared with other CPU-bound work)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="set any config field",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--verbose",
        action="store_true",
        help="keep the safety layer's per-tick warnings (held ticks)",
    )
    return p


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = d
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict):
            raise ValueError(
                f"--set {dotted}: no config section {p!r}; sections: "
                f"{', '.join(k for k, v in d.items() if isinstance(v, dict))}"
            )
        node = node[p]
    if parts[-1] not in node:
        raise ValueError(f"--set {dotted}: no field {parts[-1]!r}; valid: {', '.join(node)}")
    node[parts[-1]] = value


def config_from_args(args: argparse.Namespace) -> tuple[FinetuneConfig, bool]:
    """The run's config (from the resumed run's, or the defaults) with the flags applied."""
    if args.resume:
        from finetune.checkpoint import last_checkpoint

        base = json.loads((last_checkpoint(args.resume) / "finetune_config.json").read_text())
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ValueError(
                "--resume DIR continues DIR itself: leave --out out, or give the same folder"
            )
        base["out"] = args.resume
    else:
        if not args.policy or not args.out:
            raise ValueError("finetune-ppo needs --policy PATH and --out DIR (or --resume DIR)")
        base = FinetuneConfig(policy=args.policy, out=args.out).to_dict()
    for flag in ("policy", "out", "steps", "checkpoint_every", "update_threads"):
        v = getattr(args, flag)
        if v is not None and not (args.resume and flag in ("policy", "out")):
            base[flag] = v
    for flag, dotted in FLAG_FIELDS.items():
        v = getattr(args, flag)
        if v is not None:
            _set(base, dotted, v)
    for item in args.set:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a bare string
        _set(base, key, value)
    return FinetuneConfig.from_dict(base), bool(args.resume)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg, resume = config_from_args(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"finetune-ppo: {e}", file=sys.stderr)
        return 2
    from finetune.train import train

    try:
        last = train(cfg, resume=resume, quiet=args.quiet, verbose=args.verbose)
    except (ValueError, FileNotFoundError, FileExistsError, ImportError) as e:
        print(f"finetune-ppo: {e}", file=sys.stderr)
        return 2
    print(f"last checkpoint: {last / 'pretrained_model'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
