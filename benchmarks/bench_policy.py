"""teleop_lstm benchmarks, written to docs/benchmarks.md (section ``policy``).

1. ``select_action`` rate on one pinned core and one torch thread, at the default size and a
   smaller one, for each ``inference_dtype`` (fp32 and int8, same model, same run): median over
   ``--calls`` calls after warm-up; beside it, the batch-1 GEMVs of the model's fp32 weight
   matrices alone (the fp32 memory-bandwidth floor), the full ``PolicyController.act``
   (observation → preprocessor → select_action → postprocessor), and the deviation of the int8
   actions from the fp32 ones over a closed-loop window.
2. BC training samples/s on CPU at the default size: forward + backward + AdamW on windows from
   a LeRobotDataset (synthetic, contract features) through the preprocessor, with and without the
   DataLoader's time.
3. (``--loaded-only``: only this, section ``policy-default``) ``select_action`` and
   ``PolicyController.act`` of a default-size checkpoint loaded as ``policy:PATH`` with no
   option set (the rollout default: int8 on CPU), beside ``policy:PATH@float32``, same run.

    MENAGERIE_ROOT=../shared/menagerie HF_HUB_OFFLINE=1 uv run python benchmarks/bench_policy.py
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import machine, pin_one_core, write_section
from teleop_data.contract import Observation, pack_state, pack_task, pack_vr

TARGET_HZ = 2000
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


def _synthetic():
    """``tests/policies/synthetic.py``, the synthetic contract dataset (a test fixture, kept out
    of the plugin's wheel), loaded by path: ``tests`` is no importable package here (another
    distribution installs one of that name)."""
    path = Path(__file__).resolve().parents[1] / "tests" / "policies" / "synthetic.py"
    spec = importlib.util.spec_from_file_location("synthetic_dataset", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def _frames(n: int, seed: int = 0) -> list[dict]:
    """``n`` batch-1 frames of policy inputs: unit quaternions, normalised-looking state, palms
    a few cm from the targets."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        vr = torch.randn(1, 2, 7, generator=g)
        vr[..., :3] *= 0.1
        vr[..., 3:] /= vr[..., 3:].norm(dim=-1, keepdim=True)
        hand = vr.clone()
        hand[..., :3] += 0.03 * torch.randn(1, 2, 3, generator=g)
        out.append(
            {
                "observation.vr": vr.reshape(1, 14),
                "observation.hand": hand.reshape(1, 14),
                "observation.state": torch.randn(1, 28, generator=g),
                "observation.task": torch.rand(1, 6, generator=g),
            }
        )
    return out


def bench_select_action(cfg, calls: int, warmup: int, window: int) -> dict:
    """For one config: select_action median (µs, Hz) per inference dtype, the fp32
    weights-only GEMV floor (µs), and the int8 − fp32 action deviation over a closed-loop
    window of ``window`` frames (max and mean |Δ| relative to the std of the fp32 actions)."""
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(cfg).eval()
    batch = _frames(1)[0]
    mats = [p.detach() for n, p in policy.named_parameters() if p.ndim == 2]
    xs = [torch.randn(1, m.shape[1]) for m in mats]

    def gemvs() -> None:
        for m, x in zip(mats, xs, strict=True):
            torch.mm(x, m.t())

    out: dict = {}
    frames = _frames(window, seed=1)
    with torch.inference_mode():
        for dtype in ("float32", "int8"):
            policy.config.inference_dtype = dtype
            policy.reset()
            s = _median_s(lambda: policy.select_action(batch), calls, warmup)
            out[f"{dtype}_us"], out[f"{dtype}_hz"] = s * 1e6, 1.0 / s
            policy.reset()
            out[f"{dtype}_actions"] = torch.cat([policy.select_action(f) for f in frames])
        floor = _median_s(gemvs, calls, warmup)
    ref, q = out.pop("float32_actions"), out.pop("int8_actions")
    std = ref.std().item()
    dev = (q - ref).abs()
    out.update(
        params=sum(p.numel() for p in policy.parameters()),
        float32_mb=4 * sum(m.numel() for m in mats) / 1e6,
        int8_mb=policy._int8.weight_bytes / 1e6,
        floor_us=floor * 1e6,
        dev_max=dev.max().item() / std,
        dev_mean=dev.mean().item() / std,
        action_std=std,
    )
    return out


def bench_controller(ckpt: Path, calls: int, warmup: int, inference_dtype: str) -> dict:
    """PolicyController.act median (µs, Hz) on a contract Observation."""
    from teleop_data.controllers import PolicyController

    ctrl = PolicyController(ckpt, inference_dtype=inference_dtype)
    q0 = np.zeros(14)
    ctrl.reset(q0)
    obs = Observation(
        vr=pack_vr(np.array([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]]), np.tile([1.0, 0, 0, 0], (2, 1))),
        state=pack_state(q0, np.zeros(14)),
        task=pack_task("door", np.zeros(2), np.array([True, True])),
        hand=pack_vr(
            np.array([[0.29, 0.2, 0.1], [0.3, -0.21, 0.1]]), np.tile([1.0, 0, 0, 0], (2, 1))
        ),
        environment_state=np.zeros(16),
        effort=np.zeros(14),
    )
    active = np.array([True, True])
    s = _median_s(lambda: ctrl.act(obs, active), calls, warmup)
    return {"act_us": s * 1e6, "act_hz": 1.0 / s}


def bench_loaded(ckpt: Path, calls: int, warmup: int) -> dict:
    """select_action and act medians of ``policy:PATH`` (no option) and ``policy:PATH@float32``
    loaded from the same checkpoint, interleaved in rounds so that load drifts hit both."""
    from teleop_data.controllers import make_controller

    ctrls = {"no option": make_controller(f"policy:{ckpt}")}
    ctrls["@float32"] = make_controller(f"policy:{ckpt}@float32")
    batch = _frames(1)[0]
    rounds, per = 5, max(calls // 5, 1)
    out: dict = {
        k: {"dtype": c.config.inference_dtype, "sa": [], "act": []} for k, c in ctrls.items()
    }
    with torch.inference_mode():
        for _ in range(rounds):
            for k, c in ctrls.items():
                c.policy.reset()
                out[k]["sa"].append(
                    _median_s(lambda c=c: c.policy.select_action(batch), per, warmup)
                )
                out[k]["act"].append(bench_controller_obj(c, per, warmup))
    for r in out.values():
        r["sa_us"] = float(np.median(r.pop("sa"))) * 1e6
        r["act_us"] = float(np.median(r.pop("act"))) * 1e6
    return out


def bench_controller_obj(ctrl, calls: int, warmup: int) -> float:
    """Median seconds of ``ctrl.act`` on a contract Observation."""
    q0 = np.zeros(14)
    ctrl.reset(q0)
    obs = Observation(
        vr=pack_vr(np.array([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]]), np.tile([1.0, 0, 0, 0], (2, 1))),
        state=pack_state(q0, np.zeros(14)),
        task=pack_task("door", np.zeros(2), np.array([True, True])),
        hand=pack_vr(
            np.array([[0.29, 0.2, 0.1], [0.3, -0.21, 0.1]]), np.tile([1.0, 0, 0, 0], (2, 1))
        ),
        environment_state=np.zeros(16),
        effort=np.zeros(14),
    )
    active = np.array([True, True])
    return _median_s(lambda: ctrl.act(obs, active), calls, warmup)


def loaded_main(args) -> None:
    """``--loaded-only``: section ``policy-default`` (see the module docstring, item 3)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    make_synthetic_dataset = _synthetic().make_synthetic_dataset

    load = os.getloadavg()
    cpu = pin_one_core()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        repo_id = "local/bench_g1_teleop"
        root = Path(tmp) / "ds"
        make_synthetic_dataset(root, repo_id=repo_id, episodes=4, frames=100, seed=0)
        meta = LeRobotDatasetMetadata(repo_id, root=root)
        ckpt = Path(tmp) / "pretrained_model"
        torch.manual_seed(0)
        cfg = _config()  # as lerobot-train saves it: inference_dtype float32
        TeleopLSTMPolicy(cfg).save_pretrained(ckpt)
        for p in make_pre_post_processors(cfg, dataset_stats=meta.stats):
            p.save_pretrained(ckpt)
        res = bench_loaded(ckpt, args.calls, args.warmup)
    print(res)
    if args.no_write:
        return
    rows = [
        [
            f"`policy:PATH{'' if k == 'no option' else k}`",
            r["dtype"],
            f"{r['sa_us']:.0f}",
            f"{1e6 / r['sa_us']:.0f}",
            "met" if 1e6 / r["sa_us"] >= TARGET_HZ else "missed",
            f"{r['act_us']:.0f} ({1e6 / r['act_us']:.0f})",
        ]
        for k, r in res.items()
    ]
    a, b = res["no option"], res["@float32"]
    header = [
        "spec",
        "inference_dtype chosen",
        "select_action µs",
        "select_action Hz",
        f"≥ {TARGET_HZ:,} Hz",
        "PolicyController.act µs (Hz)",
    ]
    body = f"""## Policy: the rollout default, `policy:PATH` with no option (`--loaded-only`)

Machine: {machine()}; PyTorch {torch.__version__}; load average before the run
{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (shared machine). Pinned to CPU {cpu}, one torch
thread. A default-size teleop_lstm checkpoint saved as `lerobot-train` saves it (config
`inference_dtype: float32`), loaded through `make_controller("policy:PATH")` with no option and
with `@float32`; `select_action` on a batch-1 normalised frame and the whole
`PolicyController.act`: in each of 5 interleaved rounds the median of {max(args.calls // 5, 1)}
calls after {args.warmup} warm-up calls, then the median of the round medians. Target:
`select_action` ≥ {TARGET_HZ:,} Hz with no option set.

{_table(header, rows)}

Reading: with no option the loaded policy runs the int8 path ({1e6 / a["sa_us"]:.0f} Hz,
{b["sa_us"] / a["sa_us"]:.1f}× the float32 rate measured beside it); `@float32` keeps the fp32
arithmetic that training and the exactness tests use. The fp32 path streams its 9.9 MB of weights
from memory at every call and the int8 path's 3.4 MB mostly stay in cache, so other jobs on a
shared machine slow fp32 far more than int8: compare this ratio with the one in the section
above only at a similar load.
"""
    write_section("policy-default", body)


def bench_training(root: Path, repo_id: str, meta, batch_size: int, steps: int) -> dict:
    """BC samples/s at the default size: update only (prefetched batches) and end to end."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    cfg = _config(fast_windows=False)  # LeRobot's own windows (bench_bc_data: the fast path)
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
    args = _parser().parse_args()
    if args.loaded_only:
        loaded_main(args)
        return
    cpu, rows, ctrl, train = _measure(args)
    print(rows, ctrl, train)
    if args.no_write:
        return
    write_section("policy", _section(args, cpu, rows, ctrl, train))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--window", type=int, default=200, help="frames of the int8 deviation check")
    ap.add_argument("--train-steps", type=int, default=10)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument(
        "--loaded-only",
        action="store_true",
        help="only the rollout default: a loaded policy:PATH with no option vs @float32",
    )
    return ap


def _measure(args: argparse.Namespace) -> tuple[int | None, dict, dict, dict]:
    """The pinned CPU, then select_action per size, PolicyController.act per dtype and BC
    training (:func:`bench_select_action`, :func:`bench_controller`, :func:`bench_training`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    make_synthetic_dataset = _synthetic().make_synthetic_dataset

    all_cpus = os.sched_getaffinity(0)
    cpu = pin_one_core()
    torch.set_num_threads(1)
    rows = {
        "default": bench_select_action(_config(), args.calls, args.warmup, args.window),
        "small": bench_select_action(_config(**SMALL), args.calls, args.warmup, args.window),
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
        ctrl = {
            dtype: bench_controller(ckpt, args.calls, args.warmup, dtype)
            for dtype in ("float32", "int8")
        }
        os.sched_setaffinity(0, all_cpus)
        torch.set_num_threads(len(all_cpus))
        train = bench_training(root, repo_id, meta, args.batch_size, args.train_steps)
    return cpu, rows, ctrl, train


def _verdict(hz: float) -> str:
    return "met" if hz >= TARGET_HZ else "missed"


def _reading(d: dict, window: int) -> str:
    """The section's reading of the default size's row ``d``."""
    return (
        f"Reading: at the default size the {TARGET_HZ:,} Hz target is "
        f"{_verdict(d['float32_hz'])} by fp32 ({d['float32_hz']:.0f} Hz) and "
        f"{_verdict(d['int8_hz'])} by int8 ({d['int8_hz']:.0f} Hz). At batch 1 each fp32 call "
        f"streams all {d['float32_mb']:.1f} MB of weights (L3 cache here: {_l3_cache()}); the "
        f"fp32 weight GEMVs alone take {d['floor_us']:.0f} µs, so no fp32 implementation of the "
        f"default model exceeds ~{1e6 / d['floor_us']:.0f} Hz on this CPU, and the fp32 path "
        "adds per-op dispatch of a few dozen small ops. The int8 path (`inference_dtype: int8`, "
        "CPU only) quantises the fp32 weights at the first call (checkpoints stay fp32) to "
        f"{d['int8_mb']:.1f} MB and runs the whole frame in one compiled C call with int8 × int16 "
        "dot products (int8 weights per row, int16 activations per call; the encoders' first "
        "layers and the action head stay fp32). Its actions differ from fp32 by at most "
        f"{d['dev_max']:.3f} (mean {d['dev_mean']:.4f}) of the fp32 action std over a "
        f"{window}-frame closed-loop window of the seeded, untrained model. "
        "`PolicyController.act` adds LeRobot's processor pipelines (dict and transition "
        "conversions). A 50 Hz control loop has 20,000 µs per tick, so rollout is not the "
        "bottleneck either way."
    )


def _infer_table(rows: dict, ctrl: dict) -> str:
    """The inference table: one row per size and inference dtype."""
    infer_rows = []
    for size, label in (("default", "default"), ("small", "small (LSTM 256, trunk 256/128)")):
        r = rows[size]
        for dtype in ("float32", "int8"):
            act = ctrl[dtype] if size == "default" else None
            dev = (
                "0 (reference)"
                if dtype == "float32"
                else f"{r['dev_max']:.3f} / {r['dev_mean']:.4f}"
            )
            infer_rows.append(
                [
                    label,
                    dtype,
                    f"{r['params']:,}",
                    f"{r[dtype + '_mb']:.1f}",
                    f"{r[dtype + '_us']:.0f}",
                    f"{r[dtype + '_hz']:.0f}",
                    _verdict(r[dtype + "_hz"]) if size == "default" else "–",
                    f"{r['floor_us']:.0f}" if dtype == "float32" else "–",
                    dev,
                    f"{act['act_us']:.0f} ({act['act_hz']:.0f})" if act else "–",
                ]
            )
    return _table(
        [
            "size",
            "inference_dtype",
            "parameters",
            "weights MB",
            "select_action µs",
            "select_action Hz",
            f"≥ {TARGET_HZ:,} Hz",
            "fp32 weights-only GEMV µs",
            "int8 − fp32: max / mean abs Δ ÷ action std",
            "PolicyController.act µs (Hz)",
        ],
        infer_rows,
    )


def _train_table(train: dict) -> str:
    """The BC training throughput table."""
    return _table(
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


def _section(args: argparse.Namespace, cpu: int | None, rows: dict, ctrl: dict, train: dict) -> str:
    """The ``policy`` section of docs/benchmarks.md."""
    return f"""## Policy: teleop_lstm inference rate and BC training throughput

Machine: {machine()}; PyTorch {torch.__version__}. Inference pinned to CPU {cpu}, one torch thread;
training on {train["threads"]} torch thread(s), one per CPU the process may use. Command:
`python benchmarks/bench_policy.py --calls {args.calls} --window {args.window} --train-steps
{args.train_steps} --batch-size {args.batch_size}`.

`select_action` at batch 1 (median of {args.calls} calls after {args.warmup} warm-up calls) for
each `inference_dtype` on the same seeded model, beside the batch-1 matrix-vector products of the
model's fp32 weight matrices alone, measured in the same run (the floor set by streaming the fp32
weights from memory), the deviation of the int8 actions from the fp32 ones over a
{args.window}-frame closed-loop window, and the whole `PolicyController.act` of a `policy:PATH`
rollout (numpy observation → preprocessor → `select_action` → postprocessor → numpy). Targets:
≥ 2,000 Hz for `select_action` at the default size; the paper reports > 500 Hz.

{_infer_table(rows, ctrl)}

BC training at the default size (window {train["window"]} frames + 1 action, batch
{train["batch_size"]}, AdamW, gradient clipping), {train["steps"]} steps over the synthetic
dataset (contract features) through LeRobot's DataLoader and the preprocessor:

{_train_table(train)}

{_reading(rows["default"], args.window)}
"""


if __name__ == "__main__":
    main()
