"""Real clients of the converted format: LeRobot's own ACT policy trains on it with
``lerobot-train`` (CPU, default config: ACT reads observation.state and
observation.environment_state, no images, so no pretrained backbone is loaded), and
``lerobot-dataset-viz`` writes a Rerun recording of an episode."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conv_helpers import BIN, REPO, REPO_ID, env


@pytest.mark.slow
def test_act_trains_a_few_steps_with_lerobot_train(dataset_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "act"
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=act",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={dataset_root}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={out}",
    ]
    r = subprocess.run(cmd, cwd=REPO, env=env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert (model / "model.safetensors").is_file()
    cfg = json.loads((model / "config.json").read_text())
    assert cfg["type"] == "act"
    assert cfg["input_features"]["observation.state"] == {"type": "STATE", "shape": [28]}
    assert cfg["input_features"]["observation.environment_state"] == {
        "type": "ENV",
        "shape": [16],
    }
    assert cfg["output_features"]["action"] == {"type": "ACTION", "shape": [28]}
    assert "step:3" in r.stdout + r.stderr

    # The checkpoint reloads and acts on a dataset frame.
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    policy = ACTPolicy.from_pretrained(model)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=model)
    frame = LeRobotDataset(REPO_ID, root=dataset_root, video_backend="pyav")[10]
    batch = pre({k: v for k, v in frame.items() if k.startswith("observation.")})
    with torch.inference_mode():
        action = post(policy.select_action(batch))
    assert tuple(action.shape) == (1, 28) and torch.isfinite(action).all()


@pytest.mark.slow
def test_lerobot_dataset_viz_saves_an_episode(dataset_root: Path, tmp_path: Path) -> None:
    cmd = [
        str(BIN / "lerobot-dataset-viz"),
        f"--repo-id={REPO_ID}",
        f"--root={dataset_root}",
        "--episode-index=1",
        "--save=1",
        f"--output-dir={tmp_path}",
        "--num-workers=0",
    ]
    r = subprocess.run(cmd, cwd=REPO, env=env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    (rrd,) = tmp_path.glob("*.rrd")
    from test_conv_rerun import _rows

    rows = _rows(rrd)
    frames = json.loads((dataset_root / "meta" / "info.json").read_text())["total_frames"]
    n1 = sum(v["temporal"] for k, v in rows.items() if k == "/action")
    assert 0 < n1 < frames
    assert rows["/state"]["temporal"] == n1
