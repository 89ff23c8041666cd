"""Learning curves of a fine-tuning run to PNG, from its ``train_log.jsonl``.

    uv run python -m finetune.plot outputs/ppo                # → outputs/ppo/learning_curves.png
    uv run python -m finetune.plot outputs/ppo/train_log.jsonl --out curves.png

Panels over environment steps: reward (total and each weighted term), tracking error (mm) and
success rate, the curriculum's α (mean and 10–90 % band), KL / approx-KL / clip fraction, the
critic's explained variance, and throughput (steps/s with rollout and update time).
Uses matplotlib (a dependency of the project).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from finetune.rewards import TERMS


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


def plot(recs: list[dict[str, Any]], out: Path) -> Path:
    """Draw the panels of :data:`__doc__` to ``out`` (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise ImportError("finetune.plot needs matplotlib: uv sync") from e
    x = [r["steps"] for r in recs]
    fig, ax = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    a = ax[0, 0]
    a.plot(x, _col(recs, "reward_mean"), "k", lw=2, label="total")
    for k in TERMS:
        a.plot(x, _col(recs, f"reward_weighted/{k}"), lw=1, label=k)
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m finetune.plot", description=__doc__)
    p.add_argument("log", type=Path, help="a run folder or its train_log.jsonl")
    p.add_argument("--out", type=Path, help="PNG (default: beside the log)")
    args = p.parse_args(argv)
    log = args.log / "train_log.jsonl" if args.log.is_dir() else args.log
    try:
        out = plot(read_log(log), args.out or log.with_name("learning_curves.png"))
    except (ValueError, ImportError, FileNotFoundError) as e:
        print(f"finetune.plot: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
