"""Training: ``lerobot-train --policy.type=teleop_lstm`` end to end (subprocess), and a short BC
run that visibly lowers the loss on the synthetic dataset."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from policy_helpers import REPO_ID, make_config, tiny_cli_flags

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def train_command(root: Path, out: Path, steps: int, batch_size: int, log_freq: int) -> list[str]:
    """``lerobot-train`` of the tiny teleop_lstm on the synthetic dataset, saving at the end."""
    return [
        str(LEROBOT_TRAIN),
        "--policy.type=teleop_lstm",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={root}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        f"--save_freq={steps}",
        f"--log_freq={log_freq}",
        "--num_workers=0",
        "--wandb.enable=false",
        *tiny_cli_flags(),
    ]


def train_env(tmp_path: Path) -> dict[str, str]:
    """Offline, no W&B, a private LeRobot home."""
    home = str(tmp_path / "lerobot_home")
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": home, "WANDB_MODE": "disabled"}


@pytest.mark.slow
def test_lerobot_train_writes_a_checkpoint_that_reloads_strictly(
    synthetic_root: Path, tmp_path: Path
) -> None:
    out = tmp_path / "bc"
    cmd = train_command(synthetic_root, out, steps=20, batch_size=4, log_freq=10)
    proc = subprocess.run(cmd, env=train_env(tmp_path), capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", log)]
    assert len(losses) == 2 and all(x == x and x < 1e3 for x in losses), log[-2000:]

    ckpt = out / "checkpoints" / "000020" / "pretrained_model"
    for name in (
        "config.json",
        "model.safetensors",
        "train_config.json",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
    ):
        assert (ckpt / name).is_file(), name
    assert (out / "checkpoints" / "last").resolve() == ckpt.parent.resolve()

    import lerobot_policy_teleop_lstm  # noqa: F401  (registers teleop_lstm in this process)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(ckpt)
    assert cfg.type == "teleop_lstm" and cfg.lstm_hidden == 24
    assert list(cfg.input_features) == [
        "observation.vr",
        "observation.state",
        "observation.task",
        "observation.hand",
    ]
    policy = get_policy_class(cfg.type).from_pretrained(ckpt, config=cfg, strict=True)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt))

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO_ID, root=synthetic_root)
    policy.reset()
    for i in range(5):
        item = ds[i]
        batch = {k: item[k][None] for k in cfg.input_features}
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch)))
        assert action.shape == (1, 28) and torch.isfinite(action).all()


@pytest.mark.parametrize(
    "kw",
    [
        {"action_mode": "absolute"},
        {"action_mode": "relative", "relative_action_scale": 0.5},
        {"action_mode": "absolute", "core": "mlp"},
    ],
    ids=["absolute", "relative", "mlp_core"],
)
def test_bc_reduces_the_loss_on_synthetic_data(synthetic_root: Path, synthetic_meta, kw) -> None:
    """A few dozen Adam steps on a fixed handful of LeRobot windows: the masked L2 loss falls
    (relative mode with an offset scale of the synthetic data's size, ~0.5 rad; the default
    0.01 rad is the spread of real IK+PD demonstrations)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    torch.manual_seed(0)
    cfg = make_config(fast_windows=False, **kw)  # LeRobot's windows (fast: test_policy_windows)
    ds = LeRobotDataset(
        REPO_ID, root=synthetic_root, delta_timestamps=resolve_delta_timestamps(cfg, synthetic_meta)
    )
    pre, _ = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    loader = torch.utils.data.DataLoader(
        ds, batch_size=16, shuffle=True, generator=torch.Generator().manual_seed(0)
    )
    batches = []
    for b in loader:
        batches.append(pre(b))
        if len(batches) == 3:
            break
    assert batches[0]["action"].shape == (16, cfg.train_window + 1, 28)
    assert batches[0]["observation.state"].shape == (16, cfg.train_window, 28)
    policy = TeleopLSTMPolicy(cfg, dataset_meta=synthetic_meta, dataset_stats=synthetic_meta.stats)
    policy.train()
    opt = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    losses = []
    for step in range(90):
        loss, _ = policy.forward(batches[step % len(batches)])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = sum(losses[:6]) / 6, sum(losses[-6:]) / 6
    assert last < 0.4 * first, (first, last)


@pytest.mark.slow
def test_accelerate_launch_trains_on_two_cpu_processes(
    synthetic_root: Path, tmp_path: Path
) -> None:
    """LeRobot's own multi-process path: ``accelerate launch --cpu --num_processes 2
    lerobot-train`` with the plugin (each process binds its fast-window store) trains and saves."""
    out = tmp_path / "ddp"
    # accelerate's --cpu alone runs one process (its multi-CPU path needs MPI): launch through
    # torchrun (--multi_gpu) and keep the processes on the CPU (gloo) with ACCELERATE_USE_CPU.
    launch = [str(LEROBOT_TRAIN.with_name("accelerate")), "launch", "--multi_gpu"]
    launch += ["--num_processes=2", "--num_machines=1", "--mixed_precision=no"]
    launch += ["--dynamo_backend=no"]
    cmd = launch + train_command(synthetic_root, out, steps=6, batch_size=2, log_freq=3)
    env = {**train_env(tmp_path), "OMP_NUM_THREADS": "1", "ACCELERATE_USE_CPU": "1"}
    env["CUDA_VISIBLE_DEVICES"] = ""
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "Effective batch size: 2 x 2 = 4" in log, log[-3000:]
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", log)]
    assert losses and all(x == x and x < 1e3 for x in losses), log[-2000:]
    assert (out / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").is_file()
