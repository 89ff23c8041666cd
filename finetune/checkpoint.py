"""Atomic checkpoints of a fine-tuning run.

Layout under the run's folder::

    reference/pretrained_model/        the BC policy the run started from (frozen BC, processors)
    checkpoints/<step>/pretrained_model/   the actor, a teleop_lstm folder (policy:PATH reads it)
    checkpoints/<step>/ppo_state.pt    critic, optimisers, critic normaliser, curriculum, RNG
    checkpoints/<step>/finetune_config.json, train_state.json
    checkpoints/last -> <step>         symlink to the newest complete checkpoint
    train_log.jsonl                    one JSON line per iteration

A checkpoint is written into a hidden temporary folder and renamed into place (one atomic
rename), then ``last`` is replaced by an atomic symlink swap; a kill -9 at any moment therefore
leaves ``last`` pointing at a complete checkpoint.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch

STEP_DIGITS = 9


def checkpoints_dir(out: str | Path) -> Path:
    return Path(out) / "checkpoints"


def last_checkpoint(out: str | Path) -> Path:
    """The folder ``checkpoints/last`` points at; FileNotFoundError if there is none."""
    link = checkpoints_dir(out) / "last"
    if not link.exists():
        raise FileNotFoundError(
            f"{out}: no checkpoints/last to resume from (expected {link} → checkpoints/<step>)"
        )
    return link.resolve()


def copy_reference(policy_dir: str | Path, out: str | Path) -> Path:
    """Copy the BC ``pretrained_model`` folder to ``out/reference/pretrained_model`` (once,
    atomically); returns it."""
    dest = Path(out) / "reference" / "pretrained_model"
    if dest.is_dir():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(policy_dir, tmp)
    os.replace(tmp, dest)
    return dest


def save_pretrained_folder(policy: Any, pre: Any, post: Any, folder: Path) -> None:
    """The actor as a LeRobot ``pretrained_model`` folder of its own type (config with the
    inference dtype it was loaded with)."""
    cfg = policy.config
    run_dtype = cfg.inference_dtype
    cfg.inference_dtype = getattr(policy, "saved_inference_dtype", run_dtype)
    try:
        policy.save_pretrained(folder)
    finally:
        cfg.inference_dtype = run_dtype
    pre.save_pretrained(folder)
    post.save_pretrained(folder)


def write_checkpoint(out: str | Path, step: int, write: Any) -> Path:
    """Write a checkpoint for ``step``: ``write(tmp_folder)`` fills a temporary folder, which
    is renamed to ``checkpoints/<step>``; then ``last`` is swapped to it. Returns the folder."""
    root = checkpoints_dir(out)
    root.mkdir(parents=True, exist_ok=True)
    name = f"{step:0{STEP_DIGITS}d}"
    tmp = root / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    write(tmp)
    final = root / name
    if final.exists():  # left by a run killed between this rename and the link swap
        trash = root / f".old-{name}-{os.getpid()}"
        os.replace(final, trash)
        shutil.rmtree(trash, ignore_errors=True)
    os.replace(tmp, final)
    link_tmp = root / f".last-{os.getpid()}"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    link_tmp.symlink_to(name)
    os.replace(link_tmp, root / "last")
    return final


def remove_partial(out: str | Path) -> list[str]:
    """Delete what a killed run left half-written (``checkpoints/.tmp-*``, ``.old-*``,
    ``.last-*``); complete checkpoints and ``last`` are untouched. Returns the names removed."""
    root = checkpoints_dir(out)
    gone = []
    for p in sorted(root.glob(".*")):
        if p.name.startswith((".tmp-", ".old-", ".last-")):
            if p.is_symlink() or p.is_file():
                p.unlink()
            else:
                shutil.rmtree(p, ignore_errors=True)
            gone.append(p.name)
    return gone


def save_state(folder: Path, state: dict[str, Any], train_state: dict[str, Any]) -> None:
    torch.save(state, folder / "ppo_state.pt")
    (folder / "train_state.json").write_text(json.dumps(train_state, indent=2) + "\n")


def load_state(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    state = torch.load(folder / "ppo_state.pt", weights_only=False)
    train_state = json.loads((folder / "train_state.json").read_text())
    return state, train_state


def truncate_log(path: Path, last_iteration: int) -> None:
    """Keep the log lines of iterations ≤ ``last_iteration`` (atomic rewrite) for a resume."""
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= last_iteration:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            continue  # a line cut by a kill
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(k + "\n" for k in keep))
    os.replace(tmp, path)
