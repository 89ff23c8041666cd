"""``hand_input``: the tracking error between the VR targets and observation.hand (the palm
poses of the measured joints) as part of teleop_lstm's context input."""

from __future__ import annotations

import math

import pytest
import torch
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import (
    TeleopLSTMPolicy,
    hand_error,
    hand_error_matrices,
)
from policy_helpers import make_config, random_frames

LIN, REL = (m.double() for m in hand_error_matrices(0.02, 0.1))


def _err(target: torch.Tensor, palm: torch.Tensor) -> torch.Tensor:
    return hand_error(target, palm, LIN, REL, 0.1)


def _reference(target: torch.Tensor, palm: torch.Tensor) -> torch.Tensor:
    """hand_error written out quaternion by quaternion (the fixed-matrix form's reference)."""
    t, p = target.unflatten(-1, (2, 7)), palm.unflatten(-1, (2, 7))
    dp = (t[..., :3] - p[..., :3]) / 0.02
    qt = t[..., 3:] / t[..., 3:].norm(dim=-1, keepdim=True)
    qp = p[..., 3:] / p[..., 3:].norm(dim=-1, keepdim=True)
    w1, v1, w2, v2 = qt[..., :1], qt[..., 1:], qp[..., :1], -qp[..., 1:]
    w = w1 * w2 - (v1 * v2).sum(-1, keepdim=True)
    v = w1 * v2 + w2 * v1 + torch.linalg.cross(v1, v2)
    return torch.cat([dp.flatten(-2), (2.0 / 0.1 * w * v).flatten(-2)], dim=-1)


def _pose(p, q) -> torch.Tensor:
    return torch.tensor([*p[0], *q[0], *p[1], *q[1]], dtype=torch.float64)


def test_hand_error_against_hand_computed_numbers() -> None:
    """Left target 1 cm ahead of the palm and 2 cm up; right target rotated 0.1 rad about z
    from the palm, which is itself turned 90° about x: errors in m / 0.02 and sin θ·axis / 0.1,
    the rotation axis in the torso frame."""
    ident = [1.0, 0.0, 0.0, 0.0]
    rx = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]  # 90° about x
    th = 0.1
    rz = [math.cos(th / 2), 0.0, 0.0, math.sin(th / 2)]
    # q_target = rz ⊗ rx (rotate the palm by rz in the torso frame)
    w1, z1 = rz[0], rz[3]
    w2, x2 = rx[0], rx[1]
    q_t = [w1 * w2, w1 * x2, z1 * x2, z1 * w2]
    palm = _pose([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]], [ident, rx])
    target = _pose([[0.31, 0.2, 0.12], [0.3, -0.2, 0.1]], [ident, q_t])
    f = _err(target, palm)
    want = torch.zeros(12, dtype=torch.float64)
    want[0], want[2] = 0.5, 1.0  # left position error / 2 cm
    want[11] = math.sin(th) / 0.1  # right rotation error about torso z
    torch.testing.assert_close(f, want, atol=1e-12, rtol=0)
    # blind to both quaternions' signs
    flip = torch.ones(14, dtype=torch.float64)
    flip[3:7] = flip[10:14] = -1.0
    torch.testing.assert_close(_err(target * flip, palm), want, atol=1e-12, rtol=0)
    torch.testing.assert_close(_err(target, palm * flip), want, atol=1e-12, rtol=0)


def test_the_fixed_matrix_form_equals_the_quaternion_formula() -> None:
    g = torch.Generator().manual_seed(3)
    target = torch.randn(7, 5, 14, generator=g, dtype=torch.float64)
    palm = torch.randn(7, 5, 14, generator=g, dtype=torch.float64)  # unnormalised on purpose
    torch.testing.assert_close(_err(target, palm), _reference(target, palm), atol=1e-12, rtol=0)


def test_the_context_reads_the_hand_only_with_hand_input() -> None:
    torch.manual_seed(0)
    fs = random_frames(6, batch=2)
    moved = [{**f, "observation.hand": f["observation.hand"] + 0.02} for f in fs]

    def run(policy, frames):
        policy.reset()
        return torch.stack([policy.select_action(f) for f in frames], 1)

    with_hand = TeleopLSTMPolicy(make_config()).eval()
    assert with_hand.context_dim == 18
    assert (run(with_hand, fs) - run(with_hand, moved)).abs().max() > 1e-4
    without = TeleopLSTMPolicy(make_config(hand_input=False)).eval()
    assert without.context_dim == 6
    no_hand = [{k: v for k, v in f.items() if k != "observation.hand"} for f in fs]
    torch.testing.assert_close(run(without, fs), run(without, moved), atol=0, rtol=0)
    torch.testing.assert_close(run(without, fs), run(without, no_hand), atol=0, rtol=0)
    with pytest.raises(ValueError, match="hand_input=True needs observation.hand"):
        with_hand.reset()
        with_hand.select_action(no_hand[0])


def test_the_int8_path_computes_the_same_context_in_c() -> None:
    """int8_kernel.hand_context (one C call on the int8 rollout path) against the torch
    context_input, and select_action on the int8 path reading it."""
    from lerobot_policy_teleop_lstm.int8_kernel import hand_context

    policy = TeleopLSTMPolicy(make_config(inference_dtype="int8")).eval()
    fs = random_frames(4, batch=3, seed=5)
    for f in fs:
        f["observation.hand"] = f["observation.hand"] * 1.3  # unnormalised quaternions too
        task, vr, hand = f["observation.task"], f["observation.vr"], f["observation.hand"]
        want = policy.context_input(task, vr, hand)
        got = hand_context(
            policy._int8_copy().lib,
            task,
            vr,
            hand,
            policy.config.hand_error_scale_m,
            policy.config.hand_error_scale_rad,
        )
        assert got.shape == (3, 18)
        torch.testing.assert_close(got, want, atol=2e-5, rtol=1e-5)
    policy.reset()
    a = torch.stack([policy.select_action(f) for f in fs], 1)
    policy.reset()
    moved = [{**f, "observation.hand": f["observation.hand"] + 0.02} for f in fs]
    b = torch.stack([policy.select_action(f) for f in moved], 1)
    assert (a - b).abs().max() > 1e-4  # the int8 path reads the hand
