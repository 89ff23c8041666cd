"""The checkpoints shipped under ``models/`` (issue #23): each is a LeRobot ``pretrained_model``
folder of the default size within 15 MB, loads as ``policy:PATH`` and drives an episode under
force the way its model card says, and ``lerobot-train --policy.path`` fine-tunes it."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from policy_helpers import REPO_ID

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
REPO = Path(__file__).resolve().parents[2]
MODELS = [p for p in sorted((REPO / "models").glob("*")) if (p / "config.json").is_file()]
FILES = (
    "config.json",
    "model.safetensors",
    "policy_preprocessor.json",
    "policy_postprocessor.json",
    "README.md",
)


def test_the_student_is_shipped() -> None:
    assert [p.name for p in MODELS][:1] == ["student"]


@pytest.mark.parametrize("folder", MODELS, ids=[p.name for p in MODELS])
def test_a_shipped_model_is_a_small_default_size_folder(folder: Path) -> None:
    for name in FILES:
        assert (folder / name).is_file(), name
    assert sum(f.stat().st_size for f in folder.iterdir()) <= 15 * 2**20
    config = json.loads((folder / "config.json").read_text())
    assert config["type"] == "teleop_lstm"
    assert (config["lstm_hidden"], config["trunk_dims"]) == (512, [512, 256])  # default size
    machine_path = re.compile(r"(?<![\w.])/(?:work|root|home|tmp|Users)/")
    for f in folder.iterdir():  # no machine's path in what is committed
        if f.suffix in (".json", ".md"):
            assert not machine_path.search(f.read_text()), f.name


@pytest.mark.parametrize("folder", MODELS, ids=[p.name for p in MODELS])
def test_a_shipped_model_holds_a_pushed_door(folder: Path) -> None:
    """One door episode at 30 N (seed 1000, as the comparison's first): the student opens it
    and tracks within 3 cm (it tracked at 1–2 cm in the comparison; ik at 30 N: 9.8 cm on
    this seed's pick_place, 7 cm on the door task's mean)."""
    from teleop_data.evaluation import run_cell

    cell = run_cell(f"policy:{folder}", "door", 30.0, 1, 1000)
    ep = cell["per_episode"][0]
    assert ep["success"] == 1.0
    assert ep["tracking_error_cm"] < 3.0


@pytest.mark.parametrize("folder", MODELS, ids=[p.name for p in MODELS])
def test_lerobot_train_fine_tunes_a_shipped_model(folder: Path, synthetic_root, tmp_path) -> None:
    out = tmp_path / "ft"
    cmd = [
        str(LEROBOT_TRAIN),
        f"--policy.path={folder}",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={synthetic_root}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        "--steps=2",
        "--batch_size=2",
        "--save_freq=2",
        "--num_workers=0",
        "--wandb.enable=false",
    ]
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
        "WANDB_MODE": "disabled",
    }
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
