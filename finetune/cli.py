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
from collections.abc import Callable
from pathlib import Path
from typing import Any

from finetune.config import BACKENDS, ENV_KINDS, FinetuneConfig
from teleop_data.cli.signals import Interrupted, stop_on_signals

TOP_FLAGS: tuple[str, ...] = ("policy", "out", "steps", "checkpoint_every", "update_threads")
"""Flags that set the FinetuneConfig field of their own name."""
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
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out (its checkpoints, reference, log) with a new one",
    )
    p.add_argument("--steps", type=int, help="environment steps in all (default 100000)")
    p.add_argument("--tasks", help="all, or a comma-separated list of tasks (default all)")
    p.add_argument(
        "--env",
        choices=ENV_KINDS,
        help="auto or vector: the batched env (default auto)",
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
    cfg, start = resolve_args(args, say=lambda _m: None)
    return cfg, start is not None


def resolve_args(
    args: argparse.Namespace, say: Callable[[str], None]
) -> tuple[FinetuneConfig, Path | None]:
    """(the run's config, the checkpoint a resume continues from or None), every input file
    checked; ValueError (FileProblem) or FileNotFoundError with a one-line message."""
    start = None
    if args.resume:
        from finetune.checkpoint import resume_point
        from teleop_data.fileio import read_json

        if args.overwrite:
            raise ValueError(
                "--overwrite starts a run afresh: give --policy and --out, not --resume"
            )
        start = resume_point(args.resume, say)
        base = read_json(start / "finetune_config.json", "use an earlier checkpoint")
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ValueError(
                "--resume DIR continues DIR itself: leave --out out, or give the same folder"
            )
        base["out"] = args.resume
    else:
        if not args.policy or not args.out:
            raise ValueError("finetune-ppo needs --policy PATH and --out DIR (or --resume DIR)")
        base = FinetuneConfig(policy=args.policy, out=args.out).to_dict()
    fields = {**{f: f for f in TOP_FLAGS}, **FLAG_FIELDS}
    flagged = {  # config field → the flag that set it
        dotted: flag
        for flag, dotted in fields.items()
        if getattr(args, flag) is not None and not (args.resume and flag in ("policy", "out"))
    }
    for dotted, flag in flagged.items():
        _set(base, dotted, getattr(args, flag))
    for item in args.set:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE")
        if key in flagged:  # --set used to win silently (an lr-0 control that trained)
            flag = "--" + flagged[key].replace("_", "-")
            raise ValueError(f"{key} is given twice, by {flag} and by --set {item}: give it once")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a bare string
        _set(base, key, value)
    cfg = FinetuneConfig.from_dict(base)
    if start is not None:
        _check_steps_left(cfg, start, args.steps)
    return cfg, start


class NothingToDo(Exception):
    """A resumed run that has already done its steps (exit 0, said in one line)."""


def _check_steps_left(cfg: FinetuneConfig, start: Path, steps_flag: int | None) -> None:
    """ValueError when ``--steps`` is below the steps the run has done; NothingToDo when it
    has no iteration left."""
    from teleop_data.fileio import read_json

    state = read_json(start / "train_state.json", "use an earlier checkpoint")
    done, it = int(state["steps"]), int(state["iteration"])
    if steps_flag is not None and steps_flag < done:
        raise ValueError(
            f"--steps {steps_flag} is below the {done} steps {cfg.out} has done already "
            f"(checkpoint {start.name}): give --steps above {done} to train on"
        )
    if it >= cfg.iterations:
        raise NothingToDo(
            f"{cfg.out} has done its {done} steps (checkpoint {start.name}): nothing to do; "
            f"give --steps above {done} to train on"
        )


def _kept(out: str) -> str:
    """What a stopped run left in ``out``, and how to go on (one line's end)."""
    from finetune.checkpoint import checkpoints_dir

    link = checkpoints_dir(out) / "last"
    if not link.exists():
        return f"no checkpoint was written yet in {out}; start it again with the same command"
    return (
        f"kept checkpoint {link.resolve().name} in {out}; continue with finetune-ppo --resume {out}"
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def say(message: str) -> None:
        print(f"finetune-ppo: {message}", file=sys.stderr)

    try:
        with stop_on_signals():
            return _run(args, say)
    except Interrupted as e:
        out = args.resume or args.out
        say(f"stopped by {e.signal_name}; {_kept(out)}")
        return e.exit_code


def _run(args: argparse.Namespace, say: Callable[[str], None]) -> int:
    try:
        cfg, start = resolve_args(args, say)
    except NothingToDo as e:
        say(str(e))
        return 0
    except (ValueError, FileNotFoundError) as e:
        say(str(e))
        return 2
    from finetune.train import train
    from teleop_data.robot import RobotModelError

    try:
        last = train(
            cfg,
            resume=start is not None,
            quiet=args.quiet,
            verbose=args.verbose,
            start=start,
            overwrite=args.overwrite,
        )
    except (ValueError, FileNotFoundError, FileExistsError, ImportError) as e:
        say(str(e))
        return 2
    except RobotModelError as e:
        say(str(e))
        return 1
    except OSError as e:  # a checkpoint that could not be written (a full disk)
        say(f"cannot write into {cfg.out} ({e.strerror or e}); {_kept(cfg.out)}")
        return 1
    print(f"last checkpoint: {last / 'pretrained_model'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
