"""TeleopLSTMPolicy: step-by-step = sequence, masking, burn-in, VR encoding, Gaussian head,
save/load."""

from __future__ import annotations

import math

import pytest
import torch
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import (
    TeleopLSTMPolicy,
    vr_encoding,
    vr_encoding_matrices,
)
from policy_helpers import make_config, random_frames, stack_frames


def closed_loop_window(policy: TeleopLSTMPolicy, frames: list[dict]) -> tuple[dict, torch.Tensor]:
    """Run ``select_action`` from ``reset()`` over ``frames``; return the window batch whose
    actions are the policy's own outputs (so the sequence forward sees the same previous
    actions) and those outputs (B, T, 28)."""
    policy.reset()
    outs = torch.stack([policy.select_action(f) for f in frames], dim=1)
    batch = stack_frames(frames)
    b, t = outs.shape[:2]
    batch["action"] = torch.cat([torch.full((b, 1, 28), 7.0), outs], dim=1)  # [0] is a pad
    batch["action_is_pad"] = torch.zeros(b, t + 1, dtype=torch.bool)
    batch["action_is_pad"][:, 0] = True
    batch["observation.state_is_pad"] = torch.zeros(b, t, dtype=torch.bool)
    return batch, outs


@pytest.mark.parametrize("tiny", [True, False], ids=["tiny", "default"])
def test_select_action_equals_sequence_forward(tiny: bool) -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(tiny=tiny)).eval()
    frames = random_frames(20, batch=2)
    batch, outs = closed_loop_window(policy, frames)
    with torch.no_grad():
        mean, valid = policy.sequence_outputs(batch)
    assert valid.all()  # the window starts at an episode start: every frame counts
    assert (mean - outs).abs().max().item() < 1e-5


@pytest.mark.parametrize(
    "kw",
    [
        {"action_mode": "relative"},
        {"prev_action_input": False},
        {"action_mode": "relative", "prev_action_input": False},
        {"effort_input": True},
        {"effort_input": True, "disturbance_input": True, "action_mode": "absolute"},
        {"ik_input": True, "action_mode": "ik_residual", "disturbance_input": True},
    ],
    ids=[
        "relative",
        "no_prev_action",
        "relative_no_prev",
        "effort",
        "effort_absolute",
        "ik_residual",
    ],
)
def test_options_keep_step_equal_to_sequence(kw: dict) -> None:
    torch.manual_seed(4)
    policy = TeleopLSTMPolicy(make_config(**kw)).eval()
    batch, outs = closed_loop_window(policy, random_frames(12, batch=2, seed=6))
    with torch.no_grad():
        mean, _ = policy.sequence_outputs(batch)
    assert (mean - outs).abs().max().item() < 1e-5


def test_relative_mode_loss_is_the_l2_of_the_relative_output() -> None:
    """In relative mode the joint error is weighted by (s_a / s_rel)²: the L2 of r."""
    torch.manual_seed(0)
    cfg = make_config(action_mode="relative", relative_action_scale=0.02)
    policy = TeleopLSTMPolicy(cfg).eval()
    with torch.no_grad():
        policy.rel_a_scale.copy_(torch.linspace(0.2, 0.6, 14))
    batch = training_batch(cfg.train_window)
    loss = policy.forward(batch)[0]
    with torch.no_grad():
        mean, valid = policy.sequence_outputs(batch)
    err = (mean - batch["action"][:, 1:]).square()
    w = torch.cat([(policy.rel_a_scale / 0.02).square(), torch.ones(14)])
    per_frame = (err * w).mean(-1)
    torch.testing.assert_close(loss, per_frame[valid].mean(), rtol=1e-5, atol=0)


def test_relative_mode_adds_the_measured_joints_back() -> None:
    """With a zero head the relative policy commands q* = q + (c_a − c_q): in normalised units
    a_n = s_q·q_n / s_a (the scales saved as buffers); the torques stay the head's (zero)."""
    policy = TeleopLSTMPolicy(make_config(action_mode="relative")).eval()
    with torch.no_grad():
        policy.rel_q_scale.copy_(torch.linspace(0.5, 2.0, 14))
        policy.rel_a_scale.copy_(torch.linspace(1.0, 3.0, 14))
        last = policy.head[-1]
        last.weight.zero_()
        last.bias.zero_()
    frame = random_frames(1, batch=3, seed=7)[0]
    with torch.no_grad():
        a = policy.select_action(frame)
    want = policy.rel_q_scale * frame["observation.state"][:, :14] / policy.rel_a_scale
    torch.testing.assert_close(a[:, :14], want, rtol=1e-6, atol=1e-6)
    assert torch.equal(a[:, 14:], torch.zeros(3, 14))
    with torch.no_grad():  # a unit of the joint output moves the target by relative_action_scale
        last.bias[:14] = 1.0
        policy.reset()
        b = policy.select_action(frame)
    step = (b - a)[:, :14] * policy.rel_a_scale
    torch.testing.assert_close(
        step, torch.full_like(step, policy.config.relative_action_scale), rtol=1e-5, atol=1e-6
    )


def test_relative_scales_come_from_the_conditioned_statistics(synthetic_meta) -> None:
    from lerobot_policy_teleop_lstm.processor_teleop_lstm import condition_stats

    cfg = make_config(action_mode="relative")
    policy = TeleopLSTMPolicy(cfg, dataset_stats=synthetic_meta.stats)
    stats = condition_stats(synthetic_meta.stats, cfg)
    torch.testing.assert_close(
        policy.rel_q_scale, torch.as_tensor(stats["observation.state"]["std"][:14])
    )
    torch.testing.assert_close(policy.rel_a_scale, torch.as_tensor(stats["action"]["std"][:14]))
    assert "rel_q_scale" in policy.state_dict()  # saved: rollout needs no dataset


def test_without_the_previous_action_input_actions_do_not_depend_on_it() -> None:
    torch.manual_seed(5)
    policy = TeleopLSTMPolicy(make_config(prev_action_input=False)).eval()
    batch, _ = closed_loop_window(policy, random_frames(10, batch=2, seed=8))
    other = dict(batch)
    other["action"] = batch["action"] + 3.0
    with torch.no_grad():
        m1, _ = policy.sequence_outputs(batch)
        m2, _ = policy.sequence_outputs(other)
    assert torch.equal(m1, m2)


def test_two_layer_lstm_step_equals_sequence() -> None:
    torch.manual_seed(1)
    policy = TeleopLSTMPolicy(make_config(lstm_layers=2)).eval()
    batch, outs = closed_loop_window(policy, random_frames(10, batch=3, seed=3))
    with torch.no_grad():
        mean, _ = policy.sequence_outputs(batch)
    assert (mean - outs).abs().max().item() < 1e-5


def test_leading_pads_start_the_episode_at_the_first_real_frame() -> None:
    """A window reaching back before the episode start (LeRobot pads by repeating the first
    frame) gives, on its real frames, exactly the closed-loop outputs from reset()."""
    torch.manual_seed(2)
    policy = TeleopLSTMPolicy(make_config()).eval()
    real = random_frames(8, batch=1, seed=4)
    batch, outs = closed_loop_window(policy, real)
    p = 4
    padded = {
        k: torch.cat([v[:, :1].expand(-1, p, -1), v], dim=1)
        for k, v in batch.items()
        if k.startswith("observation.") and not k.endswith("_is_pad")
    }
    padded["action"] = torch.cat([batch["action"][:, :1].expand(-1, p, -1), batch["action"]], 1)
    padded["action_is_pad"] = torch.cat(
        [torch.ones(1, p, dtype=torch.bool), batch["action_is_pad"]], 1
    )
    padded["observation.state_is_pad"] = torch.cat(
        [torch.ones(1, p, dtype=torch.bool), batch["observation.state_is_pad"]], 1
    )
    with torch.no_grad():
        mean, valid = policy.sequence_outputs(padded)
    assert valid[0].tolist() == [False] * p + [True] * 8
    assert (mean[:, p:] - outs).abs().max().item() < 1e-5


def training_batch(t: int, b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = stack_frames(random_frames(t, batch=b, seed=seed))
    batch["action"] = torch.randn(b, t + 1, 28, generator=g)
    batch["action_is_pad"] = torch.zeros(b, t + 1, dtype=torch.bool)
    batch["observation.state_is_pad"] = torch.zeros(b, t, dtype=torch.bool)
    return batch


def test_padded_frames_contribute_nothing_to_the_loss() -> None:
    torch.manual_seed(0)
    cfg = make_config()
    policy = TeleopLSTMPolicy(cfg).eval()
    t = cfg.train_window
    batch = training_batch(t)
    p = 3  # sample 0 reaches back before its episode start by 3 frames
    batch["observation.state_is_pad"][0, :p] = True
    batch["action_is_pad"][0, : p + 1] = True
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss)
    changed = {k: v.clone() for k, v in batch.items()}
    changed["action"][0, 1 : p + 1] += 100.0  # targets of the padded frames
    assert torch.equal(policy.forward(changed)[0], loss)
    changed["action"][0, p + 2] += 1.0  # target of a real frame
    assert not torch.equal(policy.forward(changed)[0], loss)
    # The per-sample loss sees the same mask.
    per = policy.forward(batch, reduction="none")[0]
    assert per.shape == (2,)


def test_burn_in_frames_of_mid_episode_windows_are_masked() -> None:
    torch.manual_seed(0)
    cfg = make_config(action_mode="absolute")  # the loss is then the plain L2 of the means
    policy = TeleopLSTMPolicy(cfg).eval()
    batch = training_batch(cfg.train_window)
    with torch.no_grad():
        _, valid = policy.sequence_outputs(batch)
    assert valid[:, : cfg.burn_in].sum() == 0 and valid[:, cfg.burn_in :].all()
    loss = policy.forward(batch)[0]
    with torch.no_grad():
        mean, _ = policy.sequence_outputs(batch)
    per_frame = (mean - batch["action"][:, 1:]).square().mean(-1)
    assert torch.allclose(loss, per_frame[:, cfg.burn_in :].mean())
    # A window that holds its episode start (its first previous action is a pad) keeps them.
    batch["action_is_pad"][:, 0] = True
    with torch.no_grad():
        assert policy.sequence_outputs(batch)[1].all()


def test_forward_backpropagates_to_the_mean_only() -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config()).train()
    loss, info = policy.forward(training_batch(12))
    loss.backward()
    assert policy.log_std.grad is None  # BC trains the mean; log-std is for PPO
    grads = [p.grad for n, p in policy.named_parameters() if n != "log_std"]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert set(info) >= {"l2_q", "l2_tau", "valid_frac"}
    assert all(isinstance(v, float) for v in info.values())


def test_forward_needs_windows() -> None:
    policy = TeleopLSTMPolicy(make_config())
    frame = random_frames(1)[0]
    with pytest.raises(ValueError, match="windows"):
        policy.forward({**frame, "action": torch.zeros(2, 28)})


def test_reset_clears_the_carried_state() -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config()).eval()
    frames = random_frames(5)
    policy.reset()
    first = [policy.select_action(f) for f in frames]
    assert policy.carry is not None
    policy.reset()
    assert policy.carry is None
    again = [policy.select_action(f) for f in frames]
    assert all(torch.equal(a, b) for a, b in zip(first, again, strict=True))
    # predict_action_chunk does not advance the state.
    c = policy.carry
    chunk = policy.predict_action_chunk(frames[0])
    assert chunk.shape == (2, 1, 28) and policy.carry is c
    with pytest.raises(ValueError, match="batch size"):
        policy.select_action(random_frames(1, batch=3)[0])


def test_gaussian_head() -> None:
    cfg = make_config(log_std_init=math.log(0.1))
    policy = TeleopLSTMPolicy(cfg)
    mean = torch.randn(4, 28)
    dist = policy.distribution(mean)
    assert torch.allclose(dist.stddev, torch.full((4, 28), 0.1))
    assert torch.equal(dist.mean, mean)
    a = torch.randn(4, 28)
    ref = torch.distributions.Normal(mean, 0.1).log_prob(a).sum(-1)
    assert torch.allclose(policy.log_prob(mean, a), ref)
    assert "log_std" in dict(policy.named_parameters())


def _rand_quat(n: int, g: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=g)
    return q / q.norm(dim=-1, keepdim=True)


def _rot(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def test_vr_encoding_values_and_sign_invariance() -> None:
    g = torch.Generator().manual_seed(0)
    lin, quad = vr_encoding_matrices(50.0)
    p, pp = torch.randn(2, 3, generator=g), torch.randn(2, 3, generator=g)
    q, qp = _rand_quat(2, g), _rand_quat(2, g)
    vr = torch.cat([p[0], q[0], p[1], q[1]])
    vr_prev = torch.cat([pp[0], qp[0], pp[1], qp[1]])
    f = vr_encoding(vr, vr_prev, lin, quad)
    assert f.shape == (30,)
    assert torch.allclose(f[:6], p.flatten())
    assert torch.allclose(f[6:12], 50.0 * (p - pp).flatten(), atol=1e-4)
    r = _rot(q)
    assert torch.allclose(f[12:24], torch.cat([r[:, :, 0], r[:, :, 1]], -1).flatten(), atol=1e-5)
    rel = _rot(qp).transpose(-1, -2) @ r  # rotation of the frame, in the previous target's frame
    sin_axis = (
        torch.stack(
            [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
            -1,
        )
        / 2
    )
    assert torch.allclose(f[24:], 50.0 * sin_axis.flatten(), atol=1e-4)
    flipped = torch.cat([p[0], -q[0], p[1], q[1]])
    flipped_prev = torch.cat([pp[0], qp[0], pp[1], -qp[1]])
    assert torch.allclose(vr_encoding(flipped, flipped_prev, lin, quad), f, atol=1e-6)


def test_save_load_is_bit_exact(tmp_path) -> None:
    torch.manual_seed(0)
    policy = TeleopLSTMPolicy(make_config(log_std_init=-2.0))
    with torch.no_grad():
        policy.log_std.add_(torch.linspace(0, 0.5, 28))
    policy.save_pretrained(tmp_path)
    loaded = TeleopLSTMPolicy.from_pretrained(tmp_path, strict=True)
    a, b = policy.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    policy.eval()
    frames = random_frames(6)
    batch, outs = closed_loop_window(policy, frames)
    batch2, outs2 = closed_loop_window(loaded, frames)
    assert torch.equal(outs, outs2)
    with torch.no_grad():
        assert torch.equal(policy.sequence_outputs(batch)[0], loaded.sequence_outputs(batch2)[0])
