"""Configuration of the ``teleop_lstm`` policy (a LeRobot 0.6.1 ``PreTrainedConfig``).

Inputs (contract: :mod:`teleop_lstm_constants`): ``observation.vr`` (14), ``observation.state``
(28), ``observation.task`` (6) and, with ``hand_input`` (the default), ``observation.hand`` (14:
the palm poses that forward kinematics gives for the measured joints); output ``action`` (28:
14 joint position targets in rad, then 14 feed-forward torques in N·m).
``observation.environment_state`` and the ``privileged.*`` features of the dataset are never
inputs: :meth:`TeleopLSTMConfig.validate_features` drops them.

Training samples are windows of ``train_window`` frames (``observation_delta_indices``) and
``train_window + 1`` actions (``action_delta_indices``: the extra, older action is the "previous
action" input of the window's first frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig
from teleop_lstm_constants import (
    ACTION,
    ACTION_DIM,
    DISTURBANCE_DIM,
    EFFORT_DIM,
    HAND_DIM,
    IK_DIM,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    POLICY_INPUTS,
    STATE_DIM,
    TASK_DIM,
    VR_DIM,
)

ACTIVATIONS: tuple[str, ...] = ("elu", "relu", "silu", "tanh", "gelu")
INFERENCE_DTYPES: tuple[str, ...] = ("float32", "int8")
CORES: tuple[str, ...] = ("lstm", "mlp")
ACTION_MODES: tuple[str, ...] = ("absolute", "relative", "ik_residual")
NORMALISED_MODES: tuple[NormalizationMode, ...] = (
    NormalizationMode.MEAN_STD,
    NormalizationMode.MIN_MAX,
)


def contract_policy_features() -> tuple[dict[str, PolicyFeature], dict[str, PolicyFeature]]:
    """The (input_features, output_features) of the contract, as LeRobot ``PolicyFeature``s."""
    inputs = {
        OBS_VR: PolicyFeature(type=FeatureType.STATE, shape=(VR_DIM,)),
        OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
        OBS_TASK: PolicyFeature(type=FeatureType.STATE, shape=(TASK_DIM,)),
        OBS_HAND: PolicyFeature(type=FeatureType.STATE, shape=(HAND_DIM,)),
        OBS_EFFORT: PolicyFeature(type=FeatureType.STATE, shape=(EFFORT_DIM,)),
        OBS_DISTURBANCE: PolicyFeature(type=FeatureType.STATE, shape=(DISTURBANCE_DIM,)),
        OBS_IK: PolicyFeature(type=FeatureType.STATE, shape=(IK_DIM,)),
    }
    outputs = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    return inputs, outputs


def _check_dims(name: str, dims: list[int]) -> None:
    if not isinstance(dims, list | tuple) or not dims:
        raise ValueError(f"TeleopLSTMConfig.{name} must be a non-empty list of sizes, got {dims!r}")
    for d in dims:
        if not isinstance(d, int) or d < 1:
            raise ValueError(f"TeleopLSTMConfig.{name} sizes must be integers ≥ 1, got {dims!r}")


@PreTrainedConfig.register_subclass("teleop_lstm")
@dataclass
class TeleopLSTMConfig(PreTrainedConfig):
    """LSTM teleoperation policy: VR-target encoder, proprioception MLP over a short history,
    task encoder, an MLP trunk, an LSTM (or, with ``core="mlp"``, a feed-forward layer), and a
    Gaussian head (mean + learned log-std).

    Sizes (the defaults give 2,494,072 parameters; 2,493,304 with ``hand_input=False``;
    1,048,696 with ``core="mlp"``):

    - ``vr_dims``: encoder of the relative VR encoding (30 values: per hand position, 6-D rotation,
      velocity and angular velocity of the target, see the modeling module).
    - ``proprio_dims``: MLP over ``history`` steps of (joint positions 14, velocities 14, previous
      action 28), newest first.
    - ``task_dims``: encoder of the context: ``observation.task`` (6) and, with ``hand_input``,
      the tracking error between the VR targets and the measured palm poses (12: per hand the
      position error / ``hand_error_scale_m`` and the rotation error / ``hand_error_scale_rad``,
      see :func:`~.modeling_teleop_lstm.hand_error`).
    - ``trunk_dims``: the paper's hidden layers of 512 and 256 over the concatenated encodings.
    - ``lstm_hidden`` × ``lstm_layers``: the recurrent core; ``head_dims``: MLP to the 28 outputs.
    - ``core``: ``"lstm"`` (default; the paper's policy) or ``"mlp"``, the paper's "MLP instead
      of LSTM" ablation: each LSTM layer becomes Linear(·, ``lstm_hidden``) + ``activation``
      (same width and depth, no LayerNorm, like the LSTM), so the policy remembers nothing
      beyond its ``history`` window (and, with ``prev_action_input``, its previous action).
      The carry keeps its LSTM fields h, c
      ((``lstm_layers``, B, ``lstm_hidden``)), zeros passed through unchanged, so PPO
      fine-tuning handles both cores alike. The LSTM's 4·H·(I + H) + 8·H parameters per layer
      (input I, hidden H) become H·I + H (1,576,960 → 131,584 at the defaults). A config.json
      without the field (saved before it) loads as ``"lstm"``.

    ``inference_dtype`` picks the arithmetic of ``select_action`` / ``predict_action_chunk``
    (training and the sequence forward are always fp32): ``"float32"`` (default; equal to the
    sequence forward within 1e-5) or ``"int8"``, a CPU-only path for rollout at batch 1 that
    quantises the fp32 weights at the first call (checkpoints stay fp32) and runs each frame in
    one compiled C call (:mod:`.int8_kernel`; needs a C compiler on first use). Its actions
    deviate from fp32 by a few percent of the action std (tested); see docs/benchmarks.md.
    The int8 kernel has an LSTM core only: with ``core="mlp"`` the first int8 ``select_action``
    raises a ValueError that says to use ``inference_dtype="float32"`` (:attr:`int8_capable`).

    Normalisation (through the processors, from dataset statistics): ``observation.state`` and
    ``action`` with ``normalization_mapping`` (MEAN_STD or MIN_MAX), their scales floored at
    ``min_std`` (units of the feature) so a joint or torque that never moved in the data (τ_ff of
    the IK+PD baseline is all zeros) cannot blow up. ``observation.vr`` is left in metres and unit
    quaternions (the rotation features need real quaternions; positions are already O(0.1 m)), and
    ``observation.task`` (a one-hot, gripper commands in [0, 1], an engaged flag) as it is.
    """

    # Temporal structure.
    history: int = 5
    train_window: int = 32
    burn_in: int = 4

    # Architecture.
    vr_dims: list[int] = field(default_factory=lambda: [256, 256])
    proprio_dims: list[int] = field(default_factory=lambda: [512, 256])
    task_dims: list[int] = field(default_factory=lambda: [64])
    trunk_dims: list[int] = field(default_factory=lambda: [512, 256])
    lstm_hidden: int = 512
    lstm_layers: int = 1
    # The core between trunk and head: "lstm" or "mlp" (the ablation; see the class docstring).
    core: str = "lstm"
    head_dims: list[int] = field(default_factory=lambda: [256])
    activation: str = "elu"
    layer_norm: bool = True
    vr_delta_scale: float = 50.0  # 1/s: per-frame target changes → m/s and rad/s at 50 Hz

    # Rollout arithmetic of select_action: "float32" or "int8" (see the class docstring).
    inference_dtype: str = "float32"

    # Gaussian head for PPO (normalised action units); BC trains only the mean.
    log_std_init: float = math.log(0.05)

    # What the joint half of the output means: "absolute" (the network's output is the
    # normalised target q*) or "relative" (its output r is the offset from the measured joints,
    # q* = q + (c_action − c_state) + relative_action_scale · r, added back inside the model, so
    # select_action, the processors and PPO still see absolute normalised targets).
    # Default "relative" and no previous-action input: the better of the measured variants
    # (docs/results.md, BC ablations); "absolute" with the previous action is the paper's.
    action_mode: str = "relative"
    # rad per unit of the relative output: the spread of q* − q in gravity-compensated IK+PD
    # demonstrations is 0.006–0.018 rad a joint (docs/design.md, BC).
    relative_action_scale: float = 0.01
    # The previous action among the proprioception inputs (False: always zero, train and rollout).
    prev_action_input: bool = False
    # Read observation.hand (palm poses by forward kinematics of the measured joints) and feed
    # the tracking error target − palm to the context encoder: the error a person watches, so
    # the relative output can act on it directly (docs/design.md § Policy, "observation.hand").
    # False: the paper's inputs (the network must learn the arm's kinematics itself).
    hand_input: bool = True
    # Read observation.effort (the motors' mean torque of the previous tick, N·m) into the
    # context encoder, normalised with the dataset statistics (scale floored at min_std_tau):
    # with it and the joint history the policy can estimate the external torque the way the
    # disturbance observer of ik_dob does (docs/design.md § Policy, "observation.effort").
    # False (the default, and every checkpoint saved before it): not an input.
    effort_input: bool = False
    # Read observation.disturbance (the disturbance observer's estimate of the external joint
    # torque, N·m, from the measured joints and the effort with the nominal arm model) into the
    # context encoder, normalised like observation.effort. False: not an input.
    disturbance_input: bool = False
    # Read observation.ik (the IK solution of the VR targets, rad, as ik computes it) into the
    # context, normalised with its dataset statistics. action_mode="ik_residual" needs it: the
    # joint half of the output is then an offset from the IK solution, q* = q_ik + (c_action −
    # c_ik) + relative_action_scale · r (the relative mode with q_ik in place of q).
    ik_input: bool = False
    # m and rad per unit of the tracking-error inputs (hand_input).
    hand_error_scale_m: float = 0.02
    hand_error_scale_rad: float = 0.1

    # Training (BC).
    prev_action_noise: float = 0.0  # std, normalised units, added to the previous-action input
    min_std: float = 1e-2
    min_std_tau: float = 0.5  # N·m: floor of the feed-forward torques' normalisation scale
    # Windows gathered by the preprocessor from an in-memory copy of the dataset (windows.py)
    # instead of LeRobot's per-key delta-timestamp queries (same tensors, ~100× faster here).
    fast_windows: bool = True
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 500
    scheduler_decay_steps: int = 100_000
    scheduler_decay_lr: float = 1e-4

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_sizes()
        self._check_choices()
        self._check_flags_and_scales()
        self._check_schedule_and_normalisation()

    def _check_sizes(self) -> None:
        """History, windows, LSTM and layer sizes."""
        for name in ("history", "train_window", "lstm_hidden", "lstm_layers"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"TeleopLSTMConfig.{name} must be an integer ≥ 1, got {v!r}")
        if not isinstance(self.burn_in, int) or not 0 <= self.burn_in < self.train_window:
            raise ValueError(
                f"TeleopLSTMConfig.burn_in must be in [0, train_window={self.train_window}), "
                f"got {self.burn_in!r}"
            )
        for name in ("vr_dims", "proprio_dims", "task_dims", "trunk_dims"):
            _check_dims(name, getattr(self, name))
        if not isinstance(self.head_dims, list | tuple) or any(
            not isinstance(d, int) or d < 1 for d in self.head_dims
        ):
            raise ValueError(
                f"TeleopLSTMConfig.head_dims must be a list of sizes ≥ 1 (may be empty), "
                f"got {self.head_dims!r}"
            )

    def _check_choices(self) -> None:
        """The named choices (activation, core, inference dtype, action mode)."""
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"TeleopLSTMConfig.activation must be one of {', '.join(ACTIVATIONS)}, "
                f"got {self.activation!r}"
            )
        if self.core not in CORES:
            raise ValueError(
                f"TeleopLSTMConfig.core must be one of {', '.join(CORES)}, got {self.core!r}"
            )
        if self.inference_dtype not in INFERENCE_DTYPES:
            raise ValueError(
                f"TeleopLSTMConfig.inference_dtype must be one of {', '.join(INFERENCE_DTYPES)}, "
                f"got {self.inference_dtype!r}"
            )
        if self.action_mode not in ACTION_MODES:
            raise ValueError(
                f"TeleopLSTMConfig.action_mode must be one of {', '.join(ACTION_MODES)}, "
                f"got {self.action_mode!r}"
            )
        if self.action_mode == "ik_residual" and not self.ik_input:
            raise ValueError(
                "TeleopLSTMConfig.action_mode='ik_residual' adds the output to observation.ik: "
                "set ik_input=true too (--policy.ik_input=true)"
            )

    def _check_flags_and_scales(self) -> None:
        """The input flags, the positive scales and the non-negative weights."""
        for name in (
            "prev_action_input",
            "fast_windows",
            "hand_input",
            "effort_input",
            "disturbance_input",
            "ik_input",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"TeleopLSTMConfig.{name} must be true or false, got {getattr(self, name)!r}"
                )
        for name in (
            "vr_delta_scale",
            "min_std",
            "min_std_tau",
            "relative_action_scale",
            "hand_error_scale_m",
            "hand_error_scale_rad",
            "optimizer_lr",
            "scheduler_decay_lr",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"TeleopLSTMConfig.{name} must be finite and > 0, got {v!r}")
        for name in ("prev_action_noise", "optimizer_weight_decay", "optimizer_grad_clip_norm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TeleopLSTMConfig.{name} must be finite and ≥ 0, got {v!r}")
        if not (math.isfinite(self.log_std_init) and -10.0 <= self.log_std_init <= 2.0):
            raise ValueError(
                f"TeleopLSTMConfig.log_std_init must be in [-10, 2], got {self.log_std_init!r}"
            )

    def _check_schedule_and_normalisation(self) -> None:
        """The learning-rate schedule's steps and the state/action normalisation modes."""
        for name in ("scheduler_warmup_steps", "scheduler_decay_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"TeleopLSTMConfig.{name} must be an integer ≥ 0, got {v!r}")
        if self.scheduler_decay_steps <= self.scheduler_warmup_steps:
            raise ValueError(
                "TeleopLSTMConfig.scheduler_decay_steps must exceed scheduler_warmup_steps, got "
                f"{self.scheduler_decay_steps} ≤ {self.scheduler_warmup_steps}"
            )
        for kind in ("STATE", "ACTION"):
            mode = self.normalization_mapping.get(kind)
            if mode is None or NormalizationMode(mode) not in NORMALISED_MODES:
                raise ValueError(
                    f"TeleopLSTMConfig.normalization_mapping[{kind!r}] must be MEAN_STD or "
                    f"MIN_MAX, got {mode!r}"
                )

    # ---------------------------------------------------------------- LeRobot hooks
    @property
    def observation_delta_indices(self) -> list[int] | None:
        """Frames of one training window: the last ``train_window`` up to the sample's frame.
        None with ``fast_windows``: LeRobot loads the sampled frame and the preprocessor's
        window step gathers the window (the same frames, see windows.py)."""
        if self.fast_windows:
            return None
        return list(range(1 - self.train_window, 1))

    @property
    def action_delta_indices(self) -> list[int] | None:
        """One action more than frames: index k is the previous action of frame k and the
        target of frame k − 1 (None with ``fast_windows``, as above)."""
        if self.fast_windows:
            return None
        return list(range(-self.train_window, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
        )

    @property
    def int8_capable(self) -> bool:
        """Whether ``inference_dtype="int8"`` can run: the int8 kernel has an LSTM core only."""
        return self.core == "lstm"

    @property
    def policy_inputs(self) -> tuple[str, ...]:
        """The input features this configuration reads, in contract order."""
        skip = {OBS_HAND} if not self.hand_input else set()
        if not self.effort_input:
            skip.add(OBS_EFFORT)
        if not self.disturbance_input:
            skip.add(OBS_DISTURBANCE)
        if not self.ik_input:
            skip.add(OBS_IK)
        return tuple(k for k in POLICY_INPUTS if k not in skip)

    def validate_features(self) -> None:
        """Keep only the policy inputs this configuration reads and check their shapes (and the
        action's)."""
        expected_in, expected_out = contract_policy_features()
        have = dict(self.input_features or {})
        wanted = self.policy_inputs
        missing = [k for k in wanted if k not in have]
        for key, flag in (
            (OBS_EFFORT, "effort_input"),
            (OBS_DISTURBANCE, "disturbance_input"),
            (OBS_IK, "ik_input"),
        ):
            if missing == [key]:
                raise ValueError(
                    f"teleop_lstm with {flag}=true reads {key}, absent here (have: "
                    f"{', '.join(have)}): a dataset converted before it needs convert-sessions "
                    f"again (or --policy.{flag}=false)"
                )
        if missing == [OBS_HAND]:
            raise ValueError(
                f"teleop_lstm with hand_input=true reads {OBS_HAND}, absent here (have: "
                f'{", ".join(have)}): a checkpoint saved before it needs "hand_input": false '
                "in its config.json; a dataset converted before it needs convert-sessions again "
                "(or --policy.hand_input=false)"
            )
        if missing:
            raise ValueError(
                f"teleop_lstm needs input features {', '.join(wanted)}; missing "
                f"{', '.join(missing)} (have: {', '.join(have) or 'none'})"
            )
        for k in wanted:
            ft = expected_in[k]
            if tuple(have[k].shape) != ft.shape:
                raise ValueError(
                    f"teleop_lstm input {k} must have shape {ft.shape}, got {tuple(have[k].shape)}"
                )
        self.input_features = {k: have[k] for k in wanted}
        out = dict(self.output_features or {})
        if ACTION not in out or tuple(out[ACTION].shape) != expected_out[ACTION].shape:
            got = tuple(out[ACTION].shape) if ACTION in out else None
            raise ValueError(
                f"teleop_lstm output {ACTION} must have shape {expected_out[ACTION].shape}, "
                f"got {got}"
            )
        self.output_features = {ACTION: out[ACTION]}
