"""Atomic checkpoints of a fine-tuning run.

Layout under the run's folder::

    reference/pretrained_model/        the BC policy the run started from (frozen BC, processors)
    checkpoints/<step>/pretrained_model/   the actor, a teleop_lstm folder (policy:PATH reads it)
    checkpoints/<step>/ppo_state.pt    critic, optimisers, critic normaliser, curriculum, RNG
    checkpoints/<step>/finetune_config.json, train_state.json
    checkpoints/last -> <step>         symlink to the newest complete checkpoint
    train_log.jsonl                    one JSON line per iteration
    run.json                           what the run was started from: the policy's path and
                                       SHA-256, and the config (written before anything else)

A checkpoint is written into a hidden temporary folder and renamed into place (one atomic
rename), then ``last`` is replaced by an atomic symlink swap; a kill -9 at any moment therefore
leaves ``last`` pointing at a complete checkpoint.

The folder belongs to its run (:func:`claim_run`): a start from another policy is refused
(``--overwrite`` replaces the run), and ``reference/`` is only ever the policy of ``run.json``.
Every file is checked from its header before the run starts (:func:`check_checkpoint`,
:func:`resume_point`): a damaged checkpoint is named with the newest intact one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from finetune.config import FinetuneConfig
from teleop_data.fileio import (
    FileProblem,
    atomic_write,
    check_safetensors,
    check_torch_file,
    read_json,
)

STEP_DIGITS = 9
RUN_FILE = "run.json"
PRETRAINED_JSON = ("config.json", "policy_preprocessor.json", "policy_postprocessor.json")
RUN_PARTS = ("checkpoints", "reference", RUN_FILE, "finetune_config.json", "train_log.jsonl")
"""What a run writes into its folder (``--overwrite`` removes these and nothing else)."""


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


# ----------------------------------------------------------------------------- checks
def check_pretrained(folder: Path, todo: str) -> None:
    """A ``pretrained_model`` folder from its files' headers: the JSON files parse as objects,
    ``model.safetensors`` and every other ``.safetensors`` file is whole (FileProblem)."""
    for name in PRETRAINED_JSON:
        read_json(folder / name, todo)
    check_safetensors(folder / "model.safetensors", todo)
    for p in sorted(folder.glob("*.safetensors")):
        check_safetensors(p, todo)


def check_checkpoint(folder: Path, todo: str = "") -> None:
    """Every file of checkpoint ``folder`` from its header, within a second: the actor folder,
    ``ppo_state.pt`` (a complete archive), ``train_state.json`` and ``finetune_config.json``
    (FileProblem naming the first damaged file)."""
    check_pretrained(folder / "pretrained_model", todo)
    check_torch_file(folder / "ppo_state.pt", todo)
    ts_path = folder / "train_state.json"
    ts = read_json(ts_path, todo)
    if not all(isinstance(ts.get(k), int) and ts[k] >= 0 for k in ("iteration", "steps")):
        raise FileProblem(ts_path, "lacks the integers 'iteration' and 'steps'", todo)
    cfg_path = folder / "finetune_config.json"
    try:
        FinetuneConfig.from_dict(read_json(cfg_path, todo))
    except (ValueError, TypeError) as e:
        if isinstance(e, FileProblem):
            raise
        raise FileProblem(cfg_path, f"is not a finetune-ppo config ({e})", todo) from None


def step_folders(out: str | Path) -> list[Path]:
    """The checkpoint folders ``checkpoints/<step>`` of a run, newest first."""
    root = checkpoints_dir(out)
    found = [p for p in root.glob("[0-9]" * STEP_DIGITS) if p.is_dir()] if root.is_dir() else []
    return sorted(found, key=lambda p: p.name, reverse=True)


def _newest_intact(out: Path, below: str | None = None) -> Path | None:
    for p in step_folders(out):
        if below is not None and p.name >= below:
            continue
        try:
            check_checkpoint(p)
        except FileProblem:
            continue
        return p
    return None


def resume_point(out: str | Path, say: Callable[[str], None] = print) -> Path:
    """The checkpoint ``--resume out`` continues from, every file checked: ``checkpoints/last``;
    if ``last`` dangles, the newest intact checkpoint (``say`` tells). FileProblem for a damaged
    ``last`` (naming the newest intact one), FileNotFoundError when there is nothing at all."""
    out = Path(out)
    link = checkpoints_dir(out) / "last"
    if not link.is_symlink() and not link.exists():
        older = _newest_intact(out)
        if older is None:
            raise FileNotFoundError(
                f"{out}: no checkpoints/last to resume from (expected {link} → checkpoints/<step>)"
            )
        say(f"{link} is missing; resuming from {older.name}, the newest intact checkpoint")
        return older
    if not link.exists():
        older = _newest_intact(out)
        if older is None:
            raise FileProblem(
                link,
                f"points at {os.readlink(link)}, which is missing, and no intact checkpoint is "
                "left",
                "start afresh with --policy and --overwrite",
            )
        say(
            f"{link} points at {os.readlink(link)}, which is missing; resuming from "
            f"{older.name}, the newest intact checkpoint"
        )
        return older
    target = link.resolve()
    try:
        check_checkpoint(target)
    except FileProblem as e:
        older = _newest_intact(out, below=target.name)
        todo = (
            f"{older.name} is intact: move {target} away, then --resume {out} continues from it"
            if older is not None
            else "no older checkpoint is intact: start afresh with --policy and --overwrite"
        )
        line = f"checkpoint {target.name} is damaged ({e.path} {e.problem}); {todo}"
        raise FileProblem(e.path, e.problem, todo, message=line) from None
    return target


# ----------------------------------------------------------------------------- ownership
def policy_digest(folder: str | Path) -> str:
    """SHA-256 of a ``pretrained_model`` folder: every file's name and bytes, in name order."""
    h = hashlib.sha256()
    folder = Path(folder)
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(p.relative_to(folder).as_posix().encode() + b"\0")
        with p.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def claim_run(out: Path, policy: str, digest: str, config: dict, overwrite: bool) -> None:
    """Make ``out`` the folder of a new run from ``policy`` (SHA-256 ``digest``): refuse
    (FileExistsError) a folder that holds checkpoints, or was started from another policy, unless
    ``overwrite`` (then the run's own files, :data:`RUN_PARTS`, are removed first); then write
    ``run.json`` before anything else."""
    out = Path(out)
    if overwrite:
        clear_run(out)
    elif checkpoints_dir(out).exists():
        raise FileExistsError(
            f"{out} already holds checkpoints: continue it with --resume {out}, start it afresh "
            "with --overwrite, or choose another --out"
        )
    else:
        _check_owner(out, policy, digest)
    record = {
        "policy": str(Path(policy).absolute()),
        "policy_sha256": digest,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": config,
    }
    atomic_write(out / RUN_FILE, (json.dumps(record, indent=2) + "\n").encode())


def _check_owner(out: Path, policy: str, digest: str) -> None:
    """FileExistsError when ``out`` was started from another policy than ``digest``."""
    todo = "choose another --out, or pass --overwrite to replace that run"
    run, ref = out / RUN_FILE, out / "reference" / "pretrained_model"
    if run.exists():
        try:
            rec = read_json(run, todo)
        except FileProblem as e:
            raise FileExistsError(str(e)) from None
        theirs, what = rec.get("policy_sha256"), f"{rec.get('policy')}"
    elif ref.is_dir():
        theirs, what = policy_digest(ref), f"the policy in {ref}"
    else:
        return
    if theirs != digest:
        raise FileExistsError(
            f"{out} belongs to a run from another policy ({what}, sha256 {str(theirs)[:12]}…; "
            f"--policy {policy} is {digest[:12]}…): {todo}"
        )


def clear_run(out: Path) -> list[str]:
    """Remove the files a run writes into ``out`` (:data:`RUN_PARTS`); the names removed."""
    gone = []
    for name in RUN_PARTS:
        p = Path(out) / name
        if p.is_symlink() or p.is_file():
            p.unlink()
        elif p.is_dir():
            shutil.rmtree(p)
        else:
            continue
        gone.append(name)
    return gone


def copy_reference(policy_dir: str | Path, out: str | Path, digest: str | None = None) -> Path:
    """Copy the BC ``pretrained_model`` folder to ``out/reference/pretrained_model`` (once,
    atomically); returns it. An existing copy is kept only if it is this policy (SHA-256
    ``digest``, computed when None); another policy's is refused (FileExistsError)."""
    dest = Path(out) / "reference" / "pretrained_model"
    if dest.is_dir():
        digest = digest or policy_digest(policy_dir)
        theirs = policy_digest(dest)
        if theirs != digest:
            raise FileExistsError(
                f"{dest} holds another policy (sha256 {theirs[:12]}…) than {policy_dir} "
                f"({digest[:12]}…): choose another --out, or pass --overwrite to replace that run"
            )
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
    """(``ppo_state.pt``, ``train_state.json``) of a checkpoint; FileProblem for a damaged one."""
    todo = "use an earlier checkpoint (move this one away)"
    path = folder / "ppo_state.pt"
    check_torch_file(path, todo)
    try:
        state = torch.load(path, weights_only=False)
    except Exception as e:  # unpickling: any error means the file is not what save_state wrote
        raise FileProblem(path, f"does not load ({type(e).__name__}: {e})", todo) from None
    if not isinstance(state, dict):
        raise FileProblem(path, f"holds a {type(state).__name__}, not a state dict", todo)
    return state, read_json(folder / "train_state.json", todo)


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
