"""BC training throughput of ``teleop_lstm``: LeRobot's windowed loading against the fast window
path (``fast_windows``), the update alone, and ``lerobot-train`` end to end, in one run.

Three numbers per data path, samples (windows) per second at the same batch size and threads:

- *loader alone*: ``LeRobotDataset`` samples collated into batches and run through the
  preprocessor, as ``lerobot-train`` does with ``--num_workers=0`` (LeRobot's delta-timestamp
  windows with ``fast_windows=false``; one row per sample plus the window step with the default);
- *update alone*: forward, backward, clipping and AdamW on ready, preprocessed batches;
- *end to end*: ``lerobot-train --policy.type=teleop_lstm`` itself (subprocess), from the
  ``updt_s`` and ``data_s`` it logs (the mean of its log lines after the first).

The end-to-end target of the BC issue: ≥ 0.8 × the update-only rate. Run on a real dataset
(``--root``; e.g. the make-demos one) or, without it, on a synthetic one of the same shape.

    uv run python -m benchmarks.bench_bc_data --root datasets/g1_teleop --repo-id local/g1_teleop
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import machine, write_section

TARGET_RATIO = 0.8


def _config(fast: bool, **kw):
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )

    inputs, outputs = contract_policy_features()
    return TeleopLSTMConfig(
        device="cpu", input_features=inputs, output_features=outputs, fast_windows=fast, **kw
    )


def bench_loader(root: Path, repo_id: str, meta, fast: bool, batch: int, batches: int) -> float:
    """Samples/s of dataset → collate → preprocessor, single process."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.windows import bind_training_dataset

    cfg = _config(fast)
    ds = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    if fast:
        bind_training_dataset(meta)  # what the policy's constructor does in lerobot-train
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    rng = np.random.default_rng(0)
    collate = torch.utils.data.default_collate
    pre(collate([ds[int(i)] for i in rng.integers(0, len(ds), batch)]))  # warm-up
    t0 = time.perf_counter()
    for _ in range(batches):
        b = pre(collate([ds[int(i)] for i in rng.integers(0, len(ds), batch)]))
    assert b["observation.state"].shape == (batch, cfg.train_window, 28)
    return batches * batch / (time.perf_counter() - t0)


def bench_update(meta, root: Path, repo_id: str, batch: int, steps: int) -> float:
    """Samples/s of the update alone on ready batches (default size, fast windows)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    cfg = _config(True)
    policy = TeleopLSTMPolicy(cfg, dataset_meta=meta, dataset_stats=meta.stats).train()
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(repo_id, root=root)
    rng = np.random.default_rng(1)
    collate = torch.utils.data.default_collate
    ready = [
        pre(collate([ds[int(i)] for i in rng.integers(0, len(ds), batch)]))
        for _ in range(min(steps, 8))
    ]
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())

    def update(b) -> None:
        loss, _ = policy.forward(b)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.optimizer_grad_clip_norm)
        opt.step()

    update(ready[0])
    t0 = time.perf_counter()
    for k in range(steps):
        update(ready[k % len(ready)])
    return steps * batch / (time.perf_counter() - t0)


def bench_lerobot_train(root: Path, repo_id: str, batch: int, steps: int, fast: bool) -> dict:
    """``lerobot-train`` for ``steps`` steps: mean logged updt_s, data_s (after the first log)."""
    exe = Path(sys.executable).with_name("lerobot-train")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            str(exe),
            "--policy.type=teleop_lstm",
            f"--policy.fast_windows={str(fast).lower()}",
            f"--dataset.repo_id={repo_id}",
            f"--dataset.root={root}",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--output_dir={tmp}/run",
            f"--steps={steps}",
            f"--batch_size={batch}",
            f"--save_freq={steps}",
            "--log_freq=5",
            "--num_workers=0",
            "--wandb.enable=false",
        ]
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train failed:\n{log[-3000:]}")
    updt = [float(x) for x in re.findall(r"updt_s:([0-9.]+)", log)][1:]
    data = [float(x) for x in re.findall(r"data_s:([0-9.]+)", log)][1:]
    u, d = statistics.mean(updt), statistics.mean(data)
    return {"updt_s": u, "data_s": d, "sps": batch / (u + d)}


def _synthetic(tmp: Path) -> tuple[Path, str]:
    from benchmarks.bench_policy import _synthetic as synthetic_module

    root = tmp / "synthetic"
    synthetic_module().make_synthetic_dataset(root, episodes=30, frames=300, seed=0)
    return root, "local/synthetic_g1_teleop"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, help="a LeRobot dataset (default: synthetic)")
    ap.add_argument("--repo-id", default="local/g1_teleop")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--loader-batches", type=int, default=10)
    ap.add_argument("--update-steps", type=int, default=20)
    ap.add_argument("--train-steps", type=int, default=30)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    with tempfile.TemporaryDirectory() as tmp:
        root, repo = (args.root, args.repo_id) if args.root else _synthetic(Path(tmp))
        meta = LeRobotDatasetMetadata(repo, root=root)
        b = args.batch_size
        r = {
            "load_lerobot": bench_loader(
                root, repo, meta, False, b, max(2, args.loader_batches // 5)
            ),
            "load_fast": bench_loader(root, repo, meta, True, b, args.loader_batches),
            "update": bench_update(meta, root, repo, b, args.update_steps),
            "train_fast": bench_lerobot_train(root, repo, b, args.train_steps, True),
        }
        r["update_after"] = bench_update(meta, root, repo, b, args.update_steps)
        print(r)
    if not args.no_write:
        write_section("bc-data", _report(r, args, meta))


def _split(t: dict) -> str:
    return f"updt_s {t['updt_s']:.3f}, data_s {t['data_s']:.3f}"


def _report(r: dict, args, meta) -> str:
    upd = statistics.mean([r["update"], r["update_after"]])
    ratio = r["train_fast"]["sps"] / upd
    verdict = "met" if ratio >= TARGET_RATIO else "not met"
    tr, root_flag = r["train_fast"], " --root DATASET" if args.root else ""
    ub, ua = r["update"], r["update_after"]
    in_run = tr["updt_s"] / (tr["updt_s"] + tr["data_s"])
    return f"""## BC data path: LeRobot windows vs `fast_windows` (teleop_lstm)

Machine: {machine()}; {torch.get_num_threads()} torch thread(s); shared with other jobs
(load average at the end: {os.getloadavg()[0]:.1f}). Dataset: {meta.total_episodes} episodes,
{meta.total_frames} frames. Default-size policy, windows of 32 frames + 33 actions, batch
{args.batch_size}. Command: `python -m benchmarks.bench_bc_data{root_flag}
--batch-size {args.batch_size}`.

| what | samples/s |
| --- | --- |
| loader alone, LeRobot's windows (`fast_windows=false`) | {r["load_lerobot"]:.1f} |
| loader alone, fast windows (one row a sample + the window step) | {r["load_fast"]:.1f} |
| update alone (ready batches; mean of runs before and after: {ub:.1f}, {ua:.1f}) | {upd:.1f} |
| `lerobot-train` end to end, fast windows ({_split(tr)}) | {tr["sps"]:.1f} |

End to end / update alone: **{ratio:.2f}** (target ≥ {TARGET_RATIO}: {verdict}); inside the same
`lerobot-train` run, the update is {in_run:.0%} of a step (updt_s / (updt_s + data_s)), the
comparison the machine's load cannot skew (the two update-alone runs differ 2× with it).
The loader alone
is {r["load_fast"] / r["load_lerobot"]:.0f}× faster with the window step: LeRobot 0.6.1 queries the
Hugging Face dataset once per windowed key per sample (each query deep-copies the dataset's
`Features` and converts row by row), the window step gathers all windows of a batch with one numpy
indexing per key from an in-memory copy (`policies/.../windows.py`; equal to LeRobot's windows,
tested).
"""


if __name__ == "__main__":
    main()
