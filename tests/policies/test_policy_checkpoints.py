"""``policy:PATH`` refuses broken or incompatible checkpoints before any episode, in one line;
picks the int8 path by default on CPU (float32, said once, where int8 cannot be built); keeps
stdout clean."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
from broken_checkpoints import CASES, make_broken

from teleop_data.controllers import PolicyController, make_controller, split_policy_spec
from teleop_data.policy_checkpoint import PolicyLoadError

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def broken(tiny_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("broken")
    return {case: make_broken(tiny_checkpoint, root, case) for case in CASES}


@pytest.mark.parametrize("case", list(CASES))
def test_a_broken_checkpoint_is_refused_in_one_line(
    case: str, broken: dict[str, Path], capfd: pytest.CaptureFixture
) -> None:
    with pytest.raises(PolicyLoadError, match=CASES[case]) as info:
        make_controller(f"policy:{broken[case]}")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"policy:{broken[case]}: "), msg
    assert isinstance(info.value, OSError)  # the CLIs' exit-1 class
    assert capfd.readouterr().out == ""


def test_the_good_checkpoint_loads_in_int8_quietly(
    tiny_checkpoint: Path, capfd: pytest.CaptureFixture
) -> None:
    """No suffix on CPU: the int8 path; nothing on stdout (LeRobot's "Loading weights…" line
    goes to the debug log)."""
    capfd.readouterr()
    ctrl = PolicyController(tiny_checkpoint)
    assert ctrl.config.inference_dtype == "int8" and ctrl.policy.config is ctrl.config
    assert ctrl.policy.carry is None  # the load-time probe left no state behind
    assert capfd.readouterr().out == ""
    assert PolicyController(tiny_checkpoint, inference_dtype="float32").config.inference_dtype == (
        "float32"
    )


def test_without_a_c_compiler_the_default_falls_back_to_float32_said_once(
    tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from lerobot_policy_teleop_lstm import int8_kernel

    import teleop_data.policy_checkpoint as ck

    monkeypatch.setenv("CC", "no-such-c-compiler")
    monkeypatch.setattr(ck, "_said_fp32_fallback", False)
    int8_kernel.load_library.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger=ck.__name__):
            first = PolicyController(tiny_checkpoint)
            second = PolicyController(tiny_checkpoint)
        assert first.config.inference_dtype == second.config.inference_dtype == "float32"
        said = [r.getMessage() for r in caplog.records if r.name == ck.__name__]
        assert len(said) == 1, said
        assert "rolling out in float32" in said[0] and "no-such-c-compiler" in said[0]
        with pytest.raises(PolicyLoadError, match="the first action failed.*C compiler"):
            PolicyController(tiny_checkpoint, inference_dtype="int8")  # asked for: an error
    finally:
        monkeypatch.undo()
        int8_kernel.load_library.cache_clear()


def test_an_mlp_core_checkpoint_rolls_out_in_float32_and_refuses_int8(
    tmp_path: Path, synthetic_meta, caplog: pytest.LogCaptureFixture
) -> None:
    """``core="mlp"`` has no int8 kernel: no suffix on CPU keeps float32 without a fallback
    warning; ``@int8`` is refused in one line that says to use float32."""
    import torch
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
    from policy_helpers import make_config

    import teleop_data.policy_checkpoint as ck

    torch.manual_seed(0)
    cfg = make_config(core="mlp")
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_meta.stats)
    for part in (TeleopLSTMPolicy(cfg), pre, post):
        part.save_pretrained(tmp_path)
    with caplog.at_level(logging.WARNING, logger=ck.__name__):
        ctrl = PolicyController(tmp_path)
    assert ctrl.config.core == "mlp" and ctrl.config.inference_dtype == "float32"
    assert not [r for r in caplog.records if r.name == ck.__name__]
    with pytest.raises(
        PolicyLoadError, match=r"first action failed.*use inference_dtype='float32'"
    ):
        PolicyController(tmp_path, inference_dtype="int8")


def test_an_unknown_suffix_names_the_valid_ones(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown suffix @fp16; valid suffixes: @float32, @int8"):
        split_policy_spec(f"policy:{tmp_path}@fp16")
    with pytest.raises(ValueError, match=r"unknown suffix @fp16"):
        make_controller(f"policy:{tmp_path}@fp16")
    at = tmp_path / "run@v2"
    at.mkdir()
    assert split_policy_spec(f"policy:{at}") == (str(at), None)  # an existing folder's name
    assert split_policy_spec(f"policy:{at}@int8") == (str(at), "int8")
    assert split_policy_spec("policy:a@b/model") == ("a@b/model", None)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_record_session_refuses_an_act_checkpoint_before_recording(
    broken: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "session"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from recorders.cli import record_main; sys.exit(record_main())",
            "--out",
            str(out),
            "--episodes",
            "1",
            "--status-interval",
            "0",
            "--controller",
            f"policy:{broken['act']}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(),
    )
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "act policy reads observation.environment_state" in lines[0], lines
    assert proc.stdout == ""
    assert not list(out.rglob("*.part")) and not list(out.rglob("*.mcap")), list(out.rglob("*"))


@pytest.mark.slow  # a second cold start of torch + LeRobot (~15 s idle); record-session's is kept
def test_evaluate_refuses_an_act_checkpoint_in_one_line(broken: dict[str, Path]) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "teleop_data.cli.evaluate",
            "--controller",
            f"policy:{broken['act']}",
            "--task",
            "door",
            "--episodes",
            "1",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(),
        cwd=REPO_ROOT,
    )
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("evaluate: error: policy:"), lines
    assert "act policy reads observation.environment_state" in lines[0]
    assert proc.stdout == ""
