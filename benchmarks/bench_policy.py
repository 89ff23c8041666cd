"""teleop_lstm benchmarks, written to docs/benchmarks.md (section ``policy``).

1. ``select_action`` rate on one pinned core and one torch thread, at the default size and a
   smaller one: median over ``--calls`` calls after warm-up; beside it, the batch-1 GEMVs of the
   model's weight matrices alone (the memory-bandwidth floor) and the full
   ``PolicyController.act`` (observation → preprocessor → select_action → postprocessor).
2. BC training samples/s on CPU at the default size: forward + backward + AdamW on windows from
   a LeRobotDataset (synthetic, contract features) through the preprocessor, with and without the
   DataLoader's time.

    MENAGERIE_ROOT=../shared/menagerie HF_HUB_OFFLINE=1 uv run python benchmarks/bench_policy.py
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import machine, pin_one_core, write_section

SMALL = {
    "vr_dims": [128, 128],
    "proprio_dims": [256, 128],
    "task_dims": [32],
    "trunk_dims": [256, 128],
    "lstm_hidden": 256,
    "head_dims": [128],
}


def _config(**kw):
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )

    inputs, outputs = contract_policy_features()
    return TeleopLSTMConfig(device="cpu", input_features=inputs, output_features=outputs, **kw)


def _table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _l3_cache() -> str:
    """The L3 cache size as the kernel reports it, or "unknown"."""
    try:
        return Path("/sys/devices/system/cpu/cpu0/cache/index3/size").read_text().strip()
    except OSError:
        return "unknown"


def _median_s(fn, calls: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts))


def bench_select_action(cfg, calls: int, warmup: int) -> dict:
    """select_action median (µs, Hz) and the weights-only GEMV floor (µs) for one config."""
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(cfg).eval()
    g = torch.Generator().manual_seed(0)
    vr = torch.randn(1, 2, 7, generator=g)
    vr[..., 3:] /= vr[..., 3:].norm(dim=-1, keepdim=True)
    batch = {
        "observation.vr": vr.reshape(1, 14),
        "observation.state": torch.randn(1, 28, generator=g),
        "observation.task": torch.rand(1, 6, generator=g),
    }
    mats = [p.detach() for n, p in policy.named_parameters() if p.ndim == 2]
    xs = [torch.randn(1, m.shape[1]) for m in mats]

    def gemvs() -> None:
        for m, x in zip(mats, xs, strict=True):
            torch.mm(x, m.t())

    with torch.inference_mode():
        policy.reset()
        sa = _median_s(lambda: policy.select_action(batch), calls, warmup)
        floor = _median_s(gemvs, calls, warmup)
    n = sum(p.numel() for p in policy.parameters())
    return {
        "params": n,
        "weights_mb": 4 * sum(m.numel() for m in mats) / 1e6,
        "select_us": sa * 1e6,
        "select_hz": 1.0 / sa,
        "floor_us": floor * 1e6,
    }


def bench_controller(ckpt: Path, calls: int, warmup: int) -> dict:
    """PolicyController.act median (µs, Hz) on a contract Observation."""
    from teleop_data.contract import Observation, pack_state, pack_task, pack_vr
    from teleop_data.controllers import PolicyController

    ctrl = PolicyController(ckpt)
    q0 = np.zeros(14)
    ctrl.reset(q0)
    obs = Observation(
        vr=pack_vr(np.array([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]]), np.tile([1.0, 0, 0, 0], (2, 1))),
        state=pack_state(q0, np.zeros(14)),
        task=pack_task("door", np.zeros(2), np.array([True, True])),
        environment_state=np.zeros(16),
    )
    active = np.array([True, True])
    s = _median_s(lambda: ctrl.act(obs, active), calls, warmup)
    return {"act_us": s * 1e6, "act_hz": 1.0 / s}


def bench_training(root: Path, repo_id: str, meta, batch_size: int, steps: int) -> dict:
    """BC samples/s at the default size: update only (prefetched batches) and end to end."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    cfg = _config()
    ds = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    policy = TeleopLSTMPolicy(cfg).train()
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    loader = torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=True, num_workers=0, drop_last=True
    )

    def update(b) -> float:
        loss, _ = policy.forward(b)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.optimizer_grad_clip_norm)
        opt.step()
        return loss.item()

    it = iter(loader)
    t0 = time.perf_counter()
    batches = [pre(next(it)) for _ in range(steps)]
    load_s = time.perf_counter() - t0
    update(batches[0])  # warm-up
    t0 = time.perf_counter()
    losses = [update(b) for b in batches]
    upd_s = time.perf_counter() - t0
    return {
        "batch_size": batch_size,
        "window": cfg.train_window,
        "steps": steps,
        "update_sps": steps * batch_size / upd_s,
        "e2e_sps": steps * batch_size / (upd_s + load_s),
        "load_sps": steps * batch_size / load_s,
        "loss_first": losses[0],
        "loss_last": losses[-1],
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
    from lerobot_policy_teleop_lstm.synthetic import make_synthetic_dataset

    all_cpus = os.sched_getaffinity(0)
    cpu = pin_one_core()
    torch.set_num_threads(1)
    rows = {
        "default": bench_select_action(_config(), args.calls, args.warmup),
        "small": bench_select_action(_config(**SMALL), args.calls, args.warmup),
    }
    with tempfile.TemporaryDirectory() as tmp:
        repo_id = "local/bench_g1_teleop"
        root = Path(tmp) / "ds"
        make_synthetic_dataset(root, repo_id=repo_id, episodes=10, frames=150, seed=0)
        meta = LeRobotDatasetMetadata(repo_id, root=root)
        ckpt = Path(tmp) / "pretrained_model"
        cfg = _config()
        TeleopLSTMPolicy(cfg).save_pretrained(ckpt)
        for p in make_pre_post_processors(cfg, dataset_stats=meta.stats):
            p.save_pretrained(ckpt)
        ctrl = bench_controller(ckpt, args.calls, args.warmup)
        os.sched_setaffinity(0, all_cpus)
        torch.set_num_threads(len(all_cpus))
        train = bench_training(root, repo_id, meta, args.batch_size, args.train_steps)
    print(rows, ctrl, train)
    if args.no_write:
        return

    d, s = rows["default"], rows["small"]
    verdict = (
        "met" if d["select_hz"] >= 2000 else f"missed on this machine ({d['select_hz']:.0f} Hz)"
    )
    mb, floor_us = d["weights_mb"], d["floor_us"]
    reading = (
        f"Reading: the 2,000 Hz target is {verdict}; the floor column says where the time goes. "
        f"At batch 1 every call streams all {mb:.1f} MB of fp32 weights once (L3 cache here: "
        f"{_l3_cache()}), and the weight GEMVs alone take {floor_us:.0f} µs, so no fp32 "
        f"implementation of the default model exceeds ~{1e6 / floor_us:.0f} Hz on this CPU; the "
        "rest is per-op dispatch of a few dozen small ops. The single-step path already avoids "
        "`nn.LSTM` (its oneDNN path costs milliseconds per single step on CPU) and the "
        "module-call machinery; the small size shows the trade-off. `PolicyController.act` adds "
        "LeRobot's processor pipelines (dict and transition conversions). A 50 Hz control loop "
        "has 20,000 µs per tick, so rollout is not the bottleneck."
    )
    infer_table = _table(
        [
            "size",
            "parameters",
            "weights MB",
            "select_action µs",
            "select_action Hz",
            "weights-only GEMV µs",
            "PolicyController.act µs (Hz)",
        ],
        [
            [
                "default",
                f"{d['params']:,}",
                f"{d['weights_mb']:.1f}",
                f"{d['select_us']:.0f}",
                f"{d['select_hz']:.0f}",
                f"{d['floor_us']:.0f}",
                f"{ctrl['act_us']:.0f} ({ctrl['act_hz']:.0f})",
            ],
            [
                "small (LSTM 256, trunk 256/128)",
                f"{s['params']:,}",
                f"{s['weights_mb']:.1f}",
                f"{s['select_us']:.0f}",
                f"{s['select_hz']:.0f}",
                f"{s['floor_us']:.0f}",
                "–",
            ],
        ],
    )
    train_table = _table(
        [
            "update only (samples/s)",
            "data loading only (samples/s)",
            "end to end (samples/s)",
            "frames/s in the loss (end to end × window)",
        ],
        [
            [
                f"{train['update_sps']:.1f}",
                f"{train['load_sps']:.1f}",
                f"{train['e2e_sps']:.1f}",
                f"{train['e2e_sps'] * train['window']:.0f}",
            ]
        ],
    )
    body = f"""## Policy: teleop_lstm inference rate and BC training throughput

Machine: {machine()}; PyTorch {torch.__version__}. Inference pinned to CPU {cpu}, one torch thread;
training unpinned on {train["threads"]} threads. Command: `python benchmarks/bench_policy.py
--calls {args.calls} --train-steps {args.train_steps} --batch-size {args.batch_size}`.

`select_action` at batch 1 (median of {args.calls} calls after {args.warmup} warm-up calls), beside
the batch-1 matrix-vector products of the model's weight matrices alone, measured in the same run
(the floor set by streaming the weights from memory), and the whole `PolicyController.act` of a
`policy:PATH` rollout (numpy observation → preprocessor → `select_action` → postprocessor →
numpy). Targets: ≥ 2,000 Hz for `select_action` at the default size; the paper reports > 500 Hz.

{infer_table}

BC training at the default size (window {train["window"]} frames + 1 action, batch
{train["batch_size"]}, AdamW, gradient clipping), {train["steps"]} steps over the synthetic
dataset (contract features) through LeRobot's DataLoader and the preprocessor:

{train_table}

{reading}
"""
    write_section("policy", body)


if __name__ == "__main__":
    main()
