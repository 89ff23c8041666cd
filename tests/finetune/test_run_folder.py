"""finetune-ppo's --out belongs to its run (issue #26): a start from another policy is refused or
replaced with --overwrite, a failed start leaves nothing behind, every damaged file is one line
at the start (naming the newest intact checkpoint), and SIGINT ends the run as SIGTERM does."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import make_tiny_policy_folder

from finetune import checkpoint as ckpt
from finetune.cli import main

PER_ITER = 2 * 32


def args(policy: Path, out: Path, steps: int = 2 * PER_ITER) -> list[str]:
    return [
        "--policy", str(policy), "--out", str(out), "--steps", str(steps),
        "--num-envs", "2", "--steps-per-env", "32", "--sequence-length", "8",
        "--checkpoint-every", "1", "--env", "vector", "--quiet",
        "--set", "env.randomization=false", "--set", "critic.warmup_max_iterations=1",
    ]  # fmt: skip


def one_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("finetune-ppo: ") and "Traceback" not in err[0]
    return err[0]


@pytest.fixture(scope="module")
def other_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_policy_folder(tmp_path_factory.mktemp("other") / "pretrained_model", seed=1)


@pytest.fixture(scope="module")
def done_run(tiny_policy: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished two-iteration run (checkpoints 000000064 and 000000128)."""
    out = tmp_path_factory.mktemp("done") / "run"
    assert main(args(tiny_policy, out)) == 0
    return out


def copy_of(run: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "run"
    shutil.copytree(run, dest, symlinks=True)
    return dest


def test_start_from_another_policy_refused_then_overwritten(
    tiny_policy: Path, other_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "run"
    # what a start from tiny_policy leaves when it is killed before its first checkpoint
    ckpt.claim_run(out, str(tiny_policy), ckpt.policy_digest(tiny_policy), {}, overwrite=False)
    ckpt.copy_reference(tiny_policy, out)
    before = (out / "reference" / "pretrained_model" / "model.safetensors").read_bytes()
    assert main(args(other_policy, out, PER_ITER)) == 2
    line = one_line(capsys)
    assert f"{out} belongs to a run from another policy ({tiny_policy.absolute()}" in line
    assert "--overwrite" in line
    ref = out / "reference" / "pretrained_model"
    assert (ref / "model.safetensors").read_bytes() == before  # nothing touched
    assert not (out / "checkpoints").exists()

    assert main([*args(other_policy, out, PER_ITER), "--overwrite"]) == 0
    digest = ckpt.policy_digest(other_policy)
    assert ckpt.policy_digest(ref) == digest
    run = json.loads((out / "run.json").read_text())
    assert run["policy"] == str(other_policy.absolute()) and run["policy_sha256"] == digest
    assert run["config"]["policy"] == str(other_policy)


def test_copy_reference_refuses_another_policy(
    tiny_policy: Path, other_policy: Path, tmp_path: Path
) -> None:
    ckpt.copy_reference(tiny_policy, tmp_path)
    assert ckpt.copy_reference(tiny_policy, tmp_path).is_dir()  # the same policy: kept
    with pytest.raises(FileExistsError, match="holds another policy"):
        ckpt.copy_reference(other_policy, tmp_path)


def test_damaged_policy_refused_before_anything_is_written(
    tiny_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(tiny_policy, bad)
    with (bad / "model.safetensors").open("r+b") as f:
        f.truncate(5000)
    out = tmp_path / "run"
    assert main(args(bad, out)) == 2
    line = one_line(capsys)
    assert f"{bad / 'model.safetensors'}: is truncated (5000 bytes" in line
    assert not out.exists()  # refused before anything was written


def test_failed_start_leaves_nothing_that_blocks_the_next(
    tiny_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(tiny_policy, bad)
    config = json.loads((bad / "config.json").read_text())
    config["lstm_hidden"] = 20  # whole files, but the weights do not fit the model
    (bad / "config.json").write_text(json.dumps(config))
    out = tmp_path / "run"
    assert main(args(bad, out, PER_ITER)) == 2
    line = one_line(capsys)
    assert f"{bad}: does not load" in line
    assert sorted(p.name for p in out.iterdir()) == []
    assert main(args(tiny_policy, out, PER_ITER)) == 0  # a good policy starts in the same folder


@pytest.mark.parametrize(
    ("damage", "expect"),
    [
        ("ppo_state.pt:1000", "ppo_state.pt is truncated or not a torch file (1000 bytes)"),
        ("ppo_state.pt:0", "ppo_state.pt is empty"),
        ("pretrained_model/model.safetensors:4000", "model.safetensors is truncated (4000 bytes"),
        ("train_state.json", "train_state.json is not valid JSON (Invalid control character"),
        ("finetune_config.json", "finetune_config.json is not valid JSON"),
    ],
)
def test_damaged_checkpoint_names_the_intact_one(
    done_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, damage: str, expect: str
) -> None:
    out = copy_of(done_run, tmp_path)
    last = out / "checkpoints" / "000000128"
    name, _, size = damage.partition(":")
    if size:
        with (last / name).open("r+b") as f:
            f.truncate(int(size))
    else:
        (last / name).write_bytes(b'{"it\x01')
    assert main(["--resume", str(out), "--steps", str(4 * PER_ITER), "--quiet"]) == 2
    line = one_line(capsys)
    assert line.startswith(f"finetune-ppo: checkpoint 000000128 is damaged ({last}/")
    assert expect in line
    assert f"000000064 is intact: move {last} away, then --resume {out} continues from it" in line


def test_damaged_reference_named(
    done_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = copy_of(done_run, tmp_path)
    weights = out / "reference" / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:3000])
    assert main(["--resume", str(out), "--steps", str(4 * PER_ITER), "--quiet"]) == 2
    line = one_line(capsys)
    assert f"{weights}: is truncated (3000 bytes" in line and "--overwrite" in line


def test_resume_steps_below_done_and_nothing_left(
    done_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = copy_of(done_run, tmp_path)
    assert main(["--resume", str(out), "--steps", "64", "--quiet"]) == 2
    assert one_line(capsys) == (
        f"finetune-ppo: --steps 64 is below the 128 steps {out} has done already (checkpoint "
        "000000128): give --steps above 128 to train on"
    )
    assert main(["--resume", str(out), "--quiet"]) == 0
    assert one_line(capsys) == (
        f"finetune-ppo: {out} has done its 128 steps (checkpoint 000000128): nothing to do; "
        "give --steps above 128 to train on"
    )


def test_dangling_last_resumes_from_the_newest_intact(
    done_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = copy_of(done_run, tmp_path)
    shutil.rmtree(out / "checkpoints" / "000000128")
    assert main(["--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    link = out / "checkpoints" / "last"
    assert f"{link} points at 000000128, which is missing; resuming from 000000064" in err
    assert ckpt.last_checkpoint(out).name == "000000128"
    ckpt.check_checkpoint(ckpt.last_checkpoint(out))
    state = json.loads((ckpt.last_checkpoint(out) / "train_state.json").read_text())
    assert state == {"iteration": 2, "steps": 128}


def test_sigint_keeps_the_state_in_one_line(tiny_policy: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "finetune.cli", *args(tiny_policy, out, 100 * PER_ITER)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    link = out / "checkpoints" / "last"
    deadline = time.monotonic() + 240
    while not link.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read()[-2000:]
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    kept = ckpt.last_checkpoint(out)
    assert lines[0] == (
        f"finetune-ppo: stopped by SIGINT; kept checkpoint {kept.name} in {out}; continue with "
        f"finetune-ppo --resume {out}"
    )
    ckpt.check_checkpoint(kept)  # whole


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ("afile", "--out: {t}/afile is a file, not a folder; choose another --out"),
        ("afile/run", "--out: {t}/afile/run cannot be made: {t}/afile is a file, not a folder; "
         "choose another --out"),
    ],
)  # fmt: skip
def test_unusable_out_refused_at_the_start(
    tiny_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture, out: str, message: str
) -> None:
    (tmp_path / "afile").write_text("keep me")
    assert main(args(tiny_policy, tmp_path / out)) == 2
    assert one_line(capsys) == "finetune-ppo: " + message.format(t=tmp_path)
    assert (tmp_path / "afile").read_text() == "keep me"
