"""``core="mlp"``, the "MLP instead of LSTM" ablation: the sequence forward equals the per-frame
step with carries handed through, ``select_action`` equals the sequence, the carry keeps the
LSTM's shapes (zeros), save/load is exact, old configs load as the LSTM, the parameter count
follows the formula, int8 is refused with the way out, and there is no memory beyond the
history window."""

from __future__ import annotations

import json

import pytest
import torch
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
from policy_helpers import TINY, make_config, random_frames, stack_frames


def context(policy: TeleopLSTMPolicy, f: dict[str, torch.Tensor]) -> torch.Tensor:
    return policy.context_input(f["observation.task"], f["observation.vr"], f["observation.hand"])


def stepped(policy: TeleopLSTMPolicy, frames: list[dict], carry=None):
    """``step_frame`` frame by frame from ``carry`` → (means (B, T, 28), previous-action inputs
    (B, T, 28), carries after each frame)."""
    means, prevs, carries = [], [], []
    for f in frames:
        b = f["observation.state"].shape[0]
        prevs.append(torch.zeros(b, 28) if carry is None else carry.last_action)
        m, carry = policy.step_frame(
            f["observation.vr"], f["observation.state"], context(policy, f), carry
        )
        means.append(m)
        carries.append(carry)
    return torch.stack(means, 1), torch.stack(prevs, 1), carries


def sequence(policy: TeleopLSTMPolicy, frames: list[dict], prev: torch.Tensor, carry=None):
    w = stack_frames(frames)
    return policy.sequence_mean(
        w["observation.vr"], w["observation.state"], context(policy, w), prev, carry
    )


@pytest.mark.parametrize(
    "kw",
    [{}, {"prev_action_input": True}, {"lstm_layers": 2, "action_mode": "absolute"}],
    ids=["default", "prev_action", "two_layers_absolute"],
)
def test_sequence_mean_equals_step_frame_with_handed_carries(kw: dict) -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(core="mlp", **kw)).eval()
    frames = random_frames(11, batch=3, seed=1)
    with torch.no_grad():
        means, prevs, carries = stepped(policy, frames)
        # one call over all frames from an episode start …
        seq, end = sequence(policy, frames, prevs)
        # … and in two calls, the second from the carry the step left after frame 6
        seq_b, _ = sequence(policy, frames[7:], prevs[:, 7:], carries[6])
    torch.testing.assert_close(seq, means, atol=1e-6, rtol=0)
    torch.testing.assert_close(seq_b, means[:, 7:], atol=1e-6, rtol=0)
    layers = policy.config.lstm_layers
    for c in (*carries, end):  # the LSTM's fields: zeros of the LSTM's shape
        assert c.h.shape == c.c.shape == (layers, 3, TINY["lstm_hidden"])
        assert not c.h.any() and not c.c.any()
    for a, b in zip(end, carries[-1], strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    with torch.no_grad():  # handed through unchanged: the very tensors of the given carry
        _, nxt = policy.step_frame(
            frames[0]["observation.vr"],
            frames[0]["observation.state"],
            context(policy, frames[0]),
            end,
        )
    assert nxt.h is end.h and nxt.c is end.c


def test_select_action_equals_the_sequence_last_frame() -> None:
    torch.manual_seed(2)
    policy = TeleopLSTMPolicy(make_config(core="mlp", prev_action_input=True)).eval()
    frames = random_frames(9, batch=2, seed=3)
    policy.reset()
    outs = torch.stack([policy.select_action(f) for f in frames], 1)
    prev = torch.cat([torch.zeros(2, 1, 28), outs[:, :-1]], 1)
    with torch.no_grad():
        seq, _ = sequence(policy, frames, prev)
    torch.testing.assert_close(outs[:, -1], seq[:, -1], atol=1e-6, rtol=0)
    torch.testing.assert_close(outs, seq, atol=1e-6, rtol=0)


def test_training_loss_backpropagates_through_the_mlp_core() -> None:
    torch.manual_seed(3)
    cfg = make_config(core="mlp")
    policy = TeleopLSTMPolicy(cfg).train()
    frames = random_frames(cfg.train_window, batch=4, seed=4)
    batch = stack_frames(frames)
    batch["action"] = torch.randn(4, cfg.train_window + 1, 28)
    loss, info = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and 0.0 < loss.item() and 0.0 < info["valid_frac"] <= 1.0
    assert policy.lstm is None
    for p in policy.mlp_core.parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0


def test_no_memory_beyond_the_history_window() -> None:
    """Without the previous-action input, frame t sees frames t − history + 1 … t (and the VR
    targets of t − 1): changing frame 0 changes the means of frames 0 … history − 1 only. The
    LSTM remembers it further."""
    frames = random_frames(10, batch=2, seed=5)
    other = [dict(f) for f in frames]
    other[0]["observation.state"] = frames[0]["observation.state"] + 1.0
    other[0]["observation.vr"] = frames[0]["observation.vr"].clone()
    other[0]["observation.vr"][:, :3] += 0.05
    h = make_config().history
    for core in ("mlp", "lstm"):
        torch.manual_seed(6)
        policy = TeleopLSTMPolicy(make_config(core=core, prev_action_input=False)).eval()
        with torch.no_grad():
            a, _, _ = stepped(policy, frames)
            b, _, _ = stepped(policy, other)
        diff = (a - b).abs().amax(dim=(0, 2))  # per frame
        assert (diff[:h] > 1e-4).all()
        if core == "mlp":
            assert torch.equal(a[:, h:], b[:, h:])
        else:
            assert (diff[h:] > 1e-6).all()


def test_save_from_pretrained_round_trip_is_exact(tmp_path) -> None:
    torch.manual_seed(7)
    policy = TeleopLSTMPolicy(make_config(core="mlp", lstm_layers=2)).eval()
    policy.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["core"] == "mlp"
    loaded = TeleopLSTMPolicy.from_pretrained(tmp_path, strict=True).eval()
    assert loaded.config.core == "mlp" and loaded.lstm is None
    sd = loaded.state_dict()
    assert any(k.startswith("mlp_core.") for k in sd) and not any(k.startswith("lstm.") for k in sd)
    ref = policy.state_dict()
    assert sd.keys() == ref.keys() and all(torch.equal(sd[k], ref[k]) for k in sd)
    frames = random_frames(6, seed=8)
    for p in (policy, loaded):
        p.reset()
    outs = [torch.stack([p.select_action(f) for f in frames], 1) for p in (policy, loaded)]
    assert torch.equal(outs[0], outs[1])


def test_a_config_without_the_field_loads_as_the_lstm(tmp_path) -> None:
    """Checkpoints saved before ``core`` existed: no key in config.json → the LSTM, strictly."""
    torch.manual_seed(9)
    policy = TeleopLSTMPolicy(make_config()).eval()
    policy.save_pretrained(tmp_path)
    cfg_path = tmp_path / "config.json"
    saved = json.loads(cfg_path.read_text())
    assert saved.pop("core") == "lstm"
    cfg_path.write_text(json.dumps(saved))
    loaded = TeleopLSTMPolicy.from_pretrained(tmp_path, strict=True).eval()
    assert loaded.config.core == "lstm" and isinstance(loaded.lstm, torch.nn.LSTM)
    frames = random_frames(5, seed=10)
    for p in (policy, loaded):
        p.reset()
    outs = [torch.stack([p.select_action(f) for f in frames], 1) for p in (policy, loaded)]
    assert torch.equal(outs[0], outs[1])


def test_an_unknown_core_names_the_valid_ones() -> None:
    with pytest.raises(
        ValueError, match=r"TeleopLSTMConfig\.core must be one of lstm, mlp, got 'gru'"
    ):
        make_config(core="gru")


def core_params(core: str, inp: int, hidden: int, layers: int) -> int:
    """Parameters of the core: an LSTM layer has 4 gates, each with input and recurrent
    weights and two biases, 4·H·(I + H) + 8·H; an MLP layer H·I + H (I: the trunk's width for
    the first layer, H for the others)."""
    total = 0
    for layer in range(layers):
        i = inp if layer == 0 else hidden
        total += 4 * hidden * (i + hidden) + 8 * hidden if core == "lstm" else hidden * i + hidden
    return total


@pytest.mark.parametrize(
    ("tiny", "layers"), [(True, 1), (True, 2), (False, 1)], ids=["tiny", "tiny_2", "default"]
)
def test_parameter_count_differs_by_the_formula(tiny: bool, layers: int) -> None:
    n = {}
    for core in ("lstm", "mlp"):
        p = TeleopLSTMPolicy(make_config(tiny=tiny, core=core, lstm_layers=layers))
        n[core] = sum(x.numel() for x in p.parameters())
    cfg = make_config(tiny=tiny)
    args = (cfg.trunk_dims[-1], cfg.lstm_hidden, layers)
    assert n["lstm"] - n["mlp"] == core_params("lstm", *args) - core_params("mlp", *args)
    if not tiny:  # 256 → 512: 1,576,960 LSTM parameters against 131,584
        assert (n["lstm"], n["mlp"]) == (2_494_072, 1_048_696)


def test_int8_is_refused_with_the_way_out() -> None:
    """The int8 kernel is LSTM-only: the first int8 select_action says to use float32."""
    cfg = make_config(core="mlp", inference_dtype="int8")
    assert not cfg.int8_capable and make_config().int8_capable
    policy = TeleopLSTMPolicy(cfg).eval()
    frame = random_frames(1, seed=11)[0]
    with pytest.raises(ValueError, match=r"core='mlp'.*use inference_dtype='float32'"):
        policy.select_action(frame)
    policy.config.inference_dtype = "float32"
    policy.reset()
    assert torch.isfinite(policy.select_action(frame)).all()


def test_the_lerobot_train_command_line_takes_the_core() -> None:
    """``lerobot-train --policy.type=teleop_lstm --policy.core=mlp`` parses into the config
    (the field of the registered dataclass), and a bad value is refused while parsing."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    base = ["--policy.type=teleop_lstm", "--dataset.repo_id=local/x", "--policy.device=cpu"]
    cfg = draccus.parse(TrainPipelineConfig, args=[*base, "--policy.core=mlp"])
    assert cfg.policy.type == "teleop_lstm" and cfg.policy.core == "mlp"
    assert draccus.parse(TrainPipelineConfig, args=base).policy.core == "lstm"
    with pytest.raises(draccus.utils.DecodingError):
        draccus.parse(TrainPipelineConfig, args=[*base, "--policy.core=gru"])
