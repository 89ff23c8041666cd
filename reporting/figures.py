"""Figures (PNG) of saved evaluations: success and tracking error against force per task, one
line per controller with its 95 % interval band; and the PPO learning curve from its JSON-lines
log.

Matplotlib runs headless (Agg); every function writes one PNG and returns its path.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from reporting.tables import Results, pooled

DPI = 120
SWEEP_METRICS: dict[str, tuple[str, float]] = {
    "success": ("success %", 100.0),
    "tracking_error_cm": ("tracking error (cm)", 1.0),
}
"""Per-episode key → (axis label, scale) of the force-sweep figures."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def sweep_series(res: Results, label: str, task: str, key: str) -> tuple[np.ndarray, ...]:
    """(forces N, mean, lo, hi) of per-episode ``key`` for one controller and task, in the
    metric's unit (success 0–1); NaN where a cell's interval is undefined."""
    forces, mean, lo, hi = [], [], [], []
    for f in res.forces():
        cells = [c for c in res.cells if (c.label, c.task, c.force_n) == (label, task, f)]
        if not cells:
            continue
        s = pooled(cells, key)
        a, b = s["ci95"]
        forces.append(f)
        mean.append(s["mean"])
        lo.append(a if a is not None else math.nan)
        hi.append(b if b is not None else math.nan)
    return tuple(np.asarray(x, dtype=float) for x in (forces, mean, lo, hi))


def force_sweep_figure(res: Results, key: str, out: Path, title: str | None = None) -> Path:
    """One panel per task: ``key`` (``success`` or ``tracking_error_cm``) against the palm
    force, a line per controller with a band over its 95 % interval. Writes ``out`` (PNG)."""
    if key not in SWEEP_METRICS:
        raise ValueError(f"force_sweep_figure: key must be one of {', '.join(SWEEP_METRICS)}")
    plt = _pyplot()
    ylabel, scale = SWEEP_METRICS[key]
    tasks = res.tasks()
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, label in enumerate(res.labels()):
            f, m, lo, hi = sweep_series(res, label, task, key)
            if f.size == 0:
                continue
            color = f"C{i}"
            ax.plot(f, scale * m, marker="o", color=color, label=label)
            ax.fill_between(f, scale * lo, scale * hi, color=color, alpha=0.18, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel("palm force (N)")
        ax.grid(alpha=0.3)
        if key == "success":
            ax.set_ylim(-3, 103)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(loc="best", fontsize=8)
    fig.suptitle(title or f"{ylabel} against external palm force (95 % intervals)")
    fig.tight_layout()
    return _save(fig, plt, out)


def _save(fig, plt, out: Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return out


def read_jsonl(path: Path) -> list[dict]:
    """The JSON objects of a JSON-lines file, one a line (blank lines and a cut-off last line
    skipped). ValueError naming the line for any other line that is not a JSON object."""
    rows = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    last = max((n for n, line in enumerate(lines, start=1) if line.strip()), default=0)
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            if n == last:  # a line cut by a kill while the run was writing it
                continue
            raise ValueError(f"{path}:{n}: not JSON ({e})") from None
        if not isinstance(row, dict):
            raise ValueError(f"{path}:{n}: expected a JSON object, got {type(row).__name__}")
        rows.append(row)
    return rows


def learning_curve_figure(
    log: Path,
    out: Path,
    x: str = "step",
    ys: Sequence[str] = ("success", "tracking_cm"),
    title: str | None = None,
) -> Path:
    """PPO learning curve from its JSON-lines log (one object per iteration): one panel per key
    of ``ys`` against ``x``. Rows lacking a key (or holding null) are skipped for that panel.
    ValueError when a key appears in no row (naming the keys that do)."""
    rows = read_jsonl(log)
    keys = sorted({k for r in rows for k in r})
    for k in (x, *ys):
        if not any(r.get(k) is not None for r in rows):
            raise ValueError(f"{log}: no row has {k!r}; keys present: {', '.join(keys)}")
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(ys), figsize=(4.2 * len(ys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], ys, strict=True):
        pts = [(r[x], r[key]) for r in rows if r.get(x) is not None and r.get(key) is not None]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color="C0")
        ax.set_xlabel(x)
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    fig.suptitle(title or f"learning curve ({Path(log).name})")
    fig.tight_layout()
    return _save(fig, plt, out)
