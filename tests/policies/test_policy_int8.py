"""``inference_dtype="int8"``: the quantised select_action path against the fp32 one."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot_policy_teleop_lstm.int8_kernel import dequantize_rows, quantize_rows
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
from policy_helpers import make_config, random_frames

REL_MAX = 0.05
"""Tolerance: max |int8 − fp32| over every action of the window, relative to the std of the fp32
actions (seeded random init; measured 0.001–0.023 on the configurations below with int16
activations and an fp32 head, 0.005–0.047 with the former int8 activations and head)."""
REL_MEAN = 0.01
"""Tolerance: mean |int8 − fp32| relative to the same std (measured 0.0003–0.0047; formerly
0.0013–0.011)."""
REL_ACT = 0.002
"""Tolerance: max |int8 − fake-quantised fp32| relative to the same std, where the fp32 model
carries the int8 path's rounded weights: what the int16 activations and the int32 arithmetic add
(measured 0.00001–0.00013 on the configurations; int8 activations gave 0.002–0.033)."""


def rollout(policy: TeleopLSTMPolicy, frames: list[dict], dtype: str) -> torch.Tensor:
    """select_action from reset() over ``frames`` with ``dtype`` → (B, T, 28)."""
    policy.config.inference_dtype = dtype
    policy.reset()
    with torch.inference_mode():
        return torch.stack([policy.select_action(f) for f in frames], dim=1)


@pytest.mark.parametrize(
    "kw",
    [
        {"tiny": False},
        {"tiny": True},
        {"tiny": True, "lstm_layers": 2, "activation": "gelu"},
        {"tiny": True, "history": 1, "activation": "silu"},
        {"tiny": True, "action_mode": "relative", "relative_action_scale": 1.0},
        {"tiny": True, "prev_action_input": False},
        {"tiny": False, "effort_input": True, "disturbance_input": True},
        {"tiny": True, "ik_input": True, "action_mode": "ik_residual", "disturbance_input": True},
    ],
    ids=[
        "default",
        "tiny",
        "2-layer-gelu",
        "history1-silu",
        "relative",
        "no-prev-action",
        "default-effort",
        "ik-residual",
    ],
)
def test_int8_actions_match_fp32_within_tolerance(kw: dict) -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(**kw)).eval()
    frames = random_frames(40, batch=2, seed=1)
    ref = rollout(policy, frames, "float32")
    q = rollout(policy, frames, "int8")
    assert q.shape == ref.shape and q.dtype == torch.float32
    std = ref.std().item()
    dev = (q - ref).abs()
    assert dev.max().item() <= REL_MAX * std, (dev.max().item(), std)
    assert dev.mean().item() <= REL_MEAN * std, (dev.mean().item(), std)


def _int8_weight_names(policy: TeleopLSTMPolicy) -> list[str]:
    """The weight matrices the int8 path rounds to int8 (the encoders' first layers and the
    head stay fp32)."""
    names = []
    for enc in ("vr_encoder", "proprio_encoder", "task_encoder", "trunk"):
        lins = [i for i, m in enumerate(getattr(policy, enc)) if isinstance(m, torch.nn.Linear)]
        names += [f"{enc}.{i}.weight" for i in lins[enc != "trunk" :]]
    return names + [n for n, _ in policy.lstm.named_parameters(prefix="lstm") if "weight" in n]


@pytest.mark.parametrize(
    "kw",
    [{"tiny": False}, {"tiny": True, "lstm_layers": 2, "activation": "gelu"}],
    ids=["default", "2-layer-gelu"],
)
def test_int8_error_is_the_weight_rounding(kw: dict) -> None:
    """With the int8 path's rounded weights put into the fp32 model, the two agree to REL_ACT:
    the int16 activations add (almost) nothing to the weights' error."""
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(**kw)).eval()
    frames = random_frames(40, batch=2, seed=1)
    q = rollout(policy, frames, "int8")
    params = dict(policy.named_parameters())
    with torch.no_grad():
        for name in _int8_weight_names(policy):
            w = params[name]
            w.copy_(dequantize_rows(*quantize_rows(w), w.shape[1]))
    ref = rollout(policy, frames, "float32")
    dev = (q - ref).abs().max().item()
    assert dev <= REL_ACT * ref.std().item(), (dev, ref.std().item())


def test_int8_keeps_the_select_action_semantics() -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(inference_dtype="int8")).eval()
    frames = random_frames(6, seed=2)
    first = rollout(policy, frames, "int8")
    assert policy.carry is not None and policy.carry.h.shape == (1, 2, 24)
    again = rollout(policy, frames, "int8")
    assert torch.equal(first, again)  # reset() forgets the state: same episode, same actions
    c = policy.carry
    chunk = policy.predict_action_chunk(frames[0])
    assert chunk.shape == (2, 1, 28) and policy.carry is c
    with pytest.raises(ValueError, match="batch size"):
        policy.select_action(random_frames(1, batch=3)[0])
    # The carry is the fp32 path's: switching dtype mid-episode continues the same state.
    policy.reset()
    with torch.inference_mode():
        policy.select_action(frames[0])
        policy.config.inference_dtype = "float32"
        mixed = policy.select_action(frames[1])
    assert (mixed - first[:, 1]).abs().max().item() <= REL_MAX * first.std().item()


def test_weights_are_requantised_when_they_change() -> None:
    torch.manual_seed(0)
    # absolute actions: a unit of head bias is a unit of the normalised action
    policy = TeleopLSTMPolicy(make_config(inference_dtype="int8", action_mode="absolute")).eval()
    frames = random_frames(3, seed=3)
    before = rollout(policy, frames, "int8")
    with torch.no_grad():
        policy.head[1].bias.add_(1.0)  # in place: the copy is stale
    after = rollout(policy, frames, "int8")
    assert (after - before - 1.0).abs().max().item() < 0.05
    policy.load_state_dict({k: v.clone() for k, v in policy.state_dict().items()}, assign=True)
    assert policy._int8 is None


def test_quantize_rows_round_trip_error_is_half_a_step() -> None:
    g = torch.Generator().manual_seed(0)
    w = torch.randn(37, 70, generator=g)
    w[3] = 0.0  # an all-zero row keeps a finite scale
    q, s = quantize_rows(w)
    assert q.shape == (40, 96) and q.dtype == np.int8 and np.abs(q).max() <= 127
    assert not q[37:].any() and not q[:, 70:].any()  # padding is zero
    err = (dequantize_rows(q, s, 70) - w).abs()
    assert (err <= torch.from_numpy(s)[:, None] / 2 + 1e-7).all()


def test_saved_int8_config_reloads_and_weights_stay_fp32(tmp_path) -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(inference_dtype="int8")).eval()
    frames = random_frames(4, seed=4)
    out = rollout(policy, frames, "int8")
    policy.save_pretrained(tmp_path)
    loaded = TeleopLSTMPolicy.from_pretrained(tmp_path, strict=True).eval()
    assert loaded.config.inference_dtype == "int8"
    a, b = policy.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(b[k].dtype == torch.float32 for k in b)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(rollout(loaded, frames, "int8"), out)


@pytest.mark.parametrize("value", ["bf16", "fp32", "", None])
def test_inference_dtype_is_validated(value: object) -> None:
    with pytest.raises(ValueError, match=r"inference_dtype must be one of float32, int8"):
        make_config(inference_dtype=value)
