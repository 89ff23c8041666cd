"""``policy:PATH`` rollout: a teleop_lstm checkpoint drives the real teleop loop (behind the same
safety layer) through LeRobot's factory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from teleop_data.controllers import PolicyController, make_controller


def test_policy_runs_the_teleop_loop(tiny_checkpoint: Path) -> None:
    from teleop_data.loop import TeleopLoop
    from teleop_data.operators import make_operator
    from teleop_data.robot import TORQUE_LIMITS
    from teleop_data.sim import TeleopSim

    ctrl = make_controller(f"policy:{tiny_checkpoint}")
    assert isinstance(ctrl, PolicyController) and ctrl.name == "policy:teleop_lstm"
    loop = TeleopLoop(TeleopSim("door"), ctrl, make_operator("door"))
    loop.reset(0)
    for _ in range(30):
        rec = loop.tick()
        assert np.isfinite(rec.q_command).all() and np.isfinite(rec.tau_ff).all()
        assert (np.abs(rec.tau_ff) <= TORQUE_LIMITS + 1e-9).all()
        assert np.isfinite(rec.q).all()
    assert ctrl.policy.carry is not None
    loop.reset(1)  # a new episode resets the recurrent state
    assert ctrl.policy.carry is None


def test_act_returns_float64_and_holds_inactive_arms(tiny_checkpoint: Path) -> None:
    from teleop_data.contract import Observation, pack_state, pack_task, pack_vr

    ctrl = PolicyController(tiny_checkpoint)
    q0 = np.linspace(-0.3, 0.3, 14)
    ctrl.reset(q0)
    pos = np.array([[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]])
    quat = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    obs = Observation(
        vr=pack_vr(pos, quat),
        state=pack_state(q0, np.zeros(14)),
        task=pack_task("door", np.zeros(2), np.array([True, False])),
        hand=pack_vr(pos - 0.01, quat),
        environment_state=np.zeros(16),
        effort=np.zeros(14),
    )
    q, tau = ctrl.act(obs, np.array([False, True]))
    assert q.shape == (14,) and tau.shape == (14,) and q.dtype == tau.dtype == np.float64
    assert np.array_equal(q[:7], q0[:7])  # left arm inactive: holds
    assert not np.array_equal(q[7:], q0[7:])  # right arm follows the policy
    held = q0 + 0.01
    ctrl.sync(held)
    q2, _ = ctrl.act(obs, np.array([False, False]))
    assert np.array_equal(q2, held)


def test_bad_paths_say_what_was_expected(tmp_path: Path, tiny_checkpoint: Path) -> None:
    with pytest.raises(FileNotFoundError, match="not a folder.*config.json, model.safetensors"):
        make_controller(f"policy:{tmp_path / 'nope'}")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "config.json").write_text((tiny_checkpoint / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match=r"lacks model\.safetensors.*pretrained_model"):
        PolicyController(partial)


def test_evaluate_cell_with_a_policy(tiny_checkpoint: Path) -> None:
    """One full evaluation episode (door, 20 s) with the policy in place of IK+PD."""
    from teleop_data.evaluation import run_cell

    cell = run_cell(f"policy:{tiny_checkpoint}", "door", 0.0, 1, 0)
    assert cell["controller"] == f"policy:{tiny_checkpoint}"
    assert cell["episodes"] == 1


def test_a_dtype_suffix_sets_the_inference_dtype(tiny_checkpoint: Path) -> None:
    from teleop_data.controllers import split_policy_spec
    from teleop_data.evaluation import controller_spec_error

    assert split_policy_spec(f"policy:{tiny_checkpoint}@int8") == (str(tiny_checkpoint), "int8")
    assert split_policy_spec("policy:a@b/model") == ("a@b/model", None)  # not a dtype: a path
    assert controller_spec_error("policy:@int8") is not None
    assert controller_spec_error(f"policy:{tiny_checkpoint}@float32") is None
    assert make_controller(f"policy:{tiny_checkpoint}@float32").config.inference_dtype == "float32"
    fast = make_controller(f"policy:{tiny_checkpoint}@int8")
    assert fast.config.inference_dtype == "int8"
