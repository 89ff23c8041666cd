"""The plugin stands alone: nothing in ``policies/`` imports the root project, and its wheel,
installed into a fresh virtual environment with only its declared dependencies, imports without
MuJoCo and trains with ``lerobot-train --policy.type=teleop_lstm``.

The fresh environment is made offline from uv's cache: ``uv sync --locked --package
lerobot_policy_teleop_lstm --no-install-package lerobot_policy_teleop_lstm`` into a new folder
(``UV_PROJECT_ENVIRONMENT``) installs exactly the plugin's declared dependency closure at the
lock's versions (no root project, no MuJoCo), then ``uv pip install --no-deps`` adds the built
wheel. uv links the files from its cache (hardlinks on the same file system), so this takes
seconds; ``uv pip install`` of the wheel with its dependencies would need the index pages, which
an offline machine does not have.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from policy_helpers import REPO_ID, tiny_cli_flags

REPO_ROOT = Path(__file__).resolve().parents[2]
PLUGIN_SRC = REPO_ROOT / "policies" / "src"
DIST = "lerobot_policy_teleop_lstm"
ROOT_PACKAGES = ("teleop_data", "recorders", "conversions", "finetune", "benchmarks", "tests")
"""Top-level packages of the root project (and its checkout): none may be imported by the plugin."""

WHEEL_FILES = {
    "teleop_lstm_constants.py",
    f"{DIST}/__init__.py",
    f"{DIST}/configuration_teleop_lstm.py",
    f"{DIST}/modeling_teleop_lstm.py",
    f"{DIST}/processor_teleop_lstm.py",
    f"{DIST}/int8_kernel.py",
    f"{DIST}/int8_step.c",
    f"{DIST}/video_probe.py",
    f"{DIST}/windows.py",
}


def _imported_roots(path: Path) -> set[str]:
    """Top-level names that ``path`` imports (absolute imports and import_module("...") calls)."""
    roots: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None))
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            roots.add(node.args[0].value.split(".")[0])
    return roots


def test_nothing_in_policies_imports_the_root_project() -> None:
    sources = sorted(PLUGIN_SRC.rglob("*.py"))
    assert len(sources) >= 6, sources
    offenders = {
        str(p.relative_to(REPO_ROOT)): sorted(_imported_roots(p) & set(ROOT_PACKAGES))
        for p in sources
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"policies/ must not import the root project: {offenders}"


def test_the_import_scanner_sees_every_kind_of_import(tmp_path: Path) -> None:
    """The scanner above is not blind: it finds each form of import it is meant to catch."""
    f = tmp_path / "m.py"
    f.write_text(
        "import teleop_data.robot\n"
        "from recorders import cli\n"
        "def g():\n"
        "    from conversions.dataset import x\n"
        "    importlib.import_module('finetune.ppo')\n"
        "from . import sibling\n"
    )
    assert _imported_roots(f) == {"teleop_data", "recorders", "conversions", "finetune"}


def test_constants_module_is_pure_python_and_the_core_uses_it() -> None:
    """The core's contract takes the policy's half from the plugin: one definition."""
    import teleop_lstm_constants as k

    import teleop_data.contract as contract
    import teleop_data.robot as robot

    assert _imported_roots(Path(k.__file__)) == {"__future__"}
    assert robot.ARM_JOINTS is k.ARM_JOINTS and contract.ARM_JOINTS is k.ARM_JOINTS
    assert len(k.ARM_JOINTS) == 14 and k.ARM_JOINTS[0] == "left_shoulder_pitch_joint"
    assert k.ARM_JOINTS[7] == "right_shoulder_pitch_joint"
    for name in ("OBS_VR", "OBS_STATE", "OBS_TASK", "ACTION", "POLICY_INPUTS", "TASKS"):
        assert getattr(contract, name) is getattr(k, name), name
    for key, dim in k.POLICY_FEATURE_DIMS.items():
        assert contract.FEATURE_DIMS[key] == dim, key
    assert (k.VR_DIM, k.STATE_DIM, k.TASK_DIM, k.ACTION_DIM) == (14, 28, 6, 28)


def _uv() -> str:
    uv = shutil.which("uv")
    if uv is None:
        pytest.skip("uv is not on PATH (the wheel test builds and installs with uv)")
    return uv


def _python() -> str:
    """The interpreter for the fresh environment: $UV_PYTHON, else this venv's base Python."""
    return os.environ.get("UV_PYTHON") or str(
        Path(sys.base_prefix) / "bin" / f"python{sys.version_info[0]}.{sys.version_info[1]}"
    )


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert proc.returncode == 0, f"{' '.join(cmd)} → {proc.returncode}\n{proc.stderr[-4000:]}"
    return proc


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(wheel, venv folder): the built plugin wheel installed alone in a fresh environment."""
    uv = _uv()
    tmp = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env |= {"UV_PYTHON": _python(), "UV_OFFLINE": "1", "UV_NO_PROGRESS": "1"}
    _run(
        [uv, "build", "--package", DIST, "--wheel", "-o", str(tmp / "dist"), str(REPO_ROOT)],
        env=env,
        cwd=REPO_ROOT,
    )
    (wheel,) = (tmp / "dist").glob(f"{DIST}-*.whl")
    venv = tmp / "venv"
    _run(
        [uv, "sync", "--locked", "--package", DIST, "--no-dev", "--no-install-package", DIST],
        env=env | {"UV_PROJECT_ENVIRONMENT": str(venv)},
        cwd=REPO_ROOT,
    )
    _run([uv, "pip", "install", "--no-deps", "--python", str(venv / "bin" / "python"), str(wheel)])
    return wheel, venv


@pytest.mark.slow
def test_wheel_holds_the_plugin_and_no_test_fixtures(wheel_venv: tuple[Path, Path]) -> None:
    wheel, _ = wheel_venv
    names = {n for n in zipfile.ZipFile(wheel).namelist() if ".dist-info/" not in n}
    assert names == WHEEL_FILES, names ^ WHEEL_FILES
    meta = zipfile.ZipFile(wheel).read(
        next(n for n in zipfile.ZipFile(wheel).namelist() if n.endswith("METADATA"))
    )
    requires = re.findall(r"^Requires-Dist: (\S+)", meta.decode(), flags=re.M)
    assert sorted(r.split("[")[0].split("=")[0].split("<")[0].split(">")[0] for r in requires) == [
        "lerobot",
        "torch",
    ], requires


@pytest.mark.slow
def test_wheel_imports_without_the_core_or_mujoco(
    wheel_venv: tuple[Path, Path], tmp_path: Path
) -> None:
    _, venv = wheel_venv
    code = (
        "import importlib.util, sys\n"
        "absent = [m for m in ('mujoco', 'mink', 'teleop_data') if importlib.util.find_spec(m)]\n"
        "import lerobot_policy_teleop_lstm as p\n"
        "from lerobot_policy_teleop_lstm import modeling_teleop_lstm, processor_teleop_lstm\n"
        "from lerobot_policy_teleop_lstm import int8_kernel\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('mujoco', 'mink', 'teleop_data'))\n"
        "print('INSTALLED', absent, 'LOADED', loaded, 'FILE', p.__file__)\n"
        "print('TYPE', PreTrainedConfig.get_choice_class('teleop_lstm').__name__)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    out = _run([str(venv / "bin" / "python"), "-c", code], env=env, cwd=tmp_path).stdout
    assert "INSTALLED [] LOADED []" in out, out
    assert f"FILE {venv}" in out, out
    assert "TYPE TeleopLSTMConfig" in out, out


@pytest.mark.slow
def test_wheel_trains_with_lerobot_train(
    wheel_venv: tuple[Path, Path], synthetic_root: Path, tmp_path: Path
) -> None:
    _, venv = wheel_venv
    out = tmp_path / "bc"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env |= {
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
        "WANDB_MODE": "disabled",
    }
    cmd = [
        str(venv / "bin" / "lerobot-train"),
        "--policy.type=teleop_lstm",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={synthetic_root}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        "--steps=4",
        "--batch_size=2",
        "--save_freq=4",
        "--log_freq=2",
        "--num_workers=0",
        "--wandb.enable=false",
        *tiny_cli_flags(),
    ]
    proc = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "Traceback" not in log, log[:4000]  # LeRobot's video probe says one line at most
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", log)]
    assert len(losses) == 2 and all(0 <= x < 1e3 for x in losses), log[-2000:]
    ckpt = out / "checkpoints" / "000004" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "config.json").is_file()
    assert '"type": "teleop_lstm"' in (ckpt / "config.json").read_text()
