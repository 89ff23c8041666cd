"""Learning curves of a fine-tuning run to PNG, from its ``train_log.jsonl``.

    uv run python -m reporting.ppo_curves outputs/ppo        # → outputs/ppo/learning_curves.png
    uv run python -m reporting.ppo_curves outputs/ppo/train_log.jsonl --out curves.png
    uv run python -m reporting.ppo_curves A=outputs/ppo_a B=outputs/ppo_b --out compare.png

Panels over environment steps: reward (total and each weighted term), tracking error (mm) and
success rate, the curriculum's α (mean and 10–90 % band), KL / approx-KL / clip fraction, the
critic's explained variance, and throughput (steps/s with rollout and update time). With
several runs (``LABEL=PATH`` or PATH, labelled by its folder), one line per run on four panels:
total reward, tracking error, success rate and mean α, each smoothed over ``--smooth``
iterations.
The reward terms are the log's own ``reward_weighted/<term>`` keys, in the order the run wrote
them (``finetune`` writes its ``rewards.TERMS`` in order), so this reads the log alone and
imports nothing from ``finetune``. Uses matplotlib (a dependency of the project), headless.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from reporting.figures import _pyplot

WEIGHTED = "reward_weighted/"
"""Key prefix of a reward term's weighted mean in a log record."""


def read_log(path: Path) -> list[dict[str, Any]]:
    """The log's records (lines cut by a kill are skipped)."""
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    if not out:
        raise ValueError(f"{path}: no log records")
    return out


def _col(recs: list[dict[str, Any]], key: str, scale: float = 1.0) -> list[float]:
    nan = float("nan")
    return [nan if r.get(key) is None else float(r[key]) * scale for r in recs]


def reward_terms(recs: list[dict[str, Any]]) -> list[str]:
    """The reward terms the log records hold (``reward_weighted/<term>`` keys), in the order
    they first appear."""
    seen: dict[str, None] = {}
    for r in recs:
        for key in r:
            if key.startswith(WEIGHTED):
                seen.setdefault(key.removeprefix(WEIGHTED), None)
    return list(seen)


def plot(recs: list[dict[str, Any]], out: Path) -> Path:
    """Draw the panels of :data:`__doc__` to ``out`` (PNG)."""
    plt = _pyplot()
    x = [r["steps"] for r in recs]
    fig, ax = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    a = ax[0, 0]
    a.plot(x, _col(recs, "reward_mean"), "k", lw=2, label="total")
    for k in reward_terms(recs):
        a.plot(x, _col(recs, f"{WEIGHTED}{k}"), lw=1, label=k)
    a.set_ylabel("reward per tick")
    a.legend(fontsize=7)
    a = ax[0, 1]
    a.plot(x, _col(recs, "tracking_position_m", 1000.0), label="position (mm)")
    a.set_ylabel("tracking error (mm)")
    b = a.twinx()
    b.plot(x, _col(recs, "success_rate"), "g.", label="success rate")
    b.set_ylabel("success rate", color="g")
    b.set_ylim(-0.05, 1.05)
    a = ax[1, 0]
    a.plot(x, [r["alpha"]["mean"] for r in recs], label="α mean")
    a.fill_between(
        x,
        [r["alpha"]["p10"] for r in recs],
        [r["alpha"]["p90"] for r in recs],
        alpha=0.3,
        label="α 10–90 %",
    )
    a.set_ylabel("force level α")
    a.set_ylim(-0.05, 1.05)
    a.legend(fontsize=7)
    a = ax[1, 1]
    for k in ("kl", "approx_kl", "clip_fraction"):
        a.plot(x, _col(recs, k), label=k)
    a.set_yscale("symlog", linthresh=1e-4)
    a.legend(fontsize=7)
    a = ax[2, 0]
    a.plot(x, _col(recs, "explained_variance"))
    a.axhline(0.5, color="gray", ls=":")
    a.set_ylabel("explained variance")
    a.set_ylim(-1.05, 1.05)
    a.set_xlabel("environment steps")
    a = ax[2, 1]
    a.plot(x, _col(recs, "steps_per_s"), label="end to end steps/s")
    a.set_ylabel("steps/s")
    b = a.twinx()
    b.plot(x, _col(recs, "rollout_s"), "c:", label="rollout s")
    b.plot(x, _col(recs, "update_s"), "m:", label="update s")
    b.set_ylabel("s per iteration")
    b.legend(fontsize=7, loc="lower right")
    a.set_xlabel("environment steps")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def smooth(values: list[float], window: int) -> list[float]:
    """Trailing mean over the last ``window`` finite values (NaN until the first one)."""
    out, kept = [], []
    for v in values:
        if v == v:  # not NaN
            kept.append(v)
        recent = kept[-window:]
        out.append(sum(recent) / len(recent) if recent else float("nan"))
    return out


def plot_compare(runs: dict[str, list[dict[str, Any]]], out: Path, window: int = 5) -> Path:
    """One line per run (label → records) on four panels, smoothed over ``window`` iterations."""
    plt = _pyplot()

    panels = (
        ("reward_mean", 1.0, "reward per tick"),
        ("tracking_position_m", 1000.0, "tracking error (mm)"),
        ("success_rate", 1.0, "success rate (episodes ended)"),
        ("alpha_mean", 1.0, "force level α (mean)"),
    )
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    for a, (key, scale, ylabel) in zip(ax.ravel(), panels, strict=True):
        for label, recs in runs.items():
            if key == "alpha_mean":
                ys = [float(r["alpha"]["mean"]) for r in recs]
            else:
                ys = _col(recs, key, scale)
            a.plot([r["steps"] for r in recs], smooth(ys, window), lw=1.3, label=label)
        a.set_ylabel(ylabel)
    ax[0, 0].legend(fontsize=8)
    for a in ax[1]:
        a.set_xlabel("environment steps")
    fig.suptitle(f"trailing mean over {window} iterations")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _log_path(path: Path) -> Path:
    return path / "train_log.jsonl" if path.is_dir() else path


def _labelled(items: list[str]) -> dict[str, Path]:
    """``LABEL=PATH`` or ``PATH`` (labelled by its run folder's name) → label → log path."""
    runs: dict[str, Path] = {}
    for item in items:
        label, sep, path = item.partition("=")
        log = _log_path(Path(path if sep else item))
        name = label if sep else (log.parent.name or str(log))
        if name in runs:
            raise ValueError(f"two runs labelled {name!r}: name them LABEL=PATH")
        runs[name] = log
    return runs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m reporting.ppo_curves", description=__doc__)
    p.add_argument(
        "log",
        nargs="+",
        help="a run folder or its train_log.jsonl; several (LABEL=PATH or PATH): compared",
    )
    p.add_argument("--out", type=Path, help="PNG (default: beside the log; required for several)")
    p.add_argument("--smooth", type=int, default=5, help="iterations of the comparison's mean")
    args = p.parse_args(argv)
    try:
        if args.smooth < 1:
            raise ValueError(f"--smooth must be ≥ 1 iteration, got {args.smooth}")
        if len(args.log) == 1:
            log = _log_path(Path(args.log[0]))
            out = plot(read_log(log), args.out or log.with_name("learning_curves.png"))
        else:
            if args.out is None:
                raise ValueError("comparing several runs needs --out FILE.png")
            runs = {k: read_log(v) for k, v in _labelled(args.log).items()}
            out = plot_compare(runs, args.out, args.smooth)
    except (ValueError, ImportError, FileNotFoundError) as e:
        print(f"reporting.ppo_curves: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
