"""TeleopLSTMConfig: validation, delta indices, features, presets, plugin discovery."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot_policy_teleop_lstm.configuration_teleop_lstm import TeleopLSTMConfig
from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy
from policy_helpers import make_config

DEFAULT_PARAMS = 2_494_072  # 2,493,304 without the hand-error inputs (12 × 64 weights)


def test_plugin_discovered_by_lerobot() -> None:
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    assert "teleop_lstm" in PreTrainedConfig.get_known_choices()
    assert PreTrainedConfig.get_choice_class("teleop_lstm") is TeleopLSTMConfig
    assert get_policy_class("teleop_lstm") is TeleopLSTMPolicy


def test_discovery_needs_no_import_of_the_plugin() -> None:
    """In a fresh interpreter, LeRobot's plugin discovery alone registers ``teleop_lstm`` (the
    distribution-name prefix ``lerobot_policy_``; no entry points, no flag)."""
    code = (
        "from lerobot.configs import PreTrainedConfig as C\n"
        "assert 'teleop_lstm' not in C.get_known_choices()\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "assert 'teleop_lstm' in C.get_known_choices()\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_processor_factory_found_by_name() -> None:
    from lerobot.policies.factory import make_pre_post_processors

    pre, post = make_pre_post_processors(make_config())
    assert [s.__class__.__name__ for s in pre.steps][-1] == "NormalizerProcessorStep"
    assert [s.__class__.__name__ for s in post.steps][0] == "UnnormalizerProcessorStep"


def test_delta_indices() -> None:
    c = make_config(train_window=8, fast_windows=False)
    assert c.observation_delta_indices == list(range(-7, 1))
    assert c.action_delta_indices == list(range(-8, 1))
    assert c.reward_delta_indices is None
    # fast_windows: LeRobot loads single frames; the preprocessor's window step uses the same
    # offsets.
    from lerobot_policy_teleop_lstm.windows import window_deltas

    fast = make_config(train_window=8)
    assert fast.observation_delta_indices is None and fast.action_delta_indices is None
    obs_d, act_d = window_deltas(8)
    assert obs_d.tolist() == c.observation_delta_indices
    assert act_d.tolist() == c.action_delta_indices


def test_default_size_is_about_2_5m_parameters() -> None:
    policy = TeleopLSTMPolicy(make_config(tiny=False))
    n = sum(p.numel() for p in policy.parameters())
    assert n == DEFAULT_PARAMS
    assert policy.config.history == 5
    assert policy.config.trunk_dims == [512, 256]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("history", 0),
        ("train_window", 0),
        ("burn_in", 12),
        ("burn_in", -1),
        ("lstm_hidden", 0),
        ("vr_dims", []),
        ("trunk_dims", [64, 0]),
        ("head_dims", [-1]),
        ("activation", "swish"),
        ("min_std", 0.0),
        ("vr_delta_scale", float("nan")),
        ("prev_action_noise", -0.1),
        ("log_std_init", 5.0),
        ("scheduler_decay_steps", 10),
    ],
)
def test_invalid_fields_are_named(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        make_config(**{field: value})


def test_normalization_mode_must_use_statistics() -> None:
    with pytest.raises(ValueError, match="normalization_mapping"):
        make_config(normalization_mapping={"STATE": "IDENTITY", "ACTION": "MEAN_STD"})


def test_validate_features_keeps_only_policy_inputs() -> None:
    c = make_config()
    c.input_features["observation.environment_state"] = PolicyFeature(FeatureType.ENV, (16,))
    c.validate_features()
    base = ["observation.vr", "observation.state", "observation.task"]
    assert list(c.input_features) == [*base, "observation.hand"]
    c = make_config(hand_input=False)
    c.validate_features()
    assert list(c.input_features) == base  # the paper's inputs: observation.hand dropped


def test_a_dataset_without_observation_hand_says_how_to_fix() -> None:
    c = make_config()
    del c.input_features["observation.hand"]
    with pytest.raises(
        ValueError, match="config.json; a dataset converted before it needs convert-sessions again"
    ):
        c.validate_features()
    make_config(hand_input=False).validate_features()  # no hand needed without it


def test_validate_features_rejects_missing_or_wrong_shapes() -> None:
    c = make_config()
    del c.input_features["observation.vr"]
    with pytest.raises(ValueError, match="observation.vr"):
        c.validate_features()
    c = make_config()
    c.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (14,))
    with pytest.raises(ValueError, match="observation.state"):
        c.validate_features()
    c = make_config()
    c.output_features["action"] = PolicyFeature(FeatureType.ACTION, (14,))
    with pytest.raises(ValueError, match="action"):
        c.validate_features()


def test_presets() -> None:
    c = make_config(optimizer_lr=3e-4, scheduler_decay_lr=3e-5)
    opt = c.get_optimizer_preset()
    assert opt.lr == 3e-4 and opt.grad_clip_norm == c.optimizer_grad_clip_norm
    sched = c.get_scheduler_preset()
    assert sched.peak_lr == 3e-4 and sched.decay_lr == 3e-5


def test_config_round_trips_through_json(tmp_path) -> None:
    c = make_config(lstm_layers=2, activation="silu")
    c.save_pretrained(tmp_path)
    c2 = PreTrainedConfig.from_pretrained(tmp_path)
    assert isinstance(c2, TeleopLSTMConfig)
    assert c2.lstm_layers == 2 and c2.activation == "silu" and c2.vr_dims == c.vr_dims
    assert c2.input_features == c.input_features
