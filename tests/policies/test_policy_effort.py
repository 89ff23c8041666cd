"""``effort_input`` and ``disturbance_input``: observation.effort (the motors' mean torque of
the previous tick) and observation.disturbance (the observer's external-torque estimate) in
teleop_lstm's context, normalised like torques, read by the int8 path."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
from lerobot_policy_teleop_lstm.processor_teleop_lstm import condition_stats, scale_floor
from policy_helpers import make_config, random_frames

EFFORT = "observation.effort"
DIST = "observation.disturbance"


def _run(policy: TeleopLSTMPolicy, frames: list[dict[str, torch.Tensor]]) -> torch.Tensor:
    policy.reset()
    return torch.stack([policy.select_action(f) for f in frames], 1)


def test_the_context_reads_the_effort_only_with_effort_input() -> None:
    torch.manual_seed(0)
    fs = random_frames(6, batch=2)
    pushed = [{**f, EFFORT: f[EFFORT] + 2.0} for f in fs]
    with_effort = TeleopLSTMPolicy(make_config(effort_input=True)).eval()
    assert with_effort.context_dim == 6 + 12 + 14
    assert (_run(with_effort, fs) - _run(with_effort, pushed)).abs().max() > 1e-4
    without = TeleopLSTMPolicy(make_config()).eval()
    assert without.context_dim == 18
    no_effort = [{k: v for k, v in f.items() if k != EFFORT} for f in fs]
    torch.testing.assert_close(_run(without, fs), _run(without, pushed), atol=0, rtol=0)
    torch.testing.assert_close(_run(without, fs), _run(without, no_effort), atol=0, rtol=0)
    with pytest.raises(ValueError, match="effort_input=True needs observation.effort"):
        _run(with_effort, no_effort)


def test_the_torques_are_the_context_tail() -> None:
    """The context is [task, hand error, normalised effort, normalised disturbance]."""
    policy = TeleopLSTMPolicy(make_config(effort_input=True, disturbance_input=True)).eval()
    assert policy.context_dim == 6 + 12 + 14 + 14
    f = random_frames(1, batch=3, seed=2)[0]
    ctx = policy.context_input(
        f["observation.task"], f["observation.vr"], f["observation.hand"], f[EFFORT], f[DIST]
    )
    torch.testing.assert_close(ctx[:, 18:32], f[EFFORT], atol=0, rtol=0)
    torch.testing.assert_close(ctx[:, 32:], f[DIST], atol=0, rtol=0)
    only = TeleopLSTMPolicy(make_config(disturbance_input=True)).eval()
    ctx = only.context_input(
        f["observation.task"], f["observation.vr"], f["observation.hand"], None, f[DIST]
    )
    torch.testing.assert_close(ctx[:, 18:], f[DIST], atol=0, rtol=0)
    with pytest.raises(ValueError, match="disturbance_input=True needs observation.disturbance"):
        only.context_input(f["observation.task"], f["observation.vr"], f["observation.hand"])
    base = TeleopLSTMPolicy(make_config()).eval()
    want = base.context_input(f["observation.task"], f["observation.vr"], f["observation.hand"])
    torch.testing.assert_close(ctx[:, :18], want, atol=0, rtol=0)


@pytest.mark.parametrize("key", [EFFORT, DIST])
def test_the_int8_path_reads_the_torques(key: str) -> None:
    kw = {"effort_input": True, "disturbance_input": True, "inference_dtype": "int8"}
    policy = TeleopLSTMPolicy(make_config(**kw)).eval()
    fs = random_frames(5, batch=2, seed=4)
    a = _run(policy, fs)
    b = _run(policy, [{**f, key: f[key] + 2.0} for f in fs])
    assert (a - b).abs().max() > 1e-4


def test_effort_statistics_are_floored_like_torques() -> None:
    config = make_config(effort_input=True, min_std_tau=0.5)
    for key in (EFFORT, DIST):
        np.testing.assert_array_equal(scale_floor(key, 14, config), np.full(14, 0.5))
    stats = {EFFORT: {"mean": np.zeros(14), "std": np.r_[np.full(7, 0.01), np.full(7, 2.0)]}}
    out = condition_stats(stats, config)[EFFORT]
    np.testing.assert_array_equal(out["std"], np.r_[np.full(7, 0.5), np.full(7, 2.0)])


def test_effort_input_is_validated_and_needs_the_feature() -> None:
    with pytest.raises(ValueError, match="TeleopLSTMConfig.effort_input must be true or false"):
        make_config(effort_input="yes")
    config = make_config(effort_input=True)
    assert EFFORT in config.policy_inputs
    config.input_features = {k: v for k, v in config.input_features.items() if k != EFFORT}
    with pytest.raises(ValueError, match="convert-sessions again"):
        config.validate_features()
    assert EFFORT not in make_config().policy_inputs
    with pytest.raises(ValueError, match="disturbance_input must be true or false"):
        make_config(disturbance_input=1)
    config = make_config(disturbance_input=True)
    config.input_features = {k: v for k, v in config.input_features.items() if k != DIST}
    with pytest.raises(ValueError, match=r"--policy.disturbance_input=false"):
        config.validate_features()


def test_ik_residual_adds_the_output_to_the_ik_solution() -> None:
    """action_mode="ik_residual": with a zero head the joint targets are observation.ik itself
    (unit scales without statistics), an offset r moves them by relative_action_scale · r, and
    the measured joints do not enter; the IK solution is the context's tail."""
    policy = TeleopLSTMPolicy(
        make_config(ik_input=True, action_mode="ik_residual", relative_action_scale=0.01)
    ).eval()
    assert policy.context_dim == 18 + 14
    last = policy.head[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    f = random_frames(1, batch=2, seed=7)[0]
    policy.reset()
    a = policy.select_action(f)
    torch.testing.assert_close(a[:, :14], f["observation.ik"], atol=1e-6, rtol=0)
    torch.testing.assert_close(a[:, 14:], torch.zeros(2, 14), atol=0, rtol=0)
    with torch.no_grad():
        last.bias[:14] = 1.0
    policy.reset()
    moved = {**f, "observation.state": f["observation.state"] + 1.0}
    b = policy.select_action(moved)
    torch.testing.assert_close(b[:, :14], f["observation.ik"] + 0.01, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="set ik_input=true too"):
        make_config(action_mode="ik_residual")
