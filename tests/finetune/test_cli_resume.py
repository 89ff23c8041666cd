"""finetune-ppo end to end on the tiny policy and the batched env (2 slots): a kill -9 mid-run, then
--resume continues from the last checkpoint; the output reloads as policy:PATH."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from finetune.checkpoint import last_checkpoint
from finetune.cli import main

PER_ITER = 2 * 32
ITERS = 8


def args(policy: Path, out: Path) -> list[str]:
    return [
        "--policy",
        str(policy),
        "--out",
        str(out),
        "--steps",
        str(ITERS * PER_ITER),
        "--num-envs",
        "2",
        "--steps-per-env",
        "32",
        "--sequence-length",
        "8",
        "--checkpoint-every",
        "1",
        "--env",
        "vector",
        "--quiet",
        "--set",
        "env.randomization=false",
        "--set",
        "critic.warmup_max_iterations=1",
        "--set",
        "curriculum.zero_stage_frac=0.1",
    ]


def test_kill_then_resume_continues_and_reloads(tiny_policy: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "finetune.cli", *args(tiny_policy, out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    link = out / "checkpoints" / "last"
    deadline = time.monotonic() + 240
    while not link.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = last_checkpoint(out)
    step = int(killed_at.name)
    assert step % PER_ITER == 0 and step < ITERS * PER_ITER
    for f in (
        "ppo_state.pt",
        "train_state.json",
        "finetune_config.json",
        "pretrained_model/model.safetensors",
        "pretrained_model/config.json",
    ):
        assert (killed_at / f).is_file(), f

    (out / "checkpoints" / ".tmp-000000999-1").mkdir()  # as a kill mid-write leaves it
    assert main(["--resume", str(out), "--quiet"]) == 0
    assert not list((out / "checkpoints").glob(".tmp-*"))
    final = last_checkpoint(out)
    assert int(final.name) == ITERS * PER_ITER
    assert killed_at.is_dir()  # earlier checkpoints stay
    lines = [json.loads(x) for x in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in lines] == list(range(1, ITERS + 1))  # no gap, no repeat
    assert [r["steps"] for r in lines] == [PER_ITER * (i + 1) for i in range(ITERS)]
    for key in (
        "reward/tracking_position",
        "reward_weighted/torque",
        "success_rate",
        "tracking_position_m",
        "alpha",
        "kl",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
        "rollout_s",
        "update_s",
        "steps_per_s",
    ):
        assert key in lines[-1], key
    state = json.loads((final / "train_state.json").read_text())
    assert state == {"iteration": ITERS, "steps": ITERS * PER_ITER}
    with pytest.raises(SystemExit):
        main(["--resume", str(out), "--bogus"])
    assert main(["--policy", str(tiny_policy), "--out", str(out), "--quiet"]) == 2  # exists

    from teleop_data.contract import Observation, pack_state, pack_task, pack_vr
    from teleop_data.controllers import load_policy_controller

    ctrl = load_policy_controller(str(final / "pretrained_model"))
    assert ctrl.name == "policy:teleop_lstm"
    q0 = np.linspace(-0.3, 0.3, 14)
    ctrl.reset(q0)
    obs = Observation(
        vr=pack_vr(
            np.array([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]]),
            np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]),
        ),
        state=pack_state(q0, np.zeros(14)),
        task=pack_task("door", np.zeros(2), np.array([True, True])),
        hand=pack_vr(
            np.array([[0.29, 0.2, 0.1], [0.3, -0.21, 0.1]]),
            np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]),
        ),
        environment_state=np.zeros(16),
        effort=np.zeros(14),
    )
    q, tau = ctrl.act(obs, np.array([True, True]))
    assert np.isfinite(q).all() and np.isfinite(tau).all()
    # the checkpoint is the fine-tuned actor (its std was set in physical units), not the BC
    import torch
    from safetensors.torch import load_file

    ref = load_file(tiny_policy / "model.safetensors")
    new = load_file(final / "pretrained_model" / "model.safetensors")
    assert set(ref) == set(new)
    assert not torch.equal(ref["log_std"], new["log_std"])
    # the BC normalisation is frozen: the checkpoint's processor statistics are the BC's
    stats = sorted(p.name for p in tiny_policy.glob("policy_*processor*.safetensors"))
    assert len(stats) == 2
    for name in stats:
        a, b = load_file(tiny_policy / name), load_file(final / "pretrained_model" / name)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_lerobot_train_reads_a_checkpoint(tiny_policy: Path, tmp_path: Path) -> None:
    """``lerobot-train --policy.path=<checkpoint>`` continues BC from a PPO checkpoint."""
    import importlib.util

    # tests/policies/synthetic.py: the synthetic contract dataset (a test fixture, not in the
    # plugin's wheel), loaded by path as benchmarks/bench_policy.py does
    path = Path(__file__).resolve().parents[1] / "policies" / "synthetic.py"
    spec = importlib.util.spec_from_file_location("synthetic_dataset", path)
    synthetic = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(synthetic)
    make_synthetic_dataset = synthetic.make_synthetic_dataset

    out = tmp_path / "run"
    run = args(tiny_policy, out)
    run[run.index("--steps") + 1] = str(PER_ITER)
    assert main(run) == 0
    ck = last_checkpoint(out) / "pretrained_model"
    repo = "local/synthetic_g1_teleop"
    make_synthetic_dataset(tmp_path / "ds", repo_id=repo, episodes=3, frames=40, seed=0)
    exe = Path(sys.executable).with_name("lerobot-train")
    res = subprocess.run(
        [
            str(exe),
            f"--policy.path={ck}",
            f"--dataset.repo_id={repo}",
            f"--dataset.root={tmp_path / 'ds'}",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--output_dir={tmp_path / 'bc'}",
            "--steps=2",
            "--batch_size=2",
            "--save_freq=2",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert (
        tmp_path / "bc" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    ).is_file()
