"""Held-out closed-loop learning curve of a BC run: success and tracking error against training
steps (and DAgger rounds), as a PNG.

Each checkpoint of a ``lerobot-train`` output folder (``checkpoints/<step>/pretrained_model``) is
evaluated with ``evaluate`` on held-out seeds (``--seed``, ``--episodes`` a task, no force), unless
its JSON is already in ``--cache`` (``<cache>/<label>_<step>.json``); then the curves are drawn,
one line per task, with the 95 % intervals as bands. Several runs (e.g. DAgger rounds that
continue one run, or ablations) can be drawn together: ``--run LABEL=DIR`` repeated.

    uv run python scripts/bc_learning_curve.py --run bc=outputs/full/bc --episodes 20 \\
        --out docs/bc_learning_curve.png --cache outputs/full/curve
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

TASKS = ("pick_place", "door", "bimanual_insert")


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model folder) of every numbered checkpoint of a run, by step."""
    out = []
    for d in (run / "checkpoints").iterdir():
        if d.name.isdigit() and (d / "pretrained_model" / "config.json").is_file():
            out.append((int(d.name), d / "pretrained_model"))
    if not out:
        raise SystemExit(f"bc_learning_curve: no checkpoints/<step>/pretrained_model in {run}")
    return sorted(out)


def evaluate(ckpt: Path, out: Path, episodes: int, seed: int, jobs: int) -> dict:
    if not out.is_file():
        exe = Path(sys.executable).with_name("evaluate")
        cmd = [str(exe), "--controller", f"policy:{ckpt}", "--task", "all", "--episodes"]
        cmd += [str(episodes), "--seed", str(seed), "--jobs", str(jobs), "--out", str(out)]
        subprocess.run([*cmd, "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def points(result: dict) -> dict[str, dict[str, tuple[float, float, float]]]:
    """task → metric → (mean, low, high) of the no-force cell."""
    out = {}
    for cell in result["cells"]:
        if cell["force_n"] != 0:
            continue
        s, t = cell["success_rate"], cell["tracking_error_cm"]
        out[cell["task"]] = {
            "success": (100 * s["mean"], 100 * s["ci95"][0], 100 * s["ci95"][1]),
            "tracking": (t["mean"], t["ci95"][0], t["ci95"][1]),
        }
    return out


def plot(
    curves: dict[str, list[tuple[int, dict]]], out: Path, title: str, marks: list[int]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = ["-", "--", ":", "-."]
    for r, (label, series) in enumerate(curves.items()):
        steps = [s for s, _ in series]
        for k, task in enumerate(TASKS):
            for ax, metric in zip(axes, ("success", "tracking"), strict=True):
                vals = [p[task][metric] for _, p in series]
                mean = [v[0] for v in vals]
                ax.plot(
                    steps,
                    mean,
                    styles[r % 4],
                    color=f"C{k}",
                    marker="o",
                    ms=3,
                    label=f"{task} ({label})" if len(curves) > 1 else task,
                )
                ax.fill_between(
                    steps, [v[1] for v in vals], [v[2] for v in vals], color=f"C{k}", alpha=0.12
                )
    axes[0].set(xlabel="training step", ylabel="success % (95 % CI)", ylim=(-3, 103))
    axes[1].set(xlabel="training step", ylabel="tracking error cm (95 % CI)")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.grid(alpha=0.3)
        for m in marks:  # e.g. the end of BC / the start of a DAgger round's training
            ax.axvline(m, color="0.5", ls="--", lw=0.8)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    ap.add_argument("--episodes", type=int, default=20, help="held-out episodes a task")
    ap.add_argument("--seed", type=int, default=5000, help="first held-out seed")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", type=Path, required=True, help="folder of the evaluation JSON")
    ap.add_argument("--out", type=Path, default=Path("docs/bc_learning_curve.png"))
    ap.add_argument("--title", default="teleop_lstm BC: held-out closed-loop evaluation, 0 N")
    ap.add_argument(
        "--mark",
        type=int,
        action="append",
        default=[],
        metavar="STEP",
        help="draw a dashed line at this step (e.g. where DAgger rounds start); repeatable",
    )
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    curves: dict[str, list[tuple[int, dict]]] = {}
    for spec in args.run:
        label, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"bc_learning_curve: --run takes LABEL=DIR, got {spec!r}")
        series = []
        for step, ckpt in checkpoints(Path(path)):
            res = evaluate(
                ckpt, args.cache / f"{label}_{step}.json", args.episodes, args.seed, args.jobs
            )
            series.append((step, points(res)))
            print(label, step, json.dumps(series[-1][1]))
        curves[label] = series
    plot(curves, args.out, args.title, args.mark)
    print(f"bc_learning_curve: wrote {args.out}")


if __name__ == "__main__":
    main()
