"""Actor and asymmetric critic of PPO fine-tuning.

The **actor is the BC policy itself**: a ``teleop_lstm`` loaded from a ``pretrained_model``
folder through LeRobot's factory, so a checkpoint of the fine-tuned actor is again such a folder.
Its mean is the plugin's own computation (``sequence_mean`` over minibatches, the plugin's
one-frame step in rollout, i.e. exactly ``select_action``); its Gaussian is the plugin's
``distribution`` with the learned ``log_std``. The BC normalisation is frozen: the statistics
of the folder's processors are read once into :class:`Normaliser` and never updated.

Released arms: an arm whose clutch is not engaged holds its last joint command (as
``PolicyController`` does) and applies the mean torque, so its 14 action dimensions (7 joint
targets, 7 torques) are not sampled and are masked out of the log-probability, the entropy and
the KL (:func:`arm_mask`).

The **critic** is its own MLP over the actor's observation plus privileged values
(:data:`CRITIC_FEATURES`), with a running normaliser of its inputs (saved in its state dict).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from teleop_data.contract import (
    ACTION,
    ACTION_DIM,
    DYNAMICS_DIM,
    ENV_STATE_DIM,
    HAND_POSE_DIM,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_ENV,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    STATE_DIM,
    TASK_DIM,
    VR_DIM,
    WRENCH_DIM,
)
from teleop_data.fileio import FileProblem
from teleop_data.policy_checkpoint import one_line

POLICY_TYPE = "teleop_lstm"
N_JOINTS = ACTION_DIM // 2

CRITIC_FEATURES: tuple[tuple[str, int], ...] = (
    (OBS_VR, VR_DIM),
    (OBS_STATE, STATE_DIM),  # normalised as the actor sees it
    (OBS_TASK, TASK_DIM),
    (OBS_ENV, ENV_STATE_DIM),
    ("privileged.wrench", WRENCH_DIM),
    ("privileged.hand_pose", HAND_POSE_DIM),
    ("privileged.dynamics", DYNAMICS_DIM),
    ("alpha", 1),
    ("time_left_s", 1),
)
"""The critic's inputs in order, with widths (101 in all: :data:`CRITIC_DIM`)."""
CRITIC_DIM = sum(w for _, w in CRITIC_FEATURES)
ACTOR_VISIBLE: tuple[str, ...] = (OBS_VR, OBS_STATE, OBS_TASK)
"""The critic inputs the actor also sees; a critic without privileged inputs sees only these."""


def critic_input_mask(privileged: bool) -> Tensor:
    """(CRITIC_DIM,) 1 where the critic may read its input, 0 where it may not: all ones
    with ``privileged``, else ones on :data:`ACTOR_VISIBLE` only."""
    parts = [
        torch.full((w,), 1.0 if privileged or key in ACTOR_VISIBLE else 0.0)
        for key, w in CRITIC_FEATURES
    ]
    return torch.cat(parts)


# ---------------------------------------------------------------------------- loading
def load_pretrained(path: str | Path, device: str = "cpu") -> tuple[Any, Any, Any]:
    """A ``teleop_lstm`` ``pretrained_model`` folder → (policy, preprocessor, postprocessor)
    through LeRobot's factory (plugin discovery, ``from_pretrained(strict=True)``). The
    policy's ``inference_dtype`` is set to float32 (PPO needs the fp32 mean) and the saved
    value kept in ``policy.saved_inference_dtype``."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    from teleop_data.controllers import PolicyController

    folder = PolicyController.check_folder(path)
    register_third_party_plugins()
    todo = "use a complete teleop_lstm pretrained_model folder"
    try:
        config = PreTrainedConfig.from_pretrained(folder)
    except Exception as e:  # draccus or the config's own checks: one line, naming the file
        raise FileProblem(folder / "config.json", f"does not parse ({one_line(e)})", todo) from None
    if config.type != POLICY_TYPE:
        raise ValueError(
            f"{folder}: PPO fine-tunes {POLICY_TYPE} policies, this one is {config.type!r}"
        )
    saved_dtype = config.inference_dtype
    config.inference_dtype = "float32"
    config.device = device
    try:
        policy = get_policy_class(config.type).from_pretrained(folder, config=config, strict=True)
        pre, post = make_pre_post_processors(
            config,
            pretrained_path=str(folder),
            preprocessor_overrides={"device_processor": {"device": device}},
        )
    except Exception as e:  # shapes, missing keys, damaged processor files
        raise FileProblem(folder, f"does not load ({one_line(e)})", todo) from None
    policy.saved_inference_dtype = saved_dtype
    return policy, pre, post


@dataclass(frozen=True)
class Normaliser:
    """The BC policy's frozen affine normalisation of ``observation.state`` and ``action``.

    normalise: (x − shift) / scale_in; unnormalise: a · scale_out + shift (LeRobot's
    formulas: for MEAN_STD scale_in = std + eps, scale_out = std). Arrays (28,) float32.
    """

    state_shift: np.ndarray
    state_scale: np.ndarray
    action_shift: np.ndarray
    action_scale_in: np.ndarray
    action_scale_out: np.ndarray
    extra_inputs: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
    """(shift, scale) (14,) of ``observation.effort`` / ``.disturbance`` / ``.ik``, those the
    policy normalises (None or absent: not)."""

    @classmethod
    def from_processors(cls, pre: Any, post: Any) -> Normaliser:
        """Read the statistics of the folder's normaliser and unnormaliser steps."""
        from lerobot.processor import NormalizerProcessorStep, UnnormalizerProcessorStep

        norm = next(s for s in pre.steps if isinstance(s, NormalizerProcessorStep))
        unnorm = next(s for s in post.steps if isinstance(s, UnnormalizerProcessorStep))
        s_shift, s_in, _ = _affine(norm, OBS_STATE, "STATE")
        a_shift, a_in, _ = _affine(norm, ACTION, "ACTION")
        a_shift2, _, a_out = _affine(unnorm, ACTION, "ACTION")
        if not np.array_equal(a_shift, a_shift2):
            raise ValueError("pre- and postprocessor disagree on the action statistics")
        keys = norm.normalize_observation_keys
        torques = {
            k: _affine(norm, k, "STATE")[:2]
            for k in (OBS_EFFORT, OBS_DISTURBANCE, OBS_IK)
            if k in norm.stats and (keys is None or k in keys)
        }
        return cls(s_shift, s_in, a_shift, a_in, a_out, torques)

    def state(self, x: np.ndarray) -> np.ndarray:
        """Physical ``observation.state`` (…, 28) → normalised float32."""
        return ((np.asarray(x, np.float32) - self.state_shift) / self.state_scale).astype(
            np.float32
        )

    def extra_input(self, key: str, x: Tensor) -> Tensor:
        """Physical ``observation.effort``, ``observation.disturbance`` (…, 14, N·m) or
        ``observation.ik`` (rad) → normalised, as the preprocessor does. ValueError when the
        folder has no statistics for ``key``."""
        if not self.extra_inputs or key not in self.extra_inputs:
            raise ValueError(
                f"the policy reads {key} but its preprocessor has no statistics for it: the "
                f"checkpoint was not trained on a dataset with {key}"
            )
        shift, scale = (torch.from_numpy(v) for v in self.extra_inputs[key])
        return (x - shift) / scale

    def action_to_physical(self, a: np.ndarray) -> np.ndarray:
        """Normalised action (…, 28) → rad (14) and N·m (14), float32."""
        return (np.asarray(a, np.float32) * self.action_scale_out + self.action_shift).astype(
            np.float32
        )

    def action_to_normalised(self, a: np.ndarray) -> np.ndarray:
        return ((np.asarray(a, np.float32) - self.action_shift) / self.action_scale_in).astype(
            np.float32
        )


def _affine(step: Any, key: str, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shift, scale_in, scale_out) of ``key`` in a LeRobot (un)normaliser step."""
    from lerobot.configs import NormalizationMode

    mode = NormalizationMode(step.norm_map[kind])
    stats = {k: np.asarray(v, dtype=np.float32) for k, v in step.stats[key].items()}
    eps = np.float32(step.eps)
    if mode is NormalizationMode.MEAN_STD:
        return stats["mean"], stats["std"] + eps, stats["std"]
    if mode is NormalizationMode.MIN_MAX:
        half = (stats["max"] - stats["min"]) / 2
        denom = np.where(half == 0, eps / 2, half)
        return stats["min"] + half, denom, denom
    raise ValueError(f"{key}: normalisation mode {mode} is not supported by fine-tuning")


# ---------------------------------------------------------------------------- masks, carries
def arm_mask_numpy(active: np.ndarray) -> np.ndarray:
    """Per-arm engaged flags (…, 2) → per-dimension mask (…, 28) bool: left arm = joint targets
    0–6 and torques 14–20, right arm = 7–13 and 21–27."""
    per_joint = np.repeat(np.asarray(active, dtype=bool), N_JOINTS // 2, axis=-1)  # (…, 14)
    return np.concatenate([per_joint, per_joint], axis=-1)


def arm_mask(active: Tensor | np.ndarray) -> Tensor:
    """:func:`arm_mask_numpy` as a bool tensor (CPU)."""
    if isinstance(active, Tensor):
        active = active.detach().cpu().numpy()
    return torch.from_numpy(arm_mask_numpy(active))


def start_carry(policy: Any, vr: Tensor, state: Tensor) -> Any:
    """The carry that makes the plugin's step/sequence start an episode at the frame
    (``vr`` (B, 14), normalised ``state`` (B, 28)): history = that frame repeated, previous
    action 0, previous VR = this VR, LSTM state 0 (equal to passing ``carry=None``)."""
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import Carry

    cfg = policy.config
    b = state.shape[0]
    frame = torch.cat([state, state.new_zeros(b, ACTION_DIM)], dim=-1)
    hist = frame[:, None].expand(b, cfg.history - 1, frame.shape[-1]).clone()
    zeros = state.new_zeros(cfg.lstm_layers, b, cfg.lstm_hidden)
    return Carry(hist, vr.clone(), zeros, zeros.clone(), state.new_zeros(b, ACTION_DIM))


def carry_rows(carry: Any, rows: Tensor | np.ndarray) -> Any:
    """The carry of batch rows ``rows`` (LSTM state has the batch on dim 1)."""
    idx = torch.as_tensor(rows, dtype=torch.long)
    return type(carry)(
        carry.hist[idx],
        carry.vr_prev[idx],
        carry.h[:, idx],
        carry.c[:, idx],
        carry.last_action[idx],
    )


def carry_set_rows(carry: Any, rows: Tensor | np.ndarray, new: Any) -> Any:
    """``carry`` with rows ``rows`` replaced by the rows of ``new`` (same order)."""
    idx = torch.as_tensor(rows, dtype=torch.long)
    parts = []
    for name, old, nv in zip(carry._fields, carry, new, strict=True):
        t = old.clone()
        if name in ("h", "c"):
            t[:, idx] = nv
        else:
            t[idx] = nv
        parts.append(t)
    return type(carry)(*parts)


def carry_to_numpy(carry: Any) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy() for k, v in carry._asdict().items()}


def carry_from_numpy(policy: Any, d: dict[str, np.ndarray]) -> Any:
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import Carry

    return Carry(**{k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in d.items()})


# ---------------------------------------------------------------------------- actor
class Actor:
    """The teleop_lstm policy as PPO's actor (mean = the plugin's, Gaussian = the plugin's)."""

    def __init__(self, policy: Any, normaliser: Normaliser) -> None:
        self.policy = policy
        self.norm = normaliser

    def parameters(self):
        return self.policy.parameters()

    def set_trainable(self, which: str) -> list[nn.Parameter]:
        """Freeze every weight except those ``which`` names (``all``, ``head``, ``last_layer``:
        the head's output ``nn.Linear``; the log-std is always trained) and return the trained
        ones, in module order."""
        p = self.policy
        if which == "all":
            keep = set(p.parameters())
        elif which == "head":
            keep = set(p.head.parameters())
        elif which == "last_layer":
            keep = set(p.head[-1].parameters())
        else:
            raise ValueError(f"trainable must be one of all, head, last_layer, got {which!r}")
        keep.add(p.log_std)
        for w in p.parameters():
            w.requires_grad_(w in keep)
        return [w for w in p.parameters() if w.requires_grad]

    def init_std(self, std_q_rad: float, std_tau_nm: float) -> None:
        """Set log_std so the std is ``std_q_rad`` (rad) on the joint targets and
        ``std_tau_nm`` (N·m) on the torques, through the action scales."""
        phys = np.r_[np.full(N_JOINTS, std_q_rad), np.full(N_JOINTS, std_tau_nm)]
        norm_std = phys / self.norm.action_scale_out.astype(np.float64)
        with torch.no_grad():
            self.policy.log_std.copy_(torch.as_tensor(np.log(norm_std), dtype=torch.float32))

    def physical_std(self) -> np.ndarray:
        """(28,) current std in rad / N·m."""
        return self.policy.std.detach().numpy() * self.norm.action_scale_out

    def context(
        self,
        task: Tensor,
        vr: Tensor,
        hand: Tensor,
        effort: Tensor | None = None,
        disturbance: Tensor | None = None,
        ik: Tensor | None = None,
    ) -> Tensor:
        """The policy's context input (B, ·, C) from ``observation.task`` (·, 6),
        ``observation.vr``, ``observation.hand`` (·, 14) and the physical
        ``observation.effort`` and ``observation.disturbance`` (·, 14, N·m each; normalised
        here with the folder's statistics when the policy reads them): what :meth:`step` and
        :meth:`sequence_mean` take as ``task`` (the plugin's ``context_input``)."""
        c = self.policy.config
        if effort is not None and getattr(c, "effort_input", False):
            effort = self.norm.extra_input(OBS_EFFORT, effort)
        if disturbance is not None and getattr(c, "disturbance_input", False):
            disturbance = self.norm.extra_input(OBS_DISTURBANCE, disturbance)
        if ik is not None and getattr(c, "ik_input", False):
            ik = self.norm.extra_input(OBS_IK, ik)
        return self.policy.context_input(task, vr, hand, effort, disturbance, ik)

    @torch.no_grad()
    def step(self, vr: Tensor, state: Tensor, task: Tensor, carry: Any) -> tuple[Tensor, Any]:
        """One frame for a batch (B, ·) of normalised inputs (``task``: the context,
        :meth:`context`) from an explicit ``carry`` → (mean (B, 28), next carry): the
        computation of ``select_action``."""
        return self.policy.step_frame(vr, state, task, carry)

    def sequence_mean(
        self, vr: Tensor, state: Tensor, task: Tensor, prev: Tensor, carry: Any
    ) -> Tensor:
        """Means (B, T, 28) of sequences (B, T, ·) from their start ``carry`` (one call)."""
        mean, _ = self.policy.sequence_mean(vr, state, task, prev, carry)
        return mean

    def log_prob(self, mean: Tensor, action: Tensor, mask: Tensor) -> Tensor:
        """Σ over the engaged dims of the Gaussian log-density (…,)."""
        lp = self.policy.distribution(mean).log_prob(action)
        return (lp * mask).sum(-1)

    @staticmethod
    def log_prob_given_std(mean: Tensor, action: Tensor, mask: Tensor, std: Tensor) -> Tensor:
        """:meth:`log_prob` with the std (28,) given (``policy.std``, fixed over a rollout):
        the plugin's Gaussian written out in the operations of ``torch.distributions.Normal``
        (the same values) without building the distribution and validating its arguments,
        which costs more than the arithmetic at rollout batch sizes. (…, 28) → (…,)."""
        scale = std.expand_as(mean)
        var = scale**2
        lp = -((action - mean) ** 2) / (2 * var) - scale.log() - math.log(math.sqrt(2 * math.pi))
        return (lp * mask).sum(-1)

    def entropy(self, mask: Tensor) -> Tensor:
        """Σ over the engaged dims of the Gaussian entropy (…,)."""
        ent = 0.5 + 0.5 * math.log(2 * math.pi) + self.policy.log_std
        return (ent * mask).sum(-1)


def gaussian_kl(
    mean_p: Tensor, log_std_p: Tensor, mean_q: Tensor, log_std_q: Tensor, mask: Tensor
) -> Tensor:
    """KL(p ‖ q) of diagonal Gaussians summed over the masked dims (…,)."""
    var_p, var_q = (2 * log_std_p).exp(), (2 * log_std_q).exp()
    kl = log_std_q - log_std_p + (var_p + (mean_p - mean_q).square()) / (2 * var_q) - 0.5
    return (kl * mask).sum(-1)


# ---------------------------------------------------------------------------- critic
class RunningNorm(nn.Module):
    """Running mean/variance of the critic's inputs (Chan's parallel update), as buffers."""

    def __init__(self, dim: int, clip: float = 10.0) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.clip = clip

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n = x.shape[0]
        if n == 0:
            return
        m, v = x.mean(0), x.var(0, unbiased=False)
        tot = self.count + n
        delta = m - self.mean
        self.mean += delta * n / tot
        self.var = (self.var * self.count + v * n + delta.square() * self.count * n / tot) / tot
        self.count = tot

    def forward(self, x: Tensor) -> Tensor:
        std = self.var.sqrt().clamp_min(1e-4).to(x.dtype)
        return ((x - self.mean.to(x.dtype)) / std).clamp(-self.clip, self.clip)


class Critic(nn.Module):
    """V(s) over :data:`CRITIC_FEATURES` (…, 101) → (…,): input normaliser → MLP (ELU,
    LayerNorm after the first layer) → linear, predicting the return in units of a running
    return normaliser (``ret_norm``: the value is prediction × std + mean, so the regression
    target has unit scale whatever the reward weights)."""

    def __init__(self, hidden: tuple[int, ...] = (256, 256), privileged: bool = True) -> None:
        super().__init__()
        self.norm = RunningNorm(CRITIC_DIM)
        # Not saved: a function of the config, so older checkpoints load unchanged.
        self.register_buffer("input_mask", critic_input_mask(privileged), persistent=False)
        self.ret_norm = RunningNorm(1, clip=float("inf"))
        layers: list[nn.Module] = []
        d = CRITIC_DIM
        for i, h in enumerate(hidden):
            layers += [nn.Linear(d, h)]
            if i == 0:
                layers.append(nn.LayerNorm(h))
            layers.append(nn.ELU())
            d = h
        layers.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*layers)

    def normalized(self, x: Tensor) -> Tensor:
        """The prediction in return-normaliser units (…,)."""
        return self.net(self.norm(x) * self.input_mask.to(x.dtype)).squeeze(-1)

    def normalize_returns(self, r: Tensor) -> Tensor:
        return self.ret_norm(r[..., None]).squeeze(-1)

    def forward(self, x: Tensor) -> Tensor:
        std = self.ret_norm.var.sqrt().clamp_min(1e-4).to(x.dtype)
        return self.normalized(x) * std + self.ret_norm.mean.to(x.dtype)


def critic_observation(
    obs: dict[str, np.ndarray], info: dict[str, np.ndarray], norm: Normaliser
) -> np.ndarray:
    """Batched obs and info (N, ·) → critic input (N, CRITIC_DIM) float32 (state normalised as
    the actor's; α NaN where an episode runs no α → 0)."""
    n = len(obs[OBS_STATE])
    out = np.empty((n, CRITIC_DIM), np.float32)
    write_critic_observation(out, obs, info, norm.state(obs[OBS_STATE]))
    return np.nan_to_num(out, nan=0.0, copy=False)


def write_critic_observation(
    out: np.ndarray, obs: dict[str, np.ndarray], info: dict[str, np.ndarray], state: np.ndarray
) -> None:
    """Write the critic input of batched obs and info into ``out`` (N, CRITIC_DIM) float32,
    given the normalised ``state`` (N, 28) the actor saw. NaNs are kept (α is NaN where an
    episode runs no α): :func:`critic_observation` replaces them with 0, a rollout buffer does
    it once for all its ticks (``np.nan_to_num`` is elementwise: the same values)."""
    n, col = out.shape[0], 0
    for key, width in CRITIC_FEATURES:
        v = state if key == OBS_STATE else obs[key] if key in obs else info[key]
        out[:, col : col + width] = np.reshape(v, (n, width))  # cast to float32 on write
        col += width
