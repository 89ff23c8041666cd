"""The ``teleop_lstm`` policy: a recurrent teleoperation policy for the G1 arms (or, with
``core="mlp"``, its feed-forward ablation).

Per control frame (50 Hz) the network sees

- **VR targets, relative encoding** (30, :func:`vr_encoding`): per hand the target position (3,
  m, torso frame), the target's velocity (3, m/s: change since the previous frame ×
  ``vr_delta_scale``), its rotation as the first two columns of the rotation matrix (6:
  continuous, blind to the q/−q sign) and its angular velocity (3, rad/s: the rotation since the
  previous frame, in the previous target's frame). No FK is needed: the contract's targets start
  at the measured hand pose at the clutch latch (so the absolute VR frame never matters), the
  joint positions in the proprioception tell the network where the hand is, and the per-frame
  changes carry the operator's motion independently of where the hand happens to be.
- **Proprioception** (``history`` × 56): joint positions, velocities and the previous action, for
  the current frame and the ``history − 1`` before it, newest first (normalised units).
- **Context** (6, + 12, + 14): ``observation.task`` as it is; with ``hand_input``, the tracking
  error of each hand (12, :func:`hand_error`): the VR target against ``observation.hand``, the
  palm pose forward kinematics gives for the measured joints. Without it the network has to
  learn the arm's kinematics to know how far the hand is from its target (the paper's inputs);
  with it the relative output can act on the error it sees (docs/design.md § Policy). With
  ``effort_input``, ``observation.effort`` (14, normalised): the motors' mean torque of the
  previous tick, from which (with the joint history) an external push can be told apart from
  the arm's own dynamics, as the disturbance observer of ``ik_dob`` does; with
  ``disturbance_input``, ``observation.disturbance`` (14, normalised): that observer's estimate.

Encoders → concatenation → MLP trunk (512, 256) → LSTM → head → the mean of a Gaussian over the
normalised action (14 joint position targets, 14 feed-forward torques); a learned, state-independent
log-std completes the Gaussian for PPO. BC trains the mean with an L2 loss masked by padding.

``core="mlp"`` (the paper's "MLP instead of LSTM" ablation) replaces the LSTM by
``lstm_layers`` × (Linear(·, ``lstm_hidden``) + activation): everything else is the same, and
the policy's only memory is its proprioception history (with the previous action, if it is an
input) and the previous VR targets. Its :class:`Carry` keeps the LSTM fields h, c as zeros of
the same shape, handed through unchanged.

Episode start (rollout after :meth:`TeleopLSTMPolicy.reset`, or training windows that reach back
before an episode's first frame): the history repeats the first frame, the previous action is
zero (the dataset mean, in normalised units), the target velocity is zero and the LSTM state is
zero. Training windows are shifted per sample so that the LSTM starts at an episode's first frame,
which makes a window's outputs equal to ``select_action`` run from ``reset()`` over the same
frames (tested to 1e-5). Windows that start mid-episode lose their first ``burn_in`` frames from the
loss (their history and LSTM state are truncated).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from teleop_lstm_constants import (
    ACTION,
    ACTION_DIM,
    DISTURBANCE_DIM,
    EFFORT_DIM,
    IK_DIM,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    TASK_DIM,
)
from torch import Tensor, nn

from .configuration_teleop_lstm import TeleopLSTMConfig
from .int8_kernel import Int8Step, hand_context

N_JOINTS = ACTION_DIM // 2
FRAME_DIM = 2 * N_JOINTS + ACTION_DIM  # q, q̇ (normalised state) and the previous action
VR_FEATURES = 30
HAND_ERROR_FEATURES = 12

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "elu": nn.ELU,
    "relu": nn.ReLU,
    "silu": nn.SiLU,
    "tanh": nn.Tanh,
    "gelu": nn.GELU,
}


class Carry(NamedTuple):
    """Recurrent state between frames (batch B).

    hist (B, history − 1, 56): the previous frames' proprioception inputs, oldest first;
    vr_prev (B, 14): the previous frame's VR targets; h, c (layers, B, lstm_hidden): LSTM state
    (with ``core="mlp"``: zeros, handed through unchanged); last_action (B, 28): the previous
    action (normalised) that the next frame sees.
    """

    hist: Tensor
    vr_prev: Tensor
    h: Tensor
    c: Tensor
    last_action: Tensor

    def detach(self) -> Carry:
        return Carry(*(t.detach() for t in self))


def mlp(in_dim: int, dims: list[int], activation: str, layer_norm: bool) -> nn.Sequential:
    """Linear → activation per size in ``dims``; a LayerNorm after the last one if asked."""
    layers: list[nn.Module] = []
    d = in_dim
    for out in dims:
        layers += [nn.Linear(d, out), _ACTIVATIONS[activation]()]
        d = out
    if layer_norm:
        layers.append(nn.LayerNorm(d))
    return nn.Sequential(*layers)


def _product_table(conj_left: bool) -> Tensor:
    """(4, 4, 4) table T with Σ_ij x_i y_j T[i, j] = x* ⊗ y (``conj_left``) or x ⊗ y* (Hamilton,
    w x y z): a quaternion product as a bilinear map of the outer product."""
    table = torch.zeros(4, 4, 4)
    eye = torch.eye(4)
    conj = torch.tensor([1.0, -1.0, -1.0, -1.0])
    for i in range(4):
        a = eye[i] * conj if conj_left else eye[i]
        for j in range(4):
            b = eye[j] if conj_left else eye[j] * conj
            table[i, j, 0] = a[0] * b[0] - (a[1:] * b[1:]).sum()
            table[i, j, 1:] = a[0] * b[1:] + b[0] * a[1:] + torch.linalg.cross(a[1:], b[1:])
    return table


def vr_encoding_matrices(delta_scale: float) -> tuple[Tensor, Tensor]:
    """Fixed matrices of :func:`vr_encoding` for a frame-change scale ``delta_scale`` (1/s).

    ``lin`` (28, 12): [vr, vr_prev] → positions (6) and velocities (6, ``delta_scale`` × Δp).
    ``quad`` (16, 10) over outer products q_i·q'_j (index 4i + j, order w x y z): columns 0–5
    give the first two columns of R(q) from q ⊗ q (homogeneous, so exact for unit q); columns
    6–9 give q_prev* ⊗ q (Hamilton) from q_prev ⊗ q, its vector part times 2·``delta_scale``.
    """
    lin = torch.zeros(28, 12)
    for k in range(2):
        for i in range(3):
            lin[7 * k + i, 3 * k + i] = 1.0
            lin[7 * k + i, 6 + 3 * k + i] = delta_scale
            lin[14 + 7 * k + i, 6 + 3 * k + i] = -delta_scale
    w, x, y, z = range(4)
    r6 = torch.zeros(4, 4, 6)
    terms = [
        [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],  # R00
        [(2, x, y), (2, w, z)],  # R10
        [(2, x, z), (-2, w, y)],  # R20
        [(2, x, y), (-2, w, z)],  # R01
        [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],  # R11
        [(2, y, z), (2, w, x)],  # R21
    ]
    for k, ts in enumerate(terms):
        for c, i, j in ts:
            r6[i, j, k] += c
    rel = _product_table(conj_left=True)
    rel[..., 1:] *= 2.0 * delta_scale
    return lin, torch.cat([r6, rel], dim=-1).reshape(16, 10)


def vr_encoding(vr: Tensor, vr_prev: Tensor, lin: Tensor, quad: Tensor) -> Tensor:
    """Relative encoding of VR targets (…, 14) given the previous frame's (…, 14) → (…, 30).

    Layout: positions (6, m: left, right), velocities (6, m/s: ``delta_scale`` × Δp), rotations
    (12: per hand the first two columns of R), angular velocities (6, rad/s: ``delta_scale`` ×
    2·w·v of q_rel = q_prev* ⊗ q, i.e. sin θ times the axis of the frame's rotation, in the
    previous target's frame). Every term is even in q and in q_prev, so quaternion signs never
    matter. ``lin``, ``quad``: from :func:`vr_encoding_matrices`.
    """
    x = torch.cat([vr, vr_prev], dim=-1)  # (…, 28)
    q = x.unflatten(-1, (4, 7))[..., 3:]  # (…, 4, 4): now left, right, prev left, right
    q = q * torch.rsqrt((q * q).sum(-1, keepdim=True).clamp_min(1e-12))
    qn = q[..., :2, :]
    outer = (q[..., :, :, None] * torch.cat([qn, qn], dim=-2)[..., None, :]).flatten(-2)
    f = outer @ quad  # (…, 4, 10)
    r6 = f[..., :2, :6].flatten(-2)
    omega = (f[..., 2:, 6:7] * f[..., 2:, 7:]).flatten(-2)
    return torch.cat([x @ lin, r6, omega], dim=-1)


def hand_error_matrices(scale_m: float, scale_rad: float) -> tuple[Tensor, Tensor]:
    """Fixed matrices of :func:`hand_error` for the scales ``scale_m`` (m) and ``scale_rad``.

    ``lin`` (28, 6): [vr, hand] → position errors target − palm (left, right) / ``scale_m``.
    ``rel`` (16, 4) over outer products q_target,i · q_palm,j (index 4i + j, order w x y z): the
    Hamilton product q_target ⊗ q_palm* (w, x, y, z); its vector part times 2·w/``scale_rad`` is
    the rotation error.
    """
    lin = torch.zeros(28, 6)
    for k in range(2):
        for i in range(3):
            lin[7 * k + i, 3 * k + i] = 1.0 / scale_m
            lin[14 + 7 * k + i, 3 * k + i] = -1.0 / scale_m
    return lin, _product_table(conj_left=False).reshape(16, 4)


def hand_error(vr: Tensor, hand: Tensor, lin: Tensor, rel: Tensor, scale_rad: float) -> Tensor:
    """Tracking error of the VR targets (…, 14) against the measured palm poses (…, 14), both
    left then right position (m) + quaternion (wxyz), torso frame → (…, 12).

    Layout: position errors target − palm (6: left, right) / ``scale_m``, then rotation errors
    (6: per hand 2·w·v of q_target ⊗ q_palm*, i.e. sin θ times the axis of the rotation that
    takes the palm to the target, torso frame) / ``scale_rad``. Even in both quaternions' signs.
    ``lin``, ``rel``: from :func:`hand_error_matrices` (the scales are folded into them; a
    dozen tensor operations, which is what a batch-1 rollout pays for).
    """
    x = torch.cat([vr, hand], dim=-1)  # (…, 28)
    q = x.unflatten(-1, (4, 7))[..., 3:]  # (…, 4, 4): targets left, right, palms left, right
    q = q * torch.rsqrt((q * q).sum(-1, keepdim=True).clamp_min(1e-12))
    outer = (q[..., :2, :, None] * q[..., 2:, None, :]).flatten(-2)  # (…, 2, 16)
    f = outer @ rel  # (…, 2, 4): q_target ⊗ q_palm* per hand
    rot = ((2.0 / scale_rad) * f[..., :1] * f[..., 1:]).flatten(-2)
    return torch.cat([x @ lin, rot], dim=-1)


def run_mlp(seq: nn.Sequential, x: Tensor) -> Tensor:
    """``seq(x)`` without the per-module call machinery (hooks), which costs more than the
    arithmetic at batch size 1 on CPU."""
    for m in seq:
        x = m.forward(x)
    return x


class TeleopLSTMPolicy(PreTrainedPolicy):
    """LeRobot policy ``teleop_lstm`` (see the module docstring for the architecture).

    All tensors this class sees are normalised by the processors (``observation.state`` and
    ``action``); ``observation.vr`` and ``observation.task`` arrive in their own units.
    """

    config_class = TeleopLSTMConfig
    name = "teleop_lstm"

    def __init__(self, config: TeleopLSTMConfig, **kwargs) -> None:  # dataset_meta, dataset_stats
        super().__init__(config)
        config.validate_features()
        self.config: TeleopLSTMConfig = config
        dataset_meta = kwargs.get("dataset_meta")
        if config.fast_windows and dataset_meta is not None:
            from .windows import bind_training_dataset

            bind_training_dataset(dataset_meta)  # training: the preprocessor's window step
        act, ln = config.activation, config.layer_norm
        self.vr_encoder = mlp(VR_FEATURES, config.vr_dims, act, ln)
        self.proprio_encoder = mlp(config.history * FRAME_DIM, config.proprio_dims, act, ln)
        self.task_encoder = mlp(self.context_dim, config.task_dims, act, ln)
        fused = config.vr_dims[-1] + config.proprio_dims[-1] + config.task_dims[-1]
        self.trunk = mlp(fused, config.trunk_dims, act, ln)
        self.lstm: nn.LSTM | None = None  # core="lstm" (state-dict keys lstm.*)
        self.mlp_core: nn.Sequential | None = None  # core="mlp" (keys mlp_core.*)
        if config.core == "lstm":
            self.lstm = nn.LSTM(
                config.trunk_dims[-1], config.lstm_hidden, config.lstm_layers, batch_first=True
            )
        else:  # one Linear + activation of the LSTM's width per LSTM layer
            widths = [config.lstm_hidden] * config.lstm_layers
            self.mlp_core = mlp(config.trunk_dims[-1], widths, act, False)
        head: list[nn.Module] = [mlp(config.lstm_hidden, config.head_dims, act, False)]
        head_in = config.head_dims[-1] if config.head_dims else config.lstm_hidden
        head.append(nn.Linear(head_in, ACTION_DIM))
        self.head = nn.Sequential(*head)
        self.log_std = nn.Parameter(torch.full((ACTION_DIM,), float(config.log_std_init)))
        lin, quad = vr_encoding_matrices(config.vr_delta_scale)
        self.register_buffer("_vr_lin", lin, persistent=False)
        self.register_buffer("_vr_quad", quad, persistent=False)
        h_lin, h_rel = hand_error_matrices(config.hand_error_scale_m, config.hand_error_scale_rad)
        self.register_buffer("_hand_lin", h_lin, persistent=False)
        self.register_buffer("_hand_rel", h_rel, persistent=False)
        if config.action_mode != "absolute":
            # Normalisation scales of the 14 joints the offset starts from (measured, or the IK
            # solution) and of the targets (saved: a checkpoint reloads without the dataset),
            # see :meth:`_to_absolute`.
            q_scale, a_scale = _relative_scales(config, kwargs.get("dataset_stats"))
            self.register_buffer("rel_q_scale", q_scale)
            self.register_buffer("rel_a_scale", a_scale)
        self._carry: Carry | None = None
        self._int8: Int8Step | None = None  # built at the first int8 select_action

    @property
    def context_dim(self) -> int:
        """Width of the context encoder's input: 6, + 12 with ``hand_input``, + 14 with
        ``effort_input``, + 14 with ``disturbance_input``."""
        c = self.config
        return (
            TASK_DIM
            + HAND_ERROR_FEATURES * c.hand_input
            + EFFORT_DIM * c.effort_input
            + DISTURBANCE_DIM * c.disturbance_input
            + IK_DIM * c.ik_input
        )

    def context_input(
        self,
        task: Tensor,
        vr: Tensor,
        hand: Tensor | None,
        effort: Tensor | None = None,
        disturbance: Tensor | None = None,
        ik: Tensor | None = None,
    ) -> Tensor:
        """The context encoder's input (…, :attr:`context_dim`) from ``observation.task``
        (…, 6), ``observation.vr`` and ``observation.hand`` (…, 14; ignored and may be None
        without ``hand_input``), the normalised ``observation.effort`` and
        ``observation.disturbance`` (…, 14 each; ignored and may be None without
        ``effort_input`` / ``disturbance_input``)."""
        return self.context_tail(self._hand_context(task, vr, hand), effort, disturbance, ik)

    def context_tail(
        self,
        ctx: Tensor,
        effort: Tensor | None,
        disturbance: Tensor | None,
        ik: Tensor | None = None,
    ) -> Tensor:
        """``ctx`` (task and hand error) with the inputs the config reads appended: the
        normalised effort, disturbance and IK solution, in that order (the IK solution last:
        ``action_mode="ik_residual"`` reads it back from there, :meth:`_to_absolute`)."""
        parts = [ctx]
        wanted = (
            (
                self.config.effort_input,
                OBS_EFFORT,
                effort,
                "the motors' mean torque of the previous tick",
            ),
            (
                self.config.disturbance_input,
                OBS_DISTURBANCE,
                disturbance,
                "the disturbance observer's external-torque estimate",
            ),
            (self.config.ik_input, OBS_IK, ik, "the IK solution of the VR targets"),
        )
        for on, key, x, what in wanted:
            if not on:
                continue
            if x is None:
                raise ValueError(
                    f"teleop_lstm with {key.split('.')[1]}_input=True needs {key} (14) among "
                    f"its inputs: {what} (the rollout and convert-sessions provide it)"
                )
            parts.append(x.to(ctx.dtype))
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def _hand_context(self, task: Tensor, vr: Tensor, hand: Tensor | None) -> Tensor:
        """``observation.task`` and, with ``hand_input``, the tracking error (…, 6 or 18)."""
        if not self.config.hand_input:
            return task
        if hand is None:
            raise ValueError(
                f"teleop_lstm with hand_input=True needs {OBS_HAND} (14) among its inputs: the "
                "palm poses of the measured joints (the environment and convert-sessions provide "
                "it)"
            )
        err = hand_error(vr, hand, self._hand_lin, self._hand_rel, self.config.hand_error_scale_rad)
        return torch.cat([task, err], dim=-1)

    def _batch_context(self, batch: dict[str, Tensor]) -> Tensor:
        return self.context_input(
            batch[OBS_TASK],
            batch[OBS_VR],
            batch.get(OBS_HAND),
            batch.get(OBS_EFFORT),
            batch.get(OBS_DISTURBANCE),
            batch.get(OBS_IK),
        )

    # ---------------------------------------------------------------- LeRobot API
    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Forget the recurrent state and history: call at every episode start."""
        self._carry = None

    def train(self, mode: bool = True) -> TeleopLSTMPolicy:
        self._int8 = None  # weights may change in training: requantise at the next call
        return super().train(mode)

    def _apply(self, fn, recurse: bool = True):  # .to(), .float(), …: requantise
        self._int8 = None
        return super()._apply(fn, recurse)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        self._int8 = None  # assign=True replaces the parameter objects
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One frame: ``batch`` holds (B, D) normalised inputs; returns the mean action (B, 28)
        (normalised) and carries the LSTM state, history and previous action to the next call."""
        mean, self._carry = self._step(batch, self._carry)
        return mean

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """A recurrent policy has no chunk: the next action as a chunk of one (B, 1, 28),
        without advancing the carried state."""
        mean, _ = self._step(batch, self._carry)
        return mean[:, None]

    def forward(
        self, batch: dict[str, Tensor], reduction: str = "mean"
    ) -> tuple[Tensor, dict[str, float]]:
        """BC loss on a batch of windows: L2 between the mean and the dataset action, averaged
        over the 28 dimensions and the valid frames (not padded, not burn-in); in ``relative``
        mode the joint half is measured in units of the relative output (``relative_action_scale``
        rad), as if the dataset's actions were normalised as offsets from the measured joints.

        ``batch``: ``observation.{vr,state,task}`` and, with ``hand_input``, ``observation.hand``
        (B, T, ·), ``action`` (B, T + 1, 28) and the ``*_is_pad`` masks from LeRobot's delta
        indices. ``reduction="none"`` gives the loss per sample (B,).
        """
        mean, valid = self.sequence_outputs(batch)
        target = batch[ACTION][:, 1:]
        err = (mean - target).square()  # (B, T, 28)
        if self.config.action_mode != "absolute":
            # The joint error in units of the relative output r (see _to_absolute): a_n errs by
            # s_rel/s_a per unit of r, so weighting by (s_a/s_rel)² makes the loss the L2 of r.
            w_q = (self.rel_a_scale / self.config.relative_action_scale).square()
            err = torch.cat([err[..., :N_JOINTS] * w_q, err[..., N_JOINTS:]], dim=-1)
        w = valid.to(err.dtype)
        per_frame = err.mean(-1)
        n = w.sum().clamp_min(1.0)
        loss_q = (err[..., :N_JOINTS].mean(-1) * w).sum() / n
        loss_tau = (err[..., N_JOINTS:].mean(-1) * w).sum() / n
        info = {
            "l2_q": float(loss_q.detach()),
            "l2_tau": float(loss_tau.detach()),
            "valid_frac": float(w.mean().detach()),
            "std_mean": float(self.log_std.detach().exp().mean()),
        }
        if reduction == "none":
            return (per_frame * w).sum(1) / w.sum(1).clamp_min(1.0), info
        if reduction != "mean":
            raise ValueError(f"forward: reduction must be 'mean' or 'none', got {reduction!r}")
        return (per_frame * w).sum() / n, info

    # ---------------------------------------------------------------- sequences
    def sequence_outputs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Means (B, T, 28) for every frame of the windows in ``batch`` (frame order kept) and
        the loss mask (B, T) bool: frames that are real and have a full context."""
        vr, state, task = batch[OBS_VR], batch[OBS_STATE], self._batch_context(batch)
        actions = batch[ACTION]
        if state.ndim != 3 or actions.ndim != 3 or actions.shape[1] != state.shape[1] + 1:
            raise ValueError(
                "teleop_lstm.forward needs windows: observation.* (B, T, D) and action "
                f"(B, T + 1, 28); got observation.state {tuple(state.shape)}, "
                f"action {tuple(actions.shape)}"
            )
        b, t = state.shape[:2]
        dev = state.device
        obs_pad = batch.get(f"{OBS_STATE}_is_pad")
        obs_pad = torch.zeros(b, t, dtype=torch.bool, device=dev) if obs_pad is None else obs_pad
        act_pad = batch.get(f"{ACTION}_is_pad")
        act_pad = (
            torch.zeros(b, t + 1, dtype=torch.bool, device=dev) if act_pad is None else act_pad
        )
        prev = actions[:, :-1]
        prev = torch.where(act_pad[:, :-1, None], torch.zeros_like(prev), prev)
        if not self.config.prev_action_input:
            prev = torch.zeros_like(prev)
        elif self.training and self.config.prev_action_noise > 0:
            prev = prev + self.config.prev_action_noise * torch.randn_like(prev)
        # Pads come first (indices ≤ 0 only reach back before an episode's start): roll each
        # window left by its pad count so its real frames start at 0 with a fresh state.
        n_pad = obs_pad.sum(1)  # (B,)
        ar = torch.arange(t, device=dev)
        idx = (ar[None] + n_pad[:, None]) % t  # (B, T): rolled position → frame
        vr_r, state_r, task_r, prev_r = (_gather_time(x, idx) for x in (vr, state, task, prev))
        mean_r, _ = self.sequence_mean(vr_r, state_r, task_r, prev_r, None)
        inv = (ar[None] - n_pad[:, None]) % t  # frame → rolled position
        mean = _gather_time(mean_r, inv)
        # A window whose first frame's previous action is a pad holds its episode's start: all
        # its real frames have their true (episode-start) context.
        full_context = (ar[None] >= self.config.burn_in) | act_pad[:, :1]
        valid = ~obs_pad & ~act_pad[:, 1:] & full_context
        return mean, valid

    def sequence_mean(
        self,
        vr: Tensor,
        state: Tensor,
        task: Tensor,
        prev_action: Tensor,
        carry: Carry | None = None,
    ) -> tuple[Tensor, Carry]:
        """The network over a sequence: inputs (B, T, ·) normalised (``task`` is the context,
        :meth:`context_input`; ``prev_action`` (B, T, 28) is each frame's previous action), from
        ``carry`` (None: an episode start). Returns the
        means (B, T, 28) and the carry after the last frame, whose ``last_action`` is the last
        mean. One LSTM call (``core="mlp"``: one MLP call; h, c handed through): the building
        block for BC and for PPO minibatches."""
        b, t = state.shape[:2]
        h = self.config.history
        frame = torch.cat([state, prev_action], dim=-1)  # (B, T, 56)
        if carry is None:
            hist_prev = frame[:, :1].expand(b, h - 1, FRAME_DIM)
            vr_prev0 = vr[:, :1]
            hc = None
        else:
            hist_prev, vr_prev0, hc = carry.hist, carry.vr_prev[:, None], (carry.h, carry.c)
        ext = torch.cat([hist_prev, frame], dim=1)  # (B, T + H − 1, 56)
        # (B, T, 56, H) windows, newest last → newest first, flattened to (B, T, H·56).
        hist = ext.unfold(1, h, 1).flip(-1).transpose(-1, -2).reshape(b, t, h * FRAME_DIM)
        vr_prev = torch.cat([vr_prev0, vr[:, :-1]], dim=1)
        out, (hn, cn) = self._core_sequence(self._encode(vr, vr_prev, hist, task), hc)
        mean = self._to_absolute(run_mlp(self.head, out), state, task)
        new = Carry(
            ext[:, ext.shape[1] - (h - 1) :], vr[:, -1], hn, cn, self._next_prev(mean[:, -1])
        )
        return mean, new

    def _core_sequence(
        self, x: Tensor, hc: tuple[Tensor, Tensor] | None
    ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        """The core over a sequence: trunk outputs ``x`` (B, T, trunk) from the state ``hc``
        (h, c (layers, B, lstm_hidden); None: zeros) → outputs (B, T, lstm_hidden) and the
        state after the last frame (``core="mlp"``: ``hc`` itself, or zeros)."""
        if self.lstm is not None:
            return self.lstm(x, hc)
        if hc is None:
            c = self.config
            z = x.new_zeros(c.lstm_layers, x.shape[0], c.lstm_hidden)
            hc = (z, z.clone())
        return run_mlp(self.mlp_core, x), hc

    def _core_step(self, x: Tensor, hs: Tensor, cs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The core for one frame: trunk output ``x`` (B, trunk), state ``hs``, ``cs`` (layers,
        B, lstm_hidden) → (output (B, lstm_hidden), h', c'); the LSTM cell written out
        (:func:`_lstm_cell`), or with ``core="mlp"`` the MLP with ``hs``, ``cs`` unchanged."""
        if self.lstm is None:
            return run_mlp(self.mlp_core, x), hs, cs
        h_out, c_out = [], []
        for layer in range(self.config.lstm_layers):
            x, c = _lstm_cell(x, hs[layer], cs[layer], self.lstm, layer)
            h_out.append(x)
            c_out.append(c)
        if len(h_out) == 1:
            return x, h_out[0][None], c_out[0][None]
        return x, torch.stack(h_out), torch.stack(c_out)

    def _to_absolute(self, out: Tensor, state: Tensor, context: Tensor) -> Tensor:
        """The head's output (…, 28) → the normalised absolute action. ``absolute`` mode: as
        it is. ``relative`` mode: the joint half r is an offset from the measured joints, q* = q +
        (c_a − c_q) + s_rel·r, which in normalised units (x = c + s·x_n) is
        a_n = (s_q·q_n + s_rel·r) / s_a; ``ik_residual``: the same from the IK solution, the
        context's last 14 entries (normalised ``observation.ik``); the torques are unchanged."""
        if self.config.action_mode == "absolute":
            return out
        if self.config.action_mode == "ik_residual":
            base = context[..., -IK_DIM:]
        else:
            base = state[..., :N_JOINTS]
        joints = self.rel_q_scale * base + self.config.relative_action_scale * out[..., :N_JOINTS]
        return torch.cat([joints / self.rel_a_scale, out[..., N_JOINTS:]], dim=-1)

    def _next_prev(self, mean: Tensor) -> Tensor:
        """The previous-action input the next frame sees: ``mean``, or zeros when the config
        leaves the previous action out of the inputs."""
        return mean if self.config.prev_action_input else torch.zeros_like(mean)

    def _encode(self, vr: Tensor, vr_prev: Tensor, hist: Tensor, task: Tensor) -> Tensor:
        """Encoders and trunk: (…, 14), (…, 14), (…, H·56), context (…, :attr:`context_dim`) →
        LSTM input (…, trunk)."""
        x = torch.cat(
            [
                run_mlp(self.vr_encoder, vr_encoding(vr, vr_prev, self._vr_lin, self._vr_quad)),
                run_mlp(self.proprio_encoder, hist),
                run_mlp(self.task_encoder, task),
            ],
            dim=-1,
        )
        return run_mlp(self.trunk, x)

    def _step(self, batch: dict[str, Tensor], carry: Carry | None) -> tuple[Tensor, Carry]:
        """One frame of (B, D) inputs from ``carry``: the same computation as
        :meth:`sequence_mean` with T = 1, with the LSTM cell written out (nn.LSTM's oneDNN path
        costs milliseconds per single step on CPU); with ``inference_dtype="int8"``, the
        quantised copy of :mod:`.int8_kernel` (LSTM core only: ``core="mlp"`` refuses it)."""
        return self.step_frame(batch[OBS_VR], batch[OBS_STATE], self._frame_context(batch), carry)

    def step_frame(
        self, vr: Tensor, state: Tensor, task: Tensor, carry: Carry | None
    ) -> tuple[Tensor, Carry]:
        """:meth:`_step` from tensors: ``vr`` (B, 14), normalised ``state`` (B, 28) and the
        context ``task`` (B, :attr:`context_dim`, :meth:`context_input`) → (mean (B, 28), the
        next carry). The per-frame entry point of PPO's rollout."""
        if state.ndim != 2:
            raise ValueError(
                f"teleop_lstm.select_action needs (B, D) inputs, got observation.state "
                f"{tuple(state.shape)}"
            )
        b = state.shape[0]
        if carry is not None and carry.last_action.shape[0] != b:
            raise ValueError(
                f"teleop_lstm.select_action: batch size changed from {carry.last_action.shape[0]} "
                f"to {b} without reset()"
            )
        if self.config.inference_dtype == "int8":
            return self._step_int8(vr, state, task, carry)
        h = self.config.history
        if carry is None:
            prev = state.new_zeros(b, ACTION_DIM)
            frame = torch.cat([state, prev], dim=-1)
            ext = frame[:, None].expand(b, h, FRAME_DIM)
            vr_prev = vr
            n, hd = self.config.lstm_layers, self.config.lstm_hidden
            hs = state.new_zeros(n, b, hd)
            cs = torch.zeros_like(hs)
        else:
            frame = torch.cat([state, carry.last_action], dim=-1)
            ext = torch.cat([carry.hist, frame[:, None]], dim=1)  # (B, H, 56), oldest first
            vr_prev, hs, cs = carry.vr_prev, carry.h, carry.c
        hist = ext.flip(1).reshape(b, h * FRAME_DIM)
        x, hn, cn = self._core_step(self._encode(vr, vr_prev, hist, task), hs, cs)
        mean = self._to_absolute(run_mlp(self.head, x), state, task)
        new = Carry(ext[:, 1:], vr, hn, cn, self._next_prev(mean))
        return mean, new

    def _int8_copy(self) -> Int8Step:
        """The int8 copy, (re)built from the fp32 parameters when missing or stale."""
        if self._int8 is None or self._int8.stale():
            if not self.config.int8_capable:
                raise ValueError(
                    "teleop_lstm inference_dtype='int8' has no kernel for "
                    f"core={self.config.core!r} (the int8 path is LSTM-only): use "
                    "inference_dtype='float32'"
                )
            if self.log_std.device.type != "cpu":
                raise ValueError(
                    "teleop_lstm inference_dtype='int8' runs on CPU; the policy is on "
                    f"{self.log_std.device}: move it with .to('cpu') or use "
                    "inference_dtype='float32'"
                )
            self._int8 = Int8Step(self)
        return self._int8

    def _frame_context(self, batch: dict[str, Tensor]) -> Tensor:
        """One frame's context input: on the int8 path with ``hand_input`` in one C call
        (:func:`.int8_kernel.hand_context`, equal to the torch ops up to float32 rounding),
        otherwise :meth:`context_input`."""
        hand = batch.get(OBS_HAND)
        if self.config.inference_dtype != "int8" or not self.config.hand_input or hand is None:
            return self._batch_context(batch)
        c = self.config
        lib = self._int8_copy().lib
        ctx = hand_context(
            lib, batch[OBS_TASK], batch[OBS_VR], hand, c.hand_error_scale_m, c.hand_error_scale_rad
        )
        return self.context_tail(
            ctx, batch.get(OBS_EFFORT), batch.get(OBS_DISTURBANCE), batch.get(OBS_IK)
        )

    def _step_int8(
        self, vr: Tensor, state: Tensor, task: Tensor, carry: Carry | None
    ) -> tuple[Tensor, Carry]:
        """:meth:`_step` on the int8 copy (see :meth:`_int8_copy`)."""
        out, (hist, hn, cn, _) = self._int8_copy()(vr, state, task, carry)
        mean = self._to_absolute(out, state, task)
        return mean, Carry(hist, vr, hn, cn, self._next_prev(mean))

    # ---------------------------------------------------------------- Gaussian head (PPO)
    @property
    def std(self) -> Tensor:
        """(28,) standard deviation of the Gaussian, normalised action units."""
        return self.log_std.exp()

    def distribution(self, mean: Tensor) -> torch.distributions.Normal:
        """Diagonal Gaussian over the normalised action with ``mean`` (…, 28) (the
        deterministic action of :meth:`select_action`) and the learned log-std."""
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def log_prob(self, mean: Tensor, action: Tensor) -> Tensor:
        """Log-density (…,) of normalised ``action`` (…, 28), summed over the 28 dimensions."""
        return self.distribution(mean).log_prob(action).sum(-1)

    @property
    def carry(self) -> Carry | None:
        """The state ``select_action`` carries (None right after :meth:`reset`)."""
        return self._carry


def _lstm_cell(x: Tensor, h: Tensor, c: Tensor, lstm: nn.LSTM, layer: int) -> tuple[Tensor, Tensor]:
    """One step of layer ``layer`` of ``lstm`` (PyTorch's gate order i, f, g, o): x (B, in),
    h, c (B, hidden) → h', c'."""
    w_ih, w_hh = getattr(lstm, f"weight_ih_l{layer}"), getattr(lstm, f"weight_hh_l{layer}")
    gates = torch.addmm(getattr(lstm, f"bias_ih_l{layer}"), x, w_ih.t())
    gates = torch.addmm(gates, h, w_hh.t()).add_(getattr(lstm, f"bias_hh_l{layer}"))
    n = h.shape[-1]
    s = torch.sigmoid(gates)
    c = torch.addcmul(s[:, n : 2 * n] * c, s[:, :n], torch.tanh(gates[:, 2 * n : 3 * n]))
    return s[:, 3 * n :] * torch.tanh(c), c


def _relative_scales(config: TeleopLSTMConfig, dataset_stats: dict | None) -> tuple[Tensor, Tensor]:
    """(14,) normalisation scales of the joints the offset starts from (``observation.state``'s
    positions, or ``observation.ik`` with ``action_mode="ik_residual"``) and of the joint targets
    (``action``), conditioned as the processors condition them; ones without statistics (a
    checkpoint being loaded: the saved buffers replace them)."""
    if dataset_stats is None:
        return torch.ones(N_JOINTS), torch.ones(N_JOINTS)
    from lerobot.configs import NormalizationMode

    from .processor_teleop_lstm import affine_center_scale, condition_stats

    stats = condition_stats(dataset_stats, config)
    scales = []
    base = OBS_IK if config.action_mode == "ik_residual" else OBS_STATE
    for key, kind in ((base, "STATE"), (ACTION, "ACTION")):
        mode = NormalizationMode(config.normalization_mapping[kind])
        scales.append(torch.as_tensor(affine_center_scale(stats[key], mode)[1][:N_JOINTS]).float())
    return scales[0], scales[1]


def _gather_time(x: Tensor, idx: Tensor) -> Tensor:
    """x (B, T, D) reordered along time by idx (B, T)."""
    return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))
