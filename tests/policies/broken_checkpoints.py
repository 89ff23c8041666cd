"""Broken and incompatible ``pretrained_model`` folders, each made from a good tiny teleop_lstm
checkpoint (imported by name from the policy tests; see conftest)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

MODEL = "model.safetensors"


def _copy(good: Path, dst: Path) -> Path:
    shutil.copytree(good, dst)
    return dst


def _other_policy_config(good: Path, dst: Path, kind: str) -> Path:
    """A LeRobot ``kind`` (act, diffusion) checkpoint trained on a converted dataset: it reads
    observation.state and observation.environment_state (config.json as LeRobot saves it; the
    weights are never reached, the check refuses the config first)."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    out = _copy(good, dst)
    inputs = {
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(28,)),
        "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(16,)),
    }
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(28,))}
    cls = {"act": ACTConfig, "diffusion": DiffusionConfig}[kind]
    cfg = cls(input_features=inputs, output_features=outputs, device="cpu")
    (out / "config.json").unlink()
    cfg._save_pretrained(out)
    return out


def _edit_config(good: Path, dst: Path, edit: Callable[[dict], None]) -> Path:
    out = _copy(good, dst)
    cfg = json.loads((out / "config.json").read_text())
    edit(cfg)
    (out / "config.json").write_text(json.dumps(cfg, indent=4))
    return out


def _truncate(good: Path, dst: Path, name: str) -> Path:
    out = _copy(good, dst)
    data = (out / name).read_bytes()
    (out / name).write_bytes(data[: len(data) // 2])
    return out


def _edit_tensors(good: Path, dst: Path, name: str, edit: Callable[[dict], None]) -> Path:
    out = _copy(good, dst)
    tensors = load_file(out / name)
    edit(tensors)
    save_file(tensors, out / name)
    return out


def _nan_first_weight(t: dict[str, torch.Tensor]) -> None:
    key = sorted(k for k in t if k.endswith("weight"))[0]
    t[key] = t[key].clone()
    t[key].view(-1)[3] = float("nan")


def _wrong_shape(t: dict[str, torch.Tensor]) -> None:
    key = "head.1.weight"
    t[key] = torch.zeros(t[key].shape[0], t[key].shape[1] + 1)


def _nan_std(t: dict[str, torch.Tensor]) -> None:
    t["observation.state.std"] = t["observation.state.std"].clone()
    t["observation.state.std"][5] = float("nan")


def _normalizer_file(folder: Path) -> str:
    (name,) = [p.name for p in folder.glob("policy_preprocessor_step_*normalizer*.safetensors")]
    return name


def make_broken(good: Path, root: Path, case: str) -> Path:
    """The ``case`` variant of the good checkpoint ``good``, written under ``root``."""
    dst = root / case / "pretrained_model"
    dst.parent.mkdir(parents=True)
    if case in ("act", "diffusion"):
        return _other_policy_config(good, dst, case)
    if case == "unknown_type":
        return _edit_config(good, dst, lambda c: c.update(type="no_such_policy"))
    if case == "wrong_action_dim":
        return _edit_config(good, dst, lambda c: c["output_features"]["action"].update(shape=[14]))
    if case == "truncated_config":
        return _truncate(good, dst, "config.json")
    if case == "truncated_weights":
        return _truncate(good, dst, MODEL)
    if case == "wrong_shape_weights":
        return _edit_tensors(good, dst, MODEL, _wrong_shape)
    if case == "nan_weights":
        return _edit_tensors(good, dst, MODEL, _nan_first_weight)
    if case == "nan_stats":
        return _edit_tensors(good, dst, _normalizer_file(good), _nan_std)
    raise ValueError(f"unknown case {case!r}; valid: {', '.join(CASES)}")


CASES: dict[str, str] = {
    "act": r"act policy.*observation\.environment_state.*not an input",
    "diffusion": r"diffusion policy.*observation\.environment_state.*not an input",
    "unknown_type": r"unknown policy type 'no_such_policy'.*teleop_lstm",
    "wrong_action_dim": r"action of shape \(14,\).*\(28,\)",
    "truncated_config": r"config\.json.*not valid JSON",
    "truncated_weights": r"cannot load .*model\.safetensors",
    "wrong_shape_weights": r"cannot load .*model\.safetensors.*head\.1\.weight",
    "nan_weights": r"model\.safetensors holds non-finite values",
    "nan_stats": r"normalisation statistics.*observation\.state\.std.*not finite",
}
"""Each broken case → a regular expression its one-line error must match."""
